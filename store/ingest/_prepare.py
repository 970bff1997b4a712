"""Per-file preparation: what an ingest worker does to one file or one chunk of files.

Hash, parse, drop the converter's T-pose frame, apply the metadata CSV (its true frame
rate wins), resolve units, SMSR of every channel under the library's current parameter
set, the final hand positions in the task frame, and (per chunk) the frames file.  The
functions here are pure functions of their arguments plus the frames store they write
to, so that the same code runs in a forked pool worker (``store.ingest._ingest``) and in
a Dask worker on another machine (``store.ingest._cluster``).
"""

from __future__ import annotations

import hashlib
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis import (
    DEFAULT_EPS_DX_POSITION_M,
    DEFAULT_PARAMS,
    DamagedMotion,
    MotionLibError,
    SMSRParams,
)
from retarget import BVH_CHANNELS, POSITION, Channel, Motion

from ..library import PreparedMotion, _hashes
from ..library._checkpoint import checkpoint
from ..library._hashes import KnownContent
from ._analyse import analyse_motion, motion_angles, resolve_skip_frames

if TYPE_CHECKING:
    from ..library._frames import FramesStore

HAND_ROLES = ("right_hand", "left_hand")
#: Relative difference from which a metadata frame rate replaces the file's.
FPS_TOLERANCE = 1e-3


@dataclass(frozen=True)
class IngestOptions:
    params: SMSRParams = DEFAULT_PARAMS
    param_set_id: int | None = None
    eps_dx_position_m: float = DEFAULT_EPS_DX_POSITION_M
    units: str | None = None
    up: str | None = None
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    skip_frames: str | int = "auto"
    #: ``{landmark: joint}`` over the naming rules, stored with each skeleton
    body_map: dict[str, str] | None = None


# ------------------------------------------------------------------ analysis bits
def analyse(motion: Motion, params: SMSRParams, eps_dx_position_m: float = DEFAULT_EPS_DX_POSITION_M,
            angles: Any = None):
    """SMSR of every channel (rotation eps_dx in degrees, translations 1 cm in file units;
    converted joints in reference-relative angles, :func:`store.ingest.analyse_motion`)."""
    return analyse_motion(motion, params, eps_dx_position_m, angles)


#: Forward kinematics for the task frame runs on every FK_STRIDE-th frame (plus the last).
#: On the 23 CMU takes (stage CPU per MB of source, one process): FK subsample + unit
#: guess + hand effectors 2.6-2.8 ms at 4, 2.2-2.3 at 8 (the subsample costs half and
#: the support foot is computed on every frame a little more often), 2.8-3.0 at 16 (the
#: all-frames toes then dominate).  Every answer stays the all-frames one (a test checks
#: all 31 BVH files).
FK_STRIDE = 8


def subsample_pose(motion: Motion) -> tuple[np.ndarray, Any]:
    """Forward kinematics of every FK_STRIDE-th frame plus the last: ``(frames, pose)``.

    Computed once per file and shared by the unit/up guesses and the task frame, for
    just the nodes those read (:func:`retarget.frame_nodes`: no fingers).
    """
    from retarget import forward_kinematics, frame_nodes

    n = motion.n_frames
    keep = np.unique(np.r_[np.arange(0, n, FK_STRIDE), n - 1])
    return keep, forward_kinematics(motion.skeleton, motion.values[keep],
                                    nodes=frame_nodes(motion.skeleton))


def _pose_and_frame(motion: Motion, sub: tuple[np.ndarray, Any] | None = None) -> tuple[Any, Any]:
    """Forward kinematics and task frame for the final hand positions, cheaply.

    The task frame needs frame 0 (origin and heading), the last frame (the hands) and,
    to pick the support foot, each toe's largest distance from its frame-0 position.
    Frames 0 and last are always kept; the largest distance is taken on every
    FK_STRIDE-th frame, which can underestimate it by about the distance a toe travels
    between two kept frames.  Each foot gets a lower bound (the sampled maximum) and an
    upper bound (sampled distance plus 1.5 x the neighbouring chords); when the
    stiller foot's upper bound does not stay below the other foot's lower bound, the
    choice could differ from the all-frames one, and the toes alone are computed on
    every frame to decide (9 of the 31 BVH files here).  The positions that reach the
    catalog equal the all-frames, all-joints result (a test checks every BVH file).
    """
    from retarget import find_feet, forward_kinematics, task_frame

    sk = motion.skeleton
    keep, pose = sub if sub is not None else subsample_pose(motion)
    frame = task_frame(motion, pose=pose)
    if len(keep) == motion.n_frames:
        return pose, frame
    toes = {side: f.toe or f.toe_tip or f.ankle for side, f in find_feet(sk).items()}
    lower, upper = {}, {}
    for side, toe in toes.items():
        p = pose.position(toe)
        d = np.linalg.norm(p - p[0], axis=1)
        chord = np.linalg.norm(np.diff(p, axis=0), axis=1)
        reach = np.maximum(np.r_[chord, 0.0], np.r_[0.0, chord])
        lower[side] = float(d.max())
        upper[side] = float((d + 1.5 * reach).max())
    a, b = sorted(toes, key=lambda k: lower[k])
    # safe when the stiller foot's upper bound stays below the other's lower bound
    if (upper[a] - lower[b]) * frame.unit_m < -1e-3:
        return pose, frame
    exact = forward_kinematics(sk, motion.values, nodes=toes.values())
    moved = {}
    for side, toe in toes.items():
        p = exact.position(toe)
        moved[side] = float(np.linalg.norm(p - p[0], axis=1).max())
    # the rest of the frame (frame 0) and the hands (last frame) are in the subsample
    return pose, task_frame(motion, pose=pose, support=min(moved, key=lambda k: moved[k]))


def hand_effectors(motion: Motion, sub: tuple[np.ndarray, Any] | None = None
                   ) -> tuple[tuple, dict[str, str], list[str], tuple]:
    """Final right/left hand positions in the task frame, the role map, notes and the
    hands at their peak (:func:`hand_events`).

    A motion without a skeleton (a joint-angle table) has no effectors; the note says so.
    """
    if motion.skeleton is None:
        return (), {}, ["no effector positions: the motion has no skeleton"], ()
    from retarget import final_effector_task_m, find_effector

    try:
        pose, frame = _pose_and_frame(motion, sub)
    except MotionLibError as e:
        return (), {}, [f"no effector positions: {e}"], ()
    rows, roles, notes = [], {}, []
    for role in HAND_ROLES:
        try:
            joint = find_effector(motion.skeleton, role)
            pos = final_effector_task_m(motion, role, frame=frame, pose=pose)
            pos = np.asarray(pos, dtype=np.float64).reshape(3)
        except MotionLibError as e:
            notes.append(f"no {role.replace('_', ' ')} position: {e}")
            continue
        rows.append((role, joint, float(pos[0]), float(pos[1]), float(pos[2])))
        roles[role] = joint
    support = getattr(frame, "support", None)
    if support:
        roles["support"] = str(support)
    return tuple(rows), roles, notes, hand_events(motion, {r: j for r, j, *_ in rows}, frame,
                                                  sub)


def hand_events(motion: Motion, joints: dict[str, str], frame: Any,
                sub: tuple[np.ndarray, Any] | None = None) -> tuple:
    """Each hand at the motion's peak (``retarget.body._events``): ``(role, joint, "peak",
    frame, time_s, x_m, y_m, z_m)`` rows, the position in the task frame.

    The peak is ``argmax_t |p(t) - p(0)|`` over every frame.  Without ``sub`` the hands'
    chains are computed on every frame (one forward kinematics for both hands).  With
    the FK subsample ``sub`` (:func:`subsample_pose`), only the frames that can hold the
    maximum are: those whose upper bound (:func:`_peak_candidates`) reaches the largest
    sampled distance.  They are computed with the same call on the same values as on
    every frame, so the frame found and its position are the all-frames ones (a test
    checks every BVH file).
    """
    if not joints or motion.n_frames < 2:
        return ()
    from retarget import effector_peak, forward_kinematics

    cands = _peak_candidates(motion, list(joints.values()), sub) if sub is not None else None
    if cands is None:
        frames = np.arange(motion.n_frames)
        pose = forward_kinematics(motion.skeleton, motion.values, nodes=list(joints.values()))
    else:
        frames = cands
        pose = forward_kinematics(motion.skeleton, motion.values[cands],
                                  nodes=list(joints.values()))
    out = []
    for role, joint in joints.items():
        if cands is None:
            i = effector_peak(motion, joint, pose=pose)
        else:  # frame 0 is cands[0]; the first maximum, as effector_peak's argmax
            p = pose.position(joint)
            i = int(np.argmax(np.linalg.norm(p - p[0], axis=1)))
        k = int(frames[i])
        x, y, z = (float(v) for v in frame.to_task(pose.position(joint)[i]))
        out.append((role, joint, "peak", k, float(motion.times[k]), x, y, z))
    return tuple(out)


#: Per skeleton: ``{joint: (rotation columns, their weights, translation columns) or None}``.
_CHAINS: weakref.WeakKeyDictionary[Any, dict] = weakref.WeakKeyDictionary()


def _chain_weights(sk: Any, joint: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The bound's terms for ``joint`` (:func:`_peak_candidates`): the rotation channels of
    the joints above it, each weighted by the lever ``L`` in file units per degree, and the
    root's translation channels; None when a joint below the root translates or ``joint``
    is not a joint.  Cached per skeleton (one object per hierarchy text)."""
    per = _CHAINS.setdefault(sk, {})
    if joint in per:
        return per[joint]
    names = [j.name for j in sk.joints]
    starts = np.cumsum([0] + [len(j.channels) for j in sk.joints])
    i = names.index(joint) if joint in names else -1
    chain = []
    while i >= 0:
        chain.append(i)
        i = sk.joints[i].parent
    chain.reverse()  # root ... joint
    lever = np.zeros(len(chain))
    for a in range(len(chain) - 2, -1, -1):
        lever[a] = lever[a + 1] + float(np.linalg.norm(sk.joints[chain[a + 1]].offset))
    rot_cols, rot_w, trans_cols = [], [], []
    out = None
    if chain:
        for a, j in enumerate(chain):
            for c, keyword in enumerate(sk.joints[j].channels):
                if BVH_CHANNELS[keyword][0] == POSITION:
                    if a > 0:
                        per[joint] = None
                        return None
                    trans_cols.append(starts[j] + c)
                elif a < len(chain) - 1:  # the joint's own rotation does not move it
                    rot_cols.append(starts[j] + c)
                    rot_w.append(lever[a] * np.pi / 180.0)
        out = (np.asarray(rot_cols, dtype=np.int64), np.asarray(rot_w, dtype=np.float64),
               np.asarray(trans_cols, dtype=np.int64))
    per[joint] = out
    return out


def _peak_candidates(motion: Motion, joints: list[str], sub: tuple[np.ndarray, Any]
                     ) -> np.ndarray | None:
    """Frame 0 and every frame whose distance from frame 0 can reach the largest
    subsampled one, for any of ``joints``; None where no bound applies.

    Between a frame ``t`` and a subsampled frame ``s`` a joint moves at most
    ``|root translation(t) - (s)| + sum over the rotating joints above it of L * angle``:
    rotating an ancestor by an angle moves the joint along an arc of radius at most ``L``,
    the summed OFFSET lengths from that ancestor down to it, and a joint's rotation
    between two frames turns by at most the sum of its Euler angles' changes (the
    triangle inequality of rotation angles; an ASF axis conjugates it and changes
    nothing).  So ``|p(t) - p(0)| <= d(s) + bound(t, s)`` for the subsampled frames
    ``s`` on either side of ``t``; a frame whose bound stays below the largest ``d(s)``
    (less a margin for rounding) cannot be the maximum.  A chain with translation
    channels below its root has no such bound here (None: all frames are computed).
    """
    from ._peak_kernel import mark_candidates

    keep, pose = sub
    values = np.ascontiguousarray(motion.values, dtype=np.float64)
    keep = np.asarray(keep, dtype=np.int64)
    need = np.zeros(motion.n_frames, dtype=np.bool_)
    need[0] = True
    for joint in joints:
        weights = _chain_weights(motion.skeleton, joint)
        if weights is None or not pose.has(joint):
            return None
        p = pose.position(joint)
        d = np.ascontiguousarray(np.linalg.norm(p - p[0], axis=1))  # at the kept frames
        best = float(d.max())
        mark_candidates(values, keep, d, *weights, best - 1e-9 * (1.0 + best), need)
    return np.flatnonzero(need)


#: Unit and up-axis guesses look at every UNITS_STRIDE-th frame (at most).
UNITS_STRIDE = 8


def resolve_units(motion: Motion, units: str | None, up: str | None,
                  sub: tuple[np.ndarray, Any] | None = None) -> tuple[Motion, str]:
    """``retarget.with_units`` on a frame subsample, applied to the whole motion.

    The guesses are robust statistics of the pose (99th-percentile standing height,
    the dominant head direction) snapped to a few discrete answers, so every 8th frame
    gives the same answer as all of them (checked on the 31 BVH files of shared/data)
    at an eighth of the forward kinematics, the costliest step of ingest.
    """
    from retarget import with_units

    if sub is not None:  # the shared subsample pose (see subsample_pose)
        keep, pose = sub
        part = replace(motion, values=motion.values[keep], times=motion.times[keep])
        guessed, report = with_units(part, units=units, up=up, pose=pose)
    else:
        stride = max(1, min(UNITS_STRIDE, motion.n_frames // 60))
        part = motion if stride == 1 else replace(motion, values=motion.values[::stride],
                                                  times=motion.times[::stride])
        guessed, report = with_units(part, units=units, up=up)
    motion = replace(motion, unit_m=guessed.unit_m, up_axis=guessed.up_axis)
    unit = "unknown" if motion.unit_m is None else f"{motion.unit_m:.6g} m per file unit"
    note = (f"units: {unit} ({report.get('unit_source')}: {report.get('unit_reason')}); "
            f"up axis {motion.up_axis} ({report.get('up_source')})")
    return motion, note


def prepare_motion(motion: Motion, *, params: SMSRParams, param_set_id: int | None,
                   eps_dx_position_m: float = DEFAULT_EPS_DX_POSITION_M, structure: Any = None,
                   metadata: dict[str, Any] | None = None, origin: str = "file",
                   content_hash: str | None = None, file_size: int | None = None,
                   source_path: str | None = None, file_fps: float | None = None,
                   notes: Sequence[str] = (), sub: tuple[np.ndarray, Any] | None = None,
                   angles: Any = None, angles_of: int | None = None) -> PreparedMotion:
    """Analyse ``motion`` (unless ``structure`` is given, which must then be of the
    library's representation) and compute its effectors.

    ``angles`` (a :class:`retarget.modification.AngleReference`; a stored variant gets
    its source's, ``angles_of`` naming the motion whose mean posture it is) says which
    joints' strings are reference-relative; default: by the rule from the motion's own
    mean posture (docs/store.md, "Which angles the strings are of").
    """
    angles = motion_angles(motion, angles)
    if structure is None:
        structure = analyse(motion, params, eps_dx_position_m, angles)
    elif tuple(structure.names) != motion.channel_names:
        raise MotionLibError(f"{motion.name}: structure channels do not match the motion's")
    effectors, roles, eff_notes, events = hand_effectors(motion, sub)
    if content_hash is None:
        content_hash = hashlib.sha256(np.ascontiguousarray(motion.values).tobytes()).hexdigest()
    return PreparedMotion(
        motion=motion, structure=structure, param_set_id=param_set_id, content_hash=content_hash,
        origin=origin, source_path=source_path, file_size=file_size, file_fps=file_fps,
        metadata=dict(metadata or {}), notes=tuple(notes) + tuple(eff_notes), effectors=effectors,
        events=events, segment_map=roles, angles=angles, angles_of=angles_of if angles is not None else None)


def file_hash(path: Path) -> tuple[str, int]:
    """``(content hash, size)`` of a file (``blake3:<hex>``; store.library._hashes)."""
    return _hashes.file_content_hash(path)


def _read_and_hash(path: Path) -> tuple[str, int, bytes | None]:
    """Content hash and size; a BVH file's bytes too, which its reader then takes
    rather than reading the file a second time."""
    if path.suffix.lower() != ".bvh":
        return (*_hashes.file_content_hash(path), None)
    from ..formats._common import read_bytes

    raw = read_bytes(path)
    return _hashes.content_hash(raw), len(raw), raw


def _apply_body_map(motion: Motion, body_map: dict[str, str] | None) -> tuple[Motion, list[str]]:
    """The motion with the user's body map on its skeleton, and notes on the landmarks
    (found only by the chain, topology, a mirrored posture)."""
    from retarget import resolve_body, with_body_map

    path = motion.source or motion.name
    try:
        if body_map:
            motion = replace(motion, skeleton=with_body_map(motion.skeleton, body_map))
        # left/right on the first frame: a recorded posture is upright, a rest pose of
        # turned joint frames need not be
        body = resolve_body(motion.skeleton, geometry=True, posture=motion.values[0])
    except MotionLibError as e:
        raise MotionLibError(f"{path}: {e}") from e
    notes = [f"body: {w}" for w in body.warnings]
    if body.weak:
        notes.append("body: found only by their place in the hierarchy: "
                     + ", ".join(f"{k} = {body.nodes[k]}" for k in body.weak))
    return motion, notes


def prepare_file(path: Path, options: IngestOptions,
                 known: KnownContent | None = None) -> tuple[str, Any]:
    """Parse and analyse one file: ``("ok", PreparedMotion)`` or ``("skip", hash)``."""
    from ..formats import bvh, load

    new_hash, size, raw = _read_and_hash(path)
    # a file already in the library under this hash or, in a library written before
    # BLAKE3, under its old SHA-256 (KnownContent.match)
    matched = None if known is None else known.match(new_hash, raw, size, path)
    if matched is not None:
        return "skip", matched
    motion = load(path) if raw is None else bvh.load_bytes(raw, path)
    del raw
    notes: list[str] = []
    n, msg = resolve_skip_frames(motion, options.skip_frames)
    if msg:
        notes.append(msg)
    motion = motion.drop_frames(n)
    meta = dict(options.metadata.get(path.stem, {}))
    file_fps = float(motion.fps)
    true_fps = meta.pop("fps", None)
    # Within 0.1 % the file and the CSV agree (a BVH "Frame Time: .0083333" is 120 fps
    # rounded); beyond that the CSV knows the capture rate (CMU's converter wrote 120
    # into every file, also for subjects captured at 60).
    if true_fps is not None and abs(true_fps - file_fps) > FPS_TOLERANCE * file_fps:
        motion = replace(motion, fps=float(true_fps), times=motion.times * (file_fps / true_fps))
        notes.append(f"frame rate {true_fps:g} fps from the metadata CSV replaces the file's "
                     f"{file_fps:g} fps")
    sub = None
    if motion.skeleton is not None:
        motion, body_notes = _apply_body_map(motion, options.body_map)
        notes.extend(body_notes)
        sub = subsample_pose(motion)
        motion, note = resolve_units(motion, options.units, options.up, sub)
        notes.append(note)
    if motion.n_frames < 1:
        raise MotionLibError(f"{path}: the file has no frames")
    if motion.n_frames == 1:
        notes.append("a pose: one frame, so its channels have no segments")
    prepared = prepare_motion(
        motion, params=options.params, param_set_id=options.param_set_id,
        eps_dx_position_m=options.eps_dx_position_m, metadata=meta,
        content_hash=new_hash, file_size=size, source_path=str(path), file_fps=file_fps,
        notes=notes, sub=sub)
    return "ok", prepared


def worker_state(options: IngestOptions, known: KnownContent, frames: FramesStore,
                 durable: bool = True) -> dict[str, Any]:
    """What :func:`work_chunk` needs besides its files (a pool worker keeps it in _STATE;
    a cluster task gets it as an argument, so that two ingests can share a cluster).

    ``durable=False``: the chunk's frames file is left for the writer to fsync and
    rename (``write_batch(durable=False)``); a local pool's writer does that before its
    commit, so the workers do not wait for the disk.  A cluster's workers, whose files
    are on a filesystem the writer may see through another client, make their own
    durable.
    """
    return {"options": options, "known": known, "frames": frames, "durable": durable}


def _work(path: Path, state: dict[str, Any]) -> tuple[str, Path, Any, int]:
    checkpoint("prepare")
    try:
        status, value = prepare_file(path, state["options"], state["known"])
    except MotionLibError as e:
        return "fail", path, str(e), _size(path)
    except Exception as e:  # noqa: BLE001 - one file's bug must not abort a large ingest
        return "fail", path, f"{path}: {type(e).__name__}: {e}", _size(path)
    size = value.file_size if status == "ok" else _size(path)
    return status, path, value, size or 0


def work_chunk(chunk: list[tuple[Path, int]], state: dict[str, Any]
               ) -> list[tuple[str, Path, Any, int]]:
    """Prepare a chunk of ``(file, motion id)`` and write their frames into one Parquet file.

    Encoding the frames here, in the worker, keeps the single writer free for the
    catalog.  The file is an orphan until the writer commits the chunk's motions; a
    chunk done twice (a worker lost after finishing it) writes a second file under a
    new name, which stays an orphan.  Returns ``(status, path, value, bytes)`` per file:
    ``("ok", path, PreparedMotion with catalog rows)``, ``("skip", path, hash)`` or
    ``("fail", path, message)``.
    """
    from ..library._frames import encode_motion, write_batch

    results = [_work(path, state) for path, _ in chunk]
    ok = [(i, mid) for i, ((_, mid), r) in enumerate(zip(chunk, results)) if r[0] == "ok"]
    if ok:
        encoded = [encode_motion(mid, results[i][2].motion.times, results[i][2].motion.values)
                   for i, mid in ok]
        durable = state.get("durable", True)
        name = write_batch(state["frames"], [table for table, _ in encoded], durable=durable)
        for rg, ((i, mid), (_, digest)) in enumerate(zip(ok, encoded)):
            status, path, value, size = results[i]
            results[i] = (status, path, _slim(replace(
                value, motion_id=mid, frames=(name, rg), frames_digest=digest,
                frames_pending=not durable)), size)
    return results


def _slim(prepared: PreparedMotion) -> PreparedMotion:
    """Replace the motion by its catalog rows once its frames are in the frames file.

    The writer needs rows, not samples: sending the samples back cost a third of a
    worker's time, and unpickling skeletons and building rows channel by channel was
    half of the single writer's commit.
    """
    from ..library._writer import catalog_rows

    return replace(prepared, motion=None, structure=None, catalog=catalog_rows(prepared))


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def analyze_one(task: tuple, reader: Any, params: SMSRParams, pos_m: float
                ) -> tuple[int, Any, DamagedMotion | None]:
    """``(motion id, structure, None)`` of one stored motion, from its frames (``reader``,
    which verifies them), or ``(motion id, None, error)`` when they are damaged: one
    damaged motion must not stop the analysis of the others."""
    from ..library._angles import no_joints, reference_from_json
    from ..library._frames import FrameRef

    mid, name, frames_file, row_group, digest, fps, unit_m, channels, skeleton, reference = task
    try:
        times, values = reader.read(FrameRef(mid, name, frames_file, row_group, digest))
    except DamagedMotion as e:
        return mid, None, e
    motion = Motion(name=name, channels=tuple(Channel(*c) for c in channels), values=values,
                    times=times, fps=fps, unit_m=unit_m, skeleton=skeleton)
    # the stored reference of the converted joints (docs/store.md); none: the file's channels
    angles = no_joints() if reference is None else reference_from_json(reference)
    return mid, analyse_motion(motion, params, pos_m, angles), None
