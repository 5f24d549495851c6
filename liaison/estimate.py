"""The LiAISON MMAE-UKF estimator on any range/range-rate series.

:func:`estimate` runs the paper's whole method on a measurement series: a bank of UKFs,
one per (J2, J3) hypothesis, Bayes weights, MMSE fusion, and the Psi(t) refinement. It
works on simulated data (:mod:`liaison.simulate`) and on a user's own data (times,
range, range-rate, with an initial state and covariance).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from liaison import _kernels, augmented, ekf, mmae, smoother, ukf, variational
from liaison.dynamics import RKN_A, RKN_B, RKN_BBAR, RKN_C, process_noise, propagate_components
from liaison.measurements import measurement_noise
from liaison.orbits import orbital_period
from liaison.scenario import COEFFICIENTS, TRUTH_COEFFICIENTS, Scenario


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
    off_grid : estimated coefficients not on the grid (after the grid's in the state order);
    prior_mean, prior_sigma : their priors (the bank's model holds them at the mean, the
      augmented filter starts from both; docs/method.md, "Estimating C22 and S22")
    omega : rad/s, W0 : rad, the body's rotation: it turns the model's C22/S22 when nonzero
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
    off_grid: tuple[str, ...] = ()
    prior_mean: tuple[float, ...] = ()
    prior_sigma: tuple[float, ...] = ()
    omega: float = 0.0
    W0: float = 0.0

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
            off_grid=tuple(s.estimated_off_grid), prior_mean=tuple(s.prior_of(n)[0] for n in s.estimated_off_grid),
            prior_sigma=tuple(s.prior_of(n)[1] for n in s.estimated_off_grid), omega=s.body.omega, W0=s.body.W0,
        )

    @property
    def names(self) -> tuple[str, ...]:
        """Every estimated coefficient in state order: the grid's, then the off-grid ones."""
        return self.grid.names + self.off_grid

    def dynamics_coefficients(self, J: np.ndarray):
        """(N, nJ) estimated values -> (J2, J3) arrays (N,) for the dynamics model."""
        cols = {name: J[:, c] for c, name in enumerate(self.grid.names)}
        n = J.shape[0]
        return tuple(cols.get(name, np.full(n, self.fixed.get(name, 0.0))) for name in COEFFICIENTS)

    def field_coefficients(self, J: np.ndarray):
        """(N, nG) grid values -> the bank's model (J2, J3, C22, S22), four (N,) arrays: the
        grid's columns, the off-grid coefficients at their prior mean, the fixed ones, else 0."""
        values = {**self.fixed, **dict(zip(self.off_grid, self.prior_mean))}
        cols = {name: J[:, c] for c, name in enumerate(self.grid.names)}
        n = J.shape[0]
        return tuple(cols.get(name, np.full(n, values.get(name, 0.0))) for name in TRUTH_COEFFICIENTS)

    def with_priors(self, J: np.ndarray, sigma_J: np.ndarray):
        """The bank's fused (nG,) J and sigma_J, extended by the off-grid priors: (nJ,) each."""
        return (np.concatenate([J, self.prior_mean]), np.concatenate([sigma_J, self.prior_sigma]))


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
    batch_fits : (step, chi-square, accepted) of every batch fit of the hand-over stage
      (``handover.restart = "batch"``, ``handover.pass_check``, ``handover.bank_check``);
    resets : steps at which the pass check re-started the augmented filter from its fit;
    lookahead_reverted : steps at which the augmented filter, handed over before a pass
    (``handover.split_bank_passes``), diverged at once and the bank took the step instead;
    last_fit : (x0 (12,) at t0, J (nJ,)) of the last accepted batch fit (None: none yet), the
      next pass check's warm start (``handover.pass_check_warm_start``);
    repairs : covariance repairs plus non-finite hypotheses dropped;
    grids : list of (step, axes) for every grid used, the initial one at step 0.
    J_names lists every estimated coefficient, the grid's then the off-grid ones; until the
    hand-over an off-grid coefficient's J and sigma_J are its prior mean and sigma.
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
    batch_fits: list = field(default_factory=list)
    resets: list = field(default_factory=list)
    last_fit: tuple | None = None
    repairs: int = 0
    grids: list = field(default_factory=list)
    final_weights: np.ndarray | None = None
    handover_step: int | None = None
    lookahead_reverted: list = field(default_factory=list)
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
    replay = (times, z, x0, P0, t0)  # what the batch fits and the restarts re-run
    grid = config.grid
    N = grid.size
    bank_x = np.tile(np.asarray(x0, float), (N, 1))
    bank_P = np.tile(np.asarray(P0, float), (N, 1, 1))
    log_w = mmae.uniform_log_weights(N)
    J_bank = grid.values
    res = _start_result(K, grid, x0, P0, t0, config)
    model = config.field_coefficients(J_bank)  # (J2, J3, C22, S22) of each hypothesis
    t_prev = t0
    handed = None  # (a, P, AugmentedConfig, coordinates) once the bank has handed over
    dt_Q = None  # the step of the cached process noise Q
    held = 0  # steps in a row with Psi at or above the threshold
    bank_filter = ekf if config.filter == "ekf" else ukf
    before_pass = None  # the bank's state when it handed over before a pass (``split_bank_passes``)
    for k in range(1, K + 1):
        if should_stop is not None and should_stop():
            raise Cancelled(f"stopped before step {k}")
        t_start = t_prev
        dt = times[k - 1] - t_start
        t_prev = times[k - 1]
        if dt != dt_Q:
            Q, dt_Q = process_noise(dt, config.sigma_a2), dt
        if handed is not None:
            try:
                handed = _augmented_step(res, k, t_start, times[k - 1], handed, dt, Q, z[k - 1], config, on_step,
                                         replay)
                before_pass = None
                continue
            except DivergenceError:
                if before_pass is None:
                    raise
                # handed over before a pass too early to be a Gaussian over J (e.g. at step 1, J
                # spread over the whole grid): the augmented filter diverged, so the bank takes the pass
                handed, res.handover_step, res.final_weights = None, None, None
                res.stages.pop("bank", None)
                res.lookahead_reverted.append(k)
                bank_x, bank_P, log_w, before_pass = *before_pass, None
        if _rotates(model):
            step = rotating_bank_step(bank_x, bank_P, dt, t_start, model, Q, z[k - 1], config)
        else:
            step = bank_filter.bank_step(bank_x, bank_P, dt, model[0], model[1], config.mu, config.radius, Q,
                                         config.R, z[k - 1], config.weights, config.substeps)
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
        J_all, sJ_all = config.with_priors(J_f, sJ_f)
        _record(res, k, times[k - 1], x_f, P_f, J_all, sJ_all, psi_k, *_fused_innovation(w_prior, post.z_pred, post.S, z[k - 1]))
        due = config.handover is not None and augmented.handover_due(config.handover, grid, w, J_f, sJ_f,
                                                                     len(res.refine_steps))
        if not due and k < K and config.handover is not None and config.handover.split_bank_passes:
            due = _split_pass_ahead(x_f, P_f, z[k], config)
            before_pass = (bank_x, bank_P, log_w) if due else None
        checked = None
        if not due and config.handover is not None and config.handover.bank_check:
            checked = _bank_check(res, k, x_f, P_f, J_f, config, replay)
            due = checked is not None
        if due:
            handed = _hand_over(res, k, w, bank_x, bank_P, J_bank, grid, config, replay, checked)
            res.final_weights = w
            if on_step is not None:
                on_step({"step": k, "steps": K, "t": float(times[k - 1]), "psi": psi_k, "J": J_all.tolist(),
                         "sigma_J": sJ_all.tolist(), "refined": False, "stage": "handover"})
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
            model = config.field_coefficients(J_bank)
            log_w = mmae.uniform_log_weights(N)
            bank_P = np.tile(P_f, (N, 1, 1))
            res.refine_steps.append(k)
            res.grids.append((k, grid.axes))
        if on_step is not None:
            on_step({"step": k, "steps": K, "t": float(times[k - 1]), "psi": psi_k,
                     "J": J_all.tolist(), "sigma_J": sJ_all.tolist(), "refined": bool(refined), "stage": "bank"})
    if handed is None:
        res.final_weights = np.exp(log_w)
        res.stages["bank"] = {"J": res.J[-1].copy(), "sigma_J": res.sigma_J[-1].copy(), "step": K}
    else:
        res.stages["handover"] = {"J": res.J[-1].copy(), "sigma_J": res.sigma_J[-1].copy(), "step": K}
        if config.handover.pass_check:
            res.stages["handover"]["resets"] = len(res.resets)
    if res.lookahead_reverted:
        res.stages["bank"]["lookahead_reverted"] = len(res.lookahead_reverted)  # how many times
    res.J_final, res.sigma_J_final = res.J[-1].copy(), res.sigma_J[-1].copy()
    if config.smoother:
        _smooth(res, times, z, x0, P0, t0, config)
    return res


def _smooth(res: EstimateResult, times, z, x0, P0, t0, config: FilterConfig) -> None:
    """The batch smoother from the filter's answer (:func:`liaison.smoother.fit_pass`)."""
    dts = np.diff(np.concatenate([[t0], times]))
    found = smoother.fit_pass(z, dts, x0, P0, res.x, res.J[-1], res.J_names, config.fixed, config.mu, config.radius,
                              config.R, config.substeps, config.smoother_alpha, priors=_off_grid_priors(config),
                              rotation=_rotation(t0, config))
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


def _off_grid_priors(config: FilterConfig) -> dict:
    """{name: (mean, sigma)}: the Gaussian priors of the off-grid coefficients (the batch fits')."""
    return dict(zip(config.off_grid, zip(config.prior_mean, config.prior_sigma)))


def _rotation(t0, config: FilterConfig):
    """The batch fits' ``rotation``: None for a body that does not turn, else (t0 s, omega rad/s, W0 rad)."""
    return (float(t0), config.omega, config.W0) if config.omega != 0.0 else None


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


def _hand_over(res: EstimateResult, k, w, bank_x, bank_P, J_bank, grid, config: FilterConfig, replay,
               checked=None):
    """Start the augmented filter from the bank at step k (:mod:`liaison.augmented`).

    With off-grid coefficients they join the state with their priors, and the filter
    restarts from t0 over measurements 1..k (:func:`_replay_from_t0`; ``replay`` is
    (times, z, x0, P0, t0)). ``checked``: the batch start of a bank check that found the
    bank diverged (:func:`_bank_check`), the augmented filter's start."""
    rule = config.handover
    aug_config = _aug_config(config, rule)
    res.handover_step = k
    res.stages["bank"] = {"J": res.J[k].copy(), "sigma_J": res.sigma_J[k].copy(), "step": k}
    if checked is not None:
        res.stages["bank"].update(batch_chi2=res.batch_fits[-1][1], batch_accepted=True, diverged=True)
        return _as_handed(*checked, aug_config, config)
    a, P, _ = augmented.initial_augmented(w, bank_x, bank_P, J_bank, grid, rule.inflation)
    a, P = augmented.with_off_grid_priors(a, P, config.prior_mean, config.prior_sigma)
    if _batch_arc_ready(k, replay, config):
        started = _batch_start(res, k, a[12:], res.x[:k + 1], *replay, config)
        res.stages["bank"].update(batch_chi2=res.batch_fits[-1][1], batch_accepted=started is not None)
        if started is not None:
            return _as_handed(*started, aug_config, config)
    if config.off_grid:
        return _replay_from_t0(res, k, a, P, *replay, config)
    if rule.restart == "t0":
        handed = _replay_from_t0(res, k, a, P, *replay, config)
        distance = _restart_distance(handed, a, P, config)
        res.stages["bank"]["restart_distance"] = distance
        if distance <= chi2.isf(RESTART_TEST_ALPHA, a.size):
            return handed
    return _as_handed(a, P, aug_config, config)


RESTART_TEST_ALPHA = 1e-3  # false-alarm probability of the restart's agreement test
BATCH_TEST_ALPHA = 1e-3  # false-alarm probability of the batch start's chi-square test


def _batch_start(res: EstimateResult, k, J_start, filter_x, times, z, x0, P0, t0, config: FilterConfig,
                 warm_starts=()):
    """The augmented state at step k from a batch least-squares fit of (x0, J) to measurements 1..k.

    The fit (:func:`liaison.smoother.fit_pass`, started from the filter's states so far and
    the bank's J) has the filter's own prior (x0, P0) and, for each grid coefficient, the
    mean and spread of a uniform density over the initial grid's span (the bank's prior;
    an off-grid coefficient keeps its own prior). It is what the filter knows at step k,
    with no recursive update at a close pass and no double count of the bank's J. Its
    covariance is the inverse Gauss-Newton information, carried to step k by the
    variational sensitivities: P_k = M cov M^T with M = [[dx_k/d(x0, J)], [0, I]].
    Returns (a (12 + nJ,), P) in Cartesian coordinates, or None when the fit fails its
    chi-square test at ``BATCH_TEST_ALPHA`` or is not finite (the caller keeps its state).
    Each fit is logged in ``res.batch_fits`` as (k, chi-square, accepted).

    filter_x : (k + 1, 12) the filter's states at t0 and steps 1..k (the fit's start);
    J_start : (nJ,);  warm_starts : further (x0, J) starts of the fit (:func:`liaison.smoother.fit_pass`).
    The accepted fit's (x0, J) is kept in ``res.last_fit``."""
    dts = np.diff(np.concatenate([[t0], times[:k]]))
    priors = _off_grid_priors(config)
    for name, axis in zip(config.grid.names, config.grid.axes):
        span = float(np.ptp(axis))
        mean = 0.5 * float(axis.min() + axis.max())
        priors[name] = (mean, span / np.sqrt(12.0) if span > 0 else abs(mean))
    try:
        found = smoother.fit_pass(z[:k], dts, x0, P0, filter_x, J_start, config.names, config.fixed, config.mu,
                                  config.radius, config.R, config.substeps, BATCH_TEST_ALPHA, priors=priors,
                                  rotation=_rotation(t0, config), warm_starts=warm_starts)
    except np.linalg.LinAlgError:
        res.batch_fits.append((k, float("nan"), False))
        return None
    fit = found.fit
    accepted = bool(found.accepted and _finite(fit.J, fit.cov))
    res.batch_fits.append((k, float(fit.cost), accepted))
    if not accepted:
        return None
    res.last_fit = (fit.x0, fit.J)
    X, D = variational.trajectory_sensitivities(fit.x0, fit.J, config.names, config.fixed, dts, config.mu,
                                                config.radius, config.substeps, t0=t0, omega=config.omega,
                                                W0=config.W0)
    n = 12 + fit.J.size
    M = np.eye(n)
    M[:12] = D[-1]
    P = M @ fit.cov @ M.T
    return np.concatenate([X[-1], fit.J]), 0.5 * (P + P.T)


def _batch_arc_ready(k, replay, config: FilterConfig) -> bool:
    """Whether a batch fit may start the augmented filter at step k: ``handover.restart`` is
    "batch" and measurements 1..k span ``handover.batch_min_periods`` orbits (:func:`_periods_spanned`)."""
    times, _, x0, _, t0 = replay
    rule = config.handover
    return rule.restart == "batch" and _periods_spanned(times[k - 1] - t0, x0, config.mu) >= rule.batch_min_periods


def _periods_spanned(duration, x0, mu) -> float:
    """How many orbital periods of spacecraft 1 ``duration`` (s) spans, the period from the
    filter's own initial estimate x0 (12,) by vis-viva (0 for an unbound estimate). The batch
    start waits for a full period (``handover.batch_min_periods``, 1): over a shorter arc the
    posterior of an orbit fit is curved, the short-arc problem of orbit determination, and a
    Gauss-Newton covariance misrepresents it (docs/method.md, "Batch start")."""
    r, v2 = np.linalg.norm(x0[0:3]), float(x0[3:6] @ x0[3:6])
    inverse_a = 2.0 / r - v2 / mu
    return float(duration / orbital_period(mu, 1.0 / inverse_a)) if inverse_a > 0 else 0.0


def _as_handed(a, P, aug_config, config: FilterConfig):
    """The ``handed`` tuple of a Cartesian augmented Gaussian: in elements when the filter
    runs in them and every point maps to a bound orbit, else Cartesian."""
    if _in_elements(config):
        ae, Pe = augmented.cartesian_to_elements_gaussian(a, P, config.mu, aug_config.weights)
        if _finite(ae, Pe):
            return ae, Pe, aug_config, "elements"
    return a, P, aug_config, "cartesian"


def _restart_distance(handed, a, P, config: FilterConfig) -> float:
    """The squared Mahalanobis distance of the restarted filter's augmented mean at the
    hand-over from the bank's, in the bank's (inflated) covariance P: (12 + nJ) degrees of
    freedom when both estimate the same state. The restarted estimate uses the same data
    and more of its information, so the difference varies less than P says and the test
    is conservative. A large distance means one of the two diverged, and the test cannot
    tell which (on vesta-j2 it dropped restarts whose bank had diverged as well as restarts
    that diverged at an early close pass); the bank's state is kept (docs/method.md,
    "Restart at t0")."""
    return _squared_distance(_cartesian(handed, config)[0] - a, P)


def _squared_distance(d, P) -> float:
    """d^T P^-1 d (inf when P is singular): d (n,), P (n, n)."""
    try:
        return float(d @ np.linalg.solve(P, d))
    except np.linalg.LinAlgError:
        return float("inf")


def _in_elements(config: FilterConfig) -> bool:
    """Whether the augmented filter runs in equinoctial elements (the UKF's option; the
    EKF's transition matrix is Cartesian)."""
    return config.filter == "ukf" and config.handover.coordinates == "elements"


def _finite(a, P) -> bool:
    return bool(np.all(np.isfinite(a)) and np.all(np.isfinite(P)))


def _advance(handed, k, t_start, dt, Q, z, config: FilterConfig):
    """One predict + update of the augmented filter from t_start over dt (s), unrecorded.

    In elements, a step whose points leave the bound orbits (a non-finite result) is
    redone in Cartesian from the Cartesian moments of the filter's Gaussian, and the
    filter stays Cartesian for the rest of the pass. Returns the new ``handed`` tuple,
    the update (:class:`liaison.ukf.Update`), gated (bool) and the repairs."""
    a0, P0, aug_config, coordinates = handed
    rule = config.handover

    def step(a, P, coordinates):
        args = (a, P, dt, config.mu, config.radius, Q, config.R, z, aug_config, config.substeps,
                config.close_approach_gate, rule.nis_gate, rule.update_iterations, rule.linearisation)
        if config.filter == "ekf":
            return ekf.augmented_step(*args)
        return augmented.augmented_step(*args, parts=rule.update_parts, coordinates=coordinates, t=t_start)

    a, P, _, post, gated, repairs = step(a0, P0, coordinates)
    if coordinates == "elements" and not _finite(a, P):
        a0, P0 = augmented.elements_to_cartesian_gaussian(a0, P0, config.mu, aug_config.weights)
        coordinates = "cartesian"
        a, P, _, post, gated, repairs = step(a0, P0, coordinates)
    if not _finite(a, P):
        raise DivergenceError(f"the augmented filter produced a non-finite state at step {k}")
    if not _finite(post.z_pred, post.S):  # a finite state with a non-finite prediction: no NIS, no weight
        raise DivergenceError(f"the augmented filter produced a non-finite predicted measurement at step {k}")
    return (a, P, aug_config, coordinates), post, gated, repairs


def _augmented_step(res: EstimateResult, k, t_start, t, handed, dt, Q, z, config: FilterConfig, on_step,
                    replay):
    """One step of the augmented filter from t_start to t (s); records step k like the bank does.

    With ``handover.pass_check``, a step just past the farthest range between two passes is
    followed by the divergence check of :func:`_pass_check` (``replay`` is (times, z, x0, P0, t0))."""
    if config.handover.split_passes:
        handed = _split_components(Mixture.of(handed), float(z[0]), config)
    if isinstance(handed, Mixture):
        return _mixture_step(res, k, t_start, t, handed, dt, Q, z, config, on_step, replay)
    handed, post, gated, repairs = _advance(handed, k, t_start, dt, Q, z, config)
    res.repairs += repairs
    if gated:
        res.gated_steps.append(k)
    a_c, P_c = _cartesian(handed, config)  # the records, the NEES and the smoother's start are Cartesian
    # (J and sigma_J are read in the filter's own coordinates, where they are the same columns)
    if config.handover.pass_check and _past_farthest_range(replay[1], k):
        handed, a_c, P_c = _pass_check(res, k, handed, a_c, P_c, replay, config)
    a, P = (a_c, P_c) if isinstance(handed, Mixture) else handed[:2]
    e, S = post.innovation[0], post.S[0]
    _record_handed(res, k, t, a, P, a_c, P_c, float(e @ np.linalg.solve(S, e)), e, on_step)
    return handed


def _record_handed(res: EstimateResult, k, t, a, P, a_c, P_c, nis, e, on_step) -> None:
    """Record step k of the augmented stage and report it to ``on_step``: J and sigma_J from
    (a, P), in the filter's own coordinates (the same columns as the Cartesian ones), the
    state and covariance from the Cartesian moments (a_c, P_c)."""
    J, sJ = a[12:], np.sqrt(np.clip(np.diag(P)[12:], 0.0, None))
    _record(res, k, t, a_c[:12], P_c[:12, :12], J, sJ, np.nan, nis, e)
    if on_step is not None:
        on_step({"step": k, "steps": res.t.size - 1, "t": float(t), "psi": None, "J": J.tolist(),
                 "sigma_J": sJ.tolist(), "refined": False, "stage": "handover"})


def _cartesian(handed, config: FilterConfig):
    """The augmented filter's mean and covariance in Cartesian coordinates: (12 + nJ,), (12 + nJ, 12 + nJ)."""
    a, P, aug_config, coordinates = handed
    if coordinates == "elements":
        return augmented.elements_to_cartesian_gaussian(a, P, config.mu, aug_config.weights)
    return a, P


def _past_farthest_range(z, k) -> bool:
    """Whether measurement k is the first past a farthest range between two passes: the
    measured range-rate turned from positive to negative between measurements k - 1 and k.
    z : (K, 2)."""
    return k >= 2 and z[k - 2, 1] > 0.0 >= z[k - 1, 1]


PASS_CHECK_ALPHA = 1e-3  # false-alarm probability of the pass check's disagreement test


def _pass_check(res: EstimateResult, k, handed, a_c, P_c, replay, config: FilterConfig):
    """The augmented filter's divergence check, once per pass (``handover.pass_check``).

    Near a close pass the posterior over the relative state can have two modes: on
    vesta-j2 seed-1 trial 292 the batch cost over measurements 1..31 has minima 3.2 apart
    in chi-square and 22 km apart in relative position at step 31, each about 0.8 km wide,
    and the filter followed the wrong one. The data of a later pass tell them apart (at
    step 52 the wrong minimum's chi-square, 181, fails the test; the right one's is 105).
    So once per pass, at the farthest range between two passes (where the far measurements
    since the last pass have made the posterior most nearly Gaussian), the filter's state is
    compared with the batch fit to measurements 1..k (:func:`_batch_start`, started from the
    filter's own states, with the arc-continuation re-start when that fit fails its
    chi-square test; unlike the batch start it does not wait for a full orbit). When the fit
    passes its test and the filter's mean lies beyond the chi-square limit at
    ``PASS_CHECK_ALPHA`` (12 + nJ dof) from the fit's in the filter's own covariance, the
    filter is re-started from the fit. ``res.resets`` keeps those steps. With
    ``handover.pass_check_warm_start`` the fit is also started from the last accepted fit's
    (x0, J) (:func:`_warm_starts`). With ``handover.split_keep_modes``, :func:`_mixture_step`
    does not call it on a mixture of several components: the check re-starts a one-Gaussian
    filter that lost its mode, a mixture carries its modes, and the fit is one minimum, which
    can be the wrong one.

    a_c, P_c : the filter's Cartesian moments at step k. Returns (handed, a_c, P_c), replaced or not."""
    filter_x = np.concatenate([res.x[:k], a_c[None, :12]])
    started = _batch_start(res, k, a_c[12:], filter_x, *replay, config, warm_starts=_warm_starts(res, config))
    if started is None:
        return handed, a_c, P_c
    a_b, P_b = started
    if _squared_distance(a_c - a_b, P_c) <= chi2.isf(PASS_CHECK_ALPHA, a_c.size):
        return handed, a_c, P_c
    res.resets.append(k)
    return _as_handed(a_b, P_b, Mixture.of(handed).components[0][2], config), a_b, P_b


SPLIT_THRESHOLD = 10.0  # the curvature ratio above which a component is split (:func:`_curvature_ratio`)
SPLIT_MIN_SPREAD = 0.2  # the narrowest split: children of 0.2 times the parent's sigma along the direction
SPLIT_MAX_SPREAD = 0.7  # the widest: a split into children nearly as wide as the parent would be none
MIXTURE_PRUNE = 1e-6  # a component below this weight is dropped
MIXTURE_MAX = 24  # the most components carried (the lowest-weight ones go first)
MERGE_DISTANCE2 = 1.0  # components closer than this squared Mahalanobis distance are merged


@dataclass
class Mixture:
    """The augmented filter as a Gaussian sum (``handover.split_passes``).

    components : ``handed`` tuples (a, P, AugmentedConfig, coordinates), each an augmented
    UKF of its own;  log_w : (C,) their normalised log-weights. The weights follow each
    component's innovation likelihood, as the bank's do (:func:`liaison.mmae.bayes_update`),
    and the estimate is the mixture's mean and covariance (docs/method.md, "Split passes")."""

    components: list
    log_w: np.ndarray

    @classmethod
    def of(cls, handed) -> "Mixture":
        return handed if isinstance(handed, Mixture) else cls([handed], np.zeros(1))

    def pruned(self) -> "Mixture":
        """Components of weight below ``MIXTURE_PRUNE`` dropped, at most ``MIXTURE_MAX`` kept, renormalised."""
        order = np.argsort(-self.log_w)[:MIXTURE_MAX]
        keep = [i for i in order if self.log_w[i] >= np.log(MIXTURE_PRUNE)] or [int(order[0])]
        log_w = self.log_w[keep]
        return Mixture([self.components[i] for i in keep], log_w - np.logaddexp.reduce(log_w))

    def merged(self) -> "Mixture":
        """Components within ``MERGE_DISTANCE2`` of a heavier one (in its covariance, same
        coordinates) merged into it, moment-preserving."""
        if len(self.components) == 1:
            return self
        groups = []
        for i in np.argsort(-self.log_w):
            a, _, _, coordinates = self.components[i]
            for g in groups:
                a_r, P_r, _, coordinates_r = self.components[g[0]]
                if coordinates == coordinates_r and _squared_distance(a - a_r, P_r) < MERGE_DISTANCE2:
                    g.append(i)
                    break
            else:
                groups.append([i])
        if len(groups) == len(self.components):
            return self
        components, log_w = [], []
        for g in groups:
            lw = self.log_w[g]
            total = np.logaddexp.reduce(lw)
            first = self.components[g[0]]
            if len(g) > 1:
                a, P = _mixture_moments(np.exp(lw - total), [self.components[i][:2] for i in g])
                first = (a, P, first[2], first[3])
            components.append(first)
            log_w.append(total)
        return Mixture(components, np.array(log_w))

    def moments(self, config: FilterConfig):
        """The mixture's Cartesian mean (12 + nJ,) and covariance (12 + nJ, 12 + nJ)."""
        if len(self.components) == 1:
            return _cartesian(self.components[0], config)
        return _mixture_moments(np.exp(self.log_w), [_cartesian(c, config) for c in self.components])


def _split_pass_ahead(x_f, P_f, z_next, config: FilterConfig) -> bool:
    """Whether the bank hands over before the next measurement because its range is too curved
    over the bank's fused Gaussian (x_f (12,), P_f (12, 12)) for one Gaussian
    (``handover.split_bank_passes``): the augmented filter can be split there
    (:func:`_split_components`), the bank cannot."""
    return _curvature_ratio(x_f, P_f, float(z_next[0]), float(config.R[0, 0]))[0] > SPLIT_THRESHOLD


def _split_components(mix: Mixture, range_km: float, config: FilterConfig):
    """Split each component whose coming range measurement is too curved for one Gaussian.

    Near a pass the range is quadratic across the line of sight: a relative position
    uncertain by sigma along u moves the range by about sigma^2 / (2 rho), and when that is
    many range noise sigmas the posterior has two modes, one each side (on vesta-j2 seed-1
    trial 292 the filter took the wrong side of a 28.6 km pass, with 5.7 km of relative
    uncertainty: NEES/12 from 4 to 1.4e3 in one step). A component whose ratio
    (:func:`_curvature_ratio`) exceeds ``SPLIT_THRESHOLD`` is replaced by a Gaussian sum
    along that direction (:func:`split_weights`), so that each child's ratio is about the
    threshold; the measurements then weigh the children. range_km : the coming measured
    range. Returns the mixture, or its one component when nothing was split."""
    components, log_w = [], []
    count = len(mix.components)
    for i in np.argsort(-mix.log_w):  # the heaviest first, while there is room
        c, lw = mix.components[i], mix.log_w[i]
        a, P = _cartesian(c, config)
        ratio, v = _curvature_ratio(a, P, range_km, float(config.R[0, 0]))
        parts = split_weights(ratio, MIXTURE_MAX - count + 1)
        if parts is None:
            components.append(c)
            log_w.append(lw)
            continue
        count += parts[0].size - 1
        offsets, weights, spread = parts
        P_child = P - (1.0 - spread ** 2) * np.outer(v, v)
        for m, w in zip(offsets, weights):
            with np.errstate(over="ignore", invalid="ignore"):  # (a child off the bound orbits stays Cartesian)
                components.append(_as_handed(a + m * v, P_child, c[2], config))
            log_w.append(lw + np.log(w))
    if len(components) == 1:
        return components[0]
    return Mixture(components, np.array(log_w))


def _curvature_ratio(a, P, range_km: float, range_variance: float):
    """How far the range is from linear over a component: lambda / (2 rho sigma_R), with lambda
    the largest eigenvalue (km^2) of the relative-position covariance, rho the measured range
    (km) and sigma_R the range noise (km). Returns (ratio, v): v (12 + nJ,) the state direction
    of one sigma along that eigenvector u of the relative position, v = P h / sqrt(h^T P h)
    with h^T a = u . (r1 - r2)."""
    P_rel = P[0:3, 0:3] + P[6:9, 6:9] - P[0:3, 6:9] - P[6:9, 0:3]
    lam, U = np.linalg.eigh(P_rel)
    h = np.zeros(a.size)
    h[0:3], h[6:9] = U[:, -1], -U[:, -1]
    Ph = P @ h
    variance = float(h @ Ph)
    if not variance > 0:
        return 0.0, Ph
    return float(lam[-1] / (2.0 * max(range_km, 1e-9) * np.sqrt(range_variance))), Ph / np.sqrt(variance)


def split_weights(ratio: float, max_children: int | None = None):
    """A unit Gaussian as a sum of narrower ones on a line: offsets (M,), weights (M,), spread.

    Each child has sigma ``spread`` = sqrt(SPLIT_THRESHOLD / ratio), so that its curvature
    ratio (which goes as the variance) is about the threshold, kept within [SPLIT_MIN_SPREAD,
    SPLIT_MAX_SPREAD]. The offsets lie evenly over +-3 sqrt(1 - spread^2), at most 1.5 spread
    apart, with the weights of N(0, 1 - spread^2) there, normalised, and are scaled so the sum
    has mean 0 and variance 1 exactly. ``max_children``: at most that many, wider to keep the
    spacing. Returns None at or below the threshold, or when fewer than 3 children would fit."""
    if not ratio > SPLIT_THRESHOLD:
        return None
    spread = min(SPLIT_MAX_SPREAD, max(SPLIT_MIN_SPREAD, np.sqrt(SPLIT_THRESHOLD / ratio)))
    n = int(np.ceil(2.0 * np.sqrt(1.0 - spread ** 2) / spread))  # 2n + 1 children, 1.5 spread apart over +-3 width
    if max_children is not None and 2 * n + 1 > max_children:  # fewer, wider children: the same spacing rule
        n = (max_children - 1) // 2
        if n < 1:
            return None
        spread = max(spread, 2.0 / np.sqrt(4.0 + n * n))
    width = np.sqrt(1.0 - spread ** 2)
    offsets = np.linspace(-3.0 * width, 3.0 * width, 2 * n + 1)
    weights = np.exp(-0.5 * (offsets / width) ** 2)
    weights /= weights.sum()
    offsets *= width / np.sqrt(weights @ offsets ** 2)
    return offsets, weights, spread


def _mixture_moments(w, moments):
    """:func:`liaison.mmae.mixture_moments` of a list of C (mean (n,), covariance (n, n)), symmetrised."""
    a, P = mmae.mixture_moments(w, np.array([m[0] for m in moments]), np.array([m[1] for m in moments]))
    return a, 0.5 * (P + P.T)


def _mixture_step(res: EstimateResult, k, t_start, t, mix: Mixture, dt, Q, z, config: FilterConfig, on_step,
                  replay):
    """:func:`_augmented_step` for a :class:`Mixture`: every component advances, the weights
    take each one's innovation likelihood, and step k records the mixture's moments, NIS
    and innovation (those of the prior-weighted predicted measurement, as the bank's)."""
    steps, log_w = [], []
    for c, lw in zip(mix.components, mix.log_w):
        try:
            with np.errstate(over="ignore", invalid="ignore"):  # a child far out may leave the bound orbits
                steps.append(_advance(c, k, t_start, dt, Q, z, config))
            log_w.append(lw)
        except (np.linalg.LinAlgError, FloatingPointError):  # DivergenceError too: a child that left the
            res.repairs += 1  # bound orbits or lost its covariance is dropped, as the bank drops hypotheses
    if not steps:
        raise DivergenceError(f"every component of the augmented filter diverged at step {k}")
    w_prior = np.exp(np.array(log_w) - np.logaddexp.reduce(log_w))
    res.repairs += sum(s[3] for s in steps)
    if steps[int(np.argmax(w_prior))][2]:
        res.gated_steps.append(k)
    posts = [s[1] for s in steps]
    e_i, S_i = np.array([p.innovation[0] for p in posts]), np.array([p.S[0] for p in posts])
    z_pred = np.array([p.z_pred[0] for p in posts])
    loglik = _fit_loglik(e_i, S_i) if config.handover.split_keep_modes else ukf.gaussian_loglik(e_i, S_i)
    loglik = np.where(np.isfinite(loglik), loglik, -np.inf) if np.any(np.isfinite(loglik)) else np.zeros(loglik.size)
    log_w = mmae.bayes_update(np.log(w_prior), loglik)
    nis, e = _fused_innovation(w_prior, z_pred, S_i, np.asarray(z, float))
    mix = Mixture([s[0] for s in steps], log_w).merged().pruned()
    a_c, P_c = mix.moments(config)
    several = config.handover.split_keep_modes and len(mix.components) > 1
    if config.handover.pass_check and _past_farthest_range(replay[1], k) and not several:
        mix, a_c, P_c = _pass_check(res, k, mix, a_c, P_c, replay, config)
    if isinstance(mix, Mixture) and len(mix.components) == 1:
        mix = mix.components[0]
    _record_handed(res, k, t, a_c, P_c, a_c, P_c, nis, e, on_step)
    return mix


def _fit_loglik(e, S):
    """The components' weights' log-likelihood with ``handover.split_keep_modes``: -0.5 e^T S^-1 e,
    e (C, 2), S (C, 2, 2) -> (C,). The Gaussian log-likelihood's 0.5 log det S is left out: far
    from a pass every component fits the data alike, and that term then moves the weight, step
    after step, to the components with the smallest predicted covariance (docs/method.md,
    "Keeping the modes")."""
    return -0.5 * np.einsum("ci,ci->c", e, np.linalg.solve(S, e[..., None])[..., 0])


def _warm_starts(res: EstimateResult, config: FilterConfig) -> tuple:
    """The checks' warm starts (``handover.pass_check_warm_start``): the last accepted batch
    fit's (x0, J), when there is one (docs/method.md, "Warm start and bank check")."""
    return (res.last_fit,) if config.handover.pass_check_warm_start and res.last_fit is not None else ()


def _bank_check(res: EstimateResult, k, x_f, P_f, J_f, config: FilterConfig, replay):
    """The pass check in the bank stage (``handover.bank_check``): at the first step past a
    farthest range, once the measurements span ``batch_min_periods`` orbits, the bank's fused
    state x_f (12,) is tested against the batch fit of measurements 1..k (:func:`_batch_start`,
    started from the fused states so far and J_f, with the pass check's warm start). Returns the
    fit's (a, P) when it passes its test and x_f lies beyond the chi-square limit at
    ``PASS_CHECK_ALPHA`` (12 dof) from it in the bank's own fused covariance P_f (the bank has
    diverged: it hands over at once, from the fit), else None. On vesta-j2j3 seed-1 trial 293
    the bank's NEES was about 9000 over steps 60-146, until a hand-over at step 147 whose
    batch start agreed with a fit started from the truth."""
    if not (_past_farthest_range(replay[1], k) and _batch_arc_ready(k, replay, config)):
        return None
    started = _batch_start(res, k, J_f, res.x[:k + 1], *replay, config, warm_starts=_warm_starts(res, config))
    if started is None or _squared_distance(x_f - started[0][:12], P_f) <= chi2.isf(PASS_CHECK_ALPHA, 12):
        return None
    return started


def _replay_from_t0(res: EstimateResult, k, a, P, times, z, x0, P0, t0, config: FilterConfig):
    """The augmented filter restarted at t0 and run over measurements 1..k (unrecorded).

    Used when coefficients off the grid join at the hand-over. The bank ran with them at
    their prior mean, so its states carry the error of that mismatch, uncorrelated with
    them and beyond its covariance (measured: NEES/12 of 57-1550 at the hand-over on four
    vesta-c22 trials, against about 1 when their true values are known). Restarting from
    the filter's own initial estimate (x0, P0), with the bank's J (a[12:], its covariance
    inflated) and the priors, uncorrelated with x0, gives a state at step k consistent with
    every coefficient's uncertainty. The bank's grid estimate absorbed the off-grid error
    too (vesta-c22, seed 1, trial 26: J2 29 of the bank's sigmas off at the hand-over), so
    its prior is the consider covariance of :func:`liaison.augmented.considered_prior`,
    from the variational sensitivities of measurements 1..k at (x0, J): on the 5 worst of
    30 trials it brought the steady NEES/12 from 3-450 down to 0.5-4.6. The bank's J uses
    measurements 1..k again: its inflation (``handover.inflation``, 3: 9 times the
    variance) keeps that mild. Returns the ``handed`` tuple at step k.
    """
    rule = config.handover
    n = a.size
    x0 = np.asarray(x0, float)
    a0 = np.concatenate([x0, a[12:]])
    dts = np.diff(np.concatenate([[t0], times[:k]]))
    Pa = np.zeros((n, n))
    Pa[:12, :12] = P0
    Pa[12:, 12:] = P[12:, 12:]
    if config.off_grid:
        X, D = variational.trajectory_sensitivities(x0, a[12:], config.names, config.fixed, dts, config.mu,
                                                    config.radius, config.substeps, t0=t0, omega=config.omega,
                                                    W0=config.W0)
        H = variational.measurement_jacobian(X) @ D  # (k, 2, n): the first k measurements against [x0, J]
        nG = len(config.grid.names)
        Pa[12:, 12:] = augmented.considered_prior(H, 1.0 / np.diag(config.R), P0, P[12:12 + nG, 12:12 + nG],
                                                  P[12 + nG:, 12 + nG:])
    handed = _as_handed(a0, Pa, _aug_config(config, rule), config)
    t_prev, dt_Q, Q = t0, None, None
    for j in range(1, k + 1):
        dt = times[j - 1] - t_prev
        if dt != dt_Q:
            Q, dt_Q = process_noise(dt, config.sigma_a2), dt
        handed, _, _, repairs = _advance(handed, j, t_prev, dt, Q, z[j - 1], config)
        res.repairs += repairs
        t_prev = times[j - 1]
    return handed


def _aug_config(config: FilterConfig, rule) -> augmented.AugmentedConfig:
    """The augmented filter's configuration: every estimated coefficient in the state."""
    return augmented.AugmentedConfig(
        names=config.names, fixed=config.fixed,
        weights=augmented.augmented_weights(len(config.names), rule.alpha, rule.beta, rule.kappa),
        omega=config.omega, W0=config.W0)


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


def _rotates(model) -> bool:
    """Whether the bank's model (J2, J3, C22, S22) has a tesseral term, so turns with the body."""
    return bool(np.any(model[2] != 0.0) or np.any(model[3] != 0.0))


def rotating_bank_step(x, P, dt, t, model, Q, z, config: FilterConfig) -> ukf.BankStep:
    """:func:`liaison.ukf.bank_step` for a bank whose model has C22/S22: the field turns.

    x : (M, 12) km, km/s;  P : (M, 12, 12);  dt : s;  t : s, absolute time of the step's start;
    model : (J2, J3, C22, S22), four (M,) arrays;  Q : (12, 12);  z : (2,) km, km/s.
    Through the compiled :func:`liaison._kernels.bank_step_rotating` when Numba is there;
    hypotheses whose Cholesky factor fails there (and every one without Numba) through
    :func:`rotating_bank_step_numpy`, which repairs and counts them. UKF only.
    """
    if not _kernels.AVAILABLE:
        return rotating_bank_step_numpy(x, P, dt, t, model, Q, z, config)
    J2, J3, C22, S22 = (np.ascontiguousarray(np.broadcast_to(np.asarray(c, float), x.shape[:1])) for c in model)
    w = config.weights
    x_pred, P_pred, x_post, P_post, z_pred, S, e, loglik, ok = _kernels.bank_step_rotating(
        np.ascontiguousarray(x), np.ascontiguousarray(P), J2, J3, C22, S22, np.asarray(z, float), float(t), float(dt),
        float(config.mu), float(config.radius), float(config.omega), float(config.W0), Q, config.R, w.spread, w.w,
        w.extra, int(config.substeps), RKN_A, RKN_C, RKN_B, RKN_BBAR)
    repairs = 0
    if not ok.all():
        bad = ~ok
        redo = rotating_bank_step_numpy(x[bad], P[bad], dt, t, (J2[bad], J3[bad], C22[bad], S22[bad]), Q, z, config)
        x_pred[bad], P_pred[bad] = redo.x_pred, redo.P_pred
        x_post[bad], P_post[bad], z_pred[bad], S[bad] = redo.post.x, redo.post.P, redo.post.z_pred, redo.post.S
        e[bad], loglik[bad] = redo.post.innovation, redo.post.loglik
        repairs = redo.repairs
    return ukf.BankStep(x_pred=x_pred, P_pred=P_pred, repairs=repairs,
                        post=ukf.Update(x=x_post, P=P_post, innovation=e, S=S, z_pred=z_pred, loglik=loglik))


def rotating_bank_step_numpy(x, P, dt, t, model, Q, z, config: FilterConfig) -> ukf.BankStep:
    """The NumPy reference of :func:`rotating_bank_step` (same arguments): the generic
    unscented prediction (:func:`liaison.ukf.predict`) with the rotating propagator, then
    :func:`liaison.ukf.update`."""
    J2, J3, C22, S22 = (np.broadcast_to(np.asarray(c, float), x.shape[:1]) for c in model)

    def flow(chi):  # (M, 25, 12) -> the same after dt
        M, n_pts, _ = chi.shape
        sc = np.concatenate([chi[..., 0:6], chi[..., 6:12]], axis=1).reshape(-1, 6)  # (M * 2 n_pts, 6)
        flat = np.ascontiguousarray(sc.T)

        def per_point(c):
            return np.repeat(c, 2 * n_pts)

        r, v = propagate_components(flat[:3], flat[3:], dt, config.mu, config.radius, per_point(J2), per_point(J3),
                                    config.substeps, C22=per_point(C22), S22=per_point(S22), t=t, omega=config.omega,
                                    W0=config.W0)
        moved = np.concatenate([r, v]).T.reshape(M, 2 * n_pts, 6)
        return np.concatenate([moved[:, :n_pts], moved[:, n_pts:]], axis=-1)

    pred = ukf.predict(np.asarray(x, float), np.asarray(P, float), flow, Q, config.weights)
    return ukf.BankStep(x_pred=pred.x, P_pred=pred.P, post=ukf.update(pred, z, config.R, Q, config.weights),
                        repairs=pred.repairs)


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


def _fused_innovation(w_prior, z_pred, S, z):
    """NIS and innovation (2,) of the predicted measurement of a bank or mixture (its moments,
    prior weights): w_prior (N,), z_pred (N, 2), S (N, 2, 2), z (2,)."""
    z_hat, S = mmae.mixture_moments(w_prior, z_pred, S)
    e = z - z_hat
    return float(e @ np.linalg.solve(S, e)), e


def _start_result(K, grid: mmae.Grid, x0, P0, t0, config: FilterConfig) -> EstimateResult:
    """An :class:`EstimateResult` with preallocated per-step arrays and step 0 filled in
    (the off-grid coefficients at their prior)."""
    nJ = len(config.names)
    w = np.full(grid.size, 1.0 / grid.size)
    J0 = w @ grid.values
    J0, sJ0 = config.with_priors(J0, np.sqrt(w @ (grid.values - J0) ** 2))
    res = EstimateResult(
        J_names=config.names, t=np.empty(K + 1), x=np.empty((K + 1, 12)), P=np.empty((K + 1, 12, 12)),
        J=np.empty((K + 1, nJ)), sigma_J=np.empty((K + 1, nJ)), psi=np.empty(K + 1),
        nis=np.empty(K), innovation=np.empty((K, 2)), grids=[(0, grid.axes)],
    )
    res.t[0], res.x[0], res.P[0], res.J[0], res.sigma_J[0], res.psi[0] = t0, x0, P0, J0, sJ0, 100.0
    return res


def _record(res: EstimateResult, k, t, x, P, J, sJ, psi, nis, innovation) -> None:
    """Store the fused estimate of step k (and the innovation of measurement k)."""
    res.t[k], res.x[k], res.P[k], res.J[k], res.sigma_J[k], res.psi[k] = t, x, P, J, sJ, psi
    res.nis[k - 1], res.innovation[k - 1] = nis, innovation
