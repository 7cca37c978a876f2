"""Built NLPs kept on disk, so that a process loads what another one built.

Building a transfer NLP (the CasADi expressions, then IPOPT's derivative
functions) takes about a second per problem shape; loading its CasADi
serialization takes about half that. An entry is keyed by everything that
fixes the NLP: the robot model, the table height, the optimizer's options,
the problem shape, the fold window's clearance, the CasADi version and the
source text of the modules that build it, so a change to any of them is a
new key. Stale entries are never read; a store keeps the ``KEEP`` most
recently used entries and removes the rest (each is about 16 MB).

An entry is one ``.npz`` file: the serialized solver, and apart from it
the two functions the seed's certificate evaluates (the constraints with
their Jacobian, the cost's gradient: a third of the deserializing, and all
a process needs until IPOPT has to run), each uncompressed (inflating cost
35 ms of each 0.2 s load) with its CRC-32, and the problem's bounds and
indices. It is written atomically (a
temporary file renamed into place), and read only when its format, key and
checksum all match: a truncated, corrupt or foreign file is logged, removed
and rebuilt, never handed to CasADi's deserializer (which may crash the
process on bad input instead of raising).

The directory: ``$ARMPLAN_CACHE_DIR`` when set (empty or ``off``: no
cache), else ``$XDG_CACHE_HOME/armplan/nlp`` (default ``~/.cache``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["CACHE_ENV", "NlpCache"]

log = logging.getLogger(__name__)

CACHE_ENV = "ARMPLAN_CACHE_DIR"
KEEP = 24
"""Entries a cache directory keeps: six sets of the four shapes."""
FORMAT = 3
"""Raised when the entry layout changes."""
_SOURCES = ("planner/optimize.py", "planner/spheres.py", "planner/symbolic.py",
            "collision/pairs.py", "collision/geometry.py", "collision/distance.py",
            "scenes/kinematics.py", "scenes/model.py")
"""The modules whose code decides what an NLP is."""


def _source_digest() -> str:
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for name in _SOURCES:
        digest.update(name.encode())
        digest.update((root / name).read_bytes())
    return digest.hexdigest()


class NlpCache:
    """A directory of built NLPs.

    Args:
        directory: Where entries live; None: no cache (every NLP is built).
    """

    def __init__(self, directory: Path | str | None) -> None:
        self.directory = None if directory is None else Path(directory)
        self.loads = 0  # entries read (a solver read after its certificate is a second)
        self.stores = 0
        self.rejected = 0

    @classmethod
    def default(cls) -> NlpCache:
        """The user's cache directory, or the one ``$ARMPLAN_CACHE_DIR`` names."""
        configured = os.environ.get(CACHE_ENV)
        if configured is not None:
            return cls(None if configured.strip() in ("", "off") else Path(configured))
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        return cls(Path(base) / "armplan" / "nlp")

    def key(self, **parts: str) -> str:
        """The key of an NLP described by ``parts`` (plus the building code)."""
        import casadi

        described = {**parts, "casadi": casadi.__version__, "source": _source_digest(),
                     "format": str(FORMAT)}
        return hashlib.sha256(json.dumps(described, sort_keys=True).encode()).hexdigest()[:32]

    def _path(self, key: str) -> Path:
        assert self.directory is not None
        return self.directory / f"{key}.npz"

    def _prune(self) -> None:
        """Remove all but the KEEP most recently stored or loaded entries
        (stale keys pile up as the code or the options change)."""
        assert self.directory is not None
        entries = sorted(self.directory.glob("*.npz"), key=lambda p: p.stat().st_mtime,
                         reverse=True)
        for old in entries[KEEP:]:
            old.unlink(missing_ok=True)

    def store(self, key: str, functions: dict[str, str], arrays: dict[str, Any]) -> None:
        """Keep a built NLP under ``key``: its serialized functions by name
        (the solver, and the functions a certificate evaluates without it),
        and its arrays (atomically; a failure to write is logged, never
        raised: the cache only saves time)."""
        if self.directory is None:
            return
        blobs = {name: serialized.encode() for name, serialized in functions.items()}
        path = self._path(key)
        temporary = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            np.savez(temporary, format=np.array(FORMAT), key=np.array(key),
                     **{f"crc32_{name}": np.array(zlib.crc32(blob), dtype=np.int64)
                        for name, blob in blobs.items()},
                     **{f"function_{name}": np.frombuffer(blob, dtype=np.uint8)
                        for name, blob in blobs.items()}, **arrays)
            os.replace(temporary, path)
            self.stores += 1
            self._prune()
        except OSError as error:
            log.warning("could not keep the NLP in %s: %s", self.directory, error)
            temporary.unlink(missing_ok=True)

    def load(self, key: str, functions: tuple[str, ...]
             ) -> tuple[dict[str, str], dict[str, np.ndarray]] | None:
        """The serialized ``functions`` and the arrays stored under ``key``
        (only what is asked for is read), or None (no cache, no entry, or an
        entry that failed a check: then removed)."""
        if self.directory is None:
            return None
        path = self._path(key)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as entry:
                if int(entry["format"]) != FORMAT or str(entry["key"]) != key:
                    raise ValueError("another format or key")
                arrays = {name: entry[name] for name in entry.files
                          if not name.startswith(("function_", "crc32_"))
                          and name not in ("format", "key")}
                serialized = {}
                for name in functions:
                    blob = entry[f"function_{name}"].tobytes()
                    if zlib.crc32(blob) != int(entry[f"crc32_{name}"]):
                        raise ValueError(f"checksum mismatch in {name}")
                    serialized[name] = blob.decode()
        except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile, zlib.error,
                UnicodeDecodeError) as error:
            self.rejected += 1
            log.warning("NLP cache entry %s is unusable (%s): rebuilding it", path, error)
            path.unlink(missing_ok=True)
            return None
        self.loads += 1
        path.touch()  # recently used: the last to be pruned
        return serialized, arrays
