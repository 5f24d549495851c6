// Body page: the paper's Figures 1 and 2 (gravity field with exaggerated zonal terms and
// the maps of alpha), computed by the engine for any body and grid.
import { $, el, api, fmt, showError, figure, baseLayout, axis, plainMessage } from "/static/common.js";

const main = document.getElementById("main");
document.querySelector('[data-nav="body"]').classList.add("active");

const FIELDS = [
  ["mu", "μ (km³/s²)", "17.2883"],
  ["radius", "Reference radius (km)", "261.385"],
  ["J2", "J₂", "0.031779"],
  ["J3", "J₃", "-0.00331055"],
  ["extent_radii", "Half-width (body radii)", "3"],
  ["n", "Grid points per axis", "101"],
  ["exaggeration", "Exaggeration of J₂, J₃ in Figure 1", "50"],
];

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
        el("div", { class: "err", id: "err-b-plane" }))),
    el("div", { class: "form-actions" }, el("button", { class: "primary", type: "submit", text: "Compute maps" }), el("span", { id: "field-info", class: "muted" }))));

main.append(
  el("h1", { text: "Gravity field and α maps of a body" }),
  el("p", { class: "hint", text: "Figure 1 of the paper shows the acceleration magnitude with the zonal terms exaggerated so the asymmetry is visible; Figure 2 shows α_j = |a_j| / Σ|a_i| (two-body, J₂, J₃) without exaggeration. The engine computes both on a grid in one plane of the body frame; the body itself is masked." }),
  el("div", { id: "page-error", class: "banner error hidden", role: "alert" }),
  el("section", { class: "card" }, form),
  el("div", { class: "figs", id: "body-figs" }));

const bodies = new Map();
async function loadBodies() {
  try {
    for (const { name } of await api("/api/presets")) {          // [{name, body, ...}]
      const s = await api(`/api/presets/${encodeURIComponent(name)}`);  // a scenario
      if (!bodies.has(s.body.name)) bodies.set(s.body.name, s.body);
    }
    const sel = $("#b-body");
    for (const name of bodies.keys()) sel.append(el("option", { value: name, text: name }));
    if (bodies.has("Vesta")) { sel.value = "Vesta"; useBody("Vesta"); }
  } catch (e) { showError($("#page-error"), e); }
}
function useBody(name) {
  const b = bodies.get(name);
  if (!b) return;
  for (const k of ["mu", "radius", "J2", "J3"]) $(`#b-${k}`).value = String(b[k]);
}
$("#b-body").addEventListener("change", (e) => { useBody(e.target.value); compute(); });

const figs = {};
function fig(id, title, cls = "square") {
  if (!figs[id]) figs[id] = figure($("#body-figs"), { id, title, cls });
  return figs[id];
}

async function compute(ev) {
  if (ev) ev.preventDefault();
  form.querySelectorAll(".err").forEach((e) => { e.textContent = ""; });
  form.querySelectorAll(".invalid").forEach((e) => e.classList.remove("invalid"));
  showError($("#page-error"), null);
  const q = new URLSearchParams();
  for (const [k] of FIELDS) q.set(k, $(`#b-${k}`).value.trim());
  q.set("plane", $("#b-plane").value);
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
  const name = $("#b-body").value || "custom body";
  const [a1, a2] = d.plane.split("");
  const R = d.radius;
  const circle = [{ type: "circle", xref: "x", yref: "y", x0: -R, x1: R, y0: -R, y1: R, fillcolor: "#cdbf9e", line: { color: "#6b5d43", width: 1 } }];
  const lay = (title) => baseLayout(title, {
    xaxis: axis(`${a1} (km)`, { constrain: "domain" }), yaxis: axis(`${a2} (km)`, { scaleanchor: "x", constrain: "domain" }),
    shapes: circle, margin: { l: 70, r: 20, t: 44, b: 50 },
  });
  const ex = d.exaggeration ?? Number($("#b-exaggeration").value);
  const base = { x: d.axis1, y: d.axis2, hoverongaps: false };
  const bodyTrace = { name: `${name} (R = ${fmt(R)} km)`, x: [null], y: [null], mode: "markers", marker: { symbol: "circle", size: 12, color: "#cdbf9e", line: { color: "#6b5d43", width: 1 } } };
  $("#field-info").textContent = `${d.axis1.length} × ${d.axis2.length} grid, ${d.plane} plane`;

  fig("field-g", "Gravity field").plot([
    { ...base, type: "contour", name: "|g|", showlegend: true, z: d.g_total, colorscale: "Viridis", ncontours: 30, contours: { coloring: "heatmap" }, line: { width: 0.5 }, colorbar: { title: { text: "|g| (km/s²)", side: "right" }, exponentformat: "e" } },
    bodyTrace,
  ], lay(`Figure 1: gravitational acceleration |g| around ${name}, J₂ and J₃ exaggerated ×${fmt(ex)}`));

  for (const [id, key, label] of [["alpha-J2", "alpha_J2", "J₂"], ["alpha-J3", "alpha_J3", "J₃"]]) {
    if (!d[key]) continue;
    fig(`field-${id}`, `alpha ${label}`).plot([
      { ...base, type: "heatmap", name: `α of ${label}`, showlegend: true, z: d[key], colorscale: "Jet", colorbar: { title: { text: `α (${label}), dimensionless`, side: "right" }, exponentformat: "e" } },
      bodyTrace,
    ], lay(`Figure 2: α map, relative strength of the ${label} acceleration around ${name}`));
  }
  if (d.g_J2) {
    fig("field-gJ2", "J2 acceleration").plot([
      { ...base, type: "heatmap", name: "|a_J2|", showlegend: true, z: d.g_J2, colorscale: "Cividis", colorbar: { title: { text: "|a_J₂| (km/s²)", side: "right" }, exponentformat: "e" } },
      bodyTrace,
    ], lay(`Magnitude of the J₂ perturbing acceleration around ${name} (not exaggerated)`));
  }
}

form.addEventListener("submit", compute);
loadBodies().then(() => compute());
