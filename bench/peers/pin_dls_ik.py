"""Damped least-squares IK on the Pinocchio model (a standard CLIK loop).

Error in the tool frame, e = log6(oMf^-1 oMdes); step
dq = J^T (J J^T + lambda I)^-1 e with J = -Jlog6(e)^-1-corrected frame
Jacobian, as in Pinocchio's own inverse-kinematics example; joints clipped
into their window after each step; random restarts like the toolbox's.
With a free yaw the rotation about the tool axis (local angular z) is
dropped from the error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from scenes.dynamics import TOOL_FRAME, build_model
from scenes.model import Robot

__all__ = ["DlsIk", "DlsOptions"]


@dataclass(frozen=True)
class DlsOptions:
    """Solver settings, matched to the toolbox's (30 iterations x 100 searches)."""

    ilimit: int = 30
    slimit: int = 100
    damping: float = 1e-6
    position_tol_m: float = 1e-6
    rotation_tol_rad: float = 1e-6


class DlsIk:
    """One target at a time."""

    def __init__(self, robot: Robot, options: DlsOptions | None = None,
                 seed: int = 0) -> None:
        self.robot = robot
        self.options = options or DlsOptions()
        self.model = build_model(robot)
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(TOOL_FRAME)
        self.rng = np.random.default_rng(seed)

    def solve(self, target: np.ndarray, q0: np.ndarray, free_yaw: bool = False,
              slimit: int | None = None) -> tuple[np.ndarray, bool]:
        """IK of one 4x4 target from ``q0`` (then random restarts); (q, success)."""
        o = self.options
        model, data, frame = self.model, self.data, self.frame
        lower, upper = self.robot.lower, self.robot.upper
        desired = pin.SE3(target[:3, :3].copy(), target[:3, 3].copy())
        rows = slice(0, 5) if free_yaw else slice(0, 6)
        damping = o.damping * np.eye(5 if free_yaw else 6)
        q = np.array(q0, dtype=float)
        for search in range(slimit or o.slimit):
            if search > 0:
                q = self.rng.uniform(lower, upper)
            for _ in range(o.ilimit):
                pin.framesForwardKinematics(model, data, q)
                current_to_desired = data.oMf[frame].actInv(desired)
                error = pin.log6(current_to_desired).vector
                if free_yaw:
                    error[5] = 0.0
                if (np.linalg.norm(error[:3]) < o.position_tol_m
                        and np.linalg.norm(error[3:]) < o.rotation_tol_rad):
                    return q, True
                jacobian = pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL)
                jacobian = (pin.Jlog6(current_to_desired.inverse()) @ jacobian)[rows]
                step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + damping,
                                                    error[rows])
                q = np.clip(q + step, lower, upper)
        return q, False
