"""The string-id matrix on disk: per channel a column of string codes over every motion,
cut into row blocks (partitions) of memory-mapped files, and the per-block operations that
:mod:`store.search._matrix` evaluates queries with.

Layout (``<lib>/index/matrix/``, docs/search.md "Scale"):

* ``meta.json``: format, fingerprint, whether the library can be a matrix at all, the
  string-id sentinel ("no such channel"), the partitions' position ranges and, per
  parameter set, its channels: name id, number of codes, code dtype, and per partition the
  byte offsets of the channel's codes and offsets.
* ``motions.npy``: every motion id, ascending (position ``p`` is motion ``motion_ids[p]``).
* ``ps<ID>_strings.npy``: per channel its *dictionary*, the distinct string ids it holds
  ascending, then the sentinel; a channel's **code** ``c`` stands for string
  ``strings[c]``, its last code for "no such channel".  A channel holds far fewer distinct
  strings than the library (~170 of ~10^4 in the CMU benchmark), so its codes are
  ``uint8`` when they fit (else ``uint16``, ``uint32``): the narrowest dtype per channel.
* ``part<K>/ps<ID>.codes``, ``.post``, ``.offs``: raw little-endian arrays, one segment per
  channel: the codes of the partition's motions; the partition's positions (local,
  ``int32``) grouped by code (postings: a stable sort of the codes); and ``offsets``
  (``int64``, ``n_codes + 2``): the positions holding code ``c`` are
  ``post[offs[c]:offs[c + 1]]``.

Why partitions: a term's cost is one pass over each named channel's codes, so at 10^7
motions the passes over the row blocks run on every core (:func:`each_part`, numba loops
releasing the GIL), each block's slice of the result mask stays in cache while the term's
channels are or-ed into it, and the build writes one block segment at a time (its memory
is one channel's rows, not the matrix).  A query's answer never depends on the partition
size: every operation here is position-wise, and the tests compare a library cut into
many partitions with the SQL path and the oracle.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["MATRIX_DIR", "MATRIX_FORMAT", "Column", "StringMatrix", "build_matrix",
           "cached_matrix", "load_matrix", "matrix_built"]

MATRIX_FORMAT = 3
MATRIX_DIR = "matrix"
#: motions per partition: 2^20 (a block's mask, 1 MB, stays in the core's cache while a
#: term's channels are or-ed into it; 10^7 motions are 10 blocks for the 2 cores here)
PART_ROWS = 1 << 20
#: matrices with fewer motions are evaluated with numpy on one thread (no numba import
#: for a small library's search; the answers are the same either way)
KERNEL_MIN = 1 << 18
_ALIGN = 8
#: threads a term's partitions are spread over (the calling thread and THREADS - 1 of the pool)
THREADS = max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class Column:
    """One (parameter set, channel) column.

    Attributes
    ----------
    strings : numpy.ndarray, shape (n_codes + 1,)
        The global string id of each code; the last entry is the matrix's sentinel.
    codes : tuple of numpy.ndarray
        Per partition, the code of each of its motions (memory-mapped).
    postings : tuple of (numpy.ndarray, numpy.ndarray)
        Per partition, its local positions grouped by code, and the offsets.
    files : tuple of (tuple, int, numpy.ndarray, int)
        Per partition, the partition's whole codes file viewed as ``uint8``, ``uint16``
        and ``uint32`` (shared by the file's channels), where this channel's codes start
        in units of its code width, the whole postings file (``int32``) and where this
        channel's postings start: what the one-pass ranking (:meth:`StringMatrix.top`)
        reads several channels of mixed widths through.
    """

    strings: np.ndarray
    codes: tuple
    postings: tuple
    files: tuple = ()

    @property
    def absent(self) -> int:
        """The code of "this motion has no such channel"."""
        return len(self.strings) - 1

    def local(self, table: np.ndarray) -> np.ndarray:
        """A table over global string ids (sentinel slot included) as a table over codes."""
        return table.take(self.strings)

    def codes_of(self, sids: np.ndarray) -> np.ndarray:
        """The codes of those string ids (ascending) the channel holds."""
        known = self.strings[:-1]
        at = np.minimum(np.searchsorted(known, sids), max(len(known) - 1, 0))
        return at[known[at] == sids] if len(known) else at[:0]


@dataclass(frozen=True)
class StringMatrix:
    """A loaded (memory-mapped) string-id matrix.

    Attributes
    ----------
    fingerprint : str
        The library fingerprint the matrix was built for.
    motion_ids : numpy.ndarray, shape (n_motions,)
        Every motion id, ascending; position ``p`` is motion ``motion_ids[p]``.
    sentinel : int
        String id standing for "no such channel" (the largest string id + 1).
    bounds : numpy.ndarray, shape (n_parts + 1,)
        Partition ``k`` holds positions ``bounds[k]`` to ``bounds[k + 1] - 1``.
    columns : dict
        ``{param_set_id: {name_id: Column}}``.
    """

    fingerprint: str
    motion_ids: np.ndarray
    sentinel: int
    bounds: np.ndarray
    columns: dict
    _last_split: list = field(default_factory=list, compare=False, repr=False)

    @property
    def size(self) -> int:
        return len(self.motion_ids)

    @property
    def n_parts(self) -> int:
        return len(self.bounds) - 1

    def positions(self, ids: np.ndarray) -> np.ndarray:
        """Positions of the given motion ids (ids not in the matrix are dropped)."""
        ids = np.asarray(ids, dtype=np.int64)
        pos = np.searchsorted(self.motion_ids, ids)
        pos = np.minimum(pos, max(self.size - 1, 0))
        return pos[self.motion_ids[pos] == ids] if self.size else pos[:0]

    # ------------------------------------------------------------ per-partition work
    def kernels(self) -> Any:
        """The numba loops, or None for a small matrix (numpy on one thread)."""
        if self.size < KERNEL_MIN:
            return None
        from . import _kernels

        return _kernels

    def each_part(self, fn: Any, n: int | None = None) -> list:
        """``[fn(k) for k in range(n)]`` (default: the partitions), on this thread and
        ``THREADS - 1`` pool threads when the matrix is large enough for the numba loops
        (which release the GIL): one hand-off per operation, not one per partition (each
        costs ~0.1-1 ms under load).  The threads take the next partition from a shared
        counter rather than a fixed half each: on a loaded machine a pool thread may get
        its core late, and with fixed halves the caller then waited for it (measured
        slower than one thread alone at load 3 on 2 cores); now the caller takes over the
        partitions the late thread has not started."""
        n = self.n_parts if n is None else n
        if self.kernels() is None or n < 2:
            return [fn(k) for k in range(n)]
        out: list = [None] * n
        nxt = itertools.count()  # next() on a count is atomic under the GIL

        def work() -> None:
            for k in iter(nxt.__next__, None):
                if k >= n:
                    return
                out[k] = fn(k)

        futs = [_pool().submit(work) for _ in range(min(n, THREADS) - 1)]
        try:
            work()
        finally:
            for f in futs:
                f.result()
        return out

    def split(self, pos: np.ndarray) -> list[tuple[int, Any, np.ndarray]]:
        """``(partition, where in pos, local positions)`` for positions ``pos`` (sorted or
        not; ``where`` is a slice for sorted positions, else an index array).  The last
        split is remembered: ranking reads every channel at the same positions."""
        # one tuple read and one list store: atomic under the GIL, so concurrent searches
        # (the web server's threads) never see another's half-written entry; the entry
        # holds ``pos`` itself, so its id cannot be reused while it is compared
        last = self._last_split[0] if self._last_split else None
        if last is not None and last[0] is pos:
            return last[1]
        out = self._split(np.asarray(pos, dtype=np.int64))
        self._last_split[:] = [(pos, out)]
        return out

    def _split(self, pos: np.ndarray) -> list[tuple[int, Any, np.ndarray]]:
        if not len(pos):
            return []
        if len(pos) < 2 or bool((pos[1:] >= pos[:-1]).all()):
            cut = np.searchsorted(pos, self.bounds)
            return [(k, slice(int(cut[k]), int(cut[k + 1])),
                     pos[cut[k]:cut[k + 1]] - self.bounds[k])
                    for k in range(self.n_parts) if cut[k + 1] > cut[k]]
        part = np.searchsorted(self.bounds, pos, "right") - 1
        out = []
        for k in np.unique(part).tolist():
            where = np.flatnonzero(part == k)
            out.append((k, where, pos[where] - self.bounds[k]))
        return out

    def or_into(self, luts: list[tuple[Column, np.ndarray]], out: np.ndarray,
                at: np.ndarray | None = None) -> None:
        """``out |= lut[code]`` for each ``(column, lut)``, over every position (``out``
        over all positions) or over the positions ``at`` (``out`` aligned with ``at``).
        A partition's channels one after the other: its slice of ``out`` stays in cache."""
        self._lut_into(luts, out, at, "or_lut", "or_lut_at", np.bitwise_or)

    def add_into(self, luts: list[tuple[Column, np.ndarray]], out: np.ndarray,
                 at: np.ndarray | None = None) -> None:
        """``out += lut[code]`` for each ``(column, lut)``, over every position or over
        the positions ``at``."""
        self._lut_into(luts, out, at, "add_lut", "add_lut_at", np.add)

    def _lut_into(self, luts: list[tuple[Column, np.ndarray]], out: np.ndarray, at: np.ndarray | None,
                  kernel: str, kernel_at: str, ufunc: np.ufunc) -> None:
        """``out = ufunc(out, lut[code])`` per partition, by the compiled kernels where the
        target is a view of ``out`` (all positions, or sorted ``at``: a slice), else numpy."""
        kern = self.kernels()
        if at is None:
            def one(k: int) -> None:
                sl = slice(int(self.bounds[k]), int(self.bounds[k + 1]))
                for col, lut in luts:
                    if kern is not None:
                        getattr(kern, kernel)(col.codes[k], lut, out[sl])
                    else:
                        ufunc(out[sl], lut.take(col.codes[k]), out=out[sl])
            self.each_part(one)
            return
        parts = self.split(at)
        if kern is not None and parts and isinstance(parts[0][1], slice):
            def one_at(i: int) -> None:
                k, where, local = parts[i]
                for col, lut in luts:
                    getattr(kern, kernel_at)(col.codes[k], lut, local, out[where])
            self.each_part(one_at, len(parts))
            return
        for k, where, local in parts:
            for col, lut in luts:
                # an index array selects a copy: assign the result back
                out[where] = ufunc(out[where], lut.take(col.codes[k].take(local)))

    def take(self, col: Column, lut: np.ndarray, pos: np.ndarray,
             out: np.ndarray | None = None) -> np.ndarray:
        """``lut[code]`` at the positions ``pos`` (any order)."""
        if out is None:
            out = np.empty(len(pos), dtype=lut.dtype)
        kern = self.kernels()
        for k, where, local in self.split(pos):
            if kern is not None and isinstance(where, slice):
                kern.take_at(col.codes[k], lut, local, out[where])
            else:
                out[where] = lut.take(col.codes[k].take(local))
        return out

    def nonzero(self, mask: np.ndarray) -> np.ndarray:
        """``flatnonzero(mask)`` over all positions, the partitions counted and filled in
        parallel."""
        kern = self.kernels()
        if kern is None:
            return np.flatnonzero(mask)
        b = self.bounds
        counts = self.each_part(lambda k: int(np.count_nonzero(mask[b[k]:b[k + 1]])))
        start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        out = np.empty(int(start[-1]), dtype=np.int64)
        self.each_part(lambda k: kern.nonzero(mask[b[k]:b[k + 1]], int(b[k]),
                                              out[start[k]:start[k + 1]]))
        return out

    def top(self, terms: list[tuple[Column, np.ndarray, np.ndarray]], k: int,
            hidden: np.ndarray | None = None, rows: bool = False,
            ) -> tuple[np.ndarray, np.ndarray, int]:
        """The ``k`` best candidates in one pass per partition (numba loops only).

        ``terms``: per ranked channel, in the order its gains are summed, ``(column,
        gain, ok)`` with ``gain`` (float64) and ``ok`` (bool) tables over the column's
        codes.  Candidates: the positions where some channel's code is ``ok``, minus the
        sorted positions ``hidden`` (a one-term query evaluated by this pass itself).  Each
        partition keeps its best ``k`` by (score desc, matched channels desc, position
        asc) and the partitions' lists are merged: the same rows, in the same order, as
        ranking the whole candidate list.  With ``rows`` the candidates are
        read from the postings of the accepted codes (cost: the matching rows) instead of
        a pass over every code.  Returns ``(positions, scores, candidates)``, best first.
        """
        kern = self.kernels()
        if not terms or not self.n_parts:
            return np.zeros(0, dtype=np.int64), np.zeros(0), 0
        width = np.asarray([col.codes[0].dtype.itemsize for col, _, _ in terms], dtype=np.int64)
        wide = max(len(g) for _, g, _ in terms)
        gain = np.zeros((len(terms), wide))
        ok = np.zeros((len(terms), wide), dtype=np.uint8)
        for c, (_, g, o) in enumerate(terms):
            gain[c, :len(g)] = g
            ok[c, :len(o)] = o
        # the most a candidate with m matched channels can score, summed as its score is
        bound = np.zeros(len(terms) + 1)
        gmax = float(gain.max(initial=0.0))
        for m in range(1, len(terms) + 1):
            bound[m] = bound[m - 1] + gmax
        bound[0] = -np.inf  # no channel matched: not a candidate
        b = self.bounds
        hid = np.zeros(0, dtype=np.int64) if hidden is None else np.asarray(hidden, np.int64)
        cut = np.searchsorted(hid, b)

        accepted = [np.flatnonzero(o) for _, _, o in terms] if rows else []
        row_gain = (np.concatenate([g[a] for (_, g, _), a in zip(terms, accepted)])
                    if rows else gain[:0, 0])

        def one(p: int) -> tuple:
            views = terms[0][0].files[p][0]
            start = np.asarray([col.files[p][1] for col, _, _ in terms], dtype=np.int64)
            s, m, at = np.empty(k), np.empty(k, dtype=np.int64), np.empty(k, dtype=np.int64)
            if rows:
                offs = [col.postings[p][1] for col, _, _ in terms]
                base = [col.files[p][3] for col, _, _ in terms]
                lo = np.concatenate([b0 + o[a] for b0, o, a in zip(base, offs, accepted)])
                hi = np.concatenate([b0 + o[a + 1] for b0, o, a in zip(base, offs, accepted)])
                count, kept = kern.top_rows(int(b[p + 1] - b[p]), terms[0][0].files[p][2], lo,
                                            hi, row_gain, hid[cut[p]:cut[p + 1]] - b[p],
                                            int(b[p]), s, m, at)
                return count, s[:kept], m[:kept], at[:kept]
            count, kept = kern.top_block(*views, start, width, gain, ok, bound,
                                         int(b[p + 1] - b[p]),
                                         hid[cut[p]:cut[p + 1]] - b[p], int(b[p]), s, m, at)
            return count, s[:kept], m[:kept], at[:kept]

        parts = self.each_part(one)
        s = np.concatenate([x[1] for x in parts])
        m = np.concatenate([x[2] for x in parts])
        at = np.concatenate([x[3] for x in parts])
        order = np.lexsort((at, -m, -s))[:k]
        return at[order], s[order], sum(x[0] for x in parts)

    def postings_count(self, col: Column, codes: np.ndarray) -> int:
        """Positions holding one of the codes ``codes``, over every partition."""
        return sum(int((offs[codes + 1] - offs[codes]).sum()) for _, offs in col.postings)

    def postings_rows(self, col: Column, codes: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Positions (global, ascending within each code) holding one of ``codes``, and
        per position its code, partition after partition."""
        at, code = [], []
        for k, (post, offs) in enumerate(col.postings):
            start, length = offs[codes], offs[codes + 1] - offs[codes]
            nz = length > 0
            start, length, c = start[nz], length[nz], codes[nz]
            total = int(length.sum())
            if not total:
                continue
            first = np.cumsum(length) - length
            idx = np.arange(total, dtype=np.int64) + np.repeat(start - first, length)
            at.append(post.take(idx).astype(np.int64) + int(self.bounds[k]))
            code.append(np.repeat(c, length))
        if not at:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        return np.concatenate(at), np.concatenate(code)


_POOL: list = []


def _pool() -> ThreadPoolExecutor:
    # per process: a forked child (parallel ingest) inherits the pool but not its threads
    if not _POOL or _POOL[0][0] != os.getpid():
        _POOL[:] = [(os.getpid(), ThreadPoolExecutor(max_workers=THREADS,
                                                      thread_name_prefix="motionlib-matrix"))]
    return _POOL[0][1]


# --------------------------------------------------------------------------- load

_CACHE: dict[str, StringMatrix] = {}


def _dir(lib_dir: Path) -> Path:
    return lib_dir / "index" / MATRIX_DIR


def _read_meta(d: Path) -> dict | None:
    try:
        return json.loads((d / "meta.json").read_text())
    except (OSError, ValueError):
        return None


def load_matrix(lib_dir: Path | None, fingerprint: str) -> StringMatrix | None:
    """The matrix of ``lib_dir`` if it was built for ``fingerprint``, else None.

    Cached per process (the columns stay memory-mapped between searches).
    """
    if lib_dir is None:
        return None
    d = _dir(Path(lib_dir))
    key = str(d)
    hit = _CACHE.get(key)
    if hit is not None and hit.fingerprint == fingerprint:
        return hit
    meta = _read_meta(d)
    if (meta is None or meta.get("format") != MATRIX_FORMAT
            or meta.get("fingerprint") != fingerprint or not meta.get("usable")):
        return None
    try:
        motion_ids = np.load(d / "motions.npy")
        parts = [tuple(p) for p in meta["parts"]]
        bounds = np.asarray([p[0] for p in parts] + [meta["motions"]], dtype=np.int64)
        cols: dict[int, dict[int, Column]] = {}
        for ps, spec in meta["param_sets"].items():
            strings = np.load(d / f"ps{int(ps)}_strings.npy")
            maps = [tuple(_map(d / f"part{k}" / f"ps{int(ps)}.{ext}")
                          for ext in ("codes", "post", "offs")) for k in range(len(parts))]
            views = [_widths(m[0]) for m in maps]
            post32 = [_widths(m[1])[0][: len(m[1]) // 4 * 4].view(np.int32) for m in maps]
            cols[int(ps)] = {}
            for j, nid in enumerate(spec["names"]):
                n_codes = spec["n_codes"][j]
                dt = np.dtype(spec["dtypes"][j])
                s0 = spec["strings_at"][j]
                codes, posts, files = [], [], []
                for k, (lo, hi) in enumerate(parts):
                    m = hi - lo
                    c_at, p_at = spec["codes_at"][k][j], spec["post_at"][k][j]
                    o_at = spec["offs_at"][k][j]
                    cbuf, pbuf, obuf = maps[k]
                    codes.append(cbuf[c_at:c_at + m * dt.itemsize].view(dt))
                    posts.append((pbuf[p_at:p_at + m * 4].view(np.int32),
                                  obuf[o_at:o_at + (n_codes + 2) * 8].view(np.int64)))
                    # (segments are aligned)
                    files.append((views[k], c_at // dt.itemsize, post32[k], p_at // 4))
                cols[int(ps)][int(nid)] = Column(strings[s0:s0 + n_codes + 1], tuple(codes),
                                                 tuple(posts), tuple(files))
    except (OSError, ValueError, KeyError, IndexError):  # half-replaced by a concurrent rebuild
        return None
    m = StringMatrix(fingerprint, motion_ids, int(meta["sentinel"]), bounds, cols)
    _CACHE[key] = m
    return m


def _widths(buf: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A codes file as ``uint8``, ``uint16`` and ``uint32`` arrays (one numba signature
    for channels of any code width)."""
    u8 = np.asarray(buf)
    return u8, u8[: len(u8) // 2 * 2].view(np.uint16), u8[: len(u8) // 4 * 4].view(np.uint32)


def _map(path: Path) -> np.ndarray:
    if path.stat().st_size == 0:
        return np.zeros(0, dtype=np.uint8)
    return np.memmap(path, dtype=np.uint8, mode="r")


def matrix_built(lib_dir: Path | None, fingerprint: str) -> bool:
    """Whether a matrix (usable or not) was built for ``fingerprint``: no rebuild needed."""
    if lib_dir is None:
        return False
    meta = _read_meta(_dir(Path(lib_dir)))
    return (meta is not None and meta.get("format") == MATRIX_FORMAT
            and meta.get("fingerprint") == fingerprint)


def cached_matrix(lib_dir: Path | None) -> StringMatrix | None:
    """The matrix this process last loaded for ``lib_dir`` (freshness unchecked)."""
    return None if lib_dir is None else _CACHE.get(str(_dir(Path(lib_dir))))


# --------------------------------------------------------------------------- build

def _code_dtype(n_codes: int) -> np.dtype:
    # n_codes + 1 values (the "no such channel" code last)
    return np.dtype(next(t for t in (np.uint8, np.uint16, np.uint32)
                         if n_codes <= np.iinfo(t).max))


def _append(f: Any, data: np.ndarray) -> int:
    """Append ``data`` to the open file ``f`` at an aligned offset; returns the offset."""
    at = f.tell()
    pad = -at % _ALIGN
    if pad:
        f.write(b"\0" * pad)
        at += pad
    f.write(np.ascontiguousarray(data).astype(data.dtype.newbyteorder("<"), copy=False).tobytes())
    return at


def build_matrix(con: Any, table: str, lib_dir: Path, fingerprint: str,
                 part_rows: int | None = None) -> bool:
    """Build ``<lib>/index/matrix`` from the sorted index ``table``; True if usable.

    One statement per (parameter set, channel) reads that channel's rows (zonemap-pruned
    in the sorted index); its codes are scattered into one column and written partition
    by partition, with the partition's postings, so memory holds one channel at a time.
    A library where one motion has two channels of the same name cannot be a matrix: it
    is then marked unusable (searches take the SQL path) rather than silently dropping a
    row.
    """
    part_rows = int(part_rows or PART_ROWS)
    d = _dir(Path(lib_dir))
    tmp = d.with_name(f"{MATRIX_DIR}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    cur = con.cursor()
    try:
        motion_ids = np.sort(np.asarray(cur.sql("SELECT id FROM motions").fetchnumpy()["id"],
                                        dtype=np.int64))
        n = len(motion_ids)
        parts = [(lo, min(lo + part_rows, n)) for lo in range(0, n, part_rows)]
        max_sid = int(cur.execute("SELECT coalesce(max(id), 0) FROM strings").fetchall()[0][0])
        sentinel = max_sid + 1
        pairs = cur.execute(f"SELECT DISTINCT param_set_id, name_id FROM {table} "
                            "ORDER BY ALL").fetchall()
        # motion id -> position: a dense table when the ids are dense (the usual case)
        dense = n and int(motion_ids[-1]) < 4 * n + 1024
        if dense:
            pos_of = np.full(int(motion_ids[-1]) + 1, -1, dtype=np.int64)
            pos_of[motion_ids] = np.arange(n)
        by_ps: dict[int, list[int]] = {}
        for ps, nid in pairs:
            by_ps.setdefault(int(ps), []).append(int(nid))
        for k in range(len(parts)):
            (tmp / f"part{k}").mkdir()
        usable = True
        specs: dict[str, dict] = {}
        for ps, names in by_ps.items():
            spec: dict[str, list] = {"names": names, "n_codes": [], "dtypes": [],
                                     "strings_at": [], "codes_at": [[] for _ in parts],
                                     "post_at": [[] for _ in parts],
                                     "offs_at": [[] for _ in parts]}
            dictionary: list[np.ndarray] = []
            files = [tuple(open(tmp / f"part{k}" / f"ps{ps}.{ext}", "wb")  # noqa: SIM115
                           for ext in ("codes", "post", "offs")) for k in range(len(parts))]
            try:
                for nid in names:
                    t = cur.sql(f"SELECT motion_id, string_id FROM {table} WHERE "
                                "param_set_id = ? AND name_id = ?", params=[ps, nid]
                                ).to_arrow_table()
                    mid = t.column("motion_id").to_numpy().astype(np.int64, copy=False)
                    sid = t.column("string_id").to_numpy().astype(np.int64, copy=False)
                    del t
                    if dense:
                        pos = pos_of[np.minimum(mid, len(pos_of) - 1)]
                    else:
                        pos = np.minimum(np.searchsorted(motion_ids, mid), max(n - 1, 0))
                    # a row of an unknown motion or string, or a duplicate (motion, name):
                    # not a matrix
                    if len(mid) and ((pos < 0).any() or (motion_ids[pos] != mid).any()
                                     or sid.min() < 0 or sid.max() >= sentinel):
                        usable = False
                        break
                    # the channel's dictionary and each row's code by a count and a
                    # lookup over the string ids (np.unique would sort 10^7 rows)
                    strings = np.flatnonzero(np.bincount(sid, minlength=1)).astype(np.int64)
                    dt = _code_dtype(len(strings))
                    code_of = np.zeros(sentinel + 1, dtype=dt)
                    code_of[strings] = np.arange(len(strings), dtype=dt)
                    col = np.full(n, len(strings), dtype=dt)
                    col[pos] = code_of.take(sid)
                    del code_of
                    del mid, sid
                    if int(np.count_nonzero(col != len(strings))) != len(pos):
                        usable = False
                        break
                    del pos
                    spec["n_codes"].append(len(strings))
                    spec["dtypes"].append(dt.str)
                    spec["strings_at"].append(sum(len(s) for s in dictionary))
                    dictionary.append(np.append(strings, sentinel).astype(np.int64))
                    for k, (lo, hi) in enumerate(parts):
                        fc, fp, fo = files[k]
                        block = col[lo:hi]
                        spec["codes_at"][k].append(_append(fc, block))
                        # postings: the positions grouped by code (a stable radix sort)
                        spec["post_at"][k].append(
                            _append(fp, np.argsort(block, kind="stable").astype(np.int32)))
                        offs = np.zeros(len(strings) + 2, dtype=np.int64)
                        np.cumsum(np.bincount(block, minlength=len(strings) + 1), out=offs[1:])
                        spec["offs_at"][k].append(_append(fo, offs))
                    del col
            finally:
                for fs in files:
                    for f in fs:
                        f.close()
            if not usable:
                break
            np.save(tmp / f"ps{ps}_strings.npy",
                    np.concatenate(dictionary) if dictionary else np.zeros(0, np.int64))
            specs[str(ps)] = spec
        np.save(tmp / "motions.npy", motion_ids)
        meta = {"format": MATRIX_FORMAT, "fingerprint": fingerprint, "usable": usable,
                "sentinel": sentinel, "motions": n, "parts": parts,
                "param_sets": specs if usable else {}}
        (tmp / "meta.json").write_text(json.dumps(meta))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        cur.close()
    # replace the old matrix: readers holding its memory maps keep the old files' inodes
    old = d.with_name(f"{MATRIX_DIR}.old-{os.getpid()}")
    if d.exists():
        d.rename(old)
    tmp.rename(d)
    shutil.rmtree(old, ignore_errors=True)
    _CACHE.pop(str(d), None)
    return usable
