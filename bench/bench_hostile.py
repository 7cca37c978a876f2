"""Benchmark: the CPU time of refusing hostile requests, in process.

Not a test: ``python -m bench.bench_hostile [--repeats 5] [--json F]``.
For each hostile payload (the largest request just under each of its
kind's limits and just over it, deep nesting, a 10.8 MB ``to_joints``, a
16 MiB trajectory with a bad last entry, ...) it reports the median CPU time
(``time.process_time``) of ``parse_request`` and the error code it gave.
The largest valid requests are measured beside them, for scale.

``--service`` measures, end to end, what a hostile client costs the
others: an ``armplan serve`` on a Unix socket of its own, a small plan's
reply time alone (sequential queries, median and max), then the same
while two more clients send every hostile planner request of ``CASES``
over and over; the difference is the delay a hostile request adds to
another client's plan.

``--messages FILE`` measures another copy of ``transport/messages.py``
(``git show REV:transport/messages.py > FILE``) on the same payloads,
which are always built to the current module's limits. The payloads are
also what ``tests/transport/test_hostile_input.py`` checks the codes of.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import orjson

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from transport import messages  # noqa: E402

SMALL = messages.LIMITS["plan_request"]
TRAJECTORY = messages.LIMITS["trajectory"]
FLOAT = 0.12345678901234566
"""A joint value as a 17-digit repr: the most bytes per value."""


@dataclass(frozen=True)
class Case:
    """A payload of one kind, and the error code the parser must give."""

    name: str
    kind: str
    build: Callable[[], bytes]
    code: str | None
    """None: accepted."""


def padded(body: bytes, size: int) -> bytes:
    """``body`` (a JSON object) with spaces before its closing brace, to ``size`` bytes."""
    return body[:-1] + b" " * (size - len(body)) + b"}"


def to_joints(count: int, value: float = FLOAT) -> bytes:
    """A plan request with ``count`` joint values: ``count + 3`` values as
    counted on the bytes (the root, its two members, the array's entries)."""
    return orjson.dumps({"version": 1, "to_joints": [value] * count})


def nested(depth: int) -> bytes:
    """A plan request ``depth`` levels deep, its ``to_joints`` the nesting."""
    inner = depth - 1
    return b'{"version":1,"to_joints":' + b"[" * inner + b"0" + b"]" * inner + b"}"


def world(totems: int) -> bytes:
    """A valid world request of ``totems`` (at most 80) with every field."""
    return orjson.dumps({"version": 1, "expected_revision": 0, "totems": [
        {"id": f"totem-{k:02d}-" + "x" * 23, "cell": [1 + k % 9, 1 + k // 9],
         "offset_m": [-1.2345678901234567e-05, 1.2345678901234567e-05],
         "radius_m": 0.012345678901234567, "height_m": 0.052345678901234567,
         "status": "unknown"} for k in range(totems + (totems > 40))
        if (1 + k % 9, 1 + k // 9) != (5, 5)]})  # the robot's cell


def trajectory(rows: int, joints: int = 5) -> dict:
    """A valid trajectory of ``rows`` samples (of 17-digit values)."""
    row = [FLOAT] * joints
    return {"version": 1, "joint_names": [f"j{k}" for k in range(joints)],
            "t": [0.01 * k for k in range(rows)], "q": [row] * rows, "qd": [row] * rows,
            "qdd": [row] * rows,
            "segments": [{"name": "move", "t0": 0.0, "t1": 0.01 * (rows - 1)}]}


def rows_under(size: int, joints: int) -> int:
    """The most samples of a trajectory under ``size`` bytes."""
    per_row = len(orjson.dumps(trajectory(1000, joints))) / 1000
    rows = int(size / per_row)
    while (excess := len(orjson.dumps(trajectory(rows, joints))) - (size - 64)) > 0:
        rows -= 1 + int(excess / per_row)
    return rows


def bad_last_entry(rows: int, key: str = "qdd", joints: int = 5) -> bytes:
    """A trajectory of ``rows`` samples whose last entry of ``key`` is a string."""
    message = trajectory(rows, joints)
    if key == "t":
        message["t"] = [*message["t"][:-1], "x"]
    else:
        message[key] = [*message[key][:-1], [*message[key][-1][:-1], "x"]]
    return orjson.dumps(message)


def rows_of_nodes(nodes: int) -> int:
    """The most samples of a :func:`bad_last_entry` trajectory of at most
    ``nodes`` arrays, objects and strings: 3 rows a sample, and 25 more (the
    root, 5 arrays and a segment; 7 keys, 5 names, a segment's 3 keys and
    name, the bad entry)."""
    return (nodes - 25) // 3


def tiny_rows(nodes: int) -> bytes:
    """A trajectory of 2 samples whose q holds one-joint rows, the last one
    empty, to make ``nodes`` arrays, objects and strings: the most per byte."""
    count = nodes - 17  # 6 keys, a name; the root, 5 arrays, the 4 rows of qd and qdd
    return orjson.dumps({"version": 1, "joint_names": ["a"], "t": [0, 1],
                         "q": [[0]] * (count - 1) + [[]], "qd": [[0], [0]], "qdd": [[0], [0]]})


def with_segments(values: int) -> bytes:
    """A trajectory of ``values`` values as the schemas see it (its bulk arrays
    cut to two samples), most of them in segments, the last segment bad."""
    message = trajectory(100)
    seen = {**message, **{k: message[k][:2] for k in ("t", "q", "qd", "qdd")}}
    base = messages._count_values({**seen, "segments": []}, values)
    count, extra = divmod(values - base, 4)  # a segment: its entry and 3 members
    segments = [{"name": "s", "t0": 0.0, "t1": 0.01}] * count
    if extra:  # the rest as members of the last segment
        segments[-1] = {**segments[-1], **{f"x{k}": 0 for k in range(extra)}}
    segments[-1] = {**segments[-1], "t1": "x"}
    return orjson.dumps({**message, "segments": segments})


def joint_names(size: int) -> bytes:
    """A trajectory whose joint names fill about ``size`` bytes."""
    return orjson.dumps({**trajectory(2), "joint_names": ["a"] * ((size - 4096) // 4)})


CASES = [
    Case("plan: valid, to a cell", "plan_request",
         lambda: b'{"version":1,"from":"home","to_cell":[9,9],"id":"job-1"}', None),
    Case("world: valid, 80 totems", "world_request", lambda: world(80), None),
    Case("plan: max bytes - 1 and max values", "plan_request",
         lambda: padded(to_joints(SMALL.max_values - 3), SMALL.max_bytes - 1),
         "malformed_request"),
    Case("plan: max bytes + 1", "plan_request",
         lambda: padded(b'{"version":1,"to_cell":[9,9]}', SMALL.max_bytes + 1),
         "request_too_large"),
    Case("plan: max values", "plan_request", lambda: to_joints(SMALL.max_values - 3),
         "malformed_request"),
    Case("plan: max values + 1", "plan_request", lambda: to_joints(SMALL.max_values - 2),
         "request_too_large"),
    Case("plan: max depth", "plan_request", lambda: nested(SMALL.max_depth),
         "malformed_request"),
    Case("plan: max depth + 1", "plan_request", lambda: nested(SMALL.max_depth + 1),
         "request_too_large"),
    Case("plan: 10,000 deep", "plan_request", lambda: nested(10_000), "request_too_large"),
    Case("plan: to_joints of 900k (10.8 MB)", "plan_request",
         lambda: to_joints(900_000, 0.123456789), "request_too_large"),
    Case("trajectory: valid, 5 min at 100 Hz", "trajectory",
         lambda: orjson.dumps(trajectory(30_000)), None),
    Case("trajectory: 16 MiB of 16 joints, last qdd bad", "trajectory",
         lambda: bad_last_entry(rows_under(TRAJECTORY.max_bytes, 16), "qdd", 16),
         "malformed_request"),
    Case("trajectory: 16 MiB of 16 joints, last t bad", "trajectory",
         lambda: bad_last_entry(rows_under(TRAJECTORY.max_bytes, 16), "t", 16),
         "malformed_request"),
    Case("trajectory: max nodes, last qdd bad", "trajectory",
         lambda: bad_last_entry(rows_of_nodes(TRAJECTORY.max_nodes)), "malformed_request"),
    Case("trajectory: max nodes of 1-joint rows", "trajectory",
         lambda: tiny_rows(TRAJECTORY.max_nodes), "malformed_request"),
    Case("trajectory: max nodes + 1", "trajectory",
         lambda: tiny_rows(TRAJECTORY.max_nodes + 1), "request_too_large"),
    Case("trajectory: 16 MiB of 1-joint rows", "trajectory",
         lambda: tiny_rows((TRAJECTORY.max_bytes - 4096) // 4), "request_too_large"),
    Case("trajectory: max values, last segment bad", "trajectory",
         lambda: with_segments(TRAJECTORY.max_values), "malformed_request"),
    Case("trajectory: max values + 1", "trajectory",
         lambda: with_segments(TRAJECTORY.max_values + 1), "request_too_large"),
    Case("trajectory: 16 MiB of joint names", "trajectory",
         lambda: joint_names(TRAJECTORY.max_bytes), "request_too_large"),
    Case("trajectory: 16 MiB of [", "trajectory", lambda: b"[" * TRAJECTORY.max_bytes,
         "request_too_large"),
    Case("trajectory: max bytes + 1", "trajectory",
         lambda: b" " * (TRAJECTORY.max_bytes + 1), "request_too_large"),
]


def outcome(module: ModuleType, kind: str, payload: bytes) -> str:
    """The code ``module.parse_request`` gives (``ok``: accepted)."""
    try:
        module.parse_request(kind, payload)
    except Exception as error:
        return str(getattr(error, "code", f"internal: {type(error).__name__}"))
    return "ok"


def cpu_ms(module: ModuleType, kind: str, payload: bytes, repeats: int) -> tuple[float, str]:
    """Median CPU time of parsing ``payload`` [ms], and the code it gave."""
    samples, code = [], ""
    for _ in range(repeats):
        start = time.process_time()
        code = outcome(module, kind, payload)
        samples.append(1e3 * (time.process_time() - start))
    return statistics.median(samples), code


def load(path: str) -> ModuleType:
    """A copy of the messages module from a file, beside the current one."""
    spec = importlib.util.spec_from_file_location("messages_under_test", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def service_figures(plans: int) -> dict[str, float]:
    """A small plan's reply time [ms] alone and beside hostile clients."""
    import threading

    from bench.bench_service import PREFIX, Server, _session

    hostile = [case.build() for case in CASES if case.kind == "plan_request" and case.code]
    server = Server.start(2)
    try:
        server.wait_ready()
        client = _session(server.endpoint)
        plan = json.dumps({"version": 1, "to_cell": [9, 9]})

        def replies_ms(count: int) -> list[float]:
            times = []
            for _ in range(count):
                started = time.perf_counter()
                replies = list(client.get(f"{PREFIX}/plan", payload=plan, timeout=60))
                times.append(1e3 * (time.perf_counter() - started))
                assert len(replies) == 1 and replies[0].ok is not None
            return times

        replies_ms(3)  # warm
        alone = replies_ms(plans)
        stop, sent = threading.Event(), [0]

        def flood() -> None:
            session = _session(server.endpoint)
            try:
                while not stop.is_set():
                    for payload in hostile:
                        list(session.get(f"{PREFIX}/plan", payload=payload, timeout=60))
                        sent[0] += 1
            finally:
                session.close()

        floods = [threading.Thread(target=flood) for _ in range(2)]
        for thread in floods:
            thread.start()
        time.sleep(0.5)
        beside = replies_ms(plans)
        stop.set()
        for thread in floods:
            thread.join()
        client.close()
    finally:
        server.stop()
    return {"alone_median_ms": statistics.median(alone), "alone_max_ms": max(alone),
            "beside_median_ms": statistics.median(beside), "beside_max_ms": max(beside),
            "hostile_requests": sent[0], "plans": plans}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--service", action="store_true",
                        help="also the small plan's reply time beside hostile clients")
    parser.add_argument("--plans", type=int, default=40, help="small plans timed (--service)")
    parser.add_argument("--messages", default=None,
                        help="another transport/messages.py to measure")
    parser.add_argument("--only", default=None, help="cases whose name holds this text")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    module = load(args.messages) if args.messages else messages
    outcome(module, "plan_request", CASES[0].build())  # warm: first-call costs
    print(f"{'payload':48s} {'bytes':>9s} {'CPU ms':>9s}  code")
    results = []
    for case in CASES:
        if args.only and args.only not in case.name:
            continue
        payload = case.build()
        ms, code = cpu_ms(module, case.kind, payload, args.repeats)
        print(f"{case.name:48s} {len(payload):9d} {ms:9.3f}  {code}", flush=True)
        results.append({"name": case.name, "kind": case.kind, "bytes": len(payload),
                        "cpu_ms": ms, "code": code})
    service = service_figures(args.plans) if args.service else None
    if service is not None:
        print(f"small plan alone: median {service['alone_median_ms']:.1f} ms, max "
              f"{service['alone_max_ms']:.1f} ms; beside {service['hostile_requests']} hostile "
              f"requests: median {service['beside_median_ms']:.1f} ms, max "
              f"{service['beside_max_ms']:.1f} ms")
    if args.json:
        Path(args.json).write_text(json.dumps({"unit": "cpu_ms_median", "repeats": args.repeats,
                                               "messages": args.messages or "current",
                                               "cases": results, "service": service},
                                              indent=1) + "\n")


if __name__ == "__main__":
    main()
