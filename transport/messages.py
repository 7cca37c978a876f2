"""The armplan protocol's JSON messages: schemas, parsing, error replies.

Every message is a JSON object with ``"version": 1``, sent with the
``application/json`` encoding. The schemas below are the single source of
truth: requests are validated against them (jsonschema-rs, and jsonschema
for every request that fails: it words the error), and
``armplan schemas`` exports them to ``docs/schemas/`` for clients in any
language. Errors travel as Zenoh error replies whose payload is
``{"version": 1, "error": {"code", "message", "detail"}}``.
"""

from __future__ import annotations

import json
from typing import Any

import jsonschema
import jsonschema_rs

from scenes.exceptions import ArmplanError, InvalidInput
from scenes.trajectory import trajectory_object
from transport.encoding import dumps

__all__ = [
    "MAX_REQUEST_BYTES",
    "SCHEMAS",
    "VERSION",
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
"""Largest accepted request [bytes]: a 5-minute trajectory at 100 Hz fits."""


class MalformedRequest(InvalidInput):
    """Not JSON, or not of the message's schema."""

    code = "malformed_request"


class RequestTooLarge(InvalidInput):
    code = "request_too_large"

    def __init__(self, size: int) -> None:
        self.size = size
        super().__init__("payload", f"{size} bytes is over the {MAX_REQUEST_BYTES} byte limit")

    def detail(self) -> dict[str, Any]:
        return {"size": self.size, "limit": MAX_REQUEST_BYTES}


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
                "order; a task that failed ends the list with its error.",
                "items": {"$ref": "task_progress.json"},
            },
        },
    },
    "task_progress": {
        "title": "task progress",
        "description": "One task of a chain as it ended; also published on "
        "<prefix>/tasks/progress. status: planned (no execute), done (executed, the world "
        "updated), failed (error says why; the chain stops there).",
        "type": "object",
        "required": ["version", "index", "status"],
        "properties": {
            "version": _VERSION,
            "id": {"type": "string"},
            "index": {"type": "integer", "minimum": 0},
            "pick": _PICK,
            "place": _CELL,
            "status": {"enum": ["planned", "done", "failed"]},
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
        "properties": {"version": _VERSION, "status": {"enum": ["idle", "executing", "fault"]}},
    },
    "error": _ERROR,
}

_VALIDATORS = {
    name: jsonschema.Draft202012Validator(schema)
    for name, schema in SCHEMAS.items()
    if name not in ("plan_reply", "task_progress")
}
"""The reference validators: they decide every message the fast ones refuse,
and name what is wrong."""
_FAST_VALIDATORS = {name: jsonschema_rs.Draft202012Validator(SCHEMAS[name]) for name in _VALIDATORS}
"""The same schemas compiled by jsonschema-rs. A valid plan request takes
1 µs there, against 0.15-0.3 ms in jsonschema (measured), and this runs on
the service's one thread that takes every query. A message they accept is
accepted. One they refuse goes to the reference validator, which has the
last word: the fast ones also refuse an infinity (Python's parser makes one
of 1e400; the reference takes it as a number, for the later checks to
refuse), and raise on a string that is not Unicode (a lone surrogate)."""


def _fast_accepts(kind: str, message: Any) -> bool:
    """The fast validator accepts ``message`` (False: ask the reference)."""
    try:
        return bool(_FAST_VALIDATORS[kind].is_valid(message))
    except (ValueError, TypeError, OverflowError):  # UnicodeEncodeError is a ValueError
        return False


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number")


MAX_JSON_INTEGER = 2**53
"""Integers beyond what every JSON implementation represents exactly."""


def _parse_int(text: str) -> int:
    if len(text) > 20 or abs(int(text)) > MAX_JSON_INTEGER:
        raise ValueError(f"integer {text[:24]}... is out of range")
    return int(text)


_BULK_ARRAYS: dict[str, dict[str, int]] = {"trajectory": {"t": 1, "q": 2, "qd": 2, "qdd": 2}}
"""Per message kind, its numeric arrays (and their rank) checked in plain
Python first: jsonschema spends about 5 µs a number (80 ms on a 240 kB
trajectory). When they pass, the schema sees only their first two entries;
when they do not, it sees the whole message and names the first bad entry."""


def _numbers(row: Any) -> bool:
    return isinstance(row, list) and all(type(v) is float or type(v) is int for v in row)


def _bulk_ok(message: dict[str, Any], arrays: dict[str, int]) -> bool:
    low, high = _JOINTS["minItems"], _JOINTS["maxItems"]
    for key, rank in arrays.items():
        value = message.get(key)
        if rank == 1 and not _numbers(value):
            return False
        if rank == 2 and not (isinstance(value, list)
                              and all(_numbers(r) and low <= len(r) <= high for r in value)):
            return False
    return True


def parse_request(kind: str, payload: bytes | None) -> dict[str, Any]:
    """Decode and validate a request of ``kind`` (a key of SCHEMAS).

    Raises:
        RequestTooLarge, MalformedRequest, UnsupportedVersion.
    """
    data = payload or b""
    if len(data) > MAX_REQUEST_BYTES:
        raise RequestTooLarge(len(data))
    try:
        message = json.loads(
            data.decode("utf-8"), parse_constant=_reject_constant, parse_int=_parse_int
        )
    except (UnicodeDecodeError, ValueError) as error:
        raise MalformedRequest("payload", f"not JSON: {error}") from None
    if isinstance(message, dict) and "version" in message and message["version"] != VERSION:
        raise UnsupportedVersion(message["version"])
    if kind == "trajectory":
        message = trajectory_object(message)  # a whole plan reply: its trajectory
    checked = message
    bulk = _BULK_ARRAYS.get(kind)
    if bulk and isinstance(message, dict) and _bulk_ok(message, bulk):
        checked = {**message, **{key: message[key][:2] for key in bulk}}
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
