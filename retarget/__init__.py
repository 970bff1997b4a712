"""Skeleton kinematics, body model and the motion modification (MoM) algorithm."""

from ._model import AXES, BVH_CHANNELS, KINDS, POSITION, ROTATION, Channel, Joint, Motion, Skeleton
from ._fk import END_SITE_SUFFIX, Pose, effector_jacobian, euler_to_matrix, forward_kinematics
from ._body import (
    LANDMARKS,
    SCHEME_NAMES,
    BaseOfSupport,
    BodyModel,
    Foot,
    Segment,
    base_of_support,
    body_model,
    center_of_mass,
    find_effector,
    find_feet,
)
from ._units import UNITS, guess_unit_m, guess_up_axis, with_units
from ._taskframe import TaskFrame, final_effector_task_m, task_frame

__all__ = [
    "AXES", "BVH_CHANNELS", "KINDS", "POSITION", "ROTATION",
    "Channel", "Joint", "Motion", "Skeleton",
    "END_SITE_SUFFIX", "Pose", "effector_jacobian", "euler_to_matrix", "forward_kinematics",
    "LANDMARKS", "SCHEME_NAMES", "BaseOfSupport", "BodyModel", "Foot", "Segment",
    "base_of_support", "body_model", "center_of_mass", "find_effector", "find_feet",
    "UNITS", "guess_unit_m", "guess_up_axis", "with_units",
    "TaskFrame", "final_effector_task_m", "task_frame",
]
