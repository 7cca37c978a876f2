"""``armplan calibrate``: the command line of :mod:`driver.calibrate`.

Errors are one line on stderr and a non-zero exit status: 2 for a bad
argument or file, 1 for a bus or calibration failure, 130 when interrupted.
"""

from __future__ import annotations

import difflib
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from driver.bus import Bus, BusOptions
from driver.calibrate import (
    Ask,
    CalibrationError,
    CalibrationOptions,
    CalibrationResult,
    Question,
    QuestionKind,
    calibrate,
    rewrite_robot_text,
    validate_robot_text,
)
from driver.grip_calibration import GripperMeasurement, measure_gripper, rewrite_grip_text
from scenes import DEFAULT_ROBOT
from scenes.exceptions import ArmplanError
from scenes.model import Robot, load_robot
from transport.cli_parser import StrictParser, UsageError

if TYPE_CHECKING:
    from driver.emulator_process import EmulatorProcess

__all__ = ["main"]

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def _parser() -> StrictParser:
    parser = StrictParser(
        prog="armplan calibrate",
        description="Measure the servos' zero offsets in the home pose, check the signs, "
        "and write a calibrated copy of the robot file.",
    )
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", help="serial device of the bus (e.g. /dev/armplan-bus)")
    where.add_argument("--sim", action="store_true", help="start the MX-28 emulator and use it")
    parser.add_argument("--robot", default=str(DEFAULT_ROBOT), help="robot file (TOML)")
    parser.add_argument(
        "--out", default=None, help="calibrated copy (default: <robot stem>.calibrated.toml here)"
    )
    parser.add_argument("--yes", action="store_true", help="save without asking")
    parser.add_argument("--no-sign-check", action="store_true", help="do not move any joint")
    instead = parser.add_mutually_exclusive_group()
    instead.add_argument(
        "--lag", action="store_true",
        help="instead: measure how far the servos trail a moving goal (the wrist roll turns "
        "1 rad and back) and write servo.response_lag_s")
    instead.add_argument(
        "--gripper", action="store_true",
        help="instead: measure the gripper's open and closed ticks and its load on a totem "
        "of --totem-width-m (put between the fingers when asked) and write "
        "gripper.min_grip_load")
    parser.add_argument("--totem-width-m", type=float, default=None, metavar="M",
                        help="the known totem's width for --gripper (default: the lab "
                        "scene's totem)")
    parser.add_argument(
        "--latency-ms",
        type=float,
        default=BusOptions().latency_timer_ms,
        metavar="MS",
        help="the SDK's LATENCY_TIMER (reply timeouts)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log to stderr")
    return parser


def _stdin_ask(question: Question) -> str | None:
    print(question.text, end="", flush=True)
    line = sys.stdin.readline() if sys.stdin is not None else ""
    if sys.stdin is None or not sys.stdin.isatty():
        print(flush=True)  # no echo of the answer to end the line
    if not line:
        print("(no answer: stdin is closed)", flush=True)
        return None
    return line.rstrip("\n")


def _report(robot: Robot, result: CalibrationResult) -> None:
    print("joint         ticks  spread  offset (old -> new)  sign (old -> new)")
    for k, joint in enumerate(robot.joints):
        print(
            f"{joint.name:<12} {result.ticks[k]:>6} {result.spread_ticks[k]:>7}  "
            f"{result.old_offsets[k]:>6} -> {result.new_offsets[k]:<6}      "
            f"{result.old_signs[k]:+d} -> {result.new_signs[k]:+d}"
        )
    for check in result.sign_checks:
        verdict = {"y": "confirmed", "n": "FLIPPED"}.get(check.answer or "", "not confirmed")
        print(
            f"sign of {check.joint}: goal {check.commanded_ticks:+d} ticks, "
            f"moved {check.moved_ticks:+d}: {verdict}"
        )


def _lab_totem_width() -> float:
    from scenes import DEFAULT_SCENE
    from scenes.scene import load_scene

    return 2.0 * load_scene(DEFAULT_SCENE).totem_radius_m


def _placing(ask: Ask, emulator: EmulatorProcess | None, robot: Robot, width_m: float) -> Ask:
    """``ask``, except that with ``--sim`` the emulator holds the totem
    between the fingers when the person is asked to."""
    if emulator is None:
        return ask

    def answer(question: Question) -> str | None:
        if question.kind is QuestionKind.TOTEM:
            emulator.hold_object(robot.gripper.servo_id, robot.gripper.tick_at(width_m))
            print(f"{question.text}(--sim: the emulator holds it)", flush=True)
            return ""
        return ask(question)

    return answer


def _report_gripper(found: GripperMeasurement) -> None:
    print(f"gripper: stops at {found.open_tick} ticks open and {found.closed_tick} closed "
          "(empty)")
    print(f"on the {1e3 * found.totem_width_m:.1f} mm totem: stops at {found.on_totem_tick} "
          f"ticks, where the robot file's width figures read {1e3 * found.on_totem_width_m:.1f}"
          f" mm; Present Load {found.load:.3f} -> min_grip_load {found.min_grip_load:.3f}")


def _offer(robot_path: Path, out: Path, new_text: str, yes: bool, ask: Ask) -> None:
    """Show the change as a diff; save it on ``--yes`` or an interactive y."""
    validate_robot_text(new_text, out)
    diff = "".join(
        difflib.unified_diff(
            robot_path.read_text().splitlines(keepends=True),
            new_text.splitlines(keepends=True),
            fromfile=str(robot_path),
            tofile=str(out),
        )
    )
    print(diff if diff else f"no change: {robot_path} is already calibrated", flush=True)
    save = yes
    if not save:
        answer = ask(Question(QuestionKind.SAVE, f"Save {out}? [y/N] "))
        save = answer is not None and answer.strip().lower() == "y"
    if save:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(new_text)
        print(f"saved {out}: use it with --robot {out}", flush=True)
    else:
        print(f"not saved ({out} unchanged)", flush=True)


def main(argv: list[str], ask: Ask | None = None) -> int:
    """``armplan calibrate (--port DEV | --sim) [--robot FILE] [--out FILE]
    [--yes] [--no-sign-check | --lag | --gripper [--totem-width-m M]]``; returns the
    exit status.

    Args:
        argv: Arguments after ``calibrate``.
        ask: Who answers the questions (default: stdin).
    """
    prog = "armplan calibrate"
    ask = ask or _stdin_ask
    try:
        args = _parser().parse_args(argv)
    except UsageError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    if args.verbose:
        logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    from driver.emulator import EmulatorConfig
    from driver.emulator_process import EmulatorProcess
    from transport.driver_cli import home_positions

    emulator: EmulatorProcess | None = None
    bus: Bus | None = None
    try:
        robot_path = Path(args.robot)
        robot = load_robot(robot_path)
        out = Path(args.out) if args.out else Path.cwd() / f"{robot_path.stem}.calibrated.toml"
        if args.sim:
            emulator = EmulatorProcess(EmulatorConfig(positions=home_positions(robot)))
        port = emulator.path if emulator is not None else args.port
        if args.lag:
            from driver.lag import measure_lag, rewrite_lag_text

            found = measure_lag(robot, port, BusOptions(latency_timer_ms=args.latency_ms),
                                comm_timeout_s=1.0 if args.sim else 0.1)
            print(f"{found.joint}: present trails the goal by {1e3 * found.lag_s:.1f} ms "
                  f"(largest gap {found.max_gap_rad:.4f} rad over {found.cycles} cycles, "
                  "no lead)")
            new_text = rewrite_lag_text(robot_path.read_text(), max(0.0, found.lag_s))
        else:
            bus = Bus(robot, port, BusOptions(latency_timer_ms=args.latency_ms))
            bus.open()
            if args.gripper:
                width = (_lab_totem_width() if args.totem_width_m is None
                         else args.totem_width_m)
                found = measure_gripper(bus, robot, _placing(ask, emulator, robot, width), width)
                _report_gripper(found)
                new_text = rewrite_grip_text(robot_path.read_text(), found.min_grip_load)
            else:
                options = CalibrationOptions(check_signs=not args.no_sign_check)
                result = calibrate(bus, robot, ask, options)
                _report(robot, result)
                new_text = rewrite_robot_text(robot_path.read_text(), robot.joint_names,
                                              result.new_offsets, result.new_signs)
        _offer(robot_path, out, new_text, args.yes, ask)
        return EXIT_OK
    except CalibrationError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return EXIT_FAILURE
    except ArmplanError as error:
        failure = EXIT_USAGE if error.code == "bad_config" else EXIT_FAILURE
        print(f"{prog}: error: {error}", file=sys.stderr)
        return failure
    except (TimeoutError, OSError) as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if bus is not None:
            bus.close()
        if emulator is not None:
            emulator.stop()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
