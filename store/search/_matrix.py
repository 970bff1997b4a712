"""The string-id matrix: structure search whose cost grows with the distinct strings.

A library has tens of channel names and ~10^4 distinct strings but ~10^7-10^8 structure
rows.  The matrix keeps, per (parameter set, channel name), one contiguous column of
string ids over a dense motion index (position ``p`` = the ``p``-th smallest motion id;
``sentinel`` = "this motion has no such channel").  A query term then costs:

* its dictionary work -- the channel glob over ``channel_names`` and the regex over
  ``strings``, done once per *distinct* string by :class:`store.search._search._Resolver` --
  turned into a boolean lookup table over string ids (the sentinel's slot False), and
* one numpy gather per named channel, ``lut.take(column)``: ~1 ms per 10^6 motions,
  with no SQL statement, no hash table and no per-row regex.

``segments()``/``count()`` totals are sums of ``weights.take(column)`` (the dictionary's
symbol counts, 0 at the sentinel).  The evaluation mirrors ``_MaskPlan`` of
:mod:`store.search._search` step for step (the same candidate restriction inside ``and``, the
same rows ranked and listed), so results, ranking and ``matches`` are identical.

Files: ``<lib>/index/matrix/{meta.json, motions.npy, ps<ID>.npy}``; ``ps<ID>.npy`` is a
``(channels, motions)`` array (uint16 when every string id fits, else int32) memory-mapped
read-only, so a command-line search pages in only the channels it names.  It is built
from the sorted search index at index (re)build time and carries the same fingerprint; a
stale or missing matrix is never used (the SQL path answers instead).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa

from analysis import QueryError

from ._query import ChannelMatch, Count, Node, Selector, _Compiler

__all__ = [
    "MATRIX_FORMAT",
    "MatrixPlan",
    "StringMatrix",
    "build_matrix",
    "dictionary_lookup",
    "load_matrix",
    "matrix_built",
    "matrix_search",
]

MATRIX_FORMAT = 2
MATRIX_DIR = "matrix"
#: candidates at most this many: later terms of an ``and`` read only their positions
#: (the same rule as the SQL path, so that the same rows are ranked)
RESTRICT_MAX = 200_000
#: reading one posting (a scattered write) costs about this many gathered motions
_POSTING_COST = 8


@dataclass(frozen=True)
class StringMatrix:
    """A loaded (memory-mapped) string-id matrix.

    Attributes
    ----------
    fingerprint : str
        The library fingerprint the matrix was built for.
    motion_ids : numpy.ndarray, shape (n_motions,)
        Every motion id, ascending; position ``p`` of a column is motion ``motion_ids[p]``.
    sentinel : int
        String id stored for "no such channel" (the largest string id + 1).
    columns : dict
        ``{param_set_id: {name_id: column}}``, each column shape (n_motions,).
    postings : dict
        ``{param_set_id: {name_id: (positions, offsets)}}``: the column's positions grouped
        by string id, shape (n_motions,), and ``offsets`` shape (sentinel + 2,): the
        positions holding string ``i`` are ``positions[offsets[i]:offsets[i + 1]]``.
    """

    fingerprint: str
    motion_ids: np.ndarray
    sentinel: int
    columns: dict
    postings: dict

    @property
    def size(self) -> int:
        return len(self.motion_ids)

    def positions(self, ids: np.ndarray) -> np.ndarray:
        """Positions of the given motion ids (ids not in the matrix are dropped)."""
        ids = np.asarray(ids, dtype=np.int64)
        pos = np.searchsorted(self.motion_ids, ids)
        pos = np.minimum(pos, max(self.size - 1, 0))
        return pos[self.motion_ids[pos] == ids] if self.size else pos[:0]


_CACHE: dict[str, StringMatrix] = {}


def _dir(lib_dir: Path) -> Path:
    return lib_dir / "index" / MATRIX_DIR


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
    try:
        meta = json.loads((d / "meta.json").read_text())
    except (OSError, ValueError):
        return None
    if (meta.get("format") != MATRIX_FORMAT or meta.get("fingerprint") != fingerprint
            or not meta.get("usable")):
        return None
    try:
        motion_ids = np.load(d / "motions.npy")
        cols: dict[int, dict[int, np.ndarray]] = {}
        posts: dict[int, dict[int, tuple[np.ndarray, np.ndarray]]] = {}
        for ps, names in meta["param_sets"].items():
            arr = np.load(d / f"ps{int(ps)}.npy", mmap_mode="r")
            post = np.load(d / f"ps{int(ps)}_postings.npy", mmap_mode="r")
            offs = np.load(d / f"ps{int(ps)}_offsets.npy")
            cols[int(ps)] = {int(n): arr[k] for k, n in enumerate(names)}
            posts[int(ps)] = {int(n): (post[k], offs[k]) for k, n in enumerate(names)}
    except (OSError, ValueError, KeyError):  # half-replaced by a concurrent rebuild
        return None
    m = StringMatrix(fingerprint, motion_ids, int(meta["sentinel"]), cols, posts)
    _CACHE[key] = m
    return m


def matrix_built(lib_dir: Path | None, fingerprint: str) -> bool:
    """Whether a matrix (usable or not) was built for ``fingerprint``: no rebuild needed."""
    if lib_dir is None:
        return False
    try:
        meta = json.loads((_dir(Path(lib_dir)) / "meta.json").read_text())
    except (OSError, ValueError):
        return False
    return meta.get("format") == MATRIX_FORMAT and meta.get("fingerprint") == fingerprint


def build_matrix(con: Any, table: str, lib_dir: Path, fingerprint: str) -> bool:
    """Build ``<lib>/index/matrix`` from the sorted index ``table``; True if usable.

    One statement per (parameter set, channel) reads that channel's rows (zonemap-pruned
    in the sorted index) and scatters them into the channel's column.  A library where
    one motion has two channels of the same name cannot be a matrix: the matrix is then
    marked unusable (searches take the SQL path) rather than silently dropping a row.
    """
    d = _dir(Path(lib_dir))
    tmp = d.with_name(f"{MATRIX_DIR}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    cur = con.cursor()
    try:
        motion_ids = np.sort(np.asarray(cur.sql("SELECT id FROM motions").fetchnumpy()["id"],
                                        dtype=np.int64))
        n = len(motion_ids)
        max_sid = int(cur.execute("SELECT coalesce(max(id), 0) FROM strings").fetchall()[0][0])
        sentinel = max_sid + 1
        dtype = np.uint16 if sentinel <= np.iinfo(np.uint16).max else np.int32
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
        usable = True
        for ps, names in by_ps.items():
            arr = np.lib.format.open_memmap(tmp / f"ps{ps}.npy", mode="w+", dtype=dtype,
                                            shape=(len(names), n))
            post = np.lib.format.open_memmap(tmp / f"ps{ps}_postings.npy", mode="w+",
                                             dtype=np.int32 if n < 2**31 else np.int64,
                                             shape=(len(names), n))
            offs = np.lib.format.open_memmap(tmp / f"ps{ps}_offsets.npy", mode="w+",
                                             dtype=np.int64, shape=(len(names), sentinel + 2))
            for k, nid in enumerate(names):
                t = cur.sql(f"SELECT motion_id, string_id FROM {table} WHERE param_set_id = ? "
                            "AND name_id = ?", params=[ps, nid]).to_arrow_table()
                mid = t.column("motion_id").to_numpy().astype(np.int64, copy=False)
                sid = t.column("string_id").to_numpy()
                if dense:
                    pos = pos_of[np.minimum(mid, len(pos_of) - 1)]
                else:
                    pos = np.minimum(np.searchsorted(motion_ids, mid), max(n - 1, 0))
                col = np.full(n, sentinel, dtype=dtype)
                col[pos] = sid
                # a duplicate (motion, name) or a row of an unknown motion: not a matrix
                if (len(mid) and (motion_ids[pos] != mid).any()) or \
                        int(np.count_nonzero(col != sentinel)) != len(mid):
                    usable = False
                    break
                arr[k] = col
                # postings: the positions grouped by string id (a stable radix sort of
                # the column), offsets[sid] .. offsets[sid + 1] delimiting each string's
                post[k] = np.argsort(col, kind="stable")
                offs[k, 0] = 0
                np.cumsum(np.bincount(col, minlength=sentinel + 1), out=offs[k, 1:])
            for a in (arr, post, offs):
                a.flush()
            del arr, post, offs
            if not usable:
                break
        np.save(tmp / "motions.npy", motion_ids)
        meta = {"format": MATRIX_FORMAT, "fingerprint": fingerprint, "usable": usable,
                "sentinel": sentinel, "motions": n,
                "param_sets": {str(ps): names for ps, names in by_ps.items()} if usable else {}}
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


# --------------------------------------------------------------------------- evaluation

_WEIGHTS: dict[tuple, np.ndarray] = {}


@dataclass(frozen=True)
class _Ranked:
    """A positive pattern term: its channels, the string ids it accepts, their coverage,
    and the positions where its rows exist (None: everywhere)."""

    columns: tuple  # ((name_id, column), ...)
    ids: np.ndarray  # the accepted string ids
    ok: np.ndarray  # (sentinel + 1,) bool
    cov: np.ndarray  # (sentinel + 1,) float64
    allowed: np.ndarray | None  # (n_motions,) bool
    #: ``{name_id: (positions, per-row coverage)}`` when the term was read from the
    #: postings: its score is then added row by row (cost: the matching rows)
    rows: dict | None = None

    @property
    def best(self) -> np.ndarray:
        """(sentinel + 1,) float64: the coverage of accepted strings, -1 elsewhere."""
        return np.where(self.ok, self.cov, -1.0)

    @property
    def gain(self) -> np.ndarray:
        """(sentinel + 1,) float64: the coverage of accepted strings, 0 elsewhere."""
        return np.where(self.ok, self.cov, 0.0)


class BooleanPlan:
    """The query algebra shared by both evaluation paths (``MatrixPlan`` here and
    ``store.search._search._MaskPlan``): ``and`` narrows later terms to the candidates so far
    (``restrict``), ``or``/``not`` are numpy ``|``/``~``, metadata filters are one SQL
    query.  Subclasses say how a structure term, a count total and a complement are
    evaluated over their masks."""

    con: Any
    ps: int
    src: str
    restrict: np.ndarray | None

    def node(self, n: Node, positive: bool) -> np.ndarray:
        from ._query import And, Meta, Not, Or

        if isinstance(n, And):
            saved = self.restrict
            out = self.node(n.items[0], positive)
            for x in n.items[1:]:
                cand = np.flatnonzero(out)
                if len(cand) <= RESTRICT_MAX and (saved is None or len(cand) < len(saved)):
                    self.restrict = cand
                out &= self.node(x, positive)
            self.restrict = saved
            return out
        if isinstance(n, Or):
            out = self.node(n.items[0], positive)
            for x in n.items[1:]:
                out |= self.node(x, positive)
            return out
        if isinstance(n, Not):
            saved, self.restrict = self.restrict, None  # the complement needs every motion
            out = self.complement(self.node(n.item, not positive))
            self.restrict = saved
            return out
        if isinstance(n, Meta):
            pred, params = _Compiler(self.ps, "m", self.src, None).meta(n)
            try:
                ids = self.con.execute(f"SELECT m.id FROM motions m WHERE {pred}",
                                       params).fetchnumpy()["id"]
            except duckdb.InvalidInputException as e:
                raise QueryError(f"bad regex {n.value!r} for {n.field} (RE2 syntax): "
                                 f"{str(e).splitlines()[0]}") from e
            return self.ids_mask(np.asarray(ids, dtype=np.int64))
        if isinstance(n, Count) and n.quant is None:
            return self.total(n, positive)
        return self.term(n, positive)

    def complement(self, mask: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def ids_mask(self, motion_ids: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def total(self, n: Count, positive: bool) -> np.ndarray:
        raise NotImplementedError

    def term(self, n: Node, positive: bool) -> np.ndarray:
        raise NotImplementedError


class MatrixPlan(BooleanPlan):
    """Evaluates an AST to a boolean mask over matrix positions.

    The same algebra as ``store.search._search._MaskPlan`` with each "fetch the rows of these
    channels whose string id is in this list" replaced by lookup-table gathers over the
    channels' columns.
    """

    def __init__(self, con: Any, ps: int, source: str, res: Any, mat: StringMatrix) -> None:
        self.con = con
        self.ps = ps
        self.src = source
        self.res = res
        self.mat = mat
        self.size = mat.size
        self.sentinel = mat.sentinel
        self.cols = mat.columns.get(ps, {})
        self.restrict: np.ndarray | None = None  # positions
        self.ranked: list[_Ranked] = []
        self.listed: list[Selector] = []

    # ---------------------------------------------------------------- helpers
    def columns(self, sel: Selector) -> tuple:
        return tuple((nid, self.cols[nid]) for nid in self.res.names(sel) if nid in self.cols)

    def mask(self, positions: np.ndarray) -> np.ndarray:
        m = np.zeros(self.size, dtype=bool)
        m[positions] = True
        return m

    def lut(self, ids: list[int], values: list | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Dense tables string id -> accepted / coverage (the sentinel's slot False / 0)."""
        ok = np.zeros(self.sentinel + 1, dtype=bool)
        cov = np.zeros(self.sentinel + 1, dtype=np.float64)
        if ids:
            a = np.asarray(ids, dtype=np.int64)
            keep = a < self.sentinel
            ok[a[keep]] = True
            if values is not None:
                cov[a[keep]] = np.asarray([0.0 if v is None else v for v in values],
                                          dtype=np.float64)[keep]
        return ok, cov

    def weights(self, symbol: str | None) -> np.ndarray:
        """Dense table string id -> symbol count (or segments), 0 at the sentinel."""
        key = (self.mat.fingerprint, symbol)
        w = _WEIGHTS.get(key)
        if w is None:
            from ._query import _COUNT_COL

            cur = self.con.cursor()
            try:
                t = cur.sql(f"SELECT id, {_COUNT_COL[symbol]} AS w FROM strings").to_arrow_table()
            finally:
                cur.close()
            ids = t.column("id").to_numpy()
            vals = np.nan_to_num(t.column("w").to_numpy(zero_copy_only=False).astype(np.float64))
            w64 = np.zeros(self.sentinel + 1, dtype=np.int64)
            keep = ids < self.sentinel
            w64[ids[keep]] = vals[keep].astype(np.int64)
            # narrow tables gather faster; totals are accumulated in int64
            w = w64.astype(np.int32) if w64.max(initial=0) < 2**31 else w64
            if len(_WEIGHTS) > 16:
                _WEIGHTS.clear()
            _WEIGHTS[key] = w
        return w

    def here(self, col: np.ndarray) -> np.ndarray:
        """The column at the current candidates (all positions when unrestricted)."""
        return col if self.restrict is None else col.take(self.restrict)

    def spread(self, local: np.ndarray) -> np.ndarray:
        """A mask over the current candidates as a mask over every position."""
        if self.restrict is None:
            return local
        out = np.zeros(self.size, dtype=bool)
        out[self.restrict] = local
        return out

    def n_here(self) -> int:
        return self.size if self.restrict is None else len(self.restrict)

    # ---------------------------------------------------------------- algebra
    def complement(self, mask: np.ndarray) -> np.ndarray:
        return ~mask

    def ids_mask(self, motion_ids: np.ndarray) -> np.ndarray:
        return self.mask(self.mat.positions(motion_ids))

    def total(self, n: Count, positive: bool) -> np.ndarray:
        return self._total(n, positive)

    def term(self, n: Node, positive: bool) -> np.ndarray:
        return self._term(n, positive)

    def _total(self, n: Count, positive: bool) -> np.ndarray:
        w = self.weights(n.symbol)
        k = self.n_here()
        cols = self.columns(n.selector)
        # the narrowest totals that cannot overflow: less memory traffic per gather
        top = int(w.max(initial=0)) * max(len(cols), 1)
        dt = next(t for t in (np.int16, np.int32, np.int64) if top < np.iinfo(t).max)
        w = w.astype(dt, copy=False)
        total = np.zeros(k, dtype=dt)
        zero_passes = bool(_np_cmp(n.op, np.zeros(1), n.value)[0])
        has = np.zeros(k, dtype=bool) if zero_passes else None
        # a reused output buffer: each fresh 10^6-element temporary costs ~1 ms of page
        # faults; mode="clip" because numpy copies `out` under the default "raise" (the
        # ids are in range by construction: every id <= sentinel < len(w))
        val = np.empty(k, dtype=w.dtype)
        for _, col in cols:
            c = self.here(col)
            total += w.take(c, out=val, mode="clip")
            if has is not None:
                has |= c != self.sentinel
        out = _np_cmp(n.op, total, n.value)
        if has is not None:  # a total of 0 passes: only motions that have such a channel
            out &= has
        if positive:
            self.listed.append(n.selector)
        return self.spread(out)

    def _term(self, n: Node, positive: bool) -> np.ndarray:
        ids, cov_list = self.res.strings(n)
        pattern = isinstance(n, ChannelMatch)
        ok, cov = self.lut(ids, cov_list if pattern else None)
        cols = self.columns(n.selector)  # type: ignore[union-attr]
        k = self.n_here()
        good_any = np.zeros(k, dtype=bool)
        rows = None
        if n.quant == "all":  # type: ignore[union-attr]
            bad_any = np.zeros(k, dtype=bool)
            for _, col in cols:
                c = self.here(col)
                g = ok.take(c)
                good_any |= g
                bad_any |= ~g & (c != self.sentinel)
            holds = self.spread(good_any & ~bad_any)
            # a copy: and/or combine the returned mask in place
            allowed: np.ndarray | None = holds.copy()
        elif self.restrict is None and cols and self._few(ids, cols):
            holds, rows = self._postings(ids, cols, cov if positive and pattern else None)
            allowed = None
        else:
            g = np.empty(k, dtype=bool)  # reused: see _total
            for _, col in cols:
                good_any |= ok.take(self.here(col), out=g, mode="clip")
            holds = self.spread(good_any)
            allowed = None if self.restrict is None else self.mask(self.restrict)
        if positive:
            if pattern:
                self.ranked.append(_Ranked(cols, self.ids(ids), ok, cov, allowed, rows))
            else:
                self.listed.append(n.selector)  # type: ignore[union-attr]
        return holds

    def ids(self, ids: list[int]) -> np.ndarray:
        a = np.asarray(ids, dtype=np.int64)
        return a[a < self.sentinel]

    def n_rows(self, a: np.ndarray, cols: tuple) -> int:
        """Rows of the channels ``cols`` holding one of the string ids ``a`` (offsets)."""
        posts = self.mat.postings[self.ps]
        return sum(int((posts[nid][1][a + 1] - posts[nid][1][a]).sum()) for nid, _ in cols)

    def rows(self, nid: int, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions of channel ``nid`` holding a string id of ``a`` (from the postings),
        and per string id of ``a`` its number of such positions, and ``a`` itself, both
        restricted to the ids present."""
        positions, offs = self.mat.postings[self.ps][nid]
        start, length = offs[a], offs[a + 1] - offs[a]
        nz = length > 0
        start, length, a = start[nz], length[nz], a[nz]
        total = int(length.sum())
        # every row index of the ranges [start, start + length), vectorised
        first = np.cumsum(length) - length
        idx = np.arange(total, dtype=np.int64) + np.repeat(start - first, length)
        return positions.take(idx), length, a

    def _few(self, ids: list[int], cols: tuple) -> bool:
        """Whether the term's rows are few enough to read from the postings (cost grows
        with the matching rows) rather than to gather every motion's string id."""
        return self.n_rows(self.ids(ids), cols) * _POSTING_COST < self.size * len(cols)

    def _postings(self, ids: list[int], cols: tuple, cov: np.ndarray | None,
                  ) -> tuple[np.ndarray, dict]:
        """The term's mask from the postings, and per channel its rows' positions and
        (with ``cov``) coverages."""
        out = np.zeros(self.size, dtype=bool)
        a = self.ids(ids)
        rows: dict = {}
        if len(a):
            for nid, _ in cols:
                at, length, present = self.rows(nid, a)
                out[at] = True
                if cov is not None:  # intp: numpy's fancy indexing converts otherwise
                    rows[nid] = (at.astype(np.intp), np.repeat(cov[present], length))
        return out, rows

    # ---------------------------------------------------------------- ranking
    def best(self, pos: np.ndarray):
        """Per ranked channel (ascending name id): ``(name_id, string ids, best coverage)``
        at ``pos``, coverage -1 where the channel matched no positive term."""
        by_name: dict[int, list[tuple[np.ndarray, _Ranked]]] = {}
        for r in self.ranked:
            for nid, col in r.columns:
                by_name.setdefault(nid, []).append((col, r))
        for nid in sorted(by_name):
            entries = by_name[nid]
            sid = entries[0][0].take(pos)
            if len(entries) == 1 and entries[0][1].allowed is None:
                # the usual case: one gather of a table "coverage, or -1 if not accepted"
                yield nid, sid, entries[0][1].best.take(sid)
                continue
            best = np.full(len(pos), -1.0)
            for _, r in entries:
                hit = r.ok.take(sid)
                if r.allowed is not None:
                    hit &= r.allowed.take(pos)
                cv = r.cov.take(sid)
                upd = hit & (cv > best)
                best[upd] = cv[upd]
            yield nid, sid, best

    def _simple(self) -> dict[int, _Ranked] | None:
        """``{name_id: term}`` when every ranked channel has one term accepting it
        everywhere (the usual case): one lookup-table gather per channel then suffices."""
        out: dict[int, _Ranked] = {}
        for r in self.ranked:
            if r.allowed is not None:
                return None
            for nid, _ in r.columns:
                if nid in out:
                    return None
                out[nid] = r
        return out

    def score(self, pos: np.ndarray) -> np.ndarray:
        """Score at ``pos`` (channels summed in name-id order, as the SQL path's bincount
        does, so the floats are identical)."""
        score = np.zeros(len(pos))
        simple = self._simple()
        if simple is not None and all(r.rows is not None for r in simple.values()):
            # every term was read from its postings: sum each matching row's coverage at
            # its position (one bincount; rows concatenated in name-id order, so every
            # motion's float sum is added in the same order as below)
            parts = [simple[nid].rows[nid] for nid in sorted(simple) if nid in simple[nid].rows]
            if not parts:
                return score
            full = np.bincount(np.concatenate([at for at, _ in parts]),
                               weights=np.concatenate([cv for _, cv in parts]),
                               minlength=self.size)
            return full.take(pos)
        if simple is not None:
            val = np.empty(len(pos))  # reused buffer: see _total
            for nid, sid in self._simple_ids(simple, pos):
                # a channel that matched no term adds 0.0: the same float sums
                score += simple[nid].gain.take(sid, out=val, mode="clip")
            return score
        for _, _, best in self.best(pos):
            score += np.maximum(best, 0.0)
        return score

    def _simple_ids(self, simple: dict, pos: np.ndarray):
        """``(name_id, string ids at pos)`` per ranked channel, in name order, through one
        reused buffer (consume each before the next)."""
        sid = None
        for nid in sorted(simple):
            col = self.cols[nid]
            sid = np.empty(len(pos), dtype=col.dtype) if sid is None else sid
            col.take(pos, out=sid, mode="clip")
            yield nid, sid

    def nmatch(self, pos: np.ndarray) -> np.ndarray:
        """Number of matched (ranked) channels at ``pos``."""
        n = np.zeros(len(pos), dtype=np.int64)
        simple = self._simple()
        if simple is not None:
            hit = np.empty(len(pos), dtype=bool)
            for nid, sid in self._simple_ids(simple, pos):
                n += simple[nid].ok.take(sid, out=hit, mode="clip")
            return n
        for _, _, best in self.best(pos):
            n += best >= 0
        return n

    def pairs(self, pos: np.ndarray) -> list[tuple[int, int, int, float | None]]:
        """``(motion_id, name_id, string_id, coverage)`` of the listed channels at ``pos``."""
        mids = self.mat.motion_ids[pos]
        out: list[tuple[int, int, int, float | None]] = []
        for nid, sid, best in self.best(pos):
            hit = best >= 0
            out += [(m, nid, s, c) for m, s, c in zip(mids[hit].tolist(), sid[hit].tolist(),
                                                      best[hit].tolist())]
        for sel in self.listed:
            for nid, col in self.columns(sel):
                sid = col.take(pos)
                hit = sid != self.sentinel
                out += [(m, nid, s, None) for m, s in zip(mids[hit].tolist(), sid[hit].tolist())]
        return out


_DICTS: dict[tuple[int, str], tuple] = {}


def dictionary_lookup(con: Any, fingerprint: str):
    """A function ``(name_ids, string_ids) -> ({id: name}, {id: string})`` over the
    dictionaries, loaded once per connection and fingerprint (one statement less per
    search).  Keyed by the connection too: two libraries can have the same fingerprint
    (the same files ingested in another order) but other dictionary ids."""
    key = (id(con), fingerprint)
    hit = _DICTS.get(key)
    # the entry keeps its connection object alive, so its id cannot be reused meanwhile
    d = hit[1] if hit is not None and hit[0] is con else None
    if d is None:
        cur = con.cursor()
        try:
            names = dict(cur.execute("SELECT id, name FROM channel_names").fetchall())
            t = cur.sql("SELECT id, string FROM strings").to_arrow_table()
        finally:
            cur.close()
        ids = t.column("id").to_numpy()
        where = np.zeros(int(ids.max(initial=0)) + 1, dtype=np.int64)
        where[ids] = np.arange(len(ids))
        d = (names, t.column("string").combine_chunks(), where)
        if len(_DICTS) > 4:
            _DICTS.clear()
        _DICTS[key] = (con, d)
    names, strings, where = d

    def lookup(nids: list[int], sids: list[int]) -> tuple[dict, dict]:
        s = np.asarray(sids, dtype=np.int64)
        return ({n: names[n] for n in nids},
                dict(zip(sids, strings.take(where[s]).to_pylist())) if len(s) else {})
    return lookup


_CMP = {"=": np.equal, "!=": np.not_equal, "<": np.less, "<=": np.less_equal,
        ">": np.greater, ">=": np.greater_equal}


def _np_cmp(op: str, a: np.ndarray, b: float) -> np.ndarray:
    # one comparison (a dict of all six results evaluated each on 10^6 totals: 3 ms)
    return _CMP[op](a, b)


def _top(score: np.ndarray, nmatch: Any, k: int) -> np.ndarray:
    """Indices (ascending) of the ``k`` best by (score desc, ``nmatch(indices)`` desc,
    index asc), in O(n): many motions tie on the score, and sorting every tie cost ~10 ms
    on 10^5; the matched-channel counts are computed for the tied motions only."""
    if len(score) > 256 * k:
        # the k-th best of every 64th score is at most the k-th best of all: keep only
        # the scores reaching it (a superset of the top k, ties included), then select
        sub = score[::64]
        low = np.partition(sub, len(sub) - k)[len(sub) - k]
        pre = np.flatnonzero(score >= low)
        if len(pre) < len(score):
            return pre[_top(score[pre], lambda idx: nmatch(pre[idx]), k)]
    thr = np.partition(score, len(score) - k)[len(score) - k]  # the k-th best score
    above = np.flatnonzero(score > thr)  # fewer than k
    ties = np.flatnonzero(score == thr)
    need = k - len(above)
    if len(ties) > need:
        nm = nmatch(ties)
        thr2 = np.partition(nm, len(nm) - need)[len(nm) - need]
        hi = ties[nm > thr2]
        ties = np.concatenate([hi, ties[nm == thr2][: need - len(hi)]])  # smallest first
    return np.sort(np.concatenate([above, ties]))


def cached_matrix(lib_dir: Path | None) -> StringMatrix | None:
    """The matrix this process last loaded for ``lib_dir`` (freshness unchecked)."""
    return None if lib_dir is None else _CACHE.get(str(_dir(Path(lib_dir))))


def matrix_search(plan: MatrixPlan, ast: Node, superseded: list, current_only: bool,
                  limit: int | None, sel: np.ndarray | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, list, int]:
    """Evaluate (unless ``sel``, the evaluated mask, is given), rank and list:
    ``(top motion ids, their scores, pairs, total)``."""
    if sel is None:
        sel = plan.node(ast, True)
    if current_only and superseded:
        sel &= ~plan.mask(plan.mat.positions(np.asarray(superseded, dtype=np.int64)))
    cand = np.flatnonzero(sel)
    total = len(cand)
    if plan.ranked:
        score = plan.score(cand)
        if limit is not None and 0 < int(limit) < len(cand):
            keep = _top(score, lambda idx: plan.nmatch(cand[idx]), int(limit))
            cand, score = cand[keep], score[keep]
        order = np.lexsort((cand, -plan.nmatch(cand), -score))
        cand, score = cand[order], score[order]
    else:
        score = np.zeros(len(cand))
    if limit is not None:
        cand, score = cand[: int(limit)], score[: int(limit)]
    return plan.mat.motion_ids[cand], score, plan.pairs(cand), total


def result_table(con: Any, ids: list[int], score: dict[int, float], pairs: list[tuple],
                  total: int, ps: int, source: str, engine: str,
                  lookup: Any = None, motion_meta: Any = None) -> pa.Table:
    """The result table of both search paths: names, metadata and matched channels of
    the ranked motions (a handful of rows).

    ``lookup(name_ids, string_ids) -> (names, strings)`` replaces the dictionary query;
    ``motion_meta(ids) -> {id: (name, version, category, description, duration_s)}`` (or
    None) the query of the motions' metadata.
    """
    nids = sorted({int(p[1]) for p in pairs})
    sids = sorted({int(p[2]) for p in pairs})
    names: dict[int, str] = {}
    strings: dict[int, str] = {}
    if pairs and lookup is not None:
        names, strings = lookup(nids, sids)
    elif pairs:
        for kind, i, text in con.execute(
                "SELECT 'n', id, name FROM channel_names WHERE id IN (SELECT unnest(?::BIGINT[])) "
                "UNION ALL SELECT 's', id, string FROM strings WHERE id IN (SELECT unnest(?::BIGINT[]))",
                [nids, sids]).fetchall():
            (names if kind == "n" else strings)[int(i)] = text
    matches: dict[int, dict[str, tuple[str, float | None]]] = {i: {} for i in ids}
    for mid, nid, sid, cov in pairs:
        ch = names[int(nid)]
        sid = int(sid)
        prev = matches[int(mid)].get(ch)
        if prev is None or (prev[1] is None and cov is not None):
            matches[int(mid)][ch] = (strings[sid], cov)
    meta: dict[int, tuple] = (motion_meta(ids) if motion_meta is not None and ids else None) or {}
    for lo in range(0, len(ids) if not meta else 0, 500):  # literal id lists: zonemaps prune
        chunk = ids[lo:lo + 500]
        meta.update({int(r[0]): r[1:] for r in con.execute(
            "SELECT id, name, version, category, description, duration_s FROM motions "
            f"WHERE id IN ({', '.join('?' * len(chunk))})", chunk).fetchall()})
    cols: dict[str, list] = {k: [] for k in ("id", "name", "version", "ref", "category",
                                             "description", "duration_s", "score", "n_matched",
                                             "matches")}
    for i in ids:
        name, version, cat, desc, dur = meta[i]
        cols["id"].append(i)
        cols["name"].append(name)
        cols["version"].append(version)
        cols["ref"].append(f"{name}@{version}")
        cols["category"].append(cat)
        cols["description"].append(desc)
        cols["duration_s"].append(dur)
        cols["score"].append(round(score.get(i, 0.0), 6))
        cols["n_matched"].append(len(matches[i]))
        cols["matches"].append([{"channel": ch, "string": s, "coverage": cov}
                                for ch, (s, cov) in sorted(matches[i].items())])
    schema = pa.schema([("id", pa.int64()), ("name", pa.string()), ("version", pa.int64()),
                        ("ref", pa.string()), ("category", pa.string()),
                        ("description", pa.string()), ("duration_s", pa.float64()),
                        ("score", pa.float64()), ("n_matched", pa.int64()),
                        ("matches", pa.list_(pa.struct([("channel", pa.string()),
                                                        ("string", pa.string()),
                                                        ("coverage", pa.float64())])))],
                       metadata={"total_matches": str(total), "param_set_id": str(ps),
                                 "index": source, "engine": engine})
    return pa.table(cols, schema=schema)
