"""Gravity on the emulated arm: the torque each joint servo holds.

Before each packet the emulator reads the joint servos' positions and, with
a Pinocchio model of its own arm (the robot file's kinematics, masses of its
own: a real arm differs from its file, and may carry what the file does not
know), computes the torque each joint holds against gravity. Each servo then
holds it as an MX-28's position loop does (:class:`~driver.servo_model.ServoModel`):
its proportional term needs a position error for every newton-metre, so the
horn settles short of its goal (sag), it is slower under load (the
datasheet's linear torque-speed line) and Present Load reports the torque.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from scenes.dynamics import Gravity
from scenes.model import Robot, load_robot

__all__ = ["ArmGravity", "GravityConfig"]


@dataclass(frozen=True)
class GravityConfig:
    """The emulated arm's masses.

    Attributes:
        robot_file: The robot file (kinematics, tick calibration, masses).
        mass_scale: One factor per joint on its link's mass: the emulated
            arm's masses against the file's (1.0: the same).
        payload_kg: A mass at the tool tip the robot file does not know.
    """

    robot_file: str
    mass_scale: tuple[float, ...] = ()
    payload_kg: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {"robot_file": self.robot_file, "mass_scale": list(self.mass_scale),
                "payload_kg": self.payload_kg}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> GravityConfig:
        return cls(str(data["robot_file"]), tuple(float(k) for k in data["mass_scale"]),
                   float(data["payload_kg"]))


class ArmGravity:
    """The emulated arm under gravity."""

    def __init__(self, config: GravityConfig) -> None:
        self.robot: Robot = load_robot(config.robot_file)
        scale = np.array(config.mass_scale) if config.mass_scale else None
        self._gravity = Gravity(self.robot, scale, config.payload_kg)

    def update(self, servo_of: Any) -> None:
        """Give each joint servo the torque it holds, as a fraction of its
        stall torque in its own tick direction (``servo_of``: servo ID -> its
        :class:`~driver.servo_model.ServoModel`)."""
        robot = self.robot
        try:
            servos = [servo_of(j.servo_id) for j in robot.joints]
        except KeyError:  # a bus without the whole arm on it: nothing to hold
            return
        q = robot.from_ticks(np.array([s.position_tick for s in servos]))
        torques = self._gravity.torques(q)
        for joint, servo, torque in zip(robot.joints, servos, torques, strict=True):
            servo.hold_fraction = joint.tick_sign * float(torque) / robot.servo.stall_torque_nm
