"""Regression tests for the defects the fuzz runs found (docs/reliability.md).

Each was first written as ``xfail(strict=True)`` against the defect, then
fixed in the code; the tests now guard the fixes.
"""

from __future__ import annotations

import pytest

from bench.fuzz import targets
from driver.protocol1 import encode_status
from scenes.exceptions import ArmplanError
from transport.messages import error_payload, parse_request

HUGE = "1" + "0" * 400  # a JSON integer: Python keeps it exact, float() overflows


def _service():
    return targets._service(False)


def _loads(text: str) -> dict:
    """Parse without parse_request: the handlers must be typed on their own."""
    import json

    return json.loads(text)


def test_parse_request_rejects_integers_beyond_json_range():
    from transport.messages import MalformedRequest

    with pytest.raises(MalformedRequest):
        parse_request("plan_request", (
            '{"version": 1, "to_joints": [HUGE, 1.0, -0.5, 0.5, 0]}'.replace("HUGE", HUGE)
        ).encode())


def test_plan_huge_integer_joint_is_typed():
    request = _loads(
        '{"version": 1, "to_joints": [HUGE, 1.0, -0.5, 0.5, 0]}'.replace("HUGE", HUGE)
    )
    with pytest.raises(ArmplanError):
        _service()._plan(request)


def test_plan_huge_integer_start_is_typed():
    request = _loads(
        '{"version": 1, "from": [0, HUGE, 0, 0, 0], "to_cell": [9, 9]}'.replace("HUGE", HUGE)
    )
    with pytest.raises(ArmplanError):
        _service()._plan(request)


def test_ik_huge_integer_yaw_is_typed():
    request = _loads(
        '{"version": 1, "position": [0.2, 0.0, 0.065], "yaw": HUGE}'.replace("HUGE", HUGE)
    )
    with pytest.raises(ArmplanError):
        _service()._ik(request)


def test_ik_huge_integer_position_is_typed():
    request = _loads('{"version": 1, "position": [HUGE, 0.0, 0.065]}'.replace("HUGE", HUGE))
    with pytest.raises(ArmplanError):
        _service()._ik(request)


def _trajectory_text(replace: str, value: str) -> bytes:
    import json

    text = json.dumps(targets.synthetic_trajectory((0.01, 0, 0, 0, 0), 0.3, 0.1))
    assert replace in text
    return text.replace(replace, value, 1).encode()


def test_trajectory_huge_integer_sample_is_typed():
    from scenes.trajectory import Trajectory

    data = _loads(_trajectory_text('"t": [0.0', f'"t": [{HUGE}').decode())
    with pytest.raises(ArmplanError):
        Trajectory.from_json(data)


def test_trajectory_huge_integer_gripper_time_is_typed():
    from scenes.trajectory import Trajectory

    payload = _trajectory_text('"gripper": [{"t": ', f'"gripper": [{{"t": {HUGE}, "x": ')
    data = _loads(payload.decode())
    with pytest.raises(ArmplanError):
        Trajectory.from_json(data)


def test_error_reply_of_an_untyped_error_is_internal():
    """Why the OverflowErrors matter: a client gets ``internal`` (a bug), not a code."""
    import json

    body = json.loads(error_payload(OverflowError("int too large to convert to float")))
    assert body["error"]["code"] == "internal"


def _bus_with(replies: bytes):
    bus = targets._fake_bus()
    bus._port.rx = bytearray(replies)
    bus._port.is_using = False
    return bus


def test_ping_short_model_number_reply_is_typed():
    # PING's status, then the model-number READ answered by a status with no data
    bus = _bus_with(encode_status(1, 0x40) + encode_status(1, 0))
    with pytest.raises(ArmplanError):
        bus.ping(1)


def test_short_status_packet_is_not_data():
    from driver.exceptions import CommError

    short = encode_status(1, 0, bytes([0xC5]))  # one data byte where two were asked
    assert short == b"\xff\xff\x01\x03\x00\xc5\x36"
    bus = _bus_with(short)
    with pytest.raises(CommError):
        bus.read_bytes(1, 36, 2)


def test_short_status_packet_in_a_bulk_read_is_not_data():
    from driver.exceptions import CommError

    replies = b"".join(encode_status(i, 0, bytes(range(10, 18))) for i in range(1, 6))
    replies += encode_status(6, 0, bytes(range(10, 17)))  # 7 bytes
    bus = _bus_with(replies)
    with pytest.raises(CommError):
        bus.read_state()


def _executor_with_one_unexpected_error(monkeypatch, name: str):
    """An executor on the emulator whose ``driver.bus.<name>`` raises IndexError once."""
    import driver.bus
    from driver.emulator import EmulatorConfig
    from driver.emulator_process import EmulatorProcess
    from driver.executor import Executor, ExecutorOptions
    from transport.driver_cli import home_positions

    real = getattr(driver.bus, name)
    calls = {"n": 0}

    def once(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 1:  # e.g. the SDK indexing a reply too short (as ping did)
            raise IndexError("list index out of range")
        return real(*args, **kwargs)

    monkeypatch.setattr(driver.bus, name, once)
    robot = targets._robot()
    emulator = EmulatorProcess(EmulatorConfig(positions=home_positions(robot)))
    return Executor(robot, emulator.path, ExecutorOptions()), emulator, calls


def test_executor_survives_an_unexpected_error_during_setup(monkeypatch):
    import contextlib
    import time

    executor, emulator, calls = _executor_with_one_unexpected_error(monkeypatch, "ping_model")
    try:
        with contextlib.suppress(Exception):
            executor.start()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and executor.state().status.value != "idle":
            time.sleep(0.1)
        assert calls["n"] >= 1  # the injected error was reached
        assert executor.state().status.value == "idle"  # one bad reply, then retried
    finally:
        executor.close()
        emulator.stop()
