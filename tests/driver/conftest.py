"""Fixtures of the driver tests: an emulated bus in a child process, the
robot's servo positions, an opened and set-up bus.

Every test talks to the emulator through the real dynamixel-sdk over a real
pseudo-terminal; nothing is mocked.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from driver.bus import Bus
from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from planner.model import Robot


def home_positions(robot: Robot, q: np.ndarray | None = None) -> dict[int, int]:
    """Servo ID -> tick for a joint configuration (home by default), gripper open."""
    ticks = robot.to_ticks(robot.q_home if q is None else q)
    positions = {j.servo_id: int(t) for j, t in zip(robot.joints, ticks, strict=True)}
    positions[robot.gripper.servo_id] = robot.gripper.open_tick
    return positions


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
    bus = Bus(robot, emulator.path)
    bus.open()
    bus.setup()
    try:
        yield bus
    finally:
        bus.close()
