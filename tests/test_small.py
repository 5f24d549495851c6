"""The augmented stage's shortcuts against the library forms they stand for, to the bit:
liaison.estimator._small (logsumexp, Bayes rule, solve, eigh), the kept Cartesian
conversions of liaison.estimator.gaussian, and the smoother's kept arc (liaison.smoother.Arc)."""

import numpy as np
import pytest
from scipy.special import logsumexp

from liaison import augmented, mmae
from liaison.catalog import get_preset
from liaison.estimator import _small, gaussian
from liaison.measurements import range_rangerate
from liaison.orbits import elements_to_cartesian
from liaison.simulate import initial_true_state
from liaison.smoother import smooth
from liaison.variational import trajectory_sensitivities


def _same(a, b):
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True) and np.shape(a) == np.shape(b)


def _log_weights(rng, n):
    a = rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3)
    kind = rng.integers(0, 7)
    if kind == 0:
        a[rng.integers(0, n)] = -np.inf
    elif kind == 1:
        a[:] = -np.inf
    elif kind == 2:
        a[rng.integers(0, n)] = np.inf
    elif kind == 3:
        a[rng.integers(0, n)] = np.nan
    elif kind == 4:
        a[:] = a[0]  # ties at the maximum
    return a


def test_logsumexp_and_bayes_rule_are_scipys_and_mmaes_to_the_bit():
    rng = np.random.default_rng(3)
    for _ in range(3000):
        n = int(rng.integers(1, 12))
        a, loglik = _log_weights(rng, n), rng.normal(size=n) * 50.0
        with np.errstate(all="ignore"):
            want, got = logsumexp(a), _small.logsumexp(a)
            assert _same(got, want) and type(got) is type(want), a
            assert _same(_small.bayes_update(a, loglik), mmae.bayes_update(a, loglik)), a


def test_solve_and_eigh_are_numpys_to_the_bit():
    rng = np.random.default_rng(4)
    for n in (2, 3, 12, 14):
        for _ in range(50):
            A = rng.normal(size=(n, n))
            P = A @ A.T + 1e-3 * np.eye(n)
            b = rng.normal(size=n)
            assert _same(_small.solve(P, b), np.linalg.solve(P, b))
            for got, want in zip(_small.eigh(P), np.linalg.eigh(P)):
                assert _same(got, want)
    with pytest.raises(np.linalg.LinAlgError):
        _small.solve(np.zeros((3, 3)), np.ones(3))


def _element_gaussian():
    s = get_preset("vesta-j2j3")
    mu = s.body.mu
    x = np.concatenate([elements_to_cartesian(mu, o.a, o.e, o.i, o.raan, o.argp, n) for o, n in zip(s.orbits, (10, 200))])
    a_c = np.concatenate([x, [s.body.J2, s.body.J3]])
    P_c = np.diag([1e-2] * 3 + [1e-8] * 3 + [1e-2] * 3 + [1e-8] * 3 + [1e-6, 1e-6])
    weights = augmented.augmented_weights(2, 1.0, 2.0, 0.0)
    aug = augmented.AugmentedConfig(names=("J2", "J3"), fixed={}, weights=weights, omega=0.0, W0=0.0)
    ae, Pe = augmented.cartesian_to_elements_gaussian(a_c, P_c, mu, weights)
    return ae, Pe, aug, mu


class _Config:
    def __init__(self, mu):
        self.mu = mu


def test_a_kept_cartesian_conversion_is_the_conversion_of_those_very_arrays():
    ae, Pe, aug, mu = _element_gaussian()
    config = _Config(mu)
    first = gaussian.cartesian((ae, Pe, aug, "elements"), config)
    want = augmented.elements_to_cartesian_gaussian(ae, Pe, mu, aug.weights)
    assert all(_same(g, w) for g, w in zip(first, want))
    assert gaussian.cartesian((ae, Pe, aug, "elements"), config)[0] is first[0]  # kept
    other = ae.copy()  # equal values, another array: converted again, to the same values
    again = gaussian.cartesian((other, Pe, aug, "elements"), config)
    assert again[0] is not first[0] and all(_same(g, w) for g, w in zip(again, want))
    moved = ae.copy()
    moved[0] += 1e-3
    assert not _same(gaussian.cartesian((moved, Pe, aug, "elements"), config)[0], want[0])


