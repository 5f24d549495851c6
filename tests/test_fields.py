"""Tests of liaison.fields: the paper's Figures 1 and 2 as data."""

import json
import math

import numpy as np
import pytest

from liaison.bodies import CERES, VESTA
from liaison.dynamics import acceleration
from liaison.fields import contributions, field_maps, to_body_frame
from liaison.catalog import ILLUSTRATIVE_VESTA_C22 as C22, ILLUSTRATIVE_VESTA_S22 as S22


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
    ({"C22": float("nan")}, "C22"),
    ({"C22": True}, "C22"),
    ({"S22": "x"}, "S22"),
    ({"angle_deg": float("inf")}, "angle_deg"),
    ({"angle_deg": None}, "angle_deg"),
])
def test_validation_names_the_argument(kwargs, name):
    args = {"mu": VESTA.mu, "radius": VESTA.radius, "J2": VESTA.J2, "J3": VESTA.J3}
    args.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{name} "):
        field_maps(**args)


# --- the rotating, triaxial body: C22, S22 and the rotation angle ----------------------------

# SHA-256 of json.dumps(field_maps(...)) from the zonal engine before C22/S22 (commit 3d986ee),
# recorded on this project's machine: the defaults must leave every bit as it was.
ZONAL_CASES = [
    (VESTA, dict(plane="xz", n=41, exaggeration=50.0)),
    (VESTA, dict(plane="xy", n=31)),
    (CERES, dict(plane="yz", n=21, extent_radii=2.5)),
]


@pytest.mark.parametrize("body, kw", ZONAL_CASES)
def test_zonal_maps_ignore_the_tesseral_arguments(body, kw):
    """With C22 = S22 = 0 the maps are exactly the zonal computation, whatever the angle
    (a zonal field is symmetric about the spin axis), and carry no tesseral keys. (When the
    tesseral term was added, these cases' JSON was checked to be byte-identical to the
    earlier code's; no digest is kept here, since the last bits may differ between
    machines.)"""
    args = (body.mu, body.radius, body.J2, body.J3)
    plain = field_maps(*args, **kw)
    turned = field_maps(*args, **kw, C22=0.0, S22=0.0, angle_deg=123.0)
    assert json.dumps(turned) == json.dumps(plain)
    assert "alpha_22" not in plain and "g_22" not in plain
    axis = np.array(plain["axis1"])
    i = len(axis) - 1  # the corner point (axis[i], axis[i]) of the plane, outside the body
    point = np.array({"xz": [axis[i], 0.0, axis[i]], "xy": [axis[i], axis[i], 0.0],
                      "yz": [0.0, axis[i], axis[i]]}[kw["plane"]])
    a_j2 = body.J2 * (acceleration(point, body.mu, body.radius, 1.0, 0.0) - acceleration(point, body.mu, body.radius))
    assert _arr(plain, "g_J2")[i, i] == pytest.approx(np.linalg.norm(a_j2), rel=1e-12)


def test_tesseral_term_against_dynamics():
    rng = np.random.default_rng(12)
    u = rng.normal(size=(200, 3))
    r = u / np.linalg.norm(u, axis=-1, keepdims=True) * rng.uniform(1.05, 3.0, (200, 1)) * VESTA.radius
    a_tb, a_j2, a_j3, a_22 = contributions(r, VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3, C22, S22)
    full = acceleration(r, VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3, C22, S22)
    scale = np.linalg.norm(full, axis=-1, keepdims=True)
    np.testing.assert_allclose((a_tb + a_j2 + a_j3 + a_22) / scale, full / scale, rtol=0, atol=1e-15)
    only = acceleration(r, VESTA.mu, VESTA.radius, 0.0, 0.0, C22, S22) - acceleration(r, VESTA.mu, VESTA.radius)
    np.testing.assert_allclose(a_22, only, rtol=0, atol=1e-13 * np.abs(a_22).max())
    # linear in (C22, S22), and zero without them
    unit_c = contributions(r, VESTA.mu, VESTA.radius, 0.0, 0.0, 1.0, 0.0)[3]
    unit_s = contributions(r, VESTA.mu, VESTA.radius, 0.0, 0.0, 0.0, 1.0)[3]
    np.testing.assert_allclose(a_22, C22 * unit_c + S22 * unit_s, rtol=0, atol=1e-11 * np.abs(a_22).max())
    assert not contributions(r, VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3)[3].any()


@pytest.mark.parametrize("plane", ["xz", "xy", "yz"])
def test_maps_against_dynamics_at_an_angle(plane):
    """g_total (exaggeration 1) is |acceleration| of the whole field at the grid points turned
    into the body frame, r_b = Rz(-W) r; alpha_22 is |a_22| over the sum of the four."""
    W = 37.0
    m = field_maps(VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3, plane=plane, n=21, C22=C22, S22=S22, angle_deg=W)
    assert m["angle_deg"] == W
    a1, a2 = np.meshgrid(m["axis1"], m["axis2"])
    i1, i2 = {"xz": (0, 2), "xy": (0, 1), "yz": (1, 2)}[plane]
    r = np.zeros(a1.shape + (3,))
    r[..., i1], r[..., i2] = a1, a2
    w = math.radians(W)
    rb = np.stack([math.cos(w) * r[..., 0] + math.sin(w) * r[..., 1],
                   -math.sin(w) * r[..., 0] + math.cos(w) * r[..., 1], r[..., 2]], axis=-1)
    np.testing.assert_allclose(to_body_frame(r, W), rb, rtol=0, atol=1e-12)
    ok = np.linalg.norm(r, axis=-1) >= VESTA.radius
    g = np.linalg.norm(acceleration(rb[ok], VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3, C22, S22), axis=-1)
    np.testing.assert_allclose(_arr(m, "g_total")[ok], g, rtol=1e-13)
    g22 = np.linalg.norm(acceleration(rb[ok], VESTA.mu, VESTA.radius, 0.0, 0.0, C22, S22)
                         - acceleration(rb[ok], VESTA.mu, VESTA.radius), axis=-1)
    np.testing.assert_allclose(_arr(m, "g_22")[ok], g22, rtol=1e-11)
    total = sum(_arr(m, k) for k in ("alpha_two_body", "alpha_J2", "alpha_J3", "alpha_22"))
    np.testing.assert_allclose(total[ok], 1.0, rtol=0, atol=1e-12)
    assert np.isnan(_arr(m, "alpha_22")[~ok]).all()


def _equatorial_g(x, y, mu, R, J2, J3, C22, S22, W):
    """|a| in the equatorial plane, in closed form: with f = C22 cos 2L + S22 sin 2L at the
    body-fixed longitude L = atan2(y, x) - W, the radial part is mu/r^2 + 3/2 J2 mu R^2/r^4
    + 9 mu R^2 f/r^4, the east part 3 mu R^2 f'(L)/r^4 and the z part (J3) 3/2 J3 mu R^3/r^5."""
    r = np.hypot(x, y)
    L = np.arctan2(y, x) - math.radians(W)
    f = C22 * np.cos(2 * L) + S22 * np.sin(2 * L)
    df = 2.0 * (-C22 * np.sin(2 * L) + S22 * np.cos(2 * L))
    radial = mu / r**2 + 1.5 * J2 * mu * R**2 / r**4 + 9.0 * mu * R**2 * f / r**4
    east = 3.0 * mu * R**2 * df / r**4
    up = 1.5 * J3 * mu * R**3 / r**5
    return np.sqrt(radial**2 + east**2 + up**2)


@pytest.mark.parametrize("c22, s22, W", [(C22, 0.0, 0.0), (C22, S22, 0.0), (C22, S22, 50.0), (0.0, 0.0, 50.0)])
def test_equatorial_map_is_triaxial(c22, s22, W):
    """The x-y map has the cos 2(L - L0) pattern of a triaxial body, turned by W; without
    C22 and S22 it depends on the distance only (axially symmetric)."""
    m = field_maps(VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3, plane="xy", n=41, C22=c22, S22=s22, angle_deg=W)
    x, y = np.meshgrid(m["axis1"], m["axis2"])
    g = _arr(m, "g_total")
    ok = ~np.isnan(g)
    expected = _equatorial_g(x[ok], y[ok], VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3, c22, s22, W)
    np.testing.assert_allclose(g[ok], expected, rtol=1e-13)
    # on a ring of points at 2 R, the strongest pull is along the long axis L0 + W, the
    # weakest 90 degrees from it: (C22, S22) = A (cos 2 L0, sin 2 L0)
    lon = np.radians(np.arange(0.0, 360.0, 0.5))
    ring = _equatorial_g(2 * VESTA.radius * np.cos(lon), 2 * VESTA.radius * np.sin(lon), VESTA.mu, VESTA.radius,
                         VESTA.J2, VESTA.J3, c22, s22, W)
    if c22 == s22 == 0.0:  # the closed form is then a function of r alone; the grid's symmetries hold exactly
        for sym in (g.T, g[::-1, :], g[:, ::-1]):
            np.testing.assert_array_equal(g, sym)
        assert "alpha_22" not in m
        return
    long_axis = (math.degrees(0.5 * math.atan2(s22, c22)) + W) % 180.0
    assert abs((math.degrees(lon[np.argmax(ring)]) % 180.0) - long_axis) <= 0.5
    assert abs((math.degrees(lon[np.argmin(ring)]) % 180.0) - (long_axis + 90.0) % 180.0) <= 0.5


def test_turning_the_body_turns_the_map():
    """Exact statements about the inertial-frame maps at angle W (all maps, all planes):
    (1) turning the body by W is turning its coefficients: (C22, S22) at W give the maps of
    (C22 cos 2W - S22 sin 2W, C22 sin 2W + S22 cos 2W) at 0; (2) in the x-y plane, the map at
    90 degrees is the map at 0 turned by 90 degrees on the grid, M90[j, i] = M0[n-1-i, j];
    (3) a degree-2 field repeats after half a turn."""
    keys = ("g_total", "g_J2", "g_J3", "g_22", "alpha_two_body", "alpha_J2", "alpha_J3", "alpha_22")
    args = (VESTA.mu, VESTA.radius, VESTA.J2, VESTA.J3)
    W = 37.0
    c2, s2 = math.cos(math.radians(2 * W)), math.sin(math.radians(2 * W))
    for plane in ("xz", "xy", "yz"):
        turned = field_maps(*args, plane=plane, n=21, exaggeration=30.0, C22=C22, S22=S22, angle_deg=W)
        rotated = field_maps(*args, plane=plane, n=21, exaggeration=30.0, C22=C22 * c2 - S22 * s2,
                             S22=C22 * s2 + S22 * c2)
        for k in keys:
            np.testing.assert_allclose(_arr(turned, k), _arr(rotated, k), rtol=1e-10, equal_nan=True, err_msg=k)
    n = 31
    m0, m90, m180 = (field_maps(*args, plane="xy", n=n, exaggeration=30.0, C22=C22, S22=S22, angle_deg=w)
                     for w in (0.0, 90.0, 180.0))
    for k in keys:
        a0 = _arr(m0, k)
        np.testing.assert_allclose(_arr(m90, k), a0[::-1, :].T, rtol=1e-12, equal_nan=True, err_msg=k)
        np.testing.assert_allclose(_arr(m180, k), a0, rtol=1e-12, equal_nan=True, err_msg=k)
    assert np.nanmax(np.abs(_arr(m90, "g_total") - _arr(m0, "g_total"))) > 1e-3 * np.nanmax(_arr(m0, "g_total"))
