"""Running validation rows on every core: the group's snapshot, worker processes, a Dask cluster.

A row of :func:`store.simulate.validate` (hide one motion, simulate it from the others,
compare four predictions) reads from the library only the group's own motions, their
names, the current parameter set, their stored strings (blend + MoM's pre-selection)
and the effector index.  DuckDB lets one process hold a library file (a second cannot
open it, not even read-only, while the first has it open), and a Dask worker on another
machine cannot reach the catalog at all.  So the process that holds the library reads
all of that once into a :class:`GroupView`, and every row, in this process or in a
worker, reads the view instead of the library: the same data and the same code on
every path, so the rows are the same whatever ran them.  The stored strings go into a
small in-memory DuckDB in each process, queried by the same SQL as the library's.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from analysis import NotFound

#: The tables blend + MoM's pre-selection queries (store.simulate._blend), with the
#: columns it reads.
_TABLES = {
    "channel_names": "id BIGINT, name VARCHAR",
    "strings": "id BIGINT, string VARCHAR",
    "structures": "param_set_id BIGINT, motion_id BIGINT, name_id BIGINT, string_id BIGINT",
    # the group's stored references (MoM and the IK baseline read them: docs/store.md)
    "angle_references": "motion_id BIGINT, reference_of BIGINT, n_joints INTEGER, reference VARCHAR",
}


class GroupView:
    """What the rows of one validation read from a library, read once.

    Stands in for the library in a row (``load_motion``, ``ref``, ``refs``,
    ``current_param_set``, ``con``) for the group's motions only; any other motion is a
    :class:`analysis.NotFound`.  Picklable: a worker process or a Dask worker gets one
    copy; the in-memory DuckDB of the stored strings is made on first use, one per
    thread.

    Attributes
    ----------
    index : EffectorIndex
        The library's effector index (the whole of it: a row's ranking is then computed
        on the same index as in the library's process, to the last bit).
    motions : dict
        Motion id -> Motion, every member of the group (arrays read-only).
    read_only : bool
        Always True: a row never writes.
    """

    read_only = True

    def __init__(self, index: Any, motions: dict[int, Any], names: dict[int, str],
                 param_set: tuple[int, Any], tables: dict[str, list[tuple]]) -> None:
        self.index = index
        self.motions = motions
        self.names = names
        self.param_set = param_set
        self.tables = tables
        self._local = threading.local()

    @classmethod
    def from_library(cls, lib: Any, index: Any, motion_ids: Sequence[int]) -> GroupView:
        """Read the group's motions, names and stored strings (current parameter set)."""
        ids = sorted({int(m) for m in motion_ids})
        motions = {}
        for mid in ids:
            m = lib.load_motion(mid)
            # rows share these objects: an in-place change would leak from row to row
            m.values.setflags(write=False)
            m.times.setflags(write=False)
            motions[mid] = m
        names = {r["id"]: r["name"] for r in lib.refs(ids)}
        pid, params = lib.current_param_set()
        rows = lib.con.execute(
            "SELECT s.param_set_id, s.motion_id, s.name_id, s.string_id, cn.name, st.string "
            "FROM structures s JOIN channel_names cn ON cn.id = s.name_id "
            "JOIN strings st ON st.id = s.string_id "
            "WHERE s.param_set_id = ? AND s.motion_id IN (SELECT unnest(?::BIGINT[]))", [pid, ids]).fetchall()
        tables = {"structures": [r[:4] for r in rows],
                  "channel_names": sorted({(r[2], r[4]) for r in rows}),
                  "strings": sorted({(r[3], r[5]) for r in rows}),
                  "angle_references": lib.con.execute(
                      "SELECT motion_id, reference_of, n_joints, reference FROM angle_references "
                      "WHERE motion_id IN (SELECT unnest(?::BIGINT[]))", [ids]).fetchall()}
        return cls(index, motions, names, (pid, params), tables)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        del state["_local"]  # connections stay in their process
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    # ----------------------------------------------------------- the library's read API
    def _id(self, ref: Any) -> int:
        try:
            mid = int(ref)
        except (TypeError, ValueError):
            mid = None
        if mid is None or mid not in self.motions:
            raise NotFound(f"motion {ref!r} is not in the validated group")
        return mid

    def load_motion(self, ref: Any) -> Any:
        return self.motions[self._id(ref)]

    def ref(self, mid: Any) -> dict[str, Any]:
        m = self._id(mid)
        return {"id": m, "name": self.names[m]}

    def refs(self, mids: Sequence[Any]) -> list[dict[str, Any]]:
        return [self.ref(m) for m in mids]

    def current_param_set(self) -> tuple[int, Any]:
        return self.param_set

    @property
    def con(self) -> Any:
        """An in-memory DuckDB with the group's stored strings (this thread's)."""
        con = getattr(self._local, "con", None)
        if con is None:
            import duckdb

            con = duckdb.connect(":memory:")
            for table, columns in _TABLES.items():
                con.execute(f"CREATE TABLE {table} ({columns})")
                if self.tables[table]:
                    marks = ", ".join("?" * len(columns.split(",")))
                    con.executemany(f"INSERT INTO {table} VALUES ({marks})", self.tables[table])
            self._local.con = con
        return con


# --------------------------------------------------------------------------- running rows
#: (view, row function) of this process's validation: set before a local pool forks
#: (the workers inherit it) or, on a Dask worker, per task from its arguments.
_STATE: dict[str, Any] = {}


def _install(view: GroupView, func: Callable) -> None:
    _STATE["view"], _STATE["func"] = view, func


def _local_task(item: tuple[int, Any]) -> tuple[int, dict[str, Any]]:
    i, args = item
    return i, _STATE["func"](_STATE["view"], *args)


def _cluster_task(item: tuple[int, Any], view: GroupView, func: Callable) -> tuple[int, dict[str, Any]]:
    return item[0], func(view, *item[1])


def run_rows(view: GroupView, func: Callable, items: Sequence[tuple], *, jobs: int | None = None,
             cluster: Any = None, on_progress: Callable[[int, int], None] | None = None,
             ) -> list[dict[str, Any]]:
    """``func(view, *item)`` for every item, in item order, on every core or on a cluster.

    Parameters
    ----------
    view : GroupView
    func : callable
        A module-level function (workers import it by name).
    items : sequence of tuple
    jobs : int, optional
        Worker processes (default: every core this process may use; 1: in this process).
    cluster : str or distributed.Client, optional
        ``local:N`` or a scheduler address (:func:`store.ingest._cluster.connect`):
        the rows run on its workers, the view is sent to each once.
    on_progress : callable, optional
        ``(rows done, rows)`` after each row.
    """
    from ..ingest._ingest import _results, default_jobs

    n = len(items)
    out: list[dict[str, Any] | None] = [None] * n
    numbered = list(enumerate(items))
    if cluster is not None:
        results: Iterator = _on_cluster(cluster, view, func, numbered)
    else:
        jobs = default_jobs() if jobs is None else max(1, int(jobs))
        # the first row runs here (warm code for the forked workers), the rest in workers
        results = _results(_local_task, numbered, jobs, _install, (view, func))
    try:
        for done, (i, row) in enumerate(results, start=1):
            out[i] = row
            if on_progress is not None:
                on_progress(done, n)
    finally:
        _STATE.clear()  # the group's motions are not kept past the run
    return out  # type: ignore[return-value]


def _on_cluster(cluster: Any, view: GroupView, func: Callable, numbered: list) -> Iterator[tuple[int, Any]]:
    from ..ingest._cluster import ClusterError, _windowed, connect

    with connect(cluster) as client:
        for _, result, error in _windowed(client, _cluster_task, numbered, (view, func), "motionlib-validate",
                                          broadcast=(0,)):
            if error is not None:
                if isinstance(error, Exception) and not isinstance(error, ClusterError):
                    raise error
                raise ClusterError(f"validation on the cluster failed: {type(error).__name__}: {error}")
            yield result

