"""What the emulated gripper closes on: totems standing on the table.

The emulator's servos know nothing of the arm; this world does. Before each
packet it reads the joint servos' positions, puts the tool tip where the
robot file's kinematics say, and when the open fingers stand around a totem
(the tip within its radius of the totem's axis, above the table and at
least :data:`PAD_GRIP_M` below the totem's top, so that the pads cover its
side, pointing down or tilted by at most :data:`scenes.scene.MAX_TILT_LIMIT_RAD`) it places the
totem in the gripper servo's way
(:attr:`~driver.servo_model.ServoModel.stop_below` at the totem's width).
Closed on it, the totem travels with the gripper; opened again, or the
gripper's torque cut (an alarm shutdown: the fingers no longer squeeze),
it stands where the tip is. With nothing there the fingers close to their
goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from driver.control_table import MX28
from scenes.kinematics import fk
from scenes.model import Robot, load_robot
from scenes.scene import MAX_TILT_LIMIT_RAD, Scene

__all__ = ["TableTotem", "TableWorld", "WorldModel"]

RELEASE_MARGIN_M = 0.001
"""The fingers let go once their gap exceeds the totem's width by this [m]."""
PAD_GRIP_M = 0.005
"""The emulated pads hold a totem only when the fingertips (the tool point)
are at least this far below its top [m]: the pads must cover some of its
side. A model figure, half the robot file's ``min_overlap_m`` (what the
planner keeps), so a grasp at the planner's limit still holds here and one
that closes at or above the top does not."""


@dataclass(frozen=True)
class TableTotem:
    """A totem standing on the table (or held): its axis and size [m]."""

    x_m: float
    y_m: float
    radius_m: float
    height_m: float

    def to_list(self) -> list[float]:
        """``[x, y, radius, height]``, its JSON form."""
        return [self.x_m, self.y_m, self.radius_m, self.height_m]


@dataclass(frozen=True)
class TableWorld:
    """The emulator's table: the robot file (for the arm's kinematics and the
    gripper's geometry), the totems and the table's height [m]."""

    robot_file: str
    totems: tuple[TableTotem, ...] = ()
    table_z_m: float = 0.0

    @classmethod
    def of_scene(cls, scene: Scene, robot_file: str | None = None) -> TableWorld:
        """A scene's totems on its table (its robot file unless another is given)."""
        totems = tuple(TableTotem(*map(float, scene.totem_position(t)[:2]), t.radius_m,
                                  t.height_m) for t in scene.totems)
        return cls(robot_file or scene.robot.source, totems, scene.table_z_m)

    def to_json(self) -> dict[str, Any]:
        return {"robot_file": self.robot_file, "table_z_m": self.table_z_m,
                "totems": [t.to_list() for t in self.totems]}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> TableWorld:
        return cls(str(data["robot_file"]), tuple(TableTotem(*map(float, t))
                                                  for t in data["totems"]),
                   float(data["table_z_m"]))


class WorldModel:
    """The table as the emulated arm moves in it."""

    def __init__(self, world: TableWorld) -> None:
        self.robot: Robot = load_robot(world.robot_file)
        self.table_z_m = world.table_z_m
        self.standing: list[TableTotem] = list(world.totems)
        self.held: TableTotem | None = None

    def update(self, servo_of: Any) -> None:
        """Place the totems for the servos' present positions (``servo_of``:
        servo ID -> its :class:`~driver.servo_model.ServoModel`)."""
        robot, gripper = self.robot, self.robot.gripper
        servo = servo_of(gripper.servo_id)
        width = gripper.width_at(servo.position_tick)
        pose = fk(robot, robot.from_ticks([servo_of(j.servo_id).position_tick
                                           for j in robot.joints]))
        # Pointing down, or leaning as a tilted grasp may (the fingers still
        # straddle an upright totem).
        tip, down = pose[:3, 3], pose[2, 2] < -math.cos(MAX_TILT_LIMIT_RAD) - 1e-9
        if self.held is not None:
            limp = not servo.value(MX28.torque_enable)  # an alarm shutdown, a reset
            if limp or width > 2.0 * self.held.radius_m + RELEASE_MARGIN_M:
                # let go (or, limp, no longer squeezed: it falls): it stands
                # where the tip is
                self.standing.append(replace(self.held, x_m=float(tip[0]), y_m=float(tip[1])))
                self.held, servo.stop_below = None, None
            else:
                servo.stop_below = gripper.tick_at(2.0 * self.held.radius_m)
            return
        servo.stop_below = None
        for totem in self.standing:
            between = ((tip[0] - totem.x_m) ** 2 + (tip[1] - totem.y_m) ** 2 <= totem.radius_m ** 2
                       and self.table_z_m <= tip[2]
                       <= self.table_z_m + totem.height_m - PAD_GRIP_M)
            if down and between and width >= 2.0 * totem.radius_m:
                servo.stop_below = gripper.tick_at(2.0 * totem.radius_m)
                if servo.position_tick <= servo.stop_below + 0.5:  # closed on it
                    self.standing.remove(totem)
                    self.held = totem
                return

    def to_json(self) -> dict[str, Any]:
        return {"standing": [t.to_list() for t in self.standing],
                "held": None if self.held is None else self.held.to_list()}
