"""The armplan command as a user runs it: real processes, JSON out, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "transport.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_fk_json():
    result = run("fk", "0", "0", "0", "0", "0", "--tool", "0.099", "--json")
    assert result.returncode == 0, result.stderr
    payload = json.loads(result.stdout)
    assert payload["position"] == pytest.approx([0.296, 0.0, -0.011], abs=1e-12)
    assert payload["rotation"] == [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]


def test_the_reports_tool_lengths_from_the_command_line():
    """The report's FK check (q = 0, 9.9 cm tool: (29.6, 0, -1.1) cm) and its
    8.9 cm tool, given to fk, ik and plan with --tool."""
    home = ["0", "1.0472", "-0.5236", "0.5236", "0"]
    lab = json.loads(run("fk", *home, "--json").stdout)["position"]
    short = json.loads(run("fk", *home, "--tool", "0.089", "--json").stdout)["position"]
    assert short == pytest.approx(lab, abs=1e-12)  # the robot file's 8.9 cm
    long = json.loads(run("fk", *home, "--tool", "0.099", "--json").stdout)["position"]
    assert np.linalg.norm(np.subtract(long, short)) == pytest.approx(0.010, abs=1e-12)
    ik = json.loads(run("ik", "0.296", "0", "-0.011", "--tool", "0.099", "--json").stdout)
    assert any(np.allclose(q, 0.0, atol=1e-9) for q in ik["solutions"])
    planned = run("plan", "--to", "9,9", "--tool", "0.099", "--json")
    assert planned.returncode == 0, planned.stderr
    q_end = json.loads(planned.stdout)["q"][-1]
    tip = json.loads(run("fk", *map(str, q_end), "--tool", "0.099", "--json").stdout)
    assert tip["position"] == pytest.approx([0.16, 0.16, 0.045], abs=5e-4)
    bad = run("fk", *home, "--tool", "nan", "--json")
    assert bad.returncode != 0 and json.loads(bad.stdout)["error"]["code"] == "invalid_input"


def test_ik_cell_json():
    result = run("ik", "--cell", "1,1", "--json")
    assert result.returncode == 0, result.stderr
    payload = json.loads(result.stdout)
    assert len(payload["solutions"]) == len(payload["within_limits"]) == 4
    assert payload["within_limits"][:2] == [True, True]
    assert payload["position"] == pytest.approx([-0.16, -0.16, 0.045])  # 20 mm down the totem


def test_ik_xyz_with_yaw():
    result = run("ik", "0.2", "0.0", "0.065", "--yaw", "0.5", "--json")
    assert result.returncode == 0, result.stderr
    q = json.loads(result.stdout)["solutions"][0]
    assert q[0] - q[4] == pytest.approx(0.5, abs=1e-9) or q[0] - q[
        4
    ] + 3.141592653589793 == pytest.approx(0.5, abs=1e-9)


@pytest.mark.parametrize(
    ("args", "code"),
    [
        (("fk", "0", "0", "nan", "0", "0", "--json"), "invalid_input"),
        (("fk", "0", "0", "0", "--json"), "invalid_input"),
        (("ik", "--cell", "0,3", "--json"), "cell_out_of_grid"),
        (("ik", "--cell", "10,1", "--json"), "cell_out_of_grid"),
        (("ik", "--cell", "a,b", "--json"), "invalid_input"),
        (("ik", "0.5", "0", "0.065", "--json"), "out_of_reach"),
        (("ik", "--cell", "6,5", "--json"), "beyond_joint_limits"),
        (("ik", "inf", "0", "0", "--json"), "invalid_input"),
        (
            ("fk", "0", "0", "0", "0", "0", "--scene", "/nonexistent.toml", "--json"),
            "bad_config",
        ),
        (("frobnicate", "--json"), "usage"),
    ],
)
def test_errors_are_one_line_and_json(args, code):
    result = run(*args)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert result.stderr.startswith("armplan: error: ")
    assert json.loads(result.stdout)["error"]["code"] == code


def test_map_ik_only_writes_json_and_png(tmp_path):
    result = run(
        "map",
        "--ik-only",
        "--json",
        str(tmp_path / "m.json"),
        "--png",
        str(tmp_path / "m.png"),
    )
    assert result.returncode == 0, result.stderr
    payload = json.loads((tmp_path / "m.json").read_text())
    assert len(payload["cells"]) == 81
    png = (tmp_path / "m.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert "36 green, 0 yellow, 24 tilted, 21 red" in result.stdout


def test_plan_pick_place_json_and_plot(tmp_path):
    out, plot = tmp_path / "plan.json", tmp_path / "plan.png"
    result = run("plan", "--pick", "2,2", "--place", "9,9", "--json", str(out),
                 "--plot", str(plot))
    assert result.returncode == 0, result.stderr
    payload = json.loads(out.read_text())
    assert payload["version"] == 1
    assert len(payload["joint_names"]) == 5
    n = len(payload["t"])
    assert len(payload["q"]) == len(payload["qd"]) == len(payload["qdd"]) == n
    assert [g["action"] for g in payload["gripper"]] == ["open", "close", "open"]
    assert payload["min_clearance_m"] >= 0.005
    assert set(payload["timing_ms"]) == {"ik", "optimize", "check", "parameterize"}
    assert plot.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    ("args", "code"),
    [
        (("plan", "--to", "6,5", "--json"), "beyond_joint_limits"),
        (("plan", "--to", "0,5", "--json"), "cell_out_of_grid"),
        (("plan", "--to-joints", "0,1,nan,0,0", "--json"), "invalid_input"),
        (("plan", "--from", "0,0,0,0", "--to", "9,9", "--json"), "invalid_input"),
        (("plan", "--pick", "3,3", "--place", "9,9", "--json"), "invalid_input"),
        (("plan", "--json"), "invalid_input"),
    ],
)
def test_plan_errors(args, code):
    result = run(*args)
    assert result.returncode == 2, result.stdout
    assert "Traceback" not in result.stderr
    assert json.loads(result.stdout)["error"]["code"] == code


def test_plan_to_cell_stdout_json():
    result = run("plan", "--to", "9,9", "--json")
    assert result.returncode == 0, result.stderr
    payload = json.loads(result.stdout)
    assert payload["segments"][-1]["name"] == "down to (9,9)"


def test_serve_with_a_corrupt_world_file_fails_at_once_naming_it(tmp_path):
    from tests.zenoh_client import free_port

    world = tmp_path / "world.json"
    world.write_text('{"version": 1, "scene": "lab", "world": {"revision": 2, "totems": '
                     '[{"cell": [2, 2]}, {"cell": [2, 2]}]}}')
    result = run("serve", "--listen", f"tcp/127.0.0.1:{free_port()}", "--world-file", str(world),
                 "--json")
    assert result.returncode == 2, result.stderr
    assert f"{world}: world.totems[1].cell: [2, 2] already holds totem 't1'" in result.stderr
    assert json.loads(result.stdout)["error"]["code"] == "bad_world_file"


# --- what a new user tripped on (each failed before its fix) -------------------


def _error(*args: str) -> dict:  # type: ignore[type-arg]
    result = run(*args, "--json")
    assert result.returncode != 0, result.stdout
    return json.loads(result.stdout)["error"]


def test_a_goal_where_the_arm_already_is_is_a_trivial_plan():
    home = "0,1.0472,-0.5236,0.5236,0"
    result = run("plan", "--to-joints", home, "--json")
    assert result.returncode == 0, result.stderr
    trajectory = json.loads(result.stdout)
    assert trajectory["t"][-1] <= 0.011  # stands still for one sample period
    assert np.ptp(np.array(trajectory["q"]), axis=0).max() == 0.0
    tiny = run("plan", "--to-joints", "0.001,1.0472,-0.5236,0.5236,0", "--json")
    assert tiny.returncode == 0 and json.loads(tiny.stdout)["t"][-1] < 0.06


def test_a_goal_under_the_table_plane_names_the_body():
    error = _error("plan", "--to-joints", "0,0,0,0,0")
    assert error["code"] == "goal_in_collision"
    assert error["detail"]["link"].startswith("finger_")
    assert error["detail"]["object"] == "table plane"


def test_the_robots_cell_and_cells_too_close_to_the_base_say_so():
    for args in (("ik", "--cell", "5,5"), ("plan", "--to", "5,5"),
                 ("plan", "--pick", "2,2", "--place", "5,5")):
        assert "is the robot's cell" in _error(*args)["message"], args
    near = _error("ik", "--cell", "5,6")
    assert near["code"] == "beyond_joint_limits"
    assert "0.040 m from the base axis, too close to the base" in near["message"]


def test_a_failing_pick_and_place_names_the_cell_that_failed():
    error = _error("plan", "--pick", "2,2", "--place", "5,4")
    assert error["message"].startswith("place (5, 4): ")
    assert error["detail"]["context"] == "place (5, 4)"


def test_negative_numbers_in_every_spelling_are_values():
    assert run("fk", "0", "1", "-1e-05", "0", "0").returncode == 0
    planned = run("plan", "--to", "9,5", "--from", "-0.5,1.2,-0.6,0.4,0.2", "--json")
    assert planned.returncode == 0, planned.stderr
    assert json.loads(planned.stdout)["q"][0] == pytest.approx([-0.5, 1.2, -0.6, 0.4, 0.2])


def test_a_missing_output_directory_is_an_error_and_nothing_is_created(tmp_path):
    target = tmp_path / "no" / "such" / "x.json"
    result = run("plan", "--to", "9,9", "--json", str(target))
    assert result.returncode == 2
    assert "does not exist" in result.stderr, result.stderr
    assert not (tmp_path / "no").exists()


TALL = str(Path(__file__).parent / "data" / "tall_totems.toml")
"""85 mm totems, grasped at 65 mm: raising the grasp point reaches (2, 3)."""


def test_plain_ik_names_joints_units_and_the_legend_and_states_a_raise():
    out = run("ik", "--cell", "2,3", "--scene", TALL).stdout
    assert "base_yaw" in out and "[rad]" in out and "ok: within the joint limits" in out
    assert "grasp point raised 6.6 mm" in out
    raised = json.loads(run("ik", "--cell", "2,3", "--scene", TALL, "--json").stdout)
    assert raised["raise_m"] == pytest.approx(0.0066, abs=2e-4)
    assert raised["position"][2] == pytest.approx(0.065 + raised["raise_m"])


def test_clearance_to_the_world_and_within_the_arm_are_reported_apart():
    """The 22.0 mm every plan reported was forearm-to-gripper (a self pair):
    the world figure is now the table's or a totem's, each with its pair and
    its time along the motion."""
    result = run("plan", "--to", "9,5", "--json")
    assert result.returncode == 0, result.stderr
    trajectory = json.loads(result.stdout)
    world, own = trajectory["clearance"]["world"], trajectory["clearance"]["self"]
    assert world["object"] == "table" or world["object"].startswith("totem(")
    assert own["object"] not in ("table",) and not own["object"].startswith("totem(")
    assert trajectory["min_clearance_m"] == world["distance_m"]
    assert 0.0 <= world["t_s"] <= trajectory["t"][-1]
    summary = run("plan", "--to", "9,5").stdout
    assert "smallest distance to the world (table, totems)" in summary
    assert "set-up" in summary and "in all" in summary  # the wait, shown apart


def test_the_pick_and_place_that_was_infeasible_plans():
    """pick (2, 2) -> place (8, 3) failed with the solver's
    Infeasible_Problem_Detected while its mirror (3, 8) planned."""
    for place in ("8,3", "3,8"):
        result = run("plan", "--pick", "2,2", "--place", place, "--json")
        assert result.returncode == 0, result.stderr


def test_the_scene_file_reference_is_the_loaders_and_the_readme_links_it():
    from pathlib import Path

    from scenes.reference import reference

    root = Path(__file__).resolve().parents[1]
    assert (root / "docs" / "scene-files.md").read_text() == reference(), \
        "run: python -m scenes.reference --out docs/scene-files.md"
    assert "docs/scene-files.md" in (root / "README.md").read_text()


def test_a_raised_grasp_is_stated_by_the_plan():
    planned = run("plan", "--to", "2,3", "--scene", TALL, "--json")
    assert planned.returncode == 0, planned.stderr
    (grasp,) = json.loads(planned.stdout)["grasps"]
    assert grasp["cell"] == [2, 3] and grasp["raise_m"] == pytest.approx(0.0066, abs=2e-4)
    assert grasp["height_m"] == pytest.approx(0.065 + grasp["raise_m"])
    assert "raised 6.6 mm" in run("plan", "--to", "2,3", "--scene", TALL).stdout
