"""The servo bus on dynamixel-sdk: one port, six MX-28 on Protocol 1.0.

Per control cycle the bus sends exactly one GroupSyncWrite (goal position and
moving speed of every servo, no reply) and one GroupBulkRead (present
position, speed, load, voltage and temperature of every servo: one request,
six status packets). Angles are converted with the robot file's calibration;
goals outside a servo's tick range are refused before anything is sent.

dynamixel-sdk is not thread-safe: a :class:`Bus` belongs to the thread that
opened it, and refuses calls from any other.

What the SDK gets wrong on Protocol 1.0, and the fixes, are in :mod:`driver.sdk`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import termios
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import dynamixel_sdk
import numpy as np
import serial
from dynamixel_sdk import robotis_def

from driver.control_table import (
    LOAD_UNIT,
    MX28,
    SPEED_UNIT_RAD_S,
    VOLTAGE_UNIT_V,
    Register,
    decode_signed_magnitude,
)
from driver.exceptions import (
    CommError,
    JointOutsideRange,
    ModelMismatch,
    PortUnavailable,
    ServoError,
    TickLimitExceeded,
)
from driver.protocol1 import ErrorBit, error_names
from driver.replies import ReplyCounts, ReplyTimes
from driver.sdk import (
    Protocol1BulkRead,
    comm_name,
    ping_model,
    read_exact,
    set_latency_timer,
)
from scenes.model import Robot

__all__ = [
    "GRIPPER",
    "GRIPPER_SHUTDOWN",
    "JOINT_SHUTDOWN",
    "Bus",
    "BusOptions",
    "BusReadout",
    "ServoReading",
    "ServoSpec",
    "alarm_shutdown",
    "servo_specs",
    "speed_units",
    "torque_limit_units",
]

log = logging.getLogger(__name__)

T = TypeVar("T")

RETRY_PAUSE_S = 0.02
"""Pause before a transaction is tried again [s]."""


def again(attempts: int, call: Callable[..., T], *args: Any) -> T:
    """``call(*args)``, tried up to ``attempts`` times on a missing or garbled
    reply, a short pause apart. Only for idempotent transactions (a read, a
    write of one register, a bulk read): a late reply, or a process stalled
    for some tens of milliseconds on a loaded machine, should not end a setup
    or a calibration."""
    for attempt in range(1, max(1, attempts)):
        try:
            return call(*args)
        except CommError as error:
            log.debug("retry %d of %s: %s", attempt, error.operation, error)
            time.sleep(RETRY_PAUSE_S)
    return call(*args)

STATE_ADDRESS = MX28.present_position.address
STATE_LENGTH = MX28.present_temperature.address + 1 - STATE_ADDRESS
"""Bulk read span: present position (36) to present temperature (43), 8 bytes."""
GOAL_ADDRESS = MX28.goal_position.address
GOAL_LENGTH = 4
"""Sync write span: goal position (30-31) and moving speed (32-33)."""


GRIPPER = "gripper"
"""The gripper servo's name among the servos (:func:`servo_specs`)."""
JOINT_SHUTDOWN = ErrorBit.OVERHEATING | ErrorBit.OVERLOAD
"""Alarm Shutdown (register 18) of the joint servos: the factory's 36. An
overheated or overloaded joint cuts its own torque, so a motor never burns
holding what it cannot (the executor reports it and waits for a reset)."""
GRIPPER_SHUTDOWN = ErrorBit.OVERHEATING
"""Alarm Shutdown of the gripper servo: overheating only. An overload
there (a totem wider than its figure, pressed past the torque limit) keeps
the torque on, at the limit: the servo reports it and the totem stays held,
where the factory's 36 would open the fingers and drop it."""


def alarm_shutdown(name: str) -> ErrorBit:
    """The Alarm Shutdown setup writes to the servo named ``name`` (a
    joint's, or :data:`GRIPPER`): the errors after which it cuts its own
    torque."""
    return GRIPPER_SHUTDOWN if name == GRIPPER else JOINT_SHUTDOWN


def torque_limit_units(fraction: float) -> int:
    """Torque Limit (register 34) for ``fraction`` of the maximum torque."""
    return round(MX28.torque_limit.hi * fraction)


@dataclass(frozen=True)
class BusOptions:
    """Settings of the bus.

    Attributes:
        latency_timer_ms: The SDK's LATENCY_TIMER [ms] (SDK default 16).
        return_delay_time: Return Delay Time written at setup [2 us units].
        write_angle_limits: Write each servo's CW/CCW angle limits to its
            tick range at setup (EEPROM, only where they differ), so the
            servo itself refuses goals beyond it.
        setup_speed_rad_s: Moving speed cap while torque comes on [rad/s].
        setup_attempts: Tries of each transaction during :meth:`Bus.setup`
            before a missing or garbled reply fails it (one late reply on a
            busy bus or machine should not).
        read_block_s: pyserial read timeout under the SDK [s]. The SDK opens
            the port with ``timeout=0`` and spins on ``read()`` while it waits
            for a status packet, burning a core and, on a loaded machine,
            starving the other end; a short blocking read waits in
            ``select()`` instead. A timeout is then seen at most this late.
        max_reply_timeout_s: The longest a bulk read waits for its replies
            when measured reply times ask for more than the SDK's own
            timeout [s] (see :mod:`driver.replies`); the executor sets it
            from its comm timeout.
    """

    latency_timer_ms: float = 2.0
    return_delay_time: int = 0
    write_angle_limits: bool = True
    setup_speed_rad_s: float = 0.5
    setup_attempts: int = 3
    read_block_s: float = 0.001
    max_reply_timeout_s: float = 0.05


@dataclass(frozen=True)
class ServoSpec:
    """One servo on the bus: its ID, what it drives and its tick range."""

    servo_id: int
    name: str
    tick_min: int
    tick_max: int


@dataclass(frozen=True)
class ServoReading:
    """One servo's state from a bulk read, in the servo's own frame.

    Attributes:
        servo_id: Servo ID.
        position_tick: Present position [tick].
        speed_rad_s: Present speed [rad/s], positive toward increasing ticks.
        load: Present load [fraction of max torque], positive toward
            increasing ticks.
        voltage_v: Present voltage [V].
        temperature_c: Present temperature [deg C].
        error_bits: Error byte of its status packet.
    """

    servo_id: int
    position_tick: int
    speed_rad_s: float
    load: float
    voltage_v: float
    temperature_c: float
    error_bits: int

    @property
    def errors(self) -> tuple[str, ...]:
        return error_names(self.error_bits)


@dataclass(frozen=True)
class BusReadout:
    """Every servo's reading from one bulk read, in bus order.

    Attributes:
        t_s: Monotonic time when the read completed [s].
        servos: One reading per servo.
    """

    t_s: float
    servos: tuple[ServoReading, ...]

    def by_id(self, servo_id: int) -> ServoReading:
        for reading in self.servos:
            if reading.servo_id == servo_id:
                return reading
        raise KeyError(servo_id)


def servo_specs(robot: Robot) -> tuple[ServoSpec, ...]:
    """The joints' servos in joint order, then the gripper's."""
    gripper = robot.gripper
    return (
        *(ServoSpec(j.servo_id, j.name, j.tick_min, j.tick_max) for j in robot.joints),
        ServoSpec(
            gripper.servo_id,
            GRIPPER,
            min(gripper.open_tick, gripper.closed_tick),
            max(gripper.open_tick, gripper.closed_tick),
        ),
    )


def speed_units(speed_rad_s: float) -> int:
    """Moving Speed register value for a speed cap [rad/s]: 1..1023, never 0
    (0 would mean no cap at all)."""
    if not math.isfinite(speed_rad_s):
        return 1023
    return max(1, min(1023, round(abs(speed_rad_s) / SPEED_UNIT_RAD_S)))


class Bus:
    """Six MX-28 on one Protocol 1.0 port.

    Args:
        robot: Calibration and tick ranges.
        port: Device path (``/dev/ttyUSB0``, a pty, a symlink).
        options: Bus settings.
    """

    def __init__(self, robot: Robot, port: str, options: BusOptions | None = None) -> None:
        self.robot = robot
        self.port_path = port
        self.options = options or BusOptions()
        self.servos = servo_specs(robot)
        self._ids = [s.servo_id for s in self.servos]
        self._port: dynamixel_sdk.PortHandler | None = None
        self._ph = dynamixel_sdk.PacketHandler(1.0)
        self._sync: dynamixel_sdk.GroupSyncWrite | None = None
        self._bulk: Protocol1BulkRead | None = None
        self._owner: int | None = None
        self.replies = ReplyTimes(self.options.max_reply_timeout_s)
        self._sdk_timeout_s: float | None = None
        self.last_heard_s = 0.0
        """Monotonic time the servos were last heard from in full [s]: a
        bulk read answered in time, or a late reply to one that timed out."""

    # -- port ------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def open(self) -> None:
        """Open the port at the robot file's baud rate (1 Mbps).

        Raises:
            PortUnavailable: No such device, or it cannot be configured.
        """
        self.close()
        set_latency_timer(self.options.latency_timer_ms)
        port = dynamixel_sdk.PortHandler(self.port_path)
        port.baudrate = self.robot.servo.baud_rate
        try:
            ok = port.openPort()
        except (serial.SerialException, OSError, termios.error, ValueError) as error:
            raise PortUnavailable(self.port_path, str(error)) from None
        if not ok:
            raise PortUnavailable(self.port_path, f"baud rate {port.baudrate} not supported")
        port.ser.timeout = self.options.read_block_s
        self.replies.forget()  # whatever was late is gone with the old port
        self._port = port
        self._owner = threading.get_ident()
        self._sync = dynamixel_sdk.GroupSyncWrite(port, self._ph, GOAL_ADDRESS, GOAL_LENGTH)
        self._bulk = Protocol1BulkRead(port, self._ph)
        for servo_id in self._ids:
            self._bulk.addParam(servo_id, STATE_ADDRESS, STATE_LENGTH)
        log.info("opened %s at %d bps", self.port_path, port.baudrate)

    def close(self) -> None:
        """Close the port (idempotent; never raises)."""
        port, self._port = self._port, None
        self._sync = self._bulk = None
        if port is not None and port.ser is not None:
            with contextlib.suppress(Exception):
                port.closePort()

    @contextlib.contextmanager
    def _io(self, operation: str) -> Iterator[dynamixel_sdk.PortHandler]:
        """Run SDK calls; a failing device closes the port and raises
        :class:`PortUnavailable`."""
        if self._port is None:
            raise PortUnavailable(self.port_path, "not open")
        if threading.get_ident() != self._owner:
            raise RuntimeError("a Bus is used only by the thread that opened it")
        try:
            yield self._port
        except (serial.SerialException, OSError, termios.error) as error:
            self.close()
            raise PortUnavailable(self.port_path, f"{operation}: {error}") from None

    def _groups(self) -> tuple[dynamixel_sdk.GroupSyncWrite, Protocol1BulkRead]:
        if self._sync is None or self._bulk is None:
            raise PortUnavailable(self.port_path, "not open")
        return self._sync, self._bulk

    def _check(self, operation: str, servo_id: int | None, result: int, error: int) -> None:
        if result != robotis_def.COMM_SUCCESS:
            raise CommError(servo_id, result, comm_name(result), operation)
        if error and servo_id is not None:
            raise ServoError(servo_id, error, error_names(error), operation)

    # -- single servos ----------------------------------------------------

    def ping(self, servo_id: int) -> int:
        """PING (and the SDK's READ of the model number).

        Returns:
            The model number.
        """
        with self._io("ping") as port:
            model, result, error = ping_model(self._ph, port, servo_id)
        self._check("ping", servo_id, result, error)
        return int(model)

    def read(self, servo_id: int, register: Register) -> int:
        """READ one register."""
        data = self.read_bytes(servo_id, register.address, register.size, register.name)
        return int.from_bytes(data, "little")

    def read_bytes(self, servo_id: int, address: int, length: int, what: str = "") -> bytes:
        """READ ``length`` bytes from ``address`` and wait for the status packet."""
        operation = f"read {what or address}"
        with self._io(operation) as port:
            data, result, error = read_exact(self._ph, port, servo_id, address, length)
        self._check(operation, servo_id, result, error)
        return data

    def write(self, servo_id: int, register: Register, value: int) -> None:
        """WRITE one register and wait for the status packet."""
        data = list(int(value).to_bytes(register.size, "little"))
        with self._io(f"write {register.name}") as port:
            result, error = self._ph.writeTxRx(
                port, servo_id, register.address, register.size, data
            )
        self._check(f"write {register.name}", servo_id, result, error)

    def set_torque(self, enabled: bool, servo_ids: Sequence[int] | None = None) -> None:
        """Torque Enable on some (default: all) servos, one WRITE each."""
        for servo_id in self._ids if servo_ids is None else servo_ids:
            self.write(servo_id, MX28.torque_enable, int(enabled))

    def setup(self, hold: Callable[[np.ndarray], np.ndarray] | None = None) -> BusReadout:
        """Take the bus: ping and check every servo, configure it, torque on.

        For each servo: model number (MX-28 = 29), Return Delay Time, Status
        Return Level 2, the voltage limits (the robot file's rated range, so
        a power dip raises the alarm, not only the factory's 6 V), Alarm
        Shutdown (:data:`JOINT_SHUTDOWN`, :data:`GRIPPER_SHUTDOWN`), P Gain
        (the robot file's: the grasp check's load follows it), angle limits = tick
        range (if enabled), goal = where it rests (so nothing jumps; the
        gripper's clamped to its range), a slow moving speed; Torque Limit
        (the joints' Max Torque, the gripper's fraction from the robot file);
        then Torque Enable. EEPROM is written only where it differs.

        Args:
            hold: The joints' goals that hold them where they rest [rad],
                from those angles (the driver's gravity compensation: a goal
                at the present position would let the arm sag).

        Returns:
            A first bulk read.

        Raises:
            JointOutsideRange: A joint rests outside its tick range.
            CommError, ServoError, ModelMismatch, PortUnavailable.
        """
        expected = self.robot.servo.model_number
        for spec in self.servos:
            model = self._again(self.ping, spec.servo_id)
            if model != expected:
                raise ModelMismatch(spec.servo_id, model, expected)
        for spec in self.servos:
            self._write_if_different(
                spec.servo_id, MX28.return_delay_time, self.options.return_delay_time
            )
            self._write_if_different(spec.servo_id, MX28.status_return_level, 2)
            for register, volts in ((MX28.min_voltage_limit, self.robot.servo.min_voltage_v),
                                    (MX28.max_voltage_limit, self.robot.servo.max_voltage_v)):
                self._write_if_different(spec.servo_id, register, round(volts / VOLTAGE_UNIT_V))
            self._write_if_different(spec.servo_id, MX28.shutdown, int(alarm_shutdown(spec.name)))
            if self.options.write_angle_limits:
                self._write_if_different(spec.servo_id, MX28.cw_angle_limit, spec.tick_min)
                self._write_if_different(spec.servo_id, MX28.ccw_angle_limit, spec.tick_max)
        presents = [self._again(self.read, spec.servo_id, MX28.present_position)
                    for spec in self.servos]
        joints = self.servos[:-1]  # servo_specs: the joints, then the gripper
        for spec, present in zip(joints, presents[:-1], strict=True):
            if not spec.tick_min <= present <= spec.tick_max:
                raise JointOutsideRange(spec.servo_id, spec.name, present, spec.tick_min,
                                        spec.tick_max)
        goals = [min(s.tick_max, max(s.tick_min, p)) for s, p in zip(self.servos, presents,
                                                                    strict=True)]
        if hold is not None:
            q = self.robot.from_ticks(np.array(presents[:-1]))
            goals[:-1] = [min(s.tick_max, max(s.tick_min, int(t))) for s, t in
                          zip(joints, self.robot.to_ticks(hold(q)), strict=True)]
        for spec, goal in zip(self.servos, goals, strict=True):
            self._write_if_different(spec.servo_id, MX28.p_gain, self.robot.servo.p_gain)
            speed = speed_units(self.options.setup_speed_rad_s)
            self._again(self.write, spec.servo_id, MX28.moving_speed, speed)
            self._again(self.write, spec.servo_id, MX28.goal_position, goal)
        # Torque Limit (RAM: the firmware copies Max Torque into it at power-on
        # and zeroes it on an alarm shutdown): Max Torque again for the joints,
        # the robot file's fraction for the gripper, whose grip then presses
        # under it without stalling into the overload alarm.
        gripper = self.robot.gripper
        for spec in self.servos:
            limit = (torque_limit_units(gripper.torque_limit)
                     if spec.servo_id == gripper.servo_id
                     else self._again(self.read, spec.servo_id, MX28.max_torque))
            self._write_if_different(spec.servo_id, MX28.torque_limit, limit)
        for spec in self.servos:
            self._again(self.write, spec.servo_id, MX28.torque_enable, 1)
        log.info("bus %s: %d servos ready", self.port_path, len(self.servos))
        return self._again(self.read_state)

    def _again(self, call: Callable[..., T], *args: Any) -> T:
        return again(self.options.setup_attempts, call, *args)

    def _write_if_different(self, servo_id: int, register: Register, value: int) -> None:
        if self._again(self.read, servo_id, register) != value:
            log.info("servo %d: %s := %d", servo_id, register.name, value)
            self._again(self.write, servo_id, register, value)

    # -- the cycle ---------------------------------------------------------

    def write_goals(self, goal_ticks: Sequence[int], speed_rad_s: Sequence[float]) -> None:
        """One SYNC_WRITE of goal position and moving speed to every servo.

        Args:
            goal_ticks: One goal per servo in bus order [tick].
            speed_rad_s: One speed cap per servo [rad/s] (0 is sent as the
                smallest cap, never as "no cap").

        Raises:
            TickLimitExceeded: A goal is outside its servo's range; nothing sent.
            PortUnavailable: The port failed.
        """
        if len(goal_ticks) != len(self.servos) or len(speed_rad_s) != len(self.servos):
            raise ValueError(f"need {len(self.servos)} goals and speeds")
        for spec, tick in zip(self.servos, goal_ticks, strict=True):
            if not spec.tick_min <= tick <= spec.tick_max:
                raise TickLimitExceeded(
                    spec.servo_id, tick, spec.tick_min, spec.tick_max, spec.name
                )
        with self._io("sync write"):
            sync = self._groups()[0]
            sync.clearParam()
            for spec, tick, speed in zip(self.servos, goal_ticks, speed_rad_s, strict=True):
                units = speed_units(speed)
                sync.addParam(spec.servo_id, [tick & 0xFF, tick >> 8, units & 0xFF, units >> 8])
            result = sync.txPacket()
        if result != robotis_def.COMM_SUCCESS:
            raise CommError(None, result, comm_name(result), "sync_write")

    def read_state(self, patient: bool = True) -> BusReadout:
        """One BULK_READ of present position, speed, load, voltage, temperature.

        Its reply timeout follows the measured reply times, and a reply that
        missed the previous read's timeout is looked for before this one is
        sent, so a late reply is told apart from a lost one (see
        :mod:`driver.replies`; :attr:`replies` counts both).

        Args:
            patient: Wait as long as the measured replies ask; False: the
                SDK's own timeout (braking after a fault must keep its
                control period, and nothing waits on the reply).

        Returns:
            Every servo's reading (error bits included, not raised).

        Raises:
            CommError: The first servo that did not answer (or garbled).
            PortUnavailable: The port failed.
        """
        with self._io("bulk read") as port:
            bulk = self._groups()[1]
            if self.replies.awaiting is not None:
                waiting = port.getBytesAvailable()
                if waiting and self.replies.settle(bytes(port.readPort(waiting))):
                    self.last_heard_s = time.monotonic()
            sent_s = time.monotonic()
            timeout_s = 0.0
            result = bulk.txPacket()
            if result == robotis_def.COMM_SUCCESS:
                self._sdk_timeout_s = port.packet_timeout / 1000.0  # as bulkReadTx set it
                timeout_s = (self.replies.timeout_s(self._sdk_timeout_s) if patient
                             else self._sdk_timeout_s)
                port.setPacketTimeoutMillis(1000.0 * timeout_s)
                result = bulk.rxPacket()
            heard_s = time.monotonic()
        if result == robotis_def.COMM_RX_TIMEOUT:
            self.replies.timed_out(bulk.failed_id, timeout_s)
        elif result == robotis_def.COMM_RX_CORRUPT:
            self.replies.was_garbled()
        if result != robotis_def.COMM_SUCCESS:
            raise CommError(bulk.failed_id, result, comm_name(result), "bulk_read")
        self.replies.replied(heard_s - sent_s)
        self.last_heard_s = heard_s
        readings = []
        for spec in self.servos:
            data = bytes(bulk.data_dict[spec.servo_id][0])
            readings.append(
                ServoReading(
                    servo_id=spec.servo_id,
                    position_tick=data[0] | data[1] << 8,
                    speed_rad_s=decode_signed_magnitude(data[2] | data[3] << 8) * SPEED_UNIT_RAD_S,
                    load=decode_signed_magnitude(data[4] | data[5] << 8) * LOAD_UNIT,
                    voltage_v=data[6] * VOLTAGE_UNIT_V,
                    temperature_c=float(data[7]),
                    error_bits=bulk.errors.get(spec.servo_id, 0),
                )
            )
        return BusReadout(heard_s, tuple(readings))

    def reply_counts(self) -> ReplyCounts:
        """What the bulk reads saw so far, with the next one's reply timeout."""
        return self.replies.counts(self._sdk_timeout_s)

    # -- units -------------------------------------------------------------

    def joint_positions(self, readout: BusReadout) -> np.ndarray:
        """Joint angles from a readout, shape (dof,) [rad]."""
        ticks = [readout.by_id(j.servo_id).position_tick for j in self.robot.joints]
        return self.robot.from_ticks(np.array(ticks))

    def joint_velocities(self, readout: BusReadout) -> np.ndarray:
        """Joint velocities from a readout, shape (dof,) [rad/s]."""
        return np.array(
            [j.tick_sign * readout.by_id(j.servo_id).speed_rad_s for j in self.robot.joints]
        )
