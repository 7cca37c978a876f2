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

import itertools

from collision.distance import segment_segment
from collision.geometry import GRASPED_TOTEM, TableBox, arm_bodies, pose_bodies
from scenes.kinematics import frames as chain_frames
from scenes.model import Robot

__all__ = [
    "carried_excluded_links",
    "excluded_self_pairs",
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
