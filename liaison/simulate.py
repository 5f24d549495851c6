"""Truth trajectories and measurements for one trial.

The truth is propagated with the same RKN8 method as the filter but with
``TRUTH_SUBSTEP_FACTOR`` times more substeps (about 1e-12 km per step against ~3e-9 km
for the filter), so the filter never sees its own integration error as "truth"; a
process-noise sample w ~ N(0, Q) is added at each step (discrete form of the paper's
white acceleration), and z = h(x) + nu with nu ~ N(0, R).

The truth field is the scenario's :meth:`~liaison.scenario.Scenario.true_field`: J2 and
J3, and, when ``truth.coefficients`` lists them, the tesseral C22 and S22 turning with the
body (``body.omega``, ``body.W0``), each step propagated from its absolute time.

Where the truth differs from the filters' model (the scenario's ``truth`` block, issue 25):
the noise nu is drawn from the truth's R (``truth.measurement_noise``, else the filters'
``measurement_noise``), every range gets ``truth.range_bias`` km, and the truth propagates
with ``Scenario.true_mu`` = ``body.mu (1 + truth.gm_offset)``; with ``truth.initial_error_scale``
the initial estimate's error is that many times the P0 draw. The initial true state is the
orbits' elements with ``body.mu`` either way, and the draws are the same numbers in the same
order: a different R only scales the same standard normals, so the default block gives
bit for bit the simulation of before it existed.

A degree-N truth field (``truth.field``, issue 29; :func:`true_field_tables`) is propagated
by :func:`liaison.gravity.propagate_prepared` (the RKN8 of :func:`liaison.gravity.propagate_sh`,
the same substeps) at the field's reference radius, turning with the body. Its power-law
coefficients are drawn from the trial's RNG after every other draw, so nothing else moves;
without ``truth.field`` the simulation is the one above, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liaison import gravity
from liaison.dynamics import CHUNK, process_noise, propagate_recorded
from liaison.errors import Cancelled
from liaison.measurements import measurement_noise, range_rangerate
from liaison.orbits import elements_to_cartesian
from liaison.scenario import NAMED_ENTRIES, FieldTableSpec, Scenario, field_set

TRUTH_SUBSTEP_FACTOR = 4
TRUE_ANOMALY_RANGE_DEG = (0.0, 359.0)  # paper: "randomly selected between 0 and 359 deg"


@dataclass(frozen=True)
class Simulation:
    """One simulated trial.

    t : (K+1,) s;  x_true : (K+1, 12);  z : (K, 2) at t[1:];  x0_est : (12,) initial
    estimate;  P0 : (12, 12);  nu0_deg : (2,) initial true anomalies;  field : the truth's
    normalised (C, S) of this trial (:func:`true_field_tables`), None without ``truth.field``.
    """

    t: np.ndarray
    x_true: np.ndarray
    z: np.ndarray
    x0_est: np.ndarray
    P0: np.ndarray
    nu0_deg: np.ndarray
    field: tuple[np.ndarray, np.ndarray] | None = None  # the truth's (C, S) when truth.field is set (this trial's draws)


def trial_rng(seed: int, trial_index: int) -> np.random.Generator:
    """The RNG of one trial, derived from (seed, trial index) only."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(trial_index,)))


def initial_covariance(s: Scenario) -> np.ndarray:
    """P0 (12, 12), diagonal: position then velocity variances for each spacecraft."""
    ic = s.initial_covariance
    block = [ic.position_variance] * 3 + [ic.velocity_variance] * 3
    return np.diag(block * 2)


def initial_true_state(s: Scenario, nu0_deg) -> np.ndarray:
    """(12,) truth at t0 from the orbital elements and initial true anomalies (deg)."""
    states = [elements_to_cartesian(s.body.mu, o.a, o.e, o.i, o.raan, o.argp, nu)
              for o, nu in zip(s.orbits, nu0_deg)]
    return np.concatenate(states)


def draw_true_anomalies(s: Scenario, rng: np.random.Generator) -> np.ndarray:
    """(2,) deg: each orbit's fixed anomaly, or a uniform draw in [0, 359] deg."""
    drawn = rng.uniform(*TRUE_ANOMALY_RANGE_DEG, size=2)
    return np.array([o.true_anomaly if o.true_anomaly is not None else d for o, d in zip(s.orbits, drawn)])


def with_named_terms(C, S, values: dict, body_radius: float, field_radius: float):
    """Copies of the normalised (C, S) at ``field_radius`` km with the named entries set from
    ``values`` (J2, J3, C22, S22 -> unnormalised at ``body_radius`` km; a name left out keeps
    its entry): Cbar_n0 = -J_n (R_b / R_f)^n / N_n0, Cbar22 = C22 (R_b / R_f)^2 / N_22, ...; a
    non-zero term beyond the tables' degree extends them with zeros."""
    C, S = np.array(C, float), np.array(S, float)
    for name, value in values.items():
        which, n, m = NAMED_ENTRIES[name]
        if n >= C.shape[0]:
            if value == 0.0:
                continue
            C, S = (np.pad(T, (0, n + 1 - T.shape[0])) for T in (C, S))  # a degree-2 truth, J3 perturbed by the bound
        sign = -1.0 if m == 0 else 1.0  # J_n = -C_n0
        scaled = sign * value * (body_radius / field_radius) ** n / gravity.normalise(n, m)
        (C if which == "C" else S)[n, m] = scaled
    return C, S


def _drawn_entries(s: Scenario) -> list[tuple[int, int, int]]:
    """(table 0 = C / 1 = S, n, m) of the power law's draws, in draw order: n, then m, C before S,
    the named entries (J2, J3, C22, S22) left out."""
    field = s.truth.field
    named = {(0 if w == "C" else 1, n, m) for w, n, m in NAMED_ENTRIES.values()}
    out = []
    for n in range(field.first_drawn_degree(), field.degree + 1):
        for m in range(n + 1):
            out += [e for e in ((0, n, m), (1, n, m)) if e not in named and (e[0] == 0 or m > 0)]
    return out


def true_field_tables(s: Scenario, rng: np.random.Generator | None = None):
    """The truth's degree-N field as normalised (C, S), each (N+1, N+1), at ``s.true_field_radius``;
    None without ``truth.field``.

    The table (``truth.field.coefficients``) truncated to the degree, Cbar00 = 1, the named
    terms the truth's (:meth:`Scenario.true_field`, scaled from ``body.radius``), plus, with
    ``rng``, the power law's draws: K / n^2 times standard normals (one call, in the order of
    :func:`_drawn_entries`, so a higher degree extends the same draws). ``rng`` None gives the
    field's mean (no draws): what the bounds use (:mod:`liaison.crlb`).
    """
    field = s.truth.field
    if field is None:
        return None
    N = field.degree
    C, S = np.zeros((N + 1, N + 1)), np.zeros((N + 1, N + 1))
    coeffs = field.coefficients
    if coeffs is not None:
        if isinstance(coeffs, FieldTableSpec):
            TC, TS = np.asarray(coeffs.C, float), np.asarray(coeffs.S, float)
        else:
            TC, TS = field_set(coeffs).C, field_set(coeffs).S
        d = min(N, TC.shape[0] - 1)
        C[:d + 1, :d + 1], S[:d + 1, :d + 1] = TC[:d + 1, :d + 1], TS[:d + 1, :d + 1]
    C[0, 0] = 1.0
    C, S = with_named_terms(C, S, s.true_field(), s.body.radius, s.true_field_radius)
    if rng is not None and field.power_law is not None:
        entries = _drawn_entries(s)
        draws = rng.standard_normal(len(entries))
        tables = (C, S)
        for (w, n, m), u in zip(entries, draws):
            tables[w][n, m] += field.power_law.K / n**2 * u
    return C, S


def simulate(s: Scenario, rng: np.random.Generator, should_stop=None) -> Simulation:
    """Truth, measurements and the perturbed initial estimate of one trial.

    Draw order (fixed, so results are reproducible): anomalies (2), initial error (12),
    process noise (K, 12), measurement noise (K, 2), whatever the ``truth`` block says (its
    noise scales the same standard normals by its own sqrt(R)). ``should_stop`` (optional
    callable() -> bool) is polled each step; True raises :class:`Cancelled`.
    """
    K, dt = s.steps, s.dt
    nu0 = draw_true_anomalies(s, rng)
    P0 = initial_covariance(s)
    x0 = initial_true_state(s, nu0)
    error = rng.standard_normal(12) @ np.linalg.cholesky(P0).T
    if s.truth.initial_error_scale is not None:  # the estimate's error drawn from scale^2 P0 (null: as before, bit for bit)
        error = s.truth.initial_error_scale * error
    x0_est = x0 + error
    Q = process_noise(dt, s.process_noise.spectral_density)
    w = rng.standard_normal((K, 12)) @ np.linalg.cholesky(Q).T
    noise = s.true_measurement_noise  # the truth's R: the filters' own unless truth.measurement_noise
    R = measurement_noise(noise.range_variance, noise.range_rate_variance)
    nu = rng.standard_normal((K, 2)) @ np.sqrt(R)
    truth, mu = s.true_field(), s.true_mu
    tables = true_field_tables(s, rng)  # None without truth.field; its draws come after all the others
    prepared = None if tables is None else gravity.prepare_field(*tables)
    t = dt * np.arange(K + 1)
    x = np.empty((K + 1, 12))
    x[0] = x0
    substeps = s.propagator_substeps * TRUTH_SUBSTEP_FACTOR
    for k in range(1, K + 1, 1 if prepared is not None else CHUNK):
        if should_stop is not None and should_stop():
            raise Cancelled(f"stopped while simulating step {k}")
        pair = x[k - 1].reshape(2, 6)
        if prepared is None:  # CHUNK steps in one compiled call, the process noise added after each
            n = min(CHUNK, K + 1 - k)
            moved = propagate_recorded(np.ascontiguousarray(pair[:, :3].T), np.ascontiguousarray(pair[:, 3:].T), dt, n,
                                       mu, s.body.radius, truth["J2"], truth["J3"], substeps, C22=truth["C22"],
                                       S22=truth["S22"], omega=s.body.omega, W0=s.body.W0, first=k - 1,
                                       noise=w[k - 1:k - 1 + n].reshape(n, 2, 6).transpose(0, 2, 1))
            x[k:k + n] = moved.transpose(0, 2, 1).reshape(n, 12)
        else:
            r, v = gravity.propagate_prepared(np.ascontiguousarray(pair[:, :3].T), np.ascontiguousarray(pair[:, 3:].T),
                                              dt, mu, s.true_field_radius, prepared, substeps, t=t[k - 1],
                                              omega=s.body.omega, W0=s.body.W0)
            x[k] = np.concatenate([r, v]).T.reshape(12) + w[k - 1]
    z = range_rangerate(x[1:]) + nu
    z[:, 0] += s.truth.range_bias  # km (+ 0.0 leaves every range as it was)
    return Simulation(t=t, x_true=x, z=z, x0_est=x0_est, P0=P0, nu0_deg=nu0, field=tables)
