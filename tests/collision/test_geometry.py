"""FCL objects and numpy bodies are where the robot and scene files put them.

Probes are FCL spheres: FCL's sphere-capsule, sphere-cylinder and sphere-box
distances are closed forms, so these checks are exact.
"""

from __future__ import annotations

import fcl
import numpy as np
import pytest

from collision.geometry import (
    GRASPED_TOTEM,
    TABLE,
    FclModel,
    TableBox,
    arm_bodies,
    carried_totem_body,
    pose_bodies,
    segment_transform,
    totem_name,
)
from scenes.kinematics import frames


def _sphere(centre: np.ndarray, radius: float) -> fcl.CollisionObject:
    return fcl.CollisionObject(fcl.Sphere(radius), fcl.Transform(np.asarray(centre, float)))


def test_names():
    assert totem_name((2, 7)) == "totem(2,7)"
    assert (TABLE, GRASPED_TOTEM) == ("table", "grasped_totem")


@pytest.mark.parametrize(
    "start, end",
    [((0, 0, 0), (0, 0, 0.1)), ((0.1, 0.2, 0.3), (-0.1, 0.05, 0.0)), ((1, 0, 0), (1, 0, -0.2))],
)
def test_segment_transform_puts_capsule_on_segment(start, end):
    start, end = np.array(start, float), np.array(end, float)
    pose = segment_transform(start, end)
    assert np.allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(pose[:3, :3]), 1.0)
    capsule = fcl.CollisionObject(
        fcl.Capsule(0.01, float(np.linalg.norm(end - start))),
        fcl.Transform(pose[:3, :3], pose[:3, 3]),
    )
    # A probe 30 mm beyond each end along the axis is 20 mm away.
    axis = (end - start) / np.linalg.norm(end - start)
    for tip, sign in ((end, 1.0), (start, -1.0)):
        probe = _sphere(tip + sign * 0.03 * axis, 0.0)
        assert np.isclose(fcl.distance(capsule, probe), 0.02, atol=1e-9)


def test_bodies_follow_their_frames(robot):
    bodies = arm_bodies(robot)
    assert [b.name for b in bodies] == [c.name for c in robot.collision]
    q = robot.q_home
    chain = frames(robot, q)
    start, end = pose_bodies(bodies, chain)
    for body, a, b in zip(bodies, start, end, strict=True):
        frame = chain[body.frame]
        assert np.allclose(a, frame[:3, :3] @ body.from_m + frame[:3, 3])
        assert np.allclose(b, frame[:3, :3] @ body.to_m + frame[:3, 3])
    # Batched posing equals one-by-one posing.
    qs = np.stack([q, q + 0.1, q - 0.2])
    start_b, _ = pose_bodies(bodies, frames(robot, qs))
    assert np.allclose(start_b[1], pose_bodies(bodies, frames(robot, q + 0.1))[0])


def test_carried_totem_hangs_from_the_tool_tip(scene, robot, down):
    totem = scene.new_totem((2, 2))
    body = carried_totem_body(robot, totem)
    assert body.frame == robot.dof + 1 and body.flat_ends
    tip = scene.cell_center((2, 2)) + [0.0, 0.0, 0.12]
    q = down(robot, tip)
    top, bottom = pose_bodies((body,), frames(robot, q))
    assert np.allclose(top[0], tip, atol=1e-12)
    assert np.allclose(bottom[0], tip - [0.0, 0.0, totem.height_m], atol=1e-12)


def test_fcl_model_poses_arm_totems_and_carried_totem(scene, robot, down):
    model = FclModel(scene)
    totem = scene.new_totem((2, 2))
    tip = scene.cell_center((9, 9)) + [0.0, 0.0, 0.15]
    q = down(robot, tip)
    chain = frames(robot, q)
    objects = model.pose(chain, {totem_name((2, 2)): totem}, totem)
    assert set(objects) == {*[c.name for c in robot.collision], TABLE, "totem(2,2)", GRASPED_TOTEM}
    # A finger: a probe 10 mm below the capsule's lowest point.
    finger = next(c for c in robot.collision if c.name == "finger_left")
    low = chain[5][:3, :3] @ finger.to_m + chain[5][:3, 3]
    probe = _sphere(low - [0.0, 0.0, finger.radius_m + 0.01], 0.0)
    assert np.isclose(fcl.distance(objects["finger_left"], probe), 0.01, atol=1e-9)
    # Standing totem: a probe 10 mm above its top centre.
    top = scene.cell_center((2, 2)) + [0.0, 0.0, totem.height_m + 0.01]
    assert np.isclose(fcl.distance(objects["totem(2,2)"], _sphere(top, 0.0)), 0.01, atol=1e-9)
    # Carried totem: a probe 10 mm below its bottom, which is h below the tip.
    below = tip - [0.0, 0.0, totem.height_m + 0.01]
    assert np.isclose(fcl.distance(objects[GRASPED_TOTEM], _sphere(below, 0.0)), 0.01, atol=1e-9)
    # Table: top face at the table plane, square of 2 * half_size.
    above = np.array([0.2, -0.1, scene.table_z_m + 0.02])
    assert np.isclose(fcl.distance(objects[TABLE], _sphere(above, 0.0)), 0.02, atol=1e-9)
    beside = np.array([scene.table_half_size_m + 0.03, 0.0, scene.table_z_m - 0.001])
    assert np.isclose(fcl.distance(objects[TABLE], _sphere(beside, 0.0)), 0.03, atol=1e-9)


def test_fcl_model_moves_objects_in_place(scene, robot):
    model = FclModel(scene)
    first = model.pose(frames(robot, robot.q_home), {}, None)["finger_left"]
    second = model.pose(frames(robot, robot.q_home + 0.3), {}, None)["finger_left"]
    assert first is second  # built once, only moved
    assert not np.allclose(first.getTranslation(), model._arm["finger_left"][1][:3, 3])


def test_fcl_distance_signed_when_overlapping(scene, robot):
    model = FclModel(scene)
    model.pose(frames(robot, np.zeros(robot.dof)), {}, None)
    # Upper arm and forearm share the elbow: FCL's signed distance is negative.
    assert model.distance("upper_arm", "forearm") < 0.0
    assert model.collide("upper_arm", "forearm")


def test_table_box(scene):
    table = TableBox.from_scene(scene)
    assert table.z_top_m == scene.table_z_m
    assert np.isclose(table.centre_m[2] + table.half_extents_m[2], scene.table_z_m)
    assert np.allclose(table.half_extents_m[:2], scene.table_half_size_m)
