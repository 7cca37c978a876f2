"""The ``armplan`` command: one entry point, a subcommand per job.

Numbers are SI on the command line (m, rad); cells are ``I,J``. Errors are
one line on stderr and a non-zero exit; with ``--json`` also an error object
``{"error": {"code", "message", "detail"}}`` on stdout. No traceback for a
user's mistake.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from scenes import DEFAULT_SCENE
from scenes.exceptions import ArmplanError, InvalidInput
from scenes.scene import Scene, load_scene, parse_cell
from transport.cli_parser import StrictParser, UsageError

__all__ = ["main"]

log = logging.getLogger(__name__)

EXIT_USER_ERROR = 2
EXIT_FAILURE = 1




def _emit(payload: dict[str, Any], stream: Any = None) -> None:
    json.dump(payload, stream or sys.stdout, indent=None, separators=(",", ":"))
    (stream or sys.stdout).write("\n")


def _check_output(path: str | None, option: str) -> None:
    """An output file's directory must exist: it is never created (a typo
    would otherwise leave directories anywhere, /nonexistent/ included).

    Raises:
        InvalidInput: It does not.
    """
    if path is None or path == "-":
        return
    parent = Path(path).parent
    if not parent.is_dir():
        raise InvalidInput(option, f"the directory {parent} does not exist (create it first)")


def _write_json(path: str, payload: dict[str, Any]) -> None:
    if path == "-":
        _emit(payload)
        return
    _check_output(path, "--json")
    Path(path).write_text(json.dumps(payload, indent=1) + "\n")


def _floats(values: Sequence[str], name: str) -> np.ndarray:
    try:
        array = np.array([float(v) for v in values])
    except ValueError:
        raise InvalidInput(name, f"must be numbers, got {list(values)}") from None
    if not np.all(np.isfinite(array)):
        raise InvalidInput(name, f"must be finite, got {array.tolist()}")
    return array


def _joints_arg(text: str, scene: Scene, name: str) -> np.ndarray:
    from scenes.model import validate_configuration

    return validate_configuration(scene.robot, _floats(text.split(","), name), name)


# --- fk / ik -------------------------------------------------------------


def _cmd_fk(args: argparse.Namespace, scene: Scene) -> int:
    from scenes.kinematics import fk
    from scenes.model import validate_configuration

    robot = scene.robot
    q = validate_configuration(robot, _floats(args.q, "q"), "q")
    pose = fk(robot, q)
    payload = {"position": pose[:3, 3].tolist(), "rotation": pose[:3, :3].tolist()}
    if args.json:
        _emit(payload)
    else:
        print("position [m]:", np.array2string(pose[:3, 3], precision=6))
        print("rotation:\n" + np.array2string(pose[:3, :3], precision=6))
    return 0


def _cmd_ik(args: argparse.Namespace, scene: Scene) -> int:
    from planner.workspace import ik_answer, ik_map

    if args.cell is not None and args.xyz:
        raise InvalidInput("ik", "give either X Y Z or --cell, not both")
    if args.cell is None and len(args.xyz) != 3:
        raise InvalidInput("position", "give X Y Z [m] or --cell I,J")
    answer = ik_answer(
        scene, {c.cell: c for c in ik_map(scene)} if args.cell is not None else {},  # 46 ms
        cell=None if args.cell is None else parse_cell(args.cell),
        position=None if args.cell is not None else _floats(args.xyz, "position"),
        yaw=None if args.yaw is None else float(_floats([args.yaw], "yaw")[0]))
    if args.json:
        _emit(answer)
        return 0
    x, y, z = answer["position"]
    tilt = answer.get("tilt_rad") or 0.0
    print(f"tool tip at ({x:.4f}, {y:.4f}, {z:.4f}) m, "
          + (f"the approach tilted {_tilt_words(tilt)} (a tilted cell: no straight-down "
             "grasp reaches it), the fingers closing horizontally" if tilt else "pointing down")
          + (f"; grasp point raised {1e3 * answer['raise_m']:.1f} mm (a yellow cell: "
             "straight down at the grasp height leaves the joint limits)"
             if answer.get("raise_m") else ""))
    names = "  ".join(f"{n:>11}" for n in answer["joint_names"])
    print(f"      {names}   [rad]")
    for q, ok in zip(answer["solutions"], answer["within_limits"], strict=True):
        print(f"{'ok ' if ok else 'lim'}   " + "  ".join(f"{v:>11.5f}" for v in q))
    print("ok: within the joint limits; lim: a branch beyond them")
    return 0


# --- map -----------------------------------------------------------------


def _cmd_map(args: argparse.Namespace, scene: Scene) -> int:
    if args.ik_only:
        if args.pairs or args.scenes or args.workers is not None or args.scheduler:
            raise InvalidInput(
                "map", "--ik-only takes no --pairs, --scenes, --workers or --scheduler"
            )
        return _map_ik_only(args, scene)
    if args.scheduler is None and args.workers != 1:
        from planner.pool import start_forkserver

        # Its imports, and the scene's NLP loads, overlap this process's imports.
        start_forkserver(None if args.scenes else scene.source)
    from planner import batch

    # matplotlib's import (0.5 s) overlaps the plans, which run in other processes.
    plots = _importing("planner.batch_plots") if args.png else None
    options: dict[str, Any] = {"workers": args.workers, "scheduler": args.scheduler}
    if args.scenes:
        payload = batch.sweep(args.scenes, pairs=args.pairs, **options)
        if args.png:
            plots.result().plot_sweep(payload, [load_scene(s) for s in args.scenes], args.png)
    elif args.pairs:
        payload = batch.plan_pairs(scene, **options)
        if args.png:
            plots.result().plot_pairs(payload, args.png)
    else:
        payload = batch.plan_map(scene, **options)
        if args.png:
            plots.result().plot_map(payload, scene, args.png)
    if args.json:
        _write_json(args.json, payload)
    if args.json != "-":
        print(batch.summary_line(payload))
    return 0


def _tilt_words(tilt_rad: float) -> str:
    """A grasp's tilt as a person reads it: degrees, and which way."""
    way = "towards the base" if tilt_rad < 0 else "away from the base"
    return f"{math.degrees(abs(tilt_rad)):.1f}° {way}"


def _importing(module: str) -> Future[Any]:
    """``module``, imported in a background thread."""
    executor = ThreadPoolExecutor(1, thread_name_prefix="import")
    future = executor.submit(importlib.import_module, module)
    executor.shutdown(wait=False)
    return future


def _map_ik_only(args: argparse.Namespace, scene: Scene) -> int:
    from planner.workspace import ik_map, ik_map_to_json

    cells = ik_map(scene)
    payload = ik_map_to_json(scene, cells)
    if args.json:
        _write_json(args.json, payload)
    if args.png:
        from planner.plots import plot_ik_map

        plot_ik_map(scene, cells, args.png)
    if args.json != "-":
        from planner.workspace import Reach

        print(f"{scene.name}: " + ", ".join(
            f"{sum(c.status is reach for c in cells)} {reach.value}" for reach in Reach))
    return 0


# --- plan ----------------------------------------------------------------


def _cmd_plan(args: argparse.Namespace, scene: Scene) -> int:
    from planner.plan import Planner

    robot = scene.robot
    q_start = robot.q_home if args.start == "home" else _joints_arg(args.start, scene, "from")
    goals = [args.to is not None, args.to_joints is not None, args.pick is not None]
    if sum(goals) != 1 or (args.pick is None) != (args.place is None):
        raise InvalidInput("plan", "give one of --to I,J, --to-joints Q..., or --pick with --place")
    started = time.perf_counter()
    planner = Planner(scene)
    constructed_s = time.perf_counter() - started
    if args.to is not None:
        result = planner.plan_to_cell(q_start, parse_cell(args.to))
    elif args.to_joints is not None:
        result = planner.plan_to_joints(q_start, _joints_arg(args.to_joints, scene, "to-joints"))
    else:
        result = planner.pick_and_place(q_start, parse_cell(args.pick), parse_cell(args.place))
    trajectory = result.trajectory
    payload = trajectory.to_json()
    payload["limits_used"] = result.limits
    payload["grasps"] = list(result.grasps)
    if args.json:
        _write_json(args.json, payload)
    if args.plot:
        from planner.plots import plot_trajectory

        plot_trajectory(robot, trajectory, args.plot)
    if args.json != "-":
        print(_plan_summary(trajectory, time.perf_counter() - started, constructed_s,
                            planner.optimizer, result.grasps))
    return 0


def _plan_summary(trajectory: Any, wall_s: float, constructed_s: float, optimizer: Any,
                  grasps: Sequence[dict[str, Any]] = ()) -> str:
    """What a plan is and what the user waited for, in a few lines."""
    lines = [f"motion {trajectory.duration_s:.2f} s"]
    if trajectory.gripper:
        hold_s = optimizer.robot.gripper.actuation_time_s
        lines[0] += (f"; with the driver standing still up to {hold_s:.2f} s for each of the "
                     f"{len(trajectory.gripper)} gripper actions (an open only until the "
                     f"gripper is open), at most "
                     f"{trajectory.duration_s + len(trajectory.gripper) * hold_s:.2f} s in all")
    for grasp in grasps:
        i, j = grasp["cell"]
        raised = (f", raised {1e3 * grasp['raise_m']:.1f} mm: straight down at the grasp "
                  "height leaves the joint limits" if grasp["raise_m"] > 0 else "")
        tilted = (f", the approach tilted {_tilt_words(grasp['tilt_rad'])}"
                  if grasp.get("tilt_rad") else "")
        lines.append(f"grasp in ({i},{j}) with the tool tip {1e3 * grasp['height_m']:.1f} mm "
                     f"above the table{raised}{tilted}")
    for kind, label in (("world", "to the world (table, totems)"),
                        ("self", "within the arm (and the totem it carries)")):
        place = trajectory.clearance.get(kind)
        if place is not None:
            lines.append(f"smallest distance {label}: {1e3 * place['distance_m']:.1f} mm, "
                         f"{place['link']}-{place['object']} at t = {place['t_s']:.2f} s")
    stages = ", ".join(f"{k} {v:.0f}" for k, v in trajectory.timing_ms.items())
    planning_ms = sum(trajectory.timing_ms.values())
    nlps = (f"{optimizer.loads} NLP(s) loaded from the cache" if not optimizer.builds
            else f"{optimizer.builds} NLP(s) built, {optimizer.loads} loaded")
    setup_ms = 1e3 * constructed_s + optimizer.setup_ms
    lines.append(f"planning {planning_ms:.0f} ms ({stages} ms); set-up {setup_ms:.0f} ms "
                 f"({nlps} in {optimizer.setup_ms:.0f} ms); {wall_s:.2f} s in all")
    return "\n".join(lines)


# --- urdf ----------------------------------------------------------------


def _cmd_urdf(args: argparse.Namespace, scene: Scene) -> int:
    from planner.urdf import to_srdf, to_urdf

    text = to_srdf(scene.robot) if args.srdf else to_urdf(scene.robot)
    sys.stdout.write(text)
    return 0


# --- schemas ---------------------------------------------------------------


def _cmd_schemas(args: argparse.Namespace, scene: Scene) -> int:
    from transport.messages import SCHEMAS

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, schema in SCHEMAS.items():
        document = {"$schema": "https://json-schema.org/draft/2020-12/schema",
                    "$id": f"{name}.json", **schema}
        (out / f"{name}.json").write_text(json.dumps(document, indent=1) + "\n")
    print(f"wrote {len(SCHEMAS)} schemas to {out}/")
    return 0


# --- serve ---------------------------------------------------------------


def _session_settings(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """The planner service's session: it listens as the planner, connects to the driver."""
    from transport.config import SessionSettings, endpoints

    return SessionSettings(
        listen=endpoints(args.listen, args.zenoh_config, "planner"),
        connect=endpoints(args.connect, args.zenoh_config, "driver"),
        config_file=args.zenoh_config,
    )


def _cmd_credentials(args: argparse.Namespace, scene: Scene) -> int:
    from transport.credentials import write_credentials

    written = write_credentials(args.out, args.runtime_dir)
    print(f"armplan credentials: wrote {', '.join(sorted(written))} in {args.out} "
          "(each readable by you only). Copy them where the services read them:")
    print("  planner.json5, credentials.txt -> /etc/armplan/zenoh/ on the planner's machine "
          "(armplan serve --zenoh-config)")
    print("  driver.json5, credentials.txt  -> /etc/armplan/zenoh/ on the lab PC "
          "(armplan driver --zenoh-config)")
    print("  observer.json5  (reads)                      -> whoever watches "
          "(armplan view --zenoh-config)")
    print("  operator.json5  (reads, resets, stops)       -> the person at the arm "
          "(armplan driver reset --zenoh-config)")
    print("  commander.json5 (reads, stops, executes, puts the world) -> the programs that "
          "run tasks")
    print("  planner-remote-tls.json5                     -> the planner on another machine "
          "(docs/ops.md, TLS)")
    return 0


def _cmd_serve(args: argparse.Namespace, scene: Scene) -> int:
    import faulthandler

    from transport.config import announce_private, warn_if_open
    from transport.keys import Keys
    from transport.planner_service import PlannerService, ServiceOptions
    from transport.signals import until_signal, wait
    from transport.single import PlannerClaim
    from transport.world_store import WorldStore, default_world_file

    if args.zenoh_config:
        from transport.credentials import check_no_placeholder

        check_no_placeholder(args.zenoh_config)
    # A crash in native code (CasADi, IPOPT, FCL) leaves its Python stack in the log.
    faulthandler.enable()
    from planner.pool import start_forkserver

    # The workers' forkserver loads the scene's NLPs while this process
    # opens its session; every worker then forks with them.
    start_forkserver(scene.source, carrying=True)
    if not args.verbose:  # a service logs its events (driver gone, failures)
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
        logging.getLogger("toppra").setLevel(logging.WARNING)
    settings = _session_settings(args)
    keys = Keys.for_robot(scene.robot.name, args.prefix)
    warn_if_open("armplan serve", settings)
    session = _open_planner_session(settings, keys)
    try:
        # The claim comes before the world file: a second planner must not
        # touch the first one's file.
        claim = PlannerClaim(session, keys, settings.listen).acquire()
        world_file = Path(args.world_file) if args.world_file else default_world_file(scene)
        world = WorldStore(scene, world_file)
        print(f"armplan serve: world revision {world.get().revision} ({world_file})", flush=True)
        service = PlannerService(
            scene, session, keys,
            ServiceOptions(workers=args.workers, max_in_flight=args.max_in_flight),
            world, claim,
        ).start()
        with until_signal(service.ended) as done:
            print(f"armplan serve: {keys.prefix}/{{plan,ik,map,world}} and "
                  f"{keys.prefix}/command/{{plan,world}} ready", flush=True)
            announce_private("armplan serve", settings)
            wait(done)
        service.close()
        if service.lost_to is not None:
            raise service.lost_to
    finally:
        session.close()
    return 0


def _open_planner_session(settings, keys):  # type: ignore[no-untyped-def]
    """The planner's session; when its socket is taken, the error names the
    planner that holds it.

    Raises:
        PlannerAlreadyServing: A live planner holds the socket.
        ConfigError: The session cannot be opened for another reason.
    """
    from transport.config import SessionSettings, open_session
    from transport.single import PlannerAlreadyServing, who_serves

    try:
        return open_session(settings)
    except ArmplanError as error:
        taken = [e for e in settings.listen if e.startswith("unixsock-stream/")]
        if not taken or "lock" not in str(error):
            raise
        probe = open_session(SessionSettings(connect=taken))
        try:
            other = who_serves(probe, keys)
        finally:
            probe.close()
        raise PlannerAlreadyServing(keys.prefix, other or {"listen": taken}) from None


def _zenoh_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--zenoh-config", default=None, help="Zenoh config file (JSON5)")
    p.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on")
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect")
    p.add_argument("--prefix", default=None, help="key prefix (default armplan/<robot>)")


# --- driver / emulator (the driver package parses its own arguments) -------


def _delegate(module: str, function: str) -> Callable[[list[str]], int]:
    def run(argv: list[str]) -> int:
        import importlib

        return int(getattr(importlib.import_module(module), function)(argv))

    return run


DELEGATED = {
    "calibrate": _delegate("transport.calibrate_cli", "main"),
    "demo": _delegate("transport.demo", "main"),
    "driver": _delegate("transport.driver_cli", "main_driver"),
    "emulator": _delegate("transport.driver_cli", "main_emulator"),
    "view": _delegate("transport.viewer", "main"),
}


def _parser() -> StrictParser:
    parser = StrictParser(prog="armplan", description=__doc__.split("\n")[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="log to stderr")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=StrictParser)

    def command(name: str, help_text: str) -> StrictParser:
        p = sub.add_parser(name, help=help_text)
        p.add_argument("--scene", default=str(DEFAULT_SCENE), help="scene TOML file")
        p.add_argument("--tool", type=float, default=None, metavar="M",
                       help="tool length [m] instead of the robot file's (the report "
                            "used 0.089 for its tasks, 0.099 in its FK check)")
        p.add_argument(
            "--json",
            nargs="?",
            const="-",
            default=None,
            help="JSON output (to a file, or stdout)",
        )
        return p

    p = command("fk", "forward kinematics: tool pose of a configuration")
    p.add_argument("q", nargs="+", help="Q1 ... Q5 [rad]")
    p.set_defaults(run=_cmd_fk)

    p = command("ik", "inverse kinematics, every branch, tool pointing down")
    p.add_argument("xyz", nargs="*", help="X Y Z tool-tip position [m]")
    p.add_argument("--yaw", default=None, help="grasp yaw [rad] (default: free)")
    p.add_argument("--cell", default=None, help="I,J: the cell's grasp point")
    p.set_defaults(run=_cmd_ik)

    p = command("map", "workspace map of every cell, from full plans (or IK only)")
    p.add_argument("--ik-only", action="store_true", help="IK reachability only")
    p.add_argument("--png", default=None, help="write the map (or matrix) as a PNG")
    p.add_argument("--pairs", action="store_true",
                   help="pick every totem, place it in every free cell: a matrix")
    p.add_argument("--workers", type=int, default=None,
                   help="local processes (default: every core; 1: in-process)")
    p.add_argument("--scheduler", default=None,
                   help="tcp://HOST:PORT: run on this Dask scheduler instead")
    p.add_argument("--scenes", nargs="+", default=None, metavar="TOML",
                   help="a sweep: several scene files, results keyed by scene name")
    p.set_defaults(run=_cmd_map)

    p = command("plan", "plan a collision-free, time-optimal motion")
    p.add_argument("--from", dest="start", default="home", help="home or Q1,...,Q5 [rad]")
    p.add_argument("--to", default=None, help="I,J: down to the cell's grasp point")
    p.add_argument("--to-joints", default=None, help="Q1,...,Q5 [rad]")
    p.add_argument("--pick", default=None, help="I,J: pick the totem standing here")
    p.add_argument("--place", default=None, help="K,L: place it here, then return home")
    p.add_argument("--plot", default=None, help="write joint plots as a PNG")
    p.set_defaults(run=_cmd_plan)

    p = command("urdf", "print the arm's URDF (or SRDF) to stdout")
    p.add_argument("--srdf", action="store_true", help="the SRDF instead")
    p.set_defaults(run=_cmd_urdf)

    p = command("credentials", "random Zenoh passwords and the access-controlled configs")
    p.add_argument("out", metavar="DIR", help="where to write them (created, mode 0700)")
    p.add_argument("--runtime-dir", default="/run/armplan", metavar="DIR",
                   help="the services' runtime directory (mode 0700), where the driver's Unix "
                   "socket for the planner is (default /run/armplan, systemd's RuntimeDirectory)")
    p.set_defaults(run=_cmd_credentials)

    p = command("schemas", "export the message JSON Schemas")
    p.add_argument("--out", default="docs/schemas", help="directory")
    p.set_defaults(run=_cmd_schemas)

    p = command("serve", "the planner service over Zenoh (loopback by default)")
    _zenoh_options(p)
    p.add_argument("--workers", type=int, default=2, help="planner processes")
    p.add_argument("--max-in-flight", type=int, default=8, help="busy beyond this")
    p.add_argument("--world-file", default=None,
                   help="the world's state file (default: "
                   "$XDG_STATE_HOME/armplan/<robot>-<scene>.world.json)")
    p.set_defaults(run=_cmd_serve)

    for name in DELEGATED:
        sub.add_parser(name, help=f"{name} (see armplan {name} --help)", add_help=False)
    return parser


def _fail(
    code: str, message: str, detail: dict[str, Any], as_json: bool, status: int
) -> int:
    print(f"armplan: error: {message}", file=sys.stderr)
    if as_json:
        _emit({"error": {"code": code, "message": message, "detail": detail}})
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``armplan``; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    as_json = "--json" in argv or any(a.startswith("--json=") for a in argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    if first in DELEGATED:
        rest = argv[argv.index(first) + 1 :]
        return DELEGATED[first](rest)
    try:
        args = _parser().parse_args(argv)
    except UsageError as error:
        return _fail("usage", str(error), {}, as_json, EXIT_USER_ERROR)
    if args.verbose:
        logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    try:
        _check_output(args.json, "--json")
        _check_output(getattr(args, "png", None), "--png")
        scene = load_scene(args.scene)
        if args.tool is not None:
            scene = scene.with_robot(scene.robot.with_tool(args.tool))
        return int(args.run(args, scene))
    except ArmplanError as error:
        return _fail(error.code, str(error), error.reply_detail(), as_json, EXIT_USER_ERROR)
    except KeyboardInterrupt:
        return _fail("interrupted", "interrupted", {}, as_json, 130)


if __name__ == "__main__":
    sys.exit(main())
