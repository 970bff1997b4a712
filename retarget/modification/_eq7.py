"""MoM trajectories (docs/mom.md, Eq. 7): new boundary values for every channel.

For one channel with boundary points ``(T_i, B_i)``, fixed start ``beta_0 = B_0`` and
the final value ``beta_n`` from Eq. 6, choose the interior ``(tau_i, beta_i)``
minimising ``integral (d xhat/dt - d x/dt)^2 dt`` under section 2's constraints.

**[decision] tau_i = T_i.**  Boundary times stay where they were: a GMP's relative
timing (phasing) is one of its invariant features, the final time is fixed, and
with fixed times the objective is an exact convex quadratic in the value changes
that is solved to its global optimum (below) instead of a local one.

With ``tau = T`` the generalised trajectory is, per segment ``i`` (Eq. 1 and docs/mom.md's
additive S form), with ``delta_i = (beta_{i+1} - beta_i) - (B_{i+1} - B_i)``:

* U/D: ``xhat = beta_i + k_i (x - B_i)``, ``k_i = 1 + delta_i / dB_i``, so the
  discrete objective is ``w_i delta_i^2`` with ``w_i = sum_k (dx_k)^2 / dt_k / dB_i^2``;
* S: ``xhat = x + const + delta_i (t - tau_i)/(tau_{i+1}-tau_i)``, objective
  ``delta_i^2 / (tau_{i+1} - tau_i)``.

So Eq. 7 is ``min sum_i w_i delta_i^2`` s.t. ``sum_i delta_i = beta_n - B_n`` and box
bounds on each ``delta_i`` (U: step >= eps_dx (1 + margin), D: <= -eps_dx (1 + margin),
S: |step| <= eps_dx (1 - margin), each relaxed to include the recorded step).  Its
solution is ``delta_i = clip(lambda / w_i, lo_i, hi_i)`` with the scalar ``lambda``
found by bisection, for all channels at once.  When a resulting boundary value
leaves the ROM, that channel is re-solved as a small QP with the ROM on every
boundary value (SLSQP, analytic gradients).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import linprog, minimize

from analysis import SAFETY_MARGIN, TOL, ChannelStructure, SMSRParams, smsr_steps

if TYPE_CHECKING:
    from ._event import EventForm

_BISECT_STEPS = 200


@dataclass(frozen=True, eq=False)
class Tail:
    """A channel structure that is the tail of a longer trajectory (a stance window).

    The window's first segment is the end of the whole trajectory's segment that
    straddles the window start, so its symbol is judged from that segment's recorded,
    frozen start value ``first_from`` (not from the value at the window start), and
    the pieces whose symbols must survive are the whole trajectory's pre-merge pieces
    (``pre_frames``, window frame indices; pieces that begin before the window are
    left to the verification)."""

    first_from: float
    pre_frames: np.ndarray


def _symbol_margin(eps: float, margin: float, round_margin: float) -> float:
    """Distance kept from the symbol threshold ``eps``: the relative safety margin, and
    at least what the writer's rounding can move a difference (plus SMSR's TOL)."""
    return max(eps * margin, round_margin + TOL)


def segment_step_bounds(structure: ChannelStructure, eps: float,
                        margin: float = SAFETY_MARGIN, round_margin: float = 0.0,
                        tail: Tail | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lo, hi)`` on each segment's change ``delta_i``, shapes (n,).

    ``round_margin``: how much the output's rounding can move a difference of two
    samples (:func:`analysis.rounding_margin`); the symbol bounds keep at least that.
    ``tail``: the first segment's symbol is measured from ``tail.first_from``."""
    bv = np.asarray(structure.boundary_values, dtype=np.float64)
    if tail is not None:
        bv = bv.copy()
        bv[0] = tail.first_from
    db = np.diff(bv)
    sym = np.frombuffer(structure.string.encode("ascii"), dtype=np.uint8)
    keep = _symbol_margin(eps, margin, round_margin)
    big = eps + keep
    small = eps - keep
    lo = np.full(db.shape, -np.inf)
    hi = np.full(db.shape, np.inf)
    u, d, s = sym == ord("U"), sym == ord("D"), sym == ord("S")
    lo[u] = np.minimum(db[u], big) - db[u]
    hi[d] = -np.minimum(-db[d], big) - db[d]
    e_s = np.maximum(np.abs(db[s]), small)
    lo[s] = -e_s - db[s]
    hi[s] = e_s - db[s]
    return lo, hi


def landmark_safe_bounds(x: np.ndarray, times: np.ndarray, structure: ChannelStructure, eps: float,
                         params: SMSRParams, margin: float = SAFETY_MARGIN, round_margin: float = 0.0,
                         tail: Tail | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on each segment's change that keep SMSR's landmarks and symbols exactly.

    SMSR's boundary points are chosen among the landmarks by their times alone, so a
    deformation that keeps every sample's landmark status keeps the boundary points
    before merging; if it also keeps every pre-merge segment's symbol, the string is
    preserved *by construction*.  With ``tau = T``:

    * a U/D segment is scaled by ``k = 1 + delta / dB > 0``: extremes survive any
      positive scale; a flat pair (``|dx|/dt <= eps_slope``) stays flat iff
      ``k <= thr / max flat slope``, a steep pair stays steep iff
      ``k > thr / min steep slope``, and every pre-merge piece keeps its symbol iff
      ``k |d_piece| >= eps_dx (1 + margin)``;
    * an S segment gains the slope ``c = delta / duration``: each pair's slope ``s``
      must stay on its side of ``+-thr`` (``c`` in ``[-thr - s, thr - s]`` for flat
      pairs, ``c > thr - s`` for rising and ``c < -thr - s`` for falling steep
      pairs), and every pre-merge piece must stay below ``eps_dx (1 - margin)``.

    With ``round_margin`` ``m`` (what the writer's rounding can move a difference,
    :func:`analysis.rounding_margin`) every pair keeps ``m`` from the flat threshold
    (``|dx| <= thr dt - m`` stays flat, ``|dx| > thr dt + m`` stays steep, as slopes
    ``thr -+ m / dt``) and every piece keeps at least ``m`` from ``eps_dx``, so the
    string also survives the file.

    Returns ``(lo, hi)`` per segment (n,), intersected with :func:`segment_step_bounds`.
    """
    lo, hi = segment_step_bounds(structure, eps, margin, round_margin, tail)
    f = np.asarray(structure.boundary_frames)
    bv = np.asarray(structure.boundary_values, dtype=np.float64)
    pre = (np.asarray(smsr_steps(x, times, params=params, eps_dx=eps).boundary_frames) if tail is None
           else np.asarray(tail.pre_frames))
    thr = params.eps_slope + TOL
    dts = np.diff(times)
    slope = np.diff(x) / dts
    # the flat threshold as seen through the writer's rounding: a pair whose slope is
    # within m / dt of thr may land on either side once both samples are rounded
    band = round_margin / dts
    shrink = 1.0 - 1e-6
    keep = _symbol_margin(eps, margin, round_margin)
    for i, sym in enumerate(structure.string):
        s = slope[f[i]:f[i + 1]]
        a = np.abs(s)
        thr_lo = thr - band[f[i]:f[i + 1]]   # a flat pair must stay at or below this slope
        thr_hi = thr + band[f[i]:f[i + 1]]   # a steep pair must stay above this one
        db = bv[i + 1] - bv[i]
        pieces = pre[(pre >= f[i]) & (pre <= f[i + 1])]
        d_piece = np.diff(x[pieces])
        if sym != "S" and db != 0:
            is_flat = (a <= thr) & (a > 0)
            is_steep = a > thr
            k_hi = float(np.min(np.maximum(thr_lo[is_flat], 0.0) / a[is_flat])) * shrink if is_flat.any() else np.inf
            k_lo = float(np.max(thr_hi[is_steep] / a[is_steep])) / shrink if is_steep.any() else 0.0
            if d_piece.size:
                k_lo = max(k_lo, (eps + keep) / np.abs(d_piece).min())
            d_a, d_b = (k_lo - 1.0) * db, (k_hi - 1.0) * db
            lo[i] = max(lo[i], min(d_a, d_b))
            hi[i] = min(hi[i], max(d_a, d_b))
        else:
            fl = a <= thr
            rise, fall = s > thr, s < -thr
            c_lo = max(float(np.max(-thr_lo[fl] - s[fl])) if fl.any() else -np.inf,
                       float(np.max(thr_hi[rise] - s[rise])) if rise.any() else -np.inf)
            c_hi = min(float(np.min(thr_lo[fl] - s[fl])) if fl.any() else np.inf,
                       float(np.min(-thr_hi[fall] - s[fall])) if fall.any() else np.inf)
            if d_piece.size:
                dur = np.diff(times[pieces])
                e = eps - keep
                c_lo = max(c_lo, float(np.max((-e - d_piece) / dur)))
                c_hi = min(c_hi, float(np.min((e - d_piece) / dur)))
            dur_seg = float(structure.boundary_times[i + 1] - structure.boundary_times[i])
            lo[i] = max(lo[i], c_lo * dur_seg * shrink)
            hi[i] = min(hi[i], c_hi * dur_seg * shrink)
        if lo[i] > 0 or hi[i] < 0:   # the recorded segment itself always qualifies
            lo[i], hi[i] = min(lo[i], 0.0), max(hi[i], 0.0)
    return lo, hi


def segment_weights(x: np.ndarray, times: np.ndarray, structure: ChannelStructure) -> np.ndarray:
    """Cost per unit squared change of each segment (see the module docstring), shape (n,)."""
    f = np.asarray(structure.boundary_frames)
    tb = np.asarray(structure.boundary_times, dtype=np.float64)
    db = np.diff(np.asarray(structure.boundary_values, dtype=np.float64))
    dx = np.diff(x)
    dt = np.diff(times)
    cum = np.concatenate([[0.0], np.cumsum(dx * dx / dt)])
    energy = cum[f[1:]] - cum[f[:-1]]
    sym = np.frombuffer(structure.string.encode("ascii"), dtype=np.uint8)
    w = np.where(sym == ord("S"), 1.0 / np.diff(tb), energy / np.where(db != 0, db * db, 1.0))
    # a U/D segment with a perfectly straight path has energy dB^2 / duration > 0; guard
    # against a degenerate zero anyway (it would make the segment free)
    return np.maximum(w, 1e-12)


def waterfill(w: np.ndarray, lo: np.ndarray, hi: np.ndarray, total: np.ndarray) -> np.ndarray:
    """``argmin sum w d^2`` s.t. ``sum d = total``, ``lo <= d <= hi``, row by row.

    Parameters
    ----------
    w, lo, hi : ndarray, shape (C, n)
        Padding entries have ``lo = hi = 0``.
    total : ndarray, shape (C,)

    Returns
    -------
    ndarray, shape (C, n)
    """
    inv = 1.0 / w
    finite = np.where(np.isfinite(lo), np.abs(lo), 0.0) + np.where(np.isfinite(hi), np.abs(hi), 0.0)
    span = (np.abs(total) + finite.sum(axis=1) + 1.0) * w.max(axis=1) * 4.0
    a, b = -span, span.copy()
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (a + b)
        s = np.clip(mid[:, None] * inv, lo, hi).sum(axis=1)
        below = s < total
        a = np.where(below, mid, a)
        b = np.where(below, b, mid)
    d = np.clip(0.5 * (a + b)[:, None] * inv, lo, hi)
    # hand the bisection's last rounding to the unclipped entries, in proportion to 1/w
    free = (d > lo + 1e-12) & (d < hi - 1e-12)
    share = np.where(free, inv, 0.0)
    norm = share.sum(axis=1)
    rest = total - d.sum(axis=1)
    ok = norm > 0
    d[ok] += (rest[ok] / norm[ok])[:, None] * share[ok]
    return d


def _rom_rows(x: np.ndarray, structure: ChannelStructure) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear form of the whole-trajectory ROM in the boundary offsets ``c`` (n+1,).

    With ``tau = T`` every output sample is ``x_hat = x_ext + (1 - r) c_i + r c_{i+1}``
    for the extremes of each segment: U/D segments scale about ``B_i`` (``r`` = the
    sample's position ``(x - B_i) / dB_i``, extremes at ``r_min``/``r_max``), S
    segments add a convex combination of ``c_i`` and ``c_{i+1}`` (bounded by either
    end).  Returns ``(value, a, b)`` with rows ``value + a c_i + b c_{i+1}`` for
    the segment minima and maxima: shapes (2n,), and the segment index (2n,).
    """
    f = np.asarray(structure.boundary_frames)
    bv = np.asarray(structure.boundary_values, dtype=np.float64)
    vals, ra, seg = [], [], []
    for i, sym in enumerate(structure.string):
        part = x[f[i]:f[i + 1] + 1]
        lo_v, hi_v = float(part.min()), float(part.max())
        db = bv[i + 1] - bv[i]
        if sym != "S" and db != 0:
            for v in (lo_v, hi_v):
                vals.append(v)
                ra.append((v - bv[i]) / db)
                seg.append(i)
        else:
            for v in (lo_v, hi_v):
                for r in (0.0, 1.0):
                    vals.append(v)
                    ra.append(r)
                    seg.append(i)
    return np.array(vals), np.array(ra), np.array(seg, dtype=np.int64)


def _rom_ok(values: np.ndarray, r: np.ndarray, seg: np.ndarray, c: np.ndarray,
            lower: float, upper: float, tol: float = 1e-9) -> bool:
    xh = values + (1 - r) * c[seg] + r * c[seg + 1]
    return bool(np.all(xh >= lower - tol) and np.all(xh <= upper + tol))


def _qp_with_rom(w: np.ndarray, lo: np.ndarray, hi: np.ndarray, total: float,
                 rows: tuple[np.ndarray, np.ndarray, np.ndarray], lower: float, upper: float,
                 start: np.ndarray, event: tuple[np.ndarray, float] | None = None) -> np.ndarray | None:
    """One channel's Eq. 7 with the ROM on every sample (linear in the offsets); None if infeasible.

    ``event``: one more equality ``coef @ c = value`` on the offsets ``c_0..c_n`` (the
    value at an event sample, :mod:`._event`)."""
    n = w.shape[0]
    vals, r, seg = rows
    # variables: interior offsets c_1..c_{n-1}; c_0 = 0, c_n = total
    m = n - 1
    if m == 0:  # one segment: nothing to choose, only to check
        c = np.array([0.0, total])
        ok = event is None or abs(event[0] @ c - event[1]) <= 1e-9 * (1.0 + abs(event[1]))
        return np.array([total]) if ok and _rom_ok(vals, r, seg, c, lower, upper) else None
    e = np.zeros((n + 1, m))
    e[1:n] = np.eye(m)
    c_fixed = np.zeros(n + 1)
    c_fixed[n] = total
    d_mat = e[1:] - e[:-1]                  # delta = d_mat @ y + d_fix
    d_fix = c_fixed[1:] - c_fixed[:-1]
    eq: list[dict] = []
    a_eq = b_eq = None
    if event is not None:
        a_eq = (event[0] @ e)[None, :]                    # coef @ c = a_eq @ y + coef @ c_fixed
        b_eq = np.array([event[1] - event[0] @ c_fixed])
        eq = [{"type": "eq", "fun": lambda y: a_eq @ y - b_eq, "jac": lambda y: a_eq}]
    a_rom = (1 - r)[:, None] * e[seg] + r[:, None] * e[seg + 1]
    b_rom = vals + (1 - r) * c_fixed[seg] + r * c_fixed[seg + 1]
    fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
    g = [a_rom, -a_rom, d_mat[fin_lo], -d_mat[fin_hi]]
    h = [b_rom - lower, upper - b_rom, d_fix[fin_lo] - lo[fin_lo], hi[fin_hi] - d_fix[fin_hi]]
    keep = [np.isfinite(hh) for hh in h]
    g_all = np.vstack([gg[k] for gg, k in zip(g, keep)])
    h_all = np.concatenate([hh[k] for hh, k in zip(h, keep)])
    y = np.cumsum(start)[:-1]

    def eq_ok(y: np.ndarray) -> bool:
        return a_eq is None or float(np.abs(a_eq @ y - b_eq).max()) <= 1e-9 * (1.0 + float(np.abs(b_eq).max()))
    # active set: SLSQP gets only the rows that are violated or nearly active (its cost
    # grows steeply with the number of rows); the others are checked afterwards
    active = np.zeros(len(h_all), dtype=bool)
    for _ in range(12):
        slack = g_all @ y + h_all
        active |= slack < 1e-6
        if np.min(slack) >= -1e-7 and _ and eq_ok(y):
            return d_mat @ y + d_fix
        g_a, h_a = g_all[active], h_all[active]
        res = minimize(lambda y: float(np.sum(w * (d_mat @ y + d_fix) ** 2)), y,
                       jac=lambda y: 2.0 * d_mat.T @ (w * (d_mat @ y + d_fix)),
                       constraints=[{"type": "ineq", "fun": lambda y, g=g_a, h=h_a: g @ y + h,
                                     "jac": lambda y, g=g_a: g}] + eq,
                       method="SLSQP", options={"maxiter": 300, "ftol": 1e-12})
        y = np.asarray(res.x)
    if np.min(g_all @ y + h_all) >= -1e-7 and eq_ok(y):
        return d_mat @ y + d_fix
    # SLSQP lost feasibility: find a feasible point by LP (HiGHS), then improve the
    # objective from there with every row; keep the LP point if that fails
    lp = linprog(np.zeros(m), A_ub=-g_all, b_ub=h_all, A_eq=a_eq, b_eq=b_eq, bounds=[(None, None)] * m,
                 method="highs")
    if lp.status != 0:
        return None
    y0 = np.asarray(lp.x)
    res = minimize(lambda y: float(np.sum(w * (d_mat @ y + d_fix) ** 2)), y0,
                   jac=lambda y: 2.0 * d_mat.T @ (w * (d_mat @ y + d_fix)),
                   constraints=[{"type": "ineq", "fun": lambda y: g_all @ y + h_all, "jac": lambda y: g_all}] + eq,
                   method="SLSQP", options={"maxiter": 300, "ftol": 1e-12})
    y = np.asarray(res.x) if np.min(g_all @ res.x + h_all) >= -1e-7 and eq_ok(res.x) else y0
    if np.min(g_all @ y + h_all) < -1e-7 or not eq_ok(y):
        return None
    return d_mat @ y + d_fix


def reachable_interval(x: np.ndarray, times: np.ndarray, structure: ChannelStructure, eps: float,
                       lower: float, upper: float, *, safe: bool = False,
                       params: SMSRParams | None = None, round_margin: float = 0.0,
                       tail: Tail | None = None, event: EventForm | None = None) -> tuple[float, float] | None:
    """Exact interval of final values Eq. 7 can realise with the ROM on *every* sample.

    Two linear programmes over the boundary offsets ``c_1..c_n`` (``c_0 = 0``): the
    step bounds of every segment and the whole-trajectory ROM rows of
    :func:`_rom_rows`, minimising and maximising ``c_n``.  ``None`` when even the
    recorded final value is not inside (a ROM the input itself leaves).

    ``event`` (:class:`._event.EventForm`): the interval of the values at the event
    sample instead (the final value free inside the ROM).
    """
    n = len(structure.string)
    if safe:
        lo, hi = landmark_safe_bounds(x, times, structure, eps, params, round_margin=round_margin, tail=tail)
    else:
        lo, hi = segment_step_bounds(structure, eps, round_margin=round_margin, tail=tail)
    vals, r, seg = _rom_rows(x, structure)
    e = np.zeros((n + 1, n))
    e[1:] = np.eye(n)
    d_mat = e[1:] - e[:-1]
    a_rom = (1 - r)[:, None] * e[seg] + r[:, None] * e[seg + 1]
    rows = [a_rom, -a_rom]
    rhs = [upper - vals, vals - lower]
    fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
    rows += [-d_mat[fin_lo], d_mat[fin_hi]]
    rhs += [-lo[fin_lo], hi[fin_hi]]
    a_ub = np.vstack(rows)
    b_ub = np.concatenate(rhs)
    keep = np.isfinite(b_ub)
    out = []
    bounds = [(None, None)] * n
    coef = np.zeros(n)
    coef[-1] = 1.0
    if event is not None:
        coef = event.coefficients(n) @ d_mat       # the event change a @ delta, in c_1..c_n
    for sign in (1.0, -1.0):
        res = linprog(sign * coef, A_ub=a_ub[keep], b_ub=b_ub[keep], bounds=bounds, method="highs")
        if res.status != 0:
            return None
        out.append(float(coef @ res.x))
    b_n = float(structure.boundary_values[-1]) if event is None else float(x[event.frame])
    return b_n + out[0], b_n + out[1]


def final_capacity(structure: ChannelStructure, eps: float,
                   safe: tuple[np.ndarray, np.ndarray, SMSRParams] | None = None,
                   round_margin: float = 0.0, tail: Tail | None = None) -> tuple[float, float]:
    """Final values reachable by the segments' step bounds (no ROM).

    ``safe``: the landmark-preserving ``(x, times, eps_slope)`` bounds instead of the
    plain step bounds."""
    lo, hi = segment_step_bounds(structure, eps, round_margin=round_margin, tail=tail) if safe is None else \
        landmark_safe_bounds(safe[0], safe[1], structure, eps, safe[2], round_margin=round_margin, tail=tail)
    b_n = float(structure.boundary_values[-1])
    return b_n + float(lo.sum()), b_n + float(hi.sum())


def plan_boundary_values(values: np.ndarray, times: np.ndarray, structures: list[ChannelStructure],
                         columns: np.ndarray, finals: np.ndarray, eps: np.ndarray,
                         lower: np.ndarray, upper: np.ndarray,
                         safe: np.ndarray | None = None, params: SMSRParams | None = None,
                         round_margin: float = 0.0, tails: list[Tail | None] | None = None,
                         cache: dict | None = None) -> tuple[list[np.ndarray], np.ndarray, list[int]]:
    """New boundary values of the chosen channels (Eq. 7 with tau = T).

    Parameters
    ----------
    values : ndarray, shape (F, C)
    times : ndarray, shape (F,)
    structures : list of ChannelStructure, length k
        SMSR of ``values[:, columns]``.
    columns : ndarray, shape (k,), int
    finals : ndarray, shape (k,)
        New final values (Eq. 6).
    eps : ndarray, shape (k,)
        Displacement threshold of each channel.
    lower, upper : ndarray, shape (k,)
        ROM of each channel, enforced on every sample of the output.
    safe : ndarray, shape (k,), bool, optional
        Channels that use :func:`landmark_safe_bounds` (structure repair).
    params : SMSRParams
        SMSR thresholds (for ``safe``).
    round_margin : float
        What the output's rounding can move a difference of two samples
        (:func:`analysis.rounding_margin`), kept from every threshold.
    tails : list of Tail or None, optional
        Per channel: its structure is the tail of a longer trajectory (stance window).
    cache : dict, optional
        Each channel's weights, step bounds and ROM rows, which depend on everything
        but ``finals``: kept here between calls with the same other arguments (MoM's
        repair rounds and balance probes plan one motion many times).

    Returns
    -------
    betas : list of ndarray
        New boundary values per channel, ``betas[i][0]`` = start, ``[-1]`` = final.
    objective : ndarray, shape (k,)
        The modelled Eq. 7 objective ``sum w delta^2`` per channel.
    failed : list of int
        Positions (into ``columns``) of channels whose final value cannot be reached
        inside the ROM and the structure bounds; their ``betas`` are the recorded ones.
    """
    k = len(columns)
    n_max = max((len(s.string) for s in structures), default=1)
    w = np.ones((k, n_max))
    lo = np.zeros((k, n_max))
    hi = np.zeros((k, n_max))
    total = np.empty(k)
    failed: list[int] = []
    parts = []
    for i, (st, c) in enumerate(zip(structures, columns)):
        n = len(st.string)
        key = (int(c), bool(safe is not None and safe[i]))
        part = cache.get(key) if cache is not None else None
        if part is None:
            tail = tails[i] if tails is not None else None
            bounds = (landmark_safe_bounds(values[:, c], times, st, float(eps[i]), params,
                                           round_margin=round_margin, tail=tail) if key[1] else
                      segment_step_bounds(st, float(eps[i]), round_margin=round_margin, tail=tail))
            part = (segment_weights(values[:, c], times, st), *bounds, _rom_rows(values[:, c], st))
            if cache is not None:
                cache[key] = part
        parts.append(part)
        w[i, :n], lo[i, :n], hi[i, :n] = part[0], part[1], part[2]
        total[i] = finals[i] - st.boundary_values[-1]
        if not (lo[i, :n].sum() - 1e-9 <= total[i] <= hi[i, :n].sum() + 1e-9):
            failed.append(i)
            total[i] = 0.0
    d = waterfill(w, lo, hi, total)
    betas, objective = [], np.empty(k)
    for i, st in enumerate(structures):
        n = len(st.string)
        di = d[i, :n]
        rows = parts[i][3]
        if i not in failed and not _rom_ok(*rows, np.concatenate([[0.0], np.cumsum(di)]),
                                           float(lower[i]), float(upper[i])):
            fixed = _qp_with_rom(w[i, :n], lo[i, :n], hi[i, :n], float(total[i]), rows,
                                 float(lower[i]), float(upper[i]), di)
            if fixed is None:
                failed.append(i)
                di = np.zeros(n)
            else:
                di = fixed
        beta = np.asarray(st.boundary_values, dtype=np.float64) + np.concatenate([[0.0], np.cumsum(di)])
        if i not in failed:
            beta[-1] = finals[i]   # exact final value, whatever the rounding of the cumsum
        betas.append(beta)
        objective[i] = float(np.sum(w[i, :n] * di * di))
    return betas, objective, failed
