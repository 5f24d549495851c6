"""Multi-model adaptive estimation over a grid of zonal coefficients.

Paper (AAS 26-685, "Multi-Model Adaptive Estimation"), after Ganganath, Servadio & Lee
(arXiv 2601.01130): Gaussian likelihood of each UKF's innovation, Bayes weights, MMSE
fusion of x, P and J, and the hypothesis-diversity trigger

    Psi(t) = 100 A_t / N,   A_t = 1 / sum_i w_i^2     (percent; 100/N <= Psi <= 100)

which, below a threshold, re-centres the grid at the weighted mean of J and spans it
+-3 sigma_J, resets the weights to uniform and re-initialises every filter from the
fused estimate. Weights are kept as logarithms (log w += log L; log w -= logsumexp).

Refinement rules
----------------
``paper``: exactly the paper's rule. The new grid is linear over
[J_mean - 3 sigma_J, J_mean + 3 sigma_J] with the same count per coefficient.

``robust``: the paper's rule with two changes, each aimed at one failure measured on
vesta-j2j3 with coarse grids (docs/method.md):

1. a floor on the half-span: at least the local spacing of the grid being replaced, at
   the winning node. A discrete grid cannot represent a posterior narrower than its own
   spacing: when the weights collapse on one node, sigma_J from the weighted spread goes
   to ~0 while the truth can lie anywhere up to a cell away, and the paper's rule then
   builds a new grid that excludes it;
2. conditional re-initialisation (:func:`conditional_states`): every new hypothesis
   starts from the state the old bank implies for its own J, not all from the fused
   state. Otherwise the new filters all carry the state error of the old winner's J,
   and their likelihoods measure that mismatch instead of J.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from liaison import _mmae_kernels

SIGMA_SPAN = 3.0  # new grid half-span in sigma_J


@dataclass(frozen=True)
class Grid:
    """A hypothesis grid: one axis per estimated coefficient, Cartesian product.

    names : coefficient names, e.g. ("J2", "J3");  axes : tuple of (n_c,) sorted values.
    """

    names: tuple[str, ...]
    axes: tuple[np.ndarray, ...]

    @property
    def values(self) -> np.ndarray:
        """(N, nJ) hypotheses, the last coefficient varying fastest."""
        mesh = np.meshgrid(*self.axes, indexing="ij")
        return np.stack([m.reshape(-1) for m in mesh], axis=-1)

    @property
    def size(self) -> int:
        return int(np.prod([a.size for a in self.axes]))


def grid_from_specs(specs: dict) -> Grid:
    """Grid from ``{name: GridSpec}`` (see :mod:`liaison.scenario`)."""
    return Grid(names=tuple(specs), axes=tuple(spec.values() for spec in specs.values()))


def uniform_log_weights(n: int) -> np.ndarray:
    """(n,) log weights, all log(1/n)."""
    return np.full(n, -np.log(n))


def bayes_update(log_w: np.ndarray, loglik: np.ndarray) -> np.ndarray:
    """Bayes rule in log space: log w_k = log w_{k-1} + log L_k - logsumexp(...). (N,)."""
    log_w = log_w + loglik
    return log_w - log_sum_exp(log_w)


def log_sum_exp(a: np.ndarray) -> np.ndarray:
    """log(sum(exp(a))) of a (N,) array, (1,): SciPy's ``logsumexp`` (1.15 and later, the
    locked 1.17) operation for operation, without its generic array-API layers (a quarter of
    its time on the bank's 400 weights). The largest terms are split out of the sum
    (Blanchard, Higham & Higham 2021): log(m) + log1p(sum of the others' exp(a - max) / m),
    m the count of terms equal to the largest. A non-finite largest term goes to SciPy's own
    rules. ``tests/test_mmae_kernels.py`` holds the two to each other to the bit."""
    a_max = a.max()
    if not np.isfinite(a_max):
        return np.reshape(logsumexp(a), (1,))
    at_max = a == a_max
    m = float(np.count_nonzero(at_max))
    e = np.exp(a - a_max)
    e[at_max] = 0.0  # SciPy's exp(-inf): the largest terms are out of the sum
    s = e.sum()
    if s != 0:
        s = s / m
    return np.array([np.log1p(s) + np.log(m) + a_max])


def psi(w: np.ndarray) -> float:
    """Hypothesis diversity Psi = 100 / (N sum w^2), percent (paper eq. for Psi)."""
    return float(100.0 / (w.size * np.sum(w * w)))


def mixture_moments(w, x, P):
    """Mean and covariance of a Gaussian sum (not symmetrised): w (N,) normalised weights,
    x (N, n) means, P (N, n, n) covariances -> (n,), (n, n); P = sum_i w_i (P_i + d_i d_i^T)."""
    mean = w @ x
    d = x - mean
    if _mmae_kernels.AVAILABLE:  # the same sums in the same order (liaison._mmae_kernels)
        return mean, _mmae_kernels.mixture_covariance(np.ascontiguousarray(w, dtype=float), np.ascontiguousarray(d),
                                                      np.ascontiguousarray(P, dtype=float))
    return mean, np.einsum("n,nij->ij", w, P) + np.einsum("n,ni,nj->ij", w, d, d)


def fuse(w, x, P, J):
    """MMSE fusion of a bank (paper eqs. for x_MMSE, P_MMSE, J_MMSE).

    Parameters
    ----------
    w : (N,) normalised weights;  x : (N, 12);  P : (N, 12, 12);  J : (N, nJ)

    Returns
    -------
    x_mmse (12,), P_mmse (12, 12), J_mmse (nJ,), sigma_J (nJ,) weighted spread.
    """
    x_mmse, P_mmse = mixture_moments(w, x, P)
    J_mmse = w @ J
    sigma_J = np.sqrt(np.clip(w @ (J - J_mmse) ** 2, 0.0, None))
    return x_mmse, 0.5 * (P_mmse + P_mmse.T), J_mmse, sigma_J


def refine(grid: Grid, w: np.ndarray, J_mean: np.ndarray, sigma_J: np.ndarray, rule: str) -> Grid:
    """New grid centred at ``J_mean`` spanning +-3 sigma_J (floored for ``robust``).

    Parameters
    ----------
    grid : the current grid;  w : (N,) weights on it;  J_mean, sigma_J : (nJ,)
    rule : "paper" or "robust" (module docstring)
    """
    axes = []
    best = np.unravel_index(int(np.argmax(w)), tuple(a.size for a in grid.axes))
    for c, axis in enumerate(grid.axes):
        half = SIGMA_SPAN * sigma_J[c]
        if rule == "robust":
            half = max(half, local_spacing(axis, best[c]))
        elif rule != "paper":
            raise ValueError(f"unknown refinement rule {rule!r}")
        axes.append(np.linspace(J_mean[c] - half, J_mean[c] + half, axis.size) if axis.size > 1 else axis.copy())
    return Grid(names=grid.names, axes=tuple(axes))


def local_spacing(axis: np.ndarray, index: int) -> float:
    """Largest distance from node ``index`` to its neighbours on a sorted axis (>= 0)."""
    if axis.size < 2:
        return 0.0
    left = axis[index] - axis[index - 1] if index > 0 else 0.0
    right = axis[index + 1] - axis[index] if index < axis.size - 1 else 0.0
    return float(max(left, right))


def conditional_states(x_old, J_old, J_new, x_mmse, J_mmse, min_points: int | None = None):
    """Initial states of the new hypotheses, conditioned on their J.

    Each filter of the old bank is the state estimate conditioned on its own J, so the
    bank samples the relation x(J). Fit it linearly, x ~ x_mmse + (J - J_mmse) G, by
    least squares over the old hypotheses inside the new grid's box widened by half
    its span each way, and start every new hypothesis at its own conditional state,
    instead of all at x_mmse (the paper's rule). Falls back to x_mmse for all when too
    few old hypotheses are in the box or the fit is rank-deficient.

    Parameters
    ----------
    x_old : (N, 12);  J_old : (N, nJ);  J_new : (N', nJ);  x_mmse : (12,);  J_mmse : (nJ,)

    Returns
    -------
    (N', 12) initial states, and the (nJ, 12) slope G (zeros on fallback).
    """
    nJ = J_old.shape[1]
    lo, hi = J_new.min(axis=0), J_new.max(axis=0)
    pad = 0.5 * (hi - lo)
    inside = np.all((J_old >= lo - pad) & (J_old <= hi + pad), axis=1)
    need = nJ + 2 if min_points is None else min_points
    G = np.zeros((nJ, x_old.shape[1]))
    if inside.sum() >= need:
        dJ = J_old[inside] - J_mmse
        scale = np.where(np.ptp(dJ, axis=0) > 0, np.ptp(dJ, axis=0), 1.0)
        A = np.column_stack([np.ones(dJ.shape[0]), dJ / scale])
        coef, _, rank, _ = np.linalg.lstsq(A, x_old[inside], rcond=None)
        if rank == nJ + 1:
            G = coef[1:] / scale[:, None]
    return x_mmse + (J_new - J_mmse) @ G, G


def fused_innovation(w_prior, z_pred, S, z):
    """NIS and innovation (2,) of the predicted measurement of a bank or mixture (its moments,
    prior weights): w_prior (N,), z_pred (N, 2), S (N, 2, 2), z (2,)."""
    z_hat, S = mixture_moments(w_prior, z_pred, S)
    e = z - z_hat
    return float(e @ np.linalg.solve(S, e)), e
