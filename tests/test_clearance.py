"""The blade's clearance of predicted paths (``planning.clearance``): where the blade is along a motion, the
gap between its box and a sphere, the margin a fruit or a bomb needs (growing with the prediction's
uncertainty, capped), and the early-strike check of the fruit being cut (with its uncertainty where the
blade passes it soon)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix

from fruitninja.planning.clearance import (
    BOMB_CLEARANCE_M,
    FRUIT_CLEARANCE_M,
    REST_HORIZON_S,
    REST_SAMPLE_SPACING_S,
    TARGET_CLEARANCE_CUTOFF_S,
    TARGET_CLEARANCE_M,
    TARGET_UNCERTAINTY_HORIZON_S,
    UNCERTAINTY_CAP_M,
    BladeSweep,
    Clearance,
    Harm,
)
from fruitninja.planning.motion import ArmState, Segment
from fruitninja.planning.types import FruitPrediction

R_TILTED = RotationMatrix(RollPitchYaw(0.4, -0.7, 1.1)).matrix()
"""A rotation that is not its own inverse: a check that rotated the wrong way would show."""

RADIUS = 0.05


@pytest.fixture(scope="module")
def clearance(ninja) -> Clearance:
    return Clearance(ninja)


def _half_size(ninja) -> np.ndarray:
    blade = ninja.blade
    return 0.5 * np.array([blade.width, blade.y_max - blade.y_min, blade.thickness])


def _prediction(covariance=None, is_bomb=False, reference_time_s=0.0) -> FruitPrediction:
    return FruitPrediction(fruit_id=1, reference_time_s=reference_time_s, position_W=np.array([0.3, -0.2, 1.1]),
                           velocity_W=np.array([0.5, 0.2, 3.0]),
                           covariance=np.zeros((6, 6)) if covariance is None else covariance,
                           radius_m=RADIUS, is_bomb=is_bomb)


def _sweep_around(ninja, prediction: FruitPrediction, times, offsets_K) -> BladeSweep:
    """A blade that moves so the object's centre is at ``offsets_K[i]`` from the blade box's centre (in K)
    at ``times[i]``."""
    times = np.asarray(times, dtype=float)
    centre_K = np.asarray(ninja.blade.centre_K) + np.asarray(offsets_K, dtype=float)
    R = np.broadcast_to(R_TILTED, (len(times), 3, 3))
    origins = prediction.position_at(times) - np.einsum("ij,nj->ni", R_TILTED, centre_K)
    return BladeSweep(times, R, origins)


def test_gap_is_the_distance_from_the_sphere_to_the_box(ninja, clearance):
    """Beyond each face (x: edge, y: tip and guard ends, z: flat) and beyond an edge of the box, the gap is
    the centre's distance to the box less the radius; inside the box it is −radius."""
    half = _half_size(ninja)
    prediction = _prediction()
    offsets = [
        (half[0] + 0.2, 0.0, 0.0), (-half[0] - 0.1, 0.01, 0.001),
        (0.0, half[1] + 0.12, 0.0), (0.005, -half[1] - 0.07, 0.0),
        (0.0, 0.2, half[2] + 0.09), (0.0, -0.1, -half[2] - 0.06),
        (half[0] + 0.03, 0.0, half[2] + 0.04),
        (0.0, 0.0, 0.0), (half[0] - 1e-3, 0.3, 0.0),
    ]
    expected = [0.2, 0.1, 0.12, 0.07, 0.09, 0.06, 0.05, 0.0, 0.0]
    times = 0.1 * np.arange(len(offsets))
    gaps = clearance.gaps(_sweep_around(ninja, prediction, times, offsets), prediction)
    np.testing.assert_allclose(gaps, np.array(expected) - RADIUS, atol=1e-12)


def test_margins_without_uncertainty_are_the_kind_margins(ninja):
    """An exact prediction (zero covariance) needs FRUIT_CLEARANCE_M from a fruit and the larger
    BOMB_CLEARANCE_M from a bomb, at every sample."""
    sweep = BladeSweep(np.array([0.0, 0.5, 1.0]), np.zeros((3, 3, 3)), np.zeros((3, 3)))
    np.testing.assert_array_equal(Clearance.margins(sweep, _prediction()), [FRUIT_CLEARANCE_M] * 3)
    np.testing.assert_array_equal(Clearance.margins(sweep, _prediction(is_bomb=True)), [BOMB_CLEARANCE_M] * 3)
    assert BOMB_CLEARANCE_M > FRUIT_CLEARANCE_M > 0.0


def _covariance(position_var, velocity_var, cross) -> np.ndarray:
    covariance = np.zeros((6, 6))
    covariance[:3, :3] = position_var * np.eye(3)
    covariance[3:, 3:] = velocity_var * np.eye(3)
    covariance[:3, 3:] = covariance[3:, :3] = cross * np.eye(3)
    return covariance


@pytest.mark.parametrize("is_bomb", [False, True])
def test_margins_grow_with_two_sigma_of_the_predicted_centre(is_bomb):
    """The margin is the kind's plus 2σ of the centre propagated to each sample (position, velocity and
    their correlation; before and after the reference time), so it grows as the prediction reaches further."""
    prediction = _prediction(_covariance(4e-5, 1e-4, 3e-5), is_bomb=is_bomb, reference_time_s=1.0)
    times = np.array([0.2, 0.9, 1.0, 1.3, 1.8])
    margins = Clearance.margins(BladeSweep(times, np.zeros((5, 3, 3)), np.zeros((5, 3))), prediction)
    base = BOMB_CLEARANCE_M if is_bomb else FRUIT_CLEARANCE_M
    expected = [base + 2.0 * prediction.position_std_at(t) for t in times]
    assert max(expected) - base < UNCERTAINTY_CAP_M, "the cap plays no part here"
    np.testing.assert_allclose(margins, expected, rtol=1e-12)
    assert margins[2] == pytest.approx(base + 2.0 * np.sqrt(3 * 4e-5))
    assert np.all(np.diff(margins[2:]) > 0.0)


def test_margins_are_capped_and_never_nan():
    """A vague prediction adds at most UNCERTAINTY_CAP_M; a covariance whose propagated variance goes
    negative (not a proper covariance) adds nothing rather than nan."""
    vague = _prediction(_covariance(1.0, 1.0, 0.0))
    times = np.array([0.0, 0.5])
    sweep = BladeSweep(times, np.zeros((2, 3, 3)), np.zeros((2, 3)))
    np.testing.assert_array_equal(Clearance.margins(sweep, vague), [FRUIT_CLEARANCE_M + UNCERTAINTY_CAP_M] * 2)
    np.testing.assert_array_equal(Clearance.margins(sweep, _prediction(_covariance(1.0, 1.0, 0.0), is_bomb=True)),
                                  [BOMB_CLEARANCE_M + UNCERTAINTY_CAP_M] * 2)
    # Variance 3e-6 − 6e-5·t: small and positive at t = 0, negative at t = 0.5.
    odd = _prediction(_covariance(1e-6, 0.0, -1e-5))
    margins = Clearance.margins(sweep, odd)
    assert margins[0] == pytest.approx(FRUIT_CLEARANCE_M + 2.0 * np.sqrt(3e-6))
    assert margins[1] == FRUIT_CLEARANCE_M


def test_collides_when_the_gap_is_within_the_margin(ninja, clearance):
    """A sphere just inside the margin (fruit or bomb) anywhere along the sweep collides; just outside it
    everywhere does not."""
    half = _half_size(ninja)
    for is_bomb, margin in ((False, FRUIT_CLEARANCE_M), (True, BOMB_CLEARANCE_M)):
        prediction = _prediction(is_bomb=is_bomb)
        far = (half[0] + RADIUS + 0.5, 0.0, 0.0)
        for slack, hit in ((-1e-6, True), (1e-6, False)):
            near = (0.0, 0.0, half[2] + RADIUS + margin + slack)
            sweep = _sweep_around(ninja, prediction, [0.0, 0.1, 0.2], [far, near, far])
            assert clearance.collides(sweep, prediction) is hit, (is_bomb, slack)
    # The bomb margin is larger: a gap between the two margins collides with a bomb only.
    between = (0.0, 0.0, half[2] + RADIUS + 0.5 * (FRUIT_CLEARANCE_M + BOMB_CLEARANCE_M))
    assert not clearance.collides(_sweep_around(ninja, _prediction(), [0.0], [between]), _prediction())
    bomb = _prediction(is_bomb=True)
    assert clearance.collides(_sweep_around(ninja, bomb, [0.0], [between]), bomb)


def test_collides_uses_the_uncertain_margin(ninja, clearance):
    """A gap that clears a sure prediction's margin collides with the same prediction made uncertain."""
    half = _half_size(ninja)
    offset = (half[0] + RADIUS + FRUIT_CLEARANCE_M + 0.01, 0.0, 0.0)
    sure = _prediction()
    assert not clearance.collides(_sweep_around(ninja, sure, [0.0], [offset]), sure)
    unsure = _prediction(_covariance(1e-4, 0.0, 0.0))
    assert clearance.collides(_sweep_around(ninja, unsure, [0.0], [offset]), unsure)


def _strike_sweep(ninja, prediction, touch_time_s, gap_m):
    """Samples every 10 ms over [0, 0.5] s; the object is ``gap_m`` from the blade at ``touch_time_s`` and far
    away at the others."""
    half = _half_size(ninja)
    times = np.append(np.arange(0.0, 0.5, 0.01), touch_time_s)
    offsets = np.tile([half[0] + RADIUS + 0.3, 0.0, 0.0], (len(times), 1))
    offsets[-1] = (0.0, -0.2, -(half[2] + RADIUS + gap_m))
    return _sweep_around(ninja, prediction, times, offsets)


def test_strikes_target_early_only_before_the_cutoff(ninja, clearance):
    """Coming within TARGET_CLEARANCE_M of the fruit being cut counts before the last
    TARGET_CLEARANCE_CUTOFF_S of the approach, not after (that is the cut itself)."""
    prediction = _prediction()
    cut = 0.45
    gap = TARGET_CLEARANCE_M - 1e-4
    early = cut - TARGET_CLEARANCE_CUTOFF_S - 1e-3
    late = cut - TARGET_CLEARANCE_CUTOFF_S + 1e-3
    assert clearance.strikes_target_early(_strike_sweep(ninja, prediction, early, gap), prediction, cut)
    assert not clearance.strikes_target_early(_strike_sweep(ninja, prediction, late, gap), prediction, cut)
    assert not clearance.strikes_target_early(_strike_sweep(ninja, prediction, cut, -0.02), prediction, cut)


def test_strikes_target_early_needs_the_gap_under_the_target_clearance(ninja, clearance):
    """Just under TARGET_CLEARANCE_M is a strike, just over is not (the fruit margin does not apply)."""
    prediction = _prediction()
    assert clearance.strikes_target_early(_strike_sweep(ninja, prediction, 0.2, TARGET_CLEARANCE_M - 1e-6),
                                          prediction, 0.45)
    assert not clearance.strikes_target_early(_strike_sweep(ninja, prediction, 0.2, TARGET_CLEARANCE_M + 1e-6),
                                              prediction, 0.45)
    assert TARGET_CLEARANCE_M < FRUIT_CLEARANCE_M


def test_strikes_target_early_is_false_when_the_whole_sweep_is_within_the_cutoff(ninja, clearance):
    """A sweep that starts within the cutoff of the cut has nothing to check, even touching the fruit."""
    prediction = _prediction()
    sweep = _sweep_around(ninja, prediction, [0.43, 0.44, 0.45], [(0.0, 0.0, 0.0)] * 3)
    assert not clearance.strikes_target_early(sweep, prediction, 0.45)
    assert clearance.strikes_target_early(sweep, prediction, 0.45 + TARGET_CLEARANCE_CUTOFF_S + 0.005)


def test_strikes_target_early_keeps_two_sigma_of_a_fruit_passing_soon(ninja, clearance):
    """Passing the fruit being cut well before its cut (a fruit rising fast through the arm's way to a cut on
    its way down), the blade keeps TARGET_CLEARANCE_M plus the prediction's 2σ there when that passage is
    within TARGET_UNCERTAINTY_HORIZON_S of the track's last frame; further ahead, later frames will know better, and
    TARGET_CLEARANCE_M alone counts."""
    unsure = _prediction(_covariance(1e-3, 0.0, 0.0))
    two_sigma = 2.0 * unsure.position_std_at(0.0)
    gap = TARGET_CLEARANCE_M + 0.5 * two_sigma
    cut = 1.5
    assert clearance.strikes_target_early(_strike_sweep(ninja, unsure, 0.2, gap), unsure, cut)
    assert not clearance.strikes_target_early(_strike_sweep(ninja, unsure, 0.2, TARGET_CLEARANCE_M + two_sigma
                                                            + 1e-4), unsure, cut)
    assert not clearance.strikes_target_early(_strike_sweep(ninja, unsure, TARGET_UNCERTAINTY_HORIZON_S + 0.05, gap),
                                              unsure, cut)
    sure = _prediction()
    assert not clearance.strikes_target_early(_strike_sweep(ninja, sure, 0.2, gap), sure, cut)


def _moving_segment(ninja, duration: float) -> Segment:
    start = ArmState.at_rest(ninja.home_q)
    return Segment.between(start, ArmState.at_rest(ninja.home_q + np.linspace(0.1, 0.4, 7)), duration)


def _pose(ninja, q):
    X = ninja.katana_pose(q)
    return X.rotation().matrix(), X.translation()


def test_sweep_along_segments_follows_the_blade(ninja):
    """Times run on from ``start_s`` segment after segment, sampled at most ``spacing_s`` apart (both ends of
    each segment included); the poses are the katana's at the segment's q at each time."""
    moving = _moving_segment(ninja, 0.095)
    hold = Segment.hold(moving.end.q, 0.04)
    sweep = BladeSweep.along(ninja, 2.0, [moving, hold], spacing_s=0.01)
    # 0.095 s at 0.01 s: 11 points; 0.04 s: 5 points.
    assert len(sweep.times) == 16 and sweep.R_WK.shape == (16, 3, 3) and sweep.p_WK.shape == (16, 3)
    np.testing.assert_allclose(sweep.times[:11], np.linspace(2.0, 2.095, 11))
    np.testing.assert_allclose(sweep.times[11:], np.linspace(2.095, 2.135, 5))
    for i in (0, 4, 10):
        R, p = _pose(ninja, _evaluate(moving, sweep.times[i] - 2.0))
        np.testing.assert_allclose(sweep.R_WK[i], R, atol=1e-12)
        np.testing.assert_allclose(sweep.p_WK[i], p, atol=1e-12)
    R_end, p_end = _pose(ninja, moving.end.q)
    for i in range(11, 16):
        np.testing.assert_allclose(sweep.R_WK[i], R_end, atol=1e-9)
        np.testing.assert_allclose(sweep.p_WK[i], p_end, atol=1e-9)
    assert np.linalg.norm(sweep.p_WK[0] - sweep.p_WK[10]) > 0.05, "the blade moved"


def _evaluate(segment: Segment, t: float) -> np.ndarray:
    powers = t ** np.arange(6)
    return powers @ segment.coefficients


def test_sweep_along_samples_each_segment_at_its_spacing(ninja):
    """Point counts: ⌈T/spacing⌉ + 1, at least 2 (a hold of no time keeps its two ends)."""
    moving = _moving_segment(ninja, 0.2)
    assert len(BladeSweep.along(ninja, 0.0, [moving], spacing_s=0.05).times) == 5
    assert len(BladeSweep.along(ninja, 0.0, [moving], spacing_s=0.03).times) == 8
    assert len(BladeSweep.along(ninja, 0.0, [moving]).times) == 21
    instant = Segment.hold(ninja.home_q, 0.0)
    assert len(BladeSweep.along(ninja, 1.0, [instant]).times) == 2
    assert len(BladeSweep.along(ninja, 1.0, []).times) == 0


def test_sweep_along_a_constant_speed_segment_moves(ninja):
    """A segment with only a velocity term (no acceleration terms) is a motion, not a hold."""
    coefficients = np.zeros((6, 7))
    coefficients[0] = ninja.home_q
    coefficients[1] = 1.0
    start = ArmState(ninja.home_q, np.ones(7), np.zeros(7))
    segment = Segment(start, ArmState(ninja.home_q + 0.1, np.ones(7), np.zeros(7)), 0.1, coefficients)
    sweep = BladeSweep.along(ninja, 0.0, [segment], spacing_s=0.05)
    _, p_end = _pose(ninja, ninja.home_q + 0.1)
    np.testing.assert_allclose(sweep.p_WK[-1], p_end, atol=1e-12)


def test_resting_sweep_holds_the_pose_over_the_horizon(ninja):
    """From ``start_s`` to ``start_s`` + the horizon (both included) every REST_SAMPLE_SPACING_S, always the
    katana's pose at ``q``."""
    q = ninja.home_q + 0.2
    sweep = BladeSweep.resting(ninja, q, 1.5)
    count = round(REST_HORIZON_S / REST_SAMPLE_SPACING_S) + 1
    assert len(sweep.times) == count
    assert sweep.times[0] == 1.5
    assert sweep.times[-1] == pytest.approx(1.5 + REST_HORIZON_S)
    np.testing.assert_allclose(np.diff(sweep.times), REST_SAMPLE_SPACING_S)
    R, p = _pose(ninja, q)
    np.testing.assert_allclose(sweep.R_WK, np.broadcast_to(R, (count, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(sweep.p_WK, np.broadcast_to(p, (count, 3)), atol=1e-12)
    short = BladeSweep.resting(ninja, q, 0.0, duration_s=0.1)
    np.testing.assert_allclose(short.times, [0.0, 0.02, 0.04, 0.06, 0.08, 0.1])


def test_harm_counts_the_bombs_touched_and_how_deep_the_blade_comes_into_a_bombs_margin(ninja, clearance):
    """Of the objects a motion comes too close to, the bombs it touches (gap ≤ 0) and the deepest it comes into
    a bomb's margin (margin − gap, to the cm) are counted over every sweep; fruit count only as objects."""
    half = _half_size(ninja)
    far = (half[0] + RADIUS + 0.5, 0.0, 0.0)
    bomb = _prediction(is_bomb=True)
    fruit = dataclasses.replace(_prediction(), fruit_id=2)
    near = (0.0, 0.0, half[2] + RADIUS + 0.02)  # a gap of 2 cm: within the bomb's margin, not touching
    grazing = [_sweep_around(ninja, bomb, [0.0, 0.1], [far, near]), _sweep_around(ninja, bomb, [0.2], [far])]
    harm = clearance.harm(grazing, [bomb, fruit], frozenset({1, 2}))
    assert harm == Harm(bombs_touched=0, bombs_too_close=1, bomb_intrusion_m=round(BOMB_CLEARANCE_M - 0.02, 2),
                        fruits_struck=0, objects_too_close=2)
    inside = (0.0, 0.0, 0.0)
    touching = [_sweep_around(ninja, bomb, [0.0], [far]), _sweep_around(ninja, bomb, [0.1], [inside])]
    assert clearance.harm(touching, [bomb, fruit], frozenset({1})).bombs_touched == 1
    assert clearance.harm(grazing, [bomb, fruit], frozenset({2})) == Harm(0, 0, 0.0, 0, 1)


def test_harm_counts_the_fruit_the_blade_meets_apart_from_those_it_only_passes_near(ninja, clearance):
    """A fruit whose predicted path meets the blade (gap ≤ 0) is struck; one passing within its margin is only
    too close. A bomb met counts among the bombs touched, not the fruit struck."""
    half = _half_size(ninja)
    far = (half[0] + RADIUS + 0.5, 0.0, 0.0)
    fruit = _prediction()
    near = (0.0, 0.0, half[2] + RADIUS + 0.02)  # a gap of 2 cm: within the fruit's margin, not touching
    inside = (0.0, 0.0, 0.0)
    passing = [_sweep_around(ninja, fruit, [0.0, 0.1], [far, near])]
    meeting = [_sweep_around(ninja, fruit, [0.0], [far]), _sweep_around(ninja, fruit, [0.1], [inside])]
    assert clearance.harm(passing, [fruit], frozenset({1})) == Harm(0, 0, 0.0, 0, 1)
    assert clearance.harm(meeting, [fruit], frozenset({1})) == Harm(0, 0, 0.0, 1, 1)
    assert clearance.harm(passing, [fruit], frozenset({1})) < clearance.harm(meeting, [fruit], frozenset({1}))
    bomb = _prediction(is_bomb=True)
    assert clearance.harm(meeting, [bomb], frozenset({1})).fruits_struck == 0
