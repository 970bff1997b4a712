"""Ingest's CPU time per MB of source, this checkout against another one, in one run.

Usage: ``python benchmarks/bench_ingest_cpu.py --before TREE [--rounds N] [--copies K]
[--stage-files N] [DATA_DIR]``

``TREE`` is another checkout of motionlib (``git worktree add --detach /tmp/before
COMMIT``).  CPU time (user + system) does not depend on how many other processes share
the cores, so unlike ``bench_ingest.py``'s wall-clock ratio it can be compared on a
loaded machine; it counts work, not waiting.  The corpus is ``bench_ingest.py``'s (``K``
distinct copies of every CMU BVH under ``DATA_DIR``).  Each round runs, for both trees
in alternating order:

* **process**: the whole ``motionlib ingest CORPUS --jobs 2`` process into a new library,
  its CPU time and that of its worker processes (``RUSAGE_CHILDREN``), and its wall time;
* **start-up**: the same command on one small file (``tests/data/derived/02_06_tpose.bvh``):
  imports, opening the library, compiled-kernel loads, one commit;
* **stages**: a fresh process of that tree runs ingest's own per-chunk code
  (``work_chunk``: read and hash, parse, ... frames file) on ``--stage-files`` files of the
  corpus in chunks of ``BATCH_MOTIONS`` (with a worker's ``mallopt``), and the writer's
  commits, with every stage function wrapped in a CPU clock (``time.process_time``,
  exclusive of the stages it calls); after one warm-up file, as a forked worker starts
  warm.  A stage a tree does not have, or does not call, prints as ``-``.

Medians over the rounds are printed side by side, with the 1-min load average.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

#: (label, module, attribute): the functions timed, as ingest's code looks them up.
STAGES = (
    ("read + hash", "store.ingest._prepare", "_read_and_hash"),
    ("parse: hierarchy", "store.formats.bvh", "_fast_hierarchy"),
    ("parse: frames", "store.formats.bvh", "_fast_values"),
    ("parse: rest", "store.formats.bvh", "load_bytes"),
    ("T-pose rule", "store.ingest._prepare", "resolve_skip_frames"),
    ("body landmarks", "store.ingest._prepare", "_apply_body_map"),
    ("FK subsample", "store.ingest._prepare", "subsample_pose"),
    ("unit guess", "store.ingest._prepare", "resolve_units"),
    ("SMSR", "store.ingest._prepare", "analyse"),
    ("hand effectors", "store.ingest._prepare", "hand_effectors"),
    ("hand peaks", "store.ingest._prepare", "hand_events"),
    ("frames encode", "store.library._frames", "motion_table"),
    ("frames digest", "store.library._frames", "frames_digest"),
    ("frames encode + digest", "store.library._frames", "encode_motion"),
    ("frames write (+ fsync)", "store.library._frames", "write_batch"),
    ("frames fsync (writer)", "store.library._frames", "FramesStore.make_durable"),
    ("catalog rows", "store.ingest._prepare", "_slim"),
)

_STAGE_WORKER = r"""
import importlib, json, sys, time, warnings
from pathlib import Path
warnings.simplefilter("ignore")
stages, files, lib_dir = json.loads(sys.stdin.read())
from store import Library
from store.ingest import _ingest as ing
from store.ingest import _prepare as prep
ing._keep_freed_memory()  # as a pool worker does (its heap keeps freed arrays)
cpu = {label: 0.0 for label, _, _ in stages}
calls = set()
stack = []

def wrap(label, fn):
    def timed(*a, **kw):
        calls.add(label)
        c0 = time.process_time()
        stack.append(0.0)
        try:
            return fn(*a, **kw)
        finally:
            inner = stack.pop()
            spent = time.process_time() - c0
            cpu[label] += spent - inner
            if stack:
                stack[-1] += spent
    return timed

present = []
for label, mod, attr in stages:
    owner = importlib.import_module(mod)
    *path, attr = attr.split(".")
    for name in path:
        owner = getattr(owner, name, None)
    if owner is not None and hasattr(owner, attr):
        setattr(owner, attr, wrap(label, getattr(owner, attr)))
        present.append(label)
with Library.open(lib_dir, create=True) as lib:
    pid, params, pos_m = lib.param_set()
    options = prep.IngestOptions(params=params, param_set_id=pid, eps_dx_position_m=pos_m)
    known = lib.known_content() if hasattr(lib, "known_content") else frozenset()
    import inspect
    # as the pool: the writer makes the workers' frames files durable, where it does
    pool = {"durable": False} if "durable" in inspect.signature(prep.worker_state).parameters else {}
    state = prep.worker_state(options, known, lib.frames_store, **pool)
    ids = lib._next_ids("motions_id_seq", len(files) + 1)
    paths = [Path(f) for f in files]
    prep.work_chunk([(paths[0], ids[-1])], state)  # warm: imports, compiled kernels
    for label in cpu:
        cpu[label] = 0.0
    calls.clear()
    cpu["catalog commit"] = 0.0
    commit = wrap("catalog commit", lib.commit_batch)  # exclusive of the writer's fsyncs
    total = 0.0
    for lo in range(0, len(paths), ing.BATCH_MOTIONS):
        chunk = list(zip(paths[lo:lo + ing.BATCH_MOTIONS], ids[lo:lo + ing.BATCH_MOTIONS]))
        c0 = time.process_time()
        results = prep.work_chunk(chunk, state)
        total += time.process_time() - c0
        bad = [r for r in results if r[0] != "ok"]
        if bad:
            raise SystemExit(f"stage run: {bad[0]}")
        commit([r[2] for r in results])
in_chunk = [k for k in present if k != "frames fsync (writer)"]
cpu["other (in work_chunk)"] = total - sum(cpu[k] for k in in_chunk)
present = [k for k in present if k in calls]  # a stage this tree has but ingest no longer calls
print(json.dumps({"cpu": cpu, "present": present + ["other (in work_chunk)", "catalog commit"]}))
"""


def _motionlib(tree: Path) -> tuple[list[str], dict[str, str]]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    return [sys.executable, "-c", "from store.cli import main; main()"], env


def process_cpu(tree: Path, source: Path, lib: Path, jobs: int) -> tuple[float, float]:
    """(CPU seconds of the ingest process and its workers, wall seconds)."""
    cmd, env = _motionlib(tree)
    shutil.rmtree(lib, ignore_errors=True)
    subprocess.run([*cmd, "init", "--lib", str(lib)], check=True, cwd=tree, env=env,
                   capture_output=True)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run([*cmd, "ingest", str(source), "--lib", str(lib), "--jobs", str(jobs)],
                         check=False, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0 or "failed 0" not in res.stdout:
        raise SystemExit(f"{tree}: ingest failed: {(res.stdout + res.stderr).strip()[-2000:]}")
    return (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), wall


def stage_cpu(tree: Path, files: list[Path], lib: Path) -> dict:
    _, env = _motionlib(tree)
    shutil.rmtree(lib, ignore_errors=True)
    res = subprocess.run([sys.executable, "-c", _STAGE_WORKER], check=False, cwd=tree, env=env, text=True,
                         capture_output=True,
                         input=json.dumps([STAGES, [str(f) for f in files], str(lib)]))
    if res.returncode != 0:
        raise SystemExit(f"{tree}: stage run failed: {res.stderr.strip()[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    from bench_ingest import build_corpus

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="?", default=str(REPO.parent / "shared" / "data" / "cmu" / "bvh"))
    ap.add_argument("--before", required=True, help="the other checkout (the code before)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--copies", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--stage-files", type=int, default=60)
    args = ap.parse_args()
    trees = {"before": Path(args.before).resolve(), "after": REPO}
    small = REPO / "tests" / "data" / "derived" / "02_06_tpose.bvh"
    work = Path(tempfile.mkdtemp(prefix="bench_ingest_cpu_"))
    try:
        files = build_corpus(Path(args.data), work / "corpus", args.copies)
        mb = sum(f.stat().st_size for f in files) / 1e6
        picked = files[:: max(1, len(files) // args.stage_files)][: args.stage_files]
        stage_mb = sum(f.stat().st_size for f in picked) / 1e6
        one = work / "one"
        one.mkdir()
        shutil.copy(small, one / small.name)
        print(f"corpus {len(files)} files, {mb:.1f} MB; stages on {len(picked)} files "
              f"({stage_mb:.1f} MB); before = {trees['before']}, after = {REPO}")
        proc = {k: [] for k in trees}
        walls = {k: [] for k in trees}
        start = {k: [] for k in trees}
        stage = {k: [] for k in trees}
        loads = []
        for r in range(args.rounds):
            for side in (("before", "after") if r % 2 == 0 else ("after", "before")):
                tree = trees[side]
                loads.append(os.getloadavg()[0])
                cpu, wall = process_cpu(tree, work / "corpus", work / "lib", args.jobs)
                proc[side].append(cpu)
                walls[side].append(wall)
                start[side].append(process_cpu(tree, one, work / "lib", args.jobs)[0])
                stage[side].append(stage_cpu(tree, picked, work / "stage_lib"))
                print(f"round {r + 1} {side:6s}: load {loads[-1]:.2f}; process {cpu:.2f} s CPU "
                      f"({cpu * 1e3 / mb:.2f} ms/MB), {wall:.2f} s wall; start-up "
                      f"{start[side][-1]:.2f} s CPU", flush=True)
        med = statistics.median
        print(f"\nmedians over {args.rounds} rounds, load average {min(loads):.2f}-{max(loads):.2f}"
              " (CPU time: user + system)")
        print(f"  {'':34s} {'before':>9s} {'after':>9s}")
        for label, values in (("ingest process, CPU ms/MB", proc), ("ingest process, wall s", walls),
                              ("start-up (one small file), CPU s", start)):
            scale = 1e3 / mb if "ms/MB" in label else 1.0
            print(f"  {label:34s} {med(values['before']) * scale:9.2f} "
                  f"{med(values['after']) * scale:9.2f}")
        print(f"\nstages, CPU ms per MB of source ({len(picked)} files, {stage_mb:.1f} MB):")
        labels = [s[0] for s in STAGES] + ["other (in work_chunk)", "catalog commit"]
        totals = {}
        for side in trees:
            totals[side] = med([sum(run["cpu"][k] for k in run["present"]) for run in stage[side]])
        for label in labels:
            cells = []
            for side in trees:
                runs = stage[side]
                if label in runs[0]["present"]:
                    cells.append(f"{med([run['cpu'][label] for run in runs]) * 1e3 / stage_mb:9.2f}")
                else:
                    cells.append(f"{'-':>9s}")
            print(f"  {label:34s} {cells[0]} {cells[1]}")
        print(f"  {'total':34s} {totals['before'] * 1e3 / stage_mb:9.2f} "
              f"{totals['after'] * 1e3 / stage_mb:9.2f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
