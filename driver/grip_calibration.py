"""The gripper measured on the arm (``armplan calibrate --gripper``): where
its fingers stop open and closed, and the load a totem of known width gives.

With the gripper's torque on alone (at the robot file's torque limit):

1. goal ``open_tick``: the tick the fingers stop at, open;
2. goal ``closed_tick``, nothing between the fingers: the tick they stop at,
   closed (short of ``closed_tick``: the fingers meet first);
3. the person puts a totem of known width between the open fingers, and
   the gripper closes on it as the driver does (a goal ``squeeze_m`` inside
   the width): the tick it stops at (the gap the robot file's width figures
   read there, against the known width) and its Present Load;
4. open again, torque off.

The grasp check's least load, ``min_grip_load``, is then
:data:`~scenes.model.GRIP_LOAD_MARGIN` of the measured load: a copy of the
robot file gets it (only that line changes or is added).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from driver.bus import Bus, again, torque_limit_units
from driver.calibrate import (
    Ask,
    CalibrationError,
    CalibrationOptions,
    Question,
    QuestionKind,
    _settle,
    _torque,
)
from driver.control_table import MX28
from scenes.model import GRIP_LOAD_MARGIN, Robot

__all__ = ["GripperMeasurement", "measure_gripper", "rewrite_grip_text"]

AT_GOAL_TICKS = 2
"""Fingers that stop this close to a goal inside the totem found nothing."""


@dataclass(frozen=True)
class GripperMeasurement:
    """What the gripper did.

    Attributes:
        open_tick: Where the fingers stopped for ``open_tick`` [tick].
        closed_tick: Where they stopped for ``closed_tick``, empty [tick].
        totem_width_m: The known totem's width [m].
        on_totem_tick: Where they stopped on it [tick].
        on_totem_width_m: The gap the robot file's width figures read there [m].
        load: Present Load on it, a fraction of the maximum torque.
        min_grip_load: What the grasp check asks for from now on.
    """

    open_tick: int
    closed_tick: int
    totem_width_m: float
    on_totem_tick: int
    on_totem_width_m: float
    load: float
    min_grip_load: float


def _go(bus: Bus, servo_id: int, tick: int, options: CalibrationOptions) -> int:
    again(options.attempts, bus.write, servo_id, MX28.goal_position, tick)
    return _settle(bus, servo_id, options.settle_timeout_s, options.attempts)


def measure_gripper(bus: Bus, robot: Robot, ask: Ask, totem_width_m: float,
                    options: CalibrationOptions | None = None) -> GripperMeasurement:
    """Measure the gripper on an opened bus (see the module).

    Raises:
        CalibrationError: The fingers closed to their goal (no totem
            between them), or the totem does not fit between them.
    """
    options = options or CalibrationOptions()
    gripper, n = robot.gripper, options.attempts
    sid = gripper.servo_id
    if not gripper.closed_width_m < totem_width_m < gripper.open_width_m:
        raise CalibrationError("gripper", f"a {1e3 * totem_width_m:.1f} mm totem does not fit "
                               f"between the fingers ({1e3 * gripper.closed_width_m:.1f}-"
                               f"{1e3 * gripper.open_width_m:.1f} mm)")
    again(n, bus.write, sid, MX28.torque_limit, torque_limit_units(gripper.torque_limit))
    again(n, bus.write, sid, MX28.goal_position, again(n, bus.read, sid, MX28.present_position))
    _torque(bus, True, [sid], n)
    try:
        opened = _go(bus, sid, gripper.open_tick, options)
        closed = _go(bus, sid, gripper.closed_tick, options)
        _go(bus, sid, gripper.open_tick, options)
        ask(Question(QuestionKind.TOTEM, f"Put a {1e3 * totem_width_m:.1f} mm totem between the "
                     "open fingers and hold it there; press Enter when it is. "))
        goal = gripper.tick_for_width(totem_width_m - gripper.squeeze_m)
        on_totem = _go(bus, sid, goal, options)
        load = abs(again(n, bus.read_state).by_id(sid).load)
        _go(bus, sid, gripper.open_tick, options)
    finally:
        _torque(bus, False, [sid], n)
    if abs(on_totem - goal) <= AT_GOAL_TICKS or load <= 0.0:
        raise CalibrationError("gripper", f"no load on the totem: the fingers closed to their "
                               f"goal ({on_totem} ticks, load {load:.3f}); was it between them?")
    return GripperMeasurement(opened, closed, totem_width_m, on_totem,
                              gripper.width_at(on_totem), load, GRIP_LOAD_MARGIN * load)


_GRIPPER_SECTION = re.compile(r"^\s*\[gripper\]\s*(#.*)?$")
_ANY_SECTION = re.compile(r"^\s*\[")
_GRIP_LINE = re.compile(r"^(\s*min_grip_load\s*=\s*)([^#\n]*?)(\s*(#.*)?)$")
_KEY_LINE = re.compile(r"^\s*[A-Za-z_]+\s*=")


def rewrite_grip_text(text: str, min_grip_load: float) -> str:
    """The robot file with ``min_grip_load`` in ``[gripper]`` set (the line
    replaced, or added after the table's last key); every other byte kept.

    Raises:
        CalibrationError: The file has no ``[gripper]`` table.
    """
    lines = text.splitlines(keepends=True)
    inside, last_key = False, None
    for n, line in enumerate(lines):
        if _ANY_SECTION.match(line):
            if inside:
                break
            inside = bool(_GRIPPER_SECTION.match(line))
            continue
        if not inside:
            continue
        match = _GRIP_LINE.match(line.rstrip("\n"))
        if match:
            lines[n] = f"{match.group(1)}{min_grip_load:.3f}{match.group(3)}\n"
            return "".join(lines)
        if _KEY_LINE.match(line):
            last_key = n
    if last_key is None:
        raise CalibrationError("gripper", "the robot file has no [gripper] table")
    lines.insert(last_key + 1, f"min_grip_load = {min_grip_load:.3f}  # MEASURED: "
                 "armplan calibrate --gripper\n")
    return "".join(lines)
