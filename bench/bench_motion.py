"""Benchmark: how long the motions take, at the same joint limits.

Not a test: ``python -m bench.bench_motion [--json F]``. One run, on the lab
scene, for every reachable cell (home -> grasp) and for the lab task
(home -> pick (2, 2) -> place (9, 9) -> home):

- **flow**: the planner as shipped (it stops only where the gripper acts,
  where flowing is faster);
- **stop**: the same planner stopping above every cell
  (``PlannerOptions(flow=False)``: every part rest to rest);
- **bound**: the time-optimal timing (TOPP-RA, velocity and acceleration
  limits, no jerk limit: bang-bang in the path speed) along the flow's own
  executed path, a lower bound for any timing of that path;
- **report**: the lab report's method as the report describes it: home ->
  a checkpoint qc (the final configuration with the wrist pitch q4 = pi) ->
  the final configuration, each a 51-step quintic (``jtraj``) from rest to
  rest, timed as the shortest quintic within the same velocity,
  acceleration and jerk limits, judged by armplan's collision checker and
  the joint limits. Its left-region routine (i in {1, 2}, j in 3..7: home
  -> ql -> qc -> final, grasp lowered to 5.2 cm) cannot be reproduced: the
  report never defines ql. Those cells are timed with the qc route at the
  report's lowered grasp and flagged.

The lab task's cycle time here is the trajectory plus three full gripper
holds (the gripper's actuation time at each event), alike for every
method: an upper bound of what the driver executes, whose opens end once
the gripper is open (``python -m bench.bench_executed`` measures that).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from bench.stats import summary
from collision.checker import WorldState
from driver.moves import quintic_duration, quintic_path
from planner.ik import solve_ik
from planner.plan import Planner, PlannerOptions
from planner.timing import GeometricPath, TimingOptions, toppra_path
from planner.workspace import Reach
from scenes import DEFAULT_SCENE
from scenes.model import Robot
from scenes.scene import Scene, load_scene

LEFT_REGION = {(i, j) for i in (1, 2) for j in range(3, 8)}
LEFT_GRASP_HEIGHT_M = 0.052
"""The report's lowered grasp in its left region [m above the table]."""


def _checkpoint(q: np.ndarray) -> np.ndarray:
    qc = np.array(q, dtype=float)
    qc[3] = math.pi  # the report's checkpoint: the final configuration, q4 = pi
    return qc


def _within(robot: Robot, q: np.ndarray) -> bool:
    return bool(np.all(q >= robot.lower - 1e-9) and np.all(q <= robot.upper + 1e-9))


def report_visit(planner: Planner, scene: Scene, q_from: np.ndarray, q_goal: np.ndarray,
                 world: WorldState, allowed: frozenset) -> dict[str, Any]:
    """The report's route q_from -> qc -> q_goal: its duration at our limits,
    and whether our checker and the joint limits accept it."""
    robot = scene.robot
    qc = _checkpoint(q_goal)
    legs = [(q_from, qc), (qc, q_goal)]
    duration = sum(quintic_duration(robot, a, b, margin=0.0) for a, b in legs)
    path = np.vstack([quintic_path(a, b) for a, b in legs])
    check = planner.checker.check_path(path, world, allowed=allowed)
    problems = []
    if not _within(robot, qc):
        problems.append("checkpoint beyond the joint limits")
    if not check.collision_free:
        contact = check.first_contact
        problems.append(f"collision {contact.link}-{contact.obj} "
                        f"{1e3 * contact.distance_m:.1f} mm")
    return {"duration_s": duration, "problems": problems}


def bound_s(robot: Robot, trajectory) -> float:  # type: ignore[no-untyped-def]
    """TOPP-RA's time-optimal duration along the trajectory's own path (its
    moving stretches; the gripper holds are not motion)."""
    moving = np.linalg.norm(trajectory.qd, axis=1) > 1e-9
    edges = np.flatnonzero(np.diff(np.concatenate([[0], moving.astype(int), [0]])))
    total = 0.0
    options = TimingOptions(jerk_limited=False, limit_scale=1.0)
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        points = trajectory.q[max(start - 1, 0): stop + 1]
        path = GeometricPath(points)
        if not path.is_point:
            total += toppra_path(robot, path, "bound", options).duration_s
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    scene = load_scene(DEFAULT_SCENE)
    robot = scene.robot
    flow, stop = Planner(scene), Planner(scene, PlannerOptions(flow=False))
    flow.warm_up()
    stop.warm_up()
    cells = [c.cell for c in flow.reach.values() if c.status is not Reach.RED]
    per_cell = []
    for cell in cells:
        world = WorldState(scene.totems, cell if scene.totem_at(cell) else None, None)
        flows = flow.plan_to_cell(robot.q_home, cell).trajectory
        stops = stop.plan_to_cell(robot.q_home, cell).trajectory
        left = cell in LEFT_REGION
        grasp = flow.grasp_point(cell)
        if left:
            grasp = grasp + [0.0, 0.0, LEFT_GRASP_HEIGHT_M - scene.grasp_height_m]
        try:
            q_goal = solve_ik(robot, grasp, q_ref=robot.q_home)[0].q
            report = report_visit(flow, scene, robot.q_home, q_goal, world, flow.allow_grasp)
        except Exception as error:  # the report's own IK fails there
            report = {"duration_s": math.nan, "problems": [f"{type(error).__name__}: {error}"]}
        if left:
            report["problems"].insert(0, "left region: ql undefined, qc route used")
        per_cell.append({
            "cell": list(cell), "flow_s": flows.duration_s, "stop_s": stops.duration_s,
            "bound_s": bound_s(robot, flows), "report_s": report["duration_s"],
            "report_problems": report["problems"]})
    lab = {}
    holds = 3 * robot.gripper.actuation_time_s  # the driver stands still at each gripper event
    for name, planner in (("flow", flow), ("stop", stop)):
        trajectory = planner.pick_and_place(robot.q_home, (2, 2), (9, 9)).trajectory
        assert len(trajectory.gripper) == 3
        lab[f"{name}_s"] = trajectory.duration_s + holds
    pick = solve_ik(robot, flow.grasp_point((2, 2)), q_ref=robot.q_home)[0].q
    place = solve_ik(robot, flow.grasp_point((9, 9)), q_ref=pick)[0].q
    lab["report_s"] = holds + sum(
        quintic_duration(robot, a, b, margin=0.0)
        for a, b in ((robot.q_home, _checkpoint(pick)), (_checkpoint(pick), pick),
                     (pick, _checkpoint(place)), (_checkpoint(place), place),
                     (place, _checkpoint(place)), (_checkpoint(place), robot.q_home)))
    ratio = {k: np.array([c["flow_s"] / c[k] for c in per_cell]) for k in ("stop_s", "bound_s",
                                                                            "report_s")}
    out = {
        "cells": len(per_cell),
        "lab_task": {**lab, "flow_over_stop": lab["flow_s"] / lab["stop_s"],
                     "flow_over_report": lab["flow_s"] / lab["report_s"]},
        "per_cell": {
            "flow_s": summary([c["flow_s"] for c in per_cell]),
            "flow_over_stop": summary(list(ratio["stop_s"])),
            "flow_over_bound": summary(list(ratio["bound_s"])),
            "flow_over_report": summary([r for r in ratio["report_s"] if np.isfinite(r)]),
            "report_with_problems": [
                {"cell": c["cell"], "problems": c["report_problems"]}
                for c in per_cell if c["report_problems"]],
        },
    }
    print(f"lab task: flow {lab['flow_s']:.2f} s, stop {lab['stop_s']:.2f} s "
          f"({out['lab_task']['flow_over_stop']:.3f}), report {lab['report_s']:.2f} s "
          f"({out['lab_task']['flow_over_report']:.3f})")
    for key in ("flow_over_stop", "flow_over_bound", "flow_over_report"):
        s = out["per_cell"][key]
        print(f"home -> grasp, {len(per_cell)} cells, {key}: median {s['median']:.3f}, "
              f"p95 {s['p95']:.3f}")
    print(f"report's method: {len(out['per_cell']['report_with_problems'])} cells with problems")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
