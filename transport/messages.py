"""The armplan protocol's JSON messages: schemas, parsing, error replies.

Every message is a JSON object with ``"version": 1``, sent with the
``application/json`` encoding. The schemas below are the single source of
truth: requests are validated against them (jsonschema-rs, and jsonschema
for every request that fails: it words the error), and
``armplan schemas`` exports them to ``docs/schemas/`` for clients in any
language. Errors travel as Zenoh error replies whose payload is
``{"version": 1, "error": {"code", "message", "detail"}}``.

Hostile input is cheap to refuse. Before a payload is parsed, its size, its
nesting depth, its arrays, objects and strings and (for the small kinds) its values
are held to its kind's :class:`Limits`, measured on the bytes at C speed
(bytes methods and numpy, no recursion); orjson parses it (in C: NaN,
infinities, numbers that overflow to one and lone surrogates are not JSON
to it). A schema validator therefore only ever walks a bounded message: at
most ``max_values`` values, ``max_depth`` deep. The trajectory's bulk arrays
(t, q, qd, qdd), which may hold millions of numbers, are checked in linear
plain Python instead, and the first bad entry is named without a schema
walk over the array.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from itertools import chain
from typing import Any

import jsonschema
import jsonschema_rs
import numpy as np
import orjson

from scenes.exceptions import ArmplanError, InvalidInput
from scenes.trajectory import trajectory_object
from transport.encoding import dumps

__all__ = [
    "LIMITS",
    "MAX_REQUEST_BYTES",
    "SCHEMAS",
    "SMALL_REQUEST_BYTES",
    "VERSION",
    "Limits",
    "MalformedRequest",
    "RequestTooLarge",
    "ServiceBusy",
    "UnsupportedVersion",
    "dumps",
    "error_payload",
    "parse_request",
]

VERSION = 1
MAX_REQUEST_BYTES = 16 << 20
"""Largest accepted request of any kind [bytes], the trajectory's limit: a
5-minute trajectory of this arm at 100 Hz (30,000 samples of 5 joints' q, qd
and qdd at 17 digits, 10 MB) fits."""
SMALL_REQUEST_BYTES = 64 << 10
"""Largest plan, IK, map or world request [bytes]. The largest valid one, a
world of 80 totems each with a 32-character id, an offset and both sizes at
17 digits, is 16 kB written compactly (a plan of 64 tasks and a 16-joint
start, 4 kB): four times that leaves room for indentation."""


class MalformedRequest(InvalidInput):
    """Not JSON, or not of the message's schema."""

    code = "malformed_request"


_MEASURES = {"bytes": "bytes", "depth": "levels of nesting",
             "nodes": "arrays, objects and strings", "values": "JSON values"}
"""The limits a request is held to, and their unit in an error message."""


class RequestTooLarge(InvalidInput):
    """A request over one of its kind's :class:`Limits`.

    Attributes:
        measure: Which limit: ``bytes``, ``depth`` (of nesting),
            ``nodes`` or ``values`` (see :class:`Limits`).
        size: The request's measure (a trajectory's values: counted until
            over the limit, so at least ``limit + 1``).
        limit: The kind's limit of that measure.
    """

    code = "request_too_large"

    def __init__(self, size: int, limit: int = MAX_REQUEST_BYTES,
                 measure: str = "bytes") -> None:
        self.size, self.limit, self.measure = size, limit, measure
        super().__init__("payload", f"{size} {_MEASURES[measure]} is over the limit "
                         f"of {limit}")

    def detail(self) -> dict[str, Any]:
        return {"measure": self.measure, "size": self.size, "limit": self.limit}


class UnsupportedVersion(InvalidInput):
    code = "unsupported_version"

    def __init__(self, version: Any) -> None:
        self.version = version
        super().__init__("version", f"{version!r} is not supported; this service speaks 1")

    def detail(self) -> dict[str, Any]:
        return {"version": self.version, "supported": [VERSION]}


class ServiceBusy(ArmplanError):
    """Every planning slot is taken: try again later."""

    code = "busy"

    def __init__(self, limit: int) -> None:
        self.limit = limit
        super().__init__(f"busy: {limit} requests are already being planned")

    def detail(self) -> dict[str, Any]:
        return {"limit": self.limit}


def _only(present: list[str], absent: list[str]) -> dict[str, Any]:
    """Schema: every key of ``present`` and none of ``absent``."""
    return {"required": present, "not": {"anyOf": [{"required": [k]} for k in absent]}}


_CELL = {"type": "array", "items": {"type": "integer"}, "minItems": 2, "maxItems": 2}
_NUMBERS = {"type": "array", "items": {"type": "number"}}
_JOINTS = {**_NUMBERS, "minItems": 1, "maxItems": 16}
_VERSION = {"const": VERSION}
_TOTEM_ID = {"type": "string", "pattern": "^[A-Za-z0-9_-]{1,32}$"}
_PICK = {"oneOf": [_CELL, _TOTEM_ID]}
_TASK = {
    "type": "object",
    "required": ["place"],
    "additionalProperties": False,
    "description": "pick a totem and place it; without pick, put down the one the gripper "
    "holds",
    "properties": {"pick": _PICK, "place": _CELL},
}
_XY = {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}
_WORLD_TOTEM = {
    "type": "object",
    "additionalProperties": False,
    "description": "Where it stands: cell (on its centre, or offset_m from it), or xy_m "
    "(its cell is the one holding that point).",
    "properties": {
        "id": _TOTEM_ID,
        "cell": _CELL,
        "offset_m": {**_XY, "description": "[m] its axis from the cell's centre, x and y, "
                     "within the cell; default [0, 0]"},
        "xy_m": {**_XY, "description": "[m] its axis on the table, base frame"},
        "radius_m": {"type": "number", "description": "[m], default the scene's"},
        "height_m": {"type": "number", "description": "[m], default the scene's"},
        "status": {"enum": ["known", "moving", "unknown", "held"]},
        "destination": {**_CELL, "description": "moving or unknown: where the execution "
                        "that carries it sets it down (planned around there too)"},
        "execution_id": {"type": "string", "minLength": 1, "maxLength": 64,
                         "description": "moving or unknown: the execution that carries it"},
    },
    "oneOf": [{"required": ["cell"], "not": {"required": ["xy_m"]}},
              {"required": ["xy_m"], "not": {"anyOf": [{"required": ["cell"]},
                                                       {"required": ["offset_m"]}]}}],
}
_GRASPS = {
    "type": "array",
    "description": "each descent's grasp point: cell, the tool tip's height_m above the "
    "table, raise_m above the scene's grasp height (a yellow cell's raise, else 0), and "
    "tilt_rad, the approach axis's lean from straight down in the arm's vertical plane "
    "(negative: towards the base; a tilted cell's, or its task's, else 0)",
    "items": {"type": "object",
              "properties": {"cell": _CELL, "height_m": {"type": "number"},
                             "raise_m": {"type": "number"}, "tilt_rad": {"type": "number"}}},
}

_ERROR = {
    "type": "object",
    "required": ["version", "error"],
    "properties": {
        "version": _VERSION,
        "error": {
            "type": "object",
            "required": ["code", "message"],
            "properties": {
                "code": {"type": "string"},
                "message": {"type": "string"},
                "detail": {"type": "object"},
            },
        },
    },
}

SCHEMAS: dict[str, dict[str, Any]] = {
    "plan_request": {
        "title": "plan request",
        "description": "Plan from a start to a cell, a joint goal, or a pick and place. "
        "With execute = true the planner sends the result to the driver.",
        "type": "object",
        "required": ["version"],
        "additionalProperties": False,
        "properties": {
            "version": _VERSION,
            "id": {"type": "string", "maxLength": 128},
            "from": {"oneOf": [{"enum": ["home", "current"]}, _JOINTS]},
            "to_cell": _CELL,
            "to_joints": _JOINTS,
            "pick": {**_PICK, "description": "the cell of the totem to pick, or its id; "
                     "without it, place puts down the totem the gripper holds"},
            "place": _CELL,
            "tasks": {
                "type": "array",
                "minItems": 1,
                "maxItems": 64,
                "description": "pick-and-place tasks, planned (and with execute run) in "
                "order, each against the world the previous one left",
                "items": _TASK,
            },
            "execute": {"type": "boolean"},
        },
        "oneOf": [
            _only(["to_cell"], ["to_joints", "pick", "place", "tasks"]),
            _only(["to_joints"], ["to_cell", "pick", "place", "tasks"]),
            _only(["place"], ["to_cell", "to_joints", "tasks"]),
            _only(["tasks"], ["to_cell", "to_joints", "pick", "place"]),
        ],
    },
    "ik_request": {
        "title": "ik request",
        "description": "Every IK branch for a pointing-down tool at a position (yaw "
        "optional) or at a cell's grasp point.",
        "type": "object",
        "required": ["version"],
        "additionalProperties": False,
        "properties": {
            "version": _VERSION,
            "position": {**_NUMBERS, "minItems": 3, "maxItems": 3},
            "yaw": {"type": "number"},
            "cell": _CELL,
        },
        "oneOf": [{"required": ["position"]}, {"required": ["cell"]}],
    },
    "world_request": {
        "title": "world request",
        "description": "Without totems: get the world. With totems: replace every totem "
        "(ids default to t1, t2, ... by position, sizes to the scene's, status to known); "
        "with expected_revision the edit is refused (conflict) unless the world is still "
        "at that revision. The reply is the world after the request.",
        "type": "object",
        "required": ["version"],
        "additionalProperties": False,
        "properties": {
            "version": _VERSION,
            "totems": {"type": "array", "maxItems": 80, "items": _WORLD_TOTEM},
            "expected_revision": {"type": "integer", "minimum": 0},
        },
        "dependentRequired": {"expected_revision": ["totems"]},
    },
    "world": {
        "title": "world",
        "description": "The table as the planner knows it: the world reply, and what "
        "<prefix>/world/changes publishes on every new revision.",
        "type": "object",
        "required": ["version", "revision", "totems"],
        "properties": {
            "version": _VERSION,
            "revision": {"type": "integer", "minimum": 0},
            "totems": {"type": "array", "items": {**_WORLD_TOTEM,
                                                  "required": ["id", "cell", "offset_m",
                                                               "radius_m", "height_m",
                                                               "status"]}},
        },
    },
    "execution_request": {
        "title": "execution request",
        "description": "How the execution with this id ended: on <prefix>/executions (the "
        "driver's, the execute request's selector parameter execution_id) or "
        "<prefix>/tasks/result (the planner's, an executed chain's execution_id).",
        "type": "object",
        "required": ["version", "execution_id"],
        "additionalProperties": False,
        "properties": {"version": _VERSION,
                       "execution_id": {"type": "string", "pattern": "^[A-Za-z0-9_-]{1,64}$"}},
    },
    "sim_fault_request": {
        "title": "sim fault request",
        "description": "armplan driver --sim only, on <prefix>/sim/fault: cut the power of "
        "emulated servos (they go silent and limp: a pulled cable, a power dip) or restore "
        "it (they answer again with their torque off, as an MX-28 boots).",
        "type": "object",
        "required": ["version"],
        "additionalProperties": False,
        "properties": {
            "version": _VERSION,
            "cut_power": {"type": "array", "items": {"type": "integer", "minimum": 1,
                                                     "maximum": 253}, "minItems": 1},
            "restore_power": {"type": "array", "items": {"type": "integer", "minimum": 1,
                                                         "maximum": 253}, "minItems": 1},
        },
        "oneOf": [{"required": ["cut_power"]}, {"required": ["restore_power"]}],
    },
    "map_request": {
        "title": "map request",
        "description": "The IK-only workspace map of the service's scene.",
        "type": "object",
        "required": ["version"],
        "additionalProperties": False,
        "properties": {"version": _VERSION},
    },
    "trajectory": {
        "title": "trajectory",
        "description": "A timed joint trajectory, SI units; the execute request and "
        "the plan reply's trajectory.",
        "type": "object",
        "required": ["joint_names", "t", "q", "qd", "qdd"],
        "properties": {
            "version": _VERSION,
            "joint_names": {"type": "array", "items": {"type": "string"}, "minItems": 1},
            "t": {**_NUMBERS, "minItems": 2, "description": "[s], strictly increasing"},
            "q": {"type": "array", "items": _JOINTS, "description": "[rad]"},
            "qd": {"type": "array", "items": _JOINTS, "description": "[rad/s]"},
            "qdd": {"type": "array", "items": _JOINTS, "description": "[rad/s^2]"},
            "gripper": {
                "type": "array",
                "items": {
                    "type": "object",
                    "required": ["t", "action"],
                    "properties": {"t": {"type": "number"},
                                   "action": {"enum": ["open", "close"]},
                                   "width_m": {"type": "number", "exclusiveMinimum": 0,
                                               "description": "[m], a close's object: "
                                               "the driver grips it and checks the grasp"}},
                },
            },
            "segments": {
                "type": "array",
                "items": {
                    "type": "object",
                    "required": ["name", "t0", "t1"],
                    "properties": {"name": {"type": "string"}, "t0": {"type": "number"},
                                   "t1": {"type": "number"}},
                },
            },
            "min_clearance_m": {"type": ["number", "null"],
                                "description": "[m] the smallest distance to the world "
                                "(table, standing totems) along the motion"},
            "clearance": {
                "type": "object",
                "description": "where the smallest distances are: world (to the table and "
                "the standing totems) and self (between the arm's own bodies and the totem "
                "it carries)",
                "additionalProperties": {
                    "type": "object",
                    "properties": {"distance_m": {"type": "number"},
                                   "link": {"type": "string"}, "object": {"type": "string"},
                                   "t_s": {"type": "number",
                                           "description": "[s] when, along the motion"}},
                },
            },
            "timing_ms": {"type": "object", "additionalProperties": {"type": "number"}},
        },
    },
    "plan_reply": {
        "title": "plan reply",
        "type": "object",
        "required": ["version", "trajectory"],
        "properties": {
            "version": _VERSION,
            "id": {"type": "string"},
            "trajectory": {"$ref": "trajectory.json"},
            "world_revision": {"type": "integer",
                               "description": "the world revision it was planned against"},
            "grasps": _GRASPS,
            "execution": {
                "type": "object",
                "description": "Present when execute was requested: the driver's answer.",
            },
            "tasks": {
                "type": "array",
                "description": "Present for a tasks request: one entry per task run, in "
                "order (planned only: every task; executed: the first, executing).",
                "items": {"$ref": "task_progress.json"},
            },
            "execution_id": {"type": "string", "description": "an executed chain's id: its "
                             "tasks/progress messages and its tasks/result carry it"},
            "expected_s": {"type": "number",
                           "description": "[s] an executed chain's first task, as the driver "
                           "expects it"},
        },
    },
    "chain_result": {
        "title": "chain result",
        "description": "An executed chain's record: published on <prefix>/tasks/result when "
        "it ends, and the answer of a query of <prefix>/tasks/result with an "
        "execution_request, also after a planner restart (the world file keeps the last 100).",
        "type": "object",
        "required": ["execution_id", "status", "tasks"],
        "properties": {
            "version": _VERSION,
            "id": {"type": "string"},
            "execution_id": {"type": "string"},
            "status": {"enum": ["running", "done", "failed"]},
            "tasks": {"type": "array", "items": {"$ref": "task_progress.json"},
                      "description": "each task run so far, without its trajectory"},
            "world_revision": {"type": "integer"},
            "error": _ERROR["properties"]["error"],
        },
    },
    "task_progress": {
        "title": "task progress",
        "description": "One task of a chain as it ended; also published on "
        "<prefix>/tasks/progress. status: planned (no execute), executing (an executed "
        "chain's first task, in its reply), done (executed, the world updated), failed "
        "(error says why; the chain stops there).",
        "type": "object",
        "required": ["version", "index", "status"],
        "properties": {
            "version": _VERSION,
            "id": {"type": "string"},
            "index": {"type": "integer", "minimum": 0},
            "pick": _PICK,
            "place": _CELL,
            "status": {"enum": ["planned", "executing", "done", "failed"]},
            "execution_id": {"type": "string", "description": "an executed chain's id"},
            "world_revision": {"type": "integer"},
            "trajectory": {"$ref": "trajectory.json"},
            "grasps": _GRASPS,
            "execution": {"type": "object"},
            "error": _ERROR["properties"]["error"],
        },
    },
    "state": {
        "title": "driver state",
        "description": "Published by the driver at 50 Hz on <prefix>/state.",
        "type": "object",
        "required": ["version", "status"],
        "properties": {
            "version": _VERSION,
            "status": {"enum": ["connecting", "idle", "executing", "stopping", "fault"]},
            "replies": {
                "description": "how the bulk reads were answered (driver/replies.py)",
                "type": ["object", "null"],
                "required": ["ok", "late", "lost", "garbled", "p50_s", "p99_s", "timeout_s"],
                "properties": {
                    **{k: {"type": "integer", "minimum": 0}
                       for k in ("ok", "late", "lost", "garbled")},
                    **{k: {"type": ["number", "null"], "minimum": 0}
                       for k in ("p50_s", "p99_s", "timeout_s")},
                },
            },
        },
    },
    "error": _ERROR,
}

_VALIDATORS = {
    name: jsonschema.Draft202012Validator(schema)
    for name, schema in SCHEMAS.items()
    if name not in ("plan_reply", "task_progress", "chain_result")
}
"""The reference validators: they decide every message the fast ones refuse,
and name what is wrong."""
_FAST_VALIDATORS = {name: jsonschema_rs.Draft202012Validator(SCHEMAS[name]) for name in _VALIDATORS}
"""The same schemas compiled by jsonschema-rs, which is far faster on the
service's one thread that takes every query. A message they accept is
accepted. One they refuse goes to the reference validator, which has the
last word (the fast ones raise on values a parser other than orjson could
make: an infinity, a string that is not Unicode)."""


@dataclass(frozen=True)
class Limits:
    """What a request of one kind may be, checked before a schema sees it.

    Attributes:
        max_bytes: Its size [bytes], checked first.
        max_depth: Its nesting: ``{"a": [1]}`` is 2 deep. Checked on the
            bytes before parsing, so no parser or validator recurses deeper.
        max_nodes: Its arrays, objects and strings (keys too), counted on
            the bytes before parsing. Beyond its linear pass over the bytes,
            they are the parser's work: each is a Python object to make and
            free, and each array and object one that the garbage collector,
            which runs as they pile up, walks again and again.
        max_values: Its JSON values (array entries and object members, at
            every level), which bound a schema walk over it. For the small
            kinds, an upper bound counted on the bytes before parsing; for
            the trajectory, counted after parsing on what the schemas see:
            the message with its bulk arrays cut to their first two entries
            (the bulk arrays' entries are checked in linear plain Python).
    """

    max_bytes: int
    max_depth: int
    max_nodes: int
    max_values: int


MAX_DEPTH = 32
"""Nesting limit of every kind: the deepest valid message, a plan reply given
as a trajectory (reply, trajectory, clearance, its entry) or a world request
(request, totems, totem, cell), is 4 or 5 deep."""
SMALL_REQUEST_VALUES = 1024
"""Values limit of the small kinds: the largest valid one, a world request of
80 totems with every field, counts 884 on the bytes (a plan of 64 tasks, 340)."""
SMALL_REQUEST_NODES = 2 * SMALL_REQUEST_VALUES
"""Nodes limit of the small kinds: a value and its key, each a string, at most."""
TRAJECTORY_NODES = 1 << 17
"""Arrays, objects and strings limit of a trajectory: one of 5 minutes at
100 Hz has 90,000 rows (q, qd and qdd of 30,000 samples) and a few hundred
other nodes."""
TRAJECTORY_VALUES = 4096
"""Values limit of a trajectory outside its bulk arrays: 5 minutes of
pick-and-place motions (10 segments and 2 gripper events every 8 s) have
1,800."""

_SMALL = Limits(SMALL_REQUEST_BYTES, MAX_DEPTH, SMALL_REQUEST_NODES, SMALL_REQUEST_VALUES)
LIMITS: dict[str, Limits] = {
    **{name: _SMALL for name in _VALIDATORS},
    "trajectory": Limits(MAX_REQUEST_BYTES, MAX_DEPTH, TRAJECTORY_NODES, TRAJECTORY_VALUES),
}
"""Per message kind, its limits."""


def _fast_accepts(kind: str, message: Any) -> bool:
    """The fast validator accepts ``message`` (False: ask the reference)."""
    try:
        return bool(_FAST_VALIDATORS[kind].is_valid(message))
    except (ValueError, TypeError, OverflowError):  # UnicodeEncodeError is a ValueError
        return False


MAX_JSON_INTEGER = 2**53
"""Integers beyond what every JSON implementation represents exactly."""

# --- the bytes, before parsing -------------------------------------------------------

_QUOTE = 0x22
_TOKENS = bytes.maketrans(b"[{]},\"", b"\x01\x01\xff\xff\x02\x03")
"""Openings to 1 (+1 as int8), closings to 0xff (-1), commas to 2, quotes to
3, with :data:`_NOT_TOKEN` deleted."""
_NOT_TOKEN = bytes(sorted(set(range(256)) - set(b'[]{},"')))
_FLOAT_BEFORE = np.zeros(256, dtype=bool)
_FLOAT_BEFORE[list(b".eE+-")] = True
_FLOAT_AFTER = np.zeros(256, dtype=bool)
_FLOAT_AFTER[list(b".eE")] = True
_LONG_DIGITS = len(str(MAX_JSON_INTEGER))
"""An integer literal of fewer digits is within ±2**53."""
_SHAPES = bytes(b"0"[0] if 0x30 <= c <= 0x39 else c if c in b".eE+-" else b"d"[0]
                for c in range(256))
"""Digits to 0, a float's marks kept, anything else to d: an integer literal
of :data:`_LONG_DIGITS` digits is then ``d0000...`` or ``d-0000...``, which
no float's fraction or exponent is (``.0000...``, ``e0000...``)."""
_LONG_INTEGER = (b"d" + b"0" * _LONG_DIGITS, b"d-" + b"0" * _LONG_DIGITS)


def _unescaped(data: bytes) -> bytes:
    """``data`` without its escaped backslashes and then its escaped quotes:
    what is left of a run of backslashes before a quote escapes it if the
    run was odd, so every quote left opens or closes a string."""
    if b"\\" not in data:  # a byte search: far quicker than replace's
        return data
    return data.replace(b"\\\\", b"").replace(b'\\"', b"")


def _structure(text: bytes) -> tuple[bytes, int]:
    """The brackets and commas of ``text`` (unescaped JSON) outside its
    strings, as :data:`_TOKENS`, and how many strings it holds (an
    unterminated string runs to the end)."""
    tokens = np.frombuffer(text.translate(_TOKENS, _NOT_TOKEN), dtype=np.uint8)
    quote = tokens == 3
    quotes = int(np.count_nonzero(quote))
    if not quotes:
        return tokens.tobytes(), 0
    # odd from an opening quote to its closing one; uint8 wraps, parity holds
    inside = np.cumsum(quote, dtype=np.uint8) & 1
    return tokens[(inside == 0) & ~quote].tobytes(), (quotes + 1) // 2


def _big_integer(text: bytes) -> str | None:
    """The first integer literal of ``text`` (unescaped JSON) beyond ±2**53,
    if any: a run of digits outside the strings that is not a float's
    fraction or exponent, of more digits than 2**53, or as many and larger."""
    shapes = b"d" + text.translate(_SHAPES)
    if not any(long in shapes for long in _LONG_INTEGER):
        return None  # the common case, found at C speed
    raw = np.frombuffer(b"\0\0" + text + b"\0", dtype=np.uint8)  # every run has
    digit = (raw - np.uint8(0x30)) < 10  # two bytes before it and one after; uint8 wraps
    change = np.flatnonzero(digit[1:] != digit[:-1]) + 1
    starts, ends = change[0::2], change[1::2]  # the padding is not a digit
    keep = ends - starts >= _LONG_DIGITS
    # not a float's fraction or exponent: 1.234..., 1e234..., 1e-234..., 1234...e5
    before = raw[starts - 1]
    keep &= ~_FLOAT_BEFORE[before] | ((before == ord("-")) & ~_FLOAT_BEFORE[raw[starts - 2]])
    keep &= ~_FLOAT_AFTER[raw[ends]]
    keep &= np.searchsorted(np.flatnonzero(raw == _QUOTE), starts) % 2 == 0  # not in a string
    starts, ends = starts[keep], ends[keep]
    if not starts.size:
        return None
    bound = np.frombuffer(str(MAX_JSON_INTEGER).encode(), dtype=np.uint8)
    digits = raw[starts[:, None] + np.arange(_LONG_DIGITS)]
    differ = digits != bound
    first = np.argmax(differ, axis=1)  # the first digit that differs from 2**53's
    larger = differ.any(axis=1) & (digits[np.arange(starts.size), first] > bound[first])
    beyond = np.flatnonzero((ends - starts > _LONG_DIGITS) | larger)
    if not beyond.size:
        return None
    return raw[starts[beyond[0]]:ends[beyond[0]]].tobytes().decode("ascii")


def _check_bytes(data: bytes, limits: Limits, count_values: bool) -> None:
    """Hold ``data`` to ``limits`` (values only with ``count_values``), and
    refuse integers beyond ±2**53, without parsing it.

    Raises:
        RequestTooLarge: Over a limit, naming it.
        MalformedRequest: An integer out of range.
    """
    if len(data) > limits.max_bytes:
        raise RequestTooLarge(len(data), limits.max_bytes, "bytes")
    text = _unescaped(data)
    structure, strings = _structure(text)
    openings = structure.count(1)
    if openings > limits.max_depth:  # else it cannot be deeper
        steps = np.frombuffer(structure.translate(None, b"\x02"), dtype=np.int8)
        deepest = int(np.cumsum(steps, dtype=np.int32).max())
        if deepest > limits.max_depth:
            raise RequestTooLarge(deepest, limits.max_depth, "depth")
    if openings + strings > limits.max_nodes:
        raise RequestTooLarge(openings + strings, limits.max_nodes, "nodes")
    if count_values:
        # every value is its container's first or follows a comma
        values = structure.count(2) + openings + 1
        if values > limits.max_values:
            raise RequestTooLarge(values, limits.max_values, "values")
    big = _big_integer(text)
    if big is not None:
        raise MalformedRequest("payload", f"not JSON: integer {big[:24]}... is out of range")


def _count_values(message: Any, limit: int) -> int:
    """The JSON values of a parsed ``message`` (array entries and object
    members at every level), counted without recursion and stopping once
    over ``limit``: the work is bounded by ``limit``, not by the message."""
    if not isinstance(message, list | dict):
        return 0
    count, stack = 0, [message]
    while stack:
        node = stack.pop()
        items = node.values() if isinstance(node, dict) else node
        count += len(items)
        if count > limit:
            return count
        stack.extend(v for v in items if isinstance(v, list | dict))
    return count


# --- the trajectory's bulk arrays ------------------------------------------------------

_BULK_ARRAYS: dict[str, dict[str, int]] = {"trajectory": {"t": 1, "q": 2, "qd": 2, "qdd": 2}}
"""Per message kind, its numeric arrays (and their rank) checked in plain
Python instead of by the schemas, whose walk costs microseconds a number:
when they pass, the schemas see only their first two entries; when they do
not, the first bad entry is named here."""
_NUMBER_TYPES = frozenset({int, float})  # bool is neither
_BULK_CHUNK = 4096
"""Entries checked at a time at C speed; a bad chunk is looked into one by one."""


def _numbers(row: Iterable[Any]) -> bool:
    """Every entry of ``row`` is a JSON number (C-speed iteration)."""
    return set(map(type, row)) <= _NUMBER_TYPES


def _rows(rows: list[Any]) -> bool:
    """Every entry of ``rows`` is a list of 1 to 16 numbers (the joints)."""
    if not set(map(type, rows)) <= {list}:
        return False
    lengths = list(map(len, rows))
    return (not lengths or (_JOINTS["minItems"] <= min(lengths)
                            and max(lengths) <= _JOINTS["maxItems"])) and _numbers(
        chain.from_iterable(rows))


def _number_error(where: str, value: Any) -> MalformedRequest:
    return MalformedRequest(where, f"{_brief(value)} is not of type 'number'")


def _brief(value: Any, nested: bool = False) -> str:
    """``repr(value)`` cut short: of a list its first three entries, one
    level deep; of a string its first 40 characters."""
    if isinstance(value, list):
        if nested:
            return "[...]"
        inner = ", ".join(_brief(v, nested=True) for v in value[:3])
        return f"[{inner}{', ...' if len(value) > 3 else ''}]"
    if isinstance(value, dict):
        return "{...}"
    return repr(value[:40] if isinstance(value, str) else value)[:48]


def _bad_row(where: str, row: Any) -> MalformedRequest:
    """The error of a row that is not a list of 1 to 16 numbers."""
    low, high = _JOINTS["minItems"], _JOINTS["maxItems"]
    if type(row) is not list:
        return MalformedRequest(where, f"{_brief(row)} is not of type 'array'")
    if not low <= len(row) <= high:
        return MalformedRequest(where, f"{_brief(row)} has {len(row)} entries, not "
                                f"{low} to {high}")
    k = next(k for k, v in enumerate(row) if type(v) not in _NUMBER_TYPES)
    return _number_error(f"{where}/{k}", row[k])


def _check_bulk(message: dict[str, Any], arrays: dict[str, int]) -> None:
    """Check the bulk arrays of ``message`` that are lists, in linear time.

    Raises:
        MalformedRequest: Naming the first bad entry (``q/500/1``).
    """
    for key, rank in arrays.items():
        value = message.get(key)
        if type(value) is not list:
            continue  # the schemas name a missing or mistyped array
        ok = _numbers if rank == 1 else _rows
        if ok(value):
            continue
        for start in range(0, len(value), _BULK_CHUNK):
            chunk = value[start:start + _BULK_CHUNK]
            if ok(chunk):
                continue
            k = next(k for k, v in enumerate(chunk) if not ok([v]))
            where = f"{key}/{start + k}"
            raise (_number_error(where, chunk[k]) if rank == 1 else _bad_row(where, chunk[k]))


# --- parsing -------------------------------------------------------------------------------


def parse_request(kind: str, payload: bytes | None) -> dict[str, Any]:
    """Decode and validate a request of ``kind`` (a key of SCHEMAS).

    The work is bounded by the kind's :data:`LIMITS`, whatever the payload:
    the bytes are measured in linear time at C speed, the parser is orjson,
    a schema walks at most ``max_values`` values ``max_depth`` deep, and the
    trajectory's bulk arrays are checked in one linear pass (two on error).

    Raises:
        RequestTooLarge: Over a limit of its kind (bytes, depth, nodes,
            values).
        MalformedRequest: Not UTF-8 JSON (NaN, infinities, numbers that
            overflow to one, integers beyond ±2**53 and lone surrogates are
            not), or not of the kind's schema; naming where.
        UnsupportedVersion: ``version`` is not 1.
    """
    data = payload or b""
    limits = LIMITS[kind]
    bulk = _BULK_ARRAYS.get(kind)
    _check_bytes(data, limits, count_values=bulk is None)
    try:
        message = orjson.loads(data)
    except orjson.JSONDecodeError as error:
        raise MalformedRequest("payload", f"not JSON: {error}") from None
    if isinstance(message, dict) and "version" in message and message["version"] != VERSION:
        version = message["version"]
        short = isinstance(version, int | float | None) or (
            isinstance(version, str) and len(version) <= 40)
        raise UnsupportedVersion(version if short else _brief(version))  # echoed in the reply
    if kind == "trajectory":
        message = trajectory_object(message)  # a whole plan reply: its trajectory
    checked = message
    if bulk:
        if isinstance(message, dict):
            _check_bulk(message, bulk)
            checked = {**message, **{key: message[key][:2] for key in bulk
                                     if type(message.get(key)) is list}}
        values = _count_values(checked, limits.max_values)
        if values > limits.max_values:
            raise RequestTooLarge(values, limits.max_values, "values")
    if _fast_accepts(kind, checked):
        return message
    error = jsonschema.exceptions.best_match(_VALIDATORS[kind].iter_errors(checked))
    if error is not None:
        where = "/".join(str(p) for p in error.absolute_path) or kind
        if error.validator == "oneOf" and not error.absolute_path and kind in _ONE_GOAL:
            given = sorted(set(message) & set(_ONE_GOAL[kind][1])) if isinstance(
                message, dict) else []
            raise MalformedRequest(where, f"{_ONE_GOAL[kind][0]}; got "
                                   f"{', '.join(given) if given else 'none'}")
        raise MalformedRequest(where, error.message[:300])
    return message


_ONE_GOAL = {
    "plan_request": ("needs exactly one goal: to_cell [i, j], to_joints [q1, ..., q5] (rad), "
                     "pick + place (cells, or a totem id to pick), place alone (puts down the "
                     "totem the gripper holds), or tasks [{pick, place}, ...]",
                     ("to_cell", "to_joints", "pick", "place", "tasks")),
}
"""For a request whose goal fields do not make exactly one goal: what it needs."""


def error_payload(error: BaseException) -> bytes:
    """The error reply for any exception (internal ones say so, no traceback)."""
    if isinstance(error, ArmplanError):
        body = {"code": error.code, "message": str(error), "detail": error.reply_detail()}
    else:
        body = {"code": "internal", "message": f"{type(error).__name__}: {error}", "detail": {}}
    return dumps({"version": VERSION, "error": body})
