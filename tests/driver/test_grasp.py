"""The gripper as a physical actor, on the emulated bus through the real SDK:
a planned pick-and-place opens a closed gripper before the descent, grips
the totem the emulated table holds (stopped at its width, pressing under the
torque limit) and sets it down in the place cell; with no totem there the
grasp is ``missed``: a fault, and the arm never lifts."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest

from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from driver.executor import Executor
from driver.state import DriverState, Fault, Status
from driver.table_world import TableTotem, TableWorld
from planner.plan import Planner
from scenes.scene import Scene, load_scene
from scenes.trajectory import Trajectory
from tests.driver.conftest import running
from transport.driver_cli import home_positions

pytestmark = pytest.mark.timeout(120)

PICK, PLACE = (2, 2), (9, 9)


@pytest.fixture(scope="module")
def lab() -> Scene:
    from scenes import DEFAULT_SCENE

    return load_scene(DEFAULT_SCENE)


@pytest.fixture(scope="module")
def task(lab: Scene) -> Trajectory:
    return Planner(lab).pick_and_place(lab.robot.q_home, PICK, PLACE).trajectory


def _table(lab: Scene, with_totem: bool, height_m: float | None = None) -> TableWorld:
    totems = ()
    if with_totem:
        totem = lab.totem_at(PICK)
        assert totem is not None
        x, y = lab.cell_center(PICK)[:2]
        totems = (TableTotem(float(x), float(y), totem.radius_m, height_m or totem.height_m),)
    return TableWorld(lab.robot.source, totems, lab.table_z_m)


def _executor(lab: Scene, with_totem: bool, height_m: float | None = None
              ) -> Iterator[tuple[EmulatorProcess, Executor]]:
    positions = home_positions(lab.robot)
    positions[lab.robot.gripper.servo_id] = lab.robot.gripper.closed_tick  # left closed
    with running(lab.robot, EmulatorConfig(positions=positions,
                                           world=_table(lab, with_totem, height_m))) as arm:
        yield arm


@pytest.fixture
def with_totem(lab: Scene) -> Iterator[tuple[EmulatorProcess, Executor]]:
    yield from _executor(lab, True)


@pytest.fixture
def short_totem(lab: Scene) -> Iterator[tuple[EmulatorProcess, Executor]]:
    """The totem at (2, 2) is 5 mm lower than the grasp height: the planned
    close happens with the fingertips 5 mm above its top."""
    yield from _executor(lab, True, lab.grasp_height_m - 0.005)


@pytest.fixture
def without_totem(lab: Scene) -> Iterator[tuple[EmulatorProcess, Executor]]:
    yield from _executor(lab, False)


def _follow(executor: Executor, trajectory_id: int, timeout_s: float) -> list[DriverState]:
    """States every 20 ms until the run ends (idle or fault)."""
    states: list[DriverState] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = executor.state()
        states.append(state)
        ended = state.status in (Status.IDLE, Status.FAULT)
        if ended and state.last_trajectory_id == trajectory_id:
            break
        time.sleep(0.02)
    return states


def _segment(trajectory: Trajectory, name: str) -> tuple[float, float]:
    segment = next(s for s in trajectory.segments if s.name == name)
    return segment.t0_s, segment.t1_s


def test_a_pick_opens_grips_the_totem_and_sets_it_down(lab, task, with_totem) -> None:
    emulator, executor = with_totem
    gripper = lab.robot.gripper
    accepted = executor.execute(task)
    states = _follow(executor, accepted.trajectory_id, accepted.expected_s + 20.0)
    final = states[-1]
    assert final.status is Status.IDLE and final.last_fault is None, final.last_fault
    assert final.finished_trajectory_id == accepted.trajectory_id
    # Opened before the descent: the gripper, left closed, got open_tick first.
    rows = [r for r in executor.command_log() if r.trajectory_id == accepted.trajectory_id]
    descent, _ = _segment(task, f"down to ({PICK[0]},{PICK[1]})")
    assert rows[0].gripper_tick == gripper.closed_tick
    before = [r for r in rows if r.t_traj_s < descent - 1e-9]
    assert before[-1].gripper_tick == gripper.open_tick
    assert before[-1].present_ticks[5] >= gripper.open_tick - 3  # open when it goes down
    # Carried: stopped at the totem's width, pressing under the torque limit.
    lift0, _ = _segment(task, "lift")
    _, carry1 = _segment(task, f"down to ({PLACE[0]},{PLACE[1]})")
    # (The trajectory's clock stands at the close while the driver holds for
    # the gripper: the carry starts once it moves on.)
    carried = [s for s in states if s.trajectory_id == accepted.trajectory_id
               and s.progress_s is not None and lift0 < s.progress_s < carry1 - 0.05]
    assert len(carried) > 20
    width = lab.totem_at(PICK).radius_m * 2.0  # type: ignore[union-attr]
    for state in carried:
        finger = state.servos[-1]
        assert gripper.width_at(finger.position_tick) == pytest.approx(width, abs=1e-3)
        assert abs(finger.load) == pytest.approx(gripper.press_load(lab.robot.servo.p_gain),
                                                 abs=0.005)  # what the check derives from
    # The totem stands in the place cell, the fingers open again.
    table = emulator.world_state()
    assert table["held"] is None and len(table["standing"]) == 1
    x, y = table["standing"][0][:2]
    assert np.hypot(x - lab.cell_center(PLACE)[0], y - lab.cell_center(PLACE)[1]) < 1e-3
    assert emulator.registers(gripper.servo_id)["torque_limit"] == round(
        1023 * gripper.torque_limit)


def test_the_grip_threshold_tells_a_press_from_friction(lab) -> None:
    """The grasp check's least load is derived from the load model: half
    what the squeeze gives, and above what friction alone reads while the
    fingers move (the emulator's 0.05), so a close on air is never held."""
    gripper = lab.robot.gripper
    press = gripper.press_load(lab.robot.servo.p_gain)
    assert gripper.min_grip_load is None  # not measured yet: derived
    assert 0.05 < gripper.grip_load_threshold(lab.robot.servo.p_gain) == 0.5 * press
    assert press < gripper.torque_limit  # the squeeze never trips the overload


def test_an_overloaded_gripper_keeps_holding_the_totem(lab, task, with_totem) -> None:
    """An overload on the gripper while it carries stops the arm and is
    reported, but the fingers keep their torque: the totem is not dropped
    (its Alarm Shutdown leaves overload out, and the driver does too)."""
    emulator, executor = with_totem
    accepted = executor.execute(task)
    lift0, _ = _segment(task, "lift")
    executor.wait_for(lambda s: (s.progress_s or 0.0) > lift0 + 0.1, accepted.expected_s)
    assert emulator.world_state()["held"] is not None
    emulator.set_overload(lab.robot.gripper.servo_id)
    state = executor.wait_for(lambda s: s.status is Status.FAULT, 5.0)
    fault = state.fault
    assert fault is not None and (fault.joint, fault.errors) == ("gripper", ("overload",))
    assert fault.needs_reset and "keeps its torque" in fault.to_json()["to_clear"]
    time.sleep(0.5)
    assert emulator.registers(lab.robot.gripper.servo_id)["torque_enable"] == 1
    assert emulator.world_state()["held"] is not None  # still in the fingers
    emulator.clear_faults()
    assert executor.reset().status is Status.IDLE


def _missed(executor: Executor, task: Trajectory) -> tuple[Fault, int]:
    """Run ``task``; its fault, which must be a missed grasp, and its id."""
    accepted = executor.execute(task)
    states = _follow(executor, accepted.trajectory_id, accepted.expected_s + 20.0)
    fault = next((s.fault for s in states if s.fault is not None), None)
    assert fault is not None, states[-1]
    assert fault.code == "grasp_failed" and fault.detail["outcome"] == "missed"
    return fault, accepted.trajectory_id


def test_a_close_above_the_totem_finds_nothing(lab, task, short_totem) -> None:
    """The fingers close over the totem, not around it: missed, and the
    totem stays where it stood."""
    emulator, executor = short_totem
    _missed(executor, task)
    table = emulator.world_state()
    assert table["held"] is None and len(table["standing"]) == 1


def test_a_missed_grasp_is_a_fault_and_the_arm_never_lifts(lab, task, without_totem) -> None:
    emulator, executor = without_totem
    fault, trajectory_id = _missed(executor, task)
    assert not fault.needs_reset  # nothing broke: the driver is ready again
    final = executor.wait_for(lambda s: s.status is Status.IDLE, 5.0)
    assert final.finished_trajectory_id != trajectory_id
    # Still at the grasp point: no lift, no place.
    _, grasp_t = _segment(task, f"down to ({PICK[0]},{PICK[1]})")
    q_grasp = task.q[int(np.searchsorted(task.t, grasp_t))]
    assert np.max(np.abs(np.array(final.q_rad) - q_grasp)) < 0.01
    assert emulator.world_state() == {"standing": [], "held": None}
