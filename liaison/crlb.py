"""Cramer-Rao lower bound on the estimated coefficients (J2, J3, C22, S22): an observability diagnostic.

For a scenario and its two initial true anomalies, the batch Fisher information of the
inter-satellite range and range-rate measurements at steps ``k = 1..K`` (``t_k = k dt``)
is

    F = sum_k H_k^T R^-1 H_k + blkdiag(P0^-1, 0),

with ``H_k = d z_k / d theta`` (2 x (12 + nJ)), ``theta = [x0 (12), J (nJ)]`` the
initial two-spacecraft state ``[r1, v1, r2, v2]`` and the estimated coefficients, all
evaluated along the TRUE trajectory: the whole truth field of :meth:`Scenario.true_field`
(J2, J3 and, when the truth has them, C22 and S22 turning with the body from t = 0), so
the estimated coefficients may include C22 and S22. The bound is about the data the
truth simulates (the scenario's ``truth`` block, issue 25), for an estimator that knows the
truth's model: the trajectory propagates with the truth's GM (``Scenario.true_mu``) and
``R`` is the truth's noise (``Scenario.true_measurement_noise``: ``truth.measurement_noise``,
or the filters' own when it is null), since the information the data hold is set by the
noise they were drawn with, not by the weight a filter gives them. A constant range bias
(``truth.range_bias``) moves no sensitivity and leaves F unchanged. The bound of the
filters' own, misspecified, model is :mod:`liaison.misspecified`'s. The prior P0 acts on the 12 states;
a coefficient on the grid has no prior, and one estimated off the grid
(``estimator.priors``) has the filter's own, 1 / sigma^2 on its diagonal. Process noise is ignored (deterministic dynamics): with the paper's
``Q`` it is many orders of magnitude below the measurement information. The bound is
``cov(theta_hat) >= F^-1`` for any unbiased estimator using the same data and prior.

Sensitivities
-------------
``H_k`` comes from central finite differences of the full nonlinear propagation with
the project's propagator (:func:`liaison.dynamics.propagate`, the same fixed RKN8 step
``dt / propagator_substeps`` the filters use). Each spacecraft's dynamics depends only
on its own state and on J, so the perturbed runs are batched per spacecraft:
``1 + 2 (6 + nJ)`` trajectories each. The step of parameter ``i`` is
``rel_step * scale_i`` with ``scale`` = ``|r0|`` (km) for positions, ``|v0|`` (km/s)
for velocities and ``max(|J_true|, J_STEP_FLOOR)`` for a coefficient. With an order-8
integrator of fixed step the map ``theta -> z_k`` is smooth in theta, so the central
difference error is ``O(h^2)`` plus round-off ``O(eps / h)``; ``DEFAULT_REL_STEP``
balances them (see ``tests/test_crlb.py``, which compares two steps a decade apart).

A degree-N truth field (``truth.field``, issue 29)
--------------------------------------------------
The bound's trajectory then has the truth's degree-N field too (propagated by
:func:`liaison.gravity.propagate_prepared` at the field's reference radius, turning with the
body), the estimated coefficients perturbed in its named entries (Cbar20, Cbar30, Cbar22,
Sbar22): one field per distinct set of coefficients, ``1 + 2 nJ`` per step. The power law's
per-trial draws are not known to the bound (:func:`trial_bound` sees a trial's anomalies, not
its RNG), so the bound is about the field's **mean**: the table and the named terms, the draws
at their mean 0 (:func:`liaison.simulate.true_field_tables` without an RNG). :func:`crlb` says
so in its result (``truth_field``).

Units: km, s, km/s; J dimensionless.
"""

from __future__ import annotations

import numpy as np

from liaison import gravity
from liaison.dynamics import CHUNK, propagate_recorded
from liaison.errors import Cancelled
from liaison.measurements import range_rangerate
from liaison.orbits import elements_to_cartesian

DEFAULT_REL_STEP = 1e-5
J_STEP_FLOOR = 1e-4  # scale of the J step when the true value is 0 (J absent from the truth)
NU0_DRAW_DEG = (0.0, 359.0)  # the trials' uniform draw of a free initial true anomaly


# --- trajectories and sensitivities --------------------------------------------------

def initial_states(scenario, nu0_deg) -> np.ndarray:
    """Initial Cartesian states of both spacecraft.

    Parameters
    ----------
    scenario : Scenario
    nu0_deg : (..., 2) deg, initial true anomalies of spacecraft 1 and 2

    Returns
    -------
    (..., 2, 6) km, km/s.
    """
    nu0 = np.asarray(nu0_deg, float)
    states = []
    for k, orbit in enumerate(scenario.orbits):
        states.append(elements_to_cartesian(scenario.body.mu, orbit.a, orbit.e, orbit.i,
                                            orbit.raan, orbit.argp, nu0[..., k]))
    return np.stack(states, axis=-2)


def _step_sizes(x0, J_true, rel_step) -> np.ndarray:
    """Finite-difference steps per spacecraft and parameter.

    Parameters
    ----------
    x0 : (..., 2, 6) km, km/s;  J_true : (nJ,);  rel_step : dimensionless

    Returns
    -------
    (..., 2, 6 + nJ): km for positions, km/s for velocities, dimensionless for J.
    """
    rn = np.linalg.norm(x0[..., :3], axis=-1, keepdims=True)
    vn = np.linalg.norm(x0[..., 3:], axis=-1, keepdims=True)
    state_scale = np.concatenate([np.repeat(rn, 3, -1), np.repeat(vn, 3, -1)], axis=-1)
    j_scale = np.broadcast_to(np.maximum(np.abs(J_true), J_STEP_FLOOR), x0.shape[:-1] + (len(J_true),))
    return rel_step * np.concatenate([state_scale, j_scale], axis=-1)


def _truth_field(scenario) -> dict[str, float]:
    """J2, J3, C22, S22 of the true trajectory (terms absent from the truth are 0)."""
    return scenario.true_field()


def _perturbed_batch(scenario, x0, h):
    """Nominal and +-perturbed initial states and coefficients per spacecraft.

    Column 0 is the nominal run; columns ``1 + 2i`` and ``2 + 2i`` perturb parameter
    ``i`` (6 own states, then the estimated J) by ``+h_i`` and ``-h_i``.

    Parameters
    ----------
    x0 : (..., 2, 6);  h : (..., 2, p) with p = 6 + nJ

    Returns
    -------
    states (..., 2, 1 + 2p, 6), and coefficients: a dict J2, J3, C22, S22 -> (..., 2, 1 + 2p).
    """
    p = h.shape[-1]
    names = scenario.estimated
    truth = _truth_field(scenario)
    m = 1 + 2 * p
    states = np.repeat(x0[..., None, :], m, axis=-2).copy()
    coeffs = {c: np.full(x0.shape[:-1] + (m,), value) for c, value in truth.items()}
    for i in range(p):
        for col, sign in ((1 + 2 * i, 1.0), (2 + 2 * i, -1.0)):
            if i < 6:
                states[..., col, i] += sign * h[..., i]
            else:
                coeffs[names[i - 6]][..., col] += sign * h[..., i]
    return states, coeffs


def _poll(should_stop, k: int) -> None:
    """Raise :class:`liaison.errors.Cancelled` if ``should_stop()`` says so (step ``k``)."""
    if should_stop is not None and should_stop():
        raise Cancelled(f"stopped while computing the bound at step {k}")


def _propagate_steps(scenario, states, coeffs, should_stop=None, field=None) -> np.ndarray:
    """True states at steps 1..K with the project's propagator and the truth's GM
    (``Scenario.true_mu``), each step from its absolute time
    (k - 1) dt in the field that turns with the body (zonal: the time does not matter).
    states (..., 6), coeffs: J2, J3, C22, S22 -> (...) -> (K, ..., 6). ``should_stop``
    (optional callable() -> bool) is polled each step; True raises ``Cancelled``.
    With ``truth.field`` the truth's degree-N field (:func:`_propagate_steps_field`; ``field``,
    a realised (C, S), else the field's mean)."""
    if scenario.truth.field is not None:
        return _propagate_steps_field(scenario, states, coeffs, should_stop, field)
    out = np.empty((scenario.steps,) + states.shape)
    body, mu = scenario.body, scenario.true_mu  # the truth's GM: body.mu (1 + truth.gm_offset)
    shape = states.shape[:-1]
    flat = np.asarray(states, float).reshape(-1, 6).T  # component-major for the whole run (as propagate does)
    r, v = np.ascontiguousarray(flat[:3]), np.ascontiguousarray(flat[3:])
    c = {name: np.ascontiguousarray(np.broadcast_to(np.asarray(coeffs[name], float), shape).reshape(-1))
         for name in ("J2", "J3", "C22", "S22")}
    for k in range(0, scenario.steps, CHUNK):  # CHUNK steps in one compiled call
        _poll(should_stop, k)
        n = min(CHUNK, scenario.steps - k)
        moved = propagate_recorded(r, v, scenario.dt, n, mu, body.radius, c["J2"], c["J3"], scenario.propagator_substeps,
                                   C22=c["C22"], S22=c["S22"], omega=body.omega, W0=body.W0, first=k)
        out[k:k + n] = moved.transpose(0, 2, 1).reshape((n,) + states.shape)
        r, v = np.ascontiguousarray(moved[-1, :3]), np.ascontiguousarray(moved[-1, 3:])
    return out


NAMED = ("J2", "J3", "C22", "S22")


def _propagate_steps_field(scenario, states, coeffs, should_stop=None, field=None) -> np.ndarray:
    """:func:`_propagate_steps` in the truth's degree-N field: the points grouped by their
    coefficients (J2, J3, C22, S22 set in the field's named entries), one prepared field and
    one propagation call per group and step. ``field`` (C, S): the realised truth field, else
    its mean (:func:`liaison.simulate.true_field_tables` without an RNG)."""
    from liaison.simulate import true_field_tables, with_named_terms

    C0, S0 = true_field_tables(scenario) if field is None else field
    body, mu, radius = scenario.body, scenario.true_mu, scenario.true_field_radius
    shape = states.shape[:-1]
    flat = np.asarray(states, float).reshape(-1, 6)
    cols = np.stack([np.broadcast_to(np.asarray(coeffs[n], float), shape).reshape(-1) for n in NAMED], axis=1)
    combos, inverse = np.unique(cols, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    groups = []
    for g, combo in enumerate(combos):
        idx = np.flatnonzero(inverse == g)
        C, S = with_named_terms(C0, S0, dict(zip(NAMED, combo)), body.radius, radius)
        groups.append([idx, gravity.prepare_field(C, S), np.ascontiguousarray(flat[idx, :3].T),
                       np.ascontiguousarray(flat[idx, 3:].T)])
    out = np.empty((scenario.steps, flat.shape[0], 6))
    for k in range(scenario.steps):
        _poll(should_stop, k)
        for grp in groups:
            idx, prepared, r, v = grp
            grp[2], grp[3] = gravity.propagate_prepared(r, v, scenario.dt, mu, radius, prepared,
                                                        scenario.propagator_substeps, t=k * scenario.dt,
                                                        omega=body.omega, W0=body.W0)
            out[k, idx, :3], out[k, idx, 3:] = grp[2].T, grp[3].T
    return out.reshape((scenario.steps,) + states.shape)


def measurement_sensitivities(scenario, nu0_deg, rel_step: float = DEFAULT_REL_STEP, should_stop=None):
    """True measurements and their sensitivities at steps 1..K.

    Parameters
    ----------
    scenario : Scenario
    nu0_deg : (..., 2) deg, initial true anomalies
    rel_step : relative finite-difference step (see the module docstring)
    should_stop : optional callable() -> bool, polled each step; True raises ``Cancelled``

    Returns
    -------
    z : (K, ..., 2) true [range km, range-rate km/s]
    H : (K, ..., 2, 12 + nJ) dz/dtheta, theta = [r1, v1, r2, v2, J...]
    """
    names = scenario.estimated
    truth = _truth_field(scenario)
    J_true = np.array([truth[c] for c in names])
    nJ = len(names)
    x0 = initial_states(scenario, nu0_deg)
    h = _step_sizes(x0, J_true, rel_step)
    states, coeffs = _perturbed_batch(scenario, x0, h)
    traj = _propagate_steps(scenario, states, coeffs, should_stop)  # (K, ..., 2, m, 6)
    sc1, sc2 = traj[..., 0, :, :], traj[..., 1, :, :]  # (K, ..., m, 6)
    nom1, nom2 = sc1[..., :1, :], sc2[..., :1, :]
    z = range_rangerate(np.concatenate([nom1, nom2], axis=-1))[..., 0, :]

    # measurements with spacecraft 1 perturbed, spacecraft 2 perturbed, both (same J)
    z1 = range_rangerate(np.concatenate([sc1, np.broadcast_to(nom2, sc1.shape)], axis=-1))
    z2 = range_rangerate(np.concatenate([np.broadcast_to(nom1, sc2.shape), sc2], axis=-1))
    zb = range_rangerate(np.concatenate([sc1, sc2], axis=-1))  # (K, ..., m, 2)

    def diff(zz, i, hi):
        return (zz[..., 1 + 2 * i, :] - zz[..., 2 + 2 * i, :]) / (2.0 * hi[..., None])

    cols = [diff(z1, i, h[..., 0, i]) for i in range(6)]
    cols += [diff(z2, i, h[..., 1, i]) for i in range(6)]
    cols += [diff(zb, 6 + j, h[..., 0, 6 + j]) for j in range(nJ)]
    return z, np.stack(cols, axis=-1)


# --- Fisher information and the bound --------------------------------------------------

def prior_information(scenario, nJ: int) -> np.ndarray:
    """blkdiag(P0^-1, I_J): (12 + nJ, 12 + nJ), P0 from ``scenario.initial_covariance``;
    I_J is 0 for the grid's coefficients and 1 / sigma^2 for the off-grid ones (their
    ``estimator.priors``; ``nJ`` is ``len(scenario.estimated)``)."""
    p0 = scenario.initial_covariance
    per_sc = [1.0 / p0.position_variance] * 3 + [1.0 / p0.velocity_variance] * 3
    per_J = [1.0 / scenario.prior_of(c)[1] ** 2 if c in scenario.estimated_off_grid else 0.0
             for c in scenario.estimated]
    return np.diag(per_sc * 2 + per_J[:nJ] + [0.0] * (nJ - len(per_J)))


def fisher_information(scenario, nu0_deg=None, rel_step: float = DEFAULT_REL_STEP,
                       with_prior: bool = True, should_stop=None) -> np.ndarray:
    """Batch Fisher information F = sum_k H_k^T R^-1 H_k (+ blkdiag(P0^-1, 0)), R the truth's
    measurement noise (``Scenario.true_measurement_noise``).

    Parameters
    ----------
    scenario : Scenario
    nu0_deg : (..., 2) deg or None (see :func:`default_anomalies`)
    rel_step : relative finite-difference step
    with_prior : add the P0 prior on the 12 states
    should_stop : optional callable() -> bool, polled each step; True raises ``Cancelled``

    Returns
    -------
    (..., 12 + nJ, 12 + nJ), units of 1/(theta_i theta_j).
    """
    nu0 = default_anomalies(scenario) if nu0_deg is None else np.asarray(nu0_deg, float)
    _, H = measurement_sensitivities(scenario, nu0, rel_step, should_stop)
    mn = scenario.true_measurement_noise  # the noise the data are drawn with (the module docstring)
    r_inv = np.array([1.0 / mn.range_variance, 1.0 / mn.range_rate_variance])
    F = np.einsum("k...ai,a,k...aj->...ij", H, r_inv, H)
    if with_prior:
        F = F + prior_information(scenario, len(scenario.estimated))
    return 0.5 * (F + np.swapaxes(F, -1, -2))


def bound_from_fisher(F: np.ndarray):
    """Invert a Fisher matrix through its unit-diagonal (correlation) form.

    Parameters
    ----------
    F : (n, n) symmetric positive semi-definite

    Returns
    -------
    cov : (n, n) F^-1, or None if F is numerically singular
    cond : float, condition number of D^-1/2 F D^-1/2 with D = diag(F) (scale-free)
    """
    d = np.sqrt(np.diag(F))
    if not np.all(d > 0):
        return None, float("inf")
    Fn = F / np.outer(d, d)
    w, V = np.linalg.eigh(Fn)
    cond = float(w[-1] / w[0]) if w[0] > 0 else float("inf")
    if not (w[0] > w[-1] * 1e-15):
        return None, cond
    cov = (V / w) @ V.T / np.outer(d, d)
    return 0.5 * (cov + cov.T), cond


def default_anomalies(scenario) -> np.ndarray:
    """(2,) deg: each orbit's fixed ``true_anomaly``, or 0.0 where it is None."""
    return np.array([0.0 if o.true_anomaly is None else float(o.true_anomaly) for o in scenario.orbits])


def _summary(scenario, F, nu0) -> dict:
    """JSON-ready bound for one Fisher matrix (see :func:`crlb`)."""
    names = scenario.estimated
    truth = _truth_field(scenario)
    J_true = [float(truth[c]) for c in names]
    nJ = len(names)
    cov, cond = bound_from_fisher(F)
    finite_cond = cond if np.isfinite(cond) else None
    note = {} if scenario.truth.field is None else {"truth_field": _field_note(scenario)}
    if cov is None:
        return {"J_names": names, "J_true": J_true, "sigma_J": [None] * nJ,
                "sigma_J_rel_percent": [None] * nJ, "sigma_x0": [None] * 12,
                "correlation_J": [[None] * nJ for _ in range(nJ)],
                "nu0_deg": [float(v) for v in nu0], "steps": int(scenario.steps),
                "condition_number": finite_cond, **note}
    sig = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    sJ = sig[12:]
    corr = cov[12:, 12:] / np.outer(sJ, sJ)
    rel = [float(100.0 * s / abs(t)) if t != 0 else None for s, t in zip(sJ, J_true)]
    return {"J_names": names, "J_true": J_true, "sigma_J": [float(s) for s in sJ],
            "sigma_J_rel_percent": rel, "sigma_x0": [float(s) for s in sig[:12]],
            "correlation_J": [[float(c) for c in row] for row in corr],
            "nu0_deg": [float(v) for v in nu0], "steps": int(scenario.steps),
            "condition_number": finite_cond, **note}


def _field_note(scenario) -> str:
    """What the bound's trajectory has of a degree-N truth field (the module docstring)."""
    f = scenario.truth.field
    table = "no table" if f.coefficients is None else (f.coefficients if isinstance(f.coefficients, str)
                                                        else "an inline table")
    text = f"degree {f.degree} ({table}, the named terms the truth's)"
    if f.power_law is not None:
        text += (f"; the power law's per-trial draws (K = {f.power_law.K:g}, degrees {f.first_drawn_degree()}-"
                 f"{f.degree}) are not in the bound, which is about the field's mean")
    return text


def crlb(scenario, nu0_deg=None, rel_step: float = DEFAULT_REL_STEP) -> dict:
    """Cramer-Rao lower bound for one pair of initial true anomalies.

    Parameters
    ----------
    scenario : Scenario
    nu0_deg : (2,) deg or None: each orbit's fixed ``true_anomaly``, 0.0 where None
    rel_step : relative finite-difference step

    Returns
    -------
    JSON-ready dict: ``J_names``, ``J_true``, ``sigma_J`` (bound, dimensionless),
    ``sigma_J_rel_percent`` (100 sigma_J/|J_true|, null if J_true = 0), ``sigma_x0``
    (12 bounds on the initial state, km and km/s), ``correlation_J`` (nJ x nJ),
    ``nu0_deg`` (2), ``steps`` (K), ``condition_number`` (of the unit-diagonal Fisher
    matrix, null if infinite), and with ``truth.field`` ``truth_field``: what of the degree-N
    field the bound's trajectory has (the module docstring). Bounds are null if F is
    numerically singular.
    """
    nu0 = default_anomalies(scenario) if nu0_deg is None else np.asarray(nu0_deg, float).reshape(2)
    F = fisher_information(scenario, nu0, rel_step)
    return _summary(scenario, F, nu0)


def trial_bound(scenario, nu0_deg, rel_step: float = DEFAULT_REL_STEP, should_stop=None) -> np.ndarray:
    """The Cramer-Rao sigma of each estimated coefficient along one trial's own geometry.

    The same prior P0 and data as the trial's filter; the truth trajectory from the trial's
    initial true anomalies (its process-noise sample, far below the measurement noise, is
    not modelled). Costs one finite-difference batch of ``1 + 2 (6 + nJ)`` trajectories
    per spacecraft: about 10-20 ms on the paper's presets, 1-5 % of a trial.

    Parameters
    ----------
    scenario : Scenario;  nu0_deg : (2,) deg, the trial's initial true anomalies
    should_stop : optional callable() -> bool, polled each step; True raises ``Cancelled``

    Returns
    -------
    (nJ,) dimensionless sigma_J, NaN where the Fisher matrix is numerically singular
    """
    F = fisher_information(scenario, np.asarray(nu0_deg, float).reshape(2), rel_step, should_stop=should_stop)
    cov, _ = bound_from_fisher(F)
    if cov is None:
        return np.full(len(scenario.estimated), np.nan)
    return np.sqrt(np.clip(np.diag(cov)[12:], 0.0, None))


def draw_anomalies(scenario, n: int, seed: int = 0) -> np.ndarray:
    """(n, 2) deg: free anomalies drawn uniformly in [0, 359] deg (as the trials do),
    fixed ones repeated. Uses ``numpy.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    draws = rng.uniform(*NU0_DRAW_DEG, size=(n, 2))
    fixed = [o.true_anomaly for o in scenario.orbits]
    for k, value in enumerate(fixed):
        if value is not None:
            draws[:, k] = value
    return draws


def crlb_over_anomalies(scenario, n: int = 8, seed: int = 0,
                        rel_step: float = DEFAULT_REL_STEP) -> dict:
    """The bound's spread over random initial true anomalies.

    Parameters
    ----------
    scenario : Scenario
    n : number of anomaly pairs (>= 1)
    seed : seed of ``numpy.random.default_rng`` for the draws

    Returns
    -------
    JSON-ready dict: ``J_names``, ``J_true``, ``n``, ``seed``, ``steps``,
    ``sigma_J_median``/``_min``/``_max`` and ``sigma_J_rel_percent_median``/``_min``/
    ``_max`` (per J, over the finite draws), ``n_singular`` (draws with no finite
    bound) and ``samples``: the :func:`crlb` dict of every draw.
    """
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    nu0 = draw_anomalies(scenario, int(n), seed)
    F = fisher_information(scenario, nu0, rel_step)  # (n, p, p), one vectorised batch
    samples = [_summary(scenario, F[i], nu0[i]) for i in range(int(n))]
    names = scenario.estimated
    out = {"J_names": names, "J_true": samples[0]["J_true"], "n": int(n), "seed": int(seed),
           "steps": int(scenario.steps)}
    good = [s for s in samples if s["sigma_J"][0] is not None]
    out["n_singular"] = len(samples) - len(good)
    for key in ("sigma_J", "sigma_J_rel_percent"):
        for stat, fn in (("median", np.median), ("min", np.min), ("max", np.max)):
            vals = []
            for j in range(len(names)):
                col = [s[key][j] for s in good if s[key][j] is not None]
                vals.append(float(fn(col)) if col else None)
            out[f"{key}_{stat}"] = vals
    out["samples"] = samples
    return out


# --- a degree-N estimated set (estimator.estimate_degree, issue 29) ---------------------------

def degree_set_truth(scenario, field=None):
    """The truth of a degree-N set: (names, J_true (nJ,), base (C, S)) at ``body.radius``.

    field : the realised truth tables (C, S) at ``scenario.true_field_radius`` (a trial's
    ``Simulation.field``), else the truth field's mean (:func:`liaison.simulate.true_field_tables`
    without an RNG), else the named terms J2, J3, C22, S22 alone. J_true are the set's entries of
    the field rescaled to ``body.radius``; base is the rest of the field (the central term and the
    degrees above N), the part the bound's trajectory has but does not estimate."""
    from liaison import shfield
    from liaison.simulate import true_field_tables

    model = scenario.estimated_set_model()
    names, R_b = model.names, scenario.body.radius
    if field is None and scenario.truth.field is not None:
        field = true_field_tables(scenario)
    if field is None:
        C, S = shfield.central_field()
        C, S = np.pad(C, (0, model.degree)), np.pad(S, (0, model.degree))
        for name, value in shfield.unnormalised_values(names, scenario.true_field(), R_b, R_b).items():
            which, n, m = shfield.parse(name)
            (C if which == 0 else S)[n, m] = value
    else:
        C, S = shfield.rescaled_tables(*field, scenario.true_field_radius, R_b)
    J_true = shfield.values_from_tables(names, C, S, R_b, R_b)
    return names, J_true, shfield.base_without(names, C, S)


def degree_set_prior(scenario) -> np.ndarray:
    """blkdiag(P0^-1, I_J) (12 + nJ, 12 + nJ) of a degree-N set: I_J 0 for the grid's entries
    (Cbar20, Cbar30: the grid has no prior, as :func:`prior_information`) and 1 / sigma_n^2 of the
    power law for the others."""
    model = scenario.estimated_set_model()
    p0 = scenario.initial_covariance
    per_sc = [1.0 / p0.position_variance] * 3 + [1.0 / p0.velocity_variance] * 3
    sigma = dict(zip(model.off_grid, model.prior_sigma))
    per_J = [1.0 / sigma[c] ** 2 if c in sigma else 0.0 for c in model.names]
    return np.diag(per_sc * 2 + per_J)


def degree_set_fisher(scenario, nu0_deg, field=None, with_prior: bool = True) -> np.ndarray:
    """The Fisher information (12 + nJ, 12 + nJ) of [x0, the degree-N set] along the true trajectory.

    The structure of :func:`fisher_information` (the truth's GM and measurement noise, the
    filters' propagator step, the P0 prior and the coefficients' priors), with the
    sensitivities H_k = dz_k / dtheta from the variational equations of the set's field
    (:func:`liaison.shfield.trajectory_sensitivities`, exact for the discrete RKN8) instead of
    finite differences: the field is the truth's (:func:`degree_set_truth`, turning with the
    body), its degree-2..N entries the parameters. nu0_deg : (2,) deg;  field : a trial's
    realised (C, S), else the field's mean."""
    from liaison import shfield
    from liaison.simulate import initial_true_state
    from liaison.variational import measurement_jacobian

    names, J_true, base = degree_set_truth(scenario, field)
    x0 = initial_true_state(scenario, np.asarray(nu0_deg, float).reshape(2))
    body = scenario.body
    X, D = shfield.trajectory_sensitivities(x0, J_true, names, np.full(scenario.steps, scenario.dt), scenario.true_mu,
                                            body.radius, scenario.propagator_substeps, t0=0.0, omega=body.omega,
                                            W0=body.W0, base=base)
    H = measurement_jacobian(X) @ D  # (K, 2, 12 + nJ)
    mn = scenario.true_measurement_noise
    r_inv = np.array([1.0 / mn.range_variance, 1.0 / mn.range_rate_variance])
    F = np.einsum("kai,a,kaj->ij", H, r_inv, H)
    if with_prior:
        F = F + degree_set_prior(scenario)
    return 0.5 * (F + F.T)


def degree_set_bound(scenario, nu0_deg, field=None) -> np.ndarray:
    """(nJ,) the Cramer-Rao sigma of each coefficient of the degree-N set along one trial's
    geometry and field (:func:`degree_set_fisher`); NaN where F is numerically singular."""
    cov, _ = bound_from_fisher(degree_set_fisher(scenario, nu0_deg, field))
    n = len(scenario.estimated_set_model().names)
    return np.full(n, np.nan) if cov is None else np.sqrt(np.clip(np.diag(cov)[12:], 0.0, None))
