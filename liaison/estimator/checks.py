"""Batch fits of (x0, J) to the measurements so far, and the checks built on them.

A batch fit (:func:`batch_fit`) is what the filter knows at step k without its recursion:
it starts the augmented filter after a full orbit (the hand-over's batch start), and, once
per pass, tests the filter against the data (:func:`pass_check`, and in the bank stage
:func:`bank_check`; docs/method.md, "Batch start", "Pass check", "Warm start and bank
check"). Units: km, s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liaison import smoother, variational
from liaison.estimator.gaussian import as_handed, finite, squared_distance
from liaison.estimator.results import BatchFit, Series
from liaison.estimator.settings import FilterConfig
from liaison.orbits import orbital_period

@dataclass(frozen=True)
class FitOutcome:
    """A batch fit to measurements 1..k: its ``record``; ``start``, the augmented Gaussian
    (a (12 + nJ,), P) at step k in Cartesian coordinates when it passed its test, else None;
    ``fit``, its (x0 (12,), J (nJ,)) when it passed (the next check's warm start)."""

    record: BatchFit
    start: tuple | None = None
    fit: tuple | None = None


def off_grid_priors(config: FilterConfig) -> dict:
    """{name: (mean, sigma)}: the Gaussian priors of the off-grid coefficients (the batch fits')."""
    return dict(zip(config.off_grid, zip(config.prior_mean, config.prior_sigma)))


def rotation(t0, config: FilterConfig):
    """The batch fits' ``rotation``: None for a body that does not turn, else (t0 s, omega rad/s, W0 rad)."""
    return (float(t0), config.omega, config.W0) if config.omega != 0.0 else None


def batch_fit(series: Series, k, J_start, filter_x, config: FilterConfig, warm_starts=(),
              should_stop=None) -> FitOutcome:
    """The augmented state at step k from a batch least-squares fit of (x0, J) to measurements 1..k.

    The fit (:func:`liaison.smoother.fit_pass`, started from the filter's states so far and
    the bank's J) has the filter's own prior (x0, P0) and, for each grid coefficient, the
    mean and spread of a uniform density over the initial grid's span (the bank's prior;
    an off-grid coefficient keeps its own prior). It is what the filter knows at step k,
    with no recursive update at a close pass and no double count of the bank's J. Its
    covariance is the inverse Gauss-Newton information, carried to step k by the
    variational sensitivities: P_k = M cov M^T with M = [[dx_k/d(x0, J)], [0, I]]. The
    outcome has no start when the fit fails its chi-square test at ``handover.fit_test_alpha`` or
    is not finite.

    filter_x : (k + 1, 12) the filter's states at t0 and steps 1..k (the fit's start);
    J_start : (nJ,);  warm_starts : further (x0, J) starts of the fit (:func:`liaison.smoother.fit_pass`);
    should_stop : polled before each iteration of the fit (:class:`liaison.errors.Cancelled`).
    """
    times, z, x0, P0, t0 = series.times, series.z, series.x0, series.P0, series.t0
    dts = np.diff(np.concatenate([[t0], times[:k]]))
    priors = off_grid_priors(config)
    for name, axis in zip(config.grid.names, config.grid.axes):
        span = float(np.ptp(axis))
        mean = 0.5 * float(axis.min() + axis.max())
        priors[name] = (mean, span / np.sqrt(12.0) if span > 0 else abs(mean))
    try:
        found = smoother.fit_pass(z[:k], dts, x0, P0, filter_x, J_start, config.names, config.fixed, config.mu,
                                  config.radius, config.R, config.substeps, config.handover.fit_test_alpha, priors=priors,
                                  rotation=rotation(t0, config), warm_starts=warm_starts, should_stop=should_stop,
                                  keep_arc=True)
    except np.linalg.LinAlgError:
        return FitOutcome(BatchFit(k, float("nan"), False))
    fit = found.fit
    accepted = bool(found.accepted and finite(fit.J, fit.cov))
    record = BatchFit(k, float(fit.cost), accepted)
    if not accepted:
        return FitOutcome(record)
    if fit.arc is not None and fit.arc.same(dts, t0, config.omega, config.W0):  # the fit's own last integration
        X, D = fit.arc.X, fit.arc.D
    else:
        X, D = variational.trajectory_sensitivities(fit.x0, fit.J, config.names, config.fixed, dts, config.mu,
                                                    config.radius, config.substeps, t0=t0, omega=config.omega,
                                                    W0=config.W0)
    n = 12 + fit.J.size
    M = np.eye(n)
    M[:12] = D[-1]
    P = M @ fit.cov @ M.T
    return FitOutcome(record, (np.concatenate([X[-1], fit.J]), 0.5 * (P + P.T)), (fit.x0, fit.J))


def warm_starts(last_fit, config: FilterConfig) -> tuple:
    """The checks' warm starts (``experimental.pass_check_warm_start``): the last accepted batch
    fit's (x0, J), when there is one (docs/method.md, "Warm start and bank check")."""
    return (last_fit,) if config.experimental.pass_check_warm_start and last_fit is not None else ()


def periods_spanned(duration, x0, mu) -> float:
    """How many orbital periods of spacecraft 1 ``duration`` (s) spans, the period from the
    filter's own initial estimate x0 (12,) by vis-viva (0 for an unbound estimate). The batch
    start waits for a full period (``handover.start.min_periods``, 1): over a shorter arc the
    posterior of an orbit fit is curved, the short-arc problem of orbit determination, and a
    Gauss-Newton covariance misrepresents it (docs/method.md, "Batch start")."""
    r, v2 = np.linalg.norm(x0[0:3]), float(x0[3:6] @ x0[3:6])
    inverse_a = 2.0 / r - v2 / mu
    return float(duration / orbital_period(mu, 1.0 / inverse_a)) if inverse_a > 0 else 0.0


def batch_arc_ready(series: Series, k, config: FilterConfig) -> bool:
    """Whether a batch fit may start the augmented filter at step k: ``handover.start`` is
    "batch" and measurements 1..k span its ``min_periods`` orbits (:func:`periods_spanned`)."""
    start = config.handover.start
    return (start.kind == "batch"
            and periods_spanned(series.times[k - 1] - series.t0, series.x0, config.mu) >= start.min_periods)


def past_farthest_range(z, k) -> bool:
    """Whether measurement k is the first past a farthest range between two passes: the
    measured range-rate turned from positive to negative between measurements k - 1 and k.
    z : (K, 2)."""
    return k >= 2 and z[k - 2, 1] > 0.0 >= z[k - 1, 1]


@dataclass(frozen=True)
class CheckOutcome:
    """The pass check at step k: the filter (``handed``, replaced by the fit's Gaussian when
    ``reset``), its Cartesian moments a_c (n,), P_c (n, n), and the fit it was tested against."""

    handed: object
    a_c: np.ndarray
    P_c: np.ndarray
    reset: bool
    fit: FitOutcome


def pass_check(series: Series, k, handed, a_c, P_c, aug, filter_x, config: FilterConfig, last_fit,
               should_stop=None) -> CheckOutcome:
    """The augmented filter's divergence check, once per pass (``handover.pass_check``).

    Near a close pass the posterior over the relative state can have two modes: on
    vesta-j2 seed-1 trial 292 the batch cost over measurements 1..31 has minima 3.2 apart
    in chi-square and 22 km apart in relative position at step 31, each about 0.8 km wide,
    and the filter followed the wrong one. The data of a later pass tell them apart (at
    step 52 the wrong minimum's chi-square, 181, fails the test; the right one's is 105).
    So once per pass, at the farthest range between two passes (where the far measurements
    since the last pass have made the posterior most nearly Gaussian), the filter's state is
    compared with the batch fit to measurements 1..k (:func:`batch_fit`, started from the
    filter's own states, with the arc-continuation re-start when that fit fails its
    chi-square test; unlike the batch start it does not wait for a full orbit). When the fit
    passes its test and the filter's mean lies beyond the chi-square limit at
    ``handover.check_alpha`` (12 + nJ dof) from the fit's in the filter's own covariance, the
    filter is re-started from the fit. With ``experimental.pass_check_warm_start`` the fit is
    also started from the last accepted fit's (x0, J) (:func:`warm_starts`). With
    ``handover.passes.weights`` "innovation-fit" the augmented stage does not call it on a mixture of several
    components: the check re-starts a one-Gaussian filter that lost its mode, a mixture
    carries its modes, and the fit is one minimum, which can be the wrong one.

    handed : the filter (a ``handed`` tuple or a mixture);  a_c, P_c : its Cartesian moments
    at step k;  aug : its AugmentedConfig;  filter_x : (k, 12) the recorded states at t0 and
    steps 1..k - 1;  last_fit : the last accepted fit's (x0, J), or None."""
    filter_x = np.concatenate([filter_x, a_c[None, :12]])
    found = batch_fit(series, k, a_c[12:], filter_x, config, warm_starts(last_fit, config), should_stop)
    if found.start is None:
        return CheckOutcome(handed, a_c, P_c, False, found)
    a_b, P_b = found.start
    if squared_distance(a_c - a_b, P_c) <= smoother.chi2_isf(config.handover.check_alpha, a_c.size):
        return CheckOutcome(handed, a_c, P_c, False, found)
    return CheckOutcome(as_handed(a_b, P_b, aug, config), a_b, P_b, True, found)


def bank_check(series: Series, k, x_f, P_f, J_f, filter_x, config: FilterConfig, last_fit, should_stop=None):
    """The pass check in the bank stage (``experimental.bank_check``): at the first step past a
    farthest range, once the measurements span ``handover.start.min_periods`` orbits, the bank's fused
    state x_f (12,) is tested against the batch fit of measurements 1..k (started from the
    fused states so far, filter_x (k + 1, 12), and J_f, with the pass check's warm start).

    Returns None when no fit was tried, else (the fit's :class:`FitOutcome`, diverged): the
    bank has diverged when the fit passes its test and x_f lies beyond the chi-square limit
    at ``handover.check_alpha`` (12 dof) from it in the bank's own fused covariance P_f (12, 12);
    it then hands over at once, from the fit. On vesta-j2j3 seed-1 trial 293 the bank's NEES
    was about 9000 over steps 60-146, until a hand-over at step 147 whose batch start agreed
    with a fit started from the truth."""
    if not (past_farthest_range(series.z, k) and batch_arc_ready(series, k, config)):
        return None
    found = batch_fit(series, k, J_f, filter_x, config, warm_starts(last_fit, config), should_stop)
    diverged = (found.start is not None
                and squared_distance(x_f - found.start[0][:12], P_f) > smoother.chi2_isf(config.handover.check_alpha, 12))
    return found, diverged
