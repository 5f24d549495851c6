"""One trial and a Monte Carlo campaign of trials.

Each trial's random numbers come from ``(seed, trial index)`` only
(:func:`liaison.simulate.trial_rng`), so a campaign gives identical numbers whatever the
number of worker processes or the order the trials run in.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, fields

import numpy as np

from liaison.estimate import Cancelled, EstimateResult, FilterConfig, estimate
from liaison.scenario import Scenario
from liaison.simulate import simulate, trial_rng

__all__ = ["Cancelled", "TrialResult", "MonteCarloResult", "run_trial", "run_monte_carlo", "classify"]


@dataclass
class TrialResult:
    """Arrays of one trial (K steps, nJ estimated coefficients); see docs/engine-api.md."""

    index: int
    t: np.ndarray  # (K+1,) s
    x_true: np.ndarray  # (K+1, 12)
    x_est: np.ndarray  # (K+1, 12)
    P_diag: np.ndarray  # (K+1, 12)
    J_names: list
    J_true: np.ndarray  # (nJ,)
    J_est: np.ndarray  # (K+1, nJ)
    sigma_J: np.ndarray  # (K+1, nJ)
    psi: np.ndarray  # (K+1,) percent
    nees: np.ndarray  # (K+1,)
    nis: np.ndarray  # (K,)
    z: np.ndarray  # (K, 2)
    nu0_deg: np.ndarray  # (2,)
    refine_steps: list = field(default_factory=list)
    gated_steps: list = field(default_factory=list)
    repairs: int = 0
    converged: bool = False
    outlier_reason: str | None = None

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (no objects) for ``np.savez``; inverse of :meth:`from_arrays`."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "outlier_reason":
                v = "" if v is None else v
            out[f.name] = np.asarray(v, dtype=np.int64 if f.name in ("refine_steps", "gated_steps") else None)
        return out

    @classmethod
    def from_arrays(cls, d) -> "TrialResult":
        kw = {f.name: np.asarray(d[f.name]) for f in fields(cls)}
        kw["index"], kw["repairs"], kw["converged"] = int(kw["index"]), int(kw["repairs"]), bool(kw["converged"])
        kw["J_names"] = [str(n) for n in kw["J_names"]]
        kw["refine_steps"] = [int(k) for k in kw["refine_steps"]]
        kw["gated_steps"] = [int(k) for k in kw["gated_steps"]]
        kw["outlier_reason"] = str(kw["outlier_reason"]) or None
        return cls(**kw)

    @property
    def error(self) -> np.ndarray:
        """(K+1, 12) estimate minus truth."""
        return self.x_est - self.x_true

    def summary(self) -> dict:
        """JSON-ready per-trial record (an item of the results file's ``trials``)."""
        err = self.error[-1]
        return {
            "index": self.index, "converged": self.converged, "outlier_reason": self.outlier_reason,
            "J_names": list(self.J_names), "J_final": self.J_est[-1].tolist(), "J_true": self.J_true.tolist(),
            "sigma_J_final": self.sigma_J[-1].tolist(),
            "J_rel_error_final": (np.abs(self.J_est[-1] - self.J_true) / np.where(self.J_true == 0, 1.0, np.abs(self.J_true))).tolist(),
            "refine_steps": list(self.refine_steps), "refine_times": [float(self.t[k]) for k in self.refine_steps],
            "n_refinements": len(self.refine_steps), "gated_steps": list(self.gated_steps),
            "pos_err_final_km": [float(np.linalg.norm(err[0:3])), float(np.linalg.norm(err[6:9]))],
            "vel_err_final_km_s": [float(np.linalg.norm(err[3:6])), float(np.linalg.norm(err[9:12]))],
            "nees_final": float(self.nees[-1]), "repairs": int(self.repairs), "nu0_deg": self.nu0_deg.tolist(),
        }


def run_trial(scenario: Scenario, trial_index: int, seed: int | None = None,
              on_step=None, should_stop=None) -> TrialResult:
    """Simulate and estimate one trial.

    Parameters
    ----------
    scenario : validated :class:`Scenario`;  trial_index : int >= 0
    seed : campaign seed (defaults to ``scenario.seed``)
    on_step : optional callable(dict), each step, with ``"trial"`` added
    should_stop : optional callable() -> bool, polled in the simulation and at each filter step;
        True raises :class:`Cancelled`
    """
    seed = scenario.seed if seed is None else seed
    sim = simulate(scenario, trial_rng(seed, trial_index), should_stop=should_stop)
    callback = None if on_step is None else (lambda ev: on_step({"trial": trial_index, **ev}))
    est = estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, FilterConfig.from_scenario(scenario),
                   on_step=callback, should_stop=should_stop)
    truth = scenario.true_coefficients()
    result = TrialResult(
        index=trial_index, t=est.t, x_true=sim.x_true, x_est=est.x,
        P_diag=np.diagonal(est.P, axis1=1, axis2=2).copy(), J_names=list(est.J_names),
        J_true=np.array([truth[n] for n in est.J_names]), J_est=est.J, sigma_J=est.sigma_J, psi=est.psi,
        nees=_nees(est, sim.x_true), nis=est.nis, z=sim.z, nu0_deg=sim.nu0_deg,
        refine_steps=list(est.refine_steps), gated_steps=list(est.gated_steps), repairs=est.repairs,
    )
    result.converged, result.outlier_reason = classify(result, scenario)
    return result


def _nees(est: EstimateResult, x_true) -> np.ndarray:
    """(K+1,) e^T P^-1 e of the fused estimate."""
    e = est.x - x_true
    return np.einsum("ki,ki->k", e, np.linalg.solve(est.P, e[..., None])[..., 0])


def classify(tr: TrialResult, scenario: Scenario) -> tuple[bool, str | None]:
    """Apply the convergence rule of :class:`liaison.scenario.ConvergenceSpec`.

    Returns (converged, reason) where reason says which criterion failed.
    """
    rule = scenario.convergence
    reasons = []
    for c, name in enumerate(tr.J_names):
        err, truth = tr.J_est[-1, c] - tr.J_true[c], tr.J_true[c]
        tol = rule.J_rel_tolerance.get(name, 0.1)
        if truth != 0 and abs(err) > tol * abs(truth):
            reasons.append(f"{name} off by {100 * abs(err / truth):.3g}% (tolerance {100 * tol:.3g}%)")
        elif truth == 0 and abs(err) > 3 * tr.sigma_J[-1, c]:
            reasons.append(f"{name} error {abs(err):.3g} exceeds 3 sigma_J")
    K = tr.t.size - 1
    window = max(1, int(np.ceil(rule.window_fraction * K)))
    z = tr.error[-window:] / np.sqrt(tr.P_diag[-window:])
    rms = np.sqrt(np.mean(z * z, axis=0))
    worst = int(np.argmax(rms))
    if rms[worst] > rule.state_sigma_bound:
        reasons.append(f"state {worst} steady-state RMS error {rms[worst]:.3g} sigma > {rule.state_sigma_bound:g}")
    return (not reasons), ("; ".join(reasons) or None)


@dataclass
class MonteCarloResult:
    """``trials`` ordered by index and the JSON-ready ``results`` (see docs/engine-api.md)."""

    trials: list
    results: dict


def _trial_job(args):
    scenario_json, index, seed = args
    return run_trial(Scenario.model_validate(scenario_json), index, seed)


def run_monte_carlo(scenario: Scenario, trials: int | None = None, seed: int | None = None,
                    workers: int = 1, on_trial=None) -> MonteCarloResult:
    """Run ``trials`` trials (default ``scenario.trials``), in ``workers`` processes.

    on_trial(done, total, trial) is called in this process as each trial completes.
    """
    from liaison.metrics import aggregate

    n = scenario.trials if trials is None else trials
    seed = scenario.seed if seed is None else seed
    results: list[TrialResult] = []
    if workers <= 1:
        for i in range(n):
            results.append(run_trial(scenario, i, seed))
            if on_trial:
                on_trial(len(results), n, results[-1])
    else:
        payload = scenario.model_dump(mode="json")
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_trial_job, (payload, i, seed)) for i in range(n)]
            for fut in as_completed(futures):
                results.append(fut.result())
                if on_trial:
                    on_trial(len(results), n, results[-1])
    results.sort(key=lambda r: r.index)
    return MonteCarloResult(trials=results, results=aggregate(scenario, results, seed=seed))

