"""Collision-aware trajectory optimization with CasADi and IPOPT.

The decision variables are K + 1 joint knots q_0..q_K. Constraints: q_0 is
the start (by its bounds); the goal is either a joint vector or a
pointing-down tool position (through the symbolic FK: q2 + q3 + q4 = 0 is
pointing down); joint limits at every knot; a bounded step between knots;
and at every knot after the start, for every sphere of the arm (and of a
carried totem), a distance to the table and to each of that sphere's totem
slots at that knot of at least

    margin + max(S_{k-1}, S_k) / 2,     S_k = sum_j R_j |q_{k+1,j} - q_{k,j}|,

where R_j bounds the distance of the body's sphere centres from joint j's
axis (:func:`collision.geometry.lever_arms`). Along the straight joint
interpolation from knot k to k + 1 a centre moves at most S_k, so every
point of the segment is within S_k / 2 of one end: the margin then holds
between knots too, for every totem in both ends' slots. The bound is kept
linear (and IPOPT's curvature sane) by slack variables: t_kj >= |dq_kj| and,
per knot and body, u_kb >= S_{k-1}, u_kb >= S_k. The objective is
smoothness (squared second differences) plus path length (squared first
differences).

The NLP's size does not grow with the table: each sphere has, at each
knot, a fixed number of totem *slots* (:attr:`OptimizerOptions.totem_slots`),
filled by the caller with the totems nearest that sphere there
(:func:`nearest_totems`); unused slots stand far away. Slots per sphere
rather than per knot: the fingers and the forearm at one knot usually face
different totems, and one slot each costs a third of the rows three slots
per knot did. It is built once per :class:`ProblemShape` (carrying or not,
goal kind, the carried totem's size) and reused with parameters: start,
goal, the slots' totems, and a margin per (knot, sphere, slot) and per
(body, table), so that a contact found by the collision checker is answered
by raising one margin and solving again, with no rebuild. The checker
verifies every solution against every totem, so a slot choice only decides
how many re-solves a contact costs, never whether a contact passes.

The arm's own pairs: the upright base is one more slot obstacle, filled by
the caller like a totem for the bodies the checker pairs it with; with
``fold_clearance_m`` every knot keeps the fold q3 + q4 inside
:func:`collision.pairs.fold_window`, certified to keep the wrist's bodies
and the carried totem off the upper arm (linear, so between knots too); the
forearm cannot reach them within the joint limits (certified in
tests/collision/test_pairs.py for the lab totem).

A built NLP is kept on disk by :mod:`planner.nlp_cache` and loaded by later
processes instead of being built again.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from collision.geometry import lever_arms
from collision.pairs import fold_window
from planner.nlp_cache import NlpCache
from planner.spheres import (
    Sphere,
    arm_spheres,
    attached_spheres,
    cylinder_distance,
    sphere_centres,
)
from planner.symbolic import CASADI_LOCK, frames_casadi
from scenes.exceptions import InvalidInput
from scenes.kinematics import frames
from scenes.model import Robot

__all__ = [
    "SEED_AT_KNOTS",
    "GoalKind",
    "Obstacles",
    "OptimizerOptions",
    "ProblemShape",
    "Solution",
    "TrajectoryOptimizer",
    "nearest_totems",
    "totem_distances",
]

log = logging.getLogger(__name__)

FAR_AWAY_M = 10.0
"""Where an unused totem slot stands [m]: far beyond any link."""


class GoalKind(enum.Enum):
    JOINTS = "joints"
    """The last knot equals a joint vector."""
    DOWN = "down"
    """The tool tip at a position, pointing straight down, yaw free."""


@dataclass(frozen=True)
class OptimizerOptions:
    """Settings of the NLP and of IPOPT."""

    knots: int = 16
    max_step_rad: float = 0.3
    """Largest joint step between knots [rad]; a longer move gets steps of
    1.1 times its longest joint travel over the knots (K x 0.3 rad = 4.8 rad
    is less than the base's 5.3 rad range), the sweep bound growing with it."""
    totem_slots: int = 1
    """Totems each sphere is constrained against at each knot: its nearest."""
    weight_smooth: float = 10.0
    weight_length: float = 1.0
    max_iter: int = 60
    """A solve that has not converged by then fails (and the caller falls
    back): successful solves take 3 to 12 iterations, and a failing one at
    200 iterations cost 1.1 s of a pick-and-place."""
    tol: float = 1e-3
    """IPOPT's optimality tolerance (its scaled NLP error). The path has to
    be feasible (``constr_viol_tol`` 1e-7 stays) and smooth, not optimal to
    six digits: 1e-3 solves the lab's 48 transfer problems in 4 iterations
    against 6 at 1e-6, to the same median cost (docs/planner.md)."""
    goal_tol_m: float = 1e-5
    """Slack of the pose goal [m]: far below the 0.5 mm acceptance."""
    certify_seed: bool = True
    """Answer with the seed itself when its KKT conditions prove it the
    NLP's optimum (:meth:`TrajectoryOptimizer._seed_optimum`); False: IPOPT
    always runs."""
    ipopt: tuple[tuple[str, float | str], ...] = ()
    """Further IPOPT settings, ``(name, value)`` pairs, over the built-in ones."""


@dataclass(frozen=True)
class ProblemShape:
    """What fixes the NLP's structure: everything else is a parameter."""

    carrying: bool
    goal: GoalKind
    carried_radius_m: float = 0.0
    """Size of the carried totem [m]; given exactly when ``carrying``."""
    carried_height_m: float = 0.0
    carried_depth_m: float = 0.0
    """How far the carried totem's top stands above the tool tip [m]."""

    def __post_init__(self) -> None:
        sized = self.carried_radius_m > 0.0 and self.carried_height_m > 0.0
        unsized = self.carried_radius_m == 0.0 and self.carried_height_m == 0.0
        if not (sized if self.carrying else unsized):
            raise InvalidInput(
                "shape", "a carried totem's radius and height are given exactly when carrying"
            )


@dataclass(frozen=True)
class Obstacles:
    """What the knots are kept away from, and how far.

    Attributes:
        slots_xyrh: Per knot, sphere and slot: the totem's axis x, y,
            radius and height, shape (K + 1, spheres, slots, 4) [m] (unused:
            ``FAR_AWAY_M``).
        slot_margin_m: Required clearance per knot, sphere and slot, shape
            (K + 1, spheres, slots) [m].
        table_margin_m: Required clearance from the table per body, shape
            (bodies,) [m].
        sweep_scale: How much of the sweep bound the margins add.
    """

    slots_xyrh: np.ndarray
    slot_margin_m: np.ndarray
    table_margin_m: np.ndarray
    sweep_scale: float = 1.0
    """1: the margins hold between knots (the sweep bound); 0: at knots
    only, the checker's dense check and re-solves guarding between them."""


@dataclass(frozen=True)
class Solution:
    """One IPOPT solve."""

    q: np.ndarray  # knots, shape (K + 1, dof) [rad]
    success: bool
    status: str
    cost: float
    min_model_distance_m: float  # smallest constraint slack of the sphere model
    solve_ms: float
    iterations: int = 0
    multipliers: tuple[np.ndarray, np.ndarray] | None = None
    """The bounds' and the rows' multipliers (lam_x, lam_g): a re-solve of
    the same shape starts from them (:meth:`TrajectoryOptimizer.solve`)."""
    swept: bool = True
    """The model's margins hold between the knots too (the sweep bound);
    False: at the knots only, and only the checker guards between them."""


CERTIFICATE_FUNCTIONS = ("nlp_jac_g", "nlp_grad_f")
"""The solver's functions the seed's certificate evaluates: kept apart, so a
process that needs no IPOPT solve never deserializes the solver (0.2 s)."""


@dataclass
class _Problem:
    functions: dict[str, ca.Function]  # CERTIFICATE_FUNCTIONS
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    bodies: list[str]
    distance_index: slice
    step_index: slice
    slack_index: slice  # the rows t >= |dq| and u >= S: active by construction
    arms: np.ndarray  # lever arms per body, shape (bodies, dof) [m]
    solver_loader: Callable[[], ca.Function] | None = None
    _solver: ca.Function | None = None

    @property
    def solver(self) -> ca.Function:
        """IPOPT's function, deserialized at its first use (one thread at a
        time: CasADi construction)."""
        if self._solver is None:
            with CASADI_LOCK:
                if self._solver is None:
                    assert self.solver_loader is not None
                    started = time.perf_counter()
                    self._solver = self.solver_loader()
                    log.info("loaded the solver in %.0f ms",
                             1e3 * (time.perf_counter() - started))
        return self._solver


SEED_AT_KNOTS = "Seed_Is_Optimal_At_Knots"
"""A :class:`Solution`'s status: the seed is the optimum of the margins at
the knots, not between them (:meth:`TrajectoryOptimizer.solve`)."""

TABLE_PRUNE_M = 0.03
"""A sphere that provably stays this far above the table [m] gets no table
row (the upper arm): the collision checker still checks every body against
the table."""
PRUNE_STEP_RAD = 1e-3
"""Grid step of the table prune's certificate [rad]."""


def sphere_positions(robot: Robot, q: np.ndarray, spheres: list[Sphere]) -> np.ndarray:
    """Sphere centres in the base frame, shape (N, spheres, 3) for q (N, dof)."""
    chain = frames(robot, q)  # (N, dof + 2, 4, 4)
    out = np.empty((len(q), len(spheres), 3))
    for index, sphere in enumerate(spheres):
        transform = chain[:, sphere.frame]
        out[:, index] = transform[:, :3, :3] @ np.array(sphere.centre_m) + transform[:, :3, 3]
    return out


def _can_reach_table(robot: Robot, spheres: list[Sphere], table_z_m: float) -> list[bool]:
    """Which spheres may come within TABLE_PRUNE_M of the table.

    Proven, not sampled: a sphere on the base plate never moves (no row); a
    sphere on the frame of joint 1 or 2 has a height that depends on the
    shoulder q2 alone (q1 turns about the vertical), so its lowest point over
    q2's limits is certified on a grid of step PRUNE_STEP_RAD, less the most
    it can move within half a step (its lever arm about joint 2); every
    sphere farther out keeps its row.
    """
    shoulder = 1  # joint 2 (0-based)
    q = np.zeros((int((robot.upper[shoulder] - robot.lower[shoulder]) / PRUNE_STEP_RAD) + 2,
                  robot.dof))
    q[:, shoulder] = np.minimum(robot.lower[shoulder] + PRUNE_STEP_RAD * np.arange(len(q)),
                                robot.upper[shoulder])
    near = []
    for sphere, z in zip(spheres, sphere_positions(robot, q, spheres)[:, :, 2].T, strict=True):
        if sphere.frame == 0:
            near.append(False)  # fixed to the base plate: q cannot move it
        elif sphere.frame <= shoulder + 1:
            reach = lever_arms(robot, sphere.frame, float(np.linalg.norm(sphere.centre_m)))
            lowest = z.min() - 0.5 * PRUNE_STEP_RAD * reach[shoulder]
            near.append(bool(lowest - sphere.radius_m - table_z_m < TABLE_PRUNE_M))
        else:
            near.append(True)
    return near


def _body_lever_arms(robot: Robot, spheres: list[Sphere], bodies: list[str]) -> np.ndarray:
    """Per body, R_j for the farthest of its sphere centres, shape (bodies, dof) [m]."""
    arms = np.zeros((len(bodies), robot.dof))
    for sphere in spheres:
        b = bodies.index(sphere.body)
        reach = lever_arms(robot, sphere.frame, float(np.linalg.norm(sphere.centre_m)))
        arms[b] = np.maximum(arms[b], reach)
    return arms


def totem_distances(
    robot: Robot, spheres: list[Sphere], q_knots: np.ndarray, totems_xyrh: np.ndarray,
    table_z_m: float,
) -> np.ndarray:
    """Each sphere's distance to each totem at each knot, shape
    (K + 1, spheres, totems) [m]; inf for the spheres fixed to the base,
    which have no totem rows."""
    centres = sphere_positions(robot, q_knots, spheres)  # (K+1, S, 3)
    radius = np.array([s.radius_m for s in spheres])
    dxy = centres[:, :, None, :2] - totems_xyrh[None, None, :, :2]
    outward = np.maximum(np.linalg.norm(dxy, axis=-1) - totems_xyrh[None, None, :, 2], 0.0)
    above = np.maximum(centres[:, :, None, 2] - (table_z_m + totems_xyrh[None, None, :, 3]), 0.0)
    fixed = np.array([s.frame == 0 for s in spheres])
    distance = np.hypot(outward, above) - radius[None, :, None]  # (K+1, S, T)
    distance[:, fixed] = np.inf
    return distance


def nearest_totems(distances: np.ndarray, slots: int) -> np.ndarray:
    """Each sphere's ``slots`` nearest totems at each knot, nearest first
    (index into the totems; -1 for an empty slot, and where the distance is
    inf: a pair not to constrain), shape (K + 1, spheres, slots), from
    :func:`totem_distances`."""
    out = np.full((*distances.shape[:2], slots), -1, dtype=int)
    order = np.argsort(distances, axis=2, kind="stable")[:, :, :slots]
    nearest = np.take_along_axis(distances, order, axis=2)
    out[:, :, : order.shape[2]] = np.where(np.isfinite(nearest), order, -1)
    return out


class TrajectoryOptimizer:
    """Builds (once per shape) and solves the transfer NLP.

    Args:
        robot: The arm.
        table_z_m: Height of the table plane [m].
        options: NLP settings.
        fold_clearance_m: Keep every knot's fold q3 + q4 in the window where
            nothing on the wrist comes this close to the upper arm
            (:func:`collision.pairs.fold_window`, the scene's clearance); None:
            no fold rows.
        cache: Where built NLPs are kept and looked up; None: always build.
    """

    def __init__(self, robot: Robot, table_z_m: float, options: OptimizerOptions | None = None,
                 fold_clearance_m: float | None = None, cache: NlpCache | None = None):
        self.robot = robot
        self.table_z_m = table_z_m
        self.options = options or OptimizerOptions()
        self.fold_clearance_m = fold_clearance_m
        self.cache = cache or NlpCache(None)
        self._problems: dict[ProblemShape, _Problem] = {}
        self._spheres: dict[tuple[ProblemShape, float], list[Sphere]] = {}
        # One thread at a time in this optimizer's solvers (see planner.symbolic).
        self._solve_lock = threading.Lock()
        self.builds = 0
        """NLPs built here (the others were loaded from the cache)."""
        self.loads = 0
        self.setup_ms = 0.0
        """Time spent building or loading NLPs [ms] (not in any plan's timing)."""
        self.solves = 0
        self.certified = 0
        """Solves answered by the seed itself (:meth:`_seed_optimum`)."""

    def bodies(self, shape: ProblemShape) -> list[str]:
        """Names of the bodies whose margins are parameters, in order."""
        return self._problem(shape).bodies

    def spheres(self, shape: ProblemShape, held_tilt_rad: float = 0.0) -> list[Sphere]:
        """The sphere model of the arm (and of the carried totem, held at
        ``held_tilt_rad``), in the order of the NLP's."""
        key = (shape, held_tilt_rad)
        spheres = self._spheres.get(key)
        if spheres is None:
            spheres = arm_spheres(self.robot)
            if shape.carrying:
                spheres += attached_spheres(self.robot, shape.carried_radius_m,
                                            shape.carried_height_m, held_tilt_rad,
                                            shape.carried_depth_m)
            self._spheres[key] = spheres
        return list(spheres)

    def _problem(self, shape: ProblemShape, with_solver: bool = False) -> _Problem:
        """The shape's problem, loaded or built once; loaded from the cache
        with only the certificate's functions unless ``with_solver``."""
        problem = self._problems.get(shape)
        if problem is None:
            # Building is CasADi construction: one thread in the process at a time.
            with CASADI_LOCK:
                problem = self._problems.get(shape)
                if problem is None:
                    start = time.perf_counter()
                    key = self._key(shape)
                    problem = self._load(key, shape, with_solver)
                    if problem is None:
                        problem = self._build(shape)
                        self.builds += 1
                        self._store(key, problem)
                        verb = "built"
                    else:
                        self.loads += 1
                        verb = "loaded"
                    self._problems[shape] = problem
                    elapsed_ms = 1e3 * (time.perf_counter() - start)
                    self.setup_ms += elapsed_ms
                    log.info("%s NLP %s in %.0f ms", verb, shape, elapsed_ms)
        return problem

    def _key(self, shape: ProblemShape) -> str:
        return self.cache.key(robot=repr(replace(self.robot, source="")),
                              table_z_m=repr(float(self.table_z_m)), options=repr(self.options),
                              shape=repr(shape), fold_clearance_m=repr(self.fold_clearance_m))

    def _load(self, key: str, shape: ProblemShape, with_solver: bool) -> _Problem | None:
        """The cached problem: with its solver (the certificate's functions
        taken from it), or with the certificate's functions alone and the
        solver deserialized at its first use (built, if the entry is gone
        by then)."""
        entry = self.cache.load(key, ("solver",) if with_solver else CERTIFICATE_FUNCTIONS)
        if entry is None:
            return None
        serialized, a = entry

        def load_solver() -> ca.Function:
            again = self.cache.load(key, ("solver",))
            if again is not None:
                return ca.Function.deserialize(again[0]["solver"])
            built = self._build(shape)  # the entry was damaged or pruned since
            self.builds += 1
            self.loads -= 1  # the shape counts as built, not loaded
            self._store(key, built)
            return built.solver

        solver = ca.Function.deserialize(serialized["solver"]) if with_solver else None
        functions = ({name: solver.get_function(name) for name in CERTIFICATE_FUNCTIONS}
                     if solver is not None else
                     {name: ca.Function.deserialize(text) for name, text in serialized.items()})
        return _Problem(functions, a["lbx"], a["ubx"], a["lbg"], a["ubg"],
                        [str(b) for b in a["bodies"]], slice(*map(int, a["distance"])),
                        slice(*map(int, a["step"])), slice(*map(int, a["slack"])), a["arms"],
                        load_solver, solver)

    def load_solver(self, shape: ProblemShape) -> None:
        """Make sure ``shape``'s solver is in memory, not only its certificate
        (loaded with it when the shape is not loaded yet)."""
        _ = self._problem(shape, with_solver=True).solver

    def _store(self, key: str, problem: _Problem) -> None:
        if self.cache.directory is None:
            return
        index = problem.distance_index, problem.step_index, problem.slack_index
        functions = {name: function.serialize() for name, function in problem.functions.items()}
        self.cache.store(key, {"solver": problem.solver.serialize(), **functions}, {
            "lbx": problem.lbx, "ubx": problem.ubx, "lbg": problem.lbg, "ubg": problem.ubg,
            "bodies": np.array(problem.bodies), "arms": problem.arms,
            "distance": np.array([index[0].start, index[0].stop]),
            "step": np.array([index[1].start, index[1].stop]),
            "slack": np.array([index[2].start, index[2].stop])})

    def _build(self, shape: ProblemShape) -> _Problem:
        robot, opts = self.robot, self.options
        dof, knots, slots = robot.dof, opts.knots, opts.totem_slots
        spheres = self.spheres(shape)
        bodies = list(dict.fromkeys(s.body for s in spheres))

        nq, nt = (knots + 1) * dof, knots * dof
        x = ca.SX.sym("x", nq + nt + knots * len(bodies))
        q = [x[k * dof : (k + 1) * dof] for k in range(knots + 1)]
        t = [x[nq + k * dof : nq + (k + 1) * dof] for k in range(knots)]  # >= |dq_k|
        u = [x[nq + nt + (k - 1) * len(bodies) : nq + nt + k * len(bodies)]
             for k in range(1, knots + 1)]  # u[k - 1][b]: body b's sweep bound at knot k
        q_start = ca.SX.sym("q_start", dof)
        goal = ca.SX.sym("goal", dof)
        spheres_per_knot = len(spheres) * slots
        slot_xyrh = ca.SX.sym("slot_xyrh", (knots + 1) * spheres_per_knot * 4)
        slot_margin = ca.SX.sym("slot_margin", (knots + 1) * spheres_per_knot)
        table_margin = ca.SX.sym("table_margin", len(bodies))
        sweep_scale = ca.SX.sym("sweep_scale")
        held_tilt = ca.SX.sym("held_tilt")  # the carried totem's lean in the tool frame
        p = ca.vertcat(q_start, goal, slot_xyrh, slot_margin, table_margin, sweep_scale,
                       held_tilt)

        cost = 0
        for k in range(knots):
            cost += opts.weight_length * ca.sumsqr(q[k + 1] - q[k])
        for k in range(1, knots):
            cost += opts.weight_smooth * ca.sumsqr(q[k + 1] - 2 * q[k] + q[k - 1])

        g, lbg, ubg = [], [], []

        def add(expr: ca.SX, lo: float, hi: float) -> None:
            g.append(expr)
            lbg.extend([lo] * expr.numel())
            ubg.extend([hi] * expr.numel())

        # q[0] = q_start is fixed by its bounds (lbx = ubx in solve), not by a row.
        for k in range(knots):  # the step bound: rows 0 .. K dof - 1, bounds set per solve
            add(q[k + 1] - q[k], -opts.max_step_rad, opts.max_step_rad)
        if self.fold_clearance_m is not None:
            carried = ((shape.carried_radius_m, shape.carried_height_m, shape.carried_depth_m)
                       if shape.carrying else None)
            low, high = fold_window(robot, self.fold_clearance_m, carried)
            for k in range(1, knots + 1):  # linear: between knots too
                add(q[k][2] + q[k][3], low, high)
        if shape.goal is GoalKind.JOINTS:
            add(q[knots] - goal, 0.0, 0.0)
        else:
            tip = frames_casadi(robot, q[knots])[-1][:3, 3]
            add(tip - goal[:3], -opts.goal_tol_m, opts.goal_tol_m)
            # Pointing down: q2 + q3 + q4 = 0 mod 2 pi; goal[3] says which turn.
            add(q[knots][1] + q[knots][2] + q[knots][3] - goal[3], 0.0, 0.0)

        near_table = _can_reach_table(robot, spheres, self.table_z_m)
        arms = _body_lever_arms(robot, spheres, bodies)  # (bodies, dof)
        slack_start = sum(e.numel() for e in g)
        for k in range(knots):
            add(t[k] - (q[k + 1] - q[k]), 0.0, ca.inf)
            add(t[k] + (q[k + 1] - q[k]), 0.0, ca.inf)
        for k in range(1, knots + 1):
            for b in range(len(bodies)):
                add(u[k - 1][b] - ca.dot(ca.DM(arms[b]), t[k - 1]), 0.0, ca.inf)
                if k < knots:
                    add(u[k - 1][b] - ca.dot(ca.DM(arms[b]), t[k]), 0.0, ca.inf)
        distance_start, curved_rows = sum(e.numel() for e in g), len(g)
        # The distance as one SX function, called for every (knot, sphere,
        # slot), and the sphere centres as one, called for every knot: CasADi
        # writes their expressions out in C++ (0.28 and 0.11 s of Python
        # arithmetic per build otherwise).
        symbols = [ca.SX.sym("centre", 3), ca.SX.sym("radius"), ca.SX.sym("base_xy", 2),
                   ca.SX.sym("cyl_radius"), ca.SX.sym("cyl_height")]
        distance = ca.Function("cylinder_distance", symbols, [cylinder_distance(*symbols)])
        q_symbol, tilt_symbol = ca.SX.sym("q", dof), ca.SX.sym("tilt")
        centres_of = ca.Function("sphere_centres", [q_symbol, tilt_symbol], [ca.horzcat(
            *sphere_centres(robot, q_symbol, spheres, tilt_symbol))])  # likewise
        for k in range(1, knots + 1):
            at_knot = centres_of(q[k], held_tilt)
            centres = [at_knot[:, n] for n in range(len(spheres))]
            for n, (sphere, centre) in enumerate(zip(spheres, centres, strict=True)):
                if sphere.frame == 0:
                    continue  # fixed to the base plate: nothing moves it
                b = bodies.index(sphere.body)
                sweep = sweep_scale * u[k - 1][b]
                if near_table[n]:
                    add(centre[2] - sphere.radius_m - self.table_z_m - table_margin[b]
                        - 0.5 * sweep, 0.0, ca.inf)
                for m in range(slots):
                    slot = (k * len(spheres) + n) * slots + m
                    at = 4 * slot
                    d = distance(centre, sphere.radius_m, slot_xyrh[at : at + 2],
                                 slot_xyrh[at + 2], slot_xyrh[at + 3] + self.table_z_m)
                    add(d - slot_margin[slot] - 0.5 * sweep, 0.0, ca.inf)
        distance_stop = sum(e.numel() for e in g)

        nlp = {"x": x, "p": p, "f": cost, "g": ca.vertcat(*g)}
        # The Lagrangian's Hessian: the cost's and the goal's curvature, not the
        # distance rows' (their gradients stay exact). A quasi-Newton model of
        # the kind SQP methods use; on the lab's 48 transfer problems it
        # solves in as many iterations to the same cost, 18 % faster, and
        # its graph is a fraction of the exact one's (docs/planner.md).
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", len(lbg))
        lagrangian = lam_f * cost + ca.dot(lam_g[:distance_start], ca.vertcat(*g[:curved_rows]))
        hessian = ca.Function("nlp_hess_l", [x, p, lam_f, lam_g],
                              [ca.triu(ca.hessian(lagrangian, x)[0])],
                              ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        solver = ca.nlpsol(
            "transfer",
            "ipopt",
            nlp,
            {
                "ipopt.print_level": 0,
                "ipopt.sb": "yes",
                "print_time": False,
                "ipopt.max_iter": opts.max_iter,
                "ipopt.tol": opts.tol,
                "ipopt.acceptable_tol": 10.0 * opts.tol,
                "ipopt.constr_viol_tol": 1e-7,
                "ipopt.mu_strategy": "adaptive",
                # LOQO's rule for mu (from the complementarity's spread) rather
                # than the quality-function search, which solves for extra
                # directions in every iteration (UpdateBarrierParameter was 15
                # of a 26 ms solve): on the 76 IPOPT solves of the lab's 43
                # pick-and-place tasks 4.46 -> 3.07 s, on 21 busy-table ones
                # 1.88 -> 1.60 s, none more failed (docs/planner.md).
                "ipopt.mu_oracle": "loqo",
                # Start near the seed (a straight joint line, or the last
                # round's solution) rather than push it into the interior:
                # 6 iterations instead of 10 on the lab's transfer problems,
                # 21 instead of 32 ms median, none lost.
                "ipopt.mu_init": 1e-2,
                "ipopt.warm_start_init_point": "yes",
                # MUMPS's own scaling and permuting-scaling of the KKT matrix
                # cost more than they save here: 12 % faster plans, none failed
                # (44 lab cells 51 -> 45 ms median, 16 pick-and-place tasks on
                # 10-totem tables 196 -> 173 ms, two runs each).
                "ipopt.mumps_scaling": 0,
                "ipopt.mumps_permuting_scaling": 0,
                **{f"ipopt.{key}": value for key, value in opts.ipopt},
                "hess_lag": hessian,
            },
        )
        lbx = np.concatenate([np.tile(robot.lower, knots + 1),
                              np.zeros(nt + knots * len(bodies))])
        ubx = np.concatenate([np.tile(robot.upper, knots + 1),
                              np.full(nt + knots * len(bodies), np.inf)])
        return _Problem(
            {name: solver.get_function(name) for name in CERTIFICATE_FUNCTIONS},
            lbx, ubx, np.array(lbg), np.array(ubg), bodies,
            slice(distance_start, distance_stop), slice(0, knots * dof),
            slice(slack_start, distance_start), arms, _solver=solver,
        )

    def _initial(self, problem: _Problem, seed: np.ndarray) -> np.ndarray:
        """The decision vector for a seed: its knots, and the tight slacks."""
        steps = np.abs(np.diff(seed, axis=0))  # (K, dof)
        sweeps = steps @ problem.arms.T  # (K, bodies): S_k per body
        u = np.maximum(sweeps, np.vstack([sweeps[1:], np.zeros((1, sweeps.shape[1]))]))
        return np.concatenate([seed.ravel(), steps.ravel(), u.ravel()])

    def empty_obstacles(self, shape: ProblemShape, margin_m: float) -> Obstacles:
        """No totems in any slot, ``margin_m`` everywhere."""
        knots, slots = self.options.knots, self.options.totem_slots
        spheres, bodies = len(self.spheres(shape)), len(self.bodies(shape))
        xyrh = np.tile(np.array([FAR_AWAY_M, FAR_AWAY_M, 0.01, 0.01]),
                       (knots + 1, spheres, slots, 1))
        return Obstacles(xyrh, np.full((knots + 1, spheres, slots), margin_m),
                         np.full(bodies, margin_m))

    def solve(
        self,
        shape: ProblemShape,
        q_start: np.ndarray,
        goal: np.ndarray,
        seed: np.ndarray,
        obstacles: Obstacles,
        warm: Solution | None = None,
        held_tilt_rad: float = 0.0,
        certify: bool = True,
    ) -> Solution:
        """Solve the transfer NLP from one seed.

        Args:
            shape: The problem's shape.
            q_start: Start configuration, shape (dof,) [rad].
            goal: Goal joints, shape (dof,) [rad], or for a DOWN goal the tool
                position [m] and the pitch sum q2 + q3 + q4 (0 or 2 pi), (4,).
            seed: Initial knots, shape (K + 1, dof) [rad].
            obstacles: The knots' totem slots and the margins.
            warm: An earlier solution of this shape whose multipliers start
                this solve (a re-solve with raised margins); None: zero.
            held_tilt_rad: The carried totem's tilt in the tool frame (a
                tilted grasp holds it upright, :func:`scenes.kinematics.held_axis`).
            certify: Answer with the seed where it is the optimum
                (:meth:`_seed_optimum`; with ``certify_seed``). Where the
                sweep bound alone keeps it from being one (a finger's
                margin 0.9 mm short between the last knots above a totem),
                it is answered as the optimum of the margins at the knots
                (``swept`` False): the caller's checker must then clear the
                motion between them, or solve again with ``certify`` False.

        Returns:
            The solution, feasible or not (``success``).
        """
        problem = self._problem(shape)
        knots, dof, slots = self.options.knots, self.robot.dof, self.options.totem_slots
        if seed.shape != (knots + 1, dof):
            raise InvalidInput("seed", f"must have shape {(knots + 1, dof)}, got {seed.shape}")
        spheres = len(self.spheres(shape))
        expected = {"slots_xyrh": (knots + 1, spheres, slots, 4),
                    "slot_margin_m": (knots + 1, spheres, slots),
                    "table_margin_m": (len(problem.bodies),)}
        for name, want in expected.items():
            if getattr(obstacles, name).shape != want:
                raise InvalidInput(name, f"must have shape {want}, "
                                   f"got {getattr(obstacles, name).shape}")
        goal_vector = np.zeros(dof)
        goal_vector[: len(goal)] = goal
        p = np.concatenate([q_start, goal_vector, obstacles.slots_xyrh.ravel(),
                            obstacles.slot_margin_m.ravel(), obstacles.table_margin_m,
                            [obstacles.sweep_scale, held_tilt_rad]])
        lbx, ubx = problem.lbx.copy(), problem.ubx.copy()
        lbx[:dof] = ubx[:dof] = q_start
        lbg, ubg = problem.lbg.copy(), problem.ubg.copy()
        step = max(self.options.max_step_rad,
                   1.1 * float(np.max(np.abs(seed[-1] - q_start))) / knots)
        lbg[problem.step_index], ubg[problem.step_index] = -step, step
        x0 = np.clip(self._initial(problem, seed), lbx, ubx)
        if warm is None and certify and self.options.certify_seed:
            started = time.perf_counter()
            certified = self._seed_optimum(problem, x0, p, lbx, ubx, lbg, ubg)
            if certified is None and obstacles.sweep_scale > 0.0:
                at_knots = p.copy()
                at_knots[-2] = 0.0  # p ends with (sweep_scale, held_tilt_rad)
                certified = self._seed_optimum(problem, x0, at_knots, lbx, ubx, lbg, ubg)
                if certified is not None:
                    certified = replace(certified, swept=False, status=SEED_AT_KNOTS)
            if certified is not None:
                return replace(certified, solve_ms=1e3 * (time.perf_counter() - started),
                               swept=certified.swept and obstacles.sweep_scale > 0.0)
        duals = {}
        if warm is not None and warm.multipliers is not None:
            duals = {"lam_x0": warm.multipliers[0], "lam_g0": warm.multipliers[1]}
        with self._solve_lock:
            started = time.perf_counter()
            self.solves += 1
            result = problem.solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **duals)
            solve_ms = 1e3 * (time.perf_counter() - started)
            stats = problem.solver.stats()
        g = np.array(result["g"]).ravel()
        g_multipliers = np.array(result["lam_g"]).ravel()
        violation = max(float(np.max(lbg - g, initial=0.0)), float(np.max(g - ubg, initial=0.0)))
        distances = g[problem.distance_index]
        return Solution(
            q=np.array(result["x"]).ravel()[: (knots + 1) * dof].reshape(knots + 1, dof),
            success=bool(stats["success"]) or violation < 1e-6,
            status=str(stats["return_status"]),
            cost=float(result["f"]),
            min_model_distance_m=float(distances.min()) if distances.size else np.inf,
            solve_ms=solve_ms,
            iterations=int(stats.get("iter_count", 0)),
            multipliers=(np.array(result["lam_x"]).ravel(), g_multipliers),
            swept=obstacles.sweep_scale > 0.0,
        )

    def _seed_optimum(self, problem: _Problem, x0: np.ndarray, p: np.ndarray, lbx: np.ndarray,
                      ubx: np.ndarray, lbg: np.ndarray, ubg: np.ndarray) -> Solution | None:
        """The seed itself when it solves the NLP, proven by its KKT conditions;
        else None (and IPOPT runs).

        A free move's seed (the straight joint line, equally spaced) is
        usually the NLP's optimum already: for a joint goal it is the cost's
        unconstrained minimum, and for a pose goal the IK's end is where the
        cost is stationary on the goal's manifold. IPOPT would still spend
        4 iterations (12 ms) to move off it into the interior and back. The
        certificate: every row and bound within its limits (to IPOPT's
        ``constr_viol_tol``); every row and knot bound strictly inside except
        the goal's rows (equalities, the pose's band held at its centre)
        and the slack rows (active by construction, with zero multipliers:
        the cost does not depend on the slacks); and, over the knots the
        solver moves, the cost's gradient in the span of the goal rows'
        gradients to IPOPT's tolerance (the least-squares multipliers leave
        a residual of at most ``tol``). That is IPOPT's own optimality test
        with every inequality multiplier zero.
        """
        knots, dof = self.options.knots, self.robot.dof
        g, jacobian = problem.functions["nlp_jac_g"](x0, p)
        g = np.array(g).ravel()
        if np.any(g < lbg - 1e-7) or np.any(g > ubg + 1e-7):
            return None  # the seed is not feasible
        rows = np.arange(len(g))
        goal = ubg - lbg <= 2.0 * self.options.goal_tol_m + 1e-12
        slack = (rows >= problem.slack_index.start) & (rows < problem.slack_index.stop)
        bounded = ~(goal | slack)
        if np.any(g[bounded] - lbg[bounded] <= 1e-9) or np.any(ubg[bounded] - g[bounded] <= 1e-9):
            return None  # a row at its limit: its multiplier may not be zero
        moved = slice(dof, (knots + 1) * dof)  # knots 1..K (knot 0 is fixed)
        free = lbx[moved] < ubx[moved]
        inside = (x0[moved] - lbx[moved] > 1e-9) & (ubx[moved] - x0[moved] > 1e-9)
        if np.any(free & ~inside):
            return None  # a knot at a joint limit
        cost, gradient = problem.functions["nlp_grad_f"](x0, p)
        gradient = np.array(gradient).ravel()[moved]
        goal_rows = np.array(jacobian[np.flatnonzero(goal).tolist(), :])[:, moved]
        if goal_rows.size:
            multipliers = np.linalg.lstsq(goal_rows.T, gradient, rcond=None)[0]
            gradient = gradient - goal_rows.T @ multipliers
        if np.max(np.abs(gradient), initial=0.0) > self.options.tol:
            return None
        self.certified += 1
        distances = g[problem.distance_index]
        return Solution(
            q=x0[: (knots + 1) * dof].reshape(knots + 1, dof), success=True,
            status="Seed_Is_Optimal", cost=float(cost),
            min_model_distance_m=float(distances.min()) if distances.size else np.inf,
            solve_ms=0.0, iterations=0,
        )
