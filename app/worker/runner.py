"""Worker loop: claim a task, keep its lease alive, run it, record the outcome.

Every claimed task ends in exactly one recorded state (procrastinate style): succeeded,
failed (message kept), cancelled, released back to the queue (clean shutdown) or, if
the worker dies, re-claimed by another worker once its lease runs out. Results are
written only while the worker still owns the task (checked in the same
``BEGIN IMMEDIATE`` transaction that records them).
"""

from __future__ import annotations

import collections
import json
import logging
import os
import socket
import threading
import time
import traceback
import uuid

from sqlalchemy import Engine

from app import crud, storage
from app.core.config import Settings
from app.db import make_engine, write_engine
from app.executors import Executor, make_executor

log = logging.getLogger("liaison.worker")

SCHEMA_WAIT_S = 120.0  # seconds a worker waits for the migrations to appear
MAX_STEP_BATCH = 500  # step events written per flush
PARENT_PID_ENV = "LIAISON_PARENT_PID"  # set by `liaison serve` for the workers it spawns


def engine_version() -> str:
    import liaison

    return liaison.__version__


class LeaseKeeper(threading.Thread):
    """Renews one task's lease, flushes its step events and watches for cancellation.

    ``state`` becomes ``"lost"`` (another worker owns the task now) or ``"stop"`` (the
    job was cancelled, failed or deleted); ``should_stop`` turns True on either, or
    when the worker is shutting down.
    """

    def __init__(self, engine: Engine, task: crud.ClaimedTask, worker_id: str, settings: Settings,
                 shutdown: threading.Event, orphaned=lambda: False):
        super().__init__(name=f"lease-{task.task_id}", daemon=True)
        self.engine, self.wengine = engine, write_engine(engine)
        self.task, self.worker_id, self.settings, self.shutdown = task, worker_id, settings, shutdown
        self.orphaned = orphaned
        self.state = "ok"
        self._steps: collections.deque[dict] = collections.deque()
        self._done = threading.Event()
        self._last_renew = time.monotonic()

    def push_step(self, event: dict) -> None:
        self._steps.append(event)

    def should_stop(self) -> bool:
        return self.state != "ok" or self.shutdown.is_set()

    def run(self) -> None:
        while not self._done.wait(self.settings.flush_s):
            try:
                self.tick()
            except Exception:  # a busy database must not kill the lease thread
                log.exception("lease tick failed for task %s", self.task.task_id)

    def tick(self, final: bool = False) -> None:
        self.orphaned()  # sets shutdown: the task is handed back
        renew_due = time.monotonic() - self._last_renew >= self.settings.heartbeat_period_s
        steps = []
        while self._steps and len(steps) < MAX_STEP_BATCH * (10 if final else 1):
            steps.append(self._steps.popleft())
        if not (renew_due or steps):
            with self.engine.connect() as conn:
                if crud.job_should_stop(conn, job_id=self.task.job_id):
                    self.state = "stop"
                conn.rollback()
            return
        with self.wengine.begin() as conn:
            if not crud.owns(conn, task_id=self.task.task_id, worker_id=self.worker_id):
                self.state = "lost"
                return
            if crud.job_should_stop(conn, job_id=self.task.job_id):
                self.state = "stop"
                return
            if steps:
                crud.add_step_events(conn, job_id=self.task.job_id, steps=steps)
            if renew_due:
                crud.renew_lease(conn, task_id=self.task.task_id, worker_id=self.worker_id,
                                 lease_s=self.settings.lease_s)
        if renew_due:
            self._last_renew = time.monotonic()

    def finish(self, flush: bool) -> None:
        """Stop the thread; with ``flush`` write the remaining step events first."""
        self._done.set()
        self.join()
        if flush and self.state == "ok" and self._steps:
            self.tick(final=True)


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
        """Claim and run tasks until ``shutdown`` is set (or, with ``idle_exit``, the queue is empty)."""
        self.wait_for_schema()
        threads = [threading.Thread(target=self._loop, args=(idle_exit,), name=f"slot-{k}", daemon=True)
                   for k in range(1, self.executor.slots)]
        for t in threads:
            t.start()
        self._loop(idle_exit)
        for t in threads:
            t.join()
        self.executor.close()
        return 0

    def _loop(self, idle_exit: bool) -> None:
        while not self.shutdown.is_set() and not self.orphaned():
            try:
                worked = self.run_once()
            except Exception:
                log.exception("worker %s: claim failed; retrying", self.worker_id)
                worked = False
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
            task = crud.claim_task(conn, worker_id=self.worker_id, lease_s=self.settings.lease_s,
                                   max_attempts=self.settings.max_attempts, engine_version=self.version)
        if task is None:
            return False
        log.info("worker %s claimed %s %s of job %s (attempt %s)", self.worker_id, task.kind,
                 task.trial_index, task.job_id, task.attempts)
        while task is not None:
            task = self._run_task(task)
        return True

    # --- one task ------------------------------------------------------------------
    def _run_task(self, task: crud.ClaimedTask) -> crud.ClaimedTask | None:
        """Run one task; returns the job's aggregate task if this worker just claimed it."""
        from liaison.montecarlo import Cancelled

        keeper = LeaseKeeper(self.engine, task, self.worker_id, self.settings, self.shutdown, self.orphaned)
        keeper.start()
        try:
            if task.kind == "trial":
                outcome = self._compute_trial(task, keeper)
            else:
                outcome = self._compute_aggregate(task, keeper)
        except Cancelled:
            keeper.finish(flush=False)
            self._after_stop(task, keeper)
            return None
        except Exception as exc:
            keeper.finish(flush=False)
            what = f"trial {task.trial_index}" if task.kind == "trial" else "aggregation"
            message = f"{what}: {type(exc).__name__}: {exc}"
            log.error("job %s failed: %s\n%s", task.job_id, message, traceback.format_exc())
            with self.wengine.begin() as conn:
                if crud.owns(conn, task_id=task.task_id, worker_id=self.worker_id):
                    crud.fail_job(conn, job_id=task.job_id, task_id=task.task_id, error=message)
            return None
        keeper.finish(flush=True)
        return self._record(task, keeper, outcome)

    def _after_stop(self, task, keeper: LeaseKeeper) -> None:
        with self.wengine.begin() as conn:
            if keeper.state == "stop":
                crud.set_task_cancelled(conn, task_id=task.task_id, worker_id=self.worker_id)
            elif keeper.state == "ok":  # shutting down: hand the task back now
                crud.release_task(conn, task_id=task.task_id, worker_id=self.worker_id)
        log.info("task %s of job %s stopped (%s)", task.task_id, task.job_id,
                 "shutdown" if keeper.state == "ok" else keeper.state)

    def _compute_trial(self, task: crud.ClaimedTask, keeper: LeaseKeeper):
        from liaison.scenario import Scenario

        scenario = Scenario.model_validate_json(task.scenario_json)
        result = self.executor.run(scenario, task.trial_index, task.seed,
                                   on_step=keeper.push_step, should_stop=keeper.should_stop)
        data = storage.npz_bytes(result.to_arrays())
        return data, result.summary()

    def _compute_aggregate(self, task: crud.ClaimedTask, keeper: LeaseKeeper):
        from liaison.metrics import aggregate
        from liaison.montecarlo import TrialResult
        from liaison.scenario import Scenario

        scenario = Scenario.model_validate_json(task.scenario_json)
        with self.engine.connect() as conn:
            files = crud.trial_files(conn, job_id=task.job_id)
        if len(files) != task.trials:
            raise RuntimeError(f"{len(files)} of {task.trials} trials are stored")
        trials = [TrialResult.from_arrays(storage.load_npz(storage.read_verified(self.settings.data_dir, rel, sha)))
                  for _, rel, sha in files]
        results = aggregate(scenario, trials, seed=task.seed)
        data = json.dumps(results, separators=(",", ":"), allow_nan=False).encode()
        return data, results["summary"]

    def _record(self, task: crud.ClaimedTask, keeper: LeaseKeeper, outcome) -> crud.ClaimedTask | None:
        data, summary = outcome
        sha = storage.sha256_bytes(data)
        rel = storage.trial_rel(task.job_id, task.trial_index) if task.kind == "trial" else storage.results_rel(task.job_id)
        tmp = storage.write_temp(self.settings.data_dir, rel, data, tag=f"{os.getpid()}-{task.task_id}-{task.attempts}")
        next_task = None
        try:
            with self.wengine.begin() as conn:
                if task.kind == "trial":
                    status, next_task = crud.finish_trial(conn, task=task, worker_id=self.worker_id, npz_rel=rel,
                                                          npz_sha256=sha, summary=summary,
                                                          lease_s=self.settings.lease_s)
                else:
                    status = crud.finish_aggregate(conn, task=task, worker_id=self.worker_id, results_rel=rel,
                                                   results_sha256=sha, summary=summary)
                if status == "ok":
                    storage.publish(tmp, self.settings.data_dir, rel)  # before commit: never a row without its file
        finally:
            storage.discard(tmp)
        log.info("task %s (%s %s of job %s): %s", task.task_id, task.kind, task.trial_index, task.job_id, status)
        return next_task
