"""Forward kinematics from the DH table, for numpy and for CasADi.

A transform is held as a 3x4 nested list of entries (the last row is always
0 0 0 1). Entries are Python floats where the DH table makes them constant,
and CasADi expressions where they depend on q: :func:`frame_chain` gives the
symbolic FK the optimizer differentiates (:mod:`planner.symbolic`), keeping
constant zeros and ones out of its expressions. The batched numeric FK
(:func:`frames`, :func:`fk`) multiplies the same factors as 4x4 arrays, one
``matmul`` per joint (entry by entry in Python it cost 0.5 ms a call, 3 ms
of a 25 ms plan); a test holds the two equal. Pinocchio is built from the
same constant DH factors in :mod:`scenes.dynamics`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from scenes.exceptions import InvalidInput
from scenes.model import Robot

__all__ = [
    "dh_constant",
    "fk",
    "frame_chain",
    "frames",
    "grasp_rotation",
    "held_axis",
    "held_tilt",
    "tool_down_rotation",
]

Entry = Any  # float | np.ndarray | casadi.SX | casadi.MX
Transform = list[list[Entry]]


def _exact(value: float) -> float:
    """Snap cos/sin of the DH angles to exact 0 and ±1 (cos(pi/2) = 6e-17)."""
    for exact in (0.0, 1.0, -1.0):
        if abs(value - exact) < 1e-15:
            return exact
    return value


def _mul(x: Entry, y: Entry) -> Entry:
    """Entry product that keeps constant zeros and ones out of expressions."""
    if isinstance(x, float):
        if x == 0.0:
            return 0.0
        if x == 1.0:
            return y
    if isinstance(y, float):
        if y == 0.0:
            return 0.0
        if y == 1.0:
            return x
    return x * y


def _add(x: Entry, y: Entry) -> Entry:
    if isinstance(x, float) and x == 0.0:
        return y
    if isinstance(y, float) and y == 0.0:
        return x
    return x + y


def _compose(a: Transform, b: Transform) -> Transform:
    """The product a @ b of two homogeneous transforms."""
    out: Transform = []
    for row in range(3):
        entries = []
        for col in range(4):
            total: Entry = a[row][3] if col == 3 else 0.0
            for k in range(3):
                total = _add(total, _mul(a[row][k], b[k][col]))
            entries.append(total)
        out.append(entries)
    return out


def dh_constant(a_m: float, alpha_rad: float, d_m: float) -> Transform:
    """RotX(alpha) TransX(a) TransZ(d): the joint placement of a DH row.

    A modified DH row is RotX(alpha) TransX(a) RotZ(theta) TransZ(d), and
    RotZ(theta) commutes with TransZ(d), so the row is this constant
    placement followed by the joint's rotation about its z axis.
    """
    ca, sa = _exact(math.cos(alpha_rad)), _exact(math.sin(alpha_rad))
    return [
        [1.0, 0.0, 0.0, float(a_m)],
        [0.0, ca, -sa, _exact(-sa * d_m)],
        [0.0, sa, ca, _exact(ca * d_m)],
    ]


def _rot_z(c: Entry, s: Entry) -> Transform:
    return [[c, _mul(-1.0, s), 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]


def _trans_z(z_m: float) -> Transform:
    return [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, float(z_m)]]


def frame_chain(
    robot: Robot, cos_q: Sequence[Entry], sin_q: Sequence[Entry]
) -> list[Transform]:
    """Frames of the chain in the base-plate frame, for any entry type.

    Args:
        robot: The arm.
        cos_q: cos(q_i) per joint (floats, arrays or CasADi expressions).
        sin_q: sin(q_i) per joint.

    Returns:
        dof + 2 transforms: the base plate (identity), each joint's frame
        1..dof, and the tool tip.
    """
    current = _trans_z(0.0)
    out = [current]
    current = _trans_z(robot.base_z_m)
    for joint, c, s in zip(robot.joints, cos_q, sin_q, strict=True):
        current = _compose(current, dh_constant(joint.a_m, joint.alpha_rad, joint.d_m))
        current = _compose(current, _rot_z(c, s))
        out.append(current)
    out.append(_compose(current, _trans_z(robot.tool_z_m)))
    return out


def _array(transform: Transform) -> np.ndarray:
    """A constant transform as a 4x4 array."""
    return np.vstack([np.array(transform, dtype=float), [0.0, 0.0, 0.0, 1.0]])


def _q_array(robot: Robot, q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (robot.dof,):
        raise ValueError(f"q must have shape (..., {robot.dof}), got {q.shape}")
    return q


def frames(robot: Robot, q: np.ndarray) -> np.ndarray:
    """All frames of the chain, batched: :func:`frame_chain` in numpy.

    Args:
        q: Configurations, shape (..., dof) [rad].

    Returns:
        Shape (..., dof + 2, 4, 4): base plate, joint frames 1..dof, tool.
    """
    q = _q_array(robot, q)
    out = np.zeros((*q.shape[:-1], robot.dof + 2, 4, 4))
    out[..., 0, :, :] = np.eye(4)
    rot_z = np.zeros((*q.shape[:-1], 4, 4))
    rot_z[..., 2, 2] = rot_z[..., 3, 3] = 1.0
    current = _array(_trans_z(robot.base_z_m))
    for index, joint in enumerate(robot.joints):
        c, s = np.cos(q[..., index]), np.sin(q[..., index])
        rot_z[..., 0, 0], rot_z[..., 0, 1] = c, -s
        rot_z[..., 1, 0], rot_z[..., 1, 1] = s, c
        placed = current @ _array(dh_constant(joint.a_m, joint.alpha_rad, joint.d_m))
        current = out[..., index + 1, :, :] = placed @ rot_z
    out[..., -1, :, :] = current @ _array(_trans_z(robot.tool_z_m))
    return out


def fk(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Tool pose in the base-plate frame, batched.

    Args:
        q: Configurations, shape (..., dof) [rad].

    Returns:
        Homogeneous transforms, shape (..., 4, 4).
    """
    return frames(robot, q)[..., -1, :, :]


def tool_down_rotation(yaw_rad: np.ndarray | float) -> np.ndarray:
    """Rotation of a pointing-down tool whose x axis has the given yaw.

    Args:
        yaw_rad: Yaw about world z of the tool x axis, shape (...) [rad].

    Returns:
        Rotation matrices, shape (..., 3, 3): Rz(yaw) @ diag(1, -1, -1).
    """
    yaw = np.asarray(yaw_rad, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros((*yaw.shape, 3, 3))
    out[..., 0, 0], out[..., 0, 1] = c, s
    out[..., 1, 0], out[..., 1, 1] = s, -c
    out[..., 2, 2] = -1.0
    return out


def grasp_rotation(position_m: np.ndarray, tilt_rad: np.ndarray | float) -> np.ndarray:
    """Rotation of a grasp at ``position_m`` whose approach axis (tool z)
    leans by ``tilt_rad`` from straight down in the arm's vertical plane
    there, the fingers closing horizontally (tool x normal to the plane).

    A positive tilt leans the approach axis outward (the tip beyond the
    wrist, away from the base axis), a negative one inward. At tilt 0 this
    is :func:`tool_down_rotation` at the yaw whose fingers close across the
    arm's plane. An upright totem held so has its axis along
    :func:`held_axis` in the tool's frame.

    Args:
        position_m: Tool-tip positions, shape (..., 3) [m]; off the base axis.
        tilt_rad: Tilts, shape broadcastable to (...) [rad].

    Returns:
        Rotation matrices, shape (..., 3, 3).

    Raises:
        InvalidInput: A position on the base axis (no vertical plane).
    """
    position = np.asarray(position_m, dtype=float)
    horizontal = np.hypot(position[..., 0], position[..., 1])
    if np.any(horizontal < 1e-9):
        raise InvalidInput("position", "on the base axis a tilt has no vertical plane to lean in")
    theta = np.arctan2(position[..., 1], position[..., 0])
    tilt = np.broadcast_to(np.asarray(tilt_rad, dtype=float), theta.shape)
    ct, st, cl, sl = np.cos(theta), np.sin(theta), np.cos(tilt), np.sin(tilt)
    out = np.zeros((*theta.shape, 3, 3))
    out[..., 0, 0], out[..., 1, 0] = -st, ct  # x: the plane's normal
    out[..., 0, 1], out[..., 1, 1], out[..., 2, 1] = cl * ct, cl * st, sl  # y = z x x
    out[..., 0, 2], out[..., 1, 2], out[..., 2, 2] = sl * ct, sl * st, -cl  # z: the approach
    return out


def held_axis(tilt_rad: float) -> np.ndarray:
    """The axis of an upright totem held by a grasp of ``tilt_rad``
    (:func:`grasp_rotation`), from its top down, in the tool's frame: the
    world's down, (0, -sin tilt, cos tilt)."""
    return np.array([0.0, -math.sin(tilt_rad), math.cos(tilt_rad)])


def held_tilt(rotation: np.ndarray) -> float:
    """The tilt an upright totem is held at by a tool of ``rotation`` (3, 3)
    whose x axis (the fingers' closing direction) is horizontal: the inverse
    of :func:`held_axis`, so that ``rotation @ held_axis(held_tilt(rotation))``
    is the world's down. For :func:`grasp_rotation` it is the grasp's tilt,
    for its roll twin (tool x and y reversed) the tilt's negative."""
    return math.atan2(float(rotation[2, 1]), float(-rotation[2, 2]))
