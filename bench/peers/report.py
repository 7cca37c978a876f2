"""docs/benchmarks.md from the suite's figures (generated: do not edit it by hand)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

__all__ = ["render"]

IK_NAMES = {
    "ours": "armplan closed form (batched numpy)",
    "rtb_ik_LM": "roboticstoolbox `ETS.ik_LM` (C++)",
    "rtb_ikine_LM": "roboticstoolbox `ETS.ikine_LM` (Python)",
    "pin_dls": "Pinocchio DLS (CLIK loop, Python)",
}


def _lab_grasp_height_m() -> float:
    """The lab scene's grasp height above the table [m] (derived from its totem)."""
    from scenes import DEFAULT_SCENE
    from scenes.scene import load_scene

    return load_scene(DEFAULT_SCENE).grasp_height_m


def _f(value: Any, digits: int = 3, scale: float = 1.0, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    v = float(value) * scale
    if v != 0 and (abs(v) < 10 ** -(digits - 1) or abs(v) >= 10**6):
        text = f"{v:.{max(digits - 1, 1)}e}"
    elif abs(v) >= 100:
        text = f"{v:.0f}"
    else:
        text = f"{v:.{digits}g}"
    return text + unit


def _pct(value: Any) -> str:
    return "–" if value is None else f"{100.0 * float(value):.1f} %"


def _pick_place_sentence(plan: dict[str, Any]) -> str:
    pick_place = plan.get("pick_place")
    if not pick_place or not pick_place["places"]:
        return ""
    ms = pick_place["plan_ms"]
    return (f"Pick-and-place on the lab table (home → pick the totem in "
            f"{tuple(pick_place['pick'])} → place it in each of the {pick_place['places']} free "
            f"reachable cells → home, one plan each): median {_f(ms['median'], 3)} ms, p95 "
            f"{_f(ms['p95'], 3)} ms. ")


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _machine(machine: dict[str, Any], total_s: float, budget_s: float,
             sections: dict[str, dict[str, Any]]) -> list[str]:
    v = machine["versions"]
    lines = ["## Conditions", ""]
    lines += _table(["", ""], [
        ["date", machine["date_utc"]],
        ["commit", f"`{machine['commit']}`" + (
            " plus uncommitted changes (other engineers' work in progress) in: "
            + ", ".join(f"`{p}`" for p in machine["dirty"]) if machine.get("dirty")
            else " (a clean checkout: no uncommitted changes to the measured code)")],
        ["CPU", f"{machine['cpu']}, {machine['nproc']} logical CPUs (`nproc`)"],
        ["load average at start", " / ".join(str(x) for x in machine["load_avg_start"])
         + " (a shared machine: other jobs may run)"],
        ["platform", machine["platform"]],
        ["Python / numpy", f"{machine['python']} / {v['numpy']}"],
        ["peers", ", ".join(f"{k} {v[k]}" for k in (
            "roboticstoolbox-python", "spatialmath-python", "pin", "coal", "pyroboplan"))],
        ["product libraries", ", ".join(f"{k} {v[k]}" for k in (
            "casadi", "toppra", "ruckig", "python-fcl", "dynamixel-sdk", "scipy"))],
        ["total run time", f"{total_s:.0f} s (budget {budget_s:.0f} s), sections run one "
         "after the other, each in its own process: " + ", ".join(
             f"{n} {s['wall_s']:.0f} s" for n, s in sections.items() if s["status"] == "ok")],
    ])
    return lines + [""]


def _ik(result: dict[str, Any]) -> list[str]:
    lines = [
        "## IK",
        "",
        "Targets: **cells** = the 81 grasp points of the lab table (tip "
        f"{_lab_grasp_height_m():.3f} m above the cell centre: 20 mm down a lab totem), "
        "pointing down with a free yaw (the toolbox's mask "
        "`[1, 1, 1, 1, 1, 0]` leaves the rotation about world z free, which is the "
        "tool axis when it points down; the DLS drops the rotation about the tool axis); "
        "**random** = full poses (position and rotation) from FK of "
        f"{result['sets']['random']['ours']['targets']:,} random configurations within "
        "the limits (seed 0), every one reachable, full mask. "
        f"A target is solved when the solution is within the joint limits, within "
        f"{1e3 * result['position_tol_m']:g} mm and {1e3 * result['rotation_tol_rad']:g} mrad "
        "of the target (the approach axis with a free yaw), all checked by armplan's FK, "
        f"which matches the toolbox's `fkine` of the DH model to "
        f"{result['fk_gap_ours_vs_rtb']:.1e}. Peers start from home and restart from random "
        "configurations (30 iterations x 100 searches, the toolbox's defaults; the DLS the "
        "same); a target they cannot reach (the "
        f"{result['sets']['cells']['ours']['targets'] - result['sets']['cells']['ours']['solved']}"
        " cells not solved below are red, or tilted: reachable only with the approach "
        "tilted) costs them all 100 searches. Our time is one batched call (median of repeated "
        "calls); a peer's is its loop of single-target calls, total wall time / targets.",
        "",
    ]
    for set_name, methods in result["sets"].items():
        ours = methods["ours"]
        lines += [f"### {set_name} ({ours['targets']:,} targets)", ""]
        rows = []
        for method, m in methods.items():
            bs = m.get("branch_search", {})
            if method == "ours":
                branches = f"{bs.get('branches_found', '–')} (all)"
                speed = "1"
            else:
                branches = (f"{bs['branches_found']} of our {bs['ours_branches']} "
                            f"(+{bs['peer_branches_not_in_ours']} not in ours)")
                speed = _f(m["speedup_peer_over_ours"], 3)
            timed = (f"{m['timed_targets']:,}" if m["timed_targets"] == m["targets"]
                     else f"{m['timed_targets']:,} of {m['targets']:,}")
            rows.append([
                IK_NAMES[method],
                f"{_pct(m['success_rate'])} ({m['solved']:,})",
                f"{_f(m['pos_err_median_m'], 2, 1e6)} / {_f(m['pos_err_max_m'], 2, 1e6)}",
                f"{_f(m['rot_err_median_rad'], 2, 1e6)} / {_f(m['rot_err_max_rad'], 2, 1e6)}",
                f"{_f(m['us_per_target'], 3)} ({timed})",
                speed,
                branches,
            ])
        lines += _table(["method", "solved", "pos. error median / max [µm]",
                         "rot. error median / max [µrad]", "µs per target (timed)",
                         "peer µs / our µs", "branches found"], rows)
        b = methods["rtb_ik_LM"]["branch_search"]
        lines += ["", f"Branches: ours lists every branch in one call; each peer ran once "
                      f"more from each of {b['seeds']} fixed random seeds with one local "
                      f"search, on {b['targets']} targets, and its distinct solutions "
                      f"(q1..q4 with a free yaw, all five joints with a full pose; the same "
                      f"branch within {1e3 * result['branch_tol_rad']:g} mrad on every "
                      f"compared joint, ours counted the same way) were counted. Mean "
                      f"within-limit branches per solved target, ours: "
                      f"{ours['branches_mean']:.2f}. Wrong successes (a peer reporting "
                      "success on a pose outside the tolerance): "
                      + ", ".join(f"{k} {m['reported_success_but_wrong']}"
                                  for k, m in methods.items() if k != "ours") + ".", ""]
        if any(m.get("us_per_target_median") for m in methods.values()):
            lines += ["Median single-target time of the peers (restarts make the mean "
                      "larger): " + ", ".join(
                          f"{k} {_f(m['us_per_target_median'], 3)} µs"
                          for k, m in methods.items() if k != "ours") + ".", ""]
        if ours.get("us_single_median") is not None:
            lines += [f"armplan with one target per call (every branch, as for one goal; "
                      f"median of {ours['single_targets']} calls): "
                      f"{_f(ours['us_single_median'], 3)} µs.", ""]
    return lines


def _plan(plan: dict[str, Any] | None, rrt: dict[str, Any] | None,
          rrt_status: dict[str, Any]) -> list[str]:
    lines = ["## Planning", ""]
    if plan is None:
        return lines + ["The plan section did not run.", ""]
    n = plan["cells"]
    lines += [
        f"Home to the grasp point of each of the **{n} reachable cells** (green and tilted; "
        "a tilted cell's approach tilted as the workspace map says), in the lab scene "
        "(one totem, in (2, 2); in a goal cell with a totem the fingers may touch it, as "
        "the scene allows). Every motion is judged by the same check: armplan's collision "
        "checker (exact numpy distances, FCL for the tilted carried totem, bounded motion "
        "between samples, 5 mm clearance) on "
        "the motion's own samples. Durations are at the same joint velocity and "
        "acceleration limits (those of the robot file, listed under Timing); the "
        "planner's timing is its own (see Timing), the others' as stated below. **Approach**: "
        "over the last part of the motion with the tool tip within 2 cm above the grasp "
        "point (the scene's `straight_m`: above it armplan's motion flows into the "
        "descent without stopping), the largest horizontal distance of the tip from the "
        "grasp point's vertical "
        "and the largest tilt of the tool from straight down (a totem is grasped from "
        "straight above).",
        "",
    ]
    ours, report = plan["ours"], plan["report"]

    def row(name: str, m: dict[str, Any], planned: int, time_ms: dict[str, Any],
            scale: float = 1.0) -> list[str]:
        jerk = m.get("peak_jerk_over_limit")
        return [
            name,
            f"{planned} of {n}",
            f"{_pct(m['collision_rate'])} ({m['collisions']})",
            f"{_f(m['duration_s']['median'])} / {_f(m['duration_s']['p95'])}",
            f"{_f(time_ms['median'], 3, scale)} / {_f(time_ms['p95'], 3, scale)}",
            f"{_f(m['approach_xy_m']['median'], 3, 1e3)} / {_f(m['approach_xy_m']['max'], 3, 1e3)}",
            f"{_f(m['approach_tilt_rad']['max'], 3, 1e3)}",
            "unbounded (steps in acceleration)" if jerk is None else
            f"{_f(jerk['median'])} / {_f(jerk['max'])}",
        ]

    rows = [
        row("armplan planner (IK seeds, IPOPT, collision check, timing)", ours, ours["planned"],
            ours["plan_ms"]),
        row("IK + one 51-step quintic at armplan's limits (the report's idea, not its "
            "listing: see The report's method, executed)", report, report["planned"],
            report["plan_us"], 1e-3),
    ]
    if rrt is not None:
        rows.append(row("pyroboplan RRT-Connect + shortcut + trapezoid", rrt, rrt["planned"],
                        rrt["plan_ms"]))
    lines += _table(["method", "planned", "in collision", "duration median / p95 [s]",
                     "planning median / p95 [ms]", "approach drift median / max [mm]",
                     "approach tilt max [mrad]", "peak jerk / limit, median / max"], rows)
    stage = ours["stage_ms"]
    lines += ["", "Ratios (medians of per-cell ratios, or of medians where stated):", ""]
    ratio_rows = [
        ["motion duration, armplan / IK + quintic (per cell)",
         _f(plan["ratio_duration_ours_over_report"]["median"]),
         _f(plan["ratio_duration_ours_over_report"]["p95"])],
        ["planning time, armplan / IK + quintic (medians)",
         _f(plan["ratio_plan_time_ours_over_report"]), "–"],
    ]
    if rrt is not None:
        ratio_rows += [
            ["motion duration, armplan / pyroboplan (per cell)",
             _f(rrt["ratio_duration_ours_over_rrt"]["median"]),
             _f(rrt["ratio_duration_ours_over_rrt"]["p95"])],
            ["motion duration, pyroboplan / IK + quintic (per cell)",
             _f(rrt["ratio_duration_over_report"]["median"]),
             _f(rrt["ratio_duration_over_report"]["p95"])],
            ["planning time, armplan / pyroboplan (medians)",
             _f(ours["plan_ms"]["median"] / rrt["plan_ms"]["median"]), "–"],
        ]
    lines += _table(["ratio", "median", "p95"], ratio_rows)
    lines += [
        "",
        f"armplan's planning time by stage (median ms): IK {_f(stage['ik']['median'])}, "
        f"optimize {_f(stage['optimize']['median'])}, check {_f(stage['check']['median'])}, "
        f"parameterize {_f(stage['parameterize']['median'])}; the first plan, which builds "
        f"the NLP, took {_f(plan['warmup_ms'], 3)} ms and is not counted. The quintic's "
        "planning time is the IK and the 51-step blend only (no collision model). "
        + _pick_place_sentence(plan) +
        "Smallest clearance along the motions: armplan "
        f"{_f(ours['min_clearance_m'], 3, 1e3)} mm, quintic "
        f"{_f(report['min_clearance_m'], 3, 1e3)} mm.",
        "",
    ]
    if report["collided_cells"]:
        lines += ["Quintic motions in collision: " + "; ".join(report["collided_cells"]) + ".",
                  ""]
    if ours["failures"]:
        lines += ["armplan failures: " + "; ".join(ours["failures"]) + ".", ""]
    if rrt is None:
        lines += [f"pyroboplan did not run: {rrt_status.get('reason', 'unknown')}.", ""]
    else:
        agreement = rrt["model_agreement"]
        lines += [
            "pyroboplan plans to the same joint goal as the lab report's method (our IK's "
            "branch nearest home), RRT-Connect (bidirectional, 0.05 rad collision steps, "
            "1 rad connections, goal bias 0.15, 5 s limit, seed = cell index), then "
            "`shortcut_path` (100 iterations) and `TrapezoidalVelocityTrajectory` at the "
            "same limits; its planning time includes building the collision model. Its "
            "collision model is a Pinocchio GeometryModel built from the robot file's "
            "capsules, the table (a 1 m deep box, since our checker treats everything under "
            "the table top as a contact) and the totems, with the same checked pairs; the "
            "world is inflated by the 5 mm clearance because its shortcutting ignores the "
            f"distance padding. At {agreement['configurations']} random configurations its "
            f"{agreement['checked_pairs']} pairs agree with our checker on contact or free "
            f"in {_pct(agreement['sign_agreement'])} of {agreement['pairs']:,} pair "
            "distances (the rest: links beyond the table's edge and below its top), and "
            f"free distances other than the table's agree to "
            f"{_f(agreement['max_gap_free_non_table_m'], 2, 1e6)} µm. Waypoints after "
            f"shortcutting: median {_f(rrt['waypoints_after_shortcut']['median'])}, max "
            f"{_f(rrt['waypoints_after_shortcut']['max'])}. Failures: "
            f"{'; '.join(rrt['failures']) or 'none'}. Motions in collision: "
            f"{'; '.join(rrt['collided_cells']) or 'none'}.",
            "",
            "Reading the durations: armplan's motion is a transfer that flows, without "
            "stopping, into a straight vertical descent over the last 2 cm (where stopping "
            "5 cm above the cell is faster, it stops there); the quintic and pyroboplan's "
            "trapezoid move on the straight joint line to the grasp, which comes down "
            "onto the cell sideways and tilted (the approach columns). pyroboplan's "
            "trapezoid is the time-optimal velocity- and acceleration-limited timing of "
            "that straight line, hence faster than the quintic blend at the same limits; "
            "its acceleration jumps, so its jerk is unbounded. The jerk column is the "
            "peak joint jerk over the robot file's jerk limit ("
            + "/".join(f"{j:g}" for j in sorted(set(plan.get("jerk_rad_s3", []))))
            + " rad/s³): armplan's from differences of its 100 Hz accelerations, the "
            "quintic's exact (60 Δq / T³ at its ends).",
            "",
        ]
    return lines


def _timing(timing: dict[str, Any] | None) -> list[str]:
    lines = ["## Timing", ""]
    if timing is None:
        return lines + ["The timing section did not run.", ""]
    options = timing.get("timing_options", {})
    jerk_limited = bool(options.get("jerk_limited"))
    label = "planner timing" if jerk_limited else "TOPP-RA (planner)"
    jerk = sorted(set(timing.get("jerk_rad_s3", [])))
    lines += [
        f"On the planner's {timing['paths']} transfer paths (home to 5 cm above each "
        "reachable cell: the waypoints of the path the planner verified, rebuilt into the "
        f"same spline). **{label}**: `planner.timing.toppra_path` with the "
        f"planner's default `TimingOptions` ({timing['toppra_gridpoints']} grid intervals, "
        f"{100 * timing['toppra_limit_scale']:.0f} % of the limits"
        + (": with `jerk_limited=True` the path is then timed by the planner's "
           "jerk-limited time law (planner/timing.py), within the velocity, acceleration "
           "and jerk limits" if jerk_limited else ", lowered again if the 1 kHz check "
           "finds an excess") + "). "
        + ("**TOPP-RA plain**: the same with `jerk_limited=False` (TOPP-RA only, lowered "
           "again if the 1 kHz check finds an excess). " if jerk_limited else "")
        + "**TOPP-RA, 200 intervals, 100 %**: one TOPP-RA run at the full limits, no check. "
        f"**TOPP-RA, dense, 100 %**: {timing['dense_gridpoints']} intervals at the full "
        "limits: the path's time-optimal timing (velocity and acceleration) up to "
        "discretization. **Bang-bang bound**: per joint, the rest-to-rest time over its "
        "total travel along the path at its limits, the largest over the joints: no "
        "velocity- and acceleration-limited timing of this path can be shorter. "
        "**Ruckig**: the jerk-limited ("
        + "/".join(f"{j:g}" for j in jerk)
        + " rad/s³) time-optimal rest-to-rest move between the same endpoints (on the "
        "straight joint line, not this path); **endpoint bound**: the bang-bang bound for "
        "the endpoints' joint distance. Limits (robot file): velocity "
        + "/".join(f"{v:g}" for v in sorted(set(timing.get("velocity_rad_s", []))))
        + " rad/s, acceleration "
        + "/".join(f"{v:g}" for v in sorted(set(timing.get("acceleration_rad_s2", []))))
        + " rad/s², jerk " + "/".join(f"{j:g}" for j in jerk) + " rad/s³.",
        "",
    ]
    rows = [
        [label, _f(timing["toppra_s"]["median"]), _f(timing["toppra_s"]["max"])],
        *([["TOPP-RA plain", _f(timing["plain_s"]["median"]), _f(timing["plain_s"]["max"])]]
          if timing.get("plain_s", {}).get("n") else []),
        ["TOPP-RA, 200 intervals, 100 %, no check",
         _f(timing["coarse_full_limits_s"]["median"]), _f(timing["coarse_full_limits_s"]["max"])],
        ["TOPP-RA, dense, 100 %", _f(timing["dense_s"]["median"]), _f(timing["dense_s"]["max"])],
        ["bang-bang bound along the path", _f(timing["bound_s"]["median"]),
         _f(timing["bound_s"]["max"])],
        ["Ruckig, same endpoints", _f(timing["ruckig_s"]["median"]),
         _f(timing["ruckig_s"]["max"])],
        ["bang-bang bound, endpoints", _f(timing["endpoint_bound_s"]["median"]),
         _f(timing["endpoint_bound_s"]["max"])],
    ]
    lines += _table(["timing", "duration median [s]", "max [s]"], rows)
    lines += [""]
    ratio_rows = [[name, _f(timing[key]["median"], 4), _f(timing[key]["min"], 4),
                   _f(timing[key]["max"], 4)] for name, key in (
        (f"{label} / TOPP-RA dense", "toppra_over_dense"),
        ("TOPP-RA plain / TOPP-RA dense", "plain_over_dense"),
        (f"{label} / bang-bang bound", "toppra_over_bound"),
        ("TOPP-RA dense / bang-bang bound", "dense_over_bound"),
        ("Ruckig / endpoint bound", "ruckig_over_endpoint_bound"),
        (f"{label} / Ruckig", "toppra_over_ruckig"),
    ) if timing.get(key, {}).get("n")]
    lines += _table(["ratio (per path)", "median", "min", "max"], ratio_rows)
    lines += ["", f"Cross-check of the rebuilt paths: {label} on them over the "
                  "transfer's duration in the planner's own trajectory, median "
                  f"{_f(timing['rebuilt_over_planner']['median'], 4)} (min "
                  f"{_f(timing['rebuilt_over_planner']['min'], 4)}, max "
                  f"{_f(timing['rebuilt_over_planner']['max'], 4)}).",
              "", f"Compute time: {label} median {_f(timing['toppra_ms']['median'])} "
                  f"ms per path, Ruckig median {_f(timing['ruckig_us']['median'])} µs per move."
                  + (f" TOPP-RA failures: {'; '.join(timing['failures'])}."
                     if timing["failures"] else ""), ""]
    return lines


def _driver(driver: dict[str, Any] | None, status: dict[str, Any]) -> list[str]:
    lines = ["## Driver", ""]
    if driver is None:
        tries = status.get("earlier_attempts", [])
        return lines + [f"The driver section did not run: {status.get('reason', 'unknown')}"
                        + (f" (after {len(tries)} earlier failed attempts: "
                           + "; ".join(f"`{t}`" for t in tries) + ")" if tries else "")
                        + ".", ""]
    if status.get("earlier_attempts"):
        tries = status["earlier_attempts"]
        lines += [f"Earlier attempts of this section in the same run failed ({len(tries)}): "
                  + "; ".join(f"`{t}`" for t in tries)
                  + f". The figures are from attempt {len(tries) + 1}.", ""]
    lines += [
        f"`bench/bench_driver.py` (run by the suite, {driver['cycles']} cycles per method): "
        "the MX-28 emulator in its own process behind a pty, reached through the real "
        "dynamixel-sdk. **driver**: one sync write of goal position + moving speed to "
        "the six servos and one bulk read of their state per cycle; **lab report**: one "
        "blocking WRITE of the goal per joint (five); **lab report + reads**: the same "
        "plus one READ of the same state bytes per servo. Bytes are counted at the "
        "emulator (both directions); wire time = bytes x 10 µs at 1 Mbps; the adapter "
        "latency is the delay the emulator adds to every reply, as a USB-serial adapter "
        "does.",
        "",
    ]
    rows = []
    for run in driver["runs"]:
        for name, m in run["methods"].items():
            rows.append([f"{run['adapter_latency_ms']:g}", name, _f(m["rate_hz"], 3),
                         _f(m["cycle_ms_mean"]), _f(m["cycle_ms_p99"]),
                         _f(m["bytes_per_cycle"], 3), _f(m["wire_ms_per_cycle"]),
                         _f(m["round_trips_per_cycle"]), "yes" if m["fits_100_hz"] else "no",
                         str(m["comm_failures"])])
    lines += _table(["adapter latency [ms]", "method", "cycle rate [Hz]", "mean [ms]",
                     "p99 [ms]", "bytes / cycle", "wire [ms]", "round trips", "p99 < 10 ms",
                     "comm failures"], rows)
    lines += [""]
    ratio_rows = []
    for run in driver["runs"]:
        r = run["ratios"]
        ratio_rows.append([f"{run['adapter_latency_ms']:g}",
                           _f(r["rate_driver_over_report"]),
                           _f(r["bytes_driver_over_report"]),
                           _f(r["rate_driver_over_report_with_reads"]),
                           _f(r["bytes_driver_over_report_with_reads"])])
    lines += _table(["adapter latency [ms]", "rate driver / report", "bytes driver / report",
                     "rate driver / report + reads", "bytes driver / report + reads"],
                    ratio_rows)
    return lines + [""]


def _thresholds(rows: list[dict[str, Any]], path: Path) -> list[str]:
    passed = sum(r["ok"] for r in rows)
    lines = [f"## Regression thresholds ({passed} of {len(rows)} pass)", "",
             f"From `{path}`; a missing figure fails.", ""]
    table = []
    for r in rows:
        sign = "≤" if r["kind"] == "max" else "≥"
        table.append([f"`{r['metric']}`", _f(r["value"], 4), f"{sign} {r['limit']:g}",
                      "pass" if r["ok"] else "**FAIL**"])
    return lines + _table(["metric", "value", "limit", "result"], table) + [""]


def _service(service: dict[str, Any] | None, scaling: dict[str, Any] | None,
             batch: dict[str, Any] | None) -> list[str]:
    lines = ["## The service and the map", ""]
    if service is not None:
        lines += [
            f"`armplan serve` over loopback Zenoh (`bench/bench_service.py`, one client, "
            f"{service['queries_per_client']} plans home → a cell, each also planned in the "
            f"bench's own process right after it): ready {_f(service['ready_s'])} s after its "
            f"start; a plan's median {_f(service['p50_ms'])} ms over Zenoh against "
            f"{_f(service['in_process_p50_ms'])} ms in process, "
            f"{_f(service['p50_ms'] - service['in_process_p50_ms'])} ms of overhead; "
            f"lost {service['lost']}, duplicated {service['duplicated']}, errors "
            f"{service['error']}.", ""]
    if scaling is not None:
        two = scaling["ratios"].get("2", {})
        lines += [
            f"Two workers against one, loaded in turn ({len(scaling['rounds']) // 2} rounds of "
            f"{scaling['queries_per_load']} plans): the rate x{_f(two.get('median'))}, the cores "
            f"kept planning x{_f(two.get('planning_cores_median'))} (the workers' CPU time over "
            "the wall time: the figure the machine's speed does not move).", ""]
    if batch is not None:
        row = batch["runs"][0]
        lines += [
            f"The full-plan map of the lab table (`bench/bench_batch.py`, in this process, "
            f"cold): {row['planned']} of {row['tasks']} cells planned in "
            f"{_f(row['wall_s_median'])} s, {_f(row['cpu_over_reference'])}x the reference "
            "workload's CPU time.", ""]
    return lines


def _replay(replay: dict[str, Any] | None) -> list[str]:
    lines = ["## The report's method, executed", ""]
    if replay is None:
        return lines + ["The replay section did not run.", ""]
    lab, ours = replay["lab_task"]["1ms"], replay["ours"]["1ms"]
    return lines + [
        "The lab task (pick (2, 2), place (9, 9)) with a 1 ms adapter latency, both executed "
        "on the MX-28 emulator through the real dynamixel-sdk (`bench/report_replay.py`, which "
        "replays the report's MATLAB listing line by line; the per-cell comparison is in its "
        "own section below): the report's "
        f"{lab['rows_sent']} rows, {lab['writes']} blocking writes and {lab['reads']} reads "
        f"take {_f(lab['elapsed_s'])} s; armplan's task through its driver takes "
        f"{_f(ours['cycle_s'])} s ({ours['status']}): "
        f"{_f(ours['cycle_s'] / lab['elapsed_s'])}x the report's.", ""]


def render(machine: dict[str, Any], sections: dict[str, dict[str, Any]],
           values: dict[str, float], thresholds: list[dict[str, Any]], total_s: float,
           budget_s: float, thresholds_path: Path) -> str:
    """The whole document."""
    del values  # the thresholds carry the figures they check

    def result(name: str) -> dict[str, Any] | None:
        return sections.get(name, {}).get("result")

    lines = [
        "# Benchmarks",
        "",
        "Generated by `python bench/run_all.py` (do not edit by hand). armplan against the "
        "lab report's method and peer libraries, measured side by side on one machine in "
        "one run; every ratio below is computed from figures of this run.",
        "",
    ]
    lines += _machine(machine, total_s, budget_s, sections)
    not_run = [(n, s) for n, s in sections.items() if s["status"] != "ok"]
    if not_run:
        lines += ["Sections that did not run: " + "; ".join(
            f"{n} ({s['status']}: {s['reason']})" for n, s in not_run) + ".", ""]
    if result("ik") is not None:
        lines += _ik(result("ik"))
    else:
        lines += ["## IK", "", "The IK section did not run.", ""]
    lines += _plan(result("plan"), result("rrt"), sections.get("rrt", {}))
    lines += _timing(result("timing"))
    lines += _driver(result("driver"), sections.get("driver", {}))
    lines += _service(result("service"), result("scaling"), result("map"))
    lines += _replay(result("replay"))
    lines += _thresholds(thresholds, thresholds_path)
    return "\n".join(lines).rstrip() + "\n"
