"""Ingest throughput, end to end (parse + analyse + effectors + store), against pybvh's
parse-only throughput on the same files in the same run.

Usage: ``python benchmarks/bench_ingest.py [--repeats N] [--jobs N] [DATA_DIR]``

Every BVH under ``DATA_DIR`` (default ``../shared/data``) is ingested into a fresh
library per repeat by :func:`store.ingest.ingest` (worker processes parse and analyse,
the calling process commits).  The time covers the whole call: starting the workers,
hashing, parsing, dropping T-pose frames, unit guesses, SMSR of every channel, final
hand positions in the task frame (forward kinematics), Parquet frames and the DuckDB
commit (fsynced).  Module imports are done before timing, for both sides.  The figure
is the best of ``N`` repeats (the 2 cores are shared with other work).  All repeats run
in one process, so from the second on its compiled kernels are loaded, as in any
long-running process (which then also forks its workers before doing its first file);
the first, cold run is printed as well.  Target: ingest >= 2x pybvh's parse-only MB/s
with 2 cores.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from store import Library
from store.ingest import default_jobs, ingest


def _pybvh_parse(files: list[Path], repeats: int) -> tuple[float, list[Path]]:
    import pybvh

    usable = []
    for f in files:
        try:
            pybvh.read_bvh_file(f)
            usable.append(f)
        except Exception:  # noqa: BLE001, S110 - pybvh's own limits; left out of its sum
            pass
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for f in usable:
            pybvh.read_bvh_file(f)
        best = min(best, time.perf_counter() - t0)
    return best, usable


def _ingest_once(files: list[Path], jobs: int) -> tuple[float, int, int, list]:
    tmp = Path(tempfile.mkdtemp(prefix="bench_ingest_"))
    try:
        with Library.open(tmp / "lib", create=True) as lib:
            t0 = time.perf_counter()
            result = ingest(lib, files, jobs=jobs)
            seconds = time.perf_counter() - t0
            size = sum(p.stat().st_size for p in (tmp / "lib").rglob("*") if p.is_file())
        return seconds, result.ingested, size, result.failed
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="?", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=default_jobs())
    args = ap.parse_args()

    warnings.simplefilter("ignore")  # pybvh warns about up-axis guesses
    files = sorted(Path(args.data).rglob("*.bvh"))
    if not files:
        sys.exit(f"no BVH files under {args.data}")
    size_mb = sum(f.stat().st_size for f in files) / 1e6

    # warm imports and numba caches on both sides
    import retarget  # noqa: F401
    from store import formats

    formats.load(files[0])

    pybvh_s, usable = _pybvh_parse(files, args.repeats)
    pybvh_mb = sum(f.stat().st_size for f in usable) / 1e6

    rows = []
    cold = None
    for jobs in sorted({1, args.jobs}, reverse=True):
        best = None
        for _ in range(args.repeats):
            run = _ingest_once(files, jobs)
            cold = run[0] if cold is None else cold
            if best is None or run[0] < best[0]:
                best = run
        rows.append((jobs, *best))
    rows.reverse()

    pybvh_rate = pybvh_mb / pybvh_s
    print(f"files: {len(files)} BVH ({size_mb:.2f} MB), best of {args.repeats}")
    print(f"pybvh read_bvh_file (parse only, {len(usable)} files)  {pybvh_rate:6.1f} MB/s  "
          f"({pybvh_s * 1e3:.0f} ms)")
    for jobs, seconds, n, lib_bytes, failed in rows:
        rate = size_mb / seconds
        print(f"motionlib ingest --jobs {jobs:<2} end to end       {rate:6.1f} MB/s  "
              f"{n / seconds:6.1f} motions/s  ({seconds * 1e3:.0f} ms, {n} motions, "
              f"library {lib_bytes / 1e6:.1f} MB, {len(failed)} failed)  "
              f"ratio {rate / pybvh_rate:.2f}x")
        for f in failed:
            print(f"   failed: {f['error']}")
    print(f"first run of the process (kernels other than the parser not yet loaded), "
          f"--jobs {args.jobs}: {cold * 1e3:.0f} ms, "
          f"ratio {size_mb / cold / pybvh_rate:.2f}x")
    best_rate = size_mb / min(r[1] for r in rows)
    print(f"best ratio vs pybvh parse-only: {best_rate / pybvh_rate:.2f}x (target >= 2x)")


if __name__ == "__main__":
    main()
