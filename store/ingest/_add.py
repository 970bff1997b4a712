"""Storing one motion or one derived variant outside a bulk ingest.

Both go through the same preparation as an ingested file (:func:`prepare_motion`:
SMSR under the library's current parameter set, effectors, catalog rows) and one
:meth:`~store.library.Catalog.commit_batch`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from retarget import Motion

from ..library import Catalog
from ._ingest import prepare_motion

if TYPE_CHECKING:
    from analysis import MotionStructure


def add_motion(lib: Catalog, motion: Motion, *, structure: MotionStructure | None = None,
               metadata: dict[str, Any] | None = None, origin: str = "file",
               content_hash: str | None = None, file_size: int | None = None,
               notes: Sequence[str] = ()) -> int:
    """Store one motion (analysed under the current parameter set unless given)."""
    pid, params, pos_m = lib.param_set()
    prepared = prepare_motion(motion, params=params, param_set_id=pid, eps_dx_position_m=pos_m,
                              structure=structure, metadata=metadata, origin=origin,
                              content_hash=content_hash, file_size=file_size, notes=notes)
    return lib.commit_batch([prepared])[0]


def add_variant(lib: Catalog, source: str | int, motion: Motion, kind: str, target: Any,
                params: Any, report: Any) -> int:
    """Store a motion derived from ``source`` (MoM) with its frames; returns its motion id.

    The variant is analysed under the current parameter set and gets effectors like
    any motion, so it can be searched and exported.  Its converted joints are analysed
    with its **source's** stored reference, not its own mean posture (docs/store.md,
    "Which angles the strings are of"), so a variant keeps its source's strings where
    MoM or ``vary`` kept them; the row it gets names the motion whose mean posture that
    is.  A source stored before the rule (no reference) gives a variant analysed like
    it, in the file's channels, and no reference either, until ``analyze``.
    """
    from ..library._angles import no_joints, reference_of, stored_angles

    src = lib.resolve(source)
    angles = stored_angles(lib, src)
    of = (reference_of(lib, src) or src) if angles is not None else None
    pid, sparams, pos_m = lib.param_set()
    src_row = lib.con.execute("SELECT subject, trial, description, category FROM motions "
                              "WHERE id = ?", [src]).fetchone()
    metadata = dict(zip(("subject", "trial", "description", "category"), src_row))
    # A variant gets its own human-usable name (``02_06+retarget1``) so that the
    # source's stem stays unambiguous as an ID.
    src_name = lib.con.execute("SELECT name FROM motions WHERE id = ?", [src]).fetchone()[0]
    n_prev = lib.con.execute("SELECT count(*) FROM variants WHERE source_motion_id = ?",
                             [src]).fetchone()[0]
    motion = replace(motion, name=f"{src_name}+{kind}{int(n_prev) + 1}")
    if angles is None and motion.skeleton is not None:  # the source's strings are the file's
        prepared = prepare_motion(motion, params=sparams, param_set_id=pid, eps_dx_position_m=pos_m,
                                  metadata=metadata, origin="variant", angles=no_joints())
        prepared = replace(prepared, angles=None)
    else:
        prepared = prepare_motion(motion, params=sparams, param_set_id=pid, eps_dx_position_m=pos_m,
                                  metadata=metadata, origin="variant", angles=angles, angles_of=of)
    prepared = replace(prepared, variant={"source_motion_id": src, "kind": str(kind),
                                          "target": target, "params": params, "report": report})
    return lib.commit_batch([prepared])[0]

