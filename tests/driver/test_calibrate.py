"""``armplan calibrate`` on the emulator: offsets changed on purpose are
recovered, a flipped sign is caught, nothing is saved without a yes, and the
file is rewritten value by value (comments kept).

The emulator plays the arm: it starts with its horns where the reference
pose puts them under the *true* calibration; the test plays the person at
the arm, who answers the sign questions from what the horn really did.
"""

from __future__ import annotations

import configparser
import re
import shlex
import shutil
import subprocess
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pytest

from driver.bus import Bus, BusOptions
from driver.calibrate import (
    CalibrationError,
    Question,
    QuestionKind,
    rewrite_robot_text,
)
from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from driver.grip_calibration import measure_gripper, rewrite_grip_text
from scenes import DEFAULT_ROBOT
from scenes.model import Robot, load_robot
from tests.driver.settings import TEST_LATENCY_MS
from transport.calibrate_cli import main
from transport.driver_cli import home_positions

pytestmark = pytest.mark.timeout(60)

OFFSET_CHANGE = (37, -52, 18, -9, 73)
"""How far the 'real' arm's zeros are from the file's [tick]."""


def _true_positions(robot: Robot, offsets: Sequence[int], signs: Sequence[int]) -> dict[int, int]:
    """Servo ID -> tick of the arm held at home under the given calibration."""
    positions = {
        j.servo_id: round(o + s * q / robot.rad_per_tick)
        for j, o, s, q in zip(robot.joints, offsets, signs, robot.q_home, strict=True)
    }
    positions[robot.gripper.servo_id] = robot.gripper.open_tick
    return positions


class Observer:
    """The person at the arm: answers a sign question by looking at the joint
    (the emulated horn's motion, seen through the true sign)."""

    def __init__(self, robot: Robot, emulator: EmulatorProcess, true_signs: Sequence[int]):
        self.robot, self.emulator, self.true_signs = robot, emulator, true_signs
        self.start: dict[int, int] = {}
        self.asked: list[QuestionKind] = []

    def __call__(self, question: Question) -> str | None:
        self.asked.append(question.kind)
        if question.kind is QuestionKind.READY:
            for joint in self.robot.joints:
                tick = self.emulator.registers(joint.servo_id)["present_position"]
                self.start[joint.servo_id] = tick
            return ""
        if question.kind is QuestionKind.SIGN:
            assert question.joint is not None
            joint = self.robot.joints[question.joint]
            moved = (
                self.emulator.registers(joint.servo_id)["present_position"]
                - self.start[joint.servo_id]
            )
            dq_seen = self.true_signs[question.joint] * moved
            # the question states the move's sign in degrees: "moved +5.7 deg"
            stated_positive = " moved +" in question.text
            return "y" if (dq_seen > 0) == stated_positive else "n"
        return None  # the save question: the tests pass --yes or expect no save


@pytest.fixture
def make_arm(tmp_path: Path) -> Iterator:
    started: list[EmulatorProcess] = []

    def make(positions: dict[int, int]) -> EmulatorProcess:
        # no gravity: the person at the arm holds its weight (docs/calibration.md)
        process = EmulatorProcess(EmulatorConfig(positions=positions, link=str(tmp_path / "tty"),
                                                 gravity=None))
        started.append(process)
        return process

    yield make
    for process in started:
        process.stop()


def _argv(port: str, out: Path, *extra: str) -> list[str]:
    return [
        "--port",
        port,
        "--robot",
        str(DEFAULT_ROBOT),
        "--out",
        str(out),
        "--latency-ms",
        str(TEST_LATENCY_MS),
        *extra,
    ]


def test_round_trip_recovers_changed_offsets(robot: Robot, make_arm, tmp_path: Path) -> None:
    signs = [j.tick_sign for j in robot.joints]
    true_offsets = [j.tick_offset + d for j, d in zip(robot.joints, OFFSET_CHANGE, strict=True)]
    emulator = make_arm(_true_positions(robot, true_offsets, signs))
    observer = Observer(robot, emulator, signs)
    out = tmp_path / "calibrated.toml"

    assert main(_argv(emulator.path, out, "--yes"), ask=observer) == 0

    calibrated = load_robot(out)
    got = [j.tick_offset for j in calibrated.joints]
    assert np.max(np.abs(np.subtract(got, true_offsets))) <= 1, (got, true_offsets)
    assert [j.tick_sign for j in calibrated.joints] == signs
    assert observer.asked.count(QuestionKind.SIGN) == robot.dof
    # the arm is back where it was held, every torque off
    for joint in robot.joints:
        registers = emulator.registers(joint.servo_id)
        assert registers["torque_enable"] == 0
        assert abs(registers["present_position"] - observer.start[joint.servo_id]) <= 1
    # only the five tick_offset lines changed; comments and the rest are kept
    old = Path(DEFAULT_ROBOT).read_text().splitlines()
    new = out.read_text().splitlines()
    changed = [(a, b) for a, b in zip(old, new, strict=True) if a != b]
    assert len(changed) == robot.dof
    assert all(
        a.startswith("tick_offset = ") and b.startswith("tick_offset = ") for a, b in changed
    )
    # with the new file the held pose reads as home again
    ticks = [observer.start[j.servo_id] for j in robot.joints]
    assert np.max(np.abs(calibrated.from_ticks(np.array(ticks)) - robot.q_home)) < 2e-3


def test_sign_check_catches_a_flipped_sign(robot: Robot, make_arm, tmp_path: Path) -> None:
    # the elbow servo is mounted the other way round than the file says
    elbow = robot.joint_names.index("elbow")
    file_signs = [j.tick_sign for j in robot.joints]
    true_signs = list(file_signs)
    true_signs[elbow] = -true_signs[elbow]
    true_offsets = [j.tick_offset + d for j, d in zip(robot.joints, OFFSET_CHANGE, strict=True)]
    emulator = make_arm(_true_positions(robot, true_offsets, true_signs))
    out = tmp_path / "calibrated.toml"

    status = main(_argv(emulator.path, out, "--yes"), ask=Observer(robot, emulator, true_signs))

    assert status == 0
    calibrated = load_robot(out)
    assert [j.tick_sign for j in calibrated.joints] == true_signs
    got = [j.tick_offset for j in calibrated.joints]
    assert np.max(np.abs(np.subtract(got, true_offsets))) <= 1, (got, true_offsets)


def test_no_answer_shows_the_diff_and_saves_nothing(
    robot: Robot, make_arm, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    signs = [j.tick_sign for j in robot.joints]
    true_offsets = [j.tick_offset + d for j, d in zip(robot.joints, OFFSET_CHANGE, strict=True)]
    emulator = make_arm(_true_positions(robot, true_offsets, signs))
    out = tmp_path / "calibrated.toml"

    status = main(_argv(emulator.path, out, "--no-sign-check"), ask=lambda question: None)

    assert status == 0
    assert not out.exists()
    printed = capsys.readouterr().out
    base = robot.joints[0]
    assert f"-tick_offset = {base.tick_offset}\n" in printed
    assert f"+tick_offset = {true_offsets[0]}\n" in printed
    assert "not saved" in printed
    # no joint was moved: torque stayed off throughout
    assert emulator.counts()["write"] > 0
    for joint in robot.joints:
        assert emulator.registers(joint.servo_id)["torque_enable"] == 0


def test_a_servo_that_refuses_the_check_move_fails(
    robot: Robot, make_arm, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    signs = [j.tick_sign for j in robot.joints]
    offsets = [j.tick_offset for j in robot.joints]
    emulator = make_arm(_true_positions(robot, offsets, signs))
    # the shoulder's EEPROM angle limit stops right where it is held
    shoulder = robot.joints[1].servo_id
    emulator.poke(shoulder, "ccw_angle_limit", emulator.registers(shoulder)["present_position"])
    out = tmp_path / "calibrated.toml"
    observer = Observer(robot, emulator, signs)

    status = main(_argv(emulator.path, out, "--yes"), ask=observer)

    assert status == 1
    err = capsys.readouterr().err
    assert f"servo {shoulder}" in err and "angle" in err, err
    assert not out.exists()
    assert emulator.registers(shoulder)["torque_enable"] == 0


def test_an_arm_moving_during_the_read_is_refused(
    robot: Robot, make_arm, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    signs = [j.tick_sign for j in robot.joints]
    offsets = [j.tick_offset for j in robot.joints]
    positions = _true_positions(robot, offsets, signs)
    emulator = make_arm(positions)
    wrist = robot.joints[3].servo_id
    stop = threading.Event()

    def shaky_hand() -> None:  # the wrist drifts 3 ticks every 5 ms while it is read
        tick = positions[wrist]
        while not stop.wait(0.005):
            tick += 3
            emulator.move_to(wrist, tick)

    hand = threading.Thread(target=shaky_hand)

    def ask(question: Question) -> str | None:
        if question.kind is QuestionKind.READY:
            hand.start()
        return ""

    out = tmp_path / "calibrated.toml"
    try:
        status = main(_argv(emulator.path, out, "--yes"), ask=ask)
    finally:
        stop.set()
        hand.join()
    assert status == 1
    err = capsys.readouterr().err
    assert "wrist_pitch: moved" in err and "hold the arm still" in err, err
    assert not out.exists()


def test_sim_on_the_shipped_file_changes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "calibrated.toml"
    argv = ["--sim", "--out", str(out), "--latency-ms", str(TEST_LATENCY_MS), "--no-sign-check"]
    assert main(argv, ask=lambda question: None) == 0
    printed = capsys.readouterr().out
    assert "is already calibrated" in printed and "not saved" in printed
    assert not out.exists()


def test_lag_is_measured_on_the_emulator_and_written(tmp_path: Path, capsys) -> None:
    """``--lag`` on the emulated bus: the wrist roll's lag behind a moving
    goal, fitted with no lead, written as servo.response_lag_s (nothing else
    changes); the robot file's 20 ms is what it measures."""
    out = tmp_path / "lagged.toml"
    assert main(["--sim", "--lag", "--out", str(out), "--yes",
                 "--latency-ms", str(TEST_LATENCY_MS)]) == 0
    printed = capsys.readouterr().out
    assert "wrist_roll: present trails the goal by" in printed
    measured = load_robot(out).servo.response_lag_s
    assert 0.012 <= measured <= 0.025, measured
    shipped = Path(DEFAULT_ROBOT).read_text().splitlines()
    changed = [(a, b) for a, b in zip(shipped, out.read_text().splitlines(), strict=True)
               if a != b]
    assert len(changed) == 1 and changed[0][0].startswith("response_lag_s")


def test_gripper_is_measured_on_the_emulator_and_written(tmp_path: Path, capsys) -> None:
    """``--gripper --sim``: open and closed ticks reached, the load on a
    30 mm totem the emulator holds between the fingers, and min_grip_load =
    half of it added to a copy (nothing else changes); the measured load is
    what the load model derives."""
    out = tmp_path / "gripped.toml"
    assert main(["--sim", "--gripper", "--out", str(out), "--yes",
                 "--latency-ms", str(TEST_LATENCY_MS)]) == 0
    printed = capsys.readouterr().out
    assert "stops at 512 ticks open and 0 closed" in printed
    robot = load_robot(out)
    derived = load_robot(DEFAULT_ROBOT).gripper.grip_load_threshold(robot.servo.p_gain)
    assert robot.gripper.min_grip_load == pytest.approx(derived, abs=0.002)
    shipped = Path(DEFAULT_ROBOT).read_text().splitlines()
    added = [line for line in out.read_text().splitlines() if line not in shipped]
    assert len(added) == 1 and added[0].startswith("min_grip_load = ")
    again = rewrite_grip_text(out.read_text(), 0.1)  # a second run replaces the line
    assert again.count("min_grip_load = ") == 1 and "min_grip_load = 0.100" in again


def test_gripper_with_nothing_between_the_fingers_fails(make_arm, tmp_path: Path) -> None:
    """No totem where the person was asked to put one: no load, refused."""
    robot = load_robot(DEFAULT_ROBOT)
    arm = make_arm(home_positions(robot))
    bus = Bus(robot, arm.path, BusOptions(latency_timer_ms=TEST_LATENCY_MS))
    bus.open()
    try:
        with pytest.raises(CalibrationError, match="no load on the totem"):
            measure_gripper(bus, robot, lambda question: "", 0.030)
        with pytest.raises(CalibrationError, match="does not fit"):
            measure_gripper(bus, robot, lambda question: "", 0.060)
    finally:
        bus.close()


def test_rewrite_keeps_everything_but_the_values() -> None:
    text = (
        "# head\n[servo]\ntick_offset = 5   # not a joint: untouched\n"
        "[[joints]]\nname = 'a'\ntick_offset = 2048  # why\ntick_sign = 1\n"
        "[[joints]]\nname = 'b'\ntick_offset = 1_024\ntick_sign = -1\n[gripper]\n"
    )
    new = rewrite_robot_text(text, ["a", "b"], [2085, 990], [1, 1])
    assert new == text.replace("2048  # why", "2085  # why").replace("1_024", "990").replace(
        "tick_sign = -1", "tick_sign = 1"
    )
    with pytest.raises(CalibrationError, match="tick_sign"):
        rewrite_robot_text(text.replace("tick_sign = -1\n", ""), ["a", "b"], [1, 2], [1, 1])


# -- the lab PC's other day-one pieces: the udev rule and the systemd units -----

ROOT = Path(__file__).resolve().parents[2]
UDEV_RULE = ROOT / "deploy" / "udev" / "99-armplan-u2d2.rules"
UNITS = sorted((ROOT / "deploy" / "systemd").glob("*.service"))
_UDEV_TOKEN = re.compile(r'\s*([A-Z_]+(?:\{[^}]+\})?)\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*(,|$)')
_UDEV_MATCH = {"ACTION", "SUBSYSTEM", "KERNEL", "ATTRS", "ENV"}
_UDEV_ASSIGN = {"ATTR", "SYMLINK", "GROUP", "MODE", "ENV", "TAG"}


def _udev_rules(text: str) -> list[list[tuple[str, str, str]]]:
    """Each rule line as (key, operator, value) tokens; a line that is not
    wholly made of tokens fails."""
    rules = []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        tokens, position = [], 0
        while position < len(line):
            match = _UDEV_TOKEN.match(line, position)
            assert match, f"line {number}: cannot parse from column {position}: {line[position:]}"
            tokens.append(match.groups()[:3])
            position = match.end()
        for key, operator, _ in tokens:
            name = key.split("{")[0]
            allowed = _UDEV_MATCH if operator in ("==", "!=") else _UDEV_ASSIGN
            assert name in allowed, f"line {number}: {key}{operator} is not expected"
        rules.append(tokens)
    return rules


def test_udev_rule_sets_latency_and_stable_name_for_both_adapters() -> None:
    rules = _udev_rules(UDEV_RULE.read_text())
    products = set()
    for tokens in rules:
        values = {(k, op): v for k, op, v in tokens}
        assert values[("SUBSYSTEM", "==")] == "tty"
        assert values[("ATTRS{idVendor}", "==")] == "0403"
        assert values[("ATTR{device/latency_timer}", "=")] == "1"
        assert values[("SYMLINK", "+=")] == "armplan-bus"
        assert values[("TAG", "+=")] == "systemd"
        products.add(values[("ATTRS{idProduct}", "==")])
    assert products == {"6014", "6001"}  # U2D2, USB2Dynamixel


def _unit(path: Path) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(interpolation=None, strict=True)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string(path.read_text())
    return parser


@pytest.mark.parametrize("path", UNITS, ids=lambda p: p.name)
def test_systemd_unit_restarts_runs_as_its_user_and_uses_deploy_configs(path: Path) -> None:
    unit = _unit(path)
    service = unit["Service"]
    assert service["Restart"] == "on-failure"
    assert service["User"] == "armplan"
    assert "network-online.target" in unit["Unit"]["After"].split()
    argv = shlex.split(service["ExecStart"])
    assert Path(argv[0]).name == "armplan"
    config = argv[argv.index("--zenoh-config") + 1]
    assert (ROOT / "deploy" / "zenoh" / Path(config).name).is_file()
    # the command line is one the CLI accepts
    if argv[1] == "driver":
        from transport.driver_cli import _driver_parser

        args = _driver_parser().parse_args(argv[2:])
        assert args.port == "/dev/armplan-bus"
    else:
        from transport.cli import _parser

        assert _parser().parse_args(argv[1:]).command == "serve"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze here")
@pytest.mark.parametrize("path", UNITS, ids=lambda p: p.name)
def test_systemd_analyze_verify_is_clean(path: Path, tmp_path: Path) -> None:
    # verify wants ExecStart to exist: point it at this machine's armplan
    armplan = shutil.which("armplan") or shutil.which("true")
    assert armplan is not None
    copy = tmp_path / path.name
    copy.write_text(path.read_text().replace("/opt/armplan/venv/bin/armplan", armplan))
    result = subprocess.run(
        ["systemd-analyze", "verify", str(copy)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0 and not result.stderr.strip(), result.stderr
