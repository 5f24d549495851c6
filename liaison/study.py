"""Design studies: a base scenario swept over one or more axes (issue 11).

A study is a base scenario (a preset name or a full scenario) and a list of axes. Each
axis is a dotted path into the scenario (``orbits.1.i``, ``measurement_noise.range_variance``,
``mmae.grids.J2.count``) with a list of ``values``, or a ``start``/``stop``/``count``
range spaced ``linear`` or ``log``. The cells are the Cartesian product of the axes, in
C order (the last axis varies fastest); cell ``k`` has the multi-index
``numpy.unravel_index(k, shape)``.

Common random numbers: every cell runs with the study's ``seed`` and trial ``i`` of any
cell draws from ``trial_rng(seed, i)`` (:func:`liaison.simulate.trial_rng`), so a cell's
numbers depend only on its own scenario, the seed and the trial count: the same cell
gives the same numbers wherever and whenever it runs, even after another axis value
is added or removed, and differences between cells are not blurred by different noise.

Per cell, a Monte Carlo study keeps the protocol's verdicts (criteria rates with Wilson
intervals, :mod:`liaison.protocol`), the efficiency (RMS of the trial-matched z over
all trials), the median trial-matched Cramer-Rao sigma of each coefficient, the final
J and position RMSE, the mean number of refinements, ANEES and the wall time. A
``bounds`` study computes only the trial-matched bound, along the very initial true
anomalies its trials would draw (:func:`cell_bounds`): a fast map.

Everything here is pure (no clock, no files): callers measure wall time and write files.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from liaison.budgets import DEFAULT_BUDGET_MEMORY_BYTES, DEFAULT_BUDGET_STORED_BYTES, DEFAULT_BUDGET_WORK, BudgetError, check_bound_resources, check_resources
from liaison.errors import ScenarioError, describe_error
from liaison.catalog import PRESET_NAMES, get_preset
from liaison.scenario import Name, Scenario, WholeNumber
from liaison.upgrade import upgrade_axis_path

if TYPE_CHECKING:
    import xarray as xr

MAX_AXES = 4
MAX_AXIS_VALUES = 1000
MAX_CELLS = 10_000
FORBIDDEN_PATHS = ("trials", "seed", "name", "description")  # shared by every cell (common random numbers)
# A group whose null means "the same as that one": an axis inside it starts from that group's
# values (truth.measurement_noise.range_variance varies the truth's range noise, its range-rate
# noise stays the filters').
IMPLIED_GROUPS = {("truth", "measurement_noise"): ("measurement_noise",)}
MODES = ("monte_carlo", "bounds")
CRITERIA_KEPT = ("converged", "rule", "paper_3sigma", "nees", "crlb5")


class StudyError(ScenarioError):
    """A study refused, with its location as data: ``loc`` inside the study file
    (``("axes", 1, "path")``, or ``("cells", 7, "orbits", 1, "i")`` for a cell), and
    ``cell``: the failing cell's index and axis values, or None."""

    def __init__(self, loc: tuple, msg: str, type: str = "value_error", cell: dict | None = None):
        super().__init__(loc, msg, type)
        self.cell = cell


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class AxisSpec(_Strict):
    """One axis: a dotted scenario path and its values (a list, or a range)."""

    path: str = Field(min_length=1, max_length=200, description="dotted scenario path, e.g. orbits.1.i")
    values: list[bool | int | float | str | None] | None = Field(None, min_length=1, max_length=MAX_AXIS_VALUES)
    start: float | None = None
    stop: float | None = None
    count: WholeNumber | None = Field(None, ge=1, le=MAX_AXIS_VALUES)
    spacing: Literal["linear", "log"] = "linear"

    @field_validator("path")
    @classmethod
    def _current_path(cls, path: str) -> str:
        """A path of the settings' old shape (a saved study file) reads as its field now
        (:func:`liaison.upgrade.upgrade_axis_path`)."""
        return upgrade_axis_path(path)

    @model_validator(mode="after")
    def _one_form(self) -> "AxisSpec":
        ranged = [k for k in ("start", "stop", "count") if getattr(self, k) is not None]
        if self.values is not None and ranged:
            raise ValueError(f"give either 'values' or 'start'/'stop'/'count', not both (got values and {', '.join(ranged)})")
        if self.values is None and len(ranged) != 3:
            raise ValueError("give 'values', or all of 'start', 'stop' and 'count'")
        if self.values is None and self.spacing == "log" and not (self.start > 0 and self.stop > 0):
            raise ValueError("log spacing needs start > 0 and stop > 0")
        return self

    def grid(self) -> list:
        """The axis values, in order."""
        if self.values is not None:
            return list(self.values)
        if self.count == 1:
            return [float(self.start)]
        if self.spacing == "log":
            return [float(v) for v in np.geomspace(self.start, self.stop, self.count)]
        return [float(v) for v in np.linspace(self.start, self.stop, self.count)]


class StudySpec(_Strict):
    """A study file: ``base``, ``axes``, ``trials``, ``seed`` (and optional ``name``, ``mode``)."""

    name: Name = Field("study", min_length=1, max_length=48)
    base: str | dict[str, Any] = Field(description=f"a preset name ({', '.join(PRESET_NAMES)}) or a full scenario")
    axes: list[AxisSpec] = Field(min_length=1, max_length=MAX_AXES)
    trials: WholeNumber = Field(20, ge=1, le=100_000, description="Monte Carlo trials (bounds: anomaly draws) per cell")
    seed: WholeNumber = Field(0, ge=0, le=2**63 - 1, description="study seed, shared by every cell")
    mode: Literal["monte_carlo", "bounds"] = Field("monte_carlo", description="'bounds': the Cramer-Rao bound only")


@dataclass(frozen=True)
class CellKey:
    """Where a cell sits: its flat ``index`` (C order), multi-index ``ijk`` and axis ``values``."""

    index: int
    ijk: tuple[int, ...]
    values: tuple

    def coords(self, spec: StudySpec) -> dict[str, Any]:
        return {a.path: v for a, v in zip(spec.axes, self.values)}


@dataclass(frozen=True)
class Cell(CellKey):
    """A cell and its validated ``scenario``."""

    scenario: Scenario = None


def cell_keys(grids: list[list]) -> list[CellKey]:
    """The cells of axes with these values, in C order (the last axis fastest)."""
    shape = tuple(len(g) for g in grids)
    return [CellKey(index=k, ijk=ijk, values=tuple(g[i] for g, i in zip(grids, ijk)))
            for k, ijk in enumerate(itertools.product(*(range(n) for n in shape)))]


# --- expansion and validation ---------------------------------------------------------------

def base_scenario(spec: StudySpec) -> Scenario:
    """The base scenario (a preset, or the given one), errors located at ``base``."""
    if isinstance(spec.base, str):
        try:
            return get_preset(spec.base)
        except KeyError as exc:
            raise StudyError(("base",), exc.args[0]) from None
    try:
        return Scenario.model_validate(spec.base)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        raise StudyError(("base", *err["loc"]), describe_error(err["loc"], err["msg"])[1], err["type"]) from None
    except ScenarioError as exc:
        raise StudyError(("base", *exc.loc), exc.msg, exc.type) from None


INDEX = re.compile(r"0|[1-9][0-9]*")  # a list index: ASCII digits, no leading zeros
NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # a field name or mapping key: ASCII


def parse_path(path: str, loc: tuple = ("path",)) -> list:
    """The parts of a canonical dotted path (``orbits.1.i`` -> ``["orbits", 1, "i"]``).

    A part is a list index (ASCII digits, no leading zeros) or an ASCII name; anything else
    (``orbits.01.i``, ``orbits.¹.i``, an Arabic-Indic digit, an empty part) is refused with a
    :class:`StudyError` at ``loc``, so one field has exactly one spelling."""
    parts = []
    for p in path.split("."):
        if INDEX.fullmatch(p):
            parts.append(int(p))
        elif NAME.fullmatch(p):
            parts.append(p)
        elif p.isascii() and p.isdigit():
            raise StudyError(loc, f"{path!r} is not canonical: write the index {p!r} as {str(int(p))!r} "
                             "(no leading zeros)")
        else:
            raise StudyError(loc, f"{path!r} is not a valid path: part {p!r} is neither a list index (ASCII "
                             "digits 0-9) nor a field name (ASCII letters, digits and _)")
    return parts


def with_implied_groups(base: dict, paths: list[list]) -> dict:
    """``base`` (a scenario dump) with each null group of :data:`IMPLIED_GROUPS` that an axis
    path enters filled in from the group it stands for; ``base`` itself when there is none."""
    out = base
    for group, source in IMPLIED_GROUPS.items():
        if not any(tuple(p[:len(group)]) == group and len(p) > len(group) for p in paths):
            continue
        try:
            if _lookup(out, list(group)) is not None:
                continue
            value = _lookup(out, list(source))
        except KeyError:
            continue
        out = json.loads(json.dumps(out)) if out is base else out
        _assign(out, list(group), json.loads(json.dumps(value)))
    return out


def _lookup(tree, parts: list):
    for p in parts:
        if isinstance(tree, list) and isinstance(p, int) and 0 <= p < len(tree):
            tree = tree[p]
        elif isinstance(tree, dict) and str(p) in tree:
            tree = tree[str(p)]
        else:
            raise KeyError(p)
    return tree


def _assign(tree, parts: list, value) -> None:
    parent = _lookup(tree, parts[:-1])
    last = parts[-1]
    parent[last if isinstance(parent, list) else str(last)] = value


def _normalised(base: dict, parts: list, value):
    """``value`` as the scenario stores it at ``parts`` (``90`` -> ``90.0`` for a float field,
    ``20.0`` -> ``20`` for a whole number, ``"90"`` -> ``90.0``, ``1`` -> ``True`` for a flag);
    ``value`` itself if the scenario refuses it (the cell's own 422 then names it)."""
    payload = json.loads(json.dumps(base))
    _assign(payload, parts, value)
    try:
        return _lookup(Scenario.model_validate(payload).model_dump(mode="json"), parts)
    except (ValidationError, ScenarioError, KeyError):
        return value


def axis_values(spec: StudySpec, base: dict) -> list[list]:
    """Each axis' values, checked against the base scenario: the path is canonical, exists, is a
    leaf and is given once; the values are normalised to the field's type (a whole-number range
    is rounded) and none repeats after that (``[90, 90.0]``, ``[true, 1]``, ``["90", 90]``)."""
    out = []
    seen: dict[tuple, int] = {}
    for k, axis in enumerate(spec.axes):
        parts = parse_path(axis.path, ("axes", k, "path"))
        if tuple(parts) in seen:
            raise StudyError(("axes", k, "path"), f"axis {axis.path!r} is given twice (axes {seen[tuple(parts)]} "
                             f"and {k})")
        seen[tuple(parts)] = k
        if parts[0] in FORBIDDEN_PATHS:
            raise StudyError(("axes", k, "path"), f"{axis.path!r} cannot be an axis: every cell shares the study's "
                             "trials, seed and name (common random numbers)")
        try:
            current = _lookup(base, parts)
        except KeyError as exc:
            raise StudyError(("axes", k, "path"), f"the base scenario has no field {axis.path!r} "
                             f"(no {exc.args[0]!r} there)") from None
        if isinstance(current, (dict, list)):
            raise StudyError(("axes", k, "path"), f"{axis.path!r} is a group of fields, not one value; "
                             "name a field inside it")
        values = axis.grid()
        if isinstance(current, int) and not isinstance(current, bool) and axis.values is None:
            values = [int(round(v)) for v in values]
            if len(set(values)) != len(values):
                raise StudyError(("axes", k, "count"), f"{axis.path!r} takes whole numbers and the range gives "
                                 f"repeated values {values}; use fewer values or a wider range")
        out.append(_distinct(axis, k, [_normalised(base, parts, v) for v in values], values))
    return out


def _distinct(axis: AxisSpec, k: int, normal: list, given: list) -> list:
    """``normal`` if no two values are the same after normalising, else a StudyError at ``axes.k.values``."""
    first: dict[str, int] = {}
    for i, v in enumerate(normal):
        key = json.dumps(v)  # as the scenario stores it: 90.0 and 90 are one value once normalised
        if key in first:
            j = first[key]
            raise StudyError(("axes", k, "values"), f"axis {axis.path!r} repeats a value: {given[j]!r} and "
                             f"{given[i]!r} (values {j} and {i}) are both {v!r} for this field")
        first[key] = i
    return normal


def _cell_error(spec: StudySpec, index: int, values: tuple, loc: tuple, msg: str, type: str) -> StudyError:
    coords = ", ".join(f"{a.path} = {v}" for a, v in zip(spec.axes, values))
    field = ".".join(map(str, loc)) or "scenario"
    return StudyError(("cells", index, *loc), f"cell {index} ({coords}): {field}: {msg}", type,
                      cell={"index": index, "values": dict(zip((a.path for a in spec.axes), values))})


def expand(spec: StudySpec) -> list[Cell]:
    """Every cell of the study, validated; the first cell that fails raises :class:`StudyError`
    naming the cell, its axis values and the field."""
    base = base_scenario(spec)
    paths = [parse_path(a.path, ("axes", k, "path")) for k, a in enumerate(spec.axes)]
    base_json = with_implied_groups(base.model_dump(mode="json"), paths)
    grids = axis_values(spec, base_json)
    shape = tuple(len(g) for g in grids)
    if math.prod(shape) > MAX_CELLS:
        raise StudyError(("axes",), f"{' x '.join(map(str, shape))} = {math.prod(shape):,} cells; at most {MAX_CELLS:,}")
    cells = []
    for key in cell_keys(grids):
        index, ijk, values = key.index, key.ijk, key.values
        payload = json.loads(json.dumps(base_json))
        for parts, v in zip(paths, values):
            _assign(payload, parts, v)
        payload.update(trials=spec.trials, seed=spec.seed, name=cell_name(spec.name, index))
        try:
            scenario = Scenario.model_validate(payload)
        except ValidationError as exc:
            err = exc.errors(include_url=False)[0]
            raise _cell_error(spec, index, values, tuple(err["loc"]), describe_error(err["loc"], err["msg"])[1],
                              err["type"]) from None
        except ScenarioError as exc:
            raise _cell_error(spec, index, values, exc.loc, exc.msg, exc.type) from None
        cells.append(Cell(index=index, ijk=ijk, values=values, scenario=scenario))
    return cells


def cell_name(study_name: str, index: int) -> str:
    return f"{study_name[:48]} cell {index}"


def shape_of(spec: StudySpec, cells: list[CellKey]) -> tuple[int, ...]:
    return tuple(max(c.ijk[k] for c in cells) + 1 for k in range(len(spec.axes)))


def check_study_budget(spec: StudySpec, cells: list[Cell], *, work: int = DEFAULT_BUDGET_WORK,
                       memory_bytes: int = DEFAULT_BUDGET_MEMORY_BYTES,
                       stored_bytes: int = DEFAULT_BUDGET_STORED_BYTES) -> dict[str, int]:
    """The whole study against the compute budget: each cell's peak memory (a campaign's trial
    and aggregation, or a bounds cell's batch), and the sum over cells of work and stored
    bytes. Raises :class:`StudyError` naming the cell (its own limits) or ``trials`` (the
    totals); returns the totals."""
    total = {"work": 0, "stored_bytes": 0, "memory_bytes": 0}
    for c in cells:
        try:
            if spec.mode == "bounds":
                est = check_bound_resources(c.scenario, work=work, memory_bytes=memory_bytes)
            else:
                est = check_resources(c.scenario, work=work, memory_bytes=memory_bytes, stored_bytes=stored_bytes)
        except BudgetError as exc:
            raise _cell_error(spec, c.index, c.values, exc.loc, exc.msg, exc.type) from None
        total["work"] += est["work"]
        total["stored_bytes"] += est["stored_bytes"]
        total["memory_bytes"] = max(total["memory_bytes"], est["memory_bytes"], est.get("aggregate_memory_bytes", 0))
    n = len(cells)
    if total["work"] > work:
        raise StudyError(("trials",), f"study too large: {n:,} cells x {spec.trials:,} trials need "
                         f"{total['work']:,} hypothesis-substeps, over the budget of {work:,}", "budget_exceeded")
    if total["stored_bytes"] > stored_bytes:
        raise StudyError(("trials",), f"the study would store about {total['stored_bytes'] / 2**30:.3g} GiB "
                         f"({n:,} cells), over the limit of {stored_bytes / 2**30:.3g} GiB", "budget_exceeded")
    return total


# --- per-cell numbers -------------------------------------------------------------------------

def trial_anomalies(scenario: Scenario, trials: int, seed: int) -> np.ndarray:
    """(trials, 2) deg: the initial true anomalies trial ``i`` draws first from
    ``trial_rng(seed, i)`` (:func:`liaison.simulate.simulate`'s draw order)."""
    from liaison.simulate import draw_true_anomalies, trial_rng

    return np.stack([draw_true_anomalies(scenario, trial_rng(seed, i)) for i in range(trials)])


def cell_bounds(scenario: Scenario, trials: int, seed: int, should_stop=None) -> np.ndarray:
    """(trials, nJ) dimensionless: the trial-matched Cramer-Rao sigma of each estimated
    coefficient, along the anomalies of trials ``0..trials-1`` (:func:`liaison.crlb.trial_bound`),
    vectorised in batches of :func:`liaison.budgets.bound_batch` trials so the peak memory
    stays near ``BOUND_BATCH_B`` whatever the trial count. NaN where the Fisher matrix is
    singular. ``should_stop`` (optional callable() -> bool) is polled at every step of every
    batch; True raises ``liaison.estimate.Cancelled``."""
    from liaison.budgets import bound_batch
    from liaison.crlb import bound_from_fisher, fisher_information

    nu0 = trial_anomalies(scenario, trials, seed)
    out = np.full((trials, len(scenario.estimated)), np.nan)
    batch = bound_batch(scenario)
    for start in range(0, trials, batch):
        F = fisher_information(scenario, nu0[start:start + batch], should_stop=should_stop)
        for i, Fi in enumerate(F, start):
            cov, _ = bound_from_fisher(Fi)
            if cov is not None:
                out[i] = np.sqrt(np.clip(np.diag(cov)[12:], 0.0, None))
    return out


def _num(v) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def bounds_record(scenario: Scenario, sigma: np.ndarray) -> dict:
    """A bounds-only cell's record: the median, min and max over the trials' anomalies."""
    names = scenario.estimated
    truth = scenario.true_coefficients()
    out = {}
    for c, name in enumerate(names):
        col = sigma[:, c][np.isfinite(sigma[:, c])]
        med = float(np.median(col)) if col.size else None
        out[f"crlb_sigma_{name}"] = med
        out[f"crlb_sigma_{name}_min"] = float(col.min()) if col.size else None
        out[f"crlb_sigma_{name}_max"] = float(col.max()) if col.size else None
        out[f"crlb_sigma_{name}_rel_percent"] = (100.0 * med / abs(truth[name])) if med is not None and truth[name] else None
    return out


def campaign_record(summary: dict) -> dict:
    """A Monte Carlo cell's record from its campaign summary (:func:`liaison.metrics.aggregate`)."""
    out: dict[str, Any] = {"n_trials": summary["n_trials"]}
    for name in CRITERIA_KEPT:
        crit = summary["criteria"][name]
        key = "convergence" if name == "converged" else f"criterion_{name}"
        out[f"{key}_rate"], out[f"{key}_ci_low"], out[f"{key}_ci_high"] = crit["rate"], crit["ci_low"], crit["ci_high"]
    for c, name in enumerate(summary["J_names"]):
        eff = summary["efficiency"].get(name, {})
        out[f"efficiency_{name}"] = _num(eff.get("all"))
        out[f"crlb_sigma_{name}"] = _num(summary["crlb_sigma_J_median"][c])
        out[f"J_rmse_{name}"] = _num(summary["J_rmse_final"][c])
    out["pos_rmse_sc1_km"], out["pos_rmse_sc2_km"] = (_num(v) for v in summary["pos_rmse_final_km"])
    out["refinements_mean"] = _num(summary["refinements_mean"])
    out["anees"] = _num(summary["nees_mean"])
    return out


# --- the results Dataset ------------------------------------------------------------------------

UNITS = {  # CF units of the record's fields; anything else is dimensionless ("1")
    "pos_rmse_sc1_km": "km", "pos_rmse_sc2_km": "km", "wall_time_s": "s", "refinements_mean": "1",
}
LONG_NAMES = {
    "convergence_rate": "fraction of trials converged (the protocol's headline verdict)",
    "convergence_ci_low": "lower end of the 95 % Wilson interval of convergence_rate",
    "convergence_ci_high": "upper end of the 95 % Wilson interval of convergence_rate",
    "pos_rmse_sc1_km": "final position RMSE of spacecraft 1 (converged trials)",
    "pos_rmse_sc2_km": "final position RMSE of spacecraft 2 (converged trials)",
    "refinements_mean": "mean number of grid refinements per trial",
    "anees": "average NEES of the fused state over steps 1..K (converged trials; 12 for a consistent filter)",
    "wall_time_s": "wall time of the cell's campaign",
    "n_trials": "trials in the cell",
}


def _long_name(key: str) -> str:
    if key in LONG_NAMES:
        return LONG_NAMES[key]
    for prefix, text in (("efficiency_", "RMS over all trials of the J error in trial-matched Cramer-Rao sigmas (1 = efficient): "),
                         ("crlb_sigma_", "median trial-matched Cramer-Rao sigma: "), ("J_rmse_", "final RMSE over all trials: "),
                         ("criterion_", "protocol criterion: ")):
        if key.startswith(prefix):
            return text + key.removeprefix(prefix)
    return key


def axis_units(path: str) -> str:
    """A CF-style unit for an axis path, from the scenario field's description ("1" if none)."""
    parts = path.split(".")
    known = {"i": "degree", "raan": "degree", "argp": "degree", "true_anomaly": "degree", "a": "km",
             "range_variance": "km2", "range_rate_variance": "km2 s-2", "position_variance": "km2",
             "velocity_variance": "km2 s-2", "spectral_density": "km2 s-3", "psi_threshold": "percent",
             "mu": "km3 s-2", "radius": "km", "duration_periods": "1", "range_bias": "km"}
    return known.get(parts[-1], "1")


def dim_name(path: str) -> str:
    """A NetCDF-safe dimension name for an axis path (``orbits.1.i`` -> ``orbits_1_i``)."""
    return path.replace(".", "_")


def study_dataset(spec: StudySpec, cells: list[CellKey], records: dict[int, dict],
                  extra: dict[int, dict] | None = None) -> xr.Dataset:
    """The study as one Dataset: one dimension per axis (coordinate = the axis values,
    with ``units`` and the dotted ``path``), one variable per record field (NaN where a
    cell has no value yet), ``job_id`` (-1 where none) and the spec JSON in ``attrs``.

    records : {cell index: record} (:func:`campaign_record` / :func:`bounds_record`, plus
    ``wall_time_s``);  extra : {cell index: {"job_id": int, "status": str}} (service)
    """
    import xarray as xr  # imported here: xarray (and pandas) add ~0.8 s to importing the service

    from liaison import __version__

    shape = shape_of(spec, cells)
    dims = tuple(dim_name(a.path) for a in spec.axes)
    keys = sorted({k for r in records.values() for k, v in r.items() if isinstance(v, (int, float)) or v is None})
    data = {}
    for key in keys:
        arr = np.full(shape, np.nan)
        for c in cells:
            v = records.get(c.index, {}).get(key)
            if v is not None:
                arr[c.ijk] = float(v)
        data[key] = xr.Variable(dims, arr, attrs={"units": UNITS.get(key, "1"), "long_name": _long_name(key)})
    job_ids = np.full(shape, -1, np.int64)
    status = np.full(shape, "queued" if extra else "succeeded", dtype=object)
    for c in cells:
        info = (extra or {}).get(c.index, {})
        if info.get("job_id") is not None:
            job_ids[c.ijk] = int(info["job_id"])
        if info.get("status"):
            status[c.ijk] = info["status"]
        elif c.index not in records:
            status[c.ijk] = "queued"
    data["job_id"] = xr.Variable(dims, job_ids, attrs={"units": "1", "long_name": "the cell's campaign job (-1: none)"})
    data["status"] = xr.Variable(dims, status.astype(str), attrs={"units": "1", "long_name": "the cell's status"})
    coords = {}
    for k, (axis, dim) in enumerate(zip(spec.axes, dims)):
        by_index = {c.ijk[k]: c.values[k] for c in cells}
        values = [by_index[i] for i in range(len(by_index))]
        arr = np.array(values) if not any(v is None for v in values) else np.array([str(v) for v in values])
        coords[dim] = xr.Variable((dim,), arr, attrs={"units": axis_units(axis.path), "long_name": axis.path,
                                                      "path": axis.path})
    attrs = {"title": f"liaison design study: {spec.name}", "Conventions": "CF-1.8", "source": f"liaison {__version__}",
             "engine_version": __version__, "study_mode": spec.mode,  # not "mode": SciPy's writer owns that name
             "seed": int(spec.seed), "trials": int(spec.trials),
             "study_json": spec.model_dump_json(), "axes": json.dumps([a.path for a in spec.axes])}
    return xr.Dataset(data_vars=data, coords=coords, attrs=attrs)


def records_json(spec: StudySpec, cells: list[CellKey], records: dict[int, dict],
                 extra: dict[int, dict] | None = None) -> list[dict]:
    """One JSON record per cell: ``cell``, ``index`` (multi-index), ``values`` (axis path -> value)
    and the record's fields (None where not computed yet)."""
    out = []
    for c in cells:
        rec = {"cell": c.index, "index": list(c.ijk), "values": c.coords(spec), **(extra or {}).get(c.index, {})}
        rec.update(records.get(c.index, {}))
        out.append(rec)
    return out


def load_study(payload: dict) -> StudySpec:
    """Validate a study file's JSON (pydantic errors propagate with their ``loc``)."""
    return StudySpec.model_validate(payload)
