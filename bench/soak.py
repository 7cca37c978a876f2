"""Soak: N pick-and-place tasks in a row through the whole stack on the emulator.

    python bench/soak.py [--tasks 50] [--json out.json] [--keep DIR]

Starts the stack as the end-to-end tests do (``tests/e2e/conftest.py``:
driver with ``--sim`` and its emulator child, planner service, loopback
Zenoh), then a plain client sends, N times, ``{"from": "current", "pick":
"t1", "place": [9, 9] or [2, 2], "execute": true}`` and waits for the driver to
report the trajectory finished (idle, ``last_trajectory_id`` equal to the one
accepted) before the next. ``current`` rather than ``home``: every task ends
at home anyway, but a motion cut short by a bus fault (the driver never
resumes one) would otherwise make every later task fail ``start_mismatch``;
such tasks are counted (``interrupted_by_fault``), and a ``driver_not_ready``
answer (the driver in a fault) is counted and retried once the driver is
idle again.

The planner tracks the world, so the task alternates: totem ``t1`` (the
lab scene's, in (2, 2)) goes to (9, 9), then back to (2, 2), and so on,
each task picking it by id where the previous one left it. A task cut short
by a fault leaves ``t1`` ``unknown`` (as it should): the soak then puts the
world with ``t1`` back in the cell it came from (the emulator has no
physical totem, so that is where it "is") and counts it.

Recorded for the planner, the driver and the emulator process: RSS
(VmRSS), threads (/proc/PID/status) and open fds (/proc/PID/fd), before the
first task, after the first task (the baseline: caches and NLPs are warm)
and at the end. Bounds checked (exit status 1 if broken): no lost request
(every query has exactly one reply, every task accepted and finished), RSS
growth from the baseline to the end <= ``--rss-bound-mib`` (default 30 MiB)
per process, fds growth <= 2, threads growth <= 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.e2e.conftest import (
    PREFIX,
    alive,
    client_session,
    query,
    start_stack,
    wait_driver_idle,
    wait_for,
)

TASK = {"version": 1, "from": "current", "pick": "t1", "execute": True}
PLACES = ([9, 9], [2, 2])
"""Where task k puts ``t1``: PLACES[k % 2] (it starts in (2, 2))."""


def task(index: int) -> dict[str, Any]:
    return {**TASK, "place": PLACES[index % 2], "id": f"soak-{index}"}
"""Refused: the planner's scene still has the totem at (2, 2)."""


def children(pid: int) -> list[int]:
    """PIDs whose parent is ``pid`` (from /proc/*/stat)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid:
            out.append(int(entry))
    return out


def proc_stats(pid: int) -> dict[str, Any]:
    """RSS [KiB], threads and open fds of a process (None if it is gone)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return {"pid": pid, "rss_kib": None, "threads": None, "fds": None}
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    if "VmRSS" not in fields:  # a zombie: exited, not yet reaped
        return {"pid": pid, "rss_kib": None, "threads": None, "fds": None, "zombie": True}
    return {
        "pid": pid,
        "rss_kib": int(fields["VmRSS"].split()[0]),
        "threads": int(fields["Threads"]),
        "fds": fds,
    }


def stack_pids(stack: Any) -> dict[str, int]:
    pids = {name: p.pid for name, p in stack.processes.items()}
    kids = children(pids["driver"])
    if kids:
        pids["emulator"] = kids[0]
    return pids


def snapshot(stack: Any) -> dict[str, dict[str, Any]]:
    return {name: proc_stats(pid) for name, pid in stack_pids(stack).items()}


class StateWatch:
    """The driver's latest state sample (subscribed once, for the whole run)."""

    def __init__(self, session: Any) -> None:
        self.latest: dict[str, Any] | None = None
        self.samples = 0
        self.faults = 0
        self.causes: dict[str, int] = {}
        self._sub = session.declare_subscriber(f"{PREFIX}/state", self._on)

    def _on(self, sample: Any) -> None:
        state = json.loads(sample.payload.to_bytes())
        self.latest = state
        self.samples += 1
        if state.get("status") == "fault":
            self.faults += 1
            cause = str((state.get("fault") or {}).get("cause"))
            self.causes[cause] = self.causes.get(cause, 0) + 1

    def close(self) -> None:
        self._sub.undeclare()


def wait_finished(watch: StateWatch, trajectory_id: int, timeout_s: float) -> dict[str, Any]:
    def done() -> dict[str, Any] | None:
        state = watch.latest
        if state is None:
            return None
        if state["status"] == "idle" and state.get("last_trajectory_id") == trajectory_id:
            return state
        return None

    return wait_for(done, timeout_s, f"trajectory {trajectory_id} to finish")


def run(tasks: int, workdir: Path, rss_bound_mib: float) -> dict[str, Any]:
    sample_every = max(1, tasks // 10)  # ten samples of RSS/fds/threads along the run
    started = time.monotonic()
    stack = start_stack(workdir)
    client = client_session([stack.planner_ep, stack.driver_ep])
    report: dict[str, Any] = {"tasks_requested": tasks, "task": TASK,
                              "loadavg_start": Path("/proc/loadavg").read_text().split()[:3]}
    watch = None
    try:
        wait_for(lambda: {f"{PREFIX}/alive/planner", f"{PREFIX}/alive/driver"} <= alive(client),
                 120.0, "planner and driver liveliness", stack)
        wait_driver_idle(client, 60.0)
        watch = StateWatch(client)
        report["startup_s"] = round(time.monotonic() - started, 1)
        report["before"] = snapshot(stack)
        plan_s, motion_s, task_s = [], [], []
        lost, failures = 0, []
        not_ready: list[dict[str, Any]] = []
        interrupted: list[dict[str, Any]] = []
        t_tasks = time.monotonic()
        for index in range(tasks):
            t0 = time.monotonic()
            replies = query(client, f"{PREFIX}/command/plan", task(index),
                            timeout=60.0)
            t1 = time.monotonic()
            if len(replies) != 1:
                lost += 1
                failures.append({"task": index, "replies": replies})
                continue
            kind, body = replies[0]
            execution = body.get("execution", {}) if kind == "ok" else {}
            retries = 0
            while (kind == "ok" and execution.get("error", {}).get("code") == "driver_not_ready"
                   and retries < 3):
                # a transient bus fault (it recovers by itself): counted, then retried
                not_ready.append({"task": index, "detail": execution["error"].get("detail")})
                retries += 1
                wait_driver_idle(client, 60.0)
                replies = query(client, f"{PREFIX}/command/plan", task(index),
                                timeout=60.0)
                if len(replies) != 1:
                    break
                kind, body = replies[0]
                execution = body.get("execution", {}) if kind == "ok" else {}
            if len(replies) != 1:
                lost += 1
                failures.append({"task": index, "replies": replies})
                continue
            if kind != "ok" or body.get("id") != f"soak-{index}" or not execution.get("accepted"):
                failures.append({"task": index, "reply": body})
                continue
            faults_before = watch.faults
            wait_finished(watch, execution["trajectory_id"], execution["expected_s"] + 30.0)
            t2 = time.monotonic()
            if watch.faults != faults_before:
                # a bus fault stopped the motion (never resumed, by design); the next
                # task starts from where the arm is ("from": "current")
                interrupted.append({"task": index, "causes": dict(watch.causes)})
                query(client, f"{PREFIX}/command/world", {"version": 1, "totems": [
                    {"id": "t1", "cell": PLACES[(index + 1) % 2]}]})
            plan_s.append(t1 - t0)
            motion_s.append(t2 - t1)
            task_s.append(t2 - t0)
            if index == 0:
                report["baseline"] = snapshot(stack)
            if (index + 1) % sample_every == 0:
                report.setdefault("samples", []).append(
                    {"task": index + 1, "t_s": round(t2 - t_tasks, 1), **{
                        name: {k: v for k, v in stats.items() if k != "pid"}
                        for name, stats in snapshot(stack).items()}})
            if (index + 1) % 10 == 0:
                print(f"task {index + 1}/{tasks}: {t2 - t0:.1f} s "
                      f"(elapsed {t2 - t_tasks:.0f} s)", flush=True)
        report["after"] = snapshot(stack)
        report["loadavg_end"] = Path("/proc/loadavg").read_text().split()[:3]
        report["tasks_s"] = round(time.monotonic() - t_tasks, 1)
        report["tasks_done"] = len(task_s)
        report["lost_requests"] = lost
        report["failures"] = failures[:10]
        report["failure_count"] = len(failures)
        report["driver_not_ready_retries"] = len(not_ready)
        report["driver_not_ready"] = not_ready[:10]
        report["interrupted_by_fault"] = len(interrupted)
        report["interrupted"] = interrupted[:10]
        report["fault_samples"] = watch.faults
        report["fault_causes"] = watch.causes
        if task_s:
            report["plan_reply_s"] = {"mean": round(sum(plan_s) / len(plan_s), 2),
                                      "max": round(max(plan_s), 2)}
            report["motion_s_mean"] = round(sum(motion_s) / len(motion_s), 2)
            report["task_s_mean"] = round(sum(task_s) / len(task_s), 2)
            report["extrapolated_1000_tasks_min"] = round(1000 * report["task_s_mean"] / 60, 1)
        report["state_samples"] = watch.samples
        report["processes_alive"] = {n: p.poll() is None for n, p in stack.processes.items()}
    finally:
        if watch is not None:
            watch.close()
        client.close()
        stack.stop_all()
    report["bounds"] = check_bounds(report, rss_bound_mib)
    report["total_s"] = round(time.monotonic() - started, 1)
    return report


def check_bounds(report: dict[str, Any], rss_bound_mib: float) -> dict[str, Any]:
    problems = []
    if report.get("lost_requests") or report.get("failure_count"):
        problems.append(f"{report.get('lost_requests')} lost, {report.get('failure_count')} failed")
    if report.get("tasks_done") != report["tasks_requested"]:
        problems.append(f"{report.get('tasks_done')} of {report['tasks_requested']} tasks done")
    base, end = report.get("baseline", {}), report.get("after", {})
    growth = {}
    for name, first in base.items():
        last = end.get(name, {})
        if first.get("rss_kib") is None or last.get("rss_kib") is None:
            problems.append(f"{name} is gone")
            continue
        g = {
            "rss_mib": round((last["rss_kib"] - first["rss_kib"]) / 1024, 1),
            "fds": last["fds"] - first["fds"],
            "threads": last["threads"] - first["threads"],
        }
        growth[name] = g
        if g["rss_mib"] > rss_bound_mib:
            problems.append(f"{name} RSS grew {g['rss_mib']} MiB > {rss_bound_mib}")
        if g["fds"] > 2:
            problems.append(f"{name} fds grew by {g['fds']}")
        if g["threads"] > 2:
            problems.append(f"{name} threads grew by {g['threads']}")
    return {"rss_bound_mib": rss_bound_mib, "fd_bound": 2, "thread_bound": 2,
            "growth_baseline_to_end": growth, "problems": problems, "ok": not problems}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", type=int, default=50)
    parser.add_argument("--rss-bound-mib", type=float, default=30.0)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--keep", type=Path, help="keep the process logs in this directory")
    args = parser.parse_args(argv)
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
        report = run(args.tasks, args.keep, args.rss_bound_mib)
    else:
        with tempfile.TemporaryDirectory(prefix="armplan-soak-") as tmp:
            report = run(args.tasks, Path(tmp), args.rss_bound_mib)
    text = json.dumps(report, indent=1, default=str)
    print(text)
    if args.json:
        args.json.write_text(text)
    return 0 if report["bounds"]["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
