// Compare page: two or more finished jobs overlaid (e.g. Ceres vs Vesta, J2 vs J2+J3), and the
// paired verdict of each job against the first (GET /api/protocol/paired: the exact McNemar test
// on the per-trial headline verdicts, computed by liaison.verdicts; only for jobs on the same trials).
import {
  $, el, api, fmt, pct, when, shortId, showError, figure, baseLayout, axis, logAxis,
  periodSeconds, HOUR, JLABEL, COLORS,
} from "/static/common.js";
import { THRESHOLDS } from "/static/protocol.js";

const main = document.getElementById("main");
document.querySelector('[data-nav="compare"]').classList.add("active");
const params = new URLSearchParams(location.search);
let chosen = (params.get("jobs") || "").split(",").map((s) => s.trim()).filter(Boolean);

main.append(
  el("h1", { text: "Compare jobs" }),
  el("div", { id: "page-error", class: "banner error hidden", role: "alert" }),
  el("section", { class: "card" },
    el("p", { class: "hint", text: "Tick two or more finished jobs. Curves of the same job share a colour; S/C 1 is solid and S/C 2 dashed. " +
      "Each job is also compared trial by trial with the first one ticked, when both ran on the same seed over the same trials." }),
    el("div", { class: "scroll", style: "max-height:220px" },
      el("table", { class: "list", id: "pick-table" },
        el("thead", {}, el("tr", {}, ...["", "Job", "Scenario", "Trials", "Convergence rate", "Finished"].map((h) => el("th", { text: h })))),
        el("tbody", { id: "pick-body" }))),
    el("div", { class: "form-actions" },
      el("button", { class: "primary", id: "do-compare", type: "button", text: "Compare" }),
      el("label", {}, "Time axis ",
        el("select", { id: "time-unit" }, el("option", { value: "h", text: "hours" }), el("option", { value: "T", text: "orbital periods of S/C 1" }))),
      el("span", { id: "pick-info", class: "muted" }))),
  el("section", { id: "compare-summary" }),
  el("section", { id: "compare-paired" }),
  el("div", { class: "figs", id: "compare-figs" }));

const cache = new Map();

async function loadList() {
  try {
    const r = await api("/api/jobs?status=succeeded&limit=100&offset=0");
    const jobs = r.items;                  // JobsPublic
    const tb = $("#pick-body");
    tb.replaceChildren();
    if (!jobs.length) tb.append(el("tr", {}, el("td", { colspan: 6, class: "muted", text: "No finished jobs yet." })));
    for (const j of jobs) {
      const box = el("input", { type: "checkbox", value: String(j.id), checked: chosen.includes(String(j.id)) });
      box.addEventListener("change", () => {
        chosen = box.checked ? [...new Set([...chosen, String(j.id)])] : chosen.filter((x) => x !== String(j.id));
        $("#pick-info").textContent = `${chosen.length} selected`;
      });
      tb.append(el("tr", { "data-job-id": j.id },
        el("td", {}, box),
        el("td", {}, el("a", { href: j.dashboard_url, text: shortId(j.id) })),
        el("td", { text: j.name || "—" }),
        el("td", { class: "num", text: j.progress.trials_total }),
        el("td", { class: "num", text: j.summary ? pct(j.summary.convergence_rate) : "—" }),
        el("td", { class: "num", text: when(j.finished_at || j.created_at) })));
    }
    $("#pick-info").textContent = `${chosen.length} selected`;
  } catch (e) { showError($("#page-error"), e); }
}

async function results(id) {
  if (!cache.has(id)) {
    const [job, res] = await Promise.all([api(`/api/jobs/${encodeURIComponent(id)}`), api(`/api/jobs/${encodeURIComponent(id)}/results`)]);
    cache.set(id, { job, res });
  }
  return cache.get(id);
}

async function compare() {
  showError($("#page-error"), null);
  if (chosen.length < 2) {
    showError($("#page-error"), "Pick at least two finished jobs to compare.");
    for (const id of ["#compare-summary", "#compare-paired", "#compare-figs"]) $(id).replaceChildren();
    return;
  }
  history.replaceState(null, "", `/compare?jobs=${chosen.join(",")}`);
  const runs = [];
  for (const id of chosen) {
    try { runs.push({ id, ...(await results(id)) }); }
    catch (e) { showError($("#page-error"), `Job ${id}: ${e.message}`); }
  }
  if (runs.length < 2) return;
  render(runs);
  await renderPaired(runs);
}

async function paired(a, b) {
  const key = `paired:${a}:${b}`;
  if (!cache.has(key)) cache.set(key, await api(`/api/protocol/paired?a=${encodeURIComponent(a)}&b=${encodeURIComponent(b)}`));
  return cache.get(key);
}

/** One sentence: what the paired test says, or why there is none. */
function pairedWords(v) {
  if (!v.paired) {
    return `Not paired: ${v.reason}. A paired test needs two jobs on the same seed over the same trials; ` +
      "compare their rates and intervals instead.";
  }
  const discordant = v.a_only + v.b_only;
  if (!discordant) return "Every trial has the same verdict in both jobs: no evidence of a difference.";
  const alpha = THRESHOLDS ? THRESHOLDS.significance : null;
  const more = v.b_only > v.a_only ? "the job" : v.b_only < v.a_only ? "the reference" : "neither";
  const sig = alpha === null ? "" : v.p < alpha ? ` Significant at p < ${alpha}.` : ` Not significant at p < ${alpha}.`;
  return `${discordant} trial(s) differ: ${v.a_only} converge only with the reference, ${v.b_only} only with the job ` +
    `(${more} more often); exact McNemar p = ${fmt(v.p, 3)}.${sig}`;
}

function pairedRow(ref, r, v, error) {
  const cells = [el("td", { text: label(ref) }), el("td", { text: label(r) })];
  if (error) return el("tr", { "data-pair": `${ref.id}-${r.id}` }, ...cells, el("td", { colspan: 6, class: "error", text: error }));
  const seeds = v.seed_a === v.seed_b ? `${v.seed_a} (same)` : `${v.seed_a} · ${v.seed_b} (differ)`;
  const dash = (text) => (v.paired ? text : "—");
  return el("tr", { "data-pair": `${ref.id}-${r.id}`, "data-paired": String(v.paired) }, ...cells,
    el("td", { class: "num", text: seeds }), el("td", { text: v.paired ? "yes" : "no" }),
    el("td", { class: "num", text: dash(`${v.both} · ${v.neither}`) }),
    el("td", { class: "num", text: dash(`${v.a_only} · ${v.b_only}`) }),
    el("td", { class: "num", text: dash(fmt(v.p, 3)) }),
    el("td", { text: pairedWords(v) }));
}

async function renderPaired(runs) {
  const ref = runs[0];
  const heads = ["Reference", "Job", "Seeds", "Paired", "Converged with both · neither", "Only the reference · only the job",
    "Exact McNemar p", "Verdict"];
  const tb = el("tbody");
  for (const r of runs.slice(1)) {
    try { tb.append(pairedRow(ref, r, await paired(ref.id, r.id))); }
    catch (e) { tb.append(pairedRow(ref, r, null, e.message)); }
  }
  $("#compare-paired").replaceChildren(el("div", { class: "card scroll" },
    el("h2", { text: "Paired verdicts: each job against the first, trial by trial (headline: converged)" }),
    el("table", { class: "list", id: "paired-table" }, el("thead", {}, el("tr", {}, ...heads.map((h) => el("th", { text: h })))), tb)));
}

function label(r) {
  const s = r.res.scenario || {};
  return `#${r.id} ${s.name || r.job.name || ""} (${(r.res.summary.J_names || []).join("+")})`;
}

function render(runs) {
  const unit = $("#time-unit").value;
  const xs = (r) => {
    const s = r.res.scenario;
    const T = s && s.body && s.orbits ? periodSeconds(s.body.mu, s.orbits[0].a) : HOUR;
    return r.res.metrics.t.map((t) => (unit === "T" ? t / T : t / HOUR));
  };
  const xT = unit === "T" ? "time since t₀ (orbital periods of S/C 1)" : "time since t₀ (h)";

  // summary table
  const heads = ["Job", "Body", "Estimated", "Trials", "Convergence rate", "Final J (mean ± std)", "True J", "Pos. RMSE final S/C 1 · 2 (km)", "Vel. RMSE final S/C 1 · 2 (km/s)", "Refinements / trial"];
  const tb = el("tbody");
  runs.forEach((r, k) => {
    const S = r.res.summary, s = r.res.scenario || {};
    tb.append(el("tr", {},
      el("td", {}, el("span", { style: `display:inline-block;width:10px;height:10px;background:${COLORS[k % COLORS.length]};margin-right:4px` }), el("a", { href: r.job.dashboard_url, text: label(r) })),
      el("td", { text: s.body ? s.body.name : "—" }),
      el("td", { text: (S.J_names || []).join(", ") }),
      el("td", { class: "num", text: S.n_trials }),
      el("td", { class: "num", text: pct(S.convergence_rate) }),
      el("td", { class: "num", text: S.J_names.map((n, i) => `${n} ${fmt(S.J_final_mean[i])} ± ${fmt(S.J_final_std[i], 2)}`).join("; ") }),
      el("td", { class: "num", text: S.J_names.map((n, i) => `${n} ${fmt(S.J_true[i])}`).join("; ") }),
      el("td", { class: "num", text: `${fmt(S.pos_rmse_final_km[0], 3)} · ${fmt(S.pos_rmse_final_km[1], 3)}` }),
      el("td", { class: "num", text: `${fmt(S.vel_rmse_final_km_s[0], 3)} · ${fmt(S.vel_rmse_final_km_s[1], 3)}` }),
      el("td", { class: "num", text: fmt(S.refinements_mean, 3) })));
  });
  $("#compare-summary").replaceChildren(el("div", { class: "card scroll" },
    el("table", { class: "list", id: "compare-table" }, el("thead", {}, el("tr", {}, ...heads.map((h) => el("th", { text: h })))), tb)));

  const figs = $("#compare-figs");
  figs.replaceChildren();
  const line = (r, k, y, sc, name) => ({ name, x: xs(r), y, mode: "lines", legendgroup: r.id, line: { color: COLORS[k % COLORS.length], dash: sc === 1 ? "dash" : "solid", width: 2 } });
  const draw = (fig, data, layout) => fig.plot(data, layout).catch((e) => fig.error(`This figure could not be drawn: ${e.message || e}`));

  draw(figure(figs, { id: "cmp-rmse-pos", title: "Position RMSE" }),
    runs.flatMap((r, k) => [0, 1].map((sc) => line(r, k, r.res.metrics.rmse_pos[sc], sc, `${label(r)} S/C ${sc + 1}`))),
    baseLayout("Position RMSE per spacecraft, jobs overlaid", { xaxis: axis(xT), yaxis: logAxis("position RMSE (km)") }));
  draw(figure(figs, { id: "cmp-rmse-vel", title: "Velocity RMSE" }),
    runs.flatMap((r, k) => [0, 1].map((sc) => line(r, k, r.res.metrics.rmse_vel[sc], sc, `${label(r)} S/C ${sc + 1}`))),
    baseLayout("Velocity RMSE per spacecraft, jobs overlaid", { xaxis: axis(xT), yaxis: logAxis("velocity RMSE (km/s)") }));
  const allJ = [...new Set(runs.flatMap((r) => r.res.summary.J_names || []))];
  for (const n of allJ) {
    const with_ = runs.map((r, k) => ({ r, k, i: (r.res.summary.J_names || []).indexOf(n) })).filter((o) => o.i >= 0);
    draw(figure(figs, { id: `cmp-rmse-${n}`, title: `${n} RMSE` }),
      with_.map(({ r, k, i }) => line(r, k, r.res.metrics.rmse_J[i], 0, label(r))),
      baseLayout(`${JLABEL[n] || n} RMSE convergence, jobs overlaid`, { xaxis: axis(xT), yaxis: logAxis(`${JLABEL[n] || n} RMSE (dimensionless)`) }));
    // relative J error of the RMSE, comparable across bodies
    draw(figure(figs, { id: `cmp-relrmse-${n}`, title: `${n} relative RMSE` }),
      with_.map(({ r, k, i }) => line(r, k, r.res.metrics.rmse_J[i].map((v) => 100 * v / Math.abs(r.res.summary.J_true[i] || 1)), 0, label(r))),
      baseLayout(`${JLABEL[n] || n} RMSE relative to the true value, jobs overlaid`, { xaxis: axis(xT), yaxis: logAxis(`${JLABEL[n] || n} RMSE / |true ${JLABEL[n] || n}| (%)`) }));
  }
  draw(figure(figs, { id: "cmp-psi", title: "Psi example" }),
    runs.map((r, k) => line(r, k, r.res.metrics.psi_example, 0, `${label(r)} trial ${r.res.metrics.psi_example_trial}`)),
    baseLayout("Example Ψ(t), hypothesis diversity, jobs overlaid", { xaxis: axis(xT), yaxis: axis("Ψ (%)", { range: [0, 105] }) }));
  draw(figure(figs, { id: "cmp-refine", title: "Refinement times" }),
    runs.map((r, k) => {
      const s = r.res.scenario;
      const T = s && s.body && s.orbits ? periodSeconds(s.body.mu, s.orbits[0].a) : HOUR;
      return { name: label(r), type: "histogram", nbinsx: 40, opacity: 0.6, x: (r.res.metrics.refine_times || []).map((t) => (unit === "T" ? t / T : t / HOUR)), marker: { color: COLORS[k % COLORS.length] } };
    }),
    baseLayout("Refinement event times, jobs overlaid", { barmode: "overlay", xaxis: axis(xT), yaxis: axis("number of refinements") }));
}

$("#do-compare").addEventListener("click", compare);
$("#time-unit").addEventListener("change", () => { if (cache.size) compare(); });
loadList().then(() => { if (chosen.length) compare(); });
