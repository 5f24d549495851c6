"""The repair (issue 25, item 2): a wider search for the ground fit when the self-check flags a trial.

``estimator.repair`` "wider-fit". When :func:`liaison.selfcheck.self_check` does not call the
pipeline's answer ok, the batch fit of (x0, J) over the whole pass
(:func:`liaison.smoother.smooth`, the smoother's own cost, prior and chi-square limit) is
started again from more places than the smoother's two (the filter's answer and the arc
continuation from it):

``hypothesis i``
    each of the bank's surviving hypotheses (weight at least :data:`HYPOTHESIS_MIN_WEIGHT`,
    the :data:`MAX_HYPOTHESES` heaviest) at the hand-over (or at the end, without one): its
    own state and its grid J, propagated back and fitted by arc continuation from that step
    (:func:`liaison.smoother.fit_from_state`);
``component i``
    each component of the augmented filter's Gaussian mixture at the end (when it is one of
    several components), its Cartesian mean, fitted likewise from the last step;
``last batch fit``
    the last batch fit that passed its test (a pass check's, the batch start's), fitted
    straight from its (x0, J);
``direction i+`` / ``direction i-``
    the smoother's fit moved by +-:data:`DIRECTION_STEP` sigmas along each of the
    :data:`DIRECTIONS` least-determined directions of its normal matrix (the largest
    eigenvalues of its covariance in correlation form), fitted straight from there.

The repaired answer is the fit of lowest chi-square among these. It is adopted (it becomes
``J_final``, ``sigma_J_final``) only when it passes the re-check, which reads no truth:

* its chi-square passes the smoother's own test (``estimator.smoother_test_alpha``);
* its residuals over the steady window pass the self-check's NIS test (the post-fit
  r_k^T R^-1 r_k in :func:`liaison.selfcheck.nis_ratio`);
* no other start's fit that also passes the chi-square test lies more than
  :data:`liaison.selfcheck.STAGE_GAP_LIMIT` combined sigmas away in some coefficient (two
  minima the data cannot tell apart: "ambiguous").

Otherwise the trial keeps its answer, its verdict and ``sigma_J_checked``. The outcome is a
record (:meth:`Repair.to_json`): the starts tried, the fit chosen and which start gave it
(``repaired_by``), its test, the new verdict. Units: km, s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from liaison import selfcheck, smoother
from liaison.estimator.checks import off_grid_priors, rotation
from liaison.estimator.gaussian import cartesian
from liaison.estimator.mixture import Mixture
from liaison.estimator.results import Series
from liaison.estimator.settings import FilterConfig

HYPOTHESIS_MIN_WEIGHT = 1e-3  # a bank hypothesis below this weight has not survived
MAX_HYPOTHESES = 5  # the heaviest surviving hypotheses started from
DIRECTIONS = 2  # least-determined directions of the fit's normal matrix
DIRECTION_STEP = 3.0  # sigmas along each, both ways
OUTCOMES = ("repaired", "no-passing-fit", "residuals", "ambiguous")


@dataclass(frozen=True)
class Candidate:
    """One start of the repair: ``label`` (e.g. "hypothesis 2"), and its fit (None: the start's
    normal equations were singular, or its fit is not finite)."""

    label: str
    fit: smoother.SmootherResult | None


@dataclass(frozen=True)
class Repair:
    """The repair of one flagged trial: ``first_verdict`` the self-check's; ``candidates`` every
    start; ``outcome`` one of :data:`OUTCOMES`; ``adopted`` whether its J replaced the answer;
    ``best`` the chosen candidate (None: no start gave a finite fit); ``limit`` the chi-square
    limit; ``residual_ratio`` its steady-window residual test (above 1 fails); ``reasons``."""

    first_verdict: str
    candidates: tuple
    outcome: str
    adopted: bool
    best: Candidate | None
    limit: float
    residual_ratio: float
    reasons: tuple = field(default_factory=tuple)

    @property
    def verdict(self) -> str:
        """The trial's verdict after the repair: "ok" when adopted, else the self-check's."""
        return selfcheck.Verdict.ok.value if self.adopted else self.first_verdict

    def to_json(self) -> dict:
        fit = None if self.best is None else self.best.fit
        f = selfcheck._finite
        return {"setting": "wider-fit", "tried": True, "first_verdict": self.first_verdict,
                "verdict": self.verdict, "outcome": self.outcome, "adopted": bool(self.adopted),
                "repaired_by": None if self.best is None else self.best.label,
                "starts": [c.label for c in self.candidates],
                "starts_chi2": [None if c.fit is None else f(c.fit.cost) for c in self.candidates],
                "passing": int(sum(c.fit is not None and c.fit.cost <= self.limit for c in self.candidates)),
                "chi2": None if fit is None else f(fit.cost), "chi2_limit": f(self.limit),
                "residual_nis_ratio": f(self.residual_ratio), "reasons": list(self.reasons),
                "J": None if fit is None else [f(v) for v in fit.J],
                "sigma_J": None if fit is None else [f(v) for v in fit.sigma_J]}


def not_tried(setting: str) -> dict:
    """The repair record of a trial the self-check called ok (or with the repair off)."""
    return {"setting": setting, "tried": False}


def _fit_args(series: Series, config: FilterConfig):
    dts = np.diff(np.concatenate([[series.t0], series.times]))
    common = dict(names=config.names, fixed=config.fixed, mu=config.mu, R=config.radius, R_meas=config.R,
                  substeps=config.substeps, priors=off_grid_priors(config), rotation=rotation(series.t0, config))
    return dts, common


def _finite_fit(fit) -> bool:
    return fit is not None and np.isfinite(fit.cost) and np.all(np.isfinite(fit.J)) and np.all(np.isfinite(fit.sigma_J))


def hypothesis_starts(banked, config: FilterConfig, K: int) -> list[tuple[str, np.ndarray, int, np.ndarray]]:
    """(label, x (12,), step, J (nJ,)) of the bank's surviving hypotheses, heaviest first:
    at the hand-over request when there is one, else the bank's last state."""
    if banked.request is not None:
        w, x, J_bank, k = banked.request.w, banked.request.x, banked.request.J_bank, banked.request.k
    else:
        st = banked.state
        w, x, J_bank, k = np.exp(st.log_w - np.logaddexp.reduce(st.log_w)), st.x, st.J_bank, K
    order = [i for i in np.argsort(-np.asarray(w)) if w[i] >= HYPOTHESIS_MIN_WEIGHT][:MAX_HYPOTHESES]
    out = []
    for i in order:
        J = np.concatenate([np.asarray(J_bank[i], float), np.asarray(config.prior_mean, float)])
        out.append((f"hypothesis {int(i)}", np.asarray(x[i], float), int(k), J))
    return out


def component_starts(onboard, config: FilterConfig) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(label, x_K (12,), J (nJ,)) of each component of the augmented filter's mixture at the
    end (none when it is one Gaussian: that is the smoother's own start)."""
    if onboard is None or not isinstance(onboard.handed, Mixture) or len(onboard.handed.components) < 2:
        return []
    out = []
    for i, comp in enumerate(onboard.handed.components):
        a, _ = cartesian(comp, config)
        out.append((f"component {i}", np.asarray(a[:12], float), np.asarray(a[12:], float)))
    return out


def direction_starts(fit: smoother.SmootherResult | None, count: int = DIRECTIONS,
                     step: float = DIRECTION_STEP) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(label, x0 (12,), J (nJ,)): the fit moved by +-``step`` sigmas along the ``count``
    least-determined directions of its normal matrix, the eigenvectors of largest eigenvalue
    of its covariance (12 + nJ, 12 + nJ) in correlation form (so units do not rank them)."""
    if fit is None or not np.all(np.isfinite(fit.cov)):
        return []
    s = np.sqrt(np.clip(np.diag(fit.cov), 0.0, None))
    if not np.all(s > 0):
        return []
    C = fit.cov / np.outer(s, s)
    lam, V = np.linalg.eigh(0.5 * (C + C.T))
    theta = np.concatenate([fit.x0, fit.J])
    out = []
    for j in range(1, min(count, lam.size) + 1):
        d = step * np.sqrt(max(lam[-j], 0.0)) * s * V[:, -j]
        for sign, tag in ((1.0, "+"), (-1.0, "-")):
            t = theta + sign * d
            out.append((f"direction {j}{tag}", t[:12], t[12:]))
    return out


def run(series: Series, config: FilterConfig, banked, onboard, smoothed, last_fit, first_verdict: str,
        should_stop=None) -> Repair:
    """The wider search for one flagged trial (see the module doc). Reads only the measurements
    and the stages' own states.

    banked : the bank's :class:`liaison.estimator.bank.Outcome`;  onboard : the augmented
    stage's Outcome (None without a hand-over);  smoothed : the smoother's
    :class:`liaison.smoother.PassFit` (None without the smoother);  last_fit : the last
    accepted batch fit's (x0, J) or None;  first_verdict : the self-check's verdict."""
    dts, common = _fit_args(series, config)
    K = series.K
    z, x0p, P0 = series.z, series.x0, series.P0
    limit = smoothed.limit if smoothed is not None else smoother.chi2_limit(
        K, len(config.names), config.smoother_alpha, len(common["priors"]))
    candidates = []

    def attempt(label, make):
        try:
            fit = make()
        except (np.linalg.LinAlgError, FloatingPointError, ValueError):
            fit = None
        candidates.append(Candidate(label, fit if _finite_fit(fit) else None))

    for label, x, k, J in hypothesis_starts(banked, config, K):
        attempt(label, lambda x=x, k=k, J=J: smoother.fit_from_state(z, dts, x0p, P0, x, k, J, **common,
                                                                    should_stop=should_stop))
    for label, x, J in component_starts(onboard, config):
        attempt(label, lambda x=x, J=J: smoother.fit_from_state(z, dts, x0p, P0, x, K, J, **common,
                                                               should_stop=should_stop))
    if last_fit is not None:
        attempt("last batch fit", lambda: smoother.smooth(z, dts, x0p, P0, last_fit[0], last_fit[1], **common,
                                                          should_stop=should_stop))
    for label, x0, J in direction_starts(None if smoothed is None else smoothed.fit):
        attempt(label, lambda x0=x0, J=J: smoother.smooth(z, dts, x0p, P0, x0, J, **common, should_stop=should_stop))
    return judge(tuple(candidates), limit, first_verdict, series, config, dts, common)


def judge(candidates: tuple, limit: float, first_verdict: str, series: Series, config: FilterConfig, dts,
          common) -> Repair:
    """The re-check of the best candidate (lowest chi-square; see the module doc)."""
    found = [c for c in candidates if c.fit is not None]
    if not found:
        return Repair(first_verdict, candidates, "no-passing-fit", False, None, limit, np.inf,
                      ("no start gave a finite fit",))
    best = min(found, key=lambda c: c.fit.cost)
    fit = best.fit
    chi2 = smoother.residual_chi2(fit, series.z, dts, common["names"], common["fixed"], common["mu"], common["R"],
                                  common["R_meas"], common["substeps"], common["rotation"])
    ratio = selfcheck.nis_ratio(chi2, config.check_window)
    if not fit.cost <= limit:
        return Repair(first_verdict, candidates, "no-passing-fit", False, best, limit, ratio,
                      (f"the best of {len(candidates)} starts ({best.label}) has chi-square {fit.cost:.6g} "
                       f"against a limit of {limit:.6g}",))
    if not ratio <= 1.0:
        return Repair(first_verdict, candidates, "residuals", False, best, limit, ratio,
                      (f"the fit's steady-window residuals are {ratio:.3g} times their chi-square limit",))
    for other in found:
        if other is best or not other.fit.cost <= limit:
            continue
        gap = np.max(np.abs(other.fit.J - fit.J) / np.sqrt(other.fit.sigma_J ** 2 + fit.sigma_J ** 2))
        if not gap <= selfcheck.STAGE_GAP_LIMIT:
            return Repair(first_verdict, candidates, "ambiguous", False, best, limit, ratio,
                          (f"{best.label} and {other.label} both pass the chi-square test and differ by "
                           f"{gap:.3g} combined sigmas",))
    return Repair(first_verdict, candidates, "repaired", True, best, limit, ratio,
                  (f"{best.label}: chi-square {fit.cost:.6g} within {limit:.6g}",))
