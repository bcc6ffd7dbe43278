"""What an episode writes, read as a newcomer would: a summary, a reason per fruit not sliced, the swings that
ran marked among the plans, every plan's target named, floats rounded to what they mean, provenance, limit
checks in units; and the same command giving the same episode.json on any load."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

import fruitninja
from fruitninja.catalogue import object_spec
from fruitninja.episode import (
    WALL_CLOCK_FIELDS,
    EpisodeResult,
    FruitResult,
    _reason,
    rounded,
    run,
    without_wall_clock,
)
from fruitninja.launcher import Launch
from fruitninja.planning.types import CutEvent, PlannedCut, SkippedFruit, SwingPlan
from fruitninja.scenario import load_scenario, scenario_hash
from tests.conftest import oracle_scenario

# --- a real episode: three fruit, one sliced, two let go ----------------------------------------------------


@pytest.fixture(scope="module")
def three_fruit():
    scenario = oracle_scenario("seed: 8, fruit: {count: 3}, launch: {launch_time_s: [0.0, 1.5]},"
                               " sim: {duration_s: 5.0}")
    result = run(scenario)
    return scenario, result, result.to_json(command="fruitninja play --seed 8")


def test_episode_json_says_what_ran_and_how_to_rerun_it(three_fruit):
    scenario, _, document = three_fruit
    head = document["fruitninja"]
    assert head["version"] == fruitninja.__version__
    assert head["command"] == "fruitninja play --seed 8"
    assert head["scenario_hash"] == scenario_hash(scenario) and len(head["scenario_hash"]) == 12
    reloaded = load_scenario(text=json.dumps(document["scenario"]))
    assert scenario_hash(reloaded) == head["scenario_hash"], "the recorded scenario reruns the episode"
    assert head["wall_clock_fields"] == list(WALL_CLOCK_FIELDS)


def test_summary_and_score_agree_with_the_fruit(three_fruit):
    _, result, document = three_fruit
    score = document["score"]
    outcomes = [f["outcome"] for f in document["fruits"]]
    assert score["launched"] == 3 == len(outcomes)
    kinds = ("sliced", "bumped", "missed")
    assert tuple(score[kind] for kind in kinds) == tuple(outcomes.count(kind) for kind in kinds)
    assert document["summary"].startswith(f"score: sliced {score['sliced']} of 3 fruit")
    assert 0 < score["sliced"] < 3, "the fixed seed slices some fruit and lets others go"


def test_every_fruit_not_sliced_says_why(three_fruit):
    _, result, document = three_fruit
    by_index = document["plans"]
    for fruit in document["fruits"]:
        if fruit["outcome"] == "sliced":
            assert fruit["reason"] is None
            assert any(by_index[i]["executed"] for i in fruit["plans"]), "a sliced fruit's swing ran"
            continue
        assert fruit["reason"], fruit
        failed = [by_index[i] for i in fruit["plans"] if not by_index[i]["success"]]
        if failed and not any(by_index[i]["executed"] for i in fruit["plans"]):
            assert failed[-1]["message"] in fruit["reason"], "the failed plan's own message"


def test_plans_name_their_target_and_the_swings_that_ran(three_fruit):
    _, result, document = three_fruit
    ran = [p for p in document["plans"] if p["executed"]]
    # A swing runs when its plan succeeded; a plan that cuts nothing may still move the arm: a stop (brought
    # to rest when no cut is left), a dodge (out of the way of what is still in flight) or a move to a ready
    # pose (where a quick swing into a fruit still to come starts).
    assert ran and all(p["success"] or p["purpose"] in ("stop", "dodge", "ready") for p in ran), (
        "only successful plans, stops, dodges and moves to a ready pose run")
    assert len(ran) == len(result.swings)
    for plan in document["plans"]:
        assert plan["target"] == f"fruit {plan['fruit_id']}", plan
        assert plan["index"] == document["plans"].index(plan)
    for fruit in document["fruits"]:
        assert fruit["plans"] == [p["index"] for p in document["plans"] if p["target"] == f"fruit {fruit['id']}"]


def test_floats_are_rounded_to_what_they_mean(three_fruit):
    _, _, document = three_fruit

    def check(value, key):
        if isinstance(value, dict):
            for k, v in value.items():
                check(v, k)
        elif isinstance(value, list):
            for v in value:
                check(v, key)
        elif isinstance(value, float):
            decimals = {"_s": 6, "_m": 4, "_mps": 3, "_deg": 1, "_j": 4, "_kg": 4, "point": 4}
            for suffix, places in decimals.items():
                if key.endswith(suffix):
                    assert abs(value * 10**places - round(value * 10**places)) < 1e-6, (key, value)

    for section, value in document.items():
        if section != "scenario":
            check(value, section)
    launch = document["fruits"][0]["launch"]
    assert launch["time_s"] == round(launch["time_s"], 6)
    assert document["scenario"]["planner"]["period_s"] == 1.0 / 30.0, "the scenario is recorded exactly"


def test_rounding_rules():
    assert rounded({"time_s": 2.4290000000000003, "radius_m": 0.07500004, "speed_mps": 1.23456,
                    "angle_deg": 12.345, "other": 1.23456789, "x_s": math.nan, "n": 3}) == {
        "time_s": 2.429, "radius_m": 0.075, "speed_mps": 1.235, "angle_deg": 12.3, "other": 1.23457, "x_s": None,
        "n": 3}
    assert str(rounded({"z_m": -0.00001})["z_m"]) == "0.0"


def test_limit_violations_have_units_and_durations(three_fruit):
    scenario, result, document = three_fruit
    limits = document["motion"]["joint_limits"]
    assert limits["sample_period_s"] == scenario.sim.time_step_s
    assert limits["samples_checked"] == round(document["sim_time_s"] / scenario.sim.time_step_s) + 1
    for kind, count in result.limit_violations.items():
        assert limits["outside"][kind] == {"samples": count, "duration_s": round(count * scenario.sim.time_step_s, 6)}
    assert limits["kept"] == result.within_limits


def test_peak_speeds_say_which_point_they_measure(three_fruit):
    _, result, document = three_fruit
    motion = document["motion"]
    assert motion["peak_katana_origin_speed_mps"] == round(result.peak_katana_speed_mps, 3)
    assert motion["peak_blade_speed_mps"] == round(result.peak_blade_speed_mps, 3)
    # The blade reaches 0.65 m beyond the katana's origin: its tip moves faster whenever the arm turns.
    assert motion["peak_blade_speed_mps"] > 1.2 * motion["peak_katana_origin_speed_mps"]
    sliced = [f for f in document["fruits"] if f["outcome"] == "sliced"]
    assert all(f["blade_speed_mps"] <= motion["peak_blade_speed_mps"] + 1e-3 for f in sliced)


# --- reasons, built from synthetic outcomes (no simulation) ----------------------------------------------

def _launch(fruit_id: int, target_time_s: float = 1.5) -> Launch:
    return Launch(fruit_id=fruit_id, launch_time_s=0.0, position_W=np.array([1.0, 0.0, -3.0]),
                  velocity_W=np.array([0.0, 0.0, 9.0]), target_W=np.array([1.0, 0.0, 0.8]),
                  target_time_s=target_time_s, spec=object_spec("paper", fruit_id))


def _fruit(fruit_id: int, outcome: str = "missed", contacts=(), target_time_s: float = 1.5) -> FruitResult:
    return FruitResult(fruit_id=fruit_id, color="green", outcome=outcome, cut_time_s=None, blade_speed_mps=None,
                       launch=_launch(fruit_id, target_time_s), contacts=list(contacts))


def _plan(fruit_id: int | None, success: bool, message: str = "ok", start: float = 0.5, end: float = 1.5) -> SwingPlan:
    return SwingPlan(solver="ik", fruit_id=fruit_id or 0, success=success, solve_time_s=0.01, plan_time_s=0.3,
                     start_time_s=start, end_time_s=end, predicted_cut_time_s=1.2, message=message,
                     target_fruit_id=fruit_id, trajectory=object() if success else None)


def _planned_cut(track: int, target_fruit_id: int) -> PlannedCut:
    """A cut at 1.3 s of perception's track ``track``, which was the launched fruit ``target_fruit_id``."""
    return PlannedCut(fruit_id=track, time_s=1.3, point_W=np.zeros(3), blade_speed_mps=3.0, blade_normal_speed_mps=3.0,
                      normal_speed_mps=3.0, required_normal_speed_mps=1.0, blade_alone_ratio=2.0, edge_angle_deg=5.0,
                      cut_point_uncertainty_m=0.01, fits_tolerance=True, target_fruit_id=target_fruit_id)


def _contact(fruit_id: int, time_s: float, angle: float, margin: float) -> CutEvent:
    return CutEvent(fruit_id=fruit_id, time_s=time_s, point_W=np.zeros(3), blade_speed_mps=2.0,
                    relative_speed_mps=1.5, edge_angle_deg=angle, energy_margin_j=margin, outcome="bumped")


def _result(fruits, plans, swings, oracle: bool = True, end_s: float = 4.0) -> EpisodeResult:
    scenario = oracle_scenario("" if oracle else "perception: {oracle: false}")
    empty = (np.zeros(0), np.zeros(0))
    return EpisodeResult(scenario=scenario, fruits=fruits, plans=plans, sim_time_s=end_s, wall_time_s=1.0,
                         katana_speed_trace=empty, blade_speed_trace=empty,
                         limit_violations={"position": 0, "velocity": 0, "torque": 0}, swings=swings)


@pytest.mark.parametrize(("case", "expected"), [
    ("bumped off the edge by another's swing",
     "bumped by the swing planned for fruit 1 at t=1.000 s: the blade met it 80°"),
    ("bumped too slowly by its own swing",
     "bumped by its own swing at t=1.000 s: too slow to cut: 1.50 m/s against it, 0.40 J short"),
    ("bumped by the resting blade", "bumped by the blade at rest (no swing was running) at t=2.000 s"),
    ("its swing ran and missed",
     "its swing (planned at t=0.300 s to cut at 1.200 s) ran, but the blade never touched it"),
    ("its swing was stopped",
     "its swing (planned at t=0.300 s to cut at 1.200 s) was cut short at t=0.800 s: the plan at t=0.700 s "
     "brought the arm to rest: too little time left"),
    ("its swing ran past its cut, then was stopped",
     "its swing (planned at t=0.300 s to cut at 1.200 s) ran, but the blade never touched it"),
    ("its swing was given up for another fruit",
     "its swing (planned at t=0.300 s to cut at 1.200 s) was given up at t=0.800 s for fruit 1 (by the plan at "
     "t=0.700 s): left uncut: no order of swings reaches it as well as fruit 1"),
    ("its swing was given up for two tracks of another fruit",
     "(by the plan at t=0.700 s): left uncut: no order of swings reaches it as well as fruit 1, cut instead"),
    ("its swing was given up, then a plan for it stopped the arm",
     "its swing (planned at t=0.300 s to cut at 1.200 s) was given up at t=0.800 s for fruit 1 (by the plan at "
     "t=0.700 s)"),
    ("its swing was taken over by a dodge",
     "its swing (planned at t=0.300 s to cut at 1.200 s) was cut short at t=0.800 s: the plan at t=0.700 s "
     "moved the blade out of the way: fruit 1: too little time left"),
    ("its plan failed", "the plan at t=0.300 s failed: out of reach"),
    ("its plan failed for several fruit while another's swing carried on",
     "the plan at t=0.300 s failed: every swing to it would pass too close to fruit 1"),
    ("its plan was replaced", "was replaced by another plan before it started"),
    ("still in flight",
     "never planned for: still in flight when the episode ended at 4.00 s (it reaches the arm at 4.50 s)"),
    ("after the last cut",
     "never planned for: it reaches the arm at 3.90 s, after the last cut an episode allows (3.70 s"),
    ("busy, oracle", "never planned for: the arm was committed to other fruit's swings"),
    ("busy, camera", "the arm was committed to other fruit's swings, or no track of it reached the planner"),
])
def test_reason_says_why_a_fruit_was_not_sliced(case, expected):
    other_swing = _plan(1, True)
    if case == "bumped off the edge by another's swing":
        fruit, plans, swings = _fruit(0, "bumped", [_contact(0, 1.0, 80.0, 5.0)]), [other_swing], [other_swing]
    elif case == "bumped too slowly by its own swing":
        own = _plan(0, True)
        fruit, plans, swings = _fruit(0, "bumped", [_contact(0, 1.0, 10.0, -0.4)]), [own], [own]
    elif case == "bumped by the resting blade":
        fruit, plans, swings = _fruit(0, "bumped", [_contact(0, 2.0, 10.0, -0.4)]), [other_swing], [other_swing]
    elif case == "its swing ran and missed":
        own = _plan(0, True)
        fruit, plans, swings = _fruit(0), [own], [own]
    elif case == "its swing was stopped":
        own = _plan(0, True)
        stop = _plan(0, False, "too little time left", start=0.8, end=1.4)
        stop.plan_time_s, stop.purpose, stop.trajectory = 0.7, "stop", object()
        fruit, plans, swings = _fruit(0), [own, stop], [own, stop]
    elif case == "its swing ran past its cut, then was stopped":
        own = _plan(0, True)
        stop = _plan(0, False, "no cut time along its predicted path is within reach", start=1.3, end=1.6)
        stop.plan_time_s, stop.purpose, stop.trajectory = 1.25, "stop", object()
        fruit, plans, swings = _fruit(0), [own, stop], [own, stop]
    elif case in ("its swing was given up for another fruit", "its swing was given up for two tracks of another fruit"):
        own, other = _plan(0, True), _plan(1, True, start=0.8, end=1.6)
        other.plan_time_s = 0.7
        # The planner names perception's tracks (4 and 5 here, or fruit 1 tracked twice as 5 and 6); the reason
        # names the launched fruit, once.
        tracks = (5,) if case == "its swing was given up for another fruit" else (5, 6)
        other.cuts = [_planned_cut(track, target_fruit_id=1) for track in tracks]
        other.skipped = [SkippedFruit(fruit_id=4, reason="left uncut: no order of swings reaches it as well as "
                                      f"{' and '.join(f'fruit {t}' for t in tracks)}, cut instead", target_fruit_id=0)]
        fruit, plans, swings = _fruit(0), [own, other], [own, other]
    elif case == "its swing was given up, then a plan for it stopped the arm":
        own, other = _plan(0, True), _plan(1, True, start=0.8, end=1.6)
        other.plan_time_s = 0.7
        stop = _plan(0, False, "too little time left", start=1.05, end=1.4)
        stop.plan_time_s, stop.purpose, stop.trajectory = 1.0, "stop", object()
        fruit, plans, swings = _fruit(0), [own, other, stop], [own, other, stop]
    elif case == "its swing was taken over by a dodge":
        own, dodge = _plan(0, True), _plan(None, False, "fruit 1: too little time left", start=0.8, end=1.6)
        dodge.plan_time_s, dodge.purpose, dodge.trajectory = 0.7, "dodge", object()
        fruit, plans, swings = _fruit(0), [own, dodge], [own, dodge]
    elif case == "its plan failed":
        fruit, plans, swings = _fruit(0), [_plan(0, False, "out of reach")], []
    elif case == "its plan failed for several fruit while another's swing carried on":
        # The planner names perception's tracks (7 and 8 here); the reason names the launched fruit.
        failed = _plan(0, False, "the swing in progress carries on to cut fruit 8 at 1.500 s (the re-plan found "
                       "none: fruit 7: every swing to it would pass too close to fruit 8; fruit 9: too little "
                       "time left to swing to it)")
        failed.skipped = [SkippedFruit(fruit_id=7, reason="every swing to it would pass too close to fruit 8",
                                       target_fruit_id=0),
                          SkippedFruit(fruit_id=8, reason="too little time left to swing to it", target_fruit_id=1)]
        fruit, plans, swings = _fruit(0), [failed], []
    elif case == "its plan was replaced":
        fruit, plans, swings = _fruit(0), [_plan(0, True)], []
    elif case == "still in flight":
        fruit, plans, swings = _fruit(0, target_time_s=4.5), [], []
    elif case == "after the last cut":
        fruit, plans, swings = _fruit(0, target_time_s=3.9), [], []
    else:
        fruit, plans, swings = _fruit(0), [other_swing], [other_swing]
    result = _result([fruit, _fruit(1, "sliced")], plans, swings, oracle=case != "busy, camera")
    assert expected in _reason(fruit, result, latest_cut_s=3.7)


def test_a_fruit_out_of_reach_at_last_is_told_by_the_plan_that_last_left_it_for_another_reason():
    """A fruit's last plan often finds it out of reach: by then it has flown past. The reason adds what the
    latest plan before it said of that fruit when it left it uncut for another reason (a plan for other fruit
    gives one for each fruit it leaves), naming the launched fruit; a plan that planned a cut of it ends the
    look back, and a fruit never weighed keeps its reason as it was."""
    from fruitninja.planning.types import OUT_OF_REACH

    def weighing(at_s: float, reason: str) -> SwingPlan:
        plan = _plan(1, True)
        plan.plan_time_s = at_s
        plan.skipped = [SkippedFruit(fruit_id=4, reason=reason, target_fruit_id=0),
                        SkippedFruit(fruit_id=5, reason="too little time left to swing to it", target_fruit_id=1)]
        return plan

    busy = weighing(0.5, "every swing to it would pass too close to fruit 5")
    past = weighing(1.2, OUT_OF_REACH)
    failed = _plan(0, False, OUT_OF_REACH)
    failed.plan_time_s = 1.9
    failed.skipped = [SkippedFruit(fruit_id=4, reason=OUT_OF_REACH, target_fruit_id=0)]
    fruit = _fruit(0)
    result = _result([fruit, _fruit(1, "sliced")], [busy, past, failed], [])
    assert _reason(fruit, result, latest_cut_s=3.7) == (
        f"the plan at t=1.900 s failed: {OUT_OF_REACH}; at t=0.500 s: every swing to it would pass too close "
        "to fruit 1")

    # Never aimed at, but weighed: the camera did track it, and the plan that left it says why.
    result = _result([fruit, _fruit(1, "sliced")], [busy, past], [], oracle=False)
    assert _reason(fruit, result, latest_cut_s=3.7) == (
        "never planned for: the arm was committed to other fruit's swings; at t=0.500 s: every swing to it "
        "would pass too close to fruit 1")

    # A later plan planned a cut of it: what came before that no longer explains the miss.
    planned = weighing(0.8, OUT_OF_REACH)
    planned.cuts = [_planned_cut(4, target_fruit_id=0)]
    result = _result([fruit, _fruit(1, "sliced")], [busy, planned, past, failed], [])
    assert _reason(fruit, result, latest_cut_s=3.7) == f"the plan at t=1.900 s failed: {OUT_OF_REACH}"

    # Only ever out of reach, or never weighed at all: as before.
    result = _result([fruit, _fruit(1, "sliced")], [past, failed], [])
    assert _reason(fruit, result, latest_cut_s=3.7) == f"the plan at t=1.900 s failed: {OUT_OF_REACH}"
    result = _result([fruit, _fruit(1, "sliced")], [_plan(1, True)], [], oracle=False)
    assert _reason(fruit, result, latest_cut_s=3.7) == ("never planned for: the arm was committed to other fruit's "
                                                        "swings, or no track of it reached the planner")


def test_plan_targets_are_explained():
    sliced = _fruit(0, "sliced")
    sliced.cut_time_s = 0.2
    piece, phantom, whole, aimless = _plan(0, False), _plan(None, False), _plan(1, False), _plan(None, False)
    phantom.observed_point_W = np.array([5.0, 5.0, 5.0])  # seen where nothing flies
    result = _result([sliced, _fruit(1)], [piece, phantom, whole, aimless], [])
    assert result.plan_target(piece) == "piece of fruit 0 (cut at 0.200 s)"
    assert result.plan_target(phantom).startswith("phantom track: no launched object within 0.25 m")
    assert result.plan_target(aimless).startswith("no fruit"), "a stop with only bombs in view aims at none"
    assert result.plan_target(whole) == "fruit 1"
    assert _reason(sliced, result, 3.7) is None


# --- the same command, the same episode.json, on any load --------------------------------------------------

def _play(out, hash_seed: str, *extra: str) -> dict:
    environment = {**os.environ, "PYTHONHASHSEED": hash_seed}
    done = subprocess.run([sys.executable, "-m", "fruitninja.cli", "play", "--seed", "5", "--no-replay",
                           "--duration", "2.5", "--out", str(out), *extra], capture_output=True, text=True,
                          env=environment, timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads((out / "episode.json").read_text())


def test_same_command_same_episode_with_the_camera_on_a_loaded_machine(tmp_path):
    """Two runs of one command with the camera, the second with both cores kept busy by other processes and
    another hash seed (set and dict order): identical apart from the wall-clock fields."""
    quiet = _play(tmp_path / "quiet", "1")
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        loaded = _play(tmp_path / "loaded", "2")
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    assert quiet["plans"], "the camera saw the fruit and the planner planned"
    first, second = without_wall_clock(quiet), without_wall_clock(loaded)
    for document in (first, second):
        document["fruitninja"].pop("command")
        document["scenario"].pop("output_dir")
    assert first == second


def test_recording_the_replay_changes_nothing_the_camera_sees():
    """The replay's floor, pillar, launch zone and paths live in Meshcat only: with the camera, an episode
    recorded and one not recorded are the same episode (same detections, tracks, plans, cuts)."""
    text = "seed: 2, record_replay: {}, perception: {{oracle: false}}, sim: {{duration_s: 1.6}}"
    recorded = run(oracle_scenario(text.format("true")))
    plain = run(oracle_scenario(text.format("false")))
    assert recorded.replay_html is not None and plain.replay_html is None
    assert recorded.plans, "the camera saw the fruit"
    first, second = without_wall_clock(recorded.to_json()), without_wall_clock(plain.to_json())
    assert first["scenario"].pop("record_replay") != second["scenario"].pop("record_replay")
    assert first == second
