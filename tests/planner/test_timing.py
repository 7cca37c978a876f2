"""Timing: TOPP-RA under the limits at 1 kHz, Ruckig's jerk, assembly."""

from __future__ import annotations

import numpy as np
import pytest

from planner.timing import (
    GeometricPath,
    TimingOptions,
    assemble,
    check_limits,
    hold,
    ruckig_move,
    toppra_path,
)


@pytest.fixture(scope="module")
def waypoints(robot):
    q_goal = np.array([0.7, 0.6, 0.2, 0.2, 0.3])
    bump = 0.05 * np.sin(np.linspace(0.0, np.pi, 17))[:, None]
    return np.linspace(robot.q_home, q_goal, 17) + bump


PLAIN = TimingOptions(jerk_limited=False)


def test_toppra_respects_limits_at_1khz(robot, waypoints):
    piece = toppra_path(robot, GeometricPath(waypoints), "transfer", PLAIN)
    report = check_limits(robot, [piece], rate_hz=1000.0)
    assert report.velocity <= 1.0
    assert report.acceleration <= 1.0
    # Time-optimal: some joint rides its velocity or acceleration limit.
    assert max(report.velocity, report.acceleration) > 0.9
    q, qd, _ = piece.evaluate(np.array([0.0, piece.duration_s]))
    assert np.allclose(q, waypoints[[0, -1]], atol=1e-9)
    assert np.allclose(qd, 0.0, atol=1e-6)


def test_toppra_not_slower_than_a_single_joint_bound(robot, waypoints):
    piece = toppra_path(robot, GeometricPath(waypoints), "transfer", PLAIN)
    # Lower bound: the largest joint travel at the velocity limit, ignoring
    # acceleration; the time-optimal result sits above it and not far.
    travel = np.abs(np.diff(waypoints, axis=0)).sum(axis=0)
    bound = float(np.max(travel / robot.velocity))
    assert bound < piece.duration_s < 3.0 * bound


def test_gravity_torque_option_runs_and_is_not_faster(robot, waypoints):
    path = GeometricPath(waypoints)
    plain = toppra_path(robot, path, "a", PLAIN)
    torque = toppra_path(robot, path, "b", TimingOptions(gravity_torque=True,
                                                         jerk_limited=False))
    assert torque.duration_s >= plain.duration_s - 1e-9


def test_jerk_limited_default_keeps_every_limit_and_the_path(robot, waypoints):
    path = GeometricPath(waypoints)
    optimal = toppra_path(robot, path, "optimal", PLAIN)
    smooth = toppra_path(robot, path, "smooth")
    report = check_limits(robot, [smooth], rate_hz=1000.0)
    assert report.velocity <= 1.0 and report.acceleration <= 1.0
    assert report.jerk <= 1.0
    # Still time-optimal-ish: not faster than TOPP-RA, within 3x of it.
    assert optimal.duration_s <= smooth.duration_s < 3.0 * optimal.duration_s
    # The same geometric path: every sample lies on the spline.
    t = np.linspace(0.0, smooth.duration_s, 300)
    q, qd, qdd = smooth.evaluate(t)
    dense = path.sample(20_001)
    gap = np.min(np.linalg.norm(q[:, None, :] - dense[None, ::20, :], axis=-1), axis=1)
    assert gap.max() < 5e-3
    assert np.allclose(q[[0, -1]], waypoints[[0, -1]], atol=1e-9)
    assert np.allclose(qd[[0, -1]], 0.0, atol=1e-9) and np.allclose(qdd[[0, -1]], 0.0, atol=1e-6)


def test_ruckig_is_jerk_limited(robot):
    q_goal = np.array([0.7, 0.6, 0.2, 0.2, 0.3])
    piece = ruckig_move(robot, robot.q_home, q_goal, "move")
    report = check_limits(robot, [piece], rate_hz=1000.0)
    assert report.velocity <= 1.0 + 1e-9
    assert report.acceleration <= 1.0 + 1e-9
    assert report.jerk <= 1.0 + 1e-6
    q, _, _ = piece.evaluate(np.array([piece.duration_s]))
    assert np.allclose(q[0], q_goal, atol=1e-9)


def test_assemble_samples_at_rate_and_keeps_events(robot, waypoints):
    path = GeometricPath(waypoints)
    pieces = [
        toppra_path(robot, path, "go"),
        hold(robot, waypoints[-1], 0.6, "close", "close"),
        toppra_path(robot, GeometricPath(waypoints[::-1]), "back"),
    ]
    trajectory = assemble(robot, pieces, rate_hz=100.0)
    assert np.all(np.diff(trajectory.t) > 0)
    assert np.diff(trajectory.t).max() <= 0.01 + 1e-12
    assert trajectory.duration_s == pytest.approx(sum(p.duration_s for p in pieces))
    assert [s.name for s in trajectory.segments] == ["go", "close", "back"]
    assert trajectory.gripper[0].action == "close"
    assert trajectory.gripper[0].t_s == pytest.approx(pieces[0].duration_s)
    assert np.allclose(trajectory.q[-1], waypoints[0], atol=1e-9)
    # Round trip through JSON.
    from scenes.trajectory import Trajectory

    again = Trajectory.from_json(trajectory.to_json())
    assert np.array_equal(again.q, trajectory.q)
    assert again.gripper == trajectory.gripper


def test_natural_cubic_is_scipys_natural_spline() -> None:
    """The numpy spline the planner times is scipy's natural CubicSpline
    (what TOPP-RA's interpolator builds), with its first three derivatives."""
    from scipy.interpolate import CubicSpline

    from planner.timing import NaturalCubic

    rng = np.random.default_rng(3)
    for count in (2, 3, 6, 17):
        x = np.concatenate([[0.0], np.cumsum(rng.uniform(0.2, 1.0, count - 1))])
        y = rng.normal(size=(count, 5))
        ours, scipys = NaturalCubic(x, y), CubicSpline(x, y, bc_type="natural")
        s = np.linspace(x[0] - 0.1, x[-1] + 0.1, 501)
        for order in range(4):
            assert np.allclose(ours(s, order), scipys(s, order), rtol=0, atol=1e-9), order
        assert ours(float(x[1]), 1).shape == (5,)


def test_the_robot_files_limits_are_within_the_datasheets_line(robot) -> None:
    """Every joint's velocity and acceleration limit is one the MX-28 can
    give at 12 V against the gravity it holds (planner/limits.py, no
    derating: the derated table is in the robot file's comments)."""
    from planner.limits import joint_bounds

    for joint, bound in zip(robot.joints, joint_bounds(robot, derate=1.0), strict=True):
        assert joint.velocity_rad_s <= bound.velocity_rad_s, joint.name
        assert joint.acceleration_rad_s2 <= bound.acceleration_rad_s2, joint.name
    shoulder = joint_bounds(robot)[1]  # derated: the one the file says it exceeds
    assert shoulder.velocity_rad_s == pytest.approx(1.54, abs=0.01)


def test_the_top_view_draws_the_table_and_the_tool_path(tmp_path, scene) -> None:
    """The demo's top view (out/demo/top.png): a real PNG of the lab task."""
    from planner.plan import Planner
    from planner.plots import plot_top_view
    from planner.workspace import ik_map

    trajectory = Planner(scene).pick_and_place(scene.robot.q_home, (2, 2), (9, 9)).trajectory
    out = tmp_path / "top.png"
    plot_top_view(scene, ik_map(scene), trajectory, out)
    from PIL import Image

    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape[0] > 400 and image.shape[1] > 400
    path_pixels = np.all(np.abs(image.astype(int) - [0, 151, 167]) < 30, axis=-1)
    assert path_pixels.sum() > 300  # the tool path's colour is drawn


def test_the_numpy_time_optimal_profile_is_toppras(robot):
    # The flow timing's reachability analysis (no TOPP-RA import on the
    # planning path) against TOPP-RA on the same grid and limits.
    from planner.timing import TimingOptions, _time_optimal, _toppra_once

    rng = np.random.default_rng(3)
    for _ in range(6):
        steps = rng.uniform(-0.8, 0.8, size=(4, robot.dof))
        waypoints = robot.q_home + np.vstack([np.zeros(robot.dof), np.cumsum(steps, axis=0)])
        path = GeometricPath(np.clip(waypoints, robot.lower, robot.upper))
        ours = _time_optimal(robot, path, 100, 0.95)
        theirs = _toppra_once(robot, path, "x", TimingOptions(jerk_limited=False,
                                                              gridpoints=100), 0.95)
        assert ours[2][-1] == pytest.approx(theirs.duration_s, rel=1e-2)
        assert ours[1][0] == 0.0 and ours[1][-1] == 0.0  # rest to rest
