"""The driver's side of the protocol: ``command/execute``, ``command/reset``,
``command/stop``, ``executions``, ``state``, ``status``.

Binds a :class:`driver.executor.Executor` to a Zenoh session. An accepted
trajectory is held whole by the executor, so it is finished even if the
planner (or any client) goes away mid-motion; only a stop or a fault ends
it early. A fault that turned a servo's torque off waits for a query on
``command/reset`` (a person's decision: with access control, the
operator's). An execute request may name its execution (the selector
parameter ``execution_id``); ``executions`` answers how it ended for as
long as this process runs, so a planner restarted mid-motion can learn
it. State is published at 50 Hz, status on every change and at 1 Hz.
"""

from __future__ import annotations

import collections
import logging
import re
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from scenes.exceptions import InvalidInput
from scenes.trajectory import Trajectory
from transport.config import undeclare_all
from transport.keys import Keys
from transport.messages import VERSION, dumps, error_payload, parse_request

__all__ = ["DriverNode"]

HISTORY = 1000
"""Executions remembered for the ``executions`` queryable."""
EXECUTION_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")

log = logging.getLogger(__name__)

JSON = zenoh.Encoding.APPLICATION_JSON


class DriverNode:
    """Serves an executor over Zenoh.

    Args:
        executor: A started :class:`driver.executor.Executor`.
        session: An open Zenoh session.
        keys: Key expressions (default ``armplan/<robot name>``).
        state_rate_hz: Rate of the ``state`` topic.
    """

    def __init__(
        self,
        executor: Any,
        session: zenoh.Session,
        keys: Keys | None = None,
        state_rate_hz: float = 50.0,
        emulator: Any = None,
    ) -> None:
        self.executor = executor
        self.session = session
        self.keys = keys or Keys.for_robot(executor.robot.name)
        self.period_s = 1.0 / state_rate_hz
        self.emulator = emulator
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._declared: list[Any] = []
        self.counters = {"execute": 0, "accepted": 0, "rejected": 0, "stop": 0, "reset": 0}
        self._lock = threading.Lock()
        self._executions: collections.OrderedDict[str, int] = collections.OrderedDict()
        """Execution id -> trajectory id, the last :data:`HISTORY` accepted:
        kept while this process runs, so a restarted planner can ask."""

    def start(self) -> DriverNode:
        keys, session = self.keys, self.session
        self._state_pub = session.declare_publisher(keys.state, encoding=JSON)
        self._status_pub = session.declare_publisher(keys.status, encoding=JSON)
        self._declared = [
            session.declare_queryable(keys.execute, self._on_execute),
            session.declare_queryable(keys.reset, self._on_reset),
            session.declare_queryable(keys.executions, self._on_executions),
            *([session.declare_queryable(keys.sim_fault, self._on_sim_fault)]
              if self.emulator is not None else []),
            session.declare_subscriber(keys.stop, self._on_stop),
            self._state_pub,
            self._status_pub,
            session.liveliness().declare_token(keys.alive_driver),
        ]
        self._thread = threading.Thread(target=self._publish_loop, name="state-pub", daemon=True)
        self._thread.start()
        log.info("driver node on %s", keys.prefix)
        return self

    def close(self) -> None:
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        undeclare_all(self._declared)

    def _on_execute(self, query: zenoh.Query) -> None:
        self.counters["execute"] += 1
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            data = parse_request("trajectory", payload)
            execution_id = _execution_id(query.parameters.get("execution_id"))
            accepted = self.executor.execute(Trajectory.from_json(data))
            self.counters["accepted"] += 1
            reply = {
                "version": VERSION,
                "accepted": True,
                "trajectory_id": accepted.trajectory_id,
                "duration_s": accepted.duration_s,
                "expected_s": accepted.expected_s,
            }
            if execution_id is not None:
                with self._lock:
                    self._executions[execution_id] = accepted.trajectory_id
                    while len(self._executions) > HISTORY:
                        self._executions.popitem(last=False)
                reply["execution_id"] = execution_id
            query.reply(query.key_expr, dumps(reply), encoding=JSON)
        except Exception as error:
            self.counters["rejected"] += 1
            log.info("execute rejected: %s", error)
            try:
                query.reply_err(error_payload(error), encoding=JSON)
            except Exception:
                log.debug("could not send the rejection", exc_info=True)

    def _on_executions(self, query: zenoh.Query) -> None:
        """How an execution ended, by the id its execute request carried:
        ``finished``, ``running``, ``ended`` (stopped, faulted, taken over)
        or ``unknown`` (not one of this driver's: another driver process,
        or too old)."""

        def answer(payload: bytes) -> dict[str, Any]:
            execution_id = parse_request("execution_request", payload)["execution_id"]
            with self._lock:
                trajectory_id = self._executions.get(execution_id)
            outcome = ("unknown" if trajectory_id is None
                       else self.executor.outcome(trajectory_id))
            return {"execution_id": execution_id, "trajectory_id": trajectory_id,
                    "outcome": outcome}

        _answer(query, "executions", answer)

    def _on_sim_fault(self, query: zenoh.Query) -> None:
        """With ``--sim``: cut or restore the power of emulated servos (a
        pulled cable, a power dip), for tests and for trying the recovery."""

        def answer(payload: bytes) -> dict[str, Any]:
            request = parse_request("sim_fault_request", payload)
            for action in ("cut_power", "restore_power"):
                if action in request:
                    getattr(self.emulator, action)(request[action])
            return request

        _answer(query, "sim fault", answer)

    def _on_reset(self, query: zenoh.Query) -> None:
        """Reset a fault that waits for a person; the reply is the driver's
        status after the attempt (``idle``, or the fault still standing)."""
        self.counters["reset"] += 1
        try:
            state = self.executor.reset().to_json()
            log.warning("reset asked: now %s", state["status"])
            reply = {"version": VERSION, "status": state["status"], "fault": state.get("fault"),
                     "last_fault": state.get("last_fault")}
            query.reply(query.key_expr, dumps(reply), encoding=JSON)
        except Exception as error:
            log.exception("reset failed")
            try:
                query.reply_err(error_payload(error), encoding=JSON)
            except Exception:
                log.debug("could not send the reset error", exc_info=True)

    def _on_stop(self, sample: zenoh.Sample) -> None:
        del sample  # any message on stop means stop
        self.counters["stop"] += 1
        self.executor.stop()

    def _publish_loop(self) -> None:
        last_status, ticks = None, 0
        status_every = max(1, round(1.0 / self.period_s))
        while not self._closing.wait(self.period_s):
            try:
                state = self.executor.state().to_json()
                self._state_pub.put(dumps({"version": VERSION, **state}))
                status = {"version": VERSION, "status": state["status"],
                          "fault": state.get("fault"), "trajectory_id": state.get("trajectory_id")}
                if status != last_status or ticks % status_every == 0:
                    self._status_pub.put(dumps(status))
                    last_status = status
                ticks += 1
            except Exception:
                log.exception("state publication failed")


def _execution_id(value: str | None) -> str | None:
    """An execute request's ``execution_id`` selector parameter, checked.

    Raises:
        InvalidInput: Not 1-64 letters, digits, '_' or '-'.
    """
    if value is None:
        return None
    if not EXECUTION_ID.fullmatch(value):
        raise InvalidInput("execution_id", "must be 1-64 letters, digits, '_' or '-'")
    return value


def _answer(query: zenoh.Query, what: str, answer: Callable[[bytes], dict[str, Any]]) -> None:
    """Reply to ``query`` with ``answer(payload)``, or with the error reply
    of what it raised (a queryable never raises into Zenoh)."""
    try:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        query.reply(query.key_expr, dumps({"version": VERSION, **answer(payload)}),
                    encoding=JSON)
    except Exception as error:
        try:
            query.reply_err(error_payload(error), encoding=JSON)
        except Exception:
            log.debug("could not send the %s error", what, exc_info=True)
