// The SMSR timeline: one row per channel, its U/D/S segments as coloured bands between
// boundary points, and a play head that follows the player.
import { el } from "./common.js";

const SVG = "http://www.w3.org/2000/svg";
const FILL = { U: "var(--u)", D: "var(--d)", S: "var(--s)" };

function svg(tag, attrs) {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  return e;
}

export class Timeline {
  // box: the #timeline element; channels: show --json channels; onPick(channel) on click.
  constructor(box, channels, duration, onPick) {
    this.box = box;
    this.duration = Math.max(duration, 1e-9);
    const rows = channels.map((c) => this.row(c, onPick));
    this.head = el("div", { class: "head" });
    box.replaceChildren(...rows, this.head);
    this.at(0);
  }

  row(c, onPick) {
    const t0 = c.boundary_times[0] ?? 0;
    const pic = svg("svg", { viewBox: `0 0 ${this.duration} 10`, preserveAspectRatio: "none" });
    for (let i = 0; i < c.string.length; i++) {
      const a = c.boundary_times[i] - t0;
      const b = c.boundary_times[i + 1] - t0;
      pic.append(svg("rect", { x: a, y: 1, width: Math.max(b - a, 0), height: 8, fill: FILL[c.string[i]],
        "data-symbol": c.string[i] }));
    }
    for (const t of c.boundary_times) {
      pic.append(svg("line", { x1: t - t0, x2: t - t0, y1: 0, y2: 10, stroke: "#222", "stroke-width": 1,
        "vector-effect": "non-scaling-stroke" }));
    }
    // a converted joint's string is of its angles relative to the stored reference posture
    const rel = c.representation === "reference-relative";
    const row = el("div", { class: "trow", "data-channel": c.name, "data-representation": c.representation || "file",
      title: `${c.name}${rel ? " (reference-relative angle)" : ""}: ${c.string}` },
      el("span", { class: "tlabel mono", text: `${c.name}${rel ? " (rel)" : ""} ${c.string}` }), pic);
    row.addEventListener("click", () => {
      for (const r of this.box.querySelectorAll(".trow.open")) r.classList.remove("open");
      row.classList.add("open");
      onPick(c.name);
    });
    return row;
  }

  at(time) {
    const first = this.box.querySelector(".trow svg");
    if (!first) return;
    const left = first.getBoundingClientRect().left - this.box.getBoundingClientRect().left;
    const width = first.getBoundingClientRect().width;
    this.head.style.left = `${left + (Math.min(time, this.duration) / this.duration) * width}px`;
  }
}
