"""Checks a trajectory before anything moves, and samples it between samples.

:func:`validate_trajectory` raises a typed
:class:`~driver.exceptions.TrajectoryRejected` for the first problem found,
in this order: joint names and shapes, finite numbers, increasing time,
joint limits, tick limits, velocity and acceleration limits (with a small
tolerance), the position steps between samples, rest at the end and at the
gripper events, and the start against the arm's position. It touches no
bus; the executor calls it before a trajectory can reach one.

Between samples positions are interpolated by quintic Hermite polynomials
through (q, qd, qdd) at both ends, so the sampled q, qd and qdd agree with
each other and with every sample exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from driver.exceptions import (
    GripperEventWhileMoving,
    JointLimitExceeded,
    KinematicLimitExceeded,
    NonFiniteValue,
    NotAtRest,
    StartTooFar,
    TickLimitExceeded,
    TimeNotIncreasing,
    TrajectoryShapeError,
)
from scenes.model import Robot
from scenes.trajectory import GripperEvent, Trajectory

__all__ = ["CheckedTrajectory", "ValidationOptions", "validate_trajectory"]


@dataclass(frozen=True)
class ValidationOptions:
    """Tolerances of the checks.

    Attributes:
        limit_tolerance: Relative slack on velocity and acceleration limits
            (0.02: 2 % over the robot file's limit still passes).
        start_tolerance_rad: Largest gap between the first sample and the
            arm's position, per joint [rad] (0.035 rad = 2 deg = 23 ticks).
        rest_tolerance_rad_s: Largest speed at the end and at gripper
            events [rad/s].
        position_tolerance_rad: Slack on joint limits [rad].
        jerk_tolerance: Relative slack on the jerk limit, applied to the
            acceleration steps between samples (None: no jerk check). The
            tracker is jerk-limited; a trajectory far over the jerk limit
            (TOPP-RA output with steps in acceleration, say) is followed
            with a lag that cannot be recovered near the velocity limit.
    """

    limit_tolerance: float = 0.02
    start_tolerance_rad: float = 0.035
    rest_tolerance_rad_s: float = 0.05
    position_tolerance_rad: float = 1e-9
    jerk_tolerance: float | None = 0.5


@dataclass(frozen=True)
class CheckedTrajectory:
    """A trajectory that passed validation, its time shifted to start at 0.

    Attributes:
        trajectory: The original.
        t: Sample times, shape (N,) [s], t[0] = 0.
        q: Positions, shape (N, dof) [rad].
        qd: Velocities, shape (N, dof) [rad/s].
        qdd: Accelerations, shape (N, dof) [rad/s^2].
        gripper: Gripper events, times shifted like ``t``.
    """

    trajectory: Trajectory
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    gripper: tuple[GripperEvent, ...]

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at ``t_s`` (clamped to [0, T]).

        Returns:
            q [rad], qd [rad/s], qdd [rad/s^2], each shape (dof,).
        """
        t_s = min(max(t_s, 0.0), self.duration_s)
        i = int(np.searchsorted(self.t, t_s, side="right")) - 1
        i = min(max(i, 0), len(self.t) - 2)
        h = float(self.t[i + 1] - self.t[i])
        s = (t_s - float(self.t[i])) / h
        s2, s3, s4, s5 = s * s, s**3, s**4, s**5
        basis = np.array(
            [
                [
                    1 - 10 * s3 + 15 * s4 - 6 * s5,
                    -30 * s2 + 60 * s3 - 30 * s4,
                    -60 * s + 180 * s2 - 120 * s3,
                ],
                [
                    s - 6 * s3 + 8 * s4 - 3 * s5,
                    1 - 18 * s2 + 32 * s3 - 15 * s4,
                    -36 * s + 96 * s2 - 60 * s3,
                ],
                [
                    (s2 - 3 * s3 + 3 * s4 - s5) / 2,
                    (2 * s - 9 * s2 + 12 * s3 - 5 * s4) / 2,
                    (2 - 18 * s + 36 * s2 - 20 * s3) / 2,
                ],
                [
                    10 * s3 - 15 * s4 + 6 * s5,
                    30 * s2 - 60 * s3 + 30 * s4,
                    60 * s - 180 * s2 + 120 * s3,
                ],
                [
                    -4 * s3 + 7 * s4 - 3 * s5,
                    -12 * s2 + 28 * s3 - 15 * s4,
                    -24 * s + 84 * s2 - 60 * s3,
                ],
                [
                    (s3 - 2 * s4 + s5) / 2,
                    (3 * s2 - 8 * s3 + 5 * s4) / 2,
                    (6 * s - 24 * s2 + 20 * s3) / 2,
                ],
            ]
        )  # shape (6 basis functions, 3 derivative orders) in s
        ends = np.stack(
            [
                self.q[i],
                h * self.qd[i],
                h * h * self.qdd[i],
                self.q[i + 1],
                h * self.qd[i + 1],
                h * h * self.qdd[i + 1],
            ]
        )  # shape (6, dof)
        q, dq_ds, d2q_ds2 = basis.T @ ends
        return q, dq_ds / h, d2q_ds2 / (h * h)


def validate_trajectory(
    robot: Robot,
    trajectory: Trajectory,
    q_present: np.ndarray,
    options: ValidationOptions | None = None,
) -> CheckedTrajectory:
    """Check a trajectory against the robot and the arm's position.

    Args:
        robot: Limits and calibration.
        trajectory: What to check.
        q_present: Where the arm is (or is commanded to be), shape (dof,) [rad].
        options: Tolerances.

    Returns:
        The trajectory, ready to sample.

    Raises:
        TrajectoryShapeError, NonFiniteValue, TimeNotIncreasing,
        JointLimitExceeded, TickLimitExceeded, KinematicLimitExceeded
        (velocity, acceleration, implied velocity, jerk),
        NotAtRest, GripperEventWhileMoving, StartTooFar.
    """
    options = options or ValidationOptions()
    names = robot.joint_names
    t, q, qd, qdd = _shapes(robot, trajectory)
    _finite(names, t, q, qd, qdd, trajectory.gripper)
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        k = int(np.argmax(steps <= 0.0)) + 1
        raise TimeNotIncreasing(k, t[k - 1], t[k])
    for j, joint in enumerate(robot.joints):
        bad = (q[:, j] < joint.lower_rad - options.position_tolerance_rad) | (
            q[:, j] > joint.upper_rad + options.position_tolerance_rad
        )
        if np.any(bad):
            k = int(np.argmax(bad))
            raise JointLimitExceeded(joint.name, k, q[k, j], joint.lower_rad, joint.upper_rad)
    ticks = robot.to_ticks(q)
    for j, joint in enumerate(robot.joints):
        bad = (ticks[:, j] < joint.tick_min) | (ticks[:, j] > joint.tick_max)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise TickLimitExceeded(
                joint.servo_id, ticks[k, j], joint.tick_min, joint.tick_max, joint.name, k
            )
    scale = 1.0 + options.limit_tolerance
    implied = np.abs(np.diff(q, axis=0)) / steps[:, None]
    checks = [
        ("velocity", np.abs(qd), robot.velocity * scale),
        ("acceleration", np.abs(qdd), robot.acceleration * scale),
        ("implied_velocity", implied, robot.velocity * scale),
    ]
    if options.jerk_tolerance is not None:
        jerk = np.abs(np.diff(qdd, axis=0)) / steps[:, None]
        checks.append(("jerk", jerk, robot.jerk * (1.0 + options.jerk_tolerance)))
    for quantity, values, limits in checks:
        over = values > limits
        if np.any(over):
            k, j = np.unravel_index(int(np.argmax(over)), over.shape)
            raise KinematicLimitExceeded(quantity, names[j], int(k), values[k, j], limits[j])
    t0 = float(t[0])
    checked = CheckedTrajectory(
        trajectory=trajectory,
        t=t - t0,
        q=q,
        qd=qd,
        qdd=qdd,
        gripper=tuple(GripperEvent(e.t_s - t0, e.action, e.width_m) for e in trajectory.gripper),
    )
    rest = options.rest_tolerance_rad_s
    j = int(np.argmax(np.abs(qd[-1])))
    if abs(qd[-1, j]) > rest:
        raise NotAtRest("end", float(t[-1]), names[j], qd[-1, j], rest)
    for event in checked.gripper:
        if event.action not in ("open", "close"):
            raise TrajectoryShapeError("gripper", f"unknown action {event.action!r}")
        if not 0.0 <= event.t_s <= checked.duration_s:
            raise TrajectoryShapeError(
                "gripper", f"event at t = {event.t_s + t0:.3f} s is outside the trajectory"
            )
        _, qd_event, _ = checked.sample(event.t_s)
        j = int(np.argmax(np.abs(qd_event)))
        if abs(qd_event[j]) > rest:
            raise GripperEventWhileMoving(event.t_s + t0, names[j], qd_event[j], rest)
    gap = np.abs(q[0] - np.asarray(q_present, dtype=float))
    j = int(np.argmax(gap))
    if gap[j] > options.start_tolerance_rad:
        raise StartTooFar(names[j], q[0, j], q_present[j], options.start_tolerance_rad)
    return checked


def _shapes(robot: Robot, trajectory: Trajectory) -> tuple[np.ndarray, ...]:
    names = tuple(trajectory.joint_names)
    if len(names) != robot.dof:
        raise TrajectoryShapeError("joint_names", f"{len(names)} joints, the robot has {robot.dof}")
    if names != tuple(robot.joint_names):
        raise TrajectoryShapeError("joint_names", f"{list(names)} do not match {robot.joint_names}")
    try:
        t = np.asarray(trajectory.t, dtype=float)
        arrays = [np.asarray(a, dtype=float) for a in (trajectory.q, trajectory.qd, trajectory.qdd)]
    except (TypeError, ValueError):
        raise TrajectoryShapeError("t", "must be numbers") from None
    if t.ndim != 1 or t.shape[0] < 2:
        raise TrajectoryShapeError("t", f"needs shape (N >= 2,), got {t.shape}")
    for field, array in zip(("q", "qd", "qdd"), arrays, strict=True):
        if array.shape != (t.shape[0], robot.dof):
            raise TrajectoryShapeError(
                field, f"needs shape ({t.shape[0]}, {robot.dof}), got {array.shape}"
            )
    return (t, *arrays)


def _finite(
    names: list[str],
    t: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    gripper: tuple[GripperEvent, ...],
) -> None:
    if not np.all(np.isfinite(t)):
        raise NonFiniteValue("t", int(np.argmax(~np.isfinite(t))), None)
    for field, array in (("q", q), ("qd", qd), ("qdd", qdd)):
        bad = ~np.isfinite(array)
        if np.any(bad):
            k, j = np.unravel_index(int(np.argmax(bad)), bad.shape)
            raise NonFiniteValue(field, int(k), names[j])
    for index, event in enumerate(gripper):
        if not np.isfinite(event.t_s):
            raise NonFiniteValue("gripper", index, None)
