"""The hand-over: when the bank gives way to the augmented filter, and how that filter starts.

When (:func:`due`, :func:`before_pass`): once the bank has localised every coefficient to
``handover.sigma_rel`` of its value, or just before a pass too curved for the bank
(``handover.passes.bank_hands_over``), or when the bank check finds the bank diverged
(:func:`liaison.estimator.checks.bank_check`). How (:func:`start`): from a batch fit of
(x0, J) to the measurements so far once they span a full orbit (``handover.start`` "batch"), else
from the bank's weights (:func:`initial_augmented`), and, with coefficients off the grid
(or ``experimental.restart_t0``), re-run from t0 over the stored measurements
(:func:`replay_from_t0`). Units: km, s; J dimensionless.

Initialisation from the bank (:func:`initial_augmented`): the MMSE state and the
weighted covariance of J, with the cross-covariance from the bank's x(J) relation
``x ~ x_mmse + (J - J_mmse) G`` (:func:`liaison.mmae.conditional_states` fits G):

    P_JJ = C_J (floored, see below),   P_xJ = G^T P_JJ,
    P_xx = P_within + R_res + G^T P_JJ G,

where P_within is the weighted mean of the bank's covariances and R_res the weighted
spread of the residuals ``dx - G dJ``. The block matrix is positive definite by
construction. The spread of J is floored at the grid's local spacing at the winning
node (the bank cannot resolve J below its spacing, and its weighted spread goes to 0
when the weights collapse), then multiplied by ``inflation``. Coefficients that are not
on the grid join the state after the grid's with their prior mean and sigma,
uncorrelated (:func:`with_off_grid_priors`). A degree-N set (``estimator.estimate_degree``)
is then put in its canonical order, the grid's J_n becoming Cbar_n0
(:meth:`liaison.shfield.SHModel.to_state`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liaison import mmae, smoother, variational
from liaison.estimator import checks, gaussian, mixture
from liaison.estimator.results import ProcessNoise, Series, frozen
from liaison.estimator.settings import FilterConfig

def due(rule, grid: mmae.Grid, w, J_mmse, sigma_J, n_refinements: int) -> bool:
    """Whether the bank has localised J enough to hand over (never uses the truth).

    ``rule`` is a :class:`liaison.scenario.HandoverSpec`: after at least
    ``min_refinements`` refinements, hand over when every coefficient's in-flight
    sigma_J (the bank's weighted spread, floored at the grid's local spacing at the
    winning node) is at most ``sigma_rel`` of |J_mmse|.
    """
    if n_refinements < rule.min_refinements:
        return False
    best = np.unravel_index(int(np.argmax(w)), tuple(ax.size for ax in grid.axes))
    for c, ax in enumerate(grid.axes):
        in_flight = max(float(sigma_J[c]), mmae.local_spacing(ax, best[c]))
        if not in_flight <= rule.sigma_rel * abs(float(J_mmse[c])):
            return False
    return True

def initial_augmented(w, x_bank, P_bank, J_bank, grid: mmae.Grid, inflation: float = 1.0):
    """Augmented mean and covariance from the bank (module docstring).

    Parameters
    ----------
    w : (N,) weights;  x_bank : (N, 12);  P_bank : (N, 12, 12);  J_bank : (N, nJ)
    grid : the bank's grid (for the local-spacing floor);  inflation : factor on sigma_J

    Returns
    -------
    a : (12 + nJ,), P : (12 + nJ, 12 + nJ), sigma_J : (nJ,) the floored spread used
    """
    x_m, J_m = w @ x_bank, w @ J_bank
    dJ = J_bank - J_m
    C_J = np.einsum("n,ni,nj->ij", w, dJ, dJ)
    sigma = np.sqrt(np.clip(np.diag(C_J), 0.0, None))
    best = np.unravel_index(int(np.argmax(w)), tuple(ax.size for ax in grid.axes))
    floor = np.array([mmae.local_spacing(ax, best[c]) for c, ax in enumerate(grid.axes)])
    target = inflation * np.maximum(sigma, floor)
    scale = np.where(sigma > 0, target / np.where(sigma > 0, sigma, 1.0), 0.0)
    C_J = C_J * np.outer(scale, scale) + np.diag(np.where(sigma > 0, 0.0, target ** 2))
    _, G = mmae.conditional_states(x_bank, J_bank, J_bank, x_m, J_m)  # (nJ, 12)
    resid = (x_bank - x_m) - dJ @ G
    P_xx = np.einsum("n,nij->ij", w, P_bank) + np.einsum("n,ni,nj->ij", w, resid, resid) + G.T @ C_J @ G
    P_xJ = G.T @ C_J
    P = np.block([[P_xx, P_xJ], [P_xJ.T, C_J]])
    return np.concatenate([x_m, J_m]), 0.5 * (P + P.T), target

def with_off_grid_priors(a, P, mean, sigma):
    """The hand-over state extended by coefficients that were not on the grid.

    a : (12 + nG,);  P : (12 + nG, 12 + nG);  mean, sigma : (nE,) their priors.
    Returns a (12 + nG + nE,) and P with the new block diag(sigma^2), uncorrelated.
    """
    mean, sigma = np.asarray(mean, float), np.asarray(sigma, float)
    if mean.size == 0:
        return a, P
    n = a.size
    out = np.zeros((n + mean.size, n + mean.size))
    out[:n, :n] = P
    out[n:, n:] = np.diag(sigma ** 2)
    return np.concatenate([a, mean]), out

def considered_prior(H, R_inv, P0, P_grid, P_off):
    """The prior of [grid coefficients, off-grid ones] for a filter restarted at t0, when the
    grid's came from a bank that held the off-grid ones at their prior mean.

    Such a bank is a consider filter: its grid estimate absorbs the off-grid coefficients'
    error, to first order J_hat - J = B (C - C_mean) + noise, with B the batch least-squares
    map of the same data (Schmidt's consider analysis; Tapley, Schutz & Born, "Statistical
    Orbit Determination", sec. 6.3): over theta = [x0, J] with the P0 prior on x0,
    B = F^-1 H_theta^T W H_C, F = H_theta^T W H_theta + blkdiag(P0^-1, 0). So the joint
    prior is [[P_grid + B_J P_off B_J^T, -B_J P_off], [-P_off B_J^T, P_off]]: the grid's
    variance grows by what the off-grid uncertainty can shift it, and the two are
    correlated along the direction the data cannot separate. It is positive definite
    whenever P_grid and P_off are.

    H : (k, 2, 12 + nG + nE) sensitivities of the first k measurements to [x0, J_grid, J_off]
    R_inv : (2,) inverse measurement variances;  P0 : (12, 12);  P_grid : (nG, nG) the bank's
    (inflated) covariance;  P_off : (nE, nE) the off-grid priors'

    Returns (nG + nE, nG + nE).
    """
    nG = P_grid.shape[0]
    n_theta = 12 + nG
    Ht, Hc = H[..., :n_theta], H[..., n_theta:]
    F = np.einsum("kai,a,kaj->ij", Ht, R_inv, Ht)
    F[:12, :12] += np.linalg.inv(P0)
    cross = np.einsum("kai,a,kaj->ij", Ht, R_inv, Hc)
    B = np.linalg.lstsq(F, cross, rcond=None)[0][12:]  # (nG, nE): the grid rows
    top = P_grid + B @ P_off @ B.T
    side = -B @ P_off
    out = np.block([[top, side], [side.T, P_off]])
    return 0.5 * (out + out.T)


def before_pass(x_f, P_f, z_next, config: FilterConfig) -> bool:
    """Whether the bank hands over before the next measurement z_next (2,), because its range
    is too curved over the bank's fused Gaussian x_f (12,), P_f (12, 12) for one Gaussian
    (``handover.passes.bank_hands_over``): the augmented filter can be split there
    (:func:`liaison.estimator.mixture.split_components`), the bank cannot."""
    return mixture.split_pass_ahead(x_f, P_f, z_next, config)


@dataclass(frozen=True)
class Request:
    """The bank's hand-over at step k: its weights w (N,), states x (N, 12), covariances
    P (N, 12, 12), grid values J_bank (N, nG) and grid; ``checked``: the bank check's fit,
    when it found the bank diverged (the augmented filter starts from it); ``reason``:
    "localised", "before a pass" or "bank check"."""

    k: int
    w: np.ndarray
    x: np.ndarray
    P: np.ndarray
    J_bank: np.ndarray
    grid: mmae.Grid
    reason: str
    checked: checks.FitOutcome | None = None


@dataclass(frozen=True)
class Start:
    """How the augmented filter starts: ``handed`` (a ``handed`` tuple, see
    :mod:`liaison.estimator.gaussian`), the bank stage's diagnostics of it (the batch start's
    chi-square and verdict, the restart's distance), the batch fits tried, the last accepted
    fit's (x0, J), and the covariance repairs of a re-run from t0."""

    handed: tuple
    diagnostics: dict
    fits: tuple = ()
    last_fit: tuple | None = None
    repairs: int = 0


def start(request: Request, series: Series, filter_x, config: FilterConfig, last_fit=None, should_stop=None) -> Start:
    """Start the augmented filter at step k from the bank's request.

    filter_x : (k + 1, 12) the fused states at t0 and steps 1..k (the batch fit's start).
    From the bank check's fit when it found the bank diverged; else from a batch fit once
    the measurements span ``handover.start.min_periods`` orbits (:func:`checks.batch_fit`);
    else, with off-grid coefficients, re-run from t0 (:func:`replay_from_t0`); else, with
    ``experimental.restart_t0``, re-run from t0 and kept when it agrees with the bank's state
    (:func:`restart_distance`); else from the bank's weights."""
    rule, k = config.handover, request.k
    aug = gaussian.aug_config(config, rule)
    if request.checked is not None:
        fit = request.checked
        return Start(gaussian.as_handed(*fit.start, aug, config),
                     frozen({"batch_chi2": fit.record.chi2, "batch_accepted": True, "diverged": True}),
                     last_fit=last_fit)
    a, P, _ = initial_augmented(request.w, request.x, request.P, request.J_bank, request.grid, rule.inflation)
    a, P = with_off_grid_priors(a, P, config.prior_mean, config.prior_sigma)
    if config.sh is not None:  # a degree-N set: [J2, J3, the others] -> the set's order, J_n as Cbar_n0
        a, P = config.sh.to_state(a, P)
    diagnostics, fits = {}, ()
    if checks.batch_arc_ready(series, k, config):
        found = checks.batch_fit(series, k, a[12:], filter_x, config, should_stop=should_stop)
        fits, last_fit = (found.record,), found.fit or last_fit
        diagnostics.update(batch_chi2=found.record.chi2, batch_accepted=found.start is not None)
        if found.start is not None:
            return Start(gaussian.as_handed(*found.start, aug, config), frozen(diagnostics), fits, last_fit)
    if config.off_grid:
        handed, repairs = replay_from_t0(series, k, a, P, config)
        return Start(handed, frozen(diagnostics), fits, last_fit, repairs)
    if config.experimental.restart_t0:
        handed, repairs = replay_from_t0(series, k, a, P, config)
        distance = restart_distance(handed, a, P, config)
        diagnostics["restart_distance"] = distance
        if distance <= smoother.chi2_isf(config.experimental.restart_test_alpha, a.size):
            return Start(handed, frozen(diagnostics), fits, last_fit, repairs)
        return Start(gaussian.as_handed(a, P, aug, config), frozen(diagnostics), fits, last_fit, repairs)
    return Start(gaussian.as_handed(a, P, aug, config), frozen(diagnostics), fits, last_fit)


def replay_from_t0(series: Series, k, a, P, config: FilterConfig):
    """The augmented filter restarted at t0 and run over measurements 1..k (unrecorded).

    Used when coefficients off the grid join at the hand-over. The bank ran with them at
    their prior mean, so its states carry the error of that mismatch, uncorrelated with
    them and beyond its covariance (measured: NEES/12 of 57-1550 at the hand-over on four
    vesta-c22 trials, against about 1 when their true values are known). Restarting from
    the filter's own initial estimate (x0, P0), with the bank's J (a[12:], its covariance
    inflated) and the priors, uncorrelated with x0, gives a state at step k consistent with
    every coefficient's uncertainty. The bank's grid estimate absorbed the off-grid error
    too (vesta-c22, seed 1, trial 26: J2 29 of the bank's sigmas off at the hand-over), so
    its prior is the consider covariance of :func:`considered_prior`, from the variational
    sensitivities of measurements 1..k at (x0, J): on the 5 worst of 30 trials it brought
    the steady NEES/12 from 3-450 down to 0.5-4.6. The bank's J uses measurements 1..k
    again: its inflation (``handover.inflation``, 3: 9 times the variance) keeps that mild.
    Returns (the ``handed`` tuple at step k, the covariance repairs).
    """
    times, z, t0 = series.times, series.z, series.t0
    n = a.size
    x0 = np.asarray(series.x0, float)
    a0 = np.concatenate([x0, a[12:]])
    dts = np.diff(np.concatenate([[t0], times[:k]]))
    Pa = np.zeros((n, n))
    Pa[:12, :12] = series.P0
    Pa[12:, 12:] = P[12:, 12:]
    if config.off_grid:
        X, D = variational.trajectory_sensitivities(x0, a[12:], config.names, config.fixed, dts, config.mu,
                                                    config.radius, config.substeps, t0=t0, omega=config.omega,
                                                    W0=config.W0)
        H = variational.measurement_jacobian(X) @ D  # (k, 2, n): the first k measurements against [x0, J]
        nG = len(config.grid.names)
        order = grid_first(config)  # state columns of J with the grid's first (a degree-N set's are not)
        cols = np.concatenate([np.arange(12), 12 + order])
        Pj = P[12:, 12:][np.ix_(order, order)]
        prior = considered_prior(H[..., cols], 1.0 / np.diag(config.R), series.P0, Pj[:nG, :nG], Pj[nG:, nG:])
        Pa[np.ix_(12 + order, 12 + order)] = prior
    handed = gaussian.as_handed(a0, Pa, gaussian.aug_config(config, config.handover), config)
    noise, repairs = ProcessNoise(config.sigma_a2), 0
    for j in range(1, k + 1):
        t_start = series.t_start(j)
        dt = times[j - 1] - t_start
        handed, _, _, r = gaussian.advance(handed, j, t_start, dt, noise(dt), z[j - 1], config)
        repairs += r
    return handed, repairs


def grid_first(config: FilterConfig) -> np.ndarray:
    """(nJ,) the state's J columns in the order [the grid's, the off-grid ones]: the identity,
    except for a degree-N set, whose state is in its canonical order with the grid's J2, J3 at
    Cbar20, Cbar30 (:meth:`liaison.shfield.SHModel.source_map`)."""
    if config.sh is None:
        return np.arange(len(config.names))
    index, _ = config.sh.source_map()  # state i <- source index[i]
    order = np.empty_like(index)
    order[index] = np.arange(index.size)  # source k -> its state column
    return order


def restart_distance(handed, a, P, config: FilterConfig) -> float:
    """The squared Mahalanobis distance of the restarted filter's augmented mean at the
    hand-over from the bank's, in the bank's (inflated) covariance P: (12 + nJ) degrees of
    freedom when both estimate the same state. The restarted estimate uses the same data
    and more of its information, so the difference varies less than P says and the test
    is conservative. A large distance means one of the two diverged, and the test cannot
    tell which (on vesta-j2 it dropped restarts whose bank had diverged as well as restarts
    that diverged at an early close pass); the bank's state is kept (docs/method.md,
    "Restart at t0")."""
    return gaussian.squared_distance(gaussian.cartesian(handed, config)[0] - a, P)
