"""Shared measures of the benchmark suite: pose errors, success, branches."""

from __future__ import annotations

import math

import numpy as np

from scenes.kinematics import fk
from scenes.model import Robot

__all__ = [
    "BRANCH_TOL_RAD",
    "POSITION_TOL_M",
    "ROTATION_TOL_RAD",
    "approach_deviation",
    "axis_error_rad",
    "distinct_branches",
    "pose_errors",
    "rotation_error_rad",
    "within_limits",
]

POSITION_TOL_M = 1e-4
"""A solution counts only if its tool tip is this close to the target [m]."""
ROTATION_TOL_RAD = 1e-3
"""... and its tool rotation (or approach axis, with a free yaw) this close [rad]."""
LIMIT_TOL_RAD = 1e-9
BRANCH_TOL_RAD = 1e-2
"""Two solutions are the same branch when every compared joint agrees (mod 2 pi)
this closely. Not tighter: near the stretched elbow, where the elbow-up and
elbow-down branches meet, an iterative solver's answers wander by a few mrad
at a pose error of a micrometre."""


def rotation_error_rad(r_a: np.ndarray, r_b: np.ndarray) -> np.ndarray:
    """Angle of r_a^T r_b, shape (...,) [rad], accurate near 0 (atan2 form)."""
    r = np.swapaxes(r_a, -1, -2) @ r_b
    vee = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                    r[..., 1, 0] - r[..., 0, 1]], axis=-1)
    trace = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    return np.arctan2(np.linalg.norm(vee, axis=-1), trace - 1.0)


def axis_error_rad(r: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Angle between the tool z axis of ``r`` (..., 3, 3) and ``axis`` (3,) [rad]."""
    z = r[..., :, 2]
    cross = np.linalg.norm(np.cross(z, axis), axis=-1)
    return np.arctan2(cross, z @ axis)


def within_limits(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Shape (...,): every joint inside its window."""
    return np.all((q >= robot.lower - LIMIT_TOL_RAD) & (q <= robot.upper + LIMIT_TOL_RAD),
                  axis=-1)


def pose_errors(
    robot: Robot,
    q: np.ndarray,
    position: np.ndarray,
    rotation: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and orientation [rad] error of configurations, by our FK.

    Args:
        q: Solutions, shape (N, dof) [rad] (NaN rows allowed: no solution).
        position: Targets, shape (N, 3) [m].
        rotation: Target rotations, shape (N, 3, 3); None: pointing down,
            yaw free (the error is the approach axis against world -z).
    """
    q = np.nan_to_num(q, nan=0.0)
    pose = fk(robot, q)
    dp = np.linalg.norm(pose[:, :3, 3] - position, axis=1)
    if rotation is None:
        dr = axis_error_rad(pose[:, :3, :3], np.array([0.0, 0.0, -1.0]))
    else:
        dr = rotation_error_rad(pose[:, :3, :3], rotation)
    return dp, dr


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    delta = np.abs((a - b + math.pi) % (2.0 * math.pi) - math.pi)
    return bool(np.all(delta < BRANCH_TOL_RAD))


def distinct_branches(solutions: list[np.ndarray], joints: slice) -> int:
    """How many different branches a list of solutions holds.

    Args:
        solutions: Configurations, each shape (dof,) [rad].
        joints: The joints compared (q1..q4 with a free yaw: q5 is free).
    """
    kept: list[np.ndarray] = []
    for q in solutions:
        if not any(_same(q[joints], k[joints]) for k in kept):
            kept.append(q)
    return len(kept)


def approach_deviation(
    robot: Robot, q_samples: np.ndarray, grasp_m: np.ndarray, approach_m: float,
    rotation: np.ndarray | None = None,
) -> tuple[float, float]:
    """How straight a motion comes in onto its grasp point.

    Over the motion's last samples with the tool tip at most ``approach_m``
    from the grasp point along its approach line (up; for a tilted grasp of
    ``rotation``, back along its approach axis): the largest distance of the
    tip from that line [m] and the largest angle of the tool axis from the
    approach direction (straight down, or the tilted axis) [rad]. A totem is
    grasped cleanly only from a straight approach.

    Args:
        q_samples: The motion, shape (N, dof) [rad], ending at the grasp.
        grasp_m: Grasp point, shape (3,) [m].
        rotation: A tilted grasp's tool rotation, shape (3, 3); None: down.
    """
    approach = np.array([0.0, 0.0, -1.0]) if rotation is None else rotation[:, 2]
    pose = fk(robot, q_samples)
    offsets = pose[:, :3, 3] - grasp_m
    along = offsets @ -approach
    low = along <= approach_m + 1e-9
    start = len(low)
    while start > 0 and low[start - 1]:
        start -= 1
    zone = slice(start, len(low))
    horizontal = np.linalg.norm(offsets[zone] - along[zone, None] * -approach, axis=1)
    tilt = axis_error_rad(pose[zone, :3, :3], approach)
    return float(horizontal.max(initial=0.0)), float(tilt.max(initial=0.0))
