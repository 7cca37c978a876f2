"""Benchmark: the driver on a loaded machine, with no flags.

Not a test: ``python -m bench.driver_under_load [--starts 20] [--runs 10]
[--hogs 2]``. Beside ``--hogs`` busy loops (``yes > /dev/null``, one per
core by default), it starts ``armplan driver --sim`` ``--starts`` times
(each in a private runtime directory of its own) and counts the starts
that reach "ready" within the driver's own start-up deadline, then runs the
lab task's trajectory (``armplan plan --pick 2,2 --place 9,9``) with
``armplan driver --sim --run`` ``--runs`` times and counts the runs that
finish. It prints each failure's last line.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _armplan(*args: str, env: dict[str, str], **kwargs) -> subprocess.Popen:  # type: ignore[no-untyped-def]
    return subprocess.Popen([sys.executable, "-m", "transport.cli", *args], cwd=REPO, env=env,
                            stdin=subprocess.DEVNULL, **kwargs)


def start_once(timeout_s: float) -> tuple[bool, float, str]:
    """One ``armplan driver --sim``: whether it got ready, in how long, and its last line."""
    runtime = Path(tempfile.mkdtemp(prefix="ap-load-"))
    env = {**os.environ, "XDG_RUNTIME_DIR": str(runtime)}
    started = time.monotonic()
    process = _armplan("driver", "--sim", env=env, stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True)
    last, ready = "", False
    try:
        assert process.stdout is not None
        while time.monotonic() - started < timeout_s:
            line = process.stdout.readline()
            if not line:
                break
            last = line.strip()
            if "ready on" in line:
                ready = True
                break
        return ready, time.monotonic() - started, last
    finally:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5)
        shutil.rmtree(runtime, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--starts", type=int, default=20)
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--hogs", type=int, default=os.cpu_count() or 2)
    args = parser.parse_args()
    hogs = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(args.hogs)]
    try:
        load = os.getloadavg()[0]
        times, failures = [], []
        for _ in range(args.starts):
            ready, seconds, last = start_once(60.0)
            (times if ready else failures).append(seconds if ready else last)
        print(f"starts: {len(times)} of {args.starts} ready (median "
              f"{sorted(times)[len(times) // 2] if times else float('nan'):.2f} s, max "
              f"{max(times, default=float('nan')):.2f} s) beside {args.hogs} hogs")
        for line in failures:
            print(f"  failed: {line}")
        env = dict(os.environ)
        plan = Path(tempfile.mkdtemp(prefix="ap-load-")) / "pick.json"
        subprocess.run([sys.executable, "-m", "transport.cli", "plan", "--pick", "2,2",
                        "--place", "9,9", "--json", str(plan)], cwd=REPO, env=env, check=True,
                       stdout=subprocess.DEVNULL)
        done, lines = 0, []
        for _ in range(args.runs):
            runtime = Path(tempfile.mkdtemp(prefix="ap-load-"))
            result = subprocess.run(
                [sys.executable, "-m", "transport.cli", "driver", "--sim", "--run", str(plan)],
                cwd=REPO, env={**env, "XDG_RUNTIME_DIR": str(runtime)}, capture_output=True,
                text=True, timeout=180, check=False)
            shutil.rmtree(runtime, ignore_errors=True)
            done += result.returncode == 0
            lines.append((result.stdout + result.stderr).strip().splitlines()[-1:])
        print(f"lab task runs: {done} of {args.runs} finished beside {args.hogs} hogs "
              f"(load average {load:.1f} at start, {os.getloadavg()[0]:.1f} at the end)")
        for line in lines:
            print(f"  {line[0] if line else ''}")
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


if __name__ == "__main__":
    main()
