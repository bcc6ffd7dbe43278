"""The command line: `fruitninja play`, `--help`, and every bad input refused in one line with exit code 2.

Most cases run in-process (click's runner: no interpreter start-up per case); a few go through a real
process to check what a shell sees.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from click.testing import CliRunner

from fruitninja.cli import main

CLI = [sys.executable, "-m", "fruitninja.cli"]


def fruitninja(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def invoke(*args: str):
    """Run the CLI in-process; returns click's result (exit_code, stdout, stderr)."""
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def assert_refused(result, *names: str) -> str:
    """Exit code 2, nothing on stdout, one line on stderr in the house format naming each of ``names``."""
    assert result.exit_code == 2, (result.exit_code, result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("fruitninja: error: "), lines[0]
    for name in names:
        assert name in lines[0], (name, lines[0])
    assert "Traceback" not in result.stderr and not result.stdout.strip()
    return lines[0]


def test_play_prints_a_readable_report_and_writes_episode_json(tmp_path):
    out = tmp_path / "out"
    # Seed 0: an episode within the joint limits (the report's wording for limits left differs).
    done = fruitninja("play", "--oracle", "--no-replay", "--solver", "ik", "--seed", "0", "--out", str(out))
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("episode: seed 0, planner ik, planning from the fruit's true flights")
    header = lines[1]
    for column in ("fruit", "outcome", "cut at [s]", "blade speed at the cut [m/s]", "plans for it (ok of made)",
                   "its swing ran"):
        assert column in header
    assert any(line.startswith("score: sliced") for line in lines)
    assert any(line.startswith("arm: the blade peaked at") and "samples (1 ms apart)" in line for line in lines)
    assert "{" not in done.stdout, "no Python dict printed"
    document = json.loads((out / "episode.json").read_text())
    assert document["scenario"]["seed"] == 0 and document["plans"][0]["solver"] == "ik"
    assert document["fruitninja"]["command"].startswith("fruitninja play --oracle --no-replay --solver ik")
    assert not (out / "episode.html").exists()


def test_help_explains_every_option():
    done = invoke("play", "--help")
    assert done.exit_code == 0
    for option in ("--scenario", "--set", "--solver", "--seed", "--fruits", "--duration", "--oracle",
                   "--replay", "--out"):
        assert option in done.stdout


# --- every bad input of the issue: one line naming what is wrong, exit 2, nothing written --------------

@pytest.mark.parametrize(("args", "names"), [
    (["--set", "{fruit: {diameter_m: -0.1}}"], ["fruit.diameter_m", "[0.02, 0.5]"]),
    (["--set", "{planner: {solver: magic}}"], ["planner.solver", "kto"]),
    (["--set", "{launch: {target_offset_y_m: [1.8, 2.0]}}"], ["launch.target_offset"]),
    (["--set", "{fruit: {weight: 3}}"], ["fruit.weight"]),
    (["--set", "{fruit: {count: two}}"], ["fruit.count", "an integer"]),
    (["--fruits", "0"], ["fruit.count", "[1, 60]"]),
    # types at every nesting level
    (["--set", "{fruit: 5}"], ["fruit", "mapping"]),
    (["--set", "{fruit: {colors: red}}"], ["fruit.colors", "list"]),
    (["--set", "{cameras: [{position_W: [0.9, zero, 5]}]}"], ["cameras[0].position_W[1]", "a number"]),
    (["--set", "[1, 2]"], ["--set", "mapping"]),
    # YAML errors in --set: an unclosed flow mapping, tab indentation, an empty text
    (["--set", "{fruit: {count: 3}"], ["--set", "YAML syntax error", "line 1"]),
    (["--set", "fruit:\n\tcount: 3"], ["--set", "YAML syntax error", "tabs"]),
    (["--set", ""], ["--set", "no YAML mapping"]),
    # non-finite numbers anywhere
    (["--set", "{cameras: [{position_W: [.nan, 0.0, 5.0]}]}"], ["cameras[0].position_W[0]", "finite"]),
    (["--set", "{cameras: [{rpy_deg: [180, .nan, 90]}]}"], ["cameras[0].rpy_deg[1]", "finite"]),
    (["--set", "{perception: {robot_hues_deg: [.nan]}}"], ["perception.robot_hues_deg[0]", "finite"]),
    (["--set", "{cameras: [{depth_range_m: [0.3, .inf]}]}"], ["cameras[0].depth_range_m[1]", "finite"]),
    (["--set", "{planner: {latency_s: .nan}}"], ["planner.latency_s", "finite"]),
    (["--duration", "nan"], ["sim.duration_s", "finite"]),
    # physically absurd gains and sizes
    (["--set", "{controller: {kp: [1e300, 800, 600, 600, 400, 200, 200]}}"], ["controller.kp", "[0, 10000]"]),
    (["--set", "{controller: {kd: [60, 60, 45, 45, 30, 15]}}"], ["controller.kd", "7 numbers"]),
    (["--set", "{cameras: [{width: 100000}]}"], ["cameras[0].width", "[16, 4096]"]),
    (["--set", "{cameras: [{depth_range_m: [5, 1]}]}"], ["cameras[0].depth_range_m", "lo < hi"]),
    # fruit launched after the episode's end (a volley, waves, a launch rounded onto the end)
    (["--set", "{launch: {launch_time_s: [0, 5]}}"], ["launch.launch_time_s", "episode's end"]),
    (["--set", "{launch: {launch_time_s: [0, 3.9996]}}"], ["launch.launch_time_s", "episode's end"]),
    (["--set", "{waves: {count: 2, spread_s: 1, pause_s: 1}, sim: {duration_s: 2.5}}"], ["waves", "sim.duration_s"]),
])
def test_bad_scenario_is_one_line_and_exit_2(tmp_path, args, names):
    out = tmp_path / "never"
    assert_refused(invoke("play", "--out", str(out), *args), *names)
    assert not out.exists(), "nothing is written for a bad scenario"


def test_bad_scenario_files_are_one_line_and_exit_2(tmp_path):
    out = tmp_path / "never"
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    unclosed = tmp_path / "unclosed.yaml"
    unclosed.write_text("fruit: {count: 3\nseed: 2\n")
    tabs = tmp_path / "tabs.yaml"
    tabs.write_text("fruit:\n\tcount: 3\n")
    nul = tmp_path / "nul.yaml"
    nul.write_bytes(b"seed: 1\x00\n")
    cases = [
        (binary, ["binary.yaml", "not UTF-8"]),
        (unclosed, ["unclosed.yaml", "YAML syntax error", "line 2"]),
        (tabs, ["tabs.yaml", "YAML syntax error", "line 2", "tabs"]),
        (nul, ["nul.yaml", "YAML syntax error"]),
        ("/dev/null", ["/dev/null", "not a regular file"]),
        (tmp_path, [tmp_path.name, "not a regular file"]),
        (tmp_path / "nope.yaml", ["nope.yaml", "does not exist", "built-in"]),
        ("x" * 5000, ["scenario file", "cannot be used"]),
    ]
    for path, names in cases:
        assert_refused(invoke("play", "--out", str(out), "--scenario", str(path)), *names)
    assert not out.exists()


def test_a_folder_named_like_a_built_in_scenario_does_not_hide_it(tmp_path, monkeypatch):
    """A study's output folder in the working directory (``--out bombs``) named like a built-in scenario:
    ``--scenario bombs`` still means the built-in, as it did before the folder was made."""
    from fruitninja.scenario import builtin_scenarios, resolve_scenario_file

    monkeypatch.chdir(tmp_path)
    (tmp_path / "bombs").mkdir()
    assert resolve_scenario_file("bombs") == builtin_scenarios()["bombs"][0]
    assert invoke("scenario", "--scenario", "bombs").stdout == invoke("scenario", "--scenario",
                                                                     str(builtin_scenarios()["bombs"][0])).stdout


def test_an_empty_scenario_file_changes_nothing(tmp_path):
    empty = tmp_path / "empty.yaml"
    empty.write_text("# a scenario that keeps every default\n")
    done = invoke("scenario", "--scenario", str(empty))
    assert done.exit_code == 0 and done.stdout == invoke("scenario").stdout


@pytest.mark.parametrize("out", ["/proc/fruitninja-out", "/sys/fruitninja-out", "x" * 5000,
                                 "/dev/null/out", "y" * 300])
def test_unwritable_output_folder_is_refused_before_simulating(out):
    message = assert_refused(invoke("play", "--oracle", "--out", out), "output_dir (--out)", "cannot hold the results")
    assert "scenario" not in message


def test_output_folder_that_is_a_file_is_refused(tmp_path):
    a_file = tmp_path / "taken"
    a_file.write_text("not a folder")
    assert_refused(invoke("play", "--oracle", "--out", str(a_file)), "output_dir", "a file, not a folder")
    (tmp_path / "dir" / "episode.json").mkdir(parents=True)
    assert_refused(invoke("play", "--oracle", "--out", str(tmp_path / "dir")), "episode.json", "is a folder")


def test_official_arm_model_offline_is_one_line(tmp_path):
    done = fruitninja("play", "--oracle", "--no-replay", "--out", str(tmp_path / "out"),
                      "--set", "{sim: {official_arm_model: true}}")
    if done.returncode == 0:
        pytest.skip("this machine reaches the internet: the official model was fetched and the episode ran")
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert done.stderr.startswith("fruitninja: error: sim.official_arm_model: true needs")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("args", "names"), [
    (["play", "--bogus"], ["--bogus", "play --help"]),
    (["play", "--seed", "abc"], ["--seed", "abc"]),
    (["play", "--fruits", "1e3"], ["--fruits", "1e3"]),
    (["play", "--solver", "magic"], ["--solver", "magic"]),
    (["play", "--set"], ["--set", "requires an argument"]),
    (["play", "extra"], ["unexpected extra argument"]),
    (["fly"], ["fly"]),
    (["scenario", "--list", "--nope"], ["--nope"]),
])
def test_usage_errors_are_one_line_and_exit_2(args, names):
    assert_refused(invoke(*args), *names)


def test_no_command_prints_the_help():
    for args in ([], ["bench"]):
        done = invoke(*args)
        assert done.exit_code == 0 and done.stdout.startswith("Usage: ") and "Commands:" in done.stdout


def test_usage_error_through_a_real_process_is_one_line():
    done = fruitninja("play", "--seed", "abc")
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and done.stdout == ""
    assert done.stderr.startswith("fruitninja: error: Invalid value for '--seed'")


def test_launch_at_the_least_vertical_speed_flies(tmp_path):
    """The seed and setting that once crashed the launcher (a discriminant rounded below zero)."""
    done = invoke("play", "--oracle", "--seed", "6", "--no-replay", "--out", str(tmp_path),
                  "--set", "{launch: {extra_vertical_speed_mps: [0.0, 0.0]}}")
    assert done.exit_code == 0, done.stderr
    assert json.loads((tmp_path / "episode.json").read_text())["score"]["launched"] == 1


# --- fruitninja scenario ------------------------------------------------------------------------------

def test_scenario_file_is_layered_and_printed(tmp_path):
    path = tmp_path / "my.yaml"
    path.write_text("seed: 9\nfruit:\n  count: 2\n")
    done = invoke("scenario", "--scenario", str(path), "--set", "{sim: {duration_s: 6}}")
    assert done.exit_code == 0, done.stderr
    assert "seed: 9" in done.stdout and "count: 2" in done.stdout and "duration_s: 6" in done.stdout


def test_scenario_prints_every_setting_and_what_it_accepts():
    from fruitninja.scenario import Scenario, accepted_values, load_scenario

    printed = invoke("scenario")
    assert printed.exit_code == 0
    assert load_scenario(text=printed.stdout) == Scenario(), "the printout loads back to the defaults"
    assert "latency_s: 0.05" in printed.stdout and "diameter_m: null" in printed.stdout
    ranges = invoke("scenario", "--ranges").stdout.splitlines()
    assert len(ranges) == len(accepted_values())
    kp = next(line for line in ranges if line.startswith("controller.kp "))
    assert "7 numbers in [0, 10000]" in kp
