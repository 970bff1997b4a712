"""The human body on a skeleton: landmarks, segments and COM, feet and balance, ROM, units, task frame.

* :mod:`._naming` and :mod:`._landmarks`: anatomical landmarks (hips, knees, wrists,
  ...) found in joint names by rules or a body map; the effectors and the feet.
* :mod:`._segments`: body segments with Dempster / de Leva mass and COM fractions, and
  :func:`center_of_mass`.
* :mod:`._support`: the base of support (feet in contact with the floor) per frame.
* :mod:`._balance`: static balance, the COM projection against the base of support
  (SPEC's out-of-balance criterion, and the model MoM constrains).
* :mod:`._rom`: joint range-of-motion limits (the shipped table ``data/rom.csv``).
* :mod:`._units`: units and up axis, read off the body's standing height.
* :mod:`._anthropometry`: stature percentiles by sex (ANSUR II, ``data/stature_percentiles.csv``),
  Drillis & Contini segment-length fractions, a skeleton's stature estimate.
* :mod:`._newbody`: a new body for a sample (``female p5``, a stature, a skeleton file):
  the sample's skeleton with new offsets (SPEC section 5).
* :mod:`._taskframe`: the task frame (origin at the support toe, X forward, Z up) in
  which targets are given.
* :mod:`._events`: the frame at which a reach meets its target (``final``, ``peak``,
  ``frame:N``, ``time:S``).
"""

from ._anthropometry import (
    DRILLIS_CONTINI,
    estimate_stature,
    percentile_for_stature,
    stature_for_percentile,
    stature_table,
)
from ._balance import BalanceModel, out_of_balance
from ._events import EVENTS, Event, effector_extension_peak, effector_peak, parse_at, resolve_event
from ._landmarks import (
    LANDMARKS,
    BodyMap,
    Foot,
    find_effector,
    find_feet,
    landmarks,
    resolve_body,
    with_body_map,
)
from ._newbody import BodyRequest, NewBody, match_skeleton, new_body
from ._rom import ROM_TABLE, RomLimits, read_rom_file, rom_limits
from ._segments import FRACTIONS, BodyModel, Segment, body_model, center_of_mass
from ._support import BaseOfSupport, base_of_support
from ._taskframe import TaskFrame, final_effector_task_m, frame_nodes, task_frame
from ._units import UNITS, guess_unit_m, guess_up_axis, with_units

__all__ = [
    "DRILLIS_CONTINI",
    "EVENTS",
    "FRACTIONS",
    "LANDMARKS",
    "ROM_TABLE",
    "UNITS",
    "BalanceModel",
    "BaseOfSupport",
    "BodyMap",
    "BodyModel",
    "BodyRequest",
    "Event",
    "Foot",
    "NewBody",
    "RomLimits",
    "Segment",
    "TaskFrame",
    "base_of_support",
    "body_model",
    "center_of_mass",
    "effector_extension_peak",
    "effector_peak",
    "estimate_stature",
    "final_effector_task_m",
    "find_effector",
    "find_feet",
    "frame_nodes",
    "guess_unit_m",
    "guess_up_axis",
    "landmarks",
    "match_skeleton",
    "new_body",
    "out_of_balance",
    "parse_at",
    "percentile_for_stature",
    "read_rom_file",
    "resolve_body",
    "resolve_event",
    "rom_limits",
    "stature_for_percentile",
    "stature_table",
    "task_frame",
    "with_body_map",
    "with_units",
]
