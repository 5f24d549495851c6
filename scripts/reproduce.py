#!/usr/bin/env python
"""Regenerate docs/reproduction.md: the paper's three Monte Carlo studies, and ours.

    python scripts/reproduce.py                     # 300 trials per preset and arm (about 30 min on 2 cores)
    python scripts/reproduce.py --trials 10 --out /tmp/repro.md   # a quick look
    python scripts/reproduce.py --check             # arm by arm: computed by this engine code? (0 / 1 stale / 2 missing)
    python scripts/reproduce.py --render            # the report from the data files alone, never a trial run

For each preset it runs, on the same seeds and trials, the paper's exact method, the
previous default (the bank alone, alpha = 0.01), and the 2 x 2 paired study of the default
pipeline (refinement rule x close-approach gate); every trial is judged by the evaluation
protocol (liaison.protocol) against its own trial-matched Cramer-Rao bound. Then it writes
the report and its figures (PNG: liaison.figures through Plotly's image export) beside it. Every number in the report comes
from this run; nothing is typed in except the paper's own figures. Each arm's results are
cached under build/repro/ (keyed by preset, arm, trials and seed), so re-rendering costs
nothing; delete the folder to recompute. A newly run arm is stamped with the identity of the
engine code that computed it (:func:`engine_identity`, a hash of liaison/**/*.py); a cached
arm is re-run only when its scenario changed, and ``--check`` says which are stale.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import liaison  # noqa: E402
from liaison import __version__, figures, protocol  # noqa: E402
from liaison import verdicts as V  # noqa: E402
from liaison.verdicts import (efficiency_ratio_ci, holm, in_band, mcnemar, no_farther_from_one,  # noqa: E402
                              no_worse_counts, target_met)
from liaison.calibration import (false_alarm_and_power, known_j_scenario, scaled_chi2_quantile,  # noqa: E402
                                 window_statistics)
from liaison.metrics import aggregate  # noqa: E402
from liaison import montecarlo  # noqa: E402
from liaison.catalog import get_preset, paper_method, previous_default  # noqa: E402
from liaison.scenario import Scenario

import rotating_study  # noqa: E402  (scripts/, beside this file)
from report_helpers import pct, rate, scenario_changes  # noqa: E402

PAPER = {  # what the paper reports (AAS 26-685, "Numerical Simulation")
    "ceres-j2": {"convergence": "about 80 %", "refinements": "about 4"},
    "vesta-j2": {"convergence": "about 90 %", "refinements": "about 4"},
    "vesta-j2j3": {"convergence": "about 80 %", "refinements": "about 15"},
}
PRESETS = ("ceres-j2", "vesta-j2", "vesta-j2j3")
PAPER_RATE = {"ceres-j2": 0.80, "vesta-j2": 0.90, "vesta-j2j3": 0.80}  # the paper's "about" figures


# --- figures ---------------------------------------------------------------------

def write_figures(by_preset: dict[str, dict], fig_dir: Path) -> None:
    """The report's images, ``{preset}-{kind}.png`` from each preset's results:
    liaison.figures (the dashboard's figures, gathered in grids) through Plotly's image
    export (kaleido; one browser for them all)."""
    t0 = time.perf_counter()
    figs = {f"{name}-{kind}": fig for name, r in by_preset.items() for kind, fig in figures.report_figures(r).items()}
    paths = figures.write_images(figs, fig_dir)
    dt = time.perf_counter() - t0
    print(f"{len(paths)} figures in {dt:.1f} s ({dt / len(paths):.2f} s each)", file=sys.stderr)


# --- the runs ----------------------------------------------------------------------

def edited(base: Scenario, **changes) -> Scenario:
    """``base`` with dotted fields changed, e.g. edited(s, **{"ukf.alpha": 0.01})."""
    d = base.model_dump()
    for path, value in changes.items():
        node = d
        *parents, leaf = path.split(".")
        for p in parents:
            node = node[p]
        node[leaf] = value
    return Scenario.model_validate(d)


GATE_PAIRS = {"robust": "robust+gate", "paper-rule": "paper-rule+gate"}  # gate-off arm -> its gate-on twin
ARM_LABELS = {
    "paper": "paper's method (alpha 0.01, paper's rule, no gate, bank to the end)",
    "previous": "previous default (alpha 0.01, robust rule, gate 3, bank to the end)",
    "robust+gate": "onboard stages of the earlier default (the studies' reference): robust rule, gate 3, alpha 1, "
                   "unscented bank update, hand-over to a Cartesian augmented filter",
    "robust": "the earlier default's onboard stages, robust rule, no gate",
    "paper-rule+gate": "the earlier default's onboard stages, paper's rule, gate 3",
    "paper-rule": "the earlier default's onboard stages, paper's rule, no gate",
}
ARM_LABELS["smoother"] = "the earlier default pipeline: its onboard stages, then the batch smoother"
ARM_LABELS["previous-100"] = "previous default, first 100 trials again (the stop-rule study's baseline, with Psi kept)"
ARM_LABELS["previous+hold20"] = "previous default with the stop rule: stop refining once Psi held 20 steps"
ARM_LABELS["previous+shrink2"] = "previous default with the stop rule: stop when a refinement shrinks the span < 2x"
ARM_LABELS["ukf-alpha0.01"] = "the earlier default's onboard stages with the paper's unscented spread (alpha 0.01 in the bank and the augmented filter)"
ARM_LABELS["ekf"] = "the earlier default's onboard stages with the extended Kalman filter (bank and augmented filter; liaison.ekf)"
ARM_LABELS["parts4"] = "the earlier default's onboard stages with each measurement of the augmented filter applied as 4 tempered updates"
ARM_LABELS["bank-iplf"] = "the earlier default's onboard stages with the bank's update re-linearised twice"
ARM_LABELS["bank-iplf+smoother"] = "the earlier default pipeline with the bank's update re-linearised twice"
ARM_LABELS["iplf+elements"] = ("onboard stages of the default before the batch start: the earlier default with the bank's "
                               "update re-linearised twice and the augmented filter in equinoctial elements")
ARM_LABELS["iplf+elements+smoother"] = ("the default pipeline before the smoother's chi-square test: those onboard stages, "
                                        "then the batch smoother from one start, always accepted")
ARM_LABELS["iplf+elements+smoother-test"] = ("the default pipeline before the batch start: those onboard stages, then the "
                                             "batch smoother (the ground answer), re-started when its fit fails the "
                                             "chi-square test and kept only when a fit passes it")
ARM_LABELS["batch"] = "iplf+elements with the batch start at every hand-over (no arc condition)"
ARM_LABELS["batch+smoother-test"] = "iplf+elements+smoother-test with the batch start at every hand-over"
ARM_LABELS["batch+check"] = "batch with the pass check"
ARM_LABELS["batch+check+smoother-test"] = "batch+smoother-test with the pass check"
ARM_LABELS["batch1p"] = "iplf+elements with the batch start once the measurements span a full orbit"
ARM_LABELS["batch1p+smoother-test"] = "iplf+elements+smoother-test with the batch start after a full orbit"
ARM_LABELS["batch1p+check"] = "onboard stages of the default: batch1p with the pass check"
ARM_LABELS["batch1p+check+smoother-test"] = "the default pipeline: batch1p+check, then the tested batch smoother"
ARM_LABELS["restart"] = ("onboard stages with the augmented filter restarted at t0 at the hand-over (the bank's J as "
                         "its prior, over the stored measurements), kept when it agrees with the bank's state")
ARM_LABELS["gate6"] = ("onboard stages with the close-approach gate at 6 relative-position sigmas instead of 3 (bank "
                       "and augmented filter)")
ARM_LABELS["grid10"] = "the earlier default pipeline on a 10 x 10 (J2, J3) grid instead of 20 x 20"
ARM_LABELS["grid10-default"] = "the default pipeline on a 10 x 10 (J2, J3) grid instead of 20 x 20"
FILTER_ARMS = ("ukf-alpha0.01", "ekf", "robust+gate")  # the UKF-against-EKF study: only the filter differs
DEFAULT_ARM = "batch1p+check+split+bank+modes+smoother-test"  # the default pipeline: onboard stages, then the tested
ONBOARD_ARM = "batch1p+check+split+bank+modes"  # batch smoother; and the same trials' onboard answer
# The default before the batch start and the pass check (the reference of the candidates
# judged before them, and of theirs).
ELEMENTS_DEFAULT = "iplf+elements+smoother-test"
ELEMENTS_ONBOARD = "iplf+elements"
# The studies below (gate x rule, UKF against EKF, tempered updates, grid, smoother stages, the two
# candidates) were run on the default as it was before the bank's re-linearised update and the
# element coordinates were adopted: these two arms, pinned by STUDY_BASE, are their reference.
STUDY_DEFAULT = "smoother"
STUDY_ONBOARD = "robust+gate"
STUDY_BASE = {"ukf.update_iterations": 0, "estimator.handover.coordinates": "cartesian",
              "estimator.smoother_test_alpha": 0.0, "estimator.handover.restart": "none",
              "estimator.handover.pass_check": False, "estimator.handover.pass_check_warm_start": False,
              "estimator.handover.bank_check": False, "estimator.handover.split_passes": False,
              "estimator.handover.split_bank_passes": False, "estimator.handover.split_keep_modes": False}
STOP_ARMS = ("previous-100", "previous+hold20", "previous+shrink2")
STOP_TRIALS = 100  # the stop-rule study runs the first 100 trials of the same seed


# Settings shared by the later arms (dotted scenario paths, see :func:`edited`).
ELEMENTS = {"ukf.update_iterations": 2, "estimator.handover.coordinates": "elements"}
PIPELINE = {"estimator.smoother": True, "estimator.smoother_test_alpha": 1e-3}
BATCH_ANY_ARC = {"estimator.handover.restart": "batch", "estimator.handover.batch_min_periods": 0.0}
BATCH_FULL_ORBIT = {"estimator.handover.restart": "batch", "estimator.handover.batch_min_periods": 1.0}
CHECK = {"estimator.handover.pass_check": True}
WARM = {"estimator.handover.pass_check_warm_start": True}
BANK_CHECK = {"estimator.handover.bank_check": True}
SPLIT = {"estimator.handover.split_passes": True}
SPLIT_BANK = {"estimator.handover.split_bank_passes": True}
KEEP_MODES = {"estimator.handover.split_keep_modes": True}


def arm_scenarios(name: str, every: bool = False) -> dict[str, Scenario]:
    """The report's arms of preset ``name`` on its seed; ``every``: also the arms that ran on
    some presets only, for every preset (the held-out seed's arms come from here)."""
    default = edited(get_preset(name), **{"estimator.smoother": False})
    base = edited(default, **STUDY_BASE)
    previous = previous_default(base)
    return {
        "paper": paper_method(base),
        "previous": previous,
        "robust+gate": base,
        "robust": edited(base, **{"ukf.close_approach_gate": 0.0}),
        "paper-rule+gate": edited(base, **{"mmae.refinement": "paper"}),
        "paper-rule": edited(base, **{"mmae.refinement": "paper", "ukf.close_approach_gate": 0.0}),
        "smoother": edited(base, **{"estimator.smoother": True}),
        "previous-100": previous,
        "previous+hold20": edited(previous, **{"mmae.stop_rule": {"hold_steps": 20}}),
        "previous+shrink2": edited(previous, **{"mmae.stop_rule": {"min_shrink": 2.0}}),
        "ukf-alpha0.01": edited(base, **{"ukf.alpha": 0.01, "estimator.handover.alpha": 0.01}),
        "ekf": edited(base, **{"estimator.filter": "ekf"}),
        "parts4": edited(base, **{"estimator.handover.update_parts": 4}),
        "bank-iplf": edited(base, **{"ukf.update_iterations": 2}),
        "bank-iplf+smoother": edited(base, **{"ukf.update_iterations": 2, "estimator.smoother": True}),
        "iplf+elements": edited(base, **{"ukf.update_iterations": 2, "estimator.handover.coordinates": "elements"}),
        "iplf+elements+smoother": edited(base, **{"ukf.update_iterations": 2, "estimator.handover.coordinates": "elements",
                                                  "estimator.smoother": True}),
        "iplf+elements+smoother-test": edited(base, **{"ukf.update_iterations": 2, "estimator.handover.coordinates": "elements",
                                                       "estimator.smoother": True, "estimator.smoother_test_alpha": 1e-3}),
        # the restart at t0 was run on vesta-j2 first (onboard arm); its rule failed there, so the
        # other presets and its pipeline arm were not run (restart_decision)
        **({"restart": edited(base, **{"ukf.update_iterations": 2, "estimator.handover.coordinates": "elements",
                                       "estimator.handover.restart": "t0"})} if name == "vesta-j2" else {}),
        "batch": edited(base, **ELEMENTS, **BATCH_ANY_ARC),
        "batch+smoother-test": edited(base, **ELEMENTS, **PIPELINE, **BATCH_ANY_ARC),
        # the batch start with the pass check but no arc condition: stopped unfinished (its vesta-j2
        # pipeline arm and both ceres-j2 arms never ran) to free the machine for batch1p+check
        **({"batch+check": edited(base, **ELEMENTS, **BATCH_ANY_ARC, **CHECK)} if every or name != "ceres-j2" else {}),
        **({"batch+check+smoother-test": edited(base, **ELEMENTS, **PIPELINE, **BATCH_ANY_ARC, **CHECK)}
           if every or name == "vesta-j2j3" else {}),
        "batch1p+check+smoother-test": edited(base, **ELEMENTS, **PIPELINE, **BATCH_FULL_ORBIT, **CHECK),
        "batch1p+check": edited(base, **ELEMENTS, **BATCH_FULL_ORBIT, **CHECK),
        # the pass check's warm start, then the bank check: decided on seed 3 (WARM_HELDOUT_SEED)
        **({"batch1p+check+warm+smoother-test": edited(base, **ELEMENTS, **PIPELINE, **BATCH_FULL_ORBIT, **CHECK, **WARM),
            "batch1p+check+warm+bank+smoother-test": edited(base, **ELEMENTS, **PIPELINE, **BATCH_FULL_ORBIT, **CHECK,
                                                            **WARM, **BANK_CHECK),
            # the split passes, then with the bank's hand-over before a pass: decided on seed 6 (SPLIT_HELDOUT_SEED)
            "batch1p+check+split+smoother-test": edited(base, **ELEMENTS, **PIPELINE, **BATCH_FULL_ORBIT, **CHECK,
                                                        **SPLIT),
            "batch1p+check+split+bank+smoother-test": edited(base, **ELEMENTS, **PIPELINE, **BATCH_FULL_ORBIT, **CHECK,
                                                             **SPLIT, **SPLIT_BANK)} if every else {}),
        # the same keeping the mixture's modes: decided on seeds 7 and 6 (MODES_SEEDS)
        "batch1p+check+split+bank+modes+smoother-test": edited(base, **ELEMENTS, **PIPELINE, **BATCH_FULL_ORBIT, **CHECK,
                                                               **SPLIT, **SPLIT_BANK, **KEEP_MODES),
        "batch1p+check+split+bank+modes": edited(base, **ELEMENTS, **BATCH_FULL_ORBIT, **CHECK, **SPLIT, **SPLIT_BANK,
                                                 **KEEP_MODES),
        # the arc condition alone: decided on seed 2 (HELDOUT_ARMS); on seed 1 it ran on vesta-j2j3,
        # and onboard on vesta-j2, where no hand-over comes after a full orbit (the reference's run)
        **({"batch1p": edited(base, **ELEMENTS, **BATCH_FULL_ORBIT)} if every or name != "ceres-j2" else {}),
        **({"batch1p+smoother-test": edited(base, **ELEMENTS, **PIPELINE, **BATCH_FULL_ORBIT)}
           if every or name == "vesta-j2j3" else {}),
        # the gate at 6 sigmas was run on vesta-j2 first; its rule failed there, so the other
        # presets and its pipeline arm were not run (gate6_decision)
        **({"gate6": edited(base, **{"ukf.update_iterations": 2, "estimator.handover.coordinates": "elements",
                                     "ukf.close_approach_gate": 6.0})} if name == "vesta-j2" else {}),
        **({"grid10": edited(base, **{"estimator.smoother": True, "mmae.grids.J2.count": 10, "mmae.grids.J3.count": 10}),
            "grid10-default": edited(default, **{"estimator.smoother": True, "mmae.grids.J2.count": 10,
                                                 "mmae.grids.J3.count": 10})}
           if "J3" in base.mmae.grids else {}),
    }


def run_trials(scenario: Scenario, indices, seed: int, workers: int) -> list:
    """The trials ``indices`` of ``scenario`` (the library's public :func:`liaison.montecarlo.run_trials`)."""
    return montecarlo.run_trials(scenario, indices, seed, workers)


def run_arm(name: str, arm: str, scenario: Scenario, trials: int, seed: int, workers: int, twins: dict) -> dict:
    """One arm's results. A gate-off arm re-runs only the trials its gate-on twin gated:
    where the gate never fired, the two runs are the same computation (the gate is a test
    that changes nothing when it does not fire; tests/test_augmented.py::test_a_gate_that_never_fires_changes_nothing checks it)."""
    t0 = time.perf_counter()
    rerun = None
    if arm in GATE_PAIRS and GATE_PAIRS[arm] in twins:
        twin = twins[GATE_PAIRS[arm]]
        rerun = [tr.index for tr in twin if tr.gated_steps]
        fresh = {tr.index: tr for tr in run_trials(scenario, rerun, seed, workers)}
        trs = [fresh.get(tr.index, tr) for tr in twin]
    else:
        trs = run_trials(scenario, range(trials), seed, workers)
    seconds = time.perf_counter() - t0
    twins[arm] = trs
    results = aggregate(scenario, trs, seed=seed)
    return {"results": results, "seconds": seconds, "rerun": rerun}


def arm_files(name: str, trials: int, seed: int, cache: Path, only=None) -> list[tuple[str, Scenario, int, Path]]:
    """(arm, its scenario, its trial count, its data file) of every arm of ``name`` (or of the
    arms ``only``, from :func:`arm_scenarios` with ``every``) on ``seed``."""
    out = []
    for arm, scenario in arm_scenarios(name, every=only is not None).items():
        if only is not None and arm not in only:
            continue
        n_arm = min(trials, STOP_TRIALS) if arm in STOP_ARMS else trials
        out.append((arm, scenario, n_arm, cache / f"{name}__{arm}__n{n_arm}__s{seed}.json"))
    return out


def cached_arms(name: str, trials: int, seed: int, workers: int, cache: Path, only=None) -> dict:
    """Every arm of ``name`` (or the arms ``only``, from :func:`arm_scenarios` with ``every``)
    on ``seed``, from the cache when its scenario is unchanged, else run and cached (stamped
    with :func:`engine_identity`)."""
    out, twins = {}, {}
    for arm, scenario, n_arm, path in arm_files(name, trials, seed, cache, only):
        if path.exists() and not (arm in GATE_PAIRS.values() and any(
                not (cache / f"{name}__{a}__n{trials}__s{seed}.json").exists() for a, b in GATE_PAIRS.items() if b == arm)):
            stored = json.loads(path.read_text())
            stale = scenario_changes(stored["results"]["scenario"], scenario.model_dump(mode="json"))
            if not stale:
                out[arm] = stored
                print(f"{name} {arm} (seed {seed}): cached", file=sys.stderr)
                continue
            print(f"{name} {arm}: cache is stale ({'; '.join(stale[:3])}), re-running", file=sys.stderr)
        out[arm] = run_arm(name, arm, scenario, n_arm, seed, workers, twins)
        out[arm]["engine"] = engine_identity()
        if arm not in (DEFAULT_ARM, ONBOARD_ARM):  # only these arms' per-trial error series feed figures
            for key in ("err", "J_err"):
                out[arm]["results"]["metrics"].pop(key, None)
        path.write_text(json.dumps(out[arm]))
        su = out[arm]["results"]["summary"]
        print(f"{name} {arm}: {out[arm]['seconds']:.0f} s, converged {su['criteria']['converged']['rate']:.3f}",
              file=sys.stderr)
    return out


@functools.cache
def engine_identity() -> str:
    """The identity of the engine's code: sha256 over every ``liaison/**/*.py``, by path
    relative to the package and content. Any edit to the engine changes it, a restructuring
    that moves no answer too (the arms are then re-stamped, see issue 24's contract)."""
    root = Path(liaison.__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def arm_state(path: Path, scenario: Scenario) -> tuple[str, str]:
    """("current" | "stale" | "missing" | "corrupt", why) of one arm's data file: current when
    its scenario is the arm's and it is stamped with this engine code's identity."""
    if not path.exists():
        return "missing", "no data file"
    try:
        stored = json.loads(path.read_text())
        changes = scenario_changes(stored["results"]["scenario"], scenario.model_dump(mode="json"))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return "corrupt", f"unreadable ({type(exc).__name__}: {exc})"
    if changes:
        return "stale", "its scenario is not the arm's: " + "; ".join(changes[:3])
    if stored.get("engine") != engine_identity():
        return "stale", ("computed by other engine code (" + stored["engine"][:12] + ")" if stored.get("engine")
                         else "no engine identity stamped (computed before stamps existed)")
    return "current", ""


class DataOnly:
    """The arms' data read as they are, never a trial run (``--check`` and ``--render``): a
    drop-in for :func:`cached_arms` that records each arm's :func:`arm_state`."""

    def __init__(self):
        self.states: list[tuple[str, Path, str, str]] = []  # (preset arm (seed), file, state, why)

    def arms(self, name: str, trials: int, seed: int, workers: int, cache: Path, only=None) -> dict:
        out = {}
        for arm, scenario, _, path in arm_files(name, trials, seed, cache, only):
            state, why = arm_state(path, scenario)
            self.states.append((f"{name} {arm} (seed {seed})", path, state, why))
            if state in ("current", "stale"):
                out[arm] = json.loads(path.read_text())
        return out

    def unreadable(self) -> list[str]:
        return [f"{what}: {path} {why}" for what, path, state, why in self.states if state in ("missing", "corrupt")]

    def stale(self) -> list[str]:
        return [f"{what}: {path.name} {why}" for what, path, state, why in self.states if state == "stale"]


def gather(args, cache: Path, fetch) -> tuple:
    """Every arm the report reads, through ``fetch`` (:func:`cached_arms`, or
    :meth:`DataOnly.arms`): (runs, heldout, heldout3, other_seeds, split2, modes)."""
    runs = {name: fetch(name, args.trials, args.seed, args.workers, cache) for name in PRESETS}
    heldout = {name: fetch(name, args.trials, args.heldout_seed, args.workers, cache, only=HELDOUT_ARMS)
               for name in PRESETS}
    heldout3 = {name: fetch(name, args.trials, WARM_HELDOUT_SEED, args.workers, cache, only=WARM_ARMS)
                for name in PRESETS}
    other_seeds = {args.heldout_seed: heldout, WARM_HELDOUT_SEED: heldout3,
                   SPLIT_HELDOUT_SEED: {name: fetch(name, args.trials, SPLIT_HELDOUT_SEED, args.workers, cache,
                                                    only=SPLIT_ARMS) for name in PRESETS}}
    split2 = {name: fetch(name, args.trials, SPLIT_CONFIRM_SEED, args.workers, cache, only=SPLIT_ARMS)
              for name in PRESETS}
    modes = {seed: {name: fetch(name, args.trials, seed, args.workers, cache,
                                only=MODES_ARMS if seed in MODES_SEEDS else (WARM_REFERENCE,)) for name in PRESETS}
             for seed in CONSISTENCY_SEEDS}  # (the candidate ran on seeds 1, 6 and 7 only)
    return runs, heldout, heldout3, other_seeds, split2, modes


def check(args, cache: Path) -> int:
    """``--check``: arm by arm, whether its data were computed by this engine code for the arm's
    scenario. 0 when all are; 1 naming the stale ones; 2 naming missing or unreadable files."""
    data = DataOnly()
    gather(args, cache, data.arms)
    counts = {state: sum(s == state for _, _, s, _ in data.states) for state in ("current", "stale", "missing", "corrupt")}
    for what, path, state, why in data.states:
        print(f"{state:8s} {what}" + (f": {why}" if why else ""))
    print(f"{len(data.states)} arms: " + ", ".join(f"{n} {state}" for state, n in counts.items()) +
          f" (engine {engine_identity()[:12]})")
    return 2 if data.unreadable() else 1 if data.stale() else 0


# The held-out check of the batch start's arc condition: designed on the report's seed, so
# decided on the next seed, which no candidate had run on (docs/method.md, "Batch start").
HELDOUT_REFERENCE = "iplf+elements+smoother-test"
HELDOUT_CANDIDATES = ("batch1p+smoother-test", "batch1p+check+smoother-test")
HELDOUT_ARMS = (HELDOUT_REFERENCE, *HELDOUT_CANDIDATES)


# The pass check's warm start and the bank check: designed from seed-1 trials (vesta-j2 292,
# vesta-j2j3 293), so decided on seed 3, which no arm had run on, in this order, each against the
# default as it stood (the rule in docs/method.md, "Pass check", was written before the runs).
WARM_HELDOUT_SEED = 3
WARM_REFERENCE = "batch1p+check+smoother-test"
WARM_CANDIDATES = ("batch1p+check+warm+smoother-test", "batch1p+check+warm+bank+smoother-test")
WARM_ARMS = (WARM_REFERENCE, *WARM_CANDIDATES)
# The split passes (and the bank's hand-over before a pass): designed from single trials of seeds 1-5,
# so decided on seed 6, which no arm had run on (the rule in docs/method.md, "Split passes").
SPLIT_HELDOUT_SEED = 6
SPLIT_CONFIRM_SEED = 2  # and, by the same rule, on seed 2, where the first version failed (docs/method.md)
SPLIT_CANDIDATES = ("batch1p+check+split+smoother-test", "batch1p+check+split+bank+smoother-test")
SPLIT_ARMS = (WARM_REFERENCE, *SPLIT_CANDIDATES)
# Keeping the mixture's modes (with the split passes and the bank's hand-over before a pass): designed
# from single trials of seeds 1-5, so decided on seed 7, which nothing had run on, and on seed 6, none
# of whose trials it was designed from; it had to pass on both (docs/method.md, "Keeping the modes").
MODES_SEEDS = (7, 6)
MODES_CANDIDATE = "batch1p+check+split+bank+modes+smoother-test"
MODES_ARMS = (WARM_REFERENCE, MODES_CANDIDATE)
CONSISTENCY_SEEDS = (2, 3, 4, 5, 6, 7)  # the other seeds of the table "Consistency" (on 4 and 5 only the default before
# keeping the modes ran, and on 5 the first split version too)
WARM_LABELS = {
    WARM_CANDIDATES[0]: "**The pass check's warm start** (`estimator.handover.pass_check_warm_start`: the check's fit "
                        "is also started from the last accepted fit's (x0, J), and the start of lower chi-square wins)",
    WARM_CANDIDATES[1]: "**The bank check** (`estimator.handover.bank_check`: the pass check in the bank stage too; a "
                        "bank found beyond its own chi-square limit from a fit that passes its test hands over at once, "
                        "from the fit)",
    SPLIT_CANDIDATES[0]: "**The split passes** (`estimator.handover.split_passes`: before a measurement whose range "
                         "is far from linear over it, the augmented filter is split into a Gaussian sum along its most "
                         "uncertain relative-position direction; the measurements weigh the components, and the "
                         "estimate is the mixture's mean and covariance)",
    SPLIT_CANDIDATES[1]: "**The split passes with the bank's hand-over before a pass** "
                         "(`estimator.handover.split_bank_passes`: the bank hands over before such a measurement, so "
                         "that the augmented filter, which can be split, takes the pass)",
    MODES_CANDIDATE: "**Keeping the modes** (`estimator.handover.split_keep_modes`, with the split passes and the "
                     "bank's hand-over: the mixture's weights follow each component's innovation fit, e^T S^-1 e, "
                     "without the log det S term that paid the sharpest components, and the pass check leaves a "
                     "mixture of several components alone)"}


# The verdicts are the library's (liaison.verdicts); these adapters take a cached arm's record
# ({"results": the results JSON, "seconds", "rerun"}) instead of the results JSON.

def onboard_window_means(res: dict) -> dict[int, float]:
    """:func:`liaison.verdicts.onboard_window_means` of a cached arm."""
    return V.onboard_window_means(res["results"])


def onboard_anees(res: dict) -> float | None:
    """:func:`liaison.verdicts.onboard_anees` of a cached arm."""
    return V.onboard_anees(res["results"])


def divergent_trials(res: dict, threshold: float = V.DIVERGENT_NEES) -> list[int]:
    """:func:`liaison.verdicts.divergent_trials` of a cached arm."""
    return V.divergent_trials(res["results"], threshold)


def warm_decisions(heldout: dict, candidates=WARM_CANDIDATES) -> list[tuple[str, str, bool | None, list[str]]]:
    """The seed-3 rule (and seed 6's, with ``candidates`` :data:`SPLIT_CANDIDATES`), candidate by
    candidate, each against the default as it stood: on every preset, :func:`no_worse_counts`, and
    the onboard ANEES/12 over the onboard crlb5 trials (:func:`onboard_anees`) in [0.85, 1.15] or
    no farther from 1 than the reference's. Returns (candidate, reference, adopted or None while an
    arm is missing, rows)."""
    out, against = [], WARM_REFERENCE
    for cand in candidates:
        adopt, rows = True, []
        for name in PRESETS:
            H = heldout.get(name, {})
            if against not in H or cand not in H:
                adopt = None
                break
            r = V.heldout_rule(H[cand]["results"], H[against]["results"])
            adopt &= r["passes"]
            rows.append(f"`{name}`: {r['words']}; onboard ANEES/12 (crlb5 trials) {fnum(r['anees'])} against "
                        f"{fnum(r['anees_reference'])}")
        out.append((cand, against, adopt, rows))
        if adopt:
            against = cand
    return out


def modes_decision(modes: dict) -> tuple[bool | None, list[str]]:
    """Keeping the modes, by the rule of the warm start (:func:`warm_decisions`) on each of
    :data:`MODES_SEEDS`, against the default before it; adopted only when it passes on both.
    Returns (adopted, or None while an arm is missing; the sentences)."""
    rules = [(seed, warm_decisions(modes.get(seed) or {}, (MODES_CANDIDATE,))[0]) for seed in MODES_SEEDS]
    if any(adopt is None for _, (_, _, adopt, _) in rules):
        return None, []
    adopted = all(adopt for _, (_, _, adopt, _) in rules)
    out = []
    for seed, (cand, against, adopt, rows) in rules:
        held = "which nothing had run on" if seed == MODES_SEEDS[0] else "none of whose trials it was designed from"
        out.append(f"- {WARM_LABELS[cand]}, on seed {seed} ({held}), against `{against}`: " + "; ".join(rows)
                   + ". By the rule of the warm start, fixed before the run, it " + ("passes." if adopt else "fails."))
    out.append(f"- Keeping the modes had to pass on seeds {MODES_SEEDS[0]} and {MODES_SEEDS[1]} to become the default: "
               + ("it passes on both, and is **adopted**" + (" (the default since)." if DEFAULT_ARM == MODES_CANDIDATE
                                                               else f". (The report's DEFAULT_ARM, `{DEFAULT_ARM}`, "
                                                                    "disagrees: the script needs updating.)")
                  if adopted else "it is **not adopted**."))
    return adopted, out


def heldout_decision(heldout: dict, cand: str) -> tuple[bool | None, list[str]]:
    """The rule fixed before the held-out runs, on every preset: the candidate's onboard
    stages (its hand-over stage's J with the same NEES) converge on at least as many trials as
    the reference's with no more crlb5 failures and no more catastrophic trials, and its
    pipeline converges on at least as many with no more catastrophic ones."""
    adopt, rows = True, []
    ref = HELDOUT_REFERENCE
    for name in PRESETS:
        H = heldout.get(name, {})
        if ref not in H or cand not in H:
            return None, []
        r = V.heldout_rule(H[cand]["results"], H[ref]["results"], consistency=False)
        adopt &= r["passes"]
        rows.append(f"`{name}` (batch start used on {batch_start_used(H[cand])} trials) " + r["words"])
    return adopt, rows


def batch_start_used(res: dict) -> int:
    """How many of an arm's trials the batch start's fit was tried on."""
    return sum("batch_chi2" in t["stages"]["bank"] for t in res["results"]["trials"])


def cached_calibration(trials: int, seed: int, cache: Path) -> list[dict]:
    path = cache / f"calibration__n{trials}__s{seed}.json"
    if path.exists():
        return json.loads(path.read_text())
    rows = []
    for name in PRESETS:
        T = window_statistics(known_j_scenario(get_preset(name)), trials, seed)
        fa, power = false_alarm_and_power(T, protocol.NEES_WINDOW_THRESHOLD)
        rows.append({"geometry": name, "mean": float(T.mean()), "sd": float(T.std(ddof=1)),
                     "q999_empirical": float(np.quantile(T, 0.999)), "q999_fitted": scaled_chi2_quantile(T, 0.999),
                     "false_alarms": int(np.sum(T > protocol.NEES_WINDOW_THRESHOLD)), "n": trials, "power_1p5": power})
    path.write_text(json.dumps(rows))
    return rows


# --- paired statistics -------------------------------------------------------------

def verdicts(res: dict, criterion: str = "converged") -> np.ndarray:
    """:func:`liaison.verdicts.trial_verdicts` of a cached arm."""
    return V.trial_verdicts(res["results"], criterion)


def z_matrix(res: dict) -> np.ndarray:
    """:func:`liaison.verdicts.crlb_z_matrix` of a cached arm."""
    return V.crlb_z_matrix(res["results"])


# --- report --------------------------------------------------------------------------

def fnum(v, digits: int = 3) -> str:
    return "n/a" if v is None else f"{v:.{digits}g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1, help="campaign seed of every arm (the tuning used seed 100)")
    ap.add_argument("--heldout-seed", type=int, default=2, help="seed of the held-out check of the batch start")
    ap.add_argument("--calibration-trials", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--cache", default="build/repro")
    ap.add_argument("--out", default="docs/reproduction.md")
    ap.add_argument("--readme", default="README.md", help="README whose results block is rewritten ('' = none)")
    ap.add_argument("--check", action="store_true",
                    help="say, arm by arm, whether its data were computed by this engine code for the arm's scenario "
                         "(exit 0 if all are, 1 naming the stale ones, 2 naming missing or unreadable files); runs nothing")
    ap.add_argument("--render", action="store_true",
                    help="write the report from the data files alone, never running a trial (a missing or unreadable "
                         "file is named with its arm, exit 2)")
    args = ap.parse_args(argv)
    out, cache = Path(args.out), Path(args.cache)
    if args.check:
        return check(args, cache)
    if args.render:  # from the data files alone: first whether they are all there
        data = DataOnly()
        gathered = gather(args, cache, data.arms)
        calibration_file = cache / f"calibration__n{args.calibration_trials}__s20261214.json"
        missing = data.unreadable() + ([] if calibration_file.exists() else [f"calibration: {calibration_file} no data file"])
        for name, scenario in rotating_study.scenarios().items():  # (rotating_study.cached re-runs a changed one)
            path = cache / f"rotating__{name}__n{args.trials}__s{args.seed}.json"
            state, why = arm_state(path, scenario)
            if state in ("missing", "corrupt") or why.startswith("its scenario"):
                missing.append(f"rotating study {name} (seed {args.seed}): {path} {why}")
        if missing:
            print("error: --render needs every arm's data file:\n  " + "\n  ".join(missing), file=sys.stderr)
            return 2
        for line in data.stale():
            print(f"warning: stale data rendered as they are: {line}", file=sys.stderr)
    fig_dir = out.parent / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    cache.mkdir(parents=True, exist_ok=True)
    for name in PRESETS:  # the report's "default" must be the code's
        arms, default = arm_scenarios(name), get_preset(name)
        # (the smoother's test acts only with the smoother: the onboard arm keeps it at 0, as cached)
        onboard = edited(default, **{"estimator.smoother": False, "estimator.smoother_test_alpha": 0.0})
        for arm, expected in ((DEFAULT_ARM, default), (ONBOARD_ARM, onboard)):
            if arms[arm] != expected:
                raise SystemExit(f"{name}: the report's arm {arm!r} is not the code's default scenario")
    if not args.render:
        gathered = gather(args, cache, cached_arms)
    runs, heldout, heldout3, other_seeds, split2, modes = gathered
    calibration = cached_calibration(args.calibration_trials, 20261214, cache)
    rotating = rotating_study.cached(args.trials, args.seed, args.workers, cache)
    # the per-step series are the onboard arm's: the smoother changes only J_final
    write_figures({name: runs[name][ONBOARD_ARM]["results"] for name in PRESETS}, fig_dir)
    out.write_text(render(runs, calibration, args, fig_dir.relative_to(out.parent), rotating, heldout, heldout3,
                          other_seeds, split2, modes))
    print(f"wrote {out}", file=sys.stderr)
    if args.readme:
        update_readme(Path(args.readme), readme_block(runs, args))
        print(f"updated {args.readme}", file=sys.stderr)
    return 0


README_START, README_END = "<!-- results:start (written by scripts/reproduce.py) -->", "<!-- results:end -->"


def update_readme(path: Path, block: str) -> None:
    """Replace the README's results block (between the markers) with ``block``."""
    text = path.read_text()
    i, j = text.index(README_START), text.index(README_END)
    path.write_text(text[:i + len(README_START)] + "\n" + block + text[j:])


def readme_block(runs, args) -> str:
    """The README's "What it achieves" table: protocol figures only, beside the paper's."""
    n = args.trials
    L = [f"From `docs/reproduction.md` ({n} trials per preset and arm, seed {args.seed}, every trial judged by the "
         "evaluation protocol against its own Cramer-Rao bound; 95 % Wilson intervals; 'paper's method' is the "
         "paper's exact method run in liaison, 'default' the default pipeline):\n",
         "| preset | paper's 3-sigma criterion: the paper / paper's method / default | converged (NEES test and J within "
         "5 bound sigmas): paper's method / default | J error / Cramer-Rao bound, RMS over the non-catastrophic "
         "trials: paper's method -> default | catastrophic trials (a J beyond 10 bound sigmas): paper's method -> default |",
         "|---|---|---|---|---|"]
    for name in PRESETS:
        P, D = runs[name]["paper"]["results"]["summary"], runs[name][DEFAULT_ARM]["results"]["summary"]
        eff = "; ".join(f"{j} {fnum(P['efficiency'][j]['without_catastrophic'])} -> "
                        f"{fnum(D['efficiency'][j]['without_catastrophic'])}" for j in D["J_names"])
        cat = f"{P['efficiency'][D['J_names'][0]]['catastrophic']} -> {D['efficiency'][D['J_names'][0]]['catastrophic']}"
        L.append(f"| `{name}` | {PAPER[name]['convergence']} / {rate(P['criteria']['paper_3sigma'])} / "
                 f"{rate(D['criteria']['paper_3sigma'])} | {rate(P['criteria']['converged'])} / "
                 f"{rate(D['criteria']['converged'])} | {eff} | {cat} of {n} |")
    met = [name for name in PRESETS if _target_met(runs[name][ONBOARD_ARM]["results"]["summary"], n)]
    missed = [name for name in PRESETS if name not in met]
    L.append("")
    L.append("The onboard filter's consistency target (ANEES/12 over the `crlb5` trials in [0.85, 1.15], at most 1 % "
             f"`crlb5` failures) is met on {', '.join(f'`{m}`' for m in met) or 'no preset'}"
             + (f" and not on {', '.join(f'`{m}`' for m in missed)}; `docs/reproduction.md` shows where the rest "
                "comes from." if missed else "; `docs/reproduction.md` has it on the other seeds."))
    L.append("")
    return "\n".join(L) + "\n"


_target_met = V.summary_target_met  # (summary, n): the consistency target on a results summary
onboard_consistency = V.consistency  # (summary) -> (ANEES/12 over the crlb5 trials, crlb5 failures)


def _versus(R: dict, arm: str, ref: str) -> tuple:
    """An arm against its reference on the same trials: (arm's headline rate, the reference's,
    the exact McNemar test of :func:`mcnemar` with the reference first (uncorrected), the
    efficiency ratios arm / reference with their paired bootstrap intervals)."""
    t = mcnemar(verdicts(R[ref]), verdicts(R[arm]))
    ra = R[arm]["results"]["summary"]["criteria"]["converged"]["rate"]
    rb = R[ref]["results"]["summary"]["criteria"]["converged"]["rate"]
    return ra, rb, t, efficiency_ratio_ci(z_matrix(R[ref]), z_matrix(R[arm]))


def study_evidence(runs: dict, heldout: dict | None = None, args=None, heldout3: dict | None = None,
                   heldout6: dict | None = None, split2: dict | None = None, modes: dict | None = None) -> list[str]:
    """The evidence section's sentences on the filter, tempered-update and grid studies."""
    out, parts, favour = [], [], []
    for name in PRESETS:
        R = runs[name]
        if "ekf" not in R:
            continue
        e = _versus(R, "ekf", STUDY_ONBOARD)
        a = _versus(R, "ukf-alpha0.01", STUDY_ONBOARD)
        anees = [onboard_consistency(R[arm]["results"]["summary"])[0] for arm in FILTER_ARMS]
        cons = [fnum(v) for v in anees]
        parts.append(f"`{name}` EKF {pct(e[0])} and UKF alpha 0.01 {pct(a[0])} against UKF alpha 1 {pct(e[1])} "
                     f"(exact McNemar p {e[2]['p']:.2g} and {a[2]['p']:.2g}; ANEES/12 over the crlb5 trials, UKF alpha 0.01 / "
                     f"EKF / UKF alpha 1: {' / '.join(cons)})")
        best = max(FILTER_ARMS, key=lambda arm: R[arm]["results"]["summary"]["criteria"]["converged"]["rate"])
        favour.append(best == STUDY_ONBOARD and e[2]["p"] < 0.05 and None not in anees
                      and anees[2] < min(anees[0], anees[1]))
    if parts:
        verdict = ("The data favour the UKF with alpha = 1 on every preset: it converges most often, the EKF "
                   "significantly less everywhere, and both filters that linearise at the estimate (the EKF and the "
                   "alpha-0.01 UKF, whose points sample almost no curvature) are the less consistent ones, as "
                   "docs/method.md explains: they take information from the curvature of range and range-rate."
                   if all(favour) else "The data do not favour one filter on every preset; see the table.")
        out.append("- **UKF against EKF** (onboard stages, headline convergence): " + "; ".join(parts) + ". "
                   + verdict)
    adopt, rows = True, []
    for name in PRESETS:
        R = runs[name]
        if "parts4" not in R:
            adopt = False
            continue
        ra, rb, _, ratios = _versus(R, "parts4", STUDY_ONBOARD)
        ok = ra >= rb and all(hi < 1 for _, _, hi in ratios)
        adopt &= ok
        rows.append(f"`{name}` {pct(ra)} against {pct(rb)}, efficiency ratio "
                    + ", ".join(f"{r:.3g} [{lo:.3g}, {hi:.3g}]" for r, lo, hi in ratios))
    if rows:
        out.append("- **Tempered updates (4 parts)**: " + "; ".join(rows) + ". By the rule fixed before this run "
                   "(rate not lower and every efficiency interval below 1, on every preset) they are "
                   + ("**adopted**." if adopt else "**not adopted**: the default keeps one update."))
    adopt, rows = bank_iplf_decision(runs)
    if rows:
        out.append("- **The bank's update re-linearised** (`ukf.update_iterations = 2`): " + "; ".join(rows) + ". By the "
                   "rule fixed before this run (docs/method.md: on every preset the default pipeline's convergence not "
                   "lower at p < 0.05, no more onboard crlb5 failures, and on vesta-j2j3 the onboard ANEES/12 closer "
                   "to 1) it is " + ("**adopted**." if adopt else "**not adopted**."))
    adopt, rows = elements_decision(runs)
    if rows:
        out.append("- **The augmented filter in equinoctial elements, with the bank's update re-linearised**: "
                   + "; ".join(rows) + ". By the rule fixed before this run (docs/method.md, \"Element coordinates\": "
                   "on every preset the default pipeline's convergence not lower at p < 0.05, no more onboard crlb5 "
                   "failures, and the onboard ANEES/12 in [0.85, 1.15] or closer to 1) the pair is "
                   + ("**adopted** (and kept in the default since)." if adopt else "**not adopted**."))
    adopt, rows = gate6_decision(runs)
    if rows:
        out.append("- **A wider close-approach gate** (6 relative-position sigmas instead of 3, bank and augmented "
                   "filter): " + "; ".join(rows) + ". By the rule fixed before this run (on every preset the pipeline "
                   "converging on at least as many trials, no more onboard crlb5 failures, and the onboard ANEES/12 in "
                   "[0.85, 1.15] or closer to 1) it is " + ("**adopted**." if adopt else "**not adopted**: the gate stays at 3."))
    adopt, rows = restart_decision(runs)
    if rows:
        out.append("- **The augmented filter restarted at t0** (`estimator.handover.restart = \"t0\"`: at the hand-over it "
                   "starts again from the filter's initial estimate with the bank's J as its prior and re-runs the stored "
                   "measurements, kept when its state agrees with the bank's): " + "; ".join(rows) + ". By the rule fixed "
                   "before this run (on every preset the onboard stages converging on at least as many trials with no "
                   "more crlb5 failures and no more catastrophic trials, and the pipeline likewise) it is "
                   + ("**adopted**." if adopt else "**not adopted**: the augmented filter starts from the bank's state."))
    for arm, what in (("batch", "**The batch start at every hand-over** (`estimator.handover.restart = \"batch\"`, "
                                "`batch_min_periods = 0`: the augmented filter starts from a batch least-squares fit "
                                "of (x0, J) to the measurements so far, carried to the hand-over, when the fit passes "
                                "its chi-square test)"),
                      ("batch+check", "**The batch start with the pass check** (`estimator.handover.pass_check`: once "
                                      "per pass, at the farthest range, the filter is re-started from a batch fit of "
                                      "every measurement so far when that fit passes its test and the filter lies "
                                      "beyond its own chi-square limit from it)")):
        adopt, rows = batch_rule(runs, arm)
        partial = [f"`{name}` onboard converged {trial_counts(runs[name][arm])[0]} against "
                   f"{trial_counts(runs[name][ELEMENTS_ONBOARD])[0]}, crlb5 failures {trial_counts(runs[name][arm])[1]} "
                   f"against {trial_counts(runs[name][ELEMENTS_ONBOARD])[1]}" for name in PRESETS if arm in runs[name]]
        if not rows and partial:
            out.append(f"- {what}, stopped before its rule could be judged (its arms did not run on every preset, "
                       "to free the machine for the candidate below that adds the arc condition): " + "; ".join(partial)
                       + ".")
        if rows:
            out.append(f"- {what}: " + "; ".join(rows) + ". By the rule fixed before this run (on every preset the "
                       "onboard stages converging on at least as many trials with no more crlb5 failures and no more "
                       "catastrophic trials, the pipeline converging on at least as many with no more catastrophic "
                       "ones, and both still so without the trials diagnosed before the rule) it is "
                       + ("**adopted**." if adopt else "**not adopted**."))
    seed = args.heldout_seed if args is not None else "held-out"
    passed = {}
    for cand, what in (("batch1p+smoother-test", "**The batch start after a full orbit** (`batch_min_periods = 1`: the "
                        "batch start is used only once the measurements span one period of spacecraft 1; over a "
                        "shorter arc the fit's posterior is curved and its Gauss-Newton covariance misrepresents it)"),
                       ("batch1p+check+smoother-test", "**The batch start after a full orbit, with the pass check**")):
        adopt, rows = heldout_decision(heldout or {}, cand)
        if rows:
            out.append(f"- {what}. It was designed on this report's seed, so it was decided on seed {seed}, which "
                       "no candidate had run on before its rule was fixed (the same trial count per preset, paired "
                       "with the default of that seed; onboard verdicts from the hand-over stage's J): "
                       + "; ".join(rows) + ". By the rule fixed before that run (on every preset the onboard stages "
                       "converging on at least as many trials with no more crlb5 failures and no more catastrophic "
                       "trials, and the pipeline converging on at least as many with no more catastrophic ones) it "
                       + ("passes." if adopt else "fails."))
            passed[cand] = adopt
    if passed:
        winners = [c for c, ok in passed.items() if ok]
        totals = {c: sum(trial_counts(heldout[name][c], stage="handover")[0] for name in PRESETS) for c in passed}
        if winners:
            best = max(winners, key=lambda c: (totals[c], -sum(trial_counts(heldout[name][c], stage="handover")[1]
                                                               for name in PRESETS), c == HELDOUT_CANDIDATES[0]))
            out.append(f"- Of the candidates that pass, the default is the one with more onboard converged trials over "
                       f"the three presets on seed {seed} (the tie-break fixed with the rule): "
                       + ", ".join(f"{c} {totals[c]}" for c in winners) + f". **`{best}` became the default**"
                       + (", and is." if best == DEFAULT_ARM else
                          ", and stayed it until the seed-3 decisions below." if best == WARM_REFERENCE else
                          f". (The report's DEFAULT_ARM, `{DEFAULT_ARM}`, disagrees: the script needs updating.)"))
    decisions = [(WARM_HELDOUT_SEED, "this report's seed", d) for d in warm_decisions(heldout3 or {})]
    decisions += [(SPLIT_HELDOUT_SEED, "seeds 1-5", d) for d in warm_decisions(heldout6 or {}, SPLIT_CANDIDATES)]

    def verdict(passed):  # seed 6's rule is the first of two (seed 2's below)
        return (f"**passes** (it also has to pass on seed {SPLIT_CONFIRM_SEED}, below)." if passed else
                "fails, so it is **not adopted**.")
    for seed_h, designed, (cand, against, adopt, rows) in decisions:
        what = WARM_LABELS[cand]
        if adopt is None:
            continue
        out.append(f"- {what}. It was designed from single trials of {designed}, so it was decided on seed "
                   f"{seed_h}, which no arm had run on before its rule was fixed, against `{against}` (onboard "
                   "verdicts from the hand-over stage's J): " + "; ".join(rows) + ". By the rule fixed before that run "
                   "(on every preset the onboard stages converging on at least as many trials with no more crlb5 "
                   "failures and no more catastrophic trials, the pipeline converging on at least as many with no more "
                   "catastrophic ones, and the onboard ANEES/12 over the crlb5 trials in [0.85, 1.15] or no farther "
                   "from 1 than the reference's) it " + (verdict(adopt) if seed_h == SPLIT_HELDOUT_SEED else
                                                        "is **adopted**." if adopt else "is **not adopted**."))
    for cand, against, adopt, rows in warm_decisions(split2 or {}, SPLIT_CANDIDATES):
        if adopt is not None:
            out.append(f"- {WARM_LABELS[cand]}, on seed {SPLIT_CONFIRM_SEED} (where its first version failed; its rule "
                       f"requires it to pass there too before it becomes the default), against `{against}`: "
                       + "; ".join(rows) + ". By the same rule it " + ("passes, and is **adopted**." if adopt else
                                                                       "fails, so it is **not adopted**."))
    out += modes_decision(modes or {})[1]
    adopt, rows = smoother_test_decision(runs)
    if rows:
        out.append("- **The smoother's chi-square test** (`estimator.smoother_test_alpha = 1e-3`: a fit whose chi-square "
                   "fails the test is re-started from a leading part of the pass, and the filter's answer stands when no "
                   "start passes): " + "; ".join(rows) + ". By the rule fixed before this run (on every preset at least "
                   "as many converged trials and no more catastrophic ones) it is "
                   + ("**adopted** (and kept in the default since)." if adopt else "**not adopted**."))
    for name in PRESETS:
        R = runs[name]
        for arm, ref, which in (("grid10", STUDY_DEFAULT, "earlier default"), ("grid10-default", DEFAULT_ARM, "default")):
            if arm in R:
                ra, rb, t, _ = _versus(R, arm, ref)
                c = R[arm]["results"]["summary"]["criteria"]["converged"]
                out.append(f"- **10 x 10 grid** (`{name}`, {which} pipeline): converged {rate(c)} against {pct(rb)} on "
                           f"20 x 20 (exact McNemar p {t['p']:.2g}); the 95 % target is "
                           + ("met." if c["rate"] >= 0.95 else "not met."))
    return out


def candidate_decision(runs: dict, onboard: str, pipeline: str, consistent) -> tuple[bool, list[str]]:
    """A pre-registered default-change rule: on every preset the candidate ``pipeline`` arm's
    convergence not lower than the earlier default's at McNemar p < 0.05, its ``onboard``
    arm with no more crlb5 failures, and ``consistent(name, anees, anees_before)`` true.
    Returns whether it is adopted and one sentence per preset (none while an arm is missing)."""
    adopt, rows = True, []
    for name in PRESETS:
        R = runs[name]
        if onboard not in R or pipeline not in R:
            return False, []
        ra, rb, t, _ = _versus(R, pipeline, STUDY_DEFAULT)
        (va, fa), (vb, fb) = (onboard_consistency(R[arm]["results"]["summary"]) for arm in (onboard, STUDY_ONBOARD))
        adopt &= not (ra < rb and t["p"] < 0.05) and fa <= fb and consistent(name, va, vb)
        rows.append(f"`{name}` converged {pct(ra)} against {pct(rb)} (p {t['p']:.2g}), onboard crlb5 failures {fa} "
                    f"against {fb}, ANEES/12 {fnum(va)} against {fnum(vb)}")
    return adopt, rows


_closer_to_one = V.closer_to_one


def elements_decision(runs: dict) -> tuple[bool, list[str]]:
    """The rule for the pair (``ukf.update_iterations = 2``, element coordinates)
    (docs/method.md, "Element coordinates"): ANEES/12 in [0.85, 1.15] or closer to 1."""
    return candidate_decision(runs, "iplf+elements", "iplf+elements+smoother",
                              lambda name, va, vb: in_band(va) or _closer_to_one(va, vb))


def smoother_test_decision(runs: dict) -> tuple[bool, list[str]]:
    """The rule for the smoother's chi-square test (``estimator.smoother_test_alpha = 1e-3``,
    docs/method.md, "Batch smoother"), fixed before its run: on every preset the default
    pipeline with the test converges on at least as many trials as without it, and has no
    more catastrophic trials. (The onboard stages are the same computation in both arms.)"""
    adopt, rows, before = True, [], "iplf+elements+smoother"
    for name in PRESETS:
        R = runs[name]
        if ELEMENTS_DEFAULT not in R or before not in R:
            return False, []
        ra, rb, t, _ = _versus(R, ELEMENTS_DEFAULT, before)
        sa, sb = (R[arm]["results"]["summary"] for arm in (ELEMENTS_DEFAULT, before))
        ca, cb = (su["efficiency"][su["J_names"][0]]["catastrophic"] for su in (sa, sb))
        adopt &= ra >= rb and ca <= cb
        rows.append(f"`{name}` converged {pct(ra)} against {pct(rb)} ({t['b_only']} trials gained, {t['a_only']} lost; "
                    f"exact McNemar p {t['p']:.2g}), catastrophic {ca} against {cb}")
    return adopt, rows


def gate6_decision(runs: dict) -> tuple[bool, list[str]]:
    """The rule for the close-approach gate at 6 sigmas (docs/method.md, "Close-approach
    gate"), fixed before its run: on every preset the pipeline with it converges on at least
    as many trials as with the gate at 3, its onboard stages have no more crlb5 failures, and
    their ANEES/12 is in [0.85, 1.15] or closer to 1."""
    def onboard_ok(sa, sb):
        (va, fa), (vb, fb) = onboard_consistency(sa), onboard_consistency(sb)
        ok = fa <= fb and (in_band(va) or _closer_to_one(va, vb))
        return ok, f"onboard crlb5 failures {fa} against {fb}, ANEES/12 {fnum(va)} against {fnum(vb)}"

    return onboard_first_decision(runs, "gate6", onboard_ok, lambda sa, sb: True)


def restart_decision(runs: dict) -> tuple[bool, list[str]]:
    """The rule for the hand-over's restart at t0 (docs/method.md, "Restart at t0"), fixed
    before its run on this seed: :func:`_no_worse_onboard` and :func:`_no_more_catastrophic`."""
    return onboard_first_decision(runs, "restart", _no_worse_onboard, _no_more_catastrophic)


# Seed-1 trials diagnosed one by one before the rule of the batch start was fixed (its
# clause (c) leaves them out of both arms): vesta-j2 116, 146, 292, 293 and vesta-j2j3 109,
# 152, 153, 243 (docs/method.md, "Batch start").
BATCH_DIAGNOSED = {"vesta-j2": (116, 146, 292, 293), "vesta-j2j3": (109, 152, 153, 243)}


def trial_counts(res: dict, stage: str | None = None, drop=()) -> tuple[int, int, int]:
    """:func:`liaison.verdicts.trial_counts` of a cached arm: (converged, crlb5 failures,
    catastrophic), ``stage`` "handover" for a pipeline's onboard verdict."""
    return V.trial_counts(res["results"], stage, drop)


def batch_rule(runs: dict, arm: str) -> tuple[bool | None, list[str]]:
    """The rule fixed before the seed-1 runs of a batch-start arm (``batch``, ``batch+check``;
    docs/method.md, "Batch start"), on every preset: (a) its onboard stages converge on at
    least as many trials as ``iplf+elements`` with no more crlb5 failures and no more
    catastrophic trials; (b) its pipeline arm (``ARM+smoother-test``) converges on at least as
    many trials as the default with no more catastrophic ones; (c) both still hold without
    the trials diagnosed before the rule (:data:`BATCH_DIAGNOSED`). Returns (adopted, rows);
    None while an arm is missing."""
    adopt, rows = True, []
    for name in PRESETS:
        R = runs[name]
        if any(a not in R for a in (arm, arm + "+smoother-test", ELEMENTS_ONBOARD, ELEMENTS_DEFAULT)):
            return None, []
        clauses = []
        for drop in ((), BATCH_DIAGNOSED[name]) if name in BATCH_DIAGNOSED else ((),):
            ok, text = no_worse_counts(*(trial_counts(R[a], drop=drop) for a in
                                         (arm, ELEMENTS_ONBOARD, arm + "+smoother-test", ELEMENTS_DEFAULT)))
            clauses.append(ok)
            if not drop:
                rows.append(f"`{name}` {text} (of {len(R[arm]['results']['trials'])})")
        adopt &= all(clauses)
    return adopt, rows


def _counts(su: dict) -> tuple:
    """(headline rate, crlb5 failures, catastrophic trials) of an arm's summary."""
    return (su["criteria"]["converged"]["rate"], len(su["criteria"]["crlb5"]["outliers"]),
            su["efficiency"][su["J_names"][0]]["catastrophic"])


def _no_worse_onboard(sa: dict, sb: dict) -> tuple[bool, str]:
    """The candidate's onboard stages converge on at least as many trials as the reference's,
    with no more crlb5 failures and no more catastrophic trials."""
    (ra, fa, ca), (rb, fb, cb) = _counts(sa), _counts(sb)
    return ra >= rb and fa <= fb and ca <= cb, f"onboard crlb5 failures {fa} against {fb}, catastrophic {ca} against {cb}"


def _no_more_catastrophic(sa: dict, sb: dict) -> bool:
    return _counts(sa)[2] <= _counts(sb)[2]


def onboard_first_decision(runs: dict, arm: str, onboard_ok, pipeline_ok) -> tuple[bool, list[str]]:
    """A candidate of the onboard stages judged against ``iplf+elements``, and its pipeline
    arm ``ARM+smoother-test`` against the default: adopted when, on every preset,
    ``onboard_ok(candidate's summary, reference's)`` holds (it returns (bool, text)), the
    pipeline converges on at least as many trials and ``pipeline_ok`` holds too.
    The presets run in turn; once the onboard clauses fail on one, the rule cannot be met and
    the other presets' arms are not run (the rows say so). Returns (adopted, rows); no rows
    while arms are missing and the rule has not failed."""
    adopt, rows, complete = True, [], True
    for name in PRESETS:
        R = runs[name]
        if arm not in R or ELEMENTS_ONBOARD not in R:
            rows.append(f"`{name}` not run (the rule had already failed on another preset)")
            complete = False
            continue
        sa, sb = R[arm]["results"]["summary"], R[ELEMENTS_ONBOARD]["results"]["summary"]
        ok, text = onboard_ok(sa, sb)
        adopt &= ok
        row = (f"onboard converged {pct(sa['criteria']['converged']['rate'])} against "
               f"{pct(sb['criteria']['converged']['rate'])}, " + text)
        pipeline = arm + "+smoother-test"
        if pipeline in R and ELEMENTS_DEFAULT in R:
            ra, rb, t, _ = _versus(R, pipeline, ELEMENTS_DEFAULT)
            adopt &= ra >= rb and pipeline_ok(R[pipeline]["results"]["summary"],
                                              R[ELEMENTS_DEFAULT]["results"]["summary"])
            row = (f"converged {pct(ra)} against {pct(rb)} ({t['b_only']} trials gained, {t['a_only']} lost; exact "
                   f"McNemar p {t['p']:.2g}), " + row)
        else:
            complete = False
        rows.append(f"`{name}` " + row)
    if not complete and adopt:
        return False, []  # arms missing and the rule not yet failed: no verdict
    return adopt, rows


def bank_iplf_decision(runs: dict) -> tuple[bool, list[str]]:
    """The rule for ``ukf.update_iterations = 2`` (docs/method.md, "The bank's update,
    re-linearised"): on vesta-j2j3 the ANEES/12 closer to 1."""
    return candidate_decision(runs, "bank-iplf", "bank-iplf+smoother",
                              lambda name, va, vb: name != "vesta-j2j3" or _closer_to_one(va, vb))


def paired_table(w, runs, presets, comparisons, n: int, workers: int) -> None:
    """Rows of (preset, arm against its reference): the headline rate with its interval,
    the exact McNemar test (Holm over a preset's comparisons), the efficiency over the
    non-catastrophic trials and the catastrophic count, the paired bootstrap ratio of
    efficiencies over all trials, the onboard consistency, and CPU-seconds per trial."""
    w("| preset | arm | reference | converged: arm / reference | discordant (reference only / arm only) | p (Holm) | "
      "RMS z without catastrophic (arm / reference) | catastrophic (arm / reference) | efficiency ratio arm / "
      "reference, all trials [95 % CI] | ANEES/12 crlb5, crlb5 failures (arm; reference) | CPU-s / trial (arm / reference) |")
    w("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in presets:
        R = runs[name]
        rows = [(a, b) for a, b in comparisons if a in R and b in R]
        compared = [_versus(R, a, b) for a, b in rows]
        adj = holm([t["p"] for _, _, t, _ in compared]) if compared else []
        for (a, b), (_, _, t, ratios), pa in zip(rows, compared, adj):
            sa, sb = R[a]["results"]["summary"], R[b]["results"]["summary"]
            js = sa["J_names"]
            eff = lambda su: "/".join(fnum(su["efficiency"][j]["without_catastrophic"]) for j in js)  # noqa: E731
            cat = lambda su: str(su["efficiency"][js[0]]["catastrophic"])  # noqa: E731
            ratio = "; ".join(f"{j} {r:.3g} [{lo:.3g}, {hi:.3g}]" for j, (r, lo, hi) in zip(js, ratios))
            (va, fa), (vb, fb) = onboard_consistency(sa), onboard_consistency(sb)
            cpu = lambda arm: R[arm]["seconds"] * workers / max(len(R[arm]["rerun"] or R[arm]["results"]["trials"]), 1)  # noqa: E731
            w(f"| `{name}` | {a} | {b} | {rate(sa['criteria']['converged'])} / {rate(sb['criteria']['converged'])} | "
              f"{t['a_only']} / {t['b_only']} | {pa:.3g} | {eff(sa)} / {eff(sb)} | {cat(sa)} / {cat(sb)} | {ratio} | "
              f"{fnum(va)}, {fa}; {fnum(vb)}, {fb} | {cpu(a):.2f} / {cpu(b):.2f} |")
    w("")


CONSISTENCY_COLUMNS = (("onboard ANEES/12", lambda res: fnum(onboard_anees(res))),
                       ("divergent crlb5 trials", lambda res: ", ".join(map(str, divergent_trials(res))) or "-"))


def heldout_table(w, held: dict | None, arms, n: int, title: str, extra) -> None:
    """A held-out seed's table of counts per preset and arm, with the columns ``extra``
    ((header, function of an arm's results), ...); nothing while an arm is missing."""
    if not held or not all(all(a in held.get(name, {}) for a in arms) for name in PRESETS):
        return
    w(title)
    w("| preset | arm | onboard converged | onboard crlb5 failures | onboard catastrophic | pipeline converged | "
      "pipeline catastrophic | " + " | ".join(h for h, _ in extra) + " |")
    w("|---|---|---|---|---|---|---|" + "---|" * len(extra))
    for name in PRESETS:
        for arm in arms:
            res = held[name][arm]
            (c, f, x), (pc, _, px) = trial_counts(res, stage="handover"), trial_counts(res)
            w(f"| `{name}` | {arm} | {c} | {f} | {x} | {pc} | {px} | " + " | ".join(str(fn(res)) for _, fn in extra) + " |")
    w("")


def render(runs, calibration, args, figs, rotating=None, heldout=None, heldout3=None, other_seeds=None,
           split2=None, modes=None) -> str:
    L = []
    w = L.append
    n = args.trials
    w("# Reproduction of AAS 26-685, judged by the evaluation protocol (generated)\n")
    w(f"Generated by `python scripts/reproduce.py --trials {n} --seed {args.seed}` with liaison {__version__} on "
      f"{platform.machine()} ({os.cpu_count()} cores, {args.workers} worker processes), {time.strftime('%Y-%m-%d')}. "
      f"Every number below comes from that run; only the paper's own figures are typed in. **Seeds**: every arm of "
      f"every preset runs trials 0..{n - 1} of campaign seed {args.seed} (trial i draws from "
      f"`SeedSequence({args.seed}, spawn_key=(i,))`), so the arms are paired trial by trial. The defaults were "
      "tuned on seed 100 (docs/method.md, \"Consistency\"), except the batch start's arc condition and the pass "
      f"check: those were designed from single trials of seed {args.seed} and decided on seed {args.heldout_seed}, "
      "held out until their rule was fixed (\"The batch start and the pass check\", below), and the split passes "
      f"with their modes kept: designed from single trials of seeds 1-5 and decided on seeds {MODES_SEEDS[0]} and "
      f"{MODES_SEEDS[1]}. So this seed's figures for the default are not held out. Every figure is over "
      f"all {n} trials unless it says otherwise, and every rate has its 95 % Wilson interval.\n")
    w("## What the evidence says\n")
    w("Generated from the tables below; every statement is a comparison the intervals support.\n")
    for name in PRESETS:
        P = runs[name]["paper"]["results"]["summary"]
        D = runs[name][DEFAULT_ARM]["results"]["summary"]
        paper_pct = PAPER_RATE[name]
        p3 = P["criteria"]["paper_3sigma"]
        inside = p3["ci_low"] <= paper_pct <= p3["ci_high"]
        relation = ("inside" if inside else ("below" if paper_pct < p3["ci_low"] else "above"))
        O = runs[name][ONBOARD_ARM]["results"]["summary"]  # the NEES is the onboard filter's
        cons = O["statistics"]["crlb5"]["anees_second_half_per_dof"] if O["statistics"]["crlb5"] else None
        fails = len(O["criteria"]["crlb5"]["outliers"])
        met = target_met(cons, fails, n)
        effs = ", ".join(f"{j} {fnum(P['efficiency'][j]['all'])} -> {fnum(D['efficiency'][j]['all'])}" for j in D["J_names"])
        w(f"- **`{name}`**: the paper reports about {pct(paper_pct, 2)} converged; the paper's method in liaison passes "
          f"the paper's own 3-sigma criterion on {rate(p3)}, so the paper's figure lies {relation} our interval. "
          f"Under the headline (NEES test and J within 5 bound sigmas) the paper's method converges on "
          f"{rate(P['criteria']['converged'])} and the default pipeline on {rate(D['criteria']['converged'])}. "
          f"J error against the trial-matched bound (RMS z over all trials, paper's method -> default): {effs}. "
          f"Consistency target of the onboard filter (ANEES/12 over the crlb5 trials in [0.85, 1.15], at most 1 % "
          f"crlb5 failures): {fnum(cons)} with {fails} failures: **{'met' if met else 'not met'}**.")
    for line in study_evidence(runs, heldout or {}, args, heldout3 or {}, (other_seeds or {}).get(SPLIT_HELDOUT_SEED),
                               split2, modes):
        w(line)
    w("")
    w("## The protocol\n")
    w("Fixed in `liaison/protocol.py` before any tuning (docs/method.md, \"The evaluation protocol\"). Each trial is judged on:\n")
    w("- `rule`: the earlier rule (J within 1 % / 10 %, per-state RMS of e/sigma <= 3 over the last 20 % of steps);")
    w("- `paper_3sigma`: the paper's own, every state error inside its own 3 sigma at every step of the last 20 %;")
    w(f"- `nees`: the steady-window mean of NEES/12 at most {protocol.NEES_WINDOW_THRESHOLD} (calibrated below);")
    w(f"- `crlb5`: every coefficient within {protocol.CRLB_SIGMAS:g} trial-matched Cramer-Rao sigmas of the truth;")
    w("- the headline **`converged` = `nees` and `crlb5`**.\n")
    w("Efficiency per coefficient is sqrt(mean z^2), z = (J_final - J_true) / sigma_CRLB of the trial's own geometry "
      f"(same prior P0); an efficient estimator gives 1. A trial with any |z| > {protocol.CATASTROPHIC_Z:g} is catastrophic.\n")
    w("**Calibration of the `nees` threshold** (known-J UKF, P0 / 1e4, seed 20261214): the statistic of a consistent "
      "filter, its 99.9 % points, the false alarms of the threshold and its power against a covariance 1.5x too small.\n")
    w("| geometry | trials | mean | sd | 99.9 % (empirical) | 99.9 % (moment-matched chi-square) | false alarms | power vs 1.5x |")
    w("|---|---|---|---|---|---|---|---|")
    for c in calibration:
        w(f"| {c['geometry']} | {c['n']} | {c['mean']:.3f} | {c['sd']:.3f} | {c['q999_empirical']:.2f} | "
          f"{c['q999_fitted']:.2f} | {c['false_alarms']} ({pct(c['false_alarms'] / c['n'], 2)}) | {pct(c['power_1p5'], 2)} |")
    w("\nThe sd of about 0.40 is that of chi2(12)/12: the 20-40 steps of a window hold about one independent NEES "
      "sample, so a per-trial test cannot see a covariance 1.5x too small (power about 2 %); only the campaign's "
      "ANEES can, and the consistency target below is stated on it.\n")

    w("## Summary: the paper beside us\n")
    w(f"Convergence in the paper's sense (`paper_3sigma`) and under the headline, and efficiency over all {n} trials. "
      "The paper's own definition of an outlier is qualitative (\"steady-state errors slightly exceed the 3 sigma "
      "range\"); `paper_3sigma` is our closest reading of it.\n")
    w("| preset | arm | paper_3sigma | converged (headline) | efficiency J (all trials) | catastrophic | refinements | s / trial |")
    w("|---|---|---|---|---|---|---|---|")
    for name in PRESETS:
        w(f"| `{name}` | **the paper** | {PAPER[name]['convergence']} | not reported | not reported | not reported | "
          f"{PAPER[name]['refinements']} | |")
        for arm in ("paper", "previous", DEFAULT_ARM):
            a = runs[name][arm]
            su = a["results"]["summary"]
            eff = ", ".join(f"{j} {fnum(e['all'])}" for j, e in su["efficiency"].items())
            cat = ", ".join(f"{e['catastrophic']}" for e in su["efficiency"].values())
            w(f"| `{name}` | {arm} | {rate(su['criteria']['paper_3sigma'])} | {rate(su['criteria']['converged'])} | "
              f"{eff} | {cat} | {su['refinements_mean']:.1f} | {a['seconds'] / n * args.workers:.2f} |")
    w("\n's / trial' is the arm's wall time times the worker count over the trials (CPU-seconds per trial; "
      "the machine was shared, so compare arms within this run only).\n")

    w("## Every criterion, every arm\n")
    w("The arms:\n")
    for arm, label in ARM_LABELS.items():
        w(f"- `{arm}`: {label}")
    w("")
    w("`nis` (the innovation test for model mismatch, beside the headline) was added to the protocol after "
      "these arms were run; their cached results do not carry it ('–'). The mismatch study below has it.\n")
    for name in PRESETS:
        w(f"### `{name}`\n")
        w("| arm | " + " | ".join(protocol.CRITERIA) + " |")
        w("|---" * (len(protocol.CRITERIA) + 1) + "|")
        for arm, a in runs[name].items():
            cr = a["results"]["summary"]["criteria"]
            w(f"| {arm} | " + " | ".join(rate(cr[c]) if c in cr else "–" for c in protocol.CRITERIA) + " |")
        d = runs[name][DEFAULT_ARM]["results"]["summary"]
        w(f"\nDefault pipeline's outliers under the headline ({len(d['outliers'])}): " + (", ".join(
            f"trial {i}: {d['outlier_reasons'][str(i)]}" for i in d["outliers"][:12]) or "none")
          + (" ..." if len(d["outliers"]) > 12 else "") + "\n")

    w("## Efficiency against the trial-matched bound\n")
    w("RMS of z over all trials, over the converged trials, and over the non-catastrophic trials, with the count of "
      "catastrophic trials. For the default pipeline, the bank's own answer at the hand-over and the augmented "
      "filter's final answer are shown too (`stages`).\n")
    w("| preset | arm | coefficient | all | converged | without catastrophic | catastrophic |")
    w("|---|---|---|---|---|---|---|")
    for name in PRESETS:
        for arm in ("paper", "previous", DEFAULT_ARM):
            for j, e in runs[name][arm]["results"]["summary"]["efficiency"].items():
                w(f"| `{name}` | {arm} | {j} | {fnum(e['all'])} | {fnum(e['converged'])} | "
                  f"{fnum(e['without_catastrophic'])} | {e['catastrophic']} |")
    w("")
    w("| preset | stage | coefficient | RMS z (all trials) | trials with this stage | median step reached |")
    w("|---|---|---|---|---|---|")
    for name in PRESETS:
        trials = runs[name][DEFAULT_ARM]["results"]["trials"]
        for stage in ("bank", "handover", "smoother"):
            have = [t for t in trials if stage in t["stages"]]
            if not have:
                continue
            z = np.array([[np.nan if v is None else v for v in t["stages"][stage]["crlb_z"]] for t in have])
            steps = np.median([t["stages"][stage]["step"] for t in have])
            for c, j in enumerate(trials[0]["J_names"]):
                zc = z[:, c][np.isfinite(z[:, c])]
                w(f"| `{name}` | {stage} | {j} | {np.sqrt(np.mean(zc ** 2)):.3g} | {len(have)} | {steps:.0f} |")
    w("\nThe bank's row is its answer at the hand-over (or at the end when it never hands over): what the grid alone "
      "had extracted by then.\n")

    w("## Consistency\n")
    w("The target (issue \"Honest verdicts\", item 4): over the trials passing `crlb5` (a selection blind to the "
      "filter's covariance), the mean of each trial's mean NEES over the second half of the steps, / 12, in "
      "[0.85, 1.15], with at most 1 % of the trials failing `crlb5`. The NEES is the onboard filter's, so the "
      f"default is judged on its onboard answer (`{ONBOARD_ARM}`: the same trials without the smoother, whose J "
      "would select trials by another estimator than the one whose covariance is tested).\n")
    w("| preset | arm | ANEES/12, crlb5 trials | ANEES/12, all trials | ANIS/2, all trials | crlb5 failures | target met |")
    w("|---|---|---|---|---|---|---|")
    for name in PRESETS:
        for arm in ("paper", "previous", STUDY_ONBOARD, ONBOARD_ARM):
            st = runs[name][arm]["results"]["summary"]["statistics"]
            cr = runs[name][arm]["results"]["summary"]["criteria"]["crlb5"]
            val = st["crlb5"]["anees_second_half_per_dof"] if st["crlb5"] else None
            fails = len(cr["outliers"])
            met = target_met(val, fails, n)
            w(f"| `{name}` | {arm} | {fnum(val)} | {fnum(st['all']['anees_second_half_per_dof'])} | "
              f"{st['all']['anis'] / 2:.3g} | {fails} ({pct(fails / n, 2)}) | {'yes' if met else 'no'} |")
    w("")
    if modes:
        w(f"The same target on every seed, for keeping the modes (`{MODES_CANDIDATE}`) and the default before it "
          f"(`{WARM_REFERENCE}`) (trials 0..{n - 1}; from the pipeline arms, their onboard answer being the hand-over "
          f"stage's J with the same NEES; seed {args.seed} is this report's, the others held-out seeds; keeping the modes "
          f"ran on seeds {args.seed}, {MODES_SEEDS[1]} and {MODES_SEEDS[0]}, the default before it on every seed). "
          "\"Divergent\" counts the crlb5 trials whose second-half mean NEES/12 exceeds 10: each such trial moves the "
          "mean by a thirtieth of its value or more.\n")
        w("| seed | preset | arm | ANEES/12, crlb5 trials | crlb5 failures | divergent crlb5 trials | target met |")
        w("|---|---|---|---|---|---|---|")
        for seed, arms in ((args.seed, runs), *sorted(modes.items())):
            for name in PRESETS:
                for arm in MODES_ARMS:
                    res = arms.get(name, {}).get(arm)
                    if res is None:
                        continue
                    val, fails = onboard_anees(res), trial_counts(res, stage="handover")[1]
                    divergent = divergent_trials(res)
                    w(f"| {seed} | `{name}` | {'keeping the modes' if arm == MODES_CANDIDATE else 'before'} | {fnum(val)} "
                      f"| {fails} | {len(divergent)} ({', '.join(map(str, divergent)) or '-'}) "
                      f"| {'yes' if target_met(val, fails, n) else 'no'} |")
        w("")
    for name in PRESETS:
        w(f"![{name} ANEES]({figs}/{name}-anees.png)\n")

    w("## Decide the gate: the 2 x 2 paired study\n")
    w("Refinement rule x close-approach gate, within the onboard stages of the earlier default pipeline (no smoother), on the same trials. Exact McNemar tests "
      "on the paired headline verdicts (discordant counts: first arm only / second arm only), Holm-corrected over "
      "the three comparisons of a preset. A gate-off arm re-runs only the trials its gate-on twin gated; elsewhere "
      "the two are the same computation.\n")
    w("| preset | comparison | converged (first) | converged (second) | discordant | p | p (Holm) | efficiency J (first / second) | ANEES/12 all (first / second) |")
    w("|---|---|---|---|---|---|---|---|---|")
    pairs = (("robust+gate", "robust"), ("paper-rule+gate", "paper-rule"), ("robust", "paper-rule"))
    for name in PRESETS:
        R = runs[name]
        tests = [mcnemar(verdicts(R[a]), verdicts(R[b])) for a, b in pairs]
        adj = holm([t["p"] for t in tests])
        for (a, b), t, pa in zip(pairs, tests, adj):
            sa, sb = R[a]["results"]["summary"], R[b]["results"]["summary"]
            ea = "/".join(fnum(e["all"]) for e in sa["efficiency"].values())
            eb = "/".join(fnum(e["all"]) for e in sb["efficiency"].values())
            w(f"| `{name}` | {a} vs {b} | {rate(sa['criteria']['converged'])} | {rate(sb['criteria']['converged'])} | "
              f"{t['a_only']} / {t['b_only']} | {t['p']:.3g} | {pa:.3g} | {ea} / {eb} | "
              f"{fnum(sa['statistics']['all']['anees_second_half_per_dof'])} / "
              f"{fnum(sb['statistics']['all']['anees_second_half_per_dof'])} |")
        gated = [len(R[a]["rerun"] or []) for a in GATE_PAIRS]
        w(f"| `{name}` | trials the gate fired on (robust / paper's rule) | {gated[0]} / {gated[1]} of {n} | | | | | | |")
    w("")
    w("## The default against the earlier methods, paired\n")
    w("McNemar on the headline verdicts and the ratio of efficiencies (default / other, < 1 means the default is "
      "closer to the bound) with a paired bootstrap 95 % interval, over the trials where both have a bound.\n")
    w("| preset | other arm | converged: other / default | discordant (other only / default only) | p | efficiency ratio per J [95 % CI] |")
    w("|---|---|---|---|---|---|")
    for name in PRESETS:
        R = runs[name]
        for other in ("paper", "previous"):
            t = mcnemar(verdicts(R[other]), verdicts(R[DEFAULT_ARM]))
            ratios = efficiency_ratio_ci(z_matrix(R[other]), z_matrix(R[DEFAULT_ARM]))
            js = R[DEFAULT_ARM]["results"]["summary"]["J_names"]
            rtxt = "; ".join(f"{j} {r:.3g} [{lo:.3g}, {hi:.3g}]" for j, (r, lo, hi) in zip(js, ratios))
            w(f"| `{name}` | {other} | {pct(R[other]['results']['summary']['criteria']['converged']['rate'])} / "
              f"{pct(R[DEFAULT_ARM]['results']['summary']['criteria']['converged']['rate'])} | "
              f"{t['a_only']} / {t['b_only']} | {t['p']:.3g} | {rtxt} |")
    w("")
    w("## The batch smoother: the ground answer\n")
    w("The `smoother` arm is the default pipeline followed by the batch least-squares fit of (x0, J) over the whole "
      "pass (`liaison/smoother.py`), on the same trials: its filter stages are the same computation as the default "
      "arm's, so the rows below compare the onboard answer (bank, then the augmented filter) with the ground one, "
      "trial by trial. The smoother's own sigma_J is its inverse information at the estimate; its ratio to the "
      "trial-matched bound (evaluated at the truth) shows how far the bound moves over the error.\n")
    w("| preset | coefficient | RMS z: bank at hand-over | augmented filter (onboard) | smoother (ground) | catastrophic (onboard / ground) | median sigma_smoother / sigma_CRLB | converged (ground answer) |")
    w("|---|---|---|---|---|---|---|---|")
    for name in PRESETS:
        sm = runs[name][DEFAULT_ARM]["results"]
        trials = sm["trials"]
        for c, j in enumerate(sm["summary"]["J_names"]):
            def stage_z(stage):
                z = np.array([np.nan if t["stages"].get(stage) is None or t["stages"][stage]["crlb_z"][c] is None
                              else t["stages"][stage]["crlb_z"][c] for t in trials])
                return z
            zb, zh, zs = stage_z("bank"), stage_z("handover"), stage_z("smoother")
            rms = lambda z: np.sqrt(np.nanmean(z ** 2))  # noqa: E731
            ratio = np.nanmedian([t["sigma_J_final"][c] / t["crlb_sigma_J"][c] for t in trials
                                  if t["crlb_sigma_J"][c]])
            cat = f"{int(np.sum(~(np.abs(zh) <= 10)))} / {int(np.sum(~(np.abs(zs) <= 10)))}"
            w(f"| `{name}` | {j} | {rms(zb):.3g} | {rms(zh):.3g} | {rms(zs):.3g} | {cat} | {ratio:.4g} | "
              f"{rate(sm['summary']['criteria']['converged'])} |")
    w("")
    w("## The stop rule: does Psi settle?\n")
    w(f"The previous default (the bank to the end) with and without a stop rule on its refinements, on the first "
      f"{min(n, STOP_TRIALS)} trials of the same seed. 'Psi settled' is the share of trials whose Psi stays at or "
      "above the threshold over the whole last 20 % of the steps. The default pipeline hands over instead, after which "
      "there is no Psi.\n")
    w("| preset | arm | refinements (mean) | Psi settled | converged | efficiency J (all trials) | discordant vs no stop rule | p |")
    w("|---|---|---|---|---|---|---|---|")
    for name in PRESETS:
        R = runs[name]
        m = min(n, STOP_TRIALS)
        base_v = verdicts(R["previous-100"])[:m]
        for arm in STOP_ARMS:
            res = R[arm]["results"]
            trials = res["trials"][:m]
            settled = [t.get("psi_settled") for t in trials]
            settled_txt = "n/a" if any(v is None for v in settled) else pct(np.mean([v == 1.0 for v in settled]))
            refs = np.mean([t["n_refinements"] for t in trials])
            v = np.array([t["criteria"]["converged"]["pass"] for t in trials], bool)
            z = np.array([[np.nan if x is None else x for x in t["crlb_z"]] for t in trials])
            eff = "/".join(f"{np.sqrt(np.nanmean(z[:, c] ** 2)):.3g}" for c in range(z.shape[1]))
            if arm == "previous-100":
                disc, p = "", ""
            else:
                t_ = mcnemar(base_v, v)
                disc, p = f"{t_['a_only']} / {t_['b_only']}", f"{t_['p']:.3g}"
            w(f"| `{name}` | {arm} | {refs:.2f} | {settled_txt} | {pct(v.mean())} | {eff} | {disc} | {p} |")
    w("")
    w("## UKF against EKF\n")
    w("The onboard stages of the default pipeline (bank, then the augmented filter; no smoother) with only the "
      "filter changed, on the same trials: the extended Kalman filter (`estimator.filter = \"ekf\"`: analytic "
      "state-transition matrix from the variational equations, analytic measurement Jacobian; iterated EKF in the "
      "augmented stage), the unscented filter with the paper's spread (alpha = 0.01: sigma points 0.035 sigma from "
      "the centre, which sample almost no curvature) and the default unscented filter (alpha = 1). McNemar on the "
      "headline verdicts, Holm over the two comparisons of a preset; efficiency ratio < 1: closer to the bound than "
      "the reference.\n")
    paired_table(w, runs, PRESETS, (("ekf", STUDY_ONBOARD), ("ukf-alpha0.01", STUDY_ONBOARD)), n, args.workers)
    w("## Close passes: tempered updates\n")
    w("A candidate for the close-pass failures of the augmented filter (docs/method.md, \"Consistency\"): each "
      "measurement applied as 4 tempered, re-linearised updates (`estimator.handover.update_parts = 4`, the recursive "
      "update filter). Decision rule, fixed before this seed was run: it becomes the default only if, on every "
      "preset, its headline rate is not lower and the 95 % interval of its efficiency ratio lies below 1 for every "
      "coefficient.\n")
    paired_table(w, runs, PRESETS, (("parts4", STUDY_ONBOARD),), n, args.workers)
    w("## The bank's update, re-linearised\n")
    w("Each hypothesis' unscented update re-linearised twice over its own posterior (`ukf.update_iterations = 2`, "
      "docs/method.md), onboard and with the smoother, against the default on the same trials. Decision rule, fixed "
      "before this seed was run: it becomes the default only if, on every preset, the default pipeline's convergence "
      "is not lower at McNemar p < 0.05, the onboard answer has no more crlb5 failures, and on vesta-j2j3 the onboard "
      "ANEES/12 over the crlb5 trials is closer to 1.\n")
    paired_table(w, runs, PRESETS, (("bank-iplf", STUDY_ONBOARD), ("bank-iplf+smoother", STUDY_DEFAULT)), n, args.workers)
    w("## The augmented filter in equinoctial elements\n")
    w("The augmented filter run on each spacecraft's equinoctial elements (`estimator.handover.coordinates = "
      "\"elements\"`, docs/method.md, \"Element coordinates\"), together with the bank's re-linearised update, "
      "onboard and with the smoother, against the earlier default on the same trials. Decision rule, fixed before "
      "this seed was run: the pair becomes the default only if, on every preset, the default pipeline's convergence "
      "is not lower at McNemar p < 0.05, the onboard answer has no more crlb5 failures, and the onboard ANEES/12 "
      "over the crlb5 trials lies in [0.85, 1.15] or is closer to 1.\n")
    paired_table(w, runs, PRESETS, (("iplf+elements", STUDY_ONBOARD), ("iplf+elements+smoother", STUDY_DEFAULT),
                                  (ELEMENTS_DEFAULT, "iplf+elements+smoother")), n,
                 args.workers)
    w("## The batch start and the pass check\n")
    w("The augmented filter started from a batch least-squares fit of (x0, J) to the measurements up to the "
      "hand-over (`estimator.handover.restart = \"batch\"`), with and without the wait for a full orbit of "
      "measurements (`batch_min_periods`), and with the pass check (`estimator.handover.pass_check`), against the "
      "default before them on the same trials (docs/method.md, \"Batch start\" and \"Pass check\"). The rows "
      "with `batch1p+check` are the default now. Each candidate's rule is in \"What the evidence says\".\n")
    paired_table(w, runs, PRESETS, (("batch", ELEMENTS_ONBOARD), ("batch+smoother-test", ELEMENTS_DEFAULT),
                                  ("batch+check", ELEMENTS_ONBOARD), ("batch1p", ELEMENTS_ONBOARD),
                                  (ONBOARD_ARM, ELEMENTS_ONBOARD), (DEFAULT_ARM, ELEMENTS_DEFAULT)), n, args.workers)
    heldout_table(w, heldout, HELDOUT_ARMS, n, f"**Held-out seed {args.heldout_seed}** (trials 0..{n - 1}; onboard = "
                  "the hand-over stage's J with the same NEES test; counts of trials):\n",
                  (("batch start used", batch_start_used),))
    heldout_table(w, heldout3, WARM_ARMS, n, f"**Held-out seed {WARM_HELDOUT_SEED}** (trials 0..{n - 1}; the pass "
                  "check's warm start and the bank check against the default before them; onboard = the hand-over "
                  "stage's J with the same NEES test; counts of trials; ANEES/12 over the onboard crlb5 trials, second "
                  "half of the steps):\n",
                  (("onboard ANEES/12", lambda res: fnum(onboard_anees(res))),
                   ("resets", lambda res: sum(t["stages"].get("handover", {}).get("resets") or 0
                                              for t in res["results"]["trials"])),
                   ("bank checks that handed over", lambda res: sum(bool(t["stages"]["bank"].get("diverged"))
                                                                    for t in res["results"]["trials"]))))
    heldout_table(w, (other_seeds or {}).get(SPLIT_HELDOUT_SEED), SPLIT_ARMS, n,
                  f"**Held-out seed {SPLIT_HELDOUT_SEED}** (trials 0..{n - 1}; the split passes, alone and with the "
                  "bank's hand-over before a pass, against the default (docs/method.md, \"Split passes\"); onboard = the "
                  "hand-over stage's J with the same NEES test; counts of trials; ANEES/12 over the onboard crlb5 trials, "
                  "second half of the steps):\n",
                  CONSISTENCY_COLUMNS)
    heldout_table(w, split2, SPLIT_ARMS, n, f"**Seed {SPLIT_CONFIRM_SEED}, the same arms** (where the first version of "
                  "the split passes failed; the same columns):\n",
                  CONSISTENCY_COLUMNS)
    for seed in MODES_SEEDS:
        heldout_table(w, (modes or {}).get(seed), MODES_ARMS, n,
                      f"**Seed {seed}: keeping the modes** against the default before it (docs/method.md, \"Keeping the "
                      "modes\"; the same columns):\n", CONSISTENCY_COLUMNS)
    grid_presets = [name for name in PRESETS if "grid10" in runs[name]]
    if grid_presets:
        w("## A coarser grid: 10 x 10\n")
        w("The earlier default pipeline and the default pipeline (both with the smoother) on a 10 x 10 (J2, J3) grid "
          "over the same bounds, each against itself on the 20 x 20 grid, on the same trials (target: 95 % converged "
          "or more).\n")
        paired_table(w, runs, grid_presets, (("grid10", STUDY_DEFAULT), ("grid10-default", DEFAULT_ARM)), n, args.workers)
    w("## Navigation accuracy, over all trials and over the converged ones\n")
    w("| preset | arm | set | trials | final position RMSE S/C 1, 2 (km) | final velocity RMSE S/C 1, 2 (km/s) |")
    w("|---|---|---|---|---|---|")
    for name in PRESETS:
        for arm in ("paper", DEFAULT_ARM):
            for key in ("all", "converged"):
                st = runs[name][arm]["results"]["summary"]["statistics"][key]
                if st is None:
                    continue
                w(f"| `{name}` | {arm} | {key} | {st['n']} | {st['pos_rmse_final_km'][0]:.3g}, {st['pos_rmse_final_km'][1]:.3g} | "
                  f"{st['vel_rmse_final_km_s'][0]:.3g}, {st['vel_rmse_final_km_s'][1]:.3g} |")
    w("")
    if rotating:
        L.extend(rotating_study.section(rotating, n, args.seed))
    w("## Figures of the default pipeline\n")
    w("Time series over the converged trials, as the paper plots them (the same series over all trials are in each "
      "results file's `metrics.sets.all`).\n")
    for name in PRESETS:
        w(f"### `{name}`\n")
        for kind in ("rmse", "consistency", "jconsistency", "psi", "nees"):
            w(f"![{name} {kind}]({figs}/{name}-{kind}.png)\n")
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
