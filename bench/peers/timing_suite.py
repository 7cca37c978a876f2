"""Timing section: TOPP-RA against the time-optimal bound of the same path,
and Ruckig's jerk-limited duration for the same endpoints.

On each of the planner's transfer paths (home to above a cell: the
waypoints of the path the planner verified and timed, rebuilt into the same
:class:`planner.timing.GeometricPath` spline):

- ``toppra``: :func:`planner.timing.toppra_path` as the planner runs it
  (200 grid intervals, 95 % of the limits, checked at 1 kHz);
- ``dense``: TOPP-RA at 100 % of the limits on a 2,000-interval grid, the
  time-optimal timing of this path up to discretization (and, to tell the
  causes of the gap apart, the 200-interval grid at 100 % without the
  1 kHz check);
- ``bound``: a lower bound no timing of the path can beat: per joint, the
  rest-to-rest bang-bang time over its total travel along the path at its
  velocity and acceleration limits, the largest over the joints;
- ``ruckig``: :func:`planner.timing.ruckig_move`, the jerk-limited
  time-optimal rest-to-rest move between the same endpoints (the straight
  joint line, not this path);
- ``endpoint_bound``: the bang-bang bound over the endpoints' joint distance
  (what Ruckig would reach with infinite jerk).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from bench.reference import Meter
from bench.stats import summary
from planner.exceptions import TimingFailed
from planner.timing import GeometricPath, TimingOptions, ruckig_move, toppra_path
from scenes import DEFAULT_SCENE
from scenes.scene import load_scene

__all__ = ["bang_bang_s", "run"]

DENSE_GRID = 2000


def bang_bang_s(distance: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray) -> float:
    """Largest per-joint rest-to-rest time over ``distance`` [rad] under the limits [s]."""
    distance = np.abs(distance)
    cruise = distance >= velocity**2 / acceleration
    t = np.where(cruise, distance / velocity + velocity / acceleration,
                 2.0 * np.sqrt(distance / acceleration))
    return float(np.max(t))


def _plain_toppra_s(robot, path: GeometricPath, grid: int, scale: float) -> float:  # type: ignore[no-untyped-def]
    """One TOPP-RA run, no limit check afterwards [s]."""
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    v, a = scale * robot.velocity, scale * robot.acceleration
    instance = algo.TOPPRA(
        [constraint.JointVelocityConstraint(np.stack([-v, v], axis=1)),
         constraint.JointAccelerationConstraint(np.stack([-a, a], axis=1))],
        path.toppra(),
        gridpoints=np.linspace(0.0, 1.0, grid + 1),
        solver_wrapper="seidel",
        parametrizer="ParametrizeConstAccel",
    )
    timed = instance.compute_trajectory(0.0, 0.0)
    return float("nan") if timed is None else float(timed.duration)


def run(paths_file: str) -> dict:
    scene = load_scene(DEFAULT_SCENE)
    robot = scene.robot
    paths = np.load(paths_file)
    keys = sorted(k for k in paths.files if k.startswith("transfer_")
                  and not k.startswith("transfer_s_"))
    rows: dict[str, list[float]] = {k: [] for k in (
        "toppra_s", "dense_s", "bound_s", "ruckig_s", "endpoint_bound_s", "toppra_ms",
        "ruckig_us", "plain_s", "coarse_full_limits_s", "rebuilt_over_planner",
        "toppra_over_dense", "plain_over_dense", "toppra_over_bound", "dense_over_bound",
        "ruckig_over_endpoint_bound", "toppra_over_ruckig")}
    options = TimingOptions()
    # If the planner smooths TOPP-RA's profile for a jerk limit, time the
    # same path without that step too, to tell its cost apart.
    names = {f.name for f in dataclasses.fields(TimingOptions)}
    plain = (dataclasses.replace(options, jerk_limited=False)
             if "jerk_limited" in names and options.jerk_limited else None)
    failures: list[str] = []
    meter = Meter()  # TOPP-RA's CPU time per path, each against the reference workload
    for key in keys:
        path = GeometricPath(paths[key])
        if path.is_point:
            continue
        started = time.perf_counter()
        try:
            toppra_s = meter.time(toppra_path, robot, path, key, options).duration_s
        except TimingFailed as error:
            failures.append(f"{key}: {error}")
            continue
        rows["toppra_ms"].append(1e3 * (time.perf_counter() - started))
        plain_s = math.nan
        if plain is not None:
            plain_s = toppra_path(robot, path, key, plain).duration_s
            rows["plain_s"].append(plain_s)
        dense_s = _plain_toppra_s(robot, path, DENSE_GRID, 1.0)
        if plain is not None:
            rows["plain_over_dense"].append(plain_s / dense_s)
        coarse_full_s = _plain_toppra_s(robot, path, options.gridpoints, 1.0)
        rows["coarse_full_limits_s"].append(coarse_full_s)
        travel = np.sum(np.abs(np.diff(path.sample(4000), axis=0)), axis=0)
        bound_s = bang_bang_s(travel, robot.velocity, robot.acceleration)
        q0, q1 = path.waypoints[0], path.waypoints[-1]
        started = time.perf_counter()
        ruckig_s = ruckig_move(robot, q0, q1, key).duration_s
        rows["ruckig_us"].append(1e6 * (time.perf_counter() - started))
        endpoint_s = bang_bang_s(q1 - q0, robot.velocity, robot.acceleration)
        for name, value in (("toppra_s", toppra_s), ("dense_s", dense_s), ("bound_s", bound_s),
                            ("ruckig_s", ruckig_s), ("endpoint_bound_s", endpoint_s)):
            rows[name].append(value)
        own = f"transfer_s_{key[len('transfer_'):]}"
        if own in paths.files:
            rows["rebuilt_over_planner"].append(toppra_s / float(paths[own]))
        rows["toppra_over_dense"].append(toppra_s / dense_s)
        rows["toppra_over_bound"].append(toppra_s / bound_s)
        rows["dense_over_bound"].append(dense_s / bound_s)
        rows["ruckig_over_endpoint_bound"].append(ruckig_s / endpoint_s)
        rows["toppra_over_ruckig"].append(toppra_s / ruckig_s)
    return {
        "paths": len(rows["toppra_s"]),
        "toppra_gridpoints": options.gridpoints,
        "toppra_limit_scale": options.limit_scale,
        "timing_options": {k: v for k, v in dataclasses.asdict(options).items()
                           if isinstance(v, (int, float, bool, str))},
        "jerk_rad_s3": [float(v) for v in robot.jerk],
        "velocity_rad_s": [float(v) for v in robot.velocity],
        "acceleration_rad_s2": [float(v) for v in robot.acceleration],
        "dense_gridpoints": DENSE_GRID,
        "failures": failures,
        "toppra_cpu_over_reference": meter.median_ratio(),
        **{k: summary(v) for k, v in rows.items()},
    }
