"""Benchmark: planning time per stage and motion duration against the lab
report's method (IK + quintic joint interpolation) at the same limits.

Not a test: ``python bench/bench_plan.py [--json F]``. Home -> every
reachable cell, and pick -> place pairs; median and p95 per stage.
The report's motion is timed as its quintic blend would have to be to stay
under the same velocity, acceleration and jerk limits
(``driver.moves.quintic_duration``).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from bench.stats import summary
from collision.checker import WorldState
from driver.moves import quintic_duration, quintic_path
from planner.ik import solve_ik
from planner.plan import Planner
from planner.workspace import Reach, cell_target
from scenes import DEFAULT_SCENE
from scenes.scene import load_scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", default=None)
    parser.add_argument("--pairs", type=int, default=12)
    args = parser.parse_args()
    scene = load_scene(DEFAULT_SCENE)
    robot = scene.robot
    planner = Planner(scene)
    planner.plan_to_cell(robot.q_home, (9, 9))  # build the NLP once, outside the timing
    cells = [c.cell for c in planner.reach.values() if c.status is not Reach.RED]
    stages: dict[str, list[float]] = {"ik": [], "optimize": [], "check": [], "parameterize": [],
                                      "total": []}
    ratio, collisions = [], 0
    for cell in cells:
        started = time.perf_counter()
        result = planner.plan_to_cell(robot.q_home, cell)
        stages["total"].append(1e3 * (time.perf_counter() - started))
        for key, value in result.timing_ms.items():
            stages[key].append(value)
        grasp = cell_target(scene, planner.reach, cell)  # a tilted cell's tilt too
        q_goal = solve_ik(robot, grasp.position_m, grasp.rotation(), q_ref=robot.q_home)[0].q
        quintic = quintic_path(robot.q_home, q_goal, 51)
        # The same world the planner has: a totem in the goal cell is the one
        # being grasped (the fingers may touch it).
        here = WorldState(scene.totems, cell if scene.totem_at(cell) else None, None)
        check = planner.checker.check_path(quintic, here, allowed=planner.allow_grasp)
        if not check.collision_free:
            collisions += 1
        report_s = quintic_duration(robot, robot.q_home, q_goal, margin=0.0)
        ratio.append(result.trajectory.duration_s / report_s)
    rng = np.random.default_rng(0)
    free = [c for c in cells if scene.totem_at(c) is None and c != (2, 2)]
    pair_ms = []
    for place in rng.choice(len(free), size=min(args.pairs, len(free)), replace=False):
        started = time.perf_counter()
        planner.pick_and_place(robot.q_home, (2, 2), free[int(place)])
        pair_ms.append(1e3 * (time.perf_counter() - started))
    report = {
        "cells": len(cells),
        "stage_ms": {k: summary(v) for k, v in stages.items()},
        "pick_place_ms": summary(pair_ms),
        "duration_ratio_planner_over_quintic": summary(ratio),
        "quintic_cells_in_collision": collisions,
    }
    print(f"home -> {len(cells)} reachable cells")
    for key, value in report["stage_ms"].items():
        median, p95 = value["median"], value["p95"]
        print(f"  {key:13s} median {median:7.1f} ms   p95 {p95:7.1f} ms")
    pairs = report["pick_place_ms"]
    print(f"pick (2,2) -> place, {len(pair_ms)} pairs: median {pairs['median']:.0f} ms, "
          f"p95 {pairs['p95']:.0f} ms")
    r = report["duration_ratio_planner_over_quintic"]
    print(f"motion duration planner / quintic at the same limits: median {r['median']:.2f}")
    print(f"quintic (report's method) paths in collision: {collisions} of {len(cells)}")
    if args.json:
        with open(args.json, "w") as stream:
            json.dump(report, stream, indent=1)


if __name__ == "__main__":
    main()
