"""The replay shows the pieces a cut makes: geometry registered in the running simulation reaches the
Meshcat recording, the cut faces in the flesh colour, and what a cut removed is hidden from then on."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from fruitninja.cutting import CutMonitor, add_cut_log
from fruitninja.episode import REPLAY_PERIOD_S, ReplayCutDisplay
from fruitninja.world import add_arm_controller, build_dojo, set_fruit_state
from tests.chromium import needs_chromium, run_chromium
from tests.conftest import oracle_scenario


class RecordingDisplay(ReplayCutDisplay):
    """The episode's replay display, remembering the paths it hid and showed."""

    def __init__(self, meshcat, scene_graph):
        super().__init__(meshcat, scene_graph)
        self.paths: list[str] = []

    def swap(self, root_context, hidden, shown, time_s):
        self.paths += [self.path(root_context, g) for g in (*hidden, *shown)]
        super().swap(root_context, hidden, shown, time_s)


def _cut_a_watermelon(ninja, duration_s: float):
    """A still arm, a watermelon thrown edge first at the blade, recorded for the replay."""
    scenario = oracle_scenario("fruit: {kind: watermelon}")
    builder = DiagramBuilder()
    dojo = build_dojo(builder, scenario)
    controller, _ = add_arm_controller(builder, dojo, ninja, scenario.controller)
    hold = builder.AddSystem(ConstantVectorSource(np.concatenate([ninja.home_q, np.zeros(7)])))
    still = builder.AddSystem(ConstantVectorSource(np.zeros(7)))
    builder.Connect(hold.get_output_port(), controller.get_input_port_desired_state())
    builder.Connect(still.get_output_port(), controller.get_input_port_desired_acceleration())
    log = add_cut_log(builder)
    meshcat = Meshcat()
    visualizer = MeshcatVisualizer.AddToBuilder(builder, dojo.scene_graph, meshcat, MeshcatVisualizerParams(
        publish_period=REPLAY_PERIOD_S, role=Role.kIllustration))
    simulator = Simulator(builder.Build())
    context = dojo.plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    dojo.plant.SetPositions(context, dojo.arm, ninja.home_q)
    display = RecordingDisplay(meshcat, dojo.scene_graph)
    monitor = CutMonitor(dojo=dojo, ninja=ninja, config=scenario.cutting, time_step_s=0.001, log=log,
                         display=display)
    monitor.install(simulator)
    X_WK = ninja.katana_pose(ninja.home_q)
    edge_W = X_WK.rotation().matrix()[:, 0]
    edge_point_W = X_WK.multiply([ninja.blade.edge_x, -0.25, 0.0])
    radius = dojo.fruits[0].radius_m
    set_fruit_state(dojo.plant, context, dojo.fruits[0], edge_point_W + edge_W * (radius + 0.01), -6.0 * edge_W)
    visualizer.StartRecording(False)
    simulator.Initialize()
    monitor.advance(simulator, duration_s)
    visualizer.StopRecording()
    visualizer.PublishRecording()
    return meshcat, monitor, simulator, display, edge_point_W


def test_the_pieces_reach_the_recording_under_the_visualizer_s_paths(ninja):
    meshcat, monitor, simulator, display, _ = _cut_a_watermelon(ninja, 0.05)
    assert [e.outcome for e in monitor.events(simulator.get_context())] == ["sliced"]
    # What the cut hid (the whole fruit) and showed (two pieces, skin and flesh each) are the paths the
    # visualizer drew them at, so the recording's visibility keys reach them.
    assert len(display.paths) == 1 + 4
    for path in display.paths:
        assert meshcat.HasPath(path), path
    html = meshcat.StaticHtml()
    assert "<html" in html[:2000].lower()


@needs_chromium
def test_the_replay_draws_the_pieces_with_their_flesh_in_chromium(ninja, tmp_path):
    matplotlib_image = pytest.importorskip("matplotlib.image")
    meshcat, monitor, simulator, _, edge_point_W = _cut_a_watermelon(ninja, 0.06)
    assert monitor.sliced(simulator.get_context()) == {0}
    meshcat.SetCameraPose(edge_point_W + np.array([0.9, -0.9, 0.5]), edge_point_W)
    page = tmp_path / "cut.html"
    page.write_text(meshcat.StaticHtml())
    screenshot = tmp_path / "cut.png"
    run_chromium(["--window-size=800,600", "--virtual-time-budget=8000", f"--screenshot={screenshot}", page.as_uri()],
                 tmp_path)
    rgb = matplotlib_image.imread(screenshot)[..., :3]
    red, green, blue = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    flesh = (red > 0.55) & (green < 0.35) & (blue < 0.4)
    skin = (green > 0.2) & (green > 2.0 * red) & (green > 2.0 * blue)
    assert np.count_nonzero(flesh) > 300, "the cut faces are drawn in the watermelon's flesh colour"
    assert np.count_nonzero(skin) > 300, "and the pieces' skin"
