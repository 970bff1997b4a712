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

from dataclasses import dataclass, field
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

from ._retrieval import Candidate, EffectorIndex, rank

#: A target is 3 numbers: K = 4 samples determine a linear function of it (the default).
DEFAULT_BLEND_K = 4
#: Fractions of the predicted change tried on a channel whose blended trajectory would
#: change its string or leave the range of motion (0 = the base's own trajectory).
_SHRINK = (1.0, 0.5, 0.25, 0.125, 0.0)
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
    motion: Any = None
    report: dict | None = None
    blended: Any = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "k": self.k, "used": self.used, "reason": self.reason, "channels": list(self.channels),
            "samples": self.samples, "kernel": "gaussian exp(-d^2 / (2 h^2)), h = largest sample distance",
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
    """Ids whose stored strings equal ``strings`` (None when the library's parameters differ)."""
    try:
        pid, lib_params = lib.current_param_set()
    except (AttributeError, AnalysisError):
        return None
    if lib_params != params:
        return None  # stored strings were computed with other thresholds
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
    skip = sorted({int(m) for m in exclude} | {base.motion_id})
    out = [(base, base_motion, base_struct)]
    checked, top, seen = 0, 2 * k, set()
    limit = None if pool is None else int(np.size(pool))
    while len(out) < k:
        cands = rank(index, target, effector=base.effector, allowed=pool, exclude=skip, top=top)
        fresh = [c for c in cands if c.motion_id not in seen]
        for c in fresh:
            seen.add(c.motion_id)
            motion = lib.load_motion(c.motion_id)
            checked += 1
            try:
                st = _strings(motion, _columns(motion, channels), params)
            except QueryError:
                continue  # another skeleton: not the same structure
            if all(ch.string == want[ch.name] for ch in st.channels):
                out.append((c, motion, st))
                if len(out) == k:
                    break
        if len(cands) < top or (limit is not None and top >= limit):
            break
        top *= 4
    return out, checked


def _rom_ok(x: np.ndarray, lo: float, hi: float) -> bool:
    return bool(np.all(x >= lo - _ROM_TOL_DEG) and np.all(x <= hi + _ROM_TOL_DEG))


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
        for alpha in _SHRINK:
            if alpha == 0.0:
                shrunk[ch.name] = 0.0
                break
            vec = base_vec + alpha * (pred - base_vec)
            try:
                tau, beta = split_boundary_vector(vec, len(ch.string), float(t[0]), float(t[-1]))
                new = generalize_trajectory(base_motion.values[:, c], t, ch, tau, beta)
                again = structure_from_trajectory(new, t, params=params, name=ch.name)
            except AnalysisError:
                continue  # phases out of order or a segment shorter than eps_time
            if again.string == ch.string and _rom_ok(new, rom.lower[c], rom.upper[c]):
                values[:, c] = new
                if alpha < 1.0:
                    shrunk[ch.name] = alpha
                break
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
                    exclude: list[int] | tuple = (), mom_options: dict | None = None) -> Blend:
    """Blend + MoM from ``base`` (which plain MoM adapted, with ``base_report``).

    Never raises for an infeasible blend: the returned :class:`Blend` says why it fell
    back (``used`` False).
    """
    import retarget

    if k < 2:
        raise QueryError(f"--blend needs K >= 2 samples, got {k}")
    opts = dict(mom_options or {})
    params = opts.get("params", DEFAULT_PARAMS)
    channels = list(base_report.get("constrained_channels") or [])
    if not channels:
        return Blend(k, False, "MoM reported no constrained channel", ())
    samples, checked = sharing_samples(lib, index, base, base_motion, channels, target_task_m, k,
                                       allowed=allowed, exclude=exclude, params=params)
    rows = [{"id": c.motion_id, "name": _name(lib, c.motion_id), "distance_m": c.distance_m,
             "final_task_m": list(c.final_task_m)} for c, _, _ in samples]
    if len(samples) < k:
        return Blend(k, False, f"only {len(samples)} of the {k} samples asked for share the structure "
                               f"of {rows[0]['name']} on the {len(channels)} channels MoM constrains "
                               f"({checked} other candidates checked): plain nearest-sample MoM",
                     tuple(channels), rows, scanned=checked)
    values, info = blend_values(samples, np.asarray(target_task_m, dtype=np.float64), channels, params)
    for r, wgt, per in zip(rows, info["weights"], info["per_sample"]):
        r.update(weight=float(wgt), **per)
    common = {"samples": rows, "bandwidth_m": info["bandwidth_m"], "fit_rank": info["rank"],
              "residuals": info["residuals"], "shrunk": info["shrunk"], "scanned": checked}
    blended = base_motion.with_values(values, name=f"{base_motion.name}+blend")
    try:
        frame = retarget.task_frame(blended)
        target_world = np.asarray(frame.to_world(np.asarray(target_task_m, dtype=np.float64)[None, :]),
                                  dtype=np.float64).reshape(3)
        result = retarget.mom(blended, target_world, effector=base.joint, **opts)
    except RetargetError as e:
        return Blend(k, False, f"MoM refused the blended motion: {e}; plain nearest-sample MoM",
                     tuple(channels), blended=blended, **common)
    return Blend(k, True, "", tuple(channels), motion=result.motion, report=dict(result.report),
                 blended=blended, **common)


def _name(lib: Any, motion_id: int) -> str:
    # the same as ``_simulate.motion_name``, which imports this module
    return str(lib.ref(int(motion_id))["name"])
