"""The synthetic catalog of the search benchmarks (``bench_search.py``, ``bench_search_scale.py``,
``bench_serve.py``): N motions x 60 CMU channels written in the store schema.

* The strings come from the real distribution: every CMU BVH trial in
  ``../shared/data/cmu/bvh`` is analysed with SMSR; a synthetic motion is a random time
  window (1.5-12 s) of one real trial, whose per-channel string is the run of the trial's
  segments the window covers (the boundary points inside the window, the window ends as
  first/last point), and 15 % of a recorded motion's channels take the same channel of
  another window (more distinct combinations, same marginals).
* 30 % of the motions are generalised variants of an earlier synthetic motion: the
  generalisation preserves every string (the paper's Eq. 5), so they repeat their source's
  strings, and they get ``origin = 'variant'`` and a ``variants`` row.
* Metadata (subject, description, category) comes from the real CMU trial index.

The tables are created from the SQLAlchemy models of ``store/library/_models.py`` and the
rows bulk-loaded from Arrow in chunks of :data:`CHUNK` motions, so that the build holds
4 bytes per motion x channel (the window x channel key of each cell) plus one chunk.
Boundary lists are stored empty unless ``boundaries`` (search never reads them; 6*10^7 rows
of real lists take minutes and ~10 GB to write).
"""

from __future__ import annotations

import csv
import statistics
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"

JOINTS = ("LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot", "Spine",
          "Spine1", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
          "RightShoulder", "RightArm", "RightForeArm", "RightHand")
ROOT_CHANNELS = ("Hips.Xposition", "Hips.Yposition", "Hips.Zposition", "Hips.Zrotation",
                 "Hips.Yrotation", "Hips.Xrotation")
CHANNELS = ROOT_CHANNELS + tuple(f"{j}.{k}" for j in JOINTS
                                 for k in ("Zrotation", "Yrotation", "Xrotation"))

#: Motions generated and inserted per step.
CHUNK = 250_000

#: The three timed queries: a template and the values rotated through it.
QUERIES = {
    "2-term": ('RightForeArm.Xrotation ~ "{r}" and LeftUpLeg.Xrotation ~ "^UD"',
               ["^SU", "^DUD", "^UDU", "SUS$", "^D$"]),
    "glob": ('Right*.Zrotation ~ "{r}"', ["^SUSD", "DSUS", "^USDU", "SDSU"]),
    "count": ("count(U in RightArm.*) > {r}", ["5", "6", "7", "8"]),
}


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


def motion_keys(n: int, n_windows: int, rng: np.random.Generator):
    """Per motion its window, variant flag and source, and ``key[i, c]``: the window x
    channel whose string motion ``i`` has on channel ``c`` (int32, 4 B per cell), drawn
    chunk by chunk."""
    n_ch = len(CHANNELS)
    win = rng.integers(0, n_windows, n).astype(np.int32)
    is_var = rng.random(n) < 0.3
    is_var[0] = False
    src = np.where(is_var, (rng.random(n) * np.arange(n)).astype(np.int64), -1)
    win = np.where(is_var, win[np.maximum(src, 0)], win)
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
        # sources inside it are followed a few levels (chains of variants)
        early = v & (s < lo)
        k[early] = key[s[early]]
        inner = np.flatnonzero(v & (s >= lo))
        for _ in range(3):
            k[inner] = k[s[inner] - lo]
        key[lo:hi] = k
    return win, is_var, src, key


def build_catalog(root: Path, n: int, rng: np.random.Generator, n_windows: int = 20_000,
                  memory: str = "3GB", boundaries: bool = False) -> dict:
    """Write ``root/catalog.duckdb`` with ``n`` synthetic motions; returns timings and sizes
    (``analyse_s``: SMSR of the CMU trials, ``generate_s``: up to the sampled keys,
    ``load_s``: the DuckDB load, ``build_s``: all)."""
    import duckdb
    import sqlalchemy as sa

    from store.library._models import SEQUENCES, metadata

    t0 = time.perf_counter()
    real = real_structures()
    t_analyse = time.perf_counter() - t0
    strings, btimes, bvalues, wmeta = make_windows(real, n_windows, rng, with_bounds=boundaries)
    n_ch = len(CHANNELS)
    uniq, inverse = np.unique(strings.ravel().astype(str), return_inverse=True)
    wsid = (inverse + 1).astype(np.int32)  # string id by window x channel key
    win, is_var, src, key = motion_keys(n, n_windows, rng)
    t_gen = time.perf_counter() - t0

    root.mkdir(parents=True, exist_ok=True)
    db = root / "catalog.duckdb"
    engine = sa.create_engine(f"duckdb:///{db}")
    with engine.begin() as conn:
        for seq in SEQUENCES:
            seq.create(conn, checkfirst=True)
        metadata.create_all(conn)
    engine.dispose()
    t_load0 = time.perf_counter()
    con = duckdb.connect(str(db), config={"memory_limit": memory, "threads": 2})
    con.execute("SET preserve_insertion_order = false")
    con.execute("INSERT INTO skeletons VALUES (1, 'bench', 19, 'Hips', '[]', ?, 0.0564, 'Y', "
                "'{}', now())", [list(CHANNELS)])
    con.execute("INSERT INTO channel_names SELECT i + 1, n, split_part(n, '.', 1), "
                "CASE WHEN n LIKE '%position' THEN 'position' ELSE 'rotation' END, "
                "left(split_part(n, '.', 2), 1) FROM (SELECT unnest(?) n, "
                "generate_subscripts(?, 1) - 1 i)", [list(CHANNELS), list(CHANNELS)])
    u = uniq.astype(str)
    con.register("strings_in", pa.table({
        "id": np.arange(1, len(u) + 1, dtype=np.int64), "string": u,
        "n_segments": np.char.str_len(u), "n_u": np.char.count(u, "U"),
        "n_d": np.char.count(u, "D"), "n_s": np.char.count(u, "S")}))
    con.execute("INSERT INTO strings SELECT * FROM strings_in")
    con.unregister("strings_in")
    con.execute("INSERT INTO param_sets VALUES (1, 1/60, 1/6, 1.0, 0.01, 1, true, now(), 'bench')")
    if boundaries:
        # boundary lists exist once per window x channel; rows copy them by key
        wkeys = np.arange(n_windows * n_ch, dtype=np.int32)
        fr = [np.round(np.asarray(t) * wmeta[k // n_ch, 2]).astype(np.int64).tolist()
              for k, t in zip(wkeys.tolist(), btimes.ravel())]
        con.register("bounds_in", pa.table({
            "key": wkeys, "bf": pa.array(fr, pa.list_(pa.int64())),
            "bt": pa.array(list(btimes.ravel()), pa.list_(pa.float64())),
            "bv": pa.array(list(bvalues.ravel()), pa.list_(pa.float64()))}))
        con.execute("CREATE TEMP TABLE bounds AS SELECT * FROM bounds_in")
        con.unregister("bounds_in")
    trials = read_trials()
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
        con.register("variants_in", pa.table({"motion_id": ids[var],
                                              "source": src[lo:hi][var] + 1}))
        con.execute("INSERT INTO variants SELECT motion_id, source, 'generalize', 'null', '{}', "
                    "'{}', now() FROM variants_in")
        con.unregister("variants_in")
        flat = key[lo:hi].ravel()
        r = np.arange(flat.size, dtype=np.int64)
        con.register("rows_in", pa.table({
            "motion_id": r // n_ch + lo + 1, "idx": (r % n_ch).astype(np.int32),
            "sid": wsid[flat].astype(np.int64), "key": flat}))
        con.execute("INSERT INTO channels SELECT motion_id, idx, idx + 1 FROM rows_in")
        if boundaries:
            con.execute("INSERT INTO structures SELECT 1, r.motion_id, r.idx, r.idx + 1, r.sid, "
                        "b.bf, b.bt, b.bv FROM rows_in r JOIN bounds b USING (key)")
        else:
            con.execute("INSERT INTO structures SELECT 1, motion_id, idx, idx + 1, sid, "
                        "[]::BIGINT[], []::DOUBLE[], []::DOUBLE[] FROM rows_in")
        con.unregister("rows_in")
    for seq, table in (("motions_id_seq", "motions"), ("strings_id_seq", "strings"),
                       ("channel_names_id_seq", "channel_names"),
                       ("param_sets_id_seq", "param_sets"), ("skeletons_id_seq", "skeletons")):
        # advance the sequences past the bulk-loaded ids, as real inserts would have
        nxt = con.execute(f"SELECT max(id) FROM {table}").fetchall()[0][0]
        con.execute(f"SELECT max(nextval('{seq}')) FROM range({int(nxt)})")
    con.execute("CHECKPOINT")
    con.close()
    t_total = time.perf_counter() - t0
    return {"analyse_s": t_analyse, "generate_s": t_gen, "load_s": time.perf_counter() - t_load0,
            "build_s": t_total, "rows": n * n_ch, "distinct_strings": len(uniq),
            "motions": n, "channels": n_ch}


def timeit(fn, values, repeat: int) -> tuple[float, float, object]:
    """p50 and p95 (ms) of ``fn`` over ``repeat`` calls with ``values`` rotated, and the
    last result."""
    ts = []
    out = None
    for i in range(repeat):
        t = time.perf_counter()
        out = fn(values[i % len(values)])
        ts.append(time.perf_counter() - t)
    ts.sort()
    return statistics.median(ts) * 1e3, ts[min(len(ts) - 1, round(0.95 * (len(ts) - 1)))] * 1e3, out


class BenchLib:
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
