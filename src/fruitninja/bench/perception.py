"""`fruitninja bench perception`: accuracy (§IV.1), kinds, speed (§IV.2), prediction and the closed loop.

Every study runs with the D415 noise model (the default camera) and with the ideal, noiseless camera:

* accuracy: random fruit configurations rendered by the top camera; E = mean over x, y, z of
  |actual − measured| centre, per method and fruit diameter, and how often the true centre lies inside the
  95% ellipsoid of the covariance the detection reports;
* kinds: one object of each catalogue kind in view (and bombs); how often the detector names the kind and
  tells bombs from fruit;
* speed: detector time per image against the number of objects in view (a mix of the catalogue's kinds and
  bombs: the detector classifies every blob and fits each with its kind's radius);
* prediction (open loop): flights of the solver study's distribution rendered at the camera rate by each
  rig (the top camera; the top + side rig) and tracked, the arm at home; the predicted intercept point is
  compared with the truth when the planner would make its plan;
* closed loop: episodes with each rig planning from perception, and with the oracle: fruit sliced; at the
  moment each executed swing was committed, the error of its predicted cut point against the 2σ it was
  committed with; each episode's speed (simulated over wall-clock time) and its cameras' rendering cost;
  and episodes rendered in full frames beside the windowed ones (how much the windows save).

Every random draw comes from ``--seed``. Outputs are written atomically.
"""

from __future__ import annotations

import copy
import json
import sys
import time
from pathlib import Path

import click
import numpy as np
from tqdm import tqdm

from fruitninja.catalogue import fruit_kind_names
from fruitninja.files import atomic_write_text, save_figure
from fruitninja.launcher import sample_launches
from fruitninja.models import home_katana_origin_W
from fruitninja.perception.camera import add_depth_noise, depth_noise_per_m2
from fruitninja.perception.config import CameraConfig
from fruitninja.perception.detection import KindModel
from fruitninja.perception.detectors import make_detector
from fruitninja.perception.render import FruitCamera
from fruitninja.perception.source import scenario_kinds
from fruitninja.perception.tracker import BallisticTracker
from fruitninja.scenario import Scenario, ScenarioError, load_scenario, resolve_scenario_file

METHODS = ("sphere", "paper")
DIAMETERS_M = (0.15, 0.4)
FRUIT_COUNTS = (1, 5, 10, 20, 50)
FRUITS_PER_CONFIGURATION = 3
SPEED_REPEATS = {"sphere": 9, "paper": 3}
"""Timed calls per image and method in the speed study (the paper's method takes ~0.4 s at 50 fruits)."""
SWING_LEAD_S = 0.5
"""How long before the cut the swing starts (s): the last plan made before then is the one executed."""
CAMERAS = ("d415", "ideal")
"""The two cameras every study runs with: the D415 noise model (the default) and the noiseless one."""
CHI2_3_95 = 7.815
"""95% quantile of the chi-square distribution with 3 degrees of freedom: the 95% ellipsoid of a 3-D
covariance holds the errors with e ᵀ Σ⁻¹ e below it."""
BOMB_SHARE_IN_SCENES = 0.2
"""Share of bombs among the objects of the kinds and speed studies' scenes."""
DEFAULT_RIGS = "top,rig-top-side"


# -- scene sampling -------------------------------------------------------------------------------------
def sample_centres_in_view(camera: FruitCamera, count: int, radius_m: float, rng: np.random.Generator,
                           depth_range_m: tuple[float, float] = (2.5, 7.0),
                           margin_px: int = 30) -> np.ndarray:
    """``count`` object centres in W (m) inside the camera's view, at depths ``depth_range_m`` (m) and at
    least ``margin_px`` from the image border, no two objects of radius ``radius_m`` intersecting."""
    k = camera.intrinsics
    centres: list[np.ndarray] = []
    while len(centres) < count:
        u = rng.uniform(margin_px, k.width - margin_px)
        v = rng.uniform(margin_px, k.height - margin_px)
        z = rng.uniform(*depth_range_m)
        p_W = camera.X_WC.multiply(np.array([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z]))
        if all(np.linalg.norm(p_W - c) > 2.0 * radius_m + 0.01 for c in centres):
            centres.append(p_W)
    return np.array(centres)


def random_rotations(count: int, rng: np.random.Generator) -> list:
    """Uniformly random object orientations (Drake ``RotationMatrix``)."""
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RotationMatrix

    rotations = []
    for _ in range(count):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        rotations.append(RotationMatrix(Quaternion(q)))
    return rotations


def _scenario_for(base: Scenario, diameter_m: float | None, count: int) -> Scenario:
    scenario = copy.deepcopy(base)
    scenario.fruit.diameter_m = diameter_m
    scenario.fruit.count = count
    return scenario


def _colors(scenario: Scenario, count: int) -> list:
    # Fruit i wears colors[i % len(colors)], as in the dojo.
    return [scenario.object_spec(i).rgba for i in range(count)]


def _noise_k(camera: FruitCamera) -> float:
    """k (1/m) of the D415 model's noise σ = k·Z² for the camera (as if it were not ideal)."""
    config = copy.deepcopy(camera.camera_config)
    config.ideal = False
    return depth_noise_per_m2(camera.intrinsics, config)


def _noisy(depth: np.ndarray, camera: FruitCamera, rng: np.random.Generator) -> np.ndarray:
    return add_depth_noise(depth, camera.intrinsics, camera.camera_config, rng)


def mixed_specs(base: Scenario, count: int, rng: np.random.Generator) -> tuple[list, list[KindModel]]:
    """``count`` objects of the catalogue's fruit kinds (the paper's fruit only when it is the only kind)
    and, one in five, bombs, with the kinds a detector must know for them."""
    names = [name for name in fruit_kind_names() if name != "paper"] or ["paper"]
    scenario = copy.deepcopy(base)
    scenario.fruit.mix, scenario.fruit.diameter_m, scenario.fruit.colors = names, None, []
    scenario.launch.bomb_share = BOMB_SHARE_IN_SCENES
    specs = []
    for index in range(count):
        if rng.uniform() < BOMB_SHARE_IN_SCENES:
            specs.append(scenario.bomb_spec(index))
        else:
            specs.append(scenario.object_spec(index, names[int(rng.integers(len(names)))]))
    return specs, scenario_kinds(scenario)


# -- accuracy -------------------------------------------------------------------------------------------
def accuracy_study(base: Scenario, configurations: int, rng: np.random.Generator,
                   progress: tqdm | None = None) -> dict:
    """E (m) per method, diameter and camera, with the fruit missed; for the sphere detector also the
    share of true centres inside the reported covariance's 95% ellipsoid."""
    results: dict = {method: {} for method in METHODS}
    for diameter in DIAMETERS_M:
        scenario = _scenario_for(base, diameter, FRUITS_PER_CONFIGURATION)
        radius = 0.5 * diameter
        camera = FruitCamera(scenario, FRUITS_PER_CONFIGURATION)
        k_noise = _noise_k(camera)
        kinds = [KindModel(scenario.fruit.kind, radius)]
        detectors = {(method, name): make_detector(method, kinds, scenario.perception,
                                                   _colors(scenario, FRUITS_PER_CONFIGURATION),
                                                   k_noise if name == "d415" else 0.0)
                     for method in METHODS for name in CAMERAS}
        errors = {key: [] for key in detectors}
        inside = {key: [] for key in detectors}
        missed = dict.fromkeys(detectors, 0)
        for _ in range(configurations):
            centres = sample_centres_in_view(camera, FRUITS_PER_CONFIGURATION, radius, rng)
            camera.place(centres, random_rotations(len(centres), rng))
            rgb, depth = camera.render()
            images = {"ideal": depth, "d415": _noisy(depth, camera, rng)}
            for (method, name), detector in detectors.items():
                found = detector(rgb, images[name], camera.intrinsics, camera.X_WC)
                for truth in centres:
                    if not found:
                        missed[(method, name)] += 1
                        continue
                    nearest = min(found, key=lambda d, p=truth: np.linalg.norm(d.center_W - p))
                    error = nearest.center_W - truth
                    if np.linalg.norm(error) > diameter:
                        missed[(method, name)] += 1
                        continue
                    errors[(method, name)].append(float(np.mean(np.abs(error))))
                    inside[(method, name)].append(bool(error @ np.linalg.solve(nearest.covariance_W, error)
                                                       <= CHI2_3_95))
            if progress is not None:
                progress.update(1)
        for method in METHODS:
            results[method][f"{diameter:g}"] = {
                name: {"mean_error_m": _mean(errors[(method, name)]), "std_error_m": _std(errors[(method, name)]),
                       "missed": missed[(method, name)], "fruits": configurations * FRUITS_PER_CONFIGURATION,
                       **({"within_95_ellipsoid": _mean(inside[(method, name)])} if method == "sphere" else {})}
                for name in CAMERAS}
    return results


def _mean(values: list) -> float | None:
    return float(np.mean(values)) if values else None


def _std(values: list[float]) -> float | None:
    return float(np.std(values)) if values else None


# -- kinds ----------------------------------------------------------------------------------------------
def kinds_study(base: Scenario, configurations: int, rng: np.random.Generator, progress: tqdm | None = None) -> dict:
    """How often the sphere detector names each object's kind (fruit) and tells bombs from fruit, over
    ``configurations`` scenes of mixed kinds and bombs, per camera."""
    per_scene = 6
    specs, kinds = mixed_specs(base, per_scene, rng)
    scenario = copy.deepcopy(base)
    camera = FruitCamera(scenario, 0, specs=specs)
    k_noise = _noise_k(camera)
    largest = max(s.radius_m for s in specs)
    tallies = {name: {"fruit": 0, "kind_right": 0, "bombs": 0, "bombs_found": 0, "fruit_called_bombs": 0,
                      "missed": 0} for name in CAMERAS}
    detectors = {name: make_detector("sphere", kinds, scenario.perception,
                                     depth_sigma_per_m2=k_noise if name == "d415" else 0.0) for name in CAMERAS}
    for _ in range(configurations):
        centres = sample_centres_in_view(camera, per_scene, largest, rng, depth_range_m=(3.0, 6.5))
        camera.place(centres, random_rotations(per_scene, rng))
        rgb, depth = camera.render()
        images = {"ideal": depth, "d415": _noisy(depth, camera, rng)}
        for name, detector in detectors.items():
            found = detector(rgb, images[name], camera.intrinsics, camera.X_WC)
            tally = tallies[name]
            for spec, truth in zip(specs, centres, strict=True):
                nearest = min(found, key=lambda d, p=truth: np.linalg.norm(d.center_W - p), default=None)
                seen = nearest is not None and np.linalg.norm(nearest.center_W - truth) < spec.radius_m
                tally["bombs" if spec.is_bomb else "fruit"] += 1
                if not seen:
                    tally["missed"] += 1
                elif spec.is_bomb:
                    tally["bombs_found"] += nearest.is_bomb
                else:
                    tally["kind_right"] += nearest.kind == spec.kind and not nearest.is_bomb
                    tally["fruit_called_bombs"] += nearest.is_bomb
        if progress is not None:
            progress.update(1)
    return {name: {"kinds": sorted({k.name for k in kinds}), "objects_per_scene": per_scene,
                   "scenes": configurations, **t,
                   "kind_accuracy": t["kind_right"] / t["fruit"] if t["fruit"] else None,
                   "bomb_recall": t["bombs_found"] / t["bombs"] if t["bombs"] else None,
                   "fruit_called_bombs_rate": t["fruit_called_bombs"] / t["fruit"] if t["fruit"] else None}
            for name, t in tallies.items()}


# -- speed ----------------------------------------------------------------------------------------------
def speed_study(base: Scenario, trials: int, rng: np.random.Generator, counts: tuple[int, ...] = FRUIT_COUNTS,
                progress: tqdm | None = None) -> dict:
    """Median detector time per 640×480 image (s) per camera, method and number of objects in view.

    The scenes hold the catalogue's kinds and bombs (``mixed_specs``); the sphere detector knows them all.
    Each trial renders one image per count; the images are then timed round-robin across the counts,
    ``SPEED_REPEATS`` times each (after one warm-up call), so that the machine's drift from minute to minute
    falls on every count alike and the ratios between counts are measured side by side. An image's time is
    the median of its repeats; a count's, the median over the trials. The paper's method runs on the ideal
    images only (it takes 0.4 s at 50 objects). Beside the wall-clock times (``speed``), the CPU time this
    process spent (``cpu``): on a machine shared with other work the first grows, the second hardly.
    """
    specs, kinds = mixed_specs(base, max(counts), rng)
    camera = FruitCamera(base, 0, specs=specs)
    k_noise = _noise_k(camera)
    largest = max(s.radius_m for s in specs)
    colors = [s.rgba for s in specs if not s.is_bomb]
    setups = [("ideal", "sphere", 0.0), ("d415", "sphere", k_noise), ("ideal", "paper", 0.0)]
    detectors = {(name, method, count): make_detector(method, kinds, base.perception, colors[:count], k)
                 for name, method, k in setups for count in counts}
    per_image = {(name, method): {count: [] for count in counts} for name, method, _ in setups}
    per_image_cpu = {(name, method): {count: [] for count in counts} for name, method, _ in setups}
    found: dict = {}
    for _ in range(trials):
        images = {}
        for count in counts:
            camera.place(sample_centres_in_view(camera, count, largest, rng, depth_range_m=(3.0, 7.5)))
            rgb, depth = camera.render()
            images[count] = {"ideal": (rgb, depth), "d415": (rgb, _noisy(depth, camera, rng))}
        for name, method, _ in setups:
            repeats: dict = {count: [] for count in counts}
            cpu: dict = {count: [] for count in counts}
            for count in counts:
                rgb, depth = images[count][name]
                detections = detectors[(name, method, count)](rgb, depth, camera.intrinsics, camera.X_WC)
                found.setdefault(f"{name}/{method}", {}).setdefault(str(count), []).append(len(detections))
            for _ in range(SPEED_REPEATS[method]):
                for count in counts:
                    rgb, depth = images[count][name]
                    start, start_cpu = time.perf_counter(), time.process_time()
                    detectors[(name, method, count)](rgb, depth, camera.intrinsics, camera.X_WC)
                    repeats[count].append(time.perf_counter() - start)
                    cpu[count].append(time.process_time() - start_cpu)
            for count in counts:
                per_image[(name, method)][count].append(float(np.median(repeats[count])))
                per_image_cpu[(name, method)][count].append(float(np.median(cpu[count])))
        if progress is not None:
            progress.update(len(counts))
    timings: dict = {name: {} for name in CAMERAS}
    cpu_timings: dict = {name: {} for name in CAMERAS}
    for (name, method), per_count in per_image.items():
        timings[name][method] = {str(count): float(np.median(per_count[count])) for count in counts}
        cpu_timings[name][method] = {str(count): float(np.median(per_image_cpu[(name, method)][count]))
                                     for count in counts}
    return {"speed": timings, "cpu": cpu_timings, "detections_found": found,
            "kinds": sorted({k.name for k in kinds})}


def plot_speed(speed: dict, path: Path) -> None:
    """Median time per image (ms) against objects in view, one line per camera and method, written
    atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 4))
    for name, per_method in speed.items():
        for method, per_count in per_method.items():
            counts = [int(c) for c in per_count]
            axes.plot(counts, [1e3 * per_count[str(c)] for c in counts], marker="o", label=f"{method}, {name}")
    axes.axhline(3.0, color="grey", linestyle="--", linewidth=1, label="3 ms target")
    axes.set_xlabel("objects in view (kinds and bombs mixed)")
    axes.set_ylabel("time per 640×480 image (ms, median)")
    axes.set_yscale("log")
    axes.set_title("Perception speed (cf. paper Fig. 8: ~300 ms for 50)")
    axes.legend()
    axes.grid(True, which="both", alpha=0.3)
    figure.tight_layout()
    save_figure(figure, path, dpi=120)


# -- prediction (open loop) -----------------------------------------------------------------------------
def prediction_study(base: Scenario, cameras: list[CameraConfig], flights: int, seed: int,
                     progress: tqdm | None = None) -> dict:
    """Error (m) of the predicted intercept point at plan time, per camera (D415 noise, ideal), over
    ``flights`` single-fruit flights of the scenario's launch distribution (seeds ``seed``, ``seed + 1``,
    ...) seen by the rig ``cameras``.

    Frames are rendered at each camera's rate along each true flight (arm at home) and every camera's
    detections go to one tracker. Plans are made as the planner makes them: at the first published
    prediction, and again whenever the predicted point moves by more than ``planner.replan_threshold_m``;
    the plan executed is the last one made by ``SWING_LEAD_S`` before the fruit reaches its target, and its
    error is the one counted, beside the 2σ of its prediction there (2·sqrt of the largest eigenvalue) and
    whether the truth lies in the prediction's 95% ellipsoid. ``latest`` gives the same for the prediction
    of the last frame by then: what a planner that commits as late as it can would be handed.
    """
    scenario = _scenario_for(base, base.fruit.diameter_m, 1)
    scenario.cameras = copy.deepcopy(cameras)
    rig = [FruitCamera(scenario, 1, camera=index) for index in range(len(cameras))]
    kinds = scenario_kinds(scenario)
    noise = {name: [_noise_k(camera) if name == "d415" else 0.0 for camera in rig] for name in CAMERAS}
    detectors = {name: [make_detector("sphere", kinds, scenario.perception, depth_sigma_per_m2=k) for k in ks]
                 for name, ks in noise.items()}
    noise_rng = np.random.default_rng([seed, 7])
    p0_W = home_katana_origin_W()
    outcomes = {name: {"executed": [], "first": [], "two_sigma": [], "inside": [], "unseen": 0, "latest": [],
                       "latest_two_sigma": [], "latest_inside": []} for name in CAMERAS}
    for flight in range(flights):
        (launch,) = sample_launches(scenario.launch, 1, p0_W, np.random.default_rng(seed + flight))
        cut_time, truth = launch.target_time_s, launch.target_W
        trackers = {name: BallisticTracker(scenario.perception, tuple(kinds)) for name in CAMERAS}
        plans: dict = {name: [] for name in CAMERAS}
        latest: dict = dict.fromkeys(CAMERAS)
        frame_times = sorted({round(k / c.rate_hz, 9) for c in cameras
                              for k in range(int((cut_time - SWING_LEAD_S) * c.rate_hz) + 1)})
        for t in frame_times:
            for index, (camera, config) in enumerate(zip(rig, cameras, strict=True)):
                if abs(round(t * config.rate_hz) - t * config.rate_hz) > 1e-6:
                    continue
                camera.place(launch.state_at(t)[0][None, :])
                rgb, depth = camera.render(t)
                images = {"ideal": depth, "d415": _noisy(depth, camera, noise_rng)}
                for name in CAMERAS:
                    found = detectors[name][index](rgb, images[name], camera.intrinsics, camera.X_WC)
                    trackers[name] = trackers[name].update(t, found)
            for name in CAMERAS:
                predictions = [p for p in trackers[name].predictions() if not p.is_bomb]
                if not predictions:
                    continue
                prediction = predictions[0]
                point = prediction.position_at(cut_time)
                latest[name] = (point, prediction.position_covariance_at(cut_time))
                last = plans[name][-1][0] if plans[name] else None
                if last is None or np.linalg.norm(point - last) > scenario.planner.replan_threshold_m:
                    plans[name].append((point, prediction.position_covariance_at(cut_time)))
        for name in CAMERAS:
            made = plans[name]
            if not made:
                outcomes[name]["unseen"] += 1
                continue
            (point, covariance), (first_point, _) = made[-1], made[0]
            error = point - truth
            outcomes[name]["executed"].append(float(np.linalg.norm(error)))
            outcomes[name]["first"].append(float(np.linalg.norm(first_point - truth)))
            outcomes[name]["two_sigma"].append(2.0 * float(np.sqrt(np.linalg.eigvalsh(covariance)[-1])))
            outcomes[name]["inside"].append(bool(error @ np.linalg.solve(covariance, error) <= CHI2_3_95))
            point, covariance = latest[name]
            error = point - truth
            outcomes[name]["latest"].append(float(np.linalg.norm(error)))
            outcomes[name]["latest_two_sigma"].append(2.0 * float(np.sqrt(np.linalg.eigvalsh(covariance)[-1])))
            outcomes[name]["latest_inside"].append(bool(error @ np.linalg.solve(covariance, error) <= CHI2_3_95))
        if progress is not None:
            progress.update(1)
    return {name: {
        "median_error_m": _percentile(o["executed"], 50), "p95_error_m": _percentile(o["executed"], 95),
        "median_two_sigma_m": _percentile(o["two_sigma"], 50), "within_95_ellipsoid": _mean(o["inside"]),
        "within_two_sigma": _mean([e <= s for e, s in zip(o["executed"], o["two_sigma"], strict=True)]),
        "flights": flights, "flights_without_prediction": o["unseen"],
        "first_plan": {"median_error_m": _percentile(o["first"], 50), "p95_error_m": _percentile(o["first"], 95)},
        "latest": {"median_error_m": _percentile(o["latest"], 50), "p95_error_m": _percentile(o["latest"], 95),
                   "median_two_sigma_m": _percentile(o["latest_two_sigma"], 50),
                   "within_95_ellipsoid": _mean(o["latest_inside"])},
        "swing_lead_s": SWING_LEAD_S} for name, o in outcomes.items()}


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


# -- closed loop ----------------------------------------------------------------------------------------
def committed_swings(episode, result) -> list[dict]:
    """Each plan of a swing the arm executed in ``episode`` (after ``result = episode.result()``), in time
    order: the error (m) of its predicted cut point against the true centre of the fruit it was for at the
    predicted cut time, the 2σ (m) it was made with (the plan's ``cut_point_uncertainty_m`` when it has one,
    else 2·sqrt of the largest eigenvalue of its prediction's position covariance there), whether the truth
    lay in the prediction's 95% ellipsoid (None without the prediction), and its place in its swing:
    ``first`` for the plan the motion started on (the commitment), ``last`` for the one in force at the cut
    (both for a swing never re-targeted)."""
    if episode.planner is None:
        return []
    root = episode.simulator.get_context()
    schedule = episode.planner.schedule(episode.planner.GetMyContextFromRoot(root))
    perception = (episode.diagram.GetSubsystemByName("perception")
                  if episode.diagram.HasSubsystemNamed("perception") else None)
    state = perception.perception_state(perception.GetMyContextFromRoot(root)) if perception is not None else None
    fruits = {fruit.fruit_id: fruit for fruit in result.fruits}
    swings = []
    for swing in schedule.swings:
        if not swing.success or swing.start_time_s > result.sim_time_s or swing.target_fruit_id not in fruits:
            continue
        fruit = fruits[swing.target_fruit_id]
        t_cut = swing.predicted_cut_time_s
        first_contact = min((c.time_s for c in fruit.contacts), default=np.inf)
        if first_contact < swing.plan_time_s:
            continue  # the flight had already changed: its ballistic truth is unknown
        error = np.asarray(swing.predicted_cut_point_W) - fruit.launch.state_at(t_cut)[0]
        covariance = None
        if state is not None:
            prediction = next((p for p in state.published_at(swing.plan_time_s) if p.fruit_id == swing.fruit_id),
                              None)
            if prediction is not None:
                covariance = prediction.position_covariance_at(t_cut)
        declared = getattr(swing, "cut_point_uncertainty_m", None)
        two_sigma = (float(declared) if declared is not None and np.isfinite(declared) else
                     2.0 * float(np.sqrt(np.linalg.eigvalsh(covariance)[-1])) if covariance is not None else None)
        swings.append({
            "fruit": swing.target_fruit_id, "swing": swing.swing_id, "plan_time_s": swing.plan_time_s,
            "cut_time_s": t_cut, "commit": swing.commit,
            "sliced": fruit.sliced, "error_m": float(np.linalg.norm(error)), "two_sigma_m": two_sigma,
            "two_sigma_from_plan": declared is not None,
            "within_95_ellipsoid": None if covariance is None else bool(
                error @ np.linalg.solve(covariance, error) <= CHI2_3_95)})
    for plan in swings:
        same = [other for other in swings if other["swing"] == plan["swing"] and other["fruit"] == plan["fruit"]]
        plan["first"], plan["last"] = plan is same[0], plan is same[-1]
    return swings


def _error_figures(swings: list[dict]) -> dict:
    """Median and p95 error (m), median 2σ (m) and the share of errors within it, over ``swings``."""
    errors = [s["error_m"] for s in swings]
    with_sigma = [s for s in swings if s["two_sigma_m"] is not None]
    return {"plans": len(swings), "median_error_m": _percentile(errors, 50), "p95_error_m": _percentile(errors, 95),
            "median_two_sigma_m": _percentile([s["two_sigma_m"] for s in with_sigma], 50),
            "within_two_sigma": _mean([s["error_m"] <= s["two_sigma_m"] for s in with_sigma])}


def _episode(scenario: Scenario):
    """Run one episode: (episode, result, CPU seconds it took, all threads of this process)."""
    from fruitninja.episode import build_episode

    started = time.process_time()
    episode = build_episode(scenario)
    episode.advance_to(scenario.sim.duration_s)
    return episode, episode.result(), time.process_time() - started


def closed_loop_study(base: Scenario, rigs: dict[str, list[CameraConfig]], seeds: int, seed: int, solver: str,
                      progress: tqdm | None = None) -> dict:
    """Per rig (D415 noise), over ``seeds`` episodes planned by ``solver`` from perception: fruit sliced,
    the committed swings' cut-point errors against their 2σ, each episode's speed and its cameras' costs;
    and fruit sliced with the oracle on the same seeds."""
    results: dict = {"solver": solver, "seeds": list(range(seed, seed + seeds)), "rigs": {}}
    for rig, cameras in rigs.items():
        sliced, speeds, cpu_speeds, swings, costs = [], [], [], [], []
        for offset in range(seeds):
            scenario = copy.deepcopy(base)
            scenario.seed, scenario.planner.solver, scenario.record_replay = seed + offset, solver, False
            scenario.perception.oracle = False
            scenario.cameras = copy.deepcopy(cameras)
            episode, result, cpu_s = _episode(scenario)
            sliced.append(sum(f.sliced for f in result.fruits))
            speeds.append(result.sim_time_s / result.wall_time_s)
            cpu_speeds.append(result.sim_time_s / cpu_s)
            swings.extend(committed_swings(episode, result))
            costs.append(result.extra.get("sim_speed", {}).get("cameras", {}))
            if progress is not None:
                progress.update(1)
        with_sigma = [s for s in swings if s["two_sigma_m"] is not None]
        ellipsoid = [s["within_95_ellipsoid"] for s in swings if s["within_95_ellipsoid"] is not None]
        results["rigs"][rig] = {
            "cameras": [c.name for c in cameras], "fruit": seeds * base.fruit.count, "sliced": int(sum(sliced)),
            "commitment": {
                **_error_figures([s for s in swings if s["first"]]),
                "swings": sum(s["first"] for s in swings),
                "re_targets": _error_figures([s for s in swings if not s["first"]]),
                "at_the_cut": _error_figures([s for s in swings if s["last"]]),
                "every_plan": _error_figures(swings),
                "within_95_ellipsoid": _mean(ellipsoid),
                "two_sigma_from_plans": bool(with_sigma) and all(s["two_sigma_from_plan"] for s in with_sigma),
                "per_swing": swings},
            "sim_speed": {"median": _percentile(speeds, 50), "min": min(speeds) if speeds else None,
                          "cpu_median": _percentile(cpu_speeds, 50)},
            "render_ms_per_frame": {name: _percentile([c[name]["render_ms_median"] for c in costs
                                                       if c.get(name, {}).get("render_ms_median") is not None], 50)
                                    for name in (c.name for c in cameras)},
            "detect_ms_per_frame": {name: _percentile([c[name]["detect_ms_median"] for c in costs
                                                       if c.get(name, {}).get("detect_ms_median") is not None], 50)
                                    for name in (c.name for c in cameras)},
        }
    oracle, oracle_speeds = [], []
    for offset in range(seeds):
        scenario = copy.deepcopy(base)
        scenario.seed, scenario.planner.solver, scenario.record_replay = seed + offset, solver, False
        scenario.perception.oracle = True
        _, result, cpu_s = _episode(scenario)
        oracle.append(sum(f.sliced for f in result.fruits))
        oracle_speeds.append((result.sim_time_s / result.wall_time_s, result.sim_time_s / cpu_s))
        if progress is not None:
            progress.update(1)
    results["oracle_sliced"] = int(sum(oracle))
    results["oracle_sim_speed"] = {"median": _percentile([w for w, _ in oracle_speeds], 50),
                                   "cpu_median": _percentile([c for _, c in oracle_speeds], 50)}
    return results


def render_speed_study(base: Scenario, episodes: int, seed: int, progress: tqdm | None = None) -> dict:
    """Episodes of the base rig rendered in windows (the default) and in full frames, alternately on the same
    seeds so that both meet the same machine load: simulated over wall-clock time and over the CPU time the
    process used (a machine shared with other work slows the first, hardly the second), and what rendering
    cost."""
    speeds: dict = {"windowed": [], "full_frame": []}
    cpu_speeds: dict = {"windowed": [], "full_frame": []}
    render: dict = {"windowed": [], "full_frame": []}
    for offset in range(episodes):
        for mode in ("windowed", "full_frame"):
            scenario = copy.deepcopy(base)
            scenario.seed, scenario.record_replay, scenario.perception.oracle = seed + offset, False, False
            for camera in scenario.cameras:
                camera.full_frame = mode == "full_frame"
            _, result, cpu_s = _episode(scenario)
            speeds[mode].append(result.sim_time_s / result.wall_time_s)
            cpu_speeds[mode].append(result.sim_time_s / cpu_s)
            render[mode].append(sum(c["render_ms_total"] for c in result.extra["sim_speed"]["cameras"].values()))
            if progress is not None:
                progress.update(1)
    return {mode: {"sim_speed_median": _percentile(speeds[mode], 50),
                   "cpu_speed_median": _percentile(cpu_speeds[mode], 50),
                   "render_ms_per_episode_median": _percentile(render[mode], 50)} for mode in speeds} | {
        "episodes": episodes}


# -- command --------------------------------------------------------------------------------------------
def _fail(message: str) -> None:
    """Print ``message`` as one line on stderr and exit with code 2 (as ``fruitninja.cli.fail``)."""
    click.echo(f"fruitninja: error: {message}", err=True)
    sys.exit(2)


def _count(text: str, name: str, low: int, high: int) -> int:
    try:
        value = int(text)
    except ValueError:
        _fail(f"{name} must be an integer in [{low}, {high}], got {text!r}")
    if not low <= value <= high:
        _fail(f"{name} must be an integer in [{low}, {high}], got {value}")
    return value


def _rigs(text: str, base: Scenario) -> dict[str, list[CameraConfig]]:
    """The rigs named in ``text``: ``top`` is the scenario's own cameras; any other name is a built-in
    scenario or a YAML file whose ``cameras`` are taken."""
    rigs = {}
    for name in (part.strip() for part in text.split(",")):
        if not name:
            _fail(f"--rigs must be a comma-separated list of rigs, got {text!r}")
        if name == "top":
            rigs[name] = copy.deepcopy(base.cameras)
            continue
        try:
            rigs[name.removeprefix("rig-")] = load_scenario(filename=resolve_scenario_file(name)).cameras
        except ScenarioError as error:
            _fail(f"--rigs: {error}")
    return rigs


@click.command("perception",
               context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110})
@click.option("--out", "out_dir", metavar="DIR", help="Output folder (required): perception.json and "
              "perception_speed.png are written there.")
@click.option("--configurations", "configurations_text", default="20", show_default=True, metavar="N",
              help="Random configurations per method and diameter for the accuracy study (paper: 20), and "
                   "scenes for the kinds study.")
@click.option("--trials", "trials_text", default="5", show_default=True, metavar="N",
              help="Images per object count for the speed study; the median is reported (paper: 5).")
@click.option("--flights", "flights_text", default="20", show_default=True, metavar="N",
              help="Flights tracked per rig for the open-loop prediction study.")
@click.option("--closed-loop-seeds", "closed_loop_text", default="0", show_default=True, metavar="N",
              help="Also run N episodes per rig planning from perception, and N with the oracle (0: skip; each "
                   "episode takes a few seconds).")
@click.option("--speed-episodes", "speed_text", default="0", show_default=True, metavar="N",
              help="Also run N episodes of the top camera rendered in windows and N in full frames, "
                   "alternately (0: skip).")
@click.option("--solver", default="kto", show_default=True, help="Planner of the closed-loop episodes.")
@click.option("--rigs", "rigs_text", default=DEFAULT_RIGS, show_default=True,
              help="Camera rigs to compare: 'top' (the scenario's cameras) and built-in scenarios or YAML files "
                   "whose cameras make a rig.")
@click.option("--seed", "seed_text", default="0", show_default=True, metavar="S",
              help="Seed of every random draw (placements, depth noise, flights, episodes).")
@click.option("--quick", is_flag=True,
              help="Small sizes for a smoke test: 2 configurations, 1 trial, 2 flights, object counts 1, 5.")
@click.option("--scenario", "scenario_file", type=click.Path(dir_okay=False),
              help="YAML scenario (or a built-in's name) layered over the defaults (cameras, perception, launches).")
def _command(out_dir, configurations_text, trials_text, flights_text, closed_loop_text, speed_text, solver,
             rigs_text, seed_text, quick, scenario_file) -> None:
    """Measure the perception: accuracy (paper §IV.1), kinds, speed (§IV.2), prediction and the closed loop,
    each with the D415 noise model and with the ideal camera.

    Writes DIR/perception.json with {"accuracy": {METHOD: {"0.15": {"d415": {"mean_error_m", ...}, "ideal":
    {...}}, "0.4": {...}}}, "kinds": {CAMERA: {"kind_accuracy", "bomb_recall", ...}}, "speed": {CAMERA:
    {METHOD: {"1": median_s, ..., "50": median_s}}}, "prediction": {RIG: {CAMERA: {"median_error_m",
    "p95_error_m", "within_95_ellipsoid", ...}}}, "closed_loop": {...}} (and more keys), and
    DIR/perception_speed.png.
    """
    if not out_dir:
        _fail("--out DIR is required")
    configurations = _count(configurations_text, "--configurations", 1, 1000)
    trials = _count(trials_text, "--trials", 1, 100)
    flights = _count(flights_text, "--flights", 1, 1000)
    closed_loop_seeds = _count(closed_loop_text, "--closed-loop-seeds", 0, 1000)
    speed_episodes = _count(speed_text, "--speed-episodes", 0, 100)
    seed = _count(seed_text, "--seed", 0, 2**31 - 1)
    try:
        base = load_scenario(filename=scenario_file)
        load_scenario(text=f"{{planner: {{solver: {json.dumps(solver)}}}}}")
    except ScenarioError as error:
        _fail(str(error))
    rigs = _rigs(rigs_text, base)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        _fail(f"--out {out_dir} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    counts = (1, 5) if quick else FRUIT_COUNTS
    if quick:
        configurations, trials, flights = 2, 1, 2
    rng = np.random.default_rng(seed)
    total = (len(DIAMETERS_M) * configurations + configurations + len(counts) * trials + len(rigs) * flights
             + (len(rigs) + 1) * closed_loop_seeds + 2 * speed_episodes)
    with tqdm(total=total, desc="perception bench", unit="step") as progress:
        progress.set_postfix_str("accuracy")
        accuracy = accuracy_study(base, configurations, rng, progress)
        progress.set_postfix_str("kinds")
        kinds = kinds_study(base, configurations, rng, progress)
        progress.set_postfix_str("speed")
        speed = speed_study(base, trials, rng, counts, progress)
        progress.set_postfix_str("prediction")
        prediction = {rig: prediction_study(base, cameras, flights, seed, progress) for rig, cameras in rigs.items()}
        closed = render = None
        if closed_loop_seeds:
            progress.set_postfix_str("closed loop")
            closed = closed_loop_study(base, rigs, closed_loop_seeds, seed, solver, progress)
        if speed_episodes:
            progress.set_postfix_str("render speed")
            render = render_speed_study(base, speed_episodes, seed, progress)
    document = {"accuracy": accuracy, "kinds": kinds, "speed": speed["speed"], "speed_cpu": speed["cpu"],
                "prediction": prediction,
                "speed_detections_found": speed["detections_found"], "speed_kinds": speed["kinds"],
                "options": {"configurations": configurations, "trials": trials, "flights": flights,
                            "seed": seed, "quick": quick, "rigs": {rig: [c.name for c in cameras]
                                                                   for rig, cameras in rigs.items()},
                            "fruits_per_configuration": FRUITS_PER_CONFIGURATION}}
    if closed is not None:
        document["closed_loop"] = closed
    if render is not None:
        document["render_speed"] = render
    atomic_write_text(out / "perception.json", json.dumps(document, indent=2) + "\n")
    plot_speed(speed["speed"], out / "perception_speed.png")
    _print_summary(document)
    click.echo(f"wrote {out / 'perception.json'} and {out / 'perception_speed.png'}")


def _print_summary(document: dict) -> None:
    for method, per_size in document["accuracy"].items():
        for size, figures in per_size.items():
            d415, ideal = figures["d415"], figures["ideal"]
            calibration = (f"; {100 * d415['within_95_ellipsoid']:.0f}% of true centres in the 95% ellipsoid"
                           if d415.get("within_95_ellipsoid") is not None else "")
            click.echo(f"accuracy {method:6s} {size:>4s} m: E = {_mm(d415['mean_error_m'])} with the D415, "
                       f"{_mm(ideal['mean_error_m'])} ideal (missed {d415['missed']} / {ideal['missed']} of "
                       f"{d415['fruits']}){calibration}")
    for name, figures in document["kinds"].items():
        click.echo(f"kinds    {name:6s}: kind right {_pct(figures['kind_accuracy'])} of fruit, bombs found "
                   f"{_pct(figures['bomb_recall'])}, fruit taken for bombs {_pct(figures['fruit_called_bombs_rate'])}, "
                   f"missed {figures['missed']} ({', '.join(figures['kinds'])})")
    for name, per_method in document["speed"].items():
        for method, per_count in per_method.items():
            cpu = document["speed_cpu"][name][method]
            cells = ", ".join(f"{c}: {1e3 * s:.2f} ms ({1e3 * cpu[c]:.2f} CPU)" for c, s in per_count.items())
            click.echo(f"speed    {method:6s} {name:6s} {cells}")
    for rig, per_camera in document["prediction"].items():
        for name, p in per_camera.items():
            latest = p["latest"]
            click.echo(f"prediction {rig:9s} {name:6s}: median {_mm(p['median_error_m'])}, p95 "
                       f"{_mm(p['p95_error_m'])}, 2σ {_mm(p['median_two_sigma_m'])}, in the 95% ellipsoid "
                       f"{_pct(p['within_95_ellipsoid'])}, within 2σ {_pct(p['within_two_sigma'])}; latest "
                       f"{_mm(latest['median_error_m'])} / {_mm(latest['p95_error_m'])}, 2σ "
                       f"{_mm(latest['median_two_sigma_m'])}, in the ellipsoid {_pct(latest['within_95_ellipsoid'])}")
    if "closed_loop" in document:
        c = document["closed_loop"]
        for rig, r in c["rigs"].items():
            m = r["commitment"]
            click.echo(f"closed loop {rig:9s} ({c['solver']}, {len(c['seeds'])} seeds): sliced {r['sliced']} of "
                       f"{r['fruit']} (oracle {c['oracle_sliced']}); cut point at commitment ({m['swings']} swings) "
                       f"median {_mm(m['median_error_m'])}, p95 {_mm(m['p95_error_m'])}, 2σ "
                       f"{_mm(m['median_two_sigma_m'])}, within 2σ {_pct(m['within_two_sigma'])}; at the cut "
                       f"(the last re-target) {_mm(m['at_the_cut']['median_error_m'])} / "
                       f"{_mm(m['at_the_cut']['p95_error_m'])}, within 2σ {_pct(m['at_the_cut']['within_two_sigma'])}; "
                       f"every plan {_mm(m['every_plan']['median_error_m'])} / {_mm(m['every_plan']['p95_error_m'])}, "
                       f"in the 95% ellipsoid {_pct(m['within_95_ellipsoid'])}; "
                       f"{r['sim_speed']['median']:.2f}× real time (median; {r['sim_speed']['cpu_median']:.2f}× "
                       f"per CPU second), render ms per frame "
                       f"{', '.join(f'{n} {v:.2f}' for n, v in r['render_ms_per_frame'].items() if v is not None)}")
    if "render_speed" in document:
        r = document["render_speed"]
        windowed, full = r["windowed"], r["full_frame"]
        click.echo(f"render speed ({r['episodes']} episodes each): windowed {windowed['sim_speed_median']:.2f}× "
                   f"real time ({windowed['cpu_speed_median']:.2f}× per CPU second), "
                   f"{windowed['render_ms_per_episode_median']:.0f} ms rendering; full frames "
                   f"{full['sim_speed_median']:.2f}× ({full['cpu_speed_median']:.2f}×), "
                   f"{full['render_ms_per_episode_median']:.0f} ms")


def _mm(value: float | None) -> str:
    return "n/a" if value is None else f"{1e3 * value:.2f} mm"


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.0f}%"


command = _command
