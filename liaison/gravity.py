"""A gravity field of any degree: fully normalised spherical harmonics (issue 29).

The potential of a body of gravitational parameter ``mu`` (km^3/s^2) and reference
radius ``R`` (km), in its body-fixed frame, is

    U(r) = mu/R sum_{n=0..N} sum_{m=0..n} (Cbar_nm Vbar_nm(r) + Sbar_nm Wbar_nm(r)),
    Vbar_nm + i Wbar_nm = N_nm (R/r)^(n+1) P_nm(sin lat) exp(i m lon),

with the acceleration a = grad U. This module returns Phi = -U (:func:`potential_sh`),
the sign :func:`liaison.dynamics.potential` uses (a = -grad Phi). ``P_nm`` carries no
Condon-Shortley phase, and ``N_nm = sqrt((2 - delta_m0) (2n + 1) (n - m)! / (n + m)!)``
is the 4-pi ("full") normalisation (:func:`liaison.bodies.normalisation_factor`): the
unnormalised C_nm = N_nm Cbar_nm, and the zonal J_n = -C_n0. These are the conventions of
Dawn's SHADR files and of pyshtools' ``4pi``, ``csphase=1``.

**The central term is taken from the array.** ``C[0, 0]`` multiplies mu/r like any other
coefficient: pass 1 for the whole field (as Dawn's files do), 0 for its non-central part
alone. Degree 1 (``C[1, *]``, ``S[1, 1]``) is used as given too (0 in a centre-of-mass
frame). ``S[n, 0]`` must be 0 and the entries above the diagonal (m > n) must be 0: a
non-zero there is refused as a transposed or mis-filled table.

**Recursion.** Cunningham's (1970) functions V_nm, W_nm in Cartesian coordinates
(Montenbruck & Gill, "Satellite Orbits", 2000, eqs. 3.29-3.33), written for the
normalised Vbar = N_nm V: the sectorials

    Vbar_mm = f_m (x Vbar_{m-1,m-1} - y Wbar_{m-1,m-1}) R/r^2,   f_1 = sqrt(3),
    f_m = sqrt((2m + 1) / (2m)) (m >= 2),

and down each column m the standard forward-column recursion of the normalised
Legendre functions (Holmes & Featherstone 2002, eq. 11, times (R/r)^(n+1)):

    Vbar_nm = a_nm z R/r^2 Vbar_{n-1,m} - b_nm R^2/r^2 Vbar_{n-2,m},
    a_nm = sqrt((2n - 1)(2n + 1) / ((n - m)(n + m))),
    b_nm = sqrt((2n + 1)(n + m - 1)(n - m - 1) / ((2n - 3)(n - m)(n + m))),

with the same for Wbar. It has no singularity at the poles (x = y = 0 is an ordinary
point) and no factorials: every factor is O(n). Above the reference radius every term is
at most of the size of its Legendre function, and the forward-column recursion is stable
until the sectorials underflow, in the thousands of degrees (Holmes & Featherstone 2002
discuss that limit; we have not tested near it). We state :data:`MAX_DEGREE` = 200, refuse
beyond it, and test against pyshtools at 100 and 200.

**Derivatives.** A derivative of sum (A Vbar + B Wbar) is again such a sum, one degree
higher, with coefficients that depend on (A, B) only (Montenbruck & Gill eq. 3.33 in
normalised form, :func:`derivative_fields`). So the acceleration is the field sum of three
coefficient tables of degree N + 1, and the gravity-gradient tensor of six of degree
N + 2, all formed once per field; per point there is one recursion and the sums.

Two implementations of the sums, held to each other to 1e-13 (tests/test_gravity_sh.py):
a NumPy reference (``*_numpy``) and a Numba kernel (the default when Numba imports, as in
:mod:`liaison._kernels`), and :func:`rkn8_sh`, the RKN8 propagator of
:mod:`liaison.dynamics` in a turning field of any degree, for the truth path.
Measured accuracy and speed are in docs/method.md, "A degree-N field".
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass

import numpy as np

from liaison import _kernels
from liaison.bodies import normalisation_factor
from liaison.dynamics import N_STAGES, RKN_A, RKN_B, RKN_BBAR, RKN_C
from liaison.gravity_checks import MAX_DEGREE, GravityInputError, _as_float, _field_arrays  # noqa: F401 (re-exported)

__all__ = ["MAX_DEGREE", "GravityInputError", "normalise", "unnormalised_to_normalised", "normalised_to_unnormalised",
           "zonal_tesseral_field", "derivative_fields", "potential_sh", "acceleration_sh", "gravity_gradient_sh",
           "potential_sh_numpy", "acceleration_sh_numpy", "gravity_gradient_sh_numpy", "propagate_sh",
           "propagate_sh_numpy", "rkn8_sh", "PreparedField", "prepare_field", "propagate_prepared"]

INSIDE_CHOICES = ("refuse", "allow")

numba = _kernels.numba
AVAILABLE = _kernels.AVAILABLE


# --- normalisation ----------------------------------------------------------------------

def normalise(n: int, m: int) -> float:
    """N_nm, the 4-pi normalisation factor: C_nm (unnormalised) = N_nm * Cbar_nm.

    The same as :func:`liaison.bodies.normalisation_factor` (exact rational arithmetic),
    so it is exact to rounding while N_nm is a normal double (n + m up to about 340).
    """
    return normalisation_factor(n, m)


def _factor_table(N: int) -> np.ndarray:
    f = np.zeros((N + 1, N + 1))
    for n in range(N + 1):
        for m in range(n + 1):
            f[n, m] = normalise(n, m)
    return f


def unnormalised_to_normalised(C, S):
    """Unnormalised (C, S), each (N+1, N+1) indexed [n, m], to 4-pi normalised (Cbar, Sbar).

    Cbar_nm = C_nm / N_nm. Entries above the diagonal are kept at 0.
    """
    C, S = _field_arrays(C, S)
    f = _factor_table(C.shape[0] - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(f > 0, C / f, 0.0), np.where(f > 0, S / f, 0.0)


def normalised_to_unnormalised(C, S):
    """4-pi normalised (Cbar, Sbar), each (N+1, N+1), to unnormalised (C, S): C_nm = N_nm Cbar_nm."""
    C, S = _field_arrays(C, S)
    f = _factor_table(C.shape[0] - 1)
    return C * f, S * f


def zonal_tesseral_field(J2=0.0, J3=0.0, C22=0.0, S22=0.0):
    """The degree-3 field of :func:`liaison.dynamics.acceleration` as normalised (Cbar, Sbar), (4, 4).

    J2, J3, C22, S22 are unnormalised (J_n = -C_n0); Cbar[0, 0] = 1 (the central term).
    """
    C, S = np.zeros((4, 4)), np.zeros((4, 4))
    C[0, 0], C[2, 0], C[3, 0], C[2, 2], S[2, 2] = 1.0, -J2, -J3, C22, S22
    return unnormalised_to_normalised(C, S)


# --- checks ---------------------------------------------------------------------------------

def _constant(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise GravityInputError(name, f"must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise GravityInputError(name, f"must be finite and > 0, got {v}")
    return v


def _positions(r, radius: float, inside: str) -> np.ndarray:
    """r as a float (P, 3) array (from (..., 3)) after the checks: finite, not at the origin,
    and, with ``inside="refuse"``, not inside the reference radius."""
    if inside not in INSIDE_CHOICES:
        raise GravityInputError("inside", f"must be one of {INSIDE_CHOICES}, got {inside!r}")
    r = _as_float("r", r)
    if r.ndim == 0 or r.shape[-1] != 3:
        raise GravityInputError("r", f"shape {r.shape} is not (..., 3)")
    flat = r.reshape(-1, 3)
    if not np.isfinite(flat).all():
        bad = np.flatnonzero(~np.all(np.isfinite(flat), axis=1))
        raise GravityInputError("r", f"point {bad[0]} is {flat[bad[0]].tolist()}; positions must be finite")
    rn = np.sqrt(np.einsum("pi,pi->p", flat, flat))
    if not rn.all():
        raise GravityInputError("r", f"point {np.flatnonzero(rn == 0.0)[0]} is at the origin")
    if inside == "refuse" and np.any(rn < radius):
        p = int(np.argmin(rn))
        raise GravityInputError("r", f"point {p} is at {rn[p]:.6g} km, inside the reference radius {radius:g} km, "
                                     "where the series need not converge (inside='allow' evaluates it anyway)")
    return flat


# --- the field's coefficient tables --------------------------------------------------------

def derivative_fields(A, B) -> np.ndarray:
    """The x, y, z derivatives of a normalised field sum, as field sums one degree higher.

    A, B : (D+1, D+1), coefficients of Vbar and Wbar. Returns (3, 2, D+2, D+2): for each
    axis i, (A'_i, B'_i) with d/dx_i sum(A Vbar + B Wbar) = (1/R) sum(A'_i Vbar + B'_i Wbar).
    Montenbruck & Gill eq. 3.33 (unnormalised, from dV_nm/dx = (1/2R)[-V_{n+1,m+1} +
    (n-m+2)(n-m+1) V_{n+1,m-1}], ...), each term scaled by N_nm / N_{n+1,k}, which is O(n).
    """
    A, B = np.asarray(A, float), np.asarray(B, float)
    D = A.shape[0] - 1
    out = np.zeros((3, 2, D + 2, D + 2))
    for n in range(D + 1):
        g = (2 * n + 1) / (2 * n + 3)
        for m in range(n + 1):
            a, b = A[n, m], B[n, m] if m else 0.0
            s = math.sqrt(g * (n + m + 1) * (n - m + 1))  # (n-m+1) N_nm / N_{n+1,m}
            out[2, 0, n + 1, m] -= s * a
            out[2, 1, n + 1, m] -= s * b
            if m == 0:
                p = math.sqrt(0.5 * g * (n + 1) * (n + 2))  # N_n0 / N_{n+1,1}
                out[0, 0, n + 1, 1] -= p * a
                out[1, 1, n + 1, 1] -= p * a
                continue
            p = 0.5 * math.sqrt(g * (n + m + 1) * (n + m + 2))  # N_nm / (2 N_{n+1,m+1})
            q = 0.5 * math.sqrt((2.0 if m == 1 else 1.0) * g * (n - m + 1) * (n - m + 2))  # (n-m+2)! N_nm / (2 (n-m)! N_{n+1,m-1})
            out[0, 0, n + 1, m + 1] -= p * a
            out[0, 1, n + 1, m + 1] -= p * b
            out[0, 0, n + 1, m - 1] += q * a
            out[0, 1, n + 1, m - 1] += q * b
            out[1, 1, n + 1, m + 1] -= p * a
            out[1, 0, n + 1, m + 1] += p * b
            out[1, 1, n + 1, m - 1] -= q * a
            out[1, 0, n + 1, m - 1] += q * b
    out[:, 1, :, 0] = 0.0  # Wbar_n0 = 0: no sine term at order 0
    return out


GRADIENT_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # the six components of the symmetric tensor


TABLE_CACHE_SIZE = 16  # fields whose tables are kept (a map or a truth field calls with one field many times)
_TABLE_CACHE: dict = {}
_TABLE_LOCK = threading.Lock()  # the service computes maps in a thread pool


def _tables(C, S, kind: str) -> np.ndarray:
    """:func:`_form_tables`, kept for the last :data:`TABLE_CACHE_SIZE` fields (keyed by the
    tables' bytes and ``kind``): forming them is Python loops, 0.1 ms at degree 4 and 0.3 s
    at 200, against a few microseconds of the recursion per point. Returns a fresh copy."""
    C, S = np.ascontiguousarray(C, dtype=float), np.ascontiguousarray(S, dtype=float)
    key = (kind, C.shape, C.tobytes(), S.tobytes())
    with _TABLE_LOCK:
        T = _TABLE_CACHE.get(key)
    if T is None:
        T = _form_tables(C, S, kind)
        with _TABLE_LOCK:
            while len(_TABLE_CACHE) >= TABLE_CACHE_SIZE:
                _TABLE_CACHE.pop(next(iter(_TABLE_CACHE)))  # the oldest
            _TABLE_CACHE[key] = T
    return T.copy()


def _form_tables(C, S, kind: str) -> np.ndarray:
    """The field-sum tables of ``kind`` as one (2K, M, M) array, [2k] cosine and [2k+1] sine
    coefficients of output k, each indexed [m, n] (contiguous down a column, as the recursion
    runs). potential: K = 1, degree N; acceleration: K = 3, N + 1; gradient: K = 6, N + 2."""
    if kind == "potential":
        fields = [(C, S)]
    else:
        first = derivative_fields(C, S)
        if kind == "acceleration":
            fields = [(first[i, 0], first[i, 1]) for i in range(3)]
        else:
            second = [derivative_fields(first[i, 0], first[i, 1]) for i in range(3)]
            fields = [(second[i][j, 0], second[i][j, 1]) for i, j in GRADIENT_PAIRS]
    return np.ascontiguousarray(np.stack([t.T for pair in fields for t in pair]))


_SCALE = {"potential": (-1.0, 1), "acceleration": (1.0, 2), "gradient": (1.0, 3)}  # sign, power of R: mu/R^p


# --- the recursion: NumPy reference ---------------------------------------------------------

def _column_factors(M: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """f (M,): the sectorial factors; a, b (M, M) indexed [m, n]: the column recursion's.
    Formed once per M (:func:`_form_column_factors`); each call returns fresh copies."""
    return tuple(t.copy() for t in _cached_column_factors(int(M)))


@functools.lru_cache(maxsize=8)
def _cached_column_factors(M: int):
    return _form_column_factors(M)


def _form_column_factors(M: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f = np.zeros(M)
    a = np.zeros((M, M))
    b = np.zeros((M, M))
    for m in range(1, M):
        f[m] = math.sqrt(3.0) if m == 1 else math.sqrt((2 * m + 1) / (2 * m))
    for m in range(M):
        for n in range(m + 1, M):
            a[m, n] = math.sqrt((2 * n - 1) * (2 * n + 1) / ((n - m) * (n + m)))
            if n >= m + 2:
                b[m, n] = math.sqrt((2 * n + 1) * (n + m - 1) * (n - m - 1) / ((2 * n - 3) * (n - m) * (n + m)))
    return f, a, b


def _field_sums_numpy(r: np.ndarray, radius: float, T: np.ndarray) -> np.ndarray:
    """sum over (n, m) of T[2k][m, n] Vbar_nm + T[2k+1][m, n] Wbar_nm at each point; r (P, 3) -> (P, K)."""
    M = T.shape[1]
    f, a, b = _column_factors(M)
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    r2 = x * x + y * y + z * z
    rho = radius / r2
    xr, yr, zr, q = x * rho, y * rho, z * rho, radius * rho
    K = T.shape[0] // 2
    out = np.zeros((r.shape[0], K))
    vmm, wmm = radius / np.sqrt(r2), np.zeros_like(r2)
    for m in range(M):
        if m:
            vmm, wmm = f[m] * (xr * vmm - yr * wmm), f[m] * (xr * wmm + yr * vmm)
        v1, w1 = vmm, wmm
        v2 = w2 = np.zeros_like(r2)
        for n in range(m, M):
            if n > m:
                v1, v2 = a[m, n] * zr * v1 - b[m, n] * q * v2, v1
                w1, w2 = a[m, n] * zr * w1 - b[m, n] * q * w2, w1
            out += np.outer(v1, T[0::2, m, n]) + np.outer(w1, T[1::2, m, n])
    return out


# --- the recursion: compiled ----------------------------------------------------------------
# Blocks of points with the point index innermost (the layout liaison._kernels._rkn8 had before its
# stages were written out per point, liaison._rkn8_stages), so that LLVM vectorises the loops; every
# (n, m) step of the recursion is one pass over the block.

BLOCK = 128  # points per block: the recursion's ten work rows and the sums stay in L1


def _block_start(x, y, z, npts, radius, xr, yr, zr, q2, vmm, wmm):
    """The recursion's per-point factors x R/r^2, y R/r^2, z R/r^2, (R/r)^2 and Vbar_00 = R/r."""
    for p in range(npts):
        r2 = x[p] * x[p] + y[p] * y[p] + z[p] * z[p]
        rho = radius / r2
        xr[p] = x[p] * rho
        yr[p] = y[p] * rho
        zr[p] = z[p] * rho
        q2[p] = radius * rho
        vmm[p] = radius / np.sqrt(r2)
        wmm[p] = 0.0


def _block_sums(x, y, z, npts, radius, T, f, a, b, out, xr, yr, zr, q2, vmm, wmm, v1, w1, v2, w2):
    """The field sums of :func:`_field_sums_numpy` at npts points (x, y, z (BLOCK,) km) into
    out (K, BLOCK); the other arrays (BLOCK,) are work rows. The same sums in the same order."""
    K = out.shape[0]
    M = T.shape[1]
    _block_start(x, y, z, npts, radius, xr, yr, zr, q2, vmm, wmm)
    for k in range(K):
        for p in range(npts):
            out[k, p] = 0.0
    for m in range(M):
        if m > 0:
            fm = f[m]
            for p in range(npts):
                vn = fm * (xr[p] * vmm[p] - yr[p] * wmm[p])
                wmm[p] = fm * (xr[p] * wmm[p] + yr[p] * vmm[p])
                vmm[p] = vn
        for p in range(npts):
            v1[p] = vmm[p]
            w1[p] = wmm[p]
            v2[p] = 0.0
            w2[p] = 0.0
        for n in range(m, M):
            if n > m:
                an = a[m, n]
                bn = b[m, n]
                for p in range(npts):
                    vn = an * zr[p] * v1[p] - bn * q2[p] * v2[p]
                    wn = an * zr[p] * w1[p] - bn * q2[p] * w2[p]
                    v2[p] = v1[p]
                    v1[p] = vn
                    w2[p] = w1[p]
                    w1[p] = wn
            for k in range(K):
                ck = T[2 * k, m, n]
                sk = T[2 * k + 1, m, n]
                for p in range(npts):
                    out[k, p] += ck * v1[p] + sk * w1[p]


def _block_acceleration(x, y, z, npts, radius, T, f, a, b, ax, ay, az, xr, yr, zr, q2, vmm, wmm, v1, w1, v2, w2):
    """:func:`_block_sums` for the three acceleration tables (the hot loop of :func:`_rkn8_sh`),
    the sums fused into the recursion's pass: one pass over the block per (n, m) instead of
    four (measured 30 -> 24 ns per point and stage at degree 4; two degrees per pass gained
    nothing more, and a separate setup loop cost 1.5 ns). The same terms, summed in the same order."""
    M = T.shape[1]
    for p in range(npts):  # _block_start's loop, fused with the central term's
        r2 = x[p] * x[p] + y[p] * y[p] + z[p] * z[p]
        rho = radius / r2
        xr[p] = x[p] * rho
        yr[p] = y[p] * rho
        zr[p] = z[p] * rho
        q2[p] = radius * rho
        vmm[p] = radius / np.sqrt(r2)
        wmm[p] = 0.0
        ax[p] = T[0, 0, 0] * vmm[p]
        ay[p] = T[2, 0, 0] * vmm[p]
        az[p] = T[4, 0, 0] * vmm[p]
        v1[p] = vmm[p]
        v2[p] = 0.0
    for n in range(1, M):  # the zonal column: no sine terms
        an, bn = a[0, n], b[0, n]
        cx, cy, cz = T[0, 0, n], T[2, 0, n], T[4, 0, n]
        for p in range(npts):
            vn = an * zr[p] * v1[p] - bn * q2[p] * v2[p]
            v2[p] = v1[p]
            v1[p] = vn
            ax[p] += cx * vn
            ay[p] += cy * vn
            az[p] += cz * vn
    for m in range(1, M):
        fm = f[m]
        for n in range(m, M):
            an, bn = a[m, n], b[m, n]
            cx, sx, cy, sy, cz, sz = T[0, m, n], T[1, m, n], T[2, m, n], T[3, m, n], T[4, m, n], T[5, m, n]
            if n == m:
                for p in range(npts):
                    vn = fm * (xr[p] * vmm[p] - yr[p] * wmm[p])
                    wn = fm * (xr[p] * wmm[p] + yr[p] * vmm[p])
                    vmm[p] = vn
                    wmm[p] = wn
                    v1[p] = vn
                    w1[p] = wn
                    v2[p] = 0.0
                    w2[p] = 0.0
                    ax[p] += cx * vn + sx * wn
                    ay[p] += cy * vn + sy * wn
                    az[p] += cz * vn + sz * wn
            else:
                for p in range(npts):
                    vn = an * zr[p] * v1[p] - bn * q2[p] * v2[p]
                    wn = an * zr[p] * w1[p] - bn * q2[p] * w2[p]
                    v2[p] = v1[p]
                    v1[p] = vn
                    w2[p] = w1[p]
                    w1[p] = wn
                    ax[p] += cx * vn + sx * wn
                    ay[p] += cy * vn + sy * wn
                    az[p] += cz * vn + sz * wn


def _work_rows():
    return (np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK),
            np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK), np.empty(BLOCK))


def _field_sums_points(r, radius, T, f, a, b):
    """:func:`_block_sums` over r (3, P) km, component-major; returns (K, P)."""
    P = r.shape[1]
    K = T.shape[0] // 2
    res = np.empty((K, P))
    out = np.empty((K, BLOCK))
    x = np.empty(BLOCK)
    y = np.empty(BLOCK)
    z = np.empty(BLOCK)
    xr, yr, zr, q2, vmm, wmm, v1, w1, v2, w2 = _work_rows()
    for start in range(0, P, BLOCK):
        npts = min(BLOCK, P - start)
        for p in range(npts):
            x[p] = r[0, start + p]
            y[p] = r[1, start + p]
            z[p] = r[2, start + p]
        _block_sums(x, y, z, npts, radius, T, f, a, b, out, xr, yr, zr, q2, vmm, wmm, v1, w1, v2, w2)
        for k in range(K):
            for p in range(npts):
                res[k, start + p] = out[k, p]
    return res


def _rkn8_sh(r, v, t0, dt, mu, radius, T, f, a, b, omega, W0, substeps, A2, C, B, BBAR):
    """RKN8 over dt of n points in a field of any degree turning about +z.

    r, v : (3, n) inertial km, km/s at the absolute time t0 (s);  T : the acceleration
    tables (:func:`_tables`, kind "acceleration");  omega rad/s, W0 rad: the body frame is
    at theta = W0 + omega t. Each stage rotates its positions into the body frame at the
    stage's time, sums the field there and rotates the acceleration back: the blocking and
    arithmetic of :func:`liaison._kernels._rkn8_rotating`, with the field sum for its
    closed form.
    """
    n_stages = C.shape[0]
    n = r.shape[1]
    h = dt / substeps
    k = mu / (radius * radius)
    ro = r.copy()
    vo = v.copy()
    acc = np.empty((n_stages, 3, BLOCK))
    ax = np.empty(BLOCK)
    ay = np.empty(BLOCK)
    az = np.empty(BLOCK)
    x = np.empty(BLOCK)
    y = np.empty(BLOCK)
    z = np.empty(BLOCK)
    xb = np.empty(BLOCK)
    yb = np.empty(BLOCK)
    xr, yr, zr, q2, vmm, wmm, v1, w1, v2, w2 = _work_rows()
    for start in range(0, n, BLOCK):
        m = min(BLOCK, n - start)
        for i in range(substeps):
            for s in range(n_stages):
                cs = h * C[s]
                th = W0 + omega * (t0 + (i + C[s]) * h)
                ct = np.cos(th)
                st = np.sin(th)
                for q in range(m):
                    p = start + q
                    x[q] = ro[0, p] + cs * vo[0, p]
                    y[q] = ro[1, p] + cs * vo[1, p]
                    z[q] = ro[2, p] + cs * vo[2, p]
                for j in range(s):
                    w = h * h * A2[s, j]
                    for q in range(m):
                        x[q] += w * acc[j, 0, q]
                        y[q] += w * acc[j, 1, q]
                        z[q] += w * acc[j, 2, q]
                for q in range(m):
                    xb[q] = ct * x[q] + st * y[q]  # body-fixed
                    yb[q] = ct * y[q] - st * x[q]
                _block_acceleration(xb, yb, z, m, radius, T, f, a, b, ax, ay, az, xr, yr, zr, q2, vmm, wmm, v1, w1,
                                    v2, w2)
                for q in range(m):
                    acc[s, 0, q] = k * (ct * ax[q] - st * ay[q])  # back to inertial
                    acc[s, 1, q] = k * (st * ax[q] + ct * ay[q])
                    acc[s, 2, q] = k * az[q]
            for c in range(3):
                for q in range(m):
                    ro[c, start + q] += h * vo[c, start + q]
            for j in range(n_stages):
                bb = h * h * BBAR[j]
                w = h * B[j]
                for c in range(3):
                    for q in range(m):
                        ro[c, start + q] += bb * acc[j, c, q]
                        vo[c, start + q] += w * acc[j, c, q]
    return ro, vo


if AVAILABLE:
    _block_start = numba.njit(cache=True, error_model="numpy", inline="always")(_block_start)
    _block_sums = numba.njit(cache=True, error_model="numpy", inline="always")(_block_sums)
    _block_acceleration = numba.njit(cache=True, error_model="numpy", inline="always")(_block_acceleration)
    _work_rows = numba.njit(cache=True, inline="always")(_work_rows)
    _field_sums_points = numba.njit(cache=True, error_model="numpy")(_field_sums_points)
    rkn8_sh = numba.njit(cache=True, error_model="numpy")(_rkn8_sh)
else:  # pragma: no cover
    rkn8_sh = None


# --- the public functions -------------------------------------------------------------------

def _evaluate(kind, r, mu, radius, C, S, inside, compiled):
    mu, radius = _constant("mu", mu), _constant("radius", radius)
    C, S = _field_arrays(C, S)
    r = _as_float("r", r)
    flat = _positions(r, radius, inside)
    T = _tables(C, S, kind)
    if compiled and AVAILABLE:
        f, a, b = _column_factors(T.shape[1])
        sums = _field_sums_points(np.ascontiguousarray(flat.T), radius, T, f, a, b).T
    else:
        sums = _field_sums_numpy(flat, radius, T)
    sign, power = _SCALE[kind]
    sums *= sign * mu / radius**power
    lead = r.shape[:-1]
    if kind == "potential":
        return sums[:, 0].reshape(lead)
    if kind == "acceleration":
        return sums.reshape(lead + (3,))
    G = np.empty((flat.shape[0], 3, 3))
    for k, (i, j) in enumerate(GRADIENT_PAIRS):
        G[:, i, j] = G[:, j, i] = sums[:, k]
    return G.reshape(lead + (3, 3))


_PARAMS = """
    Parameters
    ----------
    r : (..., 3) km, body-fixed positions
    mu : km^3/s^2;  radius : km, the reference radius of the coefficients
    C, S : (N+1, N+1), the 4-pi normalised Cbar[n, m], Sbar[n, m] (m <= n; the central
        term is C[0, 0], taken from the array: 1 for the whole field); N <= MAX_DEGREE
    inside : "refuse" (default): a position inside the reference radius is a
        GravityInputError naming ``r``; "allow": the series is summed there anyway
    """


def potential_sh(r, mu, radius, C, S, *, inside="refuse"):
    return _evaluate("potential", r, mu, radius, C, S, inside, True)


def acceleration_sh(r, mu, radius, C, S, *, inside="refuse"):
    return _evaluate("acceleration", r, mu, radius, C, S, inside, True)


def gravity_gradient_sh(r, mu, radius, C, S, *, inside="refuse"):
    return _evaluate("gradient", r, mu, radius, C, S, inside, True)


def potential_sh_numpy(r, mu, radius, C, S, *, inside="refuse"):
    return _evaluate("potential", r, mu, radius, C, S, inside, False)


def acceleration_sh_numpy(r, mu, radius, C, S, *, inside="refuse"):
    return _evaluate("acceleration", r, mu, radius, C, S, inside, False)


def gravity_gradient_sh_numpy(r, mu, radius, C, S, *, inside="refuse"):
    return _evaluate("gradient", r, mu, radius, C, S, inside, False)


potential_sh.__doc__ = ("Phi (...) km^2/s^2, with a = -grad Phi: -mu/R sum(Cbar Vbar + Sbar Wbar), the sign of "
                        "liaison.dynamics.potential.\n" + _PARAMS + "\n    Compiled when Numba imports; "
                        ":func:`potential_sh_numpy` is the NumPy reference.\n")
acceleration_sh.__doc__ = ("The acceleration grad U (..., 3) km/s^2, body-fixed, central term included (C[0, 0]).\n"
                           + _PARAMS + "\n    Compiled when Numba imports; :func:`acceleration_sh_numpy` is the "
                           "NumPy reference.\n")
gravity_gradient_sh.__doc__ = ("The gravity-gradient tensor d(a_i)/d(r_j) (..., 3, 3) km/s^2/km, symmetric, "
                               "body-fixed: the\n    matrix of the variational equations.\n" + _PARAMS +
                               "\n    Compiled when Numba imports; :func:`gravity_gradient_sh_numpy` is the NumPy "
                               "reference.\n")
for _fn, _ref in ((potential_sh_numpy, potential_sh), (acceleration_sh_numpy, acceleration_sh),
                  (gravity_gradient_sh_numpy, gravity_gradient_sh)):
    _fn.__doc__ = f"The NumPy reference of :func:`{_ref.__name__}` (same arguments and result)."


# --- propagation ------------------------------------------------------------------------------

def _propagation_inputs(r, v, mu, radius, C, S):
    mu, radius = _constant("mu", mu), _constant("radius", radius)
    C, S = _field_arrays(C, S)
    r, v = _as_float("r", r), _as_float("v", v)
    if r.ndim != 2 or r.shape[0] != 3 or v.shape != r.shape:
        raise GravityInputError("r", f"r {r.shape} and v {v.shape} must both be (3, n)")
    _positions(r.T, radius, "refuse")
    return mu, radius, C, S, np.ascontiguousarray(r), np.ascontiguousarray(v)


def propagate_sh(r, v, dt, mu, radius, C, S, substeps=1, *, t=0.0, omega=0.0, W0=0.0):
    """RKN8 (the tableau of :mod:`liaison.dynamics`) over dt in a turning field of any degree.

    r, v : (3, n) inertial km, km/s at the absolute time t (s);  C, S : normalised tables as
    :func:`acceleration_sh`;  omega : rad/s, W0 : rad (theta = W0 + omega t). The start
    positions must lie outside the reference radius; the stages are not checked (a point
    that dives inside gets the series summed there). Compiled (:func:`rkn8_sh`) when Numba
    imports, else :func:`propagate_sh_numpy`. Returns (r, v) after dt.
    """
    mu, radius, C, S, r, v = _propagation_inputs(r, v, mu, radius, C, S)
    if not AVAILABLE:  # pragma: no cover
        return propagate_sh_numpy(r, v, dt, mu, radius, C, S, substeps, t=t, omega=omega, W0=W0)
    T = _tables(C, S, "acceleration")
    f, a, b = _column_factors(T.shape[1])
    return rkn8_sh(r, v, float(t), float(dt), mu, radius, T, f, a, b, float(omega), float(W0), int(substeps),
                   RKN_A, RKN_C, RKN_B, RKN_BBAR)


def propagate_sh_numpy(r, v, dt, mu, radius, C, S, substeps=1, *, t=0.0, omega=0.0, W0=0.0):
    """The NumPy reference of :func:`propagate_sh`: the RKN8 stages of
    :func:`liaison.dynamics.propagate_components_numpy`, each acceleration by
    :func:`acceleration_sh_numpy` in the body frame at the stage's time."""
    mu, radius, C, S, r, v = _propagation_inputs(r, v, mu, radius, C, S)
    h = dt / substeps
    n = r.shape[1]
    acc = np.empty((N_STAGES, 3, n))
    flat = acc.reshape(N_STAGES, 3 * n)
    T = _tables(C, S, "acceleration")
    for i in range(substeps):
        for s in range(N_STAGES):
            rs = r if s == 0 else r + (h * RKN_C[s]) * v + ((h * h) * RKN_A[s, :s] @ flat[:s]).reshape(3, n)
            th = W0 + omega * (t + (i + RKN_C[s]) * h)
            c, sn = np.cos(th), np.sin(th)
            body = np.stack([c * rs[0] + sn * rs[1], c * rs[1] - sn * rs[0], rs[2]], axis=-1)
            ab = _field_sums_numpy(body, radius, T) * (mu / radius**2)
            acc[s] = np.stack([c * ab[:, 0] - sn * ab[:, 1], sn * ab[:, 0] + c * ab[:, 1], ab[:, 2]])
        r = r + h * v + ((h * h) * RKN_BBAR @ flat).reshape(3, n)
        v = v + (h * RKN_B @ flat).reshape(3, n)
    return r, v


@dataclass(frozen=True)
class PreparedField:
    """A checked field with its acceleration tables formed once, for many propagation calls
    (the truth simulation's steps, :mod:`liaison.simulate`; the bound's, :mod:`liaison.crlb`).

    C, S : (N+1, N+1) the normalised tables;  T : :func:`_tables` "acceleration";  f, a, b :
    the recursion's factors (:func:`_column_factors`).
    """

    C: np.ndarray
    S: np.ndarray
    T: np.ndarray
    f: np.ndarray
    a: np.ndarray
    b: np.ndarray


def prepare_field(C, S) -> PreparedField:
    """:class:`PreparedField` of (C, S) after the checks of :func:`acceleration_sh`."""
    C, S = _field_arrays(C, S)
    T = _tables(C, S, "acceleration")
    return PreparedField(C, S, T, *_column_factors(T.shape[1]))


def propagate_prepared(r, v, dt, mu, radius, field: PreparedField, substeps=1, *, t=0.0, omega=0.0, W0=0.0):
    """:func:`propagate_sh` with the field prepared once and no checks of r and v (the caller's:
    r, v (3, n) contiguous float km, km/s; mu, radius > 0). The same arithmetic, bit for bit."""
    if not AVAILABLE:  # pragma: no cover
        return propagate_sh_numpy(r, v, dt, mu, radius, field.C, field.S, substeps, t=t, omega=omega, W0=W0)
    return rkn8_sh(r, v, float(t), float(dt), float(mu), float(radius), field.T, field.f, field.a, field.b,
                   float(omega), float(W0), int(substeps), RKN_A, RKN_C, RKN_B, RKN_BBAR)
