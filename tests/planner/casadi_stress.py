"""Stress programs for CasADi's thread rules, run as child processes by
``test_symbolic_threads.py`` (a heap corruption kills the process, so the
test reads the child's exit status).

``python -m tests.planner.casadi_stress builds``: four threads at once build
the optimizer's NLPs while two others build the symbolic FK over and over;
the way ``armplan serve``'s workers warm up and first requests of new shapes
arrive. ``... solves``: two threads solve on one shared optimizer, checked
against the same solves run serially.
"""

from __future__ import annotations

import sys
import threading

import numpy as np

from planner.optimize import GoalKind, ProblemShape, TrajectoryOptimizer
from planner.symbolic import fk_casadi
from scenes import DEFAULT_SCENE
from scenes.scene import load_scene

SHAPES = [
    ProblemShape(1, False, GoalKind.DOWN),
    ProblemShape(0, True, GoalKind.DOWN, 0.015, 0.065),
    ProblemShape(1, False, GoalKind.JOINTS),
    ProblemShape(2, True, GoalKind.JOINTS, 0.015, 0.065),
]


def builds() -> None:
    scene = load_scene(DEFAULT_SCENE)
    robot = scene.robot
    done = threading.Event()

    def build(shape: ProblemShape) -> None:
        TrajectoryOptimizer(robot, scene.table_z_m).bodies(shape)

    def churn() -> None:
        while not done.is_set():
            fk_casadi(robot)(robot.q_home)

    churners = [threading.Thread(target=churn) for _ in range(2)]
    builders = [threading.Thread(target=build, args=(shape,)) for shape in SHAPES]
    for thread in churners + builders:
        thread.start()
    for thread in builders:
        thread.join()
    done.set()
    for thread in churners:
        thread.join()


def solves() -> None:
    scene = load_scene(DEFAULT_SCENE)
    robot = scene.robot
    shape = ProblemShape(0, False, GoalKind.JOINTS)
    optimizer = TrajectoryOptimizer(robot, scene.table_z_m)
    margins = np.full((len(optimizer.bodies(shape)), 1), scene.clearance_m)
    rng = np.random.default_rng(3)
    q_home = robot.q_home
    goals = [q_home + rng.uniform(-0.4, 0.4, robot.dof) for _ in range(12)]
    knots = optimizer.options.knots

    def solve(goal: np.ndarray) -> np.ndarray:
        seed = np.linspace(q_home, goal, knots + 1)
        return optimizer.solve(shape, q_home, goal, seed, np.zeros((0, 4)), margins).q

    serial = [solve(goal) for goal in goals]
    mismatches: list[int] = []

    def run(order: list[int]) -> None:
        for _ in range(3):
            for i in order:
                if not np.array_equal(solve(goals[i]), serial[i]):
                    mismatches.append(i)

    threads = [threading.Thread(target=run, args=(list(range(12)),)),
               threading.Thread(target=run, args=(list(range(12))[::-1],))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    if mismatches:
        sys.exit(f"{len(mismatches)} concurrent solves differ from the serial ones")


if __name__ == "__main__":
    {"builds": builds, "solves": solves}[sys.argv[1]]()
    print("ok")
