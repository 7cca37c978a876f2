"""One planner per prefix: a second `armplan serve` exits non-zero naming
the first, also when both start at once; a planner restarted right after a
crash is not refused by its dead predecessor; a query gets one reply."""

from __future__ import annotations

import re
import subprocess

import pytest

from tests.e2e.conftest import PREFIX, client_session, live_stack, query, unix, wait_for

pytestmark = pytest.mark.timeout(300)

REFUSAL = re.compile(r"another planner already serves armplan/mx28_arm \(pid (\d+)")


def _serve(stack, name: str, listen: str) -> subprocess.Popen:  # type: ignore[no-untyped-def]
    return stack.spawn(name, "serve", "--listen", listen, "--connect", stack.driver_ep,
                       "--world-file", str(stack.workdir / f"{name}.world.json"))


def _refused_by(stack, name: str, first: subprocess.Popen) -> None:  # type: ignore[no-untyped-def]
    process = stack.processes[name]
    stack.killed.add(name)  # its exit is expected
    assert process.wait(120) == 2, stack.log(name)
    match = REFUSAL.search(stack.log(name))
    assert match is not None, stack.log(name)
    assert int(match.group(1)) == first.pid


def _one_reply(client) -> None:  # type: ignore[no-untyped-def]
    replies = query(client, f"{PREFIX}/plan", {"version": 1, "to_cell": [9, 9]})
    assert [kind for kind, _ in replies] == ["ok"], replies


def test_a_second_planner_is_refused_and_a_query_gets_one_reply(tmp_path):
    with live_stack(tmp_path) as (stack, client):
        first = stack.processes["planner"]
        # On another socket of its own, linked to the same driver: it sees
        # the first planner's claim through the driver.
        _serve(stack, "second", unix(stack.sockets, "second"))
        _refused_by(stack, "second", first)
        # On the first one's own socket (the default case): the socket is
        # taken, and the refusal still names who holds it.
        _serve(stack, "third", stack.planner_ep)
        _refused_by(stack, "third", first)
        assert first.poll() is None
        _one_reply(client)


def test_two_planners_started_at_once_leave_one(tmp_path):
    with live_stack(tmp_path) as (stack, _):
        stack.kill("planner")
        a = _serve(stack, "a", unix(stack.sockets, "a"))
        b = _serve(stack, "b", unix(stack.sockets, "b"))
        wait_for(lambda: a.poll() is not None or b.poll() is not None, 120.0,
                 "one of two planners to give way", None)
        loser, winner = ("a", b) if a.poll() is not None else ("b", a)
        _refused_by(stack, loser, winner)
        name = "b" if loser == "a" else "a"
        wait_for(lambda: "ready" in stack.log(name), 120.0, "the planner that serves", stack)
        assert winner.poll() is None
        # A client of both sockets and the driver: one answer.
        both = client_session([unix(stack.sockets, "a"), unix(stack.sockets, "b"),
                               stack.driver_ep])
        try:
            wait_for(lambda: query(both, f"{PREFIX}/world", {"version": 1}, timeout=5.0),
                     30.0, "the client linked", stack)
            _one_reply(both)
        finally:
            both.close()


def test_a_planner_restarted_after_a_crash_serves(tmp_path):
    with live_stack(tmp_path) as (stack, client):
        stack.kill("planner")  # SIGKILL: its claim was never released
        again = _serve(stack, "restarted", stack.planner_ep)
        wait_for(lambda: "ready" in stack.log("restarted"), 120.0, "the restarted planner",
                 stack)
        assert again.poll() is None
        _one_reply(client)
