// The simulate page: a target and filters in, the ranking with every term, MoM's
// verification report, the result playing over its source, and a button to store it.
import { api, decode, el, fmt, nav, showError } from "./common.js";
import { Player, bindControls } from "./player.js";

const form = document.getElementById("simulate-form");
const errBox = document.getElementById("error");
const status = document.getElementById("status");
let player = null;
let current = null;

function readForm() {
  const t = ["x", "y", "z"].map((k) => Number(form.elements[k].value));
  return { target: t, where: document.getElementById("where").value.trim() || null,
    like: document.getElementById("like").value.trim() || null,
    top: Number(document.getElementById("top").value) || 5,
    blend: Number(document.getElementById("blend").value) || null,
    at: document.getElementById("at").value || "final",
    body: document.getElementById("body").value.trim() || null,
    stature: Number(document.getElementById("stature").value) || null,
    sex: document.getElementById("sex").value || null,
    lengths: document.getElementById("lengths").value };
}

const BODY_KEYS = ["body", "stature", "sex", "lengths"];

function writeForm(p) {
  const t = (p.get("target") || "").split(",").map(Number);
  if (t.length === 3 && t.every(Number.isFinite)) ["x", "y", "z"].forEach((k, i) => { form.elements[k].value = t[i]; });
  document.getElementById("where").value = p.get("where") || "";
  document.getElementById("like").value = p.get("like") || "";
  if (p.get("top")) document.getElementById("top").value = p.get("top");
  if (p.get("blend")) document.getElementById("blend").value = p.get("blend");
  document.getElementById("at").value = p.get("at") === "peak" ? "peak" : "final";
  for (const k of BODY_KEYS) if (p.get(k)) document.getElementById(k).value = p.get(k);
}

function report(doc) {
  const v = doc.verification;
  const box = document.getElementById("simulate-report");
  box.dataset.handErrorM = String(v.hand_error_m);
  const rows = [["chosen sample", `${doc.chosen.name} (id ${doc.chosen.id})`],
    ["hand error", `${(v.hand_error_m * 1000).toPrecision(3)} mm`],
    ["ROM excess", `${fmt(v.rom_max_excess_deg, 2)} deg`],
    ["frames out of balance", v.frames_out_of_balance], ["mode", v.mode],
    ["retrieval", `${fmt(doc.retrieval_s * 1000, 1)} ms (${doc.index})`]];
  if (v.event) rows.splice(1, 0, ["at", `${doc.at}: frame ${v.event.frame} (${fmt(v.event.time_s, 3)} s)`]);
  if (doc.blend) {
    rows.push(["blend", doc.blend.used ? `of ${doc.blend.samples.length} samples` : `not used: ${doc.blend.reason}`]);
  }
  const b = doc.body;
  if (b) {
    rows.push(["body", `${b.request}: stature ${fmt(b.stature_m, 3)} m (${b.lengths}; sample ${fmt(b.sample_stature_m, 3)} m)`]);
    for (const w of b.warnings) rows.push(["body warning", w]);
  }
  const reach = document.getElementById("reach");
  reach.hidden = doc.reachable;
  reach.textContent = doc.reachable ? "" : `not reachable: ${fmt(doc.short_by_m * 100, 1)} cm short; ` +
    `closest hand position (${doc.closest_task_m.map((v) => fmt(v, 3)).join(", ")}) m, shown below`;
  for (const [k, val] of Object.entries(v)) {
    if (!["hand_error_m", "rom_max_excess_deg", "frames_out_of_balance", "mode"].includes(k) &&
        (typeof val === "number" || typeof val === "string" || typeof val === "boolean")) rows.push([k, fmt(val, 4)]);
  }
  box.replaceChildren(...rows.flatMap(([k, val]) => [el("dt", { text: k }), el("dd", { text: String(val) })]));
}

function ranking(doc) {
  const keys = doc.ranking.length ? Object.keys(doc.ranking[0]).filter((k) => typeof doc.ranking[0][k] !== "object") : [];
  const table = document.getElementById("ranking");
  table.tHead.replaceChildren(el("tr", {}, el("th", { text: "rank" }), ...keys.map((k) => el("th", { text: k }))));
  table.tBodies[0].replaceChildren(...doc.ranking.map((r, i) => el("tr", { "data-id": r.id },
    el("td", { class: "num", text: i + 1 }), ...keys.map((k) => el("td", { class: typeof r[k] === "number" ? "num" : "", text: fmt(r[k], 4) })))));
  document.getElementById("attempts").replaceChildren(...doc.attempts.map((a) => el("li", {},
    `${a.id}: ${a.ok ? "adapted" : "rejected"} in ${fmt(a.time_s, 2)} s${a.reason ? ` (${a.reason})` : ""}`)));
}

async function play(doc) {
  if (!player) {
    let update = () => {};
    player = new Player(document.getElementById("sim-player"), { onFrame: (f, t) => update(f, t) });
    update = bindControls(player, { play: "play", scrub: "scrub", speed: "speed", balance: "balance", clock: "clock" });
    window.motionlibPlayer = player;
  }
  for (const s of player.skeletons) { player.scene.remove(s.lines, s.joints, s.comBall, s.comDrop, s.bosLoop); }
  player.skeletons = [];
  const [source, result] = await Promise.all([
    api(`/api/motions/${doc.chosen.id}/track`), api(`/api/simulations/${doc.key}/track`)]);
  player.add(decode(source));
  player.add(decode(result));
  // show the moment the hand meets the target: the last frame, or the sample's peak
  player.seek(doc.verification.event ? doc.verification.event.time_s : player.duration);
}

async function run(params) {
  errBox.hidden = true;
  status.textContent = "ranking the library and adapting the best sample…";
  document.getElementById("simulate-run").disabled = true;
  try {
    const doc = await api("/api/simulate", { method: "POST", headers: { "content-type": "application/json" },
      body: JSON.stringify(params) });
    current = doc;
    document.getElementById("outcome").hidden = false;
    document.getElementById("stored").textContent = "";
    document.getElementById("simulate-store").disabled = !doc.reachable;
    report(doc);
    ranking(doc);
    status.textContent = doc.reachable ? `done: ${doc.chosen.name} adapted` : `${doc.chosen.name} falls short of the target`;
    await play(doc);
  } catch (err) {
    status.textContent = "";
    showError(errBox, err);
  } finally {
    document.getElementById("simulate-run").disabled = false;
  }
}

nav("/simulate");
form.addEventListener("submit", (e) => {
  e.preventDefault();
  const p = readForm();
  const q = new URLSearchParams({ target: p.target.join(",") });
  if (p.where) q.set("where", p.where);
  if (p.like) q.set("like", p.like);
  q.set("top", p.top);
  if (p.blend) q.set("blend", p.blend);
  if (p.at !== "final") q.set("at", p.at);
  for (const k of BODY_KEYS) if (p[k] && !(k === "lengths" && p[k] === "ratio")) q.set(k, p[k]);
  history.pushState(null, "", `/simulate?${q}`);
  run(p);
});
document.getElementById("simulate-store").addEventListener("click", async () => {
  const button = document.getElementById("simulate-store");
  button.disabled = true;
  try {
    const v = await api(`/api/simulations/${current.key}/store`, { method: "POST" });
    document.getElementById("stored").replaceChildren("stored as ",
      el("a", { href: `/motions/${v.id}` }, `${v.name} (id ${v.id})`));
  } catch (err) {
    button.disabled = false;
    showError(errBox, err);
  }
});
const initial = new URLSearchParams(location.search);
writeForm(initial);
if (initial.get("target")) run(readForm());
