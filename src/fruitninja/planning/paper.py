"""The paper's planner (§III.8–III.9), as its authors' notebook carries it out: the solver study's baseline.

Everything here follows ``shared/reference/paper-method.md`` and is deliberately *not* tuned:

* Waypoints (§III.8). p0 is the katana frame origin at the start configuration, p the fruit's target.
  With slope = p − p0 and the "flat" slope v = (0, slope_y, slope_z)/|…|, the blade orientation is
  RollPitchYaw(roll, pitch, yaw) with roll = π if p0_y > p_y else 0, pitch = atan2(−v_z, √(v_x² + v_y²)),
  yaw = atan2(v_y, v_x). Waypoints: start (p0, no orientation), cut (p, R), end (p + v/4, R).
* ``solver="ik"``: one IK per waypoint, cost |q − q_nominal|², the katana origin pinned at the waypoint
  + (0, 0, 0.005) m (the notebook's lower and upper bounds coincide), orientation within π/26, guess
  q_nominal then the previous solution, up to 3 tries. The knots are spread evenly over 0.1 s and joined
  by ``PiecewisePolynomial.CubicShapePreserving``. Nothing bounds the joint velocities.
* ``solver="kto"``: ``KinematicTrajectoryOptimization`` with 5 control points, duration and path-length
  costs (weight 1), the plant's position bounds, duration in [0.1, 5] s, per-waypoint position boxes
  [w − (0.5, 0.01, 0.01), w + (0.3, 0.01, 0.01)] and orientation π/26 at path parameter i/n, a quadratic
  cost pulling control point i to q_nominal, zero path velocity at both ends, SNOPT. No velocity bounds.
  The solution is sampled every 1/35 s and the samples are joined by ``CubicShapePreserving``.
* Timing (both): the sample whose katana origin is nearest p has time t_c; every time is shifted by
  (t_f − t_c) + dt with dt = −0.05 s, t_f the fruit's arrival time at p.

World frame W, katana frame K; metres, seconds, radians.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics, OrientationConstraint, PositionConstraint
from pydrake.planning import KinematicTrajectoryOptimization
from pydrake.solvers import SnoptSolver
from pydrake.trajectories import BsplineTrajectory, PiecewisePolynomial

from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.types import FruitPrediction, PlanRequest, SwingPlan

Q_NOMINAL = np.array([0.0, 0.6, 0.0, -1.75, 0.0, 1.0, 0.0])
"""The paper's q_0 (rad): the IK cost's nominal configuration and the KTO guess."""

IK_POSITION_OFFSET_W = np.array([0.0, 0.0, 0.005])
"""The notebook's IK position bounds, lower and upper alike, are waypoint + this (m): the origin is pinned."""

ORIENTATION_TOLERANCE_RAD = math.pi / 26
"""Allowed angle between the katana's orientation and the waypoint's (rad), both solvers."""

IK_TRIES = 3
"""IK attempts per waypoint. Each retry re-solves the same problem from the same guess, as described;
with a deterministic SNOPT a retry can only cost time, which the solve-time figures include."""

IK_SWING_DURATION_S = 0.1
"""The IK knots are spread evenly over this time (s): KTO's lower duration bound."""

KTO_CONTROL_POINTS = 5
KTO_BOX_LOWER_OFFSET_W = np.array([-0.5, -0.01, -0.01])
KTO_BOX_UPPER_OFFSET_W = np.array([0.3, 0.01, 0.01])
"""KTO's waypoint box about each waypoint w (m): [w + lower offset, w + upper offset], in W."""
KTO_DURATION_BOUNDS_S = (0.1, 5.0)
KTO_SAMPLE_PERIOD_S = 1.0 / 35.0
"""The optimised B-spline is sampled at this period (s); the samples become the driver's knots."""

END_POSE_FRACTION = 0.25
"""The end waypoint lies this far (m, times the unit flat slope) past the cut point."""

TIME_SHIFT_DT_S = -0.05
"""The paper's dt (s): the swing's nearest-to-target sample passes the target this long before the fruit."""

FALLBACK_PATH_STEP_S = 0.005
"""Time step (s) of the predicted-path search when no launch target is handed over."""


@dataclass(frozen=True)
class Waypoint:
    """A katana pose to pass: origin position in W (m) and, if any, the orientation R_WK it must have."""

    position_W: np.ndarray
    rotation_W: RotationMatrix | None


def slicing_waypoints(p0_W: np.ndarray, target_W: np.ndarray) -> list[Waypoint]:
    """The paper's three waypoints (§III.8) from the katana origin ``p0_W`` to the target ``target_W`` (m, W).

    The roll rule follows the notebook (y coordinates), not the paper's printed text (x coordinates).
    """
    slope = np.asarray(target_W, dtype=float) - np.asarray(p0_W, dtype=float)
    flat = np.array([0.0, slope[1], slope[2]])
    flat /= np.linalg.norm(flat)
    roll = math.pi if p0_W[1] > target_W[1] else 0.0
    pitch = math.atan2(-flat[2], math.hypot(flat[0], flat[1]))
    yaw = math.atan2(flat[1], flat[0])
    rotation = RollPitchYaw(roll, pitch, yaw).ToRotationMatrix()
    return [
        Waypoint(np.asarray(p0_W, dtype=float).copy(), None),
        Waypoint(np.asarray(target_W, dtype=float).copy(), rotation),
        Waypoint(np.asarray(target_W, dtype=float) + END_POSE_FRACTION * flat, rotation),
    ]


class PaperPlanner:
    """The paper's planner with its IK (``solver="ik"``) or KTO (``solver="kto"``) trajectory step.

    ``move_to_start_early`` (default True) makes the executed motion the notebook's: its driver was handed
    the whole time-shifted trajectory at once, and a ``PiecewisePolynomial`` holds its first value before
    its first break, so the arm went to the start-pose solution right away and waited there. The plan then
    starts (``start_time_s``) when the arm may first move, ``request.earliest_start_s``, holds the first knot
    until the shifted swing begins, and swings. With False the plan starts at the shifted first knot and
    the arm waits at ``request.start_q`` until then.
    """

    def __init__(self, ninja: NinjaModel, solver: str = "ik", move_to_start_early: bool = True):
        if solver not in ("ik", "kto"):
            raise ValueError(f"PaperPlanner solver must be 'ik' or 'kto', got {solver!r}")
        self.ninja = ninja
        self.solver = solver
        self.name = f"paper-{solver}"
        self.move_to_start_early = move_to_start_early
        self._snopt = SnoptSolver()
        # The constraints keep a pointer to this context; it is ours alone, apart from ninja.context.
        self._context = ninja.plant.CreateDefaultContext()

    # ----------------------------------------------------------------------------------------------
    def plan(self, request: PlanRequest) -> SwingPlan:
        """Plan the paper's swing for ``request``; failures come back with ``success=False``.

        ``solve_time_s`` is the wall time of the whole call (waypoints, every solve and retry, timing).
        """
        started = time.perf_counter()
        fruit_id = request.prediction.fruit_id

        def failed(message: str, attempts: int) -> SwingPlan:
            return SwingPlan(solver=self.name, fruit_id=fruit_id, success=False,
                             solve_time_s=time.perf_counter() - started, plan_time_s=request.plan_time_s,
                             message=message, attempts=attempts)

        p0_W = self._katana_origin(request.start_q)
        target_W, arrival_s = paper_target(request, p0_W)
        waypoints = slicing_waypoints(p0_W, target_W)
        if self.solver == "ik":
            solved, attempts, message = self._solve_ik(waypoints)
        else:
            solved, attempts, message = self._solve_kto(waypoints)
        if solved is None:
            return failed(message, attempts)
        sample_times, sample_q = solved

        # Timing (§III.9): shift the nearest-to-target sample to the fruit's arrival plus dt.
        distances = [np.linalg.norm(self._katana_origin(q) - target_W) for q in sample_q.T]
        nearest = int(np.argmin(distances))
        shift = (arrival_s - sample_times[nearest]) + TIME_SHIFT_DT_S
        swing = PiecewisePolynomial.CubicShapePreserving(sample_times, sample_q, False)
        swing_start = shift + sample_times[0]
        if swing_start < request.earliest_start_s:
            return failed("too late", attempts)

        start = request.earliest_start_s if self.move_to_start_early else swing_start
        trajectory = _held_then(swing, hold_s=swing_start - start)
        t_cut_local = sample_times[nearest]
        q_cut = swing.value(t_cut_local)[:, 0]
        katana_velocity = self.ninja.point_jacobian(q_cut, np.zeros(3))[3:] @ swing.EvalDerivative(
            t_cut_local, 1)[:, 0]
        # The blade passes p at t_f + dt; the fruit is then where its prediction puts it (not yet at p).
        cut_time_s = arrival_s + TIME_SHIFT_DT_S
        return SwingPlan(
            solver=self.name, fruit_id=fruit_id, success=True, solve_time_s=time.perf_counter() - started,
            plan_time_s=request.plan_time_s, trajectory=trajectory, start_time_s=start,
            end_time_s=start + trajectory.end_time(), predicted_cut_time_s=cut_time_s,
            predicted_cut_point_W=request.prediction.position_at(cut_time_s),
            predicted_blade_speed_mps=float(np.linalg.norm(katana_velocity)),
            message=f"ok: swing of {sample_times[-1] - sample_times[0]:.3f} s, nearest sample "
                    f"{distances[nearest]:.3f} m from the target",
            attempts=attempts)

    # ----------------------------------------------------------------------------------------------
    def _katana_origin(self, q: np.ndarray) -> np.ndarray:
        plant = self.ninja.plant
        plant.SetPositions(self._context, q)
        X_WK: RigidTransform = self.ninja.katana_frame.CalcPoseInWorld(self._context)
        return X_WK.translation()

    def _solve_ik(self, waypoints: list[Waypoint]) -> tuple[tuple[np.ndarray, np.ndarray] | None, int, str]:
        """One IK per waypoint, the knots (rad) evenly over 0.1 s: ((times, q columns), attempts, message)."""
        ninja = self.ninja
        knots = []
        guess = Q_NOMINAL
        attempts = 0
        names = ("start", "cut", "end")
        for index, waypoint in enumerate(waypoints):
            ik = InverseKinematics(ninja.plant, self._context)
            q = ik.q()
            pinned = waypoint.position_W + IK_POSITION_OFFSET_W
            ik.AddPositionConstraint(ninja.katana_frame, np.zeros(3), ninja.world_frame, pinned, pinned)
            if waypoint.rotation_W is not None:
                ik.AddOrientationConstraint(ninja.world_frame, waypoint.rotation_W, ninja.katana_frame,
                                            RotationMatrix(), ORIENTATION_TOLERANCE_RAD)
            prog = ik.get_mutable_prog()
            prog.AddQuadraticErrorCost(np.eye(len(Q_NOMINAL)), Q_NOMINAL, q)
            solution = None
            for _ in range(IK_TRIES):
                attempts += 1
                result = self._snopt.Solve(prog, guess, None)
                if result.is_success():
                    solution = result.GetSolution(q)
                    break
            if solution is None:
                return None, attempts, (f"IK failed at the {names[index]} waypoint "
                                        f"({result.get_solution_result().name}, {IK_TRIES} tries)")
            knots.append(solution)
            guess = solution
        times = np.linspace(0.0, IK_SWING_DURATION_S, len(knots))
        return (times, np.column_stack(knots)), attempts, "ok"

    def _solve_kto(self, waypoints: list[Waypoint]) -> tuple[tuple[np.ndarray, np.ndarray] | None, int, str]:
        """The paper's KTO, sampled every 1/35 s: ((times, q columns), attempts, message)."""
        ninja = self.ninja
        plant = ninja.plant
        trajopt = KinematicTrajectoryOptimization(plant.num_positions(), KTO_CONTROL_POINTS)
        prog = trajopt.get_mutable_prog()
        trajopt.AddDurationCost(1.0)
        trajopt.AddPathLengthCost(1.0)
        trajopt.AddPositionBounds(plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits())
        trajopt.AddDurationConstraint(*KTO_DURATION_BOUNDS_S)
        count = len(waypoints)
        for index, waypoint in enumerate(waypoints):
            s = index / count
            box = PositionConstraint(plant, ninja.world_frame, waypoint.position_W + KTO_BOX_LOWER_OFFSET_W,
                                     waypoint.position_W + KTO_BOX_UPPER_OFFSET_W, ninja.katana_frame,
                                     np.zeros(3), self._context)
            trajopt.AddPathPositionConstraint(box, s)
            if waypoint.rotation_W is not None:
                orientation = OrientationConstraint(plant, ninja.world_frame, waypoint.rotation_W,
                                                    ninja.katana_frame, RotationMatrix(),
                                                    ORIENTATION_TOLERANCE_RAD, self._context)
                trajopt.AddPathPositionConstraint(orientation, s)
            prog.AddQuadraticErrorCost(np.eye(len(Q_NOMINAL)), Q_NOMINAL, trajopt.control_points()[:, index])
        zeros = np.zeros(plant.num_positions())
        trajopt.AddPathVelocityConstraint(zeros, zeros, 0.0)
        trajopt.AddPathVelocityConstraint(zeros, zeros, 1.0)

        # Initial guess: q_nominal everywhere but the cut's control point, which gets a cut-box IK solution.
        control_points = [Q_NOMINAL.copy() for _ in range(KTO_CONTROL_POINTS)]
        cut_q = self._cut_box_ik(waypoints[1].position_W)
        if cut_q is not None:
            control_points[1] = cut_q
        guess = BsplineTrajectory(trajopt.basis(), [q.reshape(-1, 1) for q in control_points])
        trajopt.SetInitialGuess(guess)
        result = self._snopt.Solve(prog, None, None)
        if not result.is_success():
            return None, 1, f"KTO failed ({result.get_solution_result().name})"
        bspline = trajopt.ReconstructTrajectory(result)
        times = np.arange(bspline.start_time(), bspline.end_time(), KTO_SAMPLE_PERIOD_S)
        if bspline.end_time() - times[-1] > 1e-9:
            # The end of the swing is a sample too, so the arm comes to rest where the optimiser ended.
            times = np.append(times, bspline.end_time())
        return (times, np.column_stack([bspline.value(t)[:, 0] for t in times])), 1, "ok"

    def _cut_box_ik(self, cut_W: np.ndarray) -> np.ndarray | None:
        """IK from q_nominal (cost |q − q_nominal|²): the katana origin in the KTO box about ``cut_W``."""
        ninja = self.ninja
        ik = InverseKinematics(ninja.plant, self._context)
        ik.AddPositionConstraint(ninja.katana_frame, np.zeros(3), ninja.world_frame,
                                 cut_W + KTO_BOX_LOWER_OFFSET_W, cut_W + KTO_BOX_UPPER_OFFSET_W)
        ik.get_mutable_prog().AddQuadraticErrorCost(np.eye(len(Q_NOMINAL)), Q_NOMINAL, ik.q())
        result = self._snopt.Solve(ik.prog(), Q_NOMINAL, None)
        return result.GetSolution(ik.q()) if result.is_success() else None


def paper_target(request: PlanRequest, p0_W: np.ndarray) -> tuple[np.ndarray, float]:
    """The target p (m, W) and the fruit's arrival time there t_f (s, sim time).

    The solver study hands the paper's planner the launch target (``request.paper_target_W``). Without
    one, the point of the predicted path nearest ``p0_W`` between the earliest start and the latest cut
    stands in for it (the paper's planner has no notion of where along the path to cut).
    """
    if request.paper_target_W is not None:
        target = np.asarray(request.paper_target_W, dtype=float)
        if request.paper_target_time_s is not None:
            return target, float(request.paper_target_time_s)
        return target, nearest_time_on_path(request.prediction, target, request.earliest_start_s,
                                            request.latest_cut_s)
    arrival = nearest_time_on_path(request.prediction, p0_W, request.earliest_start_s, request.latest_cut_s)
    return request.prediction.position_at(arrival), arrival


def nearest_time_on_path(prediction: FruitPrediction, point_W: np.ndarray, earliest_s: float,
                         latest_s: float) -> float:
    """Sim time (s) in [earliest_s, latest_s] when the predicted centre passes nearest ``point_W`` (m, W)."""
    times = np.arange(earliest_s, max(latest_s, earliest_s) + FALLBACK_PATH_STEP_S, FALLBACK_PATH_STEP_S)
    distances = np.linalg.norm(prediction.position_at(times) - np.asarray(point_W, dtype=float), axis=1)
    return float(times[int(np.argmin(distances))])


def _held_then(swing: PiecewisePolynomial, hold_s: float) -> PiecewisePolynomial:
    """``swing`` moved to start at local time ``hold_s`` (s), its first value held from 0 until then."""
    moved = swing.Clone()
    moved.shiftRight(hold_s - swing.start_time())
    if hold_s <= 1e-9:
        return moved
    first = swing.value(swing.start_time())
    held = PiecewisePolynomial.FirstOrderHold([0.0, hold_s], np.column_stack([first, first]))
    held.ConcatenateInTime(moved)
    return held
