"""The executor end to end: real SDK, emulator in its own process, a pty.

Tracking tolerance stated here: during motion at up to 1.9 rad/s, with each
goal led by the robot file's response lag (20 ms), the emulated present
positions stay within LED_TOLERANCE_TICKS (11 ticks, 1 deg) of the plan at
the same trajectory time, and within FINAL_TOLERANCE_TICKS once the
trajectory has ended. Without the lead the gap is a lag (the servo's
proportional lag, the hold of each goal for a period and the wire) of LAG_S
or less, fitted over a run (about 18 ms measured; 23 to 31 ticks at the
peak speed on a loaded 2-core machine), within TRACKING_TOLERANCE_TICKS.
"""

from __future__ import annotations

import json
import threading
import time

import jsonschema
import numpy as np
import pytest

from driver.emulator_process import EmulatorProcess
from driver.exceptions import (
    DriverNotReady,
    JointLimitExceeded,
    NonFiniteValue,
    StartTooFar,
    TimeNotIncreasing,
    TrajectoryRejected,
    TrajectoryShapeError,
)
from driver.executor import Executor, ExecutorOptions
from driver.lag import fit_lag
from driver.moves import chain, point_to_point
from driver.state import Status
from driver.validation import validate_trajectory
from scenes.model import Robot
from scenes.trajectory import Trajectory
from tests.driver.settings import COMM_TIMEOUT_S, TEST_BUS, started
from transport.messages import SCHEMAS

pytestmark = pytest.mark.timeout(40)

TRACKING_TOLERANCE_TICKS = 40
LED_TOLERANCE_TICKS = 11  # 1 degree
FINAL_TOLERANCE_TICKS = 1
LAG_S = 0.025
WRITES = ("write", "reg_write", "action", "sync_write", "reset")

GOAL_OFFSET = np.array([0.9, -0.5, 0.6, 0.4, -1.2])


@pytest.fixture
def executor(robot: Robot, emulator: EmulatorProcess):
    options = ExecutorOptions(record=True, bus=TEST_BUS, comm_timeout_s=COMM_TIMEOUT_S)
    executor = Executor(robot, emulator.path, options)
    try:
        state = started(executor)
        assert state.status is Status.IDLE, state.fault
        yield executor
    finally:
        executor.close()


def _wait(executor: Executor, predicate, timeout_s: float = 10.0):
    state = executor.wait_for(predicate, timeout_s)
    assert predicate(state), state
    return state


def _follow(robot: Robot, emulator: EmulatorProcess, executor: Executor
            ) -> tuple[np.ndarray, float, list]:  # type: ignore[type-arg]
    """Run a long move; the present-minus-plan gaps [tick] at each command's
    trajectory time, the least-squares lag [s] of present behind plan, the rows."""
    goal = robot.q_home + GOAL_OFFSET
    trajectory = point_to_point(robot, robot.q_home, goal)
    plan = validate_trajectory(robot, trajectory, robot.q_home)
    accepted = executor.execute(trajectory)
    state = executor.wait_idle(accepted.expected_s + 5.0)
    assert state.status is Status.IDLE and state.last_trajectory_id == accepted.trajectory_id
    rows = [c for c in executor.command_log() if c.trajectory_id == accepted.trajectory_id]
    lag_s, gap = fit_lag(robot, plan, rows)
    assert len(gap) > 100
    time.sleep(0.3)
    final = np.array([emulator.registers(j.servo_id)["present_position"] for j in robot.joints])
    assert np.max(np.abs(final - robot.to_ticks(goal))) <= FINAL_TOLERANCE_TICKS
    return gap, lag_s, rows


def test_trajectory_is_followed_within_one_degree(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    """Goals led by the robot file's response lag: the servos are where the
    plan is, within 1 degree (11 ticks), with no lag left to fit."""
    gap, lag_s, rows = _follow(robot, emulator, executor)
    assert np.max(np.abs(gap)) <= LED_TOLERANCE_TICKS
    assert abs(lag_s) <= 0.005
    # commanded states never leave the limits
    qd = np.array([r.qd for r in rows])
    assert np.max(np.abs(qd) / robot.velocity) <= 1.02 + 1e-9


def test_without_the_lead_the_servos_trail_the_plan(
    robot: Robot, emulator: EmulatorProcess
) -> None:
    """The lag the lead makes up: without it present positions trail the plan
    by a period of goal hold plus the servo's proportional lag."""
    options = ExecutorOptions(record=True, bus=TEST_BUS, comm_timeout_s=COMM_TIMEOUT_S,
                              lead_s=0.0)
    with Executor(robot, emulator.path, options) as executor:
        gap, lag_s, _ = _follow(robot, emulator, executor)
    assert np.max(np.abs(gap)) <= TRACKING_TOLERANCE_TICKS
    assert np.max(np.abs(gap)) > LED_TOLERANCE_TICKS  # the lag is real: the test can tell
    assert 0.012 < lag_s <= LAG_S


def test_exactly_one_sync_write_and_one_bulk_read_per_cycle(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    emulator.reset_counts()
    before = executor.state()
    trajectory = point_to_point(robot, robot.q_home, robot.q_home + GOAL_OFFSET / 2)
    accepted = executor.execute(trajectory)
    executor.wait_idle(accepted.expected_s + 5.0)
    executor.close()
    after = executor.state()
    counts = emulator.counts()
    cycles = after.cycle - before.cycle
    commands = after.command_cycles - before.command_cycles
    assert commands >= accepted.duration_s / 0.01
    assert counts["sync_write"] == commands
    assert abs(counts["bulk_read"] - cycles) <= 1  # the last reset may fall mid-cycle
    assert counts["read"] == counts["write"] == counts["ping"] == 0
    log = [name for _, name, _ in emulator.instruction_log()]
    writes = [i for i, name in enumerate(log) if name == "sync_write"]
    assert all(log[i - 1] == "bulk_read" for i in writes if i > 0)
    assert all(log[i + 1] == "bulk_read" for i in writes if i + 1 < len(log))


def _rejected_cases(robot: Robot) -> dict[str, tuple[Trajectory, type[TrajectoryRejected]]]:
    base = point_to_point(robot, robot.q_home, robot.q_home + np.array([0.4, 0.2, 0, 0, 0]))
    q_nan = base.q.copy()
    q_nan[5, 1] = np.nan
    t_back = base.t.copy()
    t_back[10] = t_back[9] - 0.001
    q_out = base.q.copy()
    q_out[:, 2] = np.linspace(-0.5236, -2.2, len(base.t))
    return {
        "out of limits": (
            Trajectory(base.joint_names, base.t, q_out, base.qd, base.qdd),
            JointLimitExceeded,
        ),
        "NaN": (Trajectory(base.joint_names, base.t, q_nan, base.qd, base.qdd), NonFiniteValue),
        "jump at start": (
            Trajectory(base.joint_names, base.t, base.q + 0.2, base.qd, base.qdd),
            StartTooFar,
        ),
        "time backwards": (
            Trajectory(base.joint_names, t_back, base.q, base.qd, base.qdd),
            TimeNotIncreasing,
        ),
        "wrong joint count": (
            Trajectory(
                base.joint_names[:3], base.t, base.q[:, :3], base.qd[:, :3], base.qdd[:, :3]
            ),
            TrajectoryShapeError,
        ),
    }


@pytest.mark.parametrize(
    "case", ["out of limits", "NaN", "jump at start", "time backwards", "wrong joint count"]
)
def test_rejected_trajectories_reach_nothing_on_the_bus(
    robot: Robot, emulator: EmulatorProcess, executor: Executor, case: str
) -> None:
    trajectory, error_type = _rejected_cases(robot)[case]
    goals = [emulator.registers(i)["goal_position"] for i in range(1, 7)]
    before = emulator.counts()
    with pytest.raises(error_type):
        executor.execute(trajectory)
    time.sleep(0.1)  # ten cycles: had it been taken, it would have moved
    after = emulator.counts()
    assert {k: after[k] - before[k] for k in WRITES} == dict.fromkeys(WRITES, 0)
    assert after["bulk_read"] > before["bulk_read"]  # the bus was live all along
    assert [emulator.registers(i)["goal_position"] for i in range(1, 7)] == goals
    assert executor.state().status is Status.IDLE


def test_stop_brings_the_arm_to_rest_within_the_jerk_limit(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    trajectory = point_to_point(robot, robot.q_home, robot.q_home + GOAL_OFFSET)
    accepted = executor.execute(trajectory)
    _wait(executor, lambda s: (s.progress_s or 0.0) > 0.5)
    executor.stop()
    state = executor.wait_idle(5.0)
    assert state.status is Status.IDLE
    rows = [r for r in executor.command_log() if r.mode in ("executing", "stopping")]
    stopping = [i for i, r in enumerate(rows) if r.mode == "stopping"]
    assert stopping, "no braking cycles"
    window = rows[stopping[0] - 1 :]
    qdd = np.array([r.qdd for r in window])
    qd = np.array([r.qd for r in window])
    jerk = np.abs(np.diff(qdd, axis=0)) / 0.01
    assert np.max(jerk / robot.jerk) <= 1.0 + 1e-6
    assert np.max(np.abs(qdd) / robot.acceleration) <= 1.02 + 1e-6
    assert np.all(qd[-1] == 0.0)
    assert np.max(np.abs(qd[0])) > 1.0  # it was moving fast when stopped
    assert len(stopping) * 0.01 < 0.6  # v/a + a/j for 2 rad/s: well under
    assert rows[-1].trajectory_id == accepted.trajectory_id
    q_stop = rows[-1].q
    assert np.max(np.abs(q_stop - trajectory.q[-1])) > 0.1  # it did not finish the move
    time.sleep(0.3)
    for joint in robot.joints:
        assert emulator.registers(joint.servo_id)["moving"] == 0


def test_a_new_trajectory_takes_over_smoothly(robot: Robot, executor: Executor) -> None:
    first = point_to_point(robot, robot.q_home, robot.q_home + GOAL_OFFSET)
    executor.execute(first)
    state = _wait(executor, lambda s: (s.progress_s or 0.0) > 0.4)
    q_now = np.array(state.q_cmd_rad)
    second_goal = robot.q_home + np.array([-0.5, 0.3, -0.3, 0.2, 0.6])
    second = point_to_point(robot, q_now, second_goal)
    accepted = executor.execute(second)
    state = executor.wait_idle(accepted.expected_s + 5.0)
    assert state.status is Status.IDLE
    rows = [r for r in executor.command_log() if r.trajectory_id is not None]
    switch = next(i for i, r in enumerate(rows) if r.trajectory_id == accepted.trajectory_id)
    qd = np.array([r.qd for r in rows])
    qdd = np.array([r.qdd for r in rows])
    # continuous through the switch: no step beyond what the limits allow
    assert np.max(np.abs(np.diff(qd, axis=0)) / (robot.acceleration * 1.02 * 0.01)) <= 1.0 + 1e-6
    assert np.max(np.abs(np.diff(qdd, axis=0)) / (robot.jerk * 0.01)) <= 1.0 + 1e-6
    assert np.max(np.abs(qd[switch - 1])) > 0.5  # it was moving at the switch
    np.testing.assert_allclose(rows[-1].q, second_goal, atol=1e-9)


def test_gripper_closes_while_the_arm_holds_still(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    middle = robot.q_home + np.array([0.3, 0, 0, 0, 0])
    trajectory = chain(robot, [robot.q_home, middle, robot.q_home], gripper={1: "close"})
    accepted = executor.execute(trajectory)
    hold = round(robot.gripper.actuation_time_s / 0.01)  # cycles at 100 Hz
    assert accepted.expected_s == pytest.approx(accepted.duration_s + hold * 0.01)
    executor.wait_idle(accepted.expected_s + 5.0)
    rows = [r for r in executor.command_log() if r.trajectory_id == accepted.trajectory_id]
    holding = [r for r in rows if r.gripper_tick == robot.gripper.closed_tick]
    event_t = trajectory.gripper[0].t_s
    still = [r for r in holding if r.t_traj_s == pytest.approx(event_t)]
    assert len(still) == hold
    spread = np.ptp(np.array([r.goal_ticks for r in still]), axis=0)
    assert np.max(spread) <= 1  # the joints hold still meanwhile
    gripper_ticks = [r.present_ticks[5] for r in still]
    assert gripper_ticks[0] > 400 and gripper_ticks[-1] <= 3  # it closed within the hold
    assert emulator.registers(robot.gripper.servo_id)["goal_position"] == robot.gripper.closed_tick


def test_an_open_hold_ends_once_the_gripper_is_open(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    # The gripper starts open: the open at the first waypoint needs no wait.
    # Closed first, the same open holds until the gripper reports its open
    # goal: then the arm goes on, not after the whole actuation time.
    middle = robot.q_home + np.array([0.3, 0, 0, 0, 0])
    full = round(robot.gripper.actuation_time_s / 0.01)  # the hold's cycles at 100 Hz

    def held_cycles(gripper: dict[int, str]) -> list[int]:
        trajectory = chain(robot, [robot.q_home, middle, robot.q_home], gripper=gripper)
        accepted = executor.execute(trajectory)
        executor.wait_idle(accepted.expected_s + 5.0)
        rows = [r for r in executor.command_log() if r.trajectory_id == accepted.trajectory_id]
        return [sum(r.t_traj_s == pytest.approx(e.t_s) for r in rows)
                for e in trajectory.gripper]

    already, = held_cycles({1: "open"})
    assert already <= 3 < full
    close, reopen = held_cycles({0: "close", 1: "open"})
    assert close >= full  # a close holds its whole actuation time (its grasp is checked)
    assert 3 < reopen <= full  # until the gripper is open, at most the actuation time
    assert emulator.registers(robot.gripper.servo_id)["present_position"] >= (
        robot.gripper.open_tick - 8)


def test_servo_that_stops_answering_mid_trajectory_waits_for_a_reset(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    trajectory = point_to_point(robot, robot.q_home, robot.q_home + GOAL_OFFSET)
    executor.execute(trajectory)
    _wait(executor, lambda s: (s.progress_s or 0.0) > 0.3)
    emulator.set_silent(3)
    state = _wait(executor, lambda s: s.status is Status.FAULT)
    assert state.fault is not None
    # Silent past the comm timeout mid-run: a lost bus, which waits for a person.
    assert (state.fault.cause, state.fault.servo_id, state.fault.joint) == ("bus_lost", 3, "elbow")
    assert state.fault.comm_code == -3001 and state.fault.needs_reset
    with pytest.raises(DriverNotReady):
        executor.execute(trajectory)
    time.sleep(0.8)  # braking ends; then nothing but recovery attempts
    goals = [emulator.registers(i)["goal_position"] for i in (1, 2, 4, 5)]
    counts = emulator.counts()["sync_write"]
    time.sleep(0.3)
    assert emulator.counts()["sync_write"] == counts
    assert [emulator.registers(i)["goal_position"] for i in (1, 2, 4, 5)] == goals
    assert executor.state().status is Status.FAULT
    emulator.set_silent(3, False)
    # It answers again, but torque does not come back by itself: no goal is
    # written and the driver stays in its fault, however long it waits.
    time.sleep(1.0)
    assert executor.state().status is Status.FAULT
    assert executor.state().fault.cause == "bus_lost"  # type: ignore[union-attr]
    assert emulator.counts()["sync_write"] == counts
    state = executor.reset()
    assert state.status is Status.IDLE, state.fault
    assert state.fault is None and state.last_fault is not None and state.last_fault.servo_id == 3
    # and it works again
    back = point_to_point(robot, np.array(state.q_rad), robot.q_home)
    accepted = executor.execute(back)
    state = executor.wait_idle(accepted.expected_s + 5.0)
    assert state.status is Status.IDLE


def test_a_pulled_cable_leaves_the_arm_limp_until_a_person_resets_it(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    """The daisy chain loses power past servo 2 in the middle of a motion:
    servos 3 to 6 go silent and limp. The driver faults bus_lost; once the
    power is back they answer, but torque stays off, and nothing is written
    to them until a reset, which powers them up again."""
    past = [3, 4, 5, robot.gripper.servo_id]
    trajectory = point_to_point(robot, robot.q_home, robot.q_home + GOAL_OFFSET)
    executor.execute(trajectory)
    _wait(executor, lambda s: (s.progress_s or 0.0) > 0.3)
    emulator.cut_power(past)
    state = _wait(executor, lambda s: s.status is Status.FAULT)
    assert state.fault is not None
    assert (state.fault.cause, state.fault.servo_id, state.fault.needs_reset) == (
        "bus_lost", 3, True)
    assert state.replies is not None and state.replies.late == 0, state.replies
    assert state.replies.lost >= 3, state.replies  # silence: nothing came late
    emulator.restore_power(past)
    time.sleep(1.0)  # they answer again: the driver still waits for a person
    counts = emulator.counts()["sync_write"]
    time.sleep(0.5)
    state = executor.state()
    assert state.status is Status.FAULT and state.fault.cause == "bus_lost"  # type: ignore[union-attr]
    assert emulator.counts()["sync_write"] == counts
    assert [emulator.registers(i)["torque_enable"] for i in past] == [0] * len(past)
    state = executor.reset()
    assert state.status is Status.IDLE, state.fault
    assert [emulator.registers(i)["torque_enable"] for i in past] == [1] * len(past)


def test_overload_stops_and_turns_that_servo_off(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    trajectory = point_to_point(robot, robot.q_home, robot.q_home + GOAL_OFFSET)
    executor.execute(trajectory)
    _wait(executor, lambda s: (s.progress_s or 0.0) > 0.3)
    emulator.set_overload(2)
    state = _wait(executor, lambda s: s.status is Status.FAULT)
    assert state.fault is not None
    assert (state.fault.cause, state.fault.servo_id, state.fault.joint) == (
        "servo_error",
        2,
        "shoulder",
    )
    assert state.fault.errors == ("overload",)
    time.sleep(0.8)
    torque = {i: emulator.registers(i)["torque_enable"] for i in range(1, 7)}
    assert torque == {1: 1, 2: 0, 3: 1, 4: 1, 5: 1, 6: 1}  # the others keep the arm up
    assert json.dumps(executor.state().to_json())  # the report is plain JSON
    assert executor.state().fault.to_json()["needs_reset"] is True  # type: ignore[union-attr]
    emulator.clear_faults()
    time.sleep(1.0)  # four retry periods (0.25 s): a fault that needs a person stays
    state = executor.state()
    assert state.status is Status.FAULT and state.fault is not None
    assert emulator.registers(2)["torque_enable"] == 0
    assert state.servos[1].errors == ()  # the probe keeps the state current
    state = executor.reset()
    assert state.status is Status.IDLE, state.fault
    assert emulator.registers(2)["torque_enable"] == 1
    assert state.last_fault is not None and state.last_fault.errors == ("overload",)


def test_a_reset_while_the_overload_stands_changes_nothing(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    emulator.set_overload(4)
    state = _wait(executor, lambda s: s.status is Status.FAULT)
    assert state.fault is not None and state.fault.needs_reset
    state = executor.reset()
    assert state.status is Status.FAULT and state.fault is not None
    assert state.fault.errors == ("overload",)
    assert emulator.registers(4)["torque_enable"] == 0
    emulator.clear_faults()
    assert executor.reset().status is Status.IDLE
    assert executor.reset().status is Status.IDLE  # idle: nothing to reset


def test_port_that_vanishes_and_comes_back(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    trajectory = point_to_point(robot, robot.q_home, robot.q_home + GOAL_OFFSET)
    executor.execute(trajectory)
    _wait(executor, lambda s: (s.progress_s or 0.0) > 0.3)
    emulator.vanish()
    state = _wait(executor, lambda s: s.status is Status.FAULT)
    assert state.fault is not None
    assert state.fault.cause == "port_lost" and state.fault.servo_id is None
    assert emulator.path in state.fault.message
    time.sleep(0.6)  # retries fail while it is gone
    assert executor.state().status is Status.FAULT
    emulator.reappear()  # a new pty, the same symlink
    state = _wait(executor, lambda s: s.status is Status.IDLE, 5.0)
    assert state.last_fault is not None and state.last_fault.cause == "port_lost"
    back = point_to_point(robot, np.array(state.q_rad), robot.q_home)
    accepted = executor.execute(back)
    state = executor.wait_idle(accepted.expected_s + 5.0)
    assert state.status is Status.IDLE


def test_one_garbled_reply_is_tolerated_many_are_a_fault(
    emulator: EmulatorProcess, executor: Executor
) -> None:
    before = executor.state().comm_errors
    emulator.corrupt_replies(4, 1)
    # Counted, and tolerated. (On a loaded machine a late reply is a
    # communication error too, so more than the one may be counted.)
    state = _wait(executor, lambda s: s.comm_errors > before, 5.0)
    time.sleep(0.2)
    state = executor.state()
    assert state.status is Status.IDLE and state.fault is None
    emulator.corrupt_replies(4, -1)
    state = _wait(executor, lambda s: s.status is Status.FAULT, 5.0)
    assert state.fault is not None and (state.fault.cause, state.fault.servo_id) == (
        "corrupt_reply",
        4,
    )
    emulator.clear_faults()
    _wait(executor, lambda s: s.status is Status.IDLE, 5.0)


def test_driver_without_a_bus_reports_it(robot: Robot, tmp_path) -> None:
    executor = Executor(robot, str(tmp_path / "no-such-port"))
    try:
        state = started(executor)
        assert state.status is Status.FAULT and state.fault is not None
        assert state.fault.cause == "port_lost" and "no-such-port" in state.fault.message
        with pytest.raises(DriverNotReady):
            executor.execute(point_to_point(robot, robot.q_home, robot.q_home))
    finally:
        executor.close()


def test_a_slow_adapter_stretches_the_wait_instead_of_faulting(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    """For a whole motion every reply comes 30 ms late: twice the SDK's own
    reply timeout at these tests' latency timer (15 ms), and three control
    periods. The reads wait longer instead (backing off, then following the
    measured replies), the replies that missed their wait are counted, and
    the motion ends without a fault. With the SDK's fixed timeout every read
    fails and the driver faults once the comm timeout has passed."""
    trajectory = point_to_point(robot, robot.q_home, robot.q_home + GOAL_OFFSET)
    emulator.set_adapter_latency(0.030)
    try:
        accepted = executor.execute(trajectory)
        state = executor.wait_idle(4 * accepted.expected_s + 5.0)
    finally:
        emulator.set_adapter_latency(0.0)
    assert state.status is Status.IDLE, state.fault
    assert state.finished_trajectory_id == accepted.trajectory_id
    replies = state.replies
    assert replies is not None and replies.timeout_s is not None
    assert replies.timeout_s >= 0.030 and replies.lost + replies.late >= 1, replies
    assert replies.ok > 100, replies
    jsonschema.validate({"version": 1, **state.to_json()}, SCHEMAS["state"])  # as published


def test_an_input_voltage_alarm_is_a_lost_bus_that_waits_for_a_reset(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    """The supply dips below the servos' voltage limit mid-motion: the same
    fault as a pulled cable (the arm may have dropped what it held), and
    it stays after the voltage is back, until a person resets it."""
    trajectory = point_to_point(robot, robot.q_home, robot.q_home + GOAL_OFFSET)
    executor.execute(trajectory)
    _wait(executor, lambda s: (s.progress_s or 0.0) > 0.3)
    emulator.set_voltage(4, 5.5)
    state = _wait(executor, lambda s: s.status is Status.FAULT)
    assert state.fault is not None
    assert (state.fault.cause, state.fault.servo_id, state.fault.needs_reset) == (
        "bus_lost", 4, True)
    assert "input_voltage" in state.fault.errors and "supply dipped" in state.fault.message
    emulator.clear_faults()
    time.sleep(0.6)  # two retry periods: it waits for a person
    assert executor.state().status is Status.FAULT
    assert executor.reset().status is Status.IDLE


def test_a_reset_asked_before_the_power_is_back_waits_for_the_servos(
    robot: Robot, emulator: EmulatorProcess, executor: Executor
) -> None:
    """The person presses reset while the daisy chain is still coming back:
    the servos past the break answer only 0.8 s later. The reset keeps
    trying (up to RESET_RETRY_S) and ends idle, every servo powered."""
    past = [3, 4, 5, robot.gripper.servo_id]
    emulator.cut_power(past)
    state = _wait(executor, lambda s: s.status is Status.FAULT)
    assert state.fault is not None and state.fault.cause == "bus_lost"
    back = threading.Timer(0.8, emulator.restore_power, args=(past,))
    back.start()
    try:
        state = executor.reset()
    finally:
        back.join()
    assert state.status is Status.IDLE, state.fault
    assert [emulator.registers(i)["torque_enable"] for i in past] == [1] * len(past)
