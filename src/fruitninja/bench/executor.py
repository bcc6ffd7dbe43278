"""Run many independent jobs in worker processes and log each result the moment it arrives.

The machinery every study shares: a ``ProcessPoolExecutor`` with the ``spawn`` start method (Drake
objects do not survive ``fork`` well and each worker builds its own models), a tqdm progress bar with an
ETA, and an append-only JSON-lines log written by the parent alone, each line flushed and fsynced, so an
interrupted or crashed study keeps every finished job and ``--resume`` can continue it.

A job that raises is recorded with its error and the study goes on; a worker process that dies takes
only its own job with it (the pool is rebuilt and the other unfinished jobs run again).
"""

from __future__ import annotations

import concurrent.futures as futures
import json
import multiprocessing
import os
import signal
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

MAX_WORKER_DEATHS_PER_JOB = 2
"""A job whose worker process died this many times is recorded as an error instead of run again."""


@dataclass(frozen=True)
class Job:
    """One unit of work: ``key`` (JSON-ready dict naming it, copied into its record) and the worker's args."""

    key: dict
    args: tuple = ()

    @property
    def key_tuple(self) -> tuple:
        """``key`` as a hashable, order-independent tuple."""
        return tuple(sorted(self.key.items()))


class JsonlLog:
    """An append-only JSON-lines file: one record per line, each durable once ``append`` returns."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def read(self) -> list[dict]:
        """Every complete record in the file (a torn last line, from a crash mid-write, is skipped)."""
        if not self.path.exists():
            return []
        records = []
        with self.path.open(encoding="utf-8") as stream:
            for line in stream:
                line = line.strip()
                if not line:
                    continue
                try:
                    records.append(json.loads(line))
                except json.JSONDecodeError:
                    continue
        return records

    def append(self, record: dict) -> None:
        """Append ``record`` as one line, flushed and fsynced."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a", encoding="utf-8") as stream:
            if stream.tell() > 0 and not self._ends_with_newline():
                stream.write("\n")  # a torn line from an earlier crash must not swallow this record
            stream.write(json.dumps(record, allow_nan=False) + "\n")
            stream.flush()
            os.fsync(stream.fileno())

    def _ends_with_newline(self) -> bool:
        with self.path.open("rb") as stream:
            stream.seek(-1, os.SEEK_END)
            return stream.read(1) == b"\n"


@dataclass
class RunOutcome:
    """How a run ended: records written, and whether it was interrupted or stopped early."""

    written: int = 0
    interrupted: bool = False
    stopped_by: dict | None = None
    errors: int = 0
    records: list[dict] = field(default_factory=list)


def _ignore_sigint() -> None:
    # Ctrl-C goes to the whole process group; the parent alone decides what to do with it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _call(function: Callable[..., dict], args: tuple) -> dict:
    """Run one job in a worker; any exception becomes an error record."""
    try:
        record = function(*args)
        return {"status": "ok", **record}
    except Exception as error:
        return {"status": "error", "error_type": type(error).__name__,
                "error": f"{type(error).__name__}: {error}", "traceback": traceback.format_exc()}


def run_jobs(jobs: Iterable[Job], function: Callable[..., dict], log: JsonlLog, workers: int,
             description: str = "jobs", unit: str = "job",
             stop_on: Callable[[dict], bool] | None = None) -> RunOutcome:
    """Run ``function(*job.args)`` for every job in ``workers`` processes, appending each record to ``log``.

    ``function`` must be importable at module level (it is pickled by name). Each record is
    ``{**job.key, "status": "ok" | "error", ...}``. When ``stop_on(record)`` is true the run stops at once
    and that record is returned in ``RunOutcome.stopped_by`` (not logged): for errors that would repeat in
    every job. Ctrl-C cancels the jobs not started, records the running ones as they finish (a second
    Ctrl-C abandons them) and returns with ``interrupted=True``.
    """
    pending = list(jobs)
    outcome = RunOutcome()
    deaths: dict[tuple, int] = {}
    context = multiprocessing.get_context("spawn")
    with tqdm(total=len(pending), desc=description, unit=unit, dynamic_ncols=True, smoothing=0.1) as bar:
        while pending:
            retry: list[Job] = []
            pool = futures.ProcessPoolExecutor(max_workers=max(1, min(workers, len(pending))),
                                               mp_context=context, initializer=_ignore_sigint)
            running = {pool.submit(_call, function, job.args): job for job in pending}
            handled: set = set()
            try:
                for future in futures.as_completed(running):
                    handled.add(future)
                    job = running[future]
                    record = _result_of(future, job, deaths, retry)
                    if record is None:
                        continue
                    if stop_on is not None and stop_on(record):
                        outcome.stopped_by = {**job.key, **record}
                        _abandon(pool, running)
                        return outcome
                    _log(outcome, log, job, record, bar)
            except KeyboardInterrupt:
                outcome.interrupted = True
                unhandled = {f: j for f, j in running.items() if f not in handled}
                _drain_after_interrupt(pool, unhandled, outcome, log, bar)
                _abandon(pool, running)
                return outcome
            pool.shutdown(wait=True)
            pending = retry
    return outcome


def _result_of(future: futures.Future, job: Job, deaths: dict, retry: list[Job]) -> dict | None:
    """The job's record, or None when its worker died and it goes back in the queue."""
    try:
        return future.result()
    except futures.process.BrokenProcessPool:
        # A worker died (segfault, out of memory) and every unfinished job sees this: run them again in
        # a new pool, except a job that has now seen this many deaths, which is recorded as an error.
        deaths[job.key_tuple] = deaths.get(job.key_tuple, 0) + 1
        if deaths[job.key_tuple] >= MAX_WORKER_DEATHS_PER_JOB:
            return {"status": "error", "error_type": "WorkerDied",
                    "error": "WorkerDied: the worker process running this job died"}
        retry.append(job)
        return None


def _log(outcome: RunOutcome, log: JsonlLog, job: Job, record: dict, bar: tqdm) -> None:
    full = {**job.key, **record}
    log.append(full)
    outcome.written += 1
    outcome.records.append(full)
    if record.get("status") != "ok":
        outcome.errors += 1
        bar.write(f"{description_of(job)} failed: {record.get('error')}")
    bar.update(1)
    bar.set_postfix(errors=outcome.errors, refresh=False)


def description_of(job: Job) -> str:
    """A short text naming ``job`` by its key, e.g. ``trial=3 solver=ik``."""
    return " ".join(f"{k}={v}" for k, v in job.key.items())


def _abandon(pool: futures.ProcessPoolExecutor, running: dict) -> None:
    for future in running:
        future.cancel()
    # Running jobs cannot be cancelled through the executor's API: end the worker processes it started
    # (ours, by their handles), then let the executor wind down.
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


def _drain_after_interrupt(pool: futures.ProcessPoolExecutor, unhandled: dict, outcome: RunOutcome,
                           log: JsonlLog, bar: tqdm) -> None:
    """After Ctrl-C: cancel the jobs not started, log the running ones as they finish."""
    finishing = {f: j for f, j in unhandled.items() if not f.cancel()}
    bar.write(f"interrupted: finishing {len(finishing)} running job(s); Ctrl-C again to abandon them")
    try:
        for future in futures.as_completed(finishing):
            try:
                record = future.result()
            except (futures.CancelledError, futures.process.BrokenProcessPool):
                continue
            _log(outcome, log, finishing[future], record, bar)
    except KeyboardInterrupt:
        bar.write("abandoned the running jobs")
