"""One trajectory being executed: where along it the arm is, and what the
tracker is asked for next, cycle by cycle.

The clock of a run waits while the arm joins the first sample's state and
while the gripper acts (the arm stands still at the event's sample for the
gripper's actuation time); otherwise it advances by one control period per
cycle, and the tracker aims ``lookahead_s`` ahead of it (see
:mod:`driver.tracking`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from driver.tracking import Tracker
from driver.validation import CheckedTrajectory
from scenes.trajectory import GripperEvent

__all__ = ["TrajectoryRun"]


@dataclass
class TrajectoryRun:
    """The trajectory being executed and where in it the executor is.

    Attributes:
        trajectory_id: Its number (also in the driver's state).
        plan: The validated trajectory.
        event_cycles: Cycles the arm stands still for each gripper event.
        t_s: Trajectory time the last command stands for [s].
        next_event: Index of the next gripper event.
        hold_cycles: Cycles left standing still for the gripper.
        approaching: Still moving to the first sample's state.
    """

    trajectory_id: int
    plan: CheckedTrajectory
    event_cycles: int
    t_s: float = 0.0
    next_event: int = 0
    hold_cycles: int = 0
    approaching: bool = True

    def advance(self, tracker: Tracker, dt_s: float) -> tuple[bool, GripperEvent | None]:
        """One control cycle along the trajectory.

        Returns:
            Whether the trajectory is finished, and the gripper event to
            start in this cycle, if any.
        """
        plan = self.plan
        if self.approaching:
            # join the first sample's state first; the clock waits meanwhile
            self.approaching = not tracker.reach(plan.q[0], plan.qd[0], plan.qdd[0])
            return False, None
        if self.hold_cycles > 0:
            self.hold_cycles -= 1
            self._track_at(tracker, self.t_s, rest=True)
            return False, None
        t_next = min(self.t_s + dt_s, plan.duration_s)
        event_t = (
            plan.gripper[self.next_event].t_s if self.next_event < len(plan.gripper) else math.inf
        )
        if event_t <= t_next:
            # stand at the event's sample while the gripper moves
            event = plan.gripper[self.next_event]
            self.t_s = event_t
            self.next_event += 1
            self.hold_cycles = self.event_cycles - 1
            self._track_at(tracker, event_t, rest=True)
            return False, event
        t_target = min(self.t_s + tracker.lookahead_s, event_t, plan.duration_s)
        self.t_s = t_next
        rest = t_target >= min(event_t, plan.duration_s)
        reached = self._track_at(tracker, t_target, rest=rest)
        return bool(t_next >= plan.duration_s and reached), None

    def _track_at(self, tracker: Tracker, t_s: float, rest: bool) -> bool:
        """Track the trajectory's state at ``t_s`` (at rest: zero derivatives)."""
        q, qd, qdd = self.plan.sample(t_s)
        if rest:
            qd, qdd = np.zeros_like(q), np.zeros_like(q)
        return tracker.track(q, qd, qdd)
