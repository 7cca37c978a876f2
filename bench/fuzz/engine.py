"""The fuzz loop: generate, run, classify (accepted, rejected by code, crash, hang, escape).

A *target* is a generator of inputs plus a function that runs one input
through armplan code. The run's outcome is one of:

- accepted: the function returned (its oracle found nothing wrong); a
  returned string labels the case (``accepted_as``: how the emulator
  answered, say);
- rejected: it raised a typed :class:`planner.exceptions.ArmplanError`
  (counted by ``code``);
- crash: any other exception (a bug: the service would answer ``internal``,
  a driver thread would die);
- escape: the oracle says an input got past validation that should not have
  (the function raises :class:`Escape`);
- hang: one case took longer than ``hang_s`` (measured; a SIGALRM timer
  interrupts Python code that loops, not C code).

Every crash, escape and hang keeps its input (``repr``, cut to 2,000
characters) and traceback, with the first seen per distinct location.
"""

from __future__ import annotations

import collections
import random
import signal
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from scenes.exceptions import ArmplanError

__all__ = ["Escape", "Finding", "Hang", "Stats", "Target", "run_target"]


class Escape(AssertionError):
    """An input got past validation that the oracle says is invalid."""


class Hang(BaseException):
    """Raised by the alarm when one case runs past its time limit."""


@dataclass(frozen=True)
class Target:
    """One fuzz target.

    Attributes:
        name: Short name (``plan_request``).
        generate: One input from a seeded random source.
        run: Runs one input; returns normally, raises ArmplanError or Escape.
        setup: Called once before the first case (load models, etc.).
    """

    name: str
    generate: Callable[[random.Random], Any]
    run: Callable[[Any], Any]
    setup: Callable[[], None] | None = None


@dataclass
class Finding:
    kind: str  # crash | escape | hang
    where: str  # exception type and innermost frame
    input_repr: str
    traceback: str
    count: int = 1


@dataclass
class Stats:
    target: str
    cases: int = 0
    accepted: int = 0
    accepted_as: collections.Counter = field(default_factory=collections.Counter)
    rejected: collections.Counter = field(default_factory=collections.Counter)
    findings: dict[str, Finding] = field(default_factory=dict)
    seconds: float = 0.0
    generator_errors: int = 0
    slowest_s: float = 0.0

    @property
    def crashes(self) -> int:
        return sum(f.count for f in self.findings.values() if f.kind == "crash")

    @property
    def escapes(self) -> int:
        return sum(f.count for f in self.findings.values() if f.kind == "escape")

    @property
    def hangs(self) -> int:
        return sum(f.count for f in self.findings.values() if f.kind == "hang")

    def to_json(self) -> dict[str, Any]:
        return {
            "target": self.target,
            "cases": self.cases,
            "accepted": self.accepted,
            "accepted_as": dict(self.accepted_as.most_common()),
            "rejected": dict(self.rejected.most_common()),
            "crashes": self.crashes,
            "escapes": self.escapes,
            "hangs": self.hangs,
            "seconds": round(self.seconds, 2),
            "generator_errors": self.generator_errors,
            "slowest_case_s": round(self.slowest_s, 4),
            "findings": [
                {"kind": f.kind, "where": f.where, "count": f.count,
                 "input": f.input_repr, "traceback": f.traceback}
                for f in self.findings.values()
            ],
        }


def _where(error: BaseException) -> str:
    frames = traceback.extract_tb(error.__traceback__)
    inner = frames[-1] if frames else None
    place = f"{inner.filename.rsplit('/', 2)[-2:]}:{inner.lineno}" if inner else "?"
    return f"{type(error).__name__} at {place}"


def _on_alarm(signum: int, frame: Any) -> None:
    raise Hang()


def run_target(
    target: Target,
    cases: int,
    seed: int,
    time_budget_s: float | None = None,
    hang_s: float = 5.0,
) -> Stats:
    """Run up to ``cases`` inputs (fewer if ``time_budget_s`` runs out)."""
    rng = random.Random(f"{target.name}:{seed}")
    stats = Stats(target.name)
    if target.setup is not None:
        target.setup()
    use_alarm = hasattr(signal, "setitimer")
    previous = signal.signal(signal.SIGALRM, _on_alarm) if use_alarm else None
    started = time.perf_counter()
    try:
        for _ in range(cases):
            if time_budget_s is not None and time.perf_counter() - started > time_budget_s:
                break
            try:
                value = target.generate(rng)
            except Exception:  # a generator bug must not end the run; counted apart
                stats.generator_errors += 1
                continue
            t0 = time.perf_counter()
            if use_alarm:
                signal.setitimer(signal.ITIMER_REAL, hang_s)
            kind: str | None = None
            error: BaseException | None = None
            result = None
            try:
                result = target.run(value)
            except Hang as caught:
                kind, error = "hang", caught
            except Escape as caught:
                kind, error = "escape", caught
            except ArmplanError as caught:
                stats.rejected[caught.code] += 1
            except Exception as caught:
                kind, error = "crash", caught
            else:
                stats.accepted += 1
                if isinstance(result, str):
                    stats.accepted_as[result] += 1
            finally:
                if use_alarm:
                    signal.setitimer(signal.ITIMER_REAL, 0.0)
            elapsed = time.perf_counter() - t0
            stats.slowest_s = max(stats.slowest_s, elapsed)
            if kind is None and elapsed > hang_s:
                kind, error = "hang", Hang()
            stats.cases += 1
            if kind is not None and error is not None:
                where = f"{kind}: {_where(error)}: {str(error)[:120]}"
                key = f"{kind}: {_where(error)}"
                if key in stats.findings:
                    stats.findings[key].count += 1
                else:
                    stats.findings[key] = Finding(
                        kind, where, repr(value)[:2000],
                        "".join(traceback.format_exception(error))[-3000:],
                    )
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, previous)
    stats.seconds = time.perf_counter() - started
    return stats
