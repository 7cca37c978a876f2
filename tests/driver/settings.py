"""Settings shared by the driver tests."""

from __future__ import annotations

from driver.bus import BusOptions
from driver.executor import Executor
from driver.state import DriverState, Status

TEST_LATENCY_MS = 6.0
"""The SDK's LATENCY_TIMER in these tests [ms] (the driver's default is 2):
the tests share two cores with whatever else runs, and a reply delayed past
its timeout by a busy scheduler is not what they are about. Tests of the
timeout itself set their own."""
TEST_BUS = BusOptions(latency_timer_ms=TEST_LATENCY_MS)
COMM_TIMEOUT_S = 1.0
"""No reply for this long makes a fault in these tests [s] (default 0.1), as
with ``armplan driver --sim``: the emulator is a process on this shared
machine, and beside another suite and two busy loops (load average 8-9)
its replies stopped for 0.31 s."""
START_TIMEOUT_S = 20.0
"""How long a test waits for the driver to take the bus, as ``armplan
driver`` does: a first attempt can time out on a loaded machine, and the
executor keeps trying."""


def started(executor: Executor) -> DriverState:
    """Start ``executor`` and wait until it has the bus (the state then)."""
    executor.start()
    return executor.wait_for(lambda s: s.status is Status.IDLE, START_TIMEOUT_S)
CLI_LATENCY_MS = 16.0
"""The SDK's default LATENCY_TIMER, for the driver processes the CLI tests start."""
CLI_COMM_TIMEOUT_S = 1.0
"""The same for the driver processes the CLI tests start (their emulator is
another process again; they failed with COMM_RX_TIMEOUT at a load average
of 4 on two cores)."""
