"""How often does a valid set of new boundary points keep the SMSR string?  (Measured.)

The bounds (docs/analysis.md) on new boundary points (U rises >= eps_dx, D falls, S stays
within eps_dx, every segment >= eps_time) are necessary, not sufficient: the check that
counts is re-running SMSR on the variant.  This script measures the failure rate

1. on synthetic clean motions (cosine-eased ramps, exact plateaus) with random valid
   points, S segments rigid (dbeta = dB) or free (|dbeta| < eps_dx), and with noise;
2. on every rotation channel of the 23 CMU BVH files for the GMP operations of
   ``analysis.vary`` (one draw, no retries): boundary-angle jitter, boundary-time jitter,
   amplitude and duration scaling; and the share of whole motions whose 93 rotation
   channels all survive, with ``vary``'s per-channel retries (``tries=20``).

    .venv/bin/python benchmarks/bench_generalize.py

The reasons are in docs/analysis.md ("Structure preservation: measured failure rates").
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

import numpy as np
from naive import read_bvh_motion

from analysis import (
    SAFETY_MARGIN,
    generalize_trajectory,
    structure_from_trajectory,
    structures_from_motion,
    vary,
)

DATA = Path(os.environ.get("MOTIONLIB_SHARED_DATA", REPO.parent / "shared" / "data"))
FPS = 120.0


def smooth(rng: np.random.Generator, noise: float) -> np.ndarray:
    x = [0.0]
    for _ in range(int(rng.integers(1, 7))):
        kind, frames = str(rng.choice(list("UDS"))), int(rng.integers(24, 100))
        u = np.arange(1, frames + 1) / frames
        if kind == "S":
            x.extend([x[-1]] * frames)
        else:
            amp = rng.uniform(2, 30) * (1 if kind == "U" else -1)
            x.extend((x[-1] + amp * (1 - np.cos(np.pi * u)) / 2).tolist())
    out = np.array(x)
    return out + rng.normal(0, noise, out.size) if noise else out


def synthetic(rigid: bool, noise: float, trials: int = 1500, seed: int = 1) -> tuple[int, int]:
    rng = np.random.default_rng(seed)
    fails = 0
    for _ in range(trials):
        x = smooth(rng, noise)
        t = np.arange(x.size) / FPS
        s = structure_from_trajectory(x, t)
        n = len(s.string)
        durations = np.maximum(np.rint(np.diff(s.boundary_frames) * rng.uniform(0.7, 1.5, n)), 20)
        frames = np.concatenate([[0], np.cumsum(durations)]).astype(np.int64)
        dB = np.diff(s.boundary_values)
        beta = [float(s.boundary_values[0])]
        for i, sym in enumerate(s.string):
            if sym == "U":
                d = max(dB[i] * rng.uniform(0.5, 2), 1 + SAFETY_MARGIN + rng.uniform(0, 1))
            elif sym == "D":
                d = min(dB[i] * rng.uniform(0.5, 2), -1 - SAFETY_MARGIN - rng.uniform(0, 1))
            else:
                d = dB[i] if rigid else rng.uniform(-0.95, 0.95)
            beta.append(beta[-1] + d)
        tout = np.arange(frames[-1] + 1) / FPS
        y = generalize_trajectory(x, t, s, tout[frames], beta, out_times=tout)
        fails += structure_from_trajectory(y, tout).string != s.string
    return fails, trials


def real_channels(ops: dict[str, dict]) -> None:
    files = sorted((DATA / "cmu" / "bvh").rglob("*.bvh"))
    totals = {k: [0, 0] for k in ops}
    whole = {k: [0, 0] for k in ops}
    for path in files:
        names, values, ft = read_bvh_motion(path)
        values = values[1:]
        t = np.arange(values.shape[0]) * ft
        eps = np.array([0.01 / 0.0564 if "position" in n else 1.0 for n in names])
        ms = structures_from_motion(values, t, names=names, eps_dx=eps)
        rot = [n for n in names if "rotation" in n]
        idx = [names.index(n) for n in rot]
        for op, kw in ops.items():
            (v,) = vary(values, t, ms, channels=rot, tries=1, seed=5, **kw)
            if v.values is None:
                totals[op][1] += len(rot)
                continue
            again = structures_from_motion(v.values, v.times, names=names, eps_dx=eps)
            kept = sum(again[c].string == ms[c].string for c in idx)
            totals[op][0] += len(rot) - kept
            totals[op][1] += len(rot)
            (w,) = vary(values, t, ms, channels=rot, tries=20, seed=5, **kw)
            rot_ok = w.values is not None and all(
                g.string == ms[c].string for c, g in enumerate(
                    structures_from_motion(w.values, w.times, names=names, eps_dx=eps))
                if c in idx)
            whole[op][0] += not rot_ok
            whole[op][1] += 1
    print("\nCMU rotation channels (23 files, 93 rotation channels each), one draw per channel:")
    for op in ops:
        f, n = totals[op]
        wf, wn = whole[op]
        print(f"  {op:28s} channels changed: {f:5d}/{n} = {f / n:6.1%}   "
              f"motions with any rotation channel changed (tries=20): {wf}/{wn}")


def main() -> None:
    start = time.perf_counter()
    print("synthetic clean motions, random valid new boundary points (1500 each):")
    for label, rigid, noise in (("rigid S, no noise", True, 0.0), ("free S, no noise", False, 0.0),
                                ("rigid S, noise 0.001 deg", True, 0.001),
                                ("rigid S, noise 0.05 deg", True, 0.05),
                                ("free S, noise 0.05 deg", False, 0.05)):
        f, n = synthetic(rigid, noise)
        print(f"  {label:28s} string changed: {f:4d}/{n} = {f / n:6.1%}")
    real_channels({
        "jitter angle 1 deg": {"jitter_angle": 1.0},
        "jitter angle 3 deg": {"jitter_angle": 3.0},
        "jitter time 1 frame": {"jitter_time": 1 / 120},
        "jitter time 0.05 s": {"jitter_time": 0.05},
        "amplitude x1.1": {"amplitude_scale": 1.1},
        "amplitude x0.9": {"amplitude_scale": 0.9},
        "duration x1.1": {"duration_scale": 1.1},
        "duration x0.9": {"duration_scale": 0.9},
    })
    print(f"\n({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
