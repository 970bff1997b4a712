"""Before MoM: a sample motion carried over onto a new body (SPEC section 5).

:func:`transfer` gives the motion MoM then adapts as in SPEC section 3:

* the joint angles carry over unchanged;
* the root translation scales by the leg-length (hip-height) ratio of the new body to the
  sample's (:attr:`retarget.body.NewBody.hip_ratio`), so strides and the pelvis height
  follow the legs;
* then the root is shifted so that the support foot stays where it was: in support mode
  the support joint MoM will fix (the foot that moves least) on every frame, in a final
  stance window the window's foot from the window's first frame on (the frames before
  it shifted as that frame), in fixed-root mode the stillest foot at frame 0 (a
  constant shift).  A held foot follows its recorded path with its small movement
  about the anchor frame (under 2 cm, SPEC section 3) scaled by the hip ratio, so that
  a uniformly scaled body is only shifted (scale invariance) and the foot stays within
  ``|1 - ratio| x 2 cm`` of where it was.  The support foot is chosen on the sample by
  MoM's own rule (:func:`._setup.kinematic_base`);
* MoM's length tunables (support radius, balance margin and slack, contact thresholds)
  scale with the body (``MoMSettings.length_scale = hip_ratio``), so that a uniformly
  scaled body with a scaled target gives the sample's joint angles (scale invariance).

Balance then uses the new body's segments: ``body_model(skeleton)`` of the new offsets,
with the same Dempster fractions.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ..body._balance import BalanceModel
from ..body._newbody import NewBody
from ..kinematics._fk import forward_kinematics
from ..kinematics._model import POSITION, Joint, Motion, Skeleton
from ._setup import DEFAULT_SETTINGS, MoMSettings, Request, kinematic_base


def _support_anchor(motion: Motion, support: str, mode: str,
                    settings: MoMSettings) -> tuple[str, int, str, bool]:
    """The joint and frame the new body's support foot is aligned at, why, and whether
    MoM will hold it from that frame on (support and stance-window modes)."""
    pose = forward_kinematics(motion.skeleton, motion.values)
    balance = BalanceModel(motion)
    base = kinematic_base(motion, pose, balance, Request(support=support, mode=mode, settings=settings), None)
    if base.window is not None:
        return (base.window.joint, int(base.window.start),
                "the final stance window's foot, from the window's first frame on", True)
    if base.support is not None:
        return motion.skeleton.joints[base.support].name, 0, "the support joint, on every frame", True
    feet = balance.feet()
    joints = [balance.foot_joint(f) for f in feet.values()]

    def moved(name: str) -> float:
        p = pose.position(name)
        return float(np.linalg.norm(p - p[0], axis=1).max())
    return min(joints, key=moved), 0, "the stillest foot at frame 0 (fixed-root mode)", False


def transfer(motion: Motion, body: NewBody, *, support: str = "auto", mode: str = "support",
             settings: MoMSettings = DEFAULT_SETTINGS) -> tuple[Motion, MoMSettings, dict[str, Any]]:
    """The sample motion on the new body, the MoM settings for it, and the transfer's report.

    Parameters
    ----------
    motion : Motion
        The sample (skeleton, ``unit_m``, ``up_axis``).
    body : NewBody
        From :func:`retarget.body.new_body` on this sample.
    support, mode : str
        As for :func:`retarget.mom` (which foot is kept where it was).
    settings : MoMSettings
        MoM's settings; the returned ones have ``length_scale = body.hip_ratio``.

    Returns
    -------
    motion : Motion
        New skeleton, same channels and angles, root translation scaled and shifted.
    settings : MoMSettings
    report : dict
        ``hip_ratio``, ``aligned_joint``, ``aligned_frame``, ``aligned``, ``shift_m``,
        ``support_offset_max_m`` (largest distance of the aligned joint from its recorded
        position over the frames it supports).
    """
    joint, frame, why, held = _support_anchor(motion, support, mode, settings)
    sk = body.skeleton
    r = body.hip_ratio
    values = motion.values.copy()
    pos_cols = [i for i, c in enumerate(motion.channels) if c.kind == POSITION and c.joint == sk.root.name]
    values[:, pos_cols] *= r
    before = forward_kinematics(motion.skeleton, motion.values).position(joint)
    after = forward_kinematics(sk, values).position(joint)
    # where the support joint goes: its recorded path, its movement about the anchor frame
    # scaled with the body (so a uniformly scaled body is only shifted: scale invariance)
    shift = np.repeat((before[frame] - after[frame])[None, :], motion.n_frames, axis=0)
    if held:
        wanted = before[frame] + r * (before[frame:] - before[frame])
        shift[frame:] = wanted - after[frame:]
    # the shift moves the root: its position channels, or its offset where it has none
    root = sk.root
    offset = root.offset.copy()
    for axis in range(3):
        col = [i for i in pos_cols if motion.channels[i].axis == "XYZ"[axis]]
        if col:
            values[:, col[0]] += shift[:, axis]
        else:
            offset[axis] += shift[frame, axis]
    if not np.array_equal(offset, root.offset):
        sk = Skeleton((Joint(root.name, -1, offset, root.channels, root.end_site, root.axis), *sk.joints[1:]),
                      body_map=sk.body_map)
    out = replace(motion, skeleton=sk, values=values,
                  meta={**motion.meta, "body": body.request.label()})
    moved = forward_kinematics(sk, values).position(joint)
    unit = float(motion.unit_m)
    report = {"hip_ratio": r, "aligned_joint": joint, "aligned_frame": int(motion.first_frame + frame),
              "aligned": why, "shift_m": (shift[frame] * unit).tolist(),
              "support_offset_max_m": float(np.linalg.norm(moved[frame:] - before[frame:], axis=1).max() * unit)}
    return out, replace(settings, length_scale=settings.length_scale * body.hip_ratio), report
