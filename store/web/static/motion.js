// The motion page: the 3D player, the SMSR timeline, metadata, versions, variants, downloads.
import { api, decode, el, fmt, nav, showError } from "./common.js";
import { Player, bindControls, webglAvailable } from "./player.js";
import { Timeline } from "./timeline.js";

const id = Number(location.pathname.split("/").pop());
const errBox = document.getElementById("error");

function meta(doc) {
  const rows = [["id", doc.id], ["name", `${doc.name} (version ${doc.version})`], ["file", doc.source_path || "(variant)"],
    ["frames", `${doc.n_frames} at ${fmt(doc.fps, 0)} fps (${fmt(doc.duration_s, 2)} s)`],
    ["channels", doc.channels.length], ["subject", doc.subject], ["trial", doc.trial],
    ["category", doc.category], ["description", doc.description],
    ["unit", `${fmt(doc.unit_m, 5)} m per file unit, ${doc.up_axis} up`],
    ["parameter set", doc.param_set]];
  for (const [role, e] of Object.entries(doc.effectors)) {
    rows.push([`${role} end (m, task frame)`, e.position_task_m.map((v) => fmt(v, 3)).join(", ")]);
  }
  if (doc.variant_of) rows.push(["variant of", `${doc.variant_of.source.name} (id ${doc.variant_of.source.id}, ${doc.variant_of.kind})`]);
  for (const n of doc.notes) rows.push(["note", n]);
  document.getElementById("meta").replaceChildren(...rows.filter(([, v]) => v !== null && v !== undefined && v !== "")
    .flatMap(([k, v]) => [el("dt", { text: k }), el("dd", { text: String(v) })]));
}

function lists(doc) {
  const link = (m, extra) => el("li", {}, el("a", { href: `/motions/${m.id}` }, `${m.name}${extra}`));
  document.getElementById("versions").replaceChildren(...doc.versions.map((v) =>
    link(v, `@${v.version}${v.superseded_by ? " (superseded)" : ""}${v.id === doc.id ? " (this one)" : ""}`)));
  document.getElementById("variants").replaceChildren(...(doc.variants.length ? doc.variants.map((v) =>
    link(v, ` (${v.kind})`)) : [el("li", { class: "muted", text: "none" })]));
  const formats = (doc.skeleton_id === null ? [] : ["bvh"]).concat(["parquet", "csv"]);
  document.getElementById("downloads").replaceChildren(...formats.map((f) => el("a",
    { href: `/api/motions/${doc.id}/download/${f}`, download: true, style: "margin-right:1em" }, f.toUpperCase())));
}

async function main() {
  nav("");
  const doc = await api(`/api/motions/${id}`);
  document.title = `motionlib ${doc.name}`;
  document.getElementById("title").textContent = `${doc.name} (id ${doc.id})`;
  meta(doc);
  lists(doc);
  const duration = (doc.n_frames - 1) / doc.fps;
  const timeline = new Timeline(document.getElementById("timeline"), doc.channels, duration, (channel) => {
    const q = new URLSearchParams({ channel });
    document.getElementById("plot").replaceChildren(el("img",
      { src: `/api/motions/${doc.id}/plot?${q}`, alt: `Fig. 1 of ${channel}` }));
  });
  if (doc.skeleton_id === null) { showError(errBox, new Error("no skeleton: nothing to draw")); return; }
  if (!webglAvailable()) { showError(errBox, new Error("this browser has no WebGL: the 3D player is off")); return; }
  let update = () => {};
  const player = new Player(document.getElementById("player"), {
    onFrame: (frame, time) => { update(frame, time); timeline.at(time); },
  });
  update = bindControls(player, { play: "play", scrub: "scrub", speed: "speed", balance: "balance", clock: "clock" });
  const track = decode(await api(`/api/motions/${doc.id}/track`));
  player.add(track);
  window.motionlibPlayer = player; // for the browser tests and the console
  document.getElementById("player").dataset.ready = "1";
}

main().catch((err) => showError(errBox, err));
