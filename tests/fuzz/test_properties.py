"""Property tests (hypothesis): any JSON, any bytes, reach only typed errors."""

from __future__ import annotations

import contextlib
import json

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from driver.bus_model import BusModel
from driver.protocol1 import MAX_LENGTH, PacketParser
from scenes.exceptions import ArmplanError
from transport.messages import SCHEMAS, parse_request

KINDS = ["plan_request", "ik_request", "map_request", "trajectory"]

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**63)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=20),
    lambda children: st.lists(children, max_size=6)
    | st.dictionaries(st.sampled_from(["version", "from", "to_cell", "to_joints", "pick",
                                       "place", "execute", "id", "position", "yaw", "cell",
                                       "t", "q", "qd", "qdd", "joint_names", "x"]),
                      children, max_size=6),
    max_leaves=30,
)

FAST = settings(max_examples=300, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


@FAST
@given(kind=st.sampled_from(KINDS), value=json_values)
def test_parse_request_any_json_is_a_dict_or_a_typed_error(kind, value):
    try:
        message = parse_request(kind, json.dumps(value).encode())
    except ArmplanError as error:
        assert error.code in {"malformed_request", "unsupported_version"}
    else:
        assert isinstance(message, dict)
        assert kind in SCHEMAS


@FAST
@given(kind=st.sampled_from(KINDS), data=st.binary(max_size=200))
def test_parse_request_any_bytes(kind, data):
    with contextlib.suppress(ArmplanError):
        parse_request(kind, data)


@FAST
@given(chunks=st.lists(st.binary(max_size=40), max_size=8))
def test_emulator_survives_any_byte_stream(chunks):
    model = BusModel({i: 2048 for i in range(1, 7)}, now_s=0.0)
    parser = PacketParser()
    for chunk in chunks:
        for packet in parser.feed(chunk):
            before = [bytes(s.memory[:36]) for s in model.servos]
            model.handle(packet, 0.0)
            if not packet.checksum_ok:
                assert [bytes(s.memory[:36]) for s in model.servos] == before
        assert parser.pending <= MAX_LENGTH + 4
