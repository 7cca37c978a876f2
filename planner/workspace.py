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

from planner.ik import solve_ik, solve_ik_batch
from scenes.exceptions import ArmplanError
from scenes.scene import Cell, Scene

__all__ = ["CellReach", "Reach", "cell_target", "ik_answer", "ik_map", "ik_map_to_json"]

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


RAISE_SLACK_M = 1e-4
"""Added to a yellow cell's smallest raise, so its IK is inside the limits
by more than rounding [m]."""


def cell_target(scene: Scene, reach: dict[Cell, CellReach], cell: Cell
                ) -> tuple[np.ndarray, float]:
    """Where the tool tip grasps in ``cell`` [m] and by how much that point is
    raised above the grasp height [m] (0 for a green cell); ``reach`` is the
    scene's IK map by cell.

    Raises:
        CellOutOfGrid; InvalidInput: the robot's cell.
        OutOfReach, BeyondJointLimits: A red cell; the message says how far
            the cell is from the base and whether that is too near or too far.
    """
    cell = scene.check_table_cell(cell)
    here = reach[cell]
    if here.status is Reach.GREEN:
        return scene.grasp_position(cell), 0.0
    if here.status is Reach.YELLOW:
        assert here.raise_m is not None
        raise_m = here.raise_m + RAISE_SLACK_M
        return scene.grasp_position(cell, raise_m), raise_m
    distance = float(np.linalg.norm(scene.cell_center(cell)[:2]))
    reached = [float(np.linalg.norm(scene.cell_center(c)[:2])) for c, r in reach.items()
               if r.status is not Reach.RED]
    side = ("too close to the base to reach pointing down" if reached and distance < min(reached)
            else "too far from the base" if reached and distance > max(reached)
            else "not reachable pointing down")
    context = (f"cell {cell} is {distance:.3f} m from the base axis, {side} (even "
               f"{scene.max_raise_m * 1e3:.0f} mm above the grasp height)")
    try:
        solve_ik(scene.robot, scene.grasp_position(cell))
    except ArmplanError as error:  # the IK's own reason, with the cell's
        raise error.within(context) from None
    raise AssertionError(f"{cell} is red in the map but its IK succeeds")  # pragma: no cover


def ik_answer(scene: Scene, reach: dict[Cell, CellReach], cell: Cell | None = None,
              position: np.ndarray | None = None, yaw: float | None = None) -> dict[str, Any]:
    """Every IK branch for a cell's grasp point (raised for a yellow cell, and
    so stated) or for a tool position, pointing down (at ``yaw``, else the
    yaw free): what ``armplan ik`` prints and the ``ik`` queryable answers.
    ``reach``, the IK map by cell, is read only for a cell.

    Raises:
        InvalidInput: Both or neither of cell and position; a yaw with a cell.
        CellOutOfGrid, OutOfReach, BeyondJointLimits: As :func:`cell_target`.
    """
    from scenes.exceptions import InvalidInput
    from scenes.kinematics import tool_down_rotation

    if (cell is None) == (position is None):
        raise InvalidInput("ik", "give either a position X Y Z or a cell I,J")
    raise_m = 0.0
    if cell is not None:
        if yaw is not None:
            raise InvalidInput("yaw", "give a yaw with a position, not with a cell")
        position, raise_m = cell_target(scene, reach, cell)
    rotation = None if yaw is None else tool_down_rotation(float(yaw))
    solutions = solve_ik(scene.robot, position, rotation, include_beyond_limits=True)
    answer: dict[str, Any] = {
        "position": np.asarray(position, dtype=float).tolist(),
        "joint_names": list(scene.robot.joint_names),
        "solutions": [s.q.tolist() for s in solutions],
        "within_limits": [s.within_limits for s in solutions],
    }
    if cell is not None:
        answer["raise_m"] = raise_m
    return answer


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
