"""The base of armplan's typed errors, and the errors of its robot and scene files.

Every error has a stable ``code`` that the transport edge maps to an error
reply, and ``detail()`` with the error's data as plain JSON values.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = [
    "ArmplanError",
    "CellOutOfGrid",
    "ConfigError",
    "InvalidInput",
    "InvalidWorld",
    "ReasonError",
    "TotemNotAvailable",
    "UnknownTotem",
    "WorldConflict",
]


class ArmplanError(Exception):
    """Base class of every error armplan raises on purpose."""

    code: str = "error"

    def detail(self) -> dict[str, Any]:
        """The error's data as JSON values (overridden where there is data)."""
        return {}

    def reply_detail(self) -> dict[str, Any]:
        """``detail()``, with the context :meth:`within` gave, if any: what
        an error reply and ``--json`` carry."""
        context = self.__dict__.get("context")
        return {**self.detail(), "context": context} if context else self.detail()

    def within(self, context: str) -> ArmplanError:
        """The same error, its message led by ``context`` (which cell, which
        part of a task), kept in ``context`` for the error reply."""
        return _restore(type(self), (f"{context}: {self}",),
                        {**self.__dict__, "context": context})

    def __reduce__(self):  # type: ignore[no-untyped-def]
        # Pickled as its class, message and attributes, never by calling
        # __init__ again (whose arguments differ by class): an error raised
        # in a worker process arrives whole.
        return (_restore, (type(self), self.args, self.__dict__.copy()))


class ReasonError(ArmplanError):
    """An error whose one datum is why (``reason``), its message
    ``template`` with the reason filled in."""

    template = "{reason}"

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(self.template.format(reason=reason))

    def detail(self) -> dict[str, Any]:
        return {"reason": self.reason}


def _restore(cls: type[ArmplanError], args: tuple[Any, ...],
             state: dict[str, Any]) -> ArmplanError:
    error = cls.__new__(cls)
    error.args = args
    error.__dict__.update(state)
    return error


class ConfigError(ArmplanError):
    """A robot, scene or service file is malformed.

    Attributes:
        file: The file.
        key: Dotted path of the offending key (``joints[2].lower_rad``).
        reason: What is wrong with it.
    """

    code = "bad_config"

    def __init__(self, file: str, key: str, reason: str) -> None:
        self.file, self.key, self.reason = file, key, reason
        super().__init__(f"{file}: {key}: {reason}")

    def detail(self) -> dict[str, Any]:
        return {"file": self.file, "key": self.key, "reason": self.reason}


class InvalidInput(ArmplanError, ValueError):
    """A request value is malformed: wrong shape, NaN, inf or wrong type.

    Attributes:
        name: Which input.
        reason: What is wrong with it.
    """

    code = "invalid_input"

    def __init__(self, name: str, reason: str) -> None:
        self.name, self.reason = name, reason
        super().__init__(f"{name}: {reason}")

    def detail(self) -> dict[str, Any]:
        return {"name": self.name, "reason": self.reason}


class CellOutOfGrid(InvalidInput):
    """A grid cell outside the table."""

    code = "cell_out_of_grid"

    def __init__(self, cell: Sequence[int], rows: int, cols: int) -> None:
        self.cell, self.rows, self.cols = tuple(cell), rows, cols
        super().__init__("cell", f"{self.cell} is outside 1..{rows} x 1..{cols}")

    def detail(self) -> dict[str, Any]:
        return {"cell": list(self.cell), "rows": self.rows, "cols": self.cols}


class InvalidWorld(InvalidInput):
    """A world state that cannot exist (two totems in one cell, ...).

    Attributes:
        field: Which part of the world state.
        reason: What is wrong with it.
    """

    code = "invalid_world"

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        super().__init__(f"world.{field}", reason)

    def detail(self) -> dict[str, Any]:
        return {"field": self.field, "reason": self.reason}


class WorldConflict(ArmplanError):
    """A world edit made against a revision that is no longer current.

    Attributes:
        expected: The revision the writer read.
        current: The revision the service holds.
    """

    code = "conflict"

    def __init__(self, expected: int, current: int) -> None:
        self.expected, self.current = expected, current
        super().__init__(
            f"the world changed: the edit expected revision {expected}, it is at {current}; "
            "get the world again and retry"
        )

    def detail(self) -> dict[str, Any]:
        return {"expected_revision": self.expected, "revision": self.current}


class UnknownTotem(InvalidInput):
    """A request names a totem id the world does not hold."""

    code = "unknown_totem"

    def __init__(self, totem_id: str, known: Sequence[str]) -> None:
        self.totem_id, self.known = totem_id, sorted(known)
        super().__init__("totem", f"no totem {totem_id!r} in the world; known: {self.known}")

    def detail(self) -> dict[str, Any]:
        return {"totem": self.totem_id, "known": self.known}


class TotemNotAvailable(ArmplanError):
    """A pick of a totem whose place the service does not know for sure
    (``unknown`` after an aborted execution, ``moving`` while one runs)."""

    code = "totem_not_available"

    def __init__(self, totem_id: str, status: str) -> None:
        self.totem_id, self.status = totem_id, status
        advice = ("put the world with its true place first" if status == "unknown"
                  else "wait for the running execution to finish")
        super().__init__(f"totem {totem_id!r} is {status}: {advice}")

    def detail(self) -> dict[str, Any]:
        return {"totem": self.totem_id, "status": self.status}
