"""Body model: naming schemes, segment masses, whole-body COM, base of support.

Naming
------
The model works on anatomical *landmarks* (``left_hip`` = hip joint centre,
``left_toe`` = ball of the foot, ``head_top`` = vertex, ...), found in a skeleton's
joint names by rules over name tokens (:mod:`retarget._naming`; the conventions
covered are listed in docs/body.md).  Which point each landmark is, e.g. for CMU
cgspeed BVH: hip = ``LeftUpLeg`` (``LHipJoint`` sits at the pelvis centre), knee
``LeftLeg``, ankle ``LeftFoot``, ball ``LeftToeBase``, toe tip its End Site; shoulder
= ``LeftArm`` (``LeftShoulder`` is the clavicle), elbow ``LeftForeArm``, wrist
``LeftHand``, knuckles ``LeftHandIndex1``; neck base ``Neck``, skull base ``Head``,
vertex ``Head_EndSite``.  For ASF a joint sits at the *start* of its bone, so hip =
``lfemur``, knee ``ltibia``, ankle ``lfoot``, ball ``ltoes``, wrist ``lwrist`` and
knuckles ``lhand``.

A *body map* ``{landmark: node}`` (a dict, a JSON file, or ``Skeleton.body_map``)
overrides or completes the rules.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from analysis import MotionLibError

from ._fk import END_SITE_SUFFIX, Pose
from ._model import AXES, Skeleton
from ._naming import BodyMap, mirror_check, resolve_names

__all__ = ["BodyMap"]

#: every landmark the body model knows; REQUIRED ones must be found
LANDMARKS = (
    "pelvis", "neck", "head", "head_top",
    "left_hip", "left_knee", "left_ankle", "left_heel", "left_toe", "left_toe_tip",
    "right_hip", "right_knee", "right_ankle", "right_heel", "right_toe", "right_toe_tip",
    "left_shoulder", "left_elbow", "left_wrist", "left_hand_tip",
    "right_shoulder", "right_elbow", "right_wrist", "right_hand_tip",
)
REQUIRED = (
    "head", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)

#: landmark -> the body segment(s) that need it, for error messages
NEEDED_BY = {
    "head": "head+neck", "left_hip": "left thigh and trunk", "right_hip": "right thigh and trunk",
    "left_knee": "left thigh/shank", "right_knee": "right thigh/shank",
    "left_ankle": "left shank/foot", "right_ankle": "right shank/foot",
    "left_shoulder": "left upper arm and trunk", "right_shoulder": "right upper arm and trunk",
    "left_elbow": "left upper arm/forearm", "right_elbow": "right upper arm/forearm",
    "left_wrist": "left forearm/hand", "right_wrist": "right forearm/hand",
}

#: what each landmark is for, for error messages
PURPOSE_REQUIRED = "the body model (balance, COM)"


def strip_namespace(name: str) -> str:
    """``"mixamorig:LeftArm"`` -> ``"LeftArm"`` (also ``..._EndSite`` names)."""
    return name.rsplit(":", 1)[-1]


def name_lookup(node_names: tuple[str, ...] | list[str]) -> dict[str, str]:
    """Plain name -> actual node name; namespaced names are reachable without prefix."""
    lookup = {n: n for n in node_names}
    stripped: dict[str, list[str]] = {}
    for n in node_names:
        stripped.setdefault(strip_namespace(n), []).append(n)
    for plain, actual in stripped.items():
        if plain not in lookup and len(actual) == 1:
            lookup[plain] = actual[0]
    return lookup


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


@dataclass(frozen=True)
class Foot:
    """A foot's contact points (node names; ``None`` when the skeleton lacks one)."""

    side: str
    ankle: str
    toe: str | None = None
    toe_tip: str | None = None
    heel: str | None = None

    @property
    def points(self) -> tuple[str, ...]:
        return tuple(p for p in (self.heel, self.ankle, self.toe, self.toe_tip) if p is not None)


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


def node_names(skeleton: Skeleton) -> tuple[str, ...]:
    """Names of the nodes of ``forward_kinematics(skeleton, ...)``: joints, then End Sites."""
    names = getattr(skeleton, "_node_names", None)
    if names is None:  # computed once per skeleton (name lookups ask for it many times)
        names = skeleton.names + tuple(j.name + END_SITE_SUFFIX for j in skeleton.joints
                                       if j.end_site is not None)
        object.__setattr__(skeleton, "_node_names", names)
    return names


def _foot(landmarks: dict[str, str], side: str) -> Foot:
    return Foot(side=side, ankle=landmarks[f"{side}_ankle"], toe=landmarks.get(f"{side}_toe"),
                toe_tip=landmarks.get(f"{side}_toe_tip"), heel=landmarks.get(f"{side}_heel"))


def read_body_map(mapping: dict | str | Path, where: str | None = None) -> dict[str, str]:
    """A body map ``{landmark: node}`` from a dict or a JSON file, keys checked."""
    where = where or ("body map" if isinstance(mapping, dict) else str(mapping))
    if not isinstance(mapping, dict):
        try:
            mapping = json.loads(Path(mapping).read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise MotionLibError(f"{where}: cannot read the body map JSON: {e}") from e
        if not isinstance(mapping, dict):
            raise MotionLibError(f"{where}: the body map must be a JSON object {{landmark: joint}}")
    for key, node in mapping.items():
        if key not in LANDMARKS:
            raise MotionLibError(f"{where}: unknown landmark {key!r}; known: {', '.join(LANDMARKS)}")
        if not isinstance(node, str):
            raise MotionLibError(f"{where}: landmark {key!r} must name a joint, got {node!r}")
    return dict(mapping)


@lru_cache(maxsize=512)
def _cached_lookup(names: tuple[str, ...]) -> dict[str, str]:
    """:func:`name_lookup` per node-name layout (read only: callers never change it)."""
    return name_lookup(names)


def _parents(skeleton: Skeleton) -> tuple[int, ...]:
    return tuple(j.parent for j in skeleton.joints)


def resolve_body(skeleton: Skeleton, mapping: dict | str | Path | None = None, *,
                 geometry: bool = False, posture: np.ndarray | None = None) -> BodyMap:
    """Every landmark the rules and the body maps find, and how each was found.

    Parameters
    ----------
    skeleton : Skeleton
        Its ``body_map`` (stored with it in a library) overrides the rules.
    mapping : dict or path, optional
        A body map that overrides both.
    geometry : bool
        Also check left/right against the rest pose (a warning when mirrored).
    posture : ndarray, shape (C,), optional
        Channel values of a recorded frame to check left/right on instead of the rest
        pose (files whose rest frames are turned have a contorted zero pose).
    """
    names = node_names(skeleton)
    lookup = _cached_lookup(names)
    fixed: dict[str, str] = {}
    for m, where in ((dict(skeleton.body_map), "stored body map"), (mapping, None)):
        if not m:
            continue
        where = where or ("body map" if isinstance(m, dict) else str(m))
        for key, node in read_body_map(m, where).items():
            if node not in lookup:
                raise MotionLibError(f"{where}: landmark {key!r} names {node!r}, which is not a joint or "
                                     "End Site of this skeleton")
            fixed[key] = lookup[node]
    rules = resolve_names(names, _parents(skeleton), tuple(sorted(fixed.items())))
    if not geometry:
        return rules
    nodes = rules.nodes
    warnings = list(rules.warnings)
    if geometry:
        from ._fk import forward_kinematics

        frame = rest_values(skeleton) if posture is None else np.asarray(posture, dtype=np.float64)
        pose = forward_kinematics(skeleton, frame[None, :])
        rest = {n: pose.positions[0, i] for i, n in enumerate(pose.names)}
        mirrored = mirror_check(rest, nodes)
        if mirrored:
            warnings.append(mirrored)
    return BodyMap(nodes, rules.how, tuple(warnings), rules.candidates)


def with_body_map(skeleton: Skeleton, mapping: dict | str | Path | None) -> Skeleton:
    """The skeleton carrying ``mapping`` (over its own body map), checked against its joints."""
    if not mapping:
        return skeleton
    given = read_body_map(mapping)
    merged = {**dict(skeleton.body_map), **given}
    out = Skeleton(skeleton.joints, body_map=merged)
    resolve_body(out)  # every named node must exist
    return out


def rest_values(skeleton: Skeleton) -> np.ndarray:
    """One frame of channel values that puts every joint at its OFFSET with no rotation."""
    out = []
    for j in skeleton.joints:
        for k in j.channels:
            kind, axis = k[1:], k[0]
            out.append(j.offset["XYZ".index(axis)] if kind == "position" else 0.0)
    return np.asarray(out, dtype=np.float64)


def missing_message(body: BodyMap, missing: list[str], purpose: str) -> str:
    """One line: each missing landmark, what needs it, and the joints that were candidates."""
    parts = []
    for k in missing:
        cands = body.candidates.get(k, ())
        parts.append(f"{k} ({NEEDED_BY.get(k, k)}; candidates: {', '.join(cands) if cands else 'none'})")
    return (f"no joint found for landmark {'; '.join(parts)}, needed by {purpose}; "
            f"give a body map JSON {{landmark: joint}} (body_map)")


def landmarks(skeleton: Skeleton, *, scheme: str = "auto", mapping: dict | str | Path | None = None,
              required: tuple[str, ...] = REQUIRED, purpose: str = PURPOSE_REQUIRED
              ) -> tuple[str, dict[str, str]]:
    """Resolve anatomical landmarks to node names: ``(how, {landmark: node})``.

    ``how`` is ``"rules"``, or ``"mapping"`` when a body map gave any landmark.
    Without a body map the answer depends only on the names and the hierarchy, so it
    is computed once per layout (ingest asks about every file of a folder).

    Raises
    ------
    MotionLibError
        One line naming each missing landmark, ``purpose`` and the candidate joints.
    """
    if scheme not in ("auto", "rules"):
        raise MotionLibError(f"unknown naming scheme {scheme!r}: joint names are read by rules "
                             "(scheme 'auto'); give a body map for anything they miss")
    body = resolve_body(skeleton, mapping)
    missing = [k for k in required if k not in body.nodes]
    if missing:
        raise MotionLibError(f"{skeleton.root.name}-rooted skeleton: "
                             + missing_message(body, missing, purpose), params=("body_map",))
    used = "mapping" if "body map" in body.how.values() else "rules"
    return used, dict(body.nodes)


def body_model(skeleton: Skeleton, scheme: str = "auto", mapping: dict | str | Path | None = None,
               fractions: str = "dempster") -> BodyModel:
    """Map a skeleton's joints to body segments.

    Parameters
    ----------
    skeleton : Skeleton
    scheme : str
        ``"auto"``: names are read by rules (:mod:`retarget._naming`).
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
    return BodyModel(scheme=used, fractions=fractions, landmarks=marks, segments=tuple(segments),
                     notes=tuple(notes))


def center_of_mass(body: BodyModel, pose: Pose) -> np.ndarray:
    """Whole-body centre of mass per frame, shape (F, 3), file units.

    Every segment COM is a fixed linear combination of node positions, so the
    whole-body COM is one weighted sum over nodes (no per-segment loop per call).
    """
    w = body.com_weights(pose.names)
    nz = np.flatnonzero(w)
    return np.einsum("fnk,n->fk", pose.positions[:, nz], w[nz])


def find_effector(skeleton: Skeleton, effector: str = "right_hand") -> str:
    """Node name of an end effector.

    ``"right_hand"`` / ``"left_hand"`` are the wrist joints (CMU ``RightHand``, ASF
    ``rwrist``, Mixamo ``mixamorig:RightHand``, Xsens ``RightHand``); any landmark
    name (``"head_top"``) or joint / End Site name is accepted too.
    """
    lookup = _cached_lookup(node_names(skeleton))
    key = {"right_hand": "right_wrist", "left_hand": "left_wrist",
           "right_foot": "right_ankle", "left_foot": "left_ankle"}.get(effector, effector)
    # a role or landmark name means the landmark even where a joint has that name
    # (SMPL's ``right_hand`` joint is the hand, the role is the wrist)
    if key not in LANDMARKS and effector in lookup:
        return lookup[effector]
    if key not in LANDMARKS:
        raise MotionLibError(f"no joint or End Site {effector!r} in the skeleton, and it is not one of "
                             "right_hand, left_hand or a landmark name")
    _, marks = landmarks(skeleton, required=(key,), purpose=f"the effector {effector}")
    return marks[key]


def find_feet(skeleton: Skeleton, *, scheme: str = "auto",
              mapping: dict | str | Path | None = None) -> dict[str, Foot]:
    """Left and right foot contact points (ankle, toe, toe tip, heel) of a skeleton."""
    _, marks = landmarks(skeleton, scheme=scheme, mapping=mapping, required=("left_ankle", "right_ankle"),
                         purpose="the feet (base of support, support foot)")
    return {s: _foot(marks, s) for s in ("left", "right")}


def floor_axes(up_axis: str) -> tuple[int, int, int]:
    """(up, a, b): index of the up axis and the two floor axes in right-handed cyclic
    order, so that polygons keep their orientation (counter-clockwise seen from above)."""
    if up_axis not in AXES:
        raise MotionLibError(f"up axis must be X, Y or Z, got {up_axis!r}")
    u = AXES.index(up_axis)
    return u, (u + 1) % 3, (u + 2) % 3
