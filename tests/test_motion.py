"""The limits our planners check a swing against (``motion.MotionLimits``) and the wave planner's torque check:
each limit on its own, on both sides, just inside and just outside."""

from __future__ import annotations

import numpy as np
import pytest

from fruitninja.cutting import cut_requirements
from fruitninja.planning.motion import (
    ACCELERATION_LIMITS,
    POSITION_MARGIN_RAD,
    SAMPLES_PER_SEGMENT,
    TORQUE_SHARE,
    ArmState,
    MotionLimits,
    Segment,
)
from fruitninja.planning.wave import WavePlanner
from tests.conftest import oracle_scenario

LIMITS = MotionLimits(q_lower=np.array([-1.0, -2.0]), q_upper=np.array([1.0, 0.5]), v_limit=np.array([2.0, 3.0]),
                      a_limit=np.array([10.0, 20.0]), tau_limit=np.array([5.0, 5.0]))
"""Two joints with limits of different sizes, so a check against the wrong joint's limit shows."""

JUST = 1e-6
"""Far beyond the check's tolerance (1e-9), far below any real motion."""


def _samples(q=(0.0, 0.0), v=(0.0, 0.0), a=(0.0, 0.0)):
    """One sample (1, joints) of each of q, q̇, q̈."""
    return tuple(np.array([x], dtype=float) for x in (q, v, a))


def test_samples_within_every_limit_are_ok():
    """A state at rest in the middle, and every limit met exactly (both signs of speed and acceleration)."""
    assert LIMITS.kinematics_ok(*_samples())
    q = np.array([[-1.0, -2.0], [1.0, 0.5]])
    v = np.array([[2.0, -3.0], [-2.0, 3.0]])
    a = np.array([[-10.0, 20.0], [10.0, -20.0]])
    assert LIMITS.kinematics_ok(q, v, a)
    assert LIMITS.kinematics_ok(q + 5e-10 * np.array([[-1, -1], [1, 1]]), v, a), "within the 1e-9 tolerance"


@pytest.mark.parametrize("joint", [0, 1])
@pytest.mark.parametrize("quantity", ["q_low", "q_high", "v_plus", "v_minus", "a_plus", "a_minus"])
def test_each_limit_just_exceeded_on_one_joint_fails(quantity, joint):
    """Any one of position (both ends), speed and acceleration (both signs) just past its limit, on either
    joint, with everything else well inside, makes the samples fail; just inside, they pass."""
    bound = {"q_low": LIMITS.q_lower, "q_high": LIMITS.q_upper, "v_plus": LIMITS.v_limit,
             "v_minus": -LIMITS.v_limit, "a_plus": LIMITS.a_limit, "a_minus": -LIMITS.a_limit}[quantity][joint]
    outward = -1.0 if quantity in ("q_low", "v_minus", "a_minus") else 1.0
    for offset, ok in ((-JUST, True), (JUST, False)):
        values = {"q": [0.0, 0.0], "v": [0.0, 0.0], "a": [0.0, 0.0]}
        values[quantity[0]][joint] = bound + outward * offset
        assert bool(LIMITS.kinematics_ok(*_samples(**values))) is ok, (quantity, joint, offset)


def test_one_bad_sample_among_many_fails():
    """Every sample is checked, not only the first or the last."""
    q = np.zeros((5, 2))
    v = np.zeros((5, 2))
    a = np.zeros((5, 2))
    assert LIMITS.kinematics_ok(q, v, a)
    v[2, 1] = 3.0 + JUST
    assert not LIMITS.kinematics_ok(q, v, a)


def test_batches_of_motions_get_one_answer_each():
    """(motions, samples, joints) arrays give one verdict per motion."""
    q = np.zeros((3, 4, 2))
    v = np.zeros((3, 4, 2))
    a = np.zeros((3, 4, 2))
    q[0, 3, 0] = 1.1
    a[2, 0, 1] = -25.0
    np.testing.assert_array_equal(LIMITS.kinematics_ok(q, v, a), [False, True, False])


def _rest_to_rest(delta: np.ndarray, duration: float) -> Segment:
    return Segment.between(ArmState.at_rest(np.zeros(2)), ArmState.at_rest(delta), duration)


def test_segment_ok_judges_the_segment_at_its_sample_points():
    """A rest-to-rest quintic peaks at 1.875·Δ/T speed at its middle (a sample point): a move whose peak is
    just under the speed limit keeps it, just over it does not; a move out of the position range fails too."""
    duration = 1.0
    v_peak = 1.875 / duration
    under = _rest_to_rest(np.array([0.0, (3.0 - 1e-4) / v_peak]), duration)
    over = _rest_to_rest(np.array([0.0, (3.0 + 1e-4) / v_peak]), duration)
    # Joint 1 moves 1.6 rad: a position range that fits it.
    limits = MotionLimits(q_lower=np.array([-1.0, -2.0]), q_upper=np.array([1.0, 2.0]), v_limit=LIMITS.v_limit,
                          a_limit=LIMITS.a_limit, tau_limit=LIMITS.tau_limit)
    assert limits.segment_ok(under)
    assert not limits.segment_ok(over)
    assert isinstance(limits.segment_ok(under), bool)
    _, _, v, _ = over.sample()
    assert len(v) == SAMPLES_PER_SEGMENT + 1
    # Position: a rest-to-rest move ending past q_upper (slow enough for speed and acceleration).
    assert not limits.segment_ok(_rest_to_rest(np.array([1.0 + 1e-3, 0.0]), 3.0))
    assert limits.segment_ok(_rest_to_rest(np.array([1.0 - 1e-3, 0.0]), 3.0))


def test_segment_ok_catches_acceleration_inside_the_segment():
    """A quick short move stays within speed and position but not acceleration (peak 5.77·Δ/T²)."""
    duration = 0.2
    fits = _rest_to_rest(np.array([0.8 * 10.0 * duration**2 / 5.7735, 0.0]), duration)
    too_hard = _rest_to_rest(np.array([1.2 * 10.0 * duration**2 / 5.7735, 0.0]), duration)
    assert LIMITS.segment_ok(fits)
    assert not LIMITS.segment_ok(too_hard)


def test_limits_for_the_arm_are_the_iiwa_limits_with_margins(ninja):
    """Positions keep POSITION_MARGIN_RAD inside, speeds scale by the fraction, torques keep TORQUE_SHARE."""
    limits = MotionLimits.for_arm(ninja, 0.7)
    np.testing.assert_allclose(limits.q_lower, ninja.q_lower + POSITION_MARGIN_RAD)
    np.testing.assert_allclose(limits.q_upper, ninja.q_upper - POSITION_MARGIN_RAD)
    assert np.all(limits.q_lower > ninja.q_lower) and np.all(limits.q_upper < ninja.q_upper)
    np.testing.assert_allclose(limits.v_limit, 0.7 * ninja.v_max)
    np.testing.assert_array_equal(limits.a_limit, ACCELERATION_LIMITS)
    np.testing.assert_allclose(limits.tau_limit, TORQUE_SHARE * ninja.tau_max)
    assert 0.0 < TORQUE_SHARE < 1.0 and POSITION_MARGIN_RAD > 0.0
    limits.a_limit[0] = 0.0
    assert ACCELERATION_LIMITS[0] > 0.0, "each limit set has its own acceleration limits"


def _torque_limits(tau_limit: np.ndarray) -> MotionLimits:
    wide = np.full(7, 100.0)
    return MotionLimits(-wide, wide, wide, wide, np.asarray(tau_limit, dtype=float))


def _two_states(ninja):
    """Two arm states (each row one sample) and their inverse-dynamics torques."""
    q = np.array([ninja.home_q, ninja.home_q + 0.3])
    v = np.array([np.full(7, 0.5), np.full(7, -0.8)])
    a = np.array([np.linspace(-3.0, 3.0, 7), np.linspace(4.0, -4.0, 7)])
    tau = np.array([ninja.inverse_dynamics(*state) for state in zip(q, v, a, strict=True)])
    return q, v, a, tau


def test_torques_ok_accepts_torques_at_the_limit_and_rejects_just_over(ninja):
    """The limit is |τ| ≤ tau_limit for every sample and joint: with the limit set to the largest |τ| the
    samples need, they pass; a hair less on any one joint (where that joint's largest |τ| is, of either
    sign) fails."""
    q, v, a, tau = _two_states(ninja)
    need = np.max(np.abs(tau), axis=0)
    assert _torque_limits(need).torques_ok(ninja, q, v, a)
    signs = set()
    for joint in range(7):
        limit = need.copy()
        limit[joint] -= 1e-6
        assert not _torque_limits(limit).torques_ok(ninja, q, v, a), joint
        sample = int(np.argmax(np.abs(tau[:, joint])))
        signs.add(np.sign(tau[sample, joint]))
    assert signs == {-1.0, 1.0}, "the joints' largest torques include both signs"


def test_torques_ok_checks_every_sample(ninja):
    """Only the second sample needs more than the limits allow: the check fails."""
    q, v, a, tau = _two_states(ninja)
    first_only = np.abs(tau[0]) + 1e-6
    assert _torque_limits(first_only).torques_ok(ninja, q[:1], v[:1], a[:1])
    assert np.any(np.abs(tau[1]) > first_only)
    assert not _torque_limits(first_only).torques_ok(ninja, q, v, a)
    assert not _torque_limits(first_only).torques_ok(ninja, q[::-1], v[::-1], a[::-1])


@pytest.fixture(scope="module")
def wave_planner(ninja):
    scenario = oracle_scenario()
    return WavePlanner(ninja, scenario.planner, cut_requirements(scenario))


def _swing(ninja, offset: float, duration: float) -> Segment:
    return Segment.between(ArmState.at_rest(ninja.home_q), ArmState.at_rest(ninja.home_q + offset), duration)


def _planner_with_torque_limit(planner: WavePlanner, tau_limit: np.ndarray) -> WavePlanner:
    copy = WavePlanner.__new__(WavePlanner)
    copy.__dict__.update(planner.__dict__)
    limits = planner.limits
    copy.limits = MotionLimits(limits.q_lower, limits.q_upper, limits.v_limit, limits.a_limit, tau_limit)
    return copy


def test_torque_failure_names_the_first_segment_over_the_limits(ninja, wave_planner):
    """Index of the first segment whose torques exceed the limits; None when every segment keeps them."""
    gentle, hard = _swing(ninja, 0.05, 1.0), _swing(ninja, 0.5, 0.25)
    hold = Segment.hold(ninja.home_q, 0.2)
    gentle_need = np.max(np.abs([ninja.inverse_dynamics(*s) for s in zip(*gentle.sample(60)[1:], strict=True)]),
                         axis=0)
    planner = _planner_with_torque_limit(wave_planner, gentle_need * 1.05)
    assert planner._torque_failure([gentle, gentle]) is None
    assert planner._torque_failure([]) is None
    assert planner._torque_failure([hard, gentle]) == 0
    assert planner._torque_failure([gentle, hard]) == 1
    assert planner._torque_failure([gentle, hold, gentle, hard, hard]) == 3


def test_torque_failure_skips_holds(ninja, wave_planner):
    """A hold is not checked (the arm holds still after its swing): even with limits a hold would exceed,
    only the swings count, and a swing after the hold still is."""
    hold = Segment.hold(ninja.home_q, 0.3)
    gravity = np.abs(ninja.inverse_dynamics(ninja.home_q, np.zeros(7), np.zeros(7)))
    planner = _planner_with_torque_limit(wave_planner, 0.5 * gravity + 1e-3)
    assert planner._torque_failure([hold]) is None
    assert planner._torque_failure([hold, hold]) is None
    assert planner._torque_failure([hold, _swing(ninja, 0.05, 1.0)]) == 1


def test_torque_failure_catches_a_short_overload_inside_a_segment(ninja, wave_planner):
    """The check samples the inside of a segment, not only its ends (which are at rest): a quick move whose
    acceleration torques exceed the limits only mid-motion fails."""
    swing = _swing(ninja, 0.3, 0.3)
    at_rest = [np.abs(ninja.inverse_dynamics(q, np.zeros(7), np.zeros(7))) for q in (swing.start.q, swing.end.q)]
    planner = _planner_with_torque_limit(wave_planner, np.maximum(*at_rest) + 0.5)
    assert planner._torque_failure([swing]) == 0


def test_the_quickest_segment_with_a_planning_model_is_the_quickest_whose_torques_fit(ninja):
    """Without a model the quickest segment only keeps the kinematic limits; with one (the planners' limits)
    it is the quickest that also keeps the torque limits. A fast swing of the shoulder and elbow from home
    shows the difference."""
    from dataclasses import replace

    from fruitninja.planning.motion import shortest_segment

    limits = MotionLimits.for_arm(ninja, 0.9)
    # Torque limits low enough that the kinematically quickest swing breaks them.
    tight = replace(limits, tau_limit=0.3 * ninja.tau_max)
    kinematic = replace(tight, ninja=None)
    start = ArmState.at_rest(ninja.home_q)
    end_q = ninja.home_q + np.array([0.3, -0.4, 0.3, 0.9, 0.0, 0.0, 0.0])
    end_v = np.array([1.2, -1.3, 1.3, 1.9, 0.0, 0.0, 0.0])
    quickest = shortest_segment(start, end_q, end_v, kinematic, start_acceleration="natural")
    fitting = shortest_segment(start, end_q, end_v, tight, start_acceleration="natural")
    assert quickest is not None and fitting is not None
    assert not tight.segment_torques_ok(ninja, quickest)
    assert fitting.duration > quickest.duration
    _, q, v, a = fitting.sample(max(8, int(np.ceil(fitting.duration * 60.0))))
    assert tight.torques_ok(ninja, q, v, a)
    np.testing.assert_allclose(fitting.end.q, end_q)
    np.testing.assert_allclose(fitting.end.v, end_v)


def test_a_cruise_keeps_the_limits_and_beats_the_cubic_on_a_long_move():
    """``cruise_segments``: rest to rest along the line between, the limiting joint at its speed limit for
    most of the way, so a long move takes less than the quickest cubic; a short one reaches no cruise."""
    from fruitninja.planning.motion import cruise_segments, shortest_segment

    start, end = np.array([-0.9, 0.4]), np.array([0.9, -1.8])
    cruise = cruise_segments(start, end, LIMITS)
    assert cruise is not None and len(cruise) == 3
    np.testing.assert_allclose(cruise[0].start.q, start)
    np.testing.assert_allclose(cruise[-1].end.q, end)
    assert not np.any(cruise[0].start.v) and not np.any(cruise[-1].end.v)
    assert all(LIMITS.segment_ok(s) for s in cruise)
    np.testing.assert_allclose(np.max(np.abs(cruise[1].start.v) / LIMITS.v_limit), 1.0)
    cubic = shortest_segment(ArmState.at_rest(start), end, np.zeros(2), LIMITS, start_acceleration="natural")
    assert sum(s.duration for s in cruise) < 0.85 * cubic.duration
    short = cruise_segments(start, start + np.array([0.01, 0.0]), LIMITS)
    assert len(short) == 2 and all(LIMITS.segment_ok(s) for s in short)


def test_fit_chain_bends_knots_just_enough_to_keep_the_limits():
    """Quintics through fixed knots can overshoot a speed limit between them (here joint 0, just after its
    start at the limit): ``fit_chain`` moves the interior knots so every segment keeps the limits,
    keeps the ends (the start state and the last knot's q and q̇) exactly, leaves a joint that was within its
    limits untouched, and answers None when no knots can (an end speed beyond the limit)."""
    from fruitninja.planning.motion import fit_chain

    limits = MotionLimits(q_lower=np.array([-5.0, -5.0]), q_upper=np.array([5.0, 5.0]), v_limit=np.array([2.0, 3.0]),
                          a_limit=np.array([40.0, 40.0]), tau_limit=np.array([5.0, 5.0]))
    times = np.linspace(0.0, 0.6, 7)
    # Joint 0 samples a swing at the speed limit at its start (2 rad/s), with no acceleration given at the knots.
    states = [ArmState(np.array([0.5 * np.sin(4.0 * t), 0.1 * t]), np.array([2.0 * np.cos(4.0 * t), 0.1]), np.zeros(2))
              for t in times]
    durations = np.diff(times)
    pieces = [Segment.between(a, b, d) for a, b, d in zip(states[:-1], states[1:], durations, strict=True)]
    assert not all(limits.segment_ok(s) for s in pieces), "the chain as asked leaves the speed limit"
    fitted = fit_chain(states, durations, limits)
    assert fitted is not None
    assert all(limits.segment_ok(s) for s in fitted)
    assert len(fitted) == len(pieces)
    np.testing.assert_allclose([s.duration for s in fitted], durations)
    for name in ("q", "v", "a"):
        np.testing.assert_array_equal(getattr(fitted[0].start, name), getattr(states[0], name))
    np.testing.assert_allclose(fitted[-1].end.q, states[-1].q)
    np.testing.assert_allclose(fitted[-1].end.v, states[-1].v)
    for segment, piece in zip(fitted, pieces, strict=True):
        np.testing.assert_array_equal(segment.coefficients[:, 1], piece.coefficients[:, 1]), "joint 1 untouched"
    too_fast = [*states[:-1], ArmState(states[-1].q, np.array([2.5, 0.1]), np.zeros(2))]
    assert fit_chain(too_fast, durations, limits) is None


def test_fit_chain_gives_the_same_knots_when_daqp_cannot_tell(monkeypatch):
    """Where DAQP gives no clear answer, fit_chain solves the same QP with Clarabel: the same knots."""
    import fruitninja.planning.motion as motion

    limits = MotionLimits(q_lower=np.array([-5.0]), q_upper=np.array([5.0]), v_limit=np.array([2.0]),
                          a_limit=np.array([40.0]), tau_limit=np.array([5.0]))
    times = np.linspace(0.0, 0.6, 7)
    states = [ArmState(np.array([0.5 * np.sin(4.0 * t)]), np.array([2.0 * np.cos(4.0 * t)]), np.zeros(1))
              for t in times]
    by_daqp = motion.fit_chain(states, np.diff(times), limits)

    def unanswered(*args, **kwargs):
        raise motion.QpUnansweredError("iteration limit")

    monkeypatch.setattr(motion, "small_qp", unanswered)
    by_clarabel = motion.fit_chain(states, np.diff(times), limits)
    assert by_daqp is not None and by_clarabel is not None
    for a, b in zip(by_daqp, by_clarabel, strict=True):
        for name in ("q", "v", "a"):
            np.testing.assert_allclose(getattr(a.end, name), getattr(b.end, name), rtol=1e-5, atol=1e-5)
