"""The kinematic base of MoM: support-joint or fixed-root kinematics with analytic Jacobians.

docs/mom.md takes forward kinematics from a *support joint* that keeps its
recorded world pose in every frame (the paper fixed the left ball-of-foot).  The
root's channels are then not free: they follow from the support foot and the
(modified) leg angles.  This module provides, for one posture,

* world positions of every joint and End Site with the support joint held at its
  recorded pose (a rigid correction ``M`` applied to ordinary FK: the support
  joint's pose under the new angles is moved back onto the recorded one), and
* analytic Jacobians of any of those points with respect to the optimised
  channels.

Why a Jacobian of its own rather than :func:`retarget.effector_jacobian`: with the
tree re-rooted at the support joint a channel on the path root -> support moves
the *rest* of the body (everything outside its subtree) by the opposite rotation,
and MoM needs Jacobians of many points at once (hand, free foot, every mass point
of the COM).  The formula is the usual ``omega x (p - o)``: for a channel of joint
``k`` with world axis ``omega`` (parent frame, ASF axis and the Euler rotations
before it) and joint position ``o``::

    dp/dtheta = +omega x (p - o)   for points in subtree(k), k not on the support path
    dp/dtheta = -omega x (p - o)   for points outside subtree(k), k on the support path

The whole-motion counterpart, :func:`derive_root`, recomputes the root channels
from the support joint for every frame of an output motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from analysis import RetargetError

from ..kinematics._fk import END_SITE_SUFFIX, forward_kinematics, matrix_from_euler
from ..kinematics._model import BVH_CHANNELS, POSITION, Skeleton

_AXIS = {"X": 0, "Y": 1, "Z": 2}
#: a support joint this close to its recorded pose (rotation entries; positions relative
#: to their magnitude) counts as on it: its frame keeps the recorded root channels
DERIVED_SAME_TOL = 1e-12
DEG = np.pi / 180.0


def _ancestors(skeleton: Skeleton) -> np.ndarray:
    """``anc[k, j]``: joint ``k`` is ``j`` or one of its ancestors (J, J) bool."""
    n = len(skeleton.joints)
    anc = np.zeros((n, n), dtype=bool)
    for j in range(n):
        k = j
        while k >= 0:
            anc[k, j] = True
            k = skeleton.joints[k].parent
    return anc


def support_path(skeleton: Skeleton, support: int) -> tuple[int, ...]:
    """Joints from the root's child down to ``support`` (inclusive), root excluded."""
    path = []
    k = support
    while k > 0:
        path.append(k)
        k = skeleton.joints[k].parent
    return tuple(reversed(path))


@dataclass(frozen=True, eq=False)
class KinematicBase:
    """Kinematics of one skeleton for MoM, with the optimised channels fixed.

    Attributes
    ----------
    skeleton : Skeleton
    support : int or None
        Joint index of the support joint (None: fixed-root mode, FK from the root).
    variables : ndarray, shape (n,), int
        Columns of the motion's values that the optimiser changes (rotation channels
        of non-root joints).
    names : tuple of str
        Point names: joints, then End Sites (as :class:`retarget.Pose`).
    """

    skeleton: Skeleton
    support: int | None
    variables: np.ndarray

    def __post_init__(self) -> None:
        sk = self.skeleton
        joints = sk.joints
        var = np.asarray(self.variables, dtype=np.int64)
        object.__setattr__(self, "variables", var)
        owners = []       # per column: (joint, kind, axis letter, position among rotations)
        rot_cols: list[list[tuple[int, str]]] = [[] for _ in joints]
        col = 0
        for j, joint in enumerate(joints):
            for keyword in joint.channels:
                kind, axis = BVH_CHANNELS[keyword]
                if kind == POSITION:
                    owners.append((j, kind, axis, -1))
                else:
                    owners.append((j, kind, axis, len(rot_cols[j])))
                    rot_cols[j].append((col, axis))
                col += 1
        ends = [j for j, jt in enumerate(joints) if jt.end_site is not None]
        names = tuple(jt.name for jt in joints) + tuple(joints[j].name + END_SITE_SUFFIX for j in ends)
        # the joint whose frame carries each point: a joint's origin rides on its parent,
        # an End Site on its joint; -1 = the root's origin (outside every subtree)
        frame = np.array([jt.parent for jt in joints] + ends, dtype=np.int64)
        anc = _ancestors(sk)
        path = set(support_path(sk, self.support)) if self.support is not None else set()
        n_var = len(var)
        sign = np.ones(n_var)
        mask = np.zeros((n_var, len(names)), dtype=bool)
        joint_of = np.zeros(n_var, dtype=np.int64)
        parent_of = np.zeros(n_var, dtype=np.int64)
        a_mats = np.broadcast_to(np.eye(3), (n_var, 3, 3)).copy()
        axis_idx = np.zeros(n_var, dtype=np.int64)
        prefix: dict[str, list[tuple[int, list[int]]]] = {}
        for i, c in enumerate(var):
            if c < 0 or c >= col:
                raise RetargetError(f"variable column {c} is not a channel of the skeleton")
            j, kind, axis, r = owners[c]
            if kind == POSITION or j == 0:
                raise RetargetError(f"channel {sk.channels()[c].name}: MoM optimises only rotation "
                                    "channels of non-root joints")
            inside = np.where(frame >= 0, anc[j, np.maximum(frame, 0)], False)
            if j in path:
                sign[i] = -1.0
                mask[i] = ~inside
            else:
                mask[i] = inside
            joint_of[i] = j
            parent_of[i] = joints[j].parent
            if joints[j].axis is not None:
                a_mats[i] = joints[j].axis
            axis_idx[i] = _AXIS[axis]
            before = rot_cols[j][:r]
            order = "".join(a for _, a in before)
            prefix.setdefault(order, []).append((i, [cc for cc, _ in before]))
        groups = tuple((order, np.array([i for i, _ in items], dtype=np.int64),
                        np.array([cs for _, cs in items], dtype=np.int64).reshape(len(items), len(order)))
                       for order, items in prefix.items())
        # single-posture FK plan: joints grouped by rotation order (one vectorised Euler
        # build per group), then composed parent-first
        by_order: dict[str, tuple[list[int], list[list[int]]]] = {}
        for j, cols in enumerate(rot_cols):
            if cols:
                g = by_order.setdefault("".join(a for _, a in cols), ([], []))
                g[0].append(j)
                g[1].append([c for c, _ in cols])
        fk_groups = tuple((o, np.array(js), np.array(cs)) for o, (js, cs) in by_order.items())
        trans = [(j, _AXIS[axis], c) for c, (j, kind, axis, _) in enumerate(owners) if kind == POSITION]
        # hierarchy levels (joints at depth d and their parents): one stacked product per level
        depth = np.zeros(len(joints), dtype=np.int64)
        for j in range(1, len(joints)):
            depth[j] = depth[joints[j].parent] + 1
        parents_arr = np.array([jt.parent for jt in joints], dtype=np.int64)
        levels = tuple((np.flatnonzero(depth == d), parents_arr[depth == d])
                       for d in range(1, int(depth.max(initial=0)) + 1))
        # the same plan as flat arrays, for the compiled kernels (:mod:`._kinbase_kernel`)
        n_j = len(joints)
        k_rot_cols = np.zeros((n_j, 3), dtype=np.int64)
        k_rot_axes = np.zeros((n_j, 3), dtype=np.int64)
        for j, cols in enumerate(rot_cols):
            for m, (c, axis) in enumerate(cols):
                k_rot_cols[j, m], k_rot_axes[j, m] = c, _AXIS[axis]
        k_trans = np.full((n_j, 3), -1, dtype=np.int64)
        for j, ax, c in trans:
            k_trans[j, ax] = c  # the last channel of an axis wins, as in the numpy path
        k_axis = np.tile(np.eye(3), (n_j, 1, 1))
        for j, jt in enumerate(joints):
            if jt.axis is not None:
                k_axis[j] = jt.axis
        pre_cols = np.zeros((n_var, 3), dtype=np.int64)
        pre_axes = np.zeros((n_var, 3), dtype=np.int64)
        n_pre = np.zeros(n_var, dtype=np.int64)
        for i, c in enumerate(var):
            j, _, _, r = owners[c]
            for m, (cc, axis) in enumerate(rot_cols[j][:r]):
                pre_cols[i, m], pre_axes[i, m] = cc, _AXIS[axis]
            n_pre[i] = r
        kernel_pose = (parents_arr, np.array([jt.offset for jt in joints], dtype=np.float64), k_rot_cols,
                       k_rot_axes, np.array([len(c) for c in rot_cols], dtype=np.int64), k_trans,
                       np.array([jt.axis is not None for jt in joints]), k_axis, np.array(ends, dtype=np.int64),
                       np.array([joints[j].end_site for j in ends], dtype=np.float64).reshape(-1, 3))
        kernel_jac = (joint_of, parent_of, np.ascontiguousarray(a_mats), axis_idx, pre_cols, pre_axes, n_pre)
        fields = {
            "_kernel_pose": kernel_pose, "_kernel_jac": kernel_jac, "_compiled": [],
            "names": names, "_sign": sign, "_mask": mask, "_joint": joint_of,
            "_parent": parent_of, "_amat": a_mats, "_axis": axis_idx, "_groups": groups,
            "n_channels": col, "_fk_groups": fk_groups, "_trans": trans,
            "_parents": parents_arr, "_levels": levels,
            "_offsets": np.array([jt.offset for jt in joints]),
            "_axes_a": [(j, jt.axis) for j, jt in enumerate(joints) if jt.axis is not None],
            "_ends": np.array(ends, dtype=np.int64),
            "_end_offsets": np.array([joints[j].end_site for j in ends]).reshape(-1, 3),
        }
        for key, value in fields.items():
            object.__setattr__(self, key, value)

    # ------------------------------------------------------------------ one posture
    def compiled(self) -> Any:
        """The compiled kernels (:mod:`._kinbase_kernel`) when they reproduce this
        model's numpy path bit for bit, else None.

        Checked once per model on random postures (and support poses): where numba is
        missing, or another BLAS or numpy build rounds a step differently, the numpy
        path serves, so that MoM's results never depend on which path ran."""
        found = self._compiled  # type: ignore[attr-defined]
        if not found:
            checked = _checked_kernels(self) if USE_KERNELS else None
            found[:] = [checked]
        return found[0]

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)  # type: ignore[attr-defined]
        except ValueError:
            raise RetargetError(f"skeleton has no joint or End Site {name!r}") from None

    def pose(self, values: np.ndarray, support_pose: tuple[np.ndarray, np.ndarray] | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """World positions (P, 3) and rotations (P, 3, 3) of one posture (or K of them).

        Parameters
        ----------
        values : ndarray, shape (C,) or (K, C)
            All channel values of the frame(s) (the root's as recorded).
        support_pose : (R (3, 3), p (3,)), optional
            Recorded world orientation and position of the support joint (shapes
            (K, 3, 3) and (K, 3) for K postures); required in support mode.  The
            posture is moved rigidly so that the support joint lands on it.

        Returns
        -------
        pos : ndarray, shape (P, 3) or (K, P, 3)
        rot : ndarray, shape (P, 3, 3) or (K, P, 3, 3)
        """
        v = np.asarray(values, dtype=np.float64)
        single = v.ndim == 1
        v = v.reshape(-1, v.shape[-1])
        if self.support is not None and support_pose is None:
            raise RetargetError("support mode needs the support joint's recorded pose")
        kernels = self.compiled()
        if kernels is not None:
            if self.support is None:
                r_rec, p_rec, sup = np.zeros((0, 3, 3)), np.zeros((0, 3)), -1
            else:
                r_rec = np.ascontiguousarray(np.asarray(support_pose[0], dtype=np.float64).reshape(-1, 3, 3))
                p_rec = np.ascontiguousarray(np.asarray(support_pose[1], dtype=np.float64).reshape(-1, 3))
                sup = int(self.support)
            pos, rot = kernels.posture_pose(np.ascontiguousarray(v), *self._kernel_pose,  # type: ignore[attr-defined]
                                            sup, r_rec, p_rec)
        else:
            pos, rot = self._numpy_pose(v, support_pose)
        return (pos[0], rot[0]) if single else (pos, rot)

    def _numpy_pose(self, v: np.ndarray, support_pose: tuple[np.ndarray, np.ndarray] | None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`pose` of K postures (K, C) in numpy (the formulation the kernels reproduce)."""
        pos, rot = self._forward(v)
        if self.support is not None:
            r_rec = np.asarray(support_pose[0]).reshape(-1, 3, 3)
            p_rec = np.asarray(support_pose[1]).reshape(-1, 3)
            r_m = r_rec @ np.swapaxes(rot[:, self.support], 1, 2)                  # (K, 3, 3)
            t_m = p_rec - np.einsum("kij,kj->ki", r_m, pos[:, self.support])
            pos = np.einsum("kij,kpj->kpi", r_m, pos) + t_m[:, None, :]
            rot = r_m[:, None] @ rot
        return pos, rot

    def _forward(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """FK of K frames (positions (K, P, 3), rotations (K, P, 3, 3)).

        :func:`retarget.forward_kinematics` is built for many frames at once; an
        optimiser evaluates one (or a few) postures per call, where its per-call set-up
        dominates.  This is the same transform chain (``T(p) A R A^T``, ``p`` the offset
        with each position channel *replacing* its coordinate, as
        :func:`retarget.forward_kinematics` reads BVH) for a handful of frames; the tests
        check it against :func:`retarget.forward_kinematics`, also on a skeleton whose
        every joint repeats its OFFSET in position channels (issue 21's studio layout,
        where adding them doubled every bone in MoM's posture model).
        """
        k = v.shape[0]
        nj = len(self._offsets)  # type: ignore[attr-defined]
        local = np.broadcast_to(np.eye(3), (k, nj, 3, 3)).copy()
        for order, js, cols in self._fk_groups:  # type: ignore[attr-defined]
            local[:, js] = matrix_from_euler(v[:, cols], order)
        for j, a in self._axes_a:  # type: ignore[attr-defined]
            local[:, j] = a @ local[:, j] @ a.T
        trans = np.broadcast_to(self._offsets, (k, nj, 3)).copy()  # type: ignore[attr-defined]
        for j, ax, c in self._trans:  # type: ignore[attr-defined]
            trans[:, j, ax] = v[:, c]
        ends = self._ends  # type: ignore[attr-defined]
        pos = np.empty((k, nj + len(ends), 3))
        rot = np.empty((k, nj + len(ends), 3, 3))
        rot[:, 0] = local[:, 0]
        pos[:, 0] = trans[:, 0]
        # level by level: every 3x3 product is the same BLAS call as joint by joint (a
        # stacked matmul multiplies each pair on its own), only fewer numpy calls
        for js, ps in self._levels:  # type: ignore[attr-defined]
            r_p = rot[:, ps]
            rot[:, js] = r_p @ local[:, js]
            pos[:, js] = pos[:, ps] + (r_p @ trans[:, js, :, None])[..., 0]
        if len(ends):
            rot[:, nj:] = rot[:, ends]
            pos[:, nj:] = pos[:, ends] + np.einsum("keij,ej->kei", rot[:, ends], self._end_offsets)  # type: ignore[attr-defined]
        return pos, rot

    def jacobian(self, values: np.ndarray, pos: np.ndarray, rot: np.ndarray,
                 points: np.ndarray) -> np.ndarray:
        """Analytic Jacobian of chosen points w.r.t. the variables.

        Parameters
        ----------
        values : ndarray, shape (C,) or (K, C)
        pos, rot : ndarray, shapes (P, 3) and (P, 3, 3), or with a leading K
            From :meth:`pose` for the same ``values``.
        points : ndarray, shape (k,), int
            Point indices.

        Returns
        -------
        ndarray, shape (k, 3, n) or (K, k, 3, n)
            File units per degree.
        """
        v = np.asarray(values, dtype=np.float64)
        single = v.ndim == 1
        v = v.reshape(-1, v.shape[-1])
        pos = pos.reshape(v.shape[0], -1, 3)
        rot = rot.reshape(v.shape[0], -1, 3, 3)
        kernels = self.compiled()
        if kernels is not None:
            points = np.asarray(points, dtype=np.int64)
            factor = np.ascontiguousarray(self._factor(points))
            j = kernels.posture_jacobian(np.ascontiguousarray(v), np.ascontiguousarray(pos), np.ascontiguousarray(rot),
                                         points, *self._kernel_jac, factor)  # type: ignore[attr-defined]
            j = j.transpose(0, 2, 3, 1)  # the numpy path's layout (downstream sums depend on it)
        else:
            j = self._numpy_jacobian(v, pos, rot, points)
        return j[0] if single else j

    def _factor(self, points: np.ndarray) -> np.ndarray:
        """(n, k): each variable's sign, whether it moves each point, degrees to radians."""
        return (self._sign[:, None] * self._mask[:, points]) * DEG  # type: ignore[attr-defined]

    def _numpy_jacobian(self, v: np.ndarray, pos: np.ndarray, rot: np.ndarray, points: np.ndarray) -> np.ndarray:
        """:meth:`jacobian` of K postures in numpy (the formulation the kernels reproduce)."""
        n = len(self.variables)
        frames = np.empty((v.shape[0], n, 3, 3))
        r_parent = rot[:, self._parent] @ self._amat  # type: ignore[attr-defined]
        for order, idx, cols in self._groups:  # type: ignore[attr-defined]
            if order:
                frames[:, idx] = r_parent[:, idx] @ matrix_from_euler(v[:, cols], order)
            else:
                frames[:, idx] = r_parent[:, idx]
        # column ``axis`` of each channel's frame: its rotation axis in world
        omega = np.swapaxes(frames, 2, 3)[:, np.arange(n), self._axis]  # type: ignore[attr-defined]  # (K, n, 3)
        origin = pos[:, self._joint]  # type: ignore[attr-defined]
        lever = pos[:, points][:, None, :, :] - origin[:, :, None, :]      # (K, n, k, 3)
        j = np.cross(omega[:, :, None, :], lever)                          # (K, n, k, 3)
        j *= self._factor(points)[None, :, :, None]
        return j.transpose(0, 2, 3, 1)


#: Use the compiled posture kernels where they reproduce the numpy path (False: numpy
#: always; the tests and benchmarks compare both).
USE_KERNELS = True
#: Random postures the kernels are checked on, per model.
CHECK_POSTURES = 4


def _checked_kernels(kb: KinematicBase) -> Any:
    """:mod:`._kinbase_kernel` if its pose and Jacobian equal the numpy path's exactly."""
    try:
        from . import _kinbase_kernel as kernels
    except ImportError:  # numba missing: the numpy path
        return None
    rng = np.random.default_rng(20040923)
    v = rng.uniform(-180.0, 180.0, (CHECK_POSTURES, kb.n_channels))  # type: ignore[attr-defined]
    sp = None
    if kb.support is not None:
        sp = (Rotation.random(CHECK_POSTURES, random_state=rng.integers(1 << 31)).as_matrix(),
              rng.uniform(-100.0, 100.0, (CHECK_POSTURES, 3)))
    points = np.arange(len(kb.names))
    want_pos, want_rot = kb._numpy_pose(v, sp)
    want_jac = kb._numpy_jacobian(v, want_pos, want_rot, points)
    kb._compiled[:] = [kernels]  # type: ignore[attr-defined]
    try:
        pos, rot = kb.pose(v, sp)
        jac = kb.jacobian(v, pos, rot, points)
    finally:
        kb._compiled[:] = []  # type: ignore[attr-defined]
    # the same bits and the same memory layout (numpy's sums downstream depend on the strides)
    same = all(a.tobytes() == b.tobytes() and a.strides == b.strides
               for a, b in ((pos, want_pos), (rot, want_rot), (jac, want_jac)))
    return kernels if same else None


# ---------------------------------------------------------------------- whole motion
def _root_layout(skeleton: Skeleton) -> tuple[list[int], list[int], str, list[int]]:
    """Columns and axes of the root's translation and rotation channels."""
    root = skeleton.root
    t_cols, t_axes, order, r_cols = [], [], "", []
    for c, keyword in enumerate(root.channels):
        kind, axis = BVH_CHANNELS[keyword]
        if kind == POSITION:
            t_cols.append(c)
            t_axes.append(_AXIS[axis])
        else:
            order += axis
            r_cols.append(c)
    return t_cols, t_axes, order, r_cols


def can_derive_root(skeleton: Skeleton) -> str | None:
    """None when the root channels can carry any rigid pose, else the reason."""
    t_cols, _, order, _ = _root_layout(skeleton)
    if len(t_cols) != 3 or len(order) != 3 or len(set(order)) != 3:
        return (f"root joint {skeleton.root.name} has channels {skeleton.root.channels}; deriving the "
                "root from a support joint needs 3 translations and 3 distinct rotations")
    return None


def _nearest_euler(rot: np.ndarray, order: str, reference: np.ndarray) -> np.ndarray:
    """Euler angles (F, 3) in degrees of ``rot`` closest to ``reference`` (F, 3).

    Tait-Bryan angles have two solutions, (a, b, c) and (a+180, 180-b, c+180), each
    defined up to multiples of 360; the one nearest the recorded angles keeps the
    derived root channels continuous with the input.
    """
    a = Rotation.from_matrix(rot).as_euler(order.upper(), degrees=True)
    b = np.stack([a[:, 0] + 180.0, 180.0 - a[:, 1], a[:, 2] + 180.0], axis=1)
    best = None
    best_d = None
    for cand in (a, b):
        cand = cand + 360.0 * np.round((reference - cand) / 360.0)
        d = np.sum((cand - reference) ** 2, axis=1)
        if best is None:
            best, best_d = cand, d
        else:
            take = d < best_d
            best = np.where(take[:, None], cand, best)
            best_d = np.where(take, d, best_d)
    return best


def derive_root(skeleton: Skeleton, values: np.ndarray, support: int,
                support_rot: np.ndarray, support_pos: np.ndarray) -> np.ndarray:
    """Root channels that put the support joint back on its recorded pose.

    Parameters
    ----------
    skeleton : Skeleton
    values : ndarray, shape (F, C)
        Output channel values with the root channels still as recorded.
    support : int
        Support joint index.
    support_rot, support_pos : ndarray, shapes (F, 3, 3) and (F, 3)
        Recorded world pose of the support joint.

    Returns
    -------
    ndarray, shape (F, C)
        ``values`` with the root's translation and rotation channels replaced.
    """
    t_cols, t_axes, order, r_cols = _root_layout(skeleton)
    pose = forward_kinematics(skeleton, values)
    rot_s = pose.rotations[:, support]
    pos_s = pose.positions[:, support]
    r_m = support_rot @ np.swapaxes(rot_s, 1, 2)
    t_m = support_pos - np.einsum("fij,fj->fi", r_m, pos_s)
    root_rot = r_m @ pose.rotations[:, 0]
    root_pos = np.einsum("fij,fj->fi", r_m, pose.positions[:, 0]) + t_m
    # frames whose support joint is already on its recorded pose keep their root exactly
    # (re-deriving it would add round-off, which Euler angles near gimbal lock magnify)
    kept = ((np.abs(rot_s - support_rot).max(axis=(1, 2)) <= DERIVED_SAME_TOL)
            & (np.abs(pos_s - support_pos).max(axis=1) <= DERIVED_SAME_TOL * max(1.0, float(np.abs(support_pos).max()))))
    root = skeleton.root
    if root.axis is not None:
        root_rot = root.axis.T @ root_rot @ root.axis
    out = np.array(values, dtype=np.float64, copy=True)
    # a position channel replaces the OFFSET coordinate (retarget.forward_kinematics), so
    # the root's channels are its world position itself, whatever its OFFSET says
    for c, ax in zip(t_cols, t_axes):
        out[:, c] = root_pos[:, ax]
    out[:, r_cols] = _nearest_euler(root_rot, order, values[:, r_cols])
    out[kept] = values[kept]
    return out
