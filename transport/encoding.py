"""JSON encoding: every message, and a plan's reply parts where it is planned.

Light on imports (orjson and numpy): a planner worker process imports it to
encode its result's trajectory itself (:func:`encode_plan`), so that the
service's own process, one GIL for every request, only puts those bytes
into the reply (:attr:`EncodedPlan.trajectory`, an ``orjson.Fragment``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson

__all__ = ["EncodedPlan", "dumps", "encode_plan"]


def dumps(message: Any) -> bytes:
    """Encode a message as compact JSON, finite numbers only (NaN and
    infinity become null), numpy arrays and scalars as numbers. orjson:
    a pick-and-place reply (211 kB) in 0.24 ms, against 7.8 ms with the
    standard library's encoder."""
    return orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS)


@dataclass(frozen=True)
class EncodedPlan:
    """A planned motion as the service replies it."""

    trajectory_json: bytes
    """The trajectory message, encoded."""
    grasps: tuple[dict[str, Any], ...]
    q_end: np.ndarray
    """Where the motion ends [rad]: a chained task's next start."""

    @property
    def trajectory(self) -> orjson.Fragment:
        """The trajectory, for a message that :func:`dumps` encodes."""
        return orjson.Fragment(self.trajectory_json)


def encode_plan(result: Any) -> EncodedPlan:
    """A planner's result ready for a reply: what the service reads of a
    :class:`~planner.plan.PlanResult` (its ``trajectory`` and ``grasps``)."""
    trajectory = result.trajectory
    return EncodedPlan(dumps(trajectory.to_json()), tuple(result.grasps),
                       np.array(trajectory.q[-1], dtype=float))
