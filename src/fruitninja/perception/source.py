"""Where the planner's fruit predictions come from: the oracle, or the camera rig and perception."""

from __future__ import annotations

from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import DiagramBuilder, OutputPort

from fruitninja.catalogue import BOMB_KIND, CATALOGUE, FRUIT_COLORS
from fruitninja.launcher import Launch
from fruitninja.perception.camera import ObjectFrame, add_rig_camera
from fruitninja.perception.detection import KindModel, hue_deg
from fruitninja.perception.oracle import OraclePredictor
from fruitninja.perception.system import PerceptionSystem
from fruitninja.scenario import Scenario
from fruitninja.world import Dojo

OBJECT_BOUND_RADII = 2.0
"""Every free body's geometry (an object, a piece of one, a bomb's fuse) lies within this many radii of the
largest object of its frame's origin (the camera renders only where such a sphere can appear)."""


def scenario_kinds(scenario: Scenario) -> list[KindModel]:
    """The object kinds the scenario's images may show: its fruit kinds (``fruit.mix``, else ``fruit.kind``)
    with the scenario's size and colour overrides, and the bomb when ``launch.bomb_share`` > 0 or waves may
    launch bombs."""
    names = list(dict.fromkeys(scenario.fruit.mix or [scenario.fruit.kind]))
    kinds = []
    for name in names:
        spec = scenario.object_spec(0, name)
        colours = scenario.fruit.colors or CATALOGUE[name].colors
        kinds.append(KindModel(name=name, radius_m=spec.radius_m,
                               hues_deg=tuple(hue_deg(FRUIT_COLORS[c]) for c in colours)))
    if scenario.launch.bomb_share > 0.0:
        kinds.append(KindModel(name=BOMB_KIND, radius_m=scenario.bomb_spec(0).radius_m, is_bomb=True))
    return kinds


def object_frames(dojo: Dojo) -> list[ObjectFrame]:
    """Every free body of the dojo (launched objects and their pieces), bounded for the cameras."""
    plant = dojo.plant
    bound = OBJECT_BOUND_RADII * dojo.max_radius_m
    frames = []
    for index in range(plant.num_bodies()):
        body = plant.get_body(BodyIndex(index))
        if body.is_floating_base_body():
            frames.append(ObjectFrame(plant.GetBodyFrameIdOrThrow(body.index()), bound))
    return frames


def add_prediction_source(builder: DiagramBuilder, dojo: Dojo, scenario: Scenario, launches: list[Launch],
                          cut_events: OutputPort | None = None) -> OutputPort:
    """Add the systems that predict the objects' flights; return their ``predictions`` output port
    (an abstract list of ``FruitPrediction``).

    With ``perception.oracle`` the planner is handed the true flights. Otherwise the rig's cameras
    (``scenario.cameras``) render the dojo and a ``PerceptionSystem`` tracks what they see, told of every cut
    through ``cut_events`` (the ``CutLog``'s port) when given: the planner then knows only that. ``launches``
    are used by the oracle only.
    """
    if scenario.perception.oracle:
        oracle = builder.AddNamedSystem("oracle", OraclePredictor(launches))
        return oracle.get_output_port()
    objects = object_frames(dojo)
    colors = [fruit.spec.rgba for fruit in dojo.fruits if not fruit.spec.is_bomb]
    perception = builder.AddNamedSystem("perception", PerceptionSystem(
        scenario.cameras, scenario.perception, scenario_kinds(scenario), colors))
    for index, config in enumerate(scenario.cameras):
        camera = add_rig_camera(builder, dojo.scene_graph, config, index, objects, scenario.seed,
                                dojo.plant.time_step())
        builder.Connect(camera.GetOutputPort("frame"), perception.GetInputPort(f"frame_{index}"))
    if cut_events is not None:
        builder.Connect(cut_events, perception.GetInputPort("cut_events"))
    return perception.GetOutputPort("predictions")
