"""Several dojos at once: a ``gymnasium.vector.AsyncVectorEnv`` whose sub-env processes each keep to one CPU.

An ``AsyncVectorEnv`` steps its sub-envs in lockstep: every step waits for the slowest. Left to the
scheduler, the sub-env processes (and the main process that hands out actions) move between cores from one
step to the next, and each move costs the physics its warm caches. Pinning sub-env i to CPU i (round robin
over the CPUs this process may use) gave 5–9% more env steps per second with 2 processes on the 2-core
machine (see the README's Gymnasium section); the main process is left free to run wherever a core is idle.
Where the platform cannot pin (no ``os.sched_setaffinity``, as on macOS) the sub-envs run unpinned.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import gymnasium
from gymnasium.vector import AsyncVectorEnv


def available_cpus() -> list[int]:
    """The CPUs this process may run on, in order (empty where the platform does not say)."""
    if not hasattr(os, "sched_getaffinity"):
        return []
    return sorted(os.sched_getaffinity(0))


class PinnedFactory:
    """``make_env`` run in a process kept to ``cpu`` (a picklable env factory for ``AsyncVectorEnv``); never
    in the process that made the factory."""

    def __init__(self, make_env: Callable[[], gymnasium.Env], cpu: int | None):
        self.make_env = make_env
        self.cpu = cpu
        self.maker_pid = os.getpid()

    def __call__(self) -> gymnasium.Env:
        # In the sub-env's own process, before the dojo is built. ``AsyncVectorEnv`` also makes one env in the
        # process that creates it, to read its spaces: that process is left as it was.
        if self.cpu is not None and hasattr(os, "sched_setaffinity") and os.getpid() != self.maker_pid:
            os.sched_setaffinity(0, {self.cpu})
        return self.make_env()


def pinned_cpus(num_envs: int, cpus: Sequence[int] | None = None) -> list[int | None]:
    """The CPU each of ``num_envs`` sub-envs keeps to: round robin over ``cpus`` (default ``available_cpus()``);
    None for every sub-env where there are no CPUs to pin to."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    cpus = list(available_cpus() if cpus is None else cpus)
    if not cpus:
        return [None] * num_envs
    return [cpus[i % len(cpus)] for i in range(num_envs)]


def make_async_vector_env(make_env: Callable[[], gymnasium.Env], num_envs: int, pin_cpus: bool = True,
                          **kwargs) -> AsyncVectorEnv:
    """An ``AsyncVectorEnv`` of ``num_envs`` sub-envs, each made by ``make_env()`` in its own process, kept to
    one CPU each when ``pin_cpus`` (see ``pinned_cpus``); ``kwargs`` go to ``AsyncVectorEnv`` (``copy=False``
    saves a copy of every batch of observations when each is read before the next step)."""
    cpus = pinned_cpus(num_envs)
    if not pin_cpus:
        cpus = [None] * num_envs
    return AsyncVectorEnv([PinnedFactory(make_env, cpu) for cpu in cpus], **kwargs)
