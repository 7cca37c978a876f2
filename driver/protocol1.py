"""Dynamixel Protocol 1.0 on the wire: packet layout, checksum, error bits.

Shared by the emulator (which must parse what the SDK sends and answer in
kind) and by the tests (which inject hand-made packets). The driver itself
talks through dynamixel-sdk and uses only the names here.

Instruction packet: ``FF FF ID LEN INST P.. CHK``; status packet:
``FF FF ID LEN ERR P.. CHK``; ``LEN`` counts INST/ERR, the parameters and
CHK; ``CHK = ~(ID + LEN + INST + sum(P)) & 0xFF``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, IntFlag

__all__ = [
    "BROADCAST_ID",
    "ErrorBit",
    "Instruction",
    "Packet",
    "PacketParser",
    "checksum",
    "encode_instruction",
    "encode_status",
    "error_names",
]

BROADCAST_ID = 0xFE
HEADER = b"\xff\xff"
MAX_LENGTH = 250
"""Largest LEN byte accepted; the SDK's TXPACKET_MAX_LEN is 250 bytes in all."""


class Instruction(IntEnum):
    """Protocol 1.0 instruction codes (MX-28 has no SYNC_READ)."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    RESET = 0x06
    SYNC_WRITE = 0x83
    BULK_READ = 0x92


class ErrorBit(IntFlag):
    """Bits of a status packet's error byte."""

    INPUT_VOLTAGE = 1 << 0
    ANGLE_LIMIT = 1 << 1
    OVERHEATING = 1 << 2
    RANGE = 1 << 3
    CHECKSUM = 1 << 4
    OVERLOAD = 1 << 5
    INSTRUCTION = 1 << 6


_ERROR_NAMES = {
    ErrorBit.INPUT_VOLTAGE: "input_voltage",
    ErrorBit.ANGLE_LIMIT: "angle_limit",
    ErrorBit.OVERHEATING: "overheating",
    ErrorBit.RANGE: "range",
    ErrorBit.CHECKSUM: "checksum",
    ErrorBit.OVERLOAD: "overload",
    ErrorBit.INSTRUCTION: "instruction",
}


def error_names(error: int) -> tuple[str, ...]:
    """Names of the bits set in a status error byte, lowest bit first."""
    return tuple(name for bit, name in _ERROR_NAMES.items() if error & bit)


def checksum(body: bytes | bytearray) -> int:
    """Checksum of ``ID LEN INST/ERR P..`` (everything between header and CHK)."""
    return ~sum(body) & 0xFF


def _encode(servo_id: int, code: int, params: bytes | bytearray) -> bytes:
    body = bytes([servo_id, len(params) + 2, code]) + bytes(params)
    return HEADER + body + bytes([checksum(body)])


def encode_instruction(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete instruction packet."""
    return _encode(servo_id, instruction, params)


def encode_status(servo_id: int, error: int, params: bytes = b"") -> bytes:
    """A complete status packet."""
    return _encode(servo_id, error, params)


@dataclass(frozen=True)
class Packet:
    """One framed packet. ``code`` is INST for instructions, ERR for statuses.

    Attributes:
        servo_id: ID byte (0xFE = broadcast).
        code: Instruction or error byte.
        params: Parameter bytes.
        checksum_ok: Whether CHK matched.
        size: Bytes on the wire, header to checksum.
    """

    servo_id: int
    code: int
    params: bytes
    checksum_ok: bool
    size: int


class PacketParser:
    """Incremental framer: feed bytes as they come, take whole packets out.

    Garbage before a header is skipped, and so is a header whose ID is 0xFF
    (three 0xFF in a row: the first one was noise), as the servos do.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held waiting for the rest of a packet."""
        return len(self._buffer)

    def clear(self) -> None:
        """Drop a partial packet (a servo's receive timeout)."""
        self._buffer.clear()

    def feed(self, data: bytes) -> list[Packet]:
        """Add bytes; return every packet completed by them, in order."""
        self._buffer.extend(data)
        packets: list[Packet] = []
        buffer = self._buffer
        while True:
            start = buffer.find(HEADER)
            if start < 0:
                # keep a trailing 0xFF: it may be the first half of a header
                del buffer[: max(0, len(buffer) - 1)]
                if buffer and buffer[0] != 0xFF:
                    buffer.clear()
                return packets
            del buffer[:start]
            if len(buffer) < 4:
                return packets
            servo_id, length = buffer[2], buffer[3]
            if servo_id == 0xFF or length < 2 or length > MAX_LENGTH:
                del buffer[0]
                continue
            size = length + 4
            if len(buffer) < size:
                return packets
            body = bytes(buffer[2 : size - 1])
            packets.append(
                Packet(
                    servo_id=servo_id,
                    code=buffer[4],
                    params=bytes(buffer[5 : size - 1]),
                    checksum_ok=checksum(body) == buffer[size - 1],
                    size=size,
                )
            )
            del buffer[:size]
