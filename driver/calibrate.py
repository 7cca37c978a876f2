"""The servos' zero offsets and signs, measured on the arm (``armplan calibrate``;
its command line is :mod:`transport.calibrate_cli`).

With every torque off, the user holds the arm in the reference pose; the
present ticks of every joint servo then give its zero offset,
``tick_offset = present - tick_sign * q_ref * ticks_per_rev / (2 pi)``.
The signs are checked one joint at a time: torque on for that joint alone,
a small goal change, the ticks read back (the servo followed), and the user
says whether the joint moved the stated way; a "no" flips that tick_sign
(and its offset is computed again with it). The result is a copy of the
robot file in which only the ``tick_offset`` / ``tick_sign`` values change
(comments and layout kept), shown as a unified diff and saved only on
``--yes`` or an interactive "y".

The reference pose is the robot file's home pose, not q = 0: at q = 0 the
arm is stretched horizontally with the gripper pointing down and its
fingertips at z = -0.001 m, i.e. in the table; home is clear of the table
and inside every servo's tick range.

"""

from __future__ import annotations

import enum
import logging
import math
import re
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from driver.bus import Bus, again, speed_units
from driver.control_table import MX28
from driver.exceptions import ModelMismatch
from scenes.exceptions import ArmplanError
from scenes.kinematics import fk, frames
from scenes.model import Robot, load_robot

__all__ = [
    "Ask",
    "CalibrationError",
    "CalibrationOptions",
    "CalibrationResult",
    "Question",
    "QuestionKind",
    "calibrate",
    "describe_pose",
    "offsets_from_ticks",
    "rewrite_robot_text",
    "validate_robot_text",
]

log = logging.getLogger(__name__)



class CalibrationError(ArmplanError):
    """The calibration cannot give a trustworthy result.

    Attributes:
        joint: The joint concerned (None for the whole arm).
        reason: What went wrong.
    """

    code = "calibration_failed"

    def __init__(self, joint: str | None, reason: str) -> None:
        self.joint, self.reason = joint, reason
        super().__init__(f"{joint}: {reason}" if joint else reason)

    def detail(self) -> dict[str, Any]:
        return {"joint": self.joint, "reason": self.reason}


class QuestionKind(enum.StrEnum):
    HOLD = "hold"
    """Torque goes off next: is someone holding the arm? (any answer goes on)."""
    READY = "ready"
    """The arm is in the reference pose (any answer, even none, goes on)."""
    SIGN = "sign"
    """Did the joint move the stated way? ("y" / "n"; none: not checked)."""
    SAVE = "save"
    """Save the new file? (only "y" saves)."""
    TOTEM = "totem"
    """A totem of the stated width is between the open fingers (any answer
    goes on; with ``--sim`` the emulator puts it there)."""


@dataclass(frozen=True)
class Question:
    """What :func:`calibrate` asks the person at the arm.

    Attributes:
        kind: What is asked.
        text: The question as printed.
        joint: Joint index for a sign question.
    """

    kind: QuestionKind
    text: str
    joint: int | None = None


Ask = Callable[[Question], str | None]
"""Answers a question; None when no one can answer (no stdin)."""


@dataclass(frozen=True)
class CalibrationOptions:
    """Settings of a calibration.

    Attributes:
        reads: Bulk reads averaged at the reference pose.
        read_interval_s: Time between them [s].
        max_spread_ticks: A joint whose reads spread wider moved: refused.
        check_signs: Move each joint a little and ask.
        check_step_rad: Size of that move [rad].
        check_speed_rad_s: Moving speed cap during the move [rad/s].
        follow_tolerance_ticks: The move read back must be within this of
            the goal change, in the same direction.
        settle_timeout_s: Time allowed for a move [s].
        attempts: Tries of each transaction before a missing reply fails.
    """

    reads: int = 5
    read_interval_s: float = 0.02
    max_spread_ticks: int = 4
    check_signs: bool = True
    check_step_rad: float = 0.1
    check_speed_rad_s: float = 0.5
    follow_tolerance_ticks: int = 8
    settle_timeout_s: float = 3.0
    attempts: int = 5


@dataclass(frozen=True)
class SignCheck:
    """One joint's sign check.

    Attributes:
        joint: Joint name.
        step_rad: The move asked for, in the file's sign [rad].
        commanded_ticks: Goal change sent [tick].
        moved_ticks: Position change read back [tick].
        answer: The user's answer ("y", "n") or None (not asked/answered).
    """

    joint: str
    step_rad: float
    commanded_ticks: int
    moved_ticks: int
    answer: str | None

    @property
    def flipped(self) -> bool:
        return self.answer == "n"


@dataclass(frozen=True)
class CalibrationResult:
    """What was measured and what it gives.

    Attributes:
        q_ref: The reference pose, shape (dof,) [rad].
        ticks: Present ticks at the reference pose, one per joint [tick].
        spread_ticks: Max - min of the reads, one per joint [tick].
        old_offsets, new_offsets: tick_offset per joint.
        old_signs, new_signs: tick_sign per joint.
        sign_checks: One per checked joint.
    """

    q_ref: np.ndarray
    ticks: tuple[int, ...]
    spread_ticks: tuple[int, ...]
    old_offsets: tuple[int, ...]
    new_offsets: tuple[int, ...]
    old_signs: tuple[int, ...]
    new_signs: tuple[int, ...]
    sign_checks: tuple[SignCheck, ...]


def _torque(bus: Bus, enabled: bool, servo_ids: Sequence[int], attempts: int) -> None:
    for servo_id in servo_ids:
        again(attempts, bus.write, servo_id, MX28.torque_enable, int(enabled))


def offsets_from_ticks(
    robot: Robot, ticks: Sequence[float], q_ref: np.ndarray, signs: Sequence[int]
) -> tuple[int, ...]:
    """``tick_offset = tick - sign * q_ref / rad_per_tick``, rounded, per joint."""
    return tuple(
        round(float(t) - s * float(q) / robot.rad_per_tick)
        for t, q, s in zip(ticks, q_ref, signs, strict=True)
    )


def describe_pose(robot: Robot, q_ref: np.ndarray) -> list[str]:
    """The reference pose joint by joint, with what can be checked on the arm
    (from the kinematics): the heading of the arm for the first joint, the
    elevation above the table of the link each middle joint carries, the
    direction of the tool's x axis for the last."""
    transforms = frames(robot, q_ref)
    origins = transforms[:, :3, 3]
    lines = []
    for k, joint in enumerate(robot.joints):
        degrees = math.degrees(q_ref[k])
        line = f"  {joint.name:<12} q{k + 1} = {q_ref[k]:+.4f} rad ({degrees:+6.1f} deg): "
        start = origins[k + 1]
        rest = [p for p in origins[k + 2 :] if np.linalg.norm(p - start) > 1e-6]
        direction = rest[0] - start if rest else transforms[-1, :3, 2]
        horizontal = math.hypot(direction[0], direction[1])
        if k == 0:
            heading = math.degrees(math.atan2(direction[1], direction[0]))
            line += f"the arm heads {heading:+.1f} deg from the table's +x axis"
        elif k < robot.dof - 1:
            elevation = math.degrees(math.atan2(direction[2], horizontal))
            line += f"the link it carries is {elevation:+.1f} deg above the table plane"
        else:
            x_axis = transforms[-1, :3, 0]
            line += (
                "the tool's x axis points along ({:+.2f}, {:+.2f}, {:+.2f}) in table axes".format(
                    *x_axis
                )
            )
        lines.append(line)
    return lines


def _motion_words(robot: Robot, q_ref: np.ndarray, k: int, step_rad: float) -> str:
    """How joint k's positive move looks: where the tool tip goes, or, for a
    joint on the tool axis, which way the gripper turns."""
    dq = np.zeros(robot.dof)
    dq[k] = step_rad
    moved = (fk(robot, q_ref + dq)[:3, 3] - fk(robot, q_ref)[:3, 3]) * 1000.0
    if np.linalg.norm(moved) > 1.0:
        axes = ", ".join(
            f"{'+' if v > 0 else '-'}{name} {abs(v):.0f} mm"
            for name, v in zip("xyz", moved, strict=True)
            if abs(v) >= 1.0
        )
        return f"the tool tip moves {axes}"
    turn = "counter-clockwise" if step_rad > 0 else "clockwise"
    return f"the gripper turns {turn} about its own axis, seen from the fingertips"


def _read_ticks(
    bus: Bus, robot: Robot, options: CalibrationOptions
) -> tuple[np.ndarray, np.ndarray]:
    """Median and spread of the joints' present ticks over a few bulk reads."""
    samples = []
    for n in range(max(1, options.reads)):
        if n:
            time.sleep(options.read_interval_s)
        readout = again(options.attempts, bus.read_state)
        samples.append([readout.by_id(j.servo_id).position_tick for j in robot.joints])
    array = np.array(samples)
    return np.median(array, axis=0), array.max(axis=0) - array.min(axis=0)


def _settle(bus: Bus, servo_id: int, timeout_s: float, attempts: int) -> int:
    """Present position once the servo stops moving (or at the timeout)."""
    deadline = time.monotonic() + timeout_s
    last = None
    while True:
        tick = again(attempts, bus.read, servo_id, MX28.present_position)
        moving = again(attempts, bus.read, servo_id, MX28.moving)
        if (not moving and tick == last) or time.monotonic() > deadline:
            return tick
        last = tick
        time.sleep(0.02)


def _check_sign(
    bus: Bus, robot: Robot, q_ref: np.ndarray, k: int, ask: Ask, options: CalibrationOptions
) -> SignCheck:
    """Torque on joint k alone, a small goal change, read back, ask, go back."""
    joint = robot.joints[k]
    sid = joint.servo_id
    n = options.attempts
    start = again(n, bus.read, sid, MX28.present_position)
    step_ticks = round(options.check_step_rad / robot.rad_per_tick)
    # the file's sign says +q is +sign ticks; go the other way near the range's end
    step_rad = options.check_step_rad
    if not joint.tick_min <= start + joint.tick_sign * step_ticks <= joint.tick_max:
        step_rad = -step_rad
    commanded = round(joint.tick_sign * step_rad / robot.rad_per_tick)
    goal = start + commanded
    if not joint.tick_min <= goal <= joint.tick_max:
        raise CalibrationError(
            joint.name, f"at {start} ticks, no room for a check move within its tick range"
        )
    again(n, bus.write, sid, MX28.moving_speed, speed_units(options.check_speed_rad_s))
    again(n, bus.write, sid, MX28.goal_position, start)
    _torque(bus, True, [sid], n)
    try:
        # a loaded joint settles short of its goal (it sags under its link's
        # weight): the check move is measured from where it holds
        held = _settle(bus, sid, options.settle_timeout_s, n)
        again(n, bus.write, sid, MX28.goal_position, goal)
        moved = _settle(bus, sid, options.settle_timeout_s, n) - held
        if moved * commanded <= 0 or abs(moved - commanded) > options.follow_tolerance_ticks:
            raise CalibrationError(
                joint.name,
                f"servo {sid} did not follow a goal change of {commanded:+d} ticks "
                f"(moved {moved:+d}): blocked, or not in joint mode",
            )
        words = _motion_words(robot, q_ref, k, step_rad)
        text = (
            f"{joint.name} moved {math.degrees(step_rad):+.1f} deg: {words}. "
            "Did it move that way? [y/n] "
        )
        answer = ask(Question(QuestionKind.SIGN, text, k))
        answer = None if answer is None else answer.strip().lower()[:1] or None
        if answer not in (None, "y", "n"):
            answer = None
        again(n, bus.write, sid, MX28.goal_position, start)
        _settle(bus, sid, options.settle_timeout_s, n)
    finally:
        _torque(bus, False, [sid], n)
    return SignCheck(joint.name, step_rad, commanded, moved, answer)


def calibrate(
    bus: Bus, robot: Robot, ask: Ask, options: CalibrationOptions | None = None
) -> CalibrationResult:
    """Measure the offsets (and check the signs) on an opened bus.

    Every servo is pinged and its model checked; once the user holds the
    arm every torque is turned off, and the arm is read once the user says
    it is in the reference pose.

    Raises:
        CalibrationError: The arm moved during the reads, a servo did not
            follow its check move, or an offset is out of range.
        CommError, ServoError, ModelMismatch, PortUnavailable: the bus.
    """
    options = options or CalibrationOptions()
    expected = robot.servo.model_number
    for spec in bus.servos:
        model = again(options.attempts, bus.ping, spec.servo_id)
        if model != expected:
            raise ModelMismatch(spec.servo_id, model, expected)
    # with torque off a powered arm sags at once: warn before, not after
    ask(
        Question(
            QuestionKind.HOLD,
            f"{len(bus.servos)} servos answer. Torque goes off on all of them next: "
            "support the arm, then press Enter. ",
        )
    )
    _torque(bus, False, [spec.servo_id for spec in bus.servos], options.attempts)
    q_ref = robot.q_home
    text = "\n".join(
        [
            "Torque is off on every servo. Hold the arm in the home pose:",
            *describe_pose(robot, q_ref),
            "Press Enter when it is there (keep holding it). ",
        ]
    )
    ask(Question(QuestionKind.READY, text))
    ticks, spread = _read_ticks(bus, robot, options)
    for joint, s in zip(robot.joints, spread, strict=True):
        if s > options.max_spread_ticks:
            raise CalibrationError(
                joint.name, f"moved {int(s)} ticks while being read: hold the arm still"
            )
    old_signs = tuple(j.tick_sign for j in robot.joints)
    checks: list[SignCheck] = []
    if options.check_signs:
        checks = [_check_sign(bus, robot, q_ref, k, ask, options) for k in range(robot.dof)]
    new_signs = tuple(-s if checks and checks[k].flipped else s for k, s in enumerate(old_signs))
    new_offsets = offsets_from_ticks(robot, ticks, q_ref, new_signs)
    for joint, offset in zip(robot.joints, new_offsets, strict=True):
        if not 0 <= offset <= 65535:
            raise CalibrationError(joint.name, f"offset {offset} outside 0..65535")
    return CalibrationResult(
        q_ref=q_ref,
        ticks=tuple(round(float(t)) for t in ticks),
        spread_ticks=tuple(int(s) for s in spread),
        old_offsets=tuple(j.tick_offset for j in robot.joints),
        new_offsets=new_offsets,
        old_signs=old_signs,
        new_signs=new_signs,
        sign_checks=tuple(checks),
    )


_SECTION = re.compile(r"^\s*\[\[?([A-Za-z0-9_.]+)\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^(\s*)(tick_offset|tick_sign)(\s*=\s*)([-+]?[0-9_]+)(.*)$")


def rewrite_robot_text(
    text: str, names: Sequence[str], offsets: Sequence[int], signs: Sequence[int]
) -> str:
    """The robot file with new ``tick_offset`` and ``tick_sign`` values.

    Only those values change; every other byte (comments, spacing, order) is
    kept. The k-th ``[[joints]]`` table gets the k-th values.

    Raises:
        CalibrationError: The file does not have one ``tick_offset`` and one
            ``tick_sign`` in each of ``len(names)`` joint tables.
    """
    lines = text.splitlines(keepends=True)
    joint = -1
    in_joints = False
    seen: dict[tuple[int, str], int] = {}
    for n, line in enumerate(lines):
        section = _SECTION.match(line)
        if section:
            in_joints = line.lstrip().startswith("[[") and section.group(1) == "joints"
            joint += in_joints
            continue
        match = _KEY.match(line)
        if not (in_joints and match):
            continue
        if joint >= len(names):
            raise CalibrationError(None, f"more than {len(names)} [[joints]] tables")
        key = match.group(2)
        value = offsets[joint] if key == "tick_offset" else signs[joint]
        seen[(joint, key)] = seen.get((joint, key), 0) + 1
        lines[n] = f"{match.group(1)}{key}{match.group(3)}{value}{match.group(5)}"
        if not lines[n].endswith("\n") and line.endswith("\n"):
            lines[n] += "\n"
    for k, name in enumerate(names):
        for key in ("tick_offset", "tick_sign"):
            if seen.get((k, key)) != 1:
                raise CalibrationError(name, f"expected one {key} in [[joints]] table {k + 1}")
    return "".join(lines)






def validate_robot_text(text: str, out: Path) -> None:
    """Load a rewritten robot file as the driver will (joint ranges still overlap...).

    Raises:
        ConfigError: The text is not a valid robot file (named as ``out``).
    """
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / out.name
        path.write_text(text)
        load_robot(path)

