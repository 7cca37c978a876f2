"""Input generators: JSON values, structure-aware mutation of valid seeds,
byte-level mutation, TOML text mutation. All driven by a ``random.Random``.
"""

from __future__ import annotations

import copy
import json
import random
from typing import Any

__all__ = [
    "mutate_bytes",
    "mutate_json",
    "mutate_toml",
    "random_json",
    "weird_number",
    "weird_number_text",
]

_NUMBERS: list[Any] = [
    0, -0.0, 1, -1, 2, 5, 9, 10, 255, 256, 65535, 2**31, 2**63, 2**64, -(2**63),
    10**400, -(10**400), 0.5, -0.5, 1e-320, 5e-324, 1e308, -1e308, 1.7976931348623157e308,
    float("inf"), float("-inf"), float("nan"), 3.14159, 1e9, True, False,
]
_TEXT_NUMBERS = ["1e400", "-1e400", "1" * 400, "-" + "9" * 400, "1" * 5000, "NaN",
                 "Infinity", "-Infinity", "0x10", "01", "1.", ".5", "+1", "1e", "--1",
                 "1E-400", "123456789012345678901234567890"]
_STRINGS = ["", "home", "current", "open", "close", "x" * 300, "\u0000", "\ud800", "é",
            "base_yaw", "shoulder", "elbow", "wrist_pitch", "wrist_roll", "version", "to_cell"]


def weird_number(rng: random.Random) -> Any:
    if rng.random() < 0.6:
        return rng.choice(_NUMBERS)
    return rng.choice([rng.uniform(-10, 10), rng.randint(-20, 20), rng.uniform(-1e6, 1e6)])


def weird_number_text(rng: random.Random) -> str:
    return rng.choice(_TEXT_NUMBERS)


def random_json(rng: random.Random, depth: int = 0) -> Any:
    roll = rng.random()
    if depth > 3 or roll < 0.35:
        return weird_number(rng)
    if roll < 0.5:
        return rng.choice(_STRINGS)
    if roll < 0.58:
        return rng.choice([None, True, False])
    if roll < 0.8:
        return [random_json(rng, depth + 1) for _ in range(rng.choice([0, 1, 2, 3, 5, 6, 20]))]
    keys = ["version", "from", "to_cell", "to_joints", "pick", "place", "tasks", "execute", "id",
            "position", "yaw", "cell", "t", "q", "qd", "qdd", "joint_names", "gripper",
            "segments", "timing_ms", "min_clearance_m", "action", "name", "t0", "t1", "zz"]
    return {rng.choice(keys): random_json(rng, depth + 1) for _ in range(rng.randint(0, 5))}


def _paths(value: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value[:50]):
            out += _paths(v, (*prefix, i))
    return out


def _get(value: Any, path: tuple) -> Any:
    for p in path:
        value = value[p]
    return value


def mutate_json(rng: random.Random, seed: Any, rounds: int | None = None) -> Any:
    """A structural mutation of a JSON value (the seed is not changed)."""
    value = copy.deepcopy(seed)
    for _ in range(rounds or rng.choice([1, 1, 1, 2, 3])):
        paths = _paths(value)
        path = rng.choice(paths)
        if not path:
            if rng.random() < 0.2:
                value = random_json(rng)
            continue
        parent, key = _get(value, path[:-1]), path[-1]
        op = rng.random()
        if op < 0.35:
            parent[key] = weird_number(rng)
        elif op < 0.5:
            parent[key] = random_json(rng)
        elif op < 0.6:
            if isinstance(parent, dict) or len(parent) > 0:
                del parent[key]
        elif op < 0.7 and isinstance(parent, list):
            parent.insert(key, copy.deepcopy(parent[key]))
        elif op < 0.78 and isinstance(parent, dict):
            parent[rng.choice(["extra", "Version", "id", "execute", "gripper"])] = random_json(rng)
        elif op < 0.88:
            old = parent[key]
            if isinstance(old, int | float) and not isinstance(old, bool):
                step = rng.choice([-1, 1, -0.01, 0.01, 1e-9, 100, -100]) * rng.random() * 2
                try:
                    parent[key] = old + step
                except OverflowError:  # a huge int from an earlier round
                    parent[key] = step
            else:
                parent[key] = [old] if rng.random() < 0.5 else str(old)
        else:
            parent[key] = copy.deepcopy(rng.choice([None, [], {}, "", [[1, 2]], [1] * 5]))
    return value


def mutate_bytes(rng: random.Random, data: bytes, rounds: int | None = None) -> bytes:
    """Byte flips, insertions, deletions, truncations, splices of interesting tokens."""
    out = bytearray(data)
    for _ in range(rounds or rng.choice([1, 1, 2, 4])):
        op = rng.random()
        pos = rng.randrange(len(out) + 1) if out else 0
        if op < 0.25 and out:
            out[min(pos, len(out) - 1)] ^= 1 << rng.randrange(8)
        elif op < 0.4 and out:
            out[min(pos, len(out) - 1)] = rng.randrange(256)
        elif op < 0.55:
            out[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        elif op < 0.7 and out:
            del out[pos:pos + rng.randint(1, 8)]
        elif op < 0.78:
            del out[pos:]
        else:
            token = rng.choice([b"{", b"}", b"[", b"]", b",", b":", b'"', b"\\", b"\\u0000",
                                b"null", b"1e400", b"NaN", b"-", b"\xff", b"\xc3", b"\x00",
                                weird_number_text(rng).encode()])
            out[pos:pos] = token
    return bytes(out)


_TOML_VALUES = ["0", "-1", "1", "1e400", "nan", "inf", "-inf", "+inf", "1e308", "-0.0",
                "99999999999999999999", "9223372036854775807", "-9223372036854775808",
                '""', '"x"', '"../../etc/passwd"', '"mx28_arm.toml"', "[]", "[1]", "[1, 2]",
                "[0, 0]", "[5, 5]", "[1, 2, 3]", "[[1, 2]]", "{}", "true", "false",
                "1979-05-27", "0.5", "3.5", "100", "[1.0, 0.0, 0.0]", '"finger_left"', "[nan]"]


def mutate_toml(rng: random.Random, text: str) -> str:
    """Line-level mutations of a TOML file (values, keys, tables, deletions)."""
    lines = text.splitlines()
    for _ in range(rng.choice([1, 1, 2, 3])):
        if not lines:
            break
        i = rng.randrange(len(lines))
        line = lines[i]
        op = rng.random()
        if op < 0.5 and "=" in line:
            key = line.split("=", 1)[0]
            lines[i] = f"{key}= {rng.choice(_TOML_VALUES)}"
        elif op < 0.6:
            del lines[i]
        elif op < 0.7:
            lines.insert(i, line)
        elif op < 0.78:
            lines.insert(i, rng.choice(["[[totems]]", "cell = [9, 9]", "[grid]", "[[joints]]",
                                        "unknown_key = 1", "[[allowed_contacts]]",
                                        'link = "nope"', "[extra]", "cell = [5, 5]"]))
        elif op < 0.88 and "=" in line:
            key, value = line.split("=", 1)
            lines[i] = f"{key}={value.replace('0', rng.choice(['', '9', '-', '.']), 1)}"
        else:
            blob = mutate_bytes(rng, line.encode("utf-8"))
            lines[i] = blob.decode("utf-8", errors="replace")
    return "\n".join(lines) + "\n"


def dumps_loose(value: Any) -> bytes:
    """JSON text that may hold NaN/Infinity literals (as broken clients send)."""
    return json.dumps(value, allow_nan=True).encode()
