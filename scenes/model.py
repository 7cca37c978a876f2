"""The robot as data: DH table, limits, servo calibration, collision capsules.

Loaded once from a robot TOML file into frozen, validated dataclasses. All
values are SI (m, rad, s, kg); servo ticks appear only in the calibration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from scenes._toml import Table, load_toml
from scenes.exceptions import InvalidInput

__all__ = [
    "CollisionCapsule",
    "Gripper",
    "Joint",
    "Robot",
    "ServoBus",
    "load_robot",
    "validate_configuration",
]


@dataclass(frozen=True)
class Joint:
    """One revolute joint: its modified-DH row, limits and servo calibration.

    The DH row is (a_{i-1}, alpha_{i-1}, d_i, theta_i = q_i). Ticks follow
    ``tick = tick_offset + tick_sign * q * ticks_per_rev / (2 pi)``.
    """

    name: str
    a_m: float
    alpha_rad: float
    d_m: float
    lower_rad: float
    upper_rad: float
    velocity_rad_s: float
    acceleration_rad_s2: float
    jerk_rad_s3: float
    servo_id: int
    tick_offset: int
    tick_sign: int
    tick_min: int
    tick_max: int
    mass_kg: float
    com_m: tuple[float, float, float]


@dataclass(frozen=True)
class ServoBus:
    """Facts of the servo model and the bus."""

    model_number: int
    protocol: float
    baud_rate: int
    ticks_per_rev: int
    stall_torque_nm: float
    no_load_speed_rad_s: float
    response_lag_s: float = 0.0
    """How far a servo's position trails a moving goal [s]: the driver sends
    each goal this far ahead along the motion, so the horn is where the
    plan is (0: no lead)."""
    min_voltage_v: float = 10.0
    """Lowest Limit Voltage written at setup [V]: below it a servo raises
    its input-voltage alarm (a power dip: ``bus_lost``)."""
    max_voltage_v: float = 14.8
    """Highest Limit Voltage written at setup [V]."""
    derating: float = 0.6
    """Fraction of the datasheet's stall torque and no-load speed a joint
    limit may use (``python -m planner.limits`` turns it into bounds; a test
    keeps every limit under them)."""
    p_gain: int = 32
    """P Gain (register 28) the driver writes to the joint servos at setup;
    the position error that holds a load follows from it
    (:func:`hold_error_ticks`)."""

    def hold_error_ticks(self, torque_nm: Any) -> Any:
        """How far short of its goal a servo settles while holding
        ``torque_nm`` [tick] (:func:`hold_error_ticks` at this P Gain)."""
        return hold_error_ticks(torque_nm / self.stall_torque_nm, self.p_gain)


def hold_error_ticks(torque_fraction: Any, p_gain: float) -> Any:
    """The position error [tick] at which an MX-28's proportional term gives
    ``torque_fraction`` of its stall torque: the e-manual's KP = P Gain / 8,
    full torque at 1024 ticks / KP (256 at the factory's P Gain 32). A model:
    the emulator's servos follow it, and the driver's gravity compensation
    assumes it; measure it on the arm as docs/driver.md says."""
    return torque_fraction * 1024.0 * 8.0 / p_gain


def torque_fraction(error_ticks: Any, p_gain: float) -> Any:
    """The fraction of its stall torque an MX-28's proportional term gives
    at ``error_ticks`` of position error: the inverse of
    :func:`hold_error_ticks`."""
    return error_ticks * p_gain / (8.0 * 1024.0)


@dataclass(frozen=True)
class Gripper:
    """The gripper servo: its id, open and closed ticks, actuation time,
    and the collision capsules of its fingers (drawn open: the widest they
    get, so a closed gripper is inside its model)."""

    servo_id: int
    open_tick: int
    closed_tick: int
    actuation_time_s: float
    finger_links: tuple[str, ...] = ()
    open_width_m: float = 0.044
    """Gap between the fingers at ``open_tick`` [m]."""
    closed_width_m: float = 0.0
    """Gap between the fingers at ``closed_tick`` [m] (linear in between)."""
    torque_limit: float = 0.3
    """The gripper servo's Torque Limit (register 34), a fraction of its
    maximum torque, written at setup."""
    squeeze_m: float = 0.003
    """A close goal lies this far inside the object's width: the servo
    presses with its proportional torque, below the limit."""
    grip_tolerance_m: float = 0.004
    """A grasp holds when the fingers stop within this of the object's width."""
    min_grip_load: float | None = None
    """Present Load (fraction of the maximum) that says the fingers press,
    as measured (``armplan calibrate --gripper``); None: derived from the
    load model (:meth:`grip_load_threshold`)."""
    pad_length_m: float = 0.029
    """The finger pads' length, from the fingertips (the tool point) up to
    the gripper body [m]: how deep the fingers may reach down a totem."""
    pad_width_m: float = 0.008
    """A pad's width, across the closing direction [m]."""
    pad_thickness_m: float = 0.008
    """A finger's thickness, along the closing direction [m]."""
    min_overlap_m: float = 0.010
    """The pads hold a totem only over at least this much of its side [m]."""

    def tick_at(self, width_m: float) -> float:
        """The gripper tick (continuous) where the fingers' gap is ``width_m``
        [m]; the inverse of :meth:`width_at`."""
        fraction = (width_m - self.closed_width_m) / (self.open_width_m - self.closed_width_m)
        return self.closed_tick + fraction * (self.open_tick - self.closed_tick)

    def tick_for_width(self, width_m: float) -> int:
        """The gripper tick to command for a gap [m], within open and closed."""
        low, high = sorted((self.closed_tick, self.open_tick))
        return round(min(high, max(low, self.tick_at(width_m))))

    def width_at(self, tick: float) -> float:
        """The gap between the fingers at a gripper tick [m]."""
        fraction = (tick - self.closed_tick) / (self.open_tick - self.closed_tick)
        return self.closed_width_m + fraction * (self.open_width_m - self.closed_width_m)

    def press_load(self, p_gain: int) -> float:
        """The Present Load (fraction of the maximum) a close on a totem
        gives: the proportional term over ``squeeze_m`` of error at
        ``p_gain`` (:func:`torque_fraction`, which the emulator follows),
        capped by the torque limit."""
        ticks = abs(self.tick_at(self.squeeze_m) - self.tick_at(0.0))
        return min(self.torque_limit, torque_fraction(ticks, p_gain))

    def grip_load_threshold(self, p_gain: int) -> float:
        """The least Present Load that says the fingers press on something:
        the measured ``min_grip_load``, else :data:`GRIP_LOAD_MARGIN` of
        :meth:`press_load`."""
        if self.min_grip_load is not None:
            return self.min_grip_load
        return GRIP_LOAD_MARGIN * self.press_load(p_gain)


GRIP_LOAD_MARGIN = 0.5
"""The grasp check asks for this fraction of the load a close should give:
a totem a little wider or softer than its figure still reads as held, a
gripper that closed on air (load from friction alone) does not."""


@dataclass(frozen=True)
class CollisionCapsule:
    """A capsule between two points of a joint frame (0 = the base plate)."""

    name: str
    frame: int
    from_m: tuple[float, float, float]
    to_m: tuple[float, float, float]
    radius_m: float


@dataclass(frozen=True)
class Robot:
    """A serial arm described by modified DH, with its servos and geometry."""

    name: str
    base_z_m: float
    tool_z_m: float
    joints: tuple[Joint, ...]
    home_rad: tuple[float, ...]
    servo: ServoBus
    gripper: Gripper
    collision: tuple[CollisionCapsule, ...]
    source: str = "<memory>"

    @property
    def dof(self) -> int:
        return len(self.joints)

    @property
    def joint_names(self) -> list[str]:
        return [joint.name for joint in self.joints]

    @property
    def rad_per_tick(self) -> float:
        return 2.0 * math.pi / self.servo.ticks_per_rev

    @property
    def q_home(self) -> np.ndarray:
        """Home configuration, shape (dof,) [rad]."""
        return np.array(self.home_rad)

    @property
    def lower(self) -> np.ndarray:
        """Effective lower limits, shape (dof,) [rad]: joint ∩ tick limits."""
        return np.array([_effective_limits(j, self.rad_per_tick)[0] for j in self.joints])

    @property
    def upper(self) -> np.ndarray:
        """Effective upper limits, shape (dof,) [rad]: joint ∩ tick limits."""
        return np.array([_effective_limits(j, self.rad_per_tick)[1] for j in self.joints])

    @property
    def velocity(self) -> np.ndarray:
        return np.array([j.velocity_rad_s for j in self.joints])

    @property
    def acceleration(self) -> np.ndarray:
        return np.array([j.acceleration_rad_s2 for j in self.joints])

    @property
    def jerk(self) -> np.ndarray:
        return np.array([j.jerk_rad_s3 for j in self.joints])

    def with_tool(self, tool_z_m: float) -> Robot:
        """A copy with another tool length (the report's 0.099 m, say).

        Raises:
            InvalidInput: Not a length in (0, 0.5] m.
        """
        if not (math.isfinite(tool_z_m) and 0.0 < tool_z_m <= 0.5):
            raise InvalidInput("tool", f"must be a length in (0, 0.5] m, got {tool_z_m}")
        return Robot(**{**self.__dict__, "tool_z_m": float(tool_z_m)})

    def to_ticks(self, q_rad: np.ndarray) -> np.ndarray:
        """Joint angles, shape (..., dof) [rad], to servo ticks (rounded)."""
        offset = np.array([j.tick_offset for j in self.joints])
        sign = np.array([j.tick_sign for j in self.joints])
        return np.rint(offset + sign * np.asarray(q_rad) / self.rad_per_tick).astype(int)

    def from_ticks(self, ticks: np.ndarray) -> np.ndarray:
        """Servo ticks, shape (..., dof), to joint angles [rad]."""
        offset = np.array([j.tick_offset for j in self.joints])
        sign = np.array([j.tick_sign for j in self.joints])
        return (np.asarray(ticks, dtype=float) - offset) * sign * self.rad_per_tick


def _effective_limits(joint: Joint, rad_per_tick: float) -> tuple[float, float]:
    ends = [
        (joint.tick_min - joint.tick_offset) * joint.tick_sign * rad_per_tick,
        (joint.tick_max - joint.tick_offset) * joint.tick_sign * rad_per_tick,
    ]
    return max(joint.lower_rad, min(ends)), min(joint.upper_rad, max(ends))


def validate_configuration(robot: Robot, q: object, name: str = "q") -> np.ndarray:
    """Check a joint vector's shape and finiteness (not its limits).

    Returns:
        The configuration as a float array, shape (dof,) [rad].

    Raises:
        InvalidInput: Wrong length, not numbers, NaN or inf.
    """
    try:
        array = np.asarray(q, dtype=float)
    except (TypeError, ValueError, OverflowError):  # JSON integers have no bound
        raise InvalidInput(name, f"must be {robot.dof} numbers") from None
    if array.shape != (robot.dof,):
        raise InvalidInput(name, f"must be {robot.dof} numbers, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidInput(name, f"must be finite, got {array.tolist()}")
    return array


def load_robot(path: str | Path) -> Robot:
    """Load and validate a robot file.

    Raises:
        ConfigError: Naming the file, the key and the reason.
    """
    path = Path(path)
    root = load_toml(path)
    joints = tuple(_read_joint(t) for t in root.tables("joints"))
    if not joints:
        raise root.error("joints", "needs at least one joint")
    servo_table = root.table("servo")
    servo = ServoBus(
        model_number=servo_table.integer("model_number", 0, 65535),
        protocol=servo_table.number("protocol", 1.0, 2.0),
        baud_rate=servo_table.integer("baud_rate", 9600, 4_500_000),
        ticks_per_rev=servo_table.integer("ticks_per_rev", 2),
        stall_torque_nm=servo_table.number("stall_torque_nm", positive=True),
        no_load_speed_rad_s=servo_table.number("no_load_speed_rad_s", positive=True),
        response_lag_s=servo_table.number("response_lag_s", 0.0, 0.2, default=0.0),
        derating=servo_table.number("derating", 0.0, 1.0, positive=True, default=0.6),
        p_gain=servo_table.integer("p_gain", 1, 254, default=32),
        min_voltage_v=servo_table.number("min_voltage_v", 5.0, 16.0, default=10.0),
        max_voltage_v=servo_table.number("max_voltage_v", 5.0, 16.0, default=14.8),
    )
    servo_table.close()
    gripper_table = root.table("gripper")
    gripper = Gripper(
        servo_id=gripper_table.integer("servo_id", 0, 252),
        open_tick=gripper_table.integer("open_tick", 0, servo.ticks_per_rev - 1),
        closed_tick=gripper_table.integer("closed_tick", 0, servo.ticks_per_rev - 1),
        actuation_time_s=gripper_table.number("actuation_time_s", 0.0, 10.0),
        finger_links=gripper_table.strings("finger_links"),
        open_width_m=gripper_table.number("open_width_m", 0.0, 0.2, default=0.044),
        closed_width_m=gripper_table.number("closed_width_m", 0.0, 0.2, default=0.0),
        torque_limit=gripper_table.number("torque_limit", 0.0, 1.0, positive=True, default=0.3),
        squeeze_m=gripper_table.number("squeeze_m", 0.0, 0.02, default=0.003),
        grip_tolerance_m=gripper_table.number("grip_tolerance_m", 0.0, 0.02, positive=True,
                                              default=0.004),
        min_grip_load=gripper_table.optional_number("min_grip_load", 0.0, 1.0, positive=True),
        pad_length_m=gripper_table.number("pad_length_m", positive=True, hi=0.2,
                                          default=0.029),
        pad_width_m=gripper_table.number("pad_width_m", positive=True, hi=0.1, default=0.008),
        pad_thickness_m=gripper_table.number("pad_thickness_m", positive=True, hi=0.1,
                                             default=0.008),
        min_overlap_m=gripper_table.number("min_overlap_m", positive=True, hi=0.2,
                                           default=0.010),
    )
    gripper_table.close()
    if gripper.open_width_m <= gripper.closed_width_m or gripper.open_tick == gripper.closed_tick:
        raise root.error("gripper", "open_width_m must exceed closed_width_m, and "
                         "open_tick differ from closed_tick")
    capsules = tuple(_read_capsule(t, len(joints)) for t in root.tables("collision"))
    robot = Robot(
        name=root.string("name"),
        base_z_m=root.number("base_z_m", -1.0, 1.0),
        tool_z_m=root.number("tool_z_m", 0.0, 1.0),
        joints=joints,
        home_rad=root.vector("home_rad", len(joints)),
        servo=servo,
        gripper=gripper,
        collision=capsules,
        source=str(path),
    )
    root.close()
    _check_robot(robot, root)
    return robot


def _read_joint(t: Table) -> Joint:
    joint = Joint(
        name=t.string("name"),
        a_m=t.number("a_m", -1.0, 1.0),
        alpha_rad=t.number("alpha_rad", -math.pi, math.pi),
        d_m=t.number("d_m", -1.0, 1.0),
        lower_rad=t.number("lower_rad", -4 * math.pi, 4 * math.pi),
        upper_rad=t.number("upper_rad", -4 * math.pi, 4 * math.pi),
        velocity_rad_s=t.number("velocity_rad_s", positive=True),
        acceleration_rad_s2=t.number("acceleration_rad_s2", positive=True),
        jerk_rad_s3=t.number("jerk_rad_s3", positive=True),
        servo_id=t.integer("servo_id", 0, 252),
        tick_offset=t.integer("tick_offset", 0, 65535),
        tick_sign=t.integer("tick_sign", -1, 1),
        tick_min=t.integer("tick_min", 0, 65535),
        tick_max=t.integer("tick_max", 0, 65535),
        mass_kg=t.number("mass_kg", 0.0, 10.0),
        com_m=t.vector("com_m", 3),  # type: ignore[arg-type]
    )
    t.close()
    if joint.lower_rad >= joint.upper_rad:
        raise t.error("upper_rad", f"must exceed lower_rad = {joint.lower_rad}")
    if joint.tick_sign == 0:
        raise t.error("tick_sign", "must be +1 or -1")
    if joint.tick_min >= joint.tick_max:
        raise t.error("tick_max", f"must exceed tick_min = {joint.tick_min}")
    return joint


def _read_capsule(t: Table, dof: int) -> CollisionCapsule:
    capsule = CollisionCapsule(
        name=t.string("name"),
        frame=t.integer("frame", 0, dof),
        from_m=t.vector("from_m", 3),  # type: ignore[arg-type]
        to_m=t.vector("to_m", 3),  # type: ignore[arg-type]
        radius_m=t.number("radius_m", positive=True, hi=0.5),
    )
    t.close()
    return capsule


FINGER_TIP_TOLERANCE_M = 0.001
"""How far a finger capsule's lower end may lie from the tool point [m]."""


def _finger_covers_pad(robot: Robot, capsule: CollisionCapsule) -> str:
    """Why a finger capsule does not model its pad (empty: it does). The
    fingertips are the tool point (the report's 8.9 cm "to the end of the
    end-effector"), so the capsule must end there, reach up the pad's
    length, and be thick enough for the pad's section."""
    gripper = robot.gripper
    low = max(capsule.from_m[2], capsule.to_m[2]) + capsule.radius_m  # tool z points down
    high = min(capsule.from_m[2], capsule.to_m[2]) - capsule.radius_m
    if abs(low - robot.tool_z_m) > FINGER_TIP_TOLERANCE_M:
        return (f"ends {1e3 * low:.1f} mm along the tool axis; the fingertips are the tool "
                f"point, {1e3 * robot.tool_z_m:.1f} mm")
    if low - high < gripper.pad_length_m - FINGER_TIP_TOLERANCE_M:
        return (f"covers {1e3 * (low - high):.1f} mm of the pad's "
                f"{1e3 * gripper.pad_length_m:.1f} mm")
    half_diagonal = math.hypot(gripper.pad_width_m, gripper.pad_thickness_m) / 2.0
    if capsule.radius_m < half_diagonal:
        return (f"radius {1e3 * capsule.radius_m:.1f} mm is thinner than the pad's "
                f"{1e3 * gripper.pad_width_m:.0f} x {1e3 * gripper.pad_thickness_m:.0f} mm section")
    return ""


def _check_robot(robot: Robot, root: Table) -> None:
    ids = [j.servo_id for j in robot.joints] + [robot.gripper.servo_id]
    if len(set(ids)) != len(ids):
        raise root.error("joints", f"servo ids must be distinct, got {ids}")
    names = [j.name for j in robot.joints]
    if len(set(names)) != len(names):
        raise root.error("joints", f"joint names must be distinct, got {names}")
    capsule_names = [c.name for c in robot.collision]
    if len(set(capsule_names)) != len(capsule_names):
        raise root.error("collision", f"names must be distinct, got {capsule_names}")
    frame_of = {c.name: c.frame for c in robot.collision}
    for finger in robot.gripper.finger_links:
        if frame_of.get(finger) != robot.dof:
            raise root.error("gripper.finger_links", f"{finger!r} must name a collision "
                             f"capsule on frame {robot.dof} (the wrist roll)")
        reason = _finger_covers_pad(robot, next(c for c in robot.collision if c.name == finger))
        if reason:
            raise root.error("gripper.finger_links", f"{finger!r} {reason}")
    pads_top_m = robot.tool_z_m - robot.gripper.pad_length_m
    for capsule in robot.collision:
        low = max(capsule.from_m[2], capsule.to_m[2]) + capsule.radius_m
        if (capsule.frame == robot.dof and capsule.name not in robot.gripper.finger_links
                and low > pads_top_m + FINGER_TIP_TOLERANCE_M):
            raise root.error("collision", f"{capsule.name!r} reaches {1e3 * low:.1f} mm along "
                             "the tool axis, past the top of the pads "
                             f"({1e3 * pads_top_m:.1f} mm): only the fingers go down a totem")
    for index, joint in enumerate(robot.joints):
        lo, hi = robot.lower[index], robot.upper[index]
        if lo >= hi:
            raise root.error(
                f"joints[{index}]", "joint limits and tick limits do not overlap"
            )
        if not lo <= robot.home_rad[index] <= hi:
            raise root.error(
                "home_rad",
                f"{joint.name} = {robot.home_rad[index]} is outside [{lo:.4f}, {hi:.4f}]",
            )
