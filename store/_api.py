"""``store.Library``: the one door to an open motion library.

:class:`Library` is the storage layer (:class:`store.library.Catalog`: open, lock,
migrate, read and write the catalog and frames) plus the operations of the packages
above it, so that a Python user, the CLI and the web server all hold one object.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from retarget import Motion

from .ingest import add_motion, add_variant, structure_report
from .library import Catalog

if TYPE_CHECKING:
    from analysis import MotionStructure


def angle_parameterisation(motion: Motion) -> dict[str, Any]:
    """Which angles SMSR strings and MoM work on for this motion (see docs/mom.md).

    SMSR (and so search) always analyses the file's channels: what is exported, what
    a user reads.  MoM, IK, ROM and balance work on angles relative to the motion's
    mean posture for joints whose Euler channels sit near gimbal lock.
    """
    from retarget._conditioning import MIDDLE_DEG, ill_conditioned

    joints = list(ill_conditioned(motion))
    return {"smsr": "file channels",
            "mom": "relative to the motion's mean posture of each converted joint" if joints else "file channels",
            "converted_joints": joints,
            "rule": f"a joint is converted when the median |middle Euler angle| exceeds {MIDDLE_DEG:g} deg"}


class Library(Catalog):
    """An open motion library; use :meth:`open` and close it (or use ``with``).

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

    def show(self, ref: str | int, param_set: int | None = None) -> dict[str, Any]:
        """The ``show --json`` document: ``structure --json``'s shape plus the metadata."""
        info = self.motion_info(ref)
        motion = self.load_motion(info["id"])
        pid = self.param_set(param_set)[0]
        doc = structure_report(motion, self.structure(info["id"], pid),
                               file=info["source_path"] or info["name"])
        doc["params"]["eps_dx_position_m"] = self.param_set(pid)[2]
        doc["param_set"] = pid
        if motion.skeleton is not None:
            doc["angles"] = angle_parameterisation(motion)
        doc.update({k: v for k, v in info.items() if k not in doc})
        return doc

    def skeleton(self, ref: str | int) -> dict[str, Any]:
        """The ``skeleton --json`` document of a motion's skeleton: the landmark mapping in
        force (rules, completed or overridden by the stored body map) and how each
        landmark was found, the landmarks missing with their candidate joints, warnings
        (topology, mirrored left/right) and the angles MoM works on (docs/body.md)."""
        from analysis import NotFound
        from retarget import LANDMARKS, resolve_body

        info = self.motion_info(ref)
        motion = self.load_motion(info["id"])
        sk = motion.skeleton
        if sk is None:
            raise NotFound(f"motion {ref} has no skeleton (a joint-angle table)")
        # left/right on the first frame: a recorded posture is upright (see ingest)
        body = resolve_body(sk, geometry=True, posture=motion.values[0])
        return {
            "id": info["id"], "name": info["name"], "skeleton_id": info["skeleton_id"],
            "root": sk.root.name, "n_joints": len(sk.joints), "body_map": dict(sk.body_map),
            "landmarks": {k: {"joint": body.nodes[k], "how": body.how[k]} for k in LANDMARKS
                          if k in body.nodes},
            "missing": {k: list(body.candidates.get(k, ())) for k in LANDMARKS if k not in body.nodes},
            "weak": list(body.weak), "warnings": list(body.warnings),
            "angles": angle_parameterisation(motion),
        }

    def add_motion(self, motion: Motion, *, structure: MotionStructure | None = None,
                   metadata: dict[str, Any] | None = None, origin: str = "file",
                   content_hash: str | None = None, file_size: int | None = None,
                   notes: Sequence[str] = ()) -> int:
        """Store one motion (analysed under the current parameter set unless given)."""
        return add_motion(self, motion, structure=structure, metadata=metadata, origin=origin,
                          content_hash=content_hash, file_size=file_size, notes=notes)

    def add_variant(self, source: str | int, motion: Motion, kind: str, target: Any,
                    params: Any, report: Any) -> int:
        """Store a motion derived from ``source`` (MoM) with its frames; returns its motion id.

        The variant is analysed under the current parameter set and gets effectors like
        any motion, so it can be searched and exported.
        """
        return add_variant(self, source, motion, kind, target, params, report)
