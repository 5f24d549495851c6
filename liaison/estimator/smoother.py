"""The ground stage: a batch least-squares fit of (x0, J) over the whole pass.

Started from the onboard filter's answer (:func:`liaison.smoother.fit_pass`: Levenberg-
Marquardt with the variational equations, re-started by arc continuation when its fit fails
its chi-square test). Its J becomes the pipeline's answer only when a fit passes that test:
a fit that fails it has not found the minimum the data support, and the filter's own answer
stands (docs/method.md, "Batch smoother").

A degree-N set (``estimator.estimate_degree``) has further starts that read no onboard state:
the arc continuation from the prior itself (the filter's initial estimate x0 and the step-0 J,
the grid's uniform mean and the power-law priors' means; :func:`liaison.smoother.fit_from_prior`),
over the eighths of the pass always, and over arcs of 5 steps when no fit has passed yet; the
fit of lowest chi-square is the answer, tested as before. On seed 43 of ``vesta-degree4`` the
four refused trials (2, 22, 32, 33) were those whose onboard filter had diverged (156-975 bound
sigmas off) and a fit started from it did not come back; from the prior, all four pass
(docs/method.md, "A degree-N estimated set"). The presets' sets are not degree sets, so their
smoother is unchanged. Units: km, s.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from liaison import shfield, smoother
from liaison.estimator.checks import off_grid_priors, rotation
from liaison.estimator.results import Series, StageResult, frozen
from liaison.estimator.settings import FilterConfig

LOWER_BY = 1e-6  # a start from the prior replaces the answer when its chi-square is lower by this fraction
# (the same minimum found twice differs at round-off; the record then names the filter's start)


def run(series: Series, filter_x, J_onboard, J_names, config: FilterConfig,
        should_stop=None) -> tuple[StageResult, bool, smoother.PassFit]:
    """The smoother's stage result, whether its answer replaces the filter's, and the fit
    itself (its x0 and covariance: the repair's least-determined directions).

    filter_x : (K + 1, 12) the filter's fused states at t0 and every step (the fit's start);
    J_onboard : (nJ,) the filter's final J;  should_stop : polled before each iteration of each
    fit (True raises :class:`liaison.errors.Cancelled`). Levenberg-Marquardt only accepts steps
    that lower the cost, so a fit is never worse in chi-square than the start it came from.
    A degree set's record also has ``from_prior``: which continuation from the prior gave the
    answer ("eighths", "fine") or None (the filter-started fit's)."""
    dts = np.diff(np.concatenate([[series.t0], series.times]))
    found = smoother.fit_pass(series.z, dts, series.x0, series.P0, filter_x, J_onboard, J_names, config.fixed,
                              config.mu, config.radius, config.R, config.substeps, config.smoother_alpha,
                              priors=off_grid_priors(config), rotation=rotation(series.t0, config),
                              should_stop=should_stop)
    extra = {}
    if shfield.is_degree_set(J_names):
        found, extra["from_prior"] = prior_starts(found, series, dts, J_names, config, should_stop)
    fit = found.fit
    result = StageResult(fit.J.copy(), fit.sigma_J.copy(), series.K,
                         frozen({"chi2": fit.cost, "chi2_limit": found.limit, "accepted": found.accepted,
                                 "starts": found.starts, **extra}))
    adopted = bool(found.accepted and np.all(np.isfinite(fit.J)) and np.all(np.isfinite(fit.sigma_J)))
    return result, adopted, found


def initial_J(config: FilterConfig) -> np.ndarray:
    """(nJ,) the step-0 J: the initial grid's uniform mean, the off-grid coefficients at their
    prior means (as the pipeline's history records step 0)."""
    grid = config.grid
    w = np.full(grid.size, 1.0 / grid.size)
    J0 = w @ grid.values
    return np.asarray(config.with_priors(J0, np.sqrt(w @ (grid.values - J0) ** 2))[0], float)


def prior_starts(found: smoother.PassFit, series: Series, dts, J_names, config: FilterConfig,
                 should_stop=None) -> tuple[smoother.PassFit, str | None]:
    """``found`` with the continuations from the prior as further starts: the eighths of the
    pass (:func:`liaison.smoother.continuation_arcs`), then, when no fit passes yet, arcs of
    :data:`liaison.smoother.PRIOR_ARC_STEPS` steps (:func:`liaison.smoother.prior_arcs`). Each
    becomes the answer when its chi-square is lower (tested against ``found.limit``); a start
    whose normal equations are singular is tried, not kept. Returns (found, the label of the
    start that gave the answer, or None)."""
    K, label = series.K, None
    for name, arcs in (("eighths", smoother.continuation_arcs(K)), ("fine", smoother.prior_arcs(K))):
        if name == "fine" and found.accepted:
            break
        found = replace(found, starts=found.starts + 1)
        try:
            fit = smoother.fit_from_prior(series.z, dts, series.x0, series.P0, initial_J(config), J_names,
                                          config.fixed, config.mu, config.radius, config.R, config.substeps, arcs,
                                          priors=off_grid_priors(config), rotation=rotation(series.t0, config),
                                          should_stop=should_stop)
        except np.linalg.LinAlgError:
            continue
        if np.isfinite(fit.cost) and not fit.cost >= found.fit.cost - LOWER_BY * abs(found.fit.cost):
            found = replace(found, fit=fit, accepted=bool(config.smoother_alpha <= 0 or fit.cost <= found.limit))
            label = name
    return found, label
