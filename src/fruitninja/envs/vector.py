"""Several dojos at once: a ``gymnasium.vector.AsyncVectorEnv`` whose sub-env processes each keep to one CPU.

An ``AsyncVectorEnv`` steps its sub-envs in lockstep: every step waits for the slowest. Left to the
scheduler, the sub-env processes (and the main process that hands out actions) move between cores from one
step to the next, and each move costs the physics its warm caches. Pinning sub-env i to CPU i (round robin
over the CPUs this process may use) gave 5–9% more env steps per second with 2 processes on the 2-core
machine while the sub-envs blocked on their pipes; with the polling below, no difference was seen (see the
README's Gymnasium section). The main process is left free to run wherever a core is idle.
Where the platform cannot pin (no ``os.sched_setaffinity``, as on macOS) the sub-envs run unpinned.

Between two steps a sub-env waits for its next action. Blocked on its pipe, its CPU goes idle, and on this
virtual machine waking it again costs a large share of a 2 ms step, and the step after the wake runs slower
(its caches gone cold). So each sub-env first polls its pipe for up to ``SPIN_WAIT_S``, giving its CPU up
to any other runnable process between polls (the main process, which needs a CPU to gather the results and
hand out the next actions), and blocks only after that (see ``PollingWorker``).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection

import gymnasium
from gymnasium.vector import AsyncVectorEnv
from gymnasium.vector.async_vector_env import _async_worker

SPIN_WAIT_S = 0.005
"""How long (s) a sub-env polls its pipe for its next command before it blocks: longer than the main process
takes between two steps with a light policy, and than the other sub-env's step may take beyond its own."""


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


class PollingConnection:
    """A sub-env's end of its pipe, whose ``recv`` polls for up to ``spin_wait_s`` (s) before it blocks,
    yielding the CPU between polls; everything else is the ``Connection``'s own."""

    def __init__(self, connection: Connection, spin_wait_s: float):
        self._connection = connection
        self._spin_wait_s = spin_wait_s

    def recv(self):
        """The next object sent down the pipe (waiting as long as it takes)."""
        deadline = time.perf_counter() + self._spin_wait_s
        while not self._connection.poll(0.0) and time.perf_counter() < deadline:
            _yield_cpu()
        return self._connection.recv()

    def __getattr__(self, name):
        return getattr(self._connection, name)


_yield_cpu: Callable[[], None] = getattr(os, "sched_yield", lambda: None)
"""Give the CPU to any other runnable process (nothing where the platform has no ``sched_yield``)."""


class PollingWorker:
    """An ``AsyncVectorEnv`` worker (its ``worker=``): Gymnasium's own sub-env loop, reading its commands
    through a ``PollingConnection`` that polls for ``spin_wait_s`` (s) before it blocks."""

    def __init__(self, spin_wait_s: float = SPIN_WAIT_S):
        self.spin_wait_s = spin_wait_s

    def __call__(self, index: int, env_fn, pipe: Connection, parent_pipe: Connection, *rest) -> None:
        _async_worker(index, env_fn, PollingConnection(pipe, self.spin_wait_s), parent_pipe, *rest)


def make_async_vector_env(make_env: Callable[[], gymnasium.Env], num_envs: int, pin_cpus: bool = True,
                          spin_wait_s: float = SPIN_WAIT_S, **kwargs) -> AsyncVectorEnv:
    """An ``AsyncVectorEnv`` of ``num_envs`` sub-envs, each made by ``make_env()`` in its own process, kept to
    one CPU each when ``pin_cpus`` (see ``pinned_cpus``), each polling its pipe for ``spin_wait_s`` (s, 0 to
    block at once) before it blocks (``PollingWorker``); ``kwargs`` go to ``AsyncVectorEnv`` (``copy=False``
    saves a copy of every batch of observations when each is read before the next step; a ``worker`` given
    there replaces the polling one)."""
    if not spin_wait_s >= 0.0:
        raise ValueError(f"spin_wait_s must be at least 0 s, got {spin_wait_s}")
    cpus = pinned_cpus(num_envs)
    if not pin_cpus:
        cpus = [None] * num_envs
    if spin_wait_s > 0.0:
        kwargs.setdefault("worker", PollingWorker(spin_wait_s))
    return AsyncVectorEnv([PinnedFactory(make_env, cpu) for cpu in cpus], **kwargs)
