"""ASF/AMC reader: CMU 01.asf + 01_01.amc against the BVH conversion of the same trial."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from analysis import ParseError
from store import formats
from store.formats import asfamc, bvh

# BVH (Hahne's conversion) joint -> ASF bone starting at the same point
BVH_TO_ASF = {
    "Hips": "root", "LHipJoint": "lhipjoint", "LeftUpLeg": "lfemur", "LeftLeg": "ltibia",
    "LeftFoot": "lfoot", "LeftToeBase": "ltoes", "RHipJoint": "rhipjoint", "RightUpLeg": "rfemur",
    "RightLeg": "rtibia", "RightFoot": "rfoot", "RightToeBase": "rtoes", "LowerBack": "lowerback",
    "Spine": "upperback", "Spine1": "thorax",
}
# The conversion puts these at the *start* of the thorax (OFFSET 0 0 0 under Spine1)
# instead of its end: they differ from the ASF by the thorax bone vector, rotated.
BVH_TO_ASF_ABOVE_THORAX = {
    "Neck": "lowerneck", "Neck1": "upperneck", "Head": "head", "LeftShoulder": "lclavicle",
    "LeftArm": "lhumerus", "LeftForeArm": "lradius", "LeftHand": "lwrist", "RightShoulder": "rclavicle",
    "RightArm": "rhumerus", "RightForeArm": "rradius", "RightHand": "rwrist",
}
# Positions agree to what the BVH prints (4-5 decimals of angles and offsets): an angle
# error of 5e-5 degrees over a 30-unit chain moves a point by ~3e-5 units per joint.
TOL = 5e-4


def reference_fk(skeleton, values):
    """Plain per-joint forward kinematics (scipy Euler), the contract's local transform.

    ``T(offset + translation) @ A @ R(rotations in channel order, intrinsic) @ A.T``.
    Returns positions (F, J, 3) and world rotations (F, J, 3, 3).
    """
    n = values.shape[0]
    pos = np.zeros((n, len(skeleton.joints), 3))
    rot = np.zeros((n, len(skeleton.joints), 3, 3))
    col = 0
    for i, j in enumerate(skeleton.joints):
        block = values[:, col: col + len(j.channels)]
        col += len(j.channels)
        t = np.zeros((n, 3))
        order, angles = "", []
        for k, kw in enumerate(j.channels):
            if kw.endswith("position"):
                t[:, "XYZ".index(kw[0])] = block[:, k]
            else:
                order += kw[0]
                angles.append(block[:, k])
        r = (Rotation.from_euler(order, np.column_stack(angles), degrees=True).as_matrix() if order
             else np.broadcast_to(np.eye(3), (n, 3, 3)))
        if j.axis is not None:
            r = j.axis @ r @ j.axis.T
        if j.parent < 0:
            pos[:, i], rot[:, i] = j.offset + t, r
        else:
            parent = rot[:, j.parent]
            pos[:, i] = pos[:, j.parent] + np.einsum("fij,fj->fi", parent, j.offset + t)
            rot[:, i] = parent @ r
    return pos, rot


@pytest.fixture(scope="module")
def asfamc_dir() -> Path:
    from conftest import DATA_DIR

    return DATA_DIR / "cmu" / "asfamc"


@pytest.fixture(scope="module")
def amc(asfamc_dir):
    return asfamc.load(asfamc_dir / "01_01.amc")


def test_asf_skeleton(asfamc_dir):
    sk = asfamc.load_asf(asfamc_dir / "01.asf")
    assert len(sk.joints) == 31 and sk.root.name == "root"
    assert sk.root.channels == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    lhip, lfemur = sk.joints[sk.index("lhipjoint")], sk.joints[sk.index("lfemur")]
    assert lhip.channels == () and lhip.parent == 0
    np.testing.assert_allclose(lhip.offset, 0.0)
    np.testing.assert_allclose(lfemur.offset, np.array([0.566809, -0.746272, 0.349008]) * 2.40479)
    # dof rx ry rz = fixed-axis X then Y then Z = intrinsic Z, Y, X
    assert lfemur.channels == ("Zrotation", "Yrotation", "Xrotation")
    assert sk.joints[sk.index("lfoot")].channels == ("Zrotation", "Xrotation")
    c = np.cos(np.radians(20.0))
    s = np.sin(np.radians(20.0))
    np.testing.assert_allclose(lfemur.axis, [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-12)
    leaves = {j.name for j in sk.joints if j.end_site is not None}
    assert leaves == {"ltoes", "rtoes", "head", "lfingers", "lthumb", "rfingers", "rthumb"}
    np.testing.assert_allclose(sk.joints[sk.index("ltoes")].end_site, np.array([1.53601e-011, -4.22058e-011, 1])
                               * 1.18966)


def test_amc_values_and_metadata(amc, asfamc_dir):
    assert amc.n_frames == 2751 and amc.format == "asfamc" and amc.name == "01_01"
    assert amc.fps == 120.0 and amc.times[-1] == pytest.approx(2750 / 120)
    assert amc.unit_m == pytest.approx(0.0254 / 0.45)
    np.testing.assert_allclose(amc.values[0, :6], [9.37216, 17.8693, -17.3198, -3.23164, -7.59696, -2.01677])
    assert amc.column("lfoot.Xrotation")[0] == -16.1868 and amc.column("lfoot.Zrotation")[0] == 6.57726
    assert amc.column("ltoes.Xrotation")[-1] == -4.49574
    assert amc.meta["first_frame_number"] == 1
    assert amc.meta["limits"]["lfemur"] == {"Xrotation": (-160.0, 20.0), "Yrotation": (-70.0, 70.0),
                                            "Zrotation": (-60.0, 70.0)}
    slow = asfamc.load(asfamc_dir / "01_01.amc", asfamc_dir / "01.asf", fps=60.0)
    assert slow.fps == 60.0 and slow.times[1] == pytest.approx(1 / 60)


def test_amc_matches_the_bvh_of_the_same_trial(amc, data_dir):
    ref = bvh.load(data_dir / "cmu" / "bvh" / "01" / "01_01.bvh", skip_frames=1)
    assert ref.n_frames == amc.n_frames
    pa, ra = reference_fk(amc.skeleton, amc.values)
    pb, _ = reference_fk(ref.skeleton, ref.values)
    idx_a = amc.skeleton.index
    idx_b = ref.skeleton.index
    for b_name, a_name in BVH_TO_ASF.items():
        err = np.abs(pa[:, idx_a(a_name)] - pb[:, idx_b(b_name)]).max()
        assert err < TOL, (b_name, err)
    thorax = amc.skeleton.joints[idx_a("lowerneck")].offset  # the thorax bone vector
    shift = np.einsum("fij,j->fi", ra[:, idx_a("thorax")], thorax)
    for b_name, a_name in BVH_TO_ASF_ABOVE_THORAX.items():
        err = np.abs(pa[:, idx_a(a_name)] - shift - pb[:, idx_b(b_name)]).max()
        assert err < TOL, (b_name, err)
    # the shift is real (2 units), so the second loop would fail without it
    assert np.linalg.norm(thorax) > 2.0


def test_other_composition_orders_do_not_match(amc, data_dir):
    """The dof order must be reversed and C·M·C⁻¹ used: the alternatives move the feet by units."""
    ref = bvh.load(data_dir / "cmu" / "bvh" / "01" / "01_01.bvh", skip_frames=1)
    joints = []
    for j in amc.skeleton.joints:
        rot = [k for k in j.channels if k.endswith("rotation")]
        pos = [k for k in j.channels if k.endswith("position")]
        joints.append(type(j)(j.name, j.parent, j.offset, tuple(pos + rot[::-1]), j.end_site, j.axis))
    wrong = type(amc.skeleton)(tuple(joints))
    cols = np.concatenate([[amc.channel_index(f"{j.name}.{k}") for k in j.channels] for j in wrong.joints
                           if j.channels])
    pw, _ = reference_fk(wrong, amc.values[:, cols])
    pb, _ = reference_fk(ref.skeleton, ref.values)
    err = np.abs(pw[:, wrong.index("lfoot")] - pb[:, ref.skeleton.index("LeftFoot")]).max()
    assert err > 0.5
    # and C^-1 M C (axis transposed) instead of C M C^-1 is wrong too
    transposed = type(amc.skeleton)(tuple(
        type(j)(j.name, j.parent, j.offset, j.channels, j.end_site, j.axis.T) for j in amc.skeleton.joints))
    pt, _ = reference_fk(transposed, amc.values)
    err = np.abs(pt[:, transposed.index("lfoot")] - pb[:, ref.skeleton.index("LeftFoot")]).max()
    assert err > 0.5


def test_dispatcher_finds_the_asf_and_reads_rest_pose(asfamc_dir):
    m = formats.load(asfamc_dir / "01_01.amc", skip_frames=10)
    assert m.first_frame == 10 and m.n_frames == 2741
    rest = formats.load(asfamc_dir / "01.asf")
    assert rest.n_frames == 1 and rest.meta["rest_pose"] and not rest.values.any()
    pos, _ = reference_fk(rest.skeleton, rest.values)
    sk = rest.skeleton
    # at rest, the toe sits at hip + lhipjoint + lfemur + ltibia + lfoot vectors
    expected = sum(sk.joints[sk.index(n)].offset for n in ("lfemur", "ltibia", "lfoot", "ltoes"))
    np.testing.assert_allclose(pos[0, sk.index("ltoes")], expected)


def test_save_amc_as_bvh_folds_the_axes(amc, tmp_path):
    part = amc.drop_frames(2600)
    out = tmp_path / "01_01.bvh"
    bvh.save(part, out)
    back = bvh.load(out)
    assert all(j.axis is None for j in back.skeleton.joints)
    pa, _ = reference_fk(part.skeleton, part.values)
    pb, _ = reference_fk(back.skeleton, back.values)
    assert np.abs(pa - pb).max() < 1e-4


def test_radians_amc_and_asf(asfamc_dir, amc, tmp_path):
    # an AMC in radians (first 5 frames), converted from the real one
    lines = (asfamc_dir / "01_01.amc").read_text().split("\n")
    out, frames = [], 0
    for line in lines:
        t = line.split()
        if line.startswith(":DEGREES"):
            out.append(":RADIANS")
        elif len(t) == 1 and t[0].isdigit():
            frames += 1
            if frames > 5:
                break
            out.append(line)
        elif t and t[0][0].isalpha():
            vals = [float(x) for x in t[1:]]
            conv = vals[:3] + list(np.radians(vals[3:])) if t[0] == "root" else list(np.radians(vals))
            out.append(" ".join([t[0]] + [repr(float(v)) for v in conv]))
        else:
            out.append(line)
    (tmp_path / "01_99.amc").write_text("\n".join(out))
    asf = (asfamc_dir / "01.asf").read_text()
    rad = []
    for line in asf.split("\n"):
        t = line.split()
        if t and t[0] == "axis" and len(t) == 5:
            line = "axis " + " ".join(repr(float(np.radians(float(x)))) for x in t[1:4]) + " " + t[4]
        rad.append(line.replace("angle deg", "angle rad"))
    (tmp_path / "01.asf").write_text("\n".join(rad))
    m = asfamc.load(tmp_path / "01_99.amc")
    np.testing.assert_allclose(m.values, amc.values[:5], atol=1e-9)
    for a, b in zip(m.skeleton.joints, amc.skeleton.joints):
        np.testing.assert_allclose(a.axis, b.axis, atol=1e-12)


# --------------------------------------------------------------------------- malformed

@pytest.fixture()
def broken(asfamc_dir, tmp_path):
    """Write a modified copy of the first 3 frames of 01_01.amc beside a copy of 01.asf."""
    (tmp_path / "01.asf").write_text((asfamc_dir / "01.asf").read_text())
    lines = (asfamc_dir / "01_01.amc").read_text().split("\n")
    end = lines.index("4")
    lines = lines[:end]

    def write(edit) -> tuple[Path, list[str]]:
        new = list(lines)
        edit(new)
        p = tmp_path / "01_50.amc"
        p.write_text("\n".join(new))
        return p, new

    return write


def _error(path, **kw) -> ParseError:
    with pytest.raises(ParseError) as info:
        asfamc.load(path, **kw)
    return info.value


def test_amc_wrong_value_count(broken):
    def edit(lines):
        i = lines.index("2") + 3
        lines[i] = lines[i] + " 1.0"
        edit.row = i
    p, _ = broken(edit)
    e = _error(p)
    assert e.line == edit.row + 1 and "expected 3 values" in e.detail and e.path == str(p)


def test_amc_non_numeric_unknown_missing_duplicate(broken):
    def bad_number(lines):
        i = lines.index("3") + 8
        lines[i] = lines[i].split()[0] + " 1.2.3" + " 0" * (len(lines[i].split()) - 2)
        bad_number.row = i
    p, _ = broken(bad_number)
    assert _error(p).line == bad_number.row + 1

    def unknown(lines):
        i = lines.index("2") + 1
        lines.insert(i, "tail 1 2 3")
        unknown.row = i
    p, _ = broken(unknown)
    e = _error(p)
    assert e.line == unknown.row + 1 and "'tail'" in e.detail

    def missing(lines):
        i = lines.index("2") + 5
        missing.bone = lines[i].split()[0]
        del lines[i]
        missing.next_frame = lines.index("3")
    p, _ = broken(missing)
    e = _error(p)
    assert e.line == missing.next_frame + 1 and f"no line for bone '{missing.bone}'" in e.detail

    def duplicate(lines):
        i = lines.index("2") + 2
        lines.insert(i + 1, lines[i])
        duplicate.row = i + 1
    p, _ = broken(duplicate)
    e = _error(p)
    assert e.line == duplicate.row + 1 and "appears twice" in e.detail


def test_missing_asf_and_bad_asf(tmp_path, asfamc_dir):
    (tmp_path / "07_01.amc").write_text(":DEGREES\n1\nroot 0 0 0 0 0 0\n")
    with pytest.raises(ParseError, match="no ASF skeleton beside it"):
        asfamc.load(tmp_path / "07_01.amc")
    asf = (asfamc_dir / "01.asf").read_text().split("\n")
    dof = next(i for i, line in enumerate(asf) if line.strip() == "dof rx ry rz")
    bad = list(asf)
    bad[dof] = bad[dof].replace("rz", "l")
    (tmp_path / "07.asf").write_text("\n".join(bad))
    with pytest.raises(ParseError) as info:
        asfamc.load_asf(tmp_path / "07.asf")
    assert info.value.line == dof + 1 and "'l' is not supported" in info.value.detail
    hier = list(asf)
    h = next(i for i, line in enumerate(hier) if line.strip().startswith("lfemur ltibia"))
    hier[h] = hier[h].replace("ltibia", "lshin")
    (tmp_path / "08.asf").write_text("\n".join(hier))
    with pytest.raises(ParseError, match="no such bone"):
        asfamc.load_asf(tmp_path / "08.asf")
