"""The world model: ids, validation that names the totem, changes by revision."""

from __future__ import annotations

import pytest

from scenes.exceptions import InvalidWorld, TotemNotAvailable, UnknownTotem
from scenes.world import TotemStatus, World, WorldTotem


def test_the_scene_file_seeds_revision_zero_with_ids(scene):
    world = World.from_scene(scene)
    assert world.revision == 0
    assert [(t.id, t.cell, t.status) for t in world.totems] == [("t1", (2, 2),
                                                                  TotemStatus.KNOWN)]
    assert world.totem("t1").radius_m == scene.totem_radius_m


def test_changes_raise_the_revision_and_keep_the_rest(scene):
    world = World.from_scene(scene)
    moving = world.marked(["t1"], TotemStatus.MOVING)
    moved = moving.moved("t1", (9, 9))
    assert (moving.revision, moved.revision) == (1, 2)
    assert moved.totem("t1").cell == (9, 9) and moved.totem("t1").status is TotemStatus.KNOWN
    assert world.totem("t1").cell == (2, 2)  # frozen: the old revision is unchanged
    assert moved.at((9, 9)).id == "t1" and moved.at((2, 2)) is None


def test_a_totem_not_known_cannot_be_picked(scene):
    world = World.from_scene(scene).marked(["t1"], TotemStatus.UNKNOWN)
    with pytest.raises(TotemNotAvailable) as refused:
        world.pickable(world.totem("t1"))
    assert refused.value.detail() == {"totem": "t1", "status": "unknown"}
    with pytest.raises(UnknownTotem):
        world.totem("t9")


@pytest.mark.parametrize(("totems", "field", "words"), [
    ([{"cell": [2, 2]}, {"cell": [2, 2]}], "totems[1].cell", "already holds totem 't1'"),
    ([{"cell": [0, 3]}], "totems[0].cell", "outside 1..9 x 1..9"),
    ([{"cell": [5, 5]}], "totems[0].cell", "the robot's cell"),
    ([{"cell": [1, 1], "radius_m": -0.01}], "totems[0].radius_m", "not in (0, 0.02] m"),
    ([{"cell": [1, 1], "height_m": 0}], "totems[0].height_m", "not in (0, 1.0] m"),
    ([{"cell": [1, 1], "id": "a"}, {"cell": [1, 2], "id": "a"}], "totems[1].id", "two totems"),
    ([{"cell": [1, 1], "id": "a b"}], "totems[0].id", "not 1-32 letters"),
    ([{"cell": [1, 1.5]}], "totems[0].cell", "integers"),
    ([{"cell": [1, 1], "colour": "red"}], "totems[0]", "unknown keys"),
    ([{"cell": [1, 1], "status": "lost"}], "totems[0].status", "must be one of"),
    ([{"radius_m": 0.01}], "totems[0].cell", "give cell [i, j] or xy_m [x, y]"),
    ([{"xy_m": [0.1, 0.1], "cell": [8, 8]}], "totems[0]", "not both"),
    ([{"xy_m": [0.5, 0.0]}], "totems[0].xy_m", "off the grid"),
    ([{"xy_m": [0.1, float("nan")]}], "totems[0].xy_m", "finite"),
    ([{"cell": [1, 1], "offset_m": [0.02, 0.0]}], "totems[0].offset_m", "leaves the cell"),
    ([{"cell": [1, 1], "offset_m": [0.0]}], "totems[0].offset_m", "[x, y]"),
    # 10 mm between lab totems, 12 mm toward each other: they overlap
    ([{"cell": [1, 1], "offset_m": [0.012, 0.0]}, {"cell": [2, 1]}], "totems[0]", "overlap"),
])
def test_bad_totems_are_named_with_the_reason(scene, totems, field, words):
    with pytest.raises(InvalidWorld) as bad:
        World(0, World.totems_from_json(totems, scene)).validate(scene)
    assert bad.value.field == field and words in bad.value.reason


def test_json_round_trip(scene):
    world = World(7, (WorldTotem("a", (1, 1), 0.012, 0.05), WorldTotem("b", (9, 9), 0.015, 0.065,
                                                                      TotemStatus.UNKNOWN),
                      WorldTotem("c", (9, 5), 0.015, 0.065, offset_m=(0.004, -0.0025))))
    data = world.to_json()
    assert World(data["revision"], World.totems_from_json(data["totems"], scene)) == world


def test_a_totem_given_by_its_position_stands_in_the_cell_holding_it(scene):
    centre = scene.cell_center((9, 5))
    (totem,) = World.totems_from_json([{"xy_m": [centre[0] + 0.006, centre[1] - 0.019]}], scene)
    assert totem.cell == (9, 5)
    assert totem.offset_m == pytest.approx((0.006, -0.019), abs=1e-12)
    assert scene.totem_position(totem.as_totem())[:2] == pytest.approx(
        [centre[0] + 0.006, centre[1] - 0.019], abs=1e-12)
    World(1, (totem,)).validate(scene)
    # the arm puts it down on a cell's centre
    placed = World(1, (totem,)).moved(totem.id, (9, 9)).totem(totem.id)
    assert placed.cell == (9, 9) and placed.offset_m == (0.0, 0.0)


def test_a_held_totem_is_not_on_the_table(scene):
    world = World(3, World.totems_from_json([{"id": "h", "cell": [2, 2], "status": "held"},
                                             {"id": "s", "cell": [2, 2]}], scene))
    world.validate(scene)  # the held one's cell is only where it was picked
    assert world.held().id == "h"
    assert [t.id for t in world.standing()] == ["s"]
    assert world.at((2, 2)).id == "s"
    with pytest.raises(TotemNotAvailable) as refused:
        world.pickable(world.held())
    assert refused.value.detail() == {"totem": "h", "status": "held"}
    assert world.moved("h", (9, 9)).held() is None
