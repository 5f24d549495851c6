"""One trial and a Monte Carlo campaign of trials.

Each trial's random numbers come from ``(seed, trial index)`` only
(:func:`liaison.simulate.trial_rng`), so a campaign gives identical numbers whatever the
number of worker processes or the order the trials run in.
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, fields

import numpy as np

from liaison import crlb, protocol, selfcheck, shfield
from liaison.crlb import trial_bound
from liaison.estimator import Cancelled, FilterConfig, estimate
from liaison.scenario import Scenario
from liaison.simulate import simulate, trial_rng

__all__ = ["Cancelled", "TrialResult", "MonteCarloResult", "run_trial", "run_trials", "run_monte_carlo", "judge_trial"]


_UNJUDGED = protocol.Verdict(False, "not judged (stored before the evaluation protocol)")


OPTIONAL_ARRAYS = ("P", "innovation")  # absent from trial files written by older versions


# The stages' own tests, kept in the results: the smoother's chi-square test (its fit's cost,
# the limit, whether it passed, the starts tried) and the bank's hand-over with restart "t0"
# (the restarted state's distance from the bank's, liaison.estimator.handover.restart_distance).
STAGE_TEST_KEYS = ("chi2", "chi2_limit", "accepted", "starts", "restart_distance", "batch_chi2", "batch_accepted",
                   "resets", "diverged", "lookahead_reverted")


def _json_scalar(v):
    """A JSON-safe scalar: bools and ints as they are, finite floats, None for inf/nan."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    return float(v) if np.isfinite(v) else None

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
    crlb_sigma_J: np.ndarray | None = None  # (nJ,) trial-matched Cramer-Rao bound (NaN if singular)
    criteria: dict = field(default_factory=dict)  # protocol name -> protocol.Verdict
    handover_step: int = -1  # step after which the augmented filter took over, -1: never
    stop_step: int = -1  # step at which the stop rule ended the refinements, -1: never
    psi_threshold: float = 10.0  # percent, the scenario's refinement threshold
    J_final: np.ndarray | None = None  # (nJ,) the pipeline's answer (the smoother's when it runs)
    sigma_J_final: np.ndarray | None = None  # (nJ,)
    stages: dict = field(default_factory=dict)  # "bank"/"handover" -> {"J", "sigma_J", "step"}
    P: np.ndarray | None = None  # (K+1, 12, 12) full fused covariance, km^2 .. km^2/s^2
    innovation: np.ndarray | None = None  # (K, 2) fused innovation z - z_hat, km and km/s
    self_check: selfcheck.SelfCheck | None = None  # the truth-free check (None: stored before it existed)
    repair: dict | None = None  # the repair's record (liaison.estimator.repair; None: the repair off, or stored before it)

    @property
    def converged(self) -> bool:
        """The protocol's headline verdict (``nees`` and ``crlb5``)."""
        return bool(self.criteria.get(protocol.HEADLINE, _UNJUDGED).passed)

    @property
    def outlier_reason(self) -> str | None:
        """Why the headline verdict failed, or None."""
        return None if self.converged else self.criteria.get(protocol.HEADLINE, _UNJUDGED).reason

    @property
    def crlb_z(self) -> np.ndarray:
        """(nJ,) final J error in trial-matched Cramer-Rao sigmas."""
        return protocol.crlb_z(self.J_final, self.J_true, self.crlb_sigma_J)

    def psi_settled(self, fraction: float = 0.2, threshold: float | None = None) -> float | None:
        """Share of the last ``fraction`` of the steps with Psi at or above the threshold
        (None when the bank was not running then: after a hand-over there is no Psi)."""
        window = self.psi[protocol.steady_window(self.t.size - 1, fraction)]
        if not np.all(np.isfinite(window)):
            return None
        thr = self.psi_threshold if threshold is None else threshold
        return float(np.mean(window >= thr))

    def stages_json(self) -> dict:
        """Each stage's own final J, sigma_J, step, and J error in trial-matched sigmas; the
        smoother's also its fit's chi-square test, the bank's the restart's distance (:data:`STAGE_TEST_KEYS`)."""
        return {name: {"J": [float(v) for v in st["J"]], "sigma_J": [float(v) for v in st["sigma_J"]],
                       "step": int(st["step"]),
                       "crlb_z": [float(v) if np.isfinite(v) else None
                                  for v in protocol.crlb_z(st["J"], self.J_true, self.crlb_sigma_J)],
                       **{k: _json_scalar(st[k]) for k in STAGE_TEST_KEYS if k in st}}
                for name, st in self.stages.items()}

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (no objects) for ``np.savez``; inverse of :meth:`from_arrays`."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in OPTIONAL_ARRAYS:
                continue
            if f.name == "criteria":
                v = json.dumps({k: c.to_json() for k, c in v.items()})
            elif f.name == "stages":
                v = json.dumps(self.stages_json())
            elif f.name == "self_check":
                if v is None:
                    continue
                v = json.dumps(v.to_json())
            elif f.name == "repair":
                if v is None:
                    continue
                v = json.dumps(v)
            out[f.name] = np.asarray(v, dtype=np.int64 if f.name in ("refine_steps", "gated_steps") else None)
        return out

    @classmethod
    def from_arrays(cls, d) -> "TrialResult":
        """Rebuild from :meth:`to_arrays`; files written before ``P`` existed give ``P=None``."""
        kw = {f.name: np.asarray(d[f.name]) for f in fields(cls) if f.name in d}
        kw["index"], kw["repairs"] = int(kw["index"]), int(kw["repairs"])
        kw["J_names"] = [str(n) for n in kw["J_names"]]
        kw["refine_steps"] = [int(k) for k in kw["refine_steps"]]
        kw["gated_steps"] = [int(k) for k in kw["gated_steps"]]
        kw["criteria"] = {k: protocol.Verdict(v["pass"], v["reason"])
                          for k, v in json.loads(str(kw.get("criteria", "{}"))).items()}
        kw["handover_step"] = int(kw.get("handover_step", -1))
        kw["stop_step"] = int(kw.get("stop_step", -1))
        kw["psi_threshold"] = float(kw.get("psi_threshold", 10.0))
        kw["stages"] = {k: {"J": np.asarray(v["J"], float), "sigma_J": np.asarray(v["sigma_J"], float), "step": v["step"],
                            **{key: v[key] for key in STAGE_TEST_KEYS if key in v}}
                        for k, v in json.loads(str(kw.get("stages", "{}"))).items()}
        kw["self_check"] = selfcheck.SelfCheck.from_json(json.loads(str(kw["self_check"]))) if "self_check" in kw else None
        kw["repair"] = json.loads(str(kw["repair"])) if "repair" in kw else None
        kw.setdefault("J_final", kw["J_est"][-1])
        kw.setdefault("sigma_J_final", kw["sigma_J"][-1])
        if "crlb_sigma_J" not in kw:
            kw["crlb_sigma_J"] = np.full(len(kw["J_names"]), np.nan)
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
            "J_names": list(self.J_names), "J_final": self.J_final.tolist(), "J_true": self.J_true.tolist(),
            "sigma_J_final": self.sigma_J_final.tolist(),
            "J_rel_error_final": (np.abs(self.J_final - self.J_true) / np.where(self.J_true == 0, 1.0, np.abs(self.J_true))).tolist(),
            "refine_steps": list(self.refine_steps), "refine_times": [float(self.t[k]) for k in self.refine_steps],
            "n_refinements": len(self.refine_steps), "gated_steps": list(self.gated_steps),
            "pos_err_final_km": [float(np.linalg.norm(err[0:3])), float(np.linalg.norm(err[6:9]))],
            "vel_err_final_km_s": [float(np.linalg.norm(err[3:6])), float(np.linalg.norm(err[9:12]))],
            "nees_final": float(self.nees[-1]), "repairs": int(self.repairs), "nu0_deg": self.nu0_deg.tolist(),
            "nees": self.nees.tolist(),
            "crlb_sigma_J": [float(v) if np.isfinite(v) else None for v in self.crlb_sigma_J],
            "crlb_z": [float(v) if np.isfinite(v) else None for v in self.crlb_z],
            "criteria": {name: v.to_json() for name, v in self.criteria.items()},
            "psi_settled": self.psi_settled(),
            "handover_step": None if self.handover_step < 0 else int(self.handover_step),
            "stop_step": None if self.stop_step < 0 else int(self.stop_step),
            "stages": self.stages_json(),
            "self_check": self.checked.to_json(),
            **({"repair": self.repair} if self.repair is not None else {}),  # only with estimator.repair on
        }

    @property
    def trusted(self) -> bool:
        """Whether the estimator stands by the answer: the self-check called it ok, or a repair
        was adopted (its re-check passed)."""
        return self.checked.ok or bool(self.repair and self.repair.get("adopted"))

    @property
    def checked(self) -> selfcheck.SelfCheck:
        """The trial's self-check (:mod:`liaison.selfcheck`), "not checked" when stored before it existed."""
        return self.self_check if self.self_check is not None else selfcheck.not_checked(len(self.J_names))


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
    config = FilterConfig.from_scenario(scenario)
    est = estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, config, on_step=callback, should_stop=should_stop)
    if config.sh is None:
        truth = scenario.true_coefficients()
        J_true = np.array([truth[n] for n in est.J_names])
        bound = trial_bound(scenario, sim.nu0_deg, should_stop=should_stop)
    else:  # a degree-N set (estimator.estimate_degree): the trial's realised field, and its bound along it
        J_true = shfield.values_from_tables(config.names, *sim.field, scenario.true_field_radius, scenario.body.radius)
        bound = crlb.degree_set_bound(scenario, sim.nu0_deg, sim.field)
    result = TrialResult(
        index=trial_index, t=est.t, x_true=sim.x_true, x_est=est.x,
        P_diag=np.diagonal(est.P, axis1=1, axis2=2).copy(), J_names=list(est.J_names),
        J_true=J_true, J_est=est.J, sigma_J=est.sigma_J, psi=est.psi,
        nees=fused_nees(est.x, est.P, sim.x_true), nis=est.nis, z=sim.z, nu0_deg=sim.nu0_deg,
        refine_steps=list(est.refine_steps), gated_steps=list(est.gated_steps), repairs=est.repairs,
        crlb_sigma_J=bound,
        handover_step=-1 if est.handover_step is None else int(est.handover_step), stages=est.stages,
        stop_step=-1 if est.stop_step is None else int(est.stop_step),
        J_final=est.J_final, sigma_J_final=est.sigma_J_final, psi_threshold=float(scenario.mmae.psi_threshold),
        P=est.P, innovation=est.innovation, repair=est.repair,
    )
    result.criteria = judge_trial(result, scenario)
    result.self_check = selfcheck.self_check(result, scenario.convergence.window_fraction)
    return result


def fused_nees(x_est, P, x_true) -> np.ndarray:
    """(K+1,) e^T P^-1 e of the fused estimate: x_est, x_true (K+1, 12), P (K+1, 12, 12)."""
    e = x_est - x_true
    return np.einsum("ki,ki->k", e, np.linalg.solve(P, e[..., None])[..., 0])


def judge_trial(tr: TrialResult, scenario: Scenario) -> dict:
    """Every protocol criterion's verdict on a trial (:func:`liaison.protocol.judge`)."""
    return protocol.judge(J_names=tr.J_names, J_final=tr.J_final, J_true=tr.J_true,
                          sigma_J_final=tr.sigma_J_final, crlb_sigma_J=tr.crlb_sigma_J, err=tr.error,
                          P_diag=tr.P_diag, nees=tr.nees, nis=tr.nis, spec=scenario.convergence)


@dataclass
class MonteCarloResult:
    """``trials`` ordered by index and the JSON-ready ``results`` (see docs/engine-api.md)."""

    trials: list
    results: dict


def _trial_job(args):
    scenario_json, index, seed = args
    return run_trial(Scenario.model_validate(scenario_json), index, seed)


def run_trials(scenario: Scenario, indices, seed: int | None = None, workers: int = 1, on_trial=None) -> list:
    """The trials ``indices`` (ints >= 0) of ``scenario`` on campaign ``seed`` (default
    ``scenario.seed``), in ``workers`` processes: a list of :class:`TrialResult` in the order of
    ``indices``. Each trial's numbers depend on (seed, index) only, so any subset, order or
    number of workers gives the same trials. on_trial(done, total, trial) is called in this
    process as each trial completes."""
    indices = [int(i) for i in indices]
    seed = scenario.seed if seed is None else seed
    done: dict[int, TrialResult] = {}
    if workers <= 1:
        for i in indices:
            done[i] = run_trial(scenario, i, seed)
            if on_trial:
                on_trial(len(done), len(indices), done[i])
    else:
        payload = scenario.model_dump(mode="json")
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_trial_job, (payload, i, seed)) for i in indices]
            for fut in as_completed(futures):
                trial = fut.result()
                done[trial.index] = trial
                if on_trial:
                    on_trial(len(done), len(indices), trial)
    return [done[i] for i in indices]


def run_monte_carlo(scenario: Scenario, trials: int | None = None, seed: int | None = None,
                    workers: int = 1, on_trial=None) -> MonteCarloResult:
    """Run ``trials`` trials (default ``scenario.trials``), in ``workers`` processes.

    on_trial(done, total, trial) is called in this process as each trial completes.
    """
    from liaison.metrics import aggregate

    n = scenario.trials if trials is None else trials
    seed = scenario.seed if seed is None else seed
    results = run_trials(scenario, range(n), seed, workers, on_trial)
    return MonteCarloResult(trials=results, results=aggregate(scenario, results, seed=seed))
