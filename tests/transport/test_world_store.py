"""The service's world store: atomic persistence, restarts, conflicts, corrupt files."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import stat
import threading
from pathlib import Path

import pytest

from scenes.exceptions import InvalidWorld, WorldConflict
from scenes.world import TotemStatus
from transport.world_store import MAX_FILE_BYTES, WorldFileError, WorldStore, default_world_file


def test_a_new_store_writes_the_scene_world_and_a_restart_reads_it_back(scene, tmp_path):
    path = tmp_path / "state" / "world.json"
    store = WorldStore(scene, path)
    assert json.loads(path.read_text())["world"]["revision"] == 0
    store.moved("t1", (9, 9))
    store.marked(["t1"], TotemStatus.UNKNOWN)
    again = WorldStore(scene, path).get()
    assert again.revision == 2
    assert (again.totem("t1").cell, again.totem("t1").status) == ((9, 9), TotemStatus.UNKNOWN)
    assert oct(path.parent.stat().st_mode & 0o777) == "0o700"
    assert [p.name for p in path.parent.iterdir()] == ["world.json"]  # no temporary left


def test_a_stale_or_bad_edit_changes_nothing(scene, tmp_path):
    path = tmp_path / "world.json"
    store = WorldStore(scene, path)
    heard = []
    store.listen(heard.append)
    store.put([{"cell": [1, 1], "id": "a"}], expected_revision=0)
    before = path.read_bytes()
    with pytest.raises(WorldConflict) as stale:
        store.put([{"cell": [3, 3]}], expected_revision=0)
    assert stale.value.detail() == {"expected_revision": 0, "revision": 1}
    with pytest.raises(InvalidWorld):
        store.put([{"cell": [3, 3]}, {"cell": [3, 3]}])
    assert path.read_bytes() == before and store.get().revision == 1
    assert [w.revision for w in heard] == [1]


@pytest.mark.parametrize(("text", "words"), [
    ("{not json", "cannot be read as JSON"),
    ('{"version": 2}', "not a version 1 armplan world file"),
    ('{"version": 1, "scene": "other", "world": {}}', "holds scene 'other'"),
    ('{"version": 1, "scene": "lab", "world": {"revision": -1, "totems": []}}', "revision"),
    ('{"version": 1, "scene": "lab", "world": {"revision": 3, "totems": [{"cell": [5, 5]}]}}',
     "the robot's cell"),
])
def test_a_corrupt_file_is_an_error_naming_it_never_an_empty_table(scene, tmp_path, text, words):
    path = tmp_path / "world.json"
    path.write_text(text)
    with pytest.raises(WorldFileError) as bad:
        WorldStore(scene, path)
    assert str(path) in str(bad.value) and words in bad.value.reason
    assert path.read_text() == text  # left for the user to look at


def test_the_default_file_is_in_the_user_state_directory(scene, monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    assert default_world_file(scene) == tmp_path / "armplan" / "mx28_arm-lab.world.json"
    monkeypatch.delenv("XDG_STATE_HOME")
    assert default_world_file(scene).parts[-4:-2] == (".local", "state")
    assert str(default_world_file(scene)).startswith(os.path.expanduser("~"))


# --- the path: a regular file or nothing -----------------------------------------------


def _start_within(scene, path, timeout_s: float = 5.0):
    """``WorldStore(scene, path)`` on a thread: what it raised, or a failure
    if it is still blocked after ``timeout_s`` (then unblocked: a FIFO's
    reader returns once a writer opens and closes it)."""
    outcome: list[BaseException | WorldStore] = []

    def start() -> None:
        try:
            outcome.append(WorldStore(scene, path))
        except BaseException as error:  # handed to the test
            outcome.append(error)

    thread = threading.Thread(target=start, daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        with contextlib.suppress(OSError):
            os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        pytest.fail(f"WorldStore({path}) blocked for {timeout_s} s")
    return outcome[0]


@pytest.mark.timeout(30)
def test_a_fifo_is_refused_at_once_never_read(scene, tmp_path):
    path = tmp_path / "world.json"
    os.mkfifo(path)
    refused = _start_within(scene, path)
    assert isinstance(refused, WorldFileError) and refused.code == "bad_world_file"
    assert "is a FIFO, not a regular file" in refused.reason and str(path) in str(refused)
    assert stat.S_ISFIFO(os.lstat(path).st_mode)  # left as it was


@pytest.mark.timeout(30)
def test_a_fifo_swapped_in_after_the_check_does_not_block_the_read(scene, tmp_path,
                                                                   monkeypatch):
    """The open itself never blocks: the path checks are skipped here, as a
    swap between them and the open would."""
    path = tmp_path / "world.json"
    os.mkfifo(path)
    monkeypatch.setattr("transport.world_store._state_file", lambda p: p)
    refused = _start_within(scene, path)
    assert isinstance(refused, WorldFileError) and "FIFO" in refused.reason


def test_a_directory_and_a_socket_are_refused(scene, tmp_path):
    directory = tmp_path / "world.json"
    directory.mkdir()
    with pytest.raises(WorldFileError) as refused:
        WorldStore(scene, directory)
    assert "is a directory" in refused.value.reason
    sock = tmp_path / "w.sock"
    with socket.socket(socket.AF_UNIX) as server:
        server.bind(str(sock))
        with pytest.raises(WorldFileError) as refused:
            WorldStore(scene, sock)
    assert "is a socket" in refused.value.reason


def test_a_dangling_symlink_is_refused_not_replaced(scene, tmp_path):
    path = tmp_path / "world.json"
    path.symlink_to(tmp_path / "elsewhere" / "world.json")
    with pytest.raises(WorldFileError) as refused:
        WorldStore(scene, path)
    assert "dangling symlink" in refused.value.reason
    assert path.is_symlink() and not (tmp_path / "elsewhere").exists()


def test_a_symlink_to_this_users_file_is_followed_and_kept(scene, tmp_path):
    target = tmp_path / "disk" / "world.json"
    target.parent.mkdir()
    WorldStore(scene, target)  # a world file, written by the store
    path = tmp_path / "world.json"
    path.symlink_to(target)
    store = WorldStore(scene, path)
    store.moved("t1", (9, 9))
    assert path.is_symlink() and os.readlink(path) == str(target)  # still the link
    assert json.loads(target.read_text())["world"]["revision"] == 1
    assert WorldStore(scene, path).get().revision == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["disk", "world.json"]
    assert [p.name for p in target.parent.iterdir()] == ["world.json"]  # no temporary left


@pytest.mark.parametrize("whose", ["target", "link"])
def test_a_symlink_of_or_to_another_user_is_refused(scene, tmp_path, whose):
    other = 65534  # nobody
    path = tmp_path / "world.json"
    target = tmp_path / "theirs.json"
    WorldStore(scene, target)
    path.symlink_to(target)
    if os.geteuid() != 0:
        if whose == "link":
            pytest.skip("only root can give a symlink to another user")
        path.unlink()
        target = Path("/etc/passwd")  # root's regular file
        path.symlink_to(target)
        other = os.stat(target).st_uid
    elif whose == "target":
        os.chown(target, other, -1)
    else:
        os.lchown(path, other, -1)
    with pytest.raises(WorldFileError) as refused:
        WorldStore(scene, path)
    assert f"of user {other}, not this user's" in refused.value.reason
    assert path.is_symlink()


def test_a_symlink_to_a_device_is_refused(scene, tmp_path):
    path = tmp_path / "world.json"
    path.symlink_to("/dev/null")
    with pytest.raises(WorldFileError) as refused:
        WorldStore(scene, path)
    # root owns /dev/null: a foreign file to anyone else
    assert ("a character device" if os.geteuid() == 0 else "of user 0") in refused.value.reason


def test_leftovers_of_killed_writes_are_removed_at_start_and_only_they(scene, tmp_path,
                                                                       caplog):
    path = tmp_path / "world.json"
    WorldStore(scene, path)
    leftover = tmp_path / "world.jsonk3x_9q2z.tmp"
    leftover.write_text('{"half": ')
    kept = ["world.jsonk3x_9q2.tmp", "world.json.tmp", "other.jsonk3x_9q2z.tmp",
            "world.jsonK3X_9Q2Z.tmp", "world.jsonk3x_9q2z.tmp.bak"]
    for name in kept:
        (tmp_path / name).write_text("not ours to remove")
    (tmp_path / "world.jsonabcdefgh.tmp").mkdir()  # the name, but not a file
    (tmp_path / "world.jsonlinklink.tmp").symlink_to(path)
    with caplog.at_level(logging.WARNING, logger="transport.world_store"):
        assert WorldStore(scene, path).get().revision == 0
    assert not leftover.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [*kept, "world.json", "world.jsonabcdefgh.tmp", "world.jsonlinklink.tmp"])
    assert [r.getMessage() for r in caplog.records] == [
        f"removed {leftover}, left by a write of world.json that was killed"]


def test_the_leftover_pattern_is_the_temporary_name_save_uses(scene, tmp_path, monkeypatch):
    """A write killed after its temporary file is made leaves one the next
    start removes (the guard above fires on _save's own names)."""
    path = tmp_path / "world.json"
    store = WorldStore(scene, path)
    made = []
    real_replace = os.replace

    def killed(source, destination):  # the write dies before its rename
        made.append(Path(source))
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        store.moved("t1", (9, 9))
    monkeypatch.setattr(os, "replace", real_replace)
    (temporary,) = made
    assert not temporary.exists()  # the store removes its own temporary on the way out
    temporary.write_text("{")  # as a SIGKILL leaves it
    WorldStore(scene, path)
    assert not temporary.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["world.json"]


@pytest.mark.parametrize(("text", "words"), [
    ('{"version": 1, "scene": "lab", "world": {"revision": 0, "totems": [{"xy_m": '
     '[1e308, 1e308]}]}}', "off the grid"),
    ('{"version": 1, "scene": "lab", "world": {"revision": 0, "totems": [{"cell": [2, 2], '
     '"radius_m": NaN}]}}', "finite"),
    ('{"version": 1, "scene": "lab", "world": {"revision": 0, "totems": [{"cell": [2, 2], '
     '"height_m": 1' + "0" * 400 + '}]}}', "too large for a float"),
    ("[" * 100_000 + "]" * 100_000, "cannot be read as JSON"),
    (" " * (MAX_FILE_BYTES + 1), "is over"),
])
def test_a_hostile_world_file_is_a_world_file_error(scene, tmp_path, text, words):
    path = tmp_path / "world.json"
    path.write_text(text)
    with pytest.raises(WorldFileError) as bad:
        WorldStore(scene, path)
    assert words in bad.value.reason
