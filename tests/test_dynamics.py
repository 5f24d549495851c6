"""Tests of liaison.dynamics: potential, accelerations, process noise and the RKN8 propagator.

Tiers (docs STYLE.md item 7):
* exact: acceleration = -grad(potential) by finite differences; the paper's component
  formulas written out independently; batching equals a loop; Q block values;
* propagator: per-step accuracy against SciPy's adaptive DOP853 on the presets'
  trajectories, against the FilterPy-style RK4 reference, and its convergence order;
* physics: J2 secular nodal regression, conservation of energy.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from liaison.bodies import CERES, VESTA
from liaison.dynamics import acceleration, potential, process_noise, propagate, propagate_rk4
from liaison.orbits import elements_to_cartesian, orbital_period
from liaison.catalog import get_preset
from liaison.simulate import initial_true_state

MU, RB = VESTA.mu, VESTA.radius
# (J2, J3) cases: J2 only, J3 only, both (Vesta's values, the largest of the paper)
J_CASES = {"J2": (VESTA.J2, 0.0), "J3": (0.0, VESTA.J3), "J2J3": (VESTA.J2, VESTA.J3)}


def _random_points(rng, n, rmin=1.05, rmax=3.0):
    """(n, 3) km: isotropic directions, radii uniform in [rmin, rmax] body radii."""
    u = rng.standard_normal((n, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    return u * (RB * rng.uniform(rmin, rmax, n))[:, None]


def _num_gradient(f, r, rel_step=1e-3):
    """Fourth-order (5-point) central-difference gradient of f at points r (n, 3).

    The step is rel_step * |r|: truncation ~ (h/r)^4 ~ 1e-12 and round-off
    ~ eps * r / h ~ 2e-13 relative to the two-body term, both far below the 1e-7 bound.
    """
    h = rel_step * np.linalg.norm(r, axis=-1)
    g = np.empty_like(r)
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1.0
        step = h[:, None] * e
        g[:, k] = (-f(r + 2 * step) + 8 * f(r + step) - 8 * f(r - step) + f(r - 2 * step)) / (12 * h)
    return g


def _rel_err(a, b):
    return np.linalg.norm(a - b, axis=-1) / np.linalg.norm(b, axis=-1)


# --- exact tier: acceleration vs potential ----------------------------------------

# Measured max relative error over 200 points at 1.05..3 R: total field 4.4e-12;
# zonal part alone 3.5e-11 (J2), 5.6e-10 (J3), 4.1e-11 (J2 + J3).
@pytest.mark.parametrize("case", list(J_CASES))
def test_acceleration_is_minus_gradient_of_potential(case):
    J2, J3 = J_CASES[case]
    r = _random_points(np.random.default_rng(1), 200)
    # total field
    grad = _num_gradient(lambda p: potential(p, MU, RB, J2, J3), r)
    assert _rel_err(acceleration(r, MU, RB, J2, J3), -grad).max() < 1e-7
    # the zonal part alone (a much stronger check: it is 1e-4..1e-2 of the total). The
    # two-body term is subtracted analytically; the residual round-off of the sum,
    # eps mu/r, is ~1e-14 of the J terms.
    def phi_zonal(p):
        return potential(p, MU, RB, J2, J3) + MU / np.linalg.norm(p, axis=-1)

    a_zonal = acceleration(r, MU, RB, J2, J3) + MU * r / np.linalg.norm(r, axis=-1, keepdims=True) ** 3
    err = _rel_err(a_zonal, -_num_gradient(phi_zonal, r))
    assert err.max() < 1e-7, f"zonal-part gradient mismatch {err.max():.2e} ({case})"


def test_gradient_check_detects_a_wrong_coefficient():
    """The check above can fail: a 1% wrong J2 in the acceleration is caught."""
    r = _random_points(np.random.default_rng(2), 20)
    a_zonal = acceleration(r, MU, RB, 1.01 * VESTA.J2) + MU * r / np.linalg.norm(r, axis=-1, keepdims=True) ** 3
    grad = _num_gradient(lambda p: potential(p, MU, RB, VESTA.J2) + MU / np.linalg.norm(p, axis=-1), r)
    assert _rel_err(a_zonal, -grad).min() > 1e-3


def _paper_acceleration(r, mu, R, J2, J3):
    """The paper's "Dynamics Model" equations, written out independently, one point (3,)."""
    x, y, z = r
    rn = np.sqrt(x * x + y * y + z * z)
    s = z / rn
    # dPhi_J2/dx, dy, dz
    c2 = -1.5 * J2 * mu / rn**2 * (R / rn) ** 2
    dphi2 = np.array([c2 * x / rn * (5 * s**2 - 1), c2 * y / rn * (5 * s**2 - 1), c2 * z / rn * (5 * s**2 - 3)])
    # dPhi_J3/dx, dy, dz
    c3 = -2.5 * J3 * mu / rn**2 * (R / rn) ** 3
    dphi3 = np.array([
        c3 * x / rn * s * (7 * s**2 - 3),
        c3 * y / rn * s * (7 * s**2 - 3),
        -0.5 * J3 * mu / rn**2 * (R / rn) ** 3 * (35 * s**4 - 30 * s**2 + 3),
    ])
    return -mu / rn**3 * np.asarray(r) - dphi2 - dphi3


@pytest.mark.parametrize("case", list(J_CASES))
def test_acceleration_equals_paper_component_formulas(case):
    J2, J3 = J_CASES[case]
    r = _random_points(np.random.default_rng(3), 50)
    got = acceleration(r, MU, RB, J2, J3)
    want = np.array([_paper_acceleration(p, MU, RB, J2, J3) for p in r])
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)
    # the zonal parts separately (so a J3 typo is not hidden by the two-body term)
    two_body = -MU * r / np.linalg.norm(r, axis=-1, keepdims=True) ** 3
    assert _rel_err(got - two_body, want - two_body).max() < 1e-11


def test_potential_matches_paper_expression():
    r = _random_points(np.random.default_rng(4), 30)
    J2, J3 = VESTA.J2, VESTA.J3
    rn = np.linalg.norm(r, axis=-1)
    c = r[:, 2] / rn  # cos(phi), phi the polar angle
    P2 = 0.5 * (3 * c**2 - 1)  # Legendre P2, P3
    P3 = 0.5 * (5 * c**3 - 3 * c)
    want = -MU / rn + MU / rn * (J2 * (RB / rn) ** 2 * P2 + J3 * (RB / rn) ** 3 * P3)
    np.testing.assert_allclose(potential(r, MU, RB, J2, J3), want, rtol=1e-14)


def test_batching_over_leading_axes_equals_loop():
    rng = np.random.default_rng(5)
    r = _random_points(rng, 20).reshape(4, 5, 3)
    J2 = rng.uniform(1e-3, 0.05, (4, 1))  # broadcasts against (4, 5)
    J3 = rng.uniform(-5e-3, 0.0, (5,))
    acc, pot = acceleration(r, MU, RB, J2, J3), potential(r, MU, RB, J2, J3)
    assert acc.shape == (4, 5, 3) and pot.shape == (4, 5)
    v = rng.normal(0, 0.2, (4, 5, 3))
    x = np.concatenate([r * 1.2, v], axis=-1)
    moved = propagate(x, 60.0, MU, RB, J2, J3)
    assert moved.shape == (4, 5, 6)
    for i in range(4):
        for j in range(5):
            np.testing.assert_allclose(acc[i, j], acceleration(r[i, j], MU, RB, J2[i, 0], J3[j]), rtol=1e-15)
            np.testing.assert_allclose(pot[i, j], potential(r[i, j], MU, RB, J2[i, 0], J3[j]), rtol=1e-15)
            np.testing.assert_allclose(moved[i, j], propagate(x[i, j], 60.0, MU, RB, J2[i, 0], J3[j]),
                                       rtol=1e-13, atol=1e-13)


# --- process noise ---------------------------------------------------------------

def test_process_noise_blocks_and_values():
    dt, q = 231.778, 1e-24
    Q = process_noise(dt, q)
    assert Q.shape == (12, 12)
    np.testing.assert_array_equal(Q, Q.T)
    I3 = np.eye(3)
    Qb = q * np.block([[dt**3 / 3 * I3, dt**2 / 2 * I3], [dt**2 / 2 * I3, dt * I3]])
    np.testing.assert_allclose(Q[:6, :6], Qb, rtol=1e-15)
    np.testing.assert_allclose(Q[6:, 6:], Qb, rtol=1e-15)
    np.testing.assert_array_equal(Q[:6, 6:], 0.0)  # the two spacecraft are independent
    assert Q[0, 0] == pytest.approx(q * dt**3 / 3, rel=1e-15)
    assert Q[0, 3] == pytest.approx(q * dt**2 / 2, rel=1e-15)
    assert Q[3, 3] == pytest.approx(q * dt, rel=1e-15)
    assert Q[0, 1] == 0.0 and Q[0, 4] == 0.0  # no cross-axis coupling
    # PSD: each 2x2 axis block has det = q^2 dt^4 (1/3 - 1/4) > 0
    w = np.linalg.eigvalsh(Q / q)
    assert w.min() > 0
    assert process_noise(dt, q, n_spacecraft=1).shape == (6, 6)


def test_process_noise_is_the_integral_of_white_acceleration():
    """Q = int_0^dt Phi(s) G G^T Phi(s)^T ds for r'' = w, by quadrature (1 axis)."""
    dt, q = 100.0, 2.0
    s = np.linspace(0.0, dt, 20001)
    g = np.stack([dt - s, np.ones_like(s)])  # Phi(dt - s) [0, 1]^T
    integrand = q * g[:, None, :] * g[None, :, :]
    Qq = np.trapezoid(integrand, s, axis=-1)
    Q = process_noise(dt, q, n_spacecraft=1)
    np.testing.assert_allclose(Q[np.ix_([0, 3], [0, 3])], Qq, rtol=1e-7)


# --- propagator accuracy ---------------------------------------------------------

def _scipy_step(x, dt, mu, R, J2, J3, tol=1e-12):
    def rhs(_t, y):
        return np.concatenate([y[3:], acceleration(y[:3], mu, R, J2, J3)])

    return solve_ivp(rhs, (0.0, dt), x, method="DOP853", rtol=tol, atol=tol).y[:, -1]


# Measured max per-step position error of RKN8 (1 step of the filter dt) against SciPy's
# DOP853 (rtol = atol = 1e-12), nu0 = (0, 180) deg, over the preset's full duration:
#   vesta-j2   dt 231.8 s: 4.6e-9 km  (RK4 x 10 substeps: 1.7e-7 km)
#   ceres-j2   dt 344.4 s: 6.2e-9 km  (RK4 x 10 substeps: 3.1e-7 km)
#   vesta-j2j3 dt 231.8 s: 5.1e-9 km  (RK4 x 10 substeps: 1.8e-7 km)
# The error is RKN8's own truncation at periapsis (SciPy at rtol 1e-14 gives the same).
# Range noise sigma is 3.16e-3 km, so the bound 1e-5 sigma = 3.2e-8 km.
@pytest.mark.parametrize("name", ["vesta-j2", "ceres-j2", "vesta-j2j3"])
def test_rkn8_per_step_error_against_scipy_dop853(name):
    s = get_preset(name)
    b, J, dt = s.body, s.true_coefficients(), s.dt
    x0 = initial_true_state(s, [0.0, 180.0]).reshape(2, 6)  # sc1 starts at periapsis
    sigma_rho = np.sqrt(s.measurement_noise.range_variance)
    err8, err4, radii = [], [], []
    for sc in range(2):
        x = x0[sc]
        for _ in range(s.steps):
            ref = _scipy_step(x, dt, b.mu, b.radius, J["J2"], J["J3"])
            x8 = propagate(x, dt, b.mu, b.radius, J["J2"], J["J3"], s.propagator_substeps)
            x4 = propagate_rk4(x, dt, b.mu, b.radius, J["J2"], J["J3"], substeps=10)
            err8.append(np.linalg.norm(x8[:3] - ref[:3]))
            err4.append(np.linalg.norm(x4[:3] - ref[:3]))
            radii.append(np.linalg.norm(x[:3]))
            x = ref
    err8, err4 = np.array(err8), np.array(err4)
    periapsis = s.orbits[0].a * (1 - s.orbits[0].e)
    assert min(radii) < 1.01 * periapsis  # the arc includes periapsis passes
    worst = err8.max()
    assert worst < 1e-8, f"{name}: max per-step RKN8 position error {worst:.3g} km"
    assert worst < 1e-5 * sigma_rho, f"{name}: {worst:.3g} km vs 1e-5 sigma_rho = {1e-5 * sigma_rho:.3g} km"
    # at least as accurate as the FilterPy-style RK4 with 10 substeps, step by step
    # (1e-11 km floor: both can sit at the reference's own round-off near apoapsis)
    assert np.all(err8 <= np.maximum(err4, 1e-11)), f"{name}: RKN8 worse than RK4 on some step"
    assert worst < err4.max() / 10


def test_rkn8_convergence_order_is_eight():
    """Halving the step divides the global error over one period by ~2^8.

    Paper Vesta orbit (e = 0.2857, J2 + J3), one period with N = 64 and 128 steps against
    N = 1024. Measured: errors 4.3e-8 and 1.8e-10 km, ratio 244 (order 7.93). At
    N = 256 the error (2e-11 km) is at the round-off floor, so it is not used.
    """
    a, e = 388.889, 0.2857
    T = orbital_period(MU, a)
    x0 = elements_to_cartesian(MU, a, e, 45.0, 0.0, 0.0, 0.0)

    def run(n, substeps=1):
        x = x0
        for _ in range(n):
            x = propagate(x, T / n, MU, RB, VESTA.J2, VESTA.J3, substeps)
        return x

    ref = run(128, substeps=8)
    e64, e128 = (np.linalg.norm(run(n)[:3] - ref[:3]) for n in (64, 128))
    order = np.log2(e64 / e128)
    assert 7.5 < order < 8.5, f"observed order {order:.2f} (errors {e64:.3g}, {e128:.3g} km)"


def test_substeps_equal_repeated_steps():
    x = elements_to_cartesian(MU, 388.889, 0.2857, 45.0, 0.0, 0.0, 10.0)
    once = propagate(x, 300.0, MU, RB, VESTA.J2, VESTA.J3, substeps=3)
    rep = x
    for _ in range(3):
        rep = propagate(rep, 100.0, MU, RB, VESTA.J2, VESTA.J3)
    np.testing.assert_allclose(once, rep, rtol=1e-13, atol=1e-14)
    # and backwards in time returns to the start
    back = propagate(once, -300.0, MU, RB, VESTA.J2, VESTA.J3, substeps=3)
    np.testing.assert_allclose(back, x, rtol=0, atol=1e-9)


# --- physics tier ----------------------------------------------------------------

def _mean_node_rate(body, a, e, i_deg, n_orbits=20, per_orbit=100):
    """Least-squares slope of the osculating RAAN (rad/s) over n_orbits (J2 only)."""
    T = orbital_period(body.mu, a)
    dt = T / per_orbit
    x = elements_to_cartesian(body.mu, a, e, i_deg, 30.0, 40.0, 0.0)
    xs = [x]
    for _ in range(n_orbits * per_orbit):
        x = propagate(x, dt, body.mu, body.radius, body.J2, 0.0)
        xs.append(x)
    xs = np.array(xs)
    h = np.cross(xs[:, :3], xs[:, 3:])
    raan = np.unwrap(np.arctan2(h[:, 0], -h[:, 1]))
    t = dt * np.arange(len(xs))
    return np.polyfit(t, raan, 1)[0]


# Measured relative deviation from the first-order rate: 0.18% (Ceres, a = 1500 km),
# 1.4% (paper Ceres orbit), 4.8% (paper Vesta orbit, J2 (R/p)^2 = 0.017: the
# second-order J2^2 terms are a few percent there). Retrograde i = 135 deg reverses sign.
@pytest.mark.parametrize("body,a,e,i,tol", [
    (CERES, 1500.0, 0.05, 50.0, 0.01),
    (CERES, 777.778, 0.2857, 45.0, 0.03),
    (VESTA, 388.889, 0.2857, 135.0, 0.07),
])
def test_j2_secular_nodal_regression(body, a, e, i, tol):
    rate = _mean_node_rate(body, a, e, i)
    n = 2 * np.pi / orbital_period(body.mu, a)
    p = a * (1 - e**2)
    theory = -1.5 * n * body.J2 * (body.radius / p) ** 2 * np.cos(np.radians(i))
    assert np.sign(rate) == np.sign(theory)
    assert abs(rate / theory - 1) < tol, f"node rate {rate:.4g} vs theory {theory:.4g} rad/s"


# Measured max relative energy drift over 2 periods, dt = T/50 (the presets' step):
# Vesta 1.4e-10, Ceres 9.2e-11.
@pytest.mark.parametrize("body,a", [(VESTA, 388.889), (CERES, 777.778)])
def test_energy_conserved_over_two_periods(body, a):
    T = orbital_period(body.mu, a)
    x = elements_to_cartesian(body.mu, np.array([a, a]), 0.2857, [45.0, 135.0], [0.0, 45.0], 0.0, [0.0, 123.0])

    def energy(y):
        return 0.5 * np.sum(y[..., 3:] ** 2, -1) + potential(y[..., :3], body.mu, body.radius, body.J2, body.J3)

    def kepler_energy(y):
        return 0.5 * np.sum(y[..., 3:] ** 2, -1) - body.mu / np.linalg.norm(y[..., :3], axis=-1)

    E0, K0, drift, kepler_drift = energy(x), kepler_energy(x), 0.0, 0.0
    for _ in range(100):
        x = propagate(x, T / 50, body.mu, body.radius, body.J2, body.J3)
        drift = max(drift, np.max(np.abs(energy(x) / E0 - 1)))
        kepler_drift = max(kepler_drift, np.max(np.abs(kepler_energy(x) / K0 - 1)))
    assert drift < 3e-10, f"relative energy drift {drift:.3g}"
    # the check is sensitive: the two-body energy alone varies by orders of magnitude more
    assert kepler_drift > 1e-4


# --- the rotating, triaxial body: C22, S22 and the spin (issue 12) ------------------

# Illustrative degree-2 tesseral values of Vesta's size (C22 ~ J2 / 10), unnormalised
C22, S22 = 3.0e-3, 5.0e-4
OMEGA = 2 * np.pi / (5.342 * 3600.0)  # rad/s, Vesta's spin


def test_tesseral_acceleration_is_minus_gradient_of_potential():
    """The C22/S22 part alone against the 5-point gradient of its potential (body frame)."""
    r = _random_points(np.random.default_rng(11), 200)

    def part(p, c22, s22):
        return potential(p, MU, RB, 0.0, 0.0, c22, s22) + MU / np.linalg.norm(p, axis=-1)

    for c22, s22 in ((C22, 0.0), (0.0, S22), (C22, S22)):
        a = acceleration(r, MU, RB, 0.0, 0.0, c22, s22) + MU * r / np.linalg.norm(r, axis=-1, keepdims=True) ** 3
        err = _rel_err(a, -_num_gradient(lambda p: part(p, c22, s22), r))
        assert err.max() < 1e-7, f"tesseral gradient mismatch {err.max():.2e} (C22 {c22}, S22 {s22})"
    # and a swapped sign of S22 in the acceleration is caught
    wrong = acceleration(r, MU, RB, 0.0, 0.0, C22, -S22) + MU * r / np.linalg.norm(r, axis=-1, keepdims=True) ** 3
    assert _rel_err(wrong, -_num_gradient(lambda p: part(p, C22, S22), r)).max() > 1e-2


def test_tesseral_potential_is_the_spherical_harmonic_term():
    """Phi_22 = -mu/r (R/r)^2 3 cos^2(lat) (C22 cos 2 lon + S22 sin 2 lon), in spherical coordinates."""
    r = _random_points(np.random.default_rng(12), 30)
    rn = np.linalg.norm(r, axis=-1)
    lat, lon = np.arcsin(r[:, 2] / rn), np.arctan2(r[:, 1], r[:, 0])
    want = -MU / rn - MU / rn * (RB / rn) ** 2 * 3 * np.cos(lat) ** 2 * (C22 * np.cos(2 * lon) + S22 * np.sin(2 * lon))
    np.testing.assert_allclose(potential(r, MU, RB, 0.0, 0.0, C22, S22), want, rtol=1e-14)


def _pyshtools_acceleration(pysh, r, mu, R, J2, J3, c22, s22):
    """Body-fixed Cartesian acceleration (km/s^2) from pyshtools' own field synthesis.

    The unnormalised coefficients are handed to pyshtools' converter (not ours), and
    MakeGravGridPoint (SI units) gives the (r, theta, phi) components of grad V.
    """
    cilm = np.zeros((2, 4, 4))
    cilm[0, 0, 0], cilm[0, 2, 0], cilm[0, 3, 0], cilm[0, 2, 2], cilm[1, 2, 2] = 1.0, -J2, -J3, c22, s22
    c4 = pysh.shio.convert(cilm, normalization_in="unnorm", normalization_out="4pi", csphase_in=1, csphase_out=1)
    out = []
    for p in r:
        rn = np.linalg.norm(p)
        th, ph = np.arccos(p[2] / rn), np.arctan2(p[1], p[0])
        g = pysh.gravmag.MakeGravGridPoint(c4, mu * 1e9, R * 1e3, rn * 1e3, 90.0 - np.degrees(th), np.degrees(ph))
        e_r = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
        e_t = np.array([np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph), -np.sin(th)])
        e_p = np.array([-np.sin(ph), np.cos(ph), 0.0])
        out.append((g[0] * e_r + g[1] * e_t + g[2] * e_p) / 1e3)
    return np.array(out)


# Measured over 100 points at 1.05..3 R: 7e-16 of the total field, 1.1e-13 of the J2/J3/C22/S22 part.
def test_acceleration_against_pyshtools():
    """An independent spherical-harmonic code (pyshtools) agrees on the whole degree-3 field."""
    pysh = pytest.importorskip("pyshtools")
    r = _random_points(np.random.default_rng(13), 100)
    want = _pyshtools_acceleration(pysh, r, MU, RB, VESTA.J2, VESTA.J3, C22, S22)
    got = acceleration(r, MU, RB, VESTA.J2, VESTA.J3, C22, S22)
    assert _rel_err(got, want).max() < 1e-14
    two_body = -MU * r / np.linalg.norm(r, axis=-1, keepdims=True) ** 3
    part = _rel_err(got - two_body, want - two_body)
    assert part.max() < 1e-11, f"non-central part differs from pyshtools by {part.max():.2e}"
    # the comparison can fail: without the tesseral terms the difference is of order C22 / J2
    assert _rel_err(acceleration(r, MU, RB, VESTA.J2, VESTA.J3) - two_body, want - two_body).max() > 1e-2


def test_zonal_field_ignores_the_rotation_bit_for_bit():
    """With C22 = S22 = 0 the spin, W0 and the start time cannot change a propagation."""
    x = elements_to_cartesian(MU, 388.889, 0.2857, 45.0, 0.0, 0.0, 10.0)
    base = propagate(x, 231.8, MU, RB, VESTA.J2, VESTA.J3, 2)
    again = propagate(x, 231.8, MU, RB, VESTA.J2, VESTA.J3, 2, t=5000.0, omega=OMEGA, W0=1.0)
    np.testing.assert_array_equal(base, again)


def _rotating_scipy_step(x, t, dt, J2, J3, c22, s22, omega, W0, tol=1e-12):
    """One step of the inertial equations with the field turning, by SciPy's adaptive DOP853."""
    from liaison.dynamics import inertial_acceleration

    def rhs(tt, y):
        return np.concatenate([y[3:], inertial_acceleration(y[:3], tt, MU, RB, J2, J3, c22, s22, omega, W0)])

    return solve_ivp(rhs, (t, t + dt), x, method="DOP853", rtol=tol, atol=tol).y[:, -1]


# Measured (vesta-mismatch orbits and field, both spacecraft, 2 substeps, the first 100
# steps, nu0 = (0, 180) deg): max per-step position error 1.2e-10 km (the zonal presets:
# 3.5e-11..8.8e-11 km, docs/method.md); ignoring the start time costs 0.15 km on step 50.
def test_rotating_rkn8_per_step_error_against_scipy_dop853():
    s = get_preset("vesta-mismatch")
    b, F, dt = s.body, s.true_field(), s.dt
    x0 = initial_true_state(s, [0.0, 180.0]).reshape(2, 6)
    err = []
    for sc in range(2):
        x = x0[sc]
        for k in range(100):
            t = k * dt
            ref = _rotating_scipy_step(x, t, dt, F["J2"], F["J3"], F["C22"], F["S22"], b.omega, b.W0)
            x8 = propagate(x, dt, b.mu, b.radius, F["J2"], F["J3"], s.propagator_substeps, C22=F["C22"],
                           S22=F["S22"], t=t, omega=b.omega, W0=b.W0)
            err.append(np.linalg.norm(x8[:3] - ref[:3]))
            x = ref
    assert max(err) < 1e-9, f"max per-step RKN8 position error {max(err):.3g} km"
    # the test can fail: a propagator that ignores the start time t (the field frozen at
    # its t0 orientation) is off by far more on a later step
    x = x0[0]
    t = 50 * dt
    ref = _rotating_scipy_step(x, t, dt, F["J2"], F["J3"], F["C22"], F["S22"], b.omega, b.W0)
    frozen = propagate(x, dt, b.mu, b.radius, F["J2"], F["J3"], 2, C22=F["C22"], S22=F["S22"], t=0.0,
                       omega=b.omega, W0=b.W0)
    assert np.linalg.norm(frozen[:3] - ref[:3]) > 1e3 * max(err)


def test_rotating_field_conserves_the_jacobi_integral():
    """In a field turning at a constant rate, E - omega . (r x v) is conserved (inertial r, v).

    Measured over 2 periods of the paper's Vesta orbit (dt = T/50, 2 substeps): relative
    drift 6.4e-13, while the energy alone, which the turning field does not conserve,
    varies by 2.2e-2. A propagator turning the field the wrong way drifts by 1.5e-2.
    """
    from liaison.dynamics import rotation_angle

    T = orbital_period(MU, 388.889)
    W0 = 0.4
    dt = T / 50

    def body_potential(y, t):
        th = rotation_angle(t, OMEGA, W0)
        c, s = np.cos(th), np.sin(th)
        rb = np.array([c * y[0] + s * y[1], -s * y[0] + c * y[1], y[2]])
        return potential(rb, MU, RB, VESTA.J2, VESTA.J3, C22, S22)

    def jacobi(y, t):
        energy = 0.5 * y[3:] @ y[3:] + body_potential(y, t)
        return energy - OMEGA * (y[0] * y[4] - y[1] * y[3]), energy

    def drifts(spin):
        x = elements_to_cartesian(MU, 388.889, 0.2857, 45.0, 0.0, 0.0, 30.0)
        J0, E0 = jacobi(x, 0.0)
        drift, e_range = 0.0, 0.0
        for k in range(100):
            x = propagate(x, dt, MU, RB, VESTA.J2, VESTA.J3, 2, C22=C22, S22=S22, t=k * dt, omega=spin, W0=W0)
            Jk, Ek = jacobi(x, (k + 1) * dt)
            drift, e_range = max(drift, abs(Jk / J0 - 1)), max(e_range, abs(Ek / E0 - 1))
        return drift, e_range

    drift, e_range = drifts(OMEGA)
    assert drift < 1e-10, f"Jacobi integral drift {drift:.3g}"
    assert e_range > 1e6 * drift  # the check is sensitive: the energy itself is not conserved
    assert drifts(-OMEGA)[0] > 1e3 * drift  # and it sees the direction of the spin
