"""Joint-space motion for our planners: quintic segments between arm states, and the limits they must keep.

A segment joins the arm state (q0, q̇0, q̈0) to (q1, q̇1, q̈1) after T seconds with the one quintic per joint
that matches all six, so a swing re-planned mid-motion continues from the arm's position, velocity and
acceleration without a jump. A swing is a chain of segments (into each cut state, then a follow-through to
rest), made a Drake ``PiecewisePolynomial``. Joint angles in rad, times in s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import daqp
import numpy as np
from pydrake.polynomial import Polynomial
from pydrake.solvers import ClarabelSolver, MathematicalProgram
from pydrake.trajectories import PiecewisePolynomial

from fruitninja.planning.ninja import NinjaModel

ACCELERATION_LIMITS = np.array([16.0, 16.0, 20.0, 22.0, 26.0, 32.0, 32.0])
"""Joint accelerations our swings may use (rad/s²); torques are then checked against the iiwa 7 limits (and
the quickest segments are the quickest that keep them). Half as much again sliced a few more fruit in waves
with the oracle (seeds 0–9, ik: wave-3 20 → 21 of 30, wave-5 25 → 28 of 50) but fewer single fruit from the
camera (100 trials: ik 93%, kto 96%): quicker swings let the commitment wait closer to the last moment, and a
prediction that then moves leaves too little time."""


POSITION_MARGIN_RAD = 0.03
"""Swings keep this far inside the joint position limits (rad)."""

TORQUE_SHARE = 0.85
"""Planned torques (inverse dynamics of the planned motion) stay within this share of the iiwa 7 limits,
leaving the controller room to correct tracking errors."""

SAMPLES_PER_SEGMENT = 24
"""Points per segment at which the kinematic limits are checked (plus both ends)."""

TORQUE_SAMPLES_PER_SECOND = 60.0
"""Density (per s of motion, at least 8 per segment) of the inverse-dynamics torque check."""

QUICK_TORQUE_INTERVALS = 8
"""Choosing the quickest segment whose torques fit, each duration is checked at this many intervals (the
dense check at ``TORQUE_SAMPLES_PER_SECOND`` is for the swing a plan runs)."""

DURATION_GRID_S = np.concatenate([np.arange(0.08, 0.6, 0.02), np.arange(0.6, 1.6, 0.05), np.arange(1.6, 3.01, 0.2)])
"""Durations (s) tried, shortest first, where a segment's duration is free (approach from rest, stopping)."""

REST_SPEED_RADPS = 0.02
"""Below this joint speed (rad/s, every joint) and with no acceleration to speak of, the arm is at rest."""


@dataclass(frozen=True)
class ArmState:
    """Joint positions (rad), velocities (rad/s) and accelerations (rad/s²) at one instant."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray

    @staticmethod
    def at_rest(q: np.ndarray) -> ArmState:
        """The arm still at ``q``."""
        q = np.asarray(q, dtype=float)
        return ArmState(q, np.zeros_like(q), np.zeros_like(q))

    @property
    def resting(self) -> bool:
        """True when no joint moves faster than ``REST_SPEED_RADPS`` nor accelerates noticeably."""
        return bool(np.all(np.abs(self.v) < REST_SPEED_RADPS) and np.all(np.abs(self.a) < 1.0))


@dataclass(frozen=True)
class Segment:
    """A quintic from ``start`` to ``end`` over ``duration`` s; ``coefficients`` (6, joints), lowest first."""

    start: ArmState
    end: ArmState
    duration: float
    coefficients: np.ndarray

    @staticmethod
    def between(start: ArmState, end: ArmState, duration: float) -> Segment:
        """The quintic joining ``start`` to ``end`` in ``duration`` s."""
        return Segment(start, end, float(duration), quintic_coefficients(start, end, duration))

    @staticmethod
    def hold(q: np.ndarray, duration: float) -> Segment:
        """The arm held still at ``q`` for ``duration`` s."""
        rest = ArmState.at_rest(q)
        coefficients = np.zeros((6, len(rest.q)))
        coefficients[0] = rest.q
        return Segment(rest, rest, float(duration), coefficients)

    def sample(self, count: int = SAMPLES_PER_SEGMENT) -> tuple[np.ndarray, ...]:
        """Local times (s) and q, q̇, q̈ at ``count`` + 1 evenly spaced points, each (count + 1, joints)."""
        times = np.linspace(0.0, self.duration, count + 1)
        return (times, *evaluate_quintic(self.coefficients, times))


def quintic_coefficients(start: ArmState, end: ArmState, duration) -> np.ndarray:
    """Coefficients c0…c5 (rows; columns are joints) of q(t) = Σ c_k t^k meeting both states at t = 0 and T.

    ``duration`` may be an array of m durations (with ``end``'s fields (m, joints) or broadcastable); the
    result is then (m, 6, joints).
    """
    T = np.asarray(duration, dtype=float)
    if T.ndim:
        T = T[:, None]
    q0, v0, a0 = start.q, start.v, start.a
    q1, v1, a1 = end.q, end.v, end.a
    delta = q1 - q0
    c3 = (20 * delta - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3)
    c4 = (-30 * delta + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (2 * T**4)
    c5 = (12 * delta - 6 * (v1 + v0) * T - (a0 - a1) * T**2) / (2 * T**5)
    return np.stack(np.broadcast_arrays(q0, v0, 0.5 * a0, c3, c4, c5), axis=-2)


def evaluate_quintic(coefficients: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, q̇, q̈ (each (len(times), joints)) of the quintic with ``coefficients`` (6, joints) at ``times`` (s).

    For a batch, ``coefficients`` (m, 6, joints) and ``times`` (m, samples) give (m, samples, joints).
    """
    t = np.asarray(times, dtype=float)[..., None]
    powers = t ** np.arange(6)
    c = np.asarray(coefficients)
    dc = c[..., 1:, :] * np.arange(1, 6)[:, None]
    ddc = dc[..., 1:, :] * np.arange(1, 5)[:, None]
    return powers @ c, powers[..., :5] @ dc, powers[..., :4] @ ddc


def natural_start_acceleration(q0: np.ndarray, v0: np.ndarray, q1: np.ndarray, v1: np.ndarray,
                               duration) -> np.ndarray:
    """Acceleration (rad/s²) at the start of the cubic Hermite from (q0, q̇0) to (q1, q̇1) over ``duration``."""
    T = np.asarray(duration, dtype=float)
    return (6.0 * (q1 - q0) - 2.0 * T * (2.0 * v0 + v1)) / T**2


def natural_end_acceleration(q0: np.ndarray, v0: np.ndarray, q1: np.ndarray, v1: np.ndarray,
                             duration: float) -> np.ndarray:
    """Acceleration (rad/s²) at the end of the cubic Hermite from (q0, q̇0) to (q1, q̇1) over ``duration``.

    Arriving at a cut with the acceleration the cubic would have keeps the swing as short as a cubic's.
    """
    T = np.asarray(duration, dtype=float)
    return (6.0 * (q0 - q1) + 2.0 * T * v0 + 4.0 * T * v1) / T**2


@dataclass(frozen=True)
class MotionLimits:
    """The limits our swings keep: positions (with a margin), speeds, accelerations, torques.

    With ``ninja`` (the planning model), the quickest segment between two states (``shortest_segment``)
    also keeps the torque limits: of the durations that keep the kinematic limits, the first whose planned
    torques fit. (Stops are checked with the swing they end.)"""

    q_lower: np.ndarray
    q_upper: np.ndarray
    v_limit: np.ndarray
    a_limit: np.ndarray
    tau_limit: np.ndarray
    ninja: NinjaModel | None = field(default=None, compare=False, repr=False)

    @staticmethod
    def for_arm(ninja: NinjaModel, velocity_limit_fraction: float) -> MotionLimits:
        """The iiwa 7's limits, its speeds scaled by ``velocity_limit_fraction``."""
        return MotionLimits(q_lower=ninja.q_lower + POSITION_MARGIN_RAD, q_upper=ninja.q_upper - POSITION_MARGIN_RAD,
                            v_limit=velocity_limit_fraction * ninja.v_max, a_limit=ACCELERATION_LIMITS.copy(),
                            tau_limit=TORQUE_SHARE * ninja.tau_max, ninja=ninja)

    def kinematics_ok(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Whether samples keep the position, speed and acceleration limits; reduced over the last two axes
        (samples, joints), so batches of candidate motions give one answer each."""
        tolerance = 1e-9
        return (np.all((q >= self.q_lower - tolerance) & (q <= self.q_upper + tolerance), axis=(-2, -1))
                & np.all(np.abs(v) <= self.v_limit + tolerance, axis=(-2, -1))
                & np.all(np.abs(a) <= self.a_limit + tolerance, axis=(-2, -1)))

    def segment_ok(self, segment: Segment) -> bool:
        """True when ``segment`` keeps the kinematic limits at its sample points."""
        _, q, v, a = segment.sample()
        return bool(self.kinematics_ok(q, v, a))

    def excess(self, segment: Segment) -> float:
        """The largest share of its speed or acceleration limit any joint reaches at ``segment``'s sample points
        (above 1: over the limit); inf when a sample leaves the position limits."""
        _, q, v, a = segment.sample()
        if np.any((q < self.q_lower - 1e-9) | (q > self.q_upper + 1e-9)):
            return float("inf")
        return float(max(np.max(np.abs(v) / self.v_limit), np.max(np.abs(a) / self.a_limit)))

    def torques_ok(self, ninja: NinjaModel, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> bool:
        """True when inverse dynamics of every sample (gravity included) stays within ``tau_limit``."""
        return all(np.all(np.abs(ninja.inverse_dynamics(qi, vi, ai)) <= self.tau_limit)
                   for qi, vi, ai in zip(q, v, a, strict=True))

    def segment_torques_ok(self, ninja: NinjaModel, segment: Segment, intervals: int | None = None) -> bool:
        """True when ``segment``'s planned torques stay within ``tau_limit``, sampled at ``intervals`` + 1
        points (default ``TORQUE_SAMPLES_PER_SECOND`` a second, at least 8 intervals). A hold needs no check."""
        if not np.any(segment.coefficients[1:]):
            return True
        if intervals is None:
            intervals = max(8, int(np.ceil(segment.duration * TORQUE_SAMPLES_PER_SECOND)))
        _, q, v, a = segment.sample(intervals)
        return self.torques_ok(ninja, q, v, a)

    def first_fitting(self, ok: np.ndarray, make) -> Segment | None:
        """The first ``make(i)`` among the indices where ``ok`` holds whose torques fit at
        ``QUICK_TORQUE_INTERVALS`` + 1 points (only the first is taken when there is no planning model to
        check with); None when none does. The swing a plan runs is checked densely after the search."""
        for i in np.flatnonzero(ok):
            segment = make(int(i))
            if self.ninja is None or self.segment_torques_ok(self.ninja, segment, QUICK_TORQUE_INTERVALS):
                return segment
        return None


def shortest_segment(start: ArmState, end_q: np.ndarray, end_v: np.ndarray, limits: MotionLimits,
                     end_acceleration: np.ndarray | None = None, start_acceleration: str = "given",
                     earliest_duration_s: float = 0.0) -> Segment | None:
    """The quickest segment from ``start`` to (``end_q``, ``end_v``) within the kinematic limits, or None.

    Every duration of ``DURATION_GRID_S`` (at least ``earliest_duration_s``) is tried at once. The arrival
    acceleration is ``end_acceleration`` (rad/s²) or, when None, the cubic's natural one for each duration.
    ``start_acceleration`` "given" starts with ``start.a``; "natural" with the cubic's natural one (a swing
    from rest may start with a step in acceleration, as a cubic does: the motors give it at once).
    """
    durations = DURATION_GRID_S[DURATION_GRID_S >= earliest_duration_s]
    if len(durations) == 0:
        return None
    T = durations[:, None]
    end_q, end_v = np.asarray(end_q, dtype=float), np.asarray(end_v, dtype=float)
    arrival = (natural_end_acceleration(start.q, start.v, end_q, end_v, T) if end_acceleration is None
               else np.broadcast_to(end_acceleration, (len(durations), len(start.q))))
    departure = (natural_start_acceleration(start.q, start.v, end_q, end_v, T) if start_acceleration == "natural"
                 else np.broadcast_to(start.a, (len(durations), len(start.q))))
    coefficients = quintic_coefficients(ArmState(start.q, start.v, departure), ArmState(end_q, end_v, arrival),
                                        durations)
    times = np.linspace(0.0, 1.0, SAMPLES_PER_SEGMENT + 1)[None, :] * T
    ok = limits.kinematics_ok(*evaluate_quintic(coefficients, times))
    return limits.first_fitting(ok, lambda i: Segment(ArmState(start.q, start.v, departure[i].copy()),
                                                      ArmState(end_q, end_v, arrival[i].copy()),
                                                      float(durations[i]), coefficients[i]))


def cubic_segment(q0: np.ndarray, v0: np.ndarray, q1: np.ndarray, v1: np.ndarray, duration: float) -> Segment:
    """The cubic Hermite from (q0, q̇0) to (q1, q̇1) over ``duration`` s (its accelerations are its own)."""
    T = float(duration)
    start = ArmState(q0, v0, natural_start_acceleration(q0, v0, q1, v1, T))
    end = ArmState(q1, v1, natural_end_acceleration(q0, v0, q1, v1, T))
    return Segment.between(start, end, T)


def stop_segment(start: ArmState, limits: MotionLimits, keep_acceleration: bool = True) -> Segment | None:
    """The quickest stop from ``start`` within the limits (None when already resting or none fits).

    With ``keep_acceleration`` the stop continues from ``start.a`` (a motion under way); otherwise it is a
    uniform deceleration (the cubic Hermite to rest ½·q̇·T ahead), as after a cut.
    """
    if start.resting:
        return None
    gentle = float(np.max(np.abs(start.v) / limits.a_limit))
    durations = DURATION_GRID_S[DURATION_GRID_S >= max(0.5 * gentle, 0.05)]
    T = durations[:, None]
    if keep_acceleration:
        end_q = start.q + 0.5 * start.v * T + start.a * T**2 / 12.0
        begin = ArmState(start.q, start.v, np.broadcast_to(start.a, end_q.shape))
        arrive = np.zeros_like(end_q)
    else:
        end_q = start.q + 0.5 * start.v * T
        begin = ArmState(start.q, start.v, np.broadcast_to(-start.v / T, end_q.shape))
        arrive = -start.v / T
    coefficients = quintic_coefficients(begin, ArmState(end_q, np.zeros_like(end_q), arrive), durations)
    times = np.linspace(0.0, 1.0, SAMPLES_PER_SEGMENT + 1)[None, :] * T
    ok = limits.kinematics_ok(*evaluate_quintic(coefficients, times))
    if not np.any(ok):
        return None
    i = int(np.argmax(ok))
    return Segment(ArmState(start.q, start.v, begin.a[i].copy()),
                   ArmState(end_q[i].copy(), np.zeros_like(start.q), arrive[i].copy()), float(durations[i]),
                   coefficients[i])


def longest_stop_s(v_cap: np.ndarray, limits: MotionLimits) -> float:
    """The longest uniform-deceleration stop (s) ``stop_segment`` takes from joint speeds within ±``v_cap``
    (rad/s): the first duration it tries that lets every joint decelerate within its acceleration limit."""
    needed = max(float(np.max(np.abs(v_cap) / limits.a_limit)), 0.05)
    longer = DURATION_GRID_S[DURATION_GRID_S >= needed - 1e-9]
    return float(longer[0]) if len(longer) else needed


def swing_from_rest(rest_q: np.ndarray, end_q: np.ndarray, end_v: np.ndarray,
                    limits: MotionLimits) -> tuple[Segment, ...] | None:
    """The quickest swing from rest at ``rest_q`` into (``end_q``, ``end_v``): one cubic, or a backswing.

    The backswing moves rest to rest to the pose from which a uniform acceleration (as hard as the limits
    allow) reaches ``end_v`` exactly at ``end_q``, then accelerates: quicker when ``end_v`` is large.
    """
    rest = ArmState.at_rest(rest_q)
    direct = shortest_segment(rest, end_q, end_v, limits, start_acceleration="natural")
    accelerate = max(0.05, float(np.max(np.abs(end_v) / limits.a_limit)))
    backswing_q = end_q - 0.5 * accelerate * end_v
    backswing = None
    if np.all((backswing_q >= limits.q_lower) & (backswing_q <= limits.q_upper)):
        reposition = shortest_segment(rest, backswing_q, np.zeros_like(rest_q), limits, start_acceleration="natural")
        if reposition is not None:
            backswing = (reposition, cubic_segment(backswing_q, np.zeros_like(rest_q), end_q, end_v, accelerate))
    options = [o for o in ((direct,) if direct is not None else None, backswing) if o is not None]
    if not options:
        return None
    return min(options, key=lambda segments: sum(s.duration for s in segments))


CRUISE_ACCELERATION_SHARES = (1.0, 0.75, 0.5)
"""A cruise (``cruise_segments``) accelerates at these shares of the acceleration limits, the first whose
torques fit."""


def cruise_segments(q0: np.ndarray, q1: np.ndarray, limits: MotionLimits) -> tuple[Segment, ...] | None:
    """The arm from rest at ``q0`` to rest at ``q1`` along the straight line in joint space, as a trapezoid
    in time: a uniform acceleration, a cruise at the speed limit of the joint that limits it, a uniform
    deceleration (two or three segments; None when no acceleration share fits the torques).

    A long move takes a quarter less than the quickest cubic (whose speed peaks at 1.5 times its mean, at
    one instant): turning the wrist over, which is most of a swing from rest into a falling fruit, is such
    a move. The accelerations step at the ends and where the cruise begins and ends, as a cubic's do at its
    ends (the motors give a step in torque at once). Torques are checked at ``QUICK_TORQUE_INTERVALS`` + 1
    points of each accelerating segment.
    """
    q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    delta = q1 - q0
    moving = np.abs(delta) > 1e-9
    if not np.any(moving):
        return None
    # Progress s from 0 to 1 along q0 + s·delta: its speed and acceleration are bounded by every joint's.
    top_speed = float(np.min(limits.v_limit[moving] / np.abs(delta[moving])))
    for share in CRUISE_ACCELERATION_SHARES:
        top_acceleration = float(np.min(share * limits.a_limit[moving] / np.abs(delta[moving])))
        speed = min(top_speed, np.sqrt(top_acceleration))
        ramp_s = speed / top_acceleration
        ramp_share = 0.5 * speed * ramp_s
        cruise_s = (1.0 - 2.0 * ramp_share) / speed
        v, a = speed * delta, top_acceleration * delta
        q_a, q_b = q0 + ramp_share * delta, q1 - ramp_share * delta
        segments = [Segment.between(ArmState(q0, np.zeros_like(q0), a), ArmState(q_a, v, a), ramp_s)]
        if cruise_s > 1e-6:
            segments.append(Segment.between(ArmState(q_a, v, np.zeros_like(q0)), ArmState(q_b, v, np.zeros_like(q0)),
                                            cruise_s))
        segments.append(Segment.between(ArmState(q_b, v, -a), ArmState(q1, np.zeros_like(q0), -a), ramp_s))
        if not all(limits.segment_ok(segment) for segment in segments):
            return None
        if limits.ninja is None or all(limits.segment_torques_ok(limits.ninja, segment, QUICK_TORQUE_INTERVALS)
                                       for segment in (segments[0], segments[-1])):
            return tuple(segments)
    return None


def ready_pose(end_q: np.ndarray, end_v: np.ndarray, limits: MotionLimits) -> tuple[np.ndarray, Segment] | None:
    """Where the quickest swing into (``end_q``, ``end_v``) starts from rest, and that swing: the pose from
    which a uniform acceleration, as hard as the limits allow, reaches ``end_v`` exactly at ``end_q`` (the
    backswing pose of ``swing_from_rest``), and the cubic that does it. None when the pose is outside the
    position limits or the swing leaves the limits."""
    end_q, end_v = np.asarray(end_q, dtype=float), np.asarray(end_v, dtype=float)
    accelerate = max(0.05, float(np.max(np.abs(end_v) / limits.a_limit)))
    pose = end_q - 0.5 * accelerate * end_v
    if not np.all((pose >= limits.q_lower) & (pose <= limits.q_upper)):
        return None
    swing = cubic_segment(pose, np.zeros_like(pose), end_q, end_v, accelerate)
    return (pose, swing) if limits.segment_ok(swing) else None


def move_to_rest(q0: np.ndarray, q1: np.ndarray, limits: MotionLimits) -> tuple[Segment, ...] | None:
    """The quicker of the cubic (as a backswing repositions, ``swing_from_rest``) and the cruise
    (``cruise_segments``) from rest at ``q0`` to rest at ``q1``; None when neither keeps the limits."""
    cubic = shortest_segment(ArmState.at_rest(q0), q1, np.zeros_like(q0), limits, start_acceleration="natural")
    cruise = cruise_segments(q0, q1, limits)
    options = [o for o in ((cubic,) if cubic is not None else None, cruise) if o is not None]
    return min(options, key=lambda segments: sum(s.duration for s in segments)) if options else None


MIN_SEGMENT_S = 1e-9
"""Segments shorter than this (s) are left out of a chained trajectory."""


def rest_to_rest_segment(q0: np.ndarray, q1: np.ndarray, limits: MotionLimits) -> Segment | None:
    """The quickest quintic from rest at ``q0`` to rest at ``q1`` within the limits (None when none fits)."""
    return shortest_segment(ArmState.at_rest(q0), np.asarray(q1, dtype=float), np.zeros_like(q0), limits,
                            end_acceleration=np.zeros_like(q0))


def chain_trajectory(segments: list[Segment]) -> PiecewisePolynomial:
    """The segments one after another as a ``PiecewisePolynomial`` (local time 0 at the first's start).

    Segments too short for a Drake trajectory's break (a hold of no time) are left out.
    """
    kept = [s for s in segments if s.duration > MIN_SEGMENT_S]
    segments = kept or segments[:1]
    breaks = np.concatenate([[0.0], np.cumsum([s.duration for s in segments])])
    pieces = []
    for segment in segments:
        matrix = np.empty((segment.coefficients.shape[1], 1), dtype=object)
        for joint in range(segment.coefficients.shape[1]):
            matrix[joint, 0] = Polynomial(segment.coefficients[:, joint].copy())
        pieces.append(matrix)
    return PiecewisePolynomial(pieces, list(breaks))


def sample_trajectory(trajectory, duration_s: float, per_second: float = TORQUE_SAMPLES_PER_SECOND,
                      least: int = 8) -> tuple[np.ndarray, ...]:
    """Times (s) and q, q̇, q̈ (each (samples, joints)) of a Drake trajectory over [0, ``duration_s``]."""
    times = np.linspace(0.0, duration_s, max(least, int(np.ceil(per_second * duration_s)) + 1))
    velocity = trajectory.MakeDerivative(1)
    return (times, trajectory.vector_values(times).T, velocity.vector_values(times).T,
            velocity.MakeDerivative(1).vector_values(times).T)


def evaluate_swing(swing, hold_q: np.ndarray, t: float) -> tuple[np.ndarray, ...]:
    """Desired joint position (rad), velocity (rad/s) and acceleration (rad/s²) at sim time ``t`` of
    ``swing`` (a ``SwingPlan``, or None: the arm held at ``hold_q``).

    Before the swing's start the arm holds its first value, after its end its last, at rest; from the start
    on the trajectory's own derivatives (a re-target starts moving).
    """
    if swing is None or swing.trajectory is None:
        return hold_q, np.zeros_like(hold_q), np.zeros_like(hold_q)
    local = t - swing.start_time_s
    duration = swing.end_time_s - swing.start_time_s
    trajectory = swing.trajectory
    if local < 0.0 or local >= duration:
        q = trajectory.value(0.0 if local < 0.0 else duration)[:, 0]
        return q, np.zeros_like(q), np.zeros_like(q)
    return (trajectory.value(local)[:, 0], trajectory.EvalDerivative(local, 1)[:, 0],
            trajectory.EvalDerivative(local, 2)[:, 0])


class QpUnansweredError(RuntimeError):
    """DAQP gave neither a solution nor proof that there is none (an iteration limit, cycling): the caller
    solves the same QP another way."""


DAQP_OPTIMAL, DAQP_INFEASIBLE, DAQP_EQUALITY = 1, -1, 5
"""DAQP's exit flags for a solution and for a proof that there is none, and its flag for an equality row."""


def small_qp(hessian: np.ndarray, linear: np.ndarray, matrix: np.ndarray, lower: np.ndarray, upper: np.ndarray,
             equal: np.ndarray | None = None, simple_lower: np.ndarray | None = None,
             simple_upper: np.ndarray | None = None) -> np.ndarray | None:
    """argmin ½·xᵀ·hessian·x + linearᵀx subject to lower ≤ matrix·x ≤ upper (rows where ``equal`` holds:
    equalities) and simple_lower ≤ x ≤ simple_upper (when given), by DAQP, a dual active-set method for small
    dense strictly convex QPs (tens of variables: tens of µs, where building a Drake program alone takes
    longer). None when no x keeps the constraints; ``QpUnansweredError`` when DAQP cannot tell."""
    rows = np.zeros(len(matrix), dtype=np.int32) if equal is None else np.where(equal, DAQP_EQUALITY, 0)
    if simple_lower is not None:
        upper = np.concatenate([simple_upper, upper])
        lower = np.concatenate([simple_lower, lower])
        rows = np.concatenate([np.zeros(len(simple_lower), dtype=np.int32), rows])
    x, _, flag, _ = daqp.solve(np.ascontiguousarray(hessian, dtype=float), np.ascontiguousarray(linear, dtype=float),
                               np.ascontiguousarray(matrix, dtype=float), np.ascontiguousarray(upper, dtype=float),
                               np.ascontiguousarray(lower, dtype=float), rows.astype(np.int32))
    if flag == DAQP_INFEASIBLE:
        return None
    if flag != DAQP_OPTIMAL:
        raise QpUnansweredError(f"DAQP exit flag {flag}")
    return np.asarray(x, dtype=float)


FIT_SAMPLES_PER_SEGMENT = 8
"""Points per segment (plus both ends) where ``fit_chain`` bounds the speeds and accelerations; the result is
checked at ``SAMPLES_PER_SEGMENT`` after, so its bounds keep ``FIT_BOUND_SHARE`` of the limits."""

FIT_BOUND_SHARE = 0.99

FIT_WEIGHTS = (0.02, 0.2, 4.0)
"""How far (rad, rad/s, rad/s²) a knot of ``fit_chain`` may move from its reference at unit cost."""


def _hermite_basis(duration: float, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Matrices (count + 1, 6) giving q, q̇, q̈ at ``count`` + 1 evenly spaced points of the quintic over
    ``duration`` s from its six boundary values (q0, q̇0, q̈0, q1, q̇1, q̈1)."""
    unit = np.eye(6)
    coefficients = quintic_coefficients(ArmState(unit[0], unit[1], unit[2]), ArmState(unit[3], unit[4], unit[5]),
                                        duration)
    return evaluate_quintic(coefficients, np.linspace(0.0, duration, count + 1))


def fit_chain(states: list[ArmState], durations: np.ndarray, limits: MotionLimits,
              first_limits: MotionLimits | None = None) -> tuple[Segment, ...] | None:
    """Segments through knots near ``states`` (the first knot's state and the last's q and q̇ exactly) that
    keep ``limits`` (the first segment ``first_limits``, default the same): the interior knots and the last
    knot's acceleration move as little as they must (in ``FIT_WEIGHTS`` units). None when no such knots
    exist. ``durations`` (s) are the segments', one fewer than the states.

    A chain of quintics through fixed states can overshoot a speed limit between its knots; this keeps the
    chain's shape (the knots it was asked for) where it can, and bends it just enough where it cannot. The
    joints are independent: each joint that leaves a limit gets one small convex QP, the others keep their
    knots.
    """
    first_limits = first_limits or limits
    pieces = len(durations)
    free = 3 * (pieces - 1) + 1
    # Knot k's (q, q̇, q̈) of one joint as an affine function of its free values z: the first knot and the last
    # knot's q, q̇ are fixed; the interior knots and the last q̈ are free.
    knot_map = np.zeros((pieces + 1, 3, free))
    for k in range(1, pieces):
        knot_map[k, :, 3 * (k - 1):3 * k] = np.eye(3)
    knot_map[pieces, 2, free - 1] = 1.0
    knots = np.array([[s.q, s.v, s.a] for s in states])  # (knots, 3, joints)
    fixed = np.zeros_like(knots)
    fixed[0], fixed[pieces, :2] = knots[0], knots[pieces, :2]
    reference = np.concatenate([knots[1:pieces].reshape(-1, knots.shape[2]), knots[pieces, 2:3]])  # (free, joints)
    rows, lows, highs = [], [], []
    for i, duration in enumerate(durations):
        bound = first_limits if i == 0 else limits
        bq, bv, ba = _hermite_basis(float(duration), FIT_SAMPLES_PER_SEGMENT)
        piece_map, piece_fixed = knot_map[i:i + 2].reshape(6, free), fixed[i:i + 2].reshape(6, -1)
        for basis, low, high, share in ((bq, bound.q_lower, bound.q_upper, 1.0),
                                        (bv, -bound.v_limit, bound.v_limit, FIT_BOUND_SHARE),
                                        (ba, -bound.a_limit, bound.a_limit, FIT_BOUND_SHARE)):
            rows.append(basis @ piece_map)
            offset = basis @ piece_fixed
            lows.append(share * low - offset)
            highs.append(share * high - offset)
    A, lower, upper = np.vstack(rows), np.vstack(lows), np.vstack(highs)  # (rows, free), (rows, joints)
    # Samples fixed by the ends (the start state, the last knot's q and q̇) are as given, limits or not.
    moves = np.any(A != 0.0, axis=1)
    A, lower, upper = A[moves], lower[moves], upper[moves]
    values = A @ reference
    weights = np.concatenate([np.tile(1.0 / np.asarray(FIT_WEIGHTS), pieces - 1), [1.0 / FIT_WEIGHTS[2]]])
    for joint in np.flatnonzero(np.any((values < lower - 1e-12) | (values > upper + 1e-12), axis=0)):
        # min Σ wᵢ²(zᵢ − refᵢ)² = ½·zᵀ(2W²)z − (2W²·ref)ᵀz + const.
        try:
            z = small_qp(np.diag(2.0 * weights**2), -2.0 * weights**2 * reference[:, joint], A,
                         lower[:, joint], upper[:, joint])
        except QpUnansweredError:
            prog = MathematicalProgram()
            variables = prog.NewContinuousVariables(free, "knots")
            prog.AddQuadraticErrorCost(np.diag(weights**2), reference[:, joint], variables)
            prog.AddLinearConstraint(A, lower[:, joint], upper[:, joint], variables)
            result = ClarabelSolver().Solve(prog)
            z = result.GetSolution(variables) if result.is_success() else None
        if z is None:
            return None
        reference[:, joint] = z
    fitted = [states[0]]
    for k in range(1, pieces):
        fitted.append(ArmState(*reference[3 * (k - 1):3 * k]))
    fitted.append(ArmState(states[-1].q, states[-1].v, reference[free - 1]))
    segments = tuple(Segment.between(a, b, d) for a, b, d in zip(fitted[:-1], fitted[1:], durations, strict=True))
    if not first_limits.segment_ok(segments[0]) or not all(limits.segment_ok(s) for s in segments[1:]):
        return None
    return segments
