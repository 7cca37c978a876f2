"""Benchmark: chained pick-and-place on busy tables, armplan against
pyroboplan's RRT-Connect, judged by the same collision checker.

    python bench/clutter.py [--sizes 5 10 20] [--tables 10] [--tasks 10] [--json F]

For each table size N, ``--tables`` seeded random tables hold N totems on
distinct reachable cells (green or yellow in the lab scene's IK map), and
each table runs ``--tasks`` chained tasks: a random totem is picked and
placed in a random free reachable cell, from home and back home, against the
world the previous task left (a task that fails leaves the world as it was).
Every method gets the same tasks in the same worlds:

- **armplan**: ``Planner.pick_and_place`` (IK seeds, the NLP with its
  nearest-totem slots, the checker's re-solves, timing).
- **rrt**: pyroboplan RRT-Connect plus shortcutting for the three transfers
  (home -> above the pick, above the pick -> above the place carrying the
  totem, above the place -> home) between the IK branches nearest home, and
  the straight joint line down to and up from each grasp point; its
  collision model holds the table and the standing totems inflated by the
  clearance, but not the carried totem (pyroboplan has no attached bodies).

Both are judged by armplan's checker on their dense joint paths, with the
same worlds (picking, carrying, placed) and allowed contacts. Recorded per
size: success rate, failures by typed cause, plan time median and p95 (wall
time of the planning call; armplan's NLPs are built before the timing, as
pyroboplan's model is outside it), and the smallest clearance over the
checked pairs. Loopback only, bounded: RRT gets at most ``--rrt-s`` seconds a
transfer.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import sections
from bench.peers.pyroboplan_rrt import PyroboplanPeer
from bench.stats import summary
from collision import CheckerOptions, CollisionChecker, WorldState
from planner.ik import solve_ik
from planner.plan import Planner
from planner.workspace import Reach
from scenes import DEFAULT_SCENE
from scenes.exceptions import ArmplanError
from scenes.scene import Scene, Totem, load_scene

SET_DOWN = frozenset({("grasped_totem", "table")})


def reachable(planner: Planner) -> list[tuple[int, int]]:
    return sorted(c for c, r in planner.reach.items()
                  if r.status is not Reach.RED and c != planner.scene.robot_cell)


def make_tasks(scene: Scene, cells: list[tuple[int, int]], size: int, tables: int,
               tasks: int, seed: int) -> list[dict[str, Any]]:
    """Seeded tables and, for each, chained tasks drawn as the world evolves
    under the assumption that every task succeeds (the runner keeps its own
    world, so a failed task leaves the next one's pick where it really is)."""
    rng = random.Random(seed)
    out = []
    for table in range(tables):
        occupied = rng.sample(cells, size)
        totems = [Totem(c, scene.totem_radius_m, scene.totem_height_m, f"t{k + 1}")
                  for k, c in enumerate(occupied)]
        start = [(t.id, t.cell) for t in totems]
        chain = []
        for _ in range(tasks):
            totem = rng.choice(totems)
            free = [c for c in cells if c not in {t.cell for t in totems}]
            place = rng.choice(free)
            chain.append({"totem": totem.id, "place": place})
            totems = [replace(t, cell=place) if t.id == totem.id else t for t in totems]
        out.append({"table": table, "totems": start, "chain": chain})
    return out


def _dense(path: np.ndarray, count: int = 120) -> np.ndarray:
    """A joint path resampled evenly by arc length (the checker bounds between)."""
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(steps)])
    if s[-1] == 0.0:
        return path[:1]
    target = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(target, s, path[:, j]) for j in range(path.shape[1])], axis=1)


def run_rrt(planner: Planner, checker: CollisionChecker, totems: tuple[Totem, ...],
            pick: Totem, place: tuple[int, int], rrt_s: float,
            seed: int) -> tuple[bool, str, float, float]:
    """RRT-Connect for the three transfers; (success, cause, plan_ms, min clearance).
    The grasps are armplan's (a yellow cell's raised as the map says, a task
    with a tilted end tilted at both)."""
    scene = planner.scene
    robot = scene.robot
    started = time.perf_counter()
    q_home = robot.q_home
    try:
        at_pick, at_place = planner.task_grasps(pick.cell, place)
        lift = np.array([0.0, 0.0, scene.approach_m])
        pick_r, place_r = at_pick.rotation(), at_place.rotation()
        q_pick = solve_ik(robot, at_pick.position_m, pick_r, q_ref=q_home)[0].q
        q_above_pick = solve_ik(robot, at_pick.position_m + lift, pick_r, q_ref=q_pick)[0].q
        q_place = solve_ik(robot, at_place.position_m, place_r, q_ref=q_above_pick)[0].q
        q_above_place = solve_ik(robot, at_place.position_m + lift, place_r,
                                 q_ref=q_place)[0].q
    except ArmplanError as error:
        return False, error.code, 1e3 * (time.perf_counter() - started), float("nan")
    others = tuple(t for t in totems if t.id != pick.id)
    placed = (*others, replace(pick, cell=place))
    peer = PyroboplanPeer(scene.with_totems(totems), rrt_s)
    carry_peer = PyroboplanPeer(scene.with_totems(others), rrt_s)
    home_peer = PyroboplanPeer(scene.with_totems(placed), rrt_s)
    legs = [
        (peer, q_home, q_above_pick, pick.cell),
        (carry_peer, q_above_pick, q_above_place, None),
        (home_peer, q_above_place, q_home, None),
    ]
    paths = []
    for k, (who, a, b, grasped) in enumerate(legs):
        result = who.plan(a, b, grasped, seed + k)
        if not result.success:
            return False, "rrt_no_path", 1e3 * (time.perf_counter() - started), float("nan")
        paths.append(result.samples)
    plan_ms = 1e3 * (time.perf_counter() - started)
    before = WorldState(totems, pick.cell, None)
    carrying = WorldState(others, None, pick)
    after = WorldState(placed, place, None)
    down_pick = np.linspace(q_above_pick, q_pick, 11)
    down_place = np.linspace(q_above_place, q_place, 11)
    judged = [(paths[0], before, frozenset()), (down_pick, before, planner.allow_grasp),
              (down_pick[::-1], carrying, SET_DOWN), (paths[1], carrying, frozenset()),
              (down_place, carrying, SET_DOWN), (down_place[::-1], after, planner.allow_grasp),
              (paths[2], after, frozenset())]
    smallest = float("inf")
    for path, world, allowed in judged:
        check = checker.check_path(_dense(path), world, allowed)
        if not check.collision_free:
            return False, "collision", plan_ms, check.first_contact.distance_m
        smallest = min(smallest, check.min_clearance.distance_m)
    return True, "", plan_ms, smallest


def run(sizes: list[int], tables: int, tasks: int, rrt_s: float, seed: int,
        methods: list[str]) -> dict[str, Any]:
    scene = load_scene(DEFAULT_SCENE)
    planner = Planner(scene)
    planner.warm_up()  # NLPs built outside the timing (pyroboplan's models are, too)
    checker = CollisionChecker(scene, CheckerOptions())
    cells = reachable(planner)
    report: dict[str, Any] = {"cells_reachable": len(cells), "tables": tables,
                              "tasks_per_table": tasks, "seed": seed, "sizes": {}}
    for size in sizes:
        per: dict[str, dict[str, Any]] = {m: {"ok": 0, "tasks": 0, "causes": {}, "plan_ms": [],
                                              "clearance_m": []} for m in methods}
        solved_by: dict[str, set[int]] = {m: set() for m in methods}
        index = 0
        for table in make_tasks(scene, cells, size, tables, tasks, seed + size):
            worlds = {m: {tid: cell for tid, cell in table["totems"]} for m in methods}
            for task in table["chain"]:
                for method in methods:
                    where = worlds[method]
                    totems = tuple(Totem(c, scene.totem_radius_m, scene.totem_height_m, tid)
                                   for tid, c in where.items())
                    pick = next(t for t in totems if t.id == task["totem"])
                    place = tuple(task["place"])
                    stats = per[method]
                    stats["tasks"] += 1
                    if place in where.values():  # an earlier failure left a totem there
                        stats["causes"]["place_occupied"] = stats["causes"].get(
                            "place_occupied", 0) + 1
                        continue
                    if method == "armplan":
                        started = time.perf_counter()
                        try:
                            result = planner.pick_and_place(scene.robot.q_home, pick.cell,
                                                            place, totems=totems)
                            ok, cause = True, ""
                            clearance = result.min_clearance_m
                        except ArmplanError as error:
                            ok, cause, clearance = False, error.code, float("nan")
                        plan_ms = 1e3 * (time.perf_counter() - started)
                    else:
                        ok, cause, plan_ms, clearance = run_rrt(
                            planner, checker, totems, pick, place, rrt_s, seed + index)
                    stats["plan_ms"].append(plan_ms)
                    if ok:
                        stats["ok"] += 1
                        stats["clearance_m"].append(clearance)
                        solved_by[method].add(index)
                        where[pick.id] = place
                    else:
                        stats["causes"][cause] = stats["causes"].get(cause, 0) + 1
                index += 1
        result = {}
        for method, stats in per.items():
            result[method] = {
                "tasks": stats["tasks"], "solved": stats["ok"],
                "success": stats["ok"] / max(1, stats["tasks"]),
                "failures": dict(sorted(stats["causes"].items())),
                "plan_ms": summary(stats["plan_ms"]),
                "min_clearance_m": min(stats["clearance_m"], default=None),
            }
        if "armplan" in solved_by and len(methods) > 1:
            others = set().union(*(solved_by[m] for m in methods if m != "armplan"))
            result["solved_by_others_not_armplan"] = len(others - solved_by["armplan"])
        report["sizes"][str(size)] = result
        print(f"[clutter] {size} totems: " + "; ".join(
            f"{m} {r['solved']}/{r['tasks']} median {r['plan_ms']['median']:.0f} ms"
            for m, r in result.items() if isinstance(r, dict)), flush=True)
    return report


def provenance() -> dict[str, Any]:
    """When, at which commit, on how loaded a machine."""
    return sections.provenance("bench/clutter.py")


def render(report: dict[str, Any]) -> str:
    """The doc's clutter section (between markers that bench/run_all.py keeps)."""
    lines = [
        "## Busy tables (bench/clutter.py)",
        "",
        sections.describe(report["provenance"], "python bench/clutter.py --doc "
                          "docs/benchmarks.md") + f" {report['tables']} seeded tables per size, "
        f"{report['tasks_per_table']} "
        f"chained pick → place tasks each (home → pick → place → home), totems on distinct "
        f"reachable cells ({report['cells_reachable']} in the lab scene); every method gets "
        "the same tasks in the same worlds and is judged by armplan's collision checker "
        "(5 mm clearance). armplan's NLPs are built before the timing; pyroboplan's "
        "RRT-Connect (with shortcutting, its model inflated by the clearance, no carried "
        "totem: pyroboplan has no attached bodies) plans the same three transfers between "
        "the IK branches nearest home, with straight joint lines down to and up from the "
        "grasp points. A task whose place an earlier failed task left occupied counts as "
        "`place_occupied`.",
        "",
        "| totems | method | solved | failures by cause | plan ms median / p95 | "
        "smallest distance over the checked pairs, self pairs included [mm] |",
        "|---|---|---|---|---|---|",
    ]
    for size, methods in report["sizes"].items():
        for method, r in methods.items():
            if not isinstance(r, dict):
                continue
            failures = ", ".join(f"{k} {v}" for k, v in r["failures"].items()) or "none"
            clearance = "—" if r["min_clearance_m"] is None else f"{1e3 * r['min_clearance_m']:.1f}"
            ms = r["plan_ms"]
            lines.append(f"| {size} | {method} | {r['solved']} of {r['tasks']} "
                         f"({100 * r['success']:.1f} %) | {failures} | "
                         f"{ms['median']:.0f} / {ms['p95']:.0f} | {clearance} |")
        if "solved_by_others_not_armplan" in methods:
            lines.append(f"| {size} | tasks another method solved and armplan did not | "
                         f"{methods['solved_by_others_not_armplan']} | | | |")
    return sections.section("clutter", lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 20])
    parser.add_argument("--tables", type=int, default=10)
    parser.add_argument("--tasks", type=int, default=10)
    parser.add_argument("--rrt-s", type=float, default=2.0)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--methods", nargs="+", default=["armplan", "rrt"])
    parser.add_argument("--json", default=None)
    parser.add_argument("--doc", default=None, help="write the section into this doc")
    parser.add_argument("--from-json", default=None, help="render an earlier run's JSON")
    args = parser.parse_args()
    if args.from_json:
        report = json.loads(Path(args.from_json).read_text())
    else:
        info = provenance()
        report = run(args.sizes, args.tables, args.tasks, args.rrt_s, args.seed, args.methods)
        report["provenance"] = info
    if args.doc:
        sections.write_section(Path(args.doc), "clutter", render(report))
    text = json.dumps(report, indent=1)
    if args.json:
        with open(args.json, "w") as stream:
            stream.write(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
