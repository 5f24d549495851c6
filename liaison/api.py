"""The notebook API: ``liaison.preset``, ``run``, ``fit``, ``bound``, ``open_results``.

>>> import liaison
>>> s = liaison.preset("vesta-j2")
>>> c = liaison.run(s, trials=4, seed=1, workers=2)    # a Campaign
>>> ds = c.to_xarray()                                 # dims trial, step, state, coefficient
>>> c.to_netcdf("vesta.nc"); liaison.open_results("vesta.nc")

Names here never shadow a submodule of ``liaison`` (``liaison.estimator`` and
``liaison.crlb`` are modules; the functions are :func:`fit` and :func:`bound`).
Units: km, s, km/s throughout.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from liaison.catalog import PRESET_NAMES, get_preset
from liaison.scenario import Scenario

__all__ = ["preset", "presets", "run", "fit", "bound", "open_results", "read_measurements", "Campaign", "Fit"]


def preset(name: str) -> Scenario:
    """A fresh copy of a preset (the paper's ``ceres-j2``, ``vesta-j2``, ``vesta-j2j3``, and ``vesta-mismatch``)."""
    return get_preset(name)


def presets() -> list[str]:
    """The preset names."""
    return list(PRESET_NAMES)


def _scenario(scenario_or_name) -> Scenario:
    """A Scenario from a Scenario, a preset name, a scenario JSON path, or a dict."""
    if isinstance(scenario_or_name, Scenario):
        return scenario_or_name
    if isinstance(scenario_or_name, dict):
        return Scenario.model_validate(scenario_or_name)
    if isinstance(scenario_or_name, (str, Path)):
        from liaison.io import load_scenario

        return load_scenario(str(scenario_or_name))
    raise TypeError(f"expected a Scenario, a preset name, a file path or a dict, got {type(scenario_or_name).__name__}")


@dataclass
class Campaign:
    """A Monte Carlo campaign: its trials, the results JSON and views of them.

    ``trials`` : list of :class:`liaison.montecarlo.TrialResult` (by index);
    ``results`` : the results JSON (``summary``, ``metrics``, ``trials``; docs/engine-api.md).
    """

    scenario: Scenario
    trials: list
    results: dict

    @property
    def summary(self) -> dict:
        return self.results["summary"]

    @property
    def seed(self) -> int:
        return self.results["seed"]

    def to_xarray(self):
        """The campaign as an ``xarray.Dataset`` (see :mod:`liaison.dataset` for every variable)."""
        from liaison.dataset import campaign_dataset

        return campaign_dataset(self.trials, self.scenario, self.results)

    def to_netcdf(self, path) -> Path:
        """Write :meth:`to_xarray` as NetCDF-3 (SciPy); read it back with :func:`open_results`."""
        from liaison.dataset import to_netcdf

        return to_netcdf(self.to_xarray(), path)

    def to_json(self, path) -> Path:
        """Write the results JSON (as ``liaison run --out FILE.json``)."""
        Path(path).write_text(json.dumps(self.results, allow_nan=False))
        return Path(path)

    def __repr__(self) -> str:
        s = self.summary
        J = ", ".join(f"{n} {m:.6e}" for n, m in zip(s["J_names"], s["J_final_mean"]))
        return (f"<Campaign {self.scenario.name}: {s['n_trials']} trials, seed {self.seed}, "
                f"{s['n_converged']} converged, mean final {J}>")


def run(scenario_or_name, trials: int | None = None, seed: int | None = None, workers: int = 1,
        on_trial=None) -> Campaign:
    """Run a Monte Carlo campaign.

    Parameters
    ----------
    scenario_or_name : a :class:`Scenario`, a preset name, a scenario JSON path or a dict
    trials : number of trials (default: the scenario's)
    seed : campaign seed (default: the scenario's); trial i depends on (seed, i) only
    workers : processes (results are identical for any number)
    on_trial : optional callable(done, total, trial) as each trial completes
    """
    from liaison.montecarlo import run_monte_carlo

    scenario = _scenario(scenario_or_name)
    update = {k: v for k, v in (("trials", trials), ("seed", seed)) if v is not None}
    if update:
        scenario = Scenario.model_validate({**scenario.model_dump(), **update})
    if workers < 1:
        raise ValueError("workers must be at least 1")
    mc = run_monte_carlo(scenario, workers=workers, on_trial=on_trial)
    return Campaign(scenario=scenario, trials=mc.trials, results=mc.results)


def read_measurements(path) -> tuple[np.ndarray, np.ndarray]:
    """``t`` (K,) s and ``z`` (K, 2) km, km/s from a ``t,range,range_rate`` CSV."""
    from liaison.io import read_measurements_csv

    return read_measurements_csv(path)


@dataclass
class Fit:
    """The filter bank run on one series: the :class:`liaison.estimator.EstimateResult`
    and views of it. ``sigma_J`` is 1 sigma: the weighted spread of the bank's hypotheses, or
    the augmented filter's standard deviation after a hand-over (``result.handover_step``)."""

    scenario: Scenario
    result: object  # liaison.estimator.EstimateResult

    @property
    def J_names(self) -> list[str]:
        return list(self.result.J_names)

    @property
    def J(self) -> dict[str, float]:
        """Final estimate of each coefficient (the pipeline's answer: the smoother's when it runs)."""
        return dict(zip(self.J_names, self.result.J_final.tolist()))

    @property
    def sigma_J(self) -> dict[str, float]:
        """Final 1-sigma of each coefficient (the pipeline's answer)."""
        return dict(zip(self.J_names, self.result.sigma_J_final.tolist()))

    @property
    def self_check(self):
        """The estimate's truth-free self-check (:func:`liaison.selfcheck.self_check`): its
        ``verdict`` ("ok" or what is wrong), ``reasons`` and ``sigma_J_checked``."""
        from liaison.selfcheck import self_check

        return self_check(self.result, self.scenario.convergence.window_fraction)

    @property
    def repair(self) -> dict | None:
        """The repair's record (``estimator.repair`` "wider-fit"; :mod:`liaison.estimator.repair`):
        ``tried``, and for a flagged estimate its ``outcome``, ``adopted``, ``repaired_by``, the
        starts and the new ``verdict``; None with the repair off."""
        return self.result.repair

    def to_xarray(self):
        """Dims ``step``, ``state``, ``state2``, ``coefficient``, ``measurement``; NIS and the
        innovation NaN at step 0 (as in the campaign Dataset)."""
        import xarray as xr

        from liaison.dataset import MEASUREMENT_NAMES, MIXED_STATE_UNITS, STATE_NAMES, _var, _with_nan_first

        r = self.result
        data = {
            "x_est": _var(("step", "state"), r.x, MIXED_STATE_UNITS, "fused (MMSE) state estimate"),
            "P": _var(("step", "state", "state2"), r.P, "products of state units (km2, km2 s-1, km2 s-2)",
                      "fused state covariance"),
            "J_est": _var(("step", "coefficient"), r.J, "1", "MMSE estimate of the zonal coefficient"),
            "sigma_J": _var(("step", "coefficient"), r.sigma_J, "1", "1-sigma uncertainty (bank spread, or augmented filter after a hand-over)"),
            "psi": _var(("step",), r.psi, "percent", "hypothesis diversity Psi(t)"),
            "nis": _var(("step",), _with_nan_first(r.nis), "1", "normalised innovation squared (NaN at step 0)"),
            "innovation": _var(("step", "measurement"), _with_nan_first(r.innovation),
                               "km (range) and km s-1 (range_rate)", "fused innovation (NaN at step 0)"),
        }
        coords = {
            "t": _var(("step",), r.t, "s", "time since the initial epoch"),
            "state": _var(("state",), np.array(STATE_NAMES), "1", "state component"),
            "state2": _var(("state2",), np.array(STATE_NAMES), "1", "state component (second covariance axis)"),
            "coefficient": _var(("coefficient",), np.array(self.J_names), "1", "estimated zonal coefficient"),
            "measurement": _var(("measurement",), np.array(MEASUREMENT_NAMES), "1", "measurement component"),
        }
        return xr.Dataset(data, coords, attrs={"scenario_json": self.scenario.model_dump_json(),
                                               "refine_steps": np.asarray(r.refine_steps, np.int32)})

    def __repr__(self) -> str:
        parts = ", ".join(f"{n} = {self.J[n]:.6e} +- {self.sigma_J[n]:.2e} (1 sigma)" for n in self.J_names)
        return (f"<Fit {self.scenario.name}: {self.result.t.size - 1} measurements, {parts}; "
                f"self-check {self.self_check.verdict.value}>")


def fit(scenario_or_name, t, z, x0=None, P0=None, t0: float = 0.0) -> Fit:
    """Run the MMAE-UKF bank of a scenario on a user's own measurement series.

    Parameters
    ----------
    scenario_or_name : the filter settings (grids, noise, UKF) as for :func:`run`
    t : (K,) s, strictly increasing, after ``t0``;  z : (K, 2) range km, range-rate km/s
    x0 : (12,) initial estimate, km and km/s (default: the scenario's orbits, which then
        need fixed true anomalies);  P0 : (12, 12) its covariance (default: the scenario's)
    t0 : s, epoch of ``x0``
    """
    from liaison.estimator import FilterConfig, estimate
    from liaison.simulate import initial_covariance, initial_true_state

    scenario = _scenario(scenario_or_name)
    if x0 is None:
        if any(o.true_anomaly is None for o in scenario.orbits):
            raise ValueError("orbits.*.true_anomaly: give x0, or fixed true anomalies in the scenario")
        x0 = initial_true_state(scenario, [o.true_anomaly for o in scenario.orbits])
    P0 = initial_covariance(scenario) if P0 is None else np.asarray(P0, float)
    res = estimate(np.asarray(t, float), np.asarray(z, float), np.asarray(x0, float), P0,
                   FilterConfig.from_scenario(scenario), t0=t0)
    return Fit(scenario=scenario, result=res)


def bound(scenario_or_name, nu0_deg=None, samples: int | None = None, seed: int = 0) -> dict:
    """The Cramer-Rao lower bound on the estimated coefficients (and the initial state).

    With ``nu0_deg`` (2,) deg, or neither argument (the scenario's fixed anomalies, 0
    where free): the bound for that geometry (:func:`liaison.crlb.crlb`). With
    ``samples`` = n: its spread over n random anomaly pairs drawn with ``seed``
    (:func:`liaison.crlb.crlb_over_anomalies`). Bounds are 1 sigma, dimensionless for J.
    """
    from liaison import crlb as _crlb

    scenario = _scenario(scenario_or_name)
    if samples is not None:
        if nu0_deg is not None:
            raise ValueError("give nu0_deg or samples, not both")
        out = _crlb.crlb_over_anomalies(scenario, n=samples, seed=seed)
        out.pop("samples", None)
        return out
    return _crlb.crlb(scenario, nu0_deg)


def open_results(path):
    """Read a campaign NetCDF (``Campaign.to_netcdf``, ``liaison run --out FILE.nc``, the
    service's ``results.nc``) as an ``xarray.Dataset``."""
    from liaison.dataset import open_results as _open

    return _open(path)
