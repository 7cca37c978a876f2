"""The MX-28 control table on Protocol 1.0 (ROBOTIS e-manual), and its units.

Addresses and factory defaults of the EEPROM area (0-23, kept over power
cycles) and of the RAM area (24-73). Two-byte values are little-endian.
The driver names addresses through :data:`MX28`; the emulator builds each
servo's memory from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "MX28",
    "MX28_MODEL_NUMBER",
    "TABLE_SIZE",
    "Register",
    "decode_signed_magnitude",
    "factory_table",
]

MX28_MODEL_NUMBER = 29
TABLE_SIZE = 74
"""Bytes of the table: addresses 0 to 73 (Goal Acceleration)."""

SPEED_UNIT_RAD_S = 0.114 * 2.0 * math.pi / 60.0
"""Moving/Present Speed unit: 0.114 rpm [rad/s]."""
LOAD_UNIT = 0.001
"""Present Load unit: 0.1 % of the maximum torque [fraction]."""
VOLTAGE_UNIT_V = 0.1
"""Present Voltage and voltage limits unit [V]."""
RETURN_DELAY_UNIT_S = 2e-6
"""Return Delay Time unit [s]."""
ACCELERATION_UNIT_RAD_S2 = math.radians(8.583)
"""Goal Acceleration unit: 8.583 deg/s^2 [rad/s^2]."""


@dataclass(frozen=True)
class Register:
    """One field of the control table.

    Attributes:
        name: snake_case name (``goal_position``).
        address: First byte.
        size: 1 or 2 bytes.
        writable: False for read-only fields.
        default: Factory value (None: set by the servo at power-on).
        lo: Smallest value a WRITE may set.
        hi: Largest value a WRITE may set.
        signed: Two's complement (Multi Turn Offset only).
    """

    name: str
    address: int
    size: int
    writable: bool
    default: int | None
    lo: int = 0
    hi: int = 0
    signed: bool = False

    @property
    def eeprom(self) -> bool:
        return self.address < 24


def _rw(name: str, address: int, size: int, default: int | None, lo: int, hi: int) -> Register:
    return Register(name, address, size, True, default, lo, hi)


def _ro(name: str, address: int, size: int, default: int | None = 0) -> Register:
    return Register(name, address, size, False, default)


_REGISTERS = (
    # EEPROM
    _ro("model_number", 0, 2, MX28_MODEL_NUMBER),
    _ro("firmware_version", 2, 1, 36),
    _rw("id", 3, 1, 1, 0, 252),
    _rw("baud_rate", 4, 1, 34, 0, 254),
    _rw("return_delay_time", 5, 1, 250, 0, 254),
    _rw("cw_angle_limit", 6, 2, 0, 0, 4095),
    _rw("ccw_angle_limit", 8, 2, 4095, 0, 4095),
    _rw("temperature_limit", 11, 1, 80, 0, 99),
    _rw("min_voltage_limit", 12, 1, 60, 50, 160),
    _rw("max_voltage_limit", 13, 1, 160, 50, 160),
    _rw("max_torque", 14, 2, 1023, 0, 1023),
    _rw("status_return_level", 16, 1, 2, 0, 2),
    _rw("alarm_led", 17, 1, 36, 0, 127),
    _rw("shutdown", 18, 1, 36, 0, 127),
    Register("multi_turn_offset", 20, 2, True, 0, -24576, 24576, signed=True),
    _rw("resolution_divider", 22, 1, 1, 1, 4),
    # RAM
    _rw("torque_enable", 24, 1, 0, 0, 1),
    _rw("led", 25, 1, 0, 0, 1),
    _rw("d_gain", 26, 1, 0, 0, 254),
    _rw("i_gain", 27, 1, 0, 0, 254),
    _rw("p_gain", 28, 1, 32, 0, 254),
    _rw("goal_position", 30, 2, None, 0, 4095),
    _rw("moving_speed", 32, 2, 0, 0, 1023),
    _rw("torque_limit", 34, 2, None, 0, 1023),
    _ro("present_position", 36, 2, None),
    _ro("present_speed", 38, 2),
    _ro("present_load", 40, 2),
    _ro("present_voltage", 42, 1, 120),
    _ro("present_temperature", 43, 1, 32),
    _ro("registered", 44, 1),
    _ro("moving", 46, 1),
    _rw("lock", 47, 1, 0, 0, 1),
    _rw("punch", 48, 2, 0, 0, 1023),
    _ro("realtime_tick", 50, 2),
    _rw("goal_acceleration", 73, 1, 0, 0, 254),
)


class _Table:
    """Registers by attribute name (``MX28.goal_position.address``)."""

    def __init__(self, registers: tuple[Register, ...]) -> None:
        self.registers = registers
        self._by_name = {r.name: r for r in registers}
        for register in registers:
            setattr(self, register.name, register)  # plain attribute: fast
        self._by_address: dict[int, Register] = {}
        for register in registers:
            for offset in range(register.size):
                self._by_address[register.address + offset] = register

    def __getattr__(self, name: str) -> Register:
        try:
            return self.__dict__["_by_name"][name]
        except KeyError:
            raise AttributeError(name) from None

    def at(self, address: int) -> Register | None:
        """The register covering a byte address (None for a reserved byte)."""
        return self._by_address.get(address)


MX28 = _Table(_REGISTERS)


def factory_table(present_position: int = 2048) -> bytearray:
    """A servo's memory as shipped, standing at ``present_position`` [tick]."""
    memory = bytearray(TABLE_SIZE)
    for register in MX28.registers:
        if register.name in ("goal_position", "present_position"):
            value = present_position
        elif register.name == "torque_limit":
            value = MX28.max_torque.default or 0
        else:
            value = register.default or 0
        memory[register.address : register.address + register.size] = (value & 0xFFFF).to_bytes(
            register.size, "little"
        )
    return memory


def decode_signed_magnitude(raw: int) -> int:
    """Present Speed / Present Load: bit 10 is the direction (set = CW).

    Returns:
        The magnitude, negative for CW (the direction of decreasing ticks).
    """
    magnitude = raw & 0x3FF
    return -magnitude if raw & 0x400 else magnitude
