"""Hostile input is cheap: every request over a limit is refused, typed,
before it is parsed; every request under the limits reaches the schemas
bounded; world totems whose numbers overflow are named.

The bounds are asserted on the work itself (what the parser and the
reference validator are given), not on the clock: the payloads are those
``bench/bench_hostile.py`` measures, just under and just over each limit.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

import orjson
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench import bench_hostile as hostile
from scenes.exceptions import ArmplanError, InvalidWorld
from scenes.world import World
from transport import messages
from transport.messages import (
    LIMITS,
    MalformedRequest,
    RequestTooLarge,
    UnsupportedVersion,
    error_payload,
    parse_request,
)
from transport.world_store import WorldStore

SMALL = LIMITS["plan_request"]
TRAJECTORY = LIMITS["trajectory"]


def _values(value: Any) -> int:
    """Array entries and object members at every level (recursive: test data only)."""
    if isinstance(value, dict):
        return len(value) + sum(_values(v) for v in value.values())
    if isinstance(value, list):
        return len(value) + sum(_values(v) for v in value)
    return 0


def _depth(value: Any) -> int:
    if isinstance(value, dict):
        return 1 + max(map(_depth, value.values()), default=0)
    if isinstance(value, list):
        return 1 + max(map(_depth, value), default=0)
    return 0


class _Watched:
    """A reference validator that records what it is asked to walk."""

    def __init__(self, validator: Any, seen: list[Any]) -> None:
        self._validator, self._seen = validator, seen

    def iter_errors(self, instance: Any):  # type: ignore[no-untyped-def]
        self._seen.append(instance)
        return self._validator.iter_errors(instance)


@pytest.fixture
def watched(monkeypatch) -> dict[str, list[Any]]:
    """What the reference validators and the parser were given, by call."""
    seen: dict[str, list[Any]] = {"schema": [], "parsed": []}
    for kind, validator in list(messages._VALIDATORS.items()):
        monkeypatch.setitem(messages._VALIDATORS, kind, _Watched(validator, seen["schema"]))
    loads = orjson.loads

    def watched_loads(data: bytes) -> Any:
        seen["parsed"].append(len(data))
        return loads(data)

    monkeypatch.setattr(messages.orjson, "loads", watched_loads)
    return seen


@pytest.mark.parametrize("case", hostile.CASES, ids=[c.name for c in hostile.CASES])
def test_every_hostile_request_is_refused_typed_and_bounded(case, watched):
    payload = case.build()
    limits = LIMITS[case.kind]
    started = time.process_time()
    try:
        parse_request(case.kind, payload)
    except ArmplanError as error:
        code, measure = error.code, getattr(error, "measure", None)
        reply = json.loads(error_payload(error))["error"]
        assert reply["code"] == code and len(reply["message"]) < 1000
    else:
        code = measure = None
    spent_s = time.process_time() - started
    assert code == case.code
    if code == "request_too_large" and (case.kind, measure) != ("trajectory", "values"):
        assert watched["parsed"] == []  # refused on its bytes, never parsed
    for instance in watched["schema"]:  # the reference walked a bounded message
        assert _values(instance) <= limits.max_values
        assert _depth(instance) <= limits.max_depth
        if case.kind == "trajectory" and isinstance(instance, dict):
            assert all(len(instance.get(k, [])) <= 2 for k in ("t", "q", "qd", "qdd"))
    assert spent_s < 10.0  # generous: the point is the bounds above (was 58 s)


@pytest.mark.parametrize(("payload", "measure", "size", "limit"), [
    (hostile.padded(b'{"version":1,"to_cell":[9,9]}', SMALL.max_bytes + 1), "bytes",
     SMALL.max_bytes + 1, SMALL.max_bytes),
    (hostile.nested(SMALL.max_depth + 1), "depth", SMALL.max_depth + 1, SMALL.max_depth),
    (hostile.nested(10_000), "depth", 10_000, SMALL.max_depth),
    (hostile.to_joints(SMALL.max_values - 2), "values", SMALL.max_values + 1, SMALL.max_values),
    (hostile.to_joints(900_000, 0.123456789), "bytes", 10_800_027, SMALL.max_bytes),
])
def test_too_large_names_the_limit_the_size_and_the_limit(payload, measure, size, limit):
    """The 10.8 MB to_joints took 5 s to word, and 10,000 deep was internal:
    RecursionError."""
    with pytest.raises(RequestTooLarge) as error:
        parse_request("plan_request", payload)
    assert error.value.detail() == {"measure": measure, "size": size, "limit": limit}
    assert json.loads(error_payload(error.value))["error"]["code"] == "request_too_large"


def test_a_request_just_under_each_limit_reaches_the_schema(watched):
    """Only the schema refuses them (one past each is request_too_large,
    above), and it walks what the limits allow."""
    at_limit = [
        hostile.padded(b'{"version":1,"to_cell":[9,9]}', SMALL.max_bytes),
        hostile.nested(SMALL.max_depth),
        hostile.to_joints(SMALL.max_values - 3),
    ]
    assert len(at_limit[0]) == SMALL.max_bytes
    assert parse_request("plan_request", at_limit[0]) == {"version": 1, "to_cell": [9, 9]}
    for payload in at_limit[1:]:
        with pytest.raises(MalformedRequest) as error:
            parse_request("plan_request", payload)
        assert error.value.name.startswith("to_joints")
    # the watch sees the walks: the longest is the values limit's (less the root)
    assert max(map(_values, watched["schema"])) == SMALL.max_values - 1
    assert max(map(_depth, watched["schema"])) == SMALL.max_depth


def test_the_largest_valid_requests_fit_the_limits():
    world = hostile.world(80)
    assert len(orjson.loads(world)["totems"]) == 80
    assert len(parse_request("world_request", world)["totems"]) == 80
    trajectory = hostile.trajectory(30_000)  # 5 minutes at 100 Hz
    assert parse_request("trajectory", orjson.dumps(trajectory)) == trajectory
    tasks = {"version": 1, "from": [0.123456789012345] * 16,
             "tasks": [{"pick": "t" * 32, "place": [9, 9]}] * 64}
    assert parse_request("plan_request", orjson.dumps(tasks, option=orjson.OPT_INDENT_2)) == tasks


def test_the_first_bad_entry_of_a_16_mib_trajectory_is_named(watched):
    rows = hostile.rows_under(TRAJECTORY.max_bytes, 16)
    for key, where in (("qdd", f"qdd/{rows - 1}/15"), ("t", f"t/{rows - 1}")):
        payload = hostile.bad_last_entry(rows, key, 16)
        assert TRAJECTORY.max_bytes - 4096 < len(payload) <= TRAJECTORY.max_bytes
        with pytest.raises(MalformedRequest) as error:
            parse_request("trajectory", payload)
        assert error.value.name == where
        assert error.value.reason == "'x' is not of type 'number'"
    assert watched["schema"] == []  # named in plain Python


@pytest.mark.parametrize(("row", "where", "words"), [
    ([], "q/4000", "[] has 0 entries, not 1 to 16"),
    ([0.0] * 17, "q/4000", "[0.0, 0.0, 0.0, ...] has 17 entries, not 1 to 16"),
    ("row", "q/4000", "'row' is not of type 'array'"),
    ([0.0, True], "q/4000/1", "True is not of type 'number'"),
    ([[[[0]] * 3] * 3] * 5, "q/4000/0", "[[...], [...], [...]] is not of type 'number'"),
])
def test_a_bad_row_is_named_and_worded_from_its_first_entries_only(row, where, words):
    message = hostile.trajectory(5000)
    message["q"] = [*message["q"][:4000], row, *message["q"][4001:]]
    with pytest.raises(MalformedRequest) as error:
        parse_request("trajectory", orjson.dumps(message))
    assert (error.value.name, error.value.reason) == (where, words)


@pytest.mark.parametrize("number", [
    "9007199254740993", "-9007199254740993", "18446744073709551617", "1" + "0" * 400,
    "12345678901234567890123",
])
def test_integers_beyond_2_53_are_refused_as_today(number):
    with pytest.raises(MalformedRequest) as error:
        parse_request("plan_request", f'{{"version": 1, "to_joints": [{number}, 0]}}'.encode())
    assert "out of range" in error.value.reason


@pytest.mark.parametrize(("text", "value"), [
    ("9007199254740992", 2**53), ("-9007199254740992", -(2**53)),
    ("0.12345678901234567890123", 0.12345678901234568),
    ("1234567890123456789.5", 1.2345678901234568e18),
    ("12345678901234567e-3", 12345678901234.567), ("1e-12345678901234567", 0.0),
])
def test_numbers_that_are_not_big_integers_are_accepted(text, value):
    message = parse_request("plan_request", f'{{"version":1,"to_joints":[{text}]}}'.encode())
    assert message["to_joints"] == [pytest.approx(value)]


def test_digits_in_strings_and_escaped_quotes_are_not_numbers_or_brackets():
    payload = json.dumps({"version": 1, "to_cell": [9, 9],
                          "id": 'a"\\[[[[, 12345678901234567890 {{{{\\'}).encode()
    assert parse_request("plan_request", payload)["id"].startswith('a"\\[[[[')


@pytest.mark.parametrize("payload", [
    b'{"version": 1, "to_joints": [NaN, 0]}', b'{"version": 1, "to_joints": [Infinity]}',
    b'{"version": 1, "to_joints": [1e400]}', b'{"version": 1, "to_joints": [-1e400]}',
    b'{"version": 1, "to_cell": [9, 9], "id": "\\ud800"}',  # a lone surrogate
    b'{"version": 1, "to_cell": [9, 9], "id": "\xed\xa0\x80"}',  # one as UTF-8
])
def test_what_is_not_json_is_malformed(payload):
    with pytest.raises(MalformedRequest) as error:
        parse_request("plan_request", payload)
    assert error.value.name == "payload"


def test_a_huge_version_is_not_echoed_whole():
    payload = orjson.dumps({"version": ["x" * 1000] * 1000, "to_cell": [9, 9]})
    with pytest.raises(UnsupportedVersion) as error:
        parse_request("trajectory", payload)
    assert len(error_payload(error.value)) < 1000


# --- the byte measures against the parsed truth -------------------------------------------

_texts = st.text(alphabet=st.sampled_from('ab"\\[]{},:0123456789 é'), max_size=12)
_json = st.recursive(
    st.none() | st.booleans() | _texts
    | st.integers(-(2**70), 2**70) | st.floats(allow_nan=False, allow_infinity=False),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(_texts, children, max_size=4),
    max_leaves=24,
)


def _empty(value: Any) -> int:
    if isinstance(value, dict):
        return (not value) + sum(_empty(v) for v in value.values())
    if isinstance(value, list):
        return (not value) + sum(_empty(v) for v in value)
    return 0


def _ints(value: Any) -> list[int]:
    if isinstance(value, dict):
        return [i for v in value.values() for i in _ints(v)]
    if isinstance(value, list):
        return [i for v in value for i in _ints(v)]
    return [value] if type(value) is int else []


@settings(max_examples=400, deadline=None)
@given(value=_json, indent=st.sampled_from([None, 1]), ascii_only=st.booleans())
def test_the_byte_measures_match_the_parsed_message(value, indent, ascii_only):
    """Depth and nodes exactly; values never under the true count; big
    integers exactly; what strings hold (brackets, commas, quotes,
    backslashes, digits) never counted."""
    data = json.dumps(value, indent=indent, ensure_ascii=ascii_only).encode()
    depth, values = _depth(value), _values(value) + 1 + _empty(value)
    nodes = sum(isinstance(node, list | dict | str) + (  # a key is a string too
        len(node) if isinstance(node, dict) else 0) for node in _walk(value))
    exact = messages.Limits(len(data), depth, nodes, values)
    big = any(abs(i) > 2**53 for i in _ints(value))
    if big:
        with pytest.raises(MalformedRequest):
            messages._check_bytes(data, exact, count_values=True)
        return
    messages._check_bytes(data, exact, count_values=True)
    for tighter, measure in (((depth - 1, nodes, values), "depth"),
                             ((depth, nodes - 1, values), "nodes"),
                             ((depth, nodes, values - 1), "values")):
        if min(tighter) < 0:
            continue
        with pytest.raises(RequestTooLarge) as error:
            messages._check_bytes(data, messages.Limits(len(data), *tighter), True)
        assert error.value.measure == measure


def _walk(value: Any):  # type: ignore[no-untyped-def]
    yield value
    children = value.values() if isinstance(value, dict) else value if isinstance(
        value, list) else ()
    for child in children:
        yield from _walk(child)


# --- world totems whose numbers overflow ----------------------------------------------------

@pytest.mark.parametrize(("totem", "field", "words"), [
    ({"xy_m": [1e308, 1e308]}, "totems[0].xy_m", "off the grid"),
    ({"xy_m": [-1e308, 0.1]}, "totems[0].xy_m", "off the grid"),
    ({"xy_m": [1.7e308, -1.7e308]}, "totems[0].xy_m", "off the grid"),
    ({"xy_m": [10**400, 0]}, "totems[0].xy_m", "too large for a float"),
    ({"xy_m": [float("inf"), 0]}, "totems[0].xy_m", "finite"),
    ({"cell": [2, 2], "offset_m": [1e308, -1e308]}, "totems[0].offset_m", "leaves the cell"),
    ({"cell": [2, 2], "offset_m": [10**400, 0]}, "totems[0].offset_m", "too large for a float"),
    ({"cell": [2, 2], "offset_m": [0, float("nan")]}, "totems[0].offset_m", "finite"),
    ({"cell": [2, 2], "radius_m": 10**400}, "totems[0].radius_m", "too large for a float"),
    ({"cell": [2, 2], "radius_m": 1e308}, "totems[0].radius_m", "not in (0"),
    ({"cell": [2, 2], "radius_m": float("nan")}, "totems[0].radius_m", "finite"),
    ({"cell": [2, 2], "height_m": -(10**400)}, "totems[0].height_m", "too large for a float"),
    ({"cell": [2, 2], "height_m": float("-inf")}, "totems[0].height_m", "finite"),
    ({"cell": [10**400, 2]}, "totems[0].cell", "outside"),
    ({"cell": [2, -(10**400)]}, "totems[0].cell", "outside"),
])
def test_a_totem_number_that_overflows_is_an_invalid_world_naming_it(scene, totem, field, words):
    with pytest.raises(InvalidWorld) as bad:
        World(0, World.totems_from_json([totem], scene)).validate(scene)
    assert bad.value.code == "invalid_world"
    assert bad.value.field == field and words in bad.value.reason


@pytest.mark.parametrize("xy", [[1e308, 1e308], [-1.7976931348623157e308, 0.0]])
def test_a_world_request_with_a_far_totem_is_refused_as_invalid_world(scene, xy):
    """The service's path: parse, then put (it was internal: OverflowError)."""
    request = parse_request("world_request", orjson.dumps(
        {"version": 1, "totems": [{"xy_m": xy}]}))
    store = WorldStore(scene)
    with pytest.raises(InvalidWorld) as bad:
        store.put(request["totems"])
    assert json.loads(error_payload(bad.value))["error"]["code"] == "invalid_world"
    assert store.get().revision == 0 and math.isfinite(xy[1])
