"""The IK-only workspace map: which cells the arm reaches pointing down.

Green: reachable within the joint limits at the scene's grasp height.
Yellow: reachable once the grasp point is raised by at most the scene's
allowed raise (the smallest such raise is reported). Red: neither.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.ik import solve_ik_batch
from scenes.scene import Cell, Scene

__all__ = ["CellReach", "Reach", "ik_map", "ik_map_to_json"]

RAISE_STEP_M = 0.0005
"""Grid step of the raise search [m], refined by bisection afterwards."""


class Reach(enum.StrEnum):
    GREEN = "green"
    YELLOW = "yellow"
    RED = "red"


@dataclass(frozen=True)
class CellReach:
    """IK reachability of one cell."""

    cell: Cell
    status: Reach
    branches: int  # within-limit branches at the (raised) grasp point
    raise_m: float | None  # smallest raise needed; None when red
    reason: str | None  # why a cell is red


def _within_counts(scene: Scene, cells: list[Cell], raise_m: np.ndarray) -> np.ndarray:
    """Within-limit branch counts, shape (len(cells), len(raise_m))."""
    centres = np.array([scene.grasp_position(c) for c in cells])
    targets = centres[:, None, :] + raise_m[None, :, None] * np.array([0.0, 0.0, 1.0])
    batch = solve_ik_batch(scene.robot, targets.reshape(-1, 3))
    return batch.within_limits.sum(axis=1).reshape(len(cells), len(raise_m))


def ik_map(scene: Scene) -> list[CellReach]:
    """The IK map of every cell of the scene, row-major."""
    cells = scene.cells
    steps = int(np.ceil(scene.max_raise_m / RAISE_STEP_M - 1e-9))
    raises = np.linspace(0.0, steps * RAISE_STEP_M, steps + 1)
    raises = np.minimum(raises, scene.max_raise_m)
    counts = _within_counts(scene, cells, raises)
    out = []
    for index, cell in enumerate(cells):
        ok = np.nonzero(counts[index] > 0)[0]
        if cell == scene.robot_cell:
            out.append(CellReach(cell, Reach.RED, 0, None, "the robot's own cell"))
        elif ok.size and ok[0] == 0:
            out.append(CellReach(cell, Reach.GREEN, int(counts[index, 0]), 0.0, None))
        elif ok.size:
            raise_m = _refine(scene, cell, raises[ok[0] - 1], raises[ok[0]])
            branches = int(_within_counts(scene, [cell], np.array([raise_m]))[0, 0])
            out.append(CellReach(cell, Reach.YELLOW, branches, raise_m, None))
        else:
            out.append(
                CellReach(
                    cell,
                    Reach.RED,
                    0,
                    None,
                    f"no branch within the joint limits pointing down up to "
                    f"{scene.max_raise_m * 1e3:.0f} mm above the grasp height",
                )
            )
    return out


def _refine(scene: Scene, cell: Cell, low: float, high: float) -> float:
    """Bisect the smallest reachable raise between a failing and a working one."""
    for _ in range(30):
        middle = 0.5 * (low + high)
        if _within_counts(scene, [cell], np.array([middle]))[0, 0] > 0:
            high = middle
        else:
            low = middle
    return float(high)


def ik_map_to_json(scene: Scene, cells: list[CellReach]) -> dict[str, Any]:
    """The map in its JSON form (SI units, cells as [i, j])."""
    return {
        "version": 1,
        "scene": scene.name,
        "grid": {
            "rows": scene.rows,
            "cols": scene.cols,
            "pitch_m": scene.pitch_m,
            "robot_cell": list(scene.robot_cell),
        },
        "grasp_height_m": scene.grasp_height_m,
        "max_raise_m": scene.max_raise_m,
        "cells": [
            {
                "cell": list(c.cell),
                "status": c.status.value,
                "branches": c.branches,
                "raise_m": c.raise_m,
                "reason": c.reason,
            }
            for c in cells
        ],
    }
