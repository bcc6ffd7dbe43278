"""Perception: rendered-image detectors (kinds and bombs), their covariances, robustness cases and the
benchmark command. Loose bounds here; the tight figures are the benchmark's. The tracker, the cameras and
the perception system are tested in ``test_tracker.py`` and ``test_perception_system.py``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from fruitninja.bench.perception import command as bench_command
from fruitninja.bench.perception import sample_centres_in_view
from fruitninja.catalogue import ObjectSpec
from fruitninja.models import home_katana_origin_W
from fruitninja.perception.camera import add_depth_noise, depth_noise_per_m2
from fruitninja.perception.detection import Detection, KindModel, detections_from_columns, hue_deg
from fruitninja.perception.detectors import make_detector
from fruitninja.perception.render import FruitCamera
from fruitninja.perception.source import scenario_kinds
from fruitninja.scenario import Scenario

RADIUS = 0.075
PAPER = [KindModel("paper", RADIUS)]


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario()


@pytest.fixture(scope="module")
def camera(scenario) -> FruitCamera:
    return FruitCamera(scenario, 3)


@pytest.fixture(scope="module")
def sphere(scenario):
    return make_detector("sphere", PAPER, scenario.perception)


def _centres(detections: list[Detection]) -> np.ndarray:
    return np.array([d.center_W for d in detections]).reshape(-1, 3)


def _errors(truth: np.ndarray, detections: list[Detection]) -> np.ndarray:
    """Mean-over-axes error (m) of the detection nearest each true centre."""
    found = _centres(detections)
    return np.array([np.mean(np.abs(found[np.argmin(np.linalg.norm(found - p, axis=1))] - p)) for p in truth])


def _pixel_to_W(camera: FruitCamera, u: float, v: float, depth: float) -> np.ndarray:
    k = camera.intrinsics
    return camera.X_WC.multiply(np.array([(u - k.cx) / k.fx * depth, (v - k.cy) / k.fy * depth, depth]))


# -- detectors ------------------------------------------------------------------------------------------
def test_sphere_detector_finds_centres_within_millimetres(camera, sphere):
    rng = np.random.default_rng(1)
    for _ in range(3):
        truth = sample_centres_in_view(camera, 3, RADIUS, rng)
        camera.place(truth)
        rgb, depth = camera.render()
        detections = sphere(rgb, depth, camera.intrinsics, camera.X_WC)
        assert len(detections) == 3
        assert np.all(_errors(truth, detections) < 0.002)
        assert all(0.3 < d.coverage < 1.2 for d in detections)  # below 1 when one hides another
        assert all(d.kind == "paper" and not d.is_bomb and d.radius_m == RADIUS for d in detections)


def test_noisy_detections_carry_their_own_covariance(camera, scenario):
    """The centre errors under the D415 noise model, over random scenes and noise draws, match the
    covariance each detection reports (mean squared Mahalanobis distance near 3); a covariance 10 times too
    small or too large would be far off."""
    config = scenario.cameras[0]
    k = depth_noise_per_m2(camera.intrinsics, config)
    noisy_sphere = make_detector("sphere", PAPER, scenario.perception, depth_sigma_per_m2=k)
    rng = np.random.default_rng(2)
    squared = []
    for _ in range(6):
        truth = sample_centres_in_view(camera, 3, RADIUS, rng)
        camera.place(truth)
        rgb, depth = camera.render()
        for _ in range(8):
            detections = noisy_sphere(rgb, add_depth_noise(depth, camera.intrinsics, config, rng),
                                      camera.intrinsics, camera.X_WC)
            for d in detections:
                error = d.center_W - truth[np.argmin(np.linalg.norm(truth - d.center_W, axis=1))]
                squared.append(error @ np.linalg.solve(d.covariance_W, error))
    assert len(squared) >= 130
    assert 1.5 < np.mean(squared) < 4.5


def test_a_cap_at_the_far_end_of_the_depth_range_is_never_an_overconfident_detection(camera, scenario):
    """A fruit at the far end of the depth range shows only its nearest cap, under the largest noise: its fit
    may be dropped, but a detection it gives must carry its error within its covariance (a fit whose rays
    all missed its sphere once came out with about 1 mm sigma, 0.2-0.3 m off)."""
    config = scenario.cameras[0]
    noisy_sphere = make_detector("sphere", PAPER, scenario.perception,
                                 depth_sigma_per_m2=depth_noise_per_m2(camera.intrinsics, config))
    rng = np.random.default_rng(3)
    far = config.depth_range_m[1]
    squared = []
    for _ in range(12):
        truth = np.array([_pixel_to_W(camera, rng.uniform(100, 540), rng.uniform(100, 380),
                                      far + rng.uniform(-0.5, 1.0) * RADIUS) for _ in range(3)])
        camera.place(truth)
        rgb, depth = camera.render()
        for _ in range(4):
            for d in noisy_sphere(rgb, add_depth_noise(depth, camera.intrinsics, config, rng), camera.intrinsics,
                                  camera.X_WC):
                error = d.center_W - truth[np.argmin(np.linalg.norm(truth - d.center_W, axis=1))]
                squared.append(error @ np.linalg.solve(d.covariance_W, error))
    assert len(squared) >= 60, "most caps in range still give a detection"
    assert max(squared) < 50.0  # χ² with 3 degrees of freedom: beyond 50 about once in 10¹⁰


def test_paper_detector_finds_each_colour_with_its_bias(camera, scenario):
    colors = [scenario.object_spec(i).rgba for i in range(3)]
    paper = make_detector("paper", PAPER, scenario.perception, colors)
    truth = sample_centres_in_view(camera, 3, RADIUS, np.random.default_rng(3))
    camera.place(truth)
    rgb, depth = camera.render()
    detections = paper(rgb, depth, camera.intrinsics, camera.X_WC)
    assert len(detections) == 3
    # The paper reports 35 mm: the centroid sits in front of the centre; a colour window may also catch
    # shaded pixels of the arm's paint.
    assert np.median(_errors(truth, detections)) < 0.06


# -- kinds and bombs ------------------------------------------------------------------------------------
def _spec(kind: str, color: str, radius: float, bomb: bool = False) -> ObjectSpec:
    return ObjectSpec(kind=kind, color=color, radius_m=radius, mass_kg=1.0, flesh_toughness_j_m2=100.0,
                      is_bomb=bomb)


@pytest.fixture(scope="module")
def mixed_scene(scenario):
    """A small red fruit, a large green one, a mid-sized yellow one of the large one's colour family, and a
    bomb, each kind's model as a detector knows it."""
    bomb = scenario.bomb_spec(0)
    specs = [_spec("small", "red", 0.04), _spec("large", "green", 0.11), _spec("mid", "yellow", 0.075),
             bomb]
    kinds = [KindModel(s.kind, s.radius_m, (hue_deg(s.rgba),), s.is_bomb) for s in specs]
    return FruitCamera(scenario, 0, specs=specs), specs, kinds


@pytest.mark.parametrize("noisy", [False, True])
def test_detector_tells_kinds_by_size_and_colour_and_bombs_by_darkness(mixed_scene, scenario, noisy):
    camera, specs, kinds = mixed_scene
    k = depth_noise_per_m2(camera.intrinsics, scenario.cameras[0]) if noisy else 0.0
    detector = make_detector("sphere", kinds, scenario.perception, depth_sigma_per_m2=k)
    rng = np.random.default_rng(7)
    for _ in range(3):
        truth = sample_centres_in_view(camera, len(specs), 0.11, rng, depth_range_m=(3.0, 6.0))
        camera.place(truth)
        rgb, depth = camera.render()
        if noisy:
            depth = add_depth_noise(depth, camera.intrinsics, scenario.cameras[0], rng)
        detections = detector(rgb, depth, camera.intrinsics, camera.X_WC)
        assert len(detections) == len(specs)
        for spec, centre in zip(specs, truth, strict=True):
            found = min(detections, key=lambda d, c=centre: np.linalg.norm(d.center_W - c))
            assert (found.kind, found.is_bomb, found.radius_m) == (spec.kind, spec.is_bomb, spec.radius_m)
            error = found.center_W - centre
            assert np.linalg.norm(error) < 0.003 or (noisy and error @ np.linalg.solve(found.covariance_W, error) < 30)


def test_same_sized_kinds_are_told_apart_by_colour(scenario):
    specs = [_spec("apple-like", "red", 0.05), _spec("orange-like", "yellow", 0.05)]
    kinds = [KindModel(s.kind, s.radius_m, (hue_deg(s.rgba),)) for s in specs]
    camera = FruitCamera(scenario, 0, specs=specs)
    detector = make_detector("sphere", kinds, scenario.perception)
    truth = sample_centres_in_view(camera, 2, 0.05, np.random.default_rng(8))
    camera.place(truth)
    rgb, depth = camera.render()
    detections = detector(rgb, depth, camera.intrinsics, camera.X_WC)
    assert sorted((d.kind, int(np.argmin(np.linalg.norm(truth - d.center_W, axis=1)))) for d in detections) == [
        ("apple-like", 0), ("orange-like", 1)]


def test_the_arm_and_katana_make_no_bomb(scenario):
    """The arm's and the katana's dark parts (shaded grey links, the guard, the handle) are no bomb, in any
    of several arm poses."""
    camera = FruitCamera(scenario, 0, specs=[scenario.bomb_spec(0)])
    kinds = [KindModel("paper", RADIUS), KindModel("bomb", scenario.bomb_spec(0).radius_m, is_bomb=True)]
    detector = make_detector("sphere", kinds, scenario.perception)
    camera.place(np.zeros((0, 3)))
    rng = np.random.default_rng(9)
    from fruitninja.models import HOME_Q

    for _ in range(4):
        camera.set_arm(np.asarray(HOME_Q) + rng.uniform(-0.8, 0.8, 7))
        rgb, depth = camera.render()
        assert detector(rgb, depth, camera.intrinsics, camera.X_WC) == []
    camera.set_arm(np.asarray(HOME_Q))


def test_scenario_kinds_follow_the_mix_and_the_bomb_share():
    scenario = Scenario()
    assert [k.name for k in scenario_kinds(scenario)] == [scenario.fruit.kind]
    scenario.launch.bomb_share = 0.2
    kinds = scenario_kinds(scenario)
    assert [k.is_bomb for k in kinds] == [False, True]
    assert kinds[1].radius_m == scenario.bomb_spec(0).radius_m
    assert kinds[0].radius_m == scenario.fruit.radius_m and kinds[0].hues_deg


# -- robustness -----------------------------------------------------------------------------------------
def test_no_fruit_gives_no_detection(camera, sphere):
    camera.place(np.zeros((0, 3)))
    rgb, depth = camera.render()
    assert sphere(rgb, depth, camera.intrinsics, camera.X_WC) == []
    assert sphere(rgb[:0, :0], depth[:0, :0], camera.intrinsics.window(0, 0, 0, 0), camera.X_WC) == []


def test_fruit_partly_out_of_view_is_still_fitted(camera, sphere):
    # Centre on the image's left edge: about half of the disc is visible.
    truth = _pixel_to_W(camera, 2.0, 240.0, 3.0)
    camera.place(truth[None, :])
    rgb, depth = camera.render()
    detections = sphere(rgb, depth, camera.intrinsics, camera.X_WC)
    assert len(detections) == 1
    assert detections[0].on_border
    assert _errors(truth[None, :], detections)[0] < 0.01


def test_a_window_of_the_image_gives_the_same_detections(camera, sphere):
    """A detector handed a window of the image (with its offset) finds what it finds in the whole image,
    and knows which window edges are the image's border."""
    truth = np.array([_pixel_to_W(camera, 2.0, 240.0, 3.0), _pixel_to_W(camera, 250, 200, 4.0)])
    camera.place(truth)
    rgb, depth = camera.render()
    whole = sphere(rgb, depth, camera.intrinsics, camera.X_WC)
    u0, v0, w, h = 0, 150, 340, 120
    window = camera.intrinsics.window(u0, v0, w, h)
    part = sphere(rgb[v0:v0 + h, u0:u0 + w], depth[v0:v0 + h, u0:u0 + w], window, camera.X_WC)
    assert len(whole) == len(part) == 2
    for a in whole:
        b = min(part, key=lambda d, a=a: np.linalg.norm(d.center_W - a.center_W))
        assert np.linalg.norm(a.center_W - b.center_W) < 1e-6 and a.on_border == b.on_border


def test_two_overlapping_fruits_are_two_detections(camera, sphere):
    # One fruit 0.5 m behind the other, shifted by one radius: they overlap in the image.
    front = _pixel_to_W(camera, 320, 240, 3.0)
    ray = front - camera.X_WC.translation()
    ray /= np.linalg.norm(ray)
    back = front + 0.5 * ray + np.array([0.0, RADIUS, 0.0])
    # And two fruits side by side at one depth, touching in the image.
    left = _pixel_to_W(camera, 150, 240, 4.0)
    right = left + np.array([0.0, 2.0 * RADIUS + 0.004, 0.0])
    for truth in (np.array([front, back]), np.array([left, right])):
        camera.place(truth)
        rgb, depth = camera.render()
        detections = sphere(rgb, depth, camera.intrinsics, camera.X_WC)
        assert len(detections) == 2
        assert np.all(_errors(truth, detections) < 0.02)


def test_fruit_under_the_katana_gives_no_phantom(camera, sphere):
    # Straight below the katana at home, partly hidden by the blade and the arm.
    katana = home_katana_origin_W()
    truth = katana + np.array([0.0, 0.0, -0.6])
    camera.place(truth[None, :])
    rgb, depth = camera.render()
    detections = sphere(rgb, depth, camera.intrinsics, camera.X_WC)
    assert len(detections) <= 1
    if detections:
        assert _errors(truth[None, :], detections)[0] < 0.02


def test_cut_fruit_halves_do_not_crash(camera, sphere):
    from pydrake.math import RotationMatrix

    truth = _pixel_to_W(camera, 320, 240, 3.0)
    camera.place(truth[None, :], [RotationMatrix.MakeXRotation(np.pi / 2)], halves_apart_m=0.2)
    rgb, depth = camera.render()
    detections = sphere(rgb, depth, camera.intrinsics, camera.X_WC)
    assert len(detections) <= 2
    assert all(np.linalg.norm(d.center_W - truth) < 0.3 for d in detections)


# -- the benchmark command ------------------------------------------------------------------------------
def test_bench_perception_quick_writes_fixed_keys(tmp_path):
    result = CliRunner().invoke(bench_command, ["--out", str(tmp_path), "--quick"])
    assert result.exit_code == 0, result.output
    document = json.loads((tmp_path / "perception.json").read_text())
    for method in ("sphere", "paper"):
        for size in ("0.15", "0.4"):
            for camera in ("d415", "ideal"):
                assert {"mean_error_m", "std_error_m"} <= set(document["accuracy"][method][size][camera])
        assert set(document["speed"]["ideal"][method]) == {"1", "5"}
    assert set(document["speed"]["d415"]["sphere"]) == {"1", "5"}
    for rig in ("top", "top-side"):
        for camera in ("d415", "ideal"):
            assert {"median_error_m", "p95_error_m", "within_95_ellipsoid"} <= set(
                document["prediction"][rig][camera])
    assert document["accuracy"]["sphere"]["0.15"]["ideal"]["mean_error_m"] < 0.003
    assert document["accuracy"]["sphere"]["0.15"]["d415"]["mean_error_m"] < 0.02
    assert {"kind_accuracy", "bomb_recall"} <= set(document["kinds"]["d415"])
    assert (tmp_path / "perception_speed.png").stat().st_size > 1000


def test_closed_loop_reports_the_cut_point_at_commitment_and_at_the_cut():
    """The closed loop's commitment figures: the first plan of each swing the arm executed (the commitment),
    the later ones (re-targets) and the one in force at the cut, each error against the truth of the fruit."""
    from fruitninja.bench.perception import closed_loop_study
    from fruitninja.scenario import load_scenario

    base = load_scenario()
    study = closed_loop_study(base, {"top": base.cameras}, seeds=1, seed=1, solver="kto")
    rig = study["rigs"]["top"]
    assert rig["sliced"] == 1 and study["oracle_sliced"] == 1
    figures = rig["commitment"]
    plans = figures["per_swing"]
    swings = {(p["fruit"], p["swing"]) for p in plans}
    assert figures["swings"] == len(swings) >= 1
    assert figures["every_plan"]["plans"] == len(plans) == figures["swings"] + figures["re_targets"]["plans"]
    assert figures["at_the_cut"]["plans"] == len(swings)
    assert [p["plan_time_s"] for p in plans] == sorted(p["plan_time_s"] for p in plans)
    first = [p for p in plans if p["first"]]
    assert figures["median_error_m"] == pytest.approx(float(np.median([p["error_m"] for p in first])))
    assert all(p["error_m"] >= 0.0 and p["two_sigma_m"] > 0.0 for p in plans)
    assert rig["render_ms_per_frame"]["top"] > 0.0 and rig["detect_ms_per_frame"]["top"] > 0.0


@pytest.mark.parametrize("arguments",
                         [[], ["--out", "x", "--trials", "zero"], ["--out", "x", "--flights", "-1"],
                          ["--out", "x", "--rigs", "top,nowhere"]])
def test_bench_perception_bad_options_exit_2(tmp_path, arguments):
    result = CliRunner().invoke(bench_command, arguments)
    assert result.exit_code == 2
    assert "error:" in result.output


def test_a_failed_fit_next_to_a_blob_merges_nothing(sphere, camera):
    """A blob whose fit failed (no finite centre) is close to nothing, not even to itself: the merge of
    fragments leaves both blobs as they are instead of refitting an empty group."""
    points = np.vstack([np.full(30, 0.1), np.full(30, 0.2), np.linspace(3.0, 3.1, 30)])
    blob = np.repeat([0, 1], 15)
    centres = np.array([[np.nan, np.nan, np.nan], [0.1, 0.2, 3.1]])
    flags = (np.array([False, False]), np.array([False, False]), np.array([0, 0]), np.ones(2), np.full(2, RADIUS),
             np.ones(2))
    merged = sphere._merge_fragments(points, blob, centres, np.zeros(2), np.tile(np.eye(3), (2, 1, 1)),
                                     np.array([15.0, 15.0]), *flags, camera.intrinsics)
    assert np.isnan(merged[0][0]).all() and np.array_equal(merged[0][1], centres[1])


def test_detections_from_columns_equal_the_constructor():
    """The batch path sets the same fields as ``Detection(...)``, defaults included, and rejects what the
    constructor would."""
    centres, covariances = [np.array([1.0, 2.0, 3.0]), np.zeros(3)], [np.eye(3), 2.0 * np.eye(3)]
    columns = {"center_W": centres, "covariance_W": covariances, "pixels": [10, 20], "coverage": [1.0, 0.5],
               "rms_m": [0.001, 0.002], "on_border": [False, True], "kind": ["apple", "bomb"]}
    made = detections_from_columns(2, **columns)
    for i, detection in enumerate(made):
        expected = Detection(**{name: values[i] for name, values in columns.items()})
        for name in Detection.__slots__:
            got, want = getattr(detection, name), getattr(expected, name)
            same = np.array_equal(got, want) or (isinstance(want, float) and np.isnan(want) and np.isnan(got))
            assert same, name
    with pytest.raises(TypeError):
        detections_from_columns(1, center_W=centres[:1])  # covariance_W and others missing
    with pytest.raises(TypeError):
        detections_from_columns(2, colour=["red", "green"], **columns)
    with pytest.raises(ValueError):
        detections_from_columns(3, **columns)
