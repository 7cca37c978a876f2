"""WorldState: validation, names and the task's transitions."""

from __future__ import annotations

import pytest

from collision.exceptions import InvalidWorld
from collision.world import WorldState
from scenes.exceptions import ArmplanError, InvalidInput
from scenes.scene import Totem

A = Totem((2, 2), 0.015, 0.065)
B = Totem((8, 3), 0.015, 0.065)


def test_names_of_standing_totems():
    assert list(WorldState((A, B)).standing()) == ["totem(2,2)", "totem(8,3)"]
    assert list(WorldState((A, B), grasped=(8, 3)).standing()) == ["totem(2,2)", "grasped_totem"]


def test_pick_carry_place():
    world = WorldState((A, B)).picking([2, 2])
    assert world.grasped == (2, 2)
    carrying = world.carrying()
    assert carrying.totems == (B,) and carrying.attached == A and carrying.grasped is None
    placed = carrying.placed((6, 6))
    assert placed.attached is None
    assert {t.cell for t in placed.totems} == {(8, 3), (6, 6)}
    assert hash(world) == hash(WorldState((A, B), grasped=(2, 2)))


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: WorldState((A, A)), "totems"),
        (lambda: WorldState((A,), grasped=(3, 3)), "grasped"),
        (lambda: WorldState((A,), grasped=(2, 2), attached=B), "grasped"),
        (lambda: WorldState((A,)).carrying(), "grasped"),
        (lambda: WorldState((A,)).placed((3, 3)), "attached"),
        (lambda: WorldState((B,), attached=A).placed((8, 3)), "totems"),
    ],
)
def test_impossible_worlds_are_rejected(make, field):
    with pytest.raises(InvalidWorld) as error:
        make()
    assert error.value.field == field
    assert isinstance(error.value, InvalidInput) and isinstance(error.value, ArmplanError)
    assert error.value.detail()["field"] == field


@pytest.mark.parametrize("cell", [(0, 3), (10, 1), (5, 5)])
def test_cells_checked_against_the_grid(scene, cell):
    with pytest.raises(InvalidWorld):
        WorldState((Totem(cell, 0.015, 0.065),)).validate(scene)
