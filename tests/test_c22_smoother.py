"""The smoother's variational equations in the rotating degree-2 field (issue 12, point 3):
the gradient and the C22/S22 partials against central differences of the acceleration,
the sensitivities against central differences of the propagator and of SciPy's DOP853,
and the fit with the off-grid priors."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from liaison.dynamics import inertial_acceleration, propagate
from liaison.estimator import FilterConfig, estimate
from liaison.measurements import range_rangerate
from liaison.catalog import get_preset
from liaison.scenario import Scenario
from liaison.simulate import initial_true_state, simulate, trial_rng
from liaison.smoother import back_propagate, chi2_limit, smooth
from liaison.variational import measurement_jacobian, rotating_gravity, trajectory_sensitivities

B = get_preset("vesta-mismatch").body
MU, RADIUS, OMEGA, W0 = B.mu, B.radius, B.omega, 0.7
FIELD = {"J2": B.J2, "J3": B.J3, "C22": B.C22, "S22": B.S22}
P0 = np.diag([0.12] * 3 + [7.5e-9] * 3 + [0.12] * 3 + [7.5e-9] * 3)
RM = np.diag([1e-5, 1e-7])


def _acc(r, t, **kw):
    f = {**FIELD, **kw}
    return inertial_acceleration(r, t, MU, RADIUS, f["J2"], f["J3"], f["C22"], f["S22"], OMEGA, W0)


@pytest.mark.parametrize("r, t", [([300.0, -120.0, 210.0], 0.0), ([0.0, 10.0, 400.0], 5000.0),
                                  ([-280.0, 310.0, -90.0], 12345.0)])
def test_rotating_gradient_and_tesseral_partials(r, t):
    r = np.array(r)
    a, G, d2, d3, dC, dS = rotating_gravity(r, t, MU, RADIUS, omega=OMEGA, W0=W0, **FIELD)
    np.testing.assert_allclose(a, _acc(r, t), rtol=1e-13, atol=1e-20)
    h = 1e-3
    G_fd = np.stack([(_acc(r + h * e, t) - _acc(r - h * e, t)) / (2 * h) for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(G, G_fd, rtol=0, atol=1e-9 * np.abs(G).max())
    np.testing.assert_allclose(G, G.T, atol=1e-14 * np.abs(G).max())
    base = _acc(r, t, J2=0.0, J3=0.0, C22=0.0, S22=0.0)
    for d, name in ((d2, "J2"), (d3, "J3"), (dC, "C22"), (dS, "S22")):
        unit = {k: 0.0 for k in FIELD}
        unit[name] = 1.0
        ref = _acc(r, t, **unit) - base
        np.testing.assert_allclose(d, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    # the tesseral gradient alone (without the two-body term) is resolved too
    _, G0, *_ = rotating_gravity(r, t, MU, RADIUS, J2=B.J2, J3=B.J3, omega=OMEGA, W0=W0)
    Gt_fd = G_fd - np.stack([(_acc(r + h * e, t, C22=0.0, S22=0.0) - _acc(r - h * e, t, C22=0.0, S22=0.0)) / (2 * h)
                             for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(G - G0, Gt_fd, rtol=0, atol=1e-6 * np.abs(Gt_fd).max())


def _scenario(steps=15):
    d = get_preset("vesta-mismatch").model_dump()
    d["body"]["W0"] = W0
    d.update(steps=steps, duration_periods=4.0 * steps / 200)
    return Scenario.model_validate(d)


NAMES = ["J2", "C22", "S22"]


def _run(x0, J, dts, t0, substeps=2):
    values = {"J3": B.J3, **dict(zip(NAMES, J))}
    x = x0.reshape(2, 6)
    out, t = [], t0
    for dt in dts:
        x = propagate(x, dt, MU, RADIUS, values["J2"], values["J3"], substeps, C22=values["C22"], S22=values["S22"],
                      t=t, omega=OMEGA, W0=W0)
        out.append(x.reshape(12))
        t += dt
    return np.array(out)


def test_sensitivities_are_the_derivative_of_the_rotating_propagator():
    s = _scenario()
    x0 = initial_true_state(s, [30.0, 200.0])
    dts = np.full(s.steps, s.dt)
    J = np.array([B.J2, B.C22, B.S22])
    t0 = 3 * s.dt
    X, D = trajectory_sensitivities(x0, J, NAMES, {"J3": B.J3}, dts, MU, RADIUS, 2, t0=t0, omega=OMEGA, W0=W0)
    np.testing.assert_allclose(X, _run(x0, J, dts, t0), rtol=0, atol=1e-10)  # the propagator's states
    assert D.shape == (s.steps, 12, 15)
    steps = np.r_[np.full(3, 1e-4), np.full(3, 1e-7), np.full(3, 1e-4), np.full(3, 1e-7), 1e-3 * np.abs(J)]
    for i in range(15):
        e = np.zeros(15)
        e[i] = steps[i]
        th = np.r_[x0, J]
        fd = (_run(th[:12] + e[:12], th[12:] + e[12:], dts, t0) - _run(th[:12] - e[:12], th[12:] - e[12:], dts, t0)) \
            / (2 * steps[i])
        assert np.max(np.abs(D[..., i] - fd)) <= 1e-6 * np.max(np.abs(fd)) + 1e-12, i


def test_measurement_sensitivities_match_dop853_in_the_turning_field():
    s = _scenario()
    x0 = initial_true_state(s, [30.0, 200.0])
    dts = np.full(s.steps, s.dt)
    J = np.array([B.J2, B.C22, B.S22])
    X, D = trajectory_sensitivities(x0, J, NAMES, {"J3": B.J3}, dts, MU, RADIUS, 2, omega=OMEGA, W0=W0)
    H = measurement_jacobian(X) @ D
    t_eval = np.cumsum(dts)

    def z_ref(**kw):
        legs = []
        for k in range(2):
            sol = solve_ivp(lambda t, y: np.concatenate([y[3:], _acc(y[:3], t, **kw)]), (0.0, t_eval[-1]),
                            x0[6 * k:6 * k + 6], method="DOP853", rtol=1e-13, atol=1e-14, t_eval=t_eval)
            legs.append(sol.y.T)
        return range_rangerate(np.concatenate(legs, axis=-1))

    np.testing.assert_allclose(range_rangerate(X), z_ref(), rtol=0, atol=1e-9)
    for col, name in ((12, "J2"), (13, "C22"), (14, "S22")):
        h = 1e-3 * FIELD[name]
        ref = (z_ref(**{name: FIELD[name] + h}) - z_ref(**{name: FIELD[name] - h})) / (2 * h)
        assert np.max(np.abs(H[..., col] - ref)) <= 1e-5 * np.max(np.abs(ref)), name


def test_back_propagation_in_the_turning_field_inverts_the_forward_run():
    s = _scenario(steps=30)
    x0 = initial_true_state(s, [10.0, 100.0])
    dts = np.full(s.steps, s.dt)
    J = np.array([B.J2, B.C22, B.S22])
    X = _run(x0, J, dts, 2.0 * s.dt)
    back = back_propagate(X[-1], J, NAMES, {"J3": B.J3}, dts, MU, RADIUS, 2, rotation=(2.0 * s.dt, OMEGA, W0))
    np.testing.assert_allclose(back, x0, atol=1e-8)


def test_the_fit_recovers_the_tesseral_truth_from_noise_free_data_with_the_priors():
    s = _scenario(steps=60)
    x0 = initial_true_state(s, [10.0, 100.0])
    dts = np.full(s.steps, s.dt)
    J = np.array([B.J2, B.C22, B.S22])
    z = range_rangerate(_run(x0, J, dts, 0.0))
    rng = np.random.default_rng(1)
    start = x0 + rng.standard_normal(12) * np.sqrt(np.diag(P0)) * 0.3
    priors = {"C22": (B.C22, 5e-3), "S22": (B.S22, 5e-3)}  # centred on the truth: exact recovery
    fit = smooth(z, dts, x0, P0, start, np.array([1.01, 0.9, 0.9]) * J, NAMES, {"J3": B.J3}, MU, RADIUS, RM, 2,
                 priors=priors, rotation=(0.0, OMEGA, W0))
    assert fit.converged
    assert np.all(np.abs(fit.J - J) < 1e-3 * fit.sigma_J), (fit.J - J) / fit.sigma_J
    assert np.all(fit.sigma_J[1:] < 5e-3 * 5e-3)  # the data, not the prior, determine them (60 steps)
    # the prior's information sits on its diagonal entries: a weaker prior, a (slightly) larger sigma
    weak = smooth(z, dts, x0, P0, fit.x0, fit.J, NAMES, {"J3": B.J3}, MU, RADIUS, RM, 2,
                  priors={"C22": (B.C22, 1.0), "S22": (B.S22, 1.0)}, rotation=(0.0, OMEGA, W0))
    assert np.all(weak.sigma_J[1:] >= fit.sigma_J[1:])


def test_the_chi_square_test_counts_the_priors():
    assert chi2_limit(100, 3, 1e-3, priors=2) == chi2_limit(100, 1, 1e-3)


def test_the_pipeline_smooths_J2_C22_S22():
    d = get_preset("vesta-mismatch").model_dump()
    d["mmae"]["grids"].pop("J3")
    d["mmae"]["grids"]["J2"]["count"] = 40
    d["estimator"].update(estimate=["J2", "C22", "S22"], smoother=True,
                          priors={"C22": {"mean": 0.0, "sigma": 5e-3}, "S22": {"mean": 0.0, "sigma": 5e-3}})
    s = Scenario.model_validate(d)
    sim = simulate(s, trial_rng(1, 0))
    est = estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, FilterConfig.from_scenario(s))
    st = est.stages["smoother"]
    assert len(st["J"]) == 3 and st["accepted"], st
    truth = np.array([B.J2, B.C22, B.S22])
    assert np.all(np.abs(st["J"] - truth) < 5 * st["sigma_J"]), ((st["J"] - truth) / st["sigma_J"])
    assert np.array_equal(est.J_final, st["J"])
