"""GMP variants: "an infinite number of similar motion variants" (paper section 2.2).

A generalized motor program keeps the order of a motion's segments, their relative
timing (phasing) and relative magnitudes, and exposes overall duration and magnitude
as parameters.  :func:`vary` moves every channel's boundary points accordingly:

- ``duration_scale`` S: every boundary time ``T_i`` becomes ``T_0 + S (T_i - T_0)``; the
  variant is sampled at the original frame rate, so it has ``round(S K) + 1`` frames.
  Boundary times are snapped to that frame grid, so the variant passes exactly through
  its boundary points and re-analysis sees them at sample positions.
- ``amplitude_scale`` A: the displacement of every U and D segment is multiplied by A
  and the boundary values are re-chained from the fixed start value, so relative
  magnitudes are kept; S segments keep their own (sub-threshold) displacement, because
  "stationary" is not a magnitude: scaling an S step of 0.9 deg by 1.2 would make it a
  U (a structure change the scale did not ask for).
- ``jitter_time`` DT / ``jitter_angle`` DA: each interior boundary time moves by up to
  DT (whole frames) and each boundary value after the first by up to DA, drawn
  uniformly among the positions that keep every segment inside its
  structure-preservation bound (see :func:`_jitter_values`).

Each variant is then re-analysed by SMSR; a variant whose strings differ from the
original's on any channel is returned with ``ok=False`` and the reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ._errors import AnalysisError
from ._generalize import _backward, _steps, generalize_trajectory
from ._params import TOL, SMSRParams
from ._precision import rounding_margin
from ._smsr import (
    ChannelStructure,
    MotionStructure,
    structure_from_trajectory,
    structures_from_motion,
)

#: Margin of the jitter bounds (fraction of eps_dx): jittered points stay this far inside
#: the symbol thresholds, so a draw never lands on a threshold by float rounding.  With
#: ``decimals`` the margin is at least the writer's rounding margin (``10**-d`` on a
#: difference, :func:`analysis.rounding_margin`) plus SMSR's TOL.
JITTER_MARGIN = 1e-6


class Variant(NamedTuple):
    """One GMP variant.

    Attributes
    ----------
    values : ndarray, shape (M, C), or None
        The variant (None when it could not be built: segments collapsed in time).
    times : ndarray, shape (M,), or None
        Its time axis, s, at the original frame rate.
    ok : bool
        True when SMSR of every channel of the variant gives the original string.
    reason : str
        Why ``ok`` is False (empty otherwise).
    """

    values: np.ndarray | None
    times: np.ndarray | None
    ok: bool
    reason: str


def _positive(value: object, label: str, allow_zero: bool = False) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise AnalysisError(f"vary: {label} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        need = "zero or positive" if allow_zero else "positive"
        raise AnalysisError(f"vary: {label} must be {need} and finite, got {value!r}")
    return v


def _jitter_frames(rng: np.random.Generator, base: np.ndarray, reach: int, gap: int) -> np.ndarray:
    """Interior boundary frames moved by up to ``reach`` frames, every gap >= ``gap``.

    Drawn one after the other; the upper end of each draw leaves room for the rest of
    the chain (backward bound), so a draw is never a dead end when the base is valid.
    """
    n = base.shape[0] - 1
    out = base.copy()
    hi_chain = np.empty(n + 1, dtype=np.int64)
    hi_chain[n] = base[n]
    for i in range(n - 1, 0, -1):
        hi_chain[i] = min(base[i] + reach, hi_chain[i + 1] - gap)
    for i in range(1, n):
        lo = max(base[i] - reach, out[i - 1] + gap)
        hi = hi_chain[i]
        if lo <= hi:
            out[i] = rng.integers(lo, hi + 1)
    return out


def _jitter_values(rng: np.random.Generator, base: np.ndarray, string: str, eps: float,
                   reach: float, decimals: int | None = None) -> np.ndarray | None:
    """Boundary values after the first moved by up to ``reach``, keeping every symbol.

    Each value is drawn uniformly from ``[base_i - reach, base_i + reach]`` intersected
    with the step bound of its segment from the value just drawn and with the values
    from which the rest of the chain stays feasible.  S segments are kept rigid (their
    end moves with their start, ``dbeta = dB``): tilting a plateau by more than
    eps_slope removes the landmarks that made its ends boundary points (docs/analysis.md).
    None when no such chain exists.
    """
    n = base.shape[0] - 1
    margin = max(JITTER_MARGIN, (rounding_margin(decimals) + TOL) / eps) if eps > 0 else JITTER_MARGIN
    steps = _steps(string, eps, margin, original_values=base, s_tilt=0.0)
    boxes = np.stack([base - reach, base + reach], axis=1)
    boxes[0] = base[0]
    bwd = _backward((boxes[n, 0], boxes[n, 1]), steps, boxes)
    if not bwd[0, 0] <= base[0] <= bwd[0, 1]:
        return None
    out = base.copy()
    for i in range(1, n + 1):
        lo = max(out[i - 1] + steps[i - 1, 0], bwd[i, 0])
        hi = min(out[i - 1] + steps[i - 1, 1], bwd[i, 1])
        if lo > hi:  # only by rounding, the backward chain guarantees a value
            return None
        out[i] = rng.uniform(lo, hi)
    return out


def _channel_variant(rng: np.random.Generator, x: np.ndarray, t: np.ndarray,
                     ch: ChannelStructure, frames: np.ndarray, tout: np.ndarray, *,
                     selected: bool, scale_a: float, reach_t: int, jit_a: float, gap: int,
                     eps: float, params: SMSRParams, s_mode: str, tries: int,
                     decimals: int | None) -> tuple[np.ndarray | None, str | None]:
    """One channel of a variant: ``(column, None)``, or ``(None, why)`` when the boundary
    frames collapse.  Jittered channels are redrawn until re-analysis keeps the string
    (at most ``tries`` draws; the last one is kept)."""
    base = np.array(ch.boundary_values, dtype=np.float64)
    if selected and scale_a != 1.0:
        steps = np.diff(base)
        steps[np.frombuffer(ch.string.encode("ascii"), dtype=np.uint8) != ord("S")] *= scale_a
        base = base[0] + np.concatenate([[0.0], np.cumsum(steps)])
    random = selected and (reach_t > 0 or jit_a > 0)
    column = None
    for _attempt in range(tries if random else 1):
        f, beta = frames, base
        if selected and reach_t > 0 and np.all(np.diff(f) >= gap):
            f = _jitter_frames(rng, f, reach_t, gap)
        if selected and jit_a > 0:
            jittered = _jitter_values(rng, beta, ch.string, eps, jit_a, decimals)
            if jittered is not None:
                beta = jittered
        if np.any(np.diff(f) <= 0):
            i = int(np.flatnonzero(np.diff(f) <= 0)[0])
            return None, f"shrinks segment {i} ({ch.string[i]}) to less than one frame"
        column = generalize_trajectory(x, t, ch, tout[f], beta, s_mode=s_mode, out_times=tout)
        if decimals is not None:
            column = np.round(column, decimals)
        if not random or structure_from_trajectory(column, tout, params=params, eps_dx=eps,
                                                   name=ch.name).string == ch.string:
            break
    return column, None


@dataclass(frozen=True)
class GMPParams:
    """The settings of :func:`vary`: what a generalized motor program varies, and how.

    Attributes
    ----------
    duration_scale : float
        Overall duration factor S (> 0).
    amplitude_scale : float
        Overall magnitude factor A (> 0) of the U/D segments of the channels in
        ``channels`` (S segments keep their displacement).
    jitter_time : float
        Maximum random shift of interior boundary times, s (``channels`` only).
    jitter_angle : float
        Maximum random shift of boundary values after the first, degrees / file units
        (``channels`` only).
    n : int
        Number of variants.
    seed : int
        Seed of the random generator (variants are reproducible).
    channels : tuple of str, optional
        Channels to scale in amplitude and jitter (default: all).  The others are only
        stretched in time with the duration (e.g. the root translation).
    s_mode : {"additive", "paper"}
        Form of Eq. 1 for S segments (see :func:`generalize_trajectory`).
    tries : int
        Draws per jittered channel: a draw whose re-analysis changes the channel's string
        is rejected and redrawn, up to ``tries`` times (the bounds on boundary points are
        necessary, not sufficient: see docs/analysis.md).  The last draw is kept, and
        flagged, when none succeeds.  Duration and amplitude scaling are deterministic
        and are never retried.
    decimals : int, optional
        Round every variant to this many decimals *before* it is verified, so that what
        is verified is what a writer with that precision stores (BVH: 6).  Rounding can
        create or remove near-flat landmarks: unrounded verification is not enough.

    Raises
    ------
    AnalysisError
        A setting out of its range (named in the message).
    """

    duration_scale: float = 1.0
    amplitude_scale: float = 1.0
    jitter_time: float = 0.0
    jitter_angle: float = 0.0
    n: int = 1
    seed: int = 0
    channels: Sequence[str] | None = None
    s_mode: str = "additive"
    tries: int = 20
    decimals: int | None = None

    def __post_init__(self) -> None:
        for label, zero_ok in (("duration_scale", False), ("amplitude_scale", False),
                               ("jitter_time", True), ("jitter_angle", True)):
            object.__setattr__(self, label, _positive(getattr(self, label), label, zero_ok))
        if self.decimals is not None and (isinstance(self.decimals, bool)
                                          or not isinstance(self.decimals, (int, np.integer))):
            raise AnalysisError(f"vary: decimals must be an integer or None, got {self.decimals!r}")
        for label in ("n", "tries"):
            count = getattr(self, label)
            if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
                raise AnalysisError(f"vary: {label} must be a positive integer, got {count!r}")
        if self.channels is not None:
            object.__setattr__(self, "channels", tuple(self.channels))


def _checked(values: object, times: object, structure: MotionStructure,
             params: SMSRParams | None) -> tuple[np.ndarray, np.ndarray, SMSRParams]:
    """``(values, times, params)`` as arrays and thresholds, or an AnalysisError."""
    if not isinstance(structure, MotionStructure):
        raise AnalysisError(f"vary: structure must be a MotionStructure, got {type(structure).__name__}")
    params = structure.params if params is None else params
    if not isinstance(params, SMSRParams):
        raise AnalysisError(f"vary: params must be an SMSRParams, got {type(params).__name__}")
    vals = np.asarray(values, dtype=np.float64)
    if vals.ndim != 2 or vals.shape[1] != len(structure):
        raise AnalysisError(f"vary: values must have shape (n_frames, {len(structure)}), got {vals.shape}")
    t = np.asarray(times, dtype=np.float64)
    if t.shape != (vals.shape[0],) or t.shape[0] < 2:
        raise AnalysisError(f"vary: times must have shape ({vals.shape[0]},) with at least 2 frames")
    for ch in structure.channels:
        if ch.boundary_frames[-1] != vals.shape[0] - 1:
            raise AnalysisError(f"vary: channel {ch.name}: the structure ends at frame "
                                f"{ch.boundary_frames[-1]}, the motion has {vals.shape[0]} frames")
    return vals, t, params


def _selected_channels(structure: MotionStructure, channels: Sequence[str] | None) -> set[str]:
    selected = set(structure.names if channels is None else channels)
    unknown = sorted(selected - set(structure.names))
    if unknown:
        raise AnalysisError(f"vary: no channel {unknown[0]!r} in the structure")
    return selected


def _output_times(t: np.ndarray, gmp: GMPParams) -> tuple[np.ndarray, float]:
    """The variant's time axis (the original frame rate, ``round(S K) + 1`` frames) and dt."""
    n_frames = t.shape[0]
    dt = (t[-1] - t[0]) / (n_frames - 1)
    if gmp.duration_scale != 1.0 or gmp.jitter_time > 0:
        steps = np.diff(t)
        if np.max(np.abs(steps - dt)) > 1e-6 * dt:
            raise AnalysisError("vary: duration scaling and time jitter need a uniform time axis "
                                f"(frame intervals range {steps.min():.6g}..{steps.max():.6g} s)")
    if gmp.duration_scale == 1.0:
        return t.copy(), dt
    count = round(gmp.duration_scale * (n_frames - 1)) + 1
    return t[0] + np.arange(count, dtype=np.float64) * dt, dt


def _min_gap_frames(params: SMSRParams, dt: float) -> int:
    """Smallest frame gap that SMSR accepts as a segment (>= eps_time - TOL)."""
    gap = max(1, math.ceil((params.eps_time - TOL) / dt))
    while gap > 1 and (gap - 1) * dt >= params.eps_time - TOL:
        gap -= 1
    return gap


def _scaled_boundary_frames(structure: MotionStructure, scale_t: float, last: int
                            ) -> list[np.ndarray]:
    """Every channel's boundary frames stretched by ``scale_t``, snapped to the grid."""
    out = []
    for ch in structure.channels:
        f = np.rint(ch.boundary_frames.astype(np.float64) * scale_t).astype(np.int64)
        f[-1] = last
        out.append(f)
    return out


def _verified(new: np.ndarray, tout: np.ndarray, structure: MotionStructure, params: SMSRParams,
              eps: np.ndarray) -> Variant:
    """The variant, ``ok`` when SMSR of every channel gives the original string."""
    check = structures_from_motion(new, tout, names=list(structure.names), params=params, eps_dx=eps)
    changed = [(ch.name, ch.string, got.string)
               for ch, got in zip(structure.channels, check.channels) if got.string != ch.string]
    if not changed:
        return Variant(new, tout, True, "")
    shown = "; ".join(f"{nm}: {a} -> {b}" for nm, a, b in changed[:3])
    more = f" (and {len(changed) - 3} more)" if len(changed) > 3 else ""
    return Variant(new, tout, False, f"{len(changed)} channel(s) changed structure: {shown}{more}")


def vary(values: object, times: object, structure: MotionStructure,
         gmp: GMPParams | None = None, *, params: SMSRParams | None = None) -> list[Variant]:
    """GMP variants of a motion, each re-verified by SMSR.

    Parameters
    ----------
    values : array_like, shape (F, C)
        The motion (degrees; translations in file units).
    times : array_like, shape (F,)
        Its time axis, s; must be uniform when ``duration_scale != 1`` or ``jitter_time > 0``.
    structure : MotionStructure
        SMSR of ``values`` (per-channel ``eps_dx`` is honoured).
    gmp : GMPParams, optional
        Duration and magnitude scales, jitter, count, seed, channels (default: one
        unchanged copy).
    params : SMSRParams, optional
        Thresholds of the re-verification (default ``structure.params``).

    Returns
    -------
    list of Variant
        ``(values, times, ok, reason)`` for each variant, in order.
    """
    gmp = GMPParams() if gmp is None else gmp
    if not isinstance(gmp, GMPParams):
        raise AnalysisError(f"vary: gmp must be a GMPParams, got {type(gmp).__name__}")
    vals, t, params = _checked(values, times, structure, params)
    selected = _selected_channels(structure, gmp.channels)
    tout, dt = _output_times(t, gmp)
    gap = _min_gap_frames(params, dt)
    reach_t = math.floor(gmp.jitter_time / dt + 1e-9)
    base_frames = _scaled_boundary_frames(structure, gmp.duration_scale, tout.shape[0] - 1)
    rng = np.random.default_rng(gmp.seed)
    eps = np.array([structure.eps_dx_of(c) for c in range(len(structure))])
    out: list[Variant] = []
    for _ in range(gmp.n):
        new = np.empty((tout.shape[0], vals.shape[1]))
        failed = None
        for c, ch in enumerate(structure.channels):
            column, failed = _channel_variant(
                rng, vals[:, c], t, ch, base_frames[c], tout, selected=ch.name in selected,
                scale_a=gmp.amplitude_scale, reach_t=reach_t, jit_a=gmp.jitter_angle, gap=gap,
                eps=float(eps[c]), params=params, s_mode=gmp.s_mode, tries=gmp.tries,
                decimals=gmp.decimals)
            if failed is not None:
                failed = f"channel {ch.name}: duration scale {gmp.duration_scale:g} {failed}"
                break
            new[:, c] = column
        out.append(Variant(None, None, False, failed) if failed is not None
                   else _verified(new, tout, structure, params, eps))
    return out
