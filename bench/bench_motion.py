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
  executed path, a lower bound for any timing of that path.

The report's method is not timed here: bench/report_replay.py replays its
listing on the emulated bus and executes both (the figures against it are
there).

The lab task's cycle time here is the trajectory plus three full gripper
holds (the gripper's actuation time at each event), alike for every
method: an upper bound of what the driver executes, whose opens end once
the gripper is open (``python -m bench.bench_executed`` measures that).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from bench.stats import summary
from planner.plan import Planner, PlannerOptions
from planner.timing import GeometricPath, TimingOptions, toppra_path
from planner.workspace import Reach
from scenes import DEFAULT_SCENE
from scenes.exceptions import ArmplanError
from scenes.model import Robot
from scenes.scene import load_scene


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
    per_cell, unplanned = [], {}
    for cell in cells:
        try:
            flows = flow.plan_to_cell(robot.q_home, cell).trajectory
            stops = stop.plan_to_cell(robot.q_home, cell).trajectory
        except ArmplanError as error:  # (2, 3), (3, 2): the fingers do not fit by the totem
            unplanned[f"{cell[0]},{cell[1]}"] = error.code
            continue
        per_cell.append({
            "cell": list(cell), "flow_s": flows.duration_s, "stop_s": stops.duration_s,
            "bound_s": bound_s(robot, flows)})
    lab = {}
    holds = 3 * robot.gripper.actuation_time_s  # the driver stands still at each gripper event
    for name, planner in (("flow", flow), ("stop", stop)):
        trajectory = planner.pick_and_place(robot.q_home, (2, 2), (9, 9)).trajectory
        assert len(trajectory.gripper) == 3
        lab[f"{name}_s"] = trajectory.duration_s + holds
    ratio = {k: np.array([c["flow_s"] / c[k] for c in per_cell]) for k in ("stop_s", "bound_s")}
    out = {
        "cells": len(per_cell),
        "unplanned": unplanned,
        "lab_task": {**lab, "flow_over_stop": lab["flow_s"] / lab["stop_s"]},
        "per_cell": {
            "flow_s": summary([c["flow_s"] for c in per_cell]),
            "flow_over_stop": summary(list(ratio["stop_s"])),
            "flow_over_bound": summary(list(ratio["bound_s"])),
        },
    }
    print(f"lab task: flow {lab['flow_s']:.2f} s, stop {lab['stop_s']:.2f} s "
          f"({out['lab_task']['flow_over_stop']:.3f})")
    for key in ("flow_over_stop", "flow_over_bound"):
        s = out["per_cell"][key]
        print(f"home -> grasp, {len(per_cell)} cells, {key}: median {s['median']:.3f}, "
              f"p95 {s['p95']:.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
