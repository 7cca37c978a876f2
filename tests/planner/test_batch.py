"""Batch planning: the full-plan map against the IK-only map, the same JSON
whatever runs it (in-process, a process pool, a Dask cluster on loopback),
pick→place matrices, sweeps, figures and the progress bar."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from planner.batch import (
    SceneRef,
    Task,
    deterministic,
    plan_map,
    plan_pairs,
    run_task,
    scene_ref,
    summary_line,
    sweep,
)
from planner.batch_plots import plot_map, plot_pairs, plot_sweep
from planner.workspace import RAISE_SLACK_M, ik_map
from scenes import DEFAULT_SCENE
from scenes.exceptions import ConfigError, InvalidInput
from scenes.kinematics import fk
from scenes.scene import load_scene

DATA = Path(__file__).parents[1] / "data"
SMALL = DATA / "batch_small.toml"
SMALL_B = DATA / "batch_small_b.toml"
RED_CODES = {"beyond_joint_limits", "out_of_reach"}


def _canonical(result: dict) -> str:
    return json.dumps(deterministic(result), sort_keys=True, allow_nan=False)


@pytest.fixture(scope="module")
def lab_map():
    return plan_map(DEFAULT_SCENE, workers=1, progress=False)


@pytest.fixture(scope="module")
def small_pairs():
    return plan_pairs(SMALL, workers=1, progress=False)


@pytest.mark.timeout(120)
def test_map_statuses_equal_the_ik_only_map(scene, lab_map):
    ik = {c.cell: c for c in ik_map(scene)}
    assert len(lab_map["cells"]) == 81
    for status in ("green", "yellow", "red"):
        from_plans = {tuple(e["cell"]) for e in lab_map["cells"] if e["status"] == status}
        assert from_plans == {c for c, r in ik.items() if r.status.value == status}, status
    for entry in lab_map["cells"]:
        reach = ik[tuple(entry["cell"])]
        assert entry["branches"] == reach.branches
        assert entry["raise_m"] == reach.raise_m
    assert lab_map["summary"]["green"]["cells"] == 36
    # the 5 mm a grasp may rise (the pads must still cover 10 mm of the
    # totem) reaches no cell that straight down at 45 mm does not: the
    # cells beyond are tilted
    assert lab_map["summary"]["yellow"]["cells"] == 0


def test_every_reachable_cell_has_a_plan_or_a_stated_reason(scene, lab_map):
    robot = scene.robot
    for entry in lab_map["cells"]:
        cell, plan = tuple(entry["cell"]), entry["plan"]
        if not plan["success"]:
            assert plan["error"]["code"] and plan["error"]["message"], cell
            if entry["status"] == "red":
                expected = {"invalid_input"} if cell == scene.robot_cell else RED_CODES
                assert plan["error"]["code"] in expected, cell
            continue
        assert entry["status"] != "red", cell
        assert 0.3 < plan["duration_s"] < 10.0, cell
        assert plan["min_clearance_m"] >= scene.clearance_m, cell
        # The final joint vector puts the tip on the (raised) grasp point.
        q = np.array(plan["q_final_rad"])
        assert np.all(q >= robot.lower - 1e-6) and np.all(q <= robot.upper + 1e-6), cell
        raise_m = {"green": 0.0, "yellow": entry["raise_m"], "tilted": 0.0}[entry["status"]]
        raise_m += RAISE_SLACK_M if entry["status"] == "yellow" else 0.0
        tilt = entry["tilt_rad"] if entry["status"] == "tilted" else 0.0
        tip = fk(robot, q)
        assert np.linalg.norm(tip[:3, 3] - scene.grasp_position(cell, raise_m)) < 0.5e-3, cell
        # Straight down, or leaning by the map's tilt with the fingers closing
        # horizontally.
        lean = math.acos(min(1.0, -tip[2, 2]))
        assert abs(lean - abs(tilt)) < math.radians(0.5), cell
        if tilt:
            assert abs(tip[2, 0]) < 1e-6, cell
            outward = tip[:2, 3] @ tip[:2, 2]  # > 0: the approach leans away from the base
            assert math.copysign(1.0, outward) == math.copysign(1.0, tilt), cell
    # A regression figure: every reachable lab cell is planned but the two
    # tilted ones beside the lab's totem at (2, 2), where the lowered open
    # fingers, tilted, come within 4.98 mm of it (5 mm required).
    planned = [e for e in lab_map["cells"] if e["plan"]["success"]]
    assert len(planned) == 58
    refused = {tuple(e["cell"]) for e in lab_map["cells"]
               if e["status"] != "red" and not e["plan"]["success"]}
    assert refused == {(2, 3), (3, 2)}
    assert lab_map["summary"]["tilted"] == {"cells": 24, "planned": 22}
    assert lab_map["summary"]["failures"] == {"beyond_joint_limits": 20, "invalid_input": 1,
                                              "fingers_do_not_fit": 2}


@pytest.mark.timeout(120)
def test_map_json_is_the_same_on_one_and_two_workers(lab_map):
    two = plan_map(DEFAULT_SCENE, workers=2, progress=False)
    timing = two["timing"]
    assert timing["backend"] == "process_pool"
    assert timing["processes"] == 2
    # One NLP per shape, reused for every cell: a free roll, and a pinned one
    # where the open fingers must miss the totem in (2, 2); at most that per worker.
    made = {m: t["nlp_builds_total"] + t["nlp_loads_total"]
            for m, t in (("one", lab_map["timing"]), ("two", timing))}
    assert made["one"] == 2
    assert 2 <= made["two"] <= 2 * 2
    assert lab_map["timing"]["backend"] == "inline"
    assert _canonical(two) == _canonical(lab_map)
    assert "timing" not in _canonical(two)


def test_pairs_matrix_and_fast_red_failures(small_pairs):
    result = small_pairs
    assert result["picks"] == [[1, 1], [3, 3]]
    # Every free cell: 12 cells less the robot's and the two occupied.
    assert len(result["places"]) == 9
    assert [2, 2] not in result["places"] and [3, 3] not in result["places"]
    assert np.array(result["success"]).shape == (2, 9)
    for pair in result["pairs"]:
        if pair["place_status"] == "red":
            assert not pair["success"]
            assert pair["error"]["code"] in RED_CODES
            assert pair["place"][1] == 4
        else:
            assert pair["success"], pair
            assert 2.0 < pair["duration_s"] < 20.0
    for row, pick in zip(result["duration_s"], result["picks"], strict=True):
        for value, place in zip(row, result["places"], strict=True):
            entry = next(p for p in result["pairs"] if p["pick"] == pick and p["place"] == place)
            assert value == entry.get("duration_s")
    # Row 4 is out of reach but for (2, 4), reached tilted outward.
    assert [p["place"] for p in result["pairs"] if p["place_status"] == "tilted"] == [[2, 4]] * 2
    assert result["summary"] == {"pairs": 18, "planned": 14,
                                 "failures": {"out_of_reach": 4}}
    assert summary_line(result).startswith("batch_small pairs: 14 of 18 planned; ")


@pytest.mark.timeout(180)
def test_pairs_on_a_dask_cluster_equal_the_local_result(small_pairs):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, worker_dashboard_address=None, death_timeout=30,
    ) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        remote = plan_pairs(SMALL, scheduler=address, progress=False)
    timing = remote["timing"]
    assert timing["backend"] == "dask" and timing["scheduler"] == address
    assert 1 <= timing["processes"] <= 2
    # Four NLP shapes per worker at most: to a cell, carrying with a free
    # roll, carrying with the roll pinned (the tilted place (2, 4)), home.
    assert timing["nlp_builds_total"] + timing["nlp_loads_total"] <= 4 * timing["processes"]
    assert _canonical(remote) == _canonical(small_pairs)


def test_pairs_reject_bad_cells():
    with pytest.raises(InvalidInput, match="no totem"):
        plan_pairs(SMALL, workers=1, picks=[(1, 2)])
    with pytest.raises(InvalidInput, match="occupied or the robot"):
        plan_pairs(SMALL, workers=1, places=[(3, 3)])
    with pytest.raises(InvalidInput, match="occupied or the robot"):
        plan_pairs(SMALL, workers=1, places=[(2, 2)])
    with pytest.raises(InvalidInput, match="workers"):
        plan_map(SMALL, workers=0)


@pytest.mark.timeout(120)
def test_sweep_keys_results_by_scene_and_matches_single_maps(tmp_path):
    result = sweep([SMALL_B, SMALL], workers=1, progress=False)
    assert list(result["scenes"]) == ["batch_small", "batch_small_b"]
    assert summary_line(result).startswith("batch_small map: green 8 (8 planned)")
    written = plot_sweep(result, [load_scene(SMALL), load_scene(SMALL_B)], tmp_path / "s.png")
    assert [p.name for p in written] == ["s-batch_small.png", "s-batch_small_b.png"]
    assert all(p.stat().st_size > 10_000 for p in written)
    for path in (SMALL, SMALL_B):
        alone = plan_map(path, workers=1, progress=False)
        in_sweep = result["scenes"][load_scene(path).name]["map"]
        assert _canonical(in_sweep) == _canonical(alone)
    b = result["scenes"]["batch_small_b"]["map"]
    assert b["summary"]["green"] == {"cells": 8, "planned": 8}
    with pytest.raises(InvalidInput, match="must differ"):
        sweep([SMALL, SMALL], workers=1)


def test_a_loaded_scene_with_other_totems_is_planned_with_them():
    scene = load_scene(SMALL)
    moved = scene.with_totems((scene.new_totem((1, 3)),))
    result = plan_pairs(moved, workers=1, progress=False, places=[(1, 1)])
    assert result["picks"] == [[1, 3]]
    assert result["pairs"][0]["success"]


def test_a_worker_refuses_a_changed_scene_file():
    ref, _ = scene_ref(SMALL)
    stale = SceneRef(ref.path, "0" * 16, ref.totems)
    with pytest.raises(ConfigError, match="differs"):
        run_task(Task(stale, ((1, 2),)))


def test_progress_bar_only_when_asked_or_on_a_terminal(capsys):
    plan_map(SMALL_B, workers=1)  # stderr is captured: not a terminal
    assert capsys.readouterr().err == ""
    plan_map(SMALL_B, workers=1, progress=True)
    err = capsys.readouterr().err
    assert "batch_small_b map [" in err and "11/11" in err and err.endswith("\n")


def test_figures(tmp_path, scene, lab_map, small_pairs):
    map_png, pairs_png = tmp_path / "map.png", tmp_path / "pairs.png"
    plot_map(lab_map, scene, map_png)
    plot_pairs(small_pairs, pairs_png)
    for path, min_width in ((map_png, 1200), (pairs_png, 900)):
        image = matplotlib.image.imread(path)
        assert image.shape[1] >= min_width and image.shape[0] >= 300, path
    # A map with a failed reachable cell marks it (the red cross colour).
    broken = json.loads(json.dumps(lab_map))
    entry = next(e for e in broken["cells"] if e["cell"] == [9, 9])
    entry["plan"] = {"success": False, "error": {"code": "no_solution", "message": "x",
                                                  "detail": {}}}
    broken["summary"]["green"]["planned"] -= 1
    plot_map(broken, scene, tmp_path / "broken.png")
    before = matplotlib.image.imread(map_png)[..., :3]
    after = matplotlib.image.imread(tmp_path / "broken.png")[..., :3]
    cross = np.all(np.abs(after - np.array([0xB7, 0x1C, 0x1C]) / 255) < 0.05, axis=-1)
    cross_before = np.all(np.abs(before - np.array([0xB7, 0x1C, 0x1C]) / 255) < 0.05, axis=-1)
    assert cross.sum() > cross_before.sum() + 100
