"""Worker loop: claim a task, keep its lease alive, run it, record the outcome.

Every claimed task ends in exactly one :class:`app.lifecycle.Outcome`, recorded by
:func:`app.lifecycle.finish` from the single ``finally`` of :meth:`Worker._run_task`
(procrastinate style): succeeded, failed (a deterministic failure of the computation,
its cause kept, not retried), storage_error (the result could not be written: its
cause kept on the task and shown in ``/api/health``, retried after a bounded
backoff), stopped (the job was cancelled), released (clean shutdown) or lost (the
lease went to another worker). A worker that dies is replaced by whoever re-claims its
task once the lease runs out. Results are written only while the worker still owns
the task (checked in the same ``BEGIN IMMEDIATE`` transaction that records them).
"""

from __future__ import annotations

import collections
import json
import logging
import math
import os
import socket
import sqlite3
import threading
import time
import traceback
import uuid

from sqlalchemy import Engine
from sqlalchemy.exc import OperationalError

from app import lifecycle, storage, worker_state
from app.core.config import Settings
from app.db import make_engine, write_engine
from app.executors import Executor, make_executor
from app.lifecycle import ClaimedTask, Kind, Outcome

log = logging.getLogger("liaison.worker")

SCHEMA_WAIT_S = 120.0  # seconds a worker waits for the migrations to appear
MAX_STEP_BATCH = 500  # step events written per flush
PARENT_PID_ENV = "LIAISON_PARENT_PID"  # set by `liaison serve` for the workers it spawns
LOOP_BACKOFF_S = (0.25, 30.0)  # first and largest wait after a failed claim loop, s
STORAGE_ERRORS = (OSError, OperationalError, sqlite3.OperationalError)  # full disk, read-only, I/O error, locked


def engine_version() -> str:
    import liaison

    return liaison.__version__


class NonFiniteResult(ValueError):
    """A computed result holds NaN or infinity where the results format needs numbers."""


def _nonfinite_keys(value, path: str = "") -> list[str]:
    if isinstance(value, float):
        return [] if math.isfinite(value) else [path or "value"]
    if isinstance(value, dict):
        return [k for key, v in value.items() for k in _nonfinite_keys(v, f"{path}.{key}" if path else str(key))]
    if isinstance(value, (list, tuple)):
        return [k for i, v in enumerate(value) for k in _nonfinite_keys(v, f"{path}[{i}]")]
    return []


def check_finite(summary: dict) -> None:
    """Raise :class:`NonFiniteResult` naming the first non-finite entries of ``summary``."""
    bad = _nonfinite_keys(summary)
    if bad:
        raise NonFiniteResult(f"the result holds non-finite values (NaN or infinity) in {', '.join(bad[:5])}; "
                              "a true coefficient near zero or an overflow in the scenario can cause this")


def describe_failure(task: ClaimedTask, exc: BaseException) -> str:
    """The message a researcher reads for a deterministic failure of ``task``."""
    import numpy as np

    from liaison.estimator import DivergenceError

    name = type(exc).__name__
    if isinstance(exc, NonFiniteResult):
        why = str(exc)
    elif isinstance(exc, DivergenceError):
        why = f"the filter diverged: every hypothesis produced non-finite values ({exc}); check the noise variances and P0"
    elif isinstance(exc, np.linalg.LinAlgError):
        why = (f"a covariance matrix stopped being positive definite ({exc}); the noise or covariance "
               "variances are probably outside a usable range")
    elif isinstance(exc, MemoryError):
        why = (f"out of memory ({exc}); the job needs more memory than this machine has: use fewer steps, "
               "trials or hypotheses, or lower LIAISON_BUDGET_MEMORY_BYTES so the budget refuses such jobs")
    elif isinstance(exc, (ZeroDivisionError, FloatingPointError, OverflowError)):
        why = f"a division by zero or an overflow ({exc}); a scenario value is probably at an extreme"
    else:
        why = f"{name}: {exc}"
    return f"{task.what}: {why}"


def storage_message(task: ClaimedTask, exc: BaseException) -> str:
    return f"storage: {task.what}: the result could not be written ({type(exc).__name__}: {exc}); retrying"


class _OnceLog:
    """Logs a repeated failure once with its traceback, then one line per change."""

    def __init__(self):
        self.last = None

    def __call__(self, what: str, exc: BaseException) -> None:
        msg = f"{type(exc).__name__}: {exc}"
        if msg != self.last:
            log.error("%s: %s\n%s", what, msg, "".join(traceback.format_exception(exc)))
        else:
            log.warning("%s again: %s", what, msg)
        self.last = msg


OWN_TRIALS_JOBS = 4  # jobs whose stored trials a worker keeps in memory for their aggregation
OWN_TRIALS_BYTES = 64 * 2**20  # at most this many bytes of them (beyond: read back from the files)


class OwnTrials:
    """The trials this worker stored, per job, as their files read back (``storage.stored_arrays``).

    The aggregation of a job reads every trial file back (verified against its sha256);
    the trials this worker wrote itself are taken from here instead, by index and the same
    sha256, which skips reading and parsing them (with one worker: all of them). Only the
    last few jobs and a bounded number of bytes are kept; a job's entries go once it is
    aggregated.
    """

    def __init__(self, max_jobs: int = OWN_TRIALS_JOBS, max_bytes: int = OWN_TRIALS_BYTES):
        self.max_jobs, self.max_bytes, self.nbytes = max_jobs, max_bytes, 0
        self._jobs: collections.OrderedDict[int, dict[int, tuple[str, dict]]] = collections.OrderedDict()
        self._lock = threading.Lock()

    def put(self, job_id: int, index: int, sha256: str, arrays: dict) -> None:
        size = sum(a.nbytes for a in arrays.values())
        with self._lock:
            self._jobs.setdefault(job_id, {})
            self._jobs.move_to_end(job_id)
            while len(self._jobs) > self.max_jobs or (self.nbytes + size > self.max_bytes and len(self._jobs) > 1):
                self._evict(next(iter(self._jobs)))
            if self.nbytes + size <= self.max_bytes:
                old = self._jobs[job_id].get(index)
                self.nbytes -= 0 if old is None else sum(a.nbytes for a in old[1].values())
                self._jobs[job_id][index] = (sha256, arrays)
                self.nbytes += size

    def get(self, job_id: int, index: int, sha256: str) -> dict | None:
        with self._lock:
            entry = self._jobs.get(job_id, {}).get(index)
        return entry[1] if entry is not None and entry[0] == sha256 else None

    def drop(self, job_id: int) -> None:
        with self._lock:
            self._evict(job_id)

    def _evict(self, job_id: int) -> None:
        for _, arrays in self._jobs.pop(job_id, {}).values():
            self.nbytes -= sum(a.nbytes for a in arrays.values())


class LeaseKeeper:
    """Renews one task's lease, flushes its step events and watches for cancellation.

    ``state`` becomes :attr:`Outcome.lost` (another worker owns the task now) or
    :attr:`Outcome.stopped` (the job was cancelled, failed or deleted); ``should_stop``
    turns True on either, or when the worker is shutting down. It has no thread of its own:
    its claim loop's :class:`Ticker` calls :meth:`safe_tick`.
    """

    def __init__(self, engine: Engine, task: ClaimedTask, worker_id: str, settings: Settings,
                 shutdown: threading.Event, orphaned=lambda: False):
        self.engine, self.wengine = engine, write_engine(engine)
        self.task, self.worker_id, self.settings, self.shutdown = task, worker_id, settings, shutdown
        self.orphaned = orphaned
        self.state: Outcome | None = None
        self._steps: collections.deque[dict] = collections.deque()
        self._last_renew = time.monotonic()
        self._log = _OnceLog()

    def push_step(self, event: dict) -> None:
        self._steps.append(event)

    def should_stop(self) -> bool:
        return self.state is not None or self.shutdown.is_set()

    def safe_tick(self) -> None:
        try:
            self.tick()
        except Exception as exc:  # a busy or full database must not kill the lease thread
            self._log(f"lease tick of task {self.task.task_id}", exc)

    def tick(self, final: bool = False) -> None:
        self.orphaned()  # sets shutdown: the task is handed back
        renew_due = time.monotonic() - self._last_renew >= self.settings.heartbeat_period_s
        steps = []
        while self._steps and len(steps) < MAX_STEP_BATCH * (10 if final else 1):
            steps.append(self._steps.popleft())
        if not (renew_due or steps):
            with self.engine.connect() as conn:
                if lifecycle.job_should_stop(conn, job_id=self.task.job_id):
                    self.state = Outcome.stopped
                conn.rollback()
            return
        with self.wengine.begin() as conn:
            if not lifecycle.owns(conn, task_id=self.task.task_id, worker_id=self.worker_id):
                self.state = Outcome.lost
                return
            if lifecycle.job_should_stop(conn, job_id=self.task.job_id):
                self.state = Outcome.stopped
                return
            if steps:
                lifecycle.add_step_events(conn, job_id=self.task.job_id, steps=steps)
            if renew_due:
                lifecycle.renew_lease(conn, task_id=self.task.task_id, worker_id=self.worker_id,
                                      lease_s=self.settings.lease_s)
        if renew_due:
            self._last_renew = time.monotonic()

    def drain(self) -> list[dict]:
        """The step events not written yet (at most a final batch)."""
        steps = []
        while self._steps and len(steps) < MAX_STEP_BATCH * 10:
            steps.append(self._steps.popleft())
        return steps


class Ticker(threading.Thread):
    """One long-lived thread per claim loop that ticks the :class:`LeaseKeeper` of the task
    that loop is running (every ``period`` s), so a task costs no thread start and join:
    under load, waiting for a new thread to be scheduled took milliseconds a trial."""

    def __init__(self, period: float, name: str):
        super().__init__(name=name, daemon=True)
        self.period = period
        self._cond = threading.Condition()
        self._keeper: LeaseKeeper | None = None
        self._busy = False

    def attach(self, keeper: LeaseKeeper) -> None:
        """Tick ``keeper`` from ``period`` s from now on."""
        with self._cond:
            self._keeper = keeper
            self._cond.notify_all()

    def detach(self) -> None:
        """Stop ticking; returns once a tick under way has ended (no tick runs after this)."""
        with self._cond:
            self._keeper = None
            self._cond.notify_all()
            while self._busy:
                self._cond.wait()

    def run(self) -> None:
        with self._cond:
            while True:
                while self._keeper is None:
                    self._cond.wait()
                keeper = self._keeper
                self._cond.wait(self.period)  # attach and detach wake it early
                if self._keeper is not keeper:
                    continue
                self._busy = True
                self._cond.release()
                try:
                    keeper.safe_tick()
                finally:
                    self._cond.acquire()
                    self._busy = False
                    self._cond.notify_all()


class Worker:
    """One worker: ``executor.slots`` claim loops over one SQLite database."""

    def __init__(self, settings: Settings, executor: Executor | None = None, worker_id: str | None = None,
                 engine: Engine | None = None):
        self.settings = settings
        self.engine = engine or make_engine(settings)
        self.wengine = write_engine(self.engine)
        self.executor = executor or make_executor(settings)
        self.worker_id = worker_id or f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self.shutdown = threading.Event()
        self.version = engine_version()
        self.own_trials = OwnTrials()
        self._local = threading.local()  # each claim loop's Ticker
        parent = os.environ.get(PARENT_PID_ENV)
        self.parent_pid = int(parent) if parent and parent.isdigit() else None

    def orphaned(self) -> bool:
        """True once the ``liaison serve`` that spawned this worker has died (then we stop)."""
        if self.parent_pid is not None and os.getppid() != self.parent_pid:
            log.warning("worker %s: parent %s is gone; stopping", self.worker_id, self.parent_pid)
            self.shutdown.set()
            return True
        return False

    # --- loop --------------------------------------------------------------------
    def run(self, *, idle_exit: bool = False) -> int:
        """Claim and run tasks until ``shutdown`` is set (or, with ``idle_exit``, the queue is empty).
        While it waits for the schema and warms up, ``/api/health`` counts it as starting."""
        worker_state.mark(self.settings.data_dir, self.worker_id, "starting")
        try:
            self.wait_for_schema()
            self.sweep()
            self.warm_up()
            worker_state.mark(self.settings.data_dir, self.worker_id, "ready")
            threads = [threading.Thread(target=self._loop, args=(idle_exit,), name=f"slot-{k}", daemon=True)
                       for k in range(1, self.executor.slots)]
            for t in threads:
                t.start()
            self._loop(idle_exit)
            for t in threads:
                t.join()
            self.executor.close()
        finally:
            worker_state.clear(self.settings.data_dir, self.worker_id)
        return 0

    def warm_up(self) -> None:
        """Let the executor load the engine before the first claim (a local one compiles or
        loads its Numba kernels); a failure here only costs the first task that time."""
        warm = getattr(self.executor, "warm_up", None)
        if warm is None or self.shutdown.is_set():
            return
        t0 = time.perf_counter()
        try:
            warm()
        except Exception as exc:  # noqa: BLE001 - never a reason not to work
            log.warning("worker %s: warm-up failed (%s: %s); the first task loads the engine instead",
                        self.worker_id, type(exc).__name__, exc)
            return
        log.info("worker %s: engine warmed up in %.2f s", self.worker_id, time.perf_counter() - t0)

    def sweep(self) -> None:
        """Delete temporary result files that a killed writer left behind."""
        try:
            for tmp in storage.sweep_temp(self.settings.data_dir, older_than_s=2 * self.settings.lease_s):
                log.info("removed a stale temporary file %s", tmp)
        except OSError as exc:
            log.warning("could not sweep temporary files: %s", exc)

    def _loop(self, idle_exit: bool) -> None:
        failures, report = 0, _OnceLog()
        while not self.shutdown.is_set() and not self.orphaned():
            try:
                worked = self.run_once()
                failures = 0
            except Exception as exc:  # the database cannot be read or written: wait longer each time
                failures += 1
                report(f"worker {self.worker_id}: claim loop failed ({failures} in a row)", exc)
                first, cap = LOOP_BACKOFF_S
                self.shutdown.wait(min(cap, max(first, self.settings.poll_s) * 2 ** (failures - 1)))
                if idle_exit:
                    return
                continue
            if not worked:
                if idle_exit:
                    return
                self.shutdown.wait(self.settings.poll_s)

    def wait_for_schema(self) -> None:
        from sqlalchemy import inspect

        deadline = time.monotonic() + SCHEMA_WAIT_S
        while True:
            if inspect(self.engine).has_table("task"):
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"no schema in {self.settings.db_path}: run the migrations first")
            log.info("waiting for the database schema (migrations) ...")
            time.sleep(1.0)

    def run_once(self) -> bool:
        """Claim one task and run it to a recorded outcome. False if there was none."""
        with self.wengine.begin() as conn:
            task = lifecycle.claim(conn, worker_id=self.worker_id, lease_s=self.settings.lease_s,
                                   max_attempts=self.settings.max_attempts, engine_version=self.version)
        if task is None:
            return False
        log.info("worker %s claimed %s of job %s (attempt %s)", self.worker_id, task.what, task.job_id, task.attempts)
        while task is not None:
            task = self._run_task(task)
        return True

    # --- one task ------------------------------------------------------------------
    def _run_task(self, task: ClaimedTask) -> ClaimedTask | None:
        """Run one task to its outcome; returns the job's aggregate task if this worker just claimed it."""
        from liaison.montecarlo import Cancelled

        keeper = LeaseKeeper(self.engine, task, self.worker_id, self.settings, self.shutdown, self.orphaned)
        ticker = self._ticker()
        ticker.attach(keeper)
        outcome, error, pending = Outcome.released, None, None  # released: an interrupt hands the task back
        try:
            if task.attempts > 1:
                storage.discard_temps_of(self.settings.data_dir, self._rel(task))  # a dead writer's partial file
            data, summary, arrays = self._compute(task, keeper)
            pending = self._write_temp(task, data, summary) + (arrays,)
            outcome = Outcome.succeeded
        except Cancelled:
            outcome = keeper.state or Outcome.released
        except STORAGE_ERRORS as exc:
            outcome, error = Outcome.storage_error, storage_message(task, exc)
        except Exception as exc:
            outcome, error = Outcome.failed, describe_failure(task, exc)
            log.error("job %s failed: %s\n%s", task.job_id, error, traceback.format_exc())
        finally:
            ticker.detach()
            steps = keeper.drain()
            next_task = self._finish(task, outcome, error, pending, steps if keeper.state is None else None)
        return next_task

    def _ticker(self) -> Ticker:
        ticker = getattr(self._local, "ticker", None)
        if ticker is None:
            ticker = self._local.ticker = Ticker(self.settings.flush_s, f"lease-{threading.current_thread().name}")
            ticker.start()
        return ticker

    def _rel(self, task: ClaimedTask) -> str:
        if task.kind is Kind.trial:
            return storage.trial_rel(task.job_id, task.trial_index)
        return storage.results_rel(task.job_id)

    def _compute(self, task: ClaimedTask, keeper: LeaseKeeper) -> tuple[bytes, dict]:
        compute = {Kind.trial: self._compute_trial, Kind.aggregate: self._compute_aggregate,
                   Kind.bound: self._compute_bound}[task.kind]
        data, summary, *arrays = compute(task, keeper)
        check_finite(summary)
        return data, summary, arrays[0] if arrays else None

    def _compute_trial(self, task: ClaimedTask, keeper: LeaseKeeper):
        from liaison.scenario import Scenario

        scenario = Scenario.model_validate_json(task.scenario_json)
        result = self.executor.run(scenario, task.trial_index, task.seed,
                                   on_step=keeper.push_step, should_stop=keeper.should_stop)
        arrays = result.to_arrays()
        return storage.npz_bytes(arrays), result.summary(), arrays

    def _compute_aggregate(self, task: ClaimedTask, keeper: LeaseKeeper):
        from liaison.metrics import aggregate
        from liaison.montecarlo import TrialResult
        from liaison.scenario import Scenario

        scenario = Scenario.model_validate_json(task.scenario_json)
        with self.engine.connect() as conn:
            files = lifecycle.trial_files(conn, job_id=task.job_id)
        if len(files) != task.trials:
            raise RuntimeError(f"{len(files)} of {task.trials} trials are stored")
        trials = [TrialResult.from_arrays(self.own_trials.get(task.job_id, index, sha) or
                                          storage.load_npz(storage.read_verified(self.settings.data_dir, rel, sha)))
                  for index, rel, sha in files]
        self.own_trials.drop(task.job_id)
        results = aggregate(scenario, trials, seed=task.seed)
        try:
            data = json.dumps(results, separators=(",", ":"), allow_nan=False).encode()
        except ValueError:
            check_finite(results)
            raise
        return data, results["summary"]

    def _compute_bound(self, task: ClaimedTask, keeper: LeaseKeeper):
        """A bounds-only study cell: the trial-matched bound along the anomalies of its trials
        0..N-1 (N = the scenario's trials), computed here in batches of bounded memory
        (:func:`liaison.study.cell_bounds`); a cancel stops it within one step."""
        from liaison.scenario import Scenario
        from liaison.study import bounds_record, cell_bounds

        scenario = Scenario.model_validate_json(task.scenario_json)
        sigma = cell_bounds(scenario, scenario.trials, task.seed, should_stop=keeper.should_stop)
        record = bounds_record(scenario, sigma)
        sigma_json = [[float(v) if math.isfinite(v) else None for v in row] for row in sigma]
        data = json.dumps({"summary": record, "crlb_sigma_J": sigma_json, "J_names": scenario.estimated},
                          separators=(",", ":"), allow_nan=False).encode()
        return data, record

    def _write_temp(self, task: ClaimedTask, data: bytes, summary: dict) -> tuple[lifecycle.Stored, os.PathLike]:
        rel = self._rel(task)
        tmp = storage.write_temp(self.settings.data_dir, rel, data, tag=f"{os.getpid()}-{task.task_id}-{task.attempts}")
        publish = lambda: storage.publish(tmp, self.settings.data_dir, rel)  # noqa: E731
        return lifecycle.Stored(rel=rel, sha256=storage.sha256_bytes(data), summary=summary, publish=publish), tmp

    def _finish(self, task: ClaimedTask, outcome: Outcome, error: str | None, pending,
                steps: list[dict] | None = None) -> ClaimedTask | None:
        """Record ``outcome``; a write that fails here (publishing, the database) becomes a storage error.

        Returns the task this worker claimed in the same transaction, if any: the job's
        aggregate after its last trial, or else, after a success, the next task of the
        queue (one transaction per trial instead of three: the last step events, the
        result and the next claim)."""
        stored, tmp, arrays = pending if pending is not None else (None, None, None)
        try:
            try:
                recorded, next_task = self._record(task, outcome, error, stored, steps, chain=True)
            except STORAGE_ERRORS as exc:
                log.error("job %s: recording %s failed: %s", task.job_id, outcome.value, exc)
                recorded, next_task = self._record(task, Outcome.storage_error, storage_message(task, exc), None)
        finally:
            if tmp is not None:
                storage.discard(tmp)
        if recorded is Outcome.succeeded and arrays is not None:
            self.own_trials.put(task.job_id, task.trial_index, stored.sha256, storage.stored_arrays(arrays))
        log.info("task %s (%s of job %s): %s%s", task.task_id, task.what, task.job_id, recorded.value,
                 f" ({error})" if error else "")
        if next_task is not None and next_task.kind is not Kind.aggregate:
            log.info("worker %s claimed %s of job %s (attempt %s)", self.worker_id, next_task.what, next_task.job_id,
                     next_task.attempts)
        return next_task

    def _record(self, task, outcome, error, stored, steps=None, chain=False):
        with self.wengine.begin() as conn:
            recorded, next_task = lifecycle.finish(conn, task, outcome, error, worker_id=self.worker_id, stored=stored,
                                                   lease_s=self.settings.lease_s, steps=steps)
            if chain and next_task is None and recorded is Outcome.succeeded and not self.shutdown.is_set() \
                    and not self.orphaned():
                try:  # in a savepoint: a failed claim must not take the result it follows with it
                    with conn.begin_nested():
                        next_task = lifecycle.claim(conn, worker_id=self.worker_id, lease_s=self.settings.lease_s,
                                                    max_attempts=self.settings.max_attempts,
                                                    engine_version=self.version)
                except STORAGE_ERRORS as exc:
                    log.warning("worker %s: claiming the next task with the result of task %s failed (%s: %s); "
                                "the claim loop tries again", self.worker_id, task.task_id, type(exc).__name__, exc)
                    next_task = None
            return recorded, next_task
