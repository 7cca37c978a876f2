"""Settings shared by the driver tests."""

from driver.bus import BusOptions

TEST_LATENCY_MS = 6.0
"""The SDK's LATENCY_TIMER in these tests [ms] (the driver's default is 2):
the tests share two cores with whatever else runs, and a reply delayed past
its timeout by a busy scheduler is not what they are about. Tests of the
timeout itself set their own."""
TEST_BUS = BusOptions(latency_timer_ms=TEST_LATENCY_MS)
COMM_TIMEOUT_S = 0.3
"""No reply for this long makes a fault in these tests [s] (default 0.1): a
loaded machine was seen to stall a process for 50 ms."""
CLI_LATENCY_MS = 16.0
"""The SDK's default LATENCY_TIMER, for the driver processes the CLI tests start."""
CLI_COMM_TIMEOUT_S = 1.0
"""The same for the driver processes the CLI tests start (their emulator is
another process again; they failed with COMM_RX_TIMEOUT at a load average
of 4 on two cores)."""
