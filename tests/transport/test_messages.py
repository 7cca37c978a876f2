"""Message parsing: schemas, typed rejections, and fuzzed payloads."""

from __future__ import annotations

import contextlib
import json

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scenes.exceptions import ArmplanError
from transport.messages import (
    MAX_REQUEST_BYTES,
    SCHEMAS,
    MalformedRequest,
    RequestTooLarge,
    UnsupportedVersion,
    dumps,
    error_payload,
    parse_request,
)


@pytest.mark.parametrize(
    "body",
    [
        {"version": 1, "to_cell": [9, 9]},
        {"version": 1, "from": "current", "to_joints": [0, 1, 0, 0, 0]},
        {"version": 1, "from": [0, 1, 0, 0, 0], "pick": [2, 2], "place": [9, 9],
         "execute": True, "id": "job-1"},
    ],
)
def test_valid_plan_requests(body):
    assert parse_request("plan_request", json.dumps(body).encode()) == body


@pytest.mark.parametrize(
    ("payload", "error"),
    [
        (b"", MalformedRequest),
        (b"not json", MalformedRequest),
        (b"[1, 2]", MalformedRequest),
        (b'{"version": 1}', MalformedRequest),
        (b'{"version": 2, "to_cell": [1, 1]}', UnsupportedVersion),
        (b'{"version": "1", "to_cell": [1, 1]}', UnsupportedVersion),
        (b'{"to_cell": [1, 1]}', MalformedRequest),
        (b'{"version": 1, "to_cell": [1, 1], "pick": [2, 2], "place": [3, 3]}',
         MalformedRequest),
        (b'{"version": 1, "to_cell": [1, 1], "to_joints": [0, 0, 0, 0, 0]}', MalformedRequest),
        (b'{"version": 1, "pick": [2, 2]}', MalformedRequest),
        (b'{"version": 1, "to_cell": [1]}', MalformedRequest),
        (b'{"version": 1, "to_cell": [1.5, 2]}', MalformedRequest),
        (b'{"version": 1, "to_joints": [NaN, 0, 0, 0, 0]}', MalformedRequest),
        (b'{"version": 1, "to_joints": [Infinity, 0, 0, 0, 0]}', MalformedRequest),
        (b'{"version": 1, "to_cell": [1, 1], "speed": 3}', MalformedRequest),
        (b'{"version": 1, "from": "elsewhere", "to_cell": [1, 1]}', MalformedRequest),
        (b"\xff\xfe", MalformedRequest),
        (b" " * (MAX_REQUEST_BYTES + 1), RequestTooLarge),
    ],
)
def test_rejections_are_typed(payload, error):
    with pytest.raises(error) as info:
        parse_request("plan_request", payload)
    reply = json.loads(error_payload(info.value))
    assert reply["version"] == 1
    assert reply["error"]["code"] == info.value.code
    assert reply["error"]["message"]
    jsonschema.validate(reply, SCHEMAS["error"])


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4)
    | st.dictionaries(st.sampled_from(["version", "to_cell", "to_joints", "pick", "place",
                                       "from", "execute", "id", "x"]), children, max_size=5),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(["plan_request", "ik_request", "map_request", "trajectory"]), json_values)
def test_fuzzed_json_is_accepted_or_rejected_typed(kind, value):
    payload = json.dumps(value).encode()
    try:
        message = parse_request(kind, payload)
    except ArmplanError as error:
        assert error.code in {"malformed_request", "unsupported_version"}
    else:
        jsonschema.validate(message, SCHEMAS[kind])


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_fuzzed_bytes_never_crash(payload):
    with contextlib.suppress(ArmplanError):
        parse_request("plan_request", payload)


def test_error_for_an_internal_exception_has_no_traceback():
    reply = json.loads(error_payload(RuntimeError("boom")))
    assert reply["error"] == {"code": "internal", "message": "RuntimeError: boom", "detail": {}}


def test_replies_carry_no_non_finite_number():
    from transport.messages import dumps

    assert json.loads(dumps({"a": [1.0, float("inf")], "b": {"c": float("nan")}})) == {
        "a": [1.0, None], "b": {"c": None}}
    assert json.loads(dumps({"a": [1.5, 2]})) == {"a": [1.5, 2]}


def _long_trajectory(n: int = 800) -> dict:
    return {"version": 1, "joint_names": ["a", "b"], "t": [0.01 * k for k in range(n)],
            "q": [[0.0, 0.1]] * n, "qd": [[0.0, 0.0]] * n, "qdd": [[0.0, 0.0]] * n}


@pytest.mark.parametrize(("path", "value", "where"), [
    (("q", 500, 1), "x", "q/500/1"),
    (("qd", 799, 0), True, "qd/799/0"),
    (("t", 650), None, "t/650"),
    (("qdd", 3), [0.0] * 17, "qdd/3"),
    (("q", 10), [], "q/10"),
    (("t",), [0.0], "t"),
])
def test_a_bad_number_deep_in_a_trajectory_is_named(path, value, where):
    """The bulk arrays' quick check lets nothing through that the schema
    would refuse, and the error names the same entry."""
    from transport.messages import SCHEMAS, MalformedRequest, parse_request

    good = _long_trajectory()
    assert parse_request("trajectory", json.dumps(good).encode()) == good
    bad = json.loads(json.dumps(good))
    target = bad
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(MalformedRequest) as error:
        parse_request("trajectory", json.dumps(bad).encode())
    assert error.value.name == where
    # the full schema agrees that it is invalid
    assert not jsonschema.Draft202012Validator(SCHEMAS["trajectory"]).is_valid(bad)


def test_a_plan_request_without_one_goal_names_the_goal_fields() -> None:
    from transport.messages import MalformedRequest, parse_request

    for payload, named in ((b'{"version": 1}', "none"),
                           (b'{"version": 1, "to_cell": [9, 9], "to_joints": [0, 0, 0, 0, 0]}',
                            "to_cell, to_joints")):
        with pytest.raises(MalformedRequest) as error:
            parse_request("plan_request", payload)
        message = str(error.value)
        for field in ("to_cell", "to_joints", "pick + place", "place alone", "tasks"):
            assert field in message
        assert message.endswith(f"got {named}")


def test_execute_takes_a_whole_plan_reply_as_its_trajectory() -> None:
    import json as _json

    from transport.messages import parse_request

    trajectory = {"version": 1, "joint_names": ["a"], "t": [0.0, 0.1], "q": [[0.0], [0.0]],
                  "qd": [[0.0], [0.0]], "qdd": [[0.0], [0.0]]}
    reply = {"version": 1, "trajectory": trajectory, "world_revision": 3}
    assert parse_request("trajectory", _json.dumps(reply).encode()) == trajectory
    assert parse_request("trajectory", _json.dumps(trajectory).encode()) == trajectory


def test_dumps_writes_finite_json_from_numpy_and_python_values():
    import numpy as np

    message = {"version": 1, "inf": float("inf"), "nan": float("nan"), "q": np.array([0.5, -1.25]),
               "x": np.float64(0.1), "n": np.int64(3), "pair": (1, 2), "text": "é", 7: "seven"}
    assert json.loads(dumps(message)) == {"version": 1, "inf": None, "nan": None,
                                          "q": [0.5, -1.25], "x": 0.1, "n": 3, "pair": [1, 2],
                                          "text": "é", "7": "seven"}
    assert b" " not in dumps({"a": [1, 2], "b": {"c": 1}})  # compact


def test_the_fast_validators_accept_only_what_the_reference_accepts():
    # parse_request trusts jsonschema-rs when it accepts a message and asks
    # jsonschema otherwise: a message only the fast one accepts would get
    # through unchecked. Thousands of structure-aware mutations of valid
    # messages of every kind, both validators on each.
    import random

    from bench.fuzz import targets
    from bench.fuzz.gen import mutate_json
    from transport.messages import _VALIDATORS, _fast_accepts

    rng = random.Random(14)
    seeds = {"plan_request": targets.PLAN_SEEDS, "ik_request": targets.IK_SEEDS,
             "map_request": targets.MAP_SEEDS, "world_request": targets.WORLD_SEEDS,
             "trajectory": [targets.synthetic_trajectory((0.02, 0.0, -0.01, 0.0, 0.02),
                                                         duration_s=0.3, dt_s=0.05)]}
    seen = {kind: [0, 0] for kind in seeds}  # accepted by both, refused by both
    for kind, kind_seeds in seeds.items():
        for _ in range(1500):
            message = mutate_json(rng, rng.choice(kind_seeds))
            reference = _VALIDATORS[kind].is_valid(message)
            if _fast_accepts(kind, message):
                assert reference, (kind, message)
            seen[kind][0 if reference else 1] += 1
    # Both outcomes were exercised for every kind.
    assert all(accepted > 50 and refused > 50 for accepted, refused in seen.values()), seen
