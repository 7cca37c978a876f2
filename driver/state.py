"""What the executor reports: status, per-servo state, the fault and why.

Frozen snapshots, safe to hand to another thread, with ``to_json()`` giving
plain JSON values (SI units) for the transport layer.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import numpy as np
from dynamixel_sdk import robotis_def

from driver.bus import GRIPPER, JOINT_SHUTDOWN, ServoReading, alarm_shutdown
from driver.exceptions import CommError, PortUnavailable, ServoError
from driver.protocol1 import error_names
from driver.replies import ReplyCounts
from scenes.exceptions import ArmplanError
from scenes.model import Robot

__all__ = ["CommandSample", "DriverState", "Fault", "ServoState", "Status"]


class Status(StrEnum):
    """What the driver is doing.

    ``connecting``: before the bus was first taken. ``idle``: servos hold
    their goals, only read. ``executing``: streaming a trajectory.
    ``stopping``: braking after :meth:`~driver.executor.Executor.stop`.
    ``fault``: see :attr:`DriverState.fault`; the bus is retried.
    """

    CONNECTING = "connecting"
    IDLE = "idle"
    EXECUTING = "executing"
    STOPPING = "stopping"
    FAULT = "fault"


@dataclass(frozen=True)
class Fault:
    """Why the driver stopped.

    Attributes:
        cause: ``servo_error``, ``bus_lost`` (silent mid-run, or an
            input-voltage alarm: waits for a reset), ``no_reply``,
            ``corrupt_reply``, ``comm_error`` (at start: retried),
            ``port_lost``, ``wrong_model`` or another error code.
        message: One line for a human.
        servo_id: The servo concerned (None for the port).
        joint: Its joint name (``gripper`` for the gripper).
        errors: Error bits by name (``overload``...), for ``servo_error``.
        comm_code: dynamixel-sdk COMM code, for reply failures.
        code: The underlying error's code.
        detail: The underlying error's data.
        t_s: Monotonic time of detection [s].
    """

    cause: str
    message: str
    servo_id: int | None
    joint: str | None
    errors: tuple[str, ...]
    comm_code: int | None
    code: str
    detail: dict[str, Any]
    t_s: float

    @classmethod
    def from_error(
        cls, error: ArmplanError, joint_name: Callable[[int | None], str | None]
    ) -> Fault:
        """The fault an error stands for."""
        servo_id = getattr(error, "servo_id", None)
        joint = joint_name(servo_id)
        errors: tuple[str, ...] = ()
        comm_code = None
        if isinstance(error, PortUnavailable):
            cause = "port_lost"
        elif isinstance(error, CommError):
            comm_code = error.comm_code
            cause = {
                robotis_def.COMM_RX_TIMEOUT: "no_reply",
                robotis_def.COMM_RX_CORRUPT: "corrupt_reply",
            }.get(error.comm_code, "comm_error")
        elif isinstance(error, ServoError):
            cause = "servo_error"
            errors = error.errors
        else:
            cause = error.code
        message = str(error)
        if "input_voltage" in errors:  # the supply sagged: a power dip, as good as a lost bus
            cause = "bus_lost"
            message = (f"{error}: the supply dipped out of the servos' voltage range; a dip "
                       "can leave servos limp or rebooted; check the arm and what it held")
        elif joint == GRIPPER and errors == ("overload",):
            message = (f"{error}: the gripper presses past its torque limit (what it holds is "
                       "wider than its figure?) and keeps holding it: its Alarm Shutdown "
                       "leaves overload out; check what it holds, then reset")
        return cls(
            cause=cause,
            message=message,
            servo_id=servo_id,
            joint=joint,
            errors=errors,
            comm_code=comm_code,
            code=error.code,
            detail=error.detail(),
            t_s=time.monotonic(),
        )

    @classmethod
    def tracking(cls, reason: str) -> Fault:
        """Ruckig found no way to the target (a bug or a bad trajectory)."""
        return cls(
            cause="tracking",
            message=f"tracking failed: {reason}",
            servo_id=None,
            joint=None,
            errors=(),
            comm_code=None,
            code="tracking_failed",
            detail={"reason": reason},
            t_s=time.monotonic(),
        )

    @classmethod
    def bus_lost(cls, silence: Fault, silent_s: float) -> Fault:
        """The bus went silent (no reply at all, not a garbled one) for longer
        than the comm timeout while it was up: a pulled cable or a power dip,
        after which the servos past the break are limp (an MX-28 powers up
        with its torque off) and the arm may have dropped what it held.
        Unlike a failed start, it waits for a person: torque never comes back
        by itself."""
        return replace(silence, cause="bus_lost", message=(
            f"the bus went silent for {silent_s:.2f} s ({silence.message}): a pulled cable or "
            "a power dip leaves the servos past it limp; check the arm and what it held"))

    @property
    def needs_reset(self) -> bool:
        """A servo error that turned torque off (overload, overheating, input
        voltage), or a bus that went silent mid-run: the arm stays unpowered
        there until a person resets it (``Executor.reset``, ``armplan driver
        reset``), never by itself."""
        return self.cause == "bus_lost" or (
            self.cause == "servo_error" and any(e in TORQUE_OFF_ERRORS for e in self.errors))

    @property
    def cuts_torque(self) -> bool:
        """Whether the executor turns the faulted servo's torque off: an
        input-voltage alarm, or an error the servo's own Alarm Shutdown
        cuts its torque for (:func:`driver.bus.alarm_shutdown`: not an
        overload on the gripper, which keeps holding what it holds)."""
        if self.servo_id is None:
            return False
        cut = {"input_voltage", *error_names(alarm_shutdown(self.joint or ""))}
        return bool(cut & set(self.errors))

    def to_json(self) -> dict[str, Any]:
        to_clear = "clears by itself once every servo answers cleanly"
        if self.needs_reset:
            to_clear = ("torque stays off on that servo: " if self.cuts_torque else
                        "the servo keeps its torque: ") + (
                "check the arm, then `armplan driver reset` (or a query on "
                "<prefix>/command/reset)")
        return {
            "cause": self.cause,
            "needs_reset": self.needs_reset,
            "to_clear": to_clear,
            "message": self.message,
            "servo_id": self.servo_id,
            "joint": self.joint,
            "errors": list(self.errors),
            "comm_code": self.comm_code,
            "code": self.code,
            "detail": self.detail,
        }


TORQUE_OFF_ERRORS = ("input_voltage", *error_names(JOINT_SHUTDOWN))
"""Error bits after which a joint's torque is cut (its Alarm Shutdown, 36,
and the driver for a dipped supply) and stays off: the fault waits for a
person's reset. The gripper waits too, its torque kept on an overload
(:attr:`Fault.cuts_torque`)."""


@dataclass(frozen=True)
class ServoState:
    """One servo, in joint terms where it drives a joint.

    Attributes:
        servo_id: Servo ID.
        name: Joint name, or ``gripper``.
        position_tick: Present position [tick].
        position_rad: Joint angle [rad] (gripper: tick * 2 pi / 4096).
        velocity_rad_s: Joint velocity [rad/s].
        load: Present load, fraction of max torque, signed like the joint.
        voltage_v: Supply [V].
        temperature_c: Temperature [deg C].
        errors: Error bits of its last status packet.
    """

    servo_id: int
    name: str
    position_tick: int
    position_rad: float
    velocity_rad_s: float
    load: float
    voltage_v: float
    temperature_c: float
    errors: tuple[str, ...]

    @classmethod
    def from_reading(cls, robot: Robot, reading: ServoReading) -> ServoState:
        for joint in robot.joints:
            if joint.servo_id == reading.servo_id:
                sign = joint.tick_sign
                position = (reading.position_tick - joint.tick_offset) * sign * robot.rad_per_tick
                name = joint.name
                break
        else:
            sign, name = 1, GRIPPER
            position = reading.position_tick * robot.rad_per_tick
        return cls(
            servo_id=reading.servo_id,
            name=name,
            position_tick=reading.position_tick,
            position_rad=float(position),
            velocity_rad_s=sign * reading.speed_rad_s,
            load=sign * reading.load,
            voltage_v=reading.voltage_v,
            temperature_c=reading.temperature_c,
            errors=reading.errors,
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "servo_id": self.servo_id,
            "name": self.name,
            "position_tick": self.position_tick,
            "position_rad": self.position_rad,
            "velocity_rad_s": self.velocity_rad_s,
            "load": self.load,
            "voltage_v": self.voltage_v,
            "temperature_c": self.temperature_c,
            "errors": list(self.errors),
        }


@dataclass(frozen=True)
class DriverState:
    """A snapshot of the driver, published every cycle.

    Attributes:
        status: What it is doing.
        t_s: Monotonic time of the last bulk read [s] (its age tells
            staleness; it stops advancing in ``fault``).
        cycle: Control cycles run (each one bulk read).
        command_cycles: Cycles that sent goals (each one sync write).
        q_rad: Present joint angles, shape (dof,) [rad].
        qd_rad_s: Present joint velocities [rad/s].
        q_cmd_rad: Commanded joint angles [rad].
        qd_cmd_rad_s: Commanded joint velocities [rad/s].
        servos: Every servo, joints first, gripper last.
        gripper_tick: The gripper's goal [tick].
        trajectory_id: The trajectory being executed (None when not).
        last_trajectory_id: The last one taken over by the bus thread.
        finished_trajectory_id: The last one run to its end (a stop, a fault
            or a take-over ends one without finishing it).
        progress_s: Time along it [s].
        duration_s: Its duration [s].
        fault: The current fault (None unless ``fault``).
        last_fault: The most recent fault, kept after recovery.
        overruns: Cycles that started more than a period late.
        comm_errors: Bulk reads that failed (each, not just faults).
        replies: How the bulk reads were answered: in time, late, lost or
            garbled, the reply times and the reply timeout they set.
    """

    status: Status
    t_s: float
    cycle: int
    command_cycles: int
    q_rad: tuple[float, ...]
    qd_rad_s: tuple[float, ...]
    q_cmd_rad: tuple[float, ...]
    qd_cmd_rad_s: tuple[float, ...]
    servos: tuple[ServoState, ...]
    gripper_tick: int
    trajectory_id: int | None
    last_trajectory_id: int | None
    finished_trajectory_id: int | None
    progress_s: float | None
    duration_s: float | None
    fault: Fault | None
    last_fault: Fault | None
    overruns: int
    comm_errors: int
    replies: ReplyCounts | None = None

    @classmethod
    def empty(cls, robot: Robot) -> DriverState:
        """Before anything was read."""
        return cls(
            status=Status.CONNECTING,
            t_s=0.0,
            cycle=0,
            command_cycles=0,
            q_rad=(),
            qd_rad_s=(),
            q_cmd_rad=tuple(float(v) for v in np.zeros(robot.dof)),
            qd_cmd_rad_s=tuple(float(v) for v in np.zeros(robot.dof)),
            servos=(),
            gripper_tick=robot.gripper.open_tick,
            trajectory_id=None,
            last_trajectory_id=None,
            finished_trajectory_id=None,
            progress_s=None,
            duration_s=None,
            fault=None,
            last_fault=None,
            overruns=0,
            comm_errors=0,
        )

    def to_json(self) -> dict[str, Any]:
        """Plain JSON values (SI units)."""
        return {
            "status": self.status.value,
            "cycle": self.cycle,
            "command_cycles": self.command_cycles,
            "q_rad": list(self.q_rad),
            "qd_rad_s": list(self.qd_rad_s),
            "q_cmd_rad": list(self.q_cmd_rad),
            "qd_cmd_rad_s": list(self.qd_cmd_rad_s),
            "servos": [s.to_json() for s in self.servos],
            "gripper_tick": self.gripper_tick,
            "trajectory_id": self.trajectory_id,
            "last_trajectory_id": self.last_trajectory_id,
            "finished_trajectory_id": self.finished_trajectory_id,
            "progress_s": self.progress_s,
            "duration_s": self.duration_s,
            "fault": None if self.fault is None else self.fault.to_json(),
            "last_fault": None if self.last_fault is None else self.last_fault.to_json(),
            "overruns": self.overruns,
            "comm_errors": self.comm_errors,
            "replies": None if self.replies is None else self.replies.to_json(),
        }


@dataclass(frozen=True)
class CommandSample:
    """One commanded state, as recorded with ``ExecutorOptions.record``.

    Attributes:
        cycle: Cycle number.
        t_s: Monotonic time [s].
        mode: ``executing``, ``stopping`` or ``fault_braking``.
        trajectory_id: The trajectory (None when braking without one).
        t_traj_s: Time along it [s].
        q: Commanded angles [rad], shape (dof,).
        qd: Commanded velocities [rad/s].
        qdd: Commanded accelerations [rad/s^2].
        goal_ticks: Goals sent to the joint servos [tick].
        gripper_tick: Goal sent to the gripper [tick].
        present_ticks: Present positions read in the same cycle, before
            the goals were sent, every servo in bus order [tick].
    """

    cycle: int
    t_s: float
    mode: str
    trajectory_id: int | None
    t_traj_s: float | None
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    goal_ticks: tuple[int, ...]
    gripper_tick: int
    present_ticks: tuple[int, ...]
