"""`fruitninja bench arcade`: a tiny study over two scenarios writes its files, --resume redoes nothing,
the summary counts what the episodes hold, and bad input exits 2 with one line."""

from __future__ import annotations

import json
import shutil

import pytest
from click.testing import CliRunner

from fruitninja.bench.arcade import SUMMARY_KEYS, miss_category, summarize_arcade, summarize_episodes
from fruitninja.cli import main
from tests.chromium import decoded_images, needs_chromium

STUDY = ("--scenario", "wave-3,paper", "--solvers", "ik", "--oracle", "--seed", "0")


def invoke(*args: str):
    return CliRunner().invoke(main, ["bench", "arcade", *args], catch_exceptions=False)


def read_lines(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("arcade")
    result = invoke(*STUDY, "--trials", "1", "--workers", "2", "--out", str(out))
    assert result.exit_code == 0, result.output
    return out, result


def test_tiny_study_writes_every_file(tiny_study):
    out, result = tiny_study
    records = read_lines(out / "results.jsonl")
    assert sorted((r["scenario"], r["trial"], r["solver"]) for r in records) == [("paper", 0, "ik"),
                                                                                ("wave-3", 0, "ik")]
    assert all(r["status"] == "ok" for r in records), [r.get("error") for r in records]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["study"]["complete"] is True and summary["study"]["scenarios"] == ["wave-3", "paper"]
    assert summary["study"]["perception"] is False and summary["study"]["run"]["episodes"] == 2
    entry = summary["solvers"]["ik"]
    assert set(entry) == set(SUMMARY_KEYS)
    assert set(summary["scenarios"]["wave-3"]["ik"]) == set(SUMMARY_KEYS)
    # wave-3 launches one wave of exactly 3 fruit, paper one fruit: two points on the wave-size axis.
    assert entry["episodes"] == 2 and entry["fruit_launched"] == 4
    assert set(entry["slice_rate_by_wave_size"]) == {"1", "3"}
    assert entry["slice_rate_by_wave_size"]["3"]["fruit"] == 3
    assert summary["scenarios"]["wave-3"]["ik"]["fruit_launched"] == 3
    sliced = sum(r["score"]["sliced"] for r in records)
    assert entry["fruit_sliced"] == sliced and entry["slice_rate"] == pytest.approx(sliced / 4)
    assert sum(entry["miss_reasons"].values()) == entry["fruit_bumped"] + entry["fruit_missed"] == 4 - sliced
    assert entry["plans"] == sum(len(r["solve_times_s"]) for r in records) >= 2
    assert 0.0 < entry["plan_time_median_s"] <= entry["plan_time_p95_s"]
    assert entry["bombs_launched"] == 0 and entry["no_bomb_touched_share"] is None
    report = (out / "report.md").read_text()
    assert "| ik |" in report and "| kto |" not in report
    assert "Slice rate by fruit per wave" in report and "(slice_rate_by_wave_size.png)" in report
    assert report.count("```yaml") == 2 and "`wave-3`" in report and "objects_per_wave" in report
    assert summary["study"]["scenario_hash"] in report
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "Arcade study" in html and "objects_per_wave" in html
    assert (out / "slice_rate_by_wave_size.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wave-3, paper" in result.output and "episodes/s per worker" in result.output


def test_resume_does_not_redo_finished_episodes(tiny_study, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(tiny_study[0], out, ignore=shutil.ignore_patterns(".lock"))
    before = read_lines(out / "results.jsonl")
    result = invoke(*STUDY, "--trials", "1", "--workers", "1", "--out", str(out), "--resume")
    assert result.exit_code == 0, result.output
    assert "0 to run" in result.output
    assert read_lines(out / "results.jsonl") == before
    # Growing the study runs only the new trial, of each scenario.
    result = invoke(*STUDY, "--trials", "2", "--workers", "2", "--out", str(out), "--resume")
    assert result.exit_code == 0, result.output
    after = read_lines(out / "results.jsonl")
    assert after[:len(before)] == before
    assert sorted((r["scenario"], r["trial"]) for r in after[len(before):]) == [("paper", 1), ("wave-3", 1)]
    assert {r["seed"] for r in after[len(before):]} == {1}
    assert json.loads((out / "summary.json").read_text())["solvers"]["ik"]["episodes"] == 4


def test_resume_refuses_another_study(tiny_study):
    out, _ = tiny_study
    result = invoke("--scenario", "wave-3", "--solvers", "ik", "--oracle", "--trials", "1", "--out", str(out),
                    "--resume")
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "--resume" in lines[0] and "paper" in lines[0], lines
    result = invoke(*STUDY, "--trials", "1", "--out", str(out))
    assert result.exit_code == 2 and "--resume" in result.output


@pytest.mark.parametrize(("args", "names"), [
    (("--scenario", "wave-7"), ("--scenario", "wave-7", "wave-5")),
    (("--scenario", "wave-3,wave-3"), ("--scenario", "distinct")),
    (("--scenario", ","), ("--scenario",)),
    (("--trials", "0"), ("--trials", "[1, ")),
    (("--trials", "many"), ("--trials",)),
    (("--solvers", "ik,rrt"), ("--solvers", "kto")),
    (("--seed", "-1"), ("--seed",)),
    (("--workers", "-1"), ("--workers",)),
    (("--set", "{sim: {duration_s: -1}}"), ("sim.duration_s",)),
    (("--set", "{no_such_field: 1}"), ("--set", "no_such_field")),
    (("--set", "{waves: {spread_s: 9.0}}"), ("waves", "wave-3")),
    ((), ("--out",)),
])
def test_bad_input_exits_2_with_one_line(tmp_path, args, names):
    out = () if args == () else ("--out", str(tmp_path / "study"))
    result = invoke("--scenario", "wave-3", *args, *out)
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert all(name in lines[0] for name in names), lines[0]
    assert not (tmp_path / "study").exists()


def _episode(fruits, bombs=(), swing_slices=(), solve=(0.01,), within=True, velocity=0, status="ok"):
    return {"status": status, "scenario": "w", "solver": "ik", "trial": 0,
            "fruits": [{"id": i, "wave": wave, "outcome": outcome, "reason": reason, "bumped_by": by,
                        "category": None if outcome == "sliced" else miss_category(reason, by)}
                       for i, (wave, outcome, reason, by) in enumerate(fruits)],
            "bombs": [{"id": 100 + i, "wave": 0, "outcome": outcome, "reason": None}
                      for i, outcome in enumerate(bombs)],
            "swing_slices": list(swing_slices), "solve_times_s": list(solve), "within_limits": within,
            "limit_violations": {"position": 0, "velocity": velocity, "torque": 0}, "wall_time_s": 2.0}


def test_the_summary_counts_waves_bombs_combos_and_reasons():
    late = "never planned for: the arm was committed to other fruit's swings"
    failed = "the plan at t=1.933 s failed: fruit 1: no cut time along its predicted path is within reach"
    bump = "bumped by the swing planned for fruit 0 at t=1.500 s: the blade met it 88° off the edge's direction"
    first = _episode([(0, "sliced", None, None), (0, "sliced", None, None), (0, "bumped", bump, "other"),
                      (1, "missed", failed, None)], bombs=("hit", "avoided"), swing_slices=(2,),
                     solve=(0.01, 0.02, 0.03), within=False, velocity=7)
    second = _episode([(0, "sliced", None, None), (0, "missed", late, None), (0, "missed", failed, None)],
                      bombs=("avoided",), swing_slices=(1,), solve=(0.04,))
    third = _episode([(0, "sliced", None, None)], swing_slices=(1,))
    entry = summarize_episodes([first, second, third, {"status": "error", "error": "RuntimeError: x"}])
    assert entry["episodes"] == 3 and entry["errors"] == 1
    counts = (entry["fruit_launched"], entry["fruit_sliced"], entry["fruit_bumped"], entry["fruit_missed"])
    assert counts == (8, 4, 1, 3)
    assert entry["slice_rate"] == 0.5 and entry["slice_rate_ci95"][0] < 0.5 < entry["slice_rate_ci95"][1]
    by_size = entry["slice_rate_by_wave_size"]
    assert {size: (w["waves"], w["fruit"], w["sliced"]) for size, w in by_size.items()} == {
        "1": (2, 2, 1), "3": (2, 6, 3)}
    assert (entry["bombs_launched"], entry["bombs_hit"], entry["episodes_with_bombs"],
            entry["episodes_no_bomb_touched"]) == (3, 1, 2, 1)
    assert entry["bomb_hit_rate"] == pytest.approx(1 / 3) and entry["no_bomb_touched_share"] == 0.5
    assert entry["combos"] == {"2": 1} and entry["episodes_with_combo"] == 1 and entry["largest_combo"] == 2
    assert entry["limit_violation_samples"] == {"position": 0, "velocity": 7, "torque": 0}
    assert entry["episodes_outside_limits"] == 1
    within = "the plan failed: no cut time along its predicted path is within reach"
    assert entry["miss_reasons"] == {within: 2, "bumped by a swing aimed at another fruit": 1,
                                     "never planned for: the arm was committed to other fruit": 1}
    assert entry["miss_reason_examples"][within] == [
        "the plan at t=# s failed: fruit #: no cut time along its predicted path is within reach"]
    assert entry["bumped_by_another_swing"] == 1
    assert entry["plans"] == 5 and entry["plan_time_median_s"] == pytest.approx(0.02)
    assert entry["plan_time_p95_s"] == pytest.approx(0.038)
    assert entry["episodes_per_second_per_worker"] == pytest.approx(3 / 6.0)
    summary = summarize_arcade([first, {**second, "trial": 1}, {**third, "trial": 5}], ["w"], 2, ["ik", "kto"], {})
    assert summary["solvers"]["ik"]["episodes"] == 2  # trial 5 was not asked for
    assert summary["solvers"]["kto"]["episodes"] == 0 and summary["solvers"]["kto"]["slice_rate"] is None


@pytest.mark.parametrize(("reason", "by", "category"), [
    ("bumped by its own swing at t=1.234 s: too slow to cut: 0.50 m/s against it", "own", "bumped by its own swing"),
    ("bumped by the blade at rest (no swing was running) at t=2.000 s: x", "rest", "bumped by the resting blade"),
    ("its swing (planned at t=1.000 s to cut at 1.500 s) ran, but the blade never touched it", None,
     "its swing ran"),
    ("its swing (planned at t=1.000 s to cut at 1.500 s) was cut short at t=1.2 s: the plan at t=1.1 s brought the "
     "arm to rest: stop", None, "its swing was cut short"),
    ("its swing (planned at t=1.000 s to cut at 1.500 s) was given up at t=1.2 s for piece of fruit 2 (cut at "
     "0.900 s) (by the plan at t=1.1 s): left uncut", None, "its swing was given up for another fruit"),
    ("never planned for: still in flight when the episode ended at 3.50 s (it reaches the arm at 3.90 s)", None,
     "never planned for: still in flight when the episode ended"),
    ("never planned for: it reaches the arm at 3.20 s, after the last cut an episode allows (3.10 s, to leave "
     "the swing time to finish)", None, "never planned for: it arrives after the last cut an episode allows"),
    ("never planned for: something new at 2 s", None, "never planned for: something new at # s"),
    ("the plan at t=0.500 s failed: fruit 3: no cut within 0.2 m; fruit 4: x", None,
     "the plan failed: no cut within # m"),
    ("the plan at t=0.500 s failed", None, "the plan failed"),
    # The earlier plan's words a reason adds for a fruit found out of reach at last leave its category as it was.
    ("the plan at t=1.900 s failed: no cut time along its predicted path is within reach; at t=0.500 s: every "
     "swing to it would pass too close to fruit 1", None,
     "the plan failed: no cut time along its predicted path is within reach"),
    ("never planned for: the arm was committed to other fruit's swings; at t=0.500 s: too little time left", None,
     "never planned for: the arm was committed to other fruit"),
])
def test_miss_categories_drop_times_and_numbers(reason, by, category):
    assert miss_category(reason, by) == category


@needs_chromium
def test_the_html_report_shows_its_plot_in_chromium(tiny_study, tmp_path):
    images = decoded_images(tiny_study[0] / "report.html", tmp_path)
    assert [image[0] for image in images] == ["slice_rate_by_wave_size.png"]
    assert all(complete and width > 200 and height > 100 for _, complete, width, height in images), images


def test_a_study_whose_every_episode_fails_exits_1_and_is_not_complete(tmp_path, monkeypatch):
    import fruitninja.episode

    def broken(scenario):
        raise RuntimeError("the simulation broke")

    monkeypatch.setattr(fruitninja.episode, "run", broken)
    out = tmp_path / "broken"
    result = invoke("--scenario", "wave-3", "--trials", "2", "--solvers", "ik", "--oracle", "--workers", "0",
                    "--out", str(out))
    assert result.exit_code == 1
    assert "every one of the 2 episodes failed" in result.output and "the simulation broke" in result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["study"]["complete"] is False
    assert summary["solvers"]["ik"]["episodes"] == 0 and summary["solvers"]["ik"]["errors"] == 2
    assert "Incomplete study: 0 of 2 episodes finished, 2 failed" in (out / "report.md").read_text()
