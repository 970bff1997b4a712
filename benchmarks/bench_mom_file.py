"""MoM on every CMU motion of tests/data x the paper's six targets, judged on the written file.

For each motion (converter T-pose dropped) and each target 0.3 m up/down/forward/
backward/left/right of the final right-hand position (task frame), MoM runs with its
defaults; a result is

* ``verified``: the BVH written by ``store.formats.bvh.save``, read back by the tiny
  reader of ``tests/naive.py`` and analysed by ``tests/naive.py``'s SMSR, has the source
  string on every constrained channel (and the report says so);
* ``wrong``: MoM returned a result but the file's strings differ from the source's
  on some constrained channel (the report claimed them equal);
* ``refused``: MoM raised RetargetError (infeasible, with its reason).

Prints one JSON line per retarget and a summary (counts, modes, stance-window use),
with the load average.  ``PYTHONPATH=<old checkout>`` measures an older MoM the same way.

Usage: python benchmarks/bench_mom_file.py [--motions 02_06,02_10] [--out rows.jsonl]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from naive import naive_smsr, read_bvh_motion

DIRS = {"up": (0, 0, 1), "down": (0, 0, -1), "forward": (1, 0, 0), "backward": (-1, 0, 0),
        "left": (0, 1, 0), "right": (0, -1, 0)}


def file_strings(path: Path, names: list[str], times: np.ndarray) -> dict[str, str]:
    """Strings of the file's channels (``times``: the source's axis; the file repeats its
    frame time, and the project reads a CMU ``.0083333`` as exactly 120 fps)."""
    cols, values, _ = read_bvh_motion(path)
    return {n: naive_smsr(values[:, cols.index(n)], times)[0] for n in names}


def main() -> None:
    from analysis import RetargetError
    from retarget import forward_kinematics, mom, task_frame, with_units
    from store.formats import bvh, load

    ap = argparse.ArgumentParser()
    ap.add_argument("--motions", default="")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    files = sorted((ROOT / "tests" / "data" / "cmu" / "bvh").glob("*/*.bvh"))
    if args.motions:
        keep = set(args.motions.split(","))
        files = [f for f in files if f.stem in keep]
    rows = []
    out = open(args.out, "w") if args.out else None  # noqa: SIM115 (written line by line, closed at the end)
    tmp = Path(tempfile.mkdtemp())
    for f in files:
        motion, _ = with_units(load(f))
        motion = motion.drop_frames(1)   # the converter's T-pose
        tf = task_frame(motion)
        hand = tf.to_task(forward_kinematics(motion.skeleton, motion.values[-1:]).position("RightHand")[0])
        t = motion.times
        for label, d in DIRS.items():
            goal = tf.to_world(hand + 0.3 * np.array(d, dtype=float))
            t0 = time.perf_counter()
            row = {"motion": f.stem, "target": label}
            try:
                res = mom(motion, goal)
            except RetargetError as e:
                row.update(result="refused", reason=str(e).split(": ", 1)[-1][:160])
            else:
                rep = res.report
                names = list(rep["constrained_channels"])
                path = tmp / f"{f.stem}_{label}.bvh"
                bvh.save(res.motion, path)
                src = {n: naive_smsr(motion.column(n), t)[0] for n in names}
                got = file_strings(path, names, t)
                changed = [n for n in names if src[n] != got[n]]
                claimed = all(rep["strings_equal"].values())
                row.update(result="verified" if not changed and claimed else
                           ("wrong" if claimed else "reported"),
                           changed=changed[:4], mode=rep["mode"],
                           stance_window=rep.get("stance_window"),
                           hand_error_mm=rep["hand_error_m"] * 1000)
                path.unlink()
            row["time_s"] = round(time.perf_counter() - t0, 2)
            rows.append(row)
            line = json.dumps(row, default=float)
            print(line, flush=True)
            if out:
                out.write(line + "\n")
                out.flush()
    if out:
        out.close()
    counts: dict[str, int] = {}
    modes: dict[str, int] = {}
    for r in rows:
        counts[r["result"]] = counts.get(r["result"], 0) + 1
        if "mode" in r:
            modes[r["mode"]] = modes.get(r["mode"], 0) + 1
    print(json.dumps({"retargets": len(rows), "results": counts, "modes": modes,
                      "loadavg": os.getloadavg(),
                      "median_time_s": float(np.median([r["time_s"] for r in rows])) if rows else None}))


if __name__ == "__main__":
    main()
