"""Leave-one-out validation of memory-based simulation against real motions.

For a group of motions of one task (``--where``): hide each motion in turn, simulate
its recorded final effector position from the others (retrieval → MoM, next
candidate on failure), and compare the prediction with the hidden real motion:

- ``rms_deg``: RMS joint-angle error over time.  Both motions are resampled to a
  common normalised time base (``N_SAMPLES`` points on ``t / T`` in [0, 1]) because
  takes of one task differ in duration; errors are wrapped to [-180, 180) after
  unwrapping each channel over time.  Joint angles = rotation channels of every
  joint but the root: the root's rotation is the subject's heading in the capture
  volume, not a posture.
- ``final_posture_deg``: RMS over the same channels at the last frame.
- ``path_cm``: RMS over normalised time of the distance between the effector paths,
  each in its motion's task frame (the prediction in its source sample's frame,
  where the target was expressed), centimetres.
- ``end_cm``: distance between the final effector positions, same frames.

Four predictors on the same rows: the nearest sample unmodified
(``baseline_nearest_*``); the nearest sample's final posture moved onto the target by
damped least-squares IK (:mod:`retarget.ik._ik`; chain from the root's child to the
effector, root fixed) with every channel interpolated linearly from the sample's start
posture (``baseline_ik_*``); nearest + MoM (no prefix: MoM adapts the first candidate it
can among the ``top`` nearest, :data:`DEFAULT_TOP` unless told); blend + MoM
(``blend_*``, :mod:`store.simulate._blend`, from the sample MoM adapted; when it falls back, the
row says why and its ``blend_*`` are the nearest + MoM figures).

The rows are independent: :mod:`store.simulate._validate_run` runs them in worker
processes or on a Dask cluster from one snapshot of the group.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from analysis import NotFound, QueryError, RetargetError

from ..library._angles import stored_angles
from ._blend import DEFAULT_BLEND_K, blend_first_feasible
from ._retrieval import _event_name, allowed_ids, fill_effector_events, open_index, rank
from ._simulate import NoFeasibleCandidate, adapt_first_feasible, failure_kind, retrieval_event

#: Points of the common normalised time base.
N_SAMPLES = 101
#: ``validate(body=OWN_BODY)``: predict each hidden motion on its own subject's skeleton.
OWN_BODY = "own"
#: The blend keys of a row predicted on a new body (blend + MoM is not run there).
NO_BLEND_ON_A_BODY = {"blend_used": False, "blend_reason": "blend + MoM is not run on a new body",
                      "blend_level": "", "blend_mode": None, "blend_hand_error_m": None}


class _NoBlend(Exception):
    """Blend + MoM is skipped for this row (a new body)."""


@dataclass(frozen=True)
class Errors:
    """Prediction-vs-real errors of one motion."""

    rms_deg: float
    final_posture_deg: float
    path_cm: float
    #: Distance between the final effector positions (cm).
    end_cm: float = 0.0


def joint_angle_columns(motion: Any) -> list[int]:
    """Rotation channels of every joint except the root (heading is not a posture)."""
    root = motion.skeleton.root.name if motion.skeleton is not None else None
    return [i for i, c in enumerate(motion.channels) if c.kind == "rotation" and c.joint != root]


def resample_normalised(values: np.ndarray, times: np.ndarray, n: int = N_SAMPLES,
                        *, angles: bool = True) -> np.ndarray:
    """Resample to ``n`` points of normalised time ``t / T``.

    Parameters
    ----------
    values : ndarray, shape (F, C)
    times : ndarray, shape (F,)
    angles : bool
        Unwrap each column (period 360°) before interpolating, so a ±180° crossing of
        an Euler angle does not interpolate through zero.

    Returns
    -------
    ndarray, shape (n, C)
    """
    v = np.asarray(values, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    if v.shape[0] != t.shape[0] or v.ndim != 2:
        raise QueryError(f"resample: values {v.shape} do not match times {t.shape}")
    if angles:
        v = np.unwrap(v, period=360.0, axis=0)
    span = t[-1] - t[0]
    if v.shape[0] == 1 or span <= 0:
        return np.repeat(v[:1], n, axis=0)
    u = (t - t[0]) / span
    grid = np.linspace(0.0, 1.0, n)
    return np.column_stack([np.interp(grid, u, v[:, c]) for c in range(v.shape[1])])


def wrap_deg(d: np.ndarray) -> np.ndarray:
    """Angle differences wrapped to [-180, 180)."""
    return (np.asarray(d, dtype=np.float64) + 180.0) % 360.0 - 180.0


def effector_path_task_m(motion: Any, joint: str, frame: Any) -> np.ndarray:
    """Effector positions over time in a task frame, metres, shape (F, 3)."""
    from retarget import forward_kinematics

    pose = forward_kinematics(motion.skeleton, motion.values)
    return np.asarray(frame.to_task(pose.position(joint)), dtype=np.float64)


def compare(pred: Any, pred_path_m: np.ndarray, real: Any, real_path_m: np.ndarray,
            pred_event: int | None = None, real_event: int | None = None) -> Errors:
    """Errors of a predicted motion against a real one (same channel names).

    Parameters
    ----------
    pred, real : Motion
    pred_path_m, real_path_m : ndarray, shape (F_pred, 3), (F_real, 3)
        Effector paths in metres (task frames).
    pred_event, real_event : int, optional
        With a target at an event (``validate --at peak``): the frame of each motion's
        event.  The "final" posture error and the end distance are then at the events
        (the prediction's against the real motion's); the RMS and the path stay over the
        whole time-normalised motion.
    """
    real_cols = {real.channels[i].name: i for i in joint_angle_columns(real)}
    pairs = [(i, real_cols[pred.channels[i].name]) for i in joint_angle_columns(pred)
             if pred.channels[i].name in real_cols]
    if not pairs:
        raise QueryError(f"{pred.name} and {real.name} share no joint-angle channel")
    pi, ri = (np.asarray(x) for x in zip(*pairs))
    a = resample_normalised(pred.values[:, pi], pred.times)
    b = resample_normalised(real.values[:, ri], real.times)
    d = wrap_deg(a - b)
    fp = -1 if pred_event is None else int(pred_event)
    fr = -1 if real_event is None else int(real_event)
    final = wrap_deg(pred.values[fp, pi] - real.values[fr, ri])
    pa = resample_normalised(pred_path_m, pred.times, angles=False)
    pb = resample_normalised(real_path_m, real.times, angles=False)
    path = np.sqrt(np.mean(np.sum((pa - pb) ** 2, axis=1)))
    end = np.linalg.norm(np.asarray(pred_path_m)[fp] - np.asarray(real_path_m)[fr])
    return Errors(rms_deg=float(np.sqrt(np.mean(d ** 2))),
                  final_posture_deg=float(np.sqrt(np.mean(final ** 2))),
                  path_cm=float(100.0 * path), end_cm=float(100.0 * end))


def ik_baseline(sample: Any, joint: str, target_world: np.ndarray,
                event: int | None = None, angles: Any = None) -> tuple[Any, Any]:
    """Baseline (b): DLS IK of the sample's final posture, linear from its start posture.

    With ``event`` (a target at the sample's peak): IK of the posture at the event,
    linear from the start posture to it and from it back to the sample's final posture.

    Returns
    -------
    motion : Motion
        Same frames, times and skeleton as ``sample``.
    ik : retarget.ik._ik.IKResult

    ``angles``: the sample's stored reference (docs/store.md), as MoM takes it.
    """
    from retarget.ik._ik import interpolate_postures, solve_ik
    from retarget.modification._conditioning import condition_for
    from retarget.modification._layout import normalise

    # as MoM does (docs/mom.md): the body's own layout (rooted at the pelvis, constant
    # position channels folded), joints near gimbal lock in angles relative to the mean
    # posture (the stored reference); then back to the file's channels
    layout = normalise(sample)
    work = sample if layout is None else layout.internal
    cond = condition_for(work, angles, layout is not None and layout.converted_root)
    base = work if cond is None else cond.internal
    e = sample.n_frames - 1 if event is None else int(event)
    ik = solve_ik(base.skeleton, base.values[e], joint, target_world, unit_m=sample.unit_m)
    rotation = np.asarray([c.kind == "rotation" for c in base.channels])
    values = interpolate_postures(base.values[0], ik.values, e + 1, rotation=rotation)
    if e < sample.n_frames - 1:
        back = interpolate_postures(values[-1], base.values[-1], sample.n_frames - e, rotation=rotation)
        values = np.vstack([values, back[1:]])
    if cond is not None:
        values = cond.to_file(values)
    if layout is not None:
        values = layout.to_file(values)
    return sample.with_values(values, name=f"{sample.name}-ik"), ik


#: Predictor -> the row keys of its four errors (rms, final posture, path, end).
PREDICTORS: dict[str, tuple[str, str, str, str]] = {
    "nearest": ("baseline_nearest_rms_deg", "baseline_nearest_final_deg", "baseline_nearest_path_cm",
                "baseline_nearest_end_cm"),
    "ik": ("baseline_ik_rms_deg", "baseline_ik_final_deg", "baseline_ik_path_cm", "baseline_ik_end_cm"),
    "mom": ("rms_deg", "final_posture_deg", "path_cm", "end_cm"),
    "blend": ("blend_rms_deg", "blend_final_deg", "blend_path_cm", "blend_end_cm"),
}
METRICS = ("rms_deg", "final_deg", "path_cm", "end_cm")
#: Decimals the winner is decided on (the precision the tables print).
WINNER_DIGITS = {"rms_deg": 2, "final_deg": 2, "path_cm": 1, "end_cm": 1}


def paired_summary(rows: list[dict]) -> dict[str, Any]:
    """Means of every predictor's errors over the rows all four simulated, and the winner per metric.

    The winner is decided on the means rounded to the tables' precision (0.01 deg,
    0.1 cm): a difference below it (two hand errors of a few micrometres) is a tie, and
    tied predictors are named together, joined by ``=``.
    """
    paired = [r for r in rows if all(r.get(k) is not None for keys in PREDICTORS.values() for k in keys)]
    means = {p: {m: (float(np.mean([r[k] for r in paired])) if paired else None)
                 for m, k in zip(METRICS, keys)} for p, keys in PREDICTORS.items()}
    winner: dict[str, str | None] = {}
    for m in METRICS:
        if not paired:
            winner[m] = None
            continue
        digits = WINNER_DIGITS[m]
        best = min(round(means[p][m], digits) for p in PREDICTORS)
        winner[m] = "=".join(p for p in PREDICTORS if round(means[p][m], digits) == best)
    return {"n": len(paired), "rows": [{"id": r["id"], "name": r["name"]} for r in paired], "means": means, "winner": winner,
            "blend_used": sum(bool(r.get("blend_used")) for r in paired)}


def _summary(rows: list[dict]) -> dict[str, Any]:
    keys = ("rms_deg", "final_posture_deg", "path_cm", "baseline_nearest_rms_deg",
            "baseline_nearest_final_posture_deg", "baseline_nearest_path_cm", "baseline_ik_rms_deg",
            "baseline_ik_final_posture_deg", "baseline_ik_path_cm", "blend_rms_deg", "blend_final_deg",
            "blend_path_cm")
    ok = [r for r in rows if r.get("rms_deg") is not None]
    predicted = [r for r in rows if r.get("rms_deg") is not None or r.get("blend_rms_deg") is not None]
    out: dict[str, Any] = {"n": len(rows), "n_simulated": len(ok), "n_failed": len(rows) - len(ok),
                           # rows with a MoM-based prediction: nearest + MoM, or blend + MoM alone
                           "n_predicted": len(predicted), "n_unpredicted": len(rows) - len(predicted)}
    for k in keys:
        vals = np.asarray([r[k] for r in rows if r.get(k) is not None], dtype=np.float64)
        out[f"mean_{k}"] = float(vals.mean()) if vals.size else None
        out[f"median_{k}"] = float(np.median(vals)) if vals.size else None
    # the same statistics over the rows MoM could simulate, so the methods are
    # compared on the same motions
    for k in ("rms_deg", "final_posture_deg", "path_cm", "baseline_nearest_rms_deg",
              "baseline_nearest_path_cm", "baseline_ik_rms_deg", "baseline_ik_path_cm"):
        vals = np.asarray([r[k] for r in ok if r.get(k) is not None], dtype=np.float64)
        out[f"paired_mean_{k}"] = float(vals.mean()) if vals.size else None
    kinds: dict[str, int] = {}
    for r in rows:
        for f in r.get("mom_failures", ()):
            kinds[f["kind"]] = kinds.get(f["kind"], 0) + 1
    out["mom_failure_kinds"] = kinds
    out["mom_beats_nearest"] = sum(r["rms_deg"] < r["baseline_nearest_rms_deg"] for r in ok)
    out["mom_beats_ik"] = sum(r["rms_deg"] < r["baseline_ik_rms_deg"] for r in ok
                              if r.get("baseline_ik_rms_deg") is not None)
    modes: dict[str, int] = {}
    for r in ok:
        modes[str(r.get("mom_mode"))] = modes.get(str(r.get("mom_mode")), 0) + 1
    out["mom_modes"] = modes
    out["blend_used"] = sum(bool(r.get("blend_used")) for r in rows)
    out["paired"] = paired_summary(rows)
    out["time_normalised_samples"] = N_SAMPLES
    return out


def _event_of(report: dict[str, Any]) -> int | None:
    """The frame MoM met the target at (None: the final frame)."""
    ev = report.get("event")
    return None if not ev else int(ev["frame"])


def _put(row: dict[str, Any], predictor: str, e: Errors | None) -> None:
    for key, v in zip(PREDICTORS[predictor], (e.rms_deg, e.final_posture_deg, e.path_cm, e.end_cm)
                      if e is not None else (None,) * 4):
        row[key] = v


@dataclass(frozen=True)
class Validation:
    """Result of leave-one-out validation (:func:`validate`).

    Attributes
    ----------
    rows : list of dict
        One row per hidden motion: ``id``, ``name``, the sample each predictor used and
        the four errors of each (docs/simulate.md).
    summary : dict
        Counts (simulated, failure kinds, blend used) and the paired means and winners.
    """

    rows: list[dict[str, Any]]
    summary: dict[str, Any]

    def as_dict(self) -> dict[str, Any]:
        """The ``validate --json`` document."""
        return {"rows": self.rows, "summary": self.summary}


#: Candidates MoM tries per hidden motion (nearest first) unless told otherwise.  Chosen
#: by measurement (docs/simulate.md, "How many candidates"): on every family built from
#: tests/data, 5 simulates the same rows with the same errors as trying every member
#: (3 loses one of the six real lift cycles to blend + MoM alone), and a row that every
#: candidate refuses costs at most 5 + 5 + 5 MoM runs instead of 3 per member.
DEFAULT_TOP = 5


@dataclass(frozen=True)
class RowSpec:
    """What every row of one validation shares (sent once to each worker)."""

    effector: str
    group_ids: np.ndarray
    n_try: int
    stature: float | None
    mom_options: dict | None
    blend: int
    blend_scope: str
    blend_fallback: str
    #: "final" or "peak": where the hidden takes' targets are and the samples meet them
    event: str = "final"
    #: The body every row is predicted on (a BodyRequest, OWN_BODY or None).
    body: Any = None
    #: Motion id -> the ids hidden with it (its subject's, with ``by_subject``).
    hidden: dict | None = None


def _row_body(body: Any, real: Any) -> Any:
    """The body a hidden motion is predicted on: ``body``, or its own skeleton for :data:`OWN_BODY`."""
    if not (isinstance(body, str) and body == OWN_BODY):
        return body
    from retarget import BodyRequest

    return BodyRequest(skeleton=real.skeleton, skeleton_unit_m=float(real.unit_m),
                       skeleton_source=f"{real.name} (the hidden motion's own)")


def _same_subject(lib: Any, group_ids: np.ndarray) -> dict[int, tuple[int, ...]]:
    """Each group member -> the members of its subject (metadata ``subject``; itself when none)."""
    subjects = {int(r["id"]): r.get("subject") for r in lib.list_motions()}
    out = {}
    for m in (int(x) for x in group_ids):
        mine = subjects.get(m)
        out[m] = (m,) if mine in (None, "") else tuple(int(o) for o in group_ids if subjects.get(int(o)) == mine)
    return out


def validate(lib: Any, where: str | None = None, *, effector: str | None = None,
             top: int | None = DEFAULT_TOP, stature: float | None = None, mom_options: dict | None = None,
             blend: int = DEFAULT_BLEND_K, blend_scope: str = "motion", blend_fallback: str = "posture",
             jobs: int | None = None, cluster: Any = None,
             on_progress: Callable[[int, int], None] | None = None, at: str = "final", body: Any = None,
             by_subject: bool = False) -> dict[str, Any]:
    """Leave-one-out validation over the motions matching ``where``.

    Parameters
    ----------
    lib : store.Library
    where : str, optional
        Search-language filter selecting the group (motions of one task).
    effector : str, optional
        Effector or joint (default the right hand).
    top : int or None
        Candidates MoM tries per hidden motion, nearest first (default
        :data:`DEFAULT_TOP`; None: every other member of the group, so that a hidden
        motion goes without a prediction only when MoM refuses all of them).
    blend : int
        K of blend + MoM.
    blend_scope : {"motion", "channel"}
        Which samples share the structure (:func:`store.simulate._blend.blend_and_adapt`).
    blend_fallback : {"posture", "mom"}
        Fewer than K sharing the structure: blend the final posture of the K nearest
        samples, or plain nearest-sample MoM.
    jobs : int, optional
        Worker processes the rows run in (default: every core; 1: this process).
    cluster : str or distributed.Client, optional
        Run the rows on a Dask cluster instead (``local:N``, ``tcp://HOST:PORT``;
        docs/cluster.md).
    on_progress : callable, optional
        ``(rows done, rows)`` after each row.
    at : {"final", "peak"}
        ``"peak"``: the hidden take's hand at its peak is the target, the samples are
        ranked by their peaks and adapted there, and the ``final_*`` / ``end`` errors
        are at the events (the prediction's event frame against the hidden take's);
        the RMS and the path stay over the whole time-normalised motion.
    body : retarget.BodyRequest or "own", optional
        Predict every hidden motion on this body (each sample carried over onto it before
        MoM and before the unmodified-nearest and IK baselines), or with ``"own"`` on the
        hidden motion's own skeleton.  Blend + MoM is not run on a new body (its row
        keys are None, ``blend_reason`` says why).
    by_subject : bool
        Leave one *subject* out: a hidden motion's candidates exclude every motion of
        its subject (metadata ``subject``), not only itself.

    Returns
    -------
    dict
        ``{"rows": [...], "summary": {...}}`` (the ``validate --json`` document).  The
        rows are in the group's order and the same, number for number, whatever
        ``jobs`` or ``cluster`` (only ``time_s`` differs).
    """
    from ._validate_run import GroupView, run_rows

    if blend < 2:
        raise QueryError(f"blend needs K >= 2 samples, got {blend}", params=("blend",))
    if top is not None and top < 1:
        raise QueryError(f"top must be at least 1 (or None: every candidate), got {top}", params=("top",))
    event = retrieval_event(at)
    if event != "final":
        fill_effector_events(lib)
    index, _ = open_index(lib)
    name = _event_name(index, effector, event)
    rows_idx = index.rows_of(name)
    group_ids = index.motion_ids[rows_idx]
    allowed = allowed_ids(lib, where)
    if allowed is not None:
        keep = np.isin(group_ids, allowed)
        rows_idx, group_ids = rows_idx[keep], group_ids[keep]
    if group_ids.size < 2:
        raise NotFound(f"validation needs at least 2 motions with the effector {name!r}"
                       f"{' matching ' + repr(where) if where else ''}; found {group_ids.size}")
    spec = RowSpec(effector=name, group_ids=group_ids,
                   n_try=group_ids.size - 1 if top is None else min(int(top), group_ids.size - 1),
                   stature=stature, mom_options=mom_options, blend=blend, blend_scope=blend_scope,
                   blend_fallback=blend_fallback, event=event, body=body,
                   hidden=_same_subject(lib, group_ids) if by_subject else None)
    view = GroupView.from_library(lib, index, group_ids)
    items = [(spec, int(r), int(mid)) for r, mid in zip(rows_idx, group_ids)]
    rows = run_rows(view, validate_row, items, jobs=jobs, cluster=cluster, on_progress=on_progress)
    return {"rows": rows, "summary": {**_summary(rows), "at": event}}


def validate_row(lib: Any, spec: RowSpec, r: int, mid: int) -> dict[str, Any]:
    """One row: hide motion ``mid`` (effector index row ``r``), predict it four ways, compare.

    ``lib`` is the group's :class:`store.simulate._validate_run.GroupView`, which
    answers the library's reads and carries the effector index.
    """
    from retarget import task_frame

    t0 = time.perf_counter()
    index = lib.index
    name, group_ids, blend, blend_scope, blend_fallback, mom_options = (
        spec.effector, spec.group_ids, spec.blend, spec.blend_scope, spec.blend_fallback, spec.mom_options)
    target = index.positions[r]
    real_event = None if index.frames is None or index.frames[r] < 0 else int(index.frames[r])
    real = lib.load_motion(mid)
    real_joint = index.joint(r)
    real_path = effector_path_task_m(real, real_joint, task_frame(real))
    hidden = list(spec.hidden[mid]) if spec.hidden else [mid]
    row_body = _row_body(spec.body, real)
    cands = rank(index, target, effector=name, allowed=group_ids, exclude=hidden,
                 stature=spec.stature, top=spec.n_try)
    row: dict[str, Any] = {**lib.ref(mid), "target_task_m": [float(v) for v in target]}
    if not cands:
        raise NotFound(f"validation: no candidate for {row['name']} once the {len(hidden)} motions of "
                       "its subject are hidden")
    if spec.event != "final":
        row.update(at=spec.event, event_frame=real_event)

    def errors(pred: Any, joint: str, frame: Any, pred_event: int | None) -> Errors:
        """A prediction's four errors (at the events with ``--at peak``)."""
        return compare(pred, effector_path_task_m(pred, joint, frame), real, real_path, pred_event, real_event)
    nearest = cands[0]
    sample = lib.load_motion(nearest.motion_id)
    if row_body is not None:
        from ._body import onto_body

        sample, _, sample_body = onto_body(sample, row_body)
        row.update(body=sample_body["request"], hidden_subject_motions=len(hidden))
    sample_frame = task_frame(sample)
    row["nearest"] = lib.ref(nearest.motion_id)
    row["nearest_distance_m"] = nearest.distance_m
    base_a = errors(sample, nearest.joint, sample_frame, nearest.event_frame)
    target_world = np.asarray(sample_frame.to_world(target[None, :]), dtype=np.float64).reshape(3)
    try:
        ik_motion, ik = ik_baseline(sample, nearest.joint, target_world, nearest.event_frame,
                                    stored_angles(lib, nearest.motion_id))
        base_b = errors(ik_motion, nearest.joint, sample_frame, nearest.event_frame)
        row["baseline_ik_error_m"] = ik.error_m
    except RetargetError as e:
        base_b, row["baseline_ik_error"] = None, str(e)
    pred = blended = None
    try:
        chosen, source, result, _tw, attempts = adapt_first_feasible(lib, cands, target, mom_options,
                                                                     fixed_root_fallback=True, body=row_body)
        frame = sample_frame if chosen.motion_id == nearest.motion_id else task_frame(source)
        pred = errors(result.motion, chosen.joint, frame, chosen.event_frame)
        row.update(predicted_from=lib.ref(chosen.motion_id), mode=result.report.get("mode"),
                   mom_mode=result.report.get("mode"), hand_error_m=result.report.get("hand_error_m"),
                   mom_attempts=len(attempts))
        if row_body is not None:
            raise _NoBlend
        # the blended motion gets the kinematic base the sample was adapted with
        opts = {**(mom_options or {}), **({"mode": attempts[-1].requested_mode}
                                          if attempts[-1].requested_mode else {})}
        b, b_base, _ = blend_first_feasible(lib, index, cands, chosen, source, result.report, target, blend,
                                            allowed=group_ids, exclude=hidden, mom_options=opts,
                                            scope=blend_scope, fallback=blend_fallback)
        b = replace(b, base=lib.ref(b_base.motion_id))
        row.update(blend_used=b.used, blend_reason=b.reason, blend=b.as_dict(),
                   blend_level=b.level if b.used else "", blend_from=b.base)
        if b.used:
            blended = errors(b.motion, chosen.joint, task_frame(b.blended), _event_of(b.report))
            row.update(blend_mode=b.report.get("mode"), blend_hand_error_m=b.report.get("hand_error_m"))
        else:
            blended = pred  # the fallback: plain nearest-sample MoM
            row.update(blend_mode=row["mode"], blend_hand_error_m=row["hand_error_m"])
    except _NoBlend:
        row.update(NO_BLEND_ON_A_BODY)
    except NoFeasibleCandidate as e:
        row.update(predicted_from=None, mode=None, mom_mode=None, mom_error=str(e), mom_attempts=len(e.attempts),
                   mom_failures=[{"id": a.id, "name": a.name, "kind": failure_kind(a.reason), "reason": a.reason,
                                  "shortfall_m": a.shortfall_m, "requested_mode": a.requested_mode,
                                  "mode": a.mode} for a in e.attempts])
        short = [a.shortfall_m for a in e.attempts if a.shortfall_m is not None]
        row["mom_shortfall_cm"] = 100.0 * min(short) if short else None
        # blend + MoM may still adapt a candidate plain MoM refused (other final values)
        b, b_base, _ = (blend_first_feasible(lib, index, cands, None, None, None, target, blend,
                                             allowed=group_ids, exclude=hidden, mom_options=mom_options,
                                             scope=blend_scope, fallback=blend_fallback)
                        if row_body is None else (None, None, None))
        if b_base is not None:
            b = replace(b, base=lib.ref(b_base.motion_id))
            blended = errors(b.motion, b_base.joint, task_frame(b.blended), _event_of(b.report))
        if b is None:
            row.update(NO_BLEND_ON_A_BODY)
        else:
            row.update(blend_used=b.used, blend_reason=f"no candidate could be adapted by plain MoM; {b.reason}",
                       blend=b.as_dict(), blend_level=b.level if b.used else "", blend_from=b.base,
                       blend_mode=b.report.get("mode") if b.used else None,
                       blend_hand_error_m=b.report.get("hand_error_m") if b.used else None)
    _put(row, "mom", pred)
    _put(row, "blend", blended)
    _put(row, "nearest", base_a)
    _put(row, "ik", base_b)
    # the names these errors had before every predictor got all four
    row.update(baseline_nearest_final_posture_deg=row["baseline_nearest_final_deg"],
               baseline_ik_final_posture_deg=row["baseline_ik_final_deg"],
               time_s=time.perf_counter() - t0)
    return row
