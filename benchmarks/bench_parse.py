"""BVH parse throughput: motionlib's reader against pybvh 0.9 on the same files, same run.

Usage: ``python benchmarks/bench_parse.py [--repeats N] [DATA_DIR]``

Every BVH file under ``DATA_DIR`` (default ``../shared/data``) is parsed by both
readers; the figure is total bytes / total time of the best of ``N`` repeats of the
whole set, the readers taking turns within each repeat (best-of and turns filter out
the other workers on the shared cores).  pybvh is
timed through its public ``read_bvh_file`` and through its bare text parser
``io._extract_bvh_file_info`` (no ``Bvh`` object, no up-axis guess), so the ratio is
shown against both.  Files pybvh cannot read are listed and left out of both sums.
Target: motionlib >= 2x pybvh.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from store.formats import bvh


def _best(readers: dict, files: list[Path], repeats: int) -> dict[str, float]:
    """Best total time of each reader; the readers take turns within every repeat so
    that load from other processes on the shared cores hits all of them alike."""
    best = dict.fromkeys(readers, float("inf"))
    for _ in range(repeats):
        for name, fn in readers.items():
            t0 = time.perf_counter()
            for f in files:
                fn(f)
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="?", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()

    import pybvh
    from pybvh import io as pybvh_io

    warnings.simplefilter("ignore")  # pybvh warns about up-axis guesses
    files = sorted(Path(args.data).rglob("*.bvh"))
    usable, skipped = [], []
    for f in files:
        try:
            pybvh.read_bvh_file(f)
            usable.append(f)
        except Exception as e:  # noqa: BLE001 - report whatever pybvh rejects
            skipped.append((f.name, f"{type(e).__name__}: {str(e)[:80]}"))
        bvh.load(f)  # ours must read every file; also warms the caches
    size_mb = sum(f.stat().st_size for f in usable) / 1e6

    times = _best({"ours": bvh.load, "theirs": pybvh.read_bvh_file,
                   "bare": pybvh_io._extract_bvh_file_info}, usable, args.repeats)
    ours, theirs, bare = times["ours"], times["theirs"], times["bare"]
    print(f"files: {len(usable)} of {len(files)} BVH ({size_mb:.2f} MB), best of {args.repeats}")
    for name, reason in skipped:
        print(f"  pybvh cannot read {name}: {reason}")
    print(f"motionlib bvh.load           {size_mb / ours:8.1f} MB/s  ({ours * 1e3:.1f} ms)")
    print(f"pybvh read_bvh_file          {size_mb / theirs:8.1f} MB/s  ({theirs * 1e3:.1f} ms)")
    print(f"pybvh _extract_bvh_file_info {size_mb / bare:8.1f} MB/s  ({bare * 1e3:.1f} ms)")
    print(f"ratio vs read_bvh_file: {theirs / ours:.2f}x   vs bare parser: {bare / ours:.2f}x   (target >= 2x)")


if __name__ == "__main__":
    main()
