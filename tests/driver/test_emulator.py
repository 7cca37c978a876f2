"""The emulator as the real SDK sees it over the pty: instructions, error
bits, status return level, return delay, motion, faults, the port vanishing."""

from __future__ import annotations

import itertools
import math
import os
import time

import dynamixel_sdk as sdk
import pytest
import serial

from driver.bus_model import BusModel
from driver.control_table import MX28
from driver.emulator import EmulatorConfig, PtyEmulator
from driver.emulator_process import EmulatorProcess
from driver.protocol1 import BROADCAST_ID, ErrorBit, Instruction, PacketParser, encode_instruction
from driver.sdk import set_latency_timer
from tests.driver.settings import TEST_LATENCY_MS

pytestmark = pytest.mark.timeout(30)

COMM_SUCCESS = sdk.COMM_SUCCESS
COMM_RX_TIMEOUT = sdk.COMM_RX_TIMEOUT


def _without_clock(registers: dict[str, int]) -> dict[str, int]:
    return {k: v for k, v in registers.items() if k != "realtime_tick"}


@pytest.fixture
def sdk_port(emulator: EmulatorProcess):
    set_latency_timer(TEST_LATENCY_MS)
    port = sdk.PortHandler(emulator.path)
    assert port.openPort()
    port.ser.timeout = 0.001  # as the Bus does: wait in select(), do not spin
    yield port, sdk.PacketHandler(1.0)
    port.closePort()


def test_ping_reports_model_29_on_every_id(sdk_port) -> None:
    port, ph = sdk_port
    for servo_id in range(1, 7):
        assert ph.ping(port, servo_id) == (29, COMM_SUCCESS, 0)
    assert ph.ping(port, 7)[1] == COMM_RX_TIMEOUT


def test_read_write_round_trip_and_defaults(sdk_port, emulator: EmulatorProcess) -> None:
    port, ph = sdk_port
    assert ph.read1ByteTxRx(port, 2, MX28.baud_rate.address) == (1, COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, MX28.return_delay_time.address)[0] == 250
    assert ph.write2ByteTxRx(port, 2, MX28.moving_speed.address, 300) == (COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 2, MX28.moving_speed.address) == (300, COMM_SUCCESS, 0)
    assert emulator.registers(2)["moving_speed"] == 300
    assert emulator.registers(3)["moving_speed"] == 0


def test_range_and_read_only_writes_set_bit_3_and_change_nothing(sdk_port, emulator) -> None:
    port, ph = sdk_port
    before = _without_clock(emulator.registers(1))
    assert ph.write1ByteTxRx(port, 1, MX28.torque_enable.address, 2) == (
        COMM_SUCCESS,
        ErrorBit.RANGE,
    )
    assert ph.write2ByteTxRx(port, 1, MX28.moving_speed.address, 1024)[1] == ErrorBit.RANGE
    assert ph.write2ByteTxRx(port, 1, MX28.present_position.address, 10)[1] == ErrorBit.RANGE
    assert ph.write2ByteTxRx(port, 1, MX28.model_number.address, 12)[1] == ErrorBit.RANGE
    assert _without_clock(emulator.registers(1)) == before


def test_goal_outside_angle_limits_sets_bit_1(sdk_port, emulator) -> None:
    port, ph = sdk_port
    assert ph.write2ByteTxRx(port, 4, MX28.ccw_angle_limit.address, 3000) == (COMM_SUCCESS, 0)
    goal = emulator.registers(4)["goal_position"]
    result, error = ph.write2ByteTxRx(port, 4, MX28.goal_position.address, 3001)
    assert (result, error) == (COMM_SUCCESS, ErrorBit.ANGLE_LIMIT)
    assert emulator.registers(4)["goal_position"] == goal
    # latched in later status packets until a valid goal comes
    assert ph.ping(port, 4)[2] == ErrorBit.ANGLE_LIMIT
    assert ph.write2ByteTxRx(port, 4, MX28.goal_position.address, 2999) == (COMM_SUCCESS, 0)


def test_bad_checksum_sets_bit_4_and_changes_nothing(emulator: EmulatorProcess) -> None:
    raw = serial.Serial(emulator.path, 1_000_000, timeout=0.2)
    try:
        packet = bytearray(encode_instruction(1, Instruction.WRITE, bytes([MX28.led.address, 1])))
        packet[-1] ^= 0x01
        raw.write(packet)
        reply = raw.read(6)
        (status,) = PacketParser().feed(reply)
        assert (status.servo_id, status.code, status.params) == (1, ErrorBit.CHECKSUM, b"")
        assert emulator.registers(1)["led"] == 0
        # broadcast with a bad checksum: silence
        packet = bytearray(encode_instruction(BROADCAST_ID, Instruction.WRITE, bytes([25, 1])))
        packet[-1] ^= 0x01
        raw.write(packet)
        assert raw.read(6) == b""
        assert emulator.counts()["bad_checksum"] == 2
        assert emulator.counts()["write"] == 0
    finally:
        raw.close()


def test_broadcast_writes_apply_to_all_and_get_no_reply(emulator: EmulatorProcess) -> None:
    raw = serial.Serial(emulator.path, 1_000_000, timeout=0.1)
    try:
        raw.write(encode_instruction(BROADCAST_ID, Instruction.WRITE, bytes([MX28.led.address, 1])))
        assert raw.read(6) == b""
        assert [emulator.registers(i)["led"] for i in range(1, 7)] == [1] * 6
        raw.write(encode_instruction(BROADCAST_ID, Instruction.PING))
        assert raw.read(6) == b""
    finally:
        raw.close()


def test_status_return_level_decides_who_answers(sdk_port) -> None:
    port, ph = sdk_port
    ph.write1ByteTxOnly(port, 5, MX28.status_return_level.address, 1)
    time.sleep(0.01)
    # level 1: READ and PING answer, WRITE does not
    assert ph.read1ByteTxRx(port, 5, MX28.status_return_level.address) == (1, COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 5, MX28.led.address, 1)[0] == COMM_RX_TIMEOUT
    assert ph.read1ByteTxRx(port, 5, MX28.led.address)[0] == 1
    ph.write1ByteTxOnly(port, 5, MX28.status_return_level.address, 0)
    time.sleep(0.01)
    assert ph.read1ByteTxRx(port, 5, MX28.led.address)[1] == COMM_RX_TIMEOUT
    # PING always answers (the SDK's ping() also READs the model number, so
    # send the bare instruction)
    _, result, _ = ph.txRxPacket(port, [0, 0, 5, 2, Instruction.PING, 0])
    assert result == COMM_SUCCESS


def test_return_delay_time_delays_the_reply(sdk_port) -> None:
    port, ph = sdk_port

    def ping_ms(n: int = 40) -> float:
        best = math.inf
        for _ in range(n):
            t0 = time.perf_counter()
            assert ph.read1ByteTxRx(port, 3, MX28.id.address)[1] == COMM_SUCCESS
            best = min(best, time.perf_counter() - t0)
        return best * 1e3

    slow = ping_ms()  # factory 250 = 500 us
    assert ph.write1ByteTxRx(port, 3, MX28.return_delay_time.address, 0) == (COMM_SUCCESS, 0)
    fast = ping_ms()
    assert slow - fast == pytest.approx(0.5, abs=0.25)


def test_reg_write_waits_for_action(sdk_port, emulator: EmulatorProcess) -> None:
    port, ph = sdk_port
    assert ph.regWriteTxRx(port, 2, MX28.led.address, 1, [1]) == (COMM_SUCCESS, 0)
    assert emulator.registers(2)["led"] == 0
    assert emulator.registers(2)["registered"] == 1
    assert ph.action(port, BROADCAST_ID) == COMM_SUCCESS
    time.sleep(0.01)
    assert emulator.registers(2)["led"] == 1
    assert emulator.registers(2)["registered"] == 0
    # ACTION with nothing registered: instruction error
    port.setPacketTimeoutMillis(20)
    assert ph.action(port, 2) == COMM_SUCCESS
    assert ph.ping(port, 2)[2] == 0


def test_sync_write_and_bulk_read_round_trip(sdk_port, emulator: EmulatorProcess) -> None:
    from driver.sdk import Protocol1BulkRead

    port, ph = sdk_port
    sync = sdk.GroupSyncWrite(port, ph, MX28.goal_position.address, 4)
    for servo_id in range(1, 7):
        assert sync.addParam(servo_id, [servo_id * 10, 2, 7, 0])  # goal 512 + 10 id, speed 7
    assert sync.txPacket() == COMM_SUCCESS
    time.sleep(0.01)
    for servo_id in range(1, 7):
        registers = emulator.registers(servo_id)
        assert registers["goal_position"] == 512 + servo_id * 10
        assert registers["moving_speed"] == 7
    bulk = Protocol1BulkRead(port, ph)
    for servo_id in range(1, 7):
        bulk.addParam(servo_id, MX28.model_number.address, 6)
    assert bulk.txRxPacket() == COMM_SUCCESS
    assert [bulk.getData(i, MX28.model_number.address, 2) for i in range(1, 7)] == [29] * 6
    assert [bulk.getData(i, MX28.id.address, 1) for i in range(1, 7)] == list(range(1, 7))
    counts = emulator.counts()
    assert (counts["sync_write"], counts["bulk_read"]) == (1, 1)


def test_motion_follows_moving_speed_with_finite_acceleration(emulator: EmulatorProcess) -> None:
    # 0.114 rpm per unit: 100 units = 1.194 rad/s = 778 ticks/s
    port = sdk.PortHandler(emulator.path)
    assert port.openPort()
    ph = sdk.PacketHandler(1.0)
    try:
        start = emulator.registers(1)["present_position"]
        ph.write2ByteTxRx(port, 1, MX28.moving_speed.address, 100)
        ph.write1ByteTxRx(port, 1, MX28.torque_enable.address, 1)
        t0 = time.monotonic()
        ph.write2ByteTxRx(port, 1, MX28.goal_position.address, start + 1000)
        time.sleep(0.5)
        state = emulator.state(1)
        elapsed = time.monotonic() - t0
        moved = state["present_position"] - start
        expected = 100 * 0.114 * 4096 / 60 * elapsed
        assert moved == pytest.approx(expected, rel=0.08)
        assert state["present_speed"] == pytest.approx(100, abs=2)
        assert state["moving"] == 1
        time.sleep(1.0)
        assert emulator.registers(1)["present_position"] == start + 1000
        assert emulator.registers(1)["moving"] == 0
    finally:
        port.closePort()


def test_speed_is_capped_at_no_load_speed_and_acceleration_is_finite() -> None:
    model = BusModel({1: 100}, now_s=0.0)
    servo = model.servo(1)
    servo.memory[MX28.torque_enable.address] = 1
    assert servo.write(MX28.goal_position.address, (4000).to_bytes(2, "little")) == 0
    speeds = []
    for k in range(1, 101):
        servo.advance(k * 0.005)
        speeds.append(servo.velocity_tick_s / (4096 / (2 * math.pi)))
    assert max(speeds) == pytest.approx(5.76, rel=1e-6)  # [rad/s]
    accelerations = [(b - a) / 0.005 for a, b in itertools.pairwise(speeds)]
    assert max(accelerations) <= 150.0 * 1.0001  # [rad/s^2]
    assert speeds[0] < 1.0  # not there in one step


def test_torque_off_servo_does_not_move(emulator: EmulatorProcess) -> None:
    port = sdk.PortHandler(emulator.path)
    assert port.openPort()
    try:
        ph = sdk.PacketHandler(1.0)
        start = emulator.registers(2)["present_position"]
        ph.write2ByteTxRx(port, 2, MX28.goal_position.address, start + 300)
        time.sleep(0.2)
        assert emulator.registers(2)["present_position"] == start
    finally:
        port.closePort()


def test_faults_silence_garble_overload_and_overheat(sdk_port, emulator: EmulatorProcess) -> None:
    port, ph = sdk_port
    emulator.set_silent(3)
    assert ph.ping(port, 3)[1] == COMM_RX_TIMEOUT
    emulator.set_silent(3, False)
    emulator.corrupt_replies(3, 1)
    assert ph.read1ByteTxRx(port, 3, MX28.id.address)[1] == sdk.COMM_RX_CORRUPT
    assert ph.read1ByteTxRx(port, 3, MX28.id.address)[1] == COMM_SUCCESS
    emulator.set_overload(4)
    assert ph.ping(port, 4)[2] == ErrorBit.OVERLOAD
    emulator.set_temperature(5, 85)
    _, _, error = ph.read1ByteTxRx(port, 5, MX28.present_temperature.address)
    assert error == ErrorBit.OVERHEATING
    assert ph.read1ByteTxRx(port, 5, MX28.present_temperature.address)[0] == 85
    emulator.set_voltage(6, 5.5)
    assert ph.ping(port, 6)[2] == ErrorBit.INPUT_VOLTAGE
    emulator.clear_faults()
    assert [ph.ping(port, i)[2] for i in range(3, 7)] == [0, 0, 0, 0]


def test_overload_shuts_torque_off(sdk_port, emulator: EmulatorProcess) -> None:
    port, ph = sdk_port
    ph.write1ByteTxRx(port, 2, MX28.torque_enable.address, 1)
    emulator.set_overload(2)
    time.sleep(0.01)
    assert emulator.registers(2)["torque_enable"] == 0  # Shutdown = 36 covers bit 5


def test_port_vanishes_and_reappears_behind_the_same_link(emulator: EmulatorProcess) -> None:
    link = emulator.path
    assert os.path.islink(link)
    raw = serial.Serial(link, 1_000_000, timeout=0.1)
    emulator.vanish()
    assert not os.path.exists(link)
    with pytest.raises(serial.SerialException):
        raw.write(encode_instruction(1, Instruction.PING))
        raw.read(6)
    raw.close()
    new_path = emulator.reappear()
    assert os.path.realpath(link) == new_path
    raw = serial.Serial(link, 1_000_000, timeout=0.2)
    try:
        raw.write(encode_instruction(1, Instruction.PING))
        assert len(raw.read(6)) == 6
    finally:
        raw.close()


def test_in_thread_emulator_has_the_same_api(robot) -> None:
    with PtyEmulator(EmulatorConfig(positions={1: 2048, 2: 2048})) as emulator:
        # the emulator thread shares the GIL with the SDK: be patient
        set_latency_timer(8)
        port = sdk.PortHandler(emulator.path)
        assert port.openPort()
        port.ser.timeout = 0.001
        ph = sdk.PacketHandler(1.0)
        assert ph.ping(port, 2) == (29, COMM_SUCCESS, 0)
        emulator.vanish()
        emulator.reappear()
        port.closePort()
        port = sdk.PortHandler(emulator.path)
        assert port.openPort()
        port.ser.timeout = 0.001
        assert ph.ping(port, 1) == (29, COMM_SUCCESS, 0)
        port.closePort()
        assert emulator.counts()["ping"] == 2


def _pressing_servo(goal: int, torque_limit: int):  # type: ignore[no-untyped-def]
    """A gripper servo at 512 closing on an object at 349 ticks (30 mm)."""
    model = BusModel({6: 512}, now_s=0.0)
    servo = model.servo(6)
    servo.memory[MX28.torque_enable.address] = 1
    assert servo.write(MX28.torque_limit.address, torque_limit.to_bytes(2, "little")) == 0
    servo.stop_below = 349.0
    assert servo.write(MX28.goal_position.address, goal.to_bytes(2, "little")) == 0
    return servo


def _load(servo) -> float:  # type: ignore[no-untyped-def]
    raw = servo.value(MX28.present_load)
    return (raw & 0x3FF) / 1000.0 * (-1.0 if raw & 0x400 else 1.0)


def test_an_object_stops_the_fingers_and_they_press_with_the_p_torque() -> None:
    servo = _pressing_servo(goal=314, torque_limit=307)  # 3 mm inside, limit 0.3
    for k in range(1, 201):
        servo.advance(k * 0.005)
    assert servo.position_tick == 349.0 and servo.velocity_tick_s == 0.0
    # KP = 32 / 8 = 4 on 35 ticks: 4 * 35 / 1024 of the maximum, toward closing
    assert _load(servo) == pytest.approx(-4 * 35 / 1024, abs=1e-3)
    assert not servo.overload and servo.value(MX28.torque_enable) == 1


def test_closing_to_zero_on_an_object_overloads_and_the_alarm_shuts_torque_off() -> None:
    servo = _pressing_servo(goal=0, torque_limit=307)  # the old close: tick 0
    for k in range(1, 81):  # 0.4 s: pressing at the limit, not yet an alarm
        servo.advance(k * 0.005)
    assert not servo.overload and _load(servo) == pytest.approx(-0.3, abs=2e-3)
    for k in range(81, 161):
        servo.advance(k * 0.005)
    assert servo.overload and servo.status_error() & ErrorBit.OVERLOAD
    assert servo.value(MX28.torque_enable) == 0 and servo.value(MX28.torque_limit) == 0
