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
]


class ArmplanError(Exception):
    """Base class of every error armplan raises on purpose."""

    code: str = "error"

    def detail(self) -> dict[str, Any]:
        """The error's data as JSON values (overridden where there is data)."""
        return {}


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
