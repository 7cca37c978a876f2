"""Stopping on SIGINT or SIGTERM, every time.

A signal sent to a process reaches whichever of its threads does not block
it, and Zenoh's threads do not. CPython's handler then only runs once the
main thread executes Python again, and a main thread blocked in a wait
without a timeout never does: ``armplan serve`` was seen ignoring SIGINT
for 25 minutes that way. So the main thread waits in short slices
(:func:`wait`), and a handler runs within one.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["POLL_S", "until_signal", "wait"]

POLL_S = 0.2
"""Longest a signal waits for the main thread to run its handler [s]."""


@contextmanager
def until_signal(done: threading.Event | None = None) -> Iterator[threading.Event]:
    """An event (``done``, or a new one) that SIGINT or SIGTERM sets, the
    previous handlers restored afterwards. Off the main thread, where no
    handler can be installed, the event is only the caller's."""
    done = done if done is not None else threading.Event()
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    on_main = threading.current_thread() is threading.main_thread()
    if on_main:
        for signum in previous:
            signal.signal(signum, lambda *_: done.set())
    try:
        yield done
    finally:
        if on_main:
            for signum, handler in previous.items():
                signal.signal(signum, handler)


def wait(done: threading.Event) -> None:
    """Block until ``done`` is set, waking every :data:`POLL_S` so that a
    signal's handler runs (see the module)."""
    while not done.wait(POLL_S):
        pass
