"""Run every fuzz target (or some) for a bounded number of cases and time.

    python bench/fuzz/run.py --cases 10000 [--seed 1] [--targets a,b]
                             [--time-per-target 300] [--json out.json]

Prints per target: cases, accepted, rejections by error code, crashes
(exceptions that are not typed armplan errors), escapes (inputs the
independent oracle says got past validation) and hangs, then the first
input and traceback of each distinct finding. Exit status 1 if any target
had a crash, escape or hang.

``service_plan_real`` runs the real optimizer (0.1-2 s a valid request, about
9 ms a case on average, most being rejected first): ``--real-cases`` caps
it (default: ``--cases``), as does the time budget.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from bench.fuzz.engine import run_target
from bench.fuzz.targets import TARGETS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", type=int, default=10_000)
    parser.add_argument("--real-cases", type=int, default=None)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--targets", default=",".join(TARGETS))
    parser.add_argument("--time-per-target", type=float, default=600.0)
    parser.add_argument("--hang-s", type=float, default=10.0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    logging.disable(logging.CRITICAL)
    warnings.simplefilter("ignore")  # numpy overflow warnings on purpose-made inputs
    results = []
    bad = False
    started = time.perf_counter()
    for name in args.targets.split(","):
        target = TARGETS[name]
        cases = args.cases
        if name == "service_plan_real" and args.real_cases is not None:
            cases = args.real_cases
        stats = run_target(target, cases, args.seed, args.time_per_target, args.hang_s)
        summary = stats.to_json()
        results.append(summary)
        bad |= bool(stats.crashes or stats.escapes or stats.hangs)
        rejected = ", ".join(f"{k} {v}" for k, v in summary["rejected"].items())
        print(f"{name:20s} cases {stats.cases:6d}  accepted {stats.accepted:6d}  "
              f"crashes {stats.crashes}  escapes {stats.escapes}  hangs {stats.hangs}  "
              f"{stats.seconds:7.1f} s  slowest {stats.slowest_s * 1e3:.0f} ms", flush=True)
        print(f"{'':20s} rejected: {rejected or '-'}", flush=True)
        if summary["accepted_as"]:
            labels = ", ".join(f"{k} {v}" for k, v in summary["accepted_as"].items())
            print(f"{'':20s} accepted as: {labels}", flush=True)
        for finding in summary["findings"]:
            print(f"  ! {finding['kind']} x{finding['count']}: {finding['where']}")
            print(f"    input: {finding['input'][:400]}")
    print(f"total {time.perf_counter() - started:.1f} s")
    if args.json:
        args.json.write_text(json.dumps({"seed": args.seed, "targets": results}, indent=1))
    for summary in results:
        for finding in summary["findings"]:
            print(f"\n=== {summary['target']}: {finding['where']}\n{finding['traceback']}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
