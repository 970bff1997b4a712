"""The library's single writer: one batch of motions in one catalog transaction.

Order of a batch (see docs/store.md, Atomicity): ids from the sequences, the frames
file durable on disk (written here or already by the ingest worker), then one DuckDB
transaction with every row of every motion of the batch.  The writer's dictionary
caches learn about a batch only after its COMMIT.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import duckdb
import numpy as np
import pyarrow as pa

from analysis import MotionLibError

from . import _frames
from ._checkpoint import checkpoint
from ._encode import _MOTION_COLUMNS, _utcnow, json_from_skeleton, to_json

if TYPE_CHECKING:
    from ..ingest import PreparedMotion
    from ._catalog import Catalog


def _skeleton_hash(doc: list[dict[str, Any]], unit_m: float | None, up_axis: str | None) -> str:
    canon = json.dumps({"joints": doc, "unit_m": unit_m, "up_axis": up_axis}, sort_keys=True,
                       separators=(",", ":"))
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


def catalog_rows(p: PreparedMotion) -> CatalogRows:
    """:class:`CatalogRows` of a prepared motion that still holds its motion."""
    m = p.motion
    skeleton = None
    if m.skeleton is not None:
        doc = json_from_skeleton(m.skeleton)
        skeleton = (_skeleton_hash(doc, m.unit_m, m.up_axis), {
            "n_joints": len(doc), "root": m.skeleton.root.name, "joints": _doc_json(doc),
            "channel_layout": [c.name for c in m.skeleton.channels()], "unit_m": m.unit_m,
            "up_axis": m.up_axis, "segment_map": to_json(p.segment_map)})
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
        effectors=tuple((r, j, float(x), float(y), float(z)) for r, j, x, y, z in p.effectors))


def _doc_json(doc: list[dict[str, Any]]) -> str:
    """``to_json(doc)`` of a skeleton doc, which holds plain Python values already: the
    generic walk through ``_plain`` is only needed when a value is not finite."""
    try:
        return json.dumps(doc, allow_nan=False)
    except ValueError:
        return to_json(doc)


def _concat(parts: list[Any], dtype: type) -> np.ndarray:
    return np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros(0, dtype)


def commit_batch(lib: Catalog, batch: Sequence[PreparedMotion]) -> list[int]:
    """Frames file, then one transaction with all rows of all motions of ``batch``."""
    if not batch:
        return []
    caches = lib._load_caches()
    now = _utcnow()
    rows = [p.catalog if p.catalog is not None else catalog_rows(p) for p in batch]

    # Pass 1: dictionary entries this batch adds (ids allocated before the transaction;
    # a rolled-back batch only leaves gaps in the sequences).
    new_skel: dict[str, dict[str, Any]] = {}
    new_chan: list[tuple[str, str, str, str]] = []
    new_str: list[str] = []
    seen_chan, seen_str = set(caches["channel"]), set(caches["string"])
    for r in rows:
        if r.skeleton is not None:
            h, entry = r.skeleton
            if h not in caches["skeleton"] and h not in new_skel:
                new_skel[h] = entry
        for key in r.channel_keys:
            if key not in seen_chan:
                seen_chan.add(key)
                new_chan.append(key)
        for string in r.strings or ():
            if string not in seen_str:
                seen_str.add(string)
                new_str.append(string)
    preassigned = all(p.frames is not None and p.motion_id is not None for p in batch)
    if not preassigned and any(p.frames is not None for p in batch):
        raise MotionLibError("a batch mixes motions with and without written frames")
    blocks = lib._next_id_blocks({
        "skeletons_id_seq": len(new_skel), "channel_names_id_seq": len(new_chan),
        "strings_id_seq": len(new_str), "motions_id_seq": 0 if preassigned else len(batch)})
    skel_ids = dict(zip(new_skel, blocks["skeletons_id_seq"]))
    chan_ids = dict(zip(new_chan, blocks["channel_names_id_seq"]))
    str_ids = dict(zip(new_str, blocks["strings_id_seq"]))
    mids = [int(p.motion_id) for p in batch] if preassigned else blocks["motions_id_seq"]
    chan_id = {**caches["channel"], **chan_ids}
    str_id = {**caches["string"], **str_ids} if new_str else caches["string"]

    # Pass 2: rows.
    versions: dict[str, int] = {}
    paths: dict[str, tuple[int, str]] = {}
    superseded: list[tuple[int, int]] = []
    motions: dict[str, list[Any]] = {k: [] for k in _MOTION_COLUMNS if k != "superseded_by"}
    n_chan: list[int] = []
    name_ids: list[int] = []
    st_mid: list[np.ndarray] = []
    st_name: list[int] = []
    st_str: list[int] = []
    st_pid: list[np.ndarray] = []
    st_idx: list[np.ndarray] = []
    b_len: list[np.ndarray] = []
    b_f: list[np.ndarray] = []
    b_t: list[np.ndarray] = []
    b_v: list[np.ndarray] = []
    eff: dict[str, list[Any]] = {k: [] for k in ("motion_id", "effector", "joint", "x_m", "y_m",
                                                 "z_m")}
    var: dict[str, list[Any]] = {k: [] for k in ("motion_id", "source_motion_id", "kind", "target",
                                                 "params", "report", "created_at")}
    tables = []
    for i, (p, r, mid) in enumerate(zip(batch, rows, mids)):
        version = versions.get(r.name, caches["version"].get(r.name, 0)) + 1
        versions[r.name] = version
        if p.source_path and p.origin == "file":
            old = paths.get(p.source_path, caches["path"].get(p.source_path))
            if old is not None:
                superseded.append((old[0], mid))
            paths[p.source_path] = (mid, p.content_hash)
        row = dict(r.motion, id=mid, version=version,
                   skeleton_id=(caches["skeleton"].get(r.skeleton[0]) or skel_ids[r.skeleton[0]]
                                if r.skeleton is not None else None),
                   frames_file=p.frames[0] if preassigned else "",
                   frames_row_group=p.frames[1] if preassigned else i, ingested_at=now)
        for k, column in motions.items():
            column.append(row[k])
        ids = [chan_id[key] for key in r.channel_keys]
        n_chan.append(len(ids))
        name_ids.extend(ids)
        if r.strings is not None:
            n = len(r.strings)
            st_mid.append(np.full(n, mid, dtype=np.int64))
            st_pid.append(np.full(n, p.param_set_id, dtype=np.int32))
            st_idx.append(np.arange(n, dtype=np.int32))
            st_name.extend(ids[:n])
            st_str.extend(str_id[string] for string in r.strings)
            b_len.append(r.bounds[0])
            b_f.append(r.bounds[1])
            b_t.append(r.bounds[2])
            b_v.append(r.bounds[3])
        for role, joint, x, y, z in r.effectors:
            for k, v in zip(eff, (mid, role, joint, x, y, z)):
                eff[k].append(v)
        if p.variant is not None:
            v = p.variant
            for k, val in zip(var, (mid, v["source_motion_id"], v["kind"], to_json(v["target"]),
                                    to_json(v["params"]), to_json(v["report"]), now)):
                var[k].append(val)
        if not preassigned:
            tables.append(_frames.motion_table(mid, p.motion.times, p.motion.values))

    frames_file = None
    if not preassigned:
        frames_file = _frames.write_batch(lib.frames_store, tables)
        motions["frames_file"] = [frames_file] * len(batch)
    ts = pa.timestamp("us")
    con = lib.con
    con.execute("BEGIN TRANSACTION")
    try:
        _insert(con, "skeletons", {
            "id": pa.array([skel_ids[h] for h in new_skel], pa.int64()),
            "hash": list(new_skel),
            "n_joints": [s["n_joints"] for s in new_skel.values()],
            "root": [s["root"] for s in new_skel.values()],
            "joints": [s["joints"] for s in new_skel.values()],
            "channel_layout": pa.array([s["channel_layout"] for s in new_skel.values()],
                                       pa.list_(pa.string())),
            "unit_m": pa.array([s["unit_m"] for s in new_skel.values()], pa.float64()),
            "up_axis": pa.array([s["up_axis"] for s in new_skel.values()], pa.string()),
            "segment_map": [s["segment_map"] for s in new_skel.values()],
            "created_at": pa.array([now] * len(new_skel), ts),
        })
        _insert(con, "channel_names", {
            "id": pa.array([chan_ids[k] for k in new_chan], pa.int32()),
            "name": [k[0] for k in new_chan], "joint": [k[1] for k in new_chan],
            "kind": [k[2] for k in new_chan], "axis": [k[3] for k in new_chan],
        })
        _insert(con, "strings", _strings_columns(new_str, str_ids))
        motions["ingested_at"] = pa.array(motions["ingested_at"], ts)
        for k in ("unit_m", "file_fps"):
            motions[k] = pa.array(motions[k], pa.float64())
        for k in ("source_path", "up_axis", "subject", "trial", "description", "category"):
            motions[k] = pa.array(motions[k], pa.string())
        for k in ("skeleton_id", "file_size"):
            motions[k] = pa.array(motions[k], pa.int64())
        _insert(con, "motions", motions)
        counts = np.asarray(n_chan, dtype=np.int64)
        _insert(con, "channels", {
            "motion_id": pa.array(np.repeat(np.asarray(mids, dtype=np.int64), counts)),
            "idx": pa.array(np.concatenate([np.arange(n, dtype=np.int32) for n in n_chan])
                            if n_chan else np.zeros(0, np.int32)),
            "name_id": pa.array(name_ids, pa.int32()),
        })
        if st_mid:
            lengths = np.concatenate(b_len)
            _insert(con, "structures", {
                "param_set_id": pa.array(np.concatenate(st_pid)),
                "motion_id": pa.array(np.concatenate(st_mid)),
                "channel_idx": pa.array(np.concatenate(st_idx)),
                "name_id": pa.array(st_name, pa.int32()),
                "string_id": pa.array(st_str, pa.int64()),
                "boundary_frames": _list_from_lengths(lengths, np.concatenate(b_f), pa.int64()),
                "boundary_times": _list_from_lengths(lengths, np.concatenate(b_t), pa.float64()),
                "boundary_values": _list_from_lengths(lengths, np.concatenate(b_v), pa.float64()),
            })
        _insert(con, "effectors", eff)
        var["created_at"] = pa.array(var["created_at"], ts)
        _insert(con, "variants", var)
        for old, new in superseded:
            con.execute("UPDATE motions SET superseded_by = ? WHERE id = ?", [new, old])
        checkpoint("commit")
        con.execute("COMMIT")
    except BaseException:
        try:
            con.execute("ROLLBACK")
        finally:
            if frames_file is not None:
                lib.frames_store.delete(frames_file)
        raise
    # Only now do the caches learn about the batch (a rollback must not leave stale ids).
    for h in new_skel:
        caches["skeleton"][h] = skel_ids[h]
    caches["channel"].update(chan_ids)
    caches["string"].update(str_ids)
    caches["version"].update(versions)
    caches["path"].update(paths)
    checkpoint("committed")
    return mids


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
