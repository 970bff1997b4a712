"""``store.Library``: the one door to an open motion library.

:class:`Library` is the storage layer (:class:`store.library.Catalog`: open, lock,
migrate, read and write the catalog and frames) plus the operations of the packages
above it, so that a Python user, the CLI and the web server all hold one object.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from retarget import Motion

from .ingest import add_motion, add_variant, structure_report
from .library import Catalog

if TYPE_CHECKING:
    from analysis import MotionStructure

    from .integrity import CheckReport, RepairReport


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
        """The ``show --json`` document: ``structure --json``'s shape plus the metadata
        (``damaged``: why the motion's frames are lost, or None)."""
        info = self.motion_info(ref)
        # The document needs the channels and frame counts, not the samples: the frames
        # are not decoded, so a motion marked damaged still shows its catalog entry.  A
        # broadcast zero stands in for the samples.
        n = info["n_frames"]
        motion = self._motion(info["id"], info, np.zeros(n),
                              np.broadcast_to(0.0, (n, info["n_channels"])))
        pid = self.param_set(param_set)[0]
        doc = structure_report(motion, self.structure(info["id"], pid),
                               file=info["source_path"] or info["name"])
        doc["params"]["eps_dx_position_m"] = self.param_set(pid)[2]
        doc["param_set"] = pid
        doc.update({k: v for k, v in info.items() if k not in doc})
        return doc

    def check(self, *, on_progress: Callable[[int, int], None] | None = None) -> CheckReport:
        """Verify the whole library (``motionlib check``, docs/integrity.md).

        ``store.integrity.check(path)`` does the same from a path and also reports a
        catalog that does not open.
        """
        from .integrity import check_open

        return check_open(self, on_progress=on_progress)

    def repair(self, *, on_progress: Callable[[int, int], None] | None = None) -> RepairReport:
        """Restore damaged motions bit for bit from their source files and mark the rest
        damaged (``motionlib repair``, docs/integrity.md)."""
        from .integrity import repair

        return repair(self, on_progress=on_progress)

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
