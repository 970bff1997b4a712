"""Structure search, structural similarity and the ``motion_strings`` SQL view.

How a search runs
-----------------
1. The query is parsed and compiled by :mod:`store.search._query`.
2. Dictionaries first: each term's channel glob is evaluated over ``channel_names``
   (tens of rows) and its regex over ``strings`` (one row per *distinct* string); the
   results are integer id lists, memoised for the query (for a Library, per pattern
   until its catalog changes: see :func:`_lib_cache`, which also keeps the library state,
   so that repeated searches of an unchanged library run no SQL but new patterns' lookups).
3. With a fresh **string-id matrix** (:mod:`store.search._matrix`: per channel a column
   of string codes over every motion in row-block partitions, plus postings) each term is
   a lookup table over the string ids passed over its channels' codes, partition by
   partition on every core: no SQL on the big table at all.
   Otherwise only those ids meet the **search index**: a copy of ``structures(param_set_id,
   name_id, string_id, motion_id)`` sorted by those columns, in ``<lib>/index/search.duckdb``
   (zonemaps let a term read only its channels' row groups).  Both are rebuilt when the
   library's fingerprint changes (counts of structures rows, strings, channel names,
   parameter sets, and a hash of the motion ids); a read-only library with neither fresh
   is searched over ``structures`` directly (same results, slower).
4. Ranking (documented in docs/search.md): ``score`` = sum over the motion's matched
   channels of the fraction of the channel's string covered by the pattern (the length
   of the regex's first match / the string's length; 1 for ``=``); count terms list
   their channels but add nothing.  Order: score desc, matched channels desc, id asc.

``similar`` compares the strings of corresponding channels (same channel name) with the
Levenshtein distance normalised by the longer string, ``d = lev(a, b) / max(|a|, |b|)``
in [0, 1], averaged over the reference motion's channels that match the glob; a channel
the other motion lacks counts 1.  Distances are computed once per distinct
(channel, string) pair, then aggregated per motion.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa

from analysis import NotFound, QueryError

from . import _matrix as _sm
from ._query import ChannelMatch, Count, Node, Selector, parse

__all__ = ["MOTION_STRINGS_SQL", "ensure_search_index", "ensure_views", "forget_patterns",
           "rebuild_search_index",
           "search", "search_rows", "similar", "structure_groups"]

INDEX_DB = "motionlib_search"
INDEX_FORMAT = 1

#: The view as of today.  Migration 0003 creates it (with its own frozen copy, as a
#: migration must); this one recreates it when it was dropped, and builds it on bare
#: connections (benchmark databases made without migrations).
MOTION_STRINGS_SQL = """
CREATE OR REPLACE VIEW motion_strings AS
SELECT m.id AS motion_id, m.name AS motion, m.version, m.name || '@' || m.version AS ref,
       m.category, m.subject, s.param_set_id, s.channel_idx, cn.name AS channel, cn.joint,
       cn.kind, st.string, st.n_segments, st.n_u, st.n_d, st.n_s,
       m.superseded_by IS NULL AS is_current
FROM structures s
JOIN motions m ON m.id = s.motion_id
JOIN channel_names cn ON cn.id = s.name_id
JOIN strings st ON st.id = s.string_id
"""


# --------------------------------------------------------------------------- plumbing

def _con(lib: Any) -> Any:
    return lib.con if hasattr(lib, "con") else lib


def _lib_dir(lib: Any) -> Path | None:
    for attr in ("path", "root", "directory"):
        p = getattr(lib, attr, None)
        if p is not None:
            return Path(p)
    return None


def _param_set(lib: Any, param_set: int | None, cache: SearchCache | None = None) -> int:
    if param_set is not None:
        return int(param_set)
    if cache is not None and cache.param_set is not None:
        return cache.param_set
    if hasattr(lib, "current_param_set"):
        ps = int(lib.current_param_set()[0])
        if cache is not None:
            cache.param_set = ps
        return ps
    row = _con(lib).execute("SELECT max(id) FROM param_sets").fetchall()[0][0]
    if row is None:
        raise NotFound("the library has no analysis parameter set (nothing analysed yet)")
    return int(row)


def _lib_read_only(lib: Any) -> bool:
    ro = getattr(lib, "read_only", None)
    return bool(ro) if ro is not None else _read_only(_con(lib))


def _read_only(con: Any) -> bool:
    try:
        row = con.execute("SELECT readonly FROM duckdb_databases() "
                          "WHERE database_name = current_database()").fetchall()
        return bool(row and row[0][0])
    except Exception:  # noqa: BLE001 - older DuckDB without the column: assume writable
        return False


def _fetch(con: Any, sql: str, params: list) -> pa.Table:
    # a cursor of its own: the shared connection may hold another caller's unfinished
    # execute() result, which would make con.sql() refuse to run
    cur = con.cursor()
    try:
        return cur.sql(sql, params=params).to_arrow_table()
    finally:
        cur.close()


def ensure_views(lib: Any) -> bool:
    """Create the ``motion_strings`` view when it is missing (False if read-only)."""
    con = _con(lib)
    have = con.execute("SELECT count(*) FROM duckdb_views() WHERE view_name = 'motion_strings' "
                       "AND database_name = current_database()").fetchall()[0][0]
    if have:
        return True
    if _lib_read_only(lib):
        return False
    con.execute(MOTION_STRINGS_SQL)
    return True


# --------------------------------------------------------------------------- per-library cache

#: pattern results kept per library generation (bounded)
_PATTERNS_MAX = 512


def _catalog_signature(d: Path) -> tuple:
    """Size and mtime of the catalog file and its WAL: a committed write changes one of
    them (the WAL on commit, the file on a checkpoint).  Two ``stat`` calls (~5 us)."""
    out = []
    for name in ("catalog.duckdb", "catalog.duckdb.wal"):
        try:
            st = os.stat(d / name)
            out.append((st.st_size, st.st_mtime_ns))
        except OSError:
            out.append(None)
    return tuple(out)


@dataclass(eq=False)
class SearchCache:
    """What the searches of one open library keep while its catalog is unchanged.

    It lives on the library object (``lib.search_cache``, see :func:`_lib_cache`) and is
    replaced whole when ``key`` (the write generation and the catalog files' signature)
    changes.

    Attributes
    ----------
    key : tuple
        ``(generation, catalog signature)`` the contents are valid for.
    state : dict or None
        The :func:`_state` dict, set once a search found the matrix fresh.
    param_set : int or None
        The current parameter set.
    names, strings : dict
        Glob and regex results per pattern (see :class:`_Resolver`).
    lookup : object or None
        The result dictionaries (:func:`store.search._matrix.dictionary_lookup`).
    meta : tuple or None
        Sorted motion ids and their result metadata (:func:`_motion_meta`).
    """

    key: tuple
    state: dict | None = None
    param_set: int | None = None
    names: dict = field(default_factory=dict)
    strings: dict = field(default_factory=dict)
    lookup: Any = None
    meta: Any = None


#: Caches of read-only libraries, per directory, shared by every read-only Library object
#: of the process (bounded).  A read-only Library cannot write, so its catalog changes only
#: by other processes' commits, and those change the catalog files' size/mtime (the
#: signature).  The web server opens the library per request; this way its searches keep
#: the state, pattern results and metadata copy (~60 ms per 10^6 motions to load) across
#: requests instead of starting empty each time.
_READ_ONLY_CACHES: dict[Path, SearchCache] = {}
_READ_ONLY_MAX = 8


def _lib_cache(lib: Any) -> SearchCache | None:
    """What a search of ``lib`` read before, valid while the catalog is unchanged.

    Only for objects with a write ``generation`` counter and a directory (a
    :class:`~store.library.Catalog`): while one is open, DuckDB lets no other process
    open the catalog (a writer excludes every other process, readers exclude a writer),
    so the catalog changes only through this object, which bumps ``generation`` on each
    of its writes.  The catalog files' size and mtime are checked too (two ``stat``
    calls), which also catches SQL written through ``lib.con`` directly.  The cache lives
    on the object itself: a closed and reopened writable library starts empty; read-only
    ones share theirs per directory (:data:`_READ_ONLY_CACHES`).  A bare DuckDB
    connection gets no cache (the state is read on every search, as before).
    """
    gen = getattr(lib, "generation", None)
    d = _lib_dir(lib)
    if gen is None or d is None or not hasattr(lib, "con"):
        return None
    key = (gen, _catalog_signature(d))
    shared = getattr(lib, "read_only", False) is True
    c = getattr(lib, "search_cache", None)
    if c is None and shared:
        c = _READ_ONLY_CACHES.get(d)
    if c is None or c.key != key:
        c = SearchCache(key)
        if shared:
            if len(_READ_ONLY_CACHES) >= _READ_ONLY_MAX:
                _READ_ONLY_CACHES.pop(next(iter(_READ_ONLY_CACHES)))
            _READ_ONLY_CACHES[d] = c
    try:
        lib.search_cache = c
    except AttributeError:
        return None
    return c


def forget_patterns(lib: Any) -> None:
    """Drop the per-pattern results cached for ``lib`` (the next search of each pattern
    evaluates it on the dictionary again; the benchmark's "cold" numbers use this)."""
    c = getattr(lib, "search_cache", None)
    if c is not None:
        c.names.clear()
        c.strings.clear()


# --------------------------------------------------------------------------- index

def _state(con: Any) -> dict:
    """Everything a search checks first: the index fingerprint's counts, the motion ids'
    count/max/hash, the superseded ids, whether the view exists and whether the index
    is attached.  Three statements: the scalar subqueries, the aggregate over the motion
    ids, and the catalog functions each on their own measured 4 ms on 10^6 motions, the
    aggregate with the subqueries in its SELECT 5-7 ms, the catalog functions inside it
    4x slower."""
    row = con.execute("""
        SELECT (SELECT count(*) FROM structures), (SELECT count(*) FROM strings),
               (SELECT coalesce(max(id), 0) FROM strings), (SELECT count(*) FROM channel_names),
               (SELECT coalesce(max(id), 0) FROM param_sets),
               -- zonemaps skip the row groups without superseded motions
               (SELECT list(id) FROM motions WHERE superseded_by IS NOT NULL)""").fetchall()[0]
    row += con.execute("SELECT count(*), coalesce(max(id), 0), coalesce(bit_xor(hash(id)), 0) "
                       "FROM motions").fetchall()[0]
    row += con.execute(f"""
        SELECT (SELECT count(*) FROM duckdb_views() WHERE view_name = 'motion_strings'
                  AND database_name = current_database()),
               (SELECT count(*) FROM duckdb_databases() WHERE database_name = '{INDEX_DB}'),
               (SELECT count(*) FROM duckdb_tables() WHERE table_name = 'damaged_motions'
                  AND database_name = current_database())
        """).fetchall()[0]
    fp = json.dumps({"format": INDEX_FORMAT, "counts": [int(v) for v in row[:5]],
                     "motions": [int(row[6]), int(row[8])]})
    # motions marked damaged (frames lost, see store.integrity) leave every result; a bare
    # connection made without the migrations has no such table
    damaged = (con.execute("SELECT list(motion_id) FROM damaged_motions").fetchall()[0][0]
               if row[11] else None)
    return {"fingerprint": fp, "max_id": int(row[7]), "superseded": list(row[5] or []),
            "damaged": list(damaged or []), "view": bool(row[9]), "attached": bool(row[10])}


def _hidden(state: dict, current_only: bool) -> list[int]:
    """Motion ids a search leaves out: superseded ones (when ``current_only``), damaged ones."""
    return (state["superseded"] if current_only else []) + state.get("damaged", [])


def _fingerprint(con: Any) -> str:
    """What the index depends on: row counts of the dictionaries and of ``structures``,
    and the set of motion ids (count and an xor of hashes, so that replacing a motion by
    a new one with the same number of rows is seen)."""
    return _state(con)["fingerprint"]


def _attached(con: Any) -> bool:
    return bool(con.execute("SELECT count(*) FROM duckdb_databases() WHERE database_name = ?",
                            [INDEX_DB]).fetchall()[0][0])


def _index_fresh(con: Any, fp: str) -> bool:
    try:
        row = con.execute(f"SELECT fingerprint FROM {INDEX_DB}.meta").fetchall()
    except Exception:  # noqa: BLE001 - a half-written or foreign file: treat as stale
        return False
    return bool(row) and row[0][0] == fp


def rebuild_search_index(lib: Any) -> str:
    """(Re)build ``<lib>/index/search.duckdb``; returns the table name to search."""
    con = _con(lib)
    d = _lib_dir(lib)
    if getattr(lib, "search_cache", None) is not None:
        lib.search_cache = None  # a forced rebuild: read everything again
    if d is None or _lib_read_only(lib):
        return "structures"
    path = d / "index" / "search.duckdb"
    path.parent.mkdir(parents=True, exist_ok=True)
    if not _attached(con):
        con.execute(f"ATTACH ? AS {INDEX_DB}", [str(path)])
    fp = _fingerprint(con)
    con.execute(f"CREATE OR REPLACE TABLE {INDEX_DB}.search_index AS "
                "SELECT param_set_id, name_id, string_id, motion_id FROM structures ORDER BY ALL")
    con.execute(f"CREATE OR REPLACE TABLE {INDEX_DB}.meta AS SELECT ? AS fingerprint", [fp])
    _sm.build_matrix(con, f"{INDEX_DB}.search_index", d, fp)
    return f"{INDEX_DB}.search_index"


def _with_matrix(lib: Any, source: str, fp: str) -> str:
    """Build the string-id matrix beside a fresh index that lacks one (an index written
    before the matrix existed); a read-only library searches without it."""
    d = _lib_dir(lib)
    if (source.endswith("search_index") and d is not None and not _lib_read_only(lib)
            and not _sm.matrix_built(d, fp)):
        _sm.build_matrix(_con(lib), source, d, fp)
    return source


def ensure_search_index(lib: Any, _state_: dict | None = None) -> str:
    """Name of the table to search: the fresh index, else ``structures``.

    Rebuilds a stale or missing index when the library is writable.
    """
    con = _con(lib)
    st = _state_ or _state(con)
    fp = st["fingerprint"]
    if st["attached"] and _index_fresh(con, fp):
        return _with_matrix(lib, f"{INDEX_DB}.search_index", fp)
    d = _lib_dir(lib)
    if d is None:
        return "structures"
    path = d / "index" / "search.duckdb"
    read_only = _lib_read_only(lib)
    if path.exists() and not _attached(con):
        try:
            con.execute(f"ATTACH ? AS {INDEX_DB}" + (" (READ_ONLY)" if read_only else ""),
                        [str(path)])
        except Exception:  # noqa: BLE001 - unreadable index file: rebuild or fall back
            if read_only:
                return "structures"
            path.unlink()
    if _attached(con) and _index_fresh(con, fp):
        return _with_matrix(lib, f"{INDEX_DB}.search_index", fp)
    if read_only:
        return "structures"
    return rebuild_search_index(lib)


# --------------------------------------------------------------------------- search

class _Resolver:
    """Dictionary lookups for one query, memoised (with regex coverage per string)."""

    def __init__(self, con: Any, cache: dict | None = None) -> None:
        self.con = con
        #: with a library cache (:func:`_lib_cache`) the results outlive the query: they
        #: depend only on the dictionaries, which change only with the catalog
        self.names_cache: dict[str, list[int]] = {} if cache is None else cache.names
        self.strings_cache: dict[tuple, tuple[list[int], list[float | None]]] = (
            {} if cache is None else cache.strings)

    def __call__(self, what: str, obj: Any) -> list[int]:
        if what == "names":
            return self.names(obj)
        return self.strings(obj)[0]

    def names(self, sel: Selector) -> list[int]:
        if sel.pattern not in self.names_cache:
            op = "GLOB" if sel.is_glob else "="
            rows = self.con.execute(f"SELECT id FROM channel_names WHERE name {op} ? ORDER BY id",
                                    [sel.pattern]).fetchall()
            self._store(self.names_cache, sel.pattern, [r[0] for r in rows])
        return self.names_cache[sel.pattern]

    @staticmethod
    def _key(term: Node) -> tuple:
        if isinstance(term, ChannelMatch):
            return ("m", term.op, term.value)
        return ("c", term.symbol, term.op, term.value)  # type: ignore[union-attr]

    @staticmethod
    def _strings_sql(term: Node) -> tuple[str, list]:
        """``SELECT id, coverage FROM strings WHERE ...`` for a term, and its parameters."""
        if isinstance(term, ChannelMatch) and term.op == "~":
            sql = ("SELECT id, length(regexp_extract(string, ?)) / length(string) FROM strings "
                   "WHERE regexp_matches(string, ?) ORDER BY id")
            return sql, [term.value, term.value]
        if isinstance(term, ChannelMatch):
            return "SELECT id, 1.0 FROM strings WHERE string = ?", [term.value]
        from ._query import string_predicate

        pred, params = string_predicate(term)
        return f"SELECT id, NULL FROM strings WHERE {pred} ORDER BY id", params

    def _store(self, cache: dict, key: Any, value: Any) -> None:
        if len(cache) > _PATTERNS_MAX:
            cache.clear()
        cache[key] = value

    def prefetch(self, ast: Node) -> None:
        """Every dictionary lookup of the query not cached yet, in one statement (each
        statement costs ~0.5-1 ms of fixed overhead).  On any error nothing is stored:
        the lookups then run one by one and report the failing term."""
        from ._query import And, Not, Or

        sels: dict[str, Selector] = {}
        terms: dict[tuple, Node] = {}

        def walk(n: Node) -> None:
            if isinstance(n, (And, Or)):
                for x in n.items:
                    walk(x)
            elif isinstance(n, Not):
                walk(n.item)
            elif isinstance(n, (ChannelMatch, Count)):
                if n.selector.pattern not in self.names_cache:
                    sels.setdefault(n.selector.pattern, n.selector)
                if isinstance(n, ChannelMatch) or n.quant is not None:
                    key = self._key(n)
                    if key not in self.strings_cache:
                        terms.setdefault(key, n)

        walk(ast)
        if len(terms) < 2:  # a union of one regex and a glob measured slower than the two
            return
        parts, params = [], []
        for k, sel in enumerate(sels.values()):
            op = "GLOB" if sel.is_glob else "="
            parts.append(f"SELECT {k} AS k, id::BIGINT AS id, NULL::DOUBLE AS c FROM channel_names "
                         f"WHERE name {op} ?")
            params.append(sel.pattern)
        for k, term in enumerate(terms.values(), len(sels)):
            sql, p = self._strings_sql(term)
            sql = sql.removesuffix(" ORDER BY id").replace("SELECT id, ", "SELECT id, (", 1)
            sql = sql.replace(" FROM strings", ")::DOUBLE AS c FROM strings", 1)
            parts.append(f"SELECT {k} AS k, id::BIGINT AS id, c FROM ({sql})")
            params += p
        try:
            rows = self.con.execute(" UNION ALL ".join(f"({q})" for q in parts) +
                                    " ORDER BY k, id", params).fetchall()
        except duckdb.Error:
            return
        got: list[list[tuple]] = [[] for _ in parts]
        for r in rows:
            got[r[0]].append(r)
        for k, pattern in enumerate(sels):
            self._store(self.names_cache, pattern, [r[1] for r in got[k]])
        for k, key in enumerate(terms, len(sels)):
            self._store(self.strings_cache, key, ([r[1] for r in got[k]],
                                                  [None if r[2] is None else float(r[2])
                                                   for r in got[k]]))

    def strings(self, term: Node) -> tuple[list[int], list[float | None]]:
        key = self._key(term)
        if key in self.strings_cache:
            return self.strings_cache[key]
        sql, params = self._strings_sql(term)
        try:
            rows = self.con.execute(sql, params).fetchall()
        except duckdb.InvalidInputException as e:  # RE2 rejects what Python's re accepted
            raise QueryError(f"bad regex {term.value!r} (RE2 syntax): "
                             f"{str(e).splitlines()[0]}") from e
        out = ([r[0] for r in rows], [None if r[1] is None else float(r[1]) for r in rows])
        self._store(self.strings_cache, key, out)
        return out


class _MaskPlan(_sm.BooleanPlan):
    """Evaluates an AST to a boolean mask over motion ids (numpy set algebra).

    Each structure term reads only the rows of the channels it names from the sorted
    index (``motion_id, string_id``, zonemap-pruned by ``name_id``), filtered in SQL by
    the integer ids the dictionaries gave; ``and``/``or``/``not`` are numpy ``&``/``|``/``~``
    over a mask of ``max(motion id) + 1`` booleans.  Aggregates (``segments(...)``,
    ``count(...)``) are ``bincount``s over those rows with the dictionary's counts as
    weights, which avoids a hash GROUP BY with one group per motion.  So a query costs
    a scan of the named channels plus O(motions) bit operations.
    """

    def __init__(self, con: Any, ps: int, source: str, res: _Resolver, max_id: int) -> None:
        self.con = con
        self.ps = ps
        self.src = source
        self.res = res
        self.size = max_id + 1
        self._universe: np.ndarray | None = None
        #: AND evaluates its children in turn; once the candidates are few, later terms
        #: read only the rows of those candidates (a semi-join on a small id list).
        self.restrict: np.ndarray | None = None
        #: rows that rank and are listed: (motion_id, name_id, string_id, cov)
        self.ranked: list[tuple[np.ndarray, ...]] = []
        #: count terms: listed (their channels) but not scored
        self.listed: list[Selector] = []

    @property
    def universe(self) -> np.ndarray:
        """Every motion id (read only when a ``not`` needs a complement)."""
        if self._universe is None:
            ids = self.con.execute("SELECT id FROM motions").fetchnumpy()["id"]
            self._universe = self.mask(np.asarray(ids, dtype=np.int64))
        return self._universe

    def mask(self, motion_ids: np.ndarray) -> np.ndarray:
        m = np.zeros(self.size, dtype=bool)
        m[motion_ids[motion_ids < self.size]] = True
        return m

    def fetch(self, sel: Selector, string_ids: list[int] | None,
              with_names: bool = True) -> dict[str, np.ndarray]:
        names = self.res.names(sel)
        if not names:
            return {"motion_id": np.zeros(0, np.int64), "name_id": np.zeros(0, np.int64),
                    "string_id": np.zeros(0, np.int64)}
        # 32-bit columns halve what crosses into numpy (ids stay far below 2**31)
        t32 = "INTEGER" if self.size < 2**31 else "BIGINT"
        name_col = "name_id::INTEGER AS name_id, " if with_names else ""
        sql = (f"SELECT motion_id::{t32} AS motion_id, {name_col}"
               f"string_id::BIGINT AS string_id FROM {self.src} WHERE param_set_id = ? "
               f"AND name_id IN ({', '.join('?' * len(names))})")
        params: list = [self.ps, *names]
        # Arrow through a cursor of its own is ~10x faster than fetchnumpy() here, and the
        # cursor keeps the registered id tables private to this query
        cur = self.con.cursor()
        try:
            if string_ids is not None:
                if not string_ids:
                    sql += " AND false"
                elif len(string_ids) <= 64:
                    sql += f" AND string_id IN ({', '.join('?' * len(string_ids))})"
                    params += string_ids
                else:  # long id lists as a registered Arrow table, not bound values
                    sql += " AND string_id IN (SELECT id FROM motionlib_strings)"
                    cur.register("motionlib_strings",
                                 pa.table({"id": np.asarray(string_ids, dtype=np.int64)}))
            if self.restrict is not None:
                sql += " AND motion_id IN (SELECT id FROM motionlib_candidates)"
                cur.register("motionlib_candidates", pa.table({"id": self.restrict}))
            t = cur.sql(sql, params=params).to_arrow_table()
        finally:
            cur.close()
        return {k: t.column(k).to_numpy() for k in t.column_names}

    def weights(self, symbol: str | None) -> np.ndarray:
        """Dense array string id -> symbol count (or segments) from the dictionary."""
        col = _count_col(symbol)
        cur = self.con.cursor()
        try:
            t = cur.sql(f"SELECT id, {col} AS w FROM strings").to_arrow_table()
        finally:
            cur.close()
        ids = t.column("id").to_numpy()
        w = np.zeros(int(ids.max(initial=0)) + 1)
        w[ids] = t.column("w").to_numpy()
        return w

    def lookup(self, ids: list[int], values: list) -> tuple[np.ndarray, np.ndarray]:
        """Dense arrays string_id -> value (and a presence flag)."""
        n = (max(ids) + 1) if ids else 1
        val = np.zeros(n, dtype=np.float64)
        has = np.zeros(n, dtype=bool)
        if ids:
            val[ids] = [0.0 if v is None else v for v in values]
            has[ids] = True
        return val, has

    def complement(self, mask: np.ndarray) -> np.ndarray:
        return self.universe & ~mask

    def ids_mask(self, motion_ids: np.ndarray) -> np.ndarray:
        return self.mask(motion_ids)

    def total(self, n: Count, positive: bool) -> np.ndarray:
        rows = self.fetch(n.selector, None, with_names=False)
        w = self.weights(n.symbol)
        total = np.bincount(rows["motion_id"], weights=w[rows["string_id"]],
                            minlength=self.size)[: self.size]
        out = _np_cmp(n.op, total, n.value)
        if _np_cmp(n.op, np.zeros(1), n.value)[0]:
            # a total of 0 passes: keep only motions that have such a channel at all
            has = np.zeros(self.size, dtype=bool)
            has[rows["motion_id"]] = True
            out &= has
        if positive:
            self.listed.append(n.selector)
        return out

    def term(self, n: Node, positive: bool) -> np.ndarray:
        ids, cov = self.res.strings(n)
        pattern = isinstance(n, ChannelMatch)
        if n.quant == "all":  # type: ignore[union-attr]
            rows = self.fetch(n.selector, None)
            _, ok = self.lookup(ids, cov)
            sid = rows["string_id"]
            good = (sid < len(ok)) & ok[np.minimum(sid, len(ok) - 1)]
            holds = self.mask(rows["motion_id"][good]) & ~self.mask(rows["motion_id"][~good])
            keep = good & holds[rows["motion_id"]]
            rows = {k: v[keep] for k, v in rows.items()}
        else:
            rows = self.fetch(n.selector, ids)
            holds = self.mask(rows["motion_id"])
        if positive:
            if pattern:
                val, _ = self.lookup(ids, cov)
                c = val[np.minimum(rows["string_id"], len(val) - 1)]
                self.ranked.append((rows["motion_id"], rows["name_id"], rows["string_id"], c))
            else:
                self.listed.append(n.selector)  # type: ignore[union-attr]
        return holds




def _count_col(symbol: str | None) -> str:
    from ._query import _COUNT_COL

    return _COUNT_COL[symbol]


_np_cmp = _sm._np_cmp


_EXECUTOR: list = []


def _executor() -> Any:
    # per process: a forked child (parallel ingest) inherits the executor but not its thread
    if not _EXECUTOR or _EXECUTOR[0][0] != os.getpid():
        from concurrent.futures import ThreadPoolExecutor

        _EXECUTOR[:] = [(os.getpid(), ThreadPoolExecutor(max_workers=1,
                                                          thread_name_prefix="motionlib-state"))]
    return _EXECUTOR[0][1]


def _matrix_result(con: Any, mplan: Any, ast: Node, state: dict, current_only: bool,
                   limit: int | None, ps: int, sel: np.ndarray | None = None,
                   lookup: Any = None, motion_meta: Any = None) -> pa.Table:
    top_arr, top_score, pairs, total = _sm.matrix_search(mplan, ast, _hidden(state, current_only),
                                                         True, limit, sel)
    top_ids = top_arr.tolist()
    if lookup is None:
        lookup = _sm.dictionary_lookup(con, state["fingerprint"])
    return _sm.result_table(con, top_ids, dict(zip(top_ids, top_score.tolist())), pairs, total,
                            ps, mplan.src, "matrix", lookup, motion_meta)


_META_SQL = "SELECT id, name, version, category, description, duration_s FROM motions"


def _motion_meta(con: Any, cache: SearchCache) -> Any:
    """``ids -> {id: (name, version, category, description, duration_s)}`` from a copy of
    those ``motions`` columns kept in the library cache (loaded on the first search that
    hits the cache, ~60 ms and ~70 MB per 10^6 motions): the top rows' ids are scattered
    over the table, so the SQL lookup reads a row group per id (3-4 ms on 10^6)."""
    m = cache.meta
    if m is None:
        cur = con.cursor()
        try:
            t = cur.sql(_META_SQL).to_arrow_table()
        finally:
            cur.close()
        ids = t.column("id").to_numpy()
        if len(ids) > 1 and not bool((ids[1:] > ids[:-1]).all()):
            order = np.argsort(ids, kind="stable")
            t, ids = t.take(order), ids[order]
        m = cache.meta = (ids, t.combine_chunks())
    ids_sorted, table = m

    def fetch(ids: list[int]) -> dict[int, tuple] | None:
        a = np.asarray(ids, dtype=np.int64)
        pos = np.minimum(np.searchsorted(ids_sorted, a), max(len(ids_sorted) - 1, 0))
        if not len(ids_sorted) or (ids_sorted[pos] != a).any():
            return None  # not in the copy: the SQL lookup answers
        rows = table.take(pa.array(pos)).to_pylist()
        return {int(r["id"]): (r["name"], r["version"], r["category"], r["description"],
                               r["duration_s"]) for r in rows}
    return fetch


def _remember(lib: Any, state: dict) -> None:
    """Keep the state of a library whose matrix was fresh for its next searches (after
    ``ensure_views``, whose CREATE VIEW is itself a write)."""
    cache = _lib_cache(lib)
    if cache is not None:
        cache.state = dict(state, view=True)


def search(lib: Any, query: str | Node, *, limit: int | None = None,
           param_set: int | None = None, current_only: bool = True) -> pa.Table:
    """Motions matching a structure query, ranked.

    Parameters
    ----------
    lib : Library or duckdb connection
    query : str or AST
        See :mod:`store.search._query` for the language.
    limit : int, optional
        Maximum number of rows (default: all).
    param_set : int, optional
        Parameter set whose strings are searched (default: the library's current one).
    current_only : bool
        Skip motions superseded by a newer version of their file.

    Returns
    -------
    pyarrow.Table
        One row per motion, best first: ``id, name, version, ref, category, description,
        duration_s, score, n_matched, matches`` (``matches``: list of
        ``{channel, string, coverage}``, coverage null for count terms).  Schema metadata
        ``total_matches`` holds the number of motions that matched before ``limit``.
    """
    if limit is not None and (isinstance(limit, bool) or int(limit) != limit or limit < 0):
        raise QueryError(f"limit must be a non-negative integer, got {limit!r}")
    ast = parse(query) if isinstance(query, str) else query
    con = _con(lib)
    cache = _lib_cache(lib)
    ps = _param_set(lib, param_set, cache)
    spec = _sm.cached_matrix(_lib_dir(lib))
    if (cache is not None and cache.state is not None and spec is not None
            and spec.fingerprint == cache.state["fingerprint"]):
        return _search_unchanged(con, cache, spec, ast, ps, current_only, limit)
    if spec is not None:
        state, out = _search_speculative(lib, con, cache, spec, ast, ps, current_only, limit)
        if out is not None:
            return out
    else:
        state = _state(con)
    return _search_fresh(lib, con, cache, state, ast, ps, current_only, limit)


def _search_unchanged(con: Any, cache: SearchCache, spec: Any, ast: Node, ps: int,
                      current_only: bool, limit: int | None) -> pa.Table:
    """The catalog has not changed since a search found this matrix fresh: no SQL but the
    regexes of patterns not evaluated yet and the result rows' metadata."""
    state = cache.state
    res = _Resolver(con, cache)
    res.prefetch(ast)
    mplan = _sm.MatrixPlan(con, ps, f"{INDEX_DB}.search_index", res, spec)
    if cache.lookup is None:
        cache.lookup = _sm.dictionary_lookup(con, state["fingerprint"])
    return _matrix_result(con, mplan, ast, state, current_only, limit, ps,
                          lookup=cache.lookup, motion_meta=_motion_meta(con, cache))


def _search_speculative(lib: Any, con: Any, cache: SearchCache | None, spec: Any, ast: Node,
                        ps: int, current_only: bool, limit: int | None
                        ) -> tuple[dict, pa.Table | None]:
    """Evaluate on the matrix this process holds while the library's state (fingerprint,
    superseded motions) is read on a cursor of its own: the two overlap (DuckDB and numpy
    release the GIL).  ``(state, result)``; the result is None when the fingerprint
    changed, and the evaluation is thrown away."""
    res = _Resolver(con, cache)
    mplan = _sm.MatrixPlan(con, ps, f"{INDEX_DB}.search_index", res, spec)
    cur = con.cursor()
    try:
        fut = _executor().submit(_state, cur)
        try:
            res.prefetch(ast)
            sel = mplan.node(ast, True)
        finally:
            state = fut.result()  # before an error propagates: the cursor is busy
    finally:
        cur.close()
    if state["fingerprint"] != spec.fingerprint:
        return state, None
    if not state["view"]:
        ensure_views(lib)
    out = _matrix_result(con, mplan, ast, state, current_only, limit, ps, sel)
    _remember(lib, state)
    return state, out


def _search_fresh(lib: Any, con: Any, cache: SearchCache | None, state: dict, ast: Node,
                  ps: int, current_only: bool, limit: int | None) -> pa.Table:
    """A search that reads the index: on the string-id matrix when one is fresh (it was
    built from the index under the same fingerprint), else on the index tables."""
    mat = _sm.load_matrix(_lib_dir(lib), state["fingerprint"])
    if mat is None:
        source = ensure_search_index(lib, state)
        if source.endswith("search_index"):
            mat = _sm.load_matrix(_lib_dir(lib), state["fingerprint"])
    else:
        source = f"{INDEX_DB}.search_index"
    if not state["view"]:
        ensure_views(lib)
    res = _Resolver(con, cache)
    res.prefetch(ast)
    if mat is not None:
        mplan = _sm.MatrixPlan(con, ps, source, res, mat)
        out = _matrix_result(con, mplan, ast, state, current_only, limit, ps)
        if source.endswith("search_index"):
            _remember(lib, state)
        return out
    return _search_masks(con, _MaskPlan(con, ps, source, res, state["max_id"]), res, ast, state,
                         current_only, limit, ps, source)


def _search_masks(con: Any, plan: _MaskPlan, res: _Resolver, ast: Node, state: dict,
                  current_only: bool, limit: int | None, ps: int, source: str) -> pa.Table:
    """The SQL path: boolean masks over motion ids, then the ranking and the result rows."""
    sel = plan.node(ast, True)  # every mask is a subset of the motion ids
    if _hidden(state, current_only):
        sel &= ~plan.mask(np.asarray(_hidden(state, current_only), dtype=np.int64))
    cand = np.flatnonzero(sel)
    total = len(cand)
    score, ranked_rows, top = _rank_by_coverage(plan, sel, cand, limit)
    if limit is not None:
        top = top[: int(limit)]
    top_ids = [int(i) for i in top]
    pairs: list[tuple[int, int, int, float | None]] = []
    if ranked_rows is not None and top_ids:
        m, nn, ss, cc = ranked_rows
        pick = np.isin(m, top)
        pairs += list(zip(m[pick].tolist(), nn[pick].tolist(), ss[pick].tolist(), cc[pick].tolist()))
    for sel_ in plan.listed:
        names = res.names(sel_)
        if names and top_ids:
            for r in con.execute(
                    f"SELECT motion_id, name_id, string_id FROM {source} WHERE param_set_id = ? "
                    f"AND name_id IN ({', '.join('?' * len(names))}) "
                    f"AND motion_id IN (SELECT unnest(?::BIGINT[]))", [ps, *names, top_ids]).fetchall():
                pairs.append((r[0], r[1], r[2], None))
    return _sm.result_table(con, top_ids, {i: float(score[i]) for i in top_ids}, pairs, total,
                            ps, source, "sql")


def _rank_by_coverage(plan: _MaskPlan, sel: np.ndarray, cand: np.ndarray, limit: int | None
                      ) -> tuple[np.ndarray, tuple | None, np.ndarray]:
    """Score per motion: per (motion, channel) the best coverage, summed over channels.

    Returns ``(score, ranked rows (motion, name, string, coverage) or None, candidates
    best first)``; with a limit only motions scoring at least the limit-th best are kept.
    """
    score = np.zeros(plan.size)
    rk = [r for r in plan.ranked if len(r[0])]
    if not rk:
        return score, None, cand
    mid = np.concatenate([r[0] for r in rk])
    nid = np.concatenate([r[1] for r in rk])
    sid = np.concatenate([r[2] for r in rk])
    cov = np.concatenate([r[3] for r in rk])
    keep = sel[mid]
    mid, nid, sid, cov = mid[keep], nid[keep], sid[keep], cov[keep]
    key = mid.astype(np.int64) * (int(nid.max(initial=0)) + 1) + nid
    order = np.lexsort((-cov, key))
    key, mid, nid, sid, cov = key[order], mid[order], nid[order], sid[order], cov[order]
    first = np.ones(len(key), dtype=bool)
    first[1:] = key[1:] != key[:-1]
    mid, nid, sid, cov = mid[first], nid[first], sid[first], cov[first]
    score = np.bincount(mid, weights=cov, minlength=plan.size)
    nmatch = np.bincount(mid, minlength=plan.size)
    if limit is not None and 0 < int(limit) < len(cand):
        thr = np.partition(score[cand], len(cand) - int(limit))[len(cand) - int(limit)]
        cand = cand[score[cand] >= thr]
    order = np.lexsort((cand, -nmatch[cand], -score[cand]))
    return score, (mid, nid, sid, cov), cand[order]


def search_rows(table: pa.Table) -> list[dict]:
    """The ``--json`` shape: ``[{"id", "name", "version", "matches": {CHANNEL: STRING}, ...}]``
    (docs/json.md)."""
    out = []
    for r in table.to_pylist():
        out.append({"id": r["id"], "name": r["name"], "version": r["version"], "score": r["score"],
                    "n_matched": r["n_matched"],
                    "matches": {m["channel"]: m["string"] for m in r["matches"]},
                    "category": r["category"], "description": r["description"],
                    "duration_s": r["duration_s"]})
    return out


# --------------------------------------------------------------------------- similar

def _resolve(lib: Any, ref: Any) -> int:
    if hasattr(lib, "resolve"):
        return int(lib.resolve(ref))
    try:
        return int(ref)
    except (TypeError, ValueError):
        raise NotFound(f"motion {ref!r} not found") from None


def similar(lib: Any, ref: Any, *, channels: str = "*", limit: int | None = 20,
            param_set: int | None = None, current_only: bool = True) -> pa.Table:
    """Motions ranked by structural distance to ``ref``.

    Parameters
    ----------
    lib : Library or duckdb connection
    ref : motion reference (id, ``name`` or ``name@version``)
    channels : str
        Channel name or glob selecting the reference's channels to compare.
    limit : int or None

    Returns
    -------
    pyarrow.Table
        ``id, name, version, ref, category, description, distance, n_compared, n_missing``,
        nearest first (the reference itself is left out).  ``distance`` is the mean over
        the reference's selected channels of ``lev(a, b) / max(|a|, |b|)``; a channel
        missing from the other motion counts 1.  Poses (one-frame motions, whose channels
        have no segments) have no structure to compare: they are never results, and a
        pose as ``ref`` is a :class:`~analysis.QueryError`.
    """
    con = _con(lib)
    mid = _resolve(lib, ref)
    _refuse_poses(con, [mid])
    ps = _param_set(lib, param_set)
    state = _state(con)
    source = ensure_search_index(lib, state)
    sel = Selector(channels)
    op = "GLOB" if sel.is_glob else "="
    ref_rows = con.execute(
        f"SELECT s.name_id, st.string FROM structures s JOIN channel_names cn ON cn.id = s.name_id "
        f"JOIN strings st ON st.id = s.string_id "
        f"WHERE s.param_set_id = ? AND s.motion_id = ? AND cn.name {op} ? ORDER BY s.name_id",
        [ps, mid, channels]).fetchall()
    n_ref = len(ref_rows)
    if not n_ref:
        raise NotFound(f"motion {ref!r} has no analysed channel matching {channels!r} "
                       f"in parameter set {ps}")
    # One channel at a time: its rows (one per motion) from the sorted index, the distance
    # of each distinct string to the reference's computed once (DuckDB levenshtein), then
    # numpy accumulation per motion -- no GROUP BY with one group per motion.
    size = state["max_id"] + 1
    sum_d = np.zeros(size)
    n_cmp = np.zeros(size, dtype=np.int64)
    cur = con.cursor()
    try:
        for name_id, rs in ref_rows:
            t = cur.sql(f"SELECT motion_id, string_id FROM {source} WHERE param_set_id = ? "
                        f"AND name_id = ?", params=[ps, name_id]).to_arrow_table()
            m_ids = t.column("motion_id").to_numpy()
            s_ids = t.column("string_id").to_numpy()
            if not len(m_ids):
                continue
            uniq = np.unique(s_ids)
            cur.register("motionlib_strings", pa.table({"id": uniq.astype(np.int64)}))
            d = cur.sql("SELECT id, levenshtein(?, string) / greatest(length(?), length(string)) "
                        "AS d FROM strings WHERE id IN (SELECT id FROM motionlib_strings)",
                        params=[rs, rs]).to_arrow_table()
            cur.unregister("motionlib_strings")
            lut = np.zeros(int(uniq.max()) + 1)
            lut[d.column("id").to_numpy()] = d.column("d").to_numpy()
            sum_d += np.bincount(m_ids, weights=lut[s_ids], minlength=size)[:size]
            n_cmp += np.bincount(m_ids, minlength=size)[:size]
    finally:
        cur.close()
    ok = n_cmp > 0
    ok[mid] = False
    ok[_pose_ids(con, size)] = False
    if _hidden(state, current_only):
        ok[np.asarray(_hidden(state, current_only), dtype=np.int64)] = False
    cand = np.flatnonzero(ok)
    dist = np.round((sum_d[cand] + (n_ref - n_cmp[cand])) / n_ref, 6)
    order = np.lexsort((cand, dist))
    if limit is not None:
        order = order[: int(limit)]
    top = cand[order].tolist()
    meta: dict[int, tuple] = {}
    for lo in range(0, len(top), 500):
        chunk = top[lo:lo + 500]
        meta.update({int(r[0]): r[1:] for r in con.execute(
            "SELECT id, name, version, category, description FROM motions "
            f"WHERE id IN ({', '.join('?' * len(chunk))})", chunk).fetchall()})
    cols: dict[str, list] = {k: [] for k in ("id", "name", "version", "ref", "category",
                                             "description", "distance", "n_compared",
                                             "n_missing")}
    for i, dd in zip(top, dist[order].tolist()):
        name, version, cat, desc = meta[i]
        for k, v in (("id", i), ("name", name), ("version", version), ("ref", f"{name}@{version}"),
                     ("category", cat), ("description", desc), ("distance", dd),
                     ("n_compared", int(n_cmp[i])), ("n_missing", int(n_ref - n_cmp[i]))):
            cols[k].append(v)
    schema = pa.schema([("id", pa.int64()), ("name", pa.string()), ("version", pa.int64()),
                        ("ref", pa.string()), ("category", pa.string()),
                        ("description", pa.string()), ("distance", pa.float64()),
                        ("n_compared", pa.int64()), ("n_missing", pa.int64())],
                       metadata={"reference": str(mid), "channels": channels,
                                 "n_reference_channels": str(n_ref)})
    return pa.table(cols, schema=schema)


def _pose_ids(con: Any, size: int) -> np.ndarray:
    """Ids (< ``size``) of the one-frame motions."""
    ids = np.asarray([r[0] for r in con.execute(
        "SELECT id FROM motions WHERE n_frames = 1 AND id < ?", [int(size)]).fetchall()],
        dtype=np.int64)
    return ids


def _refuse_poses(con: Any, ids: list[int]) -> None:
    rows = con.execute("SELECT id, name FROM motions WHERE n_frames = 1 AND id IN "
                       "(SELECT unnest(?::BIGINT[]))", [ids]).fetchall()
    if rows:
        raise QueryError(f"{rows[0][1]} (id {rows[0][0]}) is a pose (one frame): its channels "
                         "have no segments, so it has no structure to compare")


def _lev(a: str, b: str) -> int:
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1]


def structure_groups(lib: Any, refs: list[Any], *, channels: str = "*", threshold: float = 0.3,
                     param_set: int | None = None) -> list[dict]:
    """Group motions by structure (e.g. stoop vs squat lifts of one task).

    Average-linkage clustering of the motions' pairwise :func:`similar` distances
    (computed on the channels matching ``channels`` that both motions have; a channel only
    one of them has counts 1), cut at ``threshold``.

    Returns
    -------
    list of dict
        ``{"group": k, "members": [{"id": int, "name": str}, ...], "signature": {channel:
        most common string}}``, largest group first.
    """
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    con = _con(lib)
    ps = _param_set(lib, param_set)
    ids = [_resolve(lib, r) for r in refs]
    if len(ids) < 2:
        raise QueryError("grouping needs at least two motions")
    _refuse_poses(con, ids)
    sel = Selector(channels)
    op = "GLOB" if sel.is_glob else "="
    rows = con.execute(
        f"SELECT s.motion_id, cn.name, st.string, m.name FROM structures s "
        f"JOIN channel_names cn ON cn.id = s.name_id JOIN strings st ON st.id = s.string_id "
        f"JOIN motions m ON m.id = s.motion_id "
        f"WHERE s.param_set_id = ? AND cn.name {op} ? AND s.motion_id IN (SELECT unnest(?::BIGINT[]))",
        [ps, channels, ids]).fetchall()
    strings: dict[int, dict[str, str]] = {i: {} for i in ids}
    name: dict[int, str] = dict(con.execute(
        "SELECT id, name FROM motions WHERE id IN (SELECT unnest(?::BIGINT[]))", [ids]).fetchall())
    for m, ch, s, _ in rows:
        strings[m][ch] = s
    n = len(ids)
    dist = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            a, b = strings[ids[i]], strings[ids[j]]
            keys = set(a) | set(b)
            if not keys:
                d = 1.0
            else:
                d = float(np.mean([_lev(a[k], b[k]) / max(len(a[k]), len(b[k]))
                                   if k in a and k in b else 1.0 for k in keys]))
            dist[i, j] = dist[j, i] = d
    labels = fcluster(linkage(squareform(dist, checks=False), "average"), t=threshold,
                      criterion="distance")
    groups = []
    for k in sorted(set(labels.tolist()), key=lambda g: (-int((labels == g).sum()), g)):
        members = [ids[i] for i in np.flatnonzero(labels == k)]
        chans = sorted({c for mm in members for c in strings[mm]})
        sig = {}
        for ch in chans:
            vals = [strings[mm][ch] for mm in members if ch in strings[mm]]
            sig[ch] = max(sorted(set(vals)), key=vals.count)
        groups.append({"group": len(groups) + 1,
                       "members": [{"id": mm, "name": name[mm]} for mm in members],
                       "signature": sig})
    return groups
