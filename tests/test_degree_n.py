"""A degree-N estimated set (issue 29, item 4): the scenario's ``estimator.estimate_degree``,
its refusals naming the field, the set's model and variational partials against finite
differences, the model reducing to the J2/J3/C22/S22 one, the hand-over's change of
coordinates, the bound against finite differences of the truth propagator, and one short
end-to-end run."""

import dataclasses

import numpy as np
import pytest
from pydantic import ValidationError

from liaison import augmented, crlb, gravity, shfield, ukf, variational
from liaison.catalog import get_preset
from liaison.dynamics import propagate_components
from liaison.errors import format_validation_error
from liaison.estimator.settings import FilterConfig
from liaison.measurements import range_rangerate
from liaison.scenario import Scenario
from liaison.simulate import initial_true_state


def _payload(**estimator) -> dict:
    d = get_preset("vesta-mismatch").model_dump(mode="json")
    d["estimator"].update(estimate_degree=4)
    d["estimator"].update(estimator)
    return d


def _errors(payload) -> str:
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(payload)
    return format_validation_error(info.value)


# --- names and the scenario ---------------------------------------------------------------------

def test_the_set_of_degree_4_is_21_names_in_canonical_order():
    names = shfield.degree_names(4)
    assert len(names) == 21 and names[:7] == ("C20", "C21", "S21", "C22", "S22", "C30", "C31")
    assert names[-2:] == ("C44", "S44")
    assert shfield.is_degree_set(names) and not shfield.is_degree_set(("J2", "C22", "S22"))
    assert not shfield.is_degree_set(names[:-1]) and not shfield.is_degree_set(("C22", "S22"))
    assert shfield.parse("S43") == (1, 4, 3)
    for bad in ("S20", "C15", "C35", "X22", "C2"):
        with pytest.raises(ValueError):
            shfield.parse(bad)
    with pytest.raises(ValueError):
        shfield.degree_names(shfield.DEGREE_LIMIT + 1)


def test_a_default_scenario_dumps_without_the_new_fields():
    for name in ("vesta-j2j3", "vesta-c22"):
        dump = get_preset(name).model_dump()
        assert "estimate_degree" not in dump["estimator"] and "prior_K" not in dump["estimator"]


def test_the_filter_config_of_a_degree_set():
    s = Scenario.model_validate(_payload())
    c = FilterConfig.from_scenario(s)
    assert c.names == shfield.degree_names(4) and c.grid.names == ("J2", "J3")
    assert c.off_grid == tuple(n for n in c.names if n not in ("C20", "C30"))
    K = c.sh.K
    assert "VESTA20H" in c.sh.K_source and 0.005 < K < 0.05
    assert np.allclose(c.prior_sigma, [K / int(n[1]) ** 2 for n in c.off_grid])
    J, sJ = c.with_priors(np.array([0.03, -0.003]), np.array([1e-3, 1e-4]))
    assert J[0] == pytest.approx(-0.03 / np.sqrt(5)) and J[5] == pytest.approx(0.003 / np.sqrt(7))
    assert sJ[0] == pytest.approx(1e-3 / np.sqrt(5)) and sJ[1] == pytest.approx(K / 4)
    assert np.all(J[[1, 2, 3, 4, 6]] == 0)
    # the bank's model is the zonal grid's: no tesseral term from the normalised off-grid names
    J2, J3, C22, S22 = c.field_coefficients(np.array([[0.03, -0.003]]))
    assert (J2[0], J3[0], C22[0], S22[0]) == (0.03, -0.003, 0.0, 0.0)
    with_K = Scenario.model_validate(_payload(prior_K=0.02))
    assert FilterConfig.from_scenario(with_K).sh.K == 0.02


@pytest.mark.parametrize("change, field, fragment", [
    ({"estimate_degree": 9}, "estimator.estimate_degree", "less than or equal to 8"),
    ({"estimate_degree": 1}, "estimator.estimate_degree", "greater than or equal to 2"),
    ({"estimate_degree": True}, "estimator.estimate_degree", "not true or false"),
    ({"estimate": ["J2", "J3"]}, "estimator.estimate", "cannot be added to it"),
    ({"priors": {"C22": {"mean": 0.0, "sigma": 1e-3}}}, "estimator.priors.C22", "power law"),
    ({"handover": "none"}, "estimator.handover", "cannot be 'none'"),
    ({"filter": "ekf"}, "estimator.filter", "needs filter 'ukf'"),
    ({"prior_K": 0.0}, "estimator.prior_K", "greater than 0"),
    ({"prior_K": float("nan")}, "estimator.prior_K", ""),
])
def test_refusals_name_the_field(change, field, fragment):
    msg = _errors(_payload(**change))
    assert msg.startswith(field + ":") and fragment in msg, msg


def test_prior_K_needs_the_set_and_a_body_without_a_default_needs_K():
    d = get_preset("vesta-mismatch").model_dump(mode="json")
    d["estimator"]["prior_K"] = 0.01
    assert _errors(d).startswith("estimator.prior_K:")
    d = _payload()
    d["body"]["name"] = "Ceres"
    msg = _errors(d)
    assert msg.startswith("estimator.prior_K:") and "no default power law" in msg
    d["estimator"]["prior_K"] = 0.01
    Scenario.model_validate(d)


def test_a_periapsis_inside_the_radius_is_refused_naming_the_orbit():
    d = _payload()
    d["orbits"][0]["e"] = 0.4  # a(1 - e) = 233 km < 261 km
    assert _errors(d).startswith("orbits.0:")


# --- the model ---------------------------------------------------------------------------------

def _vesta():
    s = get_preset("vesta-mismatch")
    return s, s.body, initial_true_state(s, [10.0, 200.0])


def _named_set(b, N=4):
    names = shfield.degree_names(N)
    vals = shfield.unnormalised_values(names, {"J2": b.J2, "J3": b.J3, "C22": b.C22, "S22": b.S22}, b.radius,
                                       b.radius)
    return names, np.array([vals.get(c, 0.0) for c in names])


def test_the_set_reduces_to_the_J2_J3_C22_S22_model():
    s, b, x0 = _vesta()
    names, J = _named_set(b)
    r = np.ascontiguousarray(np.array([x0[0:3], x0[6:9]]).T)
    v = np.ascontiguousarray(np.array([x0[3:6], x0[9:12]]).T)
    r1, v1 = shfield.propagate(r, v, np.tile(J, (2, 1)), s.dt, b.mu, b.radius, shfield.basis_tables(names), 2,
                               t=100.0, omega=b.omega, W0=0.3)
    r2, v2 = propagate_components(r.copy(), v.copy(), s.dt, b.mu, b.radius, np.full(2, b.J2), np.full(2, b.J3), 2,
                                  C22=np.full(2, b.C22), S22=np.full(2, b.S22), t=100.0, omega=b.omega, W0=0.3)
    assert np.abs(r1 - r2).max() < 1e-11 and np.abs(v1 - v2).max() < 1e-14
    dts = np.full(15, s.dt)
    X, D = shfield.trajectory_sensitivities(x0, J, names, dts, b.mu, b.radius, 2, t0=50.0, omega=b.omega, W0=0.3)
    X2, D2 = variational.trajectory_sensitivities(x0, [b.J2, b.J3, b.C22, b.S22], ["J2", "J3", "C22", "S22"], {},
                                                  dts, b.mu, b.radius, 2, t0=50.0, omega=b.omega, W0=0.3)
    assert np.abs(X - X2).max() < 1e-10
    assert np.abs(D[..., :12] - D2[..., :12]).max() < 1e-12 * np.abs(D2[..., :12]).max()
    for old, new, factor in (("J2", "C20", -1 / gravity.normalise(2, 0)), ("J3", "C30", -1 / gravity.normalise(3, 0)),
                             ("C22", "C22", 1 / gravity.normalise(2, 2)), ("S22", "S22", 1 / gravity.normalise(2, 2))):
        a, c = D2[..., 12 + ["J2", "J3", "C22", "S22"].index(old)], D[..., 12 + names.index(new)] * factor
        assert np.abs(a - c).max() < 1e-12 * np.abs(a).max(), old
    # variational.trajectory_sensitivities dispatches a degree set to the set's own equations
    X3, D3 = variational.trajectory_sensitivities(x0, J, names, {}, dts, b.mu, b.radius, 2, t0=50.0, omega=b.omega,
                                                  W0=0.3)
    assert np.array_equal(X3, X) and np.array_equal(D3, D)


def test_augmented_points_of_a_degree_set_move_as_the_J2_J3_C22_S22_points():
    s, b, x0 = _vesta()
    names, J = _named_set(b, 2)
    w = ukf.Weights(L=12 + 5, alpha=1.0, beta=2.0, kappa=0.0)
    new = augmented.AugmentedConfig(names=names, fixed={}, weights=w, omega=b.omega, W0=0.2)
    old = augmented.AugmentedConfig(names=("J2", "C22", "S22"), fixed={"J3": 0.0}, weights=w, omega=b.omega, W0=0.2)
    assert new.degree_n and not old.degree_n
    rng = np.random.default_rng(3)
    chi_old = np.concatenate([x0 + rng.normal(0, 0.1, (4, 12)) * np.tile(np.r_[[1.0] * 3, [1e-4] * 3], 2),
                              np.array([[b.J2, b.C22, b.S22]] * 4) * (1 + rng.normal(0, 0.1, (4, 3)))], axis=1)[None]
    chi_new = np.zeros((1, 4, 17))
    chi_new[..., :12] = chi_old[..., :12]
    chi_new[..., 12] = -chi_old[..., 12] / gravity.normalise(2, 0)
    chi_new[..., 15] = chi_old[..., 13] / gravity.normalise(2, 2)
    chi_new[..., 16] = chi_old[..., 14] / gravity.normalise(2, 2)
    a = augmented.propagate_points(chi_old, s.dt, b.mu, b.radius, old, 2, t=30.0)
    c = augmented.propagate_points(chi_new, s.dt, b.mu, b.radius, new, 2, t=30.0)
    assert np.abs(a[..., :12] - c[..., :12]).max() < 1e-11


def test_the_coefficient_and_state_partials_match_finite_differences():
    s, b, x0 = _vesta()
    names, J = _named_set(b, 4)
    J = J + 1e-3 * np.random.default_rng(0).standard_normal(J.size)  # every term non-zero
    dts = np.full(10, s.dt)
    args = (names, dts, b.mu, b.radius, 2)
    kw = dict(t0=20.0, omega=b.omega, W0=0.1)
    X, D = shfield.trajectory_sensitivities(x0, J, *args, **kw)
    for j in (0, 3, 8, 14, 20):
        h = 1e-6
        Jp, Jm = J.copy(), J.copy()
        Jp[j] += h
        Jm[j] -= h
        fd = (shfield.trajectory_sensitivities(x0, Jp, *args, **kw)[0]
              - shfield.trajectory_sensitivities(x0, Jm, *args, **kw)[0]) / (2 * h)
        assert np.abs(fd - D[..., 12 + j]).max() < 1e-6 * np.abs(fd).max(), names[j]
    for i, h in ((0, 1e-4), (4, 1e-7), (8, 1e-4), (11, 1e-7)):
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        fd = (shfield.trajectory_sensitivities(xp, J, *args, **kw)[0]
              - shfield.trajectory_sensitivities(xm, J, *args, **kw)[0]) / (2 * h)
        assert np.abs(fd - D[..., i]).max() < 1e-6 * np.abs(fd).max(), i


def test_the_hand_over_maps_the_bank_order_to_the_set_order():
    c = FilterConfig.from_scenario(Scenario.model_validate(_payload()))
    n = 12 + 21
    rng = np.random.default_rng(1)
    A = rng.standard_normal((n, n))
    P = A @ A.T
    a = rng.standard_normal(n)
    a2, P2 = c.sh.to_state(a, P)
    f2, f3 = -1 / gravity.normalise(2, 0), -1 / gravity.normalise(3, 0)
    assert a2[12] == pytest.approx(f2 * a[12]) and a2[12 + 5] == pytest.approx(f3 * a[13])
    assert a2[13] == a[14] and a2[12 + 6] == a[12 + 2 + 4]  # C21 is the first off-grid, C31 the fifth
    assert P2[12, 17] == pytest.approx(f2 * f3 * P[12, 13]) and np.array_equal(a2[:12], a[:12])
    from liaison.estimator.handover import grid_first

    order = grid_first(c)
    assert np.array_equal(np.sort(order), np.arange(21)) and order[0] == 0 and order[1] == 5


# --- the bound ---------------------------------------------------------------------------------

def _small_scenario(steps=6):
    d = _payload(estimate_degree=3)
    d["truth"]["field"] = {"degree": 4, "power_law": {"K": 0.015, "from_degree": 2}}
    d.update(steps=steps, duration_periods=0.3)
    return Scenario.model_validate(d)


def test_the_bound_matches_finite_differences_of_the_truth_propagator():
    """The Fisher information of the degree-3 set from the set's variational equations against
    one from central differences of the measurements through gravity.propagate_sh (the truth's
    propagator, separate code), the degree-4 truth field's entries perturbed."""
    s = _small_scenario()
    nu0 = [30.0, 250.0]
    names, J_true, base = crlb.degree_set_truth(s)
    F = crlb.degree_set_fisher(s, nu0, with_prior=False)
    x0 = initial_true_state(s, nu0)
    C0, S0 = base
    b = s.body

    def measurements(theta):
        C, S = C0.copy(), S0.copy()
        for name, value in zip(names, theta[12:]):
            which, n, m = shfield.parse(name)
            (C if which == 0 else S)[n, m] += value
        r = np.ascontiguousarray(np.array([theta[0:3], theta[6:9]]).T)
        v = np.ascontiguousarray(np.array([theta[3:6], theta[9:12]]).T)
        out = []
        for k in range(s.steps):
            r, v = gravity.propagate_sh_numpy(r, v, s.dt, s.true_mu, b.radius, C, S, s.propagator_substeps,
                                              t=k * s.dt, omega=b.omega, W0=b.W0)
            out.append(range_rangerate(np.concatenate([r[:, 0], v[:, 0], r[:, 1], v[:, 1]])[None])[0])
        return np.array(out)

    theta = np.concatenate([x0, J_true])
    steps = np.concatenate([np.full(3, 1e-3), np.full(3, 1e-6)] * 2 + [np.full(len(names), 1e-5)])
    H = np.empty((s.steps, 2, theta.size))
    for i in range(theta.size):
        tp, tm = theta.copy(), theta.copy()
        tp[i] += steps[i]
        tm[i] -= steps[i]
        H[..., i] = (measurements(tp) - measurements(tm)) / (2 * steps[i])
    mn = s.true_measurement_noise
    F_fd = np.einsum("kai,a,kaj->ij", H, [1 / mn.range_variance, 1 / mn.range_rate_variance], H)
    d = np.sqrt(np.diag(F))
    assert np.abs((F - F_fd) / np.outer(d, d)).max() < 1e-5
    # and the bound itself: the prior added, the sigmas agree
    prior = crlb.degree_set_prior(s)
    cov, _ = crlb.bound_from_fisher(F + prior)
    cov_fd, _ = crlb.bound_from_fisher(0.5 * (F_fd + F_fd.T) + prior)
    assert np.allclose(np.sqrt(np.diag(cov))[12:], np.sqrt(np.diag(cov_fd))[12:], rtol=1e-3)
    assert np.allclose(crlb.degree_set_bound(s, nu0), np.sqrt(np.diag(cov))[12:], rtol=1e-9)


def test_the_prior_of_the_bound_is_the_power_law_off_the_grid():
    s = _small_scenario()
    prior = np.diag(crlb.degree_set_prior(s))[12:]
    names = shfield.degree_names(3)
    K = s.truth.field.power_law.K
    for name, p in zip(names, prior):
        assert p == (0.0 if name in ("C20", "C30") else pytest.approx((int(name[1]) ** 2 / K) ** 2))


# --- end to end ----------------------------------------------------------------------------------

def _degree_2_scenario() -> Scenario:
    """A degree-2 set (its grid over J2 alone) about a degree-2 power-law truth, 80 steps."""
    d = _payload(estimate_degree=2)
    d["mmae"]["grids"].pop("J3")
    d["truth"]["coefficients"] = ["J2", "C22", "S22"]
    d["truth"]["field"] = {"degree": 2, "power_law": {"K": 0.015, "from_degree": 2}}
    d.update(steps=80, duration_periods=2.0)
    return Scenario.model_validate(d)


def test_a_short_degree_2_run_estimates_the_set():
    """Vesta with a degree-2 truth (the preset's J2, C22, S22 and drawn C21, S21; J3 kept), the
    degree-2 set estimated: the pipeline runs through the bank, the hand-over and the smoother
    and every coefficient lands within 5 of its own sigmas of the truth (a loose check: the
    efficiency is the study's, scripts/degree_n_study.py)."""
    from liaison.estimator import estimate
    from liaison.simulate import simulate, trial_rng

    s = _degree_2_scenario()
    sim = simulate(s, trial_rng(43, 0))
    config = FilterConfig.from_scenario(s)
    est = estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, config)
    assert est.J_names == ("C20", "C21", "S21", "C22", "S22")
    truth = shfield.values_from_tables(est.J_names, *sim.field, s.true_field_radius, s.body.radius)
    assert np.all(np.isfinite(est.J_final)) and est.handover_step is not None
    z = (est.J_final - truth) / est.sigma_J_final
    assert np.all(np.abs(z) < 5), z
    bound = crlb.degree_set_bound(s, sim.nu0_deg, sim.field)
    assert np.all(est.sigma_J_final > 0.5 * bound) and np.all(np.isfinite(bound))


def test_the_compiled_model_agrees_with_the_numpy_reference():
    s, b, x0 = _vesta()
    names, J = _named_set(b, 4)
    J = J + 1e-3 * np.random.default_rng(2).standard_normal(J.size)
    dts = np.full(12, s.dt)
    kw = dict(t0=7.0, omega=b.omega, W0=0.4)
    X, D = shfield.trajectory_sensitivities_compiled(x0, J, names, dts, b.mu, b.radius, 2, **kw)
    X2, D2 = shfield.trajectory_sensitivities_numpy(x0, J, names, dts, b.mu, b.radius, 2, **kw)
    assert np.abs(X - X2).max() < 1e-11 and np.abs(D - D2).max() < 1e-12 * np.abs(D2).max()
    rng = np.random.default_rng(5)
    r = np.array([x0[0:3]]).T + rng.normal(0, 0.3, (3, 9))
    v = np.array([x0[3:6]]).T + rng.normal(0, 1e-5, (3, 9))
    co = J + 1e-3 * rng.standard_normal((9, J.size))
    tables = shfield.basis_tables(names)
    r1, v1 = shfield.propagate(r, v, co, s.dt, b.mu, b.radius, tables, 2, t=3.0, omega=b.omega, W0=0.1)
    r2, v2 = shfield.propagate_numpy(r, v, co, s.dt, b.mu, b.radius, tables, 2, t=3.0, omega=b.omega, W0=0.1)
    assert np.abs(r1 - r2).max() < 1e-11 and np.abs(v1 - v2).max() < 1e-14


def test_back_propagation_in_the_set_returns_to_the_start():
    s, b, x0 = _vesta()
    names, J = _named_set(b, 4)
    dts = np.full(8, s.dt)
    X, _ = shfield.trajectory_sensitivities(x0, J, names, dts, b.mu, b.radius, 2, t0=40.0, omega=b.omega, W0=0.2)
    back = shfield.back_propagate(X[-1], J, names, dts, b.mu, b.radius, 2, rotation=(40.0, b.omega, 0.2))
    assert np.abs(back[[0, 1, 2, 6, 7, 8]] - x0[[0, 1, 2, 6, 7, 8]]).max() < 1e-9


def test_the_smoother_starts_a_degree_set_in_its_own_field():
    """smoother.back_propagate (the smoother's start) goes back in the set's field: built from the
    J2/J3/C22/S22 names, a degree set (which has none) went back in a two-body field, and its fit
    started thousands of chi-square units away (3 of 41 trials of seed 41 refused)."""
    from liaison import smoother
    s, b, x0 = _vesta()
    names, J = _named_set(b, 4)
    dts = np.full(8, s.dt)
    X, _ = shfield.trajectory_sensitivities(x0, J, names, dts, b.mu, b.radius, 2, t0=40.0, omega=b.omega, W0=0.2)
    back = smoother.back_propagate(X[-1], J, names, {}, dts, b.mu, b.radius, 2, rotation=(40.0, b.omega, 0.2))
    assert np.abs(back[[0, 1, 2, 6, 7, 8]] - x0[[0, 1, 2, 6, 7, 8]]).max() < 1e-9
    two_body = smoother.back_propagate(X[-1], np.zeros(2), ("J2", "J3"), {}, dts, b.mu, b.radius, 2)
    assert np.abs(two_body[[0, 1, 2, 6, 7, 8]] - x0[[0, 1, 2, 6, 7, 8]]).max() > 1e-6  # the check can fail


def test_a_monte_carlo_trial_of_a_degree_set_is_judged_against_its_realised_field():
    """montecarlo.run_trial (the CLI's, the service's and the studies' path) takes the set's truth
    from the trial's realised field and its bound along it: before, it looked the set's names up
    among J2/J3/C22/S22 and failed on a scenario that had validated."""
    from liaison.montecarlo import run_trial
    from liaison.simulate import simulate, trial_rng
    d = _payload()
    d["truth"]["field"] = {"degree": 4, "power_law": {"K": 0.0154, "from_degree": 2}}
    d.update(steps=12, seed=47)
    s = Scenario.model_validate(d)
    tr = run_trial(s, 0)
    sim = simulate(s, trial_rng(47, 0))
    names = shfield.degree_names(4)
    assert tr.J_names == list(names) and tr.J_final.shape == (21,)
    np.testing.assert_array_equal(tr.J_true, shfield.values_from_tables(names, *sim.field, s.true_field_radius,
                                                                        s.body.radius))
    np.testing.assert_allclose(tr.crlb_sigma_J, crlb.degree_set_bound(s, sim.nu0_deg, sim.field), rtol=1e-12)
    assert np.all(np.isfinite(tr.crlb_sigma_J)) and tr.criteria and tr.self_check is not None


# --- the smoother's starts from the prior ----------------------------------------------------------

def _diverged_onboard(s, offset_km=200.0):
    """A trial of ``s`` and an onboard answer that diverged: the true states moved by
    +-``offset_km`` in each position axis of the two spacecraft, J 1000 bound sigmas off
    (the bound only for a degree set)."""
    from liaison.estimator.results import Series
    from liaison.simulate import simulate, trial_rng
    sim = simulate(s, trial_rng(43, 0))
    config = FilterConfig.from_scenario(s)
    x = sim.x_true.copy()
    x[:, 0:3] += offset_km
    x[:, 6:9] -= offset_km
    return sim, config, Series(sim.t[1:], sim.z, sim.x0_est, sim.P0, 0.0), x


def _fit_pass_alone(series, x, J, config):
    """The smoother's fit as the presets run it (the filter-started fit and its continuation)."""
    from liaison import smoother
    from liaison.estimator.checks import off_grid_priors, rotation
    dts = np.diff(np.concatenate([[series.t0], series.times]))
    return smoother.fit_pass(series.z, dts, series.x0, series.P0, x, J, config.names, config.fixed, config.mu,
                             config.radius, config.R, config.substeps, config.smoother_alpha,
                             priors=off_grid_priors(config), rotation=rotation(series.t0, config))


def test_a_diverged_onboard_answer_is_recovered_from_the_prior():
    """A degree-2 set whose onboard filter diverged (states 200 km off, J 1000 bound sigmas off):
    the fit started from it is refused (the check can fail), the continuation from the prior
    (the filter's initial estimate and the step-0 J) passes its chi-square test within 5 bound
    sigmas of the truth, and it is the stage's answer (seed 43: trials 2, 22, 32, 33)."""
    from liaison.estimator import smoother as stage
    s = _degree_2_scenario()
    sim, config, series, x = _diverged_onboard(s)
    truth = shfield.values_from_tables(config.names, *sim.field, s.true_field_radius, s.body.radius)
    bound = crlb.degree_set_bound(s, sim.nu0_deg, sim.field)
    J = truth + 1000.0 * bound
    alone = _fit_pass_alone(series, x, J, config)
    assert not alone.accepted
    result, adopted, found = stage.run(series, x, J, config.names, config)
    rec = result.as_record()
    assert adopted and rec["accepted"] and rec["from_prior"] == "eighths" and rec["starts"] == alone.starts + 1
    assert rec["chi2"] <= rec["chi2_limit"] and rec["chi2"] < alone.fit.cost
    assert np.all(np.abs((result.J - truth) / bound) < 5.0)


def test_the_initial_J_is_the_step_0_J_of_the_history():
    from liaison.estimator import estimate
    from liaison.estimator import smoother as stage
    from liaison.simulate import simulate, trial_rng
    d = _payload(estimate_degree=2)
    d["mmae"]["grids"].pop("J3")
    d.update(steps=3)
    s = Scenario.model_validate(d)
    config = FilterConfig.from_scenario(s)
    sim = simulate(s, trial_rng(43, 0))
    est = estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, dataclasses.replace(config, smoother=False))
    np.testing.assert_array_equal(stage.initial_J(config), est.J[0])


def test_a_preset_smoother_has_no_start_from_the_prior():
    """The presets' sets are not degree sets: their smoother stage is the filter-started fit alone,
    bit for bit, refused when that is refused (tests/test_pinned_answers.py pins their answers)."""
    from liaison.estimator import smoother as stage
    s = get_preset("vesta-j2").model_copy(update={"steps": 40})
    sim, config, series, x = _diverged_onboard(s)
    J = np.array([0.5 * config.grid.values[:, 0].max()])
    alone = _fit_pass_alone(series, x, J, config)
    result, adopted, found = stage.run(series, x, J, config.names, config)
    rec = result.as_record()
    assert "from_prior" not in rec and found.starts == alone.starts
    assert adopted == alone.accepted and rec["chi2"] == alone.fit.cost
    np.testing.assert_array_equal(result.J, alone.fit.J)
    np.testing.assert_array_equal(result.sigma_J, alone.fit.sigma_J)


def test_a_grid_axis_outside_the_set_is_refused_naming_the_axis():
    """A degree-2 set beside a J3 grid axis validated, then failed in a batch fit (shapes 18 against
    17); a grid axis without an entry in the set is now refused at its own field."""
    d = _payload(estimate_degree=2)
    msg = _errors(d)
    assert msg.startswith("mmae.grids.J3:") and "no entry in the degree-2 set" in msg, msg
    del d["mmae"]["grids"]["J3"]
    assert Scenario.model_validate(d).estimated_set_model().names == shfield.degree_names(2)
