"""Benchmark (not a test): the driver's bus cycle against the lab report's.

On one emulated bus (the MX-28 emulator in its own process, reached through
the real dynamixel-sdk over a pty), measures back-to-back cycles of:

* ``driver``: one GroupSyncWrite of goal position + moving speed to all six
  servos and one GroupBulkRead of position, speed, load, voltage and
  temperature from all six (what the executor does every cycle);
* ``lab report``: one WRITE of goal position per joint (five), each waiting
  for its status packet (the report's per-joint blocking writes, goals only,
  no feedback);
* ``lab report + reads``: the same plus one READ of the same eight state
  bytes per servo, i.e. the report's method with the feedback the driver has.

Cycle rate is the inverse of the mean wall time of a cycle; bytes per cycle
are counted at the emulator, both directions; wire time is bytes x 10 us at
1 Mbps. The emulator charges wire time; with ``--adapter-latency-ms`` it also
delays every reply as a USB-serial adapter does (FTDI: 16 ms by default, 1 ms
as set for Dynamixel buses). Ratios are taken within one run.

Usage: ``python bench/bench_driver.py [--cycles N] [--adapter-latency-ms 0 1]
[--json out.json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from driver.bus import Bus
from driver.control_table import MX28
from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from driver.exceptions import CommError
from scenes import DEFAULT_ROBOT
from scenes.model import Robot, load_robot
from transport.driver_cli import home_positions

BYTE_S = 10e-6  # [s] per byte at 1 Mbps (8N1)


def _goals(robot: Robot, k: int) -> list[int]:
    """Goals of cycle ``k``: a slow sine around home, so the servos move."""
    q = robot.q_home + 0.3 * math.sin(2 * math.pi * k / 200.0)
    ticks = [int(t) for t in robot.to_ticks(np.clip(q, robot.lower, robot.upper))]
    return [*ticks, robot.gripper.open_tick]


def _measure(emulator: EmulatorProcess, cycles: int, step: Callable[[int], None]) -> dict[str, Any]:
    for k in range(20):  # warm up
        step(k)
    emulator.reset_counts()
    durations, failures = [], 0
    for k in range(cycles):
        started = time.perf_counter()
        try:
            step(k)
        except CommError:
            failures += 1
        durations.append(time.perf_counter() - started)
    counts = emulator.counts()
    d = np.array(durations)
    bytes_per_cycle = (counts["bytes_in"] + counts["bytes_out"]) / cycles
    return {
        "cycles": cycles,
        "cycle_ms_mean": float(d.mean() * 1e3),
        "cycle_ms_p99": float(np.percentile(d, 99) * 1e3),
        "rate_hz": float(1.0 / d.mean()),
        "bytes_per_cycle": bytes_per_cycle,
        "bytes_out_per_cycle": counts["bytes_in"] / cycles,
        "bytes_back_per_cycle": counts["bytes_out"] / cycles,
        "packets_per_cycle": (counts["packets"] + counts["replies"]) / cycles,
        "wire_ms_per_cycle": bytes_per_cycle * BYTE_S * 1e3,
        "round_trips_per_cycle": (counts["packets"] - counts["sync_write"]) / cycles,
        "comm_failures": failures,
        "fits_100_hz": bool(np.percentile(d, 99) < 0.010),
    }


def run(cycles: int, adapter_latency_ms: float) -> dict[str, Any]:
    """Measure the three methods on a fresh emulator."""
    robot = load_robot(DEFAULT_ROBOT)
    config = EmulatorConfig(
        positions=home_positions(robot), adapter_latency_s=adapter_latency_ms / 1000.0
    )
    with EmulatorProcess(config) as emulator:
        bus = Bus(robot, emulator.path)
        bus.open()
        bus.setup()
        ids = [s.servo_id for s in bus.servos]
        joint_ids = [j.servo_id for j in robot.joints]
        speeds = [2.0] * len(ids)

        def driver_cycle(k: int) -> None:
            bus.write_goals(_goals(robot, k), speeds)
            bus.read_state()

        def report_cycle(k: int) -> None:
            for servo_id, tick in zip(joint_ids, _goals(robot, k), strict=False):
                bus.write(servo_id, MX28.goal_position, tick)

        def report_with_reads(k: int) -> None:
            report_cycle(k)
            for servo_id in ids:  # one READ of the same 8 state bytes per servo
                bus.read_bytes(servo_id, MX28.present_position.address, 8)

        results = {
            "driver": _measure(emulator, cycles, driver_cycle),
            "lab report": _measure(emulator, cycles, report_cycle),
            "lab report + reads": _measure(emulator, cycles, report_with_reads),
        }
        bus.close()
    driver, report = results["driver"], results["lab report"]
    feedback = results["lab report + reads"]
    return {
        "adapter_latency_ms": adapter_latency_ms,
        "methods": results,
        "ratios": {
            "rate_driver_over_report": driver["rate_hz"] / report["rate_hz"],
            "rate_driver_over_report_with_reads": driver["rate_hz"] / feedback["rate_hz"],
            "bytes_driver_over_report": driver["bytes_per_cycle"] / report["bytes_per_cycle"],
            "bytes_driver_over_report_with_reads": (
                driver["bytes_per_cycle"] / feedback["bytes_per_cycle"]
            ),
        },
    }


def _table(result: dict[str, Any]) -> str:
    lines = [
        f"adapter latency {result['adapter_latency_ms']:g} ms",
        f"{'method':<20} {'rate Hz':>8} {'ms/cycle':>9} {'p99 ms':>7} {'bytes':>6} "
        f"{'wire ms':>8} {'trips':>6} {'100 Hz':>6} {'fails':>5}",
    ]
    for name, m in result["methods"].items():
        lines.append(
            f"{name:<20} {m['rate_hz']:>8.0f} {m['cycle_ms_mean']:>9.2f} {m['cycle_ms_p99']:>7.2f} "
            f"{m['bytes_per_cycle']:>6.0f} {m['wire_ms_per_cycle']:>8.2f} "
            f"{m['round_trips_per_cycle']:>6.0f} {'yes' if m['fits_100_hz'] else 'no':>6} "
            f"{m['comm_failures']:>5d}"
        )
    r = result["ratios"]
    lines.append(
        f"driver / lab report: rate x{r['rate_driver_over_report']:.2f}, "
        f"bytes x{r['bytes_driver_over_report']:.2f}; "
        f"driver / lab report + reads: rate x{r['rate_driver_over_report_with_reads']:.2f}, "
        f"bytes x{r['bytes_driver_over_report_with_reads']:.2f}"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cycles", type=int, default=500)
    parser.add_argument("--adapter-latency-ms", type=float, nargs="+", default=[0.0, 1.0])
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    args = parser.parse_args(argv)
    results = []
    for latency in args.adapter_latency_ms:
        result = run(args.cycles, latency)
        print(_table(result), flush=True)
        print()
        results.append(result)
    if args.json:
        payload = {
            "benchmark": "bench_driver",
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cycles": args.cycles,
            "runs": results,
        }
        Path(args.json).write_text(json.dumps(payload, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
