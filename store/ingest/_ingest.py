"""Ingest and re-analysis: worker processes parse and analyse, one writer commits.

``ingest(lib, paths)`` walks files and folders, hashes each file in a worker (a file
whose content hash is already current in the library is skipped without parsing),
parses it, drops the converter's T-pose frame, applies the metadata CSV (the CSV's
true frame rate wins), resolves units, runs SMSR under the library's current parameter
set and computes the final hand positions in the task frame.  The parent process is
the only writer: it commits finished motions in batches (:meth:`Catalog.commit_batch`),
each batch atomically.

``analyze(lib, params)`` re-analyses every stored motion from its stored frames into a
parameter set (new, or an interrupted one it resumes).
"""

from __future__ import annotations

import csv
import gc
import hashlib
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis import (
    DEFAULT_PARAMS,
    DEFAULT_POSITION_EPS_M,
    MotionLibError,
    ParseError,
    SMSRParams,
)
from retarget import Channel, Motion

from ..library import Catalog
from ..library._checkpoint import checkpoint
from ._analyse import analyse_motion, resolve_skip_frames

if TYPE_CHECKING:
    from ..library import CatalogRows

#: Extensions a folder walk picks up; ``.asf`` is a skeleton (read with its ``.amc``).
_WALK_SKIP = {".asf"}
#: At most this many files per worker task; a task's motions share one frames file and
#: are committed in one transaction.
BATCH_MOTIONS = 64
#: The writer commits when it holds BATCH_MOTIONS motions or this long after its last commit.
COMMIT_SECONDS = 0.5
HAND_ROLES = ("right_hand", "left_hand")
#: Relative difference from which a metadata frame rate replaces the file's.
FPS_TOLERANCE = 1e-3


@dataclass(frozen=True)
class PreparedMotion:
    """A parsed and analysed motion ready for :meth:`Catalog.commit_batch` (picklable)."""

    #: None once the worker wrote the frames and reduced it to ``catalog`` (see _slim)
    motion: Motion | None
    structure: Any  # analysis.MotionStructure under ``param_set_id`` (or None)
    param_set_id: int | None
    content_hash: str
    origin: str = "file"
    source_path: str | None = None
    file_size: int | None = None
    file_fps: float | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    #: ``(role, joint, x_m, y_m, z_m)`` in the task frame.
    effectors: tuple[tuple[str, str, float, float, float], ...] = ()
    segment_map: dict[str, str] = field(default_factory=dict)
    variant: dict[str, Any] | None = None
    #: Set when a worker already wrote the frames: the motion id it used and
    #: ``(frames file, row group)``; otherwise the writer allocates and writes them.
    motion_id: int | None = None
    frames: tuple[str, int] | None = None
    #: The catalog rows, computed by the worker (see _slim).
    catalog: CatalogRows | None = None

    @property
    def name(self) -> str:
        return self.motion.name if self.motion is not None else self.catalog.name


@dataclass(frozen=True)
class IngestOptions:
    params: SMSRParams = DEFAULT_PARAMS
    param_set_id: int | None = None
    eps_dx_position_m: float = DEFAULT_POSITION_EPS_M
    units: str | None = None
    up: str | None = None
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    skip_frames: str | int = "auto"
    #: ``{landmark: joint}`` over the naming rules, stored with each skeleton
    body_map: dict[str, str] | None = None


@dataclass
class IngestResult:
    ingested: int = 0
    skipped: int = 0
    failed: list[dict[str, str]] = field(default_factory=list)
    motions: list[int] = field(default_factory=list)
    skipped_motions: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    bytes: int = 0
    seconds: float = 0.0

    @property
    def exit_code(self) -> int:
        return 1 if self.failed else 0


# ------------------------------------------------------------------ analysis bits
def analyse(motion: Motion, params: SMSRParams, eps_dx_position_m: float = DEFAULT_POSITION_EPS_M):
    """SMSR of every channel (rotation eps_dx in degrees, translations 1 cm in file units)."""
    return analyse_motion(motion, params, eps_dx_position_m)


#: Forward kinematics for the task frame runs on every FK_STRIDE-th frame (plus the last).
FK_STRIDE = 4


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
                   ) -> tuple[tuple, dict[str, str], list[str]]:
    """Final right/left hand positions in the task frame, the role map and notes.

    A motion without a skeleton (a joint-angle table) has no effectors; the note says so.
    """
    if motion.skeleton is None:
        return (), {}, ["no effector positions: the motion has no skeleton"]
    from retarget import final_effector_task_m, find_effector

    try:
        pose, frame = _pose_and_frame(motion, sub)
    except MotionLibError as e:
        return (), {}, [f"no effector positions: {e}"]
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
    return tuple(rows), roles, notes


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
                   eps_dx_position_m: float = DEFAULT_POSITION_EPS_M, structure: Any = None,
                   metadata: dict[str, Any] | None = None, origin: str = "file",
                   content_hash: str | None = None, file_size: int | None = None,
                   source_path: str | None = None, file_fps: float | None = None,
                   notes: Sequence[str] = (), sub: tuple[np.ndarray, Any] | None = None
                   ) -> PreparedMotion:
    """Analyse ``motion`` (unless ``structure`` is given) and compute its effectors."""
    if structure is None:
        structure = analyse(motion, params, eps_dx_position_m)
    elif tuple(structure.names) != motion.channel_names:
        raise MotionLibError(f"{motion.name}: structure channels do not match the motion's")
    effectors, roles, eff_notes = hand_effectors(motion, sub)
    if content_hash is None:
        content_hash = hashlib.sha256(np.ascontiguousarray(motion.values).tobytes()).hexdigest()
    return PreparedMotion(
        motion=motion, structure=structure, param_set_id=param_set_id, content_hash=content_hash,
        origin=origin, source_path=source_path, file_size=file_size, file_fps=file_fps,
        metadata=dict(metadata or {}), notes=tuple(notes) + tuple(eff_notes), effectors=effectors,
        segment_map=roles)


# ------------------------------------------------------------------- metadata CSV
def _pick(header: list[str], *names: str) -> int | None:
    low = [h.strip().lower() for h in header]
    for n in names:
        if n in low:
            return low.index(n)
    return None


def read_metadata(path: str | Path) -> dict[str, dict[str, Any]]:
    """Metadata keyed by file stem from a CSV.

    Accepts CMU's trial index (``Subject, Trial #, Motion Description, framerate``; stem
    ``02_06``) or any CSV with a ``stem``/``name``/``file`` column and optional
    ``subject``, ``trial``, ``description``, ``category``, ``fps``/``framerate``.
    ``category`` defaults to the description's text before ``" - "``.
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise MotionLibError(f"cannot read metadata {path}: {e.strerror}") from None
    if not rows:
        raise ParseError(str(path), 1, "empty metadata CSV")
    header = rows[0]
    i_stem = _pick(header, "stem", "name", "file")
    i_subj = _pick(header, "subject")
    i_trial = _pick(header, "trial #", "trial")
    i_desc = _pick(header, "motion description", "description")
    i_cat = _pick(header, "category")
    i_fps = _pick(header, "framerate", "fps", "frame rate")
    if i_stem is None and (i_subj is None or i_trial is None):
        raise ParseError(str(path), 1, "metadata CSV needs a 'stem' column or 'Subject' and "
                                       f"'Trial #' columns; header is {header}")
    out: dict[str, dict[str, Any]] = {}
    for line, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue

        def cell(i: int | None, row: list[str] = row) -> str | None:
            return row[i].strip() if i is not None and i < len(row) and row[i].strip() else None

        subject, trial = cell(i_subj), cell(i_trial)
        if i_stem is not None:
            stem = cell(i_stem)
            if stem is None:
                raise ParseError(str(path), line, "empty stem")
            stem = Path(stem).stem
        else:
            try:
                stem = f"{int(subject):02d}_{int(trial):02d}"
            except (TypeError, ValueError):
                raise ParseError(str(path), line, f"subject {subject!r} / trial {trial!r} are not "
                                                  "integers") from None
        desc = cell(i_desc)
        entry: dict[str, Any] = {"subject": subject, "trial": trial, "description": desc,
                                 "category": cell(i_cat) or (desc.split(" - ")[0].strip()
                                                             if desc else None)}
        fps = cell(i_fps)
        if fps is not None:
            try:
                entry["fps"] = float(fps)
            except ValueError:
                raise ParseError(str(path), line, f"frame rate {fps!r} is not a number") from None
            if not (np.isfinite(entry["fps"]) and entry["fps"] > 0):
                raise ParseError(str(path), line, f"frame rate {fps!r} must be positive")
        out[stem] = entry
    return out


# ------------------------------------------------------------------ file workers
def collect_paths(paths: Iterable[str | Path], exclude: Iterable[str | Path] = ()
                  ) -> tuple[list[Path], list[dict[str, str]]]:
    """Files to ingest (folders walked recursively, sorted) and paths that do not exist."""
    from ..formats import SUPPORTED_EXTENSIONS

    skip = {Path(p).resolve() for p in exclude}
    files: list[Path] = []
    missing: list[dict[str, str]] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            for f in sorted(p.rglob("*")):
                if (f.is_file() and f.suffix.lower() in SUPPORTED_EXTENSIONS
                        and f.suffix.lower() not in _WALK_SKIP and f.resolve() not in skip):
                    files.append(f.resolve())
        elif p.is_file():
            files.append(p.resolve())
        else:
            missing.append({"path": str(p), "error": "no such file or directory"})
    seen: set[Path] = set()
    unique = [f for f in files if not (f in seen or seen.add(f))]
    return unique, missing


def file_hash(path: Path) -> tuple[str, int]:
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    return h.hexdigest(), size


def _read_and_hash(path: Path) -> tuple[str, int, bytes | None]:
    """Content hash and size; a BVH file's bytes too, which its reader then takes
    rather than reading the file a second time."""
    if path.suffix.lower() != ".bvh":
        return (*file_hash(path), None)
    from ..formats._common import read_bytes

    raw = read_bytes(path)
    return hashlib.sha256(raw).hexdigest(), len(raw), raw


def prepare_file(path: Path, options: IngestOptions, known: frozenset[str] = frozenset()
                 ) -> tuple[str, Any]:
    """Parse and analyse one file: ``("ok", PreparedMotion)`` or ``("skip", hash)``."""
    from ..formats import bvh, load

    content_hash, size, raw = _read_and_hash(path)
    if content_hash in known:
        return "skip", content_hash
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
        eps_dx_position_m=options.eps_dx_position_m, metadata=meta, content_hash=content_hash,
        file_size=size, source_path=str(path), file_fps=file_fps, notes=notes, sub=sub)
    return "ok", prepared


def _apply_body_map(motion: Motion, body_map: dict[str, str] | None) -> tuple[Motion, list[str]]:
    """The motion with the user's body map on its skeleton, and notes on the landmarks
    (found only by the chain, topology, a mirrored rest pose)."""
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


_STATE: dict[str, Any] = {}


def _init_worker(options: IngestOptions, known: frozenset[str], lib_path: Path) -> None:
    _STATE["options"] = options
    _STATE["known"] = known
    _STATE["lib_path"] = lib_path


def _work(path: Path) -> tuple[str, Path, Any, int]:
    checkpoint("prepare")
    try:
        status, value = prepare_file(path, _STATE["options"], _STATE["known"])
    except MotionLibError as e:
        return "fail", path, str(e), _size(path)
    except Exception as e:  # noqa: BLE001 - one file's bug must not abort a large ingest
        return "fail", path, f"{path}: {type(e).__name__}: {e}", _size(path)
    size = value.file_size if status == "ok" else _size(path)
    return status, path, value, size or 0


def _work_chunk(chunk: list[tuple[Path, int]]) -> list[tuple[str, Path, Any, int]]:
    """Prepare a chunk of files and write their frames into one Parquet file.

    Encoding the frames here, in the worker, keeps the single writer free for the
    catalog.  The file is an orphan until the writer commits the chunk's motions.
    """
    from ..library._frames import motion_table, write_batch

    results = [_work(path) for path, _ in chunk]
    ok = [(i, mid) for i, ((_, mid), r) in enumerate(zip(chunk, results)) if r[0] == "ok"]
    if ok:
        name = write_batch(_STATE["lib_path"], [
            motion_table(mid, results[i][2].motion.times, results[i][2].motion.values)
            for i, mid in ok])
        for rg, (i, mid) in enumerate(ok):
            status, path, value, size = results[i]
            results[i] = (status, path, _slim(replace(value, motion_id=mid, frames=(name, rg))), size)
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


def _die_with_parent() -> None:
    """Ask Linux to kill this worker when the writer dies (kill -9 leaves no orphans)."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


#: glibc ``mallopt`` parameters and the value a worker sets (see _keep_freed_memory).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _WORKER_MALLOC_BYTES = -1, -3, 256 << 20


def _keep_freed_memory() -> None:
    """Let a worker's freed arrays stay in its heap for the next file (glibc only).

    By default glibc serves every block above 128 KiB by a fresh ``mmap`` and returns it
    on free, so each file's sample arrays are page-faulted and zeroed anew; a new
    worker has not yet raised that threshold the way a long-lived process does.
    Keeping blocks up to 256 MiB in the heap cut a worker's CPU time for the 31 BVH
    files of shared/data from 254 to 230 ms (median of 6 forked runs each).  A worker's
    heap then stays at its peak until it exits at the end of the ingest.
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(_M_MMAP_THRESHOLD, _WORKER_MALLOC_BYTES)
        libc.mallopt(_M_TRIM_THRESHOLD, _WORKER_MALLOC_BYTES)
    except (OSError, AttributeError):  # not glibc: keep its defaults
        pass


def _worker_init(initializer: Callable, initargs: tuple) -> None:
    _die_with_parent()
    _keep_freed_memory()
    initializer(*initargs)


def _pool(jobs: int, initializer: Callable, initargs: tuple) -> Any:
    # fork where available: the workers inherit the writer's imported and JIT-warmed
    # code (a fresh interpreter needs ~2 s to import numba, scipy and the readers).  The
    # children never touch the writer's DuckDB connection (POSIX record locks are not
    # inherited, and Pool workers leave through os._exit without closing it).
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    ctx = mp.get_context(method)
    if method == "fork":
        # Move the writer's objects out of the collector's reach first: otherwise every
        # garbage collection in a child touches their headers and copies the whole
        # inherited heap page by page (copy-on-write), which cost the workers ~35 % CPU.
        # The parent unfreezes once the workers exist, so its own garbage stays collectable.
        gc.freeze()
    try:
        return ctx.Pool(jobs, initializer=_worker_init, initargs=(initializer, initargs))
    finally:
        if method == "fork":
            gc.unfreeze()


#: Task functions that have run in this process: its imports and compiled kernels are
#: loaded, so workers forked from it start warm.
_WARMED: set[Callable] = set()


def _results(func: Callable, items: Sequence, jobs: int, initializer: Callable,
             initargs: tuple, teardown: list[threading.Thread] | None = None) -> Iterator:
    """``func`` over ``items``, in worker processes when ``jobs > 1``.

    The first item is done in this process.  In a fresh process it runs before the
    workers are forked: it loads the code (imports, numba caches) that they then
    inherit instead of loading it each.  Once a process is warm, the workers are forked
    first and start on the rest while this process does the first item (5-15 ms of
    pool start-up hidden).  With ``teardown`` given, the pool is shut down by a thread
    appended to it once every result is in (stopping and joining the workers takes
    5-13 ms, which then overlaps the caller's last commit); the caller joins it.  An
    interrupted iteration terminates the pool at once.
    """
    if not items:
        return
    initializer(*initargs)
    rest = items[1:]
    parallel = jobs > 1 and len(rest) > 1
    warm = func in _WARMED
    if not (parallel and warm):
        yield func(items[0])
        _WARMED.add(func)
    if not parallel:
        for item in rest:
            yield func(item)
        return
    pool = _pool(min(jobs, len(rest)), initializer, initargs)
    try:
        results = pool.imap_unordered(func, rest, chunksize=1)
        if warm:
            yield func(items[0])
        for i, result in enumerate(results, start=1):
            if i == len(rest) and teardown is not None:
                # every task is done: the workers can go while the caller commits
                thread = threading.Thread(target=pool.terminate, name="motionlib-pool-teardown")
                thread.start()
                teardown.append(thread)
            yield result
    finally:
        if teardown is None or not teardown:
            pool.terminate()


def default_jobs() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else (os.cpu_count() or 1))


#: Guided chunking: a chunk takes the bytes left / (CHUNK_SHARE x workers), and at
#: least MIN_CHUNK_BYTES (a chunk has a fixed cost: a frames file, two fsyncs, a result).
#: On the 31 BVH files with 2 workers: medians of 12 ingests 217 ms at 1.5, 232 ms at
#: 3, 225 ms with the fixed-size chunks used before (noise about +-10 ms).
CHUNK_SHARE = 1.5
MIN_CHUNK_BYTES = 1 << 20
#: A worker holds its whole chunk in memory until it writes the chunk's frames file, so
#: a chunk of a large ingest stops at this many source bytes (besides BATCH_MOTIONS files).
MAX_CHUNK_BYTES = 128 << 20


def _chunks(items: list[tuple[Path, int]], jobs: int, max_files: int) -> list[list[tuple[Path, int]]]:
    """Worker tasks: the smallest file alone first (it warms the writer process, whose
    state forked workers inherit), then the rest largest first in chunks that shrink
    as the bytes left shrink (guided self-scheduling), so that the workers run out of
    work at nearly the same time: a large chunk at the end would leave a core idle.
    A chunk has at most ``max_files`` files and MAX_CHUNK_BYTES source bytes."""
    if not items:
        return []
    sized = sorted(((it, _size(it[0])) for it in items), key=lambda x: x[1])
    chunks: list[list[tuple[Path, int]]] = [[sized[0][0]]]
    left = sum(size for _, size in sized[1:])
    current: list[tuple[Path, int]] = []
    current_bytes = 0

    def target_bytes() -> float:
        return min(MAX_CHUNK_BYTES, max(MIN_CHUNK_BYTES, left / (jobs * CHUNK_SHARE)))

    target = target_bytes()
    for item, size in reversed(sized[1:]):
        current.append(item)
        current_bytes += size
        if current_bytes >= target or len(current) >= max_files:
            chunks.append(current)
            left -= current_bytes
            current, current_bytes = [], 0
            target = target_bytes()
    if current:
        chunks.append(current)
    return chunks


def ingest(lib: Catalog, paths: Sequence[str | Path], *, metadata: str | Path | None = None,
           jobs: int | None = None, units: str | None = None, up: str | None = None,
           body_map: str | Path | dict | None = None, on_progress: Callable[[int, int], None] | None = None,
           batch_motions: int = BATCH_MOTIONS) -> IngestResult:
    """Ingest files and folders into ``lib``; see the module docstring.

    ``on_progress(files_done, bytes_done)`` is called after each file.
    """
    start = time.perf_counter()
    result = IngestResult()
    meta = read_metadata(metadata) if metadata else {}
    files, missing = collect_paths(paths, exclude=[metadata] if metadata else [])
    result.failed.extend(missing)
    pid, params, pos_m = lib.param_set()
    if body_map:
        from retarget._body import read_body_map

        body_map = read_body_map(body_map)
    options = IngestOptions(params=params, param_set_id=pid, eps_dx_position_m=pos_m,
                            units=units, up=up, metadata=meta, body_map=body_map or None)
    known = frozenset(lib.known_hashes())
    jobs = default_jobs() if jobs is None else max(1, int(jobs))
    # Ids are reserved up front so workers can write frames under their final ids
    # (a skipped or failed file leaves a gap in the sequence, which is harmless).
    ids = lib._next_ids("motions_id_seq", len(files))
    chunks = _chunks(list(zip(files, ids)), jobs, batch_motions)

    seen_hashes: set[str] = set()
    pending: list[PreparedMotion] = []

    def commit() -> None:
        if pending:
            result.motions.extend(lib.commit_batch(pending))
            result.ingested += len(pending)
            for p in pending:
                result.notes.extend(f"{p.name}: {n}" for n in p.notes
                                    if n.startswith("frame rate"))
            pending.clear()

    teardown: list[threading.Thread] = []
    results = _results(_work_chunk, chunks, jobs, _init_worker, (options, known, lib.path),
                       teardown)
    try:
        _gather(results, result, pending, seen_hashes, lib, commit, batch_motions, on_progress)
        commit()
    finally:
        results.close()  # an interrupted run stops its workers here
        for thread in teardown:
            thread.join()
    result.seconds = time.perf_counter() - start
    return result


def _gather(results: Iterator, result: IngestResult, pending: list[PreparedMotion],
            seen_hashes: set[str], lib: Catalog, commit: Callable[[], None], batch_motions: int,
            on_progress: Callable[[int, int], None] | None) -> None:
    """Sort the workers' results into ``result`` and ``pending``, committing as it goes."""
    done = 0
    last_commit = time.monotonic()
    for n_chunks, chunk_results in enumerate(results, start=1):
        if n_chunks == 2:
            # the first worker chunk is in and the writer is idle until the next: read the
            # catalog's dictionaries now rather than at the first commit
            lib._load_caches()
        for status, path, value, nbytes in chunk_results:
            done += 1
            result.bytes += nbytes
            if status == "fail":
                result.failed.append({"path": str(path), "error": value})
            elif status == "skip" or value.content_hash in seen_hashes:
                # (a duplicate's row group stays unreferenced in its chunk's file)
                result.skipped += 1
                h = value if status == "skip" else value.content_hash
                mid = lib.motion_for_hash(h)
                if mid is not None:
                    result.skipped_motions.append(mid)
            else:
                seen_hashes.add(value.content_hash)
                pending.append(value)
        # A commit has a fixed cost (~10 statements, a WAL sync): gather several chunks.
        if len(pending) >= batch_motions or time.monotonic() - last_commit > COMMIT_SECONDS:
            commit()
            last_commit = time.monotonic()
        if on_progress is not None:
            on_progress(done, result.bytes)


# ------------------------------------------------------------------ re-analysis
def _init_analyze(lib_path: Path, params: SMSRParams, pos_m: float) -> None:
    from ..library._frames import FrameReader

    _STATE["reader"] = FrameReader(lib_path)
    _STATE["params"] = params
    _STATE["pos_m"] = pos_m


def _analyze_one(task: tuple) -> tuple[int, Any]:
    mid, name, frames_file, row_group, fps, unit_m, channels = task
    times, values = _STATE["reader"].read(frames_file, row_group, mid)
    motion = Motion(name=name, channels=tuple(Channel(*c) for c in channels), values=values,
                    times=times, fps=fps, unit_m=unit_m)
    return mid, analyse(motion, _STATE["params"], _STATE["pos_m"])


def analyze(lib: Catalog, params: SMSRParams, *, eps_dx_position_m: float = DEFAULT_POSITION_EPS_M,
            jobs: int | None = None, on_progress: Callable[[int, int], None] | None = None,
            batch_motions: int = 256) -> dict[str, Any]:
    """Re-analyse every stored motion from its stored frames into a parameter set.

    Resumes an interrupted run with the same thresholds; otherwise makes a new set,
    which becomes the current one when complete.  Returns ``{"param_set", "analysed",
    "resumed", "seconds"}``.
    """
    from analysis import ANALYSIS_VERSION

    start = time.perf_counter()
    row = lib.con.execute(
        "SELECT id FROM param_sets WHERE NOT complete AND eps_slope = ? AND eps_time = ? AND "
        "eps_dx = ? AND eps_dx_position_m = ? AND analysis_version = ? ORDER BY id DESC LIMIT 1",
        [params.eps_slope, params.eps_time, params.eps_dx, eps_dx_position_m,
         ANALYSIS_VERSION]).fetchone()
    resumed = row is not None
    pid = int(row[0]) if resumed else lib.create_param_set(
        params, eps_dx_position_m=eps_dx_position_m, complete=False,
        note="motionlib analyze")
    tasks = [(r[0], r[1], r[2], r[3], r[4], r[5], [tuple(c) for c in r[6]]) for r in lib.con.execute(
        """
        SELECT m.id, m.name, m.frames_file, m.frames_row_group, m.fps, m.unit_m,
               list([n.name, n.joint, n.kind, n.axis] ORDER BY c.idx)
        FROM motions m JOIN channels c ON c.motion_id = m.id JOIN channel_names n ON n.id = c.name_id
        WHERE NOT EXISTS (SELECT 1 FROM structures s WHERE s.param_set_id = ? AND s.motion_id = m.id)
        GROUP BY ALL ORDER BY m.frames_file, m.frames_row_group
        """, [pid]).fetchall()]
    jobs = default_jobs() if jobs is None else max(1, int(jobs))
    pending: list[tuple[int, Any]] = []
    done = 0
    for mid, structure in _results(_analyze_one, tasks, jobs, _init_analyze,
                                   (lib.path, params, eps_dx_position_m)):
        pending.append((mid, structure))
        done += 1
        if len(pending) >= batch_motions:
            lib.add_structures(pid, pending)
            pending.clear()
        if on_progress is not None:
            on_progress(done, len(tasks))
    lib.add_structures(pid, pending)
    lib.con.execute("UPDATE param_sets SET complete = true WHERE id = ?", [pid])
    return {"param_set": pid, "params": params.as_dict(), "eps_dx_position_m": eps_dx_position_m,
            "analysed": done, "resumed": resumed, "seconds": time.perf_counter() - start}
