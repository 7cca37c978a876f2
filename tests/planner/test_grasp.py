"""The grasp's yaw: the open fingers' distances, the roll that fits among
neighbours, and the typed error where none does."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from collision import CollisionChecker, WorldState
from planner.exceptions import FingersDoNotFit
from planner.grasp import YAW_CANDIDATES, choose_yaw, finger_clearances
from planner.ik import solve_ik_batch
from planner.plan import Planner, _yaw
from scenes.kinematics import fk, tool_down_rotation
from scenes.scene import Totem


def _ring(scene, cell, radius_m, height_m=0.065):
    """The neighbours of ``cell`` on the grid (eight away from the edges)."""
    cells = [(cell[0] + di, cell[1] + dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)]
    return tuple(Totem(c, radius_m, height_m, f"n{k}") for k, c in enumerate(cells)
                 if c != cell and 1 <= c[0] <= scene.rows and 1 <= c[1] <= scene.cols)


def _xyrh(scene, totems):
    return np.array([[*scene.cell_center(t.cell)[:2], t.radius_m, t.height_m] for t in totems])


@pytest.mark.parametrize("cell", [(2, 2), (9, 5), (8, 8)])
def test_finger_distances_are_the_checkers(scene, cell):
    """The closed form equals the checker's exact finger-totem distances."""
    robot = scene.robot
    checker = CollisionChecker(scene)
    tip = scene.grasp_position(cell)
    ring = _ring(scene, cell, scene.totem_radius_m)
    yaws = np.linspace(0.0, math.pi, 13)
    ours = finger_clearances(robot, tip, yaws, _xyrh(scene, ring), scene.table_z_m)
    compared = 0
    for y, yaw in enumerate(yaws):
        batch = solve_ik_batch(robot, tip[None], tool_down_rotation(np.array([yaw])))
        if not batch.within_limits[0].any():
            continue
        q = batch.q[0][batch.within_limits[0]][0]
        distances = checker.pair_distances(q, WorldState(ring))
        for t, totem in enumerate(ring):
            name = f"totem({totem.cell[0]},{totem.cell[1]})"
            exact = min(distances[f, name] for f in robot.gripper.finger_links)
            # The checker reports overlaps as 0 or less; ours is signed.
            assert ours[y, t] == pytest.approx(exact, abs=1e-9) or (exact <= 0 and ours[y, t] <= 0)
            compared += 1
    assert compared >= 5 * 6


def test_every_roll_fits_on_an_empty_table(scene):
    choice = choose_yaw(scene.robot, (9, 5), scene.grasp_position((9, 5)), {}, scene.table_z_m,
                        scene.clearance_m, 0.3)
    assert choice.yaw_rad is None


def test_a_neighbour_pins_the_roll_away_from_it(scene):
    """One neighbour beside (9, 5): the fingers must not point at it."""
    robot, cell = scene.robot, (9, 5)
    tip = scene.grasp_position(cell)
    neighbour = Totem((8, 5), scene.totem_radius_m, scene.totem_height_m, "n")
    xyrh = _xyrh(scene, [neighbour])
    towards = math.atan2(xyrh[0, 1] - tip[1], xyrh[0, 0] - tip[0]) % math.pi
    assert finger_clearances(robot, tip, np.array([towards]), xyrh,
                             scene.table_z_m)[0, 0] < scene.clearance_m
    choice = choose_yaw(robot, cell, tip, {"n": xyrh[0]}, scene.table_z_m, scene.clearance_m,
                        reference_yaw_rad=towards)
    assert choice.yaw_rad is not None and choice.clearance_m >= scene.clearance_m
    assert finger_clearances(robot, tip, np.array([choice.yaw_rad]), xyrh,
                             scene.table_z_m)[0, 0] == pytest.approx(choice.clearance_m)
    # The fitting yaw nearest the reference: one step of the fan nearer fails.
    step = math.pi / YAW_CANDIDATES
    turn = (choice.yaw_rad - towards + math.pi / 2) % math.pi - math.pi / 2
    nearer = choice.yaw_rad - math.copysign(step, turn)
    assert finger_clearances(robot, tip, np.array([nearer]), xyrh,
                             scene.table_z_m)[0, 0] < choice.clearance_m


def test_a_totem_among_eight_neighbours_is_picked_at_a_diagonal_roll(scene):
    """10 mm between lab totems on every side: the fingers fit diagonally,
    and the whole pick-and-place passes the checker."""
    planner = Planner(scene)
    picked = Totem((2, 2), scene.totem_radius_m, scene.totem_height_m, "p")
    totems = (picked, *_ring(scene, (2, 2), scene.totem_radius_m))
    result = planner.pick_and_place(scene.robot.q_home, (2, 2), (9, 5), totems=totems)
    grasp = result.waypoints[1][-1]  # the bottom of the descent into (2, 2)
    yaw = math.degrees(_yaw(scene.robot, grasp)) % 90.0
    assert abs(yaw - 45.0) < 20.0, yaw
    assert result.min_clearance_m >= scene.clearance_m


def test_fingers_that_fit_nowhere_are_a_typed_error(scene):
    """Neighbours of the largest radius touch the picked totem: no roll fits."""
    planner = Planner(scene)
    big = scene.pitch_m / 2
    picked = Totem((2, 2), scene.totem_radius_m, scene.totem_height_m, "p")
    totems = (picked, *_ring(scene, (2, 2), big))
    with pytest.raises(FingersDoNotFit) as error:
        planner.pick_and_place(scene.robot.q_home, (2, 2), (9, 5), totems=totems)
    assert error.value.code == "fingers_do_not_fit"
    assert error.value.cell == (2, 2)
    assert error.value.neighbour.startswith("totem(")
    assert error.value.clearance_m < scene.clearance_m
    assert "do not fit" in str(error.value)
    assert planner.optimizer.solves == 0  # refused before any optimization


def test_a_totem_off_its_cell_centre_is_grasped_on_its_axis(scene):
    """A totem put down by hand 6 mm and -8 mm off the centre of (9, 5): the
    descent ends on its axis, and the arm sets it down on (9, 9)'s centre."""
    planner = Planner(scene)
    totem = Totem((9, 5), scene.totem_radius_m, scene.totem_height_m, "t", (0.006, -0.008))
    result = planner.pick_and_place(scene.robot.q_home, (9, 5), (9, 9), totems=(totem,))
    grasp = fk(scene.robot, result.waypoints[1][-1])[:3, 3]
    expected = scene.totem_position(totem) + [0.0, 0.0, scene.grasp_height_m]
    assert np.linalg.norm(grasp - expected) < 1e-6
    place = fk(scene.robot, result.waypoints[4][-1])[:3, 3]
    assert np.linalg.norm(place - scene.grasp_position((9, 9))) < 1e-6


def test_a_held_totem_is_carried_from_the_start_and_put_down(scene):
    """The put-down alone: carrying from the start, open over the cell, home."""
    planner = Planner(scene)
    held = Totem((2, 2), scene.totem_radius_m, scene.totem_height_m, "h")
    q_start = solve_ik_batch(scene.robot, (scene.grasp_position((9, 5)) + [0, 0, 0.1])[None],
                             tool_down_rotation(np.array([0.0])))
    q_start = q_start.q[0][q_start.within_limits[0]][0]
    result = planner.place(q_start, held, (9, 9), totems=())
    trajectory = result.trajectory
    assert [e.action for e in trajectory.gripper] == ["open"]
    place = fk(scene.robot, result.waypoints[1][-1])[:3, 3]
    assert np.linalg.norm(place - scene.grasp_position((9, 9))) < 1e-6
    assert np.allclose(trajectory.q[-1], scene.robot.q_home, atol=1e-6)
    assert result.min_clearance_m >= scene.clearance_m


def _tip_at(robot, trajectory, t_s):
    """The tool point (the fingertips) at time ``t_s`` [m]."""
    k = int(np.searchsorted(trajectory.t, t_s - 1e-9))
    return fk(robot, trajectory.q[min(k, len(trajectory.t) - 1)])[:3, 3]


@pytest.mark.parametrize(("pick", "place"), [((2, 2), (9, 9)), ((8, 2), (3, 7))])
def test_the_fingers_close_around_the_totem_and_open_at_the_same_depth(scene, pick, place):
    """At every close the fingertips stand at least min_overlap_m (10 mm)
    below the totem's top, and at least the clearance above the table; the
    place opens with them at the same height. With the pads ending at the
    tool point, a grasp at the totem's top would close on air."""
    robot, gripper = scene.robot, scene.robot.gripper
    totems = (Totem(pick, scene.totem_radius_m, scene.totem_height_m, "p"),)
    trajectory = Planner(scene).pick_and_place(robot.q_home, pick, place,
                                               totems=totems).trajectory
    events = [e for e in trajectory.gripper if e.action in ("close", "open")]
    closes = [e for e in events if e.action == "close"]
    assert len(closes) == 1
    close_tip = _tip_at(robot, trajectory, closes[0].t_s)
    top = scene.table_z_m + scene.totem_height_m
    assert close_tip[2] <= top - gripper.min_overlap_m + 1e-6, close_tip
    assert close_tip[2] >= scene.table_z_m + scene.clearance_m, close_tip
    opens = [e for e in events if e.action == "open" and e.t_s > closes[0].t_s]
    open_tip = _tip_at(robot, trajectory, opens[0].t_s)
    assert open_tip[2] == pytest.approx(close_tip[2], abs=1e-3)
    assert np.allclose(open_tip[:2], scene.cell_center(place)[:2], atol=1e-3)


def test_a_totem_the_gripper_cannot_hold_is_refused_with_the_reason(scene):
    """Too tall for the pads, too short for them to hold, too wide for the
    open fingers, too thin to be squeezed: each named at world validation."""
    from scenes.exceptions import InvalidWorld
    from scenes.world import World

    for size, word in (((0.015, 0.2), "too tall"), ((0.015, 0.05), "too short"),
                       ((0.001, 0.065), "too thin")):
        totems = World.totems_from_json([{"cell": [2, 2], "radius_m": size[0],
                                          "height_m": size[1]}], scene)
        with pytest.raises(InvalidWorld, match=word):
            World(1, totems).validate(scene)
    wide = replace(scene, robot=replace(scene.robot, gripper=replace(
        scene.robot.gripper, open_width_m=0.030)))
    totems = World.totems_from_json([{"cell": [2, 2]}], wide)
    with pytest.raises(InvalidWorld, match="too wide"):
        World(1, totems).validate(wide)
    World(1, World.totems_from_json([{"cell": [2, 2]}], scene)).validate(scene)  # the lab's
