"""`fruitninja bench arcade`: waves of fruit (and bombs) per solver, scored as the game scores them.

Each ``--scenario`` (a built-in wave scenario such as ``wave-5``, or a YAML file; several, comma-separated)
runs ``--trials`` episodes × ``--solvers``; trial i of every scenario uses seed S + i, so every solver meets
the same waves (the launches depend on the seed alone), as in the solver study. Each episode runs on the
study's engine (local worker processes, or a Dask cluster) and its record is appended to
``results.jsonl`` at once; ``--resume`` continues.

Per solver (over every scenario, and per scenario) ``summary.json`` holds the slice rate with its 95 %
Wilson interval, the slice rate by wave size (the number of fruit a wave actually launched), bombs
launched and hit, the share of episodes with no bomb touched, combos by size, limit violations, why fruit
were not sliced (by the reason's leading category), fruit bumped by a swing aimed at another, the plan
time per (re)plan (median and p95) and the pace. ``report.md``, ``report.html`` and
``slice_rate_by_wave_size.png`` show them.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import re
from collections import Counter
from pathlib import Path

import click
import numpy as np

from fruitninja import __version__
from fruitninja.bench.executor import Job
from fruitninja.bench.stats import format_rate, wilson_interval
from fruitninja.bench.study import (
    SET_HELP,
    StudyFolder,
    check_resumable,
    engine_from_options,
    engine_options,
    exit_for,
    fail,
    incomplete_note,
    latest_by_key,
    parse_int,
    parse_solvers,
    provenance,
    run_study_jobs,
    study_options,
    text_table,
    throughput,
)
from fruitninja.bench.sweep import words_of
from fruitninja.files import atomic_write_text
from fruitninja.scenario import SOLVER_NAMES, Scenario, ScenarioError, dump_scenario

DEFAULT_SCENARIOS = "wave-3,wave-5,wave-10"
DEFAULT_SOLVERS = "ik,kto"
MAX_SEED = 2**62
MAX_SCENARIOS = 50
PLOT_NAME = "slice_rate_by_wave_size.png"
MAX_EXAMPLES = 1
"""How many example texts (numbers as #) each miss-reason category keeps in summary.json."""

LIMIT_KINDS = ("position", "velocity", "torque")

BUMPED_BY = {"own": "bumped by its own swing", "other": "bumped by a swing aimed at another fruit",
             "rest": "bumped by the resting blade"}
"""The miss category of a bumped fruit, by what moved the blade into it (``bumped_by`` in a record)."""

NEVER_PLANNED = (("still in flight", "never planned for: still in flight when the episode ended"),
                 ("it reaches the arm", "never planned for: it arrives after the last cut an episode allows"),
                 ("the arm was committed", "never planned for: the arm was committed to other fruit"))
"""Categories of a fruit no plan aimed at, by how ``episode``'s reason goes on."""

_PARENTHESES = re.compile(r"\s*\([^()]*\)")
_AT_TIME = re.compile(r"\s+at t=\S+(\s+s)?")
_FRUIT_PREFIX = re.compile(r"^(fruit|track) \d+:\s*")

SUMMARY_KEYS = (
    "episodes", "errors", "fruit_launched", "fruit_sliced", "fruit_bumped", "fruit_missed", "slice_rate",
    "slice_rate_ci95", "slice_rate_by_wave_size", "bombs_launched", "bombs_hit", "bomb_hit_rate",
    "bomb_hit_rate_ci95", "episodes_with_bombs", "episodes_no_bomb_touched", "no_bomb_touched_share",
    "no_bomb_touched_share_ci95", "combos", "episodes_with_combo", "episodes_with_combo_share", "largest_combo",
    "limit_violation_samples", "episodes_outside_limits", "miss_reasons", "miss_reason_examples",
    "bumped_by_another_swing", "plans", "plans_per_episode_mean", "plan_time_median_s", "plan_time_p95_s",
    "episodes_per_second_per_worker")
"""Keys of every entry in ``summary.json`` (per solver, and per scenario and solver)."""


# --------------------------------------------------------------------------------------------------
def miss_category(reason: str | None, bumped_by: str | None = None) -> str:
    """The leading category of why a fruit was not sliced: what bumped it, or the reason's first clause
    without its times and numbers (``never planned for: ...``; a failed plan with the planner's first words,
    ``the plan failed: no cut time along its predicted path is within reach``)."""
    if bumped_by in BUMPED_BY:
        return BUMPED_BY[bumped_by]
    text = _AT_TIME.sub("", _PARENTHESES.sub("", reason or "no reason given"))
    head, _, rest = text.partition(":")
    head, rest = words_of(head.split(",")[0].strip()), rest.strip()
    if head.startswith("its swing was given up"):
        return "its swing was given up for another fruit"
    if head == "never planned for":
        return next((label for start, label in NEVER_PLANNED if rest.startswith(start)),
                    "never planned for: " + words_of(rest.split(",")[0]))
    if head == "the plan failed" and rest:
        # The planner's words for its first fruit, without the fruit's id: "fruit 1: no cut time ...; fruit 2: ..."
        first = _FRUIT_PREFIX.sub("", rest.split(";")[0]).strip()
        return f"{head}: {words_of(first)}"
    return head


def bumped_by(result, fruit) -> str | None:
    """What moved the blade into a bumped fruit at its first contact: ``own`` (a swing cutting it),
    ``other`` (a swing whose cuts are all other fruit's), ``rest`` (no swing ran); None if not bumped."""
    if fruit.outcome != "bumped" or not fruit.contacts:
        return None
    t = fruit.contacts[0].time_s
    moving = [s for s in result.swings if s.start_time_s <= t <= s.end_time_s]
    if not moving:
        return "rest"
    swing = moving[-1]
    aimed = {cut.target_fruit_id for cut in swing.cuts} | {swing.target_fruit_id}
    return "own" if fruit.fruit_id in aimed else "other"


def run_arcade_episode(scenario: Scenario) -> dict:
    """One episode of a wave scenario (in a worker): its score, each object's wave, outcome and reason, the
    combos, the plans' solve times (s) and the limit check; JSON-ready, rounded as ``episode.json`` is."""
    from fruitninja.episode import rounded, run

    result = run(scenario)
    fruits = []
    for fruit in result.fruits:
        by = bumped_by(result, fruit)
        fruits.append({"id": fruit.fruit_id, "wave": fruit.launch.wave, "outcome": fruit.outcome,
                       "reason": fruit.reason, "bumped_by": by,
                       "category": None if fruit.sliced else miss_category(fruit.reason, by)})
    bombs = [{"id": b.fruit_id, "wave": b.launch.wave, "outcome": b.outcome, "reason": b.reason}
             for b in result.bombs]
    return rounded({
        "score": result.score(),
        "fruits": fruits,
        "bombs": bombs,
        "swing_slices": list(result.swing_slices),
        "solve_times_s": [float(p.solve_time_s) for p in result.plans],
        "plans_succeeded": sum(bool(p.success) for p in result.plans),
        "limit_violations": dict(result.limit_violations),
        "limit_samples": result.limit_samples,
        "within_limits": result.within_limits,
        "peak_blade_speed_mps": result.peak_blade_speed_mps,
        "sim_time_s": result.sim_time_s,
        "wall_time_s": result.wall_time_s,
    })


# --------------------------------------------------------------------------------------------------
def _rate(successes: int, trials: int) -> tuple[float | None, list[float] | None]:
    interval = wilson_interval(successes, trials)
    return (successes / trials if trials else None), (None if interval is None else list(interval))


def wave_sizes(record: dict) -> list[tuple[int, int]]:
    """(fruit launched, fruit sliced) of every wave of one episode record that launched fruit."""
    launched = Counter(f["wave"] for f in record["fruits"])
    sliced = Counter(f["wave"] for f in record["fruits"] if f["outcome"] == "sliced")
    return [(launched[wave], sliced[wave]) for wave in sorted(launched)]


def summarize_episodes(records: list[dict]) -> dict:
    """The summary entry of some episode records (one solver, over one or every scenario).

    Rates are fractions in [0, 1] with their 95 % Wilson interval; plan times in s per (re)plan.
    """
    ok = [r for r in records if r.get("status") == "ok"]
    fruits = [f for r in ok for f in r["fruits"]]
    outcomes = Counter(f["outcome"] for f in fruits)
    entry: dict = {"episodes": len(ok), "errors": len(records) - len(ok), "fruit_launched": len(fruits),
                   "fruit_sliced": outcomes["sliced"], "fruit_bumped": outcomes["bumped"],
                   "fruit_missed": outcomes["missed"]}
    entry["slice_rate"], entry["slice_rate_ci95"] = _rate(outcomes["sliced"], len(fruits))
    by_size: dict[int, list[int]] = {}
    for record in ok:
        for launched, sliced in wave_sizes(record):
            counts = by_size.setdefault(launched, [0, 0, 0])
            counts[0] += 1
            counts[1] += launched
            counts[2] += sliced
    entry["slice_rate_by_wave_size"] = {}
    for size in sorted(by_size):
        waves, launched, sliced = by_size[size]
        rate, interval = _rate(sliced, launched)
        entry["slice_rate_by_wave_size"][str(size)] = {"waves": waves, "fruit": launched, "sliced": sliced,
                                                       "slice_rate": rate, "slice_rate_ci95": interval}
    bombs = [b for r in ok for b in r["bombs"]]
    hit = sum(b["outcome"] == "hit" for b in bombs)
    with_bombs = [r for r in ok if r["bombs"]]
    clean = sum(all(b["outcome"] != "hit" for b in r["bombs"]) for r in with_bombs)
    entry |= {"bombs_launched": len(bombs), "bombs_hit": hit, "episodes_with_bombs": len(with_bombs),
              "episodes_no_bomb_touched": clean}
    entry["bomb_hit_rate"], entry["bomb_hit_rate_ci95"] = _rate(hit, len(bombs))
    entry["no_bomb_touched_share"], entry["no_bomb_touched_share_ci95"] = _rate(clean, len(with_bombs))
    combos = Counter(k for r in ok for k in r["swing_slices"] if k >= 2)
    with_combo = sum(any(k >= 2 for k in r["swing_slices"]) for r in ok)
    entry |= {"combos": {str(k): combos[k] for k in sorted(combos)}, "episodes_with_combo": with_combo,
              "episodes_with_combo_share": with_combo / len(ok) if ok else None,
              "largest_combo": max((k for r in ok for k in r["swing_slices"]), default=0)}
    entry["limit_violation_samples"] = {k: int(sum(r["limit_violations"].get(k, 0) for r in ok))
                                        for k in LIMIT_KINDS}
    entry["episodes_outside_limits"] = int(sum(not r["within_limits"] for r in ok))
    unsliced = [f for f in fruits if f["outcome"] != "sliced"]
    reasons = Counter(f["category"] for f in unsliced)
    entry["miss_reasons"] = dict(reasons.most_common())
    examples: dict[str, Counter] = {}
    for fruit in unsliced:
        examples.setdefault(fruit["category"], Counter())[words_of(fruit["reason"], "no reason given")] += 1
    entry["miss_reason_examples"] = {category: [text for text, _ in examples[category].most_common(MAX_EXAMPLES)]
                                     for category in entry["miss_reasons"]}
    entry["bumped_by_another_swing"] = sum(f["bumped_by"] == "other" for f in fruits)
    solve = [t for r in ok for t in r["solve_times_s"]]
    wall = sum(r["wall_time_s"] for r in ok)
    entry |= {"plans": len(solve), "plans_per_episode_mean": len(solve) / len(ok) if ok else None,
              "plan_time_median_s": float(np.median(solve)) if solve else None,
              "plan_time_p95_s": float(np.percentile(solve, 95)) if solve else None,
              "episodes_per_second_per_worker": len(ok) / wall if wall > 0 else None}
    return {key: entry[key] for key in SUMMARY_KEYS}


def summarize_arcade(records: list[dict], scenarios: list[str], trials: int, solvers: list[str],
                     study: dict) -> dict:
    """The ``summary.json`` document: per solver over every scenario, and per scenario and solver."""
    chosen = latest_by_key(records, ("scenario", "trial", "solver"),
                           set(itertools.product(scenarios, range(trials), solvers)))
    overall = {solver: summarize_episodes([r for k, r in chosen.items() if k[2] == solver]) for solver in solvers}
    per_scenario = {name: {solver: summarize_episodes([r for k, r in chosen.items() if k[0] == name
                                                       and k[2] == solver]) for solver in solvers}
                    for name in scenarios}
    return {"study": {**study, "scenarios": list(scenarios), "trials_requested": trials, "solvers": list(solvers)},
            "solvers": overall, "scenarios": per_scenario}


# --------------------------------------------------------------------------------------------------
def parse_scenarios(text: str, overrides: tuple[str, ...], perception: bool) -> dict[str, Scenario]:
    """``--scenario a,b,...`` as named scenarios, each with the ``--set`` texts and the oracle flag applied;
    one line naming the option and exit 2 when a name or a value is refused."""
    from fruitninja.scenario import resolve_scenario_file, scenario_from_options

    names = [name.strip() for name in str(text).split(",") if name.strip()]
    if not names or len(set(names)) != len(names) or len(names) > MAX_SCENARIOS:
        fail(f"--scenario must be a comma-separated list of up to {MAX_SCENARIOS} distinct built-in scenario "
             f"names or YAML files, got {text!r}")
    scenarios = {}
    for name in names:
        try:
            resolve_scenario_file(name)
            scenario_from_options(name, (), oracle=not perception, replay=False)
        except ScenarioError as error:
            fail(f"--scenario {name}: {error}")
        try:
            scenarios[name] = scenario_from_options(name, overrides, oracle=not perception, replay=False)
        except ScenarioError as error:  # the file alone loads: --set is refused
            text = str(error)
            fail(f"{text} (with --scenario {name})" if text.startswith("--set") else
                 f"--set: {text} (with --scenario {name})")
    return scenarios


def episode_scenario(base: Scenario, seed: int, solver: str) -> Scenario:
    """``base`` with the trial's seed and the solver."""
    return dataclasses.replace(base, seed=seed, planner=dataclasses.replace(base.planner, solver=solver))


@click.command("arcade", context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110})
@click.option("--scenario", "scenario_text", default=DEFAULT_SCENARIOS, show_default=True, metavar="LIST",
              help="Comma-separated wave scenarios: built-in names (`fruitninja scenario --list`) or YAML files, "
                   "each layered over the defaults.")
@click.option("--trials", "trials_text", default="10", show_default=True, metavar="N",
              help="Episodes per scenario and solver; trial i uses seed S + i (the same waves for every "
                   "solver).")
@click.option("--seed", "seed_text", default="0", show_default=True, metavar="S", help="Seed of trial 0 (S ≥ 0).")
@click.option("--solvers", "solvers_text", default=DEFAULT_SOLVERS, show_default=True, metavar="LIST",
              help=f"Comma-separated planners from {', '.join(SOLVER_NAMES)}.")
@click.option("--out", "out_dir", metavar="DIR",
              help="Study folder (required): results.jsonl, study.json, summary.json, report.md, report.html, "
                   f"{PLOT_NAME}. Locked while the study runs.")
@engine_options
@click.option("--resume", is_flag=True,
              help="Continue the study in --out: run only the episodes not recorded yet (failed ones again; a "
                   "torn last line is cut). --trials and --solvers may grow; --seed, --scenario, --set and "
                   "--oracle may not change.")
@click.option("--perception/--oracle", "perception", default=True, show_default=True,
              help="Plan from the camera and perception pipeline (the default), or from the true flights.")
@click.option("--set", "overrides", multiple=True, metavar="YAML", help=SET_HELP + " Applies to every scenario.")
def command(scenario_text, trials_text, seed_text, solvers_text, out_dir, workers_text, scheduler,
            dask_workers_text, resume, perception, overrides) -> None:
    """Waves of fruit and bombs per solver, scored as the game scores them (the arcade benchmark).

    Each finished episode is appended at once to OUT/results.jsonl (--resume continues). At the end
    OUT/summary.json (per solver, over every scenario and per scenario: slice_rate with its 95% Wilson
    interval, slice_rate_by_wave_size, bombs_hit, no_bomb_touched_share, combos, episodes_outside_limits,
    miss_reasons, bumped_by_another_swing, plan_time_median_s and plan_time_p95_s per plan, ...),
    OUT/report.md, OUT/report.html and OUT/slice_rate_by_wave_size.png are written. Exit code 1 when
    episodes failed, 130 when interrupted.
    """
    trials = parse_int("--trials", trials_text, 1, 100_000)
    seed = parse_int("--seed", seed_text, 0, MAX_SEED)
    solvers = parse_solvers(solvers_text)
    engine = engine_from_options(workers_text, scheduler, dask_workers_text)
    scenarios = parse_scenarios(scenario_text, overrides, perception)
    names = list(scenarios)
    options = study_options("arcade", scenarios, seed, perception)
    with StudyFolder(out_dir) as folder:
        existing = check_resumable(folder, options, resume)
        done = {(r.get("scenario"), r.get("trial"), r.get("solver")) for r in existing if r.get("status") == "ok"}
        key = {"study_id": options["study_id"], "fruitninja_version": __version__}
        jobs = [Job(key={"scenario": name, "trial": trial, "solver": solver, "seed": seed + trial, **key},
                    args=(episode_scenario(scenarios[name], seed + trial, solver),))
                for trial in range(trials) for name in names for solver in solvers
                if (name, trial, solver) not in done]
        if done:
            click.echo(f"resuming: {len(done)} episode(s) already recorded, {len(jobs)} to run", err=True)
        outcome, pace = run_study_jobs(folder, engine, options, jobs, run_arcade_episode, "arcade")
        summary = write_arcade_outputs(folder.path, folder.log.read(), scenarios, trials, solvers, options,
                                       run=throughput(outcome), interrupted=outcome.interrupted)
    click.echo(format_arcade_summary(summary))
    for name in ("results.jsonl", "summary.json", "report.md", "report.html", PLOT_NAME):
        click.echo(f"wrote {folder.path / name}")
    click.echo(pace)
    finished = sum(entry["episodes"] for entry in summary["solvers"].values())
    exit_for(outcome, len(names) * trials * len(solvers), finished)


def write_arcade_outputs(out: Path, records: list[dict], scenarios: dict[str, Scenario], trials: int,
                         solvers: list[str], options: dict, run: dict | None = None,
                         interrupted: bool = False) -> dict:
    """Write summary.json, the plot, report.md and report.html (each atomically); return the summary."""
    from fruitninja.bench.arcade_report import build_arcade_report, plot_slice_rate_by_wave_size
    from fruitninja.bench.document import write_report

    study = {"seed": options["seed"], "perception": options["perception"]} | provenance(options)
    summary = summarize_arcade(records, list(scenarios), trials, solvers, study)
    expected = len(scenarios) * trials * len(solvers)
    finished = sum(entry["episodes"] for entry in summary["solvers"].values())
    summary["study"]["complete"] = finished == expected
    if run is not None:
        summary["study"]["run"] = run
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    plot_slice_rate_by_wave_size(summary, out / PLOT_NAME)
    failed = sum(entry["errors"] for entry in summary["solvers"].values())
    note = incomplete_note("study", "episodes", finished, expected, failed, interrupted)
    yaml = {name: dump_scenario(scenario) for name, scenario in scenarios.items()}
    write_report(build_arcade_report(summary, {"Slice rate by fruit per wave": PLOT_NAME}, yaml, note), out)
    return summary


def format_arcade_summary(summary: dict) -> str:
    """Per solver over every scenario, for the terminal."""
    rows = [("solver", "episodes", "fruit", "sliced (95% CI)", "bombs hit", "combo episodes", "outside limits",
             "plan ms (median/p95)", "errors")]
    for name, s in summary["solvers"].items():
        plan = ("-" if s["plan_time_median_s"] is None
                else f"{1000 * s['plan_time_median_s']:.1f}/{1000 * s['plan_time_p95_s']:.1f}")
        rows.append((name, str(s["episodes"]), str(s["fruit_launched"]), format_rate(s["slice_rate"],
                     s["slice_rate_ci95"]), f"{s['bombs_hit']}/{s['bombs_launched']}", str(s["episodes_with_combo"]),
                     str(s["episodes_outside_limits"]), plan, str(s["errors"])))
    study = summary["study"]
    return (f"{', '.join(study['scenarios'])}: {study['trials_requested']} trial(s) each\n" + text_table(rows))
