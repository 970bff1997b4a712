"""Reach-and-return takes cut from real CMU trials (public data in tests/data/cmu).

Real reach takes go out and come back (raise the hand and lower it, punch and recoil), so
the task happens at the peak and the last frame is rest.  Two trials of tests/data hold
such movements, repeated:

- **02_06** "bend over, scoop up, rise, lift arm": each cycle lowers the hand to the
  floor, lifts it over the head and lowers it again.  Cut at the minima of the right
  hand's height, a cycle goes from low to high and back (5 cycles of 2.7 s).
- **02_05** "punch/strike": each punch extends the right arm and brings it back.  Cut at
  the minima of the shoulder-to-hand distance (9 cycles of about 1.4 s).

A cycle runs from one rest (a minimum of the signal with prominence >= 7.5 cm, 0.3 s
apart) to the next, around one movement (a maximum with prominence >= 15 cm, 0.6 s
apart).  The cuts are the file's own frames, written as BVH: nothing is edited.

    python benchmarks/reach_family.py OUT_DIR      # writes the cycles, prints their peaks
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data" / "cmu" / "bvh"

#: trial -> (the signal a cycle is cut on, a description)
TRIALS = {"02_06": ("height", "lift: bend over, scoop up, rise, lift arm"),
          "02_05": ("extension", "punch: extend the right arm and bring it back")}


def cycles(signal: np.ndarray, fps: float, prominence: float = 0.15) -> list[tuple[int, int, int]]:
    """``(start, end, peak)`` frames of each movement between two rests of ``signal`` (metres)."""
    from scipy.signal import find_peaks

    peaks, _ = find_peaks(signal, prominence=prominence, distance=int(0.6 * fps))
    rests, _ = find_peaks(-signal, prominence=0.5 * prominence, distance=int(0.3 * fps))
    out = []
    for p in peaks:
        before, after = rests[rests < p], rests[rests > p]
        if before.size and after.size:
            out.append((int(before[-1]), int(after[0]), int(p)))
    return out


def cut_trial(name: str) -> list[tuple[object, int]]:
    """The reach-and-return cycles of one trial as motions (T-pose dropped) and the
    frame of each cycle's signal peak within it."""
    from retarget import forward_kinematics, with_units
    from store.formats import load

    kind, _ = TRIALS[name]
    motion, _ = with_units(load(DATA / name[:2] / f"{name}.bvh"))
    motion = motion.drop_frames(1)
    pose = forward_kinematics(motion.skeleton, motion.values)
    hand, shoulder = pose.position("RightHand"), pose.position("RightArm")
    up = "XYZ".index(motion.up_axis)
    signal = (hand[:, up] if kind == "height" else np.linalg.norm(hand - shoulder, axis=1)) * motion.unit_m
    out = []
    for i, (a, b, p) in enumerate(cycles(signal, motion.fps)):
        cut = replace(motion, name=f"{name}_c{i + 1}", values=motion.values[a:b + 1],
                      times=motion.times[a:b + 1] - motion.times[a], first_frame=motion.first_frame + a)
        out.append((cut, p - a))
    return out


def write_family(out: Path, convert=None) -> list[Path]:
    """Every cycle of :data:`TRIALS` as ``OUT/<trial>_c<k>.bvh`` (each first passed
    through ``convert(motion) -> motion`` when given, keeping its name); returns the paths."""
    from dataclasses import replace

    from store.formats import bvh

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in TRIALS:
        for motion, _ in cut_trial(name):
            path = out / f"{motion.name}.bvh"
            bvh.save(motion if convert is None else replace(convert(motion), name=motion.name), path)
            paths.append(path)
    return paths


def main() -> int:
    sys.path.insert(0, str(REPO))
    from retarget import effector_peak

    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("reach-family")
    write_family(out)
    for name in TRIALS:
        for motion, p in cut_trial(name):
            e = effector_peak(motion, "right_hand")
            print(f"{motion.name}: {motion.n_frames} frames, peak (farthest hand) at frame {e}, "
                  f"signal peak at {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
