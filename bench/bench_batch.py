"""Benchmark: wall time of the 81-cell full-plan map and of the pick→place
matrix on 1 and 2 local workers (and optionally a Dask scheduler).

Not a test: ``python bench/bench_batch.py [--scene S] [--workers 1 2]
[--scheduler tcp://HOST:PORT] [--no-pairs] [--json F]``. Every run is cold,
as a CLI call is: the in-process planner cache is cleared first and a pool
starts new processes, so each figure includes building the NLPs (once per
worker and problem shape). ``warm`` repeats the in-process run with the
NLPs already built. Each run is repeated (``--repeat``) and the fastest
and median wall times are reported; the load average is printed because
other processes on the machine share its cores.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from typing import Any

from bench.reference import cpu_s, reference_cpu_s
from planner.batch import clear_planner_cache, deterministic, plan_map, plan_pairs
from scenes import DEFAULT_SCENE


def _run(kind: str, scene: str, workers: int | None, scheduler: str | None,
         cold: bool, repeat: int) -> tuple[dict[str, Any], dict[str, Any]]:
    batch = plan_map if kind == "map" else plan_pairs
    walls, ratios, result = [], [], {}
    for _ in range(repeat):
        if cold:
            clear_planner_cache()
        reference = reference_cpu_s()
        started, cpu = time.perf_counter(), cpu_s()
        result = batch(scene, workers=workers, scheduler=scheduler, progress=False)
        walls.append(time.perf_counter() - started)
        ratios.append((cpu_s() - cpu) / reference)
    timing, summary = result["timing"], result["summary"]
    row = {
        "kind": kind,
        "backend": timing["backend"],
        "workers": timing["workers"],
        "cold": cold,
        "wall_s_min": round(min(walls), 3),
        "wall_s_median": round(statistics.median(walls), 3),
        "repeat": repeat,
        "tasks": 80 if kind == "map" else summary["pairs"],
        "planned": (sum(v["planned"] for k, v in summary.items() if k != "failures")
                    if kind == "map" else summary["planned"]),
        "solve_s_total": round(timing["solve_ms_total"] / 1e3, 3),
        # this process's CPU time over the reference workload's: the whole
        # map when it plans in this process (one worker, no pool)
        "cpu_over_reference": statistics.median(ratios),
    }
    return row, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default=str(DEFAULT_SCENE))
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--scheduler", default=None, help="also run on this Dask scheduler")
    parser.add_argument("--no-pairs", action="store_true", help="only the map")
    parser.add_argument("--repeat", type=int, default=3, help="runs per figure")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    load_before = os.getloadavg()
    rows, canonical = [], {}
    kinds = ["map"] if args.no_pairs else ["map", "pairs"]
    for kind in kinds:
        runs: list[tuple[int | None, str | None, bool]] = [(w, None, True) for w in args.workers]
        if 1 in args.workers:
            runs.append((1, None, False))
        if args.scheduler:
            runs.append((None, args.scheduler, True))
        for workers, scheduler, cold in runs:
            row, result = _run(kind, args.scene, workers, scheduler, cold, args.repeat)
            rows.append(row)
            text = json.dumps(deterministic(result), sort_keys=True)
            canonical.setdefault(kind, set()).add(text)
            print(f"{kind:5s} {row['backend']:12s} workers {row['workers']!s:4s} "
                  f"{'cold' if cold else 'warm'}: wall min {row['wall_s_min']:6.2f} s, "
                  f"median {row['wall_s_median']:6.2f} s ({args.repeat} runs); "
                  f"{row['planned']}/{row['tasks']} planned, "
                  f"{row['solve_s_total']:6.2f} s in tasks")
    identical = {kind: len(texts) == 1 for kind, texts in canonical.items()}
    load_after = os.getloadavg()
    print(f"same JSON on every run: {identical}")
    print(f"load average before {load_before[0]:.2f}, after {load_after[0]:.2f} "
          f"on {os.cpu_count()} cores")
    if args.json:
        with open(args.json, "w") as stream:
            json.dump({"runs": rows, "identical": identical,
                       "load_average": [load_before[0], load_after[0]],
                       "cores": os.cpu_count()}, stream, indent=1)


if __name__ == "__main__":
    main()
