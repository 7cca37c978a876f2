"""The service's world: one :class:`~scenes.world.World`, changed under a lock,
persisted atomically, and announced to listeners on every new revision.

The state file is JSON (``{"version", "scene", "world"}``), written to a
temporary file in the same directory, flushed to disk and renamed over the
old one, so a crash leaves the old or the new world, never half of one. A
file that cannot be read, is not of this format, or does not fit the
scene's grid stops the service with :class:`WorldFileError` naming the file:
never a silently empty table. With no file yet, the world starts from the
scene's totems and is written at once.

The path is checked when the store starts, and the service refuses to start
on anything but a regular file or nothing: a FIFO, socket or device (whose
read could block or never end), a directory, a dangling symlink (which a
write would silently replace by a regular file), or a symlink of another
user or to another user's file. A symlink of this user to this user's
regular file is accepted and followed, once, at start: a state file kept
elsewhere (another disk, a synced directory) is a normal setup, and the
store then writes beside its target and renames over it, so the link stays
and the write stays atomic. The file is opened without following a link and
without blocking, and must still be a regular file once open, so a swap
after the check cannot make the read block either. A write killed between
its temporary file and the rename leaves that file behind: the store
removes this world file's leftovers when it starts (one world file is one
service's).
"""

from __future__ import annotations

import collections
import json
import logging
import os
import re
import stat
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
CHAINS = 100
"""Executed chains whose records the file keeps (the oldest go first)."""
MAX_FILE_BYTES = 1 << 20
"""Largest world file read [bytes]: one of 80 totems, as written, is 22 kB."""
TEMPORARY_SUFFIX = ".tmp"
_TEMPORARY_NAME = "[a-z0-9_]{8}"
"""What ``tempfile.mkstemp`` puts between the prefix (the world file's name)
and :data:`TEMPORARY_SUFFIX` in :meth:`WorldStore._save`."""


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

    Raises:
        WorldFileError: ``path`` is not a regular file or absent (see the
            module's docstring), cannot be read, or does not hold a world
            of ``scene``.
    """

    def __init__(self, scene: Scene, path: Path | None = None) -> None:
        self.scene, self.path = scene, path
        self._lock = threading.Lock()
        self._listeners: list[Listener] = []
        self._chains: collections.OrderedDict[str, dict[str, Any]] = collections.OrderedDict()
        """The last :data:`CHAINS` executed chains' records, by execution id."""
        self._file = _state_file(path) if path is not None else None
        """Where the world is read and written: ``path``, or its symlink's target."""
        if self._file is not None:
            _remove_leftovers(self._file)
        if self._file is not None and self._file.exists():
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

    def moving(self, totem_id: str, destination: Cell, execution_id: str) -> World:
        """``totem_id`` is about to be carried to ``destination`` by
        ``execution_id``: recorded before the trajectory is sent.

        Raises:
            WorldFileError: It could not be written (nothing changed).
        """
        return self._change(lambda w: w.moving(totem_id, destination, execution_id))

    def marked(self, totem_ids: Iterable[str], status: TotemStatus) -> World:
        ids = list(totem_ids)
        return self._change(lambda w: w.marked(ids, status))

    def chain(self, execution_id: str) -> dict[str, Any] | None:
        """The record of an executed chain (None: not one of the last kept)."""
        with self._lock:
            record = self._chains.get(execution_id)
            return dict(record) if record is not None else None

    def chains(self) -> list[dict[str, Any]]:
        with self._lock:
            return [dict(r) for r in self._chains.values()]

    def record_chain(self, execution_id: str, record: dict[str, Any]) -> None:
        """Keep (and persist, with the world) an executed chain's record.

        Raises:
            WorldFileError: It could not be written (nothing changed).
        """
        with self._lock:
            chains = collections.OrderedDict(self._chains)
            chains[execution_id] = record
            chains.move_to_end(execution_id)
            while len(chains) > CHAINS:
                chains.popitem(last=False)
            self._save(self._world, chains)
            self._chains = chains

    def _change(self, change: Callable[[World], World], expected: int | None = None) -> World:
        with self._lock:
            current = self._world
            if expected is not None and expected != current.revision:
                raise WorldConflict(expected, current.revision)
            new = change(current)  # raises before anything changes
            self._save(new, self._chains)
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
        assert path is not None and self._file is not None  # called only with a file
        try:
            data = json.loads(_read_regular(self._file, path))
        except (OSError, UnicodeDecodeError, ValueError, RecursionError) as error:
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
        chains = data.get("chains", {})
        if not isinstance(chains, dict) or not all(
                isinstance(k, str) and isinstance(v, dict) for k, v in chains.items()):
            raise WorldFileError(path, "chains must map execution ids to records")
        self._chains = collections.OrderedDict(chains)
        log.info("world revision %d from %s", world.revision, path)
        return world

    def _save(self, world: World, chains: dict[str, dict[str, Any]] | None = None) -> None:
        if self.path is None or self._file is None:
            return
        path = self._file
        text = json.dumps({"version": FILE_VERSION, "scene": self.scene.name,
                           "world": world.to_json(), "chains": chains or {}}, indent=1)
        try:
            path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            handle, temporary = tempfile.mkstemp(prefix=path.name, suffix=TEMPORARY_SUFFIX,
                                                 dir=path.parent)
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
            raise WorldFileError(self.path, f"cannot be written: {error}") from None


_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))


def _not_regular(mode: int) -> str:
    """What a file of ``mode`` is, when it is not a regular file."""
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _state_file(path: Path) -> Path:
    """The file a world store at ``path`` reads and writes: ``path`` itself,
    or the target of a symlink of this user's to a regular file of this
    user's; absent or not, never anything but a regular file.

    Raises:
        WorldFileError: Any other kind of file, a dangling symlink, or a
            symlink of or to another user.
    """
    try:
        link = os.lstat(path)
    except FileNotFoundError:
        return path
    except OSError as error:
        raise WorldFileError(path, f"cannot be examined: {error.strerror}") from None
    if not stat.S_ISLNK(link.st_mode):
        if not stat.S_ISREG(link.st_mode):
            raise WorldFileError(path, f"is {_not_regular(link.st_mode)}, not a regular file")
        return path
    me = os.geteuid()
    target = Path(os.path.realpath(path))
    if link.st_uid != me:
        raise WorldFileError(path, f"is a symlink of user {link.st_uid}, not this user's ({me})")
    try:
        info = os.stat(target)
    except FileNotFoundError:
        raise WorldFileError(path, f"is a dangling symlink (to {target}): a write would "
                             "replace the link by a file") from None
    except OSError as error:
        raise WorldFileError(path, f"is a symlink to {target}, which cannot be examined: "
                             f"{error.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise WorldFileError(path, f"is a symlink to {target}, which is "
                             f"{_not_regular(info.st_mode)}, not a regular file")
    if info.st_uid != me:
        raise WorldFileError(path, f"is a symlink to {target}, a file of user {info.st_uid}, "
                             f"not this user's ({me})")
    return target


def _read_regular(file: Path, path: Path) -> str:
    """The text of ``file``, opened without following a link and without
    blocking, read only if it is still a regular file of at most
    :data:`MAX_FILE_BYTES`.

    Raises:
        WorldFileError: Named after ``path``: no longer a regular file, or too large.
        OSError, UnicodeDecodeError: Unreadable.
    """
    flags = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
    handle = os.open(file, flags)
    with os.fdopen(handle, "rb") as stream:
        mode = os.fstat(handle).st_mode
        if not stat.S_ISREG(mode):
            raise WorldFileError(path, f"is {_not_regular(mode)}, not a regular file")
        data = stream.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise WorldFileError(path, f"is over {MAX_FILE_BYTES} bytes: not a world file")
    return data.decode("utf-8")


def _remove_leftovers(file: Path) -> None:
    """Remove the temporary files that writes of ``file`` killed before
    their rename left beside it: the regular files of this user named as
    :meth:`WorldStore._save` names them, nothing else."""
    pattern = re.compile(re.escape(file.name) + _TEMPORARY_NAME + re.escape(TEMPORARY_SUFFIX))
    try:
        names = os.listdir(file.parent)
    except OSError:  # no directory yet: nothing left over
        return
    me = os.geteuid()
    for name in names:
        if not pattern.fullmatch(name):
            continue
        leftover = file.parent / name
        try:
            info = os.lstat(leftover)
            if stat.S_ISREG(info.st_mode) and info.st_uid == me:
                leftover.unlink()
                log.warning("removed %s, left by a write of %s that was killed",
                            leftover, file.name)
        except OSError as error:
            log.warning("could not remove %s: %s", leftover, error.strerror)
