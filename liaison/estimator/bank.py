"""The MMAE bank: one filter per (J2, J3) hypothesis, Bayes weights, fusion, Psi(t) refinement.

Each step (:func:`step`) predicts and updates every hypothesis at once, through one of the
steps beside each other here: the zonal model through :func:`zonal_bank_step` (the fused
Numba kernel) and :func:`zonal_bank_step_numpy` (its NumPy reference, ``ukf.predict_bank`` +
``ukf.update``), or :func:`liaison.ekf.bank_step` (the EKF); a model with C22/S22, whose
field turns with the body, through :func:`rotating_bank_step` (kernel) and
:func:`rotating_bank_step_numpy` (its reference). Then the close-approach
gate, the Bayes update of the log-weights and the MMSE fusion (:mod:`liaison.mmae`), and,
while Psi is below its threshold, the grid's refinement (the paper's rule or the robust
one) unless the stop rule has ended them. :func:`run` steps the bank until it hands over
(:mod:`liaison.estimator.handover`) or the series ends. Units: km, s.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from liaison import _kernels, _mmae_kernels, ekf, mmae, ukf
from liaison.dynamics import RKN_A, RKN_B, RKN_BBAR, RKN_C, propagate_components
from liaison.errors import Cancelled, DivergenceError
from liaison.estimator import checks, handover
from liaison.estimator.results import History, ProcessNoise, Series
from liaison.estimator.settings import FilterConfig
from liaison.measurements import close_approach


@dataclass(frozen=True)
class BankState:
    """The bank between steps: states x (N, 12) km, km/s, covariances P (N, 12, 12), log-weights
    log_w (N,), the grid and its values J_bank (N, nG), the model (J2, J3, C22, S22) of each
    hypothesis (four (N,) arrays), and ``held``: steps in a row with Psi at or above the threshold."""

    x: np.ndarray
    P: np.ndarray
    log_w: np.ndarray
    grid: mmae.Grid
    J_bank: np.ndarray
    model: tuple
    held: int = 0

    @classmethod
    def initial(cls, series: Series, config: FilterConfig) -> "BankState":
        N = config.grid.size
        J_bank = config.grid.values
        return cls(x=np.tile(np.asarray(series.x0, float), (N, 1)), P=np.tile(np.asarray(series.P0, float), (N, 1, 1)),
                   log_w=mmae.uniform_log_weights(N), grid=config.grid, J_bank=J_bank,
                   model=config.field_coefficients(J_bank))


@dataclass(frozen=True)
class Outcome:
    """What a run of the bank gives: its state after the last step it ran (``step``), the
    hand-over it asks for (None: it ran to the end), and what happened on the way."""

    state: BankState
    step: int
    request: handover.Request | None
    before_pass: BankState | None  # the state to resume from if a hand-over before a pass fails at once
    refine_steps: tuple
    grids: tuple  # (step, axes) of every refined grid
    stop_step: int | None
    gated_steps: tuple
    repairs: int
    fits: tuple  # BatchFit records of the bank check
    last_fit: tuple | None


def run(series: Series, config: FilterConfig, state: BankState, k_first: int, history: History, noise: ProcessNoise,
        refinements: int = 0, stop_step=None, last_fit=None, on_step=None, should_stop=None) -> Outcome:
    """Step the bank from step k_first until it hands over or the series ends, recording each
    step's fused estimate in ``history``. When the bank resumes (a hand-over before a pass
    that failed at once): ``refinements``, how many it made before, and ``stop_step``, the
    step at which the stop rule ended them (None: not yet); ``last_fit``, the last accepted
    batch fit's (x0, J) (the bank check's warm start)."""
    refine_steps, grids, gated, fits, repairs = [], [], [], [], 0
    K = series.K
    for k in range(k_first, K + 1):
        if should_stop is not None and should_stop():
            raise Cancelled(f"stopped before step {k}")
        t_start = series.t_start(k)
        dt = series.times[k - 1] - t_start
        z = series.z[k - 1]
        posterior, w_prior, w, post, step_repairs, was_gated = step(state, dt, t_start, noise(dt), z, config)
        repairs += step_repairs
        if was_gated:
            gated.append(k)
        x_f, P_f, J_f, sJ_f = mmae.fuse(w, posterior.x, posterior.P, posterior.J_bank)
        psi_k = mmae.psi(w)
        J_all, sJ_all = config.with_priors(J_f, sJ_f)
        history.record(k, series.times[k - 1], x_f, P_f, J_all, sJ_all, psi_k,
                       *mmae.fused_innovation(w_prior, post.z_pred, post.S, z))
        request, before, check = _hand_over_due(series, config, k, posterior, w, x_f, P_f, J_f, sJ_f,
                                                refinements + len(refine_steps), history, last_fit, should_stop)
        if check is not None:
            fits.append(check.record)
            last_fit = check.fit or last_fit
        if request is not None:
            _report(on_step, k, K, series, psi_k, J_all, sJ_all, False, "handover")
            return Outcome(posterior, k, request, before, tuple(refine_steps), tuple(grids), stop_step, tuple(gated),
                           repairs, tuple(fits), last_fit)
        held = posterior.held + 1 if psi_k >= config.psi_threshold else 0
        if stop_step is None and stop_refining(config.stop_rule, held):
            stop_step = k
        refined = posterior.grid.size > 1 and psi_k < config.psi_threshold and stop_step is None
        if refined:
            new_grid = mmae.refine(posterior.grid, w, J_f, sJ_f, config.refinement)
            if stop_refining(config.stop_rule, held, posterior.grid, new_grid):
                stop_step, refined = k, False
        state = replace(posterior, held=held)
        if refined:
            state = _refined(state, new_grid, x_f, P_f, J_f, config)
            refine_steps.append(k)
            grids.append((k, new_grid.axes))
        _report(on_step, k, K, series, psi_k, J_all, sJ_all, refined, "bank")
    return Outcome(state, K, None, None, tuple(refine_steps), tuple(grids), stop_step, tuple(gated), repairs,
                   tuple(fits), last_fit)


def _hand_over_due(series: Series, config: FilterConfig, k, posterior: BankState, w, x_f, P_f, J_f, sJ_f,
                   n_refinements: int, history: History, last_fit, should_stop=None):
    """(request or None, the state to resume from or None, the bank check's fit or None) at step k."""
    rule = config.handover
    if rule is None:
        return None, None, None
    request = lambda reason, checked=None: handover.Request(k, w, posterior.x, posterior.P, posterior.J_bank,  # noqa: E731
                                                            posterior.grid, reason, checked)
    if handover.due(rule, posterior.grid, w, J_f, sJ_f, n_refinements):
        return request("localised"), None, None
    if k < series.K and rule.split is not None and rule.split.bank_hands_over and \
            handover.before_pass(x_f, P_f, series.z[k], config):
        return request("before a pass"), posterior, None
    if config.experimental.bank_check:
        checked = checks.bank_check(series, k, x_f, P_f, J_f, history.x[:k + 1], config, last_fit, should_stop)
        if checked is not None:
            found, diverged = checked
            return (request("bank check", found) if diverged else None), None, found
    return None, None, None


def step(state: BankState, dt, t_start, Q, z, config: FilterConfig):
    """One predict + update of every hypothesis over dt (s) from t_start (s), with z (2,).

    Returns (the posterior state, the prior weights (N,), the posterior weights (N,), the
    update (:class:`liaison.ukf.Update`), repairs, gated): at a close approach
    (``ukf.close_approach_gate``) the measurement is not used and the prediction and the
    weights are kept."""
    if _rotates(state.model):
        result = rotating_bank_step(state.x, state.P, dt, t_start, state.model, Q, z, config)
    else:
        zonal_step = ekf.bank_step if config.filter == "ekf" else zonal_bank_step
        result = zonal_step(state.x, state.P, dt, state.model[0], state.model[1], config.mu, config.radius,
                            Q, config.R, z, config.weights, config.substeps)
    post, repairs = result.post, result.repairs
    w_prior = np.exp(state.log_w)
    if config.close_approach_gate > 0 and close_approach(result.x_pred, result.P_pred, w_prior,
                                                         config.close_approach_gate):
        return replace(state, x=result.x_pred, P=result.P_pred), w_prior, w_prior, post, repairs, True
    finite = _finite_states(post.x, post.P)
    loglik, dropped = _finite_loglik(post, finite)
    log_w = mmae.bayes_update(state.log_w, loglik)
    w = np.exp(log_w)
    x, P = post.x, post.P
    if config.update_iterations and config.filter == "ukf":  # ukf.* settings: the UKF's own
        x, P = _iterate_update(result, z, config, finite)
    if dropped:
        x, P = _replace_nonfinite(x, P, w)
    return replace(state, x=x, P=P, log_w=log_w), w_prior, w, post, repairs + dropped, False


def _refined(state: BankState, grid: mmae.Grid, x_f, P_f, J_f, config: FilterConfig) -> BankState:
    """The bank on a refined grid: states re-seeded from the fused estimate (x_f (12,), P_f),
    conditioned on J with the robust rule, weights uniform again."""
    N = grid.size
    J_new = grid.values
    if config.refinement == "robust":
        x, _ = mmae.conditional_states(state.x, state.J_bank, J_new, x_f, J_f)
    else:
        x = np.tile(x_f, (N, 1))
    return replace(state, x=x, P=np.tile(P_f, (N, 1, 1)), log_w=mmae.uniform_log_weights(N), grid=grid, J_bank=J_new,
                   model=config.field_coefficients(J_new))


def _report(on_step, k, K, series: Series, psi, J, sJ, refined: bool, stage: str) -> None:
    if on_step is not None:
        on_step({"step": k, "steps": K, "t": float(series.times[k - 1]), "psi": psi, "J": J.tolist(),
                 "sigma_J": sJ.tolist(), "refined": bool(refined), "stage": stage})


def stop_refining(rule, held: int, grid=None, new_grid=None) -> bool:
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


def _rotates(model) -> bool:
    """Whether the bank's model (J2, J3, C22, S22) has a tesseral term, so turns with the body."""
    return bool(np.any(model[2] != 0.0) or np.any(model[3] != 0.0))


def zonal_bank_step(x, P, dt, J2, J3, mu, R_body, Q, Rm, z, weights: ukf.Weights, substeps: int = 1) -> ukf.BankStep:
    """One step of a bank with a zonal model: :func:`liaison.ukf.predict_bank` then
    :func:`liaison.ukf.update`, through the fused kernel when available.

    Shapes as :func:`liaison.ukf.predict_bank`; ``Rm`` (2, 2), ``z`` (2,). The fused Numba kernel of
    :mod:`liaison._kernels` computes the same sums (``tests/test_ukf_kernel.py`` checks
    them to round-off); hypotheses whose Cholesky factor fails there are recomputed by
    the NumPy path, which repairs and counts them.
    """
    if not _kernels.AVAILABLE:
        return zonal_bank_step_numpy(x, P, dt, J2, J3, mu, R_body, Q, Rm, z, weights, substeps)
    J2, J3 = _per_hypothesis(J2, x.shape[0]), _per_hypothesis(J3, x.shape[0])
    x_pred, P_pred, x_post, P_post, z_pred, S, e, loglik, ok = _kernels.bank_step(
        np.ascontiguousarray(x), np.ascontiguousarray(P), J2, J3, np.asarray(z, float), float(dt), float(mu),
        float(R_body), Q, Rm, weights.spread, weights.w, weights.extra, int(substeps), RKN_A, RKN_C, RKN_B, RKN_BBAR)
    step = ukf.BankStep(x_pred=x_pred, P_pred=P_pred, repairs=0,
                        post=ukf.Update(x=x_post, P=P_post, innovation=e, S=S, z_pred=z_pred, loglik=loglik))
    return _with_redone(step, ok, lambda bad: zonal_bank_step_numpy(x[bad], P[bad], dt, J2[bad], J3[bad], mu, R_body,
                                                                    Q, Rm, z, weights, substeps))


def _per_hypothesis(c, n: int) -> np.ndarray:
    """A coefficient as the kernels take it: a contiguous (n,) float array (a scalar is repeated)."""
    if isinstance(c, np.ndarray) and c.shape == (n,) and c.dtype == float and c.flags.c_contiguous:
        return c
    return np.ascontiguousarray(np.broadcast_to(np.asarray(c, float), (n,)))


def _with_redone(step: ukf.BankStep, ok: np.ndarray, redo) -> ukf.BankStep:
    """The kernel's step with the hypotheses whose Cholesky factor failed there (``ok`` (N,)
    False) recomputed by ``redo(bad)``, the NumPy path, which repairs and counts them."""
    if ok.all():
        return step
    bad = ~ok
    again, post = redo(bad), step.post
    step.x_pred[bad], step.P_pred[bad] = again.x_pred, again.P_pred
    post.x[bad], post.P[bad], post.z_pred[bad], post.S[bad] = again.post.x, again.post.P, again.post.z_pred, again.post.S
    post.innovation[bad], post.loglik[bad] = again.post.innovation, again.post.loglik
    return replace(step, repairs=again.repairs)


def zonal_bank_step_numpy(x, P, dt, J2, J3, mu, R_body, Q, Rm, z, weights, substeps) -> ukf.BankStep:
    """The NumPy reference of :func:`zonal_bank_step` (same arguments)."""
    pred = ukf.predict_bank(x, P, dt, J2, J3, mu, R_body, Q, weights, substeps)
    return ukf.BankStep(x_pred=pred.x, P_pred=pred.P, post=ukf.update(pred, z, Rm, Q, weights), repairs=pred.repairs)


def rotating_bank_step(x, P, dt, t, model, Q, z, config: FilterConfig) -> ukf.BankStep:
    """:func:`zonal_bank_step` for a bank whose model has C22/S22: the field turns.

    x : (M, 12) km, km/s;  P : (M, 12, 12);  dt : s;  t : s, absolute time of the step's start;
    model : (J2, J3, C22, S22), four (M,) arrays;  Q : (12, 12);  z : (2,) km, km/s.
    Through the compiled :func:`liaison._kernels.bank_step_rotating` when Numba is there;
    hypotheses whose Cholesky factor fails there (and every one without Numba) through
    :func:`rotating_bank_step_numpy`, which repairs and counts them. UKF only.
    """
    if not _kernels.AVAILABLE:
        return rotating_bank_step_numpy(x, P, dt, t, model, Q, z, config)
    J2, J3, C22, S22 = (_per_hypothesis(c, x.shape[0]) for c in model)
    w = config.weights
    x_pred, P_pred, x_post, P_post, z_pred, S, e, loglik, ok = _kernels.bank_step_rotating(
        np.ascontiguousarray(x), np.ascontiguousarray(P), J2, J3, C22, S22, np.asarray(z, float), float(t), float(dt),
        float(config.mu), float(config.radius), float(config.omega), float(config.W0), Q, config.R, w.spread, w.w,
        w.extra, int(config.substeps), RKN_A, RKN_C, RKN_B, RKN_BBAR)
    step = ukf.BankStep(x_pred=x_pred, P_pred=P_pred, repairs=0,
                        post=ukf.Update(x=x_post, P=P_post, innovation=e, S=S, z_pred=z_pred, loglik=loglik))
    return _with_redone(step, ok, lambda bad: rotating_bank_step_numpy(x[bad], P[bad], dt, t, (J2[bad], J3[bad],
                                                                       C22[bad], S22[bad]), Q, z, config))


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


def _finite_loglik(post: ukf.Update, finite: np.ndarray):
    """Log-likelihoods with non-finite hypotheses set to -inf; returns (loglik, count).
    finite (N,): :func:`_finite_states` of the posterior."""
    ok = np.isfinite(post.loglik) & finite
    if ok.all():
        return post.loglik, 0
    if not ok.any():
        raise DivergenceError("every hypothesis produced a non-finite state or likelihood")
    return np.where(ok, post.loglik, -np.inf), int((~ok).sum())


def _iterate_update(step, z, config: FilterConfig, ok: np.ndarray):
    """The bank's posterior refined by :func:`liaison.ukf.iterated_bank_update`, for the
    hypotheses whose unscented posterior is finite (ok (N,); the others are re-seeded later)."""
    post, n = step.post, config.update_iterations
    if ok.all():  # the usual case: no masked copies of the bank
        return ukf.iterated_bank_update(step.x_pred, step.P_pred, post.x, post.P, z, config.R, n)
    x, P = post.x.copy(), post.P.copy()
    x[ok], P[ok] = ukf.iterated_bank_update(step.x_pred[ok], step.P_pred[ok], post.x[ok], post.P[ok], z, config.R, n)
    return x, P


def _finite_states(x, P) -> np.ndarray:
    """(N,) True where hypothesis n's state (N, 12) and covariance (N, 12, 12) are finite."""
    if _mmae_kernels.AVAILABLE:
        return _mmae_kernels.finite_states(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(P, dtype=float))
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
