"""Planning sections: armplan's planner, the lab report's method, pyroboplan.

Every method moves from home to the grasp point of every reachable (green
or yellow) cell of the lab scene, in the same world: the standing totems,
the one in the goal cell being the grasped one (the fingers may touch it,
as the scene allows). Every result is judged by the same check, armplan's
collision checker (exact numpy distances, FCL for the tilted carried totem,
bounded motion between samples, the scene's 5 mm clearance), on the motion's
own samples.

- ours: ``Planner.plan_to_cell`` (IK seeds, IPOPT, collision check, timing):
  transfer towards 5 cm above the cell, flowing into the straight descent
  (vertical over the last 2 cm).
- report: IK (the branch nearest home), then a quintic joint blend in 51
  steps; its duration is the shortest quintic within the same velocity,
  acceleration and jerk limits (``driver.moves.quintic_duration``).
- pyroboplan: RRT-Connect to the report's IK goal, shortcutting, its
  trapezoidal-velocity timing at the same limits.

And armplan's pick-and-place: the lab totem from (2, 2) to every free
reachable cell, home to home, timed per task.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from bench.peers.common import approach_deviation
from bench.reference import Meter
from bench.stats import summary
from collision.checker import WorldState
from driver.moves import quintic_duration, quintic_path
from planner.ik import solve_ik
from planner.plan import Planner
from planner.workspace import Reach, cell_target
from scenes import DEFAULT_SCENE
from scenes.scene import Scene, load_scene

__all__ = ["run_plan", "run_rrt"]

QUINTIC_STEPS = 51


def _world(scene: Scene, cell: tuple[int, int]) -> WorldState:
    return WorldState(scene.totems, cell if scene.totem_at(cell) is not None else None, None)


def _speed_at(trajectory, t_s: float) -> float:  # type: ignore[no-untyped-def]
    return float(np.linalg.norm([np.interp(t_s, trajectory.t, trajectory.qd[:, j])
                                 for j in range(trajectory.dof)]))


PICK = (2, 2)
"""The lab totem's cell: picked and placed in every free reachable cell."""


def _pick_and_place_ms(meter: Meter, planner: Planner, scene: Scene,
                       cells: list[tuple[int, int]]) -> list[float]:
    """Wall time of ``Planner.pick_and_place`` from home, the lab totem from
    PICK to each free reachable cell and home again [ms] (every task is
    planned against the same lab table; none is executed; ``meter`` gets
    their CPU time against the reference workload). The carrying
    NLPs are loaded first, outside the timing, as the home-to-cell one is."""
    planner.warm_up()
    out = []
    for place in cells:
        if place == PICK or scene.totem_at(place) is not None:
            continue
        started = time.perf_counter()
        meter.time(planner.pick_and_place, scene.robot.q_home, PICK, place)
        out.append(1e3 * (time.perf_counter() - started))
    return out


def run_plan(paths_file: str) -> dict:
    """Ours and the report's method; saves goals and transfer paths for the
    pyroboplan and timing sections."""
    scene = load_scene(DEFAULT_SCENE)
    robot = scene.robot
    planner = Planner(scene)
    started = time.perf_counter()
    planner.plan_to_cell(robot.q_home, (9, 9))  # builds the NLP once
    warmup_ms = 1e3 * (time.perf_counter() - started)
    cells = [c.cell for c in planner.reach.values() if c.status is not Reach.RED]
    checker = planner.checker
    ours = {"plan_ms": [], "duration_s": [], "collisions": 0, "failures": [],
            "stage_ms": {}, "min_clearance_m": [], "approach_xy_m": [], "approach_tilt_rad": [],
            "peak_jerk": [], "path_rad": [], "rounds": []}
    report = {"plan_us": [], "duration_s": [], "collisions": 0, "failures": [],
              "collided_cells": [], "min_clearance_m": [], "approach_xy_m": [],
              "approach_tilt_rad": [], "peak_jerk": []}
    ratio_duration = []
    meter = Meter()  # the plans' CPU time, each against the reference workload
    saved: dict[str, np.ndarray] = {}
    for cell in cells:
        world = _world(scene, cell)
        key = f"{cell[0]}_{cell[1]}"
        # --- ours
        started = time.perf_counter()
        try:
            result = meter.time(planner.plan_to_cell, robot.q_home, cell)
        except Exception as error:
            ours["failures"].append(f"{cell}: {type(error).__name__}: {error}")
            result = None
        elapsed_ms = 1e3 * (time.perf_counter() - started)
        if result is not None:
            trajectory = result.trajectory
            ours["plan_ms"].append(elapsed_ms)
            ours["duration_s"].append(trajectory.duration_s)
            # the joint-space path's length (deterministic: same plan, same length)
            ours["path_rad"].append(float(np.sum(np.linalg.norm(np.diff(trajectory.q, axis=0),
                                                                axis=1))))
            ours["rounds"].append(result.rounds)
            for stage, value in result.timing_ms.items():
                ours["stage_ms"].setdefault(stage, []).append(value)
            check = checker.check_path(trajectory.q, world)
            ours["collisions"] += not check.collision_free
            ours["min_clearance_m"].append(check.min_clearance.distance_m)
            grasp = cell_target(scene, planner.reach, cell)  # a tilted cell's axis
            xy, tilt = approach_deviation(robot, trajectory.q, grasp.position_m,
                                          scene.straight_m, grasp.rotation())
            ours["approach_xy_m"].append(xy)
            ours["approach_tilt_rad"].append(tilt)
            # Peak joint jerk over the limit, by differences of the sampled
            # acceleration (the driver's 100 Hz samples).
            jerk = np.abs(np.diff(trajectory.qdd, axis=0)) / np.diff(trajectory.t)[:, None]
            ours["peak_jerk"].append(float(np.max(jerk / robot.jerk)))
            saved[f"duration_{key}"] = np.array(trajectory.duration_s)
            # The transfer's geometric path as the planner timed it (its
            # waypoints rebuild the same spline), for the timing section.
            saved[f"transfer_{key}"] = result.waypoints[0]
            segment = trajectory.segments[0]
            if _speed_at(trajectory, segment.t1_s) < 1e-9:  # timed alone, rest to rest
                saved[f"transfer_s_{key}"] = np.array(segment.t1_s - segment.t0_s)
        # --- the report's method: IK, then the quintic
        started = time.perf_counter()
        try:
            q_goal = solve_ik(robot, planner.grasp_point(cell), q_ref=robot.q_home)[0].q
        except Exception as error:
            report["failures"].append(f"{cell}: {type(error).__name__}: {error}")
            continue
        path = quintic_path(robot.q_home, q_goal, QUINTIC_STEPS)
        report["plan_us"].append(1e6 * (time.perf_counter() - started))
        saved[f"goal_{key}"] = q_goal
        duration = quintic_duration(robot, robot.q_home, q_goal, margin=0.0)
        report["duration_s"].append(duration)
        # A quintic rest-to-rest blend over T has its peak jerk 60 dq / T^3 at the ends.
        report["peak_jerk"].append(float(np.max(
            60.0 * np.abs(q_goal - robot.q_home) / duration**3 / robot.jerk)))
        check = checker.check_path(path, world)
        report["min_clearance_m"].append(check.min_clearance.distance_m)
        xy, tilt = approach_deviation(robot, quintic_path(robot.q_home, q_goal, 501),
                                      planner.grasp_point(cell), scene.straight_m)
        report["approach_xy_m"].append(xy)
        report["approach_tilt_rad"].append(tilt)
        saved[f"grasp_{key}"] = planner.grasp_point(cell)
        if not check.collision_free:
            report["collisions"] += 1
            contact = check.first_contact
            report["collided_cells"].append(
                f"{cell}: {contact.link}-{contact.obj} {1e3 * contact.distance_m:.1f} mm")
        if result is not None:
            ratio_duration.append(result.trajectory.duration_s / duration)
    np.savez(paths_file, **saved)
    pick_place_meter = Meter()
    pick_place_ms = _pick_and_place_ms(pick_place_meter, planner, scene, cells)
    n = len(cells)
    return {
        "cells": n,
        "jerk_rad_s3": [float(v) for v in robot.jerk],
        "warmup_ms": warmup_ms,
        "ours": {
            "plan_ms": summary(ours["plan_ms"]),
            "cpu_over_reference": meter.median_ratio(),
            "stage_ms": {k: summary(v) for k, v in ours["stage_ms"].items()},
            "duration_s": summary(ours["duration_s"]),
            "path_rad": summary(ours["path_rad"]),
            "rounds_total": int(sum(ours["rounds"])),
            "planned": len(ours["plan_ms"]),
            "failures": ours["failures"],
            "collisions": ours["collisions"],
            "collision_rate": ours["collisions"] / n,
            "min_clearance_m": min(ours["min_clearance_m"], default=None),
            "approach_xy_m": summary(ours["approach_xy_m"]),
            "approach_tilt_rad": summary(ours["approach_tilt_rad"]),
            "peak_jerk_over_limit": summary(ours["peak_jerk"]),
        },
        "report": {
            "plan_us": summary(report["plan_us"]),
            "duration_s": summary(report["duration_s"]),
            "planned": len(report["plan_us"]),
            "failures": report["failures"],
            "collisions": report["collisions"],
            "collision_rate": report["collisions"] / n,
            "collided_cells": report["collided_cells"],
            "min_clearance_m": min(report["min_clearance_m"], default=None),
            "approach_xy_m": summary(report["approach_xy_m"]),
            "approach_tilt_rad": summary(report["approach_tilt_rad"]),
            "peak_jerk_over_limit": summary(report["peak_jerk"]),
        },
        "pick_place": {"pick": list(PICK), "places": len(pick_place_ms),
                       "plan_ms": summary(pick_place_ms),
                       "cpu_over_reference": pick_place_meter.median_ratio()},
        "ratio_duration_ours_over_report": summary(ratio_duration),
        "ratio_plan_time_ours_over_report": (
            statistics.median(ours["plan_ms"]) * 1e3 / statistics.median(report["plan_us"])
            if ours["plan_ms"] and report["plan_us"] else None),
    }


def _model_agreement(scene: Scene, samples: int = 300) -> dict:
    """pyroboplan's collision model against our checker at random configurations."""
    import pinocchio as pin

    from bench.peers.pyroboplan_rrt import build_collision_model
    from collision.checker import CollisionChecker
    from scenes.dynamics import build_model

    robot = scene.robot
    model = build_model(robot)
    geometry = build_collision_model(scene, model, 0.0, None)
    data, geometry_data = model.createData(), geometry.createData()
    checker = CollisionChecker(scene)
    world = WorldState(scene.totems, None, None)
    rng = np.random.default_rng(3)
    pairs = agree = 0
    gap = 0.0
    for _ in range(samples):
        q = rng.uniform(robot.lower, robot.upper)
        pin.computeDistances(model, data, geometry, geometry_data, q)
        ours = checker.pair_distances(q, world)
        for k, pair in enumerate(geometry.collisionPairs):
            a = geometry.geometryObjects[pair.first].name
            b = geometry.geometryObjects[pair.second].name
            theirs = geometry_data.distanceResults[k].min_distance
            mine = ours.get((a, b), ours.get((b, a)))
            pairs += 1
            agree += (theirs > 0) == (mine > 0)
            if theirs > 0 and mine > 0 and "table" not in (a, b):
                gap = max(gap, abs(theirs - mine))
    return {"configurations": samples, "pairs": pairs, "sign_agreement": agree / pairs,
            "max_gap_free_non_table_m": gap, "checked_pairs": len(geometry.collisionPairs)}


def run_rrt(paths_file: str, max_planning_time_s: float = 5.0) -> dict:
    """pyroboplan RRT-Connect + shortcutting + trapezoidal timing, every goal."""
    from bench.peers.pyroboplan_rrt import PyroboplanPeer
    from collision.checker import CollisionChecker

    scene = load_scene(DEFAULT_SCENE)
    robot = scene.robot
    goals = np.load(paths_file)
    peer = PyroboplanPeer(scene, max_planning_time_s)
    checker = CollisionChecker(scene)
    keys = sorted(k for k in goals.files if k.startswith("goal_"))
    plan_ms, rrt_ms, shortcut_ms, durations, waypoints = [], [], [], [], []
    failures, collided = [], []
    approach_xy, approach_tilt = [], []
    ratio_vs_report, ratio_vs_ours = [], []
    for index, key in enumerate(keys):
        cell = tuple(int(v) for v in key.split("_")[1:])
        q_goal = goals[key]
        grasped = cell if scene.totem_at(cell) is not None else None
        result = peer.plan(robot.q_home, q_goal, grasped, seed=index)
        if not result.success:
            failures.append(f"{cell}: {result.message}")
            continue
        plan_ms.append(result.plan_ms)
        rrt_ms.append(result.rrt_ms)
        shortcut_ms.append(result.shortcut_ms)
        durations.append(result.duration_s)
        waypoints.append(result.waypoints)
        check = checker.check_path(result.samples, _world(scene, cell))
        if not check.collision_free:
            contact = check.first_contact
            collided.append(f"{cell}: {contact.link}-{contact.obj} "
                            f"{1e3 * contact.distance_m:.1f} mm")
        report_s = quintic_duration(robot, robot.q_home, q_goal, margin=0.0)
        ratio_vs_report.append(result.duration_s / report_s)
        xy, tilt = approach_deviation(robot, result.samples, goals[f"grasp_{key[5:]}"],
                                      scene.straight_m)
        approach_xy.append(xy)
        approach_tilt.append(tilt)
        ours_key = f"duration_{key[5:]}"
        if ours_key in goals.files:
            ratio_vs_ours.append(float(goals[ours_key]) / result.duration_s)
    n = len(keys)
    return {
        "cells": n,
        "max_planning_time_s": max_planning_time_s,
        "plan_ms_note": "collision model build + RRT-Connect + shortcutting + trapezoidal timing",
        "planned": len(plan_ms),
        "failures": failures,
        "success_rate": len(plan_ms) / n if n else 0.0,
        "collisions": len(collided),
        "collision_rate": len(collided) / n if n else 0.0,
        "collided_cells": collided,
        "plan_ms": summary(plan_ms),
        "rrt_ms": summary(rrt_ms),
        "shortcut_ms": summary(shortcut_ms),
        "duration_s": summary(durations),
        "waypoints_after_shortcut": summary([float(w) for w in waypoints]),
        "ratio_duration_over_report": summary(ratio_vs_report),
        "approach_xy_m": summary(approach_xy),
        "approach_tilt_rad": summary(approach_tilt),
        "ratio_duration_ours_over_rrt": summary(ratio_vs_ours),
        "model_agreement": _model_agreement(scene),
    }
