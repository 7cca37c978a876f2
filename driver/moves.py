"""Simple joint-space moves: quintic point-to-point segments within limits.

Not a planner (no collision model): what the CLI's demo, the benchmark and
the tests need to drive the arm without the optimizer. Each segment is the
minimum-jerk quintic, as slow as needed for every joint's velocity,
acceleration and jerk limit.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from scenes.model import Robot
from scenes.trajectory import GripperEvent, Trajectory

__all__ = ["chain", "point_to_point", "quintic_duration", "quintic_path"]

# peaks of the minimum-jerk profile s(x) = 10x^3 - 15x^4 + 6x^5 over a unit move
_PEAK_VELOCITY = 1.875
_PEAK_ACCELERATION = 10.0 / math.sqrt(3.0)
_PEAK_JERK = 60.0


def quintic_duration(
    robot: Robot, q_start: np.ndarray, q_goal: np.ndarray, margin: float = 0.05
) -> float:
    """Shortest minimum-jerk duration [s] meeting every limit, times ``1 + margin``."""
    dq = np.abs(np.asarray(q_goal, dtype=float) - np.asarray(q_start, dtype=float))
    if not np.any(dq > 0.0):
        return 0.0
    t_v = _PEAK_VELOCITY * dq / robot.velocity
    t_a = np.sqrt(_PEAK_ACCELERATION * dq / robot.acceleration)
    t_j = np.cbrt(_PEAK_JERK * dq / robot.jerk)
    return float(np.max(np.maximum(np.maximum(t_v, t_a), t_j))) * (1.0 + margin)


def _blend(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s(x) = 10x^3 - 15x^4 + 6x^5 and its first two derivatives in x."""
    return (
        10 * x**3 - 15 * x**4 + 6 * x**5,
        30 * x**2 - 60 * x**3 + 30 * x**4,
        60 * x - 180 * x**2 + 120 * x**3,
    )


def quintic_path(q_from: np.ndarray, q_to: np.ndarray, steps: int = 51) -> np.ndarray:
    """The lab report's ``jtraj``: the quintic blend at ``steps`` evenly spaced
    instants, rest to rest, shape (steps, dof) [rad]."""
    q_from, q_to = np.asarray(q_from, dtype=float), np.asarray(q_to, dtype=float)
    s, _, _ = _blend(np.linspace(0.0, 1.0, steps))
    return q_from + s[:, None] * (q_to - q_from)


def _segment(
    q_start: np.ndarray, q_goal: np.ndarray, duration_s: float, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s, ds, dds = _blend((times / duration_s)[:, None])
    dq = (q_goal - q_start)[None, :]
    return q_start + s * dq, ds / duration_s * dq, dds / duration_s**2 * dq


def point_to_point(
    robot: Robot,
    q_start: Sequence[float] | np.ndarray,
    q_goal: Sequence[float] | np.ndarray,
    duration_s: float | None = None,
    rate_hz: float = 100.0,
) -> Trajectory:
    """One quintic move from rest to rest, sampled at ``rate_hz``.

    Args:
        robot: Limits and joint names.
        q_start: Start, shape (dof,) [rad].
        q_goal: Goal, shape (dof,) [rad].
        duration_s: Duration [s]; default the shortest within the limits.
        rate_hz: Sample rate [Hz].
    """
    return chain(
        robot,
        [q_start, q_goal],
        durations_s=None if duration_s is None else [duration_s],
        rate_hz=rate_hz,
    )


def chain(
    robot: Robot,
    waypoints: Sequence[Sequence[float] | np.ndarray],
    gripper: dict[int, str] | None = None,
    durations_s: Sequence[float] | None = None,
    rate_hz: float = 100.0,
) -> Trajectory:
    """Quintic moves through waypoints, stopping at each.

    Args:
        robot: Limits and joint names.
        waypoints: Two or more configurations, each shape (dof,) [rad].
        gripper: Waypoint index -> ``"open"`` or ``"close"``, actuated while
            the arm stands at that waypoint.
        durations_s: Duration of each move [s]; default the shortest.
        rate_hz: Sample rate [Hz].
    """
    points = [np.asarray(w, dtype=float) for w in waypoints]
    if len(points) < 2:
        raise ValueError("need two waypoints or more")
    dt = 1.0 / rate_hz
    t_all, q_all, qd_all, qdd_all = [np.zeros(1)], [points[0][None, :]], [], []
    qd_all.append(np.zeros((1, robot.dof)))
    qdd_all.append(np.zeros((1, robot.dof)))
    events = []
    t0 = 0.0
    for index, (a, b) in enumerate(itertools.pairwise(points)):
        if gripper and index in gripper:
            events.append(GripperEvent(t0, gripper[index]))
        duration = durations_s[index] if durations_s is not None else quintic_duration(robot, a, b)
        duration = max(duration, dt)
        n = max(1, math.ceil(duration / dt))
        times = np.linspace(0.0, duration, n + 1)[1:]
        q, qd, qdd = _segment(a, b, duration, times)
        t_all.append(t0 + times)
        q_all.append(q)
        qd_all.append(qd)
        qdd_all.append(qdd)
        t0 += duration
    last = len(points) - 1
    if gripper and last in gripper:
        events.append(GripperEvent(t0, gripper[last]))
    return Trajectory(
        joint_names=tuple(robot.joint_names),
        t=np.concatenate(t_all),
        q=np.concatenate(q_all),
        qd=np.concatenate(qd_all),
        qdd=np.concatenate(qdd_all),
        gripper=tuple(events),
    )
