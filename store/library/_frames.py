"""Frames of stored motions in Parquet: one file per commit batch, one row group per motion.

Layout of a frames file (``<lib>/frames/<batch>.parquet``), long format::

    motion_id   int64    the catalog's motions.id
    channel_idx int32    -1 for the time axis, then 0..C-1 in the motion's column order
    decimals    int8     -1: the samples are in ``values``; d >= 0: in ``ivalues`` as k / 10**d
    values      list<double>  the channel's samples (seconds for -1; degrees / file units)
    ivalues     list<int32>   the integers k (-2**31 stands for -0.0)

Every motion is exactly one row group (C+1 rows), so reading a motion reads one row
group; the catalog records ``(frames_file, frames_row_group)``.  Storage is lossless
(an export reproduces the parsed numbers bit for bit), decided channel by channel: a
channel whose samples are all exact decimals with at most 6 places (what text formats
print; CMU BVH has up to 4) is an int32 row ``k`` with ``value = k / 10**decimals``
(DELTA_BINARY_PACKED + zstd, 1.52 bytes per value on the 23 CMU takes); a channel
that was computed (a MoM or synthetic variant changes some channels and keeps the
others as printed) is a float64 row with BYTE_STREAM_SPLIT + zstd.  Per-channel rows
made a synthetic library's frames 2.4x smaller than all-float rows for any motion
with one computed channel.  Files written before the integer encoding (float rows
only) are still read.

Where the files live is a :class:`FramesStore`: ``<lib>/frames`` by default, or a
directory elsewhere (a shared filesystem a cluster's workers mount) or an S3 prefix,
chosen at ``motionlib init --frames`` and recorded in ``<lib>/storage.json`` (see
docs/cluster.md).  On a filesystem, files are written under a temporary name, fsynced
and renamed into place before the catalog transaction that references them commits; on
S3 an object appears whole when its upload completes (there is no rename), so it is
written under its final name.  Either way a crash in between leaves an unreferenced
file that :func:`remove_orphans` deletes the next time a writer opens the library.

Integrity (docs/integrity.md): every page carries a Parquet CRC-32 page checksum,
verified on each read, and each motion's decoded frames have a BLAKE3 digest
(:func:`frames_digest`) that the catalog records at commit time.  :meth:`FrameReader.read`
is the one place frames are decoded, so every reader (export, analyze, retarget, simulate,
validate, vary, the report, the web server) gets both checks: a missing or unreadable file,
a page checksum failure or a digest mismatch is one :class:`~analysis.DamagedMotion` naming
the library, the motion, the file and what to do.
"""

from __future__ import annotations

import json
import os
import uuid
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import blake3
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from analysis import DamagedMotion, MotionLibError, SchemaError

from ._checkpoint import checkpoint

FRAMES_DIR = "frames"
TMP_PREFIX = ".tmp-"
#: ``<lib>/storage.json``: ``{"frames": URI}`` when the frames are not in ``<lib>/frames``.
STORAGE_FILE = "storage.json"

SCHEMA = pa.schema([
    pa.field("motion_id", pa.int64(), nullable=False),
    pa.field("channel_idx", pa.int32(), nullable=False),
    # A row holds its samples either as float64 (``values``, decimals = -1) or, when every
    # sample of the motion is exactly ``k / 10**decimals`` for int32 ``k`` (text formats
    # print a fixed number of decimals: CMU BVH has 4), as those integers (``ivalues``).
    pa.field("decimals", pa.int8(), nullable=False),
    pa.field("values", pa.list_(pa.field("item", pa.float64(), nullable=False)), nullable=True),
    pa.field("ivalues", pa.list_(pa.field("item", pa.int32(), nullable=False)), nullable=True),
])

_WRITE_OPTIONS = {
    "compression": "zstd",
    # zstd's fastest standard mode: on the 31 BVH files 35 ms against level 1's 39 ms to
    # write, for 3.78 against 3.77 MB (decompression does not depend on the level)
    "compression_level": -1,
    "use_dictionary": False,
    # keyed by the Parquet leaf path: a list column's own name is silently ignored
    # (found when ingest files turned out PLAIN-encoded, 2.4 instead of 1.6 B per value)
    "column_encoding": {"values.list.element": "BYTE_STREAM_SPLIT",
                        "ivalues.list.element": "DELTA_BINARY_PACKED"},
    "write_statistics": ["motion_id", "channel_idx"],
    # a CRC-32 per page, verified on every read (FrameReader): a flipped bit on disk is
    # an error naming the motion, never a silently different number
    "write_page_checksum": True,
}

#: Decimal places tried for the integer encoding.
MAX_DECIMALS = 6
#: The integer that stands for -0.0 (printed "-0.0000" is common in BVH files); never a
#: real ``k``, which stays below 2**31 - 1 in magnitude.
NEG_ZERO = np.int32(-(2**31))


def _decode(k: np.ndarray, decimals: int) -> np.ndarray:
    out = k / 10.0 ** decimals
    out[k == NEG_ZERO] = -0.0
    return out


#: Prefix of the digests this version writes and reads (see :func:`_digest_of_rows`).
DIGEST_PREFIX = "blake3:"


def _digest_of_rows(rows: np.ndarray) -> str:
    """Digest of the stacked rows ``[times, channel 0, ..., channel C-1]`` (C+1, n_frames).

    The layout (docs/integrity.md): shape header ``(n_frames, n_channels)`` as two
    little-endian int64, then the time row and every channel's samples, channel by
    channel, as little-endian float64: the array the reader assembles anyway.  BLAKE3, a
    cryptographic hash with SIMD: 3.3 GB/s on one core here, against 1.65 GB/s for
    SHA-256 (with the SHA extensions) and 0.79 GB/s for BLAKE2b; the digest is paid on
    every read.  The ``blake3:`` prefix names the algorithm, so another one can be added
    without a migration.
    """
    n_rows, n_frames = rows.shape
    h = blake3.blake3(np.array([n_frames, n_rows - 1], dtype="<i8").tobytes(), max_threads=1)
    h.update(memoryview(np.ascontiguousarray(rows, dtype="<f8")).cast("B"))
    return DIGEST_PREFIX + h.hexdigest()


def _stacked_rows(times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``[times, channel 0, ..., channel C-1]`` as one (C+1, n_frames) float64 array: the
    layout of the digest, and each channel contiguous for the integer encoding."""
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    rows = np.empty((values.shape[1] + 1, values.shape[0]), dtype="<f8")
    rows[0] = times
    rows[1:] = values.T
    return rows


def frames_digest(times: np.ndarray, values: np.ndarray) -> str:
    """Content digest (``blake3:<hex>``) of a motion's frames, as stored in the catalog.

    Parameters
    ----------
    times : ndarray, shape (n_frames,), seconds
    values : ndarray, shape (n_frames, n_channels)
    """
    return _digest_of_rows(_stacked_rows(times, values))


@dataclass(frozen=True)
class FrameRef:
    """Where a motion's frames are and what they must hash to (a catalog row's fields).

    ``digest`` is None only for a motion whose digest is not recorded yet (a library
    being upgraded): then only the page checksums are verified.
    """

    motion_id: int
    name: str
    file: str
    row_group: int
    digest: str | None


def motion_table(motion_id: int, times: np.ndarray, values: np.ndarray) -> pa.Table:
    """The row group of one motion.

    Parameters
    ----------
    motion_id : int
    times : ndarray, shape (n_frames,), seconds
    values : ndarray, shape (n_frames, n_channels)
    """
    return _table_of_rows(motion_id, _stacked_rows(times, values))


def encode_motion(motion_id: int, times: np.ndarray, values: np.ndarray) -> tuple[pa.Table, str]:
    """``(motion_table(...), frames_digest(...))`` from one stacked copy of the samples
    (ingest needs both; the transposition is a third of their cost)."""
    rows = _stacked_rows(times, values)
    return _table_of_rows(motion_id, rows), _digest_of_rows(rows)


def _table_of_rows(motion_id: int, rows: np.ndarray) -> pa.Table:
    from ._frames_kernel import decimal_encoding

    n_frames = rows.shape[1]
    n_channels = rows.shape[0] - 1
    # one compiled pass: per channel the smallest exact decimal count, and the integers
    decimals, k = decimal_encoding(rows[1:], MAX_DECIMALS, NEG_ZERO)
    dec = np.r_[-1, decimals].astype(np.int8)  # the time row stays float
    is_int = dec >= 0
    # each row's samples are a contiguous slice of the flat arrays
    lengths = np.full(n_channels + 1, n_frames, dtype=np.int32)
    f_off = np.zeros(n_channels + 2, dtype=np.int32)
    np.cumsum(np.where(is_int, 0, lengths), out=f_off[1:])
    i_off = np.zeros(n_channels + 2, dtype=np.int32)
    np.cumsum(np.where(is_int, lengths, 0), out=i_off[1:])
    flat = rows[~is_int].reshape(-1)
    floats = pa.ListArray.from_arrays(pa.array(f_off), pa.array(flat, pa.float64()),
                                      type=SCHEMA.field("values").type, mask=pa.array(is_int))
    ints = pa.ListArray.from_arrays(pa.array(i_off), pa.array(k, pa.int32()),
                                    type=SCHEMA.field("ivalues").type, mask=pa.array(~is_int))
    return pa.Table.from_arrays([
        pa.array(np.full(n_channels + 1, motion_id, dtype=np.int64)),
        pa.array(np.arange(-1, n_channels, dtype=np.int32)),
        pa.array(dec),
        floats,
        ints,
    ], schema=SCHEMA)


def _s3_filesystem() -> Any:
    """An S3 filesystem configured from the usual AWS environment variables.

    Credentials come from AWS's own chain (``AWS_ACCESS_KEY_ID``/``AWS_SECRET_ACCESS_KEY``/
    ``AWS_SESSION_TOKEN``, a profile, an instance role).  pyarrow does not read the
    endpoint variables itself, so ``AWS_ENDPOINT_URL_S3`` or ``AWS_ENDPOINT_URL`` (a
    MinIO, Ceph or test server) are passed explicitly; the region is ``AWS_REGION`` or
    ``AWS_DEFAULT_REGION`` (us-east-1 when neither is set, rather than pyarrow asking the
    network for the bucket's region on every connection).
    """
    from pyarrow import fs as pafs

    kwargs: dict[str, Any] = {
        "region": os.environ.get("AWS_REGION") or os.environ.get("AWS_DEFAULT_REGION")
        or "us-east-1"}
    endpoint = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL")
    if endpoint:
        scheme, sep, host = endpoint.partition("://")
        kwargs["endpoint_override"] = host.rstrip("/") if sep else endpoint
        kwargs["scheme"] = scheme if sep else "https"
    return pafs.S3FileSystem(**kwargs)


@dataclass(frozen=True)
class FramesStore:
    """Where a library's frames files are: a directory (local or shared) or an S3 prefix.

    Picklable (just the URI): a cluster's workers get it and open their own connection,
    with their own credentials.

    Parameters
    ----------
    uri : str
        An absolute directory path, or ``s3://bucket/prefix``.
    """

    uri: str

    @classmethod
    def parse(cls, text: str | Path) -> FramesStore:
        """A store from ``s3://bucket/prefix`` or a directory path (made absolute)."""
        text = str(text).strip()
        if text.startswith("s3://"):
            bucket, _, prefix = text[5:].partition("/")
            if not bucket:
                raise MotionLibError(f"frames location {text!r} names no bucket")
            return cls(f"s3://{bucket}/{prefix.strip('/')}".rstrip("/"))
        if "://" in text:
            raise MotionLibError(f"frames location {text!r}: use a directory or s3://bucket/prefix")
        return cls(str(Path(text).expanduser().resolve()))

    @property
    def is_s3(self) -> bool:
        return self.uri.startswith("s3://")

    @property
    def local_dir(self) -> Path:
        if self.is_s3:
            raise MotionLibError(f"frames store {self.uri} is not a directory")
        return Path(self.uri)

    def filesystem(self) -> tuple[Any, str]:
        """``(pyarrow FileSystem, base path)``; the S3 connection is made once per process."""
        if not self.is_s3:
            from pyarrow import fs as pafs

            return pafs.LocalFileSystem(), self.uri
        fs = _S3.get("fs")
        if fs is None:
            fs = _S3["fs"] = _s3_filesystem()
        return fs, self.uri[5:]

    def check(self) -> None:
        """Make the directory, or check that the S3 bucket exists (clear error if not)."""
        if not self.is_s3:
            self.local_dir.mkdir(parents=True, exist_ok=True)
            return
        from pyarrow import fs as pafs

        fs, base = self.filesystem()
        bucket = base.split("/", 1)[0]
        try:
            info = fs.get_file_info(bucket)
        except OSError as e:
            raise MotionLibError(f"cannot reach frames store {self.uri}: {e}") from None
        if info.type == pafs.FileType.NotFound:
            raise MotionLibError(f"frames store {self.uri}: bucket {bucket!r} does not exist")

    def names(self) -> list[str]:
        """Names of the frames files present (temporary ones included)."""
        if not self.is_s3:
            d = self.local_dir
            return [e.name for e in d.iterdir()] if d.is_dir() else []
        from pyarrow import fs as pafs

        fs, base = self.filesystem()
        infos = fs.get_file_info(pafs.FileSelector(base, allow_not_found=True))
        return [i.base_name for i in infos if i.type == pafs.FileType.File]

    def delete(self, name: str) -> None:
        if not self.is_s3:
            (self.local_dir / name).unlink(missing_ok=True)
            return
        fs, base = self.filesystem()
        try:
            fs.delete_file(f"{base}/{name}")
        except FileNotFoundError:
            pass

    def make_durable(self, names: Iterable[str]) -> None:
        """Frames files written with ``write_batch(..., durable=False)``, each fsynced
        and renamed to its name, then the directory fsynced once; a name already in
        place is left as it is (an S3 store has nothing to do)."""
        if self.is_s3:
            return
        directory = self.local_dir
        moved = False
        for name in names:
            tmp = directory / f"{TMP_PREFIX}{name}"
            if tmp.exists():
                _fsync(tmp)
                os.replace(tmp, directory / name)
                moved = True
            elif not (directory / name).exists():
                raise MotionLibError(f"frames file {directory / name} is missing (its "
                                     "worker's temporary file is gone)")
        if moved:
            _fsync(directory)
            checkpoint("frames-durable")

    def location(self, name: str) -> str:
        """Where frames file ``name`` is (a path or an ``s3://`` URI), for messages."""
        return str(self.local_dir / name) if not self.is_s3 else f"{self.uri}/{name}"

    def open(self, name: str, *, verify: bool = True) -> pq.ParquetFile:
        """A frames file for reading, its page checksums verified on every read unless
        ``verify`` is False; :class:`FileNotFoundError` when it is missing."""
        if not self.is_s3:
            path = self.local_dir / name
            if not path.exists():
                raise FileNotFoundError(f"frames file {path} is missing")
            return pq.ParquetFile(path, page_checksum_verification=verify)
        fs, base = self.filesystem()
        return pq.ParquetFile(fs.open_input_file(f"{base}/{name}"),
                              page_checksum_verification=verify)


#: This process's S3 connection (pyarrow's S3 client is thread-safe and costly to make).
_S3: dict[str, Any] = {}


def library_store(lib_path: Path) -> FramesStore:
    """The frames store of the library at ``lib_path`` (``storage.json``, else ``frames/``)."""
    config = Path(lib_path) / STORAGE_FILE
    if config.exists():
        try:
            uri = json.loads(config.read_text())["frames"]
        except (ValueError, KeyError, TypeError) as e:
            raise SchemaError(f"{config}: not a storage file ({e})") from None
        return FramesStore.parse(uri)
    return FramesStore(str(Path(lib_path).resolve() / FRAMES_DIR))


def set_library_store(lib_path: Path, store: FramesStore) -> None:
    """Record ``store`` as the frames location of a new library (written atomically)."""
    config = Path(lib_path) / STORAGE_FILE
    tmp = config.with_name(f"{TMP_PREFIX}{STORAGE_FILE}")
    tmp.write_text(json.dumps({"frames": store.uri}) + "\n")
    os.replace(tmp, config)


def _as_store(target: FramesStore | str | Path) -> FramesStore:
    """A store itself, or the store of the library directory ``target``."""
    return target if isinstance(target, FramesStore) else library_store(Path(target))


def frames_dir(lib_path: Path) -> Path:
    """The local frames directory of a library (an error when its frames are on S3)."""
    return library_store(lib_path).local_dir


def _fsync(path: Path) -> None:
    """fsync a file or a directory (its entries)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_batch(target: FramesStore | str | Path, tables: Sequence[pa.Table], *,
                durable: bool = True) -> str:
    """Write motions' row groups into a new frames file; returns its name.

    ``target`` is a :class:`FramesStore` or a library directory.  The file is complete
    and durable when this returns; until a catalog commit references it, it is an orphan.

    With ``durable=False`` (a directory store; an ingest pool worker) the file is left
    complete under its temporary name, not fsynced: the writer makes it durable
    (:meth:`FramesStore.make_durable`) right before the transaction that references it,
    so the worker goes on with its next files instead of waiting for the disk.  An S3
    object is always whole and final once written.
    """
    if not tables:
        raise ValueError("write_batch needs at least one motion")
    store = _as_store(target)
    name = f"{uuid.uuid4().hex}.parquet"
    if store.is_s3:
        fs, base = store.filesystem()
        # the object exists only once the upload completes: a killed writer leaves none
        with fs.open_output_stream(f"{base}/{name}") as out, \
                pq.ParquetWriter(out, SCHEMA, **_WRITE_OPTIONS) as writer:
            for table in tables:
                writer.write_table(table, row_group_size=table.num_rows)
        checkpoint("frames-written")
        return name
    directory = store.local_dir
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / f"{TMP_PREFIX}{name}"
    with pq.ParquetWriter(tmp, SCHEMA, **_WRITE_OPTIONS) as writer:
        for table in tables:
            writer.write_table(table, row_group_size=table.num_rows)
    if durable:
        _fsync(tmp)
        os.replace(tmp, directory / name)
        _fsync(directory)
    checkpoint("frames-written")
    return name


def remove_orphans(target: FramesStore | str | Path, referenced: Iterable[str]) -> list[str]:
    """Delete frames files no motion references (left by a crash); returns their names.

    Only call while holding the library's write lock: another writer's batch is
    unreferenced until its commit.
    """
    store = _as_store(target)
    keep = set(referenced)
    removed = []
    for name in store.names():
        if name.endswith(".parquet") and name not in keep:
            store.delete(name)
            removed.append(name)
    return removed


def _rows(table: pa.Table, ref: FrameRef) -> list[np.ndarray]:
    """Each row's samples as float64, decoding integer rows (files of either layout)."""
    floats = table.column("values").combine_chunks()
    if "ivalues" not in table.column_names:  # files written before the integer encoding
        off = floats.offsets.to_numpy()
        flat = floats.flatten().to_numpy()
        return [flat[a:b] for a, b in pairwise(off)]
    ints = table.column("ivalues").combine_chunks()
    decimals = table.column("decimals").to_numpy()
    f_off, f_flat = floats.offsets.to_numpy(), floats.flatten().to_numpy()
    i_off, i_flat = ints.offsets.to_numpy(), ints.flatten().to_numpy()
    rows = []
    for r, d in enumerate(decimals):
        if d < 0:
            if not floats[r].is_valid:
                raise ValueError(f"row group {ref.row_group}: row {r} has no values")
            rows.append(f_flat[f_off[r]:f_off[r + 1]])
        else:
            rows.append(_decode(i_flat[i_off[r]:i_off[r + 1]], int(d)))
    return rows


class FrameReader:
    """Reads and verifies motions' frames, keeping a few Parquet footers open.

    Parameters
    ----------
    target : FramesStore, str or Path
        The frames store, or a library directory (whose store is used).
    verify : bool
        Check Parquet page checksums and the motion's digest (default).  False exists only
        to measure what verification costs (benchmarks/bench_verify.py).
    library : str, optional
        The library named in errors (default: ``target`` when it is a directory, else the
        store's location).
    """

    def __init__(self, target: FramesStore | str | Path, cache_size: int = 16, *,
                 verify: bool = True, library: str | Path | None = None) -> None:
        self.store = _as_store(target)
        self._lib = str(library if library is not None else
                        target.uri if isinstance(target, FramesStore) else Path(target))
        self._files: OrderedDict[str, pq.ParquetFile] = OrderedDict()
        self._cache_size = cache_size
        self.verify = verify

    def _file(self, name: str) -> pq.ParquetFile:
        f = self._files.get(name)
        if f is None:
            f = self.store.open(name, verify=self.verify)
            self._files[name] = f
            if len(self._files) > self._cache_size:
                self._files.popitem(last=False)[1].close()
        else:
            self._files.move_to_end(name)
        return f

    def forget(self, name: str) -> None:
        """Drop a cached footer (the file was replaced or found damaged)."""
        f = self._files.pop(name, None)
        if f is not None:
            f.close()

    def read(self, ref: FrameRef) -> tuple[np.ndarray, np.ndarray]:
        """Times (n_frames,) and values (n_frames, n_channels) of one stored motion.

        Raises
        ------
        DamagedMotion
            The file is missing or unreadable, a page fails its checksum, the row group
            holds another motion or ragged rows, or the decoded frames differ from the
            digest recorded at commit time.
        """
        try:
            flat = self._decode(ref)
        except DamagedMotion:
            raise
        except Exception as e:
            # whatever decoding damaged bytes raises (Arrow, Thrift, zstd, a footer
            # pointing nowhere) means the stored bytes are not what was written; the
            # caller gets one error naming the motion.
            self.forget(ref.file)
            raise self._damaged(ref, _describe(e)) from e
        if self.verify and ref.digest is not None and _digest_of_rows(flat) != ref.digest:
            raise self._damaged(ref, "the decoded frames differ from their digest "
                                     f"(row group {ref.row_group})")
        return flat[0].copy(), np.ascontiguousarray(flat[1:].T)

    def _damaged(self, ref: FrameRef, problem: str) -> DamagedMotion:
        return DamagedMotion(self._lib, ref.motion_id, ref.name, self.store.location(ref.file),
                             problem)

    def _decode(self, ref: FrameRef) -> np.ndarray:
        """The rows ``[times, channel 0, ...]`` of one motion, shape (C+1, n_frames)."""
        table = self._file(ref.file).read_row_group(ref.row_group)
        ids = table.column("motion_id").to_numpy()
        if ids.size == 0 or np.any(ids != ref.motion_id):
            raise self._damaged(ref, f"row group {ref.row_group} does not hold this motion")
        channel_idx = table.column("channel_idx").to_numpy()
        order = np.argsort(channel_idx, kind="stable")
        if not np.array_equal(channel_idx[order], np.arange(-1, ids.size - 1)):
            raise self._damaged(ref, f"row group {ref.row_group} has channel rows "
                                     f"{sorted(channel_idx.tolist())}, not -1..{ids.size - 2}")
        rows = _rows(table, ref)
        n_frames = rows[0].size
        if any(r.size != n_frames for r in rows):
            raise self._damaged(ref, f"row group {ref.row_group} has ragged channels")
        return np.stack(rows)[order]

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()


def _describe(e: BaseException) -> str:
    """The first line of a decoding error, prefixed by what it means for the file."""
    if isinstance(e, FileNotFoundError):
        return "the file is missing"
    text = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    if "CRC checksum verification failed" in text:
        return f"a Parquet page fails its CRC-32 page checksum ({text})"
    return f"the file cannot be decoded ({type(e).__name__}: {text})"
