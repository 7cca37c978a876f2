"""The collision geometry of the arm and the world, as numpy data and FCL objects.

Bodies of the arm are the capsules of the robot file, each fixed in the
frame of the joint that carries it (frame 0 = the base plate); the carried
totem is a cylinder fixed in the tool frame. The world is the table (a thin
box whose top face is the table plane) and the totems standing on it
(vertical cylinders on cell centres). Names, used in every result:

- the link names of the robot file (``base``, ``upper_arm``, ...),
- ``table``,
- ``totem(i,j)`` for a totem standing in cell (i, j),
- ``grasped_totem`` for the totem the task is picking, both while it still
  stands in its cell and while the gripper carries it.

:class:`FclModel` builds the FCL objects once and only moves them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import fcl
import numpy as np

from collision.constants import TABLE_THICKNESS_M
from scenes.kinematics import held_axis
from scenes.model import Robot
from scenes.scene import Cell, Scene, Totem

__all__ = [
    "GRASPED_TOTEM",
    "TABLE",
    "Body",
    "FclModel",
    "TableBox",
    "arm_bodies",
    "carried_totem_body",
    "lever_arms",
    "pose_bodies",
    "segment_transform",
    "totem_name",
]

TABLE = "table"
GRASPED_TOTEM = "grasped_totem"


def lever_arms(robot: Robot, frame: int, extent_m: float) -> np.ndarray:
    """R_j: how far from joint j's axis a point of chain frame ``frame`` can
    be, when it lies within ``extent_m`` of that frame's origin.

    Offsets between consecutive frame origins are constant (|(a, d)| of each
    DH row, and the tool length after the last joint), so the bound holds in
    every configuration. A point that moves by dq moves at most
    ``sum_j |dq_j| R_j``.

    Returns:
        Shape (dof,) [m]; 0 for the joints after ``frame`` (they do not move it).
    """
    link = [0.0] + [math.hypot(j.a_m, j.d_m) for j in robot.joints[1:]] + [robot.tool_z_m]
    offset = np.cumsum(link)  # offset[k] - offset[j]: frame j to frame k, j >= 1
    arms = np.zeros(robot.dof)
    for j in range(1, min(frame, robot.dof) + 1):
        arms[j - 1] = offset[frame - 1] - offset[j - 1] + extent_m
    return arms


def totem_name(cell: Cell) -> str:
    """The name of a totem standing in ``cell``: ``totem(i,j)``."""
    return f"totem({cell[0]},{cell[1]})"


@dataclass(frozen=True)
class Body:
    """A moving primitive: a segment of a chain frame swept by a radius.

    A capsule (round ends) when ``flat_ends`` is False, a cylinder whose
    axis is the segment when True.

    Attributes:
        name: Link name, or ``grasped_totem``.
        frame: Index into :func:`scenes.kinematics.frames`: 0 the base
            plate, k the frame of joint k, dof + 1 the tool.
        from_m: Segment start in that frame, shape (3,) [m].
        to_m: Segment end in that frame, shape (3,) [m].
        radius_m: [m].
        flat_ends: Cylinder instead of capsule.
    """

    name: str
    frame: int
    from_m: tuple[float, float, float]
    to_m: tuple[float, float, float]
    radius_m: float
    flat_ends: bool = False

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.subtract(self.to_m, self.from_m)))


def arm_bodies(robot: Robot) -> tuple[Body, ...]:
    """The arm's capsules from the robot file, in file order."""
    return tuple(
        Body(c.name, c.frame, tuple(c.from_m), tuple(c.to_m), c.radius_m)  # type: ignore[arg-type]
        for c in robot.collision
    )


def carried_totem_body(robot: Robot, totem: Totem) -> Body:
    """The carried totem: a cylinder between the fingers, its top
    ``held_depth_m`` above the tool tip (the fingertips).

    Its axis is the tool z axis (which points down when grasping), or, held
    by a tilted grasp, :func:`held_axis` of its ``held_tilt_rad``: upright in
    the world either way, so at the place pose, with the tip at the grasp
    height above the table, its bottom touches the table.
    """
    top, bottom = carried_ends(totem)
    return Body(
        GRASPED_TOTEM,
        robot.dof + 1,
        (float(top[0]), float(top[1]), float(top[2])),
        (float(bottom[0]), float(bottom[1]), float(bottom[2])),
        float(totem.radius_m),
        flat_ends=True,
    )


def carried_ends(totem: Totem) -> tuple[np.ndarray, np.ndarray]:
    """A carried totem's top and bottom centres in the tool frame [m]."""
    axis = held_axis(totem.held_tilt_rad)
    return (-float(totem.held_depth_m) * axis,
            (float(totem.height_m) - float(totem.held_depth_m)) * axis)


def pose_bodies(bodies: tuple[Body, ...], frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segment ends of bodies in the base frame, batched.

    Args:
        bodies: The bodies.
        frames: Chain frames, shape (..., dof + 2, 4, 4).

    Returns:
        Start and end points, each shape (..., len(bodies), 3) [m].
    """
    index = np.array([b.frame for b in bodies], dtype=int)
    local = np.array([[*b.from_m, 1.0] for b in bodies]), np.array([[*b.to_m, 1.0] for b in bodies])
    selected = frames[..., index, :3, :]  # (..., nb, 3, 4)
    return (
        np.einsum("...bij,bj->...bi", selected, local[0]),
        np.einsum("...bij,bj->...bi", selected, local[1]),
    )


def segment_transform(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """A frame at a segment's midpoint whose z axis runs along it.

    FCL's capsules and cylinders are centred on their origin along their z
    axis; this is the pose that puts one on the segment.

    Args:
        start, end: Shape (3,) [m].

    Returns:
        Homogeneous transform, shape (4, 4).
    """
    axis = np.asarray(end, float) - np.asarray(start, float)
    length = float(np.linalg.norm(axis))
    out = np.eye(4)
    out[:3, 3] = (np.asarray(start, float) + np.asarray(end, float)) / 2.0
    if length == 0.0:
        return out
    z = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    out[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    return out


@dataclass(frozen=True)
class TableBox:
    """The table: a box of side 2 * half_size whose top face is at z_top.

    Attributes:
        z_top_m: Height of the table plane in the base frame [m].
        half_size_m: Half the side of the square table [m].
        thickness_m: [m].
    """

    z_top_m: float
    half_size_m: float
    thickness_m: float = TABLE_THICKNESS_M

    @classmethod
    def from_scene(cls, scene: Scene) -> TableBox:
        return cls(float(scene.table_z_m), float(scene.table_half_size_m))

    @property
    def centre_m(self) -> np.ndarray:
        """Shape (3,) [m]."""
        return np.array([0.0, 0.0, self.z_top_m - self.thickness_m / 2.0])

    @property
    def half_extents_m(self) -> np.ndarray:
        """Shape (3,) [m]."""
        return np.array([self.half_size_m, self.half_size_m, self.thickness_m / 2.0])


def _fcl_object(geometry: fcl.CollisionGeometry, pose: np.ndarray) -> fcl.CollisionObject:
    return fcl.CollisionObject(geometry, fcl.Transform(pose[:3, :3], pose[:3, 3]))


class FclModel:
    """FCL objects of one scene: built once, moved per configuration.

    Standing totems and carried totems are created on first use and cached
    by their (cell, size), so a task's changing world reuses them.
    """

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.robot = scene.robot
        self.table = TableBox.from_scene(scene)
        pose = np.eye(4)
        pose[:3, 3] = self.table.centre_m
        extents = 2.0 * self.table.half_extents_m
        self._table = _fcl_object(fcl.Box(*extents), pose)
        self._arm: dict[str, tuple[fcl.CollisionObject, np.ndarray, int]] = {}
        for body in arm_bodies(self.robot):
            local = segment_transform(np.array(body.from_m), np.array(body.to_m))
            geometry = fcl.Capsule(body.radius_m, body.length_m)
            self._arm[body.name] = (_fcl_object(geometry, local), local, body.frame)
        self._standing: dict[Totem, fcl.CollisionObject] = {}
        self._carried: dict[tuple[float, float, float],
                            tuple[fcl.CollisionObject, np.ndarray]] = {}
        self._objects: dict[str, fcl.CollisionObject] = {}

    def standing_totem(self, totem: Totem) -> fcl.CollisionObject:
        """The (static) FCL cylinder of a totem standing in its cell."""
        if totem not in self._standing:
            pose = np.eye(4)
            pose[:3, 3] = self.scene.totem_position(totem)
            pose[2, 3] += totem.height_m / 2.0
            self._standing[totem] = _fcl_object(fcl.Cylinder(totem.radius_m, totem.height_m), pose)
        return self._standing[totem]

    def pose(
        self,
        frames: np.ndarray,
        totems: dict[str, Totem],
        carried: Totem | None,
    ) -> dict[str, fcl.CollisionObject]:
        """Move the arm (and the carried totem) to one configuration.

        Args:
            frames: Chain frames of one configuration, shape (dof + 2, 4, 4).
            totems: Standing totems by name.
            carried: The totem the gripper carries, if any.

        Returns:
            Every FCL object by name, posed.
        """
        objects: dict[str, fcl.CollisionObject] = {TABLE: self._table}
        for name, (obj, local, frame) in self._arm.items():
            pose = frames[frame] @ local
            obj.setTransform(fcl.Transform(pose[:3, :3], pose[:3, 3]))
            objects[name] = obj
        for name, totem in totems.items():
            objects[name] = self.standing_totem(totem)
        if carried is not None:
            key = (float(carried.radius_m), float(carried.height_m),
                   float(carried.held_tilt_rad))
            if key not in self._carried:
                body = carried_totem_body(self.robot, carried)
                local = segment_transform(np.array(body.from_m), np.array(body.to_m))
                geometry = fcl.Cylinder(carried.radius_m, carried.height_m)
                self._carried[key] = (_fcl_object(geometry, local), local)
            obj, local = self._carried[key]
            pose = frames[self.robot.dof + 1] @ local
            obj.setTransform(fcl.Transform(pose[:3, :3], pose[:3, 3]))
            objects[GRASPED_TOTEM] = obj
        self._objects = objects
        return objects

    def distance(self, name1: str, name2: str, signed: bool = True) -> float:
        """FCL's distance between two objects as last posed [m].

        Asked unsigned first: FCL 0.7 answers capsule pairs in closed form
        then (negative when they overlap), but through GJK/EPA when the
        signed distance is requested, with errors up to ~1 mm measured and
        no answer at all (it never returns) for capsules that share an end
        point. Other overlapping pairs come back as -1, the unsigned
        query's "in contact".

        Args:
            name1, name2: Object names.
            signed: Ask the signed distance of overlapping non-capsule
                pairs; if False they give NaN (FCL's EPA is then never run).
        """
        o1, o2 = self._objects[name1], self._objects[name2]
        value = float(fcl.distance(o1, o2, fcl.DistanceRequest()))
        if value != -1.0:
            return value
        if not signed:
            return math.nan
        return float(fcl.distance(o1, o2, fcl.DistanceRequest(enable_signed_distance=True)))

    def collide(self, name1: str, name2: str) -> bool:
        """FCL's boolean collision test between two objects as last posed."""
        return bool(fcl.collide(self._objects[name1], self._objects[name2]))
