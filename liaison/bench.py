"""Benchmarks: throughput of the bank, and the FilterPy reference it is compared with.

``liaison bench`` prints a table (``--json``: one JSON object). Figures are wall-clock on a shared machine:
compare ratios measured in the same run (``--reference``), not absolute numbers across
runs.
"""

from __future__ import annotations

import importlib
import math
import resource
import sys
import time
from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from liaison import ekf, ukf
from liaison.dynamics import (N_STAGES, acceleration, inertial_acceleration, process_noise, propagate,
                               propagate_components, propagate_rk4)
from liaison.estimator import FilterConfig, bank
from liaison.measurements import range_rangerate
from liaison.montecarlo import run_trial
from liaison.layout import N_POINTS
from liaison.catalog import ILLUSTRATIVE_VESTA_C22, ILLUSTRATIVE_VESTA_S22, get_preset, previous_default
from liaison.scenario import Scenario
from liaison.simulate import initial_true_state, simulate, trial_rng

REFERENCE_RK4_SUBSTEPS = 10


def peak_memory_mb() -> float:
    """Peak resident set size of this process, MB (Linux reports ru_maxrss in KiB)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0 * 1024.0) if sys.platform == "darwin" else rss / 1024.0


def bench_engine(scenario: Scenario, trials: int = 2, seed: int = 0) -> dict:
    """Time full trials of ``scenario`` and, interleaved with them in the same run, the same
    trials under the previous default (:func:`liaison.catalog.previous_default`: the bank
    to the end), so that the machine's load falls on both alike. A short warm-up trial of
    each first fills the compile caches; medians are reported."""
    previous = previous_default(scenario)
    for arm in (scenario, previous):
        run_trial(arm.model_copy(update={"steps": 2}), 0, seed)  # warm-up
    now, before = [], []
    for i in range(trials):
        for arm, times in ((scenario, now), (previous, before)):
            t0 = time.perf_counter()
            run_trial(arm, i, seed)
            times.append(time.perf_counter() - t0)
    per_trial, previous_per_trial = float(np.median(now)), float(np.median(before))
    hyp_steps = scenario.hypothesis_count * scenario.steps
    return {"seconds_per_trial": per_trial, "hypothesis_steps_per_second": hyp_steps / per_trial,
            "microseconds_per_hypothesis_step": 1e6 * per_trial / hyp_steps, "trial_seconds": now,
            "pipeline_seconds_per_trial": per_trial, "previous_pipeline_seconds_per_trial": previous_per_trial,
            "pipeline_over_previous_time": per_trial / previous_per_trial}


def _interleaved_medians(run_a, run_b, steps: int, repeats: int) -> tuple[float, float]:
    """Median seconds of ``run_a(steps)`` and ``run_b(steps)``, alternated ``repeats`` times
    after one warm-up step each (compiling, warming caches)."""
    run_a(1), run_b(1)
    t_a, t_b = [], []
    for _ in range(repeats):
        t_a.append(run_a(steps))
        t_b.append(run_b(steps))
    return float(np.median(t_a)), float(np.median(t_b))


def bench_filters(scenario: Scenario, steps: int = 20, repeats: int = 3, seed: int = 0) -> dict:
    """Cost per hypothesis-step of the bank step alone, UKF (:func:`liaison.estimator.bank.zonal_bank_step`)
    against EKF (:func:`liaison.ekf.bank_step`), on the scenario's initial bank and first
    ``steps`` measurements, in the same run: ``repeats`` interleaved passes of each (after
    a compiling warm-up), the median pass kept. No weights, refinement or recording: the
    filters' own work."""
    sim = simulate(scenario, trial_rng(seed, 0))
    cfg = FilterConfig.from_scenario(scenario)
    N = cfg.grid.size
    J2, J3 = cfg.dynamics_coefficients(cfg.grid.values)
    steps = min(steps, sim.z.shape[0])
    Q = process_noise(scenario.dt, cfg.sigma_a2)

    def run(bank_step, n):
        x, P = np.tile(sim.x0_est, (N, 1)), np.tile(sim.P0, (N, 1, 1))
        t0 = time.perf_counter()
        for k in range(n):
            step = bank_step(x, P, scenario.dt, J2, J3, cfg.mu, cfg.radius, Q, cfg.R, sim.z[k], cfg.weights,
                             cfg.substeps)
            x, P = step.post.x, step.post.P
        return time.perf_counter() - t0

    def iterated(x, P, dt, J2, J3, mu, radius, Q, R, z, weights, substeps):  # the step as the bank runs it
        step = bank.zonal_bank_step(x, P, dt, J2, J3, mu, radius, Q, R, z, weights, substeps)
        xi, Pi = ukf.iterated_bank_update(step.x_pred, step.P_pred, step.post.x, step.post.P, z, R,
                                          cfg.update_iterations)
        return replace(step, post=replace(step.post, x=xi, P=Pi))

    t_ukf, t_ekf = _interleaved_medians(lambda n: run(bank.zonal_bank_step, n), lambda n: run(ekf.bank_step, n), steps,
                                        repeats)
    t_full, _ = _interleaved_medians(lambda n: run(iterated, n), lambda n: run(bank.zonal_bank_step, n), steps,
                                     repeats)
    us_ukf = 1e6 * t_ukf / (N * steps)
    us_ekf = 1e6 * t_ekf / (N * steps)
    return {"ukf_bank_microseconds_per_hypothesis_step": us_ukf, "ekf_bank_microseconds_per_hypothesis_step": us_ekf,
            "ekf_over_ukf_cost": us_ekf / us_ukf,
            "ukf_bank_with_iterated_update_microseconds_per_hypothesis_step": 1e6 * t_full / (N * steps),
            "bank_update_iterations": cfg.update_iterations}


def bench_rotation(scenario: Scenario, steps: int = 10, repeats: int = 5, seed: int = 0) -> dict:
    """Cost of the rotating C22/S22 field in the compiled propagator, in the same run.

    Propagates the bank's sigma points (38 per hypothesis, as :func:`liaison.estimator.bank.zonal_bank_step`
    does) over ``steps`` filter steps with the zonal kernel (C22 = S22 = 0, the path every
    existing preset runs) and with the rotating one (the scenario's truth C22/S22, or the
    illustrative vesta-mismatch values when it has none; its spin, or Vesta's), interleaved,
    ``repeats`` passes each after a compiling warm-up, the median kept. Hypothesis-steps per
    second of the propagation alone; the bank step's other work does not depend on the field.
    Also the zonal kernel's nanoseconds per point-stage (one acceleration evaluation of one
    sigma state: 38 states x 12 stages x the substeps per hypothesis-step).
    """
    sim = simulate(scenario, trial_rng(seed, 0))
    N = scenario.hypothesis_count
    # a bank's worth of points (n, 6): both spacecraft's initial estimates spread by P0, like sigma points
    pair = sim.x0_est.reshape(2, 6)
    x = np.repeat(pair, (N * N_POINTS + 1) // 2, axis=0)[: N * N_POINTS]
    x = x + np.random.default_rng(seed).standard_normal(x.shape) * np.sqrt(np.diag(sim.P0)[:6])
    r0, v0 = np.ascontiguousarray(x[:, :3].T), np.ascontiguousarray(x[:, 3:].T)
    field = scenario.true_field()
    b = scenario.body
    c22 = field["C22"] if field["C22"] or field["S22"] else ILLUSTRATIVE_VESTA_C22
    s22 = field["S22"] if field["C22"] or field["S22"] else ILLUSTRATIVE_VESTA_S22
    omega = b.omega or get_preset("vesta-mismatch").body.omega

    def run(tesseral, n):
        r, v = r0, v0
        kw = dict(C22=c22, S22=s22, omega=omega, W0=b.W0) if tesseral else {}
        t0 = time.perf_counter()
        for k in range(n):
            r, v = propagate_components(r, v, scenario.dt, b.mu, b.radius, field["J2"], field["J3"],
                                        scenario.propagator_substeps, t=k * scenario.dt, **kw)
        return time.perf_counter() - t0

    zonal, rot = _interleaved_medians(lambda n: run(False, n), lambda n: run(True, n), steps, repeats)
    point_stages = N * steps * N_POINTS * N_STAGES * scenario.propagator_substeps
    return {"propagation_zonal_hypothesis_steps_per_second": N * steps / zonal,
            "propagation_zonal_ns_per_point_stage": 1e9 * zonal / point_stages,
            "propagation_rotating_hypothesis_steps_per_second": N * steps / rot,
            "rotating_over_zonal_propagation_cost": rot / zonal}


def bench_filterpy_reference(scenario: Scenario, hypotheses: int = 3, steps: int = 3, seed: int = 0) -> dict:
    """The straightforward FilterPy MMAE: one UnscentedKalmanFilter per hypothesis, RK4 x 10.

    Times ``hypotheses`` x ``steps`` hypothesis-steps on the scenario's first measurements.
    """
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    sim = simulate(scenario, trial_rng(seed, 0))
    b, dt = scenario.body, scenario.dt
    grid = np.geomspace(1e-3, 1e-1, hypotheses)
    filters = []
    for J2 in grid:
        def fx(x, dt, J2=J2):
            return _rk4_reference(x, dt, b.mu, b.radius, J2, REFERENCE_RK4_SUBSTEPS)
        pts = MerweScaledSigmaPoints(12, alpha=scenario.ukf.alpha, beta=scenario.ukf.beta, kappa=scenario.ukf.kappa)
        f = UnscentedKalmanFilter(dim_x=12, dim_z=2, dt=dt, fx=fx, hx=range_rangerate, points=pts)
        f.x, f.P = sim.x0_est.copy(), sim.P0.copy()
        f.R = np.diag([scenario.measurement_noise.range_variance, scenario.measurement_noise.range_rate_variance])
        f.Q = np.zeros((12, 12))
        filters.append(f)
    t0 = time.perf_counter()
    for k in range(steps):
        for f in filters:
            f.predict()
            f.update(sim.z[k])
    elapsed = time.perf_counter() - t0
    return {"seconds_per_hypothesis_step": elapsed / (hypotheses * steps), "hypothesis_steps": hypotheses * steps}


def _rk4_reference(x, dt, mu, R, J2, substeps):
    """The reference's fx: RK4 with fixed substeps on one (12,) state, lean scalar code.

    Written the way a straightforward FilterPy user would, but without needless array
    overhead, so that the measured ratio is not flattered by a slow reference.
    """
    k2 = 1.5 * J2 * mu * R * R

    def deriv(y):
        out = np.empty(12)
        for o in (0, 6):
            px, py, pz = y[o], y[o + 1], y[o + 2]
            r2 = px * px + py * py + pz * pz
            r = math.sqrt(r2)
            ir3 = 1.0 / (r2 * r)
            s2 = pz * pz / r2
            f = -mu * ir3 + k2 * ir3 / r2 * (5.0 * s2 - 1.0)
            out[o:o + 3] = y[o + 3:o + 6]
            out[o + 3] = f * px
            out[o + 4] = f * py
            out[o + 5] = (f - 2.0 * k2 * ir3 / r2) * pz
        return out

    h = dt / substeps
    for _ in range(substeps):
        a = deriv(x)
        b2 = deriv(x + 0.5 * h * a)
        c = deriv(x + 0.5 * h * b2)
        d = deriv(x + h * c)
        x = x + (h / 6.0) * (a + 2.0 * b2 + 2.0 * c + d)
    return x


def propagation_accuracy(scenario: Scenario, steps: int | None = None) -> dict:
    """Max position error over one filter step, km, against SciPy DOP853 at rtol 1e-12.

    Compares the engine's RKN8 (scenario substeps) and the reference RK4 x 10, over the
    steps of a full trajectory of spacecraft 1 (periapsis passes included).
    """
    from scipy.integrate import solve_ivp

    b, dt = scenario.body, scenario.dt
    x = initial_true_state(scenario, [0.0, 0.0])[:6]
    F = scenario.true_field()
    J2, J3 = F["J2"], F["J3"]
    turning = bool(F["C22"] or F["S22"])  # the truth's field turns with the body: the RK4 reference cannot follow

    def f(t, y):
        if turning:
            return np.concatenate([y[3:], inertial_acceleration(y[:3], t, b.mu, b.radius, J2, J3, F["C22"], F["S22"],
                                                                b.omega, b.W0)])
        return np.concatenate([y[3:], acceleration(y[:3], b.mu, b.radius, J2, J3)])

    err_rkn, err_rk4 = [], []
    for k in range(steps or scenario.steps):
        t = k * dt
        ref = solve_ivp(f, (t, t + dt), x, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        err_rkn.append(np.abs(propagate(x, dt, b.mu, b.radius, J2, J3, scenario.propagator_substeps, C22=F["C22"],
                                        S22=F["S22"], t=t, omega=b.omega, W0=b.W0) - ref)[:3].max())
        if not turning:
            err_rk4.append(np.abs(propagate_rk4(x, dt, b.mu, b.radius, J2, J3, REFERENCE_RK4_SUBSTEPS) - ref)[:3].max())
        x = ref
    if turning:
        return {"rkn8_max_step_error_km": float(max(err_rkn)),
                "range_sigma_km": float(np.sqrt(scenario.measurement_noise.range_variance))}
    return {"rkn8_max_step_error_km": float(max(err_rkn)), "rk4x10_max_step_error_km": float(max(err_rk4)),
            "range_sigma_km": float(np.sqrt(scenario.measurement_noise.range_variance))}


# The stages a trial's time is split into (:func:`bench_stages`): module, function, stage.
# A call is counted under the outermost of these it runs inside, so an augmented step inside
# the Gaussian sum's step, or inside the hand-over's re-run from t0, counts there.
STAGE_FUNCTIONS = (
    ("liaison.montecarlo", "simulate", "simulation"),
    ("liaison.estimator.bank", "step", "bank"),
    ("liaison.estimator.checks", "bank_check", "bank check"),
    ("liaison.estimator.handover", "start", "hand-over start"),
    ("liaison.estimator.gaussian", "advance", "augmented filter"),
    ("liaison.estimator.mixture", "split_components", "Gaussian sum"),
    ("liaison.estimator.mixture", "step", "Gaussian sum"),
    ("liaison.estimator.checks", "pass_check", "pass checks"),
    ("liaison.estimator.smoother", "run", "smoother"),
    ("liaison.montecarlo", "trial_bound", "bound"),
)


@contextmanager
def _stage_timers(totals: dict):
    """Wrap :data:`STAGE_FUNCTIONS` so that each call adds its wall time to ``totals[stage]``
    (outermost wrapped call only); restored on exit."""
    depth = [0]
    saved = []

    def timed(fn, stage):
        def wrapper(*args, **kwargs):
            if depth[0]:
                return fn(*args, **kwargs)
            depth[0] += 1
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                totals[stage] = totals.get(stage, 0.0) + time.perf_counter() - t0
                depth[0] -= 1
        return wrapper

    for module_name, name, stage in STAGE_FUNCTIONS:
        module = importlib.import_module(module_name)
        saved.append((module, name, getattr(module, name)))
        setattr(module, name, timed(getattr(module, name), stage))
    try:
        yield totals
    finally:
        for module, name, fn in saved:
            setattr(module, name, fn)


def bench_stages(scenario: Scenario, trials: int = 2, seed: int = 0) -> dict:
    """Seconds per trial in each stage of the pipeline (:data:`STAGE_FUNCTIONS`), over
    ``trials`` full trials after a warm-up trial (a short one would leave the batch fits'
    and the smoother's kernels to compile inside the timed trials), and ``other``: the rest of the trial (the
    drivers, the records, the verdicts). The timers cost a few microseconds a call."""
    run_trial(scenario, trials, seed)  # warm-up, a whole trial: every stage's kernels compiled (not timed)
    totals: dict[str, float] = {}
    t0 = time.perf_counter()
    with _stage_timers(totals):
        for i in range(trials):
            run_trial(scenario, i, seed)
    total = time.perf_counter() - t0
    stages = {stage: totals.get(stage, 0.0) / trials for stage in dict.fromkeys(s for _, _, s in STAGE_FUNCTIONS)}
    stages["other"] = max(0.0, total / trials - sum(stages.values()))
    return {"stage_seconds_per_trial": stages, "staged_seconds_per_trial": total / trials}


def run_bench(preset: str = "vesta-j2", trials: int = 2, reference: bool = False) -> dict:
    """The ``liaison bench`` JSON object."""
    scenario = get_preset(preset)
    out = {"preset": preset, "hypotheses": scenario.hypothesis_count, "steps": scenario.steps}
    out.update(bench_engine(scenario, trials))
    out["peak_memory_mb"] = peak_memory_mb()
    out.update(bench_stages(scenario, trials))
    out.update(bench_filters(scenario))
    out.update(bench_rotation(scenario))
    out["gravity_sh"] = bench_gravity_sh(scenario)
    out.update(propagation_accuracy(scenario))
    if reference:
        ref = bench_filterpy_reference(scenario)
        out["filterpy_seconds_per_hypothesis_step"] = ref["seconds_per_hypothesis_step"]
        out["speedup_vs_filterpy"] = ref["seconds_per_hypothesis_step"] * out["hypothesis_steps_per_second"]
    return out


GRAVITY_DEGREES = (2, 3, 4, 8, 12, 20, 50, 100, 200)


def _interleaved_samples(runs: dict, repeats: int, sample_s: float = 0.005) -> dict:
    """Cost per unit of each ``runs[name](steps)`` (which returns seconds per unit of work):
    after two warm-up calls each (compiling, warming caches) each run gets the number of steps
    that takes about ``sample_s`` (at least 1), and the runs are alternated ``repeats`` times.
    Returns name -> (repeats,) array, round by round. Short samples and many rounds make the
    minimum a usable estimate of the uncontended cost on a shared machine (contention only
    adds time); the median and quartiles say how shared it was."""
    steps = {}
    for name, run in runs.items():
        run(1)
        t0 = time.perf_counter()
        run(1)
        steps[name] = max(1, int(round(sample_s / max(time.perf_counter() - t0, 1e-9))))
    out = {name: [] for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            out[name].append(run(steps[name]))
    return {name: np.asarray(t) for name, t in out.items()}


def _paired_ratio(a: np.ndarray, b: np.ndarray) -> dict:
    """The ratio of the minima of a and b (:func:`_interleaved_samples`), and the median and
    quartiles of the round-by-round ratio a / b."""
    q25, q50, q75 = np.percentile(a / b, [25, 50, 75])
    return {"of_minima": float(np.min(a) / np.min(b)), "median": float(q50), "q25": float(q25), "q75": float(q75)}


def _spread(t: np.ndarray, scale: float) -> dict:
    """median, 25th and 75th percentiles and min of ``t * scale``."""
    q25, q50, q75 = np.percentile(t * scale, [25, 50, 75])
    return {"median": float(q50), "q25": float(q25), "q75": float(q75), "min": float(np.min(t * scale))}


def bench_gravity_sh(scenario: Scenario, degrees=GRAVITY_DEGREES, points: int = 1024, repeats: int = 61,
                     seed: int = 0, call_points: int = 4096) -> dict:
    """Cost of the degree-N field (:mod:`liaison.gravity`), in ns per point and acceleration
    evaluation, by degree, against **the degree-3 kernel: the same compiled field kernel with a
    full degree-3 table** (:func:`liaison.gravity.rkn8_sh`), and for context against the
    project's closed-form degree-3 kernels, all measured in the same run.

    In the propagator: ``points`` positions about spacecraft 1's initial orbit (128 of them
    from degree 50: the cost per point does not depend on the count, the kernel works in
    blocks of 128), propagated over filter steps (the scenario's dt and substeps) by
    :func:`liaison.gravity.rkn8_sh` with a full degree-N table (no zero coefficients above
    degree 1), by the same at degree 3, by the rotating closed-form kernel
    (``_kernels.rkn8_rotating``, J2, J3, C22, S22) and by the zonal one (``_kernels.rkn8``,
    J2, J3). Each degree is interleaved with the degree-3 field and the rotating kernel
    (:func:`_interleaved_samples`: ``repeats`` rounds of samples of about 5 ms after a
    compiling warm-up). Per degree: the minimum, median and quartiles in ns per (point, RKN8
    stage), the stage bookkeeping (about 11 ns) included; each ratio is that of the degree's
    minimum to the reference's minimum over all its rounds, with the median and quartiles of
    the round-by-round ratios (:func:`_paired_ratio`).

    The public function: :func:`liaison.gravity.acceleration_sh` on ``call_points`` positions
    per call (512 from degree 50; its checks, cached tables and dispatch included),
    interleaved with the same at degree 3, ns per point.
    """
    from liaison import _kernels, gravity
    from liaison.dynamics import RKN_A, RKN_B, RKN_BBAR, RKN_C

    if not _kernels.AVAILABLE:  # pragma: no cover
        return {"skipped": "numba not available"}
    b, dt, sub = scenario.body, scenario.dt, scenario.propagator_substeps
    x0 = initial_true_state(scenario, [0.0, 0.0])[:6]
    rng = np.random.default_rng(seed)
    r0 = np.ascontiguousarray((x0[:3] + rng.normal(size=(points, 3)) * 5.0).T)
    v0 = np.ascontiguousarray((x0[3:] + rng.normal(size=(points, 3)) * 1e-4).T)
    J2, J3, C22, S22 = b.J2, b.J3 or 0.0, ILLUSTRATIVE_VESTA_C22, ILLUSTRATIVE_VESTA_S22
    omega = b.omega or get_preset("vesta-mismatch").body.omega
    col = [np.full(points, c) for c in (J2, J3, C22, S22)]
    evals = len(RKN_C) * sub  # acceleration evaluations per point and step

    def rotating(n):
        t0 = time.perf_counter()
        for k in range(n):
            _kernels.rkn8_rotating(r0, v0, k * dt, dt, b.mu, b.radius, *col, omega, b.W0, sub, RKN_A, RKN_C, RKN_B,
                                   RKN_BBAR)
        return (time.perf_counter() - t0) / (n * points * evals)

    def zonal(n):
        t0 = time.perf_counter()
        for _ in range(n):
            _kernels.rkn8(r0, v0, dt, b.mu, b.radius, col[0], col[1], sub, RKN_A, RKN_C, RKN_B, RKN_BBAR)
        return (time.perf_counter() - t0) / (n * points * evals)

    def field(N):  # a full table: the kernel skips nothing, so the values do not matter
        C, S = np.zeros((N + 1, N + 1)), np.zeros((N + 1, N + 1))
        C[0, 0] = 1.0
        for n in range(2, N + 1):
            C[n, : n + 1], S[n, 1 : n + 1] = 1e-3 / n**2, 1e-3 / n**2
        return C, S

    def sh(N):
        T = gravity._tables(*field(N), "acceleration")
        f, a, bb = gravity._column_factors(T.shape[1])
        P = points if N < 50 else min(points, 128)
        r, v = np.ascontiguousarray(r0[:, :P]), np.ascontiguousarray(v0[:, :P])

        def run(n):
            t0 = time.perf_counter()
            for k in range(n):
                gravity.rkn8_sh(r, v, k * dt, dt, b.mu, b.radius, T, f, a, bb, omega, b.W0, sub, RKN_A, RKN_C,
                                RKN_B, RKN_BBAR)
            return (time.perf_counter() - t0) / (n * P * evals)
        return run

    u = rng.normal(size=(call_points, 3))
    rc = u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(1.05, 3.0, (call_points, 1)) * b.radius

    def call(N):
        C, S = field(N)
        r = rc if N < 50 else rc[:512]

        def run(n):
            t0 = time.perf_counter()
            for _ in range(n):
                gravity.acceleration_sh(r, b.mu, b.radius, C, S)
            return (time.perf_counter() - t0) / (n * r.shape[0])
        return run

    by_degree, over3, over_rot, calls, call_over3 = {}, {}, {}, {}, {}
    ref3, rot_all = [], []
    for N in degrees:
        t = _interleaved_samples({"N": sh(N), "3": sh(3), "rot": rotating}, repeats)
        by_degree[str(N)] = _spread(t["N"], 1e9)
        over3[str(N)] = _paired_ratio(t["N"], t["3"])
        over_rot[str(N)] = _paired_ratio(t["N"], t["rot"])
        ref3.append(t["3"])
        rot_all.append(t["rot"])
        c = _interleaved_samples({"N": call(N), "3": call(3)}, max(5, repeats // 3))
        calls[str(N)] = _spread(c["N"], 1e9)
        call_over3[str(N)] = _paired_ratio(c["N"], c["3"])
    t = _interleaved_samples({"zonal": zonal, "rot": rotating}, repeats)
    # the ratios of minima against the minimum over every round of the reference (all degrees'
    # groups and the zonal one): on a shared machine one group's minimum may still be contended
    min3, min_rot = float(np.min(np.concatenate(ref3))), float(np.min(np.concatenate(rot_all + [t["rot"]])))
    for N in degrees:
        over3[str(N)]["of_minima"] = by_degree[str(N)]["min"] * 1e-9 / min3
        over_rot[str(N)]["of_minima"] = by_degree[str(N)]["min"] * 1e-9 / min_rot
    return {"definition": "ns per point and acceleration evaluation (one RKN8 stage of one point, stage "
                          "bookkeeping included); 'degree-3 kernel': gravity.rkn8_sh with a full degree-3 table, "
                          "interleaved with each degree; ratios of the minima, with round-by-round medians",
            "ns_per_point_by_degree": {k: v["min"] for k, v in by_degree.items()},
            "spread_ns_per_point_by_degree": by_degree,
            "over_degree3_sh_by_degree": over3,
            "over_degree3_rotating_by_degree": over_rot,
            "degree3_sh_ns_per_point": _spread(np.concatenate(ref3), 1e9),
            "degree3_rotating_ns_per_point": _spread(np.concatenate(rot_all), 1e9),
            "degree3_zonal_ns_per_point": _spread(t["zonal"], 1e9),
            "degree3_rotating_over_zonal": _paired_ratio(t["rot"], t["zonal"]),
            "acceleration_sh_ns_per_point_by_degree": calls,
            "acceleration_sh_over_degree3_by_degree": call_over3,
            "degree3_sh_min_ns": min3 * 1e9, "degree3_rotating_min_ns": min_rot * 1e9,
            "points": points, "call_points": call_points, "repeats": repeats}
