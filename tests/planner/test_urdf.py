"""The generated URDF and SRDF: loadable, and the same kinematics to 1e-12."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from planner.urdf import link_name, to_srdf, to_urdf
from scenes.kinematics import fk, frames


@pytest.fixture(scope="module")
def urdf(robot):
    return to_urdf(robot)


def test_pinocchio_fk_equals_ours(robot, urdf):
    model = pin.buildModelFromXML(urdf)
    data = model.createData()
    assert model.nq == robot.dof
    assert list(model.names)[1:] == robot.joint_names
    tool = model.getFrameId("tool")
    rng = np.random.default_rng(3)
    for q in rng.uniform(robot.lower, robot.upper, size=(200, robot.dof)):
        pin.framesForwardKinematics(model, data, q)
        assert np.abs(data.oMf[tool].homogeneous - fk(robot, q)).max() < 1e-12
        chain = frames(robot, q)
        for k in range(1, robot.dof + 1):
            assert np.abs(data.oMi[k].homogeneous - chain[k]).max() < 1e-12
    assert np.allclose(model.lowerPositionLimit, robot.lower)
    assert np.allclose(model.upperPositionLimit, robot.upper)


def test_collision_geometry_matches_the_capsules(robot, urdf):
    model = pin.buildModelFromXML(urdf)
    geometry = pin.buildGeomFromUrdfString(model, urdf, pin.GeometryType.COLLISION)
    # A cylinder and two spheres per capsule.
    assert geometry.ngeoms == 3 * len(robot.collision)
    data = model.createData()
    geometry_data = pin.GeometryData(geometry)
    q = robot.q_home
    pin.updateGeometryPlacements(model, data, geometry, geometry_data, q)
    chain = frames(robot, q)
    # Pinocchio names collision elements <link>_<n> in document order:
    # per capsule its cylinder, start sphere, end sphere.
    seen: dict[int, int] = {}
    for capsule in robot.collision:
        nth = seen.get(capsule.frame, 0)
        seen[capsule.frame] = nth + 1
        index = geometry.getGeometryId(f"{link_name(robot, capsule.frame)}_{3 * nth + 2}")
        assert index < geometry.ngeoms, capsule.name
        placed = geometry_data.oMg[index].translation
        expected = chain[capsule.frame][:3, :3] @ np.array(capsule.to_m) + chain[
            capsule.frame][:3, 3]
        assert np.allclose(placed, expected, atol=1e-12), capsule.name


def test_yourdfpy_loads_it(robot, urdf, tmp_path):
    yourdfpy = pytest.importorskip("yourdfpy")
    path = tmp_path / "arm.urdf"
    path.write_text(urdf)
    loaded = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=False)
    assert sorted(loaded.actuated_joint_names) == sorted(robot.joint_names)
    q = robot.q_home
    loaded.update_cfg(dict(zip(robot.joint_names, q, strict=True)))
    pose = loaded.get_transform("tool", "base_link")
    assert np.abs(pose - fk(robot, q)).max() < 1e-12


def test_srdf(robot):
    root = ET.fromstring(to_srdf(robot))
    pairs = [(e.get("link1"), e.get("link2")) for e in root.iter("disable_collisions")]
    assert (link_name(robot, 0), link_name(robot, 1)) in pairs
    home = {e.get("name"): float(e.get("value")) for e in root.iter("joint")}
    assert home == dict(zip(robot.joint_names, robot.home_rad, strict=True))


def test_cli_prints_urdf():
    result = subprocess.run([sys.executable, "-m", "transport.cli", "urdf"], capture_output=True,
                            text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    assert ET.fromstring(result.stdout).tag == "robot"
