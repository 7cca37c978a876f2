"""The table as the planner service knows it, task after task.

A :class:`World` holds every totem's id, cell, size and status, and a
revision number that every change raises by one. It starts from the scene
file's totems; after that it changes only by a client's validated edit or by
an execution the driver reports (``transport.world_store`` owns it in the
service, persists it and publishes every change).

A totem's status says how sure the service is of its place:

- ``known``: it stands in its cell;
- ``moving``: an execution that moves it was sent to the driver (the
  world records it, with the execution's id and the totem's
  ``destination``, before the trajectory is sent), and has not been seen
  to end. It cannot be picked until the driver reports.
- ``unknown``: an execution that moved it was aborted or faulted, or its
  end could not be learnt, so it may be anywhere along the way. A pick of
  it is refused until a client puts its true place.

A ``moving`` or ``unknown`` totem is planned around at the cell it left and,
when it has a ``destination``, at that cell too: it may stand in either,
and no plan sets another totem down on it.
- ``held``: it is in the gripper (a client says so, e.g. after a stop left
  it there). It is not on the table: every motion carries it, a pick is
  refused until a place task puts it down. At most one totem is held; its
  ``cell`` is where it was picked, kept for the record.

Totems stand in grid cells (the product moves totems between cells): a
totem put down by hand may stand off its cell's centre, given by its
position ``xy_m`` or by ``cell`` and ``offset_m``; the arm places totems on
cell centres. The JSON form names cells ``[i, j]``, the edge's units.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from scenes.exceptions import CellOutOfGrid, InvalidWorld, TotemNotAvailable, UnknownTotem
from scenes.scene import TOTEM_ID, Cell, Scene, Totem, totem_radius_limit_m

__all__ = ["TotemStatus", "World", "WorldTotem"]


class TotemStatus(enum.StrEnum):
    KNOWN = "known"
    MOVING = "moving"
    UNKNOWN = "unknown"
    HELD = "held"


@dataclass(frozen=True)
class WorldTotem:
    """One totem of the world: an id, a cell (and where in it), a size [m]
    and a status."""

    id: str
    cell: Cell
    radius_m: float
    height_m: float
    status: TotemStatus = TotemStatus.KNOWN
    offset_m: tuple[float, float] = (0.0, 0.0)
    """Its axis from the cell's centre, x and y [m]."""
    destination: Cell | None = None
    """Where the execution that moves it sets it down (``moving`` or
    ``unknown`` only)."""
    execution_id: str | None = None
    """The execution that moves it, as sent to the driver (``moving`` or
    ``unknown`` only)."""

    def as_totem(self) -> Totem:
        """The totem as the planner and the checker model it."""
        return Totem(self.cell, self.radius_m, self.height_m, self.id, self.offset_m)

    def obstacles(self) -> tuple[Totem, ...]:
        """Where it may stand: its cell, and its destination while its
        execution's end is not known."""
        here = self.as_totem()
        if self.destination is None or self.destination == self.cell:
            return (here,)
        return (here, Totem(self.destination, self.radius_m, self.height_m,
                            f"{self.id}@destination"))

    def to_json(self) -> dict[str, Any]:
        body: dict[str, Any] = {"id": self.id, "cell": list(self.cell),
                                "offset_m": list(self.offset_m), "radius_m": self.radius_m,
                                "height_m": self.height_m, "status": self.status.value}
        if self.destination is not None:
            body["destination"] = list(self.destination)
        if self.execution_id is not None:
            body["execution_id"] = self.execution_id
        return body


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
        """The totem standing in ``cell``, if any (a held one stands nowhere;
        one whose execution may have set it down there counts)."""
        cell = (int(cell[0]), int(cell[1]))
        return next((t for t in self.totems if t.status is not TotemStatus.HELD
                     and cell in (t.cell, t.destination)), None)

    def pickable(self, totem: WorldTotem) -> WorldTotem:
        """``totem`` if its place is known.

        Raises:
            TotemNotAvailable: It is ``moving`` or ``unknown``.
        """
        if totem.status is not TotemStatus.KNOWN:
            raise TotemNotAvailable(totem.id, totem.status.value)
        return totem

    def standing(self) -> tuple[Totem, ...]:
        """Every totem on the table as an obstacle (moving and unknown ones at
        their last known cell and at their destination), for the planner and
        the checker."""
        return tuple(o for t in self.totems if t.status is not TotemStatus.HELD
                     for o in t.obstacles())

    def held(self) -> WorldTotem | None:
        """The totem in the gripper, if any."""
        return next((t for t in self.totems if t.status is TotemStatus.HELD), None)

    # --- changes (each returns the next revision) --------------------------------

    def with_totems(self, totems: Iterable[WorldTotem]) -> World:
        return World(self.revision + 1, tuple(totems))

    def moved(self, totem_id: str, cell: Cell) -> World:
        """``totem_id`` now stands, known, on the centre of ``cell``."""
        self.totem(totem_id)
        return self.with_totems(
            replace(t, cell=(int(cell[0]), int(cell[1])), status=TotemStatus.KNOWN,
                    offset_m=(0.0, 0.0), destination=None, execution_id=None)
            if t.id == totem_id else t for t in self.totems
        )

    def moving(self, totem_id: str, destination: Cell, execution_id: str) -> World:
        """``totem_id`` is about to be carried to ``destination`` by
        ``execution_id``."""
        self.totem(totem_id)
        cell = (int(destination[0]), int(destination[1]))
        return self.with_totems(
            replace(t, status=TotemStatus.MOVING, destination=cell, execution_id=execution_id)
            if t.id == totem_id else t for t in self.totems
        )

    def marked(self, totem_ids: Iterable[str], status: TotemStatus) -> World:
        """The named totems get ``status`` (``known`` or ``held``: where it
        is, so its execution's destination goes); the others are unchanged."""
        ids = set(totem_ids)
        for totem_id in ids:
            self.totem(totem_id)
        settled = status in (TotemStatus.KNOWN, TotemStatus.HELD)
        return self.with_totems(
            (replace(t, status=status, destination=None, execution_id=None) if settled
             else replace(t, status=status)) if t.id in ids else t for t in self.totems
        )

    # --- validation and JSON ---------------------------------------------------

    def validate(self, scene: Scene) -> World:
        """Check every totem against the scene's grid and against each other.

        Raises:
            InvalidWorld: Naming the totem and the reason.
        """
        ids: set[str] = set()
        cells: dict[Cell, str] = {}
        held = [t.id for t in self.totems if t.status is TotemStatus.HELD]
        if len(held) > 1:
            raise InvalidWorld("totems", f"the gripper holds one totem, not {held}")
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
            if t.destination is not None and not (
                    1 <= t.destination[0] <= scene.rows and 1 <= t.destination[1] <= scene.cols
                    and t.destination != tuple(scene.robot_cell)):
                raise InvalidWorld(f"{where}.destination",
                                   f"{list(t.destination)} is not a cell of the table")
            if t.status is TotemStatus.HELD:
                pass  # not on the table: its cell is only where it was picked
            elif t.cell in cells:
                raise InvalidWorld(f"{where}.cell",
                                   f"{list(t.cell)} already holds totem {cells[t.cell]!r}")
            else:
                cells[t.cell] = t.id
            for name, value, top in (("radius_m", t.radius_m, totem_radius_limit_m(scene.pitch_m)),
                                     ("height_m", t.height_m, 1.0)):
                if not (_finite(value) and 0.0 < value <= top):
                    raise InvalidWorld(f"{where}.{name}", f"{value!r} is not in (0, {top}] m")
            problem = scene.grip_problem(t.radius_m, t.height_m)
            if problem:
                raise InvalidWorld(where, f"{t.id!r} {problem}: the gripper cannot hold it")
            half = scene.pitch_m / 2.0
            if not all(_finite(v) and -half <= v < half for v in t.offset_m):
                raise InvalidWorld(f"{where}.offset_m", f"{list(t.offset_m)} leaves the cell "
                                   f"(each in [-{half}, {half}) m)")
        table = [(k, t) for k, t in enumerate(self.totems) if t.status is not TotemStatus.HELD]
        for n, (k, a) in enumerate(table):
            for _, b in table[n + 1:]:
                gap = float(np.linalg.norm(scene.totem_position(a.as_totem())
                                           - scene.totem_position(b.as_totem())))
                if gap < a.radius_m + b.radius_m:
                    raise InvalidWorld(f"totems[{k}]", f"{a.id!r} and {b.id!r} overlap: their "
                                       f"axes are {1e3 * gap:.1f} mm apart")
        return self

    def to_json(self) -> dict[str, Any]:
        return {"revision": self.revision, "totems": [t.to_json() for t in self.totems]}

    @staticmethod
    def totems_from_json(
        items: Any, scene: Scene, default_status: TotemStatus = TotemStatus.KNOWN
    ) -> tuple[WorldTotem, ...]:
        """Totems from their JSON form (a client's put, or the state file).

        Sizes default to the scene's; ids to ``t1``, ``t2``, ... by position.
        Every length (``xy_m``, ``offset_m``, ``radius_m``, ``height_m``) is
        made a float here and must be finite (a NaN, an infinity, an integer
        too large for a float is refused), and a point too far to count its
        cell is off the grid, so nothing computed from the totems afterwards
        overflows. Cells stay integers of any size; :meth:`validate` holds
        them to the grid before they are used.

        Raises:
            InvalidWorld: A malformed entry, named by its index and key.
        """
        if not isinstance(items, list):
            raise InvalidWorld("totems", "must be a list")
        out = []
        for k, item in enumerate(items):
            where = f"totems[{k}]"
            if not isinstance(item, Mapping):
                raise InvalidWorld(where, "must be an object")
            unknown = set(item) - {"id", "cell", "offset_m", "xy_m", "radius_m", "height_m",
                                   "status", "destination", "execution_id"}
            if unknown:
                raise InvalidWorld(where, f"unknown keys {sorted(unknown)}")
            cell, offset = _place(item, where, scene)
            sizes = [_number(item.get(name, default), f"{where}.{name}")
                     for name, default in (("radius_m", scene.totem_radius_m),
                                           ("height_m", scene.totem_height_m))]
            totem_id = item.get("id", f"t{k + 1}")
            if not isinstance(totem_id, str):
                raise InvalidWorld(f"{where}.id", "must be a string")
            try:
                status = TotemStatus(item.get("status", default_status.value))
            except ValueError:
                raise InvalidWorld(f"{where}.status",
                                   f"must be one of {[s.value for s in TotemStatus]}") from None
            destination = None
            if "destination" in item:
                destination = _pair(item["destination"], f"{where}.destination", integers=True)
            execution_id = item.get("execution_id")
            if execution_id is not None and not (isinstance(execution_id, str)
                                                 and 0 < len(execution_id) <= 64):
                raise InvalidWorld(f"{where}.execution_id", "must be a string of 1-64")
            if (destination is not None or execution_id is not None) and status not in (
                    TotemStatus.MOVING, TotemStatus.UNKNOWN):
                raise InvalidWorld(where, "destination and execution_id belong to a moving "
                                   "or unknown totem")
            out.append(WorldTotem(totem_id, cell, sizes[0], sizes[1], status, offset,
                                  destination, execution_id))
        return tuple(out)


def _finite(value: Any) -> bool:
    """``value`` is a finite number (a bool is not; an integer too large for
    a float is not)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _number(value: Any, where: str) -> float:
    """``value`` as a finite float.

    Raises:
        InvalidWorld: Naming ``where``: not a number, or not finite.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidWorld(where, "must be a number")
    if not _finite(value):
        raise InvalidWorld(where, f"must be finite, got {_short(value)}")
    return float(value)


def _short(value: Any) -> str:
    """A number for an error message, an integer too large for a float cut short."""
    if isinstance(value, int) and value.bit_length() > 1024:
        return f"an integer too large for a float ({value.bit_length()} bits)"
    return repr(value)


def _pair(value: Any, where: str, integers: bool) -> tuple[Any, Any]:
    kinds = (int,) if integers else (int, float)
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, kinds) and not isinstance(v, bool) for v in value)):
        raise InvalidWorld(where, "must be [i, j] with integers" if integers
                           else "must be [x, y] with numbers [m]")
    if integers:
        return value[0], value[1]
    if not all(_finite(v) for v in value):
        raise InvalidWorld(where, f"must be finite, got [{', '.join(map(_short, value))}]")
    return float(value[0]), float(value[1])


def _place(item: Mapping[str, Any], where: str, scene: Scene) -> tuple[Cell, tuple[float, float]]:
    """A totem's cell and offset from ``cell`` (and ``offset_m``) or ``xy_m``."""
    if "xy_m" in item:
        if "cell" in item or "offset_m" in item:
            raise InvalidWorld(where, "give either xy_m or cell (with offset_m), not both")
        x, y = _pair(item["xy_m"], f"{where}.xy_m", integers=False)
        try:
            cell = scene.cell_of(x, y)
        except (CellOutOfGrid, OverflowError):  # finite, yet too far to count its cells
            raise InvalidWorld(f"{where}.xy_m", f"{[x, y]} is off the grid") from None
        centre = scene.cell_center(cell)
        return cell, (float(x - centre[0]), float(y - centre[1]))
    if "cell" not in item:
        raise InvalidWorld(f"{where}.cell", "missing: give cell [i, j] or xy_m [x, y]")
    cell = _pair(item["cell"], f"{where}.cell", integers=True)
    dx, dy = _pair(item.get("offset_m", [0.0, 0.0]), f"{where}.offset_m", integers=False)
    return (cell[0], cell[1]), (float(dx), float(dy))
