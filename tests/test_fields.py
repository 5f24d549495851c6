"""Tests of liaison.fields: the paper's Figures 1 and 2 as data."""

import json
import math

import numpy as np
import pytest

from liaison.bodies import CERES, VESTA
from liaison.fields import field_maps


def _arr(maps, key):
    """Map as a float array with NaN where masked (test side only)."""
    return np.array([[np.nan if v is None else v for v in row] for row in maps[key]], float)


@pytest.fixture(scope="module")
def vesta_xz():
    return field_maps(VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3, plane="xz", n=41)


def test_json_ready_and_shapes(vesta_xz):
    text = json.dumps(vesta_xz, allow_nan=False)  # no NaN anywhere
    assert "NaN" not in text
    assert vesta_xz["plane"] == "xz" and vesta_xz["radius"] == VESTA.radius
    assert len(vesta_xz["axis1"]) == len(vesta_xz["axis2"]) == 41
    assert math.isclose(vesta_xz["axis1"][-1], 3.0 * VESTA.radius)
    for key in ("g_total", "g_J2", "g_J3", "alpha_two_body", "alpha_J2", "alpha_J3"):
        assert len(vesta_xz[key]) == 41 and all(len(row) == 41 for row in vesta_xz[key])


def test_alpha_shares_sum_to_one(vesta_xz):
    total = sum(_arr(vesta_xz, k) for k in ("alpha_two_body", "alpha_J2", "alpha_J3"))
    ok = ~np.isnan(total)
    assert ok.sum() > 0.5 * total.size
    np.testing.assert_allclose(total[ok], 1.0, rtol=0, atol=1e-12)
    a2 = _arr(vesta_xz, "alpha_J2")[ok]
    assert np.all((a2 >= 0) & (a2 < 0.2)) and a2.max() > 0.01  # Vesta's J2 share: percent level


def test_masked_inside_the_body(vesta_xz):
    a1 = np.array(vesta_xz["axis1"])
    a2 = np.array(vesta_xz["axis2"])
    dist = np.hypot(a1[None, :], a2[:, None])
    for key in ("g_total", "g_J2", "alpha_J2"):
        masked = np.array([[v is None for v in row] for row in vesta_xz[key]])
        np.testing.assert_array_equal(masked, dist < VESTA.radius)


def test_alpha_j2_linear_in_small_j2():
    base = field_maps(CERES.mu, CERES.radius, 1e-5, 0.0, n=21)
    double = field_maps(CERES.mu, CERES.radius, 2e-5, 0.0, n=21)
    a, b = _arr(base, "alpha_J2"), _arr(double, "alpha_J2")
    ok = ~np.isnan(a) & (a > 0)
    np.testing.assert_allclose(b[ok] / a[ok], 2.0, rtol=1e-4)
    assert np.nanmax(_arr(base, "alpha_J3")) == 0.0


def test_equatorial_plane_symmetry():
    m = field_maps(VESTA.mu, VESTA.radius, VESTA.J2, 0.0, plane="xz", n=31, exaggeration=20.0)
    for key in ("g_total", "g_J2", "alpha_J2"):
        arr = _arr(m, key)  # rows are z: mirror z -> -z and x -> -x
        np.testing.assert_allclose(arr, arr[::-1, :], rtol=1e-12, equal_nan=True)
        np.testing.assert_allclose(arr, arr[:, ::-1], rtol=1e-12, equal_nan=True)
    # J3 is odd in z: |a_J3| is symmetric but the total field is not
    m3 = field_maps(VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3, plane="xz", n=31, exaggeration=20.0)
    g3 = _arr(m3, "g_J3")
    np.testing.assert_allclose(g3, g3[::-1, :], rtol=1e-12, equal_nan=True)
    gt = _arr(m3, "g_total")
    assert np.nanmax(np.abs(gt - gt[::-1, :])) > 0
    # the equatorial plane xy is rotationally symmetric: |a| depends on distance only
    eq = field_maps(VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3, plane="xy", n=31)
    g = _arr(eq, "g_total")
    np.testing.assert_allclose(g, g.T, rtol=1e-12, equal_nan=True)


def test_j2_field_at_pole_matches_analytic():
    n = 41
    m = field_maps(VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3, plane="xz", n=n)
    i0 = n // 2
    assert m["axis1"][i0] == 0.0
    for j in (0, 5, n - 3):
        z = m["axis2"][j]
        expected = 3.0 * VESTA.J2 * VESTA.mu * VESTA.radius**2 / z**4  # |dPhi_J2/dz| on the axis
        assert math.isclose(m["g_J2"][j][i0], expected, rel_tol=1e-10)
        # J3 on the axis: Phi_J3 = J3 mu R^3 / z^4 (z > 0), so |a_J3| = 4 |J3| mu R^3 / r^5
        assert math.isclose(m["g_J3"][j][i0], 4.0 * abs(VESTA.J3) * VESTA.mu * VESTA.radius**3 / abs(z)**5,
                            rel_tol=1e-10)


def test_exaggeration_only_affects_total():
    a = field_maps(CERES.mu, CERES.radius, CERES.J2, CERES.J3, n=21, exaggeration=1.0)
    b = field_maps(CERES.mu, CERES.radius, CERES.J2, CERES.J3, n=21, exaggeration=50.0)
    assert a["alpha_J2"] == b["alpha_J2"] and a["g_J2"] == b["g_J2"]
    assert a["g_total"] != b["g_total"]


@pytest.mark.parametrize("kwargs, name", [
    ({"plane": "xx"}, "plane"),
    ({"n": 10}, "n"),
    ({"n": 402}, "n"),
    ({"n": 21.0}, "n"),
    ({"extent_radii": 1.0}, "extent_radii"),
    ({"extent_radii": float("nan")}, "extent_radii"),
    ({"mu": 0.0}, "mu"),
    ({"mu": float("inf")}, "mu"),
    ({"radius": -1.0}, "radius"),
    ({"J2": float("nan")}, "J2"),
    ({"J3": "x"}, "J3"),
    ({"exaggeration": -1.0}, "exaggeration"),
])
def test_validation_names_the_argument(kwargs, name):
    args = {"mu": VESTA.mu, "radius": VESTA.radius, "J2": VESTA.J2, "J3": VESTA.J3}
    args.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{name} "):
        field_maps(**args)
