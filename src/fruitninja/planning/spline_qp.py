"""The swing QP of ``kto``, solved one joint at a time.

``kto`` asks Drake's ``KinematicTrajectoryOptimization`` for a cubic B-spline r(s), s ∈ [0, 1], of fixed
duration T: its start pinned to the arm's state, path constraints at fixed normalised times, bounds on every
control point and on the control points of its first two derivatives, and the path-energy cost
Σ |c_{i+1} − c_i|². None of these couples two joints, so the program is seven independent QPs of at most
``MAX_CONTROL_POINTS`` variables each. Each is solved with DAQP, a dual active-set solver for small dense QPs:
about 0.4 ms for all seven, where building the whole program and solving it with Clarabel takes about 2 ms
(``bench solvers``' ``kto`` plans once or twice a trial). The start's position, velocity and acceleration fix
the first three control points, which leaves each joint's cost strictly convex, as DAQP needs.

``SplineQp.solve_with_kto`` builds and solves the very program ``kto`` describes; ``solve`` falls back to it
when DAQP gives no clear answer (neither a solution nor proof that there is none), and the tests check that
both give the same splines.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from pydrake.math import BsplineBasis
from pydrake.planning import KinematicTrajectoryOptimization
from pydrake.solvers import ClarabelSolver
from pydrake.trajectories import BsplineTrajectory
from scipy.interpolate import BSpline

from fruitninja.planning.motion import ArmState, MotionLimits, QpUnansweredError, small_qp

SPLINE_ORDER = 4
"""Cubic B-splines: continuous acceleration."""

FEASIBILITY_TOLERANCE = 1e-7
"""A constraint no joint's variables enter (it bears on the pinned start alone) may miss its bounds by this
much (in the constraint's own units) and still count as kept, as an interior-point solver would keep it."""

START_CONTROL_POINTS = 3
"""Control points fixed by the start's position, velocity and acceleration (a clamped cubic spline's first
three)."""


@dataclass(frozen=True)
class PathBound:
    """The spline's position (``order`` 0, rad), velocity (1, rad/s) or acceleration (2, rad/s²) at
    ``time_s`` (s from the spline's start) kept within [``lower``, ``upper``], per joint; equal bounds pin it."""

    time_s: float
    order: int
    lower: np.ndarray
    upper: np.ndarray

    @staticmethod
    def pin(time_s: float, order: int, value: np.ndarray) -> PathBound:
        """The spline's ``order``-th derivative at ``time_s`` equal to ``value``."""
        value = np.asarray(value, dtype=float)
        return PathBound(time_s, order, value, value)


@dataclass(frozen=True)
class SplineQp:
    """A swing spline of ``count`` control points and ``duration_s`` s from ``start`` (the arm's state at the
    spline's start), through ``bounds``, every control point within ``limits``' positions and its derivative
    control points within ``limits``' speeds and accelerations, of least path energy."""

    count: int
    duration_s: float
    start: ArmState
    bounds: tuple[PathBound, ...]
    limits: MotionLimits

    def solve(self) -> BsplineTrajectory | None:
        """The optimal spline (local time 0 … ``duration_s``), or None when no spline keeps every constraint.
        Per joint with DAQP; Drake's program (``solve_with_kto``) where DAQP gives no clear answer."""
        found, spline = self.solve_per_joint()
        if found is None:
            return self.solve_with_kto()
        return spline

    def solve_per_joint(self) -> tuple[bool | None, BsplineTrajectory | None]:
        """(True, spline) when solved, (False, None) when no spline keeps the constraints, (None, None) when
        DAQP gave no clear answer for some joint."""
        T = self.duration_s
        n = self.start.q.size
        basis = _basis(self.count)
        pinned = _start_map(self.count) @ np.array([self.start.q, T * self.start.v, T**2 * self.start.a])
        rows, lower, upper = self._rows(basis)
        equal = np.all(lower == upper, axis=1)
        free, fixed = rows[:, START_CONTROL_POINTS:], rows[:, :START_CONTROL_POINTS]
        entered = np.any(free != 0.0, axis=1)
        hessian, cross = _energy(self.count)
        matrix = free[entered]
        # Constraints no free variable enters bear on the pinned start alone: kept or not, whatever x is.
        shift = fixed @ pinned
        low, high = lower - shift, upper - shift
        if (np.any(pinned < self.limits.q_lower - FEASIBILITY_TOLERANCE)
                or np.any(pinned > self.limits.q_upper + FEASIBILITY_TOLERANCE)
                or np.any(low[~entered] > FEASIBILITY_TOLERANCE) or np.any(high[~entered] < -FEASIBILITY_TOLERANCE)):
            return False, None
        free_count = self.count - START_CONTROL_POINTS
        linear = cross @ pinned
        control_points = np.empty((self.count, n))
        control_points[:START_CONTROL_POINTS] = pinned
        low, high, equal = low[entered], high[entered], equal[entered]
        for joint in range(n):
            try:
                x = small_qp(hessian, linear[:, joint], matrix, low[:, joint], high[:, joint], equal,
                             np.full(free_count, self.limits.q_lower[joint]),
                             np.full(free_count, self.limits.q_upper[joint]))
            except QpUnansweredError:
                return None, None
            if x is None:
                return False, None
            control_points[START_CONTROL_POINTS:, joint] = x
        return True, BsplineTrajectory(BsplineBasis(SPLINE_ORDER, (basis[0].t * T).tolist()),
                                       [c.reshape(-1, 1) for c in control_points])

    def _rows(self, basis) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every linear constraint but the control points' own bounds: rows on the control points, and their
        lower and upper bounds per joint (normalised-time units: r, T·q̇, T²·q̈)."""
        T = self.duration_s
        rows, lower, upper = [], [], []
        for order in range(3):
            bounds = [b for b in self.bounds if b.order == order]
            if bounds:
                s = np.clip(np.array([b.time_s for b in bounds]) / T, 0.0, 1.0)
                rows.append(basis[order](s))
                lower.append(T**order * np.array([b.lower for b in bounds], dtype=float))
                upper.append(T**order * np.array([b.upper for b in bounds], dtype=float))
        for order, limit in ((1, T * self.limits.v_limit), (2, T**2 * self.limits.a_limit)):
            matrix = derivative_matrix(self.count, order)
            rows.append(matrix)
            lower.append(np.tile(-limit, (len(matrix), 1)))
            upper.append(np.tile(limit, (len(matrix), 1)))
        return np.vstack(rows), np.vstack(lower), np.vstack(upper)

    def solve_with_kto(self) -> BsplineTrajectory | None:
        """The same spline from Drake's ``KinematicTrajectoryOptimization``, solved whole with Clarabel."""
        n = self.start.q.size
        T = self.duration_s
        trajopt = KinematicTrajectoryOptimization(n, self.count, SPLINE_ORDER, T)
        prog = trajopt.get_mutable_prog()
        trajopt.AddDurationConstraint(T, T)
        trajopt.AddPositionBounds(self.limits.q_lower, self.limits.q_upper)
        trajopt.AddPathPositionConstraint(self.start.q, self.start.q, 0.0)
        trajopt.AddPathVelocityConstraint(T * self.start.v, T * self.start.v, 0.0)
        trajopt.AddPathAccelerationConstraint(T**2 * self.start.a, T**2 * self.start.a, 0.0)
        add = (trajopt.AddPathPositionConstraint, trajopt.AddPathVelocityConstraint,
               trajopt.AddPathAccelerationConstraint)
        for bound in self.bounds:
            scale = T**bound.order
            add[bound.order](scale * np.asarray(bound.lower, dtype=float), scale * np.asarray(bound.upper, dtype=float),
                             float(np.clip(bound.time_s / T, 0.0, 1.0)))
        # Speed and acceleration limits on the derivative control points (ṙ = T·q̇, r̈ = T²·q̈).
        flat = trajopt.control_points().reshape(-1)
        for order, limit in ((1, T * self.limits.v_limit), (2, T**2 * self.limits.a_limit)):
            D = derivative_matrix(self.count, order)
            bound = np.repeat(limit, D.shape[0])
            prog.AddLinearConstraint(np.kron(np.eye(n), D), -bound, bound, flat)
        trajopt.AddPathEnergyCost(1.0)
        result = ClarabelSolver().Solve(prog, None, None)
        if not result.is_success():
            return None
        return trajopt.ReconstructTrajectory(result)


@functools.cache
def _basis(count: int) -> tuple[BSpline, BSpline, BSpline]:
    """The clamped uniform cubic B-spline basis on [0, 1] with ``count`` functions (Drake's, as
    ``KinematicTrajectoryOptimization`` uses), as callables s ↦ the row of basis values of r, r', r''."""
    knots = np.array(KinematicTrajectoryOptimization(1, count, SPLINE_ORDER).basis().knots())
    spline = BSpline(knots, np.eye(count), SPLINE_ORDER - 1)
    return spline, spline.derivative(1), spline.derivative(2)


@functools.cache
def _start_map(count: int) -> np.ndarray:
    """M with (c0, c1, c2) = M @ (r(0), r'(0), r''(0)): the control points the start pins."""
    basis = _basis(count)
    return np.linalg.inv(np.array([basis[order](0.0)[:START_CONTROL_POINTS] for order in range(3)]))


@functools.cache
def _energy(count: int) -> tuple[np.ndarray, np.ndarray]:
    """The path-energy cost Σ|c_{i+1} − c_i|² of one joint as ½·xᵀHx + (C·p)ᵀx + const over the free control
    points x, with c = (p, x) and p the pinned first three: (H, C)."""
    differences = np.diff(np.eye(count), axis=0)
    free, fixed = differences[:, START_CONTROL_POINTS:], differences[:, :START_CONTROL_POINTS]
    return 2.0 * free.T @ free, 2.0 * free.T @ fixed


@functools.cache
def derivative_matrix(count: int, order: int) -> np.ndarray:
    """D with D @ c = the control points of the ``order``-th derivative (in s) of the uniform clamped cubic
    B-spline on [0, 1] with control points c (``count`` of them), as KinematicTrajectoryOptimization uses."""
    derivative = _basis(count)[0].derivative(order)
    return derivative.c[:len(derivative.t) - derivative.k - 1]
