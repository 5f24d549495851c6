"""Campaign metrics: the paper's figures as data (docs/engine-api.md, "results JSON").

RMSE per step (paper's Xi) of position and velocity per spacecraft and of each J,
estimated and empirical +-3 sigma bounds, NEES/NIS averaged over trials with their
two-sided 95 % chi-square bands, refinement times, and the convergence table. As in the
paper, the top-level time series use the converged trials (the protocol's headline
verdict); the same series over all trials and over the ``crlb5`` trials sit beside them
in ``metrics.sets``. The outliers are listed, never dropped silently, and
``metrics.err`` keeps every trial.
"""

from __future__ import annotations

import numpy as np

from liaison import __version__, distributions, protocol, selfcheck
from liaison.scenario import Scenario

BAND_PROBABILITY = 0.95


def chi2_band(dof: int, n_trials: int, p: float = BAND_PROBABILITY) -> tuple[float, float]:
    """Two-sided band for the mean of ``n_trials`` chi-square(dof) values.

    n_trials * mean ~ chi2(n_trials * dof), so the band is chi2.ppf([a, 1-a], N dof) / N.
    """
    a = (1.0 - p) / 2.0
    lo, hi = distributions.chi2_ppf([a, 1.0 - a], n_trials * dof) / n_trials
    return float(lo), float(hi)


def rmse_series(err: np.ndarray) -> np.ndarray:
    """Paper's Xi: sqrt(mean over trials of |e_k|^2). err (n, K+1, d) -> (K+1,)."""
    return np.sqrt(np.mean(np.sum(err * err, axis=-1), axis=0))


def assert_finite(obj, path: str = "results") -> None:
    """Raise ValueError naming the first NaN/inf found in a JSON-like structure."""
    if isinstance(obj, float):
        if not np.isfinite(obj):
            raise ValueError(f"non-finite value at {path}")
    elif isinstance(obj, dict):
        for k, v in obj.items():
            assert_finite(v, f"{path}.{k}")
    elif isinstance(obj, list):
        if obj and all(type(v) is float for v in obj):  # a series: one vectorised test
            bad = ~np.isfinite(np.fromiter(obj, float, len(obj)))
            if bad.any():
                raise ValueError(f"non-finite value at {path}[{int(np.argmax(bad))}]")
            return
        for i, v in enumerate(obj):
            assert_finite(v, f"{path}[{i}]")


SETS = ("converged", "all", "crlb5")  # trial sets the statistics are computed over


def trial_sets(trials: list) -> dict:
    """The trials of each statistics set: the headline ``converged``, ``all``, and those
    passing ``crlb5`` (a selection blind to the filter's covariance, for unbiased NEES)."""
    return {"converged": [tr for tr in trials if tr.converged], "all": list(trials),
            "crlb5": [tr for tr in trials if tr.criteria["crlb5"].passed]}


def series(used: list) -> dict | None:
    """Per-step statistics of a set of trials (None for an empty set).

    rmse_* : (K+1,) paper's Xi; sigma3_est/emp : (12, K+1) mean estimated and empirical
    3 sigma; J_* the same for J; nees/nis : mean over the set with their 95 % bands.
    """
    if not used:
        return None
    err = np.stack([tr.error for tr in used])  # (n, K+1, 12)
    J_err = np.stack([tr.J_est - tr.J_true for tr in used])  # (n, K+1, nJ)
    sig = np.stack([np.sqrt(tr.P_diag) for tr in used])
    sig_J = np.stack([tr.sigma_J for tr in used])
    n = len(used)
    return {
        "n": n,
        "rmse_pos": [rmse_series(err[..., 0:3]).tolist(), rmse_series(err[..., 6:9]).tolist()],
        "rmse_vel": [rmse_series(err[..., 3:6]).tolist(), rmse_series(err[..., 9:12]).tolist()],
        "rmse_J": [rmse_series(J_err[..., c:c + 1]).tolist() for c in range(J_err.shape[-1])],
        "sigma3_est": (3 * sig.mean(axis=0)).T.tolist(),
        "sigma3_emp": (3 * err.std(axis=0)).T.tolist(),
        "J_sigma3_est": (3 * sig_J.mean(axis=0)).T.tolist(),
        "J_sigma3_emp": (3 * J_err.std(axis=0)).T.tolist(),
        "nees": np.mean([tr.nees for tr in used], axis=0).tolist(), "nees_dof": 12,
        "nees_band": list(chi2_band(12, n)),
        "nis": np.mean([tr.nis for tr in used], axis=0).tolist(), "nis_dof": 2,
        "nis_band": list(chi2_band(2, n)),
    }


def second_half(n_steps: int) -> slice:
    """Indices of the second half of steps 1..K: K // 2 + 1 .. K (step 0 first)."""
    return slice(n_steps // 2 + 1, n_steps + 1)


def second_half_mean_nees(nees) -> float:
    """One trial's mean NEES over :func:`second_half` of its steps.

    nees : (K+1,) the trial's fused NEES, step 0 first (a JSON list is fine; None -> NaN)
    """
    nees = np.asarray(nees, float)
    return float(np.mean(nees[second_half(nees.size - 1)]))


def second_half_anees(used: list) -> float | None:
    """Mean over trials of each trial's mean NEES over the second half of steps 1..K, / 12.

    The consistency target of the protocol (issue "Honest verdicts", item 4) over the
    ``crlb5`` set: 1 for a consistent filter (:mod:`liaison.verdicts` judges it).
    """
    if not used:
        return None
    return float(np.mean([second_half_mean_nees(tr.nees) for tr in used]) / 12.0)


def statistics(used: list) -> dict | None:
    """Final-step figures of a set of trials (None for an empty set)."""
    if not used:
        return None
    final_err = np.stack([tr.error[-1] for tr in used])
    J_err = np.stack([tr.J_final - tr.J_true for tr in used])
    nees = np.mean([tr.nees for tr in used], axis=0)
    return {
        "n": len(used),
        "pos_rmse_final_km": [float(np.sqrt(np.mean(np.sum(final_err[:, s:s + 3] ** 2, -1)))) for s in (0, 6)],
        "vel_rmse_final_km_s": [float(np.sqrt(np.mean(np.sum(final_err[:, s:s + 3] ** 2, -1)))) for s in (3, 9)],
        "J_rmse_final": np.sqrt(np.mean(J_err ** 2, axis=0)).tolist(),
        "anees": float(np.mean(nees[1:])), "anis": float(np.mean([tr.nis for tr in used])),
        "anees_second_half_per_dof": second_half_anees(used),
    }


def aggregate(scenario: Scenario, trials: list, seed: int | None = None) -> dict:
    """The results JSON of a campaign: ``summary``, ``metrics`` and ``trials``.

    Parameters
    ----------
    scenario : the campaign's scenario;  trials : list of TrialResult (any order)
    seed : campaign seed (defaults to ``scenario.seed``)

    ``metrics`` holds the time series over the converged trials at its top level (as the
    paper plots them) and over every set of :data:`SETS` in ``metrics.sets``;
    ``summary.statistics`` the final-step figures per set; ``summary.criteria`` and
    ``summary.efficiency`` the protocol's verdicts (:mod:`liaison.protocol`).
    """
    trials = sorted(trials, key=lambda tr: tr.index)
    if not trials:
        raise ValueError("no trials to aggregate")
    sets = trial_sets(trials)
    conv = sets["converged"]
    used = conv or trials  # if nothing converged, statistics over all trials (flagged)
    J_final = np.stack([tr.J_final for tr in trials])
    J_true = trials[0].J_true
    by_set = {name: series(members) for name, members in sets.items()}
    metrics = {
        "t": trials[0].t.tolist(),
        "statistics_over": "converged" if conv else "all (no trial converged)",
        **(by_set["converged"] or by_set["all"]),
        "sets": by_set,
        "err": [tr.error.T.tolist() for tr in trials],
        "err_converged": [tr.converged for tr in trials],
        "J_err": [(tr.J_est - tr.J_true).T.tolist() for tr in trials],
        "refine_times": [float(tr.t[k]) for tr in trials for k in tr.refine_steps],
        "psi_example": [None if not np.isfinite(v) else float(v) for v in trials[0].psi], "psi_example_trial": trials[0].index,
        "psi_threshold": scenario.mmae.psi_threshold,
    }
    metrics.pop("n")
    stats_used = statistics(used)
    crlb = np.stack([tr.crlb_sigma_J for tr in trials])
    summary = {
        "n_trials": len(trials), "n_converged": len(conv),
        "convergence_rate": len(conv) / len(trials),
        "outliers": [tr.index for tr in trials if not tr.converged],
        "outlier_reasons": {str(tr.index): tr.outlier_reason for tr in trials if not tr.converged},
        "criteria": protocol.criteria_summary([tr.criteria for tr in trials], [tr.index for tr in trials]),
        "efficiency": protocol.efficiency(trials[0].J_names, np.stack([tr.crlb_z for tr in trials]),
                                          [tr.converged for tr in trials]),
        "crlb_sigma_J_median": [float(v) if np.isfinite(v) else None for v in np.nanmedian(crlb, axis=0)]
        if np.isfinite(crlb).any() else [None] * crlb.shape[1],
        "statistics": {name: statistics(members) for name, members in sets.items()},
        "J_names": list(trials[0].J_names), "J_true": J_true.tolist(),
        "J_final_mean": J_final.mean(axis=0).tolist(), "J_final_std": J_final.std(axis=0).tolist(),
        "J_rmse_final": np.sqrt(np.mean((J_final - J_true) ** 2, axis=0)).tolist(),
        "J_rmse_final_converged": stats_used["J_rmse_final"],
        "J_rel_error_final_mean": (np.abs(J_final - J_true).mean(axis=0) / np.where(J_true == 0, 1, np.abs(J_true))).tolist(),
        "pos_rmse_final_km": stats_used["pos_rmse_final_km"],
        "vel_rmse_final_km_s": stats_used["vel_rmse_final_km_s"],
        "refinements_mean": float(np.mean([len(tr.refine_steps) for tr in trials])),
        "nees_mean": stats_used["anees"], "nis_mean": stats_used["anis"],
        "repairs_total": int(sum(tr.repairs for tr in trials)),
        "gated_steps_total": int(sum(len(tr.gated_steps) for tr in trials)),
        "gated_trials": [tr.index for tr in trials if tr.gated_steps],
        "self_check": selfcheck.campaign_summary([tr.checked for tr in trials], [tr.index for tr in trials]),
    }
    repair = selfcheck.repair_summary([getattr(tr, "repair", None) for tr in trials], [tr.index for tr in trials])
    if repair is not None:  # left out with the repair off, so such results read as before
        summary["repair"] = repair
    results = {
        "engine_version": __version__, "scenario": scenario.model_dump(mode="json"),
        "seed": scenario.seed if seed is None else seed,
        "summary": summary, "metrics": metrics, "trials": [tr.summary() for tr in trials],
    }
    assert_finite(results)
    return results
