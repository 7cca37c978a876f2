"""Which pairs of bodies are checked for self-collision, and why the rest are not.

A pair is excluded only when checking it could never report anything but a
contact, or never anything at all:

- **rigid**: both bodies hang on the same chain frame (wrist, gripper and
  the two fingers all ride frame 5): their distance never changes.
- **adjacent**: the bodies ride consecutive body frames (no body frame in
  between, e.g. base 0 / upper_arm 2, upper_arm 2 / forearm 3, forearm 3 /
  wrist 5) and their capsules overlap at the home configuration: they share
  the joint(s) between them, so they touch at every configuration (the
  tests confirm it on random configurations within the limits). Bodies on
  consecutive frames that do *not* overlap at home (forearm-gripper,
  forearm-fingers) are checked.
- **mounted**: a body of the base plate (frame 0) that touches the table
  at home stands on it (the base): it never moves, so the contact is by
  construction. Frame-0 bodies are still checked against totems.
- **carried**: the carried totem is rigid with the tool, hence with every
  body on the last joint frame (wrist, gripper, fingers: the fingers hold
  it); it is checked against the other links.

Everything else (base vs forearm/wrist/gripper/each finger, upper_arm vs
wrist/gripper/each finger, forearm vs gripper/each finger) is checked.
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np

from collision.distance import capsule_cylinder, segment_segment
from collision.geometry import GRASPED_TOTEM, TableBox, arm_bodies, lever_arms, pose_bodies
from scenes.kinematics import frames as chain_frames
from scenes.model import Robot

__all__ = [
    "FOLD_STEP_RAD",
    "carried_excluded_links",
    "excluded_self_pairs",
    "fold_window",
    "grasp_contacts",
    "mounted_on_table",
    "self_collision_pairs",
]


def _home_distances(robot: Robot) -> dict[tuple[str, str], float]:
    bodies = arm_bodies(robot)
    start, end = pose_bodies(bodies, chain_frames(robot, robot.q_home))
    out = {}
    for i, j in itertools.combinations(range(len(bodies)), 2):
        distance, _, _ = segment_segment(start[i], end[i], start[j], end[j])
        out[bodies[i].name, bodies[j].name] = (
            float(distance) - bodies[i].radius_m - bodies[j].radius_m
        )
    return out


def excluded_self_pairs(robot: Robot) -> dict[tuple[str, str], str]:
    """The arm body pairs not checked, each with the reason.

    Returns:
        ``{(name_a, name_b): reason}`` with names in robot-file order.
    """
    bodies = arm_bodies(robot)
    body_frames = sorted({b.frame for b in bodies})
    home = _home_distances(robot)
    out: dict[tuple[str, str], str] = {}
    for a, b in itertools.combinations(bodies, 2):
        if a.frame == b.frame:
            out[a.name, b.name] = f"rigid: both on frame {a.frame}"
            continue
        low, high = sorted((a.frame, b.frame))
        consecutive = body_frames.index(high) == body_frames.index(low) + 1
        if consecutive and home[a.name, b.name] <= 0.0:
            joints = ", ".join(robot.joints[k].name for k in range(low, high))
            out[a.name, b.name] = f"adjacent: overlap at joint(s) {joints} by construction"
    return out


def self_collision_pairs(robot: Robot) -> tuple[tuple[str, str], ...]:
    """The arm body pairs checked for self-collision (robot-file order)."""
    excluded = excluded_self_pairs(robot)
    names = [b.name for b in arm_bodies(robot)]
    return tuple(p for p in itertools.combinations(names, 2) if p not in excluded)


def mounted_on_table(robot: Robot, table: TableBox) -> frozenset[str]:
    """Base-plate bodies that touch the table: they stand on it."""
    out = set()
    for body in arm_bodies(robot):
        if body.frame != 0:
            continue
        lowest = min(body.from_m[2], body.to_m[2]) - body.radius_m
        if lowest <= table.z_top_m:
            out.add(body.name)
    return frozenset(out)


def carried_excluded_links(robot: Robot) -> frozenset[str]:
    """Links rigid with the tool, never checked against the carried totem."""
    return frozenset(b.name for b in arm_bodies(robot) if b.frame == robot.dof)


def grasp_contacts(robot: Robot) -> frozenset[tuple[str, str]]:
    """The contacts of a grasp: each finger with the grasped totem (allowed
    while the fingers close around it, carry it, or leave it)."""
    return frozenset((finger, GRASPED_TOTEM) for finger in robot.gripper.finger_links)


FOLD_STEP_RAD = 0.02
"""Grid step of :func:`fold_window`'s certificate [rad]."""


def _grid_frames(robot: Robot, g3: np.ndarray, g4: np.ndarray, j3: int, j4: int
                 ) -> np.ndarray:
    """``chain_frames`` of every (q3, q4) of the grid g3 x g4 (the other
    joints at 0), flattened q3-major: the frames up to joint j3's depend on
    q3 alone, and each later one is joint j3's frame times its own pose in
    that frame, which depends on q4 alone, so the chain is computed on each
    axis once and the grid's frames are one product per later frame (0.08
    instead of 0.13 s for the chain on all of the grid's 67,000 points; the
    same frames to 2e-16)."""
    along3, along4 = np.zeros((len(g3), robot.dof)), np.zeros((len(g4), robot.dof))
    along3[:, j3], along4[:, j4] = g3, g4
    first, second = chain_frames(robot, along3), chain_frames(robot, along4)
    joint3 = j3 + 1  # frame index of joint j3 (0 is the base plate)
    out = np.empty((len(g3), len(g4), robot.dof + 2, 4, 4))
    out[:, :, : joint3 + 1] = first[:, None, : joint3 + 1]
    relative = np.linalg.inv(second[:, joint3])[:, None] @ second[:, joint3 + 1:]
    out[:, :, joint3 + 1:] = first[:, None, None, joint3] @ relative[None]
    return out.reshape(-1, robot.dof + 2, 4, 4)


@functools.lru_cache(maxsize=32)
def fold_window(
    robot: Robot, clearance_m: float, carried_m: tuple[float, float, float] | None = None
) -> tuple[float, float]:
    """The window of the fold q3 + q4 (elbow plus wrist pitch) [rad] inside
    which nothing the wrist roll carries comes within ``clearance_m`` of the
    upper arm, anywhere in the joint limits.

    What rides the last joint frame (wrist, gripper, fingers; the carried
    totem hangs from the tool) can reach the upper arm only by folding back
    over it (q3 + q4 large) or under it (both at their lower limits). Their
    distance to the upper arm depends on q3 and q4 alone: the upper arm
    rides frame 2, and q5 turns about the tool axis, about which the carried
    totem is symmetric and around which each off-axis body (a finger) is
    replaced by its swept envelope, a cylinder on the axis. Certificate: the
    distance on a grid of step ``FOLD_STEP_RAD`` over the (q3, q4) limits,
    less the most it can change within half a step (the lever arms of
    :func:`collision.geometry.lever_arms`); the window holds the home fold
    and no grid cell whose fold range reaches a cell below the clearance.
    The fold is linear along the straight joint interpolation, so a motion
    whose knots are in the window is in it throughout.

    Args:
        carried_m: The carried totem's radius, height and depth (how far its
            top stands above the tool tip) [m], if any.

    Raises:
        ValueError: Even the home fold is not certified (a robot file whose
            bodies overlap the upper arm).

    Computed once per robot, clearance and carried size (0.18 s; 0.25 s
    with a carried totem).
    """
    names = {b.name: b for b in arm_bodies(robot)}
    upper = names["upper_arm"]
    distal = [b for b in arm_bodies(robot) if b.frame == robot.dof]
    j3, j4 = 2, 3  # elbow and wrist pitch (0-based)
    g3 = np.arange(robot.lower[j3], robot.upper[j3] + FOLD_STEP_RAD, FOLD_STEP_RAD)
    g4 = np.arange(robot.lower[j4], robot.upper[j4] + FOLD_STEP_RAD, FOLD_STEP_RAD)
    q = np.zeros((len(g3), len(g4), robot.dof))
    q[..., j3], q[..., j4] = g3[:, None], g4[None, :]
    q = q.reshape(-1, robot.dof)
    chain = _grid_frames(robot, g3, g4, j3, j4)  # (N, dof + 2, 4, 4), as chain_frames(robot, q)

    def at(frame: int, point: tuple[float, float, float] | np.ndarray) -> np.ndarray:
        return chain[:, frame, :3, :3] @ np.asarray(point, float) + chain[:, frame, :3, 3]

    a, b = at(upper.frame, upper.from_m), at(upper.frame, upper.to_m)
    n = len(q)
    distance = np.full(n, np.inf)
    extent = 0.0  # how far the distal bodies reach from the last joint frame's origin
    for body in distal:
        ends = np.array([body.from_m, body.to_m])
        off_axis = float(np.max(np.hypot(ends[:, 0], ends[:, 1])))
        extent = max(extent, float(np.max(np.linalg.norm(ends, axis=1))) + body.radius_m)
        if off_axis < 1e-12:  # on the roll axis: the capsule itself
            d, _, _ = segment_segment(a, b, at(body.frame, body.from_m), at(body.frame, body.to_m))
            d = d - upper.radius_m - body.radius_m
        else:  # swept about the roll axis: a cylinder covering it
            low, high = ends[:, 2].min() - body.radius_m, ends[:, 2].max() + body.radius_m
            centre = at(body.frame, (0.0, 0.0, (low + high) / 2.0))
            d = capsule_cylinder(a, b, np.full(n, upper.radius_m), centre,
                                 chain[:, body.frame, :3, :3], np.full(n, off_axis + body.radius_m),
                                 np.full(n, high - low))
        distance = np.minimum(distance, d)
    if carried_m is not None:
        radius_m, height_m, depth_m = carried_m
        tool = robot.dof + 1
        centre = at(tool, (0.0, 0.0, height_m / 2.0 - depth_m))
        distance = np.minimum(distance, capsule_cylinder(
            a, b, np.full(n, upper.radius_m), centre, chain[:, tool, :3, :3],
            np.full(n, radius_m), np.full(n, height_m)))
        extent = max(extent, robot.tool_z_m + math.hypot(height_m - depth_m, radius_m))
    reach = lever_arms(robot, robot.dof, extent)
    slack = 0.5 * FOLD_STEP_RAD * (reach[j3] + reach[j4])
    fold = q[:, j3] + q[:, j4]
    unsafe = fold[distance < clearance_m + slack]
    home = float(robot.q_home[j3] + robot.q_home[j4])
    # A cell spans its fold +- one step: keep every unsafe cell's span outside.
    above, below = unsafe[unsafe > home], unsafe[unsafe < home]
    high = float(above.min()) - FOLD_STEP_RAD if above.size else math.inf
    low = float(below.max()) + FOLD_STEP_RAD if below.size else -math.inf
    if not low < home < high or np.any(np.abs(unsafe - home) <= FOLD_STEP_RAD):
        raise ValueError("the home fold is not clear of the upper arm: check the robot file")
    return low, high
