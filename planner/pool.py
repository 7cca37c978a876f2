"""Planner worker processes: plans on every core, outside one process's GIL.

CasADi construction is one thread at a time in a process (:mod:`planner.symbolic`),
and a plan's Python parts hold the GIL: two planning threads in one process
reach 1.2x one thread's rate. A :class:`PlannerPool` keeps one
:class:`~planner.plan.Planner` in each of its worker processes instead, each
loading its NLPs from the shared cache (:mod:`planner.nlp_cache`) at start,
and forwards a call (``plan_to_cell``, ``plan_to_joints``, ``pick_and_place``,
``place``) to whichever worker is free. Arguments and results are pickled;
an :class:`~scenes.exceptions.ArmplanError` raised in a worker arrives whole.

Workers are forked from a forkserver that imported the planner once (safe
beside a caller's threads: Zenoh's, a GUI's), so a worker starts in
milliseconds. A worker that dies (killed, out of memory) fails the calls it
had as :class:`PlannerCrashed`, and the pool starts afresh for the next call.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import select
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from scenes.exceptions import ReasonError
from scenes.scene import Scene

__all__ = ["PRELOAD_CARRYING_ENV", "PRELOAD_SCENE_ENV", "PlannerCrashed", "PlannerPool",
           "process_pool", "start_forkserver"]

log = logging.getLogger(__name__)

METHODS = frozenset({"plan_to_cell", "plan_to_joints", "pick_and_place", "place"})
"""The planner's methods a pool forwards."""


class PlannerCrashed(ReasonError):
    """A planner worker process died during the call (it is replaced)."""

    code = "planner_crashed"
    template = "the planner worker process died: {reason}"


PRELOAD = ["planner.plan", "planner.batch", "planner.preload"]
"""What the forkserver imports once, for every worker it forks."""
PRELOAD_SCENE_ENV = "ARMPLAN_PRELOAD_SCENE"
"""A scene file whose planner the forkserver builds once (its IK map and
NLPs loaded, :mod:`planner.preload`): every worker forked from it starts
with them."""
PRELOAD_CARRYING_ENV = "ARMPLAN_PRELOAD_CARRYING"
"""Set: the preloaded planner loads the carrying NLPs too, and every
solver (the service's first request that needs IPOPT does not wait)."""


def start_forkserver(scene_file: str | os.PathLike[str] | None = None,
                     carrying: bool = False) -> None:
    """Start the forkserver now, so that its imports (0.5 s) run while this
    process does its own; :func:`process_pool` then forks from it. With
    ``scene_file`` it also builds that scene's planner once, for every
    worker (the NLP loads, 0.2 s per shape, otherwise run in each): the
    NLPs of moves that carry nothing, and with ``carrying`` the rest."""
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(PRELOAD)
    from multiprocessing import forkserver

    settings = {} if scene_file is None else {PRELOAD_SCENE_ENV: str(scene_file)}
    if scene_file is not None and carrying:
        settings[PRELOAD_CARRYING_ENV] = "1"
    os.environ.update(settings)  # the forkserver's environment, only
    try:
        forkserver.ensure_running()
    finally:
        for name in settings:
            os.environ.pop(name, None)


def process_pool(workers: int, initializer: Callable[..., None],
                 initargs: Sequence[Any]) -> ProcessPoolExecutor:
    """A process pool whose workers fork from a forkserver that has the
    planner imported: safe when the caller has threads, and quick to start.
    Each worker ends when the calling process does, however it ends."""
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(PRELOAD)
    return ProcessPoolExecutor(workers, mp_context=context, initializer=_start_worker,
                               initargs=(os.getpid(), initializer, tuple(initargs)))


def _start_worker(owner: int, initializer: Callable[..., None], initargs: tuple[Any, ...]
                  ) -> None:
    _exit_with(owner)
    initializer(*initargs)


def _exit_with(owner: int) -> None:
    """End this worker when process ``owner`` ends. A worker forked by the
    forkserver is not the owner's child, and it holds both ends of its own
    task queue: killed with SIGKILL, the owner would leave it (and the
    forkserver, which lives while a worker does) waiting for ever."""
    try:
        handle = os.pidfd_open(owner)
    except (AttributeError, OSError):  # no pidfd (not Linux 5.3+): poll the pid
        handle = None

    def watch() -> None:
        if handle is not None:
            select.select([handle], [], [])  # readable once the owner has ended
        else:
            while _alive(owner):
                time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, name="owner-watch", daemon=True).start()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# --- the worker side (module state of each worker process) -------------------

_WORKER: dict[str, Any] = {}


def _init_worker(scene: Scene, factory: Callable[[Scene], Any], warm: bool,
                 log_level: int, turn: Any) -> None:
    """Pool initializer: this worker's planner, warmed up if asked. A failure
    is kept and raised by every call, so the caller sees what went wrong
    (an initializer that raises only breaks the pool, without a reason).

    Workers warm up one at a time (``turn``, a lock they share): the first
    is ready sooner than if all loaded at once (4 NLP loads in 1.5 s alone,
    1.9 s beside another worker's, measured), and it serves meanwhile."""
    logging.basicConfig(level=log_level,
                        format="%(asctime)s %(levelname)s %(name)s[%(process)d]: %(message)s")
    try:
        from planner.plan import Planner
        from planner.preload import preloaded

        planner = (preloaded(scene) if factory is Planner else None) or factory(scene)
        if warm:
            with turn:
                planner.warm_up()
        _WORKER["planner"] = planner
    except BaseException as error:  # kept, raised by every call
        log.exception("planner worker failed to start")
        _WORKER["failed"] = error


def _worker_planner() -> Any:
    if "failed" in _WORKER:
        raise _WORKER["failed"]
    return _WORKER["planner"]


def _ready() -> int:
    """Nothing but the worker's start-up; its process id."""
    _worker_planner()
    return os.getpid()


def _call(method: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
    return getattr(_worker_planner(), method)(*args, **kwargs)


# --- the caller side ----------------------------------------------------------


class PlannerPool:
    """Worker processes, each with its own planner for ``scene``.

    Args:
        scene: The scene every worker plans in (pickled to each).
        workers: Worker processes.
        warm_up: Each worker warms its planner up (loads or builds its
            NLPs, plans once) when it starts.
        factory: Makes a worker's planner from the scene; a module-level
            callable (it is pickled by name). Default: :class:`Planner`.
    """

    def __init__(self, scene: Scene, workers: int, warm_up: bool = True,
                 factory: Callable[[Scene], Any] | None = None) -> None:
        if workers < 1:
            from scenes.exceptions import InvalidInput

            raise InvalidInput("workers", f"must be at least 1, got {workers}")
        if factory is None:
            from planner.plan import Planner

            factory = Planner
        self.scene, self.workers = scene, workers
        turn = multiprocessing.get_context("forkserver").Lock()
        self._initargs = (scene, factory, warm_up, logging.getLogger().getEffectiveLevel(), turn)
        self._lock = threading.Lock()
        self._executor = self._new_executor()
        self.restarts = 0
        """Times the pool started afresh after a worker died."""

    def _new_executor(self) -> ProcessPoolExecutor:
        return process_pool(self.workers, _init_worker, self._initargs)

    def start(self, timeout_s: float = 180.0) -> None:
        """Start every worker; return once one is ready (the others finish
        starting in the background, their failures logged).

        Raises:
            ArmplanError or Exception: The first worker's start-up failed.
        """
        futures = [self._submit(_ready)[1] for _ in range(self.workers)]

        def report(future: Future[int]) -> None:
            if not future.cancelled() and future.exception() is not None:
                log.error("a planner worker failed to start: %s", future.exception())

        for future in futures[1:]:
            future.add_done_callback(report)
        futures[0].result(timeout=timeout_s)

    def _submit(self, function: Callable[..., Any], *args: Any
                ) -> tuple[ProcessPoolExecutor, Future[Any]]:
        with self._lock:
            executor = self._executor
            try:
                return executor, executor.submit(function, *args)
            except BrokenProcessPool:
                executor = self._restart(executor)
                return executor, executor.submit(function, *args)

    def _restart(self, broken: ProcessPoolExecutor) -> ProcessPoolExecutor:
        """A new executor in place of ``broken`` (under ``_lock``), unless
        another call replaced it already."""
        if self._executor is broken:
            broken.shutdown(wait=False, cancel_futures=True)
            self._executor = self._new_executor()
            self.restarts += 1
            log.error("a planner worker died: the worker pool started again")
        return self._executor

    def call(self, method: str, *args: Any, **kwargs: Any) -> Any:
        """``Planner.<method>(*args, **kwargs)`` in a free worker; its result.

        Raises:
            ArmplanError: What the planner raised, or :class:`PlannerCrashed`.
        """
        if method not in METHODS:
            raise AttributeError(f"a planner pool does not forward {method!r}")
        executor, future = self._submit(_call, method, args, kwargs)
        try:
            return future.result()
        except BrokenProcessPool as error:
            with self._lock:
                self._restart(executor)
            raise PlannerCrashed(str(error) or "killed") from None
        finally:
            # The planner's error is the future's, and its traceback holds
            # this frame: without this, error, frame and future form a cycle
            # that keeps the caller's objects (a Zenoh query) until the GC.
            del future

    # The planner's motions, as Planner has them.
    def plan_to_cell(self, *args: Any, **kwargs: Any) -> Any:
        return self.call("plan_to_cell", *args, **kwargs)

    def plan_to_joints(self, *args: Any, **kwargs: Any) -> Any:
        return self.call("plan_to_joints", *args, **kwargs)

    def pick_and_place(self, *args: Any, **kwargs: Any) -> Any:
        return self.call("pick_and_place", *args, **kwargs)

    def place(self, *args: Any, **kwargs: Any) -> Any:
        return self.call("place", *args, **kwargs)

    def pids(self) -> list[int]:
        """The worker processes' ids (those started so far)."""
        processes = getattr(self._executor, "_processes", None) or {}
        return sorted(processes)

    def close(self) -> None:
        with self._lock:
            self._executor.shutdown(wait=True, cancel_futures=True)

