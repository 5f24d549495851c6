"""Efficiency of a degree-N estimated set against its Cramer-Rao bound (issue 29, item 4).

The scenario (:func:`scenario`): vesta-mismatch's rotating Vesta and orbits (periapsis 277.8
km, 1.06 body radii, where degree 4 matters: the bias study's |bias| > sigma is below about
2,100 km), with a degree-4 truth field: the named J2, J3, C22, S22 of the preset and the
power law's draws sigma_n = K / n^2 for every other entry of degrees 2-4 (K fitted to
VESTA20H's degrees 3-8, :func:`liaison.shfield.kaula_K_of_table`), and the filter estimating
the whole degree-4 set (``estimator.estimate_degree: 4``, 21 coefficients) from the same power
law's prior. Every trial on the held-out seed 41 (never used before) is recorded: each stage's
(bank, hand-over filter, smoother) J and sigma_J, the truth, the trial's own bound
(:func:`liaison.crlb.degree_set_bound`, along the trial's geometry and realised field), the
fused state NEES.

    python scripts/degree_n_study.py run --trials 40 --out /tmp/degree_n.jsonl     # appends, resumes
    python scripts/degree_n_study.py report /tmp/degree_n.jsonl docs/data/degree_n_study.json
    python scripts/degree_n_study.py gap --trial 1 docs/data/degree_n_gap.json          # the filter's loss
    python scripts/degree_n_study.py smoother-start docs/data/degree_n_smoother_start.json --trials 13 16
    python scripts/degree_n_study.py prior-start docs/data/degree_n_prior_start.json --seed 43 --trials 2 22 32 33 55
    python scripts/degree_n_study.py run --trials 60 --seed 44 --out docs/data/degree_n_trials_s44.jsonl
    python scripts/degree_n_study.py report docs/data/degree_n_trials_s44.jsonl docs/data/degree_n_study_s44.json

Seed 44 is the held-out run of docs/decisions.md row 25 (the smoother's starts from the prior,
a degree set's path only, :mod:`liaison.estimator.smoother`), its criterion fixed before the run.

The criterion, fixed before the run (the issue's target): the RMS over trials of each
coefficient's error divided by the RMS of its trial bounds, within 1.2 for the estimated set;
with a percentile bootstrap interval (2000 resamples of the trials).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

SEED = 41
CRITERION = 1.2
STAGES = ("bank", "handover", "smoother")


def scenario(degree: int = 4, truth_degree: int = 4, seed: int = SEED):
    from liaison import gravity_data, shfield
    from liaison.catalog import _preset_vesta_mismatch
    from liaison.scenario import Scenario

    d = _preset_vesta_mismatch().model_dump()
    V = gravity_data.VESTA20H
    K = shfield.kaula_K_of_table(V.C, V.S, V.radius, d["body"]["radius"])
    d["name"] = f"vesta-degree{degree}"
    d["description"] = (f"vesta-mismatch with a degree-{truth_degree} truth field (the named terms plus power-law draws "
                        f"K = {K:.5g}) and the degree-{degree} set estimated (issue 29)")
    d["truth"]["field"] = {"degree": truth_degree, "power_law": {"K": K, "from_degree": 2}}
    d["estimator"]["estimate_degree"] = degree
    d["seed"] = seed
    return Scenario.model_validate(d)


def _trial_inputs(s, config, index: int):
    """Trial ``index`` of ``s``: its simulation, the pipeline's estimate, the set's true values
    in the realised field and the trial's bound (sim, est, truth (nJ,), bound (nJ,))."""
    from liaison import crlb, shfield
    from liaison.estimator import estimate
    from liaison.simulate import simulate, trial_rng

    sim = simulate(s, trial_rng(s.seed, index))
    est = estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, config)
    truth = shfield.values_from_tables(config.names, *sim.field, s.true_field_radius, s.body.radius)
    return sim, est, truth, crlb.degree_set_bound(s, sim.nu0_deg, sim.field)


def run_trial(s, index: int) -> dict:
    from liaison.estimator.settings import FilterConfig
    from liaison.montecarlo import fused_nees

    t0 = time.time()
    config = FilterConfig.from_scenario(s)
    sim, est, truth, bound = _trial_inputs(s, config, index)
    names = config.names
    nees = fused_nees(est.x, est.P, sim.x_true)
    window = slice(int(0.8 * s.steps), None)
    stages = {name: {"J": np.asarray(st["J"]).tolist(), "sigma_J": np.asarray(st["sigma_J"]).tolist(),
                     **{k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in st.items()
                        if k in ("step", "accepted", "chi2", "chi2_limit", "starts", "resets", "from_prior")}}
              for name, st in est.stages.items()}
    return {"trial": index, "seed": s.seed, "names": list(names), "nu0_deg": sim.nu0_deg.tolist(),
            "J_true": truth.tolist(), "bound": bound.tolist(), "stages": stages,
            "J_final": np.asarray(est.J_final).tolist(), "sigma_J_final": np.asarray(est.sigma_J_final).tolist(),
            "handover_step": est.handover_step, "nees_window_mean": float(np.mean(nees[window])),
            "nees_final": float(nees[-1]), "resets": len(est.resets), "seconds": time.time() - t0}


def run(args) -> None:
    s = scenario(args.degree, args.truth_degree, args.seed)
    out = Path(args.out)
    done = set()
    if out.exists():
        done = {json.loads(line)["trial"] for line in out.read_text().splitlines() if line.strip()}
    for index in range(args.trials):
        if index in done:
            continue
        rec = run_trial(s, index)
        with out.open("a") as fh:
            fh.write(json.dumps(rec) + "\n")
        print(f"trial {index}: {rec['seconds']:.0f} s", file=sys.stderr, flush=True)


def bootstrap_ratio(err, bound, rng, n_boot: int = 2000):
    """RMS(err) / RMS(bound) over trials and its 95 % percentile bootstrap interval. err, bound (n,)."""
    ratio = float(np.sqrt(np.mean(err ** 2) / np.mean(bound ** 2)))
    idx = rng.integers(0, err.size, size=(n_boot, err.size))
    boots = np.sqrt(np.mean(err[idx] ** 2, axis=1) / np.mean(bound[idx] ** 2, axis=1))
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return ratio, float(lo), float(hi)


def report(args) -> None:
    recs = [json.loads(line) for line in Path(args.jsonl).read_text().splitlines() if line.strip()]
    recs.sort(key=lambda r: r["trial"])
    names = recs[0]["names"]
    truth = np.array([r["J_true"] for r in recs])
    bound = np.array([r["bound"] for r in recs])
    rng = np.random.default_rng(0)
    s = scenario()
    model = s.estimated_set_model()
    prior = dict(zip(model.off_grid, model.prior_sigma))
    out = {"scenario": s.name, "seed": recs[0]["seed"], "trials": len(recs), "criterion": CRITERION,
           "names": names, "K": model.K, "K_source": model.K_source,
           "command": "python scripts/degree_n_study.py run --trials N --out F; ... report F OUT", "stages": {}}
    accepted = np.array([bool(r["stages"]["smoother"].get("accepted")) for r in recs])
    out["smoother_refused_trials"] = [r["trial"] for r, a in zip(recs, accepted) if not a]
    out["smoother_from_prior_trials"] = {r["trial"]: r["stages"]["smoother"]["from_prior"] for r in recs
                                         if r["stages"]["smoother"].get("from_prior")}
    for stage in ("handover", "smoother", "final", "final, smoother accepted"):
        key = "final" if stage.startswith("final") else stage
        keep = accepted if stage == "final, smoother accepted" else np.ones(len(recs), bool)
        J = np.array([r["J_final"] if key == "final" else r["stages"][key]["J"] for r in recs])[keep]
        sJ = np.array([r["sigma_J_final"] if key == "final" else r["stages"][key]["sigma_J"] for r in recs])[keep]
        err = J - truth[keep]
        bound_all, bound = bound, bound[keep]
        z_crlb = err / bound
        z_own = err / sJ
        per = {}
        for c, name in enumerate(names):
            ratio, lo, hi = bootstrap_ratio(err[:, c], bound[:, c], rng)
            per[name] = {"ratio": ratio, "ci95": [lo, hi], "rms_error": float(np.sqrt(np.mean(err[:, c] ** 2))),
                         "rms_bound": float(np.sqrt(np.mean(bound[:, c] ** 2))),
                         "prior_sigma": float(prior[name]) if name in prior else None,
                         "bound_over_prior": (float(np.sqrt(np.mean(bound[:, c] ** 2)) / prior[name])
                                              if name in prior else None),
                         "rms_z_own_sigma": float(np.sqrt(np.mean(z_own[:, c] ** 2))),
                         "rms_sigma_over_bound": float(np.sqrt(np.mean((sJ[:, c] / bound[:, c]) ** 2)))}
        per_degree = {}
        for n in sorted({int(name[1]) for name in names}):
            cols = [c for c, name in enumerate(names) if int(name[1]) == n]
            e, b = err[:, cols].reshape(-1), bound[:, cols].reshape(-1)
            # the per-degree ratio pools the degree's coefficients; the bootstrap resamples trials
            base = float(np.sqrt(np.mean(e ** 2) / np.mean(b ** 2)))
            idx = rng.integers(0, err.shape[0], size=(2000, err.shape[0]))
            boots = np.sqrt(np.mean(err[:, cols][idx] ** 2, axis=(1, 2)) / np.mean(bound[:, cols][idx] ** 2, axis=(1, 2)))
            per_degree[str(n)] = {"ratio": base, "ci95": [float(np.percentile(boots, 2.5)),
                                                          float(np.percentile(boots, 97.5))]}
        ratios = np.array([per[n]["ratio"] for n in names])
        converged = np.all(np.abs(z_crlb) <= 5.0, axis=1)
        bound = bound_all
        out["stages"][stage] = {
            "per_coefficient": per, "per_degree": per_degree, "max_ratio": float(ratios.max()),
            "worst": names[int(np.argmax(ratios))], "within_criterion": int(np.sum(ratios <= CRITERION)),
            "trials": int(keep.sum()), "converged_crlb5": int(converged.sum()),
            "mean_coefficient_nees": float(np.mean(np.sum(z_own ** 2, axis=1))),
            "coefficient_nees_note": "mean over trials of sum_j ((J_j - J_true_j) / sigma_J_j)^2, the diagonal "
            "NEES of the set (expected nJ = %d when the sigmas are right and the correlations small)" % len(names)}
    out["per_trial"] = [{"trial": r["trial"], "nu0_deg": r["nu0_deg"], "handover_step": r["handover_step"],
                         "smoother_accepted": r["stages"].get("smoother", {}).get("accepted"),
                         "smoother_from_prior": r["stages"].get("smoother", {}).get("from_prior"),
                         "smoother_chi2": r["stages"].get("smoother", {}).get("chi2"),
                         "resets": r["resets"], "nees_window_mean": r["nees_window_mean"],
                         "max_abs_z_crlb_final": float(np.max(np.abs((np.array(r["J_final"]) - np.array(r["J_true"]))
                                                                     / np.array(r["bound"])))),
                         "max_abs_z_crlb_handover": float(np.max(np.abs(
                             (np.array(r["stages"]["handover"]["J"]) - np.array(r["J_true"])) / np.array(r["bound"])))),
                         "seconds": r["seconds"]} for r in recs]
    out["state_nees_window_mean"] = float(np.mean([r["nees_window_mean"] for r in recs]))
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    for stage, st in out["stages"].items():
        print(stage, "max ratio", round(st["max_ratio"], 3), st["worst"], "within", st["within_criterion"], "of",
              len(names), "crlb5", st["converged_crlb5"], "/", st["trials"], "NEES_J", round(st["mean_coefficient_nees"], 1))
        print("  per degree", {k: (round(v["ratio"], 3), [round(x, 3) for x in v["ci95"]])
                               for k, v in st["per_degree"].items()})


def gap(args) -> None:
    """Where the hand-over filter leaves the bound: on one trial, each recorded step's sigma_J
    against the bound of the data up to that step (the cumulative Fisher sum of
    :func:`liaison.crlb.degree_set_fisher`'s terms), and its errors against its own sigma_J;
    then the same trial with one setting of the filter changed at a time (``VARIANTS``)."""
    from liaison import crlb, shfield
    from liaison.estimator import estimate
    from liaison.estimator.settings import FilterConfig
    from liaison.scenario import Scenario
    from liaison.simulate import initial_true_state, simulate, trial_rng
    from liaison.variational import measurement_jacobian

    base = scenario()
    out = {"trial": args.trial, "seed": base.seed, "steps": {}, "variants": {}}
    sim = simulate(base, trial_rng(base.seed, args.trial))
    est = estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, FilterConfig.from_scenario(base))
    names, J_true, field_base = crlb.degree_set_truth(base, sim.field)
    x0 = initial_true_state(base, sim.nu0_deg)
    X, D = shfield.trajectory_sensitivities(x0, J_true, names, np.full(base.steps, base.dt), base.true_mu,
                                            base.body.radius, base.propagator_substeps, omega=base.body.omega,
                                            W0=base.body.W0, base=field_base)
    H = measurement_jacobian(X) @ D
    mn = base.true_measurement_noise
    r_inv = np.array([1.0 / mn.range_variance, 1.0 / mn.range_rate_variance])
    F = np.cumsum(np.einsum("kai,a,kaj->kij", H, r_inv, H), axis=0) + crlb.degree_set_prior(base)
    out["handover_step"], out["repairs"] = est.handover_step, est.repairs
    for k in (25, 40, 60, 80, 100, 150, 200):
        cov, _ = crlb.bound_from_fisher(F[k - 1])
        ratio = est.sigma_J[k] / np.sqrt(np.diag(cov)[12:])
        z = (est.J[k] - J_true) / est.sigma_J[k]
        out["steps"][str(k)] = {"sigma_over_bound_median": float(np.median(ratio)), "min": float(ratio.min()),
                                "max": float(ratio.max()), "rms_z_own_sigma": float(np.sqrt(np.mean(z ** 2)))}
        print(k, out["steps"][str(k)], flush=True)
    for name, edit in VARIANTS:
        d = base.model_dump()
        edit(d)
        r = run_trial(Scenario.model_validate(d), args.trial)
        b, tr, h = np.array(r["bound"]), np.array(r["J_true"]), r["stages"]["handover"]
        e = np.array(h["J"]) - tr
        out["variants"][name] = {"sigma_over_bound_median": float(np.median(np.array(h["sigma_J"]) / b)),
                                 "rms_error_over_bound": float(np.sqrt(np.mean((e / b) ** 2))),
                                 "rms_z_own_sigma": float(np.sqrt(np.mean((e / np.array(h["sigma_J"])) ** 2)))}
        print(name, out["variants"][name], flush=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")


def smoother_start(args) -> None:
    """Why the smoother refuses some trials: on each trial given, the smoother stage as it runs
    (its start back-propagated by :func:`liaison.smoother.back_propagate`, which reads J2/J3/C22/
    S22 from the names, so a degree set goes back in a two-body field) and with that start
    back-propagated in the set's own field (:func:`liaison.shfield.back_propagate`, patched in for
    this diagnostic only): accepted, chi-square, and the largest |error| / bound."""
    from liaison import smoother as ground
    from liaison.estimator import smoother as stage
    from liaison import shfield
    from liaison.estimator.results import Series
    from liaison.estimator.settings import FilterConfig

    s = scenario()
    config = FilterConfig.from_scenario(s)
    original = ground.back_propagate

    def in_the_set(x_final, J, names, fixed, dts, mu, R, substeps, rotation=None):
        if not shfield.is_degree_set(names):
            return original(x_final, J, names, fixed, dts, mu, R, substeps, rotation)
        return shfield.back_propagate(x_final, J, names, dts, mu, R, substeps, rotation)

    out = {"seed": s.seed, "trials": {}}
    for i in args.trials:
        sim, est, truth, bound = _trial_inputs(s, config, i)
        series = Series(sim.t[1:], sim.z, sim.x0_est, sim.P0, 0.0)
        row = {}
        for name, fn in (("as it runs", original), ("start back-propagated in the set", in_the_set)):
            ground.back_propagate = fn
            try:
                res, adopted, _ = stage.run(series, est.x, est.J[-1], config.names, config)
            finally:
                ground.back_propagate = original
            rec = res.as_record()
            row[name] = {"accepted": bool(adopted), "chi2": float(rec["chi2"]), "chi2_limit": float(rec["chi2_limit"]),
                         "max_abs_error_over_bound": float(np.max(np.abs((res.J - truth) / bound)))}
        out["trials"][str(i)] = row
        print(i, row, flush=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")


def prior_start(args) -> None:
    """Why the refused trials do not come back and the starts from the prior that do: on each
    trial given, the onboard filter's hand-over step, its batch fits (step, chi-square, accepted),
    its largest |error| / bound, and the smoother's fit from each start alone: the filter's
    (:func:`liaison.smoother.fit_pass`, the presets' smoother), and the arc continuations from the
    prior over the eighths and over 5-step arcs (:func:`liaison.smoother.fit_from_prior`); the eighths
    from the prior's x0 with the onboard filter's final J (a candidate found after seed 44's run,
    not in the pipeline); and, as a
    diagnostic that reads the truth, the fit started from the true x0 and J (whether the minimum
    the data support passes the test at all)."""
    from liaison import smoother as ground
    from liaison.estimator import smoother as stage
    from liaison.estimator.checks import off_grid_priors, rotation
    from liaison.estimator.settings import FilterConfig

    s = scenario(seed=args.seed)
    config = FilterConfig.from_scenario(s)
    common = dict(priors=off_grid_priors(config), rotation=rotation(0.0, config))
    args_fit = (config.names, config.fixed, config.mu, config.radius, config.R, config.substeps)
    out = {"seed": s.seed, "trials": {}}
    for i in args.trials:
        sim, est, truth, bound = _trial_inputs(s, config, i)
        dts = np.diff(np.concatenate([[0.0], sim.t[1:]]))
        worst = lambda J: float(np.max(np.abs((np.asarray(J) - truth) / bound)))  # noqa: E731
        alone = ground.fit_pass(sim.z, dts, sim.x0_est, sim.P0, est.x, est.J[-1], *args_fit, config.smoother_alpha,
                                **common)
        row = {"handover_step": est.handover_step, "batch_fits": [list(f) for f in est.batch_fits],
               "onboard_max_abs_error_over_bound": worst(est.J[-1]),
               "position_error_km": {str(k): float(np.linalg.norm(est.x[k, :3] - sim.x_true[k, :3]))
                                     for k in (est.handover_step, 60, 100, 150, s.steps)},
               "starts": {"filter (fit_pass)": {"chi2": float(alone.fit.cost), "chi2_limit": float(alone.limit),
                                                "max_abs_error_over_bound": worst(alone.fit.J)}}}
        for name, arcs in (("prior, eighths", ground.continuation_arcs(s.steps)), ("prior, 5-step arcs",
                                                                                   ground.prior_arcs(s.steps))):
            fit = ground.fit_from_prior(sim.z, dts, sim.x0_est, sim.P0, stage.initial_J(config), *args_fit, arcs,
                                        **common)
            row["starts"][name] = {"chi2": float(fit.cost), "max_abs_error_over_bound": worst(fit.J)}
        fit = ground.fit_from_prior(sim.z, dts, sim.x0_est, sim.P0, est.J[-1], *args_fit,
                                    ground.continuation_arcs(s.steps), **common)
        row["starts"]["prior x0 with the onboard J, eighths (a candidate, not in the pipeline)"] = {
            "chi2": float(fit.cost), "max_abs_error_over_bound": worst(fit.J)}
        fit = ground.smooth(sim.z, dts, sim.x0_est, sim.P0, sim.x_true[0], truth, *args_fit, **common)
        row["starts"]["truth (a diagnostic: it reads the truth)"] = {
            "chi2": float(fit.cost), "max_abs_error_over_bound": worst(fit.J), "iterations": fit.iterations,
            "converged": bool(fit.converged)}
        row["pipeline"] = {k: est.stages["smoother"].get(k) for k in ("chi2", "accepted", "starts", "from_prior")}
        row["pipeline"]["max_abs_error_over_bound"] = worst(est.J_final)
        out["trials"][str(i)] = row
        print(i, json.dumps(row, default=float), flush=True)
    Path(args.out).write_text(json.dumps(out, indent=1, default=float) + "\n")


def _set(path, value):
    def edit(d):
        node = d
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value(node[path[-1]]) if callable(value) else value
    return edit


VARIANTS = (
    ("default", lambda d: None),
    ("process noise x 1e-6", _set(("process_noise", "spectral_density"), lambda v: v * 1e-6)),
    ("passes single", _set(("estimator", "handover", "passes"), {"kind": "single"})),
    ("inflation 1", _set(("estimator", "handover", "inflation"), 1.0)),
    ("update_iterations 10", _set(("estimator", "handover", "update_iterations"), 10)),
    ("coordinates cartesian", _set(("estimator", "handover", "coordinates"), "cartesian")),
    ("alpha 0.5", _set(("estimator", "handover", "alpha"), 0.5)),
    ("alpha 0.2", _set(("estimator", "handover", "alpha"), 0.2)),
)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--trials", type=int, default=30)
    r.add_argument("--out", required=True)
    r.add_argument("--degree", type=int, default=4)
    r.add_argument("--truth-degree", type=int, default=4)
    r.add_argument("--seed", type=int, default=SEED, help=f"campaign seed (default {SEED}, the held-out run's)")
    r.set_defaults(fn=run)
    q = sub.add_parser("report")
    q.add_argument("jsonl")
    q.add_argument("out")
    q.set_defaults(fn=report)
    g = sub.add_parser("gap")
    g.add_argument("--trial", type=int, default=1)
    g.add_argument("out")
    g.set_defaults(fn=gap)
    m = sub.add_parser("smoother-start")
    m.add_argument("--trials", type=int, nargs="+", required=True)
    m.add_argument("out")
    m.set_defaults(fn=smoother_start)
    f = sub.add_parser("prior-start")
    f.add_argument("--seed", type=int, default=43)
    f.add_argument("--trials", type=int, nargs="+", required=True)
    f.add_argument("out")
    f.set_defaults(fn=prior_start)
    args = p.parse_args(argv)
    args.fn(args)


if __name__ == "__main__":
    main()
