"""The compiled augmented step in elements against its NumPy reference (liaison.augmented)."""

import numpy as np
import pytest

from liaison import _augmented_kernels, augmented
from liaison.augmented import AugmentedConfig
from liaison.catalog import get_preset
from liaison.dynamics import process_noise
from liaison.measurements import measurement_noise, range_rangerate
from liaison.orbits import elements_to_cartesian

pytestmark = pytest.mark.skipif(not _augmented_kernels.AVAILABLE, reason="numba not installed")

S = get_preset("vesta-j2")
MU, RADIUS = S.body.mu, S.body.radius
Q = process_noise(S.dt, S.process_noise.spectral_density)
RM = measurement_noise(S.measurement_noise.range_variance, S.measurement_noise.range_rate_variance)


def _gaussian(names, fixed, nu=(10.0, 200.0), omega=0.0, position_variance=1e-2):
    """An element-space augmented Gaussian about the preset's orbits, and its measurement."""
    x = np.concatenate([elements_to_cartesian(MU, o.a, o.e, o.i, o.raan, o.argp, n) for o, n in zip(S.orbits, nu)])
    a_c = np.concatenate([x, [S.body.J2, -0.002][:len(names)]])
    P_c = np.diag(([position_variance] * 3 + [1e-8] * 3) * 2 + [1e-6, 1e-6][:len(names)])
    cfg = AugmentedConfig(names=names, fixed=fixed, weights=augmented.augmented_weights(len(names), 1.0, 2.0, 0.0),
                          omega=omega, W0=0.3)
    ae, Pe = augmented.cartesian_to_elements_gaussian(a_c, P_c, MU, cfg.weights)
    z = range_rangerate(x) + np.array([1e-3, 1e-6])
    return ae, Pe, cfg, z


def _both(ae, Pe, cfg, z, **kw):
    args = (ae, Pe, S.dt, MU, RADIUS, Q, RM, z, cfg, 2)
    opts = dict(iterations=3, coordinates="elements", t=500.0) | kw
    return augmented.augmented_step(*args, **opts), augmented.augmented_step_numpy(*args, **opts)


@pytest.mark.parametrize("names, fixed, omega", [
    (("J2",), {"J3": 0.0}, 0.0),
    (("J2", "J3"), {}, 0.0),
    (("J2",), {"J3": -0.003, "C22": 1e-4, "S22": -2e-5}, 3e-4),  # the rotating kernel, from t = 500 s
])
@pytest.mark.parametrize("gate", [0.0, 3.0])
def test_step_equals_numpy_reference(names, fixed, omega, gate):
    ae, Pe, cfg, z = _gaussian(names, fixed, omega=omega)
    fast, ref = _both(ae, Pe, cfg, z, gate=gate)
    sigma = np.sqrt(np.diag(ref[1]))
    assert np.max(np.abs(fast[0] - ref[0]) / sigma) < 1e-8  # round-off of a ~500 km semi-major axis is ~1e-10 sigma
    np.testing.assert_allclose(fast[1], ref[1], rtol=1e-8, atol=1e-10 * np.max(np.abs(ref[1])))
    np.testing.assert_allclose(fast[3].innovation, ref[3].innovation, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast[3].S, ref[3].S, rtol=1e-9)
    np.testing.assert_allclose(fast[2].P, ref[2].P, rtol=1e-8, atol=1e-10 * np.max(np.abs(ref[2].P)))
    assert fast[4] == ref[4] and fast[5] == ref[5]


def test_gated_step_returns_the_prediction_in_both():
    """A gate of 1e6 sigmas fires at any range: both return the prediction."""
    ae, Pe, cfg, z = _gaussian(("J2",), {"J3": 0.0})
    fast, ref = _both(ae, Pe, cfg, z, gate=1e6)
    assert fast[4] and ref[4]
    np.testing.assert_allclose(fast[0], fast[2].x[0], rtol=0, atol=0)
    np.testing.assert_allclose(fast[0], ref[0], rtol=1e-12)


def test_repaired_covariance_equals_numpy_reference():
    """A covariance that is not positive definite takes the eigenvalue repair in both."""
    ae, Pe, cfg, z = _gaussian(("J2",), {"J3": 0.0})
    Pe = Pe.copy()
    Pe[0, 1] = Pe[1, 0] = 1.5 * np.sqrt(Pe[0, 0] * Pe[1, 1])  # a correlation of 1.5
    fast, ref = _both(ae, Pe, cfg, z)
    assert fast[5] == ref[5] >= 1
    assert np.max(np.abs(fast[0] - ref[0]) / np.sqrt(np.abs(np.diag(ref[1])))) < 1e-6


def test_non_finite_input_falls_back_to_the_reference():
    """The compiled solve refuses NaN; the step then gives the reference's non-finite answer
    (the pipeline's divergence tests read it), not an exception of its own."""
    ae, Pe, cfg, z = _gaussian(("J2",), {"J3": 0.0})
    Pe = Pe.copy()
    Pe[3, 3] = np.nan
    fast, ref = _both(ae, Pe, cfg, z)
    assert not np.all(np.isfinite(fast[0])) and not np.all(np.isfinite(ref[0]))


def test_cartesian_moments_equal_numpy_reference():
    ae, Pe, cfg, _ = _gaussian(("J2", "J3"), {})
    x, P = augmented.elements_to_cartesian_gaussian(ae, Pe, MU, cfg.weights)
    xr, Pr = augmented.elements_to_cartesian_gaussian_numpy(ae, Pe, MU, cfg.weights)
    np.testing.assert_allclose(x, xr, rtol=1e-13)
    np.testing.assert_allclose(P, Pr, rtol=1e-9, atol=1e-12 * np.max(np.abs(Pr)))


def test_other_settings_take_the_numpy_path():
    """Cartesian coordinates, the unscented update (0 iterations) and parts > 1 are not compiled:
    augmented_step gives exactly the reference there."""
    ae, Pe, cfg, z = _gaussian(("J2",), {"J3": 0.0})
    for kw in ({"iterations": 0}, {"parts": 2}, {"rule": "gauss-hermite"}):
        fast, ref = _both(ae, Pe, cfg, z, **kw)
        np.testing.assert_array_equal(fast[0], ref[0])


@pytest.mark.parametrize("names, fixed, omega", [
    (("J2", "J3"), {}, 0.0),
    (("J2",), {"J3": -0.003, "C22": 1e-4, "S22": -2e-5}, 3e-4),
])
@pytest.mark.parametrize("gate, nis_gate", [(0.0, 0.0), (3.0, 0.0), (1e6, 0.0), (0.0, 1e-9)])
def test_the_steps_of_several_gaussians_in_one_call_are_each_ones_step_to_the_bit(names, fixed, omega, gate,
                                                                                   nis_gate):
    """compiled_element_steps (a mixture's components in one compiled call) returns what
    augmented_step returns for each component, bit for bit, gated ones too."""
    ae, Pe, cfg, z = _gaussian(names, fixed, omega=omega)
    rng = np.random.default_rng(5)
    a = np.array([ae + rng.normal(size=ae.size) * np.sqrt(np.diag(Pe)) * s for s in (0.0, 0.5, 1.0, 2.0)])
    P = np.array([Pe * s for s in (1.0, 0.3, 2.0, 1.0)])
    args = (S.dt, MU, RADIUS, Q, RM, z, cfg, 2, gate, nis_gate, 3, 500.0)
    batch = augmented.compiled_element_steps(a, P, *args)
    for c in range(len(a)):
        one = augmented.augmented_step(a[c], P[c], S.dt, MU, RADIUS, Q, RM, z, cfg, 2, gate, nis_gate, 3,
                                       coordinates="elements", t=500.0)
        for got, want in zip(batch[c][:2], one[:2]):
            np.testing.assert_array_equal(got, want)
        assert batch[c][4:] == one[4:]
        for field in ("x", "P", "innovation", "S", "z_pred"):
            np.testing.assert_array_equal(getattr(batch[c][3], field), getattr(one[3], field))
        np.testing.assert_array_equal(batch[c][2].x, one[2].x)
        np.testing.assert_array_equal(batch[c][2].P, one[2].P)


def test_a_point_the_kernel_refuses_leaves_the_batch_to_each_step():
    ae, Pe, cfg, z = _gaussian(("J2",), {"J3": 0.0})
    P = np.array([Pe, Pe.copy()])
    P[1, 3, 3] = np.nan
    assert augmented.compiled_element_steps(np.array([ae, ae]), P, S.dt, MU, RADIUS, Q, RM, z, cfg, 2, 0.0, 0.0, 3,
                                            500.0) is None
