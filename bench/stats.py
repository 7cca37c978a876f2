"""Summary statistics of a benchmark's samples, one definition for every suite."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["summary"]


def summary(values: Iterable[float]) -> dict[str, float | None]:
    """Median, 95th percentile, minimum, maximum and count of the finite values
    (all None, n = 0, when there are none)."""
    finite = [float(v) for v in values if np.isfinite(v)]
    if not finite:
        return {"median": None, "p95": None, "min": None, "max": None, "n": 0}
    return {"median": float(np.median(finite)), "p95": float(np.percentile(finite, 95)),
            "min": float(np.min(finite)), "max": float(np.max(finite)), "n": len(finite)}
