"""Compiled pieces of the bank's bookkeeping between its filter steps (Numba).

Each bank step fuses 400 hypotheses (:func:`liaison.mmae.mixture_moments`), tests for a
close approach (:func:`liaison.measurements.close_approach`) and checks every state for
finiteness; in NumPy these were some 0.4 ms a step, a tenth of a vesta-j2j3 trial, most of
it a three-operand ``einsum`` and slices of (N, 12, 12) stacks. The loops here do the
same operations in the same order, so they give the same bits as the NumPy expressions
they replace, which stay beside them as the reference (``LIAISON_NUMBA=0`` runs those;
``tests/test_mmae_kernels.py`` holds the two to each other exactly):

- ``np.einsum("n,nij->ij", w, P)`` and ``np.einsum("n,ni,nj->ij", w, d, d)`` sum over n in
  order from the first term, each term ``w[n] * P[n, i, j]`` and ``(w[n] * d[n, i]) * d[n, j]``;
- the relative covariance ``P[0:3, 0:3] + P[6:9, 6:9] - P[0:3, 6:9] - P[6:9, 0:3]`` element by
  element left to right, its trace from the first diagonal element, ``np.linalg.norm`` of a
  3-vector as ``sqrt((a*a + b*b) + c*c)``.
"""

from __future__ import annotations

import numpy as np

from liaison._kernels import AVAILABLE, numba


def _mixture_covariance(w, d, P):
    """sum_n w_n P_n + sum_n w_n d_n d_n^T: w (N,), d (N, n), P (N, n, n) -> (n, n), not symmetrised."""
    N, n = d.shape
    spread = np.zeros((n, n))
    outer = np.zeros((n, n))
    for k in range(N):  # two loops: one accumulator each vectorises (measured 4x faster than one loop)
        wk = w[k]
        for i in range(n):
            for j in range(n):
                spread[i, j] += wk * P[k, i, j]
    for k in range(N):
        for i in range(n):
            a = w[k] * d[k, i]
            for j in range(n):
                outer[i, j] += a * d[k, j]
    return spread + outer


def _relative_range_and_sigma(x, P):
    """x (N, 12), P (N, 12, 12) -> rho (N,) km, the predicted range, and sigma (N,) km, the
    square root of the relative position covariance's trace (clipped at 0)."""
    N = x.shape[0]
    rho = np.empty(N)
    sigma = np.empty(N)
    for m in range(N):
        dx, dy, dz = x[m, 0] - x[m, 6], x[m, 1] - x[m, 7], x[m, 2] - x[m, 8]
        rho[m] = np.sqrt(dx * dx + dy * dy + dz * dz)
        tr = 0.0
        for i in range(3):
            p = P[m, i, i] + P[m, 6 + i, 6 + i] - P[m, i, 6 + i] - P[m, 6 + i, i]
            tr = p if i == 0 else tr + p
        sigma[m] = np.sqrt(max(tr, 0.0))
    return rho, sigma


def _finite_states(x, P):
    """(N,) True where x[m] (12,) and P[m] (12, 12) are all finite."""
    N = x.shape[0]
    ok = np.ones(N, dtype=np.bool_)
    for m in range(N):
        good = True
        for i in range(x.shape[1]):
            good = good and np.isfinite(x[m, i])
        for i in range(P.shape[1]):
            for j in range(P.shape[2]):
                good = good and np.isfinite(P[m, i, j])
        ok[m] = good
    return ok


if AVAILABLE:
    _jit = numba.njit(cache=True, error_model="numpy")
    mixture_covariance = _jit(_mixture_covariance)
    relative_range_and_sigma = _jit(_relative_range_and_sigma)
    finite_states = _jit(_finite_states)
else:  # pragma: no cover
    mixture_covariance = relative_range_and_sigma = finite_states = None
