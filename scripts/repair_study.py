"""The repair study (issue 25, item 2): what ``estimator.repair`` "wider-fit" does to the trials
the self-check flags, where the onboard filter fails on data the model explains, and where the
model is wrong.

    python scripts/repair_study.py --seed 42 [--trials 60] [--j2j3-trials 16]
        # writes docs/data/repair_study.json and re-renders docs/fault-study.md (its repair section)
    python scripts/repair_study.py --render     # the markdown from the JSON alone
    python scripts/repair_study.py --seed 42 --forced 20   # the diagnostic: the search forced on ok trials too

Every cell runs its preset's default pipeline with ``estimator.repair`` "wider-fit". A trial the
self-check calls ok is not touched by the repair (the hook returns before it), so its answer is
the default's; a flagged trial gets the wider search (liaison/estimator/repair.py). Cells:

- stress, data the model explains (a correct fit exists): ``P0 x20`` and ``P0 x40``, the initial
  covariance's sigmas 20 and 40 times the preset's, for the truth's draw and the filter's prior
  alike (vesta-j2, ceres-j2), and vesta-j2j3 (its harder hand-over) with ``P0 x10``;
- faults, the model wrong (the repair must not adopt a fit): ``noise 3R`` (the data's
  covariance 3 times the filter's R, vesta-j2), ``vesta-mismatch`` (unmodelled C22, S22), and
  ``initial error x5`` (``truth.initial_error_scale`` 5: the truth 5 P0 sigmas from the filter's
  estimate, so the prior itself is wrong).

Reported per cell, over every trial: flagged (95 % Wilson), catastrophic (a coefficient beyond
10 bound sigmas) and how many flagged; among flagged trials the repair's outcomes, how many it
adopted (Wilson over the flagged), the adopted ones beyond 10 bound sigmas; the RMS of
(J_final - J_true) / sigma_J_final over the trials the estimator stands by (ok + repaired) with
its bootstrap interval, and the same over ok alone; and each flagged trial's record.
The adoption rule is in docs/decisions.md (2026-12-22), fixed before the held-out run.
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

CATASTROPHIC_Z = 10.0
DATA = ROOT / "docs" / "data" / "repair_study.json"


def _scaled_p0(d: dict, scale: float) -> dict:
    d["initial_covariance"] = {k: v * scale ** 2 for k, v in d["initial_covariance"].items()}
    return d


def cells(trials: int, j2j3_trials: int) -> dict[str, tuple[str, str, int, dict]]:
    """{label: (preset, kind, trials, changes)}: kind "stress" (the model right) or "fault";
    the vesta-j2 and ceres-j2 stress cells run ``trials``, the vesta-j2 fault cells a third of
    it, vesta-j2j3 ``j2j3_trials`` and vesta-mismatch half of that (every repair there is
    slow: no start passes)."""
    return {
        "vesta-j2 P0 x20": ("vesta-j2", "stress", trials, {"p0": 20.0}),
        "vesta-j2 P0 x40": ("vesta-j2", "stress", trials, {"p0": 40.0}),
        "ceres-j2 P0 x20": ("ceres-j2", "stress", trials, {"p0": 20.0}),
        "ceres-j2 P0 x40": ("ceres-j2", "stress", trials, {"p0": 40.0}),
        "vesta-j2j3 P0 x10": ("vesta-j2j3", "stress", j2j3_trials, {"p0": 10.0}),
        "vesta-j2 noise 3R": ("vesta-j2", "fault", max(1, trials // 3), {"noise": 3.0}),
        "vesta-j2 initial error x5": ("vesta-j2", "fault", max(1, trials // 3), {"initial_error_scale": 5.0}),
        "vesta-mismatch": ("vesta-mismatch", "fault", max(1, j2j3_trials // 2), {}),
    }


def scenario(preset: str, changes: dict) -> Scenario:
    d = get_preset(preset).model_dump(mode="json")
    d["estimator"]["repair"] = "wider-fit"
    if "p0" in changes:
        _scaled_p0(d, changes["p0"])
    if "noise" in changes:
        mn = d["measurement_noise"]
        d["truth"]["measurement_noise"] = {k: changes["noise"] * v for k, v in mn.items()}
    if "initial_error_scale" in changes:
        d["truth"]["initial_error_scale"] = changes["initial_error_scale"]
    return Scenario.model_validate(d)


def _rms_interval(z: np.ndarray, rng: np.random.Generator, n: int = 2000):
    z = z[np.all(np.isfinite(z), axis=1)] if z.ndim == 2 else z[np.isfinite(z)]
    if z.shape[0] == 0:
        return None, None, None
    rms = float(np.sqrt(np.mean(z ** 2)))
    idx = rng.integers(0, z.shape[0], size=(n, z.shape[0]))
    boot = np.sqrt(np.mean(z[idx] ** 2, axis=tuple(range(1, z.ndim + 1))))
    return rms, float(np.quantile(boot, 0.025)), float(np.quantile(boot, 0.975))


def _max_abs(v) -> float | None:
    v = np.abs(np.asarray(v, float))
    return float(np.max(v)) if np.all(np.isfinite(v)) else None


def cell_figures(trials: list, rng: np.random.Generator) -> dict:
    """Every figure of one cell (module docstring)."""
    n = len(trials)
    bound = np.array([t.crlb_sigma_J for t in trials], float)
    z = np.array([t.crlb_z for t in trials], float)  # after the repair, in bound sigmas
    reported = np.array([(t.J_final - t.J_true) / t.sigma_J_final for t in trials], float)
    flagged = np.array([t.checked.flagged for t in trials])
    adopted = np.array([bool(t.repair and t.repair.get("adopted")) for t in trials])
    z_before = np.array([(np.asarray(t.repair["J_before"]) - t.J_true) / b if t.repair and t.repair.get("tried")
                         else zi for t, b, zi in zip(trials, bound, z)], float)
    cat_before = ~np.all(np.abs(np.nan_to_num(z_before, nan=np.inf)) <= CATASTROPHIC_Z, axis=1)
    cat_after = ~np.all(np.abs(np.nan_to_num(z, nan=np.inf)) <= CATASTROPHIC_Z, axis=1)
    trusted = ~flagged | adopted
    nf = int(flagged.sum())
    flo, fhi = protocol.wilson_interval(nf, n)
    alo, ahi = protocol.wilson_interval(int(adopted.sum()), nf) if nf else (None, None)
    rms_t, rms_ok, rms_rep = (_rms_interval(reported[m], rng) for m in (trusted, ~flagged, adopted))
    records = []
    for t, zb, za in zip(trials, z_before, z):
        if not t.checked.flagged:
            continue
        r = t.repair or {}
        records.append({"index": t.index, "first_verdict": t.checked.verdict.value, "outcome": r.get("outcome"),
                        "repaired_by": r.get("repaired_by"), "adopted": bool(r.get("adopted")),
                        "chi2": r.get("chi2"), "chi2_limit": r.get("chi2_limit"), "passing": r.get("passing"),
                        "starts": len(r.get("starts", [])), "max_z_before": _max_abs(zb), "max_z_after": _max_abs(za)})
    return {"trials": n, "flagged": nf, "flagged_interval": [flo, fhi],
            "verdicts": dict(Counter(t.checked.verdict.value for t in trials)),
            "catastrophic": int(cat_before.sum()), "catastrophic_flagged": int((cat_before & flagged).sum()),
            "outcomes": dict(Counter((t.repair or {}).get("outcome") for t in trials if t.checked.flagged)),
            "adopted": int(adopted.sum()), "adopted_interval": [alo, ahi],
            "ok_largest_reported": sorted(([int(t.index), float(np.nanmax(np.abs(r)))] for t, r, f in
                                           zip(trials, reported, flagged) if not f), key=lambda p: -p[1])[:3],
            "adopted_catastrophic_before": int((adopted & cat_before).sum()),
            "adopted_beyond_10": int((adopted & cat_after).sum()),
            "trusted": int(trusted.sum()), "trusted_beyond_10": int((trusted & cat_after).sum()),
            "rms_reported_trusted": rms_t[0], "rms_reported_trusted_interval": list(rms_t[1:]),
            "rms_reported_ok": rms_ok[0], "rms_reported_ok_interval": list(rms_ok[1:]),
            "rms_reported_adopted": rms_rep[0], "rms_reported_adopted_interval": list(rms_rep[1:]),
            "flagged_trials": records}


def run(seed: int, trials: int, j2j3_trials: int, only=None, data_path=None) -> dict:
    rng = np.random.default_rng(seed)
    out = {"seed": seed, "cells": {}}
    for label, (preset, kind, n, changes) in cells(trials, j2j3_trials).items():
        if only and label not in only:
            continue
        t0 = time.perf_counter()
        res = run_trials(scenario(preset, changes), range(n), seed=seed, workers=1)
        c = out["cells"][label] = {"preset": preset, "kind": kind, "changes": changes, **cell_figures(res, rng),
                                   "seconds": time.perf_counter() - t0}
        print(f"{label:26s} flagged {c['flagged']:3d}/{n}  catastrophic {c['catastrophic']} "
              f"(flagged {c['catastrophic_flagged']})  adopted {c['adopted']} (beyond 10: {c['adopted_beyond_10']})  "
              f"outcomes {c['outcomes']}  RMS trusted {_f(c['rms_reported_trusted'])}  ({c['seconds']:.0f} s)",
              file=sys.stderr, flush=True)
        if data_path is not None:  # after every cell, so a stopped run keeps what it finished
            Path(data_path).write_text(json.dumps(out, indent=1, default=float) + "\n")
    return out


def forced(seed: int, trials: int, cells_=("vesta-j2 P0 x20", "ceres-j2 P0 x20")) -> dict:
    """A diagnostic, not a setting: the wider search forced on every trial of a stress cell
    (trials 0..trials-1), ok ones too, by running the pipeline with a self-check that flags
    everything (the real check's verdict is kept beside it). Does the search find, on the ok
    trials, a lower minimum than the smoother's accepted fit, or two passing minima that
    disagree ("ambiguous")? Per trial: the real verdict, the smoother's chi-square, the
    search's outcome and best chi-square, and |z| in bound sigmas of the default's answer
    and of the search's best fit."""
    from liaison import selfcheck
    from liaison.estimator import pipeline

    real = selfcheck.self_check

    def flag_all(result, window_fraction=selfcheck.WINDOW_FRACTION, thresholds=selfcheck.DEFAULT):
        c = real(result, window_fraction, thresholds)
        return selfcheck.SelfCheck(selfcheck.Verdict.diverged, ("forced",), c.sigma_J_checked, c.statistics)

    out = {}
    pipeline.selfcheck.self_check = flag_all
    try:
        table = cells(trials, trials)
        for label in cells_:
            preset, _, _, changes = table[label]
            rows = []
            for tr in run_trials(scenario(preset, changes), range(trials), seed=seed, workers=1):
                r, sm = tr.repair, tr.stages.get("smoother", {})
                verdict = real(tr, 0.2).verdict.value  # the real check, on the stages (J_final only widens its sigma)
                before = (np.asarray(r["J_before"]) - tr.J_true) / tr.crlb_sigma_J
                best = None if r["J"] is None else (np.asarray(r["J"], float) - tr.J_true) / tr.crlb_sigma_J
                rows.append({"index": tr.index, "verdict": verdict, "smoother_chi2": sm.get("chi2"),
                             "smoother_accepted": sm.get("accepted"), "outcome": r["outcome"], "best_chi2": r["chi2"],
                             "limit": r["chi2_limit"], "passing": r["passing"], "starts": len(r["starts"]),
                             "max_z_default": _max_abs(before), "max_z_best": None if best is None else _max_abs(best)})
            out[label] = rows
            print(f"forced {label}: {Counter((x['verdict'] == 'ok', x['outcome']) for x in rows)}", file=sys.stderr)
    finally:
        pipeline.selfcheck.self_check = real
    return {"seed": seed, "trials": trials, "cells": out}


def _f(v, digits=3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}"


def _pct(lo, hi) -> str:
    return "-" if lo is None else f"[{100 * lo:.0f}, {100 * hi:.0f}] %"


def _share(k: int, n: int) -> str:
    return f"{k} of {n}" + (f" ({100 * k / n:.0f} %)" if n else "")


def section(data: dict) -> str:
    """The repair's section of docs/fault-study.md, from the study's JSON alone."""
    lines = ["## The repair (`estimator.repair: \"wider-fit\"`)", "",
             f"Written by `python scripts/repair_study.py --seed {data['seed']} --trials 60 --j2j3-trials 16` (a seed not "
             "used before it; `--render` re-writes the page from the data) from "
             "`docs/data/repair_study.json`, every trial reported. Each cell runs the preset's default with the "
             "repair on; a trial the self-check calls ok is not touched. *stress*: the initial covariance's sigmas "
             "k times the preset's, for the truth's draw and the filter's prior alike (the model is right, a "
             "correct fit exists); *fault*: the model is wrong (the repair must not adopt). *catastrophic*: a "
             "coefficient beyond 10 bound sigmas before the repair; *adopted*: the repaired fit passed the "
             "smoother's chi-square test and the re-check and became the answer; *trusted*: ok + adopted; RMS of "
             "(J_final - J_true) / sigma_J_final with its 95 % bootstrap interval.", "",
             "| cell | kind | trials | flagged [95 %] | catastrophic (flagged) | outcomes of the flagged | adopted "
             "[95 % of flagged] | adopted beyond 10 | trusted beyond 10 | RMS reported, trusted [95 %] | "
             "RMS reported, ok |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, c in data["cells"].items():
        outcomes = ", ".join(f"{k} {v}" for k, v in sorted(c["outcomes"].items(), key=lambda kv: str(kv[0])))
        lo, hi = c["rms_reported_trusted_interval"]
        lines.append(f"| {label} | {c['kind']} | {c['trials']} | {_share(c['flagged'], c['trials'])} "
                     f"{_pct(*c['flagged_interval'])} | {c['catastrophic']} ({c['catastrophic_flagged']}) | "
                     f"{outcomes or '-'} | {_share(c['adopted'], c['flagged'])} {_pct(*c['adopted_interval'])} | {c['adopted_beyond_10']} | {c['trusted_beyond_10']} | "
                     f"{_f(c['rms_reported_trusted'])} [{_f(lo)}, {_f(hi)}] | {_f(c['rms_reported_ok'])} |")
    lines += ["", "Every flagged trial (max |z| in bound sigmas before and after; *starts*: fits the repair tried):",
              "", "| cell | trial | first verdict | outcome | repaired by | chi-square / limit | passing starts | "
              "max abs z before | after |", "|---|---|---|---|---|---|---|---|---|"]
    for label, c in data["cells"].items():
        for r in c["flagged_trials"]:
            lines.append(f"| {label} | {r['index']} | {r['first_verdict']} | {r['outcome']} | {r['repaired_by'] or '-'} "
                         f"| {_f(r['chi2'], 5)} / {_f(r['chi2_limit'], 5)} | {r['passing']} of {r['starts']} | "
                         f"{_f(r['max_z_before'])} | {_f(r['max_z_after'])} |")
    if "forced" in data:
        fd = data["forced"]
        lines += ["", f"A diagnostic after the decision (`--forced {fd['trials']}`, seed {fd['seed']}, trials 0-"
                  f"{fd['trials'] - 1}): the same search forced on every trial of two stress cells, the ok ones too. "
                  "*lower by*: the smoother's accepted chi-square less the search's best; max |z| in bound sigmas of "
                  "the default's answer and of the search's best fit.", "",
                  "| cell | trial | self-check | smoother chi-square (accepted) | search | lower by | passing starts | "
                  "max abs z, default | search's best |", "|---|---|---|---|---|---|---|---|---|"]
        for label, rows in fd["cells"].items():
            for x in rows:
                gain = (x["smoother_chi2"] - x["best_chi2"]) if None not in (x["smoother_chi2"], x["best_chi2"]) else None
                lines.append(f"| {label} | {x['index']} | {x['verdict']} | {_f(x['smoother_chi2'], 5)} "
                             f"({'yes' if x['smoother_accepted'] else 'no'}) | {x['outcome']} | {_f(gain)} | "
                             f"{x['passing']} of {x['starts']} | {_f(x['max_z_default'])} | {_f(x['max_z_best'])} |")
    lines += ["", "Against the rule fixed before this run (docs/decisions.md, row 24; (a) holds by construction and is "
              "tested, not measured here):", ""]
    lines += [f"- ({k}) {text}: **{'met' if ok else 'not met'}**" for k, (ok, text) in rule(data).items()]
    return "\n".join(lines) + "\n"


def rule(data: dict) -> dict[str, tuple[bool, str]]:
    """Parts (b)-(e) of the adoption rule (docs/decisions.md, row 24), from the study's JSON:
    {part: (met, the figures in words)}. Pooled RMS over the adopted trials: from each cell's
    RMS and count (sum of squares over the pooled count)."""
    cells = data["cells"].values()
    stress = [c for c in cells if c["kind"] == "stress"]
    fault = [c for c in cells if c["kind"] == "fault"]
    n_adopted = sum(c["adopted"] for c in stress)
    ss = sum(c["adopted"] * c["rms_reported_adopted"] ** 2 for c in stress if c["adopted"])
    pooled = math.sqrt(ss / n_adopted) if n_adopted else float("nan")
    beyond = sum(c["adopted_beyond_10"] for c in stress)
    b = (beyond == 0 and 0.85 <= pooled <= 1.15,
         f"stress cells pooled: {n_adopted} adopted, {beyond} beyond 10 bound sigmas, RMS reported z {_f(pooled)} "
         "(target [0.85, 1.15], none beyond 10)")
    per_cell = [(c, c["rms_reported_trusted"]) for c in stress]
    c_ok = all(r is not None and 0.85 <= r <= 1.15 and c["trusted_beyond_10"] == 0 for c, r in per_cell)
    c_ = (c_ok, "RMS reported z over ok + adopted per stress cell: " + ", ".join(
        f"{label} {_f(c['rms_reported_trusted'])} ({c['trusted_beyond_10']} beyond 10)"
        for label, c in data["cells"].items() if c["kind"] == "stress") + " (target [0.85, 1.15] in every cell)")
    d = (n_adopted >= 10, f"{n_adopted} adopted over the stress cells (target at least 10)")
    fl, ad = sum(c["flagged"] for c in fault), sum(c["adopted"] for c in fault)
    fb = sum(c["adopted_beyond_10"] for c in fault)
    e = (ad <= 0.1 * fl and fb == 0, f"fault cells: {ad} of {fl} flagged trials adopted, {fb} of them beyond 10 bound "
         "sigmas (target at most 10 %, none beyond 10)")
    return {"b": b, "c": c_, "d": d, "e": e}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--j2j3-trials", type=int, default=16)
    ap.add_argument("--cells", default="", help="comma-separated cell labels (default: all)")
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--forced", type=int, default=0, help="the diagnostic: the search forced on trials 0..N-1 of "
                    "two stress cells, added to the JSON (see forced())")
    ap.add_argument("--render", action="store_true", help="re-render docs/fault-study.md from the JSONs alone")
    args = ap.parse_args(argv)
    if args.forced:
        data = json.loads(Path(args.data).read_text())
        data["forced"] = forced(args.seed, args.forced)
        Path(args.data).write_text(json.dumps(data, indent=1, default=float) + "\n")
    elif not args.render:
        only = [c for c in args.cells.split(",") if c] or None
        run(args.seed, args.trials, args.j2j3_trials, only, args.data)
    import fault_study
    return fault_study.main(["--render"])


if __name__ == "__main__":
    sys.exit(main())
