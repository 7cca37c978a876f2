"""Benchmark: closed-form IK, microseconds per target, batched.

Not a test: run ``python bench/bench_ik.py [--json F]``. Reports the median
of repeated runs for the 81 cells of the lab scene and for 100,000 random
targets (pointing down with a free yaw, and with a given rotation).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from planner.ik import solve_ik_batch
from scenes import DEFAULT_SCENE
from scenes.kinematics import fk, tool_down_rotation
from scenes.scene import load_scene


def _median_us_per_target(run, count: int, repeats: int) -> float:
    run()  # warm-up
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        samples.append((time.perf_counter() - start) / count * 1e6)
    return statistics.median(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", default=None)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    scene = load_scene(DEFAULT_SCENE)
    robot = scene.robot
    rng = np.random.default_rng(0)
    cells = np.array([scene.grasp_position(c) for c in scene.cells])
    down = rng.uniform([-0.25, -0.25, 0.0], [0.25, 0.25, 0.2], size=(100_000, 3))
    q = rng.uniform(robot.lower, robot.upper, size=(100_000, robot.dof))
    poses = fk(robot, q)
    yaw_rotations = tool_down_rotation(rng.uniform(-np.pi, np.pi, 100_000))
    results = {
        "cells_81_free_yaw": _median_us_per_target(
            lambda: solve_ik_batch(robot, cells), 81, args.repeats * 20
        ),
        "random_100k_free_yaw": _median_us_per_target(
            lambda: solve_ik_batch(robot, down), 100_000, args.repeats
        ),
        "random_100k_down_with_yaw": _median_us_per_target(
            lambda: solve_ik_batch(robot, down, yaw_rotations), 100_000, args.repeats
        ),
        "random_100k_full_pose": _median_us_per_target(
            lambda: solve_ik_batch(robot, poses[:, :3, 3], poses[:, :3, :3]),
            100_000,
            args.repeats,
        ),
    }
    print(f"{'IK batch':34s} {'µs/target':>10s}")
    for name, value in results.items():
        print(f"{name:34s} {value:10.3f}")
    if args.json:
        with open(args.json, "w") as stream:
            json.dump({"unit": "us_per_target", "median": results}, stream, indent=1)


if __name__ == "__main__":
    main()
