"""The LiAISON MMAE-UKF estimator on any range/range-rate series.

:func:`estimate` runs the paper's whole method on a measurement series: a bank of UKFs,
one per (J2, J3) hypothesis, Bayes weights, MMSE fusion, and the Psi(t) refinement. It
works on simulated data (:mod:`liaison.simulate`) and on a user's own data (times,
range, range-rate, with an initial state and covariance).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from liaison import augmented, ekf, mmae, smoother, ukf
from liaison.dynamics import process_noise
from liaison.measurements import measurement_noise
from liaison.scenario import COEFFICIENTS, Scenario


class Cancelled(Exception):
    """Raised when ``should_stop()`` asks a running estimate to stop."""


class DivergenceError(FloatingPointError):
    """Every hypothesis of the bank produced a non-finite value."""


@dataclass(frozen=True)
class FilterConfig:
    """What the estimator needs from a scenario (all SI-like units: km, s).

    mu : km^3/s^2;  radius : km;  fixed : non-estimated coefficients held at known values;
    grid : initial :class:`liaison.mmae.Grid`;  weights : UKF weights;
    sigma_a2 : process-noise spectral density, km^2/s^3;  R : (2, 2) measurement noise;
    psi_threshold : percent;  refinement : "paper" or "robust";  substeps : RKN8 steps per dt;
    close_approach_gate : sigmas, 0 disables (see :func:`close_approach`);
    filter : "ukf" or "ekf" (:mod:`liaison.ekf`), for the bank and the augmented stage;
    update_iterations : re-linearisations of each hypothesis' measurement update over its
      own posterior (:func:`liaison.ukf.iterated_bank_update`; 0 = the filter's own update)
    """

    mu: float
    radius: float
    fixed: dict
    grid: mmae.Grid
    weights: ukf.Weights
    sigma_a2: float
    R: np.ndarray
    psi_threshold: float
    refinement: str
    substeps: int = 1
    close_approach_gate: float = 0.0
    handover: object = None  # None, or a liaison.scenario.HandoverSpec
    stop_rule: object = None  # None, or a liaison.scenario.StopRuleSpec
    smoother: bool = False
    smoother_alpha: float = 0.0
    filter: str = "ukf"
    update_iterations: int = 0

    @classmethod
    def from_scenario(cls, s: Scenario) -> "FilterConfig":
        return cls(
            mu=s.body.mu, radius=s.body.radius, fixed=s.filter_fixed_coefficients(),
            grid=mmae.grid_from_specs(s.mmae.grids),
            weights=ukf.Weights(L=ukf.L_STATE, alpha=s.ukf.alpha, beta=s.ukf.beta, kappa=s.ukf.kappa),
            sigma_a2=s.process_noise.spectral_density,
            R=measurement_noise(s.measurement_noise.range_variance, s.measurement_noise.range_rate_variance),
            psi_threshold=s.mmae.psi_threshold, refinement=s.mmae.refinement, substeps=s.propagator_substeps,
            close_approach_gate=s.ukf.close_approach_gate,
            handover=None if s.estimator.handover == "none" else s.estimator.handover,
            stop_rule=None if s.mmae.stop_rule == "none" else s.mmae.stop_rule,
            smoother=s.estimator.smoother, smoother_alpha=s.estimator.smoother_test_alpha, filter=s.estimator.filter, update_iterations=s.ukf.update_iterations,
        )

    def dynamics_coefficients(self, J: np.ndarray):
        """(N, nJ) estimated values -> (J2, J3) arrays (N,) for the dynamics model."""
        cols = {name: J[:, c] for c, name in enumerate(self.grid.names)}
        n = J.shape[0]
        return tuple(cols.get(name, np.full(n, self.fixed.get(name, 0.0))) for name in COEFFICIENTS)


@dataclass
class EstimateResult:
    """Per-step history of the fused estimate (K measurements, nJ coefficients).

    t : (K+1,) s;  x : (K+1, 12);  P : (K+1, 12, 12);  J, sigma_J : (K+1, nJ);
    psi : (K+1,) percent;  nis : (K,);  innovation : (K, 2);
    refine_steps : steps k at which the grid was refined (after measurement k);
    stop_step : step at which the stop rule ended the refinements (None: never);
    handover_step : step after which the augmented filter took over (None: never);
      from then on ``psi`` is NaN and J, sigma_J come from the augmented state;
    stages : stage name ("bank", "handover", "smoother") -> {"J", "sigma_J", "step"}: each
      stage's own final answer (the bank's at hand-over, or at the end if it never hands over);
    J_final, sigma_J_final : (nJ,) the pipeline's answer: the smoother's when it runs,
      else the filter's last step;
    gated_steps : steps whose measurement was skipped at a close approach;
    repairs : covariance repairs plus non-finite hypotheses dropped;
    grids : list of (step, axes) for every grid used, the initial one at step 0.
    """

    J_names: tuple[str, ...]
    t: np.ndarray
    x: np.ndarray
    P: np.ndarray
    J: np.ndarray
    sigma_J: np.ndarray
    psi: np.ndarray
    nis: np.ndarray
    innovation: np.ndarray
    refine_steps: list = field(default_factory=list)
    gated_steps: list = field(default_factory=list)
    repairs: int = 0
    grids: list = field(default_factory=list)
    final_weights: np.ndarray | None = None
    handover_step: int | None = None
    stop_step: int | None = None
    stages: dict = field(default_factory=dict)
    J_final: np.ndarray | None = None
    sigma_J_final: np.ndarray | None = None


def estimate(times, z, x0, P0, config: FilterConfig, t0: float = 0.0,
             on_step=None, should_stop=None) -> EstimateResult:
    """Run the MMAE-UKF bank over a measurement series.

    Parameters
    ----------
    times : (K,) s, strictly increasing, after ``t0``
    z : (K, 2) range km, range-rate km/s
    x0 : (12,) initial estimate at ``t0``;  P0 : (12, 12) its covariance
    config : :class:`FilterConfig`
    on_step : optional callable(dict) after each step (see docs/engine-api.md)
    should_stop : optional callable() -> bool, polled each step; True raises :class:`Cancelled`

    Returns
    -------
    :class:`EstimateResult`
    """
    times, z = np.asarray(times, float), np.asarray(z, float)
    K = times.size
    _check_inputs(times, z, x0, P0, t0)
    grid = config.grid
    N = grid.size
    bank_x = np.tile(np.asarray(x0, float), (N, 1))
    bank_P = np.tile(np.asarray(P0, float), (N, 1, 1))
    log_w = mmae.uniform_log_weights(N)
    J_bank = grid.values
    res = _start_result(K, grid, x0, P0, t0)
    J2, J3 = config.dynamics_coefficients(J_bank)
    t_prev = t0
    handed = None  # (a, P, AugmentedConfig, coordinates) once the bank has handed over
    dt_Q = None  # the step of the cached process noise Q
    held = 0  # steps in a row with Psi at or above the threshold
    bank_filter = ekf if config.filter == "ekf" else ukf
    for k in range(1, K + 1):
        if should_stop is not None and should_stop():
            raise Cancelled(f"stopped before step {k}")
        dt = times[k - 1] - t_prev
        t_prev = times[k - 1]
        if dt != dt_Q:
            Q, dt_Q = process_noise(dt, config.sigma_a2), dt
        if handed is not None:
            handed = _augmented_step(res, k, times[k - 1], handed, dt, Q, z[k - 1], config, on_step)
            continue
        step = bank_filter.bank_step(bank_x, bank_P, dt, J2, J3, config.mu, config.radius, Q, config.R, z[k - 1],
                                     config.weights, config.substeps)
        post = step.post
        res.repairs += step.repairs
        w_prior = np.exp(log_w)
        if config.close_approach_gate > 0 and close_approach(step.x_pred, step.P_pred, w_prior, config.close_approach_gate):
            res.gated_steps.append(k)  # measurement not used: keep the prediction and the weights
            bank_x, bank_P, w = step.x_pred, step.P_pred, w_prior
        else:
            loglik, dropped = _finite_loglik(post)
            res.repairs += dropped
            log_w = mmae.bayes_update(log_w, loglik)
            w = np.exp(log_w)
            bank_x, bank_P = post.x, post.P
            if config.update_iterations and config.filter == "ukf":  # ukf.* settings: the UKF's own
                bank_x, bank_P = _iterate_update(step, z[k - 1], config)
            if dropped:
                bank_x, bank_P = _replace_nonfinite(bank_x, bank_P, w)
        x_f, P_f, J_f, sJ_f = mmae.fuse(w, bank_x, bank_P, J_bank)
        psi_k = mmae.psi(w)
        _record(res, k, times[k - 1], x_f, P_f, J_f, sJ_f, psi_k, *_fused_innovation(w_prior, post, z[k - 1]))
        if config.handover is not None and augmented.handover_due(config.handover, grid, w, J_f, sJ_f,
                                                                  len(res.refine_steps)):
            handed = _hand_over(res, k, w, bank_x, bank_P, J_bank, grid, config)
            res.final_weights = w
            if on_step is not None:
                on_step({"step": k, "steps": K, "t": float(times[k - 1]), "psi": psi_k, "J": J_f.tolist(),
                         "sigma_J": sJ_f.tolist(), "refined": False, "stage": "handover"})
            continue
        held = held + 1 if psi_k >= config.psi_threshold else 0
        if res.stop_step is None and _stop_refining(config.stop_rule, held):
            res.stop_step = k
        refined = N > 1 and psi_k < config.psi_threshold and res.stop_step is None
        if refined:
            new_grid = mmae.refine(grid, w, J_f, sJ_f, config.refinement)
            if _stop_refining(config.stop_rule, held, grid, new_grid):
                res.stop_step, refined = k, False
        if refined:
            grid = new_grid
            J_new = grid.values
            if config.refinement == "robust":
                bank_x, _ = mmae.conditional_states(bank_x, J_bank, J_new, x_f, J_f)
            else:
                bank_x = np.tile(x_f, (N, 1))
            J_bank = J_new
            J2, J3 = config.dynamics_coefficients(J_bank)
            log_w = mmae.uniform_log_weights(N)
            bank_P = np.tile(P_f, (N, 1, 1))
            res.refine_steps.append(k)
            res.grids.append((k, grid.axes))
        if on_step is not None:
            on_step({"step": k, "steps": K, "t": float(times[k - 1]), "psi": psi_k,
                     "J": J_f.tolist(), "sigma_J": sJ_f.tolist(), "refined": bool(refined), "stage": "bank"})
    if handed is None:
        res.final_weights = np.exp(log_w)
        res.stages["bank"] = {"J": res.J[-1].copy(), "sigma_J": res.sigma_J[-1].copy(), "step": K}
    else:
        res.stages["handover"] = {"J": res.J[-1].copy(), "sigma_J": res.sigma_J[-1].copy(), "step": K}
    res.J_final, res.sigma_J_final = res.J[-1].copy(), res.sigma_J[-1].copy()
    if config.smoother:
        _smooth(res, times, z, x0, P0, t0, config)
    return res


def _smooth(res: EstimateResult, times, z, x0, P0, t0, config: FilterConfig) -> None:
    """The batch smoother from the filter's answer (:func:`liaison.smoother.fit_pass`)."""
    dts = np.diff(np.concatenate([[t0], times]))
    found = smoother.fit_pass(z, dts, x0, P0, res.x, res.J[-1], res.J_names, config.fixed, config.mu, config.radius,
                              config.R, config.substeps, config.smoother_alpha)
    fit = found.fit
    res.stages["smoother"] = {"J": fit.J.copy(), "sigma_J": fit.sigma_J.copy(), "step": times.size,
                              "chi2": fit.cost, "chi2_limit": found.limit, "accepted": found.accepted,
                              "starts": found.starts}
    # Levenberg-Marquardt only accepts steps that lower the cost, so a fit is never worse in
    # chi-square than the start it came from. Its answer replaces the filter's only when its
    # chi-square passes the test: a fit that fails it has not found the minimum the data
    # support, and the filter's own answer stands (docs/method.md, "Batch smoother").
    if found.accepted and np.all(np.isfinite(fit.J)) and np.all(np.isfinite(fit.sigma_J)):
        res.J_final, res.sigma_J_final = fit.J.copy(), fit.sigma_J.copy()


def _stop_refining(rule, held: int, grid=None, new_grid=None) -> bool:
    """The stop rule (:class:`liaison.scenario.StopRuleSpec`): Psi has held at or above
    the threshold for ``hold_steps`` steps, or the refinement from ``grid`` to
    ``new_grid`` shrinks no coefficient's span by ``min_shrink`` or more."""
    if rule is None:
        return False
    if rule.hold_steps and held >= rule.hold_steps:
        return True
    if new_grid is None or not rule.min_shrink:
        return False
    shrink = [np.ptp(a) / np.ptp(b) if np.ptp(b) > 0 else np.inf for a, b in zip(grid.axes, new_grid.axes)]
    return max(shrink) < rule.min_shrink


def _hand_over(res: EstimateResult, k, w, bank_x, bank_P, J_bank, grid, config: FilterConfig):
    """Start the augmented filter from the bank at step k (:mod:`liaison.augmented`)."""
    rule = config.handover
    a, P, _ = augmented.initial_augmented(w, bank_x, bank_P, J_bank, grid, rule.inflation)
    aug_config = augmented.AugmentedConfig(
        names=grid.names, fixed=config.fixed,
        weights=augmented.augmented_weights(len(grid.names), rule.alpha, rule.beta, rule.kappa))
    res.handover_step = k
    res.stages["bank"] = {"J": res.J[k].copy(), "sigma_J": res.sigma_J[k].copy(), "step": k}
    if _in_elements(config):
        ae, Pe = augmented.cartesian_to_elements_gaussian(a, P, config.mu, aug_config.weights)
        if _finite(ae, Pe):
            return ae, Pe, aug_config, "elements"
    return a, P, aug_config, "cartesian"  # (elements: a sigma point was no bound orbit)


def _in_elements(config: FilterConfig) -> bool:
    """Whether the augmented filter runs in equinoctial elements (the UKF's option; the
    EKF's transition matrix is Cartesian)."""
    return config.filter == "ukf" and config.handover.coordinates == "elements"


def _finite(a, P) -> bool:
    return bool(np.all(np.isfinite(a)) and np.all(np.isfinite(P)))


def _augmented_step(res: EstimateResult, k, t, handed, dt, Q, z, config: FilterConfig, on_step):
    """One step of the augmented filter; records step k like the bank does.

    In elements, a step whose points leave the bound orbits (a non-finite result) is
    redone in Cartesian from the Cartesian moments of the filter's Gaussian, and the
    filter stays Cartesian for the rest of the pass."""
    a0, P0, aug_config, coordinates = handed
    rule = config.handover

    def step(a, P, coordinates):
        args = (a, P, dt, config.mu, config.radius, Q, config.R, z, aug_config, config.substeps,
                config.close_approach_gate, rule.nis_gate, rule.update_iterations, rule.linearisation)
        if config.filter == "ekf":
            return ekf.augmented_step(*args)
        return augmented.augmented_step(*args, parts=rule.update_parts, coordinates=coordinates)

    a, P, _, post, gated, repairs = step(a0, P0, coordinates)
    if coordinates == "elements" and not _finite(a, P):
        a0, P0 = augmented.elements_to_cartesian_gaussian(a0, P0, config.mu, aug_config.weights)
        coordinates = "cartesian"
        a, P, _, post, gated, repairs = step(a0, P0, coordinates)
    if not _finite(a, P):
        raise DivergenceError(f"the augmented filter produced a non-finite state at step {k}")
    res.repairs += repairs
    if gated:
        res.gated_steps.append(k)
    e, S = post.innovation[0], post.S[0]
    J, sJ = a[12:], np.sqrt(np.clip(np.diag(P)[12:], 0.0, None))
    x, Px = a[:12], P[:12, :12]
    if coordinates == "elements":  # the records, the NEES and the smoother's start are Cartesian
        xc, Pc = augmented.elements_to_cartesian_gaussian(a, P, config.mu, aug_config.weights)
        x, Px = xc[:12], Pc[:12, :12]
    _record(res, k, t, x, Px, J, sJ, np.nan, float(e @ np.linalg.solve(S, e)), e)
    if on_step is not None:
        on_step({"step": k, "steps": res.t.size - 1, "t": float(t), "psi": None, "J": J.tolist(),
                 "sigma_J": sJ.tolist(), "refined": False, "stage": "handover"})
    return a, P, aug_config, coordinates


def _check_inputs(times, z, x0, P0, t0):
    if times.ndim != 1 or times.size == 0:
        raise ValueError("times: need a non-empty 1-D series")
    if z.shape != (times.size, 2):
        raise ValueError(f"measurements: expected shape ({times.size}, 2), got {z.shape}")
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(z))):
        raise ValueError("measurements: NaN or infinite values")
    if np.any(np.diff(np.concatenate([[t0], times])) <= 0):
        raise ValueError("times: must be strictly increasing and after t0")
    if np.shape(x0) != (12,) or not np.all(np.isfinite(x0)):
        raise ValueError("x0: need 12 finite values [r1, v1, r2, v2]")
    P0 = np.asarray(P0, float)
    if P0.shape != (12, 12) or not np.all(np.isfinite(P0)) or np.any(np.linalg.eigvalsh(0.5 * (P0 + P0.T)) <= 0):
        raise ValueError("P0: need a finite, symmetric positive-definite 12 x 12 matrix")


def close_approach(x, P, w, gate: float) -> bool:
    """True when the predicted range is within ``gate`` relative-position sigmas of zero.

    Near a close approach the range is far from linear over the uncertainty (its
    gradient, the line of sight, is itself uncertain), and an unscented update with
    alpha = 0.01 (sigma points at +-0.035 sigma) collapses P while the error stays: a
    trial measured here went from NEES 29 to 10845 in one such step (range 1.2 km,
    relative sigma 4.6 km). The step is skipped when the prior-weighted majority of the
    hypotheses has rho_hat < gate * sqrt(trace(P_rel)) (the trace bounds the largest
    eigenvalue, so the test is conservative and needs no eigen-decomposition).

    x : (N, 12) predicted states;  P : (N, 12, 12);  w : (N,) prior weights;  gate : sigmas
    """
    P_rel = P[:, 0:3, 0:3] + P[:, 6:9, 6:9] - P[:, 0:3, 6:9] - P[:, 6:9, 0:3]
    rho = np.linalg.norm(x[:, 0:3] - x[:, 6:9], axis=1)
    sigma = np.sqrt(np.clip(np.trace(P_rel, axis1=1, axis2=2), 0.0, None))
    return bool(w @ (rho < gate * sigma) > 0.5)


def _finite_loglik(post: ukf.Update):
    """Log-likelihoods with non-finite hypotheses set to -inf; returns (loglik, count)."""
    ok = np.isfinite(post.loglik) & _finite_states(post.x, post.P)
    if ok.all():
        return post.loglik, 0
    if not ok.any():
        raise DivergenceError("every hypothesis produced a non-finite state or likelihood")
    return np.where(ok, post.loglik, -np.inf), int((~ok).sum())


def _iterate_update(step, z, config: FilterConfig):
    """The bank's posterior refined by :func:`liaison.ukf.iterated_bank_update`, for the
    hypotheses whose unscented posterior is finite (the others are re-seeded later)."""
    post, n = step.post, config.update_iterations
    ok = _finite_states(post.x, post.P)
    if ok.all():  # the usual case: no masked copies of the bank
        return ukf.iterated_bank_update(step.x_pred, step.P_pred, post.x, post.P, z, config.R, n)
    x, P = post.x.copy(), post.P.copy()
    x[ok], P[ok] = ukf.iterated_bank_update(step.x_pred[ok], step.P_pred[ok], post.x[ok], post.P[ok], z, config.R, n)
    return x, P


def _finite_states(x, P) -> np.ndarray:
    """(N,) True where hypothesis n's state (N, 12) and covariance (N, 12, 12) are finite."""
    return np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(P), axis=(1, 2))


def _replace_nonfinite(x, P, w):
    """Re-seed dropped (zero-weight, non-finite) hypotheses from the fused estimate."""
    good = _finite_states(x, P)
    bad = ~good
    wg = w[good] / w[good].sum()
    x, P = x.copy(), P.copy()
    x[bad] = wg @ x[good]
    P[bad] = np.einsum("n,nij->ij", wg, P[good])
    return x, P


def _fused_innovation(w_prior, post: ukf.Update, z):
    """NIS and innovation (2,) of the MMAE-predicted measurement (mixture moments, prior weights)."""
    z_hat = w_prior @ post.z_pred
    dz = post.z_pred - z_hat
    S = np.einsum("n,nij->ij", w_prior, post.S) + np.einsum("n,ni,nj->ij", w_prior, dz, dz)
    e = z - z_hat
    return float(e @ np.linalg.solve(S, e)), e


def _start_result(K, grid: mmae.Grid, x0, P0, t0) -> EstimateResult:
    """An :class:`EstimateResult` with preallocated per-step arrays and step 0 filled in."""
    nJ = len(grid.names)
    w = np.full(grid.size, 1.0 / grid.size)
    J0 = w @ grid.values
    sJ0 = np.sqrt(w @ (grid.values - J0) ** 2)
    res = EstimateResult(
        J_names=grid.names, t=np.empty(K + 1), x=np.empty((K + 1, 12)), P=np.empty((K + 1, 12, 12)),
        J=np.empty((K + 1, nJ)), sigma_J=np.empty((K + 1, nJ)), psi=np.empty(K + 1),
        nis=np.empty(K), innovation=np.empty((K, 2)), grids=[(0, grid.axes)],
    )
    res.t[0], res.x[0], res.P[0], res.J[0], res.sigma_J[0], res.psi[0] = t0, x0, P0, J0, sJ0, 100.0
    return res


def _record(res: EstimateResult, k, t, x, P, J, sJ, psi, nis, innovation) -> None:
    """Store the fused estimate of step k (and the innovation of measurement k)."""
    res.t[k], res.x[k], res.P[k], res.J[k], res.sigma_J[k], res.psi[k] = t, x, P, J, sJ, psi
    res.nis[k - 1], res.innovation[k - 1] = nis, innovation
