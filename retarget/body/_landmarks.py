"""Anatomical landmarks of a skeleton: naming rules, body maps, effectors and feet.

The body model works on anatomical *landmarks* (``left_hip`` = hip joint centre,
``left_toe`` = ball of the foot, ``head_top`` = vertex, ...), found in a skeleton's
joint names by rules over name tokens (:mod:`retarget.body._naming`; the conventions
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
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from analysis import MotionLibError

from ..kinematics._fk import END_SITE_SUFFIX
from ..kinematics._model import AXES, Skeleton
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
    parents = getattr(skeleton, "_parents", None)
    if parents is None:  # once per skeleton, as node_names (ingest asks ~15 times a file)
        parents = tuple(j.parent for j in skeleton.joints)
        object.__setattr__(skeleton, "_parents", parents)
    return parents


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
    rules = _without_coincident_tips(skeleton, resolve_names(names, _parents(skeleton),
                                                             tuple(sorted(fixed.items()))), fixed)
    if not geometry:
        return rules
    nodes = rules.nodes
    warnings = list(rules.warnings)
    if geometry:
        from ..kinematics._fk import forward_kinematics

        frame = rest_values(skeleton) if posture is None else np.asarray(posture, dtype=np.float64)
        pose = forward_kinematics(skeleton, frame[None, :])
        rest = {n: pose.positions[0, i] for i, n in enumerate(pose.names)}
        mirrored = mirror_check(rest, nodes)
        if mirrored:
            warnings.append(mirrored)
    return BodyMap(nodes, rules.how, tuple(warnings), rules.candidates)


#: landmarks that the rules may find as End Sites: the tip of a chain
TIP_LANDMARKS = ("head_top", "left_toe_tip", "right_toe_tip", "left_hand_tip", "right_hand_tip")


def _without_coincident_tips(skeleton: Skeleton, body: BodyMap, fixed: dict[str, str]) -> BodyMap:
    """``body`` without the tip landmarks whose End Site has a zero OFFSET.

    Such an End Site (every one of issue 21's studio exports) coincides with its joint:
    it says where the chain ends, not where the head top, the toe tip or the hand tip
    is.  Taken as the tip it made a second foot point on top of the toe joint (a
    redundant equality of MoM's free-foot closure, which stalls SLSQP: zero reach in
    support mode), a hand segment of zero length and a standing height to the skull
    base.  So it is no landmark: the body model uses its documented fallbacks (hand
    COM at the wrist, foot from ankle to toe, the head top estimated for the height,
    :func:`retarget.body._units.estimated_head_top`).  A body map that names it keeps it.
    """
    drop = []
    for key in TIP_LANDMARKS:
        node = body.nodes.get(key)
        if node is None or key in fixed or not node.endswith(END_SITE_SUFFIX):
            continue
        joint = skeleton.joints[skeleton.index(node[:-len(END_SITE_SUFFIX)])]
        if joint.end_site is not None and not np.any(joint.end_site):
            drop.append(key)
    if not drop:
        return body
    note = (f"{', '.join(drop)}: End Site{'s' if len(drop) > 1 else ''} with a zero OFFSET (at "
            "the joint itself), not used as landmark")
    return BodyMap({k: v for k, v in body.nodes.items() if k not in drop},
                   {k: v for k, v in body.how.items() if k not in drop},
                   (*body.warnings, note), body.candidates)


def pelvis_joint(skeleton: Skeleton) -> int | None:
    """Index of the joint the body hangs from: the pelvis landmark, when it is a joint and
    an ancestor (or itself) of both hip joints and the head; else None.

    Joints above it (a studio export's constant ``joint_Root``) are no part of the body:
    MoM and IK keep them as recorded (:mod:`retarget.modification._layout`)."""
    try:
        nodes = resolve_body(skeleton).nodes
    except MotionLibError:
        return None
    pelvis = nodes.get("pelvis")
    parts = [nodes.get(k) for k in ("left_hip", "right_hip", "head")]
    if pelvis is None or pelvis.endswith(END_SITE_SUFFIX) or not skeleton.has(pelvis) or None in parts:
        return None
    p = skeleton.index(pelvis)
    for node in parts:
        j = skeleton.index(node.removesuffix(END_SITE_SUFFIX))
        while j >= 0 and j != p:
            j = skeleton.joints[j].parent
        if j != p:
            return None
    return p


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
