"""Small keyword-only helpers over the tables: the SQL of the queue and of the API.

All SQL is parameterised (``text()`` with bound values, or the ORM); no user input is
ever formatted into a statement. Writers call these inside one ``BEGIN IMMEDIATE``
transaction (``write_engine(engine).begin()``), so each helper's effects commit or
roll back together with the file publication that the caller does before commit.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, text

from app.models import FINAL, db_now as utcnow
from liaison.scenario import Scenario


def canonical_json(scenario: Scenario) -> str:
    return json.dumps(scenario.model_dump(mode="json"), sort_keys=True, separators=(",", ":"), allow_nan=False)


def content_sha256(canonical: str) -> str:
    return hashlib.sha256(canonical.encode()).hexdigest()


def dumps(data: Any) -> str:
    return json.dumps(data, separators=(",", ":"), allow_nan=False)


# --- events ------------------------------------------------------------------------

def add_event(conn: Connection, *, job_id: int, type: str, data: dict, trial_index: int | None = None) -> None:
    conn.execute(
        text("INSERT INTO event (job_id, type, trial_index, data, created_at) VALUES (:j, :t, :i, :d, :c)"),
        {"j": job_id, "t": type, "i": trial_index, "d": dumps(data), "c": time.time()},
    )


def add_progress_event(conn: Connection, *, job_id: int) -> None:
    row = conn.execute(text("SELECT status, trials_done, trials FROM job WHERE id = :j"), {"j": job_id}).one()
    add_event(conn, job_id=job_id, type="progress",
              data={"job_id": job_id, "status": row.status, "trials_done": row.trials_done, "trials_total": row.trials})


def add_status_event(conn: Connection, *, job_id: int) -> None:
    row = conn.execute(text("SELECT status, error FROM job WHERE id = :j"), {"j": job_id}).one()
    add_event(conn, job_id=job_id, type="status", data={"job_id": job_id, "status": row.status, "error": row.error})


def add_step_events(conn: Connection, *, job_id: int, steps: list[dict]) -> None:
    now = time.time()
    conn.execute(
        text("INSERT INTO event (job_id, type, trial_index, data, created_at) VALUES (:j, 'step', :i, :d, :c)"),
        [{"j": job_id, "i": int(s.get("trial", -1)), "d": dumps(s), "c": now} for s in steps],
    )


# --- jobs (API side) --------------------------------------------------------------------

def insert_job(conn: Connection, *, scenario: Scenario, preset: str | None, scenario_id: int | None,
               engine_version: str) -> int:
    """Insert a queued job, its trial tasks and its aggregate task, and a progress event."""
    canonical = canonical_json(scenario)
    job_id = conn.execute(
        text("INSERT INTO job (name, preset, trials, seed, engine_version, scenario_sha256, status, scenario_id, "
             "scenario_json, trials_done, cancel_requested, created_at) "
             "VALUES (:name, :preset, :trials, :seed, :ev, :sha, 'queued', :sid, :sj, 0, 0, :now) RETURNING id"),
        {"name": scenario.name, "preset": preset, "trials": scenario.trials, "seed": scenario.seed,
         "ev": engine_version, "sha": content_sha256(canonical), "sid": scenario_id, "sj": canonical, "now": utcnow()},
    ).scalar_one()
    rows = [{"j": job_id, "k": "trial", "i": i} for i in range(scenario.trials)] + [{"j": job_id, "k": "aggregate", "i": -1}]
    conn.execute(text("INSERT INTO task (job_id, kind, trial_index, status, attempts) VALUES (:j, :k, :i, 'queued', 0)"), rows)
    add_progress_event(conn, job_id=job_id)
    return job_id


def cancel_job(conn: Connection, *, job_id: int) -> str | None:
    """Cancel a queued or running job. Returns the job's status before, or None if unknown.

    Queued tasks are cancelled now; a running trial is stopped by its worker, which
    sees ``cancel_requested`` at its next check (every ``flush_s`` seconds).
    """
    row = conn.execute(text("SELECT status FROM job WHERE id = :j"), {"j": job_id}).one_or_none()
    if row is None:
        return None
    if row.status in FINAL:
        return row.status
    conn.execute(text("UPDATE job SET status = 'cancelled', cancel_requested = 1, finished_at = :now, "
                      "error = COALESCE(error, 'cancelled by request') WHERE id = :j"), {"j": job_id, "now": utcnow()})
    conn.execute(text("UPDATE task SET status = 'cancelled', finished_at = :now WHERE job_id = :j AND status = 'queued'"),
                 {"j": job_id, "now": utcnow()})
    add_progress_event(conn, job_id=job_id)
    add_status_event(conn, job_id=job_id)
    return row.status


# --- the queue (worker side) ------------------------------------------------------------------

@dataclass(frozen=True)
class ClaimedTask:
    task_id: int
    job_id: int
    kind: str  # 'trial' or 'aggregate'
    trial_index: int
    attempts: int
    seed: int
    trials: int
    scenario_json: str


_CLAIM_SQL = text("""
UPDATE task
   SET status = 'running', worker_id = :w, lease_expires_at = :exp, heartbeat_at = :now,
       attempts = attempts + 1, started_at = COALESCE(started_at, :dt), engine_version = :ev
 WHERE id = (
       SELECT t.id FROM task t JOIN job j ON j.id = t.job_id
        WHERE j.status IN ('queued', 'running') AND j.cancel_requested = 0
          AND (t.status = 'queued' OR (t.status = 'running' AND t.lease_expires_at < :now))
          AND t.attempts < :max_attempts
          AND (t.kind = 'trial' OR j.trials_done = j.trials)
        ORDER BY j.id, t.trial_index
        LIMIT 1)
RETURNING id, job_id, kind, trial_index, attempts
""")


def reap_lost(conn: Connection, *, now: float, max_attempts: int) -> list[int]:
    """Fail jobs whose task lost its worker ``max_attempts`` times. Returns their ids."""
    rows = conn.execute(
        text("SELECT t.id, t.job_id, t.kind, t.trial_index, t.attempts FROM task t JOIN job j ON j.id = t.job_id "
             "WHERE t.status = 'running' AND t.lease_expires_at < :now AND t.attempts >= :m "
             "AND j.status IN ('queued', 'running')"),
        {"now": now, "m": max_attempts},
    ).all()
    # a dead worker's task in a job that has ended meanwhile (cancelled, failed): just close it
    conn.execute(text("UPDATE task SET status = 'cancelled', lease_expires_at = NULL, finished_at = :dt "
                      "WHERE status = 'running' AND lease_expires_at < :now "
                      "AND job_id IN (SELECT id FROM job WHERE status IN ('succeeded', 'failed', 'cancelled'))"),
                 {"now": now, "dt": utcnow()})
    for r in rows:
        what = f"trial {r.trial_index}" if r.kind == "trial" else "aggregation"
        fail_job(conn, job_id=r.job_id, task_id=r.id,
                 error=f"{what}: its worker stopped without finishing {r.attempts} times (killed or out of memory?)")
    return [r.job_id for r in rows]


def claim_task(conn: Connection, *, worker_id: str, lease_s: float, max_attempts: int,
               engine_version: str) -> ClaimedTask | None:
    """Atomically claim the oldest runnable task (inside BEGIN IMMEDIATE)."""
    now = time.time()
    reap_lost(conn, now=now, max_attempts=max_attempts)
    row = conn.execute(_CLAIM_SQL, {"w": worker_id, "exp": now + lease_s, "now": now, "dt": utcnow(),
                                    "max_attempts": max_attempts, "ev": engine_version}).one_or_none()
    if row is None:
        return None
    started = conn.execute(text("UPDATE job SET status = 'running', started_at = COALESCE(started_at, :dt) "
                                "WHERE id = :j AND status = 'queued' RETURNING id"),
                           {"j": row.job_id, "dt": utcnow()}).one_or_none()
    if started is not None:
        add_progress_event(conn, job_id=row.job_id)
    if row.attempts > 1:  # re-claimed: the dead worker's live steps are stale
        conn.execute(text("DELETE FROM event WHERE job_id = :j AND type = 'step' AND trial_index = :i"),
                     {"j": row.job_id, "i": row.trial_index})
    job = conn.execute(text("SELECT seed, trials, scenario_json FROM job WHERE id = :j"), {"j": row.job_id}).one()
    return ClaimedTask(task_id=row.id, job_id=row.job_id, kind=row.kind, trial_index=row.trial_index,
                       attempts=row.attempts, seed=job.seed, trials=job.trials, scenario_json=job.scenario_json)


def owns(conn: Connection, *, task_id: int, worker_id: str) -> bool:
    row = conn.execute(text("SELECT 1 FROM task WHERE id = :t AND worker_id = :w AND status = 'running'"),
                       {"t": task_id, "w": worker_id}).one_or_none()
    return row is not None


def job_should_stop(conn: Connection, *, job_id: int) -> bool:
    row = conn.execute(text("SELECT status, cancel_requested FROM job WHERE id = :j"), {"j": job_id}).one_or_none()
    return row is None or bool(row.cancel_requested) or row.status in FINAL


def renew_lease(conn: Connection, *, task_id: int, worker_id: str, lease_s: float) -> bool:
    now = time.time()
    res = conn.execute(text("UPDATE task SET lease_expires_at = :exp, heartbeat_at = :now "
                            "WHERE id = :t AND worker_id = :w AND status = 'running'"),
                       {"exp": now + lease_s, "now": now, "t": task_id, "w": worker_id})
    return res.rowcount == 1


def release_task(conn: Connection, *, task_id: int, worker_id: str) -> bool:
    """Give a task back to the queue at once (clean shutdown); the attempt is not counted."""
    res = conn.execute(text("UPDATE task SET status = 'queued', worker_id = NULL, lease_expires_at = NULL, "
                            "attempts = MAX(attempts - 1, 0) WHERE id = :t AND worker_id = :w AND status = 'running'"),
                       {"t": task_id, "w": worker_id})
    return res.rowcount == 1


def set_task_cancelled(conn: Connection, *, task_id: int, worker_id: str) -> None:
    conn.execute(text("UPDATE task SET status = 'cancelled', finished_at = :now, lease_expires_at = NULL "
                      "WHERE id = :t AND worker_id = :w AND status = 'running'"),
                 {"t": task_id, "w": worker_id, "now": utcnow()})


def fail_job(conn: Connection, *, job_id: int, task_id: int | None, error: str) -> None:
    """Fail a task and its job, keeping the message; cancel the job's queued tasks."""
    now = utcnow()
    if task_id is not None:
        conn.execute(text("UPDATE task SET status = 'failed', error = :e, finished_at = :now, lease_expires_at = NULL "
                          "WHERE id = :t"), {"t": task_id, "e": error, "now": now})
    changed = conn.execute(text("UPDATE job SET status = 'failed', error = :e, finished_at = :now "
                                "WHERE id = :j AND status IN ('queued', 'running') RETURNING id"),
                           {"j": job_id, "e": error, "now": now}).one_or_none()
    conn.execute(text("UPDATE task SET status = 'cancelled', finished_at = :now WHERE job_id = :j AND status = 'queued'"),
                 {"j": job_id, "now": now})
    if changed is not None:
        add_progress_event(conn, job_id=job_id)
        add_status_event(conn, job_id=job_id)


def finish_trial(conn: Connection, *, task: ClaimedTask, worker_id: str, npz_rel: str, npz_sha256: str,
                 summary: dict, lease_s: float) -> tuple[str, ClaimedTask | None]:
    """Record a finished trial if this worker still owns it.

    Returns ``("ok", aggregate_task_or_None)``, ``("lost", None)`` (the lease went to
    another worker: write nothing) or ``("stopped", None)`` (the job was cancelled or
    failed meanwhile). When this was the job's last trial, the aggregate task is
    claimed for this worker in the same transaction.
    """
    if not owns(conn, task_id=task.task_id, worker_id=worker_id):
        return "lost", None
    if job_should_stop(conn, job_id=task.job_id):
        set_task_cancelled(conn, task_id=task.task_id, worker_id=worker_id)
        return "stopped", None
    now = utcnow()
    conn.execute(text("UPDATE task SET status = 'succeeded', npz_path = :p, npz_sha256 = :s, summary_json = :sj, "
                      "finished_at = :now, lease_expires_at = NULL, error = NULL WHERE id = :t"),
                 {"p": npz_rel, "s": npz_sha256, "sj": dumps(summary), "now": now, "t": task.task_id})
    done = conn.execute(text("UPDATE job SET trials_done = trials_done + 1 WHERE id = :j RETURNING trials_done, trials"),
                        {"j": task.job_id}).one()
    conn.execute(text("DELETE FROM event WHERE job_id = :j AND type = 'step' AND trial_index = :i"),
                 {"j": task.job_id, "i": task.trial_index})
    add_event(conn, job_id=task.job_id, type="trial", data=summary, trial_index=task.trial_index)
    add_progress_event(conn, job_id=task.job_id)
    if done.trials_done < done.trials:
        return "ok", None
    t = time.time()
    agg = conn.execute(text("UPDATE task SET status = 'running', worker_id = :w, lease_expires_at = :exp, "
                            "heartbeat_at = :now, attempts = attempts + 1, started_at = :dt "
                            "WHERE job_id = :j AND kind = 'aggregate' AND status = 'queued' "
                            "RETURNING id, attempts"),
                       {"w": worker_id, "exp": t + lease_s, "now": t, "dt": now, "j": task.job_id}).one_or_none()
    if agg is None:
        return "ok", None
    return "ok", ClaimedTask(task_id=agg.id, job_id=task.job_id, kind="aggregate", trial_index=-1,
                             attempts=agg.attempts, seed=task.seed, trials=task.trials,
                             scenario_json=task.scenario_json)


def finish_aggregate(conn: Connection, *, task: ClaimedTask, worker_id: str, results_rel: str,
                     results_sha256: str, summary: dict) -> str:
    """Mark the job succeeded with its results file, if this worker still owns the task."""
    if not owns(conn, task_id=task.task_id, worker_id=worker_id):
        return "lost"
    if job_should_stop(conn, job_id=task.job_id):
        set_task_cancelled(conn, task_id=task.task_id, worker_id=worker_id)
        return "stopped"
    now = utcnow()
    conn.execute(text("UPDATE task SET status = 'succeeded', finished_at = :now, lease_expires_at = NULL WHERE id = :t"),
                 {"t": task.task_id, "now": now})
    conn.execute(text("UPDATE job SET status = 'succeeded', finished_at = :now, results_path = :p, "
                      "results_sha256 = :s, summary_json = :sj WHERE id = :j"),
                 {"j": task.job_id, "now": now, "p": results_rel, "s": results_sha256, "sj": dumps(summary)})
    add_progress_event(conn, job_id=task.job_id)
    add_status_event(conn, job_id=task.job_id)
    return "ok"


def trial_files(conn: Connection, *, job_id: int) -> list[tuple[int, str, str]]:
    """(index, npz_path, npz_sha256) of the job's succeeded trials, by index."""
    rows = conn.execute(text("SELECT trial_index, npz_path, npz_sha256 FROM task WHERE job_id = :j AND kind = 'trial' "
                             "AND status = 'succeeded' ORDER BY trial_index"), {"j": job_id}).all()
    return [(r.trial_index, r.npz_path, r.npz_sha256) for r in rows]
