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
