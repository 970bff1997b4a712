"""Well-conditioned joint angles for MoM: rotations relative to the motion's mean posture.

Some files store every joint as ``Zrotation Xrotation Yrotation`` with rest frames
turned so that the middle angle sits near 90 deg: next to the gimbal lock of that
Euler sequence, where a small posture change is a large, ill-conditioned angle
change and a solver's linearisation is useless.  MoM, IK, the ROM limits and the
balance model then work on other coordinates of the same motion:

* the **reference** of a joint is its mean local rotation over the motion (the
  chordal mean: the mean matrix projected back onto SO(3));
* the joint's new channels are the Euler angles, in the joint's own sequence, of the
  rotation *relative to that reference*, ``R_rel(t) = R_ref^T R(t)``; they stay near
  zero, far from +-90 deg;
* the skeleton is re-expressed so that forward kinematics is unchanged: a joint's
  frame turns by ``C_j = R_ref^T C_parent``, its offset is seen from the turned parent
  frame (``C_parent^T offset``) and its rotation axes become ``A = C_parent^T R_ref``
  (the ``axis`` pre-rotation ASF joints already use: ``local = A R_rel A^T``).

A joint is converted when the median of its middle angle's magnitude over the motion
exceeds :data:`MIDDLE_DEG` (60 deg).  Joints below stay as they are (their frames only
follow the parent's turn).  The result is converted back to the file's own channels,
choosing per frame the Euler branch and the 360 deg turn nearest the input's angles, so
that an unchanged joint comes back as it went in (to 1e-9 deg).  See docs/mom.md.

**One representation per joint** (docs/mom.md, "One structure per joint"): the library
stores the SMSR strings of a converted joint's three rotation channels in these same
reference-relative angles (:func:`relative_values`), with the reference
(:class:`AngleReference`: which joints, each one's ``R_ref`` and principal axes) stored
with the motion; a variant is analysed with its source's reference, and MoM on a
library motion is built from the stored one (``condition(motion, reference=...)``), so
that ingest, search, MoM, ``vary`` and stored variants read the same strings.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from analysis import MotionLibError

from ..kinematics._fk import matrix_from_euler
from ..kinematics._model import POSITION, ROTATION, Joint, Motion, Skeleton

#: a joint whose middle Euler angle has a median magnitude above this is converted
MIDDLE_DEG = 60.0
_POS = ("Xposition", "Yposition", "Zposition")


def _middle_columns(motion: Motion) -> tuple[list[str], list[int]]:
    names, cols = [], []
    for j in motion.skeleton.joints:
        rot = [k for k in j.channels if k.endswith(ROTATION)]
        if len(rot) == 3:
            names.append(j.name)
            cols.append(motion.channel_index(f"{j.name}.{rot[1]}"))
    return names, cols


def middle_angles(motion: Motion, above: float | None = None) -> dict[str, float]:
    """Median |middle Euler angle| (degrees) of every joint with three rotation channels
    (with ``above``: only of the joints whose median can exceed it)."""
    if motion.skeleton is None:
        return {}
    names, cols = _middle_columns(motion)
    if not cols:
        return {}
    values = motion.values[:, cols]
    if above is not None:
        # the median of |wrapped angle| is at most the largest |angle|: a column that
        # never leaves +-above cannot exceed it (most files: a few columns are left)
        keep = np.flatnonzero(np.abs(values).max(axis=0) > above)
        names, values = [names[i] for i in keep], values[:, keep]
    med = np.median(np.abs(_wrap(values)), axis=0)
    return dict(zip(names, (float(v) for v in med)))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + 180.0) % 360.0 - 180.0


def ill_conditioned(motion: Motion, threshold: float = MIDDLE_DEG) -> tuple[str, ...]:
    """Joints whose Euler channels sit near gimbal lock over the motion."""
    return tuple(n for n, m in middle_angles(motion, above=threshold).items() if m > threshold)


def _chordal_mean(rs: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(rs.mean(axis=0))
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r


def euler_from_matrix(r: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles (degrees, file order) of rotation matrices ``(..., 3, 3)``."""
    from scipy.spatial.transform import Rotation

    with warnings.catch_warnings():  # exactly at gimbal lock scipy warns; the angles stay exact
        warnings.simplefilter("ignore", UserWarning)
        flat = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_euler(order.upper(), degrees=True)
    return flat.reshape(r.shape[:-2] + (3,))


def _tait_bryan(r: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Tait-Bryan angles (degrees) of rotation matrices ``(N, 3, 3)``, plain numpy.

    ``R = R_i(a) R_j(b) R_k(c)``: the middle angle is ``atan2`` of its sine over the norm
    of row ``i``'s other two entries (accurate at every angle), the third from row ``i``,
    and the first from ``R R_k(c)^T = R_i(a) R_j(b)``, whose column ``j`` is ``R_i(a) e_j``
    whatever the precision of ``c``, so that the three angles reproduce ``R`` to rounding
    even next to gimbal lock; at lock (``cos b`` below 1e-12) the third angle is 0.  Used
    for the reference-relative angles (far from lock by construction: the middle angle is
    the axis the joint turns least about), which ingest computes for every converted joint:
    importing scipy.spatial for them cost each ingest worker 0.2-0.3 s (issue 24).  Equal
    to scipy's ``as_euler`` to 1e-12 deg away from lock (tests/retarget/modification/test_conditioning.py).
    """
    i, j, k = ("XYZ".index(c) for c in order)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0      # an even permutation of XYZ
    m = np.asarray(r, dtype=np.float64).reshape(-1, 3, 3)
    cos_b = np.hypot(m[:, i, i], m[:, i, j])
    b = np.arctan2(sign * m[:, i, k], cos_b)
    c = np.where(cos_b < 1e-12, 0.0, np.arctan2(-sign * m[:, i, j], m[:, i, i]))
    cc, sc = np.cos(c), np.sin(c)
    col_j = m[:, :, j] * cc[:, None] + sign * m[:, :, i] * sc[:, None]   # R_i(a) e_j
    a = np.arctan2(sign * col_j[:, k], col_j[:, j])
    return np.degrees(np.stack([a, b, c], axis=-1)).reshape(np.shape(r)[:-2] + (3,))


def rotvec_from_matrix(r: np.ndarray) -> np.ndarray:
    """Rotation vectors (axis times angle, radians) of rotation matrices ``(N, 3, 3)``,
    plain numpy, through the unit quaternion (Shepperd: built from its largest component,
    so no division is ill-conditioned), the angle as ``2 atan2(|v|, w)``; equal to scipy's
    ``as_rotvec`` to rounding (tests)."""
    m = np.asarray(r, dtype=np.float64).reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    q = np.empty((len(m), 4))                  # x, y, z, w
    choice = np.argmax(np.concatenate([diag, tr[:, None]], axis=1), axis=1)
    sel = choice == 3
    q[sel, 3] = 1.0 + tr[sel]
    q[sel, 0] = m[sel, 2, 1] - m[sel, 1, 2]
    q[sel, 1] = m[sel, 0, 2] - m[sel, 2, 0]
    q[sel, 2] = m[sel, 1, 0] - m[sel, 0, 1]
    for ax in range(3):
        sel = choice == ax
        b, c = (ax + 1) % 3, (ax + 2) % 3
        q[sel, ax] = 1.0 - tr[sel] + 2.0 * m[sel, ax, ax]
        q[sel, b] = m[sel, b, ax] + m[sel, ax, b]
        q[sel, c] = m[sel, c, ax] + m[sel, ax, c]
        q[sel, 3] = m[sel, c, b] - m[sel, b, c]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0                     # the angle in [0, pi]
    v = q[:, :3]
    norm = np.linalg.norm(v, axis=1)
    safe = np.where(norm > 1e-12, norm, 1.0)
    scale = np.where(norm > 1e-12, 2.0 * np.arctan2(norm, q[:, 3]) / safe, 2.0)
    return v * scale[:, None]


#: Euler sequence of the relative rotations: the joint's principal axes of motion in the
#: order (largest, smallest, middle), so that the middle angle turns least
_INNER = "XYZ"


def _principal_axes(rel: np.ndarray) -> np.ndarray:
    """Columns: the axes about which the relative rotations turn most, least, in between.

    From the covariance of the rotation vectors.  A joint that bends mostly about one
    anatomical axis (elbow, knee flexion) gets that axis first, as CMU's channels have it,
    so a channel's structure string follows one movement, not a mixture of three.
    """
    w = rotvec_from_matrix(rel)
    _, vecs = np.linalg.eigh(w.T @ w / max(len(w), 1))   # ascending variance
    axes = np.column_stack([vecs[:, 2], vecs[:, 0], vecs[:, 1]])
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    return axes


def _nearest_branch(angles: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per frame, the Euler triple equal to ``angles`` (same rotation) nearest ``ref``."""
    a = angles
    alt = np.stack([a[:, 0] + 180.0, 180.0 - a[:, 1], a[:, 2] + 180.0], axis=1)
    out = []
    for cand in (a, alt):
        cand = ref + _wrap(cand - ref)
        out.append(cand)
    d0 = np.abs(out[0] - ref).sum(axis=1)
    d1 = np.abs(out[1] - ref).sum(axis=1)
    return np.where((d1 < d0)[:, None], out[1], out[0])


def _joint_rotations(motion: Motion, j: Joint, rot: list[str]) -> np.ndarray:
    """The joint's local rotations ``a0 R a0^T`` of every frame (the ``axis`` folded in)."""
    r = matrix_from_euler(motion.values[:, [motion.channel_index(f"{j.name}.{k}") for k in rot]],
                          "".join(k[0] for k in rot))
    a0 = j.axis
    return a0 @ r @ a0.T if a0 is not None else r


def _relative_angles(q: np.ndarray, r_ref: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Euler angles (``_INNER``) of ``q`` relative to ``r_ref`` about ``axes``, (F, 3)."""
    rel = np.swapaxes(r_ref, 0, 1)[None] @ q
    return _tait_bryan(axes.T[None] @ rel @ axes[None], _INNER)


def _file_angles(rel_angles: np.ndarray, r_ref: np.ndarray, axes: np.ndarray, a0: np.ndarray | None,
                 order: str) -> np.ndarray:
    """The inverse of :func:`_relative_angles`: the file's Euler angles (``order``), one branch."""
    rel = axes @ matrix_from_euler(rel_angles, _INNER) @ axes.T
    q = r_ref @ rel
    local = np.swapaxes(a0, -1, -2) @ q @ a0 if a0 is not None else q
    return euler_from_matrix(local, order)


@dataclass(frozen=True, eq=False)
class AngleReference:
    """Which joints are read in reference-relative angles, and their reference.

    Chosen once per motion (at ingest, from the motion's own mean posture by the rule of
    :func:`ill_conditioned`) and then used by every reader: the library's strings of a
    converted joint's rotation channels are the SMSR strings of
    :func:`relative_values`, a stored variant is analysed with its source's reference,
    and MoM on a library motion is built from it (``condition(motion, reference=...)``).

    Attributes
    ----------
    rotations : dict of str to ndarray (3, 3)
        ``R_ref`` of each converted joint (its chordal mean local rotation), in skeleton order.
    axes : dict of str to ndarray (3, 3)
        The joint's principal axes of motion (columns: most, least, middle variance).
    middle_deg : dict of str to float
        The median |middle Euler angle| that made each joint converted (informative).
    threshold_deg : float
        The rule's threshold (:data:`MIDDLE_DEG`).
    """

    rotations: dict[str, np.ndarray]
    axes: dict[str, np.ndarray]
    middle_deg: dict[str, float]
    threshold_deg: float = MIDDLE_DEG

    @property
    def joints(self) -> tuple[str, ...]:
        return tuple(self.rotations)

    def as_dict(self) -> dict:
        """A JSON-able document; floats are written with ``repr`` so they read back exactly."""
        return {"threshold_deg": float(self.threshold_deg),
                "joints": {j: {"rotation": self.rotations[j].reshape(-1).tolist(),
                               "axes": self.axes[j].reshape(-1).tolist(),
                               "middle_deg": _finite_or_none(self.middle_deg.get(j))}
                           for j in self.rotations}}

    @classmethod
    def from_dict(cls, doc: dict) -> AngleReference:
        joints = doc.get("joints") or {}
        return cls(rotations={j: np.asarray(d["rotation"], dtype=np.float64).reshape(3, 3) for j, d in joints.items()},
                   axes={j: np.asarray(d["axes"], dtype=np.float64).reshape(3, 3) for j, d in joints.items()},
                   middle_deg={j: float("nan") if d.get("middle_deg") is None else float(d["middle_deg"])
                               for j, d in joints.items()},
                   threshold_deg=float(doc.get("threshold_deg", MIDDLE_DEG)))


def _finite_or_none(v: float | None) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def angle_reference(motion: Motion, threshold: float = MIDDLE_DEG) -> AngleReference:
    """The reference of ``motion`` from its own mean posture, by the rule: the joints
    :func:`ill_conditioned` flags, each with the ``R_ref`` and principal axes that
    :func:`condition` computes (bit for bit)."""
    rotations, axes, middle = {}, {}, {}
    if motion.skeleton is not None:
        mids = middle_angles(motion, above=threshold)
        for j in motion.skeleton.joints:
            rot = [k for k in j.channels if k.endswith(ROTATION)]
            if len(rot) == 3 and mids.get(j.name, 0.0) > threshold:
                q = _joint_rotations(motion, j, rot)
                r_ref = _chordal_mean(q)
                rotations[j.name] = r_ref
                axes[j.name] = _principal_axes(np.swapaxes(r_ref, 0, 1)[None] @ q)
                middle[j.name] = mids[j.name]
    return AngleReference(rotations=rotations, axes=axes, middle_deg=middle, threshold_deg=threshold)


def _converted(motion: Motion, reference: AngleReference):
    """``(joint, rotation channel names, file columns)`` of each converted joint of ``motion``."""
    sk = motion.skeleton
    if sk is None or not reference.rotations:
        return []
    out = []
    for name in reference.joints:
        if not sk.has(name):
            raise MotionLibError(f"{motion.source or motion.name}: the angle reference names joint "
                                 f"{name!r}, which the skeleton does not have")
        j = sk.joints[sk.index(name)]
        rot = [k for k in j.channels if k.endswith(ROTATION)]
        if len(rot) != 3:
            raise MotionLibError(f"{motion.source or motion.name}: joint {name!r} of the angle reference "
                                 f"has {len(rot)} rotation channels, not 3")
        out.append((j, rot, [motion.channel_index(f"{name}.{k}") for k in rot]))
    return out


def reference_for(work: Motion, reference: AngleReference, root_re_expressed: bool = False) -> AngleReference:
    """``reference`` for the motion MoM works on (:mod:`._layout`'s ``internal``): joints
    it does not have (pass-through joints above the body root, kept as recorded) are
    left out, and a body root whose channels the layout re-expressed (its world pose,
    not the file's channels) is converted about its own mean posture by the rule, as
    without a reference (MoM never constrains the root's rotation)."""
    sk = work.skeleton
    keep = [j for j in reference.joints if sk.has(j) and (not root_re_expressed or j != sk.root.name)]
    rotations = {j: reference.rotations[j] for j in keep}
    axes = {j: reference.axes[j] for j in keep}
    middle = {j: reference.middle_deg.get(j, float("nan")) for j in keep}
    if root_re_expressed:
        own = angle_reference(work, reference.threshold_deg)
        if sk.root.name in own.rotations:
            r = sk.root.name
            rotations = {r: own.rotations[r], **rotations}
            axes = {r: own.axes[r], **axes}
            middle = {r: own.middle_deg[r], **middle}
    order = {j.name: i for i, j in enumerate(sk.joints)}
    names = sorted(rotations, key=order.__getitem__)
    return AngleReference(rotations={j: rotations[j] for j in names}, axes={j: axes[j] for j in names},
                          middle_deg={j: middle[j] for j in names}, threshold_deg=reference.threshold_deg)


def condition_for(work: Motion, angles: AngleReference | None = None,
                  root_re_expressed: bool = False) -> Conditioning | None:
    """:func:`condition` of the motion MoM works on: about its own mean posture (``angles``
    None, a file), or with a stored reference (:func:`reference_for`)."""
    if angles is None:
        return condition(work)
    return condition(work, reference=reference_for(work, angles, root_re_expressed))


def relative_values(motion: Motion, reference: AngleReference) -> np.ndarray:
    """The values whose SMSR strings the library stores: ``motion.values`` with each
    converted joint's three rotation columns replaced by its reference-relative angles
    (the column of ``J.Xrotation`` holds the angle ``Conditioning.internal`` calls
    ``J.Xrotation``).  Without converted joints, ``motion.values`` itself.

    With the motion's own reference (:func:`angle_reference`) the converted columns are
    bit for bit those of ``condition(motion).internal``."""
    conv = _converted(motion, reference)
    if not conv:
        return motion.values
    out = motion.values.copy()
    for j, rot, _ in conv:
        ang = _relative_angles(_joint_rotations(motion, j, rot), reference.rotations[j.name],
                               reference.axes[j.name])
        for n, a in enumerate(_INNER):
            out[:, motion.channel_index(f"{j.name}.{a}rotation")] = ang[:, n]
    return out


def file_values(motion: Motion, values: np.ndarray, reference: AngleReference,
                like: np.ndarray | None = None) -> np.ndarray:
    """The inverse of :func:`relative_values`: ``values`` (same layout as the motion's,
    converted joints in reference-relative angles) with those columns back in the file's
    Euler channels.  Per frame the Euler branch and 360 deg turn nearest ``like`` (file
    values, same shape; default ``motion.values`` when the frame counts agree, else its
    last frame) are taken, as :meth:`Conditioning.to_file` does."""
    v = np.asarray(values, dtype=np.float64)
    conv = _converted(motion, reference)
    if not conv:
        return v
    out = v.copy()
    if like is None:
        like = motion.values if len(motion.values) == len(v) else np.broadcast_to(motion.values[-1], v.shape)
    for j, rot, cols in conv:
        rel = v[:, [motion.channel_index(f"{j.name}.{a}rotation") for a in _INNER]]
        ang = _file_angles(rel, reference.rotations[j.name], reference.axes[j.name], j.axis,
                           "".join(k[0] for k in rot))
        out[:, cols] = _nearest_branch(ang, np.asarray(like)[:, cols])
    return out


@dataclass(frozen=True, eq=False)
class Conditioning:
    """The change of coordinates of one motion (see the module docstring).

    Attributes
    ----------
    source : Motion
        The motion in the file's channels.
    internal : Motion
        The same motion in well-conditioned channels (same channel names, new skeleton).
    joints : tuple of str
        The converted joints.
    """

    source: Motion
    internal: Motion
    joints: tuple[str, ...]
    _frames: dict  # joint -> (C_parent, C_joint, R_ref, A0, principal axes)
    _middle: dict | None = None  # joint -> median |middle angle| that converted it

    @property
    def reference(self) -> AngleReference:
        """The converted joints' ``R_ref`` and principal axes (what the library stores)."""
        mids = self._middle if self._middle is not None else middle_angles(self.source)
        return AngleReference(rotations={j: self._frames[j][2] for j in self.joints},
                              axes={j: self._frames[j][4] for j in self.joints},
                              middle_deg={j: mids.get(j, float("nan")) for j in self.joints})

    def to_file(self, internal_values: np.ndarray) -> np.ndarray:
        """Channel values of the internal skeleton -> the file's channels."""
        v = np.asarray(internal_values, dtype=np.float64)
        src = self.source
        out = np.empty((v.shape[0], src.n_channels))
        inner = self.internal
        for j in src.skeleton.joints:
            c_parent, _c_joint, r_ref, a0, axes = self._frames[j.name]
            ij = inner.skeleton.joints[inner.skeleton.index(j.name)]
            cols = {k: inner.channel_index(f"{j.name}.{k}") for k in ij.channels}
            rot = [k for k in j.channels if k.endswith(ROTATION)]
            if j.name in self.joints:
                order = "".join(k[0] for k in rot)
                inner_rot = [k for k in ij.channels if k.endswith(ROTATION)]
                ang = _file_angles(v[:, [cols[k] for k in inner_rot]], r_ref, axes, a0, order)
                ref = src.values[:, [src.channel_index(f"{j.name}.{k}") for k in rot]]
                if len(ref) != len(ang):
                    ref = np.broadcast_to(ref[-1], ang.shape)
                ang = _nearest_branch(ang, ref)
                ang[np.abs(ang - ref) < 1e-9] = ref[np.abs(ang - ref) < 1e-9]
                # frames MoM left as they were come back bit for bit
                if len(v) == inner.n_frames:
                    rc = [cols[k] for k in inner_rot]
                    same = np.all(v[:, rc] == inner.values[:, rc], axis=1)
                    ang[same] = ref[same]
                for n, k in enumerate(rot):
                    out[:, src.channel_index(f"{j.name}.{k}")] = ang[:, n]
            else:
                for k in rot:
                    out[:, src.channel_index(f"{j.name}.{k}")] = v[:, cols[k]]
            pos = [k for k in j.channels if k.endswith(POSITION)]
            if pos:
                inner_cols = [cols[k] for k in _POS]
                p = v[:, inner_cols] @ c_parent.T
                file_cols = [src.channel_index(f"{j.name}.{k}") for k in pos]
                if len(v) == inner.n_frames:
                    same = np.all(v[:, inner_cols] == inner.values[:, inner_cols], axis=1)
                    p[np.ix_(same, ["XYZ".index(k[0]) for k in pos])] = src.values[np.ix_(same, file_cols)]
                for k, c in zip(pos, file_cols):
                    out[:, c] = p[:, "XYZ".index(k[0])]
        return out

    def from_file(self, file_values: np.ndarray) -> np.ndarray:
        """Channel values of the file's skeleton -> the internal channels (the inverse of
        :meth:`to_file`), with this motion's references and axes: how another posture
        or a result reads in the angles MoM constrains.  Per frame the Euler branch
        nearest the internal angles of the source (of its last frame when the frame
        counts differ) is taken, so an unchanged frame reads as it did."""
        v = np.asarray(file_values, dtype=np.float64)
        src, inner = self.source, self.internal
        out = np.empty((v.shape[0], inner.n_channels))
        for j in src.skeleton.joints:
            c_parent, _c_joint, r_ref, a0, axes = self._frames[j.name]
            ij = inner.skeleton.joints[inner.skeleton.index(j.name)]
            rot = [k for k in j.channels if k.endswith(ROTATION)]
            inner_rot = [k for k in ij.channels if k.endswith(ROTATION)]
            file_cols = [src.channel_index(f"{j.name}.{k}") for k in rot]
            inner_cols = [inner.channel_index(f"{j.name}.{k}") for k in inner_rot]
            if j.name in self.joints:
                q = matrix_from_euler(v[:, file_cols], "".join(k[0] for k in rot))
                q = a0 @ q @ a0.T if a0 is not None else q
                rel = np.swapaxes(r_ref, 0, 1)[None] @ q
                ang = _tait_bryan(axes.T[None] @ rel @ axes[None], _INNER)
                ref = inner.values[:, inner_cols]
                if len(ref) != len(ang):
                    ref = np.broadcast_to(ref[-1], ang.shape)
                out[:, inner_cols] = _nearest_branch(ang, ref)
            else:
                out[:, inner_cols] = v[:, file_cols]
            pos = [k for k in j.channels if k.endswith(POSITION)]
            if pos:
                p = np.tile(j.offset, (v.shape[0], 1))
                for k in pos:
                    p[:, "XYZ".index(k[0])] = v[:, src.channel_index(f"{j.name}.{k}")]
                out[:, [inner.channel_index(f"{j.name}.{k}") for k in _POS]] = p @ c_parent
        return out

    def rom_limits(self, rom):
        """ROM limits of the file's channels -> limits of the internal channels.

        Converted joints' channels get the motion's own percentile range widened by the
        same margin (a table's anatomical range is a range of the file's Euler angles and
        does not carry over to relative angles); the other channels keep theirs.
        """
        from ..body._rom import RomLimits, rom_limits

        own = rom_limits(self.internal, margin_deg=rom.margin_deg, percentiles=rom.percentiles)
        index = {n: i for i, n in enumerate(rom.names)}
        lo, hi, origin = own.lower.copy(), own.upper.copy(), list(own.origin)
        for c, ch in enumerate(self.internal.channels):
            if ch.joint not in self.joints and ch.name in index and ch.kind == ROTATION:
                i = index[ch.name]
                lo[c], hi[c], origin[c] = rom.lower[i], rom.upper[i], rom.origin[i]
            elif ch.joint in self.joints and origin[c] != "none":
                origin[c] = "percentile of reference-relative angles"
        return RomLimits(names=own.names, lower=lo, upper=hi, origin=tuple(origin),
                         widened=tuple(w for w in rom.widened if w.split(".")[0] not in self.joints),
                         margin_deg=rom.margin_deg, percentiles=rom.percentiles)


def condition(motion: Motion, joints: tuple[str, ...] | None = None, *,
              reference: AngleReference | None = None) -> Conditioning | None:
    """The well-conditioned re-expression of ``motion``, or None when it needs none.

    Parameters
    ----------
    motion : Motion
        With a skeleton.
    joints : tuple of str, optional
        Joints to convert (default :func:`ill_conditioned`), each about its own mean
        posture over ``motion``.
    reference : AngleReference, optional
        A stored reference (the library's, or a variant's source's): its joints are
        converted about its ``R_ref`` and axes instead of this motion's mean posture;
        without joints, None (the file's channels).  Not with ``joints``.
    """
    if motion.skeleton is None:
        return None
    if reference is not None:
        if joints is not None:
            raise ValueError("condition: give joints or reference, not both")
        _converted(motion, reference)  # the joints exist and have three rotation channels
        joints = reference.joints
    joints = ill_conditioned(motion) if joints is None else tuple(joints)
    if not joints:
        return None
    sk = motion.skeleton
    n = motion.n_frames
    frames: dict[str, tuple] = {}
    new_joints, cols = [], []
    turn: list[np.ndarray] = []
    for i, j in enumerate(sk.joints):
        c_parent = turn[j.parent] if j.parent >= 0 else np.eye(3)
        rot = [k for k in j.channels if k.endswith(ROTATION)]
        pos = [k for k in j.channels if k.endswith(POSITION)]
        a0 = j.axis
        convert = j.name in joints and len(rot) == 3
        if convert:
            q = _joint_rotations(motion, j, rot)
            if reference is None:
                r_ref = _chordal_mean(q)
                axes = _principal_axes(np.swapaxes(r_ref, 0, 1)[None] @ q)
            else:
                r_ref, axes = reference.rotations[j.name], reference.axes[j.name]
            c_joint = r_ref.T @ c_parent
            axis = c_parent.T @ r_ref @ axes
            rot_block = _relative_angles(q, r_ref, axes)
            rot = [f"{a}rotation" for a in _INNER]
        else:
            r_ref = axes = None
            c_joint = c_parent
            axis = c_parent.T @ a0 if a0 is not None else c_parent.T
            rot_block = motion.values[:, [motion.channel_index(f"{j.name}.{k}") for k in rot]] if rot \
                else np.zeros((n, 0))
        turn.append(c_joint)
        frames[j.name] = (c_parent, c_joint, r_ref, a0, axes)
        offset = c_parent.T @ j.offset
        end = c_joint.T @ j.end_site if j.end_site is not None else None
        channels = tuple(rot)
        block = [rot_block]
        if pos:
            p = np.tile(j.offset, (n, 1))
            for k in pos:
                p[:, "XYZ".index(k[0])] = motion.values[:, motion.channel_index(f"{j.name}.{k}")]
            channels = _POS + channels
            block.insert(0, p @ c_parent)
        identity = np.allclose(axis, np.eye(3), atol=1e-15)
        new_joints.append(Joint(j.name, j.parent, offset, channels, end, None if identity else axis))
        cols.append(np.hstack(block))
    skeleton = Skeleton(tuple(new_joints), body_map=sk.body_map)
    internal = replace(motion, channels=skeleton.channels(), values=np.hstack(cols), skeleton=skeleton)
    return Conditioning(source=motion, internal=internal, joints=tuple(joints), _frames=frames,
                        _middle=None if reference is None else dict(reference.middle_deg))

