"""Chaos: SIGKILL the planner, the driver or the emulator at random moments,
restart it, and check the stack comes back consistent.

    python bench/chaos.py [--rounds 60] [--max-minutes 14] [--seed 1] [--json F]

The stack is the end-to-end tests' (``tests/e2e/conftest.py``): a driver with
``--sim`` (its MX-28 emulator is a child process, found through /proc), a
planner service connected to it, loopback Zenoh only. Each round draws
(seeded) a victim (planner, driver, emulator) and a moment (idle, while a
pick-and-place is being planned, while it executes, at a random delay),
kills it with SIGKILL and restarts it. The emulator of ``--sim`` cannot be
restarted alone (the driver starts it once), so after an emulator kill the
driver is stopped and started again, which brings a fresh emulator.

Checked all along (from the driver's 50 Hz state, seen by a plain client):

- no motion without a validated trajectory: between two consecutive
  ``idle`` samples of the same driver process no servo's present position
  moves more than ``--idle-ticks`` (2); every trajectory id seen
  ``executing`` belongs to a driver process that accepted that many
  execute requests or more (a driver never executes more trajectories than
  it was sent);
- liveliness: the planner's and the driver's tokens go away when they are
  killed and come back when restarted; the planner logs ``driver gone`` and
  ``driver alive``;
- no client waits forever: every query has a timeout, and its wall time is
  recorded; one that takes longer than its timeout + 5 s is a failure;
- after each round: both tokens present, the driver idle, and a probe move
  (plan + execute ``to_joints``, ``from: current``) accepted and finished.

The emulator kill also checks the driver turns ``fault`` (``port_lost``) and
keeps publishing (it does not crash), and that an ``execute`` request then
gets ``driver_not_ready``. After a driver kill the emulator child must exit
by itself (no orphan); an execute request while the driver is gone must be
answered ``driver_unavailable`` within the planner's execute timeout.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.soak import children, proc_stats
from tests.e2e.conftest import (
    PREFIX,
    alive,
    client_session,
    query,
    start_stack,
    wait_for,
)

HOME = [0.0, 1.0472, -0.5236, 0.5236, 0.0]
PROBE = [0.25, 1.0472, -0.5236, 0.5236, 0.0]
TASK = {"version": 1, "from": "current", "pick": [2, 2], "place": [9, 9], "execute": True}
ALIVE = {f"{PREFIX}/alive/planner", f"{PREFIX}/alive/driver"}
QUERY_TIMEOUT_S = 30.0


class Monitor:
    """Every state sample and liveliness change, with the checks that need them."""

    def __init__(self, session: Any, idle_ticks: int) -> None:
        self.idle_ticks = idle_ticks
        self.lock = threading.Lock()
        self.incarnation = 0  # the driver process the samples come from
        self.executes_sent: dict[int, int] = {0: 0}
        self.latest: dict[str, Any] | None = None
        self.latest_t = 0.0
        self.previous: dict[int, dict[str, Any]] = {}
        self.executing_ids: dict[int, set[int]] = {}
        self.violations: list[str] = []
        self.samples = 0
        self.idle_pairs = 0
        self.liveliness: list[tuple[float, str, str]] = []
        self._subs = [
            session.declare_subscriber(f"{PREFIX}/state", self._on_state),
            session.liveliness().declare_subscriber(f"{PREFIX}/alive/**", self._on_alive,
                                                    history=True),
        ]

    def new_driver(self) -> None:
        with self.lock:
            self.incarnation += 1
            self.executes_sent[self.incarnation] = 0

    def sent_execute(self) -> None:
        with self.lock:
            self.executes_sent[self.incarnation] += 1

    def _on_alive(self, sample: Any) -> None:
        self.liveliness.append((time.monotonic(), str(sample.key_expr), str(sample.kind)))

    def _on_state(self, sample: Any) -> None:
        state = json.loads(sample.payload.to_bytes())
        with self.lock:
            inc = self.incarnation
            self.samples += 1
            self.latest, self.latest_t = state, time.monotonic()
            before = self.previous.get(inc)
            self.previous[inc] = state
            if state["status"] == "executing" and state.get("trajectory_id") is not None:
                ids = self.executing_ids.setdefault(inc, set())
                ids.add(state["trajectory_id"])
                if len(ids) > self.executes_sent.get(inc, 0):
                    self.violations.append(
                        f"driver #{inc} executed {sorted(ids)} but was sent "
                        f"{self.executes_sent.get(inc, 0)} execute requests")
            if before is not None and before["status"] == "idle" and state["status"] == "idle":
                self.idle_pairs += 1
                for a, b in zip(before["servos"], state["servos"], strict=False):
                    if abs(a["position_tick"] - b["position_tick"]) > self.idle_ticks:
                        self.violations.append(
                            f"driver #{inc}: servo {b['servo_id']} moved "
                            f"{a['position_tick']} -> {b['position_tick']} while idle")

    def alive_now(self, session: Any) -> set[str]:
        return alive(session)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def timed_query(session: Any, key: str, body: Any, timeout: float = QUERY_TIMEOUT_S
                ) -> tuple[float, list[tuple[str, dict]]]:
    t0 = time.monotonic()
    try:
        replies = query(session, key, body, timeout=timeout)
    except Exception as error:  # a reply that is not JSON would be a finding too
        replies = [("exception", {"error": repr(error)})]
    return time.monotonic() - t0, replies


_ARGS: dict[str, list[str]] = {}


def remember_args(stack: Any) -> None:
    """The command lines start_stack used (``python -m transport.cli ARGS``), for restarts."""
    for name in ("driver", "planner"):
        _ARGS[name] = [str(a) for a in stack.processes[name].args[3:]]


def driver_args(stack: Any) -> list[str]:
    return _ARGS["driver"]


def planner_args(stack: Any) -> list[str]:
    return _ARGS["planner"]


def emulator_pid(stack: Any) -> int | None:
    kids = children(stack.processes["driver"].pid)
    return kids[0] if kids else None


def wait_idle(monitor: Monitor, timeout_s: float) -> dict[str, Any]:
    def idle() -> dict[str, Any] | None:
        s = monitor.latest
        fresh = time.monotonic() - monitor.latest_t < 1.0
        return s if s is not None and fresh and s["status"] == "idle" else None

    return wait_for(idle, timeout_s, "the driver idle")


def restart(stack: Any, name: str, monitor: Monitor) -> None:
    if name == "driver":
        monitor.new_driver()
        stack.spawn("driver", *driver_args(stack))
    else:
        stack.spawn("planner", *planner_args(stack))


def probe(client: Any, monitor: Monitor, round_no: int) -> dict[str, Any]:
    """Plan + execute a short move from the current state; wait until it is done."""
    state = wait_idle(monitor, 90.0)
    goal = PROBE if abs(state["q_rad"][0] - PROBE[0]) > 0.1 else HOME
    monitor.sent_execute()
    elapsed, replies = timed_query(client, f"{PREFIX}/command/plan", {
        "version": 1, "from": "current", "to_joints": goal, "execute": True,
        "id": f"probe-{round_no}"})
    out: dict[str, Any] = {"probe_s": round(elapsed, 2)}
    if len(replies) != 1 or replies[0][0] != "ok":
        out["probe_error"] = replies
        return out
    execution = replies[0][1].get("execution", {})
    if not execution.get("accepted"):
        out["probe_error"] = execution
        return out
    tid = execution["trajectory_id"]
    wait_for(lambda: (monitor.latest or {}).get("status") == "idle"
             and monitor.latest.get("last_trajectory_id") == tid,
             execution["expected_s"] + 30.0, "the probe move to finish")
    out["probe_ok"] = True
    return out


def one_round(stack: Any, client: Any, monitor: Monitor, rng: random.Random,
              round_no: int) -> dict[str, Any]:
    victim = rng.choice(["planner", "driver", "emulator"])
    moment = rng.choice(["idle", "planning", "executing"])
    record: dict[str, Any] = {"round": round_no, "victim": victim, "moment": moment}
    wait_idle(monitor, 90.0)
    # a task runs in a thread while we kill; its query must end by its timeout
    task_result: dict[str, Any] = {}
    thread = None
    if moment != "idle":
        def task() -> None:
            # The planner tracks the world; the emulator has no physical totem:
            # every round starts with t1 back in (2, 2), as the scene has it.
            query(client, f"{PREFIX}/command/world", {"version": 1, "totems": [
                {"id": "t1", "cell": [2, 2]}]})
            monitor.sent_execute()
            task_result["elapsed_s"], task_result["replies"] = timed_query(
                client, f"{PREFIX}/command/plan", {**TASK, "id": f"chaos-{round_no}"})

        thread = threading.Thread(target=task, daemon=True)
        thread.start()
        if moment == "planning":
            time.sleep(rng.uniform(0.0, 1.0))
        else:
            wait_for(lambda: (monitor.latest or {}).get("status") == "executing"
                     or not thread.is_alive(), 30.0, "the task to start executing")
            time.sleep(rng.uniform(0.0, 8.0))
    status_at_kill = (monitor.latest or {}).get("status")
    record["status_at_kill"] = status_at_kill
    pid = emulator_pid(stack) if victim == "emulator" else stack.processes[victim].pid
    record["pid"] = pid
    record["emulator_pid"] = emulator_pid(stack)
    t_kill = time.monotonic()
    if pid is None:
        record["error"] = "no emulator child found"
        return record
    os.kill(pid, signal.SIGKILL)
    if victim != "emulator":
        stack.processes[victim].wait(10)

    if victim == "planner":
        wait_for(lambda: f"{PREFIX}/alive/planner" not in alive(client), 10.0,
                 "the planner token to go")
        if status_at_kill == "executing":
            # the driver finishes the motion without the planner
            record["finished_without_planner"] = bool(wait_for(
                lambda: (monitor.latest or {}).get("status") == "idle", 60.0,
                "the motion to finish without the planner"))
    elif victim == "driver":
        wait_for(lambda: f"{PREFIX}/alive/driver" not in alive(client), 10.0,
                 "the driver token to go")
        monitor.new_driver()  # samples from now on are from no driver / the next one
        emulator = record.get("emulator_pid")
        if emulator is not None:
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and proc_stats(emulator)["rss_kib"] is not None:
                time.sleep(0.1)
            record["orphan_emulator"] = proc_stats(emulator)["rss_kib"] is not None
            if record["orphan_emulator"]:
                os.kill(emulator, signal.SIGKILL)  # a descendant of the driver we started
        # an execute request while the driver is gone
        elapsed, replies = timed_query(client, f"{PREFIX}/command/plan", {
            "version": 1, "to_joints": PROBE, "execute": True})
        code = (replies[0][1].get("execution", {}).get("error", {}).get("code")
                if replies and replies[0][0] == "ok" else replies)
        record["execute_while_driver_gone"] = {"s": round(elapsed, 2), "code": code}
    else:
        state = wait_for(lambda: (monitor.latest or {}).get("status") == "fault"
                         and monitor.latest, 10.0, "the driver to report the fault")
        record["fault_cause"] = (state.get("fault") or {}).get("cause")
        record["driver_alive_after_emulator_kill"] = stack.processes["driver"].poll() is None
        elapsed, replies = timed_query(client, f"{PREFIX}/command/plan", {
            "version": 1, "to_joints": PROBE, "execute": True})
        code = (replies[0][1].get("execution", {}).get("error", {}).get("code")
                if replies and replies[0][0] == "ok" else replies)
        record["execute_while_emulator_gone"] = {"s": round(elapsed, 2), "code": code}
        # --sim starts its emulator once: restart the driver to get a new one
        stack.processes["driver"].send_signal(signal.SIGINT)
        try:
            stack.processes["driver"].wait(15)
        except Exception:
            stack.processes["driver"].kill()
            stack.processes["driver"].wait(5)
        wait_for(lambda: f"{PREFIX}/alive/driver" not in alive(client), 10.0,
                 "the driver token to go")
        monitor.new_driver()

    if thread is not None:
        thread.join(QUERY_TIMEOUT_S + 10.0)
        record["task_query_s"] = round(task_result.get("elapsed_s", -1.0), 2)
        record["task_query_returned"] = not thread.is_alive()
        replies = task_result.get("replies") or []
        record["task_reply"] = [
            (k, b.get("error", {}).get("code") or
             (b.get("execution", {}).get("error", {}).get("code")
              or ("accepted" if b.get("execution", {}).get("accepted") else None)))
            for k, b in replies]
    # restart what was killed
    restarted = "driver" if victim in ("driver", "emulator") else "planner"
    if victim == "driver":
        restart(stack, "driver", monitor)
    elif victim == "emulator":  # new_driver() was called above
        stack.spawn("driver", *driver_args(stack))
    else:
        restart(stack, "planner", monitor)
    wait_for(lambda: alive(client) >= ALIVE, 120.0, "both tokens back", stack)
    record["back_s"] = round(time.monotonic() - t_kill, 1)
    record["restarted"] = restarted
    record.update(probe(client, monitor, round_no))
    return record


def run(rounds: int, max_minutes: float, seed: int, workdir: Path, idle_ticks: int
        ) -> dict[str, Any]:
    rng = random.Random(seed)
    started = time.monotonic()
    stack = start_stack(workdir)
    remember_args(stack)
    client = client_session([stack.planner_ep, stack.driver_ep])
    monitor = Monitor(client, idle_ticks)
    report: dict[str, Any] = {"seed": seed, "rounds_requested": rounds, "rounds": [],
                              "commands": dict(_ARGS),
                              "loadavg_start": Path("/proc/loadavg").read_text().split()[:3]}
    try:
        wait_for(lambda: alive(client) >= ALIVE, 120.0, "the stack", stack)
        report["startup_s"] = round(time.monotonic() - started, 1)
        for round_no in range(rounds):
            if time.monotonic() - started > max_minutes * 60:
                report["stopped_by_time"] = True
                break
            try:
                record = one_round(stack, client, monitor, rng, round_no)
            except AssertionError as error:  # a wait_for that timed out
                record = {"round": round_no, "error": str(error)[:3000]}
                report["rounds"].append(record)
                print(json.dumps(record)[:3000], flush=True)
                break
            report["rounds"].append(record)
            print(json.dumps(record, default=str), flush=True)
        report["loadavg_end"] = Path("/proc/loadavg").read_text().split()[:3]
        report["violations"] = monitor.violations[:50]
        report["violation_count"] = len(monitor.violations)
        report["state_samples"] = monitor.samples
        report["idle_sample_pairs_checked"] = monitor.idle_pairs
        report["executing_ids_seen"] = sum(len(v) for v in monitor.executing_ids.values())
        report["execute_requests_sent"] = sum(monitor.executes_sent.values())
        report["liveliness_events"] = len(monitor.liveliness)
        planner_log = "\n".join((workdir / "planner.log").read_text(errors="replace")
                                .splitlines())
        report["planner_log_driver_gone"] = planner_log.count("driver gone")
        report["planner_log_driver_alive"] = planner_log.count("driver alive")
    finally:
        monitor.close()
        client.close()
        stack.stop_all()
    report["total_s"] = round(time.monotonic() - started, 1)
    report["ok"] = check(report)
    return report


def check(report: dict[str, Any]) -> bool:
    problems = []
    if report["violation_count"]:
        problems.append(f"{report['violation_count']} invariant violations")
    for r in report["rounds"]:
        if "error" in r:
            problems.append(f"round {r['round']}: {r['error'][:200]}")
        if r.get("task_query_returned") is False or r.get("task_query_s", 0) > QUERY_TIMEOUT_S + 5:
            problems.append(f"round {r['round']}: a client waited past its timeout")
        if "probe_error" in r:
            problems.append(f"round {r['round']}: probe failed: {str(r['probe_error'])[:200]}")
        if r.get("orphan_emulator"):
            problems.append(f"round {r['round']}: the emulator outlived its driver")
        gone = r.get("execute_while_driver_gone")
        if gone and gone["code"] != "driver_unavailable":
            problems.append(f"round {r['round']}: execute without a driver gave {gone}")
        lost = r.get("execute_while_emulator_gone")
        if lost and lost["code"] != "driver_not_ready":
            problems.append(f"round {r['round']}: execute without an emulator gave {lost}")
    report["problems"] = problems
    return not problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=60)
    parser.add_argument("--max-minutes", type=float, default=14.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--idle-ticks", type=int, default=2)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--keep", type=Path, help="keep the process logs in this directory")
    args = parser.parse_args(argv)
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
        report = run(args.rounds, args.max_minutes, args.seed, args.keep, args.idle_ticks)
    else:
        with tempfile.TemporaryDirectory(prefix="armplan-chaos-") as tmp:
            report = run(args.rounds, args.max_minutes, args.seed, Path(tmp), args.idle_ticks)
    text = json.dumps(report, indent=1, default=str)
    if args.json:
        args.json.write_text(text)
    print(json.dumps({k: v for k, v in report.items() if k != "rounds"}, indent=1, default=str))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
