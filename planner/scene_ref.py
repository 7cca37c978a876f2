"""A scene as a batch task or a worker names it: its file, the digest of its
files, its totems. A leaf: it imports nothing of the planner, so the batch,
the pools and the forkserver's preloaded planners can all use it."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from scenes.exceptions import InvalidInput
from scenes.scene import Scene, Totem, load_scene

__all__ = ["SceneLike", "SceneRef", "scene_digest", "scene_ref"]

SceneLike = str | Path | Scene


@dataclass(frozen=True)
class SceneRef:
    """A scene as a task names it: its file, the files' digest, its totems."""

    path: str
    digest: str
    totems: tuple[Totem, ...]

    @property
    def key(self) -> tuple[str, str, tuple[Totem, ...]]:
        return (self.path, self.digest, self.totems)


def scene_digest(scene: Scene) -> str:
    """A digest of the scene's file and its robot file (16 hex digits)."""
    sha = hashlib.sha256()
    for source in (scene.source, scene.robot.source):
        sha.update(Path(source).read_bytes())
    return sha.hexdigest()[:16]


def scene_ref(scene: SceneLike) -> tuple[SceneRef, Scene]:
    """The task form of a scene file (or of a loaded scene and its totems).

    A loaded :class:`Scene` is named by its ``source`` file and its totems;
    any other in-memory change is not carried to the workers.
    """
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    if scene.source == "<memory>" or not Path(scene.source).is_file():
        raise InvalidInput("scene", "a batch needs a scene loaded from a file")
    path = str(Path(scene.source).resolve())
    return SceneRef(path, scene_digest(scene), scene.totems), scene
