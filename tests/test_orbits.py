"""Tests of liaison.orbits and liaison.bodies: elements <-> Cartesian, periods, Table 1."""

import numpy as np
import pytest

from liaison.bodies import BODIES, CERES, VESTA
from liaison.dynamics import propagate
from liaison.orbits import elements_to_cartesian, orbital_period
from liaison.catalog import get_preset


def _rv_to_elements(mu, x):
    """Independent RV2COE (Vallado Alg. 9) for non-circular, non-equatorial orbits.

    x : (6,) km, km/s -> a km, e, i, raan, argp, nu in degrees (raan/argp/nu in [0, 360)).
    """
    r, v = np.asarray(x[:3]), np.asarray(x[3:])
    rn, vn = np.linalg.norm(r), np.linalg.norm(v)
    h = np.cross(r, v)
    n = np.cross([0.0, 0.0, 1.0], h)
    e_vec = ((vn**2 - mu / rn) * r - np.dot(r, v) * v) / mu
    e = np.linalg.norm(e_vec)
    a = 1.0 / (2.0 / rn - vn**2 / mu)
    i = np.arccos(h[2] / np.linalg.norm(h))
    raan = np.arctan2(n[1], n[0])
    argp = np.arccos(np.clip(np.dot(n, e_vec) / (np.linalg.norm(n) * e), -1, 1))
    if e_vec[2] < 0:
        argp = 2 * np.pi - argp
    nu = np.arccos(np.clip(np.dot(e_vec, r) / (e * rn), -1, 1))
    if np.dot(r, v) < 0:
        nu = 2 * np.pi - nu
    deg = np.degrees([i, raan % (2 * np.pi), argp, nu])
    return a, e, *deg


def _angle_diff(a, b):
    return abs((a - b + 180.0) % 360.0 - 180.0)


def test_elements_round_trip_random():
    rng = np.random.default_rng(10)
    mu = VESTA.mu
    for _ in range(200):
        el = (rng.uniform(300, 2000), rng.uniform(0.01, 0.9), rng.uniform(5, 175),
              rng.uniform(0, 360), rng.uniform(0, 360), rng.uniform(0, 360))
        x = elements_to_cartesian(mu, *el)
        back = _rv_to_elements(mu, x)
        assert back[0] == pytest.approx(el[0], rel=1e-11)
        assert back[1] == pytest.approx(el[1], rel=1e-10, abs=1e-12)
        for got, want in zip(back[2:], el[2:]):
            assert _angle_diff(got, want) < 1e-8, (el, back)


def test_elements_to_cartesian_hand_case():
    """Equatorial circular orbit at nu = 90 deg: r along +y, v along -x, |v| = sqrt(mu/a)."""
    mu, a = 398600.4418, 7000.0
    x = elements_to_cartesian(mu, a, 0.0, 0.0, 0.0, 0.0, 90.0)
    np.testing.assert_allclose(x, [0, a, 0, -np.sqrt(mu / a), 0, 0], atol=1e-9)
    # polar orbit (i = 90), RAAN 90: node line along +y, at nu = 0 r = +a y-hat, v along +z
    x = elements_to_cartesian(mu, a, 0.0, 90.0, 90.0, 0.0, 0.0)
    np.testing.assert_allclose(x, [0, a, 0, 0, 0, np.sqrt(mu / a)], atol=1e-9)
    # periapsis radius and vis-viva speed on an eccentric orbit
    e = 0.3
    x = elements_to_cartesian(mu, a, e, 30.0, 40.0, 50.0, 0.0)
    assert np.linalg.norm(x[:3]) == pytest.approx(a * (1 - e), rel=1e-14)
    assert np.linalg.norm(x[3:]) == pytest.approx(np.sqrt(mu * (2 / (a * (1 - e)) - 1 / a)), rel=1e-14)


def test_elements_to_cartesian_broadcasts():
    rng = np.random.default_rng(11)
    nu = rng.uniform(0, 360, (3, 4))
    x = elements_to_cartesian(VESTA.mu, 388.889, 0.2857, [[45.0], [135.0], [60.0]], 10.0, 20.0, nu)
    assert x.shape == (3, 4, 6)
    incl = [45.0, 135.0, 60.0]
    for j in range(3):
        for k in range(4):
            np.testing.assert_allclose(
                x[j, k], elements_to_cartesian(VESTA.mu, 388.889, 0.2857, incl[j], 10.0, 20.0, nu[j, k]),
                rtol=1e-15, atol=1e-12)


def test_orbital_period_two_body_returns_to_start():
    mu, a = CERES.mu, 777.778
    T = orbital_period(mu, a)
    assert T == pytest.approx(2 * np.pi * np.sqrt(a**3 / mu), rel=1e-15)
    x0 = elements_to_cartesian(mu, a, 0.2857, 45.0, 0.0, 0.0, 37.0)
    x = x0
    for _ in range(200):
        x = propagate(x, T / 200, mu, CERES.radius)  # two-body only
    np.testing.assert_allclose(x[:3], x0[:3], atol=1e-8)
    # and a 1% wrong period does not return
    y = propagate(x0, 1.01 * T, mu, CERES.radius, substeps=200)
    assert np.linalg.norm(y[:3] - x0[:3]) > 1.0


def test_bodies_match_table_1():
    assert (CERES.mu, CERES.radius, CERES.J2, CERES.J3) == (62.6284, 469.7, 0.011851, -4.15241e-5)
    assert (VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3) == (17.2883, 261.385, 0.031779, -3.31055e-3)
    assert BODIES == {"ceres": CERES, "vesta": VESTA}


@pytest.mark.parametrize("name,body,a", [("ceres-j2", CERES, 777.778), ("vesta-j2", VESTA, 388.889),
                                         ("vesta-j2j3", VESTA, 388.889)])
def test_table_1_orbits_periapsis_above_surface(name, body, a):
    s = get_preset(name)
    assert s.body.radius == body.radius and s.body.mu == body.mu
    for orbit, (i, raan) in zip(s.orbits, [(45.0, 0.0), (135.0, 45.0)]):
        assert (orbit.a, orbit.e, orbit.i, orbit.raan, orbit.argp) == (a, 0.2857, i, raan, 0.0)
        rp = orbit.a * (1 - orbit.e)
        assert rp > body.radius, f"{name}: periapsis {rp:.3f} km below radius {body.radius} km"
        # the Cartesian state at periapsis has that radius (altitude: Vesta 16.4 km, Ceres 86 km)
        x = elements_to_cartesian(body.mu, orbit.a, orbit.e, orbit.i, orbit.raan, orbit.argp, 0.0)
        assert np.linalg.norm(x[:3]) == pytest.approx(rp, rel=1e-14)
