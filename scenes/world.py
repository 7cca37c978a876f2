"""The table as the planner service knows it, task after task.

A :class:`World` holds every totem's id, cell, size and status, and a
revision number that every change raises by one. It starts from the scene
file's totems; after that it changes only by a client's validated edit or by
an execution the driver reports (``transport.world_store`` owns it in the
service, persists it and publishes every change).

A totem's status says how sure the service is of its place:

- ``known``: it stands in its cell;
- ``moving``: an execution that moves it is running (it is planned around
  at the cell it left, and cannot be picked until the driver reports);
- ``unknown``: an execution that moved it was aborted or faulted, so it may
  be anywhere along the way. It is still planned around at its last known
  cell, but a pick of it is refused until a client puts its true place.

Totems stand in grid cells (the product moves totems between cells); the
JSON form names cells ``[i, j]``, the edge's units.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any

from scenes.exceptions import InvalidWorld, TotemNotAvailable, UnknownTotem
from scenes.scene import TOTEM_ID, Cell, Scene, Totem, totem_radius_limit_m

__all__ = ["TotemStatus", "World", "WorldTotem"]


class TotemStatus(enum.StrEnum):
    KNOWN = "known"
    MOVING = "moving"
    UNKNOWN = "unknown"


@dataclass(frozen=True)
class WorldTotem:
    """One totem of the world: an id, a cell, a size [m] and a status."""

    id: str
    cell: Cell
    radius_m: float
    height_m: float
    status: TotemStatus = TotemStatus.KNOWN

    def as_totem(self) -> Totem:
        """The totem as the planner and the checker model it."""
        return Totem(self.cell, self.radius_m, self.height_m, self.id)

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "cell": list(self.cell), "radius_m": self.radius_m,
                "height_m": self.height_m, "status": self.status.value}


@dataclass(frozen=True)
class World:
    """Every totem on the table, at one revision.

    Attributes:
        revision: Raised by one on every change.
        totems: The totems, in a stable order (the scene file's, then the
            order a client put them in).
    """

    revision: int
    totems: tuple[WorldTotem, ...]

    @classmethod
    def from_scene(cls, scene: Scene) -> World:
        """The scene file's totems, all ``known``, at revision 0."""
        return cls(0, tuple(WorldTotem(t.id or f"t{k + 1}", t.cell, t.radius_m, t.height_m)
                            for k, t in enumerate(scene.totems)))

    # --- queries --------------------------------------------------------------

    def totem(self, totem_id: str) -> WorldTotem:
        """The totem named ``totem_id``.

        Raises:
            UnknownTotem: No such totem.
        """
        for totem in self.totems:
            if totem.id == totem_id:
                return totem
        raise UnknownTotem(totem_id, [t.id for t in self.totems])

    def at(self, cell: Cell) -> WorldTotem | None:
        """The totem standing in ``cell``, if any."""
        cell = (int(cell[0]), int(cell[1]))
        return next((t for t in self.totems if t.cell == cell), None)

    def pickable(self, totem: WorldTotem) -> WorldTotem:
        """``totem`` if its place is known.

        Raises:
            TotemNotAvailable: It is ``moving`` or ``unknown``.
        """
        if totem.status is not TotemStatus.KNOWN:
            raise TotemNotAvailable(totem.id, totem.status.value)
        return totem

    def standing(self) -> tuple[Totem, ...]:
        """Every totem as an obstacle (moving and unknown ones at their last
        known cell), for the planner and the checker."""
        return tuple(t.as_totem() for t in self.totems)

    # --- changes (each returns the next revision) --------------------------------

    def with_totems(self, totems: Iterable[WorldTotem]) -> World:
        return World(self.revision + 1, tuple(totems))

    def moved(self, totem_id: str, cell: Cell) -> World:
        """``totem_id`` now stands, known, in ``cell``."""
        self.totem(totem_id)
        return self.with_totems(
            replace(t, cell=(int(cell[0]), int(cell[1])), status=TotemStatus.KNOWN)
            if t.id == totem_id else t for t in self.totems
        )

    def marked(self, totem_ids: Iterable[str], status: TotemStatus) -> World:
        """The named totems get ``status``; the others are unchanged."""
        ids = set(totem_ids)
        for totem_id in ids:
            self.totem(totem_id)
        return self.with_totems(
            replace(t, status=status) if t.id in ids else t for t in self.totems
        )

    # --- validation and JSON ---------------------------------------------------

    def validate(self, scene: Scene) -> World:
        """Check every totem against the scene's grid and against each other.

        Raises:
            InvalidWorld: Naming the totem and the reason.
        """
        ids: set[str] = set()
        cells: dict[Cell, str] = {}
        for k, t in enumerate(self.totems):
            where = f"totems[{k}]"
            if not TOTEM_ID.fullmatch(t.id):
                raise InvalidWorld(f"{where}.id",
                                   f"{t.id!r} is not 1-32 letters, digits, '_' or '-'")
            if t.id in ids:
                raise InvalidWorld(f"{where}.id", f"two totems are named {t.id!r}")
            ids.add(t.id)
            i, j = t.cell
            if not (1 <= i <= scene.rows and 1 <= j <= scene.cols):
                raise InvalidWorld(f"{where}.cell",
                                   f"{list(t.cell)} is outside 1..{scene.rows} x 1..{scene.cols}")
            if t.cell == tuple(scene.robot_cell):
                raise InvalidWorld(f"{where}.cell", f"{list(t.cell)} is the robot's cell")
            if t.cell in cells:
                raise InvalidWorld(f"{where}.cell",
                                   f"{list(t.cell)} already holds totem {cells[t.cell]!r}")
            cells[t.cell] = t.id
            for name, value, top in (("radius_m", t.radius_m, totem_radius_limit_m(scene.pitch_m)),
                                     ("height_m", t.height_m, 1.0)):
                if not (math.isfinite(value) and 0.0 < value <= top):
                    raise InvalidWorld(f"{where}.{name}", f"{value!r} is not in (0, {top}] m")
        return self

    def to_json(self) -> dict[str, Any]:
        return {"revision": self.revision, "totems": [t.to_json() for t in self.totems]}

    @staticmethod
    def totems_from_json(
        items: Any, scene: Scene, default_status: TotemStatus = TotemStatus.KNOWN
    ) -> tuple[WorldTotem, ...]:
        """Totems from their JSON form (a client's put, or the state file).

        Sizes default to the scene's; ids to ``t1``, ``t2``, ... by position.

        Raises:
            InvalidWorld: A malformed entry, named by its index.
        """
        if not isinstance(items, list):
            raise InvalidWorld("totems", "must be a list")
        out = []
        for k, item in enumerate(items):
            where = f"totems[{k}]"
            if not isinstance(item, Mapping):
                raise InvalidWorld(where, "must be an object")
            unknown = set(item) - {"id", "cell", "radius_m", "height_m", "status"}
            if unknown:
                raise InvalidWorld(where, f"unknown keys {sorted(unknown)}")
            cell = item.get("cell")
            if (not isinstance(cell, list) or len(cell) != 2
                    or not all(isinstance(c, int) and not isinstance(c, bool) for c in cell)):
                raise InvalidWorld(f"{where}.cell", "must be [i, j] with integers")
            sizes = []
            for name, default in (("radius_m", scene.totem_radius_m),
                                  ("height_m", scene.totem_height_m)):
                value = item.get(name, default)
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise InvalidWorld(f"{where}.{name}", "must be a number")
                sizes.append(float(value))
            totem_id = item.get("id", f"t{k + 1}")
            if not isinstance(totem_id, str):
                raise InvalidWorld(f"{where}.id", "must be a string")
            try:
                status = TotemStatus(item.get("status", default_status.value))
            except ValueError:
                raise InvalidWorld(f"{where}.status",
                                   f"must be one of {[s.value for s in TotemStatus]}") from None
            out.append(WorldTotem(totem_id, (cell[0], cell[1]), sizes[0], sizes[1], status))
        return tuple(out)
