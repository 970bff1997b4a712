"""A new body for a sample motion: the paper's segment dimensions L as an input (SPEC section 5).

A :class:`BodyRequest` names the body: a sex and stature percentile (``female p5``), a
stature (with or without a sex), or a skeleton whose joints match the sample's.
:func:`new_body` turns it into a :class:`NewBody`: the sample's skeleton (joints, channels,
axes) with new offsets, and a record of each link's length and where it came from.

Link lengths, by the request's ``lengths``:

* ``"ratio"`` (default): every offset of the sample times ``k = H / H_sample`` (the
  requested stature over the sample subject's, :func:`retarget.body._anthropometry.estimate_stature`),
  which keeps the sample subject's proportions;
* ``"drillis"``: the limbs (upper arm, forearm, thigh, shank), the trunk and head heights
  and the shoulder width set to Drillis & Contini's fractions of H, the rest scaled by ``k``;
* a skeleton (``--skeleton FILE``): its offsets, converted to the sample's length unit.

The motion itself is carried over by :func:`retarget.modification.transfer`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from analysis import MotionLibError, QueryError

from ..kinematics._model import Joint, Skeleton
from ._anthropometry import (
    DRILLIS_CONTINI,
    estimate_stature,
    extrapolation_warning,
    leg_length,
    parse_sex,
    percentile_for_stature,
    rest_positions,
    stature_for_percentile,
)
from ._landmarks import floor_axes, landmarks

LENGTHS = ("ratio", "drillis")

#: The links the body report lists: (name, proximal landmark(s), distal landmark(s)).
_LIMBS = (("upper_arm", "shoulder", "elbow"), ("forearm", "elbow", "wrist"), ("hand", "wrist", "hand_tip"),
          ("thigh", "hip", "knee"), ("shank", "knee", "ankle"), ("foot", "ankle", "toe"))
_LINKS = (
    ("trunk", ("left_hip", "right_hip"), ("left_shoulder", "right_shoulder")),
    ("head_neck", ("left_shoulder", "right_shoulder"), ("head_top",)),
    ("shoulder_width", ("left_shoulder",), ("right_shoulder",)),
    ("hip_width", ("left_hip",), ("right_hip",)),
    *((f"{s}_{name}", (f"{s}_{a}",), (f"{s}_{b}",)) for s in ("left", "right") for name, a, b in _LIMBS),
)


@dataclass(frozen=True)
class BodyRequest:
    """The body a motion is simulated for.

    Attributes
    ----------
    sex : str or None
        ``"female"`` / ``"male"``.
    percentile : float or None
        Stature percentile of ``sex`` (1-99) in the ANSUR II table.
    stature_m : float or None
        Stature in metres (instead of a percentile).
    lengths : {"ratio", "drillis"}
        How link lengths follow from the stature (module docstring).
    skeleton : Skeleton or None
        A skeleton whose joints match the sample's (``--skeleton FILE``); only its offsets
        are used.  Excludes the stature options.
    skeleton_unit_m : float or None
        Metres per file unit of ``skeleton``.
    skeleton_source : str
        Where ``skeleton`` came from (for messages and the report).
    """

    sex: str | None = None
    percentile: float | None = None
    stature_m: float | None = None
    lengths: str = "ratio"
    skeleton: Skeleton | None = None
    skeleton_unit_m: float | None = None
    skeleton_source: str = ""

    def __post_init__(self) -> None:
        if self.sex is not None:
            object.__setattr__(self, "sex", parse_sex(self.sex))
        if self.lengths not in LENGTHS:
            raise MotionLibError(f"lengths must be one of {', '.join(LENGTHS)}, got {self.lengths!r}",
                                 params=("lengths",))
        given = [self.percentile is not None, self.stature_m is not None, self.skeleton is not None]
        if sum(given) != 1:
            raise MotionLibError("give exactly one of body \"female p5\" (a sex and stature percentile), "
                                 "stature M (optionally sex) or skeleton FILE", params=("body", "stature", "skeleton"))
        if self.percentile is not None and self.sex is None:
            raise MotionLibError("a stature percentile needs a sex (body \"female p5\")", params=("body",))
        if self.stature_m is not None and not (np.isfinite(self.stature_m) and 0.3 < self.stature_m < 3.0):
            # the same error (class and words) as simulate's own check of a stature
            raise QueryError(f"stature must be a body height in metres (0.3-3), got {self.stature_m!r}",
                                 params=("stature",))
        if self.skeleton is not None and not (self.skeleton_unit_m and self.skeleton_unit_m > 0):
            raise MotionLibError(f"{self.skeleton_source or 'skeleton'}: its length unit is not known",
                                 params=("skeleton",))

    @classmethod
    def parse(cls, text: str, *, lengths: str = "ratio") -> BodyRequest:
        """``"female p5"``, ``"male p95"``, ``"f p50"`` -> a request."""
        words = str(text).replace(",", " ").split()
        if len(words) != 2 or not words[1].lower().startswith("p"):
            raise MotionLibError(f"body must be 'female pNN' or 'male pNN' (a stature percentile), got {text!r}",
                                 params=("body",))
        try:
            p = float(words[1][1:])
        except ValueError:
            raise MotionLibError(f"body {text!r}: {words[1]!r} is not a percentile (p5, p50, p95)",
                                 params=("body",)) from None
        return cls(sex=words[0], percentile=p, lengths=lengths)

    def label(self) -> str:
        if self.skeleton is not None:
            return f"skeleton {self.skeleton_source}"
        if self.percentile is not None:
            return f"{self.sex} p{self.percentile:g}"
        return f"stature {self.stature_m:g} m" + (f" ({self.sex})" if self.sex else "")


@dataclass(frozen=True, eq=False)
class NewBody:
    """A sample's skeleton with a new body's offsets, and what they are.

    Attributes
    ----------
    skeleton : Skeleton
        The sample's joints, channels and axes with the new offsets (sample file units).
    stature_m : float
    sex : str or None
    percentile : float or None
        The stature's percentile in ``sex`` (None without a sex, or outside P1-P99).
    lengths : str
        ``"stature ratio"``, ``"Drillis & Contini"`` or ``"skeleton"``.
    sample_stature_m : float
        The sample subject's stature, estimated from its skeleton.
    stature_how : str
    hip_ratio : float
        New over sample leg length (hip height): the root translation's scale.
    links : tuple of dict
        ``{"link", "sample_m", "length_m", "source"}`` per anatomical link.
    warnings : tuple of str
    request : BodyRequest
    """

    skeleton: Skeleton
    stature_m: float
    sex: str | None
    percentile: float | None
    lengths: str
    sample_stature_m: float
    stature_how: str
    hip_ratio: float
    links: tuple[dict[str, Any], ...]
    warnings: tuple[str, ...] = ()
    request: BodyRequest = field(default_factory=lambda: BodyRequest(stature_m=1.7))

    def as_report(self) -> dict[str, Any]:
        """The report's ``body`` section (docs/json.md)."""
        return {"request": self.request.label(), "sex": self.sex, "percentile": self.percentile,
                "stature_m": self.stature_m, "lengths": self.lengths,
                "sample_stature_m": self.sample_stature_m, "sample_stature_how": self.stature_how,
                "hip_ratio": self.hip_ratio, "links": [dict(x) for x in self.links],
                "warnings": list(self.warnings)}


# ------------------------------------------------------------------ skeleton geometry
def _nodes(skeleton: Skeleton) -> tuple[dict[str, np.ndarray], dict[str, str | None]]:
    """Every node's offset and parent (End Sites included)."""
    offsets: dict[str, np.ndarray] = {}
    parents: dict[str, str | None] = {}
    for j in skeleton.joints:
        offsets[j.name] = j.offset.copy()
        parents[j.name] = skeleton.joints[j.parent].name if j.parent >= 0 else None
        if j.end_site is not None:
            offsets[j.name + "_EndSite"] = j.end_site.copy()
            parents[j.name + "_EndSite"] = j.name
    return offsets, parents


def _path(parents: dict[str, str | None], top: str | None, node: str) -> list[str]:
    """Nodes from ``top`` (exclusive; None: the root, inclusive) down to ``node`` (inclusive)."""
    out = []
    cur: str | None = node
    while cur is not None and cur != top:
        out.append(cur)
        cur = parents[cur]
    if top is not None and cur != top:
        raise MotionLibError(f"{node} does not descend from {top}")
    return out[::-1]


def _ancestors(parents: dict[str, str | None], node: str) -> list[str]:
    out = []
    cur = parents[node]
    while cur is not None:
        out.append(cur)
        cur = parents[cur]
    return out


def _with_offsets(skeleton: Skeleton, offsets: dict[str, np.ndarray]) -> Skeleton:
    joints = tuple(Joint(j.name, j.parent, offsets[j.name], j.channels,
                         None if j.end_site is None else offsets[j.name + "_EndSite"], j.axis)
                   for j in skeleton.joints)
    return Skeleton(joints, body_map=skeleton.body_map)


def _positions(skeleton: Skeleton, offsets: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return rest_positions(_with_offsets(skeleton, offsets))


def _point(pos: dict[str, np.ndarray], marks: dict[str, str], keys: tuple[str, ...]) -> np.ndarray:
    return np.mean([pos[marks[k]] for k in keys], axis=0)


def link_lengths(skeleton: Skeleton, unit_m: float) -> dict[str, float]:
    """The rest-pose length (m) of every link of :data:`_LINKS` the skeleton has.

    ``trunk`` and ``head_neck`` are distances between the mid-points of their ends.
    """
    _, marks = landmarks(skeleton)
    pos = rest_positions(skeleton)
    return {name: float(np.linalg.norm(_point(pos, marks, b) - _point(pos, marks, a)) * unit_m)
            for name, a, b in _LINKS if all(k in marks for k in (*a, *b))}


def match_skeleton(sample: Skeleton, other: Skeleton, where: str) -> None:
    """Refuse a skeleton whose joints do not match the sample's by name and topology."""
    n = max(len(sample.joints), len(other.joints))
    for i in range(n):
        a = sample.joints[i] if i < len(sample.joints) else None
        b = other.joints[i] if i < len(other.joints) else None
        if a is None or b is None:
            extra = (b or a).name
            raise MotionLibError(f"{where}: joint {i + 1} {extra!r} is in "
                                 f"{'the skeleton file' if a is None else 'the sample'} only "
                                 f"({len(other.joints)} joints against the sample's {len(sample.joints)})",
                                 params=("skeleton",))
        pa = sample.joints[a.parent].name if a.parent >= 0 else None
        pb = other.joints[b.parent].name if b.parent >= 0 else None
        if a.name != b.name or pa != pb:
            raise MotionLibError(f"{where}: joint {i + 1} differs: {b.name!r} (parent {pb!r}) where the sample "
                                 f"has {a.name!r} (parent {pa!r}); the joints must match by name and topology",
                                 params=("skeleton",))


# ------------------------------------------------------------------ building the body
def _drillis(skeleton: Skeleton, offsets: dict[str, np.ndarray], parents: dict[str, str | None],
             stature_units: float, up: int) -> dict[str, str]:
    """Set Drillis & Contini's links in ``offsets`` (in place); returns link -> source."""
    _, marks = landmarks(skeleton)
    src: dict[str, str] = {}

    def scale(path: list[str], f: float) -> None:
        for n in path:
            offsets[n] = offsets[n] * f

    # shoulder width first: the clavicle chains carry part of the trunk height
    ls, rs = marks["left_shoulder"], marks["right_shoulder"]
    branch = next(a for a in _ancestors(parents, ls) if a in set(_ancestors(parents, rs)))
    pos = _positions(skeleton, offsets)
    width = np.linalg.norm(pos[ls] - pos[rs])
    if width > 0:
        scale(_path(parents, branch, ls) + _path(parents, branch, rs),
              DRILLIS_CONTINI["shoulder_width"] * stature_units / width)
        src["shoulder_width"] = f"Drillis & Contini {DRILLIS_CONTINI['shoulder_width']} H"
    # limbs, proximal first (a thigh's change moves the knee, not the shank's length)
    for side in ("left", "right"):
        for link, a, b in (("upper_arm", "shoulder", "elbow"), ("forearm", "elbow", "wrist"),
                           ("thigh", "hip", "knee"), ("shank", "knee", "ankle")):
            pa, pb = marks[f"{side}_{a}"], marks[f"{side}_{b}"]
            pos = _positions(skeleton, offsets)
            length = np.linalg.norm(pos[pb] - pos[pa])
            if length > 0:
                scale(_path(parents, pa, pb), DRILLIS_CONTINI[link] * stature_units / length)
                src[f"{side}_{link}"] = f"Drillis & Contini {DRILLIS_CONTINI[link]} H"
    # trunk height (mid-hip to mid-shoulder along up): the spine from the root to the branch
    pos = _positions(skeleton, offsets)
    spine = _path(parents, None, branch)[1:]
    hips = (pos[marks["left_hip"]][up] + pos[marks["right_hip"]][up]) / 2
    shoulders = (pos[ls][up] + pos[rs][up]) / 2
    v_spine = sum(offsets[n][up] for n in spine)
    if spine and abs(v_spine) > 1e-9:
        need = DRILLIS_CONTINI["trunk"] * stature_units - (shoulders - hips - v_spine)
        scale(spine, need / v_spine)
        src["trunk"] = f"Drillis & Contini {DRILLIS_CONTINI['trunk']} H (hip 0.530 H to shoulder 0.818 H)"
    # head and neck (mid-shoulder to vertex along up): the chain from the branch to the vertex
    top = marks.get("head_top")
    if top is not None:
        pos = _positions(skeleton, offsets)
        head = _path(parents, branch, top)
        shoulders = (pos[ls][up] + pos[rs][up]) / 2
        v_head = sum(offsets[n][up] for n in head)
        if abs(v_head) > 1e-9:
            need = DRILLIS_CONTINI["head_neck"] * stature_units - (pos[top][up] - shoulders - v_head)
            scale(head, need / v_head)
            src["head_neck"] = f"Drillis & Contini {DRILLIS_CONTINI['head_neck']} H (shoulder 0.818 H to vertex)"
    return src


def new_body(sample: Any, request: BodyRequest) -> NewBody:
    """The sample motion's skeleton with the requested body's offsets.

    Parameters
    ----------
    sample : Motion
        With a skeleton, ``unit_m`` and ``up_axis``.
    request : BodyRequest

    Returns
    -------
    NewBody

    Raises
    ------
    MotionLibError
        A skeleton whose joints do not match the sample's (naming the first that
        differs), a percentile outside the table, or a skeleton without legs.
    """
    sk = sample.skeleton
    unit = float(sample.unit_m)
    h_sample, how = estimate_stature(sk, unit)
    offsets, parents = _nodes(sk)
    warnings: list[str] = []
    if request.skeleton is not None:
        where = request.skeleton_source or "skeleton"
        match_skeleton(sk, request.skeleton, where)
        theirs, _ = _nodes(request.skeleton)
        conv = float(request.skeleton_unit_m) / unit
        k_missing = None
        for name in offsets:
            if name in theirs:
                offsets[name] = theirs[name] * conv
            else:  # an End Site the file lacks keeps the sample's, scaled with the legs
                k_missing = k_missing or (leg_length(request.skeleton) * conv / leg_length(sk))
                offsets[name] = offsets[name] * k_missing
                warnings.append(f"{where}: no End Site below {parents[name]}; the sample's, scaled by the legs")
        stature, _ = estimate_stature(request.skeleton, float(request.skeleton_unit_m))
        sources = dict.fromkeys(link_lengths(sk, unit), f"skeleton {where}")
        lengths = "skeleton"
    else:
        stature = (stature_for_percentile(request.sex, request.percentile) if request.percentile is not None
                   else float(request.stature_m))
        k = stature / h_sample
        for name in offsets:
            offsets[name] = offsets[name] * k
        sources = dict.fromkeys(link_lengths(sk, unit), f"sample's link x stature ratio {k:.4f}")
        lengths = "stature ratio"
        if request.lengths == "drillis":
            up = floor_axes(sample.up_axis or "Y")[0]
            sources.update(_drillis(sk, offsets, parents, stature / unit, up))
            lengths = "Drillis & Contini"
        warn = extrapolation_warning(stature, request.sex)
        if warn:
            warnings.append(warn)
    skeleton = _with_offsets(sk, offsets)
    before, after = link_lengths(sk, unit), link_lengths(skeleton, unit)
    links = tuple({"link": name, "sample_m": before[name], "length_m": after[name], "source": sources[name]}
                  for name in after)
    sex = request.sex
    pct = request.percentile if request.percentile is not None else (
        percentile_for_stature(sex, stature) if sex else None)
    return NewBody(skeleton=skeleton, stature_m=float(stature), sex=sex, percentile=pct, lengths=lengths,
                   sample_stature_m=h_sample, stature_how=how,
                   hip_ratio=leg_length(skeleton) / leg_length(sk), links=links,
                   warnings=tuple(warnings), request=request)
