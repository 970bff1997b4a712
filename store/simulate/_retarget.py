"""Glue of ``motionlib retarget``: load a motion, run MoM, write the BVH, store a variant.

The algorithm is :func:`retarget.mom` (arrays in, arrays out); this module only
resolves the source (a motion file or a library ID), turns the user's target (task
frame or world axes, absolute or an offset, metres) into world file units, gathers
the library's channel ranges for the ROM of channels without an anatomical limit,
writes the output and, with a library, stores it as a variant of its source.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from analysis import MotionLibError, RetargetError

from ._source import Source
from ._source import load_source as _load_source

#: Library motions sampled for the percentile ROM of channels without an anatomical
#: limit, and the frame stride within each (percentiles need no more).
ROM_SAMPLE_MOTIONS = 200
ROM_SAMPLE_STRIDE = 4

FRAMES = ("task", "world")


def load_source(ref: str, lib: Path | None, *, skip_frames: str | int = "auto",
                body_map: Any = None) -> Source:
    """A motion with a skeleton, from a file or a library ID (see :mod:`store.simulate._source`)."""
    return _load_source(ref, lib, skip_frames=skip_frames, require_skeleton=True, body_map=body_map)


def library_samples(lib: Path, motion: Any, exclude: int | None = None) -> dict[str, np.ndarray]:
    """Pooled values of each of ``motion``'s channels over the library's motions with the
    same channel layout (for the percentile ROM)."""
    from ..library import Catalog

    names = motion.channel_names
    pools: dict[str, list[np.ndarray]] = {n: [] for n in names}
    with Catalog.open(lib, read_only=True) as library:
        count = 0
        for row in library.list_motions():
            if count >= ROM_SAMPLE_MOTIONS:
                break
            mid = int(row["id"])
            if mid == exclude or row.get("n_channels") != len(names):
                continue
            other = library.load_motion(mid)
            if other.channel_names != names:
                continue
            count += 1
            for c, n in enumerate(names):
                pools[n].append(other.values[::ROM_SAMPLE_STRIDE, c])
    return {n: np.concatenate(v) for n, v in pools.items() if v}


def world_target(motion: Any, effector: str, *, target: tuple[float, float, float] | None,
                 offset: tuple[float, float, float] | None, frame: str) -> dict[str, Any]:
    """The target in world file units from ``--target``/``--offset`` (metres)."""
    from retarget import forward_kinematics, task_frame

    if (target is None) == (offset is None):
        raise MotionLibError("give exactly one of --target X Y Z or --offset DX DY DZ (metres)")
    if frame not in FRAMES:
        raise MotionLibError(f"--frame must be one of {', '.join(FRAMES)}, got {frame!r}")
    pose = forward_kinematics(motion.skeleton, motion.values)
    final_world = pose.position(effector)[-1]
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


def retarget_motion(ref: str, *, target: tuple[float, float, float] | None = None,
                    offset: tuple[float, float, float] | None = None, frame: str = "task",
                    effector: str | None = None, support: str = "auto", mode: str = "support",
                    rom_file: Path | None = None, lib: Path | None = None, store: bool = False,
                    output: Path | None = None, skip_frames: str | int = "auto",
                    margin_deg: float = 20.0, body_map: Any = None) -> dict[str, Any]:
    """Run MoM on a motion file or library motion and write/store the result.

    Returns the verification report of :func:`retarget.mom` plus ``target_task_m``,
    ``output`` and ``variant`` (``{"id", "name"}`` of the stored variant, or None).  Raises :class:`analysis.RetargetError` for an
    infeasible target (with the closest reachable point, world and task frame).
    """
    from retarget import find_effector, mom, rom_limits

    t0 = time.perf_counter()
    src = load_source(ref, lib, skip_frames=skip_frames, body_map=body_map)
    motion = src.motion
    eff = find_effector(motion.skeleton, effector or "right_hand")
    goal = world_target(motion, eff, target=target, offset=offset, frame=frame)
    samples = None
    if lib is not None and src.motion_id is not None:
        samples = library_samples(lib, motion, exclude=src.motion_id)
    rom = rom_limits(motion, samples=samples, overrides=rom_file, margin_deg=margin_deg)
    try:
        result = mom(motion, goal["target_world"], effector=eff, support=support, mode=mode, rom=rom)
    except RetargetError as e:
        closest = getattr(e, "closest_world", None)
        if closest is not None:
            task = goal["task_frame"].to_task(closest)
            e.closest_task_m = task  # type: ignore[attr-defined]
            msg = (f"{e.args[0]} = ({', '.join(f'{v:.4f}' for v in task)}) m in the task frame "
                   f"(target ({', '.join(f'{v:.4f}' for v in goal['target_task_m'])}) m)")
            e.args = (msg,)
        raise
    report = dict(result.report)
    report["source"] = src.origin
    report["source_motion"] = src.ref
    report["target_task_m"] = goal["target_task_m"].tolist()
    report["final_effector_task_m_original"] = goal["final_effector_task_m"].tolist()
    report["frame"] = frame
    report["given"] = goal["given"]
    report["notes"] = list(src.notes)
    report["rom_source"] = (str(rom_file) if rom_file else
                            "rom.csv (AAOS 1965 / NASA-STD-3000) + " +
                            ("library percentiles" if samples else "the motion's own percentiles")
                            + f" widened by {margin_deg:g} deg")
    if output is not None:
        from ..formats import bvh

        output = Path(output)
        if output.suffix.lower() != ".bvh":
            raise MotionLibError(f"{output}: retarget writes BVH; use a .bvh file name")
        output.parent.mkdir(parents=True, exist_ok=True)
        bvh.save(result.motion, output)
        report["output"] = str(output)
    report["variant"] = None
    if store:
        if src.motion_id is None:
            raise MotionLibError("storing a variant needs a library source: give a library ID "
                                 "(the file is not in the library)")
        from ..ingest import add_variant
        from ..library import Catalog

        with Catalog.open(lib) as library:
            vid = add_variant(
                library, src.motion_id, result.motion, "mom", target=report["target_world_m"],
                params=report["params"], report={k: v for k, v in report.items() if k != "given"})
            report["variant"] = library.ref(vid)
    report["time_s"] = time.perf_counter() - t0
    report["mom_time_s"] = result.report["time_s"]
    return report
