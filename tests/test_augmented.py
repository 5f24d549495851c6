"""The hand-over stage: the augmented-state filter's initialisation from the bank, its
iterated posterior-linearisation update against closed forms, the hand-over rule, and
the stop rule of the bank's refinements."""

import numpy as np
import pytest

from conftest import small_scenario
from liaison import augmented, mmae
from liaison.montecarlo import run_trial
from liaison.scenario import Scenario


def test_iterated_update_of_a_linear_measurement_is_the_kalman_update():
    """For h(x) = H x the statistical linearisation is exact (A = H, Omega = 0), so every
    iteration gives the closed-form Kalman update."""
    rng = np.random.default_rng(0)
    L = 5
    H = rng.standard_normal((2, L))
    A = rng.standard_normal((L, L))
    P = A @ A.T + L * np.eye(L)
    x = rng.standard_normal(L)
    R = np.diag([0.3, 0.7])
    z = rng.standard_normal(2)
    xk, Pk, e, S = augmented.iterated_update(x, P, z, R, iterations=3, h=lambda X: X @ H.T)
    S_ref = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S_ref)
    np.testing.assert_allclose(S, S_ref, rtol=1e-12)
    np.testing.assert_allclose(xk, x + K @ (z - H @ x), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Pk, P - K @ S_ref @ K.T, rtol=1e-10, atol=1e-12)
    _, _, Om = augmented.statistical_linearisation(x, P, np.sqrt(L), h=lambda X: X @ H.T)
    np.testing.assert_allclose(Om, 0.0, atol=1e-12)


def test_progressive_update_of_a_linear_measurement_is_the_kalman_update():
    """Tempered parts multiply to the whole likelihood: on h(x) = H x, n updates with the
    noise n R each give the one Kalman update, and the reported innovation and S are the
    whole measurement's against the prior."""
    rng = np.random.default_rng(1)
    L = 6
    H = rng.standard_normal((2, L))
    A = rng.standard_normal((L, L))
    P = A @ A.T + L * np.eye(L)
    x = rng.standard_normal(L)
    R = np.diag([0.2, 0.5])
    z = rng.standard_normal(2)
    S_ref = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S_ref)
    for parts in (2, 5):
        xk, Pk, e, S = augmented.progressive_update(x, P, z, R, parts, iterations=2, h=lambda X: X @ H.T)
        np.testing.assert_allclose(xk, x + K @ (z - H @ x), rtol=1e-10, atol=1e-11)
        np.testing.assert_allclose(Pk, P - K @ S_ref @ K.T, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(e, z - H @ x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(S, S_ref, rtol=1e-12)


def test_statistical_linearisation_of_a_quadratic():
    """h(x) = (x0^2, x0) over N(0, s^2): the regression slope of x0^2 is 0 and its offset
    is E[x0^2] = s^2; x0 itself is fitted exactly. (The 1-D cubature rule puts both points
    at +-s, where x0^2 is the same, so it sees no spread of x0^2: Omega = 0 here, a known
    limit of a third-degree rule.)"""
    s2 = 0.25
    A, b, Om = augmented.statistical_linearisation(np.zeros(1), np.array([[s2]]), 1.0,
                                                   h=lambda X: np.stack([X[..., 0] ** 2, X[..., 0]], -1))
    np.testing.assert_allclose(A[:, 0], [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(b, [s2, 0.0], atol=1e-15)
    assert Om[0, 0] == pytest.approx(0.0, abs=1e-15)  # two points see no spread of x^2 about its mean
    # with three dimensions the points still sit at +-sqrt(3) s: the fit stays exact for x0
    A3, _, _ = augmented.statistical_linearisation(np.zeros(3), s2 * np.eye(3), np.sqrt(3),
                                                   h=lambda X: np.stack([X[..., 0] ** 2, X[..., 1]], -1))
    np.testing.assert_allclose(A3[1], [0.0, 1.0, 0.0], atol=1e-15)


def test_initial_augmented_state_carries_the_banks_x_of_J_relation():
    """A bank whose states lie exactly on x = x0 + (J - J0) g: the cross-covariance is
    g^T P_JJ, P_xx adds g^T P_JJ g to the within-hypothesis covariance, all PD."""
    J = np.linspace(0.030, 0.034, 9)[:, None]
    g = np.linspace(1.0, 12.0, 12)
    x0 = np.arange(12.0)
    x = x0 + (J - 0.032) * g
    P = np.tile(np.diag(np.linspace(1e-4, 1e-2, 12)), (9, 1, 1))
    w = np.exp(-0.5 * ((J[:, 0] - 0.0321) / 0.001) ** 2)
    w /= w.sum()
    grid = mmae.Grid(names=("J2",), axes=(J[:, 0],))
    a, Pa, sigma = augmented.initial_augmented(w, x, P, J, grid, inflation=2.0)
    J_m = w @ J[:, 0]
    spread = np.sqrt(w @ (J[:, 0] - J_m) ** 2)
    assert sigma[0] == pytest.approx(2.0 * max(spread, 0.0005))
    assert a[12] == pytest.approx(J_m)
    np.testing.assert_allclose(Pa[:12, 12], g * sigma[0] ** 2, rtol=1e-6)
    np.testing.assert_allclose(Pa[:12, :12], P[0] + np.outer(g, g) * sigma[0] ** 2, rtol=1e-6)
    assert np.all(np.linalg.eigvalsh(Pa) > 0)


def test_handover_rule_uses_the_floored_spread_and_the_refinement_count():
    grid = mmae.Grid(names=("J2",), axes=(np.linspace(0.03, 0.034, 5),))  # spacing 0.001
    w = np.array([0.0, 0.0, 1.0, 0.0, 0.0])  # collapsed: the weighted spread is 0
    rule = Scenario.model_validate({**small_scenario().model_dump()}).estimator.handover
    assert not augmented.handover_due(rule, grid, w, np.array([0.032]), np.array([0.0]), n_refinements=0)
    assert augmented.handover_due(rule, grid, w, np.array([0.032]), np.array([0.0]), n_refinements=1)  # 0.001 <= 10 %
    tight = rule.model_copy(update={"sigma_rel": 0.01})
    assert not augmented.handover_due(tight, grid, w, np.array([0.032]), np.array([0.0]), n_refinements=1)  # 3 % floor


def test_a_default_trial_hands_over_and_reports_both_stages():
    tr = run_trial(small_scenario(steps=30, count=30), 0, seed=2)
    assert 0 < tr.handover_step < 30
    assert set(tr.stages) == {"bank", "handover", "smoother"} and tr.stages["bank"]["step"] == tr.handover_step
    assert np.all(np.isfinite(tr.J_est)) and np.all(tr.sigma_J[tr.handover_step + 1:] > 0)
    np.testing.assert_array_equal(tr.stages["handover"]["J"], tr.J_est[-1])  # the per-step series are the filter's


def _bank_only(**mmae):
    d = small_scenario(steps=40, count=40).model_dump()
    d["estimator"]["handover"] = "none"
    d["mmae"].update(mmae)
    return Scenario.model_validate(d)


def test_stop_rule_hold_steps_ends_the_refinements():
    free = run_trial(_bank_only(), 1, seed=4)
    held = run_trial(_bank_only(stop_rule={"hold_steps": 3}), 1, seed=4)
    assert free.stop_step == -1 and len(free.refine_steps) >= 2
    assert held.stop_step > 0 and all(k < held.stop_step for k in held.refine_steps)
    assert len(held.refine_steps) < len(free.refine_steps)


def test_stop_rule_min_shrink_skips_a_refinement_that_would_shrink_too_little():
    tr = run_trial(_bank_only(stop_rule={"min_shrink": 1000.0}), 1, seed=4)
    assert tr.refine_steps == [] and tr.stop_step > 0  # the first refinement shrinks far less than 1000 x


def test_a_gate_that_never_fires_changes_nothing():
    """The report's 2 x 2 study re-runs a gate-off arm only on the trials its gate-on twin
    gated: elsewhere the two runs must be the same computation, bit for bit."""
    s = small_scenario(steps=25, count=25)
    off = Scenario.model_validate({**s.model_dump(), "ukf": {**s.ukf.model_dump(), "close_approach_gate": 0.0}})
    for i in range(3):
        a, b = run_trial(s, i, seed=9), run_trial(off, i, seed=9)
        assert not a.gated_steps
        for k, v in a.to_arrays().items():
            assert np.array_equal(v, b.to_arrays()[k], equal_nan=v.dtype.kind == "f"), k


def _restarting(s: Scenario) -> Scenario:
    d = s.model_dump()
    d["estimator"]["handover"]["restart"] = "t0"
    return Scenario.model_validate(d)


def test_the_restart_at_t0_re_runs_the_pass_and_agrees_with_the_bank():
    """restart "t0": the augmented filter starts again from (x0, P0) with the bank's J as its
    prior, over the measurements up to the hand-over. On a healthy trial it agrees with the
    bank's state within the test's chi-square limit, and its answer replaces the bank-started one."""
    s = small_scenario(steps=30, count=30)
    plain, restarted = run_trial(s, 0, seed=2), run_trial(_restarting(s), 0, seed=2)
    assert restarted.handover_step == plain.handover_step  # the bank's run is the same up to the hand-over
    k = plain.handover_step
    np.testing.assert_array_equal(restarted.nees[:k + 1], plain.nees[:k + 1])
    distance = restarted.stages["bank"]["restart_distance"]
    from liaison.estimate import RESTART_TEST_ALPHA
    from scipy.stats import chi2
    assert 0 <= distance <= chi2.isf(RESTART_TEST_ALPHA, 13)
    assert not np.array_equal(restarted.stages["handover"]["J"], plain.stages["handover"]["J"])
    assert "restart_distance" not in plain.stages["bank"]
    assert restarted.stages_json()["bank"]["restart_distance"] == distance  # kept in the results


def test_a_restart_that_disagrees_with_the_bank_is_dropped(monkeypatch):
    """When the restarted state is far from the bank's (one of them diverged), the
    augmented filter starts from the bank's state as without the restart."""
    from liaison import estimate
    real = estimate._replay_from_t0

    def displaced(*args, **kwargs):
        a, P, aug_config, coordinates = real(*args, **kwargs)
        a = a.copy()
        a[12] += 1e3 * np.sqrt(P[12, 12])  # J2 a thousand sigmas away
        return a, P, aug_config, coordinates

    s = small_scenario(steps=30, count=30)
    plain = run_trial(s, 0, seed=2)
    monkeypatch.setattr(estimate, "_replay_from_t0", displaced)
    dropped = run_trial(_restarting(s), 0, seed=2)
    assert dropped.stages["bank"]["restart_distance"] > 1e5
    np.testing.assert_array_equal(dropped.stages["handover"]["J"], plain.stages["handover"]["J"])
    np.testing.assert_array_equal(dropped.nees, plain.nees)
