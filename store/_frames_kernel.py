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
def decimal_encoding(values, max_decimals, neg_zero):  # pragma: no cover - compiled
    """``(d, k)``: the smallest ``d <= max_decimals`` with every ``values[f, c] ==
    k / 10**d`` for int32 ``k`` (``k`` channel-major, -0.0 as ``neg_zero``), or
    ``(-1, empty)`` when there is none.

    A value exact at ``d`` is exact at every larger ``d`` (``k * 10**(e-d) / 10**e`` is
    the same rational, so the same nearest double), so one running ``d`` over the
    samples finds the smallest ``d`` that suits them all.
    """
    n_frames, n_channels = values.shape
    d = 0
    scale = 1.0
    biggest = 0.0
    for f in range(n_frames):
        for c in range(n_channels):
            v = values[f, c]
            a = abs(v)
            if not a < _INT_LIMIT:  # also NaN and inf
                return -1, np.empty(0, dtype=np.int32)
            biggest = max(biggest, a)
            while np.round(v * scale) / scale != v:
                d += 1
                if d > max_decimals:
                    return -1, np.empty(0, dtype=np.int32)
                scale = 10.0**d
    if not np.round(biggest * scale) < _INT_LIMIT:
        return -1, np.empty(0, dtype=np.int32)
    out = np.empty(n_frames * n_channels, dtype=np.int32)
    for c in range(n_channels):
        base = c * n_frames
        for f in range(n_frames):
            v = values[f, c]
            if v == 0.0 and np.signbit(v):
                out[base + f] = neg_zero
            else:
                out[base + f] = np.int32(np.round(v * scale))
    return d, out
