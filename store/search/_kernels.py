"""numba loops of the partitioned string-id matrix (:mod:`store.search._matrix`).

Each loop reads one channel's codes over one row block (a partition) through a small
lookup table indexed by code, and writes into the block's slice of a mask or a total.
They release the GIL (``nogil``), so the partitions of one term run on both cores from a
thread pool.  They are branch-free (``out |= lut[code]`` rather than "if lut[code]: set"):
with a third of the codes accepted, the branch mispredicts so often that the branchy loop
measured ~5x slower (3.0 against 0.6 ms per 2^20 codes); numpy's ``take`` with a lookup
table measured ~2x slower than that on one core and allocates a temporary per call.
Imported lazily: only a matrix of at least ``KERNEL_MIN`` motions uses them (a small
library's search does not pay numba's import).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def or_lut(codes, lut, out):  # pragma: no cover - compiled
    """``out |= lut[codes]`` (``out`` aligned with ``codes``)."""
    lu = lut.view(np.uint8)
    o = out.view(np.uint8)
    for i in range(codes.shape[0]):
        o[i] |= lu[codes[i]]


@njit(cache=True, nogil=True)
def or_lut_at(codes, lut, pos, out):  # pragma: no cover - compiled
    """``out |= lut[codes[pos]]`` (``out`` aligned with ``pos``)."""
    lu = lut.view(np.uint8)
    o = out.view(np.uint8)
    for j in range(pos.shape[0]):
        o[j] |= lu[codes[pos[j]]]


@njit(cache=True, nogil=True)
def add_lut(codes, lut, out):  # pragma: no cover - compiled
    """``out += lut[codes]``."""
    for i in range(codes.shape[0]):
        out[i] += lut[codes[i]]


@njit(cache=True, nogil=True)
def add_lut_at(codes, lut, pos, out):  # pragma: no cover - compiled
    """``out += lut[codes[pos]]``."""
    for j in range(pos.shape[0]):
        out[j] += lut[codes[pos[j]]]


@njit(cache=True, nogil=True)
def take_at(codes, lut, pos, out):  # pragma: no cover - compiled
    """``out = lut[codes[pos]]``."""
    for j in range(pos.shape[0]):
        out[j] = lut[codes[pos[j]]]


@njit(cache=True, nogil=True)
def nonzero(mask, offset, out):  # pragma: no cover - compiled
    """Write ``flatnonzero(mask) + offset`` into ``out`` (exactly as long as the count).

    Branch-free: every index is written at the next free slot and the slot advances only
    for a set flag; the loop stops at the last set flag, so it never writes past ``out``
    (whose neighbour may be another partition's, filled by another thread)."""
    m = mask.view(np.uint8)
    last = m.shape[0] - 1
    while last >= 0 and m[last] == 0:
        last -= 1
    k = 0
    for i in range(last + 1):
        out[k] = i + offset
        k += m[i]
    return k
