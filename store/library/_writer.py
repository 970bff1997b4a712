"""The library's single writer: one batch of motions in one catalog transaction.

Order of a batch (see docs/store.md, Atomicity): ids from the sequences, the frames
file durable on disk (written here, or by the ingest worker and made durable here:
fsynced and renamed into place), then one DuckDB transaction with every row of every
motion of the batch.  The writer's dictionary
caches learn about a batch only after its COMMIT.

Its input record is :class:`PreparedMotion`, which an ingest worker reduces to its
:class:`CatalogRows` once it wrote the frames (:func:`catalog_rows`).
"""

from __future__ import annotations

import hashlib
import json
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import duckdb
import numpy as np
import pyarrow as pa

from analysis import MotionLibError
from retarget import Motion, Skeleton

from . import _frames
from ._checkpoint import checkpoint
from ._encode import _MOTION_COLUMNS, _utcnow, json_from_skeleton, to_json

if TYPE_CHECKING:
    from ._catalog import Catalog


def _skeleton_hash(doc: list[dict[str, Any]], unit_m: float | None, up_axis: str | None,
                   body_map: tuple[tuple[str, str], ...] = ()) -> str:
    fields: dict[str, Any] = {"joints": doc, "unit_m": unit_m, "up_axis": up_axis}
    if body_map:  # a skeleton without a body map keeps the hash it always had
        fields["body_map"] = dict(body_map)
    canon = json.dumps(fields, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest()


def _list_from_lengths(lengths: np.ndarray, flat: np.ndarray, value_type: pa.DataType
                       ) -> pa.ListArray:
    """A list array of consecutive slices of ``flat``, ``lengths[i]`` values each."""
    offsets = np.zeros(len(lengths) + 1, dtype=np.int32)
    np.cumsum(lengths, out=offsets[1:])
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat, value_type))


def _list_array(chunks: list[np.ndarray], value_type: pa.DataType) -> pa.ListArray:
    lengths = np.fromiter((len(c) for c in chunks), dtype=np.int64, count=len(chunks))
    return _list_from_lengths(lengths, np.concatenate(chunks) if chunks else np.zeros(0),
                              value_type)


def _insert(con: duckdb.DuckDBPyConnection, table: str, data: dict[str, Any]) -> None:
    _motionlib_rows = pa.table(data)
    if _motionlib_rows.num_rows == 0:
        return
    cols = ", ".join(data)
    # DuckDB reads the local Arrow table by its name (a replacement scan): no register /
    # unregister round trips, which were a fifth of an insert's cost
    con.execute(f"INSERT INTO {table} ({cols}) SELECT {cols} FROM _motionlib_rows")


@dataclass(frozen=True)
class PreparedMotion:
    """A parsed and analysed motion ready for :meth:`Catalog.commit_batch` (picklable).

    The writer's input record: ingest builds it (``store.ingest.prepare_motion``, in a
    worker process or on a Dask worker), the writer stores it.
    """

    #: None once the worker wrote the frames and reduced it to ``catalog``
    #: (``store.ingest._prepare._slim``)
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
    #: ``(role, joint, event, frame, time_s, x_m, y_m, z_m)``: each effector at the
    #: motion's events (the peak; table ``effector_events``).
    events: tuple[tuple[str, str, str, int, float, float, float, float], ...] = ()
    segment_map: dict[str, str] = field(default_factory=dict)
    variant: dict[str, Any] | None = None
    #: The joints whose strings are reference-relative and their reference
    #: (``retarget.modification.AngleReference``; table ``angle_references``), None for a
    #: motion without a skeleton; ``angles_of``: the motion whose mean posture it is
    #: (None: this one's own; a variant: its source's).
    angles: Any = None
    angles_of: int | None = None
    #: Set when a worker already wrote the frames: the motion id it used and
    #: ``(frames file, row group)``; otherwise the writer allocates and writes them.
    motion_id: int | None = None
    frames: tuple[str, int] | None = None
    #: With ``frames``: the digest of the written frames (``_frames.frames_digest``).
    frames_digest: str | None = None
    #: With ``frames``: the worker left the file under its temporary name, not yet fsynced
    #: (``write_batch(durable=False)``); the writer makes it durable before its commit.
    frames_pending: bool = False
    #: The catalog rows, computed by the worker (:func:`catalog_rows`).
    catalog: CatalogRows | None = None

    @property
    def name(self) -> str:
        return self.motion.name if self.motion is not None else self.catalog.name


@dataclass(frozen=True)
class CatalogRows:
    """The catalog rows of one prepared motion, minus the ids only the writer assigns.

    Built by :func:`catalog_rows` wherever the motion was prepared: an ingest worker
    sends these (a few strings and flat arrays) instead of the motion object, so the
    single writer neither unpickles skeletons nor loops over channels in Python.
    """

    name: str
    #: ``(hash, entry)`` of the skeleton table row (``entry`` has its columns but the id).
    skeleton: tuple[str, dict[str, Any]] | None
    #: motions columns known before the commit (no id, version, skeleton id, frames).
    motion: dict[str, Any]
    channel_keys: tuple[tuple[str, str, str, str], ...]
    #: per channel, when there is a structure: string, boundary counts, and the
    #: concatenated boundary frames / times / values
    strings: tuple[str, ...] | None = None
    bounds: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
    effectors: tuple[tuple[str, str, float, float, float], ...] = ()
    events: tuple[tuple[str, str, str, int, float, float, float, float], ...] = ()
    #: ``(reference_of, n_joints, reference JSON)`` of the ``angle_references`` row
    angles: tuple[int | None, int, str] | None = None


def catalog_rows(p: PreparedMotion) -> CatalogRows:
    """:class:`CatalogRows` of a prepared motion that still holds its motion."""
    m = p.motion
    skeleton = None
    if m.skeleton is not None:
        h, joints, layout = _skeleton_row(m.skeleton, m.unit_m, m.up_axis)
        skeleton = (h, {
            "n_joints": len(m.skeleton.joints), "root": m.skeleton.root.name, "joints": joints,
            "channel_layout": list(layout), "unit_m": m.unit_m,
            "up_axis": m.up_axis, "segment_map": to_json(p.segment_map),
            "body_map": to_json(dict(m.skeleton.body_map)) if m.skeleton.body_map else None})
    motion = {
        "name": m.name, "origin": p.origin, "source_path": p.source_path,
        "content_hash": p.content_hash, "file_size": p.file_size, "format": m.format or "",
        "fps": float(m.fps), "file_fps": p.file_fps, "n_frames": m.n_frames,
        "first_frame": int(m.first_frame), "duration_s": m.duration, "n_channels": m.n_channels,
        "unit_m": m.unit_m, "up_axis": m.up_axis,
        "subject": _text(p.metadata.get("subject")), "trial": _text(p.metadata.get("trial")),
        "description": p.metadata.get("description"), "category": p.metadata.get("category"),
        "meta": to_json(m.meta), "notes": to_json(list(p.notes)),
    }
    strings = bounds = None
    if p.structure is not None:
        chans = p.structure.channels
        strings = tuple(cs.string for cs in chans)
        bounds = (np.fromiter((len(cs.boundary_frames) for cs in chans), np.int64, len(chans)),
                  _concat([cs.boundary_frames for cs in chans], np.int64),
                  _concat([cs.boundary_times for cs in chans], np.float64),
                  _concat([cs.boundary_values for cs in chans], np.float64))
    return CatalogRows(
        name=m.name, skeleton=skeleton, motion=motion,
        channel_keys=tuple((c.name, c.joint, c.kind, c.axis) for c in m.channels),
        strings=strings, bounds=bounds,
        effectors=tuple((r, j, float(x), float(y), float(z)) for r, j, x, y, z in p.effectors),
        events=tuple((r, j, str(e), int(f), float(t), float(x), float(y), float(z))
                     for r, j, e, f, t, x, y, z in p.events),
        angles=None if p.angles is None else (p.angles_of, len(p.angles.joints),
                                              json.dumps(p.angles.as_dict())))


#: Per skeleton object: ``{(unit_m, up_axis): (hash, joints JSON, channel layout)}``.
#: A reader returns one skeleton object per distinct hierarchy text
#: (``store.formats.bvh``), so the takes of one set-up compute these once.
_SKELETON_ROWS: weakref.WeakKeyDictionary[Skeleton, dict] = weakref.WeakKeyDictionary()


def _skeleton_row(skeleton: Skeleton, unit_m: float | None, up_axis: str | None
                  ) -> tuple[str, str, tuple[str, ...]]:
    per = _SKELETON_ROWS.setdefault(skeleton, {})
    key = (unit_m, up_axis)
    row = per.get(key)
    if row is None:
        doc = json_from_skeleton(skeleton)
        row = per[key] = (_skeleton_hash(doc, unit_m, up_axis, skeleton.body_map),
                          _doc_json(doc), tuple(c.name for c in skeleton.channels()))
    return row


def _doc_json(doc: list[dict[str, Any]]) -> str:
    """``to_json(doc)`` of a skeleton doc, which holds plain Python values already: the
    generic walk through ``_plain`` is only needed when a value is not finite."""
    try:
        return json.dumps(doc, allow_nan=False)
    except ValueError:
        return to_json(doc)


def _concat(parts: list[Any], dtype: type) -> np.ndarray:
    return np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros(0, dtype)


@dataclass
class _NewEntries:
    """Dictionary entries a batch adds: skeletons (hash -> row), channel names, strings."""

    skeletons: dict[str, dict[str, Any]]
    channels: list[tuple[str, str, str, str]]
    strings: list[str]


@dataclass
class _Ids:
    """Ids allocated to a batch before its transaction (a rolled-back batch only leaves
    gaps in the sequences)."""

    skeletons: dict[str, int]
    channels: dict[tuple[str, str, str, str], int]
    strings: dict[str, int]
    motions: list[int]
    #: the workers wrote the frames and chose the motion ids
    preassigned: bool


@dataclass
class _Columns:
    """Every catalog row of a batch, column by column, and what the caches learn."""

    motions: dict[str, list[Any]]
    n_chan: list[int]
    name_ids: list[int]
    structures: dict[str, list[Any]]
    effectors: dict[str, list[Any]]
    events: dict[str, list[Any]]
    angles: dict[str, list[Any]]
    variants: dict[str, list[Any]]
    versions: dict[str, int]
    paths: dict[str, tuple[int, str]]
    superseded: list[tuple[int, int]]
    tables: list[pa.Table]
    #: per motion, the digest of its frames (docs/integrity.md)
    digests: list[str]


def _new_entries(rows: list[CatalogRows], caches: dict[str, Any]) -> _NewEntries:
    new = _NewEntries({}, [], [])
    seen_chan, seen_str = set(caches["channel"]), set(caches["string"])
    for r in rows:
        if r.skeleton is not None:
            h, entry = r.skeleton
            if h not in caches["skeleton"] and h not in new.skeletons:
                new.skeletons[h] = entry
        for key in r.channel_keys:
            if key not in seen_chan:
                seen_chan.add(key)
                new.channels.append(key)
        for string in r.strings or ():
            if string not in seen_str:
                seen_str.add(string)
                new.strings.append(string)
    return new


def _allocate_ids(lib: Catalog, batch: Sequence[PreparedMotion], new: _NewEntries) -> _Ids:
    preassigned = all(p.frames is not None and p.motion_id is not None for p in batch)
    if not preassigned and any(p.frames is not None for p in batch):
        raise MotionLibError("a batch mixes motions with and without written frames")
    blocks = lib._next_id_blocks({
        "skeletons_id_seq": len(new.skeletons), "channel_names_id_seq": len(new.channels),
        "strings_id_seq": len(new.strings), "motions_id_seq": 0 if preassigned else len(batch)})
    return _Ids(skeletons=dict(zip(new.skeletons, blocks["skeletons_id_seq"])),
                channels=dict(zip(new.channels, blocks["channel_names_id_seq"])),
                strings=dict(zip(new.strings, blocks["strings_id_seq"])),
                motions=([int(p.motion_id) for p in batch] if preassigned
                         else blocks["motions_id_seq"]),
                preassigned=preassigned)


def _catalog_columns(batch: Sequence[PreparedMotion], rows: list[CatalogRows], ids: _Ids,
                     caches: dict[str, Any], now: Any, new_strings: bool) -> _Columns:
    chan_id = {**caches["channel"], **ids.channels}
    str_id = {**caches["string"], **ids.strings} if new_strings else caches["string"]
    cols = _Columns(
        motions={k: [] for k in _MOTION_COLUMNS if k != "superseded_by"}, n_chan=[], name_ids=[],
        structures={k: [] for k in ("motion_id", "name_id", "string_id", "param_set_id", "idx",
                                    "lengths", "frames", "times", "values")},
        effectors={k: [] for k in ("motion_id", "effector", "joint", "x_m", "y_m", "z_m")},
        events={k: [] for k in ("motion_id", "effector", "joint", "event", "frame", "time_s",
                                "x_m", "y_m", "z_m")},
        angles={k: [] for k in ("motion_id", "reference_of", "n_joints", "reference")},
        variants={k: [] for k in ("motion_id", "source_motion_id", "kind", "target", "params",
                                  "report", "created_at")},
        versions={}, paths={}, superseded=[], tables=[], digests=[])
    st = cols.structures
    for i, (p, r, mid) in enumerate(zip(batch, rows, ids.motions)):
        version = cols.versions.get(r.name, caches["version"].get(r.name, 0)) + 1
        cols.versions[r.name] = version
        if p.source_path and p.origin == "file":
            old = cols.paths.get(p.source_path, caches["path"].get(p.source_path))
            if old is not None:
                cols.superseded.append((old[0], mid))
            cols.paths[p.source_path] = (mid, p.content_hash)
        row = dict(r.motion, id=mid, version=version,
                   skeleton_id=(caches["skeleton"].get(r.skeleton[0]) or ids.skeletons[r.skeleton[0]]
                                if r.skeleton is not None else None),
                   frames_file=p.frames[0] if ids.preassigned else "",
                   frames_row_group=p.frames[1] if ids.preassigned else i, ingested_at=now)
        for k, column in cols.motions.items():
            column.append(row[k])
        chans = list(map(chan_id.__getitem__, r.channel_keys))
        cols.n_chan.append(len(chans))
        cols.name_ids.extend(chans)
        if r.strings is not None:
            n = len(r.strings)
            st["motion_id"].append(np.full(n, mid, dtype=np.int64))
            st["param_set_id"].append(np.full(n, p.param_set_id, dtype=np.int32))
            st["idx"].append(np.arange(n, dtype=np.int32))
            st["name_id"].extend(chans[:n])
            # map, not a generator: the per-channel lookups were a third of this loop
            st["string_id"].extend(map(str_id.__getitem__, r.strings))
            for k, part in zip(("lengths", "frames", "times", "values"), r.bounds):
                st[k].append(part)
        for role, joint, x, y, z in r.effectors:
            for k, v in zip(cols.effectors, (mid, role, joint, x, y, z)):
                cols.effectors[k].append(v)
        for role, joint, event, frame, t, x, y, z in r.events:
            for k, v in zip(cols.events, (mid, role, joint, event, frame, t, x, y, z)):
                cols.events[k].append(v)
        if r.angles is not None:
            for k, v in zip(cols.angles, (mid, *r.angles)):
                cols.angles[k].append(v)
        if p.variant is not None:
            v = p.variant
            for k, val in zip(cols.variants, (mid, v["source_motion_id"], v["kind"],
                                              to_json(v["target"]), to_json(v["params"]),
                                              to_json(v["report"]), now)):
                cols.variants[k].append(val)
        if not ids.preassigned:
            cols.tables.append(_frames.motion_table(mid, p.motion.times, p.motion.values))
            cols.digests.append(_frames.frames_digest(p.motion.times, p.motion.values))
        elif p.frames_digest is None:
            raise MotionLibError(f"motion {r.name}: its frames were written without a digest")
        else:
            cols.digests.append(p.frames_digest)
    return cols


def _insert_rows(con: duckdb.DuckDBPyConnection, new: _NewEntries, ids: _Ids, cols: _Columns,
                 now: Any) -> None:
    """Every row of the batch (inside the caller's transaction)."""
    ts = pa.timestamp("us")
    skel = new.skeletons.values()
    _insert(con, "skeletons", {
        "id": pa.array([ids.skeletons[h] for h in new.skeletons], pa.int64()),
        "hash": list(new.skeletons),
        "n_joints": [s["n_joints"] for s in skel],
        "root": [s["root"] for s in skel],
        "joints": [s["joints"] for s in skel],
        "channel_layout": pa.array([s["channel_layout"] for s in skel], pa.list_(pa.string())),
        "unit_m": pa.array([s["unit_m"] for s in skel], pa.float64()),
        "up_axis": pa.array([s["up_axis"] for s in skel], pa.string()),
        "segment_map": [s["segment_map"] for s in skel],
        "created_at": pa.array([now] * len(new.skeletons), ts),
    })
    maps = [(ids.skeletons[h], s["body_map"]) for h, s in new.skeletons.items() if s["body_map"]]
    _insert(con, "skeleton_body_maps", {
        "skeleton_id": pa.array([m[0] for m in maps], pa.int64()),
        "body_map": pa.array([m[1] for m in maps], pa.string()),
    })
    _insert(con, "channel_names", {
        "id": pa.array([ids.channels[k] for k in new.channels], pa.int32()),
        "name": [k[0] for k in new.channels], "joint": [k[1] for k in new.channels],
        "kind": [k[2] for k in new.channels], "axis": [k[3] for k in new.channels],
    })
    _insert(con, "strings", _strings_columns(new.strings, ids.strings))
    motions = cols.motions
    motions["ingested_at"] = pa.array(motions["ingested_at"], ts)
    for k in ("unit_m", "file_fps"):
        motions[k] = pa.array(motions[k], pa.float64())
    for k in ("source_path", "up_axis", "subject", "trial", "description", "category"):
        motions[k] = pa.array(motions[k], pa.string())
    for k in ("skeleton_id", "file_size"):
        motions[k] = pa.array(motions[k], pa.int64())
    _insert(con, "motions", motions)
    counts = np.asarray(cols.n_chan, dtype=np.int64)
    _insert(con, "channels", {
        "motion_id": pa.array(np.repeat(np.asarray(ids.motions, dtype=np.int64), counts)),
        "idx": pa.array(np.concatenate([np.arange(n, dtype=np.int32) for n in cols.n_chan])
                        if cols.n_chan else np.zeros(0, np.int32)),
        "name_id": pa.array(cols.name_ids, pa.int32()),
    })
    st = cols.structures
    if st["motion_id"]:
        lengths = np.concatenate(st["lengths"])
        _insert(con, "structures", {
            "param_set_id": pa.array(np.concatenate(st["param_set_id"])),
            "motion_id": pa.array(np.concatenate(st["motion_id"])),
            "channel_idx": pa.array(np.concatenate(st["idx"])),
            "name_id": pa.array(st["name_id"], pa.int32()),
            "string_id": pa.array(st["string_id"], pa.int64()),
            "boundary_frames": _list_from_lengths(lengths, np.concatenate(st["frames"]), pa.int64()),
            "boundary_times": _list_from_lengths(lengths, np.concatenate(st["times"]), pa.float64()),
            "boundary_values": _list_from_lengths(lengths, np.concatenate(st["values"]),
                                                  pa.float64()),
        })
    _insert(con, "effectors", cols.effectors)
    _insert(con, "effector_events", cols.events)
    _insert(con, "angle_references", {
        "motion_id": pa.array(cols.angles["motion_id"], pa.int64()),
        "reference_of": pa.array(cols.angles["reference_of"], pa.int64()),
        "n_joints": pa.array(cols.angles["n_joints"], pa.int32()),
        "reference": pa.array(cols.angles["reference"], pa.string())})
    _insert(con, "frame_digests", {"motion_id": pa.array(ids.motions, pa.int64()),
                                   "digest": pa.array(cols.digests, pa.string())})
    cols.variants["created_at"] = pa.array(cols.variants["created_at"], ts)
    _insert(con, "variants", cols.variants)
    for old, new_id in cols.superseded:
        con.execute("UPDATE motions SET superseded_by = ? WHERE id = ?", [new_id, old])


def _learn(caches: dict[str, Any], new: _NewEntries, ids: _Ids, cols: _Columns) -> None:
    """The writer's caches learn about a batch only after its COMMIT (a rollback must not
    leave stale ids)."""
    for h in new.skeletons:
        caches["skeleton"][h] = ids.skeletons[h]
    caches["channel"].update(ids.channels)
    caches["string"].update(ids.strings)
    caches["version"].update(cols.versions)
    caches["path"].update(cols.paths)


def commit_batch(lib: Catalog, batch: Sequence[PreparedMotion]) -> list[int]:
    """Frames file, then one transaction with all rows of all motions of ``batch``.

    Steps: the dictionary entries the batch adds (:func:`_new_entries`), ids for them and
    for the motions (:func:`_allocate_ids`), the catalog rows column by column
    (:func:`_catalog_columns`), the frames file (durable before the transaction), the
    rows in one transaction (:func:`_insert_rows`), and then the caches (:func:`_learn`).
    """
    if not batch:
        return []
    caches = lib._load_caches()
    now = _utcnow()
    rows = [p.catalog if p.catalog is not None else catalog_rows(p) for p in batch]
    new = _new_entries(rows, caches)
    ids = _allocate_ids(lib, batch, new)
    cols = _catalog_columns(batch, rows, ids, caches, now, bool(new.strings))
    frames_file = None
    if not ids.preassigned:
        frames_file = _frames.write_batch(lib.frames_store, cols.tables)
        cols.motions["frames_file"] = [frames_file] * len(batch)
    else:  # workers' files not yet durable: fsync and rename them first
        pending = sorted({p.frames[0] for p in batch if p.frames_pending})
        if pending:
            lib.frames_store.make_durable(pending)
    con = lib.con
    con.execute("BEGIN TRANSACTION")
    try:
        _insert_rows(con, new, ids, cols, now)
        checkpoint("commit")
        con.execute("COMMIT")
    except BaseException:
        try:
            con.execute("ROLLBACK")
        finally:
            if frames_file is not None:
                lib.frames_store.delete(frames_file)  # a directory or S3
        raise
    _learn(caches, new, ids, cols)
    checkpoint("committed")
    return ids.motions


def _text(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return str(value)


def _strings_columns(new_str: list[str], str_ids: dict[str, int]) -> dict[str, Any]:
    return {
        "id": pa.array([str_ids[s] for s in new_str], pa.int64()),
        "string": pa.array(new_str, pa.string()),
        "n_segments": pa.array([len(s) for s in new_str], pa.int32()),
        "n_u": pa.array([s.count("U") for s in new_str], pa.int32()),
        "n_d": pa.array([s.count("D") for s in new_str], pa.int32()),
        "n_s": pa.array([s.count("S") for s in new_str], pa.int32()),
    }
