"""`fruitninja bench env`: a baseline policy through the Gymnasium environment, its slice rate and speed.

Episode k of a single-process run is ``env.reset(seed=S + k)``: the fruit of ``fruitninja play --seed S+k``.
With ``--processes P`` (P > 1) the episodes run in a ``gymnasium.vector.AsyncVectorEnv`` of P processes
(sub-env i first reset with seed S + i, then autoreset from its own generator; each sub-env's process kept to
one CPU unless ``--no-pin-cpus``, and polling its pipe for ``--spin-wait-ms`` before it blocks, see
``fruitninja.envs.vector``). The rate is env steps
(transitions, over all sub-envs) per second of wall time spent in ``reset``/``step``, and as a multiple of real
time (rate × control period); single-process runs also give steps per second of the process's CPU time (what
a machine shared with other work would give alone). The policy's own time is reported apart. With
``--rounds R`` every process count runs R times, the order reversed every other round (1,2 then 2,1, …), and
each vector run is set against the single-process run of its own round: on a shared machine whose speed
drifts from minute to minute, the median of those per-round ratios says more than one pair of runs. Gymnasium
is imported only when the command runs (``pip install 'fruitninja[gym]'``).
"""

from __future__ import annotations

import functools
import json
import statistics
import sys
import time
from pathlib import Path

import click

from fruitninja.files import atomic_write_text

POLICIES = ("planner", "random", "zero")
DEFAULT_ENV = "fruitninja/FruitNinja-v0"
SCENARIO_HELP = ("YAML file, or the name of a built-in scenario (`fruitninja scenario --list`), layered over the "
                 "env's own scenario.")
SET_HELP = "Inline YAML layered last, e.g. --set '{sim: {duration_s: 3}}'. Repeatable."


def _episode_totals(outcomes: list[dict], returns: list[float]) -> dict:
    """Slice rate, bumps, bombs and limit violations over the episodes' outcome records."""
    scores = [o["score"] for o in outcomes]

    def total(key: str) -> int:  # (a vector env's infos hold numpy scalars)
        return int(sum(int(s[key]) for s in scores))

    launched, sliced = total("launched"), total("sliced")
    return {
        "episodes": len(outcomes),
        "fruit_launched": launched,
        "fruit_sliced": sliced,
        "slice_rate": sliced / launched if launched else None,
        "bumped": total("bumped"),
        "bombs_launched": total("bombs_launched"),
        "bombs_hit": total("bombs_hit"),
        "limit_violation_episodes": int(sum(not bool(o["motion"]["joint_limits"]["kept"]) for o in outcomes)),
        "mean_return": float(sum(returns) / len(returns)) if returns else None,
    }


def run_single(make_env, policy_name: str, episodes: int, seed: int) -> dict:
    """``episodes`` episodes in one env, seeds ``seed``, ``seed`` + 1, …; totals and timings."""
    from fruitninja.envs.policies import make_policy

    env = make_env()
    policy = make_policy(policy_name, env, seed)
    outcomes, returns, steps = [], [], 0
    env_time = policy_time = env_cpu_time = 0.0
    for episode in range(episodes):
        started, cpu_started = time.perf_counter(), time.process_time()
        observation, info = env.reset(seed=seed + episode)
        env_time += time.perf_counter() - started
        env_cpu_time += time.process_time() - cpu_started
        started = time.perf_counter()
        policy.reset(env.unwrapped.scenario)
        policy_time += time.perf_counter() - started
        total = 0.0
        while True:
            started = time.perf_counter()
            action = policy(observation, info)
            policy_time += time.perf_counter() - started
            started, cpu_started = time.perf_counter(), time.process_time()
            observation, reward, terminated, truncated, info = env.step(action)
            env_time += time.perf_counter() - started
            env_cpu_time += time.process_time() - cpu_started
            steps += 1
            total += reward
            if terminated or truncated:
                break
        outcomes.append(info["outcome"])
        returns.append(total)
    period = env.unwrapped.control_period_s
    env.close()
    return {**_episode_totals(outcomes, returns), **_rates(steps, env_time, policy_time, period), "processes": 1,
            "env_cpu_time_s": env_cpu_time, "env_steps_per_cpu_s": steps / env_cpu_time if env_cpu_time > 0 else None}


def run_vector(make_env, policy_name: str, episodes: int, seed: int, processes: int, pin_cpus: bool = True,
               spin_wait_s: float | None = None) -> dict:
    """``episodes`` episodes over an ``AsyncVectorEnv`` of ``processes`` sub-envs (each kept to one CPU when
    ``pin_cpus``, each polling its pipe for ``spin_wait_s`` (s, default ``SPIN_WAIT_S``) before it blocks, see
    ``fruitninja.envs.vector``); totals and timings."""
    import numpy as np

    from fruitninja.envs.policies import make_policy
    from fruitninja.envs.vector import SPIN_WAIT_S, make_async_vector_env, pinned_cpus

    spin_wait_s = SPIN_WAIT_S if spin_wait_s is None else spin_wait_s
    probe = make_env()
    policies = [make_policy(policy_name, probe, seed + i) for i in range(processes)]
    period = probe.unwrapped.control_period_s
    probe.close()
    # Each batch of observations is read before the next step: no copy of it is needed.
    vector = make_async_vector_env(make_env, processes, pin_cpus=pin_cpus, spin_wait_s=spin_wait_s, copy=False)
    outcomes, returns, steps = [], [], 0
    env_time = policy_time = 0.0
    started = time.perf_counter()
    observations, infos = vector.reset(seed=seed)
    env_time += time.perf_counter() - started
    totals = np.zeros(processes)
    restarting = np.zeros(processes, dtype=bool)
    while len(outcomes) < episodes:
        started = time.perf_counter()
        actions = np.stack([
            np.zeros(vector.single_action_space.shape, np.float32) if restarting[i]
            else policies[i]({k: v[i] for k, v in observations.items()}, _sub_info(infos, i))
            for i in range(processes)])
        policy_time += time.perf_counter() - started
        started = time.perf_counter()
        observations, rewards, terminated, truncated, infos = vector.step(actions)
        env_time += time.perf_counter() - started
        steps += int(np.sum(~restarting))
        totals += np.where(restarting, 0.0, rewards)
        for i in np.flatnonzero(restarting):
            policies[i].reset()  # the step just reset sub-env i: a new episode starts
            totals[i] = 0.0
        done = (terminated | truncated) & ~restarting
        for i in np.flatnonzero(done):
            if len(outcomes) < episodes:
                outcomes.append(_sub_info(infos, i)["outcome"])
                returns.append(float(totals[i]))
        restarting = done
    vector.close()
    return {**_episode_totals(outcomes, returns), **_rates(steps, env_time, policy_time, period),
            "processes": processes, "env_cpu_time_s": None, "env_steps_per_cpu_s": None,
            "pinned_cpus": pinned_cpus(processes) if pin_cpus else [None] * processes, "spin_wait_s": spin_wait_s}


def _sub_info(infos: dict, index: int) -> dict:
    """Sub-env ``index``'s ``info`` from a vector env's batched infos (keys it did not set are left out)."""
    single = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        present = infos.get(f"_{key}")
        if present is not None and not present[index]:
            continue
        single[key] = _sub_info(value, index) if isinstance(value, dict) else value[index]
    return single


def _rates(steps: int, env_time: float, policy_time: float, period: float) -> dict:
    rate = steps / env_time if env_time > 0 else None
    return {"env_steps": steps, "env_wall_time_s": env_time, "env_steps_per_s": rate,
            "real_time_factor": None if rate is None else rate * period,
            "policy_ms_per_step": 1000.0 * policy_time / steps if steps else None, "control_period_s": period}


def round_ratios(runs: list[dict]) -> dict[int, list[float]]:
    """Per process count P > 1: each round's vector rate over the single-process rate of the same round (runs
    carry ``round``, 1 when absent); empty without single-process runs."""
    singles = {run.get("round", 1): run["env_steps_per_s"] for run in runs if run["processes"] == 1}
    ratios: dict[int, list[float]] = {}
    for run in runs:
        single = singles.get(run.get("round", 1))
        if run["processes"] > 1 and single:
            ratios.setdefault(run["processes"], []).append(run["env_steps_per_s"] / single)
    return ratios


def rounds_summary(runs: list[dict]) -> dict:
    """Medians over the rounds: per process count its env steps per second and × real time (median, lowest,
    highest), and per P > 1 the per-round ratios to the single process and their median."""
    by_count: dict[int, list[dict]] = {}
    for run in runs:
        by_count.setdefault(run["processes"], []).append(run)
    rates = {}
    for count, group in sorted(by_count.items()):
        steps = [run["env_steps_per_s"] for run in group]
        factors = [run["real_time_factor"] for run in group]
        rates[str(count)] = {"runs": len(group), "median_env_steps_per_s": statistics.median(steps),
                             "env_steps_per_s_range": [min(steps), max(steps)],
                             "median_real_time_factor": statistics.median(factors),
                             "real_time_factor_range": [min(factors), max(factors)]}
    ratios = {str(count): {"per_round": values, "median": statistics.median(values),
                           "range": [min(values), max(values)]}
              for count, values in sorted(round_ratios(runs).items())}
    return {"rates": rates, "ratios_to_single_process": ratios}


def format_runs(runs: list[dict], policy: str) -> str:
    """The terminal table, then each vector run's rate against the single-process one (of its round, and over
    the rounds when there are several)."""
    several = len({run.get("round", 1) for run in runs}) > 1
    header = (*(("round",) if several else ()), "policy", "processes", "episodes", "sliced", "bumped", "bombs hit",
              "limit episodes", "mean return", "env steps/s", "× real time", "steps/CPU s", "policy ms/step")
    rows = [header]
    for run in runs:
        rate = "-" if run["slice_rate"] is None else f"{100 * run['slice_rate']:.1f}%"
        rows.append((*((str(run.get("round", 1)),) if several else ()), policy, str(run["processes"]),
                     str(run["episodes"]),
                     f"{run['fruit_sliced']}/{run['fruit_launched']} ({rate})", str(run["bumped"]),
                     f"{run['bombs_hit']}/{run['bombs_launched']}", str(run["limit_violation_episodes"]),
                     f"{run['mean_return']:.3f}", f"{run['env_steps_per_s']:.0f}", f"{run['real_time_factor']:.1f}×",
                     "-" if run["env_steps_per_cpu_s"] is None else f"{run['env_steps_per_cpu_s']:.0f}",
                     f"{run['policy_ms_per_step']:.2f}"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)) for row in rows]
    lines.insert(1, "  ".join("-" * width for width in widths))
    ratios = round_ratios(runs)
    if not several:
        for count, (ratio,) in ratios.items():
            lines.append(f"AsyncVectorEnv on {count} processes: {ratio:.2f}× the single-process rate")
        return "\n".join(lines)
    summary = rounds_summary(runs)
    for count, rates in summary["rates"].items():
        low, high = rates["real_time_factor_range"]
        lines.append(f"{'one process' if count == '1' else f'{count} processes'} over {rates['runs']} runs: median "
                     f"{rates['median_env_steps_per_s']:.0f} steps/s, {rates['median_real_time_factor']:.1f}× real "
                     f"time ({low:.1f}–{high:.1f}×)")
    for count, ratio in summary["ratios_to_single_process"].items():
        low, high = ratio["range"]
        lines.append(f"AsyncVectorEnv on {count} processes: median {ratio['median']:.2f}× the single-process rate "
                     f"of the same round over {len(ratio['per_round'])} rounds ({low:.2f}–{high:.2f}×: "
                     f"{', '.join(f'{value:.2f}' for value in ratio['per_round'])})")
    return "\n".join(lines)


def check_registered_envs() -> list[dict]:
    """Gymnasium's ``check_env`` on every registered id and observation mode: one record each (``passed``,
    ``seconds``, ``error``, and the warnings it raised)."""
    import warnings

    import gymnasium
    from gymnasium.utils.env_checker import check_env

    from fruitninja.envs import ENV_SCENARIOS

    records = []
    for env_id in ENV_SCENARIOS:
        for observations in ("state", "rgbd", "state+rgbd"):
            started = time.perf_counter()
            error = None
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                try:
                    env = gymnasium.make(env_id, observations=observations)
                    check_env(env.unwrapped)
                    env.close()
                except Exception as exception:  # the checker's verdict, reported rather than raised
                    error = f"{type(exception).__name__}: {exception}"
            records.append({"env": env_id, "observations": observations, "passed": error is None,
                            "seconds": time.perf_counter() - started, "error": error,
                            "warnings": [str(w.message) for w in caught]})
    return records


def format_checks(records: list[dict]) -> str:
    """One line per id and observation mode, then the verdict."""
    lines = [f"{r['env']:<32} {r['observations']:<11} {'passed' if r['passed'] else 'FAILED: ' + r['error']}"
             f"  ({r['seconds']:.1f} s, {len(r['warnings'])} warnings)" for r in records]
    passed = sum(r["passed"] for r in records)
    lines.append(f"check_env passed for {passed} of {len(records)} registered ids × observation modes")
    return "\n".join(lines)


def _integer_option(text: str, option: str, low: int, high: int, accepted: str) -> int:
    """``text`` as an integer in [``low``, ``high``]; otherwise one line naming ``option`` and what it
    accepts (``accepted``), exit 2."""
    from fruitninja.bench.study import fail

    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not low <= value <= high:
        fail(f"{option} must be an integer in {accepted}, got {text!r}")
    return value


def _parse_processes(text: str) -> list[int]:
    try:
        counts = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        counts = []
    if not counts or any(not 1 <= c <= 64 for c in counts) or len(set(counts)) != len(counts):
        return []
    return counts


@click.command("env")
@click.option("--policy", type=click.Choice(POLICIES), default="planner", show_default=True,
              help="planner: play's planner (the scenario's planner.solver, kto) through the env's actions; random; "
                   "zero (the arm holds still).")
@click.option("--episodes", "episodes_text", default="20", show_default=True, help="Episodes per run.")
@click.option("--env", "env_id", default=DEFAULT_ENV, show_default=True,
              help="Registered id: fruitninja/FruitNinja-v0 or fruitninja/FruitNinjaArcade-v0.")
@click.option("--seed", "seed_text", default="0", show_default=True, help="Seed of the first episode.")
@click.option("--oracle/--perception", default=None,
              help="Observe the true flights (--oracle) or what the camera tracks (--perception); default: the "
                   "scenario's (perception).")
@click.option("--observations", default="state", show_default=True, help="state, rgbd or state+rgbd.")
@click.option("--processes", "processes_text", default="1", show_default=True,
              help="Comma-separated process counts, one run each: 1 is the env itself, P > 1 an AsyncVectorEnv of "
                   "P processes (e.g. 1,2 measures the ratio side by side).")
@click.option("--rounds", "rounds_text", default="1", show_default=True,
              help="Run every process count this many times, reversing their order every other round; each vector "
                   "run is set against the single-process run of its round, and the medians are printed.")
@click.option("--pin-cpus/--no-pin-cpus", default=True, show_default=True,
              help="Keep each AsyncVectorEnv process to one CPU (round robin over this process's CPUs).")
@click.option("--spin-wait-ms", "spin_wait_text", default=None, metavar="MS",
              help="How long (ms) each AsyncVectorEnv process polls its pipe for its next action, yielding its CPU "
                   "between polls, before it blocks; 0 blocks at once, as Gymnasium's own worker does. Default: 5 ms "
                   "(fruitninja.envs.vector.SPIN_WAIT_S).")
@click.option("--scenario", "scenario_file", type=click.Path(dir_okay=False), help=SCENARIO_HELP)
@click.option("--set", "overrides", multiple=True, metavar="YAML", help=SET_HELP)
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="Also write OUT/env_bench.json.")
@click.option("--check", is_flag=True,
              help="Instead: run Gymnasium's check_env on every registered id and observation mode.")
def command(policy, episodes_text, env_id, seed_text, oracle, observations, processes_text, rounds_text, pin_cpus,
            spin_wait_text, scenario_file, overrides, out_dir, check) -> None:
    """A baseline policy through the Gymnasium env: slice rate, bumps, bombs, limits, env steps per second.

    Prints one row per run (process count and round); with --out also writes OUT/env_bench.json. With --check, runs
    Gymnasium's environment checker on every registered id and observation mode instead (exit 1 if any fails).
    """
    from fruitninja.bench.study import fail

    if check:
        try:
            records = check_registered_envs()
        except ModuleNotFoundError as error:
            fail(f"bench env needs gymnasium ({error}): pip install 'fruitninja[gym]'")
        click.echo(format_checks(records))
        if not all(r["passed"] for r in records):
            sys.exit(1)
        return

    episodes = _integer_option(episodes_text, "--episodes", 1, 1_000_000, "[1, 1000000]")
    seed = _integer_option(seed_text, "--seed", 0, 2**63 - 1_000_001, "[0, 2^63 - 1000000)")
    processes = _parse_processes(processes_text)
    if not processes:
        fail(f"--processes must be distinct integers in [1, 64], comma-separated, got {processes_text!r}")
    rounds = _integer_option(rounds_text, "--rounds", 1, 100, "[1, 100]")
    spin_wait_ms = None
    if spin_wait_text is not None:
        try:
            spin_wait_ms = float(spin_wait_text)
        except ValueError:
            spin_wait_ms = -1.0
        if not 0.0 <= spin_wait_ms <= 100.0:
            fail(f"--spin-wait-ms must be a number of milliseconds in [0, 100], got {spin_wait_text!r}")
    try:
        import gymnasium

        import fruitninja.envs  # noqa: F401  (registers the ids)
        from fruitninja.envs import EnvConfigError
    except ModuleNotFoundError as error:
        fail(f"bench env needs gymnasium ({error}): pip install 'fruitninja[gym]'")
    from fruitninja.scenario import ScenarioError, load_scenario

    if env_id not in gymnasium.registry or not env_id.startswith("fruitninja/"):
        fail(f"--env must be one of fruitninja/FruitNinja-v0, fruitninja/FruitNinjaArcade-v0, got {env_id!r}")
    kwargs = {"observations": observations, "overrides": tuple(overrides)}
    if oracle is not None:
        kwargs["oracle"] = oracle
    try:
        if scenario_file is not None:
            base = gymnasium.spec(env_id).kwargs["scenario"]
            kwargs["scenario"] = load_scenario(filename=scenario_file, defaults=load_scenario(filename=base))
        make_env = functools.partial(gymnasium.make, env_id, **kwargs)
        make_env().close()
    except (ScenarioError, EnvConfigError) as error:
        fail(str(error))

    if out_dir:  # before the runs, which may take long: nothing is worth running into a folder that refuses
        from fruitninja.files import OutputPathError, check_writable_dir
        from fruitninja.validation import shown

        try:
            check_writable_dir(out_dir, ("env_bench.json",))
        except OutputPathError as error:
            fail(f"--out {shown(out_dir)} cannot hold env_bench.json: {error}")
    runs = []
    for round_index in range(rounds):
        # Reversed every other round, so that a machine speeding up or slowing down favours no process count.
        for count in (processes if round_index % 2 == 0 else processes[::-1]):
            if count == 1:
                run = run_single(make_env, policy, episodes, seed)
            else:
                run = run_vector(make_env, policy, episodes, seed, count, pin_cpus,
                                 None if spin_wait_ms is None else spin_wait_ms / 1000.0)
            runs.append({**run, "round": round_index + 1})
    click.echo(format_runs(runs, policy))
    if out_dir:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        document = {"env": env_id, "policy": policy, "seed": seed, "episodes": episodes, "oracle": oracle,
                    "observations": observations, "scenario": scenario_file, "overrides": list(overrides),
                    "pin_cpus": pin_cpus, "rounds": rounds, "runs": runs, **rounds_summary(runs)}
        atomic_write_text(out / "env_bench.json", json.dumps(document, indent=2) + "\n")
        click.echo(f"wrote {out / 'env_bench.json'}")
