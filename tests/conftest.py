"""Shared fixtures: scenarios that run fast and never touch the network."""

from __future__ import annotations

import pytest

from fruitninja.planning.ninja import NinjaModel
from fruitninja.scenario import Scenario, load_scenario


def oracle_scenario(text: str = "") -> Scenario:
    """Defaults with the oracle, no replay recording, plus the given inline YAML (a mapping's body)."""
    body = "record_replay: false, perception: {oracle: true}" + (f", {text}" if text else "")
    return load_scenario(text="{" + body + "}")


@pytest.fixture(scope="session")
def ninja() -> NinjaModel:
    """One planning model for the whole session (planners set its state before every use)."""
    return NinjaModel()
