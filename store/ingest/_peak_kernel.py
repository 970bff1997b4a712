"""numba pass for the hands' peak search at ingest (see ``_prepare._peak_candidates``).

One pass over the frames with no temporary arrays: the bound costs a fraction of the
forward kinematics it saves (in numpy, its fancy-indexed copies cost more than that).
Imported lazily, like the other kernels.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def mark_candidates(values, keep, d, rot_cols, rot_w, trans_cols, threshold, need):  # pragma: no cover - compiled
    """Set ``need[t]`` for every frame ``t`` whose upper bound reaches ``threshold``.

    ``values`` (n_frames, n_channels); ``keep`` the subsampled frames (increasing, the
    first 0 and the last n_frames - 1) and ``d`` the joint's distance from frame 0 at
    each.  The bound at ``t`` from a kept frame ``s`` is ``d(s) + sum_c rot_w[c] *
    |values[t, rot_cols[c]] - values[s, rot_cols[c]]| + |translation(t) - (s)|``; the
    smaller of those from the kept frames on either side counts.
    """
    n = values.shape[0]
    k = 0
    last = keep.shape[0] - 1
    for t in range(n):
        while k < last and keep[k + 1] <= t:
            k += 1
        best = np.inf
        for side in range(2):
            j = k if side == 0 or keep[k] == t or k == last else k + 1
            s = keep[j]
            b = d[j]
            for c in range(rot_cols.shape[0]):
                b += rot_w[c] * abs(values[t, rot_cols[c]] - values[s, rot_cols[c]])
            if trans_cols.shape[0]:
                sq = 0.0
                for c in range(trans_cols.shape[0]):
                    x = values[t, trans_cols[c]] - values[s, trans_cols[c]]
                    sq += x * x
                b += np.sqrt(sq)
            best = min(best, b)
        if best >= threshold:
            need[t] = True
