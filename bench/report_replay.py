"""The lab report's method, replayed as its MATLAB listing does it, executed
on the emulated bus.

Not a test: ``python bench/report_replay.py [--latency-ms 0 1] [--cells]
[--json F] [--doc docs/benchmarks.md]`` (or ``python -m bench.report_replay``).
The listing (the report's appendix A) is followed line by line:

- **A.1 Main**: read the six positions; go home; ``actionGripper('Open')``;
  read; ``oneTraj2`` to the pick cell; ``MoveTo``; ``actionGripper('close')``;
  read; the lift (servo 2 alone, from its present position in steps of 8 to
  ``+ left*300``: 38 writes, +296 ticks, downwards after a left-region
  pick); read; home; read; ``oneTraj2`` to the place cell; ``MoveTo``;
  ``actionGripper('Open')``; read; the lift again (``left = 1``); read; home.
- **A.3 oneTraj2**: the target pose from the cell (4 cm cells, the tool tip
  at ``tokenHeight`` = 6.5 cm, pointing down); outside the left region
  (``0 < i < 3`` and ``2 < j < 8``) the IK's branch with ``q5 = 0`` forced,
  a checkpoint ``qc`` = that with ``q4 = pi``, and ``jtraj(qi, qc)`` then
  ``jtraj(qc, qf)``; inside it the tip lowered to 5.2 cm, the left-side
  checkpoint ``ql = [0, -1.0472 + pi, 0.5236, -0.5236 + pi, 0]``, ``qc`` =
  ``qf`` with ``q4 = 0``, and ``jtraj(qi, ql)``, ``jtraj(ql, qc)``,
  ``jtraj(qc, qf)``. ``qi`` is always home. ``jtraj`` over ``time = 1:51``
  samples the quintic at ``t = k/51``, ``k = 1..51`` (the Robotics
  Toolbox's scaling of a time vector): the first row is one step in.
- **The IK**: the listing's ``myInv2`` / ``myInv2L`` are not printed in
  full, so this uses armplan's exact IK (``planner.ik.solve_ik``, pointing
  down, yaw free) with the branch the report's gives: nearest home (``ql``
  in the left region), ``q5 = 0`` forced outside it. Said wherever a figure
  comes from it.
- **A.5 fromTraj2Man**: ``int32(q * 4096 / (2 pi))`` (MATLAB rounds half
  away from zero), the report's offsets (+2048, +1024, 2048 - x, +1024,
  +2048), then per joint, per row, ``initial : sign * step : target`` with
  step 8 (16 on joint 4): a row whose target equals the last value appends
  it once more, a row less than a step away appends nothing (the colon's
  only element is the start, which the listing drops), every ramp starts
  with the value it starts from. Each joint walks its own ramp; the matrix
  pads the shorter columns with their last value.
- **A.8 MoveTo**: rows ``1 .. end-1``, each five blocking single-servo
  writes of Goal Position (the last row is never sent).
- **A.9 actionGripper**: one read of the gripper, then its 5-tick ramp
  from there to the goal (512 open, 0 closed), one blocking write each. The
  listing's ``GoalPos6=GoalPos6;`` is read as the transpose it must have
  been (``GoalPos6'``): as printed, the loop over ``size(GoalPos6, 1)``
  sends only the first element, the present position, and the gripper
  never moves.
- **A.4 readPositions**: six blocking reads of Present Position. The
  listing checks no transaction: a write whose status packet does not come
  is counted and passed over, a read is asked again (counted).

The servos as the report had them: the factory's settings (Moving Speed 0,
no speed cap; Return Delay Time 250, 500 us; Torque Limit = Max Torque;
Alarm Shutdown 36), torque on and the arm at home, the gripper open; the
emulator's gravity (the robot file's masses) and its table with the lab's
totem. The emulated adapter adds ``--latency-ms`` to every reply; the
16 ms case (an FTDI adapter's default latency timer) is not executed (over a
minute): its time is the executed write and read counts times the time of
one transaction measured at 16 ms.

Measured per task: the rows sent, blocking writes and reads, the wall time
from the first transaction until every joint is at rest again, the pose at
each gripper event (the tool tip against the totem's top), the final pose's
error against home, whether the gripper held the totem (the emulator's
table says), and the smallest distance to the table and the totems along
the executed path (armplan's collision checker on the horn positions
sampled every 10 ms, the finger-totem contact at the pick allowed as for
armplan).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `python bench/report_replay.py`

from bench.bench_executed import execute, execute_all, lab_emulator
from bench.sections import describe, provenance, section, write_section
from bench.stats import summary
from collision.checker import CollisionChecker, WorldState
from driver.control_table import MX28
from driver.emulator_process import EmulatorProcess
from planner.ik import solve_ik
from scenes import DEFAULT_SCENE
from scenes.exceptions import ArmplanError
from scenes.kinematics import fk
from scenes.model import Robot
from scenes.scene import Cell, Scene, load_scene
from scenes.trajectory import Trajectory
from transport.driver_cli import home_positions

__all__ = [
    "Replay",
    "TaskRecord",
    "from_traj_to_man",
    "jtraj",
    "matlab_colon",
    "matlab_int32",
    "one_traj2",
    "report_ticks",
]

MY_STEP = 8
"""``myStep`` of A.1: ticks per ramp step (twice that on joint 4)."""
GRIPPER_STEP = 5
"""``myStep`` of A.9, the gripper's ramp."""
LIFT_TICKS = 300
"""The lift's ``left * 300`` (A.1)."""
TOKEN_HEIGHT_M = 0.065
"""``tokenHeight`` of A.3: the tool tip's height at a grasp [m]."""
LEFT_HEIGHT_M = 0.052
"""``Tf(3,4) = 5.2`` in the left region [m]."""
TOTEM_TOP_M = 0.065
"""The lab totem's top above the table [m] (the lab scene's totem)."""
JTRAJ_STEPS = 51
"""``time = 1:1:51`` of A.3."""
Q_HOME = np.array([0.0, 1.0472, -0.5236, 0.5236, 0.0])
"""``qi`` and the home position of A.1 and A.3 [rad]."""
Q_LEFT = np.array([0.0, -1.0472 + math.pi, 0.5236, -0.5236 + math.pi, 0.0])
"""``ql``, the left side's checkpoint (A.3) [rad]."""
OPEN_TICK, CLOSED_TICK = 512, 0
"""The gripper goals of A.9."""
SAMPLE_PERIOD_S = 0.01
"""How often the horns' positions are sampled for the path check [s]."""
REST_TICKS_S = 1.0
"""A horn slower than this [tick/s] is at rest."""
SDK_LATENCY_TIMER_MS = 16.0
"""dynamixel-sdk's default ``LATENCY_TIMER`` [ms], as an unconfigured SDK
has it (the report's own library does not say)."""
READ_ATTEMPTS = 3
"""Tries of one read before the replay gives up (a loaded machine can hold
the emulator past the SDK's timeout now and then)."""
PER_WRITE_SAMPLES = 200
"""Transactions timed to measure one write and one read at a latency."""


# -- the listing's arithmetic ----------------------------------------------


def matlab_int32(x: np.ndarray | float) -> np.ndarray:
    """MATLAB's ``int32(x)``: round half away from zero."""
    x = np.asarray(x, dtype=float)
    return (np.sign(x) * np.floor(np.abs(x) + 0.5)).astype(np.int64)


def matlab_colon(start: int, step: int, stop: int) -> list[int]:
    """MATLAB's ``start:step:stop`` on integers (empty for a zero step, or
    one pointing away from ``stop``)."""
    if step == 0 or (stop - start) * step < 0:
        return []
    return list(range(start, stop + (1 if step > 0 else -1), step))


def jtraj(q0: np.ndarray, q1: np.ndarray, steps: int = JTRAJ_STEPS) -> np.ndarray:
    """The Robotics Toolbox's ``jtraj(q0, q1, 1:steps)``: the rest-to-rest
    quintic at ``t = k / steps``, ``k = 1..steps``, shape (steps, dof)."""
    t = np.arange(1, steps + 1, dtype=float)[:, None] / steps
    s = 6.0 * t**5 - 15.0 * t**4 + 10.0 * t**3
    return np.asarray(q0, dtype=float) + s * (np.asarray(q1, dtype=float) - q0)


def report_ticks(q: np.ndarray) -> np.ndarray:
    """A.5's joint angles to ticks: ``int32(q 4096 / 2 pi)``, then the
    report's offsets and the elbow's sign, shape (rows, 5)."""
    raw = matlab_int32(np.atleast_2d(q) * 4096.0 / (2.0 * math.pi))
    ticks = raw.copy()
    ticks[:, 0] = raw[:, 0] + 2048
    ticks[:, 1] = raw[:, 1] + 1024
    ticks[:, 2] = 2048 - raw[:, 2]
    ticks[:, 3] = raw[:, 3] + 1024
    ticks[:, 4] = raw[:, 4] + 2048
    return ticks


def from_traj_to_man(q: np.ndarray, present: list[int], step: int = MY_STEP) -> np.ndarray:
    """A.5 ``fromTraj2Man(q, PresentPos, myStep)``: the per-joint tick ramps,
    padded into one matrix, shape (rows, 5)."""
    targets = report_ticks(q)
    initial = [int(p) for p in present[:5]]
    goals: list[list[int]] = [[int(p)] for p in present[:5]]
    for row in targets:
        for k in range(5):
            target, start = int(row[k]), initial[k]
            if target - start == 0:
                piece = [start]
            else:
                joint_step = step * 2 if k == 3 else step
                piece = matlab_colon(start, int(np.sign(target - start)) * joint_step, target)
                if len(piece) == 1:  # ``if (temp == initialqs) temp = []``
                    piece = []
            goals[k] += piece
        initial = [g[-1] for g in goals]
    rows = max(len(g) for g in goals)
    matrix = np.empty((rows, 5), dtype=np.int64)
    for k, g in enumerate(goals):
        matrix[:, k] = g[-1]
        matrix[: len(g), k] = g
    return matrix


def in_left_region(cell: Cell) -> bool:
    """A.1 and A.3's ``MapCoord(1) < 3 && MapCoord(1) > 0 && MapCoord(2) < 8
    && MapCoord(2) > 2``."""
    i, j = cell
    return 0 < i < 3 and 2 < j < 8


def report_ik(robot: Robot, cell: Cell) -> np.ndarray:
    """The final configuration of A.3 for a cell (see the module: armplan's
    IK with the report's branch)."""
    i, j = cell
    left = in_left_region(cell)
    position = np.array([0.04 * (i - 5), 0.04 * (j - 5), LEFT_HEIGHT_M if left else
                         TOKEN_HEIGHT_M])
    reference = Q_LEFT if left else Q_HOME
    solutions = solve_ik(robot, position, q_ref=reference, include_beyond_limits=True)
    q = min(solutions, key=lambda s: float(np.linalg.norm(s.q - reference))).q.copy()
    if not left:
        q[4] = 0.0  # ``qf(5) = 0``
    return q


def one_traj2(robot: Robot, cell: Cell) -> np.ndarray:
    """A.3 ``oneTraj2(i, j)``: the joint rows from home to the cell's grasp."""
    qf = report_ik(robot, cell)
    qc = qf.copy()
    if in_left_region(cell):
        qc[3] = 0.0
        return np.vstack([jtraj(Q_HOME, Q_LEFT), jtraj(Q_LEFT, qc), jtraj(qc, qf)])
    qc[3] = math.pi
    return np.vstack([jtraj(Q_HOME, qc), jtraj(qc, qf)])


# -- the replay on a bus ---------------------------------------------------


@dataclass
class Segment:
    """One step of A.1: what it sent."""

    name: str
    rows: int = 0
    """Rows of its matrix (MoveTo sends all but the last)."""
    writes: int = 0
    reads: int = 0
    failed_writes: int = 0
    """Writes whose status packet did not come (the listing ignores them)."""
    failed_reads: int = 0
    """Reads whose status packet did not come (asked again)."""


@dataclass
class TaskRecord:
    """What one replayed task did."""

    segments: list[Segment] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    """At each gripper action: its name, the joints' present ticks and
    the tool tip's height [m]."""
    elapsed_s: float = 0.0
    samples: list[tuple[float, np.ndarray]] = field(default_factory=list)

    def total(self, count: str) -> int:
        """A count (``writes``, ``reads``, ``failed_writes``, ``failed_reads``)
        over the segments."""
        return sum(getattr(s, count) for s in self.segments)

    @property
    def rows_sent(self) -> int:
        return sum(max(0, s.rows - 1) for s in self.segments if s.rows)


class Replay:
    """A.1's transactions on a port, through the real dynamixel-sdk: every
    write and read is the SDK's blocking single-servo transaction, as the
    report's ``dxl_write_word`` / ``dxl_read_word``."""

    def __init__(self, robot: Robot, port_path: str) -> None:
        import dynamixel_sdk

        from driver.sdk import set_latency_timer

        # the SDK's own default (process-wide: armplan's driver, timed in this
        # process too, sets its own): reply timeouts of 34 ms, above any
        # adapter latency replayed here
        set_latency_timer(SDK_LATENCY_TIMER_MS)
        self.robot = robot
        self.port = dynamixel_sdk.PortHandler(port_path)
        self.packet = dynamixel_sdk.PacketHandler(1.0)
        if not self.port.openPort() or not self.port.setBaudRate(robot.servo.baud_rate):
            raise OSError(f"cannot open {port_path}")
        self._segment = Segment("setup")

    def close(self) -> None:
        self.port.closePort()

    def _write(self, servo_id: int, tick: int) -> None:
        from dynamixel_sdk import robotis_def

        result, _ = self.packet.write2ByteTxRx(self.port, servo_id, MX28.goal_position.address,
                                               int(tick))
        self._segment.writes += 1
        if result != robotis_def.COMM_SUCCESS:  # the listing never checks: it goes on
            self._segment.failed_writes += 1

    def _read(self, servo_id: int) -> int:
        from dynamixel_sdk import robotis_def

        for _ in range(READ_ATTEMPTS):
            value, result, _ = self.packet.read2ByteTxRx(self.port, servo_id,
                                                         MX28.present_position.address)
            self._segment.reads += 1
            if result == robotis_def.COMM_SUCCESS:
                return int(value)
            # the listing would go on with whatever the old SDK returned: ask again
            self._segment.failed_reads += 1
        raise OSError(f"read of servo {servo_id}: {self.packet.getTxRxResult(result)}")

    def read_positions(self) -> list[int]:
        """A.4: six blocking reads."""
        return [self._read(servo_id) for servo_id in range(1, 7)]

    def move_to(self, home_pos: np.ndarray) -> None:
        """A.8: rows 1 .. end-1, five blocking writes each."""
        self._segment.rows = len(home_pos)
        for row in home_pos[:-1]:
            for k in range(5):
                self._write(k + 1, int(row[k]))

    def action_gripper(self, action: str) -> None:
        """A.9, with ``GoalPos6'`` (see the module)."""
        value = OPEN_TICK if action == "open" else CLOSED_TICK
        present = self._read(6)
        ramp = matlab_colon(present, int(np.sign(value - present)) * GRIPPER_STEP, value)
        for tick in ramp or [present]:
            self._write(6, tick)

    def lift(self, shoulder_tick: int, left: int) -> None:
        """A.1's ``Ahmadtraj`` loop: servo 2 alone."""
        for tick in matlab_colon(shoulder_tick, left * MY_STEP,
                                 shoulder_tick + left * LIFT_TICKS):
            self._write(2, tick)

    def go(self, record: TaskRecord, name: str, q: np.ndarray) -> None:
        """One of A.1's moves: read the positions, ``fromTraj2Man`` of the
        joint rows ``q`` from there, ``MoveTo``."""
        self.begin(record, name)
        self.move_to(from_traj_to_man(q, self.read_positions()))

    def begin(self, record: TaskRecord, name: str) -> None:
        self._segment = Segment(name)
        record.segments.append(self._segment)

    def task(self, pick: Cell, place: Cell, record: TaskRecord,
             on_gripper: Any = None) -> None:
        """A.1 for one pick and place (``on_gripper(name)`` after each
        gripper action, before the next read)."""
        def grip(name: str) -> None:
            self.begin(record, f"gripper {name}")
            self.action_gripper(name)
            if on_gripper is not None:
                on_gripper(name)

        self.go(record, "home", Q_HOME)
        grip("open")
        self.go(record, f"to {pick}", one_traj2(self.robot, pick))
        grip("close")
        self.begin(record, "lift")
        self.lift(self.read_positions()[1], -1 if in_left_region(pick) else 1)
        self.go(record, "home", Q_HOME)
        self.go(record, f"to {place}", one_traj2(self.robot, place))
        grip("open")
        self.begin(record, "lift")
        self.lift(self.read_positions()[1], 1)
        self.go(record, "home", Q_HOME)

    def visit(self, cell: Cell, record: TaskRecord) -> None:
        """Home -> the cell's grasp -> home, the report's way (A.1's steps
        without the gripper and the lift)."""
        self.go(record, "home", Q_HOME)
        self.go(record, f"to {cell}", one_traj2(self.robot, cell))
        self.go(record, "home", Q_HOME)


# -- executing it ------------------------------------------------------------


class _Sampler(threading.Thread):
    """The joints' horn positions every :data:`SAMPLE_PERIOD_S`, read from
    the emulator (not the bus: the replay's traffic stays the listing's)."""

    def __init__(self, emulator: EmulatorProcess, record: TaskRecord) -> None:
        super().__init__(daemon=True)
        self.emulator, self.record = emulator, record
        self.stopped = threading.Event()

    def run(self) -> None:
        while not self.stopped.wait(SAMPLE_PERIOD_S):
            ticks = np.array([self.emulator.state(i)["position_tick_exact"] for i in range(1, 6)])
            self.record.samples.append((time.monotonic(), ticks))


def _at_rest(emulator: EmulatorProcess) -> bool:
    return all(abs(emulator.state(i)["velocity_tick_s"]) < REST_TICKS_S for i in range(1, 7))


def _torque_on(emulator: EmulatorProcess) -> None:
    """The arm powered and holding (the report's had been): torque on."""
    for servo_id in range(1, 7):
        emulator.poke(servo_id, "torque_enable", 1)


@contextlib.contextmanager
def session(scene: Scene, latency_s: float) -> Iterator[tuple[EmulatorProcess, Replay]]:
    """A fresh emulated bus (the lab's table, the adapter adding
    ``latency_s`` to every reply), the arm at home with torque on, and the
    replay's port on it."""
    with tempfile.TemporaryDirectory(prefix="armplan-report-") as folder:
        emulator = lab_emulator(scene, Path(folder), latency_s)
        replay = Replay(scene.robot, emulator.path)
        try:
            _torque_on(emulator)
            yield emulator, replay
        finally:
            replay.close()
            emulator.stop()


def recorded(scene: Scene, emulator: EmulatorProcess, replay: Replay,
             job: Callable[[TaskRecord, Callable[[str], None]], None]) -> TaskRecord:
    """Run ``job(record, on_gripper)`` with the horns sampled; its wall time
    runs from the first transaction until every servo is at rest again."""
    record = TaskRecord()
    sampler = _Sampler(emulator, record)
    started = time.monotonic()

    def on_gripper(name: str) -> None:
        # as the last gripper write returns: the report reads on at once
        ticks = np.array([emulator.state(i)["position_tick_exact"] for i in range(1, 6)])
        q = scene.robot.from_ticks(ticks)
        record.events.append({"action": name, "t_s": time.monotonic() - started,
                              "ticks": ticks.tolist(),
                              "tip_z_m": float(fk(scene.robot, q)[2, 3])})

    sampler.start()
    try:
        job(record, on_gripper)
        while not _at_rest(emulator):
            time.sleep(0.002)
        record.elapsed_s = time.monotonic() - started
    finally:
        sampler.stopped.set()
        sampler.join()
    gripper = emulator.state(scene.robot.gripper.servo_id)
    record.events.append({
        "action": "end",
        "ticks": [emulator.state(i)["position_tick_exact"] for i in range(1, 6)],
        "world": emulator.world_state(),
        "gripper": {"overload": gripper["overload"], "torque_enable": gripper["torque_enable"]}})
    return record


def execute_task(scene: Scene, latency_s: float, pick: Cell, place: Cell) -> TaskRecord:
    """A.1 for ``pick`` -> ``place`` on a fresh emulated bus."""
    with session(scene, latency_s) as (emulator, replay):
        return recorded(scene, emulator, replay,
                        lambda record, on_gripper: replay.task(pick, place, record, on_gripper))


def execute_visits(scene: Scene, latency_s: float, cells: list[Cell]) -> list[TaskRecord]:
    """Home -> cell -> home the report's way, for each cell in turn on one
    emulated bus."""
    with session(scene, latency_s) as (emulator, replay):
        return [recorded(scene, emulator, replay,
                         lambda record, _, cell=cell: replay.visit(cell, record))
                for cell in cells]


def home_present(robot: Robot) -> list[int]:
    """A.4's ``PresentPos`` of the arm at home, the gripper open: servos 1-6."""
    positions = home_positions(robot)
    return [positions[servo_id] for servo_id in sorted(positions)]


def refused_by_check_mot_lim(robot: Robot, cell: Cell) -> str | None:
    """A.6 ``checkMotLim`` on the route from home: the joint and row it
    stops at (the report's method refuses the cell), or None."""
    present = home_present(robot)
    try:
        rows = one_traj2(robot, cell)
    except ArmplanError as error:  # no branch within the limits: A.6 stops at its angles
        return f"no IK branch within the limits ({error.code})"
    matrix = from_traj_to_man(rows, present)
    for row_index, row in enumerate(matrix):
        for k, joint in enumerate(robot.joints):
            if not joint.tick_min <= row[k] <= joint.tick_max:
                return f"Exceeding Joint Limit: {k + 1} at row {row_index + 1}"
    return None


def transaction_time_s(scene: Scene, latency_s: float) -> dict[str, float]:
    """One blocking write's and one read's time at an adapter latency,
    median of :data:`PER_WRITE_SAMPLES` each [s]."""
    with session(scene, latency_s) as (_, replay):
        home = replay.read_positions()
        writes, reads = [], []
        for _ in range(PER_WRITE_SAMPLES):
            t0 = time.perf_counter()
            replay._write(5, home[4])
            writes.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            replay._read(5)
            reads.append(time.perf_counter() - t0)
    return {"write_s": float(np.median(writes)), "read_s": float(np.median(reads))}


def path_clearance(scene: Scene, record: TaskRecord, pick: Cell | None) -> dict[str, Any]:
    """The smallest distance to the world along the sampled path (armplan's
    checker), with the totem standing where the emulator's table had it:
    at the pick until the gripper held it (fingers may touch it there, as
    for armplan), then carried or still standing."""
    robot = scene.robot
    checker = CollisionChecker(scene)
    q = np.array([robot.from_ticks(t) for _, t in record.samples])
    q = np.clip(q, robot.lower, robot.upper)
    world = WorldState(scene.totems, pick if pick and scene.totem_at(pick) else None, None)
    check = checker.check_path(q, world, margin=0.0)
    nearest = check.min_world
    return {"collides": not check.collision_free,
            "min_world_m": None if nearest is None else nearest.distance_m,
            "nearest": None if nearest is None else f"{nearest.link}-{nearest.obj}",
            "first_contact": None if check.first_contact is None else
            f"{check.first_contact.link}-{check.first_contact.obj} "
            f"{1e3 * check.first_contact.distance_m:.1f} mm"}


def summarize(scene: Scene, record: TaskRecord, pick: Cell | None) -> dict[str, Any]:
    """The figures of one replay."""
    robot = scene.robot
    home = robot.to_ticks(robot.q_home)
    final = np.array(record.events[-1]["ticks"])
    return {
        "rows_sent": record.rows_sent,
        "writes": record.total("writes"),
        "reads": record.total("reads"),
        "failed_writes": record.total("failed_writes"),
        "failed_reads": record.total("failed_reads"),
        "elapsed_s": record.elapsed_s,
        "segments": [{"name": s.name, "rows": s.rows, "writes": s.writes, "reads": s.reads,
                      "failed_writes": s.failed_writes} for s in record.segments],
        "final_error_ticks": float(np.max(np.abs(final - home))),
        "final_error_deg": float(np.degrees(np.max(np.abs(robot.from_ticks(final)
                                                          - robot.q_home)))),
        "events": record.events[:-1],
        "path": path_clearance(scene, record, pick),
        "world_after": record.events[-1]["world"],
        "off_table": [t[:2] for t in record.events[-1]["world"]["standing"]
                      if max(abs(t[0]), abs(t[1])) > scene.table_half_size_m],
        "gripper_after": record.events[-1]["gripper"],
    }


def our_visits(scene: Scene, cells: list[Cell]) -> tuple[dict[Cell, list[Trajectory]],
                                                          dict[Cell, str]]:
    """armplan's home -> cell -> home for each cell it plans: its motion to
    the grasp, then the same motion run backwards (a plan of its own from a
    grasp beside a totem would start inside the clearance margin); and why
    it plans none for the others."""
    from planner.plan import Planner

    planner = Planner(scene)
    planner.warm_up()
    planned, refused = {}, {}
    for cell in cells:
        try:
            there = planner.plan_to_cell(scene.robot.q_home, cell).trajectory
        except ArmplanError as error:
            refused[cell] = error.code
            continue
        back = Trajectory(there.joint_names, there.t[-1] - there.t[::-1], there.q[::-1],
                          -there.qd[::-1], there.qdd[::-1])
        planned[cell] = [there, back]
    return planned, refused


def compare_cells(scene: Scene, latency_s: float) -> dict[str, Any]:
    """Every cell both reach, home -> cell -> home: the report's way (where
    its checkMotLim lets it) against armplan's, both executed."""
    from planner.plan import Planner
    from planner.workspace import Reach

    robot = scene.robot
    reach = Planner(scene).reach
    cells = sorted(c.cell for c in reach.values() if c.status is not Reach.RED)
    ours, unplanned = our_visits(scene, cells)
    refused = {cell: why for cell in cells if (why := refused_by_check_mot_lim(robot, cell))}
    both = [cell for cell in cells if cell in ours and cell not in refused]
    records = execute_visits(scene, latency_s, both)
    runs = execute_all(scene, [t for cell in both for t in ours[cell]], latency_s)
    rows = []
    for k, (cell, record) in enumerate(zip(both, records, strict=True)):
        there, back = runs[2 * k], runs[2 * k + 1]
        rows.append({"cell": list(cell), "report_s": record.elapsed_s,
                     "report_writes": record.total("writes"),
                     "ours_s": there["cycle_s"] + back["cycle_s"],
                     "ours_ok": all(r["status"] == "idle" and not r["fault"]
                                    for r in (there, back)),
                     "report_path": path_clearance(scene, record, cell)})
    return {
        "latency_ms": 1e3 * latency_s,
        "cells": len(cells),
        "compared": len(both),
        "refused": {f"{c[0]},{c[1]}": why for c, why in refused.items()},
        "ours_unplanned": {f"{c[0]},{c[1]}": why for c, why in unplanned.items()},
        "ours_failed": [r["cell"] for r in rows if not r["ours_ok"]],
        "report_collides": [r["cell"] for r in rows if r["report_path"]["collides"]],
        "ours_over_report": summary([r["ours_s"] / r["report_s"] for r in rows]),
        "report_s": summary([r["report_s"] for r in rows]),
        "ours_s": summary([r["ours_s"] for r in rows]),
        "per_cell": rows,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--latency-ms", type=float, nargs="+", default=[0.0, 1.0])
    parser.add_argument("--slow-latency-ms", type=float, default=16.0,
                        help="the adapter latency whose time is estimated, not executed")
    parser.add_argument("--cells", action="store_true",
                        help="also every cell armplan reaches: home -> cell -> home, both "
                        "executed at 1 ms")
    parser.add_argument("--json", default=None)
    parser.add_argument("--doc", default=None,
                        help="write the figures into this doc's replay section")
    args = parser.parse_args(argv)
    info = provenance("bench/report_replay.py")
    scene = load_scene(DEFAULT_SCENE)
    pick, place = (2, 2), (9, 9)
    out: dict[str, Any] = {"lab_task": {}, "ours": {}, "transactions": {}}
    top = scene.totem_at(pick)
    assert top is not None
    from planner.plan import Planner

    task = Planner(scene).pick_and_place(scene.robot.q_home, pick, place).trajectory
    for latency_ms in args.latency_ms:
        key = f"{latency_ms:g}ms"
        figures = summarize(scene, execute_task(scene, latency_ms / 1e3, pick, place), pick)
        out["lab_task"][key] = figures
        out["ours"][key] = execute(scene, task, latency_ms / 1e3)
        out["transactions"][key] = transaction_time_s(scene, latency_ms / 1e3)
        close = next(e for e in figures["events"] if e["action"] == "close")
        world, gripper = figures["world_after"], figures["gripper_after"]
        print(f"report, lab task at {latency_ms:g} ms: {figures['rows_sent']} rows, "
              f"{figures['writes']} blocking writes ({figures['failed_writes']} unanswered), "
              f"{figures['reads']} reads, executed in {figures['elapsed_s']:.2f} s; "
              f"the close ends with the tip "
              f"{1e3 * (close['tip_z_m'] - top.height_m):+.1f} mm from the totem's top; "
              f"after: totems standing {[t[:2] for t in world['standing']]} (off the table: "
              f"{len(figures['off_table'])}), held "
              f"{world['held'] is not None}, gripper overload {gripper['overload']}, torque "
              f"{gripper['torque_enable']}; final error {figures['final_error_deg']:.2f} deg; "
              f"nearest the world {1e3 * figures['path']['min_world_m']:.1f} mm "
              f"({figures['path']['nearest']}), collides: {figures['path']['collides']}")
        ours = out["ours"][key]
        print(f"armplan, lab task at {latency_ms:g} ms: executed in {ours['cycle_s']:.2f} s "
              f"({ours['status']}); armplan / report "
              f"{ours['cycle_s'] / figures['elapsed_s']:.3f}")
    slow = transaction_time_s(scene, args.slow_latency_ms / 1e3)
    out["transactions"][f"{args.slow_latency_ms:g}ms"] = slow
    first = next(iter(out["lab_task"].values()))
    estimate = first["writes"] * slow["write_s"] + first["reads"] * slow["read_s"]
    out["lab_task"][f"{args.slow_latency_ms:g}ms_estimated_s"] = estimate
    print(f"report at {args.slow_latency_ms:g} ms (not executed): {first['writes']} writes x "
          f"{1e3 * slow['write_s']:.2f} ms + {first['reads']} reads x "
          f"{1e3 * slow['read_s']:.2f} ms = {estimate:.1f} s")
    if args.cells:
        cells = compare_cells(scene, 1e-3)
        out["cells"] = cells
        ratio = cells["ours_over_report"]
        print(f"home -> cell -> home at 1 ms, {cells['compared']} of {cells['cells']} cells "
              f"(checkMotLim refuses {len(cells['refused'])}, armplan plans no motion to "
              f"{len(cells['ours_unplanned'])}): armplan / report median "
              f"{ratio['median']:.3f} (p95 {ratio['p95']:.3f}); the report's path collides "
              f"at {len(cells['report_collides'])}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float) + "\n")
    if args.doc:
        write_section(Path(args.doc), "replay", section("replay", _doc_lines(out, info, args)))
    return 0


def _by_reason(refused: dict[str, str]) -> dict[str, list[str]]:
    grouped: dict[str, list[str]] = {}
    for cell, why in refused.items():
        grouped.setdefault(why, []).append(cell)
    return grouped


def _doc_lines(out: dict[str, Any], info: dict[str, Any], args: argparse.Namespace) -> list[str]:
    command = "python -m bench.report_replay" + (" --cells" if args.cells else "") + \
        f" --doc {args.doc}"
    lines = ["## The report's method, replayed", "", describe(info, command) + " The lab "
             "report's appendix A executed as its MATLAB listing does it (bench/report_replay.py "
             "says how, line by line; its IK is armplan's with the report's branch), on the "
             "MX-28 emulator through the real dynamixel-sdk, the servos at the factory's "
             "settings; armplan's plan executed through its driver on the same emulator. Times "
             "are wall times from the first transaction until the arm is at rest.", "",
             "| adapter latency | report: rows / blocking writes / reads | report executed "
             "| armplan executed | armplan / report |", "|---|---|---|---|---|"]
    for key, figures in out["lab_task"].items():
        if not isinstance(figures, dict):
            continue
        ours = out["ours"][key]
        lines.append(f"| {key[:-2]} ms | {figures['rows_sent']} / {figures['writes']} "
                     f"({figures['failed_writes']} unanswered) / {figures['reads']} | "
                     f"{figures['elapsed_s']:.2f} s | "
                     f"{ours['cycle_s']:.2f} s | {ours['cycle_s'] / figures['elapsed_s']:.3f} |")
    slow_key = next(k for k in out["lab_task"] if k.endswith("_estimated_s"))
    slow = out["transactions"][slow_key.split("_")[0]]
    lines += ["", f"At {slow_key.split('ms')[0]} ms (an FTDI adapter's default latency timer) "
              f"the report's task is not executed: one write takes {1e3 * slow['write_s']:.2f} "
              f"ms, one read {1e3 * slow['read_s']:.2f} ms, so its transactions alone take "
              f"{out['lab_task'][slow_key]:.1f} s."]
    first = next(v for v in out["lab_task"].values() if isinstance(v, dict))
    close = next(e for e in first["events"] if e["action"] == "close")
    world, gripper = first["world_after"], first["gripper_after"]
    where = ("was still held" if world["held"] else
             f"stood at {[round(v, 3) for v in world['standing'][0][:2]]} m"
             + (" (off the table: the limp fingers dropped it on the way)"
                if first["off_table"] else "") if world["standing"] else "was gone")
    lines += ["", f"What the report's task did (at {next(iter(out['lab_task']))[:-2]} ms): "
              f"the close ended with the fingertips "
              f"{1e3 * (close['tip_z_m'] - TOTEM_TOP_M):+.1f} mm from the totem's top (the arm "
              "sagging under its weight, uncompensated); at the end the totem"
              f" {where}, the gripper's overload bit "
              f"{'set' if gripper['overload'] else 'clear'} and its torque "
              f"{'on' if gripper['torque_enable'] else 'off'}; the arm ended "
              f"{first['final_error_deg']:.2f} deg from home; the executed path came within "
              f"{1e3 * first['path']['min_world_m']:.1f} mm of the world "
              f"({first['path']['nearest']}), "
              f"{'in collision' if first['path']['collides'] else 'collision-free'}."]
    if "cells" in out:
        cells = out["cells"]
        ratio, report_s, ours_s = cells["ours_over_report"], cells["report_s"], cells["ours_s"]
        lines += ["", f"Home → cell → home for each of the {cells['cells']} cells of armplan's "
                  f"map, at {cells['latency_ms']:g} ms: the report's method refuses "
                  f"{len(cells['refused'])} ("
                  + "; ".join(f"{why}: " + ", ".join(f"({k})" for k in keys)
                              for why, keys in _by_reason(cells["refused"]).items())
                  + "); armplan plans no motion to "
                  + (", ".join(f"({k}): {v}" for k, v in cells["ours_unplanned"].items())
                     or "none")
                  + f"; of the {cells['compared']} both execute, the report's path collides at "
                  f"{len(cells['report_collides'])} "
                  f"({', '.join(str(tuple(c)) for c in cells['report_collides']) or 'none'}). "
                  f"Executed time, median / p95: report {report_s['median']:.2f} / "
                  f"{report_s['p95']:.2f} s, armplan {ours_s['median']:.2f} / "
                  f"{ours_s['p95']:.2f} s; armplan / report per cell, median "
                  f"{ratio['median']:.3f}, p95 {ratio['p95']:.3f}."]
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
