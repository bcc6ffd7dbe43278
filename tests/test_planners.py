"""Our planners (ik, kto): trajectories within the iiwa 7 limits that put the edge on the fruit in time."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from fruitninja.cutting import cut_requirements
from fruitninja.launcher import plan_launches, sample_launches
from fruitninja.planning.motion import ArmState
from fruitninja.planning.registry import make_planner
from fruitninja.planning.system import evaluate_swing
from fruitninja.planning.types import FruitPrediction, PlanRequest
from fruitninja.planning.wave import PlanningRound
from tests.conftest import oracle_scenario

SEEDS = range(6)


def _request(ninja, seed: int, text: str = "") -> PlanRequest:
    p0 = ninja.katana_pose(ninja.home_q).translation()
    if not text:
        scenario = oracle_scenario()
        (launch,) = sample_launches(scenario.launch, 1, p0, np.random.default_rng(seed))
        prediction = launch.prediction(scenario.fruit.radius_m)
    else:  # the fruit an episode of this seed launches, with its kind
        (launch,) = plan_launches(dataclasses.replace(oracle_scenario(text), seed=seed), p0)
        prediction = launch.prediction()
    return PlanRequest(prediction=prediction, start_q=ninja.home_q,
                       earliest_start_s=0.1, plan_time_s=0.0, latest_cut_s=3.7)


def _planner(ninja, name: str, text: str = ""):
    scenario = oracle_scenario(text)
    return make_planner(name, ninja, scenario.planner, cut_requirements(scenario))


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_swing_stays_within_joint_position_and_velocity_limits(ninja, solver):
    plan_swing = _planner(ninja, solver)
    for seed in SEEDS:
        request = _request(ninja, seed)
        plan = plan_swing(request)
        assert plan.success, (seed, plan.message)
        assert plan.start_time_s >= request.earliest_start_s
        times = np.linspace(plan.start_time_s - 0.05, plan.end_time_s + 0.05, 400)
        states = [evaluate_swing(plan, ninja.home_q, t) for t in times]
        q = np.array([s[0] for s in states])
        v = np.array([s[1] for s in states])
        assert np.all(q >= ninja.q_lower) and np.all(q <= ninja.q_upper), seed
        assert np.all(np.abs(v) <= ninja.v_max), (seed, np.max(np.abs(v) / ninja.v_max))
        np.testing.assert_allclose(q[0], ninja.home_q, atol=1e-9)


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_edge_meets_the_predicted_fruit_at_the_cut_time(ninja, solver):
    plan_swing = _planner(ninja, solver)
    blade = ninja.blade
    for seed in SEEDS:
        request = _request(ninja, seed)
        plan = plan_swing(request)
        q_cut = evaluate_swing(plan, ninja.home_q, plan.predicted_cut_time_s)[0]
        centre_W = request.prediction.position_at(plan.predicted_cut_time_s)
        centre_K = ninja.katana_pose(q_cut).inverse().multiply(centre_W)
        # The fruit touches the cutting edge (x_K = edge + r), in the blade's plane, along the blade.
        assert abs(centre_K[0] - (blade.edge_x + request.prediction.radius_m)) < 0.01, (seed, centre_K)
        assert abs(centre_K[2]) < 0.015 and blade.y_min < centre_K[1] < blade.y_max, (seed, centre_K)
        np.testing.assert_allclose(plan.predicted_cut_point_W, centre_W)


def test_planner_without_a_reachable_intercept_says_so(ninja):
    far_away = FruitPrediction(fruit_id=3, reference_time_s=0.0, position_W=np.array([5.0, 5.0, -3.0]),
                               velocity_W=np.array([0.0, 0.0, 8.0]))
    request = PlanRequest(prediction=far_away, start_q=ninja.home_q, earliest_start_s=0.1, plan_time_s=0.0,
                          latest_cut_s=3.7)
    for solver in ("ik", "kto"):
        plan = _planner(ninja, solver)(request)
        assert not plan.success and plan.trajectory is None
        assert "reach" in plan.message
        # With no trajectory the arm holds where it is.
        q, v, a = evaluate_swing(plan, ninja.home_q, 1.0)
        np.testing.assert_array_equal(q, ninja.home_q)
        assert not np.any(v) and not np.any(a)


def test_plans_are_fast_enough_for_the_fruit(ninja):
    """Not a timing benchmark: just that a plan takes well under the fruit's flight time."""
    plan_swing = _planner(ninja, "ik")
    plan = plan_swing(_request(ninja, 0))
    assert plan.solve_time_s < 0.5


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_cut_leaves_the_joint_speeds_room_for_the_cuts_impulse(ninja, solver):
    """A cut pushes the blade back; the cut state's joint speeds leave room for the largest push a cut can
    give (the whole relative motion along the edge normal taken), so the arm stays within its limits."""
    from fruitninja.planning.intercept import IMPULSE_WORK_ALLOWANCE, POST_CUT_SPEED_SHARE
    plan_swing = _planner(ninja, solver)
    requirement = cut_requirements(oracle_scenario()).default
    jumps = []
    for seed in SEEDS:
        plan = plan_swing(_request(ninja, seed))
        for cut in plan.cuts:
            X_WK = ninja.katana_pose(cut.q)
            p_KC = np.array([ninja.blade.edge_x, X_WK.inverse().multiply(cut.point_W)[1], 0.0])
            edge_W = X_WK.rotation().matrix()[:, 0]
            reduced = requirement.reduced_mass_kg(ninja.effective_mass(cut.q, p_KC, edge_W))
            impulse = np.sqrt(2.0 * reduced * IMPULSE_WORK_ALLOWANCE * requirement.cut_energy_j)
            jump = -impulse * ninja.impulse_response(cut.q, p_KC, edge_W)
            jumps.append(np.max(np.abs(jump) / ninja.v_max))
            assert np.all(np.abs(cut.qdot + jump) <= POST_CUT_SPEED_SHARE * ninja.v_max + 1e-6), seed
    assert max(jumps) > 0.05, "the cut's push is felt by the arm (else the check above tests nothing)"


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_moved_prediction_bends_the_swing_under_way(ninja, solver):
    """Early in a swing, the fruit is predicted 1.5 cm off: the re-plan starts from the arm's state and bends
    the swing under way (it stays close to it at first, no stop and no new approach) so that the edge meets
    the fruit where it is now predicted, within the limits."""
    plan_swing = _planner(ninja, solver)
    blade = ninja.blade
    bent = 0
    for seed in SEEDS:
        request = _request(ninja, seed)
        first = plan_swing(request)
        assert first.success, seed
        now = first.start_time_s + 0.3 * (first.predicted_cut_time_s - first.start_time_s)
        q, v, a = evaluate_swing(first, ninja.home_q, now)
        moved = dataclasses.replace(request.prediction,
                                    position_W=request.prediction.position_W + np.array([0.0, 0.015, 0.0]))
        again = plan_swing(PlanRequest(
            prediction=moved, start_q=q, start_v=v, start_a=a, earliest_start_s=now, plan_time_s=now - 0.05,
            latest_cut_s=request.latest_cut_s, swing_id=0, previous=first,
            rest_q=evaluate_swing(first, ninja.home_q, first.end_time_s)[0]))
        if not again.success:
            continue
        assert again.retarget and again.start_time_s == pytest.approx(now)
        q0, v0, _ = evaluate_swing(again, ninja.home_q, now + 1e-6)
        np.testing.assert_allclose(q0, q, atol=1e-4)
        np.testing.assert_allclose(v0, v, atol=0.05)
        times = np.linspace(now, again.end_time_s, 300)
        speeds = np.array([evaluate_swing(again, ninja.home_q, t)[1] for t in times])
        assert np.all(np.abs(speeds) <= ninja.v_max), seed
        q_cut = evaluate_swing(again, ninja.home_q, again.predicted_cut_time_s)[0]
        centre_K = ninja.katana_pose(q_cut).inverse().multiply(moved.position_at(again.predicted_cut_time_s))
        assert abs(centre_K[0] - (blade.edge_x + moved.radius_m)) < 0.01, (seed, centre_K)
        assert abs(centre_K[2]) < 0.015 and blade.y_min < centre_K[1] < blade.y_max, (seed, centre_K)
        early = np.linspace(now, now + 0.1, 11)
        drift = max(np.max(np.abs(evaluate_swing(again, ninja.home_q, t)[0]
                                  - evaluate_swing(first, ninja.home_q, t)[0])) for t in early)
        bent += drift < 0.02
    assert bent >= len(SEEDS) // 2, f"only {bent} of {len(SEEDS)} re-plans bent the swing under way"


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_tough_fruit_gets_a_faster_swing_or_a_refusal_naming_the_speeds(ninja, solver):
    """An apple (200 J/m² flesh and a skin) needs more than the fruit's fall: a faster swing cuts it, at cut
    times a typical swing would be too slow for. At potato toughness a plan either cuts fast enough or
    says how fast the cut must be and how fast this arm gets."""
    apple = _planner(ninja, solver, "fruit: {kind: apple}")
    for seed in (2, 5, 11):  # cut only by swings faster than a typical one
        plan = apple(_request(ninja, seed, "fruit: {kind: apple}"))
        assert plan.success, (seed, plan.message)
        (cut,) = plan.cuts
        assert cut.normal_speed_mps >= cut.required_normal_speed_mps > 3.0, seed
    refused = 0
    for tough, seeds in (("fruit: {kind: apple}, cutting: {fracture_toughness_j_m2: 1300}", SEEDS),
                         # the default fruit at potato toughness: its cut's push alone is more than the arm takes
                         ("cutting: {fracture_toughness_j_m2: 1300}", SEEDS[:2])):
        potato = _planner(ninja, solver, tough)
        for seed in seeds:
            plan = potato(_request(ninja, seed, tough))
            if plan.success:
                assert all(c.normal_speed_mps >= c.required_normal_speed_mps for c in plan.cuts), seed
            else:
                refused += 1
                assert re.search(r"needs \d+\.\d m/s along the edge normal(;| and) this arm reaches \d+\.\d m/s",
                                 plan.message), (seed, plan.message)
    assert refused, "at potato toughness some fruit is out of this arm's speed"


def test_a_cut_near_a_position_limit_is_slow_enough_there_to_stop_before_it(ninja):
    """After a cut the arm stops; a joint moving towards its limit at the cut must be able to stop short of
    it, so the cut's speed bounds narrow towards a near limit (and only towards it)."""
    from fruitninja.planning.motion import ArmState, longest_stop_s, stop_segment
    planner = _planner(ninja, "ik")
    solver, limits = planner.cut_states, planner.limits
    requirement = cut_requirements(oracle_scenario()).default
    q = ninja.home_q.copy()
    q[3] = limits.q_lower[3] + 0.05
    X_WK = ninja.katana_pose(q)
    p_KC = np.array([ninja.blade.edge_x, -0.2, 0.0])
    edge_W = X_WK.rotation().matrix()[:, 0]
    lower, upper = solver._cut_speed_bounds(q, p_KC, edge_W, ninja.effective_mass(q, p_KC, edge_W), requirement)
    assert -solver.v_cut[3] < lower[3] < 0.0, "towards the near limit: slower than the cut's speed limit"
    assert upper[3] > 0.5 * solver.v_cut[3], "away from it: not narrowed by it"
    for scale in (1.0, 0.5):
        v = np.zeros_like(q)
        v[3] = scale * lower[3]
        v[1] = scale * upper[1]  # another joint fast too: the stop lasts as long as the slowest joint needs
        assert stop_segment(ArmState(q, v, np.zeros_like(q)), limits, keep_acceleration=False) is not None
    v = np.zeros_like(q)
    v[3] = -solver.v_cut[3]
    v[1] = upper[1]
    assert stop_segment(ArmState(q, v, np.zeros_like(q)), limits, keep_acceleration=False) is None, \
        "at the full speed limit the joint could not stop in time (else the narrowing tests nothing)"
    assert longest_stop_s(solver.v_cut, limits) >= float(np.max(solver.v_cut / limits.a_limit))


def test_a_plan_that_asks_to_be_consulted_again_is_replanned_then(ninja):
    """A plan may leave a decision for later (``replan_at_s``: a pending swing, a wait for a surer
    prediction, the next swing of a sequence). Even when nothing else changes (the same predictions, no
    knock) the planner system plans again at that time, and not before."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.analysis import Simulator

    from fruitninja.planning.system import SwingPlannerSystem
    from fruitninja.planning.wave import ChainPlanner

    scenario = oracle_scenario()
    asked_at = []

    class AskingAgain(ChainPlanner):
        def __call__(self, request):
            asked_at.append(request.plan_time_s)
            plan = super().__call__(request)
            if len(asked_at) == 1:
                plan.replan_at_s = request.plan_time_s + 0.2
            return plan

    planner = AskingAgain(ninja, scenario.planner, cut_requirements(scenario))
    system = SwingPlannerSystem(planner, ninja.home_q, scenario.planner, latest_cut_s=3.7)
    context = system.CreateDefaultContext()
    prediction = _request(ninja, 0).prediction
    system.GetInputPort("predictions").FixValue(context, AbstractValue.Make([prediction]))
    simulator = Simulator(system, context)
    simulator.AdvanceTo(0.5)
    assert len(asked_at) == 2, asked_at
    assert asked_at[1] == pytest.approx(asked_at[0] + 0.2, abs=scenario.planner.period_s + 1e-9)


def test_a_swing_due_before_a_replan_takes_over_runs_until_then(ninja):
    """A swing committed to start before the next plan may take over (the plan's latency is longer than the
    camera period) runs until that plan takes over: the new plan was made from the arm's state with that
    swing under way, so the arm's reference stays continuous in position and velocity across the hand-over.
    (Dropping the swing as not yet started left the arm at rest while every later plan assumed it moving.)"""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.analysis import Simulator

    from fruitninja.planning.motion import ArmState, Segment, chain_trajectory
    from fruitninja.planning.system import SwingPlannerSystem
    from fruitninja.planning.types import SwingPlan
    from fruitninja.planning.wave import ChainPlanner

    scenario = oracle_scenario()
    assert scenario.planner.latency_s > scenario.planner.period_s, "the hand-over this test is about"
    target = ArmState.at_rest(ninja.home_q + np.array([0.6, 0.3, 0.0, 0.4, 0.0, -0.5, 0.0]))
    starts = []

    class SweepingAtOnce(ChainPlanner):
        def plan(self, request):
            start = ArmState(np.asarray(request.start_q), np.asarray(request.start_v), np.asarray(request.start_a))
            starts.append((request.earliest_start_s, start))
            segment = Segment.between(start, target, 0.6)
            return SwingPlan(solver="stub", fruit_id=request.prediction.fruit_id, success=True, solve_time_s=0.0,
                             plan_time_s=request.plan_time_s, trajectory=chain_trajectory([segment]),
                             start_time_s=request.earliest_start_s, end_time_s=request.earliest_start_s + 0.6,
                             replan_at_s=request.plan_time_s + scenario.planner.period_s)

    system = SwingPlannerSystem(SweepingAtOnce(ninja, scenario.planner, cut_requirements(scenario)), ninja.home_q,
                                scenario.planner, latest_cut_s=3.7)
    context = system.CreateDefaultContext()
    system.GetInputPort("predictions").FixValue(context, AbstractValue.Make([_request(ninja, 0).prediction]))
    simulator = Simulator(system, context)
    simulator.AdvanceTo(0.3)
    assert len(starts) >= 4, "re-planned every frame"
    assert not starts[1][1].resting, "the second plan starts from the first swing under way"
    schedule = system.schedule(simulator.get_context())
    for takes_over_at, start in starts[1:]:
        before = schedule.reference(takes_over_at - 1e-6)
        assert np.allclose(before.q, start.q, atol=1e-5) and np.allclose(before.v, start.v, atol=1e-3), \
            "each plan starts where the reference it takes over from is"


def test_the_arm_state_a_plan_starts_from_counts_a_tracking_error_once(ninja):
    """The planner plans from the arm's state as predicted at the plan's start: the reference then, plus the
    tracking error measured now carried forward by the controller's error dynamics. When a swing that starts
    before then was itself planned from the arm's predicted state (it takes the error up at its start), the
    error is measured against it from then on, not added on top of it a second time."""
    from fruitninja.planning.motion import Segment, chain_trajectory
    from fruitninja.planning.system import MeasuredArmState, Schedule, SwingPlannerSystem, propagate_tracking_error
    from fruitninja.planning.types import SwingPlan
    from fruitninja.planning.wave import ChainPlanner

    scenario = oracle_scenario()
    system = SwingPlannerSystem(ChainPlanner(ninja, scenario.planner, cut_requirements(scenario)), ninja.home_q,
                                scenario.planner, latest_cut_s=3.7)
    kp, kd = np.asarray(scenario.controller.kp, dtype=float), np.asarray(scenario.controller.kd, dtype=float)
    offset = np.array([0.4, -0.2, 0.3, 0.5, -0.3, 0.4, 0.2])

    def swing(start_s: float, start: ArmState) -> SwingPlan:
        segment = Segment.between(start, ArmState.at_rest(ninja.home_q + offset), 0.5)
        return SwingPlan(solver="stub", fruit_id=0, success=True, solve_time_s=0.0, plan_time_s=0.0,
                         trajectory=chain_trajectory([segment]), start_time_s=start_s, end_time_s=start_s + 0.5)

    first = swing(0.0, ArmState.at_rest(ninja.home_q))
    error, rate = np.full(7, 0.02), np.full(7, -0.1)
    handover_s, start_s = 0.03, 0.05
    carried = propagate_tracking_error(error, rate, kp, kd, handover_s)
    at_handover = ArmState(*evaluate_swing(first, ninja.home_q, handover_s))
    second = swing(handover_s, ArmState(at_handover.q + carried[0], at_handover.v + carried[1], at_handover.a))
    schedule = Schedule(hold_q=ninja.home_q, swings=(first, second))
    measured = MeasuredArmState(schedule.reference(0.0).q + error, schedule.reference(0.0).v + rate, 0.0)
    predicted = system._predicted_state(schedule, measured, start_s)
    expected = schedule.reference(start_s)
    np.testing.assert_allclose(predicted.q, expected.q, atol=1e-9)
    np.testing.assert_allclose(predicted.v, expected.v, atol=1e-9)
    alone = system._predicted_state(Schedule(hold_q=ninja.home_q, swings=(first,)), measured, start_s)
    still = propagate_tracking_error(error, rate, kp, kd, start_s)
    np.testing.assert_allclose(alone.q, ArmState(*evaluate_swing(first, ninja.home_q, start_s)).q + still[0])


def test_the_measured_arm_state_is_compared_with_the_reference_at_the_time_of_its_state(ninja):
    """Between the plant's steps the arm state read is the next step's: a planner waking at 7/30 s reads the
    state of 234 ms. Read as the state of 233.3 ms, an arm that tracks its swing exactly at 2 rad/s would
    show a tracking error of 1.3 mrad, which the plan would then carry forward."""
    from pydrake.systems.framework import DiagramBuilder

    from fruitninja.planning.motion import Segment, chain_trajectory
    from fruitninja.planning.system import Schedule, SwingPlannerSystem
    from fruitninja.planning.types import SwingPlan
    from fruitninja.planning.wave import ChainPlanner

    scenario = oracle_scenario()
    step = scenario.sim.time_step_s
    system = SwingPlannerSystem(ChainPlanner(ninja, scenario.planner, cut_requirements(scenario)), ninja.home_q,
                                scenario.planner, latest_cut_s=3.7, plant_time_step_s=step)
    target = ArmState.at_rest(ninja.home_q + np.array([0.4, -0.2, 0.3, 0.5, -0.3, 0.4, 0.2]))
    swing = SwingPlan(solver="stub", fruit_id=0, success=True, solve_time_s=0.0, plan_time_s=0.0,
                      trajectory=chain_trajectory([Segment.between(ArmState.at_rest(ninja.home_q), target, 0.5)]),
                      start_time_s=0.0, end_time_s=0.5)
    schedule = Schedule(hold_q=ninja.home_q, swings=(swing,))
    taken_s = 7.0 / 30.0
    held_s = math.ceil(taken_s / step) * step
    held = schedule.reference(held_s)
    assert np.max(np.abs(held.q - schedule.reference(taken_s).q)) > 1e-3  # what reading at 33.3 ms would see
    builder = DiagramBuilder()
    builder.AddSystem(system)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    context.SetTime(taken_s)
    system_context = system.GetMyMutableContextFromRoot(context)
    system.GetInputPort("arm_state").FixValue(system_context, np.concatenate([held.q, held.v]))
    measured = system._measured_state(system_context)
    assert measured.time_s == pytest.approx(held_s)
    predicted = system._predicted_state(schedule, measured, 0.3)
    np.testing.assert_allclose(predicted.q, schedule.reference(0.3).q, atol=1e-9)


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_swing_from_a_momentary_rest_holds_the_arm_until_it_starts(ninja, solver):
    """A motion under way can bring the arm to rest for a moment (a stop on its way to a dodge pose). A swing
    planned from there that waits before it starts takes the arm over where it rests, at once (``ik`` holds it
    there, ``kto``'s spline may use the wait): left to the motion under way until the swing starts, the arm
    would be elsewhere when it does."""
    from fruitninja.planning.motion import Segment, chain_trajectory
    from fruitninja.planning.types import SwingPlan

    request = _request(ninja, 0)
    plan_swing = _planner(ninja, solver)
    alone = plan_swing(request)
    assert alone.success and alone.start_time_s > request.earliest_start_s + 0.05, "a swing that waits first"
    away = ArmState.at_rest(ninja.home_q + np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    stop_at = ArmState.at_rest(ninja.home_q)
    first = Segment.between(ArmState.at_rest(away.q), stop_at, 0.3)
    then = Segment.between(stop_at, away, 0.6)
    start_s = request.earliest_start_s - first.duration
    moving_on = SwingPlan(solver="stub", fruit_id=-1, success=False, solve_time_s=0.0, plan_time_s=start_s,
                          trajectory=chain_trajectory([first, then]), start_time_s=start_s,
                          end_time_s=start_s + first.duration + then.duration, purpose="dodge")
    plan = plan_swing(dataclasses.replace(request, previous=moving_on))
    assert plan.success
    assert plan.start_time_s == pytest.approx(request.earliest_start_s), "it takes over from the momentary rest"
    q, v, _ = evaluate_swing(plan, ninja.home_q, request.earliest_start_s)
    np.testing.assert_allclose(q, ninja.home_q, atol=1e-9)
    np.testing.assert_allclose(v, 0.0, atol=1e-9)
    np.testing.assert_allclose(evaluate_swing(plan, ninja.home_q, alone.predicted_cut_time_s)[0],
                               evaluate_swing(alone, ninja.home_q, alone.predicted_cut_time_s)[0], atol=1e-6)


def test_a_swing_starting_as_the_next_consultation_plans_is_judged_now(ninja):
    """A swing is left pending only when the next consultation can still change it. One that starts just
    as the next consultation's arm state is taken is under way for it (re-targeted, never judged again), so
    an unsure prediction gets its commitment judged now: it waits, or commits with the reason written."""
    import dataclasses
    planner = _planner(ninja, "ik")
    request = _request(ninja, 0)
    unsure = dataclasses.replace(request.prediction, covariance=np.diag([0.05**2] * 3 + [0.3**2] * 3))
    later = dataclasses.replace(request, prediction=unsure, decide_again_s=0.0)
    pending = planner(dataclasses.replace(later, decide_again_s=request.earliest_start_s - 1.0))
    assert pending.success
    pending = planner(dataclasses.replace(later, decide_again_s=pending.start_time_s - 0.01))
    assert pending.success and not pending.commit and pending.purpose == "swing", "still pending: judged later"
    judged = planner(dataclasses.replace(later, decide_again_s=pending.start_time_s))
    assert judged.purpose in ("wait", "ready") or judged.commit, (judged.purpose, judged.commit, judged.message)


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_an_unsure_swing_that_must_start_now_first_moves_to_its_ready_pose(ninja, solver):
    """An unsure prediction whose swing from rest would have to start now (waiting would leave the cut out
    of reach): the arm first moves to the ready pose of a cut of that fruit, where the short swing into it
    starts, and commits from there, later and surer. A re-plan on the way, the prediction still unsure,
    carries the move on to the same pose; the system does not keep the swing it replaced."""
    from fruitninja.planning.system import SwingPlannerSystem

    planner = _planner(ninja, solver, "planner: {rest_pose: home}")  # resting edge down, as the request starts
    request = _request(ninja, 7)
    unsure = dataclasses.replace(request.prediction, covariance=np.diag([0.03**2] * 3 + [0.15**2] * 3))
    later = dataclasses.replace(request, prediction=unsure, predictions=(unsure,),
                                decide_again_s=request.earliest_start_s + 0.033)
    pending = planner(later)
    assert pending.success and not pending.commit, pending.message
    ready = planner(dataclasses.replace(later, decide_again_s=pending.start_time_s))
    assert ready.purpose == "ready" and not ready.success and not ready.cuts, (ready.purpose, ready.message)
    assert ready.ready_cut.fruit_id == 0 and "before committing" in ready.message, ready.message
    assert np.isfinite(ready.cut_point_uncertainty_m)
    pose = evaluate_swing(ready, ninja.home_q, ready.end_time_s)[0]
    assert SwingPlannerSystem._carried_on_cut(ready, pending, {0: unsure}, set(), ready.start_time_s) is None

    t = ready.start_time_s + 0.25
    q, v, a = evaluate_swing(ready, ninja.home_q, t)
    on_the_way = planner(dataclasses.replace(
        later, start_q=q, start_v=v, start_a=a, earliest_start_s=t, plan_time_s=t - 0.05, decide_again_s=t + 0.033,
        previous=ready, ready_cut=ready.ready_cut))
    assert on_the_way.purpose == "ready" and not on_the_way.cuts, (on_the_way.purpose, on_the_way.message)
    assert on_the_way.end_time_s == pytest.approx(ready.end_time_s)
    np.testing.assert_allclose(evaluate_swing(on_the_way, ninja.home_q, on_the_way.end_time_s)[0], pose, atol=1e-6)
    np.testing.assert_allclose(evaluate_swing(on_the_way, ninja.home_q, t)[0], q, atol=1e-6)
    # Sure of it now, the swing from the pose still to start after the next consultation: the move carries
    # on all the same, and the swing is committed to later, on a newer prediction.
    sure = planner(dataclasses.replace(
        later, start_q=q, start_v=v, start_a=a, earliest_start_s=t, plan_time_s=t - 0.05, decide_again_s=t + 0.033,
        previous=ready, ready_cut=ready.ready_cut, prediction=request.prediction, predictions=(request.prediction,)))
    assert sure.purpose == "ready" and not sure.cuts and not sure.commit, (sure.purpose, sure.message)
    assert sure.end_time_s == pytest.approx(ready.end_time_s)

    # The fruit turns out to fly far from where it was thought to: nothing to cut from the moving arm, and
    # the move carries on to its pose (clear of the fruit) rather than stopping half-way.
    away = dataclasses.replace(unsure, position_W=unsure.position_W + np.array([0.0, 4.0, 0.0]))
    lost = planner(dataclasses.replace(
        later, prediction=away, predictions=(away,), start_q=q, start_v=v, start_a=a, earliest_start_s=t,
        plan_time_s=t - 0.05, decide_again_s=t + 0.033, previous=ready, ready_cut=ready.ready_cut))
    assert not lost.success and lost.trajectory is None, (lost.purpose, lost.message)
    assert "the move to the ready pose carries on" in lost.message, lost.message
    assert lost.replan_at_s > t


def _beside(ninja, plan, prediction, offset_K: np.ndarray, fruit_id: int) -> FruitPrediction:
    """A fruit flying as ``prediction`` does, but ``offset_K`` (m, in the katana frame at the planned cut)
    from it at the cut time."""
    t = plan.predicted_cut_time_s
    X_WK = ninja.katana_pose(evaluate_swing(plan, ninja.home_q, t)[0])
    centre_K = X_WK.inverse().multiply(prediction.position_at(t))
    return dataclasses.replace(prediction, fruit_id=fruit_id, reference_time_s=t,
                               position_W=X_WK.multiply(centre_K + offset_K), velocity_W=prediction.velocity_at(t))


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_fruit_beside_the_target_along_the_edge_is_cut_by_the_same_stroke(ninja, solver):
    """Two fruit side by side along the blade: one stroke cuts both (a swept cut), edge first and fast
    enough; a fruit beside the blade's flat is not swept by the swing made for the other: the blade keeps
    clear of it, cuts it by its own swing, or, at another moment, meets both with the edge (a paired cut),
    edge first and fast enough."""
    plan_swing = _planner(ninja, solver)
    request = _request(ninja, 2)
    alone = plan_swing(request)
    # This fruit meets the blade near the hilt: the other flies 16 cm nearer the tip.
    beside = _beside(ninja, alone, request.prediction, np.array([0.0, -0.16, 0.0]), 1)
    both = plan_swing(dataclasses.replace(request, predictions=(request.prediction, beside)))
    assert both.success, both.message
    assert {c.fruit_id for c in both.cuts} == {0, 1} and not both.skipped, both.summary()
    swept = [c for c in both.cuts if c.q is None]
    assert len(swept) == 1, both.summary()
    requirement = cut_requirements(oracle_scenario()).for_prediction(beside)
    assert swept[0].edge_angle_deg <= requirement.max_edge_angle_deg - 10.0
    assert swept[0].normal_speed_mps >= 1.25 * swept[0].required_normal_speed_mps
    # The swept fruit is where the swing's blade meets it, edge first, at the swept cut's time.
    swept_fruit = request.prediction if swept[0].fruit_id == 0 else beside
    q_touch = evaluate_swing(both, ninja.home_q, swept[0].time_s)[0]
    centre_K = ninja.katana_pose(q_touch).inverse().multiply(swept_fruit.position_at(swept[0].time_s))
    assert centre_K[0] > ninja.blade.edge_x and -0.40 <= centre_K[1] <= -0.06, centre_K

    flat_side = _beside(ninja, alone, request.prediction, np.array([0.0, 0.0, 0.09]), 1)
    other = plan_swing(dataclasses.replace(request, predictions=(request.prediction, flat_side)))
    assert other.success, other.message
    for cut in other.cuts:
        if cut.q is None:  # swept: only by a stroke made to meet it edge first
            assert abs(cut.time_s - alone.predicted_cut_time_s) > 0.1, other.summary()
            assert cut.edge_angle_deg <= requirement.max_edge_angle_deg - 10.0
            assert cut.normal_speed_mps >= 1.25 * cut.required_normal_speed_mps


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_two_fruit_side_by_side_off_the_blades_line_get_a_stroke_through_both(ninja, solver):
    """A second fruit beside the blade's flat at the cut: the planned swing alone would pass beside it.
    The planner then chooses a cut state with the edge meeting both (a paired cut): one stroke, two fruit,
    each edge first and fast enough."""
    plan_swing = _planner(ninja, solver)
    request = _request(ninja, 3)
    alone = plan_swing(request)
    beside = _beside(ninja, alone, request.prediction, np.array([0.0, -0.12, 0.09]), 1)
    both = plan_swing(dataclasses.replace(request, predictions=(request.prediction, beside)))
    assert both.success and not both.skipped, both.message
    assert sorted(c.fruit_id for c in both.cuts) == [0, 1]
    assert [c.q is None for c in both.cuts].count(True) == 1, both.summary()
    assert max(c.time_s for c in both.cuts) - min(c.time_s for c in both.cuts) < 0.05
    for cut in both.cuts:
        assert cut.edge_angle_deg <= 35.0 and cut.normal_speed_mps >= 1.25 * cut.required_normal_speed_mps


def test_a_falling_fruit_after_a_rising_one_is_reached_by_way_of_its_ready_pose(ninja):
    """Two fruit as in ``wave-3`` seed 8: one (2) cut on its way up at about 0.8 s, leaving the edge facing
    down, and one (1) on its way down 0.9 s later. From where the follow-through comes to rest, no swing
    from rest (a cubic, or a backswing) turns the blade over in time; by way of the falling fruit's ready
    pose (reached by a cruise) it does. The first plan's swing ends at that pose, and the plan made there,
    told what the pose was for, cuts the falling fruit with the short swing from it."""
    from fruitninja.planning.motion import stop_segment, swing_from_rest

    falling = FruitPrediction(fruit_id=1, reference_time_s=0.174, position_W=np.array([1.0, -1.2245, -3.0]),
                              velocity_W=np.array([-0.1457, 0.5854, 9.8476]), radius_m=0.075, kind="paper")
    rising = FruitPrediction(fruit_id=2, reference_time_s=0.2295, position_W=np.array([1.0, -0.5145, -3.0]),
                             velocity_W=np.array([-0.1948, 0.0859, 8.7773]), radius_m=0.075, kind="paper")
    planner = _planner(ninja, "ik")
    request = PlanRequest(prediction=rising, predictions=(falling, rising), start_q=ninja.home_q,
                          earliest_start_s=0.33, plan_time_s=0.28, latest_cut_s=3.7)
    first = planner(request)
    assert first.success and [c.fruit_id for c in first.cuts] == [2], first.summary()
    ready = first.ready_cut
    assert ready is not None and ready.fruit_id == 1, "the swing runs on to the falling fruit's ready pose"
    assert ready.time_s - first.cuts[0].time_s > 0.5, "its cut is the falling one"
    assert first.replan_at_s < first.end_time_s, "and the planner is asked again as the arm gets there"

    # Without the ready pose it is out of reach: the quickest swing from the follow-through's rest into the
    # very cut state the ready pose was made for comes too late.
    problem = PlanningRound(planner, request)
    cut = problem.candidate(falling, ready.time_s, np.asarray(ready.reference_q), record=False)
    rising_cut = first.cuts[0]
    stop = stop_segment(ArmState(rising_cut.q, rising_cut.qdot, np.zeros(7)), planner.limits, keep_acceleration=False)
    fresh = swing_from_rest(stop.end.q, cut.cut.q, cut.cut.qdot, planner.limits)
    assert rising_cut.time_s + stop.duration + sum(s.duration for s in fresh) > ready.time_s

    q_ready, v_ready, _ = evaluate_swing(first, ninja.home_q, first.end_time_s)
    assert not np.any(v_ready)
    second = planner(PlanRequest(prediction=falling, predictions=(falling,), start_q=q_ready,
                                 earliest_start_s=first.end_time_s + 0.01, plan_time_s=first.end_time_s - 0.04,
                                 latest_cut_s=3.7, ready_cut=ready))
    assert second.success and second.cuts[0].fruit_id == 1, second.message
    assert second.cuts[0].time_s == pytest.approx(ready.time_s)
    assert second.end_time_s - second.start_time_s < 0.6, "a short swing from the ready pose"
    times = np.linspace(first.start_time_s, second.end_time_s, 600)
    for plan in (first, second):
        for t in times[(times >= plan.start_time_s) & (times <= plan.end_time_s)]:
            q, v, _ = evaluate_swing(plan, ninja.home_q, t)
            assert np.all(q >= ninja.q_lower) and np.all(q <= ninja.q_upper)
            assert np.all(np.abs(v) <= ninja.v_max)


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_the_resting_blade_gets_out_of_the_way_of_falling_pieces(ninja, solver):
    """The pieces of a fruit just sliced (one path, ``fallen_pieces``) are never cut, only kept clear of by a
    resting blade: pieces falling onto the blade where it rests make the planner move it out of the way; pieces
    falling well clear of it leave the arm alone, with no motion planned."""
    blade_W = ninja.katana_pose(ninja.home_q).multiply(np.asarray(ninja.blade.centre_K, dtype=float))

    def pieces(offset_W) -> FruitPrediction:
        return FruitPrediction(fruit_id=3, reference_time_s=0.0, position_W=blade_W + np.asarray(offset_W),
                               velocity_W=np.zeros(3), radius_m=0.06, fallen_pieces=True)

    plan_swing = _planner(ninja, solver)
    onto = pieces([0.0, 0.0, 1.0])
    request = PlanRequest(prediction=onto, start_q=ninja.home_q, earliest_start_s=0.1, plan_time_s=0.0,
                          latest_cut_s=3.7, predictions=(onto,))
    plan = plan_swing(request)
    assert not plan.success and not plan.cuts, "pieces are never cut"
    assert plan.purpose == "dodge" and plan.trajectory is not None, plan.message
    q_end = evaluate_swing(plan, ninja.home_q, plan.end_time_s)[0]
    assert not np.allclose(q_end, ninja.home_q)
    clear = pieces([0.0, 1.5, 1.0])
    plan = plan_swing(dataclasses.replace(request, prediction=clear, predictions=(clear,)))
    assert not plan.success and plan.trajectory is None and "clear of the falling pieces" in plan.message


def _mid_dodge(ninja, solver):
    """The planner, a request whose only nearby object is a fruit's pieces falling onto the resting blade
    (a bomb far off keeps the planner planning: with only pieces in view it need only check where the arm
    comes to rest), the dodge planned for it, and that request made again 40% of the way through the dodge,
    from the moving arm (without ``previous``)."""
    blade_W = ninja.katana_pose(ninja.home_q).multiply(np.asarray(ninja.blade.centre_K, dtype=float))
    onto = FruitPrediction(fruit_id=3, reference_time_s=0.0, position_W=blade_W + np.array([0.0, 0.0, 1.0]),
                           velocity_W=np.zeros(3), radius_m=0.06, fallen_pieces=True)
    bomb = FruitPrediction(fruit_id=4, reference_time_s=0.0, position_W=blade_W + np.array([0.0, 3.0, 1.0]),
                           velocity_W=np.zeros(3), radius_m=0.06, is_bomb=True)
    plan_swing = _planner(ninja, solver)
    request = PlanRequest(prediction=onto, start_q=ninja.home_q, earliest_start_s=0.1, plan_time_s=0.0,
                          latest_cut_s=3.7, predictions=(onto, bomb))
    dodge = plan_swing(request)
    assert dodge.purpose == "dodge" and dodge.trajectory is not None, dodge.message
    t = dodge.start_time_s + 0.4 * (dodge.end_time_s - dodge.start_time_s)
    q, v, a = evaluate_swing(dodge, ninja.home_q, t)
    assert np.any(np.abs(v) > 0.1), "taken while the arm moves"
    moving = dataclasses.replace(request, start_q=q, start_v=v, start_a=a, earliest_start_s=t, plan_time_s=t - 0.05,
                                 rest_q=evaluate_swing(dodge, ninja.home_q, dodge.end_time_s)[0])
    return plan_swing, dodge, moving


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_dodge_under_way_carries_on_while_it_stays_clear(ninja, solver):
    """Re-planned at every frame, a dodge would start each time by braking the arm and never get it out of
    the way: a re-plan that finds nothing to cut leaves the dodge under way to run on while it and the pose
    it ends at stay clear of everything in view."""
    plan_swing, dodge, moving = _mid_dodge(ninja, solver)
    again = plan_swing(dataclasses.replace(moving, previous=dodge))
    assert again.trajectory is None and again.message.startswith("the dodge under way carries on"), again.message
    fresh = plan_swing(moving)
    assert fresh.trajectory is not None, "without a dodge under way, the moving arm is given a motion of its own"


def test_the_least_harmful_ending_touches_no_bomb_first():
    """When no ending is clear the planner takes the least harmful: touching no bomb first, then coming near
    as few bombs as possible, then the shallowest into a bomb's margin, then meeting the fewest fruit, then
    near the fewest objects."""
    from fruitninja.planning.clearance import CLEAR, Harm

    touches = Harm(bombs_touched=1, bombs_too_close=1, bomb_intrusion_m=0.02, fruits_struck=0, objects_too_close=1)
    two_bombs = Harm(0, 2, 0.02, 0, 2)
    deep = Harm(0, 1, 0.12, 0, 1)
    shallow_among_fruit = Harm(0, 1, 0.03, 1, 4)
    strikes_a_fruit = Harm(0, 0, 0.0, 1, 1)
    fruit_only = Harm(0, 0, 0.0, 0, 2)
    assert CLEAR < fruit_only < strikes_a_fruit < shallow_among_fruit < deep < two_bombs < touches
    assert CLEAR.clear and not fruit_only.clear and not strikes_a_fruit.clear


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_dodge_under_way_that_is_no_longer_clear_carries_on_unless_a_new_ending_does_less_harm(
        ninja, solver, monkeypatch):
    """A bomb seen late lies where the dodge under way ends: a new ending that does less harm (here: one clear
    of it) replaces the dodge; when every new ending would do more harm, the dodge under way carries on
    rather than braking the arm to start another."""
    from fruitninja.planning import wave
    from fruitninja.planning.clearance import Harm

    plan_swing, dodge, moving = _mid_dodge(ninja, solver)
    # The bomb's path peaks at the blade where the dodge ends, when it ends.
    end_blade_W = ninja.katana_pose(moving.rest_q).multiply(np.asarray(ninja.blade.centre_K, dtype=float))
    late = FruitPrediction(fruit_id=5, reference_time_s=dodge.end_time_s, position_W=end_blade_W,
                           velocity_W=np.zeros(3), radius_m=0.06, is_bomb=True)
    moving = dataclasses.replace(moving, previous=dodge, predictions=(moving.predictions[0], late))
    replaced = plan_swing(moving)
    assert replaced.trajectory is not None and replaced.purpose in ("stop", "dodge"), replaced.message
    worse = Harm(bombs_touched=2, bombs_too_close=2, bomb_intrusion_m=0.5, fruits_struck=0, objects_too_close=3)
    monkeypatch.setattr(wave.WavePlanner, "_ending_harm", staticmethod(lambda problem: worse))
    kept = plan_swing(moving)
    assert kept.trajectory is None and kept.message.startswith("the dodge under way carries on"), kept.message


def _swing_under_way(ninja, solver):
    """The planner, the request of seed 7's fruit, its swing, a moment 30% of the way from the swing's start
    to its cut (s), and a moment half-way from then (with the plan's latency) to just before the cut (s)."""
    plan_swing = _planner(ninja, solver)
    request = _request(ninja, 7)
    swing = plan_swing(request)
    assert swing.success, swing.message
    cut_s = swing.cuts[0].time_s
    now = swing.start_time_s + 0.3 * (cut_s - swing.start_time_s)
    return plan_swing, request, swing, now, 0.5 * (now + 0.1 + cut_s - 0.05)


def _mid_swing(ninja, request: PlanRequest, swing, now: float, *others: FruitPrediction) -> PlanRequest:
    """``request`` re-asked at sim time ``now`` (s) from the arm under way on ``swing`` (from home), with the
    objects ``others`` in view beside its fruit."""
    q, v, a = evaluate_swing(swing, ninja.home_q, now)
    return dataclasses.replace(request, start_q=q, start_v=v, start_a=a, earliest_start_s=now,
                               plan_time_s=now - 0.05, previous=swing, swing_id=0,
                               rest_q=evaluate_swing(swing, ninja.home_q, swing.end_time_s)[0],
                               predictions=(request.prediction, *others))


@pytest.mark.parametrize("solver", ["ik", "kto"])
@pytest.mark.parametrize("is_bomb", [False, True])
def test_a_swing_that_would_strike_an_object_seen_late_is_not_carried_on(ninja, solver, is_bomb):
    """An object seen after the swing started rises into the blade's way before the swing's cut: the re-plan
    cuts it or keeps off it (a new swing, a stop or a dodge) and says so, and the planner system does not
    carry the swing under way on in its place; with the object elsewhere nothing is noted."""
    from fruitninja.planning.clearance import BladeSweep, Clearance
    from fruitninja.planning.system import SwingPlannerSystem

    plan_swing, request, swing, now, hit_s = _swing_under_way(ninja, solver)
    cut_s = swing.cuts[0].time_s
    blade_W = ninja.katana_pose(evaluate_swing(swing, ninja.home_q, hit_s)[0]).multiply(
        np.asarray(ninja.blade.centre_K, dtype=float))
    rising = FruitPrediction(fruit_id=9, reference_time_s=hit_s, position_W=blade_W,
                             velocity_W=np.array([0.0, 0.0, 3.0]), radius_m=0.05, is_bomb=is_bomb)
    moving = _mid_swing(ninja, request, swing, now, rising)
    again = plan_swing(moving)
    assert again.under_way_strikes == (9,), again.message
    assert f"the swing under way would strike {'the bomb' if is_bomb else 'fruit'} 9" in again.message
    if not any(c.fruit_id == 9 for c in again.cuts):
        duration = again.end_time_s - again.start_time_s
        local = np.linspace(0.0, duration, 200)
        rotations, origins = ninja.katana_poses(again.trajectory.vector_values(local).T)
        own = BladeSweep(again.start_time_s + local, rotations, origins)
        assert np.all(Clearance(ninja).gaps(own, rising) > 0.0), "the re-plan keeps its blade off the object"
    snapshot = {request.prediction.fruit_id: request.prediction, 9: rising}
    assert SwingPlannerSystem._carried_on_cut(again, swing, snapshot, set(), now) is None
    # A re-plan that finds no swing: the swing under way carries on unless it strikes what the stop keeps off.
    stop = dataclasses.replace(again, success=False, purpose="stop", cuts=(), under_way_strikes=())
    assert SwingPlannerSystem._carried_on_cut(stop, swing, snapshot, set(), cut_s - 0.1) == swing.cuts[0]
    stop.under_way_strikes = (9,)
    assert SwingPlannerSystem._carried_on_cut(stop, swing, snapshot, set(), cut_s - 0.1) is None
    far = dataclasses.replace(rising, position_W=blade_W + np.array([0.0, 3.0, 0.0]))
    calm = plan_swing(dataclasses.replace(moving, predictions=(request.prediction, far)))
    assert calm.under_way_strikes == (), calm.message


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_second_track_of_the_fruit_the_swing_aims_at_is_not_a_strike(ninja, solver):
    """Perception may track one fruit twice: a second track whose path passes where the swing's cut aims is
    that cut's fruit, not an object the swing would strike, so the swing under way may still carry on; a
    bomb on the same path is still a strike."""
    from fruitninja.planning.system import SwingPlannerSystem

    plan_swing = _planner(ninja, solver)
    request = _request(ninja, 7)
    swing = plan_swing(request)
    assert swing.success, swing.message
    cut = swing.cuts[0]
    now = swing.start_time_s + 0.6 * (cut.time_s - swing.start_time_s)
    twin = dataclasses.replace(request.prediction, fruit_id=9,
                               position_W=request.prediction.position_W + np.array([0.01, 0.0, 0.0]))
    assert cut.aims_at(twin) and not cut.aims_at(dataclasses.replace(
        twin, position_W=twin.position_W + np.array([0.0, 0.5, 0.0])))
    moving = _mid_swing(ninja, request, swing, now, twin)
    again = plan_swing(moving)
    assert 9 not in again.under_way_strikes, again.message
    snapshot = {request.prediction.fruit_id: request.prediction, 9: twin}
    stop = dataclasses.replace(again, success=False, purpose="stop", cuts=())
    assert SwingPlannerSystem._carried_on_cut(stop, swing, snapshot, set(), now) == cut
    bomb = dataclasses.replace(twin, is_bomb=True)
    struck = plan_swing(dataclasses.replace(moving, predictions=(request.prediction, bomb)))
    assert struck.under_way_strikes == (9,), struck.message


def test_a_slice_leaves_its_pieces_path_to_the_planner_for_a_while(ninja):
    """When a fruit in view is sliced, the planner system keeps the path its last plan predicted for it,
    re-referenced at the slice, as the pieces' path (``fallen_pieces``) for ``PIECES_HORIZON_S``, and the
    planner plans around it; then it is forgotten."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.analysis import Simulator

    from fruitninja.planning.system import PIECES_HORIZON_S, SwingPlannerSystem
    from fruitninja.planning.types import CutEvent
    from fruitninja.planning.wave import ChainPlanner

    scenario = oracle_scenario()
    system = SwingPlannerSystem(ChainPlanner(ninja, scenario.planner, cut_requirements(scenario)), ninja.home_q,
                                scenario.planner, latest_cut_s=3.7)
    context = system.CreateDefaultContext()
    fruit = _request(ninja, 0).prediction
    system.GetInputPort("predictions").FixValue(context, AbstractValue.Make([fruit]))
    events = system.GetInputPort("cut_events")
    events.FixValue(context, AbstractValue.Make(()))
    simulator = Simulator(system, context)
    simulator.AdvanceTo(0.2)
    assert not system.schedule(context).fallen_pieces
    slice_s = 0.2
    event = CutEvent(fruit_id=fruit.fruit_id, time_s=slice_s, point_W=fruit.position_at(slice_s), blade_speed_mps=2.0,
                     relative_speed_mps=3.0, edge_angle_deg=10.0, energy_margin_j=1.0, outcome="sliced")
    events.FixValue(context, AbstractValue.Make((event,)))
    simulator.AdvanceTo(0.3)
    (pieces,) = system.schedule(context).fallen_pieces
    assert pieces.fallen_pieces and pieces.fruit_id == fruit.fruit_id
    assert pieces.reference_time_s == pytest.approx(slice_s)
    np.testing.assert_allclose(pieces.position_at(1.0), fruit.position_at(1.0), atol=1e-9)
    simulator.AdvanceTo(slice_s + PIECES_HORIZON_S + 0.1)
    assert not system.schedule(context).fallen_pieces


def test_the_edge_up_rest_pose_holds_the_katana_where_home_does_with_its_edge_up(ninja):
    """``planner.rest_pose: edge-up`` keeps the katana where home holds it, along the same line, its edge
    turned up instead of down."""
    from fruitninja.models import EDGE_UP_Q, HOME_Q

    home, up = ninja.katana_pose(HOME_Q), ninja.katana_pose(EDGE_UP_Q)
    assert np.linalg.norm(up.translation() - home.translation()) < 0.01
    assert home.rotation().matrix()[:, 0] @ [0.0, 0.0, 1.0] < -0.95  # home's edge faces down
    assert up.rotation().matrix()[:, 0] @ [0.0, 0.0, 1.0] > 0.95
    assert up.rotation().matrix()[:, 1] @ home.rotation().matrix()[:, 1] > 0.99  # the blade along the same line


@pytest.mark.parametrize("solver", ["kto", "paper-kto"])
def test_an_episode_starts_the_arm_where_its_planner_rests(solver):
    """Our planners start and rest at ``planner.rest_pose``; the paper's at its home whatever the setting.
    From the edge-up pose our planner still slices the paper's fruit."""
    from fruitninja.episode import build_episode
    from fruitninja.models import EDGE_UP_Q, HOME_Q

    episode = build_episode(oracle_scenario(f"planner: {{solver: {solver}, rest_pose: edge-up}}"))
    plant = episode.dojo.plant
    start_q = plant.GetPositions(plant.GetMyContextFromRoot(episode.simulator.get_context()), episode.dojo.arm)
    np.testing.assert_allclose(start_q, HOME_Q if solver.startswith("paper-") else EDGE_UP_Q, atol=1e-9)
    if solver == "kto":
        episode.advance_to(episode.scenario.sim.duration_s)
        assert episode.result().score()["sliced"] == 1, episode.result().fruits


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_fruit_rising_through_the_resting_blade_is_met_by_a_motion_that_leaves_at_once(ninja, solver):
    """Resting edge up (``planner.rest_pose: edge-up``), a fruit whose apex is at the blade rises through where
    the blade rests before any swing that waits there could cut it. The arm leaves at once: with a sure
    prediction the swing (clear of the fruit until its cut), with an unsure one a move to a ready pose,
    settled before the fruit arrives, the swing chosen from there."""
    from fruitninja.launcher import plan_launches
    from fruitninja.models import EDGE_UP_Q
    from fruitninja.planning.clearance import FRUIT_CLEARANCE_M, BladeSweep, Clearance

    text = "planner: {rest_pose: edge-up}, launch: {extra_vertical_speed_mps: [0, 0.3]}"
    (launch,) = plan_launches(dataclasses.replace(oracle_scenario(text), seed=28),
                              ninja.katana_pose(ninja.home_q).translation())
    fruit = launch.prediction()
    clearance = Clearance(ninja)
    resting = BladeSweep.resting(ninja, EDGE_UP_Q, 0.0, 2.0)
    arrives_s = resting.times[np.argmax(clearance.gaps(resting, fruit) < FRUIT_CLEARANCE_M)]
    assert 0.5 < arrives_s < launch.target_time_s, "the flight rises through the resting blade"

    planner = _planner(ninja, solver, text)
    request = PlanRequest(prediction=fruit, predictions=(fruit,), start_q=EDGE_UP_Q, earliest_start_s=0.05,
                          plan_time_s=0.0, latest_cut_s=3.7)
    sure = planner(request)
    assert sure.success and sure.cuts, sure.message
    assert sure.start_time_s < arrives_s - 0.3
    sweep, _ = planner._sweep_of(sure, sure.start_time_s)
    assert not clearance.strikes_target_early(sweep, fruit, sure.predicted_cut_time_s)

    unsure = dataclasses.replace(fruit, covariance=np.diag([0.03**2] * 3 + [0.15**2] * 3))
    move = planner(dataclasses.replace(request, prediction=unsure, predictions=(unsure,), decide_again_s=0.083))
    assert move.purpose == "ready" and not move.cuts and move.ready_cut.fruit_id == 0, move.message
    assert move.start_time_s <= 0.05 + 1e-9 and move.end_time_s < arrives_s


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_bomb_rising_into_the_stopping_blade_is_met_by_a_swerve(ninja, solver):
    """A bomb seen late rises through where the blade would come to rest, just as it would: braking first
    (every stop-first ending) leaves the blade in its way. The plan swerves instead, straight from the moving
    arm to a pose a little off on a joint or two, and keeps the blade off the bomb all the way and at rest."""
    from fruitninja.planning.clearance import BladeSweep, Clearance
    from fruitninja.planning.motion import stop_segment

    plan_swing, request, swing, now, _ = _swing_under_way(ninja, solver)
    q, v, a = evaluate_swing(swing, ninja.home_q, now)
    stop = stop_segment(ArmState(q, v, a), plan_swing.limits)
    assert stop is not None
    stopped_s = now + stop.duration
    blade_W = ninja.katana_pose(stop.end.q).multiply(np.asarray(ninja.blade.centre_K, dtype=float))
    bomb = FruitPrediction(fruit_id=9, reference_time_s=stopped_s + 0.05, position_W=blade_W,
                           velocity_W=np.array([0.0, 0.0, 4.0]), radius_m=0.06, is_bomb=True)
    clearance = Clearance(ninja)
    stopped = BladeSweep.resting(ninja, stop.end.q, stopped_s, 0.5)
    assert np.any(clearance.gaps(stopped, bomb) <= 0.0), "the stopped blade is in the bomb's way"

    moving = _mid_swing(ninja, request, swing, now, bomb)
    plan = plan_swing(dataclasses.replace(moving, prediction=bomb, predictions=(bomb,), previous=None))
    assert plan.purpose == "dodge" and plan.trajectory is not None and not plan.cuts, plan.message
    assert plan.start_time_s == pytest.approx(now)
    sweep, end_q = plan_swing._sweep_of(plan, plan.start_time_s)
    at_rest = BladeSweep.resting(ninja, end_q, plan.end_time_s, 1.0)
    for part in (sweep, at_rest):
        assert np.all(clearance.gaps(part, bomb) > 0.0), "the swerve keeps the blade off the bomb"
    assert np.max(np.abs(end_q - stop.end.q)) > 0.3, "the arm ends away from where braking would leave it"



@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_swing_passing_within_a_bombs_margin_is_a_strike_and_a_fruits_not(ninja, solver):
    """The rest of the swing under way passes a bomb seen late within its margin without touching it: touching
    a bomb ends the round, so a re-plan that keeps off it says the swing would pass too close to it (and the
    planner system does not carry the swing on in its place). A fruit in the same place is no strike: only a
    fruit the blade meets is."""
    from fruitninja.planning.clearance import BOMB_CLEARANCE_M, BladeSweep, Clearance

    plan_swing, request, swing, now, near_s = _swing_under_way(ninja, solver)
    R_WK, p_WK = (lambda X: (X.rotation().matrix(), X.translation()))(
        ninja.katana_pose(evaluate_swing(swing, ninja.home_q, near_s)[0]))
    centre_W = p_WK + R_WK @ np.asarray(ninja.blade.centre_K, dtype=float)
    duration = swing.end_time_s - now
    local = np.linspace(0.0, duration, 400)
    rotations, origins = ninja.katana_poses(swing.trajectory.vector_values(now - swing.start_time_s + local).T)
    under_way = BladeSweep(now + local, rotations, origins)

    def beside(side: float, share: float) -> FruitPrediction:
        """A bomb at rest beside the blade's face at ``near_s``, ``share`` of the bomb's margin off it."""
        radius = 0.05
        offset = 0.5 * ninja.blade.thickness + radius + share * BOMB_CLEARANCE_M
        return FruitPrediction(fruit_id=9, reference_time_s=near_s, position_W=centre_W + side * offset * R_WK[:, 2],
                               velocity_W=np.zeros(3), radius_m=radius, is_bomb=True)

    # The side and distance where the blade's way passes the bomb within its margin, not touching it.
    within = [b for b in (beside(side, share) for side in (1.0, -1.0) for share in (0.5, 0.8, 1.2, 1.6))
              if 0.1 * BOMB_CLEARANCE_M < Clearance(ninja).gaps(under_way, b).min() < 0.9 * BOMB_CLEARANCE_M]
    assert within, "some place beside the blade's way is within the bomb's margin"
    bomb = within[0]

    again = plan_swing(_mid_swing(ninja, request, swing, now, bomb))
    assert again.under_way_strikes == (9,), again.message
    assert "the swing under way would strike or pass too close to the bomb 9" in again.message, again.message
    fruit = dataclasses.replace(bomb, is_bomb=False)
    calm = plan_swing(_mid_swing(ninja, request, swing, now, fruit))
    assert calm.under_way_strikes == (), calm.message


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_fruit_cut_before_a_replan_can_take_over_is_no_object_to_keep_off(ninja, solver):
    """A re-plan asked just before the swing under way cuts its fruit, taking over just after: whatever the
    re-plan does, the swing cuts that fruit first, so the fruit is no object for the re-plan to keep the blade
    off. Every way on from a blade that has just met it would meet it: taken for an object, the fruit would
    turn the swing's follow-through into a dodge (and a combo's next cuts would be given up)."""
    plan_swing, request, swing, _, _ = _swing_under_way(ninja, solver)
    cut_s = swing.cuts[0].time_s
    takeover_s = cut_s + 0.01
    q, v, a = evaluate_swing(swing, ninja.home_q, takeover_s)
    again = plan_swing(dataclasses.replace(
        request, start_q=q, start_v=v, start_a=a, earliest_start_s=takeover_s, plan_time_s=cut_s - 0.02,
        previous=swing, swing_id=0, rest_q=evaluate_swing(swing, ninja.home_q, swing.end_time_s)[0],
        predictions=(request.prediction,)))
    assert again.trajectory is None and again.purpose == "", again.summary()
    assert not again.success and not again.cuts
    assert "which the swing under way cuts before a new plan could take over" in again.message, again.message


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_a_swing_about_to_cut_is_carried_on_where_every_ending_meets_another_fruit(ninja, solver):
    """Re-asked 50 ms before its cut (too soon for a new swing to it), with another fruit rising through
    where the blade is now: every way to stop or dodge from here would meet that fruit, while the swing under
    way moves on and keeps clear of it. The re-plan lets the swing carry on to its cut; it dodges only where
    the swing under way would come too close to the other fruit too."""
    from fruitninja.planning.clearance import BladeSweep, Clearance

    plan_swing, request, swing, _, _ = _swing_under_way(ninja, solver)
    takeover_s = swing.cuts[0].time_s - 0.05
    q, v, a = evaluate_swing(swing, ninja.home_q, takeover_s)
    blade_W = ninja.katana_pose(q).multiply(np.asarray(ninja.blade.centre_K, dtype=float))
    local = np.linspace(takeover_s - swing.start_time_s, swing.end_time_s - swing.start_time_s, 400)
    rotations, origins = ninja.katana_poses(swing.trajectory.vector_values(local).T)
    under_way = BladeSweep(swing.start_time_s + local, rotations, origins)

    def rising(after_s: float) -> FruitPrediction:
        """A fruit rising at 3 m/s through where the blade is now, ``after_s`` (s) from now."""
        return FruitPrediction(fruit_id=9, reference_time_s=takeover_s + after_s, position_W=blade_W,
                               velocity_W=np.array([0.0, 0.0, 3.0]), radius_m=0.05)

    def replan(other: FruitPrediction):
        return plan_swing(dataclasses.replace(
            request, start_q=q, start_v=v, start_a=a, earliest_start_s=takeover_s, plan_time_s=takeover_s - 0.05,
            previous=swing, swing_id=0, rest_q=evaluate_swing(swing, ninja.home_q, swing.end_time_s)[0],
            predictions=(request.prediction, other)))

    clearance = Clearance(ninja)
    clear_of = [f for f in map(rising, (0.25, 0.3, 0.35, 0.4)) if not clearance.collides(under_way, f)]
    assert clear_of, "a fruit rising through the blade's place late enough keeps clear of the swing under way"
    again = replan(clear_of[0])
    assert again.trajectory is None and again.purpose == "" and not again.success, again.summary()
    assert "the swing under way carries on to its cuts" in again.message, again.message
    assert "fruit 0: too little time left to swing to it" in again.message, again.message

    near = [f for f in map(rising, (0.1, 0.15)) if clearance.collides(under_way, f)]
    assert near, "a fruit rising through the blade's place soon comes within its margin of the swing under way"
    dodge = replan(near[-1])
    assert dodge.purpose in ("dodge", "stop") and dodge.trajectory is not None, dodge.summary()
