"""Closed-form IK: every branch, exact round trips, typed failures, no NaN."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.exceptions import ApproachNotInPlane, BeyondJointLimits, OutOfReach
from planner.ik import IkStatus, solve_ik, solve_ik_batch
from scenes import DEFAULT_ROBOT
from scenes.exceptions import InvalidInput
from scenes.kinematics import fk, grasp_rotation, held_axis, tool_down_rotation
from scenes.model import load_robot

ROBOT = load_robot(DEFAULT_ROBOT)


def _wrapped(delta: np.ndarray) -> np.ndarray:
    return (delta + math.pi) % (2 * math.pi) - math.pi


def _pose_errors(robot, q: np.ndarray, target: np.ndarray, flipped: bool):
    """Position error [m] and orientation error [rad] of a branch."""
    pose = fk(robot, q)
    position_error = float(np.linalg.norm(pose[:3, 3] - target[:3, 3]))
    wanted = target[:3, :3].copy()
    if flipped:  # the q5 + pi twin: tool x and y axes reversed
        wanted[:, :2] *= -1.0
    relative = pose[:3, :3].T @ wanted
    # atan2 of the rotation's sine and cosine: acos near 1 would lose 1e-8.
    sine = np.linalg.norm(relative - relative.T) / (2.0 * math.sqrt(2.0))
    angle = math.atan2(sine, (np.trace(relative) - 1.0) / 2.0)
    return position_error, angle


configurations = st.tuples(
    *[
        st.floats(float(lo), float(hi), allow_nan=False)
        for lo, hi in zip(ROBOT.lower, ROBOT.upper, strict=True)
    ]
)


@settings(max_examples=400, deadline=None)
@given(configurations)
def test_ik_of_fk_contains_q_and_every_branch_reproduces_the_pose(q_tuple):
    q = np.array(q_tuple)
    target = fk(ROBOT, q)
    batch = solve_ik_batch(ROBOT, target[None, :3, 3], target[None, :3, :3])
    assert batch.status[0] == IkStatus.OK
    reachable = batch.reachable[0]
    distance = np.abs(_wrapped(batch.q[0][reachable] - q)).max(axis=1)
    assert distance.min() < 1e-6
    for qb, flipped in zip(
        batch.q[0][reachable], batch.roll_flipped[0][reachable], strict=True
    ):
        position_error, angle_error = _pose_errors(ROBOT, qb, target, bool(flipped))
        assert position_error < 1e-9
        assert angle_error < 1e-9


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-0.25, 0.25),
    st.floats(-0.25, 0.25),
    st.floats(0.0, 0.25),
    st.floats(-math.pi, math.pi),
)
def test_down_targets_never_nan(x, y, z, yaw):
    batch = solve_ik_batch(
        ROBOT, np.array([[x, y, z]]), tool_down_rotation(np.array([yaw]))
    )
    assert np.all(np.isfinite(batch.q))
    target = np.eye(4)
    target[:3, :3], target[:3, 3] = tool_down_rotation(yaw), [x, y, z]
    for qb, flipped in zip(
        batch.q[0][batch.reachable[0]],
        batch.roll_flipped[0][batch.reachable[0]],
        strict=True,
    ):
        position_error, angle_error = _pose_errors(ROBOT, qb, target, bool(flipped))
        assert position_error < 1e-9
        assert angle_error < 1e-9


def test_eight_branches_with_reach_over_and_roll_twin():
    q = np.array([0.3, 1.2, -0.8, 0.9, 0.4])
    target = fk(ROBOT, q)
    batch = solve_ik_batch(ROBOT, target[None, :3, 3], target[None, :3, :3])
    assert batch.q.shape == (1, 8, 5)
    assert batch.reachable[0].all()
    q1 = np.sort(np.unique(np.round(batch.q[0, :, 0], 9)))
    assert np.allclose(q1, sorted([0.3, 0.3 - math.pi]))
    assert sorted(np.round(np.abs(batch.q[0, :, 2]), 9)) == [0.8] * 8
    assert batch.roll_flipped[0].sum() == 4
    # Sorted: within limits first, nearest the reference (home) first.
    within = batch.within_limits[0]
    assert not np.any(within[1:] & ~within[:-1])
    d = np.sum((batch.q[0][within] - ROBOT.q_home) ** 2, axis=1)
    assert np.all(np.diff(d) >= 0)


def test_reach_over_branch_for_cells_behind_the_base(scene):
    # (1, 5) lies behind the base: q1 = pi is beyond the base limit, so the
    # only way there is the reach-over branch q1 = 0 reaching backwards.
    solutions = solve_ik(scene.robot, scene.grasp_position((1, 5)))
    assert len(solutions) == 1
    assert solutions[0].q[0] == pytest.approx(0.0, abs=1e-12)
    assert solutions[0].q[1] > math.pi / 2


def test_sorted_by_reference():
    q = np.array([0.3, 1.2, -0.8, 0.9, 0.4])
    target = fk(ROBOT, q)
    best = solve_ik(ROBOT, target[:3, 3], target[:3, :3], q_ref=q)[0]
    assert np.allclose(best.q, q, atol=1e-9)


def test_on_base_axis_uses_approach_then_reference():
    # Tool vertical on the base axis: base yaw is free, taken from q_ref.
    batch = solve_ik_batch(
        ROBOT, np.array([[0.0, 0.0, 0.20]]), None, q_ref=np.array([0.4, 1.0, 0.0, 0.0, 0.0])
    )
    assert np.all(np.isfinite(batch.q))
    assert np.isclose(batch.q[0, 0, 0], 0.4) or np.isclose(batch.q[0, 0, 0], 0.4 - math.pi)
    assert batch.reachable[0].any()


def test_fully_stretched_is_finite_and_exact():
    q = np.array([0.2, 0.6, 0.0, 0.3, 0.0])
    target = fk(ROBOT, q)
    batch = solve_ik_batch(ROBOT, target[None, :3, 3], target[None, :3, :3])
    assert np.all(np.isfinite(batch.q))
    assert batch.reachable[0].any()
    assert np.abs(batch.q[0][batch.reachable[0], 2]).max() < 1e-6


def test_out_of_reach_says_how_far():
    with pytest.raises(OutOfReach) as info:
        solve_ik(ROBOT, np.array([0.5, 0.0, 0.065]))
    assert info.value.wrist_distance > info.value.reach_max
    assert info.value.reach_max == pytest.approx(0.296)
    assert "too far" in str(info.value)


def test_beyond_limits_names_the_joint(scene):
    with pytest.raises(BeyondJointLimits) as info:
        solve_ik(ROBOT, scene.grasp_position((7, 5)))
    assert info.value.joint == "elbow"
    assert abs(info.value.value) > info.value.upper


def test_approach_out_of_plane():
    rotation = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    with pytest.raises(ApproachNotInPlane) as info:
        solve_ik(ROBOT, np.array([0.2, 0.0, 0.1]), rotation)
    assert info.value.out_of_plane == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("position", "rotation"),
    [
        ([0.2, math.nan, 0.1], None),
        ([0.2, math.inf, 0.1], None),
        ([0.2, 0.1], None),
        ([0.2, 0.0, 0.1], np.eye(3) * 2.0),
        ([0.2, 0.0, 0.1], np.diag([1.0, 1.0, -1.0])),
        ([0.2, 0.0, 0.1], np.full((3, 3), math.nan)),
        ([0.2, 0.0, 0.1], np.eye(2)),
    ],
)
def test_bad_input(position, rotation):
    with pytest.raises(InvalidInput):
        solve_ik(ROBOT, np.array(position), rotation)


def test_batch_statuses(scene):
    positions = np.array(
        [scene.grasp_position((1, 1)), [0.6, 0.0, 0.0], scene.grasp_position((6, 5))]
    )
    batch = solve_ik_batch(ROBOT, positions)
    assert batch.status.tolist() == [
        IkStatus.OK,
        IkStatus.OUT_OF_REACH,
        IkStatus.BEYOND_LIMITS,
    ]
    assert batch.q.shape == (3, 4, 5)


@settings(max_examples=300, deadline=None)
@given(
    st.floats(-0.26, 0.26),
    st.floats(-0.26, 0.26),
    st.floats(0.0, 0.2),
    st.floats(-math.radians(45.0), math.radians(45.0)),
)
def test_tilted_grasps_round_trip_through_fk_on_every_branch(x, y, z, tilt):
    # A tilted grasp: the approach axis leans in the arm's vertical plane,
    # the fingers close horizontally. Every branch the IK gives (both base
    # yaws, both elbows, the roll twin; within the limits or not) is the
    # grasp's pose, to 1e-9.
    if math.hypot(x, y) < 1e-3:
        return  # on the base axis a tilt has no plane (InvalidInput, tested below)
    position = np.array([x, y, z])
    rotation = grasp_rotation(position, tilt)
    target = np.eye(4)
    target[:3, :3], target[:3, 3] = rotation, position
    batch = solve_ik_batch(ROBOT, position[None], rotation[None])
    assert batch.status[0] != IkStatus.APPROACH_NOT_IN_PLANE
    assert np.all(np.isfinite(batch.q))
    reachable = batch.reachable[0]
    assert reachable.any() == (batch.status[0] != IkStatus.OUT_OF_REACH)
    for qb, flipped in zip(batch.q[0][reachable], batch.roll_flipped[0][reachable],
                           strict=True):
        position_error, angle_error = _pose_errors(ROBOT, qb, target, bool(flipped))
        assert position_error < 1e-9
        assert angle_error < 1e-9
        pose = fk(ROBOT, qb)
        assert abs(pose[2, 0]) < 1e-9  # the closing direction (tool x) is horizontal
        assert math.acos(np.clip(-pose[2, 2], -1.0, 1.0)) == pytest.approx(abs(tilt), abs=1e-7)


def test_a_tilted_grasp_leans_the_way_its_sign_says():
    position = np.array([0.08, 0.06, 0.065])
    outward = position[:2] / np.linalg.norm(position[:2])
    for tilt in (0.3, -0.3):
        approach = grasp_rotation(position, tilt)[:, 2]
        assert math.copysign(1.0, float(approach[:2] @ outward)) == math.copysign(1.0, tilt)
        assert held_axis(tilt) @ grasp_rotation(position, tilt).T @ [0, 0, -1.0] == \
            pytest.approx(1.0)
    assert np.allclose(grasp_rotation(position, 0.0),
                       tool_down_rotation(math.atan2(position[1], position[0]) + math.pi / 2))
    with pytest.raises(InvalidInput, match="base axis"):
        grasp_rotation(np.array([0.0, 0.0, 0.1]), 0.2)


def test_tilted_ik_failures_are_typed(scene):
    # Too far even tilted: out of reach; (5, 6) next to the base: beyond a limit.
    far = np.array([0.6, 0.0, 0.065])
    with pytest.raises(OutOfReach):
        solve_ik(ROBOT, far, grasp_rotation(far, 0.4))
    near = scene.grasp_position((5, 6))
    with pytest.raises(BeyondJointLimits):
        solve_ik(ROBOT, near, grasp_rotation(near, -math.radians(25.0)))
