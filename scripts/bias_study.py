"""The bias study (issue 29, item 3): the pseudo-true coefficients of the filters' zonal or
degree-2 model about a degree-N VESTA20H truth, against the periapsis altitude and the degree.

For each estimated set (J2; J2+J3; J2+C22+S22; J2+J3+C22+S22), truth degree N and periapsis
altitude h (both orbits of the vesta presets, e = 0.2857, a = (R + h) / (1 - e), R = 265 km),
:func:`liaison.misspecified.pseudo_true` fits the filters' model to the truth's noise-free
measurements and gives J*, the sandwich sigma and the fit's chi-square, for a few pairs of
initial anomalies. The body is VESTA20H's own (GM, 265 km, its J2, J3, C22, S22 unnormalised,
Dawn's spin rate); the truth is ``truth.field`` {"degree": N, "coefficients": "VESTA20H"}.
A coefficient the filter does not estimate is held at its true value when zonal (J3 in the
J2-only set: known a priori, ``Scenario.filter_fixed_coefficients``) and absent (0) when
tesseral (C22, S22 in the zonal sets).

Writes ``docs/data/bias_study.json`` (one record per cell and anomaly pair, and the summary
per set and degree: the altitude below which |J* - J| exceeds the sandwich sigma). Run:

    PYTHONPATH=. python scripts/bias_study.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from liaison import gravity
from liaison.catalog import get_preset
from liaison.crlb import draw_anomalies
from liaison.gravity_data import VESTA20H
from liaison.misspecified import pseudo_true
from liaison.scenario import Scenario

OUT = Path(__file__).resolve().parent.parent / "docs" / "data" / "bias_study.json"
MC_OUT = OUT.with_name("bias_mc.json")
MC_CELLS = (("J2+J3", 8, 2000.0), ("J2+J3", 8, 4000.0))  # (set, degree, altitude km) of the Monte Carlo check
MC_NU0 = (183.7, 341.2)  # deg, the anomalies fixed in the Monte Carlo cells (the study's first pair, rounded)
E = 0.2857  # the vesta presets' eccentricity
VESTA_OMEGA = 3.26711e-4  # rad/s, Dawn's Vesta rate (docs/method.md, "Values")
SETS = {"J2": (["J2"], []), "J2+J3": (["J2", "J3"], []), "J2+C22+S22": (["J2"], ["C22", "S22"]),
        "J2+J3+C22+S22": (["J2", "J3"], ["C22", "S22"])}
MAX_SUBSTEP_S = 600.0  # s: at most 1/32 of Vesta's 5.34 h rotation per RKN8 substep (model and truth alike)
PRIOR_SIGMA = 0.005  # C22, S22 prior sigma (vesta-c22's), mean 0


def vesta20h_body() -> dict:
    C, S = gravity.normalised_to_unnormalised(*VESTA20H.truncated(3))
    return {"name": "Vesta (VESTA20H)", "mu": VESTA20H.mu, "radius": VESTA20H.radius, "J2": float(-C[2, 0]),
            "J3": float(-C[3, 0]), "C22": float(C[2, 2]), "S22": float(S[2, 2]), "omega": VESTA_OMEGA, "W0": 0.0}


def scenario(set_name: str, degree: int, altitude: float, steps: int, periods: float) -> Scenario:
    grid, off = SETS[set_name]
    d = get_preset("vesta-c22" if off else "vesta-j2j3").model_dump(mode="json")
    d["body"] = vesta20h_body()
    d["truth"]["coefficients"] = ["J2", "J3", "C22", "S22"] if degree >= 3 else ["J2", "C22", "S22"]
    d["truth"]["field"] = {"degree": degree, "coefficients": "VESTA20H"}
    a = (VESTA20H.radius + altitude) / (1 - E)
    for o in d["orbits"]:
        o.update(a=a, e=E)
    d.update(steps=steps, duration_periods=periods)
    s = Scenario.model_validate(d)  # for its step: the substeps keep the turning field sampled finely
    d["propagator_substeps"] = max(2, min(100, math.ceil(s.dt / MAX_SUBSTEP_S)))
    J2 = d["body"]["J2"]
    grids = {"J2": {"min": 0.5 * J2, "max": 1.5 * J2, "count": 20, "spacing": "linear"}}
    if "J3" in grid:
        J3 = d["body"]["J3"]
        grids["J3"] = {"min": 3 * J3, "max": -J3, "count": 20, "spacing": "linear"}
    d["mmae"]["grids"] = grids
    d["estimator"]["estimate"] = grid + off if off else None
    d["estimator"]["priors"] = {c: {"mean": 0.0, "sigma": PRIOR_SIGMA} for c in off}
    return Scenario.model_validate(d)


def cell(set_name, degree, altitude, nu0, steps, periods) -> dict:
    s = scenario(set_name, degree, altitude, steps, periods)
    truth = s.true_coefficients()
    t0 = time.perf_counter()
    pt = pseudo_true(s, nu0)
    names = s.estimated
    J = np.array([truth[n] for n in names])
    bias = pt.J_star - J
    return {"set": set_name, "degree": degree, "altitude_km": altitude, "a_km": s.orbits[0].a,
            "periapsis_km": s.orbits[0].a * (1 - E), "nu0_deg": [float(v) for v in nu0], "names": names,
            "J_true": J.tolist(), "J_star": pt.J_star.tolist(), "sigma_star": pt.sigma_star.tolist(),
            "bias": bias.tolist(), "bias_over_sigma": (bias / pt.sigma_star).tolist(), "chi2": float(pt.cost),
            "converged": bool(pt.converged), "seconds": time.perf_counter() - t0}


def crossing(rows: list[dict]) -> dict:
    """Per coefficient and altitude, the median |bias| / sigma over the anomaly pairs (a pair whose
    fit did not converge counts as above 1: the model cannot represent the data, and J* means
    nothing there); ``below_km``: the highest altitude of the grid at which it is above 1 (the
    altitude below which |bias| exceeds sigma), and ``crossing_km``, the log-log interpolated
    altitude where it falls through 1 above that one (null when no converged value brackets 1)."""
    alts = sorted({r["altitude_km"] for r in rows})
    names = rows[0]["names"]
    out = {}
    for j, name in enumerate(names):
        ratio = []
        for h in alts:
            vals = [abs(r["bias_over_sigma"][j]) if r["converged"] else math.inf for r in rows if r["altitude_km"] == h]
            ratio.append(float(np.median(vals)))
        above = [h for h, q in zip(alts, ratio) if q > 1]
        below = max(above) if above else None
        cross = None
        if below is not None and below != alts[-1]:
            k = alts.index(below)
            (h1, q1), (h2, q2) = (alts[k], ratio[k]), (alts[k + 1], ratio[k + 1])
            if math.isfinite(q1) and q2 > 0:
                cross = float(math.exp(math.log(h1) + (math.log(h2) - math.log(h1)) * math.log(q1) /
                                       (math.log(q1) - math.log(q2))))
        out[name] = {"median_abs_bias_over_sigma": {str(h): (q if math.isfinite(q) else None)
                                                    for h, q in zip(alts, ratio)},
                     "fits_failed": {str(h): sum(1 for r in rows if r["altitude_km"] == h and not r["converged"])
                                     for h in alts},
                     "below_km": below, "crossing_km": cross}
    return out


def _rounded(v, digits=6):
    """Floats to ``digits`` significant digits, into lists and dicts (the file stays small)."""
    if isinstance(v, float):
        return float(f"{v:.{digits}g}") if math.isfinite(v) else v
    if isinstance(v, list):
        return [_rounded(x, digits) for x in v]
    if isinstance(v, dict):
        return {k: _rounded(x, digits) for k, x in v.items()}
    return v


def write_outputs(rows, altitudes, degrees, steps, periods, out: Path) -> None:
    """``out`` (JSON: the cells and the summary) and beside it the summary as CSV: one line per
    set, degree and coefficient, the median |bias| / sigma at each altitude ("fit" where the
    median pair's fit did not converge), ``below_km`` and ``crossing_km`` (:func:`crossing`)."""
    summary = [{"set": s, "degree": N, "coefficients": crossing([r for r in rows if r["set"] == s and
                                                                 r["degree"] == N])}
               for s in SETS for N in degrees]
    out.parent.mkdir(parents=True, exist_ok=True)
    kept = [{k: v for k, v in r.items() if k not in ("seconds", "a_km", "J_true")} for r in rows]
    out.write_text(json.dumps(_rounded({"generated_by": "scripts/bias_study.py", "steps": steps,
                                        "duration_periods": periods, "eccentricity": E, "body": vesta20h_body(),
                                        "altitudes_km": altitudes, "degrees": degrees, "summary": summary,
                                        "cells": kept}, 5), separators=(",", ":")) + "\n")
    lines = ["set,degree,coefficient," + ",".join(f"h{h:g}km" for h in altitudes) + ",below_km,crossing_km"]
    for entry in summary:
        for name, e in entry["coefficients"].items():
            q = e["median_abs_bias_over_sigma"]
            cells = ["fit" if q[str(h)] is None else f"{q[str(h)]:.3g}" for h in altitudes]
            cross = "" if e["crossing_km"] is None else f"{e['crossing_km']:.0f}"
            below = "" if e["below_km"] is None else f"{e['below_km']:g}"
            lines.append(f"{entry['set']},{entry['degree']},{name}," + ",".join(cells) + f",{below},{cross}")
    out.with_suffix(".csv").write_text("\n".join(lines) + "\n")


def parse_cells(text: str) -> tuple:
    """``"SET:N:H,..."`` (e.g. ``"J2+J3:8:2000,J2+J3:3:4000"``) as ((set, degree, altitude km), ...)."""
    cells = []
    for item in text.split(","):
        try:
            set_name, degree, h = item.split(":")
            cells.append((set_name, int(degree), float(h)))
        except ValueError:
            raise SystemExit(f"--cells: {item!r} is not SET:DEGREE:ALTITUDE_KM (e.g. J2+J3:8:2000)")
        if set_name not in SETS:
            raise SystemExit(f"--cells: set {set_name!r} is not one of {', '.join(SETS)}")
    return tuple(cells)


def _estimator_summary(F: np.ndarray, J_star: np.ndarray, J: np.ndarray) -> dict:
    """Mean, SEM, spread and t against J* and the truth of (trials, nJ) answers."""
    n = F.shape[0]
    mean, sd = F.mean(axis=0), F.std(axis=0, ddof=1)
    sem = sd / math.sqrt(n)
    return {"mean": mean.tolist(), "sem": sem.tolist(), "spread": sd.tolist(),
            "t_vs_J_star": ((mean - J_star) / sem).tolist(), "t_vs_J_true": ((mean - J) / sem).tolist()}


def monte_carlo(trials: int, seed: int, out: Path, cells=MC_CELLS) -> dict:
    """The estimator's answers in a few cells against the pseudo-true value: ``trials`` trials of
    the default pipeline (a 10 x 10 bank; anomalies fixed at :data:`MC_NU0`, so every trial has the
    same J* and the trials differ by their noise, initial error and process noise), one worker.

    Two estimators per trial: the pipeline's answer (``J_final``) and the ground fit J* describes,
    the smoother's batch fit of the whole arc whether or not its chi-square test accepts it
    (``stages["smoother"]``; ``docs/decisions.md`` row 26)."""
    from liaison.montecarlo import run_trial

    records = []
    for set_name, degree, h in cells:
        d = scenario(set_name, degree, h, 200, 4.0).model_dump(mode="json")
        for o, nu in zip(d["orbits"], MC_NU0):
            o["true_anomaly"] = nu
        for g in d["mmae"]["grids"].values():
            g["count"] = 10
        s = Scenario.model_validate(d)
        pt = pseudo_true(s, np.array(MC_NU0))
        J = np.array([s.true_coefficients()[n] for n in s.estimated])
        finals, fits, accepted, chi2 = [], [], [], []
        for i in range(trials):
            t0 = time.perf_counter()
            r = run_trial(s, i, seed=seed)
            fit = r.stages["smoother"]
            finals.append(r.J_final)
            fits.append(np.asarray(fit["J"], float))
            accepted.append(bool(fit["accepted"]))
            chi2.append(float(fit["chi2"]))
            print(f"MC {set_name} N={degree} h={h:.0f} trial {i}: final {finals[-1]} fit {fits[-1]} "
                  f"accepted {accepted[-1]} chi2 {chi2[-1]:.0f} {time.perf_counter() - t0:.1f}s",
                  file=sys.stderr, flush=True)
        F, G = np.array(finals), np.array(fits)
        final = _estimator_summary(F, pt.J_star, J)
        records.append({"set": set_name, "degree": degree, "altitude_km": h, "nu0_deg": list(MC_NU0),
                        "names": s.estimated, "trials": trials, "seed": seed, "J_true": J.tolist(),
                        "J_star": pt.J_star.tolist(), "sigma_star": pt.sigma_star.tolist(), "chi2": float(pt.cost),
                        "chi2_limit": float(r.stages["smoother"]["chi2_limit"]),
                        "mc_mean": final["mean"], "mc_sem": final["sem"], "mc_spread": final["spread"],
                        "mean_minus_J_star_over_sem": final["t_vs_J_star"],
                        "mean_minus_J_true_over_sem": final["t_vs_J_true"], "J_final": F.tolist(),
                        "ground_fit": {**_estimator_summary(G, pt.J_star, J), "J": G.tolist(),
                                       "accepted": accepted, "chi2": chi2}})
        out.write_text(json.dumps({"generated_by": "scripts/bias_study.py --monte-carlo", "cells": records},
                                  indent=1) + "\n")
    return {"cells": records}


def mc_report(path: Path) -> str:
    """The Monte Carlo cells of ``path`` against J*, as the report renders them (``report.bias_mc_lines``),
    with row 26's verdict per estimator."""
    from report import bias_mc_lines

    lines, worst = bias_mc_lines(json.loads(Path(path).read_text())["cells"])
    return "\n".join(lines + [""] + [f"{k}: largest |t| {v:.2f} against {lim:.2f}: {'met' if v < lim else 'not met'}"
                                      for k, (v, lim) in worst.items()]) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one anomaly pair, three altitudes (a smoke run)")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--monte-carlo", type=int, default=0, metavar="TRIALS",
                    help="instead: TRIALS trials in each of MC_CELLS against the pseudo-true value (docs/data/bias_mc.json)")
    ap.add_argument("--seed", type=int, default=1, help="the Monte Carlo's seed (default 1, the first cells')")
    ap.add_argument("--cells", type=parse_cells, default=MC_CELLS, metavar="SET:N:H,...",
                    help="the Monte Carlo's cells, e.g. J2+J3:8:2000,J2+J3:3:4000 (default: MC_CELLS)")
    ap.add_argument("--report-mc", type=Path, metavar="FILE", help="instead: the Monte Carlo cells of FILE against J*")
    args = ap.parse_args(argv)
    if args.report_mc:
        print(mc_report(args.report_mc), end="")
        return 0
    if args.monte_carlo:
        monte_carlo(args.monte_carlo, args.seed, args.out if args.out != OUT else MC_OUT, args.cells)
        return 0
    steps, periods = 200, 4.0
    altitudes = [250.0, 1000.0, 3000.0] if args.quick else [125.0, 250.0, 500.0, 1000.0, 1500.0, 2000.0, 3000.0,
                                                                        4000.0, 6000.0, 8000.0]
    degrees = [8] if args.quick else [2, 3, 4, 8]
    n_nu = 1 if args.quick else 5
    nu0s = draw_anomalies(scenario("J2", 8, 60.0, steps, periods), n_nu, seed=1)
    rows = []
    for set_name in SETS:
        for degree in degrees:
            for h in altitudes:
                for nu0 in nu0s:
                    r = cell(set_name, degree, h, nu0, steps, periods)
                    rows.append(r)
                    print(f"{set_name:14s} N={degree} h={h:5.0f} km nu0={np.round(nu0, 1)} "
                          f"b/s={np.round(r['bias_over_sigma'], 2)} chi2={r['chi2']:.3g} conv={r['converged']} "
                          f"{r['seconds']:.1f}s", file=sys.stderr, flush=True)
    write_outputs(rows, altitudes, degrees, steps, periods, args.out)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
