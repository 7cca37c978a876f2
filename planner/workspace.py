"""The IK-only workspace map: which cells the arm reaches, and how.

Green: reachable pointing straight down within the joint limits at the
scene's grasp height. Yellow: straight down once the grasp point is raised
by at most the scene's allowed raise (the smallest such raise is reported).
Tilted: only with the approach axis leaning in the arm's vertical plane by
at most the scene's ``max_tilt_rad``, the fingers closing horizontally
(:func:`scenes.kinematics.grasp_rotation`; the smallest tilt is reported),
and the grasp's approach start within reach too (:func:`tilted_branches`).
Red: none of these. A yellow cell that a tilt at the grasp height reaches
as well reports that tilt too: the alternative to raising.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.ik import solve_ik, solve_ik_batch
from scenes.exceptions import ArmplanError
from scenes.kinematics import grasp_rotation
from scenes.scene import Cell, Scene

__all__ = ["CellGrasp", "CellReach", "Reach", "cell_target", "ik_answer", "ik_map",
           "ik_map_to_json", "tilted_branches"]

RAISE_STEP_M = 0.0005
"""Grid step of the raise search [m], refined by bisection afterwards."""
TILT_STEP_RAD = math.radians(1.0)
"""Grid step of the tilt search [rad], refined by bisection afterwards."""
TILT_SLACK_RAD = 1e-4
"""Added to a tilted cell's smallest tilt (within the scene's limit), so its
IK is inside the limits by more than rounding [rad]."""


class Reach(enum.StrEnum):
    GREEN = "green"
    YELLOW = "yellow"
    TILTED = "tilted"
    RED = "red"


@dataclass(frozen=True)
class CellReach:
    """IK reachability of one cell."""

    cell: Cell
    status: Reach
    branches: int  # within-limit branches at the grasp the status names
    raise_m: float | None  # smallest raise pointing straight down; None: none
    reason: str | None  # why a cell is red
    tilt_rad: float | None = None
    """Smallest tilt (signed, :func:`scenes.kinematics.grasp_rotation`) that
    reaches the cell at the grasp height: 0 for a green cell; None where no
    tilt within the scene's limit does."""


@dataclass(frozen=True)
class CellGrasp:
    """How the tool meets a cell: the tool tip's point [m], its raise above
    the grasp height [m], and the approach axis's tilt [rad] (0: straight
    down, the wrist roll free)."""

    position_m: np.ndarray
    raise_m: float
    tilt_rad: float
    roll_flipped: bool = False
    """A tilted grasp at the roll twin of :func:`scenes.kinematics.grasp_rotation`
    (tool x and y reversed): the same pinch, but a totem held since a pick
    leans the other way in the tool's frame (:func:`scenes.kinematics.held_tilt`)."""

    def rotation(self) -> np.ndarray | None:
        """The tilted grasp's tool rotation; None straight down (roll free)."""
        if self.tilt_rad == 0.0:
            return None
        rotation = grasp_rotation(self.position_m, self.tilt_rad)
        return rotation @ np.diag([-1.0, -1.0, 1.0]) if self.roll_flipped else rotation


def _within_counts(scene: Scene, cells: list[Cell], raise_m: np.ndarray) -> np.ndarray:
    """Within-limit branch counts pointing down, raised: ``raise_m`` shape
    (m,) for every cell, or (len(cells), m) per cell; counts (len(cells), m)."""
    raises = np.broadcast_to(raise_m, (len(cells), np.shape(raise_m)[-1]))
    centres = np.array([scene.grasp_position(c) for c in cells]).reshape(-1, 3)
    targets = centres[:, None, :] + raises[..., None] * np.array([0.0, 0.0, 1.0])
    batch = solve_ik_batch(scene.robot, targets.reshape(-1, 3))
    return batch.within_limits.sum(axis=1).reshape(raises.shape)


def tilted_branches(scene: Scene, positions: np.ndarray, tilts: np.ndarray) -> np.ndarray:
    """Within-limit IK branches of tilted grasps at ``positions`` (N, 3) [m]
    and ``tilts`` (N,) [rad], counted only where the grasp can also be
    approached: its start ``approach_m`` back along the approach axis, or
    straight above, has a within-limit branch at the same rotation (a far
    cell's tilt may reach the grasp point at full stretch and nothing above
    it). Shape (N,)."""
    rotations = grasp_rotation(positions, tilts)
    starts = [positions - scene.approach_m * rotations[:, :, 2],
              positions + scene.approach_m * np.array([0.0, 0.0, 1.0])]
    points = np.concatenate([positions, *starts])
    within = solve_ik_batch(scene.robot, points, np.concatenate([rotations] * 3)).within_limits
    at, along, above = within.sum(axis=1).reshape(3, len(positions))
    return np.where((along > 0) | (above > 0), at, 0)


def _tilt_counts(scene: Scene, cells: list[Cell], tilts: np.ndarray) -> np.ndarray:
    """:func:`tilted_branches` at the grasp height: ``tilts`` shape (m,) for
    every cell, or (len(cells), m) per cell; counts (len(cells), m)."""
    tilts = np.broadcast_to(tilts, (len(cells), np.shape(tilts)[-1]))
    centres = np.array([scene.grasp_position(c) for c in cells]).reshape(-1, 3)
    targets = np.repeat(centres, tilts.shape[1], axis=0)
    return tilted_branches(scene, targets, tilts.ravel()).reshape(tilts.shape)


def _smallest(values: np.ndarray, counts: np.ndarray, step: float, limit: float,
              count_at: Callable[[list[int], np.ndarray], np.ndarray]) -> list[float | None]:
    """Per row of ``counts`` (branch counts on the grid ``values``), the
    value of smallest size that has a branch, refined by bisection between
    it and the grid point ``step`` nearer 0; None where no grid value has
    one. Every row is bisected at once: ``count_at(rows, values)`` counts
    row k at its own value k, shape (len(rows),). Refined values keep their
    sign and are capped at ``limit``."""
    best: list[float | None] = []
    for row in counts:
        ok = np.nonzero(row > 0)[0]
        best.append(float(values[ok[np.argmin(np.abs(values[ok]))]]) if ok.size else None)
    rows = [k for k, value in enumerate(best) if value]  # not None, not 0
    if not rows:
        return best
    sign = np.sign([best[k] for k in rows])
    high = np.abs([best[k] for k in rows])
    low = np.maximum(high - step, 0.0)
    for _ in range(30):
        middle = 0.5 * (low + high)
        works = count_at(rows, sign * middle) > 0
        high, low = np.where(works, middle, high), np.where(works, low, middle)
    for k, value in zip(rows, sign * np.minimum(high, limit), strict=True):
        best[k] = float(value)
    return best


def ik_map(scene: Scene) -> list[CellReach]:
    """The IK map of every cell of the scene, row-major."""
    cells = [c for c in scene.cells if c != scene.robot_cell]
    steps = int(np.ceil(scene.max_raise_m / RAISE_STEP_M - 1e-9))
    raises = np.minimum(np.linspace(0.0, steps * RAISE_STEP_M, steps + 1), scene.max_raise_m)
    raise_counts = _within_counts(scene, cells, raises)
    smallest_raise = _smallest(
        raises, raise_counts, RAISE_STEP_M, scene.max_raise_m,
        lambda rows, v: _within_counts(scene, [cells[k] for k in rows], v[:, None])[:, 0])
    # Green cells need no tilt: the others are searched.
    searched = [k for k in range(len(cells)) if raise_counts[k, 0] == 0]
    tilt_steps = int(np.floor(scene.max_tilt_rad / TILT_STEP_RAD + 1e-9))
    tilts = np.clip(np.arange(-tilt_steps, tilt_steps + 1) * TILT_STEP_RAD,
                    -scene.max_tilt_rad, scene.max_tilt_rad)
    tilted = [cells[k] for k in searched]
    found = _smallest(
        tilts, _tilt_counts(scene, tilted, tilts), TILT_STEP_RAD, scene.max_tilt_rad,
        lambda rows, v: _tilt_counts(scene, [tilted[k] for k in rows], v[:, None])[:, 0])
    smallest_tilt: list[float | None] = [0.0] * len(cells)
    for k, tilt in zip(searched, found, strict=True):
        smallest_tilt[k] = tilt if not tilt else math.copysign(
            min(abs(tilt) + TILT_SLACK_RAD, scene.max_tilt_rad), tilt)
    at_tilt = _tilt_counts(scene, cells, np.array([[t or 0.0] for t in smallest_tilt]))[:, 0]
    at_raise = _within_counts(scene, cells, np.array([[r or 0.0] for r in smallest_raise]))[:, 0]
    by_cell: dict[Cell, CellReach] = {
        scene.robot_cell: CellReach(scene.robot_cell, Reach.RED, 0, None, "the robot's own cell")}
    for k, cell in enumerate(cells):
        raise_m, tilt = smallest_raise[k], smallest_tilt[k]
        if raise_m == 0.0:
            by_cell[cell] = CellReach(cell, Reach.GREEN, int(raise_counts[k, 0]), 0.0, None, 0.0)
        elif raise_m is not None:
            by_cell[cell] = CellReach(cell, Reach.YELLOW, int(at_raise[k]), raise_m, None,
                                      tilt)
        elif tilt is not None:
            by_cell[cell] = CellReach(cell, Reach.TILTED, int(at_tilt[k]), None, None, tilt)
        else:
            by_cell[cell] = CellReach(
                cell, Reach.RED, 0, None,
                f"no branch within the joint limits pointing down up to "
                f"{scene.max_raise_m * 1e3:.0f} mm above the grasp height, nor tilted "
                f"up to {math.degrees(scene.max_tilt_rad):.0f}° at it")
    return [by_cell[c] for c in scene.cells]


RAISE_SLACK_M = 1e-4
"""Added to a yellow cell's smallest raise, so its IK is inside the limits
by more than rounding [m]."""


def cell_target(scene: Scene, reach: dict[Cell, CellReach], cell: Cell) -> CellGrasp:
    """How the tool grasps in ``cell``: straight down at the grasp height (a
    green cell), raised (yellow), or tilted at the grasp height (a tilted
    cell); ``reach`` is the scene's IK map by cell.

    Raises:
        CellOutOfGrid; InvalidInput: the robot's cell.
        OutOfReach, BeyondJointLimits: A red cell; the message says how far
            the cell is from the base and whether that is too near or too far.
    """
    cell = scene.check_table_cell(cell)
    here = reach[cell]
    if here.status is Reach.GREEN:
        return CellGrasp(scene.grasp_position(cell), 0.0, 0.0)
    if here.status is Reach.YELLOW:
        assert here.raise_m is not None
        raise_m = here.raise_m + RAISE_SLACK_M
        return CellGrasp(scene.grasp_position(cell, raise_m), raise_m, 0.0)
    if here.status is Reach.TILTED:
        assert here.tilt_rad is not None
        return CellGrasp(scene.grasp_position(cell), 0.0, here.tilt_rad)
    distance = float(np.linalg.norm(scene.cell_center(cell)[:2]))
    reached = [float(np.linalg.norm(scene.cell_center(c)[:2])) for c, r in reach.items()
               if r.status is not Reach.RED]
    side = ("too close to the base to reach" if reached and distance < min(reached)
            else "too far from the base" if reached and distance > max(reached)
            else "not reachable")
    context = (f"cell {cell} is {distance:.3f} m from the base axis, {side} (pointing down "
               f"even {scene.max_raise_m * 1e3:.0f} mm above the grasp height, or tilted up to "
               f"{math.degrees(scene.max_tilt_rad):.0f}°)")
    try:
        solve_ik(scene.robot, scene.grasp_position(cell))
    except ArmplanError as error:  # the IK's own reason, with the cell's
        raise error.within(context) from None
    raise AssertionError(f"{cell} is red in the map but its IK succeeds")  # pragma: no cover


def ik_answer(scene: Scene, reach: dict[Cell, CellReach], cell: Cell | None = None,
              position: np.ndarray | None = None, yaw: float | None = None) -> dict[str, Any]:
    """Every IK branch for a cell's grasp (raised for a yellow cell, tilted
    for a tilted one, and so stated) or for a tool position, pointing down
    (at ``yaw``, else the yaw free): what ``armplan ik`` prints and the
    ``ik`` queryable answers.
    ``reach``, the IK map by cell, is read only for a cell.

    Raises:
        InvalidInput: Both or neither of cell and position; a yaw with a cell.
        CellOutOfGrid, OutOfReach, BeyondJointLimits: As :func:`cell_target`.
    """
    from scenes.exceptions import InvalidInput
    from scenes.kinematics import tool_down_rotation

    if (cell is None) == (position is None):
        raise InvalidInput("ik", "give either a position X Y Z or a cell I,J")
    grasp = None
    rotation = None if yaw is None else tool_down_rotation(float(yaw))
    if cell is not None:
        if yaw is not None:
            raise InvalidInput("yaw", "give a yaw with a position, not with a cell")
        grasp = cell_target(scene, reach, cell)
        position, rotation = grasp.position_m, grasp.rotation()
    solutions = solve_ik(scene.robot, position, rotation, include_beyond_limits=True)
    answer: dict[str, Any] = {
        "position": np.asarray(position, dtype=float).tolist(),
        "joint_names": list(scene.robot.joint_names),
        "solutions": [s.q.tolist() for s in solutions],
        "within_limits": [s.within_limits for s in solutions],
    }
    if grasp is not None:
        answer["raise_m"] = grasp.raise_m
        answer["tilt_rad"] = grasp.tilt_rad
    return answer


def ik_map_to_json(scene: Scene, cells: list[CellReach]) -> dict[str, Any]:
    """The map in its JSON form (SI units, cells as [i, j]); version 2 added
    the tilted class, ``tilt_rad`` per cell and ``max_tilt_rad``."""
    return {
        "version": 2,
        "scene": scene.name,
        "grid": {
            "rows": scene.rows,
            "cols": scene.cols,
            "pitch_m": scene.pitch_m,
            "robot_cell": list(scene.robot_cell),
        },
        "grasp_height_m": scene.grasp_height_m,
        "max_raise_m": scene.max_raise_m,
        "max_tilt_rad": scene.max_tilt_rad,
        "cells": [
            {
                "cell": list(c.cell),
                "status": c.status.value,
                "branches": c.branches,
                "raise_m": c.raise_m,
                "tilt_rad": c.tilt_rad,
                "reason": c.reason,
            }
            for c in cells
        ],
    }
