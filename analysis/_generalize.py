"""Motion generalization by local proportional scaling (docs/analysis.md, the paper's Eq. 1).

A channel's segment boundary points ``(T_i, B_i)`` move to new places ``(tau_i, beta_i)``;
each segment of the original is shifted and rescaled, in time and in value, to fit them.
The structure-preservation bounds (a U segment still rises by at least ``eps_dx``, ...)
are checked by :func:`check_boundary_points` and turned into intervals for an optimiser
by :func:`reachable_final_interval` and :func:`boundary_value_bounds` (used by MoM).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from ._errors import AnalysisError
from ._params import DEFAULT_PARAMS, TOL, SMSRParams
from ._smsr import SYMBOLS, ChannelStructure, MotionStructure, validate_trajectory

#: Safety margin of the bounds handed to optimisers, as a fraction of ``eps_dx``: a U/D
#: step must be at least ``eps_dx * (1 + SAFETY_MARGIN)`` and an S step at most
#: ``eps_dx * (1 - SAFETY_MARGIN)``.  0.001 deg at the default threshold: far below
#: what a performer perceives, far above float rounding and the constraint tolerance of
#: SLSQP/trust-constr (~1e-8), so an optimum on the bound still re-analyses to the same
#: symbol instead of falling on the wrong side of SMSR's ``>= eps_dx - TOL`` test.
SAFETY_MARGIN = 1e-3

S_MODES = ("additive", "paper")


# ---------------------------------------------------------------- helpers

def _check_string(string: object) -> str:
    if not isinstance(string, str) or not string or not set(string) <= SYMBOLS:
        raise AnalysisError(f"structure string must be a non-empty string of U/D/S, got {string!r}")
    return string


def _eps_of(eps_dx: object, params: SMSRParams, where: str) -> float:
    if not isinstance(params, SMSRParams):
        raise AnalysisError(f"params must be an SMSRParams, got {type(params).__name__}")
    value = params.eps_dx if eps_dx is None else eps_dx
    try:
        eps = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise AnalysisError(f"{where}: eps_dx must be a number, got {value!r}") from None
    if not (math.isfinite(eps) and eps > 0):
        raise AnalysisError(f"{where}: eps_dx must be positive and finite, got {value!r}")
    return eps


def _points(new_times: object, new_values: object, n_points: int, where: str,
            ) -> tuple[np.ndarray, np.ndarray]:
    tau = np.asarray(new_times, dtype=np.float64)
    beta = np.asarray(new_values, dtype=np.float64)
    for label, arr in (("new_times", tau), ("new_values", beta)):
        if arr.shape != (n_points,):
            raise AnalysisError(f"{where}: {label} must have shape ({n_points},) (one per "
                                f"boundary point), got {arr.shape}")
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise AnalysisError(f"{where}: {label}[{bad[0]}] is {float(arr[bad[0]])!r} (must be finite)")
    bad = np.flatnonzero(np.diff(tau) <= 0)
    if bad.size:
        i = int(bad[0])
        raise AnalysisError(f"{where}: new_times must be strictly increasing; point {i + 1} "
                            f"({float(tau[i + 1])!r} s) is not after point {i} ({float(tau[i])!r} s)")
    return tau, beta


def _bounds(lower: object, upper: object, where: str) -> tuple[float, float]:
    lo, hi = float(lower), float(upper)  # type: ignore[arg-type]
    if math.isnan(lo) or math.isnan(hi) or lo > hi:
        raise AnalysisError(f"{where}: range of motion [{lower}, {upper}] is empty or NaN")
    return lo, hi


def _steps(string: str, eps: float, margin: float, original_values: object = None,
           s_tilt: float = 0.0) -> np.ndarray:
    """Allowed value change of each segment, shape (n, 2): U [e+m, inf), D, S [-(e-m), e-m].

    With ``original_values`` (the B_i), an S step is further held within ``s_tilt`` of the
    original step ``B_{i+1} - B_i`` (see :func:`reachable_final_interval`).
    """
    up, s = eps * (1.0 + margin), eps * (1.0 - margin)
    table = {"U": (up, math.inf), "D": (-math.inf, -up), "S": (-s, s)}
    out = np.array([table[c] for c in string], dtype=np.float64)
    if original_values is not None:
        B = np.asarray(original_values, dtype=np.float64)
        if B.shape != (len(string) + 1,) or not np.all(np.isfinite(B)):
            raise AnalysisError(f"original_values must be {len(string) + 1} finite numbers "
                                f"(the boundary values of string {string!r}), got shape {B.shape}")
        tilt = float(s_tilt)
        if not (math.isfinite(tilt) and tilt >= 0):
            raise AnalysisError(f"s_tilt must be zero or positive, got {s_tilt!r}")
        dB = np.diff(B)
        for i, c in enumerate(string):
            if c == "S":
                out[i, 0] = max(out[i, 0], dB[i] - tilt)
                out[i, 1] = min(out[i, 1], dB[i] + tilt)
                if out[i, 0] > out[i, 1]:  # original step outside the margin: keep it exactly
                    out[i] = dB[i]
    return out


def _forward(start: tuple[float, float], steps: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Reachable interval of each boundary value from the start, shape (n+1, 2).

    The reachable set after a segment is the Minkowski sum of an interval with the
    segment's step interval, cut by the box: still an interval, so chaining is exact.
    Empty intervals come out with lo > hi.
    """
    n = steps.shape[0]
    out = np.empty((n + 1, 2))
    out[0] = max(start[0], boxes[0, 0]), min(start[1], boxes[0, 1])
    for i in range(n):
        out[i + 1, 0] = max(out[i, 0] + steps[i, 0], boxes[i + 1, 0])
        out[i + 1, 1] = min(out[i, 1] + steps[i, 1], boxes[i + 1, 1])
    return out


def _backward(final: tuple[float, float], steps: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Values of each boundary from which the final interval can still be reached."""
    n = steps.shape[0]
    out = np.empty((n + 1, 2))
    out[n] = max(final[0], boxes[n, 0]), min(final[1], boxes[n, 1])
    for i in range(n - 1, -1, -1):
        out[i, 0] = max(out[i + 1, 0] - steps[i, 1], boxes[i, 0])
        out[i, 1] = min(out[i + 1, 1] - steps[i, 0], boxes[i, 1])
    return out


def _describe_empty(string: str, chain: np.ndarray, start: float, lower: float, upper: float,
                    eps: float) -> str:
    i = int(np.flatnonzero(chain[:, 0] > chain[:, 1])[0])
    if i == 0:
        return f"start value {start:g} lies outside the range of motion [{lower:g}, {upper:g}]"
    sym = string[i - 1]
    need = {"U": f"rise by at least {eps:g}", "D": f"fall by at least {eps:g}",
            "S": f"stay within +-{eps:g}"}[sym]
    return (f"segment {i - 1} ({sym}) cannot {need} inside the range of motion "
            f"[{lower:g}, {upper:g}] (string {string!r} from start value {start:g})")


# ---------------------------------------------------------------- bounds

def check_boundary_points(string: str, new_times: object, new_values: object, *,
                          params: SMSRParams = DEFAULT_PARAMS, eps_dx: object = None) -> list[str]:
    """Check new boundary points against the structure-preservation bounds.

    Parameters
    ----------
    string : str
        The channel's structure string, ``n`` symbols.
    new_times, new_values : array_like, shape (n+1,)
        Proposed boundary points (s, degrees / file units).
    params : SMSRParams
    eps_dx : float, optional
        The channel's displacement threshold (default ``params.eps_dx``).

    Returns
    -------
    list of str
        One message per violated bound; empty when valid.  The bounds are SMSR's own
        comparisons (``dbeta >= eps_dx - TOL`` for U, ``<= -eps_dx + TOL`` for D, strictly
        between for S, ``dtau >= eps_time - TOL``), so a point set that passes gives the
        intended pre-merge symbols at these points.  Re-running SMSR on the variant
        remains the check that counts (docs/analysis.md).
    """
    string = _check_string(string)
    eps = _eps_of(eps_dx, params, "check_boundary_points")
    tau = np.asarray(new_times, dtype=np.float64)
    beta = np.asarray(new_values, dtype=np.float64)
    n = len(string)
    problems: list[str] = []
    for label, arr in (("new_times", tau), ("new_values", beta)):
        if arr.shape != (n + 1,):
            problems.append(f"{label} must have {n + 1} entries for string {string!r}, got shape {arr.shape}")
        elif not np.all(np.isfinite(arr)):
            problems.append(f"{label} must be finite")
    if problems:
        return problems
    for i, sym in enumerate(string):
        dt = tau[i + 1] - tau[i]
        if not dt >= params.eps_time - TOL:
            problems.append(f"segment {i} ({sym}): duration {dt:.6g} s is shorter than "
                            f"eps_time {params.eps_time:.6g} s")
        db = beta[i + 1] - beta[i]
        if sym == "U" and not db >= eps - TOL:
            problems.append(f"segment {i} (U): rises by {db:.6g}, needs at least {eps:.6g}")
        elif sym == "D" and not db <= -eps + TOL:
            problems.append(f"segment {i} (D): falls by {-db:.6g}, needs at least {eps:.6g}")
        elif sym == "S" and not (-eps + TOL < db < eps - TOL):
            problems.append(f"segment {i} (S): changes by {db:.6g}, must stay below {eps:.6g} "
                            "in magnitude")
    return problems


def reachable_final_interval(string: str, start_value: float, *,
                             params: SMSRParams = DEFAULT_PARAMS, eps_dx: object = None,
                             lower: float = -math.inf, upper: float = math.inf,
                             original_values: object = None, s_tilt: float = 0.0,
                             ) -> tuple[float, float]:
    """Interval of final values a structure-preserving variant can reach (MoM's Eq. 6).

    The start value is fixed; each segment's step bound (U: ``>= eps_dx``, D:
    ``<= -eps_dx``, S: ``|step| < eps_dx``) is chained from it, and every boundary value
    is clipped to the range of motion ``[lower, upper]``.

    Parameters
    ----------
    string : str
        The channel's structure string.
    start_value : float
        The fixed first boundary value ``x(0)``.
    params : SMSRParams
    eps_dx : float, optional
        Channel threshold (default ``params.eps_dx``).
    lower, upper : float
        Range of motion of the channel.
    original_values : array_like, shape (n+1,), optional
        The original boundary values ``B_i``.  When given, every S segment's step is
        also held within ``s_tilt`` of its original step ("rigid S"): the additive (docs/analysis.md)
        form adds a ramp of slope ``(dbeta - dB) / dtau`` to an S segment, and a ramp
        steeper than ``eps_slope`` (0.008 deg over 0.5 s) removes the flat landmarks of
        a plateau, so the boundary point next to it can vanish on re-analysis.  On
        synthetic data this cuts the structure-change rate from ~30 % to ~2 %
        (docs/analysis.md).
    s_tilt : float
        Allowed deviation of an S step from the original with ``original_values``.

    Returns
    -------
    (lo, hi) : tuple of float
        A closed interval (``hi`` may be ``inf`` without an upper limit).  It lies inside
        the open S bound by :data:`SAFETY_MARGIN` (relative to ``eps_dx``), and U/D steps
        are at least ``eps_dx * (1 + SAFETY_MARGIN)``, so a solver's small constraint
        violations do not flip a symbol.  Boundary values are bounded by the ROM; samples
        between them are not (MoM checks those on the output).

    Raises
    ------
    AnalysisError
        No final value is reachable (the message names the segment that cannot fit).
    """
    string = _check_string(string)
    eps = _eps_of(eps_dx, params, "reachable_final_interval")
    lo, hi = _bounds(lower, upper, "reachable_final_interval")
    start = float(start_value)
    if not math.isfinite(start):
        raise AnalysisError(f"reachable_final_interval: start value must be finite, got {start_value!r}")
    n = len(string)
    boxes = np.tile([lo, hi], (n + 1, 1)).astype(np.float64)
    fwd = _forward((start, start), _steps(string, eps, SAFETY_MARGIN, original_values, s_tilt),
                   boxes)
    if np.any(fwd[:, 0] > fwd[:, 1]):
        raise AnalysisError("no structure-preserving final value: "
                            + _describe_empty(string, fwd, start, lo, hi, eps))
    return float(fwd[n, 0]), float(fwd[n, 1])


def boundary_value_bounds(string: str, start_value: float, final_value: float, *,
                          params: SMSRParams = DEFAULT_PARAMS, eps_dx: object = None,
                          lower: float = -math.inf, upper: float = math.inf,
                          original_values: object = None, s_tilt: float = 0.0) -> np.ndarray:
    """Interval of each boundary value consistent with fixed start and final values.

    Forward chaining from the start and backward chaining from the final value, both
    with the step bounds of :func:`reachable_final_interval` (same safety margin) and
    clipped to the ROM, intersected.  Because the constraints form a chain, a value
    inside its interval can always be completed to a valid set of boundary points; the
    optimiser must still keep each *pair* of neighbours inside its segment's step bound.

    Parameters
    ----------
    string : str
    start_value, final_value : float
    params, eps_dx, lower, upper, original_values, s_tilt
        As in :func:`reachable_final_interval`.

    Returns
    -------
    ndarray, shape (n+1, 2)
        ``[lo, hi]`` of every boundary value; rows 0 and n are the fixed values.

    Raises
    ------
    AnalysisError
        The final value is not reachable from the start value.
    """
    string = _check_string(string)
    eps = _eps_of(eps_dx, params, "boundary_value_bounds")
    lo, hi = _bounds(lower, upper, "boundary_value_bounds")
    start, final = float(start_value), float(final_value)
    if not (math.isfinite(start) and math.isfinite(final)):
        raise AnalysisError("boundary_value_bounds: start and final values must be finite")
    n = len(string)
    boxes = np.tile([lo, hi], (n + 1, 1)).astype(np.float64)
    steps = _steps(string, eps, SAFETY_MARGIN, original_values, s_tilt)
    fwd = _forward((start, start), steps, boxes)
    if np.any(fwd[:, 0] > fwd[:, 1]):
        raise AnalysisError("no structure-preserving boundary values: "
                            + _describe_empty(string, fwd, start, lo, hi, eps))
    out = np.empty((n + 1, 2))
    bwd = _backward((final, final), steps, boxes)
    out[:, 0] = np.maximum(fwd[:, 0], bwd[:, 0])
    out[:, 1] = np.minimum(fwd[:, 1], bwd[:, 1])
    if np.any(out[:, 0] > out[:, 1]):
        flo, fhi = fwd[n]
        raise AnalysisError(f"final value {final:g} is not reachable with string {string!r} "
                            f"from start value {start:g}: reachable final values are "
                            f"[{flo:g}, {fhi:g}]")
    return out


def boundary_time_bounds(string: str, start_time: float, final_time: float, *,
                         params: SMSRParams = DEFAULT_PARAMS) -> np.ndarray:
    """Interval of each boundary time with fixed end times, every segment >= eps_time.

    Returns
    -------
    ndarray, shape (n+1, 2)
        Boundary ``i`` lies in ``[start + i * eps_time, final - (n - i) * eps_time]``.

    Raises
    ------
    AnalysisError
        The span is shorter than ``n * eps_time`` (only a one-segment string may be).
    """
    string = _check_string(string)
    n = len(string)
    t0, t1 = float(start_time), float(final_time)
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise AnalysisError(f"boundary_time_bounds: need start < final, got {start_time!r}, {final_time!r}")
    e = params.eps_time
    i = np.arange(n + 1, dtype=np.float64)
    out = np.stack([t0 + i * e, t1 - (n - i) * e], axis=1)
    out[0] = t0
    out[n] = t1
    if n > 1 and t1 - t0 < n * e - TOL:
        raise AnalysisError(f"a span of {t1 - t0:.6g} s cannot hold {n} segments of at least "
                            f"{e:.6g} s (string {string!r})")
    return out


# ---------------------------------------------------------------- Eq. 1

def variant_times(times: object, new_start: float, new_end: float) -> np.ndarray:
    """Time axis of a variant spanning ``[new_start, new_end]`` at the original frame rate.

    When the span equals the original's, the original axis (even a non-uniform one) is
    returned; otherwise ``new_start + k * dt`` for ``k = 0..round(span / dt)``, with
    ``dt`` the mean original frame interval (the last sample may fall up to ``dt / 2``
    short of or past ``new_end``; the variant holds its end value there).
    """
    t = np.asarray(times, dtype=np.float64)
    if t[0] == new_start and t[-1] == new_end:
        return t.copy()
    dt = (t[-1] - t[0]) / (t.shape[0] - 1)
    count = round((new_end - new_start) / dt)
    return new_start + np.arange(count + 1, dtype=np.float64) * dt


def generalize_trajectory(x: object, times: object, structure: ChannelStructure,
                          new_times: object, new_values: object, *, s_mode: str = "additive",
                          out_times: object = None) -> np.ndarray:
    """Deform one channel so that its boundary points move to new places (Eq. 1).

    Parameters
    ----------
    x : array_like, shape (K+1,)
        The original channel.
    times : array_like, shape (K+1,)
        Its time axis, s (the one ``structure`` was computed on).
    structure : ChannelStructure
        SMSR result of ``x`` (boundary points ``(T_i, B_i)``, ``n+1`` of them).
    new_times, new_values : array_like, shape (n+1,)
        New boundary points ``(tau_i, beta_i)``; times strictly increasing.
    s_mode : {"additive", "paper"}
        ``"additive"`` (default): S segments use the additive form (docs/analysis.md) (shift plus a linear
        ramp, no amplification of wiggles); U/D segments use the paper's ratio.
        ``"paper"``: the paper's form for every segment (``beta_i`` when ``B_{i+1} == B_i``).
    out_times : array_like, shape (M,), optional
        Where to sample the variant.  Default :func:`variant_times` (the original axis
        when the span is unchanged).  Times outside ``[tau_1, tau_I]`` hold the end values.

    Returns
    -------
    ndarray, shape (M,)
        The variant.  It passes exactly through every ``(tau_i, beta_i)`` that lies on the
        output axis; ``x(s)`` between samples is linear interpolation (docs/analysis.md).
    """
    xa, t, T, B = _checked_channel(x, times, structure, s_mode)
    where = f"channel {structure.name}"
    tau, beta = _points(new_times, new_values, T.shape[0], where)
    tout = _out_axis(t, tau, out_times, where)
    return _ChannelVariant(xa, t, T, B, structure.string, tau, tout, s_mode)(beta)


def _checked_channel(x: object, times: object, structure: ChannelStructure, s_mode: str,
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`generalize_trajectory`'s checks of its channel: samples, times, boundary points."""
    if not isinstance(structure, ChannelStructure):
        raise AnalysisError(f"structure must be a ChannelStructure, got {type(structure).__name__}")
    name = structure.name
    where = f"channel {name}"
    if s_mode not in S_MODES:
        raise AnalysisError(f"{where}: s_mode must be one of {S_MODES}, got {s_mode!r}")
    xa, t = validate_trajectory(x, times, name=name)
    T = np.asarray(structure.boundary_times, dtype=np.float64)
    B = np.asarray(structure.boundary_values, dtype=np.float64)
    frames = structure.boundary_frames
    if frames[-1] >= xa.shape[0] or T[0] < t[0] or T[-1] > t[-1]:
        raise AnalysisError(f"{where}: structure does not belong to this trajectory "
                            f"(boundary frames up to {frames[-1]}, {xa.shape[0]} samples)")
    return xa, t, T, B


def _out_axis(t: np.ndarray, tau: np.ndarray, out_times: object, where: str) -> np.ndarray:
    if out_times is None:
        return variant_times(t, tau[0], tau[-1])
    tout = np.asarray(out_times, dtype=np.float64)
    if tout.ndim != 1 or not np.all(np.isfinite(tout)):
        raise AnalysisError(f"{where}: out_times must be a finite 1-D array")
    return tout


def _channel_variant(x: np.ndarray, times: np.ndarray, structure: ChannelStructure, new_times: object,
                     s_mode: str, out_times: np.ndarray) -> _ChannelVariant:
    """The checks and the value-independent part of :func:`generalize_trajectory`."""
    xa, t, T, B = _checked_channel(x, times, structure, s_mode)
    where = f"channel {structure.name}"
    tau, _ = _points(new_times, new_times, T.shape[0], where)  # the times' own checks
    return _ChannelVariant(xa, t, T, B, structure.string, tau, _out_axis(t, tau, out_times, where), s_mode)


class _ChannelVariant:
    """Eq. 1 for one channel with its new boundary *times* fixed: everything that does not
    depend on the new boundary values, computed once; calling it with the values gives
    :func:`generalize_trajectory`'s output (the same operations on the same numbers)."""

    def __init__(self, xa: np.ndarray, t: np.ndarray, T: np.ndarray, B: np.ndarray, string: str,
                 tau: np.ndarray, tout: np.ndarray, s_mode: str) -> None:
        self.xa, self.B = xa, B
        # Identity (with the values unchanged too): the samples themselves, not a
        # re-evaluation that differs by rounding (1e-14 on a plateau is enough to create a
        # spurious extreme).
        self.same_axes = tout.shape == t.shape and np.array_equal(tout, t) and np.array_equal(tau, T)
        n = T.shape[0] - 1
        tc = np.clip(tout, tau[0], tau[-1])
        seg = np.clip(np.searchsorted(tau, tc, side="right") - 1, 0, n - 1)
        T0, T1, t0, t1 = T[seg], T[seg + 1], tau[seg], tau[seg + 1]
        B0, B1 = B[seg], B[seg + 1]
        self.seg, self.seg1 = seg, seg + 1
        self.frac = (tc - t0) / (t1 - t0)
        s = np.clip(T0 + (T1 - T0) * self.frac, T0, T1)
        xs = np.interp(s, t, xa)
        self.dB = B1 - B0
        self.nonzero = self.dB != 0
        self.den = np.where(self.nonzero, self.dB, 1.0)
        self.xs_b0 = xs - B0
        self.is_s = (np.frombuffer(string.encode("ascii"), dtype=np.uint8)[seg] == ord("S")
                     if s_mode == "additive" else None)
        # exact pass-through at the new boundary times (rounding of s would leave ~1e-13)
        hit = np.searchsorted(tau, tout)
        self.on = (hit <= n) & (tau[np.minimum(hit, n)] == tout)
        self.hit_on = hit[self.on]

    def __call__(self, beta: np.ndarray) -> np.ndarray:
        if self.same_axes and np.array_equal(beta, self.B):
            return self.xa.copy()
        b0, b1 = beta[self.seg], beta[self.seg1]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio_form = np.where(self.nonzero, b0 + (b1 - b0) / self.den * self.xs_b0, b0)
        if self.is_s is not None:
            additive = self.xs_b0 + b0 + ((b1 - b0) - self.dB) * self.frac
            out = np.where(self.is_s, additive, ratio_form)
        else:
            out = ratio_form
        out[self.on] = beta[self.hit_on]
        return out


def generalize_motion(values: object, times: object, structure: MotionStructure,
                      new_points: Mapping[str, tuple[Sequence[float], Sequence[float]]], *,
                      s_mode: str = "additive", out_times: object = None) -> np.ndarray:
    """Eq. 1 for a whole motion: move the boundary points of some channels.

    Parameters
    ----------
    values : array_like, shape (F, C)
    times : array_like, shape (F,)
    structure : MotionStructure
        SMSR result of ``values`` (C channels, in column order).
    new_points : dict
        ``{channel name: (new_times (n+1,), new_values (n+1,))}``.  All given channels
        must share the first and last new time (the variant's span).
    s_mode : {"additive", "paper"}
    out_times : array_like, optional
        Output time axis (default :func:`variant_times` of the common span).

    Returns
    -------
    ndarray, shape (M, C)
        Channels not in ``new_points`` are unchanged when the span is unchanged; when the
        span changes they are stretched uniformly in time (values unchanged), so every
        column shares the output axis.
    """
    names = {k: p[0] for k, p in new_points.items()}
    return MotionGeneralizer(values, times, structure, names, s_mode=s_mode, out_times=out_times)(
        {k: p[1] for k, p in new_points.items()})


class MotionGeneralizer:
    """:func:`generalize_motion` for one motion, structure and set of new boundary *times*,
    called with one set of new boundary values after another.

    Everything that does not depend on the values (the checks, each sample's segment and
    its place in it, the original resampled there) is computed once; each call does the
    rest, the same operations on the same numbers as :func:`generalize_motion`, so its
    output is bit for bit the same.  MoM's repair rounds plan one motion many times with
    the boundary times fixed (``tau = T``).

    Parameters
    ----------
    values, times, structure, s_mode, out_times
        As for :func:`generalize_motion`.
    new_times : dict
        ``{channel name: new boundary times (n+1,)}``: the channels to move.

    Calling it with ``{channel name: new boundary values (n+1,)}`` (the same channels)
    returns the variant, shape (M, C).
    """

    def __init__(self, values: object, times: object, structure: MotionStructure,
                 new_times: Mapping[str, Sequence[float]], *, s_mode: str = "additive",
                 out_times: object = None) -> None:
        if not isinstance(structure, MotionStructure):
            raise AnalysisError(f"structure must be a MotionStructure, got {type(structure).__name__}")
        vals = np.asarray(values, dtype=np.float64)
        if vals.ndim != 2 or vals.shape[1] != len(structure):
            raise AnalysisError(f"values must have shape (n_frames, {len(structure)}), got {vals.shape}")
        t = np.asarray(times, dtype=np.float64)
        if t.shape != (vals.shape[0],):
            raise AnalysisError(f"times must have shape ({vals.shape[0]},), got {t.shape}")
        unknown = [k for k in new_times if k not in structure]
        if unknown:
            raise AnalysisError(f"new_points names channels not in the structure: {unknown[:5]}")
        spans = {(float(np.asarray(nt, dtype=np.float64)[0]), float(np.asarray(nt, dtype=np.float64)[-1]))
                 for nt in new_times.values()}
        if len(spans) > 1:
            raise AnalysisError(f"new_points disagree on the variant's span: {sorted(spans)[:3]}")
        start, end = spans.pop() if spans else (float(t[0]), float(t[-1]))
        tout = variant_times(t, start, end) if out_times is None else np.asarray(out_times, dtype=np.float64)
        self.names = set(new_times)
        # the channels left alone, as generalize_motion leaves them
        self._base = np.empty((tout.shape[0], vals.shape[1]))
        self._moved: list[tuple[int, str, object, _ChannelVariant]] = []
        for c, ch in enumerate(structure.channels):
            if ch.name in new_times:
                self._moved.append((c, ch.name, new_times[ch.name],
                                    _channel_variant(vals[:, c], t, ch, new_times[ch.name], s_mode, tout)))
            elif tout.shape == t.shape and np.array_equal(tout, t):
                self._base[:, c] = vals[:, c]
            else:
                s = t[0] + (np.clip(tout, start, end) - start) * (t[-1] - t[0]) / (end - start)
                self._base[:, c] = np.interp(s, t, vals[:, c])

    def __call__(self, new_values: Mapping[str, Sequence[float]]) -> np.ndarray:
        if set(new_values) != self.names:
            raise AnalysisError(f"new values must name the channels given with the new times, "
                                f"got {sorted(set(new_values) ^ self.names)[:5]} too many or missing")
        out = self._base.copy()
        for c, name, nt, variant in self._moved:
            _, beta = _points(nt, new_values[name], variant.B.shape[0], f"channel {name}")
            out[:, c] = variant(beta)
        return out
