"""Our planners for many fruit (``ik``, ``kto``): which fruit to cut, in which order, and the swing that does it.

Given every object in view (fruit and bombs, as ``FruitPrediction``s) and the arm's state as it is (position,
velocity, acceleration), a plan

1. lists, for each fruit, cut times along its path best first and, on demand, the cut state at each
   (``fruitninja.planning.intercept``), with the chance it slices and how well its cut point is known
   (``fruitninja.planning.commit``);
2. searches over sequences of cuts (``fruitninja.planning.sequence``): between two cuts the arm either
   swings straight on (a combo) or comes to rest and swings again, from where it stopped or, when that is
   too late, from the next cut's ready pose (where the quickest swing into it starts: the arm gets there
   first, by a cruise where that beats a cubic, and waits there); a swing may also cut fruit it meets on
   its way edge first (a swept cut: two fruit side by side in one stroke, with cut states chosen to meet
   both where they fly close together); every motion keeps the joint limits and
   keeps the blade clear of every fruit it is not cutting and of every bomb
   (``fruitninja.planning.clearance``); a sequence ends at a resting pose clear of everything still in
   flight (a ready pose for a fruit it leaves uncut, the follow-through's end, or a dodge to a safe pose);
3. turns the first swing of the best sequence into a trajectory: ``ik`` plays its quintic segments one
   after another, ``kto`` optimises one B-spline through the same cut states at their cut times
   (``fruitninja.planning.kto``); both are checked against the torque limits by inverse dynamics;
4. commits to it when its first cut point is known well enough; otherwise it waits for a surer prediction
   while a later swing could still reach the cut, and when none could, it first moves the arm to the cut's
   ready pose where there is time to (committing from there, later and surer), else commits at once.

Later swings of the sequence are planned when the arm gets to them (the planner is asked again; see
``SwingPlan.replan_at_s``), so they use the newest predictions; a swing that ends at a ready pose says which
cut it readies for (``ReadyCut``), and the plan made there tries that cut first. What does not depend on the arm's state
(cut states, the motions between them, their blade sweeps) is remembered between plans, keyed by the
predictions' values, so re-planning is quick and gives exactly what planning from scratch would.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from fruitninja.planning.clearance import CLEAR, SAMPLE_SPACING_S, BladeSweep, Clearance, Harm
from fruitninja.planning.commit import CutConfidence, cut_confidence
from fruitninja.planning.intercept import (
    BLADE_REGION_Y_K,
    EDGE_ANGLE_MARGIN_DEG,
    SPEED_MARGIN,
    CutStateSolver,
    Partner,
)
from fruitninja.planning.motion import (
    ArmState,
    MotionLimits,
    Segment,
    chain_trajectory,
    cubic_segment,
    evaluate_quintic,
    evaluate_swing,
    fit_chain,
    move_to_rest,
    natural_end_acceleration,
    ready_pose,
    rest_to_rest_segment,
    shortest_segment,
    stop_segment,
    swing_from_rest,
)
from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.registry import rest_q
from fruitninja.planning.sequence import MIN_CUT_GAP_S, Candidate, Node, SearchResult, Tail, Transition, search
from fruitninja.planning.types import (
    OUT_OF_REACH,
    CutRequirements,
    FruitPrediction,
    PlannedCut,
    PlanRequest,
    ReadyCut,
    SkippedFruit,
    SwingPlan,
)
from fruitninja.scenario import PlannerConfig

MIN_FIRST_CUT_S = 0.1
"""The first cut of a plan lies at least this long after the plan may start moving the arm (s)."""

CUT_TIME_SPACING_S = 0.04
"""Cut times tried for one fruit lie at least this far apart (s)."""

DIRECT_MAX_S = 0.5
"""Between two cuts closer in time than this (s) the arm swings straight on; farther apart it prefers to
come to rest and swing again (straight on is still tried when that fails)."""

WAIT_MARGIN_S = 0.1
"""Waiting for a surer prediction is chosen only while a swing could still start this long (s) after the
next consultation."""

RETARGET_PIECE_S = 0.08
"""A swing bent onto a re-targeted cut state is rebuilt from quintic pieces this long (s) or shorter."""

RETARGET_RECOVERY_S = 0.12
"""A bent swing takes up the arm's tracking error within this time (s)."""

RETARGET_SPEED_CAP = 0.97
"""A bent swing never asks more than this share of the speed limits (the controller's guard cap)..."""

RETARGET_START_SPEED_CAP = 0.95
"""...and starts from at most this share of them."""

FIT_MAX_EXCESS = 1.5
"""A bent swing over its speed or acceleration limits by at most this factor has its knots fitted to keep
them (``motion.fit_chain``); beyond, it is given up (a fit would bend it out of shape, and costs a QP)."""

RETARGET_SPEED_SHARE = 0.95
RETARGET_ACCELERATION_SCALE = 2.0
"""A bent swing may use this share of the speed limits (planned swings use ``velocity_limit_fraction``) and
this multiple of the planning accelerations (torques are checked as for every swing)."""

CONTINUATION_STEP_S = 0.02
CONTINUATION_REACH_M = 0.25
"""A swing under way is continued through a fruit when, carried on at its joint velocity, its blade passes
within CONTINUATION_REACH_M (m) of the fruit within DIRECT_MAX_S (checked every CONTINUATION_STEP_S, s)."""

DODGE_POSES = (
    np.array([0.0, 0.1, 0.0, -1.2, 0.0, 1.6, 0.0]),
    np.array([0.0, 0.1, 0.0, -1.2, 0.0, 0.0, 0.0]),
    np.array([0.0, -0.3, 0.0, -1.2, 0.0, 0.6, 0.0]),
)
"""Resting poses tried, in order, when the blade must get out of the way of falling fruit (rad): home, the
wrist raised (the blade up over the arm's base), and the arm leaning back with the blade upright, clear of
every flight of the launch distribution."""

LOCAL_DODGES = ((1, -0.5), (1, 0.5), (3, -0.5), (3, 0.5), (0, -0.6), (0, 0.6))
"""When neither resting nor any of ``DODGE_POSES`` keeps the blade clear: short moves from where the arm comes to
rest, (joint index, rad), on the shoulder (A2), the elbow (A4) and the base (A1), the joints that move the
blade furthest soonest (a move to a dodge pose, turning the wrist too, takes up to 1.6 s)."""

SWERVE_OFFSET_RAD = 0.6
SWERVES = (tuple(((joint,), (sign * SWERVE_OFFSET_RAD,)) for joint in range(7) for sign in (1.0, -1.0))
           + tuple(((a, b), (sa * SWERVE_OFFSET_RAD, sb * SWERVE_OFFSET_RAD))
                   for a in range(7) for b in range(a + 1, 7) for sa in (1.0, -1.0) for sb in (1.0, -1.0)))
"""When every ending above would meet a fruit or come within a bomb's margin (or none is possible and the
motion under way would), at the start of a plan: moves straight from the arm's state, with no stop first, to
rest SWERVE_OFFSET_RAD from where it is on one joint or two, ((joint indices), (offsets, rad)). An object seen
late (a bomb rising from below into the arm) meets the blade within a few tenths of a second; braking first
leaves the blade where it was for most of that time, and the wrist's own turns (A7 swings the long blade
through its plane) clear it soonest."""

REFERENCE_GRID_RAD = 0.1
"""The resting pose cut states are chosen near is rounded to this grid (rad)."""

READY_CUT_TRIES = 8
"""Cut times of one fruit tried for a ready pose (each costs up to two cut-state solves): a fruit's
best-scoring moments are often the ones already out of reach."""

READY_POSE_TOLERANCE_RAD = 1e-6
"""An arm resting this close (rad, every joint) to a cut's ready pose is at it: the swing from there is the
ready pose's own (a trajectory's end differs from the pose it was made for by rounding only)."""

READY_MARGIN_S = 0.05
"""A ready pose is taken only when the swing from it into the cut could still start this long (s) after the
consultation that plans it (asked for when the arm settles there)."""

MEMO_ENTRIES = 4000
"""Results remembered between plans (cut states, motions, sweeps): the oldest are forgotten first."""

MAX_BUILD_ROUNDS = 3
"""Searches per plan: a first swing that fails the torque check is excluded and the search runs again."""

READY_FIRST_SLACK_S = 0.3
"""A move to a ready pose is made instead of committing to a swing at the last chance only when the arm
settles there at least this long (s) before the cut: a prediction that moves on the way there may ask for
a longer swing from the pose than the one it was chosen for (with 0.25 s, 2 of 100 camera fruit were lost
so)."""

PENDING_MARGIN_S = 1e-3
"""A swing is left pending for the next consultation only when it starts this long (s) after the arm state
that consultation plans from."""

REACHABLE_LATER_TRIES = 4
"""Cut times ``reachable_later`` tries before it answers no (each costs a cut-state solve)."""

PARTNER_REACH_M = 0.3
"""Two fruit whose centres are this close (m) at a cut time fit on the blade's cutting span together: a cut
state for one is also tried with the edge meeting the other (one stroke, two fruit)."""

REASON_ORDER = ("conflict", "time", "tail", "torque", "angle", "reach", "none")
"""Which reason a plan gives for a fruit it cannot cut, when several apply (most telling first)."""


class Memo:
    """A bounded dictionary: the least recently used entries go first."""

    def __init__(self, capacity: int = MEMO_ENTRIES):
        self._data: OrderedDict = OrderedDict()
        self._capacity = capacity

    def get(self, key, make):
        """The value for ``key``, made by ``make()`` when not remembered."""
        if key in self._data:
            self._data.move_to_end(key)
            return self._data[key]
        value = make()
        self._data[key] = value
        if len(self._data) > self._capacity:
            self._data.popitem(last=False)
        return value


def prediction_key(prediction: FruitPrediction) -> tuple:
    """Everything a plan reads of a prediction, as a hashable key."""
    return (prediction.fruit_id, float(prediction.reference_time_s), prediction.position_W.tobytes(),
            prediction.velocity_W.tobytes(), np.asarray(prediction.covariance).tobytes(), float(prediction.radius_m),
            prediction.kind, bool(prediction.is_bomb), bool(prediction.fallen_pieces))


def state_key(state: ArmState) -> tuple:
    """An arm state as a hashable key."""
    return (state.q.tobytes(), state.v.tobytes(), state.a.tobytes())


@dataclass
class _Motion:
    """A way into a cut, before it is checked against the objects in view (those change between plans)."""

    kind: str
    start_s: float
    segments: tuple[Segment, ...]
    stop_segments: int
    swing_start_s: float
    sweep: BladeSweep


@dataclass
class _Ending:
    """A candidate ending: the motion after the last cut and where the blade then rests."""

    start_s: float
    segments: tuple[Segment, ...]
    sweep: BladeSweep
    rest: BladeSweep
    dodges: bool
    # A ready ending: the cut it is for, when the arm settles (s), the blade at rest there until the swing into
    # that fruit starts (the fruit must keep clear of it that long; later the swing cuts it), and that swing
    # (which must keep clear of the others, or the pose is of no use).
    ready_cut: ReadyCut | None = None
    settled_s: float = float("nan")
    waiting: BladeSweep | None = None
    swing: BladeSweep | None = None


class WavePlanner:
    """The planner behind ``ik`` and ``kto``: ``plan(request) -> SwingPlan`` (also callable directly).

    Subclasses say how a swing's segments become a trajectory (``make_trajectory``).
    """

    name = "wave"

    def __init__(self, ninja: NinjaModel, config: PlannerConfig, requirements: CutRequirements):
        self.ninja = ninja
        self.config = config
        self.requirements = requirements
        self.limits = MotionLimits.for_arm(ninja, config.velocity_limit_fraction)
        self.cut_states = CutStateSolver(ninja, self.limits, config.target_blade_speed_mps,
                                         rest_q=rest_q(config))
        self.clearance = Clearance(ninja)
        self.memo = Memo()

    def __call__(self, request: PlanRequest) -> SwingPlan:
        return self.plan(request)

    # ----------------------------------------------------------------------------------------------
    def plan(self, request: PlanRequest) -> SwingPlan:
        """Plan from ``request``: the first swing of the best sequence of cuts (see the module).

        Fails (``success=False``) with the reason for every fruit in ``message`` when no fruit can be cut;
        the plan may then still move the arm (stop it, or dodge), see ``SwingPlan.purpose``.
        """
        started = time.perf_counter()
        problem = PlanningRound(self, request)
        if not problem.fruits and not problem.bombs and self._rests_clear(problem):
            # Only the pieces of fruit just sliced (or about to be) are in view, and the arm comes to rest clear
            # of them.
            message = ("nothing to cut, and the blade rests clear of the falling pieces" if not problem.cut_before_start
                       else f"nothing to cut but {problem.describe(sorted(problem.cut_before_start))}, which the swing "
                            "under way cuts before a new plan could take over; the blade rests clear of the rest")
            plan = SwingPlan(solver=self.name, fruit_id=request.prediction.fruit_id, success=False, solve_time_s=0.0,
                             plan_time_s=request.plan_time_s, purpose="", message=message)
            plan.solve_time_s = time.perf_counter() - started
            return plan
        aimed_at = self.aimed_at_by_under_way(problem)
        for _ in range(MAX_BUILD_ROUNDS):
            found = search(problem, problem.root, problem.fruits, under_way=aimed_at)
            problem.reached = found.reached
            plan = self._make_plan(problem, found)
            if plan is not None:
                break
        else:
            plan = self._plan_without_cuts(problem, problem.tail(problem.root),
                                           "every swing found needed more torque than the arm has")
        if plan.purpose == "stop" and self._on_ready_move(problem) and self._rests_clear(problem):
            plan = self._keep_moving_to_ready(problem, plan)
        elif not plan.success and plan.purpose in ("stop", "dodge"):
            under_way = self._dodge_under_way(problem)
            if under_way is not None and (under_way.clear or not self._ending_harm(problem) < under_way):
                plan = self._keep_dodging(problem, plan)
            elif plan.purpose == "dodge" and aimed_at and self._under_way_keeps_clear(problem, aimed_at):
                plan = self._keep_swinging(problem, plan)
        if aimed_at:
            self._note_strikes_avoided(problem, plan, aimed_at)
        plan.solve_time_s = time.perf_counter() - started
        plan.attempts = problem.attempts
        return plan

    def make_trajectory(self, problem: PlanningRound, start_s: float, segments: list[Segment],
                        cuts: list[Candidate], exact_end: bool = False) -> tuple[object, float, float, str]:
        """The trajectory of a swing made of ``segments`` (from ``start_s``, s) through ``cuts``: the
        trajectory, its start and end (sim time, s; local time 0 at the start), and a note on how it was
        made ("" when as planned). With ``exact_end`` it must come to rest where and when the segments do
        (a ready pose, from which the next plan's swing is the short one it was made for)."""
        raise NotImplementedError

    # ----------------------------------------------------------------------------------------------
    def _make_plan(self, problem: PlanningRound, found: SearchResult) -> SwingPlan | None:
        """The plan for the first swing of the best sequence; None when that swing fails the torque check
        (it is then excluded from the next search)."""
        request = problem.request
        best, ending = found.best, found.ending
        if not best.steps:
            return self._plan_without_cuts(problem, ending, None)
        first = best.steps[0]
        steps = [first]
        for step in best.steps[1:]:
            if step.transition.kind != "direct":
                break
            steps.append(step)
        following = best.steps[len(steps)] if len(steps) < len(best.steps) else None
        segments = list(first.transition.segments)
        start_s = first.transition.start_s
        if problem.start.resting and first.transition.kind == "fresh" and not problem.moves_on:
            # The hold before the swing is the arm waiting where it is: the swing starts after it.
            segments = segments[1:] if segments and _is_hold(segments[0]) else segments
            start_s = first.transition.swing_start_s
        for step in steps[1:]:
            segments.extend(step.transition.segments)
        owners = [first.transition] * (len(segments) - sum(len(s.transition.segments) for s in steps[1:]))
        for step in steps[1:]:
            owners.extend([step.transition] * len(step.transition.segments))
        if following is not None:
            ending_segments = list(following.transition.segments[:following.transition.stop_segments])
            ending_owner = following.transition
        else:
            ending_segments = list(ending.segments) if ending is not None else []
            ending_owner = ending
        segments.extend(ending_segments)
        owners.extend([ending_owner] * len(ending_segments))
        failing = self._torque_failure(segments)
        if failing is not None:
            problem.exclude(owners[failing])
            return None
        cuts = [step.candidate for step in steps]
        # The spline of ``kto`` passes through the swept cut states too, so it sweeps through those fruit
        # as the segments do.
        every_cut = sorted([*cuts, *(c for step in steps for c in step.swept)], key=lambda c: c.time_s)
        ends_ready = (following.transition.kind == "ready" if following is not None
                      else ending is not None and ending.ready_cut is not None)
        trajectory, start_s, end_s, note = self.make_trajectory(problem, start_s, segments, every_cut,
                                                                exact_end=ends_ready)
        plan = SwingPlan(
            solver=self.name, fruit_id=cuts[0].fruit_id, success=True, solve_time_s=0.0,
            plan_time_s=request.plan_time_s, trajectory=trajectory, start_time_s=start_s,
            end_time_s=end_s, predicted_cut_time_s=cuts[0].time_s,
            predicted_cut_point_W=cuts[0].cut.point_W, predicted_blade_speed_mps=cuts[0].cut.blade_speed_mps,
            observed_point_W=cuts[0].fruit.position_at(request.plan_time_s),
            cuts=tuple(problem.planned_cut(c, swept=all(c is not a for a in cuts)) for c in every_cut),
            skipped=problem.skipped(best), cut_point_uncertainty_m=cuts[0].confidence.uncertainty_m,
            blade_alone_ratio=cuts[0].cut.blade_alone_ratio, purpose="swing",
            message="ok" if not note else f"ok ({note})")
        if not problem.start.resting:
            plan.retarget = True
            plan.swing_id = request.swing_id
        if following is not None:
            plan.replan_at_s = plan.end_time_s - problem.replan_lead_s
            if following.transition.kind == "ready":
                plan.ready_cut = problem.ready_cut(best.steps[:len(steps)], following.candidate)
        elif ending is not None and ending.ready_cut is not None:
            plan.replan_at_s = problem.consult_for(ending.settled_s)
            plan.ready_cut = ending.ready_cut
        return self._judge_commitment(problem, plan, cuts[0], first.transition)

    def _judge_commitment(self, problem: PlanningRound, plan: SwingPlan, first: Candidate,
                          transition: Transition) -> SwingPlan:
        """Commit now, wait for a surer prediction, or leave the decision for later (a swing that starts
        after the next consultation is only pending).

        Where waiting at rest would leave the cut out of reach, the arm first moves to the cut's ready pose
        (where the short swing into it starts, ``PlanningRound.ready_tail``) when that keeps the cut within
        reach: the long part of the motion (turning the blade over) is then made before committing, and the
        swing is committed to later, with a surer prediction. A re-plan made on the way there carries the
        move on and is pending while its swing from the pose starts after the next consultation.
        """
        request = problem.request
        if not np.isfinite(request.decide_again_s):
            return plan
        confidence = first.confidence
        if not problem.start.resting:
            # On the way to a ready pose the move carries on, and the swing from the pose is left for later,
            # while that swing starts after the next consultation: when the prediction is unsure, and, with
            # no other fruit in view, when the best plan is that very swing (committing to it now would gain
            # nothing but an older cut point). With others in view it is committed to: the later plans then
            # prefer to keep it (``sequence.UNDER_WAY_BONUS``) instead of weighing the order of cuts afresh
            # (deferred there too, 6 and 5 fewer of the camera waves' 180 fruit were sliced).
            sure_and_alone = transition.kind == "carry" and len(problem.fruits) == 1
            carry = problem.carry_to_ready(first.fruit) if not confidence.fits or sure_and_alone else None
            if carry is not None and carry[1].swing_start_s > request.decide_again_s + PENDING_MARGIN_S:
                return self._carry_on_to_ready(problem, carry[1], carry[0], request.ready_cut)
            previous = request.previous
            # A swing taken over is re-targeted, not committed to again; from a move without cuts (to a
            # ready pose, a stop, a dodge) it is a fresh commitment: when unsure, the arm makes for a ready
            # pose of the cut now best instead (its move's own cut gone out of reach, say), as from rest.
            if transition.kind != "carry" and previous is not None and previous.success:
                return plan
            if not confidence.fits:
                move = self._move_to_ready(problem, first)
                if move is not None:
                    return move
            plan.commit = _commit_reason(confidence)
            return plan
        # Pending only when the next consultation can still change it: a swing starting when (or just as)
        # that consultation's arm state is taken is already under way for it, so it is judged now.
        if plan.start_time_s > request.decide_again_s + PENDING_MARGIN_S:
            if confidence.fits:  # it runs as it is unless a later plan, made on a moved prediction, replaces it
                plan.commit = _commit_reason(confidence)
            else:
                plan.replan_at_s = min(_finite_or(plan.replan_at_s, np.inf),
                                       plan.start_time_s - problem.replan_lead_s)
            return plan
        if confidence.fits:
            plan.commit = _commit_reason(confidence)
            return plan
        if problem.reachable_later(first.fruit, request.decide_again_s):
            wait = self._plan_without_cuts(problem, None, None)
            wait.purpose = "wait"
            wait.fruit_id = first.fruit_id
            wait.observed_point_W = first.fruit.position_at(request.plan_time_s)
            wait.cut_point_uncertainty_m = confidence.uncertainty_m
            wait.message = (f"waiting for a surer prediction of fruit {first.fruit_id} before swinging: "
                            f"{confidence.tightest}")
            wait.replan_at_s = request.plan_time_s
            return wait
        if transition.kind == "ready":
            # The way in leaves at once for the cut's ready pose: go there, and choose the swing from there,
            # surer, when the arm has settled.
            move = self._carry_on_to_ready(problem, transition, first, problem.ready_cut((), first))
            if first.time_s - move.end_time_s >= READY_FIRST_SLACK_S:
                return move
        readied = request.ready_cut is not None and request.ready_cut.fruit_id == first.fruit_id
        if not problem.moves_on and not readied:  # at its ready pose already: the swing is from here
            move = self._move_to_ready(problem, first)
            if move is not None:
                return move
        plan.commit = _commit_reason(confidence)
        return plan

    def _move_to_ready(self, problem: PlanningRound, first: Candidate) -> SwingPlan | None:
        """A move to a ready pose for a cut of ``first``'s fruit (``PlanningRound.ready_tail``) made instead of
        committing to the unsure swing ``first``, when the arm settles there at least ``READY_FIRST_SLACK_S``
        before that cut; None otherwise."""
        ready = problem.ready_tail(problem.root, first.fruit_id)
        if ready is None or ready.ready_cut.time_s - ready.settled_s < READY_FIRST_SLACK_S:
            return None
        move = self._plan_without_cuts(problem, ready, None)
        move.cut_point_uncertainty_m = first.confidence.uncertainty_m
        move.message = (f"moving to a ready pose for fruit {first.fruit_id}'s cut at "
                        f"{ready.ready_cut.time_s:.3f} s before committing to it: {first.confidence.tightest}")
        return move

    def _carry_on_to_ready(self, problem: PlanningRound, transition: Transition, first: Candidate,
                           ready_cut: ReadyCut) -> SwingPlan:
        """The move to the ready pose of ``first`` that ``transition`` makes (carried on, or from rest), up to
        the pose, without the swing from there: that is decided when the arm is closer to it."""
        segments = transition.segments
        # The move, a hold at the pose, then the swing: keep what comes before the hold.
        kept = segments[:next(i for i, segment in enumerate(segments) if _is_hold(segment))]
        settled_s = transition.start_s + float(sum(s.duration for s in kept))
        tail = Tail(start_s=transition.start_s, segments=tuple(kept), conflicts=frozenset(),
                    ready_cut=ready_cut, settled_s=settled_s)
        move = self._plan_without_cuts(problem, tail, None)
        move.cut_point_uncertainty_m = first.confidence.uncertainty_m
        verb = "moving to" if problem.start.resting else "moving on to"
        move.message = (f"{verb} the ready pose for fruit {first.fruit_id}'s cut at {ready_cut.time_s:.3f} s: "
                        f"{first.confidence.tightest}")
        return move

    def _plan_without_cuts(self, problem: PlanningRound, ending: Tail | None, reason: str | None) -> SwingPlan:
        """A plan that cuts nothing: the reasons, and the motion that stops the arm or dodges, if any."""
        request = problem.request
        skipped = problem.skipped(problem.root)
        message = reason or problem.message(skipped)
        # Aimed at no fruit when only bombs (or falling pieces) are in view.
        aimed = request.prediction if not (request.prediction.is_bomb or request.prediction.fallen_pieces) else None
        plan = SwingPlan(solver=self.name, fruit_id=request.prediction.fruit_id, success=False, solve_time_s=0.0,
                         plan_time_s=request.plan_time_s, message=message, skipped=skipped, purpose="",
                         observed_point_W=None if aimed is None else aimed.position_at(request.plan_time_s))
        if skipped:
            plan.fruit_id = skipped[0].fruit_id
            plan.observed_point_W = skipped[0].observed_point_W
        if ending is not None and ending.segments:
            segments = list(ending.segments)
            plan.trajectory = chain_trajectory(segments)
            plan.start_time_s = ending.start_s
            plan.end_time_s = ending.start_s + float(sum(s.duration for s in segments))
            plan.purpose = "dodge" if ending.dodges else "stop"
            if ending.ready_cut is not None:
                plan.purpose = "ready"
                plan.fruit_id, plan.ready_cut = ending.ready_cut.fruit_id, ending.ready_cut
                plan.replan_at_s = problem.consult_for(ending.settled_s)
                plan.message = (f"moving to a ready pose for fruit {ending.ready_cut.fruit_id}'s cut at "
                                f"{ending.ready_cut.time_s:.3f} s ({message})")
            if not problem.start.resting:
                plan.swing_id = request.swing_id
                plan.retarget = True
        previous = request.previous
        if (plan.trajectory is None and not problem.start.resting and previous is not None
                and previous.end_time_s > problem.now_s):
            # Nothing to cut from the arm as it moves: ask again when the swing under way has come to rest,
            # where a swing from rest may reach what is still in view (nothing else need change meanwhile).
            plan.replan_at_s = problem.consult_for(previous.end_time_s)
        return plan

    @staticmethod
    def aimed_at_by_under_way(problem: PlanningRound) -> frozenset[int]:
        """The fruit the swing under way is still to cut (none while the arm rests or moves without cuts)."""
        previous = problem.request.previous
        if previous is None or not previous.success or problem.start.resting:
            return frozenset()
        return frozenset(c.fruit_id for c in previous.cuts if c.time_s > problem.now_s)

    @staticmethod
    def _on_ready_move(problem: PlanningRound) -> bool:
        """Whether the arm is on its way to a ready pose (the motion under way is a move to one)."""
        previous = problem.request.previous
        return (not problem.start.resting and previous is not None and previous.purpose == "ready"
                and previous.trajectory is not None and previous.end_time_s > problem.now_s)

    def _keep_moving_to_ready(self, problem: PlanningRound, stop: SwingPlan) -> SwingPlan:
        """Instead of ``stop`` (nothing found to cut from the arm as it moves), the move under way to a ready
        pose carries on, its pose clear of everything in view: from there, when the arm has come to rest, a
        plan on sharper predictions may reach the fruit it was made for (stopped half-way, the arm is
        ready for nothing)."""
        plan = self._carry_on(problem, stop, f"the move to the ready pose carries on ({stop.message})")
        plan.replan_at_s = problem.consult_for(problem.request.previous.end_time_s)
        return plan

    def _sweep_of(self, plan: SwingPlan, from_s: float) -> tuple[BladeSweep, np.ndarray]:
        """The blade along ``plan``'s trajectory from sim time ``from_s`` (s) to its end, and the joint
        positions (rad) it ends at."""
        duration = plan.end_time_s - plan.start_time_s
        local = np.append(np.arange(max(from_s - plan.start_time_s, 0.0), duration, SAMPLE_SPACING_S), duration)
        q = plan.trajectory.vector_values(local).T
        rotations, origins = self.ninja.katana_poses(q)
        return BladeSweep(plan.start_time_s + local, rotations, origins), q[-1]

    def struck_under_way(self, problem: PlanningRound, aimed_at: frozenset[int]
                         ) -> tuple[BladeSweep | None, list[FruitPrediction], set[int]]:
        """The rest of the motion under way (None when the arm is not moving on a plan), the objects in view it
        is predicted to strike and the ids of those it meets, see ``_note_strikes_avoided``."""
        previous = problem.request.previous
        if previous is None or previous.trajectory is None or previous.end_time_s <= problem.now_s:
            return None, [], set()
        under_way, _ = self._sweep_of(previous, problem.now_s)
        others = self._not_aimed_at(problem, aimed_at)
        touched = {o.fruit_id for o in others if np.any(self.clearance.gaps(under_way, o) <= 0.0)}
        struck = [o for o in others
                  if o.fruit_id in touched or (o.is_bomb and self.clearance.collides(under_way, o))]
        return under_way, struck, touched

    @staticmethod
    def _not_aimed_at(problem: PlanningRound, aimed_at: frozenset[int]) -> list[FruitPrediction]:
        """The objects in view that the swing under way is not to cut (``aimed_at``: the ids it is), falling
        pieces left out. A fruit tracked twice (or again under a new id) is met where the swing aims: that is
        its cut, so a prediction one of its cuts aims at is left out too."""
        upcoming = [c for c in problem.request.previous.cuts if c.time_s > problem.now_s]
        return [o for o in problem.objects
                if o.fruit_id not in aimed_at and not o.fallen_pieces
                and (o.is_bomb or not any(c.aims_at(o) for c in upcoming))]

    def _under_way_keeps_clear(self, problem: PlanningRound, aimed_at: frozenset[int]) -> bool:
        """Whether the rest of the swing under way, still to cut the fruit ``aimed_at`` (ids), keeps the blade
        outside the margin of every other object in view."""
        under_way, _ = self._sweep_of(problem.request.previous, problem.now_s)
        return not any(self.clearance.collides(under_way, o) for o in self._not_aimed_at(problem, aimed_at))

    def _note_strikes_avoided(self, problem: PlanningRound, plan: SwingPlan, aimed_at: frozenset[int]) -> None:
        """Record in ``plan`` (``under_way_strikes``) the objects in view that the rest of the swing under way
        is predicted to strike (its blade meeting a fruit, not just passing within the margin; a fruit passing
        where one of its cuts aims is taken for that cut's fruit; a bomb within its margin, since touching
        one ends the round) and that ``plan``'s own motion cuts or does not touch: such a swing is not carried
        on in place of ``plan`` (a fruit rising into it would be bumped and knock the arm past its speed
        limits, see ``system``)."""
        if plan.trajectory is None:
            return
        under_way, struck, touched = self.struck_under_way(problem, aimed_at)
        if not struck:
            return
        own, _ = self._sweep_of(plan, plan.start_time_s)
        cut = {c.fruit_id for c in plan.cuts}
        avoided = tuple(sorted(o.fruit_id for o in struck
                               if o.fruit_id in cut or not np.any(self.clearance.gaps(own, o) <= 0.0)))
        if avoided:
            plan.under_way_strikes = avoided
            motion = {"swing": "new swing", "ready": "move to a ready pose"}.get(plan.purpose, plan.purpose)
            cutting = sum(i in cut for i in avoided)
            verb = "cuts" if cutting == len(avoided) else "keeps off" if not cutting else "cuts or keeps off"
            strikes = "strike" if touched.issuperset(avoided) else "strike or pass too close to"
            plan.message = (f"the swing under way would {strikes} {problem.describe(list(avoided))}, which this "
                            f"{motion} {verb} ({plan.message})")

    def _dodge_under_way(self, problem: PlanningRound) -> Harm | None:
        """How the rest of the dodge under way, and the pose it ends at, come to the objects in view (``CLEAR``
        when the blade keeps clear of all of them); None when the arm is not dodging."""
        previous = problem.request.previous
        if (problem.start.resting or previous is None or previous.purpose != "dodge" or previous.trajectory is None
                or previous.end_time_s <= problem.now_s):
            return None
        sweep, end_q = self._sweep_of(previous, problem.now_s)
        sweeps = [sweep, BladeSweep.resting(self.ninja, end_q, previous.end_time_s)]
        too_close = frozenset(o.fruit_id for o in problem.objects
                              if any(self.clearance.collides(sweep, o) for sweep in sweeps))
        return self.clearance.harm(sweeps, problem.objects, too_close) if too_close else CLEAR

    @staticmethod
    def _ending_harm(problem: PlanningRound) -> Harm:
        """The harm of the ending a plan that cuts nothing takes from the arm's state (``CLEAR`` when clear, or
        when there is none)."""
        ending = problem.tail(problem.root)
        return CLEAR if ending is None else ending.harm

    def _keep_dodging(self, problem: PlanningRound, dodge: SwingPlan) -> SwingPlan:
        """Instead of ``dodge`` (a new stop or dodge: nothing found to cut), the dodge under way carries on: it
        is still clear of everything in view, or none of the new endings does less harm. Each new dodge
        starts by braking the arm: re-planned at every frame, the arm would brake and start again and never
        get out of the way, and a fruit rising into it would knock the wrist past its speed limit."""
        return self._carry_on(problem, dodge, f"the dodge under way carries on ({dodge.message})")

    def _keep_swinging(self, problem: PlanningRound, dodge: SwingPlan) -> SwingPlan:
        """Instead of ``dodge`` (nothing found to cut), the swing under way carries on to its cuts: it keeps
        clear of everything in view but the fruit it is to cut. A fruit whose cut is too near for a new swing
        to reach is in the way of every new ending (the blade is on its way to it); dodging it would give up a
        cut about to be made, and a combo's cuts after it. (The planner system carries the swing on while its
        next cut still aims at its fruit.)"""
        return self._carry_on(problem, dodge, f"the swing under way carries on to its cuts, clear of everything "
                                              f"else in view ({dodge.message})")

    def _carry_on(self, problem: PlanningRound, replaced: SwingPlan, message: str) -> SwingPlan:
        """A plan with no motion of its own, in place of ``replaced`` (its reasons kept): the motion under way
        runs on."""
        return SwingPlan(solver=self.name, fruit_id=replaced.fruit_id, success=False, solve_time_s=0.0,
                         plan_time_s=problem.request.plan_time_s, skipped=replaced.skipped, purpose="",
                         observed_point_W=replaced.observed_point_W, message=message)

    def _rests_clear(self, problem: PlanningRound) -> bool:
        """Whether the arm, left to the motion it is in, comes to rest clear of every object in view."""
        request = problem.request
        rest_q = problem.start.q if request.rest_q is None else np.asarray(request.rest_q, dtype=float)
        previous = request.previous
        rest_s = max(problem.now_s, previous.end_time_s if previous is not None and previous.trajectory is not None
                     else problem.now_s)
        sweep = BladeSweep.resting(self.ninja, rest_q, rest_s)
        return not any(self.clearance.collides(sweep, o) for o in problem.objects)

    def _torque_failure(self, segments: list[Segment]) -> int | None:
        """Index of the first segment whose planned torques exceed the limits (None when all keep them)."""
        for index, segment in enumerate(segments):
            if not self.limits.segment_torques_ok(self.ninja, segment):
                return index
        return None


class PlanningRound:
    """One plan's view of the world (implements ``SequenceProblem``): the objects in view, the arm's start,
    and the reasons noted for fruit that cannot be reached. Remembered results live in the planner's memo."""

    def __init__(self, planner: WavePlanner, request: PlanRequest):
        self.planner = planner
        self.request = request
        previous = request.previous
        # A fruit the swing under way cuts before this plan can take over is cut whatever this plan does: it is
        # no object to keep the blade off (every way on from a blade that has just cut it would meet it).
        self.cut_before_start = frozenset(
            c.fruit_id for c in (previous.cuts if previous is not None and previous.success else ())
            if request.plan_time_s < c.time_s <= request.earliest_start_s)
        self.objects = [o for o in request.objects if o.fruit_id not in self.cut_before_start]
        self.fruits = [o for o in self.objects if not o.is_bomb and not o.fallen_pieces]
        self.bombs = {o.fruit_id for o in self.objects if o.is_bomb}
        q = np.asarray(request.start_q, dtype=float)
        zeros = np.zeros_like(q)
        self.start = ArmState(q, zeros if request.start_v is None else np.asarray(request.start_v, dtype=float),
                              zeros if request.start_a is None else np.asarray(request.start_a, dtype=float))
        if self.start.resting:
            self.start = ArmState.at_rest(q)
        # The arm may rest at the start only for a moment of a motion under way (a stop on the way to a dodge
        # pose): a swing planned from there must hold it there, not leave it to that motion until it starts.
        self.moves_on = (previous is not None and previous.trajectory is not None
                         and previous.start_time_s <= request.earliest_start_s < previous.end_time_s - 1e-9)
        self.now_s = float(request.earliest_start_s)
        self.root = Node(steps=(), cut=frozenset(), state=self.start, time_s=self.now_s, value=0.0)
        self.root_key = ("start", self.now_s, state_key(self.start))
        # Cut states are chosen near where the arm rests (now, or at the end of the swing it is in): its
        # swings stay in one family of configurations. Rounded, so they are remembered across plans.
        rest = self.start.q if request.rest_q is None else np.asarray(request.rest_q, dtype=float)
        self.reference_q = np.round(rest / REFERENCE_GRID_RAD) * REFERENCE_GRID_RAD
        period = request.decide_again_s - request.earliest_start_s if np.isfinite(request.decide_again_s) else 0.0
        self.replan_lead_s = (request.earliest_start_s - request.plan_time_s) + period
        self.notes: dict[int, dict[str, str]] = {}
        self.speed_shortfall: dict[int, tuple[float, float]] = {}
        self.speed_ok: set[int] = set()
        self.excluded: set[int] = set()
        self.reached: frozenset[int] = frozenset()
        self.attempts = 0
        self._keys = {o.fruit_id: prediction_key(o) for o in self.objects}
        self._by_id = {o.fruit_id: o for o in self.objects}
        ready, previous = request.ready_cut, request.previous
        self._ready_key = None if ready is None else (
            ready.fruit_id, round(ready.time_s * 1000.0), np.asarray(ready.reference_q, dtype=float).tobytes(),
            ready.partner_id, None if previous is None else round(previous.end_time_s * 1000.0))

    # --- SequenceProblem --------------------------------------------------------------------------
    def options(self, node: Node, fruit: FruitPrediction) -> Iterator[Candidate]:
        """Cuts of ``fruit`` worth trying after ``node``, best first.

        While the arm moves (after a cut, or a plan taken over mid-swing) the first option continues the
        swing through the fruit (a combo). Then the fruit's best cut times, with cut states chosen near
        where the arm comes to rest after ``node``; at each, when another fruit not yet cut is then within
        ``PARTNER_REACH_M``, first a cut state whose swing meets that fruit too (a paired cut).
        """
        first = not node.steps
        if first:
            kept = self._kept(fruit)
            if kept is not None:
                yield kept
            readied = self._readied(fruit)
            if readied is not None:
                yield readied
        if not first or not self.start.resting:
            continuation = self._continuation(node, fruit)
            if continuation is not None:
                yield continuation
        yield from self._cuts_at(node, fruit, self._ranked_times(fruit))

    def alternatives(self, node: Node, fruit: FruitPrediction, around_s: float, gap_s: float) -> Iterator[Candidate]:
        """Cuts of ``fruit`` after ``node`` at its cut times at least ``gap_s`` (s) from ``around_s`` (s), nearest
        first (of two as near, the better-scoring), each time's paired cut first as in ``options``."""
        times = [t for t in self._ranked_times(fruit) if abs(t - around_s) >= gap_s - 1e-9]
        yield from self._cuts_at(node, fruit, sorted(times, key=lambda t: round(abs(t - around_s), 6)))

    def _cuts_at(self, node: Node, fruit: FruitPrediction, times: list[float]) -> Iterator[Candidate]:
        """At each of ``times`` (s) in turn that a cut after ``node`` may take, the cut of ``fruit`` whose swing
        also meets the fruit then beside it (a paired cut), when one is, then its own swing; cut states chosen
        near where the arm comes to rest after ``node``."""
        first = not node.steps
        reference = self._rest_after(node)
        earliest = node.time_s + (MIN_FIRST_CUT_S if first else MIN_CUT_GAP_S)
        for time_s in times:
            if time_s < earliest - 1e-9:
                continue
            partner = self._partner(node, fruit, time_s)
            if partner is not None:
                paired = self.paired_candidate(fruit, partner, time_s, reference)
                if paired is not None:
                    yield paired
            candidate = self.candidate(fruit, time_s, reference, record=first)
            if candidate is not None:
                yield candidate

    def _partner(self, node: Node, fruit: FruitPrediction, time_s: float) -> FruitPrediction | None:
        """The fruit nearest ``fruit`` at ``time_s`` (s) that ``node`` has not cut, when near enough for the
        blade to meet both in one stroke (``PARTNER_REACH_M``); None otherwise."""
        here = fruit.position_at(time_s)
        best, best_distance = None, PARTNER_REACH_M
        for other in self.fruits:
            if other.fruit_id == fruit.fruit_id or other.fruit_id in node.cut:
                continue
            distance = float(np.linalg.norm(other.position_at(time_s) - here))
            if distance <= best_distance:
                best, best_distance = other, distance
        return best

    def paired_candidate(self, fruit: FruitPrediction, partner: FruitPrediction, time_s: float,
                         reference_q: np.ndarray) -> Candidate | None:
        """The cut of ``fruit`` at ``time_s`` whose swing meets ``partner`` just before (memo); None when no
        such cut state cuts ``fruit`` (whether the swing also cuts ``partner`` is judged along each motion
        into it: a swept cut)."""
        key = (self._keys[fruit.fruit_id], self._keys[partner.fruit_id], round(time_s * 1000.0),
               reference_q.tobytes())
        found = self.planner.memo.get(("paired", key), lambda: self._make_candidate(
            fruit, time_s, key, lambda requirement: self.planner.cut_states.solve(
                fruit, requirement, time_s, reference_q,
                partner=Partner(partner, self.planner.requirements.for_prediction(partner)))))
        candidate = self._take(fruit, found, record=False)
        return None if candidate is None else replace(candidate, variant="paired", partner_id=partner.fruit_id)

    def candidate(self, fruit: FruitPrediction, time_s: float, reference_q: np.ndarray,
                  record: bool = True) -> Candidate | None:
        """The cut of ``fruit`` at ``time_s`` with its configuration near ``reference_q`` (memo); None when
        it cannot slice (the reason is noted when ``record``)."""
        key = (self._keys[fruit.fruit_id], round(time_s * 1000.0), reference_q.tobytes())
        found = self.planner.memo.get(("cut", key), lambda: self._make_candidate(
            fruit, time_s, key, lambda requirement: self.planner.cut_states.solve(fruit, requirement, time_s,
                                                                                   reference_q)))
        return self._take(fruit, found, record)

    def _take(self, fruit: FruitPrediction, found: tuple, record: bool) -> Candidate | None:
        candidate, category, text, speeds = found
        self.attempts += 1
        if candidate is not None:
            self.speed_ok.add(fruit.fruit_id)
        elif record:
            self.note(fruit.fruit_id, category, text)
            if speeds is not None:
                best = self.speed_shortfall.get(fruit.fruit_id)
                if best is None or speeds[0] > best[0]:
                    self.speed_shortfall[fruit.fruit_id] = speeds
        return candidate

    def _kept(self, fruit: FruitPrediction) -> Candidate | None:
        """The previous plan's cut of ``fruit``, still to come, for the fruit as now predicted (memo)."""
        previous = self.request.previous
        if previous is None:
            return None
        planned = [c for c in previous.cuts if c.fruit_id == fruit.fruit_id and c.q is not None
                   and c.time_s >= self.now_s + MIN_CUT_GAP_S]
        if not planned:
            return None
        cut = planned[0]
        key = ("keep", self._keys[fruit.fruit_id], round(cut.time_s * 1000.0), cut.q.tobytes(), cut.qdot.tobytes())
        return self._take(fruit, self.planner.memo.get(key, lambda: self._make_candidate(
            fruit, cut.time_s, key, lambda requirement: self.planner.cut_states.keep(
                fruit, requirement, cut.time_s, cut.q, cut.qdot))), record=False)

    def _readied(self, fruit: FruitPrediction) -> Candidate | None:
        """The cut of ``fruit`` the arm's resting pose was readied for (``PlanRequest.ready_cut``), solved as
        the plan that chose the pose solved it (near the same reference, so the same cut state: its swing
        from the pose is the short one that pose was made for); None when there is none, it is too soon
        now, or its partner fruit is no longer in view.

        Tried before the fruit's best-scoring cut times: one of those out of reach would otherwise rule out
        this one as "a little earlier, about as long a swing" (``sequence.extend``)."""
        ready = self.request.ready_cut
        if ready is None or ready.fruit_id != fruit.fruit_id or ready.time_s < self.now_s + MIN_FIRST_CUT_S:
            return None
        reference = np.asarray(ready.reference_q, dtype=float)
        if ready.partner_id is None:
            return self.candidate(fruit, ready.time_s, reference, record=False)
        partner = self._by_id.get(ready.partner_id)
        if partner is None or partner.is_bomb:
            return None
        return self.paired_candidate(fruit, partner, ready.time_s, reference)

    def ready_cut(self, steps: tuple, candidate: Candidate) -> ReadyCut:
        """The ``ReadyCut`` of ``candidate`` when it is cut after ``steps`` (from a ready pose)."""
        node = Node(steps=tuple(steps), cut=frozenset(), state=self.start, time_s=self.now_s, value=0.0)
        return ReadyCut(fruit_id=candidate.fruit_id, time_s=candidate.time_s, reference_q=self._rest_after(node),
                        partner_id=candidate.partner_id if candidate.variant == "paired" else None)

    def _continuation(self, node: Node, fruit: FruitPrediction) -> Candidate | None:
        """The cut of ``fruit`` on the way of the swing the arm is in after ``node`` (memo); None when the
        blade does not come near the fruit soon enough, or no cut state continues the swing there."""
        origin = node.last.state if node.steps else self.start
        origin_key = node.last.key if node.steps else self.root_key
        key = ("continue", origin_key, self._keys[fruit.fruit_id])
        return self._take(fruit, self.planner.memo.get(key, lambda: self._make_continuation(
            origin, node.time_s, fruit, key)), record=False)

    def _make_continuation(self, origin: ArmState, origin_s: float, fruit: FruitPrediction, key: tuple):
        planner = self.planner
        ninja = planner.ninja
        gaps = np.arange(MIN_CUT_GAP_S, DIRECT_MAX_S + 1e-9, CONTINUATION_STEP_S)
        times = origin_s + gaps
        times = times[times <= self.request.latest_cut_s]
        if len(times) == 0:
            return None, "", "", None
        q_ahead = np.clip(origin.q + np.outer(times - origin_s, origin.v), planner.limits.q_lower,
                          planner.limits.q_upper)
        R, p = ninja.katana_poses(q_ahead)
        centres_K = np.einsum("nji,nj->ni", R, fruit.position_at(times) - p)
        blade = ninja.blade
        along = np.clip(centres_K[:, 1], *BLADE_REGION_Y_K)
        distance = np.linalg.norm(np.column_stack([centres_K[:, 0] - (blade.edge_x + fruit.radius_m),
                                                   centres_K[:, 1] - along, centres_K[:, 2]]), axis=1)
        best = int(np.argmin(distance))
        if distance[best] > CONTINUATION_REACH_M:
            return None, "", "", None
        time_s = float(np.round(times[best] / 0.001) * 0.001)
        return self._make_candidate(fruit, time_s, (*key, round(time_s * 1000.0)), lambda requirement: (
            planner.cut_states.solve_continuing(fruit, requirement, time_s, origin.q, origin.v, origin_s)))

    def _rest_after(self, node: Node) -> np.ndarray:
        """Where the arm comes to rest after ``node`` (rounded to ``REFERENCE_GRID_RAD``): cut states of the
        swing after it are chosen near there."""
        if not node.steps:
            return self.reference_q
        stop = self._stop(node)
        rest = stop.end.q if stop is not None else node.last.cut.q
        return np.round(rest / REFERENCE_GRID_RAD) * REFERENCE_GRID_RAD

    def transitions(self, node: Node, candidate: Candidate) -> list[Transition]:
        """Feasible, not excluded ways from ``node`` into ``candidate``, preferred first, with their conflicts."""
        from_key = self.root_key if not node.steps else node.last.key
        # From the start, a move under way to a ready pose is a way in too (``_carry``): its cut is in the key.
        key = ("motion", from_key, candidate.key, self._ready_key if not node.steps else None)
        motions = self.planner.memo.get(key, lambda: self._make_motions(node, candidate))
        if not motions and not node.steps:
            self.note(candidate.fruit_id, "time", "too little time left to swing to it")
        result = [t for index, motion in enumerate(motions)
                  if (t := self._checked(node, candidate, (*key, index), motion)) is not None]
        if motions and not node.steps and self.start.resting and all(t.conflicts for t in result):
            # A fresh swing is in time but not clear (the fruit rises through the resting blade before its
            # cut on the way down, say: resting edge up): leave at once for the cut's ready pose and wait
            # there instead. Made only then, as it is of no use when the fresh swing is clear.
            early = self.planner.memo.get((*key, "leave-now"), lambda: self._ready_motion(node, candidate, None))
            checked = None if early is None else self._checked(node, candidate, (*key, "leave-now"), early)
            if checked is not None:
                result.append(checked)
        return result

    def _checked(self, node: Node, candidate: Candidate, key: tuple, motion: _Motion) -> Transition | None:
        """``motion`` into ``candidate`` after ``node`` with its conflicts and swept cuts (memo, under
        ``key``); None when it is excluded or strikes the candidate's fruit before the cut."""
        if id(motion.segments) in self.excluded:
            return None
        strikes = self.planner.memo.get((*key, "early"), lambda: (
            self.planner.clearance.strikes_target_early(motion.sweep, candidate.fruit, candidate.time_s)))
        if strikes:
            if not node.steps:
                self.note(candidate.fruit_id, "conflict", "every swing found would strike it before the cut")
            return None
        ignore = {candidate.fruit_id} | ({node.last.fruit_id} if node.steps else set())
        conflicts = self._conflicts_of(key, motion.sweep, ignore)
        swept = self._swept_cuts(key, motion.sweep, conflicts)
        return Transition(kind=motion.kind, start_s=motion.start_s, segments=motion.segments,
                          stop_segments=motion.stop_segments, swing_start_s=motion.swing_start_s,
                          conflicts=conflicts - {c.fruit_id for c in swept}, sweep=motion.sweep, swept=swept)

    def _swept_cuts(self, key: tuple, sweep: BladeSweep, conflicts: frozenset[int]) -> tuple[Candidate, ...]:
        """The fruit among ``conflicts`` that the blade, moving along ``sweep``, cuts on its way (memo)."""
        found = []
        for fruit in self.fruits:
            if fruit.fruit_id in conflicts:
                swept = self.planner.memo.get(("swept", key, self._keys[fruit.fruit_id]),
                                              lambda f=fruit: self._make_swept(sweep, f))
                if swept is not None:
                    found.append(swept)
        return tuple(found)

    def _make_swept(self, sweep: BladeSweep, fruit: FruitPrediction) -> Candidate | None:
        """The cut of ``fruit`` where the blade moving along ``sweep`` first touches it, when that touch is
        edge first with the margins a planned cut keeps (speed ``SPEED_MARGIN`` times the least that cuts,
        the edge angle ``EDGE_ANGLE_MARGIN_DEG`` inside the limit) and its cut point is known well enough;
        None otherwise (the touch would be a bump)."""
        planner = self.planner
        touch = sweep.first_touch(planner.clearance.gaps(sweep, fruit))
        if touch is None:
            return None
        time_s, q, v = touch
        requirement = planner.requirements.for_prediction(fruit)
        cut = planner.cut_states.swept(fruit, requirement, time_s, q, v)
        if (cut is None or cut.speed_ratio < SPEED_MARGIN
                or cut.edge_angle_deg > requirement.max_edge_angle_deg - EDGE_ANGLE_MARGIN_DEG):
            return None
        candidate, *_ = self._make_candidate(fruit, time_s, ("swept", self._keys[fruit.fruit_id], time_s),
                                             lambda _: cut)
        return candidate if candidate is not None and candidate.confidence.fits else None

    def carry_to_ready(self, fruit: FruitPrediction) -> tuple[Candidate, Transition] | None:
        """While the arm moves to the ready pose made for a cut of ``fruit`` (``PlanRequest.ready_cut``): that
        cut and the transition that carries the move on into it, when it keeps clear of everything (None
        otherwise)."""
        ready = self.request.ready_cut
        if ready is None or ready.fruit_id != fruit.fruit_id or self.start.resting:
            return None
        candidate = self._readied(fruit)
        if candidate is None:
            return None
        for transition in self.transitions(self.root, candidate):
            if transition.kind == "carry" and not transition.conflicts:
                return candidate, transition
        return None

    def ready_tail(self, node: Node, fruit_id: int | None = None) -> Tail | None:
        """The first move after ``node`` to a ready pose (for ``fruit_id``, or any fruit ``node`` leaves
        uncut; the soonest cut first) that keeps the blade clear of every object on the way, at rest there,
        while it waits and in the swing from there; None when there is none."""
        from_key = self.root_key if not node.steps else node.last.key
        ignore = set(node.cut)
        for ending, key in self._ready_endings(node, from_key):
            if id(ending.segments) in self.excluded:
                continue
            target = ending.ready_cut.fruit_id
            if fruit_id is not None and target != fruit_id:
                continue
            others = {o.fruit_id for o in self.objects if o.fruit_id != target}
            conflicts = (self._conflicts_of(("ready-move", *key), ending.sweep, ignore)
                         | self._conflicts_of(("ready-rest", *key), ending.rest, ignore | {target}, resting=True)
                         | self._conflicts_of(("ready-wait", *key), ending.waiting, ignore | others, resting=True)
                         | self._conflicts_of(("ready-swing", *key), ending.swing, ignore | {target}))
            strikes = self.planner.memo.get(("ready-early", *key), lambda e=ending: (
                self.planner.clearance.strikes_target_early(e.swing, self._by_id[e.ready_cut.fruit_id],
                                                            e.ready_cut.time_s)))
            if not conflicts and not strikes:
                return Tail(start_s=ending.start_s, segments=ending.segments, conflicts=conflicts,
                            ready_cut=ending.ready_cut, settled_s=ending.settled_s)
        return None

    def tail(self, node: Node) -> Tail | None:
        """The first ending of ``node`` clear of every object it does not cut: when it leaves fruit uncut, a
        move to a ready pose for one of them (the soonest cut first, see ``_make_ready_endings``); then its
        follow-through, else a dodge to a safe pose.

        For the empty sequence, the least harmful ending when none is clear (the arm must do something: see
        ``clearance.Harm``; a tie keeps the first), unless it would meet a fruit or come within a bomb's
        margin: then a swerve (``SWERVES``, the first clear one), else the least harmful of all. With no
        ending within the limits at all (a swing under way at speed), a swerve only where the motion under
        way would strike an object (``WavePlanner.struck_under_way``), else None. For a sequence of cuts,
        None when none is clear. A ready ending is never taken with conflicts.
        """
        ready = self.ready_tail(node)
        if ready is not None:
            return ready
        from_key = self.root_key if not node.steps else node.last.key
        ignore = set(node.cut)
        best = None
        for index in range(1 + len(DODGE_POSES) + len(LOCAL_DODGES)):
            ending = self.planner.memo.get(("ending", from_key, index), lambda i=index: self._make_ending(node, i))
            if ending is None or id(ending.segments) in self.excluded:
                continue
            conflicts = (self._conflicts_of(("ending", from_key, index), ending.sweep, ignore)
                         | self._conflicts_of(("rest", from_key, index), ending.rest, ignore, resting=True))
            if not conflicts:
                return Tail(start_s=ending.start_s, segments=ending.segments, conflicts=conflicts,
                            dodges=ending.dodges)
            harm = self.planner.clearance.harm([ending.sweep, ending.rest], self.objects, conflicts)
            if best is None or harm < best.harm:
                best = Tail(start_s=ending.start_s, segments=ending.segments, conflicts=conflicts,
                            dodges=ending.dodges, harm=harm)
        if not node.steps:
            if best is None:
                # No way to bring the arm to rest within the limits (a swing under way at speed): it is left to
                # that swing, unless the swing would strike something.
                _, struck, _ = self.planner.struck_under_way(self, self.planner.aimed_at_by_under_way(self))
                return self._swerve(None) if struck else None
            return self._swerve(best) if best.harm.strikes else best
        if best is None:
            self.note(node.last.fruit_id, "tail", "after cutting it the arm cannot come to rest within its limits")
        else:
            self.note(node.last.fruit_id, "tail", "after cutting it no resting pose keeps the blade clear of "
                      + self.describe(sorted(best.conflicts)))
        return None

    def note(self, fruit_id: int, category: str, text: str) -> None:
        """Remember the first reason of each kind why ``fruit_id`` could not be reached."""
        self.notes.setdefault(fruit_id, {}).setdefault(category, text)

    def describe(self, object_ids: list[int]) -> str:
        """Objects in words: "fruit 3", "fruit 1 and the bomb 4"."""
        words = [f"the bomb {i}" if i in self.bombs else f"fruit {i}" for i in object_ids]
        return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]

    # --- what the planner reports -------------------------------------------------------------------
    def exclude(self, owner: Transition | Tail | None) -> None:
        """Leave a motion (a transition or an ending) out of the next search: it failed a later check."""
        if owner is not None:
            self.excluded.add(id(owner.segments))

    def planned_cut(self, candidate: Candidate, swept: bool = False) -> PlannedCut:
        """What the plan reports of one cut. A swept cut (one the swing makes on its way to another) has no
        cut state of its own to keep: a re-plan finds it again along the swing."""
        cut = candidate.cut
        return PlannedCut(fruit_id=candidate.fruit_id, time_s=cut.time_s, point_W=cut.point_W,
                          blade_speed_mps=cut.blade_speed_mps, blade_normal_speed_mps=cut.blade_normal_speed_mps,
                          normal_speed_mps=cut.normal_speed_mps,
                          required_normal_speed_mps=cut.required_normal_speed_mps,
                          blade_alone_ratio=cut.blade_alone_ratio, edge_angle_deg=cut.edge_angle_deg,
                          cut_point_uncertainty_m=candidate.confidence.uncertainty_m,
                          fits_tolerance=candidate.confidence.fits,
                          observed_point_W=candidate.fruit.position_at(self.request.plan_time_s),
                          q=None if swept else cut.q.copy(), qdot=None if swept else cut.qdot.copy())

    def skipped(self, best: Node) -> tuple[SkippedFruit, ...]:
        """Every fruit in view that ``best`` does not cut, with the reason."""
        return tuple(SkippedFruit(fruit_id=f.fruit_id, reason=self.reason(f.fruit_id, best),
                                  observed_point_W=f.position_at(self.request.plan_time_s))
                     for f in self.fruits if f.fruit_id not in best.cut)

    def reason(self, fruit_id: int, best: Node) -> str:
        """Why ``best`` does not cut ``fruit_id``, in words."""
        if fruit_id in self.speed_shortfall and fruit_id not in self.speed_ok:
            reach, need = self.speed_shortfall[fruit_id]
            return (f"needs {need:.1f} m/s along the edge normal; this arm reaches {reach:.1f} m/s at the "
                    "best cut point")
        if fruit_id in self.reached and best.steps:
            others = self.describe([step.candidate.fruit_id for step in best.steps])
            return f"left uncut: no order of swings reaches it as well as {others}, cut instead"
        notes = self.notes.get(fruit_id, {})
        for category in REASON_ORDER:
            if category in notes:
                if category == "time" and fruit_id in self.speed_shortfall:
                    # A tough fruit: the cut times fast enough come too soon, the others are too slow.
                    reach, need = self.speed_shortfall[fruit_id]
                    return (f"{notes[category]} where a cut is fast enough; elsewhere it needs {need:.1f} m/s "
                            f"along the edge normal and this arm reaches {reach:.1f} m/s")
                return notes[category]
        return OUT_OF_REACH

    @staticmethod
    def message(skipped: tuple[SkippedFruit, ...]) -> str:
        """A failed plan's message: the reason for each fruit ("fruit 3: …; fruit 4: …")."""
        if not skipped:
            return "no fruit in view"
        if len(skipped) == 1:
            return skipped[0].reason
        return "; ".join(f"fruit {s.fruit_id}: {s.reason}" for s in skipped)

    def reachable_later(self, fruit: FruitPrediction, start_after_s: float) -> bool:
        """Whether ``fruit`` can still be cut by a swing from the resting arm starting ``WAIT_MARGIN_S`` after
        ``start_after_s`` (a surer prediction may ask for a slightly longer swing).

        Cut times are tried best first, up to ``REACHABLE_LATER_TRIES``; a cut that only a swing starting
        sooner reaches rules out the cut times before it too (they leave even less time), so a fruit whose
        best moments are on its way up is still found reachable on its way down.
        """
        tried = 0
        latest_start = start_after_s + WAIT_MARGIN_S
        too_soon_until = -np.inf
        reference = self._rest_after(self.root)
        for time_s in self._ranked_times(fruit):
            if time_s < latest_start + MIN_FIRST_CUT_S or time_s <= too_soon_until:
                continue
            candidate = self.candidate(fruit, time_s, reference, record=False)
            if candidate is None:
                continue
            transitions = self.transitions(self.root, candidate)
            for transition in transitions:
                if _departure_s(transition) >= latest_start and not transition.conflicts:
                    return True
            if all(_departure_s(t) < latest_start for t in transitions):
                too_soon_until = max(too_soon_until, time_s)
            tried += 1
            if tried >= REACHABLE_LATER_TRIES:
                break
        return False

    # --- making things (remembered in the planner's memo) -------------------------------------------
    def _ranked_times(self, fruit: FruitPrediction) -> list[float]:
        planner = self.planner
        requirement = planner.requirements.for_prediction(fruit)
        earliest = self.now_s + MIN_FIRST_CUT_S
        key = ("times", self._keys[fruit.fruit_id], round(earliest * 100.0), round(self.request.latest_cut_s * 100))

        def make() -> list[float]:
            times, scores = planner.cut_states.score_cut_times(fruit, requirement, earliest, self.request.latest_cut_s)
            ranked: list[float] = []
            for i in np.argsort(scores, kind="stable"):
                if all(abs(times[i] - t) >= CUT_TIME_SPACING_S - 1e-9 for t in ranked):
                    ranked.append(float(times[i]))
            return ranked

        ranked = planner.memo.get(key, make)
        if not ranked:
            self.note(fruit.fruit_id, "none", OUT_OF_REACH)
        return ranked

    def _make_candidate(self, fruit: FruitPrediction, time_s: float, key: tuple, solve):
        """A ``Candidate`` from ``solve(requirement) -> CutState | None``, or None with the reason why not:
        (candidate, reason category, reason, (reached, needed) normal speeds when too slow)."""
        planner = self.planner
        requirement = planner.requirements.for_prediction(fruit)
        planner.cut_states.push_too_hard = False
        cut = solve(requirement)
        if cut is None:
            if planner.cut_states.push_too_hard:
                return (None, "reach", f"its cut ({requirement.cut_energy_j:.0f} J) would push the arm past its "
                        "speed limits", None)
            return None, "reach", "no arm configuration puts the blade on its path", None
        if cut.normal_speed_mps < cut.required_normal_speed_mps:
            return None, "speed", "", (cut.normal_speed_mps, cut.required_normal_speed_mps)
        if cut.edge_angle_deg > requirement.max_edge_angle_deg:
            return (None, "angle", f"the blade cannot meet it edge first (edge angle {cut.edge_angle_deg:.0f}°)",
                    None)
        at_cut = ArmState(cut.q, cut.qdot, np.zeros_like(cut.q))
        if stop_segment(at_cut, planner.limits, keep_acceleration=False) is None:
            return None, "tail", "after cutting it the arm could not come to rest within its limits", None
        confidence = cut_confidence(planner.ninja, fruit, cut, requirement.max_edge_angle_deg)
        speed_chance = min(1.0, 0.6 + 0.4 * (cut.speed_ratio - 1.0) / (SPEED_MARGIN - 1.0))
        angle_chance = 1.0 if cut.edge_angle_deg <= requirement.max_edge_angle_deg - EDGE_ANGLE_MARGIN_DEG else 0.8
        chance = speed_chance * angle_chance * (1.0 if confidence.fits else 0.9)
        return Candidate(fruit=fruit, cut=cut, confidence=confidence, chance=chance, key=key), "", "", None

    def _make_motions(self, node: Node, candidate: Candidate) -> list[_Motion]:
        limits = self.planner.limits
        motions = []
        if not node.steps and self.start.resting:
            approach = self._approach(self.start.q, candidate)
            duration = sum(s.duration for s in approach) if approach is not None else np.inf
            if candidate.time_s - duration >= self.now_s - 1e-9:
                swing_start = candidate.time_s - duration
                segments = (Segment.hold(self.start.q, swing_start - self.now_s), *approach)
                motions.append(self._motion("fresh", self.now_s, segments, 0, swing_start))
            return motions
        origin = self.start if not node.steps else node.last.state
        start_s = node.time_s
        gap = candidate.time_s - start_s
        cut = candidate.cut
        if not node.steps:
            retarget = self._retarget(candidate)
            if retarget is not None:
                motions.append(retarget)
            carry = self._carry(candidate)
            if carry is not None:
                motions.append(carry)
        direct = None
        if gap > 1e-3:
            if node.steps:
                segment = cubic_segment(origin.q, origin.v, cut.q, cut.qdot, gap)
            else:
                # Taking over a motion under way: continue from its acceleration too.
                arrival = natural_end_acceleration(origin.q, origin.v, cut.q, cut.qdot, gap)
                segment = Segment.between(origin, ArmState(cut.q, cut.qdot, arrival), gap)
            if limits.segment_ok(segment):
                direct = self._motion("direct", start_s, (segment,), 0, start_s)
        fresh = None
        stop = self._stop(node)
        if stop is not None:
            approach = self._approach(stop.end.q, candidate)
            if approach is not None:
                used = stop.duration + sum(s.duration for s in approach)
                if used <= gap + 1e-9:
                    hold = Segment.hold(stop.end.q, gap - used)
                    fresh = self._motion("fresh", start_s, (stop, hold, *approach), 1, start_s + stop.duration
                                         + hold.duration)
        # By way of the ready pose only where no fresh swing is in time: it takes as long unless a cruise helps.
        ready = self._ready_motion(node, candidate, stop) if node.steps and fresh is None else None
        preferred = [direct, fresh, ready] if gap <= DIRECT_MAX_S else [fresh, ready, direct]
        return motions + [m for m in preferred if m is not None]

    def _ready_geometry(self, candidate: Candidate) -> tuple[np.ndarray, Segment] | None:
        """The ready pose of ``candidate`` and the swing from it into the cut (``motion.ready_pose``; memo)."""
        return self.planner.memo.get(("ready-pose", candidate.key), lambda: ready_pose(
            candidate.cut.q, candidate.cut.qdot, self.planner.limits))

    def _move_to_rest(self, q0: np.ndarray, q1: np.ndarray) -> tuple[Segment, ...] | None:
        """The quickest move from rest at ``q0`` to rest at ``q1`` (``motion.move_to_rest``; memo)."""
        return self.planner.memo.get(("move", q0.tobytes(), q1.tobytes()), lambda: move_to_rest(
            q0, q1, self.planner.limits))

    def _ready_motion(self, node: Node, candidate: Candidate, stop: Segment | None) -> _Motion | None:
        """From ``node`` into ``candidate`` by way of its ready pose: the follow-through of ``node``'s cut
        (``stop``; None from the resting arm at the start), the quickest move to the ready pose at once, a
        hold there, and the short swing from it into the cut.

        After a cut: the same time as a fresh swing's backswing when the move is a cubic, but a cruise
        (``motion.cruise_segments``) makes the long moves (turning the blade over for a falling fruit) a
        quarter quicker; and the arm waits at the ready pose, not where it stopped, so the plan made when it
        gets there (the swing runs to the ready pose, see ``ReadyCut``) swings in as late as it can. From
        rest: the blade leaves at once instead of waiting where it rests. None when any part leaves the
        limits or it does not fit in the time to the cut (or, from rest, the arm is at the pose already)."""
        if (stop is None and node.steps) or candidate.variant not in ("swing", "paired"):
            return None
        ready = self._ready_geometry(candidate)
        if ready is None:
            return None
        pose, swing = ready
        lead = () if stop is None else (stop,)
        from_q = self.start.q if stop is None else stop.end.q
        if stop is None and np.allclose(pose, from_q, rtol=0.0, atol=READY_POSE_TOLERANCE_RAD):
            return None
        move = self._move_to_rest(from_q, pose)
        if move is None:
            return None
        used = sum(s.duration for s in (*lead, *move)) + swing.duration
        gap = candidate.time_s - node.time_s
        if used > gap + 1e-9:
            return None
        hold = Segment.hold(pose, gap - used)
        return self._motion("ready", node.time_s, (*lead, *move, hold, swing), len(lead) + len(move),
                            candidate.time_s - swing.duration)

    def _bent_limits(self) -> tuple[np.ndarray, MotionLimits, MotionLimits]:
        """The arm's start speed (rad/s) within RETARGET_START_SPEED_CAP of the speed limits, and the limits of a
        swing under way bent onto another course. A swing under way already runs close to the planning limits,
        and bending it adds a little: it may use RETARGET_SPEED_SHARE of the speed limits and
        RETARGET_ACCELERATION_SCALE times the accelerations; its first piece, which takes the tracking error
        up, may also keep a little more than the speed the arm starts with, within RETARGET_SPEED_CAP."""
        v_max = self.planner.ninja.v_max
        start_v = np.clip(self.start.v, -RETARGET_START_SPEED_CAP * v_max, RETARGET_START_SPEED_CAP * v_max)
        limits = self.planner.limits
        bent = replace(limits, v_limit=np.maximum(limits.v_limit, RETARGET_SPEED_SHARE * v_max),
                       a_limit=RETARGET_ACCELERATION_SCALE * limits.a_limit)
        first_piece = replace(bent, v_limit=np.minimum(np.maximum(bent.v_limit, 1.1 * np.abs(start_v)),
                                                       RETARGET_SPEED_CAP * v_max))
        return start_v, bent, first_piece

    def _carry(self, candidate: Candidate) -> _Motion | None:
        """The move under way to a ready pose (the previous plan's, ``PlanRequest.ready_cut``) carried on to its
        end, a hold there, and the swing from it into ``candidate``, the cut that pose was made for: a re-plan
        made while the arm gets to its ready pose keeps going there. None when there is no such move, the
        candidate is another cut, or the rest of the move leaves the limits (checked as a bent swing's)."""
        previous, ready = self.request.previous, self.request.ready_cut
        if (previous is None or previous.trajectory is None or ready is None or self.start.resting
                or ready.fruit_id != candidate.fruit_id or abs(ready.time_s - candidate.time_s) > 1e-6
                or previous.end_time_s <= self.now_s + 1e-6):
            return None

        def old_state(t: float) -> ArmState:
            return ArmState(*evaluate_swing(previous, self.start.q, t))

        end = old_state(previous.end_time_s)
        approach = self._approach(end.q, candidate)
        if approach is None:
            return None
        remaining = previous.end_time_s - self.now_s
        hold_s = candidate.time_s - previous.end_time_s - sum(s.duration for s in approach)
        if hold_s < -1e-9:
            return None
        # The arm's tracking error now is taken up within RETARGET_RECOVERY_S, as a bent swing takes it up.
        first = old_state(self.now_s)
        start_v, bent, first_piece = self._bent_limits()
        zero = np.zeros_like(first.q)
        recovery_s = min(RETARGET_RECOVERY_S, remaining)
        recovery = Segment.between(ArmState(self.start.q - first.q, start_v - first.v, zero),
                                   ArmState(zero, zero, zero), recovery_s)
        pieces = max(1, int(np.ceil(remaining / RETARGET_PIECE_S)))
        local = np.unique(np.concatenate([np.linspace(0.0, remaining, pieces + 1), [recovery_s]]))
        rq, rv, ra = evaluate_quintic(recovery.coefficients, np.minimum(local, recovery_s))
        after = local >= recovery_s
        rq[after], rv[after], ra[after] = 0.0, 0.0, 0.0
        states = []
        for index, t in enumerate(local):
            old = old_state(self.now_s + t)
            states.append(ArmState(old.q + rq[index], old.v + rv[index], old.a + ra[index]))
        states[-1] = ArmState.at_rest(end.q)
        carried = tuple(Segment.between(a, b, local[i + 1] - local[i])
                        for i, (a, b) in enumerate(zip(states[:-1], states[1:], strict=True)))
        if not first_piece.segment_ok(carried[0]) or not all(bent.segment_ok(s) for s in carried[1:]):
            return None
        segments = (*carried, Segment.hold(end.q, max(hold_s, 0.0)), *approach)
        return self._motion("carry", self.now_s, segments, 0, candidate.time_s - sum(s.duration for s in approach))

    def _retarget(self, candidate: Candidate) -> _Motion | None:
        """The swing under way (the previous plan's) bent onto ``candidate``: the old trajectory plus a
        quintic correction that starts from the gap between the arm and the old trajectory now and ends at
        the gap between the candidate's cut state and the old trajectory at the cut time. The arm keeps the
        motion it is in (no stop, no new approach), which is what re-targets a swing when a prediction
        moves; None when there is no such swing, the cut comes after it, or the bent swing leaves the
        limits."""
        previous = self.request.previous
        if previous is None or previous.trajectory is None or not previous.success:
            return None
        gap = candidate.time_s - self.now_s
        if gap < MIN_CUT_GAP_S or candidate.time_s >= previous.end_time_s:
            return None

        def old_state(t: float) -> ArmState:
            return ArmState(*evaluate_swing(previous, self.start.q, t))

        first, last = old_state(self.now_s), old_state(candidate.time_s)
        zero = np.zeros_like(first.q)
        # The arm's predicted state (its tracking error carried forward) can run past the speeds the
        # controller's guard lets it have, and accelerates hard to take the error up: the bent swing starts
        # from its position, its speed within the cap, and the old swing's acceleration.
        start_v, bent, first_piece = self._bent_limits()
        start = ArmState(self.start.q, start_v, first.a)
        # The arm's tracking error now is taken up in two parts: its speed error dies out within
        # RETARGET_RECOVERY_S (moving it on by half that error times the time, as a uniform slow-down would),
        # and the position error left then is spread, with the change of cut state, over the way to the cut.
        recovery_s = min(RETARGET_RECOVERY_S, gap)
        speed_error = start.v - first.v
        offset = start.q - first.q + 0.5 * recovery_s * speed_error
        recovery = Segment.between(ArmState(-0.5 * recovery_s * speed_error, speed_error, zero),
                                   ArmState(zero, zero, zero), recovery_s)
        change = Segment.between(ArmState(zero, zero, zero),
                                 ArmState(candidate.cut.q - last.q - offset, candidate.cut.qdot - last.v, zero), gap)
        pieces = max(2, int(np.ceil(gap / RETARGET_PIECE_S)))
        times = np.unique(np.concatenate([np.linspace(0.0, gap, pieces + 1), [recovery_s]]))
        dq, dv, da = evaluate_quintic(change.coefficients, times)
        rq, rv, ra = evaluate_quintic(recovery.coefficients, np.minimum(times, recovery_s))
        after = times >= recovery_s
        rq[after], rv[after], ra[after] = 0.0, 0.0, 0.0
        dq = dq + offset
        states = []
        for index, local in enumerate(times):
            old = old_state(self.now_s + local)
            states.append(ArmState(old.q + dq[index] + rq[index], old.v + dv[index] + rv[index],
                                   old.a + da[index] + ra[index]))
        states[0] = start
        states[-1] = ArmState(candidate.cut.q, candidate.cut.qdot, states[-1].a)
        segments = tuple(Segment.between(a, b, times[i + 1] - times[i])
                         for i, (a, b) in enumerate(zip(states[:-1], states[1:], strict=True)))
        # The torques are checked after the search, as for every swing.
        worst = max([first_piece.excess(segments[0]), *(bent.excess(s) for s in segments[1:])])
        if worst > 1.0 + 1e-9:
            # The quintic correction overshoots a limit somewhere: when by a little, bend its knots just enough
            # that it does not.
            segments = fit_chain(states, np.diff(times), bent, first_piece) if worst <= FIT_MAX_EXCESS else None
            if segments is None:
                return None
        return self._motion("direct", self.now_s, segments, 0, self.now_s)

    def _swerve(self, best: Tail | None) -> Tail | None:
        """The first of ``SWERVES`` from the arm's state that keeps the blade clear of every object in view,
        else the least harmful of them and ``best`` (the least harmful ending of ``tail``)."""
        for index in range(len(SWERVES)):
            ending = self.planner.memo.get(("swerve", self.root_key, index), lambda i=index: self._make_swerve(i))
            if ending is None or id(ending.segments) in self.excluded:
                continue
            conflicts = (self._conflicts_of(("swerve", self.root_key, index), ending.sweep, set())
                         | self._conflicts_of(("swerve-rest", self.root_key, index), ending.rest, set(), resting=True))
            tail = Tail(start_s=ending.start_s, segments=ending.segments, conflicts=conflicts, dodges=True)
            if not conflicts:
                return tail
            harm = self.planner.clearance.harm([ending.sweep, ending.rest], self.objects, conflicts)
            if best is None or harm < best.harm:
                best = replace(tail, harm=harm)
        return best

    def _make_swerve(self, index: int) -> _Ending | None:
        """Swerve ``index`` (``SWERVES``) from the arm's state at the plan's start; None when the target is the
        start itself (a joint at its limit) or no move within the limits reaches it."""
        limits = self.planner.limits
        joints, offsets = SWERVES[index]
        pose = self.start.q.copy()
        for joint, offset in zip(joints, offsets, strict=True):
            pose[joint] = np.clip(pose[joint] + offset, limits.q_lower[joint], limits.q_upper[joint])
        if np.allclose(pose, self.start.q, atol=1e-3):
            return None
        # From a swing under way, near the planning limits, as the first piece of a bent swing may.
        start_v, _, swerving = self._bent_limits()
        start = ArmState(self.start.q, start_v, self.start.a)
        move = shortest_segment(start, pose, np.zeros_like(pose), swerving, end_acceleration=np.zeros_like(pose))
        if move is None:
            return None
        ninja = self.planner.ninja
        return _Ending(self.now_s, (move,), BladeSweep.along(ninja, self.now_s, [move]),
                       BladeSweep.resting(ninja, pose, self.now_s + move.duration), True)

    def _stop(self, node: Node) -> Segment | None:
        """How the arm comes to rest after ``node``: the follow-through of its last cut (a uniform
        deceleration), or for the start a stop that continues from the arm's acceleration (memo)."""
        if not node.steps:
            return self.planner.memo.get(("stop", self.root_key), lambda: stop_segment(self.start,
                                                                                       self.planner.limits))
        last = node.last
        return self.planner.memo.get(("stop", last.key), lambda: stop_segment(
            last.state, self.planner.limits, keep_acceleration=False))

    def _approach(self, rest_q: np.ndarray, candidate: Candidate) -> tuple[Segment, ...] | None:
        """The quickest swing from rest at ``rest_q`` into ``candidate`` (memo): from its ready pose, the
        uniform acceleration into the cut (``_ready_geometry``); elsewhere ``motion.swing_from_rest``."""

        def make() -> tuple[Segment, ...] | None:
            ready = self._ready_geometry(candidate) if candidate.variant in ("swing", "paired") else None
            if ready is not None and np.allclose(ready[0], rest_q, rtol=0.0, atol=READY_POSE_TOLERANCE_RAD):
                return (ready[1],)
            return swing_from_rest(rest_q, candidate.cut.q, candidate.cut.qdot, self.planner.limits)

        return self.planner.memo.get(("approach", rest_q.tobytes(), candidate.key), make)

    def _motion(self, kind: str, start_s: float, segments: tuple[Segment, ...], stops: int,
                swing_start_s: float) -> _Motion:
        sweep = BladeSweep.along(self.planner.ninja, start_s, list(segments))
        return _Motion(kind, start_s, segments, stops, swing_start_s, sweep)

    def _make_ending(self, node: Node, index: int) -> _Ending | None:
        """Ending ``index`` of ``node``: 0 rests where the follow-through (or stop) ends, 0 < k ≤ 3 then moves to
        ``DODGE_POSES[k - 1]``, k > 3 makes the short move ``LOCAL_DODGES[k - 4]``; None when that ending is not
        possible."""
        planner, limits = self.planner, self.planner.limits
        ninja = planner.ninja
        origin = self.start if not node.steps else node.last.state
        start_s = node.time_s
        stop = self._stop(node) if not origin.resting else None
        if stop is None and not origin.resting:
            return None
        first = (stop,) if stop is not None else ()
        rest_q = stop.end.q if stop is not None else origin.q
        stop_s = start_s + sum(s.duration for s in first)
        if index == 0:
            return _Ending(start_s, first, BladeSweep.along(ninja, start_s, list(first)),
                           BladeSweep.resting(ninja, rest_q, stop_s), False)
        if index <= len(DODGE_POSES):
            pose = DODGE_POSES[index - 1]
        else:
            joint, offset = LOCAL_DODGES[index - 1 - len(DODGE_POSES)]
            pose = rest_q.copy()
            pose[joint] = np.clip(pose[joint] + offset, limits.q_lower[joint], limits.q_upper[joint])
        move = None if np.allclose(pose, rest_q, atol=1e-3) else rest_to_rest_segment(rest_q, pose, limits)
        if move is None:
            return None
        segments = (*first, move)
        return _Ending(start_s, segments, BladeSweep.along(ninja, start_s, list(segments)),
                       BladeSweep.resting(ninja, pose, stop_s + move.duration), True)

    def _ready_endings(self, node: Node, from_key: tuple) -> list[tuple[_Ending, tuple]]:
        """The ready endings of ``node`` for the fruit it leaves uncut, soonest cut first, each with its memo
        key."""
        found = []
        for fruit in self.fruits:
            if fruit.fruit_id in node.cut:
                continue
            # The ready pose is chosen for the consultation when the arm settles: its lead is part of the key.
            key = (from_key, self._keys[fruit.fruit_id], round(self.replan_lead_s * 1000.0))
            endings = self.planner.memo.get(("ready", *key), lambda f=fruit: self._make_ready_endings(node, f))
            found.extend((ending, (*key, index)) for index, ending in enumerate(endings))
        return sorted(found, key=lambda item: item[0].ready_cut.time_s)

    def _make_ready_endings(self, node: Node, fruit: FruitPrediction) -> tuple[_Ending, ...]:
        """After ``node``'s follow-through (or the stop), moves to rest at a ready pose for ``fruit``: where the
        quickest swing into one of its cuts starts (``motion.ready_pose``), so that the plan made when the arm
        settles there reaches it with that short swing.

        A falling fruit must meet an edge turned up, and turning the blade over is the wrist's slowest
        motion: made while the arm is free anyway (and as a cruise where that is quicker), it no longer
        stands between the next plan and the cut. The cut states are chosen near where the arm rests after
        ``node``; the plan made at the pose solves the same one first (``ReadyCut``). One ending for each
        of the best-scoring cut times (up to ``READY_CUT_TRIES`` tried) whose swing from the pose starts
        ``READY_MARGIN_S`` after that plan can move the arm; whether the blade keeps clear of everything on
        the way, at rest and in that swing is judged by ``tail``.
        """
        planner = self.planner
        ninja = planner.ninja
        origin = self.start if not node.steps else node.last.state
        stop = self._stop(node) if not origin.resting else None
        if stop is None and not origin.resting:
            return ()
        first = (stop,) if stop is not None else ()
        rest_q = stop.end.q if stop is not None else origin.q
        stop_s = node.time_s + sum(s.duration for s in first)
        reference = self._rest_after(node)
        endings = []
        tried = 0
        for time_s in self._ranked_times(fruit):
            if time_s < stop_s + self.replan_lead_s + MIN_FIRST_CUT_S + READY_MARGIN_S:
                continue
            if tried >= READY_CUT_TRIES:
                break
            tried += 1
            candidate = self.candidate(fruit, time_s, reference, record=False)
            ready = self._ready_geometry(candidate) if candidate is not None else None
            if ready is None or np.allclose(ready[0], rest_q, atol=1e-3):
                continue
            pose = ready[0]
            move = self._move_to_rest(rest_q, pose)
            approach = self._approach(pose, candidate)
            if move is None or approach is None:
                continue
            settled_s = stop_s + sum(s.duration for s in move)
            swing_start_s = time_s - sum(s.duration for s in approach)
            ready_by_s = settled_s + self.replan_lead_s + READY_MARGIN_S
            if swing_start_s < ready_by_s or time_s < ready_by_s + MIN_FIRST_CUT_S:
                continue
            segments = (*first, *move)
            endings.append(_Ending(
                node.time_s, segments, BladeSweep.along(ninja, node.time_s, list(segments)),
                BladeSweep.resting(ninja, pose, settled_s), False,
                ready_cut=ReadyCut(fruit_id=fruit.fruit_id, time_s=time_s, reference_q=reference),
                settled_s=settled_s, waiting=BladeSweep.resting(ninja, pose, settled_s, swing_start_s - settled_s),
                swing=BladeSweep.along(ninja, swing_start_s, list(approach))))
        return tuple(endings)

    def consult_for(self, state_s: float) -> float:
        """The sim time (s) to consult the planner so that the plan it makes starts from the arm's state at
        ``state_s`` (s)."""
        return state_s - (self.request.earliest_start_s - self.request.plan_time_s)

    def _conflicts_of(self, key: tuple, sweep: BladeSweep, ignore: set[int], resting: bool = False) -> frozenset[int]:
        """Ids of the objects (not in ``ignore``) that the blade comes too close to along ``sweep``; the
        pieces of fruit just sliced only when the blade rests (a swing passes them as it passes its own
        cut's)."""
        clearance = self.planner.clearance
        found = set()
        for obj in self.objects:
            if obj.fruit_id in ignore or len(sweep.times) == 0 or (obj.fallen_pieces and not resting):
                continue
            hit = self.planner.memo.get(("clear", key, self._keys[obj.fruit_id]),
                                        lambda o=obj: clearance.collides(sweep, o))
            if hit:
                found.add(obj.fruit_id)
        return frozenset(found)


class ChainPlanner(WavePlanner):
    """``ik``: inverse kinematics for each cut state, a chain of quintic segments through them."""

    name = "ik"

    def make_trajectory(self, problem: PlanningRound, start_s: float, segments: list[Segment],
                        cuts: list[Candidate], exact_end: bool = False) -> tuple[object, float, float, str]:
        """The segments played one after another (the search checked them; they end where they end)."""
        return chain_trajectory(segments), start_s, start_s + float(sum(s.duration for s in segments)), ""


def _commit_reason(confidence: CutConfidence) -> str:
    """Why a swing is committed to (``SwingPlan.commit``): its cut point is known well enough, or it is the
    last chance (waiting longer would leave the cut out of reach)."""
    if confidence.fits:
        return f"sure enough: {confidence.tightest}"
    return f"last chance (waiting longer would leave the cut out of reach): {confidence.tightest}"


def _departure_s(transition: Transition) -> float:
    """When (sim time, s) a transition from the resting arm moves it: a fresh swing after its hold, a move
    by way of a ready pose at once."""
    return transition.swing_start_s if transition.kind == "fresh" else transition.start_s


def _is_hold(segment: Segment) -> bool:
    return not np.any(segment.coefficients[1:])


def _finite_or(value: float, default: float) -> float:
    return value if np.isfinite(value) else default
