// Shared helpers of the motionlib pages: API calls, errors, the MLF1 binary format.

export async function api(path, options = {}) {
  const res = await fetch(path, options);
  const type = res.headers.get("content-type") || "";
  const body = type.includes("json") ? await res.json() : await res.arrayBuffer();
  if (!res.ok) {
    const err = new Error(body && body.error ? body.error : `HTTP ${res.status}`);
    err.status = res.status;
    err.body = body;
    throw err;
  }
  return body;
}

// MLF1: "MLF1", uint32 LE header length, JSON header, float32 LE arrays (docs/web.md).
export function decode(buffer) {
  const magic = new TextDecoder().decode(new Uint8Array(buffer, 0, 4));
  if (magic !== "MLF1") throw new Error(`not a motionlib frames answer (${magic})`);
  const n = new DataView(buffer).getUint32(4, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 8, n)));
  const arrays = {};
  for (const a of header.arrays) {
    const count = a.shape.reduce((x, y) => x * y, 1);
    arrays[a.name] = { data: new Float32Array(buffer, 8 + n + a.offset, count), shape: a.shape };
  }
  return { header, arrays };
}

export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

export function fmt(v, digits = 3) {
  if (v === null || v === undefined) return "–";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(digits);
  return String(v);
}

export function showError(target, err) {
  target.textContent = err.message || String(err);
  target.hidden = false;
}

export function nav(here) {
  const links = [["/", "Library"], ["/search", "Search"], ["/simulate", "Simulate"]];
  const header = el("header", {}, el("span", { class: "brand", text: "motionlib" }));
  for (const [href, label] of links) {
    header.append(el("a", { href, class: href === here ? "here" : null, text: label }));
  }
  header.append(el("a", { href: "/api/openapi.json", text: "API" }));
  document.body.prepend(header);
}

export function motionLink(row) {
  return el("a", { href: `/motions/${row.id}` }, row.version > 1 ? `${row.name}@${row.version}` : row.name);
}
