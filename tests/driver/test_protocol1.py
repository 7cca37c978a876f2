"""Packet framing and checksums of Protocol 1.0, and the control table."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driver.bus_model import BusModel
from driver.control_table import MX28, TABLE_SIZE, decode_signed_magnitude, factory_table
from driver.protocol1 import (
    ErrorBit,
    Instruction,
    PacketParser,
    checksum,
    encode_instruction,
    encode_status,
    error_names,
)

pytestmark = pytest.mark.timeout(30)


def test_ping_packet_matches_the_e_manual() -> None:
    # e-manual example: PING to ID 1 is FF FF 01 02 01 FB
    assert encode_instruction(1, Instruction.PING) == bytes.fromhex("ffff010201fb")
    # READ of 1 byte at 0x2B from ID 1: FF FF 01 04 02 2B 01 CC
    assert encode_instruction(1, Instruction.READ, bytes([0x2B, 1])) == bytes.fromhex(
        "ffff0104022b01cc"
    )


def test_checksum_is_inverted_low_byte_of_the_sum() -> None:
    assert checksum(bytes([1, 2, 1])) == 0xFB
    assert checksum(bytes([0xFE, 0x04, 0x03, 0x18, 0x01])) == (~(0xFE + 4 + 3 + 0x18 + 1)) & 0xFF


params = st.binary(min_size=0, max_size=40)
ids = st.integers(min_value=0, max_value=0xFE)
codes = st.integers(min_value=0, max_value=0xFF)


@settings(max_examples=200, deadline=None)
@given(ids, codes, params, st.binary(max_size=12), st.integers(min_value=1, max_value=7))
def test_packets_survive_noise_and_any_chunking(
    servo_id: int, code: int, payload: bytes, noise: bytes, chunk: int
) -> None:
    packet = encode_instruction(servo_id, code, payload)
    stream = noise.replace(b"\xff", b"\x00") + packet + encode_status(3, 0, b"\x01\x02")
    parser = PacketParser()
    out = []
    for start in range(0, len(stream), chunk):
        out += parser.feed(stream[start : start + chunk])
    assert [(p.servo_id, p.code, p.params, p.checksum_ok) for p in out] == [
        (servo_id, code, payload, True),
        (3, 0, b"\x01\x02", True),
    ]
    assert out[0].size == len(packet)


@given(ids, codes, params, st.integers(min_value=1, max_value=255))
def test_any_flipped_checksum_is_detected(
    servo_id: int, code: int, payload: bytes, flip: int
) -> None:
    packet = bytearray(encode_instruction(servo_id, code, payload))
    packet[-1] ^= flip
    (parsed,) = PacketParser().feed(bytes(packet))
    assert not parsed.checksum_ok


def test_a_third_ff_is_treated_as_noise() -> None:
    (parsed,) = PacketParser().feed(b"\xff" + encode_instruction(2, Instruction.PING))
    assert parsed.servo_id == 2 and parsed.checksum_ok


def test_error_names_follow_the_bit_order() -> None:
    assert error_names(0) == ()
    assert error_names(ErrorBit.OVERLOAD | ErrorBit.INPUT_VOLTAGE) == ("input_voltage", "overload")
    assert error_names(0x7F)[2] == "overheating"


def test_factory_table_holds_the_e_manual_defaults() -> None:
    memory = factory_table(1234)
    assert len(memory) == TABLE_SIZE == 74

    def value(name: str) -> int:
        r = getattr(MX28, name)
        return int.from_bytes(memory[r.address : r.address + r.size], "little")

    assert value("model_number") == 29
    assert value("baud_rate") == 34  # 57600 bps from the factory
    assert value("return_delay_time") == 250  # 500 us
    assert (value("cw_angle_limit"), value("ccw_angle_limit")) == (0, 4095)
    assert value("status_return_level") == 2
    assert value("torque_enable") == 0
    assert value("p_gain") == 32
    assert value("goal_position") == value("present_position") == 1234
    assert value("torque_limit") == value("max_torque") == 1023
    assert MX28.goal_acceleration.address == 73
    assert MX28.present_temperature.address == 43


@pytest.mark.parametrize(
    ("raw", "value"), [(0, 0), (100, 100), (1024, 0), (1124, -100), (2047, -1023)]
)
def test_speed_and_load_direction_bit(raw: int, value: int) -> None:
    assert decode_signed_magnitude(raw) == value


def test_reset_restores_the_factory_table_id_and_baud_included() -> None:
    model = BusModel({3: 1000}, now_s=0.0)
    (packet,) = PacketParser().feed(encode_instruction(3, Instruction.WRITE, bytes([5, 0])))
    model.handle(packet, 0.01)
    assert model.servo(3).value(MX28.return_delay_time) == 0
    (packet,) = PacketParser().feed(encode_instruction(3, Instruction.RESET))
    (reply,) = model.handle(packet, 0.02)
    assert reply[0][2] == 3  # answered under its old ID
    servo = model.servos[0]
    assert (servo.servo_id, servo.value(MX28.baud_rate), servo.value(MX28.return_delay_time)) == (
        1,
        34,
        250,
    )
    assert servo.value(MX28.present_position) == 1000
    assert model.counts()["reset"] == 1
