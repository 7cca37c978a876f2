"""Benchmark: the lab task's cycle as the driver executes it.

Not a test: ``python -m bench.bench_executed [--json F]``. The lab task
(home -> pick (2, 2) -> place (9, 9) -> home), executed on the emulated bus
(the MX-28 emulator on a pty, its table holding the lab totem) through the
driver and the real dynamixel-sdk, from ``execute`` until the driver is idle
again. The same driver executes three trajectories, one run each:

- **flow**: the planner as shipped;
- **stop**: the same planner stopping above every cell
  (``PlannerOptions(flow=False)``);
- **filed**: the planner when issue 16 was filed (commit ffc2509: every part
  rest to rest, the gripper opening above the pick), its trajectory as that
  commit's ``armplan plan --pick 2,2 --place 9,9 --json`` wrote it
  (bench/data/lab_task_ffc2509.json.gz). The robot file and the lab scene,
  so the limits, are unchanged since.

The cycle includes the gripper's holds as the driver makes them: a close
holds its actuation time, an open until the gripper reports it open.
"""

from __future__ import annotations

import argparse
import gzip
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from driver.bus import BusOptions
from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from driver.executor import Executor, ExecutorOptions
from driver.table_world import TableWorld
from planner.plan import Planner, PlannerOptions
from scenes import DEFAULT_SCENE
from scenes.scene import Scene, load_scene
from scenes.trajectory import Trajectory
from transport.driver_cli import home_positions

FILED = Path(__file__).resolve().parent / "data" / "lab_task_ffc2509.json.gz"


def lab_emulator(scene: Scene, folder: Path, adapter_latency_s: float = 0.0) -> EmulatorProcess:
    """The MX-28 emulator in its own process, the arm at home with the
    gripper open, its table holding the scene's totems, its pty linked in
    ``folder``; the adapter adds ``adapter_latency_s`` to every reply."""
    return EmulatorProcess(EmulatorConfig(
        positions=home_positions(scene.robot), link=str(folder / "ttyDXL"),
        world=TableWorld.of_scene(scene), adapter_latency_s=adapter_latency_s))


def execute_all(scene: Scene, trajectories: list[Trajectory],
                adapter_latency_s: float = 0.0) -> list[dict[str, Any]]:
    """Execute ``trajectories`` one after the other on one fresh emulated bus
    (its table holding the scene's totems; the adapter adding
    ``adapter_latency_s`` to every reply): for each, the wall time from
    ``execute`` to idle [s] and how it ended."""
    robot = scene.robot
    out = []
    with tempfile.TemporaryDirectory(prefix="armplan-bench-") as tmp:
        emulator = lab_emulator(scene, Path(tmp), adapter_latency_s)
        options = ExecutorOptions(bus=BusOptions(
            latency_timer_ms=max(BusOptions().latency_timer_ms, 2e3 * adapter_latency_s)))
        executor = Executor(robot, emulator.path, options)
        try:
            executor.start()
            for trajectory in trajectories:
                started = time.monotonic()
                accepted = executor.execute(trajectory)
                state = executor.wait_idle(accepted.expected_s + 10.0)
                out.append({"motion_s": trajectory.duration_s,
                            "cycle_s": time.monotonic() - started,
                            "upper_bound_s": accepted.expected_s,
                            "status": state.status.value,
                            "fault": None if state.fault is None else state.fault.message})
        finally:
            executor.close()
            emulator.stop()
    return out


def execute(scene: Scene, trajectory: Trajectory,
            adapter_latency_s: float = 0.0) -> dict[str, Any]:
    """:func:`execute_all` of one trajectory."""
    return execute_all(scene, [trajectory], adapter_latency_s)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    scene = load_scene(DEFAULT_SCENE)
    q_home = scene.robot.q_home
    with gzip.open(FILED, "rt") as stream:
        filed = Trajectory.from_json(json.load(stream))
    runs = {
        "flow": Planner(scene).pick_and_place(q_home, (2, 2), (9, 9)).trajectory,
        "stop": Planner(scene, PlannerOptions(flow=False)).pick_and_place(
            q_home, (2, 2), (9, 9)).trajectory,
        "filed": filed,
    }
    out = {name: execute(scene, trajectory) for name, trajectory in runs.items()}
    for name in ("stop", "filed"):
        out[f"flow_over_{name}"] = out["flow"]["cycle_s"] / out[name]["cycle_s"]
    for name in runs:
        r = out[name]
        print(f"{name:5s}  motion {r['motion_s']:.2f} s  executed {r['cycle_s']:.2f} s "
              f"({r['status']}{', ' + r['fault'] if r['fault'] else ''})")
    print(f"flow / stop {out['flow_over_stop']:.3f}, flow / filed {out['flow_over_filed']:.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
