"""What the 3D player draws: joint positions, centre of mass and base of support per frame.

The browser does no kinematics: the server runs the library's forward kinematics
(:func:`retarget.forward_kinematics`, the one ingest and MoM use) and sends world
positions in metres in three.js's frame (Y up, right-handed), so the page only draws
lines between parents and children.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from analysis import MotionLibError
from retarget import Motion, base_of_support, body_model, center_of_mass, forward_kinematics

from ._binary import pack

#: File up axis -> the rotation taking file coordinates to three.js's Y-up frame.
_TO_Y_UP = {
    "Y": np.eye(3),
    "Z": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),   # (x, y, z) -> (x, z, -y)
    "X": np.array([[0, -1.0, 0], [1.0, 0, 0], [0, 0, 1.0]]),   # (x, y, z) -> (-y, x, z)
}


def _balance(motion: Motion, pose: Any, to_view: Any) -> tuple[dict[str, np.ndarray], str | None]:
    """COM (F, 3), the feet's contact points (F, P, 3) and their contact flags (F, P).

    The base of support is the convex hull of the points in contact
    (:func:`retarget.base_of_support`); the page draws the hull of a handful of points
    per frame itself, which costs nothing there and spares the server a Python loop
    over frames.  A skeleton the body model cannot map has neither; the reason goes
    to the header.
    """
    try:
        body = body_model(motion.skeleton)
        com = center_of_mass(body, pose)
        bos = base_of_support(body, pose, motion.up_axis, unit_m=motion.unit_m, fps=motion.fps)
    except MotionLibError as e:
        return {}, str(e)
    feet = np.zeros((*bos.points.shape[:2], 3))
    feet[..., list(bos.axes)] = bos.points  # the up coordinate is set to the floor's later
    return {"com": to_view(com), "feet": to_view(feet),
            "contact": bos.contact.astype(np.float32)}, None


def track_answer(motion: Motion, motion_id: int) -> bytes:
    """The player's data for a stored motion (see docs/web.md, "frames and tracks").

    Arrays: ``positions`` (F, N, 3) of every joint and End Site; with a body model also
    ``com`` (F, 3), ``feet`` (F, P, 3): the feet's points projected on the floor, and
    ``contact`` (F, P): 1 where a point is in contact (the base of support is the hull
    of those); all in metres, Y up, the floor (lowest point of the motion) at height 0.
    """
    if motion.skeleton is None:
        raise MotionLibError(f"motion {motion_id} has no skeleton to draw (a channel table)")
    pose = forward_kinematics(motion.skeleton, motion.values)
    rot = _TO_Y_UP.get(motion.up_axis, np.eye(3)) * float(motion.unit_m or 1.0)
    floor = float((pose.positions @ rot.T)[..., 1].min())

    def to_view(p: np.ndarray) -> np.ndarray:
        out = np.asarray(p, dtype=np.float64) @ rot.T
        out[..., 1] -= floor
        return out

    positions = to_view(pose.positions)
    extra, why = _balance(motion, pose, to_view)
    if "feet" in extra:
        extra["feet"][..., 1] = 0.0  # the support polygon lies on the floor
    header = {"id": int(motion_id), "name": motion.name, "fps": float(motion.fps),
              "n_frames": int(motion.n_frames), "joints": list(pose.names),
              "parents": [int(p) for p in pose.parents], "n_joints": int(pose.n_joints),
              "balance": None if why else "com and base of support", "balance_note": why}
    return pack(header, {"times": motion.times, "positions": positions, **extra})
