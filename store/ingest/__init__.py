"""Getting motions in: file discovery, metadata, the worker pool, per-file preparation.

* ``_ingest``: :func:`ingest` (walk paths, read the metadata table, parse and analyse
  files in worker processes, commit batches through the one writer) and :func:`analyze`
  (re-analyse a stored library under new SMSR thresholds).
* ``_analyse``: SMSR of one motion (rotation and translation thresholds, T-pose
  skipping) and the ``structure`` report of one file.
* ``_add``: storing one motion or one derived variant outside a bulk ingest.
"""

from ._add import add_motion, add_variant
from ._analyse import (
    analyse_motion,
    channel_eps_dx,
    resolve_skip_frames,
    structure_of_file,
    structure_report,
)
from ._ingest import (
    HAND_ROLES,
    IngestOptions,
    IngestResult,
    PreparedMotion,
    analyze,
    collect_paths,
    default_jobs,
    ingest,
    prepare_file,
    prepare_motion,
    read_metadata,
)

__all__ = [
    "HAND_ROLES",
    "IngestOptions",
    "IngestResult",
    "PreparedMotion",
    "add_motion",
    "add_variant",
    "analyse_motion",
    "analyze",
    "channel_eps_dx",
    "collect_paths",
    "default_jobs",
    "ingest",
    "prepare_file",
    "prepare_motion",
    "read_metadata",
    "resolve_skip_frames",
    "structure_of_file",
    "structure_report",
]
