"""Benchmarks: many episodes side by side, their summaries, reports and plots."""

from __future__ import annotations

import importlib
import importlib.util

import click

BENCH_MODULES = ("fruitninja.bench.solvers", "fruitninja.bench.arcade", "fruitninja.bench.sweep",
                 "fruitninja.bench.perception", "fruitninja.bench.memory", "fruitninja.bench.env")
"""Each module defines a click command named ``command``, named as the module is; `fruitninja bench` lists
them all."""


def command_names() -> list[str]:
    """The names of the `fruitninja bench` subcommands whose modules are present, without importing them."""
    return [name.rsplit(".", 1)[1] for name in BENCH_MODULES if importlib.util.find_spec(name) is not None]


def load_command(name: str) -> click.Command | None:
    """The `fruitninja bench` subcommand ``name`` (its module imported now), None when there is none."""
    module_name = f"{__name__}.{name}"
    if module_name not in BENCH_MODULES or importlib.util.find_spec(module_name) is None:
        return None
    return importlib.import_module(module_name).command
