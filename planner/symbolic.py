"""CasADi expressions of the arm, and the one lock every CasADi build takes.

CasADi releases the GIL inside its calls (measured: a Python thread counted
at full speed through a 1.6 s symbolic ``mtimes``), and its symbolic core is
not thread-safe: expression nodes, shared constants and function
construction use plain reference counts and caches. Two threads building at
once corrupt the heap (``armplan serve`` died with ``malloc(): unaligned
fastbin chunk detected``; ``tests/planner/test_symbolic_threads.py``
reproduces it). So, in this process:

- every construction of CasADi expressions, Functions or solvers happens
  inside :data:`CASADI_LOCK` (:func:`fk_casadi` and
  :class:`~planner.optimize.TrajectoryOptimizer` take it; callers of
  :func:`frames_casadi` must hold it);
- a built solver is called by one thread at a time (each
  :class:`~planner.optimize.TrajectoryOptimizer` serializes its own solves).
  Measured: concurrent solves of *one* IPOPT instance crash (3 of 3 runs);
  concurrent solves of *distinct* instances, with a third thread building,
  gave results identical to serial ones in 1,032 plans.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import casadi as ca

from scenes.kinematics import frame_chain
from scenes.model import Robot

__all__ = ["CASADI_LOCK", "fk_casadi", "frames_casadi"]

CASADI_LOCK = threading.RLock()
"""Held while anything builds CasADi expressions, Functions or solvers."""


def frames_casadi(robot: Robot, q: Any) -> list[Any]:
    """All frames of the chain as CasADi 4x4 expressions of ``q`` (SX or MX).

    The caller holds :data:`CASADI_LOCK`.
    """
    cos_q = [ca.cos(q[i]) for i in range(robot.dof)]
    sin_q = [ca.sin(q[i]) for i in range(robot.dof)]
    return [_casadi_matrix(t) for t in frame_chain(robot, cos_q, sin_q)]


def fk_casadi(robot: Robot) -> Callable[..., Any]:
    """A CasADi Function ``q (dof) -> T (4x4)`` of the tool pose."""
    with CASADI_LOCK:
        q = ca.SX.sym("q", robot.dof)
        return ca.Function("fk", [q], [frames_casadi(robot, q)[-1]], ["q"], ["T"])


def _casadi_matrix(transform: list[list[Any]]) -> Any:
    rows = [ca.horzcat(*row) for row in transform]
    return ca.vertcat(*rows, ca.horzcat(0.0, 0.0, 0.0, 1.0))
