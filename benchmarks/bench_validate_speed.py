"""How fast `validate` goes: rows per second on a family of 80 short reach takes, against the old code.

The family (all from ``tests/data``): CMU 02_06's six scoop-and-lift cycles (cut at the
peaks of the right hand's height as ``bench_validate.py`` does), each resampled to 30 fps
and cut to the 59 frames (~2 s) that end at the lift's top, as a studio's 2-second takes
are, and 74 GMP variants of them (``store.simulate.vary_motion``: amplitude 0.85-1.15 of
the spine and right-arm channels about their start, boundary values jittered by up to
0.5 deg; only the variants that keep every string).  One task: the hidden take's final
hand is predicted from the 79 others.

Runs, each in its own process, on the same library, alternated over ``--rounds``:

- ``old``: the code at ``--baseline`` (default: main before validation ran on every
  core), unpacked from git into a temporary folder: one process, every candidate, the
  fixed-root pass repeating refusals;
- ``new 1 job, top all``: this checkout in one process with every candidate tried (the
  duplicate fixed-root refusals skipped): what the row logic alone gained;
- ``new 1 job``: one process, ``--top`` candidates (the default 3);
- ``new N jobs``: ``--jobs`` worker processes (default: every core), ``--top`` candidates.

Prints rows/s and the wall time of each run with the load average before and after it,
and checks that the rows of the two ``--top`` runs are identical (one process and N).

Usage: python benchmarks/bench_validate_speed.py [--rounds 1] [--jobs N] [--baseline REF] [--git DIR] [--skip-old]
"""

from __future__ import annotations

import argparse
import io
import itertools
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "benchmarks")]
DATA = REPO / "tests" / "data" / "cmu"
WHERE = 'description ~ "^reach take$"'
#: main before this benchmark's change (validate in one process, every candidate, twice)
BASELINE = "071d00e"
#: takes in the family; frames per take and their rate
N_TAKES, N_FRAMES, FPS = 80, 59, 30.0

#: One validation in a fresh process: argv = library, top ("all" or N), jobs ("-": the
#: old signature), output JSON.  Prints the wall time of the validate call.
_RUN = r"""
import json, sys, time
from store import Library
from store.simulate._validate import validate
lib_dir, top, jobs, out = sys.argv[1:5]
kw = {"top": None if top == "all" else int(top)}
if jobs != "-":
    kw["jobs"] = int(jobs)
import store
assert store.__file__.startswith(sys.argv[6]), (store.__file__, sys.argv[6])
with Library.open(lib_dir, read_only=True) as lib:
    t0 = time.perf_counter()
    doc = validate(lib, sys.argv[5], **kw)
    wall = time.perf_counter() - t0
for r in doc["rows"]:
    r.pop("time_s", None)
json.dump({"wall": wall, "doc": doc}, open(out, "w"), default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
"""


def build(lib_dir: Path) -> int:
    """The 80-take family; returns how many takes it holds."""
    from bench_validate import _hand_height_peaks

    from store import Library
    from store.ingest import ingest
    from store.simulate import vary_motion

    with Library.open(lib_dir, create=True) as lib:
        res = ingest(lib, [DATA / "bvh" / "02" / "02_06.bvh"], metadata=DATA / "trials.csv", jobs=1)
        assert res.ingested == 1, res.failed
        m = lib.load_motion("02_06")
        step = round(m.fps / FPS)
        takes = []
        for k, (a, b) in enumerate(itertools.pairwise([0, *_hand_height_peaks(m)])):
            idx = np.arange(b, a - 1, -step)[:N_FRAMES][::-1]
            assert idx.size == N_FRAMES, f"cycle {k + 1} is shorter than {N_FRAMES} frames at {FPS} fps"
            takes.append(replace(m, name=f"lift{k + 1}", source=None, first_frame=0, fps=m.fps / step,
                                 values=m.values[idx], times=(idx - idx[0]) / m.fps))
        _, params, pos_m = lib.param_set()
        family = list(takes)
        amps = (0.85, 0.9, 0.95, 1.05, 1.1, 1.15)
        for seed in itertools.count():
            if len(family) >= N_TAKES:
                break
            base = takes[seed % len(takes)]
            out, _ = vary_motion(base, params, pos_m, amplitude_scale=amps[(seed // len(takes)) % len(amps)],
                                 jitter_angle=0.5, n=1, seed=seed, channels=("Right*", "Spine*", "LowerBack"))
            family += [replace(v, name=f"{base.name}_v{seed}") for v, ok, _ in out if ok and v is not None]
        for t in family:
            lib.add_motion(t, metadata={"description": "reach take", "subject": "2"})
    return len(family)


def _baseline_tree(ref: str, into: Path, git: Path = REPO) -> Path:
    """The package folders at ``ref``, unpacked from git (no worktree is registered); its
    own migrations too, or it would take (and apply to the library) the installed ones."""
    blob = subprocess.run(["git", "-C", str(git), "archive", "--format=tar", ref, "analysis", "retarget", "store",
                           "migrations"], check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        tar.extractall(into, filter="data")
    return into


def _run(code_root: Path, lib_dir: Path, top: str, jobs: str, out: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(code_root)}
    # -P: the working directory is not put first on sys.path (it could hold other code)
    subprocess.run([sys.executable, "-P", "-c", _RUN, str(lib_dir), top, jobs, str(out), WHERE, str(code_root)], check=True,
                   env=env, cwd=code_root)
    return json.loads(out.read_text())


def _simulated(doc: dict) -> str:
    s = doc["summary"]
    return f"{s['n_simulated']}/{s['n']} by MoM, {s['n_predicted']}/{s['n']} by MoM or blend"


def _same_numbers(a: dict, b: dict) -> bool:
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def main() -> None:
    from store.ingest._ingest import default_jobs
    from store.simulate._validate import DEFAULT_TOP

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=default_jobs())
    ap.add_argument("--top", type=int, default=DEFAULT_TOP)
    ap.add_argument("--baseline", default=BASELINE, help="git ref of the old code")
    ap.add_argument("--git", type=Path, default=REPO, help="the repository --baseline is read from")
    ap.add_argument("--skip-old", action="store_true", help="leave out the old code's run (it is the slowest)")
    ap.add_argument("--skip-every", action="store_true", help="leave out the new code's run with every candidate")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        n = build(tmp / "lib")
        print(f"family of {n} takes ({N_FRAMES} frames at {FPS:g} fps) built in {time.perf_counter() - t0:.0f} s")
        old_root = None if args.skip_old else _baseline_tree(args.baseline, tmp / "old", args.git)
        runs = ([("old (one process, every candidate, twice)", old_root, "all", "-")] if old_root else []) + (
            [] if args.skip_every else [("new 1 job, top all", REPO, "all", "1")]) + [
            (f"new 1 job, top {args.top}", REPO, str(args.top), "1"),
            (f"new {args.jobs} jobs, top {args.top}", REPO, str(args.top), str(args.jobs))]
        docs: dict[str, list[dict]] = {}
        for rnd in range(args.rounds):
            for label, root, top, jobs in runs:
                before = os.getloadavg()
                res = _run(root, tmp / "lib", top, jobs, tmp / "out.json")
                after = os.getloadavg()
                docs.setdefault(label, []).append(res["doc"])
                print(f"round {rnd + 1} | {label:44} | {n / res['wall']:5.2f} rows/s | {res['wall']:6.1f} s | "
                      f"{_simulated(res['doc'])} | load {before[0]:.1f} -> {after[0]:.1f}", flush=True)
        one, many = docs[runs[-2][0]][0], docs[runs[-1][0]][0]
        print(f"rows of 1 job and {args.jobs} jobs identical: {_same_numbers(one, many)}")
        if args.skip_every:
            return
        every = docs["new 1 job, top all"][0]
        keys = ("predicted_from", "rms_deg", "final_posture_deg", "path_cm", "blend_rms_deg", "blend_final_deg",
                "blend_path_cm", "blend_from")
        same = sum(all(a.get(k) == b.get(k) for k in keys) for a, b in zip(every["rows"], one["rows"]))
        print(f"rows predicted alike (sample, errors of nearest + MoM and blend + MoM) with top {args.top} "
              f"and every candidate: {same}/{len(one['rows'])}")
        if old_root:
            base = docs[runs[0][0]][0]
            same = sum(all(a.get(k) == b.get(k) for k in keys) for a, b in zip(base["rows"], every["rows"]))
            print(f"rows predicted alike by the old code and the new with every candidate: "
                  f"{same}/{len(every['rows'])}")


if __name__ == "__main__":
    main()
