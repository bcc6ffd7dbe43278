"""The Gymnasium environment: API compliance, determinism, rewards, the arm's reference, baselines, bench env."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import warnings
from multiprocessing import Pipe
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from click.testing import CliRunner
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AsyncVectorEnv
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

import fruitninja.envs
from fruitninja.bench.env import round_ratios, rounds_summary
from fruitninja.cli import main
from fruitninja.envs import ENV_SCENARIOS, EnvConfig, EnvConfigError, FruitNinjaEnv
from fruitninja.envs.command import REFERENCE_LIMIT_MARGIN, JointReference
from fruitninja.envs.observations import OBJECT_FEATURES, prediction_from_record, prediction_record
from fruitninja.envs.policies import PlannerPolicy, make_policy
from fruitninja.envs.rewards import edge_to_path_distance, step_reward
from fruitninja.envs.vector import (
    SPIN_WAIT_S,
    PollingConnection,
    PollingWorker,
    available_cpus,
    make_async_vector_env,
    pinned_cpus,
)
from fruitninja.episode import run
from fruitninja.planning.registry import rest_q
from fruitninja.planning.types import FruitPrediction
from tests.conftest import oracle_scenario

V0 = "fruitninja/FruitNinja-v0"
ARCADE = "fruitninja/FruitNinjaArcade-v0"
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "train_policy.py"


def run_episode(env, policy, seed: int) -> tuple[float, dict, list[dict]]:
    """One episode: its return, last info and every observation."""
    observation, info = env.reset(seed=seed)
    policy.reset(env.unwrapped.scenario)
    total, observations = 0.0, [observation]
    while True:
        observation, reward, terminated, truncated, info = env.step(policy(observation, info))
        total += reward
        observations.append(observation)
        if terminated or truncated:
            return total, info, observations


@pytest.mark.parametrize("env_id, observations", [(V0, "state"), (V0, "rgbd"), (V0, "state+rgbd"),
                                                   (ARCADE, "state"), (ARCADE, "state+rgbd")])
def test_registered_envs_pass_gymnasiums_checker(env_id, observations):
    """(``fruitninja bench env --check`` runs the checker on every id and observation mode.)"""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(env_id, observations=observations)
        check_env(env.unwrapped)
        env.close()
    assert not [str(w.message) for w in caught if "gymnasium" in str(w.filename)]


def test_registered_ids_are_the_papers_fruit_and_the_arcade():
    assert set(ENV_SCENARIOS) == {V0, ARCADE}
    paper, arcade = (gym.make(env_id).unwrapped for env_id in (V0, ARCADE))
    assert paper.scenario.fruit.count == 1 and paper.scenario.waves.count == 0
    assert arcade.scenario.waves.count == 5 and arcade.scenario.launch.bomb_share > 0
    assert not paper.scenario.perception.oracle, "perception is the default source of predictions"
    for env in (paper, arcade):
        assert env.action_space.shape == (7,) and env.action_space.low.min() == -1.0
        assert env.observation_space["objects"].shape == (8, len(OBJECT_FEATURES))
        assert env.config.control_period_s == 0.02 and env.metadata["render_fps"] == 50


def test_any_scenario_and_set_text_configure_it():
    env = gym.make(V0, scenario="wave-3", overrides=["{sim: {duration_s: 2.5}}", "{seed: 9}"], oracle=True,
                   max_objects=3)
    scenario = env.unwrapped.scenario
    assert scenario.waves.count == 1 and scenario.sim.duration_s == 2.5 and scenario.perception.oracle
    assert env.observation_space["objects"].shape == (3, len(OBJECT_FEATURES))
    own = FruitNinjaEnv(scenario=oracle_scenario("fruit: {count: 2}"))
    assert own.scenario.fruit.count == 2 and not own.scenario.record_replay


@pytest.mark.parametrize("settings, field", [
    ({"control_period_s": 0.0105}, "control_period_s"),
    ({"observations": "depth"}, "observations"),
    ({"max_objects": 0}, "max_objects"),
    ({"bomb_penalty": -1.0}, "bomb_penalty"),
    ({"speed": 2}, "speed"),
    # the wrong kind of value, each once accepted or failing with another error
    ({"oracle": "yes"}, "oracle"),
    ({"bomb_ends_episode": 1}, "bomb_ends_episode"),
    ({"max_objects": 2.5}, "max_objects"),
    ({"slice_reward": "a"}, "slice_reward"),
    ({"control_period_s": "0.02"}, "control_period_s"),
    ({"shaping_horizon_s": None}, "shaping_horizon_s"),
    ({"render_size": (64.5, 80)}, "render_size"),
    ({"render_size": 5}, "render_size"),
])
def test_bad_settings_are_refused_naming_the_setting(settings, field):
    with pytest.raises(EnvConfigError, match=field):
        FruitNinjaEnv(scenario=oracle_scenario(), **settings)


def test_numpy_settings_are_taken_as_pythons_own():
    env = FruitNinjaEnv(scenario=oracle_scenario(), oracle=np.True_, max_objects=np.int64(3),
                        render_size=np.array([64, 80]), slice_reward=np.float32(2.0))
    assert env.config.oracle is True and type(env.config.max_objects) is int and env.config.render_size == (64, 80)
    assert type(env.config.slice_reward) is float
    assert env.observation_space["objects"].shape[0] == 3


def test_planner_policy_slices_the_fruit_play_slices_and_in_place_resets_are_exact():
    env = gym.make(V0, oracle=True)
    policy = make_policy("planner", env)
    assert isinstance(policy, PlannerPolicy)
    run_episode(env, policy, seed=3)
    episode = env.unwrapped.episode
    total, info, observations = run_episode(env, policy, seed=1)
    assert env.unwrapped.episode is episode, "same objects: the diagram is reused, not rebuilt"
    assert total == pytest.approx(1.0) and info["score"]["sliced"] == 1
    outcome = info["outcome"]
    assert outcome["score"]["sliced"] == 1 and outcome["motion"]["joint_limits"]["kept"]
    assert "wall_time_s" not in outcome and "real_time_factor" not in outcome
    assert outcome["scenario"]["seed"] == 1
    played = run(oracle_scenario("seed: 1")).fruits[0]
    assert played.sliced
    assert outcome["fruits"][0]["cut_time_s"] == pytest.approx(played.cut_time_s, abs=0.03)

    fresh = gym.make(V0, oracle=True)
    fresh_total, fresh_info, fresh_observations = run_episode(fresh, make_policy("planner", fresh), seed=1)
    assert fresh_total == total and fresh_info["outcome"] == outcome
    assert len(fresh_observations) == len(observations)
    for a, b in zip(observations, fresh_observations, strict=True):
        assert all(np.array_equal(a[key], b[key]) for key in a)


def test_a_bomb_on_the_blade_is_penalised_and_ends_the_round():
    env = gym.make(V0, oracle=True, overrides=["{launch: {bomb_share: 1.0}}"])
    total, info, observations = run_episode(env, make_policy("zero", env), seed=4)
    assert total == pytest.approx(-1.0) and info["bomb_hits"] == 1 and info["outcome"]["score"]["bombs_hit"] == 1
    assert info["outcome"]["bombs"][0]["outcome"] == "hit" and info["time_s"] < 1.0
    flagged = [o["objects"][0, OBJECT_FEATURES.index("bomb")] for o in observations if o["objects_mask"][0]]
    assert flagged and all(flag == 1.0 for flag in flagged)


def test_leaving_the_limits_costs_the_limit_penalty():
    config = EnvConfig(limit_penalty=0.25, bump_penalty=0.2)
    assert step_reward(config, [], True, None) == pytest.approx(-0.25)
    # From home, alternating joints flat out: the blade knocks the fruit, and the knock the arm.
    env = gym.make(V0, oracle=True, limit_penalty=0.25, overrides=["{planner: {rest_pose: home}}"])
    env.reset(seed=0)
    penalised = []
    for k in range(200):
        _, reward, terminated, truncated, info = env.step(np.where(np.arange(7) % 2 == k % 2, 1.0, -1.0))
        if info["limits_left"]:
            penalised.append(reward + 0.2 * info["bumped"])
        if terminated or truncated:
            break
    assert info["outcome"]["motion"]["joint_limits"]["outside"]["velocity"]["samples"] > 0
    assert info["score"]["limit_steps"] == len(penalised)
    assert penalised and all(reward == pytest.approx(-0.25) for reward in penalised)


def test_observations_hold_the_arm_the_blade_and_each_objects_prediction():
    env = gym.make(V0, oracle=True, shaping_per_m=2.0)
    observation, info = env.reset(seed=2)
    rest = rest_q(env.unwrapped.scenario.planner)
    assert np.allclose(observation["arm"][:7], rest, atol=1e-6) and np.allclose(observation["arm"][7:], 0.0, atol=1e-9)
    assert np.allclose(observation["arm_command"][:7], rest, atol=1e-6)
    assert np.isclose(np.linalg.norm(observation["blade"][3:6]), 1.0, atol=1e-5)
    for _ in range(20):
        observation, reward, *_, info = env.step(np.zeros(7))
    launch = env.unwrapped.episode.launches[0]
    p_W, v_W = launch.state_at(info["time_s"])
    row = observation["objects"][0]
    assert observation["objects_mask"].tolist() == [1] + [0] * 7 and not observation["objects"][1:].any()
    assert np.allclose(row[:3], p_W, atol=1e-4) and np.allclose(row[3:6], v_W, atol=1e-4)
    assert not row[6:12].any(), "the oracle is certain"
    assert row[12] == pytest.approx(0.075) and row[13] == 0.0
    assert reward < 0.0, "the shaped term measures how far the edge is from the fruit's path"
    (prediction,) = [prediction_from_record(r) for r in info["predictions"]]
    assert np.allclose(prediction.position_at(info["time_s"]), p_W)


def test_perception_observations_carry_the_trackers_uncertainty():
    env = gym.make(V0, overrides=["{sim: {duration_s: 1.0}}"])
    observation, _ = env.reset(seed=2)
    seen = []
    for _ in range(40):
        observation, *_ = env.step(np.zeros(7))
        if observation["objects_mask"][0]:
            seen.append(observation["objects"][0])
    assert seen, "the camera tracks the fruit within a second"
    assert all(row[6:12].min() > 0.0 for row in seen)


def test_edge_to_path_distance_measures_the_nearest_fruit_path():
    edge = np.array([[0.0, -0.5, 0.0], [0.0, 0.5, 0.0]])
    resting = dict(reference_time_s=0.0, velocity_W=np.array([0.0, 0.0, 9.81]))
    through = FruitPrediction(fruit_id=0, position_W=np.array([0.3, 0.0, 0.0]), **resting)
    beside = FruitPrediction(fruit_id=1, position_W=np.array([0.0, 1.5, 0.0]), **resting)
    bomb = FruitPrediction(fruit_id=2, position_W=np.zeros(3), is_bomb=True, **resting)
    assert edge_to_path_distance(edge, [beside], 0.0, 1.0) == pytest.approx(1.0)
    assert edge_to_path_distance(edge, [beside, through], 0.0, 1.0) == pytest.approx(0.3)
    assert edge_to_path_distance(edge, [bomb], 0.0, 1.0) is None
    assert prediction_from_record(prediction_record(through)).position_at(0.4) == pytest.approx(
        through.position_at(0.4))


def test_the_reference_keeps_the_velocity_acceleration_and_position_limits(ninja):
    builder = DiagramBuilder()
    reference = JointReference(ninja, 0.001)
    reference.add_to(builder)
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    previous_v = np.zeros(7)
    for k in range(1, 301):  # 6 s flat out towards the upper limits
        reference.apply(context, np.ones(7), 0.02)
        simulator.AdvanceTo(0.02 * k)
        q, v = reference.state(context)
        assert np.all(np.abs(v) <= ninja.v_max + 1e-9)
        assert np.all(np.abs(v - previous_v) <= reference.a_max * 0.02 + 1e-9)
        assert np.all(q <= ninja.q_upper - REFERENCE_LIMIT_MARGIN + 1e-9)
        previous_v = v
    assert np.allclose(q, ninja.q_upper - REFERENCE_LIMIT_MARGIN, atol=0.02) and np.allclose(v, 0.0, atol=0.05)


def test_render_returns_the_replay_cameras_rgb_frames():
    env = gym.make(V0, oracle=True, render_mode="rgb_array", render_size=(120, 160))
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10, "the arm is in view, not a blank sky"


def test_async_vector_env_runs_in_several_processes():
    vector = AsyncVectorEnv([lambda: gym.make(V0, oracle=True)] * 2)
    try:
        observations, _ = vector.reset(seed=5)
        assert observations["arm"].shape == (2, 14)
        for _ in range(5):
            observations, rewards, terminated, truncated, infos = vector.step(np.zeros((2, 7), np.float32))
        assert rewards.shape == (2,) and not terminated.any() and not truncated.any()
        assert np.allclose(infos["time_s"], 0.1)
        assert len(vector.processes) == 2 and all(process.is_alive() for process in vector.processes)
    finally:
        vector.close()


class CpuReportingEnv(gym.Env):
    """A trivial env that remembers the CPUs its process could run on when it was made."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self):
        self.cpus = sorted(os.sched_getaffinity(0))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), 0.0, False, False, {}


def test_pinned_cpus_go_round_robin_over_the_cpus_given():
    assert pinned_cpus(5, cpus=[3, 7]) == [3, 7, 3, 7, 3]
    assert pinned_cpus(2, cpus=[]) == [None, None]
    assert pinned_cpus(1) == available_cpus()[:1]
    with pytest.raises(ValueError, match="num_envs"):
        pinned_cpus(0)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(available_cpus()) < 2,
                    reason="needs a platform that pins processes and two CPUs")
def test_each_vector_sub_env_process_keeps_to_its_own_cpu():
    cpus = available_cpus()
    vector = make_async_vector_env(CpuReportingEnv, 2)
    try:
        assert [tuple(c) for c in vector.get_attr("cpus")] == [(cpu,) for cpu in cpus[:2]]
        # Gymnasium makes one env in the main process too, for its spaces: that process stays unpinned.
        assert available_cpus() == cpus
    finally:
        vector.close()
    unpinned = make_async_vector_env(CpuReportingEnv, 2, pin_cpus=False)
    try:
        assert all(tuple(c) == tuple(available_cpus()) for c in unpinned.get_attr("cpus"))
    finally:
        unpinned.close()


class CountingEnv(gym.Env):
    """A trivial env whose observation is the sum of the actions it was given since its reset."""

    observation_space = gym.spaces.Box(-100.0, 100.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.total = np.zeros(1, np.float32)
        return self.total.copy(), {}

    def step(self, action):
        self.total += np.asarray(action, np.float32)
        return self.total.copy(), float(self.total[0]), False, False, {"total": float(self.total[0])}


@pytest.mark.parametrize("spin_wait_s, send_after_s", [(0.5, 0.01), (0.001, 0.05)])
def test_a_polling_connection_receives_what_is_sent_during_its_spin_or_after_it(spin_wait_s, send_after_s):
    receiver, sender = Pipe(duplex=False)
    polling = PollingConnection(receiver, spin_wait_s)
    timer = threading.Timer(send_after_s, sender.send, args=(("step", 7),))
    started = time.perf_counter()
    timer.start()
    try:
        assert polling.recv() == ("step", 7)
    finally:
        timer.join()
    assert time.perf_counter() - started >= send_after_s
    assert polling.poll(0.0) is False  # the Connection's own methods pass through
    polling.close()
    assert receiver.closed


def test_a_vector_of_polling_sub_envs_steps_as_gymnasiums_own_does():
    polling = make_async_vector_env(CountingEnv, 2, spin_wait_s=0.005)
    blocking = make_async_vector_env(CountingEnv, 2, spin_wait_s=0.0)
    try:
        actions = np.array([[[0.5], [-0.25]], [[0.25], [1.0]], [[-1.0], [0.5]]], np.float32)
        results = []
        for vector in (polling, blocking):
            vector.reset(seed=3)
            results.append([vector.step(action) for action in actions])
        for (obs_p, reward_p, _, _, info_p), (obs_b, reward_b, _, _, info_b) in zip(*results, strict=True):
            np.testing.assert_array_equal(obs_p, obs_b)
            np.testing.assert_array_equal(reward_p, reward_b)
            np.testing.assert_array_equal(info_p["total"], info_b["total"])
        np.testing.assert_allclose(results[0][-1][0][:, 0], [-0.25, 1.25])
    finally:
        polling.close()
        blocking.close()
    with pytest.raises(ValueError, match="spin_wait_s"):
        make_async_vector_env(CountingEnv, 2, spin_wait_s=-0.001)


def test_the_vector_env_hands_its_processes_the_polling_worker_unless_told_otherwise(monkeypatch):
    made = []
    monkeypatch.setattr("fruitninja.envs.vector.AsyncVectorEnv", lambda env_fns, **kwargs: made.append(kwargs))
    make_async_vector_env(CountingEnv, 2, spin_wait_s=0.003)
    make_async_vector_env(CountingEnv, 2, spin_wait_s=0.0)
    own_worker = object()
    make_async_vector_env(CountingEnv, 2, worker=own_worker)
    assert isinstance(made[0]["worker"], PollingWorker) and made[0]["worker"].spin_wait_s == 0.003
    assert "worker" not in made[1]
    assert made[2]["worker"] is own_worker


def test_bench_env_reports_slice_rate_and_speed(tmp_path):
    result = CliRunner().invoke(main, ["bench", "env", "--policy", "random", "--episodes", "2", "--oracle",
                                       "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "× real time" in result.output and "random" in result.output
    (run_record,) = json.loads((tmp_path / "env_bench.json").read_text())["runs"]
    assert run_record["episodes"] == 2 and run_record["fruit_launched"] == 2 and run_record["env_steps"] > 0
    assert run_record["real_time_factor"] > 0.0


def test_bench_env_runs_a_vector_of_processes_pinned_to_cpus(tmp_path):
    result = CliRunner().invoke(main, ["bench", "env", "--policy", "zero", "--episodes", "2", "--oracle",
                                       "--processes", "2", "--spin-wait-ms", "2", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    (run_record,) = json.loads((tmp_path / "env_bench.json").read_text())["runs"]
    assert run_record["processes"] == 2 and run_record["episodes"] == 2 and run_record["env_steps"] > 0
    assert run_record["pinned_cpus"] == pinned_cpus(2)
    assert run_record["spin_wait_s"] == pytest.approx(0.002)


def test_bench_env_rounds_alternate_the_order_and_set_each_vector_run_against_its_own_round(tmp_path):
    result = CliRunner().invoke(main, ["bench", "env", "--policy", "zero", "--episodes", "1", "--oracle",
                                       "--processes", "1,2", "--rounds", "2", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    document = json.loads((tmp_path / "env_bench.json").read_text())
    assert document["rounds"] == 2
    assert [(run["round"], run["processes"]) for run in document["runs"]] == [(1, 1), (1, 2), (2, 2), (2, 1)]
    singles = {run["round"]: run["env_steps_per_s"] for run in document["runs"] if run["processes"] == 1}
    expected = [run["env_steps_per_s"] / singles[run["round"]] for run in document["runs"] if run["processes"] == 2]
    ratio = document["ratios_to_single_process"]["2"]
    assert ratio["per_round"] == pytest.approx(expected)
    assert ratio["median"] == pytest.approx(sum(expected) / 2)
    assert document["rates"]["1"]["runs"] == 2 and document["rates"]["2"]["runs"] == 2
    assert "median" in result.output and "over 2 rounds" in result.output


def test_round_ratios_pair_each_vector_run_with_the_single_process_of_its_round():
    runs = [{"round": 1, "processes": 1, "env_steps_per_s": 100.0, "real_time_factor": 2.0},
            {"round": 1, "processes": 2, "env_steps_per_s": 150.0, "real_time_factor": 3.0},
            {"round": 2, "processes": 2, "env_steps_per_s": 90.0, "real_time_factor": 1.8},
            {"round": 2, "processes": 1, "env_steps_per_s": 50.0, "real_time_factor": 1.0},
            {"round": 3, "processes": 2, "env_steps_per_s": 80.0, "real_time_factor": 1.6}]  # no single: left out
    assert round_ratios(runs) == {2: [1.5, 1.8]}
    summary = rounds_summary(runs)
    assert summary["ratios_to_single_process"]["2"]["median"] == pytest.approx(1.65)
    assert summary["rates"]["2"]["median_env_steps_per_s"] == 90.0
    assert summary["rates"]["1"]["real_time_factor_range"] == [1.0, 2.0]


def test_bench_env_refuses_an_output_folder_it_cannot_write_before_it_runs(tmp_path, monkeypatch):
    def no_run(*args, **kwargs):
        raise AssertionError("ran before the output folder was checked")

    monkeypatch.setattr("fruitninja.bench.env.run_single", no_run)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    result = CliRunner().invoke(main, ["bench", "env", "--policy", "zero", "--episodes", "1000", "--oracle",
                                       "--out", str(blocker / "out")])
    assert result.exit_code == 2 and "--out" in result.output and "cannot hold" in result.output
    assert not (blocker / "out").exists()


@pytest.mark.parametrize("arguments, field", [
    (["--episodes", "0"], "--episodes"),
    (["--rounds", "0"], "--rounds"),
    (["--rounds", "two"], "--rounds"),
    (["--processes", "1,x"], "--processes"),
    (["--processes", "2", "--spin-wait-ms", "-1"], "--spin-wait-ms"),
    (["--env", "CartPole-v1"], "--env"),
    (["--set", "{fruit: {count: 0}}"], "fruit.count"),
])
def test_bench_env_refuses_bad_input_with_exit_2(arguments, field):
    result = CliRunner().invoke(main, ["bench", "env", "--policy", "zero", *arguments])
    assert result.exit_code == 2 and field in result.output


def test_example_trains_a_small_policy_without_a_deep_learning_library():
    completed = subprocess.run([sys.executable, str(EXAMPLE), "--library", "numpy", "--iterations", "1",
                                "--population", "2", "--episodes", "1"], capture_output=True, text=True,
                               timeout=300)
    assert completed.returncode == 0, completed.stderr
    assert "iteration 1" in completed.stdout and "best mean return" in completed.stdout


def test_importing_registers_the_ids():
    fruitninja.envs.register_envs()  # idempotent
    assert V0 in gym.registry and ARCADE in gym.registry


def test_the_arm_and_its_reference_start_where_the_scenario_rests_them():
    """With ``planner.rest_pose: edge-up`` the env's arm and the reference actions move it from both start at
    that pose, at rest: a zero action holds it there."""
    from fruitninja.models import EDGE_UP_Q

    env = FruitNinjaEnv(scenario=oracle_scenario("planner: {rest_pose: edge-up}"))
    observation, _ = env.reset(seed=0)
    assert np.allclose(observation["arm"][:7], EDGE_UP_Q, atol=1e-6) and np.allclose(observation["arm"][7:], 0.0)
    assert np.allclose(observation["arm_command"][:7], EDGE_UP_Q, atol=1e-6)
    for _ in range(5):
        observation, *_ = env.step(np.zeros(7))
    assert np.allclose(observation["arm"][:7], EDGE_UP_Q, atol=1e-3)
    env.close()


def test_the_bench_help_states_the_default_spin_wait():
    text = " ".join(CliRunner().invoke(main, ["bench", "env", "--help"]).output.split())
    assert f"Default: {1000 * SPIN_WAIT_S:g} ms" in text
