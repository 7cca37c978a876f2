"""The emulated bus: what a chain of MX-28 servos does with each packet.

No I/O here: :meth:`BusModel.handle` takes one framed instruction packet and
returns the status packets the servos send back, each with the servo's return
delay. The pty side (:mod:`driver.emulator`) moves the bytes. Counters of
packets by instruction let tests assert what reached the bus, and the fault
API makes servos fall silent, garble replies, overload or overheat.

Protocol 1.0 rules kept here: a broadcast (0xFE) gets no reply; a bad
checksum sets error bit 4 and changes nothing; Status Return Level 0 answers
PING only, 1 also READ and BULK_READ, 2 everything; in a BULK_READ each servo
answers after the one listed before it, so a silent servo also silences
those listed after it.
"""

from __future__ import annotations

import collections
import logging
from collections.abc import Iterable, Mapping
from typing import Any

from driver.control_table import MX28, RETURN_DELAY_UNIT_S
from driver.gravity_world import ArmGravity
from driver.protocol1 import (
    BROADCAST_ID,
    ErrorBit,
    Instruction,
    Packet,
    encode_status,
)
from driver.servo_model import MotionModel, ServoModel
from driver.table_world import WorldModel

__all__ = ["COUNTER_NAMES", "BusModel"]

log = logging.getLogger(__name__)

_NAMES = {int(i): i.name.lower() for i in Instruction}
COUNTER_NAMES = (
    *_NAMES.values(),
    "unknown",
    "bad_checksum",
    "packets",
    "replies",
    "collisions",
    "bytes_in",
    "bytes_out",
)
"""Keys of :meth:`BusModel.counts`: one per instruction, plus totals."""

Reply = tuple[bytes, float]
"""A status packet and the return delay before it [s]."""


class BusModel:
    """Servos on one bus, answering Protocol 1.0 packets.

    Args:
        positions: Servo ID -> initial present position [tick].
        now_s: Clock reading at power-on [s].
        baud_code: Baud Rate register of every servo (1 = 1 Mbps, as the
            lab configured them; the factory's is 34).
        motion: Physical constants of the servos.
        world: What the gripper can close on (none: it always closes freely).
        gravity: The arm's weight on the joint servos (none: no gravity).
    """

    def __init__(
        self,
        positions: Mapping[int, int],
        now_s: float,
        baud_code: int = 1,
        motion: MotionModel | None = None,
        world: WorldModel | None = None,
        gravity: ArmGravity | None = None,
    ) -> None:
        self.motion = motion or MotionModel()
        self.world = world
        self.gravity = gravity
        self.servos: list[ServoModel] = []
        for servo_id, tick in positions.items():
            servo = ServoModel(servo_id, tick, now_s, self.motion)
            servo.memory[MX28.baud_rate.address] = baud_code
            self.servos.append(servo)
        self._counts = dict.fromkeys(COUNTER_NAMES, 0)
        self._log: collections.deque[tuple[float, str, int]] = collections.deque(maxlen=20000)

    # -- packets ------------------------------------------------------------

    def handle(self, packet: Packet, now_s: float) -> list[Reply]:
        """Execute one instruction packet; return the status packets sent back."""
        self._counts["packets"] += 1
        self._counts["bytes_in"] += packet.size
        for servo in self.servos:
            servo.advance(now_s)
        if self.world is not None:
            self.world.update(self.servo)
        if self.gravity is not None:
            self.gravity.update(self.servo)
        if not packet.checksum_ok:
            self._counts["bad_checksum"] += 1
            self._log.append((now_s, "bad_checksum", packet.servo_id))
            servo = self._find(packet.servo_id)
            if servo is None or self._level(servo) < 2:
                return []
            return self._replies([self._status(servo, ErrorBit.CHECKSUM)])
        name = _NAMES.get(packet.code, "unknown")
        self._counts[name] += 1
        self._log.append((now_s, name, packet.servo_id))
        handler = getattr(self, f"_do_{name}")
        return self._replies(handler(packet))

    def _replies(self, replies: list[Reply]) -> list[Reply]:
        self._counts["replies"] += len(replies)
        self._counts["bytes_out"] += sum(len(r) for r, _ in replies)
        return replies

    def collided(self, replies: list[Reply]) -> None:
        """Replies that were not sent: the host was already talking again."""
        self._counts["collisions"] += len(replies)
        self._counts["replies"] -= len(replies)
        self._counts["bytes_out"] -= sum(len(r) for r, _ in replies)

    def _find(self, servo_id: int) -> ServoModel | None:
        """The servo answering to an ID (None: nobody, or it is silent)."""
        for servo in self.servos:
            if servo.servo_id == servo_id:
                return None if servo.silent else servo
        return None

    def _targets(self, servo_id: int) -> list[ServoModel]:
        if servo_id == BROADCAST_ID:
            return [s for s in self.servos if not s.silent]
        servo = self._find(servo_id)
        return [] if servo is None else [servo]

    @staticmethod
    def _level(servo: ServoModel) -> int:
        return servo.value(MX28.status_return_level)

    def _status(self, servo: ServoModel, error: int = 0, params: bytes = b"") -> Reply:
        packet = bytearray(encode_status(servo.servo_id, servo.status_error() | error, params))
        if servo.corrupt_replies:
            packet[-1] ^= 0x5A
            if servo.corrupt_replies > 0:
                servo.corrupt_replies -= 1
        delay = servo.value(MX28.return_delay_time) * RETURN_DELAY_UNIT_S
        return bytes(packet), delay

    def _unicast_reply(
        self, packet: Packet, servo: ServoModel, error: int, level: int
    ) -> list[Reply]:
        if packet.servo_id == BROADCAST_ID or self._level(servo) < level:
            return []
        return [self._status(servo, error)]

    def _do_ping(self, packet: Packet) -> list[Reply]:
        servo = self._find(packet.servo_id)
        return [] if servo is None or packet.servo_id == BROADCAST_ID else [self._status(servo)]

    def _do_read(self, packet: Packet) -> list[Reply]:
        servo = self._find(packet.servo_id)
        if servo is None or packet.servo_id == BROADCAST_ID or self._level(servo) < 1:
            return []
        if len(packet.params) != 2:
            return [self._status(servo, ErrorBit.INSTRUCTION)]
        data = servo.read(packet.params[0], packet.params[1])
        if data is None:
            return [self._status(servo, ErrorBit.RANGE)]
        return [self._status(servo, 0, data)]

    def _do_write(self, packet: Packet) -> list[Reply]:
        replies: list[Reply] = []
        for servo in self._targets(packet.servo_id):
            if len(packet.params) < 2:
                error = int(ErrorBit.INSTRUCTION)
            else:
                error = servo.write(packet.params[0], packet.params[1:])
            replies += self._unicast_reply(packet, servo, error, 2)
        return replies

    def _do_reg_write(self, packet: Packet) -> list[Reply]:
        replies: list[Reply] = []
        for servo in self._targets(packet.servo_id):
            error = 0
            if len(packet.params) < 2:
                error = int(ErrorBit.INSTRUCTION)
            else:
                servo.registered = (packet.params[0], packet.params[1:])
                servo.touch()
            replies += self._unicast_reply(packet, servo, error, 2)
        return replies

    def _do_action(self, packet: Packet) -> list[Reply]:
        replies: list[Reply] = []
        for servo in self._targets(packet.servo_id):
            if servo.registered is None:
                error = int(ErrorBit.INSTRUCTION)
            else:
                error = servo.write(*servo.registered)
                servo.registered = None
                servo.touch()
            replies += self._unicast_reply(packet, servo, error, 2)
        return replies

    def _do_reset(self, packet: Packet) -> list[Reply]:
        replies: list[Reply] = []
        for servo in self._targets(packet.servo_id):
            replies += self._unicast_reply(packet, servo, 0, 2)
            servo.factory_reset()
        return replies

    def _do_sync_write(self, packet: Packet) -> list[Reply]:
        params = packet.params
        if len(params) < 2 or params[1] == 0 or (len(params) - 2) % (params[1] + 1):
            return []
        address, length = params[0], params[1]
        for start in range(2, len(params), length + 1):
            servo = self._find(params[start])
            if servo is not None:
                servo.write(address, params[start + 1 : start + 1 + length])
        return []

    def _do_bulk_read(self, packet: Packet) -> list[Reply]:
        params = packet.params
        if len(params) < 4 or params[0] != 0 or (len(params) - 1) % 3:
            return []
        replies: list[Reply] = []
        for start in range(1, len(params), 3):
            length, servo_id, address = params[start : start + 3]
            servo = self._find(servo_id)
            if servo is None:
                break  # the rest wait forever for this one's status packet
            if self._level(servo) < 1:
                continue
            data = servo.read(address, length)
            if data is None:
                replies.append(self._status(servo, ErrorBit.RANGE))
            else:
                replies.append(self._status(servo, 0, data))
        return replies

    def _do_unknown(self, packet: Packet) -> list[Reply]:
        servo = self._find(packet.servo_id)
        if servo is None or packet.servo_id == BROADCAST_ID:
            return []
        return [self._status(servo, ErrorBit.INSTRUCTION)]

    # -- inspection and faults ---------------------------------------------

    def counts(self) -> dict[str, int]:
        """Packets by instruction name, plus ``bad_checksum``, ``packets``,
        ``replies`` (sent), ``collisions`` (replies not sent because the host
        was talking again), ``bytes_in`` and ``bytes_out``."""
        return dict(self._counts)

    def reset_counts(self) -> None:
        """Zero every counter and forget the instruction log."""
        self._counts = dict.fromkeys(COUNTER_NAMES, 0)
        self._log.clear()

    def instruction_log(self) -> list[tuple[float, str, int]]:
        """The last instructions: (time [s], name, ID), oldest first."""
        return list(self._log)

    def world_state(self) -> dict[str, Any] | None:
        """The totems standing and held (None without a world)."""
        return None if self.world is None else self.world.to_json()

    def servo(self, index_id: int) -> ServoModel:
        """The servo created with an ID (whatever its ID register says now)."""
        for servo in self.servos:
            if servo.servo_id == index_id:
                return servo
        raise KeyError(f"no servo with ID {index_id}")

    def registers(self, servo_id: int, now_s: float) -> dict[str, int]:
        """Every named register of a servo, brought up to ``now_s``."""
        servo = self.servo(servo_id)
        servo.advance(now_s)
        return {r.name: servo.value(r) for r in MX28.registers}

    def state(self, servo_id: int, now_s: float) -> dict[str, Any]:
        """Registers plus the horn's continuous state and injected faults."""
        servo = self.servo(servo_id)
        return {
            **self.registers(servo_id, now_s),
            "position_tick_exact": servo.position_tick,
            "velocity_tick_s": servo.velocity_tick_s,
            "silent": servo.silent,
            "overload": servo.overload,
        }

    def move_to(self, servo_id: int, tick: float, now_s: float) -> None:
        """Push a horn to another position (a hand, a collision)."""
        self.servo(servo_id).set_position(tick, now_s)

    def poke(self, servo_id: int, register_name: str, value: int) -> None:
        """Set any register, read-only ones included (a different servo model,
        a servo set up by someone else)."""
        register = getattr(MX28, register_name)
        servo = self.servo(servo_id)
        servo.memory[register.address : register.address + register.size] = (
            value & 0xFFFF
        ).to_bytes(register.size, "little")
        servo.touch()

    def set_silent(self, servo_id: int, silent: bool = True) -> None:
        """The servo stops (or resumes) receiving and answering."""
        self.servo(servo_id).silent = silent

    def cut_power(self, servo_ids: Iterable[int]) -> None:
        """A pulled cable, or a power dip, past a point of the daisy chain:
        these servos lose power. They answer nothing and hold nothing (their
        torque is off: limp)."""
        for servo_id in servo_ids:
            servo = self.servo(servo_id)
            servo.silent = True
            _set(servo, MX28.torque_enable, 0)
            servo.touch()

    def restore_power(self, servo_ids: Iterable[int]) -> None:
        """Power back on those servos: they boot as an MX-28 does, answering
        again with their torque off (Torque Enable 0), Torque Limit back at
        Max Torque and the goal at where the horn is."""
        for servo_id in servo_ids:
            servo = self.servo(servo_id)
            servo.silent = False
            _set(servo, MX28.torque_enable, 0)
            _set(servo, MX28.torque_limit, servo.value(MX28.max_torque))
            _set(servo, MX28.goal_position, servo.value(MX28.present_position))
            servo.touch()

    def corrupt_replies(self, servo_id: int, count: int = 1) -> None:
        """The next ``count`` replies get a wrong checksum (-1: all of them)."""
        self.servo(servo_id).corrupt_replies = count

    def hold_object(self, servo_id: int, width_tick: float | None) -> None:
        """Something held between the fingers by hand: the servo's horn
        stops at ``width_tick`` as it closes (None: taken away). Without a
        table world only; a world places its own totems."""
        servo = self.servo(servo_id)
        servo.stop_below = width_tick
        servo.touch()

    def set_overload(self, servo_id: int, overload: bool = True) -> None:
        """Raise or clear the overload condition (error bit 5)."""
        servo = self.servo(servo_id)
        servo.overload = overload
        servo.touch()

    def set_temperature(self, servo_id: int, celsius: float) -> None:
        """Set the present temperature; above the limit (80) is bit 2."""
        servo = self.servo(servo_id)
        servo.temperature_c = float(celsius)
        servo.touch()

    def set_voltage(self, servo_id: int, volts: float) -> None:
        """Set the supply voltage; outside 6-16 V is bit 0."""
        servo = self.servo(servo_id)
        servo.voltage_v = float(volts)
        servo.touch()

    def clear_faults(self, servo_ids: Iterable[int] | None = None) -> None:
        """Remove every injected fault (all servos when ``servo_ids`` is None)."""
        for servo in self.servos:
            if servo_ids is None or servo.servo_id in servo_ids:
                servo.silent = False
                servo.corrupt_replies = 0
                servo.overload = False
                servo.temperature_c = self.motion.ambient_c
                servo.voltage_v = self.motion.supply_v
                servo.touch()


def _set(servo: Any, register: Any, value: int) -> None:
    """Write a register of ``servo`` as its firmware would (any register)."""
    servo.memory[register.address : register.address + register.size] = (
        int(value) & 0xFFFF).to_bytes(register.size, "little")
