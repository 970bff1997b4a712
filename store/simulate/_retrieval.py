"""Nearest-sample retrieval: which stored motion should MoM adapt for a new target?

docs/simulate.md.  Every stored motion has, per end effector, its recorded final
effector position in its own task frame (metres; X forward, Y left, Z up; the
``effectors`` table written at ingest).  A query gives a target ``E`` in the same
frame; the candidates are the motions that match the ``--where`` filter and have the
effector, and each gets a score

    score = distance_term + STRUCT_WEIGHT * structural

    distance_term = |p_final - E| / stature      (stature of the candidate's subject
                                                   from metadata, else the query's
                                                   ``--stature``, else 1 m: the
                                                   distance in plain metres)
    structural    = in [0, 1]: the normalised edit distance to the ``--like`` motion
                    and/or the distance to the pattern terms of ``--where``
                    (store.simulate._simulate.structural_fn); 0 without either

The distances come from a k-d tree (``scipy.spatial.cKDTree``) per effector over the
stored final positions, not from a scan: the tree yields neighbours in increasing
metric distance, and since every other term is non-negative, a candidate at metric
distance ``d`` scores at least ``d / max_stature``.  The search widens ``k`` until the
``top``-th best score found is below that bound for every unseen candidate, so the
ranking is exact (tested against :func:`rank_full_scan`).

Persistence and invalidation: the index is written to ``<lib>/index/effectors.pkl``
with a *fingerprint* of the library: row count, largest id and an XOR of row hashes
of the retrievable motions (current versions of ingested files: id, subject stature)
and of their ``effectors`` rows.  Opening the
index recomputes the fingerprint (one aggregate query) and rebuilds the index when it
differs, so any ingest, re-ingest, deletion or edit of a stored position invalidates
it; a library opened read-only uses a rebuilt index in memory without writing it.
"""

from __future__ import annotations

import json
import os
import pickle
import tempfile
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy

from analysis import NotFound, QueryError

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

#: Weight of the structural term: a completely different structure (edit distance 1)
#: costs as much as missing the target by a quarter of the subject's stature (~43 cm
#: for 1.7 m), so a structurally similar sample wins over a slightly closer unlike one.
STRUCT_WEIGHT = 0.25

#: Effector looked up when the user names none (the paper's right hand).
DEFAULT_EFFECTOR = "right_hand"

INDEX_FILE = "effectors.pkl"
#: 2: rows of effectors at their events (``right_hand@peak``) and the event frames
INDEX_FORMAT = 2

#: The events a target can be given at besides the final frame (``effector_events``).
INDEX_EVENTS = ("peak",)


def event_effector(effector: str, event: str = "final") -> str:
    """The index's name of an effector at an event: ``right_hand``, ``right_hand@peak``."""
    return effector if event == "final" else f"{effector}@{event}"


# --------------------------------------------------------------------------- index

@dataclass(frozen=True, eq=False)
class EffectorIndex:
    """k-d trees over the stored final effector positions, one per effector name.

    Rows are sorted by (effector, motion id), so each effector's rows are one
    contiguous slice with increasing motion ids (filters test membership by binary
    search on the few rows the tree returns, never over the whole slice).

    Attributes
    ----------
    fingerprint : str
        Library fingerprint the index was built from (see module docstring).
    motion_ids : ndarray, shape (n,), int64
        Motion of each row.
    effector_codes : ndarray, shape (n,), int32
        Index into ``effectors`` of each row (non-decreasing).
    effectors : tuple of str
        Effector names (``"right_hand"``).
    joint_codes : ndarray, shape (n,), int32
        Index into ``joint_names`` of each row's joint.
    joint_names : tuple of str
        Joints (``"RightHand"``).
    positions : ndarray, shape (n, 3), float64
        Final effector positions in the task frame, metres.
    statures : ndarray, shape (n,), float64
        Stature of the row's subject in metres, NaN when unknown.
    frames : ndarray, shape (n,), int64
        The frame of each row's event (-1 for the final frame).  Rows of an effector at
        an event (its peak) are an effector of their own, ``right_hand@peak``
        (:func:`event_effector`), with the position there.
    """

    fingerprint: str
    motion_ids: np.ndarray
    effector_codes: np.ndarray
    effectors: tuple[str, ...]
    joint_codes: np.ndarray
    joint_names: tuple[str, ...]
    positions: np.ndarray
    statures: np.ndarray
    frames: np.ndarray | None = None
    _spans: dict[str, tuple[int, int]] = field(default_factory=dict, repr=False)
    _trees: dict[str, cKDTree] = field(default_factory=dict, repr=False)
    _max_stature: dict[str, float] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        n = self.motion_ids.shape[0]
        positions = np.ascontiguousarray(self.positions, dtype=np.float64).reshape(n, 3)
        if not np.all(np.isfinite(positions)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(positions), axis=1))[0])
            raise QueryError(f"effector index: motion {int(self.motion_ids[bad])} has a non-finite "
                             "final effector position")
        object.__setattr__(self, "positions", positions)
        if np.any(np.diff(self.effector_codes) < 0):
            raise QueryError("effector index: rows must be sorted by effector (use build_index)")
        if not self._spans:
            for code, name in enumerate(self.effectors):
                lo, hi = np.searchsorted(self.effector_codes, [code, code + 1])
                self._spans[name] = (int(lo), int(hi))
                known = self.statures[lo:hi][np.isfinite(self.statures[lo:hi])]
                self._max_stature[name] = float(known.max()) if known.size else 0.0
        if not self._trees:
            # imported here: scipy.spatial is 0.4-0.5 s of CPU to import, and commands that
            # never search by target (ingest, ls, search) import this module through store
            from scipy.spatial import cKDTree

            for name, (lo, hi) in self._spans.items():
                self._trees[name] = cKDTree(positions[lo:hi])

    @property
    def size(self) -> int:
        return int(self.motion_ids.shape[0])

    def span(self, effector: str) -> tuple[int, int]:
        """Row slice ``(start, stop)`` of one effector."""
        return self._spans.get(effector, (0, 0))

    def rows_of(self, effector: str) -> np.ndarray:
        """Row indices of one effector, shape (m,)."""
        lo, hi = self.span(effector)
        return np.arange(lo, hi)

    def joint(self, row: int) -> str:
        return self.joint_names[int(self.joint_codes[row])]

    def tree(self, effector: str) -> cKDTree:
        return self._trees[effector]

    def max_stature(self, effector: str) -> float:
        """Largest known stature among the effector's rows (0 when none is known)."""
        return self._max_stature.get(effector, 0.0)

    def resolve_effector(self, name: str | None) -> str:
        """Effector name for a user's ``--effector`` (an effector name or a joint name)."""
        name = name or DEFAULT_EFFECTOR
        if name in self._spans:
            return name
        if name in self.joint_names:
            code = self.joint_names.index(name)
            rows = np.flatnonzero(self.joint_codes == code)
            finals = [r for r in rows if "@" not in self.effectors[int(self.effector_codes[r])]]
            if finals:
                return self.effectors[int(self.effector_codes[finals[0]])]
        known = sorted({e for e in self.effectors if "@" not in e} | set(self.joint_names))
        raise NotFound(f"no stored motion has the effector {name!r}; known: {', '.join(known) or 'none'}")


def _codes(column: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(names, codes)`` of a string column: a numpy/list column or an Arrow array.

    Arrow columns are dictionary-encoded in C++ (np.unique over millions of Python
    strings would dominate the rebuild).
    """
    if hasattr(column, "dictionary_encode"):
        import pyarrow as pa

        enc = column.dictionary_encode()
        if isinstance(enc, pa.ChunkedArray):
            enc = enc.combine_chunks()
        return (np.asarray(enc.dictionary.to_pylist(), dtype=object),
                enc.indices.to_numpy(zero_copy_only=False).astype(np.int64))
    return np.unique(np.asarray(column).astype(str), return_inverse=True)


def build_index(rows: Mapping[str, np.ndarray], fingerprint: str = "") -> EffectorIndex:
    """Build an index from column arrays.

    Parameters
    ----------
    rows : mapping
        ``motion_id`` (n,), ``effector`` (n,) str, ``joint`` (n,) str, ``x_m``, ``y_m``,
        ``z_m`` (n,) metres, optional ``stature_m`` (n,) metres (NaN unknown).
    """
    motion_ids = np.asarray(rows["motion_id"], dtype=np.int64)
    n = motion_ids.shape[0]
    effectors, e_codes = _codes(rows["effector"])
    joints, j_codes = _codes(rows["joint"])
    positions = np.column_stack([np.asarray(rows[c], dtype=np.float64) for c in ("x_m", "y_m", "z_m")])
    statures = np.asarray(rows.get("stature_m", np.full(n, np.nan)), dtype=np.float64)
    frames = np.asarray(rows.get("frame", np.full(n, -1)), dtype=np.int64)
    order = np.lexsort((motion_ids, e_codes))
    return EffectorIndex(
        fingerprint=fingerprint, motion_ids=motion_ids[order], effector_codes=e_codes[order].astype(np.int32),
        effectors=tuple(str(e) for e in effectors), joint_codes=j_codes[order].astype(np.int32),
        joint_names=tuple(str(j) for j in joints), positions=positions.reshape(n, 3)[order],
        statures=statures[order], frames=frames[order],
    )


# --------------------------------------------------------------------------- scoring

@dataclass(frozen=True)
class Candidate:
    """One ranked candidate with every term of its score."""

    motion_id: int
    effector: str
    joint: str
    final_task_m: tuple[float, float, float]
    distance_m: float
    stature_m: float | None
    stature_source: str
    distance_term: float
    structural: float
    structural_weight: float
    score: float
    #: the frame of the event the position is at (None: the final frame)
    event_frame: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "motion_id": self.motion_id, "effector": self.effector, "joint": self.joint,
            "final_task_m": list(self.final_task_m), "event_frame": self.event_frame,
            "distance_m": self.distance_m,
            "stature_m": self.stature_m, "normalised_by": self.stature_source,
            "distance_term": self.distance_term, "structural": self.structural,
            "structural_weight": self.structural_weight, "score": self.score,
        }


StructuralFn = Callable[[np.ndarray], np.ndarray]
_SOURCES = ("metadata", "query --stature", "none (metres)")


def _top(index: EffectorIndex, rows: np.ndarray, d: np.ndarray, stature: float | None,
         structural: StructuralFn | None, weight: float, top: int) -> list[Candidate]:
    """Score rows (vectorised) and materialise the ``top`` best, ties by motion id."""
    st = index.statures[rows]
    known = np.isfinite(st) & (st > 0)
    norm = np.where(known, st, float(stature) if stature else 1.0)
    source = np.where(known, 0, 1 if stature else 2)
    term = d / norm
    if structural is not None:
        struct = np.clip(np.asarray(structural(index.motion_ids[rows]), dtype=np.float64), 0.0, 1.0)
    else:
        struct = np.zeros(rows.size)
    score = term + weight * struct
    if rows.size > 4 * top:
        part = np.argpartition(score, top)[: top + 1]
        # keep every row tied with the cut so the tie-break by id below stays exact
        cut = score[part].max()
        part = np.flatnonzero(score <= cut)
    else:
        part = np.arange(rows.size)
    order = part[np.lexsort((index.motion_ids[rows[part]], score[part]))][:top]
    ename = index.effectors
    frames = index.frames if index.frames is not None else np.full(index.motion_ids.shape, -1)
    return [Candidate(
        motion_id=int(index.motion_ids[rows[i]]), effector=ename[int(index.effector_codes[rows[i]])],
        joint=index.joint(rows[i]), final_task_m=tuple(float(v) for v in index.positions[rows[i]]),
        distance_m=float(d[i]), stature_m=float(norm[i]) if source[i] != 2 else None,
        stature_source=_SOURCES[int(source[i])], distance_term=float(term[i]),
        structural=float(struct[i]), structural_weight=weight, score=float(score[i]),
        event_frame=None if frames[rows[i]] < 0 else int(frames[rows[i]]),
    ) for i in order]


def _check_target(target: Iterable[float]) -> np.ndarray:
    e = np.asarray(target, dtype=np.float64).reshape(-1)
    if e.shape != (3,) or not np.all(np.isfinite(e)):
        raise QueryError(f"target must be 3 finite numbers (metres, task frame), got {target!r}")
    return e


def _sorted_ids(ids: Iterable[int] | np.ndarray | None) -> np.ndarray | None:
    if ids is None:
        return None
    a = np.asarray(ids if isinstance(ids, np.ndarray) else list(ids), dtype=np.int64).reshape(-1)
    # SQL results arrive sorted; checking is O(n), sorting only when needed
    return a if a.size < 2 or np.all(a[1:] > a[:-1]) else np.unique(a)


def _member(ids: np.ndarray, sorted_set: np.ndarray) -> np.ndarray:
    """``ids`` in ``sorted_set`` by binary search, shape of ``ids``."""
    if sorted_set.size == 0:
        return np.zeros(ids.shape, dtype=bool)
    pos = np.minimum(np.searchsorted(sorted_set, ids), sorted_set.size - 1)
    return sorted_set[pos] == ids


def _event_name(index: EffectorIndex, effector: str | None, event: str) -> str:
    name = index.resolve_effector(effector)
    if event == "final":
        return name
    if event not in INDEX_EVENTS:
        raise QueryError(f"retrieval ranks by the final frame or the {', '.join(INDEX_EVENTS)}, "
                         f"not {event!r}", params=("at",))
    key = event_effector(name, event)
    if key not in index.effectors:
        raise NotFound(f"no stored motion has a {event} of the effector {name!r}")
    return key


def rank(index: EffectorIndex, target: Iterable[float], *, effector: str | None = None,
         allowed: np.ndarray | None = None, exclude: Iterable[int] = (), stature: float | None = None,
         structural: StructuralFn | None = None, weight: float = STRUCT_WEIGHT,
         top: int = 5, event: str = "final") -> list[Candidate]:
    """The ``top`` best candidates for a target, by k-d tree search.

    Parameters
    ----------
    index : EffectorIndex
    target : array_like, shape (3,)
        Target in the task frame, metres.
    effector : str, optional
        Effector or joint name; default the right hand.
    allowed : ndarray of int, optional
        Motion ids passing the ``--where`` filter (None: all).
    exclude : iterable of int
        Motion ids never returned (leave-one-out).
    stature : float, optional
        Query subject stature (m), used for candidates without one in metadata.
    structural : callable, optional
        ``motion_ids (m,) -> structural distance (m,)`` in [0, 1].
    top : int
        Number of candidates returned (fewer when fewer exist).
    event : {"final", "peak"}
        Rank by the effector's position at the motion's final frame or at its peak
        (docs/simulate.md, "The target at an event").

    Returns
    -------
    list of Candidate, best first
    """
    e = _check_target(target)
    if top < 1:
        raise QueryError(f"top must be at least 1, got {top}", params=("top",))
    name = _event_name(index, effector, event)
    lo, hi = index.span(name)
    ids = index.motion_ids[lo:hi]
    allow = _sorted_ids(allowed)
    excl = _sorted_ids(exclude)
    if excl is not None and excl.size == 0:
        excl = None
    if allow is not None and allow.size <= max(4 * top, (hi - lo) // 64):
        # a filter that leaves few candidates: score those directly (binary search
        # finds their rows) instead of digging them out of the tree
        pos = np.minimum(np.searchsorted(ids, allow), max(hi - lo - 1, 0))
        local = pos[ids[pos] == allow] if hi > lo else pos[:0]
        if excl is not None:
            local = local[~_member(ids[local], excl)]
        rows = lo + local
        d = np.sqrt(((index.positions[rows] - e) ** 2).sum(axis=1))
        return _top(index, rows, d, stature, structural, weight, top)
    # every unseen candidate lies at metric distance >= the k-th distance d_k and, all
    # other terms being >= 0, scores >= d_k / (largest possible divisor)
    max_norm = max(index.max_stature(name), float(stature) if stature else 1.0)
    tree = index.tree(name)
    m = hi - lo
    k = min(m, max(4 * top, 16))
    while k > 0:
        d, local = tree.query(e, k=k)
        d, local = np.atleast_1d(d), np.atleast_1d(local)
        sel = np.ones(local.size, dtype=bool)
        if allow is not None:
            sel &= _member(ids[local], allow)
        if excl is not None:
            sel &= ~_member(ids[local], excl)
        cands = _top(index, lo + local[sel], d[sel], stature, structural, weight, top)
        if k >= m or (len(cands) >= top and cands[-1].score < d[-1] / max_norm):
            return cands
        k = min(m, k * 4)
    return []


def rank_full_scan(index: EffectorIndex, target: Iterable[float], *, effector: str | None = None,
                   allowed: np.ndarray | None = None, exclude: Iterable[int] = (),
                   stature: float | None = None, structural: StructuralFn | None = None,
                   weight: float = STRUCT_WEIGHT, top: int = 5, event: str = "final") -> list[Candidate]:
    """Reference ranking: score every row with numpy (the benchmark's baseline, the tests' oracle)."""
    e = _check_target(target)
    rows = index.rows_of(_event_name(index, effector, event))
    if allowed is not None:
        rows = rows[np.isin(index.motion_ids[rows], np.asarray(allowed, dtype=np.int64))]
    exclude = list(exclude)
    if exclude:
        rows = rows[~np.isin(index.motion_ids[rows], np.asarray(exclude, dtype=np.int64))]
    d = np.sqrt(((index.positions[rows] - e) ** 2).sum(axis=1))
    return _top(index, rows, d, stature, structural, weight, top)


# --------------------------------------------------------------------------- library side

_STATURE_COLUMNS = ("stature_m", "stature", "height_m")


def _columns(con: Any, table: str) -> set[str]:
    rows = con.execute("SELECT column_name FROM information_schema.columns WHERE table_name = ?",
                       [table]).fetchall()
    return {r[0] for r in rows}


def _stature_sql(con: Any) -> str:
    """SQL expression for the subject's stature in metres, from the motions table."""
    cols = _columns(con, "motions")
    for c in _STATURE_COLUMNS:
        if c in cols:
            return f"TRY_CAST(m.{c} AS DOUBLE)"
    for c in ("extra", "meta", "metadata"):
        if c in cols:
            # metadata is free-form JSON; a stature is taken only when it is a number
            return (f"TRY_CAST(coalesce(json_extract_string(CAST(m.{c} AS JSON), '$.stature_m'), "
                    f"json_extract_string(CAST(m.{c} AS JSON), '$.stature')) AS DOUBLE)")
    return "NULL::DOUBLE"


def _active_sql(con: Any) -> str:
    """SQL condition for retrievable motions: current versions of ingested files with at
    least two frames."""
    cols = _columns(con, "motions")
    cond = []
    if "superseded_by" in cols:
        cond.append("m.superseded_by IS NULL")
    # the memory is of recorded motions: MoM's own outputs (stored as variants) would
    # otherwise answer the next query for the same target with a copy of themselves
    if "origin" in cols:
        cond.append("m.origin = 'file'")
    # a pose (one frame) is a posture, not a motion MoM could adapt to a new target
    if "n_frames" in cols:
        cond.append("m.n_frames > 1")
    # a motion marked damaged (its frames are lost) cannot be handed to MoM
    if con.execute("SELECT count(*) FROM duckdb_tables() WHERE table_name = 'damaged_motions' "
                   "AND database_name = current_database()").fetchall()[0][0]:
        cond.append("m.id NOT IN (SELECT motion_id FROM damaged_motions)")
    return " AND ".join(cond) or "true"


def library_fingerprint(con: Any) -> str:
    """Fingerprint of everything the index depends on (one aggregate query per table)."""
    # only retrievable motions count: storing a variant (every simulate does) must not
    # invalidate the index, superseding a motion must
    m = con.execute(f"SELECT count(*), coalesce(max(m.id), 0), "
                    f"coalesce(bit_xor(hash(m.id, {_stature_sql(con)})), 0) "
                    f"FROM motions m WHERE {_active_sql(con)}").fetchone()
    e = con.execute(
        "SELECT count(*), coalesce(max(e.motion_id), 0), "
        "coalesce(bit_xor(hash(e.motion_id, e.effector, e.joint, e.x_m, e.y_m, e.z_m)), 0) "
        f"FROM effectors e JOIN motions m ON m.id = e.motion_id WHERE {_active_sql(con)}"
    ).fetchone()
    v = con.execute(
        "SELECT count(*), coalesce(max(v.motion_id), 0), "
        "coalesce(bit_xor(hash(v.motion_id, v.effector, v.event, v.frame, v.x_m, v.y_m, v.z_m)), 0) "
        f"FROM effector_events v JOIN motions m ON m.id = v.motion_id WHERE {_active_sql(con)}"
    ).fetchone()
    return json.dumps({"format": INDEX_FORMAT, "effectors": [int(x) for x in e],
                       "events": [int(x) for x in v], "motions": [int(x) for x in m]})


def read_effector_rows(con: Any) -> dict[str, Any]:
    """The ``effectors`` rows of retrievable motions with the subject's stature (Arrow/numpy columns)."""
    stature, active = _stature_sql(con), _active_sql(con)
    table = con.sql(
        f"SELECT e.motion_id, e.effector, e.joint, e.x_m, e.y_m, e.z_m, {stature} AS stature_m, "
        f"-1::BIGINT AS frame FROM effectors e JOIN motions m ON m.id = e.motion_id WHERE {active} "
        f"UNION ALL SELECT v.motion_id, v.effector || '@' || v.event, v.joint, v.x_m, v.y_m, v.z_m, "
        f"{stature} AS stature_m, v.frame FROM effector_events v JOIN motions m ON m.id = v.motion_id "
        f"WHERE {active} ORDER BY 1, 2"
    ).to_arrow_table()
    out: dict[str, Any] = {c: table.column(c).to_numpy(zero_copy_only=False)
                           for c in ("motion_id", "x_m", "y_m", "z_m", "frame")}
    out["effector"] = table.column("effector")
    out["joint"] = table.column("joint")
    # NULL statures become NaN ("unknown")
    out["stature_m"] = table.column("stature_m").cast("double").to_numpy(zero_copy_only=False).astype(np.float64)
    return out


def fill_effector_events(lib: Any) -> int:
    """Write the effector peaks of stored motions that have none (libraries made before
    migration 0006); returns how many motions got them.  ``simulate`` and ``validate`` at
    the peak call it before they open the index.  A read-only library is left alone (its
    ``--at peak`` retrieval sees only the motions that have peaks)."""
    if getattr(lib, "read_only", False):
        return 0
    con = lib.con
    ids = [int(r[0]) for r in con.execute(
        f"SELECT DISTINCT e.motion_id FROM effectors e JOIN motions m ON m.id = e.motion_id "
        f"WHERE {_active_sql(con)} AND e.motion_id NOT IN (SELECT motion_id FROM effector_events) "
        "ORDER BY 1").fetchall()]
    if not ids:
        return 0
    from retarget import task_frame

    from ..ingest._prepare import hand_events

    rows = []
    for mid in ids:
        joints = dict(con.execute("SELECT effector, joint FROM effectors WHERE motion_id = ?", [mid]).fetchall())
        motion = lib.load_motion(mid)
        rows += [(mid, *r) for r in hand_events(motion, joints, task_frame(motion))]
    if rows:
        con.execute("BEGIN TRANSACTION")
        try:
            con.executemany("INSERT INTO effector_events (motion_id, effector, joint, event, frame, time_s, "
                            "x_m, y_m, z_m) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise
    return len(ids)


def index_path(lib_path: str | Path) -> Path:
    """Where a library's index lives: ``<lib>/index/effectors.pkl``."""
    return Path(lib_path) / "index" / INDEX_FILE


def _save(index: EffectorIndex, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": INDEX_FORMAT, "scipy": scipy.__version__, "index": index}
    # write-then-rename so that a killed process never leaves half an index behind
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".effectors-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            pickle.dump(payload, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load(path: Path, fingerprint: str) -> EffectorIndex | None:
    try:
        with open(path, "rb") as f:
            payload = pickle.load(f)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError, TypeError):
        return None
    if not isinstance(payload, dict) or payload.get("format") != INDEX_FORMAT \
            or payload.get("scipy") != scipy.__version__:
        return None
    index = payload.get("index")
    if not isinstance(index, EffectorIndex) or index.fingerprint != fingerprint:
        return None
    return index


def open_index(lib: Any, *, persist: bool | None = None) -> tuple[EffectorIndex, str]:
    """The library's effector index: loaded from disk when current, else rebuilt.

    Parameters
    ----------
    lib : store.Library
        An open library (``lib.con``, ``lib.path``).
    persist : bool, optional
        Write a rebuilt index beside the catalog; default: unless the library is read-only.

    Returns
    -------
    index : EffectorIndex
    how : str
        ``"loaded"``, ``"rebuilt"`` (and saved) or ``"built in memory"``.
    """
    fingerprint = library_fingerprint(lib.con)
    path = index_path(lib.path)
    index = _load(path, fingerprint) if path.exists() else None
    if index is not None:
        return index, "loaded"
    index = build_index(read_effector_rows(lib.con), fingerprint)
    if persist is None:
        persist = not getattr(lib, "read_only", False)
    if persist:
        try:
            _save(index, path)
            return index, "rebuilt"
        except OSError:
            pass  # a read-only directory still gets a correct in-memory index
    return index, "built in memory"


def allowed_ids(lib: Any, where: str | None) -> np.ndarray | None:
    """Motion ids matching a ``--where`` query (None: no filter)."""
    if not where:
        return None
    from ..search import compile_filter

    param_set_id, _ = lib.current_param_set()
    sql_where, params = compile_filter(where, param_set_id)
    rows = lib.con.execute(f"SELECT m.id FROM motions m WHERE {sql_where}", list(params)).fetchall()
    return np.asarray([r[0] for r in rows], dtype=np.int64)
