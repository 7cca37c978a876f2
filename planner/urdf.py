"""URDF and SRDF of the arm, generated from the robot file.

The URDF carries the kinematics (each joint placed by its constant DH factor
RotX(alpha) TransX(a) TransZ(d), as in :mod:`scenes.kinematics`), the
limits, the inertias of :mod:`scenes.dynamics`, and the collision
capsules of the robot file (URDF has no capsule: a cylinder and two end
spheres each). The SRDF disables collisions between the link pairs the
collision model never checks (adjacent and rigidly joined bodies).
"""

from __future__ import annotations

import math
from xml.sax.saxutils import quoteattr

import numpy as np

from scenes.model import CollisionCapsule, Robot

__all__ = ["link_name", "to_srdf", "to_urdf"]


def link_name(robot: Robot, frame: int) -> str:
    """URDF link of a chain frame: 0 the base plate, k the link of joint k."""
    return "base_link" if frame == 0 else f"{robot.joints[frame - 1].name}_link"


def _f(value: float) -> str:
    return repr(float(value))


def _vec(values) -> str:  # type: ignore[no-untyped-def]
    return " ".join(_f(v) for v in values)


def _capsule_geometry(capsule: CollisionCapsule) -> list[str]:
    start, end = np.array(capsule.from_m), np.array(capsule.to_m)
    axis = end - start
    length = float(np.linalg.norm(axis))
    out = []
    if length > 1e-12:
        direction = axis / length
        # rpy turning z onto the capsule's axis (yaw, then pitch).
        pitch = math.acos(max(-1.0, min(1.0, direction[2])))
        yaw = math.atan2(direction[1], direction[0])
        middle = 0.5 * (start + end)
        out.append(
            f'    <collision name={quoteattr(capsule.name)}>\n'
            f'      <origin xyz="{_vec(middle)}" rpy="0 {_f(pitch)} {_f(yaw)}"/>\n'
            f'      <geometry><cylinder radius="{_f(capsule.radius_m)}" '
            f'length="{_f(length)}"/></geometry>\n    </collision>'
        )
    for tag, point in (("start", start), ("end", end)):
        out.append(
            f'    <collision name={quoteattr(f"{capsule.name}_{tag}")}>\n'
            f'      <origin xyz="{_vec(point)}" rpy="0 0 0"/>\n'
            f'      <geometry><sphere radius="{_f(capsule.radius_m)}"/></geometry>\n'
            f'    </collision>'
        )
    return out


def to_urdf(robot: Robot) -> str:
    """The URDF document of the arm."""
    lines = ['<?xml version="1.0"?>', f"<robot name={quoteattr(robot.name)}>"]
    for frame in range(robot.dof + 1):
        name = link_name(robot, frame)
        lines.append(f"  <link name={quoteattr(name)}>")
        if frame > 0:
            joint = robot.joints[frame - 1]
            mass = max(joint.mass_kg, 1e-6)
            inertia = 1e-5 * max(joint.mass_kg, 1e-3)
            lines.append(
                f'    <inertial>\n      <origin xyz="{_vec(joint.com_m)}" rpy="0 0 0"/>\n'
                f'      <mass value="{_f(mass)}"/>\n'
                f'      <inertia ixx="{_f(inertia)}" ixy="0" ixz="0" iyy="{_f(inertia)}" '
                f'iyz="0" izz="{_f(inertia)}"/>\n    </inertial>'
            )
        for capsule in robot.collision:
            if capsule.frame == frame:
                lines.extend(_capsule_geometry(capsule))
        lines.append("  </link>")
    lines.append('  <link name="tool"/>')
    for index, joint in enumerate(robot.joints):
        alpha = joint.alpha_rad
        xyz = [joint.a_m, -math.sin(alpha) * joint.d_m, math.cos(alpha) * joint.d_m]
        if index == 0:
            xyz[2] += robot.base_z_m
        lines.append(
            f'  <joint name={quoteattr(joint.name)} type="revolute">\n'
            f'    <parent link={quoteattr(link_name(robot, index))}/>\n'
            f'    <child link={quoteattr(link_name(robot, index + 1))}/>\n'
            f'    <origin xyz="{_vec(xyz)}" rpy="{_f(alpha)} 0 0"/>\n'
            f'    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{_f(robot.lower[index])}" upper="{_f(robot.upper[index])}" '
            f'effort="{_f(robot.servo.stall_torque_nm)}" '
            f'velocity="{_f(joint.velocity_rad_s)}"/>\n  </joint>'
        )
    lines.append(
        f'  <joint name="tool_joint" type="fixed">\n'
        f'    <parent link={quoteattr(link_name(robot, robot.dof))}/>\n'
        f'    <child link="tool"/>\n'
        f'    <origin xyz="0 0 {_f(robot.tool_z_m)}" rpy="0 0 0"/>\n  </joint>'
    )
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def to_srdf(robot: Robot, disabled: list[tuple[str, str, str]] | None = None) -> str:
    """The SRDF: the arm group, home state, and disabled collision pairs.

    Args:
        disabled: (link, link, reason) pairs; default every pair of links
            adjacent in the chain (they share a joint).
    """
    if disabled is None:
        disabled = [
            (link_name(robot, k), link_name(robot, k + 1), "Adjacent")
            for k in range(robot.dof)
        ]
    lines = [
        '<?xml version="1.0"?>',
        f"<robot name={quoteattr(robot.name)}>",
        '  <group name="arm">',
        '    <chain base_link="base_link" tip_link="tool"/>',
        "  </group>",
        '  <group_state name="home" group="arm">',
    ]
    for joint, value in zip(robot.joints, robot.home_rad, strict=True):
        lines.append(f"    <joint name={quoteattr(joint.name)} value=\"{_f(value)}\"/>")
    lines.append("  </group_state>")
    for a, b, reason in disabled:
        lines.append(
            f"  <disable_collisions link1={quoteattr(a)} link2={quoteattr(b)} "
            f"reason={quoteattr(reason)}/>"
        )
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
