// Studies: the list with a submission form (/studies), and one study (/studies/{id}):
// heatmaps (2 axes) or line plots with interval bands (1 axis) of the convergence rate,
// efficiency, Cramer-Rao sigma and RMSE, filled in live as cells finish (SSE).
import {
  $, el, api, fmt, pct, when, badge, progressBar, showError, figure, baseLayout, axis,
  subscribe, setConn, STATUS_DONE, JLABEL, BLUE,
} from "/static/common.js";

const main = document.getElementById("main");
document.querySelector('[data-nav="studies"]').classList.add("active");
const match = location.pathname.match(/^\/studies\/(\d+)\/?$/);

const EXAMPLE = {
  name: "vesta-j2 noise x inclination",
  base: "vesta-j2",
  axes: [
    { path: "measurement_noise.range_variance", start: 1e-7, stop: 1e-3, count: 5, spacing: "log" },
    { path: "orbits.1.i", start: 45, stop: 135, count: 5 },
  ],
  trials: 20,
  seed: 1,
};

if (match) showStudy(Number(match[1])); else showList();

// ---------------------------------------------------------------- the list
function showList() {
  main.append(
    el("h1", { text: "Design studies" }),
    el("div", { id: "page-error", class: "banner error hidden", role: "alert" }),
    el("div", { class: "row" },
      el("div", { class: "grow", style: "min-width:520px" },
        el("section", { class: "card" },
          el("h2", { text: "Studies" }),
          el("table", { class: "list", id: "studies-table" },
            el("thead", {}, el("tr", {}, ...["Study", "Name", "Cells", "Trials / cell", "Status", "Progress", "Created"].map((h) => el("th", { text: h })))),
            el("tbody", { id: "studies-body" })))),
      el("div", { class: "grow", style: "min-width:520px" },
        el("section", { class: "card", id: "new-study" },
          el("h2", { text: "New study" }),
          el("p", { class: "hint", html: "A base scenario (a preset name or a full scenario) and one or more axes: a dotted scenario path with <code>values</code>, or <code>start</code>, <code>stop</code>, <code>count</code> and <code>spacing</code> (linear or log). Every cell runs <code>trials</code> trials on the same <code>seed</code> (common random numbers)." }),
          el("textarea", { id: "study-json", rows: 16, style: "width:100%;font-family:monospace", spellcheck: "false" }),
          el("div", { id: "study-error", class: "banner error hidden", role: "alert" }),
          el("div", { class: "form-actions" }, el("button", { class: "primary", id: "submit-study", type: "button", text: "Run study" }))))));
  $("#study-json").value = JSON.stringify(EXAMPLE, null, 2);
  $("#submit-study").addEventListener("click", submit);
  refreshList();
  setInterval(refreshList, 4000);
}

async function submit() {
  showError($("#study-error"), null);
  let body;
  try { body = JSON.parse($("#study-json").value); } catch (e) { showError($("#study-error"), `The study is not valid JSON: ${e.message}`); return; }
  try {
    const st = await api("/api/studies", { method: "POST", body });
    location.href = st.dashboard_url;
  } catch (e) { showError($("#study-error"), e); }
}

async function refreshList() {
  try {
    const r = await api("/api/studies?limit=100&offset=0");
    const tb = $("#studies-body");
    tb.replaceChildren();
    if (!r.items.length) tb.append(el("tr", {}, el("td", { colspan: 7, class: "muted", text: "No studies yet: start one with the form." })));
    for (const s of r.items) {
      tb.append(el("tr", { "data-study-id": s.id },
        el("td", {}, el("a", { href: s.dashboard_url, text: `#${s.id}` })),
        el("td", { text: s.name }),
        el("td", { class: "num", text: `${s.progress.cells_done} / ${s.progress.cells_total}` }),
        el("td", { class: "num", text: s.trials }),
        el("td", {}, badge(s.status)),
        el("td", {}, progressBar(s.progress.trials_done, s.progress.trials_total, s.status)),
        el("td", { class: "num", text: when(s.created_at) })));
    }
    showError($("#page-error"), null);
  } catch (e) { showError($("#page-error"), e); }
}

// ---------------------------------------------------------------- one study
const BOUND_METRICS = [
  { id: "crlb", title: "Cramér-Rao sigma (median over the anomaly draws)", key: (J) => `crlb_sigma_${J}`, band: null, fmt: (v) => fmt(v, 3), unit: "1", log: true },
  { id: "crlb-rel", title: "Cramér-Rao sigma relative to the true value", key: (J) => `crlb_sigma_${J}_rel_percent`, fmt: (v) => `${fmt(v, 3)} %`, unit: "percent", log: true },
];
const METRICS = [
  { id: "convergence", title: "Convergence rate", key: () => "convergence_rate", band: ["convergence_ci_low", "convergence_ci_high"], fmt: pct, unit: "fraction of trials", range: [0, 1] },
  { id: "efficiency", title: "Efficiency (RMS z over all trials; 1 = at the bound)", key: (J) => `efficiency_${J}`, fmt: (v) => fmt(v, 3), unit: "1" },
  { id: "crlb", title: "Cramér-Rao sigma (median over trials)", key: (J) => `crlb_sigma_${J}`, fmt: (v) => fmt(v, 3), unit: "1", log: true },
  { id: "rmse", title: "Final RMSE (all trials)", key: (J) => `J_rmse_${J}`, fmt: (v) => fmt(v, 3), unit: "1", log: true },
];

const PLOT_SHARE = 0.25;   // at most this share of the main thread redraws a study's figures

function label(v) { return typeof v === "number" ? fmt(v, 3) : String(v); }
function isLog(values) {
  return values.length > 2 && values.every((v) => typeof v === "number" && v > 0) && Math.max(...values) / Math.min(...values) > 100;
}

async function showStudy(id) {
  main.append(
    el("h1", { id: "study-title", text: `Study #${id}` }),
    el("div", { id: "page-error", class: "banner error hidden", role: "alert" }),
    el("section", { class: "card", id: "study-head" }),
    el("section", { class: "card" },
      el("div", { class: "row", style: "align-items:center;gap:0.8rem" },
        el("label", {}, "Coefficient ", el("select", { id: "coef" })),
        el("a", { href: `/api/studies/${id}/results.csv`, text: "results.csv" }),
        el("a", { href: `/api/studies/${id}/results.nc`, text: "results.nc" }),
        el("a", { href: `/api/studies/${id}/results`, text: "results (JSON)" }),
        el("button", { class: "small danger", id: "cancel-study", type: "button", text: "Cancel study" })),
      el("p", { class: "hint", id: "fig-hint" })),
    el("div", { class: "figs", id: "study-figs" }));
  let study, results;
  try {
    [study, results] = await Promise.all([api(`/api/studies/${id}`), api(`/api/studies/${id}/results`)]);
  } catch (e) { showError($("#page-error"), e); return; }
  const cells = new Map(results.cells.map((c) => [c.cell, c]));
  const J = coefficients(results.cells);
  $("#coef").replaceChildren(...J.map((n) => el("option", { value: n, text: JLABEL[n] || n })));
  $("#coef").addEventListener("change", () => draw());
  $("#cancel-study").addEventListener("click", async () => {
    try { study = await api(`/api/studies/${id}/cancel`, { method: "POST" }); head(); } catch (e) { showError($("#page-error"), e); }
  });
  const bounds = study.mode === "bounds";
  const figs = (bounds ? BOUND_METRICS : METRICS).map((m) => ({
    m, fig: figure($("#study-figs"), { id: `study-${m.id}`, title: m.title, note: bounds ? "bounds only: no campaign per cell" : "click a cell to open its campaign" }),
  }));
  $("#study-title").textContent = `Study #${id}: ${study.name}`;
  $("#fig-hint").textContent = study.axes.length === 1
    ? "Line plots over the axis; the band is the 95 % Wilson interval. Cells fill in as they finish."
    : study.axes.length === 2 ? "Heatmaps: rows are the first axis, columns the second. Cells fill in as they finish."
      : "More than two axes: the figures show the first two axes at the first value of the others; the table and downloads have every cell.";

  function head() {
    const p = study.progress;
    const bar = progressBar(p.trials_done, p.trials_total, study.status);
    $("#study-head").replaceChildren(
      el("div", { class: "row", style: "align-items:center;gap:1rem" },
        badge(study.status),
        el("span", { id: "cells-done", text: `${p.cells_done} of ${p.cells_total} cells done` }),
        el("span", { class: "muted", text: `${study.trials} trials per cell, seed ${study.seed}, mode ${study.mode}` }),
        bar),
      el("p", { class: "muted", text: study.axes.map((a) => `${a.path} (${a.units}): ${a.values.map(label).join(", ")}`).join(" · ") }));
    $("#cancel-study").disabled = STATUS_DONE.has(study.status);
  }

  // Cells change in bursts (a poll's worth at a time, every cell on the first): the figures are
  // drawn at most once per animation frame, and, as Plotly redraws each whole figure (tens of
  // ms, hundreds on a loaded machine), at most PLOT_SHARE of the time: after a draw that took
  // c ms the next waits c * (1 / PLOT_SHARE - 1) ms. Every draw shows the latest cells.
  let pending = false, nextDrawAt = 0;
  function draw() {
    if (pending) return;
    pending = true;
    setTimeout(() => requestAnimationFrame(() => {
      pending = false;
      const t0 = performance.now();
      const Jn = $("#coef").value || J[0];
      for (const { m, fig } of figs) plotMetric(fig, m, Jn, study, cells);
      const t1 = performance.now();
      nextDrawAt = t1 + (t1 - t0) * (1 / PLOT_SHARE - 1);
    }), Math.max(0, nextDrawAt - performance.now()));
  }

  head();
  draw();
  if (STATUS_DONE.has(study.status)) { setConn("finished", "ok"); return; }
  const sub = subscribe(`/api/studies/${id}/events`, {
    cell(c) { cells.set(c.cell, { ...(cells.get(c.cell) || {}), ...c }); draw(); },
    progress(p) { study.progress = { ...study.progress, ...p }; study.status = p.status; head(); },
    async status(s) {
      study.status = s.status; sub.close();
      try { study = await api(`/api/studies/${id}`); } catch { /* keep the last state */ }
      head(); draw(); setConn(s.status, "ok");
    },
  }, (state) => setConn(state === "open" ? "live" : state, state === "open" ? "ok" : "warn"));
}

function coefficients(cells) {
  const names = new Set();
  for (const c of cells) for (const k of Object.keys(c)) { const m = k.match(/^crlb_sigma_(J\d)$/); if (m) names.add(m[1]); }
  return names.size ? [...names].sort() : ["J2"];
}

function slice(study, cells) {
  // the cells shown: all of them for 1 or 2 axes; the first value of axes 3+ otherwise
  return [...cells.values()].filter((c) => c.index.slice(2).every((i) => i === 0));
}

function openCell(study, cells, ijk) {
  if (study.mode === "bounds") return;  // a bounds-only cell has no campaign to open
  const c = [...cells.values()].find((x) => x.index.slice(0, ijk.length).every((v, k) => v === ijk[k]) && x.index.slice(ijk.length).every((i) => i === 0));
  if (c && c.job_id) location.href = `/jobs/${c.job_id}`;
}

function plotMetric(fig, m, Jn, study, cells) {
  const key = m.key(Jn);
  const shown = slice(study, cells);
  const a0 = study.axes[0];
  const title = `${m.title}${m.id === "convergence" ? "" : ` · ${JLABEL[Jn] || Jn}`}`;
  if (study.axes.length === 1) {
    const x = a0.values, y = x.map(() => null), lo = x.map(() => null), hi = x.map(() => null);
    for (const c of shown) {
      y[c.index[0]] = c[key] ?? null;
      if (m.band) { lo[c.index[0]] = c[m.band[0]] ?? null; hi[c.index[0]] = c[m.band[1]] ?? null; }
    }
    const data = [];
    if (m.band) {
      data.push({ x, y: hi, mode: "lines", line: { width: 0 }, showlegend: false, hoverinfo: "skip", name: "95 % high" });
      data.push({ x, y: lo, mode: "lines", line: { width: 0 }, fill: "tonexty", fillcolor: "rgba(31,119,180,0.18)", name: "95 % Wilson interval", hoverinfo: "skip" });
    }
    data.push({ x, y, mode: "lines+markers", name: m.title, line: { color: BLUE }, connectgaps: false });
    const layout = baseLayout(title, {
      xaxis: axis(`${a0.path} [${a0.units}]`, isLog(x) ? { type: "log", exponentformat: "power" } : {}),
      yaxis: axis(m.unit, m.log ? { type: "log", exponentformat: "power" } : (m.range ? { range: [0, 1.02] } : {})),
    });
    fig.plot(data, layout).then(() => bindClick(fig, (pt) => openCell(study, cells, [pt.pointIndex])));
    return;
  }
  const a1 = study.axes[1];
  const xs = a1.values.map(label), ys = a0.values.map(label);
  const z = a0.values.map(() => a1.values.map(() => null));
  const text = a0.values.map(() => a1.values.map(() => "queued"));
  for (const c of shown) {
    const v = c[key];
    const [i, j] = c.index;
    z[i][j] = v === undefined || v === null ? null : (m.log && v > 0 ? Math.log10(v) : v);
    text[i][j] = v === undefined || v === null ? (c.status || "queued") : `${m.fmt(v)}${m.band && c[m.band[0]] !== undefined ? ` [${pct(c[m.band[0]])}, ${pct(c[m.band[1]])}]` : ""}`;
  }
  const data = [{
    type: "heatmap", x: xs, y: ys, z, text, name: m.title, hoverongaps: true,
    hovertemplate: `${a1.path} = %{x}<br>${a0.path} = %{y}<br>%{text}<extra></extra>`,
    colorscale: m.id === "convergence" ? "Viridis" : "Cividis", zmin: m.range ? 0 : undefined, zmax: m.range ? 1 : undefined,
    colorbar: { title: { text: m.log ? `log10 ${m.unit}` : m.unit } },
  }];
  const layout = baseLayout(title, {
    showlegend: false, margin: { l: 110, r: 20, t: 44, b: 60 },
    xaxis: axis(`${a1.path} [${a1.units}]`, { type: "category" }),
    yaxis: axis(`${a0.path} [${a0.units}]`, { type: "category" }),
  });
  fig.plot(data, layout).then(() => bindClick(fig, (pt) => openCell(study, cells, [ys.indexOf(pt.y), xs.indexOf(pt.x)])));
}

function bindClick(fig, fn) {
  if (fig.gd.__studyClick) return;
  fig.gd.__studyClick = true;
  fig.gd.on("plotly_click", (ev) => { if (ev && ev.points && ev.points[0]) fn(ev.points[0]); });
}
