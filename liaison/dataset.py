"""The campaign as one ``xarray.Dataset``: dims, coordinates, CF ``units`` and ``long_name``.

Dimensions
----------
``trial`` (N), ``step`` (K+1, step 0 is the initial estimate at t0), ``state`` (12:
spacecraft 1 then 2, position km then velocity km/s), ``state2`` (the same 12, the
second axis of a covariance), ``coefficient`` (the estimated zonal coefficients,
``J2`` or ``J2, J3``), ``measurement`` (2: range km, range-rate km/s), ``spacecraft``
(2), and ``criterion`` (the verdicts each trial is judged on).

Measurements exist for steps 1..K only: every per-measurement variable (``z``,
``innovation``, ``nis``) lives on ``step`` and is NaN at step 0, so all series share
one time axis ``t``.

Units follow CF (``km``, ``km s-1``, ``s``, ``1`` for dimensionless). A variable on
``state`` mixes km and km/s: its ``units`` attribute says so, and the coordinate
``state_units`` gives each state's unit. The scenario JSON, the engine version, the
seed and the campaign summary JSON are in ``attrs``.

NetCDF is written with SciPy's NetCDF-3 writer (no system library needed):
:func:`to_netcdf` and :func:`open_results`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr

from liaison import selfcheck

STATE_NAMES = [f"sc{sc}_{q}" for sc in (1, 2) for q in ("x", "y", "z", "vx", "vy", "vz")]
STATE_UNITS = ["km" if q in ("x", "y", "z") else "km s-1" for sc in (1, 2) for q in ("x", "y", "z", "vx", "vy", "vz")]
MEASUREMENT_NAMES = ["range", "range_rate"]
MIXED_STATE_UNITS = "km (position) and km s-1 (velocity); see state_units"
NETCDF_ENGINE = "scipy"  # NetCDF-3 64-bit offset; needs only SciPy
CONVENTIONS = "CF-1.8"


def _var(dims, data, units: str, long_name: str, **extra) -> xr.Variable:
    return xr.Variable(dims, data, attrs={"units": units, "long_name": long_name, **extra})


def _with_nan_first(a: np.ndarray) -> np.ndarray:
    """(K, ...) per-measurement values -> (K+1, ...) with NaN at step 0."""
    pad = np.full((1, *a.shape[1:]), np.nan)
    return np.concatenate([pad, np.asarray(a, float)])


def _covariances(trials) -> np.ndarray:
    """(N, K+1, 12, 12); trials stored before full covariances existed give NaN off the diagonal."""
    out = []
    for tr in trials:
        if tr.P is not None:
            out.append(np.asarray(tr.P, float))
        else:
            P = np.full((*tr.P_diag.shape, 12), np.nan)
            idx = np.arange(12)
            P[:, idx, idx] = tr.P_diag
            out.append(P)
    return np.stack(out)


def _flags(trials, K1: int, attr: str) -> np.ndarray:
    flags = np.zeros((len(trials), K1), dtype=bool)
    for i, tr in enumerate(trials):
        flags[i, list(getattr(tr, attr))] = True
    return flags


def _verdicts(trials) -> dict[str, xr.Variable]:
    """Per-trial verdicts: the headline ``converged``/``outlier_reason``, every protocol
    criterion (``TrialResult.criteria``) on the ``criterion`` dimension, and the
    trial-matched Cramer-Rao bound with the final J error in its sigmas."""
    out = {
        "converged": _var(("trial",), np.array([bool(tr.converged) for tr in trials]), "1",
                          "trial converged (headline verdict of the evaluation protocol)"),
        "outlier_reason": _var(("trial",), np.array([tr.outlier_reason or "" for tr in trials], dtype=str), "1",
                               "why the trial is an outlier (empty when it converged)"),
    }
    criteria = [getattr(tr, "criteria", None) or {} for tr in trials]
    names = list(criteria[0])
    if names and all(list(c) == names for c in criteria):
        out["verdict"] = _var(("trial", "criterion"), np.array([[bool(c[n].passed) for n in names] for c in criteria]),
                              "1", "trial passes the criterion")
        out["verdict_reason"] = _var(("trial", "criterion"),
                                     np.array([[c[n].reason or "" if not c[n].passed else "" for n in names]
                                               for c in criteria], dtype=str),
                                     "1", "why the criterion failed (empty when it passed)")
        out["_criterion_names"] = names
    if all(getattr(tr, "crlb_sigma_J", None) is not None for tr in trials):
        out["crlb_sigma_J"] = _var(("trial", "coefficient"), np.stack([np.asarray(tr.crlb_sigma_J, float) for tr in trials]),
                                   "1", "trial-matched Cramer-Rao bound on the coefficient (1 sigma; NaN if singular)")
        out["crlb_z"] = _var(("trial", "coefficient"), np.stack([np.asarray(tr.crlb_z, float) for tr in trials]), "1",
                             "final J error in trial-matched Cramer-Rao sigmas")
    checks = [tr.checked if hasattr(tr, "checked") else selfcheck.not_checked(len(tr.J_names)) for tr in trials]
    out["self_check"] = _var(("trial",), np.array([c.verdict.value for c in checks], dtype=str), "1",
                             "the estimator's truth-free self-check (liaison.selfcheck): ok, or what is wrong; "
                             "'not checked' for a result stored before it existed")
    out["self_check_reasons"] = _var(("trial",), np.array(["; ".join(c.reasons) if c.flagged else "" for c in checks],
                                                           dtype=str), "1",
                                     "why the self-check flagged the trial (empty when ok or not checked)")
    out["sigma_J_checked"] = _var(("trial", "coefficient"), np.stack([np.asarray(c.sigma_J_checked, float)
                                                                      for c in checks]), "1",
                                  "1-sigma of J_final that covers what the self-check found (sigma_J_final when ok; "
                                  "NaN when not checked)")
    repairs = [getattr(tr, "repair", None) for tr in trials]
    if any(repairs):  # estimator.repair on (liaison.estimator.repair)
        out["repair"] = _var(("trial",), np.array([_repair_word(r) for r in repairs], dtype=str), "1",
                             "the repair of a flagged trial: 'not tried' (the self-check called it ok), its outcome "
                             "(repaired, no-passing-fit, residuals, ambiguous), or 'off'")
        out["repaired_by"] = _var(("trial",), np.array([(r or {}).get("repaired_by") or "" if (r or {}).get("adopted")
                                                        else "" for r in repairs], dtype=str), "1",
                                  "the start whose fit the repair adopted (empty when none was)")
    if all(hasattr(tr, "handover_step") for tr in trials):
        out["handover_step"] = _var(("trial",), np.array([int(tr.handover_step) for tr in trials], np.int32), "1",
                                    "step after which the augmented-state filter took over (-1: never)")
    if all(hasattr(tr, "stop_step") for tr in trials):
        out["stop_step"] = _var(("trial",), np.array([int(tr.stop_step) for tr in trials], np.int32), "1",
                                "step at which the stop rule ended the grid refinements (-1: never)")
    return out


def campaign_dataset(trials, scenario=None, results: dict | None = None, seed: int | None = None) -> xr.Dataset:
    """Build the Dataset of a campaign.

    Parameters
    ----------
    trials : list of :class:`liaison.montecarlo.TrialResult`, N >= 1 (sorted by index here)
    scenario : the campaign's :class:`~liaison.scenario.Scenario` (or None if ``results`` holds it)
    results : the results JSON (``liaison.metrics.aggregate``); its scenario, seed,
        engine version, summary and per-trial verdicts go into the Dataset
    seed : campaign seed (default: the results', else the scenario's)
    """
    from liaison import __version__

    trials = sorted(trials, key=lambda tr: tr.index)
    if not trials:
        raise ValueError("no trials")
    first = trials[0]
    K1, names = first.t.size, list(first.J_names)
    scen_json = (results or {}).get("scenario") or (scenario.model_dump(mode="json") if scenario is not None else None)
    if seed is None:
        seed = (results or {}).get("seed", scen_json.get("seed") if scen_json else None)
    verdicts = _verdicts(trials)
    criterion_names = verdicts.pop("_criterion_names", None)
    stack = lambda attr: np.stack([np.asarray(getattr(tr, attr), float) for tr in trials])  # noqa: E731
    data = {
        "x_true": _var(("trial", "step", "state"), stack("x_true"), MIXED_STATE_UNITS, "true state"),
        "x_est": _var(("trial", "step", "state"), stack("x_est"), MIXED_STATE_UNITS, "fused (MMSE) state estimate"),
        "P": _var(("trial", "step", "state", "state2"), _covariances(trials),
                  "products of state units (km2, km2 s-1, km2 s-2)", "fused state covariance"),
        "J_true": _var(("coefficient",), np.asarray(first.J_true, float), "1", "true zonal coefficient"),
        "J_est": _var(("trial", "step", "coefficient"), stack("J_est"), "1", "MMSE estimate of the zonal coefficient"),
        "J_final": _var(("trial", "coefficient"), stack("J_final"), "1",
                        "the pipeline's final answer (the batch smoother's when it runs, else the filter's last step)"),
        "sigma_J_final": _var(("trial", "coefficient"), stack("sigma_J_final"), "1", "1-sigma of J_final"),
        "sigma_J": _var(("trial", "step", "coefficient"), stack("sigma_J"), "1",
                        "1-sigma uncertainty (bank: weighted spread of the hypotheses; after a hand-over: the augmented "
                        "filter's standard deviation)"),
        "psi": _var(("trial", "step"), stack("psi"), "percent",
                    "hypothesis diversity Psi(t) = 100 / (N sum w^2) (NaN after a hand-over: no bank)"),
        "nees": _var(("trial", "step"), stack("nees"), "1", "normalised estimation error squared of the fused state",
                     degrees_of_freedom=12),
        "nis": _var(("trial", "step"), np.stack([_with_nan_first(tr.nis) for tr in trials]), "1",
                    "normalised innovation squared of the fused prediction (NaN at step 0)", degrees_of_freedom=2),
        "z": _var(("trial", "step", "measurement"), np.stack([_with_nan_first(tr.z) for tr in trials]),
                  "km (range) and km s-1 (range_rate)", "measurement used at the step (NaN at step 0)"),
        "innovation": _var(("trial", "step", "measurement"),
                           np.stack([_with_nan_first(tr.innovation if tr.innovation is not None
                                                     else np.full_like(tr.z, np.nan)) for tr in trials]),
                           "km (range) and km s-1 (range_rate)",
                           "fused innovation z - z_predicted (NaN at step 0)"),
        "refined": _var(("trial", "step"), _flags(trials, K1, "refine_steps"), "1",
                        "the hypothesis grid was refined after this step's measurement"),
        "gated": _var(("trial", "step"), _flags(trials, K1, "gated_steps"), "1",
                      "this step's measurement was skipped at a close approach"),
        "n_refinements": _var(("trial",), np.array([len(tr.refine_steps) for tr in trials], np.int32), "1",
                              "grid refinements in the trial"),
        "repairs": _var(("trial",), np.array([int(tr.repairs) for tr in trials], np.int32), "1",
                        "covariance repairs in the trial (0 in a healthy run)"),
        "nu0": _var(("trial", "spacecraft"), stack("nu0_deg"), "degree", "initial true anomaly"),
        **verdicts,
    }
    coords = {
        "trial": _var(("trial",), np.array([tr.index for tr in trials], np.int32), "1", "trial index"),
        "step": _var(("step",), np.arange(K1, dtype=np.int32), "1", "filter step (0 = initial estimate)"),
        "t": _var(("step",), np.asarray(first.t, float), "s", "time since the initial epoch", standard_name="time"),
        "state": _var(("state",), np.array(STATE_NAMES), "1", "state component"),
        "state2": _var(("state2",), np.array(STATE_NAMES), "1", "state component (second covariance axis)"),
        "state_units": _var(("state",), np.array(STATE_UNITS), "1", "unit of the state component"),
        "coefficient": _var(("coefficient",), np.array(names), "1", "estimated zonal harmonic coefficient"),
        "measurement": _var(("measurement",), np.array(MEASUREMENT_NAMES), "1", "measurement component"),
        "spacecraft": _var(("spacecraft",), np.array([1, 2], np.int32), "1", "spacecraft number"),
    }
    if criterion_names is not None:
        coords["criterion"] = _var(("criterion",), np.array(criterion_names), "1", "evaluation criterion")
    attrs = {
        "title": f"liaison Monte Carlo campaign: {scen_json['name']}" if scen_json else "liaison Monte Carlo campaign",
        "Conventions": CONVENTIONS, "source": f"liaison {(results or {}).get('engine_version', __version__)}",
        "engine_version": (results or {}).get("engine_version", __version__),
        "seed": -1 if seed is None else int(seed),
        "scenario_json": json.dumps(scen_json) if scen_json else "",
        "summary_json": json.dumps(results["summary"]) if results and "summary" in results else "",
        "per_measurement_variables": "z, innovation and nis exist for steps 1..K and are NaN at step 0",
    }
    return xr.Dataset(data_vars=data, coords=coords, attrs=attrs)


def to_netcdf(ds: xr.Dataset, path: str | Path) -> Path:
    """Write ``ds`` as NetCDF-3 with SciPy (no HDF5 or netCDF-C needed)."""
    path = Path(path)
    ds.to_netcdf(path, engine=NETCDF_ENGINE)
    return path


def netcdf_bytes(ds: xr.Dataset) -> bytes:
    """The NetCDF file of ``ds`` as bytes (what ``to_netcdf`` writes)."""
    return bytes(ds.to_netcdf(None, engine=NETCDF_ENGINE))


def open_results(path: str | Path) -> xr.Dataset:
    """Read a campaign written by :func:`to_netcdf` (``liaison run --out FILE.nc``, the
    service's ``results.nc``) fully into memory. Plain ``xarray.open_dataset`` reads it too."""
    with xr.open_dataset(path, engine=NETCDF_ENGINE) as ds:
        return ds.load()


def scenario_of(ds: xr.Dataset):
    """The :class:`~liaison.scenario.Scenario` stored in ``ds.attrs``."""
    from liaison.scenario import Scenario

    return Scenario.model_validate(json.loads(ds.attrs["scenario_json"]))


def summary_of(ds: xr.Dataset) -> dict:
    """The campaign summary (as in the results JSON) stored in ``ds.attrs``."""
    return json.loads(ds.attrs["summary_json"]) if ds.attrs.get("summary_json") else {}


def _repair_word(record) -> str:
    """A trial's ``repair`` variable: "off" (no record), "not tried", or the repair's outcome."""
    if not record:
        return "off"
    return record.get("outcome") or "not tried" if record.get("tried") else "not tried"
