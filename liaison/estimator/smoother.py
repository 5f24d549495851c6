"""The ground stage: a batch least-squares fit of (x0, J) over the whole pass.

Started from the onboard filter's answer (:func:`liaison.smoother.fit_pass`: Levenberg-
Marquardt with the variational equations, re-started by arc continuation when its fit fails
its chi-square test). Its J becomes the pipeline's answer only when a fit passes that test:
a fit that fails it has not found the minimum the data support, and the filter's own answer
stands (docs/method.md, "Batch smoother"). Units: km, s.
"""

from __future__ import annotations

import numpy as np

from liaison import smoother
from liaison.estimator.checks import off_grid_priors, rotation
from liaison.estimator.results import Series, StageResult, frozen
from liaison.estimator.settings import FilterConfig


def run(series: Series, filter_x, J_onboard, J_names, config: FilterConfig,
        should_stop=None) -> tuple[StageResult, bool, smoother.PassFit]:
    """The smoother's stage result, whether its answer replaces the filter's, and the fit
    itself (its x0 and covariance: the repair's least-determined directions).

    filter_x : (K + 1, 12) the filter's fused states at t0 and every step (the fit's start);
    J_onboard : (nJ,) the filter's final J;  should_stop : polled before each iteration of each
    fit (True raises :class:`liaison.errors.Cancelled`). Levenberg-Marquardt only accepts steps
    that lower the cost, so a fit is never worse in chi-square than the start it came from."""
    dts = np.diff(np.concatenate([[series.t0], series.times]))
    found = smoother.fit_pass(series.z, dts, series.x0, series.P0, filter_x, J_onboard, J_names, config.fixed,
                              config.mu, config.radius, config.R, config.substeps, config.smoother_alpha,
                              priors=off_grid_priors(config), rotation=rotation(series.t0, config),
                              should_stop=should_stop)
    fit = found.fit
    result = StageResult(fit.J.copy(), fit.sigma_J.copy(), series.K,
                         frozen({"chi2": fit.cost, "chi2_limit": found.limit, "accepted": found.accepted,
                                 "starts": found.starts}))
    adopted = bool(found.accepted and np.all(np.isfinite(fit.J)) and np.all(np.isfinite(fit.sigma_J)))
    return result, adopted, found
