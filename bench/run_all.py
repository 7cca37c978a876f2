"""The benchmark suite: armplan against the lab report's method and peer
libraries, side by side, in one run, with the report written to
docs/benchmarks.md and the regression thresholds of bench/thresholds.toml.

Usage (from the repository root, with the ``bench`` extra installed)::

    python bench/run_all.py [--doc docs/benchmarks.md] [--thresholds bench/thresholds.toml]

Each section runs in its own subprocess (this file with ``--section``), one
after the other so that no two compete for the two cores:

- ``ik``: closed-form IK vs roboticstoolbox (ik_LM, ikine_LM) vs Pinocchio DLS;
- ``plan``: the planner vs the report's IK + quintic, every reachable cell;
- ``rrt``: pyroboplan RRT-Connect + shortcutting + trapezoidal timing;
- ``timing``: TOPP-RA vs the time-optimal bound, Ruckig;
- ``driver``: ``bench/bench_driver.py`` on the emulator, if that file exists;
- ``service``: ``bench/bench_service.py``, the planner service over loopback
  Zenoh: its ready time and each plan's overhead over the same plan in
  process, one client;
- ``scaling``: the same, 1 and 2 workers loaded in turn: the cores kept
  planning;
- ``map``: ``bench/bench_batch.py``, the 81-cell map in this process;
- ``replay``: ``bench/report_replay.py`` at 1 ms: the report's listing and
  armplan's lab task, both executed on the emulated bus.

Speed is gated as CPU time over a reference workload timed beside it in the
same process (``bench/reference.py``), or as ratios within the run; what
does not depend on the machine (counts, durations, path lengths) is gated
just above what is seen.

Every ratio is computed from figures measured in the same run. It refuses
to run while the measured code has uncommitted changes (the doc names the
commit it measured; ``--allow-dirty`` runs anyway and writes no doc). Exit
status: 0 when every section ran and every threshold holds, 1 otherwise, 2
for a dirty tree.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.metadata
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SECTIONS = ("ik", "plan", "rrt", "timing", "driver", "service", "scaling", "map", "replay")
SECTION_TIMEOUT_S = {"ik": 300, "plan": 180, "rrt": 300, "timing": 120, "driver": 180,
                     "service": 180, "scaling": 300, "map": 300, "replay": 300}
SCRIPTS = {
    "driver": ["bench/bench_driver.py"],
    "service": ["bench/bench_service.py", "--clients", "1", "--queries", "20", "--in-process"],
    "scaling": ["bench/bench_service.py", "--scaling", "1,2", "--rounds", "4", "--clients", "2",
                "--queries", "8"],
    "map": ["bench/bench_batch.py", "--workers", "1", "--no-pairs", "--repeat", "1"],
    "replay": ["bench/report_replay.py", "--latency-ms", "1"],
}
"""The sections that are benchmark scripts of their own (``--json F`` added)."""
BUDGET_S = 600.0
DRIVER_ATTEMPTS = 3
PRODUCT_PATHS = ("planner", "collision", "driver", "transport", "scenes", "bench/bench_plan.py",
                 "bench/bench_driver.py", "bench/bench_service.py", "bench/bench_batch.py",
                 "bench/report_replay.py", "bench/reference.py")
"""What the figures depend on besides the suite: listed in the report when it
differs from the commit (several engineers work in one tree)."""
PACKAGES = ("numpy", "scipy", "roboticstoolbox-python", "spatialmath-python", "pin", "coal",
            "pyroboplan", "toppra", "ruckig", "python-fcl", "casadi", "dynamixel-sdk")


# --- sections (run in a subprocess each) ------------------------------------


def _run_section(name: str, json_path: str, paths_file: str) -> None:
    if name == "ik":
        from bench.peers.ik_suite import run

        result = run()
    elif name == "plan":
        from bench.peers.plan_suite import run_plan

        result = run_plan(paths_file)
    elif name == "rrt":
        from bench.peers.plan_suite import run_rrt

        result = run_rrt(paths_file)
    elif name == "timing":
        from bench.peers.timing_suite import run

        result = run(paths_file)
    else:
        raise SystemExit(f"unknown section {name!r}")
    Path(json_path).write_text(json.dumps(result, indent=1) + "\n")


# --- orchestration ------------------------------------------------------------


def _machine() -> dict[str, Any]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {}
    for package in PACKAGES:
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = "not installed"
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                            capture_output=True, text=True).stdout.strip() or "unknown"
    status = subprocess.run(["git", "status", "--porcelain", "--", *PRODUCT_PATHS], cwd=ROOT,
                            capture_output=True, text=True).stdout.splitlines()
    dirty = sorted({line[3:].strip() for line in status if line.strip()})
    import planner

    return {
        "code": str(Path(planner.__file__).resolve().parent.parent),
        "dirty": dirty,
        "date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": cpu,
        "nproc": os.cpu_count(),
        "load_avg_start": [round(v, 2) for v in os.getloadavg()],
        "python": platform.python_version(),
        "platform": platform.platform(),
        "commit": commit,
        "versions": versions,
    }


def _spawn(name: str, out_dir: Path, paths_file: Path) -> dict[str, Any]:
    json_path = out_dir / f"{name}.json"
    if name in SCRIPTS:
        script, *extra = SCRIPTS[name]
        module = script.removesuffix(".py").replace("/", ".")
        command = [sys.executable, "-m", module, *extra, "--json", str(json_path)]
    else:
        command = [sys.executable, str(Path(__file__).resolve()), "--section", name,
                   "--json", str(json_path), "--paths", str(paths_file)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    started = time.perf_counter()
    shown = " ".join(Path(c).name if i < 2 else c for i, c in enumerate(command))
    print(f"[run_all] {name}: {shown}", flush=True)
    try:
        proc = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True,
                              timeout=SECTION_TIMEOUT_S[name])
    except subprocess.TimeoutExpired:
        return {"status": "failed", "reason": f"timed out after {SECTION_TIMEOUT_S[name]} s",
                "wall_s": time.perf_counter() - started}
    wall = time.perf_counter() - started
    if proc.returncode != 0 or not json_path.exists():
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-6:]
        return {"status": "failed", "reason": f"exit {proc.returncode}: " + " / ".join(tail),
                "wall_s": wall}
    print(f"[run_all] {name}: done in {wall:.1f} s", flush=True)
    return {"status": "ok", "wall_s": wall, "result": json.loads(json_path.read_text())}


# --- metrics and thresholds -------------------------------------------------------


def _get(data: Any, *keys: str) -> Any:
    for key in keys:
        if data is None:
            return None
        data = data.get(key) if isinstance(data, dict) else None
    return data


def metrics(sections: dict[str, dict[str, Any]], total_s: float) -> dict[str, float]:
    """The flat figures the thresholds refer to (only those that were measured)."""
    out: dict[str, float] = {"suite.total_s": total_s}
    ik = _get(sections, "ik", "result", "sets") or {}
    for set_name, methods in ik.items():
        for method, m in methods.items():
            out[f"ik.{set_name}.success.{method}"] = m["success_rate"]
            out[f"ik.{set_name}.us_per_target.{method}"] = m["us_per_target"]
            if m.get("pos_err_max_m") is not None:
                out[f"ik.{set_name}.pos_err_max_m.{method}"] = m["pos_err_max_m"]
                out[f"ik.{set_name}.rot_err_max_rad.{method}"] = m["rot_err_max_rad"]
            if m.get("cpu_over_reference") is not None:
                out[f"ik.{set_name}.cpu_over_reference.{method}"] = m["cpu_over_reference"]
            if method != "ours":
                out[f"ik.{set_name}.us_ratio.ours/{method}"] = m["us_ratio_ours_over_peer"]
                out[f"ik.{set_name}.peer_branches_not_in_ours.{method}"] = (
                    m["branch_search"]["peer_branches_not_in_ours"])
    plan = _get(sections, "plan", "result")
    if plan:
        out["plan.ours.success"] = plan["ours"]["planned"] / plan["cells"]
        out["plan.ours.collision_rate"] = plan["ours"]["collision_rate"]
        out["plan.ours.plan_ms_median"] = plan["ours"]["plan_ms"]["median"]
        out["plan.ours.cpu_over_reference"] = plan["ours"]["cpu_over_reference"]
        out["plan.ours.duration_s_median"] = plan["ours"]["duration_s"]["median"]
        out["plan.ours.duration_s_max"] = plan["ours"]["duration_s"]["max"]
        out["plan.ours.path_rad_median"] = plan["ours"]["path_rad"]["median"]
        out["plan.ours.rounds_total"] = plan["ours"]["rounds_total"]
        out["plan.ours.approach_xy_max_m"] = plan["ours"]["approach_xy_m"]["max"]
        if plan["ours"]["peak_jerk_over_limit"]["max"] is not None:
            out["plan.ours.peak_jerk_over_limit.max"] = plan["ours"]["peak_jerk_over_limit"]["max"]
        out["plan.report.collision_rate"] = plan["report"]["collision_rate"]
        out["plan.duration_ratio.ours/quintic"] = plan["ratio_duration_ours_over_report"]["median"]
        out["plan.cells_reachable"] = plan["cells"]
        if plan.get("pick_place", {}).get("places"):
            out["plan.ours.pick_place_ms_median"] = plan["pick_place"]["plan_ms"]["median"]
            out["plan.ours.pick_place_cpu_over_reference"] = (
                plan["pick_place"]["cpu_over_reference"])
    rrt = _get(sections, "rrt", "result")
    if rrt:
        out["plan.rrt.success"] = rrt["success_rate"]
        out["plan.rrt.collision_rate"] = rrt["collision_rate"]
        out["plan.rrt.plan_ms_median"] = rrt["plan_ms"]["median"]
        if rrt["ratio_duration_ours_over_rrt"]["median"] is not None:
            out["plan.duration_ratio.ours/rrt"] = rrt["ratio_duration_ours_over_rrt"]["median"]
        if plan and rrt["plan_ms"]["median"]:
            out["plan.plan_ms_ratio.ours/rrt"] = (
                plan["ours"]["plan_ms"]["median"] / rrt["plan_ms"]["median"])
    timing = _get(sections, "timing", "result")
    if timing and timing["paths"]:
        for key in ("toppra_over_dense", "plain_over_dense", "toppra_over_bound",
                    "dense_over_bound", "ruckig_over_endpoint_bound", "toppra_over_ruckig"):
            if timing.get(key, {}).get("median") is not None:
                out[f"timing.{key}.median"] = timing[key]["median"]
        out["timing.dense_over_bound.min"] = timing["dense_over_bound"]["min"]
        out["timing.toppra_ms.median"] = timing["toppra_ms"]["median"]
        out["timing.toppra_cpu_over_reference"] = timing["toppra_cpu_over_reference"]
        out["timing.failures"] = len(timing["failures"])
    driver = _get(sections, "driver", "result")
    if driver:
        for run in driver["runs"]:
            latency = f"{run['adapter_latency_ms']:g}ms"
            for key, value in run["ratios"].items():
                out[f"driver.{latency}.{key}"] = value
            out[f"driver.{latency}.rate_hz.driver"] = run["methods"]["driver"]["rate_hz"]
            out[f"driver.{latency}.comm_failures.driver"] = (
                run["methods"]["driver"]["comm_failures"])
    service = _get(sections, "service", "result")
    if service:
        out["service.ready_s"] = service["ready_s"]
        out["service.overhead_ms"] = service["p50_ms"] - service["in_process_p50_ms"]
        out["service.lost"] = service["lost"] + service["duplicated"] + service["error"]
    scaling = _get(sections, "scaling", "result")
    if scaling:
        two = scaling["ratios"].get("2")  # (JSON: the worker counts are strings)
        if two and two.get("planning_cores_median") is not None:
            out["scaling.planning_cores.2_over_1"] = two["planning_cores_median"]
    batch = _get(sections, "map", "result")
    if batch:
        row = batch["runs"][0]
        out["map.planned"] = row["planned"]
        out["map.cpu_over_reference"] = row["cpu_over_reference"]
    replay = _get(sections, "replay", "result")
    if replay:
        lab, ours = replay["lab_task"]["1ms"], replay["ours"]["1ms"]
        out["replay.lab.1ms.writes"] = lab["writes"]
        out["replay.lab.1ms.rows_sent"] = lab["rows_sent"]
        out["replay.lab.1ms.ours_over_report"] = ours["cycle_s"] / lab["elapsed_s"]
        out["executed.lab.1ms.cycle_s"] = ours["cycle_s"]
        out["executed.lab.1ms.finished"] = float(ours["status"] == "idle" and not ours["fault"])
    return out


def check_thresholds(values: dict[str, float], path: Path) -> list[dict[str, Any]]:
    """Each threshold of the file against the measured value (missing = fail)."""
    spec = tomllib.loads(path.read_text())
    rows = []
    for kind in ("max", "min"):
        for metric, limit in spec.get(kind, {}).items():
            value = values.get(metric)
            ok = value is not None and (value <= limit if kind == "max" else value >= limit)
            rows.append({"metric": metric, "kind": kind, "limit": limit, "value": value,
                         "ok": ok})
    return rows


KEPT = re.compile(r"<!-- (?P<name>[a-z]+): begin -->.*?<!-- (?P=name): end -->\n", re.S)
"""Sections other benchmark scripts write into the doc (bench/clutter.py),
each with its own run's date and commit: kept when this run rewrites it."""


def kept_sections(doc: Path) -> str:
    text = doc.read_text() if doc.exists() else ""
    return "".join("\n" + m.group(0) for m in KEPT.finditer(text))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--section", choices=[s for s in SECTIONS if s not in SCRIPTS],
                        help=argparse.SUPPRESS)
    parser.add_argument("--json", help=argparse.SUPPRESS)
    parser.add_argument("--paths", help=argparse.SUPPRESS)
    parser.add_argument("--doc", default=str(ROOT / "docs" / "benchmarks.md"))
    parser.add_argument("--thresholds", default=str(ROOT / "bench" / "thresholds.toml"))
    parser.add_argument("--results", default=None, help="also write every figure as JSON")
    parser.add_argument("--allow-dirty", action="store_true",
                        help="run with uncommitted changes to the measured code (no doc)")
    parser.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS),
                        help="run only these sections (rrt and timing need plan)")
    args = parser.parse_args(argv)
    if args.section:
        _run_section(args.section, args.json, args.paths)
        return 0

    from bench.peers.report import render

    started = time.perf_counter()
    machine = _machine()
    if machine["dirty"] and not args.allow_dirty:
        print("run_all: the measured code has uncommitted changes "
              f"({', '.join(machine['dirty'])}): commit them first, so that the doc names the "
              "code it measured (--allow-dirty runs anyway and writes no doc)", file=sys.stderr)
        return 2
    sections: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="armplan-bench-") as tmp:
        out_dir = Path(tmp)
        paths_file = out_dir / "paths.npz"
        for name in args.only:
            if name in ("rrt", "timing") and not paths_file.exists():
                sections[name] = {"status": "skipped", "wall_s": 0.0,
                                  "reason": "needs the plan section's goals and paths"}
                continue
            sections[name] = _spawn(name, out_dir, paths_file)
            earlier: list[str] = []
            waited = 0.0
            while (name == "driver" and sections[name]["status"] == "failed"
                   and len(earlier) < DRIVER_ATTEMPTS - 1):
                # bench_driver stops at the first bus timeout outside its
                # measured loop (seen on this loaded machine): try again.
                earlier.append(sections[name]["reason"])
                waited += sections[name]["wall_s"]
                print(f"[run_all] driver: {earlier[-1]}; trying again", flush=True)
                sections[name] = _spawn(name, out_dir, paths_file)
            if earlier:
                sections[name]["earlier_attempts"] = earlier
                sections[name]["wall_s"] += waited
            if sections[name]["status"] != "ok":
                print(f"[run_all] {name}: {sections[name]['status']}: "
                      f"{sections[name]['reason']}", flush=True)
    total_s = time.perf_counter() - started
    values = metrics(sections, total_s)
    thresholds = check_thresholds(values, Path(args.thresholds))
    shown_path = Path(args.thresholds).resolve()
    if shown_path.is_relative_to(ROOT):
        shown_path = shown_path.relative_to(ROOT)
    doc = render(machine, sections, values, thresholds, total_s, BUDGET_S, shown_path)
    if not machine["dirty"]:
        Path(args.doc).write_text(doc + kept_sections(Path(args.doc)))
    if args.results:
        Path(args.results).write_text(json.dumps(
            {"machine": machine, "sections": sections, "metrics": values,
             "thresholds": thresholds, "total_s": total_s}, indent=1) + "\n")
    print(f"\n[run_all] total {total_s:.1f} s (budget {BUDGET_S:.0f} s); "
          + ("no doc written (uncommitted changes)" if machine["dirty"] else f"wrote {args.doc}"))
    print(f"{'threshold':<58} {'value':>12} {'limit':>12}  result")
    for row in thresholds:
        value = "missing" if row["value"] is None else f"{row['value']:.4g}"
        sign = "<=" if row["kind"] == "max" else ">="
        print(f"{row['metric']:<58} {value:>12} {sign} {row['limit']:<9.4g}  "
              f"{'PASS' if row['ok'] else 'FAIL'}")
    failed = [r for r in thresholds if not r["ok"]]
    broken = [n for n, s in sections.items() if s["status"] == "failed"]
    print(f"[run_all] {len(thresholds) - len(failed)} of {len(thresholds)} thresholds pass"
          + (f"; sections failed: {', '.join(broken)}" if broken else ""))
    return 1 if failed or broken else 0


if __name__ == "__main__":
    sys.exit(main())
