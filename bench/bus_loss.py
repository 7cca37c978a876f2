"""Benchmark: the driver's comm timeouts on a loaded machine.

Not a test: ``python -m bench.bus_loss [--moves 10] [--cuts 10] [--hogs 2]``.
Beside ``--hogs`` busy loops (``yes > /dev/null``), for each timing setting
(the real bus's defaults, and ``--sim``'s), it drives the emulator in a
process of its own through the real SDK, as ``armplan driver --sim`` does:

* ``--moves`` motions back and forth (1.9 rad/s peak): any fault there is a
  false alarm, since nothing was cut;
* ``--cuts`` power cuts past servo 2 in the middle of a motion: the time
  from the cut to the ``bus_lost`` fault (the executor's own clock), the
  bound it must stay within (``4/3 * comm_timeout_s`` plus a cycle), and
  whether the fault was ``bus_lost``.

It prints the bulk reads' reply counts (in time, late, lost) and reply
times of each setting.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from driver.bus import BusOptions
from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from driver.executor import READS_PER_COMM_TIMEOUT, Executor, ExecutorOptions
from driver.moves import point_to_point
from driver.state import Status
from scenes.model import Robot, load_robot
from transport.driver_cli import DEFAULT_ROBOT, SIM_COMM_TIMEOUT_S, SIM_LATENCY_MS, home_positions

OFFSET = np.array([0.9, -0.5, 0.6, 0.4, -1.2])
"""A long move from home [rad] (the executor tests' own)."""
PAST_THE_BREAK = [3, 4, 5, 6]
SETTINGS = {
    "real bus defaults": (BusOptions().latency_timer_ms, ExecutorOptions().comm_timeout_s),
    "--sim defaults": (SIM_LATENCY_MS, SIM_COMM_TIMEOUT_S),
}


def _move(robot: Robot, executor: Executor, there: bool) -> tuple[str, float]:
    """One motion to the offset pose (or back home): its end status and its expected time."""
    q_now = np.array(executor.state().q_rad)
    goal = robot.q_home + OFFSET if there else robot.q_home
    accepted = executor.execute(point_to_point(robot, q_now, goal))
    state = executor.wait_idle(4 * accepted.expected_s + 5.0)
    return (state.fault.cause if state.fault else state.status.value), accepted.expected_s


def _reset(executor: Executor) -> None:
    """Reset until idle (the servos answer again a moment after their power)."""
    for _ in range(20):
        if executor.reset().status is Status.IDLE:
            return
        time.sleep(0.1)
    raise RuntimeError(f"no reset: {executor.state().fault}")


def run_setting(robot: Robot, latency_ms: float, comm_timeout_s: float, moves: int,
                cuts: int) -> dict[str, object]:
    """Moves and cuts on one emulator with one timing setting."""
    with tempfile.TemporaryDirectory(prefix="ap-busloss-") as tmp:
        emulator = EmulatorProcess(EmulatorConfig(positions=home_positions(robot),
                                                  link=str(Path(tmp) / "ttyDXL")))
        options = ExecutorOptions(bus=BusOptions(latency_timer_ms=latency_ms),
                                  comm_timeout_s=comm_timeout_s)
        executor = Executor(robot, emulator.path, options)
        ends: list[str] = []
        detections: list[float] = []
        causes: list[str] = []
        try:
            executor.start()
            state = executor.wait_for(lambda s: s.status is Status.IDLE, 20.0)  # as the CLI
            if state.status is not Status.IDLE:
                raise RuntimeError(f"no bus: {state.fault}")
            for k in range(moves):
                ends.append(_move(robot, executor, there=k % 2 == 0)[0])
                if executor.state().status is Status.FAULT:
                    _reset(executor)
            _move(robot, executor, there=False)
            for _ in range(cuts):
                q_now = np.array(executor.state().q_rad)
                executor.execute(point_to_point(robot, q_now, robot.q_home + OFFSET))
                executor.wait_for(lambda s: (s.progress_s or 0.0) > 0.3, 10.0)
                cut_s = time.monotonic()
                emulator.cut_power(PAST_THE_BREAK)
                state = executor.wait_for(lambda s: s.status is Status.FAULT, 10.0)
                fault = state.fault
                causes.append(fault.cause if fault else state.status.value)
                if fault is not None:
                    detections.append(fault.t_s - cut_s)
                emulator.restore_power(PAST_THE_BREAK)
                _reset(executor)
                _move(robot, executor, there=False)
            replies = executor.state().replies
            failed_reads = executor.state().comm_errors
        finally:
            executor.close()
            emulator.stop()
    return {"ends": ends, "detections": detections, "causes": causes, "replies": replies,
            "failed_reads": failed_reads}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--moves", type=int, default=10)
    parser.add_argument("--cuts", type=int, default=10)
    parser.add_argument("--hogs", type=int, default=2)
    args = parser.parse_args()
    robot = load_robot(DEFAULT_ROBOT)
    hogs = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(args.hogs)]
    try:
        print(f"beside {args.hogs} hogs, load average {os.getloadavg()[0]:.1f} at start")
        for name, (latency_ms, comm_timeout_s) in SETTINGS.items():
            result = run_setting(robot, latency_ms, comm_timeout_s, args.moves, args.cuts)
            ends, detections = result["ends"], result["detections"]
            bound_s = (1 + 1 / READS_PER_COMM_TIMEOUT) * comm_timeout_s + 0.01
            print(f"{name} (latency timer {latency_ms:g} ms, comm timeout {comm_timeout_s:g} s):")
            print(f"  moves: {ends.count('idle')} of {len(ends)} ended idle; "  # type: ignore[attr-defined]
                  f"other ends: {[e for e in ends if e != 'idle']}")  # type: ignore[attr-defined]
            causes = result["causes"]
            print(f"  cuts: {causes.count('bus_lost')} of {len(causes)} bus_lost; "  # type: ignore[attr-defined]
                  f"detected after median {statistics.median(detections):.3f} s, "  # type: ignore[arg-type]
                  f"max {max(detections):.3f} s (bound {bound_s:.3f} s)")  # type: ignore[type-var]
            print(f"  failed bulk reads: {result['failed_reads']}; replies: {result['replies']}")
            print(f"  load average {os.getloadavg()[0]:.1f}")
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
