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
    """Every joint's velocity and acceleration limit is one the MX-28 gives
    at the robot file's derating against the gravity it holds
    (planner/limits.py), and the shoulder, the loaded joint, is held to it."""
    from planner.limits import joint_bounds

    assert robot.servo.derating == pytest.approx(0.6)
    bounds = joint_bounds(robot)
    for joint, bound in zip(robot.joints, bounds, strict=True):
        assert joint.velocity_rad_s <= bound.velocity_rad_s, joint.name
        assert joint.acceleration_rad_s2 <= bound.acceleration_rad_s2, joint.name
    shoulder = bounds[1]
    assert 1.2 < shoulder.gravity_nm < 1.5  # 72 g servos at the joints, a 50 g totem
    assert shoulder.acceleration_rad_s2 < 6.0  # the old limit exceeded it


def test_a_limit_over_the_derated_line_is_caught(robot) -> None:
    """The check above can fail: at derating 0.5 the shoulder has no torque
    left to accelerate the stretched arm, and its limits exceed the bounds."""
    from planner.limits import joint_bounds

    shoulder = joint_bounds(robot, derate=0.5)[1]
    assert robot.joints[1].acceleration_rad_s2 > shoulder.acceleration_rad_s2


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


def test_a_spliced_path_is_the_lines_own_curve_and_c2_where_it_joins() -> None:
    """``GeometricPath.spliced``: over the kept points it is the line's own
    spline (moved onto the path's parameter), before the blend it is the
    path's own, and at both joints value, slope and curvature agree."""
    from planner.timing import GeometricPath

    rng = np.random.default_rng(5)
    line = GeometricPath(np.cumsum(rng.normal(scale=0.05, size=(11, 5)), axis=0))
    head = line.waypoints[0] + np.cumsum(rng.normal(scale=0.2, size=(12, 5)), axis=0)[::-1]
    count, blend = 5, 4
    path = GeometricPath(np.vstack([head, line.waypoints[-count:]]))
    for at_end, joined, kept in ((True, path, line), (False, _reversed(path), _reversed(line))):
        spliced = joined.spliced(kept, count, at_end, blend)
        x, n = joined.s, len(joined.waypoints)
        j, k = (n - count, n - count - blend) if at_end else (count - 1, count - 1 + blend)
        inside = np.linspace(*sorted((x[j], x[-1] if at_end else 0.0)), 50)
        size = len(kept.waypoints)
        lo, hi = (size - count, size - 1) if at_end else (0, count - 1)
        sigma = np.interp(inside, x[[j, -1]] if at_end else x[[0, j]], kept.s[[lo, hi]])
        assert np.allclose(spliced.spline(inside), kept.spline(sigma), atol=1e-12)
        outside = np.linspace(*sorted((x[k], 0.0 if at_end else 1.0)), 50)
        assert np.allclose(spliced.spline(outside), joined.spline(outside), atol=1e-12)
        for knot in (x[j], x[k]):
            for order in range(3):
                left, right = (spliced.spline(knot + d, order) for d in (-1e-9, 1e-9))
                assert np.allclose(left, right, rtol=1e-5, atol=1e-5), (at_end, knot, order)
        assert np.allclose(spliced.spline(np.array([0.0, 1.0])),
                           joined.waypoints[[0, -1]], atol=1e-12)


def _reversed(path):
    from planner.timing import GeometricPath

    return GeometricPath(path.waypoints[::-1])


def test_piecewise_polynomials_add_move_and_join() -> None:
    """The pieces a splice is made of: the quintic meets its ends to the
    second derivative; ``plus``, ``mapped`` and ``joined`` keep the curve."""
    from planner.timing import NaturalCubic, joined, quintic_hermite

    rng = np.random.default_rng(7)
    start, end = ([rng.normal(size=3) for _ in range(3)] for _ in range(2))
    quintic = quintic_hermite(0.2, 0.7, tuple(start), tuple(end))
    for order in range(3):
        assert np.allclose(quintic(0.2, order), start[order], atol=1e-9)
        assert np.allclose(quintic(0.7, order), end[order], atol=1e-9)
    cubic = NaturalCubic(np.linspace(0.0, 1.0, 6), rng.normal(size=(6, 3)))
    s = np.linspace(0.21, 0.79, 9)  # not on a knot
    for order in range(4):
        assert np.allclose(cubic.between(1, 4).plus(quintic)(s, order),
                           cubic(s, order) + quintic(s, order), atol=1e-9)
    moved = cubic.between(2, 5).mapped(0.0, 2.0)  # [0.4, 1] onto [0, 2]
    u = np.linspace(0.0, 2.0, 7)
    assert np.allclose(moved(u), cubic(0.4 + 0.3 * u), atol=1e-12)
    assert np.allclose(moved(u, 1), 0.3 * cubic(0.4 + 0.3 * u, 1), atol=1e-12)
    again = joined([cubic.between(0, 2), cubic.between(2, 5)])
    assert np.allclose(again(np.linspace(0.0, 1.0, 11)), cubic(np.linspace(0.0, 1.0, 11)))
