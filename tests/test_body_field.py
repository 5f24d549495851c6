"""liaison.fields for a degree-N field (issue 29, item 5): the maps of the body page.

The per-degree accelerations against independent sums (the degree-3 closed form of
liaison.dynamics, and their own total), the degree-3 zonal maps against today's
``field_maps``, the Kaula draw and the spectrum, and the refusals.
"""

import json
import math

import numpy as np
import pytest

from liaison import gravity, gravity_data
from liaison.bodies import VESTA
from liaison.dynamics import acceleration
from liaison.fields import (MAP_BUDGET, degree_accelerations, degree_spectrum, degree_terms, field_maps,
                            field_maps_sh, grid_points, kaula_field)

V20 = gravity_data.VESTA20H


def _arr(maps, key=None, sub=None):
    rows = maps[key] if sub is None else maps[key][sub]
    return np.array([[np.nan if v is None else v for v in row] for row in rows], float)


def _outside(n=400, seed=3, radius=V20.radius):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(1.0, 3.0, (n, 1)) * radius


@pytest.fixture(scope="module")
def vesta8():
    return field_maps_sh(V20.mu, V20.radius, V20.C, V20.S, plane="xz", n=41, exaggeration=20.0, split_degree=4)


def test_degree_terms_sum_to_the_noncentral_part_and_the_whole():
    r = _outside()
    a_c, a_nc, terms = degree_accelerations(r, V20.mu, V20.radius, V20.C, V20.S, split_degree=4)
    assert [t[0] for t in terms] == ["2", "3", "4", "rest"] and terms[-1][1:3] == (5, 8)  # VESTA20H has no degree 1
    total = sum(a for *_, a in terms)
    assert np.max(np.abs(total - a_nc)) <= 1e-13 * np.max(np.abs(a_nc))
    whole = gravity.acceleration_sh_numpy(r, V20.mu, V20.radius, V20.C, V20.S)
    assert np.max(np.abs(a_c + a_nc - whole)) <= 1e-14 * np.max(np.abs(whole))
    np.testing.assert_allclose(a_c, -V20.mu * r / np.linalg.norm(r, axis=1, keepdims=True) ** 3, rtol=1e-14)


def test_degree_two_term_equals_the_closed_form():
    """The degree-2 term of a field with J2, C22 and S22 is liaison.dynamics' closed form
    (unnormalised J2, C22, S22) minus its two-body part: an independent sum."""
    J2, C22, S22 = 0.07, 2.7e-3, -1.1e-3
    C, S = gravity.zonal_tesseral_field(J2=J2, C22=C22, S22=S22)
    r = _outside(radius=VESTA.radius)
    _, _, terms = degree_accelerations(r, VESTA.mu, VESTA.radius, C, S)
    assert [t[0] for t in terms] == ["2"]
    closed = acceleration(r, VESTA.mu, VESTA.radius, J2, 0.0, C22, S22) - acceleration(r, VESTA.mu, VESTA.radius,
                                                                                        0.0, 0.0)
    assert np.max(np.abs(terms[0][3] - closed)) <= 1e-12 * np.max(np.abs(closed))


def test_degree_three_zonal_maps_equal_todays(tmp_path):
    """J2 and J3 only: degree 2 is J2 and degree 3 is J3, so the maps are field_maps'."""
    old = field_maps(VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3, plane="xz", n=31, exaggeration=50.0)
    C, S = gravity.zonal_tesseral_field(J2=VESTA.J2, J3=VESTA.J3)
    new = field_maps_sh(VESTA.mu, VESTA.radius, C, S, plane="xz", n=31, exaggeration=50.0)
    assert [t["key"] for t in new["terms"]] == ["2", "3"]
    for a, b in (("g_total", "g_total"), ("alpha_two_body", "alpha_two_body"), (("alpha", "2"), "alpha_J2"),
                 (("alpha", "3"), "alpha_J3"), (("g_terms", "2"), "g_J2"), (("g_terms", "3"), "g_J3")):
        got = _arr(new, *a) if isinstance(a, tuple) else _arr(new, a)
        want = _arr(old, b)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        ok = ~np.isnan(want)
        np.testing.assert_allclose(got[ok], want[ok], rtol=2e-12, atol=1e-14 * np.nanmax(np.abs(want)))


def test_vesta20h_maps(vesta8):
    json.dumps(vesta8, allow_nan=False)
    assert vesta8["degree"] == 8 and vesta8["radius"] == V20.radius
    assert [t["label"] for t in vesta8["terms"]] == ["degree 2", "degree 3", "degree 4", "degrees 5-8"]
    total = _arr(vesta8, "alpha_two_body") + sum(_arr(vesta8, "alpha", k) for k in vesta8["alpha"])
    ok = ~np.isnan(total)
    a1, a2 = np.array(vesta8["axis1"]), np.array(vesta8["axis2"])
    np.testing.assert_array_equal(~ok, np.hypot(a1[None, :], a2[:, None]) < V20.radius)
    np.testing.assert_allclose(total[ok], 1.0, atol=1e-12)
    a2m, rest = _arr(vesta8, "alpha", "2")[ok], _arr(vesta8, "alpha", "rest")[ok]
    assert 0.01 < a2m.max() < 0.2 and 0 < rest.max() < a2m.max()  # Vesta's degree 2 leads, percent level
    # the noncentral magnitude and the exaggerated total at one grid point, from acceleration_sh directly
    j, i = 20, 40  # on the +x edge of the xz plane, 3 radii
    r = np.array([[a1[i], 0.0, a2[j]]])
    Cn = V20.C.copy()
    Cn[0, 0] = 0.0
    a_nc = gravity.acceleration_sh(r, V20.mu, V20.radius, Cn, V20.S)[0]
    a_c = -V20.mu * r[0] / np.linalg.norm(r[0]) ** 3
    assert math.isclose(vesta8["g_noncentral"][j][i], np.linalg.norm(a_nc), rel_tol=1e-13)
    assert math.isclose(vesta8["g_total"][j][i], np.linalg.norm(a_c + 20.0 * a_nc), rel_tol=1e-13)
    assert vesta8["max"]["g_noncentral_over_central"] > np.linalg.norm(a_nc) / np.linalg.norm(a_c)


def test_the_turned_body_moves_the_maps():
    """At W = 90 deg the xy-plane map is the W = 0 map turned by a quarter: grid point (x, y)
    sees the body-fixed point (y, -x)."""
    base = field_maps_sh(V20.mu, V20.radius, V20.C, V20.S, plane="xy", n=21)
    turned = field_maps_sh(V20.mu, V20.radius, V20.C, V20.S, plane="xy", n=21, angle_deg=90.0)
    g0, g90 = _arr(base, "g_noncentral"), _arr(turned, "g_noncentral")
    # g90[j, i] at (x_i, y_j) = g0 at body point (y_j, -x_i) = g0[n-1-i, j]: a clockwise quarter turn
    np.testing.assert_allclose(g90, np.rot90(g0, k=-1), rtol=1e-12)
    assert not np.allclose(g0, g90, equal_nan=True)


def test_kaula_draw_and_spectrum():
    C, S = kaula_field(1e-2, 60, seed=4)
    C2, S2 = kaula_field(1e-2, 60, seed=4)
    np.testing.assert_array_equal(C, C2)
    assert C[0, 0] == 1.0 and not C[1].any() and not S[1].any() and not S[:, 0].any() and not np.triu(C, 1).any()
    gravity._field_arrays(C, S)  # a valid table
    spec = degree_spectrum(C, S)
    assert spec["degrees"] == list(range(1, 61)) and spec["rms"][0] == 0.0
    n = np.arange(20, 61)
    rms = np.array(spec["rms"])[n - 1]
    ratio = rms / (1e-2 / n**2)  # 2n + 1 draws per degree: each within a few 1/sqrt(2n) of 1
    assert np.all(np.abs(ratio - 1.0) < 0.35) and abs(np.median(ratio) - 1.0) < 0.1
    np.testing.assert_allclose(spec["power"][1], np.sum(C[2] ** 2 + S[2] ** 2))
    assert not np.array_equal(kaula_field(1e-2, 60, seed=5)[0], C)


def test_degree_terms_only_nonzero_degrees():
    C, S = np.zeros((6, 6)), np.zeros((6, 6))
    C[0, 0], C[2, 0], C[5, 3] = 1.0, -0.01, 1e-4
    assert degree_terms(C, S, 3) == [("2", 2, 2), ("rest", 4, 5)]
    assert degree_terms(C, S, 12) == [("2", 2, 2), ("5", 5, 5)]


@pytest.mark.parametrize("kw, words", [
    ({"C": np.full((3, 3), np.nan)}, "C"),
    ({"S": np.zeros((4, 4))}, "S"),  # shape differs from C's (3, 3)
    ({"C": np.zeros((3, 4))}, "C"),
    ({"C": np.eye(202), "S": np.zeros((202, 202))}, "degree 201"),
    ({"split_degree": 0}, "split_degree"),
    ({"split_degree": 13}, "split_degree"),
    ({"n": 5}, "n must"),
    ({"plane": "xw"}, "plane"),
    ({"extent_radii": 1.0}, "extent_radii"),
    ({"mu": float("nan")}, "mu"),
])
def test_refusals_name_the_argument(kw, words):
    args = {"mu": VESTA.mu, "radius": VESTA.radius, "C": np.diag([1.0, 0.0, 0.0]), "S": np.zeros((3, 3)), "n": 11}
    args.update(kw)
    with pytest.raises(ValueError, match=words):
        field_maps_sh(**args)


def test_grid_budget_refuses_naming_n():
    C, S = kaula_field(1e-3, 200, 0)
    with pytest.raises(ValueError, match=r"n must be at most 101 at degree 200"):
        field_maps_sh(VESTA.mu, VESTA.radius, C, S, n=201)
    assert 101 * 101 * 202 * 202 == MAP_BUDGET


@pytest.mark.parametrize("bad, words", [({"K": -1.0}, "K"), ({"degree": 1}, "degree"), ({"degree": 201}, "degree"),
                                        ({"seed": -1}, "seed"), ({"K": float("inf")}, "K")])
def test_kaula_refusals(bad, words):
    args = {"K": 1e-3, "degree": 8, "seed": 0, **bad}
    with pytest.raises(ValueError, match=words):
        kaula_field(**args)
