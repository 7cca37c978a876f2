"""The world stays true through faults, with real processes: a planner
killed (SIGKILL) or stopped (SIGTERM) in the middle of an executed pick
comes back with the totem where the driver set it down; a driver killed
in the middle leaves it unknown, and no plan sets a totem into the cell it
may stand in; a world that cannot be written refuses the execution before
anything reaches the driver; a pulled cable waits for a person."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from tests.e2e.conftest import PREFIX, REPO, alive, live_stack, query, wait_for

pytestmark = pytest.mark.timeout(300)

TABLE = [{"id": "t1", "cell": [2, 2]}, {"id": "b", "cell": [8, 3]}]


class States:
    """The driver's state samples, as a client receives them."""

    def __init__(self, client) -> None:  # type: ignore[no-untyped-def]
        self.samples: list[dict] = []
        self._lock = threading.Lock()
        self.subscriber = client.declare_subscriber(f"{PREFIX}/state", self._on)

    def _on(self, sample) -> None:  # type: ignore[no-untyped-def]
        with self._lock:
            self.samples.append(json.loads(sample.payload.to_bytes()))

    def last(self) -> dict:
        with self._lock:
            return self.samples[-1] if self.samples else {}


def _world(client) -> dict:  # type: ignore[no-untyped-def]
    (kind, world), = query(client, f"{PREFIX}/world", {"version": 1})
    assert kind == "ok", world
    return world


def _totem(client, totem_id: str) -> dict:  # type: ignore[no-untyped-def]
    return next(t for t in _world(client)["totems"] if t["id"] == totem_id)


def _start_the_pick(stack, client, states: States) -> int:  # type: ignore[no-untyped-def]
    """Put the table, execute t1 (2,2) -> (9,9), and wait until it moves."""
    wait_for(lambda: states.last().get("status") == "idle", 60.0, "an idle driver", stack)
    (kind, _), = query(client, f"{PREFIX}/command/world", {"version": 1, "totems": TABLE})
    assert kind == "ok"
    (kind, reply), = query(client, f"{PREFIX}/command/plan", {
        "version": 1, "pick": "t1", "place": [9, 9], "execute": True}, timeout=120.0)
    assert kind == "ok" and reply["execution"]["accepted"], reply
    tid = int(reply["execution"]["trajectory_id"])
    wait_for(lambda: states.last().get("trajectory_id") == tid, 30.0, "the motion", stack)
    moving = _totem(client, "t1")
    assert moving["status"] == "moving" and moving["destination"] == [9, 9], moving
    return tid


def _place_onto_nine_nine_is_refused(client) -> None:  # type: ignore[no-untyped-def]
    (kind, body), = query(client, f"{PREFIX}/plan", {"version": 1, "pick": "b",
                                                     "place": [9, 9]}, timeout=120.0)
    assert kind == "err" and "(9, 9)" in body["error"]["message"], body


def _restart_planner(stack, args: list[str], client) -> None:  # type: ignore[no-untyped-def]
    stack.spawn("restarted", *args)
    wait_for(lambda: "ready" in stack.log("restarted"), 120.0, "the restarted planner", stack)
    wait_for(lambda: f"{PREFIX}/alive/planner" in alive(client), 30.0, "its liveliness", stack)


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM], ids=["kill", "term"])
def test_a_planner_gone_mid_motion_comes_back_with_the_totem_where_it_was_set(
        tmp_path, signum):
    with live_stack(tmp_path) as (stack, client):
        states = States(client)
        tid = _start_the_pick(stack, client, states)
        planner = stack.processes["planner"]
        args = list(planner.args[3:])
        stack.killed.add("planner")
        planner.send_signal(signum)
        planner.wait(30)
        if signum == signal.SIGTERM:
            # Stopped and started again once the motion is over: the driver
            # says the execution finished.
            wait_for(lambda: states.last().get("finished_trajectory_id") == tid, 60.0,
                     "the motion's end", stack)
        _restart_planner(stack, args, client)
        wait_for(lambda: _totem(client, "t1")["status"] != "moving", 60.0,
                 "the restarted planner to settle t1", stack)
        assert _totem(client, "t1") == {"id": "t1", "cell": [9, 9], "offset_m": [0.0, 0.0],
                                        "radius_m": 0.015, "height_m": 0.065,
                                        "status": "known"}
        outcome = "finished" if signum == signal.SIGTERM else "(running|finished)"
        assert re.search(rf"the driver says {outcome}", stack.log("restarted")), \
            stack.log("restarted")
        _place_onto_nine_nine_is_refused(client)
        states.subscriber.undeclare()


def test_a_driver_gone_mid_motion_leaves_the_totem_unknown_and_its_cells_taken(tmp_path):
    with live_stack(tmp_path) as (stack, client):
        states = States(client)
        _start_the_pick(stack, client, states)
        stack.kill("driver")
        wait_for(lambda: _totem(client, "t1")["status"] == "unknown", 30.0, "t1 unknown",
                 stack)
        totem = _totem(client, "t1")
        assert totem["cell"] == [2, 2] and totem["destination"] == [9, 9], totem
        _place_onto_nine_nine_is_refused(client)
        (kind, body), = query(client, f"{PREFIX}/plan", {"version": 1, "pick": "b",
                                                         "place": [2, 2]}, timeout=120.0)
        assert kind == "err" and "(2, 2)" in body["error"]["message"], body
        states.subscriber.undeclare()


def _tmpfs(path: Path, size: str) -> bool:
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=0700", "tmpfs",
                           str(path)], capture_output=True, check=False)
    return done.returncode == 0


def test_a_full_disk_refuses_the_execution_before_the_driver_gets_it(tmp_path):
    disk = tmp_path / "disk"
    if not _tmpfs(disk, "64k"):
        pytest.skip("mounting a small tmpfs needs root (CI has it)")
    try:
        with live_stack(tmp_path, world_file=disk / "world.json") as (stack, client):
            states = States(client)
            wait_for(lambda: states.last().get("status") == "idle", 60.0, "an idle driver",
                     stack)
            (kind, _), = query(client, f"{PREFIX}/command/world", {"version": 1,
                                                                   "totems": TABLE})
            assert kind == "ok"
            revision = _world(client)["revision"]
            filler = os.open(disk / "filler", os.O_WRONLY | os.O_CREAT, 0o600)
            try:  # the disk is full
                while os.write(filler, b"\0" * 512):
                    pass
            except OSError:
                pass
            finally:
                os.close(filler)
            taken = states.last().get("last_trajectory_id")
            (kind, body), = query(client, f"{PREFIX}/command/plan", {
                "version": 1, "pick": "t1", "place": [9, 9], "execute": True}, timeout=120.0)
            assert (kind, body["error"]["code"]) == ("err", "execution_not_started"), body
            assert "nothing was sent" in body["error"]["message"]
            # The barrier: a query to the driver's side after the refusal.
            query(client, f"{PREFIX}/executions", {"version": 1, "execution_id": "probe"})
            assert states.last().get("last_trajectory_id") == taken
            assert states.last().get("status") == "idle"
            world = _world(client)
            assert world["revision"] == revision
            assert _totem(client, "t1")["status"] == "known"
            states.subscriber.undeclare()
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_a_pulled_cable_waits_for_a_person_and_the_held_totem_is_unknown(tmp_path):
    """The emulated daisy chain loses power past servo 2 (armplan driver
    --sim's sim/fault key) while the gripper holds a totem: the driver faults
    bus_lost, the planner marks the held totem unknown, and with the power
    back the driver stays in its fault until `armplan driver reset`."""
    past = [3, 4, 5, 6]
    with live_stack(tmp_path) as (stack, client):
        states = States(client)
        wait_for(lambda: states.last().get("status") == "idle", 60.0, "an idle driver", stack)
        (kind, _), = query(client, f"{PREFIX}/command/world", {"version": 1, "totems": [
            {"id": "t1", "cell": [2, 2], "status": "held"}, {"id": "b", "cell": [8, 3]}]})
        assert kind == "ok"
        (kind, _), = query(client, f"{PREFIX}/sim/fault", {"version": 1, "cut_power": past})
        assert kind == "ok"
        lost = wait_for(lambda: (states.last().get("fault") or {}).get("cause") == "bus_lost"
                        and states.last(), 30.0, "bus_lost", stack)
        assert lost["fault"]["needs_reset"] is True and lost["fault"]["servo_id"] == 3
        wait_for(lambda: _totem(client, "t1")["status"] == "unknown", 30.0, "t1 unknown", stack)
        assert _totem(client, "b")["status"] == "known"
        (kind, _), = query(client, f"{PREFIX}/sim/fault", {"version": 1, "restore_power": past})
        assert kind == "ok"
        # The servos answer again; the driver still waits for a person.
        seen = len(states.samples)
        wait_for(lambda: len(states.samples) >= seen + 75, 30.0, "1.5 s of states", stack)
        assert all(s["status"] == "fault" for s in states.samples[seen:])
        reset = subprocess.run(
            [sys.executable, "-m", "transport.cli", "driver", "reset", "--connect",
             stack.driver_ep], cwd=REPO, capture_output=True, text=True, timeout=60,
            check=False)
        assert reset.returncode == 0, reset.stdout + reset.stderr
        wait_for(lambda: states.last().get("status") == "idle", 30.0, "idle after the reset",
                 stack)
        states.subscriber.undeclare()
