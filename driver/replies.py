"""How fast the servos answer, and how long a bulk read waits for them.

A bulk read that misses its reply timeout is one of two things. Either the
reply is *late*: the servos answered, but this PC or the USB adapter was slow
to pass it on, and its bytes are waiting when the next request goes out. Or
it is *lost*: nothing came at all. Only silence is evidence that the bus is
gone (a pulled cable, a power dip); a late reply is evidence that it is
there. So the two are counted apart, and only silence may add up to a
``bus_lost`` fault. On a half-duplex bus a late reply is found only if the
host sent nothing meanwhile (the driver's probes while a fault waits, a
pause); one that meets the next request collides with it, as on the wire,
and is counted lost.

The wait itself follows the replies measured on this bus (see
:class:`ReplyTimes`), never longer than a cap the executor derives from its
comm timeout, so a lost bus is still detected within a stated bound. A PC
under load stretches every reply; a fixed timeout would turn those slow
replies into failures.
"""

from __future__ import annotations

import collections
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["MARGIN", "STATUS_HEADER", "ReplyCounts", "ReplyTimes"]

WINDOW = 512
"""Reply times kept for the percentile (5 s of bulk reads at 100 Hz)."""
MIN_SAMPLES = 32
"""Below this many replies the SDK's own timeout stands."""
MARGIN = 3.0
"""Reply timeout as a multiple of the 99th percentile of reply times."""
REFRESH = 32
"""The percentile is recomputed every this many replies."""
STATUS_HEADER = b"\xff\xff"
"""Start of every Protocol 1.0 status packet (then ID, LENGTH, ERROR...)."""


@dataclass(frozen=True)
class ReplyCounts:
    """What the bulk reads of one bus saw since it was opened.

    Attributes:
        ok: Bulk reads answered in time by every servo.
        late: Reads that timed out, whose missing reply came later, before
            a request went out (the bus is there; the PC or the adapter
            was slow).
        lost: Reads that timed out and whose reply never came (silence, or
            a reply that collided with the next request on the half-duplex
            bus); the reads of a silence still going on count here.
        garbled: Reads answered with a bad checksum or length.
        p50_s: Median reply time of the recent replies [s] (None: none yet).
        p99_s: Their 99th percentile [s] (None: none yet).
        timeout_s: The reply timeout the next bulk read gets [s] (None:
            no bulk read sent yet).
    """

    ok: int
    late: int
    lost: int
    garbled: int
    p50_s: float | None
    p99_s: float | None
    timeout_s: float | None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class ReplyTimes:
    """Reply times of one bus, and the reply timeout they imply.

    The timeout is the larger of the SDK's own and :data:`MARGIN` times the
    99th percentile of recent reply times; after a timeout it doubles until
    a reply comes in time, and then stays at :data:`MARGIN` times that reply
    until a faster one comes (as TCP backs off its retransmission timer: a
    sudden slow-down has no measured replies to follow yet). It never
    exceeds ``max_timeout_s`` unless the SDK's own does.

    Args:
        max_timeout_s: The longest reply timeout it may ask for [s].
    """

    def __init__(self, max_timeout_s: float) -> None:
        if not max_timeout_s > 0.0:
            raise ValueError(f"max_timeout_s must be > 0, got {max_timeout_s}")
        self.max_timeout_s = max_timeout_s
        self._times: collections.deque[float] = collections.deque(maxlen=WINDOW)
        self._since_refresh = 0
        self._p50_s: float | None = None
        self._p99_s: float | None = None
        self._backoff_s = 0.0
        self._unresolved = 0  # timed-out reads since the servos were last heard
        self.ok = 0
        self.late = 0
        self.lost = 0
        self.garbled = 0
        self.awaiting: int | None = None
        """The servo whose reply the first unresolved timed-out read waits for."""

    def replied(self, elapsed_s: float) -> None:
        """A bulk read answered in full, ``elapsed_s`` after its request.
        Timed-out reads whose replies never showed up were lost."""
        self.ok += 1
        self._resolve(late=False)
        # a slow reply keeps the wait it needed; a fast one ends the back-off
        self._backoff_s = min(self._backoff_s, MARGIN * elapsed_s)
        self._times.append(elapsed_s)
        self._since_refresh += 1
        first = self._p99_s is None and len(self._times) >= MIN_SAMPLES
        if first or self._since_refresh >= REFRESH:
            self._since_refresh = 0
            p50, p99 = np.quantile(np.fromiter(self._times, float), (0.5, 0.99))
            self._p50_s, self._p99_s = float(p50), float(p99)

    def timed_out(self, servo_id: int | None, timeout_s: float) -> None:
        """A bulk read waited ``timeout_s`` in vain for ``servo_id``: late or
        lost, as :meth:`settle` or the next reply finds."""
        if self._unresolved == 0:
            self.awaiting = servo_id
        self._unresolved += 1
        self._backoff_s = min(self.max_timeout_s, 2.0 * max(self._backoff_s, timeout_s))

    def was_garbled(self) -> None:
        """A bulk read came back with a bad checksum or length."""
        self.garbled += 1

    def settle(self, stale: bytes) -> bool:
        """Look for the awaited reply in what came after the timed-out reads.

        Args:
            stale: What the port held just before the next request.

        Returns:
            Whether the awaited servo did answer, late: the servos were heard.
        """
        if self._unresolved and self.awaiting is not None and (
                STATUS_HEADER + bytes([self.awaiting]) in stale):
            self._resolve(late=True)
            return True
        return False

    def forget(self) -> None:
        """The port was reopened: replies still awaited will never come."""
        self._resolve(late=False)

    def _resolve(self, late: bool) -> None:
        if late:
            self.late += self._unresolved
        else:
            self.lost += self._unresolved
        self._unresolved = 0
        self.awaiting = None

    def timeout_s(self, sdk_timeout_s: float) -> float:
        """The reply timeout of the next bulk read [s]."""
        measured = 0.0 if self._p99_s is None else MARGIN * self._p99_s
        return max(sdk_timeout_s, min(self.max_timeout_s, max(measured, self._backoff_s)))

    def counts(self, sdk_timeout_s: float | None = None) -> ReplyCounts:
        """A snapshot; reads still unresolved count as lost. With the SDK's
        own timeout given, also the next read's timeout."""
        return ReplyCounts(
            ok=self.ok,
            late=self.late,
            lost=self.lost + self._unresolved,
            garbled=self.garbled,
            p50_s=self._p50_s,
            p99_s=self._p99_s,
            timeout_s=None if sdk_timeout_s is None else self.timeout_s(sdk_timeout_s),
        )
