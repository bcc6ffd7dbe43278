"""``kto``: the cut state from inverse kinematics, then a time-optimal B-spline swing through it.

Drake's ``KinematicTrajectoryOptimization`` finds the shortest swing that starts at rest, passes the cut
configuration with the cut joint velocity at a fixed normalised time, and ends at rest, within the
iiwa 7 position, velocity and acceleration limits. Pinning position and velocity at the cut keeps all
but the acceleration bounds linear, so SNOPT converges in a few iterations from the Hermite guess.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import BsplineBasis
from pydrake.planning import KinematicTrajectoryOptimization
from pydrake.solvers import Binding, LinearConstraint, LinearEqualityConstraint
from pydrake.trajectories import BsplineTrajectory, PiecewisePolynomial

from fruitninja.planning.intercept import CutState, InterceptPlanner, backswing_times, hermite_approach_time

CONTROL_POINTS = 10
SPLINE_ORDER = 4

CUT_AT_NORMALISED_TIME = 0.7
"""Where along the spline (0–1) the cut state is pinned; the rest leaves the uniform knots room to stop."""

VELOCITY_BOUND_FRACTION = 0.95
"""The spline's joint speeds stay within this fraction of the limits (the cut itself uses less)."""


class KtoInterceptPlanner(InterceptPlanner):
    """Kinematic trajectory optimisation of the swing through our cut state."""

    name = "kto"

    def build_swing(self, start_q: np.ndarray, cut: CutState) -> tuple[object, float, float] | None:
        direct = hermite_approach_time(start_q, cut.q, cut.qdot, self.v_limit, self.a_limit)
        reposition, accelerate, _ = backswing_times(start_q, cut.q, cut.qdot, self.v_limit, self.a_limit)
        approach_guess = min(direct if direct is not None else np.inf, reposition + accelerate)
        s_cut = CUT_AT_NORMALISED_TIME
        for acceleration_scale in (1.0, 0.7, 0.5):
            solved = self._optimise(start_q, cut, s_cut, approach_guess / s_cut, acceleration_scale)
            if solved is None:
                continue
            trajectory, duration = solved
            if self.within_limits(trajectory, duration):
                return trajectory, s_cut * duration, duration
        return None

    def _optimise(self, start_q: np.ndarray, cut: CutState, s_cut: float,
                  duration_guess: float, acceleration_scale: float) -> tuple[BsplineTrajectory, float] | None:
        ninja = self.ninja
        trajopt = KinematicTrajectoryOptimization(ninja.num_joints, CONTROL_POINTS, SPLINE_ORDER)
        prog = trajopt.get_mutable_prog()
        trajopt.AddDurationCost(1.0)
        trajopt.AddDurationConstraint(0.1, 3.0)
        trajopt.AddPositionBounds(ninja.q_lower + 0.02, ninja.q_upper - 0.02)
        trajopt.AddVelocityBounds(-VELOCITY_BOUND_FRACTION * ninja.v_max, VELOCITY_BOUND_FRACTION * ninja.v_max)
        trajopt.AddAccelerationBounds(-acceleration_scale * self.a_limit, acceleration_scale * self.a_limit)
        trajopt.AddPathPositionConstraint(start_q, start_q, 0.0)
        trajopt.AddPathVelocityConstraint(np.zeros(7), np.zeros(7), 0.0)
        trajopt.AddPathVelocityConstraint(np.zeros(7), np.zeros(7), 1.0)
        trajopt.AddPathPositionConstraint(cut.q, cut.q, s_cut)
        pinned = LinearEqualityConstraint(np.eye(7), cut.qdot)
        trajopt.AddVelocityConstraintAtNormalizedTime(Binding[LinearConstraint](pinned, trajopt.qdot()), s_cut)

        guess = _hermite_guess(trajopt, start_q, cut, s_cut, duration_guess / acceleration_scale)
        trajopt.SetInitialGuess(guess)
        result = self._snopt.Solve(prog, None, None)
        if not result.is_success():
            return None
        trajectory = trajopt.ReconstructTrajectory(result)
        return trajectory, float(trajectory.end_time())


def _hermite_guess(trajopt: KinematicTrajectoryOptimization, start_q: np.ndarray, cut: CutState, s_cut: float,
                   duration: float) -> BsplineTrajectory:
    """A B-spline close to a Hermite swing (cut at ``s_cut`` of ``duration``), for SNOPT's initial guess."""
    end_q = cut.q + 0.5 * (1.0 - s_cut) * duration * cut.qdot
    hermite = PiecewisePolynomial.CubicHermite(
        [0.0, s_cut * duration, duration], np.column_stack([start_q, cut.q, end_q]),
        np.column_stack([np.zeros(7), cut.qdot, np.zeros(7)]))
    basis = trajopt.basis()
    knots = np.asarray(basis.knots()) * duration
    order = basis.order()
    greville = [np.mean(knots[i + 1:i + order]) for i in range(basis.num_basis_functions())]
    control_points = [hermite.value(t) for t in greville]
    return BsplineTrajectory(BsplineBasis(order, knots), control_points)
