"""Validation at the final frame and at the peak on reach-and-return takes (issue 21 part 2).

The family is :mod:`reach_family`: the 5 lift cycles of CMU 02_06 and the 9 punches of
CMU 02_05, each going out and coming back, cut from tests/data.  For each group the
script runs leave-one-out ``validate`` twice, ``at="final"`` (the paper: the target is
the hidden take's final hand, which here is rest) and ``at="peak"`` (the hand at the
hidden take's peak), and prints the four predictors' means over the rows all of them
simulated (RMS joint angle over the whole time-normalised motion, the posture and the
hand at the event, the hand path), the winner per metric, and the wall time with the
load average.  It also compares the two peak definitions the issue names: the frame the
hand is farthest from its frame-0 position (the one used) and the right-arm chain's
boundary point of largest shoulder-to-hand extension.

``--layout every4`` validates the same cycles at 30 fps (every 4th frame of CMU's 120 Hz),
``--layout studio`` at 30 fps in a game studio's MotionBuilder-style layout
(``tests/studio.py``: a pass-through ``joint_Root``, 6 channels on every joint, bones
along X, zero End Sites, centimetres): a stand-in for a studio's family of short
reach-and-return takes, built from public data.

Usage: python benchmarks/bench_validate_events.py [--top N] [--layout cmu|every4|studio] [--json OUT]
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

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "benchmarks"), str(REPO / "tests")]

GROUPS = {"lift cycles (02_06)": 'name ~ "^02_06_c"', "punches (02_05)": 'name ~ "^02_05_c"'}
METRICS = ("rms_deg", "final_deg", "path_cm", "end_cm")


def peak_definitions() -> list[dict]:
    """Per cycle: the displacement peak, the extension peak at the arm's boundary points,
    and the cut's own signal peak (frames)."""
    from reach_family import TRIALS, cut_trial

    from analysis import structures_from_motion
    from retarget import effector_peak
    from retarget.body._events import effector_extension_peak
    from retarget.ik import chain_channels

    rows = []
    for name in TRIALS:
        for motion, signal_peak in cut_trial(name):
            cols = chain_channels(motion.skeleton, "RightHand")
            st = structures_from_motion(motion.values[:, cols], motion.times)
            frames = np.concatenate([c.boundary_frames for c in st])
            rows.append({"take": motion.name, "frames": motion.n_frames,
                         "displacement_peak": effector_peak(motion, "right_hand"),
                         "extension_peak": effector_extension_peak(motion, frames, "right_hand"),
                         "signal_peak": signal_peak})
    return rows


def write_layout(out: Path, layout: str) -> list[Path]:
    """The family at 30 fps, in its own layout (``every4``) or the studio's (``studio``)."""
    from reach_family import write_family
    from studio import resampled, studio_layout

    return write_family(out, (lambda m: studio_layout(m).motion) if layout == "studio" else resampled)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--top", type=int, default=5)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--layout", choices=("cmu", "every4", "studio"), default="cmu")
    a = ap.parse_args()
    from reach_family import write_family

    from store import Library
    from store.ingest import ingest

    out: dict = {"load_start": os.getloadavg()[0], "groups": {}}
    defs = peak_definitions()
    out["peak_definitions"] = defs
    print("peak definitions (frames of each cycle): displacement / extension at boundary points / signal")
    for r in defs:
        print(f"  {r['take']:10s} {r['frames']:4d} frames: {r['displacement_peak']:4d} / "
              f"{r['extension_peak']:4d} / {r['signal_peak']:4d}")
    d = np.array([[r["displacement_peak"], r["extension_peak"], r["signal_peak"]] for r in defs])
    print(f"  |displacement - signal| median {np.median(np.abs(d[:, 0] - d[:, 2])):.1f}, max "
          f"{np.abs(d[:, 0] - d[:, 2]).max()} frames; |extension - signal| median "
          f"{np.median(np.abs(d[:, 1] - d[:, 2])):.1f}, max {np.abs(d[:, 1] - d[:, 2]).max()} frames")
    with tempfile.TemporaryDirectory() as tmp:
        files = write_family(Path(tmp) / "takes") if a.layout == "cmu" else \
            write_layout(Path(tmp) / "takes", a.layout)
        with Library.open(Path(tmp) / "lib", create=True) as lib:
            ingest(lib, files, jobs=1)
        with Library.open(Path(tmp) / "lib", read_only=True) as lib:
            for group, where in GROUPS.items():
                for at in ("final", "peak"):
                    t0 = time.perf_counter()
                    doc = lib.validate(where, at=at, top=a.top).as_dict()
                    wall = time.perf_counter() - t0
                    s, p = doc["summary"], doc["summary"]["paired"]
                    out["groups"].setdefault(group, {})[at] = {"summary": s, "wall_s": wall,
                                                             "load": os.getloadavg()[0]}
                    print(f"\n{group}, at {at}: {s['n_predicted']}/{s['n']} predicted by a MoM-based "
                          f"predictor, {p['n']} rows paired, {wall:.0f} s (load {os.getloadavg()[0]:.1f})")
                    print(f"  {'predictor':9s} " + " ".join(f"{m:>9s}" for m in METRICS))
                    for name, means in p["means"].items():
                        print(f"  {name:9s} " + " ".join(f"{means[m]:9.2f}" if means[m] is not None else
                                                       f"{'-':>9s}" for m in METRICS))
                    print(f"  {'winner':9s} " + " ".join(f"{(p['winner'][m] or '-'):>9s}" for m in METRICS))
                    for r in doc["rows"]:
                        if r.get("predicted_from") is None:
                            kinds = sorted({f["kind"] for f in r.get("mom_failures") or []})
                            print(f"  {r['name']}: plain MoM adapted none of {r.get('mom_attempts')} "
                                  f"candidates ({', '.join(kinds)}; closest "
                                  f"{r.get('mom_shortfall_cm') or float('nan'):.1f} cm short); "
                                  f"blend + MoM {'used' if r.get('blend_used') else 'not used'}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
