"""The motion library: a directory with a DuckDB catalog and Parquet frames.

``Catalog.open(path)`` takes DuckDB's one-writer lock (a second process gets
:class:`~analysis.LibraryLocked`), applies pending migrations and, as the writer,
deletes frames files a crash left unreferenced.  Motions are written in batches by
:meth:`Catalog.commit_batch`: frames file first (durable, renamed into place), then one
catalog transaction with every row of every motion of the batch, so a motion is
either fully present or absent.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

import duckdb
import numpy as np
import pyarrow as pa

from analysis import (
    ANALYSIS_VERSION,
    DEFAULT_EPS_DX_POSITION_M,
    DEFAULT_PARAMS,
    DamagedLibrary,
    DamagedMotion,
    LibraryLocked,
    MotionLibError,
    NotFound,
    SchemaError,
    SMSRParams,
)
from retarget import Channel, Motion, Skeleton

from . import _frames, _hashes, _migrate
from ._encode import _MOTION_COLUMNS, _utcnow, skeleton_from_json

if TYPE_CHECKING:
    from analysis import MotionStructure

    from ._writer import PreparedMotion

CATALOG = "catalog.duckdb"

#: ``ls`` rows: ``id`` is the integer motion id and ``name`` the motion's name
#: (docs/json.md); a motion is reached by either (see :meth:`Catalog.resolve`).
_LIST_SQL = """
SELECT m.id, m.name, m.version, m.origin, m.source_path, m.format, m.fps,
       m.n_frames, m.duration_s, m.n_channels, m.first_frame, m.subject, m.trial,
       m.description, m.category, m.unit_m, m.up_axis, m.skeleton_id, m.content_hash,
       m.superseded_by, m.ingested_at
FROM motions m
"""

#: The reference a person types for a motion: its name where one current motion has
#: it, else ``name@version`` (for tables; JSON carries ``id`` and ``name``).
_LABEL_SQL = """
WITH cur AS (
    SELECT name, count(*) AS n FROM motions WHERE superseded_by IS NULL GROUP BY name
)
SELECT m.id, CASE WHEN m.superseded_by IS NULL AND cur.n = 1 THEN m.name
                  ELSE m.name || '@' || m.version END
FROM motions m LEFT JOIN cur ON cur.name = m.name
"""

#: Prefix that makes a motion reference a name even when it is all digits.
NAME_PREFIX = "name:"

#: Ids of the motions marked damaged, for ``NOT IN`` in query results.
DAMAGED_IDS_SQL = "SELECT motion_id FROM damaged_motions"


def _connect(catalog: Path, read_only: bool) -> duckdb.DuckDBPyConnection:
    try:
        return duckdb.connect(str(catalog), read_only=read_only)
    except duckdb.IOException as e:
        text = str(e)
        if "lock" in text.lower():
            pid = re.search(r"PID (\d+)", text)
            who = f" (process {pid.group(1)})" if pid else ""
            raise LibraryLocked(
                f"library {catalog.parent} is in use by another motionlib process{who}; "
                "try again when it has finished") from None
        raise catalog_damaged(catalog, e) from e
    except duckdb.Error as e:
        raise catalog_damaged(catalog, e) from e


def catalog_damaged(catalog: Path, error: BaseException) -> DamagedLibrary:
    """The one-line error for a catalog file DuckDB cannot read (header, block checksum)."""
    text = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    return DamagedLibrary(
        f"library {catalog.parent}: the catalog {catalog} is damaged or not a DuckDB file "
        f"({text}); `store.integrity.check()` reports what it can read; the "
        "frames files are intact, but the catalog must be restored from a backup")


class Catalog:
    """An open motion library's catalog and frames; use :meth:`open` and close it (or use
    ``with``).

    This is the storage layer: :class:`store.Library` extends it with the operations
    (ingest, search, retarget, ...) that live in the packages above it.

    Attributes
    ----------
    path : Path
        The library directory.
    con : duckdb.DuckDBPyConnection
        Raw DuckDB connection (bulk inserts, Arrow queries).
    engine : sqlalchemy.Engine
        SQLAlchemy engine on the same database (migrations, ORM use), made on first use.
    read_only : bool
    """

    def __init__(self, path: Path, con: duckdb.DuckDBPyConnection, read_only: bool) -> None:
        self.path = path
        self.con = con
        self.read_only = read_only
        self._engine: Any = None
        #: Where the frames files are (``<lib>/frames``, a shared directory or S3).
        self.frames_store = _frames.library_store(path)
        self.frames = _frames.FrameReader(self.frames_store, library=path)
        self._caches: dict[str, Any] | None = None
        #: What ``store.search`` keeps between searches while the catalog is unchanged
        #: (a :class:`store.search._index.SearchCache`, made by the first search).
        self.search_cache: Any = None
        #: Bumped by every write made through this object (batches, structures, parameter
        #: sets, migrations and other SQLAlchemy statements): ``store.search`` caches the
        #: library state per generation (DuckDB lets no other process write meanwhile).
        self.generation = 0
        #: Frames files removed at open (left by an interrupted writer).
        self.removed_orphans: list[str] = []
        #: Migrations applied at open.
        self.migrated: list[str] = []
        #: Digests computed at open for motions stored before digests existed.
        self.backfilled = 0

    @property
    def engine(self) -> Any:
        """The SQLAlchemy engine, created (and SQLAlchemy imported, ~0.2 s) on first use:
        commands on an up-to-date library never need it."""
        if self._engine is None:
            import sqlalchemy as sa
            from duckdb_engine import ConnectionWrapper
            from sqlalchemy.pool import StaticPool

            con = self.con
            self._engine = sa.create_engine(
                "duckdb://", creator=lambda: ConnectionWrapper(con.cursor()), poolclass=StaticPool)
            sa.event.listen(self._engine, "before_cursor_execute",
                            lambda *_: self.bump_generation())
        return self._engine

    # ---------------------------------------------------------------- opening
    @classmethod
    def open(cls, path: str | Path, *, create: bool = False, read_only: bool = False,
             migrate: bool = True, frames: str | Path | None = None) -> Self:
        """Open (or with ``create`` make) the library at ``path``.

        ``frames`` (with ``create``) puts a new library's frames files in another
        directory (a shared filesystem) or under ``s3://bucket/prefix``; see
        docs/cluster.md.  The catalog always stays in ``path``.

        Raises
        ------
        LibraryLocked
            Another process has the library open for writing.
        NotFound
            No library at ``path`` and ``create`` is False.
        SchemaError
            Migrations are pending and ``migrate`` is False, or the catalog is damaged.
        """
        path = Path(path).expanduser().resolve()
        catalog = path / CATALOG
        if not catalog.exists():
            if not create:
                raise NotFound(f"no library at {path}; open it with create=True to make one",
                               params=("create",))
            if read_only:
                raise MotionLibError("cannot create a library read-only")
            path.mkdir(parents=True, exist_ok=True)
            if frames is not None:
                store = _frames.FramesStore.parse(frames)
                store.check()
                _frames.set_library_store(path, store)
        elif frames is not None and _frames.FramesStore.parse(frames) != _frames.library_store(path):
            raise MotionLibError(f"library {path} keeps its frames in "
                                 f"{_frames.library_store(path).uri}, not {frames}")
        if not read_only and not _frames.library_store(path).is_s3:
            _frames.library_store(path).local_dir.mkdir(parents=True, exist_ok=True)
        lib = cls(path, _connect(catalog, read_only), read_only)
        try:
            # the common case, a library at the head revision, is told without Alembic
            head = _migrate.quick_head()
            at_head = head is not None and _migrate.quick_current(lib.con) == head
            todo = [] if at_head else _migrate.pending(lib.engine)
            if todo:
                if not migrate:
                    raise SchemaError(f"library {path} needs migrations {', '.join(todo)}; "
                                      "`Library.open(path, migrate=True)` applies them")
                if read_only:
                    # Migrating needs the write lock: do it, then reopen read-only.
                    lib.close()
                    with cls.open(path, migrate=True) as writer:
                        migrated, backfilled = writer.migrated, writer.backfilled
                    lib = cls(path, _connect(catalog, True), True)
                    lib.migrated, lib.backfilled = migrated, backfilled
                else:
                    lib.migrated = _migrate.upgrade(lib.engine)
            if not read_only and (at_head or _migrate.current(lib.engine) == _migrate.head()):
                lib._ensure_param_set()
                referenced = [r[0] for r in lib.con.execute(
                    "SELECT DISTINCT frames_file FROM motions").fetchall()]
                lib.removed_orphans = _frames.remove_orphans(lib.frames_store, referenced)
                lib.backfilled = lib._backfill_digests()
        except duckdb.Error as e:
            lib.close()
            if isinstance(e, duckdb.IOException) or "corrupt" in str(e).lower():
                raise catalog_damaged(catalog, e) from e
            raise
        except BaseException:
            lib.close()
            raise
        return lib

    def _backfill_digests(self) -> int:
        """Record the digest of every motion stored before digests existed; returns how many.

        Two counts (catalog metadata, no scan) tell whether anything is missing.  The
        digest certifies the frames as they decode now (page checksums are verified where
        the file has them); a motion whose frames cannot be read is marked damaged.
        """
        n_motions, n_digests = self.con.execute(
            "SELECT (SELECT count(*) FROM motions), (SELECT count(*) FROM frame_digests)"
        ).fetchone()
        if n_motions == n_digests:
            return 0
        rows = self.con.execute(
            "SELECT m.id, m.name, m.frames_file, m.frames_row_group FROM motions m "
            "WHERE NOT EXISTS (SELECT 1 FROM frame_digests d WHERE d.motion_id = m.id) "
            "ORDER BY m.frames_file, m.frames_row_group").fetchall()
        digests, damaged = [], []
        for mid, name, file, rg in rows:
            try:
                times, values = self.frames.read(_frames.FrameRef(mid, name, file, rg, None))
            except DamagedMotion as e:
                damaged.append((mid, e.problem))
                continue
            digests.append((mid, _frames.frames_digest(times, values)))
        self.con.execute("BEGIN TRANSACTION")
        try:
            if digests:
                self.con.executemany("INSERT INTO frame_digests VALUES (?, ?)", digests)
            if damaged:
                self.mark_damaged(damaged, commit=False)
            self.con.execute("COMMIT")
        except BaseException:
            self.con.execute("ROLLBACK")
            raise
        self.bump_generation()
        return len(digests)

    def mark_damaged(self, items: Sequence[tuple[int, str]], *, commit: bool = True) -> None:
        """Record motions whose frames cannot be restored: they leave query results."""
        self._require_writer()
        now = _utcnow()
        rows = [(int(mid), str(problem), now) for mid, problem in items]
        if commit:
            self.con.execute("BEGIN TRANSACTION")
        try:
            self.con.executemany("DELETE FROM damaged_motions WHERE motion_id = ?",
                                 [(r[0],) for r in rows])
            self.con.executemany("INSERT INTO damaged_motions VALUES (?, ?, ?)", rows)
            if commit:
                self.con.execute("COMMIT")
        except BaseException:
            if commit:
                self.con.execute("ROLLBACK")
            raise
        self.bump_generation()

    def damaged(self) -> list[dict[str, Any]]:
        """Motions marked damaged (by ``repair`` or an upgrade): ``{"id", "name", "problem",
        "found_at"}``; they are kept in the catalog but left out of query results."""
        rows = self.con.execute(
            "SELECT m.id, m.name, d.problem, d.found_at FROM damaged_motions d "
            "JOIN motions m ON m.id = d.motion_id ORDER BY m.id").fetchall()
        return [{"id": r[0], "name": r[1], "problem": r[2], "found_at": str(r[3])} for r in rows]

    def frame_ref(self, motion_id: int) -> _frames.FrameRef:
        """Where motion ``motion_id``'s frames are and the digest they must match."""
        row = self.con.execute(
            "SELECT m.name, m.frames_file, m.frames_row_group, d.digest FROM motions m "
            "LEFT JOIN frame_digests d ON d.motion_id = m.id WHERE m.id = ?",
            [int(motion_id)]).fetchone()
        if row is None:
            raise NotFound(f"no motion with id {motion_id}")
        return _frames.FrameRef(int(motion_id), row[0], row[1], int(row[2]), row[3])

    def close(self) -> None:
        self.frames.close()
        if self._engine is not None:
            self._engine.dispose()
        try:
            self.con.close()
        except duckdb.Error:
            pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def bump_generation(self) -> None:
        """Mark the catalog as changed (call after writing through ``con`` directly)."""
        self.generation += 1

    def revision(self) -> str | None:
        return _migrate.current(self.engine)

    def _require_writer(self) -> None:
        if self.read_only:
            raise MotionLibError(f"library {self.path} is open read-only")

    def _ensure_param_set(self) -> None:
        if not self.con.execute("SELECT count(*) FROM param_sets").fetchone()[0]:
            self.create_param_set(DEFAULT_PARAMS, complete=True, note="default (paper) thresholds")

    # ---------------------------------------------------------- parameter sets
    def create_param_set(self, params: SMSRParams, *, eps_dx_position_m: float = DEFAULT_EPS_DX_POSITION_M,
                         complete: bool = False, note: str | None = None) -> int:
        self._require_writer()
        self.bump_generation()
        return int(self.con.execute(
            "INSERT INTO param_sets (eps_slope, eps_time, eps_dx, eps_dx_position_m, "
            "analysis_version, complete, created_at, note) VALUES (?, ?, ?, ?, ?, ?, ?, ?) "
            "RETURNING id",
            [params.eps_slope, params.eps_time, params.eps_dx, eps_dx_position_m, ANALYSIS_VERSION,
             complete, _utcnow(), note]).fetchone()[0])

    def param_sets(self) -> list[dict[str, Any]]:
        rows = self.con.execute(
            "SELECT id, eps_slope, eps_time, eps_dx, eps_dx_position_m, analysis_version, complete, "
            "created_at, note, (SELECT count(DISTINCT motion_id) FROM structures s "
            "WHERE s.param_set_id = p.id) AS n_motions FROM param_sets p ORDER BY id").fetchall()
        keys = ("id", "eps_slope", "eps_time", "eps_dx", "eps_dx_position_m", "analysis_version",
                "complete", "created_at", "note", "n_motions")
        return [dict(zip(keys, r)) for r in rows]

    def param_set(self, param_set: int | None = None) -> tuple[int, SMSRParams, float]:
        """``(id, params, eps_dx_position_m)`` of a set (default: the newest complete one)."""
        if param_set is None:
            row = self.con.execute(
                "SELECT id, eps_slope, eps_time, eps_dx, eps_dx_position_m FROM param_sets "
                "WHERE complete ORDER BY id DESC LIMIT 1").fetchone()
            if row is None:
                raise SchemaError(f"library {self.path} has no complete parameter set")
        else:
            row = self.con.execute(
                "SELECT id, eps_slope, eps_time, eps_dx, eps_dx_position_m FROM param_sets "
                "WHERE id = ?", [int(param_set)]).fetchone()
            if row is None:
                known = ", ".join(str(p["id"]) for p in self.param_sets())
                raise NotFound(f"no parameter set {param_set} (known: {known})")
        return int(row[0]), SMSRParams(float(row[1]), float(row[2]), float(row[3])), float(row[4])

    def current_param_set(self) -> tuple[int, SMSRParams]:
        """The parameter set queries use unless told otherwise: the newest complete one."""
        pid, params, _ = self.param_set()
        return pid, params

    # ------------------------------------------------------------------- refs
    def resolve(self, ref: str | int) -> int:
        """Integer motion id of a motion reference.

        ``ref`` is an integer id (an ``int``, or a string of digits), ``name@version``, a
        name, or ``name:NAME`` -- the prefix makes the rest a name verbatim, which is how a
        motion literally named ``123`` (or ``a@2``) is reached: ``name:123``.  A bare name
        means the current (not superseded) motion of that name; when several current
        motions share it, the error lists their ids.  docs/json.md.

        Raises
        ------
        NotFound
            No such motion, or a name several current motions share.
        """
        if isinstance(ref, (int, np.integer)) and not isinstance(ref, bool):
            return self._resolve_id(int(ref), str(ref))
        text = str(ref).strip()
        if text.startswith(NAME_PREFIX):
            return self._resolve_name(text[len(NAME_PREFIX):])
        if re.fullmatch(r"\d+", text):
            return self._resolve_id(int(text), text)
        m = re.fullmatch(r"(.+)@(\d+)", text)
        if m:
            row = self.con.execute("SELECT id FROM motions WHERE name = ? AND version = ?",
                                   [m.group(1), int(m.group(2))]).fetchone()
            if row is None:
                raise NotFound(f"no motion {text}")
            return int(row[0])
        return self._resolve_name(text)

    def _resolve_id(self, mid: int, text: str) -> int:
        if self.con.execute("SELECT 1 FROM motions WHERE id = ?", [mid]).fetchone():
            return mid
        named = self.con.execute("SELECT 1 FROM motions WHERE name = ? LIMIT 1", [text]).fetchone()
        hint = f"; the motion named {text!r} is {NAME_PREFIX}{text}" if named else ""
        raise NotFound(f"no motion with id {text}{hint}")

    def _resolve_name(self, name: str) -> int:
        rows = self.con.execute(
            "SELECT id, version, superseded_by IS NULL AS current, source_path FROM motions "
            "WHERE name = ? ORDER BY version", [name]).fetchall()
        if not rows:
            raise NotFound(f"no motion named {name!r} (see `Library.list_motions()`)")
        current = [r for r in rows if r[2]]
        if len(current) == 1:
            return int(current[0][0])
        if not current:
            return int(rows[-1][0])
        listing = ", ".join(f"{name}@{r[1]} (id {r[0]}, {r[3]})" for r in current)
        raise NotFound(f"{name!r} is ambiguous: {listing}; use one of these ids")

    def refs(self, mids: Sequence[int]) -> list[dict[str, Any]]:
        """``{"id": int, "name": str}`` of each motion id, in order: how every JSON document
        refers to a motion (docs/json.md).

        Raises
        ------
        NotFound
            An id no motion has.
        """
        names = self._names([int(m) for m in mids])
        return [{"id": int(m), "name": names[int(m)]} for m in mids]

    def ref(self, mid: int) -> dict[str, Any]:
        """``{"id": int, "name": str}`` of one motion id."""
        return self.refs([mid])[0]

    def _names(self, mids: list[int]) -> dict[int, str]:
        out: dict[int, str] = {}
        uniq = sorted(set(mids))
        for lo in range(0, len(uniq), 2048):
            chunk = uniq[lo:lo + 2048]
            out.update((int(i), n) for i, n in self.con.execute(
                "SELECT id, name FROM motions WHERE id IN (SELECT unnest(?::BIGINT[]))",
                [chunk]).fetchall())
        missing = [m for m in uniq if m not in out]
        if missing:
            raise NotFound(f"no motion with id {missing[0]}")
        return out

    def list_motions(self, *, include_superseded: bool = False, ids: Sequence[int] | None = None,
                     where: str | None = None, param_set: int | None = None,
                     limit: int | None = None, after: int | None = None,
                     before: int | None = None) -> list[dict[str, Any]]:
        """Rows for ``motionlib ls``, ordered by name and version.

        ``where`` is a structure query handed to ``store.search`` (the search part);
        ``ids`` restricts to given motion ids (damaged ones included; without ``ids``,
        motions marked damaged, :meth:`damaged`, are left out).  ``after`` / ``before`` (a motion id) page
        through the rows in id order instead, ``limit`` rows at a time: keyset paging,
        which reads only the row groups past the key (~12 ms a page at any depth of 10^6
        motions, where OFFSET 500,000 in name order took 0.9 s).  Rows come in ascending
        id order either way.
        """
        if limit is not None and int(limit) < 0:
            raise MotionLibError(f"limit must be non-negative, got {limit}")
        cond, args = self._motion_filter(include_superseded, where, param_set,
                                         include_damaged=ids is not None)
        sql = _LIST_SQL + cond
        keyset = after is not None or before is not None
        for key, op in ((after, ">"), (before, "<")):
            if key is not None:
                sql += f"{' AND ' if cond else ' WHERE '}m.id {op} ?"
                cond = cond or " WHERE"
                args.append(int(key))
        view = None
        if ids is not None:
            ids = [int(i) for i in ids]
            if not ids:
                return []
            joiner = " AND " if cond else " WHERE "
            if len(ids) <= 256:
                sql += f"{joiner}m.id IN ({', '.join('?' * len(ids))})"
                args.extend(ids)
            else:  # thousands of ids (an ingest report): a registered table, not parameters
                view = "_list_ids"
                self.con.register(view, pa.table({"id": pa.array(ids, pa.int64())}))
                sql += f"{joiner}m.id IN (SELECT id FROM {view})"
        # a page before a key is the last rows below it: read them descending, then flip
        backwards = before is not None and after is None
        sql += (" ORDER BY m.id" + (" DESC" if backwards else "")) if keyset else \
            " ORDER BY m.name, m.version"
        if limit is not None:
            sql += f" LIMIT {int(limit)}"
        try:
            cur = self.con.execute(sql, args)
            keys = [d[0] for d in cur.description]
            rows = [dict(zip(keys, r)) for r in cur.fetchall()]
            return rows[::-1] if backwards else rows
        finally:
            if view is not None:
                self.con.unregister(view)

    def _motion_filter(self, include_superseded: bool, where: str | None,
                       param_set: int | None, *, include_damaged: bool = False
                       ) -> tuple[str, list[Any]]:
        """`` WHERE ...`` over ``motions m`` (or "") and its parameters."""
        conds, args = [], []
        if not include_superseded:
            conds.append("m.superseded_by IS NULL")
        if not include_damaged:
            conds.append(f"m.id NOT IN ({DAMAGED_IDS_SQL})")
        if where:
            conds.append(self._where_sql(where, param_set, args))
        return (" WHERE " + " AND ".join(conds) if conds else ""), args

    def count_motions(self, *, include_superseded: bool = False, where: str | None = None,
                      param_set: int | None = None, before: int | None = None) -> int:
        """How many rows :meth:`list_motions` gives for the same filter (for paging);
        with ``before``, how many of them have a smaller motion id (a page's position)."""
        cond, args = self._motion_filter(include_superseded, where, param_set)
        if before is not None:
            cond += f"{' AND ' if cond else ' WHERE '}m.id < ?"
            args.append(int(before))
        return int(self.con.execute(f"SELECT count(*) FROM motions m{cond}", args).fetchone()[0])

    def related(self, ref: str | int) -> dict[str, list[dict[str, Any]]]:
        """Other versions of a motion's file and the variants derived from it.

        Returns
        -------
        dict
            ``versions``: every motion with the same name (``id``, ``name``, ``version``,
            ``superseded_by``, ``ingested_at``), oldest first; ``variants``: motions whose
            source it is (``id``, ``name``, ``kind``), in id order.
        """
        mid = self.resolve(ref)
        versions = self.con.execute(
            "SELECT id, name, version, superseded_by, ingested_at FROM motions WHERE name = "
            "(SELECT name FROM motions WHERE id = ?) ORDER BY version, id", [mid]).fetchall()
        variants = self.con.execute(
            "SELECT v.motion_id, m.name, v.kind FROM variants v JOIN motions m ON m.id = v.motion_id "
            "WHERE v.source_motion_id = ? ORDER BY v.motion_id", [mid]).fetchall()
        return {
            "versions": [{"id": int(r[0]), "name": r[1], "version": int(r[2]),
                          "superseded_by": r[3], "ingested_at": str(r[4])} for r in versions],
            "variants": [{"id": int(r[0]), "name": r[1], "kind": r[2]} for r in variants],
        }

    def _where_sql(self, where: str, param_set: int | None, args: list[Any]) -> str:
        """SQL condition on ``motions m`` for a ``--where`` query (the search language's filter).

        ``store.search.compile_filter(text, param_set_id, alias="m")`` returns a
        parameterised WHERE expression over ``motions``; its parameters are appended to
        ``args``.
        """
        from ..search._query import compile_filter

        pid = self.param_set(param_set)[0]
        sql, params = compile_filter(where, pid, alias="m")
        args.extend(params or [])
        return f"({sql})"

    def motion_info(self, ref: str | int) -> dict[str, Any]:
        """Every catalog field of a motion, with metadata, notes, effectors and variant info."""
        mid = self.resolve(ref)
        full = self.con.execute(f"SELECT {', '.join(_MOTION_COLUMNS)} FROM motions WHERE id = ?",
                                [mid]).fetchone()
        info = dict(zip(_MOTION_COLUMNS, full))
        info["meta"] = json.loads(info["meta"])
        info["notes"] = json.loads(info["notes"])
        info["effectors"] = {r[0]: {"joint": r[1], "position_task_m": [r[2], r[3], r[4]]}
                             for r in self.con.execute(
                                 "SELECT effector, joint, x_m, y_m, z_m FROM effectors "
                                 "WHERE motion_id = ? ORDER BY effector", [mid]).fetchall()}
        for role, event, frame, time_s, x, y, z in self.con.execute(
                "SELECT effector, event, frame, time_s, x_m, y_m, z_m FROM effector_events "
                "WHERE motion_id = ? ORDER BY effector, event", [mid]).fetchall():
            if role in info["effectors"]:
                info["effectors"][role][event] = {"frame": int(frame), "time_s": float(time_s),
                                                  "position_task_m": [x, y, z]}
        var = self.con.execute("SELECT source_motion_id, kind, target, params, report FROM variants "
                               "WHERE motion_id = ?", [mid]).fetchone()
        info["variant_of"] = None if var is None else {
            "source": self.ref(var[0]), "kind": var[1], "target": json.loads(var[2]),
            "params": json.loads(var[3]), "report": json.loads(var[4])}
        info["ingested_at"] = str(info["ingested_at"])
        damage = self.con.execute("SELECT problem FROM damaged_motions WHERE motion_id = ?",
                                  [mid]).fetchone()
        info["damaged"] = None if damage is None else damage[0]
        return info

    # ------------------------------------------------------------------ reads
    def _skeleton(self, skeleton_id: int | None) -> Skeleton | None:
        if skeleton_id is None:
            return None
        row = self.con.execute("SELECT s.joints, b.body_map FROM skeletons s LEFT JOIN skeleton_body_maps b "
                               "ON b.skeleton_id = s.id WHERE s.id = ?", [skeleton_id]).fetchone()
        if row is None:
            raise SchemaError(f"skeleton {skeleton_id} is missing from the catalog")
        return skeleton_from_json(json.loads(row[0]), json.loads(row[1]) if row[1] else None)

    def _channels(self, mid: int) -> list[Channel]:
        rows = self.con.execute(
            "SELECT n.name, n.joint, n.kind, n.axis FROM channels c JOIN channel_names n "
            "ON n.id = c.name_id WHERE c.motion_id = ? ORDER BY c.idx", [mid]).fetchall()
        return [Channel(name=r[0], joint=r[1], kind=r[2], axis=r[3]) for r in rows]

    def load_motion(self, ref: str | int) -> Motion:
        """The stored motion (frames from Parquet, skeleton and metadata from the catalog)."""
        mid = self.resolve(ref)
        cols = ", ".join(f"m.{c}" for c in _MOTION_COLUMNS)
        row = self.con.execute(  # the digest in the same statement (one statement ~ 1 ms)
            f"SELECT {cols}, d.digest FROM motions m LEFT JOIN frame_digests d "
            "ON d.motion_id = m.id WHERE m.id = ?", [mid]).fetchone()
        r = dict(zip(_MOTION_COLUMNS, row[:-1]))
        times, values = self.frames.read(_frames.FrameRef(
            mid, r["name"], r["frames_file"], int(r["frames_row_group"]), row[-1]))
        return self._motion(mid, r, times, values)

    def _motion(self, mid: int, r: dict[str, Any], times: np.ndarray, values: Any) -> Motion:
        """The Motion of catalog row ``r`` (``meta`` as JSON text or already parsed)."""
        meta = dict(r["meta"]) if isinstance(r["meta"], dict) else json.loads(r["meta"])
        for key in ("subject", "trial", "description", "category"):
            if r[key] is not None:
                meta.setdefault(key, r[key])
        meta["library_id"] = mid
        return Motion(
            name=r["name"], channels=tuple(self._channels(mid)), values=values, times=times,
            fps=r["fps"], skeleton=self._skeleton(r["skeleton_id"]), source=r["source_path"],
            format=r["format"], first_frame=r["first_frame"], unit_m=r["unit_m"],
            up_axis=r["up_axis"], meta=meta)

    def structure(self, ref: str | int, param_set: int | None = None) -> MotionStructure:
        """SMSR of every channel of a stored motion under a parameter set (default current)."""
        from analysis import ChannelStructure, MotionStructure

        mid = self.resolve(ref)
        pid, params, _ = self.param_set(param_set)
        rows = self.con.execute(
            "SELECT n.name, d.string, s.boundary_frames, s.boundary_times, s.boundary_values "
            "FROM structures s JOIN channel_names n ON n.id = s.name_id "
            "JOIN strings d ON d.id = s.string_id "
            "WHERE s.param_set_id = ? AND s.motion_id = ? ORDER BY s.channel_idx",
            [pid, mid]).fetchall()
        if not rows:
            raise NotFound(f"motion {ref} has no structures under parameter set {pid}; analyze "
                           f"the library {self.path} with that set's thresholds")
        channels = tuple(ChannelStructure(
            name=r[0], string=r[1], boundary_frames=np.asarray(r[2], dtype=np.int64),
            boundary_times=np.asarray(r[3], dtype=np.float64),
            boundary_values=np.asarray(r[4], dtype=np.float64)) for r in rows)
        return MotionStructure(channels=channels, params=params)

    def known_hashes(self) -> set[str]:
        """Content hashes of current file motions (what ingest skips)."""
        return set(self.known_content().hashes)

    def known_content(self) -> _hashes.KnownContent:
        """What an ingest worker checks a file's hash against (``store.library._hashes``)."""
        return _hashes.known_content(self.con)

    def motion_for_hash(self, content_hash: str) -> int | None:
        row = self.con.execute("SELECT min(id) FROM motions WHERE content_hash = ? AND "
                               "superseded_by IS NULL", [content_hash]).fetchone()
        return None if row[0] is None else int(row[0])

    def counts(self) -> dict[str, int]:
        from ._models import TABLES

        return {t: int(self.con.execute(f"SELECT count(*) FROM {t}").fetchone()[0]) for t in TABLES}

    def display_ids(self, mids: Sequence[int]) -> list[str]:
        """What a person types for each motion id: the name where one current motion has
        it, else ``name@version`` (for tables; JSON documents use :meth:`refs`)."""
        uniq = sorted({int(m) for m in mids})
        if not uniq:
            return []
        labels = dict(self.con.execute(
            f"SELECT * FROM ({_LABEL_SQL}) WHERE id IN (SELECT unnest(?::BIGINT[]))",
            [uniq]).fetchall())
        return [labels[int(m)] for m in mids]

    # ---------------------------------------------------------------- writes
    def _load_caches(self) -> dict[str, Any]:
        if self._caches is None:
            q = self.con.execute
            self._caches = {
                "skeleton": dict(q("SELECT hash, id FROM skeletons").fetchall()),
                "channel": {(r[0], r[1], r[2], r[3]): r[4] for r in q(
                    "SELECT name, joint, kind, axis, id FROM channel_names").fetchall()},
                "string": dict(q("SELECT string, id FROM strings").fetchall()),
                "version": dict(q("SELECT name, max(version) FROM motions GROUP BY name").fetchall()),
                "path": {r[0]: (r[1], r[2]) for r in q(
                    "SELECT source_path, id, content_hash FROM motions WHERE superseded_by IS NULL "
                    "AND origin = 'file' AND source_path IS NOT NULL").fetchall()},
            }
        return self._caches

    def _next_ids(self, sequence: str, n: int) -> list[int]:
        return self._next_id_blocks({sequence: n})[sequence]

    def _next_id_blocks(self, counts: dict[str, int]) -> dict[str, list[int]]:
        """``n`` new ids from each sequence, in one statement (a statement costs ~1 ms)."""
        out: dict[str, list[int]] = {seq: [] for seq in counts}
        wanted = [(seq, n) for seq, n in counts.items() if n > 0]
        if not wanted:
            return out
        sql = " UNION ALL ".join(f"SELECT {k} AS k, nextval('{seq}') AS v FROM range(?)"
                                 for k, (seq, _) in enumerate(wanted))
        for k, v in self.con.execute(sql, [n for _, n in wanted]).fetchall():
            out[wanted[k][0]].append(int(v))
        return out

    def commit_batch(self, batch: Sequence[PreparedMotion]) -> list[int]:
        """Store prepared motions atomically (all or none); returns their motion ids."""
        from ._writer import commit_batch

        self._require_writer()
        try:
            return commit_batch(self, batch)
        finally:
            self.bump_generation()

    def add_structures(self, param_set_id: int, items: Sequence[tuple[int, MotionStructure]]) -> None:
        """Store re-analysed structures of existing motions, atomically (``analyze``)."""
        from ._writer import _insert, _list_array, _strings_columns

        self._require_writer()
        if not items:
            return
        self.bump_generation()
        caches = self._load_caches()
        mids = [int(m) for m, _ in items]
        name_ids: dict[int, list[int]] = {}
        for mid, idx, nid in self.con.execute(
                f"SELECT motion_id, idx, name_id FROM channels WHERE motion_id IN "
                f"({', '.join('?' * len(mids))}) ORDER BY motion_id, idx", mids).fetchall():
            name_ids.setdefault(mid, []).append(nid)
        new_str = sorted({cs.string for _, s in items for cs in s.channels} - set(caches["string"]))
        str_ids = dict(zip(new_str, self._next_ids("strings_id_seq", len(new_str))))
        cols: dict[str, list[Any]] = {k: [] for k in ("param_set_id", "motion_id", "channel_idx",
                                                     "name_id", "string_id")}
        bf, bt, bv = [], [], []
        for mid, structure in items:
            nids = name_ids.get(int(mid), [])
            if len(nids) != len(structure.channels):
                raise SchemaError(f"motion {mid}: {len(structure.channels)} structures for "
                                  f"{len(nids)} channels")
            for idx, (nid, cs) in enumerate(zip(nids, structure.channels)):
                for k, v in zip(cols, (param_set_id, int(mid), idx, nid,
                                       caches["string"].get(cs.string) or str_ids[cs.string])):
                    cols[k].append(v)
                bf.append(np.asarray(cs.boundary_frames, dtype=np.int64))
                bt.append(np.asarray(cs.boundary_times, dtype=np.float64))
                bv.append(np.asarray(cs.boundary_values, dtype=np.float64))
        self.con.execute("BEGIN TRANSACTION")
        try:
            _insert(self.con, "strings", _strings_columns(new_str, str_ids))
            _insert(self.con, "structures", {
                "param_set_id": pa.array(cols["param_set_id"], pa.int32()),
                "motion_id": pa.array(cols["motion_id"], pa.int64()),
                "channel_idx": pa.array(cols["channel_idx"], pa.int32()),
                "name_id": pa.array(cols["name_id"], pa.int32()),
                "string_id": pa.array(cols["string_id"], pa.int64()),
                "boundary_frames": _list_array(bf, pa.int64()),
                "boundary_times": _list_array(bt, pa.float64()),
                "boundary_values": _list_array(bv, pa.float64()),
            })
            self.con.execute("COMMIT")
        except BaseException:
            self.con.execute("ROLLBACK")
            raise
        finally:
            self.bump_generation()
        caches["string"].update(str_ids)

    def export(self, ref: str | int, out: str | Path) -> Path:
        """Write a stored motion to ``out`` (.bvh needs a skeleton; .csv/.parquet any)."""
        from .. import formats

        motion = self.load_motion(ref)
        out = Path(out)
        ext = out.suffix.lower()
        if ext == ".bvh" and motion.skeleton is None:
            raise MotionLibError(f"motion {ref} has no skeleton; export it as .csv or .parquet")
        if ext not in (".bvh", ".csv", ".parquet"):
            raise MotionLibError(f"cannot export to {out.name}: use .bvh, .csv or .parquet")
        formats.save(motion, out)
        return out
