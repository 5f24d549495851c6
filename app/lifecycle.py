"""The job lifecycle, in one place: its vocabulary, its SQL and its final decisions.

A job is ``queued`` until a worker claims one of its tasks, ``running`` until its
aggregate task succeeds (``succeeded``), one of its tasks fails (``failed``), or it is
cancelled (``cancelled``). Each task (a trial, or the job's final aggregation) is
claimed with a lease and always ends in one :class:`Outcome`, recorded by
:func:`finish`, which the worker calls from a single ``finally`` (as procrastinate's
``_process_job`` does).

Every status and outcome is an enum bound as an SQL parameter (``WHERE status IN
(:queued, :running)``), so a typo is an error, not a silent mismatch. All SQL is
parameterised; no user input is ever formatted into a statement. Writers call these
inside one ``BEGIN IMMEDIATE`` transaction, so each helper's effects commit or roll
back together with the file publication the caller does before commit.
"""

from __future__ import annotations

import enum
import functools
import hashlib
import json
import time
from dataclasses import dataclass
from typing import Any, Callable

from sqlalchemy import Connection, text

from liaison.scenario import Scenario

STORAGE_BACKOFF_S = (1.0, 60.0)  # first and largest wait before a task retries after a storage failure, s


class Status(str, enum.Enum):
    """A job's or a task's state. One word per state, everywhere."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


FINAL = (Status.succeeded, Status.failed, Status.cancelled)
ACTIVE = (Status.queued, Status.running)


class Kind(str, enum.Enum):
    trial = "trial"
    aggregate = "aggregate"
    bound = "bound"  # a bounds-only study cell: the Cramer-Rao bound over the trials' anomalies, no trials


FINAL_KINDS = (Kind.aggregate, Kind.bound)  # a task whose success finishes its job


class Outcome(str, enum.Enum):
    """How one claimed task ended, as decided by the worker."""

    succeeded = "succeeded"  # computed and stored
    failed = "failed"  # a deterministic failure of the computation: the job fails, no retry
    storage_error = "storage_error"  # the result could not be written: retried after a bounded backoff
    stopped = "stopped"  # the job was cancelled, failed or deleted meanwhile
    released = "released"  # the worker is shutting down: back to the queue, attempt not counted
    lost = "lost"  # another worker owns the task now: nothing is written


_WORDS = {s.name: s.value for s in Status} | {f"k_{k.name}": k.value for k in Kind}


def _bind(**params) -> dict:
    """Bound parameters: every status and kind word by name, enums as their values."""
    return _WORDS | {k: (v.value if isinstance(v, enum.Enum) else v) for k, v in params.items()}


text = functools.lru_cache(maxsize=256)(text)  # one parsed TextClause per statement (they are reusable)


def db_now() -> str:
    """Now (UTC) in the storage format of SQLAlchemy's SQLite DATETIME, for raw SQL binds."""
    from datetime import datetime, timezone

    return datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")


def canonical_json(scenario: Scenario) -> str:
    return json.dumps(scenario.model_dump(mode="json"), sort_keys=True, separators=(",", ":"), allow_nan=False)


def content_sha256(canonical: str) -> str:
    return hashlib.sha256(canonical.encode()).hexdigest()


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)  # json.dumps would build one per call


def dumps(data: Any) -> str:
    """Compact JSON, NaN refused (``json.dumps(data, separators=(",", ":"), allow_nan=False)``)."""
    return _ENCODER.encode(data)


# --- events ------------------------------------------------------------------------

def add_event(conn: Connection, *, job_id: int, type: str, data: dict | str, trial_index: int | None = None) -> None:
    """``data``: a dict, or its JSON already encoded with :func:`dumps`."""
    conn.execute(text("INSERT INTO event (job_id, type, trial_index, data, created_at) VALUES (:j, :t, :i, :d, :c)"),
                 _bind(j=job_id, t=type, i=trial_index, d=data if isinstance(data, str) else dumps(data), c=time.time()))


def add_progress_event(conn: Connection, *, job_id: int, row=None) -> None:
    """``row``: the job's (status, trials_done, trials) if the caller just read them."""
    if row is None:
        row = conn.execute(text("SELECT status, trials_done, trials FROM job WHERE id = :j"), _bind(j=job_id)).one()
    add_event(conn, job_id=job_id, type="progress",
              data={"job_id": job_id, "status": row.status, "trials_done": row.trials_done, "trials_total": row.trials})


def add_status_event(conn: Connection, *, job_id: int) -> None:
    row = conn.execute(text("SELECT status, error FROM job WHERE id = :j"), _bind(j=job_id)).one()
    add_event(conn, job_id=job_id, type="status", data={"job_id": job_id, "status": row.status, "error": row.error})


def add_step_events(conn: Connection, *, job_id: int, steps: list[dict]) -> None:
    """One ``step`` event per filter step (a trial writes one per step: hundreds per second
    per worker, so the rows go straight to the driver's ``executemany``)."""
    if not steps:
        return
    now, j, enc = time.time(), int(job_id), _ENCODER.encode
    conn.exec_driver_sql("INSERT INTO event (job_id, type, trial_index, data, created_at) VALUES (?, 'step', ?, ?, ?)",
                         [(j, int(s.get("trial", -1)), enc(s), now) for s in steps])


def _changed(conn: Connection, job_id: int) -> None:
    add_progress_event(conn, job_id=job_id)
    add_status_event(conn, job_id=job_id)


# --- jobs (API side) ---------------------------------------------------------------

def insert_job(conn: Connection, *, scenario: Scenario, preset: str | None, scenario_id: int | None,
               engine_version: str) -> int:
    """Insert a queued job, its trial tasks and its aggregate task, and a progress event."""
    canonical = canonical_json(scenario)
    job_id = conn.execute(
        text("INSERT INTO job (name, preset, trials, seed, engine_version, scenario_sha256, status, scenario_id, "
             "scenario_json, trials_done, cancel_requested, created_at) "
             "VALUES (:name, :preset, :trials, :seed, :ev, :sha, :queued, :sid, :sj, 0, 0, :now) RETURNING id"),
        _bind(name=scenario.name, preset=preset, trials=scenario.trials, seed=scenario.seed, ev=engine_version,
              sha=content_sha256(canonical), sid=scenario_id, sj=canonical, now=db_now()),
    ).scalar_one()
    rows = [_bind(j=job_id, k=Kind.trial, i=i) for i in range(scenario.trials)] + [_bind(j=job_id, k=Kind.aggregate, i=-1)]
    conn.execute(text("INSERT INTO task (job_id, kind, trial_index, status, attempts, storage_failures) "
                      "VALUES (:j, :k, :i, :queued, 0, 0)"), rows)
    add_progress_event(conn, job_id=job_id)
    return job_id


@dataclass(frozen=True)
class PreparedJob:
    """A job's row values computed before the write lock is taken (see :func:`insert_prepared`)."""

    name: str
    trials: int  # 0 for a bounds-only job
    seed: int
    canonical: str
    sha256: str


def prepare_job(scenario: Scenario, bound: bool = False) -> PreparedJob:
    canonical = canonical_json(scenario)
    return PreparedJob(scenario.name, 0 if bound else scenario.trials, scenario.seed, canonical,
                       content_sha256(canonical))


def insert_prepared(conn: Connection, jobs: list[PreparedJob], *, preset: str | None, engine_version: str,
                    bound: bool) -> list[int]:
    """Insert many queued jobs at once (a study's cells), as :func:`insert_job` would one by one,
    with one ``executemany`` per table. ``bound``: bounds-only jobs (``trials`` 0, one ``bound``
    task computing the Cramer-Rao bound along the anomalies of the scenario's trials 0..N-1).
    Their ids follow the largest id ever used (inside BEGIN IMMEDIATE nobody else inserts)."""
    start = 1 + conn.execute(text("SELECT MAX(COALESCE((SELECT seq FROM sqlite_sequence WHERE name = 'job'), 0), "
                                  "COALESCE((SELECT MAX(id) FROM job), 0))")).scalar_one()
    ids = list(range(start, start + len(jobs)))
    now, t = db_now(), time.time()
    q, raw = Status.queued.value, conn.exec_driver_sql
    raw("INSERT INTO job (id, name, preset, trials, seed, engine_version, scenario_sha256, status, scenario_id, "
        "scenario_json, trials_done, cancel_requested, created_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, NULL, ?, 0, 0, ?)",
        [(i, j.name, preset, j.trials, j.seed, engine_version, j.sha256, q, j.canonical, now) for i, j in zip(ids, jobs)])
    if bound:
        tasks = [(i, Kind.bound.value, -1, q) for i in ids]
    else:
        tasks = [(i, Kind.trial.value, k, q) for i, j in zip(ids, jobs) for k in range(j.trials)]
        tasks += [(i, Kind.aggregate.value, -1, q) for i in ids]
    raw("INSERT INTO task (job_id, kind, trial_index, status, attempts, storage_failures) VALUES (?, ?, ?, ?, 0, 0)",
        tasks)
    raw("INSERT INTO event (job_id, type, trial_index, data, created_at) VALUES (?, 'progress', NULL, ?, ?)",
        [(i, dumps({"job_id": i, "status": q, "trials_done": 0, "trials_total": j.trials}), t)
         for i, j in zip(ids, jobs)])
    return ids


def cancel_jobs_of_study(conn: Connection, *, study_id: int) -> int:
    """Cancel every queued or running job of a study's cells in a few set-based statements
    (as :func:`cancel_job` does one by one). Returns how many were cancelled."""
    cells = "SELECT job_id FROM study_cell WHERE study_id = :s AND job_id IS NOT NULL"
    rows = conn.execute(text(f"UPDATE job SET status = :cancelled, cancel_requested = 1, finished_at = :now, "
                             f"error = COALESCE(error, 'cancelled by request') WHERE id IN ({cells}) "
                             f"AND status IN (:queued, :running) RETURNING id, trials_done, trials, error"),
                        _bind(s=study_id, now=db_now())).all()
    conn.execute(text(f"UPDATE task SET status = :cancelled, finished_at = :now WHERE status = :queued "
                      f"AND job_id IN ({cells})"), _bind(s=study_id, now=db_now()))
    t, c = time.time(), Status.cancelled.value
    if rows:
        conn.exec_driver_sql(
            "INSERT INTO event (job_id, type, trial_index, data, created_at) VALUES (?, ?, NULL, ?, ?)",
            [(r.id, "progress", dumps({"job_id": r.id, "status": c, "trials_done": r.trials_done,
                                       "trials_total": r.trials}), t) for r in rows]
            + [(r.id, "status", dumps({"job_id": r.id, "status": c, "error": r.error}), t) for r in rows])
    return len(rows)


def cancel_job(conn: Connection, *, job_id: int) -> Status | None:
    """Cancel a queued or running job. Returns the job's status before, or None if unknown.

    Queued tasks are cancelled now; a running trial is stopped by its worker, which
    sees ``cancel_requested`` at its next check (every ``flush_s`` seconds).
    """
    row = conn.execute(text("SELECT status FROM job WHERE id = :j"), _bind(j=job_id)).one_or_none()
    if row is None:
        return None
    if Status(row.status) in FINAL:
        return Status(row.status)
    conn.execute(text("UPDATE job SET status = :cancelled, cancel_requested = 1, finished_at = :now, "
                      "error = COALESCE(error, 'cancelled by request') WHERE id = :j"), _bind(j=job_id, now=db_now()))
    _close_queued(conn, job_id)
    _changed(conn, job_id)
    return Status(row.status)


def _close_queued(conn: Connection, job_id: int) -> None:
    conn.execute(text("UPDATE task SET status = :cancelled, finished_at = :now WHERE job_id = :j AND status = :queued"),
                 _bind(j=job_id, now=db_now()))


# --- the queue (worker side) ---------------------------------------------------------------

@dataclass(frozen=True)
class ClaimedTask:
    task_id: int
    job_id: int
    kind: Kind
    trial_index: int
    attempts: int
    seed: int
    trials: int
    scenario_json: str

    @property
    def what(self) -> str:
        return {Kind.trial: f"trial {self.trial_index}", Kind.aggregate: "aggregation", Kind.bound: "bound"}[self.kind]


_CLAIM_SQL = text("""
UPDATE task
   SET status = :running, worker_id = :w, lease_expires_at = :exp, heartbeat_at = :now,
       attempts = attempts + 1, started_at = COALESCE(started_at, :dt), engine_version = :ev
 WHERE id = (
       SELECT t.id FROM task t JOIN job j ON j.id = t.job_id
        WHERE j.status IN (:queued, :running) AND j.cancel_requested = 0
          AND (t.status = :queued OR (t.status = :running AND t.lease_expires_at < :now))
          AND (t.not_before IS NULL OR t.not_before <= :now)
          AND t.attempts < :max_attempts
          AND (t.kind = :k_trial OR j.trials_done = j.trials)
        ORDER BY j.id, t.trial_index
        LIMIT 1)
RETURNING id, job_id, kind, trial_index, attempts
""")


def reap_lost(conn: Connection, *, now: float, max_attempts: int) -> list[int]:
    """Fail jobs whose task lost its worker ``max_attempts`` times. Returns their ids."""
    rows = conn.execute(
        text("SELECT t.id, t.job_id, t.kind, t.trial_index, t.attempts, t.error FROM task t JOIN job j ON j.id = t.job_id "
             "WHERE t.status = :running AND t.lease_expires_at < :now AND t.attempts >= :m "
             "AND j.status IN (:queued, :running)"), _bind(now=now, m=max_attempts)).all()
    # a dead worker's task in a job that has ended meanwhile (cancelled, failed): just close it
    conn.execute(text("UPDATE task SET status = :cancelled, lease_expires_at = NULL, finished_at = :dt "
                      "WHERE status = :running AND lease_expires_at < :now "
                      "AND job_id IN (SELECT id FROM job WHERE status IN (:succeeded, :failed, :cancelled))"),
                 _bind(now=now, dt=db_now()))
    for r in rows:
        what = {"trial": f"trial {r.trial_index}", "aggregate": "aggregation"}.get(r.kind, r.kind)
        error = f"{what}: its worker stopped without finishing {r.attempts} times (killed or out of memory?)"
        if r.error:
            error += f"; last recorded error: {r.error}"
        _fail(conn, job_id=r.job_id, task_id=r.id, error=error)
    return [r.job_id for r in rows]


def claim(conn: Connection, *, worker_id: str, lease_s: float, max_attempts: int,
          engine_version: str) -> ClaimedTask | None:
    """Atomically claim the oldest runnable task (inside BEGIN IMMEDIATE)."""
    now = time.time()
    reap_lost(conn, now=now, max_attempts=max_attempts)
    row = conn.execute(_CLAIM_SQL, _bind(w=worker_id, exp=now + lease_s, now=now, dt=db_now(),
                                         max_attempts=max_attempts, ev=engine_version)).one_or_none()
    if row is None:
        return None
    started = conn.execute(text("UPDATE job SET status = :running, started_at = COALESCE(started_at, :dt) "
                                "WHERE id = :j AND status = :queued RETURNING id"),
                           _bind(j=row.job_id, dt=db_now())).one_or_none()
    if started is not None:
        add_progress_event(conn, job_id=row.job_id)
    if row.attempts > 1:  # re-claimed: the dead worker's live steps are stale
        conn.execute(text("DELETE FROM event WHERE job_id = :j AND type = 'step' AND trial_index = :i"),
                     _bind(j=row.job_id, i=row.trial_index))
    job = conn.execute(text("SELECT seed, trials, scenario_json FROM job WHERE id = :j"), _bind(j=row.job_id)).one()
    return ClaimedTask(task_id=row.id, job_id=row.job_id, kind=Kind(row.kind), trial_index=row.trial_index,
                       attempts=row.attempts, seed=job.seed, trials=job.trials, scenario_json=job.scenario_json)


def owns(conn: Connection, *, task_id: int, worker_id: str) -> bool:
    row = conn.execute(text("SELECT 1 FROM task WHERE id = :t AND worker_id = :w AND status = :running"),
                       _bind(t=task_id, w=worker_id)).one_or_none()
    return row is not None


def job_should_stop(conn: Connection, *, job_id: int) -> bool:
    row = conn.execute(text("SELECT status, cancel_requested FROM job WHERE id = :j"), _bind(j=job_id)).one_or_none()
    return row is None or bool(row.cancel_requested) or Status(row.status) in FINAL


def renew_lease(conn: Connection, *, task_id: int, worker_id: str, lease_s: float) -> bool:
    now = time.time()
    res = conn.execute(text("UPDATE task SET lease_expires_at = :exp, heartbeat_at = :now "
                            "WHERE id = :t AND worker_id = :w AND status = :running"),
                       _bind(exp=now + lease_s, now=now, t=task_id, w=worker_id))
    return res.rowcount == 1


def trial_files(conn: Connection, *, job_id: int) -> list[tuple[int, str, str]]:
    """(index, npz_path, npz_sha256) of the job's succeeded trials, by index."""
    rows = conn.execute(text("SELECT trial_index, npz_path, npz_sha256 FROM task WHERE job_id = :j "
                             "AND kind = :k_trial AND status = :succeeded ORDER BY trial_index"), _bind(j=job_id)).all()
    return [(r.trial_index, r.npz_path, r.npz_sha256) for r in rows]


# --- the one place a task's fate is decided ---------------------------------------------------

@dataclass(frozen=True)
class Stored:
    """A computed result, written to a temporary file, waiting to be published."""

    rel: str  # final path, relative to the data directory
    sha256: str
    summary: dict
    publish: Callable[[], None]  # moves the temporary file into place (called before commit)


def finish(conn: Connection, task: ClaimedTask, outcome: Outcome, error: str | None, *, worker_id: str,
           stored: Stored | None = None, lease_s: float = 30.0,
           steps: list[dict] | None = None) -> tuple[Outcome, ClaimedTask | None]:
    """Record how ``task`` ended; returns the outcome recorded and, when this was the
    job's last trial, its aggregate task, claimed for this worker in the same transaction.

    Nothing is written unless this worker still owns the task (``lost``); a success of
    a job that was stopped meanwhile is recorded as ``stopped``. ``steps``: the trial's
    step events not yet written, stored with its success (before its ``trial`` event)
    and dropped on any other outcome.
    """
    if not owns(conn, task_id=task.task_id, worker_id=worker_id):
        return Outcome.lost, None
    if outcome in (Outcome.succeeded, Outcome.storage_error) and job_should_stop(conn, job_id=task.job_id):
        outcome = Outcome.stopped
    if outcome is Outcome.succeeded:
        if steps:
            add_step_events(conn, job_id=task.job_id, steps=steps)
        return Outcome.succeeded, _succeed(conn, task, stored, worker_id=worker_id, lease_s=lease_s)
    if outcome is Outcome.failed:
        _fail(conn, job_id=task.job_id, task_id=task.task_id, error=error or f"{task.what} failed")
    elif outcome is Outcome.storage_error:
        _retry_later(conn, task, error or "storage failure")
    elif outcome is Outcome.stopped:
        conn.execute(text("UPDATE task SET status = :cancelled, finished_at = :now, lease_expires_at = NULL "
                          "WHERE id = :t"), _bind(t=task.task_id, now=db_now()))
    elif outcome is Outcome.released:
        conn.execute(text("UPDATE task SET status = :queued, worker_id = NULL, lease_expires_at = NULL, "
                          "attempts = MAX(attempts - 1, 0) WHERE id = :t"), _bind(t=task.task_id))
    return outcome, None


def storage_backoff_s(failures: int) -> float:
    """Wait before retry number ``failures`` (1, 2, ...) after a storage failure: doubling, capped, s."""
    first, cap = STORAGE_BACKOFF_S
    return min(cap, first * 2.0 ** max(failures - 1, 0))


def _retry_later(conn: Connection, task: ClaimedTask, error: str) -> None:
    """Back to the queue after a storage failure: the cause kept, the attempt not counted."""
    failures = conn.execute(text("SELECT storage_failures FROM task WHERE id = :t"), _bind(t=task.task_id)).scalar_one() + 1
    conn.execute(text("UPDATE task SET status = :queued, worker_id = NULL, lease_expires_at = NULL, "
                      "attempts = MAX(attempts - 1, 0), storage_failures = :n, not_before = :nb, error = :e "
                      "WHERE id = :t"),
                 _bind(t=task.task_id, n=failures, nb=time.time() + storage_backoff_s(failures), e=error))


def _fail(conn: Connection, *, job_id: int, task_id: int | None, error: str) -> None:
    """Fail a task and its job, keeping the message; cancel the job's queued tasks."""
    now = db_now()
    if task_id is not None:
        conn.execute(text("UPDATE task SET status = :failed, error = :e, finished_at = :now, lease_expires_at = NULL "
                          "WHERE id = :t"), _bind(t=task_id, e=error, now=now))
    changed = conn.execute(text("UPDATE job SET status = :failed, error = :e, finished_at = :now "
                                "WHERE id = :j AND status IN (:queued, :running) RETURNING id"),
                           _bind(j=job_id, e=error, now=now)).one_or_none()
    _close_queued(conn, job_id)
    if changed is not None:
        _changed(conn, job_id)


def _succeed(conn: Connection, task: ClaimedTask, stored: Stored, *, worker_id: str,
             lease_s: float) -> ClaimedTask | None:
    now = db_now()
    summary_json = dumps(stored.summary) if task.kind is Kind.trial else None  # the task's and its event's
    conn.execute(text("UPDATE task SET status = :succeeded, npz_path = :p, npz_sha256 = :s, summary_json = :sj, "
                      "finished_at = :now, lease_expires_at = NULL, error = NULL, not_before = NULL WHERE id = :t"),
                 _bind(p=stored.rel if task.kind is Kind.trial else None,
                       s=stored.sha256 if task.kind is Kind.trial else None,
                       sj=summary_json, now=now, t=task.task_id))
    if task.kind in FINAL_KINDS:
        conn.execute(text("UPDATE job SET status = :succeeded, finished_at = :now, results_path = :p, "
                          "results_sha256 = :s, summary_json = :sj WHERE id = :j"),
                     _bind(j=task.job_id, now=now, p=stored.rel, s=stored.sha256, sj=dumps(stored.summary)))
        stored.publish()  # before commit: never a row without its file
        _changed(conn, task.job_id)
        return None
    done = conn.execute(text("UPDATE job SET trials_done = trials_done + 1 WHERE id = :j "
                             "RETURNING status, trials_done, trials"), _bind(j=task.job_id)).one()
    add_event(conn, job_id=task.job_id, type="trial", data=summary_json, trial_index=task.trial_index)
    add_progress_event(conn, job_id=task.job_id, row=done)
    stored.publish()
    if done.trials_done < done.trials:
        return None
    return _claim_aggregate(conn, task, worker_id=worker_id, lease_s=lease_s)


def _claim_aggregate(conn: Connection, task: ClaimedTask, *, worker_id: str, lease_s: float) -> ClaimedTask | None:
    t = time.time()
    agg = conn.execute(text("UPDATE task SET status = :running, worker_id = :w, lease_expires_at = :exp, "
                            "heartbeat_at = :now, attempts = attempts + 1, started_at = :dt "
                            "WHERE job_id = :j AND kind = :k_aggregate AND status = :queued RETURNING id, attempts"),
                       _bind(w=worker_id, exp=t + lease_s, now=t, dt=db_now(), j=task.job_id)).one_or_none()
    if agg is None:
        return None
    return ClaimedTask(task_id=agg.id, job_id=task.job_id, kind=Kind.aggregate, trial_index=-1,
                       attempts=agg.attempts, seed=task.seed, trials=task.trials, scenario_json=task.scenario_json)


# --- storage health ------------------------------------------------------------------------------

def pending_storage_errors(conn: Connection, job_ids: list[int] | None = None) -> dict[int, str]:
    """{job_id: the latest storage error} of jobs whose tasks wait to retry a write."""
    sql = ("SELECT job_id, error FROM task WHERE status = :queued AND storage_failures > 0 AND error IS NOT NULL "
           "AND job_id IN (SELECT id FROM job WHERE status IN (:queued, :running))")
    rows = conn.execute(text(sql + " ORDER BY id"), _bind()).all()
    wanted = None if job_ids is None else set(job_ids)
    return {r.job_id: r.error for r in rows if wanted is None or r.job_id in wanted}
