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
from typing import TYPE_CHECKING, Any

import duckdb
import numpy as np
import pyarrow as pa

from analysis import MotionLibError

from . import _frames
from ._library import _MOTION_COLUMNS, Library, _utcnow, skeleton_to_json, to_json

if TYPE_CHECKING:
    from ._ingest import PreparedMotion


def _skeleton_hash(doc: list[dict[str, Any]], unit_m: float | None, up_axis: str | None) -> str:
    canon = json.dumps({"joints": doc, "unit_m": unit_m, "up_axis": up_axis}, sort_keys=True,
                       separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest()


def _list_array(chunks: list[np.ndarray], value_type: pa.DataType) -> pa.ListArray:
    lengths = np.fromiter((len(c) for c in chunks), dtype=np.int64, count=len(chunks))
    offsets = np.zeros(len(chunks) + 1, dtype=np.int32)
    np.cumsum(lengths, out=offsets[1:])
    flat = np.concatenate(chunks) if chunks else np.zeros(0)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat, value_type))


def _insert(con: duckdb.DuckDBPyConnection, table: str, data: dict[str, Any]) -> None:
    arrow = pa.table(data)
    if arrow.num_rows == 0:
        return
    view = f"_new_{table}"
    con.register(view, arrow)
    try:
        cols = ", ".join(data)
        con.execute(f"INSERT INTO {table} ({cols}) SELECT {cols} FROM {view}")
    finally:
        con.unregister(view)


def commit_batch(lib: Library, batch: Sequence[PreparedMotion]) -> list[int]:
    """Frames file, then one transaction with all rows of all motions of ``batch``."""
    if not batch:
        return []
    caches = lib._load_caches()
    now = _utcnow()

    # Pass 1: dictionary entries this batch adds (ids allocated before the transaction;
    # a rolled-back batch only leaves gaps in the sequences).
    skel_docs: dict[int, tuple[str, list[dict[str, Any]]]] = {}
    new_skel: dict[str, dict[str, Any]] = {}
    new_chan: list[tuple[str, str, str, str]] = []
    new_str: list[str] = []
    seen_chan, seen_str = set(caches["channel"]), set(caches["string"])
    for i, p in enumerate(batch):
        m = p.motion
        if m.skeleton is not None:
            doc = skeleton_to_json(m.skeleton)
            h = _skeleton_hash(doc, m.unit_m, m.up_axis)
            skel_docs[i] = (h, doc)
            if h not in caches["skeleton"] and h not in new_skel:
                new_skel[h] = {"doc": doc, "unit_m": m.unit_m, "up_axis": m.up_axis,
                               "root": m.skeleton.root.name, "segment_map": p.segment_map,
                               "layout": [c.name for c in m.skeleton.channels()]}
        for c in m.channels:
            key = (c.name, c.joint, c.kind, c.axis)
            if key not in seen_chan:
                seen_chan.add(key)
                new_chan.append(key)
        if p.structure is not None:
            for cs in p.structure.channels:
                if cs.string not in seen_str:
                    seen_str.add(cs.string)
                    new_str.append(cs.string)
    preassigned = all(p.frames is not None and p.motion_id is not None for p in batch)
    if not preassigned and any(p.frames is not None for p in batch):
        raise MotionLibError("a batch mixes motions with and without written frames")
    skel_ids = dict(zip(new_skel, lib._next_ids("skeletons_id_seq", len(new_skel))))
    chan_ids = dict(zip(new_chan, lib._next_ids("channel_names_id_seq", len(new_chan))))
    str_ids = dict(zip(new_str, lib._next_ids("strings_id_seq", len(new_str))))
    mids = ([int(p.motion_id) for p in batch] if preassigned
            else lib._next_ids("motions_id_seq", len(batch)))

    def skel_id(h: str) -> int:
        return caches["skeleton"].get(h) or skel_ids[h]

    def chan_id(key: tuple[str, str, str, str]) -> int:
        return caches["channel"].get(key) or chan_ids[key]

    def str_id(s: str) -> int:
        return caches["string"].get(s) or str_ids[s]

    # Pass 2: rows.
    versions: dict[str, int] = {}
    paths: dict[str, tuple[int, str]] = {}
    superseded: list[tuple[int, int]] = []
    motions: dict[str, list[Any]] = {k: [] for k in _MOTION_COLUMNS if k != "superseded_by"}
    channels: dict[str, list[Any]] = {"motion_id": [], "idx": [], "name_id": []}
    st: dict[str, list[Any]] = {k: [] for k in ("param_set_id", "motion_id", "channel_idx",
                                                "name_id", "string_id")}
    bf: list[np.ndarray] = []
    bt: list[np.ndarray] = []
    bv: list[np.ndarray] = []
    eff: dict[str, list[Any]] = {k: [] for k in ("motion_id", "effector", "joint", "x_m", "y_m",
                                                 "z_m")}
    var: dict[str, list[Any]] = {k: [] for k in ("motion_id", "source_motion_id", "kind", "target",
                                                 "params", "report", "created_at")}
    tables = []
    for i, (p, mid) in enumerate(zip(batch, mids)):
        m = p.motion
        version = versions.get(m.name, caches["version"].get(m.name, 0)) + 1
        versions[m.name] = version
        if p.source_path and p.origin == "file":
            old = paths.get(p.source_path, caches["path"].get(p.source_path))
            if old is not None:
                superseded.append((old[0], mid))
            paths[p.source_path] = (mid, p.content_hash)
        row = {
            "id": mid, "name": m.name, "version": version, "origin": p.origin,
            "source_path": p.source_path, "content_hash": p.content_hash,
            "file_size": p.file_size, "format": m.format or "", "fps": float(m.fps),
            "file_fps": p.file_fps,
            "n_frames": m.n_frames if p.n_frames is None else p.n_frames,
            "first_frame": int(m.first_frame),
            "duration_s": m.duration if p.duration_s is None else p.duration_s,
            "n_channels": m.n_channels, "unit_m": m.unit_m,
            "up_axis": m.up_axis, "skeleton_id": skel_id(skel_docs[i][0]) if i in skel_docs else None,
            "subject": _text(p.metadata.get("subject")), "trial": _text(p.metadata.get("trial")),
            "description": p.metadata.get("description"), "category": p.metadata.get("category"),
            "meta": to_json(m.meta), "notes": to_json(list(p.notes)),
            "frames_file": p.frames[0] if preassigned else "",
            "frames_row_group": p.frames[1] if preassigned else i, "ingested_at": now,
        }
        for k, v in row.items():
            motions[k].append(v)
        for idx, c in enumerate(m.channels):
            channels["motion_id"].append(mid)
            channels["idx"].append(idx)
            channels["name_id"].append(chan_id((c.name, c.joint, c.kind, c.axis)))
        if p.structure is not None:
            for idx, (c, cs) in enumerate(zip(m.channels, p.structure.channels)):
                st["param_set_id"].append(p.param_set_id)
                st["motion_id"].append(mid)
                st["channel_idx"].append(idx)
                st["name_id"].append(chan_id((c.name, c.joint, c.kind, c.axis)))
                st["string_id"].append(str_id(cs.string))
                bf.append(np.asarray(cs.boundary_frames, dtype=np.int64))
                bt.append(np.asarray(cs.boundary_times, dtype=np.float64))
                bv.append(np.asarray(cs.boundary_values, dtype=np.float64))
        for role, joint, x, y, z in p.effectors:
            for k, v in zip(eff, (mid, role, joint, float(x), float(y), float(z))):
                eff[k].append(v)
        if p.variant is not None:
            v = p.variant
            for k, val in zip(var, (mid, v["source_motion_id"], v["kind"], to_json(v["target"]),
                                    to_json(v["params"]), to_json(v["report"]), now)):
                var[k].append(val)
        if not preassigned:
            tables.append(_frames.motion_table(mid, m.times, m.values))

    frames_file = None
    if not preassigned:
        frames_file = _frames.write_batch(lib.path, tables)
        motions["frames_file"] = [frames_file] * len(batch)
    ts = pa.timestamp("us")
    con = lib.con
    con.execute("BEGIN TRANSACTION")
    try:
        _insert(con, "skeletons", {
            "id": pa.array([skel_ids[h] for h in new_skel], pa.int64()),
            "hash": list(new_skel),
            "n_joints": [len(s["doc"]) for s in new_skel.values()],
            "root": [s["root"] for s in new_skel.values()],
            "joints": [to_json(s["doc"]) for s in new_skel.values()],
            "channel_layout": pa.array([s["layout"] for s in new_skel.values()],
                                       pa.list_(pa.string())),
            "unit_m": pa.array([s["unit_m"] for s in new_skel.values()], pa.float64()),
            "up_axis": pa.array([s["up_axis"] for s in new_skel.values()], pa.string()),
            "segment_map": [to_json(s["segment_map"]) for s in new_skel.values()],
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
        _insert(con, "channels", {
            "motion_id": pa.array(channels["motion_id"], pa.int64()),
            "idx": pa.array(channels["idx"], pa.int32()),
            "name_id": pa.array(channels["name_id"], pa.int32()),
        })
        if st["motion_id"]:
            _insert(con, "structures", {
                "param_set_id": pa.array(st["param_set_id"], pa.int32()),
                "motion_id": pa.array(st["motion_id"], pa.int64()),
                "channel_idx": pa.array(st["channel_idx"], pa.int32()),
                "name_id": pa.array(st["name_id"], pa.int32()),
                "string_id": pa.array(st["string_id"], pa.int64()),
                "boundary_frames": _list_array(bf, pa.int64()),
                "boundary_times": _list_array(bt, pa.float64()),
                "boundary_values": _list_array(bv, pa.float64()),
            })
        _insert(con, "effectors", eff)
        var["created_at"] = pa.array(var["created_at"], ts)
        _insert(con, "variants", var)
        for old, new in superseded:
            con.execute("UPDATE motions SET superseded_by = ? WHERE id = ?", [new, old])
        con.execute("COMMIT")
    except BaseException:
        try:
            con.execute("ROLLBACK")
        finally:
            if frames_file is not None:
                (_frames.frames_dir(lib.path) / frames_file).unlink(missing_ok=True)
        raise
    # Only now do the caches learn about the batch (a rollback must not leave stale ids).
    for h in new_skel:
        caches["skeleton"][h] = skel_ids[h]
    caches["channel"].update(chan_ids)
    caches["string"].update(str_ids)
    caches["version"].update(versions)
    caches["path"].update(paths)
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
