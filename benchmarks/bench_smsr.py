"""SMSR throughput: the numba fast path against the naive loop reference, same run, same data.

Data: every channel of the 23 CMU BVH files in ../shared/data (first frame, the
converter's T-pose, dropped).  One core: NUMBA_NUM_THREADS=1 and the kernels are serial.

    .venv/bin/python benchmarks/bench_smsr.py [--repeat 5]

Prints samples/s for
- ``structures_from_motion`` (the public whole-motion call: validation, kernel, result
  objects), best of ``--repeat`` passes over all files;
- the kernel alone (``_kernels.smsr_motion`` on prepared arrays);
- ``structure_from_trajectory`` called per channel;
- the naive reference (``tests/naive.py``), one pass;
and the speed-up of the public call over the naive loop.  Targets: >= 100x the
naive loop and >= 100 M samples/s on one core.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

import numpy as np
from naive import naive_smsr, read_bvh_motion

from analysis import (
    DEFAULT_PARAMS,
    TOL,
    _kernels,
    structure_from_trajectory,
    structures_from_motion,
)
from analysis._smsr import _max_boundaries

DATA = Path(os.environ.get("MOTIONLIB_SHARED_DATA", REPO.parent / "shared" / "data"))


def load_cmu() -> list[tuple[list[str], np.ndarray, np.ndarray]]:
    files = sorted((DATA / "cmu" / "bvh").rglob("*.bvh"))
    if not files:
        raise SystemExit(f"no CMU BVH files under {DATA}; set MOTIONLIB_SHARED_DATA")
    out = []
    for path in files:
        names, values, frame_time = read_bvh_motion(path)
        values = np.ascontiguousarray(values[1:])
        out.append((names, values, np.arange(values.shape[0]) * frame_time))
    return out


def best_rates(fns: dict, n_samples: int, repeat: int) -> dict[str, float]:
    """Best of ``repeat`` rounds; the rounds interleave the functions so that a burst of
    load from other processes on the machine hits them alike."""
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeat):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - start)
    return {name: n_samples / b for name, b in best.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7, help="passes of the fast path (best is kept)")
    args = ap.parse_args()

    motions = load_cmu()
    n_samples = sum(v.size for _, v, _ in motions)
    n_channels = sum(v.shape[1] for _, v, _ in motions)
    print(f"data: {len(motions)} CMU BVH files, {n_channels} channels, {n_samples:,} samples; "
          f"NUMBA_NUM_THREADS={os.environ['NUMBA_NUM_THREADS']}")

    structures_from_motion(motions[0][1], motions[0][2])  # compile or load the cached kernels
    structure_from_trajectory(motions[0][1][:, 0], motions[0][2])

    def public() -> None:
        for names, values, t in motions:
            structures_from_motion(values, t, names=names)

    p = DEFAULT_PARAMS
    eps = [np.full(v.shape[1], p.eps_dx) for _, v, _ in motions]
    bounds = [_max_boundaries(t, p.eps_time) for _, _, t in motions]  # as the public call

    def kernel() -> None:
        for (_, values, t), e, nb in zip(motions, eps, bounds):
            _kernels.smsr_motion(values, t, p.eps_slope, p.eps_time, e, TOL, nb)

    columns = [(np.ascontiguousarray(values[:, c]), t) for _, values, t in motions
               for c in range(values.shape[1])]

    def per_channel() -> None:
        for x, t in columns:
            structure_from_trajectory(x, t)

    rates = best_rates({"public": public, "kernel": kernel, "channel": per_channel}, n_samples,
                       args.repeat)
    rate_public, rate_kernel, rate_channel = rates["public"], rates["kernel"], rates["channel"]

    start = time.perf_counter()
    naive = [naive_smsr(values[:, c], t) for _, values, t in motions for c in range(values.shape[1])]
    rate_naive = n_samples / (time.perf_counter() - start)

    fast = [(cs.string, cs.boundary_frames.tolist()) for names, values, t in motions
            for cs in structures_from_motion(values, t, names=names)]
    assert fast == naive, "fast path and naive reference disagree"

    print(f"structures_from_motion (public, whole motion): {rate_public / 1e6:8.1f} M samples/s")
    print(f"smsr_motion kernel alone:                      {rate_kernel / 1e6:8.1f} M samples/s")
    print(f"structure_from_trajectory per channel:         {rate_channel / 1e6:8.1f} M samples/s")
    print(f"naive reference (tests/naive.py):              {rate_naive / 1e6:8.3f} M samples/s")
    print(f"speed-up public / naive: {rate_public / rate_naive:,.0f}x   "
          f"kernel / naive: {rate_kernel / rate_naive:,.0f}x")
    print(f"all {len(fast)} channels equal between fast path and naive reference; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
