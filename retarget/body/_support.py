"""Base of support: foot contact points over time and the support polygon they span.

A point is in contact when it is near the floor (its lift above its own lowest height
within a threshold) and, optionally, slow; the polygon is the convex hull of the
contact points of a frame (see :func:`base_of_support`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from analysis import MotionLibError

from ..kinematics._fk import Pose
from ._landmarks import floor_axes
from ._segments import BodyModel
from ._units import _standing_height_units, pick_unit


def _running_min(x: np.ndarray, half: int) -> np.ndarray:
    """Minimum of ``x`` (F,) over the window ``[f - half, f + half]`` for every frame."""
    if half <= 0:
        return x.copy()
    from numpy.lib.stride_tricks import sliding_window_view

    padded = np.pad(x, half, mode="edge")
    return sliding_window_view(padded, 2 * half + 1).min(axis=1)


def _fill_gaps(contact: np.ndarray, max_gap: int) -> np.ndarray:
    """Close breaks of at most ``max_gap`` frames inside a point's contact (heel-strike
    flicker of the speed test), per column of ``contact`` (F, P)."""
    if max_gap <= 0 or len(contact) < 3:
        return contact
    out = contact.copy()
    for col in range(contact.shape[1]):
        c = contact[:, col].astype(np.int8)
        edges = np.diff(np.r_[1, c, 1])
        starts, ends = np.flatnonzero(edges == -1), np.flatnonzero(edges == 1)
        for s, e in zip(starts, ends):
            if 0 < s and e < len(c) and e - s <= max_gap:
                out[s:e, col] = True
    return out


def _hull_edges(pts: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Counter-clockwise convex-hull edges of up to P points per frame, vectorised.

    A directed edge i -> j (both points in contact, i != j) is a hull edge when no
    contact point lies strictly to its right.  Collinear points give overlapping
    edges, which is harmless for the inside test and the distances.  Returns edge
    starts and ends (F, K, 2) and a validity mask (F, K), K = most edges of a frame.
    """
    _f, p, _ = pts.shape
    ii, jj = np.array([(i, j) for i in range(p) for j in range(p) if i != j]).T.reshape(2, -1)
    a, b = pts[:, ii], pts[:, jj]                      # (F, E, 2)
    d = b - a
    rel = pts[:, None, :, :] - a[:, :, None, :]        # (F, E, P, 2)
    cross = d[:, :, None, 0] * rel[..., 1] - d[:, :, None, 1] * rel[..., 0]
    scale = np.maximum(np.abs(pts).max(), 1.0)
    right = (cross < -1e-9 * scale * scale) & ok[:, None, :]
    length2 = (d * d).sum(-1)
    valid = ok[:, ii] & ok[:, jj] & ~right.any(-1) & (length2 > 1e-18 * scale * scale)
    k = max(int(valid.sum(1).max()), 1)
    order = np.argsort(~valid, axis=1, kind="stable")[:, :k]
    take = lambda arr: np.take_along_axis(arr, order[..., None], axis=1)
    return take(a), take(b), np.take_along_axis(valid, order, axis=1)


@dataclass(frozen=True, eq=False)
class BaseOfSupport:
    """Per-frame base of support: the convex hull of the feet's contact points on the floor.

    Attributes
    ----------
    up_axis : str
    axes : tuple of int
        World axes (a, b) of the floor plane, right-handed with the up axis.
    point_names : tuple of str
        Foot points considered (heel, ankle, toe, toe tip of each foot that has them).
    point_side : tuple of str
        ``"left"`` / ``"right"`` for each point.
    points : ndarray, shape (F, P, 2)
        Floor projections of the points (file units).
    height : ndarray, shape (F, P)
        Height of each point above the floor (file units).
    contact : ndarray, shape (F, P), bool
    floor : ndarray, shape (F,)
        Floor height (up coordinate) used at each frame.
    threshold : float
        Contact height threshold in file units.
    rest : ndarray, shape (P,)
        Each point's rest height above the floor (file units): its lift is measured from it.
    """

    up_axis: str
    axes: tuple[int, int]
    point_names: tuple[str, ...]
    point_side: tuple[str, ...]
    points: np.ndarray
    height: np.ndarray
    contact: np.ndarray
    floor: np.ndarray
    threshold: float
    rest: np.ndarray = field(repr=False)
    edge_a: np.ndarray = field(repr=False)
    edge_b: np.ndarray = field(repr=False)
    edge_ok: np.ndarray = field(repr=False)

    @property
    def n_frames(self) -> int:
        return int(self.points.shape[0])

    def scene(self) -> dict[str, np.ndarray]:
        """The capture's floor (F,) and rest heights (P,) as :func:`base_of_support`'s
        keywords: another posture of the same frames judged on this recording's floor."""
        return {"floor": self.floor, "rest": self.rest}

    def foot_contact(self, side: str) -> np.ndarray:
        """(F,) bool: any point of that foot is in contact."""
        cols = [i for i, s in enumerate(self.point_side) if s == side]
        return self.contact[:, cols].any(axis=1)

    def polygon(self, frame: int) -> np.ndarray:
        """Counter-clockwise hull vertices (k, 2) of one frame (k = 0 in flight, 1 on a point)."""
        ok = self.edge_ok[frame]
        a, b = self.edge_a[frame][ok], self.edge_b[frame][ok]
        if len(a) == 0:
            return self.points[frame][self.contact[frame]][:1].copy()
        # angular order around the centroid is the hull order (nearly collinear
        # points on an edge may stay in; harmless)
        v = np.unique(np.round(np.concatenate([a, b]), 12), axis=0)
        c = v.mean(0)
        return v[np.argsort(np.arctan2(v[:, 1] - c[1], v[:, 0] - c[0]))]

    @cached_property
    def polygons(self) -> list[np.ndarray]:
        """:meth:`polygon` of every frame (a Python loop: for plots, not inner loops)."""
        return [self.polygon(f) for f in range(self.n_frames)]

    def margin(self, points: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
        """Signed distance of points' floor projections to the hull boundary.

        Parameters
        ----------
        points : array_like, shape (F, 3) or (n, 3) with ``frames``
            World points (usually the COM), file units.
        frames : array_like of int, shape (n,), optional
            Frame of each point; default: point ``f`` belongs to frame ``f``.

        Returns
        -------
        ndarray, shape (F,) or (n,)
            Positive inside, negative outside (file units); ``-inf`` in frames with
            no foot in contact.  A hull of one or two points (or collinear points)
            has no inside: the margin is minus the distance to it.
        """
        p = np.asarray(points, dtype=np.float64)
        if frames is None:
            if p.ndim != 2 or p.shape != (self.n_frames, 3):
                raise MotionLibError(f"margin: expected points of shape ({self.n_frames}, 3), got {p.shape}")
            a, b, ok, pts, con = self.edge_a, self.edge_b, self.edge_ok, self.points, self.contact
        else:
            fr = np.asarray(frames, dtype=np.int64)
            if p.ndim != 2 or p.shape[1] != 3 or fr.shape != (p.shape[0],):
                raise MotionLibError("margin: points (n, 3) need frames (n,)")
            a, b, ok, pts, con = self.edge_a[fr], self.edge_b[fr], self.edge_ok[fr], self.points[fr], self.contact[fr]
        q = p[:, list(self.axes)][:, None, :]
        d = b - a
        rel = q - a
        length2 = np.where(ok, (d * d).sum(-1), 1.0)
        t = np.clip((rel * d).sum(-1) / length2, 0.0, 1.0)
        closest = rel - t[..., None] * d
        dist = np.where(ok, np.sqrt((closest * closest).sum(-1)), np.inf).min(axis=1)
        cross = d[..., 0] * rel[..., 1] - d[..., 1] * rel[..., 0]
        inside = ok.any(axis=1) & ~((cross < 0) & ok).any(axis=1)
        vertex = np.where(con, np.sqrt(((pts - q) ** 2).sum(-1)), np.inf).min(axis=1)
        return np.where(inside, dist, -np.minimum(dist, vertex))

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(F,) bool: the point's floor projection is inside (or on) the hull."""
        return self.margin(points) >= 0.0


def _estimated_toe_tip(pose: Pose, ankle: str, toe: str, length: float, up: int) -> np.ndarray:
    """The toe tip (F, 3) of a foot whose skeleton ends at the toe joint: ``length`` in
    front of the toe joint along the foot's heading on the floor (the ankle-to-toe
    direction without its vertical part), at the toe joint's height.

    *Decision*: toes in contact lie on the floor in front of the ball of the foot, whether
    the heel is down or raised, so their tip needs only the foot's heading, not the toe
    joint's orientation (which a position-only pose does not carry); a foot pointing
    straight down (no heading) gets no extension."""
    a, t = pose.position(ankle), pose.position(toe)
    d = t - a
    d[:, up] = 0.0
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    heading = np.divide(d, norm, out=np.zeros_like(d), where=norm > 1e-9 * max(length, 1e-12))
    return t + length * heading


def base_of_support(body: BodyModel, pose: Pose, up_axis: str, *, unit_m: float | None = None,
                    contact_height_m: float = 0.05, floor: str | float | np.ndarray = "local",
                    floor_window_s: float = 1.0, fps: float = 120.0,
                    max_speed_m_s: float | None = 0.5, max_rest_height_m: float = 0.10,
                    min_gap_s: float = 0.05, rest: np.ndarray | None = None) -> BaseOfSupport:
    """Base of support per frame from the feet's contact points.

    Contact rule: a foot point (heel, ankle, toe, toe tip, whichever the skeleton
    has) is in contact when

    * it is at most ``contact_height_m`` above its own lowest height over the motion
      (1st percentile, capped at ``max_rest_height_m``): the ankle joint is 6-10 cm
      above the floor even with the foot flat, so a plain height test never counts it;
    * and it moves slower than ``max_speed_m_s`` along the floor (None: no speed
      test).  In walking the swing toe clears the floor by only 1-2 cm, so height
      alone cannot tell swing from stance; 0.5 m/s separates them cleanly on CMU 02_01;
    * breaks of at most ``min_gap_s`` in a point's contact are closed (the speed test
      flickers at heel strike).

    Floor: ``"motion"`` puts it at the lowest foot point over the whole motion;
    ``"local"`` (default) at the lowest foot point within ``floor_window_s``
    seconds either side of the frame, which is the same on a level floor but
    follows the slight floor tilt of long captures (CMU walks drift 3-7 cm over a
    few metres, more than the contact threshold); a number fixes the height, an
    array (F,) gives it per frame.

    The floor and the rest heights (``rest``, per point; default: from this pose as
    above) describe the capture, not the posture: a modified motion is judged on its
    recording's (:meth:`BaseOfSupport.scene`), so that a change of some frames does not
    move the floor under the others.

    Parameters
    ----------
    body : BodyModel
    pose : Pose
    up_axis : str
    unit_m : float, optional
        Metres per file unit; guessed from the standing height when None.
    """
    u, ax_a, ax_b = floor_axes(up_axis)
    if unit_m is None:
        unit_m = pick_unit(_standing_height_units(body, pose, up_axis)[0])[0] or 1.0
    names, sides = [], []
    for side, foot in body.feet.items():
        for n in foot.points:
            names.append(n)
            sides.append(side)
    idx = [pose.index(n) for n in names]
    pos = pose.positions[:, idx]                        # (F, P, 3)
    if body.toe_tips:
        tips = [_estimated_toe_tip(pose, ankle, toe, length, u)
                for ankle, toe, length in body.toe_tips.values()]
        for side, (_, toe, _) in body.toe_tips.items():
            names.append(f"{toe} toe tip (estimated)")
            sides.append(side)
        pos = np.concatenate([pos, np.stack(tips, axis=1)], axis=1)
    up = pos[..., u]
    lowest = up.min(axis=1)
    if isinstance(floor, str):
        if floor == "motion":
            ground = np.full(len(lowest), lowest.min())
        elif floor == "local":
            ground = _running_min(lowest, round(floor_window_s * fps))
        else:
            raise MotionLibError(f"floor must be 'motion', 'local' or a number, got {floor!r}")
    elif np.ndim(floor) == 1:
        ground = np.asarray(floor, dtype=np.float64)
        if ground.shape != lowest.shape:
            raise MotionLibError(f"floor heights: expected shape {lowest.shape}, got {ground.shape}")
    else:
        ground = np.full(len(lowest), float(floor))
    height = up - ground[:, None]
    # The ankle joint is 6-10 cm above the floor even with the foot flat, so each
    # point's lift is measured from its own lowest height over the motion (capped,
    # so that a foot that never lands is not "in contact" at its lowest).
    if rest is None:
        baseline = np.minimum(np.percentile(height, 1.0, axis=0), max_rest_height_m / unit_m)
    else:
        baseline = np.asarray(rest, dtype=np.float64)
        if baseline.shape != (len(names),):
            raise MotionLibError(f"rest heights: expected {len(names)} foot points, got shape {baseline.shape}")
    threshold = contact_height_m / unit_m
    contact = height - baseline[None, :] <= threshold
    pts = pos[..., [ax_a, ax_b]]
    if max_speed_m_s is not None and len(pts) > 1:
        vel = np.gradient(pts, axis=0) * fps
        contact &= np.sqrt((vel ** 2).sum(-1)) * unit_m <= max_speed_m_s
    contact = _fill_gaps(contact, round(min_gap_s * fps))
    a, b, ok = _hull_edges(pts, contact)
    return BaseOfSupport(up_axis=up_axis, axes=(ax_a, ax_b), point_names=tuple(names),
                         point_side=tuple(sides), points=pts, height=height, contact=contact,
                         floor=ground, threshold=threshold, rest=baseline, edge_a=a, edge_b=b, edge_ok=ok)
