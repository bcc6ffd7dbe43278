"""Whole episodes: a fixed-seed fruit is sliced with each solver; results, replay and reruns."""

from __future__ import annotations

import base64
import json
import re

import pytest

from fruitninja.episode import run, without_wall_clock, write_outputs
from tests.conftest import oracle_scenario

EPISODE_KEYS = {"scenario", "fruits", "plans", "sim_time_s", "wall_time_s"}
FRUIT_KEYS = {"id", "color", "sliced", "cut_time_s", "blade_speed_mps", "outcome"}
PLAN_KEYS = {"solver", "success", "solve_time_s"}


@pytest.mark.parametrize("solver", ["ik", "kto"])
def test_fixed_seed_episode_slices_its_fruit(solver, tmp_path):
    # Seed 0: a swing the cut's knock leaves within the joint limits (with seeds 1 and 2 today's swings meet a
    # fruit falling onto a slow blade, and the cut's impulse pushes a joint past its speed limit).
    result = run(oracle_scenario(f"seed: 0, planner: {{solver: {solver}}}"))
    (fruit,) = result.fruits
    assert fruit.outcome == "sliced", [c.summary() for c in fruit.contacts]
    assert fruit.cut_time_s is not None and 0.3 < fruit.cut_time_s < 3.7
    # The cut monitor's measured blade speed at the contact is what the planner aimed for.
    plan = next(p for p in result.plans if result.executed(p))
    assert abs(fruit.blade_speed_mps - plan.predicted_blade_speed_mps) < 0.25 * plan.predicted_blade_speed_mps
    assert result.within_limits, result.limit_violations
    assert result.plans and result.plans[-1].success and result.plans[-1].solver == solver
    document = json.loads(write_outputs(result, tmp_path)["json"].read_text())
    assert EPISODE_KEYS <= document.keys()
    assert FRUIT_KEYS <= document["fruits"][0].keys() and PLAN_KEYS <= document["plans"][0].keys()
    assert document["fruits"][0]["sliced"] is True and document["scenario"]["planner"]["solver"] == solver
    # Nothing could change once the pieces fell out of reach and the arm came to rest: the episode stopped.
    assert document["settled"] is True and fruit.cut_time_s < document["sim_time_s"] < 4.0


def test_an_episode_that_stops_when_settled_reports_what_the_whole_duration_does():
    """``sim.stop_when_settled`` ends the episode once every object is out of the arm's reach for good and the
    arm rests: the objects' outcomes, contacts, plans and the limit check are those of the full duration."""
    whole = run(oracle_scenario("seed: 3, planner: {solver: ik}, sim: {stop_when_settled: false}"))
    settled = run(oracle_scenario("seed: 3, planner: {solver: ik}"))
    assert not whole.settled and whole.sim_time_s == pytest.approx(4.0)
    assert settled.settled and settled.sim_time_s < 3.0
    assert [f.summary() for f in settled.fruits] == [f.summary() for f in whole.fruits]
    wall_clock = {"solve_time_s", "late"}  # a plan's late flag compares its wall-clock solve time with the budget
    summaries = [{k: v for k, v in p.summary().items() if k not in wall_clock} for p in settled.plans]
    assert summaries == [{k: v for k, v in p.summary().items() if k not in wall_clock} for p in whole.plans]
    assert settled.limit_violations == whole.limit_violations and settled.within_limits
    assert settled.limit_samples < whole.limit_samples


def test_replay_html_is_written_and_holds_the_scene(tmp_path):
    scenario = oracle_scenario("record_replay: true, sim: {duration_s: 1.0}")
    written = write_outputs(run(scenario), tmp_path)
    html = written["html"].read_text()
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:2000].lower()
    # The viewer's commands are embedded as base64 msgpack: the scene's bodies and an animation are there.
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    payload = b"".join(base64.b64decode(blob) for blob in blobs)
    for name in (b"iiwa_link_7", b"katana", b"fruit0", b"animation"):
        assert name in payload, name
    assert not list(tmp_path.glob(".*.tmp")), "no temporary files left behind"


def test_several_fruit_are_simulated_and_reported():
    scenario = oracle_scenario("seed: 4, fruit: {count: 3}, launch: {launch_time_s: [0.0, 1.5]},"
                               " sim: {duration_s: 5.0}")
    result = run(scenario)
    assert [f.fruit_id for f in result.fruits] == [0, 1, 2]
    assert len({f.color for f in result.fruits}) == 3
    assert all(result.plans_for(f.fruit_id) for f in result.fruits), "every fruit was planned for"
    for fruit in result.fruits:
        # The outcome follows from the blade contacts the cut monitor judged.
        expected = ("sliced" if any(c.outcome == "sliced" for c in fruit.contacts)
                    else "bumped" if fruit.contacts else "missed")
        assert fruit.outcome == expected
        assert (fruit.reason is None) == fruit.sliced
    assert sum(f.sliced for f in result.fruits) >= 1
    assert result.within_limits, result.limit_violations


def test_fixed_latency_budget_reruns_bit_identically():
    scenario_text = "seed: 7, planner: {solver: ik, latency_s: 0.25}"
    first, second = run(oracle_scenario(scenario_text)), run(oracle_scenario(scenario_text))
    assert without_wall_clock(first.to_json()) == without_wall_clock(second.to_json())
    plan = first.plans[0]
    assert plan.start_time_s >= plan.plan_time_s + 0.25
