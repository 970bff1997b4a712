"""Dataset report: what a library holds, as numbers (``report``) and as one HTML page.

Every number is one SQL aggregate over the catalog, restricted to the *current* motions
(``superseded_by IS NULL``) and the current analysis parameter set, so a test can check
each against its own query.  The HTML page is self-contained (figures are PNGs drawn
with matplotlib's Agg backend and embedded as base64), so it can be mailed or pasted
into a lab notebook.

Definitions
-----------
* ``hours``: sum of ``motions.duration_s`` / 3600.
* ``channels``: rows of ``channels`` of the current motions.
* Segment durations: ``boundary_times[i+1] - boundary_times[i]`` with the symbol
  ``string[i]``.  Libraries with more than ``SAMPLE_ROWS`` structure rows use a
  reservoir sample of that many rows (seeded; the JSON says so in ``sampled``).
* Long-string outliers: channel rows whose segments per second exceed ``Q3 + 3 IQR`` of
  the same channel name over the library (at least 3 segments), highest ratio first.
* Typical structures of a category: per channel the most common string among the
  category's motions and its share; the ``top`` channels with the highest share are
  listed, leaving out one-symbol strings (a still channel, ``S``, says little).
* Short segments: the shortest segments; by SPEC every segment lasts at least
  ``eps_time`` unless the whole trajectory is shorter, so ``n_below_eps_time`` counts
  anomalies (very short motions).
"""

from __future__ import annotations

import base64
import html
import io
import json
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from ._search import _con, _param_set, ensure_views

__all__ = ["SAMPLE_ROWS", "report", "render_report_html", "write_report_html"]

SAMPLE_ROWS = 2_000_000
_TOP = 5
_OUTLIERS = 20

_CUR = "m.superseded_by IS NULL"


def _rows(con: Any, sql: str, params: list | None = None) -> list[tuple]:
    return con.execute(sql, params or []).fetchall()


def _struct_source(con: Any, ps: int) -> tuple[str, list, bool]:
    """FROM-clause of the structure rows used for segment statistics (sampled when huge)."""
    n = _rows(con, "SELECT count(*) FROM structures WHERE param_set_id = ?", [ps])[0][0]
    if n > SAMPLE_ROWS:
        return (f"(SELECT * FROM structures WHERE param_set_id = ? "
                f"USING SAMPLE reservoir({SAMPLE_ROWS} ROWS) REPEATABLE (42))", [ps], True)
    return "(SELECT * FROM structures WHERE param_set_id = ?)", [ps], False


def report(lib: Any, *, param_set: int | None = None, top: int = _TOP) -> dict:
    """Numbers describing a library (the ``report --json`` document).

    Returns
    -------
    dict
        ``motions, variants, subjects, skeletons, frames, hours, channels, params,
        structures, distinct_strings, symbols, joints, segment_durations, categories,
        outliers``; see the module docstring for the definitions.
    """
    con = _con(lib)
    ps = _param_set(lib, param_set)
    ensure_views(lib)
    size = _rows(con, f"""
        SELECT count(*), count(*) FILTER (WHERE m.origin = 'variant'),
               count(DISTINCT m.subject), count(DISTINCT m.skeleton_id),
               coalesce(sum(m.n_frames), 0), coalesce(sum(m.duration_s), 0) / 3600.0
        FROM motions m WHERE {_CUR}""")[0]
    channels = _rows(con, f"SELECT count(*) FROM channels c JOIN motions m ON m.id = c.motion_id "
                          f"WHERE {_CUR}")[0][0]
    prow = con.execute("SELECT * FROM param_sets WHERE id = ?", [ps])
    cols = [d[0] for d in prow.description]
    pvals = prow.fetchall()
    params = {k: (v.isoformat() if isinstance(v, datetime) else v)
              for k, v in zip(cols, pvals[0])} if pvals else {"id": ps}

    base = (f"FROM structures s JOIN motions m ON m.id = s.motion_id "
            f"JOIN strings st ON st.id = s.string_id JOIN channel_names cn ON cn.id = s.name_id "
            f"WHERE s.param_set_id = ? AND {_CUR}")
    n_struct, n_distinct, n_u, n_d, n_s = _rows(
        con, f"SELECT count(*), count(DISTINCT s.string_id), coalesce(sum(st.n_u), 0), "
             f"coalesce(sum(st.n_d), 0), coalesce(sum(st.n_s), 0) {base}", [ps])[0]
    total_sym = n_u + n_d + n_s
    symbols = {"U": int(n_u), "D": int(n_d), "S": int(n_s),
               "fraction": {k: (v / total_sym if total_sym else 0.0)
                            for k, v in (("U", n_u), ("D", n_d), ("S", n_s))}}

    # per joint: string lengths and the most common strings of each of its channels
    joints: dict[str, dict] = {}
    for joint, n, mn, q1, med, mean, q3, mx in _rows(con, f"""
            SELECT cn.joint, count(*), min(st.n_segments), quantile_cont(st.n_segments, 0.25),
                   median(st.n_segments), avg(st.n_segments), quantile_cont(st.n_segments, 0.75),
                   max(st.n_segments) {base} GROUP BY cn.joint ORDER BY min(s.name_id)""", [ps]):
        joints[joint] = {"joint": joint, "rows": int(n),
                         "length": {"min": int(mn), "p25": float(q1), "median": float(med),
                                    "mean": float(mean), "p75": float(q3), "max": int(mx)},
                         "histogram": {}, "channels": {}}
    for joint, length, n in _rows(con, f"SELECT cn.joint, st.n_segments, count(*) {base} "
                                       f"GROUP BY ALL ORDER BY 1, 2", [ps]):
        joints[joint]["histogram"][int(length)] = int(n)
    for joint, channel, string, n, total in _rows(con, f"""
            SELECT joint, channel, string, n, total FROM (
                SELECT cn.joint, cn.name AS channel, st.string, count(*) AS n,
                       sum(count(*)) OVER (PARTITION BY cn.name) AS total,
                       row_number() OVER (PARTITION BY cn.name ORDER BY count(*) DESC, st.string) AS r
                {base} GROUP BY cn.joint, cn.name, st.string)
            WHERE r <= ? ORDER BY joint, channel, n DESC, string""", [ps, top]):
        joints[joint]["channels"].setdefault(channel, []).append(
            {"string": string, "count": int(n), "share": float(n / total)})

    # segment durations per symbol
    src, src_p, sampled = _struct_source(con, ps)
    seg_sql = f"""
        SELECT sym, dur, motion_id, name_id FROM (
            SELECT s.motion_id, s.name_id, unnest(string_split(st.string, '')) AS sym,
                   unnest(list_transform(range(1, len(s.boundary_times)),
                          lambda i: s.boundary_times[i + 1] - s.boundary_times[i])) AS dur
            FROM {src} s JOIN motions m ON m.id = s.motion_id JOIN strings st ON st.id = s.string_id
            WHERE {_CUR}) WHERE dur IS NOT NULL"""
    durations: dict[str, dict] = {}
    edges = None
    all_d = _rows(con, f"SELECT max(dur) FROM ({seg_sql})", src_p)[0][0]
    if all_d is not None:
        edges = np.linspace(0.0, float(np.ceil(max(all_d, 1e-9) * 10) / 10), 41)
    for sym in "UDS":
        row = _rows(con, f"SELECT count(*), median(dur), avg(dur), min(dur), max(dur) "
                         f"FROM ({seg_sql}) WHERE sym = ?", [*src_p, sym])
        n, med, mean, mn, mx = row[0]
        counts: list[int] = []
        if n and edges is not None:
            nb = len(edges) - 1
            width = float(edges[-1]) / nb
            counts = [0] * nb
            for b, c in _rows(con, f"SELECT least(CAST(floor(dur / ?) AS INTEGER), ?), count(*) "
                                   f"FROM ({seg_sql}) WHERE sym = ? GROUP BY 1",
                              [width, nb - 1, *src_p, sym]):
                counts[int(b)] = int(c)
        durations[sym] = {"count": int(n or 0), "median_s": med, "mean_s": mean, "min_s": mn,
                          "max_s": mx, "counts": counts}
    seg_doc = {"sampled": sampled, "sample_rows": SAMPLE_ROWS if sampled else None,
               "bin_edges_s": [] if edges is None else edges.tolist(), "by_symbol": durations}

    # per category: the channels whose most common string is most shared
    categories = []
    for cat, n_mot in _rows(con, f"SELECT m.category, count(*) FROM motions m WHERE {_CUR} "
                                 f"AND m.category IS NOT NULL GROUP BY 1 ORDER BY 2 DESC, 1 LIMIT 15"):
        typical = [{"channel": ch, "string": s, "share": float(sh), "motions": int(c)}
                   for ch, s, c, sh in _rows(con, f"""
                SELECT channel, string, n, n / total FROM (
                    SELECT cn.name AS channel, st.string, count(*) AS n,
                           sum(count(*)) OVER (PARTITION BY cn.name) AS total,
                           row_number() OVER (PARTITION BY cn.name ORDER BY count(*) DESC, st.string) AS r
                    {base} AND m.category = ? GROUP BY cn.name, st.string)
                WHERE r = 1 AND length(string) >= 2
                ORDER BY n / total DESC, length(string) DESC, channel LIMIT ?""",
                                             [ps, cat, top])]
        categories.append({"category": cat, "motions": int(n_mot), "typical": typical})

    # outliers
    long_rows = _rows(con, f"""
        WITH r AS (SELECT m.id, m.name || '@' || m.version AS ref, cn.name AS channel,
                          st.n_segments, st.n_segments / greatest(m.duration_s, 1e-9) AS rate
                   {base}),
             q AS (SELECT channel, quantile_cont(rate, 0.25) AS q1, quantile_cont(rate, 0.75) AS q3
                   FROM r GROUP BY channel)
        SELECT r.id, r.ref, r.channel, r.n_segments, r.rate, q.q3 + 3 * (q.q3 - q.q1) AS thr
        FROM r JOIN q USING (channel)
        WHERE r.rate > q.q3 + 3 * (q.q3 - q.q1) AND r.n_segments >= 3
        ORDER BY r.rate / nullif(q.q3 + 3 * (q.q3 - q.q1), 0) DESC, r.id, r.channel LIMIT ?""",
                      [ps, _OUTLIERS])
    long_strings = [{"id": int(i), "ref": ref, "channel": ch, "n_segments": int(n),
                     "segments_per_s": float(rate), "threshold_per_s": float(thr)}
                    for i, ref, ch, n, rate, thr in long_rows]
    eps_time = float(params.get("eps_time", 1 / 6) or 1 / 6)
    short = _rows(con, f"""
        SELECT x.motion_id, m.name || '@' || m.version, cn.name, x.sym, x.dur
        FROM ({seg_sql}) x JOIN motions m ON m.id = x.motion_id JOIN channel_names cn ON cn.id = x.name_id
        ORDER BY x.dur, x.motion_id, cn.name LIMIT ?""", [*src_p, _OUTLIERS])
    n_below = _rows(con, f"SELECT count(*) FROM ({seg_sql}) WHERE dur < ? - 1e-9",
                    [*src_p, eps_time])[0][0]
    outliers = {"long_strings": long_strings,
                "short_segments": [{"id": int(i), "ref": r, "channel": c, "symbol": s,
                                    "duration_s": float(d)} for i, r, c, s, d in short],
                "n_below_eps_time": int(n_below)}

    return {"motions": int(size[0]), "variants": int(size[1]), "subjects": int(size[2]),
            "skeletons": int(size[3]), "frames": int(size[4]), "hours": float(size[5]),
            "channels": int(channels), "params": params, "param_set_id": ps,
            "structures": int(n_struct), "distinct_strings": int(n_distinct),
            "symbols": symbols, "joints": list(joints.values()),
            "segment_durations": seg_doc, "categories": categories, "outliers": outliers,
            "generated_at": datetime.now(timezone.utc).isoformat(timespec="seconds")}


# --------------------------------------------------------------------------- HTML

def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _figures(doc: dict) -> dict[str, str]:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    figs: dict[str, str] = {}
    joints = doc["joints"]
    if joints:
        fig, ax = plt.subplots(figsize=(7, 0.28 * len(joints) + 1.2))
        data = [np.repeat(list(map(int, j["histogram"])), list(j["histogram"].values()))
                for j in joints]
        ax.boxplot(data, orientation="horizontal", showfliers=True, flierprops={"markersize": 2})
        ax.set_yticks(range(1, len(joints) + 1), [j["joint"] for j in joints], fontsize=7)
        ax.invert_yaxis()
        ax.set_xlabel("string length (segments)")
        ax.set_title("String length per joint")
        figs["lengths"] = _png(fig)
    sym = doc["symbols"]
    fig, ax = plt.subplots(figsize=(4, 2.6))
    ax.bar(["U", "D", "S"], [sym["U"], sym["D"], sym["S"]], color=["#3a7", "#c54", "#888"])
    ax.set_ylabel("segments")
    ax.set_title("Symbol frequencies")
    figs["symbols"] = _png(fig)
    seg = doc["segment_durations"]
    if seg["bin_edges_s"]:
        edges = np.asarray(seg["bin_edges_s"])
        fig, axes = plt.subplots(1, 3, figsize=(9, 2.6), sharey=True)
        for ax, s, color in zip(axes, "UDS", ["#3a7", "#c54", "#888"]):
            counts = seg["by_symbol"][s]["counts"] or [0] * (len(edges) - 1)
            ax.stairs(counts, edges, fill=True, color=color)
            ax.axvline(doc["params"].get("eps_time", 1 / 6) or 1 / 6, color="k", lw=0.8, ls=":")
            ax.set_title(f"{s} segments")
            ax.set_xlabel("duration (s)")
            ax.set_yscale("symlog")
        axes[0].set_ylabel("segments")
        figs["durations"] = _png(fig)
    return figs


def _table(headers: list[str], rows: list[list[Any]]) -> str:
    esc = html.escape
    head = "".join(f"<th>{esc(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{esc(_fmt(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


def render_report_html(doc: dict, *, title: str = "motionlib library report") -> str:
    """The report page as one HTML string (figures embedded)."""
    esc = html.escape
    figs = _figures(doc)
    img = lambda k: f'<img alt="{k}" src="{figs[k]}">' if k in figs else ""  # noqa: E731
    size = _table(["motions", "variants", "subjects", "skeletons", "frames", "hours", "channels",
                   "structure rows", "distinct strings"],
                  [[doc["motions"], doc["variants"], doc["subjects"], doc["skeletons"], doc["frames"],
                    round(doc["hours"], 3), doc["channels"], doc["structures"],
                    doc["distinct_strings"]]])
    params = _table(["parameter", "value"], [[k, v] for k, v in doc["params"].items()])
    joint_rows = []
    for j in doc["joints"]:
        tops = "; ".join(f"{ch}: " + ", ".join(f"{t['string']} ({t['share']:.0%})" for t in ts[:3])
                         for ch, ts in j["channels"].items())
        joint_rows.append([j["joint"], j["rows"], j["length"]["median"], j["length"]["max"], tops])
    joints = _table(["joint", "channel rows", "median length", "max length",
                     "most common strings per channel"], joint_rows)
    sym = doc["symbols"]
    symbols = _table(["symbol", "segments", "fraction"],
                     [[s, sym[s], round(sym["fraction"][s], 4)] for s in "UDS"])
    seg = doc["segment_durations"]
    durs = _table(["symbol", "segments", "median (s)", "mean (s)", "min (s)", "max (s)"],
                  [[s, d["count"], d["median_s"], d["mean_s"], d["min_s"], d["max_s"]]
                   for s, d in seg["by_symbol"].items()])
    sampled = (f"<p>Sampled: {seg['sample_rows']:,} structure rows (reservoir, seed 42).</p>"
               if seg["sampled"] else "")
    cats = _table(["category", "motions", "typical structures (channel: string, share)"],
                  [[c["category"], c["motions"],
                    "; ".join(f"{t['channel']}: {t['string']} ({t['share']:.0%})" for t in c["typical"])]
                   for c in doc["categories"]])
    out = doc["outliers"]
    longs = _table(["motion", "channel", "segments", "segments/s", "threshold/s"],
                   [[o["ref"], o["channel"], o["n_segments"], o["segments_per_s"], o["threshold_per_s"]]
                    for o in out["long_strings"]])
    shorts = _table(["motion", "channel", "symbol", "duration (s)"],
                    [[o["ref"], o["channel"], o["symbol"], o["duration_s"]] for o in out["short_segments"]])
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; max-width: 1100px; color: #222; }}
table {{ border-collapse: collapse; margin: 0.6em 0 1.4em; font-size: 0.85em; }}
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }}
th {{ background: #f3f3f3; }} img {{ max-width: 100%; }} h2 {{ border-bottom: 1px solid #ddd; }}
</style></head><body>
<h1>{esc(title)}</h1>
<p>Generated {esc(doc['generated_at'])}; analysis parameter set {doc['param_set_id']}.</p>
<h2>Library size</h2>{size}
<h2>Analysis parameters</h2>{params}
<h2>String lengths and common structures per joint</h2>{img('lengths')}{joints}
<h2>Symbol frequencies</h2>{img('symbols')}{symbols}
<h2>Segment durations per symbol</h2>{sampled}{img('durations')}{durs}
<h2>Typical structures per category</h2>{cats}
<h2>Outliers</h2>
<h3>Unusually long strings (segments per second above Q3 + 3 IQR of the channel)</h3>{longs}
<h3>Shortest segments</h3>
<p>{out['n_below_eps_time']} segment(s) shorter than eps_time (only possible in trajectories
shorter than eps_time).</p>{shorts}
<script type="application/json" id="report-data">{esc(json.dumps(doc, default=str))}</script>
</body></html>
"""


def write_report_html(lib: Any, path: str | Path, *, param_set: int | None = None,
                      doc: dict | None = None) -> dict:
    """Write the self-contained HTML report to ``path``; returns the numbers."""
    doc = doc if doc is not None else report(lib, param_set=param_set)
    Path(path).write_text(render_report_html(doc), encoding="utf-8")
    return doc
