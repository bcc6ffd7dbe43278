"""Planner names and how to make them: adding a planner is one file and one line here."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fruitninja.models import HOME_Q, REST_POSES
from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.types import CutRequirements, PlanRequest, SwingPlan
from fruitninja.scenario import SOLVER_NAMES, PlannerConfig

Planner = Callable[[PlanRequest], SwingPlan]


def make_planner(name: str, ninja: NinjaModel, config: PlannerConfig, requirements: CutRequirements) -> Planner:
    """The ``plan(request) -> SwingPlan`` function of the planner called ``name`` (see SOLVER_NAMES).

    ``requirements`` say what a cut of each fruit kind needs (the paper's planners ignore them). Our planners
    (``ik``, ``kto``) are ``WavePlanner``s: they plan for every object in ``request.predictions`` from the
    arm's state as it is; the paper's plan one fruit from rest.
    """
    if name == "ik":
        from fruitninja.planning.wave import ChainPlanner

        return ChainPlanner(ninja, config, requirements)
    if name == "kto":
        from fruitninja.planning.kto import KtoPlanner

        return KtoPlanner(ninja, config, requirements)
    if name in ("paper-ik", "paper-kto"):
        from fruitninja.planning.paper import PaperPlanner

        return PaperPlanner(ninja, solver=name.removeprefix("paper-")).plan
    raise ValueError(f"planner.solver must be one of {', '.join(SOLVER_NAMES)}, got {name!r}")


def rest_q(config: PlannerConfig) -> np.ndarray:
    """Where the arm rests for the planner ``config`` names, and where an episode starts it (rad): the paper's
    planners at its home, ours at ``config.rest_pose``."""
    if config.solver.startswith("paper-"):
        return np.array(HOME_Q)
    return np.array(REST_POSES[config.rest_pose])
