"""Pick-and-place executions in flight, and what each does to the world.

Before a trajectory that moves a totem is sent, the world records the
totem ``moving`` (the service writes it ahead). Once the driver accepted
it, the driver's state says how the trajectory ended:

- ``finished_trajectory_id`` is its id: it ran to its end, so the totem now
  stands, ``known``, in the place cell;
- the driver took a later trajectory, or is idle or in fault having taken
  this one without finishing it (a stop, a fault, a take-over), or went
  away (its liveliness token is gone): the totem may be anywhere along the
  way, so it becomes ``unknown``, and picks of it are refused until a client
  puts the world.

A ``bus_lost`` fault (a pulled cable, a power dip: the servos past it go
limp) also makes a totem the gripper holds ``unknown``: it may have dropped.

The state arrives on Zenoh's threads: deciding is a few comparisons there;
the world's change (a file write) runs on this tracker's own thread.
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from scenes.scene import Cell
from scenes.world import TotemStatus
from transport.world_store import WorldStore

__all__ = ["ExecutionTracker", "Pending"]

log = logging.getLogger(__name__)


@dataclass
class Pending:
    """One accepted execution that moves a totem.

    Attributes:
        trajectory_id: The driver's id of it.
        totem_id: The totem it carries.
        place: Where it sets the totem down.
        outcome: ``done`` or ``aborted`` once decided.
        fault: For an abort seen in the driver's state, its fault then (a
            missed grasp, an overload...), or None.
        world_revision: The world's revision after the outcome was applied.
    """

    trajectory_id: int
    totem_id: str
    place: Cell
    outcome: str | None = None
    fault: dict[str, Any] | None = None
    world_revision: int | None = None
    applied: threading.Event = field(default_factory=threading.Event)

    def wait(self, timeout_s: float) -> str | None:
        """The outcome once the world reflects it (None after ``timeout_s``)."""
        return self.outcome if self.applied.wait(timeout_s) else None


class ExecutionTracker:
    """Follows the driver's state and updates the world as executions end.

    Args:
        store: The world to update.
    """

    def __init__(self, store: WorldStore) -> None:
        self.store = store
        self._lock = threading.Lock()
        self._pending: dict[int, Pending] = {}
        self._last_state: dict[str, Any] | None = None
        self._bus_lost = False  # the driver's fault is bus_lost (acted on once)
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="world")

    def started(self, trajectory_id: int, totem_id: str, place: Cell) -> Pending:
        """The driver accepted ``trajectory_id``, which carries ``totem_id``
        (already recorded ``moving``, before it was sent) to ``place``."""
        pending = Pending(trajectory_id, totem_id, place)
        with self._lock:
            self._pending[trajectory_id] = pending
            state = self._last_state
        if state is not None:  # it may have ended already
            self.on_state(state)
        return pending

    def on_state(self, state: dict[str, Any]) -> None:
        """A driver state sample (Zenoh's thread: quick, never raises)."""
        fault = state.get("fault")
        lost = isinstance(fault, dict) and fault.get("cause") == "bus_lost"
        with self._lock:
            self._last_state = state
            newly_lost, self._bus_lost = lost and not self._bus_lost, lost
            if newly_lost:
                self._worker.submit(self._held_unknown)
            if not self._pending:
                return
            ended = []
            for pending in list(self._pending.values()):
                outcome = _outcome(pending, state)
                if outcome is not None:
                    pending.outcome = outcome
                    if outcome == "aborted":
                        pending.fault = state.get("fault") or state.get("last_fault")
                    ended.append(self._pending.pop(pending.trajectory_id))
        for pending in ended:
            self._worker.submit(self._apply, pending)

    def on_driver_gone(self) -> None:
        """The driver's liveliness token went: nothing in flight will report."""
        with self._lock:
            ended = list(self._pending.values())
            self._pending.clear()
            self._last_state = None
        for pending in ended:
            pending.outcome = "aborted"
            self._worker.submit(self._apply, pending)

    def close(self) -> None:
        self._worker.shutdown(wait=True)

    def _held_unknown(self) -> None:
        """The bus was lost (a pulled cable, a power dip): the servos past the
        break went limp, so a totem the gripper held may have dropped."""
        held = self.store.get().held()
        if held is None:
            return
        log.warning("bus lost: totem %s, held, is now unknown", held.id)
        try:
            self.store.marked([held.id], TotemStatus.UNKNOWN)
        except Exception:
            log.exception("could not mark totem %s unknown", held.id)

    def _apply(self, pending: Pending) -> None:
        try:
            if pending.outcome == "done":
                world = self.store.moved(pending.totem_id, pending.place)
            else:
                log.warning("trajectory %d did not finish: totem %s is unknown",
                            pending.trajectory_id, pending.totem_id)
                world = self.store.marked([pending.totem_id], TotemStatus.UNKNOWN)
            pending.world_revision = world.revision
        except Exception:
            log.exception("could not update the world after trajectory %d",
                          pending.trajectory_id)
        finally:
            pending.applied.set()


def _outcome(pending: Pending, state: dict[str, Any]) -> str | None:
    """``done``, ``aborted`` or None (not ended yet) from a driver state."""
    tid = pending.trajectory_id
    if state.get("finished_trajectory_id") == tid:
        return "done"
    taken = state.get("last_trajectory_id")
    if not isinstance(taken, int):
        return None
    if taken > tid or (taken == tid and state.get("status") in ("idle", "fault")):
        return "aborted"
    return None
