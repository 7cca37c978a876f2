"""The IK-only workspace map against its regression file."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planner.ik import solve_ik_batch
from planner.workspace import TILT_SLACK_RAD, Reach, ik_map, ik_map_to_json
from scenes.kinematics import grasp_rotation

DATA = Path(__file__).parents[1] / "data" / "ik_map_lab.json"


def test_lab_map_matches_regression_file(scene):
    expected = json.loads(DATA.read_text())
    actual = ik_map_to_json(scene, ik_map(scene))
    assert len(actual["cells"]) == 81
    for got, want in zip(actual["cells"], expected["cells"], strict=True):
        assert got["cell"] == want["cell"]
        assert got["status"] == want["status"], got["cell"]
        assert got["branches"] == want["branches"], got["cell"]
        for key in ("raise_m", "tilt_rad"):
            if want[key] is None:
                assert got[key] is None, got["cell"]
            else:
                assert got[key] == pytest.approx(want[key], abs=1e-6), got["cell"]


def test_map_is_symmetric_and_consistent(scene):
    cells = {c.cell: c for c in ik_map(scene)}
    assert cells[(5, 5)].status is Reach.RED
    for (i, j), reach in cells.items():
        # The lab table is symmetric about the x axis (j -> 10 - j).
        assert cells[(i, 10 - j)].status is reach.status
    for reach in cells.values():
        if reach.status is Reach.YELLOW:
            assert 0.0 < reach.raise_m <= scene.max_raise_m
            # Just below the reported raise nothing is within limits.
            below = scene.grasp_position(reach.cell, reach.raise_m - 1e-6)
            assert not solve_ik_batch(scene.robot, below[None]).within_limits.any()
        if reach.status is Reach.GREEN:
            batch = solve_ik_batch(scene.robot, scene.grasp_position(reach.cell)[None])
            assert batch.within_limits.sum() == reach.branches >= 1
            assert reach.tilt_rad == 0.0
        if reach.tilt_rad and reach.status is not Reach.GREEN:
            # The smallest tilt: at it a branch is within the limits; nearer
            # straight down (beyond its slack) none is, nor straight down.
            assert 0.0 < abs(reach.tilt_rad) <= scene.max_tilt_rad
            at = scene.grasp_position(reach.cell)
            tilted = solve_ik_batch(scene.robot, at[None],
                                    grasp_rotation(at, reach.tilt_rad)[None])
            assert tilted.within_limits.any()
            nearer = math.copysign(abs(reach.tilt_rad) - TILT_SLACK_RAD - 1e-6, reach.tilt_rad)
            closer = solve_ik_batch(scene.robot, at[None], grasp_rotation(at, nearer)[None])
            assert not closer.within_limits.any(), reach.cell
            if reach.status is Reach.TILTED:
                assert tilted.within_limits.sum() == reach.branches and reach.raise_m is None
                assert not solve_ik_batch(scene.robot, at[None]).within_limits.any()


def test_counts(scene):
    statuses = [c.status for c in ik_map(scene)]
    counts = {r: statuses.count(r) for r in Reach}
    # at the 45 mm grasp height, the 5 mm a grasp may rise (the pads must
    # still cover 10 mm of the totem) reaches nothing more: no yellow cell
    assert counts == {Reach.GREEN: 36, Reach.YELLOW: 0, Reach.TILTED: 24, Reach.RED: 21}
    assert np.isfinite([c.raise_m for c in ik_map(scene) if c.raise_m is not None]).all()


def test_the_tilt_limit_decides_the_tilted_cells(scene):
    counts = {}
    for degrees in (0.0, 12.0, 15.0, 25.0):
        cells = ik_map(replace(scene, max_tilt_rad=math.radians(degrees)))
        counts[degrees] = sum(c.status is Reach.TILTED for c in cells)
        assert all(abs(c.tilt_rad) <= math.radians(degrees) for c in cells
                   if c.tilt_rad is not None)
        assert sum(c.status is Reach.GREEN for c in cells) == 36
        assert sum(c.status is Reach.YELLOW for c in cells) == 0
    # Straight down only, as before tilts; more cells the more the arm may lean.
    assert counts[0.0] == 0
    assert counts[0.0] < counts[12.0] < counts[15.0] < counts[25.0] == 24
