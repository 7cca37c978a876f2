"""Fuzz targets: every parser and validator that input from outside reaches.

=====================  ==========================================================
target                 what one case runs
=====================  ==========================================================
plan_request           ``parse_request("plan_request", bytes)``
ik_request             ``parse_request("ik_request", bytes)``
map_request            ``parse_request("map_request", bytes)``
trajectory_request     ``parse_request("trajectory", bytes)``
service_plan           parse + ``PlannerService._plan`` (a recording planner stands
                       in for the optimizer; a fuzzed driver state feeds ``from:
                       current``); the oracle checks what reaches the planner
service_plan_real      the same with the real planner (time-bounded: ~0.1-2 s a plan)
service_ik             parse + ``PlannerService._ik`` (real closed-form IK)
world_request          the world request's parser
service_world          parse + the world store's put: one revision per put, a
                       refused edit changes nothing
driver_execute         the driver's execute path without the bus: parse +
                       ``Trajectory.from_json`` + ``validate_trajectory``; an
                       accepted trajectory is re-checked independently
validate_trajectory    ``validate_trajectory`` on numerically mutated Trajectory
                       objects (the same independent re-check)
robot_toml             ``load_robot`` on a mutated ``scenes/mx28_arm.toml``
scene_toml             ``load_scene`` on a mutated ``scenes/lab.toml`` (+ robot file)
emulator_packets       ``PacketParser.feed`` in random chunks + ``BusModel.handle``;
                       a packet with a bad checksum must change no register
driver_replies         the driver's ``Bus.ping`` / ``read_bytes`` / ``read_state``
                       through dynamixel-sdk on a fake port fed fuzzed status
                       packets; returned data must come from a packet whose
                       checksum is right
=====================  ==========================================================
"""

from __future__ import annotations

import json
import math
import random
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.fuzz.engine import Escape, Target
from bench.fuzz.gen import dumps_loose, mutate_bytes, mutate_json, mutate_toml, random_json

__all__ = ["TARGETS", "target_names"]

REPO = Path(__file__).resolve().parents[2]
ROBOT_FILE = REPO / "scenes" / "mx28_arm.toml"
SCENE_FILE = REPO / "scenes" / "lab.toml"

_cache: dict[str, Any] = {}


def _scene():  # type: ignore[no-untyped-def]
    if "scene" not in _cache:
        from scenes.scene import load_scene

        _cache["scene"] = load_scene(SCENE_FILE)
    return _cache["scene"]


def _robot():  # type: ignore[no-untyped-def]
    return _scene().robot


# -- JSON requests ---------------------------------------------------------------

PLAN_SEEDS: list[Any] = [
    {"version": 1, "to_cell": [9, 9]},
    {"version": 1, "from": "home", "to_cell": [1, 1], "id": "job"},
    {"version": 1, "from": [0, 1.0472, -0.5236, 0.5236, 0],
     "to_joints": [0.5, 1.2, -0.6, 0.4, 0.2]},
    {"version": 1, "from": "current", "pick": [2, 2], "place": [9, 9], "execute": True, "id": "j"},
    {"version": 1, "pick": [2, 2], "place": [9, 9]},
    {"version": 1, "pick": "t1", "place": [9, 9]},
    {"version": 1, "tasks": [{"pick": "t1", "place": [9, 9]}, {"pick": [9, 9], "place": [1, 1]}]},
]
IK_SEEDS: list[Any] = [
    {"version": 1, "cell": [2, 2]},
    {"version": 1, "position": [0.2, 0.0, 0.065]},
    {"version": 1, "position": [0.2, 0.0, 0.065], "yaw": 0.3},
]
MAP_SEEDS: list[Any] = [{"version": 1}]


def synthetic_trajectory(
    delta: tuple[float, ...] = (0.3, -0.2, 0.2, 0.1, 0.3), duration_s: float = 2.0,
    dt_s: float = 0.01, gripper: bool = True,
) -> dict[str, Any]:
    """A valid rest-to-rest minimum-jerk trajectory from home, as JSON."""
    robot = _robot()
    t = np.arange(0.0, duration_s + 1e-9, dt_s)
    tau = t / duration_s
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    sd = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration_s
    sdd = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration_s**2
    d = np.array(delta)
    q = robot.q_home + s[:, None] * d
    out = {
        "version": 1,
        "joint_names": list(robot.joint_names),
        "t": t.tolist(),
        "q": q.tolist(),
        "qd": (sd[:, None] * d).tolist(),
        "qdd": (sdd[:, None] * d).tolist(),
        "gripper": [{"t": float(t[-1]), "action": "close"}] if gripper else [],
        "segments": [{"name": "move", "t0": 0.0, "t1": float(t[-1])}],
        "min_clearance_m": 0.01,
        "timing_ms": {"ik": 1.0},
    }
    return out


def _trajectory_seed(rng: random.Random) -> dict[str, Any]:
    if "traj" not in _cache:
        _cache["traj"] = synthetic_trajectory()
        # a short one too: the mutations then touch a larger share of samples
        _cache["traj_short"] = synthetic_trajectory(
            (0.02, 0.0, -0.01, 0.0, 0.02), duration_s=0.3, dt_s=0.05)
    return _cache["traj"] if rng.random() < 0.3 else _cache["traj_short"]


def _json_payload(rng: random.Random, seeds: list[Any]) -> bytes:
    roll = rng.random()
    seed = rng.choice(seeds)
    if roll < 0.55:
        return dumps_loose(mutate_json(rng, seed))
    if roll < 0.8:
        return mutate_bytes(rng, dumps_loose(seed))
    if roll < 0.9:
        return dumps_loose(random_json(rng))
    if roll < 0.95:
        return bytes(rng.randrange(256) for _ in range(rng.randint(0, 64)))
    # a number written as text JSON allows but Python turns into a big int or inf
    text = dumps_loose(seed).decode()
    return text.replace("9", rng.choice(["1e400", "9" * 400, "-1e400", "9.0"]), 1).encode()


def _parse_target(kind: str, seeds: list[Any]) -> Target:
    def run(payload: bytes) -> None:
        from transport.messages import parse_request

        parse_request(kind, payload)

    return Target(kind, lambda rng: _json_payload(rng, seeds), run)


def _trajectory_payload(rng: random.Random) -> bytes:
    seed = _trajectory_seed(rng)
    roll = rng.random()
    if roll < 0.6:
        return dumps_loose(mutate_json(rng, seed, rng.choice([1, 1, 2, 4])))
    if roll < 0.9:
        return mutate_bytes(rng, dumps_loose(seed))
    return dumps_loose(random_json(rng))


# -- planner service -------------------------------------------------------------


class _Result:
    """What the service reads of a PlanResult."""

    def __init__(self, trajectory: Any) -> None:
        self.trajectory = trajectory
        self.grasps: tuple[dict[str, Any], ...] = ()


class RecordingPlanner:
    """Stands in for :class:`planner.plan.Planner`: checks what the service hands
    it (the planner's contract) and runs only the planner's cheap input checks."""

    def __init__(self, scene: Any) -> None:
        from scenes.trajectory import Trajectory

        self.scene = scene
        traj = synthetic_trajectory((0.01, 0, 0, 0, 0), 0.2, 0.1, gripper=False)
        self.result = _Result(Trajectory.from_json(traj))

    def _q(self, q: Any, name: str) -> None:
        if not (isinstance(q, np.ndarray) and q.dtype == float and q.shape == (5,)
                and np.all(np.isfinite(q))):
            raise Escape(f"{name} reached the planner as {q!r}")

    def _cell(self, cell: Any, name: str) -> None:
        if not (isinstance(cell, tuple) and len(cell) == 2):
            raise Escape(f"{name} reached the planner as {cell!r}")
        self.scene.check_cell(cell)

    def _world(self, world: Any) -> None:
        from collision.world import WorldState

        if not isinstance(world, WorldState):
            raise Escape(f"the world reached the planner as {world!r}")

    def plan_to_cell(self, q_start: Any, cell: Any, world: Any) -> _Result:
        self._q(q_start, "start")
        self._cell(cell, "to_cell")
        self._world(world)
        return self.result

    def plan_to_joints(self, q_start: Any, q_goal: Any, world: Any) -> _Result:
        self._q(q_start, "start")
        self._q(q_goal, "to_joints")
        self._world(world)
        return self.result

    def pick_and_place(self, q_start: Any, pick: Any, place: Any, totems: Any = None) -> _Result:
        self._q(q_start, "start")
        self._cell(pick, "pick")
        self._cell(place, "place")
        if not (isinstance(totems, tuple) and all(hasattr(t, "cell") for t in totems)):
            raise Escape(f"the totems reached the planner as {totems!r}")
        return self.result


class _NoDriver:
    """A session whose ``get`` finds no driver (as when it is gone)."""

    def get(self, *args: Any, **kwargs: Any) -> list[Any]:
        return []


def _service(real: bool):  # type: ignore[no-untyped-def]
    key = f"service_{real}"
    if key not in _cache:
        from transport.planner_service import PlannerService, ServiceOptions

        service = PlannerService(_scene(), _NoDriver(), None,
                                 ServiceOptions(warm_up=False, processes=False))
        if not real:
            service._local.planner = RecordingPlanner(_scene())
        _cache[key] = service
    service = _cache[key]
    if not real and getattr(service._local, "planner", None) is None:
        service._local.planner = RecordingPlanner(_scene())
    return service


STATE_SEEDS: list[Any] = [
    {"version": 1, "status": "idle", "q_rad": [0.0, 1.0472, -0.5236, 0.5236, 0.0]},
    {"version": 1, "status": "executing", "q_rad": [0.1, 1.1, -0.5, 0.5, 0.1]},
]


def _service_input(rng: random.Random) -> tuple[Any, bytes]:
    state = None
    if rng.random() < 0.5:
        state = mutate_json(rng, rng.choice(STATE_SEEDS)) if rng.random() < 0.7 else \
            rng.choice(STATE_SEEDS)
    return state, _json_payload(rng, PLAN_SEEDS)


def _run_service_plan(case: tuple[Any, bytes], real: bool) -> None:
    from transport.messages import parse_request

    state, payload = case
    service = _service(real)
    request = parse_request("plan_request", payload)
    with service._state_lock:
        # what _on_state keeps: any JSON object the driver (or anyone) publishes
        service._state = (time.monotonic(), state) if isinstance(state, dict) else None
    reply = service._plan(request)
    if "trajectory" not in reply and "tasks" not in reply:
        raise Escape("a plan reply without a trajectory or tasks")
    if request.get("execute") and reply.get("execution", {}).get("error", {}).get(
            "code") != "driver_unavailable":
        raise Escape(f"execute without a driver answered {reply.get('execution')!r}")


def _run_service_ik(payload: bytes) -> None:
    from transport.messages import parse_request

    service = _service(False)
    reply = service._ik(parse_request("ik_request", payload))
    for q in reply["solutions"]:
        if len(q) != 5 or not all(math.isfinite(v) for v in q):
            raise Escape(f"IK returned {q!r}")
    json.dumps(reply, allow_nan=False)  # the reply must be sendable as strict JSON


WORLD_SEEDS: list[Any] = [
    {"version": 1},
    {"version": 1, "totems": [{"id": "t1", "cell": [2, 2]}, {"id": "b", "cell": [9, 5],
                                                              "radius_m": 0.012}]},
    {"version": 1, "expected_revision": 0, "totems": [{"cell": [3, 3], "status": "unknown"}]},
]


def _run_service_world(payload: bytes) -> None:
    """The world queryable's work: a put changes the world by exactly one
    revision to a valid table, anything else changes nothing."""
    from scenes.exceptions import ArmplanError
    from transport.messages import parse_request

    service = _service(False)
    before = service.world.get()
    request = parse_request("world_request", payload)
    try:
        after = (service.world.put(request["totems"], request.get("expected_revision"))
                 if "totems" in request else service.world.get())
    except ArmplanError:
        if service.world.get() != before:
            raise Escape("a refused world edit changed the world") from None
        raise
    expected = before.revision + (1 if "totems" in request else 0)
    if after.revision != expected or service.world.get() != after:
        raise Escape(f"revision {before.revision} -> {after.revision} for {request!r}")
    after.validate(service.scene)


# -- trajectories ----------------------------------------------------------------


def independent_check(robot: Any, checked: Any, q_present: np.ndarray) -> None:
    """Re-check an accepted trajectory against the robot file, written apart
    from driver/validation.py (raises Escape on a violation)."""
    t, q, qd, qdd = checked.t, checked.q, checked.qd, checked.qdd
    n = len(t)
    if n < 2 or q.shape != (n, robot.dof) or qd.shape != q.shape or qdd.shape != q.shape:
        raise Escape(f"accepted with shapes t{t.shape} q{q.shape}")
    for name, a in (("t", t), ("q", q), ("qd", qd), ("qdd", qdd)):
        if not np.all(np.isfinite(a)):
            raise Escape(f"accepted a non-finite {name}")
    if not np.all(np.diff(t) > 0):
        raise Escape("accepted a time that does not increase")
    if np.any(q < robot.lower - 1e-9) or np.any(q > robot.upper + 1e-9):
        raise Escape("accepted a position beyond the joint limits")
    ticks = robot.to_ticks(q)
    for j, joint in enumerate(robot.joints):
        if np.any(ticks[:, j] < joint.tick_min) or np.any(ticks[:, j] > joint.tick_max):
            raise Escape(f"accepted ticks beyond servo {joint.servo_id}'s range")
    if np.any(np.abs(qd) > robot.velocity * 1.02 + 1e-12):
        raise Escape("accepted a velocity over the limit")
    if np.any(np.abs(qdd) > robot.acceleration * 1.02 + 1e-12):
        raise Escape("accepted an acceleration over the limit")
    implied = np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None]
    if np.any(implied > robot.velocity * 1.02 + 1e-12):
        raise Escape("accepted position steps faster than the velocity limit")
    if np.max(np.abs(qd[-1])) > 0.05 + 1e-12:
        raise Escape("accepted a trajectory that does not end at rest")
    if np.max(np.abs(q[0] - q_present)) > 0.035 + 1e-12:
        raise Escape("accepted a start far from the arm")
    for event in checked.gripper:
        if not (0.0 <= event.t_s <= t[-1]) or event.action not in ("open", "close"):
            raise Escape(f"accepted gripper event {event!r}")
        _, qd_e, _ = checked.sample(event.t_s)
        if np.max(np.abs(qd_e)) > 0.05 + 1e-12:
            raise Escape("accepted a gripper event while moving")
    # sampled between samples, the command stays finite and inside the limits
    for t_s in np.linspace(0.0, float(t[-1]), 7):
        q_s, qd_s, _ = checked.sample(float(t_s))
        if not (np.all(np.isfinite(q_s)) and np.all(np.isfinite(qd_s))):
            raise Escape(f"sample at {t_s} is not finite")


def _run_driver_execute(payload: bytes) -> None:
    from driver.validation import validate_trajectory
    from scenes.trajectory import Trajectory
    from transport.messages import parse_request

    robot = _robot()
    data = parse_request("trajectory", payload)
    trajectory = Trajectory.from_json(data)
    checked = validate_trajectory(robot, trajectory, robot.q_home)
    independent_check(robot, checked, robot.q_home)


def _mutated_trajectory(rng: random.Random) -> tuple[Any, np.ndarray]:
    from scenes.trajectory import GripperEvent, Trajectory

    robot = _robot()
    seed = _trajectory_seed(rng)
    t = np.array(seed["t"])
    arrays = {k: np.array(seed[k]) for k in ("q", "qd", "qdd")}
    names = tuple(seed["joint_names"])
    gripper = [GripperEvent(e["t"], e["action"]) for e in seed["gripper"]]
    q_present = robot.q_home.copy()
    for _ in range(rng.choice([1, 1, 2, 3])):
        op = rng.random()
        n = len(t)
        if n == 0 or any(a.shape != (n, 5) for a in arrays.values()):
            break  # already malformed: leave it so
        if op < 0.2:
            key = rng.choice(["q", "qd", "qdd"])
            if arrays[key].ndim != 2 or arrays[key].shape != (n, 5):
                continue
            k, j = rng.randrange(n), rng.randrange(5)
            arrays[key][k, j] = rng.choice([np.nan, np.inf, -np.inf, 1e308, 1e-300, 0.0,
                                            arrays[key][k, j] * rng.uniform(0.9, 1.1),
                                            arrays[key][k, j] + rng.uniform(-0.1, 0.1)])
        elif op < 0.3:
            k = rng.randrange(n)
            t[k] = rng.choice([np.nan, np.inf, t[k] + rng.uniform(-0.02, 0.02), 0.0, -1.0])
        elif op < 0.45:
            # play it faster (or slower): velocities and accelerations scale accordingly
            f = rng.choice([0.1, 0.3, 0.5, 0.9, 0.98, 1.0, 1.5, 3.0])
            t = t * f
            arrays["qd"] = arrays["qd"] / f
            arrays["qdd"] = arrays["qdd"] / (f * f)
        elif op < 0.55:
            q_present = q_present + np.array([rng.uniform(-0.05, 0.05) for _ in range(5)])
        elif op < 0.62:
            offset = rng.uniform(-3, 3)
            j = rng.randrange(5)
            arrays["q"][:, j] += offset
        elif op < 0.7:
            gripper.append(GripperEvent(rng.choice([t[0], t[-1], rng.uniform(-1, 3), np.nan,
                                                    float(t[len(t) // 2])]),
                                        rng.choice(["open", "close", "grip", ""])))
        elif op < 0.77:
            names = rng.choice([names[:4], (*names[:4], "gripper"), names[::-1], (*names, "x"),
                                names])
        elif op < 0.85:
            cut = rng.randrange(0, n + 1)
            t = t[:cut]
            arrays = {k: v[:cut] for k, v in arrays.items()}
        elif op < 0.92:
            t = t + rng.choice([-1e9, 1e9, 1e300, -5.0, 0.0])
            gripper = [GripperEvent(e.t_s + 0.0, e.action) for e in gripper]
        else:
            key = rng.choice(["q", "qd", "qdd"])
            arrays[key] = arrays[key][:, : rng.randrange(6)] if rng.random() < 0.5 else \
                arrays[key].T
    trajectory = Trajectory(names, t, arrays["q"], arrays["qd"], arrays["qdd"], tuple(gripper))
    return trajectory, q_present


def _run_validate(case: tuple[Any, np.ndarray]) -> None:
    from driver.validation import validate_trajectory

    trajectory, q_present = case
    robot = _robot()
    checked = validate_trajectory(robot, trajectory, q_present)
    independent_check(robot, checked, q_present)


# -- TOML files ----------------------------------------------------------------


def _tmpdir() -> Path:
    if "tmp" not in _cache:
        _cache["tmp_handle"] = tempfile.TemporaryDirectory(prefix="armplan-fuzz-")
        _cache["tmp"] = Path(_cache["tmp_handle"].name)
    return _cache["tmp"]


def _run_robot_toml(text: str) -> None:
    from scenes.model import load_robot

    path = _tmpdir() / "robot.toml"
    path.write_text(text, encoding="utf-8", errors="surrogateescape")
    robot = load_robot(path)
    if not (np.all(np.isfinite(robot.lower)) and np.all(robot.lower < robot.upper)):
        raise Escape("a robot with non-finite or empty limits loaded")


def _scene_input(rng: random.Random) -> tuple[str, str]:
    scene = SCENE_FILE.read_text()
    robot = ROBOT_FILE.read_text()
    if rng.random() < 0.85:
        scene = mutate_toml(rng, scene)
    if rng.random() < 0.25:
        robot = mutate_toml(rng, robot)
    return scene, robot


def _run_scene_toml(case: tuple[str, str]) -> None:
    from scenes.scene import load_scene

    scene_text, robot_text = case
    directory = _tmpdir()
    (directory / "mx28_arm.toml").write_text(robot_text, encoding="utf-8",
                                             errors="surrogateescape")
    path = directory / "scene.toml"
    path.write_text(scene_text, encoding="utf-8", errors="surrogateescape")
    scene = load_scene(path)
    for totem in scene.totems:
        scene.check_cell(totem.cell)


# -- Protocol 1.0: the emulator's side -------------------------------------------

_INSTRUCTIONS = [0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x83, 0x92, 0x00, 0x07, 0x08, 0xFF]


def _instruction_packet(rng: random.Random) -> bytes:
    from driver.protocol1 import encode_instruction

    servo_id = rng.choice([1, 2, 3, 4, 5, 6, 0xFE, 0, 7, 0xFD, rng.randrange(256)])
    inst = rng.choice(_INSTRUCTIONS)
    if inst in (0x03, 0x04):
        address = rng.choice([24, 25, 30, 32, 34, 6, 8, 3, 4, 47, 73, rng.randrange(80)])
        params = bytes([address]) + bytes(rng.randrange(256) for _ in range(rng.randint(0, 6)))
    elif inst == 0x02:
        params = bytes([rng.randrange(80), rng.choice([1, 2, 8, 0, 74, 255])])[: rng.randint(0, 3)]
    elif inst == 0x83:
        length = rng.choice([4, 2, 1, 0, 5])
        body = b"".join(
            bytes([rng.randint(1, 7)]) + bytes(rng.randrange(256) for _ in range(length))
            for _ in range(rng.randint(0, 6)))
        params = bytes([rng.choice([30, 24, 32, 3]), length]) + body[: rng.choice([len(body), 3])]
    elif inst == 0x92:
        params = bytes([0]) + b"".join(bytes([rng.choice([8, 2, 0, 80]), rng.randint(1, 7),
                                              rng.choice([36, 0, 70, 255])])
                                       for _ in range(rng.randint(0, 6)))
    else:
        params = bytes(rng.randrange(256) for _ in range(rng.choice([0, 0, 1, 3])))
    return encode_instruction(servo_id, inst, params[:240])


def _emulator_input(rng: random.Random) -> list[bytes]:
    stream = b""
    for _ in range(rng.randint(1, 6)):
        packet = _instruction_packet(rng)
        if rng.random() < 0.4:
            packet = mutate_bytes(rng, packet)
        if rng.random() < 0.15:
            packet = bytes(rng.randrange(256) for _ in range(rng.randint(1, 12))) + packet
        stream += packet
    chunks, i = [], 0
    while i < len(stream):
        step = rng.choice([1, 2, 5, 17, len(stream)])
        chunks.append(stream[i:i + step])
        i += step
    return chunks


_GUARDED = 36
"""Control table bytes 0..35 (EEPROM, torque enable, goal, speed, torque limit)
must not change on a packet with a wrong checksum."""


def _run_emulator(chunks: list[bytes]) -> str:
    from driver.bus_model import BusModel
    from driver.protocol1 import MAX_LENGTH, PacketParser

    model = BusModel({i: 2048 for i in range(1, 7)}, now_s=0.0)
    parser = PacketParser()
    now = 0.0
    seen = {"packets": 0, "bad_checksum": 0, "error_status": 0, "changed": 0}
    for chunk in chunks:
        for packet in parser.feed(chunk):
            seen["packets"] += 1
            if packet.size != len(packet.params) + 6:
                raise Escape(f"packet size {packet.size} with {len(packet.params)} params")
            before = [bytes(s.memory[:_GUARDED]) for s in model.servos]
            replies = model.handle(packet, now)
            after = [bytes(s.memory[:_GUARDED]) for s in model.servos]
            if not packet.checksum_ok:
                seen["bad_checksum"] += 1
                if before != after:
                    raise Escape(f"a packet with a bad checksum changed registers: {packet!r}")
            seen["changed"] += before != after
            seen["error_status"] += any(reply[4] for reply, _ in replies)
            now += 0.001
        if parser.pending > MAX_LENGTH + 4:
            raise Escape(f"the parser holds {parser.pending} bytes")
    if not seen["packets"]:
        return "no_packet_framed"
    if seen["changed"]:
        return "registers_written"
    if seen["error_status"]:
        return "error_status_only"
    if seen["bad_checksum"]:
        return "bad_checksum_ignored"
    return "read_or_ignored"


# -- Protocol 1.0: the driver's side (dynamixel-sdk on a fake port) ---------------


def _fake_port_class():  # type: ignore[no-untyped-def]
    import dynamixel_sdk

    class FakePort(dynamixel_sdk.PortHandler):
        """A port whose replies are whatever the fuzzer says."""

        def __init__(self) -> None:
            super().__init__("/dev/fuzz")
            self.is_open = True
            self.rx = bytearray()
            self.tx: list[bytes] = []

        def openPort(self) -> bool:  # noqa: N802
            return True

        def closePort(self) -> None:  # noqa: N802
            self.is_open = False

        def clearPort(self) -> None:  # noqa: N802
            pass  # pyserial's flush() drops nothing that was received

        def getBytesAvailable(self) -> int:  # noqa: N802
            return len(self.rx)

        def readPort(self, length: int) -> bytes:  # noqa: N802
            out = bytes(self.rx[:length])
            del self.rx[:length]
            return out

        def writePort(self, packet: list[int]) -> int:  # noqa: N802
            self.tx.append(bytes(packet))
            return len(packet)

        def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802
            pass

        def setPacketTimeoutMillis(self, msec: float) -> None:  # noqa: N802
            pass

        def isPacketTimeout(self) -> bool:  # noqa: N802
            return not self.rx

    return FakePort


def _fake_bus():  # type: ignore[no-untyped-def]
    if "bus" not in _cache:
        import dynamixel_sdk

        from driver.bus import GOAL_ADDRESS, GOAL_LENGTH, STATE_ADDRESS, STATE_LENGTH, Bus
        from driver.sdk import Protocol1BulkRead

        bus = Bus(_robot(), "/dev/fuzz")
        port = _fake_port_class()()
        bus._port = port
        bus._owner = threading.get_ident()
        bus._sync = dynamixel_sdk.GroupSyncWrite(port, bus._ph, GOAL_ADDRESS, GOAL_LENGTH)
        bus._bulk = Protocol1BulkRead(port, bus._ph)
        for servo_id in bus._ids:
            bus._bulk.addParam(servo_id, STATE_ADDRESS, STATE_LENGTH)
        _cache["bus"] = bus
    bus = _cache["bus"]
    if threading.get_ident() != bus._owner:
        bus._owner = threading.get_ident()
    return bus


def _status(rng: random.Random, servo_id: int, length: int) -> bytes:
    from driver.protocol1 import encode_status

    error = rng.choice([0, 0, 0, 0x20, 0x04, 0x01, 0x40, 0x80, 0xFF])
    data = bytes(rng.randrange(256) for _ in range(length))
    if rng.random() < 0.1:
        data = data[: rng.randrange(length + 1)]
    return encode_status(rng.choice([servo_id] * 8 + [rng.randrange(256)]), error, data)


def _driver_input(rng: random.Random) -> tuple[str, bytes]:
    op = rng.choice(["ping", "read", "state", "state"])
    if op == "ping":
        replies = _status(rng, 1, 0) + _status(rng, 1, 2)
    elif op == "read":
        replies = _status(rng, 1, 2)
    else:
        replies = b"".join(_status(rng, i, 8) for i in range(1, 7))
    if rng.random() < 0.5:
        replies = mutate_bytes(rng, replies, rng.choice([1, 2, 3]))
    if rng.random() < 0.1:
        replies = bytes(rng.randrange(256) for _ in range(rng.randint(0, 90)))
    return op, replies


def _run_driver_replies(case: tuple[str, bytes]) -> None:
    from driver.protocol1 import PacketParser

    op, replies = case
    bus = _fake_bus()
    port = bus._port
    port.rx = bytearray(replies)
    port.is_using = False  # an earlier case that raised inside the SDK leaves it set
    good: dict[int, list[bytes]] = {}
    for packet in PacketParser().feed(replies):
        if packet.checksum_ok:
            good.setdefault(packet.servo_id, []).append(packet.params)

    def came_from_a_good_packet(servo_id: int, data: bytes) -> bool:
        return any(p[: len(data)] == data for p in good.get(servo_id, []))

    if op == "ping":
        model = bus.ping(1)
        if not came_from_a_good_packet(1, int(model).to_bytes(2, "little")):
            raise Escape(f"ping returned model {model} from no valid status packet")
    elif op == "read":
        data = bus.read_bytes(1, 36, 2)
        if not came_from_a_good_packet(1, data):
            raise Escape(f"read returned {data!r} from no valid status packet")
    else:
        readout = bus.read_state()
        raw = bus._bulk.data_dict
        for reading in readout.servos:
            data = bytes(raw[reading.servo_id][0])
            if not came_from_a_good_packet(reading.servo_id, data):
                raise Escape(f"bulk read took {data!r} for servo {reading.servo_id} from no "
                             "valid status packet")


# -- the table ---------------------------------------------------------------------

TARGETS: dict[str, Target] = {
    t.name: t
    for t in [
        _parse_target("plan_request", PLAN_SEEDS),
        _parse_target("ik_request", IK_SEEDS),
        _parse_target("map_request", MAP_SEEDS),
        Target("trajectory_request", _trajectory_payload,
               lambda p: __import__("transport.messages", fromlist=["x"]).parse_request(
                   "trajectory", p)),
        Target("service_plan", _service_input, lambda c: _run_service_plan(c, False)),
        Target("service_plan_real", _service_input, lambda c: _run_service_plan(c, True)),
        Target("service_ik", lambda rng: _json_payload(rng, IK_SEEDS), _run_service_ik),
        _parse_target("world_request", WORLD_SEEDS),
        Target("service_world", lambda rng: _json_payload(rng, WORLD_SEEDS), _run_service_world),
        Target("driver_execute", _trajectory_payload, _run_driver_execute),
        Target("validate_trajectory", _mutated_trajectory, _run_validate),
        Target("robot_toml", lambda rng: mutate_toml(rng, ROBOT_FILE.read_text()),
               _run_robot_toml),
        Target("scene_toml", _scene_input, _run_scene_toml),
        Target("emulator_packets", _emulator_input, _run_emulator),
        Target("driver_replies", _driver_input, _run_driver_replies),
    ]
}


def target_names() -> list[str]:
    return list(TARGETS)
