"""A synthetic library of N motions (default 100,000) made from the real CMU ones.

Usage: ``python benchmarks/bench_synthetic_library.py [--n N] [--jobs J] [--lib DIR] [--seed S]``

How a synthetic motion is made (in worker processes; the calling process is the one
writer, committing in batches exactly as ``motionlib ingest`` does):

1. pick one of the 23 CMU trials (T-pose frame dropped, units resolved) and a random
   window of 1.5-5 s of it (real motions are mostly a few seconds long; whole trials
   would make a 100k library of ~100 GB for no extra insight);
2. SMSR of the window, then the paper's motion generalization (``generalize_motion``)
   with random boundary moves on 12 random rotation channels (all 93 would triple the
   generation time, which is not what is measured here): each U/D segment's
   displacement scaled by a factor in [1, 1.25], each S segment's by [0.5, 1], each
   interior boundary time moved by up to 40 % of its slack over eps_time (so
   ``check_boundary_points`` passes; a channel whose proposal fails keeps its points);
3. stored like an ingested motion: SMSR of the variant (the real check), final hand
   positions in the task frame, frames to Parquet (written by the worker, 32 motions
   per file), rows to the catalog by the one writer (256 motions per commit), and a
   ``variants`` row pointing at the source trial (origin ``synthetic``).

Reported: the build rate (wall clock, generation included), the ingest rate (the
store's share: SMSR + effectors in the workers, commit in the writer, timed per stage),
library size on disk (catalog, frames), bytes per stored frame, rows per table.  ``--n`` runs a smaller library; the rate is
steady after the first batches, so a smaller run extrapolates linearly in time and
size.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from analysis import DEFAULT_PARAMS, check_boundary_points, generalize_motion
from store import Library
from store.ingest import default_jobs, ingest, prepare_motion
from store.ingest._ingest import _STATE, _results
from store.ingest._prepare import analyse

BATCH = 256
CHUNK = 32
MOVED_CHANNELS = 12


def _moved_points(cs, eps_dx: float, eps_time: float, rng: np.random.Generator):
    """Random structure-preserving boundary points for one channel, or None."""
    t = np.asarray(cs.boundary_times, dtype=float)
    b = np.asarray(cs.boundary_values, dtype=float)
    if len(t) < 2:
        return None
    dx = np.diff(b)
    factor = np.where(np.array([s in "UD" for s in cs.string]),
                      rng.uniform(1.0, 1.25, len(dx)), rng.uniform(0.5, 1.0, len(dx)))
    beta = b[0] + np.concatenate([[0.0], np.cumsum(dx * factor)])
    tau = t.copy()
    if len(t) > 2:
        seg = np.diff(t)
        slack = np.maximum(np.minimum(seg[:-1], seg[1:]) - eps_time, 0.0)
        tau[1:-1] = t[1:-1] + rng.uniform(-0.4, 0.4, len(slack)) * slack
    if check_boundary_points(cs.string, tau, beta, params=DEFAULT_PARAMS, eps_dx=eps_dx):
        return None
    return tau, beta


def _init(bases, base_ids, param_set_id, seed, lib_path) -> None:
    _STATE["lib_path"] = lib_path
    _STATE["bases"] = bases
    _STATE["base_ids"] = base_ids
    _STATE["pid"] = param_set_id
    _STATE["seed"] = seed


def _make(i: int):
    from store.ingest import channel_eps_dx

    t0 = time.perf_counter()
    rng = np.random.default_rng((_STATE["seed"], i))
    k = int(rng.integers(len(_STATE["bases"])))
    base = _STATE["bases"][k]
    n = round(rng.uniform(1.5, 5.0) * base.fps)
    n = min(n, base.n_frames)
    a = int(rng.integers(0, base.n_frames - n + 1))
    window = replace(base, values=base.values[a:a + n], times=base.times[a:a + n] - base.times[a],
                     first_frame=base.first_frame + a, name=f"{base.name}~syn{i:06d}", meta={})
    structure = analyse(window, DEFAULT_PARAMS)
    eps = channel_eps_dx(window, DEFAULT_PARAMS)
    rotations = [c for c, ch in enumerate(window.channels) if ch.kind == "rotation"]
    points = {}
    for c in rng.choice(rotations, size=min(MOVED_CHANNELS, len(rotations)), replace=False):
        moved = _moved_points(structure.channels[c], eps[c], DEFAULT_PARAMS.eps_time, rng)
        if moved is not None:
            points[window.channels[c].name] = moved
    values = generalize_motion(window.values, window.times, structure, points)
    variant = window.with_values(values)
    t1 = time.perf_counter()
    prepared = prepare_motion(variant, params=DEFAULT_PARAMS, param_set_id=_STATE["pid"],
                              origin="synthetic")
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, replace(prepared, variant={
        "source_motion_id": _STATE["base_ids"][k], "kind": "synthetic",
        "target": None, "params": {"window_start": a, "n_frames": n, "seed": _STATE["seed"],
                                   "moved_channels": len(points)}, "report": {}})


def _make_chunk(chunk: list[tuple[int, int]]):
    """Generate and prepare a chunk; its frames go to one Parquet file written here, in
    the worker, as ``ingest`` does (the writer then only commits catalog rows)."""
    from store.library._frames import frames_digest, motion_table, write_batch

    made = [_make(i) for i, _ in chunk]
    t0 = time.perf_counter()
    name = write_batch(_STATE["lib_path"], [
        motion_table(mid, p.motion.times, p.motion.values) for (_, mid), (_, _, p) in zip(chunk, made)])
    share = (time.perf_counter() - t0) / len(chunk)
    return [(g, a + share, replace(p, motion_id=mid, frames=(name, rg),
                                   frames_digest=frames_digest(p.motion.times, p.motion.values)))
            for rg, ((_, mid), (g, a, p)) in enumerate(zip(chunk, made))]


def _du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="Number of synthetic motions.")
    ap.add_argument("--jobs", type=int, default=default_jobs())
    ap.add_argument("--lib", type=Path, default=None, help="Keep the library here.")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    args = ap.parse_args()

    tmp = None
    lib_dir = args.lib
    if lib_dir is None:
        tmp = Path(tempfile.mkdtemp(prefix="bench_synth_"))
        lib_dir = tmp / "lib"
    try:
        with Library.open(lib_dir, create=True) as lib:
            real = sorted((args.data / "cmu" / "bvh").rglob("*.bvh"))
            res = ingest(lib, real, metadata=args.data / "cmu" / "trials.csv", jobs=args.jobs)
            base_ids = [lib.resolve(f.stem) for f in real]
            bases = [lib.load_motion(m) for m in base_ids]
            pid = lib.current_param_set()[0]
            print(f"sources: {len(bases)} CMU trials ingested in {res.seconds:.1f} s")

            start = time.perf_counter()
            frames = 0
            gen_s = prep_s = commit_s = 0.0
            pending = []
            last = start
            ids = lib._next_ids("motions_id_seq", args.n)
            tasks = [list(zip(range(i, min(i + CHUNK, args.n)), ids[i:i + CHUNK]))
                     for i in range(0, args.n, CHUNK)]
            results = _results(_make_chunk, tasks, args.jobs, _init,
                               (bases, base_ids, pid, args.seed, lib.path))
            items = (item for chunk in results for item in chunk)
            for done, (g, p, prepared) in enumerate(items, start=1):
                gen_s += g
                prep_s += p
                pending.append(prepared)
                frames += prepared.motion.n_frames
                if len(pending) >= BATCH:
                    t0 = time.perf_counter()
                    lib.commit_batch(pending)
                    commit_s += time.perf_counter() - t0
                    pending.clear()
                    now = time.perf_counter()
                    if now - last > 30:
                        print(f"  {done} motions, {done / (now - start):.0f} motions/s", flush=True)
                        last = now
            t0 = time.perf_counter()
            lib.commit_batch(pending)
            commit_s += time.perf_counter() - t0
            seconds = time.perf_counter() - start
            lib.con.execute("CHECKPOINT")
            counts = lib.counts()
        catalog = _du(lib_dir) - _du(lib_dir / "frames")
        frames_bytes = _du(lib_dir / "frames")
        total_frames = frames + sum(b.n_frames for b in bases)
        n_channels = bases[0].n_channels
        print(f"synthetic motions: {args.n} ({frames} frames x {n_channels} channels), "
              f"jobs {args.jobs}")
        print(f"build rate (wall, generation included): {args.n / seconds:.1f} motions/s, "
              f"{frames / seconds:,.0f} frames/s ({seconds:.1f} s)")
        per = {k: v / args.n * 1e3 for k, v in
               (("generate", gen_s), ("analyse+effectors+frames", prep_s), ("commit", commit_s))}
        print("per motion: " + ", ".join(f"{k} {v:.1f} ms" for k, v in per.items())
              + " (workers: generate, analyse, write frames; writer: commit)")
        # The store's share: workers analyse in parallel, the writer commits meanwhile.
        ingest_rate = 1e3 / max(per["analyse+effectors+frames"] / args.jobs, per["commit"])
        print(f"ingest rate (store only, {args.jobs} workers + writer): {ingest_rate:.1f} motions/s, "
              f"{ingest_rate * frames / args.n:,.0f} frames/s")
        print(f"size on disk: {(catalog + frames_bytes) / 1e6:,.1f} MB "
              f"(catalog {catalog / 1e6:,.1f} MB, frames {frames_bytes / 1e6:,.1f} MB)")
        print(f"bytes per frame: {(catalog + frames_bytes) / total_frames:.0f} total, "
              f"{frames_bytes / total_frames:.0f} Parquet frames, {catalog / total_frames:.0f} "
              f"catalog ({frames_bytes / total_frames / (n_channels + 1):.2f} B per stored value)")
        print("rows: " + ", ".join(f"{k} {v:,}" for k, v in counts.items()))
        if args.n < 100_000:
            scale = 100_000 / args.n
            print(f"extrapolated to 100,000: build {seconds * scale / 60:.0f} min, ingest "
                  f"{100_000 / ingest_rate / 60:.0f} min, "
                  f"{(catalog + frames_bytes) * scale / 1e9:.1f} GB")
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
