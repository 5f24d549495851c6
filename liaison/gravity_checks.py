"""The checks of a gravity field's coefficient tables, without the kernels.

:mod:`liaison.gravity` evaluates fields with compiled kernels, and importing it loads Numba
(about 0.3 s). The service checks a table it is given (a body's field, a scenario's truth
field) without evaluating it, so these checks live here, and :mod:`liaison.gravity`
re-exports them.
"""

from __future__ import annotations

import numpy as np

MAX_DEGREE = 200  # the highest degree accepted (tested against pyshtools at 100 and 200)


class GravityInputError(ValueError):
    """An argument of this module refused; ``arg`` names it, as data (STYLE 13)."""

    def __init__(self, arg: str, msg: str):
        super().__init__(f"{arg}: {msg}")
        self.arg, self.msg = arg, msg


def _as_float(name: str, value) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GravityInputError(name, f"not an array of numbers ({exc})") from None


def _field_arrays(C, S, max_degree: int = MAX_DEGREE) -> tuple[np.ndarray, np.ndarray]:
    """C and S as float arrays after the shape, degree and value checks (the module docstring)."""
    C, S = _as_float("C", C), _as_float("S", S)
    for name, a in (("C", C), ("S", S)):
        if a.ndim != 2:
            raise GravityInputError(name, f"shape {a.shape} is not 2-D; coefficients are a (N+1, N+1) table [n, m]")
        if a.shape[0] != a.shape[1]:
            raise GravityInputError(name, f"shape {a.shape} is not square")
        if a.shape[0] == 0:
            raise GravityInputError(name, "is empty; degree 0 is a (1, 1) table")
    if S.shape != C.shape:
        raise GravityInputError("S", f"shape {S.shape} differs from C's {C.shape}")
    N = C.shape[0] - 1
    if N > max_degree:
        raise GravityInputError("C", f"degree {N} is beyond MAX_DEGREE = {max_degree}")
    for name, a in (("C", C), ("S", S)):  # each check a fast whole-table test, then the first bad entry
        if not np.isfinite(a).all():
            n, m = np.argwhere(~np.isfinite(a))[0]
            raise GravityInputError(name, f"{name}[{n}, {m}] is {a[n, m]}; coefficients must be finite")
        if np.triu(a, 1).any():
            n, m = np.argwhere(np.triu(a, 1) != 0.0)[0]
            raise GravityInputError(name, f"{name}[{n}, {m}] = {a[n, m]} is above the diagonal (m > n); the "
                                          f"table is indexed [n, m] with m <= n (transposed?)")
    if S[:, 0].any():
        n = np.flatnonzero(S[:, 0] != 0.0)[0]
        raise GravityInputError("S", f"S[{n}, 0] = {S[n, 0]}; order 0 has no sine term, it must be 0")
    return C, S
