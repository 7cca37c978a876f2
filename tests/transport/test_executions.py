"""The execution tracker's reading of driver states (transport.executions)."""

from __future__ import annotations

from scenes.world import TotemStatus
from transport.executions import ExecutionTracker
from transport.world_store import WorldStore

LOST = {"version": 1, "status": "fault", "fault": {"cause": "bus_lost", "servo_id": 3}}
IDLE = {"version": 1, "status": "idle", "fault": None}


def test_a_lost_bus_makes_the_held_totem_unknown_once(scene) -> None:
    store = WorldStore(scene)
    store.put([{"id": "t1", "cell": [2, 2], "status": "held"}, {"id": "b", "cell": [8, 3]}])
    tracker = ExecutionTracker(store)
    try:
        tracker.on_state(IDLE)
        tracker.on_state({**IDLE, "status": "fault", "fault": {"cause": "no_reply"}})
        tracker._worker.submit(lambda: None).result(5.0)  # what was queued is done
        assert store.get().totem("t1").status is TotemStatus.HELD  # no lost bus: held
        for _ in range(3):  # a fault is published at 50 Hz: acted on once
            tracker.on_state(LOST)
        tracker._worker.submit(lambda: None).result(5.0)
        world = store.get()
        assert world.totem("t1").status is TotemStatus.UNKNOWN
        assert world.totem("b").status is TotemStatus.KNOWN
        assert world.revision == 2
    finally:
        tracker.close()
