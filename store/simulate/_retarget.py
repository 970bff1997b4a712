"""One motion retargeted to a new effector target: load it, run MoM, write it, store it.

The algorithm is :func:`retarget.mom` (arrays in, arrays out); this module only
resolves the source (a motion file, or a motion of an open library), turns the user's
target (task frame or world axes, absolute or an offset, metres) into world file
units, gathers the library's channel ranges for the ROM of channels without an
anatomical limit, writes the output and, in a library, stores it as a variant of its
source.  :meth:`store.Library.retarget` is the door for library motions,
:func:`retarget_file` for a file outside any library.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis import MotionLibError, RetargetError

from ._source import Source, source_from_file, source_from_library

if TYPE_CHECKING:
    from retarget import Motion

    from ..library import Catalog

#: Library motions sampled for the percentile ROM of channels without an anatomical
#: limit, and the frame stride within each (percentiles need no more).
ROM_SAMPLE_MOTIONS = 200
ROM_SAMPLE_STRIDE = 4

FRAMES = ("task", "world")


@dataclass(frozen=True, eq=False)
class Retargeted:
    """A motion adapted by MoM to a new effector target.

    Attributes
    ----------
    motion : retarget.Motion
        The adapted motion (the source's skeleton, frame rate and units).
    report : dict
        MoM's verification report (hand error, ROM, balance, strings kept, solver)
        plus ``source``, ``target_task_m``, ``frame``, ``notes``, ``rom_source``,
        ``variant`` (``{"id", "name"}`` when stored, else None), timings, ``reachable``
        and, on a new body, ``body`` (docs/json.md).
    source : retarget.Motion or None
        The motion MoM adapted (the sample, on the new body when one was asked for).
    """

    motion: Motion
    report: dict[str, Any]
    source: Motion | None = None

    @property
    def reachable(self) -> bool:
        """False when the target was out of reach and ``motion`` reaches the closest point."""
        return bool(self.report.get("reachable", True))

    def save(self, path: str | Path) -> Path:
        """Write the motion as BVH to ``path`` (parents created); returns the path."""
        from ..formats import bvh

        path = Path(path)
        if path.suffix.lower() != ".bvh":
            raise MotionLibError(f"{path}: retarget writes BVH; use a .bvh file name")
        path.parent.mkdir(parents=True, exist_ok=True)
        bvh.save(self.motion, path)
        return path


def library_samples(lib: Catalog, motion: Any, exclude: int | None = None) -> dict[str, np.ndarray]:
    """Pooled values of each of ``motion``'s channels over the library's motions with the
    same channel layout (for the percentile ROM)."""
    names = motion.channel_names
    pools: dict[str, list[np.ndarray]] = {n: [] for n in names}
    count = 0
    for row in lib.list_motions():
        if count >= ROM_SAMPLE_MOTIONS:
            break
        mid = int(row["id"])
        if mid == exclude or row.get("n_channels") != len(names):
            continue
        other = lib.load_motion(mid)
        if other.channel_names != names:
            continue
        count += 1
        for c, n in enumerate(names):
            pools[n].append(other.values[::ROM_SAMPLE_STRIDE, c])
    return {n: np.concatenate(v) for n, v in pools.items() if v}


def world_target(motion: Any, effector: str, *, target: tuple[float, float, float] | None,
                 offset: tuple[float, float, float] | None, frame: str,
                 event: int | None = None) -> dict[str, Any]:
    """The target in world file units from ``target`` or ``offset`` (metres); an offset is
    from the effector's recorded position at frame ``event`` (default the last frame)."""
    from retarget import forward_kinematics, task_frame

    if (target is None) == (offset is None):
        raise MotionLibError("give exactly one of target X Y Z or offset DX DY DZ (metres)",
                             params=("target", "offset"))
    if frame not in FRAMES:
        raise MotionLibError(f"frame must be one of {', '.join(FRAMES)}, got {frame!r}",
                             params=("frame",))
    pose = forward_kinematics(motion.skeleton, motion.values)
    final_world = pose.position(effector)[-1 if event is None else event]
    unit = float(motion.unit_m)
    tf = task_frame(motion, pose=pose)
    vec = np.asarray(target if target is not None else offset, dtype=np.float64)
    if vec.shape != (3,) or not np.all(np.isfinite(vec)):
        raise MotionLibError(f"target/offset must be 3 finite numbers (metres), got {vec.tolist()}")
    if frame == "task":
        final_task = tf.to_task(final_world)
        goal_task = vec if target is not None else final_task + vec
        goal_world = tf.to_world(goal_task)
    else:
        goal_world = vec / unit if target is not None else final_world + vec / unit
        goal_task = tf.to_task(goal_world)
    return {"target_world": goal_world, "target_task_m": goal_task, "frame": frame,
            "final_effector_task_m": tf.to_task(final_world), "task_frame": tf,
            "given": {"target" if target is not None else "offset": vec.tolist()}}


def check_written(path: Path, source: Any, report: dict[str, Any], angles: Any = None) -> dict[str, Any]:
    """The written file read back by the project's reader and re-analysed by SMSR.

    MoM verifies its output at the writer's precision and returns exactly those values,
    so the file must give the source's string on every constrained channel; this is the
    end-to-end check of that (docs/mom.md, "Exact in the file").  Returns
    ``{"strings_equal", "changed", "not_in_file", "angles"}`` (the path is the report's
    ``output``); ``not_in_file`` lists channels the format re-parameterises (an ASF joint
    with an ``axis`` is written to BVH as axis-folded Euler angles, whose strings are not
    the source channel's).  ``angles`` says which angles were compared: where MoM worked
    on reference-relative angles of converted joints (near gimbal lock, docs/mom.md), the
    file's values are read in the same angles, the library's (``angles``, the source's
    stored reference; default the rule on the source's own mean posture, as ingest and
    ``structure`` read a file: :func:`store.ingest.analysis_values`), and those strings,
    the ones MoM keeps and the library stores, are compared.
    """
    from analysis import SMSRParams, structures_from_motion

    from ..formats import load
    from ..ingest._analyse import analysis_values, channel_eps_dx, motion_angles

    params = SMSRParams(**{k: report["params"][k] for k in ("eps_slope", "eps_time", "eps_dx")})
    back = load(path)
    back = back.with_values(back.values, unit_m=source.unit_m)
    converted = tuple((report.get("angles") or {}).get("converted_joints") or ())
    what = "file channels"
    src_values, back_values = source.values, back.values
    if converted and back.channel_names == source.channel_names:
        ref = motion_angles(source, angles)
        src_values = analysis_values(source, ref)
        back_values = analysis_values(source.with_values(back.values, times=back.times), ref)
        what = "reference-relative angles of the converted joints (as MoM and the library)"
    names = [n for n in report["constrained_channels"] if n in back.channel_names]
    cols_src = [source.channel_index(n) for n in names]
    cols_back = [back.channel_index(n) for n in names]
    want = structures_from_motion(src_values[:, cols_src], source.times, names=names, params=params,
                                  eps_dx=channel_eps_dx(source, params)[cols_src])
    got = structures_from_motion(back_values[:, cols_back], back.times, names=names, params=params,
                                 eps_dx=channel_eps_dx(back, params)[cols_back])
    changed = [a.name for a, b in zip(want, got) if a.string != b.string]
    return {"strings_equal": not changed, "changed": changed, "angles": what,
            "not_in_file": [n for n in report["constrained_channels"] if n not in back.channel_names]}


def retarget_source(src: Source, *, target: tuple[float, float, float] | None = None,
                    offset: tuple[float, float, float] | None = None, frame: str = "task",
                    effector: str | None = None, support: str = "auto", mode: str = "support",
                    rom_file: Path | None = None, margin_deg: float = 20.0,
                    samples: dict[str, np.ndarray] | None = None, at: str = "final", body: Any = None,
                    closest: bool = False) -> Retargeted:
    """Run MoM on a loaded motion (carried over onto a new body first, when asked).

    Parameters
    ----------
    src : Source
        The motion (with a skeleton) and where it came from.
    target, offset : (float, float, float), optional
        Exactly one: the new effector target, or the target relative to the recorded
        final effector position, metres, in ``frame``.
    frame : {"task", "world"}
        Task frame (X forward, Y left, Z up from the support toe) or the file's axes.
    effector : str, optional
        Joint or End Site (default: the right hand).
    support, mode : str
        MoM's support joint (``"auto"``: the foot that moves least) and mode.
    rom_file : Path, optional
        CSV ``channel,lower_deg,upper_deg`` overriding the ROM table.
    margin_deg : float
        Widening of the percentile range of channels without an anatomical limit.
    samples : dict, optional
        Library values per channel for those percentiles (else the motion's own).
    at : str
        When the effector must be on the target: ``final`` (the last frame, the paper),
        ``peak`` (the frame at which it is farthest from its frame-0 position: a reach
        that comes back), ``frame:N`` or ``time:S`` (:func:`retarget.resolve_event`).  An
        ``offset`` is then from the effector's recorded position at that frame.
    body : retarget.BodyRequest, optional
        Simulate for this body (:func:`store.simulate._body.body_request`): the sample is
        carried over onto it (:func:`retarget.transfer`) and MoM adapts that.
    closest : bool
        When the target is out of reach, return the motion to the closest reachable
        point with ``report["reachable"] = False`` and ``short_by_m`` instead of raising.

    Raises
    ------
    RetargetError
        An infeasible target, with the closest reachable point (world and task frame)
        (with ``closest``: only when not even that point gives a motion).
    """
    from retarget import DEFAULT_SETTINGS, find_effector, mom, resolve_event, rom_limits

    from ._body import closest_instead, onto_body, unreachable_report

    motion, settings, body_report = src.motion, DEFAULT_SETTINGS, None
    if body is not None:
        motion, settings, body_report = onto_body(motion, body, support=support, mode=mode)
    eff = find_effector(motion.skeleton, effector or "right_hand")
    event = resolve_event(motion, at, eff)
    if event.frame == 0 and not event.is_final:
        raise RetargetError(f"{src.origin}: at {at} is frame 0, the fixed start of every trajectory; "
                            "MoM cannot move the effector there", params=("at",))
    goal = world_target(motion, eff, target=target, offset=offset, frame=frame,
                        event=None if event.is_final else event.frame)
    rom = rom_limits(motion, samples=samples, overrides=rom_file, margin_deg=margin_deg)
    # ``angles``: a library motion's stored reference of its converted joints (docs/store.md),
    # so that MoM keeps the strings the library stores; None for a file (its own mean posture)
    kwargs = {"effector": eff, "support": support, "mode": mode, "rom": rom, "settings": settings,
              "event": None if event.is_final else event.frame, "angles": src.angles}
    unreachable = None
    try:
        result = mom(motion, goal["target_world"], **kwargs)
    except RetargetError as e:
        near = getattr(e, "closest_world", None)
        if near is not None:
            task = goal["task_frame"].to_task(near)
            e.closest_task_m = task  # type: ignore[attr-defined]
            msg = (f"{e.args[0]} = ({', '.join(f'{v:.4f}' for v in task)}) m in the task frame "
                   f"(target ({', '.join(f'{v:.4f}' for v in goal['target_task_m'])}) m)")
            e.args = (msg,)
        result = closest_instead(motion, e, kwargs) if closest else None
        if result is None:
            raise
        unreachable = unreachable_report(e, result, goal["target_world"], float(motion.unit_m), goal["task_frame"])
    report = dict(result.report)
    report["reachable"] = True
    if unreachable is not None:
        report.update(unreachable)
        report["mom_target"] = "the closest reachable point (the target is out of reach)"
    report["body"] = body_report
    report["source"] = src.origin
    report["source_motion"] = src.ref
    report["target_task_m"] = goal["target_task_m"].tolist()
    report["final_effector_task_m_original"] = goal["final_effector_task_m"].tolist()
    # when the target is met (docs/json.md: with --at, the effector keys are at the event)
    report["at"] = event.as_dict()
    report["frame"] = frame
    report["given"] = goal["given"]
    report["notes"] = list(src.notes)
    report["rom_source"] = (str(rom_file) if rom_file else
                            "rom.csv (AAOS 1965 / NASA-STD-3000) + " +
                            ("library percentiles" if samples else "the motion's own percentiles")
                            + f" widened by {margin_deg:g} deg")
    return Retargeted(motion=result.motion, report=report, source=motion)


def _write(r: Retargeted, output: str | Path | None, source: Motion, angles: Any = None) -> None:
    source = r.source if r.source is not None else source
    if output is not None:
        path = r.save(output)
        r.report["file_check"] = check_written(path, source, r.report, angles)
        if r.report["file_check"]["changed"]:
            # never ship a file whose strings differ from what the report says
            path.unlink()
            raise RetargetError(f"{path}: the written file changes the strings of "
                                f"{', '.join(r.report['file_check']['changed'][:5])}; not written")
        r.report["output"] = str(path)
    r.report["variant"] = None


def _timed(r: Retargeted, t0: float) -> Retargeted:
    mom_s = r.report["time_s"]
    r.report["time_s"] = time.perf_counter() - t0
    r.report["mom_time_s"] = mom_s
    return r


def retarget_file(path: str | Path, *, skip_frames: str | int = "auto",
                  output: str | Path | None = None, body_map: Any = None, **options: Any) -> Retargeted:
    """Retarget a motion file outside any library (converter T-pose dropped, units guessed).

    ``options`` are those of :func:`retarget_source`; ``output`` a BVH path to write.
    """
    t0 = time.perf_counter()
    src = source_from_file(Path(path), skip_frames=skip_frames, require_skeleton=True, body_map=body_map)
    r = retarget_source(src, **options)
    _write(r, output, src.motion)
    return _timed(r, t0)


def retarget_stored(lib: Catalog, ref: str | int, *, store: bool = False,
                    output: str | Path | None = None, body_map: Any = None, **options: Any) -> Retargeted:
    """Retarget a motion of the open library ``lib``; see :meth:`store.Library.retarget`.

    The ROM percentiles pool the library's motions with the same channels; with
    ``store`` the result is stored as a variant of its source (``lib`` writable).
    """
    t0 = time.perf_counter()
    src = source_from_library(lib, ref, require_skeleton=True, body_map=body_map)
    samples = library_samples(lib, src.motion, exclude=src.motion_id)
    r = retarget_source(src, samples=samples, **options)
    _write(r, output, src.motion, src.angles)
    if store:
        from ..ingest import add_variant

        report = r.report
        vid = add_variant(lib, src.motion_id, r.motion, "mom", target=report["target_world_m"],
                          params=report["params"],
                          report={k: v for k, v in report.items() if k != "given"})
        report["variant"] = lib.ref(vid)
    return _timed(r, t0)
