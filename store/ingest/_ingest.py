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
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis import (
    DEFAULT_EPS_DX_POSITION_M,
    MotionLibError,
    ParseError,
    SMSRParams,
)

from ..library import Catalog, PreparedMotion
from ..library._hashes import KnownContent
from ._prepare import (  # noqa: F401 - re-exported: the ingest's per-file half
    FK_STRIDE,
    FPS_TOLERANCE,
    HAND_ROLES,
    UNITS_STRIDE,
    IngestOptions,
    _size,
    analyse,
    analyze_one,
    file_hash,
    hand_effectors,
    prepare_file,
    prepare_motion,
    resolve_units,
    subsample_pose,
    work_chunk,
    worker_state,
)

if TYPE_CHECKING:
    from ..library._frames import FramesStore

#: Extensions a folder walk picks up; ``.asf`` is a skeleton (read with its ``.amc``).
_WALK_SKIP = {".asf"}
#: At most this many files per worker task; a task's motions share one frames file and
#: are committed in one transaction.
BATCH_MOTIONS = 64
#: The writer commits when it holds BATCH_MOTIONS motions (CLUSTER_COMMIT_MOTIONS in a
#: cluster ingest) or this long after its last commit.
COMMIT_SECONDS = 0.5
CLUSTER_COMMIT_MOTIONS = 256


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


#: A pool worker's ingest or re-analysis state (set by its initializer).
_STATE: dict[str, Any] = {}


def _init_worker(options: IngestOptions, known: KnownContent, frames: FramesStore) -> None:
    # the writer (this process's parent, or this process) makes the frames files durable
    _STATE.update(worker_state(options, known, frames, durable=False))


def _work_chunk(chunk: list[tuple[Path, int]]) -> list[tuple[str, Path, Any, int]]:
    return work_chunk(chunk, _STATE)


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
    from ..library._frames import _S3

    gc.enable()  # forked while the writer had it paused (see _results)
    _die_with_parent()
    _keep_freed_memory()
    # a forked worker makes its own S3 client: the writer's pooled connections are
    # sockets the two processes would otherwise share
    _S3.clear()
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
    inherit instead of loading it each; its result is handed over once they are forked,
    so that the caller's handling of it (the writer's first commit) overlaps their work.
    Once a process is warm, the workers are forked first and start on the rest while
    this process does the first item (5-15 ms of pool start-up hidden).  With
    ``teardown`` given, the pool is shut down by a thread appended to it once every
    result is in (stopping and joining the workers takes 5-13 ms, which then overlaps
    the caller's last commit); the caller joins it.  An interrupted iteration terminates
    the pool at once.
    """
    if not items:
        return
    rest = items[1:]
    parallel = jobs > 1 and len(rest) > 1
    warm = func in _WARMED
    first_here = not (parallel and warm)  # the first item before the pool is forked
    # Until the workers exist, the cyclic collector is paused: a fresh process's first item
    # loads the compiled kernels and the readers (hundreds of thousands of objects that
    # live until exit), and each collection walked them again (80 ms of CPU of a one-file
    # ingest's 1.3 s start-up, measured by gc callbacks; nothing was collected).
    collecting = gc.isenabled()
    gc.disable()
    try:
        initializer(*initargs)
        first = func(items[0]) if first_here else None
        pool = _pool(min(jobs, len(rest)), initializer, initargs) if parallel else None
    finally:
        if collecting:
            gc.enable()
    if first_here:
        _WARMED.add(func)
    if pool is None:
        yield first
        for item in rest:
            yield func(item)
        return
    try:
        results = pool.imap_unordered(func, rest, chunksize=1)
        # the workers start on the rest while the caller takes the first result (in a
        # fresh process: the writer's first commit) or while this process does it
        yield first if first_here else func(items[0])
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
           on_progress: Callable[[int, int], None] | None = None,
           batch_motions: int = BATCH_MOTIONS, cluster: Any = None,
           body_map: str | Path | dict | None = None) -> IngestResult:
    """Ingest files and folders into ``lib``; see the module docstring.

    ``body_map`` (a JSON file or dict ``{landmark: joint}``) overrides or completes the
    joint-naming rules of every file's skeleton and is stored with it (docs/body.md).

    ``on_progress(files_done, bytes_done)`` is called after each worker chunk.
    ``cluster`` (``"tcp://HOST:PORT"``, ``"local:N"`` or a ``distributed.Client``) runs
    the per-file work on a Dask cluster instead of local worker processes (``jobs`` is
    then ignored); this process stays the one catalog writer (see docs/cluster.md).
    """
    if body_map:
        from retarget.body._landmarks import read_body_map

        body_map = read_body_map(body_map)
    if cluster is not None:
        from ._cluster import connect

        with connect(cluster) as client:
            return _ingest(lib, paths, metadata, jobs, units, up, on_progress, batch_motions,
                           client, body_map=body_map or None)
    return _ingest(lib, paths, metadata, jobs, units, up, on_progress, batch_motions, None,
                   body_map=body_map or None)


def _ingest(lib: Catalog, paths: Sequence[str | Path], metadata: str | Path | None,
            jobs: int | None, units: str | None, up: str | None,
            on_progress: Callable[[int, int], None] | None, batch_motions: int,
            client: Any, body_map: dict[str, str] | None = None) -> IngestResult:
    start = time.perf_counter()
    result = IngestResult()
    meta = read_metadata(metadata) if metadata else {}
    files, missing = collect_paths(paths, exclude=[metadata] if metadata else [])
    result.failed.extend(missing)
    pid, params, pos_m = lib.param_set()
    options = IngestOptions(params=params, param_set_id=pid, eps_dx_position_m=pos_m,
                            units=units, up=up, metadata=meta, body_map=body_map)
    known = lib.known_content()
    if client is not None:
        from ._cluster import threads

        jobs = threads(client)
    else:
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
    if client is not None:
        from ._cluster import ingest_results

        results = ingest_results(client, chunks, options, known, lib.frames_store)
    else:
        results = _results(_work_chunk, chunks, jobs, _init_worker,
                           (options, known, lib.frames_store), teardown)
    try:
        # A cluster's results come in faster than one writer commits them: a transaction
        # of 256 motions commits ~20 % more per second than one of 64 (bench_cluster.py).
        commit_at = batch_motions if client is None else max(batch_motions,
                                                              CLUSTER_COMMIT_MOTIONS)
        _gather(results, result, pending, seen_hashes, lib, commit, commit_at, on_progress)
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
def _init_analyze(frames: FramesStore, params: SMSRParams, pos_m: float) -> None:
    from ..library._frames import FrameReader

    _STATE["reader"] = FrameReader(frames)
    _STATE["params"] = params
    _STATE["pos_m"] = pos_m


def _analyze_one(task: tuple) -> tuple[int, Any, Any]:
    return analyze_one(task, _STATE["reader"], _STATE["params"], _STATE["pos_m"])


def analyze(lib: Catalog, params: SMSRParams, *, eps_dx_position_m: float = DEFAULT_EPS_DX_POSITION_M,
            jobs: int | None = None, on_progress: Callable[[int, int], None] | None = None,
            batch_motions: int = 256, cluster: Any = None) -> dict[str, Any]:
    """Re-analyse every stored motion from its stored frames into a parameter set.

    Resumes an interrupted run with the same thresholds; otherwise makes a new set,
    which becomes the current one when complete.  ``cluster`` as for :func:`ingest`
    (the workers read the frames from the library's frames store).  Returns
    ``{"param_set", "analysed", "resumed", "seconds", "damaged"}``: a motion whose frames
    fail their checks is listed in ``damaged`` (``{"id", "name", "file", "problem",
    "error"}``) and the set stays incomplete (the other motions are analysed and
    committed); after ``motionlib repair``, the same command finishes it.  Motions
    ``repair`` marked damaged are left out (docs/integrity.md).
    """
    if cluster is not None:
        from ._cluster import connect

        with connect(cluster) as client:
            return _analyze(lib, params, eps_dx_position_m, jobs, on_progress, batch_motions,
                            client)
    return _analyze(lib, params, eps_dx_position_m, jobs, on_progress, batch_motions, None)


def _analyze(lib: Catalog, params: SMSRParams, eps_dx_position_m: float, jobs: int | None,
             on_progress: Callable[[int, int], None] | None, batch_motions: int,
             client: Any) -> dict[str, Any]:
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
    # one representation per joint (docs/store.md): motions stored before the rule get
    # their references first (a variant its source's), then every motion is analysed
    # with its own; a converted motion's task carries its skeleton and reference
    from ..library._angles import fill_angle_references

    fill_angle_references(lib)
    skeletons: dict[int, Any] = {}

    def angles_of(skeleton_id: int | None, n_joints: int | None, reference: str | None) -> tuple:
        if not n_joints or skeleton_id is None:
            return None, None
        if skeleton_id not in skeletons:
            skeletons[skeleton_id] = lib._skeleton(skeleton_id)
        return skeletons[skeleton_id], reference

    # a motion marked damaged (its frames could not be restored) is not analysed: its
    # frames would fail their digest; ``check`` and ``repair`` report it
    tasks = [(*r[:7], [tuple(c) for c in r[7]], *angles_of(r[8], r[9], r[10])) for r in lib.con.execute(
        """
        SELECT m.id, m.name, m.frames_file, m.frames_row_group, d.digest, m.fps, m.unit_m,
               list([n.name, n.joint, n.kind, n.axis] ORDER BY c.idx), m.skeleton_id, a.n_joints,
               a.reference
        FROM motions m JOIN channels c ON c.motion_id = m.id JOIN channel_names n ON n.id = c.name_id
        LEFT JOIN frame_digests d ON d.motion_id = m.id
        LEFT JOIN angle_references a ON a.motion_id = m.id
        WHERE NOT EXISTS (SELECT 1 FROM structures s WHERE s.param_set_id = ? AND s.motion_id = m.id)
          AND NOT EXISTS (SELECT 1 FROM damaged_motions x WHERE x.motion_id = m.id)
        GROUP BY ALL ORDER BY m.frames_file, m.frames_row_group
        """, [pid]).fetchall()]
    if client is not None:
        from ._cluster import analyze_results

        results = analyze_results(client, tasks, lib.frames_store, params, eps_dx_position_m)
    else:
        jobs = default_jobs() if jobs is None else max(1, int(jobs))
        results = _results(_analyze_one, tasks, jobs, _init_analyze,
                           (lib.frames_store, params, eps_dx_position_m))
    pending: list[tuple[int, Any]] = []
    done = 0
    damaged: list[dict[str, Any]] = []
    for mid, structure, error in results:
        if error is not None:
            damaged.append({"id": mid, "name": error.name, "file": error.file,
                            "problem": error.problem, "error": str(error)})
            continue
        pending.append((mid, structure))
        done += 1
        if len(pending) >= batch_motions:
            lib.add_structures(pid, pending)
            pending.clear()
        if on_progress is not None:
            on_progress(done, len(tasks))
    lib.add_structures(pid, pending)
    if not damaged:
        lib.con.execute("UPDATE param_sets SET complete = true WHERE id = ?", [pid])
    return {"param_set": pid, "params": params.as_dict(), "eps_dx_position_m": eps_dx_position_m,
            "analysed": done, "resumed": resumed, "seconds": time.perf_counter() - start,
            "damaged": sorted(damaged, key=lambda d: d["id"])}
