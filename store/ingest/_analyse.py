"""Analysing one motion: the SMSR thresholds per channel and the structure of every channel.

Shared by ``motionlib structure`` (a file, no library), ingest and ``analyze`` so that a
motion analysed anywhere gets the same strings.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from analysis import (
    DEFAULT_EPS_DX_POSITION_M,
    DEFAULT_PARAMS,
    MotionLibError,
    MotionStructure,
    SMSRParams,
    pose_structure,
    structures_from_motion,
)
from retarget import POSITION, Motion


def channel_eps_dx(motion: Motion, params: SMSRParams = DEFAULT_PARAMS,
                   eps_dx_position_m: float = DEFAULT_EPS_DX_POSITION_M) -> np.ndarray:
    """Displacement threshold of every channel, shape (n_channels,).

    Rotation channels use ``params.eps_dx`` (degrees).  Translation channels use
    ``eps_dx_position_m`` (1 cm) converted to the file's units; when the motion's unit is
    unknown the value is taken as metres per unit = 1 (tables without a skeleton are
    in SI units by convention, e.g. OpenSim).
    """
    unit_m = motion.unit_m if motion.unit_m else 1.0
    eps = np.full(motion.n_channels, float(params.eps_dx))
    for i, ch in enumerate(motion.channels):
        if ch.kind == POSITION:
            eps[i] = eps_dx_position_m / unit_m
    return eps


def analyse_motion(motion: Motion, params: SMSRParams = DEFAULT_PARAMS,
                   eps_dx_position_m: float = DEFAULT_EPS_DX_POSITION_M) -> MotionStructure:
    """SMSR of every channel of ``motion`` with per-kind thresholds (see :func:`channel_eps_dx`).

    A one-frame motion is a pose: its channels have no segments (empty strings, no
    boundary points; docs/store.md).  A motion without frames is an error.
    """
    if motion.n_frames == 1:
        return pose_structure(motion.channel_names, params)
    if motion.n_frames < 1:
        raise MotionLibError(f"{motion.source or motion.name}: the motion has no frames")
    return structures_from_motion(
        motion.values, motion.times, names=list(motion.channel_names), params=params,
        eps_dx=channel_eps_dx(motion, params, eps_dx_position_m),
    )


def resolve_skip_frames(motion: Motion, skip: str | int) -> tuple[int, str | None]:
    """Number of leading frames to drop for ``--skip-frames N|auto`` and a note for the user."""
    from ..formats import leading_tpose_frames

    if isinstance(skip, str):
        if skip != "auto":
            try:
                skip = int(skip)
            except ValueError:
                raise MotionLibError(f"skip_frames must be a number or 'auto', got {skip!r}",
                                     params=("skip_frames",)) from None
        else:
            n = leading_tpose_frames(motion)
            if n:
                return n, (f"skipped {n} leading T-pose frame{'s' if n > 1 else ''} added by the "
                           "BVH converter (use --skip-frames 0 to keep it)")
            return 0, None
    if skip < 0:
        raise MotionLibError(f"skip_frames must be >= 0, got {skip}", params=("skip_frames",))
    if skip >= motion.n_frames:
        raise MotionLibError(f"{motion.source}: cannot skip {skip} of {motion.n_frames} frames "
                             "(at least one must remain)")
    return skip, (f"skipped {skip} leading frame{'s' if skip != 1 else ''}" if skip else None)


def structure_report(motion: Motion, structure: MotionStructure, *, file: str | None = None,
                     original_first_frame: int = 0) -> dict[str, Any]:
    """The ``structure --json`` / ``show --json`` document.

    ``boundary_frames`` are indices into the file's frames (offset by ``first_frame``);
    ``boundary_times`` are seconds from the first analysed frame.
    """
    first = motion.first_frame
    channels = []
    for ch, cs in zip(motion.channels, structure.channels):
        channels.append({
            "name": ch.name,
            "joint": ch.joint,
            "kind": ch.kind,
            "string": cs.string,
            "boundary_frames": [int(f) + first for f in cs.boundary_frames],
            "boundary_times": [float(t) for t in cs.boundary_times],
            "boundary_values": [float(v) for v in cs.boundary_values],
        })
    return {
        "file": file if file is not None else (str(motion.source) if motion.source else motion.name),
        "fps": float(motion.fps),
        "n_frames": motion.n_frames,
        "first_frame": first,
        "pose": motion.n_frames == 1,
        "params": structure.params.as_dict(),
        "channels": channels,
    }


def structure_of_file(path: str | Path, *, skip_frames: str | int = "auto",
                      params: SMSRParams = DEFAULT_PARAMS, units: str | None = None,
                      up: str | None = None, body_map: Any = None) -> tuple[dict[str, Any], list[str]]:
    """Load and analyse one motion file; returns the JSON document and notes for the user."""
    from dataclasses import replace

    from retarget import with_body_map, with_units

    from ..formats import load

    motion = load(path)
    notes: list[str] = []
    n, msg = resolve_skip_frames(motion, skip_frames)
    if msg:
        notes.append(msg)
    motion = motion.drop_frames(n)
    if body_map and motion.skeleton is not None:
        motion = replace(motion, skeleton=with_body_map(motion.skeleton, body_map))
    if motion.skeleton is not None:
        motion, unit_report = with_units(motion, units=units, up=up)
        if isinstance(unit_report, dict) and unit_report.get("summary"):
            notes.append(str(unit_report["summary"]))
    structure = analyse_motion(motion, params)
    doc = structure_report(motion, structure, file=str(path))
    doc["notes"] = notes
    doc["unit_m"] = motion.unit_m
    doc["up_axis"] = motion.up_axis
    return doc, notes
