"""One planner per prefix: a second ``armplan serve`` refuses to start.

Two planners on one prefix would both answer every query, and both could
execute. So each planner, before it declares anything a client sees,
declares a liveliness token ``<prefix>/claim/planner/<since>-<zid>`` and a
queryable on the same key that answers who it is (pid, host, Zenoh id,
since when, its endpoints). The oldest claim serves; a newer one refuses
with :class:`PlannerAlreadyServing`, naming the older.

Why this cannot let two serve, with one broker between them (the driver, or
any Zenoh node both reach): each planner declares its claim, then asks for
every claim. The broker takes both planners' messages in order, so at least
one of the two asks after the other's claim arrived. A planner that sees an
older claim refuses; one that sees only newer claims serves. The one that
asked too early to see an older claim still hears of it on its claim
subscriber, declared before it asked, and stops serving (``on_lost``): the
owner of the older claim serves. :meth:`PlannerClaim.confirm`, called
after the warm-up and before the queryables are declared, asks once more,
so that overlap needs a claim that took longer than the warm-up to arrive.

A claim left by a planner that died goes with its session: at once when
its process is gone (the broker's link closes), at most one Zenoh lease
later when its machine is cut off. An older claim whose owner does not
answer within ``answer_timeout_s`` is such a claim: the new planner waits
up to ``lease_s`` for it to vanish, and refuses only if it is still there.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from scenes.exceptions import ArmplanError
from transport.config import undeclare_all
from transport.encoding import dumps
from transport.keys import Keys

__all__ = ["PlannerAlreadyServing", "PlannerClaim", "who_serves"]

log = logging.getLogger(__name__)

JSON = zenoh.Encoding.APPLICATION_JSON


class PlannerAlreadyServing(ArmplanError):
    """Another planner serves this prefix (or claimed it first)."""

    code = "planner_already_serving"

    def __init__(self, prefix: str, other: dict[str, Any]) -> None:
        self.prefix, self.other = prefix, other
        who = ", ".join(f"{k} {other[k]}" for k in ("pid", "host", "zid", "since", "listen")
                        if other.get(k) not in (None, []))
        super().__init__(f"another planner already serves {prefix} ({who or 'it did not say who'})"
                         ": stop it first, or give this one another --prefix")

    def detail(self) -> dict[str, Any]:
        return {"prefix": self.prefix, "other": self.other}


def _claim_name(since_ns: int, zid: str) -> str:
    # Fixed width, so that names sort as their claims' ages.
    return f"{since_ns:020d}-{zid}"


def _older(a: str, b: str) -> bool:
    return a < b


class PlannerClaim:
    """This planner's claim on its prefix.

    Args:
        session: The planner's open session.
        keys: Its key expressions.
        listen: Its endpoints, for the answer to who it is.
        answer_timeout_s: How long a live claim's owner has to answer [s].
        lease_s: How long a silent claim may take to vanish [s] (Zenoh's
            default lease is 10 s).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, listen: Sequence[str] = (),
                 answer_timeout_s: float = 2.0, lease_s: float = 12.0) -> None:
        self.session, self.keys = session, keys
        self.answer_timeout_s, self.lease_s = answer_timeout_s, lease_s
        zid = str(session.zid())
        self.name = _claim_name(time.time_ns(), zid)
        self.info = {"version": 1, "pid": os.getpid(), "host": socket.gethostname(), "zid": zid,
                     "since": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "listen": list(listen)}
        self._declared: list[Any] = []
        self._known: set[str] = set()
        self._lock = threading.Lock()
        self.on_lost: Callable[[PlannerAlreadyServing], None] | None = None
        """Called (on a thread of its own) when an older claim turns up after
        :meth:`acquire`; until it is set, :meth:`confirm` raises instead."""
        self.lost: PlannerAlreadyServing | None = None

    def acquire(self) -> PlannerClaim:
        """Claim the prefix.

        Raises:
            PlannerAlreadyServing: An older claim's owner answered, or its
                claim stayed for longer than the lease.
        """
        key = self.keys.claim_planner(self.name)
        self._declared = [
            self.session.liveliness().declare_subscriber(self.keys.claims_planner, self._on_claim),
            self.session.declare_queryable(key, self._on_who),
            self.session.liveliness().declare_token(key),
        ]
        try:
            self.confirm()
        except PlannerAlreadyServing:
            self.release()
            raise
        return self

    def confirm(self) -> None:
        """Ask for every claim again; refuse if an older one is alive.

        Raises:
            PlannerAlreadyServing: As :meth:`acquire`, or an older claim
                turned up since.
        """
        if self.lost is not None:
            raise self.lost
        for name in self._older_claims():
            answer = _ask(self.session, self.keys.claim_planner(name), self.answer_timeout_s)
            if answer is not None:
                raise PlannerAlreadyServing(self.keys.prefix, answer)
            log.warning("claim %s does not answer: waiting up to %.0f s for it to go",
                        name, self.lease_s)
            if not self._vanishes(name, self.lease_s):
                raise PlannerAlreadyServing(self.keys.prefix, {"claim": name})

    def release(self) -> None:
        undeclare_all(self._declared)

    def _older_claims(self) -> list[str]:
        names = []
        for reply in self.session.liveliness().get(self.keys.claims_planner, timeout=2.0):
            if reply.ok is not None:
                name = str(reply.ok.key_expr).rsplit("/", 1)[-1]
                if _older(name, self.name):
                    names.append(name)
        return sorted(set(names))

    def _vanishes(self, name: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if name not in self._older_claims():
                return True
            time.sleep(0.5)
        return False

    def _on_claim(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind != zenoh.SampleKind.PUT or not _older(name, self.name):
            return
        with self._lock:
            if name in self._known:
                return
            self._known.add(name)
        # An older claim appeared after we asked: that planner serves.
        threading.Thread(target=self._check_lost, args=(name,), daemon=True,
                         name="claim").start()

    def _check_lost(self, name: str) -> None:
        answer = _ask(self.session, self.keys.claim_planner(name), self.answer_timeout_s)
        if answer is None and self._vanishes(name, self.lease_s):
            return  # a dead planner's claim, on its way out
        self.lost = PlannerAlreadyServing(self.keys.prefix, answer or {"claim": name})
        if self.on_lost is not None:
            self.on_lost(self.lost)

    def _on_who(self, query: zenoh.Query) -> None:
        try:
            query.reply(query.key_expr, dumps(self.info), encoding=JSON)
        except Exception:
            log.debug("could not answer a claim query", exc_info=True)


def _ask(session: zenoh.Session, key: str, timeout_s: float) -> dict[str, Any] | None:
    """The answer of the claim's owner at ``key``, or None if it is silent."""
    try:
        for reply in session.get(key, timeout=timeout_s):
            if reply.ok is not None:
                answer = json.loads(reply.ok.payload.to_bytes())
                return answer if isinstance(answer, dict) else None
    except Exception:
        log.debug("claim query failed", exc_info=True)
    return None


def who_serves(session: zenoh.Session, keys: Keys, timeout_s: float = 2.0) -> dict[str, Any] | None:
    """Who claims ``keys``' prefix, as its planner answers (None: nobody
    answered): for a planner that could not even listen, to name the one
    that holds its socket."""
    claims = [str(r.ok.key_expr) for r in session.liveliness().get(keys.claims_planner,
                                                                  timeout=timeout_s)
              if r.ok is not None]
    for key in sorted(claims):
        answer = _ask(session, key, timeout_s)
        if answer is not None:
            return answer
    return None
