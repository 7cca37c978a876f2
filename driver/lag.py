"""How far the servos trail a moving goal (``armplan calibrate --lag``).

The driver leads each goal by the robot file's ``servo.response_lag_s``
(:class:`~driver.executor.ExecutorOptions`); this measures it on the arm: one
joint (the wrist roll by default: it turns the gripper in place and carries
no load) makes a jerk-limited move with no lead, and the lag is the least-
squares time shift of its present positions behind the plan,
``-sum(gap * v) / sum(v^2)`` over every control cycle (gap = present - plan
at the cycle's trajectory time, v = the plan's velocity). The move then
returns to where it started.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from driver.bus import BusOptions
from driver.executor import Executor, ExecutorOptions
from driver.moves import point_to_point
from driver.state import CommandSample, Status
from driver.validation import CheckedTrajectory, validate_trajectory
from scenes.exceptions import ReasonError
from scenes.model import Robot

__all__ = ["LagMeasurement", "fit_lag", "measure_lag", "rewrite_lag_text"]


class LagMeasurementFailed(ReasonError):
    """The measuring move did not run to its end."""

    code = "lag_measurement_failed"
    template = "the lag measurement failed: {reason}"


@dataclass(frozen=True)
class LagMeasurement:
    """What a measuring move found."""

    joint: str
    lag_s: float
    """Present behind plan, least squares [s]."""
    max_gap_rad: float
    """Largest |present - plan| during the move [rad]."""
    cycles: int


def fit_lag(robot: Robot, plan: CheckedTrajectory, rows: Sequence[CommandSample],
            joints: Sequence[int] | None = None) -> tuple[float, np.ndarray]:
    """The least-squares lag of present behind plan [s], and every cycle's
    gap present - plan [tick] (servo frame), from a run's command log."""
    joints = list(range(robot.dof)) if joints is None else list(joints)
    sign = np.array([j.tick_sign for j in robot.joints])
    gaps, speeds = [], []
    for row in rows:
        if row.t_traj_s is None or row.t_traj_s <= 0.0:
            continue
        q, qd, _ = plan.sample(row.t_traj_s)
        gaps.append((np.array(row.present_ticks[: robot.dof]) - robot.to_ticks(q))[joints])
        speeds.append((sign * qd / robot.rad_per_tick)[joints])
    gap, speed = np.array(gaps), np.array(speeds)
    if gap.size == 0 or not np.any(speed):
        raise LagMeasurementFailed("no moving cycles in the log")
    return -float(np.sum(gap * speed) / np.sum(speed * speed)), gap


def measure_lag(robot: Robot, port: str, bus: BusOptions | None = None,
                joint: str = "wrist_roll", travel_rad: float = 1.0,
                comm_timeout_s: float = 0.1) -> LagMeasurement:
    """Move ``joint`` by ``travel_rad`` (toward its larger room) and back,
    with no lead; the lag fitted over the first move.

    Raises:
        LagMeasurementFailed: The bus could not be taken, or the move did not finish.
    """
    index = robot.joint_names.index(joint)
    options = ExecutorOptions(record=True, lead_s=0.0, comm_timeout_s=comm_timeout_s,
                              bus=bus or BusOptions())
    with Executor(robot, port, options) as executor:
        state = executor.state()
        if state.status is not Status.IDLE:
            reason = state.fault.message if state.fault else state.status.value
            raise LagMeasurementFailed(f"the bus is not ready: {reason}")
        q0 = np.array(state.q_rad)
        q1 = q0.copy()
        room_up, room_down = robot.upper[index] - q0[index], q0[index] - robot.lower[index]
        q1[index] += min(travel_rad, room_up - 0.05) if room_up >= room_down else \
            -min(travel_rad, room_down - 0.05)
        trajectory = point_to_point(robot, q0, q1)
        plan = validate_trajectory(robot, trajectory, q0)
        accepted = executor.execute(trajectory)
        end = executor.wait_idle(accepted.expected_s + 5.0)
        if end.status is not Status.IDLE or end.finished_trajectory_id != accepted.trajectory_id:
            raise LagMeasurementFailed(f"the move ended in {end.status.value}")
        rows = [r for r in executor.command_log() if r.trajectory_id == accepted.trajectory_id]
        back = executor.execute(point_to_point(robot, np.array(end.q_rad), q0))
        executor.wait_idle(back.expected_s + 5.0)
    lag, gap = fit_lag(robot, plan, rows, [index])
    return LagMeasurement(joint, lag, float(np.max(np.abs(gap))) * robot.rad_per_tick,
                          len(gap))


_LAG_LINE = re.compile(r"^(\s*response_lag_s\s*=\s*)([^#\n]*?)(\s*(#.*)?)$", re.MULTILINE)


def rewrite_lag_text(text: str, lag_s: float) -> str:
    """The robot file with a new ``response_lag_s`` (everything else kept).

    Raises:
        LagMeasurementFailed: The file has not exactly one ``response_lag_s``.
    """
    if len(_LAG_LINE.findall(text)) != 1:
        raise LagMeasurementFailed("the robot file needs one response_lag_s line in [servo]")
    return _LAG_LINE.sub(lambda m: f"{m.group(1)}{lag_s:.4f}{m.group(3)}", text)
