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
    service = PlannerService(scene, session, KEYS, ServiceOptions(workers=1, max_in_flight=2))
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


def test_a_failed_warm_up_is_a_typed_start_failure_and_declares_nothing(
    scene, endpoint, session_factory, monkeypatch
):
    from planner.plan import Planner
    from transport.planner_service import ServiceStartFailed

    def broken(self):  # type: ignore[no-untyped-def]
        raise MemoryError("no room for the NLP")

    monkeypatch.setattr(Planner, "warm_up", broken)
    session = session_factory(listen=[endpoint])
    client = session_factory(connect=[endpoint])
    service = PlannerService(scene, session, KEYS, ServiceOptions(workers=2))
    with pytest.raises(ServiceStartFailed) as failure:
        service.start()
    assert failure.value.code == "start_failed"
    assert failure.value.detail() == {"stage": "warm-up",
                                      "reason": "MemoryError: no room for the NLP"}
    time.sleep(0.3)
    assert list(client.liveliness().get(f"{KEYS.prefix}/alive/**", timeout=1.0)) == []
    assert ask(client, KEYS.plan, {"version": 1, "to_cell": [9, 9]}, timeout=1.0) == []
