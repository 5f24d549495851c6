"""Compiled hot-path kernel: the RKN8 step fused over stages and points (Numba).

Numba is an optional accelerator. :func:`liaison.dynamics.propagate_components` uses
this kernel when Numba imports and ``LIAISON_NUMBA=0`` is not set; otherwise it runs
the NumPy path, which is the reference (``tests/test_dynamics_kernels.py`` checks they
agree to round-off). The arithmetic is the same as ``liaison.dynamics`` line for line;
fusing it removes NumPy's temporaries, about 4x faster on the bank's arrays.
"""

from __future__ import annotations

import os

import numpy as np

try:  # pragma: no cover - exercised when numba is installed
    if os.environ.get("LIAISON_NUMBA", "1") == "0":
        raise ImportError("disabled by LIAISON_NUMBA=0")
    import numba
except ImportError:  # pragma: no cover
    numba = None

AVAILABLE = numba is not None


BLOCK = 256  # points per cache block: the stage accelerations of a block fit in L1/L2


def _rkn8(r, v, dt, mu, R, J2, J3, substeps, A2, C, B, BBAR):
    """RKN8 over dt for n points. r, v: (3, n) km, km/s; J2, J3: (n,). Returns new (r, v).

    Points are processed in blocks of ``BLOCK`` (each block's 12 stage accelerations stay
    in cache), with the point index innermost so that LLVM vectorises the loops.
    """
    n_stages = C.shape[0]
    n = r.shape[1]
    h = dt / substeps
    k2 = 1.5 * mu * R * R
    k3 = 2.5 * mu * R * R * R
    k3z = 0.5 * mu * R * R * R
    ro = r.copy()
    vo = v.copy()
    acc = np.empty((n_stages, 3, BLOCK))
    x = np.empty(BLOCK)
    y = np.empty(BLOCK)
    z = np.empty(BLOCK)
    for start in range(0, n, BLOCK):
        m = min(BLOCK, n - start)
        for _ in range(substeps):
            for s in range(n_stages):
                cs = h * C[s]
                for q in range(m):
                    p = start + q
                    x[q] = ro[0, p] + cs * vo[0, p]
                    y[q] = ro[1, p] + cs * vo[1, p]
                    z[q] = ro[2, p] + cs * vo[2, p]
                for j in range(s):
                    a = h * h * A2[s, j]
                    for q in range(m):
                        x[q] += a * acc[j, 0, q]
                        y[q] += a * acc[j, 1, q]
                        z[q] += a * acc[j, 2, q]
                for q in range(m):
                    p = start + q
                    xp, yp, zp = x[q], y[q], z[q]
                    ir2 = 1.0 / (xp * xp + yp * yp + zp * zp)
                    ir = np.sqrt(ir2)
                    ir3 = ir * ir2
                    ir5 = ir3 * ir2
                    sz = zp * ir
                    s2 = sz * sz
                    two_body = -mu * ir3
                    j2_term = k2 * J2[p] * ir5
                    f_xy = two_body + j2_term * (5.0 * s2 - 1.0) + k3 * J3[p] * ir5 * ir2 * zp * (7.0 * s2 - 3.0)
                    f_z = two_body + j2_term * (5.0 * s2 - 3.0)
                    acc[s, 0, q] = f_xy * xp
                    acc[s, 1, q] = f_xy * yp
                    acc[s, 2, q] = f_z * zp + k3z * J3[p] * ir5 * ((35.0 * s2 - 30.0) * s2 + 3.0)
            for c in range(3):
                for q in range(m):
                    ro[c, start + q] += h * vo[c, start + q]
            for j in range(n_stages):
                bb = h * h * BBAR[j]
                b = h * B[j]
                for c in range(3):
                    for q in range(m):
                        ro[c, start + q] += bb * acc[j, c, q]
                        vo[c, start + q] += b * acc[j, c, q]
    return ro, vo


rkn8 = numba.njit(cache=True, error_model="numpy")(_rkn8) if AVAILABLE else None


N_SC1 = 13  # spacecraft-1 sigma states per hypothesis: centre, +-6 columns (see liaison.ukf)
N_SC2 = 25  # spacecraft-2 sigma states: centre, +-12 columns
N_PTS = N_SC1 + N_SC2


def _cholesky_lower(C, L):
    """In-place lower Cholesky of a small SPD matrix into L; False if a pivot is not positive."""
    n = C.shape[0]
    for j in range(n):
        s = C[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            t = C[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0
    return True


def _range_rangerate(s, out):
    """rho, rhodot of one 12-state into out[0:2] (see liaison.measurements)."""
    dx, dy, dz = s[0] - s[6], s[1] - s[7], s[2] - s[8]
    du, dv, dw = s[3] - s[9], s[4] - s[10], s[5] - s[11]
    rho = np.sqrt(dx * dx + dy * dy + dz * dz)
    out[0] = rho
    out[1] = (dx * du + dy * dv + dz * dw) / rho


def _bank_step(x, P, J2, J3, z, dt, mu, R, Q, Rm, spread, w, extra, substeps, A2, C, B, BBAR):
    """One unscented predict + update of every hypothesis, fused (same sums as liaison.ukf).

    x : (M, 12);  P : (M, 12, 12);  J2, J3 : (M,);  z : (2,);  Q : (12, 12);  Rm : (2, 2)
    Returns x_pred, P_pred, x_post, P_post, z_pred (M, 2), S (M, 2, 2), innovation (M, 2),
    loglik (M,), ok (M,) False where the Cholesky factor failed (the caller repairs those).
    """
    M = x.shape[0]
    n = M * N_PTS
    pr = np.empty((3, n))
    pv = np.empty((3, n))
    pj2 = np.empty(n)
    pj3 = np.empty(n)
    ok = np.ones(M, dtype=np.bool_)
    Cm = np.empty((12, 12))
    Lm = np.empty((12, 12))
    d = np.empty(12)
    for m in range(M):
        for i in range(12):
            d[i] = np.sqrt(max(P[m, i, i], 1e-300))
        for i in range(12):
            for j in range(12):
                Cm[i, j] = 0.5 * (P[m, i, j] + P[m, j, i]) / (d[i] * d[j])
        if not _cholesky_lower(Cm, Lm):
            ok[m] = False
            for i in range(12):
                for j in range(12):
                    Lm[i, j] = 1.0 if i == j else 0.0
        base = m * N_PTS
        for q in range(N_PTS):
            pj2[base + q] = J2[m]
            pj3[base + q] = J3[m]
        for c in range(3):  # centres
            pr[c, base] = x[m, c]
            pv[c, base] = x[m, 3 + c]
            pr[c, base + N_SC1] = x[m, 6 + c]
            pv[c, base + N_SC1] = x[m, 9 + c]
        for j in range(6):  # spacecraft 1: columns 0..5 only
            for c in range(3):
                off_r = spread * d[c] * Lm[c, j]
                off_v = spread * d[3 + c] * Lm[3 + c, j]
                pr[c, base + 1 + j] = x[m, c] + off_r
                pv[c, base + 1 + j] = x[m, 3 + c] + off_v
                pr[c, base + 7 + j] = x[m, c] - off_r
                pv[c, base + 7 + j] = x[m, 3 + c] - off_v
        for j in range(12):  # spacecraft 2: every column
            for c in range(3):
                off_r = spread * d[6 + c] * Lm[6 + c, j]
                off_v = spread * d[9 + c] * Lm[9 + c, j]
                pr[c, base + N_SC1 + 1 + j] = x[m, 6 + c] + off_r
                pv[c, base + N_SC1 + 1 + j] = x[m, 9 + c] + off_v
                pr[c, base + N_SC1 + 13 + j] = x[m, 6 + c] - off_r
                pv[c, base + N_SC1 + 13 + j] = x[m, 9 + c] - off_v
    mr, mv = _rkn8(pr, pv, dt, mu, R, pj2, pj3, substeps, A2, C, B, BBAR)

    x_pred = np.empty((M, 12))
    P_pred = np.empty((M, 12, 12))
    x_post = np.empty((M, 12))
    P_post = np.empty((M, 12, 12))
    z_pred = np.empty((M, 2))
    S_out = np.empty((M, 2, 2))
    innov = np.empty((M, 2))
    loglik = np.empty(M)
    Dt = np.empty((12, 24))  # deviations, state-major so the sums over sigma points are contiguous
    Et = np.empty((2, 24))
    Gt = np.empty((12, 24))
    K = np.empty((12, 2))
    dbar = np.empty(12)
    g = np.empty(12)
    chi0 = np.empty(12)
    pt = np.empty(12)
    g0 = np.empty(2)
    gi = np.empty(2)
    log2pi = np.log(2.0 * np.pi)
    for m in range(M):
        base = m * N_PTS
        for c in range(3):
            chi0[c] = mr[c, base]
            chi0[3 + c] = mv[c, base]
            chi0[6 + c] = mr[c, base + N_SC1]
            chi0[9 + c] = mv[c, base + N_SC1]
        for i in range(24):
            col = i % 12
            sc1 = base + 1 + (i // 12) * 6 + col  # sc1: plus at 1+j, minus at 7+j (j < 6)
            sc2 = base + N_SC1 + 1 + (i // 12) * 12 + col
            for c in range(3):
                if col < 6:
                    Dt[c, i] = mr[c, sc1] - chi0[c]
                    Dt[3 + c, i] = mv[c, sc1] - chi0[3 + c]
                else:
                    Dt[c, i] = 0.0
                    Dt[3 + c, i] = 0.0
                Dt[6 + c, i] = mr[c, sc2] - chi0[6 + c]
                Dt[9 + c, i] = mv[c, sc2] - chi0[9 + c]
        for a in range(12):
            s = 0.0
            for i in range(24):
                s += Dt[a, i]
            dbar[a] = w * s
            x_pred[m, a] = chi0[a] + dbar[a]
        for a in range(12):
            for b in range(a, 12):
                s = 0.0
                for i in range(24):
                    s += Dt[a, i] * Dt[b, i]
                v = w * s + extra * dbar[a] * dbar[b] + Q[a, b]
                P_pred[m, a, b] = v
                P_pred[m, b, a] = v
        _range_rangerate(chi0, g0)
        for i in range(24):
            for a in range(12):
                pt[a] = chi0[a] + Dt[a, i]
            _range_rangerate(pt, gi)
            Et[0, i] = gi[0] - g0[0]
            Et[1, i] = gi[1] - g0[1]
        ebar0 = ebar1 = s00 = s01 = s11 = 0.0
        for i in range(24):
            ebar0 += Et[0, i]
            ebar1 += Et[1, i]
            s00 += Et[0, i] * Et[0, i]
            s01 += Et[0, i] * Et[1, i]
            s11 += Et[1, i] * Et[1, i]
        ebar0 *= w
        ebar1 *= w
        S00 = w * s00 + extra * ebar0 * ebar0 + Rm[0, 0]
        S01 = w * s01 + extra * ebar0 * ebar1 + Rm[0, 1]
        S10 = w * s01 + extra * ebar1 * ebar0 + Rm[1, 0]
        S11 = w * s11 + extra * ebar1 * ebar1 + Rm[1, 1]
        det = S00 * S11 - S01 * S10
        i00, i01, i10, i11 = S11 / det, -S01 / det, -S10 / det, S00 / det
        zp0, zp1 = g0[0] + ebar0, g0[1] + ebar1
        e0, e1 = z[0] - zp0, z[1] - zp1
        for a in range(12):
            t0 = 0.0
            t1 = 0.0
            for i in range(24):
                t0 += Dt[a, i] * Et[0, i]
                t1 += Dt[a, i] * Et[1, i]
            T0 = w * t0 + extra * dbar[a] * ebar0
            T1 = w * t1 + extra * dbar[a] * ebar1
            K[a, 0] = T0 * i00 + T1 * i10
            K[a, 1] = T0 * i01 + T1 * i11
            x_post[m, a] = x_pred[m, a] + K[a, 0] * e0 + K[a, 1] * e1
            for i in range(24):
                Gt[a, i] = Dt[a, i] - (K[a, 0] * Et[0, i] + K[a, 1] * Et[1, i])
            g[a] = dbar[a] - (K[a, 0] * ebar0 + K[a, 1] * ebar1)
        for a in range(12):
            for b in range(a, 12):
                s = 0.0
                for i in range(24):
                    s += Gt[a, i] * Gt[b, i]
                krk = (K[a, 0] * (Rm[0, 0] * K[b, 0] + Rm[0, 1] * K[b, 1])
                       + K[a, 1] * (Rm[1, 0] * K[b, 0] + Rm[1, 1] * K[b, 1]))
                v = w * s + extra * g[a] * g[b] + Q[a, b] + krk
                P_post[m, a, b] = v
                P_post[m, b, a] = v
        z_pred[m, 0] = zp0
        z_pred[m, 1] = zp1
        S_out[m, 0, 0] = S00
        S_out[m, 0, 1] = S01
        S_out[m, 1, 0] = S10
        S_out[m, 1, 1] = S11
        innov[m, 0] = e0
        innov[m, 1] = e1
        maha = e0 * (i00 * e0 + i01 * e1) + e1 * (i10 * e0 + i11 * e1)
        loglik[m] = -0.5 * (maha + np.log(det) + 2.0 * log2pi)
    return x_pred, P_pred, x_post, P_post, z_pred, S_out, innov, loglik, ok


if AVAILABLE:  # rebind the helpers to their compiled versions before bank_step is compiled
    _rkn8 = rkn8
    _cholesky_lower = numba.njit(cache=True, error_model="numpy")(_cholesky_lower)
    _range_rangerate = numba.njit(cache=True, error_model="numpy")(_range_rangerate)
    bank_step = numba.njit(cache=True, error_model="numpy")(_bank_step)
else:  # pragma: no cover
    bank_step = None
