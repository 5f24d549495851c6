"""Batch least-squares smoother over (x0, J): what a navigator runs on the ground after the pass.

Minimises, over theta = [x0 (12), J (nJ)],

    sum_k (z_k - h(x_k(theta)))^T R^-1 (z_k - h(x_k(theta))) + (x0 - x0_prior)^T P0^-1 (x0 - x0_prior)

with the P0 prior on the initial state (the filter's own prior; no prior on a grid
coefficient, and an off-grid one's own prior, + sum ((J_e - m_e) / s_e)^2), by
Levenberg-Marquardt on the Gauss-Newton normal equations. The sensitivities dx_k/dtheta
come from the variational equations (:mod:`liaison.variational`), exact for the discrete
propagator; no finite differences. It starts from the filter's answer: the filter's final
state propagated back to t0 with its final J. Its covariance is the inverse of the
Gauss-Newton information at the solution, F = sum_k H_k^T R^-1 H_k + blkdiag(P0^-1, 0),
which is the Cramer-Rao bound of :mod:`liaison.crlb` evaluated at the estimate instead
of the truth (``tests/test_smoother.py`` checks it against finite differences through
SciPy's DOP853). Process noise is not modelled (with the paper's Q it is ~1e-9 km per
step, far below the measurement noise).

Units: km, s, km/s; J dimensionless.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace

import numpy as np

from liaison import distributions, shfield
from liaison.crlb import bound_from_fisher
from liaison.dynamics import propagate_back
from liaison.errors import Cancelled
from liaison.measurements import range_rangerate
from liaison.variational import measurement_jacobian, rotates, trajectory_sensitivities

MAX_ITERATIONS = 20
DECREMENT_TOLERANCE = 1e-6  # converged when a step could lower the chi-square by less than this
# (the Gauss-Newton decrement g^T F^-1 g; a test on each parameter's marginal sigma would not do:
# the parameters are strongly correlated, so a step small against every marginal sigma can still
# move the chi-square by several units along a well-determined combination)


@dataclass(frozen=True)
class SmootherResult:
    """x0 : (12,) and J : (nJ,) at the minimum;  cov : (12 + nJ, 12 + nJ) inverse information;
    sigma_J : (nJ,);  cost : final chi-square (data + prior);  iterations;  converged;
    arc : the :class:`Arc` the fit integrated at (x0, J) (None when it is not known)."""

    x0: np.ndarray
    J: np.ndarray
    cov: np.ndarray
    sigma_J: np.ndarray
    cost: float
    iterations: int
    converged: bool
    arc: "Arc | None" = field(default=None, repr=False, compare=False)


@dataclass(frozen=True)
class Arc:
    """The trajectory a fit integrated at its solution: X (K, 12), D (K, 12, 12 + nJ), the
    returns of :func:`liaison.variational.trajectory_sensitivities` over the steps ``dts``
    (K,) from absolute time t0 with the rotation (omega, W0), for the fit's names and fixed
    coefficients. A caller that needs that trajectory again takes it from here
    (:meth:`same`) instead of integrating it twice (the pass checks' batch fits)."""

    X: np.ndarray
    D: np.ndarray
    dts: np.ndarray
    t0: float
    omega: float
    W0: float
    rotating: bool

    def same(self, dts, t0=0.0, omega=0.0, W0=0.0) -> bool:
        """Whether trajectory_sensitivities(x0, J, names, fixed, dts, ..., t0=t0, omega=omega, W0=W0)
        at the fit's own (x0, J, names, fixed, mu, R, substeps) returns this arc: the same
        steps, and the same rotation unless the field does not turn (then the time and the
        rotation cannot matter)."""
        dts = np.asarray(dts, float)
        return (dts.shape == self.dts.shape and np.array_equal(dts, self.dts)
                and (not self.rotating or (float(t0), float(omega), float(W0)) == (self.t0, self.omega, self.W0)))


def back_propagate(x_final, J, names, fixed, dts, mu, R, substeps, rotation=None) -> np.ndarray:
    """(12,) state at t0 from the state after the steps ``dts`` (K,) s (same propagator).

    rotation : None (a zonal field), or (t0 s, omega rad/s, W0 rad): the absolute time of
    the first step's start and the body's spin, for a field with C22/S22. A degree-N set
    (:func:`liaison.shfield.is_degree_set`) goes back in its own field."""
    if shfield.is_degree_set(names):
        return shfield.back_propagate(x_final, J, names, dts, mu, R, substeps, rotation)
    values = {**fixed, **dict(zip(names, J))}
    flat = np.asarray(x_final, float).reshape(2, 6).T  # component-major for the whole run (as propagate does)
    r, v = np.ascontiguousarray(flat[:3]), np.ascontiguousarray(flat[3:])
    dts = np.asarray(dts, float)
    t0, omega, W0 = (0.0, 0.0, 0.0) if rotation is None else rotation
    ends = t0 + np.cumsum(dts)
    J2, J3, C22, S22 = (np.full(2, float(values.get(c, 0.0))) for c in ("J2", "J3", "C22", "S22"))
    r, v = propagate_back(r, v, dts, ends, mu, R, J2, J3, substeps, C22=C22, S22=S22, omega=omega, W0=W0)
    return np.concatenate([r, v]).T.reshape(12)


def _normal_equations(theta, z, x0_prior, P0_inv, R_inv, names, fixed, dts, mu, R, substeps, priors, rotation):
    """Cost, information F and gradient g at theta (all over the K measurements), with the
    Gaussian ``priors`` {name: (mean, sigma)} of off-grid coefficients."""
    return _normal_equations_on_arc(theta, z, x0_prior, P0_inv, R_inv, names, fixed, dts, mu, R, substeps, priors,
                                    rotation)[:3]


def _normal_equations_on_arc(theta, z, x0_prior, P0_inv, R_inv, names, fixed, dts, mu, R, substeps, priors,
                             rotation):
    """:func:`_normal_equations` and the :class:`Arc` it integrated: (cost, F, g, arc)."""
    t0, omega, W0 = (0.0, 0.0, 0.0) if rotation is None else rotation
    X, D = trajectory_sensitivities(theta[:12], theta[12:], names, fixed, dts, mu, R, substeps, t0=t0, omega=omega,
                                    W0=W0)
    arc = Arc(X, D, np.asarray(dts, float), float(t0), float(omega), float(W0),
              shfield.is_degree_set(names) or rotates(theta[12:], names, fixed))
    H = measurement_jacobian(X) @ D  # (K, 2, 12 + nJ)
    res = z - range_rangerate(X)  # (K, 2)
    d0 = theta[:12] - x0_prior
    cost = float(np.einsum("ka,a,ka->", res, R_inv, res) + d0 @ P0_inv @ d0)
    F = np.einsum("kai,a,kaj->ij", H, R_inv, H)
    F[:12, :12] += P0_inv
    g = np.einsum("kai,a,ka->i", H, R_inv, res)
    g[:12] -= P0_inv @ d0
    for c, name in enumerate(names):
        if name in priors:
            mean, sigma = priors[name]
            dJ = theta[12 + c] - mean
            cost += float(dJ * dJ / sigma ** 2)
            F[12 + c, 12 + c] += 1.0 / sigma ** 2
            g[12 + c] -= dJ / sigma ** 2
    return cost, 0.5 * (F + F.T), g, arc


def smooth(z, dts, x0_prior, P0, x0_start, J_start, names, fixed, mu, R, R_meas, substeps,
           max_iterations: int = MAX_ITERATIONS, priors=None, rotation=None, should_stop=None,
           keep_arc: bool = False) -> SmootherResult:
    """Levenberg-Marquardt batch fit of (x0, J) to the measurements after the steps ``dts``.

    Parameters
    ----------
    z : (K, 2) km, km/s;  dts : (K,) s, t_k - t_(k-1) with t_0 the prior's epoch;  x0_prior : (12,) and P0 : (12, 12), the prior at t0
    x0_start : (12,), J_start : (nJ,) the starting point;  names : estimated coefficients
    fixed : the other coefficients' values;  R_meas : (2, 2) diagonal measurement noise
    priors : {name: (mean, sigma)} Gaussian priors of off-grid coefficients (None: none)
    rotation : None, or (t0 s, omega rad/s, W0 rad) for a field with C22/S22 (:func:`back_propagate`)
    should_stop : optional callable() -> bool, polled before each iteration; True raises
      :class:`liaison.errors.Cancelled` (an iteration of a long pass can take seconds)
    keep_arc : the result keeps the trajectory at its solution (``arc``, :class:`Arc`; some
      hundred kB over a long pass, so only on request)
    """
    P0_inv = np.linalg.inv(P0)
    R_inv = 1.0 / np.diag(R_meas)
    args = (z, np.asarray(x0_prior, float), P0_inv, R_inv, list(names), fixed, dts, mu, R, substeps,
            dict(priors or {}), rotation)
    theta = np.concatenate([x0_start, J_start]).astype(float)
    cost, F, g, arc = _normal_equations_on_arc(theta, *args)
    lam, converged, it = 0.0, False, 0  # pure Gauss-Newton until a step fails to lower the cost
    for it in range(1, max_iterations + 1):
        if should_stop is not None and should_stop():
            raise Cancelled(f"stopped in the batch fit, before iteration {it}")
        scale = np.sqrt(np.diag(F))
        A = F / np.outer(scale, scale) + lam * np.eye(F.shape[0])
        step = np.linalg.solve(A, g / scale) / scale
        if step @ g < DECREMENT_TOLERANCE:  # the chi-square this step could still gain
            converged = True
            break
        trial = theta + step
        t_cost, t_F, t_g, t_arc = _normal_equations_on_arc(trial, *args)
        if np.isfinite(t_cost) and t_cost <= cost + 1e-9 * abs(cost):
            theta, cost, F, g, arc = trial, t_cost, t_F, t_g, t_arc
            lam = lam / 10.0 if lam > 1e-9 else 0.0
        else:
            lam = max(10.0 * lam, 1e-6)
            if lam > 1e8:
                break
    cov, _ = bound_from_fisher(F)
    if cov is None:
        cov = np.full_like(F, np.nan)
    return SmootherResult(x0=theta[:12], J=theta[12:], cov=cov,
                          sigma_J=np.sqrt(np.clip(np.diag(cov)[12:], 0.0, None)), cost=cost,
                          iterations=it, converged=converged, arc=arc if keep_arc else None)


# The re-start of fit_pass: arc continuation. The first arc is the leading eighth of the pass
# (at least MIN_LEADING_ARC steps), started from the filter's state there propagated back to t0;
# each later arc adds an eighth, started from the previous arc's solution, up to the whole pass.
# Propagated back over a short arc the filter's error is amplified far less than over the whole
# pass, and each arc's minimum lies close to the next one's (docs/method.md, "Batch smoother").
CONTINUATION_ARCS = 8
MIN_LEADING_ARC = 10  # steps


def continuation_arcs(steps: int) -> list[int]:
    """The arc lengths (numbers of leading steps) of the re-start, increasing, ending at ``steps``."""
    arcs = {max(MIN_LEADING_ARC, int(round(k * steps / CONTINUATION_ARCS))) for k in range(1, CONTINUATION_ARCS + 1)}
    return sorted(m for m in arcs if m <= steps) or [steps]


@dataclass(frozen=True)
class PassFit:
    """The smoother's answer for a pass: ``fit`` is the accepted fit (or, when none is, the
    one of lowest chi-square); ``accepted`` whether its chi-square passed the test;
    ``limit`` the test's chi-square limit (inf when the test is off); ``starts`` the
    number of starts tried (1, or 2 with the re-start, plus the warm starts)."""

    fit: SmootherResult
    accepted: bool
    limit: float
    starts: int


@functools.lru_cache(maxsize=4096)
def chi2_isf(alpha, dof):
    """``scipy.stats.chi2.isf(alpha, dof)`` of scalars (:func:`liaison.distributions.chi2_isf`,
    the same bits), kept per (alpha, dof): a trial asks for the same few limits again and
    again (the fits' tests here, the pass checks')."""
    return distributions.chi2_isf(alpha, dof)


def chi2_limit(measurements: int, estimated: int, alpha: float, priors: int = 0) -> float:
    """Upper chi-square limit of a fit's cost at false-alarm probability ``alpha``: the
    cost of the minimum is chi-square with 2K + 12 + nP - (12 + nJ) = 2K - nJ + nP degrees
    of freedom (K two-component measurements plus the 12 prior pseudo-measurements and the
    nP priors of off-grid coefficients, less the parameters) when the model and the noise
    are right. ``alpha`` 0 gives inf (no test)."""
    return float(chi2_isf(alpha, 2 * measurements - estimated + priors)) if alpha > 0 else np.inf


def fit_pass(z, dts, x0_prior, P0, filter_x, J_start, names, fixed, mu, R, R_meas, substeps,
             alpha: float, priors=None, rotation=None, warm_starts=(), should_stop=None,
             keep_arc: bool = False) -> PassFit:
    """The smoother over a pass, started from the filter, with a chi-square acceptance test.

    The fit from the filter's final state propagated back to t0 can land in a distant
    local minimum: over a long arc the back-propagation amplifies the filter's small
    final error into kilometres. So when that fit's cost fails the test
    (:func:`chi2_limit`), it re-starts by arc continuation (:func:`continuation_arcs`):
    the leading eighth of the pass from the filter's state there propagated back, then
    each longer arc from the previous arc's solution, up to the whole pass. The first fit
    that passes is the answer; when none does, ``accepted`` is False and ``fit`` is the
    one of lower chi-square. With ``alpha`` 0 only the first fit is made and it is always
    accepted (the smoother as it was before the test). Uses only the measurements and the
    filter's own estimates.

    ``warm_starts``, (x0 (12,), J (nJ,)) pairs at t0 (an earlier fit's solution), are fitted
    too, each straight from its point. The fit of lowest chi-square among the above answer
    and these is then the answer, tested like the others. Near a close pass the cost can
    have two minima: on vesta-j2 seed-1 trial 292 the filter-started fit of measurements
    1..44 found chi-square 98.3, the fit started from the solution at step 16 found 90.3,
    the minimum a truth-started fit finds (docs/method.md, "Warm start and bank check").

    Parameters
    ----------
    filter_x : (K + 1, 12) the filter's state at t0 and after each step (km, km/s)
    J_start : (nJ,) the filter's final J;  the rest (priors, rotation, should_stop, keep_arc too) as
    in :func:`smooth` (keep_arc: the fits of the whole pass)
    """
    found = _fit_from_filter(z, dts, x0_prior, P0, filter_x, J_start, names, fixed, mu, R, R_meas, substeps,
                             alpha, priors, rotation, should_stop, keep_arc)
    for x0_start, J_warm in warm_starts:
        found = replace(found, starts=found.starts + 1)
        try:
            fit = smooth(z, dts, x0_prior, P0, x0_start, J_warm, names, fixed, mu, R, R_meas, substeps,
                         priors=priors, rotation=rotation, should_stop=should_stop, keep_arc=keep_arc)
        except np.linalg.LinAlgError:
            continue  # a singular start: tried, not kept
        if np.isfinite(fit.cost) and not fit.cost >= found.fit.cost:  # also replaces a non-finite answer
            found = replace(found, fit=fit, accepted=bool(alpha <= 0 or fit.cost <= found.limit))
    return found


def _fit_from_filter(z, dts, x0_prior, P0, filter_x, J_start, names, fixed, mu, R, R_meas, substeps,
                     alpha, priors, rotation, should_stop=None, keep_arc: bool = False) -> PassFit:
    """:func:`fit_pass` without its warm starts: the filter-started fit, then the continuation."""
    K = len(dts)
    limit = chi2_limit(K, len(J_start), alpha, len(priors or {}))
    starts = [[K]] if alpha <= 0 else [[K], continuation_arcs(K)]
    best, tried = None, 0
    for arcs in starts:
        if tried and len(arcs) == 1:
            break  # the pass is too short for a continuation: nothing else to try
        tried += 1
        x0 = back_propagate(filter_x[arcs[0]], J_start, names, fixed, dts[:arcs[0]], mu, R, substeps, rotation)
        J = np.asarray(J_start, float)
        try:
            for m in arcs:
                fit = smooth(z[:m], dts[:m], x0_prior, P0, x0, J, names, fixed, mu, R, R_meas, substeps,
                             priors=priors, rotation=rotation, should_stop=should_stop, keep_arc=keep_arc and m == K)
                x0, J = fit.x0, fit.J
        except np.linalg.LinAlgError:
            if tried == 1:
                raise
            break  # a leading arc whose normal equations are singular: the re-start fails
        if best is None or not np.isfinite(best.cost) or fit.cost < best.cost:
            best = fit
        if fit.cost <= limit:
            return PassFit(fit, True, limit, tried)
    return PassFit(best, alpha <= 0, limit, tried)


PRIOR_ARC_STEPS = 5  # the fine continuation from the prior adds this many steps per arc


def prior_arcs(steps: int, arc_steps: int = PRIOR_ARC_STEPS) -> list[int]:
    """The fine arc lengths of :func:`fit_from_prior`: every ``arc_steps`` steps, ending at ``steps``."""
    return [*range(arc_steps, steps, arc_steps), steps]


def fit_from_prior(z, dts, x0_prior, P0, J_start, names, fixed, mu, R, R_meas, substeps, arcs, priors=None,
                   rotation=None, should_stop=None) -> SmootherResult:
    """The fit of the whole pass by arc continuation from the prior itself: the first of
    ``arcs`` (increasing numbers of leading steps, the last ``len(dts)``: :func:`continuation_arcs`
    or the finer :func:`prior_arcs`) started from x0_prior (12,) at t0 and J_start (nJ,), each
    later arc from the last one's solution. It reads no filter state, so a filter that diverged
    cannot spoil it (a degree-N set's further starts, :mod:`liaison.estimator.smoother`;
    docs/method.md, "A degree-N estimated set"). Raises ``np.linalg.LinAlgError`` when an arc's
    normal equations are singular."""
    x0, J = np.asarray(x0_prior, float).copy(), np.asarray(J_start, float).copy()
    fit = None
    for m in arcs:
        fit = smooth(z[:m], dts[:m], x0_prior, P0, x0, J, names, fixed, mu, R, R_meas, substeps,
                     priors=priors, rotation=rotation, should_stop=should_stop)
        x0, J = fit.x0, fit.J
    return fit


def fit_from_state(z, dts, x0_prior, P0, x_k, k, J_start, names, fixed, mu, R, R_meas, substeps,
                   priors=None, rotation=None, should_stop=None) -> SmootherResult:
    """The fit of the whole pass from a state known at step k: x_k (12,) propagated back to t0
    with J_start (nJ,), fitted to measurements 1..k, then by arc continuation
    (:func:`continuation_arcs`, the arcs longer than k) up to the whole pass, each arc from the
    last one's solution. k = len(dts) is one fit of the whole pass from the back-propagated
    state. The repair's start (:mod:`liaison.estimator.repair`); raises
    ``np.linalg.LinAlgError`` when an arc's normal equations are singular."""
    K = len(dts)
    k = int(min(max(k, 1), K))
    x0 = back_propagate(x_k, J_start, names, fixed, dts[:k], mu, R, substeps, rotation)
    J = np.asarray(J_start, float)
    fit = None
    for m in [k] + [m for m in continuation_arcs(K) if m > k]:
        fit = smooth(z[:m], dts[:m], x0_prior, P0, x0, J, names, fixed, mu, R, R_meas, substeps,
                     priors=priors, rotation=rotation, should_stop=should_stop)
        x0, J = fit.x0, fit.J
    return fit


def residual_chi2(fit: SmootherResult, z, dts, names, fixed, mu, R, R_meas, substeps, rotation=None) -> np.ndarray:
    """(K,) each measurement's r_k^T R^-1 r_k about the fit's trajectory (r_k = z_k - h(x_k)):
    the fit's own "NIS", for the steady-window test of :func:`liaison.selfcheck.nis_ratio`."""
    t0, omega, W0 = (0.0, 0.0, 0.0) if rotation is None else rotation
    X, _ = trajectory_sensitivities(fit.x0, fit.J, list(names), fixed, dts, mu, R, substeps, t0=t0, omega=omega,
                                    W0=W0)
    res = z - range_rangerate(X)
    return np.einsum("ka,a,ka->k", res, 1.0 / np.diag(R_meas), res)
