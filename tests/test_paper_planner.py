"""The paper's planner follows paper-method.md: waypoints, orientations, 0.1 s IK timing, the dt shift."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RollPitchYaw

from fruitninja.launcher import sample_launches
from fruitninja.planning import paper
from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.types import FruitPrediction, PlanRequest, SwingPlan
from fruitninja.scenario import LaunchConfig


@pytest.fixture(scope="module")
def ninja() -> NinjaModel:
    return NinjaModel()


@pytest.fixture(scope="module")
def p0(ninja) -> np.ndarray:
    return ninja.katana_pose(ninja.home_q).translation()


def request_for(ninja, seed: int, earliest_start_s: float = 0.1) -> PlanRequest:
    p0 = ninja.katana_pose(ninja.home_q).translation()
    (launch,) = sample_launches(LaunchConfig(), 1, p0, np.random.default_rng(seed))
    return PlanRequest(prediction=launch.prediction(0.075), start_q=ninja.home_q,
                       earliest_start_s=earliest_start_s, plan_time_s=0.0, latest_cut_s=3.7,
                       paper_target_W=launch.target_W, paper_target_time_s=launch.target_time_s)


def test_waypoints_follow_the_flat_slope(p0):
    target = p0 + np.array([0.05, 0.4, -0.06])
    start, cut, end = paper.slicing_waypoints(p0, target)
    flat = np.array([0.0, 0.4, -0.06]) / math.hypot(0.4, 0.06)
    np.testing.assert_allclose(start.position_W, p0)
    assert start.rotation_W is None
    np.testing.assert_allclose(cut.position_W, target)
    np.testing.assert_allclose(end.position_W, target + 0.25 * flat)
    rpy = RollPitchYaw(cut.rotation_W)
    # p0_y < p_y: roll 0; pitch = atan2(-flat_z, |flat_xy|); yaw = atan2(flat_y, flat_x) = π/2.
    assert rpy.roll_angle() == pytest.approx(0.0, abs=1e-9)
    assert rpy.pitch_angle() == pytest.approx(math.atan2(-flat[2], abs(flat[1])))
    assert rpy.yaw_angle() == pytest.approx(math.pi / 2)
    np.testing.assert_array_equal(end.rotation_W.matrix(), cut.rotation_W.matrix())


def test_roll_flips_when_the_target_is_on_the_other_side(p0):
    _, cut, _ = paper.slicing_waypoints(p0, p0 + np.array([0.0, -0.4, 0.05]))
    assert abs(RollPitchYaw(cut.rotation_W).roll_angle()) == pytest.approx(math.pi)


def test_ik_plan_pins_the_cut_knot_and_shifts_by_dt(ninja):
    request = request_for(ninja, seed=0)
    planner = paper.PaperPlanner(ninja, solver="ik")
    plan = planner.plan(request)
    assert isinstance(plan, SwingPlan)
    assert plan.success, plan.message
    assert plan.solver == "paper-ik"
    t_f = request.paper_target_time_s
    # Three knots evenly over 0.1 s; the nearest (the cut knot, 0.05 s in) passes p at t_f + dt.
    swing_start = t_f + paper.TIME_SHIFT_DT_S - 0.05
    assert plan.predicted_cut_time_s == pytest.approx(t_f - 0.05)
    assert plan.end_time_s == pytest.approx(swing_start + paper.IK_SWING_DURATION_S)
    # The arm may go to the start pose as soon as the plan is in hand (the notebook's driver did).
    assert plan.start_time_s == pytest.approx(request.earliest_start_s)
    local_cut = plan.predicted_cut_time_s - plan.start_time_s
    q_cut = plan.trajectory.value(local_cut)[:, 0]
    X_WK = ninja.katana_pose(q_cut)
    np.testing.assert_allclose(X_WK.translation(), request.paper_target_W + [0.0, 0.0, 0.005], atol=1e-4)
    _, cut_waypoint, _ = paper.slicing_waypoints(ninja.katana_pose(ninja.home_q).translation(),
                                                 request.paper_target_W)
    angle = cut_waypoint.rotation_W.InvertAndCompose(X_WK.rotation()).ToAngleAxis().angle()
    assert angle <= paper.ORIENTATION_TOLERANCE_RAD + 1e-6
    # Before the swing the trajectory holds its first knot, with zero velocity.
    hold = 0.5 * (swing_start - plan.start_time_s)
    np.testing.assert_allclose(plan.trajectory.EvalDerivative(hold, 1)[:, 0], 0.0, atol=1e-12)


def test_ik_plan_without_early_move_starts_at_the_shifted_knot(ninja):
    request = request_for(ninja, seed=0)
    plan = paper.PaperPlanner(ninja, solver="ik", move_to_start_early=False).plan(request)
    assert plan.success
    assert plan.start_time_s == pytest.approx(request.paper_target_time_s - 0.05 - 0.05)
    assert plan.end_time_s - plan.start_time_s == pytest.approx(0.1)


def test_ik_failure_at_the_end_waypoint_is_reported(ninja):
    # Seed 1's end waypoint is out of reach with the pinned position and orientation (as in the notebook).
    plan = paper.PaperPlanner(ninja, solver="ik").plan(request_for(ninja, seed=1))
    assert not plan.success
    assert plan.trajectory is None
    assert "end waypoint" in plan.message
    assert plan.attempts == 2 + paper.IK_TRIES


def test_kto_plan_is_sampled_at_35_hz_and_shifted(ninja):
    request = request_for(ninja, seed=0)
    plan = paper.PaperPlanner(ninja, solver="kto").plan(request)
    assert plan.success, plan.message
    assert plan.solver == "paper-kto"
    assert plan.predicted_cut_time_s == pytest.approx(request.paper_target_time_s + paper.TIME_SHIFT_DT_S)
    duration = plan.end_time_s - plan.start_time_s
    swing_s = float(plan.message.split("swing of ")[1].split(" s")[0])
    assert paper.KTO_DURATION_BOUNDS_S[0] - 1e-3 <= swing_s <= paper.KTO_DURATION_BOUNDS_S[1]
    assert duration >= swing_s
    # The shift puts one 1/35 s sample exactly at t_f + dt; the samples are the trajectory's breaks.
    breaks = np.array(plan.trajectory.get_segment_times()) + plan.start_time_s
    assert np.min(np.abs(breaks - plan.predicted_cut_time_s)) < 1e-9
    spacing = np.diff(breaks[1:])
    assert np.all(spacing <= paper.KTO_SAMPLE_PERIOD_S + 1e-9)


def test_too_late_when_the_shifted_start_has_passed(ninja):
    request = request_for(ninja, seed=0, earliest_start_s=0.0)
    late = PlanRequest(prediction=request.prediction, start_q=request.start_q,
                       earliest_start_s=request.paper_target_time_s - 0.05, plan_time_s=0.0,
                       latest_cut_s=3.7, paper_target_W=request.paper_target_W,
                       paper_target_time_s=request.paper_target_time_s)
    plan = paper.PaperPlanner(ninja, solver="ik").plan(late)
    assert not plan.success
    assert plan.message == "too late"


def test_without_a_launch_target_the_path_point_nearest_p0_is_used(ninja, p0):
    prediction = FruitPrediction(fruit_id=0, reference_time_s=0.0, position_W=p0 + [0.0, 0.4, -3.0],
                                 velocity_W=np.array([0.0, 0.0, 8.0]))
    request = PlanRequest(prediction=prediction, start_q=ninja.home_q, earliest_start_s=0.1, plan_time_s=0.0,
                          latest_cut_s=3.7)
    target, arrival = paper.paper_target(request, p0)
    expected = paper.nearest_time_on_path(prediction, p0, 0.1, 3.7)
    assert arrival == pytest.approx(expected)
    np.testing.assert_allclose(target, prediction.position_at(arrival))
    assert abs(target[2] - p0[2]) < 0.05
