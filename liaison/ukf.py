"""Scaled unscented Kalman filter for a whole bank of hypotheses at once.

Equations follow the paper (AAS 26-685, "UKF with LiAISON"), which follows Wan & van
der Merwe (2000): lambda = alpha^2 (L + kappa) - L, Wm0 = lambda/(L+lambda),
Wc0 = Wm0 + 1 - alpha^2 + beta, Wi = 1/(2(L+lambda)).

Bank axis convention, named once: ``(model, sigma, state)``; ``M`` hypotheses, ``L = 12``
states, ``2L`` non-central sigma points.

Numerical guard
---------------
With alpha = 0.01 the central weight is Wm0 = -9999 and the textbook sums cancel
catastrophically. We evaluate the *same* sums in deviation form: with
D_i = chi_i - chi_0 (propagated sigma point minus propagated central point) and the
identity sum_i Wm_i = 1,

    x_pred = chi_0 + sum_{i>=1} W D_i
    P_pred = sum_{i>=1} W D_i D_i^T + (beta - alpha^2) d d^T + Q,   d = sum_{i>=1} W D_i

which is algebraically equal to the paper's expression but has only positive weights
(for beta >= alpha^2), so it is positive semi-definite by construction. The update uses
the equivalent Joseph-like form P = (A - K B)(A - K B)^T + Q + K R K^T of
P_pred - K S K^T, again a sum of positive terms. Cholesky runs on the
correlation-normalised matrix; if it still fails, the matrix is repaired by
eigenvalue clipping and the repair is counted (see :func:`cholesky_guarded`).

Hot path: :func:`bank_step` runs predict + update for the whole bank in one fused
Numba kernel (:mod:`liaison._kernels`); :func:`predict_bank` + :func:`update` are the
NumPy reference of the same sums, the fallback, and the repair path.

Exploited structure (exact, not an approximation): with the lower-triangular Cholesky
factor, sigma points built from columns 6..11 leave spacecraft 1's part equal to the
mean, so spacecraft 1 is propagated for 13 distinct states instead of 25.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liaison import _kernels
from liaison.dynamics import propagate_components
from liaison.layout import L_STATE, N_SC1_COLUMNS  # re-exported: other modules use ukf.L_STATE
from liaison.measurements import range_rangerate

EIG_FLOOR = _kernels.EIG_FLOOR  # relative eigenvalue floor of a covariance repair (1e-12), defined once there


@dataclass(frozen=True)
class Weights:
    """Scaled unscented-transform weights for dimension ``L``."""

    L: int
    alpha: float
    beta: float
    kappa: float

    @property
    def lam(self) -> float:
        return self.alpha**2 * (self.L + self.kappa) - self.L  # paper eq. for lambda

    @property
    def spread(self) -> float:
        """sqrt(L + lambda): sigma-point offset scale."""
        return float(np.sqrt(self.L + self.lam))

    @property
    def w(self) -> float:
        """Wm_i = Wc_i = 1 / (2 (L + lambda)), i = 1..2L."""
        return 1.0 / (2.0 * (self.L + self.lam))

    @property
    def wm0(self) -> float:
        return self.lam / (self.L + self.lam)

    @property
    def wc0(self) -> float:
        return self.wm0 + 1.0 - self.alpha**2 + self.beta

    @property
    def extra(self) -> float:
        """beta - alpha^2: weight of the mean-shift outer product in deviation form."""
        return self.beta - self.alpha**2


@dataclass(frozen=True)
class Prediction:
    """Propagated sigma points of a bank, in deviation form.

    chi0 : (M, 12) propagated central points;  D : (M, 2L, 12) deviations chi_i - chi_0;
    x : (M, 12) predicted means;  P : (M, 12, 12) predicted covariances;
    repairs : int, covariance repairs done while forming the sigma points.
    """

    chi0: np.ndarray
    D: np.ndarray
    x: np.ndarray
    P: np.ndarray
    repairs: int


@dataclass(frozen=True)
class Update:
    """Posterior of a bank after one measurement.

    x : (M, 12);  P : (M, 12, 12);  innovation : (M, 2);  S : (M, 2, 2);
    z_pred : (M, 2);  loglik : (M,) log-likelihood of the innovation.
    """

    x: np.ndarray
    P: np.ndarray
    innovation: np.ndarray
    S: np.ndarray
    z_pred: np.ndarray
    loglik: np.ndarray


def cholesky_guarded(P: np.ndarray) -> tuple[np.ndarray, int]:
    """Lower Cholesky factors of a stack of covariances, repairing any that fail.

    Parameters
    ----------
    P : (M, n, n) symmetric covariances

    Returns
    -------
    Lf : (M, n, n) lower-triangular with Lf Lf^T = P (or the repaired P)
    repairs : number of matrices that needed eigenvalue clipping
    """
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    d = np.sqrt(np.clip(np.diagonal(P, axis1=-2, axis2=-1), np.finfo(float).tiny, None))
    C = P / (d[..., :, None] * d[..., None, :])
    try:
        Lc = np.linalg.cholesky(C)
        repairs = 0
    except np.linalg.LinAlgError:
        Lc, repairs = _cholesky_each(C)
    return d[..., :, None] * Lc, repairs


def _cholesky_each(C: np.ndarray) -> tuple[np.ndarray, int]:
    """Per-matrix Cholesky of correlation matrices, clipping eigenvalues where needed."""
    out = np.empty_like(C)
    repairs = 0
    for m in range(C.shape[0]):
        try:
            out[m] = np.linalg.cholesky(C[m])
        except np.linalg.LinAlgError:
            vals, vecs = np.linalg.eigh(C[m])
            vals = np.clip(vals, EIG_FLOOR * max(vals.max(), 1.0), None)
            out[m] = np.linalg.cholesky((vecs * vals) @ vecs.T + 0.0)
            repairs += 1
    return out, repairs


def sigma_points(x, P, weights: Weights) -> tuple[np.ndarray, int]:
    """Scaled sigma points chi_0 = x, chi_i = x +- (sqrt((L+lambda) P))_i (paper eq.).

    Parameters
    ----------
    x : (M, L);  P : (M, L, L)

    Returns
    -------
    chi : (M, 2L + 1, L) ordered centre, +columns, -columns;  repairs : int
    """
    Lf, repairs = cholesky_guarded(P)
    offsets = np.swapaxes(weights.spread * Lf, 1, 2)  # (M, L columns, L states)
    return _sc_points(x, offsets), repairs


def predict(x, P, f, Q, weights: Weights) -> Prediction:
    """Generic unscented prediction: propagate sigma points with ``f``.

    Parameters
    ----------
    x : (M, L);  P : (M, L, L);  Q : (L, L)
    f : callable mapping (M, 2L + 1, L) sigma points to their propagated values
    """
    chi, repairs = sigma_points(x, P, weights)
    moved = f(chi)
    return _prediction(moved[:, 0], moved[:, 1:] - moved[:, :1], Q, weights, repairs)


def _prediction(chi0, D, Q, weights: Weights, repairs: int) -> Prediction:
    """Predicted mean and covariance from deviations, in the guarded form (module doc)."""
    dbar = weights.w * D.sum(axis=1)
    P_pred = weights.w * _gram(D, D) + weights.extra * dbar[:, :, None] * dbar[:, None, :] + Q
    return Prediction(chi0=chi0, D=D, x=chi0 + dbar, P=P_pred, repairs=repairs)


def predict_bank(x, P, dt, J2, J3, mu, R_body, Q, weights: Weights, substeps: int = 1) -> Prediction:
    """Unscented prediction of every hypothesis of the two-spacecraft bank over ``dt``.

    Same result as :func:`predict` with the RKN8 propagator, but spacecraft 1 is
    propagated only for its 13 distinct sigma states (module docstring).

    Parameters
    ----------
    x : (M, 12) km, km/s;  P : (M, 12, 12)
    dt : s;  J2, J3 : (M,) coefficients of each hypothesis' dynamics model
    mu : km^3/s^2;  R_body : km;  Q : (12, 12) process noise over dt
    weights : :class:`Weights` with ``L = 12``
    """
    M = x.shape[0]
    Lf, repairs = cholesky_guarded(P)
    offsets = np.swapaxes(weights.spread * Lf, 1, 2)  # (M, 12 columns, 12 states)
    sc1 = _sc_points(x[:, 0:6], offsets[:, :N_SC1_COLUMNS, 0:6])  # (M, 13, 6)
    sc2 = _sc_points(x[:, 6:12], offsets[:, :, 6:12])  # (M, 25, 6)
    n1 = sc1.shape[1]
    stacked = np.concatenate([sc1, sc2], axis=1)  # (M, 38, 6)
    j2 = np.repeat(np.asarray(J2, float), stacked.shape[1])
    j3 = np.repeat(np.asarray(J3, float), stacked.shape[1])
    flat = np.ascontiguousarray(stacked.reshape(-1, 6).T)
    r, v = propagate_components(flat[:3], flat[3:], dt, mu, R_body, j2, j3, substeps)
    moved = np.concatenate([r, v]).T.reshape(stacked.shape)
    chi0 = np.concatenate([moved[:, 0], moved[:, n1]], axis=-1)  # (M, 12)
    D = _deviations(moved[:, :n1] - moved[:, :1], moved[:, n1:] - moved[:, n1:n1 + 1], M)
    return _prediction(chi0, D, Q, weights, repairs)


def _sc_points(center, offsets):
    """Central point then +offsets then -offsets: (M, 6) and (M, c, 6) -> (M, 1 + 2c, 6)."""
    return np.concatenate([center[:, None], center[:, None] + offsets, center[:, None] - offsets], axis=1)


def _deviations(d1, d2, M):
    """Assemble (M, 24, 12) deviations from the per-spacecraft propagated deviations.

    d1 : (M, 13, 6) spacecraft-1 points minus the central one (index 0 is zero);
    d2 : (M, 25, 6) the same for spacecraft 2. Sigma point order: +col 0..11, -col 0..11.
    """
    L, c1 = L_STATE, N_SC1_COLUMNS
    D = np.zeros((M, 2 * L, L))
    D[:, :c1, 0:6] = d1[:, 1:1 + c1]
    D[:, L:L + c1, 0:6] = d1[:, 1 + c1:]
    D[:, :, 6:12] = d2[:, 1:]
    return D


def update(pred: Prediction, z, Rm, Q, weights: Weights, h=range_rangerate) -> Update:
    """Unscented measurement update of every hypothesis with one measurement.

    Parameters
    ----------
    pred : :class:`Prediction`;  z : (m,) measurement (km, km/s for range/range-rate);
    Rm : (m, m) measurement noise;  Q : (L, L) the process noise already added in
    ``pred`` (reused by the Joseph form);  h : measurement function (..., L) -> (..., m),
    the inter-satellite range and range-rate by default

    Returns
    -------
    :class:`Update`
    """
    w, extra = weights.w, weights.extra
    g0 = h(pred.chi0)  # (M, m)
    E = h(pred.chi0[:, None, :] + pred.D) - g0[:, None, :]  # (M, 2L, m)
    ebar = w * E.sum(axis=1)
    dbar = pred.x - pred.chi0
    z_pred = g0 + ebar
    S = w * _gram(E, E) + extra * ebar[:, :, None] * ebar[:, None, :] + Rm
    T = w * _gram(pred.D, E) + extra * dbar[:, :, None] * ebar[:, None, :]
    S_inv = _inv2(S) if S.shape[-1] == 2 else np.linalg.inv(S)
    K = T @ S_inv  # (M, 12, 2)
    innovation = np.asarray(z, float) - z_pred
    x_post = pred.x + np.einsum("mij,mj->mi", K, innovation)
    G = pred.D - E @ np.swapaxes(K, 1, 2)  # (M, 2L, L): A - K B, column-wise
    g = dbar - np.einsum("mij,mj->mi", K, ebar)
    P_post = (w * _gram(G, G) + extra * g[:, :, None] * g[:, None, :]
              + Q + K @ Rm @ np.swapaxes(K, 1, 2))
    return Update(x=x_post, P=P_post, innovation=innovation, S=S, z_pred=z_pred,
                  loglik=gaussian_loglik(innovation, S, S_inv))


def _gram(A, B):
    """sum_s A[m, s, i] B[m, s, j] for stacks: (M, s, a), (M, s, b) -> (M, a, b).

    Batched matmul on a contiguous transpose (about 10x faster than the einsum here).
    """
    return np.ascontiguousarray(np.swapaxes(A, 1, 2)) @ B


def _inv2(S):
    """Inverse of a stack of 2 x 2 matrices, (M, 2, 2)."""
    a, b, c, d = S[:, 0, 0], S[:, 0, 1], S[:, 1, 0], S[:, 1, 1]
    det = a * d - b * c
    return np.stack([np.stack([d, -b], -1), np.stack([-c, a], -1)], -2) / det[:, None, None]


def gaussian_loglik(e, S, S_inv=None):
    """log N(e; 0, S) for stacks: e (M, m), S (M, m, m) -> (M,). Paper eq. for L_i,k."""
    if S_inv is None:
        S_inv = np.linalg.inv(S)
    m = e.shape[-1]
    maha = np.einsum("mi,mij,mj->m", e, S_inv, e)
    _, logdet = np.linalg.slogdet(S)
    return -0.5 * (maha + logdet + m * np.log(2.0 * np.pi))


@dataclass(frozen=True)
class BankStep:
    """One predict + update of the bank: the prior (x_pred, P_pred), the :class:`Update`,
    and the covariance repairs made while forming the sigma points."""

    x_pred: np.ndarray
    P_pred: np.ndarray
    post: Update
    repairs: int


def relative_cubature_regression(x, P):
    """Statistical linear regression of range and range-rate over N(x, P), for a bank.

    The measurement depends on the state only through the relative state y = T x
    (r1 - r2, v1 - v2), so the regression is taken over N(T x, T P T^T) with the
    12-point cubature rule (points y +- sqrt(6) columns of the factor, equal weights).

    x : (M, 12);  P : (M, 12, 12)

    Returns
    -------
    A : (M, 2, 12), b : (M, 2), Omega : (M, 2, 2) with h(X) ~ A X + b + e,
    e ~ N(0, Omega), the linearisation error over the distribution (IPLF,
    Garcia-Fernandez et al. 2015); the same model as
    :func:`liaison.augmented.statistical_linearisation` on the relative state.
    """
    y = x[:, 0:6] - x[:, 6:12]
    Py = P[:, 0:6, 0:6] + P[:, 6:12, 6:12] - P[:, 0:6, 6:12] - P[:, 6:12, 0:6]
    Lf, _ = cholesky_guarded(Py)
    off = np.sqrt(6.0) * np.swapaxes(Lf, 1, 2)  # (M, 6 columns, 6)
    pts = np.concatenate([y[:, None] + off, y[:, None] - off], axis=1)  # (M, 12, 6)
    rho = np.sqrt(np.sum(pts[..., 0:3] ** 2, axis=-1))
    Z = np.stack([rho, np.sum(pts[..., 0:3] * pts[..., 3:6], axis=-1) / rho], axis=-1)  # (M, 12, 2)
    zbar = Z.mean(axis=1)
    dZ = Z - zbar[:, None]
    Pyz = _gram(pts - y[:, None], dZ) / 12.0  # (M, 6, 2)
    Pzz = _gram(dZ, dZ) / 12.0
    Ay = np.swapaxes(np.linalg.solve(Py, Pyz), 1, 2)  # (M, 2, 6): Pyz^T Py^-1
    Om = Pzz - Ay @ Py @ np.swapaxes(Ay, 1, 2)
    A = np.concatenate([Ay, -Ay], axis=2)  # d/dx of y = r1 - r2, v1 - v2
    b = zbar - np.einsum("mij,mj->mi", Ay, y)
    return A, b, 0.5 * (Om + np.swapaxes(Om, 1, 2))


def iterated_bank_update(x_pred, P_pred, x_post, P_post, z, Rm, iterations: int):
    """Iterated posterior-linearisation refinement of a bank's measurement update.

    Starting from the unscented posterior (x_post, P_post), each iteration re-linearises
    range and range-rate over the current posterior (:func:`relative_cubature_regression`)
    and updates the *prior* (x_pred, P_pred) with that linear model and R + Omega. Over a
    relative uncertainty comparable to the range, the prior's own linearisation (the
    unscented update) is poor; the posterior's is much closer to the truth of the
    likelihood (IPLF, Garcia-Fernandez et al. 2015). The Bayes weights keep the unscented
    prior-predictive likelihood, which is the quantity they need.

    x_pred, x_post : (M, 12);  P_pred, P_post : (M, 12, 12);  z : (2,);  Rm : (2, 2);
    iterations : number of re-linearisations (0 returns the posterior unchanged)

    Returns
    -------
    x : (M, 12), P : (M, 12, 12): the refined posterior

    Compiled (:func:`liaison._kernels.iterated_bank_update`) when Numba is there, else
    :func:`iterated_bank_update_numpy`, the reference; a non-finite input takes the reference.
    """
    if _kernels.ITERATED_UPDATE and iterations > 0:
        try:
            return _kernels.iterated_bank_update(
                np.ascontiguousarray(x_pred, dtype=float), np.ascontiguousarray(P_pred, dtype=float),
                np.ascontiguousarray(x_post, dtype=float), np.ascontiguousarray(P_post, dtype=float),
                np.asarray(z, float), np.ascontiguousarray(Rm, dtype=float), int(iterations),
                np.empty(np.shape(x_post)), np.empty(np.shape(P_post)))
        except np.linalg.LinAlgError:  # the compiled solve refuses NaN: the reference gives the NaNs
            pass
    return iterated_bank_update_numpy(x_pred, P_pred, x_post, P_post, z, Rm, iterations)


def iterated_bank_update_numpy(x_pred, P_pred, x_post, P_post, z, Rm, iterations: int):
    """The NumPy reference of :func:`iterated_bank_update` (same arguments and result)."""
    xj, Pj = x_post, P_post
    eye = np.eye(x_pred.shape[1])
    for _ in range(iterations):
        A, b, Om = relative_cubature_regression(xj, Pj)
        Rj = Rm + Om
        At = np.swapaxes(A, 1, 2)
        PAt = P_pred @ At  # (M, 12, 2)
        S = A @ PAt + Rj
        K = PAt @ _inv2(S)
        e = np.asarray(z, float) - (np.einsum("mij,mj->mi", A, x_pred) + b)
        IKA = eye - K @ A
        xj = x_pred + np.einsum("mij,mj->mi", K, e)
        Pj = IKA @ P_pred @ np.swapaxes(IKA, 1, 2) + K @ Rj @ np.swapaxes(K, 1, 2)
        Pj = 0.5 * (Pj + np.swapaxes(Pj, 1, 2))
    return xj, Pj
