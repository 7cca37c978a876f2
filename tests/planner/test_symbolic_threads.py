"""CasADi's thread rules (planner.symbolic): one builder at a time in the
process, one thread at a time in a solver.

The crash these guard against is a heap corruption that kills the process,
so the stress runs in child processes and the test reads their exit status.
Before the fix the ``solves`` stress died 5 of 5 runs (SIGSEGV or SIGABRT),
and two threads always overlapped inside the NLP build.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from planner.optimize import GoalKind, ProblemShape, TrajectoryOptimizer

REPO = Path(__file__).resolve().parents[2]


def _stress(mode: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-X", "faulthandler", "-m", "tests.planner.casadi_stress", mode],
        cwd=REPO, capture_output=True, text=True, timeout=240,
    )


@pytest.mark.parametrize("mode", ["builds", "solves"])
def test_concurrent_casadi_use_does_not_corrupt_the_heap(mode):
    run = _stress(mode)
    assert run.returncode == 0 and run.stdout.strip() == "ok", (
        f"exit {run.returncode}\n{run.stdout[-2000:]}\n{run.stderr[-4000:]}"
    )


def test_no_two_threads_are_inside_an_nlp_build_at_once(scene, monkeypatch):
    inside, most = [0], [0]
    lock = threading.Lock()
    build = TrajectoryOptimizer._build

    def counted(self, shape):  # type: ignore[no-untyped-def]
        with lock:
            inside[0] += 1
            most[0] = max(most[0], inside[0])
        try:
            time.sleep(0.05)  # widen the window: two unguarded builds always meet
            return build(self, shape)
        finally:
            with lock:
                inside[0] -= 1

    monkeypatch.setattr(TrajectoryOptimizer, "_build", counted)
    shapes = [ProblemShape(False, GoalKind.JOINTS),
              ProblemShape(True, GoalKind.DOWN, 0.015, 0.065),
              ProblemShape(False, GoalKind.JOINTS)]
    optimizers = [TrajectoryOptimizer(scene.robot, scene.table_z_m) for _ in shapes]
    threads = [threading.Thread(target=o.bodies, args=(s,))
               for o, s in zip(optimizers, shapes, strict=True)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert [o.builds for o in optimizers] == [1, 1, 1]
    assert most[0] == 1
