"""numba kernels of MoM's posture model (:class:`._kinbase.KinematicBase`): pose and Jacobian.

Eq. 6's SLSQP evaluates the posture model thousands of times per retarget on one posture
(or the few watched frames) at a time, where numpy's per-call overhead, not arithmetic,
is the cost (about 100 small array operations per evaluation).  These kernels do the same
computation in one compiled pass **with the same floating-point operations in the same
order**, so that MoM's results stay bit-identical to the numpy formulation:

* elementwise steps as numpy does them (``deg2rad`` as ``x * (pi / 180)``, libm ``sin``
  and ``cos``, each product and sum rounded on its own: numba fuses no multiply-add);
* each 3x3 product as the BLAS call numpy's ``matmul`` makes for it computes it (OpenBLAS
  ``dgemm``: ``fma(a2, b2, fma(a1, b1, a0 * b0))``; ``dgemv`` for a matrix times a vector:
  ``fma(a2, b2, fma(a0, b0, a1 * b1))``), with an explicit fused multiply-add;
* each three-term ``einsum`` contraction as numpy's pairwise loop sums it,
  ``(p0 + p2) + p1``.

The outputs also have the numpy path's memory layout (the Jacobian is a transposed
view): numpy's reductions downstream (the COM's ``einsum``, the constraint products) sum
in an order that depends on the strides, so equal values in another layout would
still change MoM's results.  Those orders belong to the BLAS and numpy builds in use, so
:class:`._kinbase.KinematicBase` checks the kernels against its numpy path, bit for bit,
on every skeleton before it uses them (:func:`retarget.modification._kinbase.KinematicBase.compiled`)
and keeps the numpy path where they differ.  The module is imported lazily (numba costs
~0.3 s to import); ``cache=True`` keeps the compiled code across processes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

_RAD = np.pi / 180.0


@intrinsic
def _fma(typingctx, a, b, c):  # pragma: no cover - compiled
    """``a * b + c`` rounded once (LLVM's ``llvm.fma.f64``)."""
    if not all(isinstance(t, types.Float) for t in (a, b, c)):
        return None
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)
    return sig, codegen


@njit(cache=True, inline="always")
def _mm(a, b, out):  # pragma: no cover - compiled
    """``out = a @ b`` (3x3) as OpenBLAS's dgemm rounds it; ``out`` aliases neither."""
    for i in range(3):
        for j in range(3):
            out[i, j] = _fma(a[i, 2], b[2, j], _fma(a[i, 1], b[1, j], a[i, 0] * b[0, j]))


@njit(cache=True, inline="always")
def _mm_bt(a, b, out):  # pragma: no cover - compiled
    """``out = a @ b.T`` (3x3; numpy passes the transposed operand to dgemm as such)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = _fma(a[i, 2], b[j, 2], _fma(a[i, 1], b[j, 1], a[i, 0] * b[j, 0]))


@njit(cache=True, inline="always")
def _euler(v, f, cols, axes, n, r):  # pragma: no cover - compiled
    """``r = matrix_from_euler(v[f, cols[:n]], axes)`` as :func:`retarget.kinematics._fk.matrix_from_euler`."""
    for a in range(3):
        for b in range(3):
            r[a, b] = 1.0 if a == b else 0.0
    for m in range(n):
        ang = v[f, cols[m]] * _RAD
        c, s = math.cos(ang), math.sin(ang)
        ax = axes[m]
        i, k = (ax + 1) % 3, (ax + 2) % 3
        for a in range(3):
            mi, mk = r[a, i], r[a, k]
            r[a, i] = c * mi + s * mk
            r[a, k] = c * mk - s * mi


@njit(cache=True)
def posture_pose(v, parents, offsets, rot_cols, rot_axes, n_rot, trans_cols, has_axis, axis,
                 end_joint, end_offsets, support, r_rec, p_rec):  # pragma: no cover - compiled
    """World positions (K, P, 3) and rotations (K, P, 3, 3) of K postures
    (:meth:`._kinbase.KinematicBase.pose`; ``support < 0``: fixed root)."""
    k_count = v.shape[0]
    n_j = parents.shape[0]
    n_e = end_joint.shape[0]
    pos = np.empty((k_count, n_j + n_e, 3))
    rot = np.empty((k_count, n_j + n_e, 3, 3))
    local = np.empty((3, 3))
    tmp = np.empty((3, 3))
    t = np.empty(3)
    r_m = np.empty((3, 3))
    t_m = np.empty(3)
    for f in range(k_count):
        for j in range(n_j):
            _euler(v, f, rot_cols[j], rot_axes[j], n_rot[j], local)
            if has_axis[j]:
                _mm(axis[j], local, tmp)
                _mm_bt(tmp, axis[j], local)
            for a in range(3):
                t[a] = offsets[j, a] if trans_cols[j, a] < 0 else v[f, trans_cols[j, a]]
            p = parents[j]
            if p < 0:
                for a in range(3):
                    pos[f, j, a] = t[a]
                    for b in range(3):
                        rot[f, j, a, b] = local[a, b]
            else:
                rp = rot[f, p]
                _mm(rp, local, rot[f, j])
                for a in range(3):
                    pos[f, j, a] = pos[f, p, a] + _fma(rp[a, 2], t[2], _fma(rp[a, 0], t[0], rp[a, 1] * t[1]))
        for e in range(n_e):
            j = end_joint[e]
            for a in range(3):
                pos[f, n_j + e, a] = pos[f, j, a] + ((rot[f, j, a, 0] * end_offsets[e, 0]
                                                      + rot[f, j, a, 2] * end_offsets[e, 2])
                                                     + rot[f, j, a, 1] * end_offsets[e, 1])
                for b in range(3):
                    rot[f, n_j + e, a, b] = rot[f, j, a, b]
        if support >= 0:
            _mm_bt(r_rec[f], rot[f, support], r_m)
            ps = pos[f, support]
            for a in range(3):
                t_m[a] = p_rec[f, a] - ((r_m[a, 0] * ps[0] + r_m[a, 2] * ps[2]) + r_m[a, 1] * ps[1])
            for q in range(n_j + n_e):
                for a in range(3):
                    t[a] = ((r_m[a, 0] * pos[f, q, 0] + r_m[a, 2] * pos[f, q, 2]) + r_m[a, 1] * pos[f, q, 1]) + t_m[a]
                for a in range(3):
                    pos[f, q, a] = t[a]
                _mm(r_m, rot[f, q], tmp)
                for a in range(3):
                    for b in range(3):
                        rot[f, q, a, b] = tmp[a, b]
    return pos, rot


@njit(cache=True)
def posture_jacobian(v, pos, rot, points, joint_of, parent_of, amat, axis_idx, pre_cols, pre_axes, n_pre,
                     factor):  # pragma: no cover - compiled
    """Jacobian of the points ``points`` as (K, n, k, 3) (:meth:`._kinbase.KinematicBase.jacobian`
    returns it transposed to (K, k, 3, n), the numpy path's layout; ``factor`` (n, k): sign x
    mask x degrees-to-radians of each variable and point)."""
    k_count = v.shape[0]
    n = joint_of.shape[0]
    n_p = points.shape[0]
    out = np.empty((k_count, n, n_p, 3))
    r_parent = np.empty((3, 3))
    pre = np.empty((3, 3))
    frame = np.empty((3, 3))
    for f in range(k_count):
        for i in range(n):
            _mm(rot[f, parent_of[i]], amat[i], r_parent)
            if n_pre[i]:
                _euler(v, f, pre_cols[i], pre_axes[i], n_pre[i], pre)
                _mm(r_parent, pre, frame)
            else:
                for a in range(3):
                    for b in range(3):
                        frame[a, b] = r_parent[a, b]
            ax = axis_idx[i]
            o0, o1, o2 = frame[0, ax], frame[1, ax], frame[2, ax]
            org = pos[f, joint_of[i]]
            for q in range(n_p):
                pt = pos[f, points[q]]
                l0, l1, l2 = pt[0] - org[0], pt[1] - org[1], pt[2] - org[2]
                g = factor[i, q]
                out[f, i, q, 0] = (o1 * l2 - o2 * l1) * g
                out[f, i, q, 1] = (o2 * l0 - o0 * l2) * g
                out[f, i, q, 2] = (o0 * l1 - o1 * l0) * g
    return out
