"""Nearest-sample retrieval: which stored motion should MoM adapt for a new target?

SPEC section 4.  Every stored motion has, per end effector, its recorded final
effector position in its own task frame (metres; X forward, Y left, Z up; the
``effectors`` table written at ingest).  A query gives a target ``E`` in the same
frame; the candidates are the motions that match the ``--where`` filter and have the
effector, and each gets a score

    score = distance_term + STRUCT_WEIGHT * structural

    distance_term = |p_final - E| / stature      (stature of the candidate's subject
                                                   from metadata, else the query's
                                                   ``--stature``, else 1 m: the
                                                   distance in plain metres)
    structural    = normalised edit distance in [0, 1] to the ``--like`` motion
                    (0 when no reference is given)

The distances come from a k-d tree (``scipy.spatial.cKDTree``) per effector over the
stored final positions, not from a scan: the tree yields neighbours in increasing
metric distance, and since every other term is non-negative, a candidate at metric
distance ``d`` scores at least ``d / max_stature``.  The search widens ``k`` until the
``top``-th best score found is below that bound for every unseen candidate, so the
ranking is exact (tested against :func:`rank_full_scan`).

Persistence and invalidation: the index is written to ``<lib>/index/effectors.pkl``
with a *fingerprint* of the library: row count, largest id and an XOR of row hashes
of the ``effectors`` table, and the same over ``motions`` (id, subject stature and
whether the motion is retrievable: current version of an ingested file).  Opening the
index recomputes the fingerprint (one aggregate query) and rebuilds the index when it
differs, so any ingest, re-ingest, deletion or edit of a stored position invalidates
it; a library opened read-only uses a rebuilt index in memory without writing it.
"""

from __future__ import annotations

import json
import os
import pickle
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np
import scipy
from scipy.spatial import cKDTree

from analysis import NotFound, QueryError

#: Weight of the structural term: a completely different structure (edit distance 1)
#: costs as much as missing the target by a quarter of the subject's stature (~43 cm
#: for 1.7 m), so a structurally similar sample wins over a slightly closer unlike one.
STRUCT_WEIGHT = 0.25

#: Effector looked up when the user names none (the paper's right hand).
DEFAULT_EFFECTOR = "right_hand"

INDEX_FILE = "effectors.pkl"
INDEX_FORMAT = 1


# --------------------------------------------------------------------------- index

@dataclass(frozen=True, eq=False)
class EffectorIndex:
    """k-d trees over the stored final effector positions, one per effector name.

    Attributes
    ----------
    fingerprint : str
        Library fingerprint the index was built from (see module docstring).
    motion_ids : ndarray, shape (n,), int64
        Motion of each row.
    effector_codes : ndarray, shape (n,), int32
        Index into ``effectors`` of each row.
    effectors : tuple of str
        Effector names (``"right_hand"``).
    joints : tuple of str
        Joint of each row's effector, per row (``"RightHand"``).
    positions : ndarray, shape (n, 3), float64
        Final effector positions in the task frame, metres.
    statures : ndarray, shape (n,), float64
        Stature of the row's subject in metres, NaN when unknown.
    """

    fingerprint: str
    motion_ids: np.ndarray
    effector_codes: np.ndarray
    effectors: tuple[str, ...]
    joints: tuple[str, ...]
    positions: np.ndarray
    statures: np.ndarray
    _rows: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    _trees: dict[str, cKDTree] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        n = self.motion_ids.shape[0]
        positions = np.asarray(self.positions, dtype=np.float64).reshape(n, 3)
        if not np.all(np.isfinite(positions)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(positions), axis=1))[0])
            raise QueryError(f"effector index: motion {int(self.motion_ids[bad])} has a non-finite "
                             "final effector position")
        object.__setattr__(self, "positions", positions)
        if not self._rows:
            for code, name in enumerate(self.effectors):
                self._rows[name] = np.flatnonzero(self.effector_codes == code)
        if not self._trees:
            for name, rows in self._rows.items():
                self._trees[name] = cKDTree(positions[rows])

    @property
    def size(self) -> int:
        return int(self.motion_ids.shape[0])

    def rows_of(self, effector: str) -> np.ndarray:
        """Row indices of one effector, shape (m,)."""
        return self._rows.get(effector, np.empty(0, dtype=np.int64))

    def tree(self, effector: str) -> cKDTree:
        return self._trees[effector]

    def resolve_effector(self, name: str | None) -> str:
        """Effector name for a user's ``--effector`` (an effector name or a joint name)."""
        name = name or DEFAULT_EFFECTOR
        if name in self._rows:
            return name
        joints = np.asarray(self.joints, dtype=object)
        for effector, rows in self._rows.items():
            if rows.size and np.any(joints[rows] == name):
                return effector
        known = sorted(set(self.effectors) | set(self.joints))
        raise NotFound(f"no stored motion has the effector {name!r}; known: {', '.join(known) or 'none'}")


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
    names = np.asarray(rows["effector"], dtype=object)
    effectors, codes = np.unique(names.astype(str), return_inverse=True) if n else (np.array([]), np.array([]))
    positions = np.column_stack([np.asarray(rows[c], dtype=np.float64) for c in ("x_m", "y_m", "z_m")]) \
        if n else np.empty((0, 3))
    statures = np.asarray(rows.get("stature_m", np.full(n, np.nan)), dtype=np.float64)
    return EffectorIndex(
        fingerprint=fingerprint, motion_ids=motion_ids, effector_codes=codes.astype(np.int32),
        effectors=tuple(str(e) for e in effectors), joints=tuple(str(j) for j in rows["joint"]),
        positions=positions, statures=statures,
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

    def as_dict(self) -> dict[str, Any]:
        return {
            "motion_id": self.motion_id, "effector": self.effector, "joint": self.joint,
            "final_task_m": list(self.final_task_m), "distance_m": self.distance_m,
            "stature_m": self.stature_m, "normalised_by": self.stature_source,
            "distance_term": self.distance_term, "structural": self.structural,
            "structural_weight": self.structural_weight, "score": self.score,
        }


StructuralFn = Callable[[np.ndarray], np.ndarray]


def _normalisers(statures: np.ndarray, stature: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Per-row divisor of the distance and its source code (0 metadata, 1 query, 2 none)."""
    known = np.isfinite(statures) & (statures > 0)
    fallback = float(stature) if stature else 1.0
    norm = np.where(known, statures, fallback)
    source = np.where(known, 0, 1 if stature else 2)
    return norm, source


_SOURCES = ("metadata", "query --stature", "none (metres)")


def _candidates(index: EffectorIndex, rows: np.ndarray, distances: np.ndarray, target: np.ndarray,
                stature: float | None, structural: StructuralFn | None,
                weight: float) -> list[Candidate]:
    norm, source = _normalisers(index.statures[rows], stature)
    term = distances / norm
    struct = structural(index.motion_ids[rows]) if structural is not None else np.zeros(rows.size)
    struct = np.clip(np.asarray(struct, dtype=np.float64), 0.0, 1.0)
    score = term + weight * struct
    out = []
    for i, r in enumerate(rows):
        out.append(Candidate(
            motion_id=int(index.motion_ids[r]), effector=index.effectors[index.effector_codes[r]],
            joint=index.joints[r], final_task_m=tuple(float(v) for v in index.positions[r]),
            distance_m=float(distances[i]),
            stature_m=float(norm[i]) if source[i] != 2 else None, stature_source=_SOURCES[source[i]],
            distance_term=float(term[i]), structural=float(struct[i]), structural_weight=weight,
            score=float(score[i]),
        ))
    return out


def _order(cands: list[Candidate]) -> list[Candidate]:
    # ties broken by motion id so that the ranking is reproducible
    return sorted(cands, key=lambda c: (c.score, c.motion_id))


def _check_target(target: Iterable[float]) -> np.ndarray:
    e = np.asarray(target, dtype=np.float64).reshape(-1)
    if e.shape != (3,) or not np.all(np.isfinite(e)):
        raise QueryError(f"target must be 3 finite numbers (metres, task frame), got {target!r}")
    return e


def rank(index: EffectorIndex, target: Iterable[float], *, effector: str | None = None,
         allowed: np.ndarray | None = None, exclude: Iterable[int] = (), stature: float | None = None,
         structural: StructuralFn | None = None, weight: float = STRUCT_WEIGHT,
         top: int = 5) -> list[Candidate]:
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

    Returns
    -------
    list of Candidate, best first
    """
    e = _check_target(target)
    if top < 1:
        raise QueryError(f"--top must be at least 1, got {top}")
    name = index.resolve_effector(effector)
    group = index.rows_of(name)
    keep = np.ones(group.size, dtype=bool)
    if allowed is not None:
        keep &= np.isin(index.motion_ids[group], np.asarray(allowed, dtype=np.int64))
    exclude = np.asarray(list(exclude), dtype=np.int64)
    if exclude.size:
        keep &= ~np.isin(index.motion_ids[group], exclude)
    n_keep = int(keep.sum())
    if n_keep == 0:
        return []
    norm, _ = _normalisers(index.statures[group], stature)
    max_norm = float(norm[keep].max())
    # A filter that leaves few candidates is cheaper to score directly than to dig
    # them out of the tree one widening at a time.
    if n_keep <= 4 * top or (allowed is not None and n_keep * 64 < group.size):
        rows = group[keep]
        d = np.linalg.norm(index.positions[rows] - e, axis=1)
        return _order(_candidates(index, rows, d, e, stature, structural, weight))[:top]
    tree = index.tree(name)
    k = min(group.size, max(4 * top, 16))
    while True:
        d, local = tree.query(e, k=k)
        d, local = np.atleast_1d(d), np.atleast_1d(local)
        sel = keep[local]
        cands = _order(_candidates(index, group[local[sel]], d[sel], e, stature, structural, weight))
        exhausted = k >= group.size
        # every unseen candidate lies at metric distance >= d[-1] and so scores >= bound
        bound = d[-1] / max_norm
        if exhausted or (len(cands) >= top and cands[top - 1].score <= bound):
            return cands[:top]
        k = min(group.size, k * 4)


def rank_full_scan(index: EffectorIndex, target: Iterable[float], **kw: Any) -> list[Candidate]:
    """Reference ranking: score every row (the benchmark's baseline and the tests' oracle)."""
    e = _check_target(target)
    top = kw.pop("top", 5)
    name = index.resolve_effector(kw.pop("effector", None))
    rows = index.rows_of(name)
    allowed, exclude = kw.pop("allowed", None), list(kw.pop("exclude", ()))
    if allowed is not None:
        rows = rows[np.isin(index.motion_ids[rows], np.asarray(allowed, dtype=np.int64))]
    if exclude:
        rows = rows[~np.isin(index.motion_ids[rows], np.asarray(exclude, dtype=np.int64))]
    d = np.sqrt(((index.positions[rows] - e) ** 2).sum(axis=1))
    return _order(_candidates(index, rows, d, e, kw.pop("stature", None), kw.pop("structural", None),
                              kw.pop("weight", STRUCT_WEIGHT)))[:top]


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
    """SQL condition for retrievable motions: current versions of ingested files."""
    cols = _columns(con, "motions")
    cond = []
    if "superseded_by" in cols:
        cond.append("m.superseded_by IS NULL")
    # the memory is of recorded motions: MoM's own outputs (stored as variants) would
    # otherwise answer the next query for the same target with a copy of themselves
    if "origin" in cols:
        cond.append("m.origin = 'file'")
    return " AND ".join(cond) or "true"


def library_fingerprint(con: Any) -> str:
    """Fingerprint of everything the index depends on (one aggregate query per table)."""
    e = con.execute(
        "SELECT count(*), coalesce(max(motion_id), 0), "
        "coalesce(bit_xor(hash(motion_id, effector, joint, x_m, y_m, z_m)), 0) FROM effectors"
    ).fetchone()
    m = con.execute(f"SELECT count(*), coalesce(max(m.id), 0), "
                    f"coalesce(bit_xor(hash(m.id, {_stature_sql(con)}, {_active_sql(con)})), 0) "
                    "FROM motions m").fetchone()
    return json.dumps({"format": INDEX_FORMAT, "effectors": [int(v) for v in e],
                       "motions": [int(v) for v in m]})


def read_effector_rows(con: Any) -> dict[str, np.ndarray]:
    """The ``effectors`` rows of active motions, joined with the subject's stature."""
    table = con.sql(
        f"SELECT e.motion_id, e.effector, e.joint, e.x_m, e.y_m, e.z_m, {_stature_sql(con)} AS stature_m "
        f"FROM effectors e JOIN motions m ON m.id = e.motion_id WHERE {_active_sql(con)} "
        "ORDER BY e.motion_id, e.effector"
    ).to_arrow_table()
    out = {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names}
    out["stature_m"] = np.asarray([np.nan if v is None else v for v in out["stature_m"]], dtype=np.float64) \
        if out["stature_m"].dtype == object else out["stature_m"].astype(np.float64)
    return out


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
    from store.query import compile_filter  # the search language (issue 5)

    param_set_id, _ = lib.current_param_set()
    sql_where, params = compile_filter(where, param_set_id)
    rows = lib.con.execute(f"SELECT m.id FROM motions m WHERE {sql_where}", list(params)).fetchall()
    return np.asarray([r[0] for r in rows], dtype=np.int64)
