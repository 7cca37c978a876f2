"""Benchmark: planner service latency under load, over loopback Zenoh.

Not a test: ``python -m bench.bench_service [--clients 8] [--queries 50]``.
Starts ``armplan serve`` as its own process, waits for it, then runs N
concurrent plain Zenoh clients each sending M plan queries (home -> a cell
from a fixed list), and reports p50 / p99 latency, busy replies, and
lost or duplicated replies. ``--kind pick`` plans pick-and-place tasks
instead (the lab totem from (2, 2) to those cells; planned, not executed,
so the world stays as it is); ``--kind ik`` measures the IK queryable.
``--in-process`` also plans the same cells in this process with a warm
``Planner`` and reports its p50 beside the service's: with one client,
each right after its query (both see the machine as it is then); else
after the service has stopped.

``--scaling 1,2`` measures how the rate grows with worker processes: it
starts one service per worker count, then loads them in turn for
``--rounds`` rounds (ABBA order), so that every count sees the machine in
the same state (a shared machine's speed drifts by more than the effect).
It reports each round's rate, the median ratio of each count's rate to the
first's, and where the CPU went per query: the service's own process, its
worker processes, and this process's clients. It also reports how much of
the machine's CPU time the host stole during each load (a virtual machine
whose host runs other guests on its cores); rounds with more than 5 %
stolen are left out of the ratio, which then measures the host, and named.
Beside the rate it reports the cores kept planning (the workers' CPU time
over the wall time), whose ratio does not move with the machine's speed:
that drifts between two loads a few seconds apart on a shared machine
(the same plans' CPU time moved by 1.5x between rounds, measured).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

REPO = Path(__file__).resolve().parents[1]
PREFIX = "armplan/mx28_arm"
CELLS = [[9, 9], [1, 1], [9, 1], [1, 9], [5, 9], [9, 5], [1, 5], [5, 1]]
PICK = (2, 2)
"""The lab totem's cell (``--kind pick``): picked, placed in a cell, never executed."""
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
STEAL_LIMIT = 0.05
"""--scaling: a round whose loads saw more of the machine's CPU time stolen
by the host than this is left out of the ratio (and reported)."""


def _session(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(config)


@dataclass
class Server:
    """An ``armplan serve`` process of this benchmark's."""

    endpoint: str
    workers: int
    process: subprocess.Popen[bytes]
    launched: float
    ready_s: float = float("nan")

    @classmethod
    def start(cls, workers: int) -> Server:
        # A private directory of its own: a Unix socket, and no driver behind it.
        directory = Path(tempfile.mkdtemp(prefix="ap-bench-"))
        endpoint = f"unixsock-stream/{directory / 'planner.sock'}"
        world_file = directory / "world.json"
        launched = time.perf_counter()
        process = subprocess.Popen(
            [sys.executable, "-m", "transport.cli", "serve", "--listen", endpoint,
             "--connect", f"unixsock-stream/{directory / 'driver.sock'}",
             "--world-file", str(world_file),
             "--workers", str(workers)],
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )
        return cls(endpoint, workers, process, launched)

    def wait_ready(self, timeout_s: float = 90.0) -> None:
        probe = _session(self.endpoint)
        try:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                if any(r.ok for r in probe.liveliness().get(f"{PREFIX}/alive/planner",
                                                             timeout=1)):
                    self.ready_s = time.perf_counter() - self.launched
                    return
                if self.process.poll() is not None:
                    raise RuntimeError(f"the service exited ({self.process.returncode})")
                time.sleep(0.05)
            raise TimeoutError(f"the service was not ready in {timeout_s:.0f} s")
        finally:
            probe.close()

    def cpu_ticks(self) -> dict[str, int]:
        """CPU ticks used so far: the service's own process and its workers
        (the forkserver's children, so not the service's waited-for ones)."""
        ticks = {"service": 0, "workers": 0}
        for pid in _descendants(self.process.pid):
            ticks["service" if pid == self.process.pid else "workers"] += _ticks(pid)
        return ticks

    def stop(self) -> None:
        self.process.send_signal(signal.SIGINT)
        self.process.wait(20)


def _descendants(root: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as stat:
                    parent = int(stat.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError):
                continue
            children.setdefault(parent, []).append(int(entry))
    found, todo = [], [root]
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo.extend(children.get(pid, []))
    return found


def _machine_ticks() -> dict[str, int]:
    """The whole machine's CPU ticks so far, by state (/proc/stat's first line)."""
    with open("/proc/stat") as stat:
        values = [int(v) for v in stat.readline().split()[1:9]]
    user, nice, system, idle, iowait, irq, softirq, steal = values
    return {"busy": user + nice + system + irq + softirq, "idle": idle + iowait, "steal": steal}


def _ticks(pid: int) -> int:
    """User + system CPU ticks of a process (0 once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            fields = stat.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0
    return int(fields[11]) + int(fields[12])


@dataclass
class Load:
    """What a load of concurrent clients saw."""

    latencies_s: list[float] = field(default_factory=list)
    outcome: dict[str, int] = field(default_factory=lambda: {
        "ok": 0, "busy": 0, "error": 0, "lost": 0, "duplicated": 0})
    local_ms: list[float] = field(default_factory=list)
    wall_s: float = 0.0
    client_cpu_s: float = 0.0
    probed: tuple[Any, Any] = (None, None)
    """What ``probe`` read when the clock started and when it stopped."""


def run_load(endpoint: str, clients: int, queries: int, kind: str,
             local: Callable[[tuple[int, int]], float] | None = None,
             probe: Callable[[], Any] | None = None) -> Load:
    """``clients`` threads, each with its own Zenoh session, sending
    ``queries`` queries one after the other. With ``local``, each query's
    cell is also planned in this process right after it. The clock (wall
    and CPU, and ``probe``'s readings) runs from when every session is open
    to the last reply: opening and closing sessions is no part of the
    service's rate."""
    load = Load()
    lock = threading.Lock()
    sessions = [_session(endpoint) for _ in range(clients)]
    start = threading.Barrier(clients + 1)

    def client(index: int) -> None:
        session = sessions[index]
        start.wait()
        for n in range(queries):
            cell = CELLS[(index + n) % len(CELLS)]
            body = {"plan": {"version": 1, "to_cell": cell, "id": f"{index}-{n}"},
                    "pick": {"version": 1, "pick": list(PICK), "place": cell,
                             "id": f"{index}-{n}"},
                    "ik": {"version": 1, "cell": cell}}[kind]
            key = "ik" if kind == "ik" else "plan"
            started = time.perf_counter()
            replies = list(session.get(f"{PREFIX}/{key}", payload=json.dumps(body), timeout=60))
            elapsed = time.perf_counter() - started
            if local is not None:
                load.local_ms.append(local(tuple(cell)))
            with lock:
                load.latencies_s.append(elapsed)
                if not replies:
                    load.outcome["lost"] += 1
                elif len(replies) > 1:
                    load.outcome["duplicated"] += 1
                elif replies[0].ok is not None:
                    load.outcome["ok"] += 1
                else:
                    code = json.loads(replies[0].err.payload.to_bytes())["error"]["code"]
                    load.outcome["busy" if code == "busy" else "error"] += 1

    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    try:
        for thread in threads:
            thread.start()
        start.wait()
        first = probe() if probe is not None else None
        started, cpu = time.perf_counter(), time.process_time()
        for thread in threads:
            thread.join()
        load.wall_s = time.perf_counter() - started
        load.client_cpu_s = time.process_time() - cpu
        load.probed = (first, probe() if probe is not None else None)
    finally:
        for session in sessions:
            session.close()
    return load


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--queries", type=int, default=50)
    parser.add_argument("--kind", choices=["plan", "pick", "ik"], default="plan",
                        help="plan: home -> a cell; pick: the lab totem from (2, 2) to a "
                        "cell and home; ik: the IK queryable")
    parser.add_argument("--workers", type=int, default=2, help="the service's worker processes")
    parser.add_argument("--in-process", action="store_true",
                        help="also plan the same cells in-process, for the service's overhead")
    parser.add_argument("--scaling", default=None, metavar="N,M,...",
                        help="compare services with these worker counts, loaded in turn")
    parser.add_argument("--rounds", type=int, default=16, help="--scaling: rounds of loads")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    if args.scaling:
        report = _scaling(args, [int(n) for n in args.scaling.split(",")])
    else:
        report = _latency(args)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")


def _latency(args: argparse.Namespace) -> dict[str, Any]:
    server = Server.start(args.workers)
    try:
        server.wait_ready()
        time.sleep(2.0)  # the other workers finish warming up
        # One client: each query's cell is also planned in this process right
        # after it, so both see the machine as it is then (a shared machine's
        # speed drifts by more than the service's overhead between two phases).
        local = (_local_planner(args.kind == "pick")
                 if args.in_process and args.clients == 1 and args.kind != "ik" else None)
        load = run_load(server.endpoint, args.clients, args.queries, args.kind, local)
    finally:
        server.stop()
    ms = np.array(load.latencies_s) * 1e3
    outcome = load.outcome
    report = {
        "kind": args.kind, "clients": args.clients, "queries_per_client": args.queries,
        "workers": args.workers, "ready_s": server.ready_s,
        "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        # (interleaved in-process plans take part of the wall time: no rate)
        "throughput_per_s": None if load.local_ms else len(ms) / load.wall_s, **outcome,
    }
    print(f"{args.workers} workers, ready in {server.ready_s:.2f} s; "
          f"{args.clients} clients x {args.queries} {args.kind} queries: "
          f"p50 {report['p50_ms']:.0f} ms, p99 {report['p99_ms']:.0f} ms, "
          + ("" if load.local_ms else f"{report['throughput_per_s']:.1f}/s; ")
          + f"ok {outcome['ok']}, busy {outcome['busy']}, "
          f"errors {outcome['error']}, lost {outcome['lost']}, duplicated {outcome['duplicated']}")
    if args.in_process and args.kind != "ik":
        if load.local_ms:
            report["in_process_p50_ms"] = float(np.percentile(load.local_ms, 50))
            how = "interleaved with the queries"
        else:
            report["in_process_p50_ms"] = _in_process_p50_ms(args.clients * args.queries,
                                                             args.kind == "pick")
            how = "after the service"
        print(f"in-process, the same cells ({how}): p50 {report['in_process_p50_ms']:.1f} ms; "
              f"over Zenoh +{report['p50_ms'] - report['in_process_p50_ms']:.1f} ms")
    return report


def _scaling(args: argparse.Namespace, counts: list[int]) -> dict[str, Any]:
    """Rates of services with ``counts`` workers, loaded in turn (ABBA)."""
    servers = [Server.start(workers) for workers in counts]
    rows: list[dict[str, Any]] = []
    try:
        for server in servers:
            server.wait_ready()
        time.sleep(2.0)  # every worker finishes warming up
        for server in servers:  # a first load, not counted: caches, the first IPOPT runs
            run_load(server.endpoint, args.clients, 4, args.kind)
        for round_ in range(args.rounds):
            order = servers if round_ % 2 == 0 else servers[::-1]
            for server in order:
                load = run_load(server.endpoint, args.clients, args.queries, args.kind,
                                probe=lambda s=server: (s.cpu_ticks(), _machine_ticks()))
                (before, machine), (after, machine_after) = load.probed
                machine = {k: v - machine[k] for k, v in machine_after.items()}
                n = len(load.latencies_s)
                rows.append({
                    "round": round_, "workers": server.workers, "queries": n,
                    "rate_per_s": n / load.wall_s, **load.outcome,
                    "cpu_ms_per_query": {
                        **{k: 1e3 * TICK_S * (after[k] - before[k]) / n for k in after},
                        "clients": 1e3 * load.client_cpu_s / n},
                    # Cores kept planning: the workers' CPU time over the wall
                    # time. Unlike the rate, it does not move with the
                    # machine's speed, which drifts between two loads.
                    "planning_cores": TICK_S * (after["workers"] - before["workers"])
                    / load.wall_s,
                    # Of the machine's CPU time during the load: stolen by the
                    # host (another guest ran on our cores), and idle.
                    "steal": machine["steal"] / max(1, sum(machine.values())),
                    "idle": machine["idle"] / max(1, sum(machine.values())),
                })
                print(f"round {round_}: {server.workers} workers {rows[-1]['rate_per_s']:.1f}/s "
                      f"(ok {load.outcome['ok']} of {n}); CPU per query "
                      + ", ".join(f"{k} {v:.2f}" for k, v in rows[-1]['cpu_ms_per_query'].items())
                      + f" ms; {rows[-1]['planning_cores']:.2f} cores planning; machine idle "
                      f"{rows[-1]['idle']:.0%}, stolen {rows[-1]['steal']:.0%}",
                      flush=True)
    finally:
        for server in servers:
            server.stop()
    base = counts[0]
    summary: dict[str, Any] = {"kind": args.kind, "clients": args.clients,
                               "queries_per_load": args.clients * args.queries,
                               "rounds": rows, "ratio_to": base, "ratios": {}, "cpu": {}}
    # A round where the host took more than STEAL_LIMIT of the CPU time in
    # either load measures the host, not the service: counted apart.
    stolen = {r["round"] for r in rows if r["steal"] > STEAL_LIMIT}
    summary["rounds_with_steal"] = sorted(stolen)
    for workers in counts:
        mine = [r for r in rows if r["workers"] == workers]
        pairs = [(r["round"], r["rate_per_s"] / b["rate_per_s"]) for r in mine for b in rows
                 if b["workers"] == base and b["round"] == r["round"]]
        clean = [ratio for round_, ratio in pairs if round_ not in stolen]
        ratios = clean or [ratio for _, ratio in pairs]
        cores = [r["planning_cores"] / b["planning_cores"] for r in mine for b in rows
                 if b["workers"] == base and b["round"] == r["round"]
                 and r["round"] not in stolen]
        summary["ratios"][workers] = {
            "median": float(np.median(ratios)), "min": float(min(ratios)),
            "max": float(max(ratios)), "rounds": len(clean),
            "median_all_rounds": float(np.median([ratio for _, ratio in pairs])),
            "planning_cores_median": float(np.median(cores)) if cores else None}
        summary["cpu"][workers] = {k: float(np.median([r["cpu_ms_per_query"][k] for r in mine]))
                                   for k in mine[0]["cpu_ms_per_query"]}
        rates = [r["rate_per_s"] for r in mine]
        ratio = summary["ratios"][workers]
        print(f"{workers} workers: rate median {np.median(rates):.1f}/s, "
              f"x{ratio['median']:.2f} the {base}-worker rate in the same round "
              f"(min {ratio['min']:.2f}, max {ratio['max']:.2f}, {ratio['rounds']} rounds "
              f"without steal; all rounds x{ratio['median_all_rounds']:.2f}); cores planning "
              f"x{ratio['planning_cores_median'] or float('nan'):.2f} the {base}-worker's; "
              "CPU per query (median) "
              + ", ".join(f"{k} {v:.2f}" for k, v in summary["cpu"][workers].items()) + " ms")
    return summary


def _local_planner(pick: bool) -> Callable[[tuple[int, int]], float]:
    """A warm in-process ``Planner``, as a function of a cell that plans it
    as a query would (``plan_to_cell`` from home, or with ``pick``
    ``pick_and_place`` of the lab totem from PICK to it) and returns the
    wall time [ms]."""
    from planner.plan import Planner
    from scenes import DEFAULT_SCENE
    from scenes.scene import load_scene

    scene = load_scene(DEFAULT_SCENE)
    planner = Planner(scene)
    planner.warm_up()

    def plan(cell: tuple[int, int]) -> float:
        started = time.perf_counter()
        if pick:
            planner.pick_and_place(scene.robot.q_home, PICK, cell)
        else:
            planner.plan_to_cell(scene.robot.q_home, cell)
        return 1e3 * (time.perf_counter() - started)

    return plan


def _in_process_p50_ms(count: int, pick: bool) -> float:
    """p50 of the same plans in this process [ms], over CELLS in turn."""
    plan = _local_planner(pick)
    return float(np.percentile([plan(tuple(CELLS[n % len(CELLS)])) for n in range(count)], 50))


if __name__ == "__main__":
    main()
