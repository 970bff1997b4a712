"""Skeleton kinematics, body model and the motion modification (MoM) algorithm."""

from ._model import AXES, BVH_CHANNELS, KINDS, POSITION, ROTATION, Channel, Joint, Motion, Skeleton

__all__ = [
    "AXES", "BVH_CHANNELS", "KINDS", "POSITION", "ROTATION",
    "Channel", "Joint", "Motion", "Skeleton",
]
