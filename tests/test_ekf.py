"""The extended Kalman filter (liaison.ekf): its analytic transition matrix and measurement
Jacobian against finite differences of the UKF's own propagator and measurement, its
update against the closed-form Kalman update, the bank against a loop of single
filters, the EKF against the UKF at negligible nonlinearity, and the scenario switch
``estimator.filter = "ekf"`` end to end."""

import numpy as np
import pytest
from pydantic import ValidationError

from conftest import small_scenario
from liaison import augmented, ekf, ukf, variational
from liaison.dynamics import process_noise, propagate_components
from liaison.estimator import FilterConfig, bank
from liaison.measurements import range_rangerate
from liaison.montecarlo import run_trial
from liaison.scenario import Scenario
from liaison.simulate import simulate, trial_rng

# finite-difference steps: about 1e-5 of the states' scale (positions ~400 km, velocities ~1 km/s)
H_STATE = np.r_[np.full(3, 1e-3), np.full(3, 1e-6), np.full(3, 1e-3), np.full(3, 1e-6)]


@pytest.fixture(scope="module")
def case():
    s = small_scenario()
    sim = simulate(s, trial_rng(0, 0))
    return s, sim


def _propagate(s, x, J2, J3):
    """The UKF's propagator (liaison.dynamics.propagate_components, the kernel its sigma
    points go through) on a batch of two-spacecraft states (N, 12)."""
    n = x.shape[0]
    sc = np.ascontiguousarray(np.concatenate([x[:, 0:6], x[:, 6:12]]).T)
    r, v = propagate_components(sc[:3].copy(), sc[3:].copy(), s.dt, s.body.mu, s.body.radius,
                                np.tile(J2, 2), np.tile(J3, 2), s.propagator_substeps)
    m = np.concatenate([r, v]).T
    return np.concatenate([m[:n], m[n:]], axis=1)


def _states(sim, n):
    """n two-spacecraft states spread along the trial's true trajectory (periapsis passes included)."""
    idx = np.linspace(0, sim.x_true.shape[0] - 1, n).astype(int)
    return sim.x_true[idx]


def test_step_with_stm_propagates_like_the_ukf_and_its_stm_is_the_finite_difference(case):
    """Mean: the same RKN8 step as the UKF's propagator to round-off (1e-12 relative).
    Phi and dX/dJ (J2 and J3 columns): central differences of that propagator, to 1e-7
    relative to each block's largest entry (the differences' truncation and round-off
    errors are about 1e-10 here)."""
    s, sim = case
    x = _states(sim, 6)
    n = x.shape[0]
    J2, J3 = np.linspace(0.02, 0.04, n), np.linspace(-4e-3, -2e-3, n)
    X, Phi, dXdJ = variational.step_with_stm(x, s.dt, s.body.mu, s.body.radius, J2, J3, s.propagator_substeps,
                                             ("J2", "J3"))
    ref = _propagate(s, x, J2, J3)
    np.testing.assert_allclose(X, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    FD = np.empty((n, 12, 12))
    for j in range(12):
        e = np.zeros(12)
        e[j] = H_STATE[j]
        FD[:, :, j] = (_propagate(s, x + e, J2, J3) - _propagate(s, x - e, J2, J3)) / (2 * H_STATE[j])
    for blk in (np.s_[0:6, 0:6], np.s_[6:12, 6:12], np.s_[0:3, 3:6], np.s_[9:12, 6:9]):
        np.testing.assert_allclose(Phi[:, blk[0], blk[1]], FD[:, blk[0], blk[1]], rtol=0,
                                   atol=1e-7 * np.abs(FD[:, blk[0], blk[1]]).max())
    assert np.all(Phi[:, 0:6, 6:12] == 0) and np.all(Phi[:, 6:12, 0:6] == 0)  # the spacecraft do not interact
    for c, (d2, d3) in enumerate(((1e-6, 0.0), (0.0, 1e-6))):
        fd = (_propagate(s, x, J2 + d2, J3 + d3) - _propagate(s, x, J2 - d2, J3 - d3)) / (2e-6)
        np.testing.assert_allclose(dXdJ[:, :, c], fd, rtol=0, atol=1e-7 * np.abs(fd).max())
        assert np.abs(fd).max() > 1.0  # km per unit J: the columns are not trivially zero
    # the column order follows ``names``
    _, _, only_j3 = variational.step_with_stm(x, s.dt, s.body.mu, s.body.radius, J2, J3, s.propagator_substeps,
                                              ("J3",))
    np.testing.assert_array_equal(only_j3[:, :, 0], dXdJ[:, :, 1])


def test_measurement_jacobian_is_the_finite_difference(case):
    _, sim = case
    x = _states(sim, 5)
    H = variational.measurement_jacobian(x)
    FD = np.empty_like(H)
    for j in range(12):
        e = np.zeros(12)
        e[j] = H_STATE[j]
        FD[:, :, j] = (range_rangerate(x + e) - range_rangerate(x - e)) / (2 * H_STATE[j])
    for row in range(2):
        np.testing.assert_allclose(H[:, row], FD[:, row], rtol=0, atol=1e-8 * np.abs(FD[:, row]).max())


def _spd(rng, n, scale):
    A = rng.standard_normal((n, n))
    return scale * (A @ A.T + n * np.eye(n)) / n


def test_update_of_a_linear_measurement_is_the_closed_form_kalman_update():
    """z = H x + v: the EKF update is the Kalman update, and the Joseph form equals
    P - K S K^T; the log-likelihood is log N(e; 0, S)."""
    rng = np.random.default_rng(3)
    M, L = 4, 14
    x = rng.standard_normal((M, L))
    P = np.stack([_spd(rng, L, 0.5) for _ in range(M)])
    H = rng.standard_normal((M, 2, L))
    R = np.diag([0.3, 0.02])
    z = rng.standard_normal(2)
    up = ekf.update_linear(x, P, np.einsum("mij,mj->mi", H, x), H, z, R)
    for m in range(M):
        S = H[m] @ P[m] @ H[m].T + R
        K = P[m] @ H[m].T @ np.linalg.inv(S)
        e = z - H[m] @ x[m]
        np.testing.assert_allclose(up.S[m], S, rtol=1e-12)
        np.testing.assert_allclose(up.x[m], x[m] + K @ e, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(up.P[m], P[m] - K @ S @ K.T, rtol=1e-9, atol=1e-12)
        logpdf = -0.5 * (e @ np.linalg.solve(S, e) + np.log(np.linalg.det(S)) + 2 * np.log(2 * np.pi))
        assert up.loglik[m] == pytest.approx(logpdf, rel=1e-12)
    # the same model linearised at another point gives the same update (h is linear)
    x_lin = x + rng.standard_normal((M, L))
    moved = ekf.update_linear(x, P, np.einsum("mij,mj->mi", H, x_lin), H, z, R, x_lin=x_lin)
    np.testing.assert_allclose(moved.x, up.x, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(moved.innovation, up.innovation, rtol=1e-11, atol=1e-12)


def _bank_inputs(case, M=5, scale=1.0):
    s, sim = case
    rng = np.random.default_rng(5)
    x = sim.x0_est + scale * 0.05 * rng.standard_normal((M, 12)) * np.tile(np.r_[np.ones(3), 1e-3 * np.ones(3)], 2)
    P = np.tile(scale ** 2 * sim.P0, (M, 1, 1))
    J2, J3 = np.linspace(0.025, 0.038, M), np.zeros(M)
    Q = process_noise(s.dt, s.process_noise.spectral_density)
    Rm = np.diag([s.measurement_noise.range_variance, s.measurement_noise.range_rate_variance])
    return s, sim, x, P, J2, J3, Q, Rm


def test_ekf_bank_is_a_loop_of_single_ekfs_and_the_textbook_equations(case):
    s, sim, x, P, J2, J3, Q, Rm = _bank_inputs(case)
    bank = ekf.bank_step(x, P, s.dt, J2, J3, s.body.mu, s.body.radius, Q, Rm, sim.z[0], None, s.propagator_substeps)
    assert bank.repairs == 0
    for m in range(x.shape[0]):
        one = ekf.bank_step(x[m:m + 1], P[m:m + 1], s.dt, J2[m:m + 1], J3[m:m + 1], s.body.mu, s.body.radius, Q,
                            Rm, sim.z[0], None, s.propagator_substeps)
        for a, b in ((bank.x_pred, one.x_pred), (bank.P_pred, one.P_pred), (bank.post.x, one.post.x),
                     (bank.post.P, one.post.P), (bank.post.S, one.post.S), (bank.post.loglik, one.post.loglik),
                     (bank.post.innovation, one.post.innovation)):
            np.testing.assert_allclose(a[m], b[0], rtol=1e-12, atol=1e-14)
        # textbook EKF with the finite-difference Jacobians of the UKF's own maps
        Phi = np.empty((12, 12))
        for j in range(12):
            e = np.zeros(12)
            e[j] = H_STATE[j]
            Phi[:, j] = (_propagate(s, (x[m] + e)[None], J2[m:m + 1], J3[m:m + 1])
                         - _propagate(s, (x[m] - e)[None], J2[m:m + 1], J3[m:m + 1]))[0] / (2 * H_STATE[j])
        xp = _propagate(s, x[m][None], J2[m:m + 1], J3[m:m + 1])[0]
        Pp = Phi @ P[m] @ Phi.T + Q
        Hm = variational.measurement_jacobian(xp)
        S = Hm @ Pp @ Hm.T + Rm
        K = Pp @ Hm.T @ np.linalg.inv(S)
        np.testing.assert_allclose(bank.x_pred[m], xp, rtol=1e-12)
        np.testing.assert_allclose(bank.P_pred[m], Pp, rtol=1e-5, atol=1e-7 * np.abs(Pp).max())
        np.testing.assert_allclose(bank.post.x[m], xp + K @ (sim.z[0] - range_rangerate(xp)), rtol=1e-9)


def test_ekf_and_ukf_agree_when_the_covariance_is_tiny(case):
    """With P0 scaled by 1e-8 (sigmas of 2e-5 km and 5e-9 km/s) the maps are linear over
    the uncertainty: five bank steps of both filters give the same means (to 1e-3 of each
    component's sigma), covariances (1e-4 relative) and log-likelihoods (1e-6 relative)."""
    s, sim, x, P, J2, J3, Q, Rm = _bank_inputs(case, scale=1e-4)
    W = ukf.Weights(L=12, alpha=1.0, beta=2.0, kappa=0.0)
    xe, Pe, xu, Pu = x, P, x.copy(), P.copy()
    for k in range(5):
        e = ekf.bank_step(xe, Pe, s.dt, J2, J3, s.body.mu, s.body.radius, Q, Rm, sim.z[k], W, s.propagator_substeps)
        u = bank.zonal_bank_step(xu, Pu, s.dt, J2, J3, s.body.mu, s.body.radius, Q, Rm, sim.z[k], W, s.propagator_substeps)
        sig = np.sqrt(np.diagonal(u.post.P, axis1=1, axis2=2))
        assert np.all(np.abs(e.x_pred - u.x_pred) < 1e-3 * np.sqrt(np.diagonal(u.P_pred, axis1=1, axis2=2)))
        assert np.all(np.abs(e.post.x - u.post.x) < 1e-3 * sig)
        np.testing.assert_allclose(e.post.P, u.post.P, rtol=0, atol=1e-4 * np.abs(u.post.P).max())
        np.testing.assert_allclose(np.diagonal(e.post.P, axis1=1, axis2=2), np.diagonal(u.post.P, axis1=1, axis2=2),
                                   rtol=1e-4)
        np.testing.assert_allclose(e.post.loglik, u.post.loglik, rtol=1e-6)
        xe, Pe, xu, Pu = e.post.x, e.post.P, u.post.x, u.post.P


def test_augmented_ekf_step_matches_the_augmented_ukf_at_tiny_covariance(case):
    """The augmented step [x, J] (J in the dynamics, dX/dJ in the transition matrix):
    the same contract as liaison.augmented.augmented_step, and at a tiny covariance the
    same answer as the unscented one (which sees dX/dJ only through its sigma points)."""
    s, sim = case
    cfg = augmented.AugmentedConfig(names=("J2",), fixed={"J3": 0.0},
                                    weights=augmented.augmented_weights(1, 1.0, 2.0, 0.0))
    a = np.r_[sim.x0_est, 0.03]
    Pxx, sJ2 = 1e-8 * sim.P0, (1e-6) ** 2
    g = 0.5 * np.sqrt(np.diag(Pxx) / sJ2)  # x = x0 + g (J - J0) + noise: a positive-definite cross-covariance
    P = np.block([[Pxx + np.outer(g, g) * sJ2, g[:, None] * sJ2], [g[None, :] * sJ2, np.array([[sJ2]])]])
    Q = process_noise(s.dt, s.process_noise.spectral_density)
    Rm = np.diag([s.measurement_noise.range_variance, s.measurement_noise.range_rate_variance])
    out_e = ekf.augmented_step(a, P, s.dt, s.body.mu, s.body.radius, Q, Rm, sim.z[0], cfg, s.propagator_substeps)
    out_u = augmented.augmented_step(a, P, s.dt, s.body.mu, s.body.radius, Q, Rm, sim.z[0], cfg,
                                     s.propagator_substeps)
    assert len(out_e) == len(out_u) == 6 and out_e[4] is False and out_e[5] == 0
    sig = np.sqrt(np.diag(out_u[1]))
    assert np.all(np.abs(out_e[0] - out_u[0]) < 1e-3 * sig)
    np.testing.assert_allclose(np.diag(out_e[1]), np.diag(out_u[1]), rtol=1e-4)
    np.testing.assert_allclose(out_e[2].P, out_u[2].P, rtol=0, atol=1e-4 * np.abs(out_u[2].P).max())
    # the iterated EKF at a tiny covariance converges to the same update
    it = ekf.augmented_step(a, P, s.dt, s.body.mu, s.body.radius, Q, Rm, sim.z[0], cfg, s.propagator_substeps,
                            iterations=3)
    assert np.all(np.abs(it[0] - out_e[0]) < 1e-3 * sig)


def test_augmented_ekf_gates_like_the_ukf_path(case):
    """The NIS gate and the close-approach gate both keep the prediction."""
    s, sim = case
    cfg = augmented.AugmentedConfig(names=("J2",), fixed={"J3": 0.0},
                                    weights=augmented.augmented_weights(1, 1.0, 2.0, 0.0))
    a = np.r_[sim.x0_est, 0.03]
    P = np.diag(np.r_[np.diag(sim.P0), 1e-6])
    Q = process_noise(s.dt, s.process_noise.spectral_density)
    Rm = np.diag([s.measurement_noise.range_variance, s.measurement_noise.range_rate_variance])
    args = (a, P, s.dt, s.body.mu, s.body.radius, Q, Rm, sim.z[0], cfg, s.propagator_substeps)
    free = ekf.augmented_step(*args)
    e, S = free[3].innovation[0], free[3].S[0]
    nis = float(e @ np.linalg.solve(S, e))
    kept = ekf.augmented_step(*args, nis_gate=0.5 * nis)
    assert kept[4] is True and np.array_equal(kept[0], free[2].x[0]) and np.array_equal(kept[1], free[2].P[0])
    assert ekf.augmented_step(*args, nis_gate=2.0 * nis)[4] is False
    rho = range_rangerate(free[2].x[0, :12])[0]
    P_rel = free[2].P[0, 0:3, 0:3] + free[2].P[0, 6:9, 6:9] - 2 * free[2].P[0, 0:3, 6:9]
    edge = rho / np.sqrt(np.trace(P_rel))  # the gate (sigmas) at which this prediction sits on the boundary
    assert ekf.augmented_step(*args, gate=1.1 * edge)[4] is True
    assert ekf.augmented_step(*args, gate=0.9 * edge)[4] is False


def _ekf_scenario(handover=True, **kw):
    d = small_scenario(**kw).model_dump()
    d["estimator"]["filter"] = "ekf"
    if not handover:
        d["estimator"]["handover"] = "none"
    return Scenario.model_validate(d)


def test_scenario_selects_the_ekf_and_a_trial_runs_end_to_end_with_and_without_handover():
    bank_only = _ekf_scenario(handover=False, steps=20, count=20)
    assert bank_only.estimator.filter == "ekf" and FilterConfig.from_scenario(bank_only).filter == "ekf"
    tr = run_trial(bank_only, 0, seed=2)
    assert tr.handover_step < 0 and np.all(np.isfinite(tr.J_est)) and np.all(np.isfinite(tr.nees))
    assert tr.repairs == 0
    ukf_twin = run_trial(bank_only.model_copy(update={"estimator": bank_only.estimator.model_copy(
        update={"filter": "ukf"})}), 0, seed=2)
    assert not np.array_equal(tr.J_est, ukf_twin.J_est)  # the switch changes the filter...
    np.testing.assert_array_equal(tr.J_true, ukf_twin.J_true)  # ...on the same simulated trial
    handed = run_trial(_ekf_scenario(steps=30, count=30), 0, seed=2)
    assert 0 < handed.handover_step < 30
    assert set(handed.stages) == {"bank", "handover", "smoother"}
    assert np.all(np.isfinite(handed.J_est)) and np.all(handed.sigma_J[handed.handover_step + 1:] > 0)


def test_default_filter_is_the_ukf_and_unknown_names_are_rejected_naming_the_field():
    assert small_scenario().estimator.filter == "ukf"
    d = small_scenario().model_dump()
    d["estimator"]["filter"] = "kalman"
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(d)
    locs = [e["loc"] for e in info.value.errors()]
    assert ("estimator", "filter") in locs


def test_the_service_answers_422_naming_the_filter_field(tmp_path):
    from fastapi.testclient import TestClient

    from app.core.config import get_settings
    from app.main import create_app
    from app.migrate import upgrade
    from service_utils import small_scenario as service_scenario

    settings = get_settings(data_dir=tmp_path / "data", lease_s=5, poll_s=0.05, flush_s=0.05)
    upgrade(settings)
    sc = service_scenario()
    sc.setdefault("estimator", {})["filter"] = "kalman"
    with TestClient(create_app(settings), headers={"X-Requested-With": "tests"}) as c:
        r = c.post("/api/scenarios", json=sc)
        assert r.status_code == 422
        assert r.json()["detail"][0]["field"] == "scenario.estimator.filter"
        sc["estimator"]["filter"] = "ekf"
        ok = c.post("/api/scenarios", json=sc)
        assert ok.status_code in (200, 201), ok.text


def test_bench_times_both_bank_filters_in_one_run():
    from liaison.bench import bench_filters

    out = bench_filters(small_scenario(), steps=2, repeats=1)
    assert out["ukf_bank_microseconds_per_hypothesis_step"] > 0 and out["ekf_bank_microseconds_per_hypothesis_step"] > 0
    assert out["ekf_over_ukf_cost"] == pytest.approx(out["ekf_bank_microseconds_per_hypothesis_step"]
                                                     / out["ukf_bank_microseconds_per_hypothesis_step"])
