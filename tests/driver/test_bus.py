"""The bus layer on the real dynamixel-sdk against the emulator: the SDK's
Protocol 1.0 bulk-read defect and its workaround, latency, setup, one sync
write and one bulk read per cycle, error bits, tick limits, a lost port."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import dynamixel_sdk
import numpy as np
import pytest

from driver.bus import Bus, BusOptions
from driver.control_table import MX28
from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from driver.exceptions import (
    CommError,
    JointOutsideRange,
    ModelMismatch,
    PortUnavailable,
    ServoError,
    TickLimitExceeded,
)
from driver.sdk import Protocol1BulkRead, set_latency_timer
from scenes.model import Robot
from tests.driver.settings import TEST_BUS, TEST_LATENCY_MS
from transport.driver_cli import home_positions

pytestmark = pytest.mark.timeout(30)


@pytest.fixture
def emulator(robot: Robot, tmp_path: Path) -> Iterator[EmulatorProcess]:
    """Six MX-28 at home, without gravity: the bus itself, as it finds the
    servos (the sag under gravity and its compensation: test_gravity.py)."""
    config = EmulatorConfig(positions=home_positions(robot), link=str(tmp_path / "ttyDXL"),
                            gravity=None)
    process = EmulatorProcess(config)
    try:
        yield process
    finally:
        process.stop()


def _sdk_port(path: str) -> dynamixel_sdk.PortHandler:
    port = dynamixel_sdk.PortHandler(path)
    assert port.openPort()
    port.ser.timeout = 0.001
    return port


def test_stock_group_bulk_read_raises_type_error_before_sending(emulator: EmulatorProcess) -> None:
    """The defect is real in the installed SDK (4.1.0): if this test fails,
    the SDK was fixed and Protocol1BulkRead can go."""
    port = _sdk_port(emulator.path)
    try:
        bulk = dynamixel_sdk.GroupBulkRead(port, dynamixel_sdk.PacketHandler(1.0))
        for servo_id in range(1, 7):
            bulk.addParam(servo_id, MX28.present_position.address, 2)
        with pytest.raises(TypeError, match="bulkReadTx"):
            bulk.txRxPacket()
        assert emulator.counts()["bulk_read"] == 0  # nothing reached the bus
    finally:
        port.closePort()


def test_workaround_reads_every_servo_and_keeps_error_bytes(emulator: EmulatorProcess) -> None:
    set_latency_timer(TEST_LATENCY_MS)
    port = _sdk_port(emulator.path)
    try:
        emulator.set_overload(4)
        bulk = Protocol1BulkRead(port, dynamixel_sdk.PacketHandler(1.0))
        for servo_id in range(1, 7):
            bulk.addParam(servo_id, MX28.present_position.address, 2)
        assert bulk.txRxPacket() == dynamixel_sdk.COMM_SUCCESS
        positions = [bulk.getData(i, MX28.present_position.address, 2) for i in range(1, 7)]
        assert positions == [emulator.registers(i)["present_position"] for i in range(1, 7)]
        assert bulk.errors == {1: 0, 2: 0, 3: 0, 4: 32, 5: 0, 6: 0}
        assert emulator.counts()["bulk_read"] == 1
        # a silent servo is named, and silences those listed after it
        emulator.set_silent(3)
        assert bulk.txRxPacket() == dynamixel_sdk.COMM_RX_TIMEOUT
        assert bulk.failed_id == 3
    finally:
        port.closePort()


def test_latency_timer_is_read_from_the_port_handler_module() -> None:
    port = dynamixel_sdk.PortHandler("/dev/null")
    port.tx_time_per_byte = 0.01  # [ms] at 1 Mbps
    set_latency_timer(2)
    port.setPacketTimeout(6)
    assert port.packet_timeout == pytest.approx(6 * 0.01 + 2 * 2 + 2)
    dynamixel_sdk.LATENCY_TIMER = 100  # the package-level copy is never read
    port.setPacketTimeout(6)
    assert port.packet_timeout == pytest.approx(6.06)
    dynamixel_sdk.LATENCY_TIMER = 16


def test_lower_latency_timer_shortens_a_missing_reply(
    robot: Robot, emulator: EmulatorProcess
) -> None:
    emulator.set_silent(2)

    def ping_ms(latency_ms: float) -> float:
        bus = Bus(robot, emulator.path, BusOptions(latency_timer_ms=latency_ms))
        bus.open()
        try:
            t0 = time.perf_counter()
            with pytest.raises(CommError) as caught:
                bus.ping(2)
            assert caught.value.comm_name == "COMM_RX_TIMEOUT"
            return (time.perf_counter() - t0) * 1e3
        finally:
            bus.close()

    assert ping_ms(16.0) > 33.0  # the SDK default: 2 * 16 + 2 ms
    assert ping_ms(2.0) < 12.0


def test_setup_pings_configures_and_enables_torque(robot: Robot, emulator: EmulatorProcess) -> None:
    before = [emulator.registers(i) for i in range(1, 7)]
    assert {r["return_delay_time"] for r in before} == {250}
    bus = Bus(robot, emulator.path, TEST_BUS)
    bus.open()
    try:
        readout = bus.setup()
        for spec in bus.servos:
            registers = emulator.registers(spec.servo_id)
            assert registers["return_delay_time"] == 0
            assert registers["status_return_level"] == 2
            # the rated 10-14.8 V, not the factory's 6-16 V: a dip raises the alarm
            assert (registers["min_voltage_limit"], registers["max_voltage_limit"]) == (100, 148)
            # the gripper's overload keeps its torque (and the totem), the joints' cuts it
            assert registers["shutdown"] == (4 if spec.name == "gripper" else 36)
            assert registers["p_gain"] == robot.servo.p_gain
            assert registers["torque_enable"] == 1
            assert (registers["cw_angle_limit"], registers["ccw_angle_limit"]) == (
                spec.tick_min,
                spec.tick_max,
            )
            assert registers["goal_position"] == registers["present_position"]
        q = bus.joint_positions(readout)
        assert np.max(np.abs(q - robot.q_home)) < robot.rad_per_tick
        assert emulator.counts()["ping"] == 6
        # EEPROM written only where it differed: a second setup writes only
        # moving speed, goal and torque (18, plus any retry of a late reply)
        first = emulator.counts()["write"]
        bus.setup()
        second = emulator.counts()["write"] - first
        assert first >= 6 + 11 + 18  # return delay, angle limits (one was right), RAM
        assert 18 <= second < first - 6
    finally:
        bus.close()


def test_setup_refuses_a_joint_resting_outside_its_range(
    robot: Robot, emulator: EmulatorProcess
) -> None:
    """Torque on would drive it to the range's edge at once: refused, named,
    and no torque is turned on anywhere."""
    elbow = robot.joints[2]
    emulator.move_to(elbow.servo_id, elbow.tick_max + 40)
    bus = Bus(robot, emulator.path, TEST_BUS)
    bus.open()
    try:
        with pytest.raises(JointOutsideRange) as raised:
            bus.setup()
        assert (raised.value.joint, raised.value.tick) == ("elbow", elbow.tick_max + 40)
        assert "outside its range" in str(raised.value)
        assert [emulator.registers(i)["torque_enable"] for i in range(1, 7)] == [0] * 6
    finally:
        bus.close()


def test_setup_refuses_another_model(robot: Robot, emulator: EmulatorProcess) -> None:
    emulator.poke(4, "model_number", 12)  # an AX-12
    bus = Bus(robot, emulator.path, TEST_BUS)
    bus.open()
    try:
        with pytest.raises(ModelMismatch) as caught:
            bus.setup()
        assert (caught.value.servo_id, caught.value.model_number, caught.value.expected) == (
            4,
            12,
            29,
        )
        assert emulator.registers(1)["torque_enable"] == 0
    finally:
        bus.close()


def test_setup_names_a_missing_servo(robot: Robot, emulator: EmulatorProcess) -> None:
    emulator.set_silent(5)
    bus = Bus(robot, emulator.path, TEST_BUS)
    bus.open()
    try:
        with pytest.raises(CommError) as caught:
            bus.setup()
        assert caught.value.servo_id == 5
        assert caught.value.detail()["comm_name"] == "COMM_RX_TIMEOUT"
    finally:
        bus.close()


def test_one_sync_write_and_one_bulk_read_per_cycle(bus: Bus, emulator: EmulatorProcess) -> None:
    emulator.reset_counts()
    goals = [2100, 1700, 2400, 1400, 2000, 300]
    for _ in range(20):
        bus.write_goals(goals, [1.0] * 6)
        readout = bus.read_state()
    counts = emulator.counts()
    assert (counts["sync_write"], counts["bulk_read"], counts["packets"]) == (20, 20, 40)
    assert counts["write"] == counts["read"] == 0
    # 38 bytes of sync write + 25 of bulk read out, 6 x 14 bytes back
    assert counts["bytes_in"] == 20 * (38 + 25)
    assert counts["bytes_out"] == 20 * 6 * 14
    for spec, goal in zip(bus.servos, goals, strict=True):
        registers = emulator.registers(spec.servo_id)
        assert registers["goal_position"] == goal
        assert registers["moving_speed"] == round(1.0 / (0.114 * 2 * np.pi / 60))
    assert [r.voltage_v for r in readout.servos] == [12.0] * 6
    assert [r.temperature_c for r in readout.servos] == [32.0] * 6


def test_goal_outside_tick_range_is_refused_before_sending(
    bus: Bus, emulator: EmulatorProcess
) -> None:
    emulator.reset_counts()
    goals = [2048, 1707, 2389, 1365, 2048, 512]
    goals[1] = 824  # shoulder's tick_min is 825
    with pytest.raises(TickLimitExceeded) as caught:
        bus.write_goals(goals, [1.0] * 6)
    assert (caught.value.servo_id, caught.value.tick, caught.value.tick_min) == (2, 824, 825)
    goals[1], goals[5] = 1707, 513  # gripper: [0, 512]
    with pytest.raises(TickLimitExceeded):
        bus.write_goals(goals, [1.0] * 6)
    assert emulator.counts()["sync_write"] == 0


def test_readout_decodes_speed_load_and_error_bits(
    bus: Bus, emulator: EmulatorProcess, robot: Robot
) -> None:
    start = bus.read_state().by_id(1).position_tick
    bus.write_goals([start + 800, 1707, 2389, 1365, 2048, 512], [1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    time.sleep(0.3)
    reading = bus.read_state().by_id(1)
    assert reading.speed_rad_s == pytest.approx(1.0, abs=0.03)  # capped by moving speed
    assert reading.position_tick > start + 100
    emulator.set_overload(2)
    emulator.set_temperature(3, 90)
    readout = bus.read_state()
    assert readout.by_id(2).errors == ("overload",)
    assert readout.by_id(3).errors == ("overheating",)
    assert readout.by_id(3).temperature_c == 90.0
    with pytest.raises(ServoError) as caught:
        bus.ping(2)
    assert caught.value.errors == ("overload",) and caught.value.servo_id == 2


def test_vanished_port_raises_and_reopens(bus: Bus, emulator: EmulatorProcess) -> None:
    emulator.vanish()
    with pytest.raises(PortUnavailable):
        bus.read_state()
    assert not bus.is_open
    with pytest.raises(PortUnavailable):
        bus.open()
    emulator.reappear()
    bus.open()
    assert bus.read_state().by_id(1).position_tick == emulator.registers(1)["present_position"]


def test_bus_refuses_a_second_thread(bus: Bus) -> None:
    errors: list[BaseException] = []

    def other() -> None:
        try:
            bus.read_state()
        except RuntimeError as error:
            errors.append(error)

    thread = threading.Thread(target=other)
    thread.start()
    thread.join(5)
    assert len(errors) == 1 and "thread" in str(errors[0])
