"""Figures a person reads at a glance: workspace maps and joint plots."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import PatchCollection
from matplotlib.patches import Patch, Rectangle

from planner.workspace import CellReach, Reach
from scenes.model import Robot
from scenes.scene import Scene
from scenes.trajectory import Trajectory

__all__ = ["draw_grid", "plot_ik_map", "plot_top_view", "plot_tracking", "plot_trajectory",
           "reach_legend"]

COLOURS = {Reach.GREEN: "#4caf50", Reach.YELLOW: "#ffd54f", Reach.TILTED: "#64b5f6",
           Reach.RED: "#e57373"}


def _save(figure: plt.Figure, path: str | Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(figure)


def draw_grid(axes: plt.Axes, scene: Scene, cells: list[CellReach]) -> None:
    """Coloured cells with labels; x to the right, y up, as seen from above."""
    # One collection of cells rather than a patch each: a quarter of the
    # map figure's drawing time.
    axes.add_collection(PatchCollection(
        [Rectangle((r.cell[0] - 0.5, r.cell[1] - 0.5), 1, 1) for r in cells],
        facecolors=[COLOURS[r.status] for r in cells], edgecolors="white", linewidths=2))
    for reach in cells:
        i, j = reach.cell
        label = f"{i},{j}"
        if reach.cell == scene.robot_cell:
            axes.plot(i, j, marker="s", markersize=22, color="#37474f")
            axes.text(i, j, "robot", ha="center", va="center", color="white", fontsize=7)
            continue
        if reach.status is Reach.YELLOW and reach.raise_m is not None:
            label += f"\n+{reach.raise_m * 1e3:.1f} mm"
            if reach.tilt_rad is not None:  # the alternative to raising
                label += f"\nor {math.degrees(reach.tilt_rad):+.0f}°"
        elif reach.status is Reach.TILTED and reach.tilt_rad is not None:
            label += f"\ntilt {math.degrees(reach.tilt_rad):+.1f}°"
        elif reach.status is not Reach.RED:
            label += f"\n{reach.branches} br"
        axes.text(i, j, label, ha="center", va="center", fontsize=7)
    for totem in scene.totems:
        i, j = totem.cell
        axes.add_patch(plt.Circle((i + 0.33, j + 0.33), 0.1, color="#263238"))
    axes.set_xlim(0.5, scene.rows + 0.5)
    axes.set_ylim(0.5, scene.cols + 0.5)
    axes.set_aspect("equal")
    axes.set_xticks(range(1, scene.rows + 1))
    axes.set_yticks(range(1, scene.cols + 1))
    axes.set_xlabel("i  (x = (i - 5) · 4 cm)")
    axes.set_ylabel("j  (y = (j - 5) · 4 cm)")


def plot_top_view(scene: Scene, cells: list[CellReach], trajectory: Trajectory,
                  path: str | Path) -> None:
    """The table from above: the cells (coloured by reach), the robot's
    cell, the totems at the start, and the tool tip's path, its gripper
    events marked."""
    from scenes.kinematics import frames

    figure, axes = plt.subplots(figsize=(6.4, 6.4))
    draw_grid(axes, scene, cells)
    tips = frames(scene.robot, trajectory.q)[:, -1, :3, 3]
    i = tips[:, 0] / scene.pitch_m + scene.robot_cell[0]
    j = tips[:, 1] / scene.pitch_m + scene.robot_cell[1]
    axes.plot(i, j, color="#0097a7", linewidth=1.8, label="tool tip")
    labels: dict[tuple[float, float], list[str]] = {}
    for event in trajectory.gripper:
        k = min(int(np.searchsorted(trajectory.t, event.t_s)), len(trajectory.t) - 1)
        axes.plot(i[k], j[k], marker="v" if event.action == "close" else "^", markersize=9,
                  color="#263238", linestyle="none")
        labels.setdefault((round(float(i[k]), 2), round(float(j[k]), 2)), []).append(event.action)
    for (x, y), actions in labels.items():  # events at one place share one label
        axes.annotate(", ".join(actions), (x, y), xytext=(6, 6), textcoords="offset points",
                      fontsize=8, backgroundcolor="white")
    # the whole path in view: home stands beyond the table's edge
    axes.set_xlim(min(0.5, float(i.min()) - 0.5), max(scene.rows + 0.5, float(i.max()) + 0.5))
    axes.set_ylim(min(0.5, float(j.min()) - 0.5), max(scene.cols + 0.5, float(j.max()) + 0.5))
    axes.set_title(f"{scene.name}: tool path from above, {trajectory.duration_s:.2f} s "
                   "(dots: totems at the start)")
    axes.legend(loc="lower right", fontsize=8)
    _save(figure, path)


def reach_legend(scene: Scene) -> list[Patch]:
    """The legend entries of the reach colours."""
    return [
        Patch(color=COLOURS[Reach.GREEN], label="pointing down"),
        Patch(color=COLOURS[Reach.YELLOW],
              label=f"pointing down, raised ≤ {scene.max_raise_m * 1e3:.0f} mm"),
        Patch(color=COLOURS[Reach.TILTED],
              label=f"tilted ≤ {math.degrees(scene.max_tilt_rad):.0f}°"),
        Patch(color=COLOURS[Reach.RED], label="out of range"),
    ]


def plot_ik_map(scene: Scene, cells: list[CellReach], path: str | Path) -> None:
    """The IK-only workspace map as a PNG."""
    figure, axes = plt.subplots(figsize=(6.4, 6.4))
    draw_grid(axes, scene, cells)
    axes.set_title(f"{scene.name}: reach at z = {scene.grasp_height_m * 1e3:.0f} mm")
    axes.legend(
        handles=[*reach_legend(scene),
                 plt.Line2D([], [], marker="o", linestyle="", color="#263238", label="totem")],
        loc="upper center",
        bbox_to_anchor=(0.5, -0.1),
        ncol=2,
        frameon=False,
    )
    _save(figure, path)


def plot_trajectory(robot: Robot, trajectory: Trajectory, path: str | Path) -> None:
    """Joint position, velocity and acceleration against time, with limits."""
    figure, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    t = trajectory.t
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    rows = [
        (trajectory.q, "position [rad]", robot.lower, robot.upper),
        (trajectory.qd, "velocity [rad/s]", -robot.velocity, robot.velocity),
        (trajectory.qdd, "acceleration [rad/s²]", -robot.acceleration, robot.acceleration),
    ]
    for ax, (values, label, lower, upper) in zip(axes, rows, strict=True):
        for j, name in enumerate(robot.joint_names):
            colour = colours[j % len(colours)]
            ax.plot(t, values[:, j], color=colour, label=name, linewidth=1.2)
            ax.axhline(upper[j], color=colour, linestyle=":", linewidth=0.8)
            ax.axhline(lower[j], color=colour, linestyle=":", linewidth=0.8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        for segment in trajectory.segments:
            ax.axvline(segment.t0_s, color="0.8", linewidth=0.6)
    for event in trajectory.gripper:
        axes[0].annotate(event.action, (event.t_s, axes[0].get_ylim()[1]), fontsize=7,
                         ha="left", va="top")
    axes[0].legend(ncol=5, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, 1.25))
    axes[-1].set_xlabel("time [s]  (dotted: limits, grey: segment starts)")
    figure.suptitle(
        f"{trajectory.duration_s:.2f} s, smallest distance to the world "
        f"{trajectory.min_clearance_m * 1e3:.1f} mm",
        y=1.0,
    )
    _save(figure, path)


def plot_tracking(
    robot: Robot, trajectory: Trajectory, progress_s, q_present, path: str | Path  # type: ignore[no-untyped-def]
) -> None:
    """Planned against present joint positions, and their difference."""
    import numpy as np

    figure, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, name in enumerate(robot.joint_names):
        colour = colours[j % len(colours)]
        planned = np.interp(progress_s, trajectory.t, trajectory.q[:, j])
        top.plot(trajectory.t, trajectory.q[:, j], color=colour, linewidth=1.0, label=name)
        top.plot(progress_s, q_present[:, j], color=colour, linestyle="--", linewidth=1.0)
        bottom.plot(progress_s, q_present[:, j] - planned, color=colour, linewidth=1.0)
    top.set_ylabel("q [rad] (solid plan, dashed servos)")
    bottom.set_ylabel("present − plan [rad]")
    bottom.set_xlabel("time along the trajectory [s]")
    top.legend(ncol=5, fontsize=7)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    _save(figure, path)
