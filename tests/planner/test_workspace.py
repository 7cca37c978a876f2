"""The IK-only workspace map against its regression file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planner.ik import solve_ik_batch
from planner.workspace import Reach, ik_map, ik_map_to_json

DATA = Path(__file__).parents[1] / "data" / "ik_map_lab.json"


def test_lab_map_matches_regression_file(scene):
    expected = json.loads(DATA.read_text())
    actual = ik_map_to_json(scene, ik_map(scene))
    assert len(actual["cells"]) == 81
    for got, want in zip(actual["cells"], expected["cells"], strict=True):
        assert got["cell"] == want["cell"]
        assert got["status"] == want["status"], got["cell"]
        assert got["branches"] == want["branches"], got["cell"]
        if want["raise_m"] is None:
            assert got["raise_m"] is None
        else:
            assert got["raise_m"] == pytest.approx(want["raise_m"], abs=1e-6)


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


def test_counts(scene):
    statuses = [c.status for c in ik_map(scene)]
    counts = {r: statuses.count(r) for r in Reach}
    assert counts == {Reach.GREEN: 36, Reach.YELLOW: 8, Reach.RED: 37}
    assert np.isfinite([c.raise_m for c in ik_map(scene) if c.raise_m is not None]).all()
