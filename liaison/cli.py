"""The ``liaison`` command line: run, presets, estimate, simulate, crlb, bench, serve, worker.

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
from liaison.scenario import DEFAULT_BUDGET_HYPOTHESIS_STEPS, PRESET_NAMES, BudgetError, check_budget, format_validation_error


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
                         description="Run N trials of a scenario, print a summary table, optionally save the results JSON.")
    run.add_argument("scenario", metavar="PRESET_OR_FILE.json", help=f"a preset ({', '.join(PRESET_NAMES)}) or a scenario JSON file")
    run.add_argument("--trials", type=int, help="number of trials (default: the scenario's)")
    run.add_argument("--seed", type=int, help="campaign seed (default: the scenario's)")
    run.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    run.add_argument("--out", metavar="RESULT.json", help="write the results JSON here")
    run.add_argument("--budget", type=int, default=DEFAULT_BUDGET_HYPOTHESIS_STEPS,
                     help="refuse jobs above this many trials x hypotheses x steps")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)

    pr = sub.add_parser("presets", help="list presets, or print one as JSON",
                        description="Without NAME, list the presets. With NAME, print it as a scenario JSON to edit.")
    pr.add_argument("name", nargs="?", help="preset name")
    pr.set_defaults(func=cmd_presets)

    est = sub.add_parser("estimate", help="run the filter bank on your own measurements",
                         description="Run the MMAE-UKF bank on a CSV of t,range,range_rate (s, km, km/s). "
                                     "x0 comes from the scenario's orbits (fixed true anomalies needed) "
                                     "or from --initial FILE.json {\"x0\": [12], \"P0\": [[12x12]], \"t0\": 0}.")
    est.add_argument("scenario", metavar="PRESET_OR_FILE.json")
    est.add_argument("--measurements", required=True, metavar="FILE.csv")
    est.add_argument("--initial", metavar="FILE.json", help="initial state x0 (12), optional P0 (12x12) and t0 (s)")
    est.add_argument("--out", metavar="ESTIMATE.json", help="write the per-step history here")
    est.set_defaults(func=cmd_estimate)

    sim = sub.add_parser("simulate", help="write one simulated trial's measurements as CSV",
                         description="Simulate trial INDEX of a scenario and write its measurements (t,range,range_rate) "
                                     "and, beside them, the truth and initial estimate as JSON.")
    sim.add_argument("scenario", metavar="PRESET_OR_FILE.json")
    sim.add_argument("--trial", type=int, default=0)
    sim.add_argument("--seed", type=int)
    sim.add_argument("--out", required=True, metavar="FILE.csv")
    sim.set_defaults(func=cmd_simulate)

    cr = sub.add_parser("crlb", help="Cramer-Rao bound on J (observability diagnostic)",
                        description="Batch Fisher information of range and range-rate along the true trajectory, "
                                    "with the P0 prior; the bound over random initial anomalies.")
    cr.add_argument("scenario", metavar="PRESET_OR_FILE.json")
    cr.add_argument("--samples", type=int, default=8, help="initial-anomaly draws (default 8)")
    cr.add_argument("--seed", type=int, default=0)
    cr.add_argument("--json", action="store_true", help="print JSON")
    cr.set_defaults(func=cmd_crlb)

    be = sub.add_parser("bench", help="benchmark the bank (prints one JSON object)",
                        description="Time full trials of a preset (default vesta-j2 at the paper's settings).")
    be.add_argument("--preset", default="vesta-j2", choices=PRESET_NAMES)
    be.add_argument("--trials", type=int, default=2)
    be.add_argument("--reference", action="store_true", help="also time the FilterPy reference (needs filterpy)")
    be.set_defaults(func=cmd_bench)

    se = sub.add_parser("serve", help="start the API, dashboard and local workers",
                        description="Apply migrations, then serve the API and dashboard with N local worker processes.")
    se.add_argument("--host", default="127.0.0.1")
    se.add_argument("--port", type=int, default=8000)
    se.add_argument("--data-dir", default=None, help="data directory (default $LIAISON_DATA_DIR or ./data)")
    se.add_argument("--workers", type=int, default=None, help="local worker processes (default: CPU count; 0 = API only)")
    se.add_argument("--demo", action="store_true",
                    help="on an empty database, queue the default study (vesta-j2, 20 trials) to watch live")
    se.set_defaults(func=cmd_serve)

    wo = sub.add_parser("worker", help="run one standalone worker against a data directory",
                        description="Claim and run queued trials from the service database until stopped.")
    wo.add_argument("--data-dir", default=None, help="data directory (default $LIAISON_DATA_DIR or ./data)")
    wo.set_defaults(func=cmd_worker)
    return p


def _with_overrides(scenario, trials=None, seed=None):
    update = {k: v for k, v in (("trials", trials), ("seed", seed)) if v is not None}
    return scenario.model_validate({**scenario.model_dump(), **update}) if update else scenario


def cmd_run(args) -> int:
    scenario = _with_overrides(load_scenario(args.scenario), args.trials, args.seed)
    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    check_budget(scenario, budget=args.budget)
    _check_writable(args.out)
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
    print(_summary_table(results, elapsed))
    if args.out:
        write_json(args.out, results)
        print(f"results written to {args.out}")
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


def _summary_table(results: dict, elapsed: float) -> str:
    s = results["summary"]
    lines = [
        f"scenario          {results['scenario']['name']}  (seed {results['seed']}, {s['n_trials']} trials, {elapsed:.1f} s)",
        f"convergence rate  {100 * s['convergence_rate']:.1f} %  ({s['n_converged']}/{s['n_trials']})",
        f"outliers          {', '.join(map(str, s['outliers'])) or 'none'}",
        f"final pos RMSE    S/C1 {1e3 * s['pos_rmse_final_km'][0]:.2f} m   S/C2 {1e3 * s['pos_rmse_final_km'][1]:.2f} m",
        f"final vel RMSE    S/C1 {1e6 * s['vel_rmse_final_km_s'][0]:.3f} mm/s   S/C2 {1e6 * s['vel_rmse_final_km_s'][1]:.3f} mm/s",
    ]
    for c, name in enumerate(s["J_names"]):
        lines.append(f"{name:<18}true {s['J_true'][c]:.6e}   estimated {s['J_final_mean'][c]:.6e} "
                     f"+- {s['J_final_std'][c]:.2e}   mean |error| {100 * s['J_rel_error_final_mean'][c]:.3f} %")
    for c, name in enumerate(s["J_names"]):
        ratio = s.get("J_rmse_over_crlb", [None] * len(s["J_names"]))[c]
        if ratio is not None:
            lines.append(f"{name} RMSE / CRLB    {ratio:.1f}  (bound {s['crlb_sigma_J'][c]:.2e}, median over random anomalies)")
    lines.append(f"refinements       {s['refinements_mean']:.2f} per trial")
    lines.append(f"NEES / NIS mean   {s['nees_mean']:.2f} (12 dof)   {s['nis_mean']:.2f} (2 dof)   repairs {s['repairs_total']}")
    return "\n".join(lines)


def cmd_presets(args) -> int:
    from liaison.scenario import get_preset

    if args.name:
        print(json.dumps(get_preset(args.name).model_dump(mode="json"), indent=2))
        return 0
    for name in PRESET_NAMES:
        s = get_preset(name)
        print(f"{name:<12} {s.hypothesis_count:>4} hypotheses x {s.steps} steps   {s.description}")
    return 0


def _initial_from(args, scenario):
    from liaison.simulate import initial_covariance, initial_true_state

    P0, t0 = initial_covariance(scenario), 0.0
    if args.initial:
        try:
            init = json.loads(open(args.initial).read())
        except json.JSONDecodeError as exc:
            raise InputError(f"{args.initial}: not valid JSON ({exc.msg})") from None
        if "x0" not in init:
            raise InputError(f"{args.initial}: needs an 'x0' list of 12 numbers")
        x0 = np.asarray(init["x0"], float)
        P0 = np.asarray(init.get("P0", P0), float)
        t0 = float(init.get("t0", 0.0))
    else:
        if any(o.true_anomaly is None for o in scenario.orbits):
            raise InputError("orbits.*.true_anomaly: set fixed true anomalies in the scenario, or give --initial FILE.json")
        x0 = initial_true_state(scenario, [o.true_anomaly for o in scenario.orbits])
    return x0, P0, t0


def cmd_estimate(args) -> int:
    from liaison.estimate import FilterConfig, estimate

    scenario = load_scenario(args.scenario)
    _check_writable(args.out)
    times, z = read_measurements_csv(args.measurements)
    x0, P0, t0 = _initial_from(args, scenario)
    res = estimate(times, z, x0, P0, FilterConfig.from_scenario(scenario), t0=t0)
    sig = np.sqrt(np.diagonal(res.P[-1]))
    print(f"{times.size} measurements, {len(res.refine_steps)} refinements, repairs {res.repairs}")
    for c, name in enumerate(res.J_names):
        print(f"{name}: {res.J[-1, c]:.6e} +- {res.sigma_J[-1, c]:.2e}")
    print(f"final 1-sigma position S/C1 {1e3 * np.linalg.norm(sig[0:3]):.2f} m, S/C2 {1e3 * np.linalg.norm(sig[6:9]):.2f} m")
    if args.out:
        write_json(args.out, {
            "J_names": list(res.J_names), "t": res.t.tolist(), "x": res.x.tolist(),
            "P_diag": np.diagonal(res.P, axis1=1, axis2=2).tolist(), "J": res.J.tolist(),
            "sigma_J": res.sigma_J.tolist(), "nis": res.nis.tolist(),
            "psi": [float(v) if np.isfinite(v) else None for v in res.psi],  # null after the hand-over
            "refine_steps": res.refine_steps, "repairs": res.repairs, "handover_step": res.handover_step,
        })
        print(f"estimate written to {args.out}")
    return 0


def cmd_simulate(args) -> int:
    from liaison.simulate import simulate, trial_rng

    scenario = load_scenario(args.scenario)
    seed = scenario.seed if args.seed is None else args.seed
    sim = simulate(scenario, trial_rng(seed, args.trial))
    write_measurements_csv(args.out, sim.t[1:], sim.z)
    side = os.path.splitext(args.out)[0] + ".truth.json"
    write_json(side, {"x0": sim.x0_est.tolist(), "P0": sim.P0.tolist(), "t0": 0.0,
                      "x_true": sim.x_true.tolist(), "nu0_deg": sim.nu0_deg.tolist(),
                      "J_true": scenario.true_coefficients()})
    print(f"{sim.z.shape[0]} measurements written to {args.out}; initial estimate and truth in {side}")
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
    print(f"Cramer-Rao bound for {scenario.name}: {out['n']} initial-anomaly draws, {out['steps']} steps")
    print(json.dumps({k: v for k, v in out.items() if k not in ("n", "steps", "seed")}, indent=2))
    return 0


def cmd_bench(args) -> int:
    from liaison.bench import run_bench

    print(json.dumps(run_bench(args.preset, trials=args.trials, reference=args.reference)))
    return 0


def cmd_serve(args) -> int:
    from app.cli import serve

    return serve(host=args.host, port=args.port, data_dir=args.data_dir, workers=args.workers, demo=args.demo)


def cmd_worker(args) -> int:
    from app.cli import worker

    return worker(data_dir=args.data_dir)


if __name__ == "__main__":
    sys.exit(main())
