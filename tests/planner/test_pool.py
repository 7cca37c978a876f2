"""Planner worker processes (planner/pool.py): real processes, real planners."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from planner.exceptions import BeyondJointLimits
from planner.plan import Planner
from planner.pool import PlannerCrashed, PlannerPool


class StuckPlanner:
    """A planner whose joint motions never end (module level: workers import it)."""

    def __init__(self, scene) -> None:  # type: ignore[no-untyped-def]
        self.inner = Planner(scene)

    def plan_to_joints(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        time.sleep(600.0)

    def plan_to_cell(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        return self.inner.plan_to_cell(*args, **kwargs)


def test_a_worker_plans_what_this_process_plans_and_raises_typed_errors(scene):
    pool = PlannerPool(scene, 1, warm_up=False)
    try:
        there = pool.plan_to_cell(scene.robot.q_home, (9, 9))
        here = Planner(scene).plan_to_cell(scene.robot.q_home, (9, 9))
        assert np.allclose(there.trajectory.q, here.trajectory.q, atol=1e-9)
        assert there.trajectory.duration_s == pytest.approx(here.trajectory.duration_s)
        with pytest.raises(BeyondJointLimits) as raised:
            pool.plan_to_cell(scene.robot.q_home, (5, 6))
        assert raised.value.code == "beyond_joint_limits"
        assert raised.value.detail()["joint"] == "elbow"
    finally:
        pool.close()


def test_a_killed_worker_fails_its_call_and_the_pool_serves_on(scene):
    pool = PlannerPool(scene, 1, warm_up=False, factory=StuckPlanner)
    outcome: list[BaseException] = []

    def stuck() -> None:
        try:
            pool.plan_to_joints(scene.robot.q_home, scene.robot.q_home)
        except BaseException as error:  # the test reads it
            outcome.append(error)

    try:
        caller = threading.Thread(target=stuck)
        caller.start()
        deadline = time.monotonic() + 60.0
        while not pool.pids() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # the call is in the worker, asleep
        for pid in pool.pids():
            os.kill(pid, signal.SIGKILL)
        caller.join(60.0)
        assert not caller.is_alive()
        assert len(outcome) == 1 and isinstance(outcome[0], PlannerCrashed), outcome
        assert outcome[0].code == "planner_crashed"
        # A new worker serves the next call.
        result = pool.plan_to_cell(scene.robot.q_home, (9, 9))
        assert result.trajectory.duration_s > 0.0
        assert pool.restarts == 1
    finally:
        pool.close()


def test_a_free_worker_that_died_is_replaced_before_a_call_reaches_it(scene):
    pool = PlannerPool(scene, 1, warm_up=False)
    try:
        pool.start(timeout_s=60.0)
        pid, = pool.pids()
        os.kill(pid, signal.SIGKILL)
        # Until the forkserver has reaped it: a zombie's other threads may
        # still be ending, and until they have, nothing says it has exited.
        deadline = time.monotonic() + 10.0
        while os.path.exists(f"/proc/{pid}") and time.monotonic() < deadline:
            time.sleep(0.02)
        # No call was in it: the next call plans, on a new worker.
        assert pool.plan_to_cell(scene.robot.q_home, (9, 9)).trajectory.duration_s > 0.0
        assert pool.restarts == 1 and pool.pids() != [pid]
    finally:
        pool.close()


class DyingPlanner:
    """A planner whose process ends while it starts (a segfault, the OOM killer)."""

    def __init__(self, scene) -> None:  # type: ignore[no-untyped-def]
        os._exit(3)


def test_a_worker_that_dies_while_starting_fails_start_and_calls_without_hanging(scene):
    pool = PlannerPool(scene, 1, warm_up=False, factory=DyingPlanner)
    try:
        with pytest.raises(PlannerCrashed) as raised:
            pool.start(timeout_s=60.0)
        assert "while starting (exit code 3)" in str(raised.value)
        # Each call starts a worker again, and fails when that one dies too.
        for attempt in (1, 2):
            with pytest.raises(PlannerCrashed, match="exit code 3"):
                pool.plan_to_cell(scene.robot.q_home, (9, 9))
            assert pool.restarts == attempt
    finally:
        pool.close()
    assert pool.pids() == [] or all(not _running(pid) for pid in pool.pids())


def test_two_workers_plan_two_calls_at_once(scene):
    # Each call holds a worker of its own: two concurrent calls run at the
    # same time in two processes, and a third waits until one is free.
    pool = PlannerPool(scene, 2, warm_up=False, factory=SlowPlanner)

    def calls(count: int) -> list[tuple[int, float, float]]:
        done: list[tuple[int, float, float]] = []
        callers = [threading.Thread(target=lambda: done.append(pool.plan_to_cell()))
                   for _ in range(count)]
        for caller in callers:
            caller.start()
        for caller in callers:
            caller.join(60.0)
        return sorted(done, key=lambda call: call[1])

    try:
        pool.start(timeout_s=60.0)
        calls(2)  # both workers have started
        first, second, third = calls(3)
        assert first[0] != second[0] and {first[0], second[0]} == set(pool.pids())
        assert second[1] < first[2]  # they overlap
        assert third[1] >= min(first[2], second[2])  # it waited for a free worker
    finally:
        pool.close()


class SlowPlanner:
    """A planner whose every plan takes 0.5 s: (process id, start, end) [s]."""

    def __init__(self, scene) -> None:  # type: ignore[no-untyped-def]
        pass

    def plan_to_cell(self):  # type: ignore[no-untyped-def]
        started = time.time()
        time.sleep(0.5)
        return os.getpid(), started, time.time()


OWNER = """
import sys, time
from planner.pool import PlannerPool
from scenes.scene import load_scene
if __name__ == "__main__":
    pool = PlannerPool(load_scene(sys.argv[1]), 2, warm_up=False)
    pool.start()
    while len(pool.pids()) < 2:
        time.sleep(0.05)
    print(*pool.pids(), flush=True)
    time.sleep(600)
"""


def test_workers_end_when_their_owner_is_killed(tmp_path, scene):
    import subprocess
    import sys

    script = tmp_path / "owner.py"
    script.write_text(OWNER)
    owner = subprocess.Popen([sys.executable, str(script), scene.source],
                             stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in owner.stdout.readline().split()]  # type: ignore[union-attr]
        assert len(pids) == 2
        owner.kill()
        owner.wait(10)
        deadline = time.monotonic() + 20.0
        alive = pids
        while alive and time.monotonic() < deadline:
            time.sleep(0.1)
            alive = [pid for pid in pids if _running(pid)]
        assert alive == [], "workers outlived their owner"
    finally:
        if owner.poll() is None:
            owner.kill()


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


PRELOADED = """
import os, sys
from planner import preload
from planner.pool import process_pool, start_forkserver
from scenes import DEFAULT_SCENE


def planners_here():
    # In the worker, before it plans anything: the planners it has from the
    # forkserver, and how many NLPs each has loaded or built.
    return [(key[0], p.optimizer.loads + p.optimizer.builds) for key, p in
            preload.PLANNERS.items()]


if __name__ == "__main__":
    start_forkserver(DEFAULT_SCENE if sys.argv[1] == "preload" else None)
    assert "ARMPLAN_PRELOAD_SCENE" not in os.environ  # only the forkserver's
    pool = process_pool(1, os.getpid, ())
    print(pool.submit(planners_here).result())
    pool.shutdown()
"""


@pytest.mark.parametrize("mode", ["preload", "plain"])
def test_the_forkserver_builds_the_scenes_planner_once_for_every_worker(tmp_path, mode):
    # A fresh process, so a fresh forkserver: with the scene, a worker forks
    # with its planner and both free-move NLPs already loaded; without, none.
    import subprocess
    import sys
    from pathlib import Path

    from scenes import DEFAULT_SCENE

    script = tmp_path / "preloaded.py"
    script.write_text(PRELOADED)
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, str(script), mode], capture_output=True, text=True,
                          timeout=120, cwd=root, env={**os.environ, "PYTHONPATH": str(root)})
    assert done.returncode == 0, done.stderr
    planners = eval(done.stdout.strip())  # a list of (path, count) tuples
    if mode == "plain":
        assert planners == []
    else:
        assert planners == [(str(Path(DEFAULT_SCENE).resolve()), 2)]


def test_a_preloaded_planner_serves_only_its_own_scene(scene, monkeypatch):
    from dataclasses import replace

    from planner import preload
    from scenes import DEFAULT_SCENE
    from scenes.scene import load_scene

    monkeypatch.setattr(preload, "PLANNERS", {})
    preload._preload(str(DEFAULT_SCENE), carrying=False)
    planner, = preload.PLANNERS.values()
    assert preload.preloaded(load_scene(DEFAULT_SCENE)) is planner
    # The same file changed in memory, or other totems: not this planner.
    assert preload.preloaded(replace(scene, max_tilt_rad=0.0)) is None
    assert preload.preloaded(scene.with_totems(())) is None
    assert preload.preloaded(replace(scene, source="<memory>")) is None
