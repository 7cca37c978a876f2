"""Typed errors of the collision package, each carrying its data."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from scenes.exceptions import InvalidInput, InvalidWorld

__all__ = ["InvalidWorld", "UnknownCollisionName"]


class UnknownCollisionName(InvalidInput):
    """An allowed contact names a body or object the checker does not know.

    Rejected rather than ignored: a misspelt allowed contact would otherwise
    silently allow nothing, or (worse) hide which pair was meant.

    Attributes:
        unknown: The unknown name.
        known: The names that exist (link names, ``table``,
            ``grasped_totem``; totems are ``totem(i,j)``).
    """

    code = "unknown_collision_name"

    def __init__(self, name: str, known: Iterable[str]) -> None:
        self.unknown, self.known = name, sorted(known)
        super().__init__(
            "allowed", f"{name!r} is not a collision name; known: {self.known} and totem(i,j)"
        )

    def detail(self) -> dict[str, Any]:
        return {"name": self.unknown, "known": self.known}
