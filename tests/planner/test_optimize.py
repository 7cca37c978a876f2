"""The transfer NLP: built once per shape, reused; limits, steps, goals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.ik import solve_ik
from planner.optimize import (
    SEED_AT_KNOTS,
    GoalKind,
    Obstacles,
    OptimizerOptions,
    ProblemShape,
    TrajectoryOptimizer,
)
from scenes.kinematics import fk


@pytest.fixture(scope="module")
def optimizer(scene):
    return TrajectoryOptimizer(scene.robot, scene.table_z_m)


def _obstacles(optimizer, shape, totems_xyrh, margin):
    """Every sphere's first slots hold the given totems (at most the slot count)."""
    empty = optimizer.empty_obstacles(shape, margin)
    xyrh = empty.slots_xyrh.copy()
    xyrh[:, :, : len(totems_xyrh)] = totems_xyrh
    return Obstacles(xyrh, empty.slot_margin_m, empty.table_margin_m)


def _totems(scene):
    return np.array(
        [[*scene.cell_center(t.cell)[:2], t.radius_m, t.height_m] for t in scene.totems]
    )


@pytest.mark.parametrize("cell", [(9, 9), (1, 5), (1, 1), (5, 9)])
def test_down_goal_reached_within_limits(scene, optimizer, cell):
    robot = scene.robot
    shape = ProblemShape(False, GoalKind.DOWN)
    above = scene.grasp_position(cell) + [0.0, 0.0, scene.approach_m]
    branch = solve_ik(robot, above)[0]
    pitch = 2 * math.pi * round(float(branch.q[1:4].sum()) / (2 * math.pi))
    knots = optimizer.options.knots
    solution = optimizer.solve(
        shape, robot.q_home, np.r_[above, pitch], np.linspace(robot.q_home, branch.q, knots + 1),
        _obstacles(optimizer, shape, _totems(scene), scene.clearance_m),
    )
    assert solution.success, solution.status
    q = solution.q
    assert np.allclose(q[0], robot.q_home, atol=1e-9)
    assert np.all(q >= robot.lower - 1e-7) and np.all(q <= robot.upper + 1e-7)
    assert np.abs(np.diff(q, axis=0)).max() <= optimizer.options.max_step_rad + 1e-7
    tip = fk(robot, q[-1])
    assert np.linalg.norm(tip[:3, 3] - above) < 2e-5
    assert tip[2, 2] == pytest.approx(-1.0, abs=1e-9)  # pointing straight down
    assert solution.min_model_distance_m >= -1e-6


def test_built_once_and_reused(scene):
    optimizer = TrajectoryOptimizer(scene.robot, scene.table_z_m)
    shape = ProblemShape(False, GoalKind.JOINTS)
    robot = scene.robot
    obstacles = _obstacles(optimizer, shape, _totems(scene), scene.clearance_m)
    goals = [np.array([0.5, 1.2, -0.6, 0.4, 0.2]), np.array([-0.8, 0.9, -0.2, 0.9, -0.4])]
    for goal in goals:
        seed = np.linspace(robot.q_home, goal, optimizer.options.knots + 1)
        solution = optimizer.solve(shape, robot.q_home, goal, seed, obstacles)
        assert solution.success
        assert np.allclose(solution.q[-1], goal, atol=1e-7)
    assert optimizer.builds == 1


def test_margin_parameter_pushes_the_path_away(scene):
    # A totem in the straight line's way: raising its margin raises clearance.
    robot = scene.robot
    optimizer = TrajectoryOptimizer(robot, scene.table_z_m)
    shape = ProblemShape(False, GoalKind.JOINTS)
    start = solve_ik(robot, scene.grasp_position((9, 3)) + [0, 0, 0.01])[0].q
    goal = solve_ik(robot, scene.grasp_position((9, 7)) + [0, 0, 0.01])[0].q
    totem = np.array([[*scene.cell_center((9, 5))[:2], 0.015, 0.065]])
    seed = np.linspace(start, goal, optimizer.options.knots + 1)
    clearances = []
    for margin in (0.005, 0.03):
        solution = optimizer.solve(shape, start, goal, seed,
                                   _obstacles(optimizer, shape, totem, margin))
        assert solution.success, solution.status
        clearances.append(solution.min_model_distance_m + margin)
        assert solution.min_model_distance_m >= -1e-6
    assert clearances[1] >= 0.03 - 1e-6


def test_spheres_without_a_table_row_never_come_near_the_table(scene):
    """The table prune's certificate against 20,000 random configurations."""
    from planner.optimize import TABLE_PRUNE_M, _can_reach_table, sphere_positions

    optimizer = TrajectoryOptimizer(scene.robot, scene.table_z_m)
    spheres = optimizer.spheres(ProblemShape(True, GoalKind.DOWN, 0.015, 0.065))
    near = np.array(_can_reach_table(scene.robot, spheres, scene.table_z_m))
    moving = np.array([s.frame > 0 for s in spheres])
    assert (moving & ~near).sum() >= 8  # the upper arm's spheres have none
    rng = np.random.default_rng(5)
    q = rng.uniform(scene.robot.lower, scene.robot.upper, size=(20_000, scene.robot.dof))
    lowest = sphere_positions(scene.robot, q, spheres)[:, :, 2].min(axis=0)
    radius = np.array([s.radius_m for s in spheres])
    gap = lowest - radius - scene.table_z_m
    assert np.all(gap[moving & ~near] >= TABLE_PRUNE_M)


def _down_problem(scene, optimizer, cell):
    robot = scene.robot
    above = scene.grasp_position(cell) + [0.0, 0.0, scene.approach_m]
    branch = solve_ik(robot, above)[0]
    pitch = 2 * math.pi * round(float(branch.q[1:4].sum()) / (2 * math.pi))
    seed = np.linspace(robot.q_home, branch.q, optimizer.options.knots + 1)
    return np.r_[above, pitch], seed


def _cost(optimizer, knots):
    """The NLP's objective at ``knots``: path length plus smoothness."""
    options = optimizer.options
    return (options.weight_length * np.sum(np.diff(knots, axis=0) ** 2)
            + options.weight_smooth * np.sum(np.diff(knots, 2, axis=0) ** 2))


@pytest.fixture(scope="module")
def ipopt_only(scene):
    return TrajectoryOptimizer(scene.robot, scene.table_z_m,
                               OptimizerOptions(certify_seed=False, tol=1e-6))


@pytest.mark.parametrize("cell", [(9, 9), (1, 5), (5, 9)])
def test_a_certified_seed_is_the_optimum_ipopt_finds(scene, optimizer, ipopt_only, cell):
    # A free move: the straight joint line to the IK branch. The certificate
    # answers without iterating, and IPOPT from the same seed, solved to 1e-6
    # (at the planner's 1e-3 the LOQO oracle stops up to 17 mrad short on
    # this flat optimum), ends there too.
    shape = ProblemShape(False, GoalKind.DOWN)
    goal, seed = _down_problem(scene, optimizer, cell)
    obstacles = _obstacles(optimizer, shape, _totems(scene), scene.clearance_m)
    certified = optimizer.solve(shape, scene.robot.q_home, goal, seed, obstacles)
    assert certified.status == "Seed_Is_Optimal" and certified.iterations == 0
    assert certified.success and certified.min_model_distance_m > 0.0
    solved = ipopt_only.solve(shape, scene.robot.q_home, goal, seed, obstacles)
    assert solved.success and solved.iterations > 0
    assert np.abs(solved.q - certified.q).max() < 1e-3
    assert certified.cost == pytest.approx(solved.cost, rel=1e-3)


def test_a_seed_short_of_the_sweep_bound_alone_is_answered_at_the_knots(scene, optimizer):
    # Home to above the lab totem's cell: the open fingers' margin to the
    # totem holds at every knot, but between the last two knots the sweep
    # bound asks 0.9 mm more. The seed is the optimum of the margins at the
    # knots, and answered so (the planner's checker then judges the motion
    # between them); with ``certify`` False IPOPT bends it for the bound.
    shape = ProblemShape(False, GoalKind.DOWN)
    goal, seed = _down_problem(scene, optimizer, (2, 2))
    obstacles = _obstacles(optimizer, shape, _totems(scene), scene.clearance_m)
    at_knots = optimizer.solve(shape, scene.robot.q_home, goal, seed, obstacles)
    assert at_knots.status == SEED_AT_KNOTS and not at_knots.swept
    assert at_knots.iterations == 0 and np.array_equal(at_knots.q, seed)
    solved = optimizer.solve(shape, scene.robot.q_home, goal, seed, obstacles, certify=False)
    assert solved.success and solved.swept and solved.iterations > 0
    assert solved.cost >= at_knots.cost * (1.0 - 1e-3)
    assert np.abs(solved.q - seed).max() > 1e-4
    # Without the sweep bound, IPOPT from the seed stays at the seed.
    knots_only = Obstacles(obstacles.slots_xyrh, obstacles.slot_margin_m,
                           obstacles.table_margin_m, sweep_scale=0.0)
    free = optimizer.solve(shape, scene.robot.q_home, goal, seed, knots_only, certify=False)
    assert free.success and not free.swept
    assert np.abs(free.q - seed).max() < 1e-2
    # ... and the certificate there says so too: at the knots only.
    certified = optimizer.solve(shape, scene.robot.q_home, goal, seed, knots_only)
    assert certified.iterations == 0 and not certified.swept


def test_the_certificate_refuses_a_seed_that_is_not_optimal(scene, optimizer):
    # The same end points, the knots bunched towards the start: feasible,
    # but the cost is not stationary, so IPOPT runs and lowers it to the
    # optimum (to its 1e-3 tolerance: within 0.5 % of the cost).
    robot = scene.robot
    shape = ProblemShape(False, GoalKind.JOINTS)
    q_goal = solve_ik(robot, scene.grasp_position((9, 9)) + [0.0, 0.0, scene.approach_m])[0].q
    s = np.linspace(0.0, 1.0, optimizer.options.knots + 1) ** 1.5
    seed = robot.q_home + s[:, None] * (q_goal - robot.q_home)
    obstacles = _obstacles(optimizer, shape, _totems(scene), scene.clearance_m)
    solution = optimizer.solve(shape, robot.q_home, q_goal, seed, obstacles)
    assert solution.status != "Seed_Is_Optimal" and solution.iterations > 0
    assert solution.success
    straight = optimizer.solve(shape, robot.q_home, q_goal,
                               np.linspace(robot.q_home, q_goal, len(seed)), obstacles)
    assert straight.status == "Seed_Is_Optimal"
    assert solution.cost == pytest.approx(straight.cost, rel=5e-3)
    assert straight.cost == pytest.approx(_cost(optimizer, straight.q), rel=1e-9)
    assert solution.cost < 0.9 * _cost(optimizer, seed)


def test_the_certificate_refuses_a_seed_through_a_totem(scene, optimizer):
    # A column stands on the straight line's path: the seed is infeasible.
    robot = scene.robot
    shape = ProblemShape(False, GoalKind.DOWN)
    goal, seed = _down_problem(scene, optimizer, (9, 9))
    middle = fk(robot, seed[len(seed) // 2])[:3, 3]
    totem = np.array([[middle[0], middle[1], scene.totem_radius_m, 0.5]])
    certified_before = optimizer.certified
    solution = optimizer.solve(shape, robot.q_home, goal, seed,
                               _obstacles(optimizer, shape, totem, scene.clearance_m))
    assert optimizer.certified == certified_before
    assert solution.status != "Seed_Is_Optimal"
