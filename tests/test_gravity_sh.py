"""liaison.gravity: a spherical-harmonic field of any degree (issue 29).

Exact tier: the degree-3 closed form of liaison.dynamics, the potential's numerical
gradient, an independent spherical-harmonic code (pyshtools) and an independent brute-force
sum, the compiled kernel against its NumPy reference; and the refusals.
"""

import math
import subprocess
import sys

import numpy as np
import pytest

from liaison import dynamics, gravity
from liaison.bodies import VESTA
from liaison.gravity import (MAX_DEGREE, GravityInputError, acceleration_sh, acceleration_sh_numpy,
                             gravity_gradient_sh, gravity_gradient_sh_numpy, normalise, potential_sh,
                             potential_sh_numpy, unnormalised_to_normalised, zonal_tesseral_field)

MU, RB = VESTA.mu, VESTA.radius
C22, S22 = 4.0e-3, -1.5e-3  # unnormalised, of the size of Vesta's


def _random_field(degree, seed, c00=1.0):
    """Normalised (C, S) of the given degree with a Kaula-like decay 1e-2 / n^2 (C00 = c00)."""
    rng = np.random.default_rng(seed)
    C, S = np.zeros((degree + 1, degree + 1)), np.zeros((degree + 1, degree + 1))
    for n in range(2, degree + 1):
        C[n, : n + 1] = rng.normal(size=n + 1) * 1e-2 / n**2
        S[n, 1 : n + 1] = rng.normal(size=n) * 1e-2 / n**2
    C[0, 0] = c00
    return C, S


def _points(rng, n, lo=1.05, hi=3.0):
    """n random body-fixed positions (km), uniform in direction, between lo and hi radii."""
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u * rng.uniform(lo, hi, (n, 1)) * RB


def _near_poles(rng, colatitudes, per=6):
    """Points at the given colatitudes (rad) from either pole, random longitudes and radii."""
    out = []
    for th in colatitudes:
        ph = rng.uniform(0, 2 * np.pi, per)
        sign = np.where(np.arange(per) % 2 == 0, 1.0, -1.0)
        u = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), sign * np.cos(th)], axis=1)
        out.append(u * rng.uniform(1.05, 3.0, (per, 1)) * RB)
    return np.concatenate(out)


def _kepler(r):
    return -MU * r / np.linalg.norm(r, axis=-1, keepdims=True) ** 3


def _non_kepler_err(got, want, r):
    """|got - want| / |want - point mass| per point: the error relative to the non-Keplerian part."""
    return np.linalg.norm(got - want, axis=-1) / np.linalg.norm(want - _kepler(r), axis=-1)


# --- the normalisation and the degree-3 closed form ------------------------------------------

def test_normalise_factors_and_conversion():
    assert normalise(2, 0) == pytest.approx(math.sqrt(5), rel=1e-15)
    assert normalise(2, 2) == pytest.approx(math.sqrt(5 / 12), rel=1e-15)
    C, S = zonal_tesseral_field(VESTA.J2, VESTA.J3, C22, S22)
    assert C[2, 0] == pytest.approx(-VESTA.J2 / math.sqrt(5), rel=1e-15)
    assert C[2, 2] == pytest.approx(C22 / normalise(2, 2), rel=1e-15)
    assert S[2, 2] == pytest.approx(S22 / normalise(2, 2), rel=1e-15)
    assert C[0, 0] == 1.0
    Cu, Su = gravity.normalised_to_unnormalised(*_random_field(8, 1))
    back = unnormalised_to_normalised(Cu, Su)
    np.testing.assert_allclose(back[0], _random_field(8, 1)[0], rtol=1e-15, atol=0)
    np.testing.assert_allclose(back[1], _random_field(8, 1)[1], rtol=1e-15, atol=0)


# Measured over 200 points at 1.05..3 R (the z-axis and 1e-6 rad from it among them): 2.2e-13
# of the non-central part (the closed form's own round-off), 4.4e-16 of the potential.
def test_degree_three_field_equals_the_closed_form():
    rng = np.random.default_rng(3)
    r = np.concatenate([_points(rng, 190), [[0, 0, 300.0], [0, 0, -400.0]], _near_poles(rng, [1e-6], 8)])
    C, S = zonal_tesseral_field(VESTA.J2, VESTA.J3, C22, S22)
    want = dynamics.acceleration(r, MU, RB, VESTA.J2, VESTA.J3, C22, S22)
    for fn in (acceleration_sh, acceleration_sh_numpy):
        assert _non_kepler_err(fn(r, MU, RB, C, S), want, r).max() < 1e-12
    phi = dynamics.potential(r, MU, RB, VESTA.J2, VESTA.J3, C22, S22)
    np.testing.assert_allclose(potential_sh(r, MU, RB, C, S), phi, rtol=1e-14)
    # the comparison can fail: without the tesseral terms it is off by C22 / J2
    assert _non_kepler_err(acceleration_sh(r, MU, RB, *zonal_tesseral_field(VESTA.J2, VESTA.J3)), want, r).max() > 1e-2


def test_the_central_term_is_taken_from_the_array():
    rng = np.random.default_rng(4)
    r = _points(rng, 20)
    C, S = _random_field(6, 2)
    whole = acceleration_sh(r, MU, RB, C, S)
    C0 = C.copy()
    C0[0, 0] = 0.0
    np.testing.assert_allclose(acceleration_sh(r, MU, RB, C0, S) + _kepler(r), whole, rtol=1e-13, atol=1e-20)


# --- numerical derivatives ----------------------------------------------------------------------

def _central(fn, r, h):
    """d fn / d r_j by 8th-order central differences; fn (P, 3) -> (P, ...) gives (P, ..., 3)."""
    w = np.array([1 / 280, -4 / 105, 1 / 5, -4 / 5, 0.0, 4 / 5, -1 / 5, 4 / 105, -1 / 280])
    cols = []
    for e in np.eye(3):
        cols.append(sum(wk * fn(r + (k - 4) * h * e) for k, wk in enumerate(w) if wk) / h)
    return np.stack(cols, axis=-1)


# Measured (degree 12, 60 points, h = 0.05 km): 6.7e-12 of the non-central acceleration,
# 7.2e-12 of the tensor (the differences' round-off: 2e-11 at h = 0.02 km); trace 1.1e-15.
def test_acceleration_is_minus_the_gradient_of_the_potential_and_the_tensor_its_jacobian():
    rng = np.random.default_rng(5)
    r = np.concatenate([_points(rng, 56), [[0, 0, 290.0], [0, 0, -350.0]], _near_poles(rng, [1e-3], 2)])
    C, S = _random_field(12, 6, c00=0.0)  # the non-central part: its gradient is what we test
    acc = acceleration_sh(r, MU, RB, C, S)
    fd = -_central(lambda p: potential_sh(p, MU, RB, C, S), r, 0.05)
    assert (np.linalg.norm(acc - fd, axis=1) / np.linalg.norm(acc, axis=1)).max() < 1e-10
    G = gravity_gradient_sh(r, MU, RB, C, S)
    fdG = _central(lambda p: acceleration_sh(p, MU, RB, C, S), r, 0.05)
    assert (np.abs(G - fdG).max(axis=(1, 2)) / np.abs(G).max(axis=(1, 2))).max() < 1e-10
    np.testing.assert_array_equal(G, np.swapaxes(G, 1, 2))
    # the whole field's tensor is traceless (Laplace)
    Cw, Sw = _random_field(12, 6)
    Gw = gravity_gradient_sh(r, MU, RB, Cw, Sw)
    assert (np.abs(np.trace(Gw, axis1=1, axis2=2)) / np.abs(Gw).max(axis=(1, 2))).max() < 1e-13


def test_mixed_derivative_tables_commute():
    """d/dx d/dy = d/dy d/dx on the coefficient tables themselves (derivative_fields)."""
    C, S = _random_field(10, 7)
    first = gravity.derivative_fields(C, S)
    second = [gravity.derivative_fields(first[i, 0], first[i, 1]) for i in range(3)]
    for i in range(3):
        for j in range(i + 1, 3):
            np.testing.assert_allclose(second[i][j], second[j][i], rtol=1e-13, atol=1e-16)


# --- independent codes ----------------------------------------------------------------------------

def _pyshtools_acceleration(pysh, r, mu, R, C, S):
    """Body-fixed Cartesian acceleration (km/s^2) from pyshtools' MakeGravGridPoint (SI units)."""
    cilm = np.stack([C, S])
    out = []
    for p in r:
        rn = np.linalg.norm(p)
        th, ph = np.arctan2(np.hypot(p[0], p[1]), p[2]), np.arctan2(p[1], p[0])
        g = pysh.gravmag.MakeGravGridPoint(cilm, mu * 1e9, R * 1e3, rn * 1e3, 90.0 - np.degrees(th), np.degrees(ph))
        e_r = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
        e_t = np.array([np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph), -np.sin(th)])
        e_p = np.array([-np.sin(ph), np.cos(ph), 0.0])
        out.append((g[0] * e_r + g[1] * e_t + g[2] * e_p) / 1e3)
    return np.array(out)


# Measured (60 random points at 1.05..3 R, seed 8): the non-central part agrees to 6.2e-13
# (degree 12), 7.7e-13 (20), 4.3e-12 (100) and 4.5e-12 (200); 24 points 1e-3..1e-1 rad from a
# pole: 5e-12..7.9e-12.
# pyshtools cannot be asked at the poles themselves (its PlmBar_d1 refuses z = +-1) and
# loses digits within 1e-3 rad of them (2.6e-9 at 1e-4 rad: its spherical components), so
# the last 1e-3 rad and the axis are held to the brute-force sum below.
@pytest.mark.parametrize("degree", [12, 20, 100, MAX_DEGREE])
def test_acceleration_against_pyshtools(degree):
    pysh = pytest.importorskip("pyshtools")
    rng = np.random.default_rng(8)
    r = np.concatenate([_points(rng, 60), _near_poles(rng, [1e-1, 1e-2, 1e-3], 8)])
    C, S = _random_field(degree, degree)
    want = _pyshtools_acceleration(pysh, r, MU, RB, C, S)
    err = _non_kepler_err(acceleration_sh(r, MU, RB, C, S), want, r)
    assert err.max() < 1e-10, f"degree {degree}: {err.max():.2e} of the non-central part"
    # the comparison can fail: the field without its last degree differs 100 times more
    Ct, St = C.copy(), S.copy()
    Ct[degree], St[degree] = 0.0, 0.0
    assert _non_kepler_err(acceleration_sh(r, MU, RB, Ct, St), want, r).max() > 100 * err.max()


def _brute_potential(r, mu, R, C, S):
    """Phi (P,) km^2/s^2 term by term: unnormalised P_nm(t) = (1 - t^2)^(m/2) d^m P_n / dt^m
    from NumPy's Legendre series (sin theta from hypot(x, y), not from t), times N_nm; no
    recursion in (n, m) shared with liaison.gravity."""
    from numpy.polynomial import legendre

    rn = np.linalg.norm(r, axis=1)
    t, s = r[:, 2] / rn, np.hypot(r[:, 0], r[:, 1]) / rn
    lon = np.arctan2(r[:, 1], r[:, 0])
    U = np.zeros(len(r))
    for n in range(C.shape[0]):
        for m in range(n + 1):
            if C[n, m] == 0.0 and S[n, m] == 0.0:
                continue
            Nnm = math.sqrt((2 - (m == 0)) * (2 * n + 1) * math.factorial(n - m) / math.factorial(n + m))
            P = legendre.Legendre.basis(n).deriv(m)(t) * s**m
            U += (R / rn) ** n * Nnm * P * (C[n, m] * np.cos(m * lon) + S[n, m] * np.sin(m * lon))
    return -mu / rn * U


# Measured (h = 0.05 km), degree 12 / 20: on the axis at 1.05..3 R 3.3e-12 / 3.9e-12 of the
# non-central part, 1e-9..1e-3 rad from it 8.3e-12 / 8.1e-12, random points 4.9e-12 / 1e-11;
# the brute force itself against pyshtools off the poles 4.6e-12 / 1e-11: the differences'
# round-off, not ours.
@pytest.mark.parametrize("degree", [12, 20])
def test_acceleration_on_and_near_the_axis_against_a_brute_force_sum(degree):
    rng = np.random.default_rng(9)
    axis = np.array([[0, 0, 1.05], [0, 0, -1.05], [0, 0, 1.7], [0, 0, -2.2], [0, 0, 3.0]]) * RB
    r = np.concatenate([axis, _near_poles(rng, [1e-9, 1e-6, 1e-3], 4), _points(rng, 6)])
    C, S = _random_field(degree, 100 + degree, c00=0.0)
    want = -_central(lambda p: _brute_potential(p, MU, RB, C, S), r, 0.05)
    got = acceleration_sh(r, MU, RB, C, S)
    err = np.linalg.norm(got - want, axis=1) / np.linalg.norm(want, axis=1)
    assert err.max() < 1e-10, f"{err.max():.2e}"
    pysh = pytest.importorskip("pyshtools")  # the brute force itself, off the poles
    Cw = C.copy()
    Cw[0, 0] = 1.0
    off = r[-6:]
    assert _non_kepler_err(want[-6:] + _kepler(off), _pyshtools_acceleration(pysh, off, MU, RB, Cw, S), off).max() < 1e-10


def test_on_the_axis_only_orders_zero_and_one_act():
    """On the z-axis the closed form: a_z from the zonals, a_x, a_y from C_n1, S_n1 alone."""
    C, S = _random_field(15, 11, c00=0.0)
    for z in (1.2 * RB, -2.0 * RB):
        r = np.array([[0.0, 0.0, z]])
        sg, rr = np.sign(z), abs(z)
        n = np.arange(16)
        q = (RB / rr) ** n * MU / rr**2
        az = -sg * np.sum(q * (n + 1) * np.sqrt(2 * n + 1) * sg**n * C[:, 0])
        k1 = np.sqrt(2 * (2 * n + 1) * n * (n + 1)) / 2 * np.where(sg > 0, 1.0, (-1.0) ** (n + 1))
        ax, ay = np.sum(q * k1 * C[:, 1]), np.sum(q * k1 * S[:, 1])
        got = acceleration_sh(r, MU, RB, C, S)[0]
        np.testing.assert_allclose(got, [ax, ay, az], rtol=1e-13, atol=1e-13 * abs(az))


# --- the compiled kernel against the NumPy reference ---------------------------------------------

def _rel(a, b):
    scale = np.abs(b).reshape(len(b), -1).max(axis=1)
    return (np.abs(a - b).reshape(len(b), -1).max(axis=1) / scale).max()


# Measured: 0 at every degree (bit-identical: the kernel does the reference's sums in its order).
@pytest.mark.skipif(not gravity.AVAILABLE, reason="numba not installed")
@pytest.mark.parametrize("degree", [0, 1, 4, 20, 100])
def test_kernel_equals_numpy_reference(degree):
    rng = np.random.default_rng(12)
    r = np.concatenate([_points(rng, 40), [[0, 0, 300.0], [0, 0, -300.0]]])
    C, S = _random_field(degree, 13)
    assert _rel(acceleration_sh(r, MU, RB, C, S), acceleration_sh_numpy(r, MU, RB, C, S)) < 1e-13
    assert _rel(gravity_gradient_sh(r, MU, RB, C, S), gravity_gradient_sh_numpy(r, MU, RB, C, S)) < 1e-13
    assert _rel(potential_sh(r, MU, RB, C, S)[:, None], potential_sh_numpy(r, MU, RB, C, S)[:, None]) < 1e-13


# Measured: 6e-16 of the positions, 1.7e-15 of the velocities.
@pytest.mark.skipif(not gravity.AVAILABLE, reason="numba not installed")
@pytest.mark.parametrize("substeps", [1, 3])
def test_compiled_propagation_equals_numpy_reference(substeps):
    rng = np.random.default_rng(14)
    n = 16
    r = rng.normal(size=(3, n)) * 20 + np.array([[330.0], [0.0], [50.0]])
    v = rng.normal(size=(3, n)) * 0.01 + np.array([[0.0], [0.22], [0.0]])
    C, S = _random_field(8, 15)
    kw = dict(t=500.0, omega=3.27e-4, W0=0.3)
    a = gravity.propagate_sh(r, v, 231.8, MU, RB, C, S, substeps, **kw)
    b = gravity.propagate_sh_numpy(r, v, 231.8, MU, RB, C, S, substeps, **kw)
    assert np.abs(a[0] - b[0]).max() / np.abs(b[0]).max() < 1e-13
    assert np.abs(a[1] - b[1]).max() / np.abs(b[1]).max() < 1e-13


@pytest.mark.skipif(not gravity.AVAILABLE, reason="numba not installed")
def test_degree_three_propagation_equals_the_rotating_kernel():
    """The same field through liaison.dynamics' rotating RKN8 and through rkn8_sh (measured:
    5.7e-14 km, 1.1e-16 km/s after one 231.8 s step)."""
    rng = np.random.default_rng(16)
    n = 16
    r = rng.normal(size=(3, n)) * 20 + np.array([[330.0], [0.0], [50.0]])
    v = rng.normal(size=(3, n)) * 0.01 + np.array([[0.0], [0.22], [0.0]])
    kw = dict(t=500.0, omega=3.27e-4, W0=0.3)
    a = dynamics.propagate_components(r, v, 231.8, MU, RB, VESTA.J2, VESTA.J3, 2, C22=C22, S22=S22, **kw)
    b = gravity.propagate_sh(r, v, 231.8, MU, RB, *zonal_tesseral_field(VESTA.J2, VESTA.J3, C22, S22), 2, **kw)
    assert np.abs(a[0] - b[0]).max() < 1e-12  # km
    assert np.abs(a[1] - b[1]).max() < 1e-14  # km/s


def test_numpy_fallback_when_numba_is_disabled():
    code = ("import numpy as np; from liaison import gravity; assert not gravity.AVAILABLE;"
            "C, S = gravity.zonal_tesseral_field(0.03, -0.003, 1e-3, 1e-3);"
            "a = gravity.acceleration_sh(np.array([[300.0, 10, 20]]), 17.3, 265.0, C, S);"
            "x = gravity.propagate_sh(np.array([[300.0], [0], [0]]), np.array([[0], [0.24], [0]]), 100.0, 17.3,"
            " 265.0, C, S); print(np.all(np.isfinite(a)) and np.all(np.isfinite(x[0])))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"LIAISON_NUMBA": "0", "PATH": ""}).stdout
    assert out.strip() == "True"


# --- refusals ---------------------------------------------------------------------------------------

def _ok():
    return _random_field(4, 0)


def _bad_cases():
    C, S = _ok()
    upper, s0, nan, inf = C.copy(), S.copy(), C.copy(), S.copy()
    upper[1, 3] = 1e-3
    s0[2, 0] = 1e-3
    nan[3, 1] = np.nan
    inf[2, 2] = np.inf
    big = np.zeros((MAX_DEGREE + 2, MAX_DEGREE + 2))
    return [
        ("C", "shape (3, 4) is not square", np.zeros((3, 4)), np.zeros((3, 4))),
        ("S", "shape (5, 6) is not square", C, np.zeros((5, 6))),
        ("S", "differs from C's (5, 5)", C, np.zeros((4, 4))),
        ("C", "is not 2-D", np.zeros(5), S),
        ("C", "is not 2-D", np.zeros((2, 5, 5)), S),
        ("C", "is empty", np.zeros((0, 0)), np.zeros((0, 0))),
        ("C", f"degree {MAX_DEGREE + 1} is beyond MAX_DEGREE = {MAX_DEGREE}", big, big),
        ("C", "C[3, 1] is nan", nan, S),
        ("S", "S[2, 2] is inf", C, inf),
        ("C", "C[1, 3] = 0.001 is above the diagonal", upper, S),
        ("S", "S[2, 0] = 0.001; order 0 has no sine term", C, s0),
        ("C", "not an array of numbers", [[1.0, "a"], [0.0, 0.0]], S),
    ]


@pytest.mark.parametrize("fn", [acceleration_sh, acceleration_sh_numpy, potential_sh, gravity_gradient_sh])
@pytest.mark.parametrize("arg, words, C, S", _bad_cases())
def test_bad_coefficients_are_refused_naming_the_argument(fn, arg, words, C, S):
    with pytest.raises(GravityInputError) as exc:
        fn(np.array([[300.0, 0, 0]]), MU, RB, C, S)
    assert exc.value.arg == arg
    assert str(exc.value).startswith(f"{arg}: ") and words in str(exc.value)


@pytest.mark.parametrize("arg, words, r, kw", [
    ("r", "inside the reference radius", [[300.0, 0, 0], [0, 0, 200.0]], {}),
    ("r", "point 1 is at the origin", [[300.0, 0, 0], [0, 0, 0]], {"inside": "allow"}),
    ("r", "point 0 is [nan, 0.0, 0.0]", [[np.nan, 0, 0]], {}),
    ("r", "point 1 is [0.0, inf, 0.0]", [[300.0, 0, 0], [0, np.inf, 0]], {}),
    ("r", "is not (..., 3)", [[300.0, 0]], {}),
    ("inside", "must be one of", [[300.0, 0, 0]], {"inside": "yes"}),
])
def test_bad_positions_are_refused_naming_the_argument(arg, words, r, kw):
    with pytest.raises(GravityInputError) as exc:
        acceleration_sh(r, MU, RB, *_ok(), **kw)
    assert exc.value.arg == arg and words in str(exc.value)


def test_inside_the_reference_radius_when_allowed():
    r = np.array([[0.0, 0.0, 0.9 * RB]])
    C, S = zonal_tesseral_field(VESTA.J2, VESTA.J3, C22, S22)
    got = acceleration_sh(r, MU, RB, C, S, inside="allow")
    np.testing.assert_allclose(got, dynamics.acceleration(r, MU, RB, VESTA.J2, VESTA.J3, C22, S22), rtol=1e-13)


@pytest.mark.parametrize("name, value", [("mu", -1.0), ("mu", np.nan), ("radius", 0.0), ("radius", "x")])
def test_bad_constants_are_refused(name, value):
    kw = {"mu": MU, "radius": RB, name: value}
    with pytest.raises(GravityInputError) as exc:
        acceleration_sh([[300.0, 0, 0]], kw["mu"], kw["radius"], *_ok())
    assert exc.value.arg == name


def test_shapes_follow_the_leading_axes():
    C, S = _ok()
    r = _points(np.random.default_rng(2), 6).reshape(2, 3, 3)
    assert acceleration_sh(r, MU, RB, C, S).shape == (2, 3, 3)
    assert potential_sh(r, MU, RB, C, S).shape == (2, 3)
    assert gravity_gradient_sh(r, MU, RB, C, S).shape == (2, 3, 3, 3)
    assert acceleration_sh(r[0, 0], MU, RB, C, S).shape == (3,)


def test_cached_tables_are_the_formed_ones_and_fresh_copies():
    """The table and factor caches return what forming them returns, bit for bit, and a copy
    a caller may write to without changing the next call's."""
    C, S = _random_field(6, 11)
    T = gravity._tables(C, S, "acceleration")
    np.testing.assert_array_equal(T, gravity._form_tables(C, S, "acceleration"))
    T[:] = 0.0
    np.testing.assert_array_equal(gravity._tables(C, S, "acceleration"), gravity._form_tables(C, S, "acceleration"))
    C2 = C.copy()
    C2[3, 1] += 1e-9  # a different field is a different key
    assert not np.array_equal(gravity._tables(C2, S, "acceleration"), gravity._form_tables(C, S, "acceleration"))
    f, a, b = gravity._column_factors(9)
    a[:] = 0.0
    for got, want in zip(gravity._column_factors(9), gravity._form_column_factors(9)):
        np.testing.assert_array_equal(got, want)
    for k in range(gravity.TABLE_CACHE_SIZE + 3):  # the cache stays bounded
        gravity._tables(*_random_field(3, 100 + k), "potential")
    assert len(gravity._TABLE_CACHE) <= gravity.TABLE_CACHE_SIZE



def test_bench_gravity_reports_the_degree_table():
    """``liaison bench``'s gravity section (a small run): every degree asked for, the ratios
    against the degree-3 field kernel (1 at degree 3 itself, to the noise of a shared machine)
    and against the closed-form kernels, and the public function's cost per point."""
    from liaison.bench import GRAVITY_DEGREES, bench_gravity_sh
    from liaison.catalog import get_preset

    assert GRAVITY_DEGREES == (2, 3, 4, 8, 12, 20, 50, 100, 200)
    out = bench_gravity_sh(get_preset("vesta-j2"), degrees=(3, 4), points=128, repeats=5, call_points=64)
    assert set(out["ns_per_point_by_degree"]) == {"3", "4"}
    for key in ("over_degree3_sh_by_degree", "over_degree3_rotating_by_degree", "acceleration_sh_over_degree3_by_degree"):
        for ratio in out[key].values():
            assert set(ratio) == {"of_minima", "median", "q25", "q75"} and ratio["of_minima"] > 0
    assert 0.3 < out["over_degree3_sh_by_degree"]["3"]["of_minima"] < 3.0
    assert out["spread_ns_per_point_by_degree"]["4"]["min"] <= out["spread_ns_per_point_by_degree"]["4"]["median"]
    assert out["degree3_rotating_ns_per_point"]["min"] > 0 and out["degree3_zonal_ns_per_point"]["min"] > 0
