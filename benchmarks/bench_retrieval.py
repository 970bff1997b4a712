"""Retrieval speed on a synthetic library of 1,000,000 motions, and simulate end to end.

Part 1 builds the ``effectors`` rows of a million motions from the distribution of
the real ones: the final right- and left-hand positions (task frame, metres) of the
23 CMU trials in ../shared/data, smoothed into a kernel density (a real point chosen
at random plus Gaussian noise of half the real spread per axis); half the motions get
a stature (uniform 1.50-1.95 m) so that the stature bound of the search is exercised.
It then times, on the same targets in the same run:

- ``rank`` (k-d tree, top 5), without a filter and with a ``--where`` that keeps 10 %;
- ``rank_full_scan`` (every row scored with numpy), the baseline;
- the index life cycle through DuckDB: fingerprint, rebuild + persist, reload.

Part 2 ingests the bundled samples (store/data/samples) into a fresh library and
times ``motionlib simulate`` end to end: in process (open library, rank, MoM, write
BVH, store variant) and as a subprocess (what a user waits for, imports included).

Run: ``.venv/bin/python benchmarks/bench_retrieval.py [--n 1000000] [--queries 300]``.
Target: retrieval p50 <= 5 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = Path(os.environ.get("MOTIONLIB_SHARED_DATA", REPO.parent / "shared" / "data"))

from store.simulate._retrieval import (
    build_index,
    library_fingerprint,
    open_index,
    rank,
    rank_full_scan,
)


def real_positions() -> tuple[np.ndarray, list[str]]:
    """Final hand positions of the CMU trials, task frame, metres: (n, 3) and labels."""
    from retarget import final_effector_task_m
    from store.formats import leading_tpose_frames, load

    points, labels = [], []
    for path in sorted((SHARED / "cmu" / "bvh").rglob("*.bvh")):
        motion = load(path)
        motion = motion.drop_frames(leading_tpose_frames(motion))
        for joint in ("RightHand", "LeftHand"):
            points.append(np.asarray(final_effector_task_m(motion, joint), dtype=np.float64).reshape(3))
            labels.append(f"{path.stem}:{joint}")
    return np.asarray(points), labels


def synthetic_rows(real: np.ndarray, n: int, seed: int = 7) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    spread = real.std(axis=0)
    pick = rng.integers(0, real.shape[0], size=2 * n)
    pos = real[pick] + rng.normal(0.0, 0.5 * spread, size=(2 * n, 3))
    ids = np.repeat(np.arange(1, n + 1, dtype=np.int64), 2)
    effector = np.tile(np.array(["right_hand", "left_hand"], dtype=object), n)
    joint = np.where(effector == "right_hand", "RightHand", "LeftHand").astype(object)
    stature = np.repeat(np.where(rng.random(n) < 0.5, rng.uniform(1.5, 1.95, n), np.nan), 2)
    return {"motion_id": ids, "effector": effector, "joint": joint, "x_m": pos[:, 0],
            "y_m": pos[:, 1], "z_m": pos[:, 2], "stature_m": stature}


def pct(times: list[float]) -> str:
    a = np.asarray(times) * 1e3
    return f"p50 {np.percentile(a, 50):8.3f} ms   p95 {np.percentile(a, 95):8.3f} ms   (n={a.size})"


def bench_retrieval(n: int, n_queries: int) -> dict:
    real, _ = real_positions()
    print(f"real final hand positions: {real.shape[0]} (23 CMU trials x 2 hands); "
          f"mean {np.round(real.mean(0), 3)} m, std {np.round(real.std(0), 3)} m")
    t0 = time.perf_counter()
    rows = synthetic_rows(real, n)
    t1 = time.perf_counter()
    index = build_index(rows)
    t2 = time.perf_counter()
    print(f"synthetic library: {n:,} motions, {index.size:,} effector rows; rows {t1 - t0:.2f} s, "
          f"k-d trees {t2 - t1:.2f} s")
    rng = np.random.default_rng(11)
    targets = real[rng.integers(0, real.shape[0], n_queries)] + rng.normal(0, 0.3, (n_queries, 3))
    allowed = np.sort(rng.choice(np.arange(1, n + 1), n // 10, replace=False))
    out = {}
    for label, kw in (("tree, no filter", {}), ("tree, --stature 1.75", {"stature": 1.75}),
                      ("tree, filter keeps 10%", {"allowed": allowed})):
        rank(index, targets[0], top=5, **kw)  # warm-up
        times = []
        for t in targets:
            s = time.perf_counter()
            rank(index, t, top=5, **kw)
            times.append(time.perf_counter() - s)
        out[label] = times
        print(f"  {label:28s} {pct(times)}")
    scan = []
    for t in targets[: max(10, n_queries // 10)]:
        s = time.perf_counter()
        ref = rank_full_scan(index, t, top=5)
        scan.append(time.perf_counter() - s)
        assert [c.motion_id for c in ref] == [c.motion_id for c in rank(index, t, top=5)]
    out["full scan"] = scan
    print(f"  {'full scan (baseline)':28s} {pct(scan)}")
    p50_tree = float(np.median(out["tree, no filter"]))
    print(f"  speed-up at p50: {np.median(scan) / p50_tree:.0f}x; target p50 <= 5 ms: "
          f"{'met' if p50_tree * 1e3 <= 5 else 'NOT met'}")
    return {"rows": rows, "index": index, "times": out}


def bench_lifecycle(rows: dict) -> None:
    """Fingerprint / rebuild + persist / reload of the index through a DuckDB catalog."""
    import duckdb
    import pyarrow as pa

    class Lib:
        def __init__(self, path: Path, con) -> None:
            self.path, self.con, self.read_only = path, con, False

    tmp = Path(tempfile.mkdtemp(prefix="bench-retrieval-"))
    try:
        con = duckdb.connect(str(tmp / "catalog.duckdb"))
        ids = np.unique(rows["motion_id"])
        motions = pa.table({"id": ids, "origin": np.full(ids.size, "file"),
                            "superseded_by": pa.nulls(ids.size, pa.int64()), "meta": np.full(ids.size, "{}")})
        eff = pa.table({k: (rows[k].astype(str) if rows[k].dtype == object else rows[k])
                        for k in ("motion_id", "effector", "joint", "x_m", "y_m", "z_m")})
        con.register("motions_in", motions)
        con.register("effectors_in", eff)
        con.execute("CREATE TABLE motions AS SELECT * FROM motions_in")
        con.execute("CREATE TABLE effectors AS SELECT * FROM effectors_in")
        lib = Lib(tmp, con)
        s = time.perf_counter()
        library_fingerprint(con)
        t_fp = time.perf_counter() - s
        s = time.perf_counter()
        _, how = open_index(lib)
        t_build = time.perf_counter() - s
        s = time.perf_counter()
        _, how2 = open_index(lib)
        t_load = time.perf_counter() - s
        size = (tmp / "index" / "effectors.pkl").stat().st_size
        print(f"index life cycle on DuckDB ({rows['motion_id'].size:,} rows): {how} in {t_build:.2f} s, "
              f"{how2} in {t_load:.2f} s (fingerprint check included), file {size / 1e6:.0f} MB; "
              f"fingerprint alone {t_fp:.2f} s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def bench_simulate(repeats: int) -> None:
    from store import Library
    from store.simulate._simulate import simulate

    samples = REPO / "store" / "data" / "samples"
    tmp = Path(tempfile.mkdtemp(prefix="bench-simulate-"))
    lib_dir = tmp / "lib"
    script = Path(sys.executable).with_name("motionlib")
    motionlib = [str(script)] if script.exists() else [sys.executable, "-c", "from store.cli import main; main()"]
    try:
        s = time.perf_counter()
        subprocess.run([*motionlib, "init", "--lib", str(lib_dir)], check=True, capture_output=True, cwd=REPO)
        subprocess.run([*motionlib, "ingest", str(samples), "--metadata", str(samples / "trials.csv"),
                        "--lib", str(lib_dir), "--json"], check=True, capture_output=True, cwd=REPO)
        print(f"bundled library ingested in {time.perf_counter() - s:.1f} s")
        with Library.open(lib_dir, read_only=True) as lib:
            final = lib.con.execute(
                "SELECT x_m, y_m, z_m FROM effectors e JOIN motions m ON m.id = e.motion_id "
                "WHERE m.name = '02_06' AND e.effector = 'right_hand'").fetchone()
        target = np.asarray(final) + np.array([0.15, 0.0, 0.1])
        inproc, sub, retr, mom = [], [], [], []
        for i in range(repeats):
            s = time.perf_counter()
            with Library.open(lib_dir) as lib:
                sim = simulate(lib, target, output=tmp / f"in{i}.bvh", store=True)
            inproc.append(time.perf_counter() - s)
            retr.append(sim.retrieval_s)
            mom.append(sum(a.time_s for a in sim.attempts))
        print(f"simulate in process (chosen {sim.chosen}, mode {sim.report.get('mode')}, "
              f"hand error {sim.report.get('hand_error_m'):.1e} m): median {np.median(inproc):.2f} s, "
              f"min {min(inproc):.2f} s (n={repeats}); of which retrieval (index check + rank) "
              f"median {1e3 * np.median(retr):.1f} ms, load + task frame + MoM {np.median(mom):.2f} s, "
              f"the rest (open, write BVH, store variant) {np.median(np.subtract(inproc, np.add(retr, mom))):.2f} s")
        for i in range(repeats):
            s = time.perf_counter()
            subprocess.run([*motionlib, "simulate", "--target", *map(str, target), "--lib", str(lib_dir),
                            "-o", str(tmp / f"sub{i}.bvh"), "--json"], check=True, capture_output=True, cwd=REPO)
            sub.append(time.perf_counter() - s)
        print(f"motionlib simulate (subprocess, imports included): median {np.median(sub):.2f} s, "
              f"min {min(sub):.2f} s (n={repeats})")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="synthetic motions")
    ap.add_argument("--queries", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5, help="simulate runs")
    ap.add_argument("--skip-simulate", action="store_true")
    ap.add_argument("--only-simulate", action="store_true")
    args = ap.parse_args()
    if args.only_simulate:
        bench_simulate(args.repeats)
        return
    res = bench_retrieval(args.n, args.queries)
    bench_lifecycle(res["rows"])
    if not args.skip_simulate:
        bench_simulate(args.repeats)
    print(json.dumps({"n": args.n, "p50_ms": 1e3 * float(np.median(res["times"]["tree, no filter"])),
                      "full_scan_p50_ms": 1e3 * float(np.median(res["times"]["full scan"]))}))


if __name__ == "__main__":
    main()
