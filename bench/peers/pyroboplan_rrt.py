"""pyroboplan as a planning peer: RRT-Connect + shortcutting + its
trapezoidal-velocity timing, on a Pinocchio collision model of our scene.

The collision model is built from the same data as armplan's checker: the
robot file's capsules (each on the Pinocchio joint of its DH frame, frame 0
on the universe), the table box and the standing totems, with the same
checked pairs (arm vs world except the base on the table; the self pairs of
:func:`collision.pairs.self_collision_pairs`). pyroboplan's shortcutting
checks without its distance padding, so the scene's clearance is put into
the geometry instead: the world obstacles are inflated by it.
"""

from __future__ import annotations

import contextlib
import io
import time
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin
from pyroboplan.planning.path_shortcutting import shortcut_path
from pyroboplan.planning.rrt import RRTPlanner, RRTPlannerOptions
from pyroboplan.trajectory.trapezoidal_velocity import TrapezoidalVelocityTrajectory

from collision.geometry import TableBox, arm_bodies, segment_transform, totem_name
from collision.pairs import mounted_on_table, self_collision_pairs
from scenes.dynamics import build_model
from scenes.scene import Cell, Scene

__all__ = ["PyroboplanPeer", "RrtResult", "build_collision_model"]

TABLE_DEPTH_M = 1.0


def _se3(pose: np.ndarray) -> pin.SE3:
    return pin.SE3(pose[:3, :3].copy(), pose[:3, 3].copy())


def build_collision_model(
    scene: Scene, model: pin.Model, inflate_m: float, grasped: Cell | None
) -> pin.GeometryModel:
    """Arm capsules, table and totems as a Pinocchio GeometryModel.

    Args:
        inflate_m: Added to every obstacle's size (the required clearance) [m].
        grasped: Cell whose totem the fingers may touch (the goal cell).
    """
    robot = scene.robot
    geometry = pin.GeometryModel()
    links = []
    for body in arm_bodies(robot):
        # Body frame k (1..dof) is Pinocchio joint k; frame 0 the universe.
        pose = segment_transform(np.array(body.from_m), np.array(body.to_m))
        shape = coal.Capsule(body.radius_m, body.length_m)
        gid = geometry.addGeometryObject(
            pin.GeometryObject(body.name, body.frame, _se3(pose), shape))
        links.append((body.name, gid))
    table = TableBox.from_scene(scene)
    # Our checker counts anything under the table top as a contact (the
    # table stands on the floor): a thick box, so that a link under the
    # 2 cm plate is not "free".
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, table.z_top_m - TABLE_DEPTH_M / 2.0]
    extents = [2.0 * table.half_size_m, 2.0 * table.half_size_m, TABLE_DEPTH_M]
    obstacles = [("table", geometry.addGeometryObject(pin.GeometryObject(
        "table", 0, _se3(pose), coal.Box(*(np.array(extents) + 2.0 * inflate_m)))))]
    for totem in scene.totems:
        pose = np.eye(4)
        pose[:3, 3] = scene.totem_position(totem) + [0.0, 0.0, totem.height_m / 2.0]
        name = totem_name(totem.cell)
        shape = coal.Cylinder(totem.radius_m + inflate_m, totem.height_m + 2.0 * inflate_m)
        obstacles.append((name, geometry.addGeometryObject(
            pin.GeometryObject(name, 0, _se3(pose), shape))))
    mounted = mounted_on_table(robot, table)
    grasped_name = None if grasped is None else totem_name(grasped)
    allowed = {(c.link, grasped_name) for c in scene.allowed_contacts}
    for link, lid in links:
        for obj, oid in obstacles:
            if (obj == "table" and link in mounted) or (link, obj) in allowed:
                continue
            geometry.addCollisionPair(pin.CollisionPair(lid, oid))
    ids = dict(links)
    for a, b in self_collision_pairs(robot):
        geometry.addCollisionPair(pin.CollisionPair(ids[a], ids[b]))
    del model  # the joints are addressed by index; the model is not needed here
    return geometry


@dataclass(frozen=True)
class RrtResult:
    """One planned motion (or its failure)."""

    success: bool
    plan_ms: float
    rrt_ms: float
    shortcut_ms: float
    timing_ms: float
    rrt_waypoints: int
    waypoints: int
    """After shortcutting."""
    duration_s: float
    samples: np.ndarray | None  # shape (N, dof) at 100 Hz [rad]
    message: str


class PyroboplanPeer:
    """Plans home -> joint goal in the scene, as pyroboplan's examples do."""

    def __init__(self, scene: Scene, max_planning_time_s: float = 5.0) -> None:
        self.scene = scene
        self.robot = scene.robot
        self.model = build_model(scene.robot)
        self.max_planning_time_s = max_planning_time_s

    def plan(self, q_start: np.ndarray, q_goal: np.ndarray, grasped: Cell | None,
             seed: int) -> RrtResult:
        started = time.perf_counter()
        geometry = build_collision_model(self.scene, self.model, self.scene.clearance_m,
                                         grasped)
        options = RRTPlannerOptions(
            max_step_size=0.05,
            max_connection_dist=1.0,
            rrt_connect=True,
            bidirectional_rrt=True,
            max_planning_time=self.max_planning_time_s,
            rng_seed=seed,
            fast_return=True,
            goal_biasing_probability=0.15,
        )
        planner = RRTPlanner(self.model, geometry, options)
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):  # pyroboplan prints its outcome
            path = planner.plan(np.array(q_start, float), np.array(q_goal, float))
        rrt_done = time.perf_counter()
        message = printed.getvalue().strip().replace("\n", " | ")
        if not path:  # None: start or goal in collision; []: timed out
            return RrtResult(False, 1e3 * (rrt_done - started), 1e3 * (rrt_done - started),
                             0.0, 0.0, 0, 0, float("nan"), None, message or "no path")
        rrt_waypoints = len(path)
        with contextlib.redirect_stdout(printed):
            path = shortcut_path(self.model, geometry, path, max_iters=100, max_step_size=0.05)
        shortcut_done = time.perf_counter()
        trajectory = TrapezoidalVelocityTrajectory(
            np.array(path).T, self.robot.velocity.copy(), self.robot.acceleration.copy())
        _, q, _, _ = trajectory.generate(0.01)
        done = time.perf_counter()
        return RrtResult(
            success=True,
            plan_ms=1e3 * (done - started),
            rrt_ms=1e3 * (rrt_done - started),
            shortcut_ms=1e3 * (shortcut_done - rrt_done),
            timing_ms=1e3 * (done - shortcut_done),
            rrt_waypoints=rrt_waypoints,
            waypoints=len(path),
            duration_s=float(trajectory.segment_times[-1] - trajectory.segment_times[0]),
            samples=np.asarray(q).T,
            message=message,
        )
