"""numba kernels of SMSR (SPEC section 1): one streaming pass per channel.

The four SMSR steps are fused into a single loop over the samples of a channel:
landmarks are detected on the fly, an interior landmark ``L_i`` is judged as soon as
its successor ``L_{i+1}`` is known (step 2 needs both neighbours), a chosen boundary
point gets its symbol at once (step 3) and merges with the previous segment when the
symbol repeats (step 4).  Nothing per sample is stored, so the pass is limited by the
reads of ``x`` and ``t`` (see ``benchmarks/bench_smsr.py``).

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


@njit(cache=True, inline="always")
def _is_boundary(t, lm_prev, lm_cur, lm_next, b_prev, time_thr):
    """Step 2 for landmark ``lm_cur``: far from a neighbouring landmark and from the
    latest boundary point and the last sample (``t[-1]`` is the last landmark)."""
    tl = t[lm_cur]
    near_ok = (tl - t[lm_prev] >= time_thr) or (t[lm_next] - tl >= time_thr)
    return near_ok and min(tl - t[b_prev], t[t.shape[0] - 1] - tl) >= time_thr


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
def smsr_channel(x, t, eps_slope, eps_time, eps_dx, tol, out_frames, out_symbols):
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

    Returns
    -------
    int
        Number of boundary points written (string length + 1).
    """
    n = x.shape[0]
    last = n - 1
    slope_thr = eps_slope + tol
    time_thr = eps_time - tol

    out_frames[0] = 0
    nb = 1
    last_sym = _NO_SYMBOL
    b_prev = 0  # latest boundary point chosen (pre-merge)

    lm_prev = -1  # L_{i-1}
    lm_cur = 0  # L_i, the landmark waiting for its successor

    d_prev = x[1] - x[0]
    flat_prev = abs(d_prev) / (t[1] - t[0]) <= slope_thr
    for k in range(1, last):
        d_next = x[k + 1] - x[k]
        flat_next = abs(d_next) / (t[k + 1] - t[k]) <= slope_thr
        if d_prev * d_next < 0.0 or flat_prev or flat_next:
            # k is landmark L_{i+1}: judge L_i = lm_cur (interior unless it is index 0).
            if lm_cur != 0 and _is_boundary(t, lm_prev, lm_cur, k, b_prev, time_thr):
                nb, last_sym = _append(x, lm_cur, b_prev, nb, last_sym, eps_dx, tol,
                                       out_frames, out_symbols)
                b_prev = lm_cur
            lm_prev = lm_cur
            lm_cur = k
        d_prev = d_next
        flat_prev = flat_next

    # The last sample is the last landmark L_m: judge the pending one, then close.
    if lm_cur != 0 and _is_boundary(t, lm_prev, lm_cur, last, b_prev, time_thr):
        nb, last_sym = _append(x, lm_cur, b_prev, nb, last_sym, eps_dx, tol,
                               out_frames, out_symbols)
        b_prev = lm_cur
    nb, last_sym = _append(x, last, b_prev, nb, last_sym, eps_dx, tol, out_frames, out_symbols)
    return nb


@njit(cache=True)
def smsr_motion(values, t, eps_slope, eps_time, eps_dx, tol, max_boundaries):
    """SMSR of every column of ``values``: one :func:`smsr_channel` pass per channel.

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
    for c in range(n_channels):
        nb = smsr_channel(values[:, c], t, eps_slope, eps_time, eps_dx[c], tol,
                          frames[c], symbols[c])
        counts[c] = nb
        for j in range(nb):
            btimes[c, j] = t[frames[c, j]]
            bvalues[c, j] = values[frames[c, j], c]
    return frames, symbols, counts, btimes, bvalues


@njit(cache=True)
def landmarks(x, t, eps_slope, tol):
    """Step 1 alone: boolean mask of landmarks, shape (K+1,) (for :func:`smsr_steps`)."""
    n = x.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    out[0] = True
    out[n - 1] = True
    slope_thr = eps_slope + tol
    for k in range(1, n - 1):
        d_prev = x[k] - x[k - 1]
        d_next = x[k + 1] - x[k]
        if (d_prev * d_next < 0.0 or abs(d_prev) / (t[k] - t[k - 1]) <= slope_thr
                or abs(d_next) / (t[k + 1] - t[k]) <= slope_thr):
            out[k] = True
    return out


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
        tl = t[lm[i]]
        near_ok = (tl - t[lm[i - 1]] >= time_thr) or (t[lm[i + 1]] - tl >= time_thr)
        if near_ok and min(tl - t[b_prev], t_last - tl) >= time_thr:
            out[nb] = lm[i]
            nb += 1
            b_prev = lm[i]
    out[nb] = lm[m]
    return out[: nb + 1]
