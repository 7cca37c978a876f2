"""The numpy distance kernels against FCL and against brute force.

FCL is the reference where python-fcl 0.7 computes in closed form (sphere vs
cylinder or box, separated capsule pairs asked unsigned): agreement to
1e-6 m. Where FCL uses libccd's GJK (capsule vs cylinder or box, cylinder
pairs), GJK only bounds the distance from above, loosely; there the
reference is a two-level brute-force minimisation along the segment, and
FCL must lie above the exact value and within 1 mm of it.
"""

from __future__ import annotations

import fcl
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from collision.distance import (
    box_sdf,
    capsule_box,
    capsule_cylinder,
    cylinder_lowest_point,
    cylinder_sdf,
    cylinder_surface_points,
    segment_segment,
    vertical_cylinders,
)
from collision.geometry import segment_transform

FAST = settings(max_examples=60, deadline=None, derandomize=True)

point = arrays(float, 3, elements=st.floats(-0.15, 0.15))
radius = st.floats(0.003, 0.03)

CYL_RADIUS, CYL_HEIGHT = 0.015, 0.065
BOX_HALF = np.array([0.08, 0.05, 0.01])


def _fcl_capsule(a: np.ndarray, b: np.ndarray, r: float) -> fcl.CollisionObject:
    pose = segment_transform(a, b)
    geometry = fcl.Capsule(r, float(np.linalg.norm(b - a)))
    return fcl.CollisionObject(geometry, fcl.Transform(pose[:3, :3], pose[:3, 3]))


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip((p - a) @ ab / max(ab @ ab, 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _brute_min(a: np.ndarray, b: np.ndarray, sdf) -> float:
    """Min of a convex function along [a, b]: a coarse grid, then a fine grid
    around the best node (the minimiser lies between its neighbours)."""
    t = np.linspace(0.0, 1.0, 2001)
    values = sdf(a + t[:, None] * (b - a))
    k = int(np.argmin(values))
    fine = np.linspace(t[max(k - 1, 0)], t[min(k + 1, 2000)], 20001)
    return float(sdf(a + fine[:, None] * (b - a)).min())


@FAST
@given(point, point, point, point)
def test_segment_segment_matches_brute_force(p1, q1, p2, q2):
    distance, s, t = segment_segment(p1, q1, p2, q2)
    brute = _brute_min(p1, q1, lambda p: _point_segment(p, p2, q2))
    assert abs(distance - brute) < 1e-7
    assert 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0
    closest = (p1 + s * (q1 - p1)) - (p2 + t * (q2 - p2))
    assert np.isclose(np.linalg.norm(closest), distance, atol=1e-12)


@FAST
@given(point, point, point, point, radius, radius)
def test_capsule_pair_matches_fcl_closed_form(p1, q1, p2, q2, r1, r2):
    distance = float(segment_segment(p1, q1, p2, q2)[0]) - r1 - r2
    # FCL 0.7 answers unsigned separated capsule pairs in closed form.
    reference = fcl.distance(_fcl_capsule(p1, q1, r1), _fcl_capsule(p2, q2, r2))
    if distance > 1e-9:
        assert abs(reference - distance) < 1e-6
    else:
        assert reference <= 0.0


@FAST
@given(point, radius)
def test_cylinder_and_box_sdf_match_fcl_spheres(p, r):
    sphere = fcl.CollisionObject(fcl.Sphere(r), fcl.Transform(p))
    cylinder = fcl.CollisionObject(fcl.Cylinder(CYL_RADIUS, CYL_HEIGHT))
    box = fcl.CollisionObject(fcl.Box(*(2 * BOX_HALF)))
    to_cylinder = float(cylinder_sdf(p, CYL_RADIUS, CYL_HEIGHT / 2)) - r
    to_box = float(box_sdf(p, BOX_HALF)) - r
    # FCL's sphere-cylinder and sphere-box are closed forms: exact references.
    if to_cylinder > 1e-9:
        assert abs(fcl.distance(sphere, cylinder) - to_cylinder) < 1e-9
    if to_box > 1e-9:
        assert abs(fcl.distance(sphere, box) - to_box) < 1e-9


def test_sdf_inside_is_minus_depth():
    assert np.isclose(cylinder_sdf(np.array([0.01, 0.0, 0.0]), 0.015, 0.0325), -0.005)
    assert np.isclose(box_sdf(np.array([0.0, 0.0, 0.004]), BOX_HALF), -0.006)


@FAST
@given(point, point, radius)
def test_capsule_cylinder_is_exact(a, b, r):
    centre = np.array([0.02, -0.01, 0.03])
    value = capsule_cylinder(
        a[None],
        b[None],
        np.array([r]),
        centre[None],
        None,
        np.array([CYL_RADIUS]),
        np.array([CYL_HEIGHT]),
    )[0]
    brute = _brute_min(
        a - centre, b - centre, lambda p: cylinder_sdf(p, CYL_RADIUS, CYL_HEIGHT / 2)
    )
    assert abs(value - (brute - r)) < 1e-6
    assert value <= brute - r + 1e-12  # the search never misses the minimum from above
    if value > 1e-9:
        obj = fcl.CollisionObject(fcl.Cylinder(CYL_RADIUS, CYL_HEIGHT), fcl.Transform(centre))
        gjk = fcl.distance(_fcl_capsule(a, b, r), obj)
        assert value - 1e-9 <= gjk <= value + 1e-3


@FAST
@given(point, point, radius, st.floats(-np.pi, np.pi), st.floats(0.0, np.pi))
def test_capsule_cylinder_rotated_equals_cylinder_frame(a, b, r, yaw, tilt):
    """A tilted cylinder: the kernel in the world equals it in the cylinder's frame."""
    cz, sz, cx, sx = np.cos(yaw), np.sin(yaw), np.cos(tilt), np.sin(tilt)
    rotation = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]) @ np.array(
        [[1, 0, 0], [0, cx, -sx], [0, sx, cx]]
    )
    centre = np.array([0.01, 0.02, 0.05])
    world = capsule_cylinder(
        a[None],
        b[None],
        np.array([r]),
        centre[None],
        rotation[None],
        np.array([CYL_RADIUS]),
        np.array([CYL_HEIGHT]),
    )[0]
    a_local, b_local = rotation.T @ (a - centre), rotation.T @ (b - centre)
    brute = _brute_min(a_local, b_local, lambda p: cylinder_sdf(p, CYL_RADIUS, CYL_HEIGHT / 2))
    assert abs(world - (brute - r)) < 1e-6


@FAST
@given(point, point, radius)
def test_capsule_box_is_exact(a, b, r):
    centre = np.array([0.0, 0.01, -0.01])
    value = capsule_box(a[None], b[None], np.array([r]), centre, BOX_HALF)[0]
    brute = _brute_min(a - centre, b - centre, lambda p: box_sdf(p, BOX_HALF))
    assert abs(value - (brute - r)) < 1e-6
    if value > 1e-9:
        obj = fcl.CollisionObject(fcl.Box(*(2 * BOX_HALF)), fcl.Transform(centre))
        gjk = fcl.distance(_fcl_capsule(a, b, r), obj)
        assert value - 1e-9 <= gjk <= value + 1e-3


@FAST
@given(
    arrays(float, 2, elements=st.floats(-0.08, 0.08)),
    st.floats(-0.05, 0.15),
    st.floats(0.005, 0.03),
)
def test_vertical_cylinders_closed_form(xy, z_bottom, r):
    height = 0.065
    value = float(
        vertical_cylinders(
            xy,
            (np.array(z_bottom), np.array(z_bottom + height)),
            np.array(r),
            np.zeros(2),
            (np.array(0.0), np.array(CYL_HEIGHT)),
            np.array(CYL_RADIUS),
        )
    )
    # Against brute force over the first cylinder's surface (an upper bound
    # within the sampling's reach) in the second one's signed distance.
    end0, end1 = np.array([[*xy, z_bottom]]), np.array([[*xy, z_bottom + height]])
    points = cylinder_surface_points(end0, end1, r, rim=720)[0]
    centre = np.array([0.0, 0.0, CYL_HEIGHT / 2])
    sampled = cylinder_sdf(points - centre, CYL_RADIUS, CYL_HEIGHT / 2).min()
    assert value <= sampled + 1e-12
    if value > 0.0:
        # 720 points per ring: chord error r (1 - cos(pi / 720)) < 1e-7 m;
        # the rings and face centres hold the closest point of parallel
        # vertical cylinders except face-to-face, where a face point is.
        assert sampled - value < 1e-6 or abs(xy).max() < CYL_RADIUS + r


def test_fcl_gjk_is_off_for_coaxial_cylinders():
    """Pins the FCL defect that keeps FCL out of the checker's decisions:
    two coaxial cylinders 60 mm apart come out ~67 mm apart. If FCL is
    fixed, this fails: revisit collision.blocks._bounded_exact."""
    a = fcl.CollisionObject(fcl.Cylinder(0.015625, 0.065), fcl.Transform(np.array([0, 0, 0.1575])))
    b = fcl.CollisionObject(fcl.Cylinder(0.015, 0.065), fcl.Transform(np.array([0, 0, 0.0325])))
    assert fcl.distance(a, b) - 0.06 > 5e-3


@pytest.mark.parametrize(
    "axis", [(0.0, 0.0, -1.0), (0.0, 0.0, 1.0), (0.3, -0.2, -0.9), (1.0, 0.0, 0.0), (0.5, 0.5, 0.1)]
)
def test_cylinder_lowest_point(axis):
    top, r, h = np.array([0.01, 0.02, 0.2]), 0.015, 0.065
    u = np.array(axis) / np.linalg.norm(axis)
    bottom = top + h * u
    low = cylinder_lowest_point(top, bottom, r)
    # Brute force over the two rims.
    helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    angle = np.linspace(0, 2 * np.pi, 100001)[:, None]
    rim = r * (np.cos(angle) * e1 + np.sin(angle) * e2)
    lowest = min((top + rim)[:, 2].min(), (bottom + rim)[:, 2].min())
    assert np.isclose(low[2], lowest, atol=1e-9)
    # The point lies on the cylinder: on an end disk, within the radius.
    on_end = min(np.linalg.norm(low - top), np.linalg.norm(low - bottom))
    assert on_end <= r + 1e-12
