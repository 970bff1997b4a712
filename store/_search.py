"""Structure search, structural similarity and the ``motion_strings`` SQL view (issue 5).

How a search runs
-----------------
1. The query is parsed and compiled by :mod:`store.query`.
2. Dictionaries first: each term's channel glob is evaluated over ``channel_names``
   (tens of rows) and its regex over ``strings`` (one row per *distinct* string); the
   results are integer id lists, memoised for the query.
3. Only those ids meet the big table of structure rows.  That table is the **search
   index** when it is fresh: a copy of ``structures(param_set_id, name_id, string_id,
   motion_id)`` sorted by those columns, in ``<lib>/index/search.duckdb``.  Sorted, a
   term on one channel reads only that channel's row groups (DuckDB zonemaps), so the
   cost grows with the rows of the channels named, not with the library.  The index is
   rebuilt automatically when the library's fingerprint changes (counts of structures
   rows, strings, channel names, parameter sets, and a hash of the motion ids); a
   read-only library with no fresh index is searched over ``structures`` directly
   (same results, slower).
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
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from analysis import NotFound, QueryError

from .query import Count, Match, Node, Selector, _Compiler, compile_query, parse

__all__ = ["MOTION_STRINGS_SQL", "ensure_search_index", "ensure_views", "rebuild_search_index",
           "search", "search_rows", "similar", "structure_groups"]

INDEX_DB = "motionlib_search"
INDEX_FORMAT = 1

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


def _param_set(lib: Any, param_set: int | None) -> int:
    if param_set is not None:
        return int(param_set)
    if hasattr(lib, "current_param_set"):
        return int(lib.current_param_set()[0])
    row = _con(lib).execute("SELECT max(id) FROM param_sets").fetchall()[0][0]
    if row is None:
        raise NotFound("the library has no analysis parameter set (nothing analysed yet)")
    return int(row)


def _read_only(con: Any) -> bool:
    try:
        row = con.execute("SELECT readonly FROM duckdb_databases() "
                          "WHERE database_name = current_database()").fetchall()
        return bool(row and row[0][0])
    except Exception:  # noqa: BLE001 - older DuckDB without the column: assume writable
        return False


def _fetch(con: Any, sql: str, params: list) -> pa.Table:
    return con.sql(sql, params=params).to_arrow_table()


def ensure_views(lib: Any) -> bool:
    """Create the ``motion_strings`` view when it is missing (False if read-only)."""
    con = _con(lib)
    have = con.execute("SELECT count(*) FROM duckdb_views() WHERE view_name = 'motion_strings' "
                       "AND database_name = current_database()").fetchall()[0][0]
    if have:
        return True
    if _read_only(con):
        return False
    con.execute(MOTION_STRINGS_SQL)
    return True


# --------------------------------------------------------------------------- index

def _fingerprint(con: Any) -> str:
    row = con.execute(
        "SELECT (SELECT count(*) FROM structures), (SELECT count(*) FROM strings), "
        "(SELECT coalesce(max(id), 0) FROM strings), (SELECT count(*) FROM channel_names), "
        "(SELECT coalesce(max(id), 0) FROM param_sets), (SELECT count(*) FROM motions), "
        "(SELECT coalesce(bit_xor(hash(id)), 0) FROM motions)").fetchall()[0]
    return json.dumps({"format": INDEX_FORMAT, "counts": [int(v) for v in row]})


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
    if d is None or _read_only(con):
        return "structures"
    path = d / "index" / "search.duckdb"
    path.parent.mkdir(parents=True, exist_ok=True)
    if not _attached(con):
        con.execute(f"ATTACH ? AS {INDEX_DB}", [str(path)])
    fp = _fingerprint(con)
    con.execute(f"CREATE OR REPLACE TABLE {INDEX_DB}.search_index AS "
                "SELECT param_set_id, name_id, string_id, motion_id FROM structures ORDER BY ALL")
    con.execute(f"CREATE OR REPLACE TABLE {INDEX_DB}.meta AS SELECT ? AS fingerprint", [fp])
    return f"{INDEX_DB}.search_index"


def ensure_search_index(lib: Any) -> str:
    """Name of the table to search: the fresh index, else ``structures``.

    Rebuilds a stale or missing index when the library is writable.
    """
    con = _con(lib)
    fp = _fingerprint(con)
    if _attached(con) and _index_fresh(con, fp):
        return f"{INDEX_DB}.search_index"
    d = _lib_dir(lib)
    if d is None:
        return "structures"
    path = d / "index" / "search.duckdb"
    read_only = _read_only(con)
    if path.exists() and not _attached(con):
        try:
            con.execute(f"ATTACH ? AS {INDEX_DB}" + (" (READ_ONLY)" if read_only else ""),
                        [str(path)])
        except Exception:  # noqa: BLE001 - unreadable index file: rebuild or fall back
            if read_only:
                return "structures"
            path.unlink()
    if _attached(con) and _index_fresh(con, fp):
        return f"{INDEX_DB}.search_index"
    if read_only:
        return "structures"
    return rebuild_search_index(lib)


# --------------------------------------------------------------------------- search

class _Resolver:
    """Dictionary lookups for one query, memoised (with regex coverage per string)."""

    def __init__(self, con: Any) -> None:
        self.con = con
        self.names_cache: dict[str, list[int]] = {}
        self.strings_cache: dict[tuple, tuple[list[int], list[float | None]]] = {}

    def __call__(self, what: str, obj: Any) -> list[int]:
        if what == "names":
            return self.names(obj)
        return self.strings(obj)[0]

    def names(self, sel: Selector) -> list[int]:
        if sel.pattern not in self.names_cache:
            op = "GLOB" if sel.is_glob else "="
            rows = self.con.execute(f"SELECT id FROM channel_names WHERE name {op} ? ORDER BY id",
                                    [sel.pattern]).fetchall()
            self.names_cache[sel.pattern] = [r[0] for r in rows]
        return self.names_cache[sel.pattern]

    def strings(self, term: Node) -> tuple[list[int], list[float | None]]:
        if isinstance(term, Match):
            key: tuple = ("m", term.op, term.value)
        else:
            key = ("c", term.symbol, term.op, term.value)  # type: ignore[union-attr]
        if key in self.strings_cache:
            return self.strings_cache[key]
        try:
            if isinstance(term, Match) and term.op == "~":
                rows = self.con.execute(
                    "SELECT id, length(regexp_extract(string, ?)) / length(string) FROM strings "
                    "WHERE regexp_matches(string, ?) ORDER BY id", [term.value, term.value]).fetchall()
            elif isinstance(term, Match):
                rows = self.con.execute("SELECT id, 1.0 FROM strings WHERE string = ?",
                                        [term.value]).fetchall()
            else:
                from .query import string_predicate

                pred, params = string_predicate(term)
                rows = self.con.execute(f"SELECT id, NULL FROM strings WHERE {pred} ORDER BY id",
                                        params).fetchall()
        except Exception as e:  # noqa: BLE001 - RE2 rejects what Python's re accepted
            if "regex" in str(e).lower() or "pattern" in str(e).lower():
                raise QueryError(f"bad regex {term.value!r}: {str(e).splitlines()[0]}") from e
            raise
        out = ([r[0] for r in rows], [None if r[1] is None else float(r[1]) for r in rows])
        self.strings_cache[key] = out
        return out


def _hits_sql(c: _Compiler, res: _Resolver, term: Node) -> tuple[str, list]:
    """Rows (motion_id, name_id, string_id, cov) of the channels a positive term matched."""
    names_sql, names_p = c.names(term.selector)  # type: ignore[union-attr]
    base = (f"SELECT s.motion_id, s.name_id, s.string_id, {{cov}} AS cov FROM {c.src} s {{join}} "
            f"WHERE s.param_set_id = ? AND s.name_id IN ({names_sql}) "
            f"AND s.motion_id IN (SELECT id FROM sel)")
    params: list = []
    total_count = isinstance(term, Count) and term.quant is None
    if total_count:
        sql = base.format(cov="CAST(NULL AS DOUBLE)", join="")
        params = [c.ps, *names_p]
    else:
        ids, cov = res.strings(term)
        sql = base.format(cov="r.cov", join="JOIN (SELECT unnest(?::BIGINT[]) AS id, "
                                             "unnest(?::DOUBLE[]) AS cov) r ON r.id = s.string_id")
        params = [ids, cov, c.ps, *names_p]
    if total_count or term.quant == "all":  # type: ignore[union-attr]
        sub, sub_p = c.motion_set(term)
        sql += f" AND s.motion_id IN ({sub})"
        params += sub_p
    return sql, params


def search(lib: Any, query: str | Node, *, limit: int | None = None,
           param_set: int | None = None, current_only: bool = True) -> pa.Table:
    """Motions matching a structure query, ranked.

    Parameters
    ----------
    lib : Library or duckdb connection
    query : str or AST
        See :mod:`store.query` for the language.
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
        ``{channel, string, coverage}``).  Schema metadata ``total_matches`` holds the number
        of motions that matched before ``limit``.
    """
    if limit is not None and (int(limit) != limit or limit < 0):
        raise QueryError(f"limit must be a non-negative integer, got {limit!r}")
    ast = parse(query) if isinstance(query, str) else query
    con = _con(lib)
    ps = _param_set(lib, param_set)
    source = ensure_search_index(lib)
    ensure_views(lib)
    res = _Resolver(con)
    compiled = compile_query(ast, ps, alias="m", source=source, resolve=res)
    c = _Compiler(ps, "m", source, res)

    where = compiled.where
    params = list(compiled.params)
    if current_only:
        where = f"m.superseded_by IS NULL AND {where}"
    hit_parts = [_hits_sql(c, res, t) for t, positive in compiled.terms if positive]
    if hit_parts:
        hits = " UNION ALL ".join(p for p, _ in hit_parts)
        hit_params = [v for _, ps_ in hit_parts for v in ps_]
    else:
        hits = ("SELECT CAST(NULL AS BIGINT) AS motion_id, CAST(NULL AS INTEGER) AS name_id, "
                "CAST(NULL AS BIGINT) AS string_id, CAST(NULL AS DOUBLE) AS cov WHERE false")
        hit_params = []
    limit_sql = "" if limit is None else "LIMIT ?"
    sql = f"""
    WITH sel AS MATERIALIZED (
        SELECT m.id, m.name, m.version, m.category, m.description, m.duration_s
        FROM motions m WHERE {where}),
    hits AS MATERIALIZED ({hits}),
    ch AS (SELECT motion_id, name_id, min(string_id) AS string_id, max(cov) AS cov
           FROM hits GROUP BY motion_id, name_id),
    sc AS (SELECT motion_id, coalesce(sum(cov), 0.0) AS score, count(*) AS n_matched
           FROM ch GROUP BY motion_id),
    top AS (SELECT sel.*, coalesce(sc.score, 0.0) AS score, coalesce(sc.n_matched, 0) AS n_matched,
                   count(*) OVER () AS total
            FROM sel LEFT JOIN sc ON sc.motion_id = sel.id
            ORDER BY score DESC, n_matched DESC, sel.id {limit_sql})
    SELECT top.id, top.name, top.version, top.name || '@' || top.version AS ref, top.category,
           top.description, top.duration_s, round(top.score, 6) AS score, top.n_matched, top.total,
           list({{'channel': cn.name, 'string': st.string, 'coverage': ch.cov}} ORDER BY cn.name)
               FILTER (WHERE cn.name IS NOT NULL) AS matches
    FROM top
    LEFT JOIN ch ON ch.motion_id = top.id
    LEFT JOIN channel_names cn ON cn.id = ch.name_id
    LEFT JOIN strings st ON st.id = ch.string_id
    GROUP BY top.id, top.name, top.version, top.category, top.description, top.duration_s,
             top.score, top.n_matched, top.total
    ORDER BY top.score DESC, top.n_matched DESC, top.id
    """
    all_params = params + hit_params + ([] if limit is None else [int(limit)])
    try:
        table = _fetch(con, sql, all_params)
    except Exception as e:  # noqa: BLE001 - RE2 errors on metadata regexes surface here
        msg = str(e)
        if "regex" in msg.lower():
            raise QueryError(f"bad regex in query: {msg.splitlines()[0]}") from e
        raise
    total = int(table.column("total")[0].as_py()) if table.num_rows else 0
    table = table.drop_columns(["total"])
    matches = table.column("matches")
    if matches.null_count:  # motions matched by metadata only: an empty list, not null
        fixed = [m if m is not None else [] for m in matches.to_pylist()]
        table = table.set_column(table.column_names.index("matches"), "matches",
                                 pa.array(fixed, type=matches.type))
    return table.replace_schema_metadata({"total_matches": str(total), "param_set_id": str(ps),
                                          "index": source})


def search_rows(table: pa.Table) -> list[dict]:
    """The ``--json`` shape: ``[{"id", "name", "ref", "matches": {CHANNEL: STRING}, ...}]``."""
    out = []
    for r in table.to_pylist():
        out.append({"id": r["id"], "name": r["name"], "ref": r["ref"], "score": r["score"],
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
        missing from the other motion counts 1.
    """
    con = _con(lib)
    mid = _resolve(lib, ref)
    ps = _param_set(lib, param_set)
    source = ensure_search_index(lib)
    sel = Selector(channels)
    op = "GLOB" if sel.is_glob else "="
    n_ref = con.execute(
        f"SELECT count(*) FROM structures s JOIN channel_names cn ON cn.id = s.name_id "
        f"WHERE s.param_set_id = ? AND s.motion_id = ? AND cn.name {op} ?",
        [ps, mid, channels]).fetchall()[0][0]
    if not n_ref:
        raise NotFound(f"motion {ref!r} has no analysed channel matching {channels!r} "
                       f"in parameter set {ps}")
    cur = "AND m.superseded_by IS NULL" if current_only else ""
    limit_sql = "" if limit is None else "LIMIT ?"
    sql = f"""
    WITH ref AS MATERIALIZED (
        SELECT s.name_id, st.string AS rs FROM structures s
        JOIN strings st ON st.id = s.string_id JOIN channel_names cn ON cn.id = s.name_id
        WHERE s.param_set_id = ? AND s.motion_id = ? AND cn.name {op} ?),
    rows AS MATERIALIZED (
        SELECT s.motion_id, s.name_id, s.string_id FROM {source} s
        WHERE s.param_set_id = ? AND s.name_id IN (SELECT name_id FROM ref)),
    pairs AS (SELECT DISTINCT name_id, string_id FROM rows),
    pd AS (SELECT p.name_id, p.string_id,
                  levenshtein(r.rs, st.string) / greatest(length(r.rs), length(st.string)) AS d
           FROM pairs p JOIN ref r USING (name_id) JOIN strings st ON st.id = p.string_id),
    md AS (SELECT rows.motion_id, sum(pd.d) AS sd, count(*) AS n
           FROM rows JOIN pd USING (name_id, string_id) GROUP BY rows.motion_id)
    SELECT m.id, m.name, m.version, m.name || '@' || m.version AS ref, m.category, m.description,
           round((md.sd + (? - md.n)) / ?, 6) AS distance, md.n AS n_compared, ? - md.n AS n_missing
    FROM md JOIN motions m ON m.id = md.motion_id
    WHERE m.id <> ? {cur}
    ORDER BY distance, m.id {limit_sql}
    """
    params: list = [ps, mid, channels, ps, n_ref, n_ref, n_ref, mid]
    if limit is not None:
        params.append(int(limit))
    return _fetch(con, sql, params).replace_schema_metadata(
        {"reference": str(mid), "channels": channels, "n_reference_channels": str(n_ref)})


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
        ``{"group": k, "members": [ref, ...], "signature": {channel: most common string}}``,
        largest group first.
    """
    from scipy.cluster.hierarchy import fcluster, linkage  # noqa: PLC0415
    from scipy.spatial.distance import squareform  # noqa: PLC0415

    con = _con(lib)
    ps = _param_set(lib, param_set)
    ids = [_resolve(lib, r) for r in refs]
    if len(ids) < 2:
        raise QueryError("grouping needs at least two motions")
    sel = Selector(channels)
    op = "GLOB" if sel.is_glob else "="
    rows = con.execute(
        f"SELECT s.motion_id, cn.name, st.string, m.name || '@' || m.version FROM structures s "
        f"JOIN channel_names cn ON cn.id = s.name_id JOIN strings st ON st.id = s.string_id "
        f"JOIN motions m ON m.id = s.motion_id "
        f"WHERE s.param_set_id = ? AND cn.name {op} ? AND s.motion_id IN (SELECT unnest(?::BIGINT[]))",
        [ps, channels, ids]).fetchall()
    strings: dict[int, dict[str, str]] = {i: {} for i in ids}
    label: dict[int, str] = {i: str(i) for i in ids}
    for m, ch, s, r in rows:
        strings[m][ch] = s
        label[m] = r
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
        groups.append({"group": len(groups) + 1, "members": [label[mm] for mm in members],
                       "ids": members, "signature": sig})
    return groups
