"""The time-parameterized trajectory: what the planner produces and the
driver executes, and its JSON form (the message schema's ``trajectory``).

SI units: t [s], q [rad], qd [rad/s], qdd [rad/s^2].
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scenes.exceptions import InvalidInput

__all__ = ["TRAJECTORY_VERSION", "GripperEvent", "Segment", "Trajectory", "trajectory_object"]

TRAJECTORY_VERSION = 1
GRIPPER_ACTIONS = ("open", "close")


@dataclass(frozen=True)
class GripperEvent:
    """Open or close the gripper at time ``t_s`` (the arm holds still).

    A ``close`` on an object names its width: the driver closes a little
    inside it (under the gripper's torque limit) and then checks the grasp;
    without a width it closes fully (nothing is expected between the fingers).
    """

    t_s: float
    action: str
    width_m: float | None = None


@dataclass(frozen=True)
class Segment:
    """A named part of the motion, ``t0_s`` to ``t1_s``."""

    name: str
    t0_s: float
    t1_s: float


@dataclass(frozen=True)
class Trajectory:
    """Joint trajectory sampled on a time grid.

    Attributes:
        joint_names: One name per joint.
        t: Sample times, shape (N,) [s], strictly increasing, t[0] = 0.
        q: Positions, shape (N, dof) [rad].
        qd: Velocities, shape (N, dof) [rad/s].
        qdd: Accelerations, shape (N, dof) [rad/s^2].
        gripper: Gripper events in time order.
        segments: Named parts of the motion.
        min_clearance_m: Smallest verified distance to the world (the table
            and the standing totems) [m].
        clearance: Where the smallest distances are: ``world`` and ``self``
            (between the arm's own bodies and the totem it carries), each
            ``{distance_m, link, object, t_s}``.
        timing_ms: Planning time per stage [ms].
    """

    joint_names: tuple[str, ...]
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    gripper: tuple[GripperEvent, ...] = ()
    segments: tuple[Segment, ...] = ()
    min_clearance_m: float = math.inf
    clearance: dict[str, dict[str, Any]] = field(default_factory=dict)
    timing_ms: dict[str, float] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of the message schema (plain lists, SI units)."""
        return {
            "version": TRAJECTORY_VERSION,
            "joint_names": list(self.joint_names),
            "t": self.t.tolist(),
            "q": self.q.tolist(),
            "qd": self.qd.tolist(),
            "qdd": self.qdd.tolist(),
            "gripper": [{"t": e.t_s, "action": e.action}
                        | ({} if e.width_m is None else {"width_m": e.width_m})
                        for e in self.gripper],
            "segments": [{"name": s.name, "t0": s.t0_s, "t1": s.t1_s} for s in self.segments],
            "min_clearance_m": (
                None if math.isinf(self.min_clearance_m) else self.min_clearance_m
            ),
            "clearance": {k: dict(v) for k, v in self.clearance.items()},
            "timing_ms": dict(self.timing_ms),
        }

    @classmethod
    def from_json(cls, data: Any) -> Trajectory:
        """Parse and check the shape of a trajectory object.

        Only the form is checked here (keys, shapes, finite numbers, time
        increasing); limits are the executor's business.

        Raises:
            InvalidInput: Naming the field and what is wrong with it.
        """
        if not isinstance(data, dict):
            raise InvalidInput("trajectory", "must be a JSON object")
        version = data.get("version", TRAJECTORY_VERSION)
        if version != TRAJECTORY_VERSION:
            raise InvalidInput("version", f"unsupported {version!r}, expected 1")
        names = data.get("joint_names")
        if not isinstance(names, list) or not names or not all(
            isinstance(n, str) for n in names
        ):
            raise InvalidInput("joint_names", "must be a non-empty list of strings")
        t = _array(data, "t", (None,))
        n = t.shape[0]
        if n < 2:
            raise InvalidInput("t", "needs at least two samples")
        if np.any(np.diff(t) <= 0.0):
            index = int(np.argmax(np.diff(t) <= 0.0))
            raise InvalidInput("t", f"must increase strictly (sample {index + 1})")
        arrays = {k: _array(data, k, (n, len(names))) for k in ("q", "qd", "qdd")}
        events = []
        for index, item in enumerate(data.get("gripper", [])):
            width = item.get("width_m") if isinstance(item, dict) else None
            if (
                not isinstance(item, dict)
                or item.get("action") not in GRIPPER_ACTIONS
                or not _finite_number(item.get("t"))
                or (width is not None and not (_finite_number(width) and 0.0 < width < 1.0))
            ):
                raise InvalidInput(
                    f"gripper[{index}]",
                    "must be {t: number, action: open|close, width_m?: (0, 1) m}",
                )
            events.append(GripperEvent(float(item["t"]), item["action"],
                                       None if width is None else float(width)))
        segments = []
        for index, item in enumerate(data.get("segments", [])):
            if not isinstance(item, dict) or not isinstance(item.get("name"), str) or not (
                _finite_number(item.get("t0")) and _finite_number(item.get("t1"))
            ):
                raise InvalidInput(f"segments[{index}]", "must be {name, t0, t1}")
            segments.append(Segment(item["name"], float(item["t0"]), float(item["t1"])))
        clearance = data.get("min_clearance_m")
        places = data.get("clearance")
        places = ({str(k): dict(v) for k, v in places.items() if isinstance(v, dict)}
                  if isinstance(places, dict) else {})
        return cls(
            joint_names=tuple(names),
            t=t,
            gripper=tuple(sorted(events, key=lambda e: e.t_s)),
            segments=tuple(segments),
            min_clearance_m=float(clearance) if _finite_number(clearance) else math.inf,
            clearance=places,
            timing_ms={
                str(k): float(v)
                for k, v in (data.get("timing_ms") or {}).items()
                if _finite_number(v)
            },
            **arrays,
        )


def trajectory_object(data: Any) -> Any:
    """A trajectory's JSON object as it is, or the one a plan reply holds
    under ``trajectory`` (anything else as it is, for the caller to reject)."""
    if (isinstance(data, dict) and "joint_names" not in data
            and isinstance(data.get("trajectory"), dict)):
        return data["trajectory"]
    return data


def trajectory_of(data: Any) -> Trajectory:
    """A trajectory object, or a plan reply holding one under ``trajectory``."""
    return Trajectory.from_json(trajectory_object(data))


def load_trajectory(path: str | Path, option: str = "trajectory") -> Trajectory:
    """Read a trajectory file (``armplan plan --json`` output, or a plan reply).

    Raises:
        InvalidInput: Named after ``option``: unreadable, not JSON, or malformed.
    """
    try:
        data = json.loads(Path(path).read_text())
    except OSError as error:
        raise InvalidInput(option, f"cannot read {path}: {error.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InvalidInput(option, f"{path} is not JSON: {error}") from None
    return trajectory_of(data)


def _finite_number(value: Any) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # a JSON integer beyond any float
        return False


def _array(data: dict[str, Any], key: str, shape: tuple[int | None, ...]) -> np.ndarray:
    if key not in data:
        raise InvalidInput(key, "missing")
    try:
        array = np.asarray(data[key], dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InvalidInput(key, "must be numbers") from None
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape, strict=True)
    ):
        raise InvalidInput(key, f"must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidInput(key, "must be finite (no NaN or inf)")
    return array
