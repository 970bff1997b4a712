// The library page: counts, parameter sets, the report, and the motions list, paged by
// motion id (keyset: ?after=ID / ?before=ID), so that a page is as fast at 10^6 motions.
import { api, el, fmt, motionLink, nav, showError } from "./common.js";

const PAGE = 50;
const state = new URLSearchParams(location.search);

function card(label, value) {
  return el("div", { class: "card" }, el("b", { text: fmt(value, 2) }), label);
}

async function loadLibrary() {
  const doc = await api("/api/library");
  document.getElementById("title").textContent = `Library ${doc.path}`;
  const c = doc.counts;
  document.getElementById("counts").replaceChildren(
    card("motions", c.motions), card("variants", c.variants), card("skeletons", c.skeletons),
    card("structures", c.structures), card("distinct strings", c.strings), card("parameter sets", c.param_sets));
  const body = document.querySelector("#param-sets tbody");
  body.replaceChildren(...doc.param_sets.map((p) => el("tr", {},
    el("td", { class: "num", text: p.id }), el("td", { class: "num", text: fmt(p.eps_slope, 4) }),
    el("td", { class: "num", text: fmt(p.eps_time, 4) }), el("td", { class: "num", text: fmt(p.eps_dx, 3) }),
    el("td", { class: "num", text: fmt(p.eps_dx_position_m, 3) }), el("td", { text: p.complete ? "yes" : "no" }),
    el("td", { class: "num", text: p.n_motions }), el("td", { text: p.note || "" }))));
}

async function loadMotions() {
  const where = state.get("where") || "";
  document.getElementById("where").value = where;
  const errBox = document.getElementById("where-error");
  errBox.hidden = true;
  const q = new URLSearchParams({ limit: PAGE });
  for (const k of ["where", "after", "before"]) if (state.get(k)) q.set(k, state.get(k));
  let doc;
  try {
    doc = await api(`/api/motions?${q}`);
  } catch (err) {
    showError(errBox, err);
    return;
  }
  const body = document.querySelector("#motions tbody");
  body.replaceChildren(...doc.motions.map((m) => el("tr", { "data-id": m.id },
    el("td", { class: "num", text: m.id }), el("td", {}, motionLink(m)),
    el("td", { text: m.category || "" }), el("td", { text: m.description || "" }),
    el("td", { class: "num", text: fmt(m.fps, 0) }), el("td", { class: "num", text: m.n_frames }),
    el("td", { class: "num", text: fmt(m.duration_s, 2) }), el("td", { class: "num", text: m.n_channels }))));
  const last = doc.position + doc.motions.length;
  document.getElementById("page-info").textContent =
    doc.total ? `${doc.position + 1}–${last} of ${doc.total}` : "no motions";
  const prev = document.getElementById("page-prev");
  const next = document.getElementById("page-next");
  prev.disabled = doc.position === 0 || !doc.motions.length;
  next.disabled = last >= doc.total;
  prev.dataset.before = doc.motions.length ? doc.motions[0].id : "";
  next.dataset.after = doc.motions.length ? doc.motions[doc.motions.length - 1].id : "";
}

function go(changes) {
  for (const [k, v] of Object.entries(changes)) {
    if (v === "" || v === null) state.delete(k); else state.set(k, v);
  }
  history.pushState(null, "", `/?${state}`);
  loadMotions();
}

function table(headers, rows) {
  return el("table", {}, el("thead", {}, el("tr", {}, ...headers.map((h) => el("th", { text: h })))),
    el("tbody", {}, ...rows.map((r) => el("tr", {}, ...r.map((v) => el("td", { text: fmt(v, 3) }))))));
}

async function loadReport() {
  const box = document.getElementById("report");
  let doc;
  try {
    doc = await api("/api/report");
  } catch (err) {
    showError(box, err);
    return;
  }
  const figs = el("div", { class: "figures" }, ...Object.entries(doc.figures).map(([name, src]) =>
    el("img", { src, alt: name, title: name })));
  const sym = doc.symbols;
  box.replaceChildren(
    el("p", {}, `${doc.motions} motions, ${fmt(doc.hours, 2)} h, ${doc.frames} frames, ` +
      `${doc.distinct_strings} distinct strings; symbols U ${sym.U}, D ${sym.D}, S ${sym.S}`),
    figs,
    el("h2", { text: "Typical structures per category" }),
    table(["category", "motions", "typical structures (channel string, share of motions)"],
      doc.categories.map((c) => [c.category ?? "(none)", c.motions,
        c.typical.slice(0, 3).map((t) => `${t.channel} ${t.string} (${fmt(t.share, 2)})`).join("; ")])),
    el("h2", { text: "Outliers: unusually many segments per second" }),
    table(["motion", "channel", "segments", "per s", "threshold per s"],
      doc.outliers.long_strings.slice(0, 20).map((o) => [o.name, o.channel, o.n_segments,
        o.segments_per_s, o.threshold_per_s])));
}

nav("/");
document.getElementById("filter").addEventListener("submit", (e) => {
  e.preventDefault();
  go({ where: document.getElementById("where").value.trim(), after: null, before: null });
});
document.getElementById("page-prev").addEventListener("click", (e) =>
  go({ before: e.target.dataset.before, after: null }));
document.getElementById("page-next").addEventListener("click", (e) =>
  go({ after: e.target.dataset.after, before: null }));
window.addEventListener("popstate", () => {
  for (const k of [...state.keys()]) state.delete(k);
  new URLSearchParams(location.search).forEach((v, k) => state.set(k, v));
  loadMotions();
});
loadLibrary().catch((err) => showError(document.getElementById("where-error"), err));
loadMotions();
loadReport();
