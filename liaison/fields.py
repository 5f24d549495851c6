"""The paper's Figures 1 and 2 as data: the gravitational field and the map of alpha.

Figure 1 ("Gravitational field from J2") is the acceleration magnitude with the
non-central terms exaggerated to make the asymmetry visible; Figure 2 ("Map of alpha")
is, without exaggeration, the relative strength (Hill 2007)

    alpha_j(x, y, z) = |a_j| / sum_i |a_i|,   i over {two-body, J2, J3, (22)},

evaluated on a square grid in one coordinate plane. The paper's field is zonal (J2, J3);
a rotating, triaxial body adds the degree-2 tesseral term "22" (C22 and S22 together,
unnormalised, docs/method.md "A rotating body"), which joins the sum only when C22 or
S22 is non-zero. All accelerations come from :func:`liaison.dynamics.acceleration`,
vectorised over the grid. Units: km, km/s^2.

Frame: the grid is fixed in the inertial frame (z along the spin axis) at the moment
the body has turned by W = ``angle_deg`` (W = W0 + omega t): a body-fixed point r_b is
drawn at Rz(W) r_b, so the maps are those of the body-fixed frame turned by W about z.
At W = 0 (the default) the two frames coincide and the maps are the body-fixed ones. A
zonal field is symmetric about z, so with C22 = S22 = 0 the angle changes nothing and
is not applied (the output is exactly the zonal one).

A degree-N field (issue 29, :func:`field_maps_sh`): the same maps for 4-pi normalised
tables (:mod:`liaison.gravity`), by :func:`liaison.gravity.acceleration_sh`, the terms of
alpha being the central one and each degree (the first few on their own, the rest
together), with the field's degree-variance spectrum (:func:`degree_spectrum`).

Grid layout: ``axis1`` and ``axis2`` are the two in-plane coordinates (``"xz"``: x and
z, ``"xy"``: x and y, ``"yz"``: y and z; the third coordinate is 0). Every map is a
list of ``n`` rows, row ``j`` at ``axis2[j]`` and column ``i`` at ``axis1[i]`` (the
``z[row][col]`` layout of a Plotly heatmap). Points inside the body (distance below
``radius``) are ``None`` (JSON null), never NaN.
"""

from __future__ import annotations

import math
from numbers import Integral, Real

import numpy as np

PLANES = {"xz": (0, 2), "xy": (0, 1), "yz": (1, 2)}  # plane -> indices of (axis1, axis2)
N_MIN, N_MAX = 11, 401


def _check_number(name: str, value, *, positive: bool = False, above: float | None = None,
                  nonnegative: bool = False) -> float:
    """A finite real ``value`` as float, or ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    value = float(value)
    if positive and not value > 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if nonnegative and not value >= 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    if above is not None and not value > above:
        raise ValueError(f"{name} must be > {above:g}, got {value!r}")
    return value


def _check_args(mu, radius, J2, J3, plane, extent_radii, n, exaggeration, C22, S22, angle_deg):
    """Validated arguments of :func:`field_maps` (ValueError naming the bad one)."""
    if plane not in PLANES:
        raise ValueError(f"plane must be one of {sorted(PLANES)}, got {plane!r}")
    if isinstance(n, bool) or not isinstance(n, Integral) or not N_MIN <= n <= N_MAX:
        raise ValueError(f"n must be an integer between {N_MIN} and {N_MAX}, got {n!r}")
    return (_check_number("mu", mu, positive=True), _check_number("radius", radius, positive=True),
            _check_number("J2", J2), _check_number("J3", J3), plane,
            _check_number("extent_radii", extent_radii, above=1.0), int(n),
            _check_number("exaggeration", exaggeration, nonnegative=True),
            _check_number("C22", C22), _check_number("S22", S22), _check_number("angle_deg", angle_deg))


def grid_points(plane: str, extent: float, n: int):
    """Square grid in a coordinate plane.

    Parameters
    ----------
    plane : "xz", "xy" or "yz";  extent : half-width, km;  n : points per axis

    Returns
    -------
    axis : (n,) km;  r : (n, n, 3) km, ``r[j, i]`` at (axis1 = axis[i], axis2 = axis[j]).
    """
    axis = np.linspace(-extent, extent, n)
    axis = 0.5 * (axis - axis[::-1])  # exactly antisymmetric, so the mask is symmetric too
    a1, a2 = np.meshgrid(axis, axis)  # (n, n): a1[j, i] = axis[i], a2[j, i] = axis[j]
    r = np.zeros((n, n, 3))
    i1, i2 = PLANES[plane]
    r[..., i1] = a1
    r[..., i2] = a2
    return axis, r


def contributions(r, mu, radius, J2, J3, C22=0.0, S22=0.0):
    """Two-body, J2, J3 and degree-2 tesseral accelerations at body-fixed ``r``.

    Parameters
    ----------
    r : (..., 3) km, body-fixed, nonzero;  mu km^3/s^2;  radius km (reference radius)
    J2, J3, C22, S22 : dimensionless, unnormalised

    Returns
    -------
    a_tb, a_j2, a_j3, a_22 : (..., 3) km/s^2, body-fixed. The zonal terms are linear in J,
    so each is J times the unit-coefficient difference acceleration(J=1) -
    acceleration(J=0); the tesseral term (C22 and S22 together) is
    acceleration(C22, S22) - acceleration(0, 0), and exactly zero when both are 0.
    """
    from liaison.dynamics import acceleration  # here: the service imports this module, and dynamics loads Numba

    a_tb = acceleration(r, mu, radius, 0.0, 0.0)
    a_j2 = J2 * (acceleration(r, mu, radius, 1.0, 0.0) - a_tb)
    a_j3 = J3 * (acceleration(r, mu, radius, 0.0, 1.0) - a_tb)
    if C22 == 0.0 and S22 == 0.0:
        a_22 = np.zeros_like(a_tb)
    else:
        a_22 = acceleration(r, mu, radius, 0.0, 0.0, C22, S22) - a_tb
    return a_tb, a_j2, a_j3, a_22


def to_body_frame(r, angle_deg: float):
    """Inertial positions (..., 3) km to the body-fixed frame turned by ``angle_deg`` about
    z: r_b = Rz(-W) r, W in degrees."""
    w = math.radians(angle_deg)
    c, s = math.cos(w), math.sin(w)
    return np.stack([c * r[..., 0] + s * r[..., 1], -s * r[..., 0] + c * r[..., 1], r[..., 2]], axis=-1)


def _masked(values: np.ndarray, inside: np.ndarray) -> list:
    """(n, n) float array to nested lists of floats, ``None`` where ``inside``."""
    out = values.astype(object)
    out[inside] = None
    return out.tolist()


def field_maps(mu, radius, J2, J3, plane: str = "xz", extent_radii: float = 3.0,
               n: int = 101, exaggeration: float = 1.0, C22: float = 0.0, S22: float = 0.0,
               angle_deg: float = 0.0) -> dict:
    """Acceleration and alpha maps on an ``n x n`` grid (paper's Figures 1 and 2).

    Parameters
    ----------
    mu : km^3/s^2 (> 0);  radius : km (> 0), reference radius and mask radius
    J2, J3 : dimensionless zonal coefficients, unnormalised (finite)
    plane : "xz" (default, the paper's view), "xy" (the equator) or "yz"
    extent_radii : grid half-width in body radii (> 1)
    n : points per axis, 11..401 (odd n puts a grid line through the origin)
    exaggeration : factor on the non-central terms (J2, J3 and the tesseral one) in
        ``g_total`` only (>= 0)
    C22, S22 : dimensionless degree-2 tesseral coefficients, unnormalised, at ``radius``
        (finite; default 0, the paper's zonal body)
    angle_deg : W, degrees (finite): the body's rotation angle W0 + omega t. The maps are
        drawn in the inertial frame with the body turned by W about z (module docstring);
        W = 0 is the body-fixed frame. Applied only when C22 or S22 is non-zero.

    Returns
    -------
    JSON-ready dict:
    ``plane``, ``axis1`` and ``axis2`` ((n,) km), ``radius`` (km), ``exaggeration``;
    ``g_total``: |a_two-body + exaggeration (a_J2 + a_J3 + a_22)|, km/s^2;
    ``g_J2``, ``g_J3``: |a_J2|, |a_J3| (not exaggerated), km/s^2;
    ``alpha_two_body``, ``alpha_J2``, ``alpha_J3``: |a_j| / (|a_tb| + |a_J2| + |a_J3|
    [+ |a_22|]) (not exaggerated, they sum to 1). When C22 or S22 is non-zero, also
    ``angle_deg``, ``g_22`` (|a_22|, km/s^2) and ``alpha_22``; otherwise the output is
    exactly the zonal one, without these keys. Maps are n rows x n columns
    (row = axis2), ``None`` inside the body.

    Raises
    ------
    ValueError naming the argument if one is invalid.
    """
    mu, radius, J2, J3, plane, extent_radii, n, exaggeration, C22, S22, angle_deg = _check_args(
        mu, radius, J2, J3, plane, extent_radii, n, exaggeration, C22, S22, angle_deg)
    tesseral = C22 != 0.0 or S22 != 0.0
    axis, r = grid_points(plane, extent_radii * radius, n)
    dist = np.linalg.norm(r, axis=-1)
    inside = dist < radius
    r_eval = np.where(inside[..., None], [radius, 0.0, 0.0], r)  # finite values to mask later
    if tesseral:  # magnitudes do not change under the rotation: only the points move
        r_eval = to_body_frame(r_eval, angle_deg)
    a_tb, a_j2, a_j3, a_22 = contributions(r_eval, mu, radius, J2, J3, C22, S22)
    # a zonal body's a_22 is exactly zero, so adding it leaves the zonal maps' bits unchanged
    g_tb, g_j2, g_j3, g_22 = (np.linalg.norm(a, axis=-1) for a in (a_tb, a_j2, a_j3, a_22))
    g_total = np.linalg.norm(a_tb + exaggeration * (a_j2 + a_j3 + a_22), axis=-1)
    total = g_tb + g_j2 + g_j3 + g_22
    out = {
        "plane": plane,
        "axis1": axis.tolist(),
        "axis2": axis.tolist(),
        "radius": radius,
        "exaggeration": exaggeration,
        "g_total": _masked(g_total, inside),
        "g_J2": _masked(g_j2, inside),
        "g_J3": _masked(g_j3, inside),
        "alpha_two_body": _masked(g_tb / total, inside),
        "alpha_J2": _masked(g_j2 / total, inside),
        "alpha_J3": _masked(g_j3 / total, inside),
    }
    if tesseral:
        out.update(angle_deg=angle_deg, g_22=_masked(g_22, inside), alpha_22=_masked(g_22 / total, inside))
    return out


# --- a degree-N field (issue 29) -------------------------------------------------------------
# The same maps for a field given as 4-pi normalised tables (liaison.gravity): the terms are
# the central one (two-body), each degree n = 1 .. split_degree on its own, and the degrees
# above split_degree together ("the rest"); alpha_j = |a_j| / sum_i |a_i| over those terms.

SPLIT_MAX = 12  # at most this many single-degree alpha maps
MAP_BUDGET = 101 * 101 * 202 * 202  # grid points x (degree + 2)^2: a 101 x 101 grid at degree 200, about 1 s


def kaula_field(K: float, degree: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A Kaula-rule draw: normalised (C, S), each (N+1, N+1), C[0, 0] = 1 and, for n = 2..N,
    every Cbar_nm and Sbar_nm (m >= 1) = K / n^2 times a standard normal from
    ``numpy.random.default_rng(seed)``, drawn in the order n, then m, then C before S (the
    order of ``truth.field.power_law``). Degree 1 is 0 (a centre-of-mass frame).

    K : >= 0, finite;  degree : 2..gravity.MAX_DEGREE;  seed : integer >= 0.
    """
    from liaison.gravity import MAX_DEGREE

    K = _check_number("K", K, nonnegative=True)
    if isinstance(degree, bool) or not isinstance(degree, Integral) or not 2 <= degree <= MAX_DEGREE:
        raise ValueError(f"degree must be an integer between 2 and {MAX_DEGREE}, got {degree!r}")
    if isinstance(seed, bool) or not isinstance(seed, Integral) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    N = int(degree)
    C, S = np.zeros((N + 1, N + 1)), np.zeros((N + 1, N + 1))
    C[0, 0] = 1.0
    for n in range(2, N + 1):
        for m in range(n + 1):
            C[n, m] = K / n**2 * rng.standard_normal()
            if m:
                S[n, m] = K / n**2 * rng.standard_normal()
    return C, S


def degree_spectrum(C, S) -> dict:
    """The degree-variance (power) spectrum of normalised (C, S), each (N+1, N+1).

    Returns ``degrees`` [1..N], ``power`` sigma_n^2 = sum_m (Cbar_nm^2 + Sbar_nm^2) and ``rms``
    sqrt(sigma_n^2 / (2n + 1)), the RMS coefficient of degree n (a Kaula rule K / n^2 is a
    straight line of slope -2 in log-log). Dimensionless lists of N entries.
    """
    C, S = np.asarray(C, float), np.asarray(S, float)
    n = np.arange(1, C.shape[0])
    power = np.sum(C[1:] ** 2 + S[1:] ** 2, axis=1)
    return {"degrees": n.tolist(), "power": power.tolist(), "rms": np.sqrt(power / (2 * n + 1)).tolist()}


def degree_terms(C, S, split_degree: int) -> list[tuple[str, int, int]]:
    """The terms of the maps other than the central one, as (key, lowest, highest degree):
    each degree 1..min(N, split_degree) with a non-zero coefficient on its own (key ``"n"``),
    then degrees split_degree + 1..N together (key ``"rest"``) when any is non-zero."""
    C, S = np.asarray(C, float), np.asarray(S, float)
    N = C.shape[0] - 1
    live = [bool(np.any(C[n] != 0.0) or np.any(S[n] != 0.0)) for n in range(N + 1)]
    terms = [(str(n), n, n) for n in range(1, min(N, split_degree) + 1) if live[n]]
    if N > split_degree and any(live[split_degree + 1:]):
        terms.append(("rest", split_degree + 1, N))
    return terms


def _degrees_only(C, S, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
    """(C, S) with every degree outside lo..hi set to 0, truncated to degree hi."""
    Cd, Sd = np.zeros((hi + 1, hi + 1)), np.zeros((hi + 1, hi + 1))
    Cd[lo:hi + 1], Sd[lo:hi + 1] = np.asarray(C, float)[lo:hi + 1, :hi + 1], np.asarray(S, float)[lo:hi + 1, :hi + 1]
    return Cd, Sd


def degree_accelerations(r, mu, radius, C, S, split_degree: int = 8):
    """The accelerations of a degree-N field split by degree, by :func:`liaison.gravity.acceleration_sh`.

    r : (P, 3) km, body-fixed, outside ``radius``;  mu km^3/s^2;  radius km (the tables');
    C, S : (N+1, N+1) normalised, C[0, 0] the central term. Returns ``a_central`` (P, 3) (the
    C[0, 0] term), ``a_noncentral`` (P, 3) (every other term, one sum) and ``terms``: a list of
    (key, lo, hi, a (P, 3)) per :func:`degree_terms`; the terms sum to ``a_noncentral`` to
    rounding. km/s^2.
    """
    from liaison.gravity import acceleration_sh

    C, S = np.asarray(C, float), np.asarray(S, float)
    central = np.zeros((1, 1))
    central[0, 0] = C[0, 0]
    a_c = acceleration_sh(r, mu, radius, central, np.zeros((1, 1)))
    Cn = C.copy()
    Cn[0, 0] = 0.0
    a_nc = acceleration_sh(r, mu, radius, Cn, S)
    terms = [(key, lo, hi, acceleration_sh(r, mu, radius, *_degrees_only(C, S, lo, hi)))
             for key, lo, hi in degree_terms(C, S, split_degree)]
    return a_c, a_nc, terms


def field_maps_sh(mu, radius, C, S, plane: str = "xz", extent_radii: float = 3.0, n: int = 101,
                  exaggeration: float = 1.0, angle_deg: float = 0.0, split_degree: int = 8) -> dict:
    """Figures 1 and 2 of the paper for a degree-N field: magnitude and alpha maps by degree.

    Parameters
    ----------
    mu : km^3/s^2 (> 0);  radius : km (> 0), the tables' reference radius and the mask radius
    C, S : (N+1, N+1) 4-pi normalised Cbar, Sbar (:mod:`liaison.gravity`; C[0, 0] the central
        term, 1 for the whole field), N <= gravity.MAX_DEGREE
    plane, extent_radii, n : the grid, as :func:`field_maps`;  n^2 (N + 2)^2 <= MAP_BUDGET
    exaggeration : factor on the non-central part in ``g_total`` only (>= 0)
    angle_deg : W, degrees: the body turned by W about z, the grid inertial (module docstring);
        applied to every field (a degree-N field is not symmetric about z)
    split_degree : 1..SPLIT_MAX: degrees up to it get their own alpha map, those above one
        map together ("rest")

    Returns
    -------
    JSON-ready dict: ``plane``, ``axis1``, ``axis2`` (km), ``radius``, ``exaggeration``,
    ``angle_deg``, ``degree`` N, ``split_degree``; ``g_total`` |a_central + exaggeration
    a_noncentral|, ``g_central``, ``g_noncentral`` |a_noncentral| (km/s^2);
    ``alpha_two_body`` and ``alpha`` {key: map} per term of ``terms`` ([{key, lo, hi,
    label}]), alpha_j = |a_j| / (|a_central| + sum over terms |a_term|), summing to 1;
    ``g_terms`` {key: |a_term| map}; ``spectrum`` (:func:`degree_spectrum`); ``max`` {
    "g_noncentral_over_central": the largest |a_noncentral| / |a_central| on the grid}.
    Maps n x n, row = axis2, ``None`` inside the body.

    Raises
    ------
    ValueError naming the argument (``C``, ``S`` as :class:`liaison.gravity.GravityInputError`).
    """
    from liaison.gravity import _field_arrays

    if plane not in PLANES:
        raise ValueError(f"plane must be one of {sorted(PLANES)}, got {plane!r}")
    if isinstance(n, bool) or not isinstance(n, Integral) or not N_MIN <= n <= N_MAX:
        raise ValueError(f"n must be an integer between {N_MIN} and {N_MAX}, got {n!r}")
    if isinstance(split_degree, bool) or not isinstance(split_degree, Integral) or not 1 <= split_degree <= SPLIT_MAX:
        raise ValueError(f"split_degree must be an integer between 1 and {SPLIT_MAX}, got {split_degree!r}")
    mu, radius = _check_number("mu", mu, positive=True), _check_number("radius", radius, positive=True)
    extent_radii = _check_number("extent_radii", extent_radii, above=1.0)
    exaggeration = _check_number("exaggeration", exaggeration, nonnegative=True)
    angle_deg = _check_number("angle_deg", angle_deg)
    C, S = _field_arrays(C, S)
    N = C.shape[0] - 1
    if n * n * (N + 2) ** 2 > MAP_BUDGET:
        raise ValueError(f"n must be at most {int(math.sqrt(MAP_BUDGET) / (N + 2))} at degree {N} (the grid's "
                         f"points x (degree + 2)^2 are capped at {MAP_BUDGET:.3g}), got {n}")
    axis, r = grid_points(plane, extent_radii * radius, n)
    inside = np.linalg.norm(r, axis=-1) < radius
    outside = to_body_frame(r[~inside], angle_deg)  # (P, 3) body-fixed; magnitudes are frame-free
    a_c, a_nc, terms = degree_accelerations(outside, mu, radius, C, S, int(split_degree))

    def grid(values: np.ndarray) -> list:
        full = np.zeros((n, n))
        full[~inside] = values
        return _masked(full, inside)

    g_c, g_nc = np.linalg.norm(a_c, axis=-1), np.linalg.norm(a_nc, axis=-1)
    g_terms = {key: np.linalg.norm(a, axis=-1) for key, _, _, a in terms}
    total = g_c + sum(g_terms.values())
    labels = [{"key": key, "lo": lo, "hi": hi, "label": f"degree {lo}" if lo == hi else f"degrees {lo}-{hi}"}
              for key, lo, hi, _ in terms]
    return {
        "plane": plane, "axis1": axis.tolist(), "axis2": axis.tolist(), "radius": radius,
        "exaggeration": exaggeration, "angle_deg": angle_deg, "degree": N, "split_degree": int(split_degree),
        "g_total": grid(np.linalg.norm(a_c + exaggeration * a_nc, axis=-1)),
        "g_central": grid(g_c), "g_noncentral": grid(g_nc),
        "alpha_two_body": grid(g_c / total),
        "alpha": {key: grid(g / total) for key, g in g_terms.items()},
        "g_terms": {key: grid(g) for key, g in g_terms.items()},
        "terms": labels,
        "spectrum": degree_spectrum(C, S),
        "max": {"g_noncentral_over_central": float(np.max(g_nc / g_c)) if g_c.size else None},
    }
