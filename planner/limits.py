"""Joint speed and acceleration bounds from the MX-28's datasheet and the
arm's own gravity load: where the robot file's limits come from.

For each joint, over configurations spread through the joint limits
(seeded), with a payload at the tool tip (a carried totem):

- the largest gravity torque the joint holds, ``tau_g`` (Pinocchio RNEA with
  the robot file's masses and centres of mass);
- the speed the servo still reaches against it, on the datasheet's linear
  torque-speed line (55 rpm no-load, 2.5 N m stall at 12 V):
  ``w0 (1 - tau_g / tau_stall)``, times the derating;
- the acceleration its remaining torque gives the largest inertia the joint
  sees (the mass matrix's diagonal), ``(derate tau_stall - tau_g) / M_jj``.
  The motor's own inertia through the 193:1 gearbox is not in the model (no
  datasheet figure): this bound is an upper one, far above what is used.

``python -m planner.limits`` prints the table beside the robot file's limits;
a test keeps every limit of the robot file under its bound.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from scenes.model import Robot, load_robot

__all__ = ["JointBound", "joint_bounds"]

PAYLOAD_KG = 0.05
"""The carried totem's mass [kg] (a 30 x 65 mm plastic totem weighs less:
an upper figure; weigh the lab's totems to refine it)."""


@dataclass(frozen=True)
class JointBound:
    """One joint's bounds and what they come from."""

    name: str
    gravity_nm: float
    """Largest gravity torque it holds [N m]."""
    inertia_kgm2: float
    """Largest inertia it moves [kg m^2]."""
    velocity_rad_s: float
    acceleration_rad_s2: float


def joint_bounds(robot: Robot, payload_kg: float = PAYLOAD_KG, derate: float | None = None,
                 samples: int = 2000, seed: int = 0) -> list[JointBound]:
    """Each joint's derated speed and acceleration bounds (see the module);
    ``derate`` defaults to the robot file's ``servo.derating``."""
    derate = robot.servo.derating if derate is None else derate
    import pinocchio as pin

    from scenes.dynamics import add_payload, build_model

    model = build_model(robot)
    add_payload(model, payload_kg)
    data = model.createData()
    rng = np.random.default_rng(seed)
    gravity = np.zeros(robot.dof)
    inertia = np.zeros(robot.dof)
    for q in rng.uniform(robot.lower, robot.upper, size=(samples, robot.dof)):
        gravity = np.maximum(gravity, np.abs(pin.computeGeneralizedGravity(model, data, q)))
        inertia = np.maximum(inertia, np.diag(pin.crba(model, data, q)))
    stall, w0 = robot.servo.stall_torque_nm, robot.servo.no_load_speed_rad_s
    return [JointBound(joint.name, float(gravity[j]), float(inertia[j]),
                       derate * w0 * max(0.0, 1.0 - gravity[j] / stall),
                       max(0.0, derate * stall - gravity[j]) / float(inertia[j]))
            for j, joint in enumerate(robot.joints)]


def main(argv: list[str] | None = None) -> int:
    from scenes import DEFAULT_ROBOT

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robot", default=str(DEFAULT_ROBOT))
    parser.add_argument("--payload-kg", type=float, default=PAYLOAD_KG)
    parser.add_argument("--derate", type=float, default=None,
                        help="fraction of the datasheet's line (default: the robot file's)")
    args = parser.parse_args(argv)
    robot = load_robot(args.robot)
    args.derate = robot.servo.derating if args.derate is None else args.derate
    print(f"MX-28 at 12 V: stall {robot.servo.stall_torque_nm} N m, no load "
          f"{robot.servo.no_load_speed_rad_s} rad/s; derating {args.derate}, payload "
          f"{args.payload_kg} kg")
    print("| joint | gravity [N m] | inertia [kg m^2] | velocity bound / file [rad/s] "
          "| acceleration bound / file [rad/s^2] |")
    print("|---|---|---|---|---|")
    for joint, bound in zip(robot.joints, joint_bounds(robot, args.payload_kg, args.derate),
                            strict=True):
        print(f"| {joint.name} | {bound.gravity_nm:.3f} | {bound.inertia_kgm2:.2e} "
              f"| {bound.velocity_rad_s:.2f} / {joint.velocity_rad_s:g} "
              f"| {bound.acceleration_rad_s2:.1f} / {joint.acceleration_rad_s2:g} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
