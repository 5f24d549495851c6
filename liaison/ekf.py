"""Extended Kalman filter: the bank of hypotheses and the augmented state [x, J].

The alternative to :mod:`liaison.ukf` selected by ``estimator.filter = "ekf"`` (issue 8,
item 4: the UKF against the EKF in the same Monte Carlo, on the same seeds). Same
dynamics, noise and measurement model as the UKF; only the way the mean and covariance
are carried through the nonlinear maps differs (docs/method.md, "EKF"):

    x_pred = f(x),   P_pred = Phi P Phi^T + Q,
    S = H P_pred H^T + R,   K = P_pred H^T S^-1,   e = z - h(x_pred),
    x_post = x_pred + K e,   P_post = (I - K H) P_pred (I - K H)^T + K R K^T,

with f the RKN8 step the UKF propagates its sigma points with (same tableau, same
substeps), Phi = df/dx its exact derivative from the variational equations
(:func:`liaison.variational.step_with_stm`), Q the same process noise
(:func:`liaison.dynamics.process_noise`), H = dh/dx at x_pred
(:func:`liaison.variational.measurement_jacobian`) and the log-likelihood of the
innovation with :func:`liaison.ukf.gaussian_loglik`. The posterior is symmetrised.

Bank axis first, like :func:`liaison.estimator.bank.zonal_bank_step`: ``M`` hypotheses, each with its own
fixed (J2, J3) in the dynamics. The augmented filter carries J as constant states: its
transition matrix is [[Phi, dX/dJ], [0, I]]. With ``iterations >= 1`` its update is the
iterated EKF (Gauss-Newton on the posterior mode, h re-linearised at each iterate): the
counterpart of the UKF path's iterated posterior-linearisation update; 0 and 1 are the
plain EKF update. No Cholesky factor is formed, so no covariance is ever repaired
(``repairs`` is 0).

Units: km, km/s, s; J dimensionless.
"""

from __future__ import annotations

import numpy as np

from liaison import ukf, variational
from liaison.augmented import AugmentedConfig, coefficient_columns
from liaison.layout import L_STATE
from liaison.measurements import close_approach, range_rangerate
from liaison.variational import measurement_jacobian


def _symmetric(P):
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def predict_bank(x, P, dt, J2, J3, mu, R_body, Q, substeps: int = 1):
    """EKF prediction of every hypothesis: (M, 12), (M, 12, 12) -> x_pred, P_pred, Phi.

    J2, J3 : (M,) each hypothesis' dynamics coefficients;  Q : (12, 12) over dt.
    """
    M = x.shape[0]
    J2 = np.broadcast_to(np.asarray(J2, float), (M,))
    J3 = np.broadcast_to(np.asarray(J3, float), (M,))
    x_pred, Phi, _ = variational.step_with_stm(x, dt, mu, R_body, J2, J3, substeps)
    return x_pred, _symmetric(Phi @ P @ np.swapaxes(Phi, 1, 2) + Q), Phi


def update_linear(x_pred, P_pred, z_pred, H, z, Rm, x_lin=None) -> ukf.Update:
    """Kalman update of a stack with the measurement model h(x) ~ z_pred + H (x - x_lin).

    x_pred : (M, L);  P_pred : (M, L, L);  z_pred : (M, m) h at ``x_lin``;  H : (M, m, L)
    z : (m,);  Rm : (m, m);  x_lin : (M, L) linearisation point, default x_pred

    Joseph form P = (I - K H) P_pred (I - K H)^T + K R K^T, symmetrised; the innovation
    is e = z - z_pred - H (x_pred - x_lin) (z - h(x_pred) when x_lin = x_pred).
    """
    M, L = x_pred.shape
    Ht = np.swapaxes(H, 1, 2)
    PHt = P_pred @ Ht  # (M, L, m)
    S = _symmetric(H @ PHt + Rm)
    S_inv = ukf._inv2(S) if S.shape[-1] == 2 else np.linalg.inv(S)
    K = PHt @ S_inv
    z_lin = z_pred if x_lin is None else z_pred + np.einsum("mij,mj->mi", H, x_pred - x_lin)
    e = np.asarray(z, float) - z_lin
    x_post = x_pred + np.einsum("mij,mj->mi", K, e)
    IKH = np.eye(L) - K @ H
    P_post = _symmetric(IKH @ P_pred @ np.swapaxes(IKH, 1, 2) + K @ Rm @ np.swapaxes(K, 1, 2))
    return ukf.Update(x=x_post, P=P_post, innovation=e, S=S, z_pred=z_lin,
                      loglik=ukf.gaussian_loglik(e, S, S_inv))


def update(x_pred, P_pred, z, Rm) -> ukf.Update:
    """EKF update of a bank with one range/range-rate measurement: (M, 12), (M, 12, 12)."""
    return update_linear(x_pred, P_pred, range_rangerate(x_pred), measurement_jacobian(x_pred), z, Rm)


def bank_step(x, P, dt, J2, J3, mu, R_body, Q, Rm, z, weights=None, substeps: int = 1) -> ukf.BankStep:
    """EKF predict + update of the whole bank: the arguments and result of
    :func:`liaison.estimator.bank.zonal_bank_step` (``weights`` is accepted for the same call and unused)."""
    x_pred, P_pred, _ = predict_bank(np.asarray(x, float), np.asarray(P, float), dt, J2, J3, mu, R_body, Q,
                                     substeps)
    return ukf.BankStep(x_pred=x_pred, P_pred=P_pred, post=update(x_pred, P_pred, z, Rm), repairs=0)


def augmented_transition(a, dt, mu, radius, config: AugmentedConfig, substeps: int):
    """f and its Jacobian for the augmented state: a (12 + nJ,) -> a_pred, F (L, L).

    J is constant: a_pred = [x(dt; x, J), J], F = [[Phi, dX/dJ], [0, I]].
    """
    J2, J3 = coefficient_columns(a[None], config)
    X, Phi, dXdJ = variational.step_with_stm(a[None, :L_STATE], dt, mu, radius, J2, J3, substeps, config.names)
    L = a.size
    F = np.eye(L)
    F[:L_STATE, :L_STATE] = Phi[0]
    F[:L_STATE, L_STATE:] = dXdJ[0]
    return np.concatenate([X[0], a[L_STATE:]]), F


def iterated_update(x, P, z, Rm, iterations: int) -> ukf.Update:
    """The (iterated) EKF update of one augmented state: x (L,), P (L, L), z (2,).

    Iterate i linearises h at x_i (x_0 = x) and updates the prior (x, P) with that model:
    x_{i+1} = x + K_i (z - h(x_i) - H_i (x - x_i)). One iteration is the EKF update.
    """
    L = x.size
    xi = x
    for _ in range(max(int(iterations), 1)):
        H = np.zeros((1, 2, L))
        H[0, :, :L_STATE] = measurement_jacobian(xi[:L_STATE])
        post = update_linear(x[None], P[None], range_rangerate(xi[None, :L_STATE]), H, z, Rm, x_lin=xi[None])
        xi = post.x[0]
    return post


def augmented_step(a, P, dt, mu, radius, Q, Rm, z, config: AugmentedConfig, substeps: int,
                   gate: float = 0.0, nis_gate: float = 0.0, iterations: int = 0, rule: str = "cubature"):
    """EKF predict over ``dt`` and update with ``z``: the contract of
    :func:`liaison.augmented.augmented_step` (same arguments and returns).

    ``iterations`` >= 2 iterates the update (:func:`iterated_update`); ``rule`` (the UKF
    path's quadrature) has no EKF meaning and is ignored. The close-approach gate and the
    NIS gate are applied exactly as on the UKF path: on the prediction, then on the
    update's innovation and S; a gated step keeps the prediction.

    Returns
    -------
    a_post, P_post, prediction (:class:`liaison.ukf.Prediction` with no sigma points),
    update (:class:`liaison.ukf.Update`), gated (bool), repairs (0)
    """
    a = np.asarray(a, float)
    L = a.size
    Qa = np.zeros((L, L))
    Qa[:L_STATE, :L_STATE] = Q
    a_pred, F = augmented_transition(a, dt, mu, radius, config, substeps)
    P_pred = _symmetric(F @ P @ F.T + Qa)
    pred = ukf.Prediction(chi0=a_pred[None], D=np.zeros((1, 0, L)), x=a_pred[None], P=P_pred[None], repairs=0)
    post = iterated_update(a_pred, P_pred, np.asarray(z, float), Rm, iterations)
    gated = gate > 0 and close_approach(pred.x[:, :L_STATE], pred.P[:, :L_STATE, :L_STATE], np.ones(1), gate)
    if nis_gate > 0 and not gated:
        e = post.innovation[0]
        gated = bool(e @ np.linalg.solve(post.S[0], e) > nis_gate)
    if gated:
        return a_pred, P_pred, pred, post, True, 0
    return post.x[0], post.P[0], pred, post, False, 0
