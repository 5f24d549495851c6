"""Campaign metrics: the paper's figures as data (docs/engine-api.md, "results JSON").

RMSE per step (paper's Xi) of position and velocity per spacecraft and of each J,
estimated and empirical +-3 sigma bounds, NEES/NIS averaged over trials with their
two-sided 95 % chi-square bands, refinement times, and the convergence table. As in the
paper, the time-series statistics use the converged trials; the outliers are listed,
never dropped silently, and ``metrics.err`` keeps every trial.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from liaison import __version__
from liaison.scenario import Scenario

BAND_PROBABILITY = 0.95


def chi2_band(dof: int, n_trials: int, p: float = BAND_PROBABILITY) -> tuple[float, float]:
    """Two-sided band for the mean of ``n_trials`` chi-square(dof) values.

    n_trials * mean ~ chi2(n_trials * dof), so the band is chi2.ppf([a, 1-a], N dof) / N.
    """
    a = (1.0 - p) / 2.0
    lo, hi = chi2.ppf([a, 1.0 - a], n_trials * dof) / n_trials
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
        for i, v in enumerate(obj):
            assert_finite(v, f"{path}[{i}]")


CRLB_SAMPLES = 8  # initial-anomaly draws for the bound reported with every campaign


def _against_crlb(scenario: Scenario, summary: dict) -> dict:
    """The Cramer-Rao bound of J (median over random anomalies) and the final RMSE of the
    converged trials (the statistics set, as for every time series) as a multiple of it."""
    from liaison.crlb import crlb_over_anomalies

    bound = crlb_over_anomalies(scenario, n=CRLB_SAMPLES, seed=0)["sigma_J_median"]
    ratio = [None if b is None or b <= 0 else r / b for r, b in zip(summary["J_rmse_final_converged"], bound)]
    return {"crlb_sigma_J": bound, "J_rmse_over_crlb": ratio}


def aggregate(scenario: Scenario, trials: list, seed: int | None = None) -> dict:
    """The results JSON of a campaign: ``summary``, ``metrics`` and ``trials``.

    Parameters
    ----------
    scenario : the campaign's scenario;  trials : list of TrialResult (any order)
    seed : campaign seed (defaults to ``scenario.seed``)
    """
    trials = sorted(trials, key=lambda tr: tr.index)
    if not trials:
        raise ValueError("no trials to aggregate")
    conv = [tr for tr in trials if tr.converged]
    used = conv or trials  # if nothing converged, statistics over all trials (flagged)
    err = np.stack([tr.error for tr in used])  # (n, K+1, 12)
    J_err = np.stack([tr.J_est - tr.J_true for tr in used])  # (n, K+1, nJ)
    sig = np.stack([np.sqrt(tr.P_diag) for tr in used])
    sig_J = np.stack([tr.sigma_J for tr in used])
    nJ = len(trials[0].J_names)
    J_final = np.stack([tr.J_est[-1] for tr in trials])
    J_true = trials[0].J_true
    n = len(used)
    metrics = {
        "t": trials[0].t.tolist(),
        "statistics_over": "converged" if conv else "all (no trial converged)",
        "rmse_pos": [rmse_series(err[..., 0:3]).tolist(), rmse_series(err[..., 6:9]).tolist()],
        "rmse_vel": [rmse_series(err[..., 3:6]).tolist(), rmse_series(err[..., 9:12]).tolist()],
        "rmse_J": [rmse_series(J_err[..., c:c + 1]).tolist() for c in range(nJ)],
        "err": [tr.error.T.tolist() for tr in trials],
        "err_converged": [tr.converged for tr in trials],
        "sigma3_est": (3 * sig.mean(axis=0)).T.tolist(),
        "sigma3_emp": (3 * err.std(axis=0)).T.tolist(),
        "J_err": [(tr.J_est - tr.J_true).T.tolist() for tr in trials],
        "J_sigma3_est": (3 * sig_J.mean(axis=0)).T.tolist(),
        "J_sigma3_emp": (3 * J_err.std(axis=0)).T.tolist(),
        "nees": np.mean([tr.nees for tr in used], axis=0).tolist(), "nees_dof": 12,
        "nees_band": list(chi2_band(12, n)),
        "nis": np.mean([tr.nis for tr in used], axis=0).tolist(), "nis_dof": 2,
        "nis_band": list(chi2_band(2, n)),
        "refine_times": [float(tr.t[k]) for tr in trials for k in tr.refine_steps],
        "psi_example": trials[0].psi.tolist(), "psi_example_trial": trials[0].index,
        "psi_threshold": scenario.mmae.psi_threshold,
    }
    final_err = err[:, -1]
    summary = {
        "n_trials": len(trials), "n_converged": len(conv),
        "convergence_rate": len(conv) / len(trials),
        "outliers": [tr.index for tr in trials if not tr.converged],
        "outlier_reasons": {str(tr.index): tr.outlier_reason for tr in trials if not tr.converged},
        "J_names": list(trials[0].J_names), "J_true": J_true.tolist(),
        "J_final_mean": J_final.mean(axis=0).tolist(), "J_final_std": J_final.std(axis=0).tolist(),
        "J_rmse_final": np.sqrt(np.mean((J_final - J_true) ** 2, axis=0)).tolist(),
        "J_rmse_final_converged": np.sqrt(np.mean(J_err[:, -1] ** 2, axis=0)).tolist(),
        "J_rel_error_final_mean": (np.abs(J_final - J_true).mean(axis=0) / np.where(J_true == 0, 1, np.abs(J_true))).tolist(),
        "pos_rmse_final_km": [float(np.sqrt(np.mean(np.sum(final_err[:, s:s + 3] ** 2, -1)))) for s in (0, 6)],
        "vel_rmse_final_km_s": [float(np.sqrt(np.mean(np.sum(final_err[:, s:s + 3] ** 2, -1)))) for s in (3, 9)],
        "refinements_mean": float(np.mean([len(tr.refine_steps) for tr in trials])),
        "nees_mean": float(np.mean(metrics["nees"][1:])), "nis_mean": float(np.mean(metrics["nis"])),
        "repairs_total": int(sum(tr.repairs for tr in trials)),
        "gated_steps_total": int(sum(len(tr.gated_steps) for tr in trials)),
    }
    summary.update(_against_crlb(scenario, summary))
    results = {
        "engine_version": __version__, "scenario": scenario.model_dump(mode="json"),
        "seed": scenario.seed if seed is None else seed,
        "summary": summary, "metrics": metrics, "trials": [tr.summary() for tr in trials],
    }
    assert_finite(results)
    return results
