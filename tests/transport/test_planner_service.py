"""The planner service over real Zenoh sessions on loopback."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from scenes.kinematics import fk
from tests.zenoh_client import query as ask
from transport.keys import Keys
from transport.messages import MAX_REQUEST_BYTES
from transport.planner_service import PlannerService, ServiceOptions

KEYS = Keys.for_robot("mx28_arm")


@pytest.fixture
def service(scene, endpoint, session_factory):
    session = session_factory(listen=[endpoint])
    # No warm-up: a test builds only the NLPs its requests need (on first use).
    service = PlannerService(scene, session, KEYS,
                             ServiceOptions(workers=1, max_in_flight=2, warm_up=False))
    service.start()
    client = session_factory(connect=[endpoint])
    time.sleep(0.3)
    yield service, client
    service.close()


def test_plan_reply_is_a_trajectory(service, scene):
    _, client = service
    replies = ask(client, KEYS.plan, {"version": 1, "to_cell": [9, 9], "id": "a"})
    assert [kind for kind, _ in replies] == ["ok"]
    body = replies[0][1]
    assert body["version"] == 1 and body["id"] == "a"
    assert body["grasps"] == [{"cell": [9, 9], "height_m": pytest.approx(0.045),
                               "raise_m": 0.0, "tilt_rad": 0.0}]
    q_end = np.array(body["trajectory"]["q"][-1])
    assert np.linalg.norm(fk(scene.robot, q_end)[:3, 3] - scene.grasp_position((9, 9))) < 5e-4


def test_errors_have_codes_and_service_keeps_serving(service):
    _, client = service
    cases = [
        (b"{", "malformed_request"),
        (b"x" * (MAX_REQUEST_BYTES + 1), "request_too_large"),
        (json.dumps({"version": 7, "to_cell": [9, 9]}).encode(), "unsupported_version"),
        (json.dumps({"version": 1, "to_cell": [5, 6]}).encode(), "beyond_joint_limits"),
        (json.dumps({"version": 1, "to_cell": [0, 6]}).encode(), "cell_out_of_grid"),
        (json.dumps({"version": 1, "to_joints": [0, 1, 0]}).encode(), "invalid_input"),
        (json.dumps({"version": 1, "from": "current", "to_cell": [9, 9]}).encode(),
         "no_current_state"),
        (json.dumps({"version": 1, "pick": [3, 3], "place": [9, 9]}).encode(), "invalid_input"),
    ]
    for payload, code in cases:
        replies = ask(client, KEYS.plan, payload)
        assert len(replies) == 1, code
        kind, body = replies[0]
        assert kind == "err" and body["error"]["code"] == code, body
    # Still serving after all of that.
    assert ask(client, KEYS.ik, {"version": 1, "cell": [1, 1]})[0][0] == "ok"


def test_ik_and_map(service):
    _, client = service
    kind, body = ask(client, KEYS.ik, {"version": 1, "position": [0.2, 0.0, 0.065],
                                       "yaw": 0.3})[0]
    assert kind == "ok" and body["within_limits"][0] is True
    kind, body = ask(client, KEYS.map, {"version": 1})[0]
    assert kind == "ok" and len(body["cells"]) == 81


def test_busy_beyond_the_limit(service):
    svc, client = service
    # Two slots: send five plans at once; some get "busy", none is lost.
    results: list = []

    def one() -> None:
        results.extend(ask(client, KEYS.plan, {"version": 1, "to_cell": [1, 1]}))

    threads = [threading.Thread(target=one) for _ in range(5)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    assert len(results) == 5
    codes = [body["error"]["code"] for kind, body in results if kind == "err"]
    assert set(codes) <= {"busy"}
    assert 1 <= len(codes) <= 3
    assert svc.counters["busy"] == len(codes)


def test_from_current_uses_the_published_state(service):
    _svc, client = service
    publisher = client.declare_publisher(KEYS.state)
    q_now = [0.2, 1.1, -0.6, 0.6, 0.1]
    for _ in range(5):
        publisher.put(json.dumps({"version": 1, "status": "idle", "q_rad": q_now}))
        time.sleep(0.05)
    kind, body = ask(client, KEYS.plan, {"version": 1, "from": "current", "to_cell": [9, 9]})[0]
    assert kind == "ok", body
    assert np.allclose(body["trajectory"]["q"][0], q_now, atol=1e-9)


class BrokenPlanner:
    """A planner whose warm-up fails (module level: worker processes import it)."""

    def __init__(self, scene) -> None:  # type: ignore[no-untyped-def]
        self.scene = scene

    def warm_up(self) -> None:
        raise MemoryError("no room for the NLP")


@pytest.mark.parametrize("processes", [True, False], ids=["processes", "threads"])
def test_a_failed_warm_up_is_a_typed_start_failure_and_declares_nothing(
    scene, endpoint, session_factory, processes
):
    from transport.planner_service import ServiceStartFailed

    session = session_factory(listen=[endpoint])
    client = session_factory(connect=[endpoint])
    service = PlannerService(scene, session, KEYS, ServiceOptions(
        workers=2, processes=processes, planner_factory=BrokenPlanner))
    with pytest.raises(ServiceStartFailed) as failure:
        service.start()
    assert failure.value.code == "start_failed"
    assert failure.value.detail() == {"stage": "warm-up",
                                      "reason": "MemoryError: no room for the NLP"}
    time.sleep(0.3)
    assert list(client.liveliness().get(f"{KEYS.prefix}/alive/**", timeout=1.0)) == []
    assert ask(client, KEYS.plan, {"version": 1, "to_cell": [9, 9]}, timeout=1.0) == []


def test_world_get_put_and_a_plan_against_it(service):
    _, client = service
    changes = []
    subscriber = client.declare_subscriber(
        KEYS.world_changes, lambda s: changes.append(json.loads(s.payload.to_bytes())))
    time.sleep(0.2)
    (kind, world), = ask(client, KEYS.world, {"version": 1})
    assert kind == "ok" and world["revision"] == 0
    assert world["totems"] == [{"id": "t1", "cell": [2, 2], "offset_m": [0.0, 0.0],
                                "radius_m": 0.015, "height_m": 0.065, "status": "known"}]
    (kind, world), = ask(client, KEYS.command_world, {
        "version": 1, "expected_revision": 0, "totems": [
        {"id": "red", "cell": [2, 2]}, {"id": "blue", "cell": [1, 3]}]})
    assert kind == "ok" and world["revision"] == 1
    # A pick by id, planned against revision 1: the neighbour in (2, 2) is in the world.
    (kind, body), = ask(client, KEYS.plan, {"version": 1, "pick": "blue", "place": [9, 9]})
    assert kind == "ok", body
    assert body["world_revision"] == 1
    (kind, body), = ask(client, KEYS.plan, {"version": 1, "pick": [2, 2], "place": [1, 3]})
    assert (kind, body["error"]["code"]) == ("err", "invalid_input")
    assert "(1, 3) is already occupied" in body["error"]["message"]
    deadline = time.monotonic() + 5
    while not changes and time.monotonic() < deadline:
        time.sleep(0.05)
    subscriber.undeclare()
    assert [c["revision"] for c in changes] == [1]


@pytest.mark.parametrize(("request_body", "code"), [
    ({"version": 1, "totems": [{"cell": [3, 3]}, {"cell": [3, 3]}]}, "invalid_world"),
    ({"version": 1, "totems": [{"cell": [10, 3]}]}, "invalid_world"),
    ({"version": 1, "totems": [{"cell": [3, 3], "radius_m": 0.0}]}, "invalid_world"),
    ({"version": 1, "totems": [{"cell": [3, 3], "height_m": 0.2}]}, "invalid_world"),
    (b'{"version": 1, "totems": [{"cell": [3, 3], "radius_m": NaN}]}', "malformed_request"),
    ({"version": 1, "totems": [{"cell": [3, 3]}], "expected_revision": 41}, "conflict"),
    ({"version": 1, "expected_revision": 0}, "malformed_request"),
    ({"version": 1, "totems": "all"}, "malformed_request"),
])
def test_bad_world_input_is_refused_and_changes_nothing(service, request_body, code):
    _, client = service
    (_, before), = ask(client, KEYS.world, {"version": 1})
    (kind, body), = ask(client, KEYS.command_world, request_body)
    assert (kind, body["error"]["code"]) == ("err", code), body
    (_, after), = ask(client, KEYS.world, {"version": 1})
    assert after == before
    (kind, _), = ask(client, KEYS.plan, {"version": 1, "to_cell": [9, 9]})
    assert kind == "ok"  # still serving


def test_a_pick_of_a_totem_whose_place_is_unknown_is_refused(service):
    svc, client = service
    from scenes.world import TotemStatus

    svc.world.marked(["t1"], TotemStatus.UNKNOWN)
    for pick in ("t1", [2, 2]):
        (kind, body), = ask(client, KEYS.plan, {"version": 1, "pick": pick, "place": [9, 9]})
        assert (kind, body["error"]["code"]) == ("err", "totem_not_available")
        assert body["error"]["detail"] == {"totem": "t1", "status": "unknown"}
    (kind, body), = ask(client, KEYS.plan, {"version": 1, "pick": "t7", "place": [9, 9]})
    assert (kind, body["error"]["code"]) == ("err", "unknown_totem")


def test_a_held_totem_is_carried_and_put_down_by_a_place_task(service):
    """A client says the gripper holds t1: plans carry it, a pick or a descent
    is refused, a task with only place puts it down, then it can be picked."""
    _, client = service
    (kind, world), = ask(client, KEYS.command_world, {"version": 1, "totems": [
        {"id": "t1", "cell": [2, 2], "status": "held"}, {"id": "t2", "cell": [2, 2]}]})
    assert kind == "ok", world  # held: not on the table, so (2, 2) is free for t2
    (kind, body), = ask(client, KEYS.plan, {"version": 1, "pick": "t2", "place": [9, 9]})
    assert (kind, body["error"]["code"]) == ("err", "invalid_input")
    assert "holds totem 't1'" in body["error"]["message"]
    (kind, body), = ask(client, KEYS.plan, {"version": 1, "to_cell": [9, 9]})
    assert (kind, body["error"]["code"]) == ("err", "invalid_input")
    (kind, body), = ask(client, KEYS.plan, {"version": 1, "pick": "t1", "place": [9, 9]})
    assert kind == "err"
    (kind, body), = ask(client, KEYS.plan, {"version": 1, "tasks": [
        {"place": [9, 9]}, {"pick": "t1", "place": [9, 5]}, {"place": [1, 1]}]}, timeout=120)
    # A chain with a failed task is an error reply with that task's code.
    assert (kind, body["error"]["code"]) == ("err", "invalid_input"), body
    done = body["error"]["detail"]["tasks"]
    assert [t["status"] for t in done] == ["planned", "planned", "failed"]
    assert [e["action"] for e in done[0]["trajectory"]["gripper"]] == ["open"]  # over (9, 9)
    # the third: nothing is held any more once t1 stands in (9, 9)
    assert done[2]["error"]["code"] == "invalid_input"
    assert "holds no totem" in done[2]["error"]["message"]
    (kind, world), = ask(client, KEYS.world, {"version": 1})
    assert world["totems"][0]["status"] == "held"  # planned only: the world is unchanged
    (kind, body), = ask(client, KEYS.command_world, {"version": 1, "totems": [
        {"id": "a", "cell": [2, 2], "status": "held"},
        {"id": "b", "cell": [9, 9], "status": "held"}]})
    assert (kind, body["error"]["code"]) == ("err", "invalid_world")


def test_chained_tasks_without_execute_plan_against_the_world_each_leaves(service):
    _, client = service
    tasks = [{"pick": "t1", "place": [9, 9]}, {"pick": [9, 9], "place": [8, 3]},
             {"pick": "t1", "place": [2, 2]}, {"pick": [2, 2], "place": [5, 5]}]
    progress = []
    subscriber = client.declare_subscriber(
        KEYS.task_progress, lambda s: progress.append(json.loads(s.payload.to_bytes())))
    time.sleep(0.2)
    (kind, error), = ask(client, KEYS.plan, {"version": 1, "tasks": tasks, "id": "chain"},
                         timeout=120)
    assert (kind, error["error"]["code"]) == ("err", "invalid_input"), error
    body = error["error"]["detail"]
    assert body["id"] == "chain"
    statuses = [t["status"] for t in body["tasks"]]
    assert statuses == ["planned", "planned", "planned", "failed"]
    assert body["tasks"][3]["error"]["code"] == "invalid_input"  # the robot's cell
    first, second = body["tasks"][0]["trajectory"], body["tasks"][1]["trajectory"]
    assert second["q"][0] == first["q"][-1]  # each task starts where the last one ended
    (_, world), = ask(client, KEYS.world, {"version": 1})
    assert world["revision"] == 0 and world["totems"][0]["cell"] == [2, 2]  # nothing executed
    deadline = time.monotonic() + 5
    while len(progress) < 4 and time.monotonic() < deadline:
        time.sleep(0.05)
    subscriber.undeclare()
    assert [(p["index"], p["status"], p["id"]) for p in progress] == [
        (0, "planned", "chain"), (1, "planned", "chain"), (2, "planned", "chain"),
        (3, "failed", "chain")]


def test_every_hostile_request_gets_its_code_and_the_next_plan_is_served(service):
    """The hostile payloads of bench/bench_hostile.py (just under and over
    every limit of a plan request, deep nesting, 10.8 MB of joints), a
    world put with an overflowing position, and a world put nested as deep
    as fits, each sent to the running service: each gets its typed code,
    and a plan sent right after it is served."""
    from bench.bench_hostile import CASES, nested

    _, client = service
    cases = [(KEYS.plan, case.build(), case.code) for case in CASES
             if case.kind == "plan_request" and case.code]
    cases += [
        (KEYS.command_world, json.dumps({"version": 1, "totems": [
            {"xy_m": [1e308, 1e308]}]}).encode(), "invalid_world"),
        (KEYS.command_world, nested(32), "malformed_request"),
        (KEYS.ik, nested(10_000), "request_too_large"),
    ]
    assert len(cases) >= 10
    for key, payload, code in cases:
        (kind, body), = ask(client, key, payload)
        assert (kind, body["error"]["code"]) == ("err", code), (len(payload), body)
        (kind, _), = ask(client, KEYS.plan, {"version": 1, "to_cell": [9, 9]})
        assert kind == "ok"
