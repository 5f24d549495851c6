"""The batch smoother and its variational equations: the gravity-gradient tensor against
central differences, the sensitivities and the smoother's covariance against finite
differences through SciPy's adaptive DOP853 (independent of the variational code), and
the fit itself on simulated data."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.stats import chi2

from conftest import small_scenario
from liaison.dynamics import acceleration
from liaison.estimator import FilterConfig, estimate
from liaison.measurements import range_rangerate
from liaison.catalog import get_preset
from liaison.scenario import Scenario
from liaison.simulate import initial_true_state, simulate, trial_rng
from liaison.smoother import back_propagate, chi2_limit, continuation_arcs, fit_pass, smooth
from liaison.variational import gravity, measurement_jacobian, trajectory_sensitivities

VESTA = get_preset("vesta-j2j3")
MU, RADIUS, J2, J3 = VESTA.body.mu, VESTA.body.radius, VESTA.body.J2, VESTA.body.J3


@pytest.mark.parametrize("r", [[300.0, -120.0, 210.0], [0.0, 0.0, 400.0], [-280.0, 310.0, -90.0]])
def test_gravity_gradient_and_coefficient_partials(r):
    r = np.array(r)
    a, G, d2, d3 = gravity(r, MU, RADIUS, J2, J3)
    np.testing.assert_allclose(a, acceleration(r, MU, RADIUS, J2, J3), rtol=1e-14, atol=1e-20)
    h = 1e-3
    G_fd = np.stack([(acceleration(r + h * e, MU, RADIUS, J2, J3) - acceleration(r - h * e, MU, RADIUS, J2, J3)) / (2 * h)
                     for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(G, G_fd, rtol=0, atol=1e-9 * np.abs(G).max())
    np.testing.assert_allclose(G, G.T, atol=1e-14 * np.abs(G).max())  # a gradient field: symmetric
    base = acceleration(r, MU, RADIUS, 0.0, 0.0)
    np.testing.assert_allclose(d2, acceleration(r, MU, RADIUS, 1.0, 0.0) - base, rtol=1e-12)
    np.testing.assert_allclose(d3, acceleration(r, MU, RADIUS, 0.0, 1.0) - base, rtol=1e-12)


def _dop853_measurements(theta, names, dts, tol=1e-12):
    """z_k of both spacecraft from theta = [x0, J] with SciPy's adaptive DOP853."""
    values = {"J2": J2, "J3": 0.0, **dict(zip(names, theta[12:]))}
    t_eval = np.cumsum(dts)

    def rhs(t, y):
        out = np.empty(12)
        for s in (0, 6):
            out[s:s + 3] = y[s + 3:s + 6]
            out[s + 3:s + 6] = acceleration(y[s:s + 3], MU, RADIUS, values["J2"], values["J3"])
        return out

    sol = solve_ivp(rhs, (0.0, t_eval[-1]), theta[:12], method="DOP853", rtol=tol, atol=tol, t_eval=t_eval)
    return range_rangerate(sol.y.T)


def _fd_information(theta, names, dts, P0, R):
    """F = sum_k H^T R^-1 H + blkdiag(P0^-1, 0) with H by central differences through DOP853."""
    scale = np.r_[np.full(3, 1.0), np.full(3, 1e-3), np.full(3, 1.0), np.full(3, 1e-3), np.abs(theta[12:])]
    cols = []
    for i in range(theta.size):
        h = 1e-5 * scale[i]
        e = np.zeros(theta.size)
        e[i] = h
        cols.append((_dop853_measurements(theta + e, names, dts) - _dop853_measurements(theta - e, names, dts)) / (2 * h))
    H = np.stack(cols, axis=-1)  # (K, 2, p)
    F = np.einsum("kai,a,kaj->ij", H, 1.0 / np.diag(R), H)
    F[:12, :12] += np.linalg.inv(P0)
    return F, H


def _short(preset="vesta-j2j3", steps=25):
    d = get_preset(preset).model_dump()
    d.update(steps=steps, duration_periods=get_preset(preset).duration_periods * steps / get_preset(preset).steps)
    return Scenario.model_validate(d)


def test_sensitivities_match_finite_differences_through_dop853():
    s = _short(steps=15)
    x0 = initial_true_state(s, [30.0, 200.0])
    theta = np.r_[x0, J2, J3]
    dts = np.full(s.steps, s.dt)
    X, D = trajectory_sensitivities(x0, np.array([J2, J3]), ["J2", "J3"], {}, dts, MU, RADIUS, s.propagator_substeps)
    H_var = measurement_jacobian(X) @ D
    P0 = np.diag([0.12] * 3 + [7.5e-9] * 3 + [0.12] * 3 + [7.5e-9] * 3)
    _, H_fd = _fd_information(theta, ["J2", "J3"], dts, P0, np.diag([1e-5, 1e-7]))
    z_ref = _dop853_measurements(theta, ["J2", "J3"], dts)
    np.testing.assert_allclose(range_rangerate(X), z_ref, rtol=0, atol=1e-9)  # RKN8 vs DOP853 states
    for i in range(14):
        col_fd, col = H_fd[..., i], H_var[..., i]
        assert np.max(np.abs(col - col_fd)) <= 1e-5 * np.max(np.abs(col_fd)) + 1e-12, i


def test_smoother_covariance_is_the_independent_inverse_information():
    s = _short(steps=25)
    sim = simulate(s, trial_rng(3, 0))
    cfg = FilterConfig.from_scenario(s)
    dts = np.diff(sim.t)
    start = np.r_[sim.x0_est, 0.9 * J2, 1.1 * J3]
    fit = smooth(sim.z, dts, sim.x0_est, sim.P0, start[:12], start[12:], ["J2", "J3"], {}, MU, RADIUS, cfg.R,
                 s.propagator_substeps)
    assert fit.converged and fit.iterations <= 10
    theta = np.r_[fit.x0, fit.J]
    F_fd, _ = _fd_information(theta, ["J2", "J3"], dts, sim.P0, cfg.R)
    sigma_fd = np.sqrt(np.diag(np.linalg.inv(F_fd)))
    np.testing.assert_allclose(np.sqrt(np.diag(fit.cov)), sigma_fd, rtol=2e-3)
    np.testing.assert_allclose(fit.sigma_J, sigma_fd[12:], rtol=2e-3)
    # the fit explains the data: chi-square of the residuals near its K m dof
    assert 0.5 * 2 * s.steps < fit.cost < 2.0 * 2 * s.steps


def test_smoother_recovers_the_truth_from_noise_free_data():
    s = _short("vesta-j2", steps=40)
    x0 = initial_true_state(s, [10.0, 100.0])
    dts = np.full(s.steps, s.dt)
    X, _ = trajectory_sensitivities(x0, np.array([J2]), ["J2"], {"J3": 0.0}, dts, MU, RADIUS, 2)
    z = range_rangerate(X)
    P0 = np.diag([0.12] * 3 + [7.5e-9] * 3 + [0.12] * 3 + [7.5e-9] * 3)
    rng = np.random.default_rng(1)
    start = x0 + rng.standard_normal(12) * np.sqrt(np.diag(P0)) * 0.3
    fit = smooth(z, dts, x0, P0, start, np.array([1.02 * J2]), ["J2"], {"J3": 0.0}, MU, RADIUS,
                 np.diag([1e-5, 1e-7]), 2)
    assert fit.converged
    assert abs(fit.J[0] - J2) < 1e-3 * fit.sigma_J[0]  # the prior is centred on the truth: exact recovery
    np.testing.assert_allclose(fit.x0, x0, atol=1e-6)


def test_back_propagation_inverts_the_forward_run():
    s = _short("vesta-j2", steps=30)
    x0 = initial_true_state(s, [10.0, 100.0])
    dts = np.full(s.steps, s.dt)
    X, _ = trajectory_sensitivities(x0, np.array([J2]), ["J2"], {"J3": 0.0}, dts, MU, RADIUS, 2)
    back = back_propagate(X[-1], np.array([J2]), ["J2"], {"J3": 0.0}, dts, MU, RADIUS, 2)
    np.testing.assert_allclose(back, x0, atol=1e-8)


def test_pipeline_with_the_smoother_reports_it_as_the_final_answer():
    d = small_scenario(steps=30, count=30).model_dump()
    d["estimator"]["smoother"] = True
    s = Scenario.model_validate(d)
    from liaison.montecarlo import run_trial

    tr = run_trial(s, 0, seed=2)
    assert set(tr.stages) == {"bank", "handover", "smoother"}
    np.testing.assert_array_equal(tr.J_final, tr.stages["smoother"]["J"])
    assert tr.summary()["J_final"] == tr.J_final.tolist()
    assert abs(tr.crlb_z[0]) < 5 and tr.sigma_J_final[0] == pytest.approx(tr.crlb_sigma_J[0], rel=0.05)


def _noise_free_pass(steps=40):
    s = _short("vesta-j2", steps=steps)
    x0 = initial_true_state(s, [10.0, 100.0])
    dts = np.full(s.steps, s.dt)
    X, _ = trajectory_sensitivities(x0, np.array([J2]), ["J2"], {"J3": 0.0}, dts, MU, RADIUS, 2)
    P0 = np.diag([0.12] * 3 + [7.5e-9] * 3 + [0.12] * 3 + [7.5e-9] * 3)
    return x0, X, dts, P0, np.diag([1e-5, 1e-7])


def test_chi2_limit_is_the_upper_quantile_of_the_fit_cost():
    assert chi2_limit(100, 1, 1e-3) == pytest.approx(chi2.isf(1e-3, 199), rel=1e-12)
    assert chi2_limit(100, 2, 1e-3) == pytest.approx(chi2.isf(1e-3, 198), rel=1e-12)
    assert chi2_limit(100, 1, 0.0) == np.inf


def test_continuation_arcs_grow_by_eighths_from_a_leading_arc_of_at_least_ten_steps():
    assert continuation_arcs(200) == [25, 50, 75, 100, 125, 150, 175, 200]
    assert continuation_arcs(100) == [12, 25, 38, 50, 62, 75, 88, 100]
    assert continuation_arcs(40) == [10, 15, 20, 25, 30, 35, 40]
    assert continuation_arcs(6) == [6]


def test_fit_pass_without_the_test_is_the_single_fit_from_the_final_state():
    s = _short("vesta-j2", steps=40)
    sim = simulate(s, trial_rng(5, 0))
    cfg = FilterConfig.from_scenario(s)
    dts = np.diff(sim.t)
    rng = np.random.default_rng(2)
    filter_x = sim.x_true + rng.standard_normal(sim.x_true.shape) * np.r_[[0.01] * 3, [1e-5] * 3] [np.r_[0:6, 0:6]]
    J = np.array([1.001 * J2])
    found = fit_pass(sim.z, dts, sim.x0_est, sim.P0, filter_x, J, ["J2"], {"J3": 0.0}, MU, RADIUS, cfg.R,
                     s.propagator_substeps, alpha=0.0)
    start = back_propagate(filter_x[-1], J, ["J2"], {"J3": 0.0}, dts, MU, RADIUS, s.propagator_substeps)
    single = smooth(sim.z, dts, sim.x0_est, sim.P0, start, J, ["J2"], {"J3": 0.0}, MU, RADIUS, cfg.R,
                    s.propagator_substeps)
    assert found.accepted and found.starts == 1 and found.limit == np.inf
    np.testing.assert_array_equal(found.fit.J, single.J)
    np.testing.assert_array_equal(found.fit.x0, single.x0)


def test_fit_pass_restarts_from_a_leading_arc_when_the_first_fit_fails_the_test():
    """A filter whose final state is far off (the back-propagated start is kilometres away
    after amplification) but whose mid-pass state is right: the first fit fails the
    chi-square test, a later start passes it and recovers the truth."""
    x0, X, dts, P0, R = _noise_free_pass()
    filter_x = np.vstack([x0, X])  # (K + 1, 12): t0, then after each step
    filter_x[-1, :3] += 40.0  # km
    filter_x[-1, 6:9] -= 40.0
    first = smooth(range_rangerate(X), dts, x0, P0,
                   back_propagate(filter_x[-1], np.array([J2]), ["J2"], {"J3": 0.0}, dts, MU, RADIUS, 2),
                   np.array([J2]), ["J2"], {"J3": 0.0}, MU, RADIUS, R, 2)
    limit = chi2_limit(len(dts), 1, 1e-3)
    assert first.cost > limit  # the premise: from this start the single fit misses the minimum
    found = fit_pass(range_rangerate(X), dts, x0, P0, filter_x, np.array([J2]), ["J2"], {"J3": 0.0}, MU, RADIUS, R, 2,
                     alpha=1e-3)
    assert found.accepted and found.starts == 2 and found.fit.cost <= found.limit == pytest.approx(limit)
    assert abs(found.fit.J[0] - J2) < 1e-3 * found.fit.sigma_J[0]


def test_no_start_passing_the_test_leaves_the_filter_answer_as_the_pipeline_answer():
    """Measurements 3x noisier than the filter's R: no fit can pass the chi-square test, every
    start is tried, the lowest-cost fit is reported as the rejected smoother stage, and the
    pipeline's answer is the onboard one."""
    s = _short("vesta-j2", steps=40)
    sim = simulate(s, trial_rng(4, 0))
    cfg = FilterConfig.from_scenario(s)
    truth_z = range_rangerate(sim.x_true[1:])
    z = truth_z + 3.0 * (sim.z - truth_z)
    res = estimate(sim.t[1:], z, sim.x0_est, sim.P0, cfg)
    st = res.stages["smoother"]
    assert not st["accepted"] and st["starts"] == 2 and st["chi2"] > st["chi2_limit"]
    onboard = res.stages["handover" if "handover" in res.stages else "bank"]["J"]
    np.testing.assert_array_equal(res.J_final, onboard)
    assert not np.array_equal(res.J_final, st["J"])


def test_fit_pass_takes_the_warm_start_of_lowest_chi_square():
    """A warm start (an earlier fit's (x0, J) at t0) is fitted too, and the fit of lower
    chi-square wins and is tested like the others: filter states 200 km off everywhere
    defeat both of the filter's own starts, and a warm start at the truth recovers it."""
    x0, X, dts, P0, R = _noise_free_pass()
    z = range_rangerate(X)
    filter_x = np.vstack([x0, X])
    filter_x[:, :3] += 200.0  # km
    filter_x[:, 6:9] -= 200.0
    args = (z, dts, x0, P0, filter_x, np.array([J2]), ["J2"], {"J3": 0.0}, MU, RADIUS, R, 2)
    cold = fit_pass(*args, alpha=1e-3)
    assert not cold.accepted and cold.starts == 2  # the premise: the filter's own starts miss the minimum
    warm = fit_pass(*args, alpha=1e-3, warm_starts=[(x0, np.array([J2]))])
    assert warm.accepted and warm.starts == 3 and warm.fit.cost < cold.fit.cost
    assert abs(warm.fit.J[0] - J2) < 1e-3 * warm.fit.sigma_J[0]
    np.testing.assert_allclose(warm.fit.x0, x0, atol=1e-6)
    # from the cold answer (20 iterations, not yet converged): the fit goes on down, and the
    # answer is the lower of the two, whichever it is
    same = fit_pass(*args, alpha=1e-3, warm_starts=[(cold.fit.x0, cold.fit.J)])
    direct = smooth(z, dts, x0, P0, cold.fit.x0, cold.fit.J, ["J2"], {"J3": 0.0}, MU, RADIUS, R, 2)
    assert same.starts == 3 and not same.accepted
    assert same.fit.cost == min(cold.fit.cost, direct.cost) < cold.fit.cost
