"""Structure-search benchmark on a synthetic 1,000,000-motion x 60-channel library.

The library is built directly in the catalog schema of ``store/library/_models.py`` (DuckDB
tables created from the SQLAlchemy models, rows bulk-loaded from Arrow):

* the strings come from the real distribution: every CMU BVH trial in
  ``../shared/data/cmu/bvh`` is analysed with SMSR; a synthetic motion is a random
  time window (1.5-12 s) of one real trial, whose per-channel string is the run of
  the trial's segments the window covers (the boundary points inside the window, the
  window ends as first/last point), and 15% of a motion's channels take the same
  channel of another window (more distinct combinations, same marginals);
* 30% of the motions are generalised variants of an earlier synthetic motion: the
  generalisation preserves every string (the paper's Eq. 5), so they repeat their
  source's strings, and they get ``origin = 'variant'`` and a ``variants`` row;
* metadata (subject, description, category) comes from the real CMU trial index.

Then, in the same run, it times (p50/p95 over repeated runs, query values rotated):
a 2-term query, a glob query and a count query through ``store.search.search``
(dictionary-first evaluation over the string-id matrix), the same search without the
matrix (over the sorted search index: it must return the identical table, checked for
every query value), the same queries through ``compile_filter`` over the plain
``structures`` table, and the naive baseline that evaluates ``regexp_matches`` on every
channel row.  The search numbers are "cold" (each pattern evaluated afresh; only the
library state, dictionaries and metadata cached per library), with "warm" (pattern results
cached too) and "no-cache" (state read on every search, as after a write) beside them.
It prints the build time of the library and of the search index + matrix,
the report's build time and the process's peak RSS.

Run:  .venv/bin/python benchmarks/bench_search.py [--motions 1000000] [--dir /tmp/x]
      .venv/bin/python benchmarks/bench_search.py --dir /tmp/x --reuse --rebuild-index
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = REPO.parent / "shared" / "data"

JOINTS = ("LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot", "Spine",
          "Spine1", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
          "RightShoulder", "RightArm", "RightForeArm", "RightHand")
ROOT_CHANNELS = ("Hips.Xposition", "Hips.Yposition", "Hips.Zposition", "Hips.Zrotation",
                 "Hips.Yrotation", "Hips.Xrotation")
CHANNELS = ROOT_CHANNELS + tuple(f"{j}.{k}" for j in JOINTS
                                 for k in ("Zrotation", "Yrotation", "Xrotation"))


def read_bvh(path: Path) -> tuple[list[str], np.ndarray, float]:
    """Channel names, values (frames x channels) and fps of a BVH file.

    Uses the project's reader when it imports; otherwise a minimal reader (the benchmark
    must not depend on the store's ingest being finished).
    """
    try:
        from store.formats import bvh

        m = bvh.load(path)
        return [c.name for c in m.channels], np.asarray(m.values), float(m.fps)
    except ImportError:
        text = path.read_text()
        head, _, motion = text.partition("MOTION")
        names: list[str] = []
        joint = None
        for line in head.splitlines():
            w = line.split()
            if w and w[0] in ("ROOT", "JOINT"):
                joint = w[1]
            elif w and w[0] == "CHANNELS":
                names += [f"{joint}.{k}" for k in w[2:]]
        lines = motion.strip().splitlines()
        frame_time = float(lines[1].split(":")[1])
        return names, np.loadtxt(lines[2:], dtype=np.float64, ndmin=2), 1.0 / frame_time


def real_structures() -> list[dict]:
    """SMSR of the CMU trials: per trial, per benchmark channel, string and boundaries."""
    from analysis._smsr import structures_from_motion

    out = []
    for path in sorted((SHARED / "cmu" / "bvh").rglob("*.bvh")):
        names, values, fps = read_bvh(path)
        values = values[1:]  # frame 1 is the converter's T-pose
        idx = [names.index(c) for c in CHANNELS]
        eps = [0.01 / 0.0564 if c.endswith("position") else 1.0 for c in CHANNELS]
        st = structures_from_motion(values[:, idx], fps=fps, names=list(CHANNELS), eps_dx=eps)
        out.append({"name": path.stem, "duration": (values.shape[0] - 1) / fps, "fps": fps,
                    "channels": [(c.string, np.asarray(c.boundary_times),
                                  np.asarray(c.boundary_values)) for c in st.channels]})
    return out


def make_windows(real: list[dict], n: int, rng: np.random.Generator, eps_time: float = 1 / 6,
                 with_bounds: bool = False):
    """``n`` random windows of real trials -> per channel strings (and boundary lists)."""
    src = rng.integers(0, len(real), n)
    strings = np.empty((n, len(CHANNELS)), dtype=object)
    times = np.empty((n, len(CHANNELS)), dtype=object) if with_bounds else None
    values = np.empty((n, len(CHANNELS)), dtype=object) if with_bounds else None
    meta = np.zeros((n, 3))  # source trial, duration, fps
    for r, trial in enumerate(real):
        w = np.flatnonzero(src == r)
        if not len(w):
            continue
        dur = np.minimum(rng.uniform(1.5, 12.0, len(w)), trial["duration"])
        a = rng.uniform(0, 1, len(w)) * (trial["duration"] - dur)
        b = a + dur
        meta[w] = np.column_stack([np.full(len(w), r), dur, np.full(len(w), trial["fps"])])
        for c, (s, bt, bv) in enumerate(trial["channels"]):
            # the window keeps the boundary points at least eps_time inside it; the
            # segments around them are the run of symbols s[k0-1 : k1+1]
            k0 = np.searchsorted(bt, a + eps_time, "left")
            k1 = np.searchsorted(bt, b - eps_time, "right") - 1
            mid = np.minimum(np.searchsorted(bt, (a + b) / 2, "right") - 1, len(s) - 1)
            lo = np.where(k1 < k0, mid, k0 - 1)
            hi = np.where(k1 < k0, mid + 1, k1 + 1)
            strings[w, c] = [s[i:j] for i, j in zip(lo.tolist(), hi.tolist())]
            if with_bounds:
                va = np.interp(a, bt, bv)
                vb = np.interp(b, bt, bv)
                for j, wi in enumerate(w.tolist()):
                    inner = slice(k0[j], k1[j] + 1)
                    times[wi, c] = [0.0, *(bt[inner] - a[j]).tolist(), float(dur[j])]
                    values[wi, c] = [float(va[j]), *bv[inner].tolist(), float(vb[j])]
    return strings, times, values, meta


def read_trials() -> list[dict]:
    with open(SHARED / "cmu" / "trials.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("Subject", "").strip().isdigit()]
    out = []
    for r in rows:
        desc = (r.get("Motion Description") or "").strip() or "unknown"
        out.append({"subject": r["Subject"].strip(), "trial": r["Trial #"].strip(),
                    "description": desc,
                    "category": desc.split(" - ")[0].split(",")[0].split("(")[0].strip().lower()})
    return out


def build_library(root: Path, n_motions: int, rng: np.random.Generator, n_windows: int,
                  boundaries: bool = False) -> dict:
    """Write ``root/catalog.duckdb`` in the store schema; returns timings and sizes."""
    import duckdb
    import sqlalchemy as sa

    from store.library._models import SEQUENCES, metadata

    t0 = time.perf_counter()
    real = real_structures()
    t_analyse = time.perf_counter() - t0
    strings, btimes, bvalues, wmeta = make_windows(real, n_windows, rng, with_bounds=boundaries)
    n_ch = len(CHANNELS)

    # dictionary of strings (ids in first-seen order, like an ingest would assign)
    flat = strings.ravel()
    uniq, inverse = np.unique(flat.astype(str), return_inverse=True)
    wsid = (inverse.reshape(strings.shape) + 1).astype(np.int64)

    # motions -> windows; 30% variants copy the window (and so the strings) of an earlier motion
    win = rng.integers(0, n_windows, n_motions).astype(np.int32)
    is_var = rng.random(n_motions) < 0.3
    is_var[0] = False
    src = np.where(is_var, (rng.random(n_motions) * np.arange(n_motions)).astype(np.int64), -1)
    win = np.where(is_var, win[np.maximum(src, 0)], win)
    # 15% of the channels of recorded motions come from another window (same channel)
    key = win[:, None] * n_ch + np.arange(n_ch)[None, :]
    mutate = (rng.random((n_motions, n_ch)) < 0.15) & ~is_var[:, None]
    other = rng.integers(0, n_windows, (n_motions, n_ch), dtype=np.int32) * n_ch + np.arange(n_ch, dtype=np.int32)[None, :]
    key = np.where(mutate, other, key)
    # a variant repeats its source motion's (possibly mutated) strings
    for _ in range(3):  # chains of variants: follow sources a few levels
        key = np.where(is_var[:, None], key[np.maximum(src, 0)], key)
    t_gen = time.perf_counter() - t0

    root.mkdir(parents=True, exist_ok=True)
    db = root / "catalog.duckdb"
    engine = sa.create_engine(f"duckdb:///{db}")
    with engine.begin() as conn:
        for seq in SEQUENCES:
            seq.create(conn, checkfirst=True)
        metadata.create_all(conn)
    engine.dispose()
    con = duckdb.connect(str(db), config={"memory_limit": "6GB"})

    trials = read_trials()
    tri = rng.integers(0, len(trials), n_motions)
    ids = np.arange(1, n_motions + 1, dtype=np.int64)
    dur = wmeta[win, 1]
    fps = wmeta[win, 2]
    nfr = np.round(dur * fps).astype(np.int64) + 1
    names = np.array([f"syn{i:07d}" for i in range(n_motions)], dtype=object)
    subj = np.array([t["subject"] for t in trials], dtype=object)[tri]
    desc = np.array([t["description"] for t in trials], dtype=object)[tri]
    cat = np.array([t["category"] for t in trials], dtype=object)[tri]
    motions = pa.table({
        "id": ids, "name": names, "version": np.ones(n_motions, np.int32),
        "origin": np.where(is_var, "variant", "file"), "subject": subj,
        "trial": (tri % 40 + 1).astype(str), "description": desc, "category": cat,
        "fps": fps, "n_frames": nfr, "duration_s": dur,
    })
    con.register("motions_in", motions)
    con.execute("""
        INSERT INTO skeletons VALUES (1, 'bench', 19, 'Hips', '[]', ?, 0.0564, 'Y', '{}', now())
    """, [list(CHANNELS)])
    con.execute(f"""
        INSERT INTO motions (id, name, version, origin, source_path, content_hash, file_size, format,
            fps, file_fps, n_frames, first_frame, duration_s, n_channels, unit_m, up_axis,
            skeleton_id, subject, trial, description, category, meta, notes, frames_file,
            frames_row_group, ingested_at, superseded_by)
        SELECT id, name, version, origin, NULL, md5(name), NULL, 'bvh', fps, fps, n_frames, 1,
               duration_s, {n_ch}, 0.0564, 'Y', 1, subject, trial, description, category, '{{}}',
               '[]', 'bench.parquet', 0, now(), NULL FROM motions_in
    """)
    var_ids = ids[is_var]
    con.register("variants_in", pa.table({"motion_id": var_ids, "source": src[is_var] + 1}))
    con.execute("""INSERT INTO variants SELECT motion_id, source, 'generalize', 'null', '{}', '{}', now()
                   FROM variants_in""")
    con.execute("INSERT INTO channel_names SELECT i + 1, n, split_part(n, '.', 1), "
                "CASE WHEN n LIKE '%position' THEN 'position' ELSE 'rotation' END, "
                "left(split_part(n, '.', 2), 1) FROM (SELECT unnest(?) n, generate_subscripts(?, 1) - 1 i)",
                [list(CHANNELS), list(CHANNELS)])
    counts = {s: np.char.count(uniq.astype(str), s) for s in "UDS"}
    con.register("strings_in", pa.table({
        "id": np.arange(1, len(uniq) + 1, dtype=np.int64), "string": uniq.astype(str),
        "n_segments": np.char.str_len(uniq.astype(str)), "n_u": counts["U"], "n_d": counts["D"],
        "n_s": counts["S"]}))
    con.execute("INSERT INTO strings SELECT * FROM strings_in")
    con.execute("""INSERT INTO param_sets VALUES (1, 1/60, 1/6, 1.0, 0.01, 1, true, now(), 'bench')""")
    n_rows = n_motions * n_ch
    flat_key = key.ravel().astype(np.int32)
    del key, mutate, other
    sid_all = wsid.ravel()[flat_key]
    con.execute("SET preserve_insertion_order = false")
    if boundaries:
        # boundary lists exist once per window-channel; rows copy them by key
        wkeys = np.arange(n_windows * n_ch, dtype=np.int32)
        fr = [np.round(np.asarray(t) * wmeta[k // n_ch, 2]).astype(np.int64).tolist()
              for k, t in zip(wkeys.tolist(), btimes.ravel())]
        con.register("bounds_in", pa.table({
            "key": wkeys, "bf": pa.array(fr, pa.list_(pa.int64())),
            "bt": pa.array(list(btimes.ravel()), pa.list_(pa.float64())),
            "bv": pa.array(list(bvalues.ravel()), pa.list_(pa.float64()))}))
        con.execute("CREATE TEMP TABLE bounds AS SELECT * FROM bounds_in")
    t_load0 = time.perf_counter()
    chunk = 100_000 * n_ch  # rows per insert: bounded memory
    for lo in range(0, n_rows, chunk):
        hi = min(n_rows, lo + chunk)
        r = np.arange(lo, hi, dtype=np.int64)
        rows = pa.table({"motion_id": r // n_ch + 1, "idx": (r % n_ch).astype(np.int32),
                         "sid": sid_all[lo:hi], "key": flat_key[lo:hi]})
        con.register("rows_in", rows)
        con.execute("INSERT INTO channels SELECT motion_id, idx, idx + 1 FROM rows_in")
        if boundaries:
            con.execute("""INSERT INTO structures SELECT 1, r.motion_id, r.idx, r.idx + 1, r.sid,
                           b.bf, b.bt, b.bv FROM rows_in r JOIN bounds b USING (key)""")
        else:
            con.execute("""INSERT INTO structures SELECT 1, motion_id, idx, idx + 1, sid,
                           []::BIGINT[], []::DOUBLE[], []::DOUBLE[] FROM rows_in""")
        con.unregister("rows_in")
    for seq, table in (("motions_id_seq", "motions"), ("strings_id_seq", "strings"),
                       ("channel_names_id_seq", "channel_names"), ("param_sets_id_seq", "param_sets"),
                       ("skeletons_id_seq", "skeletons")):
        # advance the sequences past the bulk-loaded ids, as real inserts would have
        nxt = con.execute(f"SELECT max(id) FROM {table}").fetchall()[0][0]
        con.execute(f"SELECT max(nextval('{seq}')) FROM range({int(nxt)})")
    con.execute("CHECKPOINT")
    t_total = time.perf_counter() - t0
    con.close()
    return {"analyse_s": t_analyse, "generate_s": t_gen, "load_s": t_total - (t_load0 - t0),
            "build_s": t_total, "rows": n_rows, "distinct_strings": len(uniq),
            "motions": n_motions, "channels": n_ch}


def timeit(fn, values, repeat: int) -> tuple[float, float, object]:
    ts = []
    out = None
    for i in range(repeat):
        t = time.perf_counter()
        out = fn(values[i % len(values)])
        ts.append(time.perf_counter() - t)
    ts.sort()
    return statistics.median(ts) * 1e3, ts[min(len(ts) - 1, round(0.95 * (len(ts) - 1)))] * 1e3, out


QUERIES = {
    "2-term": ('RightForeArm.Xrotation ~ "{r}" and LeftUpLeg.Xrotation ~ "^UD"',
               ["^SU", "^DUD", "^UDU", "SUS$", "^D$"]),
    "glob": ('Right*.Zrotation ~ "{r}"', ["^SUSD", "DSUS", "^USDU", "SDSU"]),
    "count": ("count(U in RightArm.*) > {r}", ["5", "6", "7", "8"]),
}

# The naive baseline evaluates per channel row (60 M rows): the regex (or the symbol
# count) is computed for every row of ``structures`` in a materialised CTE, which the
# optimiser cannot shrink with the channel filter.  ``{s}`` is the string expression:
# ``t.string`` lets DuckDB run the regex once per dictionary entry of each vector (its own
# dictionary trick, "naive, DuckDB-optimised"); the CASE makes the vector flat, so the
# regex runs on every row ("naive per row", the baseline).
_NAIVE_ROWS = ("WITH r AS MATERIALIZED (SELECT s.motion_id, s.name_id, {expr} AS v "
               "FROM structures s JOIN strings t ON t.id = s.string_id WHERE s.param_set_id = 1) ")
_FLAT = "CASE WHEN s.motion_id > 0 THEN t.string END"
NAIVE = {
    "2-term": (_NAIVE_ROWS.format(expr="regexp_matches({s}, ?)") +
               "SELECT count(*) FROM (SELECT r.motion_id FROM r JOIN channel_names c ON c.id = r.name_id "
               "WHERE r.v AND c.name = 'RightForeArm.Xrotation' INTERSECT SELECT s.motion_id FROM structures s "
               "JOIN strings t ON t.id = s.string_id JOIN channel_names c ON c.id = s.name_id "
               "WHERE c.name = 'LeftUpLeg.Xrotation' AND regexp_matches({s}, '^UD'))"),
    "glob": (_NAIVE_ROWS.format(expr="regexp_matches({s}, ?)") +
             "SELECT count(DISTINCT r.motion_id) FROM r JOIN channel_names c ON c.id = r.name_id "
             "WHERE r.v AND c.name GLOB 'Right*.Zrotation'"),
    "count": ("SELECT count(*) FROM (" + _NAIVE_ROWS.format(
        expr="length(regexp_replace({s}, '[^U]', '', 'g'))") +
        "SELECT r.motion_id FROM r JOIN channel_names c ON c.id = r.name_id "
        "WHERE c.name GLOB 'RightArm.*' GROUP BY r.motion_id HAVING sum(r.v) > CAST(? AS INTEGER))"),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motions", type=int, default=1_000_000)
    ap.add_argument("--windows", type=int, default=20_000)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--dir", type=Path, default=None, help="library directory (default: a temp dir)")
    ap.add_argument("--keep", action="store_true", help="keep the library directory")
    ap.add_argument("--reuse", action="store_true",
                    help="time the queries on the library already in --dir (no rebuild)")
    ap.add_argument("--rebuild-index", action="store_true",
                    help="with --reuse: rebuild the search index and the string-id matrix (timed)")
    ap.add_argument("--no-report", action="store_true", help="skip timing the report")
    ap.add_argument("--boundaries", action="store_true",
                    help="store the real boundary lists (default: empty lists; search never reads "
                         "them, and 60 M rows of lists take minutes and many GB to write)")
    args = ap.parse_args()

    root = args.dir or Path(tempfile.mkdtemp(prefix="bench_search_"))
    if args.reuse and (root / "catalog.duckdb").exists():
        print(f"library: reusing {root}")
    else:
        if (root / "catalog.duckdb").exists():
            shutil.rmtree(root)
        rng = np.random.default_rng(20040923)
        info = build_library(root, args.motions, rng, args.windows, args.boundaries)
        print(f"library: {info['motions']:,} motions x {info['channels']} channels = "
              f"{info['rows']:,} structure rows, {info['distinct_strings']:,} distinct strings")
        print(f"build: {info['build_s']:.1f} s (SMSR of the CMU trials {info['analyse_s']:.1f} s, "
              f"sampling {info['generate_s'] - info['analyse_s']:.1f} s, "
              f"DuckDB load {info['load_s']:.1f} s)")

    import duckdb

    from store.search._matrix import build_matrix
    from store.search._query import compile_filter
    from store.search._search import (
        INDEX_DB,
        ensure_search_index,
        forget_patterns,
        rebuild_search_index,
        search,
    )

    con = duckdb.connect(str(root / "catalog.duckdb"))
    lib = _BenchLib(con, root)
    t = time.perf_counter()
    if args.rebuild_index:
        ensure_search_index(lib)  # attaches the index file
        t = time.perf_counter()
        source = rebuild_search_index(lib)
    else:
        source = ensure_search_index(lib)
    print(f"search index ({source}) and string-id matrix: built in {time.perf_counter() - t:.1f} s")
    if args.rebuild_index:
        from store.search._search import _fingerprint

        t = time.perf_counter()
        build_matrix(con, f"{INDEX_DB}.search_index", root, _fingerprint(con))
        print(f"  of which the string-id matrix alone: {time.perf_counter() - t:.1f} s")

    print(f"\n{'query':7} {'p50':>8} {'p95':>8} {'warm p50':>9} {'warm p95':>9} {'no-cache p50':>12} "
          f"{'index p50':>10} {'plain SQL p50':>13} {'naive p50':>10} {'speed-up':>8} "
          f"{'naive-opt p50':>11} {'vs opt':>7} {'matches':>9}  example")
    ok = True
    reload: list[float] = []
    for label, (template, values) in QUERIES.items():
        queries = [template.format(r=v) for v in values]
        first = search(lib, queries[0], limit=20)  # warm-up (attaches the index)

        def plain(q: str) -> int:
            where, params = compile_filter(q, 1)
            return con.execute(f"SELECT count(*) FROM motions m WHERE {where}", params).fetchall()[0][0]

        # the three methods agree on the first query before anything is timed
        flat = NAIVE[label].replace("{s}", _FLAT)
        opt = NAIVE[label].replace("{s}", "t.string")
        n_search = int(first.schema.metadata[b"total_matches"])
        n_plain = plain(queries[0])
        n_naive = con.execute(flat, [values[0]]).fetchall()[0][0]
        n_opt = con.execute(opt, [values[0]]).fetchall()[0][0]
        assert n_search == n_plain == n_naive == n_opt, (label, n_search, n_plain, n_naive, n_opt)
        assert first.schema.metadata[b"engine"] == b"matrix", label
        # the matrix path and the SQL path over the sorted index return the same table
        # (ids, order, scores, matches) for every query value
        for q in queries:
            a, b = search(lib, q, limit=20), search(con, q, limit=20, param_set=1)
            assert b.schema.metadata[b"engine"] == b"sql"
            assert (a.to_pylist(), a.schema.metadata[b"total_matches"]) == \
                (b.to_pylist(), b.schema.metadata[b"total_matches"]), q
        def cold(q: str):
            # the first evaluation of the pattern since the catalog last changed: only the
            # library state and the dictionaries come from the library's cache
            forget_patterns(lib)
            return search(lib, q, limit=20)

        def uncached(q: str):
            lib.generation += 1  # as after a write: the state is read again
            return search(lib, q, limit=20)

        for q in queries:  # cold, warm and uncached answer alike
            a = search(lib, q, limit=20)
            for b in (cold(q), uncached(q), search(lib, q, limit=20)):
                assert (a.to_pylist(), a.schema.metadata) == (b.to_pylist(), b.schema.metadata), q
        s50, _, _ = timeit(lambda q: search(con, q, limit=20, param_set=1), queries,
                             max(3, args.repeat // 4))
        u50, _, _ = timeit(uncached, queries, max(3, args.repeat // 2))
        # after a write: the first search reads the state, the second loads the cached
        # copy of the motions' metadata (once per generation); both outside the timings
        t_first = time.perf_counter()
        uncached(queries[0])
        t_second = time.perf_counter()
        search(lib, queries[0], limit=20)
        t_end = time.perf_counter()
        reload.append((t_second - t_first) * 1e3)
        reload.append((t_end - t_second) * 1e3)
        w50, w95, _ = timeit(lambda q: search(lib, q, limit=20), queries, args.repeat)
        p50, p95, _ = timeit(cold, queries, args.repeat)
        f50, _, _ = timeit(plain, queries, max(3, args.repeat // 4))
        n50, _, _ = timeit(lambda v, sql=flat: con.execute(sql, [v]).fetchall()[0][0], values, 3)
        o50, _, _ = timeit(lambda v, sql=opt: con.execute(sql, [v]).fetchall()[0][0], values, 3)
        speed = n50 / p50
        ok &= p50 <= 100 and speed >= 10
        print(f"{label:7} {p50:6.1f}ms {p95:6.1f}ms {w50:7.1f}ms {w95:7.1f}ms {u50:10.1f}ms "
              f"{s50:8.1f}ms {f50:11.1f}ms {n50:8.1f}ms {speed:7.1f}x {o50:9.1f}ms "
              f"{o50 / p50:6.1f}x {n_search:9,}  {queries[0]}")
    print(f"after a write (per query): first search {', '.join(f'{v:.0f}' for v in reload[::2])} ms "
          f"(state read), second {', '.join(f'{v:.0f}' for v in reload[1::2])} ms (+ the copy of "
          "the motions' metadata)")
    load = os.getloadavg()
    print(f"\ntarget p50 <= 100 ms and >= 10x the naive scan: {'met' if ok else 'NOT met'} "
          f"(load average {load[0]:.1f} / {load[1]:.1f} on {os.cpu_count()} cores)")
    print("(p50/p95 = store.search.search, limit 20, over the string-id matrix, each pattern "
          "evaluated afresh (cold: the library state and dictionaries cached, the per-pattern "
          "results not);\n warm = the same with the per-pattern results cached; no-cache = the "
          "state read again on every search, as after a write;\n index = the same "
          "search over the sorted index without the matrix;\n plain SQL = compile_filter over "
          "structures; naive = regexp_matches on every one of the channel rows; naive-opt = the "
          "same SQL on DuckDB's dictionary vectors)")
    import resource

    print(f"peak RSS of the benchmark process: "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")

    if not args.no_report:
        from store.report import report

        t = time.perf_counter()
        rep = report(lib)
        print(f"report numbers: {time.perf_counter() - t:.1f} s "
              f"({rep['motions']:,} motions, {rep['frames']:,} frames, {rep['hours']:.1f} h"
              f"{'' if args.boundaries else '; boundary lists empty, so no segment durations'})")
    con.close()
    if not args.keep and args.dir is None:
        shutil.rmtree(root)


class _BenchLib:
    """What search needs from a Library: the connection, the directory and the write
    generation (the per-library cache of ``store.search``)."""

    def __init__(self, con, path: Path) -> None:
        self.con = con
        self.path = path
        self.read_only = False
        #: the benchmark writes nothing through ``con`` (a Library bumps this on its writes)
        self.generation = 0

    def current_param_set(self):
        from analysis import SMSRParams

        return 1, SMSRParams()


if __name__ == "__main__":
    main()
