"""The grasp's yaw: the wrist roll that keeps the open fingers off the neighbours.

A pointing-down grasp may take any yaw (the angle of the tool's x axis, the
fingers' closing direction); yaw and yaw + pi are the same grasp. Its
fingers (the robot file's ``gripper.finger_links``, modelled open) are then
vertical capsules beside the totem, and at the grasp point, the lowest of the
straight descent, they are nearest the neighbouring totems: a neighbour one
cell away (10 mm between two lab totems) leaves room only where the fingers
do not point at it. :func:`choose_yaw` measures the fingers' distance to
every neighbour at a fan of yaws, in closed form (a vertical capsule and a
vertical cylinder), and picks the fitting yaw nearest the one the arm would
take anyway. The collision checker still verifies the descent it leads to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.exceptions import FingersDoNotFit
from scenes.kinematics import tool_down_rotation
from scenes.model import Robot

__all__ = ["YAW_CANDIDATES", "YawChoice", "choose_yaw", "finger_clearances"]

YAW_CANDIDATES = 24
"""Yaws tried over [0, pi): every 7.5 degrees."""
FIT_MARGIN_M = 0.002
"""Yaws that clear every neighbour by the scene's clearance plus this much
are preferred, so the sampled fan does not pick a yaw on the edge; a yaw
with only the clearance is taken when no other fits [m]."""


@dataclass(frozen=True)
class YawChoice:
    """The yaw a grasp must take, or None when every yaw fits.

    Attributes:
        yaw_rad: The chosen yaw in [0, pi), or None (free: the optimizer's).
        clearance_m: The fingers' smallest distance to a neighbour there
            (at the free yaws: the smallest over all of them) [m].
    """

    yaw_rad: float | None
    clearance_m: float


def finger_clearances(
    robot: Robot, tip_m: np.ndarray, yaws_rad: np.ndarray, totems_xyrh: np.ndarray,
    table_z_m: float,
) -> np.ndarray:
    """The open fingers' distance to each totem, tool pointing down at tip_m.

    Args:
        tip_m: Tool point, shape (3,) [m].
        yaws_rad: Yaws, shape (Y,) [rad].
        totems_xyrh: Totems' axis x, y, radius and height, shape (T, 4) [m].

    Returns:
        Shape (Y, T) [m], the smallest over the fingers (negative: overlap).
    """
    capsules = [c for c in robot.collision if c.name in robot.gripper.finger_links]
    rotation = tool_down_rotation(np.asarray(yaws_rad, dtype=float))  # (Y, 3, 3)
    origin = np.asarray(tip_m, dtype=float) + np.array([0.0, 0.0, robot.tool_z_m])
    out = np.full((len(yaws_rad), len(totems_xyrh)), np.inf)
    for capsule in capsules:
        ends = np.array([capsule.from_m, capsule.to_m])  # (2, 3) in the wrist-roll frame
        world = origin + np.einsum("yij,ej->yei", rotation, ends)  # (Y, 2, 3)
        axis_xy = world[:, 0, :2]  # the capsule is vertical: both ends share x, y
        low, high = world[:, :, 2].min(axis=1), world[:, :, 2].max(axis=1)
        d_xy = (np.linalg.norm(axis_xy[:, None, :] - totems_xyrh[None, :, :2], axis=-1)
                - totems_xyrh[None, :, 2])
        top = table_z_m + totems_xyrh[None, :, 3]
        d_z = np.maximum(np.maximum(low[:, None] - top, table_z_m - high[:, None]), 0.0)
        distance = np.where(d_z > 0.0, np.hypot(np.maximum(d_xy, 0.0), d_z), d_xy)
        out = np.minimum(out, distance - capsule.radius_m)
    return out


def choose_yaw(
    robot: Robot,
    cell: tuple[int, int],
    tip_m: np.ndarray,
    neighbours: dict[str, np.ndarray],
    table_z_m: float,
    clearance_m: float,
    reference_yaw_rad: float,
) -> YawChoice:
    """The yaw of a grasp at ``tip_m`` whose open fingers clear every neighbour.

    Args:
        cell: The cell (for the error).
        neighbours: Every other standing totem by name: x, y, radius, height [m].
        clearance_m: The scene's required clearance [m].
        reference_yaw_rad: The yaw the arm would take unconstrained.

    Returns:
        None as the yaw when every yaw fits with room to spare, else the
        fitting one nearest the reference (modulo pi).

    Raises:
        FingersDoNotFit: No yaw of the fan fits; names the nearest neighbour.
    """
    yaws = np.arange(YAW_CANDIDATES) * (math.pi / YAW_CANDIDATES)
    if not neighbours:
        return YawChoice(None, math.inf)
    names = list(neighbours)
    xyrh = np.array([neighbours[n] for n in names]).reshape(len(names), 4)
    distance = finger_clearances(robot, tip_m, yaws, xyrh, table_z_m)  # (Y, T)
    worst = distance.min(axis=1)
    roomy = worst >= clearance_m + FIT_MARGIN_M
    if roomy.all():
        return YawChoice(None, float(worst.min()))
    fits = roomy if roomy.any() else worst >= clearance_m
    if not fits.any():
        best = int(np.argmax(worst))
        nearest = names[int(np.argmin(distance[best]))]
        raise FingersDoNotFit(cell, nearest, float(worst[best]), clearance_m)
    turn = np.abs((yaws - reference_yaw_rad + math.pi / 2) % math.pi - math.pi / 2)
    index = int(np.argmin(np.where(fits, turn, np.inf)))
    return YawChoice(float(yaws[index]), float(worst[index]))
