"""Flowing motions: the arm stops only where the gripper acts."""

from __future__ import annotations

import numpy as np
import pytest

from planner.plan import Planner, PlannerOptions
from planner.timing import GeometricPath, check_limits, smoothed_optimal
from planner.workspace import cell_target
from scenes.kinematics import fk


@pytest.fixture(scope="module")
def flowing(scene):
    return Planner(scene)


@pytest.fixture(scope="module")
def stopping(scene):
    return Planner(scene, PlannerOptions(flow=False))


def _speed_at(trajectory, t_s):
    return float(np.linalg.norm([np.interp(t_s, trajectory.t, trajectory.qd[:, j])
                                 for j in range(trajectory.dof)]))


def _segment(trajectory, name):
    return next(s for s in trajectory.segments if s.name == name)


@pytest.mark.parametrize("cell", [(9, 9), (9, 5), (5, 9)])
def test_the_transfer_flows_into_the_descent(scene, flowing, stopping, cell):
    robot = scene.robot
    flows = flowing.plan_to_cell(robot.q_home, cell).trajectory
    stops = stopping.plan_to_cell(robot.q_home, cell).trajectory
    name = f"down to ({cell[0]},{cell[1]})"
    # Stopping: at rest where the descent starts; flowing: still moving.
    assert _speed_at(stops, _segment(stops, name).t0_s) < 1e-6
    assert _speed_at(flows, _segment(flows, name).t0_s) > 0.05
    assert flows.duration_s < stops.duration_s
    # Both end at rest at the same grasp point.
    assert np.allclose(fk(robot, flows.q[-1])[:3, 3], fk(robot, stops.q[-1])[:3, 3], atol=1e-6)
    assert np.linalg.norm(flows.qd[-1]) < 1e-6


@pytest.mark.parametrize("cell", [(9, 9), (1, 5), (2, 9)])
def test_the_last_part_of_the_descent_is_straight_and_vertical(scene, flowing, cell):
    # The executed samples, resampled at 1 kHz: wherever the tip is within
    # the scene's straight_m above the grasp point, it stays within the
    # straight tolerance of the vertical through it, pointing down.
    robot = scene.robot
    trajectory = flowing.plan_to_cell(robot.q_home, cell).trajectory
    t = np.arange(0.0, trajectory.duration_s, 1e-3)
    q = np.stack([np.interp(t, trajectory.t, trajectory.q[:, j]) for j in range(robot.dof)], 1)
    poses = fk(robot, q)
    grasp = poses[-1, :3, 3]
    near = poses[:, 2, 3] - grasp[2] <= scene.straight_m
    assert near.sum() > 10
    drift = np.linalg.norm(poses[near, :2, 3] - grasp[:2], axis=1)
    assert drift.max() <= scene.straight_tolerance_m
    assert np.all(poses[near, 2, 2] < -np.cos(np.radians(1.0)))  # within 1 degree of down


def test_flowing_is_never_slower_and_usually_taken(scene, flowing, stopping):
    # Each flow is timed both ways and the faster kept: over every reachable
    # cell no motion is slower than stopping above, and most flow.
    robot = scene.robot
    # (2, 3) and (3, 2): the lab's totem at (2, 2) leaves no room for the
    # tilted fingers (tests/planner/test_batch.py)
    cells = [c.cell for c in flowing.reach.values()
             if c.status.name != "RED" and c.cell not in ((2, 3), (3, 2))]
    flows = 0
    for cell in cells:
        a = flowing.plan_to_cell(robot.q_home, cell).trajectory
        b = stopping.plan_to_cell(robot.q_home, cell).trajectory
        assert a.duration_s <= b.duration_s + 1e-9, cell
        flows += _speed_at(a, _segment(a, f"down to ({cell[0]},{cell[1]})").t0_s) > 0.05
    assert flows >= len(cells) // 2, (flows, len(cells))


def test_a_pick_and_place_stops_only_where_the_gripper_acts(scene, flowing, stopping):
    robot = scene.robot
    flows = flowing.pick_and_place(robot.q_home, (2, 2), (9, 9)).trajectory
    stops = stopping.pick_and_place(robot.q_home, (2, 2), (9, 9)).trajectory
    assert flows.duration_s < stops.duration_s
    assert [e.action for e in flows.gripper] == ["open", "close", "open"]
    assert flows.gripper[0].t_s == 0.0  # the gripper opens at the start, at rest
    speed = np.linalg.norm(flows.qd, axis=1)
    # Between the gripper's actions the arm never rests: the approach flows
    # into the descent, the lift into the carry and the carry into the
    # place's descent, the retreat into the return.
    for first, last in (("to (2,2)", "down to (2,2)"), ("lift", "down to (9,9)"),
                        ("retreat", "return")):
        inside = (flows.t > _segment(flows, first).t0_s + 1e-9) & (
            flows.t < _segment(flows, last).t1_s - 1e-9)
        assert inside.sum() > 50 and speed[inside].min() > 1e-4, (first, last)


def _approach(robot, trajectory, axis_m, straight_m):
    """Over the samples whose tip is within straight_m of the trajectory's
    grasp end (its last sample) along the approach axis: the largest
    distance of the tip from that axis [m] and of the tool axis from it [rad]."""
    poses = fk(robot, trajectory.q)
    offsets = poses[:, :3, 3] - poses[-1, :3, 3]
    along = offsets @ axis_m
    near = along <= straight_m
    drift = np.linalg.norm(offsets[near] - along[near, None] * axis_m, axis=1)
    tilt = np.arccos(np.clip(poses[near, :3, 2] @ -axis_m, -1.0, 1.0))
    return float(drift.max()), float(tilt.max())


@pytest.mark.parametrize("cell", [(9, 9), (1, 4), (3, 3), (7, 1)])
def test_a_flowing_descent_is_as_straight_as_stopping_above(scene, flowing, stopping, cell):
    # Over the last straight_m the flowing path is the straight line's own
    # curve, the one stopping above follows: no more drift, and no tilt.
    # (Before the splice the joined spline drifted up to 0.05 mm and tilted
    # 0.36 mrad there, against stopping's 0.009 mm and 0.)
    robot = scene.robot
    rotation = cell_target(scene, flowing.reach, cell).rotation()  # a tilted cell's
    up = np.array([0.0, 0.0, 1.0]) if rotation is None else -rotation[:, 2]
    flows = flowing.plan_to_cell(robot.q_home, cell).trajectory
    stops = stopping.plan_to_cell(robot.q_home, cell).trajectory
    drift, tilt = _approach(robot, flows, up, scene.straight_m)
    stop_drift, _ = _approach(robot, stops, up, scene.straight_m)
    assert drift <= stop_drift + 1e-6
    assert tilt <= 1e-6


def test_a_lift_leaves_as_straight_as_it_would_from_rest(scene, flowing):
    # The lift flows into the carry, and over its first straight_m it is the
    # vertical line's own curve: the reversed motion, read from its start.
    robot = scene.robot
    trajectory = flowing.pick_and_place(robot.q_home, (2, 2), (9, 9)).trajectory
    lift = _segment(trajectory, "lift")
    inside = (trajectory.t >= lift.t0_s - 1e-9) & (trajectory.t <= lift.t1_s + 1e-9)
    assert _speed_at(trajectory, lift.t1_s) > 0.05
    reversed_lift = type(trajectory)(**{**trajectory.__dict__,
                                        "q": trajectory.q[inside][::-1]})
    drift, tilt = _approach(robot, reversed_lift, np.array([0.0, 0.0, 1.0]), scene.straight_m)
    assert drift <= 1.5e-5 and tilt <= 1e-6


def test_smoothed_timing_stays_within_every_limit_and_ends_at_rest(scene):
    robot = scene.robot
    q_a = robot.q_home
    q_b = q_a + np.array([1.2, -0.4, 0.6, -0.3, 0.8])
    q_c = q_b + np.array([-0.5, 0.3, 0.2, 0.1, -0.6])
    path = GeometricPath(np.array([q_a, 0.5 * (q_a + q_b), q_b, 0.5 * (q_b + q_c), q_c]))
    piece = smoothed_optimal(robot, path, "test")
    report = check_limits(robot, [piece])
    assert report.velocity <= 1.0 and report.acceleration <= 1.0
    assert report.jerk <= 1.05  # finite differences of the 1 kHz acceleration
    q, qd, qdd = piece.evaluate(np.array([0.0, piece.duration_s]))
    assert np.allclose(q[0], q_a) and np.allclose(q[1], q_c, atol=1e-9)
    assert np.allclose(qd, 0.0, atol=1e-6) and np.allclose(qdd, 0.0, atol=1e-3)
    s = piece.progress(np.linspace(0.0, piece.duration_s, 200))
    assert np.all(np.diff(s) >= -1e-12) and s[0] == 0.0 and s[-1] == pytest.approx(1.0)
