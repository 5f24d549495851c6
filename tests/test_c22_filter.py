"""The filters' model rotates (issue 12, point 3): a bank whose model has C22/S22 propagates
in the turning field, the hand-over filter carries the off-grid coefficients in its state,
and the paper's presets are bit-identical to the engine before this change."""

import hashlib

import numpy as np
import pytest

from liaison import _kernels, augmented
from liaison.estimator import handover
from liaison.dynamics import process_noise, propagate
from liaison.estimator import FilterConfig, estimate, rotating_bank_step, rotating_bank_step_numpy
from liaison.montecarlo import run_trial
from liaison.catalog import get_preset, paper_method
from liaison.scenario import Scenario
from liaison.simulate import simulate, trial_rng


def c22_scenario(count=40, coordinates="elements", **changes) -> Scenario:
    """vesta-mismatch's rotating truth, a J2-only grid, estimating J2, C22, S22 (no smoother)."""
    d = get_preset("vesta-mismatch").model_dump()
    d["mmae"]["grids"].pop("J3")
    d["mmae"]["grids"]["J2"]["count"] = count
    d["estimator"].update(estimate=["J2", "C22", "S22"], smoother=False,
                          priors={"C22": {"mean": 0.0, "sigma": 5e-3}, "S22": {"mean": 0.0, "sigma": 5e-3}})
    d["estimator"]["handover"]["coordinates"] = coordinates
    d.update(changes)
    return Scenario.model_validate(d)


# --- bit-identity of the paper's presets ----------------------------------------------------------

def _digest(tr) -> str:
    h = hashlib.sha256()
    for name in ("x_est", "P_diag", "J_est", "sigma_J", "psi", "nees", "nis", "J_final", "sigma_J_final",
                 "crlb_sigma_J"):
        h.update(np.ascontiguousarray(getattr(tr, name), dtype=float).tobytes())
    return h.hexdigest()


def _short(name: str, method: str) -> Scenario:
    d = get_preset(name).model_dump()
    d["steps"] = {"ceres-j2": 60, "vesta-j2": 60, "vesta-j2j3": 80}[name]
    d["duration_periods"] = {"ceres-j2": 1.2, "vesta-j2": 1.2, "vesta-j2j3": 1.6}[name]
    for g in d["mmae"]["grids"].values():
        g["count"] = 8 if name == "vesta-j2j3" else 40
    # the default as it was at the reference commit: the batch start and the pass check came later
    d["estimator"]["handover"].update(restart="none", pass_check=False)
    s = Scenario.model_validate(d)
    return paper_method(s) if method == "paper" else s


# One trial's answer (seed 3, trial 0) computed with the engine of commit 7643366, before the
# estimated set existed. (At the merge the sha256 of every array of these trials was checked
# equal to that engine's on the development machine; the figures are kept rather than the
# digests, since the last bits can differ between machines.)
BEFORE = {'ceres-j2/default': {'J_final': [0.011857406364433463],
                      'nees_sum': 503.6757696288529,
                      'psi_sum': 893.3980957358112,
                      'sigma_J_final': [8.379885198521675e-06],
                      'x_final': [-328.6691510708173,
                                  -518.3934305863714,
                                  -527.8473934113972,
                                  0.26961544539764415,
                                  -0.02980534571241643,
                                  -0.019513334979479605,
                                  -708.7024141819039,
                                  -703.3747355891932,
                                  -39.08209639704511,
                                  -0.10003596494416576,
                                  0.11176753015776462,
                                  -0.14976903953046017]},
 'ceres-j2/paper': {'J_final': [0.01180766090253675],
                    'nees_sum': 599.561254114502,
                    'psi_sum': 2246.7732311183554,
                    'sigma_J_final': [0.00010540510696234294],
                    'x_final': [-328.69838625982317,
                                -518.4498882244244,
                                -527.7541077700087,
                                0.2696201408739663,
                                -0.029787008558642893,
                                -0.019547322008850423,
                                -708.6569368351384,
                                -703.3941717549606,
                                -38.9166709165907,
                                -0.10005742683181686,
                                0.11175050848248944,
                                -0.14977106984968974]},
 'vesta-j2/default': {'J_final': [0.031787504979949734],
                      'nees_sum': 436.9600316874337,
                      'psi_sum': 830.5127345220538,
                      'sigma_J_final': [2.101093078862387e-05],
                      'x_final': [-136.25624961641202,
                                  -259.19829179529825,
                                  -270.14700567610873,
                                  0.20335224861510381,
                                  -0.02090666093181416,
                                  0.005844513792233659,
                                  -347.74403809574653,
                                  -353.26349520407035,
                                  -54.71103109039217,
                                  -0.06932687836870473,
                                  0.08936810429844294,
                                  -0.11073000849447452]},
 'vesta-j2/paper': {'J_final': [0.031801406497141554],
                    'nees_sum': 603.2395493149412,
                    'psi_sum': 3237.829668686728,
                    'sigma_J_final': [3.9285958223350535e-05],
                    'x_final': [-136.2447048894988,
                                -259.18656621201734,
                                -270.15424207780234,
                                0.20335587946101677,
                                -0.020892669902538744,
                                0.0058423400713184465,
                                -347.72149321125414,
                                -353.3116551924783,
                                -54.73369413465361,
                                -0.06933776432413151,
                                0.08936551050504331,
                                -0.11071515019029657]},
 'vesta-j2j3/default': {'J_final': [0.03178679382719216, -0.003313190565175483],
                        'nees_sum': 7258.658995000865,
                        'psi_sum': 1762.8945181284312,
                        'sigma_J_final': [9.379766097692735e-06, 1.0465069419270173e-05],
                        'x_final': [-95.19162783613781,
                                    268.8036385935406,
                                    236.31130145784314,
                                    -0.2172852065707065,
                                    0.02982864626366941,
                                    -0.018104062081142833,
                                    -6.819342644507078,
                                    261.2797350152241,
                                    -157.15158540596855,
                                    0.21166975398644072,
                                    0.036356590199033346,
                                    0.15189767455155637]},
 'vesta-j2j3/paper': {'J_final': [0.026826959797212092, -0.011961572244552457],
                      'nees_sum': 2663382816.0390434,
                      'psi_sum': 1454.663912021613,
                      'sigma_J_final': [2.8329779231003272e-09, 5.988265439070439e-15],
                      'x_final': [-122.3609695069685,
                                  259.37698983845416,
                                  240.20685929641544,
                                  -0.21954345538987569,
                                  0.004588035042915843,
                                  -0.011906457259733343,
                                  -36.760950280209656,
                                  257.8235419808618,
                                  -154.62451069727493,
                                  0.20894859396722748,
                                  0.061003777981087144,
                                  0.15436719665073267]}}


@pytest.mark.parametrize("key", sorted(BEFORE))
def test_paper_presets_give_the_engine_before_s_answers(key):
    """Default pipeline (hand-over in elements, smoother) and the paper's method; the
    paper's presets do not rotate and estimate J only, so nothing of this change may move
    their answers beyond round-off."""
    name, method = key.split("/")
    tr = run_trial(_short(name, method), 0, seed=3)
    ref = BEFORE[key]
    np.testing.assert_allclose(tr.J_final, ref["J_final"], rtol=1e-9)
    np.testing.assert_allclose(tr.sigma_J_final, ref["sigma_J_final"], rtol=1e-7)
    np.testing.assert_allclose(tr.x_est[-1], ref["x_final"], rtol=0, atol=1e-7)
    assert np.sum(tr.nees) == pytest.approx(ref["nees_sum"], rel=1e-7)
    assert np.nansum(tr.psi) == pytest.approx(ref["psi_sum"], rel=1e-7)


def test_an_explicit_estimated_set_equal_to_the_grid_changes_nothing():
    s = _short("vesta-j2j3", "default")
    d = s.model_dump()
    d["estimator"]["estimate"] = ["J2", "J3"]
    a, b = run_trial(s, 1, seed=4), run_trial(Scenario.model_validate(d), 1, seed=4)
    assert _digest(a) == _digest(b)


# --- the rotating bank ---------------------------------------------------------------------------

def _bank_inputs(M=5, seed=0):
    s = c22_scenario()
    cfg = FilterConfig.from_scenario(s)
    rng = np.random.default_rng(seed)
    sim = simulate(s, trial_rng(2, 0))
    x = sim.x0_est + 0.1 * rng.standard_normal((M, 12)) * np.array([1, 1, 1, 1e-3, 1e-3, 1e-3] * 2)
    P = np.tile(sim.P0, (M, 1, 1))
    model = (np.linspace(0.02, 0.04, M), np.full(M, -3e-3), np.linspace(1e-3, 4e-3, M), np.full(M, 5e-4))
    return s, cfg, sim, x, P, model, process_noise(s.dt, s.process_noise.spectral_density)


@pytest.mark.skipif(not _kernels.AVAILABLE, reason="compares the compiled kernel with the NumPy path")
def test_the_compiled_rotating_bank_step_is_the_numpy_reference():
    s, cfg, sim, x, P, model, Q = _bank_inputs()
    t = 7 * s.dt
    fast = rotating_bank_step(x, P, s.dt, t, model, Q, sim.z[0], cfg)
    ref = rotating_bank_step_numpy(x, P, s.dt, t, model, Q, sim.z[0], cfg)
    assert np.allclose(fast.x_pred, ref.x_pred, rtol=0, atol=1e-10)
    assert np.allclose(fast.P_pred, ref.P_pred, rtol=1e-7, atol=1e-18)
    assert np.allclose(fast.post.x, ref.post.x, rtol=0, atol=1e-10)
    assert np.allclose(fast.post.P, ref.post.P, rtol=1e-7, atol=1e-18)
    assert np.allclose(fast.post.loglik, ref.post.loglik, rtol=1e-9, atol=1e-9)


def test_the_rotating_bank_propagates_each_hypothesis_in_the_turning_field():
    """Each hypothesis' predicted centre is its mean propagated by the rotating propagator
    with its own C22/S22, from the step's start time (a bank that ignored t would be off)."""
    s, cfg, sim, x, P, model, Q = _bank_inputs()
    t = 11 * s.dt
    pred = rotating_bank_step_numpy(x, P, s.dt, t, model, Q, sim.z[0], cfg)
    step = rotating_bank_step(x, P, s.dt, t, model, Q, sim.z[0], cfg)
    J2, J3, C22, S22 = model
    for m in range(x.shape[0]):
        centre = propagate(x[m].reshape(2, 6), s.dt, s.body.mu, s.body.radius, J2[m], J3[m], s.propagator_substeps,
                           C22=C22[m], S22=S22[m], t=t, omega=s.body.omega, W0=s.body.W0).reshape(12)
        assert np.allclose(pred.x_pred[m], step.x_pred[m], atol=1e-9)
        # x_pred is the centre plus the sigma points' mean deviation, which is small here
        assert np.max(np.abs(step.x_pred[m, [0, 1, 2, 6, 7, 8]] - centre[[0, 1, 2, 6, 7, 8]])) < 1e-2
        wrong_t = propagate(x[m].reshape(2, 6), s.dt, s.body.mu, s.body.radius, J2[m], J3[m],
                            s.propagator_substeps, C22=C22[m], S22=S22[m], t=0.0, omega=s.body.omega).reshape(12)
        assert np.max(np.abs(wrong_t - centre)) > 1e-6


def test_the_banks_model_holds_off_grid_coefficients_at_their_prior_mean():
    d = c22_scenario().model_dump()
    d["estimator"]["priors"]["C22"]["mean"] = 2.5e-3
    cfg = FilterConfig.from_scenario(Scenario.model_validate(d))
    J2, J3, C22, S22 = cfg.field_coefficients(cfg.grid.values)
    assert np.array_equal(J2, cfg.grid.values[:, 0]) and np.all(J3 == -3.31055e-3)  # J3 known: the truth
    assert np.all(C22 == 2.5e-3) and np.all(S22 == 0.0)
    assert cfg.names == ("J2", "C22", "S22")


# --- the hand-over with off-grid coefficients ----------------------------------------------------

def test_off_grid_priors_enter_the_augmented_state_uncorrelated():
    a = np.arange(13.0)
    P = np.diag(np.arange(1.0, 14.0))
    P[0, 12] = P[12, 0] = 0.5
    a2, P2 = handover.with_off_grid_priors(a, P, [1e-3, 2e-3], [3e-3, 4e-3])
    assert np.array_equal(a2, np.concatenate([a, [1e-3, 2e-3]])) and P2.shape == (15, 15)
    assert np.array_equal(P2[:13, :13], P) and np.array_equal(P2[13:, 13:], np.diag([9e-6, 16e-6]))
    assert not P2[:13, 13:].any() and not P2[13:, :13].any()


def test_augmented_points_carry_their_own_tesseral_coefficients():
    s = c22_scenario()
    cfg = augmented.AugmentedConfig(names=("J2", "C22", "S22"), fixed={"J3": -3e-3},
                                    weights=augmented.augmented_weights(3, 1.0, 2.0, 0.0), omega=s.body.omega, W0=0.3)
    sim = simulate(s, trial_rng(2, 0))
    chi = np.empty((1, 3, 15))
    chi[0, :, :12] = sim.x_true[0]
    chi[0, :, 12:] = [[0.03, 3e-3, 5e-4], [0.03, 1e-3, -5e-4], [0.03, 0.0, 0.0]]
    out = augmented.propagate_points(chi, s.dt, s.body.mu, s.body.radius, cfg, 2, t=5 * s.dt)
    for p in range(3):
        J2, C22, S22 = chi[0, p, 12:]
        ref = propagate(sim.x_true[0].reshape(2, 6), s.dt, s.body.mu, s.body.radius, J2, -3e-3, 2, C22=C22, S22=S22,
                        t=5 * s.dt, omega=s.body.omega, W0=0.3).reshape(12)
        assert np.allclose(out[0, p, :12], ref, rtol=0, atol=1e-12)
        assert np.array_equal(out[0, p, 12:], chi[0, p, 12:])
    assert np.max(np.abs(out[0, 0, :3] - out[0, 1, :3])) > 1e-6  # the coefficients matter


@pytest.mark.parametrize("coordinates", ["elements", "cartesian"])
def test_the_pipeline_estimates_C22_and_S22_after_the_hand_over(coordinates):
    s = c22_scenario(coordinates=coordinates)
    sim = simulate(s, trial_rng(1, 2))
    est = estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, FilterConfig.from_scenario(s))
    assert est.J_names == ("J2", "C22", "S22") and est.J.shape == (s.steps + 1, 3)
    k = est.handover_step
    assert k is not None and k < s.steps // 4
    assert np.all(est.J[:k + 1, 1] == 0.0) and np.all(est.sigma_J[:k + 1, 1] == 5e-3)  # the bank: the prior
    truth = np.array([s.body.J2, s.body.C22, s.body.S22])
    err = np.abs(est.J[-1] - truth)
    assert np.all(err < 5 * est.sigma_J[-1] + 1e-7), (est.J[-1], est.sigma_J[-1])
    assert np.all(est.sigma_J[-1, 1:] < 1e-5)  # from a 5e-3 prior to a few 1e-7


def test_a_zero_prior_mean_bank_is_the_zonal_bank():
    """With C22 and S22 at a zero prior mean the bank's field is zonal: it runs the zonal
    kernel, and up to the hand-over its records equal a J2-only filter on the same data."""
    s = c22_scenario()
    d = s.model_dump()
    d["estimator"].update(estimate=None, priors={})
    zonal = Scenario.model_validate(d)
    sim = simulate(s, trial_rng(1, 0))
    a = estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, FilterConfig.from_scenario(s))
    b = estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, FilterConfig.from_scenario(zonal))
    k = a.handover_step
    assert k == b.handover_step
    assert np.array_equal(a.x[:k + 1], b.x[:k + 1]) and np.array_equal(a.J[:k + 1, 0], b.J[:k + 1, 0])


def test_the_considered_prior_is_the_linear_estimators_error_covariance():
    """On a linear model z = H_theta theta + H_C C + noise, the batch estimate of theta made with
    C held at its mean has the error B (C - C_mean) + noise: the joint covariance of
    (J - J_hat, C - C_mean) over many draws is handover.considered_prior's."""
    rng = np.random.default_rng(7)
    k, nG, nE = 12, 1, 2
    H = rng.standard_normal((k, 2, 12 + nG + nE))
    R_inv = np.array([4.0, 9.0])
    P0 = np.diag(rng.uniform(0.5, 2.0, 12))
    P_off = np.array([[0.3, 0.05], [0.05, 0.2]])
    Ht, Hc = H[..., :12 + nG], H[..., 12 + nG:]
    F = np.einsum("kai,a,kaj->ij", Ht, R_inv, Ht)
    F[:12, :12] += np.linalg.inv(P0)
    P_grid = np.linalg.inv(F)[12:, 12:]  # the estimate's own covariance (what a bank would report)
    n = 40_000
    theta = np.concatenate([rng.multivariate_normal(np.zeros(12), P0, n), rng.standard_normal((n, nG))], axis=1)
    C = rng.multivariate_normal(np.zeros(nE), P_off, n)
    noise = rng.standard_normal((n, k, 2)) / np.sqrt(R_inv)
    z = np.einsum("kai,ni->nka", Ht, theta) + np.einsum("kai,ni->nka", Hc, C) + noise
    # the estimate with C at its mean 0: prior mean 0 on x0, no prior on J
    g = np.einsum("kai,a,nka->ni", Ht, R_inv, z)
    est = np.linalg.solve(F, g.T).T
    err = np.concatenate([theta[:, 12:] - est[:, 12:], C], axis=1)
    emp = err.T @ err / n
    expected = handover.considered_prior(H, R_inv, P0, P_grid, P_off)
    np.testing.assert_allclose(emp, expected, rtol=0.05, atol=0.02 * np.abs(expected).max())
    assert np.all(np.linalg.eigvalsh(expected) > 0)
    # ignoring the consider term (the bank's own covariance) is overconfident here
    assert expected[0, 0] > 1.5 * P_grid[0, 0]
