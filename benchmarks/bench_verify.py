"""What verifying stored frames costs: export and analyze with and without the checks.

Usage: ``python benchmarks/bench_verify.py [--repeats N] [DATA_DIR]``

Every BVH under ``DATA_DIR`` (default ``tests/data``: the 23 CMU takes and the 8 quirk
files) is ingested once into a temporary library.  Then, alternating the two modes in
each repeat (so that a change of the machine's load hits both alike):

- *read*: ``Library.load_motion`` of every motion (decode only: the part verification
  adds to);
- *export*: ``Library.export`` of every motion to CSV and to BVH;
- *analyze*: ``store.ingest.analyze`` of the whole library into a new parameter set, in
  this process (``jobs=1``, so that both modes run the same code on one core).

"verified" is the default reader (Parquet page CRC-32 checks and the SHA-256 digest of the
decoded frames); "unverified" is ``FrameReader(verify=False)``, which exists for this
comparison only.  Printed: best and median of N repeats of the process's CPU time and of
the wall-clock time, motions/s, MB of decoded float64 per second (both from the best CPU
time), the cost in per cent, and the load average.  On a machine shared with other work
the CPU time is the figure to compare (wall-clock time then measures mostly the other
processes); compare the two modes of one run, not runs.  Goal: <= 10 % on export and
analyze.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from store import Library
from store.ingest import _ingest as ingest_mod
from store.ingest import analyze, ingest
from store.library._frames import FrameReader


def _reader(lib: Library, verify: bool) -> None:
    lib.frames.close()
    lib.frames = FrameReader(lib.path, verify=verify)


def _time(fn: Callable[[], None]) -> tuple[float, float]:
    """Wall-clock and CPU seconds of this process (everything runs in it: jobs=1)."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data", nargs="?", default=str(REPO / "tests" / "data"))
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    files = sorted(Path(args.data).rglob("*.bvh"))
    if not files:
        sys.exit(f"no BVH files under {args.data}")
    tmp = Path(tempfile.mkdtemp(prefix="bench_verify_"))
    try:
        with Library.open(tmp / "lib", create=True) as lib:
            result = ingest(lib, files)
            ids = [r[0] for r in lib.con.execute("SELECT id FROM motions ORDER BY id").fetchall()]
            nbytes = sum(lib.load_motion(i).values.nbytes for i in ids)
            params = lib.current_param_set()[1]
            print(f"{len(ids)} motions from {len(files)} files ({len(result.failed)} failed), "
                  f"{nbytes / 1e6:.1f} MB of decoded frames")
            out = tmp / "out"
            out.mkdir()

            def read() -> None:
                for i in ids:
                    lib.load_motion(i)

            def export() -> None:
                for i in ids:
                    lib.export(i, out / f"{i}.csv")
                    lib.export(i, out / f"{i}.bvh")

            def analyse(verify: bool) -> Callable[[], None]:
                def run() -> None:
                    # analyze's workers make their own reader (_init_analyze); with jobs=1
                    # that happens in this process, so the mode is set where it is made
                    init = ingest_mod._init_analyze

                    def init_mode(lib_path, p, pos_m):
                        init(lib_path, p, pos_m)
                        ingest_mod._STATE["reader"] = FrameReader(lib_path, verify=verify)

                    ingest_mod._init_analyze = init_mode
                    try:
                        report = analyze(lib, params, jobs=1)
                        assert report["analysed"] == len(ids) and not report["damaged"]
                    finally:
                        ingest_mod._init_analyze = init
                return run

            tasks = {"read": lambda v: read, "export": lambda v: export, "analyze": analyse}
            times: dict[str, dict[bool, list[tuple[float, float]]]] = {
                k: {True: [], False: []} for k in tasks}
            loads = []
            for rep in range(args.repeats):
                for name, make in tasks.items():
                    # alternate which mode goes first
                    for verify in ((True, False) if rep % 2 == 0 else (False, True)):
                        _reader(lib, verify)
                        times[name][verify].append(_time(make(verify)))
                loads.append(os.getloadavg())
            _reader(lib, True)
        print("load average (1, 5, 15 min) at the end of each repeat: "
              + "; ".join(", ".join(f"{v:.2f}" for v in la) for la in loads))
        print(f"{'task':8} {'mode':10} {'cpu best':>9} {'cpu med':>8} {'wall best':>10} "
              f"{'wall med':>9} {'motions/s':>10} {'MB/s':>7} {'cost cpu best':>14} "
              f"{'cpu med':>8} {'wall best':>10}")
        for name, by in times.items():
            base = _stats(by[False])
            for verify in (False, True):
                st = _stats(by[verify])
                # cost: cpu best, cpu median, wall best against the unverified run
                cost = ("" if not verify else
                        "".join(f"{100 * (a / b - 1):+.1f} %".rjust(w)
                                for a, b, w in zip(st, base, (14, 9, 11))))
                print(f"{name:8} {'verified' if verify else 'unverified':10} {st[0]:9.3f} "
                      f"{st[1]:8.3f} {st[2]:10.3f} {st[3]:9.3f} {len(ids) / st[0]:10.1f} "
                      f"{nbytes / 1e6 / st[0]:7.1f} {cost}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _stats(runs: list[tuple[float, float]]) -> tuple[float, float, float, float]:
    """``(cpu best, cpu median, wall best, wall median)``."""
    wall, cpu = [r[0] for r in runs], [r[1] for r in runs]
    return min(cpu), statistics.median(cpu), min(wall), statistics.median(wall)


if __name__ == "__main__":
    main()
