"""Skeleton kinematics, body model and the motion modification (MoM) algorithm."""

from ._balance import out_of_balance
from ._body import (
    LANDMARKS,
    BodyMap,
    BodyModel,
    Foot,
    Segment,
    body_model,
    center_of_mass,
    find_effector,
    find_feet,
    resolve_body,
    with_body_map,
)
from ._fk import END_SITE_SUFFIX, Pose, effector_jacobian, forward_kinematics, matrix_from_euler
from ._ik import IKResult, chain_channels, interpolate_postures, solve_ik
from ._model import AXES, BVH_CHANNELS, KINDS, POSITION, ROTATION, Channel, Joint, Motion, Skeleton
from ._rom import ROM_TABLE, RomLimits, read_rom_file, rom_limits
from ._support import BaseOfSupport, base_of_support
from ._taskframe import TaskFrame, final_effector_task_m, frame_nodes, task_frame
from ._units import UNITS, guess_unit_m, guess_up_axis, with_units

__all__ = [
    "AXES",
    "BVH_CHANNELS",
    "DEFAULT_SETTINGS",
    "END_SITE_SUFFIX",
    "KINDS",
    "LANDMARKS",
    "POSITION",
    "ROM_TABLE",
    "ROTATION",
    "UNITS",
    "BaseOfSupport",
    "BodyMap",
    "BodyModel",
    "Channel",
    "Foot",
    "IKResult",
    "Joint",
    "MoMResult",
    "MoMSettings",
    "Motion",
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
    "out_of_balance",
    "read_rom_file",
    "resolve_body",
    "rom_limits",
    "solve_ik",
    "task_frame",
    "with_body_map",
    "with_units",
]

#: Imported on first use: MoM's solvers need scipy.optimize (a third of a second to
#: import), which commands that never retarget (ingest, search, ls, show) do not pay.
_LAZY = {"DEFAULT_SETTINGS": "._mom", "MoMResult": "._mom", "MoMSettings": "._mom",
         "mom": "._conditioning"}


def __getattr__(name: str) -> object:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value
