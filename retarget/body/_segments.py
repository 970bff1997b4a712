"""Body segments, their masses and the whole-body centre of mass (COM).

Each segment's mass is a fraction of the body mass and its COM a fixed point on the
line between two landmarks (Dempster 1955 as tabulated by Winter, or de Leva 1996);
:func:`center_of_mass` is the mass-weighted mean of the segment COMs.  The landmarks
come from :mod:`retarget.body._landmarks`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from analysis import MotionLibError

from ..kinematics._fk import Pose
from ..kinematics._model import Skeleton
from ._landmarks import Foot, _foot, landmarks

# --------------------------------------------------------------------------- fractions
# (segment, mass fraction, proximal end options, distal end options, COM fraction from
# the proximal end).  An end is the mean of its landmarks; the first option whose
# landmarks all exist is used (a later option is a documented approximation).
# "{s}" is "left" / "right".
_MID_HIP = ("left_hip", "right_hip")
_MID_SHOULDER = ("left_shoulder", "right_shoulder")

#: Dempster (1955) as tabulated by Winter (2009, Table 4.1).  Head+neck: C7-T1 to
#: ear canal, COM 1.0 from the proximal end = at the distal point, which we take as
#: the skull-base joint (CMU ``Head``, ASF ``head``), level with the ear canal.
#: Trunk: greater trochanter to glenohumeral joint = mid-hip to mid-shoulder joints.
DEMPSTER = (
    ("head_neck", 0.081, [("neck",), _MID_SHOULDER], [("head",)], 1.0),
    ("trunk", 0.497, [_MID_HIP], [_MID_SHOULDER], 0.5),
    ("{s}_upper_arm", 0.028, [("{s}_shoulder",)], [("{s}_elbow",)], 0.436),
    ("{s}_forearm", 0.016, [("{s}_elbow",)], [("{s}_wrist",)], 0.430),
    ("{s}_hand", 0.006, [("{s}_wrist",)], [("{s}_hand_tip",), ("{s}_wrist",)], 0.506),
    ("{s}_thigh", 0.100, [("{s}_hip",)], [("{s}_knee",)], 0.433),
    ("{s}_shank", 0.0465, [("{s}_knee",)], [("{s}_ankle",)], 0.433),
    ("{s}_foot", 0.0145, [("{s}_ankle",)], [("{s}_toe",), ("{s}_toe_tip",), ("{s}_ankle",)], 0.5),
)


def _de_leva(head, trunk, upper_arm, forearm, hand, thigh, shank, foot):
    """de Leva (1996) Table 4 rows as (mass, COM) pairs.  Head and trunk use the
    table's C7-based endpoints (vertex-CERV, CERV-mid-hip) because skeletons have
    a neck-base joint but no gonion or suprasternale."""
    return (
        ("head_neck", head[0], [("head_top",), ("head",)], [("neck",), _MID_SHOULDER], head[1]),
        ("trunk", trunk[0], [("neck",), _MID_SHOULDER], [_MID_HIP], trunk[1]),
        ("{s}_upper_arm", upper_arm[0], [("{s}_shoulder",)], [("{s}_elbow",)], upper_arm[1]),
        ("{s}_forearm", forearm[0], [("{s}_elbow",)], [("{s}_wrist",)], forearm[1]),
        ("{s}_hand", hand[0], [("{s}_wrist",)], [("{s}_hand_tip",), ("{s}_wrist",)], hand[1]),
        ("{s}_thigh", thigh[0], [("{s}_hip",)], [("{s}_knee",)], thigh[1]),
        ("{s}_shank", shank[0], [("{s}_knee",)], [("{s}_ankle",)], shank[1]),
        # heel to toe tip; without a heel point, ankle to toe tip
        ("{s}_foot", foot[0], [("{s}_heel",), ("{s}_ankle",)], [("{s}_toe_tip",), ("{s}_toe",)], foot[1]),
    )


DE_LEVA_MALE = _de_leva((0.0694, 0.5002), (0.4346, 0.5138), (0.0271, 0.5772), (0.0162, 0.4574),
                        (0.0061, 0.7900), (0.1416, 0.4095), (0.0433, 0.4459), (0.0137, 0.4415))
DE_LEVA_FEMALE = _de_leva((0.0668, 0.4841), (0.4257, 0.4964), (0.0255, 0.5754), (0.0138, 0.4559),
                          (0.0056, 0.7474), (0.1478, 0.3612), (0.0481, 0.4416), (0.0129, 0.4014))
FRACTIONS = {"dempster": DEMPSTER, "deleva": DE_LEVA_MALE, "deleva_female": DE_LEVA_FEMALE}


# --------------------------------------------------------------------------- model
@dataclass(frozen=True)
class Segment:
    """One body segment: its COM is ``P + com_fraction * (D - P)``.

    ``proximal`` / ``distal`` are node names whose mean is the end point.
    """

    name: str
    mass_fraction: float
    proximal: tuple[str, ...]
    distal: tuple[str, ...]
    com_fraction: float


@dataclass(frozen=True, eq=False)
class BodyModel:
    """Segments of a skeleton with their mass and COM fractions.

    Attributes
    ----------
    scheme : str
        ``"rules"`` (names read by rules) or ``"mapping"`` (a body map gave landmarks).
    fractions : str
        ``dempster``, ``deleva`` or ``deleva_female``.
    landmarks : dict
        Landmark -> node name.
    segments : tuple of Segment
        Mass fractions sum to 1.
    notes : tuple of str
        Approximations used for this skeleton (missing optional points).
    """

    scheme: str
    fractions: str
    landmarks: dict[str, str]
    segments: tuple[Segment, ...]
    notes: tuple[str, ...] = ()
    #: side -> (ankle node, toe node, toe length in file units) for a foot whose skeleton
    #: ends at the toe joint (no toe tip: a zero-OFFSET End Site or none): the base of
    #: support adds the toe tip estimated in front of it (:func:`retarget.body._support.base_of_support`)
    toe_tips: dict[str, tuple[str, str, float]] = field(default_factory=dict)
    _weights: dict = field(default_factory=dict, repr=False)

    @property
    def feet(self) -> dict[str, Foot]:
        return {s: _foot(self.landmarks, s) for s in ("left", "right")}

    def segment_masses_kg(self, body_mass_kg: float) -> dict[str, float]:
        """Segment masses for a subject of known mass."""
        return {s.name: s.mass_fraction * float(body_mass_kg) for s in self.segments}

    def com_weights(self, names: tuple[str, ...]) -> np.ndarray:
        """Weights ``w`` (N,) with ``COM = sum_n w_n * position_n`` for a pose's nodes."""
        w = self._weights.get(names)
        if w is None:
            index = {n: i for i, n in enumerate(names)}
            w = np.zeros(len(names))
            try:
                for s in self.segments:
                    for n in s.proximal:
                        w[index[n]] += s.mass_fraction * (1.0 - s.com_fraction) / len(s.proximal)
                    for n in s.distal:
                        w[index[n]] += s.mass_fraction * s.com_fraction / len(s.distal)
            except KeyError as e:
                raise MotionLibError(f"body model: pose has no node {e.args[0]!r}") from None
            w /= w.sum()
            self._weights[names] = w
        return w


def body_model(skeleton: Skeleton, scheme: str = "auto", mapping: dict | str | Path | None = None,
               fractions: str = "dempster") -> BodyModel:
    """Map a skeleton's joints to body segments.

    Parameters
    ----------
    skeleton : Skeleton
    scheme : str
        ``"auto"``: names are read by rules (:mod:`retarget.body._naming`).
    mapping : dict or path, optional
        A body map ``{landmark: node}`` (or a JSON file of it) overriding the rules and
        the skeleton's own ``body_map``; see ``LANDMARKS``.
    fractions : str
        ``"dempster"`` (Winter's table, default), ``"deleva"`` (male) or ``"deleva_female"``.
    """
    if fractions not in FRACTIONS:
        raise MotionLibError(f"unknown segment fractions {fractions!r}; known: {', '.join(FRACTIONS)}")
    used, marks = landmarks(skeleton, scheme=scheme, mapping=mapping)
    segments, notes = [], []
    for name, mass, prox_opts, dist_opts, com in FRACTIONS[fractions]:
        for side in (("left", "right") if "{s}" in name else ("",)):
            seg = name.format(s=side)
            ends = []
            for opts in (prox_opts, dist_opts):
                options = [tuple(k.format(s=side) for k in opt) for opt in opts]
                chosen = next((o for o in options if all(k in marks for k in o)), None)
                if chosen is None:
                    raise MotionLibError(f"body model: segment {seg} needs {' or '.join('+'.join(o) for o in options)}")
                if chosen != options[0]:
                    notes.append(f"{seg}: {'+'.join(options[0])} not found, used {'+'.join(chosen)}")
                ends.append(tuple(marks[k] for k in chosen))
            segments.append(Segment(seg, mass, ends[0], ends[1], com))
    toe_tips = _toe_tips(skeleton, marks)
    if toe_tips:
        notes.append(f"base of support: the toe tip of the {' and '.join(sorted(toe_tips))} foot estimated "
                     f"{next(iter(toe_tips.values()))[2]:.4g} file units in front of the toe joint "
                     "(ANSUR II toe length, 0.040 of the stature estimated from the legs)")
    return BodyModel(scheme=used, fractions=fractions, landmarks=marks, segments=tuple(segments),
                     notes=tuple(notes), toe_tips=toe_tips)


def _toe_tips(skeleton: Skeleton, marks: dict[str, str]) -> dict[str, tuple[str, str, float]]:
    """The feet that end at their toe joint, with the toe length to put in front of it.

    *Decision* (issue 21): a skeleton whose toe chain ends at the toe joint (a studio's
    zero-OFFSET End Site, which is no landmark) has no point for the toes, so its base of
    support would end at the ball of the foot, a third smaller than the same body's with a
    toe End Site (249 against 426 cm2 on CMU 02_05 in both layouts), and balance would
    bind where the recording stands well inside its feet.  The toe length is ANSUR II's
    (``TOE_FRACTION`` of the stature estimated from the legs); no estimate when the legs
    cannot be measured.
    """
    sides = [s for s in ("left", "right") if f"{s}_toe" in marks and f"{s}_toe_tip" not in marks
             and f"{s}_ankle" in marks]
    if not sides:
        return {}
    from ._anthropometry import toe_length

    try:
        length = toe_length(skeleton)
    except MotionLibError:
        return {}
    if not (np.isfinite(length) and length > 0):
        return {}
    return {s: (marks[f"{s}_ankle"], marks[f"{s}_toe"], float(length)) for s in sides}


def center_of_mass(body: BodyModel, pose: Pose) -> np.ndarray:
    """Whole-body centre of mass per frame, shape (F, 3), file units.

    Every segment COM is a fixed linear combination of node positions, so the
    whole-body COM is one weighted sum over nodes (no per-segment loop per call).
    """
    w = body.com_weights(pose.names)
    nz = np.flatnonzero(w)
    return np.einsum("fnk,n->fk", pose.positions[:, nz], w[nz])
