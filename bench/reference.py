"""A fixed CPU workload, timed in the process that measures armplan, so
that a speed figure can be stated as a multiple of it: the machine's speed
and load move both alike and cancel out of the ratio, which a slowdown of
armplan's own code does not.

The workload mixes what armplan's hot paths spend their time on: small
dense linear algebra through numpy (the checker's and the timing's
vectorised arithmetic) and interpreted Python (the pipeline's glue). It
uses none of armplan's code, so a change there cannot move it.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

__all__ = ["Meter", "cpu_s", "reference_cpu_s"]

T = TypeVar("T")

REPEATS = 7
"""Timings of the workload whose median is the reference."""


def _workload() -> float:
    rng = np.random.default_rng(0)
    a = rng.standard_normal((40, 40)) + 40.0 * np.eye(40)
    b = rng.standard_normal((40, 8))
    total = 0.0
    for _ in range(900):
        total += float(np.linalg.solve(a, b).sum())
        b = np.tanh(b + 0.01)
    counts: dict[int, int] = {}
    for i in range(180_000):
        counts[i % 97] = counts.get(i % 97, 0) + i
    return total + sum(counts.values())


def cpu_s() -> float:
    """This process's CPU time [s] (user + system, every thread)."""
    return time.process_time()


def reference_cpu_s(repeats: int = REPEATS) -> float:
    """The workload's median CPU time in this process [s]."""
    samples = []
    for _ in range(repeats):
        started = cpu_s()
        _workload()
        samples.append(cpu_s() - started)
    return statistics.median(samples)


class Meter:
    """Times calls in CPU time, against the reference workload timed when
    the meter is made and again when its ratio is asked for: the calls'
    median CPU time over the references' median. (Not interleaved call by
    call: the reference would leave the caches cold for the call after it.)"""

    def __init__(self, repeats: int = 3) -> None:
        self.repeats = repeats
        self.cpu_s: list[float] = []
        self.references_s = [reference_cpu_s(1) for _ in range(repeats)]

    def time(self, call: Callable[..., T], *args: Any) -> T:
        """``call(*args)``, its CPU time kept."""
        started = cpu_s()
        out = call(*args)
        self.cpu_s.append(cpu_s() - started)
        return out

    def median_ratio(self) -> float | None:
        """The calls' median CPU time over the reference's (None: no call)."""
        if not self.cpu_s:
            return None
        self.references_s += [reference_cpu_s(1) for _ in range(self.repeats)]
        return statistics.median(self.cpu_s) / statistics.median(self.references_s)


if __name__ == "__main__":
    print(f"reference workload: {1e3 * reference_cpu_s():.2f} ms of CPU")
