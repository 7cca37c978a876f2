"""Fixtures of the driver tests: an emulated bus in a child process, the
robot's servo positions, an opened and set-up bus.

Every test talks to the emulator through the real dynamixel-sdk over a real
pseudo-terminal; nothing is mocked.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import pytest

from driver.bus import Bus
from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from driver.executor import Executor, ExecutorOptions
from driver.state import Status
from scenes.model import Robot
from tests.driver.settings import COMM_TIMEOUT_S, TEST_BUS, started
from transport.driver_cli import home_positions


@contextlib.contextmanager
def running(robot: Robot, config: EmulatorConfig, **options: object
            ) -> Iterator[tuple[EmulatorProcess, Executor]]:
    """An emulator in its own process and an executor on it, idle, with the
    tests' bus settings and a command log (``options``: more settings)."""
    emulator = EmulatorProcess(config)
    executor = Executor(robot, emulator.path, ExecutorOptions(
        record=True, bus=TEST_BUS, comm_timeout_s=COMM_TIMEOUT_S, **options))  # type: ignore[arg-type]
    try:
        assert started(executor).status is Status.IDLE
        yield emulator, executor
    finally:
        executor.close()
        emulator.stop()


@pytest.fixture
def emulator(robot: Robot, tmp_path: Path) -> Iterator[EmulatorProcess]:
    """Six MX-28 standing at home, behind a symlink ``tmp_path/ttyDXL``."""
    config = EmulatorConfig(positions=home_positions(robot), link=str(tmp_path / "ttyDXL"))
    process = EmulatorProcess(config)
    try:
        yield process
    finally:
        process.stop()


@pytest.fixture
def bus(robot: Robot, emulator: EmulatorProcess) -> Iterator[Bus]:
    """A bus on the emulator, opened and set up (torque on)."""
    bus = Bus(robot, emulator.path, TEST_BUS)
    bus.open()
    bus.setup()
    try:
        yield bus
    finally:
        bus.close()
