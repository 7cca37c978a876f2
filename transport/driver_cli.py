"""``armplan driver`` and ``armplan emulator``: the servo bus from the shell.

``armplan driver --port /dev/ttyUSB0`` (or ``--sim``, which starts the
emulator itself) takes the bus and serves it over Zenoh (the transport
package's driver node: ``execute``, ``stop``, ``state``; loopback endpoints
by default) until SIGINT or SIGTERM. With ``--run traj.json`` it executes
one trajectory file (the format of ``armplan plan --json``) and exits.
``armplan emulator`` runs the emulated servos alone and prints the pty.

Errors are one line on stderr and a non-zero exit status: 2 for a bad
argument, file or trajectory, 1 for a bus that fails, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time

import numpy as np

from driver.bus import BusOptions
from driver.emulator import EmulatorConfig, PtyEmulator
from driver.emulator_process import EmulatorProcess
from driver.executor import Executor, ExecutorOptions
from driver.state import DriverState, Status
from driver.table_world import TableWorld
from scenes import DEFAULT_ROBOT, DEFAULT_SCENE
from scenes.exceptions import ArmplanError
from scenes.model import Robot, load_robot
from scenes.scene import load_scene
from scenes.trajectory import Trajectory, load_trajectory
from transport.cli_parser import StrictParser, UsageError
from transport.signals import until_signal

__all__ = ["main_driver", "main_emulator"]

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130




class _BusFailed(Exception):
    pass


def _fail(prog: str, message: str, status: int) -> int:
    print(f"{prog}: error: {message}", file=sys.stderr)
    return status


def home_positions(robot: Robot) -> dict[int, int]:
    """Servo ID -> tick with the arm at home and the gripper open."""
    ticks = robot.to_ticks(robot.q_home)
    positions = {j.servo_id: int(t) for j, t in zip(robot.joints, ticks, strict=True)}
    positions[robot.gripper.servo_id] = robot.gripper.open_tick
    return positions


# --- armplan driver ------------------------------------------------------------

SIM_LATENCY_MS = 16.0
SIM_COMM_TIMEOUT_S = 1.0
"""With --sim: the emulator is a process on this machine, which competes
for the CPU with everything else (a browser, an IDE, a compiler beside
the driver), so its replies may come a scheduler slice late: the SDK's
default reply timeout, and a second of silence before the bus is a fault.
A real bus answers within its wire time and keeps the tighter defaults."""
START_TIMEOUT_S = 20.0
"""How long ``armplan driver`` keeps trying to take the bus at start: a
first attempt that times out on a loaded machine is retried (every
``ExecutorOptions.retry_period_s``), not the end of the driver."""


def _driver_parser() -> StrictParser:
    parser = StrictParser(
        prog="armplan driver", description="Own the servo bus and stream trajectories."
    )
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", help="serial device of the bus (e.g. /dev/ttyUSB0)")
    where.add_argument("--sim", action="store_true", help="start the MX-28 emulator and use it")
    parser.add_argument(
        "--sim-scene", default=str(DEFAULT_SCENE), metavar="FILE",
        help="with --sim: the scene whose totems stand on the emulated table, for the "
        "gripper to close on (default: the lab scene)")
    parser.add_argument(
        "--run", metavar="TRAJ.json", help="execute this trajectory file, then exit"
    )
    parser.add_argument("--robot", default=str(DEFAULT_ROBOT), help="robot file (TOML)")
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="control rate")
    parser.add_argument(
        "--latency-ms",
        type=float,
        default=None,
        metavar="MS",
        help="the SDK's LATENCY_TIMER (reply timeouts): at least the USB adapter's own "
        f"latency timer (FTDI: 16 ms unless set to 1); default {BusOptions().latency_timer_ms:g}, "
        f"{SIM_LATENCY_MS:g} with --sim",
    )
    parser.add_argument(
        "--comm-timeout-s",
        type=float,
        default=None,
        metavar="S",
        help="how long the bus may stay silent before it is a fault; default "
        f"{ExecutorOptions().comm_timeout_s:g}, {SIM_COMM_TIMEOUT_S:g} with --sim",
    )
    parser.add_argument(
        "--start-timeout-s",
        type=float,
        default=START_TIMEOUT_S,
        metavar="S",
        help="how long to keep trying to take the bus at start before giving up "
        f"(default {START_TIMEOUT_S:g})",
    )
    parser.add_argument("--zenoh-config", default=None, help="Zenoh config file (JSON5)")
    parser.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on")
    parser.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect")
    parser.add_argument("--prefix", default=None, help="key prefix (default armplan/<robot>)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log to stderr")
    return parser


def _run_file(executor: Executor, trajectory: Trajectory, done: threading.Event) -> int:
    robot = executor.robot
    accepted = executor.execute(trajectory)
    started = time.monotonic()
    deadline = started + accepted.expected_s + 10.0
    state = executor.state()
    while time.monotonic() < deadline and not done.is_set():
        state = executor.wait_idle(0.1)
        if state.status in (Status.IDLE, Status.FAULT) and (
            state.last_trajectory_id == accepted.trajectory_id
        ):
            break
    if done.is_set():
        executor.stop()
        executor.wait_idle(2.0)
        return _fail("armplan driver", "interrupted: the arm was stopped", EXIT_INTERRUPTED)
    if state.status is Status.FAULT and state.fault is not None:
        raise _BusFailed(f"fault during trajectory {accepted.trajectory_id}: {state.fault.message}")
    if state.status is not Status.IDLE:
        raise _BusFailed(f"trajectory {accepted.trajectory_id} did not finish in time")
    gap = robot.to_ticks(np.array(state.q_rad)) - robot.to_ticks(trajectory.q[-1])
    print(
        f"trajectory {accepted.trajectory_id} done in {time.monotonic() - started:.2f} s "
        f"(motion {accepted.duration_s:.2f} s, with gripper {accepted.expected_s:.2f} s), "
        f"{state.command_cycles} command cycles, final gap {int(np.max(np.abs(gap)))} ticks",
        flush=True,
    )
    return EXIT_OK


def _serve(args: argparse.Namespace, executor: Executor, done: threading.Event,
           emulator: EmulatorProcess | None = None) -> int:
    # the transport edge, loaded only when serving
    from transport.config import (
        SessionSettings,
        announce_private,
        endpoints,
        open_session,
        warn_if_open,
    )
    from transport.driver_node import DriverNode
    from transport.keys import Keys

    settings = SessionSettings(
        listen=endpoints(args.listen, args.zenoh_config, "driver"),
        connect=args.connect,
        config_file=args.zenoh_config,
    )
    warn_if_open("armplan driver", settings)
    session = open_session(settings)
    try:
        node = DriverNode(executor, session, Keys.for_robot(executor.robot.name, args.prefix),
                          emulator=emulator)
        node.start()
        print(f"armplan driver: {node.keys.execute} ready on {executor.port}", flush=True)
        announce_private("armplan driver", settings)
        last: DriverState | None = None
        while not done.wait(0.5):
            state = executor.state()
            if last is None or state.status is not last.status:
                log.info("status %s", state.status.value)
            last = state
        node.close()
    finally:
        session.close()
    return EXIT_OK


def _reset_parser() -> StrictParser:
    parser = StrictParser(
        prog="armplan driver reset",
        description="Power the servos up again after a fault that turned torque off "
        "(overload, overheating, input voltage): a person's decision, never automatic.",
    )
    parser.add_argument("--zenoh-config", default=None,
                        help="Zenoh config file (JSON5; with access control: the operator's)")
    parser.add_argument("--connect", action="append", default=[],
                        help="the driver's endpoint (default: its private Unix socket)")
    parser.add_argument("--robot", default=str(DEFAULT_ROBOT), help="robot file (TOML)")
    parser.add_argument("--prefix", default=None, help="key prefix (default armplan/<robot>)")
    parser.add_argument("--timeout-s", type=float, default=10.0, metavar="S")
    return parser


def main_reset(argv: list[str]) -> int:
    """``armplan driver reset [Zenoh options]``: ask the driver to reset; 0 once
    it is idle, 1 while the fault stands (it says why), 2 if no driver answered."""
    import json

    from transport.config import SessionSettings, endpoints, open_session
    from transport.keys import Keys

    prog = "armplan driver reset"
    try:
        args = _reset_parser().parse_args(argv)
        robot = load_robot(args.robot)
        session = open_session(SessionSettings(
            connect=endpoints(args.connect, args.zenoh_config, "driver"),
            config_file=args.zenoh_config))
    except UsageError as error:
        return _fail(prog, str(error), EXIT_USAGE)
    except ArmplanError as error:
        return _fail(prog, str(error), EXIT_USAGE)
    try:
        key = Keys.for_robot(robot.name, args.prefix).reset
        for reply in session.get(key, timeout=args.timeout_s):
            if reply.ok is None:
                return _fail(prog, reply.err.payload.to_bytes().decode(), EXIT_FAILURE)
            answer = json.loads(reply.ok.payload.to_bytes())
            print(json.dumps(answer, indent=1))
            if answer["status"] == "idle":
                return EXIT_OK
            fault = answer.get("fault") or {}
            return _fail(prog, f"still {answer['status']}: {fault.get('message', '')}",
                         EXIT_FAILURE)
    finally:
        session.close()
    return _fail(prog, f"no driver answered on {key} (is it running, and may this "
                 "session reset it?)", EXIT_USAGE)


def main_driver(argv: list[str]) -> int:
    """``armplan driver (--port DEV | --sim) [--run TRAJ.json] [--robot FILE]
    [--rate HZ] [Zenoh options]``, or ``armplan driver reset ...``; returns
    the exit status."""
    if argv[:1] == ["reset"]:
        return main_reset(argv[1:])
    prog = "armplan driver"
    try:
        args = _driver_parser().parse_args(argv)
    except UsageError as error:
        return _fail(prog, str(error), EXIT_USAGE)
    if args.verbose:
        logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    if not 1.0 <= args.rate <= 1000.0:
        return _fail(prog, f"--rate must be within 1..1000 Hz, got {args.rate}", EXIT_USAGE)
    latency_ms = args.latency_ms if args.latency_ms is not None else (
        SIM_LATENCY_MS if args.sim else BusOptions().latency_timer_ms)
    comm_timeout_s = args.comm_timeout_s if args.comm_timeout_s is not None else (
        SIM_COMM_TIMEOUT_S if args.sim else ExecutorOptions().comm_timeout_s)
    if not 0.0 <= latency_ms <= 100.0:
        return _fail(prog, f"--latency-ms must be within 0..100, got {latency_ms}", EXIT_USAGE)
    if not 0.0 < args.start_timeout_s <= 600.0:
        return _fail(prog, f"--start-timeout-s must be within (0, 600], got "
                     f"{args.start_timeout_s}", EXIT_USAGE)
    emulator: EmulatorProcess | None = None
    executor: Executor | None = None
    try:
        if args.zenoh_config:
            from transport.credentials import check_no_placeholder

            check_no_placeholder(args.zenoh_config)
        robot = load_robot(args.robot)
        trajectory = load_trajectory(args.run, "--run") if args.run else None
        with until_signal() as done:
            if args.sim:
                table = TableWorld.of_scene(load_scene(args.sim_scene), args.robot)
                emulator = EmulatorProcess(EmulatorConfig(positions=home_positions(robot),
                                                          world=table))
                log.info("emulator on %s", emulator.path)
            port = emulator.path if emulator is not None else args.port
            options = ExecutorOptions(
                rate_hz=args.rate,
                bus=BusOptions(latency_timer_ms=latency_ms),
                comm_timeout_s=comm_timeout_s,
            )
            executor = Executor(robot, port, options)
            executor.start()
            state = executor.wait_for(lambda s: s.status is Status.IDLE or done.is_set(),
                                      args.start_timeout_s)
            if state.status is not Status.IDLE:
                reason = state.fault.message if state.fault else state.status.value
                raise _BusFailed(f"cannot take the bus on {port}: {reason}")
            if trajectory is not None:
                return _run_file(executor, trajectory, done)
            return _serve(args, executor, done, emulator)
    except ArmplanError as error:
        return _fail(prog, str(error), EXIT_USAGE)
    except _BusFailed as error:
        return _fail(prog, str(error), EXIT_FAILURE)
    except (TimeoutError, OSError) as error:
        return _fail(prog, str(error), EXIT_FAILURE)
    except KeyboardInterrupt:
        return _fail(prog, "interrupted", EXIT_INTERRUPTED)
    finally:
        if executor is not None:
            executor.close()
        if emulator is not None:
            emulator.stop()


# --- armplan emulator ------------------------------------------------------------


def _emulator_parser() -> StrictParser:
    parser = StrictParser(
        prog="armplan emulator",
        description="Emulated MX-28 servos (Protocol 1.0) on a pseudo-terminal.",
    )
    parser.add_argument("--robot", default=str(DEFAULT_ROBOT), help="robot file: IDs and home")
    parser.add_argument("--link", default=None, help="also make this symlink to the pty")
    parser.add_argument("--scene", default=str(DEFAULT_SCENE), metavar="FILE",
                        help="the scene whose totems stand on the emulated table "
                        "(default: the lab scene)")
    parser.add_argument(
        "--adapter-latency-ms",
        type=float,
        default=0.0,
        help="delay each reply as a USB adapter would (FTDI default 16)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log to stderr")
    return parser


def main_emulator(argv: list[str]) -> int:
    """``armplan emulator [--robot FILE] [--scene FILE] [--link PATH]``: print the pty's path,
    answer until SIGINT or SIGTERM; returns the exit status."""
    prog = "armplan emulator"
    try:
        args = _emulator_parser().parse_args(argv)
    except UsageError as error:
        return _fail(prog, str(error), EXIT_USAGE)
    if args.verbose:
        logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    if args.adapter_latency_ms < 0:
        return _fail(prog, "--adapter-latency-ms must be >= 0", EXIT_USAGE)
    try:
        robot = load_robot(args.robot)
        config = EmulatorConfig(
            positions=home_positions(robot),
            link=args.link,
            adapter_latency_s=args.adapter_latency_ms / 1000.0,
            world=TableWorld.of_scene(load_scene(args.scene), args.robot),
        )
        emulator = PtyEmulator(config)
    except ArmplanError as error:
        return _fail(prog, str(error), EXIT_USAGE)
    except OSError as error:
        return _fail(prog, f"cannot open a pty: {error}", EXIT_FAILURE)
    try:
        with until_signal() as done:
            print(emulator.path, flush=True)
            stopper = threading.Thread(
                target=lambda: (done.wait(), emulator.request_stop()), daemon=True
            )
            stopper.start()
            emulator.run()
    finally:
        emulator.stop()
    return EXIT_OK
