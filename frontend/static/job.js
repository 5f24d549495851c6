// Job page: live view while the job runs (SSE, plots extended in place), and every
// figure of the paper once it is done.
import {
  $, el, api, badge, progressBar, fmt, pct, when, showError, subscribe, setConn,
  figure, serverFigure, baseLayout, axis, logAxis, jTrue, durationSeconds,
  HOUR, STATUS_DONE, JLABEL, COLORS, BLUE, RED, INK, TIME_AXIS,
} from "/static/common.js";
import { renderProtocol, setSwitch, withSet, SETS as SETS_WORDS } from "/static/protocol.js";

const main = document.getElementById("main");
const params = new URLSearchParams(location.search);
const parts = location.pathname.split("/").filter(Boolean);
const jobId = params.get("id") || (parts[0] === "jobs" ? decodeURIComponent(parts[1] || "") : "");

let job = null, scenario = null, stream = null, pollTimer = null, finished = false;

// ------------------------------------------------------------------ page skeleton
const header = el("div", { class: "row", style: "align-items:center;justify-content:space-between" },
  el("h1", { id: "job-title", text: `Job ${jobId}` }),
  el("div", { class: "row", style: "align-items:center" },
    el("span", { id: "job-badge" }),
    el("a", { class: "button", id: "results-link", href: `/api/jobs/${encodeURIComponent(jobId)}/results`, target: "_blank", text: "Results JSON" }),
    el("a", { class: "button", id: "compare-link", href: `/compare?jobs=${encodeURIComponent(jobId)}`, text: "Compare…" }),
    el("button", { id: "cancel-job", class: "danger hidden", type: "button", text: "Cancel job" })));
const pageError = el("div", { id: "page-error", class: "banner error hidden", role: "alert" });
const connBanner = el("div", { id: "conn-banner", class: "banner warn hidden", role: "status" });
const info = el("div", { id: "job-info", class: "muted" });

const progressCard = el("section", { class: "card", id: "progress-card" },
  el("div", { class: "row", style: "align-items:center" },
    el("div", { style: "flex:1 1 320px" }, el("h3", { text: "Trials completed" }), el("div", { id: "trials-bar" }, progressBar(0, 0))),
    el("div", { style: "flex:1 1 320px" }, el("h3", { id: "step-title", text: "Running trial" }), el("div", { id: "step-bar" }, progressBar(0, 0))),
    el("div", { style: "flex:0 0 auto", id: "live-counters", class: "muted" })),
  el("h3", { text: "Per-trial progress" }),
  el("div", { class: "legend-inline muted" },
    el("span", {}, el("span", { class: "chip" }), "pending"),
    el("span", {}, el("span", { class: "chip running" }), "running"),
    el("span", {}, el("span", { class: "chip converged" }), "converged"),
    el("span", {}, el("span", { class: "chip outlier" }), "outlier (not converged)")),
  el("div", { class: "chips", id: "chips" }));

// hidden until the job is known to be unfinished (a finished job's page goes straight to its results)
const liveSection = el("section", { id: "live", class: "hidden" },
  el("h2", { id: "live-title", text: "Live: the running trial" }),
  el("p", { class: "hint", text: "Points arrive over server-sent events and are appended to the plots as each filter step finishes." }),
  el("div", { class: "figs", id: "live-figs" }));
const doneSection = el("section", { id: "done", class: "hidden" });

const workersNote = el("p", { id: "workers-note", class: "hint hidden" });
main.append(header, pageError, workersNote, connBanner, info, progressCard, liveSection, doneSection);

if (!jobId) showError(pageError, "No job id in the address. Open a job from the Jobs page.");

// ------------------------------------------------------------------ helpers
function jNames() {
  if (scenario && scenario.mmae && scenario.mmae.grids) return Object.keys(scenario.mmae.grids);
  return ["J2"];
}

async function loadScenario(j) {
  return api(j.links.scenario);            // GET /api/jobs/{id}/scenario: the exact scenario the job runs
}

function renderHeader() {
  if (job.status !== "queued") workersNote.classList.add("hidden");
  $("#job-title").textContent = `Job ${job.id} · ${job.name || (scenario && scenario.name) || ""}`;
  document.title = `Job ${job.id} · liaison`;
  $("#job-badge").replaceChildren(badge(job.status));
  const p = job.progress || {};
  $("#trials-bar").replaceChildren(progressBar(p.trials_done ?? 0, p.trials_total ?? job.trials ?? 0, job.status));
  const bits = [
    `scenario ${job.name || "?"}${job.preset ? ` (preset ${job.preset})` : ""}`,
    `${job.trials ?? p.trials_total} trials`, `seed ${job.seed}`,
    job.engine_version ? `engine ${job.engine_version}` : null,
    `created ${when(job.created_at)}`,
    job.finished_at ? `finished ${when(job.finished_at)}` : null,
  ];
  if (scenario) bits.splice(1, 0, `${scenario.body.name}, estimating ${jNames().join(" + ")}, ${scenario.steps} steps over ${scenario.duration_periods} periods`);
  const field = truthFieldText(scenario);
  if (field) bits.splice(2, 0, field);
  info.textContent = bits.filter(Boolean).join(" · ");
  $("#cancel-job").classList.toggle("hidden", STATUS_DONE.has(job.status));
  if (job.storage_error) showError(pageError, `The job is waiting: ${job.storage_error} (see /api/health).`);
  else if (job.status === "failed") showError(pageError, `The job failed: ${job.error || "no message was kept"}.`);
  else if (job.status === "cancelled") showError(pageError, "The job was cancelled; no results were aggregated.");
}

// The truth's degree-N field (scenario.truth.field), in words: null when the truth has none.
function truthFieldText(scenario) {
  const f = scenario && scenario.truth && scenario.truth.field;
  if (!f) return null;
  const table = f.coefficients == null ? null : typeof f.coefficients === "string" ? f.coefficients : "an inline table";
  const parts = [table, f.power_law ? `Kaula draws K = ${f.power_law.K}` : null].filter(Boolean);
  return `truth field to degree ${f.degree}${parts.length ? ` (${parts.join(" + ")})` : ""}`;
}

$("#cancel-job").addEventListener("click", async (ev) => {
  ev.target.disabled = true;
  try { await api(`/api/jobs/${encodeURIComponent(jobId)}/cancel`, { method: "POST" }); await refreshJob(); }
  catch (e) { showError(pageError, e); }
  ev.target.disabled = false;
});

// ------------------------------------------------------------------ per-trial chips
const chipState = new Map();
function ensureChips(total) {
  const box = $("#chips");
  if (box.children.length === total) return;
  box.replaceChildren();
  for (let i = 0; i < total; i++) {
    box.append(el("div", { class: "chip", id: `chip-${i}`, title: `trial ${i}: pending`, text: String(i) }, el("i", { style: "width:0" })));
  }
}
function setChip(i, state, frac = null, title = null) {
  const c = document.getElementById(`chip-${i}`);
  if (!c) return;
  const prev = chipState.get(i);
  if ((prev === "converged" || prev === "outlier") && state === "running") return;
  chipState.set(i, state);
  c.className = `chip ${state}`;
  if (frac !== null) c.querySelector("i").style.width = `${(100 * frac).toFixed(0)}%`;
  if (state === "converged" || state === "outlier") c.querySelector("i").style.width = "0";
  c.title = title || `trial ${i}: ${state}`;
}
async function loadTrialStates() {
  try {
    for (const t of await api(`/api/jobs/${encodeURIComponent(jobId)}/trials`)) {   // [TrialPublic]
      if (t.status === "succeeded" && t.summary) setChip(t.index, t.summary.converged ? "converged" : "outlier", null, trialTitle(t.summary));
      else if (t.status === "running") setChip(t.index, "running");
    }
  } catch (e) { showError(pageError, e); }
}
function trialTitle(t) {
  const J = (t.J_final || []).map((v, k) => `${jNames()[k] || "J"} = ${fmt(v)}`).join(", ");
  return `trial ${t.index}: ${t.converged ? "converged" : `outlier (${t.outlier_reason || "not converged"})`}${J ? "; " + J : ""}`;
}

// ------------------------------------------------------------------ live plots
// Step events come hundreds a second, in bursts (the service sends what each poll of the
// database found as one chunk). An event only records its data (onStep); the page draws at
// most once per animation frame (render): the latest counters and the chips of the trials
// that moved, and then the live plots' pending points, in order, with one Plotly.extendTraces
// per plot. A hidden tab gets no animation frames, so a fallback timer renders there.
//
// Plotly redraws a whole plot on every extension (tens of ms, hundreds on a loaded machine,
// however few the new points), so the plots get at most PLOT_SHARE of the main thread: after
// Plotly work that took c ms the next waits c * (1 / PLOT_SHARE - 1) ms, the points waiting
// in order, and each plot is drawn in a task of its own. The plots follow one trial
// (live.trial; the next one that sends a step once it ends). The trial on the plots
// (live.shown) gets all its points before the plots change trial; when the page is behind, a
// followed trial that ended before its turn came is passed over for the newest one.
let live = null;          // {trial: followed, shown: on the plots, psi, J: [fig], tEndH}
let queue = Promise.resolve();             // Plotly work on the live plots, in order
let stepsSeen = 0;
const RENDER_FALLBACK_MS = 250;            // ms: render by timer when no animation frame comes
const PLOT_SHARE = 0.25;                   // at most this share of the main thread draws the plots
const draw = {
  frame: 0, timer: 0,                      // the render scheduled (animation frame, fallback)
  plotTimer: 0, nextPlotAt: 0, busy: 0,   // the plots wait until nextPlotAt (performance.now(), ms); rounds queued
  segments: [],                            // [{trial, points}] followed trials' points not yet plotted, oldest first
  chips: new Map(),                        // trial -> {step, steps} of its latest step event
  step: null,                              // the followed trial's latest step event: {d, steps}
};
// what the page has done, for a reader of the page (tests): step events received, renders,
// Plotly rounds on the live plots, the trial they show, followed trials passed over
const liveStats = window.liaisonLive = { stepEvents: 0, renders: 0, plotRounds: 0, shown: null, passedOver: 0 };

function liveLayoutPsi(trial, tEndH) {
  const thr = scenario ? scenario.mmae.psi_threshold : null;
  return baseLayout(`Ψ(t), hypothesis diversity of ${trial === null ? "the running trial" : `trial ${trial}`} (live)${thr !== null ? `, refinement when Ψ < ${thr} %` : ""}`, {
    xaxis: axis(TIME_AXIS, tEndH ? { range: [0, tEndH] } : {}),
    yaxis: axis("Ψ, hypothesis diversity (%)", { range: [0, 105] }),
  });
}
function liveLayoutJ(trial, name, tEndH) {
  return baseLayout(`${JLABEL[name] || name} estimate of ${trial === null ? "the running trial" : `trial ${trial}`} vs time, with ±3σ band and true value (live)`, {
    xaxis: axis(TIME_AXIS, tEndH ? { range: [0, tEndH] } : {}),
    yaxis: axis(`${JLABEL[name] || name} (dimensionless)`),
  });
}

function newPoints(nJ) {
  return { t: [], psi: [], refT: [], refPsi: [], J: Array.from({ length: nJ }, () => []), S: Array.from({ length: nJ }, () => []) };
}
function bandOf(p, k) {   // the J plot's +3 sigma, -3 sigma and estimate of points p
  return [p.J[k].map((v, n) => v + 3 * p.S[k][n]), p.J[k].map((v, n) => v - 3 * p.S[k][n]), p.J[k]];
}

// The live plots of `trial` with its points so far (`p`, or none): a new plot per trial.
function startLive(trial, p = null) {
  const figs = $("#live-figs");
  const tEndH = scenario ? durationSeconds(scenario) / HOUR : null;
  const thr = scenario ? scenario.mmae.psi_threshold : null;
  if (!live) {
    figs.replaceChildren();
    live = { trial, psi: figure(figs, { id: "live-psi", title: "Psi live" }), J: jNames().map((n) => figure(figs, { id: `live-${n}`, title: `${n} live` })) };
  }
  live.shown = trial; live.tEndH = tEndH; liveStats.shown = trial;
  $("#live-title").textContent = trial === null ? "Live: waiting for the first filter step…" : `Live: trial ${trial}`;
  const psiData = [
    // a line without a marker per step: markers double the cost of each redraw (measured, 300 points)
    { name: "Ψ(t)", x: p ? p.t : [], y: p ? p.psi : [], mode: "lines", line: { color: BLUE, width: 2 } },
    { name: "refinement", x: p ? p.refT : [], y: p ? p.refPsi : [], mode: "markers", marker: { symbol: "triangle-down", size: 11, color: RED } },
    { name: thr !== null ? `threshold ${thr} %` : "threshold", x: tEndH ? [0, tEndH] : [], y: thr !== null ? [thr, thr] : [], mode: "lines", line: { color: RED, dash: "dash", width: 1.5 } },
  ];
  const calls = [() => live.psi.plot(psiData, liveLayoutPsi(trial, tEndH))];
  jNames().forEach((name, k) => {
    const truth = scenario ? jTrue(scenario, name) : null;
    const [up, lo, est] = p && p.J[k] ? bandOf(p, k) : [[], [], []];
    const x = p && p.J[k] ? p.t.slice() : [];   // an array of each trace's own
    const data = [
      { name: "+3σ", x, y: up, mode: "lines", line: { width: 0, color: "rgba(31,119,180,0.3)" }, showlegend: false, hoverinfo: "skip" },
      { name: "±3σ band", x, y: lo, mode: "lines", fill: "tonexty", fillcolor: "rgba(31,119,180,0.18)", line: { width: 0, color: "rgba(31,119,180,0.3)" } },
      { name: `${JLABEL[name] || name} estimate (MMSE)`, x, y: est, mode: "lines", line: { color: BLUE, width: 2 } },
      { name: "true value", x: tEndH && truth !== null ? [0, tEndH] : [], y: truth !== null ? [truth, truth] : [], mode: "lines", line: { color: INK, dash: "dash", width: 1.5 } },
    ];
    calls.push(() => live.J[k].plot(data, liveLayoutJ(trial, name, tEndH)));
  });
  plotWork(calls);
}

// `p`'s points appended to the live plots: one extendTraces per plot.
function extendLive(p) {
  const fig = live;
  plotWork([
    () => Plotly.extendTraces(fig.psi.gd, { x: [p.t, p.refT], y: [p.psi, p.refPsi] }, [0, 1]),
    ...fig.J.map((f, k) => () => (p.J[k] ? Plotly.extendTraces(f.gd, { x: [p.t, p.t, p.t], y: bandOf(p, k) }, [0, 1, 2]) : null)),
  ]);
}

const nextTask = () => new Promise((resolve) => setTimeout(resolve, 0));

// Plotly calls on the live plots, each in its own task (the browser draws frames and handles
// input between them), after the work queued before; their time sets nextPlotAt (PLOT_SHARE).
function plotWork(calls) {
  liveStats.plotRounds++;
  draw.busy++;
  queue = queue.then(async () => {
    let cost = 0;
    for (const call of calls) {
      const t0 = performance.now();
      try { await call(); } catch { /* a plot removed mid-flight (the job finished) */ }
      cost += performance.now() - t0;
      await nextTask();
    }
    draw.nextPlotAt = performance.now() + cost * (1 / PLOT_SHARE - 1);
    draw.busy--;
    if (draw.segments.length) schedulePlot();
  });
}

function schedulePlot() {
  if (draw.plotTimer || draw.busy) return;   // a busy queue schedules when it is done
  draw.plotTimer = setTimeout(() => { draw.plotTimer = 0; scheduleRender(); }, Math.max(0, draw.nextPlotAt - performance.now()));
}

// The pending points onto the plots: the shown trial's first (its plot is then complete when
// its trial ended); a change of trial in the next round, unless `all` (before the final view).
function plotPending(all) {
  clearTimeout(draw.plotTimer); draw.plotTimer = 0;
  const segs = draw.segments;
  if (!segs.length || !live) return;
  if (segs[0].trial === live.shown) {
    const p = segs.shift().points;
    if (p.t.length) extendLive(p);
    if (!all && p.t.length) return;
  }
  if (!segs.length) return;
  const last = segs[segs.length - 1];
  liveStats.passedOver += segs.length - 1;    // followed trials that ended before their turn
  draw.segments = [];
  startLive(last.trial, last.points);
}

function scheduleRender() {
  if (draw.frame || draw.timer) return;
  draw.frame = requestAnimationFrame(() => render());
  draw.timer = setTimeout(() => render(), RENDER_FALLBACK_MS);
}

// Draw what the step events since the last render recorded; the plots once their share of
// the main thread allows (`force`: every point now, as before the final view).
function render(force = false) {
  cancelAnimationFrame(draw.frame); clearTimeout(draw.timer);
  draw.frame = draw.timer = 0;
  liveStats.renders++;
  for (const [i, c] of draw.chips) setChip(i, "running", c.steps ? c.step / c.steps : null, `trial ${i}: step ${c.step} / ${c.steps}`);
  draw.chips.clear();
  if (draw.step) {
    const { d, steps } = draw.step; draw.step = null;
    $("#step-title").textContent = `Running trial ${d.trial}`;
    $("#step-bar").replaceChildren(progressBar(d.step, steps, "running"));
    $("#live-counters").textContent = `${stepsSeen} step events received · Ψ = ${fmt(d.psi, 3)} %`;
  }
  if (force || (!draw.busy && performance.now() >= draw.nextPlotAt)) plotPending(force);
  else if (draw.segments.length) schedulePlot();
}

// Record one step of the followed trial (nothing is drawn here).
function addPoint(d) {
  const J = d.J || [];
  let seg = draw.segments[draw.segments.length - 1];
  if (!seg || seg.trial !== d.trial) draw.segments.push(seg = { trial: d.trial, points: newPoints(J.length) });
  const p = seg.points, th = d.t / HOUR;
  p.t.push(th); p.psi.push(d.psi);
  if (d.refined) { p.refT.push(th); p.refPsi.push(d.psi); }
  J.forEach((v, k) => { if (p.J[k]) { p.J[k].push(v); p.S[k].push((d.sigma_J || [])[k] || 0); } });
}

function onStep(d) {
  if (!d || d.trial === undefined) return;
  stepsSeen++; liveStats.stepEvents++;
  const steps = d.steps || (scenario && scenario.steps) || 0;
  draw.chips.set(d.trial, { step: d.step, steps });
  if (live && (live.trial === null || live.trial === undefined)) live.trial = d.trial;
  if (live && d.trial === live.trial) {     // the followed trial (another worker's only moves its chip)
    draw.step = { d, steps };
    addPoint(d);
  }
  scheduleRender();
}

function onTrial(d) {
  const t = d && d.index !== undefined ? d : (d && d.trial && typeof d.trial === "object" ? d.trial : d);
  if (!t || t.index === undefined) return;
  draw.chips.delete(t.index);               // its last "running" state would be ignored anyway
  setChip(t.index, t.converged ? "converged" : "outlier", null, trialTitle(t));
  if (live && t.index === live.trial) live.trial = null;   // follow the next trial that sends a step
}

function onProgress(d) {
  if (!d) return;
  if (job) {
    job.progress = { ...(job.progress || {}), trials_done: d.trials_done, trials_total: d.trials_total };
    if (d.status) job.status = d.status;
    renderHeader();
  }
  if (d.status && STATUS_DONE.has(d.status)) finish();
}

function onStatus(d) {
  if (d && d.status && job) { job.status = d.status; renderHeader(); }
  if (d && STATUS_DONE.has(d.status)) finish();
}

function startStream() {
  if (stream) return;
  stream = subscribe(`/api/jobs/${encodeURIComponent(jobId)}/events`,
    { step: onStep, trial: onTrial, progress: onProgress, status: onStatus },
    (state, wasDown) => {
      if (state === "open") {
        connBanner.classList.add("hidden");
        setConn("live");
        if (wasDown) refreshJob();           // re-fetch the state after a reconnect
      } else if (state === "reconnecting") {
        connBanner.textContent = "Connection to the server lost: reconnecting… (the page picks up where it left off)";
        connBanner.classList.remove("hidden");
        setConn("reconnecting…", "warn");
      }
    });
}

// A queued job with no busy worker: say whether the workers are still starting (loading the engine).
async function renderWorkersNote() {
  let starting = 0;
  if (job && job.status === "queued") {
    try { starting = (await api("/api/health")).workers_starting || 0; } catch { /* only a hint */ }
  }
  workersNote.textContent = starting ? `Workers starting (${starting} loading the engine, up to about a minute); ` +
    "the job starts when one is ready." : "";
  workersNote.classList.toggle("hidden", !starting);
}

async function refreshJob() {
  clearTimeout(pollTimer);
  try {
    job = await api(`/api/jobs/${encodeURIComponent(jobId)}`);
    showError(pageError, null);
    renderHeader();
    ensureChips(job.progress ? job.progress.trials_total : job.trials);
    renderWorkersNote();
    if (STATUS_DONE.has(job.status)) { finish(); return; }
  } catch (e) {
    if (e.status === 404) { showError(pageError, `There is no job ${jobId} on this server (it may have been deleted).`); return; }
    showError(pageError, e);
  }
  if (!finished) pollTimer = setTimeout(refreshJob, 5000);
}

// ------------------------------------------------------------------ finished job
async function finish() {
  if (finished) return;
  finished = true;
  clearTimeout(pollTimer);
  if (stream) { stream.close(); stream = null; }
  render(true);                              // every step received, before the final view
  await queue;
  setConn("");
  connBanner.classList.add("hidden");
  try { job = await api(`/api/jobs/${encodeURIComponent(jobId)}`); } catch { /* keep what we have */ }
  renderHeader();
  $("#step-title").closest("div").classList.add("hidden");
  $("#live-counters").classList.add("hidden");
  await loadTrialStates();
  if (job.status !== "succeeded") { liveSection.classList.toggle("hidden", !live); return; }
  let results;
  try {
    results = await api(`/api/jobs/${encodeURIComponent(jobId)}/results`);
  } catch (e) {
    showError(pageError, `The job finished but its results could not be loaded: ${e.message}`);
    return;
  }
  liveSection.remove();
  live = null;
  renderDone(results);
}

function tH(t) { return t.map((x) => x / HOUR); }

// The done view: the summary and tables from the results JSON, every figure of the paper
// from liaison.figures (py below), one named piece each.
// `c` holds what they share: {R, R0, S: summary, M: metrics, trials, names, t (h), xT, outliers}.
// R0 is the results as served; R the same with the statistics taken over the chosen set of
// trials (protocol.js withSet: converged, all or crlb5).
function renderDone(R0, setName = "converged") {
  const R = withSet(R0, setName) || withSet(R0, "all");
  const S = R.summary, M = R.metrics, trials = R.trials;
  const c = { R, R0, S, M, trials, names: S.J_names, t: tH(M.t), xT: TIME_AXIS, outliers: new Set(S.outliers) };
  doneSection.classList.remove("hidden");
  doneSection.replaceChildren();
  trials.forEach((tr) => setChip(tr.index, tr.converged ? "converged" : "outlier", null, trialTitle(tr)));
  $("#step-bar").replaceChildren(progressBar(job.progress.trials_done, job.progress.trials_total, "succeeded"));
  renderSummaryTiles(c);
  renderRmse(c);
  renderStateConsistency(c);
  renderJConsistency(c);
  renderFilterTests(c);
  renderRefinement(c);
  const orbitView = renderOrbitPicker(c);
  renderConvergenceTable(c, orbitView);
}

function sec(title, hint) {
  doneSection.append(el("h2", { text: title }), hint ? el("p", { class: "hint", text: hint }) : "");
  const g = el("div", { class: "figs" }); doneSection.append(g); return g;
}

// Summary tiles: convergence, final J, RMSE, NEES/NIS, repairs.
function renderSummaryTiles(c) {
  const { S, M, trials, names, t, xT, outliers } = c;
  // ---- summary tiles
  const tiles = el("div", { class: "tiles", id: "summary" });
  const tile = (k, v) => tiles.append(el("div", { class: "tile" }, el("div", { class: "k", text: k }), el("div", { class: "v", text: v })));
  const C = S.criteria.converged;
  tile("Converged (nees and crlb5)", `${pct(C.rate)} [${pct(C.ci_low)}, ${pct(C.ci_high)}] (${S.n_converged} / ${S.n_trials})`);
  tile("Paper's 3σ criterion", `${pct(S.criteria.paper_3sigma.rate)} [${pct(S.criteria.paper_3sigma.ci_low)}, ${pct(S.criteria.paper_3sigma.ci_high)}]`);
  names.forEach((n, k) => {
    tile(`${JLABEL[n] || n} final (mean ± std)`, `${fmt(S.J_final_mean[k])} ± ${fmt(S.J_final_std[k], 2)}`);
    tile(`${JLABEL[n] || n} true · mean rel. error`, `${fmt(S.J_true[k])} · ${pct(S.J_rel_error_final_mean[k])}`);
    const e = S.efficiency[n];
    tile(`${JLABEL[n] || n} error / Cramér-Rao bound (RMS z, all trials)`, `${fmt(e.all, 3)} (median bound ${fmt(S.crlb_sigma_J_median[k], 2)})`);
  });
  tile("Final position RMSE S/C 1 · S/C 2", `${fmt(S.pos_rmse_final_km[0], 3)} · ${fmt(S.pos_rmse_final_km[1], 3)} km`);
  tile("Final velocity RMSE S/C 1 · S/C 2", `${fmt(S.vel_rmse_final_km_s[0], 3)} · ${fmt(S.vel_rmse_final_km_s[1], 3)} km/s`);
  tile("Refinements per trial (mean)", fmt(S.refinements_mean, 3));
  tile("Mean NEES · mean NIS", `${fmt(S.nees_mean, 3)} · ${fmt(S.nis_mean, 3)}`);
  tile("Covariance repairs", String(S.repairs_total));
  doneSection.append(el("h2", { text: "Results" }),
    setSwitch(c.R0, S.set_name, (name) => renderDone(c.R0, name)),
    el("p", { class: "hint", text: `Statistics over ${SETS_WORDS[S.set_name]}: ${S.set_size} of ${S.n_trials} trials; ${S.n_converged} converged, the ${outliers.size} outlier(s) are listed in the convergence table below.` }),
    tiles, renderProtocol(c.R0, jobId));
}

// The paper's static figures are drawn by liaison.figures on the server (GET
// /api/jobs/{id}/figures/{name}?over=…), the same figures the reproduction report exports;
// each keeps its element id (plot-<id>). py(g, c, name, id, title, cls) adds one card.
function py(g, c, name, id, title, cls = "") {
  return serverFigure(g, jobId, name, { id, title, cls, over: c.S.set_name });
}

// RMSE of position, velocity and J over the chosen set of trials.
function renderRmse(c) {
  const g = sec("Root-mean-square error", `Over ${SETS_WORDS[c.S.set_name]}, per spacecraft, on log axes (paper: Figures of RMSE).`);
  py(g, c, "rmse_position", "rmse-pos", "Position RMSE");
  py(g, c, "rmse_velocity", "rmse-vel", "Velocity RMSE");
  py(g, c, "rmse_J", "rmse-J", "J RMSE");
}

// State errors of every trial with estimated and empirical +-3 sigma.
function renderStateConsistency(c) {
  const g = sec("State estimation consistency",
    `Errors of ${SETS_WORDS[c.S.set_name]} (gray) with the estimated ±3σ (green, mean of 3√P) and the empirical ±3σ (pink, 3 × std of the errors).`);
  for (const kind of ["position", "velocity"]) {
    for (const sc of [1, 2]) py(g, c, `consistency_sc${sc}_${kind}`, `consistency-sc${sc}-${kind}`, `S/C ${sc} ${kind} consistency`, "tall");
  }
}

// J errors per trial with their +-3 sigma bounds, and the final J per trial.
function renderJConsistency(c) {
  const g = sec("Gravity coefficient consistency", "Error of the MMSE estimate of each coefficient per trial (gray) with the estimated ±3σ (blue) and empirical ±3σ (pink); the final estimate per trial.");
  const tall = c.names.length > 1 ? "tall" : "";
  py(g, c, "consistency_J", "consistency-J", "J consistency", tall);
  py(g, c, "final_J", "J-final", "Final J per trial", tall);
}

// Average NEES and NIS with their chi-square bands.
function renderFilterTests(c) {
  const g = sec("Filter consistency tests", `Average normalised estimation error squared (NEES) and innovation squared (NIS) over ${SETS_WORDS[c.S.set_name]}, with the 95 % χ² acceptance band for that average.`);
  py(g, c, "nees", "nees", "NEES");
  py(g, c, "nis", "nis", "NIS");
}

// Refinement-time histogram and an example Psi(t).
function renderRefinement(c) {
  const g = sec("Grid refinement", "When Ψ(t) falls below the threshold the hypothesis grid is re-centred and narrowed.");
  py(g, c, "refinements", "refine-hist", "Refinement time histogram");
  py(g, c, "psi", "psi-example", "Psi example");
}

// 3D orbits of one trial, with a trial picker; returns {pick, orbitFig}.
function renderOrbitPicker(c) {
  const { S, M, trials, names, t, xT, outliers } = c;
  // ---- orbits of one trial
  const g = sec("Orbits of one trial", "True (solid) and estimated (dotted) trajectories of both spacecraft around the body. Pick a trial, or click a row of the table.");
  const pick = el("select", { id: "orbit-trial" }, ...trials.map((tr) => el("option", { value: tr.index, text: `trial ${tr.index}${tr.converged ? "" : " (outlier)"}` })));
  g.before(el("div", { style: "margin-bottom:0.4rem" }, el("label", { for: "orbit-trial", text: "Trial: " }), pick));
  const orbitFig = figure(g, { id: "orbits-3d", title: "Orbits", cls: "orbit" });
  const trialErrFig = figure(g, { id: "trial-pos-err", title: "Trial position error", cls: "orbit" });
  orbitFig.errFig = trialErrFig;
  pick.value = String(M.psi_example_trial ?? (trials[0] && trials[0].index) ?? 0);
  pick.addEventListener("change", () => drawOrbits(orbitFig, Number(pick.value)));
  drawOrbits(orbitFig, Number(pick.value));
  return { pick, orbitFig };
}

// A trial's self-check (liaison.selfcheck); results stored before it existed have none.
const NOT_CHECKED = "not checked";
function repairNote(tr) {
  // estimator.repair "wider-fit": what the repair did to a flagged trial (empty when not tried)
  const r = tr.repair;
  if (!r || !r.tried) return "";
  return r.adopted ? ` → repaired (${r.repaired_by})` : ` → repair: ${r.outcome}`;
}

function selfCheck(tr) {
  return tr.self_check || { verdict: NOT_CHECKED, reasons: [], sigma_J_checked: [] };
}

// The per-trial convergence table; a row click shows that trial's orbits.
function renderConvergenceTable(c, { pick, orbitFig }) {
  const { trials, names } = c;
  // ---- convergence table
  doneSection.append(el("h2", { text: "Convergence" }));
  const olist = trials.filter((tr) => !tr.converged);
  doneSection.append(el("p", { id: "outlier-summary", class: olist.length ? "banner warn" : "banner info",
    text: olist.length
      ? `${olist.length} outlier trial(s): ${olist.map((tr) => `#${tr.index} (${tr.outlier_reason || "not converged"})`).join(", ")}. Choose "all trials" above to include them in the statistics.`
      : `All ${trials.length} trials converged; no outliers.` }));
  const flagged = trials.filter((tr) => selfCheck(tr).verdict !== "ok" && selfCheck(tr).verdict !== NOT_CHECKED);
  const unchecked = trials.filter((tr) => selfCheck(tr).verdict === NOT_CHECKED).length;
  doneSection.append(el("p", { id: "self-check-summary", class: flagged.length ? "banner warn" : "banner info",
    text: unchecked === trials.length
      ? "Self-check: not checked (these results were stored before the estimator's self-check existed)."
      : flagged.length
        ? `Self-check (truth-free, from the estimator's own tests): ${flagged.length} trial(s) flagged: ${flagged.map((tr) => `#${tr.index} (${selfCheck(tr).verdict})`).join(", ")}. Their "checked 3σ" widens the answer's uncertainty to cover what went wrong.`
        : `Self-check (truth-free): no trial flagged${unchecked ? `; ${unchecked} not checked` : ""}.` }));
  const head = ["trial", "converged", "reason", "self-check", ...names.flatMap((n) => [`final ${JLABEL[n] || n}`, `3σ ${JLABEL[n] || n}`, `checked 3σ ${JLABEL[n] || n}`]), "refinements", "pos. err S/C 1 (km)", "pos. err S/C 2 (km)", "vel. err S/C 1 (km/s)", "vel. err S/C 2 (km/s)", "ν₀ (deg)"];
  const tb = el("tbody");
  const isOk = (tr) => Number(selfCheck(tr).verdict === "ok" || selfCheck(tr).verdict === NOT_CHECKED);
  const sorted = [...trials].sort((a, b) => (a.converged - b.converged) || (isOk(a) - isOk(b)) || (a.index - b.index));
  for (const tr of sorted) {
    const sc = selfCheck(tr);
    const isFlagged = sc.verdict !== "ok" && sc.verdict !== NOT_CHECKED;
    const cls = [tr.converged ? "" : "outlier", isFlagged ? "flagged" : ""].filter(Boolean).join(" ");
    const row = el("tr", { class: cls, "data-trial": tr.index, "data-self-check": sc.verdict, style: "cursor:pointer", title: "show this trial's orbits" },
      el("td", { class: "num", text: tr.index }),
      el("td", { text: tr.converged ? "yes" : "no" }),
      el("td", { text: tr.outlier_reason || "" }),
      el("td", { class: isFlagged ? "self-check flagged" : "self-check", "data-repair": (tr.repair && tr.repair.tried) ? tr.repair.outcome : "",
        text: (isFlagged ? `⚠ ${sc.verdict}` : sc.verdict) + repairNote(tr), title: (sc.reasons || []).join("; ") || sc.verdict }),
      ...names.flatMap((n, k) => [el("td", { class: "num", text: fmt((tr.J_final || [])[k]) }), el("td", { class: "num", text: fmt(3 * ((tr.sigma_J_final || [])[k] ?? NaN), 2) }),
        el("td", { class: "num", text: isFlagged ? fmt(3 * ((sc.sigma_J_checked || [])[k] ?? NaN), 2) : "" })]),
      el("td", { class: "num", text: tr.n_refinements ?? (tr.refine_steps || []).length }),
      ...[0, 1].map((sc) => el("td", { class: "num", text: fmt((tr.pos_err_final_km || [])[sc], 3) })),
      ...[0, 1].map((sc) => el("td", { class: "num", text: fmt((tr.vel_err_final_km_s || [])[sc], 3) })),
      el("td", { class: "num", text: (tr.nu0_deg || []).map((v) => fmt(v, 4)).join(", ") }));
    row.addEventListener("click", () => { pick.value = String(tr.index); drawOrbits(orbitFig, tr.index); orbitFig.card.scrollIntoView({ block: "start" }); });
    tb.append(row);
  }
  doneSection.append(el("div", { class: "scroll" }, el("table", { class: "list", id: "convergence-table" },
    el("thead", {}, el("tr", {}, ...head.map((h) => el("th", { text: h })))), tb)));
}

function webglOK() {
  try { const c = document.createElement("canvas"); return !!(c.getContext("webgl2") || c.getContext("webgl")); } catch { return false; }
}

async function drawOrbits(fig, index) {
  let tr;
  try {
    tr = await api(`/api/jobs/${encodeURIComponent(jobId)}/trials/${index}`);
    if (tr && "series" in tr) {
      if (!tr.series) throw new Error(`trial ${index} is ${tr.status || "not finished"}; its data exist once it has succeeded`);
      tr = tr.series;
    }
    if (!tr.x_true && tr.links) {
      const url = tr.links.json || tr.links.data || tr.links.series;
      if (url) tr = await api(url);
    }
    if (!tr.x_true) throw new Error("the server sent no time series for this trial");
  } catch (e) {
    fig.error(`The orbits of trial ${index} could not be loaded: ${e.message}`);
    return;
  }
  const col = (X, c) => X.map((row) => row[c]);
  const R = scenario ? scenario.body.radius : 0;
  const traces = [];
  const gl = webglOK();
  const ty = gl ? "scatter3d" : "scatter";
  for (const sc of [0, 1]) {
    const o = sc * 6;
    const base = { type: ty, mode: "lines" };
    const tru = { x: col(tr.x_true, o), y: col(tr.x_true, o + 1), z: col(tr.x_true, o + 2) };
    const est = { x: col(tr.x_est, o), y: col(tr.x_est, o + 1), z: col(tr.x_est, o + 2) };
    if (!gl) { delete tru.z; delete est.z; }
    traces.push({ ...base, ...tru, name: `S/C ${sc + 1} true`, line: { color: COLORS[sc], width: 4 } });
    traces.push({ ...base, ...est, name: `S/C ${sc + 1} estimate`, line: { color: COLORS[sc], width: 3, dash: "dot" }, opacity: 0.8 });
    traces.push({ type: ty, mode: "markers", name: `S/C ${sc + 1} start`, x: [tru.x[0]], y: [tru.y[0]], ...(gl ? { z: [tru.z[0]] } : {}), marker: { color: COLORS[sc], size: gl ? 5 : 9, symbol: gl ? "circle" : "circle-open" } });
  }
  const name = scenario ? scenario.body.name : "body";
  let layout;
  if (gl) {
    if (R > 0) {
      const n = 24, xs = [], ys = [], zs = [];
      for (let i = 0; i <= n; i++) {
        const th = (Math.PI * i) / n; const rx = [], ry = [], rz = [];
        for (let j = 0; j <= 2 * n; j++) { const ph = (Math.PI * j) / n; rx.push(R * Math.sin(th) * Math.cos(ph)); ry.push(R * Math.sin(th) * Math.sin(ph)); rz.push(R * Math.cos(th)); }
        xs.push(rx); ys.push(ry); zs.push(rz);
      }
      traces.push({ type: "surface", name: `${name} (R = ${fmt(R)} km)`, x: xs, y: ys, z: zs, showscale: false, showlegend: true, opacity: 0.7, colorscale: [[0, "#9c8a6a"], [1, "#cdbf9e"]], hoverinfo: "skip" });
    }
    layout = baseLayout(`3D orbits of trial ${index} around ${name}: true and estimated`, {
      scene: { aspectmode: "data", xaxis: { title: { text: "x (km)" } }, yaxis: { title: { text: "y (km)" } }, zaxis: { title: { text: "z (km)" } } },
      margin: { l: 0, r: 0, t: 44, b: 70 },
    });
  } else {
    layout = baseLayout(`Orbits of trial ${index} (x–y projection; WebGL unavailable)`, {
      xaxis: axis("x (km)"), yaxis: axis("y (km)", { scaleanchor: "x" }),
      shapes: R > 0 ? [{ type: "circle", x0: -R, x1: R, y0: -R, y1: R, fillcolor: "#cdbf9e", line: { color: "#9c8a6a" } }] : [],
    });
  }
  layout.scene && (layout.scene.camera = { eye: { x: 1.45, y: 1.45, z: 0.85 } });
  fig.plot(traces, layout).catch((e) => fig.error(`The orbit figure could not be drawn: ${e.message || e}`));
  if (fig.errFig && tr.P_diag) {
    const th = tr.t.map((x) => x / HOUR);
    const data = [];
    for (const sc of [0, 1]) {
      const o = sc * 6;
      const err = tr.x_est.map((row, k) => Math.hypot(row[o] - tr.x_true[k][o], row[o + 1] - tr.x_true[k][o + 1], row[o + 2] - tr.x_true[k][o + 2]));
      const s3 = tr.P_diag.map((p) => 3 * Math.sqrt(Math.max(0, p[o] + p[o + 1] + p[o + 2])));
      data.push({ name: `S/C ${sc + 1} |position error|`, x: th, y: err, mode: "lines", line: { color: COLORS[sc], width: 2 } });
      data.push({ name: `S/C ${sc + 1} 3σ (from P)`, x: th, y: s3, mode: "lines", line: { color: COLORS[sc], width: 1.5, dash: "dash" } });
    }
    fig.errFig.plot(data, baseLayout(`Position error of trial ${index} per spacecraft, with the filter's 3σ`, {
      xaxis: axis(TIME_AXIS), yaxis: logAxis("position error (km)"),
    })).catch((e) => fig.errFig.error(`This figure could not be drawn: ${e.message || e}`));
  }
}

// ------------------------------------------------------------------ start
(async function init() {
  if (!jobId) return;
  try {
    job = await api(`/api/jobs/${encodeURIComponent(jobId)}`);
  } catch (e) {
    showError(pageError, e.status === 404 ? `There is no job ${jobId} on this server (it may have been deleted).` : e);
    if (e.status !== 404) setTimeout(init, 3000);
    return;
  }
  scenario = await loadScenario(job);
  renderHeader();
  ensureChips(job.progress ? job.progress.trials_total : job.trials);
  if (STATUS_DONE.has(job.status)) { finish(); return; }
  liveSection.classList.remove("hidden");
  renderWorkersNote();
  await loadTrialStates();
  startLive(null); live.trial = null;        // empty live plots until the first step event arrives
  startStream();
  pollTimer = setTimeout(refreshJob, 5000);
})();
