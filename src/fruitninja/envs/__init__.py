"""Gymnasium environments of the dojo (``pip install 'fruitninja[gym]'``).

Importing this package registers:

* ``fruitninja/FruitNinja-v0``: one fruit from the paper's launch distribution (the built-in ``paper`` scenario);
* ``fruitninja/FruitNinjaArcade-v0``: the built-in ``arcade`` scenario, five waves of fruit with bombs among them.

``gymnasium.make(ID, **kwargs)`` passes ``scenario``, ``overrides`` and any ``EnvConfig`` setting to
``FruitNinjaEnv``. Baseline policies are in ``fruitninja.envs.policies``; ``fruitninja.envs.vector`` makes an
``AsyncVectorEnv`` whose sub-env processes keep to one CPU each.
"""

from __future__ import annotations

try:
    import gymnasium
except ModuleNotFoundError as error:  # pragma: no cover - depends on the install
    raise ModuleNotFoundError("fruitninja.envs needs gymnasium: pip install 'fruitninja[gym]'",
                              name=error.name) from error

from fruitninja.envs.config import EnvConfig, EnvConfigError
from fruitninja.envs.fruit_ninja import FruitNinjaEnv

ENV_SCENARIOS = {
    "fruitninja/FruitNinja-v0": "paper",
    "fruitninja/FruitNinjaArcade-v0": "arcade",
}
"""Each registered id and the built-in scenario it is made from."""

ENTRY_POINT = "fruitninja.envs.fruit_ninja:FruitNinjaEnv"


def register_envs() -> None:
    """Register every id of ``ENV_SCENARIOS`` with Gymnasium (once; importing this package does it)."""
    for env_id, scenario in ENV_SCENARIOS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=ENTRY_POINT, kwargs={"scenario": scenario},
                               disable_env_checker=False)


register_envs()

__all__ = ["ENV_SCENARIOS", "EnvConfig", "EnvConfigError", "FruitNinjaEnv", "register_envs"]
