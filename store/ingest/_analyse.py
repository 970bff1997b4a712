"""Analysing one motion: the SMSR thresholds per channel and the structure of every channel.

Shared by ``motionlib structure`` (a file, no library), ingest, stored variants and
``analyze`` so that a motion analysed anywhere gets the same strings.

**One representation per joint** (docs/store.md, "Which angles the strings are of"): a
joint whose Euler channels sit near gimbal lock (``retarget.modification.ill_conditioned``:
median |middle angle| above 60 deg) has the strings of its three rotation channels taken
of its angles relative to a reference posture (the angles MoM solves in,
:func:`retarget.modification.relative_values`), every other channel of the file's
values.  The reference is the motion's own mean posture (a file), or the one given (a
stored variant: its source's).
"""

from __future__ import annotations

from collections.abc import Sequence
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
from retarget import POSITION, ROTATION, Motion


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


def motion_angles(motion: Motion, angles: Any = None) -> Any:
    """The reference the motion's strings are analysed with: ``angles`` when given (a
    stored one), else by the rule from the motion's own mean posture
    (:func:`retarget.modification.angle_reference`); None without a skeleton."""
    if motion.skeleton is None:
        return None
    if angles is not None:
        return angles
    from retarget.modification._conditioning import angle_reference

    return angle_reference(motion)


def analysis_values(motion: Motion, angles: Any = None) -> np.ndarray:
    """The values whose SMSR strings the library stores: the file's channels, with the
    converted joints' rotation columns in reference-relative angles (``angles``, default
    by the rule: :func:`motion_angles`)."""
    angles = motion_angles(motion, angles)
    if angles is None or not angles.joints:
        return motion.values
    from retarget.modification._conditioning import relative_values

    return relative_values(motion, angles)


def analyse_motion(motion: Motion, params: SMSRParams = DEFAULT_PARAMS,
                   eps_dx_position_m: float = DEFAULT_EPS_DX_POSITION_M, angles: Any = None
                   ) -> MotionStructure:
    """SMSR of every channel of ``motion`` with per-kind thresholds (see :func:`channel_eps_dx`),
    converted joints in reference-relative angles (:func:`analysis_values`; ``angles``
    default: by the rule from the motion's own mean posture).

    A one-frame motion is a pose: its channels have no segments (empty strings, no
    boundary points; docs/store.md).  A motion without frames is an error.
    """
    if motion.n_frames == 1:
        return pose_structure(motion.channel_names, params)
    if motion.n_frames < 1:
        raise MotionLibError(f"{motion.source or motion.name}: the motion has no frames")
    return structures_from_motion(
        analysis_values(motion, angles), motion.times, names=list(motion.channel_names),
        params=params, eps_dx=channel_eps_dx(motion, params, eps_dx_position_m),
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


def changed_strings(a: Motion, b: Motion, angles: Any, channels: Sequence[str], params: SMSRParams,
                    eps_dx_position_m: float = DEFAULT_EPS_DX_POSITION_M) -> list[str]:
    """Those of ``channels`` whose strings differ between motions ``a`` and ``b`` (same
    skeleton) read in the library's angles (``angles``: the reference both are read with)."""
    cols = [a.channel_index(n) for n in channels]
    eps = channel_eps_dx(a, params, eps_dx_position_m)[cols]
    sa = structures_from_motion(analysis_values(a, angles)[:, cols], a.times, names=list(channels),
                                params=params, eps_dx=eps)
    sb = structures_from_motion(analysis_values(b, angles)[:, cols], b.times, names=list(channels),
                                params=params, eps_dx=eps)
    return [x.name for x, y in zip(sa.channels, sb.channels) if x.string != y.string]


#: ``representation`` of a channel row (show/structure --json)
FILE, RELATIVE = "file", "reference-relative"


def relative_channels(motion: Motion, angles: Any) -> list[str]:
    """The channels whose strings are of reference-relative angles (the converted
    joints' rotation channels)."""
    joints = set(angles.joints) if angles is not None else set()
    return [ch.name for ch in motion.channels if ch.joint in joints and ch.kind == ROTATION]


def angles_entry(motion: Motion, angles: Any, reference: str, reference_of: Any = None) -> dict[str, Any]:
    """The ``angles`` entry of ``show``, ``skeleton`` and ``structure --json`` (docs/json.md).

    ``angles`` is the reference the strings were analysed with (None: a library motion
    stored before the rule, whose strings are all of the file's channels; MoM then
    converts the joints the rule flags about the motion's own mean posture);
    ``reference`` says where it comes from, ``reference_of`` whose mean posture it is.
    """
    from retarget.modification._conditioning import MIDDLE_DEG, ill_conditioned

    relative = relative_channels(motion, angles)
    mom_joints = list(angles.joints) if angles is not None else list(ill_conditioned(motion))
    return {"smsr": ("reference-relative angles of the converted joints' rotation channels, "
                     "file channels elsewhere") if relative else "file channels",
            "mom": ("relative to the reference posture of each converted joint" if mom_joints
                    else "file channels"),
            "converted_joints": mom_joints,
            "rule": f"a joint is converted when the median |middle Euler angle| exceeds {MIDDLE_DEG:g} deg",
            "reference": reference, "reference_of": reference_of, "relative_channels": relative}


def structure_report(motion: Motion, structure: MotionStructure, *, file: str | None = None,
                     original_first_frame: int = 0, angles: Any = None) -> dict[str, Any]:
    """The ``structure --json`` / ``show --json`` document.

    ``boundary_frames`` are indices into the file's frames (offset by ``first_frame``);
    ``boundary_times`` are seconds from the first analysed frame.  A channel's
    ``representation`` is ``"reference-relative"`` when its string is of the angles of
    ``angles`` (the reference the structure was analysed with), else ``"file"``.
    """
    first = motion.first_frame
    relative = set(relative_channels(motion, angles))
    channels = []
    for ch, cs in zip(motion.channels, structure.channels):
        channels.append({
            "name": ch.name,
            "joint": ch.joint,
            "kind": ch.kind,
            "representation": RELATIVE if ch.name in relative else FILE,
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
    # the same rule as ingest: converted joints about the file's own mean posture
    angles = motion_angles(motion)
    structure = analyse_motion(motion, params, angles=angles)
    doc = structure_report(motion, structure, file=str(path), angles=angles)
    if angles is not None:
        doc["angles"] = angles_entry(motion, angles, "the motion's own mean posture")
    doc["notes"] = notes
    doc["unit_m"] = motion.unit_m
    doc["up_axis"] = motion.up_axis
    return doc, notes
