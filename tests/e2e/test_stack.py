"""The product end to end: emulator + driver, planner, and a plain client."""

from __future__ import annotations

import json
import threading

import pytest

from tests.e2e.conftest import (
    PREFIX,
    alive,
    client_session,
    query,
    start_stack,
    wait_driver_idle,
    wait_for,
)

pytestmark = pytest.mark.timeout(300)

TICK_RAD = 2 * 3.141592653589793 / 4096


def _latest_state(session, timeout_s: float = 5.0) -> dict:
    box: list[dict] = []
    subscriber = session.declare_subscriber(
        f"{PREFIX}/state", lambda s: box.append(json.loads(s.payload.to_bytes())))
    try:
        wait_for(lambda: box, timeout_s, "a state sample")
        return box[-1]
    finally:
        subscriber.undeclare()


def _wait_finished(session, trajectory_id: int, timeout_s: float) -> dict:
    def done():
        state = _latest_state(session)
        assert state["status"] != "fault", state["fault"]
        return state if (state["status"] == "idle"
                         and state["last_trajectory_id"] == trajectory_id) else None
    return wait_for(done, timeout_s, f"trajectory {trajectory_id} to finish")


def test_pick_and_place_runs_and_the_servos_end_where_the_plan_ends(stack):
    client = stack.client
    wait_driver_idle(client)
    replies = query(client, f"{PREFIX}/command/plan", {"version": 1, "from": "home", "pick": [2, 2],
                                                "place": [9, 9], "execute": True, "id": "e2e"})
    assert [kind for kind, _ in replies] == ["ok"], replies
    reply = replies[0][1]
    assert reply["id"] == "e2e"
    execution = reply["execution"]
    assert execution["accepted"] is True, execution
    trajectory = reply["trajectory"]
    assert [g["action"] for g in trajectory["gripper"]] == ["open", "close", "open"]
    state = _wait_finished(client, execution["trajectory_id"], execution["expected_s"] + 30)
    final = trajectory["q"][-1]
    for present, planned in zip(state["q_rad"], final, strict=True):
        assert abs(present - planned) <= 3 * TICK_RAD + 1e-9
    # The servos (joints and gripper) report no error bits.
    assert all(not servo["errors"] for servo in state["servos"])


def test_bad_requests_get_error_codes_and_the_service_keeps_answering(stack):
    client = stack.client
    cases = [
        (b"{not json", "malformed_request"),
        (json.dumps({"version": 3, "to_cell": [9, 9]}).encode(), "unsupported_version"),
        (json.dumps({"version": 1, "to_cell": [5, 5]}).encode(), None),
        (json.dumps({"version": 1, "to_cell": [12, 1]}).encode(), "cell_out_of_grid"),
        (b" " * (17 << 20), "request_too_large"),
    ]
    for payload, code in cases:
        replies = query(client, f"{PREFIX}/plan", payload)
        assert len(replies) == 1 and replies[0][0] == "err", replies
        if code is not None:
            assert replies[0][1]["error"]["code"] == code
    # The driver refuses a trajectory that jumps away from the arm, and an
    # unauthenticated deployment would not even get here (see the ACL test).
    bad = {"version": 1, "joint_names": ["a"] * 5, "t": [0.0, 1.0],
           "q": [[2.0] * 5, [2.0] * 5], "qd": [[0.0] * 5] * 2, "qdd": [[0.0] * 5] * 2}
    kind, body = query(client, f"{PREFIX}/command/execute", bad)[0]
    assert kind == "err" and body["error"]["code"]
    kind, body = query(client, f"{PREFIX}/ik", {"version": 1, "cell": [9, 9]})[0]
    assert kind == "ok" and body["within_limits"][0] is True


def test_load_eight_clients_fifty_queries_no_lost_or_duplicated_replies(stack):
    errors: list[str] = []
    counts: dict[str, int] = {}
    lock = threading.Lock()

    def client_loop(index: int) -> None:
        session = client_session([stack.planner_ep])
        try:
            for n in range(50):
                request_id = f"c{index}-{n}"
                replies = query(session, f"{PREFIX}/plan",
                                {"version": 1, "to_cell": [9, 9], "id": request_id})
                with lock:
                    for kind, body in replies:
                        key = body.get("id", request_id) if kind == "ok" else request_id
                        counts[key] = counts.get(key, 0) + 1
                        if kind == "err" and body["error"]["code"] != "busy":
                            errors.append(body["error"]["code"])
                    if not replies:
                        errors.append(f"{request_id}: no reply")
        finally:
            session.close()

    threads = [threading.Thread(target=client_loop, args=(i,)) for i in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(280)
    assert not errors, errors[:5]
    assert len(counts) == 400
    assert set(counts.values()) == {1}


def test_killing_the_planner_during_execution_lets_the_driver_finish(tmp_path):
    stack = start_stack(tmp_path)
    client = client_session([stack.planner_ep, stack.driver_ep])
    try:
        wait_for(lambda: {f"{PREFIX}/alive/planner", f"{PREFIX}/alive/driver"} <= alive(client),
                 90.0, "liveliness", stack)
        wait_driver_idle(client)
        replies = query(client, f"{PREFIX}/command/plan", {"version": 1, "to_cell": [1, 1],
                                                    "execute": True})
        execution = replies[0][1]["execution"]
        assert execution["accepted"], execution
        final = replies[0][1]["trajectory"]["q"][-1]
        stack.kill("planner")
        wait_for(lambda: f"{PREFIX}/alive/planner" not in alive(client), 15.0,
                 "the planner's liveliness token to go", stack)
        state = _wait_finished(client, execution["trajectory_id"], execution["expected_s"] + 30)
        for present, planned in zip(state["q_rad"], final, strict=True):
            assert abs(present - planned) <= 3 * TICK_RAD + 1e-9
    finally:
        client.close()
        stack.stop_all()


def test_killing_the_driver_makes_the_planner_report_it_gone(tmp_path):
    stack = start_stack(tmp_path)
    client = client_session([stack.planner_ep])
    try:
        wait_for(lambda: {f"{PREFIX}/alive/planner", f"{PREFIX}/alive/driver"} <= alive(client),
                 90.0, "liveliness", stack)
        stack.kill("driver")
        wait_for(lambda: f"{PREFIX}/alive/driver" not in alive(client), 15.0,
                 "the driver's liveliness token to go", stack)
        wait_for(lambda: "driver gone" in stack.log("planner"), 15.0,
                 "the planner to log the driver gone", stack)
        kind, body = query(client, f"{PREFIX}/command/plan", {"version": 1, "to_cell": [9, 9],
                                                      "execute": True})[0]
        # Not executed: an error reply (a client that checks reply.ok sees it),
        # with the plan and the driver's answer in its detail.
        assert kind == "err", body
        error = body["error"]
        assert error["code"] == "execution_refused"
        assert error["detail"]["reason"] == "driver_unavailable"
        assert error["detail"]["execution"]["error"]["code"] == "driver_unavailable"
        assert len(error["detail"]["trajectory"]["t"]) > 10
    finally:
        client.close()
        stack.stop_all()
