"""Planner names and how to make them: adding a planner is one file and one line here."""

from __future__ import annotations

from collections.abc import Callable

from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.types import CutRequirement, PlanRequest, SwingPlan
from fruitninja.scenario import SOLVER_NAMES, PlannerConfig

Planner = Callable[[PlanRequest], SwingPlan]


def make_planner(name: str, ninja: NinjaModel, config: PlannerConfig, requirement: CutRequirement) -> Planner:
    """The ``plan(request) -> SwingPlan`` function of the planner called ``name`` (see SOLVER_NAMES)."""
    if name == "ik":
        from fruitninja.planning.intercept import HermiteInterceptPlanner

        return HermiteInterceptPlanner(ninja, config, requirement).plan
    if name == "kto":
        from fruitninja.planning.kto import KtoInterceptPlanner

        return KtoInterceptPlanner(ninja, config, requirement).plan
    if name in ("paper-ik", "paper-kto"):
        from fruitninja.planning.paper import PaperPlanner

        return PaperPlanner(ninja, solver=name.removeprefix("paper-")).plan
    raise ValueError(f"planner.solver must be one of {', '.join(SOLVER_NAMES)}, got {name!r}")
