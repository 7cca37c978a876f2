"""A SIGINT that reaches a thread other than the main one still stops the
process: the main thread waits in slices (transport/signals.py). Zenoh's
threads do not block signals, so the kernel may hand one to any of them."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent("""
    import signal, sys, threading, time
    from transport.signals import until_signal, wait

    def other_thread():
        time.sleep(0.3)
        # the signal lands on this thread, as one sent to the process may
        signal.pthread_kill(threading.get_ident(), signal.SIGINT)
        time.sleep(30)

    with until_signal() as done:
        threading.Thread(target=other_thread, daemon=True).start()
        {wait}
    print("stopped", flush=True)
""")


def _run(wait: str, timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", SCRIPT.format(wait=wait)], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout_s)


def test_a_signal_on_another_thread_stops_the_wait() -> None:
    done = _run("wait(done)", 20.0)
    assert done.returncode == 0 and done.stdout.strip() == "stopped", done.stderr


def test_a_wait_without_a_timeout_misses_it() -> None:
    """The failure the slices prevent (this is what `armplan serve` did)."""
    with pytest.raises(subprocess.TimeoutExpired):
        _run("done.wait()", 3.0)
