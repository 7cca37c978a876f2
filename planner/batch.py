"""Batch planning over the table: full-plan workspace maps, pick→place
matrices and sweeps over several scene files.

A batch is a list of small tasks (one cell, or one pick→place pair) run by
one function, :func:`run_task`, in this process (``workers=1``), on a local
process pool (the default, one worker per core) or on a Dask distributed
cluster (``scheduler="tcp://HOST:PORT"``). Tasks carry the scene *file* and
its digest, never a planner: each worker process keeps one
:class:`~planner.plan.Planner` per scene in a module-level cache, so every
NLP shape is built once per worker and reused by all its tasks.

Results are sorted by cell and rounded; wall-clock figures live only in
each result's ``"timing"`` section, so :func:`deterministic` of the same
scene's result is the same JSON whatever ran it.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import as_completed
from dataclasses import dataclass
from typing import Any

from planner.ik import solve_ik
from planner.plan import Planner, PlanResult
from planner.pool import process_pool
from planner.scene_ref import SceneLike, SceneRef, scene_digest, scene_ref
from planner.workspace import CellReach, Reach, ik_map, ik_map_to_json
from scenes.exceptions import ArmplanError, InvalidInput
from scenes.scene import Cell, Scene, Totem, load_scene

__all__ = [
    "BATCH_VERSION",
    "clear_planner_cache",
    "deterministic",
    "plan_map",
    "plan_pairs",
    "run_task",
    "scene_ref",
    "summary_line",
    "sweep",
]

log = logging.getLogger(__name__)

BATCH_VERSION = 1
DIGITS = 6
"""Decimals kept in the JSON: 1 µs, 1 µm, 1 µrad."""
CONNECT_TIMEOUT_S = 10.0
"""How long to wait for a Dask scheduler to answer [s]."""

# --- tasks and the per-worker planner cache --------------------------------


@dataclass(frozen=True)
class Task:
    """One plan from home: to ``cells[0]``, or pick ``cells[0]`` place ``cells[1]``."""

    scene: SceneRef
    cells: tuple[Cell, ...]


_PLANNERS: dict[tuple[str, str, tuple[Totem, ...]], tuple[Planner, threading.Lock]] = {}
_CACHE_LOCK = threading.Lock()


def _planner(ref: SceneRef) -> tuple[Planner, threading.Lock]:
    """This process's planner for ``ref``, built on first use."""
    with _CACHE_LOCK:
        if ref.key not in _PLANNERS:
            scene = load_scene(ref.path)
            if scene_digest(scene) != ref.digest:
                from scenes.exceptions import ConfigError

                raise ConfigError(ref.path, "scene", "this worker's copy differs from the "
                                  "file the batch was started with")
            if scene.totems != ref.totems:
                scene = scene.with_totems(ref.totems)
            # the forkserver's, when it built this scene's (planner.preload)
            from planner.preload import preloaded

            planner = preloaded(scene) or Planner(scene)
            _PLANNERS[ref.key] = (planner, threading.Lock())
        return _PLANNERS[ref.key]


def clear_planner_cache() -> None:
    """Forget this process's planners (the next batch builds its NLPs again)."""
    with _CACHE_LOCK:
        _PLANNERS.clear()


def _init_worker(refs: Sequence[SceneRef]) -> None:
    """Pool initializer: one planner per scene in each worker process."""
    for ref in refs:
        _planner(ref)


def _round(value: float) -> float | None:
    return round(float(value), DIGITS) if math.isfinite(value) else None


def _error_json(error: BaseException) -> dict[str, Any]:
    if isinstance(error, ArmplanError):
        return {"code": error.code, "message": str(error), "detail": error.detail()}
    return {"code": "internal", "message": f"{type(error).__name__}: {error}", "detail": {}}


def _red_error(planner: Planner, cell: Cell) -> ArmplanError:
    """The typed IK error of a red cell, without planning anything."""
    scene = planner.scene
    if cell == scene.robot_cell:
        return InvalidInput("cell", f"{cell} is the robot's own cell")
    try:
        solve_ik(scene.robot, scene.grasp_position(cell))
    except ArmplanError as error:
        return error
    return InvalidInput("cell", f"{cell}: {planner.reach[cell].reason}")


def run_task(task: Task) -> dict[str, Any]:
    """Plan one task from home with this process's planner.

    Returns:
        ``{"plan": ..., "solve_ms": ..., "stages_ms": ..., "pid": ..., "builds": ...,
        "loads": ...}``;
        ``plan`` is deterministic, the rest is timing. A failure is a plan
        with ``success`` false and the typed error's code, message and data.
    """
    planner, lock = _planner(task.scene)
    with lock:  # a Dask worker may run several threads; a planner is not re-entrant
        started = time.perf_counter()
        stages: dict[str, float] = {}
        try:
            red = [c for c in task.cells if planner.reach[c].status is Reach.RED]
            if red:
                raise _red_error(planner, red[0])
            q_home = planner.robot.q_home
            result: PlanResult
            if len(task.cells) == 1:
                result = planner.plan_to_cell(q_home, task.cells[0])
            else:
                result = planner.pick_and_place(q_home, task.cells[0], task.cells[1])
        except Exception as error:
            if not isinstance(error, ArmplanError):
                log.warning("task %s failed unexpectedly", task.cells, exc_info=True)
            plan: dict[str, Any] = {"success": False, "error": _error_json(error)}
        else:
            stages = {k: round(v, 3) for k, v in result.timing_ms.items()}
            plan = {
                "success": True,
                "duration_s": _round(result.trajectory.duration_s),
                "min_clearance_m": _round(result.min_clearance_m),
                "q_final_rad": [_round(v) for v in result.branches[-1]],
            }
        solve_ms = 1e3 * (time.perf_counter() - started)
        builds, loads = planner.optimizer.builds, planner.optimizer.loads
    return {"plan": plan, "solve_ms": round(solve_ms, 3), "stages_ms": stages,
            "pid": os.getpid(), "builds": builds, "loads": loads}


# --- running a list of tasks --------------------------------------------------


class _Progress:
    """A one-line bar on stderr, drawn at most ten times a second."""

    def __init__(self, total: int, label: str, enabled: bool) -> None:
        self.total, self.label, self.enabled = total, label, enabled and total > 0
        self.done, self.started, self.drawn = 0, time.perf_counter(), 0.0

    def step(self) -> None:
        self.done += 1
        now = time.perf_counter()
        if self.enabled and (now - self.drawn > 0.1 or self.done == self.total):
            self.drawn = now
            filled = int(30 * self.done / self.total)
            sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (30 - filled)}] "
                             f"{self.done}/{self.total} {now - self.started:5.1f} s")
            if self.done == self.total:
                sys.stderr.write("\n")
            sys.stderr.flush()


def _workers(workers: int | None, tasks: int) -> int:
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
            else (os.cpu_count() or 1)
    if workers < 1:
        raise InvalidInput("workers", f"must be at least 1, got {workers}")
    return max(1, min(workers, tasks))


def _run_inline(tasks: list[Task], bar: _Progress) -> list[dict[str, Any]]:
    out = []
    for task in tasks:
        out.append(run_task(task))
        bar.step()
    return out


def _run_pool(tasks: list[Task], workers: int, bar: _Progress) -> list[dict[str, Any]]:
    refs = list(dict.fromkeys(t.scene for t in tasks))
    out: list[dict[str, Any] | None] = [None] * len(tasks)
    pool = process_pool(workers, _init_worker, (refs,))
    try:
        futures = {pool.submit(run_task, task): index for index, task in enumerate(tasks)}
        for future in as_completed(futures):
            out[futures[future]] = future.result()
            bar.step()
    except BaseException:
        # Ctrl-C or a failed task: drop what has not started instead of
        # running the rest of the batch before re-raising.
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return out  # type: ignore[return-value]


def _run_dask(tasks: list[Task], address: str, bar: _Progress) -> list[dict[str, Any]]:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise InvalidInput("scheduler", "needs dask[distributed] "
                           "(pip install 'armplan[dask]')") from None
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as error:
        raise InvalidInput("scheduler", f"cannot reach {address}: {error}") from None
    with client:
        futures = client.map(run_task, tasks, pure=False)
        index = {future.key: i for i, future in enumerate(futures)}
        out: list[dict[str, Any] | None] = [None] * len(tasks)
        for future in dask_completed(futures):
            out[index[future.key]] = future.result()
            bar.step()
    return out  # type: ignore[return-value]


def _run(
    tasks: list[Task], workers: int | None, scheduler: str | None, progress: bool | None,
    label: str,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run ``tasks``; results in task order and the batch's timing."""
    bar = _Progress(len(tasks), label, sys.stderr.isatty() if progress is None else progress)
    started = time.perf_counter()
    if scheduler is not None:
        results, backend, count = _run_dask(tasks, scheduler, bar), "dask", None
    else:
        count = _workers(workers, len(tasks))
        if count == 1:
            results, backend = _run_inline(tasks, bar), "inline"
        else:
            results, backend = _run_pool(tasks, count, bar), "process_pool"
    wall_s = time.perf_counter() - started
    builds: dict[int, int] = {}
    loads: dict[int, int] = {}
    for result in results:
        builds[result["pid"]] = max(builds.get(result["pid"], 0), result["builds"])
        loads[result["pid"]] = max(loads.get(result["pid"], 0), result["loads"])
    timing = {
        "backend": backend,
        "scheduler": scheduler,
        "workers": count,
        "processes": len(builds),
        "nlp_builds_total": sum(builds.values()),
        "nlp_loads_total": sum(loads.values()),
        "wall_s": round(wall_s, 3),
        "solve_ms_total": round(sum(r["solve_ms"] for r in results), 1),
    }
    return results, timing


# --- the map --------------------------------------------------------------------


def _map_tasks(ref: SceneRef, scene: Scene, cells: list[CellReach]) -> list[Task]:
    """Every cell but the robot's, the expensive (reachable) ones first."""
    reach = {c.cell: c.status for c in cells}
    cells = [c for c in scene.cells if c != scene.robot_cell]
    cells.sort(key=lambda c: reach[c] is Reach.RED)
    return [Task(ref, (cell,)) for cell in cells]


def _map_json(scene: Scene, cells: list[CellReach], tasks: list[Task],
              results: list[dict[str, Any]],
              timing: dict[str, Any]) -> dict[str, Any]:
    by_cell = {t.cells[0]: r for t, r in zip(tasks, results, strict=True)}
    payload = ik_map_to_json(scene, cells)
    payload = {"version": BATCH_VERSION, "kind": "map",
               **{k: v for k, v in payload.items() if k != "version"}}
    robot_error = InvalidInput("cell", f"{scene.robot_cell} is the robot's own cell")
    summary: dict[str, Any] = {s.value: {"cells": 0, "planned": 0} for s in Reach}
    failures: dict[str, int] = {}
    solve_ms = []
    for entry in payload["cells"]:
        cell = (entry["cell"][0], entry["cell"][1])
        result = by_cell.get(cell)
        if result is None:
            plan = {"success": False, "error": _error_json(robot_error)}
        else:
            plan = result["plan"]
            solve_ms.append({"cell": list(cell), "solve_ms": result["solve_ms"],
                             "stages_ms": result["stages_ms"]})
        entry["plan"] = plan
        summary[entry["status"]]["cells"] += 1
        summary[entry["status"]]["planned"] += int(plan["success"])
        if not plan["success"]:
            code = plan["error"]["code"]
            failures[code] = failures.get(code, 0) + 1
    summary["failures"] = dict(sorted(failures.items()))
    payload["summary"] = summary
    payload["timing"] = {**timing, "cells": solve_ms}
    return payload


def plan_map(
    scene_path_or_scene: SceneLike,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool | None = None,
) -> dict[str, Any]:
    """Plan from home to every cell: the workspace map from real plans.

    Args:
        scene_path_or_scene: A scene file, or a scene loaded from one.
        workers: Local processes (default: every core); 1 plans in-process.
        scheduler: ``tcp://HOST:PORT`` of a Dask scheduler to run on instead.
        progress: Draw a bar on stderr (default: when stderr is a terminal).

    Returns:
        JSON-ready: the IK-only map's fields and per cell a ``plan``
        (``success``; ``duration_s`` [s], ``min_clearance_m`` [m] and the
        final joint vector ``q_final_rad``, or the ``error``'s code, message
        and detail), a ``summary``, and wall-clock figures under ``timing``.
    """
    ref, scene = scene_ref(scene_path_or_scene)
    cells = ik_map(scene)  # once: the tasks' order and the JSON
    tasks = _map_tasks(ref, scene, cells)
    results, timing = _run(tasks, workers, scheduler, progress, f"{scene.name} map")
    return _map_json(scene, cells, tasks, results, timing)


# --- pick → place ------------------------------------------------------------------


def _pair_cells(
    scene: Scene, picks: Iterable[Cell] | None, places: Iterable[Cell] | None
) -> tuple[list[Cell], list[Cell]]:
    occupied = {t.cell for t in scene.totems}
    pick_list = sorted(occupied) if picks is None else sorted(
        {scene.check_cell(tuple(c)) for c in picks})  # type: ignore[arg-type]
    for cell in pick_list:
        if cell not in occupied:
            raise InvalidInput("picks", f"no totem stands in cell {cell}")
    free = [c for c in scene.cells if c not in occupied and c != scene.robot_cell]
    if places is None:
        return pick_list, free
    place_list = sorted({scene.check_cell(tuple(c)) for c in places})  # type: ignore[arg-type]
    for cell in place_list:
        if cell not in free:
            raise InvalidInput("places", f"cell {cell} is occupied or the robot's")
    return pick_list, place_list


def _pairs_tasks(ref: SceneRef, picks: list[Cell], places: list[Cell]) -> list[Task]:
    return [Task(ref, (pick, place)) for pick in picks for place in places]


def _pairs_json(scene: Scene, picks: list[Cell], places: list[Cell], tasks: list[Task],
                results: list[dict[str, Any]], timing: dict[str, Any]) -> dict[str, Any]:
    by_pair = {t.cells: r for t, r in zip(tasks, results, strict=True)}
    reach = {c.cell: c.status.value for c in ik_map(scene)}
    pairs, success, duration, solve_ms = [], [], [], []
    failures: dict[str, int] = {}
    for pick in picks:
        success.append([])
        duration.append([])
        for place in places:
            result = by_pair[(pick, place)]
            plan = result["plan"]
            pairs.append({"pick": list(pick), "place": list(place),
                          "pick_status": reach[pick], "place_status": reach[place], **plan})
            success[-1].append(plan["success"])
            duration[-1].append(plan.get("duration_s"))
            solve_ms.append({"pick": list(pick), "place": list(place),
                             "solve_ms": result["solve_ms"]})
            if not plan["success"]:
                code = plan["error"]["code"]
                failures[code] = failures.get(code, 0) + 1
    return {
        "version": BATCH_VERSION,
        "kind": "pairs",
        "scene": scene.name,
        "grid": {"rows": scene.rows, "cols": scene.cols, "pitch_m": scene.pitch_m,
                 "robot_cell": list(scene.robot_cell)},
        "picks": [list(c) for c in picks],
        "places": [list(c) for c in places],
        "success": success,
        "duration_s": duration,
        "pairs": pairs,
        "summary": {"pairs": len(pairs), "planned": sum(p["success"] for p in pairs),
                    "failures": dict(sorted(failures.items()))},
        "timing": {**timing, "pairs": solve_ms},
    }


def plan_pairs(
    scene: SceneLike,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool | None = None,
    picks: Iterable[Cell] | None = None,
    places: Iterable[Cell] | None = None,
) -> dict[str, Any]:
    """Pick every totem and place it in every free cell, from and back home.

    Args:
        scene: A scene file, or a scene loaded from one.
        workers, scheduler, progress: As for :func:`plan_map`.
        picks: Cells holding a totem (default: all of them).
        places: Free cells (default: all but the robot's and the occupied);
            a red place fails fast with its IK error.

    Returns:
        JSON-ready: ``success`` and ``duration_s`` [s] as matrices of shape
        (len(picks), len(places)) (None where it failed), one entry per
        pair with the error of each failure, a summary, and ``timing``.
    """
    ref, loaded = scene_ref(scene)
    pick_list, place_list = _pair_cells(loaded, picks, places)
    tasks = _pairs_tasks(ref, pick_list, place_list)
    results, timing = _run(tasks, workers, scheduler, progress, f"{loaded.name} pairs")
    return _pairs_json(loaded, pick_list, place_list, tasks, results, timing)


# --- sweeps ---------------------------------------------------------------------------


def sweep(
    scene_paths: Sequence[SceneLike],
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool | None = None,
    pairs: bool = False,
) -> dict[str, Any]:
    """Maps (and with ``pairs`` pick→place matrices) of several scenes at once.

    Every scene's tasks go to one pool, so workers stay busy across scenes.

    Returns:
        ``{"version", "kind": "sweep", "scenes": {name: {"map": ..., "pairs": ...}},
        "timing"}``.
    """
    loaded = [scene_ref(s) for s in scene_paths]
    names = [scene.name for _, scene in loaded]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise InvalidInput("scenes", f"scene names must differ, repeated: {duplicates}")
    jobs: list[tuple[str, Callable[..., dict[str, Any]], list[Task], tuple[Any, ...]]] = []
    for ref, scene in loaded:
        cells = ik_map(scene)
        jobs.append(("map", _map_json, _map_tasks(ref, scene, cells), (scene, cells)))
        if pairs:
            pick_list, place_list = _pair_cells(scene, None, None)
            jobs.append(("pairs", _pairs_json, _pairs_tasks(ref, pick_list, place_list),
                         (scene, pick_list, place_list)))
    tasks = [task for job in jobs for task in job[2]]
    results, timing = _run(tasks, workers, scheduler, progress, "sweep")
    out: dict[str, dict[str, Any]] = {}
    start = 0
    for kind, assemble, job_tasks, args in jobs:
        part = results[start : start + len(job_tasks)]
        start += len(job_tasks)
        part_timing = {"solve_ms_total": round(sum(r["solve_ms"] for r in part), 1)}
        out.setdefault(args[0].name, {})[kind] = assemble(*args, job_tasks, part, part_timing)
    return {"version": BATCH_VERSION, "kind": "sweep",
            "scenes": dict(sorted(out.items())), "timing": timing}


def deterministic(result: dict[str, Any]) -> dict[str, Any]:
    """``result`` without its wall-clock parts (every ``"timing"`` key)."""
    return {k: deterministic(v) if isinstance(v, dict) else v
            for k, v in result.items() if k != "timing"}


def summary_line(result: dict[str, Any]) -> str:
    """One line a person reads: what was planned, how long it took."""
    if result["kind"] == "sweep":
        parts = [summary_line({**part, "timing": None})
                 for scene in result["scenes"].values() for part in scene.values()]
        timing = result["timing"]
    else:
        timing = result["timing"]
        summary = result["summary"]
        if result["kind"] == "map":
            parts = [f"{result['scene']} map: " + ", ".join(
                f"{s.value} {summary[s.value]['cells']} ({summary[s.value]['planned']} planned)"
                for s in Reach)]
        else:
            parts = [f"{result['scene']} pairs: {summary['planned']} of "
                     f"{summary['pairs']} planned"]
    if timing:
        workers = timing["scheduler"] or f"{timing['workers']} worker(s)"
        parts.append(f"{timing['wall_s']:.1f} s on {workers}")
    return "; ".join(parts)
