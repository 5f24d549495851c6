// Home page: the job list (status, progress, convergence rate) and the new-job form.
import {
  $, el, api, badge, progressBar, pct, when, shortId, showError, plainMessage,
  getToken, setToken, setConn, STATUS_DONE,
} from "/static/common.js";

const main = document.getElementById("main");
document.querySelector('[data-nav="home"]').classList.add("active");

// ------------------------------------------------------------------ layout
main.append(
  el("h1", { text: "Monte Carlo jobs" }),
  el("div", { id: "page-error", class: "banner error hidden", role: "alert" }),
  el("div", { class: "row" },
    el("div", { class: "grow", style: "min-width:560px" },
      el("section", { class: "card", id: "jobs-card" },
        el("div", { class: "row", style: "align-items:center;justify-content:space-between" },
          el("h2", { style: "margin:0", text: "Jobs" }),
          el("div", {},
            el("label", { for: "status-filter", class: "muted", text: "Status " }),
            el("select", { id: "status-filter" },
              ...["", "queued", "running", "succeeded", "failed", "cancelled"].map((s) => el("option", { value: s, text: s || "all" }))),
            " ",
            el("button", { id: "compare-selected", type: "button", disabled: true, text: "Compare selected" }))),
        el("p", { class: "hint", text: "Tick two or more finished jobs to overlay them on the Compare page. The list refreshes every few seconds." }),
        el("div", { class: "scroll", style: "max-height:none" },
          el("table", { class: "list", id: "jobs-table" },
            el("thead", {}, el("tr", {}, ...["", "Job", "Scenario", "Status", "Trials done", "Convergence rate", "Created", ""].map((h) => el("th", { text: h })))),
            el("tbody", { id: "jobs-body" }))),
        el("div", { class: "row", style: "align-items:center;margin-top:0.4rem" },
          el("button", { id: "prev-page", type: "button", class: "small", text: "‹ newer" }),
          el("span", { id: "page-info", class: "muted" }),
          el("button", { id: "next-page", type: "button", class: "small", text: "older ›" }))),
      el("details", { class: "card" },
        el("summary", { text: "API token (only if the server was started with LIAISON_API_TOKEN)" }),
        el("div", { class: "row", style: "margin-top:0.4rem;align-items:center" },
          el("input", { id: "api-token", type: "password", placeholder: "token", style: "max-width:260px", value: getToken() }),
          el("button", { id: "save-token", type: "button", text: "Save in this browser" })))),
    el("div", { class: "grow", style: "min-width:560px" },
      el("section", { class: "card", id: "new-job" },
        el("h2", { style: "margin-top:0", text: "New job" }),
        el("p", { class: "hint", html: "Pick one of the paper's presets, change what you want, and run it. Units: km, s, km/s, degrees. Small runs first: the cost is trials × hypotheses × steps." }),
        el("form", { id: "job-form", class: "job-form", novalidate: true })))));

// ------------------------------------------------------------------ job list
const PAGE = 15;
let offset = 0, listTimer = null, selected = new Set();

function jobName(j) { return j.name; }     // JobPublic.name: the scenario's name

async function refreshList() {
  clearTimeout(listTimer);
  const status = $("#status-filter").value;
  const q = new URLSearchParams({ limit: PAGE, offset });
  if (status) q.set("status", status);
  try {
    const r = await api(`/api/jobs?${q}`);     // JobsPublic {items, total, limit, offset}
    renderJobs(r.items, r.total);
    showError($("#page-error"), null);
    setConn("connected");
  } catch (e) {
    showError($("#page-error"), e);
    setConn("reconnecting…", "warn");
  }
  listTimer = setTimeout(refreshList, 3000);
}

function renderJobs(jobs, total) {
  const tb = $("#jobs-body");
  tb.replaceChildren();
  if (!jobs.length) {
    tb.append(el("tr", {}, el("td", { colspan: 8, class: "muted", text: offset ? "No more jobs." : "No jobs yet: start one with the form." })));
  }
  for (const j of jobs) {
    const p = j.progress;
    const rate = j.summary ? j.summary.convergence_rate : null;   // the summary exists once the job succeeded
    const url = j.dashboard_url;
    const box = el("input", { type: "checkbox", title: "select for comparison", disabled: j.status !== "succeeded", checked: selected.has(String(j.id)) });
    box.addEventListener("change", () => { box.checked ? selected.add(String(j.id)) : selected.delete(String(j.id)); updateCompare(); });
    const actions = el("td", {});
    if (!STATUS_DONE.has(j.status)) {
      actions.append(el("button", {
        class: "small danger", type: "button", text: "Cancel",
        onclick: async (ev) => {
          ev.target.disabled = true;
          try { await api(`/api/jobs/${j.id}/cancel`, { method: "POST" }); refreshList(); } catch (e) { showError($("#page-error"), e); }
        },
      }));
    }
    tb.append(el("tr", { "data-job-id": j.id, "data-status": j.status },
      el("td", {}, box),
      el("td", {}, el("a", { href: url, title: String(j.id), text: shortId(j.id) })),
      el("td", { class: "nowrap", text: jobName(j) }),
      el("td", {}, badge(j.status)),
      el("td", {}, progressBar(p.trials_done, p.trials_total, j.status)),
      el("td", { class: "num", text: rate === null ? "—" : pct(rate) }),
      el("td", { class: "num", text: when(j.created_at) }),
      actions));
  }
  $("#page-info").textContent = total === 0 ? ""
    : ` ${Math.min(offset + 1, total)}–${Math.min(offset + jobs.length, total)} of ${total} `;
  $("#prev-page").disabled = offset === 0;
  $("#next-page").disabled = offset + jobs.length >= total;
}

function updateCompare() { $("#compare-selected").disabled = selected.size < 2; }
$("#compare-selected").addEventListener("click", () => { location.href = `/compare?jobs=${[...selected].join(",")}`; });
$("#status-filter").addEventListener("change", () => { offset = 0; refreshList(); });
$("#prev-page").addEventListener("click", () => { offset = Math.max(0, offset - PAGE); refreshList(); });
$("#next-page").addEventListener("click", () => { offset += PAGE; refreshList(); });
$("#save-token").addEventListener("click", () => { setToken($("#api-token").value.trim()); });

// ------------------------------------------------------------------ the new-job form
// Each input is bound to a path in the scenario JSON (see liaison/scenario.py).
const N = "num", I = "int";
const ORBIT = (k) => [
  [`orbits.${k}.a`, "a, semi-major axis (km)", N],
  [`orbits.${k}.e`, "e, eccentricity", N],
  [`orbits.${k}.i`, "i, inclination (deg)", N],
  [`orbits.${k}.raan`, "Ω, RAAN (deg)", N],
  [`orbits.${k}.argp`, "ω, arg. of periapsis (deg)", N],
  [`orbits.${k}.true_anomaly`, "ν₀, true anomaly (deg; blank = random per trial)", "optnum"],
];
const GRID = (J) => [
  [`mmae.grids.${J}.min`, `${J} grid min`, N],
  [`mmae.grids.${J}.max`, `${J} grid max`, N],
  [`mmae.grids.${J}.count`, `${J} grid count`, I],
  [`mmae.grids.${J}.spacing`, `${J} spacing`, ["log", "linear"]],
];
const GROUPS = [
  { path: "", legend: "Preset and run", fields: [
    ["preset", "Preset", "preset"],
    ["name", "Scenario name", "text"],
    ["trials", "Monte Carlo trials", I],
    ["seed", "Seed", I],
    ["duration_periods", "Duration (periods of S/C 1)", N],
    ["steps", "Filter steps", I],
    ["propagator_substeps", "Propagator substeps per step", I],
  ] },
  { path: "body", legend: "Body", fields: [
    ["body.name", "Name", "text"],
    ["body.mu", "μ (km³/s²)", N],
    ["body.radius", "Reference radius (km)", N],
    ["body.J2", "True J₂", N],
    ["body.J3", "True J₃", N],
    ["body.C22", "True C₂₂ (unnormalised)", N],
    ["body.S22", "True S₂₂ (unnormalised)", N],
    ["body.omega", "Spin rate ω about +z (rad/s)", N],
    ["body.W0", "Prime meridian W₀ at t = 0 (rad)", N],
  ] },
  { path: "truth", legend: "Truth: what the simulation draws where it differs from the filter's model", fields: [
    ["truth.coefficients", "Terms in the truth model (C₂₂, S₂₂: truth only, the filter is zonal)", "truth"],
    ["truth.measurement_noise.range_variance", "Truth range variance (km²; blank = the filter's R)", "optnum"],
    ["truth.measurement_noise.range_rate_variance", "Truth range-rate variance (km²/s²; blank = the filter's R)", "optnum"],
    ["truth.range_bias", "Range bias added to every range (km)", N],
    ["truth.gm_offset", "GM offset (relative: the truth's μ is μ(1 + offset))", N],
    ["truth.field", "Degree-N truth field (issue 29; the filter's model is unchanged)", "truthfield"],
    ["truth.field.degree", "Truth field degree N (VESTA20H: ≤ 8, or a Kaula K on top)", "optnum"],
    ["truth.field.power_law.K", "Kaula K (σₙ = K / n² per normalised coefficient; blank: none)", "optnum"],
  ], subgroups: ["truth.measurement_noise", "truth.field.coefficients", "truth.field.power_law"] },
  { path: "orbits.0", legend: "Spacecraft 1 orbit", fields: ORBIT(0) },
  { path: "orbits.1", legend: "Spacecraft 2 orbit", fields: ORBIT(1) },
  { path: "noise", legend: "Initial covariance and noise", fields: [
    ["initial_covariance.position_variance", "P₀ position variance (km² per axis)", N],
    ["initial_covariance.velocity_variance", "P₀ velocity variance (km²/s² per axis)", N],
    ["process_noise.spectral_density", "Q spectral density (km²/s³)", N],
    ["measurement_noise.range_variance", "R range variance (km²)", N],
    ["measurement_noise.range_rate_variance", "R range-rate variance (km²/s²)", N],
  ] },
  { path: "mmae", legend: "MMAE hypothesis grids and refinement", fields: [
    ...GRID("J2"),
    ["estimate_J3", "Also estimate J₃", "checkbox"],
    ...GRID("J3"),
    ["mmae.psi_threshold", "Ψ threshold (%)", N],
    ["mmae.refinement", "Refinement rule", ["robust", "paper"]],
  ], subgroups: ["mmae.grids.J2", "mmae.grids.J3", "mmae.grids"] },
  { path: "ukf", legend: "UKF parameters (advanced)", fields: [
    ["ukf.alpha", "α", N], ["ukf.beta", "β", N], ["ukf.kappa", "κ", N],
  ] },
];

const TRUTH_TERMS = [["J2", "J₂"], ["J3", "J₃"], ["C22", "C₂₂"], ["S22", "S₂₂"]];  // liaison.scenario.TRUTH_COEFFICIENTS
// truth.field (liaison.scenario.TruthFieldSpec): none, the VESTA20H table (plus a Kaula K above
// its degree 8 when K is given), or Kaula draws alone; "preset" keeps a preset's own field as it is
const TRUTH_FIELDS = [["none", "none (truth.coefficients only)"], ["VESTA20H", "VESTA20H table"], ["kaula", "Kaula draws (K, degree)"], ["preset", "the preset's own field"]];
function truthFieldKind(f) {
  if (!f) return "none";
  if (f.coefficients === "VESTA20H") return "VESTA20H";
  if (f.coefficients === null || f.coefficients === undefined) return f.power_law ? "kaula" : "preset";
  return "preset";
}
function syncTruthField() {
  const kind = $(`#${fieldId("truth.field")}`).value;
  for (const path of ["truth.field.degree", "truth.field.power_law.K"]) {
    const inp = $(`#${fieldId(path)}`);
    const on = kind === "VESTA20H" || kind === "kaula";
    inp.disabled = !on;
    inp.closest(".field").style.opacity = on ? "1" : "0.45";
  }
}
// the truth.field object the form's three inputs say (undefined: keep the preset's)
function readTruthField() {
  const kind = $(`#${fieldId("truth.field")}`).value;
  if (kind === "preset") return undefined;
  if (kind === "none") return null;
  const degree = readValue($(`#${fieldId("truth.field.degree")}`));
  const K = readValue($(`#${fieldId("truth.field.power_law.K")}`));
  const field = { degree: degree === null ? (kind === "VESTA20H" ? 8 : "") : degree, coefficients: kind === "VESTA20H" ? "VESTA20H" : null };
  field.power_law = K === null ? (kind === "kaula" ? { K: "" } : null) : { K };   // Kaula without K: the API names it
  return field;
}
const fieldId = (path) => "f-" + path.replace(/\./g, "-");
const errId = (path) => "err-" + (path || "form").replace(/\./g, "-");
const form = $("#job-form");
const fieldPaths = new Set(), groupPaths = new Set();
let preset = null;           // the scenario JSON loaded from the preset (fields not in the form are kept)
let lastGrids = {};

function buildForm() {
  for (const g of GROUPS) {
    const fs = el("fieldset", { "data-group": g.path });
    fs.append(el("legend", { text: g.legend }));
    if (g.path) { fs.append(el("div", { class: "group-err", id: errId(g.path), "data-path": g.path })); groupPaths.add(g.path); }
    for (const s of g.subgroups || []) { fs.append(el("div", { class: "group-err", id: errId(s), "data-path": s })); groupPaths.add(s); }
    const box = el("div", { class: "fields" });
    for (const [path, label, type] of g.fields) {
      const id = fieldId(path);
      let input;
      if (type === "preset") input = el("select", { id, name: path });
      else if (Array.isArray(type)) input = el("select", { id, name: path }, ...type.map((o) => el("option", { value: o, text: o })));
      else if (type === "checkbox") input = el("input", { id, name: path, type: "checkbox" });
      else if (type === "truthfield") {
        input = el("select", { id, name: path }, ...TRUTH_FIELDS.map(([v, t]) => el("option", { value: v, text: t })));
      } else if (type === "truth") {
        input = el("span", { id }, ...TRUTH_TERMS.map(([c, label]) =>
          el("label", { style: "display:inline;margin-right:0.6rem;color:inherit" }, el("input", { type: "checkbox", id: `${id}-${c}`, value: c }), ` ${label}`)));
      } else {
        input = el("input", { id, name: path, type: "text", inputmode: type === "text" ? "text" : "decimal", autocomplete: "off", spellcheck: "false" });
      }
      input.dataset.kind = Array.isArray(type) ? "select" : type;
      input.dataset.path = path;
      box.append(el("div", { class: "field", "data-field": path },
        el("label", { for: id, text: label }), input, el("div", { class: "err", id: errId(path), "aria-live": "polite" })));
      fieldPaths.add(path);
    }
    fs.append(box);
    form.append(fs);
  }
  form.append(
    el("div", { class: "group-err", id: errId(""), role: "alert" }),
    el("div", { class: "form-actions" },
      el("button", { class: "primary", type: "submit", id: "submit-job", text: "Run job" }),
      el("button", { type: "button", id: "reset-form", text: "Reset to preset" }),
      el("span", { id: "cost", class: "muted" })));
  $(`#${fieldId("estimate_J3")}`).addEventListener("change", syncJ3);
  $(`#${fieldId("truth.field")}`).addEventListener("change", syncTruthField);
  $(`#${fieldId("preset")}`).addEventListener("change", (e) => loadPreset(e.target.value));
  $("#reset-form").addEventListener("click", () => loadPreset($(`#${fieldId("preset")}`).value));
  form.addEventListener("input", updateCost);
  form.addEventListener("submit", submit);
}

function getPath(obj, path) { return path.split(".").reduce((o, k) => (o === null || o === undefined ? undefined : o[k]), obj); }
function setPath(obj, path, value) {
  const keys = path.split(".");
  let o = obj;
  keys.slice(0, -1).forEach((k, i) => {
    if (o[k] === undefined || o[k] === null) o[k] = /^\d+$/.test(keys[i + 1]) ? [] : {};
    o = o[k];
  });
  o[keys[keys.length - 1]] = value;
}

function syncJ3() {
  const on = $(`#${fieldId("estimate_J3")}`).checked;
  for (const k of ["min", "max", "count", "spacing"]) {
    const inp = $(`#${fieldId(`mmae.grids.J3.${k}`)}`);
    inp.disabled = !on;
    inp.closest(".field").style.opacity = on ? "1" : "0.45";
  }
  updateCost();
}

function fill(s) {
  for (const path of fieldPaths) {
    const inp = document.getElementById(fieldId(path));
    if (!inp || path === "preset") continue;
    if (path === "estimate_J3") { inp.checked = !!(s.mmae && s.mmae.grids && s.mmae.grids.J3); continue; }
    if (path === "truth.coefficients") {
      const t = (s.truth && s.truth.coefficients) || [];
      for (const [c] of TRUTH_TERMS) $(`#${fieldId(path)}-${c}`).checked = t.includes(c);
      continue;
    }
    if (path === "truth.field") {
      const kind = truthFieldKind(s.truth && s.truth.field);
      inp.querySelector('option[value="preset"]').disabled = kind !== "preset";
      inp.value = kind;
      continue;
    }
    let v = getPath(s, path);
    if (v === undefined && path.startsWith("mmae.grids.J3.")) v = { min: -1e-2, max: -1e-4, count: 20, spacing: "log" }[path.split(".").pop()];
    // 0.12000000000000002 -> 0.12: twelve significant digits are plenty for a form
    inp.value = v === null || v === undefined ? "" : (typeof v === "number" ? String(Number(v.toPrecision(12))) : String(v));
  }
  syncJ3();
  syncTruthField();
  clearErrors();
}

async function loadPresets() {
  const sel = $(`#${fieldId("preset")}`);
  try {
    const names = (await api("/api/presets")).map((p) => p.name);    // [PresetInfo]
    sel.replaceChildren(...names.map((n) => el("option", { value: n, text: n })));
    const want = names.includes("vesta-j2") ? "vesta-j2" : names[0];
    sel.value = want;
    await loadPreset(want);
  } catch (e) {
    showError($("#page-error"), e);
  }
}

async function loadPreset(name) {
  try {
    const r = await api(`/api/presets/${encodeURIComponent(name)}`);
    preset = r && r.scenario && r.scenario.orbits ? r.scenario : r;
    lastGrids = JSON.parse(JSON.stringify(preset.mmae.grids));
    fill(preset);
    updateCost();
  } catch (e) {
    showError($("#page-error"), e);
  }
}

function readValue(inp) {
  const kind = inp.dataset.kind, raw = inp.value.trim();
  if (kind === "text" || kind === "select") return raw;
  if (kind === "optnum" && raw === "") return null;
  if (raw === "") return raw;                       // the API names the missing value
  const v = Number(raw);
  if (!Number.isFinite(v)) return raw;              // the API says "must be a valid number"
  return v;
}

function buildScenario() {
  const s = JSON.parse(JSON.stringify(preset || {}));
  for (const path of fieldPaths) {
    if (["preset", "estimate_J3", "trials", "seed"].includes(path)) continue;
    if (path === "truth.coefficients") {
      setPath(s, path, TRUTH_TERMS.map(([c]) => c).filter((c) => $(`#${fieldId(path)}-${c}`).checked));
      continue;
    }
    if (path.startsWith("mmae.grids.J3.") && !$(`#${fieldId("estimate_J3")}`).checked) continue;
    if (path.startsWith("truth.field")) continue;                  // readTruthField, below
    setPath(s, path, readValue(document.getElementById(fieldId(path))));
  }
  const tf = readTruthField();
  if (tf !== undefined) { s.truth = s.truth || {}; s.truth.field = tf; }
  if (!$(`#${fieldId("estimate_J3")}`).checked && s.mmae && s.mmae.grids) delete s.mmae.grids.J3;
  // the truth's noise: both blank = null (the filter's R); one blank = that variance is the filter's
  const tn = s.truth && s.truth.measurement_noise;
  if (tn) {
    for (const k of Object.keys(tn)) if (tn[k] === null) delete tn[k];
    if (Object.keys(tn).length === 0) s.truth.measurement_noise = null;
  }
  const trials = readValue($(`#${fieldId("trials")}`)), seed = readValue($(`#${fieldId("seed")}`));
  s.trials = trials; s.seed = seed;
  return { scenario: s, trials, seed };
}

function updateCost() {
  try {
    const { scenario: s, trials } = buildScenario();
    const hyps = Object.values(s.mmae.grids).reduce((p, g) => p * (Number(g.count) || 0), 1);
    const cost = (Number(trials) || 0) * hyps * (Number(s.steps) || 0);
    $("#cost").textContent = Number.isFinite(cost) && cost > 0
      ? `${hyps.toLocaleString()} hypotheses × ${s.steps} steps × ${trials} trials = ${cost.toLocaleString()} hypothesis-steps`
      : "";
  } catch { $("#cost").textContent = ""; }
}

// ---- validation messages from the API, shown beside the field at fault
function clearErrors() {
  form.querySelectorAll(".err, .group-err").forEach((e) => { e.textContent = ""; });
  form.querySelectorAll(".invalid").forEach((e) => e.classList.remove("invalid"));
}

// The API names the field of each error in `field` (a dotted path built from its loc):
// the error goes beside the deepest form element bound to that path or to a prefix of it.
function placeError(path, msg) {
  const parts = path ? path.split(".") : [];
  for (let n = parts.length; n >= 0; n--) {
    const c = parts.slice(0, n).join(".");
    if (!(fieldPaths.has(c) || groupPaths.has(c) || c === "")) continue;
    const box = document.getElementById(errId(c));
    if (!box) continue;
    box.textContent = box.textContent ? `${box.textContent} ${msg}` : msg;
    const inp = document.getElementById(fieldId(c));
    if (inp) inp.classList.add("invalid");
    return c;
  }
  return "";
}

function labelOf(path) {
  for (const g of GROUPS) for (const [p, label] of g.fields) if (p === path) return `${g.legend} – ${label}`;
  for (const g of GROUPS) if (g.path === path) return g.legend;
  return path || "job";
}

function formPath(field) {
  // "scenario.orbits.0.e" -> "orbits.0.e"; the job's own fields ("trials", "seed") keep their names
  return field.replace(/^scenario\.?/, "");
}

function showValidation(err) {
  clearErrors();
  const summary = [];
  if (err.status === 422 && Array.isArray(err.detail)) {
    for (const d of err.detail) {
      const msg = plainMessage(d.msg);
      const where = placeError(formPath(d.field), msg);
      summary.push(where ? `${labelOf(where)}: ${msg}` : `${d.field}: ${msg}`);
    }
  } else {
    summary.push(err.message);
  }
  const top = document.getElementById(errId(""));
  top.textContent = `The job was not accepted. ${summary.join(" · ")}`;
  const first = form.querySelector(".invalid") || form.querySelector(".group-err:not(:empty)");
  if (first && first.scrollIntoView) first.scrollIntoView({ block: "center", behavior: "instant" });
}

async function submit(ev) {
  ev.preventDefault();
  clearErrors();
  const btn = $("#submit-job");
  btn.disabled = true; btn.textContent = "Submitting…";
  try {
    const body = buildScenario();
    const job = await api("/api/jobs", { method: "POST", body });
    location.href = job.dashboard_url;
  } catch (e) {
    if (e.status === 422 || e.status === 400 || e.status === 413) showValidation(e);
    else document.getElementById(errId("")).textContent = e.message;
    btn.disabled = false; btn.textContent = "Run job";
  }
}

buildForm();
loadPresets();
refreshList();
