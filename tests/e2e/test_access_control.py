"""Access control end to end: every role × key × action, on the planner's
and on the driver's endpoint, with the configs `armplan credentials` writes
(docs/ops.md), real processes and real Zenoh sessions.

A denied action must get nothing and change nothing. "Nothing" is
established with a barrier, never a sleep: right after the denied action
the same session asks something it may (the world), whose answer comes
after the denied message on the same link, and the world's revision, the
driver's last trajectory id and its servo goals are read after that
answer.

The same matrix, run with the planner's or the driver's access control
removed, must find violations: the test can fail.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from tests.e2e.conftest import (
    PREFIX,
    Stack,
    alive,
    client_session,
    copy_deploy_configs,
    query,
    socket_dir,
    start_stack,
    wait_for,
    wait_linked,
)

pytestmark = pytest.mark.timeout(420)

ROLES = ("observer", "operator", "commander")
EVERYONE = set(ROLES)
TRAJECTORY_HOME = {  # a 1 s stay at home: harmless if it ever ran
    "version": 1, "joint_names": ["base_yaw", "shoulder", "elbow", "wrist_pitch", "wrist_roll"],
    "t": [0.0, 1.0],
    "q": [[0.0, 1.0472, -0.5236, 0.5236, 0.0]] * 2, "qd": [[0.0] * 5] * 2,
    "qdd": [[0.0] * 5] * 2}


def _passwords(workdir: Path) -> dict[str, str]:
    return dict(line.split(":", 1) for line in (workdir / "credentials.txt").read_text().split())


def _without_access_control(path: Path) -> None:
    """Strip the access_control block of a config `armplan credentials` wrote."""
    body = json.loads(re.sub(r"^//.*$", "", path.read_text(), flags=re.M))
    body.pop("access_control")
    path.write_text(json.dumps(body))


@dataclass
class Watch:
    """What the test itself sees through a role allowed to read: the
    driver's latest state."""

    session: zenoh.Session
    states: list[dict] = field(default_factory=list)

    def last_trajectory_id(self) -> int | None:
        return self.states[-1].get("last_trajectory_id") if self.states else None

    def goals(self) -> tuple[object, object]:
        """What the driver commands the servos: the joints' goals and the gripper's."""
        last = self.states[-1] if self.states else {}
        return tuple(last.get("q_cmd_rad") or ()), last.get("gripper_tick")


@pytest.fixture(scope="module")
def secured(tmp_path_factory) -> Iterator[tuple[Stack, dict[str, str], Watch]]:
    yield from _secured(tmp_path_factory.mktemp("acl"), strip=None)


def _secured(workdir: Path, strip: str | None) -> Iterator[tuple[Stack, dict[str, str], Watch]]:
    sockets = socket_dir()
    configs = copy_deploy_configs(workdir, sockets)
    if strip is not None:
        _without_access_control(configs[strip])
    stack = start_stack(workdir, {k: str(v) for k, v in configs.items()}, sockets)
    passwords = _passwords(workdir)
    session = client_session([stack.planner_ep, stack.driver_ep], "commander",
                             passwords["commander"])
    watch = Watch(session)
    subscriber = session.declare_subscriber(
        f"{PREFIX}/state", lambda s: watch.states.append(json.loads(s.payload.to_bytes())))
    try:
        wait_linked(stack, "observer", passwords["observer"])
        wait_for(lambda: {f"{PREFIX}/alive/planner", f"{PREFIX}/alive/driver"} <= alive(session),
                 90.0, "the commander linked to both", stack)
        wait_for(lambda: watch.states and watch.states[-1]["status"] == "idle", 60.0,
                 "the driver idle", stack)
        yield stack, passwords, watch
    finally:
        subscriber.undeclare()
        session.close()
        stack.stop_all()


def _world(session: zenoh.Session) -> dict | None:
    replies = query(session, f"{PREFIX}/world", {"version": 1}, timeout=10.0)
    return replies[0][1] if replies and replies[0][0] == "ok" else None


def _session(endpoint: str, role: str, passwords: dict[str, str]) -> zenoh.Session:
    """A session as ``role`` once it has learnt the planner's queryables: a
    put or a query sent before that would be dropped for want of a route,
    and a denial would look like one."""
    session = client_session([endpoint], role, passwords[role], pinned=True)
    wait_for(lambda: _world(session) is not None, 30.0, f"{role} connected to {endpoint}")
    return session


def _revision(watch: Watch) -> int:
    world = _world(watch.session)
    assert world is not None
    return int(world["revision"])


def _plan_reply_count(session: zenoh.Session) -> int:
    return len(query(session, f"{PREFIX}/plan", {"version": 1, "to_cell": [9, 9]}, timeout=20.0))


def _actions(watch: Watch) -> dict[str, tuple[set[str], object]]:
    """Each action: the roles allowed it, and how to try it. A try returns
    whether it reached the service at all (any reply, an error too) and
    whether it worked; an action that is not a query returns one answer
    for both."""

    def ok(replies: list) -> bool:
        return bool(replies) and all(kind == "ok" for kind, _ in replies)

    def refused_typed(code: str):  # type: ignore[no-untyped-def]
        # Allowed to ask, refused by the service with a typed error: "worked"
        # means it got that error (and, the barrier shows, changed nothing).
        return lambda replies: bool(replies) and replies[0][0] == "err" and \
            replies[0][1]["error"]["code"] == code

    def ask(key: str, body: object, check=ok, timeout: float = 20.0):  # type: ignore[no-untyped-def]
        def attempt(s: zenoh.Session) -> tuple[bool, bool]:
            replies = query(s, f"{PREFIX}/{key}", body, timeout=timeout)
            return bool(replies), check(replies)
        return attempt

    def world_put(s: zenoh.Session) -> bool:
        before = _revision(watch)
        replies = query(s, f"{PREFIX}/command/world", {"version": 1, "totems": [
            {"id": "t1", "cell": [2, 2]}]}, timeout=10.0)
        return ok(replies) and replies[0][1]["revision"] == before + 1

    def state(s: zenoh.Session) -> bool:
        seen: list[bytes] = []
        subscriber = s.declare_subscriber(f"{PREFIX}/state",
                                          lambda sample: seen.append(sample.payload.to_bytes()))
        try:
            # Half a second of the driver's 50 Hz, as the test's own reader sees it.
            enough = len(watch.states) + 25
            wait_for(lambda: len(watch.states) >= enough, 10.0, "the driver's state")
            return bool(seen)
        finally:
            subscriber.undeclare()

    def forge_state(s: zenoh.Session) -> bool:
        # A forged idle state that says a later trajectory was taken. The
        # test's commander receives the planner's view of the world only:
        # a forged sample the planner took would show up as a driver state
        # no real driver sends (cycle -1) to the commander's subscriber too.
        forged = {"version": 1, "status": "idle", "cycle": -1, "q_rad": [0.5] * 5,
                  "last_trajectory_id": 10**6, "finished_trajectory_id": None}
        for _ in range(20):
            s.put(f"{PREFIX}/state", json.dumps(forged))
        _world(s)  # the barrier
        _world(watch.session)
        return any(sample.get("cycle") == -1 for sample in watch.states[-200:])

    def fake_planner(s: zenoh.Session) -> bool:
        # A client that declares a plan queryable would be a second planner.
        queryable = s.declare_queryable(f"{PREFIX}/plan", lambda q: q.reply(
            q.key_expr, json.dumps({"version": 1, "fake": True})))
        try:
            _world(s)
            return _plan_reply_count(watch.session) > 1
        finally:
            queryable.undeclare()

    def fake_driver_token(s: zenoh.Session) -> bool:
        token = s.liveliness().declare_token(f"{PREFIX}/alive/driver")
        try:
            _world(s)
            replies = [r for r in watch.session.liveliness().get(f"{PREFIX}/alive/driver",
                                                                 timeout=2.0) if r.ok is not None]
            return len(replies) > 1
        finally:
            token.undeclare()

    return {
        "plan": (EVERYONE, ask("plan", {"version": 1, "to_cell": [9, 9]})),
        "ik": (EVERYONE, ask("ik", {"version": 1, "cell": [9, 9]})),
        "world get": (EVERYONE, ask("world", {"version": 1})),
        "state": (EVERYONE, state),
        "alive": (EVERYONE, lambda s: {f"{PREFIX}/alive/planner", f"{PREFIX}/alive/driver"}
                  <= alive(s)),
        "execute on the read key": (EVERYONE, ask(
            "plan", {"version": 1, "to_cell": [9, 9], "execute": True},
            refused_typed("command_key_required"))),
        "world put on the read key": (EVERYONE, ask(
            "world", {"version": 1, "totems": [{"id": "t1", "cell": [2, 2]}]},
            refused_typed("command_key_required"))),
        "command/plan": ({"commander"}, ask("command/plan", {"version": 1, "to_cell": [9, 9]})),
        "command/world put": ({"commander"}, world_put),
        "command/execute": (set(), ask("command/execute", TRAJECTORY_HOME, timeout=10.0)),
        "command/reset": ({"operator"}, ask("command/reset", {}, timeout=10.0)),
        # The emulator's fault key of driver --sim: no role's.
        "sim/fault": (set(), ask("sim/fault", {"version": 1, "cut_power": [6]}, timeout=10.0)),
        "forged state": (set(), forge_state),
        "a second plan queryable": (set(), fake_planner),
        "a fake alive/driver": (set(), fake_driver_token),
    }


def _matrix(stack: Stack, passwords: dict[str, str], watch: Watch) -> list[str]:
    """Every role × endpoint × action: the violations found (an allowed
    action that failed, a denied one that worked or changed something)."""
    actions = _actions(watch)
    violations = []
    for endpoint_name, endpoint in (("planner", stack.planner_ep), ("driver", stack.driver_ep)):
        for role in ROLES:
            session = _session(endpoint, role, passwords)
            try:
                for name, (allowed, attempt) in actions.items():
                    revision, taken, goals = (_revision(watch), watch.last_trajectory_id(),
                                              watch.goals())
                    outcome = attempt(session)
                    reached, worked = outcome if isinstance(outcome, tuple) else (outcome,) * 2
                    _world(session)  # the barrier, then the state read after it
                    changed = (_revision(watch) != revision or watch.last_trajectory_id() != taken
                               or watch.goals() != goals)
                    where = f"{role} at the {endpoint_name}: {name}"
                    if role in allowed and not worked:
                        violations.append(f"{where}: allowed, but it did not work")
                    if role not in allowed and reached:
                        violations.append(f"{where}: denied, but it reached the service")
                    if changed and name != "command/world put":
                        violations.append(f"{where}: it changed the world or the driver")
            finally:
                session.close()
    return violations


def test_every_role_does_what_it_may_and_nothing_else(secured):
    stack, passwords, watch = secured
    assert _matrix(stack, passwords, watch) == []


def test_strangers_reach_nothing(secured):
    stack, _, _ = secured
    for user, password in ((None, None), ("planner", "wrong"), ("observer", "wrong")):
        stranger = client_session([stack.planner_ep, stack.driver_ep], user, password)
        try:
            assert query(stranger, f"{PREFIX}/ik", {"version": 1, "cell": [9, 9]},
                         timeout=3.0) == []
            assert query(stranger, f"{PREFIX}/command/execute", TRAJECTORY_HOME,
                         timeout=3.0) == []
            assert alive(stranger) == set()
        finally:
            stranger.close()


def _state_when(watch: Watch, predicate, what: str, stack: Stack) -> dict:  # type: ignore[no-untyped-def]
    try:
        return wait_for(lambda: watch.states and predicate(watch.states[-1]) and watch.states[-1],
                        60.0, what, stack)
    except AssertionError as error:  # say what the driver last said of itself
        last = watch.states[-1] if watch.states else {}
        raise AssertionError(f"{error}\n--- the driver's last state: status "
                             f"{last.get('status')}, last_fault {last.get('last_fault')}") from None


def test_stop_is_the_operators_and_commanders_and_forgery_moves_no_totem(secured):
    """During a commander's executed pick-and-place the observer forges a
    driver state that would mark the carried totem unknown (a later
    trajectory taken) and sends stop, on both endpoints: the motion runs to
    its end and the totem is known at its place. Then the operator (at the
    driver's endpoint) stops the way back, and a commander (at the
    planner's) a third motion: both stop."""
    stack, passwords, watch = secured
    commander = watch.session
    (kind, _), = query(commander, f"{PREFIX}/command/world", {"version": 1, "totems": [
        {"id": "t1", "cell": [2, 2]}]})
    assert kind == "ok"
    (kind, body), = query(commander, f"{PREFIX}/command/plan", {
        "version": 1, "pick": "t1", "place": [9, 9], "execute": True}, timeout=120.0)
    assert kind == "ok" and body["execution"]["accepted"], body
    tid = body["execution"]["trajectory_id"]
    _state_when(watch, lambda s: s.get("trajectory_id") == tid, "the execution", stack)
    forged = {"version": 1, "status": "idle", "last_trajectory_id": tid + 1,
              "finished_trajectory_id": None, "q_rad": [0.0] * 5}
    for endpoint in (stack.planner_ep, stack.driver_ep):
        observer = _session(endpoint, "observer", passwords)
        try:
            for _ in range(20):
                observer.put(f"{PREFIX}/state", json.dumps(forged))
            observer.put(f"{PREFIX}/command/stop", json.dumps({"version": 1}))
            assert _world(observer) is not None  # the barrier
        finally:
            observer.close()
        assert watch.states[-1].get("trajectory_id") == tid, "the observer's stop stopped it"
    done = _state_when(watch, lambda s: s.get("finished_trajectory_id") == tid,
                       "the motion's end", stack)
    assert done["finished_trajectory_id"] == tid
    totem = wait_for(lambda: (w := _world(commander)) and w["totems"][0]["status"] != "moving"
                     and w["totems"][0], 30.0, "the world to follow", stack)
    assert totem["status"] == "known" and totem["cell"] == [9, 9], totem
    # The way back, stopped by the operator at the driver's endpoint.
    operator = _session(stack.driver_ep, "operator", passwords)
    try:
        _stop_a_move(stack, watch, commander, operator, [2, 2])
    finally:
        operator.close()
    totem = wait_for(lambda: (w := _world(commander)) and w["totems"][0]["status"] != "moving"
                     and w["totems"][0], 30.0, "the world to follow the stop", stack)
    assert totem["status"] == "unknown", totem
    # Once more, stopped by a commander at the planner's endpoint (it passes
    # the stop on to the driver).
    commanding = _session(stack.planner_ep, "commander", passwords)
    try:
        (kind, _), = query(commanding, f"{PREFIX}/command/world", {"version": 1, "totems": [
            {"id": "t1", "cell": [2, 2]}]})
        assert kind == "ok"
        _stop_a_move(stack, watch, commanding, commanding, [9, 9])
    finally:
        commanding.close()


def _stop_a_move(stack: Stack, watch: Watch, mover: zenoh.Session, stopper: zenoh.Session,
                 place: list[int]) -> None:
    """``mover`` executes t1 to ``place``; ``stopper`` stops it once it moves:
    the driver ends it unfinished."""
    wait_for(lambda: watch.states[-1]["status"] == "idle", 30.0, "idle", stack)
    (kind, body), = query(mover, f"{PREFIX}/command/plan", {
        "version": 1, "from": "current", "pick": "t1", "place": place, "execute": True},
        timeout=120.0)
    assert kind == "ok" and body["execution"]["accepted"], body
    tid = body["execution"]["trajectory_id"]
    _state_when(watch, lambda s: s.get("trajectory_id") == tid, "the motion", stack)
    stopper.put(f"{PREFIX}/command/stop", json.dumps({"version": 1}))
    assert _world(stopper) is not None  # the barrier
    stopped = _state_when(watch, lambda s: s["status"] == "idle", "the stop", stack)
    assert stopped["finished_trajectory_id"] != tid


@pytest.mark.parametrize("strip", ["planner", "driver"])
def test_the_matrix_finds_a_missing_access_control(tmp_path, strip):
    """Without the planner's ACL an observer executes through the planner;
    without the driver's, it sends the driver a trajectory itself."""
    for stack, passwords, watch in _secured(tmp_path, strip):
        violations = _matrix(stack, passwords, watch)
        expected = {
            "planner": "observer at the planner: command/plan: denied, but it reached the service",
            "driver": "observer at the driver: command/execute: denied, but it reached the "
                      "service"}
        assert expected[strip] in violations, violations
