"""The fault study (issue 25, item 4): how often the truth-free self-check flags data that
differ from the filter's model, and what the fault does to J, against healthy data.

    python scripts/fault_study.py [--seed 31] [--trials 100] [--workers 2]
        # writes docs/data/fault_study.json and docs/fault-study.md

Each cell is one preset's default pipeline with one fault in its ``truth`` block (the
filter never reads it, docs/method.md "The truth apart from the filters' model"), run on
the same trials of one seed, so the cells of a preset are paired with its healthy cell:

- ``healthy``: the truth is the filter's model;
- ``noise 2R``, ``noise 3R``: the measurement noise's covariance 2 and 3 times the
  filter's R (range and range-rate; sigma sqrt(2) and sqrt(3) times);
- ``noise 9R``: 3 times the filter's sigma ("data 3x noisier than the model");
- ``bias 1 sigma``, ``bias 10 sigma``: a constant range bias of 1 and 10 range sigmas
  (sqrt(range_variance), 3.2 m and 32 m at the paper's R);
- ``GM 1e-4``, ``GM 1e-3``: the truth's GM 1e-4 and 1e-3 relative above the filter's;
- and the preset ``vesta-mismatch`` (the unmodelled C22, S22 of a turning, triaxial Vesta).

Criteria fixed before the run (the issue's targets): every catastrophic trial (any
coefficient beyond 10 bound sigmas) flagged; data 3x noisier than the model (``noise
9R``) flagged on at least 80 % of the trials; ``vesta-mismatch`` flagged on every trial
(the NIS test flags 100 % today). Reported per cell, over every trial: the flagged share
with its 95 % Wilson interval and the verdicts, the catastrophic count and how many of
them were flagged, the RMS of z = (J - J_true) / sigma_bound (the trial-matched bound,
about the truth's data) with its bootstrap interval, and the RMS of the reported-sigma
error (J - J_true) / sigma_J over all trials and over the trials called ok. Seed 31 was
never used in the project before this study.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from liaison import protocol  # noqa: E402
from liaison.catalog import get_preset  # noqa: E402
from liaison.montecarlo import run_trials  # noqa: E402
from liaison.scenario import Scenario  # noqa: E402

PRESETS = ("ceres-j2", "vesta-j2", "vesta-j2j3")
CATASTROPHIC_Z = 10.0


def faults(base: Scenario) -> dict[str, dict]:
    """The truth blocks of the study's cells for one preset (module docstring)."""
    mn = base.measurement_noise
    sigma_range = math.sqrt(mn.range_variance)

    def noise(k):
        return {"measurement_noise": {"range_variance": k * mn.range_variance,
                                      "range_rate_variance": k * mn.range_rate_variance}}

    return {"healthy": {}, "noise 2R": noise(2.0), "noise 3R": noise(3.0), "noise 9R": noise(9.0),
            "bias 1 sigma": {"range_bias": sigma_range}, "bias 10 sigma": {"range_bias": 10 * sigma_range},
            "GM 1e-4": {"gm_offset": 1e-4}, "GM 1e-3": {"gm_offset": 1e-3}}


def with_truth(base: Scenario, truth: dict) -> Scenario:
    d = base.model_dump(mode="json")
    d["truth"] = {**d["truth"], **truth}
    return Scenario.model_validate(d)


def _rms_interval(z: np.ndarray, rng: np.random.Generator, n: int = 2000) -> tuple[float, float, float]:
    """RMS of the finite entries of z and its 95 % bootstrap interval over the trials."""
    z = z[np.all(np.isfinite(z), axis=1)] if z.ndim == 2 else z[np.isfinite(z)]
    if z.shape[0] == 0:
        return (float("nan"),) * 3
    rms = float(np.sqrt(np.mean(z ** 2)))
    idx = rng.integers(0, z.shape[0], size=(n, z.shape[0]))
    boot = np.sqrt(np.mean(z[idx] ** 2, axis=tuple(range(1, z.ndim + 1))))
    return rms, float(np.quantile(boot, 0.025)), float(np.quantile(boot, 0.975))


def cell_figures(trials: list, rng: np.random.Generator) -> dict:
    """Every figure of one cell, over every trial (module docstring)."""
    n = len(trials)
    z = np.array([t.crlb_z for t in trials], float)  # (n, nJ) in bound sigmas
    reported = np.array([(t.J_final - t.J_true) / t.sigma_J_final for t in trials], float)
    verdicts = [t.checked.verdict.value for t in trials]
    flagged = np.array([t.checked.flagged for t in trials])
    catastrophic = ~np.all(np.abs(np.nan_to_num(z, nan=np.inf)) <= CATASTROPHIC_Z, axis=1)
    lo, hi = protocol.wilson_interval(int(flagged.sum()), n)
    rms_z = _rms_interval(z, rng)
    return {"trials": n, "flagged": int(flagged.sum()), "flagged_share": flagged.mean(),
            "flagged_interval": [lo, hi], "verdicts": dict(Counter(verdicts)),
            "catastrophic": int(catastrophic.sum()), "catastrophic_flagged": int((catastrophic & flagged).sum()),
            "rms_z": rms_z[0], "rms_z_interval": list(rms_z[1:]),
            "rms_z_per_coefficient": np.sqrt(np.nanmean(z ** 2, axis=0)).tolist(),
            "rms_reported_all": float(np.sqrt(np.nanmean(reported ** 2))),
            "rms_reported_ok": (float(np.sqrt(np.nanmean(reported[~flagged] ** 2))) if (~flagged).any() else None),
            "ok_beyond_10": int((catastrophic & ~flagged).sum())}


def run(seed: int, trials: int, workers: int, j2j3_trials: int) -> dict:
    rng = np.random.default_rng(seed)
    out = {"seed": seed, "cells": {}}
    for name in PRESETS:
        base = get_preset(name)
        n = j2j3_trials if name == "vesta-j2j3" else trials
        for label, truth in faults(base).items():
            t0 = time.perf_counter()
            res = run_trials(with_truth(base, truth), range(n), seed=seed, workers=workers)
            out["cells"][f"{name}/{label}"] = {"preset": name, "fault": label, "truth": truth,
                                               **cell_figures(res, rng), "seconds": time.perf_counter() - t0}
            c = out["cells"][f"{name}/{label}"]
            print(f"{name:11s} {label:14s} flagged {c['flagged']:3d}/{n}  catastrophic {c['catastrophic']}  "
                  f"RMS z {c['rms_z']:.3g}  ({c['seconds']:.0f} s)", file=sys.stderr, flush=True)
    base = get_preset("vesta-mismatch")
    res = run_trials(base, range(j2j3_trials), seed=seed, workers=workers)
    out["cells"]["vesta-mismatch/unmodelled C22, S22"] = {"preset": "vesta-mismatch", "fault": "unmodelled C22, S22",
                                                          "truth": {}, **cell_figures(res, rng)}
    return out


def _f(v, digits=3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}"


def markdown(data: dict) -> str:
    """docs/fault-study.md from the study's JSON (nothing else)."""
    lines = [f"# Fault study: the self-check against data that differ from the model (generated)", "",
             f"Written by `python scripts/fault_study.py` from its run on seed {data['seed']} (never used before "
             "it), every trial reported; the figures are in `docs/data/fault_study.json`. Each cell is the preset's "
             "default pipeline with one fault in the scenario's `truth` block, which the filter never reads; the "
             "cells of a preset run the same trials. *flagged*: the truth-free self-check's verdict is not ok "
             "(`liaison/selfcheck.py`, calibrated on seed 1's healthy trials); *catastrophic*: a coefficient beyond "
             "10 bound sigmas; RMS z over every trial, in trial-matched bound sigmas (the bound about the truth's "
             "data), with its 95 % bootstrap interval; *reported*: the RMS of (J - J_true) / sigma_J, the sigma "
             "the user is given, over all trials and over those called ok.", "",
             "| preset | fault | trials | flagged [95 %] | verdicts | catastrophic (flagged) | RMS z [95 %] | "
             "reported, all | reported, ok |", "|---|---|---|---|---|---|---|---|---|"]
    for c in data["cells"].values():
        lo, hi = c["flagged_interval"]
        verdicts = ", ".join(f"{k} {v}" for k, v in sorted(c["verdicts"].items()))
        zlo, zhi = c["rms_z_interval"]
        lines.append(f"| {c['preset']} | {c['fault']} | {c['trials']} | {100 * c['flagged_share']:.0f} % "
                     f"[{100 * lo:.0f}, {100 * hi:.0f}] | {verdicts} | {c['catastrophic']} "
                     f"({c['catastrophic_flagged']}) | {_f(c['rms_z'])} [{_f(zlo)}, {_f(zhi)}] | "
                     f"{_f(c['rms_reported_all'])} | {_f(c['rms_reported_ok'])} |")
    cells = data["cells"]
    catastrophic = sum(c["catastrophic"] for c in cells.values())
    caught = sum(c["catastrophic_flagged"] for c in cells.values())
    nine = [c for c in cells.values() if c["fault"] == "noise 9R"]
    mismatch = cells.get("vesta-mismatch/unmodelled C22, S22")
    lines += ["", "Against the targets fixed before the run (issue 25):", "",
              f"- catastrophic trials flagged: {caught} of {catastrophic}"
              + (" (target: all)." if catastrophic else " (no cell produced one, so the target is not tested here)."),
              "- data 3x noisier than the model (`noise 9R`), flagged: " + ", ".join(
                  f"{c['preset']} {100 * c['flagged_share']:.0f} %" for c in nine) + " (target: at least 80 %).",
              f"- vesta-mismatch flagged: {100 * mismatch['flagged_share']:.0f} % of {mismatch['trials']} "
              "(target: all, as the NIS test today)." if mismatch else "", ""]
    repair = ROOT / "docs" / "data" / "repair_study.json"  # the repair's section (scripts/repair_study.py)
    if repair.exists():
        import repair_study
        lines += [repair_study.section(json.loads(repair.read_text()))]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=31)
    ap.add_argument("--trials", type=int, default=100, help="trials per cell (ceres-j2, vesta-j2)")
    ap.add_argument("--j2j3-trials", type=int, default=50, help="trials per cell of vesta-j2j3 and vesta-mismatch")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--data", default=str(ROOT / "docs" / "data" / "fault_study.json"))
    ap.add_argument("--out", default=str(ROOT / "docs" / "fault-study.md"))
    ap.add_argument("--render", action="store_true", help="write the markdown from the JSON alone (no trial runs)")
    args = ap.parse_args(argv)
    data_path = Path(args.data)
    if args.render:
        try:
            data = json.loads(data_path.read_text())
        except (OSError, ValueError) as exc:
            print(f"error: {data_path}: {exc}", file=sys.stderr)
            return 2
    else:
        data = run(args.seed, args.trials, args.workers, args.j2j3_trials)
        data_path.write_text(json.dumps(data, indent=1, default=float) + "\n")
    Path(args.out).write_text(markdown(data))
    return 0


if __name__ == "__main__":
    sys.exit(main())
