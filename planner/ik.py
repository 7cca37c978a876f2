"""Closed-form inverse kinematics of the 5-DOF arm, every branch, vectorized.

The arm is a base yaw q1 followed by a planar 3R chain (q2, q3, q4) in the
vertical plane at angle q1, then a wrist roll q5 about the tool axis. For a
target tool pose this gives up to eight branches:

* base yaw: q1 = atan2(y, x) and the reach-over q1 + pi (the planar chain
  then reaches backwards, over the base);
* elbow: q3 = ±acos(...) (up and down);
* wrist roll: q5 and q5 + pi, the same grasp for a symmetric gripper.

Each angle is then wrapped by 2 pi into its joint window where possible. The
target's approach axis (tool z) must lie in the arm's vertical plane; the
pitch sum q2 + q3 + q4 follows from it, and the tool points straight down
exactly when that sum is 0. Everything is computed with numpy over a batch
of targets at once, with no division that can produce NaN.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from planner import constants
from planner.exceptions import ApproachNotInPlane, BeyondJointLimits, OutOfReach
from scenes.exceptions import ConfigError, InvalidInput
from scenes.model import Robot

__all__ = ["IkBatch", "IkSolution", "IkStatus", "solve_ik", "solve_ik_batch"]

TWO_PI = 2.0 * math.pi


class IkStatus(enum.IntEnum):
    """Outcome of IK for one target."""

    OK = 0
    """At least one branch reaches the pose within the joint limits."""
    BEYOND_LIMITS = 1
    """Branches reach the pose, but each violates some joint limit."""
    OUT_OF_REACH = 2
    """The wrist centre is farther (or nearer) than the arm can reach."""
    APPROACH_NOT_IN_PLANE = 3
    """The approach axis leaves the arm's vertical plane."""


@dataclass(frozen=True)
class IkBatch:
    """Every branch for a batch of N targets, sorted per target.

    Within a target, reachable within-limit branches come first, then
    reachable ones beyond a limit, then unreachable ones; each group by
    distance to the reference configuration.

    Attributes:
        q: Branch configurations, shape (N, B, dof) [rad].
        reachable: The branch reproduces the pose, shape (N, B).
        within_limits: Reachable and inside the joint limits, shape (N, B).
        roll_flipped: The branch is the q5 + pi twin, shape (N, B).
        status: Per-target outcome (IkStatus values), shape (N,).
        wrist_distance: Shoulder to wrist centre, shape (N,) [m].
    """

    q: np.ndarray
    reachable: np.ndarray
    within_limits: np.ndarray
    roll_flipped: np.ndarray
    status: np.ndarray
    wrist_distance: np.ndarray


@dataclass(frozen=True)
class IkSolution:
    """One branch for one target."""

    q: np.ndarray
    within_limits: bool
    roll_flipped: bool


@dataclass(frozen=True)
class _Arm:
    """The lengths the closed form needs, checked against the DH table."""

    base_z: float
    a2: float
    a3: float
    wrist_to_tool: float  # d5 + tool length [m]

    @classmethod
    def of(cls, robot: Robot) -> _Arm:
        expected_alpha = (0.0, math.pi / 2, 0.0, 0.0, math.pi / 2)
        joints = robot.joints
        shape_ok = (
            robot.dof == 5
            and all(
                abs(j.alpha_rad - a) < 1e-12
                for j, a in zip(joints, expected_alpha, strict=True)
            )
            and all(abs(j.d_m) < 1e-15 for j in joints[:4])
            and abs(joints[0].a_m) < 1e-15
            and abs(joints[1].a_m) < 1e-15
            and abs(joints[4].a_m) < 1e-15
            and joints[2].a_m > 0.0
            and joints[3].a_m > 0.0
        )
        if not shape_ok:
            raise ConfigError(
                robot.source,
                "joints",
                "closed-form IK needs the yaw + planar 3R + roll structure "
                "(alpha = 0, pi/2, 0, 0, pi/2; only a2, a3 and d5 non-zero)",
            )
        return cls(
            robot.base_z_m, joints[2].a_m, joints[3].a_m, joints[4].d_m + robot.tool_z_m
        )


def _check_targets(
    position: np.ndarray, rotation: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None]:
    position = np.asarray(position, dtype=float)
    if position.ndim != 2 or position.shape[1] != 3:
        raise InvalidInput("position", f"must have shape (N, 3), got {position.shape}")
    if not np.all(np.isfinite(position)):
        raise InvalidInput("position", "must be finite (no NaN or inf)")
    if rotation is None:
        return position, None
    rotation = np.asarray(rotation, dtype=float)
    if rotation.shape != (position.shape[0], 3, 3):
        raise InvalidInput(
            "rotation", f"must have shape ({position.shape[0]}, 3, 3), got {rotation.shape}"
        )
    if not np.all(np.isfinite(rotation)):
        raise InvalidInput("rotation", "must be finite (no NaN or inf)")
    gram = np.matmul(rotation.transpose(0, 2, 1), rotation)
    gram -= np.eye(3)
    c0, c1, c2 = rotation[:, :, 0], rotation[:, :, 1], rotation[:, :, 2]
    det = (
        c2[:, 0] * (c0[:, 1] * c1[:, 2] - c0[:, 2] * c1[:, 1])
        + c2[:, 1] * (c0[:, 2] * c1[:, 0] - c0[:, 0] * c1[:, 2])
        + c2[:, 2] * (c0[:, 0] * c1[:, 1] - c0[:, 1] * c1[:, 0])
    )
    if np.abs(gram).max(initial=0.0) > constants.ROTATION_TOL or np.any(det < 0.0):
        raise InvalidInput("rotation", "must be a proper rotation matrix")
    return position, rotation


def _wrap_into(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Shift each angle by a multiple of 2 pi to the nearest of its window
    (in place: this runs on every branch of every target)."""
    turns = q - 0.5 * (lower + upper)
    turns *= 1.0 / TWO_PI
    np.rint(turns, out=turns)
    turns *= TWO_PI
    q -= turns
    return q


def solve_ik_batch(
    robot: Robot,
    position: np.ndarray,
    rotation: np.ndarray | None = None,
    q_ref: np.ndarray | None = None,
    roll_symmetric: bool = True,
) -> IkBatch:
    """All IK branches for N targets.

    Args:
        robot: The arm.
        position: Tool-tip positions in the base-plate frame, shape (N, 3) [m].
        rotation: Tool rotations, shape (N, 3, 3). None: the tool points
            straight down and its yaw is free (q5 is taken from ``q_ref``).
        q_ref: Reference configuration(s), shape (dof,) or (N, dof) [rad], for
            sorting and for the free yaw; default the home configuration.
        roll_symmetric: Also return the q5 + pi twin of every branch (only
            with a given rotation: a free yaw has no twin).

    Returns:
        The branches, shape (N, B, dof) with B = 8 (4 with a free yaw or
        without the roll twin).

    Raises:
        InvalidInput: Malformed positions, rotations or reference.
    """
    arm = _Arm.of(robot)
    position, rotation = _check_targets(position, rotation)
    n = position.shape[0]
    q_ref = np.broadcast_to(
        robot.q_home if q_ref is None else np.asarray(q_ref, dtype=float), (n, robot.dof)
    )
    if not np.all(np.isfinite(q_ref)):
        raise InvalidInput("q_ref", "must be finite")
    px, py, pz = position.T

    # Approach axis (tool z) in the base frame.
    if rotation is None:
        ax, ay = np.zeros(n), np.zeros(n)
    else:
        ax, ay = rotation[:, 0, 2], rotation[:, 1, 2]
    horizontal = np.hypot(px, py)
    approach_h = np.hypot(ax, ay)
    # The vertical plane: through the tool position, or on the base axis
    # through the approach, or (tool vertical on the axis) the reference yaw.
    theta = np.where(
        horizontal > constants.AXIS_EPS_M,
        np.arctan2(py, px),
        np.where(approach_h > constants.AXIS_EPS_M, np.arctan2(ay, ax), q_ref[:, 0]),
    )
    out_of_plane = -ax * np.sin(theta) + ay * np.cos(theta)

    q1 = np.stack([theta, theta + math.pi], axis=1)  # (n, 2)
    c1, s1 = np.cos(q1), np.sin(q1)
    if rotation is None:
        pitch = np.zeros((n, 2))
        q5 = np.repeat(q_ref[:, 4:5], 2, axis=1)
    else:
        # Rotation in frame 1: R1 = Rz(q1)^T R; pitch q234 from its third
        # column, roll q5 from its second row (no division by cos q5).
        r = rotation[:, None, :, :]
        r1_02 = c1 * r[..., 0, 2] + s1 * r[..., 1, 2]
        r1_10 = -s1 * r[..., 0, 0] + c1 * r[..., 1, 0]
        r1_11 = -s1 * r[..., 0, 1] + c1 * r[..., 1, 1]
        pitch = np.arctan2(r1_02, -r[..., 2, 2])
        q5 = np.arctan2(-r1_10, -r1_11)

    # Planar 2R problem for the wrist centre, in the arm's plane.
    x_plane = c1 * px[:, None] + s1 * py[:, None]
    z_plane = pz[:, None] - arm.base_z
    xw = x_plane - np.sin(pitch) * arm.wrist_to_tool
    zw = z_plane + np.cos(pitch) * arm.wrist_to_tool
    d2 = xw * xw + zw * zw
    a2, a3 = arm.a2, arm.a3
    reach_max, reach_min = a2 + a3, abs(a2 - a3)
    cos3 = (d2 - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
    reach_ok = np.abs(cos3) <= 1.0 + constants.IK_REACH_TOL
    # sin^2 from the factored form: well conditioned near stretch and fold.
    d = np.sqrt(d2)
    sin3_sq = (reach_max - d) * (reach_max + d) * (d - reach_min) * (d + reach_min)
    sin3 = np.sqrt(np.clip(sin3_sq, 0.0, None)) / (2.0 * a2 * a3)
    cos3 = np.clip(cos3, -1.0, 1.0)

    elbow = np.array([1.0, -1.0])
    q3 = np.arctan2(elbow[None, None, :] * sin3[..., None], cos3[..., None])  # (n,2,2)
    q2 = np.arctan2(zw, xw)[..., None] - np.arctan2(a3 * np.sin(q3), a2 + a3 * np.cos(q3))
    q4 = pitch[..., None] - q2 - q3
    shape = q3.shape
    q1b = np.broadcast_to(q1[..., None], shape)
    q5b = np.broadcast_to(q5[..., None], shape)
    branches = [np.stack([q1b, q2, q3, q4, q5b], axis=-1).reshape(n, 4, 5)]
    flipped = [np.zeros((n, 4), dtype=bool)]
    if roll_symmetric and rotation is not None:
        twin = branches[0].copy()
        twin[..., 4] += math.pi
        branches.append(twin)
        flipped.append(np.ones((n, 4), dtype=bool))
    q = np.concatenate(branches, axis=1)
    roll_flipped = np.concatenate(flipped, axis=1)
    lower, upper = robot.lower, robot.upper
    q = _wrap_into(q, lower, upper)

    in_plane = np.abs(out_of_plane) <= constants.IK_PLANE_TOL
    reachable_branch = np.tile(np.repeat(reach_ok, 2, axis=1), (1, q.shape[1] // 4))
    reachable = reachable_branch & in_plane[:, None]
    tol = constants.IK_LIMIT_TOL_RAD
    inside = ((q >= lower - tol) & (q <= upper + tol)).all(axis=-1)
    within = reachable & inside

    delta = q - q_ref[:, None, :]
    delta *= delta
    distance = delta.sum(axis=-1)
    key = distance + 1e3 * (~within) + 1e6 * (~reachable)
    order = np.argsort(key, axis=1, kind="stable")
    take = np.take_along_axis
    status = np.full(n, IkStatus.OK, dtype=np.int8)
    status[~np.any(within, axis=1)] = IkStatus.BEYOND_LIMITS
    status[~np.any(reachable_branch, axis=1)] = IkStatus.OUT_OF_REACH
    status[~in_plane] = IkStatus.APPROACH_NOT_IN_PLANE
    wrist_distance = np.min(d, axis=1)
    return IkBatch(
        q=take(q, order[..., None], axis=1),
        reachable=take(reachable, order, axis=1),
        within_limits=take(within, order, axis=1),
        roll_flipped=take(roll_flipped, order, axis=1),
        status=status,
        wrist_distance=wrist_distance,
    )


def solve_ik(
    robot: Robot,
    position: np.ndarray,
    rotation: np.ndarray | None = None,
    q_ref: np.ndarray | None = None,
    roll_symmetric: bool = True,
    include_beyond_limits: bool = False,
) -> list[IkSolution]:
    """IK branches for one target, best first.

    Args:
        robot: The arm.
        position: Tool-tip position, shape (3,) [m].
        rotation: Tool rotation, shape (3, 3); None: pointing down, yaw free.
        q_ref: Reference configuration for sorting, shape (dof,) [rad].
        roll_symmetric: Also return the q5 + pi twins.
        include_beyond_limits: Also return the reachable branches that violate
            a joint limit (marked ``within_limits=False``), after the others.

    Returns:
        The branches (at least one within limits).

    Raises:
        OutOfReach: The wrist centre cannot be reached.
        ApproachNotInPlane: The approach axis leaves the arm's plane.
        BeyondJointLimits: Every branch violates a limit (names the joint of
            the branch that violates least).
        InvalidInput: Malformed input.
    """
    position = np.asarray(position, dtype=float)
    if position.shape != (3,):
        raise InvalidInput("position", f"must be 3 numbers, got shape {position.shape}")
    rotations = None if rotation is None else np.asarray(rotation, dtype=float)[None]
    if rotations is not None and rotations.shape != (1, 3, 3):
        raise InvalidInput("rotation", f"must be 3x3, got shape {rotations.shape[1:]}")
    batch = solve_ik_batch(robot, position[None], rotations, q_ref, roll_symmetric)
    status = IkStatus(int(batch.status[0]))
    if status is IkStatus.APPROACH_NOT_IN_PLANE:
        assert rotations is not None  # only a given rotation can leave the plane
        approach = rotations[0][:, 2]
        normal = np.array([-position[1], position[0], 0.0])
        norm = np.linalg.norm(normal)
        out = (
            float(approach @ normal / norm) if norm > 0 else float(np.hypot(*approach[:2]))
        )
        raise ApproachNotInPlane(position, approach, out)
    if status is IkStatus.OUT_OF_REACH:
        arm = _Arm.of(robot)
        raise OutOfReach(
            position, batch.wrist_distance[0], abs(arm.a2 - arm.a3), arm.a2 + arm.a3
        )
    keep = batch.reachable[0] if include_beyond_limits else batch.within_limits[0]
    if status is IkStatus.BEYOND_LIMITS:
        q = batch.q[0][batch.reachable[0]]
        excess = np.maximum(robot.lower - q, q - robot.upper)  # (b, dof)
        best = int(np.argmin(np.max(excess, axis=1)))
        joint = int(np.argmax(excess[best]))
        raise BeyondJointLimits(
            robot.joint_names[joint],
            q[best, joint],
            robot.lower[joint],
            robot.upper[joint],
            branches=len(q),
        )
    return [
        IkSolution(q.copy(), bool(w), bool(f))
        for q, w, f in zip(
            batch.q[0][keep],
            batch.within_limits[0][keep],
            batch.roll_flipped[0][keep],
            strict=True,
        )
    ]
