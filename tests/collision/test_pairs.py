"""The self-collision pair list: what is excluded is provably uninformative,
what is checked can be apart (home, q = 0) or in contact (folded)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from collision.checker import WorldState
from collision.distance import segment_segment
from collision.geometry import TableBox, arm_bodies, pose_bodies
from collision.pairs import (
    carried_excluded_links,
    excluded_self_pairs,
    mounted_on_table,
    self_collision_pairs,
)
from scenes.kinematics import frames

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
