"""A degree-N estimated set: the filters' model with every Cbar_nm, Sbar_nm of 2 <= n <= N (issue 29).

``estimator.estimate_degree: N`` makes the hand-over state carry the whole set of degrees
2..N, fully normalised (:mod:`liaison.gravity`'s convention, at ``body.radius``), named in
one canonical order (:func:`degree_names`): degree by degree, in each degree m = 0..n, the
cosine before the sine (no S_n0):

    N = 4:  C20 C21 S21 C22 S22 | C30 C31 S31 C32 S32 C33 S33 | C40 ... S44   (21 names)

In such a set "C22" is the normalised Cbar22, not the unnormalised C22 of
``estimator.estimate``; the two kinds are never mixed (:class:`liaison.scenario.Scenario`
refuses it), and a list of names is a degree-N set only when it is exactly
:func:`degree_names` of some N (:func:`is_degree_set`).

The bank still runs its (J2, J3) grid with the zonal model (every other coefficient at its
prior mean, 0); at the hand-over the grid's J_n becomes Cbar_n0 = -J_n / N_n0
(:func:`grid_factors`) and the others join with the power-law prior sigma_n = K / n^2
(:func:`kaula_sigma`).

The model: the acceleration is linear in the coefficients, so at a body-fixed point

    a(r; c) = a_base(r) + sum_j c_j a_j(r),

a_j the acceleration of the unit field c_j = 1 (the base field is the central term, plus any
fixed terms). One recursion per point gives every a_j (:func:`basis_tables`: the tables of
all of them stacked), each sigma point combines them with its own coefficients
(:func:`propagate_points`). The variational equations (:func:`trajectory_sensitivities`)
add the gravity-gradient tensor of the point's field and the partials da/dc_j = a_j, with
the RKN8 stages of :mod:`liaison.variational` (internal differentiation). The field turns
with the body (theta = W0 + omega t): positions go to the body frame at each stage's time,
accelerations, partials and gradients come back.

Units: km, s, km/s, km/s^2; coefficients dimensionless. This module is NumPy with the
compiled field sums of :mod:`liaison.gravity` (its NumPy reference without Numba); it leaves
the default pipeline's compiled kernels alone.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from liaison import gravity
from liaison.dynamics import N_STAGES, RKN_A, RKN_B, RKN_BBAR, RKN_C

DEGREE_LIMIT = 8  # the highest estimated degree (77 coefficients; VESTA20H's table is degree 8)
_NAME = re.compile(r"^([CS])(\d)(\d)$")
GRID_ENTRIES = {"J2": "C20", "J3": "C30"}  # a bank grid coefficient -> its entry in the set


def degree_names(N: int) -> tuple[str, ...]:
    """The canonical names of the set of degrees 2..N: (N + 1)^2 - 4 of them."""
    if int(N) != N or not 2 <= N <= DEGREE_LIMIT:
        raise ValueError(f"degree {N!r}: need a whole number in 2..{DEGREE_LIMIT}")
    out = []
    for n in range(2, int(N) + 1):
        for m in range(n + 1):
            out.append(f"C{n}{m}")
            if m:
                out.append(f"S{n}{m}")
    return tuple(out)


def parse(name: str) -> tuple[int, int, int]:
    """("C" -> 0 / "S" -> 1, n, m) of a set name, e.g. "S31" -> (1, 3, 1); ValueError otherwise."""
    match = _NAME.match(name)
    if not match:
        raise ValueError(f"{name!r} is not a coefficient name like C20, C21, S21")
    which, n, m = 0 if match.group(1) == "C" else 1, int(match.group(2)), int(match.group(3))
    if m > n or n < 2 or (which == 1 and m == 0):
        raise ValueError(f"{name!r}: need 2 <= n, m <= n, and m >= 1 for a sine term")
    return which, n, m


def is_degree_set(names) -> bool:
    """Whether ``names`` is exactly :func:`degree_names` of some N (the filters' degree-N model)."""
    names = tuple(names)
    if not names or names[0] != "C20":
        return False
    N = parse(names[-1])[1] if _NAME.match(names[-1]) else 0
    return 2 <= N <= DEGREE_LIMIT and names == degree_names(N)


def degree_of(names) -> int:
    """The degree N of a set (its last name's n)."""
    return parse(tuple(names)[-1])[1]


def kaula_sigma(names, K: float) -> np.ndarray:
    """(nJ,) the power law's sigma_n = K / n^2 of each name's degree."""
    return np.array([K / parse(c)[1] ** 2 for c in names], float)


def kaula_K_of_table(C, S, table_radius: float, radius: float, degrees=(3, 8)) -> float:
    """K of sigma_n = K / n^2 fitted to a normalised table: sqrt(mean over ``degrees`` of
    (n^2 rms_n)^2), rms_n the RMS of that degree's 2n + 1 coefficients, each rescaled from
    ``table_radius`` to ``radius`` km (Cbar_nm (R_t / R)^n)."""
    C, S = np.asarray(C, float), np.asarray(S, float)
    values = []
    for n in range(degrees[0], degrees[1] + 1):
        c = np.concatenate([C[n, :n + 1], S[n, 1:n + 1]]) * (table_radius / radius) ** n
        values.append((n * n * math.sqrt(float(np.mean(c ** 2)))) ** 2)
    return math.sqrt(float(np.mean(values)))


def grid_factors(grid_names) -> dict[str, tuple[str, float]]:
    """{grid name: (set name, factor)} with the set's value = factor * the grid's value:
    Cbar_n0 = -J_n / N_n0 (J_n = -C_n0, C_n0 = N_n0 Cbar_n0), at the same radius."""
    out = {}
    for g in grid_names:
        target = GRID_ENTRIES[g]
        n = parse(target)[1]
        out[g] = (target, -1.0 / gravity.normalise(n, 0))
    return out


@dataclass(frozen=True)
class SHModel:
    """The filters' degree-N model. names : the set in canonical order;  radius : km, the
    coefficients' reference radius (``body.radius``);  grid : the bank's grid names;
    K : the power law's constant of the prior;  K_source : where it came from."""

    names: tuple[str, ...]
    radius: float
    grid: tuple[str, ...]
    K: float
    K_source: str = ""

    @property
    def degree(self) -> int:
        return degree_of(self.names)

    @property
    def off_grid(self) -> tuple[str, ...]:
        """The set's names the grid does not carry, canonical order (each with its power-law prior)."""
        on = {GRID_ENTRIES[g] for g in self.grid}
        return tuple(c for c in self.names if c not in on)

    @property
    def prior_sigma(self) -> np.ndarray:
        """(n_off,) the power-law sigmas of :attr:`off_grid`."""
        return kaula_sigma(self.off_grid, self.K)

    def source_map(self) -> tuple[np.ndarray, np.ndarray]:
        """The hand-over's change of coordinates from the bank's order [grid (J2, J3), off-grid] to the
        set's: state_J[i] = factor[i] * source_J[index[i]]; index, factor (nJ,) each."""
        factors = grid_factors(self.grid)
        source = [g for g in self.grid] + list(self.off_grid)
        by_target = {factors[g][0]: (k, factors[g][1]) for k, g in enumerate(self.grid)}
        index, factor = [], []
        for c in self.names:
            if c in by_target:
                k, f = by_target[c]
            else:
                k, f = source.index(c), 1.0
            index.append(k)
            factor.append(f)
        return np.array(index, np.int64), np.array(factor, float)

    def to_state(self, a, P):
        """The augmented Gaussian a (12 + nJ,), P in the bank's order -> the set's order (linear map)."""
        index, factor = self.source_map()
        n = a.size
        T = np.zeros((n, n))
        T[:12, :12] = np.eye(12)
        T[12 + np.arange(index.size), 12 + index] = factor
        out = T @ P @ T.T
        return T @ a, 0.5 * (out + out.T)

    def state_vector(self, J_grid, sigma_grid):
        """The bank's fused (nG,) J and sigma_J as the set's (nJ,) values and sigmas: the grid's
        mapped (:func:`grid_factors`), the others at their prior (0, K / n^2)."""
        index, factor = self.source_map()
        src_J = np.concatenate([np.asarray(J_grid, float), np.zeros(len(self.off_grid))])
        src_s = np.concatenate([np.asarray(sigma_grid, float), self.prior_sigma])
        return factor * src_J[index], np.abs(factor) * src_s[index]


def unnormalised_values(names, values: dict, body_radius: float, radius: float) -> dict[str, float]:
    """The set's values of the truth's named terms: J2, J3, C22, S22 (unnormalised at
    ``body_radius``) -> Cbar20, Cbar30, Cbar22, Sbar22 at ``radius``; {} for a name not in the set."""
    named = {"J2": ("C20", -1.0), "J3": ("C30", -1.0), "C22": ("C22", 1.0), "S22": ("S22", 1.0)}
    out = {}
    for key, value in values.items():
        target, sign = named[key]
        if target in names:
            _, n, m = parse(target)
            out[target] = sign * value * (body_radius / radius) ** n / gravity.normalise(n, m)
    return out


def values_from_tables(names, C, S, table_radius: float, radius: float) -> np.ndarray:
    """(nJ,) the set's values in a normalised table (C, S) at ``table_radius``, rescaled to
    ``radius`` km (Cbar_nm (R_t / R)^n); 0 beyond the table's degree."""
    out = []
    for c in names:
        which, n, m = parse(c)
        T = C if which == 0 else S
        out.append(0.0 if n >= T.shape[0] else float(T[n, m]) * (table_radius / radius) ** n)
    return np.array(out)


def rescaled_tables(C, S, table_radius: float, radius: float):
    """A normalised table at ``table_radius`` as the same field at ``radius``: Cbar_nm (R_t / R)^n."""
    C, S = np.array(C, float), np.array(S, float)
    scale = (table_radius / radius) ** np.arange(C.shape[0])[:, None]
    return C * scale, S * scale


def base_without(names, C, S):
    """(C, S) with the set's entries zeroed (the base field of :func:`basis_tables`)."""
    C, S = np.array(C, float), np.array(S, float)
    for c in names:
        which, n, m = parse(c)
        if n < C.shape[0]:
            (C if which == 0 else S)[n, m] = 0.0
    return C, S


def central_field() -> tuple[np.ndarray, np.ndarray]:
    """The base field of the filters' model: the central term alone (Cbar00 = 1)."""
    C, S = np.zeros((1, 1)), np.zeros((1, 1))
    C[0, 0] = 1.0
    return C, S


# --- the field sums ---------------------------------------------------------------------------

def _unit_field(name: str, N: int):
    which, n, m = parse(name)
    C, S = np.zeros((N + 1, N + 1)), np.zeros((N + 1, N + 1))
    (C if which == 0 else S)[n, m] = 1.0
    return C, S


def _pad(C, S, N: int):
    out = [np.zeros((N + 1, N + 1)) for _ in range(2)]
    d = C.shape[0]
    out[0][:d, :d], out[1][:d, :d] = C, S
    return out


@dataclass(frozen=True)
class Tables:
    """Stacked field-sum tables for :func:`field_sums`: T (2K, M, M) and the recursion's f, a, b."""

    T: np.ndarray
    f: np.ndarray
    a: np.ndarray
    b: np.ndarray

    @classmethod
    def of(cls, blocks) -> "Tables":
        M = max(t.shape[1] for t in blocks)
        padded = []
        for t in blocks:
            p = np.zeros((t.shape[0], M, M))
            p[:, :t.shape[1], :t.shape[2]] = t
            padded.append(p)
        T = np.ascontiguousarray(np.concatenate(padded))
        return cls(T, *gravity._column_factors(M))


def basis_tables(names, base=None) -> Tables:
    """The acceleration tables of the base field, then of each unit field of ``names``:
    K = 3 (1 + nJ) outputs. base : (C, S) normalised, the fixed part (default: the central term)."""
    C0, S0 = central_field() if base is None else base
    N = max(degree_of(names), C0.shape[0] - 1)
    blocks = [gravity._tables(*_pad(C0, S0, N), "acceleration")]
    blocks += [gravity._tables(*_unit_field(c, N), "acceleration") for c in names]
    return Tables.of(blocks)


def field_sums(rb: np.ndarray, radius: float, tables: Tables) -> np.ndarray:
    """The stacked field sums at body-fixed points rb (3, P) km -> (K, P) (unscaled: times mu/R^p)."""
    rb = np.ascontiguousarray(rb, dtype=float)
    if gravity.AVAILABLE:
        return gravity._field_sums_points(rb, float(radius), tables.T, tables.f, tables.a, tables.b)
    return gravity._field_sums_numpy(rb.T, float(radius), tables.T).T


def _to_body(r, th):
    """Inertial (3, P) -> body-fixed at angle th (scalar rad)."""
    c, s = math.cos(th), math.sin(th)
    return np.stack([c * r[0] + s * r[1], c * r[1] - s * r[0], r[2]])


def _to_inertial(a, th):
    """Body-fixed vectors (3, ...) -> inertial."""
    c, s = math.cos(th), math.sin(th)
    return np.stack([c * a[0] - s * a[1], s * a[0] + c * a[1], a[2]])


def accelerations(r, coeffs, mu, radius, tables: Tables, th: float = 0.0) -> np.ndarray:
    """Inertial accelerations (3, P) km/s^2 at inertial r (3, P) km, each point with its own
    coefficients coeffs (P, nJ), in the field turned by th rad."""
    sums = field_sums(_to_body(r, th), radius, tables) * (mu / radius ** 2)  # (3 (1 + nJ), P)
    P = r.shape[1]
    per = sums.reshape(-1, 3, P)  # [0] the base, [1 + j] unit field j
    ab = per[0] + np.einsum("jcp,pj->cp", per[1:], coeffs)
    return _to_inertial(ab, th)


def propagate(r, v, coeffs, dt, mu, radius, tables: Tables, substeps: int, t: float = 0.0, omega: float = 0.0,
              W0: float = 0.0):
    """RKN8 (the tableau of :mod:`liaison.dynamics`) over dt of points r, v (3, P) inertial km,
    km/s at absolute time t s, each with its coefficients coeffs (P, nJ) (constant) -> (r, v)."""
    h = dt / substeps
    n = r.shape[1]
    acc = np.empty((N_STAGES, 3, n))
    flat = acc.reshape(N_STAGES, 3 * n)
    for i in range(substeps):
        for s in range(N_STAGES):
            rs = r if s == 0 else r + (h * RKN_C[s]) * v + ((h * h) * RKN_A[s, :s] @ flat[:s]).reshape(3, n)
            acc[s] = accelerations(rs, coeffs, mu, radius, tables, W0 + omega * (t + (i + RKN_C[s]) * h))
        r = r + h * v + ((h * h) * RKN_BBAR @ flat).reshape(3, n)
        v = v + (h * RKN_B @ flat).reshape(3, n)
    return r, v


def propagate_points(chi, dt, mu, radius, names, columns, fixed_values, tables: Tables, substeps: int,
                     t: float = 0.0, omega: float = 0.0, W0: float = 0.0) -> np.ndarray:
    """Augmented points chi (M, S, 12 + nS) after dt, each spacecraft in the field of its point's
    coefficients: the set's value c_j is chi[..., columns[j]] (columns[j] >= 0) or fixed_values[j]."""
    M, S, _ = chi.shape
    cols = np.stack([chi[..., c] if c >= 0 else np.full((M, S), fixed_values[j]) for j, c in enumerate(columns)],
                    axis=-1)  # (M, S, nJ)
    coeffs = np.concatenate([cols, cols], axis=1).reshape(-1, len(names))
    sc = np.concatenate([chi[..., 0:6], chi[..., 6:12]], axis=1).reshape(-1, 6)
    r, v = propagate(np.ascontiguousarray(sc[:, :3].T), np.ascontiguousarray(sc[:, 3:].T), coeffs, dt, mu, radius,
                     tables, substeps, t, omega, W0)
    moved = np.concatenate([r, v]).T.reshape(M, 2 * S, 6)
    out = chi.copy()
    out[..., 0:6], out[..., 6:12] = moved[:, :S], moved[:, S:]
    return out


# --- variational equations --------------------------------------------------------------------

def _variational_tables(names, J, base) -> Tables:
    """Acceleration (3) and gradient (6) tables of the field base + sum J_j unit_j, then the
    acceleration tables of each unit field (3 nJ)."""
    C0, S0 = central_field() if base is None else base
    N = max(degree_of(names), C0.shape[0] - 1)
    C, S = _pad(C0, S0, N)
    for c, value in zip(names, J):
        which, n, m = parse(c)
        (C if which == 0 else S)[n, m] += float(value)
    blocks = [gravity._tables(C, S, "acceleration"), gravity._tables(C, S, "gradient")]
    blocks += [gravity._tables(*_unit_field(c, N), "acceleration") for c in names]
    return Tables.of(blocks)


def _gravity_with_partials(r, mu, radius, tables: Tables, th: float):
    """At inertial r (3, n): a (3, n), G (n, 3, 3) = da/dr, dA (n, 3, nJ) = da/dc, inertial."""
    rb = _to_body(r, th)
    sums = field_sums(rb, radius, tables)
    n = r.shape[1]
    a_b = sums[0:3] * (mu / radius ** 2)
    Gb = np.empty((n, 3, 3))
    for k, (i, j) in enumerate(gravity.GRADIENT_PAIRS):
        Gb[:, i, j] = Gb[:, j, i] = sums[3 + k] * (mu / radius ** 3)
    dAb = sums[9:].reshape(-1, 3, n) * (mu / radius ** 2)  # (nJ, 3, n)
    c, s = math.cos(th), math.sin(th)
    Rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    G = Rot @ Gb @ Rot.T
    dA = np.einsum("ik,jkn->nij", Rot, dAb)
    return Rot @ a_b, G, dA


def trajectory_sensitivities(x0, J, names, dts, mu, radius, substeps, *, t0=0.0, omega=0.0, W0=0.0, base=None):
    """States and sensitivities of both spacecraft at steps 1..K in the degree-N model
    (the layout of :func:`liaison.variational.trajectory_sensitivities`).

    x0 : (12,) km, km/s at t0;  J : (nJ,) the set's values ``names``;  dts : (K,) s;
    base : (C, S) normalised fixed part (default: the central term), at ``radius`` km.

    Returns X : (K, 12), D : (K, 12, 12 + nJ) = dX_k / d[x0, J] (exact for the discrete RKN8)."""
    J = np.asarray(J, float)
    nJ = len(names)
    tables = _variational_tables(names, J, base)
    p = 6 + nJ
    r = np.array([x0[0:3], x0[6:9]], float).T  # (3, 2)
    v = np.array([x0[3:6], x0[9:12]], float).T
    Sr = np.zeros((2, 3, p))
    Sv = np.zeros((2, 3, p))
    Sr[:, :, 0:3] = np.eye(3)
    Sv[:, :, 3:6] = np.eye(3)
    dts = np.asarray(dts, float)
    X = np.empty((dts.size, 12))
    D = np.zeros((dts.size, 12, 12 + nJ))
    acc = np.empty((N_STAGES, 3, 2))
    Ks = np.empty((N_STAGES, 2, 3, p))
    t = float(t0)
    for k, dt in enumerate(dts):
        h = dt / substeps
        for i in range(substeps):
            for s in range(N_STAGES):
                rs = r + (h * RKN_C[s]) * v
                Ss = Sr + (h * RKN_C[s]) * Sv
                if s:
                    w = (h * h) * RKN_A[s, :s]
                    rs = rs + np.tensordot(w, acc[:s], axes=1)
                    Ss = Ss + np.tensordot(w, Ks[:s], axes=1)
                a, G, dA = _gravity_with_partials(rs, mu, radius, tables, W0 + omega * (t + (i + RKN_C[s]) * h))
                acc[s] = a
                Ks[s] = G @ Ss
                Ks[s, :, :, 6:] += dA
            r = r + h * v + np.tensordot((h * h) * RKN_BBAR, acc, axes=1)
            v = v + np.tensordot(h * RKN_B, acc, axes=1)
            Sr = Sr + h * Sv + np.tensordot((h * h) * RKN_BBAR, Ks, axes=1)
            Sv = Sv + np.tensordot(h * RKN_B, Ks, axes=1)
        t += dt
        for sc in range(2):
            X[k, 6 * sc:6 * sc + 3], X[k, 6 * sc + 3:6 * sc + 6] = r[:, sc], v[:, sc]
            D[k, 6 * sc:6 * sc + 3, 6 * sc:6 * sc + 6] = Sr[sc, :, :6]
            D[k, 6 * sc + 3:6 * sc + 6, 6 * sc:6 * sc + 6] = Sv[sc, :, :6]
            D[k, 6 * sc:6 * sc + 3, 12:] = Sr[sc, :, 6:]
            D[k, 6 * sc + 3:6 * sc + 6, 12:] = Sv[sc, :, 6:]
    return X, D


# --- the compiled variational equations ---------------------------------------------------------
# The NumPy loop above costs about 0.3 ms a stage in Python overhead (2 points, 12 stages, 2
# substeps a step), which the batch fits' Levenberg-Marquardt iterations pay hundreds of times
# a trial; this kernel is the same arithmetic in loops (tests/test_degree_n.py holds the two to
# each other), compiled when Numba imports, with the compiled field sums of liaison.gravity.

_field_sums_compiled = gravity._field_sums_points


def _trajectory_kernel(r, v, Sr, Sv, dts, t0, mu, radius, T, f, a, b, omega, W0, substeps, nJ, A2, C, B, BBAR, X, D):
    """The step loop of :func:`trajectory_sensitivities`: r, v (3, n) inertial; Sr, Sv (n, 3, p);
    T the stacked tables of :func:`_variational_tables`; fills X (K, 12), D (K, 12, 12 + nJ)."""
    n_stages = C.shape[0]
    n = r.shape[1]
    p = Sr.shape[2]
    acc = np.empty((n_stages, 3, n))
    K = np.empty((n_stages, n, 3, p))
    rs = np.empty((3, n))
    rb = np.empty((3, n))
    Ss = np.empty((n, 3, p))
    Gb = np.empty((3, 3))
    G = np.empty((3, 3))
    Rot = np.zeros((3, 3))
    Rot[2, 2] = 1.0
    mu2 = mu / (radius * radius)
    mu3 = mu2 / radius
    t = t0
    for k in range(dts.size):
        h = dts[k] / substeps
        for i in range(substeps):
            for s in range(n_stages):
                th = W0 + omega * (t + (i + C[s]) * h)
                ct, st = np.cos(th), np.sin(th)
                Rot[0, 0], Rot[0, 1], Rot[1, 0], Rot[1, 1] = ct, -st, st, ct
                for m in range(n):
                    for c in range(3):
                        rs[c, m] = r[c, m] + h * C[s] * v[c, m]
                        for j in range(p):
                            Ss[m, c, j] = Sr[m, c, j] + h * C[s] * Sv[m, c, j]
                    for q in range(s):
                        w = h * h * A2[s, q]
                        for c in range(3):
                            rs[c, m] += w * acc[q, c, m]
                            for j in range(p):
                                Ss[m, c, j] += w * K[q, m, c, j]
                    rb[0, m] = ct * rs[0, m] + st * rs[1, m]
                    rb[1, m] = ct * rs[1, m] - st * rs[0, m]
                    rb[2, m] = rs[2, m]
                sums = _field_sums_compiled(rb, radius, T, f, a, b)
                for m in range(n):
                    a0, a1, a2 = sums[0, m] * mu2, sums[1, m] * mu2, sums[2, m] * mu2
                    acc[s, 0, m] = ct * a0 - st * a1
                    acc[s, 1, m] = st * a0 + ct * a1
                    acc[s, 2, m] = a2
                    Gb[0, 0], Gb[0, 1], Gb[0, 2] = sums[3, m] * mu3, sums[4, m] * mu3, sums[5, m] * mu3
                    Gb[1, 1], Gb[1, 2], Gb[2, 2] = sums[6, m] * mu3, sums[7, m] * mu3, sums[8, m] * mu3
                    Gb[1, 0], Gb[2, 0], Gb[2, 1] = Gb[0, 1], Gb[0, 2], Gb[1, 2]
                    for c in range(3):
                        for l in range(3):
                            g = 0.0
                            for u in range(3):
                                for w3 in range(3):
                                    g += Rot[c, u] * Gb[u, w3] * Rot[l, w3]
                            G[c, l] = g
                    for c in range(3):
                        for j in range(p):
                            K[s, m, c, j] = G[c, 0] * Ss[m, 0, j] + G[c, 1] * Ss[m, 1, j] + G[c, 2] * Ss[m, 2, j]
                    for jj in range(nJ):
                        d0, d1, d2 = sums[9 + 3 * jj, m] * mu2, sums[10 + 3 * jj, m] * mu2, sums[11 + 3 * jj, m] * mu2
                        K[s, m, 0, 6 + jj] += ct * d0 - st * d1
                        K[s, m, 1, 6 + jj] += st * d0 + ct * d1
                        K[s, m, 2, 6 + jj] += d2
            for m in range(n):
                for c in range(3):
                    r[c, m] += h * v[c, m]
                    for j in range(p):
                        Sr[m, c, j] += h * Sv[m, c, j]
                for s in range(n_stages):
                    bb = h * h * BBAR[s]
                    bv = h * B[s]
                    for c in range(3):
                        r[c, m] += bb * acc[s, c, m]
                        v[c, m] += bv * acc[s, c, m]
                        for j in range(p):
                            Sr[m, c, j] += bb * K[s, m, c, j]
                            Sv[m, c, j] += bv * K[s, m, c, j]
        t += dts[k]
        for sc in range(2):
            for c in range(3):
                X[k, 6 * sc + c] = r[c, sc]
                X[k, 6 * sc + 3 + c] = v[c, sc]
                for j in range(6):
                    D[k, 6 * sc + c, 6 * sc + j] = Sr[sc, c, j]
                    D[k, 6 * sc + 3 + c, 6 * sc + j] = Sv[sc, c, j]
                for j in range(6, p):
                    D[k, 6 * sc + c, 6 + j] = Sr[sc, c, j]
                    D[k, 6 * sc + 3 + c, 6 + j] = Sv[sc, c, j]


def _propagate_kernel(r, v, coeffs, dt, t, mu, radius, T, f, a, b, omega, W0, substeps, A2, C, B, BBAR):
    """:func:`propagate_numpy` in loops: r, v (3, P) inertial, coeffs (P, nJ), T the tables of
    :func:`basis_tables`; returns the new (r, v)."""
    n_stages = C.shape[0]
    P = r.shape[1]
    nJ = coeffs.shape[1]
    r = r.copy()
    v = v.copy()
    acc = np.empty((n_stages, 3, P))
    rb = np.empty((3, P))
    mu2 = mu / (radius * radius)
    h = dt / substeps
    for i in range(substeps):
        for s in range(n_stages):
            th = W0 + omega * (t + (i + C[s]) * h)
            ct, st = np.cos(th), np.sin(th)
            for m in range(P):
                x0 = r[0, m] + h * C[s] * v[0, m]
                x1 = r[1, m] + h * C[s] * v[1, m]
                x2 = r[2, m] + h * C[s] * v[2, m]
                for q in range(s):
                    w = h * h * A2[s, q]
                    x0 += w * acc[q, 0, m]
                    x1 += w * acc[q, 1, m]
                    x2 += w * acc[q, 2, m]
                rb[0, m] = ct * x0 + st * x1
                rb[1, m] = ct * x1 - st * x0
                rb[2, m] = x2
            sums = _field_sums_compiled(rb, radius, T, f, a, b)
            for m in range(P):
                a0, a1, a2 = sums[0, m], sums[1, m], sums[2, m]
                for j in range(nJ):
                    cj = coeffs[m, j]
                    a0 += cj * sums[3 + 3 * j, m]
                    a1 += cj * sums[4 + 3 * j, m]
                    a2 += cj * sums[5 + 3 * j, m]
                acc[s, 0, m] = (ct * a0 - st * a1) * mu2
                acc[s, 1, m] = (st * a0 + ct * a1) * mu2
                acc[s, 2, m] = a2 * mu2
        for m in range(P):
            for c in range(3):
                dr = h * v[c, m]
                dv = 0.0
                for s in range(n_stages):
                    dr += h * h * BBAR[s] * acc[s, c, m]
                    dv += h * B[s] * acc[s, c, m]
                r[c, m] += dr
                v[c, m] += dv
    return r, v


COMPILED = gravity.AVAILABLE
if COMPILED:
    _trajectory_kernel = gravity.numba.njit(cache=True, error_model="numpy")(_trajectory_kernel)
    _propagate_kernel = gravity.numba.njit(cache=True, error_model="numpy")(_propagate_kernel)


def trajectory_sensitivities_compiled(x0, J, names, dts, mu, radius, substeps, *, t0=0.0, omega=0.0, W0=0.0,
                                      base=None):
    """:func:`trajectory_sensitivities_numpy` in one compiled call (same arguments and returns)."""
    J = np.asarray(J, float)
    nJ = len(names)
    tables = _variational_tables(names, J, base)
    p = 6 + nJ
    x0 = np.asarray(x0, float)
    r = np.ascontiguousarray(np.array([x0[0:3], x0[6:9]]).T)
    v = np.ascontiguousarray(np.array([x0[3:6], x0[9:12]]).T)
    Sr = np.zeros((2, 3, p))
    Sv = np.zeros((2, 3, p))
    Sr[:, :, 0:3] = np.eye(3)
    Sv[:, :, 3:6] = np.eye(3)
    dts = np.ascontiguousarray(dts, dtype=float)
    X = np.empty((dts.size, 12))
    D = np.zeros((dts.size, 12, 12 + nJ))
    _trajectory_kernel(r, v, Sr, Sv, dts, float(t0), float(mu), float(radius), tables.T, tables.f, tables.a,
                       tables.b, float(omega), float(W0), int(substeps), nJ, RKN_A, RKN_C, RKN_B, RKN_BBAR, X, D)
    return X, D


trajectory_sensitivities_numpy = trajectory_sensitivities
propagate_numpy = propagate


def propagate(r, v, coeffs, dt, mu, radius, tables: Tables, substeps: int, t: float = 0.0, omega: float = 0.0,
              W0: float = 0.0):
    """RKN8 over dt of points r, v (3, P) inertial km, km/s at absolute time t s, each with its
    coefficients coeffs (P, nJ) (constant) -> (r, v): compiled (:func:`_propagate_kernel`) when
    Numba imports, else :func:`propagate_numpy`, the NumPy reference."""
    if not COMPILED:
        return propagate_numpy(r, v, coeffs, dt, mu, radius, tables, substeps, t, omega, W0)
    return _propagate_kernel(np.ascontiguousarray(r, dtype=float), np.ascontiguousarray(v, dtype=float),
                             np.ascontiguousarray(coeffs, dtype=float), float(dt), float(t), float(mu), float(radius),
                             tables.T, tables.f, tables.a, tables.b, float(omega), float(W0), int(substeps), RKN_A,
                             RKN_C, RKN_B, RKN_BBAR)


def trajectory_sensitivities(x0, J, names, dts, mu, radius, substeps, *, t0=0.0, omega=0.0, W0=0.0, base=None):
    """States and sensitivities of both spacecraft at steps 1..K in the degree-N model: compiled
    (:func:`trajectory_sensitivities_compiled`) when Numba imports, else the NumPy reference
    :func:`trajectory_sensitivities_numpy` (its docstring has the arguments)."""
    fn = trajectory_sensitivities_compiled if COMPILED else trajectory_sensitivities_numpy
    return fn(x0, J, names, dts, mu, radius, substeps, t0=t0, omega=omega, W0=W0, base=base)


def back_propagate(x_final, J, names, dts, mu, radius, substeps, rotation=None) -> np.ndarray:
    """(12,) the two-spacecraft state at t0 from the state after the steps ``dts`` (K,) s, in
    the set's field of values J (nJ,): :func:`liaison.smoother.back_propagate` for a degree-N set
    (that one builds the J2/J3/C22/S22 field from the names, and a degree set has none of its
    J2, J3, so it would go back in a two-body field). rotation : None or (t0 s, omega, W0)."""
    t0, omega, W0 = (0.0, 0.0, 0.0) if rotation is None else rotation
    x = np.asarray(x_final, float).reshape(2, 6).T
    r, v = np.ascontiguousarray(x[:3]), np.ascontiguousarray(x[3:])
    dts = np.asarray(dts, float)
    ends = t0 + np.cumsum(dts)
    coeffs = np.tile(np.asarray(J, float), (2, 1))
    tables = basis_tables(tuple(names))
    for k in range(dts.size - 1, -1, -1):
        r, v = propagate(r, v, coeffs, -dts[k], mu, radius, tables, substeps, t=ends[k], omega=omega, W0=W0)
    return np.concatenate([r, v]).T.reshape(12)
