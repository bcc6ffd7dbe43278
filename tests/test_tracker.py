"""The ballistic tracker on synthetic detections: the flight fit, its covariance against its Monte-Carlo
spread, robustness to bad frames, several cameras, kinds, and what cut events tell it."""

from __future__ import annotations

import numpy as np
import pytest

from fruitninja.perception.config import PerceptionConfig
from fruitninja.perception.detection import Detection, KindModel, isotropic_detection
from fruitninja.perception.tracker import BallisticTracker
from fruitninja.planning.types import GRAVITY_W, CutEvent

RADIUS = 0.075
CONFIG = PerceptionConfig()


def _flight(p0, v0, times):
    return np.asarray(p0) + np.outer(times, v0) + 0.5 * np.outer(np.asarray(times) ** 2, GRAVITY_W)


def _detection(p, sigma=0.005, **fields) -> Detection:
    return isotropic_detection(p, sigma, **{"radius_m": RADIUS, **fields})


def _track(points, times, sigma=0.001, tracker=None) -> BallisticTracker:
    tracker = tracker or BallisticTracker(CONFIG)
    for t, p in zip(times, points, strict=True):
        tracker = tracker.update(t, [_detection(p, sigma)])
    return tracker


def _event(fruit_id, time_s, point, outcome):
    return CutEvent(fruit_id=fruit_id, time_s=time_s, point_W=np.asarray(point, float), blade_speed_mps=3.0,
                    relative_speed_mps=3.0, edge_angle_deg=0.0, energy_margin_j=1.0, outcome=outcome)


P0, V0 = np.array([1.0, 1.5, -3.0]), np.array([-0.15, -0.8, 10.5])
TIMES = np.arange(30) / 30.0


def test_tracker_recovers_ballistic_state_from_noisy_points():
    rng = np.random.default_rng(4)
    times = np.arange(40) / 30.0
    points = _flight(P0, V0, times) + rng.normal(0.0, 0.005, (len(times), 3))
    tracker = BallisticTracker(CONFIG)
    for t, p in zip(times, points, strict=True):
        tracker = tracker.update(t, [_detection(p)])
    (prediction,) = tracker.predictions()
    assert prediction.observations == 40
    truth_at_cut = _flight(P0, V0, np.array([1.7]))[0]
    assert np.linalg.norm(prediction.position_at(1.7) - truth_at_cut) < 0.02
    assert np.linalg.norm(prediction.velocity_at(times[-1]) - (V0 + GRAVITY_W * times[-1])) < 0.05
    assert 0.0 < prediction.position_std_at(1.7) < 0.05


@pytest.fixture(scope="module")
def monte_carlo_predictions():
    """200 noisy flights tracked to the same point: each prediction's error at the cut and its covariance."""
    rng = np.random.default_rng(11)
    # Detections with a long axis along a viewing ray (top camera: depth is z), as the detector reports them.
    covariance = np.diag([0.003, 0.004, 0.012]) ** 2
    chol = np.linalg.cholesky(covariance)
    times = np.arange(18) / 30.0
    cut_time = 1.2
    truth = _flight(P0, V0, np.array([cut_time]))[0]
    outcomes = []
    for _ in range(200):
        tracker = BallisticTracker(CONFIG)
        for t, p in zip(times, _flight(P0, V0, times), strict=True):
            noisy = p + chol @ rng.standard_normal(3)
            tracker = tracker.update(t, [Detection(center_W=noisy, covariance_W=covariance, pixels=200, coverage=1.0,
                                                   rms_m=0.01, on_border=False, radius_m=RADIUS)])
        (prediction,) = tracker.predictions()
        outcomes.append((prediction.position_at(cut_time) - truth, prediction.position_covariance_at(cut_time)))
    return outcomes


@pytest.mark.parametrize("factor", [1.0, 100.0, 0.01])
def test_tracker_covariance_matches_its_monte_carlo_spread(monte_carlo_predictions, factor):
    """Over many noisy flights, the predicted cut point's error has the covariance the prediction states:
    the mean squared Mahalanobis distance is about 3 (3-D) and about 95% of errors lie in the 95% ellipsoid.
    The same check run on the covariance scaled by 100 (or by 1/100) fails, as it must."""
    squared = np.array([e @ np.linalg.solve(factor * c, e) for e, c in monte_carlo_predictions])
    honest = 2.3 < squared.mean() < 3.8 and 0.9 < np.mean(squared <= 7.815) <= 1.0
    assert honest == (factor == 1.0)


def test_tracker_needs_three_observations_and_coasts_through_a_gap():
    p0, v0 = np.array([0.9, -1.0, -2.0]), np.array([0.0, 0.6, 9.0])
    hidden = set(range(12, 17))  # behind the katana for five frames
    tracker = BallisticTracker(CONFIG)
    for index, (t, p) in enumerate(zip(TIMES, _flight(p0, v0, TIMES), strict=True)):
        tracker = tracker.update(t, [] if index in hidden else [_detection(p, 0.001)])
        if index < 2:
            assert tracker.predictions() == []
    (prediction,) = tracker.predictions()
    assert prediction.fruit_id == 0 and len(tracker.tracks) == 1
    assert prediction.observations == 30 - len(hidden)


def test_tracker_drops_lost_tracks_and_keeps_two_crossing_fruits_apart():
    times = np.arange(20) / 30.0
    a = _flight([0.9, -0.5, -1.0], [0.0, 1.0, 8.0], times)
    b = _flight([0.9, 0.5, -1.0], [0.0, -1.0, 8.0], times)
    tracker = BallisticTracker(CONFIG)
    for t, pa, pb in zip(times, a, b, strict=True):
        tracker = tracker.update(t, [_detection(pb, 0.001), _detection(pa, 0.001)])
    predictions = tracker.predictions()
    assert len(predictions) == 2
    for prediction in predictions:
        assert min(np.linalg.norm(prediction.position_at(times[-1]) - p) for p in (a[-1], b[-1])) < 0.01
    tracker = tracker.update(times[-1] + 1.0, [])
    assert tracker.predictions() == [] and tracker.tracks == ()


def test_stationary_object_is_not_published():
    tracker = _track([[0.5, 0.0, 1.0]] * 15, np.arange(15) / 30.0)
    assert tracker.predictions() == []


def test_a_track_seen_first_far_off_is_published_as_it_comes_near():
    """Launched far from the camera, an object is seen with centimetres of noise (deep along the viewing ray)
    and, once near, with millimetres. Its first observations' residuals are as large as their own sigmas:
    a good flight, published at every frame from its third observation, not held back against the near
    observations' sigmas."""
    rng = np.random.default_rng(3)
    times = np.arange(45) / 30.0
    truth = _flight(P0, V0, times)
    sigmas = np.where(times < 0.3, 0.04, 0.003)
    tracker = BallisticTracker(CONFIG)
    published = []
    for t, p, sigma in zip(times, truth, sigmas, strict=True):
        tracker = tracker.update(t, [_detection(p + rng.normal(0.0, sigma, 3), sigma)])
        published.append(len(tracker.predictions()))
    assert published[2:] == [1] * (len(times) - 2)


def test_the_tracker_is_an_immutable_value():
    tracker = BallisticTracker(CONFIG)
    after = tracker.update(0.0, [_detection(P0)])
    assert tracker.tracks == () and len(after.tracks) == 1


# -- bad frames -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad_frame", [5, 14, 25])
@pytest.mark.parametrize("offset", [np.array([0.0, 0.05, -0.06]), np.array([0.0, 0.12, -0.22])])
def test_one_bad_frame_cannot_throw_a_track_off(bad_frame, offset):
    """A blob half hidden by the blade, or another fruit's blob associated by mistake, puts one detection
    centimetres off while claiming a few millimetres. Inside the association gate the flight fit leaves it
    out; beyond it, it starts a track of one observation that is never published. Either way the prediction
    stays within millimetres of the truth."""
    rng = np.random.default_rng(bad_frame)
    points = _flight(P0, V0, TIMES) + rng.normal(0.0, 0.003, (len(TIMES), 3))
    points[bad_frame] += offset
    tracker = BallisticTracker(CONFIG)
    for t, p in zip(TIMES, points, strict=True):
        tracker = tracker.update(t, [_detection(p, 0.003)])
    (prediction,) = tracker.predictions()
    truth = _flight(P0, V0, np.array([1.3]))[0]
    assert np.linalg.norm(prediction.position_at(1.3) - truth) < 0.015
    assert prediction.observations == len(TIMES) - 1
    fruit = next(track for track in tracker.tracks if track.track_id == prediction.fruit_id)
    if len(fruit.observations) == len(TIMES):
        assert not fruit.fit.inliers[bad_frame]


# -- several cameras ------------------------------------------------------------------------------------
def test_two_cameras_fuse_by_their_covariances():
    """A top camera knows height poorly (depth along z), a side camera knows x poorly (depth along x): their
    detections of one fruit fall into one track, each weighted by its covariance, so the fused prediction
    is tighter on every axis than either camera's alone."""
    rng = np.random.default_rng(5)
    top, side = np.diag([0.002, 0.002, 0.02]) ** 2, np.diag([0.02, 0.002, 0.002]) ** 2
    trackers = {"top": BallisticTracker(CONFIG), "side": BallisticTracker(CONFIG), "both": BallisticTracker(CONFIG)}
    for t, p in zip(TIMES, _flight(P0, V0, TIMES), strict=True):
        seen = {}
        for name, cov in (("top", top), ("side", side)):
            seen[name] = Detection(center_W=p + np.linalg.cholesky(cov) @ rng.standard_normal(3), covariance_W=cov,
                                   pixels=200, coverage=1.0, rms_m=0.01, on_border=False, radius_m=RADIUS,
                                   camera=int(name == "side"))
        trackers["top"] = trackers["top"].update(t, [seen["top"]])
        trackers["side"] = trackers["side"].update(t, [seen["side"]])
        trackers["both"] = trackers["both"].update(t, [seen["top"]]).update(t, [seen["side"]])
    spread = {name: np.sqrt(np.diag(tracker.predictions()[0].position_covariance_at(1.3)))
              for name, tracker in trackers.items()}
    assert len(trackers["both"].tracks) == 1
    assert np.all(spread["both"] < np.minimum(spread["top"], spread["side"]) * 1.01)
    assert spread["both"][2] < 0.5 * spread["top"][2] and spread["both"][0] < 0.5 * spread["side"][0]


# -- kinds ----------------------------------------------------------------------------------------------
def test_a_track_takes_the_kind_most_of_its_detections_name_and_its_radius():
    kinds = (KindModel("small", 0.04), KindModel("large", 0.11), KindModel("bomb", 0.07, is_bomb=True))
    tracker = BallisticTracker(CONFIG, kinds)
    ray = np.array([0.0, 0.0, -1.0])
    for index, (t, p) in enumerate(zip(TIMES[:12], _flight(P0, V0, TIMES[:12]), strict=True)):
        # Every fourth frame the blob was half hidden and looked small; the centre a small-radius fit gives
        # lies (0.11 − 0.04) nearer the camera along the ray.
        name, radius = ("small", 0.04) if index % 4 == 3 else ("large", 0.11)
        centre = p - (0.11 - radius) * ray
        tracker = tracker.update(t, [isotropic_detection(centre, 0.002, kind=name, radius_m=radius,
                                                         kind_confidence=0.9, ray_W=ray)])
    (prediction,) = tracker.predictions()
    assert (prediction.kind, prediction.is_bomb, prediction.radius_m) == ("large", False, 0.11)
    # The small-looking frames were refitted to the track's radius: they agree with the rest.
    assert tracker.tracks[0].fit.inlier_count == 12
    assert np.linalg.norm(prediction.position_at(TIMES[11]) - _flight(P0, V0, TIMES[11:12])[0]) < 0.004


def test_bombs_are_published_as_bombs():
    kinds = (KindModel("paper", RADIUS), KindModel("bomb", 0.07, is_bomb=True))
    tracker = BallisticTracker(CONFIG, kinds)
    for t, p in zip(TIMES[:6], _flight(P0, V0, TIMES[:6]), strict=True):
        tracker = tracker.update(t, [isotropic_detection(p, 0.002, kind="bomb", is_bomb=True, radius_m=0.07,
                                                         kind_confidence=1.0)])
    (prediction,) = tracker.predictions()
    assert prediction.is_bomb and prediction.kind == "bomb" and prediction.radius_m == 0.07


# -- what the blade did ---------------------------------------------------------------------------------
def _pieces_scene(config: PerceptionConfig, kinds=(), others=lambda t: []) -> tuple[BallisticTracker, float]:
    """A fruit tracked for 0.5 s, cut at 0.5 s, then seen as two halves moving apart at 0.6 m/s, with the
    detections ``others(t)`` in each frame after the cut."""
    tracker = BallisticTracker(config, kinds)
    times = np.arange(16) / 30.0
    for t, p in zip(times, _flight(P0, V0, times), strict=True):
        tracker = tracker.update(t, [_detection(p, 0.002)])
    cut_time = 0.5
    centre = _flight(P0, V0, np.array([cut_time]))[0]
    tracker = tracker.fold_cuts((_event(0, cut_time, centre + np.array([RADIUS, 0.0, 0.0]), "sliced"),))
    normal = np.array([0.0, 1.0, 0.0])
    for t in np.arange(16, 40) / 30.0:
        path = _flight(P0, V0, np.array([t]))[0]
        apart = 0.6 * (t - cut_time) + 0.02
        halves = [_detection(path + apart * normal, 0.003, coverage=0.6),
                  _detection(path - apart * normal, 0.003, coverage=0.6)]
        tracker = tracker.update(t, halves + others(t))
    return tracker, cut_time


def test_after_a_cut_the_pieces_are_not_fruit_to_plan_for():
    tracker, _ = _pieces_scene(CONFIG)
    assert len(tracker.tracks) >= 2  # the halves are tracked...
    assert tracker.predictions() == []  # ...but not published as fruit
    assert all(track.is_piece for track in tracker.tracks)


def test_an_object_launched_through_a_cut_fruits_path_is_no_piece_of_it():
    """A bomb launched after a fruit was cut rises through the space its pieces may be in: born there it is
    taken for a piece, but once its fit has enough observations it rises faster than the cut path and,
    traced back, was not at the cut: it is published (a bomb never published is one the planner cannot keep
    clear of). The halves of the cut fruit, beside it, stay pieces."""
    kinds = (KindModel("paper", RADIUS), KindModel("bomb", 0.07, is_bomb=True))
    # Rising at 9 m/s 0.2 s after the cut, 0.3 m below the point the fruit's pieces have reached (the fruit's
    # path rises at 5.6 m/s at the cut); hidden until then (under the arm, say), it is first seen within the
    # pieces' reach.
    crossing_s, crossing_v = 0.7, np.array([0.0, 0.0, 9.0])
    crossing_p = _flight(P0, V0, np.array([crossing_s]))[0] + [0.0, 0.0, -0.3]

    def bomb(t: float) -> list:
        if t < crossing_s - 0.02:
            return []
        return [isotropic_detection(_flight(crossing_p, crossing_v, np.array([t - crossing_s]))[0], 0.003,
                                    kind="bomb", is_bomb=True, radius_m=0.07, kind_confidence=1.0)]

    tracker, _ = _pieces_scene(CONFIG, kinds, bomb)
    (bomb_track,) = [track for track in tracker.tracks if track.fit.is_bomb]
    assert bomb_track.observations[0].time_s < crossing_s + 0.02, "seen from where it crosses the pieces' reach"
    born = [track for track in tracker.tracks if track.track_id != 0]
    assert len(born) == 3
    (published,) = tracker.predictions()
    assert published.is_bomb
    np.testing.assert_allclose(published.velocity_W, crossing_v + GRAVITY_W * (39 / 30.0 - crossing_s), atol=0.1)
    assert sum(track.is_piece for track in born) == 2


def test_pieces_are_published_when_they_are_to_be_cut_again():
    tracker, _ = _pieces_scene(PerceptionConfig(cut_pieces=True))
    predictions = tracker.predictions()
    assert predictions and all(p.piece for p in predictions)


def test_a_cut_event_far_from_every_track_marks_nothing():
    tracker = _track(_flight(P0, V0, TIMES[:10]), TIMES[:10])
    tracker = tracker.fold_cuts((_event(3, 0.3, [5.0, 5.0, 5.0], "sliced"),))
    assert len(tracker.predictions()) == 1 and tracker.cuts_seen == 1


def test_a_bumped_fruit_is_tracked_afresh_from_the_bump():
    """After a bump the fruit flies a new path: its track keeps only what it saw after the contact, and
    predicts the new flight."""
    tracker = _track(_flight(P0, V0, TIMES[:15]), TIMES[:15])
    bump_time = TIMES[14] + 0.01
    position, velocity = _flight(P0, V0, np.array([bump_time]))[0], V0 + GRAVITY_W * bump_time
    tracker = tracker.fold_cuts((_event(0, bump_time, position + [0.0, 0.0, -RADIUS], "bumped"),))
    new_velocity = velocity + np.array([0.0, 1.5, -2.0])
    later = TIMES[15:]
    since = later - bump_time
    new_path = position + np.outer(since, new_velocity) + 0.5 * np.outer(since**2, GRAVITY_W)
    for t, p in zip(later, new_path, strict=True):
        tracker = tracker.update(t, [_detection(p, 0.001)])
    (prediction,) = tracker.predictions()
    assert prediction.observations == len(later)
    assert np.linalg.norm(prediction.position_at(later[-1]) - new_path[-1]) < 0.005


# -- the fit and the tracker's rules, one at a time --------------------------------------------------------
def _observation(t, p, sigma=0.002, **fields):
    from fruitninja.perception.tracker import Observation

    detection = _detection(p, sigma, **fields)
    return Observation(float(t), detection, np.linalg.inv(detection.covariance_W))


def test_track_of_one_observation_knows_its_position_not_its_velocity():
    """One observation: the fit is that centre (refitted to the radius) with the detection's covariance, no
    velocity (huge variance), nothing scaled, no residual, and the kind it was given."""
    from fruitninja.perception.tracker import fit_flight

    observation = _observation(0.4, [0.1, 0.2, 1.0], sigma=0.003, radius_m=0.05, ray_W=np.array([0.0, 0.0, -1.0]))
    fit = fit_flight((observation,), 0.08, (), 4.0, kind="melon", is_bomb=True)
    assert fit.reference_time_s == 0.4
    np.testing.assert_allclose(fit.position_W, [0.1, 0.2, 1.0 - 0.03])
    np.testing.assert_array_equal(fit.velocity_W, np.zeros(3))
    expected = np.zeros((6, 6))
    expected[:3, :3] = 0.003**2 * np.eye(3)
    expected[3:, 3:] = 1e4 * np.eye(3)
    np.testing.assert_allclose(fit.covariance, expected, rtol=1e-12, atol=1e-18)
    assert (fit.inliers, fit.scale, fit.rms_m) == ((True,), 1.0, 0.0)
    assert (fit.kind, fit.is_bomb, fit.radius_m) == ("melon", True, 0.08)
    plain = fit_flight((observation,), 0.05, (), 4.0)
    assert (plain.kind, plain.is_bomb) == ("", False)


def test_track_fit_scale_and_rms_follow_the_residuals():
    """The fit's chi-square scale is Σ rᵢᵀ Wᵢ rᵢ / (3n − 6) when that exceeds 1 (detections claiming too
    little noise), 1 otherwise; with two observations (no residual freedom) it is 1 and the velocity is
    the difference quotient (at the last observation). ``rms_m`` is the per-axis RMS residual."""
    from fruitninja.perception.tracker import fit_flight

    rng = np.random.default_rng(2)
    times = np.arange(4) / 30.0
    points = _flight(P0, V0, times) + rng.normal(0.0, 0.01, (4, 3))
    observations = tuple(_observation(t, p, sigma=0.001) for t, p in zip(times, points, strict=True))
    fit = fit_flight(observations, RADIUS, (), 100.0)
    assert fit.inliers == (True,) * 4
    tau = times - times[-1]
    predicted = fit.position_W + np.outer(tau, fit.velocity_W) + 0.5 * np.outer(tau**2, GRAVITY_W)
    residual = points - predicted
    chi_square = float(np.sum(residual**2)) / 0.001**2
    assert fit.scale == pytest.approx(chi_square / 6.0, rel=1e-6)
    assert fit.scale > 10.0
    assert fit.rms_m == pytest.approx(np.sqrt(np.mean(np.sum(residual**2, axis=1)) / 3.0), rel=1e-9)
    two = fit_flight(observations[:2], RADIUS, (), 4.0)
    assert two.scale == 1.0 and two.inliers == (True, True)
    np.testing.assert_allclose(two.velocity_W, (points[1] - points[0]) / times[1] + 0.5 * GRAVITY_W * times[1],
                               atol=1e-9)
    exact = fit_flight(tuple(_observation(t, p) for t, p in zip(times, _flight(P0, V0, times), strict=True)),
                       RADIUS, (), 4.0)
    assert exact.scale == 1.0 and exact.rms_m < 1e-9


def test_a_fresh_track_predicts_no_spread_from_a_sure_fit():
    """A fit with zero covariance predicts a zero standard deviation (root of the trace, not floored)."""
    from fruitninja.perception.tracker import TrackFit

    fit = TrackFit(0.0, np.zeros(3), np.ones(3), np.zeros((6, 6)), (True,), 1.0, 0.0, "", False, RADIUS)
    position, spread = fit.predict(0.5)
    np.testing.assert_allclose(position, 0.5 * np.ones(3) + 0.125 * GRAVITY_W)
    assert spread == 0.0


def test_cut_mark_reach_grows_with_the_time_since_the_cut():
    """Two radii plus 5 cm at the cut (and before it), plus PIECE_SPREAD_MPS for every second after."""
    from fruitninja.perception.tracker import PIECE_SPREAD_MPS, CutMark

    mark = CutMark(0, 1.0, np.zeros(3), np.zeros(3), 0.06)
    assert mark.reach_m(1.0) == pytest.approx(0.17)
    assert mark.reach_m(0.5) == pytest.approx(0.17)
    assert mark.reach_m(1.4) == pytest.approx(0.17 + 0.4 * PIECE_SPREAD_MPS)


def _vote(tracker, detections, inliers=()):
    observations = tuple(tracker._observation(0.1 * i, d) for i, d in enumerate(detections))
    return tracker._vote(observations, inliers)


def test_track_kind_vote_weighs_confidence_and_count():
    """Each kind's vote is the sum of its detections' confidences (at least 1e-3 each); bombs win only with
    more than half the votes; outliers do not vote; a radius nobody knows is 0.075 m."""
    tracker = BallisticTracker(CONFIG, (KindModel("a", 0.05), KindModel("b", 0.09), KindModel("bomb", 0.07, True)))
    p = [0.0, 0.0, 1.0]

    def seen(kind, confidence, bomb=False):
        return _detection(p, kind=kind, kind_confidence=confidence, is_bomb=bomb)

    assert _vote(tracker, [seen("a", 0.6), seen("b", 1.0), seen("a", 0.6)]) == ("a", False, 0.05)
    assert _vote(tracker, [seen("a", 0.1), seen("a", 0.1), seen("b", 0.9)])[0] == "b"
    assert _vote(tracker, [seen("a", 0.0), seen("a", 0.0), seen("b", 0.0)])[0] == "a", "no confidence: count"
    assert _vote(tracker, [seen("bomb", 1.0, True), seen("a", 0.4), seen("b", 0.4)]) == ("bomb", True, 0.07)
    assert _vote(tracker, [seen("bomb", 0.5, True), seen("a", 0.5)])[1] is False, "a tie is no bomb"
    assert _vote(tracker, [seen("b", 1.0), seen("a", 0.3), seen("a", 0.3)], (False, True, True))[0] == "a"
    unknown = BallisticTracker(CONFIG)
    assert _vote(unknown, [_detection(p, radius_m=float("nan"))]) == ("", False, 0.075)


def test_track_ids_count_up_across_frames():
    """Every new track gets the next id, however many start in one frame."""
    tracker = BallisticTracker(CONFIG).update(0.0, [_detection([x, 0.0, 1.0]) for x in (0.0, 1.0, 2.0)])
    assert [t.track_id for t in tracker.tracks] == [0, 1, 2] and tracker.next_id == 3
    tracker = tracker.update(0.01, [_detection([x, 0.0, 1.0]) for x in (0.0, 1.0, 2.0, 3.0)])
    assert [t.track_id for t in tracker.tracks] == [0, 1, 2, 3] and tracker.next_id == 4


def test_track_is_started_only_by_a_whole_looking_detection():
    """A new track needs coverage ≥ NEW_TRACK_MIN_COVERAGE, or a blob on the image border, or an unknown
    coverage; a sliver does not start one (and does not stop the detections after it)."""
    tracker = BallisticTracker(CONFIG)
    frame = [_detection([0.0, 0.0, 1.0], coverage=0.3), _detection([1.0, 0.0, 1.0], coverage=0.5),
             _detection([2.0, 0.0, 1.0], coverage=0.2, on_border=True),
             _detection([3.0, 0.0, 1.0], coverage=float("nan")), _detection([4.0, 0.0, 1.0], coverage=0.49)]
    tracker = tracker.update(0.0, frame)
    assert sorted(t.observations[0].detection.center_W[0] for t in tracker.tracks) == [1.0, 2.0, 3.0]


def test_track_is_not_doubled_by_a_second_blob_near_it():
    """A second blob within two radii (the kind's radius when known, else 0.075 m) of a track's predicted
    centre starts no track; farther away it does."""
    times = np.arange(6) / 30.0
    path = _flight(P0, V0, times)
    base = _track(path[:5], times[:5])
    t, p = times[5], path[5]
    side = np.array([1.0, 0.0, 0.0])
    near = base.update(t, [_detection(p + 0.12 * side), _detection(p)])
    assert len(near.tracks) == 1
    far = base.update(t, [_detection(p + 0.18 * side), _detection(p)])
    assert len(far.tracks) == 2
    unknown = base.update(t, [_detection(p + 0.18 * side, radius_m=float("nan")), _detection(p)])
    assert len(unknown.tracks) == 2
    unknown = base.update(t, [_detection(p + 0.12 * side, radius_m=float("nan")), _detection(p)])
    assert len(unknown.tracks) == 1
    after = base.update(t, [_detection(p), _detection(p + 0.12 * side), _detection(p + 0.5 * side)])
    assert len(after.tracks) == 2, "a blob after a doubled one still starts its track"
    kinds = (KindModel("big", 0.2),)
    big = _track(path[:5], times[:5], tracker=BallisticTracker(CONFIG, kinds))
    frame = [_detection(p + 0.3 * side, kind="big", radius_m=0.05), _detection(p, kind="big")]
    assert len(big.update(t, frame).tracks) == 1, "two radii of a big kind"


def test_track_coasts_for_max_coast_s_and_no_longer():
    """A track unseen for exactly ``max_coast_s`` is kept; a moment longer, dropped."""
    tracker = BallisticTracker(CONFIG).update(0.0, [_detection([0.0, 0.0, 1.0])])
    assert len(tracker.update(CONFIG.max_coast_s, []).tracks) == 1
    assert len(tracker.update(CONFIG.max_coast_s + 1e-9, []).tracks) == 0


def test_a_track_out_of_every_view_coasts_on_its_prediction_and_keeps_its_id():
    """Above the top camera's field at its apex a fruit cannot be seen: its track coasts on its ballistic
    prediction, still published, and takes up the fruit again as it falls back into view (the same id, the
    plan made for it kept). Missed where the rig could see it, a track is dropped after ``max_coast_s`` as
    before; and no track coasts longer than ``max_coast_out_of_view_s``."""
    times = np.arange(60) / 30.0
    flight = _flight(P0, V0, times)

    def below(height):
        return lambda centre, radius: centre[2] - radius < height

    in_view = flight[:, 2] < 1.8  # out of view for about 0.8 s around the apex (2.6 m)
    assert 0.6 < np.sum(~in_view) / 30.0 < 1.0
    for sees, ids in ((below(1.8), [0]), (None, [1]), (lambda centre, radius: True, [1])):
        tracker, published = BallisticTracker(CONFIG), set()
        for t, p, seen in zip(times, flight, in_view, strict=True):
            tracker = tracker.update(t, [_detection(p, 0.001)] if seen else [], sees)
            published |= {prediction.fruit_id for prediction in tracker.predictions()}
        assert [prediction.fruit_id for prediction in tracker.predictions()] == ids
        assert published == ({0} if ids == [0] else {0, 1})
    tracker = BallisticTracker(CONFIG)
    for t, p in zip(times[:10], flight[:10], strict=True):
        tracker = tracker.update(t, [_detection(p, 0.001)])
    frames = times[9] + np.arange(1, 100) / 30.0
    for t in frames[frames <= times[9] + CONFIG.max_coast_out_of_view_s + 1e-9]:
        tracker = tracker.update(t, [], lambda centre, radius: False)
        assert len(tracker.tracks) == 1
    assert tracker.update(t + 1.0 / 30.0, [], lambda centre, radius: False).tracks == ()


def test_track_of_one_observation_gates_by_the_fastest_flight():
    """With one observation the next may be anywhere an object could fly: within gate + max speed·dt it
    joins the track, beyond it starts another."""
    start = BallisticTracker(CONFIG).update(0.5, [_detection([0.0, 0.0, 1.0])])
    reach = CONFIG.gate_m + CONFIG.max_speed_mps * 0.1
    joined = start.update(0.6, [_detection([reach - 0.05, 0.0, 1.0])])
    assert len(joined.tracks) == 1 and len(joined.tracks[0].observations) == 2
    apart = start.update(0.6, [_detection([reach + 0.05, 0.0, 1.0])])
    assert len(apart.tracks) == 2


def test_bomb_and_fruit_tracks_take_their_own_kind_of_blob():
    """A bomb and a fruit flying side by side: a frame whose bomb blob is nearer the fruit's track (and the
    fruit blob nearer the bomb's) still gives each track its own kind's blob."""
    kinds = (KindModel("apple", RADIUS), KindModel("bomb", RADIUS, is_bomb=True))
    tracker = BallisticTracker(CONFIG, kinds)
    times = np.arange(11) / 30.0
    offset = np.array([0.07, 0.0, 0.0])
    fruit_path, bomb_path = _flight(P0, V0, times), _flight(P0, V0, times) + offset

    def blob(p, bomb):
        return _detection(p, 0.001, kind="bomb" if bomb else "apple", is_bomb=bomb, kind_confidence=1.0)

    for t, f, b in zip(times[:10], fruit_path, bomb_path, strict=False):
        tracker = tracker.update(t, [blob(f, False), blob(b, True)])
    assert len(tracker.tracks) == 2
    f, b = fruit_path[10], bomb_path[10]
    tracker = tracker.update(times[10], [blob(b - 0.8 * offset, True), blob(f + 0.8 * offset, False)])
    for track in tracker.tracks:
        assert len(track.observations) == 11
        assert {o.detection.is_bomb for o in track.observations} == {track.fit.is_bomb}


def test_predictions_skip_untrustworthy_tracks_and_go_on():
    """An untrustworthy track (seen once) listed before a good one does not hide it."""
    tracker = BallisticTracker(CONFIG).update(0.0, [_detection([3.0, 3.0, 3.0])])
    tracker = _track(_flight(P0, V0, TIMES[:5]), TIMES[:5], tracker=tracker)
    assert len(tracker.tracks) == 2
    (prediction,) = tracker.predictions()
    assert prediction.fruit_id == 1


def test_track_is_published_from_its_third_observation():
    """``min_observations`` (3) observations are enough."""
    tracker = _track(_flight(P0, V0, TIMES[:3]), TIMES[:3])
    assert len(tracker.predictions()) == 1


def test_a_sliced_track_is_marked_cut_where_its_flight_was():
    """A slice sets the track's cut time and leaves a mark on its flight (position and velocity at the cut,
    the fit carried forward), so a piece seen later on that path, well after the last observation, is a
    piece; events after one that matched nothing are still folded in."""
    tracker = _track(_flight(P0, V0, TIMES[:10]), TIMES[:10])
    cut_time = TIMES[9] + 0.25
    centre = _flight(P0, V0, np.array([cut_time]))[0]
    tracker = tracker.fold_cuts((_event(7, 0.1, [9.0, 9.0, 9.0], "sliced"), _event(0, cut_time, centre, "sliced")))
    (track,) = tracker.tracks
    assert track.cut_time_s == cut_time and track.is_piece and tracker.predictions() == []
    (mark,) = tracker.cut_marks
    np.testing.assert_allclose(mark.position_W, centre, atol=1e-6)
    np.testing.assert_allclose(mark.velocity_W, V0 + GRAVITY_W * cut_time, atol=1e-6)
    later = cut_time + 0.3
    piece = tracker.update(later, [_detection(_flight(P0, V0, np.array([later]))[0] + [0.0, 0.3, 0.0])])
    assert piece.tracks[-1].piece_of == 0


def test_a_bump_mid_track_keeps_the_observations_after_it():
    """A bump at the time of an observation keeps only those strictly after it, refitted on their own."""
    tracker = _track(_flight(P0, V0, TIMES[:15]), TIMES[:15])
    bump = TIMES[9]
    position = _flight(P0, V0, np.array([bump]))[0]
    tracker = tracker.fold_cuts((_event(0, bump, position, "bumped"),))
    (track,) = tracker.tracks
    assert [o.time_s for o in track.observations] == list(TIMES[10:15])
    assert track.fit.inliers == (True,) * 5 and track.fit.reference_time_s == TIMES[14]
    np.testing.assert_allclose(track.fit.velocity_W, V0 + GRAVITY_W * TIMES[14], atol=1e-3)


def test_cut_events_match_tracks_seen_by_then_and_not_pieces():
    """An event before a track's first observation is not that track's; one at or after it is, whichever
    track comes first in the list; pieces are never matched."""
    from dataclasses import replace

    late = _track(_flight(P0, V0, TIMES[10:13]), TIMES[10:13])
    centre = _flight(P0, V0, TIMES[10:11])[0]
    before = late.fold_cuts((_event(0, TIMES[10] - 0.2, _flight(P0, V0, np.array([TIMES[10] - 0.2]))[0], "sliced"),))
    assert before.tracks[0].cut_time_s is None and before.cuts_seen == 1
    at = late.fold_cuts((_event(0, TIMES[10], centre, "sliced"),))
    assert at.tracks[0].cut_time_s == TIMES[10]
    single = BallisticTracker(CONFIG).update(0.2, [_detection([0.0, 0.0, 1.0])])
    assert single.fold_cuts((_event(0, 0.21, [0.0, 0.0, 1.0], "sliced"),)).tracks[0].cut_time_s == 0.21
    other = BallisticTracker(CONFIG).update(0.0, [_detection([5.0, 5.0, 5.0])])
    both = replace(late, tracks=(replace(other.tracks[0], track_id=5, piece_of=9), late.tracks[0]))
    assert both.fold_cuts((_event(0, TIMES[10], centre, "sliced"),)).tracks[1].cut_time_s == TIMES[10]
    piece = replace(late, tracks=(replace(late.tracks[0], piece_of=9),))
    assert piece.fold_cuts((_event(0, TIMES[10], centre, "sliced"),)).tracks[0].cut_time_s is None
