"""Run many independent jobs on an engine and log each result the moment it arrives.

The machinery every study shares. A job is one episode (or any picklable call of a module-level
function); its record is appended to an append-only JSON-lines log by this process alone, each line
flushed and fsynced, so an interrupted or crashed study keeps every finished job and ``--resume`` can
continue it. The engine is where jobs run, behind one seam (``Engine``):

* ``LocalPool`` (the default, nothing to start): worker processes on this machine, ``spawn``ed (Drake
  objects do not survive ``fork`` well), replaced by fresh ones after ``recycle_after`` jobs each as a
  guard against memory growth. A worker process that dies takes only its own job with it: the pool is
  rebuilt and the unfinished jobs run again; a job caught in two such deaths runs alone, and is recorded
  as an error only if its worker dies while it runs alone.
* ``DaskEngine``: the same jobs on a Dask distributed cluster, an existing one (``tcp://HOST:8786``) or a
  local one it starts. Dask reschedules the job of a worker that died; the job is recorded once, when it
  finishes (or as an error after the cluster's ``allowed-failures``).

A job that raises is recorded with its error and the study goes on. The records are the same whichever
engine ran them: they hold what the job returned, never where it ran.
"""

from __future__ import annotations

import concurrent.futures as futures
import json
import logging
import multiprocessing
import os
import signal
import socket
import sys
import time
import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

from tqdm import tqdm

MAX_WORKER_DEATHS_PER_JOB = 2
"""A job left unfinished by this many dead local workers runs alone next, and is recorded as an error if
its worker dies then (on a Dask cluster we start: the job is given up after this many deaths)."""

DEFAULT_RECYCLE_AFTER = 200
"""Local worker processes are replaced after about this many jobs each (a second guard against memory
growth)."""

SCHEDULER_TIMEOUT_S = 10.0
"""How long to wait for a Dask scheduler to answer (s)."""

WORKERS_TIMEOUT_S = 60.0
"""How long to wait for the first worker of a Dask cluster (s)."""

WORKER_DIED = {"status": "error", "error_type": "WorkerDied",
               "error": "WorkerDied: the worker process running this job died"}


class EngineError(RuntimeError):
    """An engine could not start (no Dask, no scheduler at the address, no workers); one-line message."""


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

    def repair(self) -> int:
        """Cut a torn last line (one without its newline, left by a crash mid-write); returns bytes cut."""
        if not self.path.exists():
            return 0
        with self.path.open("rb+") as stream:
            data = stream.read()
            if not data or data.endswith(b"\n"):
                return 0
            keep = data.rfind(b"\n") + 1
            stream.truncate(keep)
            stream.flush()
            os.fsync(stream.fileno())
        return len(data) - keep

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
    """How a run ended: records written, whether it was interrupted or stopped early, and its pace."""

    written: int = 0
    interrupted: bool = False
    stopped_by: dict | None = None
    errors: int = 0
    records: list[dict] = field(default_factory=list)
    elapsed_s: float = 0.0
    workers: int = 1
    engine: str = ""

    @property
    def jobs_per_second_per_worker(self) -> float | None:
        """Finished jobs per wall-clock second per worker in this run (None before any finished)."""
        if not self.written or self.elapsed_s <= 0.0:
            return None
        return self.written / self.elapsed_s / max(self.workers, 1)


PR_SET_PDEATHSIG = 1
"""Linux ``prctl`` option: the signal a process gets when its parent dies."""


def _worker_setup(parent_pid: int) -> None:
    """A local pool worker's start: Ctrl-C is left to the parent, and the worker ends with its parent."""
    # Ctrl-C goes to the whole process group; the parent alone decides what to do with it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A parent killed outright (SIGKILL, out of memory) runs no clean-up; without this its workers would
    # finish their episode and then idle for ever, orphaned.
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        except (OSError, AttributeError):
            return
    if os.getppid() != parent_pid:  # the parent died before the request took effect
        os._exit(1)


def _call(function: Callable[..., dict], args: tuple) -> dict:
    """Run one job in a worker; any exception becomes an error record."""
    try:
        record = function(*args)
        return {"status": "ok", **record}
    except Exception as error:
        return {"status": "error", "error_type": type(error).__name__,
                "error": f"{type(error).__name__}: {error}", "traceback": traceback.format_exc()}


def _error_record(error: BaseException) -> dict:
    return {"status": "error", "error_type": type(error).__name__, "error": f"{type(error).__name__}: {error}"}


# --------------------------------------------------------------------------------------------------
class Engine(ABC):
    """Where jobs run. Use as a context manager (``start``/``close``), then ``results`` once.

    ``results`` yields ``(job, record)`` as jobs finish, in any order; after a ``KeyboardInterrupt`` has
    ended that iteration, ``finish_running`` cancels the jobs not started and yields the running ones as
    they finish, and ``abandon`` ends everything at once.
    """

    name = "engine"

    def __enter__(self) -> Engine:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @abstractmethod
    def start(self) -> None:
        """Get ready to run jobs; raises ``EngineError`` with a one-line message when it cannot."""

    @abstractmethod
    def close(self) -> None:
        """Release the workers (and whatever the engine started)."""

    @property
    @abstractmethod
    def workers(self) -> int:
        """How many jobs run at once."""

    @abstractmethod
    def results(self, function: Callable[..., dict], jobs: list[Job]) -> Iterator[tuple[Job, dict]]:
        """Run ``function(*job.args)`` for every job; yield each job with its record as it finishes."""

    @abstractmethod
    def finish_running(self) -> Iterator[tuple[Job, dict]]:
        """After an interrupt: cancel the jobs not started; yield the running ones as they finish."""

    @abstractmethod
    def abandon(self) -> None:
        """Cancel every unfinished job and end the running ones."""

    def describe(self) -> str:
        """A short text for the terminal, e.g. ``2 local worker processes``."""
        return self.name


class InProcess(Engine):
    """Every job in this process, one after another: for debugging and profiling (``--workers 0``)."""

    name = "in-process"

    @property
    def workers(self) -> int:
        return 1

    def describe(self) -> str:
        return "this process (no workers)"

    def start(self) -> None:
        """Nothing to start."""

    def close(self) -> None:
        """Nothing to release."""

    def results(self, function: Callable[..., dict], jobs: list[Job]) -> Iterator[tuple[Job, dict]]:
        for job in jobs:
            yield job, _call(function, job.args)

    def finish_running(self) -> Iterator[tuple[Job, dict]]:
        return iter(())

    def abandon(self) -> None:
        """Nothing runs in the background."""


class LocalPool(Engine):
    """Worker processes on this machine (``spawn``), replaced by fresh ones after ``recycle_after`` jobs each.

    The jobs run in rounds of ``workers × recycle_after``, each round on a new pool: the standard library's
    ``max_tasks_per_child`` cannot be used, as a pool with queued jobs hangs when a worker retires
    (CPython gh-115634, Python 3.11 to 3.14).
    """

    name = "local"

    def __init__(self, workers: int, recycle_after: int | None = DEFAULT_RECYCLE_AFTER):
        self._workers = max(1, int(workers))
        self._recycle_after = recycle_after
        self._pool: futures.ProcessPoolExecutor | None = None
        self._running: dict[futures.Future, Job] = {}
        self._handled: set[futures.Future] = set()

    @property
    def workers(self) -> int:
        return self._workers

    def start(self) -> None:
        """Nothing to start: the pool's processes are spawned when the jobs are sent."""

    def describe(self) -> str:
        return f"{self._workers} local worker process{'es' if self._workers != 1 else ''}"

    def _new_pool(self, jobs: int) -> futures.ProcessPoolExecutor:
        return futures.ProcessPoolExecutor(max_workers=max(1, min(self._workers, jobs)),
                                           mp_context=multiprocessing.get_context("spawn"),
                                           initializer=_worker_setup, initargs=(os.getpid(),))

    def results(self, function: Callable[..., dict], jobs: list[Job]) -> Iterator[tuple[Job, dict]]:
        pending = list(jobs)
        deaths: dict[tuple, int] = {}
        round_size = len(pending) if not self._recycle_after else self._workers * self._recycle_after
        while pending:
            # A job that was unfinished in this many broken pools runs alone: if its worker dies then, the
            # job killed it; if not, it was only caught beside the job that did.
            alone = next((job for job in pending if deaths.get(job.key_tuple, 0) >= MAX_WORKER_DEATHS_PER_JOB),
                         None)
            if alone is not None:
                pending.remove(alone)
                batch = [alone]
            else:
                batch, pending = pending[:round_size], pending[round_size:]
            retry: list[Job] = []
            self._pool = self._new_pool(len(batch))
            self._running = {self._pool.submit(_call, function, job.args): job for job in batch}
            self._handled = set()
            for future in futures.as_completed(self._running):
                self._handled.add(future)
                job = self._running[future]
                try:
                    record = future.result()
                except futures.process.BrokenProcessPool:
                    # A worker died (segfault, out of memory, killed) and every unfinished job of the pool
                    # sees this: they run again in a new pool.
                    if alone is not None:
                        record = dict(WORKER_DIED)
                    else:
                        deaths[job.key_tuple] = deaths.get(job.key_tuple, 0) + 1
                        retry.append(job)
                        continue
                yield job, record
            self._pool.shutdown(wait=True)
            self._pool = None
            pending = retry + pending

    def finish_running(self) -> Iterator[tuple[Job, dict]]:
        unhandled = {f: j for f, j in self._running.items() if f not in self._handled}
        finishing = {f: j for f, j in unhandled.items() if not f.cancel()}
        for future in futures.as_completed(finishing):
            try:
                record = future.result()
            except (futures.CancelledError, futures.process.BrokenProcessPool):
                continue
            yield finishing[future], record

    def abandon(self) -> None:
        pool = self._pool
        if pool is None:
            return
        for future in self._running:
            future.cancel()
        # Running jobs cannot be cancelled through the executor's API: end the worker processes it started
        # (ours, by their handles), then let the executor wind down.
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            if process.is_alive():
                process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


def _worker_version() -> str:
    """The fruitninja version installed where this runs (asked of every Dask worker before a study)."""
    import fruitninja

    return fruitninja.__version__


class DaskEngine(Engine):
    """Jobs on a Dask distributed cluster: the one at ``address``, or ``local_workers`` processes started here.

    Needs the ``dask`` extra (``pip install 'fruitninja[dask]'``) here and on every worker, with the same
    fruitninja version (checked before any job is sent). Each worker should run one job at a time per
    core (``dask worker ADDRESS --nthreads 1 --nworkers N``), as the local pool does.
    """

    name = "dask"

    def __init__(self, address: str | None = None, local_workers: int | None = None,
                 processes: bool = True):
        if (address is None) == (local_workers is None):
            raise ValueError("give a scheduler address or a number of local workers, not both")
        self.address = address
        self.local_workers = local_workers
        self._processes = processes
        self._client = None
        self._cluster = None
        self._futures: dict = {}
        self._handled: set = set()

    def start(self) -> None:
        try:
            import dask
            import distributed
        except ImportError as error:
            raise EngineError("Dask is not installed: pip install 'fruitninja[dask]' "
                              f"({type(error).__name__}: {error})") from error
        if self.address is not None:
            self._check_reachable()
            try:
                self._client = distributed.Client(self.address, timeout=SCHEDULER_TIMEOUT_S,
                                                  set_as_default=False)
            except (OSError, TimeoutError, ValueError) as error:
                first = (str(error).strip().splitlines() or [type(error).__name__])[0]
                raise EngineError(f"--scheduler {self.address}: no Dask scheduler answered within "
                                  f"{SCHEDULER_TIMEOUT_S:.0f} s ({first})") from error
        else:
            # A cluster of our own: localhost only, no dashboard, one job at a time per worker, and a job
            # whose worker dies as often as the local pool allows is recorded as an error.
            with dask.config.set({"distributed.scheduler.allowed-failures": MAX_WORKER_DEATHS_PER_JOB - 1}):
                self._cluster = distributed.LocalCluster(
                    n_workers=self.local_workers, threads_per_worker=1, processes=self._processes,
                    host="127.0.0.1", protocol="tcp", dashboard_address=None, silence_logs=logging.ERROR)
            self._client = distributed.Client(self._cluster, set_as_default=False)
        try:
            self._client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
        except (TimeoutError, OSError) as error:
            self.close()
            raise EngineError(f"--scheduler {self.address}: no worker joined within {WORKERS_TIMEOUT_S:.0f} s "
                              f"(start `dask worker {self.address}` on each machine)") from error
        self._check_versions()

    def _check_reachable(self) -> None:
        """Fail at once when nothing listens at the address (Dask itself retries until its timeout)."""
        parts = urlsplit(self.address)
        try:
            with socket.create_connection((parts.hostname, parts.port), timeout=SCHEDULER_TIMEOUT_S):
                pass
        except OSError as error:
            reason = error.strerror or type(error).__name__
            raise EngineError(f"--scheduler {self.address}: no Dask scheduler answers there ({reason})") from error

    def _check_versions(self) -> None:
        from fruitninja import __version__

        try:
            versions = self._client.run(_worker_version)
        except Exception as error:  # a worker without fruitninja fails to unpickle the call
            self.close()
            raise EngineError(f"the Dask workers cannot run fruitninja ({type(error).__name__}: {error}); "
                              "install it on every worker") from error
        other = sorted({v for v in versions.values() if v != __version__})
        if other:
            self.close()
            raise EngineError(f"Dask workers run fruitninja {', '.join(other)}, this machine {__version__}: "
                              "install the same version everywhere")

    @property
    def workers(self) -> int:
        if self._client is None:
            return self.local_workers or 1
        info = self._client.scheduler_info()["workers"]
        return max(1, sum(int(w.get("nthreads", 1)) for w in info.values()))

    def describe(self) -> str:
        where = self.address or "a local Dask cluster"
        return f"{self.workers} Dask worker thread{'s' if self.workers != 1 else ''} on {where}"

    def results(self, function: Callable[..., dict], jobs: list[Job]) -> Iterator[tuple[Job, dict]]:
        import distributed

        # pure=False: every job is its own task, even when two have equal arguments.
        self._futures = {self._client.submit(_call, function, job.args, pure=False): job for job in jobs}
        self._handled = set()
        for future in distributed.as_completed(list(self._futures), loop=self._client.loop):
            self._handled.add(future)
            job = self._futures[future]
            yield job, self._record_of(future)
            future.release()

    @staticmethod
    def _record_of(future) -> dict:
        from distributed import KilledWorker

        try:
            return future.result()
        except KilledWorker:
            return dict(WORKER_DIED)
        except futures.CancelledError as error:
            return _error_record(error)
        except Exception as error:  # e.g. the job could not be unpickled on the worker
            return _error_record(error)

    def finish_running(self) -> Iterator[tuple[Job, dict]]:
        import distributed

        unhandled = [f for f in self._futures if f not in self._handled]
        running_keys = {key for keys in self._client.processing().values() for key in keys}
        running = [f for f in unhandled if f.key in running_keys]
        self._client.cancel([f for f in unhandled if f.key not in running_keys])
        for future in distributed.as_completed(running, loop=self._client.loop):
            yield self._futures[future], self._record_of(future)

    def abandon(self) -> None:
        if self._client is not None:
            unfinished = [f for f in self._futures if f not in self._handled]
            if unfinished:
                self._client.cancel(unfinished, force=True)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None


# --------------------------------------------------------------------------------------------------
def run_jobs(jobs: Iterable[Job], function: Callable[..., dict], log: JsonlLog, workers: int | None = None,
             description: str = "jobs", unit: str = "job", stop_on: Callable[[dict], bool] | None = None,
             engine: Engine | None = None) -> RunOutcome:
    """Run ``function(*job.args)`` for every job on ``engine`` (default: a ``LocalPool`` of ``workers``),
    appending each record to ``log``.

    ``function`` must be importable at module level (it is pickled by name). Each record is
    ``{**job.key, "status": "ok" | "error", ...}``. When ``stop_on(record)`` is true the run stops at once
    and that record is returned in ``RunOutcome.stopped_by`` (not logged): for errors that would repeat in
    every job. Ctrl-C cancels the jobs not started, records the running ones as they finish (a second
    Ctrl-C abandons them) and returns with ``interrupted=True``. An engine given here must be started
    already (it stays open); a default one is started and closed here.
    """
    pending = list(jobs)
    own_engine = engine is None
    if own_engine:
        engine = LocalPool(workers or os.cpu_count() or 1)
        engine.start()
    outcome = RunOutcome(workers=engine.workers, engine=engine.name)
    started = time.perf_counter()
    try:
        with tqdm(total=len(pending), desc=description, unit=unit, dynamic_ncols=True, smoothing=0.1) as bar:
            if not pending:
                return outcome
            try:
                for job, record in engine.results(function, pending):
                    if stop_on is not None and stop_on(record):
                        outcome.stopped_by = {**job.key, **record}
                        engine.abandon()
                        return outcome
                    _log(outcome, log, job, record, bar)
            except KeyboardInterrupt:
                outcome.interrupted = True
                bar.write("interrupted: finishing the running job(s); Ctrl-C again to abandon them")
                try:
                    for job, record in engine.finish_running():
                        _log(outcome, log, job, record, bar)
                except KeyboardInterrupt:
                    bar.write("abandoned the running jobs")
                engine.abandon()
    finally:
        outcome.elapsed_s = time.perf_counter() - started
        if own_engine:
            engine.close()
    return outcome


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
    return " ".join(f"{k}={v}" for k, v in job.key.items() if k != "study_id")
