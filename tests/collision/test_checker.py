"""CollisionChecker: known distances, names, allowed contacts, the carried
totem, and contacts between path samples."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from collision.checker import CheckerOptions, CollisionChecker, PathCheck, WorldState
from collision.distance import cylinder_sdf, cylinder_surface_points
from collision.exceptions import UnknownCollisionName
from collision.geometry import arm_bodies, carried_totem_body
from scenes.exceptions import InvalidInput
from scenes.kinematics import frames
from scenes.scene import Totem

CELLS = [(2, 2), (9, 5), (1, 5), (9, 9)]


def _capsule(robot, name):
    return next(c for c in robot.collision if c.name == name)


def _lowest_z(robot, q, name) -> float:
    """Lowest point of a link capsule by FK [m]."""
    capsule = _capsule(robot, name)
    frame = frames(robot, q)[capsule.frame]
    ends = [frame[:3, :3] @ p + frame[:3, 3] for p in (capsule.from_m, capsule.to_m)]
    return min(e[2] for e in ends) - capsule.radius_m


@pytest.mark.parametrize("cell", CELLS)
@pytest.mark.parametrize("height", [0.065, 0.1, 0.14])
def test_fingers_height_above_table(checker, robot, scene, down, cell, height):
    q = down(robot, scene.cell_center(cell) + [0.0, 0.0, height])
    distances = checker.pair_distances(q, WorldState())
    for name in robot.gripper.finger_links:
        finger = _capsule(robot, name)
        # Pointing down, a finger's lowest point is the tip raised by what the
        # capsule stops short of the tip, lowered by its radius.
        expected = height + (robot.tool_z_m - finger.to_m[2]) - finger.radius_m
        assert _lowest_z(robot, q, name) == pytest.approx(expected, abs=1e-12)
        assert distances[name, "table"] == pytest.approx(expected, abs=1e-12)


def test_fingers_low_over_the_table_are_the_clearance(checker, robot, scene, down):
    q = down(robot, scene.cell_center((2, 2)) + [0.0, 0.0, 0.02])
    clearance = checker.clearance(q, WorldState())
    assert clearance.link in robot.gripper.finger_links and clearance.obj == "table"
    assert clearance.distance_m == pytest.approx(_lowest_z(robot, q, clearance.link), abs=1e-12)
    others = checker.pair_distances(q, WorldState())
    for name in robot.gripper.finger_links:  # both at the same height, pointing down
        del others[name, "table"]
    assert clearance.distance_m < min(others.values())


@pytest.mark.parametrize("cell", CELLS)
def test_totem_under_the_tool_is_named(checker, robot, scene, down, cell):
    totem = scene.new_totem(cell)
    gap = 0.004
    gripper = _capsule(robot, "gripper")
    # Tip placed so that the gripper's lowest point is `gap` above the totem
    # (the open fingers straddle it, farther away).
    height = totem.height_m + gap - (robot.tool_z_m - gripper.to_m[2]) + gripper.radius_m
    q = down(robot, scene.cell_center(cell) + [0.0, 0.0, height])
    world = WorldState((totem, scene.new_totem((5, 1))))
    clearance = checker.clearance(q, world)
    assert (clearance.link, clearance.obj) == ("gripper", f"totem({cell[0]},{cell[1]})")
    assert clearance.distance_m == pytest.approx(gap, abs=1e-12)
    check = checker.check_path(q[None], world)
    assert not check.collision_free  # 4 mm < the 5 mm margin
    assert check.first_contact.obj == f"totem({cell[0]},{cell[1]})"
    # Being picked, it is the grasped totem: the same distance under that
    # name, and the fingers, which may touch it, are not checked against it.
    picking = world.picking(cell)
    clearance = checker.clearance(q, picking)
    assert (clearance.link, clearance.obj) == ("gripper", "grasped_totem")
    assert clearance.distance_m == pytest.approx(gap, abs=1e-12)
    distances = checker.pair_distances(q, picking)
    assert not {(f, "grasped_totem") for f in robot.gripper.finger_links} & set(distances)


def test_allowed_contact_skips_only_the_named_pair(checker, robot, scene, down):
    cell, other = (2, 2), (3, 2)
    q = down(robot, scene.cell_center(cell) + [0.0, 0.0, 0.03])  # the gripper in the totem
    world = WorldState((scene.new_totem(cell), scene.new_totem(other)))
    everything = checker.pair_distances(q, world)
    for allowed in ({("gripper", "totem(2,2)")}, {("totem(2,2)", "gripper")}):
        skipped = checker.pair_distances(q, world, allowed=allowed)
        assert set(everything) - set(skipped) == {("gripper", "totem(2,2)")}
        assert all(skipped[p] == everything[p] for p in skipped)
    assert checker.clearance(q, world).obj == "totem(2,2)"
    assert everything["gripper", "totem(2,2)"] < 0.0  # the gripper is in it
    clearance = checker.clearance(q, world, allowed={("gripper", "totem(2,2)")})
    rest = {p: d for p, d in everything.items() if p != ("gripper", "totem(2,2)")}
    assert (clearance.link, clearance.obj) == min(rest, key=rest.get)
    assert clearance.distance_m == pytest.approx(min(rest.values()), abs=0)


def test_unknown_allowed_name_is_rejected(checker, robot):
    with pytest.raises(UnknownCollisionName) as error:
        checker.clearance(robot.q_home, WorldState(), allowed={("finger", "table")})
    assert error.value.unknown == "finger"
    assert "finger_left" in error.value.detail()["known"]


@pytest.mark.parametrize("height", [0.07, 0.1, 0.16])
def test_carried_totem_moves_with_the_tool(checker, robot, scene, down, height):
    totem = scene.new_totem((2, 2))
    world = WorldState((scene.new_totem((9, 9)),), attached=totem)
    for cell in [(2, 2), (1, 5), (9, 5)]:
        q = down(robot, scene.cell_center(cell) + [0.0, 0.0, height])
        distances = checker.pair_distances(q, world)
        # Its bottom hangs `height_m` below the tip.
        expected = height - totem.height_m - scene.table_z_m
        assert distances["grasped_totem", "table"] == pytest.approx(expected, abs=1e-12)
        assert not {("finger_left", "grasped_totem"), ("finger_right", "grasped_totem"),
                    ("gripper", "grasped_totem")} & set(distances)
        assert {("base", "grasped_totem"), ("forearm", "grasped_totem")} <= set(distances)


def test_carried_totem_over_a_standing_one(checker, robot, scene, down):
    carried, standing = scene.new_totem((2, 2)), scene.new_totem((9, 5))
    world = WorldState((standing,), attached=carried)
    tip = scene.cell_center((9, 5)) + [0.0, 0.0, 2 * carried.height_m + 0.02]
    q = down(robot, tip)
    clearance = checker.clearance(q, world)
    assert (clearance.link, clearance.obj) == ("grasped_totem", "totem(9,5)")
    assert clearance.distance_m == pytest.approx(0.02, abs=1e-12)
    fcl_distances = checker.fcl_pair_distances(q, world)
    assert fcl_distances["grasped_totem", "totem(9,5)"] >= 0.02 - 1e-9


def test_place_pose_touches_the_table_unless_allowed(checker, robot, scene, down):
    totem = scene.held(scene.new_totem((2, 2)))  # held 20 mm down its side
    world = WorldState(attached=totem)
    q = down(robot, scene.grasp_position((9, 5)))  # tip at the grasp height
    check = checker.check_path(q[None], world)
    assert not check.collision_free
    assert (check.first_contact.link, check.first_contact.obj) == ("grasped_totem", "table")
    assert check.first_contact.distance_m == pytest.approx(0.0, abs=1e-12)
    allowed = {("grasped_totem", "table")}
    assert checker.check_path(q[None], world, allowed=allowed).collision_free


@pytest.mark.parametrize("tilt", [0.01, 0.05, 0.3, 0.6])
def test_tilted_carried_totem_is_never_closer_than_reported(checker, robot, scene, down, tilt):
    """No exact form for a tilted cylinder pair: the checker's value must
    never exceed the true distance (brute force over the carried totem's
    surface bounds it from above within 2e-7 m), must equal it where the
    bounds meet (small tilts here), and may fall short by at most the slack
    of the enclosing vertical cylinder, (h / 2) sin(tilt)."""
    carried, standing = scene.new_totem((2, 2)), scene.new_totem((9, 5))
    world = WorldState((standing,), attached=carried)
    q = down(robot, scene.cell_center((9, 5)) + [0.0, 0.0, 2 * carried.height_m + 0.01])
    q[3] -= tilt  # wrist pitch: the carried totem leans
    chain = frames(robot, q)
    tip, down_axis = chain[-1][:3, 3], chain[-1][:3, 2]
    value = checker.pair_distances(q, world)["grasped_totem", "totem(9,5)"]
    points = cylinder_surface_points(
        tip[None], (tip + carried.height_m * down_axis)[None], carried.radius_m, rim=2000
    )[0]
    centre = scene.cell_center((9, 5)) + [0.0, 0.0, standing.height_m / 2]
    brute = cylinder_sdf(points - centre, standing.radius_m, standing.height_m / 2).min()
    assert 0.0 < value <= brute + 1e-9
    assert brute - value <= 0.5 * carried.height_m * np.sin(tilt) + 1e-9
    if tilt <= 0.1:
        assert brute - value < 1e-6


def test_home_is_collision_free_in_the_lab(checker, robot, scene):
    check = checker.check_path(robot.q_home[None], WorldState.from_scene(scene))
    assert check.collision_free and check.first_contact is None
    assert check.min_clearance.distance_m >= scene.clearance_m
    distances = checker.pair_distances(robot.q_home, WorldState.from_scene(scene))
    assert check.min_clearance.distance_m == pytest.approx(min(distances.values()), abs=0)
    # The numpy distances never exceed FCL's, and are close to them.
    fcl_distances = checker.fcl_pair_distances(robot.q_home, WorldState.from_scene(scene))
    assert fcl_distances.keys() == distances.keys()
    for pair, value in distances.items():
        assert value - 1e-9 <= fcl_distances[pair] <= value + 1e-3, pair


def _sweep(robot, scene, down, yaw: float, height: float) -> np.ndarray:
    """Two pointing-down samples at cell (9, 5)'s radius, at yaw -/+ ``yaw``."""
    radius = np.linalg.norm(scene.cell_center((9, 5))[:2])
    ends = [
        down(robot, np.array([radius * np.cos(a), radius * np.sin(a), height])) for a in (-yaw, yaw)
    ]
    return np.array(ends)


def test_contact_between_two_free_samples_is_found(checker, robot, scene, down):
    world = WorldState((scene.new_totem((9, 5)),))
    q_path = _sweep(robot, scene, down, yaw=0.35, height=0.045)  # the fingers below its top
    q_path[:, 4] += np.pi / 2  # the fingers along the sweep: one goes through the totem
    assert np.allclose(q_path[0, 1:], q_path[1, 1:])  # only the base yaw moves
    for q in q_path:
        assert checker.clearance(q, world).distance_m > scene.clearance_m
    check = checker.check_path(q_path, world)
    assert not check.collision_free
    contact = check.first_contact
    assert (contact.index, contact.obj) == (0, "totem(9,5)")
    assert contact.link in {"gripper", *robot.gripper.finger_links}
    assert 0.0 < contact.s < 0.5
    assert contact.distance_m < scene.clearance_m
    assert check.min_clearance.distance_m < 0.0  # it goes through the totem
    # Checked at its samples only, the same path would pass.
    coarse = CollisionChecker(scene, CheckerOptions(max_step_m=1.0))
    assert coarse.check_path(q_path, world).collision_free


def test_first_contact_agrees_with_brute_force(checker, robot, scene, down):
    world = WorldState((scene.new_totem((9, 5)),))
    q_ends = _sweep(robot, scene, down, yaw=0.35, height=0.05)
    n = 41
    q_path = q_ends[0] + np.linspace(0.0, 1.0, n)[:, None] * (q_ends[1] - q_ends[0])
    check = checker.check_path(q_path, world)
    q_dense, index, s, _ = checker.densify(q_path)
    margins = np.array([checker.clearance(q, world).distance_m for q in q_dense])
    first = int(np.argmax(margins < scene.clearance_m))
    assert check.first_contact.s == pytest.approx(s[first], abs=0)
    assert check.first_contact.index == index[first]
    assert check.first_contact.distance_m == pytest.approx(margins[first], abs=1e-12)
    assert check.first_contact.q_rad == pytest.approx(tuple(q_dense[first]), abs=0)
    assert check.min_clearance.distance_m == pytest.approx(margins.min(), abs=1e-12)
    assert check.min_clearance.s == pytest.approx(s[int(np.argmin(margins))], abs=0)


def _surface_points(body) -> np.ndarray:
    """Points on a body's surface in its frame: ends pushed out by the radius."""
    a, b = np.array(body.from_m), np.array(body.to_m)
    axis = (b - a) / max(np.linalg.norm(b - a), 1e-12)
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    out = [p + body.radius_m * d for p in (a, b) for d in (e1, -e1, e2, -e2)]
    if not body.flat_ends:
        out += [a - body.radius_m * axis, b + body.radius_m * axis]
    return np.array(out)


limits = st.tuples(st.integers(0, 2**32 - 1), st.booleans())


@settings(max_examples=25, deadline=None, derandomize=True)
@given(limits)
def test_no_point_moves_farther_than_the_lever_arm_bound(checker, robot, scene, case):
    """Path length of surface points over a straight joint step is at most
    sum_j |dq_j| R_j, the bound the subdivision relies on."""
    seed, carrying = case
    rng = np.random.default_rng(seed)
    q_a, q_b = rng.uniform(robot.lower, robot.upper, size=(2, robot.dof))
    carried = scene.new_totem((2, 2)) if carrying else None
    bodies = list(arm_bodies(robot))
    if carried is not None:
        bodies.append(carried_totem_body(robot, carried))
    chain = frames(robot, q_a + np.linspace(0.0, 1.0, 2001)[:, None] * (q_b - q_a))
    bound = np.abs(q_b - q_a) @ checker.lever_arms_m(carried)
    travelled = 0.0
    for body in bodies:
        local = np.c_[_surface_points(body), np.ones(len(_surface_points(body)))]
        world = np.einsum("nij,pj->npi", chain[:, body.frame, :3], local)
        travelled = max(travelled, np.linalg.norm(np.diff(world, axis=0), axis=-1).sum(0).max())
    assert travelled <= bound + 1e-12


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12))
def test_densify_bounds_every_step(checker, robot, seed, n):
    rng = np.random.default_rng(seed)
    q_path = rng.uniform(robot.lower, robot.upper, size=(n, robot.dof))
    q_dense, index, s, step_m = checker.densify(q_path)
    arms = checker.lever_arms_m()
    assert np.all(np.abs(np.diff(q_dense, axis=0)) @ arms <= checker.options.max_step_m + 1e-12)
    assert step_m <= checker.options.max_step_m
    assert np.all(np.diff(s) > 0) or n == 1
    assert s[0] == 0.0 and (s[-1] == 1.0 or n == 1)
    # The path's own samples are among the dense ones, at s = i / (N - 1).
    for i in range(n):
        k = int(np.searchsorted(s, i / max(n - 1, 1)))
        assert np.allclose(q_dense[k], q_path[i]) and index[k] == i


def test_lever_arms_grow_with_a_carried_totem(checker, robot, scene):
    arms = checker.lever_arms_m()
    assert arms.shape == (robot.dof,) and np.all(np.diff(arms) <= 1e-12)
    assert np.all(checker.lever_arms_m(scene.new_totem((2, 2))) > arms)


def test_invalid_paths_are_rejected(checker, robot):
    for bad in (np.zeros((0, robot.dof)), np.zeros((3, robot.dof - 1)), [[np.nan] * robot.dof]):
        with pytest.raises(InvalidInput):
            checker.check_path(bad, WorldState())
    with pytest.raises(InvalidInput):
        checker.check_path(robot.q_home[None], WorldState(), margin=float("inf"))
    with pytest.raises(InvalidInput):
        CheckerOptions(max_step_m=0.0)


def test_path_check_fields(checker, robot):
    check = checker.check_path(np.stack([robot.q_home, robot.q_home + 0.05]), WorldState())
    assert isinstance(check, PathCheck)
    assert check.margin_m == checker.scene.clearance_m
    assert check.samples_checked > 2
    assert 0.0 < check.max_step_m <= checker.options.max_step_m
    assert 0.0 <= check.min_clearance.s <= 1.0


@pytest.mark.parametrize("seed", [11, 12])
def test_culled_answer_equals_the_exhaustive_one(checker, robot, scene, seed):
    """Eighty totems, a random walk from home: culling changes nothing."""
    totems = tuple(Totem(c, 0.015, 0.065) for c in scene.cells if c != scene.robot_cell)
    world = WorldState(totems)
    rng = np.random.default_rng(seed)
    q_path = robot.q_home + np.cumsum(rng.normal(0.0, 0.05, size=(20, robot.dof)), axis=0)
    q_path = np.clip(q_path, robot.lower, robot.upper)
    check = checker.check_path(q_path, world)
    q_dense, _, s, _ = checker.densify(q_path)
    exhaustive = np.array([min(checker.pair_distances(q, world).values()) for q in q_dense])
    assert check.min_clearance.distance_m == pytest.approx(exhaustive.min(), abs=1e-12)
    contacts = np.nonzero(exhaustive < scene.clearance_m)[0]
    if len(contacts):
        assert check.first_contact.s == s[contacts[0]]
    else:
        assert check.collision_free


def test_a_totem_off_its_cell_centre_is_where_its_offset_says(checker, robot, scene, down):
    """numpy and FCL agree on a totem standing off its centre, and both see it moved."""
    q = down(robot, scene.cell_center((9, 5)) + [0.0, 0.03, 0.03])  # beside (9, 5), toward +y
    centred = WorldState((Totem((9, 5), 0.015, 0.065),))
    shifted = WorldState((Totem((9, 5), 0.015, 0.065, offset_m=(0.0, 0.012)),))
    name = "totem(9,5)"
    before, after = checker.pair_distances(q, centred), checker.pair_distances(q, shifted)
    assert after["gripper", name] < before["gripper", name] - 0.005  # 12 mm nearer
    exact = checker.fcl_pair_distances(q, shifted)
    for pair, value in after.items():
        assert value - 1e-9 <= exact[pair] <= value + 1e-3, pair
