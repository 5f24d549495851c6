"""docs/reproduction.md, README's results block and the report's figures, from the arms' data
files alone (scripts/reproduce.py --render). Nothing here runs a trial: every figure is read
from docs/data/*.nc, over all of an arm's trials, with its interval (Wilson for a rate, a
seeded paired bootstrap for an RMS or a mean), so the same data give the same bytes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from liaison import protocol
from liaison import verdicts as V

import svgplot
from reproduce import ARM_LABELS, PAPER, PRESETS, SEED_ROLE, SEEDS, STAGES, DataError, load_arm

README_START, README_END = "<!-- results:start (written by scripts/reproduce.py) -->", "<!-- results:end -->"
BOOT = 2000  # bootstrap samples of an interval
Z5, Z10 = protocol.CRLB_SIGMAS, protocol.CATASTROPHIC_Z


# --- numbers ---------------------------------------------------------------------------------

def g(v, digits: int = 3) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{digits}g}"


def pct(x: float) -> str:
    return f"{100 * x:.3g} %" if x > 1e-9 else "0 %"


def rate(ok: np.ndarray) -> str:
    k, n = int(np.sum(ok)), int(np.size(ok))
    lo, hi = protocol.wilson_interval(k, n)
    return f"{pct(k / n)} [{pct(lo)}, {pct(hi)}]"


def _boot(x: np.ndarray, stat, seed: int = 0) -> tuple[float, float, float]:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)] if x.ndim == 1 else x
    if len(x) == 0:
        return np.nan, np.nan, np.nan
    idx = np.random.default_rng(seed).integers(0, len(x), size=(BOOT, len(x)))
    b = stat(x[idx])
    return float(stat(x[None])[0]), float(np.quantile(b, 0.025)), float(np.quantile(b, 0.975))


def rms_ci(z) -> str:
    v, lo, hi = _boot(z, lambda a: np.sqrt(np.mean(a * a, axis=-1)))
    return f"{g(v)} [{g(lo)}, {g(hi)}]"


def mean_ci(x) -> str:
    v, lo, hi = _boot(x, lambda a: np.mean(a, axis=-1))
    return f"{g(v)} [{g(lo)}, {g(hi)}]"


class Campaign:
    """One arm's data, read: the per-trial answers the tables use."""

    def __init__(self, arm, ds):
        self.arm, self.ds = arm, ds
        self.n = ds.sizes["trial"]
        self.J = [str(c) for c in ds.coefficient.values]
        crit = [str(c) for c in ds.criterion.values]
        self.v = {c: np.asarray(ds.verdict.values[:, i], bool) for i, c in enumerate(crit)}
        self.z = np.asarray(ds.crlb_z.values, float)  # (n, nJ) the pipeline's answer
        sz = np.asarray(ds.stage_crlb_z.values, float)
        hand = sz[:, STAGES.index("handover")]
        self.z_onboard = np.where(np.isnan(hand), sz[:, STAGES.index("bank")], hand)
        self.nees_half = np.asarray(ds.nees_half.values, float)
        self.seconds = np.asarray(ds.seconds.values, float)

    def sub(self, n: int) -> "Campaign":
        """The first ``n`` trials (to pair with a shorter arm of the same seed)."""
        return Campaign(self.arm, self.ds.isel(trial=slice(0, n)))

    @property
    def converged(self):
        return self.v["converged"]

    @property
    def onboard_converged(self):
        return self.v["nees"] & np.all(np.abs(self.z_onboard) <= Z5, axis=1)

    def catastrophic(self, onboard=False):
        return np.any(np.abs(self.z_onboard if onboard else self.z) > Z10, axis=1)

    def onboard_consistency(self):
        """(ANEES/12 over the onboard crlb5 trials with its bootstrap interval, as text; the value;
        crlb5 failures; target met) of the onboard filter (liaison.verdicts' target)."""
        within = np.all(np.abs(self.z_onboard) <= Z5, axis=1)
        value = float(np.mean(self.nees_half[within])) if within.any() else None
        fails = int(np.sum(~within))
        return mean_ci(self.nees_half[within]), value, fails, V.target_met(value, fails, self.n)

    def rms(self, onboard=False) -> str:
        z = self.z_onboard if onboard else self.z
        return "; ".join(f"{c} {rms_ci(z[:, j])}" for j, c in enumerate(self.J))


def load_all(arms, data: Path) -> dict[str, Campaign]:
    out, bad = {}, []
    for a in arms:
        try:
            out[a.key] = Campaign(a, load_arm(a, data))
        except DataError as exc:
            bad.append(str(exc))
    if bad:
        raise DataError("\n  ".join(bad))
    return out


def mcnemar_p(a: np.ndarray, b: np.ndarray) -> str:
    t = V.mcnemar(a, b)
    return f"{t['a_only']} / {t['b_only']}, p {g(t['p'], 2)}"


# --- the report ------------------------------------------------------------------------------

def render(arms, data: Path, out: Path, readme: Path | None) -> None:
    C = load_all(arms, data)
    fig_dir = out.parent / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    D = {p: C[f"{p}/default/s1"] for p in PRESETS}
    P = {p: C[f"{p}/paper/s1"] for p in PRESETS}
    L: list[str] = []
    w = L.append
    engines = sorted({c.ds.attrs["engine_identity"][:12] for c in C.values()})
    dates = sorted({c.ds.attrs["computed_utc"] for c in C.values()})
    w("# Reproduction of AAS 26-685, judged by the evaluation protocol (generated)\n")
    w(f"Written by `python scripts/reproduce.py --render` from the {len(C)} data files in `docs/data/` alone "
      f"(computed {', '.join(dates)} by engine code {', '.join(engines)}; `--check` says whether that is this "
      "code). Each arm is a named pipeline of a preset on a seed (`ARMS` in `scripts/reproduce.py`); trial i of seed "
      "s draws from `SeedSequence(s, spawn_key=(i,))`, so two arms of one seed are paired trial by trial. Every "
      "trial is judged against its own trial-matched Cramer-Rao bound (`liaison.protocol`): **converged** = the "
      "NEES test and every coefficient within 5 bound sigmas; z = (J - J_true) / sigma_bound, RMS 1 is the bound. "
      "Rates carry 95 % Wilson intervals, RMS and means 95 % bootstrap intervals. Seed 1 is the tuning and report "
      "seed: its figures for the default are in-sample. How each candidate of the default was decided, with the "
      "figures recorded then, is `docs/decisions.md`.\n")

    # 1. the paper
    w("## Does it beat the paper?\n")
    w("Seed 1, the same trials for both arms. The paper reports only its own 3-sigma criterion.\n")
    w("| preset | the paper (its criterion) | paper's method in liaison: its criterion | default: its criterion | "
      "paper's method: converged | default: converged | discordant (paper only / default only), McNemar p | "
      "RMS z, paper's method | RMS z, default |")
    w("|---|---|---|---|---|---|---|---|---|")
    said = []
    for p in PRESETS:
        pm, d = P[p], D[p].sub(P[p].n)
        w(f"| `{p}` | {PAPER[p]} | {rate(pm.v['paper_3sigma'])} | {rate(d.v['paper_3sigma'])} | {rate(pm.converged)} "
          f"| {rate(d.converged)} | {mcnemar_p(pm.converged, d.converged)} | {pm.rms()} | {d.rms()} |")
        lo, hi = protocol.wilson_interval(int(pm.v["paper_3sigma"].sum()), pm.n)
        fig = float(PAPER[p].split()[1]) / 100
        where = "inside" if lo <= fig <= hi else "below" if fig < lo else "above"
        said.append(f"`{p}`: the paper's {PAPER[p]} lies {where} our interval for its method")
    w("")
    beat = []
    for p in PRESETS:
        pm, d = P[p], D[p].sub(P[p].n)
        t = V.mcnemar(pm.converged, d.converged)
        ratios = V.efficiency_ratio_ci(d.z, pm.z)  # RMS z of the paper's method / the default's
        better = t["p"] < V.SIGNIFICANCE and d.converged.mean() > pm.converged.mean()
        beat.append(better)
        said.append(f"the default converges on {pct(d.converged.mean())} against {pct(pm.converged.mean())} "
                    f"({'significantly more' if better else 'not significantly different'}, p {g(t['p'], 2)}), and "
                    "the paper's method's RMS z is " + ", ".join(f"{c} {g(r)} [{g(lo)}, {g(hi)}]"
                                                             for c, (r, lo, hi) in zip(d.J, ratios))
                    + " times the default's")
    w("In words: " + "; ".join(said[:len(PRESETS)]) + ". Against the paper's method run in liaison: "
      + "; ".join(f"`{p}`: {x}" for p, x in zip(PRESETS, said[len(PRESETS):])) + ". "
      + ("The default beats the paper's method on every preset." if all(beat) else
         "The default beats the paper's method significantly on " + (", ".join(f"`{p}`" for p, b in zip(PRESETS, beat) if b)
                                                                     or "no preset") + ".") + "\n")

    # 2. the bound
    w("## Is it at the bound?\n")
    w("The default on seed 1: the ground answer (the smoother's, `J_final`) and the onboard filter's (the "
      "hand-over stage's J, the bank's where it never handed over), over all trials.\n")
    w("| preset | trials | ground: RMS z | onboard: RMS z | ground: catastrophic (a z beyond 10) | onboard: catastrophic |")
    w("|---|---|---|---|---|---|")
    for p in PRESETS:
        d = D[p]
        w(f"| `{p}` | {d.n} | {d.rms()} | {d.rms(onboard=True)} | {int(d.catastrophic().sum())} | "
          f"{int(d.catastrophic(True).sum())} |")
    at, gap = [], []
    for p in PRESETS:
        d = D[p]
        cis = [_boot(d.z[:, j], lambda x: np.sqrt(np.mean(x * x, axis=-1))) for j in range(len(d.J))]
        if all(lo <= 1.0 <= hi for _, lo, hi in cis):
            at.append(p)
        gap.append(f"`{p}` " + ", ".join(f"{c} {g(r)} [{g(lo)}, {g(hi)}]"
                                         for c, (r, lo, hi) in zip(d.J, V.efficiency_ratio_ci(d.z, d.z_onboard))))
    w("")
    w("In words: the ground answer's interval for RMS z contains 1 (the bound) on "
      + (", ".join(f"`{p}`" for p in at) or "no preset") + (" (every preset)" if len(at) == len(PRESETS) else "")
      + "; the onboard answer's RMS z is, in times the ground answer's: " + "; ".join(gap) + ".\n")

    # 3. consistency
    w("## The consistency target\n")
    w("The onboard filter's ANEES/12 (each trial's mean NEES/12 over the second half of its steps, averaged over "
      "the trials whose onboard J is within 5 bound sigmas) must lie in [0.85, 1.15], with at most 1 % of the "
      "trials beyond 5 bound sigmas (`liaison.verdicts.target_met`). The default on seed 1:\n")
    w("| preset | trials | onboard ANEES/12 [95 % CI] | onboard crlb5 failures | target |")
    w("|---|---|---|---|---|")
    met = []
    for p in PRESETS:
        text, value, fails, ok = D[p].onboard_consistency()
        met.append(ok)
        w(f"| `{p}` | {D[p].n} | {text} | {fails} | {'met' if ok else 'not met'} |")
    w("")
    w("In words: the target is " + ("met on every preset" if all(met) else
      "met on " + (", ".join(f"`{p}`" for p, m in zip(PRESETS, met) if m) or "no preset") + " only")
      + "; the table of every seed below says whether that holds beyond the tuning seed.\n")

    # 4. UKF against EKF
    w("## UKF against EKF\n")
    w("Seed 1, the default pipeline with only the filter changed (bank and augmented filter), on the trials all "
      "three ran. Discordant pairs and McNemar p against the default (alpha 1), Holm-corrected over the six tests.\n")
    w("| preset | trials | UKF alpha 1 (default): converged | UKF alpha 0.01 | EKF | alpha 0.01 vs default | "
      "EKF vs default | onboard ANEES/12: default / alpha 0.01 / EKF |")
    w("|---|---|---|---|---|---|---|---|")
    tests, rows = [], []
    for p in PRESETS:
        e, a = C[f"{p}/ekf/s1"], C[f"{p}/ukf-alpha0.01/s1"]
        n = min(e.n, a.n, D[p].n)
        d, e, a = D[p].sub(n), e.sub(n), a.sub(n)
        ta, te = V.mcnemar(d.converged, a.converged), V.mcnemar(d.converged, e.converged)
        tests += [ta["p"], te["p"]]
        rows.append((p, n, d, a, e, ta, te))
    adj = V.holm(tests)
    worse = []
    for i, (p, n, d, a, e, ta, te) in enumerate(rows):
        an = " / ".join(x.onboard_consistency()[0] for x in (d, a, e))
        w(f"| `{p}` | {n} | {rate(d.converged)} | {rate(a.converged)} | {rate(e.converged)} | "
          f"{ta['b_only']} / {ta['a_only']}, p {g(adj[2 * i], 2)} | {te['b_only']} / {te['a_only']}, p {g(adj[2 * i + 1], 2)} | {an} |")
        worse += [f"the {lab} on `{p}`" for lab, t, q in (("alpha 0.01", ta, adj[2 * i]), ("EKF", te, adj[2 * i + 1]))
                  if q < V.SIGNIFICANCE and t["a_only"] > t["b_only"]]
    w("")
    w("In words: " + (f"the default (UKF, alpha 1) converges significantly more often than {', '.join(worse)}; "
                      "elsewhere the data do not separate them." if worse else
                      "the data do not separate the three filters on any preset at p < 0.05 after Holm's correction.")
      + " (`docs/method.md` explains why a filter that linearises at the estimate takes information from the "
        "curvature of range and range-rate it does not have.)\n")

    # 5. the rotating body
    w("## The rotating body\n")
    w("Seed 1, the default pipeline. `vesta-mismatch`: the truth turns with Vesta's spin and has illustrative "
      "C22 = 3e-3, S22 = 5e-4 (not Dawn's values); the filter is `vesta-j2j3`'s zonal one. `vesta-c22`: the same "
      "truth, the filter estimates J2, C22 and S22 (the bank over J2, C22 and S22 in the hand-over state). `nis` "
      "is the protocol's innovation test: it needs no truth, so a navigator can run it on board.\n")
    w("| preset | trials | nis passes | converged | crlb5 | ground RMS z | onboard RMS z |")
    w("|---|---|---|---|---|---|---|")
    for p in ("vesta-mismatch", "vesta-c22"):
        c = C[f"{p}/default/s1"]
        w(f"| `{p}` | {c.n} | {rate(c.v['nis'])} | {rate(c.converged)} | {rate(c.v['crlb5'])} | {c.rms()} | "
          f"{c.rms(onboard=True)} |")
    m, c22 = C["vesta-mismatch/default/s1"], C["vesta-c22/default/s1"]
    w("")
    zr = lambda c: ", ".join(f"{n} {g(np.sqrt(np.nanmean(c.z[:, j] ** 2)))}" for j, n in enumerate(c.J))  # noqa: E731
    w(f"In words: with the zonal model the innovation test flags the mismatch on {pct(1 - m.v['nis'].mean())} of "
      f"the trials, and {pct(m.v['crlb5'].mean())} of the answers are within 5 bound sigmas (RMS z {zr(m)})"
      + (": a zonal filter at this body fails rather than giving slightly biased coefficients" if m.v["crlb5"].mean() < 0.05
         else "") + f". Estimating C22 and S22, the pipeline converges on {rate(c22.converged)}, RMS z {zr(c22)}.\n")

    fault_file = data / "fault_study.json"
    if fault_file.exists():  # the fault study's committed figures (scripts/fault_study.py), from the data folder given
        cells = json.loads(fault_file.read_text())["cells"].values()
        nine = ", ".join(f"{c['preset']} {pct(c['flagged_share'])}" for c in cells if c["fault"] == "noise 9R")
        healthy = [c for c in cells if c["fault"] == "healthy"]
        caught, bad = sum(c["catastrophic_flagged"] for c in cells), sum(c["catastrophic"] for c in cells)
        w("**Data that differ from the model** (`docs/fault-study.md`, seed "
          f"{json.loads(fault_file.read_text())['seed']}): the truth-free self-check flags "
          f"{sum(c['flagged'] for c in healthy)} of {sum(c['trials'] for c in healthy)} healthy trials, data 3x "
          f"noisier than the model on {nine}, and {caught} of the {bad} catastrophic trials of all the cells.\n")

    L += bias_section(data)

    # 6. every seed
    w("## The default on every seed\n")
    w("Every seed the default has run on; converged trials of all, with the onboard ANEES/12 (target [0.85, 1.15]). "
      "What each seed was used for before (so how far it is held out) is in the second column "
      "(`docs/decisions.md`).\n")
    w("| seed | used for | " + " | ".join(f"`{p}` converged | `{p}` ANEES/12" for p in PRESETS) + " |")
    w("|---|---|" + "---|---|" * len(PRESETS))
    for s in SEEDS:
        cells = []
        for p in PRESETS:
            c = C[f"{p}/default/s{s}"]
            cells += [f"{int(c.converged.sum())}/{c.n}, {rate(c.converged)}", c.onboard_consistency()[0]]
        w(f"| {s} | {SEED_ROLE[s]} | " + " | ".join(cells) + " |")
    cells = []
    for p in PRESETS:
        conv = np.concatenate([C[f"{p}/default/s{s}"].converged for s in SEEDS])
        within = np.concatenate([C[f"{p}/default/s{s}"].nees_half[np.all(np.abs(C[f"{p}/default/s{s}"].z_onboard) <= Z5,
                                                                          axis=1)] for s in SEEDS])
        cells += [f"{int(conv.sum())}/{conv.size}, {rate(conv)}", mean_ci(within)]
    w("| all | | " + " | ".join(cells) + " |")
    miss = [(p, s) for p in PRESETS for s in SEEDS if not C[f"{p}/default/s{s}"].onboard_consistency()[3]]
    w("")
    w("In words: " + ("the consistency target is met on every preset and seed." if not miss else
      "the consistency target is met everywhere but" +
      " " + "; ".join(f"on `{p}` seed {s} (ANEES/12 {g(C[f'{p}/default/s{s}'].onboard_consistency()[1])}, "
                       f"{C[f'{p}/default/s{s}'].onboard_consistency()[2]} onboard crlb5 failure(s) of "
                       f"{C[f'{p}/default/s{s}'].n}, where the target allows {int(V.CRLB5_FAILURE_FRACTION * C[f'{p}/default/s{s}'].n)})"
                       for p, s in miss) + ".") + " The `all` row pools every seed's trials.\n")

    # details
    w("## Details\n")
    w("### Navigation accuracy and time\n")
    w("Seed 1, over all trials: the final position and velocity errors (RMS over trials), the grid refinements "
      "(mean), each with its bootstrap interval, and the median wall time of a trial in one process with the 5-95 % "
      "of trials (the machine was shared, at a load of 4-9 on 2 cores: compare arms of one run only).\n")
    w("| preset | arm | trials | final position RMSE S/C 1, 2 (km) | final velocity RMSE S/C 1, 2 (km/s) | "
      "refinements (mean) | s / trial, median (5-95 %) |")
    w("|---|---|---|---|---|---|---|")
    for p in PRESETS:
        for arm in ("paper", "previous", "default", "ukf-alpha0.01", "ekf"):
            c = C[f"{p}/{arm}/s1"]
            pe, ve = np.asarray(c.ds.pos_err_final.values), np.asarray(c.ds.vel_err_final.values)
            q = np.quantile(c.seconds, [0.05, 0.95])
            w(f"| `{p}` | {arm} | {c.n} | {rms_ci(pe[:, 0])}; {rms_ci(pe[:, 1])} | {rms_ci(ve[:, 0])}; {rms_ci(ve[:, 1])} | "
              f"{mean_ci(np.asarray(c.ds.n_refinements.values, float))} | {np.median(c.seconds):.2f} "
              f"({q[0]:.2f}-{q[1]:.2f}) |")
    w("")
    w("### The previous default\n")
    w("The bank alone with alpha 0.01 (`liaison.catalog.previous_default`), seed 1, against the default on the "
      "same trials.\n")
    w("| preset | trials | previous: converged | default: converged | McNemar (previous only / default only) | "
      "previous: RMS z | default: RMS z |")
    w("|---|---|---|---|---|---|---|")
    for p in PRESETS:
        pr = C[f"{p}/previous/s1"]
        d = D[p].sub(pr.n)
        w(f"| `{p}` | {pr.n} | {rate(pr.converged)} | {rate(d.converged)} | {mcnemar_p(pr.converged, d.converged)} | "
          f"{pr.rms()} | {d.rms()} |")
    w("")
    w("### Every criterion\n")
    w("Seed 1. `rule` (J within 1 % / 10 %, state RMS of e/sigma at most 3 over the last 20 % of steps), "
      "`paper_3sigma` (every state error inside its 3 sigma at every step of the last 20 %), `nees` (steady-window "
      "mean NEES/12 at most 2.9), `nis` (the innovation test), `crlb5`, `converged` = `nees` and `crlb5`.\n")
    crit = [str(c) for c in D[PRESETS[0]].ds.criterion.values]
    w("| preset | arm | trials | " + " | ".join(crit) + " |")
    w("|---|---|---|" + "---|" * len(crit))
    for p in PRESETS:
        for arm in ("paper", "previous", "default", "ukf-alpha0.01", "ekf"):
            c = C[f"{p}/{arm}/s1"]
            w(f"| `{p}` | {arm} | {c.n} | " + " | ".join(rate(c.v[k]) for k in crit) + " |")
    w("")
    w("### The arms\n")
    names = sorted({(c.arm.name, c.arm.pipeline, json.dumps(c.arm.settings)) for c in C.values()})
    for name, pipe, settings in names:
        w(f"- `{name}`: {ARM_LABELS.get(name, name)} (pipeline `{pipe}`" +
          (f", settings `{settings}`" if settings != "{}" else "") + ")")
    w("")

    w("### The data\n")
    w("One file per arm in `docs/data/` (`{preset}__{arm}__s{seed}.nc`, the campaign Dataset of "
      "`liaison.dataset`, read by `liaison.open_results`): per trial the answer, the bound and z, every verdict, each "
      "stage's answer, the NEES and NIS window statistics and the time; the per-step series only for the default on "
      "seed 1 (the figures). `python scripts/reproduce.py --check` says whether each was computed by this engine code; "
      "after a change that moves no answer, `--restamp` re-runs the first 3 trials of each stale arm and re-stamps it "
      "when they give the stored answers (verdicts and stage steps equal, z within 1e-6, NEES within 1e-6 relative; "
      "the re-stamp is kept in `docs/data/reproduced.json`, keyed by the data file's sha256, so the data files "
      "themselves do not change), "
      "then `--render` writes this report again; `--arms 'PRESET/ARM/sSEED' --trials N` re-runs arms.\n")
    w("| arm | trials | engine code | computed | re-stamped |")
    w("|---|---|---|---|---|")
    for key, c in C.items():
        w(f"| `{key}` | {c.n} | {c.ds.attrs['engine_identity'][:12]} | {c.ds.attrs['computed_utc']} | "
          f"{c.ds.attrs.get('restamps') or '-'} |")
    w("")

    # figures
    w("## Figures of the default pipeline\n")
    w("Seed 1, over all trials of the default (the filter's history; the ground answer is one number per trial). "
      "SVG written from the data files, so they are compared byte for byte like the text.\n")
    for p in PRESETS:
        w(f"### `{p}`\n")
        for kind, svg in figures(D[p], p).items():
            name = f"{p}-{kind}.svg"
            (fig_dir / name).write_text(svg)
            w(f"![{p} {kind}](figures/{name})\n")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(L).rstrip() + "\n")
    if readme is not None:
        update_readme(readme, readme_block(C))


BIAS_MC_FAMILY_ALPHA = 0.05  # docs/decisions.md row 26: the family-wise error of "J* matches in every cell"


def bias_map_lines(study: dict) -> list[str]:
    """The altitude-degree map of ``docs/data/bias_study.json``: per estimated set and truth degree, the
    largest over the set's coefficients of the median |J* - J| / sigma* at each altitude ("fit" where the
    median pair's fit did not converge), and the altitude below which it exceeds 1."""
    alts = [float(h) for h in study["altitudes_km"]]
    L = ["| set | truth degree | " + " | ".join(f"{h:g}" for h in alts) + " km | bias > sigma below |",
         "|---|---|" + "---|" * (len(alts) + 1)]
    for entry in study["summary"]:
        coeffs = entry["coefficients"].values()
        cells = []
        for h in alts:
            q = [e["median_abs_bias_over_sigma"][str(h)] for e in coeffs]
            cells.append("fit" if any(v is None for v in q) else g(max(q), 2))
        cross = [e["crossing_km"] if e["crossing_km"] is not None else e["below_km"] for e in coeffs]
        below = "never" if all(c is None for c in cross) else f"{max(c for c in cross if c is not None):.0f} km"
        L.append(f"| {entry['set']} | {entry['degree']} | " + " | ".join(cells) + f" | {below} |")
    return L


def bias_mc_lines(cells: list[dict]) -> tuple[list[str], dict[str, tuple[float, float]]]:
    """The Monte Carlo cells against J* (``scripts/bias_study.py --monte-carlo``), and per estimator
    (the ground fit, the pipeline's answer) its largest |t| of the mean against J* with row 26's limit:
    Student's t quantile, Bonferroni-adjusted over the estimator's comparisons."""
    from scipy.stats import t as student_t

    comparisons = sum(len(c["names"]) for c in cells)
    limit = float(student_t.ppf(1 - BIAS_MC_FAMILY_ALPHA / 2 / comparisons, cells[0]["trials"] - 1))
    L = ["| set, truth degree, h | coefficient | J* - J (sigma*) | ground fit: t vs J* | fits accepted | "
         "pipeline: t vs J* | pipeline: t vs truth |", "|---|---|---|---|---|---|---|"]
    worst = {"ground fit": 0.0, "pipeline": 0.0}
    for c in cells:
        fit = c["ground_fit"]
        for i, name in enumerate(c["names"]):
            tg, tp = fit["t_vs_J_star"][i], c["mean_minus_J_star_over_sem"][i]
            worst["ground fit"], worst["pipeline"] = max(worst["ground fit"], abs(tg)), max(worst["pipeline"], abs(tp))
            L.append(f"| {c['set']}, {c['degree']}, {c['altitude_km']:.0f} km | {name} | "
                     f"{(c['J_star'][i] - c['J_true'][i]) / c['sigma_star'][i]:.2f} | {tg:.2f} | "
                     f"{sum(fit['accepted'])} / {c['trials']} | {tp:.2f} | {c['mean_minus_J_true_over_sem'][i]:.2f} |")
    return L, {k: (v, limit) for k, v in worst.items()}


def bias_section(data: Path) -> list[str]:
    """"A real field": the bias study's altitude-degree map and its Monte Carlo check, from
    ``bias_study.json`` and ``bias_mc_s51.json`` in ``data`` (empty when they are absent)."""
    study_file, mc_file = data / "bias_study.json", data / "bias_mc_s51.json"
    if not (study_file.exists() and mc_file.exists()):
        return []
    study, mc = json.loads(study_file.read_text()), json.loads(mc_file.read_text())
    lines, worst = bias_mc_lines(mc["cells"])
    body = study["body"]
    L = ["## A real field: where the unmodelled terms bias J2 and J3\n",
         f"The bias study (`scripts/bias_study.py`, `docs/method.md`, \"The bias study\"): the pseudo-true J* and the "
         f"sandwich sigma* of each estimated set about {body['name']} to degree N (R = {body['radius']:g} km), "
         f"against the periapsis altitude h (e = {study['eccentricity']:g}, {study['steps']} steps over "
         f"{study['duration_periods']:g} periods). Each entry is the largest over the set's coefficients of the "
         "median over 5 pairs of initial anomalies of |J* - J| / sigma*; \"fit\": the model cannot fit the "
         "noise-free measurements there.\n", *bias_map_lines(study), "",
         f"**Against the estimator** (`docs/decisions.md` row 26, fixed before its run; seed {mc['cells'][0]['seed']},"
         f" {mc['cells'][0]['trials']} trials a cell, the anomalies fixed so every trial of a cell has the same J*, "
         "every trial in `docs/data/bias_mc_s51.json`; the cells share their trials' noise draws). t is the mean's "
         "distance from J* in standard errors. The ground fit is the smoother's batch fit of the whole arc, the "
         "estimator J* describes, whether or not its chi-square test accepts it; the pipeline's answer is that fit "
         "where the test accepts it, else the onboard filter's.\n", *lines, ""]
    verdicts = [f"the {k}'s largest |t| is {v:.2f} against {lim:.2f} ({'met' if v < lim else 'not met'})"
                for k, (v, lim) in worst.items()]
    limit = worst["pipeline"][1]
    off = [f"{c['degree']}, {c['altitude_km']:.0f} km ({sum(c['ground_fit']['accepted'])} of {c['trials']} fits "
           "accepted)" for c in mc["cells"] if max(abs(t) for t in c["mean_minus_J_star_over_sem"]) >= limit]
    refused_cells = [c for c in mc["cells"] if not any(c["ground_fit"]["accepted"])]
    refused = sorted({c["altitude_km"] for c in refused_cells})
    biased = all(max(abs(a - b) / s for a, b, s in zip(c["J_star"], c["J_true"], c["sigma_star"])) > 1
                 for c in refused_cells)
    L.append("In words: J* matching the Monte Carlo mean in every cell (|t| below the Bonferroni-adjusted 95 % "
             "quantile): " + "; ".join(verdicts) + "." +
             (f" The pipeline departs from J* at N, h = {'; '.join(off)}: where the smoother's chi-square test "
              "refuses the fit (the model cannot represent the data), the answer is the onboard filter's, which J* "
              "does not describe." if off else "") +
             (f" The test refused every fit of the cells at h = {', '.join(f'{h:.0f}' for h in refused)} km"
              + (", where |J* - J| exceeds sigma*: there the pipeline says that its model does not fit." if biased
                 else ".") if refused else "")
             + "\n")
    return L


def figures(c: Campaign, preset: str) -> dict[str, str]:
    """The default's per-step series as SVG: NEES/12 (mean with its interval, and the band of a
    consistent filter's mean), the filter's J error in bound sigmas (RMS with its interval), and
    the position error (median and the 5-95 % of trials)."""
    ds = c.ds
    t = np.asarray(ds.t.values, float) / 3600.0
    nees = np.asarray(ds.nees_step.values, float) / protocol.NEES_DOF
    n = nees.shape[0]
    idx = np.random.default_rng(0).integers(0, n, size=(500, n))
    from scipy.stats import chi2
    dof = protocol.NEES_DOF * n
    band = (chi2.ppf(0.025, dof) / dof, chi2.ppf(0.975, dof) / dof)
    out = {}
    mb = np.mean(nees[idx], axis=1)
    out["nees"] = svgplot.line_plot(
        f"{preset}: NEES/12 of the fused state, mean over {n} trials", t,
        [{"label": "mean NEES/12 (95 % bootstrap interval)", "y": nees.mean(axis=0),
          "low": np.quantile(mb, 0.025, axis=0), "high": np.quantile(mb, 0.975, axis=0)},
         {"label": f"95 % band of a consistent filter's mean ({band[0]:.3g}, {band[1]:.3g})",
          "y": np.full_like(t, band[1]), "dash": True, "colour": "#7f7f7f"},
         {"label": "", "y": np.full_like(t, band[0]), "dash": True, "colour": "#7f7f7f"}],
        "time (h)", "NEES / 12", log_y=True)
    jz = np.asarray(ds.J_z_step.values, float)
    series = []
    for j, name in enumerate(c.J):
        rb = np.sqrt(np.mean(jz[idx, :, j] ** 2, axis=1))
        series.append({"label": f"{name}: RMS z over trials (95 % bootstrap interval)",
                       "y": np.sqrt(np.mean(jz[:, :, j] ** 2, axis=0)),
                       "low": np.quantile(rb, 0.025, axis=0), "high": np.quantile(rb, 0.975, axis=0)})
    series.append({"label": "the bound (RMS z = 1)", "y": np.ones_like(t), "dash": True, "colour": "#7f7f7f"})
    out["jz"] = svgplot.line_plot(f"{preset}: the filter's J error in final-bound sigmas", t, series, "time (h)",
                                  "RMS z", log_y=True)
    pe = np.asarray(ds.pos_err_step.values, float)
    out["position"] = svgplot.line_plot(
        f"{preset}: position error over {n} trials", t,
        [{"label": f"S/C {k + 1}: median, 5-95 % of trials", "y": np.median(pe[:, :, k], axis=0),
          "low": np.quantile(pe[:, :, k], 0.05, axis=0), "high": np.quantile(pe[:, :, k], 0.95, axis=0)}
         for k in range(2)], "time (h)", "position error (km)", log_y=True)
    return out


def update_readme(path: Path, block: str) -> None:
    text = path.read_text()
    i, j = text.index(README_START), text.index(README_END)
    path.write_text(text[:i + len(README_START)] + "\n" + block + text[j:])


def readme_block(C: dict) -> str:
    """README's table: per preset, the onboard filter and the ground answer side by side, over
    all trials of the default, seed 1 (in-sample) apart from seeds 2-7."""
    L = ["From `docs/reproduction.md` (written from the data in `docs/data/`): the default pipeline, every trial "
         "judged against its own Cramer-Rao bound; converged = the NEES test and J within 5 bound sigmas; z = J "
         "error / bound sigma (RMS 1 is the bound); 95 % intervals. Onboard = the augmented filter's answer, ground "
         "= the smoother's. Seed 1 is the tuning seed (in-sample); seeds 2-7 each decided or shaped a later part of "
         "the default (`docs/decisions.md`), so none is fully held out.\n",
         "| preset | seeds | trials | onboard: converged | onboard: RMS z | ground: converged | ground: RMS z | "
         "the paper's method (seed 1): converged |",
         "|---|---|---|---|---|---|---|---|"]
    for p in PRESETS:
        for label, seeds in (("1 (in-sample)", (1,)), ("2-7 (pooled)", SEEDS[1:])):
            cs = [C[f"{p}/default/s{s}"] for s in seeds]
            oc = np.concatenate([c.onboard_converged for c in cs])
            gc = np.concatenate([c.converged for c in cs])
            zo = np.concatenate([c.z_onboard for c in cs])
            zg = np.concatenate([c.z for c in cs])
            names = cs[0].J
            rz = lambda z: "; ".join(f"{nm} {rms_ci(z[:, j])}" for j, nm in enumerate(names))  # noqa: E731
            paper = rate(C[f"{p}/paper/s1"].converged) if seeds == (1,) else ""
            L.append(f"| `{p}` | {label} | {gc.size} | {rate(oc)} | {rz(zo)} | {rate(gc)} | {rz(zg)} | {paper} |")
    L.append("")
    words = []
    for p in PRESETS:
        pm, d = C[f"{p}/paper/s1"], C[f"{p}/default/s1"].sub(C[f"{p}/paper/s1"].n)
        t = V.mcnemar(pm.converged, d.converged)
        words.append(f"`{p}` {pct(d.converged.mean())} against {pct(pm.converged.mean())} (exact McNemar p {g(t['p'], 2)})")
    L.append("On the same trials of seed 1 the default's ground answer converges, against the paper's method run in "
             "liaison, on " + "; ".join(words) + ". `docs/reproduction.md` has the consistency target, UKF against "
             "EKF, the rotating body and every seed.")
    L.append("")
    return "\n".join(L) + "\n"
