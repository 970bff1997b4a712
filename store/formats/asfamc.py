"""Acclaim ASF (skeleton) / AMC (motion): CMU's original mocap format.

Conversion to the joint model (``retarget.Joint``): each ASF bone becomes a joint at
the bone's start, so a joint's ``offset`` is its parent bone's vector
``length * direction`` (ASF directions are global and every joint's global rotation
is the identity at rest, so global == local there) and a leaf bone gets an End Site
at its own vector.  Lengths stay in file units; ``Motion.unit_m`` says what they are
(``0.0254 / length`` for ``:units length``: the ASF length unit is inches divided by
that factor, so CMU's 0.45 gives 0.0564 m, the unit of CMU's BVH conversion).

Rotations follow the Acclaim definition ``L = C · M · C⁻¹`` (column vectors), where
``C`` is the bone's ``axis`` and ``M`` its motion, both built from the Euler angles as
*fixed-axis* rotations in the written order: ``axis 0 0 20 XYZ`` is
``C = Rz(20) · Ry(0) · Rx(0)`` and ``dof rx ry rz`` is ``M = Rz(rz) · Ry(ry) · Rx(rx)``.
In the joint model's convention (intrinsic rotations in channel order) that is the
dof order reversed, so a bone with ``dof rx ry rz`` has channels
``(Zrotation, Yrotation, Xrotation)`` and ``Joint.axis = C``.  This is what makes the
joint positions of ``01_01.amc`` equal those of CMU's ``01_01.bvh`` (tests).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from analysis import MotionLibError, ParseError
from retarget import Joint, Motion, Skeleton

from ._common import apply_skip, decode_utf8, is_float, read_bytes

__all__ = ["euler_fixed", "find_asf", "load", "load_asf", "load_rest_pose"]

_DOF = {"rx": "Xrotation", "ry": "Yrotation", "rz": "Zrotation",
        "tx": "Xposition", "ty": "Yposition", "tz": "Zposition"}
_ROOT_ORDER = {"r" + a: _DOF["r" + a] for a in "xyz"} | {"t" + a: _DOF["t" + a] for a in "xyz"}


def euler_fixed(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Rotation matrix of fixed-axis (extrinsic) Euler angles applied in ``order``.

    Parameters
    ----------
    angles_deg : ndarray, shape (3,)
        Angles about the axes named in ``order``, degrees.
    order : str
        e.g. ``"XYZ"``: rotate about X first, then Y, then Z (all fixed axes), i.e.
        ``Rz @ Ry @ Rx``.

    Returns
    -------
    ndarray, shape (3, 3)
    """
    out = np.eye(3)
    for angle, axis in zip(angles_deg, order):
        a = math.radians(float(angle))
        c, s = math.cos(a), math.sin(a)
        i = "XYZ".index(axis)
        m = np.eye(3)
        j, k = (i + 1) % 3, (i + 2) % 3
        m[j, j], m[j, k], m[k, j], m[k, k] = c, -s, s, c
        out = m @ out
    return out


class _Bone:
    __slots__ = ("axis", "axis_order", "direction", "dof", "length", "limits", "line", "name")

    def __init__(self, line: int) -> None:
        self.line = line
        self.name: str | None = None
        self.direction: list[float] | None = None
        self.length: float | None = None
        self.axis: list[float] = [0.0, 0.0, 0.0]
        self.axis_order = "XYZ"
        self.dof: list[str] = []
        self.limits: list[tuple[float, float]] = []


def _numbers(tokens: list[str], n: int, path: str, line: int, what: str) -> list[float]:
    if len(tokens) < n:
        raise ParseError(path, line, f"{what}: expected {n} numbers, found {len(tokens)}")
    try:
        return [float(t) for t in tokens[:n]]
    except ValueError:
        raise ParseError(path, line, f"{what}: expected {n} numbers, found '{' '.join(tokens[:n])}'") from None


def _axis_order(tok: str, path: str, line: int, what: str) -> str:
    order = tok.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ParseError(path, line, f"{what}: expected an axis order such as XYZ, found '{tok}'")
    return order


def _parse_asf(text: str, path: str) -> tuple[dict, list[_Bone], dict[str, list[str]]]:
    header: dict = {"units": {}, "root": {}}
    bones: list[_Bone] = []
    children: dict[str, list[str]] = {}
    section = ""
    bone: _Bone | None = None
    in_hierarchy_block = False
    for number, raw_line in enumerate(text.split("\n"), start=1):
        line = raw_line.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        key = tokens[0]
        if key.startswith(":"):
            section = key[1:].lower()
            if section in ("version", "name"):
                header[section] = " ".join(tokens[1:])
            if bone is not None:
                raise ParseError(path, number, f"bone block begun at line {bone.line} has no 'end'")
            continue
        if section == "units":
            if len(tokens) >= 2:
                header["units"][key.lower()] = (tokens[1], number)
        elif section == "root":
            header["root"][key.lower()] = (tokens[1:], number)
        elif section == "bonedata":
            word = key.lower()
            if word == "begin":
                if bone is not None:
                    raise ParseError(path, number, f"'begin' inside the bone block begun at line {bone.line}")
                bone = _Bone(number)
            elif bone is None:
                raise ParseError(path, number, f"expected 'begin' of a bone in :bonedata, found '{key}'")
            elif word == "end":
                for field, value in (("name", bone.name), ("direction", bone.direction), ("length", bone.length)):
                    if value is None:
                        raise ParseError(path, bone.line, f"bone block has no '{field}'")
                bones.append(bone)
                bone = None
            elif word == "name":
                bone.name = tokens[1] if len(tokens) > 1 else None
            elif word == "direction":
                bone.direction = _numbers(tokens[1:], 3, path, number, f"direction of {bone.name}")
            elif word == "length":
                bone.length = _numbers(tokens[1:], 1, path, number, f"length of {bone.name}")[0]
            elif word == "axis":
                bone.axis = _numbers(tokens[1:], 3, path, number, f"axis of {bone.name}")
                if len(tokens) < 5:
                    raise ParseError(path, number, f"axis of {bone.name}: expected 3 angles and an order")
                bone.axis_order = _axis_order(tokens[4], path, number, f"axis of {bone.name}")
            elif word == "dof":
                for tok in tokens[1:]:
                    if tok.lower() not in _DOF:
                        raise ParseError(path, number, f"dof of {bone.name}: '{tok}' is not supported "
                                         "(expected rx ry rz tx ty tz)")
                    bone.dof.append(tok.lower())
            elif word == "limits" or word.startswith("("):
                nums = line.replace("limits", " ").replace("(", " ").replace(")", " ").split()
                for a, b in zip(nums[::2], nums[1::2]):
                    try:
                        bone.limits.append((float(a), float(b)))
                    except ValueError:  # 'inf' style limits are legal; anything else is not
                        raise ParseError(path, number, f"limits of {bone.name}: expected numbers") from None
            # id, bodymass, cofmass and other optional fields carry nothing we model
        elif section == "hierarchy":
            word = key.lower()
            if word == "begin":
                in_hierarchy_block = True
            elif word == "end":
                in_hierarchy_block = False
            elif in_hierarchy_block:
                if key in children:
                    raise ParseError(path, number, f":hierarchy lists the children of '{key}' twice")
                children[key] = tokens[1:]
    if bone is not None:
        raise ParseError(path, bone.line, "bone block has no 'end' before the end of the file")
    if not children:
        raise ParseError(path, None, "no :hierarchy section (or it is empty)")
    return header, bones, children


def load_asf(path: str | Path) -> Skeleton:
    """Read an ASF skeleton.

    Returns
    -------
    Skeleton
        Joint ``root`` plus one joint per bone (hierarchy order, depth first),
        offsets in ASF length units, ``Joint.axis`` the ASF axis matrix ``C``.
    """
    return _skeleton(str(path))[0]


def _skeleton(path: str) -> tuple[Skeleton, dict, dict[str, list[int]]]:
    """Skeleton, header info, and per joint the AMC value index of each channel."""
    header, bones, children = _parse_asf(decode_utf8(read_bytes(path), path), path)
    by_name: dict[str, _Bone] = {}
    for b in bones:
        assert b.name is not None
        if b.name in by_name or b.name == "root":
            raise ParseError(path, b.line, f"duplicate bone name '{b.name}'")
        by_name[b.name] = b
    units = header["units"]
    angle_unit = units.get("angle", ("deg", None))[0].lower()
    if angle_unit not in ("deg", "degree", "degrees", "rad", "radian", "radians"):
        raise ParseError(path, units["angle"][1], f":units angle must be deg or rad, found '{angle_unit}'")
    to_deg = 1.0 if angle_unit.startswith("deg") else 180.0 / math.pi
    length_scale = 1.0
    if "length" in units:
        length_scale = _numbers([units["length"][0]], 1, path, units["length"][1], ":units length")[0]
        if length_scale <= 0:
            raise ParseError(path, units["length"][1], ":units length must be positive")

    root = header["root"]
    order_tokens, order_line = root.get("order", (["TX", "TY", "TZ", "RX", "RY", "RZ"], None))
    root_dof = [t.lower() for t in order_tokens]
    for tok in root_dof:
        if tok not in _ROOT_ORDER:
            raise ParseError(path, order_line, f":root order: '{tok}' is not one of TX TY TZ RX RY RZ")
    axis_tokens, axis_line = root.get("axis", (["XYZ"], None))
    root_axis_order = _axis_order(axis_tokens[0] if axis_tokens else "", path, axis_line, ":root axis")
    orientation = [0.0, 0.0, 0.0]
    if "orientation" in root:
        orientation = _numbers(root["orientation"][0], 3, path, root["orientation"][1], ":root orientation")
    position = [0.0, 0.0, 0.0]
    if "position" in root:
        position = _numbers(root["position"][0], 3, path, root["position"][1], ":root position")

    joints: list[Joint] = []
    layout: dict[str, list[int]] = {}

    def channels_of(dof: list[str]) -> tuple[tuple[str, ...], list[int]]:
        # translations keep their order; rotations reversed: fixed-axis XYZ == intrinsic ZYX
        pos = [i for i, d in enumerate(dof) if d[0] == "t"]
        rot = [i for i, d in enumerate(dof) if d[0] == "r"][::-1]
        return tuple(_DOF[dof[i]] for i in pos + rot), pos + rot

    channels, perm = channels_of(root_dof)
    # AMC root translations are absolute positions, so the root offset stays 0
    joints.append(Joint("root", -1, np.zeros(3), channels, None,
                        euler_fixed(np.array(orientation) * to_deg, root_axis_order)))
    layout["root"] = perm
    vectors = {b.name: np.asarray(b.direction) * b.length for b in bones}
    placed = {"root"}

    def add(name: str, parent_index: int, parent_name: str) -> None:
        if name not in by_name:
            raise ParseError(path, None, f":hierarchy names '{name}' (child of '{parent_name}') "
                             "but :bonedata has no such bone")
        if name in placed:
            raise ParseError(path, None, f":hierarchy places bone '{name}' twice")
        placed.add(name)
        b = by_name[name]
        kids = children.get(name, [])
        offset = np.zeros(3) if parent_name == "root" else vectors[parent_name]
        chans, p = channels_of(b.dof)
        joints.append(Joint(name, parent_index, offset, chans,
                            vectors[name] if not kids else None,
                            euler_fixed(np.array(b.axis) * to_deg, b.axis_order)))
        layout[name] = p
        index = len(joints) - 1
        for kid in kids:
            add(kid, index, name)

    for kid in children.get("root", []):
        add(kid, 0, "root")
    unknown_parents = [p for p in children if p != "root" and p not in by_name]
    if unknown_parents:
        raise ParseError(path, None, f":hierarchy names parent '{unknown_parents[0]}' that :bonedata lacks")
    orphans = [b.name for b in bones if b.name not in placed]
    if orphans:
        raise ParseError(path, by_name[orphans[0]].line, f"bone '{orphans[0]}' is not reachable from root "
                         "in :hierarchy")
    try:
        skeleton = Skeleton(tuple(joints))
    except MotionLibError as e:  # pragma: no cover - validated above
        raise ParseError(path, None, str(e)) from e
    info = {"asf": path, "asf_name": header.get("name", ""), "length_scale": length_scale,
            "angle_unit": "deg" if to_deg == 1.0 else "rad", "root_position": position,
            "unit_m": 0.0254 / length_scale if "length" in units else None,
            # ASF joint limits (degrees) per bone and channel, for range-of-motion checks
            "limits": {b.name: {_DOF[d]: (lo * to_deg, hi * to_deg) for d, (lo, hi) in zip(b.dof, b.limits)}
                       for b in bones if b.limits}}
    return skeleton, info, layout


def find_asf(amc_path: str | Path) -> Path:
    """The ``.asf`` beside an ``.amc``: same stem, else the subject prefix (``01_01`` → ``01``)."""
    amc = Path(amc_path)
    candidates = [amc.with_suffix(".asf"), amc.with_suffix(".ASF")]
    if "_" in amc.stem:
        subject = amc.stem.split("_")[0]
        candidates += [amc.with_name(subject + ".asf"), amc.with_name(subject + ".ASF")]
    for c in candidates:
        if c.exists():
            return c
    tried = ", ".join(dict.fromkeys(c.name for c in candidates))
    raise ParseError(str(amc), None, f"no ASF skeleton beside it (tried {tried}); pass asf_path=")


def load(amc_path: str | Path, asf_path: str | Path | None = None, *, fps: float = 120.0,
         skip_frames: int | str = 0) -> Motion:
    """Read an AMC motion with its ASF skeleton.

    Parameters
    ----------
    amc_path : str or Path
    asf_path : str or Path, optional
        Default: :func:`find_asf`.
    fps : float
        AMC files do not store their rate; CMU captured at 120 Hz (some subjects at 60:
        see ``cmu/trials.csv``).
    skip_frames : int or "auto"

    Returns
    -------
    Motion
        ``format="asfamc"``, values (n_frames, n_channels) in the skeleton's channel
        layout, degrees and ASF length units; ``meta`` has the AMC frame numbers.
    """
    amc = str(amc_path)
    if not (math.isfinite(fps) and fps > 0):
        raise MotionLibError(f"{amc}: fps must be positive, got {fps!r}")
    asf = str(asf_path) if asf_path is not None else str(find_asf(amc))
    skeleton, info, layout = _skeleton(asf)
    text = decode_utf8(read_bytes(amc), amc)

    joint_index = {j.name: i for i, j in enumerate(skeleton.joints)}
    counts = [len(j.channels) for j in skeleton.joints]
    starts = np.concatenate(([0], np.cumsum(counts)))
    n_channels = int(starts[-1])
    columns = {name: starts[i] + np.asarray(layout[name], dtype=np.int64).argsort()
               for name, i in joint_index.items()}
    radians = False
    frame_numbers: list[int] = []
    frame_lines: list[int] = []
    # value tokens of all lines, their target index in the flat (frame, channel) array,
    # and each token's line (for errors): floats are converted in one numpy call
    tokens_all: list[str] = []
    line_joint: list[int] = []  # per bone line: joint index, frame index, line number
    line_frame: list[int] = []
    line_number: list[int] = []
    seen: set[str] = set()

    def close_frame(number: int) -> None:
        missing = [j.name for j in skeleton.joints if counts[joint_index[j.name]] and j.name not in seen]
        if missing:
            raise ParseError(amc, number, f"frame {frame_numbers[-1]} (line {frame_lines[-1]}) has no line for "
                             f"bone '{missing[0]}'")

    lines = text.split("\n")
    for number, raw_line in enumerate(lines, start=1):
        line = raw_line.strip()
        if not line or line[0] == "#":
            continue
        if line[0] == ":":
            word = line.split()[0].upper()
            if word == ":RADIANS":
                radians = True
            elif word == ":DEGREES":
                radians = False
            continue
        tokens = line.split()
        if len(tokens) == 1 and tokens[0].isdigit():
            if frame_numbers:
                close_frame(number)
            frame_numbers.append(int(tokens[0]))
            frame_lines.append(number)
            seen = set()
            continue
        if not frame_numbers:
            raise ParseError(amc, number, f"expected a frame number before bone data, found '{tokens[0]}'")
        name = tokens[0]
        if name not in joint_index:
            raise ParseError(amc, number, f"bone '{name}' is not in the skeleton {asf}")
        if name in seen:
            raise ParseError(amc, number, f"bone '{name}' appears twice in frame {frame_numbers[-1]}")
        seen.add(name)
        j = joint_index[name]
        if len(tokens) - 1 != counts[j]:
            raise ParseError(amc, number, f"bone '{name}': expected {counts[j]} values (its dof), "
                             f"found {len(tokens) - 1}")
        line_joint.append(j)
        line_frame.append(len(frame_numbers) - 1)
        line_number.append(number)
        tokens_all.extend(tokens[1:])
    if not frame_numbers:
        raise ParseError(amc, None, "no frames (expected a frame number line followed by bone lines)")
    close_frame(len(lines))
    # where each token goes: frame * n_channels + the column of its joint's k-th dof
    lj = np.asarray(line_joint, dtype=np.int64)
    per_line = np.asarray(counts, dtype=np.int64)[lj]
    token_line = np.repeat(np.arange(lj.size), per_line)
    first_token = np.concatenate(([0], np.cumsum(per_line)[:-1]))
    k = np.arange(token_line.size) - first_token[token_line]
    dof_column = np.concatenate([columns[j.name] for j in skeleton.joints] or [np.zeros(0, np.int64)])
    joint_first = starts[:-1]
    targets = np.asarray(line_frame, dtype=np.int64)[token_line] * n_channels + \
        dof_column[joint_first[lj[token_line]] + k]
    try:
        flat_values = np.array(tokens_all, dtype=np.float64)
    except ValueError:
        bad = next(i for i, t in enumerate(tokens_all) if not is_float(t))
        raise ParseError(amc, line_number[int(token_line[bad])],
                         f"expected a number, found '{tokens_all[bad]}'") from None
    values = np.zeros(len(frame_numbers) * n_channels)
    values[targets] = flat_values
    values = values.reshape(len(frame_numbers), n_channels)
    if not np.isfinite(values).all():
        f = int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])
        raise ParseError(amc, frame_lines[f], f"frame {frame_numbers[f]} has a non-finite value")
    channels = skeleton.channels()
    if radians:
        rot = np.array([c.kind == "rotation" for c in channels])
        values[:, rot] = np.degrees(values[:, rot])
    motion = Motion(
        name=Path(amc).stem, channels=channels, values=values,
        times=np.arange(len(frame_numbers), dtype=np.float64) / fps, fps=float(fps), skeleton=skeleton,
        source=amc, format="asfamc", unit_m=info["unit_m"],
        meta={**info, "first_frame_number": frame_numbers[0], "amc_radians": radians},
    )
    return apply_skip(motion, skip_frames)


def load_rest_pose(asf_path: str | Path, *, fps: float = 120.0) -> Motion:
    """An ASF skeleton as a 1-frame motion at its rest pose (all channels 0)."""
    skeleton, info, _ = _skeleton(str(asf_path))
    channels = skeleton.channels()
    return Motion(name=Path(asf_path).stem, channels=channels, values=np.zeros((1, len(channels))),
                  times=np.zeros(1), fps=float(fps), skeleton=skeleton, source=str(asf_path),
                  format="asf", unit_m=info["unit_m"], meta={**info, "rest_pose": True})
