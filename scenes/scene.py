"""The world as data: the table grid, totems, grasp heights and margins.

Grid cells (i, j) in 1..rows x 1..cols exist only here and at the edges; the
rest of armplan works with positions in the base frame [m].
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from scenes._toml import load_toml
from scenes.exceptions import CellOutOfGrid, InvalidInput
from scenes.model import Robot, load_robot

__all__ = [
    "TOTEM_ID",
    "AllowedContact",
    "Cell",
    "Scene",
    "Totem",
    "load_scene",
    "parse_cell",
    "totem_radius_limit_m",
]

Cell = tuple[int, int]

TOTEM_ID = re.compile(r"[A-Za-z0-9_-]{1,32}")
"""What a totem id may be: short, and safe in a key expression or a file."""


def totem_radius_limit_m(pitch_m: float) -> float:
    """The largest totem radius [m]: totems in neighbouring cells must not overlap."""
    return pitch_m / 2.0


DEFAULT_MAX_TILT_RAD = math.radians(25.0)
"""A tilted grasp's default limit: the fingers still pinch an upright totem
on its sides [rad]."""
MAX_TILT_LIMIT_RAD = math.radians(45.0)
"""The largest tilt a scene may allow [rad]: beyond it the tilted fingers'
pads meet the totem's side at more than 45 degrees."""


@dataclass(frozen=True)
class Totem:
    """A vertical cylinder standing on the table [m], and its name."""

    cell: Cell
    radius_m: float
    height_m: float
    id: str = ""
    """The totem's name in the world (``[[totems]] id``; ``t1``, ``t2``, ... in
    file order when not given)."""
    offset_m: tuple[float, float] = (0.0, 0.0)
    """Where its axis stands from its cell's centre, x and y [m]: within the
    cell (a totem put down by hand, given by x/y); (0, 0) once the arm
    placed it."""
    held_tilt_rad: float = 0.0
    """While the gripper carries it: the tilt of the grasp that holds it
    (:func:`scenes.kinematics.grasp_rotation`), so its axis leans by that
    much in the tool's frame and stays upright in the world. 0 standing."""
    held_depth_m: float = 0.0
    """While the gripper carries it: how far its top stands above the
    fingertips (the tool point), i.e. how far down its side the grasp closed
    [m]; the rest of it hangs below them. 0 standing."""


@dataclass(frozen=True)
class AllowedContact:
    """A (link, object) pair whose contact is expected, not a collision."""

    link: str
    obj: str


@dataclass(frozen=True)
class Scene:
    """A robot on a gridded table with totems, and the task's heights."""

    name: str
    robot: Robot
    rows: int
    cols: int
    pitch_m: float
    robot_cell: Cell
    table_z_m: float
    table_half_size_m: float
    grasp_height_m: float
    """The tool point's (the fingertips') height above the table in a grasp
    [m]: the default totem's height less :attr:`grasp_depth_m`."""
    approach_m: float
    max_raise_m: float
    clearance_m: float
    totem_radius_m: float
    totem_height_m: float
    totems: tuple[Totem, ...]
    allowed_contacts: tuple[AllowedContact, ...] = field(default=())
    straight_m: float = 0.02
    """How much of a descent's end (and a lift's start) is straight and
    vertical when the motion flows into it without stopping above [m]."""
    straight_tolerance_m: float = 0.0005
    """How far the tool tip may stray from the vertical there [m]."""
    max_tilt_rad: float = DEFAULT_MAX_TILT_RAD
    """How far a grasp's approach axis may lean from straight down, in the
    arm's vertical plane, where straight down cannot reach [rad]."""
    grasp_depth_m: float = 0.020
    """How far below the default totem's top the fingertips close [m]."""
    source: str = "<memory>"

    def held_depth_m(self, height_m: float, raise_m: float = 0.0) -> float:
        """How far a totem of ``height_m`` rises above the fingertips of a
        grasp at the scene's grasp height, raised by ``raise_m`` [m]."""
        return height_m - (self.grasp_height_m + raise_m)

    def held(self, totem: Totem) -> Totem:
        """``totem`` as the gripper holds it after an unraised grasp (its
        ``held_depth_m``), unless it already says how."""
        if totem.held_depth_m > 0.0:
            return totem
        return replace(totem, held_depth_m=self.held_depth_m(totem.height_m))

    def grip_problem(self, radius_m: float, height_m: float) -> str:
        """Why the gripper cannot hold a totem of this size at the scene's
        grasp height, raised or not (empty: it can).

        The pads must cover at least ``gripper.min_overlap_m`` of its side
        even in a grasp raised by :attr:`max_raise_m`; the gripper body above
        the pads must clear its top by :attr:`clearance_m`; it must fit
        between the open fingers with that clearance each side, and be wider
        than the closed gap plus the squeeze, or nothing presses on it.
        """
        gripper = self.robot.gripper
        covered = height_m - self.grasp_height_m  # of its side, at the lowest grasp
        need = gripper.min_overlap_m + self.max_raise_m
        if covered < need - 1e-9:
            return (f"is too short: {1e3 * height_m:.1f} mm tall, it leaves the pads "
                    f"{1e3 * covered:.1f} mm of its side at the grasp height "
                    f"({1e3 * self.grasp_height_m:.1f} mm), and they need "
                    f"{1e3 * need:.1f} mm ({1e3 * gripper.min_overlap_m:.0f} mm to hold it, "
                    f"{1e3 * self.max_raise_m:.0f} mm for a raised grasp)")
        room = gripper.pad_length_m - self.clearance_m
        if covered > room + 1e-9:
            return (f"is too tall: {1e3 * height_m:.1f} mm, its top would stand "
                    f"{1e3 * covered:.1f} mm above the fingertips at the grasp height, past "
                    f"the {1e3 * gripper.pad_length_m:.0f} mm pads less the "
                    f"{1e3 * self.clearance_m:.0f} mm clearance: the gripper body would "
                    "meet it")
        width = 2.0 * radius_m
        if width > gripper.open_width_m - 2.0 * self.clearance_m + 1e-9:
            return (f"is too wide: {1e3 * width:.1f} mm, the open fingers are "
                    f"{1e3 * gripper.open_width_m:.0f} mm apart and need "
                    f"{1e3 * self.clearance_m:.0f} mm each side")
        if width <= gripper.closed_width_m + gripper.squeeze_m + 1e-9:
            return (f"is too thin: {1e3 * width:.1f} mm, the fingers close to "
                    f"{1e3 * gripper.closed_width_m:.0f} mm and squeeze "
                    f"{1e3 * gripper.squeeze_m:.0f} mm: nothing would press on it")
        return ""

    @property
    def cells(self) -> list[Cell]:
        """Every cell, row-major: (1, 1), (1, 2), ..."""
        return [(i, j) for i in range(1, self.rows + 1) for j in range(1, self.cols + 1)]

    def check_cell(self, cell: Cell) -> Cell:
        """Return ``cell`` if it is on the grid, else raise CellOutOfGrid."""
        i, j = cell
        if not (1 <= i <= self.rows and 1 <= j <= self.cols):
            raise CellOutOfGrid(cell, self.rows, self.cols)
        return (int(i), int(j))

    def check_table_cell(self, cell: Cell, name: str = "cell") -> Cell:
        """A grid cell that is not the robot's own (the arm's base stands there).

        Raises:
            CellOutOfGrid: Off the grid.
            InvalidInput: The robot's cell.
        """
        cell = self.check_cell(cell)
        if cell == self.robot_cell:
            raise InvalidInput(name, f"{cell} is the robot's cell: the arm's base stands "
                               "there, there is nothing to reach or to put down")
        return cell

    def cell_center(self, cell: Cell) -> np.ndarray:
        """Centre of a cell on the table plane, shape (3,) [m] (base frame)."""
        i, j = self.check_cell(cell)
        return np.array(
            [
                (i - self.robot_cell[0]) * self.pitch_m,
                (j - self.robot_cell[1]) * self.pitch_m,
                self.table_z_m,
            ]
        )

    def grasp_position(self, cell: Cell, raise_m: float = 0.0) -> np.ndarray:
        """Tool-tip position for a pointing-down grasp in ``cell`` [m]."""
        return self.cell_center(cell) + np.array([0.0, 0.0, self.grasp_height_m + raise_m])

    def totem_position(self, totem: Totem) -> np.ndarray:
        """The foot of a totem's axis on the table, shape (3,) [m]."""
        return self.cell_center(totem.cell) + np.array([*totem.offset_m, 0.0])

    def cell_of(self, x_m: float, y_m: float) -> Cell:
        """The cell holding the point (x, y) of the table [m] (a point on a
        border belongs to the cell of larger index).

        Raises:
            CellOutOfGrid: The point is off the grid.
        """
        i = math.floor(x_m / self.pitch_m + 0.5) + self.robot_cell[0]
        j = math.floor(y_m / self.pitch_m + 0.5) + self.robot_cell[1]
        return self.check_cell((i, j))

    def totem_at(self, cell: Cell) -> Totem | None:
        return next((t for t in self.totems if t.cell == cell), None)

    def with_robot(self, robot: Robot) -> Scene:
        """A copy with another robot model (another tool length, say)."""
        return replace(self, robot=robot)

    def with_totems(self, totems: tuple[Totem, ...]) -> Scene:
        """A copy with another set of totems (the scene as a task runs)."""
        return replace(self, totems=totems)

    def new_totem(self, cell: Cell) -> Totem:
        return Totem(self.check_cell(cell), self.totem_radius_m, self.totem_height_m)


def parse_cell(text: str) -> Cell:
    """Parse ``"I,J"`` into a cell (not yet checked against a grid)."""
    parts = text.replace(" ", "").split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        return int(parts[0]), int(parts[1])
    except ValueError:
        raise InvalidInput("cell", f"expected I,J with integers, got {text!r}") from None


def load_scene(path: str | Path) -> Scene:
    """Load and validate a scene file and the robot file it names.

    Raises:
        ConfigError: Naming the file, the key and the reason.
    """
    path = Path(path)
    root = load_toml(path)
    robot_file = root.string("robot")
    robot = load_robot(path.parent / robot_file)
    grid = root.table("grid")
    rows, cols = grid.integer("rows", 1, 99), grid.integer("cols", 1, 99)
    pitch = grid.number("pitch_m", positive=True, hi=1.0)
    robot_cell = grid.int_pair("robot_cell")
    grid.close()
    table = root.table("table")
    table_z = table.number("z_m", -1.0, 1.0)
    half_size = table.number("half_size_m", positive=True, hi=5.0)
    table.close()
    grasp = root.table("grasp")
    depth = grasp.number("depth_m", positive=True, hi=1.0)
    given_height = grasp.optional_number("height_m", positive=True, hi=1.0)  # checked if given
    heights = dict(
        grasp_depth_m=depth,
        approach_m=grasp.number("approach_m", positive=True, hi=1.0),
        max_raise_m=grasp.number("max_raise_m", 0.0, 1.0),
        clearance_m=grasp.number("clearance_m", 0.0, 0.1),
        straight_m=grasp.number("straight_m", 0.0, 1.0, default=0.02),
        straight_tolerance_m=grasp.number("straight_tolerance_m", positive=True, hi=0.01,
                                          default=0.0005),
        max_tilt_rad=grasp.number("max_tilt_rad", 0.0, MAX_TILT_LIMIT_RAD,
                                  default=DEFAULT_MAX_TILT_RAD),
    )
    grasp.close()
    totem_defaults = root.table("totem")
    radius = totem_defaults.number("radius_m", positive=True, hi=totem_radius_limit_m(pitch))
    height = totem_defaults.number("height_m", positive=True, hi=1.0)
    totem_defaults.close()
    heights["grasp_height_m"] = height - depth  # the tool point (the fingertips) that far down
    if given_height is not None and abs(given_height - heights["grasp_height_m"]) > 5e-4:
        raise grasp.error("height_m", f"is {given_height} m, but the fingertips of a grasp "
                          f"depth_m = {depth} m down a {height} m totem stand at "
                          f"{heights['grasp_height_m']:.4f} m: drop height_m (it is derived) "
                          "or make the two agree")
    totems = []
    for index, t in enumerate(root.tables("totems", required=False)):
        cell = t.int_pair("cell")
        totem_id = t.string("id", default=f"t{index + 1}")
        if not TOTEM_ID.fullmatch(totem_id):
            raise t.error("id", f"{totem_id!r} is not 1-32 letters, digits, '_' or '-'")
        if any(other.id == totem_id for other in totems):
            raise t.error("id", f"{totem_id!r} names an earlier totem too")
        totems.append(
            Totem(
                cell,
                t.number("radius_m", positive=True, hi=totem_radius_limit_m(pitch),
                         default=radius),
                t.number("height_m", positive=True, hi=1.0, default=height),
                totem_id,
            )
        )
        t.close()
        if not (1 <= cell[0] <= rows and 1 <= cell[1] <= cols):
            raise t.error("cell", f"{cell} is outside 1..{rows} x 1..{cols}")
        if cell == robot_cell:
            raise t.error("cell", "is the robot's cell")
    occupied = [t.cell for t in totems]
    if len(set(occupied)) != len(occupied):
        raise root.error("totems", f"two totems share a cell: {occupied}")
    link_names = {c.name for c in robot.collision}
    contacts = []
    for t in root.tables("allowed_contacts", required=False):
        contact = AllowedContact(t.string("link"), t.string("object"))
        t.close()
        if contact.link not in link_names:
            raise t.error("link", f"{contact.link!r} is not one of {sorted(link_names)}")
        contacts.append(contact)
    scene = Scene(
        name=root.string("name"),
        robot=robot,
        rows=rows,
        cols=cols,
        pitch_m=pitch,
        robot_cell=robot_cell,
        table_z_m=table_z,
        table_half_size_m=half_size,
        totem_radius_m=radius,
        totem_height_m=height,
        totems=tuple(totems),
        allowed_contacts=tuple(contacts),
        source=str(path),
        **heights,
    )
    root.close()
    if not (1 <= robot_cell[0] <= rows and 1 <= robot_cell[1] <= cols):
        raise root.error("grid.robot_cell", f"{robot_cell} is outside the grid")
    if scene.grasp_height_m < scene.clearance_m:
        raise root.error("grasp.depth_m", f"puts the fingertips {1e3 * scene.grasp_height_m:.1f} "
                         f"mm above the table, closer than the {1e3 * scene.clearance_m:.0f} mm "
                         "clearance")
    problem = scene.grip_problem(radius, height)
    if problem:
        raise root.error("totem", f"the default totem {problem} (grasp.depth_m "
                         f"{scene.grasp_depth_m} m, grasp.max_raise_m {scene.max_raise_m} m)")
    for index, totem in enumerate(scene.totems):
        problem = scene.grip_problem(totem.radius_m, totem.height_m)
        if problem:
            raise root.error(f"totems[{index}]", f"{totem.id!r} {problem}")
    return scene


