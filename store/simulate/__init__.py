"""Making new motions from the library: retrieval, simulation, validation, retargeting.

* ``_retrieval``: the effector index (k-d trees over final effector positions) and
  nearest-sample ranking.
* ``_simulate``: :func:`simulate` (rank the library for a target, adapt the first
  feasible candidate with MoM).
* ``_validate``: :func:`validate` (leave-one-out: predict real motions from the others).
* ``_retarget`` / ``_source``: one motion retargeted to a target, and loading a motion
  from a file or a library.
* ``_vary``: GMP variants of a motion (same structure, new duration, magnitude, jitter).

See docs/simulate.md.
"""

from ._retarget import Retargeted, retarget_file, retarget_source, retarget_stored, world_target
from ._retrieval import (
    Candidate,
    EffectorIndex,
    allowed_ids,
    build_index,
    library_fingerprint,
    open_index,
    rank,
    rank_full_scan,
)
from ._simulate import NoFeasibleCandidate, Simulation, simulate, store_simulation
from ._source import Source, load_source, source_from_file, source_from_library
from ._validate import Validation, validate
from ._vary import Variant, Variation, vary_file, vary_motion, vary_source

__all__ = [
    "Candidate",
    "EffectorIndex",
    "NoFeasibleCandidate",
    "Retargeted",
    "Simulation",
    "Source",
    "Validation",
    "Variant",
    "Variation",
    "allowed_ids",
    "build_index",
    "library_fingerprint",
    "load_source",
    "open_index",
    "rank",
    "rank_full_scan",
    "retarget_file",
    "retarget_source",
    "retarget_stored",
    "simulate",
    "source_from_file",
    "source_from_library",
    "store_simulation",
    "validate",
    "vary_file",
    "vary_motion",
    "vary_source",
    "world_target",
]
