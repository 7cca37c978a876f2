"""A Pinocchio model of the arm, built from the same DH table.

Used for link placements, Jacobians and gravity torques (TOPP-RA's torque
constraint). Each joint is a revolute about its local z axis placed by the
constant DH factor RotX(alpha) TransX(a) TransZ(d) of :mod:`scenes.kinematics`;
one frame per joint and one for the tool tip.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from scenes.kinematics import dh_constant
from scenes.model import Robot

__all__ = ["TOOL_FRAME", "build_model", "gravity_torques"]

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
