"""The house: data flows one way (no module imports one above it), every setting is read by the code, and
the planners honour the velocity limit fraction they are given."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest

from fruitninja.cutting import cut_requirements
from fruitninja.launcher import sample_launches
from fruitninja.planning.registry import make_planner
from fruitninja.planning.system import evaluate_swing
from fruitninja.planning.types import PlanRequest
from fruitninja.scenario import Scenario
from fruitninja.validation import leaf_fields
from tests.conftest import oracle_scenario

PACKAGE = Path(__file__).resolve().parent.parent / "src" / "fruitninja"

LAYERS = [
    # Values and models that everything may use.
    {"validation", "files", "catalogue", "models", "models.make_hemisphere", "planning.types", "perception",
     # the ninja plant is the arm-and-katana model the planners and the controller share
     "planning.ninja", "resources"},
    {"perception.config"},
    {"scenario"},
    {"launcher"},
    {"pieces"},
    {"world"},
    {"perception.camera", "perception.blobs", "perception.detection", "perception.paper_detector",
     "perception.sphere_detector", "perception.detectors", "perception.tracker", "perception.oracle",
     "perception.system", "perception.source", "perception.render"},
    {"planning.motion", "planning.spline_qp", "planning.clearance", "planning.commit", "planning.intercept",
     "planning.kto", "planning.sequence", "planning.wave", "planning.paper", "planning.registry", "planning.system"},
    {"cutting"},
    {"episode", "replay"},
    # The Gymnasium environments: episodes driven by a policy's actions.
    {"envs.config", "envs.command", "envs.observations", "envs.rewards", "envs.replay_camera", "envs.policies",
     "envs.fruit_ninja", "envs.vector", "envs"},
    {"bench.executor", "bench.report", "bench.plots", "bench.perception", "bench.solvers", "bench", "bench.document",
     "bench.html", "bench.maps", "bench.env", "bench.memory", "bench.stats", "bench.study", "bench.sweep",
     "bench.sweep_report", "bench.arcade", "bench.arcade_report"},
    {"cli"},
]
"""The modules in the order data flows (launcher → world → camera → perception → planner → arm → cutting →
results), each layer over the ones before it. A module may import its own layer and those below."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts) or "fruitninja"


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = [node.module] if isinstance(node, ast.ImportFrom) and node.module else (
            [alias.name for alias in node.names] if isinstance(node, ast.Import) else [])
        found |= {name.removeprefix("fruitninja.") for name in names if name.startswith("fruitninja.")}
    return found


def test_no_module_imports_a_module_above_it():
    rank = {module: i for i, layer in enumerate(LAYERS) for module in layer}
    sources = sorted(p for p in PACKAGE.rglob("*.py"))
    unplaced = [_module_name(p) for p in sources if _module_name(p) not in rank | {"fruitninja": 0}]
    assert not unplaced, f"place these modules in LAYERS: {unplaced}"
    upward = []
    for path in sources:
        module = _module_name(path)
        for imported in _imports(path):
            target = imported if imported in rank else imported.rsplit(".", 1)[0]
            if target in rank and module in rank and rank[target] > rank[module]:
                upward.append(f"{module} imports {imported}")
    assert not upward, upward


def test_every_setting_is_read_by_the_code():
    """A field that nothing reads would be a setting that is not honoured."""
    sources = "\n".join(p.read_text(encoding="utf-8") for p in PACKAGE.rglob("*.py")
                        if p.name not in ("scenario.py", "config.py", "validation.py"))
    unread = [name for name, _, _ in leaf_fields(Scenario)
              if not re.search(r"\." + re.escape(name.rsplit(".", 1)[-1]) + r"\b", sources)]
    assert not unread, unread


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_planners_honour_the_velocity_limit_fraction(ninja, solver):
    scenario = oracle_scenario("planner: {velocity_limit_fraction: 0.6}")
    plan_swing = make_planner(solver, ninja, scenario.planner, cut_requirements(scenario))
    p0 = ninja.katana_pose(ninja.home_q).translation()
    fastest = []
    for seed in range(4):
        (launch,) = sample_launches(scenario.launch, 1, p0, np.random.default_rng(seed))
        plan = plan_swing(PlanRequest(prediction=launch.prediction(scenario.fruit.radius_m), start_q=ninja.home_q,
                                      earliest_start_s=0.1, plan_time_s=0.0, latest_cut_s=3.7))
        if not plan.success:
            continue
        times = np.linspace(plan.start_time_s, plan.end_time_s, 300)
        v = np.array([evaluate_swing(plan, ninja.home_q, t)[1] for t in times])
        fastest.append(np.max(np.abs(v) / ninja.v_max))
    assert fastest, "some swings are found within the tighter limit"
    assert max(fastest) <= 0.6 * 1.01, fastest
