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
import pickle
import select
import signal
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing.connection import Connection
from typing import Any

from planner.preload import PRELOAD_CARRYING_ENV, PRELOAD_SCENE_ENV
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


def start_forkserver(scene_file: str | os.PathLike[str] | None = None,
                     carrying: bool = False) -> None:
    """Start the forkserver now, so that its imports (0.5 s) run while this
    process does its own; :func:`process_pool` then forks from it. With
    ``scene_file`` it also builds that scene's planner once, for every
    worker (the NLP loads, 0.2 s per shape, otherwise run in each): the
    NLPs of moves that carry nothing, and with ``carrying`` the rest."""
    _context()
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


def _context() -> Any:
    """The forkserver context, its server importing the planner once."""
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(PRELOAD)
    return context


def process_pool(workers: int, initializer: Callable[..., None],
                 initargs: Sequence[Any]) -> ProcessPoolExecutor:
    """A process pool whose workers fork from a forkserver that has the
    planner imported: safe when the caller has threads, and quick to start.
    Each worker ends when the calling process does, however it ends."""
    return ProcessPoolExecutor(workers, mp_context=_context(), initializer=_start_worker,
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
    """This worker's planner, warmed up if asked. A failure is kept and
    raised by every call, so the caller sees what went wrong.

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


def _serve(conn: Connection, owner: int, initargs: tuple[Any, ...]) -> None:
    """A worker process: start its planner, say how that went, then answer
    ``(method, args, kwargs, then)`` requests on ``conn`` until the caller
    closes it: ``then(planner.method(*args, **kwargs))``, or the method's
    result alone when ``then`` is None. Each answer is ``(True, result)``
    or ``(False, exception)``."""
    # Ctrl-C reaches the whole process group; the owner decides when a
    # worker ends (it closes the pipe), so a plan is never cut in half.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with(owner)
    _init_worker(*initargs)
    failed = _WORKER.get("failed")
    conn.send_bytes(_answer(True, os.getpid()) if failed is None else _answer(False, failed))
    while True:
        try:
            request = conn.recv_bytes()
        except (EOFError, OSError):  # the caller closed the pool
            return
        try:
            method, args, kwargs, then = pickle.loads(request)
            result = getattr(_worker_planner(), method)(*args, **kwargs)
            answer = _answer(True, result if then is None else then(result))
        except BaseException as error:
            answer = _answer(False, error)
        conn.send_bytes(answer)


def _answer(ok: bool, value: Any) -> bytes:
    """A worker's answer, pickled; one that cannot be is answered with why."""
    try:
        return pickle.dumps((ok, value), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as error:
        return pickle.dumps((False, RuntimeError(
            f"the planner's {'result' if ok else 'error'} could not be sent back: "
            f"{type(error).__name__}: {error} ({type(value).__name__})")))


# --- the caller side ----------------------------------------------------------


class _Worker:
    """One worker process and this side of its pipe."""

    STARTING, IDLE, BUSY = "starting", "idle", "busy"

    def __init__(self, index: int, initargs: tuple[Any, ...]) -> None:
        context = _context()
        self.conn, there = context.Pipe(duplex=True)
        self.process = context.Process(target=_serve, args=(there, os.getpid(), initargs),
                                       name=f"armplan-planner-{index}", daemon=True)
        self.process.start()
        there.close()
        self.state = _Worker.STARTING
        # Readable once the process has exited, zombie or not. The sentinel
        # only becomes readable once the forkserver has reaped it.
        try:
            self._pidfd: int | None = os.pidfd_open(self.process.pid)
        except (AttributeError, OSError):  # no pidfd (not Linux 5.3+): the sentinel alone
            self._pidfd = None

    def exited(self) -> bool:
        """The process has ended (one system call)."""
        handles = [self.process.sentinel] + ([] if self._pidfd is None else [self._pidfd])
        return bool(select.select(handles, [], [], 0)[0])

    def died(self) -> str:
        """Why the process ended (it has, or is about to: its pipe closed)."""
        self.process.join(1.0)
        code = self.process.exitcode
        if code is None:
            return "its pipe closed"
        return f"killed by signal {-code}" if code < 0 else f"exit code {code}"

    def end(self) -> None:
        """Close the pipe (an idle worker then exits) and reap the process."""
        if self.state != _Worker.IDLE:
            self.process.terminate()
        self.conn.close()
        self.process.join(5.0)
        if self.process.exitcode is None:
            self.process.kill()
            self.process.join(5.0)
        if self._pidfd is not None:
            os.close(self._pidfd)
            self._pidfd = None


class PlannerPool:
    """Worker processes, each with its own planner for ``scene``.

    Each worker has a pipe of its own. A call takes a free worker, writes
    its request to the pipe and waits on the answer in the calling thread:
    no thread in between, so a request costs this process about a pickle
    each way. (A :class:`~concurrent.futures.ProcessPoolExecutor` hands
    every call through two more threads: the planner service's process
    spent 2.7 ms of CPU a request with one under load, 1.9-2.2 ms with
    this, measured.)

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
        turn = _context().Lock()
        self._initargs = (scene, factory, warm_up, logging.getLogger().getEffectiveLevel(), turn)
        self._changed = threading.Condition()
        self._closed = False
        self._first_start: tuple[bool, Any] | None = None
        """The first start-up a worker reported: (True, pid) or (False, error)."""
        self._start_failures = 0
        self._failure = ""
        self.restarts = 0
        """Times a worker was started again after one died."""
        self._slots: list[_Worker | None] = [self._spawn(i) for i in range(workers)]

    def _spawn(self, index: int) -> _Worker:
        worker = _Worker(index, self._initargs)
        threading.Thread(target=self._await_start, args=(index, worker),
                         name=f"planner-start-{index}", daemon=True).start()
        return worker

    def _start_again(self, index: int) -> None:
        """A new worker in slot ``index``, in place of one that died (under ``_changed``)."""
        self._slots[index] = self._spawn(index)
        self.restarts += 1

    def _await_start(self, index: int, worker: _Worker) -> None:
        """Wait for a new worker's start-up (its first message), then make it free."""
        try:
            outcome = pickle.loads(worker.conn.recv_bytes())
        except (EOFError, OSError):
            with self._changed:
                if self._closed:
                    return
                self._failure = f"a planner worker died while starting ({worker.died()})"
                log.error("%s", self._failure)
                self._start_failures += 1
                if self._slots[index] is worker:
                    self._slots[index] = None  # started again by the next call
                self._changed.notify_all()
            return
        if not outcome[0]:
            log.error("a planner worker failed to start: %s", outcome[1])
        with self._changed:
            if self._first_start is None:
                self._first_start = outcome
            if worker.state == _Worker.STARTING:
                worker.state = _Worker.IDLE
            self._changed.notify_all()

    def start(self, timeout_s: float = 180.0) -> None:
        """Return once a worker is ready (the others finish starting in the
        background, their failures logged).

        Raises:
            ArmplanError or Exception: The first worker to finish starting failed.
            PlannerCrashed: A worker died while starting.
            TimeoutError: None was ready in ``timeout_s``.
        """
        with self._changed:
            failures = self._start_failures
            if not self._changed.wait_for(
                    lambda: self._first_start is not None or self._start_failures != failures,
                    timeout_s):
                raise TimeoutError(f"no planner worker was ready in {timeout_s:.0f} s")
            if self._first_start is None:
                raise PlannerCrashed(self._failure)
            ok, value = self._first_start
        if not ok:
            raise value

    def _checkout(self) -> _Worker:
        """A free worker, now busy (waits for one; starts any that died)."""
        with self._changed:
            failures = self._start_failures
            while True:
                if self._closed:
                    raise PlannerCrashed("the planner pool is closed")
                for index, worker in enumerate(self._slots):
                    if worker is None or worker.state != _Worker.IDLE:
                        continue
                    if worker.exited():  # died while free: no call of ours was in it
                        log.error("a free planner worker died (%s): another one started",
                                  worker.died())
                        worker.end()
                        self._start_again(index)
                        continue
                    worker.state = _Worker.BUSY
                    return worker
                if self._start_failures != failures:
                    raise PlannerCrashed(self._failure)
                for index, worker in enumerate(self._slots):
                    if worker is None:
                        self._start_again(index)
                self._changed.wait()

    def _checkin(self, worker: _Worker) -> None:
        with self._changed:
            worker.state = _Worker.IDLE
            closed = self._closed
            self._changed.notify()
        if closed:
            worker.end()

    def _replace(self, worker: _Worker) -> str:
        """A worker died (or its pipe can no longer be trusted): end it and
        start another in its place. Why it ended."""
        why = worker.died()
        worker.state = _Worker.BUSY
        worker.end()
        with self._changed:
            if not self._closed:
                self._start_again(self._slots.index(worker))
                log.error("a planner worker died (%s): another one started", why)
        return why

    def call(self, method: str, *args: Any, **kwargs: Any) -> Any:
        """``Planner.<method>(*args, **kwargs)`` in a free worker; its result.

        Raises:
            ArmplanError: What the planner raised, or :class:`PlannerCrashed`.
        """
        return self.call_then(None, method, *args, **kwargs)

    def call_then(self, then: Callable[[Any], Any] | None, method: str, *args: Any,
                  **kwargs: Any) -> Any:
        """``then(Planner.<method>(*args, **kwargs))``, both in a free worker
        (``then`` is a module-level callable: it is pickled by name). What
        the caller would do with the result at once runs in the worker's
        process, not under this process's GIL.

        Raises:
            ArmplanError: What the planner or ``then`` raised, or
                :class:`PlannerCrashed`.
        """
        if method not in METHODS:
            raise AttributeError(f"a planner pool does not forward {method!r}")
        request = pickle.dumps((method, args, kwargs, then), protocol=pickle.HIGHEST_PROTOCOL)
        worker = self._checkout()
        try:
            worker.conn.send_bytes(request)
            answer = worker.conn.recv_bytes()
        except (EOFError, OSError):
            raise PlannerCrashed(self._replace(worker)) from None
        except BaseException:  # interrupted mid-message: the pipe is out of step
            self._replace(worker)
            raise
        self._checkin(worker)
        ok, value = pickle.loads(answer)
        if ok:
            return value
        try:
            raise value
        finally:
            # The error's traceback holds this frame: without this, error and
            # frame form a cycle that keeps the caller's objects (a Zenoh
            # query) until the garbage collector runs.
            del value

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
        """The worker processes' ids."""
        with self._changed:
            return sorted(w.process.pid for w in self._slots if w is not None)

    def close(self) -> None:
        """End every worker: a free one at once, a busy one when its call ends."""
        with self._changed:
            self._closed = True
            idle = [w for w in self._slots if w is not None and w.state != _Worker.BUSY]
            self._changed.notify_all()
        for worker in idle:
            worker.end()
