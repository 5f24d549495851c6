"""The augmented stage's small-array helpers, without the call overhead of their library forms.

The augmented filter calls a few library functions on tiny arrays at every step: SciPy's
``logsumexp`` on a mixture's few weights (some 300 microseconds of array-API dispatch for a
microsecond of arithmetic), ``np.linalg.solve`` and ``np.linalg.eigh`` on matrices of 2 to
14 rows (a few microseconds of argument checks each). Each function here does the same
operations in the same order as its library form, with the same LAPACK routine, so the
results are the same to the bit (``tests/test_small.py`` holds each to its library form).
"""

from __future__ import annotations

import numpy as np
from numpy.linalg import _umath_linalg
from numpy.linalg._linalg import _raise_linalgerror_eigenvalues_nonconvergence, _raise_linalgerror_singular

_NEG_INF = -np.inf
_add, _maximum = np.add, np.maximum


def logsumexp(a: np.ndarray):
    """``scipy.special.logsumexp(a)`` of a 1-D float64 array a (N >= 1,): its operations
    (SciPy 1.17, ``_logsumexp``, real input, no ``b``) on the same shapes, in the same order
    (``np.sum``, ``np.max`` as the ufunc reductions they call)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        out_inf = np.log(_add.reduce(np.exp(a), axis=0, keepdims=True))
        a_max = _maximum.reduce(a, axis=0, keepdims=True)
        i_max = a == a_max
        shifted = a.copy()
        shifted[i_max] = _NEG_INF
        m = _add.reduce(i_max.astype(np.float64), axis=0, keepdims=True, dtype=np.float64)
        s = _add.reduce(np.exp(shifted - a_max), axis=0, keepdims=True, dtype=np.float64)
        s = np.where(s == 0, s, s / m)
        sgn = np.sign(s + 1) * np.sign(m)
        s = np.where(s < -1, -s - 2, s)
        m = np.abs(m)
        out = np.log1p(s) + np.log(m) + a_max
        out[sgn < 0] = np.nan
    out = np.where(np.isfinite(out), out, out_inf)
    return out[0]


def bayes_update(log_w: np.ndarray, loglik: np.ndarray) -> np.ndarray:
    """:func:`liaison.mmae.bayes_update` (log w + log L, normalised) with :func:`logsumexp`. (N,)."""
    log_w = log_w + loglik
    return log_w - logsumexp(log_w)


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(a, b)`` of a float64 (n, n) a and (n,) b: its LAPACK gufunc and error state."""
    with np.errstate(call=_raise_linalgerror_singular, invalid="call", over="ignore", divide="ignore",
                     under="ignore"):
        return _umath_linalg.solve1(a, b, signature="dd->d")


def solve_stacked(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve`` of each a[j] (m, n, n) with b[j] (m, n): (m, n), the gufunc's loop over
    the stack (the same LAPACK solve of each as :func:`solve` of one). Raises
    ``np.linalg.LinAlgError`` when any a[j] is singular."""
    with np.errstate(call=_raise_linalgerror_singular, invalid="call", over="ignore", divide="ignore",
                     under="ignore"):
        return _umath_linalg.solve1(a, b, signature="dd->d")


def eigh(a: np.ndarray):
    """``np.linalg.eigh(a)`` of a float64 (n, n) a: (eigenvalues (n,), eigenvectors (n, n)), its
    LAPACK gufunc and error state."""
    with np.errstate(call=_raise_linalgerror_eigenvalues_nonconvergence, invalid="call", over="ignore",
                     divide="ignore", under="ignore"):
        return _umath_linalg.eigh_lo(a, signature="d->dd")
