"""Numerical tolerances of armplan, in one place."""

__all__ = [
    "AXIS_EPS_M",
    "IK_LIMIT_TOL_RAD",
    "IK_PLANE_TOL",
    "IK_REACH_TOL",
    "ROTATION_TOL",
]

AXIS_EPS_M = 1e-12
"""A target closer than this to the base axis [m] leaves base yaw to the approach
direction (or to the reference configuration when the tool is vertical)."""

IK_PLANE_TOL = 1e-9
"""Largest out-of-plane component of the approach axis (unit vector) accepted."""

IK_REACH_TOL = 1e-9
"""Relative slack of the elbow's cosine before a target counts out of reach;
within it the elbow is taken fully stretched (or folded), never NaN."""

IK_LIMIT_TOL_RAD = 1e-7
"""A joint value this far past a limit [rad] still counts within it. Near the
stretched elbow the closed form loses about half the digits of q3 (and so
of q4): ~1e-8 rad, which must not turn a configuration at its limit into
"beyond" (1e-7 rad is 7e-5 of a servo tick)."""

ROTATION_TOL = 1e-6
"""Largest deviation of R^T R from identity accepted for a target rotation."""
