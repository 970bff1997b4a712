"""Ingest on a Dask cluster: the figures the scale table of docs/cluster.md rests on.

Usage: ``python benchmarks/bench_cluster.py [--repeats N] [--commit-motions N] [DATA_DIR]``

Measured in one run, on the BVH files under ``DATA_DIR`` (default ``../shared/data/cmu``,
else ``tests/data/cmu``):

1. **Per-file worker cost**: :func:`store.ingest._prepare.work_chunk` on each file in this process
   (warm: imports and compiled kernels loaded): hash, parse, units, SMSR, effectors, frames
   encoding and the frames file write, and the catalog rows' pickled size (what a worker
   sends back).  CPU seconds per file and per MB.
2. **Ingest throughput** through ``--cluster`` with a ``LocalCluster`` of 1 and 2 worker
   processes (the machine has 2 cores), and the local pool with 2 workers as the baseline;
   each the best of ``N`` ingests into a fresh library, after one warm-up ingest that loads
   the workers' code.
3. **The driver's commit throughput**: catalog rows (as workers return them) committed by
   :meth:`Library.commit_batch` alone, in batches of 64 / 256 / 1024 motions, into a catalog
   that grows to ``--commit-motions`` motions; motions/s at the start and at the end (does
   the single writer slow down as the catalog grows?), by the clock and per CPU second
   of the process (all threads): on a loaded machine the clock shows the share of the
   cores the process got, the CPU figure what an idle core sustains.

The load average is printed before and after: this machine is shared with other work,
so the figures are lower bounds of what 2 idle cores do.
"""

from __future__ import annotations

import argparse
import os
import pickle
import shutil
import statistics
import sys
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from store import Library
from store.ingest import ingest
from store.ingest._prepare import IngestOptions, work_chunk, worker_state
from store.library._frames import FramesStore


def _load() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def per_file_cost(files: list[Path], tmp: Path) -> list[dict]:
    """Worker cost of each file, warm (the first pass loads the code and is discarded)."""
    store = FramesStore(str(tmp / "frames"))
    state = worker_state(IngestOptions(param_set_id=1), frozenset(), store)
    work_chunk([(files[0], 1)], state)
    rows = []
    for i, f in enumerate(files):
        c0, t0 = time.process_time(), time.perf_counter()
        (status, _, value, size), = work_chunk([(f, i + 1)], state)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        if status != "ok":
            continue
        rows.append({"file": f.name, "bytes": size, "cpu_s": cpu, "wall_s": wall,
                     "frames": value.catalog.motion["n_frames"],
                     "channels": value.catalog.motion["n_channels"],
                     "result_bytes": len(pickle.dumps(value, protocol=5)), "value": value})
    return rows


def _ingest_seconds(files: list[Path], **kw) -> float:
    tmp = Path(tempfile.mkdtemp(prefix="bench_cluster_"))
    try:
        with Library.open(tmp / "lib", create=True) as lib:
            t0 = time.perf_counter()
            res = ingest(lib, files, **kw)
            seconds = time.perf_counter() - t0
        assert res.ingested == len(files) and not res.failed, res.failed
        return seconds
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def throughput(files: list[Path], repeats: int) -> dict[str, float]:
    from distributed import Client, LocalCluster

    out = {}
    _ingest_seconds(files, jobs=2)  # warm this process
    out["local pool, 2 processes"] = min(_ingest_seconds(files, jobs=2) for _ in range(repeats))
    for n in (1, 2):
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                          dashboard_address=":0") as cluster, Client(cluster) as client:
            _ingest_seconds(files, cluster=client)  # the workers load their code
            out[f"cluster, {n} worker{'s' if n > 1 else ''}"] = min(
                _ingest_seconds(files, cluster=client) for _ in range(repeats))
    return out


def commit_throughput(prepared: list, total: int, batch: int, tmp: Path) -> dict[str, float]:
    """Commit ``total`` copies of the prepared motions (new ids and hashes) in batches."""
    lib_dir = tmp / f"commit-{batch}"
    with Library.open(lib_dir, create=True) as lib:
        frames = "0" * 32 + ".parquet"  # rows only: the frames file is not read here
        rates, cpu_rates = [], []
        n = 0
        rows_per_motion = statistics.mean(
            1 + 2 * p.catalog.motion["n_channels"] + len(p.catalog.effectors) for p in prepared)
        while n < total:
            ids = lib._next_ids("motions_id_seq", batch)
            chunk = [replace(prepared[(n + k) % len(prepared)], motion_id=mid,
                             frames=(frames, k), content_hash=f"{mid:064x}")
                     for k, mid in enumerate(ids)]
            c0, t0 = time.process_time(), time.perf_counter()
            lib.commit_batch(chunk)
            rates.append(batch / (time.perf_counter() - t0))
            # CPU of all this process's threads (DuckDB's too): what an idle core sustains
            cpu_rates.append(batch / max(time.process_time() - c0, 1e-9))
            n += batch
        k = max(1, len(rates) // 10)
        return {"first_motions_s": statistics.median(rates[:k]),
                "last_motions_s": statistics.median(rates[-k:]),
                "first_cpu_motions_s": statistics.median(cpu_rates[:k]),
                "last_cpu_motions_s": statistics.median(cpu_rates[-k:]),
                "rows_per_motion": rows_per_motion, "motions": n}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = REPO.parent / "shared" / "data" / "cmu"
    if not default.is_dir():
        print(f"{default} is missing: using tests/data/cmu")
        default = REPO / "tests" / "data" / "cmu"
    ap.add_argument("data", nargs="?", default=str(default))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--commit-motions", type=int, default=20_000)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    files = sorted(Path(args.data).rglob("*.bvh"))
    if not files:
        sys.exit(f"no BVH files under {args.data}")
    mb = sum(f.stat().st_size for f in files) / 1e6
    print(f"{len(files)} BVH files, {mb:.1f} MB; {os.cpu_count()} cores; {_load()}")

    tmp = Path(tempfile.mkdtemp(prefix="bench_cluster_"))
    try:
        rows = per_file_cost(files, tmp)
        cpu = [r["cpu_s"] for r in rows]
        per_mb = sum(cpu) / (sum(r["bytes"] for r in rows) / 1e6)
        print("\n1. per-file worker cost (warm, one process)")
        print(f"   median {statistics.median(cpu) * 1e3:.1f} ms CPU/file, mean "
              f"{statistics.mean(cpu) * 1e3:.1f} ms, max {max(cpu) * 1e3:.1f} ms; "
              f"{per_mb * 1e3:.1f} ms CPU/MB ({1 / per_mb:.1f} MB/s per worker); mean file "
              f"{statistics.mean(r['bytes'] for r in rows) / 1e6:.2f} MB, "
              f"{statistics.mean(r['frames'] for r in rows):.0f} frames x "
              f"{statistics.mean(r['channels'] for r in rows):.0f} channels")
        print(f"   result sent to the driver: median "
              f"{statistics.median(r['result_bytes'] for r in rows) / 1e3:.1f} kB/file (catalog "
              f"rows, pickled); frames written by the worker: "
              f"{sum(p.stat().st_size for p in (tmp / 'frames').iterdir()) / len(rows) / 1e3:.0f}"
              f" kB/file")

        print(f"\n2. ingest throughput (best of {args.repeats}, warm workers)")
        for label, secs in throughput(files, args.repeats).items():
            print(f"   {label:28s} {secs:6.2f} s  {len(files) / secs:6.1f} files/s  "
                  f"{mb / secs:5.1f} MB/s")

        print(f"\n3. driver commit throughput (catalog rows only, up to "
              f"{args.commit_motions} motions)")
        prepared = [r["value"] for r in rows]
        for batch in (64, 256, 1024):
            c = commit_throughput(prepared, args.commit_motions, batch, tmp)
            print(f"   batch {batch:5d}: wall {c['first_motions_s']:5.0f} motions/s at the start, "
                  f"{c['last_motions_s']:5.0f} at {c['motions']} motions; per CPU second "
                  f"{c['first_cpu_motions_s']:5.0f} -> {c['last_cpu_motions_s']:5.0f} motions/s "
                  f"({c['last_cpu_motions_s'] * c['rows_per_motion']:,.0f} catalog rows/s; "
                  f"{c['rows_per_motion']:.0f} rows per motion)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"\n{_load()}")


if __name__ == "__main__":
    main()
