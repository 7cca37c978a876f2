"""Regression tests for the defects the fuzz runs found (docs/reliability.md).

Each is marked ``xfail(strict=True)`` until its owner fixes the code: then
it passes, strict xfail turns that into a failure, and the marker goes.
"""

from __future__ import annotations

import pytest

from bench.fuzz import targets
from driver.protocol1 import encode_status
from planner.exceptions import ArmplanError
from transport.messages import error_payload, parse_request

HUGE = "1" + "0" * 400  # a JSON integer: Python keeps it exact, float() overflows


def _service():
    return targets._service(False)


@pytest.mark.xfail(strict=True, reason="planner/model.py:176 validate_configuration catches "
                   "TypeError/ValueError, not the OverflowError of float(10**400)")
def test_plan_huge_integer_joint_is_typed():
    request = parse_request("plan_request", (
        '{"version": 1, "to_joints": [HUGE, 1.0, -0.5, 0.5, 0]}'.replace("HUGE", HUGE)
    ).encode())
    with pytest.raises(ArmplanError):
        _service()._plan(request)


@pytest.mark.xfail(strict=True, reason="planner/model.py:176 (via PlannerService._start): "
                   "OverflowError on a huge integer in 'from'")
def test_plan_huge_integer_start_is_typed():
    request = parse_request("plan_request", (
        '{"version": 1, "from": [0, HUGE, 0, 0, 0], "to_cell": [9, 9]}'.replace("HUGE", HUGE)
    ).encode())
    with pytest.raises(ArmplanError):
        _service()._plan(request)


@pytest.mark.xfail(strict=True, reason="planner/kinematics.py:209 tool_down_rotation: "
                   "OverflowError on a huge integer yaw")
def test_ik_huge_integer_yaw_is_typed():
    request = parse_request("ik_request", (
        '{"version": 1, "position": [0.2, 0.0, 0.065], "yaw": HUGE}'.replace("HUGE", HUGE)
    ).encode())
    with pytest.raises(ArmplanError):
        _service()._ik(request)


@pytest.mark.xfail(strict=True, reason="transport/planner_service.py:293 "
                   "np.array(position, dtype=float): OverflowError on a huge integer")
def test_ik_huge_integer_position_is_typed():
    request = parse_request("ik_request", (
        '{"version": 1, "position": [HUGE, 0.0, 0.065]}'.replace("HUGE", HUGE)
    ).encode())
    with pytest.raises(ArmplanError):
        _service()._ik(request)


def _trajectory_text(replace: str, value: str) -> bytes:
    import json

    text = json.dumps(targets.synthetic_trajectory((0.01, 0, 0, 0, 0), 0.3, 0.1))
    assert replace in text
    return text.replace(replace, value, 1).encode()


@pytest.mark.xfail(strict=True, reason="planner/trajectory.py:165 _array catches "
                   "TypeError/ValueError, not OverflowError: the driver's execute "
                   "answers 'internal'")
def test_trajectory_huge_integer_sample_is_typed():
    from planner.trajectory import Trajectory

    data = parse_request("trajectory", _trajectory_text('"t": [0.0', f'"t": [{HUGE}'))
    with pytest.raises(ArmplanError):
        Trajectory.from_json(data)


@pytest.mark.xfail(strict=True, reason="planner/trajectory.py:157 _finite_number: "
                   "math.isfinite(10**400) raises OverflowError (gripper event time)")
def test_trajectory_huge_integer_gripper_time_is_typed():
    from planner.trajectory import Trajectory

    payload = _trajectory_text('"gripper": [{"t": ', f'"gripper": [{{"t": {HUGE}, "x": ')
    data = parse_request("trajectory", payload)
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


@pytest.mark.xfail(strict=True, reason="driver/bus.py:275 Bus.ping: dynamixel-sdk's ping "
                   "indexes data_read[1] (protocol1_packet_handler.py:258) and raises "
                   "IndexError when the model-number reply holds fewer than 2 bytes; "
                   "Executor._recover catches only BusError")
def test_ping_short_model_number_reply_is_typed():
    # PING's status, then the model-number READ answered by a status with no data
    bus = _bus_with(encode_status(1, 0x40) + encode_status(1, 0))
    with pytest.raises(ArmplanError):
        bus.ping(1)


@pytest.mark.xfail(strict=True, reason="driver/bus.py:290 read_bytes (and driver/sdk.py:78 "
                   "Protocol1BulkRead.rxPacket) compare len(data) with the length asked, but "
                   "the SDK slices past the parameters: a valid status packet one byte short "
                   "returns its checksum byte as data")
def test_short_status_packet_is_not_data():
    from driver.exceptions import CommError

    short = encode_status(1, 0, bytes([0xC5]))  # one data byte where two were asked
    assert short == b"\xff\xff\x01\x03\x00\xc5\x36"
    bus = _bus_with(short)
    with pytest.raises(CommError):
        bus.read_bytes(1, 36, 2)


@pytest.mark.xfail(strict=True, reason="driver/sdk.py:78 Protocol1BulkRead.rxPacket: a "
                   "servo's status with 7 of the 8 bytes is accepted, its checksum read as "
                   "the present temperature")
def test_short_status_packet_in_a_bulk_read_is_not_data():
    from driver.exceptions import CommError

    replies = b"".join(encode_status(i, 0, bytes(range(10, 18))) for i in range(1, 6))
    replies += encode_status(6, 0, bytes(range(10, 17)))  # 7 bytes
    bus = _bus_with(replies)
    with pytest.raises(CommError):
        bus.read_state()
