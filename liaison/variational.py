"""Variational equations: the RKN8 propagator with its exact sensitivities.

For r'' = a(r; J) the sensitivities S = d(r, v)/d(theta), theta = [r0, v0, J], obey

    S_r'' = G(r) S_r + da/dJ,     G = da/dr = -grad grad Phi (the gravity-gradient tensor),

which we integrate with the same RKN8 stages as the state (internal differentiation):
every stage's sensitivity is formed with the same tableau weights as its position, so the
result is the exact derivative of the discrete propagator :func:`liaison.dynamics.propagate`
(to round-off), not of the ODE. The Hessian of the potential is analytic: with
Phi = F(rho, z), rho = |r|,

    grad grad Phi = F_rr r r^T / rho^2 + F_r (I / rho - r r^T / rho^3)
                    + F_rz (r e_z^T + e_z r^T) / rho + F_zz e_z e_z^T,

and the partial derivatives of the paper's potentials written out in :func:`_potential_derivatives`.
``tests/test_smoother.py`` checks G against central differences of the acceleration and
the whole sensitivity against finite differences through SciPy's DOP853 at rtol 1e-12.

Units: km, s, km/s, km/s^2; J dimensionless. The kernel is compiled with Numba when it
is available (a core dependency); the same Python code runs without it, slowly.
"""

from __future__ import annotations

import numpy as np

from liaison import _kernels
from liaison.dynamics import RKN_A, RKN_B, RKN_BBAR, RKN_C


def _potential_derivatives(rho, z, mu, R, J2, J3, out):
    """F_r, F_z, F_rr, F_rz, F_zz of Phi = -mu/rho + Phi_J2 + Phi_J3 (paper) into out[0:5]."""
    k = 0.5 * J2 * mu * R * R
    q = 0.5 * J3 * mu * R * R * R
    i1 = 1.0 / rho
    i2 = i1 * i1
    i3 = i2 * i1
    i4 = i2 * i2
    i5 = i4 * i1
    i6 = i3 * i3
    i7 = i6 * i1
    i8 = i4 * i4
    i9 = i8 * i1
    z2 = z * z
    z3 = z2 * z
    out[0] = mu * i2 + k * (-15.0 * z2 * i6 + 3.0 * i4) + q * (-35.0 * z3 * i8 + 15.0 * z * i6)
    out[1] = k * 6.0 * z * i5 + q * (15.0 * z2 * i7 - 3.0 * i5)
    out[2] = -2.0 * mu * i3 + k * (90.0 * z2 * i7 - 12.0 * i5) + q * (280.0 * z3 * i9 - 90.0 * z * i7)
    out[3] = k * (-30.0 * z * i6) + q * (-105.0 * z2 * i8 + 15.0 * i6)
    out[4] = k * 6.0 * i5 + q * 30.0 * z * i7


def _gravity_gradient(r, mu, R, J2, J3, a, G, tmp):
    """Acceleration a (3,) and its Jacobian G = da/dr (3, 3) at r (3,)."""
    rho = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    z = r[2]
    _potential_derivatives(rho, z, mu, R, J2, J3, tmp)
    Fr, Fz, Frr, Frz, Fzz = tmp[0], tmp[1], tmp[2], tmp[3], tmp[4]
    for i in range(3):
        u = r[i] / rho
        a[i] = -Fr * u - (Fz if i == 2 else 0.0)
        for j in range(3):
            uj = r[j] / rho
            h = Frr * u * uj + Fr * ((1.0 if i == j else 0.0) - u * uj) / rho
            h += Frz * (u * (1.0 if j == 2 else 0.0) + (1.0 if i == 2 else 0.0) * uj)
            h += Fzz * (1.0 if (i == 2 and j == 2) else 0.0)
            G[i, j] = -h


def _gravity(r, mu, R, J2, J3, a, G, dJ2, dJ3, tmp):
    """Acceleration a (3,), its Jacobian G = da/dr (3, 3), and da/dJ2, da/dJ3 (3,) at r (3,)."""
    _gravity_gradient(r, mu, R, J2, J3, a, G, tmp)
    rho = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    z = r[2]
    _potential_derivatives(rho, z, mu, R, 1.0, 0.0, tmp)  # unit J2, without the two-body part
    f2r, f2z = tmp[0] - mu / (rho * rho), tmp[1]
    _potential_derivatives(rho, z, mu, R, 0.0, 1.0, tmp)
    f3r, f3z = tmp[0] - mu / (rho * rho), tmp[1]
    for i in range(3):
        u = r[i] / rho
        dJ2[i] = -f2r * u - (f2z if i == 2 else 0.0)
        dJ3[i] = -f3r * u - (f3z if i == 2 else 0.0)


def _rkn8_variational(r, v, Sr, Sv, dt, mu, R, J2, J3, col_J2, col_J3, substeps, A2, C, B, BBAR):
    """Propagate n states and their sensitivities over dt, in place.

    r, v : (n, 3) km, km/s;  Sr, Sv : (n, 3, p) d(r, v)/d(theta);  J2, J3 : (n,)
    col_J2, col_J3 : column of theta holding J2 / J3, or -1 when J is not a parameter
    """
    n_stages = C.shape[0]
    n, _, p = Sr.shape
    with_J = col_J2 >= 0 or col_J3 >= 0  # else skip da/dJ (the bank's STM has no J columns)
    h = dt / substeps
    acc = np.empty((n_stages, 3))
    K = np.empty((n_stages, 3, p))
    rs = np.empty(3)
    Ss = np.empty((3, p))
    a = np.empty(3)
    G = np.empty((3, 3))
    dJ2 = np.empty(3)
    dJ3 = np.empty(3)
    tmp = np.empty(5)
    for m in range(n):
        for _ in range(substeps):
            for s in range(n_stages):
                for c in range(3):
                    rs[c] = r[m, c] + h * C[s] * v[m, c]
                    for j in range(p):
                        Ss[c, j] = Sr[m, c, j] + h * C[s] * Sv[m, c, j]
                for q in range(s):
                    w = h * h * A2[s, q]
                    for c in range(3):
                        rs[c] += w * acc[q, c]
                        for j in range(p):
                            Ss[c, j] += w * K[q, c, j]
                if with_J:
                    _gravity(rs, mu, R, J2[m], J3[m], a, G, dJ2, dJ3, tmp)
                else:
                    _gravity_gradient(rs, mu, R, J2[m], J3[m], a, G, tmp)
                for c in range(3):
                    acc[s, c] = a[c]
                    for j in range(p):
                        K[s, c, j] = G[c, 0] * Ss[0, j] + G[c, 1] * Ss[1, j] + G[c, 2] * Ss[2, j]
                    if col_J2 >= 0:
                        K[s, c, col_J2] += dJ2[c]
                    if col_J3 >= 0:
                        K[s, c, col_J3] += dJ3[c]
            for c in range(3):
                r[m, c] += h * v[m, c]
                for j in range(p):
                    Sr[m, c, j] += h * Sv[m, c, j]
            for s in range(n_stages):
                bb = h * h * BBAR[s]
                b = h * B[s]
                for c in range(3):
                    r[m, c] += bb * acc[s, c]
                    v[m, c] += b * acc[s, c]
                    for j in range(p):
                        Sr[m, c, j] += bb * K[s, c, j]
                        Sv[m, c, j] += b * K[s, c, j]


if _kernels.AVAILABLE:
    _nj = _kernels.numba.njit(cache=True, error_model="numpy")
    _potential_derivatives = _nj(_potential_derivatives)
    _gravity_gradient = _nj(_gravity_gradient)
    _gravity = _nj(_gravity)
    _rkn8_variational = _nj(_rkn8_variational)


def gravity(r, mu, R, J2=0.0, J3=0.0):
    """Acceleration (3,) km/s^2, its Jacobian (3, 3) 1/s^2, and da/dJ2, da/dJ3 (3,) at one r (3,) km."""
    a, G, d2, d3 = np.empty(3), np.empty((3, 3)), np.empty(3), np.empty(3)
    _gravity(np.asarray(r, float), float(mu), float(R), float(J2), float(J3), a, G, d2, d3, np.empty(5))
    return a, G, d2, d3


def trajectory_sensitivities(x0, J, names, fixed, dts, mu, R, substeps):
    """States and sensitivities of both spacecraft at steps 1..K.

    Parameters
    ----------
    x0 : (12,) km, km/s at t0 ([r1, v1, r2, v2]);  J : (nJ,) values of ``names``
    fixed : non-estimated coefficients' values;  dts : (K,) s, the steps;  substeps : RKN8 per step

    Returns
    -------
    X : (K, 12) states;  D : (K, 12, 12 + nJ) dX_k / d[x0, J] (block-diagonal in x0)
    """
    values = {**fixed, **dict(zip(names, J))}
    J2, J3 = float(values.get("J2", 0.0)), float(values.get("J3", 0.0))
    nJ = len(names)
    p = 6 + nJ
    r = np.array([x0[0:3], x0[6:9]], float)
    v = np.array([x0[3:6], x0[9:12]], float)
    Sr = np.zeros((2, 3, p))
    Sv = np.zeros((2, 3, p))
    Sr[:, :, 0:3] = np.eye(3)
    Sv[:, :, 3:6] = np.eye(3)
    col = {name: 6 + c for c, name in enumerate(names)}
    dts = np.asarray(dts, float)
    n_steps = dts.size
    X = np.empty((n_steps, 12))
    D = np.zeros((n_steps, 12, 12 + nJ))
    j2 = np.full(2, J2)
    j3 = np.full(2, J3)
    for k in range(n_steps):
        _rkn8_variational(r, v, Sr, Sv, float(dts[k]), float(mu), float(R), j2, j3, col.get("J2", -1), col.get("J3", -1),
                          int(substeps), RKN_A, RKN_C, RKN_B, RKN_BBAR)
        X[k] = np.concatenate([r[0], v[0], r[1], v[1]])
        for sc in range(2):
            rows = slice(6 * sc, 6 * sc + 6)
            D[k, rows, 6 * sc:6 * sc + 6] = np.concatenate([Sr[sc, :, :6], Sv[sc, :, :6]])
            D[k, rows, 12:] = np.concatenate([Sr[sc, :, 6:], Sv[sc, :, 6:]])
    return X, D


def step_with_stm(x, dt, mu, R, J2, J3, substeps, names=()):
    """One RKN8 step of a batch of two-spacecraft states with their state-transition matrices.

    The same tableau and ``substeps`` as :func:`liaison.dynamics.propagate_components` (the
    propagator of the UKF's sigma points), with the variational equations integrated
    alongside (module docstring), so the new states agree with that propagator to
    round-off and the STMs are the exact derivatives of the discrete step.

    Parameters
    ----------
    x : (N, 12) km, km/s ([r1, v1, r2, v2]);  dt : s;  J2, J3 : (N,) each state's coefficients
    substeps : RKN8 steps inside dt;  names : coefficients ("J2", "J3") to differentiate by,
      in the order of the returned columns (empty: no J columns)

    Returns
    -------
    X : (N, 12) states after dt;  Phi : (N, 12, 12) dX/dx (block-diagonal: the spacecraft
    do not interact);  dXdJ : (N, 12, len(names)) dX/dJ
    """
    x = np.asarray(x, float)
    N, nJ = x.shape[0], len(names)
    p = 6 + nJ
    r = np.ascontiguousarray(np.concatenate([x[:, 0:3], x[:, 6:9]]))  # (2N, 3): spacecraft 1 then 2
    v = np.ascontiguousarray(np.concatenate([x[:, 3:6], x[:, 9:12]]))
    Sr = np.zeros((2 * N, 3, p))
    Sv = np.zeros((2 * N, 3, p))
    Sr[:, :, 0:3] = np.eye(3)
    Sv[:, :, 3:6] = np.eye(3)
    j2 = np.ascontiguousarray(np.tile(np.broadcast_to(np.asarray(J2, float), (N,)), 2))
    j3 = np.ascontiguousarray(np.tile(np.broadcast_to(np.asarray(J3, float), (N,)), 2))
    col = {name: 6 + c for c, name in enumerate(names)}
    _rkn8_variational(r, v, Sr, Sv, float(dt), float(mu), float(R), j2, j3, col.get("J2", -1), col.get("J3", -1),
                      int(substeps), RKN_A, RKN_C, RKN_B, RKN_BBAR)
    X = np.concatenate([r[:N], v[:N], r[N:], v[N:]], axis=1)
    S = np.concatenate([Sr, Sv], axis=1)  # (2N, 6, p)
    Phi = np.zeros((N, 12, 12))
    Phi[:, 0:6, 0:6] = S[:N, :, :6]
    Phi[:, 6:12, 6:12] = S[N:, :, :6]
    dXdJ = np.concatenate([S[:N, :, 6:], S[N:, :, 6:]], axis=1)
    return X, Phi, dXdJ


def measurement_jacobian(X) -> np.ndarray:
    """d[range, range-rate] / dx for states X (..., 12): (..., 2, 12)."""
    dr = X[..., 0:3] - X[..., 6:9]
    dv = X[..., 3:6] - X[..., 9:12]
    rho = np.linalg.norm(dr, axis=-1, keepdims=True)
    u = dr / rho
    rhodot = np.sum(u * dv, axis=-1, keepdims=True)
    d_rate_dr = (dv - rhodot * u) / rho
    H = np.zeros(X.shape[:-1] + (2, 12))
    H[..., 0, 0:3], H[..., 0, 6:9] = u, -u
    H[..., 1, 0:3], H[..., 1, 6:9] = d_rate_dr, -d_rate_dr
    H[..., 1, 3:6], H[..., 1, 9:12] = u, -u
    return H
