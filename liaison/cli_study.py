"""``liaison study FILE.json --out study.nc``: a design study on this machine.

The file holds ``base`` (a preset name or a full scenario), ``axes``, ``trials`` and
``seed`` (and optionally ``name`` and ``mode``: ``monte_carlo`` or ``bounds``); see
:mod:`liaison.study`. Every cell is validated, and the whole study checked against the
budget, before anything runs. One line per cell reports its progress.
"""

from __future__ import annotations

import json
import os
import sys
import time

from liaison.io import InputError


def refuse_overwriting_input(outputs, inputs) -> None:
    """A command never overwrites its own input: raise InputError, before any work is done,
    when an output path names one of the input files. (Every command's, not only the study's:
    it lives here because liaison.cli imports this module, and not the other way round.)

    outputs : output paths (None skipped), or (label, path) pairs for a file written beside one
    inputs : (what, path) pairs, e.g. ("scenario", "my.json")
    """
    for item in outputs:
        label, out = item if isinstance(item, tuple) else (f"--out {item}", item)
        for what, path in inputs:
            if not out or not path:
                continue
            same = os.path.realpath(out) == os.path.realpath(path)
            if not same and os.path.exists(out) and os.path.exists(path):
                same = os.path.samefile(out, path)
            if same:
                raise InputError(f"{label}: that is the {what} file this command reads; writing it would "
                                 "overwrite the command's own input (choose another name)")


def add_parser(sub) -> None:
    st = sub.add_parser("study", help="run a design study: a scenario swept over one or more axes",
                        description="Run every cell of a study (the Cartesian product of its axes): the trial-matched "
                                    "Cramer-Rao bound and, unless mode is 'bounds', a Monte Carlo campaign per cell, "
                                    "all cells on the study's seed (common random numbers).")
    st.add_argument("study", metavar="FILE.json", help="study file: base, axes, trials, seed (name, mode optional)")
    st.add_argument("--out", metavar="FILE.nc|FILE.json", action="append", default=[],
                    help="write the study Dataset (.nc, one dimension per axis, with units) or the per-cell "
                         "records (.json); repeat for both")
    st.add_argument("--workers", type=int, default=1, help="worker processes per cell's campaign (default 1)")
    st.add_argument("--bounds-only", action="store_true", help="compute only the bounds (same as mode 'bounds')")
    st.add_argument("--quiet", action="store_true", help="no per-cell lines")
    st.set_defaults(func=cmd_study)


def load_study_file(path: str):
    from pydantic import ValidationError

    from liaison.study import StudyError, load_study

    try:
        with open(path, encoding="utf-8") as f:
            payload = json.load(f)
    except FileNotFoundError:
        raise InputError(f"study file {path} not found") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None
    try:
        return load_study(payload)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        raise StudyError(tuple(err["loc"]), str(err["msg"]).removeprefix("Value error, "), err["type"]) from None


def run_cells(spec, cells, workers: int = 1, on_cell=None) -> dict[int, dict]:
    """{cell index: record} of every cell, run here; ``on_cell(done, total, cell, record)``."""
    from liaison.montecarlo import run_monte_carlo
    from liaison.study import bounds_record, campaign_record, cell_bounds

    records = {}
    for done, cell in enumerate(cells, 1):
        t0 = time.perf_counter()
        if spec.mode == "bounds":
            record = bounds_record(cell.scenario, cell_bounds(cell.scenario, spec.trials, spec.seed))
        else:
            mc = run_monte_carlo(cell.scenario, workers=workers)
            record = campaign_record(mc.results["summary"])
        record["wall_time_s"] = time.perf_counter() - t0
        records[cell.index] = record
        if on_cell is not None:
            on_cell(done, len(cells), cell, record)
    return records


def _line(spec, done, total, cell, record) -> str:
    coords = ", ".join(f"{a.path}={v:.4g}" if isinstance(v, float) else f"{a.path}={v}"
                       for a, v in zip(spec.axes, cell.values))
    name = cell.scenario.estimated[0]
    parts = [f"[{done}/{total}] cell {cell.index} ({coords})"]
    if "convergence_rate" in record:
        parts.append(f"converged {record['convergence_rate']:.0%} "
                     f"[{record['convergence_ci_low']:.0%}, {record['convergence_ci_high']:.0%}]")
        eff = record.get(f"efficiency_{name}")
        parts.append(f"efficiency {name} {eff:.3g}" if eff is not None else f"efficiency {name} -")
    sigma = record.get(f"crlb_sigma_{name}")
    parts.append(f"CRLB sigma {name} {sigma:.3g}" if sigma is not None else f"CRLB sigma {name} -")
    parts.append(f"{record['wall_time_s']:.1f} s")
    return ", ".join(parts)


def cmd_study(args) -> int:
    from liaison.dataset import to_netcdf
    from liaison.study import check_study_budget, expand, records_json, study_dataset

    spec = load_study_file(args.study)
    if args.bounds_only:
        spec = spec.model_copy(update={"mode": "bounds"})
    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    for out in args.out:
        if not out.endswith((".nc", ".json")):
            raise InputError(f"--out {out}: the name must end in .nc (Dataset) or .json (records)")
    refuse_overwriting_input(args.out, [("study", args.study)])
    cells = expand(spec)
    check_study_budget(spec, cells)
    shape = " x ".join(str(len({c.values[k] for c in cells})) for k in range(len(spec.axes)))
    print(f"study {spec.name}: {len(cells)} cells ({shape}), {spec.trials} {'draws' if spec.mode == 'bounds' else 'trials'}"
          f" per cell, seed {spec.seed}, mode {spec.mode}", file=sys.stderr)
    t0 = time.perf_counter()
    on_cell = None if args.quiet else (lambda *a: print(_line(spec, *a), file=sys.stderr, flush=True))
    records = run_cells(spec, cells, workers=args.workers, on_cell=on_cell)
    elapsed = time.perf_counter() - t0
    print(f"{len(cells)} cells in {elapsed:.1f} s ({60 * len(cells) / elapsed:.1f} cells per minute)")
    for out in args.out:
        if out.endswith(".nc"):
            to_netcdf(study_dataset(spec, cells, records), out)
            print(f"study Dataset written to {out} (open with xarray.open_dataset)")
        else:
            with open(out, "w", encoding="utf-8") as f:
                json.dump({"study": spec.model_dump(mode="json"), "cells": records_json(spec, cells, records)}, f,
                          indent=1, allow_nan=False)
            print(f"study records written to {out}")
    return 0
