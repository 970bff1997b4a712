"""Blend + MoM: the motion variability analyzer in memory-based simulation.

``simulate --blend K`` (and ``validate``): from the sample MoM adapts (the base, the
first feasible candidate of the ranking) take the K nearest samples, the base
included, whose strings equal the base's on every channel MoM constrains; fit each
boundary point (value and phase) as a locally weighted linear function of the
task-frame target (:mod:`analysis._variability`); move the base's boundary points to
the prediction for the new target by Eq. 1 (:func:`analysis.generalize_trajectory`);
then run MoM on that motion so the target is met exactly.  Fewer than K samples
sharing the structure, or MoM refusing the blended motion, fall back to the base's
plain MoM result, and the report says which and why.  docs/simulate.md has the
decisions (kernel, bandwidth, span, guard of the structure).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from analysis import (
    DEFAULT_PARAMS,
    AnalysisError,
    QueryError,
    RetargetError,
    SMSRParams,
    generalize_trajectory,
    structure_from_trajectory,
    structures_from_motion,
)
from analysis._variability import (
    boundary_vector,
    kernel_weights,
    local_linear_fit,
    split_boundary_vector,
    stack_channels,
)

from ..ingest._analyse import changed_strings
from ..library._angles import file_channels_only, stored_angles
from ._retrieval import Candidate, EffectorIndex, rank

#: A target is 3 numbers: K = 4 samples determine a linear function of it (the default).
DEFAULT_BLEND_K = 4
#: Fractions of the predicted change tried on a channel whose blended trajectory would
#: change its string or leave the range of motion (0 = the base's own trajectory).
_SHRINK = (1.0, 0.5, 0.25, 0.125, 0.0)
#: Which samples a channel is fitted from: those sharing every constrained channel's
#: string, or those sharing that channel's.
SCOPES = ("motion", "channel")
#: What the motion scope does when fewer than K samples share the structure: blend the
#: final posture only (:func:`posture_values`) or return plain nearest-sample MoM.
FALLBACKS = ("posture", "mom")
#: ROM excess that counts as none (degrees; as in MoM's verification).
_ROM_TOL_DEG = 1e-6


@dataclass(frozen=True, eq=False)
class Blend:
    """What blend + MoM did for one target (``"blend"`` in the simulate report).

    Attributes
    ----------
    k : int
        Samples asked for.
    used : bool
        The result is blend + MoM (False: the plain MoM result of the base, see ``reason``).
    reason : str
        Why the blend was not used ("" when it was).
    channels : tuple of str
        The channels whose strings the samples share (MoM's constrained channels).
    samples : list of dict
        ``id`` (motion id), ``name``, ``distance_m``, ``weight``, ``final_task_m`` and the
        fit's residuals at that sample.
    """

    k: int
    used: bool
    reason: str
    channels: tuple[str, ...]
    samples: list[dict] = field(default_factory=list)
    bandwidth_m: float | None = None
    fit_rank: int | None = None
    residuals: dict = field(default_factory=dict)
    shrunk: dict = field(default_factory=dict)
    scanned: int = 0
    channels_blended: tuple[str, ...] = ()
    scope: str = "motion"
    #: What was blended: "boundary points" (every constrained channel's, Eq. 1), "final
    #: posture" (the last boundary value of each, the fallback) or "" (nothing: plain MoM).
    level: str = ""
    motion: Any = None
    report: dict | None = None
    blended: Any = None
    #: The candidate the blend started from (``{"id", "name"}``; set by the caller).
    base: dict | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "k": self.k, "scope": self.scope, "used": self.used, "level": self.level if self.used else "",
            "base": self.base,
            "reason": self.reason,
            "channels": list(self.channels), "channels_blended": list(self.channels_blended),
            "samples": self.samples, "kernel": "gaussian exp(-d^2 / (2 h^2)), h = largest sample distance",
            "kernel_fit": ("weighted mean (local constant)" if self.level in ("final posture", "event posture")
                           else "locally weighted linear"),
            "bandwidth_m": self.bandwidth_m, "fit_rank": self.fit_rank, "residuals": self.residuals,
            "shrunk_channels": self.shrunk, "candidates_checked": self.scanned,
            "mode": (self.report or {}).get("mode") if self.used else None,
        }


def _columns(motion: Any, names: list[str]) -> list[int]:
    pos = {n: i for i, n in enumerate(motion.channel_names)}
    missing = [n for n in names if n not in pos]
    if missing:
        raise QueryError(f"{motion.name}: no channel {missing[0]!r}")
    return [pos[n] for n in names]


def _strings(motion: Any, cols: list[int], params: SMSRParams) -> Any:
    # MoM's constrained channels are rotations: their threshold is params.eps_dx
    return structures_from_motion(motion.values[:, cols], motion.times,
                                  names=[motion.channel_names[c] for c in cols], params=params)


def _stored_sharing(lib: Any, strings: dict[str, str], params: SMSRParams) -> np.ndarray | None:
    """Ids whose stored strings equal ``strings`` on the channels stored in the file's
    channels everywhere (None when the library's parameters differ, or no such channel)."""
    try:
        pid, lib_params = lib.current_param_set()
    except (AttributeError, AnalysisError):
        return None
    if lib_params != params:
        return None  # stored strings were computed with other thresholds
    strings = {n: strings[n] for n in file_channels_only(lib, list(strings))}
    if not strings:
        return None
    names, strs = list(strings), list(strings.values())
    rows = lib.con.execute(
        "WITH ref AS (SELECT unnest(?::VARCHAR[]) AS name, unnest(?::VARCHAR[]) AS string) "
        "SELECT s.motion_id FROM structures s JOIN channel_names cn ON cn.id = s.name_id "
        "JOIN strings st ON st.id = s.string_id JOIN ref ON ref.name = cn.name AND ref.string = st.string "
        "WHERE s.param_set_id = ? GROUP BY s.motion_id HAVING count(DISTINCT cn.name) = ? "
        "ORDER BY s.motion_id", [names, strs, pid, len(names)]).fetchall()
    return np.asarray([r[0] for r in rows], dtype=np.int64)


def sharing_samples(lib: Any, index: EffectorIndex, base: Candidate, base_motion: Any, channels: list[str],
                    target: np.ndarray, k: int, *, allowed: np.ndarray | None = None,
                    exclude: list[int] | tuple = (), params: SMSRParams = DEFAULT_PARAMS,
                    ) -> tuple[list[tuple[Candidate, Any, Any]], int]:
    """The base and the nearest other samples with its strings on ``channels``, up to ``k``.

    Candidates come from the ranking (same effector, ``allowed``, not ``exclude``), by
    target distance; the stored strings pre-select them when the library was analysed
    with MoM's parameters, and every selected sample's strings are recomputed from its
    frames (the check that counts).

    Returns
    -------
    samples : list of (Candidate, Motion, MotionStructure of ``channels``)
        The base first.
    checked : int
        Candidates whose strings were recomputed.
    """
    base_struct = _strings(base_motion, _columns(base_motion, channels), params)
    want = {ch.name: ch.string for ch in base_struct.channels}
    pool = _stored_sharing(lib, want, params)
    if pool is not None and allowed is not None:
        pool = np.intersect1d(pool, np.asarray(allowed, dtype=np.int64))
    elif pool is None:
        pool = allowed

    def same_structure(motion: Any) -> Any:
        try:
            st = _strings(motion, _columns(motion, channels), params)
        except QueryError:
            return None  # another skeleton: not the same structure
        return st if all(ch.string == want[ch.name] for ch in st.channels) else None

    found, checked = _nearest_accepted(lib, index, base, target, k - 1, pool, exclude, same_structure)
    return [(base, base_motion, base_struct)] + found, checked


def _nearest_accepted(lib: Any, index: EffectorIndex, base: Candidate, target: np.ndarray, n: int,
                      pool: np.ndarray | None, exclude: list[int] | tuple,
                      accept: Any) -> tuple[list[tuple[Any, ...]], int]:
    """Up to ``n`` candidates other than the base, nearest to ``target`` first, for which
    ``accept(motion)`` is not None: ``[(candidate, motion, accepted), ...]`` and how many
    were loaded.  The ranking is widened (x4) until ``n`` are found or it is exhausted."""
    skip = sorted({int(m) for m in exclude} | {base.motion_id})
    out: list[tuple[Any, ...]] = []
    checked, top, seen = 0, 2 * (n + 1), set()
    limit = None if pool is None else int(np.size(pool))
    while len(out) < n:
        cands = rank(index, target, effector=base.effector, allowed=pool, exclude=skip, top=top)
        for c in cands:
            if c.motion_id in seen:
                continue
            seen.add(c.motion_id)
            motion = lib.load_motion(c.motion_id)
            checked += 1
            got = accept(motion)
            if got is not None:
                out.append((c, motion, got))
                if len(out) == n:
                    break
        if len(cands) < top or (limit is not None and top >= limit):
            break
        top *= 4
    return out, checked


def _rom_ok(x: np.ndarray, lo: float, hi: float) -> bool:
    return bool(np.all(x >= lo - _ROM_TOL_DEG) and np.all(x <= hi + _ROM_TOL_DEG))


def _apply(base_motion: Any, ch: Any, c: int, base_vec: np.ndarray, pred: np.ndarray, rom: Any,
           params: SMSRParams) -> tuple[np.ndarray, float]:
    """Column ``c`` by Eq. 1 with the predicted boundary points, and the fraction of the change kept.

    The full prediction first; when the blended channel would re-analyse to another
    string or leave the base's range of motion, the change is halved (down to 1/8, then
    none: the base's own trajectory).
    """
    t = base_motion.times
    for alpha in _SHRINK[:-1]:
        vec = base_vec + alpha * (pred - base_vec)
        try:
            tau, beta = split_boundary_vector(vec, len(ch.string), float(t[0]), float(t[-1]))
            new = generalize_trajectory(base_motion.values[:, c], t, ch, tau, beta)
            again = structure_from_trajectory(new, t, params=params, name=ch.name)
        except AnalysisError:
            continue  # phases out of order or a segment shorter than eps_time
        if again.string == ch.string and _rom_ok(new, rom.lower[c], rom.upper[c]):
            return new, alpha
    return base_motion.values[:, c].copy(), 0.0


def blend_values(samples: list[tuple[Candidate, Any, Any]], target: np.ndarray, channels: list[str],
                 params: SMSRParams = DEFAULT_PARAMS) -> tuple[np.ndarray, dict[str, Any]]:
    """The base's frames with its constrained channels' boundary points moved to the fit.

    Returns
    -------
    values : ndarray, shape (F, C)
        The base motion's values, blended on ``channels``.
    info : dict
        ``weights``, ``bandwidth_m``, ``rank``, ``residuals`` (per sample and overall),
        ``shrunk`` (channel -> fraction of the predicted change kept, when < 1),
        ``predicted`` (channel -> the fit's ``(tau, beta)`` before any shrinking).
    """
    from retarget import rom_limits

    base_motion, base_struct = samples[0][1], samples[0][2]
    x = np.asarray([c.final_task_m for c, _, _ in samples], dtype=np.float64)
    d = np.sqrt(((x - target) ** 2).sum(axis=1))
    w, h = kernel_weights(d)
    vectors = []
    for _, _, st in samples:
        vectors.append([boundary_vector(ch.boundary_times, ch.boundary_values,
                                        reference_values=base_ch.boundary_values, period=360.0)
                        for ch, base_ch in zip(st.channels, base_struct.channels)])
    Y, cuts = stack_channels(vectors)
    fit = local_linear_fit(x, Y, target, w)
    cols = _columns(base_motion, channels)
    rom = rom_limits(base_motion)
    t = base_motion.times
    values = base_motion.values.copy()
    shrunk: dict[str, float] = {}
    predicted: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    is_time = np.zeros(Y.shape[1], dtype=bool)
    for ch, sl in zip(base_struct.channels, cuts):
        is_time[sl.start: sl.start + len(ch.string) - 1] = True
        base_vec, pred = Y[0, sl], fit.prediction[sl]
        c = cols[channels.index(ch.name)]
        predicted[ch.name] = split_boundary_vector(pred, len(ch.string), float(t[0]), float(t[-1]))
        new, alpha = _apply(base_motion, ch, c, base_vec, pred, rom, params)
        values[:, c] = new
        if alpha < 1.0:
            shrunk[ch.name] = alpha
    span = float(t[-1] - t[0])
    res = fit.residuals
    per = []
    for i in range(len(samples)):
        rv, rt = res[i, ~is_time], res[i, is_time] * span
        per.append({"residual_rms_deg": float(np.sqrt(np.mean(rv ** 2))) if rv.size else 0.0,
                    "residual_rms_s": float(np.sqrt(np.mean(rt ** 2))) if rt.size else 0.0})
    wn = w / w.sum()
    info = {
        "distances_m": d, "weights": w, "bandwidth_m": h, "rank": fit.rank, "shrunk": shrunk,
        "per_sample": per, "predicted": predicted, "fitted": fit.fitted, "targets": x,
        "residuals": {
            "values_wrms_deg": float(np.sqrt(wn @ np.mean(res[:, ~is_time] ** 2, axis=1))),
            "values_max_deg": float(np.abs(res[:, ~is_time]).max()),
            "times_wrms_s": float(np.sqrt(wn @ np.mean((res[:, is_time] * span) ** 2, axis=1)))
            if is_time.any() else 0.0,
            "times_max_s": float(np.abs(res[:, is_time]).max() * span) if is_time.any() else 0.0,
            "predicted_shift_rms_deg": float(np.sqrt(np.mean((fit.prediction - Y[0])[~is_time] ** 2))),
        },
    }
    return values, info


def blend_and_adapt(lib: Any, index: EffectorIndex, base: Candidate, base_motion: Any, base_report: dict,
                    target_task_m: np.ndarray, k: int, *, allowed: np.ndarray | None = None,
                    exclude: list[int] | tuple = (), mom_options: dict | None = None,
                    scope: str = "motion", fallback: str = "posture") -> Blend:
    """Blend + MoM from ``base`` (which plain MoM adapted, with ``base_report``).

    ``scope``: ``"motion"`` (the samples share every constrained channel's string) or
    ``"channel"`` (:func:`blend_per_channel`).  ``fallback`` (motion scope): when fewer
    than K samples share the structure, ``"posture"`` blends the final posture of the K
    nearest samples whatever their strings (:func:`posture_values`), ``"mom"`` returns
    plain nearest-sample MoM.  Never raises for an infeasible blend: the returned
    :class:`Blend` says why it fell back (``used`` False).
    """
    if k < 2:
        raise QueryError(f"blend needs K >= 2 samples, got {k}", params=("blend",))
    if scope not in SCOPES:
        raise QueryError(f"blend_scope must be one of {', '.join(SCOPES)}, got {scope!r}",
                         params=("blend_scope",))
    if fallback not in FALLBACKS:
        raise QueryError(f"blend_fallback must be one of {', '.join(FALLBACKS)}, got {fallback!r}",
                         params=("blend_fallback",))
    opts = dict(mom_options or {})
    params = opts.get("params", DEFAULT_PARAMS)
    channels = list(base_report.get("constrained_channels") or [])
    if not channels:
        return Blend(k, False, "MoM reported no constrained channel", (), scope=scope)
    if scope == "channel":
        values, info = blend_per_channel(lib, index, base, base_motion, channels,
                                         np.asarray(target_task_m, dtype=np.float64), k,
                                         allowed=allowed, exclude=exclude, params=params)
        common = {"samples": info.get("samples", []), "residuals": info.get("residuals", {}),
                  "shrunk": info.get("shrunk", {}), "scanned": info.get("checked", 0),
                  "channels_blended": tuple(info.get("channels_blended", ())), "scope": scope,
                  "level": "boundary points"}
        if values is None:
            why = info.get("reason") or (f"no constrained channel has {k} samples sharing its string "
                                         f"({len(channels)} channels)")
            return Blend(k, False, f"{why}: plain nearest-sample MoM", tuple(channels), **common)
        return _adapt_blended(base, base_motion, values, target_task_m, opts, k, channels, common,
                              angles=stored_angles(lib, base.motion_id))
    samples, checked = sharing_samples(lib, index, base, base_motion, channels, target_task_m, k,
                                       allowed=allowed, exclude=exclude, params=params)
    rows = [{"id": c.motion_id, "name": _name(lib, c.motion_id), "distance_m": c.distance_m,
             "final_task_m": list(c.final_task_m)} for c, _, _ in samples]
    if len(samples) < k:
        why = (f"only {len(samples)} of the {k} samples asked for share the structure "
               f"of {rows[0]['name']} on the {len(channels)} channels MoM constrains "
               f"({checked} other candidates checked)")
        if fallback == "mom":
            return Blend(k, False, f"{why}: plain nearest-sample MoM", tuple(channels), rows, scanned=checked)
        return _posture_blend(lib, index, base, base_motion, target_task_m, k, channels, opts, params,
                              allowed, exclude, why, checked)
    values, info = blend_values(samples, np.asarray(target_task_m, dtype=np.float64), channels, params)
    for r, wgt, per in zip(rows, info["weights"], info["per_sample"]):
        r.update(weight=float(wgt), **per)
    common = {"samples": rows, "bandwidth_m": info["bandwidth_m"], "fit_rank": info["rank"],
              "residuals": info["residuals"], "shrunk": info["shrunk"], "scanned": checked,
              "channels_blended": tuple(n for n in channels if info["shrunk"].get(n, 1.0) > 0),
              "level": "boundary points"}
    return _adapt_blended(base, base_motion, values, target_task_m, opts, k, channels, common,
                          angles=stored_angles(lib, base.motion_id))


def posture_samples(lib: Any, index: EffectorIndex, base: Candidate, base_motion: Any, channels: list[str],
                    target: np.ndarray, k: int, *, allowed: np.ndarray | None = None,
                    exclude: list[int] | tuple = ()) -> list[tuple[Candidate, Any]]:
    """The base and the K-1 nearest other samples that have every one of ``channels``.

    No string has to match: a final posture is comparable across structures.  Samples
    of another skeleton (a channel missing) are passed over.
    """
    found, _ = _nearest_accepted(lib, index, base, target, k - 1, allowed, exclude,
                                 lambda m: True if all(n in m.channel_names for n in channels) else None)
    return [(base, base_motion)] + [(c, m) for c, m, _ in found]


def _mean_posture(motion: Any, cols: list[int], finals: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted mean final posture: joint rotations averaged as rotations, other channels as numbers.

    A joint whose three rotation channels are all in ``cols`` is averaged as a rotation
    (the weighted chordal mean: the rotation nearest ``sum w_i R_i``) and written back in
    its own Euler sequence, on the branch nearest the base's angles.  *Decision*: the
    mean of Euler angles is the mean rotation only away from gimbal lock; near it (a
    middle angle close to 90 deg, as in files with turned rest frames) equal rotations
    have very different angles and their mean is another posture.
    """
    from retarget import matrix_from_euler
    from retarget.modification._kinbase import _nearest_euler

    pred = (w[:, None] * finals).sum(axis=0) / w.sum()
    by_joint: dict[str, list[int]] = {}
    for j, c in enumerate(cols):
        ch = motion.channels[c]
        if ch.kind == "rotation":
            by_joint.setdefault(ch.joint, []).append(j)
    ref = finals[0]
    for idx in by_joint.values():
        idx = sorted(idx, key=lambda j: cols[j])
        order = "".join(motion.channels[cols[j]].axis for j in idx)
        if len(idx) != 3 or len(set(order)) != 3:
            continue
        r = (w[:, None, None] * matrix_from_euler(finals[:, idx], order)).sum(axis=0)
        u, _, vt = np.linalg.svd(r)
        if np.linalg.det(u @ vt) < 0:
            u[:, -1] *= -1
        pred[idx] = _nearest_euler((u @ vt)[None], order, ref[idx][None])[0]
    return pred


def _posture_fit_info(w: np.ndarray, h: float, shrunk: dict[str, float], res: np.ndarray,
                      pred: np.ndarray, ref: np.ndarray) -> dict[str, Any]:
    """The report of a posture blend: its weights, bandwidth, shrunk channels and the
    residuals ``res`` (samples x channels, deg) of the predicted posture ``pred``."""
    per = np.sqrt(np.mean(res ** 2, axis=1))
    wn = w / w.sum()
    return {"weights": w, "bandwidth_m": h, "shrunk": shrunk,
            "per_sample": [{"residual_rms_deg": float(r)} for r in per],
            "residuals": {"values_wrms_deg": float(np.sqrt(wn @ per ** 2)), "values_max_deg": float(np.abs(res).max()),
                          "predicted_shift_rms_deg": float(np.sqrt(np.mean((pred - ref) ** 2)))}}


def posture_values(samples: list[tuple[Candidate, Any]], target: np.ndarray, channels: list[str],
                   params: SMSRParams = DEFAULT_PARAMS) -> tuple[np.ndarray, dict[str, Any]]:
    """The base's frames with each constrained channel's final value moved to the predicted posture.

    The fallback of the motion scope when fewer than K samples share the structure:
    only the last boundary value of each channel is predicted, as the kernel-weighted
    mean of the samples' final postures (:func:`_mean_posture`: joints as rotations,
    single channels moved by whole turns to within 180 deg of the base's), and the base's last segment is rescaled to it by Eq. 1; a channel
    whose string or range of motion that would break takes a fraction of the change
    (:func:`_apply`).  *Decision (a weighted mean, not the local linear fit)*: with K = 4
    samples a linear function of the 3-D target interpolates them exactly and
    extrapolates their posture noise; leave-one-out on the 02_06 lift cycles the mean
    of the 4 nearest final postures is 3.06 deg RMS from the hidden one, the local
    linear fit 6.74 deg and the nearest sample alone 3.95 deg (docs/simulate.md).

    Returns
    -------
    values : ndarray, shape (F, C)
    info : dict
        ``weights``, ``bandwidth_m``, ``shrunk``, ``per_sample`` residuals (RMS over the
        channels of the sample's final posture minus the prediction, deg) and
        ``residuals`` (their weighted RMS and maximum, and the RMS predicted change).
    """
    from retarget import rom_limits

    base_motion = samples[0][1]
    cols0 = _columns(base_motion, channels)
    base_struct = _strings(base_motion, cols0, params)
    x = np.asarray([c.final_task_m for c, _ in samples], dtype=np.float64)
    w, h = kernel_weights(np.sqrt(((x - target) ** 2).sum(axis=1)))
    ref = base_motion.values[-1, cols0]
    finals = np.vstack([m.values[-1, _columns(m, channels)] for _, m in samples])
    finals = ref + (finals - ref + 180.0) % 360.0 - 180.0
    pred = _mean_posture(base_motion, cols0, finals, w)
    rom = rom_limits(base_motion)
    values = base_motion.values.copy()
    shrunk: dict[str, float] = {}
    for j, (ch, c) in enumerate(zip(base_struct.channels, cols0)):
        base_vec = boundary_vector(ch.boundary_times, ch.boundary_values)
        want = base_vec.copy()
        want[-1] = pred[j]
        new, alpha = _apply(base_motion, ch, c, base_vec, want, rom, params)
        values[:, c] = new
        if alpha < 1.0:
            shrunk[ch.name] = alpha
    res = finals - pred
    info = _posture_fit_info(w, h, shrunk, res, pred, ref)
    return values, info


def event_posture_values(samples: list[tuple[Candidate, Any]], target: np.ndarray, channels: list[str],
                         params: SMSRParams = DEFAULT_PARAMS) -> tuple[np.ndarray, dict[str, Any]]:
    """:func:`posture_values` at an event: the base's posture at its peak moved to the
    kernel-weighted mean of the samples' postures at theirs.

    Each sample's posture is taken at its own event frame (``Candidate.event_frame``) and
    averaged as :func:`posture_values` averages final postures (joints as rotations).  The
    base reaches the predicted posture at its event through MoM's own Eq. 7 at an event
    (:func:`retarget.modification._event.plan_event_values`: the frames before and after
    the event keep their strings, the final posture is kept unless a structure needs it);
    a channel whose string or range of motion that would break takes a fraction of the
    change (1, 1/2, 1/4, 1/8, none), as in :func:`_apply`.
    """
    from analysis import generalize_motion
    from retarget import rom_limits
    from retarget.modification._event import event_channel_forms, plan_event_values, split_at_event
    from retarget.modification._setup import eps_per_channel

    base, base_motion = samples[0]
    e = int(base.event_frame)
    cols0 = _columns(base_motion, channels)
    x = np.asarray([c.final_task_m for c, _ in samples], dtype=np.float64)
    w, h = kernel_weights(np.sqrt(((x - target) ** 2).sum(axis=1)))
    ref = base_motion.values[e, cols0]
    events = np.vstack([m.values[int(c.event_frame), _columns(m, channels)] for c, m in samples])
    events = ref + (events - ref + 180.0) % 360.0 - 180.0
    pred = _mean_posture(base_motion, cols0, events, w)
    values, times = base_motion.values, base_motion.times
    eps = eps_per_channel(base_motion, params)
    whole = structures_from_motion(values, times, names=base_motion.channel_names, params=params, eps_dx=eps)
    planned = split_at_event(whole, values, times, cols0, e, eps)
    forms = event_channel_forms([planned[c] for c in cols0], values, times, cols0, e, "additive")
    rom = rom_limits(base_motion)
    out = values.copy()
    todo, shrunk = list(range(len(cols0))), {}
    for alpha in _SHRINK[:-1]:
        if not todo:
            break
        cols = np.array([cols0[j] for j in todo])
        betas, _, failed = plan_event_values(values, times, [planned[c] for c in cols], cols,
                                             ref[todo] + alpha * (pred[todo] - ref[todo]),
                                             [forms[j] for j in todo], eps[cols], rom.lower[cols], rom.upper[cols])
        points = {planned[c].name: (np.asarray(planned[c].boundary_times), b)
                  for i, (c, b) in enumerate(zip(cols, betas)) if i not in failed}
        new = generalize_motion(values, times, planned, points) if points else values
        left = []
        for i, j in enumerate(todo):
            c = cols0[j]
            ok = i not in failed and _rom_ok(new[:, c], rom.lower[c], rom.upper[c])
            if ok:
                kw = {"params": params, "eps_dx": float(eps[c])}
                ok = all(structure_from_trajectory(new[sl, c], times[sl], **kw).string
                         == structure_from_trajectory(values[sl, c], times[sl], **kw).string
                         for sl in (slice(None), slice(0, e + 1), slice(e, None)))
            if ok:
                out[:, c] = new[:, c]
                if alpha < 1.0:
                    shrunk[base_motion.channels[c].name] = alpha
            else:
                left.append(j)
        todo = left
    for j in todo:
        shrunk[base_motion.channels[cols0[j]].name] = 0.0
    res = events - pred
    info = _posture_fit_info(w, h, shrunk, res, pred, ref)
    return out, info


def blend_first_feasible(lib: Any, index: EffectorIndex, cands: list[Candidate], chosen: Candidate | None,
                         chosen_motion: Any, chosen_report: dict | None, target_task_m: np.ndarray, k: int, *,
                         allowed: np.ndarray | None = None, exclude: list[int] | tuple = (),
                         mom_options: dict | None = None, scope: str = "motion",
                         fallback: str = "posture") -> tuple[Blend, Candidate | None, Any]:
    """Blend + MoM from the nearest candidate it can adapt, up to the one plain MoM adapted.

    Plain MoM takes the first candidate of the ranking it can adapt (``chosen``).  A
    nearer candidate it refused may still be adapted once its boundary points or final
    posture are moved to the samples' prediction for the target (the structure bounds
    are those of the blended motion, which keeps the candidate's strings), and a nearer
    sample is the better start: so each candidate before ``chosen`` is tried first, with
    the channels MoM constrained on ``chosen``.  With ``chosen`` None (plain MoM adapted
    no candidate) every candidate is tried, blending the effector chain's channels (the
    ones MoM constrains in every mode).

    Returns
    -------
    blend : Blend
    base : Candidate or None
        The candidate the blend started from (None: no candidate, ``blend.used`` False).
    base_motion : Motion or None
    """
    from retarget.ik._ik import chain_channels

    channels = list((chosen_report or {}).get("constrained_channels") or [])
    tried = 0
    for c in cands:
        if chosen is not None and c.motion_id == chosen.motion_id:
            break
        motion = lib.load_motion(c.motion_id)
        names = channels or [motion.channel_names[i] for i in chain_channels(motion.skeleton, c.joint)]
        if not names or not all(n in motion.channel_names for n in names):
            continue
        tried += 1
        b = blend_and_adapt(lib, index, c, motion, {"constrained_channels": names}, target_task_m, k,
                            allowed=allowed, exclude=exclude, mom_options=mom_options, scope=scope,
                            fallback=fallback)
        if b.used:
            than = (f", nearer to the target than {_name(lib, chosen.motion_id)}" if chosen is not None
                    else " (nor any other candidate)")
            note = f"plain MoM could not adapt {_name(lib, c.motion_id)}{than}; blended, it could"
            return replace(b, reason=f"{note}; {b.reason}" if b.reason else note), c, motion
    if chosen is None:
        return (Blend(k, False, f"neither plain MoM nor blend + MoM could adapt any of the {tried} "
                                f"candidates tried", (), scope=scope), None, None)
    return (blend_and_adapt(lib, index, chosen, chosen_motion, chosen_report, target_task_m, k,
                            allowed=allowed, exclude=exclude, mom_options=mom_options, scope=scope,
                            fallback=fallback), chosen, chosen_motion)


def _posture_blend(lib: Any, index: EffectorIndex, base: Candidate, base_motion: Any, target_task_m: np.ndarray,
                   k: int, channels: list[str], opts: dict, params: SMSRParams, allowed: np.ndarray | None,
                   exclude: list[int] | tuple, why: str, checked: int) -> Blend:
    """The fallback of the motion scope: blend the final posture of the K nearest samples.

    *Decision (the whole posture)*: every rotation channel of every joint but the root is
    blended, not only the channels MoM constrains: a final posture is predicted for the
    whole body (the other arm, the head), and MoM then constrains what it constrains.
    The root's rotation is where the subject faced, not a posture.
    """
    target = np.asarray(target_task_m, dtype=np.float64)
    root = base_motion.skeleton.root.name if base_motion.skeleton is not None else None
    body = [ch.name for ch in base_motion.channels if ch.kind == "rotation" and ch.joint != root]
    channels = body or channels
    samples = posture_samples(lib, index, base, base_motion, channels, target, k, allowed=allowed,
                              exclude=exclude)
    rows = [{"id": c.motion_id, "name": _name(lib, c.motion_id), "distance_m": c.distance_m,
             "final_task_m": list(c.final_task_m)} for c, _ in samples]
    if len(samples) < 2:
        return Blend(k, False, f"{why}, and no other sample has the constrained channels to blend "
                               f"a final posture from: plain nearest-sample MoM", tuple(channels), rows,
                     scanned=checked)
    at_event = base.event_frame is not None
    values, info = (event_posture_values if at_event else posture_values)(samples, target, channels, params)
    for r, wgt, per in zip(rows, info["weights"], info["per_sample"]):
        r.update(weight=float(wgt), **per)
    common = {"samples": rows, "bandwidth_m": info["bandwidth_m"], "fit_rank": 0,
              "residuals": info["residuals"], "shrunk": info["shrunk"], "scanned": checked,
              "channels_blended": tuple(n for n in channels if info["shrunk"].get(n, 1.0) > 0),
              "level": "event posture" if at_event else "final posture"}
    out = _adapt_blended(base, base_motion, values, target_task_m, opts, k, channels, common,
                         event=base.event_frame, angles=stored_angles(lib, base.motion_id))
    what = "posture at the peak" if at_event else "final posture"
    note = f"{why}: the {what} of the {len(samples)} nearest samples is blended instead"
    return replace(out, reason=note if out.used else f"{note}; {out.reason}")


def _adapt_blended(base: Candidate, base_motion: Any, values: np.ndarray, target_task_m: np.ndarray,
                   opts: dict, k: int, channels: list[str], common: dict, event: int | None = None,
                   angles: Any = None) -> Blend:
    """MoM on the blended frames; a refusal falls back with the reason.

    With the samples ranked by their peak, MoM meets the target at ``event`` (the base's
    peak frame, when the blend kept its phases) or else at the blended reach's own peak."""
    import retarget

    blended = base_motion.with_values(values, name=f"{base_motion.name}+blend")
    if angles is not None and angles.joints:
        # the blend kept the constrained channels' strings in the file's channels; the
        # library stores a converted joint's in its reference-relative angles, which MoM
        # then keeps: a blend that changed those would store a variant without its
        # source's strings (docs/store.md)
        changed = changed_strings(base_motion, blended, angles, channels, opts.get("params", DEFAULT_PARAMS))
        if changed:
            return Blend(k, False, f"the blend changed the strings of {', '.join(changed[:3])} in the "
                                   "library's reference-relative angles; plain nearest-sample MoM",
                         tuple(channels), blended=blended, **common)
        opts = {**opts, "angles": angles}
    try:
        frame = retarget.task_frame(blended)
        target_world = np.asarray(frame.to_world(np.asarray(target_task_m, dtype=np.float64)[None, :]),
                                  dtype=np.float64).reshape(3)
        if base.event_frame is not None:
            # a boundary-point blend moved the phases too: the blended reach's own peak
            opts = {**opts, "event": event if event is not None else retarget.effector_peak(blended, base.joint)}
        result = retarget.mom(blended, target_world, effector=base.joint, **opts)
    except RetargetError as e:
        return Blend(k, False, f"MoM refused the blended motion: {e}; plain nearest-sample MoM",
                     tuple(channels), blended=blended, **common)
    return Blend(k, True, "", tuple(channels), motion=result.motion, report=dict(result.report),
                 blended=blended, **common)


def _name(lib: Any, motion_id: int) -> str:
    # the same as ``_simulate.motion_name``, which imports this module
    return str(lib.ref(int(motion_id))["name"])


# --------------------------------------------------------------------------- per-channel scope

def _stored_per_channel(lib: Any, strings: dict[str, str], params: SMSRParams) -> dict[str, np.ndarray] | None:
    """Channel -> ids whose stored string on it equals ``strings[channel]`` (None: other
    parameters); a channel stored reference-relative somewhere
    (:func:`store.library._angles.file_channels_only`)
    maps to None: its samples are not pre-selected."""
    try:
        pid, lib_params = lib.current_param_set()
    except (AttributeError, AnalysisError):
        return None
    if lib_params != params:
        return None
    rows = lib.con.execute(
        "WITH ref AS (SELECT unnest(?::VARCHAR[]) AS name, unnest(?::VARCHAR[]) AS string) "
        "SELECT cn.name, list(DISTINCT s.motion_id ORDER BY s.motion_id) FROM structures s "
        "JOIN channel_names cn ON cn.id = s.name_id JOIN strings st ON st.id = s.string_id "
        "JOIN ref ON ref.name = cn.name AND ref.string = st.string WHERE s.param_set_id = ? "
        "GROUP BY cn.name", [list(strings), list(strings.values()), pid]).fetchall()
    out = {n: np.zeros(0, dtype=np.int64) for n in strings}
    out.update({n: np.asarray(ids, dtype=np.int64) for n, ids in rows})
    filed = set(file_channels_only(lib, list(strings)))
    return {n: (ids if n in filed else None) for n, ids in out.items()}


def blend_per_channel(lib: Any, index: EffectorIndex, base: Candidate, base_motion: Any, channels: list[str],
                      target: np.ndarray, k: int, *, allowed: np.ndarray | None = None,
                      exclude: list[int] | tuple = (), params: SMSRParams = DEFAULT_PARAMS,
                      ) -> tuple[np.ndarray | None, dict[str, Any]]:
    """Blend each constrained channel from the K nearest samples sharing *its* string.

    The relaxed scope (``--blend-scope channel``): real takes of one task seldom agree
    on every channel's string, but many agree on some.  Each channel is fitted as in
    :func:`blend_values` from the base and the K-1 nearest other samples whose string on
    that channel equals the base's; a channel with fewer keeps the base's trajectory.
    The stored strings select the samples (so the library must have been analysed with
    MoM's parameters); each selected sample's strings are recomputed from its frames.

    Returns
    -------
    values : ndarray or None
        The blended frames (None when no channel could be blended).
    info : dict
    """
    from retarget import rom_limits

    cols = _columns(base_motion, channels)
    base_struct = _strings(base_motion, cols, params)
    want = {ch.name: ch.string for ch in base_struct.channels}
    stored = _stored_per_channel(lib, want, params)
    if stored is None:
        return None, {"reason": "the library's strings were computed with other parameters than MoM's"}
    skip = np.asarray(sorted({int(m) for m in exclude} | {base.motion_id}), dtype=np.int64)
    allow = None if allowed is None else np.asarray(allowed, dtype=np.int64)
    chosen: dict[str, list[Candidate]] = {}
    for name, ids in stored.items():
        if ids is None:  # not pre-selected: the nearest samples, checked from their frames
            chosen[name] = rank(index, target, effector=base.effector, allowed=allow, exclude=skip, top=k - 1)
            continue
        if allow is not None:
            ids = np.intersect1d(ids, allow)
        ids = np.setdiff1d(ids, skip)
        chosen[name] = (rank(index, target, effector=base.effector, allowed=ids, top=k - 1)
                        if ids.size >= k - 1 else [])
    structs: dict[int, Any] = {}
    by_id = {c.motion_id: c for cs in chosen.values() for c in cs}
    by_id[base.motion_id] = base
    for c in by_id.values():
        if c.motion_id == base.motion_id:
            continue
        motion = lib.load_motion(c.motion_id)
        try:
            structs[c.motion_id] = _strings(motion, _columns(motion, channels), params)
        except QueryError:
            structs[c.motion_id] = None
    rom = rom_limits(base_motion)
    t = base_motion.times
    span = float(t[-1] - t[0])
    values = base_motion.values.copy()
    blended, kept, shrunk, res_v, res_t, used = [], [], {}, [], [], {}
    for ch, c in zip(base_struct.channels, cols):
        others = [s for s in chosen[ch.name] if structs.get(s.motion_id) is not None
                  and structs[s.motion_id][ch.name].string == ch.string]
        if len(others) < k - 1:
            kept.append(ch.name)
            continue
        group = [(base, ch)] + [(s, structs[s.motion_id][ch.name]) for s in others]
        x = np.asarray([s.final_task_m for s, _ in group], dtype=np.float64)
        w, _h = kernel_weights(np.sqrt(((x - target) ** 2).sum(axis=1)))
        Y = np.vstack([boundary_vector(g.boundary_times, g.boundary_values,
                                       reference_values=ch.boundary_values, period=360.0) for _, g in group])
        fit = local_linear_fit(x, Y, target, w)
        new, alpha = _apply(base_motion, ch, c, Y[0], fit.prediction, rom, params)
        values[:, c] = new
        if alpha < 1.0:
            shrunk[ch.name] = alpha
        if alpha > 0.0:
            blended.append(ch.name)
        m = len(ch.string) - 1
        res_t.append(fit.residuals[:, :m].ravel() * span)
        res_v.append(fit.residuals[:, m:].ravel())
        for s, _ in group:
            used[s.motion_id] = used.get(s.motion_id, 0) + 1
    rv = np.concatenate(res_v) if res_v else np.zeros(0)
    rt = np.concatenate(res_t) if res_t else np.zeros(0)
    info = {
        "channels_blended": blended, "channels_kept": kept, "shrunk": shrunk,
        "samples": [{"id": mid, "name": _name(lib, mid), "distance_m": by_id[mid].distance_m, "channels": n}
                    for mid, n in sorted(used.items(), key=lambda kv: (-kv[1], by_id[kv[0]].distance_m))],
        "residuals": {"values_rms_deg": float(np.sqrt(np.mean(rv ** 2))) if rv.size else None,
                      "times_rms_s": float(np.sqrt(np.mean(rt ** 2))) if rt.size else None},
        "checked": len(structs),
    }
    return (values if blended else None), info
