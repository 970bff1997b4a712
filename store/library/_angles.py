"""The stored angle references (table ``angle_references``, migration 0007).

One representation per joint (docs/store.md, "Which angles the strings are of"): a motion
analysed under the rule has one row, saying which joints' strings are reference-relative
and about which reference (:class:`retarget.modification.AngleReference`).  A motion
without a row was stored before the rule: every string is of the file's channels until
``motionlib analyze`` re-analyses it.

The readers take anything with a DuckDB ``con`` holding the table (a
:class:`~store.library.Catalog`, or validation's in-memory group view).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import duckdb


def reference_from_json(text: str) -> Any:
    """The :class:`~retarget.modification.AngleReference` of a stored ``reference`` JSON."""
    from retarget.modification._conditioning import AngleReference

    return AngleReference.from_dict(json.loads(text))


def no_joints() -> Any:
    """The reference that converts no joint: every string of the file's channels (a
    motion stored before the rule, or one analysed like it)."""
    from retarget.modification._conditioning import AngleReference

    return AngleReference(rotations={}, axes={}, middle_deg={})


def stored_angles(lib: Any, motion_id: int) -> Any:
    """The motion's stored :class:`~retarget.modification.AngleReference` (no converted
    joint: an empty one), or None when it was stored before the rule."""
    return stored_angles_of(lib, [motion_id]).get(int(motion_id))


def stored_angles_of(lib: Any, motion_ids: Sequence[int]) -> dict[int, Any]:
    """``{motion id: AngleReference}`` of the motions that have a stored reference."""
    ids = sorted({int(m) for m in motion_ids})
    if not ids:
        return {}
    try:
        rows = lib.con.execute("SELECT motion_id, reference FROM angle_references "
                               "WHERE motion_id IN (SELECT unnest(?::BIGINT[]))", [ids]).fetchall()
    except duckdb.CatalogException:  # a view without the table: nothing stored
        return {}
    return {int(m): reference_from_json(text) for m, text in rows}


def converted_anywhere(lib: Any) -> set[str]:
    """The joints some motion's stored reference converts (their strings are
    reference-relative there)."""
    try:
        rows = lib.con.execute("SELECT DISTINCT unnest(json_keys(reference, '$.joints')) FROM angle_references "
                               "WHERE n_joints > 0").fetchall()
    except duckdb.CatalogException:
        return set()
    return {r[0] for r in rows}


def file_channels_only(lib: Any, names: Sequence[str]) -> list[str]:
    """Those of ``names`` whose stored strings are of the file's channels in every motion:
    a joint some stored reference converts has reference-relative strings there, which
    strings computed from the file's values (blend's pre-selection) cannot be compared with."""
    conv = converted_anywhere(lib)
    return [n for n in names if n.rsplit(".", 1)[0] not in conv]


def reference_of(lib: Any, motion_id: int) -> int | None:
    """The motion whose mean posture the stored reference is (None: the motion's own,
    or no stored reference)."""
    row = lib.con.execute("SELECT reference_of FROM angle_references WHERE motion_id = ?",
                          [int(motion_id)]).fetchone()
    return None if row is None or row[0] is None else int(row[0])


def store_angles(con: Any, rows: Sequence[tuple[int, int | None, Any]]) -> None:
    """Insert ``(motion id, reference_of, AngleReference)`` rows (replacing a motion's
    row; inside the caller's transaction)."""
    if not rows:
        return
    con.executemany("DELETE FROM angle_references WHERE motion_id = ?", [[int(r[0])] for r in rows])
    con.executemany("INSERT INTO angle_references (motion_id, reference_of, n_joints, reference) "
                    "VALUES (?, ?, ?, ?)",
                    [[int(m), None if of is None else int(of), len(a.joints), json.dumps(a.as_dict())]
                     for m, of, a in rows])


def fill_angle_references(lib: Any) -> int:
    """Store the reference of every motion with a skeleton that has none (stored before
    the rule, migration 0007); returns how many rows were added.

    A file's reference is by the rule from its own mean posture
    (:func:`retarget.modification.angle_reference`); a variant's is its source's (ids
    are in creation order, so a source is filled before its variants), or, when the
    source has none (damaged), its own.  Motions marked damaged are left out.  Called by
    ``analyze`` before it re-analyses the library, so that every motion's strings are
    then of the one representation per joint.
    """
    from retarget.modification._conditioning import angle_reference

    todo = lib.con.execute(
        "SELECT m.id, v.source_motion_id FROM motions m LEFT JOIN variants v ON v.motion_id = m.id "
        "WHERE m.skeleton_id IS NOT NULL "
        "AND m.id NOT IN (SELECT motion_id FROM angle_references) "
        "AND m.id NOT IN (SELECT motion_id FROM damaged_motions) ORDER BY m.id").fetchall()
    done: dict[int, tuple[int | None, Any]] = {}
    for mid, src in todo:
        got = None
        if src is not None:
            got = done.get(int(src))
            if got is None:
                angles = stored_angles(lib, int(src))
                if angles is not None:
                    got = (reference_of(lib, int(src)) or int(src), angles)
            elif got[0] is None:
                got = (int(src), got[1])
        done[int(mid)] = got if got is not None else (None, angle_reference(lib.load_motion(int(mid))))
    if done:
        lib._require_writer()
        lib.con.execute("BEGIN TRANSACTION")
        try:
            store_angles(lib.con, [(m, of, a) for m, (of, a) in done.items()])
            lib.con.execute("COMMIT")
        except BaseException:
            lib.con.execute("ROLLBACK")
            raise
        lib.bump_generation()
    return len(done)
