"""Where the planner's fruit predictions come from: the oracle, or the camera and perception."""

from __future__ import annotations

from pydrake.systems.framework import DiagramBuilder, OutputPort

from fruitninja.launcher import Launch
from fruitninja.perception.oracle import OraclePredictor
from fruitninja.scenario import Scenario
from fruitninja.world import Dojo


def add_prediction_source(builder: DiagramBuilder, dojo: Dojo, scenario: Scenario,
                          launches: list[Launch]) -> OutputPort:
    """Add the systems that predict the fruit's flights; return their ``predictions`` output port
    (an abstract list of ``FruitPrediction``)."""
    if scenario.perception.oracle:
        oracle = builder.AddNamedSystem("oracle", OraclePredictor(launches, scenario.fruit.radius_m))
        return oracle.get_output_port()
    raise NotImplementedError("perception from the camera is not available yet; use --oracle")
