"""Fixtures of the collision tests: one checker per session (FCL objects are
built once), and pointing-down configurations found by the project's IK and
confirmed by FK."""

from __future__ import annotations

import numpy as np
import pytest

from collision.checker import CollisionChecker
from planner.ik import solve_ik
from scenes.kinematics import fk
from scenes.model import Robot
from scenes.scene import Scene


@pytest.fixture(scope="session")
def checker(scene: Scene) -> CollisionChecker:
    return CollisionChecker(scene)


def down_config(robot: Robot, position: np.ndarray, yaw_ref: float = 0.0) -> np.ndarray:
    """A within-limits configuration with the tool tip at ``position`` [m],
    pointing straight down (checked by FK, so tests do not trust IK blindly)."""
    q_ref = np.array([yaw_ref, *robot.q_home[1:]])
    q = solve_ik(robot, np.asarray(position, float), q_ref=q_ref)[0].q
    tool = fk(robot, q)
    assert np.allclose(tool[:3, 3], position, atol=1e-9)
    assert np.allclose(tool[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)
    return q


@pytest.fixture(scope="session")
def down():
    return down_config
