"""``motionlib repair``: restore damaged motions from their source files (docs/integrity.md).

For each motion ``check`` finds damaged:

- a motion ingested from a file whose source still exists with the content hash recorded
  at ingest is re-read: the same frame transforms as at ingest (skipped leading frames,
  a metadata frame rate rescaling the times) give times and values whose digest must
  equal the catalog's, i.e. the frames are bit for bit those stored at commit time.  They
  go into a new frames file, and one transaction points the motion (same id; its
  channels, structures, effectors and variants are untouched) at it;
- any other motion is marked damaged (``damaged_motions``): it stays in the catalog with
  its metadata and structures, leaves query results (ls, search, similar, retrieval) and
  shows the note in ``show``.  Nothing is deleted.  A variant (MoM, vary) has no source
  file: its frames existed only in the library, so it cannot be restored, only derived
  again from its source motion.

A frames file no motion references any more after the repair (all its motions restored)
is moved to ``<lib>/quarantine/``, not deleted (an unreferenced file in ``frames/`` would be
deleted as an orphan by the next writer).  Damaged indexes are rebuilt.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from analysis import MotionLibError

from ..library import _frames, _hashes
from ..library._catalog import Catalog
from ._check import CheckReport, check_open

QUARANTINE_DIR = "quarantine"


@dataclass(frozen=True)
class RepairReport:
    """What ``repair`` did; ``ok`` when nothing is left damaged."""

    library: str
    #: ``{"id", "name", "file", "source"}``: restored bit for bit (``file``: the new frames file)
    restored: tuple[dict[str, Any], ...]
    #: ``{"id", "name", "file", "problem"}``: marked damaged (``problem`` says why it could
    #: not be restored)
    damaged: tuple[dict[str, Any], ...]
    #: notes on variants of damaged motions
    variants: tuple[str, ...]
    #: indexes rebuilt because check found them damaged
    indexes_rebuilt: tuple[str, ...]
    #: frames files moved to ``quarantine/``
    quarantined: tuple[str, ...]
    #: the check that found the damage
    check: CheckReport

    @property
    def ok(self) -> bool:
        return not self.damaged and self.check.catalog["ok"] and self.check.schema["ok"]

    def as_json(self) -> dict[str, Any]:
        """The ``repair --json`` document (docs/integrity.md)."""
        return {"ok": self.ok, "library": self.library, "restored": list(self.restored),
                "damaged": list(self.damaged), "variants": list(self.variants),
                "indexes_rebuilt": list(self.indexes_rebuilt),
                "quarantined": list(self.quarantined),
                "motions_checked": self.check.motions_checked}


def repair(lib: Catalog, *, on_progress: Callable[[int, int], None] | None = None
           ) -> RepairReport:
    """Check ``lib`` (a writer) and restore or mark every damaged motion; see the module."""
    lib._require_writer()
    report = check_open(lib, on_progress=on_progress)
    if not report.catalog["ok"]:
        raise MotionLibError(
            f"library {lib.path}: the catalog itself is damaged "
            f"({'; '.join(report.catalog['problems'])}); repair restores frames from the "
            "catalog's records, so the catalog must be restored from a backup first")
    restored, unrestorable, notes = [], [], []
    before = {r[0] for r in lib.con.execute("SELECT DISTINCT frames_file FROM motions").fetchall()}
    for d in report.damaged:
        try:
            new_file, source = _restore(lib, d["id"])
        except _CannotRestore as e:
            unrestorable.append({"id": d["id"], "name": d["name"], "file": d["file"],
                                 "problem": f"{d['problem']}; not restored: {e}"})
        else:
            restored.append({"id": d["id"], "name": d["name"],
                             "file": lib.frames_store.location(new_file),
                             "source": source})
        notes.extend(_variant_notes(lib, d["id"], d["name"]))
    if unrestorable:
        lib.mark_damaged([(d["id"], d["problem"]) for d in unrestorable])
    quarantined = _quarantine(lib, before)
    rebuilt = _rebuild_indexes(lib, report)
    return RepairReport(library=str(lib.path), restored=tuple(restored),
                        damaged=tuple(unrestorable), variants=tuple(notes),
                        indexes_rebuilt=tuple(rebuilt), quarantined=tuple(quarantined),
                        check=report)


class _CannotRestore(Exception):
    """Why one motion cannot be restored (becomes part of its damage note)."""


def _restore(lib: Catalog, mid: int) -> tuple[str, str]:
    """Re-read motion ``mid`` from its source, prove it bit for bit, store it; returns
    ``(new frames file, source path)``."""
    row = lib.con.execute(
        "SELECT m.name, m.origin, m.source_path, m.content_hash, m.first_frame, m.fps, "
        "m.file_fps, m.frames_file, d.digest, v.source_motion_id, v.kind FROM motions m "
        "LEFT JOIN frame_digests d ON d.motion_id = m.id "
        "LEFT JOIN variants v ON v.motion_id = m.id WHERE m.id = ?", [mid]).fetchone()
    name, origin, source, content_hash, first_frame, fps, file_fps, old_file, digest, \
        src_mid, kind = row
    if src_mid is not None:
        raise _CannotRestore(
            f"it is a {kind} variant of motion {src_mid}: its frames were computed and existed "
            f"only in the library; derive it again from motion {src_mid}")
    if origin != "file" or not source:
        raise _CannotRestore(f"a motion of origin {origin!r} has no source file")
    path = Path(source)
    if not path.is_file():
        raise _CannotRestore(f"its source file {source} no longer exists")
    if not _hashes.file_matches(path, content_hash):
        raise _CannotRestore(f"its source file {source} changed since it was ingested "
                             "(content hash differs)")
    if digest is None:
        raise _CannotRestore("it has no recorded digest to prove a re-read bit for bit")
    times, values = _frames_from_source(path, first_frame, fps, file_fps)
    if _frames.frames_digest(times, values) != digest:
        raise _CannotRestore(f"re-reading {source} does not reproduce the stored frames bit "
                             "for bit (the reader changed since the ingest?)")
    new_file = _frames.write_batch(lib.frames_store, [_frames.motion_table(mid, times, values)])
    try:
        # the new file decodes, page checksums and digest included, before it is referenced
        lib.frames.read(_frames.FrameRef(mid, name, new_file, 0, digest))
        lib.con.execute("BEGIN TRANSACTION")
        try:
            lib.con.execute("UPDATE motions SET frames_file = ?, frames_row_group = 0 WHERE id = ?",
                            [new_file, mid])
            lib.con.execute("DELETE FROM damaged_motions WHERE motion_id = ?", [mid])
            lib.con.execute("COMMIT")
        except BaseException:
            lib.con.execute("ROLLBACK")
            raise
    except BaseException:
        lib.frames_store.delete(new_file)
        raise
    finally:
        lib.bump_generation()
    lib.frames.forget(old_file)
    return new_file, source


def _frames_from_source(path: Path, first_frame: int, fps: float, file_fps: float | None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Times and values as ingest stored them: the parsed file minus the skipped leading
    frames, times rescaled when a metadata frame rate replaced the file's (the same
    arithmetic as ``prepare_file``; the digest comparison proves the result)."""
    from ..formats import load

    try:
        motion = load(path)
    except MotionLibError as e:
        raise _CannotRestore(f"its source file no longer parses: {e}") from e
    skip = int(first_frame) - int(motion.first_frame)
    if skip < 0 or skip >= motion.n_frames:
        raise _CannotRestore(f"the catalog's first frame {first_frame} is not in {path}")
    motion = motion.drop_frames(skip)
    parsed_fps = float(motion.fps)
    if file_fps is not None and float(fps) != float(file_fps):
        motion = replace(motion, fps=float(fps), times=motion.times * (parsed_fps / float(fps)))
    return motion.times, motion.values


def _variant_notes(lib: Catalog, mid: int, name: str) -> list[str]:
    rows = lib.con.execute(
        "SELECT v.motion_id, m.name, v.kind FROM variants v JOIN motions m ON m.id = v.motion_id "
        "WHERE v.source_motion_id = ? ORDER BY v.motion_id", [mid]).fetchall()
    return [f"variant {vid} ({vname}, {kind} of motion {mid} {name}) keeps its own stored "
            "frames; it is re-derivable only from those stored frames, not from its damaged "
            "source's" for vid, vname, kind in rows]


def _quarantine(lib: Catalog, before: set[str]) -> list[str]:
    """Move frames files the repair left unreferenced into ``<lib>/quarantine/`` (on S3:
    ``<prefix>/quarantine/``, which the orphan sweep does not list)."""
    now = {r[0] for r in lib.con.execute("SELECT DISTINCT frames_file FROM motions").fetchall()}
    store = lib.frames_store
    present = set(store.names())
    moved = []
    for name in sorted((before - now) & present):
        if store.is_s3:
            fs, base = store.filesystem()
            fs.move(f"{base}/{name}", f"{base}/{QUARANTINE_DIR}/{name}")
            moved.append(f"{store.uri}/{QUARANTINE_DIR}/{name}")
            continue
        dst = lib.path / QUARANTINE_DIR
        dst.mkdir(exist_ok=True)
        shutil.move(store.local_dir / name, dst / name)
        moved.append(str(dst / name))
    return moved


def _rebuild_indexes(lib: Catalog, report: CheckReport) -> list[str]:
    """Rebuild the indexes check found damaged (derived data: their files are replaced;
    stale ones rebuild themselves on their next use)."""
    from ..search import _index as _search_index
    from ..search import _matrix as _search_matrix
    from ..simulate import _retrieval

    rebuilt = []
    states = {k: v["state"] for k, v in report.indexes.items()}
    if states.get("search") == "damaged" or states.get("matrix") == "damaged":
        index_dir = lib.path / "index"
        for name in ("search.duckdb", "search.duckdb.wal"):
            (index_dir / name).unlink(missing_ok=True)
        shutil.rmtree(index_dir / _search_matrix.MATRIX_DIR, ignore_errors=True)
        _search_matrix._CACHE.pop(str(index_dir / _search_matrix.MATRIX_DIR), None)
        _search_index.rebuild_search_index(lib)
        rebuilt.append("search")
    if states.get("retrieval") == "damaged":
        _retrieval.index_path(lib.path).unlink(missing_ok=True)
        _retrieval.open_index(lib)
        rebuilt.append("retrieval")
    return rebuilt
