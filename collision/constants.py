"""Numerical constants of the collision package, in one place [SI units]."""

from __future__ import annotations

__all__ = [
    "BOUNDS_AGREE_M",
    "CULL_CHUNK",
    "DEFAULT_MAX_STEP_M",
    "GOLDEN_ITERATIONS",
    "PARALLEL_EPS",
    "RIM_POINTS",
    "TABLE_THICKNESS_M",
    "VERTICAL_EPS",
]

# [m] The table is modelled as a box this thick under its top face: thin
# enough to stay out of the way of links that reach past its edge, thick
# enough that nothing passes through it between two samples.
TABLE_THICKNESS_M = 0.02

# [m] Default bound on how far any point of the arm (or the carried totem)
# may move between two consecutive checked samples of a path.
DEFAULT_MAX_STEP_M = 0.002

# Golden-section iterations of the exact segment-to-convex-shape distance:
# the bracket shrinks to 0.618**40 = 4.4e-9 of the segment, so for segments
# up to 0.5 m the distance is exact to 2.2e-9 m (the signed distance is
# 1-Lipschitz, hence the error is at most segment length x bracket width).
GOLDEN_ITERATIONS = 40

# Samples per chunk of the swept-box culling of link-versus-totem pairs.
CULL_CHUNK = 16

# Relative threshold below which two segments count as parallel.
PARALLEL_EPS = 1e-12

# |1 - |axis_z|| below which a carried totem counts as vertical, so that its
# distance to a standing totem has a closed form (two parallel cylinders).
VERTICAL_EPS = 1e-12

# [m] Where no exact distance exists here (a tilted carried totem against a
# standing one), an upper bound this close to the proven lower bound is
# taken as the distance; farther, the lower bound is (conservative).
BOUNDS_AGREE_M = 1e-4

# Points per rim when sampling a cylinder's surface for an upper bound.
RIM_POINTS = 32
