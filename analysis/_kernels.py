"""numba kernels of SMSR (docs/analysis.md): two tight loops per channel.

Loop 1 runs over the samples and writes the landmark indices (step 1) into a scratch
buffer without a branch: the index is always written and the count advances by the
landmark test's 0/1 result.  On mocap data ~40 % of the samples are landmarks in no
predictable pattern (noise extremes, near-flat slopes), so a branch here mispredicts
constantly; the branch-free form measured ~40 % faster than a fused single pass.
Loop 2 runs over the landmarks only: an interior landmark ``L_i`` is judged with its
neighbours and the latest boundary point (step 2), a chosen boundary point gets its
symbol at once (step 3) and merges into the previous segment when the symbol repeats
(step 4: the previous end point is overwritten).

Every comparison is written with the same floating-point expression as the plain
reference in ``tests/naive.py`` (``abs(dx) / dt <= eps_slope + TOL``,
``gap >= eps_time - TOL``, ``dx >= eps_dx - TOL``, ``dx <= -eps_dx + TOL``), so the two
agree bit for bit, not just approximately.

The kernels are compiled with ``cache=True``: the machine code is written next to this
module (or to ``NUMBA_CACHE_DIR``) on the first call and reused by later processes, so
the CLI does not pay numba's compile time on every start.  This module is imported
lazily by :mod:`analysis._smsr` for the same reason (importing numba costs ~0.3 s).
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Symbol codes: the ASCII bytes of the string, so ``bytes(codes).decode()`` is the string.
SYM_U = np.uint8(ord("U"))
SYM_D = np.uint8(ord("D"))
SYM_S = np.uint8(ord("S"))
_NO_SYMBOL = np.uint8(0)


@njit(cache=True, inline="always")
def _symbol(dx, eps_dx, tol):
    if dx >= eps_dx - tol:
        return SYM_U
    if dx <= -eps_dx + tol:
        return SYM_D
    return SYM_S


@njit(cache=True)
def landmark_indices(x, t, eps_slope, tol, out):
    """Step 1: write the landmark indices of ``x`` into ``out``; returns their count.

    Parameters
    ----------
    x, t : ndarray, shape (K+1,), float64
    eps_slope, tol : float
    out : ndarray, shape (>= K+1,), int64
        Scratch buffer; ``out[:count]`` are the landmarks, increasing, first 0, last K.
    """
    last = x.shape[0] - 1
    slope_thr = eps_slope + tol
    out[0] = 0
    count = 1
    d_prev = x[1] - x[0]
    flat_prev = abs(d_prev) / (t[1] - t[0]) <= slope_thr
    for k in range(1, last):
        d_next = x[k + 1] - x[k]
        flat_next = abs(d_next) / (t[k + 1] - t[k]) <= slope_thr
        out[count] = k
        # bitwise | on purpose: no branch (see the module docstring)
        count += (d_prev * d_next < 0.0) | flat_prev | flat_next
        d_prev = d_next
        flat_prev = flat_next
    out[count] = last
    return count + 1


@njit(cache=True, inline="always")
def _is_boundary(t, lm, i, b_prev, t_last, time_thr):
    """Step 2 for interior landmark ``lm[i]``: far enough from a neighbouring landmark,
    and from the latest boundary point and the last landmark."""
    tl = t[lm[i]]
    near_ok = (tl - t[lm[i - 1]] >= time_thr) or (t[lm[i + 1]] - tl >= time_thr)
    return near_ok and min(tl - t[b_prev], t_last - tl) >= time_thr


@njit(cache=True, inline="always")
def _append(x, b, b_prev, nb, last_sym, eps_dx, tol, out_frames, out_symbols):
    """Steps 3-4 for a new boundary point ``b``: its segment's symbol, merged into the
    previous segment when equal (the previous end point is then overwritten)."""
    sym = _symbol(x[b] - x[b_prev], eps_dx, tol)
    if sym == last_sym:
        out_frames[nb - 1] = b
        return nb, last_sym
    out_symbols[nb - 1] = sym
    out_frames[nb] = b
    return nb + 1, sym


@njit(cache=True)
def smsr_channel(x, t, eps_slope, eps_time, eps_dx, tol, out_frames, out_symbols, scratch):
    """SMSR of one channel (all four steps), written into caller-provided buffers.

    Parameters
    ----------
    x : ndarray, shape (K+1,), float64
        Samples (may be a strided column view).  At least 2, all finite.
    t : ndarray, shape (K+1,), float64
        Strictly increasing times, s.
    eps_slope, eps_time, eps_dx, tol : float
        SMSR thresholds and the comparison tolerance.
    out_frames : ndarray, shape (>= n_boundaries,), int64
        Receives the merged boundary points as indices into ``x``.
    out_symbols : ndarray, shape (>= n_boundaries - 1,), uint8
        Receives the symbols (ASCII ``U``/``D``/``S``).
    scratch : ndarray, shape (>= K+1,), int64
        Work space for the landmark indices.

    Returns
    -------
    int
        Number of boundary points written (string length + 1).
    """
    lm = scratch
    m = landmark_indices(x, t, eps_slope, tol, lm) - 1  # landmarks lm[0..m]
    time_thr = eps_time - tol
    t_last = t[lm[m]]
    out_frames[0] = 0
    nb = 1
    last_sym = _NO_SYMBOL
    b_prev = 0  # latest boundary point chosen (pre-merge)
    for i in range(1, m):
        # Step 2 written out rather than through _is_boundary: numba's inlined call
        # measured ~35 % slower here (select_boundaries, off the hot path, uses it).
        tl = t[lm[i]]
        if ((tl - t[lm[i - 1]] >= time_thr) or (t[lm[i + 1]] - tl >= time_thr)) and \
                min(tl - t[b_prev], t_last - tl) >= time_thr:
            nb, last_sym = _append(x, lm[i], b_prev, nb, last_sym, eps_dx, tol,
                                   out_frames, out_symbols)
            b_prev = lm[i]
    nb, last_sym = _append(x, lm[m], b_prev, nb, last_sym, eps_dx, tol, out_frames, out_symbols)
    return nb


@njit(cache=True)
def smsr_motion(values, t, eps_slope, eps_time, eps_dx, tol, max_boundaries):
    """SMSR of every column of ``values``: :func:`smsr_channel` on each channel in turn.

    Parameters
    ----------
    values : ndarray, shape (F, C), float64
    t : ndarray, shape (F,), float64
    eps_dx : ndarray, shape (C,), float64
        Per-channel displacement thresholds.
    max_boundaries : int
        Upper bound of boundary points per channel (buffer width).

    Returns
    -------
    frames : ndarray, shape (C, max_boundaries), int64
    symbols : ndarray, shape (C, max_boundaries), uint8
    counts : ndarray, shape (C,), int64
        Boundary points of each channel; row ``c`` of ``frames`` is valid up to ``counts[c]``.
    btimes, bvalues : ndarray, shape (C, max_boundaries), float64
        ``t[frames]`` and ``values[frames, c]`` (gathered here: cheaper than per-channel
        fancy indexing in Python).
    """
    n_channels = values.shape[1]
    frames = np.empty((n_channels, max_boundaries), dtype=np.int64)
    symbols = np.zeros((n_channels, max_boundaries), dtype=np.uint8)
    counts = np.empty(n_channels, dtype=np.int64)
    btimes = np.empty((n_channels, max_boundaries), dtype=np.float64)
    bvalues = np.empty((n_channels, max_boundaries), dtype=np.float64)
    scratch = np.empty(values.shape[0], dtype=np.int64)
    for c in range(n_channels):
        nb = smsr_channel(values[:, c], t, eps_slope, eps_time, eps_dx[c], tol,
                          frames[c], symbols[c], scratch)
        counts[c] = nb
        for j in range(nb):
            btimes[c, j] = t[frames[c, j]]
            bvalues[c, j] = values[frames[c, j], c]
    return frames, symbols, counts, btimes, bvalues


@njit(cache=True)
def select_boundaries(lm, t, eps_time, tol):
    """Step 2 alone: boundary points (indices) from landmark indices ``lm`` (increasing)."""
    m = lm.shape[0] - 1
    out = np.empty(m + 1, dtype=np.int64)
    out[0] = lm[0]
    nb = 1
    time_thr = eps_time - tol
    t_last = t[lm[m]]
    b_prev = lm[0]
    for i in range(1, m):
        if _is_boundary(t, lm, i, b_prev, t_last, time_thr):
            out[nb] = lm[i]
            nb += 1
            b_prev = lm[i]
    out[nb] = lm[m]
    return out[: nb + 1]
