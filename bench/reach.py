"""Benchmark: how much of the table each method reaches.

Not a test: ``python bench/reach.py [--json F] [--doc docs/benchmarks.md]``.
On the lab scene, for each of the 80 cells around the robot:

- **the report's method** as bench/report_replay.py replays its listing:
  the tool tip at the report's 6.5 cm (5.2 cm in its left region), its
  IK branch; "IK" counts the cells where that branch is within the joint
  limits, "valid" those whose commanded route (A.5's tick ramps from home
  through its checkpoints) also passes its own checkMotLim and armplan's
  collision checker;
- **armplan, straight down**: a plan from home (``plan_to_cell``) with the
  scene's tilt limit at 0 (green and yellow cells);
- **armplan, tilted**: the same with the scene's limit (25°).

And the IK map's classes for tilt limits from 0 to the scene's.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import sections
from bench.report_replay import (
    from_traj_to_man,
    home_present,
    one_traj2,
    refused_by_check_mot_lim,
    report_ik,
)
from collision.checker import WorldState
from planner.plan import Planner
from planner.workspace import Reach, ik_map
from scenes import DEFAULT_SCENE
from scenes.exceptions import ArmplanError
from scenes.scene import Scene, load_scene

LIMITS_DEG = (0.0, 10.0, 15.0, 20.0, 25.0)


def _report_method(planner: Planner, scene: Scene) -> dict[str, int]:
    robot = scene.robot
    home = home_present(robot)
    ik, valid = 0, 0
    for cell in scene.cells:
        if cell == scene.robot_cell:
            continue
        try:
            q_goal = report_ik(robot, cell)
        except ArmplanError:
            continue
        if not np.all((robot.lower - 1e-9 <= q_goal) & (q_goal <= robot.upper + 1e-9)):
            continue
        ik += 1
        if refused_by_check_mot_lim(robot, cell) is not None:
            continue
        route = robot.from_ticks(from_traj_to_man(one_traj2(robot, cell), home))
        world = WorldState(scene.totems, cell if scene.totem_at(cell) else None, None)
        valid += planner.checker.check_path(np.clip(route, robot.lower, robot.upper), world,
                                            allowed=planner.allow_grasp).collision_free
    return {"ik": ik, "valid": valid}


def _planned(scene: Scene) -> dict[str, Any]:
    planner = Planner(scene)
    planner.warm_up()
    by_class: dict[str, list[int]] = {r.value: [0, 0] for r in Reach}
    failures: dict[str, int] = {}
    for cell, reach in sorted(planner.reach.items()):
        if cell == scene.robot_cell:
            continue
        by_class[reach.status.value][0] += 1
        try:
            planner.plan_to_cell(scene.robot.q_home, cell)
        except ArmplanError as error:
            failures[error.code] = failures.get(error.code, 0) + 1
            continue
        by_class[reach.status.value][1] += 1
    return {"planned": sum(n for _, n in by_class.values()),
            "by_class": {k: {"cells": c, "planned": n} for k, (c, n) in by_class.items()},
            "failures": dict(sorted(failures.items()))}


def run() -> dict[str, Any]:
    scene = load_scene(DEFAULT_SCENE)
    classes = {}
    for degrees in LIMITS_DEG:
        cells = ik_map(replace(scene, max_tilt_rad=math.radians(degrees)))
        classes[f"{degrees:g}"] = {r.value: sum(c.status is r for c in cells) for r in Reach}
    straight = replace(scene, max_tilt_rad=0.0)
    return {
        "provenance": sections.provenance("bench/reach.py"),
        "scene": scene.name, "cells": len(scene.cells) - 1,
        "max_tilt_deg": math.degrees(scene.max_tilt_rad),
        "classes_by_tilt_limit_deg": classes,
        "report_method": _report_method(Planner(straight), scene),
        "armplan_straight_down": _planned(straight),
        "armplan_tilted": _planned(scene),
    }


def render(report: dict[str, Any]) -> str:
    """The doc's reach section."""
    straight, tilted = report["armplan_straight_down"], report["armplan_tilted"]
    method = report["report_method"]
    lines = [
        "## Reach (bench/reach.py)",
        "",
        sections.describe(report["provenance"], "python bench/reach.py --doc docs/benchmarks.md")
        + f" The {report['cells']} cells around the robot on the {report['scene']} table: a "
        "cell counts for armplan when a plan from home to its grasp succeeds (verified by the "
        "collision checker); for the report's method (as bench/report_replay.py replays its "
        "listing) when its IK branch at its own grasp height (6.5 cm, 5.2 cm in its left "
        "region) is within the joint limits (IK), and when its commanded route from home "
        "through its checkpoints also passes its checkMotLim and the checker (valid).",
        "",
        "| method | cells reached | of which tilted |",
        "|---|---|---|",
        f"| the report's method, IK | {method['ik']} | — |",
        f"| the report's method, valid route | {method['valid']} | — |",
        f"| armplan, straight down (tilt limit 0) | {straight['planned']} | 0 |",
        f"| armplan, tilted (limit {report['max_tilt_deg']:.0f}°) | {tilted['planned']} | "
        f"{tilted['by_class']['tilted']['planned']} |",
        "",
        "The IK map's classes by the scene's tilt limit (`grasp.max_tilt_rad`):",
        "",
        "| tilt limit | green | yellow | tilted | red |",
        "|---|---|---|---|---|",
    ]
    for degrees, counts in report["classes_by_tilt_limit_deg"].items():
        lines.append(f"| {degrees}° | {counts['green']} | {counts['yellow']} | "
                     f"{counts['tilted']} | {counts['red']} |")
    return sections.section("reach", lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", default=None)
    parser.add_argument("--doc", default=None, help="write the section into this doc")
    args = parser.parse_args()
    report = run()
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    if args.doc:
        sections.write_section(Path(args.doc), "reach", render(report))
    print(render(report))


if __name__ == "__main__":
    main()
