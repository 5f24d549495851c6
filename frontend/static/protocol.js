// The evaluation protocol on the job page: every criterion's rate with its 95 % interval,
// the efficiency against the trial-matched Cramér-Rao bound (per stage of the pipeline),
// the per-step ANEES over the crlb5 trials and over all trials, and the switch that
// redraws the statistics figures over another set of trials (results.metrics.sets).
import { api, el, fmt, pct, serverFigure, JLABEL } from "/static/common.js";

// The protocol's numbers come from the server (GET /api/protocol, liaison.verdicts.thresholds):
// this file keeps no copy of them. null when the server cannot say (the labels then say so).
export const THRESHOLDS = await api("/api/protocol").catch(() => null);
const th = (key) => (THRESHOLDS && THRESHOLDS[key] !== undefined ? THRESHOLDS[key] : null);
const thText = (key) => (th(key) === null ? "(threshold unavailable)" : String(th(key)));

export const SETS = {
  converged: "the converged trials (headline verdict, as the paper plots them)",
  all: "all trials",
  crlb5: "the trials passing crlb5 (a selection blind to the filter's covariance)",
};
/** The criteria with their words: the protocol's numbers from the server, the rule's and the
 * window's from the job's own scenario (its `convergence` settings). */
function criteria(R) {
  const conv = (R.scenario && R.scenario.convergence) || null;
  const tol = conv ? Object.entries(conv.J_rel_tolerance || {}).filter(([n]) => R.summary.J_names.includes(n)).map(([n, v]) => `${n} ${fmt(100 * v, 3)} %`).join(", ") : "";
  const window = conv ? `the last ${fmt(100 * conv.window_fraction, 3)} %` : "the steady window";
  return {
    rule: conv ? `earlier rule (J within ${tol}, RMS e/σ ≤ ${conv.state_sigma_bound})` : "earlier rule (the scenario's convergence settings)",
    paper_3sigma: `paper's own: every state error inside its 3σ over ${window}`,
    nees: `calibrated NEES test (window mean NEES/${thText("nees_dof")} ≤ ${thText("nees_window_threshold")})`,
    nis: "model-mismatch test: steady-window NIS inside its χ² band (not part of the headline)",
    crlb5: `J within ${thText("crlb_sigmas")} trial-matched Cramér-Rao σ`,
    converged: "headline: nees and crlb5",
  };
}
const SERIES = ["rmse_pos", "rmse_vel", "rmse_J", "sigma3_est", "sigma3_emp", "J_sigma3_est", "J_sigma3_emp",
  "nees", "nees_band", "nis", "nis_band"];

/** The results with the top-level time series and final figures taken over set `name`. */
export function withSet(R, name) {
  const series = R.metrics.sets[name];
  const stats = R.summary.statistics[name];
  if (!series || !stats) return null;
  const metrics = { ...R.metrics };
  for (const k of SERIES) metrics[k] = series[k];
  const summary = { ...R.summary, pos_rmse_final_km: stats.pos_rmse_final_km, vel_rmse_final_km_s: stats.vel_rmse_final_km_s,
    nees_mean: stats.anees, nis_mean: stats.anis, set_name: name, set_size: stats.n };
  return { ...R, metrics, summary };
}

/** A labelled select of the statistics sets; calls onChange(name) when it changes. */
export function setSwitch(R, current, onChange) {
  const select = el("select", { id: "stats-set", "aria-label": "Statistics over" });
  for (const [name, label] of Object.entries(SETS)) {
    const n = R.summary.statistics[name] ? R.summary.statistics[name].n : 0;
    const opt = el("option", { value: name, text: `${label} — ${n} trial(s)` });
    if (!n) opt.disabled = true;
    if (name === current) opt.selected = true;
    select.append(opt);
  }
  select.addEventListener("change", () => onChange(select.value));
  return el("div", { class: "row", style: "align-items:center;gap:0.5em" },
    el("label", { for: "stats-set", text: "Statistics over" }), select);
}

function table(head, rows, id) {
  return el("div", { class: "scroll" }, el("table", { class: "list", id },
    el("thead", {}, el("tr", {}, ...head.map((h) => el("th", { text: h })))),
    el("tbody", {}, ...rows.map((r) => el("tr", {}, ...r.map((c, i) => el("td", { class: i ? "num" : "", text: c })))))));
}

function criteriaTable(R) {
  const S = R.summary;
  const rows = Object.entries(criteria(R)).map(([name, what]) => {
    const c = S.criteria[name];
    const out = c.outliers.length ? `${c.outliers.length}: trial ${c.outliers.slice(0, 15).join(", ")}${c.outliers.length > 15 ? " …" : ""}` : "none";
    return [`${name} — ${what}`, pct(c.rate), `[${pct(c.ci_low)}, ${pct(c.ci_high)}]`, out];
  });
  const p = th("interval_probability");
  return table(["criterion", "pass rate", `${p === null ? "" : `${100 * p} % `}Wilson interval`, "failing trials"], rows, "criteria-table");
}

function rms(zs) {
  const v = zs.filter((z) => z !== null && Number.isFinite(z));
  return v.length ? Math.sqrt(v.reduce((a, z) => a + z * z, 0) / v.length) : null;
}

function efficiencyTable(R) {
  const S = R.summary, rows = [], catastrophic = th("catastrophic_z");
  for (const [n, e] of Object.entries(S.efficiency)) {
    rows.push([`${JLABEL[n] || n}: pipeline's final answer`, fmt(e.all, 3), fmt(e.converged, 3), fmt(e.without_catastrophic, 3), String(e.catastrophic)]);
  }
  const STAGE_WORDS = { bank: "bank (at the hand-over)", handover: "augmented filter", smoother: "batch smoother (ground)" };
  for (const stage of ["bank", "handover", "smoother"]) {
    const have = R.trials.filter((t) => t.stages && t.stages[stage]);
    if (!have.length) continue;
    S.J_names.forEach((n, k) => {
      const z = have.map((t) => t.stages[stage].crlb_z[k]);
      rows.push([`${JLABEL[n] || n}: ${STAGE_WORDS[stage]} stage, ${have.length} trial(s)`,
        fmt(rms(z), 3), "", "", catastrophic === null ? "—" : String(z.filter((v) => v === null || Math.abs(v) > catastrophic).length)]);
    });
  }
  return table(["estimate", "RMS z, all trials", "converged", "without catastrophic", `catastrophic (|z| > ${thText("catastrophic_z")})`], rows, "efficiency-table");
}

/** The protocol section of a finished job: tables and the ANEES figure (drawn by liaison.figures). */
export function renderProtocol(R, jobId) {
  const S = R.summary;
  const anees = (name) => (S.statistics[name] ? fmt(S.statistics[name].anees_second_half_per_dof, 3) : "—");
  const sec = el("section", { id: "protocol" },
    el("h2", { text: "Verdicts of the evaluation protocol" }),
    el("p", { class: "hint", text: "Every trial judged on fixed criteria (docs/method.md, \"The evaluation protocol\"). " +
      "Efficiency is the RMS over trials of z = (J − J_true) / σ_CRLB with each trial's own Cramér-Rao bound: 1 is the information limit." }),
    criteriaTable(R),
    el("h3", { text: "J error against the trial-matched Cramér-Rao bound" }),
    efficiencyTable(R),
    el("p", { class: "hint", id: "anees-hint", text: `Second-half ANEES / ${thText("nees_dof")} (1 = consistent): ${anees("crlb5")} over the crlb5 trials, ${anees("all")} over all trials` +
      (th("consistency_band") ? `; the consistency target is [${th("consistency_band").join(", ")}] over the crlb5 trials.` : ".") }));
  const g = el("div", { class: "figs" });
  sec.append(g);
  serverFigure(g, jobId, "anees", { id: "anees", title: `ANEES / ${thText("nees_dof")} over the crlb5 trials and over all trials` });
  return sec;
}
