"""The misspecified (sandwich) bound of liaison.misspecified: with the right model the
pseudo-true coefficients are the truth and the sandwich sigma is the ordinary bound; with a
zonal model about a triaxial, rotating truth, the estimator itself (the batch fit to many
noisy measurement sets) centres on J* with the sandwich spread."""

import numpy as np
import pytest

from liaison.crlb import _propagate_steps, initial_states, trial_bound
from liaison.estimator import FilterConfig
from liaison.measurements import range_rangerate
from liaison.misspecified import pseudo_true
from liaison.catalog import get_preset
from liaison.scenario import Scenario
from liaison.simulate import initial_covariance
from liaison.smoother import smooth

NU0 = [30.0, 200.0]


def _short(preset, steps=40, **body):
    d = get_preset(preset).model_dump()
    d.update(steps=steps, duration_periods=get_preset(preset).duration_periods * steps / get_preset(preset).steps)
    d["body"].update(body)
    return Scenario.model_validate(d)


def test_with_the_right_model_the_pseudo_truth_is_the_truth_and_the_bound_the_ordinary_one():
    s = _short("vesta-j2")
    p = pseudo_true(s, NU0)
    assert p.cost < 1e-8
    np.testing.assert_allclose(p.J_star, [s.true_field()["J2"]], rtol=1e-10)
    np.testing.assert_allclose(p.sigma_star, trial_bound(s, NU0), rtol=2e-3)


def test_the_estimator_under_mismatch_centres_on_the_pseudo_truth_with_the_sandwich_spread():
    base = get_preset("vesta-mismatch").body
    s = _short("vesta-mismatch", C22=base.C22 * 0.1, S22=base.S22 * 0.1)
    p = pseudo_true(s, NU0)
    truth = s.true_field()
    J_true = np.array([truth[n] for n in s.estimated])
    assert p.converged and p.cost > 1.0  # the zonal model cannot fit the turning field exactly
    assert np.any(np.abs(p.J_star - J_true) > 3 * p.sigma_star)  # a bias well outside the noise
    # the estimator itself: the zonal batch fit to noisy measurements of the true trajectory
    x0 = initial_states(s, NU0).reshape(12)
    traj = _propagate_steps(s, x0.reshape(2, 6), {c: np.full(2, v) for c, v in truth.items()})
    z_true = range_rangerate(traj.reshape(s.steps, 12))
    cfg = FilterConfig.from_scenario(s)
    P0 = initial_covariance(s)
    rng = np.random.default_rng(5)
    fits = []
    for _ in range(60):
        z = z_true + rng.standard_normal(z_true.shape) * np.sqrt(np.diag(cfg.R))
        x0_prior = x0 + rng.multivariate_normal(np.zeros(12), P0)
        fit = smooth(z, np.full(s.steps, s.dt), x0_prior, P0, x0, J_true, list(s.estimated), cfg.fixed, cfg.mu,
                     cfg.radius, cfg.R, cfg.substeps)
        fits.append(fit.J)
    fits = np.array(fits)
    # mean within 4 standard errors of J*, spread within 25 % of the sandwich sigma (60 draws)
    assert np.all(np.abs(fits.mean(axis=0) - p.J_star) < 4 * p.sigma_star / np.sqrt(len(fits)))
    np.testing.assert_allclose(fits.std(axis=0, ddof=1), p.sigma_star, rtol=0.25)
    # and far from the truth in those units: the ordinary bound about the truth would be wrong
    assert np.any(np.abs(fits.mean(axis=0) - J_true) > 3 * p.sigma_star)


@pytest.mark.parametrize("bad", [[float("nan"), 0.0]])
def test_bad_anomalies_are_refused(bad):
    with pytest.raises(ValueError):
        pseudo_true(_short("vesta-j2"), bad)
