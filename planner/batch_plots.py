"""Figures of batch results: the workspace map from real plans, and the
pick→place matrix. Both read the JSON form that :mod:`planner.batch` returns."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import PatchCollection
from matplotlib.colors import Colormap
from matplotlib.patches import Rectangle

from planner.plots import draw_grid, reach_legend
from planner.workspace import CellReach, Reach
from scenes.scene import Scene

__all__ = ["plot_map", "plot_pairs", "plot_sweep"]

NO_PLAN = "#cfd8dc"
"""Cells with no motion: red, the robot's, occupied."""
FAILED = "#b71c1c"
"""Marks a plan that failed where IK said the cell is reachable."""
PER_PICK_PANELS = 4
"""Up to this many picks also get one table panel each (place → time)."""


def _save(figure: plt.Figure, path: str | Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)  # constrained layout: no second, "tight" drawing pass
    plt.close(figure)


def _cell_reach(entry: dict[str, Any]) -> CellReach:
    return CellReach((entry["cell"][0], entry["cell"][1]), Reach(entry["status"]),
                     entry["branches"], entry["raise_m"], entry["reason"], entry["tilt_rad"])


def _cross(axes: plt.Axes, i: float, j: float, size: float = 0.3) -> None:
    axes.plot([i - size, i + size], [j - size, j + size], color=FAILED, linewidth=2.5)
    axes.plot([i - size, i + size], [j + size, j - size], color=FAILED, linewidth=2.5)


def _time_grid(
    axes: plt.Axes, rows: int, cols: int, values: dict[tuple[int, int], float | None],
    cmap: Colormap, vmin: float, vmax: float,
) -> Any:
    """Cells coloured by value (None: grey); returns the image for a colour bar."""
    grid = np.full((cols, rows), np.nan)
    for (i, j), value in values.items():
        if value is not None:
            grid[j - 1, i - 1] = value
    axes.add_patch(Rectangle((0.5, 0.5), rows, cols, facecolor=NO_PLAN, zorder=0))
    image = axes.imshow(np.ma.masked_invalid(grid), origin="lower", cmap=cmap,
                        extent=(0.5, rows + 0.5, 0.5, cols + 0.5), vmin=vmin, vmax=vmax,
                        zorder=1)
    axes.add_collection(PatchCollection(
        [Rectangle((i - 0.5, j - 0.5), 1, 1) for i in range(1, rows + 1)
         for j in range(1, cols + 1)],
        facecolors="none", edgecolors="white", linewidths=1.5, zorder=2))
    axes.set_xlim(0.5, rows + 0.5)
    axes.set_ylim(0.5, cols + 0.5)
    axes.set_aspect("equal")
    axes.set_xticks(range(1, rows + 1))
    axes.set_yticks(range(1, cols + 1))
    axes.set_xlabel("i")
    axes.set_ylabel("j")
    return image


def _label(axes: plt.Axes, i: int, j: int, text: str, dark: bool) -> None:
    axes.text(i, j, text, ha="center", va="center", fontsize=6.5,
              color="white" if dark else "black", zorder=3)


def _range(values: list[float]) -> tuple[float, float]:
    if not values:
        return 0.0, 1.0
    low, high = min(values), max(values)
    return low, high if high > low else low + 1e-3


def plot_map(result: dict[str, Any], scene: Scene, path: str | Path) -> None:
    """The workspace map from real plans as a PNG.

    Left: IK reach (green / yellow / red, as the report's figure) with a red
    cross where IK reaches the cell but no plan was found. Right: motion time
    from home to each cell [s], labelled with the plan's smallest distance to the world.
    """
    entries = result["cells"]
    # Fixed margins rather than a constrained layout: its two drawing passes
    # were 0.25 of the 0.45 s this figure took to save.
    figure, (left, right) = plt.subplots(1, 2, figsize=(13, 6.8))
    figure.subplots_adjust(left=0.05, right=0.97, bottom=0.2, top=0.9, wspace=0.12)
    draw_grid(left, scene, [_cell_reach(e) for e in entries])
    planned: dict[tuple[int, int], float | None] = {}
    for entry in entries:
        i, j = entry["cell"]
        plan = entry["plan"]
        planned[(i, j)] = plan.get("duration_s") if plan["success"] else None
        if entry["status"] != Reach.RED.value and not plan["success"]:
            _cross(left, i, j)
    left.set_title("reach (IK)")
    left.legend(
        handles=[
            *reach_legend(scene),
            plt.Line2D([], [], color=FAILED, linewidth=2.5, label="no plan found"),
            plt.Line2D([], [], marker="o", linestyle="", color="#263238", label="totem"),
        ],
        loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, frameon=False,
    )
    durations = [v for v in planned.values() if v is not None]
    low, high = _range(durations)
    image = _time_grid(right, scene.rows, scene.cols, planned, plt.get_cmap("viridis_r"),
                       low, high)
    middle = 0.5 * (low + high)
    for entry in entries:
        i, j = entry["cell"]
        plan = entry["plan"]
        if plan["success"]:
            clearance = plan.get("min_clearance_m")
            label = f"{plan['duration_s']:.2f}"
            if clearance is not None:
                label += f"\n{clearance * 1e3:.0f} mm"
            _label(right, i, j, label, plan["duration_s"] > middle)
        elif entry["status"] != Reach.RED.value:
            _cross(right, i, j)
    i, j = scene.robot_cell
    right.plot(i, j, marker="s", markersize=22, color="#37474f", zorder=3)
    for totem in scene.totems:
        right.add_patch(plt.Circle((totem.cell[0] + 0.33, totem.cell[1] + 0.33), 0.1,
                                   color="#263238", zorder=4))
    figure.colorbar(image, ax=right, shrink=0.75, label="motion time from home [s]")
    right.set_title("motion time [s] and smallest distance to the world [mm]")
    summary = result["summary"]
    reachable = sum(summary[r.value]["cells"] for r in Reach if r is not Reach.RED)
    done = sum(summary[r.value]["planned"] for r in Reach if r is not Reach.RED)
    median = f", median motion {float(np.median(durations)):.2f} s" if durations else ""
    figure.suptitle(f"{result['scene']}: {done} of {reachable} reachable cells planned "
                    f"from home{median}")
    _save(figure, path)


def plot_pairs(result: dict[str, Any], path: str | Path) -> None:
    """The pick→place matrix as a PNG: motion time [s], failures crossed.

    Rows are pick cells, columns place cells; a grey column is a place IK
    cannot reach, a red cross a pair with no plan though both cells are
    reachable. With few picks, each also gets a table panel (place → time).
    """
    picks, places = result["picks"], result["places"]
    matrix = np.array([[math.nan if v is None else v for v in row]
                       for row in result["duration_s"]], dtype=float).reshape(
        len(picks), len(places))
    status = {(tuple(p["pick"]), tuple(p["place"])): p for p in result["pairs"]}
    finite = matrix[np.isfinite(matrix)].tolist()
    low, high = _range(finite)
    cmap = plt.get_cmap("viridis_r")
    panels = len(picks) if 0 < len(picks) <= PER_PICK_PANELS else 0
    width = max(8.0, 0.16 * len(places) + 2.5)
    height = max(1.6, 0.3 * len(picks) + 1.3)
    figure = plt.figure(figsize=(width, height + (4.6 if panels else 0.0)), layout="constrained")
    rows = [height, 4.6] if panels else [height]
    spec = figure.add_gridspec(len(rows), max(panels, 1), height_ratios=rows)
    axes = figure.add_subplot(spec[0, :])
    axes.add_patch(Rectangle((-0.5, -0.5), len(places), len(picks), facecolor=NO_PLAN,
                             zorder=0))
    image = axes.imshow(np.ma.masked_invalid(matrix), cmap=cmap, vmin=low, vmax=high,
                        aspect="auto", zorder=1)
    for r, pick in enumerate(picks):
        for c, place in enumerate(places):
            pair = status[(tuple(pick), tuple(place))]
            if not pair["success"] and "red" not in (pair["pick_status"], pair["place_status"]):
                axes.text(c, r, "×", ha="center", va="center", color=FAILED, fontsize=11,
                          fontweight="bold", zorder=2)
    axes.set_xticks(range(len(places)), [f"{i},{j}" for i, j in places], rotation=90,
                    fontsize=7)
    axes.set_yticks(range(len(picks)), [f"{i},{j}" for i, j in picks], fontsize=8)
    axes.set_xlabel("place cell (grey: out of reach, ×: no plan found)")
    axes.set_ylabel("pick cell")
    figure.colorbar(image, ax=axes, pad=0.01, label="motion [s]")
    summary = result["summary"]
    axes.set_title(f"{result['scene']}: pick → place → home, {summary['planned']} of "
                   f"{summary['pairs']} pairs planned")
    grid = result["grid"]
    for index in range(panels):
        pick = tuple(picks[index])
        panel = figure.add_subplot(spec[1, index])
        values = {tuple(place): (None if math.isnan(matrix[index, c]) else matrix[index, c])
                  for c, place in enumerate(places)}
        _time_grid(panel, grid["rows"], grid["cols"], values, cmap, low, high)  # type: ignore[arg-type]
        for c, place in enumerate(places):
            pair = status[(pick, tuple(place))]
            if pair["success"]:
                _label(panel, place[0], place[1], f"{matrix[index, c]:.1f}",
                       matrix[index, c] > 0.5 * (low + high))
            elif pair["place_status"] != "red":
                _cross(panel, place[0], place[1], 0.25)
        panel.plot(*grid["robot_cell"], marker="s", markersize=10, color="#37474f", zorder=3)
        for other in picks:
            panel.plot(*other, marker="o", markersize=10 if tuple(other) == pick else 6,
                       color="#263238", zorder=3)
        panel.set_title(f"pick {pick[0]},{pick[1]} (large ●) → place: motion [s]", fontsize=9)
    _save(figure, path)


def plot_sweep(result: dict[str, Any], scenes: Sequence[Scene], path: str | Path) -> list[Path]:
    """Every figure of a sweep: ``STEM-SCENE.png`` (map), ``STEM-SCENE-pairs.png``.

    Returns:
        The files written, in scene order.
    """
    path = Path(path)
    by_name = {scene.name: scene for scene in scenes}
    written = []
    for name, parts in result["scenes"].items():
        if "map" in parts:
            written.append(path.with_name(f"{path.stem}-{name}{path.suffix or '.png'}"))
            plot_map(parts["map"], by_name[name], written[-1])
        if "pairs" in parts:
            written.append(path.with_name(f"{path.stem}-{name}-pairs{path.suffix or '.png'}"))
            plot_pairs(parts["pairs"], written[-1])
    return written
