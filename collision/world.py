"""The changing part of the world as a task runs: which totems stand where,
which one is being picked, and which one the gripper carries."""

from __future__ import annotations

from dataclasses import dataclass, replace

from collision.exceptions import InvalidWorld
from collision.geometry import GRASPED_TOTEM, totem_name
from scenes.scene import Cell, Scene, Totem

__all__ = ["WorldState"]


@dataclass(frozen=True)
class WorldState:
    """Totems on the table and the totem of the pick-and-place task.

    Attributes:
        totems: Totems standing on the table, including the one being
            picked while it still stands.
        grasped: Cell of the totem being picked while it still stands
            there; that totem is named ``grasped_totem`` (not
            ``totem(i,j)``) so that the scene's allowed contacts (fingers
            with ``grasped_totem``) apply to it.
        attached: The totem carried by the gripper (not in ``totems``),
            also named ``grasped_totem``.
    """

    totems: tuple[Totem, ...] = ()
    grasped: Cell | None = None
    attached: Totem | None = None

    def __post_init__(self) -> None:
        # Cells as tuples of ints, so that states hash and compare by value.
        if self.grasped is not None:
            object.__setattr__(self, "grasped", (int(self.grasped[0]), int(self.grasped[1])))
        object.__setattr__(self, "totems", tuple(self.totems))
        cells = [t.cell for t in self.totems]
        if len(set(cells)) != len(cells):
            raise InvalidWorld("totems", f"two totems share a cell: {cells}")
        if self.grasped is not None and self.attached is not None:
            raise InvalidWorld("grasped", "a totem cannot be picked while another one is carried")
        if self.grasped is not None and self.grasped not in cells:
            raise InvalidWorld("grasped", f"no totem stands in {self.grasped}")

    @classmethod
    def from_scene(cls, scene: Scene) -> WorldState:
        """The scene's totems, nothing picked or carried."""
        return cls(totems=tuple(scene.totems))

    def validate(self, scene: Scene) -> WorldState:
        """Check the cells against the scene's grid.

        Raises:
            InvalidWorld: A totem off the grid or in the robot's cell.
        """
        for totem in self.totems:
            i, j = totem.cell
            if not (1 <= i <= scene.rows and 1 <= j <= scene.cols):
                raise InvalidWorld("totems", f"{totem.cell} is off the grid")
            if tuple(totem.cell) == tuple(scene.robot_cell):
                raise InvalidWorld("totems", f"{totem.cell} is the robot's cell")
        return self

    def standing(self) -> dict[str, Totem]:
        """Standing totems by collision name."""
        return {
            GRASPED_TOTEM if t.cell == self.grasped else totem_name(t.cell): t for t in self.totems
        }

    def picking(self, cell: Cell) -> WorldState:
        """The same totems, the one in ``cell`` being picked."""
        return replace(self, grasped=tuple(cell), attached=None)

    def carrying(self) -> WorldState:
        """The picked totem leaves the table and rides the gripper.

        Raises:
            InvalidWorld: Nothing is being picked.
        """
        if self.grasped is None:
            raise InvalidWorld("grasped", "nothing is being picked")
        picked = next(t for t in self.totems if t.cell == self.grasped)
        rest = tuple(t for t in self.totems if t.cell != self.grasped)
        return WorldState(totems=rest, grasped=None, attached=picked)

    def placed(self, cell: Cell) -> WorldState:
        """The carried totem stands in ``cell`` and is released.

        Raises:
            InvalidWorld: Nothing is carried, or the cell is taken.
        """
        if self.attached is None:
            raise InvalidWorld("attached", "nothing is carried")
        totem = replace(self.attached, cell=tuple(cell))
        return WorldState(totems=(*self.totems, totem), grasped=None, attached=None)
