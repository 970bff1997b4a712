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


@njit(cache=True, inline="always")
def _gather(codes, g, o, acc, hits):  # pragma: no cover - compiled
    for j in range(codes.shape[0]):
        code = codes[j]
        acc[j] += g[code]
        hits[j] += o[code]


#: positions per block of the rank pass: its matched-channel counts stay in L1 while
#: the channels are counted into them and scanned
_BLOCK = 16384


@njit(cache=True, inline="always")
def _better(s1, m1, p1, s2, m2, p2):  # pragma: no cover - compiled
    # the ranking order: score desc, matched channels desc, position (= motion id) asc
    return s1 > s2 or (s1 == s2 and (m1 > m2 or (m1 == m2 and p1 < p2)))


@njit(cache=True, inline="always")
def _push(top_s, top_m, top_p, kept, sc, nm, p):  # pragma: no cover - compiled
    """Offer a candidate to the heap of the best ``len(top_s)`` (root: the worst kept);
    returns the new number kept."""
    k = top_s.shape[0]
    if kept < k:
        j = kept
        # sift up: a parent better than the newcomer moves down
        while j > 0:
            q = (j - 1) >> 1
            if not _better(top_s[q], top_m[q], top_p[q], sc, nm, p):
                break
            top_s[j], top_m[j], top_p[j] = top_s[q], top_m[q], top_p[q]
            j = q
        top_s[j], top_m[j], top_p[j] = sc, nm, p
        return kept + 1
    if _better(sc, nm, p, top_s[0], top_m[0], top_p[0]):
        # replace the root (the worst kept) and sift down towards the worse child
        j = 0
        while True:
            a = 2 * j + 1
            if a >= k:
                break
            b = a + 1
            if b < k and _better(top_s[a], top_m[a], top_p[a], top_s[b], top_m[b], top_p[b]):
                a = b
            if not _better(sc, nm, p, top_s[a], top_m[a], top_p[a]):
                break
            top_s[j], top_m[j], top_p[j] = top_s[a], top_m[a], top_p[a]
            j = a
        top_s[j], top_m[j], top_p[j] = sc, nm, p
    return kept


@njit(cache=True, inline="always")
def _count_into(codes, ok, hits):  # pragma: no cover - compiled
    for i in range(hits.shape[0]):
        hits[i] += ok[codes[i]]


@njit(cache=True, inline="always")
def _code(u8, u16, u32, w, at):  # pragma: no cover - compiled
    if w == 1:
        return np.int64(u8[at])
    if w == 2:
        return np.int64(u16[at])
    return np.int64(u32[at])


@njit(cache=True, nogil=True)
def top_block(u8, u16, u32, start, width, gain, ok, bound, n, hidden, offset,
              top_s, top_m, top_p):  # pragma: no cover - compiled
    """The best ``len(top_s)`` candidates of one partition, without listing them.

    Channel ``c``'s codes are ``u8``/``u16``/``u32`` (the partition's codes file viewed at
    width ``width[c]``) from element ``start[c]``.  A candidate's score is
    ``0.0 + gain[c, code] + ...`` over the channels in their order (the same float sum as
    the gathers of the other paths), its matched channels ``sum(ok[c, code])``.  The
    candidates are the positions where a channel matched (a one-term query: this pass is
    its evaluation too), minus the sorted local positions ``hidden``.

    Per block of ``_BLOCK`` positions, one counting pass per channel gives each position's
    matched channels ``m``; ``bound[m]`` (``gmax`` added ``m`` times as a score is summed:
    rounding is monotonic, so no score of ``m`` matched channels exceeds it) lets every
    candidate that cannot reach the worst kept score skip its gathers, so that only a few
    candidates are scored.  The kept form a binary heap whose root is the worst kept (the
    order of ``_better``, a total order: the result does not depend on the scan order).
    Returns ``(candidates, kept)``; the kept are ``top_*[:kept]``, in heap order, their
    positions global (``+ offset``).
    """
    k = top_s.shape[0]
    nc = start.shape[0]
    hits = np.empty(_BLOCK, dtype=np.uint8)  # at most 255 channels (checked by the caller)
    nh = hidden.shape[0]
    h = 0
    h2 = 0
    count = 0
    kept = 0
    thr = -np.inf
    for lo in range(0, n, _BLOCK):
        hi = min(lo + _BLOCK, n)
        hb = hits[:hi - lo]
        hb[:] = 0
        for c in range(nc):
            s0 = start[c]
            if width[c] == 1:
                _count_into(u8[s0 + lo:s0 + hi], ok[c], hb)
            elif width[c] == 2:
                _count_into(u16[s0 + lo:s0 + hi], ok[c], hb)
            else:
                _count_into(u32[s0 + lo:s0 + hi], ok[c], hb)
        # branch-free but for the rare candidate that may enter (a mispredicted "no
        # match" branch per position cost ~4x the scan): positions without a match are
        # counted 0 and never pass the bound (bound[0] = -inf), and the others pass only
        # when their bound reaches the worst kept score (-inf until k are kept)
        for i in range(lo, hi):
            nm = np.int64(hb[i - lo])
            count += nm > 0
            if bound[nm] < thr or nm == 0:
                continue
            if nh:
                while h < nh and hidden[h] < i:
                    h += 1
                if h < nh and hidden[h] == i:
                    continue  # (counted: taken out below)
            sc = 0.0
            for c in range(nc):
                sc += gain[c, _code(u8, u16, u32, width[c], start[c] + i)]
            kept = _push(top_s, top_m, top_p, kept, sc, nm, i + offset)
            if kept == k:
                thr = top_s[0]
        while h2 < nh and hidden[h2] < hi:  # the block's hidden candidates were counted
            count -= hb[hidden[h2] - lo] > 0
            h2 += 1
    return count, kept


@njit(cache=True, nogil=True)
def top_rows(n, post, lo, hi, row_gain, hidden, offset, top_s, top_m, top_p,
             ):  # pragma: no cover - compiled
    """:func:`top_block` for a one-term query read from its postings: ``post[lo[r]:hi[r]]``
    are the (local) positions of the partition holding one accepted code of one channel
    (whose gain is ``row_gain[r]``), the ranges in channel order.  A position's matched
    channels are its rows, and its score their gains added in channel order (the
    channels it does not match add 0.0: the same float sum as a pass), so no code is
    read and the cost grows with the matching rows, not with the partition.  Fewer than
    128 channels (checked by the caller): the high bit of a count marks a position seen.
    The same candidates, scores and heap as :func:`top_block`."""
    hits = np.zeros(n, dtype=np.uint8)
    acc = np.empty(n)  # only read where hits > 0
    for r in range(lo.shape[0]):
        g = row_gain[r]
        for j in range(lo[r], hi[r]):
            i = post[j]
            if hits[i] == 0:
                acc[i] = 0.0
            acc[i] += g
            hits[i] += 1
    for j in range(hidden.shape[0]):  # hidden positions are no candidates
        hits[hidden[j]] = 0
    count = 0
    kept = 0
    thr = -np.inf
    for r in range(lo.shape[0]):
        for j in range(lo[r], hi[r]):
            i = post[j]
            if not 0 < hits[i] < 0x80:  # hidden, or seen in an earlier channel's rows
                continue
            nm = np.int64(hits[i])
            hits[i] |= 0x80
            count += 1
            if acc[i] < thr:
                continue
            kept = _push(top_s, top_m, top_p, kept, acc[i], nm, i + offset)
            if kept == top_s.shape[0]:
                thr = top_s[0]
    return count, kept
