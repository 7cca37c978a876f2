"""Typed errors of the planner (IK, optimization, collision, timing), each
carrying the data a caller needs.

Every error has a stable ``code`` that the transport edge maps to an error
reply, and ``detail()`` with the error's data as plain JSON values; the base
class and the file errors are in :mod:`scenes.exceptions`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from scenes.exceptions import ArmplanError, ReasonError

__all__ = [
    "ApproachNotInPlane",
    "BeyondJointLimits",
    "CollisionNotResolved",
    "FingersDoNotFit",
    "GoalInCollision",
    "NoSolutionFound",
    "OutOfReach",
    "StartInCollision",
    "TimingFailed",
]


class OutOfReach(ArmplanError):
    """The target position is farther or nearer than the arm can reach.

    Attributes:
        position: Target tool position in the base frame [m].
        wrist_distance: Distance from the shoulder to the wrist centre [m].
        reach_min: Smallest reachable wrist distance [m].
        reach_max: Largest reachable wrist distance [m].
    """

    code = "out_of_reach"

    def __init__(
        self,
        position: Sequence[float],
        wrist_distance: float,
        reach_min: float,
        reach_max: float,
    ) -> None:
        self.position = [float(v) for v in position]
        self.wrist_distance = float(wrist_distance)
        self.reach_min, self.reach_max = float(reach_min), float(reach_max)
        side = "too far" if wrist_distance > reach_max else "too close"
        super().__init__(
            f"target {self.position} is {side}: wrist at {wrist_distance:.4f} m "
            f"from the shoulder, reach is [{reach_min:.4f}, {reach_max:.4f}] m"
        )

    def detail(self) -> dict[str, Any]:
        return {
            "position": self.position,
            "wrist_distance_m": self.wrist_distance,
            "reach_min_m": self.reach_min,
            "reach_max_m": self.reach_max,
        }


class ApproachNotInPlane(ArmplanError):
    """The tool's approach axis leaves the arm's vertical plane.

    A 5-DOF arm keeps its tool axis in the vertical plane through the base
    axis and the tool position, so such an orientation cannot be produced.

    Attributes:
        position: Target tool position [m].
        approach: Target tool z axis (unit vector).
        out_of_plane: Component of the approach normal to the plane.
    """

    code = "approach_not_in_plane"

    def __init__(
        self, position: Sequence[float], approach: Sequence[float], out_of_plane: float
    ) -> None:
        self.position = [float(v) for v in position]
        self.approach = [float(v) for v in approach]
        self.out_of_plane = float(out_of_plane)
        super().__init__(
            f"approach {self.approach} at {self.position} leaves the arm's vertical "
            f"plane by {out_of_plane:.3g}: a 5-DOF arm cannot produce it"
        )

    def detail(self) -> dict[str, Any]:
        return {
            "position": self.position,
            "approach": self.approach,
            "out_of_plane": self.out_of_plane,
        }


class BeyondJointLimits(ArmplanError):
    """Every branch that reaches the target violates some joint limit.

    Attributes:
        joint: Name of the violated joint of the branch nearest to its limits.
        value: That joint's value [rad].
        lower: Its lower limit [rad].
        upper: Its upper limit [rad].
        branches: Number of branches tried.
    """

    code = "beyond_joint_limits"

    def __init__(
        self, joint: str, value: float, lower: float, upper: float, branches: int = 1
    ) -> None:
        self.joint, self.value = joint, float(value)
        self.lower, self.upper, self.branches = float(lower), float(upper), branches
        super().__init__(
            f"joint {joint} = {value:.4f} rad is outside [{lower:.4f}, {upper:.4f}] "
            f"(best of {branches} branches)"
        )

    def detail(self) -> dict[str, Any]:
        return {
            "joint": self.joint,
            "value_rad": self.value,
            "lower_rad": self.lower,
            "upper_rad": self.upper,
            "branches": self.branches,
        }


class _ContactError(ArmplanError):
    """A state or motion in contact: which link touched which object."""

    def __init__(self, what: str, link: str, obj: str, distance_m: float) -> None:
        self.link, self.obj, self.distance_m = link, obj, float(distance_m)
        super().__init__(
            f"{what}: {link} is {distance_m * 1e3:.1f} mm from {obj} "
            "(below the clearance margin)"
        )

    def detail(self) -> dict[str, Any]:
        return {"link": self.link, "object": self.obj, "distance_m": self.distance_m}


class StartInCollision(_ContactError):
    """The start configuration is in collision."""

    code = "start_in_collision"

    def __init__(self, link: str, obj: str, distance_m: float) -> None:
        super().__init__("start in collision", link, obj, distance_m)


class GoalInCollision(_ContactError):
    """Every goal configuration is in collision."""

    code = "goal_in_collision"

    def __init__(self, link: str, obj: str, distance_m: float) -> None:
        super().__init__("goal in collision", link, obj, distance_m)


class CollisionNotResolved(_ContactError):
    """The verified trajectory still touches the world after every re-solve.

    Attributes:
        t: Time of the first contact along the path (normalised 0..1).
    """

    code = "collision"

    def __init__(self, link: str, obj: str, distance_m: float, s: float) -> None:
        self.s = float(s)
        super().__init__(f"contact at path parameter {s:.3f}", link, obj, distance_m)

    def detail(self) -> dict[str, Any]:
        return {**super().detail(), "s": self.s}


class NoSolutionFound(ArmplanError):
    """The optimizer found no feasible trajectory from any seed.

    Attributes:
        reason: The solver's last status.
        seeds: Number of seeds tried.
    """

    code = "no_solution"

    def __init__(self, reason: str, seeds: int) -> None:
        self.reason, self.seeds = reason, seeds
        super().__init__(f"no feasible trajectory from {seeds} seeds: {reason}")

    def detail(self) -> dict[str, Any]:
        return {"reason": self.reason, "seeds": self.seeds}


class FingersDoNotFit(ArmplanError):
    """At no wrist roll do the open fingers clear the neighbours of a cell.

    Attributes:
        cell: The cell picked from or placed into.
        neighbour: The totem nearest the fingers at the best roll.
        clearance_m: The fingers' distance to it there [m].
        required_m: The clearance the scene requires [m].
    """

    code = "fingers_do_not_fit"

    def __init__(self, cell: Sequence[int], neighbour: str, clearance_m: float,
                 required_m: float, tilted: bool = False) -> None:
        self.cell = (int(cell[0]), int(cell[1]))
        self.neighbour, self.clearance_m, self.required_m = neighbour, clearance_m, required_m
        how = ("tilted as the cell needs, their roll fixed (closing horizontally), they"
               if tilted else "at every wrist roll they")
        super().__init__(
            f"the open fingers do not fit into cell {self.cell}: {how} "
            f"come within {1e3 * clearance_m:.1f} mm of {neighbour} (at best), "
            f"{1e3 * required_m:.1f} mm required; move that totem first"
        )

    def detail(self) -> dict[str, Any]:
        return {"cell": list(self.cell), "neighbour": self.neighbour,
                "clearance_m": self.clearance_m, "required_m": self.required_m}


class TimingFailed(ReasonError):
    """Time parameterization failed or produced a trajectory over a limit."""

    code = "timing_failed"
    template = "time parameterization failed: {reason}"
