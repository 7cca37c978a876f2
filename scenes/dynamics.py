"""A Pinocchio model of the arm, built from the same DH table, and the
gravity torques it holds.

Used for link placements, Jacobians and gravity torques: TOPP-RA's torque
constraint, the joint bounds of :mod:`planner.limits`, the emulator's
gravity (with masses of its own) and the driver's gravity compensation
(with the robot file's). Each joint is a revolute about its local z axis placed by the
constant DH factor RotX(alpha) TransX(a) TransZ(d) of :mod:`scenes.kinematics`;
one frame per joint and one for the tool tip.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from scenes.kinematics import dh_constant
from scenes.model import Robot

__all__ = ["TOOL_FRAME", "Gravity", "add_payload", "build_model", "gravity_torques"]

TOOL_FRAME = "tool"


def _se3(transform: list[list[float]]) -> pin.SE3:
    matrix = np.array(transform, dtype=float)
    return pin.SE3(matrix[:, :3], matrix[:, 3])


def build_model(robot: Robot) -> pin.Model:
    """Pinocchio model: joints named as in the robot file, frames per link.

    Link inertias are point-like masses at each joint's ``com_m`` (with a
    small regularising inertia): enough for gravity torques on this arm.
    """
    model = pin.Model()
    model.name = robot.name
    parent = 0
    base = pin.SE3(np.eye(3), np.array([0.0, 0.0, robot.base_z_m]))
    for index, joint in enumerate(robot.joints):
        placement = _se3(dh_constant(joint.a_m, joint.alpha_rad, joint.d_m))
        if index == 0:
            placement = base * placement
        joint_id = model.addJoint(
            parent,
            pin.JointModelRZ(),
            placement,
            joint.name,
            max_effort=np.array([robot.servo.stall_torque_nm]),
            max_velocity=np.array([joint.velocity_rad_s]),
            min_config=np.array([robot.lower[index]]),
            max_config=np.array([robot.upper[index]]),
        )
        inertia = pin.Inertia(
            joint.mass_kg, np.array(joint.com_m), np.eye(3) * 1e-5 * max(joint.mass_kg, 1e-3)
        )
        model.appendBodyToJoint(joint_id, inertia, pin.SE3.Identity())
        model.addFrame(
            pin.Frame(f"{joint.name}_link", joint_id, pin.SE3.Identity(), pin.FrameType.BODY)
        )
        parent = joint_id
    tool = pin.SE3(np.eye(3), np.array([0.0, 0.0, robot.tool_z_m]))
    model.addFrame(pin.Frame(TOOL_FRAME, parent, tool, pin.FrameType.OP_FRAME))
    return model


def gravity_torques(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """Gravity torques g(q), shape (dof,) [N m], for one configuration."""
    return np.asarray(pin.computeGeneralizedGravity(model, data, np.asarray(q, dtype=float)))


def add_payload(model: pin.Model, mass_kg: float) -> None:
    """Hang a point mass of ``mass_kg`` at the tool tip (a carried totem)."""
    tool = model.frames[model.getFrameId(TOOL_FRAME)]
    model.appendBodyToJoint(tool.parentJoint, pin.Inertia(
        mass_kg, tool.placement.translation, np.eye(3) * 1e-6), pin.SE3.Identity())


class Gravity:
    """The torque each joint holds against gravity, ``g(q)`` [N m].

    Args:
        robot: The kinematics and, unless ``mass_scale`` says otherwise, the
            masses and centres of mass.
        mass_scale: One factor per joint on its link's mass (the emulator's
            arm differs from the robot file's, as a real one does).
        payload_kg: A mass at the tool tip that the robot file does not know.
    """

    def __init__(self, robot: Robot, mass_scale: np.ndarray | None = None,
                 payload_kg: float = 0.0) -> None:
        if mass_scale is not None:
            from dataclasses import replace

            if len(mass_scale) != robot.dof or not np.all(np.asarray(mass_scale) > 0.0):
                raise ValueError(f"mass_scale needs {robot.dof} factors > 0, got {mass_scale}")
            robot = replace(robot, joints=tuple(
                replace(j, mass_kg=j.mass_kg * float(k))
                for j, k in zip(robot.joints, mass_scale, strict=True)))
        self.model = build_model(robot)
        if payload_kg > 0.0:
            add_payload(self.model, payload_kg)
        self._data = self.model.createData()

    def torques(self, q: np.ndarray) -> np.ndarray:
        """``g(q)``, shape (dof,) [N m]: the torque joint ``j`` must give, in
        its own positive direction, to hold the arm still at ``q``."""
        return gravity_torques(self.model, self._data, q)
