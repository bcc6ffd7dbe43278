"""The camera rig and the perception system in Drake diagrams: windowed rendering, seeded depth noise,
latency, several cameras fused, cut events, and the costs reported in an episode."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from fruitninja.perception.camera import add_rig_camera
from fruitninja.perception.detectors import make_detector
from fruitninja.perception.source import add_prediction_source, object_frames, scenario_kinds
from fruitninja.planning.types import GRAVITY_W
from fruitninja.scenario import Scenario, ScenarioError, load_scenario
from fruitninja.world import build_dojo, park_everything, set_fruit_state

P0, V0 = np.array([1.2, -1.5, -2.0]), np.array([0.0, 0.5, 6.5])
"""A flight that never comes within the arm's reach."""


def _flight(t: float) -> np.ndarray:
    return P0 + V0 * t + 0.5 * GRAVITY_W * t * t


def _diagram(scenario: Scenario):
    builder = DiagramBuilder()
    dojo = build_dojo(builder, scenario)
    port = add_prediction_source(builder, dojo, scenario, [])
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    set_fruit_state(dojo.plant, dojo.plant.GetMyMutableContextFromRoot(context), dojo.fruits[0], P0,
                    V0 - 0.5 * GRAVITY_W * scenario.sim.time_step_s)
    return diagram, simulator, port


def _predictions(simulator, port):
    return port.Eval(port.get_system().GetMyContextFromRoot(simulator.get_context()))


@pytest.mark.parametrize("ideal", [True, False])
def test_perception_system_outputs_predictions_in_a_diagram(ideal):
    scenario = load_scenario(text=f"{{cameras: [{{ideal: {str(ideal).lower()}}}]}}")
    _, simulator, port = _diagram(scenario)
    simulator.AdvanceTo(0.4)
    (prediction,) = _predictions(simulator, port)
    error = prediction.position_at(0.6) - _flight(0.6)
    if ideal:
        assert np.linalg.norm(error) < 0.01
    else:  # the D415's noise at 5–7 m: centimetres, and the prediction says so
        assert np.linalg.norm(error) < 0.15
        assert error @ np.linalg.solve(prediction.position_covariance_at(0.6), error) < 25.0


def test_predictions_are_published_after_the_latency_budget():
    scenario = load_scenario(text="{cameras: [{ideal: true}], perception: {latency_s: 0.02}}")
    _, simulator, port = _diagram(scenario)
    perception = port.get_system()
    period = 1.0 / scenario.cameras[0].rate_hz
    simulator.AdvanceTo(5 * period + 0.01)  # frame 5 taken, its predictions not yet out
    state = perception.perception_state(perception.GetMyContextFromRoot(simulator.get_context()))
    assert [round(p.available_s - p.frame_time_s, 9) for p in state.publications] == [0.02] * 6
    step = scenario.sim.time_step_s
    (early,) = _predictions(simulator, port)
    assert early.reference_time_s == pytest.approx(math.ceil(4 * period / step) * step)
    simulator.AdvanceTo(5 * period + 0.021)
    (late,) = _predictions(simulator, port)
    assert late.reference_time_s == pytest.approx(math.ceil(5 * period / step) * step)


def test_frames_are_stamped_with_the_time_of_the_world_they_show():
    """Between the plant's 1 ms steps the scene shows the state of the next step: a 30 Hz frame is stamped
    with that step's time, so an ideal camera's detections sit on the true flight (stamped with the time the
    frame was taken, they were off by up to 0.67 ms of flight, 4 mm here)."""
    scenario = load_scenario(text="{cameras: [{ideal: true}]}")
    _, simulator, port = _diagram(scenario)
    perception = port.get_system()
    simulator.AdvanceTo(0.3)
    state = perception.perception_state(perception.GetMyContextFromRoot(simulator.get_context()))
    step = scenario.sim.time_step_s
    stamps = [p.frame_time_s for p in state.publications]
    assert all(abs(t / step - round(t / step)) < 1e-6 for t in stamps)
    for publication in state.publications[3:]:
        (prediction,) = publication.predictions
        t = publication.frame_time_s
        assert np.linalg.norm(prediction.position_at(t) - _flight(t)) < 3e-4


def test_rig_cameras_render_windows_that_match_the_full_image():
    """Where a launched object is in view, the window the camera renders holds every pixel of it, and the
    detections from the window equal those from the full image; with no object in view nothing renders."""
    scenario = load_scenario(text="{cameras: [{ideal: true}]}")
    builder = DiagramBuilder()
    dojo = build_dojo(builder, scenario)
    objects = object_frames(dojo)
    windowed = add_rig_camera(builder, dojo.scene_graph, scenario.cameras[0], 0, objects, 0)
    full_config = load_scenario(text="{cameras: [{ideal: true, full_frame: true, name: full}]}").cameras[0]
    full = add_rig_camera(builder, dojo.scene_graph, full_config, 1, objects, 0)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = dojo.plant.GetMyMutableContextFromRoot(context)
    park_everything(dojo, plant_context)  # the piece bodies too, as before any launch
    detector = make_detector("sphere", scenario_kinds(scenario), scenario.perception)

    def frames():
        return [camera.GetOutputPort("frame").Eval(camera.GetMyContextFromRoot(context)) for camera in (windowed, full)]

    set_fruit_state(dojo.plant, plant_context, dojo.fruits[0], np.array([0.0, 0.0, -60.0]), np.zeros(3))
    empty, whole = frames()
    assert empty.empty and empty.pixels == 0 and not whole.empty
    for centre in ([1.0, 1.2, -1.0], [0.8, -0.5, 1.5], [1.3, 0.3, 0.4]):
        set_fruit_state(dojo.plant, plant_context, dojo.fruits[0], np.array(centre), np.zeros(3))
        context.SetTime(context.get_time() + 0.1)
        window, whole = frames()
        assert 0 < window.pixels < 0.5 * whole.pixels
        found = [detector(f.rgb, f.depth, f.intrinsics, f.X_WC) for f in (window, whole)]
        assert len(found[0]) == len(found[1]) == 1
        assert np.linalg.norm(found[0][0].center_W - found[1][0].center_W) < 1e-6
        assert np.linalg.norm(found[0][0].center_W - centre) < 0.003


def test_depth_noise_is_drawn_per_frame_from_the_seed():
    scenario = Scenario()
    builder = DiagramBuilder()
    dojo = build_dojo(builder, scenario)
    camera = add_rig_camera(builder, dojo.scene_graph, scenario.cameras[0], 0, object_frames(dojo), 3)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    set_fruit_state(dojo.plant, dojo.plant.GetMyMutableContextFromRoot(context), dojo.fruits[0],
                    np.array([1.0, 0.5, 0.0]), np.zeros(3))
    camera_context = camera.GetMyContextFromRoot(context)

    def depth_at(t: float) -> np.ndarray:
        context.SetTime(t)
        return camera.GetOutputPort("frame").Eval(camera_context).depth.copy()

    first, again, later = depth_at(1.0), depth_at(1.0 + 1e-9), depth_at(1.0 + 1.0 / 30.0)
    finite = np.isfinite(first)
    assert finite.any() and np.array_equal(first[finite], again[finite])
    assert not np.array_equal(first[finite], later[finite])
    camera.set_noise_seed(camera_context, 4)
    assert not np.array_equal(first[finite], depth_at(1.0 + 2e-9)[finite])


def test_two_cameras_feed_one_track():
    scenario = load_scenario(filename="rig-top-side")
    _, simulator, port = _diagram(scenario)
    simulator.AdvanceTo(0.45)
    perception = port.get_system()
    tracker = perception.tracker(perception.GetMyContextFromRoot(simulator.get_context()))
    (prediction,) = _predictions(simulator, port)
    (track,) = [t for t in tracker.tracks if t.track_id == prediction.fruit_id]
    assert {o.detection.camera for o in track.observations} == {0, 1}
    error = prediction.position_at(0.6) - _flight(0.6)
    assert error @ np.linalg.solve(prediction.position_covariance_at(0.6), error) < 25.0


def test_an_episode_reports_each_cameras_cost_and_plans_for_no_piece():
    from fruitninja.episode import build_episode

    scenario = load_scenario(text="{record_replay: false, seed: 0}")
    episode = build_episode(scenario)
    episode.advance_to(scenario.sim.duration_s)
    result = episode.result()
    report = result.to_json()["sim_speed"]
    top = report["cameras"]["top"]
    # Frames at k / rate for every k with k / rate < duration, and the one at the duration itself when a
    # step of the episode ends just before it (where the cut monitor splits the run).
    assert top["frames"] - round(scenario.sim.duration_s * scenario.cameras[0].rate_hz) in (0, 1)
    assert 0 < top["frames_rendered"] <= top["frames"] and 0 < top["image_share_rendered"] < 0.5
    assert top["render_ms_median"] > 0 and top["detect_ms_median"] > 0
    (fruit,) = result.fruits
    perception = episode.diagram.GetSubsystemByName("perception")
    state = perception.perception_state(perception.GetMyContextFromRoot(episode.simulator.get_context()))
    if fruit.sliced:  # told of the cut, perception publishes nothing of the pieces
        assert [m.time_s for m in state.tracker.cut_marks] == [fruit.cut_time_s]
        after = [p for p in state.publications if p.frame_time_s > fruit.cut_time_s]
        assert after and all(not p.predictions for p in after)


@pytest.mark.parametrize(("text", "field"), [
    ("{cameras: []}", "cameras"),
    ("{cameras: [{name: a}, {name: a}]}", "cameras[1].name"),
    ("{cameras: [{}, {width: 5}]}", "cameras[1].width"),
    ("{cameras: [{position_W: [0, 0, .nan]}]}", "cameras[0].position_W"),
    ("{cameras: [{rate_hz: fast}]}", "cameras[0].rate_hz"),
    ("{cameras: [{ideal: true, colour: red}]}", "cameras[0].colour"),
    ("{perception: {latency_s: -1}}", "perception.latency_s"),
])
def test_bad_cameras_are_refused_naming_the_field(text, field):
    with pytest.raises(ScenarioError) as error:
        load_scenario(text=text)
    assert str(error.value).startswith(field)


def test_a_camera_view_sees_a_sphere_where_any_of_it_is_in_its_image_and_depth_range():
    from fruitninja.perception.camera import CameraView

    (config,) = load_scenario(text="{cameras: [{}]}").cameras  # 5 m above the dojo, looking down
    view = CameraView.from_config(config)
    x, y, z = config.position_W
    assert view.sees_sphere(np.array([x, y, 1.0]), 0.075)
    assert not view.sees_sphere(np.array([x, y + 1.5, 4.0]), 0.075)  # 1 m below the camera, 1.5 m aside
    assert view.sees_sphere(np.array([x, y + 0.6, 4.0]), 0.075)  # ... within its field there
    assert not view.sees_sphere(np.array([x, y, z + 1.0]), 0.075)  # behind it
    assert not view.sees_sphere(np.array([x, y, z - 12.0]), 0.075)  # beyond its depth range
