"""The optimizer's smooth collision model: spheres along the arm's capsules.

Each collision capsule of the robot file, and a carried totem (a flat-ended
cylinder hanging below the tip), is covered by spheres along its axis,
spaced at most a radius apart and just large enough that their union holds
the whole body: the model never sees more room than there is. Distances to the table (a
half-space) and to the totems (vertical cylinders) are smooth CasADi
expressions of q, so IPOPT can keep them above the clearance margin. The
collision checker (:mod:`collision`) then verifies the exact geometry of the dense result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from collision.geometry import GRASPED_TOTEM as GRASPED
from planner.symbolic import frames_casadi
from scenes.kinematics import held_axis
from scenes.model import Robot

__all__ = [
    "SMOOTH_EPS_M",
    "Sphere",
    "arm_spheres",
    "attached_spheres",
    "cylinder_distance",
    "held_rotation",
    "smooth_max0",
    "sphere_centres",
]

SMOOTH_EPS_M = 1e-3
"""Smoothing width of max(x, 0) [m]; the smoothed distance overestimates the
true one by at most half of it, which the constraints subtract."""


@dataclass(frozen=True)
class Sphere:
    """A sphere fixed in a chain frame (index as in ``frames``: 0 = base plate,
    k = joint k, dof + 1 = tool tip)."""

    body: str
    frame: int
    centre_m: tuple[float, float, float]
    radius_m: float


def _cover(
    body: str, frame: int, start: np.ndarray, end: np.ndarray, radius_m: float
) -> list[Sphere]:
    """Spheres centred on the segment start-end, spaced s <= radius apart, of
    radius sqrt(r^2 + (s/2)^2): every point within r of the segment (a
    capsule), or of a flat-ended cylinder of radius r along it, is inside one
    (its nearest segment point is within s/2 of a centre, at a right angle,
    or is an end, which is a centre)."""
    length = float(np.linalg.norm(end - start))
    count = max(2, math.ceil(length / radius_m) + 1)
    covering = math.hypot(radius_m, 0.5 * length / (count - 1))
    return [Sphere(body, frame, tuple(start + t * (end - start)), covering)
            for t in np.linspace(0.0, 1.0, count)]


def arm_spheres(robot: Robot) -> list[Sphere]:
    """Spheres covering every collision capsule (see :func:`_cover`)."""
    out = []
    for capsule in robot.collision:
        out += _cover(capsule.name, capsule.frame, np.array(capsule.from_m),
                      np.array(capsule.to_m), capsule.radius_m)
    return out


def attached_spheres(robot: Robot, radius_m: float, height_m: float,
                     held_tilt_rad: float = 0.0, depth_m: float = 0.0) -> list[Sphere]:
    """Spheres covering a totem between the fingers, its top ``depth_m``
    above the tool tip and the rest hanging below, rims included (see
    :func:`_cover`): along the tool z axis, or along
    :func:`scenes.kinematics.held_axis` when a grasp of ``held_tilt_rad``
    holds it."""
    axis = held_axis(held_tilt_rad)
    return _cover(GRASPED, robot.dof + 1, -depth_m * axis, (height_m - depth_m) * axis,
                  radius_m)


def held_rotation(tilt: Any) -> Any:
    """The rotation about the tool's x axis that turns the tool z axis into
    :func:`scenes.kinematics.held_axis` of ``tilt`` (a CasADi expression)."""
    c, s = ca.cos(tilt), ca.sin(tilt)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def sphere_centres(robot: Robot, q: Any, spheres: list[Sphere],
                   held_tilt: Any = None) -> list[Any]:
    """World positions of the sphere centres as CasADi 3-vectors of q; the
    carried totem's spheres (given untilted) turned by :func:`held_rotation`
    of ``held_tilt`` (a parameter) when given."""
    chain = frames_casadi(robot, q)
    turn = None if held_tilt is None else held_rotation(held_tilt)
    out = []
    for s in spheres:
        local = ca.DM(s.centre_m)
        if turn is not None and s.body == GRASPED:
            local = turn @ local
        out.append(chain[s.frame][:3, :3] @ local + chain[s.frame][:3, 3])
    return out


def smooth_max0(x: Any) -> Any:
    """A smooth max(x, 0), above it by at most SMOOTH_EPS_M / 2."""
    return 0.5 * (x + ca.sqrt(x * x + SMOOTH_EPS_M**2))


def cylinder_distance(
    centre: Any, radius_m: float, base_xy: Any, cyl_radius_m: Any, cyl_height_m: Any
) -> Any:
    """Smooth signed-ish distance between a sphere and a vertical cylinder.

    Exact outside the cylinder's radius or above its top (the distance to the
    nearest point of a flat-topped cylinder), minus the smoothing bias so it
    never overestimates. Inside both (penetration) it is at most 0.
    """
    horizontal = ca.sqrt((centre[0] - base_xy[0]) ** 2 + (centre[1] - base_xy[1]) ** 2 + 1e-12)
    outward = smooth_max0(horizontal - cyl_radius_m)
    above = smooth_max0(centre[2] - cyl_height_m)
    return ca.sqrt(outward**2 + above**2 + 1e-12) - radius_m - SMOOTH_EPS_M
