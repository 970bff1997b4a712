"""Skeleton kinematics, the human body on a skeleton, and the motion modification (MoM) algorithm.

The subpackages, bottom up (each imports only those above it in this list):

* :mod:`retarget.kinematics`: the skeleton and motion model, forward kinematics, the
  effector Jacobian;
* :mod:`retarget.body`: landmarks and naming, segments and the centre of mass, the base
  of support and static balance, range of motion, units and up axis, the task frame;
* :mod:`retarget.ik`: the damped-least-squares IK baseline;
* :mod:`retarget.modification`: MoM, one module per step in the paper's order
  (conditioning, setup, kinematic base, stance window, Eq. 6, Eq. 7, verification,
  repairs).

Everything a user needs is re-exported here; ``retarget.mom`` is the algorithm.
"""

from .body import (
    EVENTS,
    LANDMARKS,
    ROM_TABLE,
    UNITS,
    BaseOfSupport,
    BodyMap,
    BodyModel,
    BodyRequest,
    Event,
    Foot,
    NewBody,
    RomLimits,
    Segment,
    TaskFrame,
    base_of_support,
    body_model,
    center_of_mass,
    effector_peak,
    estimate_stature,
    final_effector_task_m,
    find_effector,
    find_feet,
    frame_nodes,
    guess_unit_m,
    guess_up_axis,
    new_body,
    out_of_balance,
    parse_at,
    read_rom_file,
    resolve_body,
    resolve_event,
    rom_limits,
    task_frame,
    with_body_map,
    with_units,
)
from .ik import IKResult, chain_channels, interpolate_postures, solve_ik
from .kinematics import (
    AXES,
    BVH_CHANNELS,
    END_SITE_SUFFIX,
    KINDS,
    POSITION,
    ROTATION,
    Channel,
    Joint,
    Motion,
    Pose,
    Skeleton,
    effector_jacobian,
    forward_kinematics,
    matrix_from_euler,
)

__all__ = [
    "AXES",
    "BVH_CHANNELS",
    "DEFAULT_SETTINGS",
    "END_SITE_SUFFIX",
    "EVENTS",
    "KINDS",
    "LANDMARKS",
    "POSITION",
    "ROM_TABLE",
    "ROTATION",
    "UNITS",
    "BaseOfSupport",
    "BodyMap",
    "BodyModel",
    "BodyRequest",
    "Channel",
    "Event",
    "Foot",
    "IKResult",
    "Joint",
    "MoMResult",
    "MoMSettings",
    "Motion",
    "NewBody",
    "Pose",
    "RomLimits",
    "Segment",
    "Skeleton",
    "TaskFrame",
    "base_of_support",
    "body_model",
    "center_of_mass",
    "chain_channels",
    "effector_jacobian",
    "effector_peak",
    "estimate_stature",
    "final_effector_task_m",
    "find_effector",
    "find_feet",
    "forward_kinematics",
    "frame_nodes",
    "guess_unit_m",
    "guess_up_axis",
    "interpolate_postures",
    "matrix_from_euler",
    "mom",
    "new_body",
    "out_of_balance",
    "parse_at",
    "read_rom_file",
    "resolve_body",
    "resolve_event",
    "rom_limits",
    "solve_ik",
    "task_frame",
    "transfer",
    "with_body_map",
    "with_units",
]

#: Imported on first use: MoM's solvers need scipy.optimize (a third of a second to
#: import), which commands that never retarget (ingest, search, ls, show) do not pay.
_LAZY = ("DEFAULT_SETTINGS", "MoMResult", "MoMSettings", "mom", "transfer")


def __getattr__(name: str) -> object:
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from . import modification

    value = getattr(modification, name)
    globals()[name] = value
    return value
