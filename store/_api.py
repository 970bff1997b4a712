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
        doc.update({k: v for k, v in info.items() if k not in doc})
        return doc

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
