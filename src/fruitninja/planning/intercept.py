"""Our planners' shared core: where along a fruit's path to cut it, and the arm's state at that cut.

The cut state is the configuration q_c with the fruit centre on the blade and the edge facing the
blade's motion relative to the fruit, and the joint velocity q̇_c that moves that blade point along a
chosen direction fast enough for the cut (the cut's energy with a margin, from the relative normal speed
of blade and fruit together), within the iiwa 7 velocity limits. A swing is then any joint trajectory
that passes through (q_c, q̇_c) at the cut time. Because the cut state is hit exactly at the cut time,
timing needs no after-the-fact shift (the paper's dt = −0.05 s).

World frame W, katana frame K (the edge faces +x_K, the blade runs along −y_K to the tip, its plane's
normal is z_K); metres, seconds, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import ClarabelSolver, ClpSolver, MathematicalProgram, SnoptSolver, SolverOptions

from fruitninja.planning.motion import MotionLimits, longest_stop_s
from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.types import CutRequirement, FruitPrediction

SPEED_MARGIN = 1.25
"""Our planners aim this many times the least normal speed that cuts (covers tracking and prediction error)."""

CUT_VELOCITY_SHARE = 0.95
"""At the cut the joints move at most this share of the swing's speed limits, leaving the spline that
passes through the cut state room above it."""

JOINT_LIMIT_MARGIN = 0.12
"""Cut configurations keep this far inside the position limits (rad), leaving room to follow through."""

BLADE_REGION_Y_K = (-0.40, -0.06)
"""Span of the blade (y in K, m) where the fruit centre may meet it: the inner half, clear of the guard.

Near the hilt the arm's reflected mass at the blade is three to four times what it is at the tip, so
the same swing carries more cutting energy there.
"""

ASSUMED_BLADE_SPEED_MPS = 2.0
"""Blade speed assumed when choosing the edge direction, before the swing's real speed is known (m/s)."""

TYPICAL_BLADE_SPEED_MPS = 1.5
TYPICAL_BLADE_MASS_KG = 1.2
SPEED_SHORTFALL_PENALTY = 0.3
"""Choosing the cut time: a swing within the limits moves the blade at about TYPICAL_BLADE_SPEED_MPS, with
the arm's reflected mass about TYPICAL_BLADE_MASS_KG; each m/s the encounter would fall short of the cut
speed costs as much as SPEED_SHORTFALL_PENALTY metres farther from the blade's sweet spot."""

IK_OPTIMALITY_TOLERANCE = 1e-3
"""SNOPT's optimality tolerance for the cut configuration (its constraints keep the default feasibility)."""

EDGE_CONE_DEG = 25.0
EDGE_ANGLE_MARGIN_DEG = 10.0
"""The cut configuration's edge normal may lie up to EDGE_CONE_DEG from the expected relative velocity
(freedom that keeps the arm's motion short); the achieved edge angle must stay EDGE_ANGLE_MARGIN_DEG inside
the cutting rule's limit."""

MAX_BLADE_TILT_RATE = 3.0
"""Fastest the blade may turn out of its own plane at the cut (rad/s): a few degrees over the cut."""

NATURAL_ACCELERATION_SHARE = 0.7
"""A swing from rest into a cut is planned to accelerate at this share of the acceleration limits."""

MAX_SCORE_M = 0.9
"""Points of the path scoring worse than this (m from the blade's sweet spot) are out of reach."""

KEEP_TOLERANCE_M = 0.01
"""A planned cut state is kept as it was while the fruit's predicted centre stays this close (m) to where
the cut state puts it; farther, it is re-solved (re-targeted)."""

RETARGET_LEAD_S = 0.05
"""A re-targeted cut state is solved as a swing reaching the old one this much earlier (s) would continue."""

POST_CUT_SPEED_SHARE = 0.93
"""The cut's impulse must leave every joint below this share of its speed limit (the controller's guard
brakes above 0.97 of it)."""

IMPULSE_WORK_ALLOWANCE = 1.2
"""The cut's work as a multiple of ``CutRequirement.cut_energy_j`` when bounding its impulse on the arm
(pushing the pieces apart takes a little more than the section)."""

PARTNER_DEPTH_M = (0.003, 0.03)
PARTNER_INSET_M = 0.02
PARTNER_PLANE_M = 0.015
"""A cut state solved with a partner fruit has the edge between PARTNER_DEPTH_M (m) into the partner (the
swing met it just before this cut, so the swing into the cut is the one that cuts it), the partner's centre
PARTNER_INSET_M (m) inside the blade's cutting span and within PARTNER_PLANE_M (m) of the blade's plane."""

TOUCH_TOLERANCE_M = 0.003
PLANE_TOLERANCE_M = 0.01
"""The cut configuration puts the fruit centre within TOUCH_TOLERANCE_M (m) of touching the edge and within
PLANE_TOLERANCE_M (m) of the blade's plane."""

PAIR_CHECK_SLACK_M = 1e-3
"""A paired cut state is solved only when the two centres could lie as its constraints ask, to this (m):
far more than the solver's feasibility tolerance, so a pair it rules out is one the solver could not meet."""

CUT_TIME_GRID_S = 0.01
"""Cut times are tried on this grid of sim time (s)."""


@dataclass(frozen=True)
class Partner:
    """A second fruit a cut state is solved to cut too, met by the edge just before the cut (a swept cut)."""

    prediction: FruitPrediction
    requirement: CutRequirement


@dataclass(frozen=True)
class CutState:
    """The arm's state at a cut: configuration (rad), joint velocity (rad/s) and what they mean.

    ``p_KC`` is the blade point (m, K) that meets the fruit; speeds in m/s: the blade point's speed, its
    component along the edge normal (``blade_normal_speed_mps``), the relative normal speed of blade and
    fruit (``normal_speed_mps``) and the least that cuts (``required_normal_speed_mps``, from the arm's
    reflected mass ``blade_mass_kg`` there). ``blade_alone_ratio`` = ½·μ·v_blade,n² / E_cut.
    """

    time_s: float
    point_W: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    p_KC: np.ndarray
    blade_speed_mps: float
    blade_normal_speed_mps: float
    normal_speed_mps: float
    required_normal_speed_mps: float
    edge_angle_deg: float
    blade_mass_kg: float
    blade_alone_ratio: float
    relative_velocity_W: np.ndarray

    @property
    def speed_ratio(self) -> float:
        """Relative normal speed over the least that cuts (≥ 1 cuts, by the energy model)."""
        return self.normal_speed_mps / max(self.required_normal_speed_mps, 1e-9)


class CutStateSolver:
    """Cut times along a predicted path, and the cut state at each (inverse kinematics, then an LP).

    ``limits`` are the swing's limits (the cut's joint speeds use ``CUT_VELOCITY_SHARE`` of them);
    ``target_blade_speed_mps`` is the least blade speed a cut aims for when the cut itself needs less.
    Each cut configuration is chosen near a reference configuration (where the arm rests), which the
    caller passes; the same fruit and reference give the same cut state.
    """

    def __init__(self, ninja: NinjaModel, limits: MotionLimits, target_blade_speed_mps: float,
                 rest_q: np.ndarray | None = None):
        self.ninja = ninja
        # Where the arm rests: cut configurations are chosen near it unless the caller names another.
        self.rest_q = ninja.home_q.copy() if rest_q is None else np.asarray(rest_q, dtype=float)
        self.limits = limits
        self.target_blade_speed_mps = target_blade_speed_mps
        self.v_cut = CUT_VELOCITY_SHARE * limits.v_limit
        # Set when a cut-state solve found the blade fast enough but the cut's push more than the arm's speed
        # limits can take (see ``_cut_velocity``): why it returned nothing. The caller clears it first.
        self.push_too_hard = False
        self._snopt = SnoptSolver()
        self._ik_options = SolverOptions()
        # The constraints are met to SNOPT's default feasibility tolerance; the travel cost needs no more
        # than three digits.
        self._ik_options.SetOption(SnoptSolver.id(), "Major optimality tolerance", IK_OPTIMALITY_TOLERANCE)
        self._lp_solver = ClpSolver()
        self._qp_solver = ClarabelSolver()
        X_WK_home = ninja.katana_pose(self.rest_q)
        self._sweet_spot_W = X_WK_home.multiply(np.array([0.0, np.mean(BLADE_REGION_Y_K), 0.0]))
        self._blade_axis_home_W = -X_WK_home.rotation().matrix()[:, 1]
        self._p_home_W = X_WK_home.translation()

    # ----------------------------------------------------------------------------------------------
    def score_cut_times(self, prediction: FruitPrediction, requirement: CutRequirement, earliest_s: float,
                        latest_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Cut times (s, on the ``CUT_TIME_GRID_S`` grid in [earliest_s, latest_s)) and scores (lower is better).

        The score is the fruit's distance (m) from the blade's sweet spot at home, distances along the
        blade counting 0.4 times, plus a penalty where the fruit is too slow for a swing within the limits
        to cut it. Times whose distance is above ``MAX_SCORE_M`` are out of reach and left out.
        """
        first = np.ceil(earliest_s / CUT_TIME_GRID_S - 1e-9)
        last = np.ceil(latest_s / CUT_TIME_GRID_S - 1e-9)
        times = np.arange(first, last) * CUT_TIME_GRID_S
        if len(times) == 0:
            return times, times
        points = prediction.position_at(times)
        offset = points - self._sweet_spot_W
        along = offset @ self._blade_axis_home_W
        across = offset - np.outer(along, self._blade_axis_home_W)
        distance = np.sqrt(np.sum(across**2, axis=1) + (0.4 * along) ** 2)
        # Prefer moments when the fruit is fast enough that a typical swing cuts it. Only a preference: a
        # tough fruit can still be cut by a faster swing (the cut state's solve finds out, and says by how
        # much a swing falls short when none is fast enough), so the distance alone decides what is in reach.
        fruit_speed = np.linalg.norm(prediction.velocity_at(times), axis=1)
        potential = np.hypot(fruit_speed, TYPICAL_BLADE_SPEED_MPS)
        typical_required = requirement.min_normal_speed_mps(TYPICAL_BLADE_MASS_KG)
        shortfall = np.maximum(0.0, SPEED_MARGIN * typical_required - potential)
        score = distance + SPEED_SHORTFALL_PENALTY * shortfall
        keep = distance <= MAX_SCORE_M
        return times[keep], score[keep]

    def swing_directions(self, p_cut: np.ndarray, v_fruit: np.ndarray) -> list[np.ndarray]:
        """Directions (unit, W) to try moving the blade through the fruit, best first.

        First the paper's flat slope: from the katana at home towards the fruit, x dropped. Then, against a
        falling fruit, straight up (the relative speed is the blade's plus the fruit's, and the shoulder and
        elbow pitch joints, the iiwa's strongest, do the work), or down against a rising one.
        """
        flat = np.array([0.0, p_cut[1] - self._p_home_W[1], p_cut[2] - self._p_home_W[2]])
        if np.linalg.norm(flat) < 0.05:
            flat = np.array([0.0, np.sign(p_cut[1]) or 1.0, 0.0])
        flat = flat / np.linalg.norm(flat)
        up = np.array([0.0, 0.0, 1.0])
        return [flat, up] if v_fruit[2] < -0.5 else [flat, -up]

    def solve(self, prediction: FruitPrediction, requirement: CutRequirement, t_cut: float,
              reference_q: np.ndarray | None = None, partner: Partner | None = None) -> CutState | None:
        """The cut state at ``t_cut`` (s) that cuts, or the best attempt, or None when nothing reaches.

        The configuration is the one nearest ``reference_q`` (rad; default the resting pose) in joint travel time. With
        a ``partner``, the configuration also has the edge just into that fruit, along the blade's cutting
        span: the swing into the cut meets it just before (a swept cut, which the caller judges along the
        swing).
        """
        reference_q = self.rest_q if reference_q is None else np.asarray(reference_q, dtype=float)
        p_cut = prediction.position_at(t_cut)
        v_fruit = prediction.velocity_at(t_cut)
        also = None if partner is None else (partner.prediction.position_at(t_cut), partner.prediction.radius_m)
        best = None
        for direction in self.swing_directions(p_cut, v_fruit):
            speed_guess = ASSUMED_BLADE_SPEED_MPS
            guess = reference_q
            for _ in range(2):
                relative = speed_guess * direction - v_fruit
                q = self._solve_cut_ik(p_cut, prediction.radius_m, relative / np.linalg.norm(relative), guess,
                                       reference_q, also)
                if q is None:
                    break
                cut = self._natural_velocity(q, p_cut, v_fruit, t_cut, requirement, reference_q, partner)
                if cut is not None or partner is not None:
                    return cut
                cut = self._cut_velocity(q, p_cut, v_fruit, direction, t_cut, requirement)
                if cut is None:
                    break
                if best is None or cut.normal_speed_mps - cut.required_normal_speed_mps > (
                        best.normal_speed_mps - best.required_normal_speed_mps):
                    best = cut
                if cut.edge_angle_deg <= requirement.max_edge_angle_deg - EDGE_ANGLE_MARGIN_DEG:
                    if cut.normal_speed_mps >= cut.required_normal_speed_mps:
                        return cut
                    break
                speed_guess, guess = cut.blade_speed_mps, q
        return best

    def solve_continuing(self, prediction: FruitPrediction, requirement: CutRequirement, t_cut: float,
                         q_from: np.ndarray, qdot_from: np.ndarray, t_from: float) -> CutState | None:
        """The cut state at ``t_cut`` (s) for a swing moving at (``q_from``, ``qdot_from``) at ``t_from``: one
        continuous swing through this fruit too (a combo). None when no such cut state exists.

        The configuration is the one nearest where the swing, carried on, would be at ``t_cut``, the edge
        facing the relative velocity it would have there. The joint velocity is the one nearest what a
        uniform acceleration from the swing's state into that configuration arrives with, that cuts
        (``_continuing_velocity``).
        """
        gap = t_cut - t_from
        if gap <= 1e-3:
            return None
        q_guess = np.clip(q_from + gap * qdot_from, self.limits.q_lower, self.limits.q_upper)
        p_cut = prediction.position_at(t_cut)
        v_fruit = prediction.velocity_at(t_cut)
        X_WK = self.ninja.katana_pose(q_guess)
        p_KF = X_WK.inverse().multiply(p_cut)
        p_KC = np.array([self.ninja.blade.edge_x, np.clip(p_KF[1], *BLADE_REGION_Y_K), 0.0])
        blade_velocity = self.ninja.point_jacobian(q_guess, p_KC)[3:] @ qdot_from
        relative = blade_velocity - v_fruit
        if np.linalg.norm(relative) < 1e-3:
            return None
        q = self._solve_cut_ik(p_cut, prediction.radius_m, relative / np.linalg.norm(relative), q_guess, q_guess)
        if q is None:
            return None
        arriving = np.clip(2.0 * (q - q_from) / gap - qdot_from, -self.v_cut, self.v_cut)
        return self._continuing_velocity(q, p_cut, v_fruit, t_cut, requirement, arriving)

    def keep(self, prediction: FruitPrediction, requirement: CutRequirement, t_cut: float, q: np.ndarray,
             qdot: np.ndarray) -> CutState | None:
        """A cut state planned before, (``q``, ``qdot``) at ``t_cut`` (s), for the fruit as ``prediction`` now
        says: kept as it was when the blade still meets the fruit there, else re-solved nearest it (a
        re-target); None when no cut state near it cuts."""
        p_cut = prediction.position_at(t_cut)
        X_WK = self.ninja.katana_pose(q)
        p_KF = X_WK.inverse().multiply(p_cut)
        touch_x = self.ninja.blade.edge_x + prediction.radius_m
        on_blade = BLADE_REGION_Y_K[0] - 0.02 <= p_KF[1] <= BLADE_REGION_Y_K[1] + 0.02
        if abs(p_KF[0] - touch_x) <= KEEP_TOLERANCE_M and abs(p_KF[2]) <= KEEP_TOLERANCE_M and on_blade:
            p_KC = np.array([self.ninja.blade.edge_x, p_KF[1], 0.0])
            jacobian = self.ninja.point_jacobian(q, p_KC)
            edge_W = X_WK.rotation().matrix()[:, 0]
            blade_mass = self.ninja.effective_mass(q, p_KC, edge_W)
            return self._cut_state(q, p_cut, prediction.velocity_at(t_cut), t_cut, requirement, qdot, p_KC,
                                   jacobian, edge_W, blade_mass, requirement.min_normal_speed_mps(blade_mass))
        return self.solve_continuing(prediction, requirement, t_cut, q - RETARGET_LEAD_S * qdot, qdot,
                                     t_cut - RETARGET_LEAD_S)

    def swept(self, prediction: FruitPrediction, requirement: CutRequirement, t_touch: float, q: np.ndarray,
              qdot: np.ndarray) -> CutState | None:
        """The cut a swing makes of a fruit its blade meets on the way (a swept cut), from the arm's state
        (``q`` rad, ``qdot`` rad/s) at the moment of touch ``t_touch`` (s); None unless the fruit's centre
        lies in front of the edge within the blade's cutting span and the cut's push leaves the joints within
        their speed limits. Whether the cut is fast enough and edge first is the caller's to judge (the
        returned state's speeds and edge angle)."""
        ninja = self.ninja
        p_cut = prediction.position_at(t_touch)
        X_WK = ninja.katana_pose(q)
        p_KF = X_WK.inverse().multiply(p_cut)
        if p_KF[0] < ninja.blade.edge_x or not BLADE_REGION_Y_K[0] <= p_KF[1] <= BLADE_REGION_Y_K[1]:
            return None
        p_KC = np.array([ninja.blade.edge_x, p_KF[1], 0.0])
        edge_W = X_WK.rotation().matrix()[:, 0]
        blade_mass = ninja.effective_mass(q, p_KC, edge_W)
        lower, upper = self._push_bounds(q, p_KC, edge_W, blade_mass, requirement)
        if np.any(qdot < lower) or np.any(qdot > upper):
            return None
        return self._cut_state(q, p_cut, prediction.velocity_at(t_touch), t_touch, requirement, np.asarray(qdot),
                               p_KC, ninja.point_jacobian(q, p_KC), edge_W, blade_mass,
                               requirement.min_normal_speed_mps(blade_mass))

    def _natural_velocity(self, q: np.ndarray, p_cut: np.ndarray, v_fruit: np.ndarray, t_cut: float,
                          requirement: CutRequirement, rest_q: np.ndarray,
                          partner: Partner | None = None) -> CutState | None:
        """The cut's joint velocity nearest the one a swing from rest at ``rest_q`` naturally reaches at ``q``
        (cutting ``partner`` too, when given).

        Accelerating uniformly along the straight joint-space line from ``rest_q`` to ``q``, as hard as the
        acceleration limits allow (at most ``NATURAL_ACCELERATION_SHARE`` of them), the arm arrives with
        q̇ = 2·(q − q_rest)/T, T = max_j √(2·|Δq_j| / a_j); that swing is as short as a swing into this
        configuration can be. The QP of ``_continuing_velocity`` then finds the nearest joint velocity that
        also cuts (None when none does).
        """
        delta = q - rest_q
        accelerations = NATURAL_ACCELERATION_SHARE * self.limits.a_limit
        duration = float(np.max(np.sqrt(2.0 * np.abs(delta) / accelerations)))
        if duration < 1e-3:
            return None
        natural = np.clip(2.0 * delta / duration, -self.v_cut, self.v_cut)
        return self._continuing_velocity(q, p_cut, v_fruit, t_cut, requirement, natural, partner)

    def _continuing_velocity(self, q: np.ndarray, p_cut: np.ndarray, v_fruit: np.ndarray, t_cut: float,
                             requirement: CutRequirement, qdot_guess: np.ndarray,
                             partner: Partner | None = None) -> CutState | None:
        """The joint velocity nearest ``qdot_guess`` (weighted by the speed limits) that cuts at ``q``: the
        relative normal speed ``SPEED_MARGIN`` times the least that cuts, the relative velocity within the
        edge-angle limit less ``EDGE_ANGLE_MARGIN_DEG``, the blade turning out of its plane at most
        ``MAX_BLADE_TILT_RATE``, within the cut's speed limits. A convex QP; None when infeasible.

        With a ``partner`` (a fruit the edge meets just before, at the same configuration), the joint
        velocity cuts it too, with the same margins, and leaves room for both cuts' pushes."""
        ninja = self.ninja
        X_WK = ninja.katana_pose(q)
        R_WK = X_WK.rotation().matrix()
        edge_W = R_WK[:, 0]
        n = ninja.num_joints
        prog = MathematicalProgram()
        qdot = prog.NewContinuousVariables(n, "qdot")
        lower, upper = -self.v_cut, self.v_cut
        first = None
        fruits = [(p_cut, v_fruit, requirement)]
        if partner is not None:
            fruits.append((partner.prediction.position_at(t_cut), partner.prediction.velocity_at(t_cut),
                           partner.requirement))
        for index, (centre_W, velocity_W, needs) in enumerate(fruits):
            p_KC = np.array([ninja.blade.edge_x, X_WK.inverse().multiply(centre_W)[1], 0.0])
            jacobian = ninja.point_jacobian(q, p_KC)
            blade_mass = ninja.effective_mass(q, p_KC, edge_W)
            required = needs.min_normal_speed_mps(blade_mass)
            if index == 0:
                first = (p_KC, jacobian, blade_mass, required)
                stop_lower, stop_upper = self._cut_speed_bounds(q, p_KC, edge_W, blade_mass, needs)
            else:
                stop_lower, stop_upper = self._push_bounds(q, p_KC, edge_W, blade_mass, needs)
            lower, upper = np.maximum(lower, stop_lower), np.minimum(upper, stop_upper)
            self._add_cut_constraints(prog, qdot, R_WK.T @ jacobian[3:], R_WK.T @ velocity_W, required, needs)
        tilt_rows = (R_WK.T @ first[1][:3])[:2]
        prog.AddLinearConstraint(tilt_rows, np.full(2, -MAX_BLADE_TILT_RATE), np.full(2, MAX_BLADE_TILT_RATE), qdot)
        if np.any(lower > upper):
            return None
        prog.AddBoundingBoxConstraint(lower, upper, qdot)
        weight = np.diag(1.0 / self.limits.v_limit**2)
        prog.AddQuadraticErrorCost(weight, qdot_guess, qdot)
        result = self._qp_solver.Solve(prog, None, None)
        if not result.is_success():
            return None
        p_KC, jacobian, blade_mass, required = first
        return self._cut_state(q, p_cut, v_fruit, t_cut, requirement, result.GetSolution(qdot), p_KC, jacobian,
                               edge_W, blade_mass, required)

    @staticmethod
    def _add_cut_constraints(prog: MathematicalProgram, qdot, J_K: np.ndarray, v_K: np.ndarray, required: float,
                             requirement: CutRequirement) -> None:
        """Linear constraints on ``qdot`` that cut a fruit moving at ``v_K`` (m/s, K) met by the blade point
        of translational Jacobian ``J_K`` (in K): the relative velocity J_K·q̇ − v_K has a normal component
        at least ``SPEED_MARGIN`` times ``required`` (m/s), and the others within the edge-angle cone less
        its margin."""
        slope = np.tan(np.radians(max(requirement.max_edge_angle_deg - EDGE_ANGLE_MARGIN_DEG, 1.0)))
        prog.AddLinearConstraint(J_K[0:1], [SPEED_MARGIN * required + v_K[0]], [np.inf], qdot)
        for row in (1, 2):
            for sign in (1.0, -1.0):
                prog.AddLinearConstraint((sign * J_K[row] - slope * J_K[0])[None, :], [-np.inf],
                                         [sign * v_K[row] - slope * v_K[0]], qdot)

    def _cut_speed_bounds(self, q: np.ndarray, p_KC: np.ndarray, edge_W: np.ndarray, blade_mass: float,
                          requirement: CutRequirement) -> tuple[np.ndarray, np.ndarray]:
        """Joint velocity bounds (rad/s) for a cut at ``q``: the cut's speed limits, narrowed so the cut's
        impulse on the arm leaves every joint under ``POST_CUT_SPEED_SHARE`` of its limit and so the arm can
        stop after the cut before its position limits.

        A cut that takes work W from a blade–fruit encounter of reduced mass μ pushes the blade back along
        the edge normal by at most √(2·μ·W) (when it takes all the relative motion there is), and the arm's
        joint velocity jumps by minus that times M⁻¹Jᵀn (``NinjaModel.impulse_response``).
        """
        push_lower, push_upper = self._push_bounds(q, p_KC, edge_W, blade_mass, requirement)
        lower, upper = np.maximum(-self.v_cut, push_lower), np.minimum(self.v_cut, push_upper)
        # After the cut the arm decelerates uniformly to rest (``motion.stop_segment``): joint j travels
        # ½·|q̇_j|·T, where T is at most ``longest_stop_s`` whatever the speeds. Towards a position limit, a
        # joint may only be as fast as lets it stop before the limit.
        stop_s = longest_stop_s(self.v_cut, self.limits)
        room_up = np.maximum(self.limits.q_upper - q, 0.0)
        room_down = np.maximum(q - self.limits.q_lower, 0.0)
        return np.maximum(lower, -2.0 * room_down / stop_s), np.minimum(upper, 2.0 * room_up / stop_s)

    def _solve_cut_ik(self, p_cut: np.ndarray, radius_m: float, edge_direction_W: np.ndarray,
                      guess: np.ndarray, start_q: np.ndarray,
                      also: tuple[np.ndarray, float] | None = None) -> np.ndarray | None:
        """A configuration with the cutting edge touching the fruit (centre ``p_cut``, radius ``radius_m``)
        from the side the edge faces, the edge normal near ``edge_direction_W``, as near ``start_q`` as it
        can be; None if none is found.

        The cut state is the moment of first contact, where the cutting rule judges the cut.
        """
        if also is not None and not self._pair_fits_blade(p_cut, radius_m, edge_direction_W, also):
            return None
        ninja = self.ninja
        ik = InverseKinematics(ninja.plant, with_joint_limits=False)
        q = ik.q()
        prog = ik.get_mutable_prog()
        prog.AddBoundingBoxConstraint(ninja.q_lower + JOINT_LIMIT_MARGIN, ninja.q_upper - JOINT_LIMIT_MARGIN, q)
        touch_x = ninja.blade.edge_x + radius_m
        ik.AddPositionConstraint(ninja.world_frame, p_cut, ninja.katana_frame,
                                 [touch_x - TOUCH_TOLERANCE_M, BLADE_REGION_Y_K[0], -PLANE_TOLERANCE_M],
                                 [touch_x + TOUCH_TOLERANCE_M, BLADE_REGION_Y_K[1], PLANE_TOLERANCE_M])
        if also is not None:
            # The partner (``also``: its centre and radius) just met by the edge, in the blade's plane.
            partner_x = ninja.blade.edge_x + also[1]
            ik.AddPositionConstraint(ninja.world_frame, also[0], ninja.katana_frame,
                                     [partner_x - PARTNER_DEPTH_M[1], BLADE_REGION_Y_K[0] + PARTNER_INSET_M,
                                      -PARTNER_PLANE_M],
                                     [partner_x - PARTNER_DEPTH_M[0], BLADE_REGION_Y_K[1] - PARTNER_INSET_M,
                                      PARTNER_PLANE_M])
        ik.AddAngleBetweenVectorsConstraint(ninja.katana_frame, [1.0, 0.0, 0.0], ninja.world_frame,
                                            edge_direction_W, 0.0, np.radians(EDGE_CONE_DEG))
        # A swing's duration grows with each joint's travel over its speed limit: minimise the sum of
        # squared travel times.
        inverse_speed = 1.0 / ninja.v_max
        prog.AddQuadraticErrorCost(np.diag(inverse_speed**2), start_q, q)
        for initial in (guess, self.rest_q):
            prog.SetInitialGuess(q, np.clip(initial, ninja.q_lower, ninja.q_upper))
            result = self._snopt.Solve(prog, None, self._ik_options)
            if result.is_success():
                return result.GetSolution(q)
            if np.allclose(guess, self.rest_q):
                break
        return None

    @staticmethod
    def _pair_fits_blade(p_cut: np.ndarray, radius_m: float, edge_direction_W: np.ndarray,
                         also: tuple[np.ndarray, float]) -> bool:
        """Whether any blade pose could meet the paired cut's position and edge constraints at all
        (``_solve_cut_ik`` with a partner ``also``: its centre, m, W, and radius, m): False rules the solve out
        before it is tried (most paired solves fail, and a failing one costs several times a good one).

        In K the offset d from the fruit's centre to the partner's has its x (along the edge normal) within
        the two touch constraints' window, and its y and z within the blade's span and plane; the edge normal
        x_K lies within ``EDGE_CONE_DEG`` of ``edge_direction_W``, so d·x_K can only take the values between
        |d|·cos(θ ± cone), θ the angle between d and that direction. Necessary conditions only: True says
        nothing of whether the arm reaches."""
        offset = np.asarray(also[0], dtype=float) - np.asarray(p_cut, dtype=float)
        lowest = also[1] - radius_m - PARTNER_DEPTH_M[1] - TOUCH_TOLERANCE_M - PAIR_CHECK_SLACK_M
        highest = also[1] - radius_m - PARTNER_DEPTH_M[0] + TOUCH_TOLERANCE_M + PAIR_CHECK_SLACK_M
        along_blade = BLADE_REGION_Y_K[1] - BLADE_REGION_Y_K[0] - PARTNER_INSET_M
        across_plane = PARTNER_PLANE_M + PLANE_TOLERANCE_M
        farthest = np.sqrt(along_blade**2 + across_plane**2 + max(lowest**2, highest**2)) + PAIR_CHECK_SLACK_M
        distance = float(np.linalg.norm(offset))
        if distance > farthest:
            return False
        if distance < 1e-9:
            return lowest <= 0.0 <= highest
        direction = np.asarray(edge_direction_W, dtype=float)
        angle = float(np.arccos(np.clip(offset @ direction / (distance * np.linalg.norm(direction)), -1.0, 1.0)))
        cone = np.radians(EDGE_CONE_DEG)
        least = distance * np.cos(min(angle + cone, np.pi))
        most = distance * np.cos(max(angle - cone, 0.0))
        return most >= lowest and least <= highest

    def _push_bounds(self, q: np.ndarray, p_KC: np.ndarray, edge_W: np.ndarray, blade_mass: float,
                     requirement: CutRequirement) -> tuple[np.ndarray, np.ndarray]:
        """Joint velocity bounds (rad/s) at ``q`` that keep every joint under ``POST_CUT_SPEED_SHARE`` of its
        limit after the cut's push (see ``_cut_speed_bounds``)."""
        work = IMPULSE_WORK_ALLOWANCE * requirement.cut_energy_j
        impulse = np.sqrt(2.0 * requirement.reduced_mass_kg(blade_mass) * work)
        jump = -impulse * self.ninja.impulse_response(q, p_KC, edge_W)
        after = POST_CUT_SPEED_SHARE * self.ninja.v_max
        return -after - jump, after - jump

    def _cut_velocity(self, q: np.ndarray, p_cut: np.ndarray, v_fruit: np.ndarray, direction: np.ndarray,
                      t_cut: float, requirement: CutRequirement) -> CutState | None:
        """Joint velocity moving the blade point at the fruit along ``direction``, fast enough to cut.

        A small linear programme finds the fastest such joint velocity within the cut's speed limits, the
        blade turning out of its plane by at most ``MAX_BLADE_TILT_RATE`` (rad/s, so that it stays edge
        first through the cut). It is then scaled down to what the cut needs: the relative normal speed
        (blade and fruit together) ``SPEED_MARGIN`` times the least that cuts, or the goal blade speed,
        whichever is higher. Where the fruit's own motion gives little (a tough fruit, a slow fruit near its
        apex) the blade swings faster, up to the fastest. None when the blade cannot move that way at all.
        """
        ninja = self.ninja
        X_WK = ninja.katana_pose(q)
        p_KF = X_WK.inverse().multiply(p_cut)
        p_KC = np.array([ninja.blade.edge_x, p_KF[1], 0.0])
        jacobian = ninja.point_jacobian(q, p_KC)
        R_WK = X_WK.rotation().matrix()
        tilt_rows = (R_WK.T @ jacobian[:3])[:2]
        n = ninja.num_joints
        # Variables x = (q̇, s): maximise the blade speed s with J_v q̇ = s·d, |q̇| within the limits and the
        # blade's out-of-plane turning rate bounded.
        lp = MathematicalProgram()
        x = lp.NewContinuousVariables(n + 1, "qdot_speed")
        lp.AddLinearCost(np.concatenate([np.zeros(n), [-1.0]]), 0.0, x)
        lp.AddLinearEqualityConstraint(np.hstack([jacobian[3:], -direction[:, None]]), np.zeros(3), x)
        lp.AddLinearConstraint(np.hstack([tilt_rows, np.zeros((2, 1))]), np.full(2, -MAX_BLADE_TILT_RATE),
                               np.full(2, MAX_BLADE_TILT_RATE), x)
        edge_W = R_WK[:, 0]
        blade_mass = ninja.effective_mass(q, p_KC, edge_W)
        lower, upper = self._cut_speed_bounds(q, p_KC, edge_W, blade_mass, requirement)
        takes_the_push = not np.any(lower > upper)
        if not takes_the_push:
            # No joint velocity leaves room for the cut's push. Find how fast the blade could go all the
            # same: a cut too slow is refused with both speeds, a cut fast enough for its push.
            lower, upper = -self.v_cut, self.v_cut
        lp.AddBoundingBoxConstraint(np.concatenate([lower, [0.0]]), np.concatenate([upper, [np.inf]]), x)
        result = self._lp_solver.Solve(lp, None, None)
        if not result.is_success() or result.GetSolution(x)[-1] < 1e-3:
            return None
        solution = result.GetSolution(x)
        fastest, qdot_fastest = float(solution[-1]), solution[:n]
        required = requirement.min_normal_speed_mps(blade_mass)
        # v_n(s) = s·(d·x_K) − v_fruit·x_K: the blade speed s that gives the margin over the needed v_n.
        along = float(direction @ edge_W)
        needed = (SPEED_MARGIN * required + float(v_fruit @ edge_W)) / along if along > 1e-3 else np.inf
        speed = min(max(self.target_blade_speed_mps, needed), fastest)
        qdot = qdot_fastest * (speed / fastest)
        cut = self._cut_state(q, p_cut, v_fruit, t_cut, requirement, qdot, p_KC, jacobian, edge_W, blade_mass,
                              required)
        if not takes_the_push and cut.normal_speed_mps >= required:
            self.push_too_hard = True
            return None
        return cut

    @staticmethod
    def _cut_state(q: np.ndarray, p_cut: np.ndarray, v_fruit: np.ndarray, t_cut: float,
                   requirement: CutRequirement, qdot: np.ndarray, p_KC: np.ndarray, jacobian: np.ndarray,
                   edge_W: np.ndarray, blade_mass: float, required: float) -> CutState:
        """The ``CutState`` of joint velocity ``qdot`` at ``q``, with the speeds and angle it gives."""
        blade_velocity = jacobian[3:] @ qdot
        relative = blade_velocity - v_fruit
        normal_speed = float(relative @ edge_W)
        blade_normal = float(blade_velocity @ edge_W)
        cosine = normal_speed / max(np.linalg.norm(relative), 1e-9)
        alone = (0.5 * requirement.reduced_mass_kg(blade_mass) * max(blade_normal, 0.0) ** 2
                 / max(requirement.cut_energy_j, 1e-12))
        return CutState(time_s=t_cut, point_W=p_cut, q=q, qdot=qdot, p_KC=p_KC,
                        blade_speed_mps=float(np.linalg.norm(blade_velocity)), blade_normal_speed_mps=blade_normal,
                        normal_speed_mps=normal_speed, required_normal_speed_mps=required,
                        edge_angle_deg=float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))),
                        blade_mass_kg=blade_mass, blade_alone_ratio=float(alone), relative_velocity_W=relative)
