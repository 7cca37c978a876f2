"""Jerk-limited online tracking with Ruckig, one control cycle at a time.

Each cycle Ruckig plans from the commanded state to the trajectory's state
(q, qd, qdd) a short lookahead ahead, to be reached in exactly that time,
and the first cycle of that plan is sent. On a jerk-feasible trajectory this
reproduces it (within 1e-4 rad with the default 50 ms lookahead), and small
deviations die out. With a lookahead of one cycle the reproduction is exact
but any deviation grows while the trajectory runs near its limits (measured:
5e-4 rad at the start became 0.044 rad), hence the lookahead.

A trajectory that does not start in the commanded state (a start a few
ticks off, or a new trajectory taking over a moving arm) is first joined by
a time-optimal, jerk-limited move to its first sample's state (:meth:`reach`);
its clock starts once there. Tracking a target that is behind or ahead
instead would leave a lag that cannot be made up while the trajectory runs
near the velocity limit (measured: 0.03 rad at the start became up to
0.17 rad). Braking uses Ruckig's velocity interface with a zero target: the
arm comes to rest within the acceleration and jerk limits.
"""

from __future__ import annotations

import logging

import numpy as np
import ruckig

from scenes.model import Robot

__all__ = ["Tracker", "TrackingError"]

log = logging.getLogger(__name__)


class TrackingError(RuntimeError):
    """Ruckig found no trajectory to the target (internal; becomes a fault)."""


class Tracker:
    """The commanded joint state and the Ruckig instance that moves it.

    Args:
        robot: Velocity, acceleration and jerk limits.
        dt_s: Control period [s].
        limit_scale: Factor on velocity and acceleration limits (the
            validation's tolerance, so a trajectory that passed is feasible).
        lookahead_s: How far ahead the tracking target is taken [s].
    """

    def __init__(
        self, robot: Robot, dt_s: float, limit_scale: float = 1.0, lookahead_s: float = 0.05
    ) -> None:
        self.dof = robot.dof
        self.dt_s = dt_s
        self.lookahead_s = max(lookahead_s, dt_s)
        self._otg = ruckig.Ruckig(self.dof, dt_s)
        self._inp = ruckig.InputParameter(self.dof)
        self._out = ruckig.OutputParameter(self.dof)
        self.max_velocity = robot.velocity * limit_scale
        self.max_acceleration = robot.acceleration * limit_scale
        self.max_jerk = robot.jerk.copy()
        self._inp.max_velocity = self.max_velocity.tolist()
        self._inp.max_acceleration = self.max_acceleration.tolist()
        self._inp.max_jerk = self.max_jerk.tolist()
        self.q = np.zeros(self.dof)
        self.qd = np.zeros(self.dof)
        self.qdd = np.zeros(self.dof)

    def release(self) -> None:
        """Drop the Ruckig objects (the tracker is unusable afterwards).

        Ruckig's nanobind binding reports instances still alive at interpreter
        exit as leaks on stderr; whoever still holds a closed executor then
        holds no Ruckig object.
        """
        self._otg = self._inp = self._out = None  # type: ignore[assignment]

    def reset(self, q_rad: np.ndarray) -> None:
        """At rest at ``q_rad`` [rad] (after setup or recovery)."""
        self.q = np.array(q_rad, dtype=float)
        self.qd = np.zeros(self.dof)
        self.qdd = np.zeros(self.dof)

    def halt(self) -> None:
        """Forget the motion: the commanded position stays, at rest."""
        self.qd = np.zeros(self.dof)
        self.qdd = np.zeros(self.dof)

    @property
    def at_rest(self) -> bool:
        return bool(np.all(self.qd == 0.0) and np.all(self.qdd == 0.0))

    def _run(self, interface: ruckig.ControlInterface, duration_s: float | None) -> bool:
        inp = self._inp
        inp.current_position = self.q.tolist()
        inp.current_velocity = self.qd.tolist()
        inp.current_acceleration = self.qdd.tolist()
        inp.control_interface = interface
        inp.minimum_duration = duration_s
        try:
            result = self._otg.update(inp, self._out)
        except ruckig.RuckigError as error:
            raise TrackingError(str(error).strip().splitlines()[0]) from None
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise TrackingError(f"ruckig returned {result}")
        self.q = np.array(self._out.new_position)
        self.qd = np.array(self._out.new_velocity)
        self.qdd = np.array(self._out.new_acceleration)
        return result == ruckig.Result.Finished

    def _feasible(self, qd: np.ndarray, qdd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clip a target state so Ruckig accepts it: within the limits, and
        |v| + a^2 / (2 j) within the velocity limit (a state with more
        acceleration came from, or leads to, a velocity over the limit)."""
        qd = np.clip(qd, -self.max_velocity, self.max_velocity)
        room = np.maximum(self.max_velocity - np.abs(qd), 0.0)
        a_max = np.minimum(self.max_acceleration, np.sqrt(2.0 * self.max_jerk * room))
        return qd, np.clip(qdd, -a_max, a_max)

    def track(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> bool:
        """Advance one cycle toward a target state (q [rad], qd [rad/s],
        qdd [rad/s^2]) to be reached in :attr:`lookahead_s`.

        Returns:
            True when the output equals the target.

        Raises:
            TrackingError: Ruckig found no trajectory, even with the target
                acceleration dropped.
        """
        qd, qdd = self._feasible(np.asarray(qd, dtype=float), np.asarray(qdd, dtype=float))
        self._inp.target_position = np.asarray(q, dtype=float).tolist()
        self._inp.target_velocity = qd.tolist()
        self._inp.target_acceleration = qdd.tolist()
        try:
            done = self._run(ruckig.ControlInterface.Position, self.lookahead_s)
        except TrackingError as error:
            log.warning("tracking target dropped its acceleration: %s", error)
            self._inp.target_acceleration = [0.0] * self.dof
            done = self._run(ruckig.ControlInterface.Position, self.lookahead_s)
        if done:  # exactly on target (no 1e-17 leftovers): rest is rest
            self.q = np.array(self._inp.target_position)
            self.qd = np.array(self._inp.target_velocity)
            self.qdd = np.array(self._inp.target_acceleration)
        return done

    def reach(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> bool:
        """Advance one cycle of a time-optimal move to a state (q [rad],
        qd [rad/s], qdd [rad/s^2]), within every limit.

        Returns:
            True once in that state.

        Raises:
            TrackingError: Ruckig found no trajectory to it.
        """
        qd, qdd = self._feasible(np.asarray(qd, dtype=float), np.asarray(qdd, dtype=float))
        self._inp.target_position = np.asarray(q, dtype=float).tolist()
        self._inp.target_velocity = qd.tolist()
        self._inp.target_acceleration = qdd.tolist()
        done = self._run(ruckig.ControlInterface.Position, None)
        if done:
            self.q = np.asarray(q, dtype=float).copy()
            self.qd, self.qdd = qd.copy(), qdd.copy()
        return done

    def brake(self) -> bool:
        """Advance one cycle of a jerk-limited stop.

        Returns:
            True once at rest (velocity and acceleration zero).
        """
        if self.at_rest:
            return True
        self._inp.target_velocity = [0.0] * self.dof
        self._inp.target_acceleration = [0.0] * self.dof
        done = self._run(ruckig.ControlInterface.Velocity, None)
        if done:
            self.halt()
        return done
