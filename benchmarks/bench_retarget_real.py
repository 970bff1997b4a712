"""Retarget latency on real takes: every motion in tests/data that MoM adapts x the six 30 cm
targets, the whole attempt (fallbacks included), against the code before, alternated in one run.

Usage: ``python benchmarks/bench_retarget_real.py [--base REV] [--frames 300] [--repeats 1]
[--only TEXT] [--out rows.jsonl]``

Motions: every BVH in tests/data (the CMU trials, the bvh-quirks; not ``derived``) and the
CMU ASF/AMC, loaded with ``retarget.with_units``, the CMU converter's T-pose frame dropped,
cut to at most ``--frames`` frames as ``benchmarks/golden_mom.py`` cuts them (the first
frames), so that the goal's range (motions up to 300 frames) is what is measured.  A motion
without a right hand (``retarget.find_effector``) is not a MoM input and is left out.

Targets: the right hand's recorded final position moved 0.3 m up, down, forward, backward,
left and right in the task frame (``golden_mom.DIRS``, the paper's six targets).

Each attempt is ``retarget.mom(motion, target)`` with its defaults, the public door a user's
retarget and simulate take: support mode, which ends in ``support``, ``stance-window``
(no foot still over the whole motion: the final stance window), ``fixed-root`` (no support
joint, or a stance window that could not carry the change) or a refusal (``refused``, an
infeasible target; the diagnosis is part of the wait).  Timed: wall time
(``time.perf_counter``) and CPU time of the process (``time.process_time``, robust to the
load of the shared machine) of the whole call.

Old against new: ``--base`` (default :data:`BASE`, the code before the issue 24 speed work)
is checked out with ``git worktree add --detach`` into a temporary folder; two worker
processes, one importing each tree (``PYTHONPATH``), run the same attempts, one attempt at a
time, alternating which goes first.  Both answer with a digest of the result (output values,
mode, or the refusal's message), so the run also says whether the results agree.  The load
average is printed at the start and at the end.  ``--base none`` times the current tree alone.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
#: The code before the issue 24 speed work: main just before the speed work was merged
#: (1d898de, with the stance window's balance of issue 21 part 4, so that old and new
#: give the same results; 7890e83, where the work started, predates that change)
BASE = "1d898de"
#: The paper's six targets (task frame), as in benchmarks/golden_mom.py.
DIRS = {"up": (0, 0, 1), "down": (0, 0, -1), "forward": (1, 0, 0), "backward": (-1, 0, 0),
        "left": (0, 1, 0), "right": (0, -1, 0)}
STEP_M = 0.3
MODES = ("support", "stance-window", "fixed-root", "refused")


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def motion_files() -> list[Path]:
    files = sorted(p for p in DATA.rglob("*.bvh") if "derived" not in p.relative_to(DATA).parts)
    return [*files, DATA / "cmu" / "asfamc" / "01_01.amc"]


# ---------------------------------------------------------------------- worker
class Worker:
    """The attempts, in the process whose ``PYTHONPATH`` names one checkout."""

    def __init__(self, frames: int) -> None:
        from retarget import find_effector, forward_kinematics, task_frame, with_units
        from store.formats import load

        self.cases: dict[str, tuple] = {}
        self.skipped: dict[str, str] = {}
        for path in motion_files():
            name = str(path.relative_to(DATA))
            try:
                m, _ = with_units(load(path))
                if "cmu" in path.parts and path.suffix == ".bvh":
                    m = m.drop_frames(1)
                if m.n_frames > frames:
                    m = replace(m, values=m.values[:frames].copy(), times=m.times[:frames].copy())
                eff = find_effector(m.skeleton, "right_hand")
                pose = forward_kinematics(m.skeleton, m.values)
                tf = task_frame(m, pose=pose)
            except Exception as e:  # noqa: BLE001 - not a MoM input: listed, left out
                self.skipped[name] = f"{type(e).__name__}: {str(e)[:120]}"
                continue
            final = tf.to_task(pose.position(eff)[-1])
            for label, d in DIRS.items():
                goal = tf.to_world(final + STEP_M * np.asarray(d, dtype=float))
                self.cases[f"{name}/{label}"] = (m, goal, eff)

    def run(self, key: str) -> dict:
        from analysis import RetargetError
        from retarget import mom

        m, goal, eff = self.cases[key]
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            r = mom(m, goal, effector=eff)
        except RetargetError as e:
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            return {"wall": wall, "cpu": cpu, "mode": "refused",
                    "digest": hashlib.sha1(str(e).encode()).hexdigest()[:16]}
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        h = hashlib.sha1(np.ascontiguousarray(r.motion.values).tobytes())
        h.update(r.report["mode"].encode())
        return {"wall": wall, "cpu": cpu, "mode": r.report["mode"], "digest": h.hexdigest()[:16],
                "repairs": len(r.report["solver"]["repairs"]), "iterations": r.report["solver"]["iterations"]}


def worker_main(frames: int) -> None:
    """Line protocol on stdin/stdout: a case key in, one JSON line out (the motions are
    read from this script's tests/data whichever checkout the worker imports)."""
    import retarget

    w = Worker(frames)
    root = str(Path(retarget.__file__).resolve().parents[1])
    print(json.dumps({"cases": list(w.cases), "skipped": w.skipped, "root": root}), flush=True)
    for line in sys.stdin:
        key = line.strip()
        if not key:
            break
        print(json.dumps(w.run(key)), flush=True)


class Remote:
    def __init__(self, root: Path, frames: int, label: str) -> None:
        env = dict(os.environ, PYTHONPATH=str(root))
        env.setdefault("NUMBA_CACHE_DIR", str(Path(tempfile.gettempdir()) / f"numba-bench-{label}"))
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker",
                                      "--frames", str(frames)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, env=env, cwd=str(root))
        self.hello = json.loads(self.proc.stdout.readline())
        self.label = label

    def run(self, key: str) -> dict:
        self.proc.stdin.write(key + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the {self.label} worker died on {key}")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


# ---------------------------------------------------------------------- report
def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def summary(rows: list[dict], sides: list[str]) -> None:
    groups = {m: [r for r in rows if r[sides[-1]]["mode"] == m] for m in MODES}
    groups["all"] = rows
    head = f"{'ends in':14s} {'n':>4s}"
    for s in sides:
        head += f" | {s + ' wall p50/p95 s':>22s} {s + ' CPU p50/p95 s':>21s}"
    if len(sides) == 2:
        head += " | new/old p50 wall  CPU"
    print(head)
    for mode, rs in groups.items():
        if not rs:
            continue
        line = f"{mode:14s} {len(rs):4d}"
        for s in sides:
            w = [r[s]["wall"] for r in rs]
            c = [r[s]["cpu"] for r in rs]
            line += f" | {_pct(w, 50):10.3f} / {_pct(w, 95):6.3f}   {_pct(c, 50):9.3f} / {_pct(c, 95):6.3f}"
        if len(sides) == 2:
            rw = [r["new"]["wall"] / r["old"]["wall"] for r in rs]
            rc = [r["new"]["cpu"] / max(r["old"]["cpu"], 1e-9) for r in rs]
            line += f" | {np.median(rw):8.2f}x {np.median(rc):7.2f}x"
        print(line)
    w = [r[sides[-1]]["wall"] for r in rows]
    c = [r[sides[-1]]["cpu"] for r in rows]
    print(f"goal (p50 <= 0.5 s, p95 <= 2 s), {sides[-1]} code: wall p50 {_pct(w, 50):.3f} s, p95 "
          f"{_pct(w, 95):.3f} s; CPU p50 {_pct(c, 50):.3f} s, p95 {_pct(c, 95):.3f} s "
          f"[{'met' if _pct(w, 50) <= 0.5 and _pct(w, 95) <= 2 else 'NOT met'} in wall time, "
          f"{'met' if _pct(c, 50) <= 0.5 and _pct(c, 95) <= 2 else 'NOT met'} in CPU time]")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=BASE, help="git revision of the old code ('none': only this tree)")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--only", default=None, help="only the cases whose key contains this")
    ap.add_argument("--out", type=Path, default=None, help="one JSON line per attempt")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        worker_main(a.frames)
        return 0
    print(f"load average at start: {_load()}")
    tmp = None
    workers: dict[str, Remote] = {}
    try:
        if a.base != "none":
            tmp = Path(tempfile.mkdtemp(prefix="bench-retarget-base-"))
            subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tmp / "old"), a.base],
                           check=True, capture_output=True)
            rev = subprocess.run(["git", "-C", str(tmp / "old"), "log", "-1", "--format=%h %s"],
                                 check=False, capture_output=True, text=True).stdout.strip()
            print(f"old: {rev[:100]}")
            workers["old"] = Remote(tmp / "old", a.frames, "old")
        workers["new"] = Remote(REPO, a.frames, "new")
        rev = subprocess.run(["git", "-C", str(REPO), "log", "-1", "--format=%h %s"],
                             check=False, capture_output=True, text=True).stdout.strip()
        print(f"new: {rev[:100]} (+ uncommitted changes, if any)")
        hello = workers["new"].hello
        for name, why in hello["skipped"].items():
            print(f"left out {name}: {why}")
        keys = [k for k in hello["cases"] if a.only is None or a.only in k]
        n_motions = len({k.rsplit("/", 1)[0] for k in keys})
        print(f"{n_motions} motions x {len(DIRS)} targets = {len(keys)} attempts x {a.repeats} repeats, "
              f"<= {a.frames} frames each")
        sides = list(workers)
        for s in sides:  # warm-up: compiled kernels loaded, caches filled
            workers[s].run(keys[0])
        rows = []
        out = a.out.open("w") if a.out else None
        t0 = time.perf_counter()
        for rep in range(a.repeats):
            for i, key in enumerate(keys):
                order = sides if (i + rep) % 2 == 0 else sides[::-1]
                row = {"case": key}
                for s in order:
                    row[s] = workers[s].run(key)
                rows.append(row)
                if out:
                    out.write(json.dumps(row) + "\n")
                    out.flush()
        print(f"{len(rows)} attempts in {time.perf_counter() - t0:.0f} s")
        if out:
            out.close()
        summary(rows, sides)
        if len(sides) == 2:
            same = sum(r["old"]["digest"] == r["new"]["digest"] for r in rows)
            print(f"results identical old/new (output values and mode, or the refusal's message): "
                  f"{same} of {len(rows)}")
            for r in rows:
                if r["old"]["digest"] != r["new"]["digest"]:
                    print(f"  DIFFERS {r['case']}: old {r['old']['mode']}, new {r['new']['mode']}")
    finally:
        for w in workers.values():
            w.close()
        if tmp is not None:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tmp / "old")],
                           check=False, capture_output=True)
    print(f"load average at end: {_load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
