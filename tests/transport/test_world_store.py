"""The service's world store: atomic persistence, restarts, conflicts, corrupt files."""

from __future__ import annotations

import json
import os

import pytest

from scenes.exceptions import InvalidWorld, WorldConflict
from scenes.world import TotemStatus
from transport.world_store import WorldFileError, WorldStore, default_world_file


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
