// The search page: live query validation with the CLI's caret message, ranked results
// with the matched part of each string highlighted, sortable by score, name, duration.
import { api, el, fmt, nav, showError } from "./common.js";

const input = document.getElementById("query");
const errBox = document.getElementById("query-error");
let rows = [];
let sortKey = "score";
let checkTimer = null;
let checkSerial = 0;

function highlighted(string, spans) {
  const code = el("code");
  let at = 0;
  for (const [a, b] of spans) {
    if (a > at) code.append(string.slice(at, a));
    code.append(el("mark", { text: string.slice(a, b) }));
    at = b;
  }
  if (at < string.length) code.append(string.slice(at));
  return code;
}

const SORTS = {
  score: (a, b) => b.score - a.score || a.id - b.id,
  name: (a, b) => a.name.localeCompare(b.name) || a.id - b.id,
  duration: (a, b) => b.duration_s - a.duration_s || a.id - b.id,
};

function render() {
  const sorted = [...rows].sort(SORTS[sortKey]);
  document.getElementById("results").replaceChildren(...sorted.map((r) => el("tr", { "data-id": r.id },
    el("td", { class: "num", text: r.id }),
    el("td", {}, el("a", { href: `/motions/${r.id}` }, r.version > 1 ? `${r.name}@${r.version}` : r.name)),
    el("td", { class: "num", text: fmt(r.score, 3) }),
    el("td", { class: "num", text: fmt(r.duration_s, 2) }),
    el("td", { text: r.category || "" }),
    el("td", {}, ...Object.entries(r.matches).map(([chan, s]) => el("span",
      { class: "match", "data-channel": chan },
      // (rel): the string is of the joint's angles relative to its stored reference posture
      el("span", { class: "chan", text: `${chan}${(r.relative_channels || []).includes(chan) ? " (rel)" : ""} ` }),
      highlighted(s, r.spans[chan] || [])))))));
  for (const th of document.querySelectorAll("th.sortable")) {
    th.classList.toggle("sorted", th.dataset.sort === sortKey);
  }
}

function showQueryError(err) {
  input.classList.add("invalid");
  showError(errBox, err);
}

function clearQueryError() {
  input.classList.remove("invalid");
  errBox.hidden = true;
  errBox.textContent = "";
}

async function check() {
  const q = input.value;
  const serial = ++checkSerial;
  if (!q.trim()) { clearQueryError(); return; }
  try {
    await api(`/api/validate?${new URLSearchParams({ q })}`);
    if (serial === checkSerial) clearQueryError();
  } catch (err) {
    if (serial === checkSerial && err.status === 400) showQueryError(err);
  }
}

async function run(q) {
  input.value = q;
  if (!q.trim()) return;
  const summary = document.getElementById("summary");
  summary.textContent = "searching…";
  try {
    const doc = await api(`/api/search?${new URLSearchParams({ q, limit: 500 })}`);
    clearQueryError();
    rows = doc.results;
    summary.textContent = `${doc.total} motion(s) matched` +
      (doc.total > rows.length ? `, showing the best ${rows.length}` : "");
  } catch (err) {
    rows = [];
    summary.textContent = "";
    showQueryError(err);
  }
  render();
}

nav("/search");
input.addEventListener("input", () => {
  clearTimeout(checkTimer);
  checkTimer = setTimeout(check, 200);
});
document.getElementById("search-form").addEventListener("submit", (e) => {
  e.preventDefault();
  const q = input.value;
  history.pushState(null, "", `/search?${new URLSearchParams({ q })}`);
  run(q);
});
for (const th of document.querySelectorAll("th.sortable")) {
  th.addEventListener("click", () => { sortKey = th.dataset.sort; render(); });
}
window.addEventListener("popstate", () => run(new URLSearchParams(location.search).get("q") || ""));
run(new URLSearchParams(location.search).get("q") || "");
