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


def _rkn8(r, v, dt, mu, R, J2, J3, substeps, A2, C, B, BBAR):
    """RKN8 over dt for n points. r, v: (3, n) km, km/s; J2, J3: (n,). Returns new (r, v)."""
    n_stages = C.shape[0]
    n = r.shape[1]
    h = dt / substeps
    ax = np.empty((n_stages, n))
    ay = np.empty((n_stages, n))
    az = np.empty((n_stages, n))
    k2 = 1.5 * mu * R * R
    k3 = 2.5 * mu * R * R * R
    k3z = 0.5 * mu * R * R * R
    ro = r.copy()
    vo = v.copy()
    for _ in range(substeps):
        for s in range(n_stages):
            cs = h * C[s]
            for p in range(n):
                x = ro[0, p] + cs * vo[0, p]
                y = ro[1, p] + cs * vo[1, p]
                z = ro[2, p] + cs * vo[2, p]
                for j in range(s):
                    a = h * h * A2[s, j]
                    x += a * ax[j, p]
                    y += a * ay[j, p]
                    z += a * az[j, p]
                ir2 = 1.0 / (x * x + y * y + z * z)
                ir = np.sqrt(ir2)
                ir3 = ir * ir2
                ir5 = ir3 * ir2
                sz = z * ir
                s2 = sz * sz
                two_body = -mu * ir3
                j2_term = k2 * J2[p] * ir5
                f_xy = two_body + j2_term * (5.0 * s2 - 1.0) + k3 * J3[p] * ir5 * ir2 * z * (7.0 * s2 - 3.0)
                f_z = two_body + j2_term * (5.0 * s2 - 3.0)
                ax[s, p] = f_xy * x
                ay[s, p] = f_xy * y
                az[s, p] = f_z * z + k3z * J3[p] * ir5 * ((35.0 * s2 - 30.0) * s2 + 3.0)
        for p in range(n):
            px = py = pz = qx = qy = qz = 0.0
            for j in range(n_stages):
                px += BBAR[j] * ax[j, p]
                py += BBAR[j] * ay[j, p]
                pz += BBAR[j] * az[j, p]
                qx += B[j] * ax[j, p]
                qy += B[j] * ay[j, p]
                qz += B[j] * az[j, p]
            ro[0, p] += h * vo[0, p] + h * h * px
            ro[1, p] += h * vo[1, p] + h * h * py
            ro[2, p] += h * vo[2, p] + h * h * pz
            vo[0, p] += h * qx
            vo[1, p] += h * qy
            vo[2, p] += h * qz
    return ro, vo


rkn8 = numba.njit(cache=True, error_model="numpy")(_rkn8) if AVAILABLE else None
