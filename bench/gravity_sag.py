"""Benchmark: the arm's sag under gravity, with and without compensation.

Not a test: ``python -m bench.gravity_sag``. On the emulator with gravity,
the emulated arm's link masses scaled by ``MASS_SCALE`` (up to 30 % off the
robot file's) and an unmodelled 30 g at the tool (tests/driver/test_gravity.py's
arm), through the real SDK: the pose the arm rests in after setup, against
home, and the lab task's largest gap between the present positions and the
plan at the same trajectory time, per joint, with the driver's gravity
compensation off and on. Uncompensated, the task is planned from where the
arm sags (a plan from home is refused: it starts too far from the arm).
"""

from __future__ import annotations

import time

import numpy as np

from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from driver.executor import Executor, ExecutorOptions
from driver.gravity_world import GravityConfig
from driver.lag import fit_lag
from driver.state import Status
from driver.table_world import TableWorld
from driver.validation import validate_trajectory
from planner.plan import Planner
from scenes import DEFAULT_SCENE
from scenes.scene import load_scene
from transport.driver_cli import home_positions

MASS_SCALE = (1.2, 1.25, 0.8, 1.3, 0.75)
PAYLOAD_KG = 0.03


def run(compensate: bool) -> str:
    """One lab task on the gravity emulator; a line of figures."""
    scene = load_scene(DEFAULT_SCENE)
    robot = scene.robot
    config = EmulatorConfig(positions=home_positions(robot), world=TableWorld.of_scene(scene),
                            gravity=GravityConfig(robot.source, MASS_SCALE, PAYLOAD_KG))
    emulator = EmulatorProcess(config)
    executor = Executor(robot, emulator.path, ExecutorOptions(
        record=True, comm_timeout_s=0.3, compensate_gravity=compensate))
    try:
        executor.start()
        executor.wait_for(lambda s: s.status is Status.IDLE, 10.0)
        time.sleep(0.5)
        start = np.array(executor.state().q_rad)
        task = Planner(scene).pick_and_place(robot.q_home if compensate else start,
                                             (2, 2), (9, 9)).trajectory
        accepted = executor.execute(task)
        state = executor.wait_idle(accepted.expected_s + 20.0)
        rows = [r for r in executor.command_log() if r.trajectory_id == accepted.trajectory_id]
        _, gap = fit_lag(robot, validate_trajectory(robot, task, start), rows)
        worst = np.degrees(np.abs(gap).max(axis=0) * robot.rad_per_tick)
        fault = state.last_fault.code if state.last_fault else "none"
        return (f"compensation {'on ' if compensate else 'off'}: rest - home "
                f"{np.round(np.degrees(start - robot.q_home), 2)} deg; largest gap per joint "
                f"{np.round(worst, 2)} deg; task {'finished' if state.finished_trajectory_id == accepted.trajectory_id else 'not finished'} "  # noqa: E501
                f"(fault: {fault})")
    finally:
        executor.close()
        emulator.stop()


def main() -> int:
    print(f"emulated masses x {MASS_SCALE}, {1e3 * PAYLOAD_KG:.0f} g unmodelled at the tool")
    for compensate in (False, True):
        print(run(compensate))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
