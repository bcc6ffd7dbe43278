"""``FruitNinjaEnv``: the dojo as a Gymnasium environment, on the same physics, limits, perception and cutting rule.

One env holds one episode diagram (``fruitninja.episode.build_episode``) whose arm is driven by a
``JointReference`` instead of a planner; ``reset(seed=...)`` starts it over with the scenario's seed set to
``seed`` (the same fruit as ``fruitninja play --seed``), reusing the diagram when the new launches fly the same
objects, and ``step(action)`` simulates one control period at full speed. See the README's "Gymnasium" section.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pydrake.systems.framework import Context

from fruitninja.envs.command import JointReference
from fruitninja.envs.config import EnvConfig, EnvConfigError, parse_observations, plain, validate_env_config
from fruitninja.envs.observations import (
    arm_features,
    blade_features,
    depth_image,
    object_rows,
    observation_space,
    prediction_record,
)
from fruitninja.envs.replay_camera import add_replay_camera
from fruitninja.envs.rewards import edge_to_path_distance, step_reward
from fruitninja.episode import Episode, build_episode, limit_violations
from fruitninja.models import MAX_BLADE_REACH_M, SHOULDER_W
from fruitninja.perception.camera import add_rgbd_camera
from fruitninja.perception.oracle import OraclePredictor
from fruitninja.planning.registry import rest_q
from fruitninja.planning.types import CutEvent, FruitPrediction
from fruitninja.resources import release_diagram, shared_ninja_model
from fruitninja.scenario import Scenario, load_scenario, validate

OUT_OF_PLAY_Z_M = SHOULDER_W[2] - MAX_BLADE_REACH_M
"""An object falling with its lowest point below this height (m, W) is out of the blade's reach for good."""

MAX_SEED = 2**63 - 1
"""Seeds drawn for ``reset()`` without a seed are below this (the scenario's seed range)."""


class FruitNinjaEnv(gym.Env):
    """The iiwa 7 and its katana in the dojo; fruit (and bombs) fly as the scenario says.

    ``scenario``: a ``Scenario``, a YAML file or the name of a built-in scenario (default: the built-in
    defaults); ``overrides``: inline YAML texts layered on it, as ``--set`` does. Every other keyword is an
    ``EnvConfig`` setting (``observations``, ``oracle``, ``control_period_s``, ``max_objects``, the
    reward weights, ``bomb_ends_episode``, ``render_size``). ``render_mode="rgb_array"`` makes ``render()``
    return the replay camera's RGB image.

    Episodes end (``terminated``) when every object has been launched and each is sliced or has fallen out of
    reach, or at a bomb hit when ``bomb_ends_episode``; they are cut short (``truncated``) at the scenario's
    ``sim.duration_s``. ``info`` holds the step's events, the running score and the raw predictions (as plain
    records); at the episode's end also ``outcome``, the episode's ``episode.json`` record.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, scenario: Scenario | str | Path | None = None, overrides: Sequence[str] = (),
                 render_mode: str | None = None, **settings):
        unknown = sorted(set(settings) - {f.name for f in dataclasses.fields(EnvConfig)})
        if unknown:
            raise EnvConfigError(f"{unknown[0]} is not an environment setting (known: "
                                 f"{', '.join(f.name for f in dataclasses.fields(EnvConfig))})")
        if "observations" in settings:
            settings["observations"] = parse_observations(settings["observations"])
        if isinstance(settings.get("render_size"), (list, np.ndarray)):
            settings["render_size"] = tuple(settings["render_size"])
        config = EnvConfig(**settings)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise EnvConfigError(f"render_mode must be one of {', '.join(self.metadata['render_modes'])} or None, "
                                 f"got {render_mode!r}")
        base = _load(scenario, overrides)
        perception = base.perception if config.oracle is None else dataclasses.replace(base.perception,
                                                                                       oracle=config.oracle)
        base = dataclasses.replace(base, record_replay=False, perception=perception)
        validate(base)
        validate_env_config(config, base.sim.time_step_s)
        config = plain(config)

        self.config = config
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / config.control_period_s)}
        self._scenario = base
        self._ninja = shared_ninja_model(base.sim.official_arm_model)
        self._reference = JointReference(self._ninja, base.sim.time_step_s, start_q=rest_q(base.planner))
        self._steps_per_control = round(config.control_period_s / base.sim.time_step_s)
        self.action_space = spaces.Box(-1.0, 1.0, (self._ninja.num_joints,), np.float32)
        self.observation_space = observation_space(config, base)
        self._episode: Episode | None = None
        self._observation_camera = None
        self._replay_camera = None

    # ----------------------------------------------------------------------------------------------
    @property
    def scenario(self) -> Scenario:
        """The scenario of the current episode (its ``seed`` the episode's)."""
        return self._episode.scenario if self._episode is not None else self._scenario

    @property
    def episode(self) -> Episode | None:
        """The episode being simulated (None before the first ``reset``): ``episode.result()`` and more."""
        return self._episode

    @property
    def control_period_s(self) -> float:
        """Sim time (s) one ``step`` simulates."""
        return self.config.control_period_s

    @property
    def joint_velocity_limits(self) -> np.ndarray:
        """The iiwa 7's joint speed limits (rad/s) that ``velocity`` actions are scaled to."""
        return self._ninja.v_max.copy()

    # ----------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode: with ``seed``, the scenario's seed is ``seed``; without, one drawn from the env's
        generator (seeded by the last ``seed`` given). Returns the first observation and ``info``."""
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, MAX_SEED))
        if self._episode is None or not self._episode.reset(episode_seed):
            self._release_episode()
            scenario = dataclasses.replace(self._scenario, seed=episode_seed)
            validate(scenario)
            self._episode = build_episode(scenario, self._add_env_systems)
        self._episode.advance_to(0.0)
        root = self._root()
        self._steps = 0
        self._events_seen = len(self._episode.monitor.events(root))
        self._log_seen = (self._episode.state_log.FindLog(root).num_samples(),
                          self._episode.torque_log.FindLog(root).num_samples())
        self._totals = {"sliced": 0, "bumped": 0, "bomb_hits": 0, "limit_steps": 0}
        self._resolved: set[int] = set()
        observation, offered, _, _ = self._observe()
        return observation, self._info([], False, offered)

    def step(self, action):
        """Simulate one control period with ``action`` (one number per joint, clipped to [-1, 1]); returns
        (observation, reward, terminated, truncated, info)."""
        if self._episode is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=float)
        if action.shape != self.action_space.shape or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be {self.action_space.shape[0]} finite numbers (each clipped to [-1, 1]), "
                             f"got {action!r}")
        root = self._root()
        self._reference.apply(root, action, self.config.control_period_s)
        self._steps += 1
        t_end = self._steps * self._steps_per_control * self._scenario.sim.time_step_s
        self._episode.advance_to(t_end)

        events = list(self._episode.monitor.events(root)[self._events_seen:])
        self._events_seen += len(events)
        limits_left = self._limits_left_since_last_step(root)
        observation, offered, shown, edge_ends_W = self._observe()
        distance = (edge_to_path_distance(edge_ends_W, shown, t_end, self.config.shaping_horizon_s)
                    if self.config.shaping_per_m > 0.0 else None)
        reward = step_reward(self.config, events, limits_left, distance)
        bomb_hit = any(event.outcome == "bomb" for event in events)
        terminated = (bomb_hit and self.config.bomb_ends_episode) or self._all_objects_resolved(root, t_end)
        truncated = not terminated and t_end >= self._scenario.sim.duration_s - 1e-9
        info = self._info(events, limits_left, offered)
        if terminated or truncated:
            info["outcome"] = _outcome_record(self._episode)
        return observation, float(reward), bool(terminated), bool(truncated), info

    def render(self):
        """The replay camera's view now, an (H, W, 3) uint8 RGB image (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            gym.logger.warn("render() needs render_mode='rgb_array' when the environment is made")
            return None
        if self._episode is None:
            raise RuntimeError("call reset() before render()")
        camera = self._replay_camera
        color = camera.color_image_output_port().Eval(camera.GetMyContextFromRoot(self._root()))
        return np.array(color.data[:, :, :3], dtype=np.uint8)

    def close(self):
        """Let the episode's diagram go."""
        self._release_episode()
        super().close()

    def _release_episode(self) -> None:
        """Drop the episode, and free its diagram (pydrake would otherwise keep it alive)."""
        if self._episode is not None:
            release_diagram(self._episode.diagram)
        self._episode = None
        self._observation_camera = self._replay_camera = None

    # ----------------------------------------------------------------------------------------------
    def _add_env_systems(self, builder, ninja, dojo, predictions, launches):
        """The episode's ``ArmCommand``: the joint reference, plus the cameras the env observes and renders with."""
        desired_state, desired_acceleration = self._reference.add_to(builder)
        self._observation_camera = (add_rgbd_camera(builder, dojo.scene_graph, self._scenario.cameras[0],
                                                    name="observation_camera") if self.config.wants_rgbd else None)
        self._replay_camera = (add_replay_camera(builder, dojo, *self.config.render_size)
                               if self.render_mode == "rgb_array" else None)
        return desired_state, desired_acceleration, None

    def _root(self) -> Context:
        return self._episode.simulator.get_mutable_context()

    def _predictions(self, root: Context) -> tuple[list[FruitPrediction], list[FruitPrediction]]:
        """All predictions the source offers now (what ``play``'s planner reads), and those worth showing: under
        the oracle, not the objects already sliced; never those falling out of reach."""
        port = self._episode.predictions
        source = port.get_system()
        offered = list(port.Eval(source.GetMyContextFromRoot(root)))
        t = root.get_time()
        shown = offered
        if isinstance(source, OraclePredictor):
            sliced = self._episode.monitor.sliced(root)
            shown = [p for p in shown if p.fruit_id not in sliced]
        shown = [p for p in shown
                 if not (p.position_at(t)[2] + p.radius_m < OUT_OF_PLAY_Z_M and p.velocity_at(t)[2] < 0.0)]
        return offered, shown

    def _observe(self) -> tuple[dict, list[FruitPrediction], list[FruitPrediction], np.ndarray]:
        """The observation now, the predictions offered and those shown (see ``_predictions``), and the
        cutting edge's ends in W (2×3, m)."""
        root = self._root()
        dojo = self._episode.dojo
        plant_context = dojo.plant.GetMyContextFromRoot(root)
        q = dojo.plant.GetPositions(plant_context, dojo.arm)
        v = dojo.plant.GetVelocities(plant_context, dojo.arm)
        blade, edge_ends_W = blade_features(dojo.plant.EvalBodyPoseInWorld(plant_context, dojo.katana_body))
        offered, shown = self._predictions(root)
        observation: dict[str, np.ndarray] = {}
        if self.config.wants_state:
            t = root.get_time()
            rows, mask, _ = object_rows(shown, t, blade[:3].astype(float), self.config.max_objects)
            observation.update({
                "arm": arm_features(q, v), "arm_command": arm_features(*self._reference.state(root)),
                "blade": blade, "objects": rows, "objects_mask": mask,
                "time_s": np.array([t], dtype=np.float32)})
        if self.config.wants_rgbd:
            camera = self._observation_camera
            camera_context = camera.GetMyContextFromRoot(root)
            color = camera.color_image_output_port().Eval(camera_context)
            depth = camera.depth_image_32F_output_port().Eval(camera_context)
            observation["color"] = np.array(color.data[:, :, :3], dtype=np.uint8)
            observation["depth"] = depth_image(depth.data[:, :, 0], float(self._scenario.cameras[0].depth_range_m[1]))
        return observation, offered, shown, edge_ends_W

    def _limits_left_since_last_step(self, root: Context) -> bool:
        """Whether any physics step since the last control step left a position, velocity or torque limit."""
        state_log = self._episode.state_log.FindLog(root)
        torque_log = self._episode.torque_log.FindLog(root)
        seen_states, seen_torques = self._log_seen
        states = state_log.data()[:, seen_states:].T
        torques = torque_log.data()[:, seen_torques:].T
        self._log_seen = (state_log.num_samples(), torque_log.num_samples())
        return any(limit_violations(self._episode.ninja, states, torques).values())

    def _all_objects_resolved(self, root: Context, t: float) -> bool:
        """Every object launched, and each sliced or falling below the blade's reach (for good: nothing down
        there touches it again)."""
        episode = self._episode
        if any(launch.launch_time_s > t for launch in episode.launches):
            return False
        self._resolved |= episode.monitor.sliced(root)
        plant = episode.dojo.plant
        plant_context = plant.GetMyContextFromRoot(root)
        for fruit in episode.dojo.fruits:
            if fruit.fruit_id in self._resolved:
                continue
            p_W = plant.EvalBodyPoseInWorld(plant_context, fruit.body).translation()
            v_W = plant.EvalBodySpatialVelocityInWorld(plant_context, fruit.body).translational()
            if not (p_W[2] + fruit.radius_m < OUT_OF_PLAY_Z_M and v_W[2] < 0.0):
                return False
            self._resolved.add(fruit.fruit_id)
        return True

    def _info(self, events: list[CutEvent], limits_left: bool, offered: list[FruitPrediction]) -> dict:
        """The step's ``info``: its events and their counts, the running score, the offered predictions."""
        counts = {"sliced": sum(e.outcome == "sliced" for e in events),
                  "bumped": sum(e.outcome == "bumped" for e in events),
                  "bomb_hits": sum(e.outcome == "bomb" for e in events)}
        for key, value in counts.items():
            self._totals[key] += value
        self._totals["limit_steps"] += int(limits_left)
        return {"time_s": float(self._root().get_time()), **counts, "limits_left": bool(limits_left),
                "events": [event.summary() for event in events], "score": dict(self._totals),
                "predictions": [prediction_record(p) for p in offered]}


def _load(scenario: Scenario | str | Path | None, overrides: Sequence[str]) -> Scenario:
    """The scenario the env is built from: a ``Scenario``, a file or built-in name, or the defaults; then each
    inline YAML override."""
    if isinstance(overrides, str):
        overrides = (overrides,)
    if isinstance(scenario, Scenario):
        base = copy.deepcopy(scenario)
        validate(base)
    else:
        base = load_scenario(filename=scenario) if scenario is not None else load_scenario()
    for text in overrides:
        base = load_scenario(text=text, defaults=base)
    return base


def _outcome_record(episode: Episode) -> dict:
    """The episode's ``episode.json`` record so far, without the fields it names as wall-clock (not reproducible:
    a seed gives the same record on any machine)."""
    record = episode.result().to_json()
    for name in record.get("fruitninja", {}).get("wall_clock_fields", []):
        if "[]." in name:
            listed, key = name.split("[].", 1)
            for item in record.get(listed, []):
                item.pop(key, None)
        else:
            record.pop(name, None)
    return record
