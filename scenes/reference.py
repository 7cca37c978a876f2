"""The scene and robot file reference (docs/scene-files.md), made from the
loaders themselves: every key the loaders read while loading the lab scene,
with its type, range and default as the loader checks them, and what it
means. A key the loaders read that has no description here fails the
generation (and its test), so the reference cannot drift from the code.

``python -m scenes.reference [--out docs/scene-files.md]``
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from scenes import DEFAULT_SCENE
from scenes._toml import DERIVED, recording
from scenes.scene import load_scene

__all__ = ["DESCRIPTIONS", "reference"]

DESCRIPTIONS: dict[str, str] = {
    # the scene file
    "name": "The scene's (or the robot's) name; the robot's is the Zenoh key prefix "
            "`armplan/<name>`.",
    "robot": "The robot file, relative to the scene file.",
    "grid": "The table's cells.",
    "grid.rows": "Rows of cells (i = 1..rows, along x).",
    "grid.cols": "Columns of cells (j = 1..cols, along y).",
    "grid.pitch_m": "Cell size; cell (i, j) has its centre at ((i - ri) pitch, (j - rj) pitch) "
                    "in the base frame.",
    "grid.robot_cell": "The cell (ri, rj) the arm's base stands in: nothing is reached or put "
                       "down there.",
    "table": "The table top.",
    "table.z_m": "Height of the table top in the base frame (0: the base plate stands on it).",
    "table.half_size_m": "Half the side of the square table (the checker's table box; the "
                         "optimizer keeps every body above the table's plane everywhere).",
    "grasp": "How the tool meets a cell.",
    "grasp.depth_m": "How far below the default totem's top the tool point (the "
                     "fingertips) closes: the grasp height is the totem's height less it. "
                     "At least the gripper's `min_overlap_m` plus `max_raise_m`, at most "
                     "its `pad_length_m` less `clearance_m` (checked for every totem).",
    "grasp.height_m": "Optional, derived: the tool point's height in a grasp; when given it "
                      "must equal the totem's height less `depth_m`.",
    "grasp.approach_m": "The straight vertical approach and retreat start this far above "
                        "the grasp point.",
    "grasp.max_raise_m": "How far a grasp point may be raised where straight down at "
                         "the grasp height leaves the joint limits (yellow cells); the pads must "
                         "still cover `min_overlap_m` of a totem raised so.",
    "grasp.clearance_m": "The distance every checked pair keeps (the collision margin).",
    "grasp.straight_m": "How much of a descent's end (and a lift's start) stays straight "
                        "and vertical when the motion flows into it without stopping above.",
    "grasp.straight_tolerance_m": "How far the tool tip may stray from the vertical there "
                                  "(else the arm stops above, as without flowing).",
    "grasp.max_tilt_rad": "How far a grasp's approach axis may lean from straight down, in "
                          "the arm's vertical plane, where straight down cannot reach "
                          "(tilted cells; 0.436 rad is 25°); the fingers still close "
                          "horizontally.",
    "totem": "The default totem size (for `[[totems]]` without their own).",
    "totem.radius_m": "Totem radius (at most half a cell less a margin).",
    "totem.height_m": "Totem height.",
    "totems": "The totems standing on the table at start, one table each.",
    "totems[].cell": "Its cell [i, j] (on the grid, not the robot's, one totem per cell).",
    "totems[].id": "Its name in requests and replies: 1-32 letters, digits, `_` or `-`.",
    "totems[].radius_m": "Its radius.",
    "totems[].height_m": "Its height.",
    "allowed_contacts": "Pairs the checker skips while the fingers close on (or leave) the "
                        "totem they grasp.",
    "allowed_contacts[].link": "A collision capsule of the robot file.",
    "allowed_contacts[].object": "`grasped_totem`: the totem being grasped.",
    # the robot file
    "base_z_m": "Base plate to joint 1, along world z.",
    "tool_z_m": "Joint 5's frame to the tool tip, along its z (`--tool M` overrides it).",
    "home_rad": "The home configuration (the start of every plan by default).",
    "servo": "The servo model and the bus (all servos alike).",
    "servo.model_number": "Model Number register the setup expects (MX-28: 29).",
    "servo.protocol": "Dynamixel protocol version (1.0).",
    "servo.baud_rate": "Bus speed [bit/s].",
    "servo.ticks_per_rev": "Encoder ticks per revolution.",
    "servo.stall_torque_nm": "Stall torque at the supply voltage [N m] (datasheet).",
    "servo.no_load_speed_rad_s": "No-load speed at the supply voltage (datasheet).",
    "servo.response_lag_s": "How far a servo trails a moving goal; the driver leads every goal "
                            "by it (`armplan calibrate --lag` measures it).",
    "joints": "The joints from the base out, one table each, in modified (Craig) DH.",
    "joints[].name": "The joint's name (in trajectories and replies).",
    "joints[].a_m": "DH a_{i-1}.",
    "joints[].alpha_rad": "DH alpha_{i-1}.",
    "joints[].d_m": "DH d_i.",
    "joints[].lower_rad": "Lower joint limit.",
    "joints[].upper_rad": "Upper joint limit.",
    "joints[].velocity_rad_s": "Velocity limit (`python -m planner.limits` checks it against "
                               "the datasheet).",
    "joints[].acceleration_rad_s2": "Acceleration limit.",
    "joints[].jerk_rad_s3": "Jerk limit.",
    "joints[].servo_id": "The servo's bus ID.",
    "joints[].tick_offset": "Tick at q = 0 (`armplan calibrate` measures it).",
    "joints[].tick_sign": "+1 or -1: tick = offset + sign q ticks_per_rev / (2 pi).",
    "joints[].tick_min": "Lowest tick the servo may be sent (its CW angle limit).",
    "joints[].tick_max": "Highest tick (its CCW angle limit).",
    "joints[].mass_kg": "Mass carried by the joint (servo, bracket).",
    "joints[].com_m": "Its centre of mass in the joint's frame.",
    "gripper": "The gripper servo.",
    "servo.min_voltage_v": "Lowest Limit Voltage written at setup (a dip below: the "
                           "input-voltage alarm, `bus_lost`).",
    "servo.max_voltage_v": "Highest Limit Voltage written at setup.",
    "servo.derating": "Fraction of the stall torque and no-load speed a joint limit may use "
                      "(python -m planner.limits; a test holds the limits to it).",
    "servo.p_gain": "P Gain written to the joint servos at setup; the gravity "
                    "compensation's stiffness follows from it.",
    "gripper.servo_id": "Its bus ID.",
    "gripper.open_tick": "Goal tick when open.",
    "gripper.closed_tick": "Goal tick when closed on nothing.",
    "gripper.actuation_time_s": "The arm holds still this long while the gripper opens or "
                                "closes.",
    "gripper.finger_links": "The collision capsules of the open fingers: each ends at the "
                            "tool point (the fingertips), covers the pad's length and its "
                            "section (checked).",
    "gripper.pad_length_m": "The finger pads' length, from the fingertips up to the "
                            "gripper body.",
    "gripper.pad_width_m": "A pad's width, across the closing direction.",
    "gripper.pad_thickness_m": "A finger's thickness, along the closing direction.",
    "gripper.min_overlap_m": "The pads hold a totem only over at least this much of its side.",
    "gripper.open_width_m": "Gap between the fingers at `open_tick`.",
    "gripper.closed_width_m": "Gap at `closed_tick` (linear in between).",
    "gripper.torque_limit": "The gripper's Torque Limit (register 34), a fraction of its "
                            "maximum torque, written at setup.",
    "gripper.squeeze_m": "A close on a totem aims this far inside its width (the grip).",
    "gripper.grip_tolerance_m": "Holding: the fingers stopped within this of the totem's width.",
    "gripper.min_grip_load": "Holding: Present Load at least this (fraction of the maximum); "
                             "measured by `armplan calibrate --gripper`. Derived when left "
                             "out: half the load a squeeze_m press gives at servo.p_gain.",
    "collision": "The arm's collision capsules, one table each.",
    "collision[].name": "Its name (in contacts and clearances).",
    "collision[].frame": "The chain frame that carries it (0: the base plate, k: joint k).",
    "collision[].from_m": "One end of its axis in that frame.",
    "collision[].to_m": "The other end.",
    "collision[].radius_m": "Its radius.",
}

_DEFAULTS = {"totems[].id": "`t<k>` (by position)", "totems[].radius_m": "`totem.radius_m`",
             "totems[].height_m": "`totem.height_m`"}
"""Defaults that depend on other keys (the loader's literal is the lab's)."""

_UNITS = (("_rad_s3", "rad/s³"), ("_rad_s2", "rad/s²"), ("_rad_s", "rad/s"), ("_rad", "rad"),
          ("_nm", "N m"), ("_kg", "kg"), ("_m", "m"), ("_s", "s"))


def _unit(key: str) -> str:
    leaf = key.rsplit(".", 1)[-1]
    return next((unit for suffix, unit in _UNITS if leaf.endswith(suffix)), "")


def _range(info: dict[str, Any]) -> str:
    lo, hi = info.get("lo"), info.get("hi")
    if info.get("positive"):
        return f"> 0{f', ≤ {hi:g}' if hi is not None else ''}"
    if lo is not None and hi is not None:
        return f"{lo:g} .. {hi:g}"
    if lo is not None:
        return f"≥ {lo:g}"
    return "" if hi is None else f"≤ {hi:g}"


def reference(scene_file: str | Path = DEFAULT_SCENE) -> str:
    """The reference as markdown.

    Raises:
        KeyError: A key the loaders read has no description.
    """
    with recording() as keys:
        load_scene(scene_file)
    missing = sorted({key for _, key in keys} - set(DESCRIPTIONS))
    if missing:
        raise KeyError(f"keys the loaders read with no description in scenes/reference.py: "
                       f"{missing}")
    lines = ["# Scene and robot files", "",
             "Generated by `python -m scenes.reference` from the loaders (`scenes/scene.py`, "
             "`scenes/model.py`): every key they read, as they check it. Do not edit by hand. "
             "SI units throughout (the key's suffix says which); an unknown key is an error, "
             "so a typo never passes silently. Example: `scenes/lab.toml` and "
             "`scenes/mx28_arm.toml`; a table with several totems: `tests/data/busy_table.toml`.",
             ""]
    scene_name = Path(scene_file).name
    for title, file in (("The scene file", scene_name), ("The robot file", None)):
        rows = [(key, info) for (name, key), info in keys.items()
                if (name == scene_name) == (file is not None)]
        lines += [f"## {title}" + (f" (`{file}`)" if file else ""), "",
                  "| key | type | unit | range | default | meaning |",
                  "|---|---|---|---|---|---|"]
        for key, info in sorted(rows, key=lambda item: item[0]):
            default = _DEFAULTS.get(key)
            if default is None:
                value = info.get("default")
                default = "required" if value is None else (value if value in ("none", DERIVED)
                                                            else f"`{value}`")
            lines.append(f"| `{key}` | {info['kind']} | {_unit(key)} | {_range(info)} | "
                         f"{default} | {DESCRIPTIONS[key]} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=None, help="write here (default: stdout)")
    args = parser.parse_args(argv)
    text = reference()
    if args.out:
        Path(args.out).write_text(text)
    else:
        print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
