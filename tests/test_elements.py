"""Equinoctial elements (liaison.elements) and the augmented filter run in them."""

import numpy as np
import pytest
from pydantic import ValidationError

from conftest import small_scenario
from liaison import augmented, elements
from liaison.dynamics import process_noise, propagate
from liaison.montecarlo import run_trial
from liaison.orbits import elements_to_cartesian
from liaison.scenario import Scenario

MU = 17.2883


def _classical(rng, n):
    return (rng.uniform(300, 900, n), rng.uniform(0, 0.7, n), rng.uniform(0, 170, n), rng.uniform(0, 360, n),
            rng.uniform(0, 360, n), rng.uniform(0, 360, n))


def test_round_trip_and_the_classical_elements():
    a, e, i, raan, argp, nu = _classical(np.random.default_rng(0), 200)
    e[:5], i[5:10] = 0.0, 0.0  # circular and equatorial orbits: the set is non-singular there
    x = elements_to_cartesian(MU, a, e, i, raan, argp, nu)
    el = elements.from_cartesian(x, MU)
    np.testing.assert_allclose(elements.to_cartesian(el, MU), x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(el[:, 0], a, rtol=1e-12)
    np.testing.assert_allclose(np.hypot(el[:, 1], el[:, 2]), e, atol=1e-12)
    np.testing.assert_allclose(2 * np.degrees(np.arctan(np.hypot(el[:, 3], el[:, 4]))), i, atol=1e-9)
    nur = np.radians(nu)
    E = 2 * np.arctan2(np.sqrt(1 - e) * np.sin(nur / 2), np.sqrt(1 + e) * np.cos(nur / 2))
    lam = E - e * np.sin(E) + np.radians(argp + raan)
    np.testing.assert_allclose(elements.unwrap_near(el[:, 5], lam), lam, atol=1e-9)


def test_the_two_body_flow_only_moves_the_mean_longitude():
    a, e, i, raan, argp, nu = _classical(np.random.default_rng(1), 20)
    x = elements_to_cartesian(MU, a, e, i, raan, argp, nu)
    dt = 700.0
    moved = np.stack([propagate(np.concatenate([xi, xi]), dt, MU, 261.0, 0.0, 0.0, substeps=20)[:6] for xi in x])
    before, after = elements.from_cartesian(x, MU), elements.from_cartesian(moved, MU)
    np.testing.assert_allclose(after[:, :5], before[:, :5], rtol=0, atol=1e-8)
    lam = before[:, 5] + np.sqrt(MU / a**3) * dt
    np.testing.assert_allclose(elements.unwrap_near(after[:, 5], lam), lam, atol=1e-9)


def _state():
    x1 = elements_to_cartesian(MU, 388.889, 0.2857, 45.0, 0.0, 0.0, 30.0)
    x2 = elements_to_cartesian(MU, 388.889, 0.2857, 135.0, 45.0, 0.0, 80.0)
    return np.concatenate([x1, x2, [0.0318]])


def test_the_process_noise_maps_back_to_the_cartesian_one():
    a = _state()
    ae = augmented.to_elements(a[None], MU)[0]
    Q = process_noise(230.0, 1e-14)
    Qe = augmented.element_process_noise(ae, Q, MU)
    W = augmented.augmented_weights(1, 1.0, 2.0, 0.0)
    Pe = Qe + np.diag([0.0] * 12 + [1e-20])
    _, Pc = augmented.elements_to_cartesian_gaussian(ae, Pe, MU, W)
    np.testing.assert_allclose(Pc[:12, :12], Q, rtol=1e-4, atol=1e-5 * np.abs(Q).max())


def test_a_near_linear_step_in_elements_matches_the_cartesian_step():
    """With metre-level uncertainty both coordinates describe the same Gaussian, so one
    predict + update gives the same Cartesian posterior."""
    a = _state()
    P = np.diag([1e-6] * 3 + [1e-12] * 3 + [1e-6] * 3 + [1e-12] * 3 + [1e-10])
    W = augmented.augmented_weights(1, 1.0, 2.0, 0.0)
    config = augmented.AugmentedConfig(names=("J2",), fixed={"J3": 0.0}, weights=W)
    ae, Pe = augmented.cartesian_to_elements_gaussian(a, P, MU, W)
    Q, Rm = process_noise(230.0, 1e-14), np.diag([1e-5, 1e-10])
    later = propagate(a[:12], 230.0, MU, 261.385, 0.0318, 0.0, substeps=4)
    z = np.array([np.linalg.norm(later[0:3] - later[6:9]),
                  (later[0:3] - later[6:9]) @ (later[3:6] - later[9:12]) / np.linalg.norm(later[0:3] - later[6:9])])
    z = z + np.array([2e-3, 2e-6])
    xc, Pc, *_ = augmented.augmented_step(a, P, 230.0, MU, 261.385, Q, Rm, z, config, 2, iterations=3)
    xe, Pe2, *_ = augmented.augmented_step(ae, Pe, 230.0, MU, 261.385, Q, Rm, z, config, 2, iterations=3,
                                           coordinates="elements")
    xec, Pec = augmented.elements_to_cartesian_gaussian(xe, Pe2, MU, W)
    sig = np.sqrt(np.diag(Pc))
    assert np.max(np.abs(xec - xc) / sig) < 0.02
    np.testing.assert_allclose(np.sqrt(np.diag(Pec)), sig, rtol=0.02)


def test_a_trial_in_elements_reports_cartesian_moments():
    s = small_scenario(steps=30, count=30)
    assert s.estimator.handover.coordinates == "elements"  # the default
    d = s.model_dump(mode="json")
    d["estimator"]["handover"]["coordinates"] = "cartesian"
    base, tr = run_trial(Scenario.model_validate(d), 0, seed=2), run_trial(s, 0, seed=2)
    assert 0 < tr.handover_step < 30 and tr.handover_step == base.handover_step
    k = tr.handover_step
    np.testing.assert_array_equal(tr.x_est[:k + 1], base.x_est[:k + 1])  # the bank is untouched
    assert np.all(np.isfinite(tr.nees)) and np.all(np.isfinite(tr.J_final))
    err = np.abs(tr.x_est[-1] - tr.x_true[-1])
    assert np.all(err < 6 * np.sqrt(tr.P_diag[-1]) + 1e-9)  # a Cartesian estimate near the truth


def test_elements_refuse_the_cartesian_gauss_hermite_rule():
    d = small_scenario().model_dump(mode="json")
    d["experimental"]["linearisation"] = "gauss-hermite"
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(d)
    assert "linearisation" in str(info.value) and "cartesian" in str(info.value)
    assert [e["loc"] for e in info.value.errors()] == [("experimental", "linearisation")]
    d["estimator"]["handover"]["coordinates"] = "cartesian"
    Scenario.model_validate(d)


def test_the_ekf_keeps_its_cartesian_augmented_stage():
    """coordinates is a setting of the UKF: with the EKF the default (elements) changes nothing."""
    d = small_scenario(steps=30, count=30).model_dump(mode="json")
    d["estimator"]["filter"] = "ekf"
    elements_setting = run_trial(Scenario.model_validate(d), 0, seed=2)
    d["estimator"]["handover"]["coordinates"] = "cartesian"
    cartesian_setting = run_trial(Scenario.model_validate(d), 0, seed=2)
    assert 0 < elements_setting.handover_step < 30
    np.testing.assert_array_equal(elements_setting.x_est, cartesian_setting.x_est)


def test_a_hand_over_with_unbound_sigma_points_stays_cartesian():
    """Three steps of a whole period each: the bank hands over with a covariance so wide
    that some sigma points are no bound orbit. The filter then runs in Cartesian instead
    of failing."""
    s = small_scenario("ceres-j2", steps=3, count=20)
    tr = run_trial(s, 0, seed=0)
    assert tr.handover_step > 0 and np.all(np.isfinite(tr.x_est)) and np.all(np.isfinite(tr.J_final))
