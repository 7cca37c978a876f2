"""Strict reading of TOML tables: every key known, typed and checked.

Each reader names the file and the dotted key in the error it raises, so a
user sees ``lab.toml: grasp.height_m: must be > 0`` rather than a traceback.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any

from scenes.exceptions import ConfigError

__all__ = ["Table", "load_toml", "recording"]

_RECORD: ContextVar[dict[tuple[str, str], dict[str, Any]] | None] = ContextVar(
    "toml_record", default=None)


@contextmanager
def recording() -> Iterator[dict[tuple[str, str], dict[str, Any]]]:
    """Every key the readers ask for while the block runs, by (file name,
    dotted key with array indices as ``[]``): its kind, range and default. The file
    reference (:mod:`scenes.reference`) is made from this, so the documented
    keys are the ones the loaders read."""
    record: dict[tuple[str, str], dict[str, Any]] = {}
    token = _RECORD.set(record)
    try:
        yield record
    finally:
        _RECORD.reset(token)


def load_toml(path: Path) -> Table:
    """Parse a TOML file into a checked :class:`Table`."""
    try:
        with path.open("rb") as stream:
            data = tomllib.load(stream)
    except FileNotFoundError:
        raise ConfigError(str(path), "<file>", "no such file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ConfigError(str(path), "<file>", f"not valid TOML: {error}") from None
    return Table(data, str(path), "")


class Table:
    """A TOML table whose keys are consumed one by one and then closed.

    ``close()`` raises for every key that no reader asked for, so a typo in a
    file is an error rather than a silently ignored setting.
    """

    def __init__(self, data: dict[str, Any], file: str, path: str) -> None:
        self._data, self.file, self.path = data, file, path
        self._seen: set[str] = set()

    def _key(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, reason: str) -> ConfigError:
        """A :class:`ConfigError` for ``key`` of this table."""
        return ConfigError(self.file, self._key(key), reason)

    def _note(self, key: str, kind: str, default: Any = None, **limits: Any) -> None:
        record = _RECORD.get()
        if record is not None:
            dotted = re.sub(r"\[\d+\]", "[]", self._key(key))
            record.setdefault((Path(self.file).name, dotted),
                              {"kind": kind, "default": default, **limits})

    def _raw(self, key: str, default: Any) -> Any:
        self._seen.add(key)
        if key in self._data:
            return self._data[key]
        if default is _REQUIRED:
            raise self.error(key, "missing")
        return default

    def has(self, key: str) -> bool:
        """Whether ``key`` is present."""
        return key in self._data

    def string(self, key: str, default: Any = None) -> str:
        self._note(key, "string", default)
        value = self._raw(key, _REQUIRED if default is None else default)
        if not isinstance(value, str) or not value:
            raise self.error(key, f"must be a non-empty string, got {value!r}")
        return value

    def integer(
        self, key: str, lo: int | None = None, hi: int | None = None, default: Any = None
    ) -> int:
        self._note(key, "integer", default, lo=lo, hi=hi)
        value = self._raw(key, _REQUIRED if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, got {value!r}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise self.error(key, f"must be in [{lo}, {hi}], got {value}")
        return value

    def number(
        self,
        key: str,
        lo: float | None = None,
        hi: float | None = None,
        positive: bool = False,
        default: Any = None,
    ) -> float:
        self._note(key, "number", default, lo=lo, hi=hi, positive=positive)
        value = self._raw(key, _REQUIRED if default is None else default)
        return self._check_number(key, value, lo, hi, positive)

    def optional_number(
        self, key: str, lo: float | None = None, hi: float | None = None, positive: bool = False
    ) -> float | None:
        """A number that may be left out: None then, and the caller derives
        it from other keys (the reference says so)."""
        self._note(key, "number", DERIVED, lo=lo, hi=hi, positive=positive)
        if not self.has(key):
            return None
        return self._check_number(key, self._raw(key, _REQUIRED), lo, hi, positive)

    def _check_number(
        self, key: str, value: Any, lo: float | None, hi: float | None, positive: bool
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, f"must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {value}")
        if positive and value <= 0.0:
            raise self.error(key, f"must be > 0, got {value}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise self.error(key, f"must be in [{lo}, {hi}], got {value}")
        return value

    def vector(self, key: str, length: int) -> tuple[float, ...]:
        self._note(key, f"{length} numbers")
        value = self._raw(key, _REQUIRED)
        if not isinstance(value, list) or len(value) != length:
            raise self.error(key, f"must be a list of {length} numbers, got {value!r}")
        return tuple(self._check_number(key, v, None, None, False) for v in value)

    def strings(self, key: str) -> tuple[str, ...]:
        """A non-empty list of distinct non-empty strings."""
        self._note(key, "list of names")
        value = self._raw(key, _REQUIRED)
        if (not isinstance(value, list) or not value
                or not all(isinstance(v, str) and v for v in value)
                or len(set(value)) != len(value)):
            raise self.error(key, f"must be a list of distinct names, got {value!r}")
        return tuple(value)

    def int_pair(self, key: str) -> tuple[int, int]:
        self._note(key, "2 integers")
        value = self._raw(key, _REQUIRED)
        if (
            not isinstance(value, list)
            or len(value) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
        ):
            raise self.error(key, f"must be a pair of integers, got {value!r}")
        return int(value[0]), int(value[1])

    def table(self, key: str) -> Table:
        self._note(key, "table")
        value = self._raw(key, _REQUIRED)
        if not isinstance(value, dict):
            raise self.error(key, "must be a table")
        return Table(value, self.file, self._key(key))

    def tables(self, key: str, required: bool = True) -> Iterator[Table]:
        self._note(key, "array of tables", None if required else "none")
        value = self._raw(key, _REQUIRED if required else [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.error(key, "must be an array of tables")
        for index, item in enumerate(value):
            yield Table(item, self.file, f"{self._key(key)}[{index}]")

    def close(self) -> None:
        """Reject every key no reader consumed."""
        unknown = sorted(set(self._data) - self._seen)
        if unknown:
            raise self.error(unknown[0], "unknown key")


_REQUIRED = object()
DERIVED = "derived"
"""The reference's default of an optional number (:meth:`Table.optional_number`)."""
