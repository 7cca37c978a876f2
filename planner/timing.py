"""Time parameterization: TOPP-RA along a geometric path, Ruckig for
point-to-point moves, and the limit check of the sampled result.

TOPP-RA gives the time-optimal timing of a fixed path under joint velocity
and acceleration limits (and optionally gravity torques against the servos'
stall torque). Ruckig gives jerk-limited time-optimal joint moves between
rest states. Both produce :class:`Piece` objects that :func:`assemble`
samples at the driver's rate into a :class:`~scenes.trajectory.Trajectory`.
"""

from __future__ import annotations

import copy
import itertools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from planner.exceptions import TimingFailed
from scenes.model import Robot
from scenes.trajectory import GripperEvent, Segment, Trajectory

__all__ = [
    "GeometricPath",
    "LimitReport",
    "NaturalCubic",
    "Piece",
    "PiecewisePolynomial",
    "TimingOptions",
    "assemble",
    "check_limits",
    "hold",
    "jet",
    "joined",
    "quintic_hermite",
    "ruckig_move",
    "smoothed_optimal",
    "toppra_path",
    "with_parts",
]

log = logging.getLogger(__name__)

WARPS = 1
"""Local slow-downs of a smoothed timing before its uniform scaling."""

Evaluate = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class TimingOptions:
    """Settings of the time parameterization."""

    rate_hz: float = 100.0
    """Sampling rate of the output (the driver's rate)."""
    limit_scale: float = 0.95
    """Fraction of the velocity / acceleration limits TOPP-RA plans with, so
    the spline between its grid points stays under the real limits."""
    gridpoints: int = 200
    jerk_limited: bool = True
    """Time the path with Ruckig's jerk-limited profile of the path parameter,
    scaled to every joint limit, jerk included (the driver tracks with a
    jerk-limited filter and rejects trajectories far over the jerk limit);
    False: TOPP-RA's time-optimal profile, whose acceleration jumps."""
    gravity_torque: bool = False
    """Also bound the gravity torques by the servos' stall torque."""
    torque_scale: float = 0.8


@dataclass(frozen=True)
class Piece:
    """A timed part of the motion: ``evaluate(t)`` for t in [0, duration]."""

    name: str
    duration_s: float
    evaluate: Evaluate
    gripper: str | None = None  # "open" / "close" at the piece's start
    gripper_width_m: float | None = None  # a close's object width [m]
    parts: tuple[tuple[str, float], ...] = ()
    """The named parts one piece flows through, each with its start time
    [s] (the first at 0): one segment each; empty: the piece is one."""
    progress: Callable[[np.ndarray], np.ndarray] | None = None
    """The path parameter s in [0, 1] at the times t (a path's timing)."""


class PiecewisePolynomial:
    """A curve of polynomial pieces between knots, with its derivatives.

    On interval i, y(x_i + t) = sum_k c[k, i] t^k; beyond [x_0, x_n] the end
    pieces continue. Pieces of other curves can be cut out at their knots,
    moved and rescaled (:meth:`between`, :meth:`mapped`) and joined
    (:func:`joined`): a flowing path keeps a straight approach's own spline
    that way (:meth:`GeometricPath.spliced`).
    """

    def __init__(self, x: np.ndarray, c: np.ndarray) -> None:
        self.x = np.asarray(x, dtype=float)
        self.c = np.asarray(c, dtype=float)  # (degree + 1, intervals, dof)

    def __call__(self, s: np.ndarray | float, order: int = 0) -> np.ndarray:
        """The curve (``order`` 0) or its derivative of that order at s."""
        s = np.asarray(s, dtype=float)
        i = np.clip(np.searchsorted(self.x, s, side="right") - 1, 0, len(self.x) - 2)
        t = (s - self.x[i])[..., None]
        terms = len(self.c)
        if order >= terms:
            return np.zeros(t.shape[:-1] + self.c.shape[-1:])

        def c(k: int) -> np.ndarray:  # coefficient k of the derivative at each s
            factor = math.perm(k + order, order)  # (np.take: the fast gather)
            return factor * np.take(self.c[k + order], i, axis=0)

        value = c(terms - 1 - order)
        for k in range(terms - 2 - order, -1, -1):
            value = c(k) + t * value
        return value

    def between(self, first: int, last: int) -> PiecewisePolynomial:
        """The pieces from knot ``first`` to knot ``last``."""
        return PiecewisePolynomial(self.x[first: last + 1], self.c[:, first:last])

    def plus(self, other: PiecewisePolynomial) -> PiecewisePolynomial:
        """This curve plus a one-piece ``other`` (its polynomial continued
        over all of this curve's intervals)."""
        terms = max(len(self.c), len(other.c))
        c = np.concatenate([self.c, np.zeros((terms - len(self.c),) + self.c.shape[1:])])
        # The Taylor shift to each interval's start d: c'_m = sum_k C(k, m) d^(k-m) c_k.
        k = np.arange(len(other.c))
        power = np.maximum(k[None, :] - k[:, None], 0)  # [m, k]
        binomial = np.array([[math.comb(b, a) for b in k] for a in k], dtype=float)
        d = (self.x[:-1] - other.x[0])[:, None, None]
        shift = np.where(k[None, :] >= k[:, None], binomial * d ** power, 0.0)  # [i, m, k]
        c[: len(k)] += np.einsum("imk,kd->mid", shift, other.c[:, 0])
        return PiecewisePolynomial(self.x, c)

    def mapped(self, start: float, end: float) -> PiecewisePolynomial:
        """The same curve stretched onto [start, end]: y'(start + r (x - x_0))
        = y(x), r = (end - start) / (x_n - x_0)."""
        r = (end - start) / (self.x[-1] - self.x[0])
        x = start + (self.x - self.x[0]) * r
        x[-1] = end
        return PiecewisePolynomial(x, self.c / r ** np.arange(len(self.c))[:, None, None])


def joined(pieces: list[PiecewisePolynomial]) -> PiecewisePolynomial:
    """Curves one after the other, each starting at the knot where the one
    before ends."""
    terms = max(len(piece.c) for piece in pieces)
    c = [np.concatenate([piece.c, np.zeros((terms - len(piece.c),) + piece.c.shape[1:])])
         for piece in pieces]
    x = np.concatenate([pieces[0].x] + [piece.x[1:] for piece in pieces[1:]])
    return PiecewisePolynomial(x, np.concatenate(c, axis=1))


def quintic_hermite(x0: float, x1: float, start: tuple[np.ndarray, ...],
                    end: tuple[np.ndarray, ...]) -> PiecewisePolynomial:
    """The quintic from x0 to x1 with the given value, first and second
    derivative at each end (``start`` and ``end``: (y, y', y''))."""
    (y0, d0, a0), (y1, d1, a1) = start, end
    h = x1 - x0
    step = y1 - y0
    c3 = (20 * step - (8 * d1 + 12 * d0) * h - (3 * a0 - a1) * h * h) / (2 * h**3)
    c4 = (-30 * step + (14 * d1 + 16 * d0) * h + (3 * a0 - 2 * a1) * h * h) / (2 * h**4)
    c5 = (12 * step - 6 * (d1 + d0) * h - (a0 - a1) * h * h) / (2 * h**5)
    c = np.stack([y0, d0, a0 / 2.0, c3, c4, c5])[:, None, :]
    return PiecewisePolynomial(np.array([x0, x1]), c)


def jet(curve: PiecewisePolynomial, x: float) -> tuple[np.ndarray, ...]:
    """The value and first two derivatives of ``curve`` at x."""
    return tuple(np.asarray(curve(x, order)) for order in range(3))


_TOPPRA_CURVE: type | None = None


def _toppra_curve(curve: PiecewisePolynomial):  # type: ignore[no-untyped-def]
    """``curve`` on s in [x_0, x_n] as a TOPP-RA geometric path (the class is
    made on first use: importing TOPP-RA costs a process 0.7 s)."""
    global _TOPPRA_CURVE
    if _TOPPRA_CURVE is None:
        import toppra.interpolator as interpolator

        class Curve(interpolator.AbstractGeometricPath):  # type: ignore[misc]
            def __init__(self, curve: PiecewisePolynomial) -> None:
                self.curve = curve

            def __call__(self, path_positions, order: int = 0):  # type: ignore[no-untyped-def]
                return self.curve(path_positions, order)

            @property
            def dof(self) -> int:
                return int(self.curve.c.shape[-1])

            @property
            def path_interval(self) -> np.ndarray:
                return np.array([self.curve.x[0], self.curve.x[-1]])

        _TOPPRA_CURVE = Curve
    return _TOPPRA_CURVE(curve)


class NaturalCubic(PiecewisePolynomial):
    """The natural cubic spline through (x_i, y_i), with its derivatives.

    The same curve as scipy's ``CubicSpline(x, y, bc_type="natural")`` (what
    TOPP-RA's ``SplineInterpolator`` builds), in plain numpy: importing
    scipy.interpolate and TOPP-RA costs a process 1.5 s, more than a plan.
    Beyond [x_0, x_n] the end polynomials continue.
    """

    def __init__(self, x: np.ndarray, y: np.ndarray) -> None:
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        h = np.diff(x)
        slope = np.diff(y, axis=0) / h[:, None]
        n = len(x)
        m = np.zeros_like(y)  # second derivatives at the knots; 0 at the ends
        if n > 2:
            system = (np.diag(2.0 * (h[:-1] + h[1:])) + np.diag(h[1:-1], 1)
                      + np.diag(h[1:-1], -1))
            m[1:-1] = np.linalg.solve(system, 6.0 * np.diff(slope, axis=0))
        super().__init__(x, np.stack([
            y[:-1], slope - h[:, None] * (2.0 * m[:-1] + m[1:]) / 6.0,
            m[:-1] / 2.0, (m[1:] - m[:-1]) / (6.0 * h[:, None])]))


class GeometricPath:
    """The C2 spline through path waypoints, by normalised arc length s in [0, 1].

    This one curve is what the collision check samples and what TOPP-RA
    times, so the verified geometry is the executed geometry.
    """

    def __init__(self, waypoints: np.ndarray) -> None:
        waypoints = np.asarray(waypoints, dtype=float)
        steps = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
        keep = np.concatenate([[True], steps > 1e-9])
        self.waypoints = waypoints[keep]
        self.s: np.ndarray | None = None
        self.spline: NaturalCubic | None = None
        if len(self.waypoints) >= 2:
            s = np.concatenate([[0.0], np.cumsum(steps[keep[1:]])])
            self.s = s / s[-1]
            self.spline = NaturalCubic(self.s, self.waypoints)

    @property
    def is_point(self) -> bool:
        return self.spline is None

    def toppra(self):  # type: ignore[no-untyped-def]
        """The same curve as TOPP-RA's path object (imports TOPP-RA)."""
        if self.spline is None:
            raise ValueError("a single point is not a path")
        return _toppra_curve(self.spline)

    def spliced(self, line: GeometricPath, count: int, at_end: bool, blend: int
                ) -> GeometricPath:
        """This path with its last (``at_end``) or first ``count`` waypoints,
        which are ``line``'s last or first, on ``line``'s own spline between
        them: a flowing path that is, over a straight approach, that
        approach's own curve (the joined spline strays from it between the
        knots). The ``blend`` intervals beside them are corrected by the
        quintic that makes the joint C2 (it is zero, with its first two
        derivatives, at the far end). Unchanged when there are not ``blend``
        intervals beside them."""
        x, n, curve = self.s, len(self.waypoints), self.spline
        if (curve is None or line.spline is None or x is None
                or not 2 <= count <= len(line.waypoints) or count + blend > n):
            return self
        # The curve's own knots (an earlier splice may have merged some).
        j, k = (n - count, n - count - blend) if at_end else (count - 1, count - 1 + blend)
        kj, kk = (int(np.argmin(np.abs(curve.x - x[i]))) for i in (j, k))
        if not np.allclose(curve.x[[kj, kk]], x[[j, k]], rtol=0.0, atol=1e-12):
            return self
        last = len(curve.x) - 1
        if at_end:
            first = len(line.waypoints) - count
            exact = line.spline.between(first, first + count - 1).mapped(x[j], x[-1])
        else:
            exact = line.spline.between(0, count - 1).mapped(0.0, x[j])
        step = tuple(e - c for e, c in zip(jet(exact, x[j]), jet(curve, x[j]), strict=True))
        zero = (np.zeros_like(step[0]),) * 3
        if at_end:
            pieces = [curve.between(0, kk)] if kk > 0 else []
            pieces += [curve.between(kk, kj).plus(quintic_hermite(x[k], x[j], zero, step)), exact]
        else:
            pieces = [exact, curve.between(kj, kk).plus(quintic_hermite(x[j], x[k], step, zero))]
            pieces += [curve.between(kk, last)] if kk < last else []
        path = copy.copy(self)
        path.spline = joined(pieces)
        return path

    def sample(self, count: int) -> np.ndarray:
        """Points at ``count`` uniform values of s, shape (count, dof) [rad]."""
        if self.spline is None:
            return np.tile(self.waypoints[0], (count, 1))
        return self.spline(np.linspace(0.0, 1.0, count))


def toppra_path(
    robot: Robot,
    path: GeometricPath,
    name: str,
    options: TimingOptions | None = None,
) -> Piece:
    """Timing of a geometric path, rest to rest.

    With ``options.jerk_limited`` (the default) the timing is the
    jerk-limited one of :func:`_jerk_limited`, and TOPP-RA does not run.
    Otherwise TOPP-RA gives the time-optimal timing under velocity and
    acceleration limits scaled by ``options.limit_scale``; if the 1 kHz
    resampled result still exceeds a limit
    (the spline between its grid points), the scale is lowered and TOPP-RA
    runs again (at most three times).

    Raises:
        TimingFailed: TOPP-RA found no parameterization within the limits.
    """
    options = options or TimingOptions()
    if path.is_point:
        return hold(robot, path.waypoints[0], 0.0, name)
    if options.jerk_limited:
        return _jerk_limited(robot, path, name)
    scale = options.limit_scale
    for _ in range(3):
        piece = _toppra_once(robot, path, name, options, scale)
        report = check_limits(robot, [piece])
        worst = max(report.velocity, report.acceleration)
        if worst <= 1.0:
            return piece
        scale *= 0.98 / worst
    raise TimingFailed(
        f"{name!r} exceeds its limits after retiming (velocity {report.velocity:.3f}, "
        f"acceleration {report.acceleration:.3f} of the limit)"
    )


def _toppra_once(
    robot: Robot, path: GeometricPath, name: str, options: TimingOptions, scale: float
) -> Piece:
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    velocity = scale * robot.velocity
    acceleration = scale * robot.acceleration
    constraints = [
        constraint.JointVelocityConstraint(np.stack([-velocity, velocity], axis=1)),
        constraint.JointAccelerationConstraint(np.stack([-acceleration, acceleration], axis=1)),
    ]
    if options.gravity_torque:
        constraints.append(_torque_constraint(robot, options.torque_scale))
    instance = algo.TOPPRA(
        constraints,
        path.toppra(),
        gridpoints=np.linspace(0.0, 1.0, options.gridpoints + 1),
        solver_wrapper="seidel",
        parametrizer="ParametrizeConstAccel",
    )
    timed = instance.compute_trajectory(0.0, 0.0)
    if timed is None:
        raise TimingFailed(f"TOPP-RA found no parameterization of {name!r}")

    def evaluate(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.clip(t, 0.0, timed.duration)
        return timed(t), timed(t, 1), timed(t, 2)

    # s(t): between TOPP-RA's grid points the acceleration is constant
    # (its ParametrizeConstAccel)
    profile = _const_accel(np.asarray(instance.problem_data.gridpoints, dtype=float),
                           np.asarray(instance.problem_data.sd_vec, dtype=float))

    def progress(t: np.ndarray) -> np.ndarray:
        return _const_accel_s(*profile, np.atleast_1d(np.asarray(t, float)))

    return Piece(name, float(timed.duration), evaluate, progress=progress)


def _ruckig_rest_to_rest(start, target, v_max, a_max, j_max, name: str):  # type: ignore[no-untyped-def]
    """Ruckig's time-optimal jerk-limited profile from rest to rest, one
    entry per degree of freedom.

    Raises:
        TimingFailed: Ruckig found no profile.
    """
    from ruckig import InputParameter, Result, Ruckig
    from ruckig import Trajectory as RuckigTrajectory

    dof = len(start)
    request = InputParameter(dof)
    request.current_position = [float(x) for x in start]
    request.target_position = [float(x) for x in target]
    request.max_velocity = [float(x) for x in v_max]
    request.max_acceleration = [float(x) for x in a_max]
    request.max_jerk = [float(x) for x in j_max]
    profile = RuckigTrajectory(dof)
    status = Ruckig(dof).calculate(request, profile)
    if status not in (Result.Working, Result.Finished):
        raise TimingFailed(f"Ruckig found no profile for {name!r}: {status}")
    return profile


def _profile_at(profile, t: np.ndarray, dof: int = 0) -> tuple[np.ndarray, ...]:  # type: ignore[no-untyped-def]
    """Degree of freedom ``dof`` of a Ruckig rest-to-rest profile at the
    times t: position, velocity, acceleration and jerk, exactly, from its
    seven constant-jerk phases (vectorized: no call per sample)."""
    phases = profile.profiles[0][dof]
    if phases.brake.duration > 0.0 or phases.accel.duration > 0.0:
        raise TimingFailed("a rest-to-rest profile has no brake or pre-acceleration phase")
    starts = np.concatenate([[0.0], np.cumsum(phases.t)[:-1]])
    t = np.clip(t, 0.0, profile.duration)
    i = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
    tau = t - starts[i]
    j, a, v, p = (np.asarray(x)[i] for x in (phases.j, phases.a[:7], phases.v[:7], phases.p[:7]))
    return (p + tau * (v + tau * (a / 2.0 + tau * j / 6.0)),
            v + tau * (a + tau * j / 2.0), a + tau * j, j)


def _jerk_limited(robot: Robot, path: GeometricPath, name: str) -> Piece:
    """A jerk-limited rest-to-rest timing of the path with every joint limit.

    Ruckig gives the time-optimal jerk-limited profile of the path parameter
    s from 0 to 1, under the limits the joints impose through the path's
    tangent (velocity v_j / max|dq_j/ds|, likewise acceleration and jerk);
    it starts and ends at rest with zero acceleration, so pieces join without
    a jump. The curvature terms of the joint acceleration and jerk are then
    met by one exact uniform time scaling k (velocity / k, acceleration / k^2,
    jerk / k^3). The geometry is the verified path's, untouched.
    """
    cubic = path.spline
    tangent = np.abs(np.asarray(cubic(np.linspace(0.0, 1.0, 2001), 1))).max(axis=0)
    tangent = np.maximum(tangent, 1e-9)
    profile = _ruckig_rest_to_rest(
        [0.0], [1.0], [np.min(robot.velocity / tangent)],
        [np.min(robot.acceleration / tangent)], [np.min(robot.jerk / tangent)], name,
    )
    # k from a dense (1 ms) sampling of the exact profile.
    t_check = np.linspace(0.0, profile.duration, max(200, int(profile.duration / 1e-3)))
    s, sd, sdd, sddd = _profile_at(profile, t_check)
    k = max(1.0, float(_limit_use(robot, cubic, s, sd, sdd, sddd).max())) * 1.01
    # (sampled, not the continuum: a little slack)

    def progress(t: np.ndarray) -> np.ndarray:
        return np.clip(_profile_at(profile, np.atleast_1d(np.asarray(t, float)) / k)[0],
                       0.0, 1.0)

    def evaluate(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s_t, sd_t, sdd_t, _ = _profile_at(profile, np.atleast_1d(np.asarray(t, float)) / k)
        s_t = np.clip(s_t, 0.0, 1.0)
        sd_t, sdd_t = sd_t / k, sdd_t / (k * k)
        q_s, q_ss = np.asarray(cubic(s_t, 1)), np.asarray(cubic(s_t, 2))
        return (np.asarray(cubic(s_t)), q_s * sd_t[:, None],
                q_ss * (sd_t * sd_t)[:, None] + q_s * sdd_t[:, None])

    return Piece(name, float(profile.duration * k), evaluate, progress=progress)


def with_parts(piece: Piece, parts: list[tuple[str, float]]) -> Piece:
    """``piece`` split into named parts at the path parameters where each
    starts (the first at 0), by its ``progress``: one segment each.

    Raises:
        ValueError: The piece has no s(t) (a hold).
    """
    if piece.progress is None:
        raise ValueError(f"{piece.name!r} has no path parameter to split it by")
    t = np.linspace(0.0, piece.duration_s, max(2, int(piece.duration_s / 1e-3) + 1))
    s = piece.progress(t)
    starts = [(name, float(t[min(int(np.searchsorted(s, s0, side="left")), len(t) - 1)]))
              for name, s0 in parts]
    return replace(piece, parts=tuple((name, 0.0 if i == 0 else start)
                                      for i, (name, start) in enumerate(starts)))


def smoothed_optimal(robot: Robot, path: GeometricPath, name: str,
                    options: TimingOptions | None = None) -> Piece:
    """Near time-optimal, jerk-limited timing of a path with varying
    curvature (a flow through a blend), from rest to rest.

    The time-optimal s(t) under the velocity and acceleration limits (scaled
    by ``options.limit_scale``; :func:`_time_optimal`, TOPP-RA's
    reachability analysis on half its grid) has a piecewise constant
    acceleration. Its path speed, sampled at 1 ms, is averaged over a
    sliding window of width tau = max_j 2 a_j / j_j (zero speed padded at
    both ends, so the distance is kept exactly and the motion still starts
    and ends at rest): the acceleration becomes piecewise linear, its steps
    ramps of at most twice the limit over tau, within the jerk limits.
    Where a joint limit is still exceeded, the time there is stretched
    (:func:`_slow_down`, kept only when the result ends sooner). A uniform
    time scaling k >= 1 then meets every joint limit, jerk included, on the
    1 ms samples. (Ruckig's profile of s under constant bounds, as in
    :func:`toppra_path`, must take the whole path at the pace of its
    tightest point; here the pace follows the path.)
    """
    options = options or TimingOptions()
    if path.is_point:
        return hold(robot, path.waypoints[0], 0.0, name)
    grid_s, grid_v, grid_t, grid_u = _time_optimal(
        robot, path, max(50, options.gridpoints // 2), options.limit_scale)
    dt = 1e-3
    tau = float(np.max(2.0 * robot.acceleration / robot.jerk))
    width = max(1, round(tau / dt))
    t = np.arange(0.0, grid_t[-1] + dt / 2, dt)
    speed = np.gradient(_const_accel_s(grid_s, grid_v, grid_t, grid_u, t), dt)
    padded = np.concatenate([np.zeros(width), speed, np.zeros(width)])
    smooth = np.convolve(padded, np.full(width, 1.0 / width), mode="full")[: len(padded)]
    moving = np.flatnonzero(smooth > 0.0)
    smooth = smooth[max(moving[0] - 1, 0): moving[-1] + 2]  # from rest to rest
    s_t = np.concatenate([[0.0], np.cumsum(0.5 * (smooth[1:] + smooth[:-1]) * dt)])
    s_t_length = s_t[-1]
    s_t = np.clip(s_t / s_t_length, 0.0, 1.0)
    cubic = path.spline
    sd = smooth / s_t_length  # the filtered speed itself: exactly 0 at both ends
    best = None
    for warp in range(WARPS + 1):
        sdd = np.gradient(sd, dt)
        sdd[[0, -1]] = 0.0  # at rest, the acceleration ramps from 0 (one-sided differences)
        ratio = _limit_use(robot, cubic, s_t, sd, sdd, np.gradient(sdd, dt))
        k = max(1.0, float(ratio.max())) * 1.01  # sampled, not the continuum: a little slack
        if best is None or (len(s_t) - 1) * dt * k < best[0]:
            best = ((len(s_t) - 1) * dt * k, k, s_t, sd, sdd)
        if ratio.max() <= 1.0 or warp == WARPS:
            break
        s_t, sd = _slow_down(s_t, sd, ratio, dt, width)  # the slower one may end faster
    _, k, s_t, sd, sdd = best
    grid = np.arange(len(s_t)) * dt
    duration = float(grid[-1] * k)
    log.debug("smoothed %s: optimal %.3f s, smoothed %.3f s, k %.3f", name, grid_t[-1],
              grid[-1], k)

    def progress(t: np.ndarray) -> np.ndarray:
        return np.interp(np.atleast_1d(np.asarray(t, float)) / k, grid, s_t)

    def evaluate(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # the 1 ms samples of s(t) and its derivatives, interpolated, at t / k
        local = np.atleast_1d(np.asarray(t, float)) / k
        s_now = np.interp(local, grid, s_t)
        sd_now, sdd_now = np.interp(local, grid, sd) / k, np.interp(local, grid, sdd) / (k * k)
        q_s, q_ss = np.asarray(cubic(s_now, 1)), np.asarray(cubic(s_now, 2))
        return (np.asarray(cubic(s_now)), q_s * sd_now[:, None],
                q_ss * (sd_now * sd_now)[:, None] + q_s * sdd_now[:, None])

    return Piece(name, duration, evaluate, progress=progress)


def _const_accel(grid_s: np.ndarray, grid_v: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The path speeds v at the grid points s as a profile of constant
    acceleration between them: (s, v, the times t at the grid points, the
    accelerations u between them)."""
    grid_v = np.maximum(grid_v, 0.0)
    steps = np.diff(grid_s)
    grid_t = np.concatenate([[0.0], np.cumsum(2.0 * steps
                                              / np.maximum(grid_v[1:] + grid_v[:-1], 1e-12))])
    return grid_s, grid_v, grid_t, (grid_v[1:] ** 2 - grid_v[:-1] ** 2) / (2.0 * steps)


def _const_accel_s(grid_s: np.ndarray, grid_v: np.ndarray, grid_t: np.ndarray,
                   grid_u: np.ndarray, t: np.ndarray) -> np.ndarray:
    """s at the times t of a :func:`_const_accel` profile."""
    t = np.clip(t, 0.0, grid_t[-1])
    i = np.clip(np.searchsorted(grid_t, t, side="right") - 1, 0, len(grid_u) - 1)
    tau = t - grid_t[i]
    return np.clip(grid_s[i] + grid_v[i] * tau + 0.5 * grid_u[i] * tau * tau, 0.0, 1.0)


def _time_optimal(robot: Robot, path: GeometricPath, intervals: int, scale: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The time-optimal path speed under the joint velocity and acceleration
    limits (times ``scale``), from rest to rest, on a grid of ``intervals``
    in s: the reachability analysis TOPP-RA does, in numpy (importing
    TOPP-RA costs a process 0.7 s).

    At each grid point the limits bound the path acceleration u = sdd, for
    a given x = sd^2, to an interval (|q_j' u + q_j'' x| <= a_j, linear in u
    and x), and x from above: by the velocity (x <= (v_j / |q_j'|)^2), by the
    acceleration of a joint whose q_j' vanishes (x <= a_j / |q_j''|), and
    where the joints' intervals for u no longer meet. A
    backward pass gives the largest x from which the end can still be
    reached at rest (decelerating, x_i + 2 ds u_min(x_i) <= x_{i+1}: one
    linear bound per joint); a forward pass accelerates as hard as the
    limits allow, below it. Returns the :func:`_const_accel` profile.
    """
    s = np.linspace(0.0, 1.0, intervals + 1)
    ds = 1.0 / intervals
    q1 = np.asarray(path.spline(s, 1))
    q2 = np.asarray(path.spline(s, 2))
    v = scale * robot.velocity
    a = scale * robot.acceleration
    moving = np.abs(q1) > 1e-9
    x_max = np.min(np.where(moving, (v / np.where(moving, np.abs(q1), 1.0)) ** 2, np.inf), 1)
    still = ~moving & (np.abs(q2) > 1e-12)
    x_max = np.minimum(x_max, np.min(np.where(still, a / np.where(still, np.abs(q2), 1.0),
                                              np.inf), 1))
    # u within [lo, hi]: for each moving joint, (-a - q2 x) / q1 and (a - q2 x) / q1
    # bound u; lo(x) = max_j (c_j + d_j x), hi(x) = min_j (e_j + f_j x)
    inv = np.where(moving, 1.0 / np.where(moving, q1, 1.0), 0.0)
    first, second = -a * inv, a * inv
    c = np.where(moving, np.minimum(first, second), -np.inf)
    e = np.where(moving, np.maximum(first, second), np.inf)
    d = np.where(moving, -q2 * inv, 0.0)
    # ... and an x for which no u meets every joint's bound is out of reach:
    # lo_j(x) <= hi_k(x) for every pair, x <= (e_k - c_j) / (d_j - d_k) where d_j > d_k
    gap = d[:, :, None] - d[:, None, :]  # (grid, j, k)
    room = e[:, None, :] - c[:, :, None]
    pair = moving[:, :, None] & moving[:, None, :] & (gap > 1e-12)
    x_max = np.minimum(x_max, np.min(np.where(pair, room / np.where(pair, gap, 1.0), np.inf),
                                     axis=(1, 2)))
    x = np.minimum(x_max, 1e12)
    x[-1] = 0.0
    for i in range(intervals - 1, -1, -1):  # backward: can still stop at the end
        # x_i + 2 ds (c_j + d_j x_i) <= x_{i+1} for every moving joint j
        rhs = x[i + 1] - 2.0 * ds * c[i]
        slope = 1.0 + 2.0 * ds * d[i]
        bound = np.where(moving[i] & (slope > 0.0), rhs / np.where(slope > 0.0, slope, 1.0),
                         np.inf)
        x[i] = max(0.0, min(x[i], float(np.min(bound))))
    x[0] = 0.0
    for i in range(intervals):  # forward: as fast as the limits let it, below the backward x
        hi = float(np.min(np.where(moving[i], e[i] + d[i] * x[i], np.inf)))
        x[i + 1] = max(0.0, min(x[i + 1], x[i] + 2.0 * ds * hi))
    return _const_accel(s, np.sqrt(x))


def _slow_down(s_t: np.ndarray, sd: np.ndarray, ratio: np.ndarray, dt: float,
               width: int) -> tuple[np.ndarray, np.ndarray]:
    """s(t) and its speed, slowed where a limit is exceeded: each 1 ms step
    takes lambda times as long, lambda the sample's excess (velocity scales
    as 1 / lambda, acceleration about 1 / lambda^2, jerk 1 / lambda^3),
    spread over twice the smoothing window (a running maximum, then a
    running mean) so that lambda itself varies slowly; then resampled at
    1 ms. The speed is resampled, not s: differencing interpolated
    positions three times for the jerk would amplify their error."""
    excess = np.maximum(ratio, 1.0) * 1.01
    padded = np.pad(excess, width, mode="edge")
    peak = np.lib.stride_tricks.sliding_window_view(padded, 2 * width + 1).max(axis=1)
    slow = np.convolve(np.pad(peak, width, mode="edge"), np.full(2 * width + 1,
                                                                   1.0 / (2 * width + 1)),
                       mode="valid")
    times = np.concatenate([[0.0], np.cumsum(0.5 * (slow[1:] + slow[:-1]) * dt)])
    grid = np.arange(0.0, times[-1] + dt / 2, dt)
    speed = np.interp(grid, times, sd / slow)
    speed[[0, -1]] = 0.0
    s_new = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * dt)])
    return s_new / s_new[-1], speed / s_new[-1]


def _limit_use(robot: Robot, cubic: NaturalCubic, s_t: np.ndarray, sd: np.ndarray,
               sdd: np.ndarray, sddd: np.ndarray) -> np.ndarray:
    """Per sample of s(t) and its first three derivatives: the largest use
    of a joint limit, as the time scaling that would meet it (velocity v,
    acceleration sqrt(a), jerk cbrt(j) of their limits)."""
    q1, q2, q3 = (np.asarray(cubic(np.clip(s_t, 0.0, 1.0), k)) for k in (1, 2, 3))
    qd = q1 * sd[:, None]
    qdd = q2 * (sd * sd)[:, None] + q1 * sdd[:, None]
    qddd = q3 * (sd**3)[:, None] + 3.0 * q2 * (sd * sdd)[:, None] + q1 * sddd[:, None]
    return np.maximum.reduce([
        np.max(np.abs(qd) / robot.velocity, axis=1),
        np.sqrt(np.max(np.abs(qdd) / robot.acceleration, axis=1)),
        np.cbrt(np.max(np.abs(qddd) / robot.jerk, axis=1)),
    ])


def _torque_constraint(robot: Robot, scale: float):  # type: ignore[no-untyped-def]
    import pinocchio as pin
    import toppra.constraint as constraint

    from scenes.dynamics import build_model

    model = build_model(robot)
    data = model.createData()

    def inverse_dynamics(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return np.asarray(pin.rnea(model, data, q, qd, qdd))

    limit = scale * robot.servo.stall_torque_nm * np.ones(robot.dof)
    return constraint.JointTorqueConstraint(
        inverse_dynamics, np.stack([-limit, limit], axis=1), np.zeros(robot.dof)
    )


def ruckig_move(robot: Robot, q_from: np.ndarray, q_to: np.ndarray, name: str) -> Piece:
    """Jerk-limited time-optimal joint move between two rest states (Ruckig).

    Raises:
        TimingFailed: Ruckig rejected the input.
    """
    move = _ruckig_rest_to_rest(q_from, q_to, robot.velocity, robot.acceleration, robot.jerk,
                                name)

    def evaluate(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        per_dof = [_profile_at(move, t, d)[:3] for d in range(robot.dof)]
        return tuple(np.stack([x[i] for x in per_dof], axis=1) for i in range(3))  # type: ignore[return-value]

    return Piece(name, float(move.duration), evaluate)


def hold(
    robot: Robot, q: np.ndarray, duration_s: float, name: str, gripper: str | None = None,
    width_m: float | None = None,
) -> Piece:
    """Stand still at ``q`` for ``duration_s`` (e.g. while the gripper acts;
    ``width_m``: the object a close grips)."""
    q = np.asarray(q, dtype=float)

    def evaluate(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(np.atleast_1d(t))
        return np.tile(q, (n, 1)), np.zeros((n, robot.dof)), np.zeros((n, robot.dof))

    return Piece(name, float(duration_s), evaluate, gripper, width_m)


def assemble(
    robot: Robot, pieces: list[Piece], rate_hz: float = 100.0
) -> Trajectory:
    """Sample consecutive pieces at ``rate_hz`` into one trajectory.

    Each piece's end is sampled exactly, so rest states at the junctions are
    kept; the time grid is uniform within a piece.
    """
    times, qs, qds, qdds, events, segments = [], [], [], [], [], []
    t0 = 0.0
    for index, piece in enumerate(pieces):
        count = max(1, int(np.ceil(piece.duration_s * rate_hz - 1e-9)))
        local = np.linspace(0.0, piece.duration_s, count + 1)
        if index > 0:
            local = local[1:]  # the previous piece ended at this instant
        q, qd, qdd = piece.evaluate(local)
        if piece.gripper is not None:
            events.append(GripperEvent(t0, piece.gripper, piece.gripper_width_m))
        starts = [*piece.parts, ("", piece.duration_s)] if piece.parts else [
            (piece.name, 0.0), ("", piece.duration_s)]
        segments.extend(Segment(name, t0 + start, t0 + end)
                        for (name, start), (_, end) in itertools.pairwise(starts))
        times.append(t0 + local)
        qs.append(q)
        qds.append(qd)
        qdds.append(qdd)
        t0 += piece.duration_s
    t = np.concatenate(times)
    keep = np.concatenate([[True], np.diff(t) > 1e-9])
    if np.count_nonzero(keep) < 2:  # no motion at all: stand still for one period
        t, keep = np.array([0.0, 1.0 / rate_hz]), np.array([True, True])
        qs, qds, qdds = ([np.tile(x[0][:1], (2, 1))] for x in (qs, qds, qdds))
        segments = [Segment(segments[-1].name, 0.0, 1.0 / rate_hz)] if segments else []
    return Trajectory(
        joint_names=tuple(robot.joint_names),
        t=t[keep],
        q=np.concatenate(qs)[keep],
        qd=np.concatenate(qds)[keep],
        qdd=np.concatenate(qdds)[keep],
        gripper=tuple(events),
        segments=tuple(segments),
    )


@dataclass(frozen=True)
class LimitReport:
    """Largest use of each limit, as a fraction of it (<= 1 holds)."""

    position: float
    velocity: float
    acceleration: float
    jerk: float

    @property
    def ok(self) -> bool:
        return max(self.position, self.velocity, self.acceleration) <= 1.0


def check_limits(robot: Robot, pieces: list[Piece], rate_hz: float = 1000.0) -> LimitReport:
    """Resample every piece at ``rate_hz`` and measure its limits.

    Position use is measured within the joint window (1 = at a limit, > 1
    beyond it); the jerk by finite differences of the acceleration.
    """
    position = velocity = acceleration = jerk = 0.0
    centre = 0.5 * (robot.lower + robot.upper)
    half = 0.5 * (robot.upper - robot.lower)
    for piece in pieces:
        count = max(2, int(np.ceil(piece.duration_s * rate_hz)) + 1)
        t = np.linspace(0.0, piece.duration_s, count)
        q, qd, qdd = piece.evaluate(t)
        position = max(position, float(np.max(np.abs(q - centre) / half)))
        velocity = max(velocity, float(np.max(np.abs(qd) / robot.velocity)))
        acceleration = max(acceleration, float(np.max(np.abs(qdd) / robot.acceleration)))
        if count > 2 and piece.duration_s > 0:
            dt = piece.duration_s / (count - 1)
            jerk = max(jerk, float(np.max(np.abs(np.diff(qdd, axis=0)) / dt / robot.jerk)))
    return LimitReport(position, velocity, acceleration, jerk)
