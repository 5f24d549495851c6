"""Compiled augmented-filter step in equinoctial elements (Numba): the fast path of
:func:`liaison.augmented.augmented_step` for the default settings (UKF, element coordinates,
the iterated cubature update, one part), and of
:func:`liaison.augmented.elements_to_cartesian_gaussian`.

The augmented filter is one Gaussian of L = 12 + nJ states. In NumPy its step is some 40
calls on arrays of about 30 points, several hundred microseconds of call overhead for a
few microseconds of arithmetic (docs/pipeline.md, "Where a trial's time goes"). Here the
whole step is one call: sigma points, elements to Cartesian, the RKN8 flow with each
point's own coefficients, back to elements with the mean longitudes unwrapped, the
predicted moments in deviation form, the process noise mapped into elements, the
close-approach gate on the Cartesian moments, and the iterated posterior-linearisation
update. It is the NumPy path's arithmetic in the same order; matrix products and the
Cholesky factor are summed in another order than BLAS and LAPACK do, so the two agree to
round-off, not bit for bit (``tests/test_augmented_kernels.py``). The NumPy functions stay
the reference (``LIAISON_NUMBA=0`` runs them).

Units: km, km/s, s; J dimensionless. Shapes: a (L,), P (L, L), chi (2L + 1, L).
"""

from __future__ import annotations

import contextlib

import numpy as np

from liaison import _elements_kernels, _kernels

AVAILABLE = _kernels.AVAILABLE and _elements_kernels.AVAILABLE

STEP = np.array([1e-4, 1e-4, 1e-4, 1e-7, 1e-7, 1e-7] * 2)  # km, km/s: liaison.augmented.element_process_noise
ANGLES = (5, 11)  # the mean longitudes of the two spacecraft in an element state


def _sym(P):
    return 0.5 * (P + P.T)


def _factor(P, spread):
    """spread * the guarded lower Cholesky factor of P (liaison.ukf.cholesky_guarded; the
    compiled one is liaison._kernels._guarded_correlation_factor). Returns (factor (L, L),
    repairs 0 or 1)."""
    n = P.shape[0]
    d = np.empty(n)
    C = np.empty((n, n))
    Lc = np.empty((n, n))
    repairs = _kernels._guarded_correlation_factor(P, d, C, Lc)
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = spread * (d[i] * Lc[i, j])
    return out, repairs


def _sigma_points(a, P, spread):
    """(2L + 1, L): the centre, then a + column i of the factor, then a - column i."""
    n = a.size
    F, repairs = _factor(P, spread)
    chi = np.empty((2 * n + 1, n))
    chi[0] = a
    for i in range(n):
        for s in range(n):
            chi[1 + i, s] = a[s] + F[s, i]
            chi[1 + n + i, s] = a[s] - F[s, i]
    return chi, repairs


def _spacecraft_rows(chi):
    """(2S, 6): spacecraft 1's 6-states of every point, then spacecraft 2's."""
    S = chi.shape[0]
    out = np.empty((2 * S, 6))
    for p in range(S):
        for c in range(6):
            out[p, c] = chi[p, c]
            out[S + p, c] = chi[p, 6 + c]
    return out


def _with_spacecraft(chi, rows):
    """chi with its two 6-states replaced by the (2S, 6) rows of :func:`_spacecraft_rows`."""
    S = chi.shape[0]
    out = chi.copy()
    for p in range(S):
        for c in range(6):
            out[p, c] = rows[p, c]
            out[p, 6 + c] = rows[S + p, c]
    return out


def _to_cartesian(chi, mu):
    """Element-state points (S, L) -> Cartesian (liaison.augmented.to_cartesian)."""
    el = _spacecraft_rows(chi)
    return _with_spacecraft(chi, _elements_kernels.to_cartesian(el, mu, 30, np.empty_like(el)))


def _to_elements(chi, mu):
    """Cartesian points (S, L) -> element states (liaison.augmented.to_elements)."""
    x = _spacecraft_rows(chi)
    return _with_spacecraft(chi, _elements_kernels.from_cartesian(x, mu, np.empty_like(x)))


def _unwrap_near(lam, reference):
    return reference + np.remainder(lam - reference + np.pi, 2.0 * np.pi) - np.pi


def _field(chi, columns, fixed):
    """(4, 2S) J2, J3, C22, S22 of each propagated 6-state (each point's twice: spacecraft 1
    then 2); columns[c] is the state column of coefficient c, or -1 for its fixed value."""
    S = chi.shape[0]
    out = np.empty((4, 2 * S))
    for c in range(4):
        for p in range(S):
            v = chi[p, columns[c]] if columns[c] >= 0 else fixed[c]
            out[c, p] = v
            out[c, S + p] = v
    return out


def _propagate_cartesian(chi, dt, mu, radius, columns, fixed, substeps, t, omega, W0, A2, C, B, BBAR):
    """liaison.augmented.propagate_points on (S, L) Cartesian points."""
    rows = _spacecraft_rows(chi)
    n = rows.shape[0]
    r = np.empty((3, n))
    v = np.empty((3, n))
    for p in range(n):
        for c in range(3):
            r[c, p] = rows[p, c]
            v[c, p] = rows[p, 3 + c]
    f = _field(chi, columns, fixed)
    tesseral = False
    for p in range(n):
        if f[2, p] != 0.0 or f[3, p] != 0.0:
            tesseral = True
    if tesseral:
        r2, v2 = _kernels.rkn8_rotating(r, v, t, dt, mu, radius, f[0].copy(), f[1].copy(), f[2].copy(), f[3].copy(),
                                        omega, W0, substeps, A2, C, B, BBAR)
    else:
        r2, v2 = _kernels.rkn8(r, v, dt, mu, radius, f[0].copy(), f[1].copy(), substeps, A2, C, B, BBAR)
    for p in range(n):
        for c in range(3):
            rows[p, c] = r2[c, p]
            rows[p, 3 + c] = v2[c, p]
    return _with_spacecraft(chi, rows)


def _propagate_elements(chi, dt, mu, radius, columns, fixed, substeps, t, omega, W0, A2, C, B, BBAR):
    """liaison.augmented.propagate_element_points: to Cartesian, the flow, back to elements,
    each mean longitude within pi of its value plus the mean motion times dt."""
    moved = _to_elements(_propagate_cartesian(_to_cartesian(chi, mu), dt, mu, radius, columns, fixed, substeps, t,
                                              omega, W0, A2, C, B, BBAR), mu)
    for p in range(chi.shape[0]):
        for c in ANGLES:
            a = chi[p, c - 5]
            moved[p, c] = _unwrap_near(moved[p, c], chi[p, c] + np.sqrt(mu / np.abs(a) ** 3) * dt)
    return moved


def _moments(moved, w, extra):
    """Mean and covariance from propagated points (2L + 1, L') in deviation form
    (liaison.ukf._prediction with Q = 0)."""
    n_pts, n = moved.shape
    D = moved[1:] - moved[0]
    dbar = np.zeros(n)
    for i in range(n_pts - 1):
        dbar += D[i]
    dbar = w * dbar
    P = w * (D.T @ D) + extra * np.outer(dbar, dbar)
    return moved[0] + dbar, P


def _element_process_noise(a, Q, mu):
    """liaison.augmented.element_process_noise: Cartesian Q (12, 12) mapped to elements at a."""
    n = a.size
    x = _to_cartesian(a.reshape(1, n), mu)[0, :12]
    lo = np.empty((12, 12))
    hi = np.empty((12, 12))
    for c in range(12):
        for s in range(12):
            lo[c, s] = x[s]
            hi[c, s] = x[s]
        lo[c, c] = x[c] - STEP[c]
        hi[c, c] = x[c] + STEP[c]
    lo, hi = _to_elements(lo, mu), _to_elements(hi, mu)
    for c in range(12):
        for ang in ANGLES:
            hi[c, ang] = _unwrap_near(hi[c, ang], lo[c, ang])
    Jac = np.empty((12, 12))
    for i in range(12):
        for c in range(12):
            Jac[i, c] = (hi[c, i] - lo[c, i]) / (2.0 * STEP[c])
    out = np.zeros((n, n))
    out[:12, :12] = Jac @ Q @ Jac.T
    return _sym(out)


def _range_rangerate(x, out):
    """(S, L) Cartesian points -> out (S, 2) range km, range-rate km/s."""
    for p in range(x.shape[0]):
        d0, d1, d2 = x[p, 0] - x[p, 6], x[p, 1] - x[p, 7], x[p, 2] - x[p, 8]
        e0, e1, e2 = x[p, 3] - x[p, 9], x[p, 4] - x[p, 10], x[p, 5] - x[p, 11]
        rho = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        out[p, 0] = rho
        out[p, 1] = (d0 * e0 + d1 * e1 + d2 * e2) / rho
    return out


def _iterated_update(x, P, z, Rm, iterations, mu):
    """liaison.augmented.iterated_update with h = range_rangerate(to_cartesian(.)), the
    cubature rule: returns x_post, P_post, the last innovation (2,) and S (2, 2)."""
    n = x.size
    spread = np.sqrt(n)
    xj, Pj = x.copy(), P.copy()
    e, S = np.zeros(2), np.zeros((2, 2))
    I = np.eye(n)
    for _ in range(iterations):
        F, _r = _factor(Pj, spread)
        chi = np.empty((2 * n, n))
        for i in range(n):
            for s in range(n):
                chi[i, s] = xj[s] + F[s, i]
                chi[n + i, s] = xj[s] - F[s, i]
        Z = _range_rangerate(_to_cartesian(chi, mu), np.empty((2 * n, 2)))
        zbar = np.zeros(2)
        for i in range(2 * n):
            zbar += Z[i]
        zbar = zbar / (2 * n)
        dX = chi - xj
        dZ = Z - zbar
        Pxz = dX.T @ dZ / (2 * n)
        Pzz = dZ.T @ dZ / (2 * n)
        A = np.linalg.solve(Pj, Pxz).T
        Om = _sym(Pzz - A @ Pj @ A.T)
        b = zbar - A @ xj
        Rj = Rm + Om
        S = A @ P @ A.T + Rj
        K = np.linalg.solve(S, A @ P).T
        e = z - (A @ x + b)
        IKA = I - K @ A
        xj = x + K @ e
        Pj = _sym(IKA @ P @ IKA.T + K @ Rj @ K.T)
    return xj, Pj, e, S


def _elements_to_cartesian_gaussian(a, P, mu, spread, w, extra):
    """liaison.augmented.elements_to_cartesian_gaussian: the Cartesian mean (L,) and
    covariance (L, L) of an element-space Gaussian, by the unscented transform; and repairs."""
    chi, repairs = _sigma_points(a, P, spread)
    x, Pc = _moments(_to_cartesian(chi, mu), w, extra)
    return x, _sym(Pc), repairs


def _close_approach(x, P, gate):
    """liaison.measurements.close_approach of one Gaussian (weight 1)."""
    s = 0.0
    for i in range(3):
        s += P[i, i] + P[6 + i, 6 + i] - P[i, 6 + i] - P[6 + i, i]
    d0, d1, d2 = x[0] - x[6], x[1] - x[7], x[2] - x[8]
    rho = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return rho < gate * np.sqrt(max(s, 0.0))


def _element_step(a, P, dt, mu, radius, Q, Rm, z, columns, fixed, spread, w, extra, substeps, gate, iterations, t,
                  omega, W0, A2, C, B, BBAR):
    """One predict + iterated update in elements; see the module docstring.

    Returns a_post (L,), P_post (L, L), x_pred (L,), P_pred (L, L), innovation (2,), S (2, 2),
    gated, repairs; a gated step's posterior is its prediction."""
    n = a.size
    chi, repairs = _sigma_points(a, P, spread)
    moved = _propagate_elements(chi, dt, mu, radius, columns, fixed, substeps, t, omega, W0, A2, C, B, BBAR)
    x_pred, P_pred = _moments(moved, w, extra)
    P_pred = P_pred + _element_process_noise(x_pred, Q, mu)
    x_post, P_post, e, S = _iterated_update(x_pred, P_pred, z, Rm, iterations, mu)
    gated = False
    if gate > 0:
        xc, Pc, r2 = _elements_to_cartesian_gaussian(x_pred, P_pred, mu, spread, w, extra)
        gated = _close_approach(xc, Pc, gate)
    if gated:
        return x_pred, P_pred, x_pred, P_pred, e, S, True, repairs
    return x_post, _sym(P_post), x_pred, P_pred, e, S, False, repairs


def _element_steps(a, P, dt, mu, radius, Q, Rm, z, columns, fixed, spread, w, extra, substeps, gate, iterations, t,
                   omega, W0, A2, C, B, BBAR):
    """:func:`_element_step` of each of C Gaussians a (C, L), P (C, L, L) (a mixture's
    components, the same step), in one call: the same compiled step on each, in turn.
    Returns its returns stacked: (C, L), (C, L, L), (C, L), (C, L, L), (C, 2), (C, 2, 2),
    gated (C,) bool, repairs (C,) int."""
    count, n = a.shape
    a_post, P_post = np.empty((count, n)), np.empty((count, n, n))
    x_pred, P_pred = np.empty((count, n)), np.empty((count, n, n))
    e, S = np.empty((count, 2)), np.empty((count, 2, 2))
    gated, repairs = np.zeros(count, dtype=np.bool_), np.zeros(count, dtype=np.int64)
    for c in range(count):
        out = element_step(a[c], P[c], dt, mu, radius, Q, Rm, z, columns, fixed, spread, w, extra, substeps, gate,
                           iterations, t, omega, W0, A2, C, B, BBAR)
        a_post[c], P_post[c], x_pred[c], P_pred[c], e[c], S[c] = out[0], out[1], out[2], out[3], out[4], out[5]
        gated[c], repairs[c] = out[6], out[7]
    return a_post, P_post, x_pred, P_pred, e, S, gated, repairs


def _all_finite(a, P):
    """Whether every value of a (n,) and P (m,) is finite (``np.isfinite(.).all()`` of both)."""
    for i in range(a.size):
        if not np.isfinite(a[i]):
            return False
    for i in range(P.size):
        if not np.isfinite(P[i]):
            return False
    return True


def _relative_covariance(P):
    """liaison.estimator.mixture._relative_covariance: P_rel (3, 3) = ((P11 + P22) - P12) - P21
    (NumPy's elementwise order) and its largest absolute row sum (NaN when P_rel is not finite)."""
    P_rel = np.empty((3, 3))
    finite = True
    bound = 0.0
    for i in range(3):
        row = 0.0
        for j in range(3):
            v = ((P[i, j] + P[6 + i, 6 + j]) - P[i, 6 + j]) - P[6 + i, j]
            P_rel[i, j] = v
            finite = finite and np.isfinite(v)
            row += abs(v)
        bound = max(bound, row)
    return P_rel, bound if finite else np.nan


if AVAILABLE:
    _inl = _kernels.numba.njit(cache=True, error_model="numpy", inline="always")
    _jit = _kernels.numba.njit(cache=True, error_model="numpy")
    _sym = _inl(_sym)
    _factor = _jit(_factor)
    _sigma_points = _jit(_sigma_points)
    _spacecraft_rows = _inl(_spacecraft_rows)
    _with_spacecraft = _inl(_with_spacecraft)
    _to_cartesian = _jit(_to_cartesian)
    _to_elements = _jit(_to_elements)
    _unwrap_near = _inl(_unwrap_near)
    _field = _inl(_field)
    _propagate_cartesian = _jit(_propagate_cartesian)
    _propagate_elements = _jit(_propagate_elements)
    _moments = _jit(_moments)
    _element_process_noise = _jit(_element_process_noise)
    _range_rangerate = _inl(_range_rangerate)
    _iterated_update = _jit(_iterated_update)
    _elements_to_cartesian_gaussian = _jit(_elements_to_cartesian_gaussian)
    elements_to_cartesian_gaussian = _elements_to_cartesian_gaussian
    _close_approach = _inl(_close_approach)
    element_step = _jit(_element_step)
    element_steps = _jit(_element_steps)
    all_finite = _jit(_all_finite)
    relative_covariance = _jit(_relative_covariance)
else:  # pragma: no cover
    elements_to_cartesian_gaussian = element_step = element_steps = all_finite = relative_covariance = None


@contextlib.contextmanager
def numpy_reference():
    """Run the NumPy references of the element conversions, the augmented step and the bank's
    iterated update inside the block (the compiled bank step and propagator, which the pinned
    answers were recorded with, stay on): what the pinned answers'
    round-off test compares the compiled path with."""
    global AVAILABLE
    saved = AVAILABLE, _elements_kernels.AVAILABLE, _kernels.ITERATED_UPDATE
    AVAILABLE = _elements_kernels.AVAILABLE = _kernels.ITERATED_UPDATE = False
    try:
        yield
    finally:
        AVAILABLE, _elements_kernels.AVAILABLE, _kernels.ITERATED_UPDATE = saved
