"""Stress programs for CasADi's thread rules, run as child processes by
``test_symbolic_threads.py`` (a heap corruption kills the process, so the
test reads the child's exit status).

``python -m tests.planner.casadi_stress builds``: four threads at once build
the optimizer's NLPs (as ``armplan serve``'s workers warm up, or meet a new
problem shape on a first request) while two other threads keep building
CasADi expressions full of constants, each inside ``CASADI_LOCK`` as the
rule of :mod:`planner.symbolic` asks of every CasADi user. Constant folding
in two threads at once is the race that corrupts the heap (CasADi's SX
constant nodes are shared, counted without atomics, and cached in global
maps: two unlocked threads doing ``sumsqr(x * 0 + 0.5)`` crash in under a
second). Through the optimizer's builds alone the overlap is rare (measured
on the old code: 1 crash in 77 runs of such stresses, 3 in 20 service
starts), which is why ``test_symbolic_threads`` also checks the exclusion
itself. ``... solves``: two threads solve on one shared optimizer, checked
against the same solves run serially (5 of 5 runs crashed before the fix).
"""

from __future__ import annotations

import sys
import threading

import casadi as ca
import numpy as np

from planner.optimize import GoalKind, ProblemShape, TrajectoryOptimizer
from planner.symbolic import CASADI_LOCK, fk_casadi
from scenes import DEFAULT_SCENE
from scenes.scene import load_scene

SHAPES = [
    ProblemShape(False, GoalKind.DOWN),
    ProblemShape(True, GoalKind.DOWN, 0.015, 0.065),
    ProblemShape(False, GoalKind.JOINTS),
    ProblemShape(True, GoalKind.JOINTS, 0.015, 0.065),
]


def builds() -> None:
    scene = load_scene(DEFAULT_SCENE)
    robot = scene.robot
    done = threading.Event()

    def build(shape: ProblemShape) -> None:
        TrajectoryOptimizer(robot, scene.table_z_m).bodies(shape)

    def churn() -> None:
        while not done.is_set():
            with CASADI_LOCK:
                x = ca.SX.sym("x", 40)
                ca.sumsqr(x * 0 + 0.5)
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
    shape = ProblemShape(False, GoalKind.JOINTS)
    optimizer = TrajectoryOptimizer(robot, scene.table_z_m)
    obstacles = optimizer.empty_obstacles(shape, scene.clearance_m)
    rng = np.random.default_rng(3)
    q_home = robot.q_home
    goals = [q_home + rng.uniform(-0.4, 0.4, robot.dof) for _ in range(12)]
    knots = optimizer.options.knots

    def solve(goal: np.ndarray) -> np.ndarray:
        seed = np.linspace(q_home, goal, knots + 1)
        return optimizer.solve(shape, q_home, goal, seed, obstacles).q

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
