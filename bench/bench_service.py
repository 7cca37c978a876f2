"""Benchmark: planner service latency under load, over loopback Zenoh.

Not a test: ``python bench/bench_service.py [--clients 8] [--queries 50]``.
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
from pathlib import Path

import numpy as np
import zenoh

REPO = Path(__file__).resolve().parents[1]
PREFIX = "armplan/mx28_arm"
CELLS = [[9, 9], [1, 1], [9, 1], [1, 9], [5, 9], [9, 5], [1, 5], [5, 1]]
PICK = (2, 2)
"""The lab totem's cell (``--kind pick``): picked, placed in a cell, never executed."""


def _session(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(config)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--queries", type=int, default=50)
    parser.add_argument("--kind", choices=["plan", "pick", "ik"], default="plan",
                        help="plan: home -> a cell; pick: the lab totem from (2, 2) to a "
                        "cell and home; ik: the IK queryable")
    parser.add_argument("--port", type=int, default=17747)
    parser.add_argument("--workers", type=int, default=2, help="the service's worker processes")
    parser.add_argument("--in-process", action="store_true",
                        help="also plan the same cells in-process, for the service's overhead")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{args.port}"
    world_file = Path(tempfile.mkdtemp(prefix="armplan-bench-")) / "world.json"
    launched = time.perf_counter()
    server = subprocess.Popen(
        [sys.executable, "-m", "transport.cli", "serve", "--listen", endpoint,
         "--connect", "tcp/127.0.0.1:1", "--world-file", str(world_file),
         "--workers", str(args.workers)],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    try:
        probe = _session(endpoint)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if any(r.ok for r in probe.liveliness().get(f"{PREFIX}/alive/planner", timeout=1)):
                break
            time.sleep(0.05)
        ready_s = time.perf_counter() - launched
        probe.close()
        time.sleep(2.0)  # the other workers finish warming up
        latencies: list[float] = []
        outcome = {"ok": 0, "busy": 0, "error": 0, "lost": 0, "duplicated": 0}
        lock = threading.Lock()
        # One client: each query's cell is also planned in this process right
        # after it, so both see the machine as it is then (a shared machine's
        # speed drifts by more than the service's overhead between two phases).
        local = (_local_planner(args.kind == "pick")
                 if args.in_process and args.clients == 1 and args.kind != "ik" else None)
        local_ms: list[float] = []

        def client(index: int) -> None:
            session = _session(endpoint)
            for n in range(args.queries):
                cell = CELLS[(index + n) % len(CELLS)]
                body = {"plan": {"version": 1, "to_cell": cell, "id": f"{index}-{n}"},
                        "pick": {"version": 1, "pick": list(PICK), "place": cell,
                                 "id": f"{index}-{n}"},
                        "ik": {"version": 1, "cell": cell}}[args.kind]
                key = "ik" if args.kind == "ik" else "plan"
                started = time.perf_counter()
                replies = list(session.get(f"{PREFIX}/{key}", payload=json.dumps(body),
                                           timeout=60))
                elapsed = time.perf_counter() - started
                if local is not None:
                    local_ms.append(local(tuple(cell)))
                with lock:
                    latencies.append(elapsed)
                    if not replies:
                        outcome["lost"] += 1
                    elif len(replies) > 1:
                        outcome["duplicated"] += 1
                    elif replies[0].ok is not None:
                        outcome["ok"] += 1
                    else:
                        code = json.loads(replies[0].err.payload.to_bytes())["error"]["code"]
                        outcome["busy" if code == "busy" else "error"] += 1
            session.close()

        started = time.perf_counter()
        threads = [threading.Thread(target=client, args=(i,)) for i in range(args.clients)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        wall = time.perf_counter() - started
    finally:
        server.send_signal(signal.SIGINT)
        server.wait(20)
    ms = np.array(latencies) * 1e3
    report = {
        "kind": args.kind, "clients": args.clients, "queries_per_client": args.queries,
        "workers": args.workers, "ready_s": ready_s,
        "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        # (interleaved in-process plans take part of the wall time: no rate)
        "throughput_per_s": None if local_ms else len(ms) / wall, **outcome,
    }
    print(f"{args.workers} workers, ready in {ready_s:.2f} s; "
          f"{args.clients} clients x {args.queries} {args.kind} queries: "
          f"p50 {report['p50_ms']:.0f} ms, p99 {report['p99_ms']:.0f} ms, "
          + ("" if local_ms else f"{report['throughput_per_s']:.1f}/s; ")
          + f"ok {outcome['ok']}, busy {outcome['busy']}, "
          f"errors {outcome['error']}, lost {outcome['lost']}, duplicated {outcome['duplicated']}")
    if args.in_process and args.kind != "ik":
        if local_ms:
            report["in_process_p50_ms"] = float(np.percentile(local_ms, 50))
            how = "interleaved with the queries"
        else:
            report["in_process_p50_ms"] = _in_process_p50_ms(args.clients * args.queries,
                                                             args.kind == "pick")
            how = "after the service"
        print(f"in-process, the same cells ({how}): p50 {report['in_process_p50_ms']:.1f} ms; "
              f"over Zenoh +{report['p50_ms'] - report['in_process_p50_ms']:.1f} ms")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")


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
