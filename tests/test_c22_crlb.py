"""The Cramer-Rao bound on C22 and S22 along the rotating true trajectory (issue 12, point 3),
against an independent computation: central differences through SciPy's adaptive DOP853
integrating the inertial equations in the turning field."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from liaison.crlb import fisher_information, initial_states, measurement_sensitivities, trial_bound
from liaison.dynamics import inertial_acceleration
from liaison.measurements import range_rangerate
from liaison.catalog import get_preset
from liaison.scenario import Scenario

NU0 = np.array([30.0, 200.0])


def c22_scenario(steps=20, periods=0.4, W0=0.4) -> Scenario:
    d = get_preset("vesta-mismatch").model_dump()
    d["mmae"]["grids"].pop("J3")
    d["body"]["W0"] = W0
    d["estimator"].update(estimate=["J2", "C22", "S22"], smoother=False,
                          priors={"C22": {"mean": 0.0, "sigma": 5e-3}, "S22": {"mean": 0.0, "sigma": 2e-3}})
    d.update(steps=steps, duration_periods=periods)
    return Scenario.model_validate(d)


def test_tesseral_sensitivities_match_dop853_in_the_turning_field():
    s = c22_scenario()
    z, H = measurement_sensitivities(s, NU0)
    assert H.shape == (s.steps, 2, 15)
    b = s.body
    t = np.arange(1, s.steps + 1) * s.dt
    x0 = initial_states(s, NU0)

    def z_ref(J2=b.J2, C22=b.C22, S22=b.S22):
        legs = []
        for k in range(2):
            def f(tt, y):
                return np.concatenate([y[3:], inertial_acceleration(y[:3], tt, b.mu, b.radius, J2, b.J3, C22, S22,
                                                                    b.omega, b.W0)])
            sol = solve_ivp(f, (0.0, t[-1]), x0[k], method="DOP853", rtol=1e-13, atol=1e-14, t_eval=t)
            legs.append(sol.y.T)
        return range_rangerate(np.concatenate(legs, axis=-1))

    np.testing.assert_allclose(z_ref(), z, rtol=1e-8)  # the bound's nominal run is the rotating truth
    for col, kw, h in ((12, "J2", 1e-3 * b.J2), (13, "C22", 1e-3 * b.C22), (14, "S22", 1e-3 * b.S22)):
        ref = (z_ref(**{kw: getattr(b, kw) + h}) - z_ref(**{kw: getattr(b, kw) - h})) / (2 * h)
        err = np.abs(H[..., col] - ref).max(axis=0) / np.abs(ref).max(axis=0)
        assert np.all(err < 1e-5), (kw, err)
    # a bound that ignored the rotation would not match: the C22 column of a fixed field
    still = c22_scenario()
    d = still.model_dump()
    d["body"]["omega"] = 1e-9
    _, H_still = measurement_sensitivities(Scenario.model_validate(d), NU0)
    assert np.abs(H_still[..., 13] - H[..., 13]).max() > 0.1 * np.abs(H[..., 13]).max()


def test_the_tesseral_columns_have_converged_in_the_step_size():
    s = c22_scenario(steps=40, periods=0.8)
    _, Ha = measurement_sensitivities(s, NU0, rel_step=1e-5)
    _, Hb = measurement_sensitivities(s, NU0, rel_step=1e-6)
    scale = np.abs(Hb).max(axis=(0, 1))
    assert np.all(np.abs(Ha - Hb).max(axis=(0, 1))[12:] < 1e-5 * scale[12:])


def test_off_grid_priors_are_the_filters_prior_information():
    s = c22_scenario()
    with_prior, without = fisher_information(s, NU0), fisher_information(s, NU0, with_prior=False)
    extra = with_prior - without
    assert extra[12, 12] == 0.0  # J2 is on the grid: no prior
    assert extra[13, 13] == pytest.approx(1 / 5e-3 ** 2) and extra[14, 14] == pytest.approx(1 / 2e-3 ** 2)
    assert np.count_nonzero(extra[12:, :]) == 2


def test_the_trial_bound_covers_three_coefficients():
    s = c22_scenario(steps=200, periods=4.0)
    sigma = trial_bound(s, NU0)
    assert sigma.shape == (3,) and np.all(np.isfinite(sigma))
    # the data, not the prior, set the C22/S22 bounds: far below the 5e-3 and 2e-3 priors
    assert np.all(sigma[1:] < 1e-5) and 0 < sigma[0] < 1e-4
