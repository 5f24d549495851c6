"""The hand-over stage: the augmented-state filter's initialisation from the bank, its
iterated posterior-linearisation update against closed forms, the hand-over rule, and
the stop rule of the bank's refinements."""

import numpy as np
import pytest

from conftest import small_scenario
from liaison import augmented, mmae
from liaison.estimator import handover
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
    a, Pa, sigma = handover.initial_augmented(w, x, P, J, grid, inflation=2.0)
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
    assert not handover.due(rule, grid, w, np.array([0.032]), np.array([0.0]), n_refinements=0)
    assert handover.due(rule, grid, w, np.array([0.032]), np.array([0.0]), n_refinements=1)  # 0.001 <= 10 %
    tight = rule.model_copy(update={"sigma_rel": 0.01})
    assert not handover.due(tight, grid, w, np.array([0.032]), np.array([0.0]), n_refinements=1)  # 3 % floor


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
    from scipy.stats import chi2
    assert 0 <= distance <= chi2.isf(_restarting(s).experimental.restart_test_alpha, 13)
    assert not np.array_equal(restarted.stages["handover"]["J"], plain.stages["handover"]["J"])
    assert "restart_distance" not in plain.stages["bank"]
    assert restarted.stages_json()["bank"]["restart_distance"] == distance  # kept in the results


def test_a_restart_that_disagrees_with_the_bank_is_dropped(monkeypatch):
    """When the restarted state is far from the bank's (one of them diverged), the
    augmented filter starts from the bank's state as without the restart."""
    from liaison.estimator import handover
    real = handover.replay_from_t0

    def displaced(*args, **kwargs):
        (a, P, aug_config, coordinates), repairs = real(*args, **kwargs)
        a = a.copy()
        a[12] += 1e3 * np.sqrt(P[12, 12])  # J2 a thousand sigmas away
        return (a, P, aug_config, coordinates), repairs

    s = small_scenario(steps=30, count=30)
    plain = run_trial(s, 0, seed=2)
    monkeypatch.setattr(handover, "replay_from_t0", displaced)
    dropped = run_trial(_restarting(s), 0, seed=2)
    assert dropped.stages["bank"]["restart_distance"] > 1e5
    np.testing.assert_array_equal(dropped.stages["handover"]["J"], plain.stages["handover"]["J"])
    np.testing.assert_array_equal(dropped.nees, plain.nees)


def _batch_started(s: Scenario, min_periods: float = 0.0, restart: str = "batch") -> Scenario:
    """``s`` with the batch start (``restart`` "none": without it), and no pass check."""
    d = s.model_dump()
    d["estimator"]["handover"].update(restart=restart, batch_min_periods=min_periods, pass_check=False)
    return Scenario.model_validate(d)


def test_the_batch_start_is_the_fit_to_the_measurements_so_far_carried_to_the_hand_over(monkeypatch):
    """restart "batch": the augmented filter starts from the least-squares fit of (x0, J) to
    measurements 1..k, with the P0 prior and the initial grid's spread as J's prior. Checked
    against an independent fit started from the truth (the same minimum), and its mean and
    covariance at step k against the plain propagator with finite-difference transition
    matrices (not the variational equations the code uses)."""
    from liaison import smoother
    from liaison.dynamics import propagate
    from liaison.estimator import FilterConfig, checks
    from liaison.montecarlo import trial_rng
    from liaison.simulate import simulate

    s = small_scenario(steps=30, count=30)
    captured = []
    real = checks.batch_fit

    def spy(*args, **kwargs):
        out = real(*args, **kwargs)
        captured.append(out.start)
        return out

    monkeypatch.setattr(checks, "batch_fit", spy)
    plain, started = run_trial(_batch_started(s, restart="none"), 0, seed=2), run_trial(_batch_started(s), 0, seed=2)
    k = plain.handover_step
    assert started.handover_step == k and k > 0
    np.testing.assert_array_equal(started.nees[:k + 1], plain.nees[:k + 1])  # the bank's run is unchanged
    assert len(captured) == 1 and captured[0] is not None
    bank = started.stages["bank"]
    assert bank["batch_accepted"] is True and "batch_chi2" not in plain.stages["bank"]
    assert started.stages_json()["bank"]["batch_chi2"] == bank["batch_chi2"]

    sim = simulate(s, trial_rng(2, 0))
    config = FilterConfig.from_scenario(s)
    axis = config.grid.axes[0]
    priors = {"J2": (0.5 * (axis.min() + axis.max()), np.ptp(axis) / np.sqrt(12.0))}
    assert bank["batch_chi2"] <= smoother.chi2_limit(k, 1, config.handover.fit_test_alpha, priors=1)
    dts = np.diff(sim.t[:k + 1])
    reference = smoother.smooth(sim.z[:k], dts, sim.x0_est, sim.P0, sim.x_true[0], plain.J_true, config.names,
                                config.fixed, config.mu, config.radius, config.R, config.substeps, priors=priors)
    assert abs(reference.cost - bank["batch_chi2"]) < 1e-6 * reference.cost  # the same minimum

    def flow(theta):  # (13,) [x0, J2] -> (12,) state after step k, the plain propagator
        x = theta[:12].reshape(2, 6)
        for dt in dts:
            x = propagate(x, dt, config.mu, config.radius, theta[12], 0.0, config.substeps)
        return x.reshape(12)

    theta = np.concatenate([reference.x0, reference.J])
    a, P = captured[0]
    np.testing.assert_allclose(a[:12], flow(theta), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(a[12:], reference.J, rtol=1e-6)
    steps = np.concatenate([np.full(3, 1e-3), np.full(3, 1e-6)] * 2 + [np.full(1, 1e-7)])
    M = np.eye(13)
    M[:12] = np.stack([(flow(theta + np.eye(13)[c] * steps[c]) - flow(theta - np.eye(13)[c] * steps[c]))
                       / (2 * steps[c]) for c in range(13)], axis=1)
    np.testing.assert_allclose(P, M @ reference.cov @ M.T, rtol=2e-3, atol=1e-14)


def test_a_batch_start_that_fails_its_test_is_dropped():
    """A fit whose chi-square fails the test is not used: the augmented filter starts from
    the bank's state, bit for bit as without the batch start."""
    s = small_scenario(steps=30, count=30)
    plain = run_trial(_batch_started(s, restart="none"), 0, seed=2)
    d = _batch_started(s).model_dump()
    d["estimator"]["handover"]["fit_test_alpha"] = 1.0 - 1e-12  # a chi-square limit no fit can meet
    dropped = run_trial(Scenario.model_validate(d), 0, seed=2)
    assert dropped.stages["bank"]["batch_accepted"] is False
    for key, v in plain.to_arrays().items():
        if key != "stages":  # which records the refused fit
            assert np.array_equal(v, dropped.to_arrays()[key], equal_nan=v.dtype.kind == "f"), key
    np.testing.assert_array_equal(dropped.stages["handover"]["J"], plain.stages["handover"]["J"])


def _pass_checked(s: Scenario, on: bool = True, warm: bool = False, bank: bool = False) -> Scenario:
    d = s.model_dump()
    d["estimator"]["handover"].update(pass_check=on, pass_check_warm_start=warm, bank_check=bank)
    return Scenario.model_validate(d)


@pytest.mark.parametrize("warm", [False, True])
def test_a_pass_check_on_a_healthy_filter_changes_nothing(monkeypatch, warm):
    """Past each farthest range the check fits every measurement so far; where the filter
    agrees with the fit it carries on untouched, so the run equals the run without the
    check bit for bit, with the warm start from the previous check's fit too."""
    from liaison.estimator import checks

    s = _pass_checked(small_scenario(steps=40, count=30), warm=warm)
    fits = []
    real = checks.batch_fit
    monkeypatch.setattr(checks, "batch_fit", lambda series, k, *a, **kw: fits.append(k) or real(series, k, *a, **kw))
    plain = run_trial(_pass_checked(s, False), 0, seed=2)
    assert fits == []  # (the batch start waits for a full orbit: this hand-over is earlier)
    checked = run_trial(_pass_checked(s), 0, seed=2)
    farthest = [k for k in range(2, s.steps + 1) if checked.z[k - 2, 1] > 0.0 >= checked.z[k - 1, 1]]
    assert fits == [k for k in farthest if k > checked.handover_step] and len(fits) >= 2
    assert checked.stages["handover"]["resets"] == 0
    for key, v in plain.to_arrays().items():
        if key != "stages":
            assert np.array_equal(v, checked.to_arrays()[key], equal_nan=v.dtype.kind == "f"), key


def _bank_held(s: Scenario, bank: bool) -> Scenario:
    """``s`` whose bank never hands over by its sigma rule (and the batch start at any arc),
    with or without the bank check."""
    d = s.model_dump()
    d["estimator"]["handover"].update(sigma_rel=1e-9, batch_min_periods=0.0, pass_check_warm_start=True,
                                      bank_check=bank)
    return Scenario.model_validate(d)


def test_a_bank_check_on_a_healthy_bank_changes_nothing(monkeypatch):
    """The bank check fits every measurement so far past each farthest range of the bank
    stage; a bank that agrees with the fit carries on, bit for bit as without the check."""
    from liaison.estimator import checks

    s = small_scenario(steps=40, count=30)
    fits = []
    real = checks.batch_fit
    monkeypatch.setattr(checks, "batch_fit", lambda series, k, *a, **kw: fits.append(k) or real(series, k, *a, **kw))
    plain = run_trial(_bank_held(s, False), 0, seed=2)
    assert fits == [] and plain.handover_step == -1
    checked = run_trial(_bank_held(s, True), 0, seed=2)
    farthest = [k for k in range(2, s.steps + 1) if checked.z[k - 2, 1] > 0.0 >= checked.z[k - 1, 1]]
    assert fits == farthest and len(fits) >= 2 and checked.handover_step == -1
    for key, v in plain.to_arrays().items():
        assert np.array_equal(v, checked.to_arrays()[key], equal_nan=v.dtype.kind == "f"), key


def test_a_bank_check_hands_a_diverged_bank_over_from_the_fit(monkeypatch):
    """Every hypothesis of the bank knocked 15 km along-track at step 10, its covariance
    unchanged: the next bank check finds it beyond its own chi-square limit from the fit, and
    the bank hands over at once, the augmented filter starting from the fit; it ends
    consistent, while without the check the bank stays diverged."""
    from liaison.estimator import bank

    s = small_scenario(steps=40, count=30)
    real = bank._iterate_update
    calls = []

    def knocked(step, z, config, finite):
        x, P = real(step, z, config, finite)
        calls.append(1)
        if len(calls) == 10:
            x = x.copy()
            v = x[:, 3:6] / np.linalg.norm(x[:, 3:6], axis=1, keepdims=True)
            x[:, 0:3] += 15.0 * v
        return x, P

    monkeypatch.setattr(bank, "_iterate_update", knocked)
    diverged = run_trial(_bank_held(s, False), 0, seed=2)
    calls.clear()
    checked = run_trial(_bank_held(s, True), 0, seed=2)
    assert diverged.handover_step == -1 and np.mean(diverged.nees[-8:]) > 1e3
    assert checked.handover_step > 10 and checked.stages["bank"]["diverged"] is True
    assert checked.stages_json()["bank"]["diverged"] is True
    assert np.mean(checked.nees[-8:]) / 12 < 3
    assert np.all(np.abs(checked.crlb_z) < 3)


def test_a_pass_check_re_starts_a_diverged_filter_from_the_fit(monkeypatch):
    """A filter knocked off its orbit (spacecraft 1's mean longitude moved by 0.05 rad, about
    15 km, while its covariance still claims metres) is caught at the next check: the fit
    from its own states fails, the arc-continuation fit from its early states passes, and
    the filter re-starts from it and ends consistent; without the check it stays diverged."""
    from liaison import elements
    from liaison.estimator import gaussian

    s = small_scenario(steps=40, count=30)
    real = gaussian.advance
    knock_at = 10

    def knocked(handed, k, *args, **kwargs):
        out = real(handed, k, *args, **kwargs)
        if k == knock_at:
            (a, P, aug_config, coordinates), *rest = out
            assert coordinates == "elements"
            a = a.copy()
            a[elements.ANGLE] += 0.05
            out = ((a, P, aug_config, coordinates), *rest)
        return out

    monkeypatch.setattr(gaussian, "advance", knocked)
    diverged, checked = run_trial(_pass_checked(s, False), 0, seed=2), run_trial(_pass_checked(s), 0, seed=2)
    assert diverged.handover_step < knock_at
    assert checked.stages["handover"]["resets"] >= 1
    assert np.mean(diverged.nees[-8:]) > 1e4
    assert np.mean(checked.nees[-8:]) / 12 < 3
    assert np.all(np.abs(checked.crlb_z) < 3)


def test_the_batch_start_waits_for_a_full_orbit_of_measurements():
    """batch_min_periods: the batch start is used only once the measurements up to the
    hand-over span that many periods of spacecraft 1 (from the filter's own initial estimate);
    before that the filter starts from the bank, bit for bit as without the batch start."""
    from liaison.estimator.checks import periods_spanned
    from liaison.montecarlo import trial_rng
    from liaison.simulate import simulate

    s = small_scenario(steps=30, count=30)
    plain = run_trial(_batch_started(s, restart="none"), 0, seed=2)
    sim = simulate(s, trial_rng(2, 0))
    spanned = periods_spanned(sim.t[plain.handover_step] - sim.t[0], sim.x0_est, s.body.mu)
    assert 0.1 < spanned < 1.0  # an early hand-over: the default (1 period) waits
    for threshold, used in ((1.0, False), (1.01 * spanned, False), (0.99 * spanned, True)):
        tr = run_trial(_batch_started(s, threshold), 0, seed=2)
        assert ("batch_chi2" in tr.stages["bank"]) is used, threshold
        if not used:
            np.testing.assert_array_equal(tr.nees, plain.nees)
