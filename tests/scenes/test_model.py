"""Robot and scene files: loading, derived values, and every kind of bad file."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from scenes import DEFAULT_ROBOT, DEFAULT_SCENE
from scenes.exceptions import CellOutOfGrid, ConfigError, InvalidInput
from scenes.model import load_robot, validate_configuration
from scenes.scene import load_scene, parse_cell


def test_lab_scene_numbers(scene):
    assert scene.rows == scene.cols == 9
    assert scene.pitch_m == pytest.approx(0.04)
    assert np.allclose(scene.cell_center((1, 1)), [-0.16, -0.16, 0.0])
    assert np.allclose(scene.cell_center((9, 5)), [0.16, 0.0, 0.0])
    # 20 mm down a 65 mm totem
    assert np.allclose(scene.grasp_position((2, 2)), [-0.12, -0.12, 0.045])
    assert [t.cell for t in scene.totems] == [(2, 2)]
    assert scene.totems[0].radius_m == pytest.approx(0.015)


def test_robot_calibration(robot):
    assert robot.dof == 5
    assert robot.tool_z_m == pytest.approx(0.089)
    home_ticks = robot.to_ticks(robot.q_home)
    assert home_ticks.tolist() == [2048, 1707, 2389, 1365, 2048]
    assert np.allclose(
        robot.from_ticks(robot.to_ticks(robot.q_home)), robot.q_home, atol=1e-3
    )
    # Effective limits: the intersection of joint and tick limits.
    assert robot.upper[0] == pytest.approx((3767 - 2048) * 2 * math.pi / 4096)
    assert robot.lower[2] == pytest.approx((2048 - 3329) * 2 * math.pi / 4096)
    assert robot.upper[2] == pytest.approx(1.98805)


def _write(tmp_path: Path, text: str, name: str = "robot.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _robot_with(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT_ROBOT.read_text()
    assert old in text
    return _write(tmp_path, text.replace(old, new, 1))


@pytest.mark.parametrize(
    ("old", "new", "key", "reason"),
    [
        ('name = "mx28_arm"', 'name = "mx28_arm"\ncolour = "red"', "colour", "unknown key"),
        ("tool_z_m = 0.089", "", "tool_z_m", "missing"),
        ("tool_z_m = 0.089", "tool_z_m = nan", "tool_z_m", "finite"),
        ("tool_z_m = 0.089", "tool_z_m = inf", "tool_z_m", "finite"),
        ("tool_z_m = 0.089", 'tool_z_m = "long"', "tool_z_m", "number"),
        ("lower_rad = -2.6599", "lower_rad = 2.9", "joints[0].upper_rad", "exceed"),
        (
            "velocity_rad_s = 2.0",
            "velocity_rad_s = -2.0",
            "joints[0].velocity_rad_s",
            "> 0",
        ),
        ("servo_id = 2", "servo_id = 1", "joints", "distinct"),
        ("derating = 0.6", "derating = 1.5", "servo.derating", "1"),
        ("derating = 0.6", "derating = 0", "servo.derating", "> 0"),
        (
            "home_rad = [0.0, 1.0472, -0.5236, 0.5236, 0.0]",
            "home_rad = [0.0, 1.0]",
            "home_rad",
            "list of 5",
        ),
        (
            "home_rad = [0.0, 1.0472, -0.5236, 0.5236, 0.0]",
            "home_rad = [0.0, 1.0472, -0.5236, 0.5236, 3.0]",
            "home_rad",
            "outside",
        ),
        ("tick_sign = 1", "tick_sign = 0", "joints[0].tick_sign", "+1 or -1"),
        ("radius_m = 0.019", "radius_m = 0.0", "collision[0].radius_m", "> 0"),
        # the fingers: a capsule that stops short of the tool point (the
        # fingertips), one shorter than the pad, one thinner than its section
        ("to_m = [-0.026, 0.0, 0.083]", "to_m = [-0.026, 0.0, 0.073]",
         "gripper.finger_links", "the fingertips are the tool point"),
        ("pad_length_m = 0.029", "pad_length_m = 0.040", "gripper.finger_links",
         "of the pad's 40.0 mm"),
        ("pad_width_m = 0.008", "pad_width_m = 0.014", "gripper.finger_links", "thinner"),
        # the gripper body reaching down past the pads' top
        ("to_m = [0.0, 0.0, 0.042]", "to_m = [0.0, 0.0, 0.060]", "collision",
         "past the top of the pads"),
    ],
)
def test_bad_robot_file(tmp_path, old, new, key, reason):
    path = _robot_with(tmp_path, old, new)
    with pytest.raises(ConfigError) as info:
        load_robot(path)
    assert info.value.file == str(path)
    assert info.value.key == key
    assert reason in info.value.reason


def test_not_toml(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_robot(_write(tmp_path, "name = [unclosed"))


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_scene(tmp_path / "nope.toml")


def _scene_with(tmp_path: Path, old: str, new: str) -> Path:
    (tmp_path / "mx28_arm.toml").write_text(DEFAULT_ROBOT.read_text())
    text = DEFAULT_SCENE.read_text()
    assert old in text
    return _write(tmp_path, text.replace(old, new, 1), "scene.toml")


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("cell = [2, 2]", "cell = [0, 2]", "totems[0].cell"),
        ("cell = [2, 2]", "cell = [5, 5]", "totems[0].cell"),
        ("cell = [2, 2]", "cell = [2, 2]\nradius_m = 0.5", "totems[0].radius_m"),
        # wider than half a cell: it would overlap a totem in the next cell
        ("cell = [2, 2]", "cell = [2, 2]\nradius_m = 0.021", "totems[0].radius_m"),
        ("radius_m = 0.015", "radius_m = 0.021", "totem.radius_m"),
        ("cell = [2, 2]", "cell = [2, 2]\n[[totems]]\ncell = [2, 2]", "totems"),
        ("pitch_m = 0.04", "pitch_m = -0.04", "grid.pitch_m"),
        ("rows = 9", "rows = 9.5", "grid.rows"),
        ('link = "finger_left"', 'link = "thumb"', "allowed_contacts[0].link"),
        ("[grasp]", "[grasp]\nspeed = 1", "grasp.speed"),
        ('robot = "mx28_arm.toml"', 'robot = "other.toml"', "<file>"),
        # grasps the pads cannot hold: too little of the totem covered, a
        # totem too tall for the gripper body, a stated height that disagrees
        ("depth_m = 0.020", "depth_m = 0.012", "totem"),
        ("cell = [2, 2]", "cell = [2, 2]\nheight_m = 0.2", "totems[0]"),
        ("depth_m = 0.020", "depth_m = 0.020\nheight_m = 0.065", "grasp.height_m"),
        ("depth_m = 0.020", "depth_m = 0.064", "grasp.depth_m"),
    ],
)
def test_bad_scene_file(tmp_path, old, new, key):
    with pytest.raises(ConfigError) as info:
        load_scene(_scene_with(tmp_path, old, new))
    assert info.value.key == key


def test_scene_loads_from_copy(tmp_path):
    scene = load_scene(_scene_with(tmp_path, "cell = [2, 2]", "cell = [9, 9]"))
    assert [t.cell for t in scene.totems] == [(9, 9)]


@pytest.mark.parametrize("cell", [(0, 1), (1, 0), (10, 5), (5, 10), (-1, -1)])
def test_cell_outside_grid(scene, cell):
    with pytest.raises(CellOutOfGrid) as info:
        scene.cell_center(cell)
    assert info.value.cell == cell
    assert info.value.code == "cell_out_of_grid"


@pytest.mark.parametrize("text", ["1", "1,2,3", "a,b", "1.5,2", ""])
def test_parse_cell_rejects(text):
    with pytest.raises(InvalidInput, match=re.escape(repr(text))):
        parse_cell(text)


@pytest.mark.parametrize(
    "q",
    [
        [0.0] * 4,
        [0.0] * 6,
        [0.0, 0.0, math.nan, 0.0, 0.0],
        [math.inf] + [0.0] * 4,
        "abc",
        [[0.0] * 5],
    ],
)
def test_bad_configuration(robot, q):
    with pytest.raises(InvalidInput):
        validate_configuration(robot, q)
