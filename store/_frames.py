"""Frames of stored motions in Parquet: one file per commit batch, one row group per motion.

Layout of a frames file (``<lib>/frames/<batch>.parquet``), long format::

    motion_id   int64    the catalog's motions.id
    channel_idx int32    -1 for the time axis, then 0..C-1 in the motion's column order
    values      list<double>  the channel's samples (seconds for -1; degrees / file units)

Every motion is exactly one row group (C+1 rows), so reading a motion reads one row
group; the catalog records ``(frames_file, frames_row_group)``.  Values are float64,
stored with BYTE_STREAM_SPLIT + zstd(3): lossless (an export reproduces the parsed
numbers bit for bit) at about 3 bytes per value on CMU data, against 8 raw and ~7.5
as BVH text.

Files are written under a temporary name, fsynced and renamed into place before the
catalog transaction that references them commits; a crash in between leaves an
unreferenced file that :func:`remove_orphans` deletes the next time a writer opens the
library.
"""

from __future__ import annotations

import os
import uuid
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from analysis import SchemaError

FRAMES_DIR = "frames"
TMP_PREFIX = ".tmp-"

SCHEMA = pa.schema([
    pa.field("motion_id", pa.int64(), nullable=False),
    pa.field("channel_idx", pa.int32(), nullable=False),
    pa.field("values", pa.list_(pa.field("item", pa.float64(), nullable=False)), nullable=False),
])

_WRITE_OPTIONS = {
    "compression": "zstd",
    "compression_level": 3,
    "use_dictionary": False,
    "column_encoding": {"values": "BYTE_STREAM_SPLIT"},
    "write_statistics": ["motion_id", "channel_idx"],
}


def motion_table(motion_id: int, times: np.ndarray, values: np.ndarray) -> pa.Table:
    """The row group of one motion.

    Parameters
    ----------
    motion_id : int
    times : ndarray, shape (n_frames,), seconds
    values : ndarray, shape (n_frames, n_channels)
    """
    values = np.asarray(values, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    n_frames, n_channels = values.shape
    # Column-major flattening: row r (channel r-1) is a contiguous slice of samples.
    flat = np.concatenate([times, values.T.reshape(-1)])
    offsets = np.arange(n_channels + 2, dtype=np.int32) * n_frames
    lists = pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat, pa.float64()),
                                     type=SCHEMA.field("values").type)
    return pa.Table.from_arrays([
        pa.array(np.full(n_channels + 1, motion_id, dtype=np.int64)),
        pa.array(np.arange(-1, n_channels, dtype=np.int32)),
        lists,
    ], schema=SCHEMA)


def frames_dir(lib_path: Path) -> Path:
    return Path(lib_path) / FRAMES_DIR


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_batch(lib_path: Path, tables: Sequence[pa.Table]) -> str:
    """Write motions' row groups into a new frames file; returns its name (in ``frames/``).

    The file is complete and durable on disk when this returns; until a catalog commit
    references it, it is an orphan.
    """
    if not tables:
        raise ValueError("write_batch needs at least one motion")
    directory = frames_dir(lib_path)
    directory.mkdir(parents=True, exist_ok=True)
    name = f"{uuid.uuid4().hex}.parquet"
    tmp = directory / f"{TMP_PREFIX}{name}"
    with pq.ParquetWriter(tmp, SCHEMA, **_WRITE_OPTIONS) as writer:
        for table in tables:
            writer.write_table(table, row_group_size=table.num_rows)
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, directory / name)
    _fsync_dir(directory)
    return name


def remove_orphans(lib_path: Path, referenced: Iterable[str]) -> list[str]:
    """Delete frames files no motion references (left by a crash); returns their names.

    Only call while holding the library's write lock: another writer's batch is
    unreferenced until its commit.
    """
    directory = frames_dir(lib_path)
    if not directory.is_dir():
        return []
    keep = set(referenced)
    removed = []
    for entry in directory.iterdir():
        if entry.name.endswith(".parquet") and entry.name not in keep:
            entry.unlink()
            removed.append(entry.name)
    return removed


class FrameReader:
    """Reads motions' frames, keeping a few Parquet footers open."""

    def __init__(self, lib_path: Path, cache_size: int = 16) -> None:
        self._dir = frames_dir(lib_path)
        self._files: OrderedDict[str, pq.ParquetFile] = OrderedDict()
        self._cache_size = cache_size

    def _file(self, name: str) -> pq.ParquetFile:
        f = self._files.get(name)
        if f is None:
            path = self._dir / name
            if not path.exists():
                raise SchemaError(f"frames file {path} is missing; the library is damaged")
            f = pq.ParquetFile(path)
            self._files[name] = f
            if len(self._files) > self._cache_size:
                self._files.popitem(last=False)[1].close()
        else:
            self._files.move_to_end(name)
        return f

    def read(self, name: str, row_group: int, motion_id: int | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """Times (n_frames,) and values (n_frames, n_channels) of one stored motion."""
        table = self._file(name).read_row_group(row_group)
        ids = table.column("motion_id").to_numpy()
        if motion_id is not None and (ids.size == 0 or np.any(ids != motion_id)):
            raise SchemaError(f"frames file {name} row group {row_group} does not hold "
                              f"motion {motion_id}; the library is damaged")
        order = np.argsort(table.column("channel_idx").to_numpy(), kind="stable")
        lists = table.column("values").combine_chunks()
        lengths = np.diff(lists.offsets.to_numpy())
        n_frames = int(lengths[0])
        if np.any(lengths != n_frames):
            raise SchemaError(f"frames file {name} row group {row_group}: ragged channels")
        flat = lists.flatten().to_numpy().reshape(len(lengths), n_frames)[order]
        return flat[0].copy(), np.ascontiguousarray(flat[1:].T)

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()
