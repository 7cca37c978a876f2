"""Typed errors of the servo-bus driver, each carrying the data a caller needs.

Two families: :class:`TrajectoryRejected` (a trajectory fails validation;
nothing was sent to the bus) and :class:`BusError` (the port, a servo or
the wire failed). Codes are stable strings for the transport edge.
"""

from __future__ import annotations

from typing import Any

from scenes.exceptions import ArmplanError

__all__ = [
    "BusError",
    "CommError",
    "DriverError",
    "DriverNotReady",
    "GraspFailed",
    "GripperEventWhileMoving",
    "JointLimitExceeded",
    "KinematicLimitExceeded",
    "ModelMismatch",
    "NonFiniteValue",
    "NotAtRest",
    "PortUnavailable",
    "ServoError",
    "StartTooFar",
    "TickLimitExceeded",
    "TimeNotIncreasing",
    "TrajectoryRejected",
    "TrajectoryShapeError",
    "UnexpectedBusError",
]


class DriverError(ArmplanError):
    """Base class of the driver's errors."""

    code = "driver_error"


# -- trajectory validation ----------------------------------------------------


class TrajectoryRejected(DriverError):
    """A trajectory failed validation; nothing reached the bus."""

    code = "trajectory_rejected"


class TrajectoryShapeError(TrajectoryRejected):
    """Joint names or array shapes do not match the robot.

    Attributes:
        field: Which part (``joint_names``, ``q``, ...).
        reason: What is wrong with it.
    """

    code = "trajectory_shape"

    def __init__(self, field: str, reason: str) -> None:
        self.field, self.reason = field, reason
        super().__init__(f"trajectory {field}: {reason}")

    def detail(self) -> dict[str, Any]:
        return {"field": self.field, "reason": self.reason}


class NonFiniteValue(TrajectoryRejected):
    """A NaN or infinity in the trajectory.

    Attributes:
        field: ``t``, ``q``, ``qd``, ``qdd`` or ``gripper``.
        sample: Index of the first bad sample.
        joint: Joint name (None for ``t`` and ``gripper``).
    """

    code = "trajectory_not_finite"

    def __init__(self, field: str, sample: int, joint: str | None) -> None:
        self.field, self.sample, self.joint = field, sample, joint
        where = f"{field}[{sample}]" + (f" ({joint})" if joint else "")
        super().__init__(f"{where} is not finite")

    def detail(self) -> dict[str, Any]:
        return {"field": self.field, "sample": self.sample, "joint": self.joint}


class TimeNotIncreasing(TrajectoryRejected):
    """Sample times do not increase strictly.

    Attributes:
        sample: Index of the sample whose time is not after the previous one.
        t_prev: Time of the previous sample [s].
        t: Its time [s].
    """

    code = "time_not_increasing"

    def __init__(self, sample: int, t_prev: float, t: float) -> None:
        self.sample, self.t_prev, self.t = sample, float(t_prev), float(t)
        super().__init__(
            f"t[{sample}] = {t:.6f} s does not follow t[{sample - 1}] = {t_prev:.6f} s"
        )

    def detail(self) -> dict[str, Any]:
        return {"sample": self.sample, "t_prev_s": self.t_prev, "t_s": self.t}


class JointLimitExceeded(TrajectoryRejected):
    """A position outside the joint's limits.

    Attributes:
        joint: Joint name.
        sample: Sample index.
        value: Position [rad].
        lower: Lower limit [rad].
        upper: Upper limit [rad].
    """

    code = "joint_limit"

    def __init__(self, joint: str, sample: int, value: float, lower: float, upper: float) -> None:
        self.joint, self.sample = joint, sample
        self.value, self.lower, self.upper = float(value), float(lower), float(upper)
        super().__init__(
            f"{joint} = {value:.4f} rad at sample {sample} is outside "
            f"[{lower:.4f}, {upper:.4f}] rad"
        )

    def detail(self) -> dict[str, Any]:
        return {
            "joint": self.joint,
            "sample": self.sample,
            "value_rad": self.value,
            "lower_rad": self.lower,
            "upper_rad": self.upper,
        }


class TickLimitExceeded(TrajectoryRejected):
    """A goal outside the servo's calibrated tick range.

    Raised by validation (with joint and sample) and by the bus as a last
    guard before a goal is written (sample None).

    Attributes:
        servo_id: Servo ID.
        tick: The goal [tick].
        tick_min: Lowest allowed [tick].
        tick_max: Highest allowed [tick].
        joint: Joint name ("gripper" for the gripper servo).
        sample: Trajectory sample index, when from validation.
    """

    code = "tick_limit"

    def __init__(
        self,
        servo_id: int,
        tick: int,
        tick_min: int,
        tick_max: int,
        joint: str,
        sample: int | None = None,
    ) -> None:
        self.servo_id, self.tick = servo_id, int(tick)
        self.tick_min, self.tick_max = int(tick_min), int(tick_max)
        self.joint, self.sample = joint, sample
        at = "" if sample is None else f" at sample {sample}"
        super().__init__(
            f"{joint} (servo {servo_id}) goal {tick} ticks{at} is outside [{tick_min}, {tick_max}]"
        )

    def detail(self) -> dict[str, Any]:
        return {
            "servo_id": self.servo_id,
            "tick": self.tick,
            "tick_min": self.tick_min,
            "tick_max": self.tick_max,
            "joint": self.joint,
            "sample": self.sample,
        }


class KinematicLimitExceeded(TrajectoryRejected):
    """A velocity or acceleration beyond the joint's limit (with tolerance).

    Attributes:
        quantity: ``velocity``, ``acceleration``, ``implied_velocity``
            (the position step between samples over their time step) or
            ``jerk`` (the acceleration step over the time step).
        joint: Joint name.
        sample: Sample index.
        value: Magnitude [rad/s, rad/s^2 or rad/s^3].
        limit: Allowed magnitude, tolerance included.
    """

    code = "kinematic_limit"

    def __init__(self, quantity: str, joint: str, sample: int, value: float, limit: float) -> None:
        self.quantity, self.joint, self.sample = quantity, joint, sample
        self.value, self.limit = float(value), float(limit)
        super().__init__(f"{joint} {quantity} {value:.4f} at sample {sample} exceeds {limit:.4f}")

    def detail(self) -> dict[str, Any]:
        return {
            "quantity": self.quantity,
            "joint": self.joint,
            "sample": self.sample,
            "value": self.value,
            "limit": self.limit,
        }


class StartTooFar(TrajectoryRejected):
    """The first sample is not where the arm is (a jump at the start).

    Attributes:
        joint: Joint with the largest gap.
        start: Trajectory's first position [rad].
        present: The arm's position (commanded when moving) [rad].
        tolerance: Allowed gap [rad].
    """

    code = "start_mismatch"

    def __init__(self, joint: str, start: float, present: float, tolerance: float) -> None:
        self.joint, self.start, self.present = joint, float(start), float(present)
        self.tolerance = float(tolerance)
        super().__init__(
            f"{joint} starts at {start:.4f} rad but is at {present:.4f} rad "
            f"(gap {abs(start - present):.4f} > {tolerance:.4f})"
        )

    def detail(self) -> dict[str, Any]:
        return {
            "joint": self.joint,
            "start_rad": self.start,
            "present_rad": self.present,
            "tolerance_rad": self.tolerance,
        }


class NotAtRest(TrajectoryRejected):
    """The trajectory moves where it must hold still.

    Attributes:
        where: ``end`` or ``gripper``.
        t: Time [s].
        joint: Joint name.
        velocity: Its velocity there [rad/s].
        tolerance: Allowed [rad/s].
    """

    code = "not_at_rest"

    def __init__(self, where: str, t: float, joint: str, velocity: float, tolerance: float) -> None:
        self.where, self.t, self.joint = where, float(t), joint
        self.velocity, self.tolerance = float(velocity), float(tolerance)
        super().__init__(
            f"{joint} moves at {velocity:.4f} rad/s at the {where} (t = {t:.3f} s); "
            f"must be below {tolerance:.4f}"
        )

    def detail(self) -> dict[str, Any]:
        return {
            "where": self.where,
            "t_s": self.t,
            "joint": self.joint,
            "velocity_rad_s": self.velocity,
            "tolerance_rad_s": self.tolerance,
        }


class GripperEventWhileMoving(NotAtRest):
    """A gripper event at a time the arm is moving."""

    code = "gripper_while_moving"

    def __init__(self, t: float, joint: str, velocity: float, tolerance: float) -> None:
        super().__init__("gripper event", t, joint, velocity, tolerance)


class DriverNotReady(DriverError):
    """The driver cannot take a trajectory now (fault, no bus, closed).

    Attributes:
        status: Its status.
        reason: Why.
    """

    code = "driver_not_ready"

    def __init__(self, status: str, reason: str) -> None:
        self.status, self.reason = status, reason
        super().__init__(f"driver is {status}: {reason}")

    def detail(self) -> dict[str, Any]:
        return {"status": self.status, "reason": self.reason}


# -- the bus ---------------------------------------------------------------------


class BusError(DriverError):
    """The port, the wire or a servo failed."""

    code = "bus_error"


class GraspFailed(DriverError):
    """After closing on an object, the gripper does not hold it.

    Attributes:
        outcome: ``missed`` (the fingers reached their goal, pressing on
            nothing: the object is not there) or ``jammed`` (they press, but
            not at the object's width: on something else, or stuck).
        width_m: The gap between the fingers as read [m].
        expected_m: The object's width [m].
        load: Present Load of the gripper servo (fraction of its maximum).
    """

    code = "grasp_failed"

    def __init__(self, outcome: str, width_m: float, expected_m: float, load: float) -> None:
        self.outcome, self.width_m, self.expected_m, self.load = outcome, width_m, expected_m, load
        what = ("nothing between the fingers" if outcome == "missed"
                else "the fingers press on something else, or are stuck")
        super().__init__(
            f"grasp {outcome}: {what} (gap {1e3 * width_m:.1f} mm for a {1e3 * expected_m:.1f} "
            f"mm object, load {load:.2f}); the trajectory is abandoned before the lift")

    def detail(self) -> dict[str, Any]:
        return {"outcome": self.outcome, "width_m": self.width_m, "expected_m": self.expected_m,
                "load": self.load}


class UnexpectedBusError(BusError):
    """An exception from below the bus layer that no check anticipated (the
    SDK's own IndexError on a malformed reply, say): a fault, not the end of
    the bus thread.

    Attributes:
        operation: What the bus was doing.
        error: The exception's type and words.
    """

    code = "unexpected_bus_error"

    def __init__(self, operation: str, error: BaseException) -> None:
        self.operation, self.error = operation, f"{type(error).__name__}: {error}"
        super().__init__(f"{operation}: unexpected {self.error}")

    def detail(self) -> dict[str, Any]:
        return {"operation": self.operation, "error": self.error}


class PortUnavailable(BusError):
    """The serial port cannot be opened, or vanished.

    Attributes:
        port: Device path.
        reason: The operating system's words.
    """

    code = "port_unavailable"

    def __init__(self, port: str, reason: str) -> None:
        self.port, self.reason = port, reason
        super().__init__(f"port {port}: {reason}")

    def detail(self) -> dict[str, Any]:
        return {"port": self.port, "reason": self.reason}


class CommError(BusError):
    """A servo did not answer, or answered garbage.

    Attributes:
        servo_id: The servo (None for a broadcast).
        comm_code: dynamixel-sdk COMM code (``-3001`` = no status packet).
        comm_name: Its name (``COMM_RX_TIMEOUT``).
        operation: What was being done (``bulk_read``, ``ping``, ...).
    """

    code = "comm_error"

    def __init__(
        self, servo_id: int | None, comm_code: int, comm_name: str, operation: str
    ) -> None:
        self.servo_id, self.comm_code = servo_id, comm_code
        self.comm_name, self.operation = comm_name, operation
        who = "broadcast" if servo_id is None else f"servo {servo_id}"
        super().__init__(f"{operation}: {who}: {comm_name} ({comm_code})")

    def detail(self) -> dict[str, Any]:
        return {
            "servo_id": self.servo_id,
            "comm_code": self.comm_code,
            "comm_name": self.comm_name,
            "operation": self.operation,
        }


class ServoError(BusError):
    """A status packet with error bits set.

    Attributes:
        servo_id: The servo.
        error_bits: The raw error byte.
        errors: Names of the set bits (``overload``, ``overheating``...).
        operation: What was being done.
    """

    code = "servo_error"

    def __init__(
        self, servo_id: int, error_bits: int, errors: tuple[str, ...], operation: str
    ) -> None:
        self.servo_id, self.error_bits = servo_id, error_bits
        self.errors, self.operation = tuple(errors), operation
        super().__init__(
            f"{operation}: servo {servo_id} reports {', '.join(errors)} (0x{error_bits:02x})"
        )

    def detail(self) -> dict[str, Any]:
        return {
            "servo_id": self.servo_id,
            "error_bits": self.error_bits,
            "errors": list(self.errors),
            "operation": self.operation,
        }


class ModelMismatch(BusError):
    """A servo answered with another model number than the robot file's.

    Attributes:
        servo_id: The servo.
        model_number: What it reported.
        expected: What the robot file says (29 = MX-28).
    """

    code = "wrong_model"

    def __init__(self, servo_id: int, model_number: int, expected: int) -> None:
        self.servo_id, self.model_number, self.expected = servo_id, model_number, expected
        super().__init__(f"servo {servo_id} is model {model_number}, expected {expected}")

    def detail(self) -> dict[str, Any]:
        return {
            "servo_id": self.servo_id,
            "model_number": self.model_number,
            "expected": self.expected,
        }


class JointOutsideRange(BusError):
    """At setup a joint rests outside its tick range: torque on would drive
    it to the range's edge at once, whatever is in the way.

    Attributes:
        servo_id: The servo.
        joint: Its joint.
        tick: Where it rests [tick].
        tick_min: Lowest allowed [tick].
        tick_max: Highest allowed [tick].
    """

    code = "joint_outside_range"

    def __init__(self, servo_id: int, joint: str, tick: int, tick_min: int,
                 tick_max: int) -> None:
        self.servo_id, self.joint, self.tick = servo_id, joint, tick
        self.tick_min, self.tick_max = tick_min, tick_max
        super().__init__(
            f"{joint} (servo {servo_id}) rests at {tick} ticks, outside its range "
            f"[{tick_min}, {tick_max}]: move it inside by hand, torque off (the driver keeps "
            "trying), or check its calibration")

    def detail(self) -> dict[str, Any]:
        return {"servo_id": self.servo_id, "joint": self.joint, "tick": self.tick,
                "tick_min": self.tick_min, "tick_max": self.tick_max}
