"""The collision checker: clearance of a configuration, and of a whole path.

A path is checked at its samples and between them: each step is subdivided
so that no point of the arm (or of the carried totem) moves more than
``CheckerOptions.max_step_m`` from one checked sample to the next. The
displacement of any point over a straight joint-space step dq is at most

    sum_j |dq_j| * R_j,

where R_j, the lever arm of joint j, bounds the distance from joint j's
axis to any collision point it moves: the chain's link offsets from
joint j's origin to the body's frame plus the farthest point of the body
in that frame (its radius included). The bound holds for every point along
the way, not only at the end, so between two consecutive checked samples
every point stays within max_step_m / 2 of where it is at the nearer one.
Hence, anywhere between checked samples, a pair of an arm body and the
world is at least the smaller sampled distance minus max_step_m / 2 apart,
and a pair of two moving bodies (self-collision, carried totem vs arm) at
least that minus max_step_m. With the defaults (margin 5 mm, step 2 mm) a
passing path keeps 4 mm from the world and 3 mm between links along the
straight joint interpolation of its samples.

Distances are computed in numpy (closed forms and an exact golden-section
search, :mod:`collision.distance`), all samples at once; FCL computes only
the pairs without an exact form here (:mod:`collision.blocks`).
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from collision.blocks import Hit, PairPlan, Posed, build_blocks, resolve, resolve_groups
from collision.constants import DEFAULT_MAX_STEP_M
from collision.exceptions import UnknownCollisionName
from collision.geometry import (
    GRASPED_TOTEM,
    TABLE,
    Body,
    FclModel,
    TableBox,
    arm_bodies,
    carried_ends,
    carried_totem_body,
    lever_arms,
    pose_bodies,
)
from collision.pairs import (
    carried_excluded_links,
    excluded_self_pairs,
    mounted_on_table,
    self_collision_pairs,
)
from collision.world import WorldState
from scenes.exceptions import InvalidInput
from scenes.kinematics import frames as chain_frames
from scenes.model import validate_configuration
from scenes.scene import Scene, Totem

__all__ = [
    "CheckerOptions",
    "Clearance",
    "CollisionChecker",
    "PathCheck",
    "PathPoint",
    "WorldState",
]

logger = logging.getLogger(__name__)

Allowed = Iterable[tuple[str, str]]
_TOTEM_NAME = re.compile(r"totem\(\d+,\d+\)")
_PLAN_CACHE = 256


@dataclass(frozen=True)
class CheckerOptions:
    """Options of :class:`CollisionChecker`.

    Attributes:
        max_step_m: Bound on the displacement of any point of the arm or
            the carried totem between consecutive checked samples of a
            path [m].
    """

    max_step_m: float = DEFAULT_MAX_STEP_M

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_step_m) and self.max_step_m > 0.0):
            raise InvalidInput("max_step_m", f"must be a positive length, got {self.max_step_m}")


@dataclass(frozen=True)
class Clearance:
    """The smallest signed distance over the checked pairs of a configuration.

    Attributes:
        distance_m: [m]; 0 or negative when in contact; inf when no pair
            is checked at all.
        link: The arm body (or ``grasped_totem``) of the closest pair.
        obj: The other body or object of the pair.
    """

    distance_m: float
    link: str
    obj: str


@dataclass(frozen=True)
class PathPoint:
    """A place along a path and the pair whose distance is reported there.

    Attributes:
        index: The path sample at or before the place (the step it is in).
        s: Path parameter in [0, 1] by sample index: (index + fraction of
            the step) / (N - 1).
        link: Arm body (or ``grasped_totem``).
        obj: The other body or object.
        distance_m: Signed distance of the pair there [m].
        q_rad: The configuration there, length dof [rad].
    """

    index: int
    s: float
    link: str
    obj: str
    distance_m: float
    q_rad: tuple[float, ...]


@dataclass(frozen=True)
class PathCheck:
    """The verdict on a path.

    Attributes:
        collision_free: Every checked pair is at least ``margin_m`` apart
            at every checked sample.
        margin_m: The margin used [m].
        first_contact: The first place closer than the margin, None if free.
        min_clearance: Where the smallest distance occurs (None only if no
            pair is checked).
        samples_checked: Number of configurations checked (path samples
            and the ones in between).
        max_step_m: The largest displacement bound of any point between
            consecutive checked samples [m] (at most the option's).
        min_world: The smallest distance to the world: the table and the
            standing totems (the arm's and the carried totem's).
        min_self: The smallest distance between the arm's own bodies and the
            totem it carries.
    """

    collision_free: bool
    margin_m: float
    first_contact: PathPoint | None
    min_clearance: PathPoint | None
    samples_checked: int
    max_step_m: float
    min_world: PathPoint | None = None
    min_self: PathPoint | None = None


def is_world(obj: str) -> bool:
    """Whether a checked pair's object is the world (the table, a standing
    totem), not the arm itself or the totem it carries."""
    return obj == TABLE or obj.startswith("totem(")


class CollisionChecker:
    """Checks configurations and paths of a scene's robot against a world.

    FCL objects and the self-collision pair list are built once per
    checker; the checked pairs of a (world, allowed contacts) are built
    once and cached.
    """

    def __init__(self, scene: Scene, options: CheckerOptions | None = None) -> None:
        self.scene = scene
        self.robot = scene.robot
        self.options = options or CheckerOptions()
        self.table = TableBox.from_scene(scene)
        self.bodies: tuple[Body, ...] = arm_bodies(self.robot)
        self.link_names = [b.name for b in self.bodies]
        clash = {TABLE, GRASPED_TOTEM} & set(self.link_names)
        if clash or any(_TOTEM_NAME.fullmatch(n) for n in self.link_names):
            raise InvalidInput("robot.collision", f"link names clash with object names: {clash}")
        self.radius = np.array([b.radius_m for b in self.bodies])
        self._static = np.array([b.frame == 0 for b in self.bodies])
        self.self_pairs = self_collision_pairs(self.robot)
        self.excluded_pairs = excluded_self_pairs(self.robot)
        self._mounted = mounted_on_table(self.robot, self.table)
        self._carried_excluded = carried_excluded_links(self.robot)
        self.fcl = FclModel(scene)
        self._scene_allowed = frozenset((c.link, c.obj) for c in scene.allowed_contacts)
        self._plans: dict[tuple[WorldState, frozenset[tuple[str, str]]], PairPlan] = {}

    # -- public API ---------------------------------------------------------

    def clearance(
        self, q: np.ndarray, world: WorldState, allowed: Allowed = frozenset()
    ) -> Clearance:
        """The smallest signed distance over the checked pairs at ``q``.

        Args:
            q: Configuration, shape (dof,) [rad].
            world: Totems and the task's grasped/carried totem.
            allowed: Extra (link, object) pairs to skip, besides the
                scene's allowed contacts (either order).

        Raises:
            InvalidInput: ``q`` malformed. UnknownCollisionName: ``allowed``
                names something that does not exist.
        """
        q = validate_configuration(self.robot, q)
        plan = self._plan(world, allowed)
        posed = self._pose(q[None], world)
        _, minimum = resolve(build_blocks(posed, plan, self.table, None), None)
        if minimum is None:
            return Clearance(math.inf, "", "")
        link, obj = plan.names[minimum.pair]
        return Clearance(minimum.distance_m, link, obj)

    def pair_distances(
        self, q: np.ndarray, world: WorldState, allowed: Allowed = frozenset()
    ) -> dict[tuple[str, str], float]:
        """Signed distance of every checked pair at ``q`` [m], by (link, object)."""
        q = validate_configuration(self.robot, q)
        plan = self._plan(world, allowed)
        blocks = build_blocks(self._pose(q[None], world), plan, self.table, None, cull=False)
        out: dict[tuple[str, str], float] = {}
        for block in blocks:
            values = block.exact(np.arange(len(block.rows)))
            for pair, value in zip(block.pairs, values, strict=True):
                out[plan.names[int(pair)]] = float(value)
        return out

    def fcl_pair_distances(
        self, q: np.ndarray, world: WorldState, allowed: Allowed = frozenset()
    ) -> dict[tuple[str, str], float]:
        """FCL's signed distance of every checked pair at ``q`` [m].

        The reference the numpy distances are tested against; libccd's GJK
        overestimates capsule-cylinder and capsule-box distances by up to
        ~0.3 mm, so this is for cross-checks, not for decisions.
        """
        q = validate_configuration(self.robot, q)
        plan = self._plan(world, allowed)
        self.fcl.pose(chain_frames(self.robot, q), world.standing(), world.attached)
        return {(a, b): self.fcl.distance(a, b) for a, b in plan.names}

    def check_path(
        self,
        q_path: np.ndarray,
        world: WorldState,
        allowed: Allowed = frozenset(),
        margin: float | None = None,
    ) -> PathCheck:
        """Check a path at its samples and between them.

        Args:
            q_path: Joint-space samples, shape (N, dof) [rad], N >= 1; the
                motion between samples is the straight joint interpolation.
            world: Totems and the task's grasped/carried totem (fixed along
                the path).
            allowed: Extra (link, object) pairs to skip (either order).
            margin: Distances below it are contacts [m]; default the
                scene's clearance.

        Returns:
            The verdict, with the first contact and the minimum clearance.

        Raises:
            InvalidInput: ``q_path`` or ``margin`` malformed.
            UnknownCollisionName: ``allowed`` names something unknown.
        """
        q_path = self._validate_path(q_path)
        margin = float(self.scene.clearance_m if margin is None else margin)
        if not math.isfinite(margin):
            raise InvalidInput("margin", f"must be finite, got {margin}")
        plan = self._plan(world, allowed)
        q_dense, index, s, step_m = self.densify(q_path, world.attached)
        group = np.array([0 if is_world(obj) else 1 for _, obj in plan.names], dtype=int)
        first, (nearest_world, nearest_self) = resolve_groups(
            build_blocks(self._pose(q_dense, world), plan, self.table, margin), margin,
            group, 2,
        )
        found = [h for h in (nearest_world, nearest_self) if h is not None]
        minimum = min(found, key=lambda h: h.distance_m) if found else None

        def point(hit: Hit | None) -> PathPoint | None:
            if hit is None:
                return None
            link, obj = plan.names[hit.pair]
            q_hit = tuple(float(v) for v in q_dense[hit.row])
            return PathPoint(
                int(index[hit.row]), float(s[hit.row]), link, obj, hit.distance_m, q_hit
            )

        result = PathCheck(
            collision_free=first is None,
            margin_m=margin,
            first_contact=point(first),
            min_clearance=point(minimum),
            samples_checked=len(q_dense),
            max_step_m=step_m,
            min_world=point(nearest_world),
            min_self=point(nearest_self),
        )
        if first is not None:
            logger.debug("contact %s", result.first_contact)
        return result

    def contacts(
        self,
        q_path: np.ndarray,
        world: WorldState,
        allowed: Allowed = frozenset(),
        margin: float | None = None,
        most: int = 16,
    ) -> list[PathPoint]:
        """Every pair closer than the margin somewhere along the path: its
        first such place, in the order found (at most ``most`` pairs).

        The path is checked again with each pair found allowed, until it
        passes: a free path costs one check, a path with n violated pairs
        n + 1.
        """
        found: list[PathPoint] = []
        skip = set(allowed)
        while len(found) < most:
            check = self.check_path(q_path, world, frozenset(skip), margin)
            if check.first_contact is None:
                break
            found.append(check.first_contact)
            skip.add((check.first_contact.link, check.first_contact.obj))
        return found

    def lever_arms_m(self, carried: Totem | None = None) -> np.ndarray:
        """R_j: bound on the distance from joint j's axis to what it moves.

        Args:
            carried: The carried totem, which joint j also moves.

        Returns:
            Shape (dof,) [m].
        """
        robot = self.robot
        bodies = list(self.bodies)
        if carried is not None:
            bodies.append(carried_totem_body(robot, carried))
        arms = np.zeros(robot.dof)
        for body in bodies:
            far = max(np.linalg.norm(body.from_m), np.linalg.norm(body.to_m))
            extent = math.hypot(far, body.radius_m) if body.flat_ends else far + body.radius_m
            arms = np.maximum(arms, lever_arms(robot, body.frame, extent))
        return arms

    def densify(
        self, q_path: np.ndarray, carried: Totem | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """The path with each step subdivided to the displacement bound.

        Args:
            q_path: Shape (N, dof) [rad].
            carried: The carried totem (it lengthens the lever arms).

        Returns:
            Dense configurations, shape (M, dof) [rad]; the path sample at
            or before each, shape (M,); its path parameter s, shape (M,);
            and the largest displacement bound between consecutive dense
            samples [m].
        """
        n = len(q_path)
        if n == 1:
            return q_path.copy(), np.zeros(1, int), np.zeros(1), 0.0
        step = np.diff(q_path, axis=0)
        bound = np.abs(step) @ self.lever_arms_m(carried)  # (N - 1,) [m]
        parts = np.maximum(1, np.ceil(bound / self.options.max_step_m)).astype(int)
        index = np.repeat(np.arange(n - 1), parts)
        starts = np.cumsum(parts) - parts
        fraction = (np.arange(parts.sum()) - np.repeat(starts, parts)) / np.repeat(parts, parts)
        q_dense = q_path[index] + fraction[:, None] * step[index]
        q_dense = np.vstack([q_dense, q_path[-1:]])
        s = np.append((index + fraction) / (n - 1), 1.0)
        index = np.append(index, n - 1)
        return q_dense, index, s, float(np.max(bound / parts))

    # -- internals ----------------------------------------------------------

    def _validate_path(self, q_path: object) -> np.ndarray:
        try:
            array = np.asarray(q_path, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInput("q_path", "must be an array of numbers") from None
        if array.ndim != 2 or array.shape[1] != self.robot.dof or len(array) == 0:
            raise InvalidInput(
                "q_path", f"must have shape (N >= 1, {self.robot.dof}), got {array.shape}"
            )
        if not np.all(np.isfinite(array)):
            raise InvalidInput("q_path", "must be finite")
        return array

    def _allowed(self, allowed: Allowed) -> frozenset[tuple[str, str]]:
        pairs = frozenset((str(a), str(b)) for a, b in allowed) | self._scene_allowed
        known = {*self.link_names, TABLE, GRASPED_TOTEM}
        for name in {n for pair in pairs for n in pair}:
            if name not in known and not _TOTEM_NAME.fullmatch(name):
                raise UnknownCollisionName(name, known)
        return pairs | frozenset((b, a) for a, b in pairs)

    def _plan(self, world: WorldState, allowed: Allowed) -> PairPlan:
        allowed_set = self._allowed(allowed)
        key = (world, allowed_set)
        if key not in self._plans:
            if len(self._plans) >= _PLAN_CACHE:
                # A task visits a handful of worlds; forget the oldest.
                del self._plans[next(iter(self._plans))]
            self._plans[key] = self._build_plan(world.validate(self.scene), allowed_set)
        return self._plans[key]

    def _build_plan(self, world: WorldState, allowed: frozenset[tuple[str, str]]) -> PairPlan:
        names: list[tuple[str, str]] = []

        def add(a: str, b: str) -> int:
            if (a, b) in allowed:
                return -1
            names.append((a, b))
            return len(names) - 1

        index = {name: k for k, name in enumerate(self.link_names)}
        self_rows = [(index[a], index[b], add(a, b)) for a, b in self.self_pairs]
        table_rows = [
            (k, add(name, TABLE))
            for k, name in enumerate(self.link_names)
            if name not in self._mounted
        ]
        standing = world.standing()
        totem_names = list(standing)
        totems = [standing[n] for n in totem_names]
        totem_pairs = np.array(
            [[add(link, t) for t in totem_names] for link in self.link_names], dtype=int
        ).reshape(len(self.link_names), len(totems))
        centres = np.array([self.scene.totem_position(t) for t in totems]).reshape(-1, 3)
        plan = PairPlan(
            names=names,
            self_pairs=_rows(self_rows, 3),
            table_pairs=_rows(table_rows, 2),
            totem_pairs=totem_pairs,
            totem_names=totem_names,
            totem_xy=centres[:, :2],
            totem_z=np.column_stack(
                [centres[:, 2], centres[:, 2] + [t.height_m for t in totems]]
            ).reshape(-1, 2),
            totem_radius=np.array([t.radius_m for t in totems]),
        )
        if world.attached is not None:
            plan.carried_radius = float(world.attached.radius_m)
            plan.carried_height = float(world.attached.height_m)
            plan.carried_arm = _rows(
                [
                    (k, add(name, GRASPED_TOTEM))
                    for k, name in enumerate(self.link_names)
                    if name not in self._carried_excluded
                ],
                2,
            )
            plan.carried_table = add(GRASPED_TOTEM, TABLE)
            plan.carried_totems = np.array([add(GRASPED_TOTEM, t) for t in totem_names], dtype=int)
        return plan

    def _pose(self, q: np.ndarray, world: WorldState) -> Posed:
        frames = chain_frames(self.robot, q)
        start, end = pose_bodies(self.bodies, frames)
        posed = Posed(frames, start, end, self.radius, self._static)
        carried = world.attached
        if carried is not None:
            tool = frames[:, -1]
            top, bottom = carried_ends(carried)
            posed.carried_top = tool[:, :3, 3] + tool[:, :3, :3] @ top
            posed.carried_bottom = tool[:, :3, 3] + tool[:, :3, :3] @ bottom
            standing = world.standing()
            posed_row = [-1]

            def fcl_distance(row: int, name: str) -> float:
                if posed_row[0] != row:
                    self.fcl.pose(frames[row], standing, carried)
                    posed_row[0] = row
                return self.fcl.distance(GRASPED_TOTEM, name, signed=False)

            posed.fcl_distance = fcl_distance
        return posed


def _rows(rows: list[tuple[int, ...]], width: int) -> np.ndarray:
    """Index rows whose pair id is not -1 (skipped), shape (P, width)."""
    kept = [r for r in rows if r[-1] >= 0]
    return np.array(kept, dtype=int).reshape(len(kept), width)
