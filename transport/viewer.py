"""``armplan view``: the arm, the table and the plan, live in a browser.

A `viser <https://viser.studio>`_ server on 127.0.0.1 draws the lab table
(the cells coloured by the IK-only workspace map: green reachable pointing
down, yellow with the grasp raised, blue with the grasp tilted, red out of
reach, the robot's own cell
dark, and the cells' boundaries), the totems (a held one in the gripper, and
a moving one from when the fingers close on it until they open), and the
arm, whose capsules (the collision model of the robot file) follow the
driver's ``<prefix>/state`` (``q_rad``) over Zenoh. The totems are the
planner's world: asked of ``<prefix>/world`` at start (the scene
file's until a planner answers) and redrawn on every ``<prefix>/world/changes``
(a moving totem drawn pale, an unknown one grey).
A trajectory file (``armplan plan --json``) is drawn as its tool path, the
tool's recent trace as a line behind it; any client (the planner, a script)
may also put a trajectory, or a plan reply holding one, on
``<prefix>/view/trajectory`` to have its tool path drawn instead.

Why viser: it binds the address it is given (meshcat's web server listens
on every interface, whatever its ZeroMQ host), runs in this process (no
ZeroMQ bridge process), and its scene tree is built from Python objects
updated from any thread, which is what a Zenoh callback needs.

Errors are one line on stderr and a non-zero exit status: 2 for a bad
argument or file, 1 when the server or the session cannot start.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from scenes import DEFAULT_SCENE
from scenes.exceptions import ArmplanError, InvalidWorld
from scenes.kinematics import fk, frames
from scenes.scene import Scene, load_scene
from scenes.trajectory import Trajectory, load_trajectory, trajectory_of
from scenes.world import TotemStatus, World, WorldTotem
from transport.cli_parser import StrictParser, UsageError
from transport.signals import until_signal, wait

__all__ = ["COLORS", "VIEW_TRAJECTORY_KEY", "ArmView", "ViewerOptions", "main", "tool_path"]

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2
HOST = "127.0.0.1"
"""The only address served: the view has no authentication."""
VIEW_TRAJECTORY_KEY = "view/trajectory"
"""Under the prefix: a trajectory put here is drawn as the tool path."""

COLORS: dict[str, tuple[int, int, int]] = {
    "green": (30, 165, 50),
    "yellow": (235, 195, 0),
    "tilted": (60, 110, 230),
    "red": (215, 40, 35),
    "unknown": (200, 200, 200),
    "table": (235, 235, 230),
    "arm": (205, 40, 190),
    "joint": (120, 30, 110),
    "totem": (165, 95, 30),
    "totem_moving": (230, 190, 150),
    "totem_unknown": (150, 150, 150),
    "path": (0, 190, 215),
    "trace": (40, 40, 40),
    "robot_cell": (55, 71, 79),
    "grid": (120, 120, 120),
}
"""RGB of everything drawn (the browser test looks for them)."""
CARRIED_SLACK_M = 0.002
"""A moving totem is drawn in the gripper once the fingers close to within
this of its width [m] with the tool tip at it, until they open again."""


@dataclass(frozen=True)
class ViewerOptions:
    """Settings of the view.

    Attributes:
        port: HTTP/websocket port on 127.0.0.1.
        max_rate_hz: Arm updates sent to the browser at most this often
            (the driver publishes at 50 Hz).
        trace_points: Length of the tool's trace [samples].
        trace_step_m: A new trace point once the tool moved this far [m].
        show_map: Colour the cells with the workspace map.
    """

    port: int = 8080
    max_rate_hz: float = 30.0
    trace_points: int = 400
    trace_step_m: float = 0.002
    show_map: bool = True


def tool_path(scene: Scene, trajectory: Trajectory) -> np.ndarray:
    """Tool-tip positions of a trajectory, shape (N, 3) [m] (base frame)."""
    return fk(scene.robot, np.asarray(trajectory.q))[:, :3, 3]


def _wxyz(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    norm = math.sqrt(sum(c * c for c in q))
    w, x, y, z = (c / norm for c in q)
    return (w, x, y, z)


def grid_segments(scene: Scene) -> np.ndarray:
    """The cells' boundary lines on the table, shape (rows + cols + 2, 2, 3)
    [m]: viser's own grid draws its lines from its centre, which for an odd
    grid is the middle of a cell (a 9 x 9 table read as 18 x 18)."""
    half = scene.pitch_m / 2.0
    low = scene.cell_center((1, 1))[:2] - half
    high = scene.cell_center((scene.rows, scene.cols))[:2] + half
    z = scene.table_z_m + 0.0002
    xs = low[0] + scene.pitch_m * np.arange(scene.rows + 1)
    ys = low[1] + scene.pitch_m * np.arange(scene.cols + 1)
    along_y = [[(x, low[1], z), (x, high[1], z)] for x in xs]
    along_x = [[(low[0], y, z), (high[0], y, z)] for y in ys]
    return np.array(along_y + along_x, dtype=float)


def _segment_pose(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, tuple[float, ...], float]:
    """Midpoint, orientation (z along a->b) and length of a segment."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    z = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    rotation = np.column_stack([x, np.cross(z, x), z])
    return (a + b) / 2.0, _wxyz(rotation), length


class ArmView:
    """The scene in a viser server; :meth:`set_q` moves the arm.

    Args:
        scene: Table, totems and robot.
        server: A running ``viser.ViserServer``.
        options: Settings.
    """

    def __init__(self, scene: Scene, server: Any, options: ViewerOptions | None = None) -> None:
        self.scene = scene
        self.server = server
        self.options = options or ViewerOptions()
        self._lock = threading.Lock()
        self._last_update_s = 0.0
        self._trace: collections.deque[np.ndarray] = collections.deque(
            maxlen=self.options.trace_points
        )
        self._trace_sent_s = 0.0
        self.q_rad = scene.robot.q_home.copy()
        self.states_received = 0
        self.world_revision: int | None = None
        """The revision of the planner's world drawn; None: the scene file's."""
        self._totems: list[Any] = []
        self._drawn: tuple[WorldTotem, ...] = ()
        self._carried: set[str] = set()  # moving totems the gripper has picked up
        server.scene.set_up_direction("+z")
        server.scene.world_axes.visible = False
        self._draw_table()
        self._draw_totems(World.from_scene(scene).totems)
        self._frames = self._draw_arm()
        self._path: Any = None
        self._trace_handle: Any = None
        self._status = server.gui.add_markdown("**state:** waiting for the driver")
        self._world_status = server.gui.add_markdown(
            f"**world:** the scene file's, {len(scene.totems)} totems (no planner yet)")
        self._place_camera()
        self.set_q(self.q_rad, force=True)

    # -- static parts ------------------------------------------------------

    def _draw_table(self) -> None:
        scene, add = self.scene, self.server.scene
        size = max(scene.rows, scene.cols) * scene.pitch_m
        half = max(scene.table_half_size_m, size / 2.0 + scene.pitch_m / 2.0)
        add.add_box(
            "/table/top",
            color=COLORS["table"],
            dimensions=(2.0 * half, 2.0 * half, 0.01),
            position=(0.0, 0.0, scene.table_z_m - 0.0051),
        )
        reach = {}
        if self.options.show_map:
            from planner.workspace import ik_map

            reach = {cell.cell: cell.status.value for cell in ik_map(scene)}
        for cell in scene.cells:
            centre = scene.cell_center(cell)
            add.add_box(
                f"/table/cells/c{cell[0]}_{cell[1]}",
                color=COLORS[reach.get(cell, "unknown")],
                dimensions=(scene.pitch_m * 0.9, scene.pitch_m * 0.9, 0.001),
                position=(centre[0], centre[1], scene.table_z_m - 0.0004),
                cast_shadow=False,
            )
        add.add_line_segments("/table/grid", grid_segments(scene), COLORS["grid"],
                              thickness=1.5, thickness_units="screen")
        robot = scene.cell_center(scene.robot_cell)
        add.add_box("/table/robot_cell", color=COLORS["robot_cell"],
                    dimensions=(scene.pitch_m * 0.9, scene.pitch_m * 0.9, 0.0012),
                    position=(robot[0], robot[1], scene.table_z_m - 0.0003), cast_shadow=False)

    def _draw_totems(self, totems: tuple[WorldTotem, ...]) -> None:
        """The totems: on the table where the world says, in the gripper when
        held (or moving while the gripper is closed on it: being carried)."""
        for handle in self._totems:
            handle.remove()
        self._drawn = totems
        color = {TotemStatus.KNOWN: COLORS["totem"], TotemStatus.MOVING: COLORS["totem_moving"],
                 TotemStatus.UNKNOWN: COLORS["totem_unknown"], TotemStatus.HELD: COLORS["totem"]}
        tool = f"/arm/frame{self.scene.robot.dof + 1}"
        self._totems = []
        for totem in totems:
            if totem.status is TotemStatus.HELD or totem.id in self._carried:
                # hanging from the tool tip along the tool's z (down)
                self._totems.append(self.server.scene.add_cylinder(
                    f"{tool}/carried/{totem.id}", radius=totem.radius_m, height=totem.height_m,
                    color=color[TotemStatus.HELD], position=(0.0, 0.0, totem.height_m / 2.0)))
                continue
            centre = self.scene.totem_position(totem.as_totem())
            self._totems.append(self.server.scene.add_cylinder(
                f"/totems/{totem.id}",
                radius=totem.radius_m,
                height=totem.height_m,
                color=color[totem.status],
                position=(centre[0], centre[1], centre[2] + totem.height_m / 2.0),
            ))

    def _draw_arm(self) -> list[Any]:
        """One frame node per kinematic frame, the capsules under them."""
        robot, add = self.scene.robot, self.server.scene
        handles = [
            add.add_frame(f"/arm/frame{k}", show_axes=False)
            for k in range(robot.dof + 2)  # base plate, joints 1..dof, tool
        ]
        for capsule in robot.collision:
            a, b = np.asarray(capsule.from_m), np.asarray(capsule.to_m)
            middle, wxyz, length = _segment_pose(a, b)
            name = f"/arm/frame{capsule.frame}/{capsule.name}"
            add.add_cylinder(
                name,
                radius=capsule.radius_m,
                height=max(length, 1e-4),
                color=COLORS["arm"],
                position=tuple(middle),
                wxyz=wxyz,
            )
            for end, point in (("a", a), ("b", b)):
                add.add_icosphere(
                    f"{name}_{end}",
                    radius=capsule.radius_m,
                    color=COLORS["arm"],
                    position=tuple(point),
                    subdivisions=2,
                )
        for k in range(1, robot.dof + 1):
            add.add_icosphere(
                f"/arm/frame{k}/joint", radius=0.006, color=COLORS["joint"], subdivisions=1
            )
        return handles

    def _place_camera(self) -> None:
        camera = self.server.initial_camera
        camera.position = (0.16, -0.66, 0.42)
        camera.look_at = (0.06, 0.03, 0.09)
        camera.up = (0.0, 0.0, 1.0)

    # -- live parts ---------------------------------------------------------

    def set_q(self, q_rad: np.ndarray, force: bool = False) -> bool:
        """Move the arm to ``q_rad``, shape (dof,) [rad].

        Returns:
            False when skipped (faster than ``max_rate_hz``).
        """
        now = time.monotonic()
        with self._lock:
            if not force and now - self._last_update_s < 1.0 / self.options.max_rate_hz:
                return False
            self._last_update_s = now
            self.q_rad = np.array(q_rad, dtype=float)
            transforms = frames(self.scene.robot, self.q_rad)
            with self.server.atomic():
                for handle, transform in zip(self._frames, transforms, strict=True):
                    handle.position = tuple(transform[:3, 3])
                    handle.wxyz = _wxyz(transform[:3, :3])
            tip = transforms[-1, :3, 3]
            if not self._trace or np.linalg.norm(tip - self._trace[-1]) > self.options.trace_step_m:
                self._trace.append(tip)
            if len(self._trace) > 1 and now - self._trace_sent_s > 0.2:
                self._trace_sent_s = now
                points = np.array(self._trace)
                segments = np.stack([points[:-1], points[1:]], axis=1)
                if self._trace_handle is not None:
                    self._trace_handle.remove()
                self._trace_handle = self.server.scene.add_line_segments(
                    "/trace", segments, COLORS["trace"], thickness=2.0, thickness_units="screen"
                )
        return True

    def set_tool_path(self, points: np.ndarray) -> None:
        """Draw a planned tool path, shape (N, 3) [m] (replaces the last one)."""
        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2:
            raise ValueError(f"a tool path needs shape (N >= 2, 3), got {points.shape}")
        segments = np.stack([points[:-1], points[1:]], axis=1)
        with self._lock:
            if self._path is not None:
                self._path.remove()
            self._path = self.server.scene.add_line_segments(
                "/plan/tool_path", segments, COLORS["path"], thickness=4.0, thickness_units="screen"
            )

    def on_world(self, message: Any, initial: bool = False) -> bool:
        """A world message (``docs/schemas/world.json``: the reply of
        ``<prefix>/world`` or a ``world/changes`` sample): draw its totems.

        Args:
            initial: The answer to the start-up query: drawn only if no
                change arrived first (changes come in order; a restarted
                service may start again from a lower revision).

        Returns:
            Whether it was drawn.

        Raises:
            InvalidWorld: The message is not a valid world for this scene
                (nothing is redrawn).
        """
        if not isinstance(message, dict):
            raise InvalidWorld("world", "must be an object")
        revision = message.get("revision")
        if not isinstance(revision, int) or isinstance(revision, bool) or revision < 0:
            raise InvalidWorld("revision", f"must be an integer >= 0, got {revision!r}")
        world = World(revision, World.totems_from_json(message.get("totems"), self.scene))
        world.validate(self.scene)
        with self._lock:
            if initial and self.world_revision is not None:
                return False
            self.world_revision = revision
            with self.server.atomic():
                self._draw_totems(world.totems)
            counts = collections.Counter(t.status for t in world.totems)
            unsure = ", ".join(f"{counts[s]} {s.value}" for s in
                               (TotemStatus.MOVING, TotemStatus.UNKNOWN, TotemStatus.HELD)
                               if counts[s])
            self._world_status.content = (
                f"**world:** revision {revision} · {len(world.totems)} totems"
                + (f" ({unsure})" if unsure else ""))
        return True

    def _follow_gripper(self, state: dict[str, Any], q_rad: np.ndarray) -> None:
        """Picked up: a moving totem the fingers close on, the tool tip at it;
        let go when they open. The totems are redrawn when that changes."""
        servos = state.get("servos")
        tick = servos[-1].get("position_tick") if isinstance(servos, list) and servos and \
            isinstance(servos[-1], dict) else None
        if not isinstance(tick, int | float) or not math.isfinite(tick):
            return
        if not self._carried and not any(t.status is TotemStatus.MOVING for t in self._drawn):
            return  # nothing that could be picked up: no kinematics at 50 Hz
        width = self.scene.robot.gripper.width_at(float(tick))
        tip = frames(self.scene.robot, q_rad)[-1, :3, 3]
        with self._lock:
            carried = {t.id for t in self._drawn if t.status is TotemStatus.MOVING
                       and width <= 2.0 * t.radius_m + CARRIED_SLACK_M
                       and (t.id in self._carried or np.linalg.norm(
                           tip[:2] - self.scene.totem_position(t.as_totem())[:2]) <= t.radius_m)}
            if carried != self._carried:
                self._carried = carried
                with self.server.atomic():
                    self._draw_totems(self._drawn)

    def on_state(self, state: dict[str, Any]) -> None:
        """A driver state message (``docs/schemas/state.json``)."""
        q = state.get("q_rad")
        if not isinstance(q, list) or len(q) != self.scene.robot.dof:
            return
        q_rad = np.array(q, dtype=float)
        if not np.all(np.isfinite(q_rad)):
            return
        self.states_received += 1
        self._follow_gripper(state, q_rad)
        if self.set_q(q_rad):
            degrees = ", ".join(f"{math.degrees(v):+.1f}" for v in q_rad)
            status = state.get("status", "?")
            self._status.content = f"**state:** {status} · q = [{degrees}] deg"


# --- the command -----------------------------------------------------------------




def _parser() -> StrictParser:
    parser = StrictParser(
        prog="armplan view",
        description="The arm, the table, the workspace map and a planned tool path in the "
        "browser, following the driver's state (served on 127.0.0.1 only).",
    )
    parser.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene TOML file")
    parser.add_argument("--port", type=int, default=ViewerOptions().port, help="HTTP port")
    parser.add_argument(
        "--trajectory",
        metavar="FILE",
        help="draw this trajectory's tool path (armplan plan --json)",
    )
    parser.add_argument("--no-map", action="store_true", help="do not colour the cells")
    parser.add_argument("--zenoh-config", default=None, help="Zenoh config file (JSON5)")
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        help="Zenoh endpoint to connect (default: the planner's and the driver's private "
        "Unix sockets)",
    )
    parser.add_argument("--prefix", default=None, help="key prefix (default armplan/<robot>)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log to stderr")
    return parser


def main(argv: list[str]) -> int:
    """``armplan view [--scene FILE] [--port N] [--trajectory FILE] [--no-map]
    [Zenoh options]``: serve until SIGINT or SIGTERM; returns the exit status."""
    prog = "armplan view"
    try:
        args = _parser().parse_args(argv)
    except UsageError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s"
    )
    if not 1 <= args.port <= 65535:
        print(f"{prog}: error: --port must be within 1..65535", file=sys.stderr)
        return EXIT_USAGE
    try:
        scene = load_scene(args.scene)
        trajectory = load_trajectory(args.trajectory, "--trajectory") if args.trajectory else None
    except ArmplanError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    import viser
    import zenoh

    from transport.config import SessionSettings, endpoints, open_session
    from transport.keys import Keys

    options = ViewerOptions(port=args.port, show_map=not args.no_map)
    try:
        server = viser.ViserServer(host=HOST, port=options.port, verbose=False)
    except OSError as error:
        print(f"{prog}: error: cannot serve on {HOST}:{options.port}: {error}", file=sys.stderr)
        return EXIT_FAILURE
    session = None
    try:
        view = ArmView(scene, server, options)
        if trajectory is not None:
            view.set_tool_path(tool_path(scene, trajectory))
        settings = SessionSettings(
            connect=endpoints(args.connect, args.zenoh_config, "planner", "driver"),
            config_file=args.zenoh_config,
        )
        session = open_session(settings)
        keys = Keys.for_robot(scene.robot.name, args.prefix)

        def on_sample(sample: Any) -> None:
            try:
                view.on_state(json.loads(sample.payload.to_bytes()))
            except (ValueError, TypeError) as error:
                log.warning("bad state message: %s", error)

        def on_world(sample: Any) -> None:
            try:
                view.on_world(json.loads(sample.payload.to_bytes()))
            except (ValueError, TypeError, ArmplanError) as error:
                log.warning("bad world on %s: %s", sample.key_expr, error)

        def ask_world() -> None:
            """The planner's world at start; its changes follow (quietly
            nothing if no planner runs yet: the first change draws it)."""
            try:
                for reply in session.get(keys.world, timeout=10.0):
                    if reply.ok is not None:
                        view.on_world(json.loads(reply.ok.payload.to_bytes()), initial=True)
            except (ValueError, TypeError, ArmplanError, zenoh.ZError) as error:
                log.warning("bad world reply: %s", error)

        def on_trajectory(sample: Any) -> None:
            try:
                trajectory = trajectory_of(json.loads(sample.payload.to_bytes()))
                view.set_tool_path(tool_path(scene, trajectory))
            except (ValueError, TypeError, ArmplanError) as error:
                log.warning("bad trajectory on %s: %s", sample.key_expr, error)

        subscriber = session.declare_subscriber(keys.state, on_sample)
        world_subscriber = session.declare_subscriber(keys.world_changes, on_world)
        threading.Thread(target=ask_world, name="world-query", daemon=True).start()
        path_key = f"{keys.prefix}/{VIEW_TRAJECTORY_KEY}"
        path_subscriber = session.declare_subscriber(path_key, on_trajectory)
        with until_signal() as done:
            print(
                f"armplan view: http://{HOST}:{server.get_port()}/ following {keys.state} and "
                f"{keys.world_changes}, paths from {path_key}",
                flush=True,
            )
            wait(done)
        subscriber.undeclare()
        world_subscriber.undeclare()
        path_subscriber.undeclare()
        return EXIT_OK
    except ArmplanError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return EXIT_FAILURE
    finally:
        if session is not None:
            session.close()
        server.stop()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
