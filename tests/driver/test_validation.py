"""Trajectory validation (every rejection path) and sampling between samples."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driver.exceptions import (
    GripperEventWhileMoving,
    JointLimitExceeded,
    KinematicLimitExceeded,
    NonFiniteValue,
    NotAtRest,
    StartTooFar,
    TickLimitExceeded,
    TimeNotIncreasing,
    TrajectoryRejected,
    TrajectoryShapeError,
)
from driver.moves import chain, point_to_point, quintic_duration
from driver.validation import ValidationOptions, validate_trajectory
from scenes.model import Robot
from scenes.trajectory import GripperEvent, Trajectory

pytestmark = pytest.mark.timeout(60)


def _move(robot: Robot, dq: list[float]) -> Trajectory:
    return point_to_point(robot, robot.q_home, robot.q_home + np.array(dq))


def _with(trajectory: Trajectory, **changes: object) -> Trajectory:
    return dataclasses.replace(trajectory, **changes)


def test_a_move_within_limits_passes_and_samples_reproduce_it(robot: Robot) -> None:
    trajectory = _move(robot, [0.8, -0.4, 0.5, 0.3, -1.0])
    plan = validate_trajectory(robot, trajectory, robot.q_home)
    assert plan.duration_s == pytest.approx(trajectory.t[-1])
    for k in (0, 7, 50, len(trajectory.t) - 1):
        q, qd, qdd = plan.sample(float(trajectory.t[k]))
        np.testing.assert_allclose(q, trajectory.q[k], atol=1e-12)
        np.testing.assert_allclose(qd, trajectory.qd[k], atol=1e-9)
        np.testing.assert_allclose(qdd, trajectory.qdd[k], atol=1e-9)


def test_sampling_is_exact_for_a_quintic_between_coarse_samples(robot: Robot) -> None:
    q_goal = robot.q_home + np.array([0.5, 0.2, -0.3, 0.1, 0.4])
    coarse = point_to_point(robot, robot.q_home, q_goal, rate_hz=5.0)
    fine = point_to_point(robot, robot.q_home, q_goal, duration_s=coarse.t[-1], rate_hz=1000.0)
    plan = validate_trajectory(robot, coarse, robot.q_home)
    for k in range(0, len(fine.t), 37):
        q, qd, qdd = plan.sample(float(fine.t[k]))
        np.testing.assert_allclose(q, fine.q[k], atol=1e-12)
        np.testing.assert_allclose(qd, fine.qd[k], atol=1e-10)
        np.testing.assert_allclose(qdd, fine.qdd[k], atol=1e-8)


def test_time_may_start_anywhere(robot: Robot) -> None:
    trajectory = _move(robot, [0.3, 0, 0, 0, 0])
    shifted = _with(
        trajectory, t=trajectory.t + 5.0, gripper=(GripperEvent(5.0 + trajectory.t[-1], "close"),)
    )
    plan = validate_trajectory(robot, shifted, robot.q_home)
    assert plan.t[0] == 0.0 and plan.gripper[0].t_s == pytest.approx(trajectory.t[-1])


def _rejections(robot: Robot) -> list[tuple[str, Trajectory, type[TrajectoryRejected], dict]]:
    base = _move(robot, [0.6, 0.3, -0.4, 0.2, 0.5])
    n = len(base.t)
    q_nan = base.q.copy()
    q_nan[10, 2] = np.nan
    t_back = base.t.copy()
    t_back[20] = t_back[18]
    q_far = base.q.copy()
    q_far[:, 0] += 2.2  # base yaw beyond +2.6599
    shoulder_low = np.tile(robot.q_home, (n, 1))
    shoulder_low[:, 1] = -0.32  # inside the joint limit (-0.345), below tick 825
    fast = chain(robot, [robot.q_home, robot.q_home + [1.5, 0, 0, 0, 0]], durations_s=[0.5])
    jump = base.q.copy()
    jump[30:, 4] += 0.2
    steps = base.qdd.copy()
    # an acceleration step: 3 x the jerk limit over one 10 ms sample, beyond its 50 % slack
    steps[40:, 0] += 3.0 * robot.jerk[0] * (base.t[41] - base.t[40])
    moving_end = base.qd.copy()
    moving_end[-1, 3] = 0.5
    return [
        (
            "wrong joint count",
            _with(
                base,
                joint_names=base.joint_names[:4],
                q=base.q[:, :4],
                qd=base.qd[:, :4],
                qdd=base.qdd[:, :4],
            ),
            TrajectoryShapeError,
            {"field": "joint_names"},
        ),
        (
            "wrong joint names",
            _with(base, joint_names=tuple(reversed(base.joint_names))),
            TrajectoryShapeError,
            {"field": "joint_names"},
        ),
        ("wrong array shape", _with(base, qd=base.qd[:-1]), TrajectoryShapeError, {"field": "qd"}),
        (
            "NaN",
            _with(base, q=q_nan),
            NonFiniteValue,
            {"field": "q", "sample": 10, "joint": "elbow"},
        ),
        (
            "inf time",
            _with(base, t=np.where(np.arange(n) == 5, np.inf, base.t)),
            NonFiniteValue,
            {"field": "t", "sample": 5},
        ),
        ("time going backwards", _with(base, t=t_back), TimeNotIncreasing, {"sample": 20}),
        ("beyond a joint limit", _with(base, q=q_far), JointLimitExceeded, {"joint": "base_yaw"}),
        (
            "beyond a tick limit",
            _with(base, q=shoulder_low, qd=0 * shoulder_low, qdd=0 * shoulder_low),
            TickLimitExceeded,
            {"joint": "shoulder", "servo_id": 2, "tick_min": 825},
        ),
        ("too fast", fast, KinematicLimitExceeded, {"quantity": "velocity", "joint": "base_yaw"}),
        (
            "a jump mid-way",
            _with(base, q=jump),
            KinematicLimitExceeded,
            {"quantity": "implied_velocity", "joint": "wrist_roll", "sample": 29},
        ),
        (
            "acceleration step",
            _with(base, qdd=steps),
            KinematicLimitExceeded,
            {"quantity": "jerk", "joint": "base_yaw", "sample": 39},
        ),
        (
            "moving at the end",
            _with(base, qd=moving_end),
            NotAtRest,
            {"where": "end", "joint": "wrist_pitch"},
        ),
        (
            "gripper while moving",
            _with(base, gripper=(GripperEvent(base.t[n // 2], "close"),)),
            GripperEventWhileMoving,
            {},
        ),
        (
            "gripper after the end",
            _with(base, gripper=(GripperEvent(base.t[-1] + 1, "open"),)),
            TrajectoryShapeError,
            {"field": "gripper"},
        ),
        (
            "jump at the start",
            _with(base, q=base.q + np.array([0, 0, 0.05, 0, 0])),
            StartTooFar,
            {"joint": "elbow"},
        ),
    ]


@pytest.mark.parametrize("case", range(15), ids=lambda i: f"case{i}")
def test_every_rejection_is_typed_and_names_the_culprit(robot: Robot, case: int) -> None:
    name, trajectory, error_type, detail = _rejections(robot)[case]
    with pytest.raises(error_type) as caught:
        validate_trajectory(robot, trajectory, robot.q_home)
    for key, value in detail.items():
        assert getattr(caught.value, key) == value, (name, key)
    assert caught.value.detail()  # plain data for the transport edge


def test_acceleration_over_the_limit_is_rejected(robot: Robot) -> None:
    base = _move(robot, [0.6, 0, 0, 0, 0])
    qdd = base.qdd.copy()
    qdd[25, 0] = robot.acceleration[0] * 1.05  # tolerance 2 %
    options = ValidationOptions(jerk_tolerance=None)
    with pytest.raises(KinematicLimitExceeded) as caught:
        validate_trajectory(robot, _with(base, qdd=qdd), robot.q_home, options)
    assert (caught.value.quantity, caught.value.sample) == ("acceleration", 25)
    assert caught.value.limit == pytest.approx(robot.acceleration[0] * 1.02)


def test_start_tolerance_is_per_joint(robot: Robot) -> None:
    trajectory = _move(robot, [0.2, 0, 0, 0, 0])
    validate_trajectory(robot, trajectory, robot.q_home + 0.034)
    with pytest.raises(StartTooFar) as caught:
        validate_trajectory(robot, trajectory, robot.q_home + np.array([0, 0, 0, -0.036, 0]))
    assert caught.value.joint == "wrist_pitch" and caught.value.tolerance == 0.035


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5), st.integers(0, 2**31))
def test_any_quintic_within_the_limits_is_accepted(fractions: list[float], seed: int) -> None:
    from scenes import DEFAULT_ROBOT
    from scenes.model import load_robot

    robot = load_robot(DEFAULT_ROBOT)
    goal = robot.lower + np.array(fractions) * (robot.upper - robot.lower)
    trajectory = point_to_point(robot, robot.q_home, goal)
    plan = validate_trajectory(robot, trajectory, robot.q_home)
    assert plan.duration_s == pytest.approx(quintic_duration(robot, robot.q_home, goal), abs=0.011)
    rng = np.random.default_rng(seed)
    for t in rng.uniform(0, plan.duration_s, 20):
        q, _, _ = plan.sample(float(t))
        assert np.all(q >= robot.lower - 1e-9) and np.all(q <= robot.upper + 1e-9)
