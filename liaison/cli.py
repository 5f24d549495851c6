"""The ``liaison`` command line: run, presets, estimate, simulate, crlb, bench, serve, worker, study.

Every error a user can cause (bad scenario field, unreadable file, job over budget)
is printed as a plain message with exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from pydantic import ValidationError

from liaison import __version__
from liaison.io import InputError, load_scenario, read_measurements_csv, write_json, write_measurements_csv
from liaison.cli_study import refuse_overwriting_input  # (beside the study command, so no import circle)
from liaison.budgets import DEFAULT_BUDGET_HYPOTHESIS_STEPS, BudgetError, check_budget
from liaison.errors import format_validation_error
from liaison.catalog import PRESET_NAMES


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except ValidationError as exc:
        print(f"error: invalid scenario\n{format_validation_error(exc)}", file=sys.stderr)
    except (InputError, BudgetError, KeyError, ValueError, OSError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"error: {msg}", file=sys.stderr)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 2


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="liaison", description="LiAISON MMAE-UKF navigation and gravity estimation.")
    p.add_argument("--version", action="version", version=f"liaison {__version__}")
    sub = p.add_subparsers(title="commands", metavar="COMMAND")

    run = sub.add_parser("run", help="run a Monte Carlo study of a preset or scenario file",
                         description="Run N trials of a scenario, print a summary table (km, km/s), optionally save "
                                     "the results JSON and/or the campaign NetCDF.")
    run.add_argument("scenario", metavar="PRESET_OR_FILE.json", help=f"a preset ({', '.join(PRESET_NAMES)}) or a scenario JSON file")
    run.add_argument("--trials", type=int, help="number of trials (default: the scenario's)")
    run.add_argument("--seed", type=int, help="campaign seed (default: the scenario's)")
    run.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    run.add_argument("--out", metavar="FILE.json|FILE.nc", action="append", default=[],
                     help="write the results JSON (.json) or the campaign NetCDF (.nc, xarray Dataset with units); "
                          "repeat for both")
    run.add_argument("--budget", type=int, default=DEFAULT_BUDGET_HYPOTHESIS_STEPS,
                     help="refuse jobs above this many trials x hypotheses x steps")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)

    pr = sub.add_parser("presets", help="list presets, or print one as JSON",
                        description="Without NAME, list the presets as a table. With NAME, print it as a scenario "
                                    "JSON to edit (floats rounded to 15 significant digits).")
    pr.add_argument("name", nargs="?", help="preset name")
    pr.add_argument("--json", action="store_true", help="the list as JSON")
    pr.set_defaults(func=cmd_presets)

    est = sub.add_parser("estimate", help="run the filter bank on your own measurements",
                         description="Run the MMAE-UKF bank on a CSV of t,range,range_rate (s, km, km/s). "
                                     "x0 comes from the scenario's orbits (fixed true anomalies needed) "
                                     "or from --initial FILE.json {\"x0\": [12], \"P0\": [[12x12]], \"t0\": 0}.")
    est.add_argument("scenario", metavar="PRESET_OR_FILE.json", help="a preset name or a scenario JSON file")
    est.add_argument("--measurements", required=True, metavar="FILE.csv", help="t,range,range_rate (s, km, km/s)")
    est.add_argument("--initial", metavar="FILE.json", help="initial state x0 (12), optional P0 (12x12) and t0 (s)")
    est.add_argument("--out", metavar="ESTIMATE.json", help="write the per-step history here")
    est.add_argument("--json", action="store_true", help="print the final estimate as JSON")
    est.set_defaults(func=cmd_estimate)

    sim = sub.add_parser("simulate", help="write one simulated trial's measurements as CSV",
                         description="Simulate one trial of a scenario (--trial, --seed) and write its measurements "
                                     "to FILE.csv (t,range,range_rate in s, km, km/s) and, beside it as "
                                     "FILE.truth.json, the initial estimate x0/P0/t0, the true states and J "
                                     "(the initial-state file that `liaison estimate` reads).")
    sim.add_argument("scenario", metavar="PRESET_OR_FILE.json", help="a preset name or a scenario JSON file")
    sim.add_argument("--trial", type=int, default=0, help="trial index (default 0)")
    sim.add_argument("--seed", type=int, help="campaign seed (default: the scenario's)")
    sim.add_argument("--out", required=True, metavar="FILE.csv", help="measurements CSV to write")
    sim.set_defaults(func=cmd_simulate)

    cr = sub.add_parser("crlb", help="Cramer-Rao bound on J (observability diagnostic)",
                        description="Batch Fisher information of range and range-rate along the true trajectory, "
                                    "with the P0 prior; the bound over random initial anomalies.")
    cr.add_argument("scenario", metavar="PRESET_OR_FILE.json", help="a preset name or a scenario JSON file")
    cr.add_argument("--samples", type=int, default=8, help="initial-anomaly draws (default 8)")
    cr.add_argument("--seed", type=int, default=0, help="seed of the anomaly draws (default 0)")
    cr.add_argument("--json", action="store_true", help="print JSON instead of the table")
    cr.set_defaults(func=cmd_crlb)

    be = sub.add_parser("bench", help="benchmark the bank (a table; --json for one JSON object)",
                        description="Time full trials of a preset (default vesta-j2 at the paper's settings).")
    be.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    be.add_argument("--preset", default="vesta-j2", choices=PRESET_NAMES, help="preset to time (default vesta-j2)")
    be.add_argument("--trials", type=int, default=2, help="timed trials (default 2; the median is reported)")
    be.add_argument("--reference", action="store_true", help="also time the FilterPy reference (needs filterpy)")
    be.set_defaults(func=cmd_bench)

    se = sub.add_parser("serve", help="start the API, dashboard and local workers",
                        description="Apply migrations, then serve the API and dashboard with N local worker processes.")
    se.add_argument("--host", default="127.0.0.1", help="interface to listen on (default 127.0.0.1)")
    se.add_argument("--port", type=int, default=os.environ.get("LIAISON_PORT", 8000),
                    help="TCP port (default $LIAISON_PORT or 8000)")
    se.add_argument("--data-dir", default=None, help="data directory (default $LIAISON_DATA_DIR or ./data)")
    se.add_argument("--workers", type=int, default=None, help="local worker processes (default: CPU count; 0 = API only)")
    se.add_argument("--demo", action="store_true",
                    help="on an empty database, queue the default study (vesta-j2, 20 trials) to watch live")
    se.set_defaults(func=cmd_serve)

    wo = sub.add_parser("worker", help="run one standalone worker against a data directory",
                        description="Claim and run queued trials from the service database until stopped.")
    wo.add_argument("--data-dir", default=None, help="data directory (default $LIAISON_DATA_DIR or ./data)")
    wo.set_defaults(func=cmd_worker)

    from liaison import cli_study

    cli_study.add_parser(sub)
    return p


def _with_overrides(scenario, trials=None, seed=None):
    update = {k: v for k, v in (("trials", trials), ("seed", seed)) if v is not None}
    return scenario.model_validate({**scenario.model_dump(), **update}) if update else scenario


def cmd_run(args) -> int:
    scenario = _with_overrides(load_scenario(args.scenario), args.trials, args.seed)
    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    check_budget(scenario, budget=args.budget)
    for out in args.out:
        if not out.endswith((".json", ".nc")):
            raise InputError(f"--out {out}: the name must end in .json (results JSON) or .nc (NetCDF)")
        _check_writable(out)
    refuse_overwriting_input(args.out, [("scenario", args.scenario)])
    from liaison.api import Campaign
    from liaison.montecarlo import run_monte_carlo

    bar = None if args.quiet else _ProgressBar(scenario.trials)
    t0 = time.perf_counter()
    mc = run_monte_carlo(scenario, workers=args.workers,
                         on_trial=None if bar is None else (lambda done, total, tr: bar.update(done, tr)))
    if bar:
        bar.close()
    elapsed = time.perf_counter() - t0
    results = mc.results
    results["summary"]["elapsed_s"] = elapsed
    print(summary_table(results, elapsed))
    campaign = Campaign(scenario=scenario, trials=mc.trials, results=results)
    for out in args.out:
        if out.endswith(".nc"):
            campaign.to_netcdf(out)
            print(f"campaign NetCDF written to {out} (open with xarray.open_dataset or liaison.open_results)")
        else:
            write_json(out, results)
            print(f"results JSON written to {out}")
    return 0


def _check_writable(path: str | None) -> None:
    """Refuse an --out path whose folder does not exist before any work is done."""
    if path and not os.path.isdir(os.path.dirname(os.path.abspath(path))):
        raise InputError(f"--out {path}: folder {os.path.dirname(os.path.abspath(path))} does not exist")


class _ProgressBar:
    """A one-line text progress bar on stderr."""

    def __init__(self, total: int):
        self.total, self.start, self.converged = total, time.perf_counter(), 0

    def update(self, done: int, tr) -> None:
        self.converged += int(tr.converged)
        width = 30
        fill = int(width * done / self.total)
        rate = (time.perf_counter() - self.start) / done
        eta = rate * (self.total - done)
        sys.stderr.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {done}/{self.total} trials, "
                         f"{self.converged} converged, {rate:.2f} s/trial, eta {eta:.0f} s ")
        sys.stderr.flush()

    def close(self) -> None:
        sys.stderr.write("\n")


# --- tables -------------------------------------------------------------------------------

def table(headers: list[str], rows: list[list], indent: str = "  ") -> str:
    """A plain-text table: text left-aligned, numbers (already formatted) right-aligned."""
    cells = [[str(c) for c in headers]] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    numeric = [all(_looks_numeric(r[i]) for r in cells[1:]) and len(cells) > 1 for i in range(len(headers))]

    def line(r):
        return indent + "  ".join(c.rjust(w) if num else c.ljust(w) for c, w, num in zip(r, widths, numeric)).rstrip()

    return "\n".join([line(cells[0]), indent + "  ".join("-" * w for w in widths)] + [line(r) for r in cells[1:]])


def _looks_numeric(text: str) -> bool:
    try:
        float(text.split()[0].rstrip("%"))
        return True
    except (ValueError, IndexError):
        return text in ("-", "")


def _g(v, digits: int = 4) -> str:
    return "-" if v is None else f"{v:.{digits}g}"


def _f2(v) -> str:
    return "-" if v is None else (f"{v:.2f}" if abs(v) < 1e4 else f"{v:.2e}")


def _e(v, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}e}"


def _n(count: int, noun: str) -> str:
    return f"{count} {noun}{'' if count == 1 else 's'}"


def _indices(ix: list) -> str:
    return ", ".join(map(str, ix)) if ix else "none"


def self_check_lines(sc: dict | None, n_trials: int) -> list[str]:
    """The summary's self-check lines (liaison.selfcheck): how many trials the estimator flags
    from its own evidence, and why (a results file from before it: "not checked")."""
    if not sc or not sc.get("n_checked"):
        return ["self-check      not checked (results stored before the self-check existed)"]
    line = f"self-check      {sc['n_flagged']}/{sc['n_checked']} flagged"
    if sc["n_checked"] < n_trials:
        line += f" ({n_trials - sc['n_checked']} not checked)"
    if sc["flagged"]:
        line += f"  (trial indices: {_indices(sc['flagged'])})"
    out = [line]
    for i in sc["flagged"][:10]:
        rec = sc["flagged_reasons"][str(i)]
        out.append(f"  trial {i}: {rec['verdict']}: {'; '.join(rec['reasons'])}")
    if len(sc["flagged"]) > 10:
        out.append(f"  ... {len(sc['flagged']) - 10} more in the results file")
    return out


def repair_lines(rep: dict | None) -> list[str]:
    """The summary's repair line (``estimator.repair``; none with the repair off)."""
    if not rep:
        return []
    line = (f"repair          {rep['setting']}: {rep['n_adopted']}/{rep['n_tried']} flagged trials repaired"
            + (f"  (trial indices: {_indices(rep['adopted'])})" if rep["adopted"] else ""))
    outcomes = ", ".join(f"{k} {v}" for k, v in sorted(rep["outcomes"].items(), key=lambda kv: str(kv[0])))
    return [line] + ([f"  outcomes: {outcomes}"] if outcomes else [])


def summary_table(results: dict, elapsed: float | None = None) -> str:
    """The ``liaison run`` summary: km and km/s (as the JSON and the dashboard)."""
    s = results["summary"]
    took = f", {elapsed:.1f} s" if elapsed is not None else ""
    lines = [
        f"scenario        {results['scenario']['name']}  (seed {results['seed']}, {s['n_trials']} trials{took})",
        f"converged       {s['n_converged']}/{s['n_trials']} = {100 * s['convergence_rate']:.1f} %",
        f"outliers        {len(s['outliers'])}" + (f"  (trial indices: {_indices(s['outliers'])})" if s["outliers"] else ""),
    ]
    for i in s["outliers"][:10]:
        reason = s.get("outlier_reasons", {}).get(str(i))
        if reason:
            lines.append(f"  trial {i}: {reason}")
    if len(s["outliers"]) > 10:
        lines.append(f"  ... {len(s['outliers']) - 10} more in the results file")
    lines += self_check_lines(s.get("self_check"), s["n_trials"])
    lines += repair_lines(s.get("repair"))
    crit = s.get("criteria")
    if isinstance(crit, dict) and crit:
        lines += ["", "criteria (pass rate, 95 % Wilson interval, failing trials by index)"]
        lines.append(table(["criterion", "pass rate", "95 % interval", "failing trials"],
                           [[name, f"{100 * c['rate']:.1f} %", f"{100 * c['ci_low']:.1f}-{100 * c['ci_high']:.1f} %",
                             _indices(c.get("outliers", []))] for name, c in crit.items()], indent=""))
    bounds = s.get("crlb_sigma_J_median") or s.get("crlb_sigma_J") or [None] * len(s["J_names"])
    lines += ["", "final estimates (over all trials; CRLB: 1 sigma, median of the trial-matched bounds)"]
    lines.append(table(["coefficient", "true", "mean estimate", "std over trials", "mean |error|", "CRLB (1 sigma)"],
                       [[name, f"{s['J_true'][c]:.6e}", f"{s['J_final_mean'][c]:.6e}", f"{s['J_final_std'][c]:.2e}",
                         f"{100 * s['J_rel_error_final_mean'][c]:.3f} %", _e(bounds[c])]
                        for c, name in enumerate(s["J_names"])], indent=""))
    eff = s.get("efficiency")
    if isinstance(eff, dict) and eff:
        lines += ["", "efficiency sqrt(mean z^2), z = (J_final - J_true) / trial-matched CRLB sigma (1 = efficient)"]
        lines.append(table(["coefficient", "all trials", "converged", "without catastrophic", "catastrophic (|z|>10)"],
                           [[n, _f2(e.get("all")), _f2(e.get("converged")), _f2(e.get("without_catastrophic")),
                             str(e.get("catastrophic", "-"))] for n, e in eff.items()], indent=""))
    stats = s.get("statistics")
    if isinstance(stats, dict) and stats:
        lines += ["", "final state RMSE and mean NEES / NIS per set of trials (km, km/s; NEES 12 dof, NIS 2 dof)"]
        rows = []
        for name, st in stats.items():
            if st is None:
                rows.append([name, "0"] + ["-"] * 6)
                continue
            rows.append([name, str(st["n"])] + [f"{v:.3e}" for v in st["pos_rmse_final_km"]]
                        + [f"{v:.3e}" for v in st["vel_rmse_final_km_s"]] + [_g(st["anees"], 4), _g(st["anis"], 3)])
        lines.append(table(["trials", "n", "pos S/C1 km", "pos S/C2 km", "vel S/C1 km/s", "vel S/C2 km/s",
                            "mean NEES", "mean NIS"], rows, indent=""))
    else:
        over = results.get("metrics", {}).get("statistics_over", "converged")
        lines += ["", f"final state RMSE ({over})", table(["", "S/C1", "S/C2"], [
            ["position", f"{s['pos_rmse_final_km'][0]:.3e} km", f"{s['pos_rmse_final_km'][1]:.3e} km"],
            ["velocity", f"{s['vel_rmse_final_km_s'][0]:.3e} km/s", f"{s['vel_rmse_final_km_s'][1]:.3e} km/s"]],
            indent="")]
        lines.append(f"mean NEES       {s['nees_mean']:.2f} (12 dof)   mean NIS {s['nis_mean']:.2f} (2 dof)")
    lines.append(f"refinements     {s['refinements_mean']:.2f} per trial")
    handed = [t["handover_step"] for t in results.get("trials", []) if t.get("handover_step") is not None]
    if handed:
        lines.append(f"hand-over       {len(handed)}/{s['n_trials']} trials to the augmented-state filter "
                     f"(median step {int(np.median(handed))})")
    gated = s.get("gated_trials")
    lines.append(f"repairs         {s['repairs_total']}   gated steps {s.get('gated_steps_total', 0)}"
                 + (f" (trial indices: {_indices(gated)})" if gated else ""))
    return "\n".join(lines)


def _round_floats(obj, digits: int = 15):
    """Floats to ``digits`` significant digits (3 * 0.2**2 prints as 0.12, not 0.12000000000000002)."""
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}")
    if isinstance(obj, dict):
        return {k: _round_floats(v, digits) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_round_floats(v, digits) for v in obj]
    return obj


def _terminal_columns() -> int:
    """The terminal's width in characters (100 when not a terminal, as in a pipe or a file)."""
    import shutil

    return shutil.get_terminal_size((100, 24)).columns


def _clip(text: str, width: int) -> str:
    """``text`` cut at a word boundary to at most ``width`` characters, with an ellipsis if cut."""
    if len(text) <= width:
        return text
    cut = text[:width - 1].rsplit(" ", 1)[0].rstrip(" ,;:")
    return cut + "\u2026"


def cmd_presets(args) -> int:
    from liaison.catalog import get_preset

    if args.name:
        print(json.dumps(_round_floats(get_preset(args.name).model_dump(mode="json")), indent=2))
        return 0
    rows = []
    for name in PRESET_NAMES:
        s = get_preset(name)
        rows.append({"name": name, "body": s.body.name, "estimated": s.estimated, "hypotheses": s.hypothesis_count,
                     "steps": s.steps, "step_s": s.dt, "trials": s.trials, "description": s.description})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    header = ["preset", "body", "estimates", "hypotheses", "steps", "step (s)", "trials", "description"]
    cells = [[r["name"], r["body"], ", ".join(r["estimated"]), r["hypotheses"], r["steps"], f"{r['step_s']:.0f}",
              r["trials"]] for r in rows]
    room = _terminal_columns() - sum(2 + max(len(str(v)) for v in col) for col in zip(header, *cells))
    print(table(header, [c + [_clip(r["description"], max(24, room))] for c, r in zip(cells, rows)], indent=""))
    print("\n`liaison presets NAME > my.json` writes one as a scenario file to edit;\n"
          "its whole description is there, and in `liaison presets --json`.")
    return 0


def _read_initial(path: str) -> dict:
    try:
        init = json.loads(open(path).read())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc.msg})") from None
    if not isinstance(init, dict) or "x0" not in init:
        raise InputError(f"{path}: needs an 'x0' list of 12 numbers")
    return init


def _initial_from(args, scenario, init: dict | None):
    from liaison.simulate import initial_covariance, initial_true_state

    P0, t0 = initial_covariance(scenario), 0.0
    if init is not None:
        x0 = _array(init["x0"], (12,), f"{args.initial}: x0")
        P0 = _array(init["P0"], (12, 12), f"{args.initial}: P0") if "P0" in init else P0
        t0 = float(init.get("t0", 0.0))
    else:
        if any(o.true_anomaly is None for o in scenario.orbits):
            raise InputError("orbits.*.true_anomaly: set fixed true anomalies in the scenario, or give --initial FILE.json")
        x0 = initial_true_state(scenario, [o.true_anomaly for o in scenario.orbits])
    return x0, P0, t0


def _array(value, shape, what: str) -> np.ndarray:
    try:
        a = np.asarray(value, float)
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected numbers") from None
    if a.shape != shape:
        raise InputError(f"{what}: expected shape {shape}, got {a.shape}")
    return a


def estimate_report(res, truth: dict | None, window_fraction: float = 0.2) -> dict:
    """JSON-ready final estimate of ``liaison estimate``; truth (``J_true``, ``x_true``) when known.
    ``self_check`` is :func:`liaison.selfcheck.self_check` (no truth), over the scenario's steady window."""
    from liaison.selfcheck import self_check

    sig = np.sqrt(np.diagonal(res.P[-1]))
    out = {"measurements": int(res.t.size - 1), "t_final_s": float(res.t[-1]), "refinements": len(res.refine_steps),
           "refine_steps": list(res.refine_steps), "gated_steps": list(res.gated_steps), "repairs": int(res.repairs),
           "handover_step": getattr(res, "handover_step", None),
           "stages": {k: {"J": [float(v) for v in st["J"]], "sigma_J": [float(v) for v in st["sigma_J"]]}
                      for k, st in res.stages.items()},
           "sigma_kind": "1 sigma", "coefficients": [],
           "self_check": self_check(res, window_fraction).to_json(),
           **({"repair": res.repair} if getattr(res, "repair", None) is not None else {})}
    J_true = (truth or {}).get("J_true") or {}
    for c, name in enumerate(res.J_names):
        item = {"name": name, "estimate": float(res.J_final[c]), "sigma": float(res.sigma_J_final[c])}
        if name in J_true:
            err = item["estimate"] - float(J_true[name])
            item.update(true=float(J_true[name]), error=err, error_over_sigma=err / item["sigma"] if item["sigma"] > 0 else None)
        out["coefficients"].append(item)
    out["position_sigma_km"] = [float(np.linalg.norm(sig[0:3])), float(np.linalg.norm(sig[6:9]))]
    out["velocity_sigma_km_s"] = [float(np.linalg.norm(sig[3:6])), float(np.linalg.norm(sig[9:12]))]
    x_true = (truth or {}).get("x_true")
    if x_true is not None and np.shape(x_true) == res.x.shape:
        e = res.x[-1] - np.asarray(x_true, float)[-1]
        out["position_error_km"] = [float(np.linalg.norm(e[0:3])), float(np.linalg.norm(e[6:9]))]
        out["velocity_error_km_s"] = [float(np.linalg.norm(e[3:6])), float(np.linalg.norm(e[9:12]))]
    return out


def _estimate_text(r: dict) -> str:
    lines = [f"{r['measurements']} measurements up to t = {r['t_final_s']:.6g} s; {_n(r['refinements'], 'grid refinement')}, "
             f"{_n(len(r['gated_steps']), 'gated step')}, {_n(r['repairs'], 'covariance repair')}"
             + ("" if r.get("handover_step") is None else f"; hand-over to the augmented-state filter after step "
                                                          f"{r['handover_step']}"), ""]
    known = any("true" in c for c in r["coefficients"])
    headers = ["coefficient", "estimate", "1 sigma"] + (["true", "error", "error / sigma"] if known else [])
    rows = []
    for c in r["coefficients"]:
        row = [c["name"], f"{c['estimate']:.6e}", f"{c['sigma']:.2e}"]
        if known:
            row += [f"{c['true']:.6e}", f"{c['error']:+.2e}", _g(c["error_over_sigma"], 3)] if "true" in c else ["-"] * 3
        rows.append(row)
    lines.append(table(headers, rows, indent=""))
    lines.append("(the pipeline's answer, 1 sigma: the batch smoother's inverse information when it ran, else the "
                 "augmented filter's J standard deviation after a hand-over, else the bank's weighted spread)")
    sc = r.get("self_check")
    if sc:
        lines.append(f"self-check: {sc['verdict']}" + (f" ({'; '.join(sc['reasons'])}); checked 1 sigma "
                                                       + ", ".join(_e(v) for v in sc["sigma_J_checked"])
                                                       if sc["verdict"] != "ok" else ""))
    rep = r.get("repair")
    if rep and rep.get("tried"):
        lines.append(f"repair: {rep['outcome']}" + (f", by {rep['repaired_by']}: the answer above is the repaired fit"
                                                   if rep.get("adopted") else ": the answer stands with its verdict"))
    state_rows = [["position 1 sigma (rss)", f"{r['position_sigma_km'][0]:.3e} km", f"{r['position_sigma_km'][1]:.3e} km"],
                  ["velocity 1 sigma (rss)", f"{r['velocity_sigma_km_s'][0]:.3e} km/s", f"{r['velocity_sigma_km_s'][1]:.3e} km/s"]]
    if "position_error_km" in r:
        state_rows += [["position error (norm)", f"{r['position_error_km'][0]:.3e} km", f"{r['position_error_km'][1]:.3e} km"],
                       ["velocity error (norm)", f"{r['velocity_error_km_s'][0]:.3e} km/s", f"{r['velocity_error_km_s'][1]:.3e} km/s"]]
    lines += ["", table(["final state", "S/C1", "S/C2"], state_rows, indent="")]
    if not known:
        lines.append("(no truth given: --initial FILE.json with J_true, as `liaison simulate` writes, adds the errors)")
    return "\n".join(lines)


def cmd_estimate(args) -> int:
    from liaison.estimator import FilterConfig, estimate

    scenario = load_scenario(args.scenario)
    _check_writable(args.out)
    refuse_overwriting_input([args.out], [("scenario", args.scenario), ("measurements", args.measurements),
                                          ("initial", args.initial)])
    times, z = read_measurements_csv(args.measurements)
    init = _read_initial(args.initial) if args.initial else None
    x0, P0, t0 = _initial_from(args, scenario, init)
    res = estimate(times, z, x0, P0, FilterConfig.from_scenario(scenario), t0=t0)
    report = estimate_report(res, init, scenario.convergence.window_fraction)
    print(json.dumps(report, indent=2) if args.json else _estimate_text(report))
    if args.out:
        write_json(args.out, {
            "J_names": list(res.J_names), "t": res.t.tolist(), "x": res.x.tolist(),
            "P_diag": np.diagonal(res.P, axis1=1, axis2=2).tolist(), "J": res.J.tolist(),
            "sigma_J": res.sigma_J.tolist(), "nis": res.nis.tolist(),
            "psi": [float(v) if np.isfinite(v) else None for v in res.psi],  # null after the hand-over
            "refine_steps": res.refine_steps, "repairs": res.repairs, "handover_step": res.handover_step,
            "J_final": res.J_final.tolist(), "sigma_J_final": res.sigma_J_final.tolist(),
        })
        if not args.json:
            print(f"estimate written to {args.out}")
    return 0


def cmd_simulate(args) -> int:
    from liaison.simulate import simulate, trial_rng

    scenario = load_scenario(args.scenario)
    _check_writable(args.out)
    side = os.path.splitext(args.out)[0] + ".truth.json"
    refuse_overwriting_input([args.out, (f"--out {args.out} writes {side} beside it", side)],
                             [("scenario", args.scenario)])
    seed = scenario.seed if args.seed is None else args.seed
    if args.trial < 0:
        raise InputError("--trial must be >= 0")
    sim = simulate(scenario, trial_rng(seed, args.trial))
    write_measurements_csv(args.out, sim.t[1:], sim.z)
    write_json(side, {"x0": sim.x0_est.tolist(), "P0": sim.P0.tolist(), "t0": 0.0,
                      "x_true": sim.x_true.tolist(), "nu0_deg": sim.nu0_deg.tolist(),
                      "J_true": scenario.true_coefficients()})
    print(f"{sim.z.shape[0]} measurements (t, range km, range-rate km/s) of trial {args.trial}, seed {seed}, "
          f"written to {args.out}\ninitial estimate and truth in {side}")
    return 0


def cmd_crlb(args) -> int:
    from liaison.crlb import crlb_over_anomalies

    scenario = load_scenario(args.scenario)
    if args.samples < 1:
        raise InputError("--samples must be at least 1")
    out = crlb_over_anomalies(scenario, n=args.samples, seed=args.seed)
    out.pop("samples", None)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"Cramer-Rao bound (1 sigma) for {scenario.name}: {out['n']} random initial-anomaly draws "
          f"(seed {out['seed']}), {out['steps']} steps"
          + (f", {out['n_singular']} draws singular" if out["n_singular"] else ""))
    rows = []
    for c, name in enumerate(out["J_names"]):
        rel = [out[f"sigma_J_rel_percent_{k}"][c] for k in ("median", "min", "max")]
        rows.append([name, f"{out['J_true'][c]:.6e}"] + [_e(out[f"sigma_J_{k}"][c]) for k in ("median", "min", "max")]
                    + [("-" if v is None else f"{v:.3g} %") for v in rel])
    print(table(["coefficient", "true", "sigma median", "sigma min", "sigma max", "relative median", "relative min",
                 "relative max"], rows, indent=""))
    print("(sigma: 1-sigma bound on the coefficient; relative: 100 sigma / |true|)")
    return 0


BENCH_ROWS = [  # key, label, unit, format
    ("hypotheses", "hypotheses", "", "d"), ("steps", "steps", "", "d"),
    ("seconds_per_trial", "time per trial (median)", "s", ".3g"),
    ("hypothesis_steps_per_second", "throughput", "hypothesis-steps/s", ",.0f"),
    ("microseconds_per_hypothesis_step", "time per hypothesis-step", "us", ".3g"),
    ("pipeline_seconds_per_trial", "default pipeline per trial (interleaved)", "s", ".3g"),
    ("previous_pipeline_seconds_per_trial", "previous default (bank to the end) per trial", "s", ".3g"),
    ("pipeline_over_previous_time", "default / previous wall time (same run)", "x", ".3g"),
    ("peak_memory_mb", "peak memory (RSS)", "MB", ".0f"),
    ("ukf_bank_microseconds_per_hypothesis_step", "UKF bank step per hypothesis-step", "us", ".3g"),
    ("ekf_bank_microseconds_per_hypothesis_step", "EKF bank step per hypothesis-step", "us", ".3g"),
    ("ekf_over_ukf_cost", "EKF / UKF cost (same run)", "x", ".3g"),
    ("propagation_zonal_hypothesis_steps_per_second", "bank propagation, zonal field", "hypothesis-steps/s", ",.0f"),
    ("propagation_rotating_hypothesis_steps_per_second", "bank propagation, rotating C22/S22", "hypothesis-steps/s",
     ",.0f"),
    ("rotating_over_zonal_propagation_cost", "rotating / zonal propagation cost (same run)", "x", ".3g"),
    ("rkn8_max_step_error_km", "propagator error per step (RKN8)", "km", ".2e"),
    ("rk4x10_max_step_error_km", "reference RK4 x 10 error per step", "km", ".2e"),
    ("range_sigma_km", "range noise (1 sigma)", "km", ".2e"),
    ("filterpy_seconds_per_hypothesis_step", "FilterPy reference per hypothesis-step", "s", ".3g"),
    ("speedup_vs_filterpy", "speed-up over FilterPy (same run)", "x", ".0f"),
]


def bench_table(out: dict) -> str:
    rows = [[label, format(out[key], fmt), unit] for key, label, unit, fmt in BENCH_ROWS if key in out]
    text = (f"bench: preset {out['preset']}, timed trials "
            f"({', '.join(f'{t:.2f}' for t in out['trial_seconds'])} s)\n"
            + table(["measure", "value", "unit"], rows, indent=""))
    if "stage_seconds_per_trial" in out:
        stages = out["stage_seconds_per_trial"]
        total = sum(stages.values()) or 1.0
        text += "\nseconds per trial by stage:\n" + table(
            ["stage", "s", "share"], [[k, f"{v:.3f}", f"{100 * v / total:.0f} %"] for k, v in stages.items()], indent="")
    return text


def cmd_bench(args) -> int:
    from liaison.bench import run_bench

    if args.trials < 1:
        raise InputError("--trials must be at least 1")
    if args.reference:
        try:
            import filterpy  # noqa: F401
        except ImportError:
            raise InputError("--reference times FilterPy, which is not installed: pip install filterpy "
                             "(or the test extra, liaison[test])") from None
    out = run_bench(args.preset, trials=args.trials, reference=args.reference)
    print(json.dumps(out) if args.json else bench_table(out))
    return 0


def cmd_serve(args) -> int:
    if args.workers is not None and args.workers < 0:
        raise InputError("--workers must be >= 0 (0 = API only)")
    if not 1 <= args.port <= 65535:
        raise InputError(f"--port {args.port}: must be in 1-65535")
    from app.cli import serve

    return serve(host=args.host, port=args.port, data_dir=args.data_dir, workers=args.workers, demo=args.demo)


def cmd_worker(args) -> int:
    from app.cli import worker

    return worker(data_dir=args.data_dir)


if __name__ == "__main__":
    sys.exit(main())
