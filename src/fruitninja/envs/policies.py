"""Baseline policies in the environment's API: ``policy.reset()`` at each episode's start, then
``action = policy(observation, info)`` every step.

* ``zero``: holds the arm still (every joint's velocity target 0);
* ``random``: a uniformly random action every step, from its own seeded generator;
* ``planner``: ``fruitninja play``'s planner (the scenario's ``planner.solver``, default ``kto``, in its
  ``SwingPlannerSystem``, built by ``fruitninja.episode.make_swing_planner``) reading the predictions the env
  offers (``info["predictions"]``, what play's planner reads) and turning its desired joint state into actions.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from fruitninja.envs.config import EnvConfig
from fruitninja.envs.observations import cut_event_from_summary, prediction_from_record
from fruitninja.episode import make_swing_planner
from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.registry import rest_q
from fruitninja.resources import release_diagram, shared_ninja_model
from fruitninja.scenario import Scenario

POLICY_NAMES = ("planner", "random", "zero")

PLANNER_INPUTS = ("predictions", "arm_state", "cut_events")
"""The planner system's inputs: the env's predictions and every contact of the episode so far (from
``info["events"]``) are fed, as ``play`` wires them; ``arm_state`` is left unconnected (the planner then plans
from its own reference, see ``PlannerPolicy``)."""

FED_INPUTS = ("predictions", "cut_events")


class Policy(Protocol):
    """What the baselines offer: start an episode, then map an observation and its ``info`` to an action."""

    def reset(self, scenario: Scenario | None = None) -> None:
        """Forget the last episode; ``scenario`` is the new episode's (``env.unwrapped.scenario``)."""

    def __call__(self, observation: dict, info: dict) -> np.ndarray:
        """The action in [-1, 1] per joint."""


class ZeroPolicy:
    """Every joint's velocity target 0: the arm stays where it is."""

    def __init__(self, num_joints: int = 7):
        self._num_joints = num_joints

    def reset(self, scenario: Scenario | None = None) -> None:
        """Nothing to forget."""

    def __call__(self, observation: dict, info: dict) -> np.ndarray:
        """Zeros."""
        return np.zeros(self._num_joints, dtype=np.float32)


class RandomPolicy:
    """Uniform actions in [-1, 1] per joint, drawn from a generator seeded with ``seed``."""

    def __init__(self, seed: int = 0, num_joints: int = 7):
        self._rng = np.random.default_rng(seed)
        self._num_joints = num_joints

    def reset(self, scenario: Scenario | None = None) -> None:
        """The generator carries on (episodes differ)."""

    def __call__(self, observation: dict, info: dict) -> np.ndarray:
        """A fresh uniform draw."""
        return self._rng.uniform(-1.0, 1.0, self._num_joints).astype(np.float32)


class PlannerPolicy:
    """``play``'s planner driving the arm through the env's actions (needs ``state`` observations).

    Each call hands the planner system the env's predictions and the episode's contacts so far (wired as
    ``play`` wires them) but not the measured arm state: the arm tracks the policy's 20 ms velocity targets,
    not the plan's own reference, and the planner would take that sampling for a knock and replan (with the
    measured state fed, 65 of 100 oracle fruit were sliced; without, all). It advances it to the end of the
    control step,
    and picks the velocity target that brings the arm's reference to the planned joint state then:
    v_end = (q_plan − q_ref)/T + (v_plan − v_ref)/2, which puts both the reference's position and velocity on
    the plan within two steps (the reference moves at constant acceleration within a step). The paper's
    planners are not handed the launch targets here (they are under ``play --oracle``).
    """

    def __init__(self, scenario: Scenario, config: EnvConfig, ninja: NinjaModel | None = None):
        self._config = config
        self._ninja = ninja or shared_ninja_model(scenario.sim.official_arm_model)
        self._v_max = self._ninja.v_max
        self._scenario = scenario
        self._diagram = None
        self._build()
        self.reset()

    def reset(self, scenario: Scenario | None = None) -> None:
        """Start the planner over for a new episode: its Context back to the defaults (no swings, no plans).

        The planner system is built once per scenario (a seed of its own changes nothing it plans with):
        pydrake cannot free a Python system, so one per episode would add up over a long run.
        """
        if scenario is not None and (self._diagram is None or _planning_part(scenario) != _planning_part(
                self._scenario)):
            self._scenario = scenario
            self._build()
        context = self._context
        context.SetTime(0.0)
        self._diagram.SetDefaultContext(context)
        self._cut_events: tuple = ()
        self._feed([], np.concatenate([rest_q(self._scenario.planner), np.zeros(self._ninja.num_joints)]))
        self._simulator.Initialize()
        # Leave the system's output cache on the default schedule (it keys on the schedule's identity).
        self._desired_state.Eval(context)

    def _build(self) -> None:
        """The scenario's planner system (as ``play`` builds it) with its inputs exported, and its simulator."""
        if self._diagram is not None:
            release_diagram(self._diagram)
        builder = DiagramBuilder()
        system = builder.AddNamedSystem("planner", make_swing_planner(self._scenario, self._ninja, []))
        for index in range(system.num_input_ports()):
            port = system.get_input_port(index)
            if port.get_name() not in PLANNER_INPUTS:
                raise ValueError(f"the planner system's input {port.get_name()!r} is not one the planner policy "
                                 f"feeds ({', '.join(PLANNER_INPUTS)})")
            builder.ExportInput(port, port.get_name())
        builder.ExportOutput(system.GetOutputPort("desired_state"), "desired_state")
        self._diagram = builder.Build()
        self._system = system
        self._simulator = Simulator(self._diagram)
        self._context = self._simulator.get_mutable_context()
        self._inputs = {name: self._diagram.GetInputPort(name) for name in PLANNER_INPUTS
                        if self._diagram.HasInputPort(name)}
        self._desired_state = self._diagram.GetOutputPort("desired_state")

    def __call__(self, observation: dict, info: dict) -> np.ndarray:
        """The action that follows the planner's desired joint state at the end of this control step."""
        if "arm_command" not in observation:
            raise ValueError("the planner policy needs the env's state observations (observations='state')")
        period = self._config.control_period_s
        self._cut_events += tuple(cut_event_from_summary(e) for e in info.get("events", ()))
        self._feed([prediction_from_record(r) for r in info["predictions"]], np.asarray(observation["arm"], float))
        self._simulator.AdvanceTo(float(info["time_s"]) + period)
        desired = self._desired_state.Eval(self._context)
        n = self._ninja.num_joints
        q_plan, v_plan = desired[:n], desired[n:]
        command = np.asarray(observation["arm_command"], dtype=float)
        q_ref, v_ref = command[:n], command[n:]
        action = ((q_plan - q_ref) / period + 0.5 * (v_plan - v_ref)) / self._v_max
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def _feed(self, predictions: list, arm_state: np.ndarray) -> None:
        """Fix the planner's inputs: the predictions, the arm's measured state, every contact so far."""
        values = {"predictions": predictions, "arm_state": arm_state, "cut_events": self._cut_events}
        for name, port in self._inputs.items():
            if name in FED_INPUTS:
                port.FixValue(self._context, values[name])

    def schedule(self):
        """The planner system's state now (its swings and every plan it made this episode)."""
        return self._system.schedule(self._system.GetMyContextFromRoot(self._context))


def _planning_part(scenario: Scenario) -> Scenario:
    """What the planner system is built from: the scenario but its seed."""
    return dataclasses.replace(scenario, seed=0)


def make_policy(name: str, env, seed: int = 0) -> Policy:
    """The baseline called ``name`` (see POLICY_NAMES) for ``env`` (a ``FruitNinjaEnv``, wrapped or not)."""
    unwrapped = env.unwrapped
    if name == "zero":
        return ZeroPolicy(unwrapped.action_space.shape[0])
    if name == "random":
        return RandomPolicy(seed, unwrapped.action_space.shape[0])
    if name == "planner":
        return PlannerPolicy(unwrapped.scenario, unwrapped.config)
    raise ValueError(f"policy must be one of {', '.join(POLICY_NAMES)}, got {name!r}")
