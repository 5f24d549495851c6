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

A body that turns (issue 12) adds the degree-2 tesseral field: its gradient and its C22,
S22 partials are analytic in the body frame (:func:`_tesseral_gravity`) and rotated into
the inertial one at each stage's time (:func:`_rotating_gravity`,
:func:`_rkn8_variational_rotating`, the derivative of ``_kernels.rkn8_rotating``).

Units: km, s, km/s, km/s^2; J dimensionless. The kernel is compiled with Numba when it
is available (a core dependency); the same Python code runs without it, slowly.
"""

from __future__ import annotations

import numpy as np

from liaison import _kernels, shfield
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


def _tesseral_gravity(rb, mu, R, C22, S22, a, G, dC, dS):
    """The degree-2 tesseral acceleration a (3,), its gradient G = da/dr (3, 3) and its
    partials dC = da/dC22, dS = da/dS22 (3,) at a body-fixed position rb (3,) km.

    With U = k g / r^5 (a = grad U), k = 3 mu R^2 and g = C22 (x^2 - y^2) + 2 S22 x y:
    a_i = k (g_i / r^5 - 5 g x_i / r^7) and
    G_ij = k (g_ij / r^5 - 5 (g_i x_j + g_j x_i + g delta_ij) / r^7 + 35 g x_i x_j / r^9),
    g_i = 2 (C22 x + S22 y, S22 x - C22 y, 0), g_ij = 2 [[C22, S22, 0], [S22, -C22, 0], [0, 0, 0]].
    a is linear in (C22, S22), so dC and dS are a at (1, 0) and (0, 1).
    """
    x, y = rb[0], rb[1]
    ir2 = 1.0 / (rb[0] * rb[0] + rb[1] * rb[1] + rb[2] * rb[2])
    k = 3.0 * mu * R * R
    k5 = k * ir2 * ir2 * np.sqrt(ir2)
    k7 = k5 * ir2
    k9 = k7 * ir2
    for which in range(3):  # 0: the field (C22, S22); 1: unit C22; 2: unit S22
        c = C22 if which == 0 else (1.0 if which == 1 else 0.0)
        sn = S22 if which == 0 else (1.0 if which == 2 else 0.0)
        g = c * (x * x - y * y) + 2.0 * sn * x * y
        g0 = 2.0 * (c * x + sn * y)
        g1 = 2.0 * (sn * x - c * y)
        out0 = k5 * g0 - 5.0 * k7 * g * x
        out1 = k5 * g1 - 5.0 * k7 * g * y
        out2 = -5.0 * k7 * g * rb[2]
        if which == 0:
            a[0], a[1], a[2] = out0, out1, out2
            gi = (g0, g1, 0.0)
            gij = ((2.0 * c, 2.0 * sn, 0.0), (2.0 * sn, -2.0 * c, 0.0), (0.0, 0.0, 0.0))
            for i in range(3):
                for j in range(3):
                    h = k5 * gij[i][j] - 5.0 * k7 * (gi[i] * rb[j] + gi[j] * rb[i])
                    if i == j:
                        h -= 5.0 * k7 * g
                    G[i, j] = h + 35.0 * k9 * g * rb[i] * rb[j]
        elif which == 1:
            dC[0], dC[1], dC[2] = out0, out1, out2
        else:
            dS[0], dS[1], dS[2] = out0, out1, out2


def _rotating_gravity(r, th, mu, R, J2, J3, C22, S22, a, G, dJ2, dJ3, dC, dS, tmp, at, Gt, dCb, dSb, rb):
    """Acceleration, gradient and the four coefficient partials at an inertial r (3,) km in
    the field turned by the prime-meridian angle th (rad): the zonal part in the inertial
    frame (it is symmetric about the spin axis), the tesseral part in the body frame,
    rotated back (G_t = Rz(th) G_body Rz(th)^T)."""
    _gravity(r, mu, R, J2, J3, a, G, dJ2, dJ3, tmp)
    ct, st = np.cos(th), np.sin(th)
    rb[0] = ct * r[0] + st * r[1]
    rb[1] = ct * r[1] - st * r[0]
    rb[2] = r[2]
    _tesseral_gravity(rb, mu, R, C22, S22, at, Gt, dCb, dSb)
    rot = ((ct, -st, 0.0), (st, ct, 0.0), (0.0, 0.0, 1.0))  # body -> inertial
    for i in range(3):
        a[i] += rot[i][0] * at[0] + rot[i][1] * at[1] + rot[i][2] * at[2]
        dC[i] = rot[i][0] * dCb[0] + rot[i][1] * dCb[1] + rot[i][2] * dCb[2]
        dS[i] = rot[i][0] * dSb[0] + rot[i][1] * dSb[1] + rot[i][2] * dSb[2]
        for j in range(3):
            h = 0.0
            for p in range(3):
                for q in range(3):
                    h += rot[i][p] * Gt[p, q] * rot[j][q]
            G[i, j] += h


def _rkn8_variational_rotating(r, v, Sr, Sv, t0, dt, mu, R, J2, J3, C22, S22, omega, W0, col_J2, col_J3, col_C22,
                               col_S22, substeps, A2, C, B, BBAR):
    """:func:`_rkn8_variational` in the field that turns with the body (J2, J3, C22, S22).

    r, v : (n, 3) inertial km, km/s at the absolute time t0 (s);  Sr, Sv : (n, 3, p);
    J2, J3, C22, S22 : (n,);  omega rad/s, W0 rad;  col_* : column of theta holding that
    coefficient, or -1. Each stage is evaluated at its time t0 + (i + C_s) h, like
    :func:`liaison._kernels._rkn8_rotating`, whose states these are (to round-off).
    """
    n_stages = C.shape[0]
    n, _, p = Sr.shape
    h = dt / substeps
    acc = np.empty((n_stages, 3))
    K = np.empty((n_stages, 3, p))
    rs = np.empty(3)
    Ss = np.empty((3, p))
    a = np.empty(3)
    G = np.empty((3, 3))
    dJ2 = np.empty(3)
    dJ3 = np.empty(3)
    dC = np.empty(3)
    dS = np.empty(3)
    tmp = np.empty(5)
    at = np.empty(3)
    Gt = np.empty((3, 3))
    dCb = np.empty(3)
    dSb = np.empty(3)
    rb = np.empty(3)
    for m in range(n):
        for i in range(substeps):
            for s in range(n_stages):
                th = W0 + omega * (t0 + (i + C[s]) * h)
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
                _rotating_gravity(rs, th, mu, R, J2[m], J3[m], C22[m], S22[m], a, G, dJ2, dJ3, dC, dS, tmp, at, Gt,
                                  dCb, dSb, rb)
                for c in range(3):
                    acc[s, c] = a[c]
                    for j in range(p):
                        K[s, c, j] = G[c, 0] * Ss[0, j] + G[c, 1] * Ss[1, j] + G[c, 2] * Ss[2, j]
                    if col_J2 >= 0:
                        K[s, c, col_J2] += dJ2[c]
                    if col_J3 >= 0:
                        K[s, c, col_J3] += dJ3[c]
                    if col_C22 >= 0:
                        K[s, c, col_C22] += dC[c]
                    if col_S22 >= 0:
                        K[s, c, col_S22] += dS[c]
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
    _tesseral_gravity = _nj(_tesseral_gravity)
    _rotating_gravity = _nj(_rotating_gravity)
    _rkn8_variational_rotating = _nj(_rkn8_variational_rotating)


def gravity(r, mu, R, J2=0.0, J3=0.0):
    """Acceleration (3,) km/s^2, its Jacobian (3, 3) 1/s^2, and da/dJ2, da/dJ3 (3,) at one r (3,) km."""
    a, G, d2, d3 = np.empty(3), np.empty((3, 3)), np.empty(3), np.empty(3)
    _gravity(np.asarray(r, float), float(mu), float(R), float(J2), float(J3), a, G, d2, d3, np.empty(5))
    return a, G, d2, d3


def rotating_gravity(r, t, mu, R, J2=0.0, J3=0.0, C22=0.0, S22=0.0, omega=0.0, W0=0.0):
    """At one inertial r (3,) km and time t (s) in the turning field: the acceleration (3,)
    km/s^2, its Jacobian (3, 3) 1/s^2, and da/dJ2, da/dJ3, da/dC22, da/dS22 (3,) each."""
    a, G = np.empty(3), np.empty((3, 3))
    d = [np.empty(3) for _ in range(4)]
    _rotating_gravity(np.asarray(r, float), float(W0 + omega * t), float(mu), float(R), float(J2), float(J3),
                      float(C22), float(S22), a, G, d[0], d[1], d[2], d[3], np.empty(5), np.empty(3),
                      np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(3))
    return a, G, *d


def rotates(J, names, fixed) -> bool:
    """Whether :func:`trajectory_sensitivities` of the coefficients J (nJ,) of ``names`` (not a
    degree-N set) and the ``fixed`` others runs the rotating kernel (C22 or S22 nonzero or
    estimated); when it does not, t0, omega and W0 cannot change its returns."""
    values = {**fixed, **dict(zip(names, J))}
    C22, S22 = float(values.get("C22", 0.0)), float(values.get("S22", 0.0))
    return C22 != 0.0 or S22 != 0.0 or "C22" in names or "S22" in names


def trajectory_sensitivities(x0, J, names, fixed, dts, mu, R, substeps, *, t0=0.0, omega=0.0, W0=0.0):
    """States and sensitivities of both spacecraft at steps 1..K.

    Parameters
    ----------
    x0 : (12,) km, km/s at t0 ([r1, v1, r2, v2]);  J : (nJ,) values of ``names`` (J2, J3, C22, S22)
    fixed : non-estimated coefficients' values;  dts : (K,) s, the steps;  substeps : RKN8 per step
    t0 : s, absolute time of x0;  omega : rad/s, W0 : rad, the body's rotation. When C22 or
      S22 is in the field or among ``names`` the rotating kernel runs, each step from its
      absolute time; otherwise the zonal one (time and rotation cannot matter). When ``names``
      is a degree-N set (:func:`liaison.shfield.is_degree_set`) the set's own field and
      variational equations run (:func:`liaison.shfield.trajectory_sensitivities`; ``fixed``
      is not used: every term of degree 2..N is estimated, the others are 0)

    Returns
    -------
    X : (K, 12) states;  D : (K, 12, 12 + nJ) dX_k / d[x0, J] (block-diagonal in x0)
    """
    if shfield.is_degree_set(names):  # a degree-N set (issue 29): its own variational equations
        return shfield.trajectory_sensitivities(np.asarray(x0, float), J, tuple(names), dts, mu, R, substeps, t0=t0,
                                                omega=omega, W0=W0)
    values = {**fixed, **dict(zip(names, J))}
    J2, J3 = float(values.get("J2", 0.0)), float(values.get("J3", 0.0))
    C22, S22 = float(values.get("C22", 0.0)), float(values.get("S22", 0.0))
    rotating = rotates(J, names, fixed)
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
    c22, s22 = np.full(2, C22), np.full(2, S22)
    _trajectory(r, v, Sr, Sv, dts, float(t0), float(mu), float(R), j2, j3, c22, s22, float(omega), float(W0),
                col.get("J2", -1), col.get("J3", -1), col.get("C22", -1), col.get("S22", -1), rotating,
                int(substeps), RKN_A, RKN_C, RKN_B, RKN_BBAR, X, D)
    return X, D


def _trajectory(r, v, Sr, Sv, dts, t0, mu, R, j2, j3, c22, s22, omega, W0, col_J2, col_J3, col_C22, col_S22,
                rotating, substeps, A2, C, B, BBAR, X, D):
    """The step loop of :func:`trajectory_sensitivities` (compiled with the kernels): each step
    of both spacecraft and their sensitivities, then X[k] and D[k] filled from them."""
    t = t0
    for k in range(dts.size):
        if rotating:
            _rkn8_variational_rotating(r, v, Sr, Sv, t, dts[k], mu, R, j2, j3, c22, s22, omega, W0, col_J2, col_J3,
                                       col_C22, col_S22, substeps, A2, C, B, BBAR)
        else:
            _rkn8_variational(r, v, Sr, Sv, dts[k], mu, R, j2, j3, col_J2, col_J3, substeps, A2, C, B, BBAR)
        t += dts[k]
        p = Sr.shape[2]
        for sc in range(2):
            for c in range(3):
                X[k, 6 * sc + c] = r[sc, c]
                X[k, 6 * sc + 3 + c] = v[sc, c]
                for j in range(6):
                    D[k, 6 * sc + c, 6 * sc + j] = Sr[sc, c, j]
                    D[k, 6 * sc + 3 + c, 6 * sc + j] = Sv[sc, c, j]
                for j in range(6, p):
                    D[k, 6 * sc + c, 6 + j] = Sr[sc, c, j]
                    D[k, 6 * sc + 3 + c, 6 + j] = Sv[sc, c, j]


if _kernels.AVAILABLE:
    _trajectory = _nj(_trajectory)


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
