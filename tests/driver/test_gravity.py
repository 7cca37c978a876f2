"""Gravity on the emulated arm, and the driver's compensation of its sag.

The emulated arm is not the robot file's: its link masses differ by up to
30 % (MASS_SCALE) and it carries 30 g the file does not know (PAYLOAD_KG), as
a real arm differs from its file. Its servos hold their links' weight with
their proportional term alone, so they settle short of their goals; the
driver leads each goal by the error that the robot file's masses need.
"""

from __future__ import annotations

import contextlib
import math
import time

import numpy as np
import pytest

from driver.control_table import MX28
from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from driver.executor import Executor
from driver.gravity_world import GravityConfig
from driver.servo_model import MotionModel, ServoModel
from driver.state import Status
from driver.table_world import TableWorld
from driver.validation import validate_trajectory
from planner.plan import Planner
from scenes.scene import Scene
from scenes.trajectory import Trajectory
from tests.driver.conftest import running
from transport.driver_cli import home_positions

pytestmark = pytest.mark.timeout(120)

MASS_SCALE = (1.2, 1.25, 0.8, 1.3, 0.75)
PAYLOAD_KG = 0.03
HOLD_TOLERANCE_RAD = math.radians(1.0)
"""The issue's bound on tracking under gravity: what is left is the model's
error (masses off by up to 30 %, a payload it does not know) times the sag,
0.6 deg at rest here with the datasheet's servo masses."""


def test_a_servo_holding_a_load_settles_short_of_its_goal() -> None:
    """A quarter of the stall torque at P Gain 32 takes 64 ticks of error
    (full torque at 256); at P Gain 64 half that. Present Load reports it."""
    servo = ServoModel(2, 2048, 0.0, MotionModel())
    servo.write(MX28.torque_enable.address, bytes([1]))
    servo.hold_fraction = 0.25
    servo.advance(1.0)
    assert servo.position_tick == pytest.approx(2048 - 64, abs=0.05)
    load = servo.value(MX28.present_load)
    assert (load & 0x3FF) / 1000.0 == pytest.approx(0.25, abs=0.005)
    servo.write(MX28.p_gain.address, bytes([64]))
    servo.advance(2.0)
    assert servo.position_tick == pytest.approx(2048 - 32, abs=0.05)


def test_a_loaded_servo_is_slower() -> None:
    """The datasheet's linear torque-speed line: holding half its stall
    torque, the horn reaches half its no-load speed."""
    speeds = []
    for hold in (0.0, 0.5):
        servo = ServoModel(2, 1000, 0.0, MotionModel())
        servo.hold_fraction = hold
        servo.write(MX28.torque_enable.address, bytes([1]))
        servo.write(MX28.goal_position.address, (3000).to_bytes(2, "little"))
        servo.advance(0.2)
        speeds.append(abs(servo.velocity_tick_s))
    assert speeds[1] == pytest.approx(0.5 * speeds[0], rel=1e-3)


@pytest.fixture(scope="module")
def lab(scene: Scene) -> Scene:
    return scene


@pytest.fixture(scope="module")
def task(lab: Scene) -> Trajectory:
    return Planner(lab).pick_and_place(lab.robot.q_home, (2, 2), (9, 9)).trajectory


def _arm(lab: Scene, compensate: bool
         ) -> contextlib.AbstractContextManager[tuple[EmulatorProcess, Executor]]:
    """The perturbed arm, the lab table on it, and an executor."""
    config = EmulatorConfig(positions=home_positions(lab.robot), world=TableWorld.of_scene(lab),
                            gravity=GravityConfig(lab.robot.source, MASS_SCALE, PAYLOAD_KG))
    return running(lab.robot, config, compensate_gravity=compensate)


def _held_still(rows: list, settle: int = 10) -> list:
    """The command rows while the arm holds still for the gripper (the
    trajectory's clock stands at a close or an open), once it has stood
    for ``settle`` cycles: where the fingertips must be, whatever the load
    on this shared machine did to the motion before."""
    return [row for k, row in enumerate(rows) if k >= settle and row.t_traj_s
            and all(r.t_traj_s == row.t_traj_s for r in rows[k - settle:k])]


def _settled(executor: Executor) -> np.ndarray:
    """The joint angles once the arm has come to rest after setup [rad]."""
    time.sleep(0.3)
    return np.array(executor.state().q_rad)


def test_uncompensated_the_arm_sags_below_home_and_misses_the_totem(lab, task) -> None:
    """Without compensation the shoulder settles more than 5 degrees below
    home (the robot file's start tolerance is 2), and a plan from where it
    sags misses the totem: the fingers close above it."""
    with _arm(lab, compensate=False) as (_, executor):
        sag = _settled(executor) - lab.robot.q_home
        assert np.degrees(sag[1]) < -5.0 and np.degrees(sag[2]) < -3.0, np.degrees(sag)
        start = np.array(executor.state().q_rad)
        replanned = Planner(lab).pick_and_place(start, (2, 2), (9, 9)).trajectory
        accepted = executor.execute(replanned)
        done = accepted.trajectory_id
        executor.wait_for(lambda s: s.status is Status.FAULT or s.finished_trajectory_id == done,
                          accepted.expected_s + 10.0)
        fault = executor.state().last_fault
        assert fault is not None and fault.code == "grasp_failed", fault


def test_compensated_the_arm_holds_the_plan_where_the_gripper_acts(lab, task) -> None:
    """With the robot file's masses (not the emulated arm's), the arm rests
    within a degree of home, holds every joint within a degree of
    the plan while the gripper closes and opens, and sets the totem down in
    the place cell. (In motion the gap also holds the servos' dynamic lag and
    this machine's scheduling: bench/gravity_sag.py measures it.)"""
    with _arm(lab, compensate=True) as (emulator, executor):
        rest = _settled(executor) - lab.robot.q_home
        assert np.abs(rest).max() < HOLD_TOLERANCE_RAD, np.degrees(rest)
        accepted = executor.execute(task)
        state = executor.wait_idle(accepted.expected_s + 20.0)
        assert state.status is Status.IDLE and state.last_fault is None, state.last_fault
        assert state.finished_trajectory_id == accepted.trajectory_id
        plan = validate_trajectory(lab.robot, task, lab.robot.q_home)
        rows = [r for r in executor.command_log() if r.trajectory_id == accepted.trajectory_id]
        still = _held_still(rows)
        assert len(still) > 20, len(still)  # the close and the open, 0.6 s each
        gap = np.array([np.array(r.present_ticks[: lab.robot.dof])
                        - lab.robot.to_ticks(plan.sample(r.t_traj_s)[0]) for r in still])
        worst = np.abs(gap).max(axis=0) * lab.robot.rad_per_tick
        assert worst.max() <= HOLD_TOLERANCE_RAD, np.degrees(worst)
        (x, y, _, _), = emulator.world_state()["standing"]
        assert np.hypot(x - lab.cell_center((9, 9))[0], y - lab.cell_center((9, 9))[1]) < 2e-3
