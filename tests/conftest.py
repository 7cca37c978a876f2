"""Shared fixtures: the lab scene and its robot, loaded once."""

from __future__ import annotations

import pytest

from scenes import DEFAULT_SCENE
from scenes.model import Robot
from scenes.scene import Scene, load_scene


@pytest.fixture(scope="session")
def scene() -> Scene:
    return load_scene(DEFAULT_SCENE)


@pytest.fixture(scope="session")
def robot(scene: Scene) -> Robot:
    return scene.robot
