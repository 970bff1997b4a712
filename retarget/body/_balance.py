"""Static balance for MoM (docs/mom.md, Eq. 4) on top of the project's body model.

The body model (:mod:`retarget.body._segments`: Dempster/de Leva segments; :mod:`retarget.body._support`: base of support
from the feet in contact) is used as it is, for the verification of every output
frame.  The optimiser additionally needs the COM as a differentiable function of
the posture: every segment COM is a fixed combination of joint/End Site positions,
so the whole-body COM is ``w @ positions`` (``BodyModel.com_weights``) and its
Jacobian is the same combination of point Jacobians.

Out of balance (docs/mom.md): a frame whose original COM projection is inside its base of
support and whose output projection is not, or an originally outside frame whose
output lies more than 1 cm further outside.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from analysis import RetargetError

from ..kinematics._fk import Pose
from ..kinematics._model import Motion
from ._landmarks import find_effector, find_feet, floor_axes
from ._segments import body_model, center_of_mass
from ._support import base_of_support


def out_of_balance(margin_in: np.ndarray, margin_out: np.ndarray, slack: float) -> np.ndarray:
    """Frames out of balance (docs/mom.md), shape (F,) bool.

    Parameters
    ----------
    margin_in, margin_out : ndarray, shape (F,)
        Signed distance of the COM projection to the base-of-support boundary (file
        units, positive inside) for the original and the output.
    slack : float
        How much further outside an originally outside frame may go (1 cm, file units).
    """
    margin_in = np.asarray(margin_in, dtype=np.float64)
    margin_out = np.asarray(margin_out, dtype=np.float64)
    lost = (margin_in >= 0) & (margin_out < 0)
    worse = (margin_in < 0) & (margin_out < margin_in - slack)
    return lost | worse


def polygon_half_planes(vertices: np.ndarray) -> np.ndarray:
    """Half planes ``n . p <= d`` of a convex polygon, rows ``(n_0, n_1, d)`` with unit ``n``.

    Parameters
    ----------
    vertices : ndarray, shape (V, 2)
        Hull vertices in order (either orientation).  Fewer than 3 (a point or a
        segment, e.g. one foot seen edge-on) give the two sides of the segment and its
        end caps, so the COM must lie on it.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 2)
    if len(v) == 0:
        return np.zeros((0, 3))
    if len(v) < 3:
        a, b = v[0], v[-1]
        t = b - a
        if np.linalg.norm(t) < 1e-12:
            t = np.array([1.0, 0.0])
        t = t / np.linalg.norm(t)
        nrm = np.array([-t[1], t[0]])
        rows = [(nrm, nrm @ a), (-nrm, -nrm @ a), (t, t @ b), (-t, -t @ a)]
        return np.array([[r[0][0], r[0][1], r[1]] for r in rows])
    area = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
    if area < 0:
        v = v[::-1]
    e = np.roll(v, -1, axis=0) - v
    length = np.linalg.norm(e, axis=1)
    keep = length > 1e-12
    v, e, length = v[keep], e[keep], length[keep]
    n = np.stack([e[:, 1], -e[:, 0]], axis=1) / length[:, None]   # outward for a CCW polygon
    d = np.einsum("ij,ij->i", n, v)
    return np.concatenate([n, d[:, None]], axis=1)


class BalanceModel:
    """COM, base of support and effector/feet lookup for one motion's skeleton."""

    def __init__(self, motion: Motion, body: Any = None, length_scale: float = 1.0) -> None:
        self.motion = motion
        #: body size relative to the one the base of support's contact thresholds (metres)
        #: are meant for: a new body scaled by s judges contact s times as far (SPEC 5)
        self.length_scale = float(length_scale)
        self.skeleton = motion.skeleton
        mass = motion.meta.get("mass_kg") or motion.meta.get("subject_mass_kg")
        if body is None:
            try:
                body = body_model(self.skeleton)
            except Exception as e:
                raise RetargetError(f"{motion.source or motion.name}: no body model for this skeleton ({e})") from e
        self.body = body
        self.mass_kg = mass
        self.up_axis = motion.up_axis or "Y"
        # the body model's floor axes (right-handed with the up axis): its polygons are
        # counter-clockwise in these coordinates
        self.floor_axes = np.array(floor_axes(self.up_axis)[1:], dtype=np.int64)

    # -------------------------------------------------------------- lookup
    def right_hand(self) -> str:
        try:
            return str(find_effector(self.skeleton, "right_hand"))
        except Exception as e:
            raise RetargetError(f"cannot find the right hand of this skeleton ({e}); pass effector",
                                params=("effector",)) from e

    def feet(self) -> dict[str, Any]:
        """``{"left": Foot, "right": Foot}`` (ankle, toe, toe tip, heel node names)."""
        try:
            return dict(find_feet(self.skeleton))
        except Exception as e:
            raise RetargetError(f"cannot find the feet of this skeleton ({e})") from e

    @staticmethod
    def foot_joint(foot: Any) -> str:
        """The joint of a foot that serves as support joint: the toe joint (the task
        frame's origin; the paper fixed the ball of the foot), else the ankle."""
        return foot.toe if foot.toe is not None and not foot.toe.endswith("_EndSite") else foot.ankle

    # -------------------------------------------------------------- balance
    def com(self, pose: Pose) -> np.ndarray:
        return np.asarray(center_of_mass(self.body, pose), dtype=np.float64)

    def base(self, pose: Pose) -> Any:
        """The body model's base of support of ``pose`` (the last few are cached)."""
        cache = self.__dict__.setdefault("_base_cache", [])
        for p, bos in cache:
            if p is pose:
                return bos
        unit = self.motion.unit_m if self.motion.unit_m is None else self.motion.unit_m / self.length_scale
        bos = base_of_support(self.body, pose, self.up_axis, unit_m=unit, fps=self.motion.fps)
        cache.append((pose, bos))
        del cache[:-3]
        return bos

    def margins(self, pose: Pose) -> np.ndarray:
        """Signed COM margin (file units, positive inside) of every frame, shape (F,)."""
        return np.asarray(self.base(pose).margin(self.com(pose)), dtype=np.float64)

    def margins_kept(self, pose_out: Pose, pose_in: Pose, start: int) -> np.ndarray:
        """Margins (F,) of an output whose frames before ``start`` are the recording ``pose_in``'s.

        Those frames are the recording, number for number, so their margins are the
        recording's.  The others are judged on the recording's floor and rest heights
        (:meth:`BaseOfSupport.scene`): the contact rule estimates both from the whole
        motion (a percentile of each point's height, the floor within 1 s), and
        re-estimating them from the output let a changed window move the floor under
        the frames before it, which then counted as out of balance although MoM never
        touched them.
        """
        bos_in = self.base(pose_in)
        bos = base_of_support(self.body, pose_out, self.up_axis, unit_m=self.motion.unit_m,
                              fps=self.motion.fps, **bos_in.scene())
        out = np.asarray(bos.margin(self.com(pose_out)), dtype=np.float64)
        out[:start] = self.margins(pose_in)[:start]
        return out

    def edges(self, pose: Pose, frame: int) -> np.ndarray:
        """Half planes of the base of support at one frame, in floor-axis coordinates."""
        bos = self.base(pose)
        if tuple(bos.axes) != tuple(self.floor_axes):
            raise RetargetError(f"base of support uses floor axes {bos.axes}, expected {tuple(self.floor_axes)}")
        return polygon_half_planes(self.polygon(bos, frame))

    def polygon(self, bos: Any, frame: int) -> np.ndarray:
        """Hull vertices (k, 2) of one frame (``polygons`` builds every frame; one is enough)."""
        ok = bos.edge_ok[frame]
        a, b = bos.edge_a[frame][ok], bos.edge_b[frame][ok]
        if len(a) == 0:
            return bos.points[frame][bos.contact[frame]][:1].copy()
        v = np.unique(np.round(np.concatenate([a, b]), 12), axis=0)
        c = v.mean(axis=0)
        return v[np.argsort(np.arctan2(v[:, 1] - c[1], v[:, 0] - c[0]))]

    def com_weights(self, names: tuple[str, ...]) -> np.ndarray:
        """Weights ``w`` (P,) with ``COM = w @ positions`` (the body model's own)."""
        return np.asarray(self.body.com_weights(tuple(names)), dtype=np.float64)
