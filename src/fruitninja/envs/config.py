"""The environment's own settings (what the scenario does not say): observations, actions, rewards, rendering.

Everything about the world (the fruit, the launches, the waves, perception, the cutting rule, the episode's
length) comes from the ``Scenario``; ``EnvConfig`` adds what only a learning environment needs. Units: seconds,
metres; rewards are unitless points per event or per metre.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import numpy as np

OBSERVATION_KINDS = ("state", "rgbd")
"""``state``: the arm and the tracked objects as numbers; ``rgbd``: the camera's colour and depth images."""

WEIGHT_SETTINGS = ("slice_reward", "bump_penalty", "bomb_penalty", "limit_penalty", "shaping_per_m")
"""The reward's weights, each in [0, 1000] (see ``EnvConfig``)."""


class EnvConfigError(ValueError):
    """An environment setting out of its accepted range; the message names the setting."""


@dataclass(frozen=True)
class EnvConfig:
    """How the environment observes, acts and rewards (see the README's "Gymnasium" section).

    ``observations`` names one or both of ``OBSERVATION_KINDS``; ``oracle`` overrides the scenario's
    ``perception.oracle`` when not None. Actions are joint velocity targets in [-1, 1] per joint, scaled to the
    iiwa 7's velocity limits, one per control step of ``control_period_s``. Rewards: ``slice_reward`` per fruit
    sliced, minus ``bump_penalty`` per bump, ``bomb_penalty`` per bomb hit and ``limit_penalty`` per control
    step in which the arm left its position, velocity or torque limits, minus ``shaping_per_m`` times the
    distance (m) from the blade's edge to the nearest fruit's predicted path over the next
    ``shaping_horizon_s`` (0: no shaping).
    """

    observations: tuple[str, ...] = ("state",)
    oracle: bool | None = None
    control_period_s: float = 0.02
    max_objects: int = 8
    slice_reward: float = 1.0
    bump_penalty: float = 0.2
    bomb_penalty: float = 1.0
    limit_penalty: float = 0.1
    shaping_per_m: float = 0.0
    shaping_horizon_s: float = 1.0
    bomb_ends_episode: bool = True
    render_size: tuple[int, int] = (480, 640)

    @property
    def wants_state(self) -> bool:
        """True when the observation holds the ``state`` keys."""
        return "state" in self.observations

    @property
    def wants_rgbd(self) -> bool:
        """True when the observation holds the camera's images."""
        return "rgbd" in self.observations


def parse_observations(observations: str | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """``"state"``, ``"rgbd"``, ``"state+rgbd"`` or a list of those names, as a tuple in canonical order."""
    names = observations.split("+") if isinstance(observations, str) else list(observations)
    names = [name.strip() for name in names]
    if not names or any(name not in OBSERVATION_KINDS for name in names):
        raise EnvConfigError(f"observations must be {', '.join(OBSERVATION_KINDS)} or both (state+rgbd), "
                             f"got {observations!r}")
    return tuple(kind for kind in OBSERVATION_KINDS if kind in names)


def validate_env_config(config: EnvConfig, time_step_s: float) -> None:
    """Raise ``EnvConfigError`` naming the first setting outside its range (``time_step_s``: the physics step)."""

    def check(ok: bool, name: str, accepted: str, value: object) -> None:
        if not ok:
            raise EnvConfigError(f"{name} must be {accepted}, got {value!r}")

    parse_observations(config.observations)
    check(config.oracle is None or _is_flag(config.oracle), "oracle",
          "true, false or None (the scenario's perception.oracle)", config.oracle)
    check(_is_flag(config.bomb_ends_episode), "bomb_ends_episode", "true or false", config.bomb_ends_episode)
    period = config.control_period_s
    steps = round(period / time_step_s) if _is_number(period) and math.isfinite(period) else 0
    check(steps >= 1 and abs(steps * time_step_s - period) <= 1e-9 and period <= 1.0, "control_period_s",
          f"a multiple of the physics step sim.time_step_s = {time_step_s:g} s, at most 1 s", period)
    check(_is_integer(config.max_objects) and 1 <= config.max_objects <= 64, "max_objects", "an integer in [1, 64]",
          config.max_objects)
    for name in WEIGHT_SETTINGS:
        value = getattr(config, name)
        check(_is_number(value) and math.isfinite(value) and 0.0 <= value <= 1000.0, name, "in [0, 1000]", value)
    horizon = config.shaping_horizon_s
    check(_is_number(horizon) and 0.0 < horizon <= 10.0, "shaping_horizon_s", "in (0, 10]", horizon)
    size = config.render_size
    check(isinstance(size, tuple) and len(size) == 2 and all(_is_integer(x) and 16 <= x <= 4096 for x in size),
          "render_size", "(height, width) in pixels, each in [16, 4096]", size)


def plain(config: EnvConfig) -> EnvConfig:
    """``config`` (validated) with NumPy scalars made Python's own: ints, floats and bools."""
    return dataclasses.replace(
        config, oracle=None if config.oracle is None else bool(config.oracle),
        control_period_s=float(config.control_period_s), max_objects=int(config.max_objects),
        bomb_ends_episode=bool(config.bomb_ends_episode),
        render_size=tuple(int(x) for x in config.render_size),
        **{name: float(getattr(config, name)) for name in (*WEIGHT_SETTINGS, "shaping_horizon_s")})


def _is_flag(value: object) -> bool:
    """True for a Python or NumPy bool."""
    return isinstance(value, (bool, np.bool_))


def _is_number(value: object) -> bool:
    """True for a real number that is not a bool (a bool where a number belongs is a mistake)."""
    return isinstance(value, numbers.Real) and not _is_flag(value)


def _is_integer(value: object) -> bool:
    """True for an integer that is not a bool."""
    return isinstance(value, numbers.Integral) and not _is_flag(value)
