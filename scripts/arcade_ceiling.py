"""An estimate of the most fruit one arm could slice in each episode of a wave scenario: how far the
planners are from what the iiwa 7 and the cutting rule allow at all.

    .venv/bin/python scripts/arcade_ceiling.py --scenario wave-3 --trials 50 --seed 0 --out ceiling-wave-3

For every fruit of an episode (its true flight, as the oracle knows it), cut states are solved every
``--time-step`` s of its flight by our planners' own cut-state solver (``planning.intercept``), near several
reference poses: home, the two poses that hold the katana where home does with its edge turned up, and
``--references`` random poses. A cut state counts when it cuts (edge first within the cutting rule's angle
less the planners' margin, fast enough). A chain of such cuts, one per fruit, is feasible when every joint,
on its own, can get from one cut state to the next in the time between them, accelerating and cruising at
the planning limits (bang-coast-bang), arriving at the next cut's speed exactly when it is due (a joint
that must be fast at both cuts covers ground quickly: to take longer over a short move it must brake and
come back, which the time may not allow); the first cut is reached from rest at ``--start-pose`` (home, the
paper's pose, by default; ``edge-up`` is where our planners rest and each episode starts the arm), starting
once the fruit has flown ``--seen-after`` s. The ceiling of an episode is the longest feasible chain.

It is optimistic in what it leaves out (torque limits, joints moving together, keeping clear of other fruit
and bombs, knowing a fruit's flight before it is seen) and pessimistic in what it samples (cut states on a
grid and near a few poses, with the planners' margins): an estimate, not a bound. A swing that cuts a
second fruit on its way (a swept cut) can beat it.

Writes ``OUT/ceiling.json`` (per episode: fruit launched, the ceiling, the chain) and prints one line per
scenario. Exit code 2 on bad options.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fruitninja.bench.arcade import episode_scenario
from fruitninja.cutting import cut_requirements
from fruitninja.files import OutputPathError, atomic_write_text, check_writable_dir
from fruitninja.launcher import plan_launches
from fruitninja.models import EDGE_UP_Q, REST_POSES
from fruitninja.planning.intercept import CUT_TIME_GRID_S, EDGE_ANGLE_MARGIN_DEG, CutStateSolver
from fruitninja.planning.motion import MotionLimits
from fruitninja.resources import shared_ninja_model
from fruitninja.scenario import scenario_from_options
from fruitninja.validation import ScenarioError

MIRROR_SIGNS = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
"""A pose times these signs is its mirror image through the arm's x–z plane (the iiwa's roll joints flip)."""

TURNED_UP_POSES = (np.array(EDGE_UP_Q), MIRROR_SIGNS * EDGE_UP_Q)
"""``models.EDGE_UP_Q`` and its mirror image (rad): the katana where home holds it, its edge turned up (home's
faces down): the configurations a cut of a falling fruit is nearest to."""

LATEST_CUT_MARGIN_S = 0.3
"""No cut is counted within this long (s) of the episode's end (the planners leave the swing time to finish)."""


@dataclass(frozen=True)
class CutOption:
    """A cut of fruit ``fruit_id`` at ``time_s`` (s) with the arm at ``q`` (rad) moving at ``qdot`` (rad/s)."""

    fruit_id: int
    time_s: float
    q: np.ndarray
    qdot: np.ndarray


def joint_move_times_s(dq: np.ndarray, v0: np.ndarray, v1: np.ndarray, v_limit: np.ndarray,
                       a_limit: np.ndarray) -> np.ndarray:
    """Least time (s) each joint needs to move ``dq`` (rad), from speed ``v0`` to ``v1`` (rad/s), within
    ``v_limit`` (rad/s) and ``a_limit`` (rad/s²): full acceleration one way then the other, cruising at the
    limit between when the peak would pass it. Arrays broadcast; inf where no such motion exists."""
    dq, v0, v1 = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (dq, v0, v1)))
    v_limit = np.broadcast_to(v_limit, dq.shape)
    a_limit = np.broadcast_to(a_limit, dq.shape)
    best = np.full(dq.shape, np.inf)
    for sign in (1.0, -1.0):
        d, s0, s1 = sign * dq, sign * v0, sign * v1
        peak_squared = a_limit * d + 0.5 * (s0**2 + s1**2)
        peak = np.sqrt(np.maximum(peak_squared, 0.0))
        valid = (peak_squared >= 0.0) & (peak >= np.maximum(s0, s1) - 1e-9)
        unlimited = (2.0 * peak - s0 - s1) / a_limit
        cruising = ((v_limit - s0) / a_limit + (v_limit - s1) / a_limit
                    + (d - (2.0 * v_limit**2 - s0**2 - s1**2) / (2.0 * a_limit)) / v_limit)
        time = np.where(peak <= v_limit, unlimited, cruising)
        best = np.where(valid, np.minimum(best, time), best)
    return best


def joint_moves_in(dq: np.ndarray, v0: np.ndarray, v1: np.ndarray, duration_s: np.ndarray, v_limit: np.ndarray,
                   a_limit: np.ndarray) -> np.ndarray:
    """Whether every joint (the last axis) can move ``dq`` (rad) from speed ``v0`` to ``v1`` (rad/s) in exactly
    ``duration_s`` (s; one per row) within ``v_limit`` (rad/s) and ``a_limit`` (rad/s²). Arrays broadcast.

    A joint's course of that duration that accelerates fully from ``v0`` to a cruise speed c, cruises, then
    accelerates fully to ``v1`` covers more the larger c is; the least and the largest c for which it fits
    (the cruise shrunk to nothing or c at the speed limit) bound what any course within the limits covers in
    that time. Least time alone (``joint_move_times_s``) is not enough: arriving later at a speed is not
    always possible."""
    dq, v0, v1 = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (dq, v0, v1)))
    T = np.asarray(duration_s, dtype=float)[..., None]
    lowest = np.maximum(-v_limit, 0.5 * (v0 + v1 - a_limit * T))
    highest = np.minimum(v_limit, 0.5 * (v0 + v1 + a_limit * T))

    def covered(c: np.ndarray) -> np.ndarray:
        ramp_in, ramp_out = np.abs(c - v0) / a_limit, np.abs(v1 - c) / a_limit
        return 0.5 * (v0 + c) * ramp_in + c * np.maximum(T - ramp_in - ramp_out, 0.0) + 0.5 * (c + v1) * ramp_out

    fits = ((lowest <= highest) & (np.abs(v0) <= v_limit + 1e-9) & (np.abs(v1) <= v_limit + 1e-9)
            & (dq >= covered(lowest) - 1e-9) & (dq <= covered(highest) + 1e-9))
    return np.all(fits, axis=-1) & (T[..., 0] > 0.0)


def cut_options(launches, solver: CutStateSolver, requirements, references, time_step_s: float,
                latest_s: float, seen_after_s: float) -> list[CutOption]:
    """Every cut state that cuts, for every fruit of ``launches``, every ``time_step_s`` (s) of its flight
    from ``seen_after_s`` after its launch to ``latest_s`` (sim time, s), near each of ``references``."""
    options = []
    for launch in launches:
        prediction = launch.prediction()
        requirement = requirements.for_prediction(prediction)
        times, _ = solver.score_cut_times(prediction, requirement, launch.launch_time_s + seen_after_s, latest_s)
        stride = max(1, round(time_step_s / CUT_TIME_GRID_S))
        for time_s in times[::stride]:
            for reference in references:
                cut = solver.solve(prediction, requirement, float(time_s), reference)
                if (cut is None or cut.normal_speed_mps < cut.required_normal_speed_mps
                        or cut.edge_angle_deg > requirement.max_edge_angle_deg - EDGE_ANGLE_MARGIN_DEG):
                    continue
                options.append(CutOption(launch.fruit_id, float(time_s), cut.q.copy(), cut.qdot.copy()))
    return sorted(options, key=lambda option: option.time_s)


def longest_chain(options: list[CutOption], start_q: np.ndarray, ready_s: dict[int, float],
                  limits: MotionLimits) -> list[CutOption]:
    """The longest chain of ``options`` (time-ordered), one per fruit, each reachable from the one before
    (``joint_moves_in`` the time between them) and the first from rest at
    ``start_q`` (rad) starting at its fruit's ``ready_s`` (sim time, s).

    Dynamic programming over (last cut, the fruit already cut whose options are still to come): a fruit whose
    last option has passed can no longer be cut twice, so it leaves the set, which stays small."""
    if not options:
        return []
    q = np.array([o.q for o in options])
    qdot = np.array([o.qdot for o in options])
    times = np.array([o.time_s for o in options])
    fruit = [o.fruit_id for o in options]
    last_time = {f: max(o.time_s for o in options if o.fruit_id == f) for f in set(fruit)}
    bit = {f: 1 << i for i, f in enumerate(sorted(set(fruit)))}

    def open_at(t: float) -> int:
        return sum(bit[f] for f, last in last_time.items() if last >= t)

    from_rest = np.max(joint_move_times_s(q - start_q, 0.0, qdot, limits.v_limit, limits.a_limit), axis=1)
    # best[k]: set of fruit already cut (those still open) -> (cuts so far, previous option, its set)
    best: list[dict[int, tuple[int, int, int]]] = [{} for _ in options]
    for k in range(len(options)):
        if times[k] - from_rest[k] >= ready_s[fruit[k]]:
            best[k][bit[fruit[k]] & open_at(times[k])] = (1, -1, 0)
    for j in range(1, len(options)):
        gaps = times[j] - times[:j]
        reachable = joint_moves_in(q[j] - q[:j], qdot[:j], qdot[j], gaps, limits.v_limit, limits.a_limit)
        mask_j = open_at(times[j])
        for k in np.flatnonzero(reachable):
            for cut, (count, _, _) in best[k].items():
                if cut & bit[fruit[j]]:
                    continue
                after = (cut | bit[fruit[j]]) & mask_j
                if after not in best[j] or best[j][after][0] < count + 1:
                    best[j][after] = (count + 1, int(k), cut)
    end, end_set, top = -1, 0, 0
    for k, states in enumerate(best):
        for cut, (count, _, _) in states.items():
            if count > top:
                end, end_set, top = k, cut, count
    chain = []
    while end >= 0:
        chain.append(options[end])
        _, end, end_set = best[end][end_set]
    return chain[::-1]


def episode_ceiling(scenario, ninja, solver, requirements, references, time_step_s: float,
                    seen_after_s: float, start_q: np.ndarray) -> dict:
    """The ceiling of one episode: fruit launched, the longest chain's length and its cuts; the arm starts
    at rest at ``start_q`` (rad)."""
    launches = [launch for launch in plan_launches(scenario, ninja.katana_pose(ninja.home_q).translation(),
                                                   scenario.sim.time_step_s) if not launch.is_bomb]
    options = cut_options(launches, solver, requirements, references, time_step_s,
                          scenario.sim.duration_s - LATEST_CUT_MARGIN_S, seen_after_s)
    ready = {launch.fruit_id: launch.launch_time_s + seen_after_s for launch in launches}
    chain = longest_chain(options, np.asarray(start_q, dtype=float), ready, solver.limits)
    return {"seed": scenario.seed, "fruit": len(launches), "ceiling": len(chain), "cut_options": len(options),
            "chain": [{"fruit_id": o.fruit_id, "time_s": round(o.time_s, 3)} for o in chain]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="wave-3,wave-5", help="comma-separated wave scenarios (built-in "
                        "names or YAML files); default: wave-3,wave-5")
    parser.add_argument("--trials", type=int, default=10, help="episodes per scenario, seeds S..S+N-1 (N ≥ 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed S of the first episode (S ≥ 0)")
    parser.add_argument("--references", type=int, default=8,
                        help="random reference poses besides home and the two turned-up ones, in [0, 64]")
    parser.add_argument("--time-step", type=float, default=0.02, help="cut times tried (s), in [0.01, 0.2]")
    parser.add_argument("--seen-after", type=float, default=0.1,
                        help="the arm may move for a fruit this long (s) after its launch, in [0, 1]")
    parser.add_argument("--start-pose", default="home", choices=tuple(REST_POSES),
                        help="where the arm rests at the start: home (the paper's pose; default) or edge-up "
                        "(where our planners rest and each episode starts the arm)")
    parser.add_argument("--out", default=None, help="folder for ceiling.json (default: print only)")
    args = parser.parse_args(argv)
    checks = [("--trials", args.trials >= 1, "at least 1"), ("--seed", args.seed >= 0, "at least 0"),
              ("--references", 0 <= args.references <= 64, "in [0, 64]"),
              ("--time-step", 0.01 <= args.time_step <= 0.2, "in [0.01, 0.2]"),
              ("--seen-after", 0.0 <= args.seen_after <= 1.0, "in [0, 1]")]
    for name, ok, accepted in checks:
        if not ok:
            print(f"arcade_ceiling: {name} must be {accepted}", file=sys.stderr)
            return 2
    try:
        scenarios = {name: scenario_from_options(name, (), oracle=True, replay=False)
                     for name in args.scenario.split(",") if name}
    except (ScenarioError, OSError) as error:
        print(f"arcade_ceiling: --scenario: {error}", file=sys.stderr)
        return 2
    if args.out:
        try:
            check_writable_dir(args.out, ("ceiling.json",))
        except OutputPathError as error:
            print(f"arcade_ceiling: --out: {error}", file=sys.stderr)
            return 2
    report = {"options": vars(args), "scenarios": {}}
    for name, base in scenarios.items():
        ninja = shared_ninja_model(base.sim.official_arm_model, base.sim.arm_limits)
        limits = MotionLimits.for_arm(ninja, base.planner.velocity_limit_fraction)
        solver = CutStateSolver(ninja, limits, base.planner.target_blade_speed_mps)
        requirements = cut_requirements(base)
        rng = np.random.default_rng(args.seed)
        references = [ninja.home_q, *TURNED_UP_POSES,
                      *(rng.uniform(0.7 * limits.q_lower, 0.7 * limits.q_upper) for _ in range(args.references))]
        episodes = [episode_ceiling(episode_scenario(base, args.seed + trial, base.planner.solver), ninja, solver,
                                    requirements, references, args.time_step, args.seen_after,
                                    REST_POSES[args.start_pose])
                    for trial in range(args.trials)]
        fruit = sum(e["fruit"] for e in episodes)
        ceiling = sum(e["ceiling"] for e in episodes)
        report["scenarios"][name] = {"fruit": fruit, "ceiling": ceiling,
                                     "share": ceiling / fruit if fruit else None, "episodes": episodes}
        share = f"{100.0 * ceiling / fruit:.0f}%" if fruit else "-"
        print(f"{name}: seeds {args.seed}-{args.seed + args.trials - 1}, from rest at {args.start_pose}: ceiling "
              f"about {ceiling} of {fruit} fruit ({share})", flush=True)
    if args.out:
        atomic_write_text(Path(args.out) / "ceiling.json", json.dumps(report, indent=1))
        print(f"wrote {Path(args.out) / 'ceiling.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
