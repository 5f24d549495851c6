"""Measure how design studies scale on the durable queue (issue 11), in one run.

The same study runs three times through the real service path (Alembic schema, the
study API, real ``worker`` processes): with 1 local worker, with 2 local workers, and
with one dispatcher whose trials go to a ``distributed.LocalCluster`` of 2 worker
processes (``LIAISON_DASK_SCHEDULER``). Before that, the study's trials run alone,
serially in this process (``liaison.montecarlo.run_trial``, no queue, no files): the
"trials alone" time. Prints, per configuration:

* cells per minute, over the span from the first claim to the last cell's end (worker
  start-up, mostly importing NumPy/Numba and the worker's warm-up, excluded and printed
  separately). The span is timed on this process's monotonic clock, polling the database
  (every 10 ms for the first claim, 0.2 s for the end); the span between the database's
  own timestamps (the system's wall clock, which can be stepped) is printed beside it;
* the speed-up over 1 local worker;
* the dispatch overhead per cell beyond the trials (1 worker: span / trials alone - 1);

and checks that the three runs give identical numbers in every cell.

``--overhead REPS`` measures only the dispatch overhead, REPS times, interleaved: each
repetition runs the trials alone in a fresh process and the study on 1 worker (and, with
``--against DIR``, on 1 worker running another checkout's code, e.g. the previous commit
unpacked with ``git archive``), alternating the order. Besides the wall-clock ratio it
prints the CPU ratio: the worker process's CPU seconds (all threads, /proc) from its first
claim to the last cell's end against the trials-alone process's CPU seconds, and the
wall ratio less the time each main thread spent runnable but waiting for a CPU (Linux
schedstat). On a shared machine the wall ratio swings with the other load by tens of
percent; the CPU ratio does not (it misses only the waits: fsync and the like), and the
wall less the waits for a CPU keeps those waits: the best estimate of an idle machine.

    python scripts/study_scaling.py                    # 3 x 2 cells of vesta-j2, 10 trials a cell
    python scripts/study_scaling.py --shape 7 5 --trials 20 --only 2   # the issue's 7 x 5 target
    python scripts/study_scaling.py --bounds 20 20 --trials 16         # the bounds-only 20 x 20 map
    python scripts/study_scaling.py --shape 2 2 --trials 20 --overhead 4 --against /tmp/previous
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

NOT_COMPARED = ("wall_time_s", "job_id", "dashboard_url", "status", "error", "trials_done", "trials_total")


def study_body(preset: str, shape: tuple[int, int], trials: int, seed: int, mode: str = "monte_carlo") -> dict:
    axes = [{"path": "measurement_noise.range_variance", "start": 1e-7, "stop": 1e-3, "count": shape[0],
             "spacing": "log"},
            {"path": "orbits.1.i", "start": 45, "stop": 135, "count": shape[1]}]
    return {"name": f"scaling {shape[0]}x{shape[1]}", "base": preset, "axes": axes, "trials": trials, "seed": seed,
            "mode": mode}


def trials_alone(body: dict) -> float:
    """Seconds to run every trial of the study serially here (no queue)."""
    from liaison.montecarlo import run_trial
    from liaison.study import expand, load_study

    cells = expand(load_study(body))
    run_trial(cells[0].scenario, 0, seed=body["seed"])  # JIT warm-up, not timed
    t0, c0, q0 = time.perf_counter(), time.process_time(), _runqueue_wait_s(os.getpid())
    for cell in cells:
        for i in range(body["trials"]):
            run_trial(cell.scenario, i, seed=body["seed"])
    trials_alone.cpu_s = time.process_time() - c0  # this process's CPU seconds (all threads) for the same trials
    q1 = _runqueue_wait_s(os.getpid())
    trials_alone.queued_s = None if q0 is None or q1 is None else q1 - q0  # its main thread's wait for a CPU
    return time.perf_counter() - t0


def _env(tree: Path = ROOT, **extra) -> dict:
    env = {**os.environ, "LIAISON_LOG_LEVEL": "WARNING", "LIAISON_POLL_S": "0.05", **extra}
    env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _span(db: Path, study_id: int) -> tuple[float, str, str]:
    import sqlite3

    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        first, last = con.execute(
            "SELECT MIN(t.started_at), MAX(j.finished_at) FROM study_cell c JOIN job j ON j.id = c.job_id "
            "JOIN task t ON t.job_id = j.id WHERE c.study_id = ?", (study_id,)).fetchone()
    finally:
        con.close()
    parse = lambda s: datetime.fromisoformat(s)  # noqa: E731
    return (parse(last) - parse(first)).total_seconds(), first, last


def run_on_queue(body: dict, workers: int, dask_address: str | None = None, tree: Path = ROOT) -> dict:
    """Run the study through the service with ``workers`` worker processes (their code from
    ``tree``, by default this checkout); returns timings and records."""
    from fastapi.testclient import TestClient

    from app.core.config import get_settings
    from app.main import create_app
    from app.migrate import upgrade

    root = Path(tempfile.mkdtemp(prefix="liaison-scaling-"))
    settings = get_settings(data_dir=root / "data")
    upgrade(settings)
    with TestClient(create_app(settings), headers={"X-Requested-With": "scaling"}) as c:
        r = c.post("/api/studies", json=body)
        r.raise_for_status()
        study_id = r.json()["id"]
        extra = {"LIAISON_DASK_SCHEDULER": dask_address} if dask_address else {}
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-m", "app.cli", "worker", "--data-dir", str(settings.data_dir)],
                                  env=_env(tree, **extra), cwd=tree) for _ in range(workers)]
        try:
            while not _any_claimed(settings.db_path, study_id):
                if all(p.poll() is not None for p in procs):
                    raise RuntimeError("the workers exited before claiming anything")
                time.sleep(0.01)
            t_claim = time.perf_counter()  # the span is timed on this monotonic clock, polled (10 ms, 0.2 s)
            cpu_start = _cpu_seconds(procs)  # the workers' CPU seconds at the first claim (start-up, warm-up)
            queued_start = _runqueue_wait_s(procs[0].pid)
            while _active_cells(settings.db_path, study_id):  # read straight from SQLite: the API's study
                time.sleep(0.2)  # view costs CPU that the workers would compete with on a small machine
            t_end = time.perf_counter()
            wall, span = t_end - t0, t_end - t_claim
            cpu = _cpu_seconds(procs)
            cpu_span = None if cpu is None or cpu_start is None else cpu - cpu_start
            queued_end = _runqueue_wait_s(procs[0].pid)
            queued = None if queued_end is None or queued_start is None else queued_end - queued_start
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                p.wait(timeout=30)
        st = c.get(f"/api/studies/{study_id}").json()
        if st["status"] != "succeeded":
            raise RuntimeError(f"study ended {st['status']}")
        cells = c.get(f"/api/studies/{study_id}/results").json()["cells"]
    db_span, _, _ = _span(settings.db_path, study_id)
    res = {"wall_s": wall, "span_s": span, "db_span_s": db_span, "startup_s": wall - span, "cells": cells,
           "trial_task_s": _trial_task_seconds(settings.db_path, study_id), "cpu_span_s": cpu_span,
           "queued_s": queued}
    shutil.rmtree(root, ignore_errors=True)  # a 7 x 5 study leaves some 50 MB of trial files and events
    return res


def _runqueue_wait_s(pid: int) -> float | None:
    """Seconds the main thread of ``pid`` has spent runnable but waiting for a CPU (Linux
    schedstat): the time other load took from it. None where /proc has no schedstat."""
    try:
        return int(Path(f"/proc/{pid}/task/{pid}/schedstat").read_text().split()[1]) / 1e9
    except (OSError, ValueError, IndexError):
        return None


def _cpu_seconds(procs) -> float | None:
    """User + system CPU seconds the processes used so far, all threads (Linux /proc; None elsewhere)."""
    try:
        total = 0
        for p in procs:
            fields = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])  # utime, stime (fields 14 and 15 of stat(5))
        return total / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _any_claimed(db: Path, study_id: int) -> bool:
    import sqlite3

    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30)
    try:
        return con.execute("SELECT 1 FROM study_cell c JOIN task t ON t.job_id = c.job_id WHERE c.study_id = ? "
                           "AND t.started_at IS NOT NULL LIMIT 1", (study_id,)).fetchone() is not None
    finally:
        con.close()


def _active_cells(db: Path, study_id: int) -> int:
    """Cells of the study whose job is still queued or running."""
    import sqlite3

    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30)
    try:
        return con.execute("SELECT COUNT(*) FROM study_cell c JOIN job j ON j.id = c.job_id WHERE c.study_id = ? "
                           "AND j.status IN ('queued', 'running')", (study_id,)).fetchone()[0]
    finally:
        con.close()


def _trial_task_seconds(db: Path, study_id: int) -> float:
    """Sum over the study's trial tasks of claim-to-finish time (the trial and its result write)."""
    import sqlite3

    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        rows = con.execute("SELECT t.started_at, t.finished_at FROM study_cell c JOIN task t ON t.job_id = c.job_id "
                           "WHERE c.study_id = ? AND t.kind = 'trial'", (study_id,)).fetchall()
    finally:
        con.close()
    return sum((datetime.fromisoformat(b) - datetime.fromisoformat(a)).total_seconds() for a, b in rows)


def trials_alone_process(body: dict) -> tuple[float, float]:
    """:func:`trials_alone` in a fresh process (a bare Python with the engine and nothing else):
    (wall seconds, CPU seconds)."""
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--alone-only", json.dumps(body)],
                         env=_env(), cwd=ROOT, capture_output=True, text=True, check=True)
    wall, cpu, queued = out.stdout.strip().splitlines()[-1].split()
    return float(wall), float(cpu), (None if queued == "None" else float(queued))


def overhead_runs(body: dict, reps: int, against: Path | None) -> dict:
    """The overhead target measured ``reps`` times, interleaved: each repetition runs the
    trials alone in a fresh process and the study on 1 local worker (and, with ``against``,
    on 1 worker running that other checkout's code), in an order that alternates."""
    n = len(body["axes"][0].get("values") or range(body["axes"][0]["count"])) * \
        len(body["axes"][1].get("values") or range(body["axes"][1]["count"]))
    arms = ["alone", "worker"] + (["against"] if against else [])
    rows = []
    ref = None
    for rep in range(reps):
        order = arms if rep % 2 == 0 else arms[::-1]
        row = {}
        for arm in order:
            if arm == "alone":
                row["alone"], row["alone_cpu"], row["alone_queued"] = trials_alone_process(body)
            else:
                r = run_on_queue(body, 1, tree=ROOT if arm == "worker" else against)
                row[arm], row[arm + "_tasks"], row[arm + "_cpu"] = r["span_s"], r["trial_task_s"], r["cpu_span_s"]
                row[arm + "_queued"], row[arm + "_db_span"] = r["queued_s"], r["db_span_s"]
                if ref is None:
                    ref = numbers(r["cells"])
                elif numbers(r["cells"]) != ref:
                    raise RuntimeError(f"repetition {rep}, {arm}: the numbers differ")
        rows.append(row)
        line = f"  rep {rep + 1}: alone {row['alone']:.2f} s ({row['alone_cpu']:.2f} s CPU), 1 worker " \
               f"{row['worker']:.2f} s ({row['worker_cpu']:.2f} s CPU): overhead " \
               f"{100 * (row['worker'] / row['alone'] - 1):.1f} % wall, " \
               f"{100 * (row['worker_cpu'] / row['alone_cpu'] - 1):.1f} % CPU" \
               f" (waits for a CPU: alone {_s(row['alone_queued'])}, worker {_s(row['worker_queued'])})"
        if against:
            line += f"; {against}: {row['against']:.2f} s ({row['against_cpu']:.2f} s CPU): " \
                    f"{100 * (row['against'] / row['alone'] - 1):.1f} % wall, " \
                    f"{100 * (row['against_cpu'] / row['alone_cpu'] - 1):.1f} % CPU"
        print(line, flush=True)
    return {"cells": n, "rows": rows}


def _s(seconds: float | None) -> str:
    return "n/a" if seconds is None else f"{seconds:.2f} s"


def _spread(values: list[float], unit: str = "%") -> str:
    import statistics

    return f"median {statistics.median(values):.1f} {unit} (min {min(values):.1f}, max {max(values):.1f})"


def numbers(cells: list[dict]) -> list[dict]:
    return [{k: v for k, v in c.items() if k not in NOT_COMPARED} for c in cells]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="vesta-j2")
    p.add_argument("--shape", type=int, nargs=2, default=(3, 2), metavar=("NOISE", "INCLINATION"))
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--only", type=int, choices=(1, 2), help="run only this many local workers (no Dask, no baseline)")
    p.add_argument("--bounds", type=int, nargs=2, metavar=("NOISE", "INCLINATION"),
                   help="time a bounds-only study of this shape on 2 local workers instead")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="use this running Dask scheduler (e.g. a `dask scheduler` / `dask worker` pair) "
                        "instead of a LocalCluster of 2")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--overhead", type=int, metavar="REPS",
                   help="measure only the dispatch overhead (1 worker against the trials alone in a fresh "
                        "process), REPS times, interleaved")
    p.add_argument("--against", metavar="DIR", type=Path,
                   help="with --overhead: also run the worker from this other checkout (e.g. the previous "
                        "commit, from `git archive`), interleaved with this one")
    p.add_argument("--alone-only", metavar="STUDY_JSON", help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    if args.alone_only:
        wall = trials_alone(json.loads(args.alone_only))
        print(wall, trials_alone.cpu_s, trials_alone.queued_s)
        return 0

    if args.bounds:
        body = study_body(args.preset, tuple(args.bounds), args.trials, args.seed, mode="bounds")
        n = args.bounds[0] * args.bounds[1]
        res = run_on_queue(body, 2)
        print(f"bounds-only {args.bounds[0]} x {args.bounds[1]} = {n} cells, {args.trials} anomaly draws a cell, "
              f"2 local workers: {res['wall_s']:.1f} s wall ({res['span_s']:.1f} s from first claim to last cell), "
              f"{60 * n / res['span_s']:.0f} cells per minute")
        return 0

    body = study_body(args.preset, tuple(args.shape), args.trials, args.seed)
    n = args.shape[0] * args.shape[1]
    print(f"study: {args.preset}, {args.shape[0]} x {args.shape[1]} = {n} cells, {args.trials} trials a cell, "
          f"seed {args.seed}", flush=True)
    figures = {"cells": n, "trials_per_cell": args.trials, "preset": args.preset, "runs": {}}
    if args.overhead:
        res = overhead_runs(body, args.overhead, args.against)
        rows = res["rows"]
        pct = lambda arm: [100 * (r[arm] / r["alone"] - 1) for r in rows]  # noqa: E731
        cpu = lambda arm: [100 * (r[arm + "_cpu"] / r["alone_cpu"] - 1) for r in rows]  # noqa: E731
        unq = lambda arm: [100 * ((r[arm] - r[arm + "_queued"]) / (r["alone"] - r["alone_queued"]) - 1)  # noqa: E731
                           for r in rows if r[arm + "_queued"] is not None and r["alone_queued"] is not None]
        queue = lambda arm: [100 * (r[arm + "_db_span"] / r[arm + "_tasks"] - 1) for r in rows]  # noqa: E731
        per_cell = lambda arm: [1000 * ((r[arm] - r[arm + "_queued"]) - (r["alone"] - r["alone_queued"])) / n  # noqa: E731
                                for r in rows if r[arm + "_queued"] is not None and r["alone_queued"] is not None]
        cell_s = [(r["alone"] - r["alone_queued"]) / n for r in rows if r["alone_queued"] is not None]
        print(f"dispatch overhead per cell beyond the trials (1-worker span / trials alone - 1), {len(rows)} "
              f"interleaved repetitions: wall {_spread(pct('worker'))}; CPU {_spread(cpu('worker'))}; "
              f"wall less the main thread's wait for a CPU {_spread(unq('worker')) if unq('worker') else 'n/a'}; "
              f"the queue's own work (span / its trial tasks - 1): {_spread(queue('worker'))}")
        if args.against:
            print(f"  {args.against}: wall {_spread(pct('against'))}; CPU {_spread(cpu('against'))}; "
                  f"wall less the wait for a CPU {_spread(unq('against')) if unq('against') else 'n/a'}; "
                  f"the queue's own work: {_spread(queue('against'))}")
            for what, key in (("span", ""), ("CPU", "_cpu")):
                ratio = [100 * (r["worker" + key] / r["against" + key] - 1) for r in rows]
                print(f"  1-worker {what}, this checkout against {args.against}: {_spread(ratio)}")
        if cell_s:  # the same figure in time: it does not depend on how long the trials take
            import statistics

            arms = ["worker"] + (["against"] if args.against else [])
            print(f"  per cell, wall less the waits for a CPU (trials alone: {statistics.median(cell_s):.2f} s a "
                  f"cell): " + "; ".join(f"{'this checkout' if a == 'worker' else args.against} "
                                         f"{_spread(per_cell(a), 'ms')}" for a in arms))
        if args.json:
            Path(args.json).write_text(json.dumps(res, indent=1))
        return 0
    if args.only:
        res = run_on_queue(body, args.only)
        print(f"{args.only} local worker(s): {res['wall_s']:.1f} s wall, {res['span_s']:.1f} s from first claim to "
              f"last cell, {60 * n / res['span_s']:.2f} cells per minute")
        return 0
    alone = trials_alone(body)
    figures["trials_alone_s"] = alone
    print(f"trials alone (serial, in process): {alone:.1f} s = {alone / (n * args.trials):.3f} s per trial", flush=True)

    from distributed import LocalCluster

    runs: dict[str, dict] = {}
    for label, workers in (("1 local worker", 1), ("2 local workers", 2)):
        runs[label] = run_on_queue(body, workers)
        print(f"  {label}: done", flush=True)
    if args.scheduler:
        runs[f"Dask at {args.scheduler}"] = run_on_queue(body, 1, args.scheduler)
    else:
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                          host="127.0.0.1", memory_limit="1GiB") as cluster:
            runs["Dask LocalCluster, 2 workers"] = run_on_queue(body, 1, cluster.scheduler_address)
    print("  Dask: done", flush=True)

    ref = numbers(runs["1 local worker"]["cells"])
    identical = all(numbers(r["cells"]) == ref for r in runs.values())
    one = runs["1 local worker"]["span_s"]
    print()
    print(f"{'configuration':32s} {'cells/min':>10s} {'speed-up':>9s} {'span s':>8s} {'start-up s':>11s} "
          f"{'DB span s':>10s}")
    for label, r in runs.items():
        cpm = 60 * n / r["span_s"]
        print(f"{label:32s} {cpm:10.2f} {one / r['span_s']:8.2f}x {r['span_s']:8.1f} {r['startup_s']:11.1f} "
              f"{r['db_span_s']:10.1f}")
        figures["runs"][label] = {"cells_per_minute": cpm, "speedup": one / r["span_s"], "span_s": r["span_s"],
                                  "startup_s": r["startup_s"], "db_span_s": r["db_span_s"]}
    overhead = one / alone - 1
    figures["dispatch_overhead_1_worker"] = overhead
    tasks = runs["1 local worker"]["trial_task_s"]
    queue_overhead = runs["1 local worker"]["db_span_s"] / tasks - 1  # both from the database's timestamps
    figures["queue_overhead_1_worker"] = queue_overhead
    print(f"queue overhead per cell beyond its trial tasks (1 worker, same run: claims, aggregation, gaps): "
          f"{100 * queue_overhead:.1f} % ({(runs['1 local worker']['db_span_s'] - tasks) / n:.2f} s a cell)")
    figures["identical_numbers"] = identical
    print(f"dispatch overhead per cell beyond the trials (1 worker): {100 * overhead:.1f} % "
          f"({(one - alone) / n:.2f} s a cell)")
    print(f"identical numbers in every cell across the three runs: {identical}")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1))
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
