"""Shared fixtures: the lab scene and its robot, loaded once; the NLP cache
of this test session (every process the tests start inherits it), not the
user's."""

from __future__ import annotations

import os
import tempfile

import pytest

from scenes import DEFAULT_SCENE
from scenes.model import Robot
from scenes.scene import Scene, load_scene

if "ARMPLAN_CACHE_DIR" not in os.environ:  # a session's own, cold at its start
    os.environ["ARMPLAN_CACHE_DIR"] = tempfile.mkdtemp(prefix="armplan-nlp-")


@pytest.fixture(scope="session")
def scene() -> Scene:
    return load_scene(DEFAULT_SCENE)


@pytest.fixture(scope="session")
def robot(scene: Scene) -> Robot:
    return scene.robot
