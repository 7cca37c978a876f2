"""The live view's scene graph (a real viser server on loopback, no browser):
the grid on the cells' boundaries, the robot's cell marked, a held totem in
the gripper and a moving one picked up and let go with the fingers."""

from __future__ import annotations

import numpy as np
import pytest

from tests.zenoh_client import free_port
from transport.viewer import ArmView, grid_segments


@pytest.fixture
def view(scene):  # type: ignore[no-untyped-def]
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        yield ArmView(scene, server)
    finally:
        server.stop()


def test_grid_lines_run_on_the_cell_boundaries(scene) -> None:
    segments = grid_segments(scene)
    assert segments.shape == (scene.rows + scene.cols + 2, 2, 3)
    half = scene.pitch_m / 2.0
    for a, b in segments:
        fixed = a[0] if a[0] == b[0] else a[1]  # a line along y has x fixed, and so on
        # a boundary lies half a cell off every centre: never through a cell's middle
        assert abs(((fixed + half) / scene.pitch_m) - round((fixed + half) / scene.pitch_m)) < 1e-9
        assert abs(fixed) == pytest.approx(round(abs(fixed) / half) * half)
        assert round(abs(fixed) / half) % 2 == 1
    xs = sorted({a[0] for a, b in segments if a[0] == b[0]})
    assert xs[0] == pytest.approx(-4.5 * scene.pitch_m) and len(xs) == scene.rows + 1


def test_the_robots_cell_is_marked_and_held_or_carried_totems_are_in_the_gripper(
    view, scene
) -> None:
    tool = f"/arm/frame{scene.robot.dof + 1}"
    assert "/table/robot_cell" in view.server.scene._handle_from_node_name
    view.on_world({"version": 1, "revision": 3, "totems": [
        {"id": "h", "cell": [2, 2], "status": "held"},
        {"id": "m", "cell": [9, 9], "status": "moving"}]})
    assert sorted(h.name for h in view._totems) == [f"{tool}/carried/h", "/totems/m"]

    def state(q: np.ndarray, gap_m: float) -> dict:  # type: ignore[type-arg]
        tick = scene.robot.gripper.tick_for_width(gap_m)
        return {"q_rad": list(q), "servos": [{}] * scene.robot.dof + [{"position_tick": tick}]}

    from planner.ik import solve_ik

    above_m = solve_ik(scene.robot, scene.grasp_position((9, 9)))[0].q
    view.on_state(state(scene.robot.q_home, 0.027))  # closed, but not at the totem
    assert "/totems/m" in {h.name for h in view._totems}
    view.on_state(state(above_m, 0.044))  # open, at it
    view.on_state(state(above_m, 0.030))  # closed on it: picked up
    assert f"{tool}/carried/m" in {h.name for h in view._totems}
    view.on_state(state(scene.robot.q_home, 0.030))  # carried away
    assert f"{tool}/carried/m" in {h.name for h in view._totems}
    view.on_state(state(scene.robot.q_home, 0.044))  # let go
    assert "/totems/m" in {h.name for h in view._totems}
