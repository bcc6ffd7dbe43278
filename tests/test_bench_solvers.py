"""`fruitninja bench solvers`: a tiny study writes its files, --resume redoes nothing, bad options exit 2."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from fruitninja.bench.executor import Job, JsonlLog, run_jobs
from fruitninja.bench.report import SUMMARY_KEYS, summarize
from fruitninja.cli import main

FIXED_KEYS = ("trials", "solver_success_rate", "hit_rate", "slice_rate", "solve_time_median_s",
              "solve_time_p95_s", "peak_blade_speed_median_mps", "limit_violations")
PLOTS = ("blade_speed.png", "solve_time.png", "peak_blade_speed.png")


def invoke(*args: str):
    return CliRunner().invoke(main, ["bench", "solvers", *args], catch_exceptions=False)


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    result = invoke("--trials", "2", "--seed", "0", "--solvers", "ik,paper-ik", "--workers", "2",
                    "--out", str(out))
    assert result.exit_code == 0, result.output
    return out, result


def read_lines(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_tiny_study_writes_every_file(tiny_study):
    out, result = tiny_study
    records = read_lines(out / "results.jsonl")
    assert sorted((r["trial"], r["solver"]) for r in records) == [(0, "ik"), (0, "paper-ik"), (1, "ik"),
                                                                  (1, "paper-ik")]
    assert all(r["status"] == "ok" for r in records), [r.get("error") for r in records]
    assert {r["seed"] for r in records} == {0, 1}
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["solvers"]) == {"ik", "paper-ik"}
    for entry in summary["solvers"].values():
        assert set(FIXED_KEYS) <= set(entry)
        assert set(entry) == set(SUMMARY_KEYS)
        assert entry["trials"] == 2
        assert 0.0 <= entry["hit_rate"] <= 1.0 and 0.0 <= entry["slice_rate"] <= entry["hit_rate"]
        assert entry["solve_time_median_s"] > 0.0
    report = (out / "report.md").read_text()
    assert "| paper-ik |" in report and "| ik |" in report
    assert "45%" in report  # the paper's IK row
    for name in PLOTS:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"({name})" in report
    assert "paper-ik" in result.output


def test_same_seed_same_fruit_for_every_solver(tiny_study):
    out, _ = tiny_study
    records = read_lines(out / "results.jsonl")
    for trial in (0, 1):
        launches = [r["launch"] for r in records if r["trial"] == trial]
        assert launches[0] == launches[1]


def test_resume_does_not_redo_finished_pairs(tiny_study):
    out, _ = tiny_study
    before = read_lines(out / "results.jsonl")
    result = invoke("--trials", "2", "--seed", "0", "--solvers", "ik,paper-ik", "--workers", "1",
                    "--out", str(out), "--resume")
    assert result.exit_code == 0, result.output
    assert read_lines(out / "results.jsonl") == before
    # Growing the study runs only the new pair.
    result = invoke("--trials", "3", "--seed", "0", "--solvers", "ik", "--workers", "1", "--out", str(out),
                    "--resume")
    assert result.exit_code == 0, result.output
    after = read_lines(out / "results.jsonl")
    assert after[:len(before)] == before
    assert [(r["trial"], r["solver"]) for r in after[len(before):]] == [(2, "ik")]
    assert json.loads((out / "summary.json").read_text())["solvers"]["ik"]["trials"] == 3


def test_resume_refuses_another_study(tiny_study):
    out, _ = tiny_study
    result = invoke("--trials", "2", "--seed", "5", "--solvers", "ik", "--out", str(out), "--resume")
    assert result.exit_code == 2
    assert "--resume" in result.output and "--seed 0" in result.output
    result = invoke("--trials", "2", "--solvers", "ik", "--out", str(out))
    assert result.exit_code == 2 and "--resume" in result.output


@pytest.mark.parametrize(("args", "names"), [
    (("--solvers", "ik,rrt"), ("--solvers", "paper-kto")),
    (("--solvers", "ik,ik"), ("--solvers",)),
    (("--trials", "0"), ("--trials", "[1, ")),
    (("--trials", "many"), ("--trials",)),
    (("--seed", "-1"), ("--seed",)),
    (("--workers", "0"), ("--workers",)),
    ((), ("--out",)),
])
def test_bad_options_exit_2_with_one_line(tmp_path, args, names):
    out = () if args == () else ("--out", str(tmp_path / "study"))
    result = invoke(*args, *out)
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert all(name in lines[0] for name in names), lines[0]


def test_perception_runs_or_says_clearly_why_not(tmp_path):
    result = invoke("--trials", "1", "--solvers", "ik", "--workers", "1", "--out", str(tmp_path / "p"),
                    "--perception")
    if result.exit_code == 2:
        assert "--perception" in result.output
        assert not JsonlLog(tmp_path / "p" / "results.jsonl").read()
    else:
        assert result.exit_code == 0, result.output
        (record,) = read_lines(tmp_path / "p" / "results.jsonl")
        assert record["status"] == "ok"


def square_or_raise(x: int) -> dict:
    """A job for the executor test (module level, so spawned workers can import it)."""
    if x == 1:
        raise RuntimeError("this trial breaks")
    return {"value": x * x}


def test_a_failing_job_is_recorded_and_the_rest_go_on(tmp_path):
    log = JsonlLog(tmp_path / "results.jsonl")
    jobs = [Job(key={"trial": x}, args=(x,)) for x in range(3)]
    outcome = run_jobs(jobs, square_or_raise, log, workers=1)
    records = sorted(log.read(), key=lambda r: r["trial"])
    assert [r["status"] for r in records] == ["ok", "error", "ok"]
    assert records[1]["error"] == "RuntimeError: this trial breaks"
    assert records[2]["value"] == 4
    assert outcome.errors == 1 and not outcome.interrupted


def test_a_torn_last_line_loses_only_itself(tmp_path):
    log = JsonlLog(tmp_path / "results.jsonl")
    log.append({"trial": 0})
    with log.path.open("a") as stream:
        stream.write('{"trial": 1, "sta')  # a crash in the middle of a write
    log.append({"trial": 2})
    assert [r["trial"] for r in log.read()] == [0, 2]


def test_summary_counts_errors_apart_and_prefers_the_finished_record():
    ok = {"status": "ok", "solver": "ik", "trial": 0, "solver_success": True, "hit": True, "sliced": False,
          "outcome": "bumped", "solve_time_s": 0.01, "peak_blade_speed_mps": 2.0, "within_limits": True,
          "limit_violations": {"position": 0, "velocity": 0, "torque": 0}, "plans": [{"message": "ok"}],
          "wall_time_s": 1.0}
    error = {"status": "error", "solver": "ik", "trial": 1, "error": "RuntimeError: x"}
    summary = summarize([ok, error, {**error, "trial": 0}], ["ik", "kto"], 2, {"seed": 0})
    entry = summary["solvers"]["ik"]
    assert entry["trials"] == 1 and entry["errors"] == 1
    assert entry["hit_rate"] == 1.0 and entry["slice_rate"] == 0.0 and entry["bump_rate"] == 1.0
    assert summary["solvers"]["kto"]["trials"] == 0
    assert set(summary["solvers"]["kto"]) == set(SUMMARY_KEYS)
