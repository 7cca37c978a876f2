"""The service's world: one :class:`~scenes.world.World`, changed under a lock,
persisted atomically, and announced to listeners on every new revision.

The state file is JSON (``{"version", "scene", "world"}``), written to a
temporary file in the same directory, flushed to disk and renamed over the
old one, so a crash leaves the old or the new world, never half of one. A
file that cannot be read, is not of this format, or does not fit the
scene's grid stops the service with :class:`WorldFileError` naming the file:
never a silently empty table. With no file yet, the world starts from the
scene's totems and is written at once.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from scenes.exceptions import ArmplanError, InvalidInput, WorldConflict
from scenes.scene import Cell, Scene
from scenes.world import TotemStatus, World

__all__ = ["WorldFileError", "WorldStore", "default_world_file"]

log = logging.getLogger(__name__)

FILE_VERSION = 1


class WorldFileError(ArmplanError):
    """The world's state file cannot be used."""

    code = "bad_world_file"

    def __init__(self, path: Path, reason: str) -> None:
        self.path, self.reason = path, reason
        super().__init__(f"{path}: {reason} (fix it, or delete it to start from the scene file)")

    def detail(self) -> dict[str, Any]:
        return {"file": str(self.path), "reason": self.reason}


def default_world_file(scene: Scene) -> Path:
    """``$XDG_STATE_HOME/armplan/<robot>-<scene>.world.json`` (default state
    home ``~/.local/state``)."""
    home = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(home) / "armplan" / f"{scene.robot.name}-{scene.name}.world.json"


Listener = Callable[[World], None]


class WorldStore:
    """The world, its file, and who hears of its changes.

    Args:
        scene: The grid the world must fit, and its starting totems.
        path: The state file; None keeps the world in memory only.
    """

    def __init__(self, scene: Scene, path: Path | None = None) -> None:
        self.scene, self.path = scene, path
        self._lock = threading.Lock()
        self._listeners: list[Listener] = []
        if path is not None and path.exists():
            self._world = self._load()
        else:
            self._world = World.from_scene(scene).validate(scene)
            self._save(self._world)

    def listen(self, listener: Listener) -> None:
        """Call ``listener(world)`` after every change (on the changing thread)."""
        self._listeners.append(listener)

    def get(self) -> World:
        with self._lock:
            return self._world

    def put(self, totems_json: Any, expected_revision: int | None = None) -> World:
        """Replace every totem with a client's list, validated.

        Raises:
            WorldConflict: ``expected_revision`` is not the current one.
            InvalidWorld: The list is malformed or does not fit the table.
        """
        totems = World.totems_from_json(totems_json, self.scene)
        return self._change(lambda w: w.with_totems(totems).validate(self.scene),
                            expected_revision)

    def moved(self, totem_id: str, cell: Cell) -> World:
        """An executed task left ``totem_id`` in ``cell``."""
        return self._change(lambda w: w.moved(totem_id, cell).validate(self.scene))

    def marked(self, totem_ids: Iterable[str], status: TotemStatus) -> World:
        ids = list(totem_ids)
        return self._change(lambda w: w.marked(ids, status))

    def _change(self, change: Callable[[World], World], expected: int | None = None) -> World:
        with self._lock:
            current = self._world
            if expected is not None and expected != current.revision:
                raise WorldConflict(expected, current.revision)
            new = change(current)  # raises before anything changes
            self._save(new)
            self._world = new
        log.info("world revision %d", new.revision)
        for listener in self._listeners:
            try:
                listener(new)
            except Exception:  # a listener never undoes a change
                log.exception("world listener failed")
        return new

    # --- the file ---------------------------------------------------------------

    def _load(self) -> World:
        path = self.path
        assert path is not None  # called only with a file
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as error:
            raise WorldFileError(path, f"cannot be read as JSON: {error}") from None
        if not isinstance(data, dict) or data.get("version") != FILE_VERSION:
            raise WorldFileError(path, f"not a version {FILE_VERSION} armplan world file")
        if data.get("scene") != self.scene.name:
            raise WorldFileError(
                path, f"holds scene {data.get('scene')!r}, the service runs {self.scene.name!r}"
            )
        body = data.get("world")
        revision = body.get("revision") if isinstance(body, dict) else None
        if isinstance(revision, bool) or not isinstance(revision, int) or revision < 0:
            raise WorldFileError(path, "world.revision must be an integer >= 0")
        try:
            world = World(revision, World.totems_from_json(body.get("totems"), self.scene))
            world.validate(self.scene)
        except InvalidInput as error:
            raise WorldFileError(path, str(error)) from None
        log.info("world revision %d from %s", world.revision, path)
        return world

    def _save(self, world: World) -> None:
        if self.path is None:
            return
        path = self.path
        text = json.dumps({"version": FILE_VERSION, "scene": self.scene.name,
                           "world": world.to_json()}, indent=1)
        try:
            path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            handle, temporary = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
            try:
                with os.fdopen(handle, "w") as stream:
                    stream.write(text)
                    stream.flush()
                    os.fsync(stream.fileno())
                os.replace(temporary, path)
            except BaseException:
                Path(temporary).unlink(missing_ok=True)
                raise
        except OSError as error:
            raise WorldFileError(path, f"cannot be written: {error}") from None
