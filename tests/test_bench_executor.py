"""The studies' executor: its log, the study folder's lock and checks, and both engines (a worker that
dies costs only its job, retried and recorded once)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from fruitninja.bench.executor import DaskEngine, EngineError, InProcess, Job, JsonlLog, LocalPool, run_jobs
from fruitninja.bench.study import StudyFolder, engine_from_options

distributed = pytest.importorskip("distributed")


def die_once(marker: str, x: int) -> dict:
    """A job whose worker process dies the first time it runs for x == 1 (module level: workers import it)."""
    if x == 1 and not Path(marker).exists():
        Path(marker).write_text("died once")
        os._exit(1)
    return {"value": x * x, "pid": os.getpid()}


def always_die(x: int) -> dict:
    """A job for x == 1 kills its worker every time."""
    if x == 1:
        os._exit(1)
    return {"value": x * x}


def square_or_raise(x: int) -> dict:
    """x == 1 raises; the others return their square."""
    if x == 1:
        raise RuntimeError("this trial breaks")
    return {"value": x * x}


def values(log: JsonlLog) -> dict[int, dict]:
    records = log.read()
    keys = [r["x"] for r in records]
    assert len(keys) == len(set(keys)), f"each job recorded once, got {keys}"
    return {r["x"]: r for r in records}


def test_a_failing_job_is_recorded_and_the_rest_go_on(tmp_path):
    log = JsonlLog(tmp_path / "results.jsonl")
    outcome = run_jobs([Job(key={"x": x}, args=(x,)) for x in range(3)], square_or_raise, log, workers=1)
    records = values(log)
    assert [records[x]["status"] for x in range(3)] == ["ok", "error", "ok"]
    assert records[1]["error"] == "RuntimeError: this trial breaks"
    assert records[2]["value"] == 4
    assert outcome.errors == 1 and not outcome.interrupted and outcome.written == 3


def test_a_dead_local_worker_costs_only_its_job_which_runs_again_once(tmp_path):
    log = JsonlLog(tmp_path / "results.jsonl")
    marker = str(tmp_path / "died")
    jobs = [Job(key={"x": x}, args=(marker, x)) for x in range(4)]
    outcome = run_jobs(jobs, die_once, log, engine=_started(LocalPool(2)))
    records = values(log)
    assert Path(marker).exists(), "the worker did die"
    assert sorted(records) == [0, 1, 2, 3]
    assert all(r["status"] == "ok" for r in records.values())
    assert [records[x]["value"] for x in range(4)] == [0, 1, 4, 9]
    assert outcome.errors == 0


def test_a_job_that_always_kills_its_worker_is_recorded_as_an_error(tmp_path):
    log = JsonlLog(tmp_path / "results.jsonl")
    run_jobs([Job(key={"x": x}, args=(x,)) for x in range(3)], always_die, log, workers=2)
    records = values(log)
    assert records[1]["status"] == "error" and records[1]["error_type"] == "WorkerDied"
    assert records[0]["value"] == 0 and records[2]["value"] == 4


def test_a_dead_dask_worker_costs_only_its_job_retried_and_recorded_once(tmp_path):
    log = JsonlLog(tmp_path / "results.jsonl")
    marker = str(tmp_path / "died")
    engine = _started(DaskEngine(local_workers=1))
    try:
        run_jobs([Job(key={"x": x}, args=(marker, x)) for x in range(3)], die_once, log, engine=engine)
    finally:
        engine.close()
    records = values(log)
    assert Path(marker).exists(), "the worker did die"
    assert all(r["status"] == "ok" for r in records.values())
    assert [records[x]["value"] for x in range(3)] == [0, 1, 4]


def process_of(x: int) -> dict:
    """Which worker process ran job x."""
    return {"pid": os.getpid()}


def test_local_workers_are_replaced_after_their_share_of_jobs(tmp_path):
    log = JsonlLog(tmp_path / "results.jsonl")
    run_jobs([Job(key={"x": x}, args=(x,)) for x in range(7)], process_of, log,
             engine=_started(LocalPool(1, recycle_after=3)))
    pids = [values(log)[x]["pid"] for x in range(7)]
    assert len(set(pids)) == 3 and all(pids.count(pid) <= 3 for pid in pids), pids


def test_in_process_engine_runs_the_jobs_here(tmp_path):
    log = JsonlLog(tmp_path / "results.jsonl")
    run_jobs([Job(key={"x": x}, args=(str(tmp_path / "m"), x)) for x in (0, 2)], die_once, log,
             engine=_started(InProcess()))
    assert {r["pid"] for r in log.read()} == {os.getpid()}


def _started(engine):
    engine.start()
    return engine


def test_an_unreachable_scheduler_is_refused_at_once():
    engine = DaskEngine(address="tcp://127.0.0.1:9")
    with pytest.raises(EngineError, match=r"tcp://127\.0\.0\.1:9"):
        engine.start()


def test_a_torn_last_line_is_skipped_then_cut_by_repair(tmp_path):
    log = JsonlLog(tmp_path / "results.jsonl")
    log.append({"trial": 0})
    with log.path.open("a") as stream:
        stream.write('{"trial": 1, "sta')  # a crash in the middle of a write
    assert [r["trial"] for r in log.read()] == [0]
    assert log.repair() == len('{"trial": 1, "sta')
    assert log.path.read_text() == '{"trial": 0}\n'
    assert log.repair() == 0
    log.append({"trial": 2})
    assert [r["trial"] for r in log.read()] == [0, 2]


def test_a_locked_folder_is_refused_and_released_after(tmp_path, capsys):
    with StudyFolder(str(tmp_path / "study")):
        with pytest.raises(SystemExit) as refused:
            StudyFolder(str(tmp_path / "study")).__enter__()
        assert refused.value.code == 2
        message = capsys.readouterr().err.strip().splitlines()
        assert len(message) == 1 and "in use by another study" in message[0] and f"pid {os.getpid()}" in message[0]
    with StudyFolder(str(tmp_path / "study")):
        pass  # free again


@pytest.mark.parametrize("options", [("1", "tcp://h:1", None), ("1", None, "2"), (None, "h", "2")])
def test_engine_options_cannot_be_combined(options, capsys):
    with pytest.raises(SystemExit) as refused:
        engine_from_options(*options)
    assert refused.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@pytest.mark.parametrize("address", ["tcp://", "http://h:8786", "h", "tcp://h:port"])
def test_a_malformed_scheduler_address_is_refused(address, capsys):
    with pytest.raises(SystemExit):
        engine_from_options(None, address, None)
    assert "--scheduler" in capsys.readouterr().err


def write_pid_and_wait(folder: str, x: int) -> dict:
    """A job that says which process runs it, then outlasts any test."""
    import time
    Path(folder, f"worker{x}.pid").write_text(str(os.getpid()))
    time.sleep(120)
    return {"value": x}


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs Linux's prctl and /proc")
def test_local_workers_end_when_their_study_is_killed_outright(tmp_path):
    """A study killed with SIGKILL runs no clean-up: its pool's workers must not stay behind, orphaned."""
    import signal
    import subprocess
    import sys
    import time
    script = ("import sys; from pathlib import Path; sys.path.insert(0, sys.argv[2]);\n"
              "from fruitninja.bench.executor import Job, JsonlLog, LocalPool, run_jobs\n"
              "from tests.test_bench_executor import write_pid_and_wait\n"
              "run_jobs([Job(key={'x': 0}, args=(sys.argv[1], 0))], write_pid_and_wait,\n"
              "         JsonlLog(Path(sys.argv[1]) / 'results.jsonl'), workers=1)\n")
    root = str(Path(__file__).resolve().parent.parent)
    study = subprocess.Popen([sys.executable, "-c", script, str(tmp_path), root])
    pid_file = tmp_path / "worker0.pid"
    deadline = time.monotonic() + 60
    while not pid_file.exists() and time.monotonic() < deadline and study.poll() is None:
        time.sleep(0.1)
    assert pid_file.exists(), "the worker started its job"
    worker = int(pid_file.read_text())
    study.send_signal(signal.SIGKILL)
    study.wait(timeout=10)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{worker}/status").read_text()
        except FileNotFoundError:
            return  # gone
        if "\nState:\tZ" in state:
            return  # ended; only its process-table entry waits to be reaped
        time.sleep(0.1)
    os.kill(worker, signal.SIGKILL)
    pytest.fail("the worker outlived its killed study")
