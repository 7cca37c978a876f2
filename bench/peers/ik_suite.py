"""IK section: armplan's closed form against the toolbox and Pinocchio DLS.

Targets: the 81 cells' grasp points, pointing down with a free yaw, and
random reachable full poses (FK of random configurations within the
limits). Every solution is verified by armplan's FK (checked against the
toolbox's fkine to 1e-15 at the start); a target is solved when the
solution is within the limits, within ``POSITION_TOL_M`` of the position
and within ``ROTATION_TOL_RAD`` of the rotation (the approach axis with a
free yaw). Branches: the peers are run again from fixed random seeds, one
local search each, and their distinct solutions counted.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np

from bench.peers.common import (
    BRANCH_TOL_RAD,
    POSITION_TOL_M,
    ROTATION_TOL_RAD,
    distinct_branches,
    pose_errors,
    within_limits,
)
from bench.peers.pin_dls_ik import DlsIk
from bench.peers.rtb_ik import FREE_YAW_MASK, FULL_MASK, RtbIk
from bench.reference import Meter
from planner.ik import IkStatus, solve_ik_batch
from scenes import DEFAULT_SCENE
from scenes.kinematics import fk, tool_down_rotation
from scenes.scene import load_scene

__all__ = ["run"]

Solve = Callable[[np.ndarray, np.ndarray, int | None], tuple[np.ndarray, bool]]


def _accuracy(ok: np.ndarray, dp: np.ndarray, dr: np.ndarray) -> dict[str, float | None]:
    if not np.any(ok):
        return {"pos_err_median_m": None, "pos_err_max_m": None,
                "rot_err_median_rad": None, "rot_err_max_rad": None}
    return {
        "pos_err_median_m": float(np.median(dp[ok])),
        "pos_err_max_m": float(np.max(dp[ok])),
        "rot_err_median_rad": float(np.median(dr[ok])),
        "rot_err_max_rad": float(np.max(dr[ok])),
    }


SINGLE_TARGETS = 500
"""Targets timed one call each, beside the batched call."""


def _ours(robot, position, rotation, repeats: int) -> dict:  # type: ignore[no-untyped-def]
    def run():  # type: ignore[no-untyped-def]
        return solve_ik_batch(robot, position, rotation, robot.q_home, roll_symmetric=False)

    batch = run()  # warm-up, and the result measured
    samples = []
    meter = Meter()  # the batched call's CPU time against the reference workload
    for _ in range(repeats):
        started = time.perf_counter()
        meter.time(run)
        samples.append((time.perf_counter() - started) / len(position) * 1e6)
    n = len(position)
    single = []  # the same solver called with one target, as a caller with one goal does
    for i in range(min(n, SINGLE_TARGETS)):
        started = time.perf_counter()
        solve_ik_batch(robot, position[i : i + 1],
                       None if rotation is None else rotation[i : i + 1], robot.q_home,
                       roll_symmetric=False)
        single.append((time.perf_counter() - started) * 1e6)
    best = batch.q[:, 0, :]
    dp, dr = pose_errors(robot, best, position, rotation)
    solved = (batch.status == IkStatus.OK) & batch.within_limits[:, 0]
    ok = solved & (dp <= POSITION_TOL_M) & (dr <= ROTATION_TOL_RAD)
    # Every within-limit branch, not just the best, must reproduce the target.
    b = batch.q.shape[1]
    dp_all, dr_all = pose_errors(robot, batch.q.reshape(-1, 5), np.repeat(position, b, axis=0),
                                 None if rotation is None else np.repeat(rotation, b, axis=0))
    w = batch.within_limits.reshape(-1)
    return {
        "targets": n,
        "timed_targets": n,
        "us_per_target": statistics.median(samples),
        "us_note": f"one batched call, median of {repeats}",
        "cpu_over_reference": meter.median_ratio(),
        "us_single_median": statistics.median(single),
        "single_targets": len(single),
        "solved": int(ok.sum()),
        "success_rate": float(ok.mean()),
        **_accuracy(ok, dp, dr),
        "all_branches_pos_err_max_m": float(dp_all[w].max()) if w.any() else None,
        "all_branches_rot_err_max_rad": float(dr_all[w].max()) if w.any() else None,
        "branches_mean": float(batch.within_limits.sum(axis=1)[ok].mean()) if ok.any() else 0.0,
        "branches_total": int(batch.within_limits.sum()),
        "_q_branches": [batch.q[i][batch.within_limits[i]] for i in range(n)],
    }


def _peer(robot, solve: Solve, targets: np.ndarray, rotation_given: bool) -> dict:  # type: ignore[no-untyped-def]
    """One pass over ``targets`` from home (with the solver's restarts)."""
    n = len(targets)
    qs = np.full((n, robot.dof), np.nan)
    flags = np.zeros(n, dtype=bool)
    per_target = []
    for i in range(n):
        started = time.perf_counter()
        q, success = solve(targets[i], robot.q_home, None)
        per_target.append(time.perf_counter() - started)
        qs[i], flags[i] = q, success
    dp, dr = pose_errors(robot, qs, targets[:, :3, 3],
                         targets[:, :3, :3] if rotation_given else None)
    ok = flags & within_limits(robot, qs) & (dp <= POSITION_TOL_M) & (dr <= ROTATION_TOL_RAD)
    return {
        "targets": n,
        "timed_targets": len(per_target),
        "us_per_target": float(np.sum(per_target) / len(per_target) * 1e6),
        "us_per_target_median": float(np.median(per_target) * 1e6),
        "us_note": "loop of single-target calls, total / count",
        "solved": int(ok.sum()),
        "success_rate": float(ok.mean()),
        "reported_success_but_wrong": int((flags & ~ok).sum()),
        **_accuracy(ok, dp, dr),
    }


def _branches(robot, solve: Solve, targets: np.ndarray, rotation_given: bool,  # type: ignore[no-untyped-def]
              seeds: np.ndarray, ours: list[np.ndarray]) -> dict:
    """Distinct solutions from one local search per seed, against ours."""
    joints = slice(0, 5) if rotation_given else slice(0, 4)
    found_total = recovered = extra = ours_total = 0
    for i, target in enumerate(targets):
        solutions = []
        for seed in seeds:
            q, success = solve(target, seed, 1)
            if not success or not within_limits(robot, q):
                continue
            dp, dr = pose_errors(robot, q[None], target[None, :3, 3],
                                 target[None, :3, :3] if rotation_given else None)
            if dp[0] <= POSITION_TOL_M and dr[0] <= ROTATION_TOL_RAD:
                solutions.append(q)
        peer_count = distinct_branches(solutions, joints)
        mine = distinct_branches(list(ours[i]), joints)
        union = distinct_branches(list(ours[i]) + solutions, joints)
        found_total += peer_count
        ours_total += mine
        extra += union - mine
        recovered += peer_count - (union - mine)
    return {
        "targets": len(targets),
        "seeds": len(seeds),
        "branches_found": found_total,
        "ours_branches": ours_total,
        "ours_recovered": recovered,
        "peer_branches_not_in_ours": extra,
    }


def run(random_targets: int = 10_000, branch_targets: int = 200, branch_seeds: int = 8,
        ikine_targets: int = 10_000) -> dict:
    """The IK section; returns its results as JSON-able data."""
    scene = load_scene(DEFAULT_SCENE)
    robot = scene.robot
    rtb_ik, dls = RtbIk(robot), DlsIk(robot, seed=1)
    rng = np.random.default_rng(0)
    q_random = rng.uniform(robot.lower, robot.upper, size=(random_targets, robot.dof))
    poses = fk(robot, q_random)
    fk_gap = float(max(np.abs(rtb_ik.ets.fkine(q).A - t).max()
                       for q, t in zip(q_random[:200], poses[:200], strict=True)))
    cells = np.array([scene.grasp_position(c) for c in scene.cells])
    cell_targets = np.tile(np.eye(4), (len(cells), 1, 1))
    cell_targets[:, :3, :3] = tool_down_rotation(np.zeros(len(cells)))  # yaw masked
    cell_targets[:, :3, 3] = cells
    seeds = np.random.default_rng(2).uniform(robot.lower, robot.upper, (branch_seeds, robot.dof))

    peers: dict[str, Callable[[bool], Solve]] = {
        "rtb_ik_LM": lambda full: lambda t, q0, s: rtb_ik.solve_c(
            t, q0, FULL_MASK if full else FREE_YAW_MASK, s),
        "rtb_ikine_LM": lambda full: lambda t, q0, s: rtb_ik.solve_py(
            t, q0, FULL_MASK if full else FREE_YAW_MASK, s),
        "pin_dls": lambda full: lambda t, q0, s: dls.solve(t, q0, not full, s),
    }
    out: dict = {"fk_gap_ours_vs_rtb": fk_gap, "position_tol_m": POSITION_TOL_M,
                 "rotation_tol_rad": ROTATION_TOL_RAD, "branch_tol_rad": BRANCH_TOL_RAD,
                 "sets": {}}
    sets = {
        "cells": (cells, None, cell_targets, False, 200),
        "random": (poses[:, :3, 3], poses[:, :3, :3], poses, True, 20),
    }
    for set_name, (position, rotation, targets, full, repeats) in sets.items():
        ours = _ours(robot, position, rotation, repeats)
        branch_subset = slice(0, len(targets) if set_name == "cells" else branch_targets)
        ours_q = ours.pop("_q_branches")
        methods: dict = {"ours": ours}
        for name, make in peers.items():
            solve = make(full)
            # The toolbox's Python solver takes milliseconds per target: a subset
            # (the first targets of the same set) keeps the suite in its budget.
            subset = targets[:ikine_targets] if name == "rtb_ikine_LM" else targets
            methods[name] = _peer(robot, solve, subset, full)
            methods[name]["branch_search"] = _branches(
                robot, solve, targets[branch_subset], full, seeds, ours_q[branch_subset])
        branch_n = len(targets[branch_subset])
        methods["ours"]["branch_search"] = {
            "targets": branch_n,
            "branches_found": int(sum(distinct_branches(list(q), slice(0, 5 if full else 4))
                                      for q in ours_q[branch_subset])),
        }
        for name in peers:
            methods[name]["us_ratio_ours_over_peer"] = (
                ours["us_per_target"] / methods[name]["us_per_target"])
            methods[name]["speedup_peer_over_ours"] = (
                methods[name]["us_per_target"] / ours["us_per_target"])
        out["sets"][set_name] = methods
    return out
