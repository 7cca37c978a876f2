"""Signed distances between capsules, cylinders, boxes and planes, in numpy.

These kernels are the checker's fast path: vectorized over any leading
axes, exact where a closed form exists (segment-segment, capsule-plane,
two vertical cylinders) and exact to ~1e-9 m by a golden-section search
where it does not (a capsule against a cylinder or a box). That search is
exact, not a heuristic, because the signed distance to a convex set is a
convex, 1-Lipschitz function of the point, hence convex along a segment.

FCL (python-fcl 0.7) computes capsule-cylinder and capsule-box distances by
libccd's GJK, which overestimates them by up to ~0.3 mm at centimetre
scale (measured in ``tests/collision/test_distance.py``); for a 5 mm
clearance margin that is too coarse to be the reference, so FCL is used
where no exact form exists here (see :mod:`collision.blocks`).

Signed means: the Euclidean distance when apart; when overlapping, minus
the depth of the deepest point of the capsule's axis inside the other shape,
minus the capsule radius (a penetration measure, not the exact penetration
depth, which nobody downstream needs).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from collision.constants import GOLDEN_ITERATIONS, PARALLEL_EPS, RIM_POINTS

__all__ = [
    "box_sdf",
    "capsule_box",
    "capsule_cylinder",
    "cylinder_lowest_point",
    "cylinder_sdf",
    "cylinder_surface_points",
    "segment_min_sdf",
    "segment_segment",
    "vertical_cylinders",
]

_INVPHI = (np.sqrt(5.0) - 1.0) / 2.0

Sdf = Callable[[np.ndarray], np.ndarray]


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    # Spelled out: faster than einsum or sum() for a last axis of 3.
    return u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1] + u[..., 2] * v[..., 2]


def segment_segment(
    p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance between segments [p1, q1] and [p2, q2] (Ericson, 5.1.9).

    Args:
        p1, q1: Ends of the first segments, shape (..., 3) [m].
        p2, q2: Ends of the second segments, shape (..., 3) [m].

    Returns:
        The distances, shape (...) [m], and the parameters s, t in [0, 1] of
        the closest points p1 + s (q1 - p1) and p2 + t (q2 - p2).
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    c, b = _dot(d1, r), _dot(d1, d2)
    tiny = np.finfo(float).tiny
    a_safe, e_safe = np.maximum(a, tiny), np.maximum(e, tiny)
    denom = a * e - b * b
    # Parallel (or degenerate) segments: any s gives the distance, take 0.
    general = denom > PARALLEL_EPS * a * e
    s = np.where(general, np.clip((b * f - c * e) / np.where(general, denom, 1.0), 0, 1), 0.0)
    t = (b * s + f) / e_safe
    # Clamp t and recompute s for the clamped t.
    s = np.where(
        t < 0.0,
        np.clip(-c / a_safe, 0, 1),
        np.where(t > 1.0, np.clip((b - c) / a_safe, 0, 1), s),
    )
    t = np.clip(t, 0.0, 1.0)
    # Point-like segments: the closest point of the other segment.
    point1, point2 = a <= tiny, e <= tiny
    s = np.where(point1, 0.0, s)
    t = np.where(point1 & ~point2, np.clip(f / e_safe, 0, 1), t)
    s = np.where(point2 & ~point1, np.clip(-c / a_safe, 0, 1), s)
    t = np.where(point2, 0.0, t)
    gap = (p1 + s[..., None] * d1) - (p2 + t[..., None] * d2)
    return np.sqrt(_dot(gap, gap)), s, t


def cylinder_sdf(p: np.ndarray, radius: np.ndarray, half_height: np.ndarray) -> np.ndarray:
    """Signed distance of points to solid cylinders in their own frames.

    Args:
        p: Points, shape (..., 3) [m], in frames whose z axis is the
            cylinder's axis and whose origin is its centre.
        radius: Cylinder radii, shape (...) or broadcastable [m].
        half_height: Half the cylinder heights, same shape [m].

    Returns:
        Shape (...) [m]: distance outside, minus the depth inside.
    """
    qx = np.hypot(p[..., 0], p[..., 1]) - radius
    qz = np.abs(p[..., 2]) - half_height
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qz, 0.0))
    return outside + np.minimum(np.maximum(qx, qz), 0.0)


def box_sdf(p: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    """Signed distance of points to axis-aligned boxes centred at the origin.

    Args:
        p: Points, shape (..., 3) [m], in the box frame.
        half_extents: Half side lengths, shape (..., 3) or (3,) [m].

    Returns:
        Shape (...) [m].
    """
    q = np.abs(p) - half_extents
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return outside + np.minimum(np.max(q, axis=-1), 0.0)


def segment_min_sdf(
    a: np.ndarray, b: np.ndarray, sdf: Sdf, iterations: int = GOLDEN_ITERATIONS
) -> tuple[np.ndarray, np.ndarray]:
    """Minimum of a convex signed distance along segments, by golden section.

    Args:
        a, b: Segment ends, shape (K, 3) [m], in the frame ``sdf`` expects.
        sdf: Signed distance of points, shape (K, 3) -> (K,) [m]; must be
            convex (the distance to a convex set is).
        iterations: Golden-section steps; the error is at most
            |b - a| * 0.618**iterations [m].

    Returns:
        The minimum, shape (K,) [m], and its parameter t in [0, 1].
    """
    d = b - a

    def f(t: np.ndarray) -> np.ndarray:
        return sdf(a + t[:, None] * d)

    lo, hi = np.zeros(len(a)), np.ones(len(a))
    x1, x2 = hi - _INVPHI, lo + _INVPHI
    f1, f2 = f(x1), f(x2)
    for _ in range(iterations):
        left = f1 <= f2  # the minimum is in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        xn = np.where(left, hi - _INVPHI * (hi - lo), lo + _INVPHI * (hi - lo))
        fn = f(xn)
        x1, f1, x2, f2 = (
            np.where(left, xn, x2),
            np.where(left, fn, f2),
            np.where(left, x1, xn),
            np.where(left, f1, fn),
        )
    # The ends are checked explicitly: a minimum at t = 0 or 1 is then exact.
    ts = np.stack([np.zeros(len(a)), np.ones(len(a)), x1, x2], axis=1)
    fs = np.stack([f(ts[:, 0]), f(ts[:, 1]), f1, f2], axis=1)
    best = np.argmin(fs, axis=1)
    rows = np.arange(len(a))
    return fs[rows, best], ts[rows, best]


def capsule_cylinder(
    a: np.ndarray,
    b: np.ndarray,
    capsule_radius: np.ndarray,
    centre: np.ndarray,
    rotation: np.ndarray | None,
    radius: np.ndarray,
    height: np.ndarray,
) -> np.ndarray:
    """Exact signed distance between capsules and solid cylinders.

    Args:
        a, b: Capsule axis ends, shape (K, 3) [m] (base frame).
        capsule_radius: Shape (K,) [m].
        centre: Cylinder centres, shape (K, 3) [m].
        rotation: Cylinder orientations, shape (K, 3, 3) (columns: the
            cylinder's axes, z along its axis), or None for vertical ones.
        radius: Cylinder radii, shape (K,) [m].
        height: Cylinder heights, shape (K,) [m].

    Returns:
        Shape (K,) [m].
    """
    a_local, b_local = a - centre, b - centre
    if rotation is not None:
        a_local = np.einsum("kji,kj->ki", rotation, a_local)
        b_local = np.einsum("kji,kj->ki", rotation, b_local)
    half = 0.5 * np.asarray(height)
    value, _ = segment_min_sdf(a_local, b_local, lambda p: cylinder_sdf(p, radius, half))
    return value - capsule_radius


def capsule_box(
    a: np.ndarray,
    b: np.ndarray,
    capsule_radius: np.ndarray,
    centre: np.ndarray,
    half_extents: np.ndarray,
) -> np.ndarray:
    """Exact signed distance between capsules and an axis-aligned box.

    Args:
        a, b: Capsule axis ends, shape (K, 3) [m].
        capsule_radius: Shape (K,) [m].
        centre: Box centre, shape (3,) [m].
        half_extents: Half side lengths, shape (3,) [m].

    Returns:
        Shape (K,) [m].
    """
    value, _ = segment_min_sdf(a - centre, b - centre, lambda p: box_sdf(p, half_extents))
    return value - capsule_radius


def cylinder_lowest_point(end0: np.ndarray, end1: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """The lowest point (least z) of solid cylinders.

    Args:
        end0, end1: Centres of the two end disks, shape (..., 3) [m].
        radius: Shape (...) or broadcastable [m].

    Returns:
        Shape (..., 3) [m]. For a vertical cylinder, the centre of its lower
        disk (every point of that disk is lowest).
    """
    axis = end1 - end0
    length = np.linalg.norm(axis, axis=-1, keepdims=True)
    u = axis / np.maximum(length, np.finfo(float).tiny)
    low_end = np.where((end0[..., 2] <= end1[..., 2])[..., None], end0, end1)
    # Steepest descent within the disk plane: -(e_z - (e_z . u) u).
    down = u[..., 2:3] * u
    down[..., 2] -= 1.0
    norm = np.linalg.norm(down, axis=-1, keepdims=True)
    w = np.where(norm > 1e-12, down / np.maximum(norm, 1e-300), 0.0)
    return low_end + np.asarray(radius)[..., None] * w


def cylinder_surface_points(
    end0: np.ndarray, end1: np.ndarray, radius: float, rim: int = RIM_POINTS
) -> np.ndarray:
    """Points on the surface of solid cylinders, for upper bounds.

    Nine rings along the side (the two rims among them), a ring at half
    the radius and the centre of each end disk.

    Args:
        end0, end1: Centres of the end disks, shape (K, 3) [m].
        radius: [m].
        rim: Points per ring.

    Returns:
        Shape (K, P, 3) [m].
    """
    axis = end1 - end0
    u = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-300)
    helper = np.where(np.abs(u[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(u, e1)
    angle = np.linspace(0.0, 2.0 * np.pi, rim, endpoint=False)
    ring = np.cos(angle)[None, :, None] * e1[:, None] + np.sin(angle)[None, :, None] * e2[:, None]
    along = np.linspace(0.0, 1.0, 9)
    side = end0[:, None, None] + along[None, :, None, None] * axis[:, None, None]
    side = (side + radius * ring[:, None]).reshape(len(end0), -1, 3)
    faces = [end0[:, None] + 0.5 * radius * ring, end1[:, None] + 0.5 * radius * ring]
    centres = np.stack([end0, end1], axis=1)
    return np.concatenate([side, *faces, centres], axis=1)


def vertical_cylinders(
    xy1: np.ndarray,
    z1: tuple[np.ndarray, np.ndarray],
    r1: np.ndarray,
    xy2: np.ndarray,
    z2: tuple[np.ndarray, np.ndarray],
    r2: np.ndarray,
) -> np.ndarray:
    """Exact signed distance between vertical cylinders (closed form).

    Their Minkowski difference is a vertical cylinder of radius r1 + r2, so
    the distance is a point-to-cylinder distance in (horizontal, vertical).

    Args:
        xy1: Axis positions, shape (..., 2) [m].
        z1: (bottom, top) heights, each shape (...) [m].
        r1: Radii, shape (...) [m].
        xy2, z2, r2: The same for the second cylinders.

    Returns:
        Shape (...) [m].
    """
    gap_h = np.linalg.norm(xy1 - xy2, axis=-1) - r1 - r2
    gap_z = np.maximum(z1[0] - z2[1], z2[0] - z1[1])
    outside = np.hypot(np.maximum(gap_h, 0.0), np.maximum(gap_z, 0.0))
    return outside + np.minimum(np.maximum(gap_h, gap_z), 0.0)
