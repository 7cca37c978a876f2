"""The documented access-controlled setup (deploy/zenoh/): only the planner's
credentials may query the driver's execute key, the planner's and the
operator's its reset key; sessions without valid credentials reach nothing."""

from __future__ import annotations

import json

import pytest

from tests.e2e.conftest import (
    PREFIX,
    alive,
    client_session,
    copy_deploy_configs,
    query,
    start_stack,
    wait_driver_idle,
    wait_for,
)

pytestmark = pytest.mark.timeout(240)


def _passwords(workdir) -> dict[str, str]:
    lines = (workdir / "credentials.txt").read_text().split()
    return dict(line.split(":", 1) for line in lines)


def test_only_the_planner_may_execute(tmp_path):
    configs = copy_deploy_configs(tmp_path)
    stack = start_stack(tmp_path, {k: str(v) for k, v in configs.items()})
    passwords = _passwords(tmp_path)
    # As deploy/zenoh/client.json5: the observer connects to the planner.
    observer = client_session([stack.planner_ep], "observer", passwords["observer"])
    try:
        wait_for(lambda: {f"{PREFIX}/alive/planner", f"{PREFIX}/alive/driver"}
                 <= alive(observer), 90.0, "liveliness through authentication", stack)
        # An authenticated observer asks the driver directly: refused (no reply
        # reaches it), though the trajectory itself would be acceptable.
        plan = query(observer, f"{PREFIX}/plan", {"version": 1, "to_cell": [9, 9]})
        assert plan[0][0] == "ok"
        direct = client_session([stack.driver_ep], "observer", passwords["observer"])
        try:
            assert query(direct, f"{PREFIX}/execute", plan[0][1]["trajectory"],
                         timeout=5.0) == []
            assert query(direct, f"{PREFIX}/reset", {}, timeout=3.0) == []  # nor reset
        finally:
            direct.close()
        # The operator may reset the driver (idle: nothing to do), not execute.
        operator = client_session([stack.driver_ep], "operator", passwords["operator"])
        try:
            (kind, answer), = query(operator, f"{PREFIX}/reset", {})
            assert kind == "ok" and answer["status"] == "idle", answer
            assert query(operator, f"{PREFIX}/execute", plan[0][1]["trajectory"],
                         timeout=3.0) == []
        finally:
            operator.close()
        # Through the planner (the planner's credentials): accepted.
        wait_driver_idle(observer)
        kind, body = query(observer, f"{PREFIX}/plan",
                           {"version": 1, "to_cell": [9, 9], "execute": True})[0]
        assert kind == "ok"
        assert body["execution"].get("accepted") is True, body["execution"]
        # The observer still reads the driver's state.
        samples = []
        subscriber = observer.declare_subscriber(
            f"{PREFIX}/state", lambda s: samples.append(json.loads(s.payload.to_bytes())))
        wait_for(lambda: samples, 10.0, "state through the ACL", stack)
        subscriber.undeclare()
        # Without credentials, or with a wrong password: nothing at all.
        for user, password in ((None, None), ("planner", "wrong")):
            stranger = client_session([stack.planner_ep, stack.driver_ep], user, password)
            try:
                assert query(stranger, f"{PREFIX}/ik", {"version": 1, "cell": [9, 9]},
                             timeout=3.0) == []
                assert query(stranger, f"{PREFIX}/execute", plan[0][1]["trajectory"],
                             timeout=3.0) == []
                assert alive(stranger) == set()
            finally:
                stranger.close()
    finally:
        observer.close()
        stack.stop_all()
