"""The planner end to end: every reachable cell, a regression scene against
the lab report's method, pick-and-place, and failures that come fast."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from collision.checker import WorldState
from driver.moves import quintic_path
from planner.exceptions import (
    BeyondJointLimits,
    FingersDoNotFit,
    GoalInCollision,
    OutOfReach,
    StartInCollision,
)
from planner.ik import solve_ik
from planner.plan import Planner, PlannerOptions
from planner.timing import GeometricPath
from planner.workspace import Reach
from scenes.exceptions import CellOutOfGrid, InvalidInput
from scenes.kinematics import fk
from scenes.scene import Totem, load_scene

DATA = Path(__file__).parents[1] / "data"


@pytest.fixture(scope="module")
def planner(scene):
    return Planner(scene)


def _reachable(planner):
    return [c.cell for c in planner.reach.values() if c.status is not Reach.RED]


def _resampled(trajectory, rate_hz=1000.0):
    """Linear resampling of positions at 1 kHz (velocities from the plan's
    own samples are checked separately)."""
    t = np.arange(0.0, trajectory.duration_s, 1.0 / rate_hz)
    return np.stack([np.interp(t, trajectory.t, trajectory.q[:, j])
                     for j in range(trajectory.dof)], axis=1)


def test_every_reachable_cell_from_home(scene, planner):
    robot = scene.robot
    cells = _reachable(planner)
    assert len(cells) == 60  # 36 green, 24 tilted
    for cell in cells:
        if cell in ((2, 3), (3, 2)):  # beside the lab's totem: no room for tilted fingers
            with pytest.raises(FingersDoNotFit):
                planner.plan_to_cell(robot.q_home, cell)
            continue
        result = planner.plan_to_cell(robot.q_home, cell)
        trajectory = result.trajectory
        tip = fk(robot, trajectory.q[-1])
        target = planner.grasp_point(cell)
        assert np.linalg.norm(tip[:3, 3] - target) < 0.5e-3, cell
        tilt = planner.reach[cell].tilt_rad if planner.reach[cell].status is Reach.TILTED else 0.0
        assert result.grasps[-1]["tilt_rad"] == tilt
        axis_error = math.degrees(abs(math.acos(min(1.0, -tip[2, 2])) - abs(tilt)))
        assert axis_error < 0.5, cell
        # Limits measured on the 1 kHz resampling of every timed piece.
        assert result.limits["position"] <= 1.0 + 1e-9, cell
        assert result.limits["velocity"] <= 1.0, cell
        assert result.limits["acceleration"] <= 1.0, cell
        assert np.all(np.abs(trajectory.qd) <= robot.velocity + 1e-9)
        # FCL clearance, checked again on the executed samples.
        world = WorldState(scene.totems, cell if scene.totem_at(cell) else None, None)
        dense = _resampled(trajectory, 200.0)
        check = planner.checker.check_path(dense, world, allowed=planner.allow_grasp)
        assert check.collision_free, (cell, check.first_contact)
        assert trajectory.min_clearance_m >= scene.clearance_m
    # One NLP per problem shape, reused for every cell: the free roll, and a
    # pinned roll where the open fingers must miss the totem in (2, 2).
    assert planner.optimizer.builds + planner.optimizer.loads == 2


def test_regression_scene_quintic_hits_planner_does_not():
    scene = load_scene(DATA / "totem_in_the_way.toml")
    planner = Planner(scene)
    robot = scene.robot
    q_from = solve_ik(robot, scene.grasp_position((9, 3)))[0].q
    q_to = solve_ik(robot, scene.grasp_position((9, 7)))[0].q
    world = WorldState(scene.totems, None, None)
    baseline = planner.checker.check_path(quintic_path(q_from, q_to), world)
    assert not baseline.collision_free
    assert baseline.min_clearance.distance_m < 0.0  # a real contact, not a near miss
    assert baseline.min_clearance.obj == "totem(9,5)"
    result = planner.plan_to_joints(q_from, q_to)
    check = planner.checker.check_path(_resampled(result.trajectory, 200.0), world)
    assert check.collision_free, check.first_contact
    assert check.min_clearance.distance_m >= scene.clearance_m
    assert np.allclose(result.trajectory.q[-1], q_to, atol=1e-7)


def _totem_in_the_way(model_margin_m):
    """The scene with a totem between (9, 3) and (9, 7), a planner whose
    sphere model starts ``model_margin_m`` from it, and the move's ends."""
    scene = load_scene(DATA / "totem_in_the_way.toml")
    planner = Planner(scene, PlannerOptions(model_margin_m=model_margin_m))
    q_from = solve_ik(scene.robot, scene.grasp_position((9, 3)))[0].q
    q_to = solve_ik(scene.robot, scene.grasp_position((9, 7)))[0].q
    return scene, planner, q_from, q_to


def _assert_clear(scene, planner, trajectory):
    world = WorldState(scene.totems, None, None)
    check = planner.checker.check_path(_resampled(trajectory, 200.0), world)
    assert check.collision_free, check.first_contact
    assert check.min_clearance.distance_m >= scene.clearance_m


def test_fcl_contact_the_model_missed_is_resolved_by_a_re_solve():
    # The sphere model starts 3 cm too permissive (its covering spheres and
    # sweep bound are conservative, so a zero margin no longer grazes): its
    # optimum cuts into the totem in the way, the checker finds the pair
    # under the clearance, and the re-solve raises that pair's margin until
    # the checker is satisfied.
    scene, planner, q_from, q_to = _totem_in_the_way(-0.03)
    result = planner.plan_to_joints(q_from, q_to)
    assert result.rounds >= 1
    _assert_clear(scene, planner, result.trajectory)
    # With the scene's margin from the start, no re-solve is needed.
    assert Planner(scene).plan_to_joints(q_from, q_to).rounds == 0


def test_a_seed_answered_at_the_knots_is_solved_when_the_checker_refuses_it():
    # The sphere model 1 cm too permissive: the straight joint line past the
    # totem keeps its margins at the knots (and is answered there), but the
    # checker finds it under the clearance between them. The planner then
    # solves the same problem with the sweep bound (no re-solve round: the
    # margins were not wrong), and that motion passes.
    scene, planner, q_from, q_to = _totem_in_the_way(-0.01)
    straight = np.linspace(q_from, q_to, planner.options.optimizer.knots + 1)
    world = WorldState(scene.totems, None, None)
    assert not planner.checker.check_path(GeometricPath(straight).sample(200), world).collision_free
    solves, certified = planner.optimizer.solves, planner.optimizer.certified
    result = planner.plan_to_joints(q_from, q_to)
    assert planner.optimizer.certified > certified  # the seed, answered at the knots
    assert planner.optimizer.solves > solves and result.rounds == 0  # then IPOPT's
    assert np.abs(result.waypoints[0] - straight).max() > 1e-3
    _assert_clear(scene, planner, result.trajectory)


@pytest.mark.parametrize(("scene_file", "pick", "place"),
                         [("busy_table.toml", (2, 2), (9, 9)),
                          ("busy_table.toml", (2, 2), (1, 8))])
def test_pick_and_place_carried_totem_never_touches(scene_file, pick, place):
    scene = load_scene(DATA / scene_file)
    planner = Planner(scene)
    robot = scene.robot
    result = planner.pick_and_place(robot.q_home, pick, place)
    trajectory = result.trajectory
    names = [s.name for s in trajectory.segments]
    assert names == ["open", f"to ({pick[0]},{pick[1]})", f"down to ({pick[0]},{pick[1]})",
                     "close",
                     "lift", f"to ({place[0]},{place[1]})", f"down to ({place[0]},{place[1]})",
                     "open", "retreat", "return"]
    assert [e.action for e in trajectory.gripper] == ["open", "close", "open"]
    totem = scene.totem_at(pick)
    others = tuple(t for t in scene.totems if t.cell != pick)
    carrying = WorldState(others, None, totem)
    segments = {s.name: s for s in trajectory.segments}
    carried = [segments["lift"], segments[f"to ({place[0]},{place[1]})"],
               segments[f"down to ({place[0]},{place[1]})"]]
    for segment in carried:
        inside = (trajectory.t >= segment.t0_s) & (trajectory.t <= segment.t1_s)
        q = trajectory.q[inside]
        # The carried totem against the other totems, everywhere.
        check = planner.checker.check_path(q, carrying, allowed={("grasped_totem", "table")})
        assert check.collision_free, (segment.name, check.first_contact)
    transfer = segments[f"to ({place[0]},{place[1]})"]
    inside = (trajectory.t >= transfer.t0_s) & (trajectory.t <= transfer.t1_s)
    check = planner.checker.check_path(trajectory.q[inside], carrying)
    assert check.collision_free  # in the transfer it also keeps off the table
    assert np.allclose(trajectory.q[-1], robot.q_home, atol=1e-7)
    assert result.limits["velocity"] <= 1.0 and result.limits["acceleration"] <= 1.0


def test_unreachable_goal_fails_before_optimizing(scene):
    planner = Planner(scene)
    with pytest.raises(BeyondJointLimits):
        planner.plan_to_cell(scene.robot.q_home, (6, 5))
    with pytest.raises(CellOutOfGrid):
        planner.plan_to_cell(scene.robot.q_home, (10, 5))
    assert planner.optimizer.solves == 0


def test_goal_in_collision(scene):
    planner = Planner(scene)
    # Tool tip 1 cm below the table.
    q_goal = solve_ik(scene.robot, np.array([0.2, 0.0, -0.01]))[0].q
    with pytest.raises(GoalInCollision) as info:
        planner.plan_to_joints(scene.robot.q_home, q_goal)
    assert info.value.obj == "table"
    assert planner.optimizer.solves == 0


def test_start_in_collision(scene):
    planner = Planner(scene)
    q_start = solve_ik(scene.robot, np.array([0.2, 0.0, -0.01]))[0].q
    with pytest.raises(StartInCollision) as info:
        planner.plan_to_cell(q_start, (9, 9))
    assert info.value.obj == "table"
    assert planner.optimizer.solves == 0


def test_bad_requests(scene):
    planner = Planner(scene)
    home = scene.robot.q_home
    with pytest.raises(InvalidInput):
        planner.plan_to_joints(home, [0.0, math.nan, 0.0, 0.0, 0.0])
    with pytest.raises(InvalidInput):
        planner.plan_to_joints(home, [0.0, 1.0])
    with pytest.raises(BeyondJointLimits):
        planner.plan_to_joints(home, [3.0, 1.0, 0.0, 0.0, 0.0])
    with pytest.raises(InvalidInput, match="no totem"):
        planner.pick_and_place(home, (3, 3), (9, 9))
    with pytest.raises(InvalidInput, match="occupied"):
        planner.pick_and_place(home, (2, 2), (2, 2))
    assert planner.optimizer.solves == 0


def test_out_of_reach_cell_in_a_larger_grid(tmp_path, scene):
    text = (DATA / "busy_table.toml").read_text()
    text = text.replace("rows = 9", "rows = 15").replace(
        'robot = "../../scenes/mx28_arm.toml"', f'robot = "{scene.robot.source}"')
    path = tmp_path / "wide.toml"
    path.write_text(text)
    planner = Planner(load_scene(path))
    with pytest.raises(OutOfReach) as info:
        planner.plan_to_cell(scene.robot.q_home, (15, 5))
    assert info.value.wrist_distance > info.value.reach_max
    assert planner.optimizer.solves == 0


def _busy_totems(scene, count, seed):
    import random

    from planner.workspace import ik_map

    # Cells reached pointing down: a totem from a tilted cell could go only
    # where its tilt reaches (test_tilted.py).
    cells = [r.cell for r in ik_map(scene) if r.status in (Reach.GREEN, Reach.YELLOW)]
    return tuple(Totem(c, scene.totem_radius_m, scene.totem_height_m, f"t{k + 1}")
                 for k, c in enumerate(random.Random(seed).sample(cells, count)))


def test_one_nlp_per_shape_serves_tables_of_any_size(scene):
    planner = Planner(scene)
    planner.warm_up()
    builds = [planner.optimizer.builds + planner.optimizer.loads]
    for count in (1, 5, 20):
        totems = _busy_totems(scene, count, seed=count)
        free = next(c for c in [(9, 9), (1, 1), (9, 1), (1, 9), (8, 8)]
                    if all(t.cell != c for t in totems))
        result = planner.pick_and_place(scene.robot.q_home, totems[0].cell, free, totems=totems)
        assert result.trajectory.duration_s > 0
        builds.append(planner.optimizer.builds + planner.optimizer.loads)
    assert len(set(builds)) == 1  # the warm-up's NLPs serve every table: none made here


def test_the_carried_totem_travels_above_every_standing_totem(scene):
    planner = Planner(scene)
    totems = (Totem((2, 2), 0.015, 0.065, "a"), Totem((2, 3), 0.015, 0.065, "b"),
              Totem((3, 2), 0.015, 0.065, "c"))
    result = planner.pick_and_place(scene.robot.q_home, (2, 2), (9, 9), totems=totems)
    lift = result.waypoints[2]
    tip_z = fk(scene.robot, lift)[:, 2, 3]
    assert np.all(np.diff(tip_z) > 0)  # straight up
    bottom = tip_z[-1] - scene.grasp_height_m - scene.table_z_m  # held 20 mm down its side
    assert bottom >= 0.065 + scene.clearance_m + 0.01 - 1e-6
    xy = fk(scene.robot, lift)[:, :2, 3]
    assert np.abs(xy - scene.cell_center((2, 2))[:2]).max() < 1e-6  # vertical
