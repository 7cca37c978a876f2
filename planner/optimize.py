"""Collision-aware trajectory optimization with CasADi and IPOPT.

The decision variables are K + 1 joint knots q_0..q_K. Constraints: q_0 is
the start; the goal is either a joint vector or a pointing-down tool
position (through the symbolic FK: q2 + q3 + q4 = 0 is pointing down);
joint limits at every knot; a bounded step between knots; and at every knot
after the start, distance >= margin between the arm's spheres (and a
carried totem's) and the table and each totem (what falls between knots is
the collision check's and the re-solve loop's). The objective is smoothness
(squared second differences) plus path length (squared first differences).

The NLP is built once per :class:`ProblemShape` and then reused with
parameters (start, goal, totem positions, per-pair margins). Margins are
per (body, object) parameters so that a contact found by the collision
checker can be answered
by raising that one margin and solving again, with no rebuild.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from planner.spheres import (
    Sphere,
    arm_spheres,
    attached_spheres,
    cylinder_distance,
    sphere_centres,
)
from planner.symbolic import CASADI_LOCK, frames_casadi
from scenes.exceptions import InvalidInput
from scenes.model import Robot

__all__ = ["GoalKind", "OptimizerOptions", "ProblemShape", "Solution", "TrajectoryOptimizer"]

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
    weight_smooth: float = 10.0
    weight_length: float = 1.0
    max_iter: int = 200
    tol: float = 1e-6
    goal_tol_m: float = 1e-5
    """Slack of the pose goal [m]: far below the 0.5 mm acceptance."""


@dataclass(frozen=True)
class ProblemShape:
    """What fixes the NLP's structure: everything else is a parameter."""

    totem_slots: int
    carrying: bool
    goal: GoalKind
    carried_radius_m: float = 0.0
    """Size of the carried totem [m]; given exactly when ``carrying``."""
    carried_height_m: float = 0.0

    def __post_init__(self) -> None:
        sized = self.carried_radius_m > 0.0 and self.carried_height_m > 0.0
        unsized = self.carried_radius_m == 0.0 and self.carried_height_m == 0.0
        if not (sized if self.carrying else unsized):
            raise InvalidInput(
                "shape", "a carried totem's radius and height are given exactly when carrying"
            )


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


@dataclass
class _Problem:
    solver: ca.Function
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    bodies: list[str]
    distance_index: slice
    pair_of_row: list[tuple[str, int]] = field(default_factory=list)


TABLE_PRUNE_M = 0.03
"""A sphere whose lowest point over 20,000 sampled configurations stays this
far above the table [m] gets no table constraint (the upper arm, the base):
the collision checker still checks every body against the table."""


def _can_reach_table(robot: Robot, spheres: list[Sphere], table_z_m: float) -> list[bool]:
    from scenes.kinematics import frames

    rng = np.random.default_rng(0)
    q = rng.uniform(robot.lower, robot.upper, size=(20_000, robot.dof))
    chain = frames(robot, q)
    out = []
    for sphere in spheres:
        if sphere.frame == 0:  # fixed to the base plate: q cannot move it
            out.append(False)
            continue
        transform = chain[:, sphere.frame]
        z = transform[:, 2, :3] @ np.array(sphere.centre_m) + transform[:, 2, 3]
        out.append(bool(np.min(z) - sphere.radius_m - table_z_m < TABLE_PRUNE_M))
    return out


class TrajectoryOptimizer:
    """Builds (once per shape) and solves the transfer NLP.

    Args:
        robot: The arm.
        table_z_m: Height of the table plane [m].
        options: NLP settings.
    """

    def __init__(self, robot: Robot, table_z_m: float, options: OptimizerOptions | None = None):
        self.robot = robot
        self.table_z_m = table_z_m
        self.options = options or OptimizerOptions()
        self._problems: dict[ProblemShape, _Problem] = {}
        # One thread at a time in this optimizer's solvers (see planner.symbolic).
        self._solve_lock = threading.Lock()
        self.builds = 0
        self.solves = 0

    def bodies(self, shape: ProblemShape) -> list[str]:
        """Names of the bodies whose margins are parameters, in order."""
        return self._problem(shape).bodies

    def _spheres(self, shape: ProblemShape) -> list[Sphere]:
        spheres = arm_spheres(self.robot)
        if shape.carrying:
            spheres += attached_spheres(
                self.robot, shape.carried_radius_m, shape.carried_height_m
            )
        return spheres

    def _problem(self, shape: ProblemShape) -> _Problem:
        problem = self._problems.get(shape)
        if problem is None:
            # Building is CasADi construction: one thread in the process at a time.
            with CASADI_LOCK:
                problem = self._problems.get(shape)
                if problem is None:
                    start = time.perf_counter()
                    problem = self._problems[shape] = self._build(shape)
                    self.builds += 1
                    log.info("built NLP %s in %.0f ms", shape,
                             1e3 * (time.perf_counter() - start))
        return problem

    def _build(self, shape: ProblemShape) -> _Problem:
        robot, opts = self.robot, self.options
        dof, knots, slots = robot.dof, opts.knots, shape.totem_slots
        spheres = self._spheres(shape)
        bodies = list(dict.fromkeys(s.body for s in spheres))
        objects = 1 + slots  # the table, then the totem slots

        x = ca.SX.sym("q", (knots + 1) * dof)
        q = [x[k * dof : (k + 1) * dof] for k in range(knots + 1)]
        q_start = ca.SX.sym("q_start", dof)
        goal = ca.SX.sym("goal", dof)
        totem_xy = ca.SX.sym("totem_xy", 2 * max(slots, 1))
        totem_rh = ca.SX.sym("totem_rh", 2 * max(slots, 1))
        margin = ca.SX.sym("margin", len(bodies) * objects)
        p = ca.vertcat(q_start, goal, totem_xy, totem_rh, margin)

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
        for k in range(knots):
            add(q[k + 1] - q[k], -opts.max_step_rad, opts.max_step_rad)
        if shape.goal is GoalKind.JOINTS:
            add(q[knots] - goal, 0.0, 0.0)
        else:
            tip = frames_casadi(robot, q[knots])[-1][:3, 3]
            add(tip - goal[:3], -opts.goal_tol_m, opts.goal_tol_m)
            # Pointing down: q2 + q3 + q4 = 0 mod 2 pi; goal[3] says which turn.
            add(q[knots][1] + q[knots][2] + q[knots][3] - goal[3], 0.0, 0.0)

        near_table = _can_reach_table(robot, spheres, self.table_z_m)
        distance_start = sum(e.numel() for e in g)
        pairs: list[tuple[str, int]] = []
        for config in q[1:]:
            centres = sphere_centres(robot, config, spheres)
            for sphere, centre in zip(spheres, centres, strict=True):
                b = bodies.index(sphere.body)
                if near_table[spheres.index(sphere)]:
                    add(
                        centre[2] - sphere.radius_m - self.table_z_m
                        - margin[b * objects],
                        0.0, ca.inf,
                    )
                    pairs.append((sphere.body, 0))
                for m in range(slots if sphere.frame > 0 else 0):
                    d = cylinder_distance(
                        centre, sphere.radius_m, totem_xy[2 * m : 2 * m + 2],
                        totem_rh[2 * m], totem_rh[2 * m + 1] + self.table_z_m,
                    )
                    add(d - margin[b * objects + 1 + m], 0.0, ca.inf)
                    pairs.append((sphere.body, 1 + m))
        distance_stop = sum(e.numel() for e in g)

        nlp = {"x": x, "p": p, "f": cost, "g": ca.vertcat(*g)}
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
                "ipopt.acceptable_tol": 1e-4,
                "ipopt.constr_viol_tol": 1e-7,
                "ipopt.mu_strategy": "adaptive",
            },
        )
        lbx = np.tile(robot.lower, knots + 1)
        ubx = np.tile(robot.upper, knots + 1)
        return _Problem(
            solver, lbx, ubx, np.array(lbg), np.array(ubg), bodies,
            slice(distance_start, distance_stop), pairs,
        )

    def solve(
        self,
        shape: ProblemShape,
        q_start: np.ndarray,
        goal: np.ndarray,
        seed: np.ndarray,
        totems_xyrh: np.ndarray,
        margins: np.ndarray,
    ) -> Solution:
        """Solve the transfer NLP from one seed.

        Args:
            shape: The problem's shape.
            q_start: Start configuration, shape (dof,) [rad].
            goal: Goal joints, shape (dof,) [rad], or for a DOWN goal the tool
                position [m] and the pitch sum q2 + q3 + q4 (0 or 2 pi), (4,).
            seed: Initial knots, shape (K + 1, dof) [rad].
            totems_xyrh: Per slot x, y, radius, height, shape (slots, 4) [m].
            margins: Required clearance per (body, object), shape
                (len(bodies), 1 + slots) [m]; object 0 is the table.

        Returns:
            The solution, feasible or not (``success``).
        """
        problem = self._problem(shape)
        knots, dof, slots = self.options.knots, self.robot.dof, shape.totem_slots
        if seed.shape != (knots + 1, dof):
            raise InvalidInput("seed", f"must have shape {(knots + 1, dof)}, got {seed.shape}")
        xy = np.full((max(slots, 1), 2), FAR_AWAY_M)
        rh = np.full((max(slots, 1), 2), 0.01)
        if slots:
            xy[:slots] = totems_xyrh[:, :2]
            rh[:slots] = totems_xyrh[:, 2:]
        goal_vector = np.zeros(dof)
        goal_vector[: len(goal)] = goal
        p = np.concatenate([q_start, goal_vector, xy.ravel(), rh.ravel(), margins.ravel()])
        lbx, ubx = problem.lbx.copy(), problem.ubx.copy()
        lbx[:dof] = ubx[:dof] = q_start
        with self._solve_lock:
            started = time.perf_counter()
            self.solves += 1
            result = problem.solver(
                x0=np.clip(seed.ravel(), lbx, ubx), p=p, lbx=lbx, ubx=ubx,
                lbg=problem.lbg, ubg=problem.ubg,
            )
            solve_ms = 1e3 * (time.perf_counter() - started)
            stats = problem.solver.stats()
        g = np.array(result["g"]).ravel()
        violation = max(
            float(np.max(problem.lbg - g, initial=0.0)),
            float(np.max(g - problem.ubg, initial=0.0)),
        )
        distances = g[problem.distance_index]
        return Solution(
            q=np.array(result["x"]).reshape(knots + 1, dof),
            success=bool(stats["success"]) or violation < 1e-6,
            status=str(stats["return_status"]),
            cost=float(result["f"]),
            min_model_distance_m=float(distances.min()) if distances.size else np.inf,
            solve_ms=solve_ms,
            iterations=int(stats.get("iter_count", 0)),
        )
