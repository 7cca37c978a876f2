"""The planner: IK seeds -> IPOPT transfer -> collision check -> timing.

A *motion* is a list of parts. Transfers (free-space moves) are optimized by
:class:`~planner.optimize.TrajectoryOptimizer`; approaches and retreats are
straight vertical tool lines solved in closed form by the IK on the branch
the transfer arrived on (the line fixes the configuration, so there is
nothing left to optimize). Every part's dense geometric path is verified by
the collision checker (:mod:`collision.checker`); a contact the sphere model
missed raises that (body, object) margin and the transfer is solved again, a
bounded number of rounds.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from collision import (
    GRASPED_TOTEM,
    TABLE,
    CheckerOptions,
    CollisionChecker,
    PathCheck,
    PathPoint,
    WorldState,
    grasp_contacts,
)
from planner.exceptions import (
    BeyondJointLimits,
    CollisionNotResolved,
    FingersDoNotFit,
    GoalInCollision,
    NoSolutionFound,
    OutOfReach,
    StartInCollision,
)
from planner.grasp import choose_yaw
from planner.ik import solve_ik, solve_ik_batch
from planner.nlp_cache import NlpCache
from planner.optimize import (
    SEED_AT_KNOTS,
    GoalKind,
    Obstacles,
    OptimizerOptions,
    ProblemShape,
    TrajectoryOptimizer,
    nearest_totems,
    sphere_positions,
    totem_distances,
)
from planner.spheres import arm_spheres, attached_spheres
from planner.timing import (
    GeometricPath,
    Piece,
    PiecewisePolynomial,
    TimingOptions,
    assemble,
    check_limits,
    hold,
    jet,
    quintic_hermite,
    smoothed_optimal,
    toppra_path,
    with_parts,
)
from planner.workspace import (
    CellGrasp,
    CellReach,
    Reach,
    cell_target,
    ik_map,
    tilted_branches,
)
from scenes.exceptions import ArmplanError, InvalidInput
from scenes.kinematics import fk, held_tilt, tool_down_rotation
from scenes.model import Robot, validate_configuration
from scenes.scene import Cell, Scene, Totem
from scenes.trajectory import Segment, Trajectory

__all__ = ["PlanResult", "Planner", "PlannerOptions"]

log = logging.getLogger(__name__)

SHORT_MOVE_RAD = 0.01
"""A joint move no longer than this on every joint is the straight line [rad]."""
TABLE_PLANE = "table plane"
"""The obstacle named when a configuration is below the table's plane."""

ALLOW_SET_DOWN = frozenset({("grasped_totem", "table")})
"""The carried totem stands on the table at the bottom of a place."""
BLEND_KNOTS = 5
"""How many of the transfer's last knots the blend replaces."""
BLEND_POINTS = 10
"""Waypoints of that blend (the path's spline passes through them)."""
CARRY_CLEAR_M = 0.01
"""How far above the tallest standing totem, beyond the clearance, the
carried totem's bottom travels between a lift and a place's descent [m]."""


@dataclass(frozen=True)
class PlannerOptions:
    """Settings of the whole pipeline."""

    optimizer: OptimizerOptions = field(default_factory=OptimizerOptions)
    timing: TimingOptions = field(default_factory=TimingOptions)
    max_seeds: int = 2
    """IK branches tried as seeds per transfer, nearest first: the next one
    only when every earlier one failed."""
    max_rounds: int = 3
    """Re-solves after the checker finds a contact the sphere model missed."""
    check_samples: int = 120
    """Dense samples of each part's spline for the collision check (the checker
    also bounds the motion between samples)."""
    line_samples: int = 11
    """IK points along a straight vertical approach or retreat."""
    margin_step_m: float = 0.003
    """Extra margin added to a pair, beyond its deficit, on each re-solve
    (a pair's margin is first raised to the clearance if it was below)."""
    nlp_cache: bool = True
    """Keep built NLPs on disk and load them in later processes
    (:mod:`planner.nlp_cache`; ``$ARMPLAN_CACHE_DIR`` says where, or off)."""
    model_margin_m: float | None = None
    """The sphere model's starting margin [m]; None: the scene's clearance.
    (A smaller one makes the checker's re-solve loop do the work: tests use it.)"""
    flow: bool = True
    """Stop only where the gripper acts: between two gripper actions the
    parts (transfer, descent; lift, transfer, descent; retreat, return) are
    one path, timed as one piece, straight and vertical over the scene's
    ``straight_m`` at a descent's end and a lift's start (else that flow's
    parts stop above as with False: every part starts and ends at rest)."""
    blend_fraction: float = 0.0
    """Where a flowing transfer's blend joins the descent: this fraction of
    the way from the descent's top down to its straight part. At 0 the
    motions are fastest (home -> cell, 60 cells: 0.942 of stopping above,
    median); below the join the path is the straight line's own curve, as
    straight as stopping above (the tip within 0.0091 mm of the vertical
    over the last 2 cm, no tilt) whatever the fraction. One servo tick
    (0.088 degree) at the shoulder moves the tip 0.3 mm or more."""


NEIGHBOUR_REACH_M = 0.09
"""A standing totem's axis this near a tilted grasp's point [m] may meet its
open fingers (22 mm out), the carried totem or the tilted wrist on the
straight line in (5 cm, leaning up to 45 degrees): the lines are checked
before optimizing only then."""


@dataclass(frozen=True)
class _Part:
    name: str
    path: GeometricPath
    world: WorldState
    allowed: frozenset[tuple[str, str]]
    gripper_after: str | None = None
    grip_width_m: float | None = None  # the object a close grips [m]
    grasp: dict[str, Any] | None = None  # a descent's grasp point, as a plan reports it
    rounds: int = 0  # re-solves after a checker contact
    straight: str | None = None
    """"end": a descent, whose end must stay on its line; "start": a lift or
    retreat, whose start must (see ``PlannerOptions.flow``)."""
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """The straight line's direction away from the grasp: up, or back along
    a tilted grasp's approach axis."""
    verified: PathCheck | None = None
    """The checker's verdict on this very path, world and allowed set, when
    the part was checked already (a transfer): not checked again."""


@dataclass(frozen=True)
class PlanResult:
    """A planned motion and how it was found."""

    trajectory: Trajectory
    branches: list[list[float]]
    waypoints: tuple[np.ndarray, ...]
    """Each moving part's own geometric path (its spline's knots), in the
    order of ``trajectory.segments``' motions, each shape (n, dof) [rad]. A
    part that flows into the next is timed on the joined path through them,
    blended at the junction (:meth:`Planner._flowing`)."""
    rounds: int
    timing_ms: dict[str, float]
    min_clearance_m: float
    limits: dict[str, float]
    grasps: tuple[dict[str, Any], ...] = ()
    """Each descent's grasp point: ``cell``, the tool tip's ``height_m``
    above the table, ``raise_m`` above the scene's grasp height (a yellow
    cell's, else 0) and the approach axis's ``tilt_rad`` from straight down
    (a tilted cell's, or the task's, else 0)."""


class _Clock:
    def __init__(self) -> None:
        self.ms: dict[str, float] = {"ik": 0.0, "optimize": 0.0, "check": 0.0,
                                     "parameterize": 0.0}

    def add(self, stage: str, started: float) -> None:
        self.ms[stage] += 1e3 * (time.perf_counter() - started)


class Planner:
    """Plans collision-free, time-optimal motions in a scene.

    Args:
        scene: The scene (robot, table, totems, margins).
        options: Pipeline settings.
    """

    def __init__(self, scene: Scene, options: PlannerOptions | None = None) -> None:
        self.scene = scene
        self.robot = scene.robot
        self.options = options or PlannerOptions()
        self.optimizer = TrajectoryOptimizer(
            self.robot, scene.table_z_m, self.options.optimizer,
            fold_clearance_m=scene.clearance_m,
            cache=NlpCache.default() if self.options.nlp_cache else None)
        self.checker = CollisionChecker(scene, CheckerOptions())
        self._reach = {c.cell: c for c in ik_map(scene)}
        self.allow_grasp = grasp_contacts(self.robot)
        """Contacts expected while the fingers close around (or leave) the totem."""
        self._mounted, self._mounted_partners = _mounted_obstacles(scene, self.checker)

    @property
    def reach(self) -> dict[Cell, CellReach]:
        """The scene's IK map, by cell (computed once, at construction)."""
        return self._reach

    def grasp_point(self, cell: Cell, offset_m: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """The cell's grasp point [m], raised for a yellow cell as the map says,
        moved by ``offset_m`` (x, y) for a totem standing off the centre.

        Raises:
            CellOutOfGrid, InvalidInput (the robot's cell), OutOfReach,
            BeyondJointLimits: The cell is red (the message says why).
        """
        return self._grasp(cell, offset_m).position_m

    def _grasp(self, cell: Cell, offset_m: tuple[float, float],
               tilt_rad: float | None = None, roll_flipped: bool = False) -> CellGrasp:
        """How the tool meets ``cell`` (moved by ``offset_m``): as the IK map
        says, or at the grasp height tilted by ``tilt_rad`` (a task's tilt),
        at the roll twin if ``roll_flipped``.

        Raises:
            As :func:`planner.workspace.cell_target` (a red cell).
        """
        grasp = cell_target(self.scene, self._reach, cell)
        if tilt_rad is not None and (tilt_rad, roll_flipped) != (grasp.tilt_rad, False):
            grasp = CellGrasp(self.scene.grasp_position(cell), 0.0, tilt_rad, roll_flipped)
        return replace(grasp, position_m=grasp.position_m + np.array([*offset_m, 0.0]))

    def task_grasps(self, pick: Cell, place: Cell) -> tuple[CellGrasp, CellGrasp]:
        """How a pick-and-place from ``pick`` to ``place`` grasps at each end
        (both straight down, or both at the task's tilt, :meth:`_task_tilt`).

        Raises:
            As :meth:`pick_and_place` for red cells and ends no tilt joins.
        """
        tilt = self._task_tilt(pick, place)
        return self._grasp(pick, (0.0, 0.0), tilt), self._grasp(place, (0.0, 0.0), tilt)

    def _task_tilt(self, pick: Cell, place: Cell) -> float | None:
        """The tilt of a pick-and-place's grasp: None where both cells are
        reached pointing down (each at its own raise). A tilted grasp holds
        the totem upright only at its own tilt, so a task with a tilted cell
        grasps and sets down at one tilt: the smallest that reaches both.

        Raises:
            NoSolutionFound: No tilt within the scene's limit reaches both.
        """
        ends = [self._reach[pick], self._reach[place]]
        if all(r.status in (Reach.GREEN, Reach.YELLOW) for r in ends):
            return None
        limit = self.scene.max_tilt_rad
        # The ends' own smallest tilts first, then a 0.25° grid, by size.
        tilts = np.array(sorted([*(r.tilt_rad for r in ends if r.tilt_rad is not None),
                                 *np.arange(-limit, limit + 1e-12, math.radians(0.25))],
                                key=abs))
        positions = np.array([self.scene.grasp_position(c) for c in (pick, place)])
        counts = tilted_branches(self.scene, np.tile(positions, (len(tilts), 1)),
                                 np.repeat(tilts, 2)).reshape(len(tilts), 2)
        both = np.flatnonzero(np.all(counts > 0, axis=1))
        if both.size:
            return float(tilts[both[0]])
        raise NoSolutionFound(
            f"no grasp tilt within {math.degrees(limit):.0f}° reaches both pick {pick} and "
            f"place {place}: a totem held by a tilted grasp stands upright only at the tilt "
            "it was grasped at; move it through a cell both reach", 0)

    def load_nlps(self, carrying: bool = True, solvers: bool = True) -> None:
        """Build (or load) the NLPs a pick-and-place in this scene needs (with
        ``carrying`` False: the moves that carry nothing), once: their size
        does not depend on how many totems stand on the table. With
        ``solvers`` False only what the seed's certificate evaluates is
        loaded from the cache; a solver when IPOPT first has to run."""
        shapes = [ProblemShape(False, GoalKind.DOWN), ProblemShape(False, GoalKind.JOINTS)]
        sizes = {(t.radius_m, t.height_m) for t in self.scene.totems} or {
            (self.scene.totem_radius_m, self.scene.totem_height_m)}
        if carrying:
            shapes += [ProblemShape(True, goal, r, h, self.scene.held_depth_m(h))
                       for r, h in sorted(sizes)
                       for goal in (GoalKind.DOWN, GoalKind.JOINTS)]  # JOINTS: a pinned roll
        for shape in shapes:
            if solvers:
                self.optimizer.load_solver(shape)
            else:
                self.optimizer.bodies(shape)

    def warm_up(self) -> None:
        """Load the NLPs (:meth:`load_nlps`), then plan one motion, so the
        first request is as fast as the rest."""
        self.load_nlps()
        # One small plan on an empty table: the first one otherwise pays for
        # the libraries and caches it uses first (measured 0.7 s over Zenoh).
        cell = next((c for c, r in sorted(self._reach.items()) if r.status is Reach.GREEN), None)
        if cell is not None:
            try:
                self.plan_to_cell(self.robot.q_home, cell, WorldState())
            except ArmplanError as error:  # the real requests will say what is wrong
                log.warning("warm-up plan to %s failed: %s", cell, error)

    # --- public motions ---------------------------------------------------

    def plan_to_joints(
        self, q_start: np.ndarray, q_goal: np.ndarray, world: WorldState | None = None
    ) -> PlanResult:
        """A collision-free motion from ``q_start`` to the joint goal ``q_goal``."""
        world = world or self._world()
        q_start = self._start(q_start, world)
        q_goal = self._joint_goal(q_goal, world)
        clock = _Clock()
        part = self._transfer("transfer", q_start, [q_goal], None, world, clock)
        return self._finish([part], clock)

    def plan_to_cell(
        self, q_start: np.ndarray, cell: Cell, world: WorldState | None = None
    ) -> PlanResult:
        """Move above ``cell``, then straight down to its grasp point."""
        world = world or self._world()
        q_start = self._start(q_start, world)
        cell = self.scene.check_cell(cell)
        clock = _Clock()
        standing = any(t.cell == cell for t in world.totems)
        grasped = world.grasped if world.grasped is not None else (
            cell if standing and world.attached is None else None
        )
        world_here = WorldState(world.totems, grasped, world.attached)
        there = next((t for t in world.totems if t.cell == cell), None)
        offset = there.offset_m if there is not None else (0.0, 0.0)
        return self._finish(list(self._visit(q_start, cell, world_here, clock,
                                             offset_m=offset)), clock)

    def pick_and_place(
        self,
        q_start: np.ndarray,
        pick: Cell,
        place: Cell,
        q_end: np.ndarray | None = None,
        totems: tuple[Totem, ...] | None = None,
    ) -> PlanResult:
        """Pick the totem in ``pick``, place it in ``place``, return to ``q_end``.

        open -> start -> above pick -> down -> close -> up -> above place ->
        down -> open -> up -> q_end (default home). The gripper opens at the
        start, whatever it was left at: a closed one would come down onto
        the totem, and the descent allows the fingers to touch it. The
        carried totem travels with the gripper and then stands in its new
        cell. ``totems`` is the table as it stands now (default: the scene
        file's).
        """
        scene = self.scene
        totems = scene.totems if totems is None else tuple(totems)
        pick = scene.check_cell(pick)
        totem = next((t for t in totems if t.cell == pick), None)
        if totem is None:
            raise InvalidInput("pick", f"no totem stands in cell {pick}")
        place = self._check_place(place, totems)  # the picked totem's own cell is occupied, too
        others = tuple(t for t in totems if t.cell != pick)
        q_start = self._start(q_start, WorldState(totems, pick, None))
        clock = _Clock()
        before = WorldState(totems, pick, None)
        for name, cell in (("pick", pick), ("place", place)):
            try:
                cell_target(scene, self._reach, cell)  # a red cell: its typed reason
            except ArmplanError as error:
                raise error.within(f"{name} {cell}") from None
        try:
            tilt = self._task_tilt(pick, place)
        except ArmplanError as error:
            raise error.within(f"pick {pick} to place {place}") from None
        try:
            to_pick, down_pick = self._visit(q_start, pick, before, clock,
                                             offset_m=totem.offset_m, tilt_rad=tilt)
        except ArmplanError as error:
            raise error.within(f"pick {pick}") from None
        # The totem stands upright when the fingers close: it is held at the
        # tilt of the tool's rotation there (the sign says which roll).
        grasped = fk(self.robot, down_pick.path.waypoints[-1])[:3, :3]
        assert down_pick.grasp is not None
        held = replace(totem, held_tilt_rad=held_tilt(grasped) if tilt else 0.0,
                       held_depth_m=self.scene.held_depth_m(totem.height_m,
                                                            down_pick.grasp["raise_m"]))
        carrying = WorldState(others, None, held)
        # The gripper opens at the start, at rest (the driver acts on it only
        # at rest), so the approach flows into the descent.
        opening = _Part("open", GeometricPath(q_start[None, :]), before, frozenset(),
                        gripper_after="open")
        lift, axis = self._lift(down_pick, carrying, clock)
        up_pick = _Part("lift", lift, carrying, ALLOW_SET_DOWN, straight="start", axis=axis)
        down_pick = replace(down_pick, gripper_after="close", grip_width_m=2.0 * totem.radius_m)
        parts = self._put_down(up_pick.path.waypoints[-1], held, place, others, q_end, clock)
        return self._finish([opening, to_pick, down_pick, up_pick, *parts], clock)

    def place(
        self,
        q_start: np.ndarray,
        held: Totem,
        place: Cell,
        q_end: np.ndarray | None = None,
        totems: tuple[Totem, ...] | None = None,
    ) -> PlanResult:
        """Put down the totem the gripper holds in ``place``, return to ``q_end``.

        start (carrying ``held``) -> above place -> down -> open -> up ->
        q_end (default home). ``totems`` are the ones standing on the table
        (default: the scene file's).
        """
        totems = self.scene.totems if totems is None else tuple(totems)
        place = self._check_place(place, totems)
        held = self.scene.held(held)
        q_start = self._start(q_start, WorldState(totems, None, held))
        clock = _Clock()
        return self._finish(self._put_down(q_start, held, place, totems, q_end, clock), clock)

    def _set_down(self, q_from: np.ndarray, totem: Totem, place: Cell, carrying: WorldState,
                  clock: _Clock) -> tuple[_Part, _Part]:
        """The transfer above ``place`` and the descent that sets ``totem``
        down there upright: from the carrying height, else from the usual
        approach. Held by a tilted grasp, it stands upright only at that tilt
        in the tool's frame: the grasp leaning by it at the plain roll, or by
        its negative at the roll twin, the one nearer the cell's own first."""
        held = totem.held_tilt_rad
        own = self._reach[place].tilt_rad or 0.0
        ways: list[tuple[float | None, bool | None]] = [(None, None)] if held == 0.0 else \
            sorted([(held, False), (-held, True)], key=lambda way: abs(way[0] - own))
        failure: ArmplanError | None = None
        for tilt, flipped in ways:
            for carry in (True, False):
                try:
                    approach = self._carry_height_m(place, carrying, tilt) if carry else None
                    return self._visit(q_from, place, carrying, clock, approach,
                                       tilt_rad=tilt, roll_flipped=flipped)
                except (NoSolutionFound, OutOfReach, BeyondJointLimits, FingersDoNotFit,
                        CollisionNotResolved) as error:
                    failure = failure or error  # too high there: the usual approach
        assert failure is not None
        raise failure

    def _check_place(self, place: Cell, totems: tuple[Totem, ...]) -> Cell:
        place = self.scene.check_table_cell(place, "place")
        if any(t.cell == place for t in totems):
            raise InvalidInput("place", f"cell {place} is already occupied")
        return place

    def _put_down(
        self, q_from: np.ndarray, totem: Totem, place: Cell, others: tuple[Totem, ...],
        q_end: np.ndarray | None, clock: _Clock,
    ) -> list[_Part]:
        """Carrying ``totem`` from ``q_from``: to above ``place``, down, open,
        up, and back to ``q_end`` (default home). ``place`` is checked
        (:meth:`_check_place`)."""
        q_end = self.robot.q_home if q_end is None else q_end
        carrying = WorldState(others, None, totem)
        after = WorldState((*others, replace(totem, cell=place, offset_m=(0.0, 0.0),
                                             held_tilt_rad=0.0, held_depth_m=0.0)), place, None)
        try:
            to_place, down_place = self._set_down(q_from, totem, place, carrying, clock)
        except ArmplanError as error:
            raise error.within(f"place {place}") from None
        down_place = replace(down_place, gripper_after="open")
        up_place = _Part("retreat", _reverse(down_place.path), after, self.allow_grasp,
                         straight="start", axis=down_place.axis)
        home = self._transfer(
            "return", up_place.path.waypoints[-1], [self._joint_goal(q_end, after)], None,
            after, clock,
        )
        return [to_place, down_place, up_place, home]

    # --- building blocks -----------------------------------------------------

    def _world(self) -> WorldState:
        return WorldState(self.scene.totems, None, None)

    def _start(self, q: np.ndarray, world: WorldState) -> np.ndarray:
        return self._free_configuration(q, world, "start", StartInCollision)

    def _joint_goal(self, q: np.ndarray, world: WorldState) -> np.ndarray:
        return self._free_configuration(q, world, "goal", GoalInCollision)

    def _free_configuration(
        self,
        q: np.ndarray,
        world: WorldState,
        name: str,
        error: type[StartInCollision] | type[GoalInCollision],
    ) -> np.ndarray:
        """A well-formed configuration within the limits and clear of the world."""
        q = validate_configuration(self.robot, q, name)
        self._check_in_limits(q, name)
        clearance = self.checker.clearance(q, world)
        if clearance.distance_m < self.scene.clearance_m:
            raise error(clearance.link, clearance.obj, clearance.distance_m)
        self._check_above_table_plane(q, world, error)
        return q

    def _check_above_table_plane(
        self, q: np.ndarray, world: WorldState,
        error: type[StartInCollision] | type[GoalInCollision],
    ) -> None:
        """Beyond the table's edge the checker's table ends, but the NLP keeps
        every body above the table's plane (a bench, say): a configuration
        below it is refused here, naming the body, not failed by the solver."""
        spheres = [s for s in arm_spheres(self.robot) if s.frame != 0]  # not the base plate's
        if world.attached is not None:
            spheres += attached_spheres(self.robot, world.attached.radius_m,
                                        world.attached.height_m, world.attached.held_tilt_rad,
                                        world.attached.held_depth_m)
        heights = sphere_positions(self.robot, q[None], spheres)[0, :, 2]
        low = {s.body: math.inf for s in spheres}
        for s, z in zip(spheres, heights, strict=True):
            low[s.body] = min(low[s.body], float(z) - s.radius_m - self.scene.table_z_m)
        body = min(low, key=low.get)  # type: ignore[arg-type]
        if low[body] < self.scene.clearance_m:
            raise error(body, TABLE_PLANE, low[body])

    def _check_in_limits(self, q: np.ndarray, name: str) -> None:
        robot = self.robot
        bad = np.nonzero((q < robot.lower - 1e-9) | (q > robot.upper + 1e-9))[0]
        if bad.size:
            j = int(bad[0])
            raise BeyondJointLimits(robot.joint_names[j], q[j], robot.lower[j], robot.upper[j])

    def _carry_height_m(self, cell: Cell, carrying: WorldState,
                        tilt_rad: float | None = None) -> float:
        """How far above ``cell``'s grasp point a carrying approach starts [m]:
        high enough for the carried totem's bottom to pass CARRY_CLEAR_M plus
        the clearance above every standing totem's top, so the transfer never
        moves it sideways among its neighbours (the straight, exactly checked
        descent does that part), and never lower than the scene's approach.
        The bottom is the NLP's: its covering spheres reach below the totem's
        flat bottom (by 10 mm for the lab totem), and a goal whose model
        touches a neighbour is infeasible however clear the real totem is."""
        scene, carried = self.scene, carrying.attached
        assert carried is not None
        below_tip_m = max(s.centre_m[2] + s.radius_m for s in attached_spheres(
            self.robot, carried.radius_m, carried.height_m,
            depth_m=carried.held_depth_m))  # the tool's z points down
        bottom_m = self._grasp(cell, (0.0, 0.0), tilt_rad).position_m[2] - below_tip_m \
            - scene.table_z_m
        tallest_m = max((t.height_m for t in carrying.totems), default=0.0)
        return max(scene.approach_m,
                   tallest_m + scene.clearance_m + CARRY_CLEAR_M - bottom_m)

    def _lift(self, down: _Part, carrying: WorldState, clock: _Clock
              ) -> tuple[GeometricPath, tuple[float, float, float]]:
        """Straight up from ``down``'s grasp to the carrying height, the tool
        keeping its rotation (or, where that is out of reach, back up the
        descent), and that line's direction."""
        assert down.grasp is not None
        cell = (down.grasp["cell"][0], down.grasp["cell"][1])
        q_grasp = down.path.waypoints[-1]
        pose = fk(self.robot, q_grasp)
        grasp = pose[:3, 3]
        top = grasp + np.array([0.0, 0.0, self._carry_height_m(cell, carrying)])
        rotation = pose[:3, :3] if down.grasp["tilt_rad"] else None
        started = time.perf_counter()
        try:
            return (GeometricPath(self._straight_line(q_grasp, grasp, top, rotation)),
                    (0.0, 0.0, 1.0))
        except NoSolutionFound:
            return _reverse(down.path), down.axis
        finally:
            clock.add("ik", started)

    def _visit(
        self, q_start: np.ndarray, cell: Cell, world: WorldState, clock: _Clock,
        approach_m: float | None = None, offset_m: tuple[float, float] = (0.0, 0.0),
        tilt_rad: float | None = None, roll_flipped: bool | None = None,
    ) -> tuple[_Part, _Part]:
        """Transfer to above ``cell`` and the straight descent to its grasp
        (moved by ``offset_m`` for a totem off the centre), from ``approach_m``
        (default the scene's) back along the approach axis: straight down, or
        tilted as the IK map says or by ``tilt_rad`` (:meth:`_grasp`), at
        either roll, or at the one ``roll_flipped`` says (a held totem's)."""
        scene = self.scene
        started = time.perf_counter()
        target = self._grasp(cell, offset_m, tilt_rad, bool(roll_flipped))
        grasp, rotation = target.position_m, target.rotation()
        # Raises OutOfReach / BeyondJointLimits naming the cause (a totem off
        # its cell's centre, a task's tilt).
        solve_ik(self.robot, grasp, rotation, q_ref=q_start, roll_symmetric=roll_flipped is None)
        allowed = self.allow_grasp if world.grasped == cell else frozenset()
        if world.attached is not None:
            allowed = ALLOW_SET_DOWN
        approach = scene.approach_m if approach_m is None else approach_m
        if rotation is None:
            axis = np.array([0.0, 0.0, 1.0])
            above = grasp + approach * axis
            seeds = self._descending([b.q for b in solve_ik(self.robot, above, q_ref=q_start)],
                                     above, grasp)
            if not seeds:
                raise NoSolutionFound(
                    f"no IK branch goes straight down into {cell} within the joint limits", 0)
        else:
            clock.add("ik", started)  # the approach's own checks are "check"
            seeds, above, axis = self._tilted_approach(
                cell, grasp, rotation, approach, q_start, world, allowed,
                roll_symmetric=roll_flipped is None, clock=clock)
            started = time.perf_counter()
        neighbours = {name: self._xyrh(t) for name, t in world.standing().items()
                      if name != GRASPED_TOTEM}
        choice = choose_yaw(self.robot, cell, grasp, neighbours, scene.table_z_m,
                            scene.clearance_m, _yaw(self.robot, seeds[0])) \
            if rotation is None else None  # a tilted grasp's roll is fixed
        if choice is not None and choice.yaw_rad is not None:  # the fingers fit at some rolls
            rotations = tool_down_rotation(np.array([choice.yaw_rad, choice.yaw_rad + math.pi]))
            batch = solve_ik_batch(self.robot, np.tile(above, (2, 1)), rotations,
                                   q_ref=q_start, roll_symmetric=False)
            pinned = self._descending(list(batch.q[batch.within_limits]), above, grasp)
            seeds = sorted(pinned, key=lambda q: float(np.linalg.norm(q - q_start)))
            if not seeds:
                raise NoSolutionFound(f"no IK branch at the wrist roll whose open fingers fit "
                                      f"goes straight down into {cell} within the joint limits", 0)
        clock.add("ik", started)
        free_roll = choice is not None and choice.yaw_rad is None
        transfer = self._transfer("to " + _cell_name(cell), q_start, seeds,
                                  above if free_roll else None, world, clock)
        q_above = transfer.path.waypoints[-1]
        started = time.perf_counter()
        line = self._straight_line(q_above, above, grasp, rotation)
        clock.add("ik", started)
        report = {"cell": list(cell), "height_m": float(grasp[2] - scene.table_z_m),
                  "raise_m": target.raise_m, "tilt_rad": target.tilt_rad}
        descent = _Part("down to " + _cell_name(cell), GeometricPath(line), world, allowed,
                        grasp=report, straight="end", axis=tuple(float(v) for v in axis))
        return transfer, descent

    def _tilted_approach(
        self, cell: Cell, grasp: np.ndarray, rotation: np.ndarray, approach_m: float,
        q_start: np.ndarray, world: WorldState, allowed: frozenset[tuple[str, str]],
        roll_symmetric: bool, clock: _Clock,
    ) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        """The IK branches above a tilted grasp whose straight line in stays
        within the limits and clear of the world, that start, and the line's
        direction away from the grasp.

        The line runs back along the approach axis (the fingers come in as
        they close) or straight up at the same rotation: a carried totem
        goes down among its neighbours straight first, open fingers along
        the axis first; the other where the first is out of reach or hits.
        The lines are checked here, before any optimization: a tilted
        grasp's roll is fixed, so open fingers that meet a neighbour
        cannot turn away from it (as :func:`planner.grasp.choose_yaw`
        turns a straight-down grasp's).

        Raises:
            FingersDoNotFit: The open fingers meet a neighbour on every line.
            CollisionNotResolved: Something else does (the carried totem).
            OutOfReach, BeyondJointLimits, NoSolutionFound: No line is
                within reach and the limits.
        """
        along, up = -rotation[:, 2], np.array([0.0, 0.0, 1.0])
        failure: ArmplanError | None = None
        contact = None
        # Only a neighbour within reach of the fingers (or of the carried
        # totem) can meet the lines: without one, the plan's own check of
        # the descent stands alone.
        near = any(np.hypot(*(self._xyrh(t)[:2] - grasp[:2])) < NEIGHBOUR_REACH_M
                   for name, t in world.standing().items() if name != GRASPED_TOTEM)
        for axis in ([up, along] if world.attached is not None else [along, up]):
            above = grasp + approach_m * axis
            started = time.perf_counter()
            try:
                branches = [b.q for b in solve_ik(self.robot, above, rotation, q_ref=q_start,
                                                  roll_symmetric=roll_symmetric)]
            except (OutOfReach, BeyondJointLimits) as error:
                failure = failure or error
                continue
            finally:
                clock.add("ik", started)
            seeds = []
            for q in branches:
                started = time.perf_counter()
                try:  # within the limits all the way in (as _descending)
                    line = GeometricPath(self._straight_line(q, above, grasp, rotation))
                except NoSolutionFound:
                    continue
                finally:
                    clock.add("ik", started)
                if not near:
                    seeds.append(q)
                    continue
                started = time.perf_counter()
                check = self.checker.check_path(line.sample(self.options.check_samples), world,
                                                allowed=allowed)
                clock.add("check", started)
                if check.collision_free:
                    seeds.append(q)
                elif contact is None or check.first_contact.distance_m > contact.distance_m:
                    contact = check.first_contact
            if seeds:
                return seeds, above, axis
        if contact is not None:
            if contact.link in self.robot.gripper.finger_links:
                raise FingersDoNotFit(cell, contact.obj, contact.distance_m,
                                      self.scene.clearance_m, tilted=True)
            raise CollisionNotResolved(contact.link, contact.obj, contact.distance_m, contact.s)
        if failure is not None:
            raise failure
        raise NoSolutionFound(f"no IK branch goes straight in to {cell} within the joint "
                              "limits", 0)

    def _short_move(self, name: str, q_start: np.ndarray, q_end: np.ndarray,
                    world: WorldState, clock: _Clock) -> _Part | None:
        """A joint goal within SHORT_MOVE_RAD of the start: the straight joint
        line, if the checker clears it (None: optimize as usual). The NLP's
        knots would only add solver noise to a move this small (a zero move
        took 0.26 s of motion), and staying put is a valid, trivial plan."""
        if float(np.max(np.abs(q_end - q_start))) > SHORT_MOVE_RAD:
            return None
        started = time.perf_counter()
        path = GeometricPath(np.array([q_start, q_end]))
        check = self.checker.check_path(path.sample(self.options.check_samples), world)
        clock.add("check", started)
        if not check.collision_free:
            return None
        return _Part(name, path, world, frozenset(), verified=check)

    def _xyrh(self, totem: Totem) -> np.ndarray:
        """A totem as the NLP's slots and the grasp's roll see it: its axis x,
        y, radius and height [m]."""
        return np.array([*self.scene.totem_position(totem)[:2], totem.radius_m, totem.height_m])

    def _descending(self, branches: list[np.ndarray], top: np.ndarray,
                    bottom: np.ndarray, rotation: np.ndarray | None = None
                    ) -> list[np.ndarray]:
        """The branches that stay within the limits all the way down."""
        out = []
        for q in branches:
            try:
                self._straight_line(q, top, bottom, rotation)
            except NoSolutionFound:
                continue
            out.append(q)
        return out

    def _straight_line(
        self, q_above: np.ndarray, top: np.ndarray, bottom: np.ndarray,
        rotation: np.ndarray | None = None,
    ) -> np.ndarray:
        """IK along the straight tool line top -> bottom on q_above's branch,
        the tool pointing down at q_above's yaw, or held at ``rotation``."""
        s = np.linspace(0.0, 1.0, self.options.line_samples)
        points = top[None, :] + s[:, None] * (bottom - top)[None, :]
        rotations = (tool_down_rotation(np.full(len(s), _yaw(self.robot, q_above)))
                     if rotation is None else np.broadcast_to(rotation, (len(s), 3, 3)))
        batch = solve_ik_batch(self.robot, points, rotations, q_ref=q_above)
        line = batch.q[:, 0, :]
        if not np.all(batch.within_limits[:, 0]):
            index = int(np.argmin(batch.within_limits[:, 0]))
            raise NoSolutionFound(
                f"the straight approach leaves the joint limits at {points[index].tolist()}", 1
            )
        jumps = np.abs(np.diff(line, axis=0)).max()
        if jumps > 0.5:
            raise NoSolutionFound("the straight approach changes IK branch", 1)
        line[0] = q_above
        return line

    def _transfer(
        self,
        name: str,
        q_start: np.ndarray,
        goal_configs: list[np.ndarray],
        position_goal: np.ndarray | None,
        world: WorldState,
        clock: _Clock,
    ) -> _Part:
        """Optimize a free-space move; verify with the checker; re-solve on contact.

        ``goal_configs`` are tried nearest first (the next only when every
        earlier one failed): each is the goal itself, or with a
        ``position_goal`` (pointing down there, yaw free) the seed's end.

        Each round fills every sphere's slot at every knot with the obstacle
        nearest it there (on the seed, then on the last solution), solves,
        and has the checker verify the dense path. Every pair closer than the
        clearance has its margin raised by its deficit (and a step) for the
        next round. The base (a vertical body on the table) is one more
        obstacle of the slots, for the bodies the checker pairs it with. The
        NLP's fold window keeps the wrist's bodies and the carried totem off
        the upper arm (certified, :func:`collision.pairs.fold_window`), and
        the forearm cannot reach them (tests/collision/test_pairs.py); a pair
        the NLP does not model ends the seed all the same.
        """
        opts = self.options
        knots = opts.optimizer.knots
        shape = ProblemShape(
            carrying=world.attached is not None,
            goal=GoalKind.JOINTS if position_goal is None else GoalKind.DOWN,
            carried_radius_m=world.attached.radius_m if world.attached else 0.0,
            carried_height_m=world.attached.height_m if world.attached else 0.0,
            carried_depth_m=world.attached.held_depth_m if world.attached else 0.0,
        )
        standing = world.standing()
        names = [*standing, *self._mounted]
        xyrh = np.array([*(self._xyrh(t) for t in standing.values()),
                         *self._mounted.values()]).reshape(len(names), 4)
        bodies = self.optimizer.bodies(shape)
        # (sphere, obstacle) pairs the checker checks: every totem; a mounted body
        # only for the bodies paired with it.
        held = world.attached.held_tilt_rad if world.attached is not None else 0.0
        spheres = self.optimizer.spheres(shape, held)
        paired = np.ones((len(spheres), len(names)), dtype=bool)
        for column, mounted in enumerate(self._mounted, start=len(standing)):
            partners = self._mounted_partners[mounted]
            paired[:, column] = [s.body in partners for s in spheres]
        start_margin = (self.scene.clearance_m if opts.model_margin_m is None
                        else opts.model_margin_m)
        if position_goal is None:
            short = self._short_move(name, q_start, goal_configs[0], world, clock)
            if short is not None:
                return short
        candidates = []
        last_status = "no seed"
        for q_end in goal_configs[: opts.max_seeds]:
            if any(math.isfinite(c[0]) for c in candidates):
                break  # the nearer branch's solution stands; the next is a fallback
            if position_goal is None:
                goal_vector = q_end
            else:
                pitch = 2.0 * math.pi * round(float(np.sum(q_end[1:4])) / (2.0 * math.pi))
                goal_vector = np.array([*position_goal, pitch])
            seed = np.linspace(q_start, q_end, knots + 1)
            margins = np.full((len(bodies), 1 + len(names)), start_margin)  # table, totems
            warm = None  # a re-solve starts from the last round's solution and multipliers
            for round_index in range(opts.max_rounds + 1):
                obstacles = self._obstacles(shape, seed, xyrh, margins, paired, held)
                for certify in (True, False):
                    started = time.perf_counter()
                    solution = self.optimizer.solve(shape, q_start, goal_vector, seed,
                                                    obstacles, warm, held_tilt_rad=held,
                                                    certify=certify)
                    if not solution.success:
                        # The sweep bound can close a tight goal (a neighbour 1 cm
                        # away): margins at the knots only, the checker guarding
                        # between them.
                        solution = self.optimizer.solve(
                            shape, q_start, goal_vector, seed,
                            replace(obstacles, sweep_scale=0.0), held_tilt_rad=held,
                            certify=certify)
                    clock.add("optimize", started)
                    if not solution.success:
                        break
                    path = GeometricPath(solution.q)
                    started = time.perf_counter()
                    samples = path.sample(opts.check_samples)
                    check = self.checker.check_path(samples, world)
                    contacts = ([] if check.collision_free
                                else self.checker.contacts(samples, world))
                    clock.add("check", started)
                    if not contacts or solution.status != SEED_AT_KNOTS:
                        break
                    # The seed held its margins at the knots only, and the
                    # checker found what the sweep bound guards against: solve.
                if not solution.success:
                    last_status = solution.status
                    break
                if not contacts:
                    candidates.append((solution.cost, path, round_index, check))
                    break
                first = contacts[0]
                last_status = f"contact {first.link}-{first.obj}"
                pairs = [_modelled(c, bodies, [TABLE, *names]) for c in contacts]
                unmodelled = [c for c, pair in zip(contacts, pairs, strict=True) if pair is None]
                if round_index == opts.max_rounds or unmodelled:
                    candidates.append((math.inf, (unmodelled or contacts)[0], round_index, None))
                    break
                for contact, (b, column) in zip(contacts, pairs, strict=True):
                    # At least the clearance, plus what the checker found missing.
                    deficit = self.scene.clearance_m - contact.distance_m
                    margins[b, column] = (max(margins[b, column], self.scene.clearance_m)
                                          + deficit + opts.margin_step_m)
                    log.info("%s: checker contact %s-%s (%.1f mm), re-solving", name,
                             contact.link, contact.obj, contact.distance_m * 1e3)
                seed, warm = solution.q, solution
        feasible = [c for c in candidates if math.isfinite(c[0])]
        if feasible:
            best = min(feasible, key=lambda c: c[0])
            return _Part(name, best[1], world, frozenset(), rounds=best[2], verified=best[3])
        contacts = [c for c in candidates if not math.isfinite(c[0])]
        if contacts:
            contact = contacts[0][1]
            raise CollisionNotResolved(contact.link, contact.obj, contact.distance_m, contact.s)
        raise NoSolutionFound(
            f"{name}: the optimizer found no motion that keeps every body "
            f"{1e3 * self.scene.clearance_m:.0f} mm from the table and the totems within the "
            f"joint limits and the {opts.optimizer.knots}-step budget (solver: {last_status})",
            min(len(goal_configs), opts.max_seeds))

    def _obstacles(
        self, shape: ProblemShape, q_knots: np.ndarray, xyrh: np.ndarray, margins: np.ndarray,
        paired: np.ndarray, held_tilt_rad: float = 0.0,
    ) -> Obstacles:
        """Each knot's nearest obstacles in its slots, with their pairs' margins.

        Args:
            q_knots: The knots the slots are chosen on, shape (K + 1, dof).
            xyrh: Every obstacle (standing totems, mounted bodies), shape (T, 4) [m].
            margins: Per body: the table's, then each obstacle's, (bodies, 1 + T).
            paired: Which (sphere, obstacle) pairs may fill a slot, (spheres, T).
            held_tilt_rad: The carried totem's tilt in the tool frame.
        """
        optimizer = self.optimizer
        empty = optimizer.empty_obstacles(shape, 0.0)  # fresh arrays, filled here
        table_margin = margins[:, 0].copy()
        if len(xyrh) == 0:
            return replace(empty, table_margin_m=table_margin)
        spheres = optimizer.spheres(shape, held_tilt_rad)
        distances = totem_distances(self.robot, spheres, q_knots, xyrh, self.scene.table_z_m)
        distances[:, ~paired] = np.inf
        chosen = nearest_totems(distances, optimizer.options.totem_slots)  # (K+1, S, slots)
        used = chosen >= 0
        slots_xyrh = empty.slots_xyrh
        slots_xyrh[used] = xyrh[chosen[used]]
        # slot_margin[k, n, m] = margins[body of sphere n, 1 + chosen[k, n, m]] where used
        bodies = optimizer.bodies(shape)
        body = np.array([bodies.index(s.body) for s in spheres])
        columns = 1 + np.where(used, chosen, 0)
        slot_margin = np.where(used, margins[body[None, :, None], columns], 0.0)
        return Obstacles(slots_xyrh, slot_margin, table_margin)

    def _flowing(self, flow: list[_Part]) -> tuple[GeometricPath, list[tuple[float, float]]] | None:
        """The flow's parts as one path, and each part's range of its path
        parameter; None when fewer than two parts move, or when the joined
        path strays more than the scene's ``straight_tolerance_m`` from a
        descent's vertical over its last ``straight_m`` (or a lift's over
        its first): then each part starts and ends at rest.

        The path is the C2 spline through the parts' waypoints, the blends
        between them included (:meth:`_blend`), except where a flow begins
        with a lift's or ends with a descent's straight line: from the
        blend's end on it is that line's own spline, the one stopping above
        follows, joined C2 (:meth:`GeometricPath.spliced`)."""
        if sum(not part.path.is_point for part in flow) < 2:
            return None
        waypoints = [flow[0].path.waypoints]
        exact: list[tuple[_Part, int, bool]] = []  # (line, its points kept, at the end)
        for before, part in itertools.pairwise(flow):
            points = part.path.waypoints
            if np.allclose(points[0], waypoints[-1][-1], atol=1e-9):
                points = points[1:]
            if part.straight == "end" and not before.path.is_point:
                # The whole line, as its path has it: the blend meets that
                # curve, the one the splice keeps below it.
                waypoints[-1], kept, blended = self._blend(waypoints[-1], before.path,
                                                           part.path.waypoints, part)
                if blended:
                    points = kept
                    if part is flow[-1]:
                        exact.append((part, len(points), True))
            elif before.straight == "start" and not part.path.is_point:
                # The whole transfer, as its path has it (the point it shares
                # with the lift goes with the knots the blend replaces).
                tail, head, blended = self._blend(part.path.waypoints[::-1], _reverse(part.path),
                                                  waypoints[-1][::-1], before)
                waypoints[-1], points = head[::-1], tail[::-1]
                if blended and before is flow[0]:
                    exact.append((before, len(head), False))
            waypoints.append(points)
        joined = np.concatenate(waypoints)
        length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(joined, axis=0),
                                                                 axis=1))])
        ends = np.cumsum([len(w) for w in waypoints]) - 1
        cut = length[ends] / length[-1]
        bounds = [(0.0 if i == 0 else float(cut[i - 1]), float(cut[i]))
                  for i in range(len(flow))]
        path = GeometricPath(joined)
        for line, count, at_end in exact:
            # The straight part on the line's own spline, as when stopping above.
            path = path.spliced(line.path, count, at_end, BLEND_POINTS + 1)
        for part, (s0, s1) in zip(flow, bounds, strict=True):
            if part.straight is not None and not self._stays_vertical(path, part, s0, s1):
                log.info("%s: the joined path leaves the vertical; stopping above", part.name)
                return None
        return path, bounds

    def _blend(self, transfer: np.ndarray, transfer_path: GeometricPath, line: np.ndarray,
               descent: _Part) -> tuple[np.ndarray, np.ndarray, bool]:
        """The transfer's end and the descent's top replaced by a quintic
        blend from the transfer's knot BLEND_KNOTS before its end to the
        line's point ``blend_fraction`` of the way from the line's top
        (``line[0]``; its grasp end is ``line[-1]``) down to its straight part:
        the turn into the vertical has no corner to stop at. The blend meets
        both curves with their tangent and their curvature, so the joined
        spline barely turns over the straight part (and
        :meth:`GeometricPath.spliced` makes it straight there). A lift into a
        transfer is the same blend, reversed. Returns the transfer's
        waypoints and the line's, with the blend's BLEND_POINTS between
        them, and whether there is a blend."""
        back = BLEND_KNOTS
        if len(transfer) < back + 2 or len(line) < 3 or transfer_path.s is None:
            return transfer, line, False
        # Distances along the line from its grasp end (up, or back along a
        # tilted approach axis).
        heights = (fk(self.robot, line)[:, :3, 3] - fk(self.robot, line[-1])[:3, 3]
                   ) @ np.array(descent.axis)
        target = self.scene.straight_m + self.options.blend_fraction * (
            heights[0] - self.scene.straight_m)
        m = int(np.argmax(heights <= target + 1e-12))
        if m == 0 or heights[m] < self.scene.straight_m - 1e-9:
            return transfer, line, False
        p0, p1 = transfer[-1 - back], line[m]
        line_path = GeometricPath(line)
        chord = float(np.linalg.norm(p1 - p0))

        def ends(curve: PiecewisePolynomial, s: float) -> tuple[np.ndarray, ...]:
            # q, q', q'' at s for a blend parameter u in [0, 1] whose speed
            # there is the chord: q_u = q_s s_u, q_uu = q_ss s_u^2 (s_uu = 0).
            q, q_s, q_ss = jet(curve, s)
            s_u = chord / max(float(np.linalg.norm(q_s)), 1e-12)
            return q, q_s * s_u, q_ss * s_u**2

        curve = quintic_hermite(0.0, 1.0, ends(transfer_path.spline, transfer_path.s[-1 - back]),
                                ends(line_path.spline, line_path.s[m]))
        blend = curve(np.linspace(0.0, 1.0, BLEND_POINTS + 2)[1:-1])
        return np.vstack([transfer[:-back], blend]), line[m:], True

    def _stays_vertical(self, path: GeometricPath, part: _Part, s0: float, s1: float) -> bool:
        """Whether the tool tip keeps within the scene's straight tolerance of
        ``part``'s line (vertical, or a tilted grasp's approach axis),
        wherever it is within ``straight_m`` of the part's grasp end (a
        descent's last point, a lift's first)."""
        scene = self.scene
        end = part.path.waypoints[-1 if part.straight == "end" else 0]
        bottom = fk(self.robot, end)[:3, 3]
        offsets = fk(self.robot, path.spline(np.linspace(s0, s1, 401)))[:, :3, 3] - bottom
        axis = np.array(part.axis)
        along = offsets @ axis
        near = along <= scene.straight_m + 1e-9
        drift = np.linalg.norm(offsets[near] - along[near, None] * axis, axis=1)
        return bool(np.all(drift <= scene.straight_tolerance_m))

    def _finish(self, parts: list[_Part], clock: _Clock) -> PlanResult:
        """Verify the straight parts, time every part, assemble."""
        opts = self.options
        nearest: dict[str, tuple[PathPoint, int]] = {}  # kind -> (place, part index)
        pieces: list[Piece] = []
        part_segment: list[int] = []  # each part's segment index
        segments = 0
        for flow in _flows(parts):
            started = time.perf_counter()
            separate = [toppra_path(self.robot, part.path, part.name, opts.timing)
                        for part in flow]
            flowing, bounds, merged = None, [], self._flowing(flow) if opts.flow else None
            if merged is not None:
                path, bounds = merged
                name = " + ".join(part.name for part in flow)
                piece = (smoothed_optimal(self.robot, path, name, opts.timing)
                         if opts.timing.jerk_limited else
                         toppra_path(self.robot, path, name, opts.timing))
                # Flow where it is faster than stopping above (a turn the
                # blend cannot round at speed may not be).
                if piece.duration_s < sum(p.duration_s for p in separate):
                    flowing = with_parts(piece, [(part.name, b[0]) for part, b
                                                 in zip(flow, bounds, strict=True)])
            clock.add("parameterize", started)
            started = time.perf_counter()
            checked = []
            for part, (s0, s1) in zip(flow, bounds if flowing else [(0.0, 1.0)] * len(flow),
                                      strict=True):
                if flowing is None:
                    check = part.verified or self.checker.check_path(
                        part.path.sample(opts.check_samples), part.world, allowed=part.allowed)
                else:
                    samples = path.spline(np.linspace(s0, s1, opts.check_samples))
                    check = self.checker.check_path(samples, part.world, allowed=part.allowed)
                checked.append((part, check))
            clock.add("check", started)
            for offset, (_, check) in enumerate(checked):
                if not check.collision_free:
                    contact = check.first_contact
                    raise CollisionNotResolved(contact.link, contact.obj, contact.distance_m,
                                               contact.s)
                for kind, point in (("world", check.min_world), ("self", check.min_self)):
                    if point is not None and (kind not in nearest
                                              or point.distance_m < nearest[kind][0].distance_m):
                        nearest[kind] = (point, len(part_segment) + offset)
            started = time.perf_counter()
            if flowing is None:
                for part, piece in zip(flow, separate, strict=True):
                    part_segment.append(segments)  # a standing part: its gripper's event
                    if not _standing(part):
                        pieces.append(piece)
                        segments += 1
            else:
                part_segment.extend(segments + i for i in range(len(flow)))
                pieces.append(flowing)
                segments += len(flow)
            last = flow[-1]
            if last.gripper_after is not None:
                # The event, at rest. The driver stands still while the gripper
                # moves (its actuation time, docs/driver.md); a hold here too
                # would make the arm wait twice.
                pieces.append(hold(self.robot, last.path.waypoints[-1], 0.0,
                                   last.gripper_after, last.gripper_after, last.grip_width_m))
                segments += 1
            clock.add("parameterize", started)
        started = time.perf_counter()
        limits = check_limits(self.robot, pieces)
        trajectory = assemble(self.robot, pieces, opts.timing.rate_hz)
        clock.add("parameterize", started)
        clearance = {kind: _clearance_at(trajectory, trajectory.segments[part_segment[index]],
                                         point)
                     for kind, (point, index) in nearest.items()}
        minimum = nearest["world"][0].distance_m if "world" in nearest else math.inf
        trajectory = Trajectory(
            **{**trajectory.__dict__, "min_clearance_m": minimum, "clearance": clearance,
               "timing_ms": dict(clock.ms)}
        )
        moving = [part for part in parts if not _standing(part)]
        return PlanResult(
            trajectory=trajectory,
            branches=[part.path.waypoints[-1].tolist() for part in moving],
            waypoints=tuple(part.path.waypoints.copy() for part in moving),
            rounds=sum(part.rounds for part in parts),
            timing_ms=dict(clock.ms),
            min_clearance_m=minimum,
            limits={"position": limits.position, "velocity": limits.velocity,
                    "acceleration": limits.acceleration, "jerk": limits.jerk},
            grasps=tuple(part.grasp for part in parts if part.grasp is not None),
        )


def _standing(part: _Part) -> bool:
    """A part that only stands for its gripper action (the open at a pick's
    start): no motion piece, no segment of its own, no waypoints."""
    return part.path.is_point and part.gripper_after is not None


def _flows(parts: list[_Part]) -> list[list[_Part]]:
    """The parts between gripper actions: each list ends with a part whose
    gripper acts after it (or with the last part)."""
    flows: list[list[_Part]] = [[]]
    for part in parts:
        flows[-1].append(part)
        if part.gripper_after is not None:
            flows.append([])
    return [flow for flow in flows if flow]


def _clearance_at(trajectory: Trajectory, segment: Segment, point: PathPoint
                  ) -> dict[str, Any]:
    """A smallest distance as a plan reports it: the pair, the distance and
    when along the motion (the sample of its part nearest the place)."""
    inside = np.nonzero((trajectory.t >= segment.t0_s - 1e-9)
                        & (trajectory.t <= segment.t1_s + 1e-9))[0]
    gap = np.linalg.norm(trajectory.q[inside] - np.array(point.q_rad), axis=1)
    return {"distance_m": point.distance_m, "link": point.link, "object": point.obj,
            "t_s": float(trajectory.t[inside[int(np.argmin(gap))]])}


def _modelled(contact: PathPoint, bodies: list[str],
              obstacles: list[str]) -> tuple[int, int] | None:
    """A checker contact as (body, obstacle column) of the NLP's margins, or
    None for a pair the NLP has no slot for (the checker names self pairs in
    robot-file order: a mounted body may come first)."""
    for body, other in ((contact.link, contact.obj), (contact.obj, contact.link)):
        if body in bodies and other in obstacles:
            return bodies.index(body), obstacles.index(other)
    return None


def _yaw(robot: Robot, q: np.ndarray) -> float:
    """The yaw of the tool's x axis at q (pointing down: the grasp's yaw) [rad]."""
    pose = fk(robot, q)
    return math.atan2(pose[1, 0], pose[0, 0])


def _mounted_obstacles(
    scene: Scene, checker: CollisionChecker
) -> tuple[dict[str, np.ndarray], dict[str, frozenset[str]]]:
    """The arm's bodies fixed on the base plate that stand upright (the
    base), each as the vertical cylinder covering it, (x, y, radius, height)
    [m], and the bodies the checker pairs it with (the carried totem too)."""
    out, partners = {}, {}
    for capsule in scene.robot.collision:
        a, b = np.array(capsule.from_m), np.array(capsule.to_m)
        if capsule.frame != 0 or not np.allclose(a[:2], b[:2]):
            continue  # only an upright capsule is a vertical cylinder
        top = max(a[2], b[2]) + capsule.radius_m - scene.table_z_m
        out[capsule.name] = np.array([a[0], a[1], capsule.radius_m, top])
        partners[capsule.name] = frozenset(
            {other for pair in checker.self_pairs if capsule.name in pair for other in pair
             if other != capsule.name} | {GRASPED_TOTEM})
    return out, partners


def _reverse(path: GeometricPath) -> GeometricPath:
    return GeometricPath(path.waypoints[::-1])


def _cell_name(cell: Cell) -> str:
    return f"({cell[0]},{cell[1]})"
