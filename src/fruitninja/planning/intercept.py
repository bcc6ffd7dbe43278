"""Our planners' shared core: choose where along the fruit's path to cut, and the arm state at the cut.

The cut state is the configuration q_c with the fruit centre on the blade and the edge facing the
blade's motion relative to the fruit, and the joint velocity q̇_c that moves that blade point along a
chosen direction as fast as the iiwa 7 velocity limits allow (up to a goal speed). A swing is then any
joint trajectory that passes through (q_c, q̇_c) at the cut time: a cubic Hermite in ``ik`` and a
time-optimal B-spline in ``kto``. Because the cut state is hit exactly at the cut time, timing needs no
after-the-fact shift (the paper's dt = −0.05 s).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import SnoptSolver
from pydrake.trajectories import PiecewisePolynomial

from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.types import CutRequirement, FruitPrediction, PlanRequest, SwingPlan
from fruitninja.scenario import PlannerConfig

ACCELERATION_LIMITS = np.array([10.0, 10.0, 12.0, 14.0, 16.0, 20.0, 20.0])
"""Joint accelerations our swings may use (rad/s²); torques are then checked against the iiwa 7 limits."""

SPEED_MARGIN = 1.25
"""Our planners aim this many times the least normal speed that cuts (covers tracking and prediction error)."""

JOINT_LIMIT_MARGIN = 0.12
"""Cut configurations keep this far inside the position limits (rad), leaving room to follow through."""

BLADE_REGION_Y_K = (-0.55, -0.06)
"""Span of the blade (y in K, m) where the fruit centre may meet it: clear of the guard and the tip."""

MAX_INTERCEPT_TIMES = 7
"""How many cut times along the predicted path a plan tries before it gives up."""


@dataclass(frozen=True)
class CutState:
    """The arm's state at the cut: configuration (rad), joint velocity (rad/s) and what they mean."""

    time_s: float
    point_W: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    p_KC: np.ndarray
    blade_speed_mps: float
    normal_speed_mps: float
    required_normal_speed_mps: float
    edge_angle_deg: float


class InterceptPlanner:
    """Base of our planners: intercept choice, cut state, then ``build_swing`` (given by subclasses)."""

    name = "intercept"

    def __init__(self, ninja: NinjaModel, config: PlannerConfig, requirement: CutRequirement):
        self.ninja = ninja
        self.config = config
        self.requirement = requirement
        self.v_limit = config.velocity_limit_fraction * ninja.v_max
        self.a_limit = ACCELERATION_LIMITS.copy()
        self._snopt = SnoptSolver()
        X_WK_home = ninja.katana_pose(ninja.home_q)
        self._sweet_spot_W = X_WK_home.multiply(np.array([0.0, np.mean(BLADE_REGION_Y_K), 0.0]))
        self._blade_axis_home_W = -X_WK_home.rotation().matrix()[:, 1]

    # ----------------------------------------------------------------------------------------------
    def plan(self, request: PlanRequest) -> SwingPlan:
        """Plan one swing at ``request.prediction``; failures come back as ``success=False``."""
        started = time.perf_counter()
        attempts = 0
        message = "no cut time along the predicted path is within reach"
        for t_cut in self.candidate_cut_times(request):
            attempts += 1
            cut = self.solve_cut_state(request.prediction, t_cut, request.start_q)
            if cut is None:
                message = "no arm configuration puts the blade on the fruit's path"
                continue
            if cut.normal_speed_mps < cut.required_normal_speed_mps:
                message = (f"blade reaches only {cut.normal_speed_mps:.2f} m/s into the fruit, the cut needs "
                           f"{cut.required_normal_speed_mps:.2f} m/s")
                continue
            swing = self.build_swing(request.start_q, cut)
            if swing is None:
                message = "no swing within the joint limits reaches the cut state"
                continue
            trajectory, approach_s, duration_s = swing
            start = t_cut - approach_s
            if start < request.earliest_start_s:
                message = "too little time left to swing"
                continue
            return SwingPlan(solver=self.name, fruit_id=request.prediction.fruit_id, success=True,
                             solve_time_s=time.perf_counter() - started, plan_time_s=request.plan_time_s,
                             trajectory=trajectory, start_time_s=start, end_time_s=start + duration_s,
                             predicted_cut_time_s=t_cut, predicted_cut_point_W=cut.point_W,
                             predicted_blade_speed_mps=cut.blade_speed_mps, attempts=attempts,
                             message="ok")
        return SwingPlan(solver=self.name, fruit_id=request.prediction.fruit_id, success=False,
                         solve_time_s=time.perf_counter() - started, plan_time_s=request.plan_time_s,
                         attempts=attempts, message=message)

    def build_swing(self, start_q: np.ndarray, cut: CutState) -> tuple[object, float, float] | None:
        """A joint trajectory (local time 0 = swing start) through ``cut``: (trajectory, t_cut, duration)."""
        raise NotImplementedError

    # ----------------------------------------------------------------------------------------------
    def candidate_cut_times(self, request: PlanRequest) -> list[float]:
        """Cut times (s) along the predicted path, best first: nearest the blade's sweet spot at home."""
        earliest = request.earliest_start_s + 0.2
        latest = request.latest_cut_s
        if latest <= earliest:
            return []
        times = np.arange(earliest, latest, 0.01)
        points = request.prediction.position_at(times)
        offset = points - self._sweet_spot_W
        along = offset @ self._blade_axis_home_W
        across = offset - np.outer(along, self._blade_axis_home_W)
        score = np.sqrt(np.sum(across**2, axis=1) + (0.4 * along) ** 2)
        chosen: list[float] = []
        for index in np.argsort(score):
            if score[index] > 0.9 or len(chosen) >= MAX_INTERCEPT_TIMES:
                break
            if all(abs(times[index] - t) >= 0.04 for t in chosen):
                chosen.append(float(times[index]))
        return chosen

    def solve_cut_state(self, prediction: FruitPrediction, t_cut: float,
                        start_q: np.ndarray) -> CutState | None:
        """The cut state at ``t_cut``, or None when no configuration puts the blade on the fruit."""
        ninja = self.ninja
        p_cut = prediction.position_at(t_cut)
        v_fruit = prediction.velocity_at(t_cut)
        p_start = ninja.katana_pose(start_q).translation()
        flat = np.array([0.0, p_cut[1] - p_start[1], p_cut[2] - p_start[2]])
        if np.linalg.norm(flat) < 0.05:
            flat = np.array([0.0, np.sign(p_cut[1]) or 1.0, 0.0])
        direction = flat / np.linalg.norm(flat)
        speed_goal = self.config.target_blade_speed_mps
        guess = start_q
        cut = None
        for _ in range(2):
            relative = speed_goal * direction - v_fruit
            q = self._solve_cut_ik(p_cut, relative / np.linalg.norm(relative), start_q, guess)
            if q is None:
                return cut
            cut = self._cut_velocity(q, p_cut, v_fruit, direction, t_cut)
            if cut.edge_angle_deg <= self.requirement.max_edge_angle_deg - 15.0:
                return cut
            speed_goal, guess = cut.blade_speed_mps, q
        return cut

    def _solve_cut_ik(self, p_cut: np.ndarray, edge_direction_W: np.ndarray, start_q: np.ndarray,
                      guess: np.ndarray) -> np.ndarray | None:
        ninja = self.ninja
        ik = InverseKinematics(ninja.plant, with_joint_limits=False)
        q = ik.q()
        prog = ik.get_mutable_prog()
        prog.AddBoundingBoxConstraint(ninja.q_lower + JOINT_LIMIT_MARGIN, ninja.q_upper - JOINT_LIMIT_MARGIN, q)
        ik.AddPositionConstraint(ninja.world_frame, p_cut, ninja.katana_frame,
                                 [-0.003, BLADE_REGION_Y_K[0], -0.01], [0.003, BLADE_REGION_Y_K[1], 0.01])
        ik.AddAngleBetweenVectorsConstraint(ninja.katana_frame, [1.0, 0.0, 0.0], ninja.world_frame,
                                            edge_direction_W, 0.0, np.radians(8.0))
        prog.AddQuadraticErrorCost(np.diag(1.0 / ninja.v_max), start_q, q)
        for initial in (guess, ninja.home_q, 0.5 * (ninja.q_lower + ninja.q_upper)):
            result = self._snopt.Solve(prog, np.clip(initial, ninja.q_lower, ninja.q_upper), None)
            if result.is_success():
                return result.GetSolution(q)
        return None

    def _cut_velocity(self, q: np.ndarray, p_cut: np.ndarray, v_fruit: np.ndarray, direction: np.ndarray,
                      t_cut: float) -> CutState:
        """Joint velocity moving the blade point at the fruit along ``direction`` as fast as allowed.

        The blade may turn about its own normal (that keeps it edge-first) but not about the other two
        axes; among such joint velocities the one with the least limit-weighted norm is taken, then
        scaled to the goal speed or the velocity limits, whichever is lower.
        """
        ninja = self.ninja
        X_WK = ninja.katana_pose(q)
        p_KF = X_WK.inverse().multiply(p_cut)
        p_KC = np.array([0.0, p_KF[1], 0.0])
        jacobian = ninja.point_jacobian(q, p_KC)
        R_WK = X_WK.rotation().matrix()
        rows = np.vstack([(R_WK.T @ jacobian[:3])[:2], jacobian[3:]])
        target = np.concatenate([[0.0, 0.0], direction])
        weight = np.diag(self.v_limit**2)
        qdot_unit = weight @ rows.T @ np.linalg.solve(rows @ weight @ rows.T, target)
        edge_W = R_WK[:, 0]
        required = self.requirement.min_normal_speed_mps(ninja.effective_mass(q, p_KC, edge_W))
        # v_n(s) = s·(d·x_K) − v_fruit·x_K: the blade speed s that gives the margin over the needed v_n.
        along = float(direction @ edge_W)
        needed = (SPEED_MARGIN * required + float(v_fruit @ edge_W)) / along if along > 1e-3 else np.inf
        fastest = float(np.min(self.v_limit / np.abs(qdot_unit)))
        speed = min(max(self.config.target_blade_speed_mps, needed), fastest)
        blade_velocity = jacobian[3:] @ (speed * qdot_unit)
        relative = blade_velocity - v_fruit
        normal_speed = float(relative @ edge_W)
        cosine = normal_speed / max(np.linalg.norm(relative), 1e-9)
        return CutState(time_s=t_cut, point_W=p_cut, q=q, qdot=speed * qdot_unit, p_KC=p_KC,
                        blade_speed_mps=float(np.linalg.norm(blade_velocity)), normal_speed_mps=normal_speed,
                        required_normal_speed_mps=required,
                        edge_angle_deg=float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))))

    # ----------------------------------------------------------------------------------------------
    def follow_through(self, cut: CutState) -> tuple[float, np.ndarray]:
        """Duration (s) and rest configuration (rad) of a constant deceleration from the cut state."""
        duration = max(0.1, float(np.max(np.abs(cut.qdot) / self.a_limit)))
        return duration, cut.q + 0.5 * duration * cut.qdot

    def within_limits(self, trajectory, duration_s: float, samples: int = 40) -> bool:
        """True when ``trajectory`` keeps inside the position, velocity and torque limits (with margins)."""
        ninja = self.ninja
        times = np.linspace(0.0, duration_s, samples)
        q = np.column_stack([trajectory.value(t) for t in times]).T
        if np.any(q < ninja.q_lower + 0.02) or np.any(q > ninja.q_upper - 0.02):
            return False
        v = np.column_stack([trajectory.EvalDerivative(t, 1) for t in times]).T
        if np.any(np.abs(v) > ninja.v_max * 0.97):
            return False
        a = np.column_stack([trajectory.EvalDerivative(t, 2) for t in times]).T
        for qi, vi, ai in zip(q, v, a, strict=True):
            if np.any(np.abs(ninja.inverse_dynamics(qi, vi, ai)) > 0.85 * ninja.tau_max):
                return False
        return True


def hermite_approach_time(start_q: np.ndarray, cut_q: np.ndarray, cut_qdot: np.ndarray,
                          v_limit: np.ndarray, a_limit: np.ndarray) -> float | None:
    """Shortest duration (s) of a cubic from rest at ``start_q`` to (``cut_q``, ``cut_qdot``) in limits."""
    durations = np.arange(0.12, 2.5, 0.01)[:, None, None]
    tau = np.linspace(0.0, 1.0, 41)[None, :, None]
    delta = (cut_q - start_q)[None, None, :]
    v1 = cut_qdot[None, None, :]
    velocity = (6 * tau - 6 * tau**2) * delta / durations + (3 * tau**2 - 2 * tau) * v1
    acceleration = (6 - 12 * tau) * delta / durations**2 + (6 * tau - 2) * v1 / durations
    ok = np.all(np.abs(velocity) <= v_limit, axis=(1, 2)) & np.all(np.abs(acceleration) <= a_limit, axis=(1, 2))
    if not np.any(ok):
        return None
    return float(durations[np.argmax(ok), 0, 0])


class HermiteInterceptPlanner(InterceptPlanner):
    """``ik``: inverse kinematics for the cut state, then a cubic Hermite swing through it."""

    name = "ik"

    def build_swing(self, start_q: np.ndarray, cut: CutState) -> tuple[object, float, float] | None:
        approach = hermite_approach_time(start_q, cut.q, cut.qdot, self.v_limit, self.a_limit)
        if approach is None:
            return None
        follow, end_q = self.follow_through(cut)
        for _ in range(4):
            breaks = [0.0, approach, approach + follow]
            trajectory = PiecewisePolynomial.CubicHermite(
                breaks, np.column_stack([start_q, cut.q, end_q]),
                np.column_stack([np.zeros(7), cut.qdot, np.zeros(7)]))
            if self.within_limits(trajectory, breaks[-1]):
                return trajectory, approach, breaks[-1]
            approach, follow = approach * 1.25, follow * 1.25
            end_q = cut.q + 0.5 * follow * cut.qdot
        return None
