"""Tests of liaison.crlb: the Cramer-Rao lower bound on J2/J3."""

import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from liaison.crlb import (
    crlb, crlb_over_anomalies, draw_anomalies, fisher_information, initial_states,
    measurement_sensitivities,
)
from liaison.dynamics import acceleration
from liaison.measurements import range_rangerate
from liaison.catalog import get_preset
from liaison.scenario import Scenario

NU0 = np.array([30.0, 200.0])


def _short(name, steps=20, periods=0.4, **update):
    """A preset over a shorter arc (same dt as the full preset), for the slower checks."""
    d = get_preset(name).model_dump()
    d.update(steps=steps, duration_periods=periods, **update)
    return Scenario.model_validate(d)


def test_fisher_symmetric_psd():
    for name in ("vesta-j2", "vesta-j2j3"):
        s = get_preset(name)
        for with_prior in (True, False):
            F = fisher_information(s, NU0, with_prior=with_prior)
            p = 12 + len(s.estimated)
            assert F.shape == (p, p)
            np.testing.assert_array_equal(F, F.T)
            d = np.sqrt(np.diag(F))
            w = np.linalg.eigvalsh(F / np.outer(d, d))
            assert w.min() > -1e-10 * w.max()
        # the prior makes it positive definite
        assert np.all(np.linalg.eigvalsh(fisher_information(s, NU0)) > 0)


def test_batch_of_anomalies_matches_single():
    s = _short("vesta-j2j3")
    nu = np.array([[10.0, 100.0], [250.0, 40.0]])
    Fb = fisher_information(s, nu)
    for i in range(2):
        # equal up to the finite-difference round-off (BLAS summation order differs with batch size)
        np.testing.assert_allclose(Fb[i], fisher_information(s, nu[i]), rtol=1e-6, atol=0)


@pytest.mark.parametrize("name", ["vesta-j2j3", "ceres-j2"])
def test_sensitivity_step_size_converged(name):
    s = get_preset(name)
    _, Ha = measurement_sensitivities(s, NU0, rel_step=1e-5)
    _, Hb = measurement_sensitivities(s, NU0, rel_step=1e-6)
    scale = np.abs(Hb).max(axis=(0, 1))  # per parameter and over steps
    assert np.all(np.abs(Ha - Hb).max(axis=(0, 1)) < 1e-5 * scale)
    # a decade larger step shows the O(h^2) truncation error but is still close
    _, Hc = measurement_sensitivities(s, NU0, rel_step=1e-4)
    assert np.all(np.abs(Hc - Ha).max(axis=(0, 1)) < 1e-3 * scale)


def test_sensitivity_matches_independent_integrator():
    """dz/dJ and dz/dx0 against central differences of SciPy's adaptive DOP853."""
    s = _short("vesta-j2j3")
    z, H = measurement_sensitivities(s, NU0)
    mu, R = s.body.mu, s.body.radius
    t = np.arange(1, s.steps + 1) * s.dt
    x0 = initial_states(s, NU0)

    def z_ref(J2, J3, dx=0.0):
        legs = []
        for k in range(2):
            f = lambda _t, y: np.concatenate([y[3:], acceleration(y[:3], mu, R, J2, J3)])
            sol = solve_ivp(f, (0.0, t[-1]), (x0 + dx)[k], method="DOP853", rtol=1e-13, atol=1e-14, t_eval=t)
            legs.append(sol.y.T)
        return range_rangerate(np.concatenate(legs, axis=-1))

    J2, J3 = s.body.J2, s.body.J3
    np.testing.assert_allclose(z_ref(J2, J3), z, rtol=1e-8)
    checks = [(12, lambda h: z_ref(J2 + h, J3), lambda h: z_ref(J2 - h, J3), 1e-3 * J2),
              (13, lambda h: z_ref(J2, J3 + h), lambda h: z_ref(J2, J3 - h), 1e-3 * abs(J3))]
    dx = np.zeros((2, 6))
    dx[1, 4] = 1.0  # v2_y, column 10
    checks.append((10, lambda h: z_ref(J2, J3, h * dx), lambda h: z_ref(J2, J3, -h * dx), 1e-6))
    for col, plus, minus, h in checks:
        ref = (plus(h) - minus(h)) / (2 * h)
        err = np.abs(H[..., col] - ref).max(axis=0) / np.abs(ref).max(axis=0)
        assert np.all(err < 1e-5), (col, err)


def test_sigma_scales_with_sqrt_R():
    # weak prior (10 km, 10 m/s): the bound is measurement dominated, sigma ~ sqrt(R)
    weak = {"initial_covariance": {"position_variance": 100.0, "velocity_variance": 1e-4}}
    base = get_preset("vesta-j2j3").model_dump()
    base.update(weak)
    quarter = dict(base, measurement_noise={k: v / 4 for k, v in base["measurement_noise"].items()})
    a = crlb(Scenario.model_validate(base), NU0)
    b = crlb(Scenario.model_validate(quarter), NU0)
    ratio = np.array(b["sigma_J"]) / np.array(a["sigma_J"])
    np.testing.assert_allclose(ratio, 0.5, rtol=2e-3)
    # with the paper's P0 the prior helps a little: sigma still shrinks, by at most a factor 2
    s = get_preset("vesta-j2j3")
    d = s.model_dump()
    d["measurement_noise"] = {k: v / 4 for k, v in d["measurement_noise"].items()}
    r = np.array(crlb(Scenario.model_validate(d), NU0)["sigma_J"]) / np.array(crlb(s, NU0)["sigma_J"])
    assert np.all((r >= 0.5 - 1e-6) & (r < 1.0))


def test_crlb_dict_is_json_ready():
    s = get_preset("vesta-j2j3")
    out = crlb(s)
    json.dumps(out, allow_nan=False)
    assert out["J_names"] == ["J2", "J3"] and out["nu0_deg"] == [0.0, 0.0] and out["steps"] == 200
    assert len(out["sigma_x0"]) == 12 and all(v > 0 for v in out["sigma_x0"])
    # the prior bounds the initial state: the bound never exceeds the P0 sigma
    p0 = s.initial_covariance
    assert max(out["sigma_x0"][0:3] + out["sigma_x0"][6:9]) <= np.sqrt(p0.position_variance) * (1 + 1e-9)
    c = np.array(out["correlation_J"])
    np.testing.assert_allclose(np.diag(c), 1.0, atol=1e-9)
    assert abs(c[0, 1]) < 1
    assert out["condition_number"] >= 1
    rel = 100 * np.array(out["sigma_J"]) / np.abs(out["J_true"])
    np.testing.assert_allclose(out["sigma_J_rel_percent"], rel)


def test_fixed_anomaly_is_the_default():
    d = get_preset("ceres-j2").model_dump()
    d["orbits"][0]["true_anomaly"] = 45.0
    s = Scenario.model_validate(d)
    assert crlb(s)["nu0_deg"] == [45.0, 0.0]
    draws = draw_anomalies(s, 5, seed=3)
    assert np.all(draws[:, 0] == 45.0) and np.all((draws[:, 1] >= 0) & (draws[:, 1] <= 359))
    np.testing.assert_array_equal(draws, draw_anomalies(s, 5, seed=3))


@pytest.mark.parametrize("name, lo, hi", [
    ("vesta-j2", [0.005], [0.06]),
    ("ceres-j2", [0.01], [0.08]),
    ("vesta-j2j3", [0.001, 0.005], [0.01, 0.2]),
])
def test_presets_in_expected_range(name, lo, hi):
    """The issue's expectations: ~0.02-0.04 % (J2 cases), ~0.004 % and 0.02-0.09 % (J2, J3)."""
    out = crlb_over_anomalies(get_preset(name), n=4, seed=0)
    json.dumps(out, allow_nan=False)
    assert out["n"] == 4 and len(out["samples"]) == 4 and out["n_singular"] == 0
    med = np.array(out["sigma_J_rel_percent_median"])
    assert np.all(med > lo) and np.all(med < hi), med
    assert np.all(np.array(out["sigma_J_rel_percent_min"]) <= med)
    assert np.all(np.array(out["sigma_J_rel_percent_max"]) >= med)


def test_over_anomalies_rejects_bad_n():
    with pytest.raises(ValueError, match="n must"):
        crlb_over_anomalies(get_preset("vesta-j2"), n=0)
