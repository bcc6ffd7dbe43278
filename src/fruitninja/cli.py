"""The ``fruitninja`` command line: a thin layer over ``episode`` and ``bench``.

Every error a user can cause (a bad option, a bad scenario, an output folder that cannot be written, an
arm model that cannot be fetched) is one line on stderr, ``fruitninja: error: ...``, and exit code 2,
before anything runs or is written.
"""

from __future__ import annotations

import sys

import click

from fruitninja.scenario import (
    SOLVER_NAMES,
    Scenario,
    ScenarioError,
    accepted_values,
    builtin_scenarios,
    dump_scenario,
    scenario_from_options,
)

SCENARIO_HELP = ("YAML file, or the name of a built-in scenario (`fruitninja scenario --list`), layered over the "
                 "defaults.")
SET_HELP = "Inline YAML layered last, e.g. --set '{fruit: {count: 3}, sim: {duration_s: 6}}'. Repeatable."


def fail(message: str) -> None:
    """Print ``message`` as one line on stderr and exit with code 2."""
    click.echo(f"fruitninja: error: {' '.join(str(message).split())}", err=True)
    sys.exit(2)


class OneLineErrors(click.Group):
    """A click group whose usage errors (unknown option, bad value, missing argument) are one line,
    ``fruitninja: error: ...``, exit code 2, like every other error of the command."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.exceptions.NoArgsIsHelpError as error:  # `fruitninja`, `fruitninja bench`: the help
            click.echo(error.ctx.get_help())
            sys.exit(0)
        except click.UsageError as error:
            where = f" (see `{error.ctx.command_path} --help`)" if error.ctx is not None else ""
            fail(f"{error.format_message()}{where}")
        except click.ClickException as error:
            click.echo(f"fruitninja: error: {' '.join(error.format_message().split())}", err=True)
            sys.exit(error.exit_code)
        except click.Abort:
            click.echo("fruitninja: aborted", err=True)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)


@click.group(cls=OneLineErrors, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110})
@click.version_option(package_name="fruitninja")
def main() -> None:
    """A KUKA iiwa 7 with a katana slices flying fruit in a Drake simulation.

    `fruitninja play` runs one episode; `fruitninja bench ...` runs the studies; `fruitninja scenario`
    prints every setting with its default.
    """


def check_before_running(scenario: Scenario, output_files: tuple[str, ...]) -> None:
    """Refuse, with one line and exit 2, what would fail only after the simulation: an output folder that
    cannot be written, or an arm model that cannot be had."""
    from fruitninja.episode import check_resources
    from fruitninja.files import OutputPathError, check_writable_dir

    try:
        check_writable_dir(scenario.output_dir, output_files)
    except OutputPathError as error:
        from fruitninja.validation import shown

        fail(f"output_dir (--out) {shown(scenario.output_dir)} cannot hold the results: {error}")
    try:
        check_resources(scenario)
    except ScenarioError as error:
        fail(str(error))


@main.command()
@click.option("--scenario", "scenario_file", help=SCENARIO_HELP)
@click.option("--set", "overrides", multiple=True, metavar="YAML", help=SET_HELP)
@click.option("--solver", type=click.Choice(SOLVER_NAMES), help="Swing planner (default: kto).")
@click.option("--seed", type=int, help="Random seed of the launches (default: 0).")
@click.option("--fruits", type=int, help="Number of fruit launched (default: 1).")
@click.option("--duration", type=float, help="Simulated seconds (default: 4).")
@click.option("--oracle/--perception", default=None,
              help="Plan from the fruit's true flight (--oracle) or from the camera (--perception, the default).")
@click.option("--replay/--no-replay", default=None, help="Record the 3D replay episode.html (default: on).")
@click.option("--out", help="Output folder (default: fruitninja_out); checked writable before the episode runs.")
def play(scenario_file, overrides, solver, seed, fruits, duration, oracle, replay, out) -> None:
    """Launch fruit at the arm, plan swings, slice: print a table, write episode.json and episode.html.

    Outputs go to the scenario's output folder: episode.json (the score, each fruit's outcome and why it
    was not sliced, every plan and which ones ran, the arm's speeds and limit check, the scenario) and
    episode.html (a Meshcat replay that opens in any browser, no server needed).
    """
    try:
        scenario = scenario_from_options(scenario_file, overrides, seed=seed, solver=solver, fruits=fruits,
                                         duration=duration, out=out, oracle=oracle, replay=replay)
    except ScenarioError as error:
        fail(str(error))
    from fruitninja.episode import OUTPUT_FILES, run, write_outputs

    check_before_running(scenario, OUTPUT_FILES)
    result = run(scenario)
    from fruitninja.bench.study import command_line

    written = write_outputs(result, scenario.output_dir, command=command_line())
    click.echo(format_report(result))
    for path in written.values():
        click.echo(f"wrote {path}")


TABLE_COLUMNS = ("fruit", "colour", "outcome", "cut at [s]", "blade speed at the cut [m/s]",
                 "plans for it (ok of made)", "its swing ran")
"""The columns of ``fruitninja play``'s table, one row per fruit."""


def format_table(result) -> str:
    """One row per fruit: its outcome, when and how fast it was cut, the plans made for it and whether one
    of their swings ran; each fruit not sliced then gets a line saying why."""
    rows = [TABLE_COLUMNS]
    for fruit in result.fruits:
        mine = result.plans_for(fruit.fruit_id)
        rows.append((
            str(fruit.fruit_id), fruit.color, fruit.outcome,
            "-" if fruit.cut_time_s is None else f"{fruit.cut_time_s:.3f}",
            "-" if fruit.blade_speed_mps is None else f"{fruit.blade_speed_mps:.2f}",
            f"{sum(p.success for p in mine)} of {len(mine)}",
            "yes" if any(result.executed(p) for p in mine) else "no",
        ))
    widths = [max(len(row[i]) for row in rows) for i in range(len(TABLE_COLUMNS))]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)).rstrip()
             for row in rows]
    lines.insert(1, "  ".join("-" * width for width in widths))
    for fruit in result.fruits:
        if fruit.reason:
            lines.append(f"fruit {fruit.fruit_id} {fruit.outcome}: {fruit.reason}")
    for bomb in result.bombs:
        lines.append(f"bomb {bomb.fruit_id} (wave {bomb.launch.wave}): {bomb.outcome}"
                     + (f", {bomb.reason}" if bomb.reason else ""))
    elsewhere = [p for p in result.plans if not result.plan_target(p).startswith("fruit ")]
    if elsewhere:
        moved = sum(result.executed(p) for p in elsewhere)
        lines.append(f"{len(elsewhere)} {'plan' if len(elsewhere) == 1 else 'plans'} aimed at a piece of a cut fruit "
                     "or a phantom track (perception briefly tracked something that is not a whole fruit); "
                     + ("none moved the arm" if not moved else f"{moved} moved the arm"))
    from fruitninja.episode import summary_line

    lines.append(summary_line(result.score()))
    return "\n".join(lines)


def format_report(result) -> str:
    """What ``fruitninja play`` prints: what ran, the table, the arm's motion, the timing."""
    scenario = result.scenario
    source = "the fruit's true flights (--oracle)" if scenario.perception.oracle else "the camera"
    header = (f"episode: seed {scenario.seed}, planner {scenario.planner.solver}, planning from {source}, "
              f"{scenario.sim.duration_s:g} s simulated" + (" at most" if scenario.sim.stop_when_settled else ""))
    limits = result.joint_limits()
    period_ms = 1000 * limits["sample_period_s"]
    clipped = limits["torque_clipped"]["samples"]
    clip_text = f" (the controller's torque clipped to the limits for {clipped} of them)" if clipped else ""
    if limits["kept"]:
        limit_text = (f"joint position, velocity and torque limits kept at all {limits['samples_checked']} "
                      f"samples ({period_ms:g} ms apart){clip_text}")
    else:
        left = ", ".join(f"{kind} {v['samples']} samples ({1000 * v['duration_s']:.0f} ms)"
                         for kind, v in limits["outside"].items() if v["samples"])
        limit_text = (f"joint limits LEFT: {left}, of {limits['samples_checked']} samples {period_ms:g} ms apart"
                      f"{clip_text}")
    motion = (f"arm: the blade peaked at {result.peak_blade_speed_mps:.2f} m/s (its fastest point), the katana "
              f"frame origin at the hilt at {result.peak_katana_speed_mps:.2f} m/s; {limit_text}")
    speed = result.sim_time_s / result.wall_time_s if result.wall_time_s > 0 else float("inf")
    ended = (" (then it stopped: every object out of the arm's reach, the arm at rest)"
             if result.settled else "")
    timing = (f"simulated {result.sim_time_s:.2f} s{ended} in {result.wall_time_s:.2f} s of wall time "
              f"({speed:.1f}× real time)")
    return "\n".join([header, format_table(result), motion, timing])


@main.command("scenario")
@click.option("--scenario", "scenario_file", help=SCENARIO_HELP)
@click.option("--set", "overrides", multiple=True, metavar="YAML", help=SET_HELP)
@click.option("--list", "list_builtins", is_flag=True, help="List the built-in scenarios and what each is.")
@click.option("--ranges", "show_ranges", is_flag=True,
              help="Print every setting with its value and the values it accepts, one per line.")
def scenario_command(scenario_file, overrides, list_builtins, show_ranges) -> None:
    """Print the scenario (defaults, or with the file and overrides applied) as YAML, every setting included.

    With --list, name the built-in scenarios instead (use one with `--scenario NAME`); with --ranges, say
    what each setting accepts.
    """
    if list_builtins:
        builtins = builtin_scenarios()
        width = max(len(name) for name in builtins)
        for name, (_, description) in builtins.items():
            click.echo(f"{name.ljust(width)}  {description}")
        return
    try:
        scenario = scenario_from_options(scenario_file, overrides)
    except ScenarioError as error:
        fail(str(error))
    if show_ranges:
        rows = [(name, _yaml_value(value), accepted) for name, value, accepted in accepted_values(scenario)]
        widths = [max(len(row[i]) for row in rows) for i in range(2)]
        for name, value, accepted in rows:
            click.echo(f"{name.ljust(widths[0])}  {value.ljust(widths[1])}  {accepted}")
        return
    click.echo(dump_scenario(scenario), nl=False)


def _yaml_value(value: object) -> str:
    import json

    return "null" if value is None else json.dumps(value) if not isinstance(value, str) else value


class BenchCommands(click.Group):
    """`fruitninja bench`: each study is imported when it is named (importing them all, with SciPy and
    Matplotlib, would add a second or more to every `fruitninja play`)."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        from fruitninja.bench import command_names

        return sorted(command_names())

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        from fruitninja.bench import load_command

        return load_command(name)


@main.group(cls=BenchCommands)
def bench() -> None:
    """Studies over many episodes: `bench solvers` (the paper's solver study), `bench arcade` (waves of fruit and
    bombs), `bench sweep`, `bench perception` and more."""


if __name__ == "__main__":
    main()
