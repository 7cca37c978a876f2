"""The planner service: ``plan``, ``ik``, ``map`` and ``world`` queryables over Zenoh.

What a request may do is told by its key (:mod:`transport.keys`), so that
access control can grant it: ``plan``, ``ik``, ``map`` and ``world`` only
read (a plan request with ``execute`` there, or a world put, is refused
with ``command_key_required``); ``command/plan`` may execute and
``command/world`` may put the world.

Zenoh's thread only takes a query: it is parsed and validated on the
service's intake thread (bounded work per request, :func:`parse_request`),
so a hostile request never holds the thread that takes every other one.
Valid plan requests take a slot of a bounded pool (``busy`` beyond it,
never an unbounded queue) and are served by worker threads, which plan
in worker processes (:class:`~planner.pool.PlannerPool`: one
:class:`~planner.plan.Planner` per process, its NLPs loaded once), so two
cores plan two requests at once. A worker also encodes its plan's
trajectory (:func:`~transport.encoding.encode_plan`): this process, one GIL
for every request, only puts the bytes into the reply. A request may start
``"from": "current"``, the driver's latest published state; with
``"execute": true`` the planner sends the trajectory to the driver's
``command/execute`` queryable and reports its answer (an error reply,
``execution_refused``, when the driver refuses it).

The service owns the world (:mod:`transport.world_store`): every plan is
made against its current revision and names it, picks may name a totem by
id, and an executed pick-and-place moves the totem only once the driver
reports the trajectory finished (:mod:`transport.executions`). A ``tasks``
request runs a chain of pick-and-place tasks, each against the world the
previous one left, publishing each task's end on ``tasks/progress``. No
request can stop the service: every exception becomes an error reply.
Only one planner serves a prefix (:mod:`transport.single`).
"""

from __future__ import annotations

import json
import logging
import secrets
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from collision.world import WorldState
from scenes.exceptions import ArmplanError, InvalidInput, ReasonError
from scenes.model import validate_configuration
from scenes.scene import Scene
from scenes.world import TotemStatus, World, WorldTotem
from transport.config import undeclare_all
from transport.encoding import EncodedPlan, encode_plan
from transport.executions import ExecutionTracker, Pending
from transport.keys import Keys
from transport.messages import (
    VERSION,
    ServiceBusy,
    dumps,
    error_payload,
    parse_request,
)
from transport.single import PlannerAlreadyServing, PlannerClaim
from transport.world_store import WorldFileError, WorldStore

__all__ = [
    "ChainFailed",
    "CommandKeyRequired",
    "DriverUnavailable",
    "ExecutionNotStarted",
    "ExecutionRefused",
    "PlannerService",
    "ServiceOptions",
    "ServiceStartFailed",
    "StaleState",
    "UnknownExecution",
]

log = logging.getLogger(__name__)

JSON = zenoh.Encoding.APPLICATION_JSON


def _finite_array(values: Any, name: str) -> np.ndarray:
    """Numbers from a request as a float array, or InvalidInput."""
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InvalidInput(name, "must be numbers") from None
    if not np.all(np.isfinite(array)):
        raise InvalidInput(name, "must be finite")
    return array


class StaleState(ArmplanError):
    """``from: current`` without a recent driver state."""

    code = "no_current_state"

    def __init__(self, age_s: float | None) -> None:
        self.age_s = age_s
        what = "no driver state received" if age_s is None else f"state is {age_s:.2f} s old"
        super().__init__(f"cannot start from the current state: {what}")

    def detail(self) -> dict[str, Any]:
        return {"age_s": self.age_s}


class DriverUnavailable(ReasonError):
    """The driver did not answer an execute request."""

    code = "driver_unavailable"
    template = "driver unavailable: {reason}"


class ExecutionRefused(ArmplanError):
    """A plan was made but the driver did not take it (``execute: true``): the
    arm did not move. The error reply carries the plan all the same."""

    code = "execution_refused"

    def __init__(self, execution: dict[str, Any], planned: dict[str, Any]) -> None:
        self.execution, self.planned = execution, planned
        error = execution.get("error") or {}
        self.reason = str(error.get("code", "unknown"))
        super().__init__(f"planned, but the driver did not execute it ({self.reason}): "
                         f"{error.get('message', 'no reason given')}")

    def detail(self) -> dict[str, Any]:
        return {"reason": self.reason, "execution": self.execution, **self.planned}


class ExecutionNotStarted(ArmplanError):
    """The world could not record a move before it was sent: nothing was sent,
    the arm did not move."""

    code = "execution_not_started"

    def __init__(self, cause: WorldFileError) -> None:
        self.cause = cause
        super().__init__(f"nothing was sent to the driver, the arm did not move: the world "
                         f"could not record the move first ({cause.reason})")

    def detail(self) -> dict[str, Any]:
        return {"world_file": str(self.cause.path), "reason": self.cause.reason}


class UnknownExecution(ArmplanError):
    """No executed chain of that id is on record."""

    code = "unknown_execution"

    def __init__(self, execution_id: str) -> None:
        self.execution_id = execution_id
        super().__init__(f"no executed chain {execution_id!r} on record (the world file keeps "
                         "the last 100)")

    def detail(self) -> dict[str, Any]:
        return {"execution_id": self.execution_id}


class ChainFailed(ArmplanError):
    """A task of a chain failed: the chain ended there. The error reply has
    the failing task's code, so that a client that checks only ``reply.ok``
    cannot mistake it, and carries every task run (``detail.tasks``)."""

    def __init__(self, reply: dict[str, Any]) -> None:
        self.reply = reply
        failed = reply["tasks"][-1]
        error = failed.get("error") or {}
        self.code = str(error.get("code", "execution_failed"))
        super().__init__(f"task {failed['index']} of the chain failed: "
                         f"{error.get('message', 'no reason given')}")

    def detail(self) -> dict[str, Any]:
        return self.reply


class CommandKeyRequired(ArmplanError):
    """A command (an execution, a world put) sent on a key that only reads."""

    code = "command_key_required"

    def __init__(self, what: str, key: str) -> None:
        self.what, self.key = what, key
        super().__init__(f"{what} is a command: send it to {key} (the read keys plan and "
                         "world never move the arm or change the world)")

    def detail(self) -> dict[str, Any]:
        return {"what": self.what, "key": self.key}


class ServiceStartFailed(ArmplanError):
    """The service could not get ready (its warm-up failed); nothing is declared."""

    code = "start_failed"

    def __init__(self, stage: str, reason: str) -> None:
        self.stage, self.reason = stage, reason
        super().__init__(f"the planner service failed to start ({stage}): {reason}")

    def detail(self) -> dict[str, Any]:
        return {"stage": self.stage, "reason": self.reason}


@dataclass(frozen=True)
class ServiceOptions:
    """Settings of the planner service."""

    workers: int = 2
    """Plans at once: worker processes (each with its own planner and NLPs)
    and the threads that serve their requests."""
    processes: bool = True
    """Plan in worker processes; False: in the serving threads, each with
    its own planner (one process's GIL: about 1.2x one thread's rate)."""
    planner_factory: Any = None
    """Makes a planner from the scene (a module-level callable); None:
    :class:`~planner.plan.Planner`."""
    max_in_flight: int = 8
    """Requests planned or waiting at once; more are answered ``busy``."""
    max_intake: int = 64
    """Requests received and not yet parsed; more are answered ``busy``."""
    warm_up: bool = True
    """Build every worker's NLPs at start, so the first request is fast."""
    state_max_age_s: float = 0.5
    execute_timeout_s: float = 5.0
    """How long the driver may take to answer an execute request [s]."""
    finish_slack_s: float = 30.0
    """A chained task waits for its execution's end this much beyond the
    driver's expected time before it gives up on the chain [s]."""
    single: bool = True
    """Refuse to serve a prefix another planner serves (:mod:`transport.single`)."""
    listen: tuple[str, ...] = ()
    """The endpoints the session listens on: how a second planner names this
    one (with a claim :meth:`PlannerService.start` acquires)."""


class PlannerService:
    """Serves planning over a Zenoh session.

    Args:
        scene: The scene it plans in.
        session: An open Zenoh session (see :mod:`transport.config`).
        keys: The key expressions (default prefix ``armplan/<robot>``).
        options: Settings.
        world: The world it owns (default: the scene's, in memory).
        claim: Its acquired claim on the prefix; None: :meth:`start`
            acquires one (with ``options.single``).
    """

    def __init__(
        self,
        scene: Scene,
        session: zenoh.Session,
        keys: Keys | None = None,
        options: ServiceOptions | None = None,
        world: WorldStore | None = None,
        claim: PlannerClaim | None = None,
    ) -> None:
        self.scene = scene
        self.session = session
        self.keys = keys or Keys.for_robot(scene.robot.name)
        self.options = options or ServiceOptions()
        self.world = world or WorldStore(scene)
        self.executions = ExecutionTracker(self.world)
        # With worker processes, one thread more than workers: it hands the
        # next request to a worker as soon as one is free, while the thread
        # that worker served sends its reply.
        self._pool = ThreadPoolExecutor(
            self.options.workers + (1 if self.options.processes else 0), thread_name_prefix="plan")
        self._slots = threading.BoundedSemaphore(self.options.max_in_flight)
        # One thread parses and validates every request, off Zenoh's thread.
        self._intake = ThreadPoolExecutor(1, thread_name_prefix="intake")
        self._intake_slots = threading.BoundedSemaphore(self.options.max_intake)
        self._local = threading.local()
        self._processes: Any = None  # the PlannerPool, with options.processes
        self._reach: Any = None  # the IK map by cell, for ik requests (made on the first)
        self._state_lock = threading.Lock()
        self._state: tuple[float, dict[str, Any]] | None = None
        self.driver_alive = False
        self.counters = {"requests": 0, "replies": 0, "errors": 0, "busy": 0}
        self._counter_lock = threading.Lock()
        self._declared: list[Any] = []
        self._progress: Any = None  # the tasks/progress publisher, once started
        self._result: Any = None  # the tasks/result publisher, once started
        self._claim = claim
        self.lost_to: PlannerAlreadyServing | None = None
        """Set when an older planner turned up and this one stopped serving."""
        self.ended = threading.Event()
        """Set when the service stopped serving by itself (:attr:`lost_to`)."""
        self._serving = threading.Lock()  # the last claim check and what clients see

    # --- lifecycle ------------------------------------------------------------

    def start(self) -> PlannerService:
        """Claim the prefix, warm up, settle the totems a previous planner
        left moving (:meth:`reconcile`), declare the queryables, then
        declare ``alive/planner``.

        Raises:
            PlannerAlreadyServing: Another planner serves this prefix;
                nothing a client sees was declared.
            ServiceStartFailed: The warm-up failed; everything declared so
                far is undeclared again, so no client sees a half service.
        """
        keys, session = self.keys, self.session
        if self._claim is None and self.options.single:
            self._claim = PlannerClaim(session, keys, self.options.listen).acquire()
        if self._claim is not None:
            self._claim.on_lost = self._lost
        self._declared = [
            session.declare_subscriber(keys.state, self._on_state),
            session.liveliness().declare_subscriber(
                keys.alive_driver, self._on_driver_liveliness, history=True
            ),
        ]
        if self.options.processes:
            from planner.pool import PlannerPool

            self._processes = PlannerPool(self.scene, self.options.workers,
                                          self.options.warm_up, self.options.planner_factory)
        if self.options.warm_up:
            try:
                if self._processes is not None:
                    self._processes.start()
                else:
                    self._warm_up()
            except Exception as error:
                log.exception("warm-up failed")
                self.close()
                raise ServiceStartFailed("warm-up", f"{type(error).__name__}: {error}") from error
        self.reconcile()  # what a planner before this one left moving
        with self._serving:  # an older claim that turns up now waits for this block
            try:
                if self._claim is not None:
                    self._claim.confirm()  # a claim that arrived during the warm-up
            except PlannerAlreadyServing:
                self.close()
                raise
            self._declare_serving()
        log.info("planner service on %s (%d workers)", keys.prefix, self.options.workers)
        return self

    def _declare_serving(self) -> None:
        """What clients see: the publishers, the queryables, ``alive/planner``."""
        keys, session = self.keys, self.session
        world_changes = session.declare_publisher(keys.world_changes, encoding=JSON)
        self._progress = session.declare_publisher(keys.task_progress, encoding=JSON)
        self._result = session.declare_publisher(keys.task_result, encoding=JSON)
        self.world.listen(lambda world: world_changes.put(_world_message(world)))
        self._declared += [
            world_changes,
            self._progress,
            self._result,
            session.declare_queryable(keys.task_result,
                                      self._on_query("execution_request", self.chain_record)),
            session.declare_queryable(keys.plan, self._on_query("plan_request", self._plan)),
            session.declare_queryable(keys.command_plan,
                                      self._on_query("plan_request", self._plan, command=True)),
            session.declare_queryable(keys.ik, self._on_query("ik_request", self._ik)),
            session.declare_queryable(keys.map, self._on_query("map_request", self._map)),
            session.declare_queryable(keys.world, self._on_query("world_request", self._world)),
            session.declare_queryable(keys.command_world,
                                      self._on_query("world_request", self._world, command=True)),
        ]
        # Alive means ready: the token comes after the warm-up.
        self._declared.append(session.liveliness().declare_token(keys.alive_planner))

    def _lost(self, error: PlannerAlreadyServing) -> None:
        """An older planner's claim turned up while serving: it serves, this
        one stops answering at once and says why (:attr:`ended`)."""
        log.error("%s", error)
        with self._serving:
            self.lost_to = error
            undeclare_all(self._declared)
        self.ended.set()

    def _warm_up(self) -> None:
        """Warm every worker thread's planner, one after the other, and return
        once the first is warm: it serves while the others finish in the
        background (their NLP loads would only queue behind its own, CasADi
        construction being one at a time). A barrier first makes each job
        hold a thread of its own.

        Raises:
            Exception: The first worker's warm-up failed (a later one's is
                logged; that worker then builds on its first request).
        """
        workers = self.options.workers
        barrier = threading.Barrier(workers)
        turns = [threading.Event() for _ in range(workers)]
        turns[0].set()

        def job(index: int) -> None:
            barrier.wait(timeout=120.0)
            turns[index].wait()
            try:
                self._planner().warm_up()
            finally:
                if index + 1 < workers:
                    turns[index + 1].set()

        def report(future: Future[None]) -> None:
            if not future.cancelled() and future.exception() is not None:
                log.error("a worker's warm-up failed: %s", future.exception())

        futures = [self._pool.submit(job, index) for index in range(workers)]
        for future in futures[1:]:
            future.add_done_callback(report)
        futures[0].result(timeout=180.0)

    def close(self) -> None:
        undeclare_all(self._declared)
        if self._claim is not None:
            self._claim.release()
        self._intake.shutdown(wait=True, cancel_futures=True)
        self._pool.shutdown(wait=True, cancel_futures=True)
        if self._processes is not None:
            self._processes.close()
        self.executions.close()

    # --- Zenoh callbacks (Zenoh's threads: quick, never raise) -------------------

    def _count(self, name: str) -> None:
        with self._counter_lock:
            self.counters[name] += 1

    def _on_query(self, kind: str, handler, command: bool = False):  # type: ignore[no-untyped-def]
        """A Zenoh callback that hands the query to the intake thread."""

        def on_query(query: zenoh.Query) -> None:
            self._count("requests")
            if not self._intake_slots.acquire(blocking=False):
                self._count("busy")
                self._reply_error(query, ServiceBusy(self.options.max_intake))
                _finish(query)
                return
            try:
                self._intake.submit(self._take, query, kind, handler, command)
            except RuntimeError as error:  # shut down: the service is closing
                self._intake_slots.release()
                self._reply_error(query, error)

        return on_query

    def _take(self, query: zenoh.Query, kind: str, handler, command: bool) -> None:  # type: ignore[no-untyped-def]
        """Parse and validate a query (intake thread), then answer a world
        request here (a lock and a small file write) or hand a plan to the
        pool."""
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if not payload and kind == "world_request":
                payload = b'{"version": 1}'  # a bare get of the world
            request = parse_request(kind, payload)
            if not command:
                if request.get("execute"):
                    raise CommandKeyRequired("execute", self.keys.command_plan)
                if "totems" in request:
                    raise CommandKeyRequired("a world put", self.keys.command_world)
            if handler == self._world:
                self._run(query, handler, request)
                return
            if not self._slots.acquire(blocking=False):
                self._count("busy")
                raise ServiceBusy(self.options.max_in_flight)
            try:
                self._pool.submit(self._run, query, handler, request, True)
            except RuntimeError:  # pool shut down: the service is closing
                self._slots.release()
                raise
        except Exception as error:
            self._reply_error(query, error)
            _finish(query)
        finally:
            self._intake_slots.release()

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            state = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if isinstance(state, dict):
            with self._state_lock:
                self._state = (time.monotonic(), state)
            self.executions.on_state(state)

    def _on_driver_liveliness(self, sample: zenoh.Sample) -> None:
        self.driver_alive = sample.kind == zenoh.SampleKind.PUT
        log.warning("driver %s", "alive" if self.driver_alive else "gone")
        if not self.driver_alive:
            self.executions.on_driver_gone()

    def _world(self, request: dict[str, Any]) -> dict[str, Any]:
        """Get the world, or put its totems."""
        if "totems" in request:
            world = self.world.put(request["totems"], request.get("expected_revision"))
        else:
            world = self.world.get()
        return world.to_json()

    # --- work (pool threads) ---------------------------------------------------------

    def _run(self, query: zenoh.Query, handler, request: dict[str, Any],  # type: ignore[no-untyped-def]
             slot: bool = False) -> None:
        then: Any = None
        try:
            reply = handler(request)
            if isinstance(reply, Continued):
                reply, then = reply.reply, reply.then
            query.reply(query.key_expr, dumps({"version": VERSION, **reply}), encoding=JSON)
            self._count("replies")
        except Exception as error:
            if not isinstance(error, ArmplanError):
                log.exception("request failed")
            self._reply_error(query, error)
        finally:
            if then is None and slot:  # free before the client hears: it may ask again at once
                self._slots.release()
            _finish(query)
        if then is None:
            return
        try:  # the rest of an action, after its reply, in the same slot
            then()
        except Exception:
            log.exception("an action failed after its reply")
        finally:
            if slot:
                self._slots.release()

    def _reply_error(self, query: zenoh.Query, error: BaseException) -> None:
        self._count("errors")
        try:
            query.reply_err(error_payload(error), encoding=JSON)
        except Exception:
            log.debug("could not send the error reply", exc_info=True)

    def _planned(self, method: str, *args: Any, **kwargs: Any) -> EncodedPlan:
        """The planner's ``method``, its result encoded for a reply where it
        was planned: in a worker process (its trajectory's JSON costs this
        process, which serves every request, nothing), or in this thread."""
        if self._processes is not None:
            return self._processes.call_then(encode_plan, method, *args, **kwargs)
        return encode_plan(getattr(self._planner(), method)(*args, **kwargs))

    def _planner(self):  # type: ignore[no-untyped-def]
        """What plans for this thread: the worker processes, or this thread's planner."""
        if self._processes is not None:
            return self._processes
        planner = getattr(self._local, "planner", None)
        if planner is None:
            from planner.plan import Planner

            factory = self.options.planner_factory or Planner
            planner = self._local.planner = factory(self.scene)
        return planner

    def current_q(self) -> np.ndarray:
        """The driver's latest joint positions [rad].

        Raises:
            StaleState: None received, or older than the option allows.
        """
        with self._state_lock:
            state = self._state
        if state is None:
            raise StaleState(None)
        age = time.monotonic() - state[0]
        if age > self.options.state_max_age_s:
            raise StaleState(age)
        return validate_configuration(self.scene.robot, state[1].get("q_rad"), "current")

    def _start(self, request: dict[str, Any]) -> np.ndarray:
        start = request.get("from", "home")
        if start == "home":
            return self.scene.robot.q_home
        if start == "current":
            return self.current_q()
        return validate_configuration(self.scene.robot, start, "from")

    def _plan(self, request: dict[str, Any]) -> dict[str, Any]:
        if "tasks" in request:
            return self._tasks(request)
        world = self.world.get()
        q_start = self._start(request)
        held = world.held()
        # Every motion carries the totem the gripper holds.
        obstacles = WorldState(world.standing(), None,
                               self.scene.held(held.as_totem()) if held else None)
        moves: tuple[WorldTotem, tuple[int, int]] | None = None
        if "to_cell" in request:
            if held is not None:
                raise InvalidInput("to_cell", f"the gripper holds totem {held.id!r}: a descent "
                                   "into a cell is a place (a task with only place)")
            result = self._planned("plan_to_cell", q_start, tuple(request["to_cell"]),
                                   obstacles)
        elif "to_joints" in request:
            q_goal = validate_configuration(self.scene.robot, request["to_joints"], "to_joints")
            result = self._planned("plan_to_joints", q_start, q_goal, obstacles)
        else:
            totem, place, result = self._pick_and_place(world, q_start, request)
            moves = (totem, place)
        reply: dict[str, Any] = {"trajectory": result.trajectory,
                                 "grasps": list(result.grasps),
                                 "world_revision": world.revision}
        if "id" in request:
            reply["id"] = request["id"]
        if request.get("execute"):
            reply["execution"], _ = self._execute(reply["trajectory"], moves)
            if not reply["execution"].get("accepted"):
                raise ExecutionRefused(reply.pop("execution"), reply)
        return reply

    def _tasks(self, request: dict[str, Any]) -> dict[str, Any] | Continued:
        """A chain of pick-and-place tasks, in order, each against the world the
        previous one left; the first failure ends it (the world stays true).
        Planned only, the reply holds every task. Executed, it is an action
        (:meth:`_executed_chain`)."""
        if request.get("execute"):
            return self._executed_chain(request)
        world = self.world.get()
        q_start = self._start(request)
        results: list[dict[str, Any]] = []
        for index, task in enumerate(request["tasks"]):
            entry = _task_entry(request, index, task)
            try:
                totem, place, result = self._pick_and_place(world, q_start, task)
                entry.update(world_revision=world.revision, trajectory=result.trajectory,
                             grasps=list(result.grasps), status="planned")
                # The next task plans against this one's outcome, at the same revision.
                world = World(world.revision, world.moved(totem.id, place).totems)
                q_start = result.q_end
            except ArmplanError as error:
                entry["status"] = "failed"
                entry["error"] = json.loads(error_payload(error))["error"]
            results.append(entry)
            self._publish_progress(entry)
            if entry["status"] == "failed":
                break
        reply: dict[str, Any] = {"tasks": results, "world_revision": self.world.get().revision}
        if "id" in request:
            reply["id"] = request["id"]
        if results[-1]["status"] == "failed":
            raise ChainFailed(reply)
        return reply

    def _executed_chain(self, request: dict[str, Any]) -> Continued:
        """An executed chain, as an action: the reply comes once the driver
        accepted the first task (its ``execution_id``, that task, the
        driver's expected time); each task's end is then published on
        ``tasks/progress`` and the chain's end on ``tasks/result``, and its
        record (:meth:`chain_record`) answers a query of ``tasks/result`` by
        its execution id, also after a planner restart.

        Raises:
            ChainFailed: The first task failed before the arm moved.
        """
        chain_id = secrets.token_hex(8)
        tasks = request["tasks"]
        first = self._start_task(request, chain_id, 0, tasks[0], self._start(request))
        if first[0]["status"] == "failed":
            raise ChainFailed({"tasks": [first[0]], "execution_id": chain_id,
                               "world_revision": self.world.get().revision,
                               **({"id": request["id"]} if "id" in request else {})})
        record = {"version": VERSION, "execution_id": chain_id, "status": "running",
                  "tasks": [_recorded(first[0])], "world_revision": self.world.get().revision}
        if "id" in request:
            record["id"] = request["id"]
        self._record_chain(record)
        reply = {"execution_id": chain_id, "tasks": [first[0]],
                 "expected_s": first[0]["execution"].get("expected_s"),
                 "world_revision": record["world_revision"]}
        if "id" in request:
            reply["id"] = request["id"]
        return Continued(reply, lambda: self._follow_chain(request, record, first))

    def _start_task(self, request: dict[str, Any], chain_id: str, index: int,
                    task: dict[str, Any], q_start: np.ndarray
                    ) -> tuple[dict[str, Any], Pending | None]:
        """Plan one task of an executed chain and send it: its entry
        (``executing`` once the driver took it, else ``failed``) and what
        follows its end."""
        entry = _task_entry(request, index, task) | {"execution_id": chain_id}
        try:
            world = self.world.get()
            totem, place, result = self._pick_and_place(world, q_start, task)
            entry.update(world_revision=world.revision, trajectory=result.trajectory,
                         grasps=list(result.grasps))
            execution, pending = self._execute(entry["trajectory"], (totem, place))
            entry["execution"] = execution
            if pending is None:
                raise ExecutionRefused(execution, {"world_revision": world.revision})
            entry["status"] = "executing"
            return entry, pending
        except ArmplanError as error:
            entry["status"] = "failed"
            entry["error"] = json.loads(error_payload(error))["error"]
            return entry, None

    def _follow_chain(self, request: dict[str, Any], record: dict[str, Any],
                      current: tuple[dict[str, Any], Pending | None]) -> None:
        """Wait for each task's end, publish it, start the next; record and
        publish the chain's end."""
        tasks = request["tasks"]
        entry, pending = current
        while True:
            outcome = self._finished(entry["execution"], pending)
            entry["status"] = "done" if outcome == "done" else "failed"
            if outcome != "done":
                fault = pending.fault if pending is not None else None
                why = f" ({fault['message']})" if fault else ""
                entry["error"] = {"code": "execution_failed",
                                  "message": f"task {entry['index']}: the execution "
                                  f"{outcome}{why}",
                                  "detail": {"outcome": outcome, "fault": fault}}
            entry["world_revision"] = self.world.get().revision
            record["tasks"][-1] = _recorded(entry)
            self._publish_progress(entry)
            index = entry["index"] + 1
            if entry["status"] == "failed" or index == len(tasks):
                break
            try:
                q_start = self.current_q()
            except ArmplanError as error:
                entry = _task_entry(request, index, tasks[index]) | {
                    "execution_id": record["execution_id"], "status": "failed",
                    "error": json.loads(error_payload(error))["error"]}
                record["tasks"].append(_recorded(entry))
                self._publish_progress(entry)
                break
            entry, pending = self._start_task(request, record["execution_id"], index,
                                              tasks[index], q_start)
            record["tasks"].append(_recorded(entry))
            if entry["status"] == "failed":
                self._publish_progress(entry)
                break
            self._record_chain(record)
        record["status"] = "failed" if record["tasks"][-1]["status"] == "failed" else "done"
        record["world_revision"] = self.world.get().revision
        self._record_chain(record)
        if self._result is not None:
            self._result.put(dumps(record))

    def _publish_progress(self, entry: dict[str, Any]) -> None:
        if self._progress is not None:
            self._progress.put(dumps(entry))

    def _record_chain(self, record: dict[str, Any]) -> None:
        try:
            self.world.record_chain(record["execution_id"], json.loads(dumps(record)))
        except WorldFileError:
            log.exception("could not record chain %s", record["execution_id"])

    def chain_record(self, request: dict[str, Any]) -> dict[str, Any]:
        """The record of an executed chain, by its execution id.

        Raises:
            UnknownExecution: Not one of the chains the world file keeps.
        """
        record = self.world.chain(request["execution_id"])
        if record is None:
            raise UnknownExecution(request["execution_id"])
        record.pop("version", None)
        return record

    def _pick_and_place(
        self, world: World, q_start: np.ndarray, task: dict[str, Any]
    ) -> tuple[WorldTotem, tuple[int, int], EncodedPlan]:
        """Plan one pick-and-place of a request or a chain against ``world``:
        without ``pick``, the put-down of the totem the gripper holds.

        Raises:
            InvalidInput: A pick while a totem is held, or no pick and none held.
        """
        place = self.scene.check_cell(tuple(task["place"]))
        held = world.held()
        if held is not None:
            if "pick" in task:
                raise InvalidInput("pick", f"the gripper holds totem {held.id!r}: put it "
                                   "down first (a task with only place)")
            result = self._planned("place", q_start, held.as_totem(), place,
                                   totems=world.standing())
            return held, place, result
        if "pick" not in task:
            raise InvalidInput("pick", "missing: the gripper holds no totem to place")
        totem = _pick(world, task["pick"])
        result = self._planned("pick_and_place", q_start, totem.cell, place,
                               totems=world.standing())
        return totem, place, result

    def _finished(self, execution: dict[str, Any], pending: Pending | None) -> str:
        """How an execution of a chained task ended: ``done``, ``aborted``,
        ``rejected`` (the driver refused it) or ``timed out``."""
        if pending is None:
            return "rejected"
        wait_s = float(execution.get("expected_s", 0.0)) + self.options.finish_slack_s
        return pending.wait(wait_s) or "timed out"

    def _execute(
        self, trajectory: Any, moves: tuple[WorldTotem, tuple[int, int]] | None
    ) -> tuple[dict[str, Any], Pending | None]:
        """Send a trajectory to the driver: its answer, and for one that moves
        a totem and was accepted, the pending change of the world.

        A totem's move is written ahead: the world file records it
        ``moving``, with the execution's id and its destination, before the
        trajectory is sent, so that a planner that dies at any moment after
        leaves a record the next one reconciles (:meth:`reconcile`). A
        refusal puts it back ``known``; no answer at all leaves it
        ``unknown`` (the driver may have taken it).

        Raises:
            ExecutionNotStarted: The world could not record the move;
                nothing was sent.
        """
        if moves is None:
            return self._send_execute(trajectory, None), None
        totem, place = moves
        execution_id = secrets.token_hex(8)
        try:
            self.world.moving(totem.id, place, execution_id)
        except WorldFileError as error:
            raise ExecutionNotStarted(error) from error
        answer = self._send_execute(trajectory, execution_id)
        if answer.get("accepted"):
            return answer, self.executions.started(int(answer["trajectory_id"]), totem.id, place)
        unanswered = (answer.get("error") or {}).get("code") == DriverUnavailable.code
        try:
            self.world.marked([totem.id], TotemStatus.UNKNOWN if unanswered
                              else TotemStatus.KNOWN)
        except WorldFileError:
            log.exception("could not record the refused execution %s", execution_id)
        return answer, None

    def _send_execute(self, trajectory: Any, execution_id: str | None) -> dict[str, Any]:
        """Send a trajectory (its message, or that encoded as a Fragment) to
        the driver, naming its execution; its answer, or why there is none."""
        selector = self.keys.execute + (f"?execution_id={execution_id}" if execution_id else "")
        try:
            replies = self.session.get(
                selector,
                payload=dumps(trajectory),
                encoding=JSON,
                timeout=self.options.execute_timeout_s,
            )
            for reply in replies:
                if reply.ok is not None:
                    return json.loads(reply.ok.payload.to_bytes())
                return json.loads(reply.err.payload.to_bytes())
        except Exception as error:
            return json.loads(error_payload(DriverUnavailable(str(error))))
        return json.loads(error_payload(DriverUnavailable("no reply to execute")))

    def reconcile(self, wait_driver_s: float = 5.0) -> dict[str, str]:
        """Settle every ``moving`` totem a previous planner left, by asking
        the driver how its execution ended (``executions``): finished ->
        ``known`` at its destination; still running -> followed as if this
        planner had sent it; ended, unknown to the driver, or no driver
        within ``wait_driver_s`` -> ``unknown`` (planned around at both its
        cells until a client puts the world).

        Returns:
            Each settled totem's id and the driver's outcome.
        """
        self._end_interrupted_chains()
        moving = [t for t in self.world.get().totems if t.status is TotemStatus.MOVING]
        if not moving:
            return {}
        deadline = time.monotonic() + wait_driver_s
        while not self.driver_alive and time.monotonic() < deadline:
            time.sleep(0.05)
        outcomes = {}
        for totem in moving:
            answer = self._ask_execution(totem.execution_id) if self.driver_alive else None
            outcome = answer["outcome"] if answer else "unreachable"
            outcomes[totem.id] = outcome
            log.warning("totem %s was moving (execution %s): the driver says %s", totem.id,
                        totem.execution_id, outcome)
            if outcome == "finished" and totem.destination is not None:
                self.world.moved(totem.id, totem.destination)
            elif outcome == "running" and totem.destination is not None and answer:
                self.executions.started(int(answer["trajectory_id"]), totem.id,
                                        totem.destination)
            else:
                self.world.marked([totem.id], TotemStatus.UNKNOWN)
        return outcomes

    def _end_interrupted_chains(self) -> None:
        """A chain still ``running`` in the record was cut short by a planner
        that ended mid-chain: its later tasks never ran. Its record says so
        (``failed``, ``planner_restarted``); where its totem is, the world
        says once reconciled."""
        for record in self.world.chains():
            if record.get("status") == "running":
                record["status"] = "failed"
                record["error"] = {"code": "planner_restarted", "message": (
                    "the planner ended during this chain: its later tasks were not run; the "
                    "world says where the moving totem ended up"), "detail": {}}
                self._record_chain(record)

    def _ask_execution(self, execution_id: str | None) -> dict[str, Any] | None:
        """The driver's answer on how ``execution_id`` ended (None: none)."""
        if execution_id is None:
            return None
        try:
            for reply in self.session.get(
                    self.keys.executions, timeout=self.options.execute_timeout_s,
                    payload=dumps({"version": VERSION, "execution_id": execution_id}),
                    encoding=JSON):
                if reply.ok is not None:
                    answer = json.loads(reply.ok.payload.to_bytes())
                    return answer if isinstance(answer, dict) else None
        except Exception:
            log.exception("asking the driver about execution %s failed", execution_id)
        return None

    def _ik(self, request: dict[str, Any]) -> dict[str, Any]:
        from planner.workspace import ik_answer, ik_map

        if self._reach is None and "cell" in request:  # the map only serves cells
            self._reach = {c.cell: c for c in ik_map(self.scene)}
        return ik_answer(
            self.scene, self._reach or {},
            cell=tuple(request["cell"]) if "cell" in request else None,
            position=_finite_array(request["position"], "position") if "position" in request
            else None,
            yaw=float(_finite_array([request["yaw"]], "yaw")[0]) if "yaw" in request else None)

    def _map(self, request: dict[str, Any]) -> dict[str, Any]:
        from planner.workspace import ik_map, ik_map_to_json

        payload = ik_map_to_json(self.scene, ik_map(self.scene))
        payload.pop("version", None)
        return payload


@dataclass(frozen=True)
class Continued:
    """A handler's reply, and what the serving thread runs once it is sent
    (the rest of an action: an executed chain's later tasks)."""

    reply: dict[str, Any]
    then: Any


def _task_entry(request: dict[str, Any], index: int, task: dict[str, Any]) -> dict[str, Any]:
    """A chain task's progress message, before it is planned."""
    entry: dict[str, Any] = {"version": VERSION, "index": index, "place": task["place"]}
    if "pick" in task:
        entry["pick"] = task["pick"]
    if "id" in request:
        entry["id"] = request["id"]
    return entry


def _recorded(entry: dict[str, Any]) -> dict[str, Any]:
    """A task's entry as a chain's record keeps it: without its trajectory."""
    return {k: v for k, v in entry.items() if k != "trajectory"}


def _pick(world: World, pick: Any) -> WorldTotem:
    """The totem a request picks, by id or by cell, if its place is known.

    Raises:
        UnknownTotem, TotemNotAvailable, InvalidInput.
    """
    if isinstance(pick, str):
        return world.pickable(world.totem(pick))
    totem = world.at(tuple(pick))
    if totem is None:
        raise InvalidInput("pick", f"no totem stands in cell {tuple(pick)}")
    return world.pickable(totem)


def _finish(query: zenoh.Query) -> None:
    """End a query's replies now: the client's ``get`` returns at once. (A
    Query is otherwise finalized only when the object is freed, and an
    exception's traceback can keep it alive until the garbage collector
    runs: the client would then wait for its timeout.)"""
    try:
        query.drop()
    except Exception:  # already finalized
        log.debug("query drop failed", exc_info=True)


def _world_message(world: World) -> bytes:
    return dumps({"version": VERSION, **world.to_json()})
