"""Tilted grasps in the planner: where straight down cannot reach, the
approach axis leans in the arm's vertical plane, the fingers close
horizontally, and a carried totem stays upright (real IPOPT, real FCL)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from collision import WorldState
from collision.geometry import carried_totem_body
from planner.exceptions import FingersDoNotFit, NoSolutionFound
from planner.optimize import GoalKind, ProblemShape, sphere_positions
from planner.plan import Planner
from planner.spheres import attached_spheres, sphere_centres
from planner.workspace import Reach
from scenes.kinematics import frames, held_axis, held_tilt
from scenes.scene import Totem

TILTED = (2, 5)
"""A lab cell next to the base: the elbow cannot point the tool straight down
there (0.15 rad beyond its limit), a 14° inward lean reaches it."""


@pytest.fixture(scope="module")
def planner(scene):
    return Planner(scene)


def _dense(trajectory, rate_hz=1000.0):
    t = np.arange(0.0, trajectory.duration_s, 1.0 / rate_hz)
    return np.stack([np.interp(t, trajectory.t, trajectory.q[:, j])
                     for j in range(trajectory.dof)], axis=1)


def test_a_tilted_cell_is_planned_along_its_tilted_axis(scene, planner):
    robot = scene.robot
    reach = planner.reach[TILTED]
    assert reach.status is Reach.TILTED and reach.tilt_rad < 0.0  # leaning inward
    result = planner.plan_to_cell(robot.q_home, TILTED)
    grasp, = result.grasps
    assert grasp["tilt_rad"] == reach.tilt_rad and grasp["raise_m"] == 0.0
    q = _dense(result.trajectory)
    poses = frames(robot, q)[:, -1]
    end = poses[-1]
    assert np.linalg.norm(end[:3, 3] - scene.grasp_position(TILTED)) < 0.5e-3
    assert math.acos(-end[2, 2]) == pytest.approx(abs(reach.tilt_rad), abs=1e-3)
    assert abs(end[2, 0]) < 1e-6  # the fingers close horizontally
    # Over the descent's last straight_m the tip keeps to the approach axis
    # (the motion flows into it, or stops above it) at the grasp's rotation.
    axis = -end[:3, 2]  # back along the approach, away from the grasp
    offsets = poses[:, :3, 3] - end[:3, 3]
    along = offsets @ axis
    near = along <= scene.straight_m
    assert near.sum() > 10
    drift = np.linalg.norm(offsets[near] - along[near, None] * axis, axis=1)
    assert drift.max() <= scene.straight_tolerance_m
    assert np.abs(poses[near, :3, :3] - end[:3, :3]).max() < 1e-2
    # Checked again on the executed samples by FCL and the exact checker.
    world = WorldState(scene.totems, None, None)
    check = planner.checker.check_path(q[::5], world)
    assert check.collision_free and check.min_clearance.distance_m >= scene.clearance_m


def test_a_totem_carried_by_a_tilted_grasp_is_set_down_upright(scene, planner):
    # The lab totem from (2, 2), reached straight down, to the tilted (2, 5):
    # the grasp holds the totem rigidly, so the task grasps at (2, 5)'s tilt
    # already at (2, 2), and the totem stands upright at both ends.
    robot = scene.robot
    result = planner.pick_and_place(robot.q_home, (2, 2), TILTED)
    pick, place = result.grasps
    assert pick["tilt_rad"] == planner.reach[TILTED].tilt_rad
    assert place["tilt_rad"] == pytest.approx(pick["tilt_rad"], abs=1e-12)
    trajectory = result.trajectory
    close, release = (e for e in trajectory.gripper if e.action != "open" or e.t_s > 0.0)

    def tool_at(t_s):
        q = [np.interp(t_s, trajectory.t, trajectory.q[:, j]) for j in range(robot.dof)]
        return frames(robot, np.array(q))[-1]

    # Held as the tool's rotation holds it upright when the fingers close
    # (at either roll: the sign of the held tilt says which).
    held = scene.held(Totem((2, 2), scene.totem_radius_m, scene.totem_height_m,
                            held_tilt_rad=held_tilt(tool_at(close.t_s)[:3, :3])))
    assert abs(held.held_tilt_rad) == pytest.approx(abs(pick["tilt_rad"]), abs=1e-6)
    body = carried_totem_body(robot, held)
    for event, cell in ((close, (2, 2)), (release, TILTED)):
        tool = tool_at(event.t_s)
        top = tool[:3, :3] @ np.array(body.from_m) + tool[:3, 3]
        bottom = tool[:3, :3] @ np.array(body.to_m) + tool[:3, 3]
        axis = (bottom - top) / np.linalg.norm(bottom - top)
        assert axis == pytest.approx([0.0, 0.0, -1.0], abs=2e-3), cell  # upright
        assert bottom[2] == pytest.approx(scene.table_z_m, abs=0.5e-3), cell  # on the table
        assert np.linalg.norm(bottom[:2] - scene.cell_center(cell)[:2]) < 0.5e-3, cell
    assert result.min_clearance_m >= scene.clearance_m


def test_the_nlp_carries_the_totem_at_the_held_tilt(scene, planner):
    # The NLP turns the carried totem's spheres by its tilt parameter: the
    # same centres as the numeric model of a totem held at that tilt.
    import casadi as ca

    robot = scene.robot
    tilt = -0.31
    untilted = attached_spheres(robot, 0.015, 0.065)
    q_sym, tilt_sym = ca.SX.sym("q", robot.dof), ca.SX.sym("tilt")
    centres = ca.Function("c", [q_sym, tilt_sym],
                          [ca.horzcat(*sphere_centres(robot, q_sym, untilted, tilt_sym))])
    q = np.array([0.4, 0.9, -1.2, 0.5, 0.3])
    symbolic = np.array(centres(q, tilt)).T
    numeric = sphere_positions(robot, q[None], attached_spheres(robot, 0.015, 0.065, tilt))[0]
    assert np.abs(symbolic - numeric).max() < 1e-12
    shape = ProblemShape(True, GoalKind.JOINTS, 0.015, 0.065)
    held = planner.optimizer.spheres(shape, tilt)[-len(untilted):]
    assert held[-1].centre_m == pytest.approx(0.065 * held_axis(tilt))


def test_no_common_tilt_is_a_typed_refusal(scene):
    # Every pair of lab cells shares a tilt at the 45 mm grasp height; at
    # 65 mm (a grasp at a lab totem's top), (7, 7) needs an 18° inward lean,
    # which does not reach the corner (9, 9).
    high = replace(scene, grasp_height_m=0.065)
    totems = (Totem((7, 7), scene.totem_radius_m, scene.totem_height_m, "t1"),)
    with pytest.raises(NoSolutionFound, match="no grasp tilt within 25° reaches both"):
        Planner(high).pick_and_place(scene.robot.q_home, (7, 7), (9, 9), totems=totems)


def test_open_fingers_between_tangential_neighbours_do_not_fit_tilted(scene, planner):
    # A tilted grasp's roll is fixed (the fingers close across the arm's
    # plane): beside (2, 5) along that direction, (2, 4), the open fingers
    # come within the clearance. Refused before any optimization; a
    # neighbour along the plane, (1, 5), leaves room.
    def totems(*cells):
        return tuple(Totem(c, scene.totem_radius_m, scene.totem_height_m, f"t{k}")
                     for k, c in enumerate(cells))

    solves = planner.optimizer.solves
    with pytest.raises(FingersDoNotFit, match="roll fixed") as raised:
        planner.pick_and_place(scene.robot.q_home, TILTED, (9, 9),
                               totems=totems(TILTED, (2, 4)))
    assert raised.value.neighbour == "totem(2,4)"
    assert raised.value.clearance_m < scene.clearance_m
    assert planner.optimizer.solves == solves
    result = planner.pick_and_place(scene.robot.q_home, TILTED, (9, 9),
                                    totems=totems(TILTED, (1, 5)))
    assert result.min_clearance_m >= scene.clearance_m


def test_the_carrying_nlp_is_given_the_held_tilt(scene, monkeypatch):
    # Every carrying solve of a tilted task gets the totem's held tilt (the
    # checker has it from the totem; the NLP from this parameter).
    planner = Planner(scene)
    seen = []
    solve = planner.optimizer.solve

    def spy(shape, *args, **kwargs):  # the real solve, its tilt recorded
        seen.append((shape.carrying, kwargs.get("held_tilt_rad", 0.0)))
        return solve(shape, *args, **kwargs)

    monkeypatch.setattr(planner.optimizer, "solve", spy)
    result = planner.pick_and_place(scene.robot.q_home, (2, 2), TILTED)
    tilt = result.grasps[0]["tilt_rad"]
    carrying = [held for carried, held in seen if carried]
    assert carrying and all(abs(abs(held) - abs(tilt)) < 1e-6 for held in carrying)
    assert all(held == 0.0 for carried, held in seen if not carried)
