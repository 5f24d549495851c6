"""The pre-registered evaluation protocol: how every trial and campaign is judged.

Fixed in code before any tuning (docs/method.md, "The evaluation protocol"). Each trial is
judged on five criteria, each with the reason when it fails; the headline is their
conjunction ``converged = nees and crlb5``:

``rule``
    The scenario's :class:`liaison.scenario.ConvergenceSpec` (J within a relative
    tolerance, per-state RMS of e/sigma <= 3 over the steady window). Kept for
    continuity with earlier reports; it is looser than the paper's.
``paper_3sigma``
    The paper's own: every one of the 12 state errors inside its own +-3 sigma (fused P)
    at every step of the steady window (the last ``window_fraction`` of the steps). The
    one to compare with the paper's 80-90 %.
``nees``
    A per-trial consistency test on the fused NEES: the window mean of NEES / 12 over the
    steady window must not exceed :data:`NEES_WINDOW_THRESHOLD`. Successive NEES values
    are strongly correlated (lag-1 about 0.99), so a chi-square test with 12 W degrees of
    freedom would have about 29 % false alarms; the threshold is calibrated instead by
    Monte Carlo on a filter known to be consistent (``scripts/calibrate_nees.py``, a
    known-J UKF in the near-linear regime), to a false-alarm rate of 0.1 % or less.
    One-sided: it flags a covariance too small (overconfidence), the failure that
    matters to a user of the estimate.
``nis``
    A model-mismatch test on the innovations, beside the headline (not part of it): over
    the steady window, the sum of the W NIS values (2 degrees of freedom each) must not
    exceed the chi-square upper ``NIS_FALSE_ALARM`` point with 2 W degrees of freedom.
    Unlike the NEES, the innovations of a consistent filter are white (lag-1
    autocorrelation of NIS 0.04 on vesta-j2), so the plain chi-square test holds its
    false-alarm rate; it needs no truth, so a navigator can run it. It flags innovations
    larger than the filter predicts: a dynamics model that misses part of the field (a
    rotating, triaxial truth with a zonal filter), wrong noise, or a diverged filter.
``crlb5``
    Every estimated coefficient within 5 trial-matched Cramer-Rao sigmas of the truth:
    ``|J_hat - J_true| <= 5 crlb_sigma_J`` with the bound of the trial's own geometry.
    Blind to the filter's own covariance, so selecting trials on it does not bias NEES.

Campaign figures: each criterion's pass rate with its 95 % Wilson interval and its
outliers; the efficiency per coefficient ``sqrt(mean z_i^2)``, ``z_i = (J_hat_i -
J_true) / crlb_sigma_J_i``, over all trials, over the converged ones and over the trials
that are not catastrophic (any ``|z| > CATASTROPHIC_Z``), with the catastrophic count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liaison import distributions

CRITERIA = ("rule", "paper_3sigma", "nees", "nis", "crlb5", "converged")
HEADLINE = "converged"
CRLB_SIGMAS = 5.0  # crlb5: |J error| <= 5 trial-matched sigmas
CATASTROPHIC_Z = 10.0  # a trial with any |z| above this is catastrophic
NEES_DOF = 12
# Window mean of NEES / 12 above which a trial fails ``nees``. Calibrated by
# scripts/calibrate_nees.py (docs/method.md): the 99.9 % point of the statistic for a
# known-J UKF in the near-linear regime, rounded up.
NEES_WINDOW_THRESHOLD = 2.9
INTERVAL_PROBABILITY = 0.95
NIS_DOF = 2  # range and range-rate
NIS_FALSE_ALARM = 1e-3  # the nis test's false-alarm probability per trial


@dataclass(frozen=True)
class Verdict:
    """One criterion's verdict on one trial: ``passed`` and, when it fails, ``reason``."""

    passed: bool
    reason: str = ""

    def to_json(self) -> dict:
        return {"pass": bool(self.passed), "reason": self.reason}


def steady_window(n_steps: int, window_fraction: float) -> slice:
    """Indices of the steady window: the last ``ceil(window_fraction * K)`` of steps 1..K."""
    width = max(1, int(np.ceil(window_fraction * n_steps)))
    return slice(n_steps + 1 - width, n_steps + 1)


def rule_verdict(J_final, J_true, sigma_J_final, J_names, err, P_diag, spec) -> Verdict:
    """``rule``: the scenario's ConvergenceSpec (see :class:`liaison.scenario.ConvergenceSpec`).

    J_final, J_true, sigma_J_final : (nJ,);  err, P_diag : (W, 12) over the steady window
    """
    reasons = []
    for c, name in enumerate(J_names):
        e, truth = J_final[c] - J_true[c], J_true[c]
        tol = spec.J_rel_tolerance.get(name, 0.1)
        if truth != 0 and abs(e) > tol * abs(truth):
            reasons.append(f"{name} off by {100 * abs(e / truth):.3g}% (tolerance {100 * tol:.3g}%)")
        elif truth == 0 and abs(e) > 3 * sigma_J_final[c]:
            reasons.append(f"{name} error {abs(e):.3g} exceeds 3 sigma_J")
    rms = np.sqrt(np.mean(err * err / P_diag, axis=0))
    worst = int(np.argmax(rms))
    if rms[worst] > spec.state_sigma_bound:
        reasons.append(f"state {worst} steady-state RMS error {rms[worst]:.3g} sigma > {spec.state_sigma_bound:g}")
    return Verdict(not reasons, "; ".join(reasons))


def paper_3sigma_verdict(err, P_diag) -> Verdict:
    """``paper_3sigma``: every state error inside +-3 sigma at every steady-window step.

    err, P_diag : (W, 12) estimate minus truth and the fused variances over the window
    """
    ratio = np.abs(err) / np.sqrt(P_diag)
    outside = ratio > 3.0
    if not outside.any():
        return Verdict(True)
    counts = outside.sum(axis=0)
    worst = int(np.argmax(counts))
    return Verdict(False, f"state {worst} outside its 3 sigma at {int(counts[worst])} of {len(err)} steady-window "
                          f"steps (max {ratio[:, worst].max():.3g} sigma); {int((counts > 0).sum())} state(s) out")


def nees_statistic(nees_window) -> float:
    """Window mean of NEES divided by its 12 degrees of freedom. nees_window : (W,)."""
    return float(np.mean(nees_window) / NEES_DOF)


def nees_verdict(nees_window, threshold: float = NEES_WINDOW_THRESHOLD) -> Verdict:
    """``nees``: window-mean NEES / 12 at most ``threshold`` (calibrated, see the module doc)."""
    stat = nees_statistic(nees_window)
    if np.isfinite(stat) and stat <= threshold:
        return Verdict(True)
    return Verdict(False, f"steady-window mean NEES/12 = {stat:.3g} > {threshold:g} (overconfident)")


def nis_verdict(nis_window, false_alarm: float = NIS_FALSE_ALARM) -> Verdict:
    """``nis``: the steady window's NIS sum at most the chi-square (2 W dof) upper
    ``false_alarm`` point. nis_window : (W,), one NIS per step (steps without an
    update, NaN, are left out; a window without any fails)."""
    values = np.asarray(nis_window, float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return Verdict(False, "no innovation in the steady window")
    limit = float(distributions.chi2_isf(false_alarm, NIS_DOF * values.size))
    if values.sum() <= limit:
        return Verdict(True)
    return Verdict(False, f"steady-window mean NIS/2 = {values.mean() / NIS_DOF:.3g} > "
                          f"{limit / (NIS_DOF * values.size):.3g} (innovations larger than predicted)")


def crlb_z(J_final, J_true, crlb_sigma_J) -> np.ndarray:
    """(nJ,) J error in trial-matched Cramer-Rao sigmas (NaN where the bound is missing)."""
    sigma = np.asarray(crlb_sigma_J, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (np.asarray(J_final, float) - np.asarray(J_true, float)) / np.where(sigma > 0, sigma, np.nan)


def crlb5_verdict(J_final, J_true, crlb_sigma_J, J_names) -> Verdict:
    """``crlb5``: every |z| <= 5 (a missing bound fails, with its reason)."""
    z = crlb_z(J_final, J_true, crlb_sigma_J)
    reasons = []
    for name, zc in zip(J_names, z):
        if not np.isfinite(zc):
            reasons.append(f"{name}: no finite Cramer-Rao bound for this geometry")
        elif abs(zc) > CRLB_SIGMAS:
            reasons.append(f"{name} off by {abs(zc):.3g} Cramer-Rao sigmas (limit {CRLB_SIGMAS:g})")
    return Verdict(not reasons, "; ".join(reasons))


def judge(*, J_names, J_final, J_true, sigma_J_final, crlb_sigma_J, err, P_diag, nees, nis, spec) -> dict:
    """Every criterion's :class:`Verdict` for one trial.

    Parameters
    ----------
    J_names : coefficient names;  J_final, J_true, sigma_J_final, crlb_sigma_J : (nJ,)
    err, P_diag : (K+1, 12) estimate minus truth and fused variances, step 0 first
    nees : (K+1,) fused NEES;  nis : (K,) NIS of steps 1..K
    spec : :class:`liaison.scenario.ConvergenceSpec`

    Returns
    -------
    dict mapping each name of :data:`CRITERIA` to its Verdict
    """
    window = steady_window(len(nees) - 1, spec.window_fraction)
    v = {
        "rule": rule_verdict(J_final, J_true, sigma_J_final, J_names, err[window], P_diag[window], spec),
        "paper_3sigma": paper_3sigma_verdict(err[window], P_diag[window]),
        "nees": nees_verdict(nees[window]),
        "nis": nis_verdict(np.asarray(nis, float)[window.start - 1:window.stop - 1]),
        "crlb5": crlb5_verdict(J_final, J_true, crlb_sigma_J, J_names),
    }
    failed = [f"{name}: {v[name].reason}" for name in ("nees", "crlb5") if not v[name].passed]
    v["converged"] = Verdict(not failed, "; ".join(failed))
    return v


# --- campaign figures ---------------------------------------------------------------

def wilson_interval(successes: int, n: int, probability: float = INTERVAL_PROBABILITY) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (two-sided, ``probability``)."""
    if n <= 0:
        return 0.0, 1.0
    zq = distributions.norm_ppf(0.5 + probability / 2.0)
    p = successes / n
    denom = 1.0 + zq * zq / n
    centre = (p + zq * zq / (2 * n)) / denom
    half = zq * np.sqrt(p * (1 - p) / n + zq * zq / (4 * n * n)) / denom
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def criteria_summary(verdicts: list[dict], indices: list[int]) -> dict:
    """``summary.criteria``: per criterion ``rate``, ``ci_low``, ``ci_high``, ``outliers``.

    verdicts : per trial, a dict name -> Verdict (as :func:`judge`);  indices : trial indices
    """
    out = {}
    for name in CRITERIA:
        # (a trial stored before a criterion existed has no verdict on it: the rate is over
        # the trials that have one, and a criterion none has is left out)
        judged = [(i, bool(v[name].passed)) for i, v in zip(indices, verdicts) if name in v]
        if not judged and verdicts:
            continue
        n, passes = len(judged), sum(ok for _, ok in judged)
        lo, hi = wilson_interval(passes, n)
        out[name] = {"rate": passes / n if n else 0.0, "ci_low": lo, "ci_high": hi,
                     "outliers": [i for i, ok in judged if not ok]}
        if n < len(verdicts):
            out[name]["judged"] = n
    return out


def _rms(z) -> float | None:
    z = np.asarray(z, float)
    z = z[np.isfinite(z)]
    return float(np.sqrt(np.mean(z * z))) if z.size else None


def efficiency(J_names, z: np.ndarray, converged) -> dict:
    """``summary.efficiency``: per coefficient the RMS of z over all trials, the converged
    ones and the non-catastrophic ones, and the count of catastrophic trials.

    z : (n, nJ) trial-matched errors (:func:`crlb_z`);  converged : (n,) bool
    """
    z = np.asarray(z, float).reshape(len(converged), len(J_names))
    converged = np.asarray(converged, bool)
    catastrophic = ~np.all(np.abs(z) <= CATASTROPHIC_Z, axis=1)  # NaN counts as catastrophic
    return {name: {"all": _rms(z[:, c]), "converged": _rms(z[converged, c]),
                   "without_catastrophic": _rms(z[~catastrophic, c]), "catastrophic": int(catastrophic.sum())}
            for c, name in enumerate(J_names)}
