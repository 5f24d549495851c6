"""The bank's compiled bookkeeping (liaison._mmae_kernels) and liaison.mmae.log_sum_exp against the
NumPy and SciPy expressions they replace: equal to the bit, on random banks and a real one."""

import numpy as np
import pytest
from scipy.special import logsumexp

from liaison import _mmae_kernels, mmae
from liaison.estimator import bank
from liaison.measurements import relative_range_and_sigma

pytestmark = pytest.mark.skipif(not _mmae_kernels.AVAILABLE, reason="numba not installed")


def _banks(rng, count=60):
    """(w, x, P) of random banks: sizes 1-400, weights from even to one dominant, states and
    covariances over many orders of magnitude (the bank's range: km and km/s, 1e-12-1e4)."""
    for t in range(count):
        N = [400, 200, 37, 16, 7, 1][t % 6]
        n = [12, 2, 13][t % 3]
        w = rng.random(N) ** rng.uniform(1, 60)
        w /= w.sum()
        x = rng.normal(size=(N, n)) * 10 ** rng.uniform(-3, 4, size=n)
        A = rng.normal(size=(N, n, n)) * 10 ** rng.uniform(-6, 2, size=n)
        yield w, x, A @ np.swapaxes(A, 1, 2)


def test_mixture_covariance_is_the_einsums_to_the_bit():
    rng = np.random.default_rng(3)
    for w, x, P in _banks(rng):
        d = x - w @ x
        reference = np.einsum("n,nij->ij", w, P) + np.einsum("n,ni,nj->ij", w, d, d)
        assert np.array_equal(_mmae_kernels.mixture_covariance(w, d, P), reference)


def test_relative_range_and_sigma_is_numpy_to_the_bit():
    rng = np.random.default_rng(4)
    for w, x, P in _banks(rng):
        if x.shape[1] != 12:
            continue
        P = P.copy()
        P[0, 0, 0] = -P[0, 0, 0] - 1.0  # a negative trace: sigma clipped to 0
        rho, sigma = _mmae_kernels.relative_range_and_sigma(x, P)
        rho_ref, sigma_ref = relative_range_and_sigma(x, P)
        assert np.array_equal(rho, rho_ref) and np.array_equal(sigma, sigma_ref)
    x, P = np.full((2, 12), np.nan), np.full((2, 12, 12), np.nan)
    assert np.isnan(_mmae_kernels.relative_range_and_sigma(x, P)).all()


def test_finite_states_flags_each_non_finite_entry():
    rng = np.random.default_rng(5)
    x, P = rng.normal(size=(40, 12)), rng.normal(size=(40, 12, 12))
    x[3, 7], P[9, 11, 2], P[20, 0, 0], x[33, 0] = np.nan, np.inf, -np.inf, np.inf
    expected = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(P), axis=(1, 2))
    assert np.array_equal(_mmae_kernels.finite_states(x, P), expected)
    assert np.array_equal(bank._finite_states(x, P), expected) and expected.sum() == 36


def test_log_sum_exp_is_scipys_to_the_bit():
    rng = np.random.default_rng(6)
    for t in range(400):
        N = [400, 200, 16, 3, 1][t % 5]
        a = np.log(rng.random(N)) * rng.uniform(1, 400) + rng.normal(size=N) * rng.uniform(0, 50)
        if t % 7 == 0:
            a[rng.integers(N)] = -np.inf  # a dropped hypothesis
        if t % 11 == 0:
            a[:] = a[0]  # ties at the largest term
        assert np.array_equal(mmae.log_sum_exp(a), np.reshape(logsumexp(a), (1,)), equal_nan=True)
        with np.errstate(invalid="ignore"):  # a single -inf term: -inf - -inf
            assert np.array_equal(mmae.bayes_update(a, np.zeros(N)), a - logsumexp(a), equal_nan=True)
    for a in (np.array([-np.inf, -np.inf]), np.array([np.inf, 1.0]), np.array([np.nan, 1.0])):
        assert np.array_equal(mmae.log_sum_exp(a), np.reshape(logsumexp(a), (1,)), equal_nan=True)


def test_a_real_bank_fuses_as_before():
    """The fused moments of a bank run 5 steps on vesta-j2j3 equal the einsum expressions."""
    from liaison.catalog import get_preset
    from liaison.estimator.pipeline import estimate
    from liaison.estimator.settings import FilterConfig
    from liaison.montecarlo import trial_rng
    from liaison.simulate import simulate

    scenario = get_preset("vesta-j2j3")
    sim = simulate(scenario, trial_rng(2, 0))
    config = FilterConfig.from_scenario(scenario)
    seen = []
    original = _mmae_kernels.mixture_covariance

    def spy(w, d, P):
        out = original(w, d, P)
        seen.append(np.array_equal(out, np.einsum("n,nij->ij", w, P) + np.einsum("n,ni,nj->ij", w, d, d)))
        if len(seen) >= 10:
            raise StopIteration
        return out

    _mmae_kernels.mixture_covariance = spy
    try:
        with pytest.raises(StopIteration):
            estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, config)
    finally:
        _mmae_kernels.mixture_covariance = original
    assert len(seen) == 10 and all(seen)
