"""An episode gives its diagram back (pydrake's Python systems would keep it alive) and reuses the
planning plant of its thread."""

from __future__ import annotations

import gc
import weakref

import pytest
from pydrake.systems.framework import Diagram, LeafSystem

import fruitninja.episode
from fruitninja.resources import CollectableLeafSystem, shared_ninja_model
from fruitninja.scenario import load_scenario

FREED = ("MultibodyPlant", "SceneGraph", "SwingPlannerSystem", "OraclePredictor", "PerceptionSystem",
         "ArmController", "GuardedAccelerationCommand", "DirectionKeepingTorqueLimit")
"""Systems an episode must free; the last three sit inside the arm's controller, a diagram in the diagram."""


def every_system(diagram):
    """The systems of ``diagram`` and of the diagrams inside it."""
    for system in diagram.GetSystems():
        yield system
        if isinstance(system, Diagram):
            yield from every_system(system)


@pytest.mark.parametrize(("text", "systems"), [
    ("{record_replay: false, perception: {oracle: true}, sim: {duration_s: 1.0}}", 7),  # oracle
    ("{record_replay: false, sim: {duration_s: 0.3}}", 7),  # camera and perception
])
def test_an_episode_frees_its_diagram_plant_and_systems(monkeypatch, text, systems):
    kept = []
    release = fruitninja.episode.release_diagram

    def watching(diagram):
        kept.append(weakref.ref(diagram))
        kept.extend(weakref.ref(system) for system in every_system(diagram)
                    if type(system).__name__ in FREED)
        release(diagram)

    monkeypatch.setattr(fruitninja.episode, "release_diagram", watching)
    result = fruitninja.episode.run(load_scenario(text=text))
    assert result.fruits and len(kept) == 1 + systems
    gc.collect()
    assert [ref() for ref in kept] == [None] * len(kept), "the diagram, its plant, scene graph and our systems go"


def test_every_python_system_of_the_project_is_collectable():
    import fruitninja.perception.source  # noqa: F401  (imports every system the episodes use)

    def subclasses(cls):
        for sub in cls.__subclasses__():
            yield sub
            yield from subclasses(sub)

    ours = [cls for cls in subclasses(LeafSystem) if cls.__module__.startswith("fruitninja.")]
    assert ours and all(issubclass(cls, CollectableLeafSystem) for cls in ours), ours


def test_the_planning_plant_is_built_once_per_thread():
    assert shared_ninja_model() is shared_ninja_model()
    assert shared_ninja_model(False) is not None
