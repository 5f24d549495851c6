"""The fused Numba bank step against the NumPy predict + update (the reference path)."""

import numpy as np
import pytest

from liaison import _kernels, ukf
from liaison.dynamics import process_noise
from liaison.estimator import bank
from liaison.catalog import get_preset
from liaison.simulate import simulate, trial_rng

pytestmark = pytest.mark.skipif(not _kernels.AVAILABLE, reason="numba not installed")


def _bank(preset="vesta-j2j3", M=30, steps=3):
    s = get_preset(preset)
    sim = simulate(s, trial_rng(0, 0))
    rng = np.random.default_rng(8)
    J2 = rng.uniform(0.02, 0.04, M)
    J3 = rng.uniform(-0.005, -0.001, M)
    W = ukf.Weights(12, s.ukf.alpha, s.ukf.beta, s.ukf.kappa)
    Q = process_noise(s.dt, s.process_noise.spectral_density)
    Rm = np.diag([s.measurement_noise.range_variance, s.measurement_noise.range_rate_variance])
    x, P = np.tile(sim.x0_est, (M, 1)), np.tile(sim.P0, (M, 1, 1))
    for k in range(steps):  # correlated, shrunk covariances, as in a running bank
        st = bank.zonal_bank_step_numpy(x, P, s.dt, J2, J3, s.body.mu, s.body.radius, Q, Rm, sim.z[k], W, 2)
        x, P = st.post.x, st.post.P
    return s, sim, x, P, J2, J3, W, Q, Rm, steps


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def test_fused_step_equals_numpy_step():
    s, sim, x, P, J2, J3, W, Q, Rm, k = _bank()
    args = (x, P, s.dt, J2, J3, s.body.mu, s.body.radius, Q, Rm, sim.z[k], W, 2)
    fused, ref = bank.zonal_bank_step(*args), bank.zonal_bank_step_numpy(*args)
    assert fused.repairs == ref.repairs == 0
    sigma = np.sqrt(np.diagonal(ref.post.P, axis1=1, axis2=2))
    assert np.max(np.abs(fused.post.x - ref.post.x) / sigma) < 1e-7
    assert np.max(np.abs(fused.x_pred - ref.x_pred)) < 1e-9  # km, km/s
    corr = np.sqrt(np.einsum("mii,mjj->mij", ref.post.P, ref.post.P))
    assert np.max(np.abs(fused.post.P - ref.post.P) / corr) < 1e-7
    assert np.max(np.abs(fused.P_pred - ref.P_pred) / np.sqrt(np.einsum("mii,mjj->mij", ref.P_pred, ref.P_pred))) < 1e-9
    assert _rel(fused.post.S, ref.post.S) < 1e-9 and _rel(fused.post.z_pred, ref.post.z_pred) < 1e-12
    assert np.max(np.abs(fused.post.loglik - ref.post.loglik)) < 1e-6


def test_failed_cholesky_goes_to_the_repairing_path():
    s, sim, x, P, J2, J3, W, Q, Rm, k = _bank(M=6, steps=1)
    P = P.copy()
    P[2] -= 2 * np.outer(np.eye(12)[4], np.eye(12)[4]) * P[2, 4, 4]  # make one covariance indefinite
    st = bank.zonal_bank_step(x, P, s.dt, J2, J3, s.body.mu, s.body.radius, Q, Rm, sim.z[k], W, 2)
    assert st.repairs == 1
    for a in (st.x_pred, st.P_pred, st.post.x, st.post.P, st.post.loglik):
        assert np.all(np.isfinite(a))
    ok = [0, 1, 3, 4, 5]
    ref = bank.zonal_bank_step_numpy(x[ok], P[ok], s.dt, J2[ok], J3[ok], s.body.mu, s.body.radius, Q, Rm, sim.z[k], W, 2)
    assert np.max(np.abs(st.post.x[ok] - ref.post.x)) < 1e-6


@pytest.mark.parametrize("iterations", [1, 3])
def test_iterated_bank_update_kernel_equals_numpy_reference(iterations):
    """The compiled iterated update of every hypothesis against liaison.ukf's NumPy path."""
    from liaison import ukf
    rng = np.random.default_rng(11)
    M = 20
    base = np.array([300.0, 0, 50, 0, 0.24, 0.1, 250.0, 100, -30, 0.05, 0.2, 0.0])
    x_pred = base + rng.normal(size=(M, 12)) * np.array([1, 1, 1, 1e-3, 1e-3, 1e-3] * 2)
    F = rng.normal(size=(M, 12, 12))
    P_pred = F @ F.transpose(0, 2, 1) * 1e-3 + np.eye(12) * 1e-4
    x_post, P_post = x_pred + rng.normal(size=(M, 12)) * 1e-2, P_pred * 0.5
    z, Rm = np.array([np.linalg.norm(base[:3] - base[6:9]), 0.01]), np.diag([1e-6, 1e-12])
    fast = ukf.iterated_bank_update(x_pred, P_pred, x_post, P_post, z, Rm, iterations)
    ref = ukf.iterated_bank_update_numpy(x_pred, P_pred, x_post, P_post, z, Rm, iterations)
    sigma = np.sqrt(np.einsum("mii->mi", ref[1]))
    assert np.max(np.abs(fast[0] - ref[0]) / sigma) < 1e-6
    np.testing.assert_allclose(fast[1], ref[1], rtol=1e-8, atol=1e-12 * np.abs(ref[1]).max())
    np.testing.assert_allclose(fast[0], ref[0], rtol=1e-10, atol=1e-13)


def _kernel_args(s, sim, x, P, J2, J3, W, Q, Rm, k):
    from liaison.dynamics import RKN_A, RKN_B, RKN_BBAR, RKN_C
    return (x, P, J2, J3, np.asarray(sim.z[k], float), float(s.dt), float(s.body.mu), float(s.body.radius), Q, Rm,
            W.spread, W.w, W.extra, 2, RKN_A, RKN_C, RKN_B, RKN_BBAR)


@pytest.mark.parametrize("M", [30, 32, 7])
def test_lane_kernel_equals_per_hypothesis_kernel_to_the_bit(M):
    """bank_step (hypotheses in the vector lanes, padded to whole blocks) gives every output
    of bank_step_by_hypothesis exactly, with one failed Cholesky factor among them; so does
    the rotating pair."""
    s, sim, x, P, J2, J3, W, Q, Rm, k = _bank(M=M, steps=2)
    P = P.copy()
    P[2] -= 2 * np.outer(np.eye(12)[4], np.eye(12)[4]) * P[2, 4, 4]  # one indefinite covariance
    a = _kernel_args(s, sim, x, P, J2, J3, W, Q, Rm, k)
    lanes, ref = _kernels.bank_step(*a), _kernels.bank_step_by_hypothesis(*a)
    assert not lanes[-1][2] and lanes[-1].sum() == M - 1
    for got, want in zip(lanes, ref):
        assert got.shape == want.shape and np.array_equal(got, want)
    C22, S22 = np.linspace(1e-3, 4e-3, M), np.linspace(-2e-3, 1e-3, M)
    r = a[:4] + (C22, S22, a[4], 3 * s.dt) + a[5:8] + (3.3e-4, 0.2) + a[8:]
    for got, want in zip(_kernels.bank_step_rotating(*r), _kernels.bank_step_rotating_by_hypothesis(*r)):
        assert got.shape == want.shape and np.array_equal(got, want)


@pytest.mark.parametrize("M, iterations", [(20, 3), (32, 1), (7, 3), (1, 2)])
def test_iterated_update_in_lanes_equals_per_hypothesis_kernel_to_the_bit(M, iterations):
    """The iterated update with the hypotheses in the vector lanes (blocks of 16, the last one
    padded) gives the per-hypothesis kernel's outputs exactly, a hypothesis whose 6 x 6 factor
    needs the repair among them."""
    from liaison import _kernels
    rng = np.random.default_rng(12 + M)
    base = np.array([300.0, 0, 50, 0, 0.24, 0.1, 250.0, 100, -30, 0.05, 0.2, 0.0])
    x_pred = base + rng.normal(size=(M, 12)) * np.array([1, 1, 1, 1e-3, 1e-3, 1e-3] * 2)
    F = rng.normal(size=(M, 12, 12)) * 10 ** rng.uniform(-3, 0, size=(M, 1, 1))
    P_pred = F @ F.transpose(0, 2, 1) + np.eye(12) * 1e-5
    x_post, P_post = x_pred + rng.normal(size=(M, 12)) * 1e-2, P_pred * rng.uniform(0.2, 0.9, size=(M, 1, 1))
    T = np.hstack([np.eye(6), -np.eye(6)])  # the relative state: a negative eigenvalue in one's P_rel, repaired
    lam, vec = np.linalg.eigh(T @ P_post[M // 2] @ T.T)
    g = np.concatenate([vec[:, 0], -vec[:, 0]]) / 2
    P_post[M // 2] -= 2 * lam[0] * np.outer(g, g)
    z, Rm = np.array([np.linalg.norm(base[:3] - base[6:9]), 0.01]), np.diag([1e-6, 1e-12])
    args = (x_pred, P_pred, x_post, P_post, z, Rm, iterations)
    lanes = _kernels.iterated_bank_update(*args, np.empty((M, 12)), np.empty((M, 12, 12)))
    each = _kernels.iterated_bank_update_by_hypothesis(*args, np.empty((M, 12)), np.empty((M, 12, 12)))
    assert np.isfinite(lanes[0]).all() and np.isfinite(lanes[1]).all()
    assert np.array_equal(lanes[0], each[0]) and np.array_equal(lanes[1], each[1])
