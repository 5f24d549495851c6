"""The augmented stage's small-array helpers, without the call overhead of their library forms.

The augmented filter calls a few library functions on tiny arrays at every step:
``np.linalg.solve`` and ``np.linalg.eigh`` on matrices of 2 to 14 rows (a few microseconds of
argument checks each; the mixture's Bayes rule is :func:`liaison.mmae.bayes_update`, whose
log-sum-exp skips SciPy's array-API dispatch the same way). Each function here does the same
operations in the same order as its library form, with the same LAPACK routine, so the
results are the same to the bit (``tests/test_small.py`` holds each to its library form).
"""

from __future__ import annotations

import numpy as np
from numpy.linalg import _umath_linalg
from numpy.linalg._linalg import _raise_linalgerror_eigenvalues_nonconvergence, _raise_linalgerror_singular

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
