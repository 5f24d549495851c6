#!/usr/bin/env python
"""The reproduction report as a view of committed data (issue 24).

    python scripts/reproduce.py --render              # docs/reproduction.md, README's results block and the
                                                      # figures from docs/data/*.nc alone: no trial runs
    python scripts/reproduce.py --check               # arm by arm: computed by this engine code? (0 / 1 stale / 2)
    python scripts/reproduce.py --restamp             # re-stamp stale arms whose first trials re-run to the same answers
    python scripts/reproduce.py --trials 300 --seed 1 # run the arms of seed 1 (300 trials each), write their data
    python scripts/reproduce.py --arms 'vesta-j2/*' --trials 20 --data /tmp/d   # any subset, anywhere

An **arm** is a named pipeline of a preset on a seed (:data:`ARMS`): the preset's default, the
paper's method (:func:`liaison.catalog.paper_method`) or the previous default
(:func:`liaison.catalog.previous_default`), with a few dotted settings on top. Its trials run
through the library's public :func:`liaison.montecarlo.run_trials`; its data file
``docs/data/{preset}__{arm}__s{seed}.nc`` is the campaign Dataset (:func:`liaison.dataset.campaign_dataset`)
kept compact: one value per trial (answers, bounds, verdicts, each stage's answer, the NEES and
NIS window statistics, timings), per-step series only for the default on seed 1 (the figures),
stamped with the scenario JSON and :func:`engine_identity`. A later engine code that re-runs an
arm's first trials to the same answers (``--restamp``) is recorded beside the files, in
``docs/data/reproduced.json`` (:data:`REPRODUCED`), not by rewriting them.
"""

from __future__ import annotations

import argparse
import fnmatch
import functools
import hashlib
import json
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

import liaison  # noqa: E402
from liaison import __version__, metrics, protocol  # noqa: E402
from liaison import verdicts as V  # noqa: E402
from liaison.catalog import get_preset, paper_method, previous_default  # noqa: E402
from liaison.dataset import campaign_dataset, open_results, to_netcdf  # noqa: E402
from liaison.montecarlo import run_trials  # noqa: E402
from liaison.scenario import Scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "data"
PRESETS = ("ceres-j2", "vesta-j2", "vesta-j2j3")
PAPER = {"ceres-j2": "about 80 %", "vesta-j2": "about 90 %", "vesta-j2j3": "about 80 %"}  # AAS 26-685's figures
STAGES = ("bank", "handover", "smoother")

PIPELINES = {"default": lambda s: s, "paper_method": paper_method, "previous_default": previous_default}


# --- the arms --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Arm:
    """A named pipeline of a preset on a seed: ``pipeline`` (a key of :data:`PIPELINES`) applied
    to the preset, then the dotted ``settings``; ``trials`` trials 0..trials-1 of ``seed``."""

    name: str
    preset: str
    pipeline: str
    seed: int
    trials: int
    settings: dict = field(default_factory=dict, hash=False)
    series: bool = False  # keep the per-step series the figures draw

    @property
    def key(self) -> str:
        return f"{self.preset}/{self.name}/s{self.seed}"

    def path(self, data: Path) -> Path:
        return data / f"{self.preset}__{self.name}__s{self.seed}.nc"

    def scenario(self) -> Scenario:
        d = PIPELINES[self.pipeline](get_preset(self.preset)).model_dump()
        for dotted, value in self.settings.items():
            node = d
            *parents, leaf = dotted.split(".")
            for p in parents:
                node = node[p]
            node[leaf] = value
        return Scenario.model_validate(d)


EKF = {"estimator.filter": "ekf"}
ALPHA_001 = {"ukf.alpha": 0.01, "estimator.handover.alpha": 0.01}
SEEDS = (1, 2, 3, 4, 5, 6, 7)
# what each seed was used for before this report (docs/decisions.md): none is untouched by the default's design
SEED_ROLE = {1: "tuning and report seed (in-sample)", 2: "decided the batch start and the pass check",
             3: "decided the warm start and the bank check (refused); split design trials",
             4: "split design trials", 5: "decided the split's first version; split design trials",
             6: "decided the split passes and keeping the modes", 7: "decided keeping the modes"}

ARMS: tuple[Arm, ...] = (  # sized to run in under an hour of 2 shared cores (load 8, 2026-12-22): vesta-j2j3, about
    # 5 times the cost of a trial of the others, runs fewer trials where the answer is clear with them
    *(Arm("default", p, "default", 1, 300, series=True) for p in PRESETS),
    *(Arm("paper", p, "paper_method", 1, 100 if p == "vesta-j2j3" else 200) for p in PRESETS),
    Arm("default", "vesta-mismatch", "default", 1, 50),
    Arm("default", "vesta-c22", "default", 1, 100),
    *(Arm("ekf", p, "default", 1, 50 if p == "vesta-j2j3" else 100, EKF) for p in PRESETS),
    *(Arm("ukf-alpha0.01", p, "default", 1, 50 if p == "vesta-j2j3" else 100, ALPHA_001) for p in PRESETS),
    *(Arm("default", p, "default", s, 30 if p == "vesta-j2j3" else 100) for s in SEEDS[1:] for p in PRESETS),
    *(Arm("previous", p, "previous_default", 1, 30 if p == "vesta-j2j3" else 50) for p in PRESETS),
)
ARM_LABELS = {"default": "the default pipeline", "paper": "the paper's method in liaison",
              "previous": "the previous default (the bank alone, alpha 0.01)",
              "ekf": "the default with the EKF in the bank and the augmented filter",
              "ukf-alpha0.01": "the default with the paper's unscented spread, alpha 0.01"}


def arm_of(key: str, arms=None) -> Arm:
    for a in arms or ARMS:
        if a.key == key:
            return a
    raise KeyError(key)


@functools.cache
def engine_identity() -> str:
    """The identity of the engine's code: sha256 over every ``liaison/**/*.py``, by path
    relative to the package and content. Any edit to the engine changes it, a restructuring
    that moves no answer too (then ``--restamp``)."""
    root = Path(liaison.__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


# --- one arm's data --------------------------------------------------------------------------

KEEP = ("J_true", "J_final", "sigma_J_final", "crlb_sigma_J", "crlb_z", "verdict", "handover_step", "stop_step",
        "n_refinements", "repairs", "nu0", "converged")
REQUIRED = ("J_true", "J_final", "crlb_sigma_J", "crlb_z", "verdict", "stage_J", "stage_crlb_z", "stage_step",
            "nees_half", "nis_window", "seconds", "pos_err_final", "vel_err_final")


def _v(dims, data, units, long_name):
    return xr.Variable(dims, data, attrs={"units": units, "long_name": long_name})


def arm_dataset(arm: Arm, scenario: Scenario, trials: list, seconds: list[float]) -> xr.Dataset:
    """The compact campaign Dataset of one arm (see the module docstring)."""
    full = campaign_dataset(trials, scenario, seed=arm.seed)
    ds = full[[k for k in KEEP if k in full]].drop_vars(["step", "t", "state", "state2", "state_units", "measurement"],
                                                         errors="ignore")
    names = list(full.coefficient.values)
    n, nj = len(trials), len(names)
    sJ = np.full((n, len(STAGES), nj), np.nan)
    sS, sZ = np.full_like(sJ, np.nan), np.full_like(sJ, np.nan)
    step = np.full((n, len(STAGES)), -1, np.int32)
    chi2, limit, accepted = np.full(n, np.nan), np.full(n, np.nan), np.full(n, -1, np.int8)
    for i, tr in enumerate(sorted(trials, key=lambda t: t.index)):
        for k, (name, st) in enumerate((s, tr.stages_json().get(s)) for s in STAGES):
            if st is None:
                continue
            sJ[i, k], sS[i, k] = st["J"], st["sigma_J"]
            sZ[i, k] = [np.nan if v is None else v for v in st["crlb_z"]]
            step[i, k] = st["step"]
            if name == "smoother":
                chi2[i] = np.nan if st.get("chi2") is None else st["chi2"]
                limit[i] = np.nan if st.get("chi2_limit") is None else st["chi2_limit"]
                accepted[i] = -1 if st.get("accepted") is None else int(bool(st["accepted"]))
    trs = sorted(trials, key=lambda t: t.index)
    K = trs[0].t.size - 1
    window = protocol.steady_window(K, scenario.convergence.window_fraction)
    err = np.stack([tr.error[-1] for tr in trs])
    ds = ds.assign_coords(stage=_v(("stage",), np.array(STAGES), "1", "stage of the pipeline"))
    ds = ds.assign(
        stage_J=_v(("trial", "stage", "coefficient"), sJ, "1", "the stage's final answer (NaN: the stage did not run)"),
        stage_sigma_J=_v(("trial", "stage", "coefficient"), sS, "1", "1-sigma of stage_J"),
        stage_crlb_z=_v(("trial", "stage", "coefficient"), sZ, "1", "stage_J's error in trial-matched bound sigmas"),
        stage_step=_v(("trial", "stage"), step, "1", "step at which the stage gave its answer (-1: did not run)"),
        smoother_chi2=_v(("trial",), chi2, "1", "the smoother fit's chi-square (NaN: no smoother)"),
        smoother_chi2_limit=_v(("trial",), limit, "1", "its test's limit"),
        smoother_accepted=_v(("trial",), accepted, "1", "the smoother's answer was adopted (1), not (0), no smoother (-1)"),
        nees_half=_v(("trial",), np.array([metrics.second_half_mean_nees(tr.nees) / protocol.NEES_DOF for tr in trs]),
                     "1", "mean NEES / 12 over the second half of the steps (the consistency target's statistic)"),
        nees_window=_v(("trial",), np.array([protocol.nees_statistic(tr.nees[window]) for tr in trs]), "1",
                       "mean NEES / 12 over the steady window (the nees criterion's statistic)"),
        nis_window=_v(("trial",), np.array([np.nanmean(np.concatenate([[np.nan], tr.nis])[window]) / protocol.NIS_DOF
                                            for tr in trs]), "1", "mean NIS / 2 over the steady window"),
        seconds=_v(("trial",), np.asarray(seconds, float), "s", "wall time of the trial (one process)"),
        pos_err_final=_v(("trial", "spacecraft"), np.stack([np.linalg.norm(err[:, 0:3], axis=1),
                                                             np.linalg.norm(err[:, 6:9], axis=1)], axis=1), "km",
                         "final position error"),
        vel_err_final=_v(("trial", "spacecraft"), np.stack([np.linalg.norm(err[:, 3:6], axis=1),
                                                             np.linalg.norm(err[:, 9:12], axis=1)], axis=1), "km s-1",
                         "final velocity error"),
    )
    if arm.series:  # float32: the figures' resolution
        t = trs[0].t
        ds = ds.assign_coords(step=_v(("step",), np.arange(K + 1, dtype=np.int32), "1", "filter step"),
                              t=_v(("step",), np.asarray(t, float), "s", "time since the initial epoch"))
        crlb = np.stack([np.asarray(tr.crlb_sigma_J, float) for tr in trs])
        ds = ds.assign(
            nees_step=_v(("trial", "step"), np.stack([tr.nees for tr in trs]).astype(np.float32), "1", "fused NEES"),
            J_z_step=_v(("trial", "step", "coefficient"),
                        ((np.stack([tr.J_est for tr in trs]) - np.stack([tr.J_true for tr in trs])[:, None])
                         / crlb[:, None]).astype(np.float32), "1", "the filter's J error in bound sigmas per step"),
            pos_err_step=_v(("trial", "step", "spacecraft"),
                            np.stack([np.stack([np.linalg.norm(tr.error[:, 0:3], axis=1),
                                                np.linalg.norm(tr.error[:, 6:9], axis=1)], axis=1) for tr in trs])
                            .astype(np.float32), "km", "position error per step"))
    ds.attrs.update(full.attrs)
    ds.attrs.update(arm=arm.name, preset=arm.preset, pipeline=arm.pipeline, settings_json=json.dumps(arm.settings),
                    engine_identity=engine_identity(), computed_utc=time.strftime("%Y-%m-%d", time.gmtime()),
                    machine=f"{platform.machine()}, {os.cpu_count()} cores", restamps="")
    ds.attrs.pop("summary_json", None)
    return ds


def run_arm(arm: Arm, trials: int | None = None, data: Path = DATA) -> Path:
    """Run ``arm`` (``trials`` overrides its count) through :func:`liaison.montecarlo.run_trials`
    in this process, timing each trial, and write its data file."""
    scenario = arm.scenario()
    n = arm.trials if trials is None else trials
    stamps = [time.perf_counter()]
    trs = run_trials(scenario, range(n), arm.seed, workers=1, on_trial=lambda *a: stamps.append(time.perf_counter()))
    ds = arm_dataset(arm, scenario, trs, list(np.diff(stamps)))
    data.mkdir(parents=True, exist_ok=True)
    tmp = arm.path(data).with_suffix(".tmp")
    to_netcdf(ds, tmp)
    tmp.replace(arm.path(data))
    return arm.path(data)


def _run_job(job):
    arm, trials, data = job
    t0 = time.perf_counter()
    path = run_arm(arm, trials, Path(data))
    return arm.key, path, time.perf_counter() - t0


def run_arms(arms, trials, data: Path, workers: int) -> None:
    """Every arm of ``arms``, ``workers`` arms at a time (each arm's trials in one process, so
    that its per-trial timings are one process's)."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    jobs = [(a, trials, str(data)) for a in arms]
    if workers <= 1:
        done = map(_run_job, jobs)
    else:
        pool = ProcessPoolExecutor(max_workers=workers)
        done = (f.result() for f in as_completed([pool.submit(_run_job, j) for j in jobs]))
    for key, path, dt in done:
        print(f"{key}: {dt:.0f} s -> {path}", file=sys.stderr, flush=True)


# --- the data's state ------------------------------------------------------------------------

class DataError(Exception):
    """A data file that is missing or unreadable; names the file and the arm."""


def _unreadable_reason(exc: Exception) -> str:
    """Why a data file could not be read, in words about the file. xarray's own message for a
    file that is not NetCDF suggests installing other IO backends (netcdf4, h5netcdf, ...),
    which would not help: the files are NetCDF 3, read by scipy."""
    text = str(exc).strip()
    if "not a valid NetCDF 3 file" in text or "IO backends" in text:
        return "not a NetCDF 3 file"
    if isinstance(exc, IndexError):
        return "a truncated NetCDF file"
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"


def load_arm(arm: Arm, data: Path) -> xr.Dataset:
    """The arm's campaign Dataset, with its engine stamp as :data:`REPRODUCED` records it
    (:func:`reproduced_stamp`). Raises :class:`DataError` naming the arm and the file."""
    path = arm.path(data)
    if not path.exists():
        raise DataError(f"{arm.key}: {path} no data file")
    try:
        ds = open_results(path)
        missing = [v for v in REQUIRED if v not in ds]
        if missing:
            raise ValueError(f"lacks {', '.join(missing)}")
        json.loads(ds.attrs["scenario_json"])
        ds.attrs["engine_identity"]
    except Exception as exc:  # noqa: BLE001 - any failure to read is the file's
        raise DataError(f"{arm.key}: {path} unreadable ({_unreadable_reason(exc)})") from None
    stamp = reproduced_stamp(arm, data)
    if stamp is not None:
        ds.attrs["engine_identity"] = stamp["engine_identity"]
        ds.attrs["restamps"] = (ds.attrs.get("restamps", "") + " " + stamp["restamps"]).strip()
    return ds


# --- re-stamps, kept beside the data ------------------------------------------------------------
# A re-stamp says "this engine code re-ran the arm's first trials to the stored answers". It is
# recorded in one small JSON file beside the data, keyed by arm and by the sha256 of the data
# file it vouches for, so that a re-stamp rewrites a few hundred bytes instead of every
# campaign file (3.7 MB), and a re-run arm (new bytes) drops its old re-stamps by itself.

REPRODUCED = "reproduced.json"  # in the data directory


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _reproduced(data: Path) -> dict:
    path = data / REPRODUCED
    if not path.exists():
        return {}
    try:
        table = json.loads(path.read_text())
    except ValueError as exc:
        raise DataError(f"{path}: unreadable ({exc})") from None
    if not isinstance(table, dict):
        raise DataError(f"{path}: not a table of arms")
    return table


def reproduced_stamp(arm: Arm, data: Path) -> dict | None:
    """The re-stamp recorded for ``arm``'s data file as it is now, or None (none, or one
    recorded for other bytes)."""
    stamp = _reproduced(data).get(arm.key)
    if stamp and stamp.get("data_sha256") == _sha256(arm.path(data)):
        return stamp
    return None


def _record_reproduced(arm: Arm, data: Path, engine: str, restamps: str) -> None:
    table = _reproduced(data)
    table[arm.key] = {"data_sha256": _sha256(arm.path(data)), "engine_identity": engine, "restamps": restamps}
    tmp = data / (REPRODUCED + ".tmp")
    tmp.write_text(json.dumps(dict(sorted(table.items())), indent=1) + "\n")
    tmp.replace(data / REPRODUCED)


def scenario_changes(a, b, path: str = "") -> list[str]:
    """Dotted paths where two scenario dumps differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [c for k in sorted(set(a) | set(b)) for c in scenario_changes(a.get(k), b.get(k), f"{path}.{k}" if path else k)]
    return [] if a == b else [path]


def arm_state(arm: Arm, data: Path) -> tuple[str, str]:
    """("current" | "stale" | "missing" | "corrupt", why) of one arm's data."""
    try:
        ds = load_arm(arm, data)
    except DataError as exc:
        return ("missing" if "no data file" in str(exc) else "corrupt"), str(exc).split(": ", 1)[1]
    stored = Scenario.model_validate(json.loads(ds.attrs["scenario_json"])).model_dump(mode="json")
    changes = scenario_changes(stored, arm.scenario().model_dump(mode="json"))
    if changes:
        return "stale", "its scenario is not the arm's: " + "; ".join(changes[:3])
    if ds.attrs["engine_identity"] != engine_identity():
        return "stale", f"computed by other engine code ({ds.attrs['engine_identity'][:12]}; this is {engine_identity()[:12]})"
    return "current", ""


def check(arms, data: Path) -> int:
    states = [(a, *arm_state(a, data)) for a in arms]
    for a, state, why in states:
        print(f"{state:8s} {a.key}" + (f": {why}" if why else ""))
    counts = {s: sum(x == s for _, x, _ in states) for s in ("current", "stale", "missing", "corrupt")}
    print(f"{len(states)} arms: " + ", ".join(f"{n} {s}" for s, n in counts.items()) + f" (engine {engine_identity()[:12]})")
    return 2 if counts["missing"] or counts["corrupt"] else 1 if counts["stale"] else 0


RESTAMP_TRIALS = 3  # trials re-run per arm by --restamp
RESTAMP_Z = 1e-6  # stage answers within this many bound sigmas, NEES within this relative


def reproduces(arm: Arm, ds: xr.Dataset, n: int = RESTAMP_TRIALS) -> tuple[bool, str]:
    """Do the first ``n`` trials of ``arm``, re-run by this engine code, give the stored answers
    (the same verdicts and stage steps; every stage's J within :data:`RESTAMP_Z` bound sigmas;
    the NEES statistics within RESTAMP_Z relative)?"""
    n = min(n, ds.sizes["trial"])
    fresh = arm_dataset(arm, arm.scenario(), run_trials(arm.scenario(), range(n), arm.seed), [0.0] * n)
    old = ds.isel(trial=slice(0, n))
    if not (np.array_equal(fresh.verdict.values, old.verdict.values)
            and np.array_equal(fresh.stage_step.values, old.stage_step.values)):
        return False, "a verdict or a stage's step differs"
    for v in ("stage_crlb_z", "crlb_z"):
        d = np.nan_to_num(np.abs(fresh[v].values - old[v].values), nan=0.0)
        if d.max(initial=0.0) > RESTAMP_Z or not np.array_equal(np.isnan(fresh[v].values), np.isnan(old[v].values)):
            return False, f"{v} differs by {d.max():.3g} sigmas"
    for v in ("nees_half", "nees_window"):
        if not np.allclose(fresh[v].values, old[v].values, rtol=RESTAMP_Z, atol=0):
            return False, f"{v} differs"
    return True, ""


def restamp(arms, data: Path) -> int:
    """Re-stamp every arm whose data are stale only by the engine identity when its first
    trials re-run to the stored answers (:func:`reproduces`); the others are named."""
    failed = 0
    for a in arms:
        state, why = arm_state(a, data)
        if state != "stale" or not why.startswith("computed by other engine"):
            print(f"{state:8s} {a.key}: " + (why or "nothing to do"))
            failed += state != "current"
            continue
        ds = load_arm(a, data)
        ok, why = reproduces(a, ds)
        if not ok:
            print(f"refused  {a.key}: {why}; re-run it")
            failed += 1
            continue
        previous = reproduced_stamp(a, data)
        step = f"{ds.attrs['engine_identity'][:12]}->{engine_identity()[:12]}({min(RESTAMP_TRIALS, ds.sizes['trial'])} trials)"
        _record_reproduced(a, data, engine_identity(), ((previous["restamps"] + " ") if previous else "") + step)
        print(f"restamped {a.key}")
    return 1 if failed else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, help="trials per arm (default: the arm's count in ARMS)")
    ap.add_argument("--seed", type=int, help="run only the arms of this seed")
    ap.add_argument("--arms", nargs="*", default=["*"], help="arm keys preset/arm/sSEED, shell patterns")
    ap.add_argument("--workers", type=int, default=2, help="arms run at a time")
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--out", default=str(ROOT / "docs" / "reproduction.md"))
    ap.add_argument("--readme", default=str(ROOT / "README.md"), help="README whose results block is rewritten ('' = none)")
    ap.add_argument("--check", action="store_true", help="say arm by arm whether its data are this engine code's "
                    "(exit 0 all current, 1 naming the stale ones, 2 naming missing or unreadable files)")
    ap.add_argument("--render", action="store_true", help="write the report from the data files alone (no trial runs; "
                    "a missing or unreadable file is named with its arm, exit 2)")
    ap.add_argument("--restamp", action="store_true", help="re-stamp the arms stale only by the engine identity whose "
                    f"first {RESTAMP_TRIALS} trials re-run to the stored answers")
    args = ap.parse_args(argv)
    data = Path(args.data)
    selected = [a for a in ARMS if any(fnmatch.fnmatch(a.key, p) for p in args.arms)
                and (args.seed is None or a.seed == args.seed)]
    if args.check:
        return check(selected, data)
    if args.restamp:
        return restamp(selected, data)
    if not args.render:
        run_arms(selected, args.trials, data, args.workers)
        absent = [a.key for a in ARMS if not a.path(data).exists()]
        if absent:
            print(f"ran {len(selected)} arms; the report needs every arm, {len(absent)} have no data in {data} "
                  f"({', '.join(absent[:3])}{', ...' if len(absent) > 3 else ''}): not rendered", file=sys.stderr)
            return 0
    import report  # noqa: E402  (scripts/, beside this file)
    try:
        t0 = time.perf_counter()
        report.render(ARMS, data, Path(args.out), Path(args.readme) if args.readme else None)
    except DataError as exc:
        print(f"error: --render needs every arm's data file: {exc}", file=sys.stderr)
        return 2
    print(f"rendered in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import reproduce  # noqa: E402  (one module, so that report.py's imports are these)
    sys.exit(reproduce.main())
