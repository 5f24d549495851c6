// Body page: the paper's Figures 1 and 2 (gravity field with exaggerated non-central terms
// and the maps of alpha), computed by the engine for any body and grid; a rotating, triaxial
// body adds the degree-2 tesseral term (C22, S22), drawn at the body's rotation angle W.
import { $, el, api, fmt, showError, figure, baseLayout, axis, logAxis, plainMessage, COLORS } from "/static/common.js";

const main = document.getElementById("main");
document.querySelector('[data-nav="body"]').classList.add("active");

const FIELDS = [
  ["mu", "μ (km³/s²)", "17.2883"],
  ["radius", "Reference radius (km)", "261.385"],
  ["J2", "J₂", "0.031779"],
  ["J3", "J₃", "-0.00331055"],
  ["C22", "C₂₂ (unnormalised)", "0"],
  ["S22", "S₂₂ (unnormalised)", "0"],
  ["extent_radii", "Half-width (body radii)", "3"],
  ["n", "Grid points per axis", "101"],
  ["exaggeration", "Exaggeration of J₂, J₃, C₂₂, S₂₂ in Figure 1", "50"],
];
const DEG = 180 / Math.PI;

const form = el("form", { id: "field-form", class: "job-form", novalidate: true },
  el("fieldset", {},
    el("legend", { text: "Body and grid" }),
    el("div", { class: "fields" },
      el("div", { class: "field" }, el("label", { for: "b-body", text: "Body" }), el("select", { id: "b-body" }, el("option", { value: "", text: "custom" }))),
      ...FIELDS.map(([k, label, v]) => el("div", { class: "field" },
        el("label", { for: `b-${k}`, text: label }),
        el("input", { id: `b-${k}`, name: k, type: "text", inputmode: "decimal", value: v }),
        el("div", { class: "err", id: `err-b-${k}` }))),
      el("div", { class: "field" }, el("label", { for: "b-plane", text: "Plane" }),
        el("select", { id: "b-plane", name: "plane" }, ...["xz", "xy", "yz"].map((p) => el("option", { value: p, text: `${p[0]}–${p[1]} plane` }))),
        el("div", { class: "err", id: "err-b-plane" })),
      el("div", { class: "field" }, el("label", { for: "b-angle_deg", text: "Rotation angle W (deg)" }),
        el("input", { id: "b-angle_deg", name: "angle_deg", type: "range", min: "0", max: "360", step: "1", value: "0", style: "width: 100%" }),
        el("div", { id: "b-angle-info", class: "muted", style: "font-size: 0.78rem" }),
        el("div", { class: "err", id: "err-b-angle_deg" }))),
    el("p", { id: "b-source", class: "hint" }),
    el("div", { class: "form-actions" }, el("button", { class: "primary", type: "submit", text: "Compute maps" }), el("span", { id: "field-info", class: "muted" }))));

main.append(
  el("h1", { text: "Gravity field and α maps of a body" }),
  el("p", { class: "hint", text: "Figure 1 of the paper shows the acceleration magnitude with the zonal terms exaggerated so the asymmetry is visible; Figure 2 shows α_j = |a_j| / Σ|a_i| (two-body, J₂, J₃) without exaggeration. The engine computes both on a grid in one plane; the body itself is masked. A real asteroid turns and is triaxial: its degree-2 tesseral term (C₂₂, S₂₂, unnormalised at the reference radius) joins the sum and gets its own α map. The maps are drawn in the inertial frame (z along the spin axis) with the body turned by W = W₀ + ω t; at W = 0 this is the body-fixed frame, and a zonal field looks the same at every W. In the x–y plane a dotted line marks the body's x axis (its prime meridian)." }),
  el("div", { id: "page-error", class: "banner error hidden", role: "alert" }),
  el("section", { class: "card" }, form),
  el("div", { class: "figs", id: "body-figs" }));

const bodies = new Map();                     // key -> {key, body: {name, mu, …, omega, W0}, source}
async function loadBodies() {
  try {
    for (const b of await api("/api/bodies")) bodies.set(b.key, b);
    const sel = $("#b-body");
    for (const [key, b] of bodies) sel.append(el("option", { value: key, text: b.body.name }));
    if (bodies.has("vesta")) { sel.value = "vesta"; useBody("vesta"); }
  } catch (e) { showError($("#page-error"), e); }
}
function useBody(key) {
  const entry = bodies.get(key);
  showSource(entry);
  if (!entry) return;
  const b = entry.body;
  for (const k of ["mu", "radius", "J2", "J3", "C22", "S22"]) $(`#b-${k}`).value = String(b[k] ?? 0);  // null: no value given
  $("#b-angle_deg").value = String((((b.W0 || 0) * DEG) % 360 + 360) % 360);
  angleInfo();
}
function showSource(entry) {
  $("#b-source").textContent = entry ? `Values: ${entry.source}` : "Values: your own (custom body).";
}
// W = W0 + ω t: with the selected body's spin, the angle is also a time since its prime meridian was at W0
function angleInfo() {
  const W = Number($("#b-angle_deg").value);
  const entry = bodies.get($("#b-body").value);
  const omega = entry ? entry.body.omega : 0, W0 = entry ? (entry.body.W0 || 0) * DEG : 0;
  let text = `W = ${W}°` + (W === 0 ? " (body-fixed frame)" : "");
  if (omega > 0) {
    const period = 360 / (omega * DEG);            // s
    const t = ((((W - W0) % 360) + 360) % 360) / (omega * DEG);
    text += `, t = ${fmt(t / 3600, 4)} h after W₀ (period ${fmt(period / 3600, 4)} h)`;
  }
  $("#b-angle-info").textContent = text;
}
$("#b-body").addEventListener("change", (e) => { useBody(e.target.value); compute(); });
for (const k of ["mu", "radius", "J2", "J3", "C22", "S22"]) {   // an edited value is no longer the listed body's
  $(`#b-${k}`).addEventListener("input", () => { $("#b-body").value = ""; showSource(null); angleInfo(); });
}
$("#b-angle_deg").addEventListener("input", angleInfo);
$("#b-angle_deg").addEventListener("change", () => compute());

const figs = {};
function fig(id, title, cls = "square") {
  if (!figs[id]) figs[id] = figure($("#body-figs"), { id, title, cls });
  return figs[id];
}
function dropFig(id) {                       // a map the current body does not have (the tesseral ones)
  if (figs[id]) { Plotly.purge(figs[id].gd); figs[id].card.remove(); delete figs[id]; }
}

async function compute(ev) {
  if (ev) ev.preventDefault();
  form.querySelectorAll(".err").forEach((e) => { e.textContent = ""; });
  form.querySelectorAll(".invalid").forEach((e) => e.classList.remove("invalid"));
  showError($("#page-error"), null);
  const q = new URLSearchParams();
  for (const [k] of FIELDS) q.set(k, $(`#b-${k}`).value.trim());
  q.set("plane", $("#b-plane").value);
  q.set("angle_deg", $("#b-angle_deg").value);
  let d;
  $("#field-info").textContent = "computing…";
  try {
    d = await api(`/api/bodies/field?${q}`);
  } catch (e) {
    $("#field-info").textContent = "";
    if (e.status === 422) {                  // each error names its query parameter in `field`
      for (const item of e.detail) {
        const box = document.getElementById(`err-b-${item.field}`);
        if (box) { box.textContent = plainMessage(item.msg); $(`#b-${item.field}`).classList.add("invalid"); }
      }
    }
    showError($("#page-error"), e);
    return;
  }
  const name = bodies.get($("#b-body").value)?.body.name || "custom body";
  const [a1, a2] = d.plane.split("");
  const R = d.radius;
  const tesseral = Boolean(d.alpha_22);
  const W = d.angle_deg ?? 0;
  const circle = [{ type: "circle", xref: "x", yref: "y", x0: -R, x1: R, y0: -R, y1: R, fillcolor: "#cdbf9e", line: { color: "#6b5d43", width: 1 } }];
  if (tesseral && d.plane === "xy") {          // the body's x axis (prime meridian), turned by W
    const c = Math.cos(W / DEG), s = Math.sin(W / DEG);
    circle.push({ type: "line", xref: "x", yref: "y", x0: -R * c, y0: -R * s, x1: R * c, y1: R * s, line: { color: "#6b5d43", width: 2, dash: "dot" } });
  }
  const lay = (title) => baseLayout(title, {
    xaxis: axis(`${a1} (km)`, { constrain: "domain" }), yaxis: axis(`${a2} (km)`, { scaleanchor: "x", constrain: "domain" }),
    shapes: circle, margin: { l: 70, r: 20, t: 44, b: 50 },
  });
  const ex = d.exaggeration ?? Number($("#b-exaggeration").value);
  const base = { x: d.axis1, y: d.axis2, hoverongaps: false };
  const bodyTrace = { name: `${name} (R = ${fmt(R)} km)`, x: [null], y: [null], mode: "markers", marker: { symbol: "circle", size: 12, color: "#cdbf9e", line: { color: "#6b5d43", width: 1 } } };
  const atW = `, W = ${fmt(W)}°`;              // the tesseral titles are short: the angle must stay visible
  $("#field-info").textContent = `${d.axis1.length} × ${d.axis2.length} grid, ${d.plane} plane` + (tesseral ? `, inertial frame at W = ${fmt(W)}°` : "");

  fig("field-g", "Gravity field").plot([
    { ...base, type: "contour", name: "|g|", showlegend: true, z: d.g_total, colorscale: "Viridis", ncontours: 30, contours: { coloring: "heatmap" }, line: { width: 0.5 }, colorbar: { title: { text: "|g| (km/s²)", side: "right" }, exponentformat: "e" } },
    bodyTrace,
  ], lay(tesseral ? `Figure 1: |g| around ${name}, J₂, J₃, C₂₂, S₂₂ ×${fmt(ex)}${atW}`
    : `Figure 1: gravitational acceleration |g| around ${name}, J₂ and J₃ exaggerated ×${fmt(ex)}`));

  for (const [id, key, label] of [["alpha-J2", "alpha_J2", "J₂"], ["alpha-J3", "alpha_J3", "J₃"], ["alpha-22", "alpha_22", "C₂₂, S₂₂"]]) {
    if (!d[key]) { dropFig(`field-${id}`); continue; }
    fig(`field-${id}`, `alpha ${label}`).plot([
      { ...base, type: "heatmap", name: `α of ${label}`, showlegend: true, z: d[key], colorscale: "Jet", colorbar: { title: { text: `α (${label}), dimensionless`, side: "right" }, exponentformat: "e" } },
      bodyTrace,
    ], lay(tesseral ? `Figure 2: α of ${label} around ${name}${atW}`
      : `Figure 2: α map, relative strength of the ${label} acceleration around ${name}`));
  }
  for (const [id, key, label, trace] of [["gJ2", "g_J2", "J₂", "|a_J2|"], ["g22", "g_22", "C₂₂, S₂₂", "|a_22|"]]) {
    if (!d[key]) { dropFig(`field-${id}`); continue; }
    fig(`field-${id}`, `${label} acceleration`).plot([
      { ...base, type: "heatmap", name: trace, showlegend: true, z: d[key], colorscale: "Cividis", colorbar: { title: { text: `${trace} (km/s²)`, side: "right" }, exponentformat: "e" } },
      bodyTrace,
    ], lay(tesseral ? `|a| of the ${label} term around ${name} (not exaggerated)${atW}`
      : `Magnitude of the ${label} perturbing acceleration around ${name} (not exaggerated)`));
  }
}

form.addEventListener("submit", compute);
loadBodies().then(() => compute());

// --- a degree-N field (issue 29): VESTA20H, an inline table or a Kaula draw -------------------
// POST /api/bodies/field-sh returns |g| of the whole field (its non-central part exaggerated),
// |a| of the non-central part, alpha and |a| per degree (the first few on their own, the rest
// together) and the field's degree-variance spectrum; each 422 names its input (`field`).
const SH_GRID = [
  ["extent_radii", "Half-width (reference radii)", "3"],
  ["n", "Grid points per axis", "61"],
  ["exaggeration", "Exaggeration of the non-central part in Figure 1", "20"],
  ["split_degree", "Own α map up to degree", "4"],
];
const SH_KIND = { VESTA20H: "VESTA20H (Konopliv et al. 2014), to degree ≤ 8", kaula: "Kaula draw (σₙ = K / n²)", table: "Inline table (normalised C̄, S̄)" };
const shInput = (k, label, v, attrs = {}) => el("div", { class: "field", "data-kind": attrs.kind },
  el("label", { for: `sh-${k}`, text: label }),
  attrs.area ? el("textarea", { id: `sh-${k}`, rows: "5", spellcheck: "false", text: v })
    : el("input", { id: `sh-${k}`, type: "text", inputmode: "decimal", value: v }),
  el("div", { class: "err", id: `err-sh-${k}` }));
const shForm = el("form", { id: "sh-form", class: "job-form", novalidate: true },
  el("fieldset", {},
    el("legend", { text: "A degree-N field" }),
    el("div", { class: "fields" },
      el("div", { class: "field" }, el("label", { for: "sh-kind", text: "Field" }),
        el("select", { id: "sh-kind" }, ...Object.entries(SH_KIND).map(([v, t]) => el("option", { value: v, text: t }))),
        el("div", { class: "err", id: "err-sh-kind" })),
      shInput("degree", "Degree N", "8"),
      shInput("K", "K", "0.01", { kind: "kaula" }),
      shInput("seed", "Seed", "0", { kind: "kaula" }),
      shInput("mu", "μ (km³/s²; empty: the table's or Vesta's)", ""),
      shInput("radius", "Reference radius (km; empty: the table's or Vesta's)", ""),
      shInput("table", "Table {\"C\": [[…]], \"S\": [[…]], \"radius\": km}", '{"C": [[1], [0, 0], [-0.0318, 0, 0.0042]], "S": [[0], [0, 0], [0, 0, 0.0011]]}', { kind: "table", area: true }),
      ...SH_GRID.map(([k, label, v]) => shInput(k, label, v)),
      el("div", { class: "field" }, el("label", { for: "sh-plane", text: "Plane" }),
        el("select", { id: "sh-plane" }, ...["xz", "xy", "yz"].map((p) => el("option", { value: p, text: `${p[0]}–${p[1]} plane` }))),
        el("div", { class: "err", id: "err-sh-plane" })),
      shInput("angle_deg", "Rotation angle W (deg)", "0")),
    el("div", { class: "form-actions" }, el("button", { class: "primary", type: "submit", text: "Compute degree-N maps" }), el("span", { id: "sh-info", class: "muted" }))));

main.append(
  el("h2", { text: "A degree-N field" }),
  el("p", { class: "hint", text: "A real field is more than J₂, J₃, C₂₂ and S₂₂. Choose a published table (VESTA20H, to degree 8), a table of your own (4-π normalised C̄ₙₘ, S̄ₙₘ without the Condon–Shortley phase, C̄₀₀ the central term), or a Kaula-rule draw (every C̄ₙₘ, S̄ₙₘ of degree n ≥ 2 drawn with σ = K / n², seeded). Figure 1 shows |g| with the non-central part exaggerated; the α maps give each degree's share |aₙ| / Σ|aᵢ| (the degrees above the chosen one together); the spectrum is the RMS coefficient per degree." }),
  el("div", { id: "sh-error", class: "banner error hidden", role: "alert" }),
  el("section", { class: "card" }, shForm),
  el("section", { class: "card hidden", id: "sh-values" }),
  el("div", { class: "figs", id: "sh-figs" }));

// the inputs a field kind does not use are hidden (and not sent)
function shKindChanged() {
  const kind = $("#sh-kind").value;
  shForm.querySelectorAll("[data-kind]").forEach((f) => f.classList.toggle("hidden", f.dataset.kind !== kind));
  const deg = $("#sh-degree");
  deg.closest(".field").classList.toggle("hidden", kind === "table");
  if (kind === "VESTA20H" && Number(deg.value) > 8) deg.value = "8";
}
$("#sh-kind").addEventListener("change", shKindChanged);
shKindChanged();

const shFigs = {};
function shFig(id, title, cls = "square") {
  if (!shFigs[id]) shFigs[id] = figure($("#sh-figs"), { id, title, cls });
  return shFigs[id];
}
function shDrop(keep) {                      // the per-degree maps a new field does not have
  for (const id of Object.keys(shFigs)) {
    if (!keep.has(id)) { Plotly.purge(shFigs[id].gd); shFigs[id].card.remove(); delete shFigs[id]; }
  }
}
const num = (id) => { const v = $(`#sh-${id}`).value.trim(); return v === "" ? null : Number(v); };
const raw = (id) => { const v = $(`#sh-${id}`).value.trim(); return v === "" ? null : (Number.isFinite(Number(v)) ? Number(v) : v); };

function shRequest() {
  const kind = $("#sh-kind").value;
  let field;
  if (kind === "VESTA20H") field = { kind, degree: raw("degree") };
  else if (kind === "kaula") field = { kind, K: raw("K"), degree: raw("degree"), seed: raw("seed") };
  else {
    let t;
    try { t = JSON.parse($("#sh-table").value); } catch (e) { return { error: `the table is not JSON: ${e.message}` }; }
    field = { kind, ...t };
  }
  const body = { field, plane: $("#sh-plane").value };
  for (const k of ["mu", "radius"]) if (num(k) !== null) body[k] = raw(k);
  for (const [k] of SH_GRID) body[k] = raw(k);
  body.angle_deg = raw("angle_deg");
  return { body };
}
// a 422's `field` ("field.kaula.degree", "field.C", "n") to the input that holds it
function shInputOf(field) {
  const parts = String(field).split(".");
  if (parts[0] !== "field") return parts[0];
  const leaf = parts.find((p) => ["C", "S", "radius"].includes(p)) ? "table" : parts[parts.length > 2 ? 2 : 1];
  return { degree: "degree", K: "K", seed: "seed", kind: "kind" }[leaf] || (leaf === "table" ? "table" : "kind");
}

async function computeSh(ev) {
  if (ev) ev.preventDefault();
  shForm.querySelectorAll(".err").forEach((e) => { e.textContent = ""; });
  shForm.querySelectorAll(".invalid").forEach((e) => e.classList.remove("invalid"));
  showError($("#sh-error"), null);
  const { body, error } = shRequest();
  if (error) { $("#err-sh-table").textContent = error; $("#sh-table").classList.add("invalid"); return; }
  $("#sh-info").textContent = "computing…";
  let d;
  try {
    d = await api("/api/bodies/field-sh", { method: "POST", body });
  } catch (e) {
    $("#sh-info").textContent = "";
    if (e.status === 422 && Array.isArray(e.detail)) {
      for (const item of e.detail) {
        const id = shInputOf(item.field), box = document.getElementById(`err-sh-${id}`);
        if (box) { box.textContent = `${item.field}: ${plainMessage(item.msg)}`; $(`#sh-${id}`).classList.add("invalid"); }
      }
    }
    showError($("#sh-error"), e);
    return;
  }
  drawSh(d);
}

function drawSh(d) {
  const [a1, a2] = d.plane.split("");
  const R = d.radius;
  const circle = [{ type: "circle", xref: "x", yref: "y", x0: -R, x1: R, y0: -R, y1: R, fillcolor: "#cdbf9e", line: { color: "#6b5d43", width: 1 } }];
  const lay = (title) => baseLayout(title, {
    xaxis: axis(`${a1} (km)`, { constrain: "domain" }), yaxis: axis(`${a2} (km)`, { scaleanchor: "x", constrain: "domain" }),
    shapes: circle, margin: { l: 70, r: 20, t: 44, b: 50 },
  });
  const base = { x: d.axis1, y: d.axis2, hoverongaps: false };
  const name = d.source;
  const atW = d.angle_deg ? `, W = ${fmt(d.angle_deg)}°` : "";
  const keep = new Set(["sh-g", "sh-nc", "sh-spectrum"]);
  $("#sh-info").textContent = `${d.axis1.length} × ${d.axis2.length} grid, ${d.plane} plane, degree ${d.degree}`;

  shFig("sh-g", "Degree-N field").plot([
    { ...base, type: "contour", name: "|g|", showlegend: true, z: d.g_total, colorscale: "Viridis", ncontours: 30, contours: { coloring: "heatmap" }, line: { width: 0.5 }, colorbar: { title: { text: "|g| (km/s²)", side: "right" }, exponentformat: "e" } },
  ], lay(`Figure 1: |g|, degree ${d.degree}, non-central part ×${fmt(d.exaggeration)}${atW}`));
  shFig("sh-nc", "Non-central part").plot([
    { ...base, type: "heatmap", name: "|a − a₀|", showlegend: true, z: d.g_noncentral, colorscale: "Cividis", colorbar: { title: { text: "|a_non-central| (km/s²)", side: "right" }, exponentformat: "e" } },
  ], lay(`|a| of the non-central part (degrees 1–${d.degree}), not exaggerated${atW}`));
  for (const t of d.terms) {
    const id = `sh-alpha-${t.key}`;
    keep.add(id);
    shFig(id, `alpha ${t.label}`).plot([
      { ...base, type: "heatmap", name: `α of ${t.label}`, showlegend: true, z: d.alpha[t.key], colorscale: "Jet", colorbar: { title: { text: `α (${t.label})`, side: "right" }, exponentformat: "e" } },
    ], lay(`Figure 2: α of ${t.label}${atW}`));
  }
  const n = d.spectrum.degrees, rms = d.spectrum.rms;
  const pos = n.map((k, i) => [k, rms[i]]).filter(([, v]) => v > 0);
  const traces = [{ type: "scatter", mode: "lines+markers", name: "RMS coefficient per degree", x: pos.map((p) => p[0]), y: pos.map((p) => p[1]), line: { color: COLORS[0] } }];
  if (d.kaula_K) traces.push({ type: "scatter", mode: "lines", name: `Kaula rule K / n², K = ${fmt(d.kaula_K)}`, x: pos.map((p) => p[0]), y: pos.map((p) => d.kaula_K / (p[0] * p[0])), line: { color: COLORS[1], dash: "dash" } });
  shFig("sh-spectrum", "Spectrum", "").plot(traces, baseLayout(`Spectrum: RMS coefficient √(Σₘ(C̄ₙₘ² + S̄ₙₘ²) / (2n+1)) per degree`, {
    xaxis: logAxis("degree n"), yaxis: logAxis("RMS normalised coefficient"),
  }));
  shDrop(keep);
  showShValues(d);
}

function mapMax(z) { let m = -Infinity; for (const row of z) for (const v of row) if (v !== null && v > m) m = v; return m; }
function showShValues(d) {
  const box = $("#sh-values");
  const rows = [["Field", d.source], ["Degree N", String(d.degree)], ["μ (km³/s²)", fmt(d.mu, 8)], ["Reference radius (km)", fmt(d.radius, 6)],
    ["max |a_non-central| / |a_central| on the grid", fmt(d.max.g_noncentral_over_central, 4)],
    ...d.terms.map((t) => [`max α of ${t.label}`, fmt(mapMax(d.alpha[t.key]), 4)])];
  box.replaceChildren(el("h3", { text: "Values" }), el("table", { id: "sh-values-table", class: "values" },
    el("tbody", {}, ...rows.map(([k, v]) => el("tr", {}, el("th", { text: k }), el("td", { text: v }))))));
  box.classList.remove("hidden");
}

shForm.addEventListener("submit", computeSh);
