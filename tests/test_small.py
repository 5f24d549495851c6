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


def test_the_mixtures_bayes_rule_is_scipys_logsumexp_to_the_bit():
    """A mixture's few log weights (with -inf, inf, NaN and ties among them) through
    mmae.log_sum_exp and mmae.bayes_update, the bank's and the mixture's Bayes rule."""
    rng = np.random.default_rng(3)
    for _ in range(3000):
        n = int(rng.integers(1, 12))
        a, loglik = _log_weights(rng, n), rng.normal(size=n) * 50.0
        with np.errstate(all="ignore"):
            want = logsumexp(a)
            assert _same(mmae.log_sum_exp(a)[0], want), a
            assert _same(mmae.bayes_update(a, loglik), (a + loglik) - logsumexp(a + loglik)), a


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


@pytest.mark.parametrize("names, fixed, rotation", [
    (["J2", "J3"], {}, None),
    (["J2", "C22", "S22"], {"J3": 0.0}, (120.0, 3.3e-4, 0.2)),
])
def test_the_kept_arc_is_the_trajectory_at_the_solution(names, fixed, rotation):
    s = get_preset("vesta-j2j3")
    mu, radius = s.body.mu, s.body.radius
    truth = {"J2": s.body.J2, "J3": s.body.J3, "C22": 1e-3, "S22": -5e-4}
    J = np.array([truth[n] for n in names])
    x0 = initial_true_state(s, [10.0, 100.0])
    dts = np.full(40, s.dt)
    t0, omega, W0 = (0.0, 0.0, 0.0) if rotation is None else rotation
    X, _ = trajectory_sensitivities(x0, J, names, fixed, dts, mu, radius, 2, t0=t0, omega=omega, W0=W0)
    z = range_rangerate(X)
    P0 = np.diag([0.12] * 3 + [7.5e-9] * 3 + [0.12] * 3 + [7.5e-9] * 3)
    start = x0 + np.random.default_rng(2).standard_normal(12) * np.sqrt(np.diag(P0)) * 0.3
    fit = smooth(z, dts, x0, P0, start, 1.01 * J, names, fixed, mu, radius, np.diag([1e-5, 1e-7]), 2,
                 rotation=rotation, keep_arc=True)
    assert smooth(z, dts, x0, P0, start, 1.01 * J, names, fixed, mu, radius, np.diag([1e-5, 1e-7]), 2,
                  rotation=rotation).arc is None  # only on request
    X_fit, D_fit = trajectory_sensitivities(fit.x0, fit.J, names, fixed, dts, mu, radius, 2, t0=t0, omega=omega,
                                            W0=W0)
    assert fit.arc.same(dts, t0, omega, W0)
    assert _same(fit.arc.X, X_fit) and _same(fit.arc.D, D_fit)
    assert not fit.arc.same(dts[:-1], t0, omega, W0)
    assert fit.arc.same(dts, t0 + 10.0, omega, W0) == (rotation is None)  # time matters to a turning field only


@pytest.mark.parametrize("C22, S22", [(0.0, 0.0), (1e-3, -5e-4)])
def test_propagate_back_is_the_loop_of_propagate_components(C22, S22):
    from liaison.dynamics import propagate_back, propagate_components
    s = get_preset("vesta-j2j3")
    mu, radius = s.body.mu, s.body.radius
    x = initial_true_state(s, [10.0, 100.0])
    r, v = np.ascontiguousarray(x.reshape(2, 6).T[:3]), np.ascontiguousarray(x.reshape(2, 6).T[3:])
    dts = np.full(25, s.dt) * np.linspace(0.5, 1.5, 25)
    ends = 40.0 + np.cumsum(dts)
    coefficients = [np.full(2, c) for c in (s.body.J2, s.body.J3, C22, S22)]
    got = propagate_back(r, v, dts, ends, mu, radius, *coefficients[:2], 2, C22=coefficients[2], S22=coefficients[3],
                         omega=3.3e-4, W0=0.2)
    want = r, v
    for k in range(dts.size - 1, -1, -1):
        want = propagate_components(*want, -dts[k], mu, radius, *coefficients[:2], 2, C22=coefficients[2],
                                    S22=coefficients[3], t=ends[k], omega=3.3e-4, W0=0.2)
    assert _same(got[0], want[0]) and _same(got[1], want[1])


def test_a_stacked_solve_is_each_solve_to_the_bit():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(7, 14, 14))
    P = A @ A.transpose(0, 2, 1) + 1e-3 * np.eye(14)
    b = rng.normal(size=(7, 14))
    x = _small.solve_stacked(P, b)
    for j in range(7):
        assert _same(x[j], np.linalg.solve(P[j], b[j]))
    P[3] = 0.0
    with pytest.raises(np.linalg.LinAlgError):
        _small.solve_stacked(P, b)


def _merged_one_by_one(mix, split):
    """Mixture.merged's grouping as it was: each distance by its own solve, lazily."""
    groups = []
    for i in np.argsort(-mix.log_w):
        a, _, _, coordinates = mix.components[i]
        for g in groups:
            a_r, P_r, _, coordinates_r = mix.components[g[0]]
            if coordinates == coordinates_r and gaussian.squared_distance(a - a_r, P_r) < split.merge_distance2:
                g.append(i)
                break
        else:
            groups.append([i])
    return groups


def test_merging_with_stacked_distances_groups_as_one_by_one():
    from liaison.estimator.mixture import Mixture
    from liaison.scenario import SplitPasses
    split = SplitPasses()
    rng = np.random.default_rng(7)
    for trial in range(40):
        C = int(rng.integers(2, 10))
        P = np.array([np.diag(rng.uniform(0.5, 2.0, 14)) for _ in range(C)])
        if trial % 5 == 0:
            P[int(rng.integers(0, C))] = 0.0  # a singular covariance: its distances are inf
        a = rng.normal(size=(C, 14)) * np.sqrt(split.merge_distance2) * rng.uniform(0.02, 0.6)
        coordinates = rng.choice(["elements", "cartesian"], size=C, p=[0.8, 0.2])
        mix = Mixture([(a[c], P[c], None, str(coordinates[c])) for c in range(C)], np.log(rng.dirichlet(np.ones(C))))
        want = _merged_one_by_one(mix, split)
        got = mix.merged(split)
        if len(want) == C:
            assert got is mix
            continue
        assert len(got.components) == len(want)
        for g, component, lw in zip(want, got.components, got.log_w):
            assert _same(lw, np.logaddexp.reduce(mix.log_w[g]))
            if len(g) == 1:
                assert component is mix.components[g[0]]


def test_the_eigenvalue_bound_is_never_below_the_largest_computed_eigenvalue():
    """The split test skips the eigen-decomposition when the bound's ratio is at most the
    threshold (mixture._may_exceed): the bound (times its margin) must never fall below the
    largest eigenvalue LAPACK computes, whatever P_rel (indefinite, tiny, huge, nearly
    rank one). The compiled P_rel is NumPy's to the bit."""
    from liaison.estimator import mixture
    rng = np.random.default_rng(8)
    for trial in range(3000):
        A = rng.normal(size=(14, 14)) * 10.0 ** rng.uniform(-8, 8)
        P = A @ A.T if trial % 3 else A + A.T  # also indefinite
        if trial % 7 == 0:
            u = rng.normal(size=14)
            P = np.outer(u, u) * 10.0 ** rng.uniform(-6, 6)
        P_rel, bound = mixture._relative_covariance(P)
        want = P[0:3, 0:3] + P[6:9, 6:9] - P[0:3, 6:9] - P[6:9, 0:3]
        assert _same(P_rel, want)
        lam = np.linalg.eigh(want)[0]
        assert lam[-1] <= bound * mixture.BOUND_MARGIN
        for rho in (1.0, 50.0):
            r = mixture._ratio(lam[-1], rho, 1e-6)
            assert not (r > 0.5 * r + 1e-300 and not mixture._may_exceed(bound, rho, 1e-6, 0.5 * r))
    P = np.eye(14)
    P[7, 7] = np.nan
    assert np.isnan(mixture._relative_covariance(P)[1]) and mixture._may_exceed(np.nan, 10.0, 1e-6, 1.0)


def test_distances_at_the_merge_limit_compare_as_squared_distance_does():
    """Components placed at the limit to within round-off: mixture._first_within decides
    each comparison as squared_distance's own float(d @ x) < limit does."""
    from liaison.estimator import mixture
    rng = np.random.default_rng(9)
    for trial in range(400):
        C = int(rng.integers(2, 8))
        B = rng.normal(size=(C, 14, 14))
        Ps = B @ B.transpose(0, 2, 1) + 1e-2 * np.eye(14)
        A = rng.normal(size=(C, 14))
        a = rng.normal(size=14)
        limit = float(rng.uniform(0.5, 2.0))
        for r in range(C):  # scale a - A[r] so that its distance is the limit, give or take an ulp or two
            d = a - A[r]
            A[r] = a - d * np.sqrt(limit / gaussian.squared_distance(d, Ps[r])) * (1 + rng.integers(-3, 4) * 1e-16)
        refs = list(rng.permutation(C))
        want = next((j for j, r in enumerate(refs) if gaussian.squared_distance(a - A[r], Ps[r]) < limit), None)
        assert mixture._first_within(a, A, Ps, refs, limit) == want
