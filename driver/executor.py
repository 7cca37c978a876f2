"""The executor: owns the bus thread, streams trajectories, handles faults.

One thread owns the :class:`~driver.bus.Bus` (dynamixel-sdk is not
thread-safe) and runs a fixed-rate loop (100 Hz by default). Every cycle is
one GroupBulkRead (present state of every servo); while the arm is commanded
it is followed by one GroupSyncWrite (goal position and moving speed of
every servo). An idle arm is only read: its servos hold their last goal.

Other threads call :meth:`Executor.execute` (validate, then hand over, or
raise: nothing reaches the bus for a rejected trajectory),
:meth:`Executor.stop` (jerk-limited stop) and :meth:`Executor.state`
(a snapshot). A fault (servo error bits, repeated missing or garbled
replies, the port lost) brakes the arm if the bus still carries writes,
turns torque off on the servos that reported overload, overheating or bad
voltage (the others keep holding: the arm would fall), and reports which
servo and why. After a lost or garbled bus the executor retries a few times
a second and returns to idle once every servo answers cleanly; after a
servo error that turned torque off it only reads the bus (the state stays
current) until a person calls :meth:`Executor.reset`: an arm that
overheated or overloaded never powers up again by itself. It never resumes
the interrupted trajectory.
"""

from __future__ import annotations

import collections
import itertools
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from driver.bus import Bus, BusOptions, BusReadout, servo_specs
from driver.exceptions import (
    BusError,
    CommError,
    DriverNotReady,
    GraspFailed,
    PortUnavailable,
    ServoError,
    TickLimitExceeded,
    UnexpectedBusError,
)
from driver.run import TrajectoryRun
from driver.state import (
    CommandSample,
    DriverState,
    Fault,
    ServoState,
    Status,
)
from driver.tracking import Tracker, TrackingError
from driver.validation import ValidationOptions, validate_trajectory
from scenes.dynamics import Gravity
from scenes.model import Robot
from scenes.trajectory import GripperEvent, Trajectory

__all__ = ["Accepted", "Executor", "ExecutorOptions"]

RESET_RETRY_S = 3.0
"""A reset whose setup gets no answer (the power just back, a loaded
machine) tries again for this long before it reports the fault [s]."""
READS_PER_COMM_TIMEOUT = 3
"""A bulk read waits at most ``comm_timeout_s`` over this for its replies."""
HISTORY = 1000
"""How many finished trajectories :meth:`Executor.outcome` remembers."""
GRIPPER_AT_GOAL_TICKS = 8
"""An open's hold ends once the gripper reports its open goal within this
many ticks (of 512 between closed and open: 0.7 mm of the gap), or after
the actuation time at the latest."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExecutorOptions:
    """Settings of the executor.

    Attributes:
        rate_hz: Control rate [Hz].
        validation: Tolerances of the trajectory checks.
        bus: Bus settings.
        max_comm_failures: Consecutive failed bulk reads that make a fault
            (one late reply on a loaded machine is not one)...
        comm_timeout_s: ...once the servos have not been heard for this
            long [s] either: no bulk read answered, and no late reply to one
            (a stalled process misses several cycles' replies at once, but
            they come). A bulk read waits at most a third of it for its
            replies (:mod:`driver.replies`), so a silent bus is a fault at
            most ``4/3 * comm_timeout_s`` plus a cycle after it was last
            heard, whatever the load.
        retry_period_s: Time between attempts to get the bus back [s].
        speed_factor: Moving speed sent with each goal, as a multiple of
            the commanded joint speed (caps how fast a servo may chase).
        speed_floor_rad_s: Moving speed added to it [rad/s] (a cap of 0
            would mean none at all to the servo).
        lookahead_s: Tracking lookahead [s] (see :mod:`driver.tracking`).
        lead_s: Each goal is sent this far ahead along the commanded motion
            (q + qd * lead), so the servos, which trail a moving goal, are
            where the plan is; None: the robot file's ``servo.response_lag_s``.
        record: Keep every commanded state (for tests and diagnostics).
        compensate_gravity: Lead each goal by the position error the servo
            needs to hold its link's weight there (the robot file's masses,
            :func:`scenes.model.hold_error_ticks`), so the arm does not sag
            below the plan.
        torque_off_on_close: Turn torque off when the executor closes.
    """

    rate_hz: float = 100.0
    validation: ValidationOptions = field(default_factory=ValidationOptions)
    bus: BusOptions = field(default_factory=BusOptions)
    max_comm_failures: int = 3
    comm_timeout_s: float = 0.1
    retry_period_s: float = 0.25
    speed_factor: float = 1.5
    speed_floor_rad_s: float = 0.2
    lookahead_s: float = 0.05
    lead_s: float | None = None
    record: bool = False
    compensate_gravity: bool = True
    torque_off_on_close: bool = False


@dataclass(frozen=True)
class Accepted:
    """A trajectory taken for execution.

    Attributes:
        trajectory_id: Its number (also in :class:`DriverState`).
        duration_s: Its motion time [s].
        expected_s: Motion plus gripper actuation [s].
    """

    trajectory_id: int
    duration_s: float
    expected_s: float


class _Mode(Enum):
    IDLE = "idle"
    EXECUTING = "executing"
    STOPPING = "stopping"
    FAULT_BRAKING = "fault_braking"
    FAULT = "fault"
    CONNECTING = "connecting"


class Executor:
    """Streams trajectories to the servo bus from a thread of its own.

    Args:
        robot: The robot file's model.
        port: Serial device of the bus.
        options: Settings.
    """

    def __init__(self, robot: Robot, port: str, options: ExecutorOptions | None = None) -> None:
        self.robot = robot
        self.port = port
        self.options = options or ExecutorOptions()
        self.dt_s = 1.0 / self.options.rate_hz
        self._specs = servo_specs(robot)
        self._tracker = Tracker(
            robot,
            self.dt_s,
            1.0 + self.options.validation.limit_tolerance,
            self.options.lookahead_s,
        )
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._wake = threading.Event()
        self._closing = False
        self._reset_asked = 0  # resets asked for, and done by the bus thread
        self._reset_done = 0
        self._thread: threading.Thread | None = None
        self._ids = itertools.count(1)
        # shared with callers, under _lock
        self._pending: TrajectoryRun | None = None
        self._stop_requested = False
        self._accepted_id: int | None = None
        self._state = DriverState.empty(robot)
        # owned by the bus thread
        self._mode = _Mode.CONNECTING
        self._run: TrajectoryRun | None = None
        self._gripper_tick = robot.gripper.open_tick
        self._gripper_speed_rad_s = 1.0
        self._lead_s = (robot.servo.response_lag_s if self.options.lead_s is None
                        else self.options.lead_s)
        self._gravity = Gravity(robot) if self.options.compensate_gravity else None
        self._grip: GripperEvent | None = None  # a close on an object, checked as its hold ends
        self._opening = False  # an open's hold, which ends once the gripper is open
        self._fault: Fault | None = None
        self._last_fault: Fault | None = None
        self._failures = 0
        self._cycle = 0
        self._command_cycles = 0
        self._overruns = 0
        self._comm_errors = 0
        self._next_retry_s = 0.0
        self._setup_error: Exception | None = None  # why the last setup failed
        self._reset_until_s: float | None = None  # a reset's retries end then
        self._readout: BusReadout | None = None
        self._taken_id: int | None = None
        self._finished_id: int | None = None
        self._finished_ids: collections.deque[int] = collections.deque(maxlen=HISTORY)
        self._log: collections.deque[CommandSample] = collections.deque(maxlen=200_000)

    # -- the caller's side ----------------------------------------------------

    def start(self, timeout_s: float = 5.0) -> DriverState:
        """Start the bus thread; wait for the first attempt to take the bus.

        An executor runs once: after :meth:`close` make a new one.

        Returns:
            The state after that attempt (``idle``, or ``fault`` with the
            reason; the thread keeps retrying either way).
        """
        if self._thread is not None:
            return self.state()
        self._thread = threading.Thread(target=self._loop, name="servo-bus", daemon=True)
        self._thread.start()
        return self.wait_for(lambda s: s.status is not Status.CONNECTING, timeout_s)

    def close(self) -> None:
        """Stop the thread and close the port (the servos hold their goals)."""
        with self._lock:
            self._closing = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if not self._thread.is_alive():
                self._tracker.release()
            self._thread = None

    def __enter__(self) -> Executor:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def state(self) -> DriverState:
        """The latest snapshot (updated every cycle)."""
        with self._lock:
            return self._state

    def wait_for(self, predicate: Callable[[DriverState], bool], timeout_s: float) -> DriverState:
        """Block until ``predicate(state)`` holds or ``timeout_s`` passes.

        Returns:
            The state at that moment (check it: a timeout does not raise).
        """
        with self._changed:
            self._changed.wait_for(lambda: predicate(self._state), timeout_s)
            return self._state

    def wait_idle(self, timeout_s: float) -> DriverState:
        """Block until the last accepted trajectory (and any stop) is over:
        the arm idle or in fault. Returns the state (check it)."""
        return self.wait_for(
            lambda s: (
                s.status in (Status.IDLE, Status.FAULT)
                and s.last_trajectory_id == self._accepted_id
                and not self._stop_requested
            ),
            timeout_s,
        )

    def execute(self, trajectory: Trajectory) -> Accepted:
        """Validate a trajectory and start it (taking over from any motion).

        Returns:
            What was accepted.

        Raises:
            TrajectoryRejected: A subclass naming the problem; nothing moved.
            DriverNotReady: The bus is not up (or the executor is closed).
        """
        with self._lock:
            state = self._state
            if self._closing or self._thread is None:
                raise DriverNotReady("closed", "the executor is not running")
        if state.status in (Status.FAULT, Status.CONNECTING):
            reason = state.fault.message if state.fault else "no bus yet"
            raise DriverNotReady(state.status.value, reason)
        q_now = (
            np.array(state.q_cmd_rad)
            if state.status in (Status.EXECUTING, Status.STOPPING)
            else np.array(state.q_rad)
        )
        plan = validate_trajectory(self.robot, trajectory, q_now, self.options.validation)
        hold_s = len(plan.gripper) * self._hold_cycles() * self.dt_s
        with self._lock:
            run = TrajectoryRun(next(self._ids), plan, self._hold_cycles())
            self._pending = run
            self._accepted_id = run.trajectory_id
            self._stop_requested = False
        log.info("trajectory %d accepted: %.3f s", run.trajectory_id, plan.duration_s)
        return Accepted(run.trajectory_id, plan.duration_s, plan.duration_s + hold_s)

    def outcome(self, trajectory_id: int) -> str:
        """How trajectory ``trajectory_id`` of this executor ended:
        ``finished`` (run to its end), ``running`` (taken, or accepted and
        about to be), ``ended`` (a stop, a fault or a later trajectory ended
        it first) or ``unknown`` (not one of the last :data:`HISTORY`, or
        never accepted here)."""
        with self._lock:
            finished, taken = set(self._finished_ids), self._taken_id
            current = [r.trajectory_id for r in (self._run, self._pending) if r is not None]
        if trajectory_id in finished:
            return "finished"
        if trajectory_id in current:
            return "running"
        if taken is None or trajectory_id > taken:
            return "unknown"
        if len(finished) == HISTORY and trajectory_id < min(finished):
            return "unknown"  # older than what the history keeps
        return "ended"

    def stop(self) -> None:
        """Bring the arm to rest within the jerk limit (no-op when idle).

        A trajectory accepted but not yet started is dropped.
        """
        self._drop_pending()
        with self._lock:
            self._stop_requested = True

    def reset(self, timeout_s: float = 5.0) -> DriverState:
        """Clear a fault that waits for a person (overload, overheating,
        input voltage, a bus that went silent): set the servos up again and
        turn torque on, if every servo now answers cleanly. Any other fault
        clears by itself; in any other state this does nothing.

        Returns:
            The state after the attempt: ``idle``, or ``fault`` with what
            still stands in the way (the servo's error bits, say).
        """
        with self._changed:
            self._reset_asked += 1
            asked = self._reset_asked
            self._changed.wait_for(lambda: self._reset_done >= asked, timeout_s)
        return self.state()

    def command_log(self) -> list[CommandSample]:
        """Every commanded state since start (with ``record=True``)."""
        with self._lock:
            return list(self._log)

    # -- the bus thread -----------------------------------------------------

    def _hold_cycles(self) -> int:
        return max(1, math.ceil(self.robot.gripper.actuation_time_s / self.dt_s))

    def _loop(self) -> None:
        longest_wait_s = self.options.comm_timeout_s / READS_PER_COMM_TIMEOUT
        bus = Bus(self.robot, self.port,
                  replace(self.options.bus, max_reply_timeout_s=longest_wait_s))
        next_s = time.monotonic()
        try:
            while True:
                with self._lock:
                    if self._closing:
                        break
                    asked = self._reset_asked
                reset = asked > self._reset_done
                if self._mode in (_Mode.CONNECTING, _Mode.FAULT):
                    waits = self._fault is not None and self._fault.needs_reset
                    if reset and waits:
                        log.warning("reset asked after: %s", self._fault.message)  # type: ignore[union-attr]
                        if self._reset_until_s is None:
                            self._reset_until_s = time.monotonic() + RESET_RETRY_S
                        self._recover(bus)
                        if (self._mode is _Mode.FAULT and isinstance(self._setup_error, CommError)
                                and time.monotonic() < self._reset_until_s):
                            # the servos did not answer the setup (a loaded
                            # machine, power just back): try again shortly
                            self._wake.wait(self.options.retry_period_s / 5.0)
                            continue
                        self._reset_until_s = None
                    elif time.monotonic() >= self._next_retry_s:
                        if waits:
                            self._probe(bus)
                        else:
                            self._recover(bus)
                        self._next_retry_s = time.monotonic() + self.options.retry_period_s
                    self._publish(bus)
                    if reset:
                        with self._changed:
                            self._reset_done = asked
                            self._changed.notify_all()
                    self._wake.wait(min(self.options.retry_period_s, 0.05))
                    next_s = time.monotonic()
                    continue
                if reset:  # nothing to reset
                    with self._changed:
                        self._reset_done = asked
                        self._changed.notify_all()
                try:
                    self._cycle_once(bus)
                except Exception as error:  # a fault, not a dead thread
                    if not isinstance(error, BusError):
                        log.exception("unexpected error in a control cycle")
                        error = UnexpectedBusError("cycle", error)
                    self._enter_fault(bus, Fault.from_error(error, self._joint_name), brake=False)
                next_s += self.dt_s
                late = time.monotonic() - next_s
                if late > self.dt_s:
                    self._overruns += 1
                    next_s = time.monotonic()
                elif late < 0.0:
                    self._wake.wait(-late)
        finally:
            if self.options.torque_off_on_close and bus.is_open:
                try:
                    bus.set_torque(False)
                except BusError as error:
                    log.warning("torque off on close failed: %s", error)
            bus.close()
            log.info("bus thread stopped")

    def _recover(self, bus: Bus) -> None:
        """Open the port if needed, set the servos up, go idle."""
        self._drop_pending()
        try:
            if not bus.is_open:
                bus.open()
            if self._mode is _Mode.FAULT:
                self._readout = bus.read_state()  # fresh telemetry, and a probe
            readout = bus.setup(self._holding if self._gravity is not None else None)
        except Exception as error:  # the bus thread must survive anything
            if not isinstance(error, BusError):
                log.exception("unexpected error while taking the bus")
                error = UnexpectedBusError("setup", error)
            self._setup_error = error
            if self._mode is _Mode.CONNECTING and self._fault is None:
                self._enter_fault(bus, Fault.from_error(error, self._joint_name), brake=False)
            log.debug("bus not back: %s", error)
            return
        self._readout = readout
        self._tracker.reset(bus.joint_positions(readout))
        self._gripper_tick = readout.by_id(self.robot.gripper.servo_id).position_tick
        self._gripper_tick = min(
            max(self._gripper_tick, self._specs[-1].tick_min), self._specs[-1].tick_max
        )
        self._failures = 0
        self._setup_error = None
        if self._fault is not None:
            log.info("recovered from %s", self._fault.message)
        self._fault = None
        self._run = None
        self._mode = _Mode.IDLE

    def _probe(self, bus: Bus) -> None:
        """Read the servos while a fault waits for a reset (nothing written)."""
        try:
            if bus.is_open:
                self._readout = bus.read_state()
        except Exception as error:  # telemetry only: the fault stands either way
            log.debug("probe failed: %s", error)

    def _cycle_once(self, bus: Bus) -> None:
        self._cycle += 1
        self._take_commands()
        try:
            readout = bus.read_state(patient=self._mode is not _Mode.FAULT_BRAKING)
        except PortUnavailable as error:
            self._enter_fault(bus, Fault.from_error(error, self._joint_name), brake=False)
            return
        except CommError as error:
            self._comm_errors += 1
            self._failures += 1
            # the bus's own clock: a late reply to an earlier read is the
            # servos heard, not silence
            silent_s = time.monotonic() - bus.last_heard_s
            if (
                self._failures >= self.options.max_comm_failures
                and silent_s >= self.options.comm_timeout_s
                and self._mode is not _Mode.FAULT_BRAKING
            ):
                fault = Fault.from_error(error, self._joint_name)
                if fault.cause == "no_reply":  # silent, not garbled: nothing answers
                    fault = Fault.bus_lost(fault, silent_s)
                self._enter_fault(bus, fault, brake=True)
        else:
            self._failures = 0
            self._readout = readout
            bad = [r for r in readout.servos if r.error_bits]
            if bad and self._mode is not _Mode.FAULT_BRAKING:
                first = bad[0]
                error = ServoError(first.servo_id, first.error_bits, first.errors, "bulk_read")
                self._enter_fault(bus, Fault.from_error(error, self._joint_name), brake=True)
        if self._mode in (_Mode.EXECUTING, _Mode.STOPPING, _Mode.FAULT_BRAKING):
            self._command(bus)
        self._publish(bus)

    def _holding(self, q: np.ndarray) -> np.ndarray:
        """The goal that holds the arm at ``q`` [rad]: ``q`` plus the error
        each servo's proportional term needs to hold its link's weight there
        (the robot file's masses), within the limits."""
        if self._gravity is not None:
            q = q + self.robot.rad_per_tick * self.robot.servo.hold_error_ticks(
                self._gravity.torques(q))
        return np.clip(q, self.robot.lower, self.robot.upper)

    def _take_commands(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, None
            stop, self._stop_requested = self._stop_requested, False
        if self._mode not in (_Mode.IDLE, _Mode.EXECUTING, _Mode.STOPPING):
            if pending is not None:  # a fault came first: dropped, and so marked
                self._taken_id = pending.trajectory_id
            return
        if pending is not None:
            self._start_run(pending)
        elif stop and self._mode is _Mode.EXECUTING:
            self._mode = _Mode.STOPPING

    def _start_run(self, run: TrajectoryRun) -> None:
        """Take a trajectory over (from rest or from any motion)."""
        self._run = run
        self._taken_id = run.trajectory_id
        self._mode = _Mode.EXECUTING

    def _command(self, bus: Bus) -> None:
        """Compute this cycle's goals and send them (one sync write)."""
        try:
            done = self._advance_run() if self._mode is _Mode.EXECUTING else self._tracker.brake()
        except TrackingError as error:  # no way found: stand still, report
            log.error("tracking failed: %s", error)
            self._tracker.halt()
            self._enter_fault(bus, Fault.tracking(str(error)), brake=False)
            return
        except GraspFailed as error:  # at rest, holding: no brake, no lift
            self._tracker.halt()
            self._enter_fault(bus, Fault.from_error(error, self._joint_name), brake=False)
            return
        q = self._holding(self._tracker.q + self._tracker.qd * self._lead_s)
        ticks = [int(t) for t in self.robot.to_ticks(q)]
        speeds = [
            self.options.speed_factor * abs(v) + self.options.speed_floor_rad_s
            for v in self._tracker.qd
        ]
        try:
            bus.write_goals([*ticks, self._gripper_tick], [*speeds, self._gripper_speed_rad_s])
        except (BusError, TickLimitExceeded) as error:
            self._enter_fault(bus, Fault.from_error(error, self._joint_name), brake=False)
            return
        self._command_cycles += 1
        if self.options.record:
            run = self._run
            with self._lock:
                self._log.append(
                    CommandSample(
                        cycle=self._cycle,
                        t_s=time.monotonic(),
                        mode=self._mode.value,
                        trajectory_id=None if run is None else run.trajectory_id,
                        t_traj_s=None if run is None else run.t_s,
                        q=self._tracker.q.copy(),
                        qd=self._tracker.qd.copy(),
                        qdd=self._tracker.qdd.copy(),
                        goal_ticks=tuple(ticks),
                        gripper_tick=self._gripper_tick,
                        present_ticks=(
                            ()
                            if self._readout is None
                            else tuple(r.position_tick for r in self._readout.servos)
                        ),
                    )
                )
        if done:
            self._finish_motion(bus)

    def _advance_run(self) -> bool:
        """One cycle along the trajectory; True once it is finished.

        Raises:
            GraspFailed: The hold after a close on an object ended without
                the object between the fingers.
        """
        if self._run is None:
            return self._tracker.brake()
        if self._opening and self._run.hold_cycles > 0 and self._gripper_open():
            # Open already (the open at a task's start, after a place), or
            # sooner than the actuation time: the arm stands no longer.
            self._run.hold_cycles = 0
            self._opening = False
        done, event = self._run.advance(self._tracker, self.dt_s)
        if event is not None:
            self._actuate_gripper(event)
        elif self._grip is not None and self._run.hold_cycles == 0:
            grip, self._grip = self._grip, None
            self._check_grasp(grip)
        return done

    def _actuate_gripper(self, event: GripperEvent) -> None:
        """Start opening or closing: a close on an object aims a squeeze
        inside its width (the servo presses with its proportional torque,
        under its torque limit) and is checked when the hold ends."""
        gripper = self.robot.gripper
        self._opening = event.action == "open"
        if event.action == "open":
            self._gripper_tick = gripper.open_tick
        elif event.width_m is None:
            self._gripper_tick = gripper.closed_tick
        else:
            self._gripper_tick = gripper.tick_for_width(event.width_m - gripper.squeeze_m)
            self._grip = event
        span_rad = abs(gripper.open_tick - gripper.closed_tick) * self.robot.rad_per_tick
        # a little faster than the span over the actuation time: the servo
        # accelerates and settles within it
        self._gripper_speed_rad_s = 1.5 * span_rad / max(gripper.actuation_time_s, 0.05)
        log.info("gripper %s%s", event.action,
                 "" if event.width_m is None else f" on {1e3 * event.width_m:.1f} mm")

    def _gripper_open(self) -> bool:
        """Whether the gripper's last reported position is its open goal."""
        readout = self._readout
        if readout is None:
            return False
        gripper = self.robot.gripper
        tick = readout.by_id(gripper.servo_id).position_tick
        return abs(tick - gripper.open_tick) <= GRIPPER_AT_GOAL_TICKS

    def _check_grasp(self, event: GripperEvent) -> None:
        """Holding, or :class:`GraspFailed` (``missed`` / ``jammed``), from the
        gripper's present position and load at the end of the close."""
        gripper, readout = self.robot.gripper, self._readout
        assert event.width_m is not None and readout is not None
        reading = readout.by_id(gripper.servo_id)
        width = gripper.width_at(reading.position_tick)
        load, least = abs(reading.load), gripper.grip_load_threshold(self.robot.servo.p_gain)
        if load >= least and abs(width - event.width_m) <= gripper.grip_tolerance_m:
            log.info("holding: gap %.1f mm, load %.2f", 1e3 * width, load)
            return
        outcome = "missed" if load < least else "jammed"
        raise GraspFailed(outcome, width, event.width_m, load)

    def _finish_motion(self, bus: Bus) -> None:
        if self._mode is _Mode.FAULT_BRAKING:
            self._torque_off_faulted(bus)
            self._mode = _Mode.FAULT
            self._next_retry_s = time.monotonic() + self.options.retry_period_s
            return
        if self._mode is _Mode.EXECUTING and self._run is not None:
            log.info("trajectory %d done", self._run.trajectory_id)
            self._finished_id = self._run.trajectory_id
            self._finished_ids.append(self._run.trajectory_id)
        elif self._mode is _Mode.STOPPING:
            log.info("stopped")
        self._mode = _Mode.IDLE

    def _enter_fault(self, bus: Bus, fault: Fault, brake: bool) -> None:
        """Stop streaming the trajectory; brake if writes still reach the bus.

        The first fault is the one reported; a second one while braking
        (the port going too) only ends the braking.
        """
        if self._mode in (_Mode.FAULT_BRAKING, _Mode.FAULT):
            log.error("fault while in fault: %s", fault.message)
        else:
            log.error("fault: %s", fault.message)
            self._fault = fault
            self._last_fault = fault
        self._run = None
        self._drop_pending()
        if brake and bus.is_open and not self._tracker.at_rest and self._mode is not _Mode.FAULT:
            self._mode = _Mode.FAULT_BRAKING
            return
        self._tracker.qd[:] = 0.0
        self._tracker.qdd[:] = 0.0
        if bus.is_open:
            self._torque_off_faulted(bus)
        self._mode = _Mode.FAULT
        self._next_retry_s = time.monotonic() + self.options.retry_period_s

    def _drop_pending(self) -> None:
        """A trajectory accepted but not started is dropped (and so marked)."""
        with self._lock:
            if self._pending is not None:
                self._taken_id = self._pending.trajectory_id
                self._pending = None

    def _torque_off_faulted(self, bus: Bus) -> None:
        fault = self._fault
        if fault is None or not fault.cuts_torque:
            return
        assert fault.servo_id is not None
        try:
            bus.set_torque(False, [fault.servo_id])
            log.warning("torque off on servo %d (%s)", fault.servo_id, ", ".join(fault.errors))
        except BusError as error:  # its shutdown logic has done it already
            log.warning("torque off on servo %d failed: %s", fault.servo_id, error)

    def _joint_name(self, servo_id: int | None) -> str | None:
        for spec in self._specs:
            if spec.servo_id == servo_id:
                return spec.name
        return None

    def _publish(self, bus: Bus) -> None:
        status = {
            _Mode.IDLE: Status.IDLE,
            _Mode.EXECUTING: Status.EXECUTING,
            _Mode.STOPPING: Status.STOPPING,
            _Mode.FAULT_BRAKING: Status.FAULT,
            _Mode.FAULT: Status.FAULT,
            _Mode.CONNECTING: Status.CONNECTING,
        }[self._mode]
        readout = self._readout
        servos: tuple[ServoState, ...] = ()
        q = qd = ()
        if readout is not None:
            servos = tuple(ServoState.from_reading(self.robot, r) for r in readout.servos)
            q = tuple(s.position_rad for s in servos[: self.robot.dof])
            qd = tuple(s.velocity_rad_s for s in servos[: self.robot.dof])
        run = self._run
        state = DriverState(
            status=status,
            t_s=readout.t_s if readout is not None else 0.0,
            cycle=self._cycle,
            command_cycles=self._command_cycles,
            q_rad=q,
            qd_rad_s=qd,
            q_cmd_rad=tuple(float(v) for v in self._tracker.q),
            qd_cmd_rad_s=tuple(float(v) for v in self._tracker.qd),
            servos=servos,
            gripper_tick=self._gripper_tick,
            trajectory_id=None if run is None else run.trajectory_id,
            last_trajectory_id=self._taken_id,
            finished_trajectory_id=self._finished_id,
            progress_s=None if run is None else run.t_s,
            duration_s=None if run is None else run.plan.duration_s,
            fault=self._fault,
            last_fault=self._last_fault,
            overruns=self._overruns,
            comm_errors=self._comm_errors,
            replies=bus.reply_counts(),
        )
        with self._changed:
            self._state = state
            self._changed.notify_all()
