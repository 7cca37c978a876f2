"""The world across tasks, end to end: three OS processes (emulator + driver,
planner) and a plain Zenoh client.

Four chained pick-and-place tasks run on the emulated bus, each later one
picking the totem an earlier one moved: the lab task, then to a raised
(yellow) cell, to (2, 5) next to the base, which only a tilted grasp reaches,
and from there back to the lab's start at that tilt. Where the emulated gripper really
left the totem is read from the driver's own published state (the joint
angles it reports while the gripper opens, through the arm's FK); the world
the planner publishes after each task must say the same, and a restarted
planner must come back with the same table.
"""

from __future__ import annotations

import itertools
import json
import signal
import threading

import numpy as np
import pytest

from scenes import DEFAULT_SCENE
from scenes.kinematics import fk
from scenes.scene import load_scene
from tests.e2e.conftest import PREFIX, alive, live_stack, query, wait_for

pytestmark = pytest.mark.timeout(420)

SCENE = load_scene(DEFAULT_SCENE)
TASKS = [{"pick": "t1", "place": [9, 9]}, {"pick": [9, 9], "place": [8, 2]},
         {"pick": "t1", "place": [2, 5]}, {"pick": "t1", "place": [2, 2]}]
TABLE = [{"id": "t1", "cell": [2, 2]}, {"id": "b", "cell": [9, 5]}]


def _cell_under_tool(q_rad: list[float]) -> tuple[int, int]:
    tip = fk(SCENE.robot, np.array(q_rad))[:3, 3]
    i, j = (round(v / SCENE.pitch_m) + c for v, c in zip(tip[:2], SCENE.robot_cell,
                                                          strict=True))
    return i, j


def test_chained_tasks_move_the_world_as_the_gripper_did_and_a_restart_keeps_it(tmp_path):
    states: list[dict] = []
    changes: list[dict] = []
    lock = threading.Lock()

    def on_state(sample):  # type: ignore[no-untyped-def]
        with lock:
            states.append(json.loads(sample.payload.to_bytes()))

    with live_stack(tmp_path) as (stack, client):
        subscribers = [  # held: a dropped subscriber may stop delivering
            client.declare_subscriber(f"{PREFIX}/state", on_state),
            client.declare_subscriber(f"{PREFIX}/world/changes",
                                      lambda s: changes.append(json.loads(s.payload.to_bytes()))),
        ]
        wait_for(lambda: states and states[-1]["status"] == "idle", 60.0, "an idle driver",
                 stack)
        (kind, world), = query(client, f"{PREFIX}/command/world", {"version": 1, "totems": TABLE,
                                                           "expected_revision": 0})
        assert kind == "ok" and world["revision"] == 1, world
        # An executed chain is an action: the reply comes once the first task
        # is accepted, before any task's progress; the chain's end follows on
        # tasks/result.
        events: list[tuple[str, dict]] = []
        subscribers += [
            client.declare_subscriber(f"{PREFIX}/tasks/progress", lambda s: events.append(
                ("progress", json.loads(s.payload.to_bytes())))),
            client.declare_subscriber(f"{PREFIX}/tasks/result", lambda s: events.append(
                ("result", json.loads(s.payload.to_bytes())))),
        ]
        wait_for(lambda: query(client, f"{PREFIX}/world", {"version": 1}), 10.0, "the client",
                 stack)
        (kind, accepted), = query(client, f"{PREFIX}/command/plan", {
            "version": 1, "tasks": TASKS, "execute": True}, timeout=60.0)
        events.append(("reply", accepted))
        assert kind == "ok", accepted
        assert [t["status"] for t in accepted["tasks"]] == ["executing"]
        chain = accepted["execution_id"]
        assert accepted["expected_s"] > 0
        reply = wait_for(lambda: next((body for what, body in events if what == "result"), None),
                         240.0, "the chain's result", stack)
        # The reply comes before the first task's end (seconds apart); the last
        # task's progress and the chain's result are published back to back on
        # two keys, whose order Zenoh does not keep across subscribers.
        kinds = [what for what, _ in events]
        assert kinds[0] == "reply" and sorted(kinds[1:]) == ["progress"] * len(TASKS) + ["result"]
        assert reply["execution_id"] == chain and reply["status"] == "done", reply
        assert [t["status"] for t in reply["tasks"]] == ["done"] * len(TASKS), reply["tasks"]
        assert all(body["execution_id"] == chain for what, body in events if what == "progress")
        # Straight down, then (into and out of (2, 5)) leaning towards the base.
        tilts = [[g["tilt_rad"] for g in t["grasps"]] for t in reply["tasks"]]
        assert tilts[:2] == [[0.0, 0.0], [0.0, 0.0]]
        assert all(-0.44 < tilt < -0.2 for task in tilts[2:] for tilt in task), tilts

        # Where the gripper opened, from the driver's reported joint angles.
        open_tick = SCENE.robot.gripper.open_tick
        with lock:
            samples = list(states)
        released = [_cell_under_tool(now["q_rad"]) for before, now in itertools.pairwise(samples)
                    if now["gripper_tick"] == open_tick != before["gripper_tick"]]
        assert released == [tuple(t["place"]) for t in TASKS]

        # After each task the world says the same, and the other totem never moved.
        done = [c for c in changes if all(t["status"] == "known" for t in c["totems"])
                and c["revision"] > 1]
        assert [next(t["cell"] for t in c["totems"] if t["id"] == "t1") for c in done] == [
            list(cell) for cell in released]
        assert all(next(t["cell"] for t in c["totems"] if t["id"] == "b") == [9, 5]
                   for c in changes)
        revisions = [t["world_revision"] for t in reply["tasks"]]
        assert revisions == sorted(revisions) and revisions[-1] == reply["world_revision"]
        (_, final), = query(client, f"{PREFIX}/world", {"version": 1})
        assert final["revision"] == reply["world_revision"]

        # A restarted planner comes back with the same table.
        planner = stack.processes["planner"]
        planner.send_signal(signal.SIGINT)
        planner.wait(30)
        stack.spawn("planner", *planner.args[3:])
        wait_for(lambda: f"{PREFIX}/alive/planner" in alive(client), 90.0, "the new planner",
                 stack)
        (_, restarted), = query(client, f"{PREFIX}/world", {"version": 1})
        assert restarted == final
        # ... and still answers for the chain.
        (kind, record), = query(client, f"{PREFIX}/tasks/result",
                                {"version": 1, "execution_id": chain})
        assert kind == "ok" and record["status"] == "done", record
        assert [t["status"] for t in record["tasks"]] == ["done"] * len(TASKS)
        for subscriber in subscribers:
            subscriber.undeclare()


def test_a_stopped_execution_leaves_its_totem_unknown_until_a_client_puts_it(tmp_path):
    with live_stack(tmp_path) as (stack, client):
        (kind, reply), = query(client, f"{PREFIX}/command/plan", {"version": 1, "pick": "t1",
                                                           "place": [9, 9], "execute": True})
        assert kind == "ok" and reply["execution"]["accepted"], reply

        def status_of_t1() -> str:
            (_, world), = query(client, f"{PREFIX}/world", {"version": 1})
            return world["totems"][0]["status"]

        assert status_of_t1() == "moving"
        (kind, body), = query(client, f"{PREFIX}/plan", {"version": 1, "pick": "t1",
                                                          "place": [8, 3]})
        assert body["error"]["detail"] == {"totem": "t1", "status": "moving"}
        client.put(f"{PREFIX}/command/stop", json.dumps({"version": 1}))
        wait_for(lambda: status_of_t1() == "unknown", 30.0, "t1 to become unknown", stack)
        (kind, body), = query(client, f"{PREFIX}/plan", {"version": 1, "pick": [2, 2],
                                                          "place": [8, 3]})
        assert (kind, body["error"]["code"]) == ("err", "totem_not_available")
        (kind, world), = query(client, f"{PREFIX}/command/world", {"version": 1, "totems": [
            {"id": "t1", "cell": [2, 2]}]})
        assert kind == "ok" and world["totems"][0]["status"] == "known"
