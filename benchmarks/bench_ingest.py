"""Ingest throughput: the whole ``motionlib ingest`` process against pybvh's parse-only
throughput, interleaved on one corpus of at least 150 MB; then the cost of each stage.

Usage: ``python benchmarks/bench_ingest.py [--rounds N] [--jobs N] [--copies K]
[--max-load L] [--settle S] [--warmup N] [--stages-only] [--compile-bytecode] [DATA_DIR]``

The corpus is built in a temporary folder from the CMU BVH files under ``DATA_DIR``
(default ``../shared/data/cmu/bvh``, the larger corpus beside the checkout; the
benchmark says so and stops when it is missing): ``K`` (default 10) copies of each file,
copy ``k`` with the last digit of its last frame set to ``k`` (a valid file, a distinct
content hash, so nothing is skipped as already present).

Each round, in alternating order, runs

* pybvh parse-only: a fresh Python process imports pybvh (not timed) and times
  ``pybvh.read_bvh_file`` over every file;
* ``motionlib ingest CORPUS --lib NEW --jobs N``: a fresh process into a library made by
  ``motionlib init`` just before (not timed); the time is the whole process, from spawn to
  exit, start-up (imports, numba cache loads) included.

Before the rounds, ``--warmup`` (default 1) untimed ingests fill numba's kernel cache and
the page cache.  Before each side the benchmark waits (at most ``--settle`` seconds) for
the 1-minute load average to fall to ``--max-load``: its own previous side lifts it.
The 1-minute load average is printed before each side of each round.  A ratio is only
reported when it was at most ``--max-load`` (default 0.5) before every measurement of the
round: on a loaded 2-core machine the one-process baseline is slowed more than the
two-process ingest, so a ratio measured then is not the machine's (it says so instead).

Python writes no bytecode when ``PYTHONDONTWRITEBYTECODE`` is set (this sandbox sets it),
so each ingest process then compiles motionlib's modules from source, which an installed
package (pip compiles on install) or a checkout's second run does not: ``--compile-bytecode``
compiles them once before the rounds (``compileall``), as an install would; the default
measures the checkout as it is, and the benchmark prints which it was.

``--stages`` (also run by default after the rounds) times each stage of preparing a file
in this one process over a sample of the corpus (read + hash, parse, T-pose rule, body
landmarks, forward kinematics subsample, unit guess, SMSR, hand effectors, frames encoding
and write) and the writer's catalog commit, as ms per MB of source.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

MIN_CORPUS_MB = 150.0

_PYBVH = """
import sys, time, warnings
warnings.simplefilter("ignore")
import pybvh
files = [l for l in sys.stdin.read().splitlines() if l]
t0 = time.perf_counter()
for f in files:
    pybvh.read_bvh_file(f)
print(time.perf_counter() - t0)
"""

_LAST_DIGIT = re.compile(rb"\d(?=\D*$)")


def build_corpus(src: Path, dst: Path, copies: int) -> list[Path]:
    """``copies`` distinct copies of every BVH under ``src`` (see the module docstring)."""
    files = sorted(src.rglob("*.bvh"))
    out = []
    for f in files:
        raw = f.read_bytes()
        m = _LAST_DIGIT.search(raw)
        if m is None:
            raise SystemExit(f"{f}: no digit to change")
        for k in range(copies):
            folder = dst / f"copy{k}"
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"{f.stem}_c{k}.bvh"
            path.write_bytes(raw[: m.start()] + str(k).encode() + raw[m.end():])
            out.append(path)
    return out


def load1() -> float:
    return os.getloadavg()[0]


def settle(max_load: float, limit_s: float) -> float:
    """Wait (at most ``limit_s``) until the 1-min load average is at most ``max_load``.

    The benchmark's own previous side (two busy processes for a few seconds) lifts the
    1-min average by 0.2-0.3, which decays with a 60 s time constant; without this wait an
    otherwise idle machine reads "loaded" from the second side on.  Returns the seconds
    waited; the load is still printed and checked after it.
    """
    t0 = time.monotonic()
    while load1() > max_load and time.monotonic() - t0 < limit_s:
        time.sleep(5)
    return time.monotonic() - t0


def time_pybvh(files: list[Path]) -> float:
    res = subprocess.run([sys.executable, "-c", _PYBVH], input="\n".join(map(str, files)),
                         capture_output=True, text=True, check=True)
    return float(res.stdout.strip().splitlines()[-1])


def _motionlib() -> list[str]:
    return [sys.executable, "-c", "from store.cli import main; main()"]


def time_ingest(corpus: Path, lib: Path, jobs: int) -> tuple[float, str]:
    shutil.rmtree(lib, ignore_errors=True)
    subprocess.run([*_motionlib(), "init", "--lib", str(lib)], check=True, cwd=REPO,
                   capture_output=True)
    t0 = time.perf_counter()
    res = subprocess.run([*_motionlib(), "ingest", str(corpus), "--lib", str(lib), "--jobs",
                          str(jobs)], check=False, cwd=REPO, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"ingest failed: {res.stderr.strip()[-2000:]}")
    return seconds, res.stdout.strip().splitlines()[-1]


def rounds(files: list[Path], corpus: Path, work: Path, n_rounds: int, jobs: int,
           max_load: float, settle_s: float = 0.0) -> None:
    mb = sum(f.stat().st_size for f in files) / 1e6
    print(f"corpus: {len(files)} BVH files, {mb:.1f} MB; ingest --jobs {jobs}; "
          f"{os.cpu_count()} CPUs")
    ratios, refused = [], []
    for r in range(1, n_rounds + 1):
        loads, times = {}, {}
        order = ("pybvh", "ingest") if r % 2 else ("ingest", "pybvh")
        for side in order:
            waited = settle(max_load, settle_s) if settle_s > 0 else 0.0
            loads[side] = load1()
            print(f"round {r}: load average (1 min) {loads[side]:.2f} before {side}"
                  + (f" (after waiting {waited:.0f} s for it to settle)" if waited >= 1 else ""),
                  flush=True)
            if side == "pybvh":
                times[side] = time_pybvh(files)
            else:
                times[side], summary = time_ingest(corpus, work / "lib", jobs)
        p_rate, i_rate = mb / times["pybvh"], mb / times["ingest"]
        line = (f"round {r}: pybvh parse-only {p_rate:6.1f} MB/s ({times['pybvh']:.2f} s); "
                f"motionlib ingest process {i_rate:6.1f} MB/s ({times['ingest']:.2f} s; {summary})")
        worst = max(loads.values())
        if worst > max_load:
            refused.append((r, worst))
            print(f"{line}; no ratio: load average {worst:.2f} > {max_load}")
        else:
            ratios.append(i_rate / p_rate)
            print(f"{line}; ratio {i_rate / p_rate:.2f}x")
    if ratios and not refused:
        print(f"ratio ingest / pybvh parse-only: median {statistics.median(ratios):.2f}x over "
              f"{len(ratios)} rounds (min {min(ratios):.2f}x, max {max(ratios):.2f}x; target >= 2x)")
    else:
        print(f"not reporting a ratio: the 1-min load average exceeded {max_load} in round(s) "
              f"{', '.join(f'{r} ({v:.2f})' for r, v in refused)}; other processes share the "
              "cores and slow the one-process baseline more than the two-process ingest, so "
              "the ratio would not be the machine's. Run it on an idle machine.")


def stages(files: list[Path], work: Path, sample: int) -> None:
    """Per-stage cost of preparing files, in this process, and of the writer's commit."""
    import warnings
    from dataclasses import replace

    from store import Library
    from store.formats import bvh
    from store.ingest import _ingest as ing
    from store.ingest import _prepare as prep
    from store.ingest import resolve_skip_frames
    from store.ingest._prepare import _slim
    from store.library import frames_dir, motion_table, write_batch
    from store.library._frames import encode_motion

    warnings.simplefilter("ignore")
    picked = files[:: max(1, len(files) // sample)][:sample]
    mb = sum(f.stat().st_size for f in picked) / 1e6
    lib_dir = work / "stages_lib"
    shutil.rmtree(lib_dir, ignore_errors=True)
    with Library.open(lib_dir, create=True) as lib:
        pid, params, pos_m = lib.param_set()
        stage_names = ("read+hash", "parse", "T-pose rule", "body landmarks", "FK subsample",
                       "unit guess", "SMSR", "hand effectors", "frames encode+digest",
                       "frames write", "fsync+commit")
        wall, cpu = dict.fromkeys(stage_names, 0.0), dict.fromkeys(stage_names, 0.0)
        ids = lib._next_ids("motions_id_seq", len(picked))
        # warm every kernel first (numba caches, imports), as a worker forked warm is
        warm = bvh.load(picked[0])
        ing.prepare_motion(warm.drop_frames(1), params=params, param_set_id=pid)
        motion_table(0, warm.times, warm.values)

        def clock(stage: str, fn, *a, **kw):
            t0, c0 = time.perf_counter(), time.process_time()
            out = fn(*a, **kw)
            wall[stage] += time.perf_counter() - t0
            cpu[stage] += time.process_time() - c0
            return out

        prepared, tables = [], []
        for path, mid in zip(picked, ids):
            digest, _, raw = clock("read+hash", prep._read_and_hash, path)
            motion = clock("parse", bvh.load_bytes, raw, path)
            n, _ = clock("T-pose rule", resolve_skip_frames, motion, "auto")
            motion = motion.drop_frames(n)
            motion, _ = clock("body landmarks", prep._apply_body_map, motion, None)
            sub = clock("FK subsample", ing.subsample_pose, motion)
            motion, _ = clock("unit guess", ing.resolve_units, motion, None, None, sub)
            structure = clock("SMSR", ing.analyse, motion, params, pos_m)
            clock("hand effectors", ing.hand_effectors, motion, sub)
            p = ing.prepare_motion(motion, params=params, param_set_id=pid, structure=structure,
                                   content_hash=digest, file_size=len(raw),
                                   source_path=str(path), sub=sub)
            table, digest = clock("frames encode+digest", encode_motion, mid, motion.times,
                                  motion.values)
            tables.append(table)
            prepared.append(replace(p, frames_digest=digest))
        # as a pool worker does: one frames file per task of up to BATCH_MOTIONS files, left
        # for the writer to fsync before its one catalog transaction per batch
        for lo in range(0, len(prepared), ing.BATCH_MOTIONS):
            part = slice(lo, lo + ing.BATCH_MOTIONS)
            name = clock("frames write", write_batch, lib.path, tables[part], durable=False)
            batch = [_slim(replace(p, motion_id=mid, frames=(name, rg), frames_pending=True))
                     for rg, (p, mid) in enumerate(zip(prepared[part], ids[part]))]
            clock("fsync+commit", lib.commit_batch, batch)
        n_files = len(list(frames_dir(lib.path).iterdir()))
    total, total_cpu = sum(wall.values()), sum(cpu.values())
    print(f"\nstages over {len(picked)} files ({mb:.1f} MB) in one process, warm "
          f"(load average {load1():.2f}; {n_files} frames files); CPU time excludes waiting "
          "for a core (the machine is shared) and for the disk:")
    print(f"  {'stage':<20} {'wall ms/MB':>10} {'CPU ms/MB':>10} {'CPU share':>10}")
    for stage in stage_names:
        print(f"  {stage:<20} {wall[stage] * 1e3 / mb:10.1f} {cpu[stage] * 1e3 / mb:10.1f} "
              f"{100 * cpu[stage] / total_cpu:9.1f}%")
    print(f"  {'total':<20} {total * 1e3 / mb:10.1f} {total_cpu * 1e3 / mb:10.1f}   "
          f"= {mb / total_cpu:.1f} MB/s of one core's CPU time")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="?", default=str(REPO.parent / "shared" / "data" / "cmu" / "bvh"))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--copies", type=int, default=10)
    ap.add_argument("--max-load", type=float, default=0.5)
    ap.add_argument("--settle", type=float, default=240.0,
                    help="seconds to wait, at most, before each side for the load to settle")
    ap.add_argument("--warmup", type=int, default=1,
                    help="untimed ingest runs before the rounds (numba's cache, the page cache)")
    ap.add_argument("--stage-files", type=int, default=60, help="files timed by --stages")
    ap.add_argument("--stages-only", action="store_true")
    ap.add_argument("--compile-bytecode", action="store_true",
                    help="compile motionlib's modules before the rounds, as an install does")
    args = ap.parse_args()
    src = Path(args.data)
    if not any(src.rglob("*.bvh")):
        sys.exit(f"no BVH files under {src}: this benchmark reads the CMU corpus kept beside "
                 "the checkout (../shared/data/cmu/bvh); give DATA_DIR")
    work = Path(tempfile.mkdtemp(prefix="bench_ingest_"))
    try:
        corpus = work / "corpus"
        files = build_corpus(src, corpus, args.copies)
        mb = sum(f.stat().st_size for f in files) / 1e6
        if mb < MIN_CORPUS_MB and not args.stages_only:
            sys.exit(f"corpus is {mb:.0f} MB, under {MIN_CORPUS_MB:.0f} MB: raise --copies")
        if not args.stages_only:
            if args.compile_bytecode:
                subprocess.run([sys.executable, "-m", "compileall", "-q",
                                *(str(REPO / p) for p in ("analysis", "retarget", "store"))],
                               check=True, capture_output=True)
            print("bytecode: " + ("compiled before the rounds" if args.compile_bytecode else
                                  "as the checkout has it" + (
                                      " (PYTHONDONTWRITEBYTECODE is set: none is written, each "
                                      "process compiles the modules it imports)"
                                      if os.environ.get("PYTHONDONTWRITEBYTECODE") else "")))
            for _ in range(args.warmup):
                seconds, _summary = time_ingest(corpus, work / "lib", args.jobs)
                print(f"warm-up ingest (not counted): {seconds:.2f} s; the first process after "
                      "a change compiles the numba kernels into their cache, as an installed "
                      "library's first run does", flush=True)
            rounds(files, corpus, work, args.rounds, args.jobs, args.max_load, args.settle)
        stages(files, work, args.stage_files)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
