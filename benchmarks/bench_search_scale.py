"""Structure search as the catalog grows: 10^5, 10^6, 3x10^6 and 10^7 motions x 60 channels.

Usage: ``python benchmarks/bench_search_scale.py [--sizes 100000,1000000,...] [--dir D]``

Each size runs in its own process (so that its peak memory is its own), which

* builds a catalog in the store schema with :mod:`bench_search`'s generator (strings
  from the real distribution: random time windows of the SMSR strings of the CMU trials in
  ``../shared/data/cmu``, 15 % of channels from another window, 30 % variants that repeat
  their source's strings, CMU metadata), written in chunks of motions so that memory
  stays bounded (the generator's arrays are 4 bytes per motion x channel, never the 40
  of the one-shot build in bench_search.py); boundary lists are empty (search never
  reads them);
* builds the search index and the string-id matrix through
  :func:`store.search._search.ensure_search_index` (DuckDB limited to ``--duckdb-memory``);
* checks that the matrix search and the SQL path over the sorted index return the same
  table for the first value of each query;
* times the 2-term, glob and count queries of bench_search.py through
  :func:`store.search._search.search` (limit 20), each pattern evaluated afresh
  (``forget_patterns`` before every search: only the library state and dictionaries
  are cached), p50 and p95 over ``--repeat`` searches with the query values rotated.

Printed per size: build time (catalog, index + matrix), disk size (catalog, index,
matrix), the process's peak RSS, p50/p95 per query, and the load average.  The machine's
24 GiB are shared with other work: ``--max-rss-gb`` stops before a size whose estimated
peak would not fit.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import bench_search as bs

#: Motions generated and inserted per step.
CHUNK = 250_000


def build(root: Path, n: int, rng: np.random.Generator, n_windows: int, memory: str) -> dict:
    """The catalog of ``n`` synthetic motions in ``root/catalog.duckdb``; returns timings."""
    import duckdb
    import sqlalchemy as sa

    from store.library._models import SEQUENCES, metadata

    t0 = time.perf_counter()
    real = bs.real_structures()
    strings, _, _, wmeta = bs.make_windows(real, n_windows, rng)
    n_ch = len(bs.CHANNELS)
    uniq, inverse = np.unique(strings.ravel().astype(str), return_inverse=True)
    wsid = (inverse + 1).astype(np.int32)  # by window x channel key
    win = rng.integers(0, n_windows, n).astype(np.int32)
    is_var = rng.random(n) < 0.3
    is_var[0] = False
    src = np.where(is_var, (rng.random(n) * np.arange(n)).astype(np.int64), -1)
    win = np.where(is_var, win[np.maximum(src, 0)], win)
    # key[i, c] = window x channel whose string motion i has on channel c (4 B per cell)
    key = np.empty((n, n_ch), dtype=np.int32)
    ch = np.arange(n_ch, dtype=np.int32)[None, :]
    for lo in range(0, n, CHUNK):
        hi = min(n, lo + CHUNK)
        k = win[lo:hi, None] * n_ch + ch
        mutate = (rng.random((hi - lo, n_ch)) < 0.15) & ~is_var[lo:hi, None]
        k = np.where(mutate, rng.integers(0, n_windows, (hi - lo, n_ch), dtype=np.int32) * n_ch
                     + ch, k)
        v, s = is_var[lo:hi], src[lo:hi]
        # a variant repeats its source's strings: sources before this chunk are final,
        # sources inside it are followed a few levels, as in bench_search.py
        early = v & (s < lo)
        k[early] = key[s[early]]
        inner = np.flatnonzero(v & (s >= lo))
        for _ in range(3):
            k[inner] = k[s[inner] - lo]
        key[lo:hi] = k
    t_gen = time.perf_counter() - t0

    root.mkdir(parents=True, exist_ok=True)
    db = root / "catalog.duckdb"
    engine = sa.create_engine(f"duckdb:///{db}")
    with engine.begin() as conn:
        for seq in SEQUENCES:
            seq.create(conn, checkfirst=True)
        metadata.create_all(conn)
    engine.dispose()
    con = duckdb.connect(str(db), config={"memory_limit": memory, "threads": 2})
    con.execute("SET preserve_insertion_order = false")
    con.execute("INSERT INTO skeletons VALUES (1, 'bench', 19, 'Hips', '[]', ?, 0.0564, 'Y', "
                "'{}', now())", [list(bs.CHANNELS)])
    con.execute("INSERT INTO channel_names SELECT i + 1, n, split_part(n, '.', 1), "
                "CASE WHEN n LIKE '%position' THEN 'position' ELSE 'rotation' END, "
                "left(split_part(n, '.', 2), 1) FROM (SELECT unnest(?) n, "
                "generate_subscripts(?, 1) - 1 i)", [list(bs.CHANNELS), list(bs.CHANNELS)])
    u = uniq.astype(str)
    con.register("strings_in", pa.table({
        "id": np.arange(1, len(u) + 1, dtype=np.int64), "string": u,
        "n_segments": np.char.str_len(u), "n_u": np.char.count(u, "U"),
        "n_d": np.char.count(u, "D"), "n_s": np.char.count(u, "S")}))
    con.execute("INSERT INTO strings SELECT * FROM strings_in")
    con.unregister("strings_in")
    con.execute("INSERT INTO param_sets VALUES (1, 1/60, 1/6, 1.0, 0.01, 1, true, now(), 'bench')")
    trials = bs.read_trials()
    t_subj = np.array([t["subject"] for t in trials], dtype=object)
    t_desc = np.array([t["description"] for t in trials], dtype=object)
    t_cat = np.array([t["category"] for t in trials], dtype=object)
    for lo in range(0, n, CHUNK):
        hi = min(n, lo + CHUNK)
        ids = np.arange(lo + 1, hi + 1, dtype=np.int64)
        tri = rng.integers(0, len(trials), hi - lo)
        w = win[lo:hi]
        con.register("motions_in", pa.table({
            "id": ids, "name": pa.array([f"syn{i:08d}" for i in range(lo, hi)]),
            "origin": np.where(is_var[lo:hi], "variant", "file"), "subject": t_subj[tri],
            "trial": (tri % 40 + 1).astype(str), "description": t_desc[tri],
            "category": t_cat[tri], "fps": wmeta[w, 2], "duration_s": wmeta[w, 1],
            "n_frames": np.round(wmeta[w, 1] * wmeta[w, 2]).astype(np.int64) + 1}))
        con.execute(f"""
            INSERT INTO motions (id, name, version, origin, source_path, content_hash, file_size,
                format, fps, file_fps, n_frames, first_frame, duration_s, n_channels, unit_m,
                up_axis, skeleton_id, subject, trial, description, category, meta, notes,
                frames_file, frames_row_group, ingested_at, superseded_by)
            SELECT id, name, 1, origin, NULL, md5(name), NULL, 'bvh', fps, fps, n_frames, 1,
                   duration_s, {n_ch}, 0.0564, 'Y', 1, subject, trial, description, category,
                   '{{}}', '[]', 'bench.parquet', 0, now(), NULL FROM motions_in""")
        con.unregister("motions_in")
        var = np.flatnonzero(is_var[lo:hi])
        con.register("variants_in", pa.table({"motion_id": ids[var], "source": src[lo:hi][var] + 1}))
        con.execute("INSERT INTO variants SELECT motion_id, source, 'generalize', 'null', '{}', "
                    "'{}', now() FROM variants_in")
        con.unregister("variants_in")
        flat = key[lo:hi].ravel()
        r = np.arange(flat.size, dtype=np.int64)
        con.register("rows_in", pa.table({
            "motion_id": r // n_ch + lo + 1, "idx": (r % n_ch).astype(np.int32),
            "sid": wsid[flat].astype(np.int64)}))
        con.execute("INSERT INTO channels SELECT motion_id, idx, idx + 1 FROM rows_in")
        con.execute("INSERT INTO structures SELECT 1, motion_id, idx, idx + 1, sid, "
                    "[]::BIGINT[], []::DOUBLE[], []::DOUBLE[] FROM rows_in")
        con.unregister("rows_in")
    for seq, table in (("motions_id_seq", "motions"), ("strings_id_seq", "strings"),
                       ("channel_names_id_seq", "channel_names"),
                       ("param_sets_id_seq", "param_sets"), ("skeletons_id_seq", "skeletons")):
        nxt = con.execute(f"SELECT max(id) FROM {table}").fetchall()[0][0]
        con.execute(f"SELECT max(nextval('{seq}')) FROM range({int(nxt)})")
    con.execute("CHECKPOINT")
    con.close()
    return {"generate_s": t_gen, "build_s": time.perf_counter() - t0,
            "distinct_strings": len(uniq)}


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.exists() else 0


def one_size(n: int, root: Path, repeat: int, memory: str) -> dict:
    import duckdb

    from store.search._search import ensure_search_index, forget_patterns, search

    rng = np.random.default_rng(20040923)
    info = build(root, n, rng, 20_000, memory)
    con = duckdb.connect(str(root / "catalog.duckdb"), config={"memory_limit": memory,
                                                              "threads": 2})
    lib = bs._BenchLib(con, root)
    t = time.perf_counter()
    ensure_search_index(lib)
    info["index_s"] = time.perf_counter() - t
    info["disk"] = {"catalog": _size(root / "catalog.duckdb"),
                    "index": _size(root / "index" / "search.duckdb"),
                    "matrix": _size(root / "index" / "matrix")}
    info["queries"] = {}
    for label, (template, values) in bs.QUERIES.items():
        queries = [template.format(r=v) for v in values]
        a = search(lib, queries[0], limit=20)
        assert a.schema.metadata[b"engine"] == b"matrix", label
        b = search(con, queries[0], limit=20, param_set=1)  # the SQL path, same answer
        assert (a.to_pylist(), a.schema.metadata[b"total_matches"]) == \
            (b.to_pylist(), b.schema.metadata[b"total_matches"]), label

        def cold(q: str):
            forget_patterns(lib)
            return search(lib, q, limit=20)

        p50, p95, _ = bs.timeit(cold, queries, repeat)
        info["queries"][label] = {"p50_ms": p50, "p95_ms": p95,
                                  "matches": int(a.schema.metadata[b"total_matches"]),
                                  "example": queries[0]}
    con.close()
    info["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    info["load"] = os.getloadavg()
    return info


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100000,1000000,3000000,10000000")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--dir", type=Path, default=None)
    ap.add_argument("--duckdb-memory", default="3GB")
    ap.add_argument("--max-rss-gb", type=float, default=8.0,
                    help="skip a size whose peak RSS, extrapolated from the last, exceeds this")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if not (bs.SHARED / "cmu" / "bvh").is_dir():
        sys.exit(f"{bs.SHARED / 'cmu' / 'bvh'} is missing: the strings come from those trials")
    base = args.dir or Path(tempfile.mkdtemp(prefix="bench_search_scale_"))
    if args.one is not None:
        print(json.dumps(one_size(args.one, base, args.repeat, args.duckdb_memory)))
        return
    print(f"{os.cpu_count()} cores; load average %.2f %.2f %.2f" % os.getloadavg())
    print(f"{'motions':>11} {'build s':>8} {'index s':>8} {'catalog':>8} {'index':>7} "
          f"{'matrix':>7} {'peak RSS':>9}  " + "  ".join(f"{q + ' p50/p95 ms':>20}"
                                                     for q in bs.QUERIES) + "  load")
    last = r = None
    for n in (int(s) for s in args.sizes.split(",")):
        if last is not None and last[1] * n / last[0] / 1024 > args.max_rss_gb:
            print(f"{n:>11,} skipped: peak RSS would be ~{last[1] * n / last[0] / 1024:.1f} GB "
                  f"(> --max-rss-gb {args.max_rss_gb:g})")
            continue
        root = base / f"n{n}"
        shutil.rmtree(root, ignore_errors=True)
        out = subprocess.run([sys.executable, __file__, "--one", str(n), "--dir", str(root),
                              "--repeat", str(args.repeat), "--duckdb-memory",
                              args.duckdb_memory], capture_output=True, text=True, check=False)
        shutil.rmtree(root, ignore_errors=True)
        if out.returncode != 0:
            print(f"{n:>11,} failed:\n{out.stderr[-2000:]}")
            break
        r = json.loads(out.stdout.strip().splitlines()[-1])
        d = r["disk"]
        gb = 1 << 30
        print(f"{n:>11,} {r['build_s']:8.1f} {r['index_s']:8.1f} {d['catalog'] / gb:7.2f}G "
              f"{d['index'] / gb:6.2f}G {d['matrix'] / gb:6.2f}G {r['peak_rss_mb'] / 1024:8.2f}G  "
              + "  ".join(f"{q['p50_ms']:9.1f} / {q['p95_ms']:7.1f}" for q in r["queries"].values())
              + "  {:.1f} {:.1f} {:.1f}".format(*tuple(r["load"])), flush=True)
        last = (n, r["peak_rss_mb"])
    if args.dir is None:
        shutil.rmtree(base, ignore_errors=True)
    if r is None:
        sys.exit(1)
    print("(build = generation + DuckDB load of the catalog; index = sorted search index + "
          "string-id matrix; queries: each pattern evaluated afresh, limit 20; "
          f"distinct strings {r['distinct_strings']:,}; examples: "
          + "; ".join(q["example"] for q in r["queries"].values()) + ")")
    print("load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))


if __name__ == "__main__":
    main()
