"""The self-collision pair list: what is excluded is provably uninformative,
what is checked can be apart (home, q = 0) or in contact (folded)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from collision.checker import WorldState
from collision.distance import capsule_cylinder, segment_segment
from collision.geometry import TableBox, arm_bodies, lever_arms, pose_bodies
from collision.pairs import (
    carried_excluded_links,
    excluded_self_pairs,
    fold_window,
    mounted_on_table,
    self_collision_pairs,
)
from scenes.kinematics import frames
from scenes.scene import Totem

RNG_SEED = 3
FOLDED = np.array([0.0, -0.3, -1.9, -0.2, 0.0])  # elbow folded back: gripper meets base


def _random_configurations(robot, n: int) -> np.ndarray:
    rng = np.random.default_rng(RNG_SEED)
    return rng.uniform(robot.lower, robot.upper, size=(n, robot.dof))


def _pair_distance(robot, q: np.ndarray, a: str, b: str) -> np.ndarray:
    bodies = {body.name: body for body in arm_bodies(robot)}
    start, end = pose_bodies((bodies[a], bodies[b]), frames(robot, q))
    d, _, _ = segment_segment(start[..., 0, :], end[..., 0, :], start[..., 1, :], end[..., 1, :])
    return d - bodies[a].radius_m - bodies[b].radius_m


def test_lab_pair_lists(robot):
    excluded = excluded_self_pairs(robot)
    assert {p for p, why in excluded.items() if why.startswith("adjacent")} == {
        ("base", "upper_arm"),
        ("upper_arm", "forearm"),
        ("forearm", "wrist"),
    }
    assert {p for p, why in excluded.items() if why.startswith("rigid")} == {
        ("wrist", "gripper"),
        ("wrist", "finger_left"),
        ("wrist", "finger_right"),
        ("gripper", "finger_left"),
        ("gripper", "finger_right"),
        ("finger_left", "finger_right"),
    }
    assert set(self_collision_pairs(robot)) == {
        ("base", "forearm"),
        ("base", "wrist"),
        ("base", "gripper"),
        ("base", "finger_left"),
        ("base", "finger_right"),
        ("upper_arm", "wrist"),
        ("upper_arm", "gripper"),
        ("upper_arm", "finger_left"),
        ("upper_arm", "finger_right"),
        ("forearm", "gripper"),
        ("forearm", "finger_left"),
        ("forearm", "finger_right"),
    }
    names = [b.name for b in arm_bodies(robot)]
    assert len(excluded) + len(self_collision_pairs(robot)) == len(
        list(itertools.combinations(names, 2))
    )


@pytest.mark.parametrize(
    "pair", [("base", "upper_arm"), ("upper_arm", "forearm"), ("forearm", "wrist")]
)
def test_adjacent_pairs_touch_everywhere(robot, pair):
    """Excluding them loses nothing: they overlap at every configuration."""
    d = _pair_distance(robot, _random_configurations(robot, 2000), *pair)
    assert np.all(d < 0.0)


@pytest.mark.parametrize(
    "pair", [("wrist", "gripper"), ("wrist", "finger_left"), ("gripper", "finger_right"),
             ("finger_left", "finger_right")]
)
def test_rigid_pairs_never_change(robot, pair):
    d = _pair_distance(robot, _random_configurations(robot, 200), *pair)
    assert np.ptp(d) < 1e-12


@pytest.mark.parametrize("q_name", ["home", "zero"])
def test_no_self_collision_at_home_and_zero(checker, robot, q_name):
    q = robot.q_home if q_name == "home" else np.zeros(robot.dof)
    distances = checker.pair_distances(q, WorldState())
    checked = {p: distances[p] for p in self_collision_pairs(robot)}
    assert len(checked) == 12
    assert min(checked.values()) >= checker.scene.clearance_m


def test_folded_configuration_self_collides(checker, robot):
    assert np.all((robot.lower <= FOLDED) & (robot.upper >= FOLDED))
    everything_vs_table = {(b.name, "table") for b in arm_bodies(robot)}
    clearance = checker.clearance(FOLDED, WorldState(), allowed=everything_vs_table)
    assert (clearance.link, clearance.obj) == ("base", "gripper")
    assert clearance.distance_m == pytest.approx(
        float(_pair_distance(robot, FOLDED, "base", "gripper")), abs=1e-12
    )
    assert clearance.distance_m < -0.03
    check = checker.check_path(FOLDED[None], WorldState(), allowed=everything_vs_table)
    assert not check.collision_free
    assert (check.first_contact.link, check.first_contact.obj) == ("base", "gripper")


def test_base_stands_on_table_and_fingers_hold_the_carried_totem(scene, robot):
    assert mounted_on_table(robot, TableBox.from_scene(scene)) == {"base"}
    assert carried_excluded_links(robot) == {"wrist", "gripper", "finger_left", "finger_right"}


# --- the pairs the NLP has no distance rows for ------------------------------------

LAB_TOTEM = (0.015, 0.065, 0.020)  # radius, height, depth of the grasp down it [m]


@pytest.mark.parametrize("carried", [None, LAB_TOTEM])
def test_inside_the_fold_window_nothing_on_the_wrist_reaches_the_upper_arm(
    checker, robot, scene, carried
):
    """The window's certificate, checked against the exact checker on random
    configurations inside it, and shown not vacuous just outside it."""
    low, high = fold_window(robot, scene.clearance_m, carried)
    assert low < robot.q_home[2] + robot.q_home[3] < high
    world = WorldState((), None, Totem((1, 1), carried[0], carried[1], held_depth_m=carried[2])
                       if carried else None)
    distal = [b.name for b in arm_bodies(robot) if b.frame == robot.dof]
    if carried:
        distal.append("grasped_totem")
    q = _random_configurations(robot, 4000)
    fold = q[:, 2] + q[:, 3]
    inside = q[(fold > low) & (fold < high)]
    assert len(inside) > 3000
    for config in inside:
        distances = checker.pair_distances(config, world)
        nearest = min(distances.get(("upper_arm", d), distances.get((d, "upper_arm"), np.inf))
                      for d in distal)
        assert nearest >= scene.clearance_m, (config, nearest)
    if carried:  # under the upper arm, both at their lower limits: a contact
        corner = np.array([0.0, 1.0, robot.lower[2], robot.lower[3], 0.0])
        assert corner[2] + corner[3] < low
        assert checker.pair_distances(corner, world)["upper_arm", "grasped_totem"] < 0.0


def test_the_forearm_cannot_reach_the_gripper_fingers_or_a_lab_totem(robot, scene):
    """Their distance depends on the wrist pitch q4 alone (q5 turns about the
    tool axis: the carried totem is symmetric about it, each finger is covered
    by its swept envelope): on a 1 mrad grid over q4's limits, less the most
    it can change within half a step, it stays above the clearance."""
    step = 1e-3
    q = np.zeros((int((robot.upper[3] - robot.lower[3]) / step) + 2, robot.dof))
    q[:, 3] = robot.lower[3] + step * np.arange(len(q))
    chain = frames(robot, q)
    bodies = {b.name: b for b in arm_bodies(robot)}
    forearm = bodies["forearm"]
    fa = chain[:, 3, :3, :3] @ forearm.from_m + chain[:, 3, :3, 3]
    fb = chain[:, 3, :3, :3] @ forearm.to_m + chain[:, 3, :3, 3]
    n, tool = len(q), robot.dof + 1
    nearest = {}
    for body in (bodies["gripper"], *(bodies[f] for f in robot.gripper.finger_links)):
        ends = np.array([body.from_m, body.to_m])
        axis_off = float(np.hypot(ends[:, 0], ends[:, 1]).max())
        low, high = ends[:, 2].min() - body.radius_m, ends[:, 2].max() + body.radius_m
        centre = chain[:, body.frame, :3, :3] @ [0.0, 0.0, (low + high) / 2] + chain[:, body.frame,
                                                                                    :3, 3]
        d = capsule_cylinder(fa, fb, np.full(n, forearm.radius_m), centre,
                             chain[:, body.frame, :3, :3], np.full(n, axis_off + body.radius_m),
                             np.full(n, high - low))
        nearest[body.name] = float(d.min())
    radius, height, depth = LAB_TOTEM
    centre = chain[:, tool, :3, :3] @ [0.0, 0.0, height / 2 - depth] + chain[:, tool, :3, 3]
    nearest["grasped_totem"] = float(capsule_cylinder(
        fa, fb, np.full(n, forearm.radius_m), centre, chain[:, tool, :3, :3],
        np.full(n, radius), np.full(n, height)).min())
    reach = lever_arms(robot, tool, robot.tool_z_m + np.hypot(height, radius) + 0.03)[3]
    slack = reach * step / 2
    print({k: round(v * 1e3, 1) for k, v in nearest.items()}, f"slack {slack * 1e3:.2f} mm")
    assert min(nearest.values()) - slack >= scene.clearance_m
