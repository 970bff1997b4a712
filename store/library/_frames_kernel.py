"""numba pass that finds the integer encoding of a motion's samples (see ``_frames``).

One compiled pass replaces the numpy search over decimal counts (six full-array tries
of multiply, round, divide and compare for CMU's four decimals), which was a tenth of
ingest's CPU time.  Imported lazily so that reading frames never imports numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: ``|k|`` must stay below this (int32, and ``-2**31`` is the -0.0 sentinel).
_INT_LIMIT = 2.0**31 - 1


@njit(cache=True)
def decimal_encoding(rows, max_decimals, neg_zero):  # pragma: no cover - compiled
    """``(decimals, k)`` per row of ``rows`` (n_channels, n_frames), one channel a row.

    ``decimals[c]`` is the smallest ``d <= max_decimals`` with every ``rows[c, f] ==
    k / 10**d`` for an int32 ``k``, or -1 when there is none (the channel is stored as
    float64).  ``k`` holds the integers of the exact channels, channel after channel
    (-0.0 as ``neg_zero``).

    A value exact at ``d`` is exact at every larger ``d`` (``k * 10**(e-d) / 10**e`` is
    the same rational, so the same nearest double), so one running ``d`` over a
    channel's samples finds the smallest ``d`` that suits them all.  Each sample's ``k``
    is written as it is checked (one pass over a contiguous row); when ``d`` grows at
    frame ``f``, the channel's earlier integers are recomputed at the new scale, which
    happens at most ``max_decimals`` times per channel and in practice in its first
    frames.
    """
    n_channels, n_frames = rows.shape
    decimals = np.full(n_channels, -1, dtype=np.int64)
    out = np.empty(n_channels * n_frames, dtype=np.int32)
    base = 0
    for c in range(n_channels):
        d = 0
        scale = 1.0
        biggest = 0.0
        exact = True
        for f in range(n_frames):
            v = rows[c, f]
            a = abs(v)
            if not a < _INT_LIMIT:  # also NaN and inf
                exact = False
                break
            biggest = max(biggest, a)
            k = np.round(v * scale)
            if k / scale != v:
                while k / scale != v:
                    d += 1
                    if d > max_decimals:
                        exact = False
                        break
                    scale = 10.0**d
                    k = np.round(v * scale)
                if not exact:
                    break
                for g in range(f):  # the earlier samples at the new scale
                    w = rows[c, g]
                    if not (w == 0.0 and np.signbit(w)):
                        out[base + g] = np.int32(np.round(w * scale))
            out[base + f] = neg_zero if (v == 0.0 and np.signbit(v)) else np.int32(k)
        if exact and np.round(biggest * scale) < _INT_LIMIT:
            decimals[c] = d
            base += n_frames
    return decimals, out[:base]
