"""One emulated MX-28: its control table, its motion in real time, its faults.

The motion law is a plausible model of a position servo, not the firmware:
the horn moves toward Goal Position with a velocity that is the smallest of
the speed cap (Moving Speed, 0 = no-load speed, never above the no-load
speed), a proportional term (gain from P Gain) and the speed from which it
can still brake at the acceleration limit (Goal Acceleration, 0 = the motor's
own limit); the velocity itself changes at most by that acceleration.
Everything is integrated lazily, in sub-steps, up to the time of each packet.

An object in the horn's way (:attr:`ServoModel.stop_below`, set by the
emulator's world: the totem between the gripper's fingers) stops it; the
servo then presses with the proportional torque of its position error
(KP = P Gain / 8 of the e-manual, full torque at 1024 ticks x KP: a model),
reported as Present Load and capped by Torque Limit. A demand above the
limit for ``overload_after_s`` raises the overload error; the alarm
shutdown then turns torque off and sets Torque Limit to 0, as the firmware
does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from driver.control_table import (
    ACCELERATION_UNIT_RAD_S2,
    MX28,
    SPEED_UNIT_RAD_S,
    TABLE_SIZE,
    VOLTAGE_UNIT_V,
    Register,
    factory_table,
)
from driver.protocol1 import ErrorBit
from scenes.model import hold_error_ticks, torque_fraction

__all__ = ["MotionModel", "ServoModel"]

TICKS_PER_RAD = 4096 / (2.0 * math.pi)


@dataclass(frozen=True)
class MotionModel:
    """Physical constants of the emulated servo (12 V supply).

    Attributes:
        no_load_speed_rad_s: Speed cap [rad/s] (55 rpm).
        max_acceleration_rad_s2: Acceleration when Goal Acceleration is 0.
        gain_per_p: Proportional gain [1/s] per unit of P Gain.
        step_s: Integration sub-step [s].
        ambient_c: Temperature at rest [deg C].
        supply_v: Supply voltage [V].
    """

    no_load_speed_rad_s: float = 5.76
    max_acceleration_rad_s2: float = 150.0
    gain_per_p: float = 3.0
    step_s: float = 0.0005
    ambient_c: float = 32.0
    supply_v: float = 12.0
    overload_after_s: float = 0.5
    """How long a torque demand above Torque Limit lasts before the overload
    error [s] (a model figure: the e-manual gives none)."""


class ServoModel:
    """The memory and the state of one servo.

    Attributes:
        memory: The control table, :data:`~driver.control_table.TABLE_SIZE` bytes.
        position_tick: Horn position [tick], continuous.
        velocity_tick_s: Horn velocity [tick/s].
        silent: Fault: receives and answers nothing (a cut cable).
        corrupt_replies: Fault: that many next replies get a wrong checksum
            (negative: all of them).
        overload: Fault: the load cannot be controlled (error bit 5).
        temperature_c: Present temperature [deg C].
        voltage_v: Present supply voltage [V].
        angle_error: A goal outside the angle limits was refused (latched
            until a valid goal is written).
    """

    def __init__(
        self, servo_id: int, position_tick: int, now_s: float, motion: MotionModel
    ) -> None:
        self.motion = motion
        self.memory = factory_table(position_tick)
        self.memory[MX28.id.address] = servo_id
        self.position_tick = float(position_tick)
        self.velocity_tick_s = 0.0
        self._acceleration_tick_s2 = 0.0
        self._t_s = now_s
        self.silent = False
        self.corrupt_replies = 0
        self.overload = False
        self.temperature_c = motion.ambient_c
        self.voltage_v = motion.supply_v
        self.angle_error = False
        self.registered: tuple[int, bytes] | None = None
        self.stop_below: float | None = None
        """An object the horn cannot pass going down in ticks (None: none)."""
        self.hold_fraction = 0.0
        """The torque the horn must give to hold its link still, a fraction
        of the stall torque in the servo's own tick direction (gravity, set
        by the emulator's :class:`~driver.gravity_world.ArmGravity`)."""
        self._over_limit_s = 0.0  # how long the demand has exceeded Torque Limit
        self._stale = True  # RAM registers need a refresh even at rest

    def touch(self) -> None:
        """Something outside the motion changed (a fault, a poke): refresh."""
        self._stale = True

    # -- memory -----------------------------------------------------------

    def value(self, register: Register) -> int:
        """A register's value (signed where the register is)."""
        raw = int.from_bytes(
            self.memory[register.address : register.address + register.size], "little"
        )
        if register.signed and raw >= 0x8000:
            raw -= 0x10000
        return raw

    def _store(self, register: Register, value: int) -> None:
        self.memory[register.address : register.address + register.size] = (
            value & 0xFFFF
        ).to_bytes(register.size, "little")

    @property
    def servo_id(self) -> int:
        return self.memory[MX28.id.address]

    @property
    def wheel_mode(self) -> bool:
        return self.value(MX28.cw_angle_limit) == 0 and self.value(MX28.ccw_angle_limit) == 0

    def read(self, address: int, length: int) -> bytes | None:
        """Bytes of the table, or None when the range leaves the table."""
        if length < 1 or address + length > TABLE_SIZE:
            return None
        return bytes(self.memory[address : address + length])

    def write(self, address: int, data: bytes) -> int:
        """Write bytes as a WRITE would; all or nothing.

        Returns:
            Error bits of this write: RANGE (leaves the table, read-only or
            out-of-range value, EEPROM locked) or ANGLE_LIMIT (goal outside
            the angle limits). Any error means nothing changed.
        """
        if not data or address + len(data) > TABLE_SIZE:
            return ErrorBit.RANGE
        touched: list[Register] = []
        for offset in range(len(data)):
            register = MX28.at(address + offset)
            if register is not None and register not in touched:
                touched.append(register)
        if self.value(MX28.lock) and any(r.eeprom for r in touched):
            return ErrorBit.RANGE
        candidate = bytearray(self.memory)
        candidate[address : address + len(data)] = data
        trial = _View(candidate)
        for register in touched:
            if not register.writable:
                return ErrorBit.RANGE
            hi = 2047 if register is MX28.moving_speed and self.wheel_mode else register.hi
            if not register.lo <= trial.value(register) <= hi:
                return ErrorBit.RANGE
        if MX28.goal_position in touched and not self.wheel_mode:
            goal = trial.value(MX28.goal_position)
            cw, ccw = trial.value(MX28.cw_angle_limit), trial.value(MX28.ccw_angle_limit)
            if not cw <= goal <= ccw:
                self.angle_error = True
                return ErrorBit.ANGLE_LIMIT
            self.angle_error = False
        for offset in range(len(data)):
            if MX28.at(address + offset) is not None:
                self.memory[address + offset] = candidate[address + offset]
        self._stale = True
        return 0

    def factory_reset(self) -> None:
        """RESET: every value back to the factory's (ID 1, 57600 bps)."""
        position = round(self.position_tick)
        self.memory = factory_table(max(0, min(4095, position)))
        self._refresh(self._t_s)
        self._stale = True

    def status_error(self) -> int:
        """Error bits that describe the servo's state (not one instruction)."""
        error = 0
        volts = round(self.voltage_v / VOLTAGE_UNIT_V)
        if not self.value(MX28.min_voltage_limit) <= volts <= self.value(MX28.max_voltage_limit):
            error |= ErrorBit.INPUT_VOLTAGE
        if self.temperature_c > self.value(MX28.temperature_limit):
            error |= ErrorBit.OVERHEATING
        if self.overload:
            error |= ErrorBit.OVERLOAD
        if self.angle_error:
            error |= ErrorBit.ANGLE_LIMIT
        return error

    # -- motion -----------------------------------------------------------

    def set_position(self, tick: float, now_s: float) -> None:
        """Move the horn by hand (torque off) or by an outside force."""
        self.advance(now_s)
        self.position_tick = float(tick)
        self.velocity_tick_s = 0.0
        self._refresh(now_s)

    def advance(self, now_s: float) -> None:
        """Integrate the motion up to ``now_s`` [s] and refresh the RAM."""
        elapsed = now_s - self._t_s
        if elapsed <= 0.0:
            return
        self._press(elapsed)
        if self.status_error() & self.value(MX28.shutdown):
            self._store(MX28.torque_enable, 0)
            self._store(MX28.torque_limit, 0)  # alarm shutdown, as the firmware does
        if not self._at_rest():
            cap, accel, gain = self._limits()
            torque = bool(self.value(MX28.torque_enable))
            wheel = self.wheel_mode
            goal = self._held_goal()
            if wheel:
                raw = self.value(MX28.moving_speed)
                wheel_v = (raw & 0x3FF) * SPEED_UNIT_RAD_S * TICKS_PER_RAD
                goal = -wheel_v if raw & 0x400 else wheel_v
            # a long quiet spell gets coarser steps, under the same law
            steps = min(4000, max(1, math.ceil(elapsed / self.motion.step_s)))
            h = elapsed / steps
            for _ in range(steps):
                if self._step(h, cap, accel, gain, torque, wheel, goal):
                    break
        elif not self._stale:
            self._t_s = now_s
            self._store(MX28.realtime_tick, int(now_s * 1000) % 32768)
            return
        else:
            self._acceleration_tick_s2 = 0.0
        self._refresh(now_s)

    def sag_ticks(self) -> float:
        """How far short of its goal the horn settles under its load [tick]:
        the proportional term gives the holding torque only with that error
        (the P Gain model of :meth:`demand`)."""
        p_gain = self.value(MX28.p_gain)
        if not self.hold_fraction or p_gain <= 0:
            return 0.0
        return float(hold_error_ticks(self.hold_fraction, p_gain))

    def _held_goal(self) -> float:
        """Where the horn comes to rest for its Goal Position, under its load."""
        return float(self.value(MX28.goal_position)) - self.sag_ticks()

    def demand(self) -> float:
        """The torque the controller asks for against the object in the way,
        a fraction of the maximum (0 when nothing blocks the horn)."""
        if self.stop_below is None or not self.value(MX28.torque_enable) or self.wheel_mode:
            return 0.0
        error = self.stop_below - self.value(MX28.goal_position)
        if error <= 0.0 or self.position_tick > self.stop_below + 0.5:
            return 0.0
        return float(torque_fraction(error, self.value(MX28.p_gain)))

    def _press(self, elapsed: float) -> None:
        """Count how long the demand exceeds Torque Limit; overload after
        ``overload_after_s``."""
        limit = self.value(MX28.torque_limit) / 1023.0
        if self.demand() > limit:
            self._over_limit_s += elapsed
            if self._over_limit_s >= self.motion.overload_after_s and not self.overload:
                self.overload = True
                self._stale = True
        else:
            self._over_limit_s = 0.0

    def _at_rest(self) -> bool:
        if self.velocity_tick_s != 0.0:
            return False
        if not self.value(MX28.torque_enable):
            return True
        if self.wheel_mode:
            return self.value(MX28.moving_speed) & 0x3FF == 0
        return self._held_goal() == self.position_tick

    def _limits(self) -> tuple[float, float, float]:
        """Speed cap [tick/s], acceleration [tick/s^2], gain [1/s]."""
        # the datasheet's torque-speed line: slower the more torque it holds
        no_load = (self.motion.no_load_speed_rad_s * TICKS_PER_RAD
                   * max(0.05, 1.0 - abs(self.hold_fraction)))
        units = self.value(MX28.moving_speed) & 0x3FF
        cap = no_load if units == 0 else min(no_load, units * SPEED_UNIT_RAD_S * TICKS_PER_RAD)
        accel_units = self.value(MX28.goal_acceleration)
        accel_rad = (
            accel_units * ACCELERATION_UNIT_RAD_S2
            if accel_units
            else self.motion.max_acceleration_rad_s2
        )
        gain = max(1.0, self.motion.gain_per_p * self.value(MX28.p_gain))
        return cap, accel_rad * TICKS_PER_RAD, gain

    def _step(
        self,
        h: float,
        cap: float,
        accel: float,
        gain: float,
        torque: bool,
        wheel: bool,
        goal: float,
    ) -> bool:
        """One sub-step of ``h`` [s]; ``goal`` is a velocity in wheel mode.

        Returns:
            True once the horn has come to rest (nothing left to integrate).
        """
        if not torque:
            target_v = 0.0
        elif wheel:
            target_v = goal
        else:
            error = goal - self.position_tick
            speed = min(cap, gain * abs(error), math.sqrt(2.0 * accel * abs(error)))
            target_v = math.copysign(speed, error)
        dv = max(-accel * h, min(accel * h, target_v - self.velocity_tick_s))
        self._acceleration_tick_s2 = dv / h
        self.velocity_tick_s += dv
        self.position_tick += self.velocity_tick_s * h
        if wheel:
            return False
        self.position_tick = max(0.0, min(4095.0, self.position_tick))
        if self.stop_below is not None and self.position_tick < self.stop_below <= (
                self.position_tick - self.velocity_tick_s * h):
            # the object stops the horn where it stands
            self.position_tick, self.velocity_tick_s = self.stop_below, 0.0
            return True
        if not torque:
            return self.velocity_tick_s == 0.0
        if abs(goal - self.position_tick) < 0.05 and abs(self.velocity_tick_s) < accel * h:
            # settled: the encoder cannot tell the rest apart
            self.position_tick = goal
            self.velocity_tick_s = 0.0
            return True
        return False

    def _refresh(self, now_s: float) -> None:
        self._t_s = now_s
        self._stale = False
        tick = round(self.position_tick) % 4096
        self._store(MX28.present_position, tick)
        speed_units = min(1023, round(abs(self.velocity_tick_s) / TICKS_PER_RAD / SPEED_UNIT_RAD_S))
        self._store(MX28.present_speed, speed_units | (0x400 if self.velocity_tick_s < 0 else 0))
        _, accel, _ = self._limits()
        if self.overload:
            load = 1.0
        elif self.demand() > 0.0:  # pressing on the object, capped by Torque Limit
            load = -min(self.demand(), self.value(MX28.torque_limit) / 1023.0)
        elif self.value(MX28.torque_enable):
            # the held link, friction in the direction of motion, inertia
            in_motion = abs(self.velocity_tick_s) > 1.0
            load = (self.hold_fraction
                    + 0.05 * math.copysign(1.0, self.velocity_tick_s) * in_motion
                    + 0.5 * self._acceleration_tick_s2 / accel)
        else:
            load = 0.0
        load_units = min(1023, round(abs(load) * 1000))
        self._store(MX28.present_load, load_units | (0x400 if load < 0 else 0))
        self._store(MX28.present_voltage, max(0, min(255, round(self.voltage_v * 10))))
        self._store(MX28.present_temperature, max(0, min(255, round(self.temperature_c))))
        moving = abs(self.velocity_tick_s) > 1.0 or (
            self.value(MX28.torque_enable)
            and abs(self._held_goal() - self.position_tick) > 1.0
        )
        self._store(MX28.moving, int(bool(moving)))
        self._store(MX28.registered, int(self.registered is not None))
        self._store(MX28.realtime_tick, int(now_s * 1000) % 32768)


class _View:
    """Read registers from a candidate memory before it is committed."""

    def __init__(self, memory: bytearray) -> None:
        self.memory = memory

    value = ServoModel.value
