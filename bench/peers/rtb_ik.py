"""Robotics Toolbox for Python (the successor of the toolbox of the lab
report) as an IK peer: the report's DH model from RevoluteMDH links.

Two of its solvers: ``ETS.ik_LM`` (Levenberg-Marquardt in C++) and
``ETS.ikine_LM`` (the same method in Python). ``DHRobot.ik_LM`` is not used:
in roboticstoolbox-python 1.5 it multiplies the target by the inverse tool
transform although the robot's ETS already ends with the tool, so with a
tool offset it converges to the wrong pose (it reports success on a pose
0.089 m off). The ETS methods take the target as it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import roboticstoolbox as rtb
from spatialmath import SE3

from scenes.model import Robot

__all__ = ["FREE_YAW_MASK", "FULL_MASK", "RtbIk", "RtbOptions", "build_dh_robot"]

FULL_MASK = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
"""A target from FK of the arm: the 5-DOF arm reaches its full pose exactly."""
FREE_YAW_MASK = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0])
"""Pointing down with a free yaw: the rotation about world z (= the tool
axis when it points down) is not weighted."""


def build_dh_robot(robot: Robot) -> rtb.DHRobot:
    """The arm as the report wrote it: modified DH rows, base and tool offsets."""
    links = [
        rtb.RevoluteMDH(a=j.a_m, alpha=j.alpha_rad, d=j.d_m, qlim=[lo, hi])
        for j, lo, hi in zip(robot.joints, robot.lower, robot.upper, strict=True)
    ]
    return rtb.DHRobot(
        links, base=SE3.Tz(robot.base_z_m), tool=SE3.Tz(robot.tool_z_m), name=robot.name
    )


@dataclass(frozen=True)
class RtbOptions:
    """Solver settings (the library's defaults, a tighter residual)."""

    ilimit: int = 30
    """Iterations per search."""
    slimit: int = 100
    """Searches (random restarts) before giving up."""
    tol: float = 1e-12
    """Residual 0.5 e^T W e: 1e-12 is about 1.4 µm / µrad of error."""


class RtbIk:
    """One target at a time, as the toolbox is used."""

    def __init__(self, robot: Robot, options: RtbOptions | None = None) -> None:
        self.robot = robot
        self.options = options or RtbOptions()
        self.dh = build_dh_robot(robot)
        self.ets = self.dh.ets()

    def solve_c(self, target: np.ndarray, q0: np.ndarray, mask: np.ndarray,
                slimit: int | None = None) -> tuple[np.ndarray, bool]:
        """``ETS.ik_LM`` (C++) for one 4x4 target; (q, success)."""
        o = self.options
        sol = self.ets.ik_LM(target, q0=q0, ilimit=o.ilimit, slimit=slimit or o.slimit,
                             tol=o.tol, mask=mask, joint_limits=True)
        return np.asarray(sol.q, dtype=float), bool(sol.success)

    def solve_py(self, target: np.ndarray, q0: np.ndarray, mask: np.ndarray,
                 slimit: int | None = None, seed: int = 0) -> tuple[np.ndarray, bool]:
        """``ETS.ikine_LM`` (Python) for one 4x4 target; (q, success)."""
        o = self.options
        sol = self.ets.ikine_LM(target, q0=q0, ilimit=o.ilimit, slimit=slimit or o.slimit,
                                tol=o.tol, mask=mask, joint_limits=True, seed=seed)
        return np.asarray(sol.q, dtype=float), bool(sol.success)
