"""The command line: `fruitninja play`, `--help`, and clear errors with exit code 2 for bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

CLI = [sys.executable, "-m", "fruitninja.cli"]


def fruitninja(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_play_prints_the_table_and_writes_episode_json(tmp_path):
    out = tmp_path / "out"
    done = fruitninja("play", "--oracle", "--no-replay", "--solver", "ik", "--seed", "2", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "fruit" in done.stdout and "outcome" in done.stdout and "ik" in done.stdout
    document = json.loads((out / "episode.json").read_text())
    assert document["scenario"]["seed"] == 2 and document["plans"][0]["solver"] == "ik"
    assert not (out / "episode.html").exists()


@pytest.mark.parametrize(("args", "field"), [
    (["--set", "{fruit: {diameter_m: -0.1}}"], "fruit.diameter_m"),
    (["--set", "{planner: {solver: magic}}"], "planner.solver"),
    (["--set", "{launch: {target_offset_y_m: [1.8, 2.0]}}"], "launch.target_offset"),
    (["--set", "{fruit: {weight: 3}}"], "weight"),
    (["--set", "{fruit: {count: two}}"], "count"),
    (["--fruits", "0"], "fruit.count"),
])
def test_bad_scenario_is_one_clear_line_and_exit_2(tmp_path, args, field):
    out = tmp_path / "never"
    done = fruitninja("play", "--out", str(out), *args)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], done.stderr
    assert not out.exists(), "nothing is written for a bad scenario"


def test_scenario_file_is_layered_and_printed(tmp_path):
    path = tmp_path / "my.yaml"
    path.write_text("seed: 9\nfruit:\n  count: 2\n")
    done = fruitninja("scenario", "--scenario", str(path), "--set", "{sim: {duration_s: 6}}")
    assert done.returncode == 0, done.stderr
    assert "seed: 9" in done.stdout and "count: 2" in done.stdout and "duration_s: 6" in done.stdout
    missing = fruitninja("scenario", "--scenario", str(tmp_path / "nope.yaml"))
    assert missing.returncode == 2 and "does not exist" in missing.stderr


def test_help_explains_every_option():
    done = fruitninja("play", "--help")
    assert done.returncode == 0
    for option in ("--scenario", "--set", "--solver", "--seed", "--fruits", "--duration", "--oracle",
                   "--replay", "--out"):
        assert option in done.stdout
