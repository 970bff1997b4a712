"""Issue 21, part 1: identity and reach on a studio's layout, checked from the written file.

``tests/studio.py`` re-writes a real CMU trial in a MotionBuilder-style studio layout (a
constant ``joint_Root`` above ``Hips``, six channels on every joint whose positions
repeat the OFFSET, bones along X with turned ZXY frames, zero End Sites, centimetres,
30 fps): the same world motion.  Every check here reads the file MoM wrote, with a plain
reader and scipy forward kinematics of the tests' own (``tests/studio.py``), SMSR re-run
on the values read back, and the ROM and balance of the body model on the file; never
MoM's report.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybvh
import pytest
from click.testing import CliRunner
from gimbal import turned_zxy
from studio import SIX, read_bvh, resampled, studio_layout, world_fk

from analysis import DEFAULT_EPS_DX_POSITION_M, DEFAULT_PARAMS, structures_from_motion
from retarget import (
    base_of_support,
    body_model,
    center_of_mass,
    forward_kinematics,
    out_of_balance,
    rom_limits,
    with_units,
)
from store.cli import main
from store.formats import bvh, load

DIRS = {"up": (0, 0, 1), "down": (0, 0, -1), "forward": (1, 0, 0), "backward": (-1, 0, 0),
        "left": (0, 1, 0), "right": (0, -1, 0)}
#: the issue's names (its list, plus the left side, Spine1 and Neck1 that CMU's joints need)
STUDIO_NAMES = {"joint_Root", "Hips", "Spine", "Spine1", "Chest", "Neck", "Neck1", "Head",
                *(f"{j}_{s}" for j in ("Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg",
                                       "LowerLeg", "Foot", "Toes") for s in "LR")}
#: frames of each motion the identity test retargets (the suite stays fast)
CUT = 300


def _cmu(data_dir: Path, trial: str):
    motion, _ = with_units(load(data_dir / "cmu" / "bvh" / trial[:2] / f"{trial}.bvh", skip_frames="auto"))
    return motion


@pytest.mark.parametrize("trial", ["02_06", "02_01"])
def test_the_studio_copy_is_the_same_motion_in_the_studio_layout(data_dir, tmp_path, trial):
    """Every joint of the copy is at its CMU joint's world position in every frame (pybvh
    on the CMU file, against the tests' plain reader and scipy FK on the copy: 1e-6 cm
    written with 9 decimals, 1e-5 cm as the 6 decimals every file here has), and the
    copy has every property of the issue's layout."""
    motion = _cmu(data_dir, trial)
    copy = studio_layout(motion)
    ref = pybvh.read_bvh_file(str(data_dir / "cmu" / "bvh" / trial[:2] / f"{trial}.bvh"))
    ref_pos = ref.node_positions()[1::4] * copy.scale  # T-pose dropped, every 4th frame, cm
    ref_names = [n.name for n in ref.nodes]
    for precision, tol in ((9, 1e-6), (6, 1e-5)):
        path = tmp_path / f"studio{precision}.bvh"
        bvh.save(copy.motion, path, precision=precision)
        joints, values, frame_time = read_bvh(path)
        pos, _ = world_fk(joints, values)
        names = [j.name for j in joints]
        worst = max(float(np.abs(pos[:, names.index(s)] - ref_pos[:, ref_names.index(c)]).max())
                    for s, c in copy.source_joint.items())
        assert worst <= tol, (precision, worst)
    assert frame_time == pytest.approx(1 / 30) and len(values) == len(ref_pos)
    # the layout, read from the file
    assert set(names) == STUDIO_NAMES and names[0] == "joint_Root" and names[1] == "Hips"
    assert all(j.channels == SIX for j in joints)
    col = 0
    for j in joints:
        if j.name == "joint_Root":
            assert np.all(values[:, :6] == 0) and np.all(j.offset == 0)
        elif j.name != "Hips":
            np.testing.assert_array_equal(values[:, col:col + 3], np.tile(j.offset, (len(values), 1)))
        col += 6
    for j in joints[2:]:
        along = np.abs(j.offset[0]) >= 0.999 * np.linalg.norm(j.offset)
        if joints[j.parent].name not in ("Hips", "Chest"):  # the main child of a branch only
            assert along, j.name
            assert (j.offset[0] < 0) == (j.name.endswith("_R") and joints[j.parent].name.endswith("_R")), j.name
    ends = [j for j in joints if j.end_site is not None]
    assert {j.name for j in ends} == {"Head", "Hand_L", "Hand_R", "Toes_L", "Toes_R"}
    assert all(np.all(j.end_site == 0) for j in ends)
    hips_z = values[:, names.index("Hips") * 6 + 3]
    assert 80.0 < np.median(hips_z) < 100.0
    # the body is found, units and up axis are guessed, and the stature reads as an adult
    back, report = with_units(load(path))
    assert back.unit_m == 0.01 and back.up_axis == "Y", report["unit_reason"]
    assert "head top estimated" in report["unit_reason"] and 1.40 <= float(
        report["unit_reason"].split(" = ")[1].split(" m")[0]) <= 1.70, report["unit_reason"]


def _identity_motions(data_dir: Path) -> dict[str, object]:
    """Every motion in tests/data MoM can take (cut to CUT frames), its studio copy and
    its turned ZXY copy."""
    files = sorted((data_dir / "cmu" / "bvh").rglob("*.bvh")) + sorted((data_dir / "bvh-quirks").glob("*.bvh"))
    files.append(data_dir / "cmu" / "asfamc" / "01_01.amc")
    out = {}
    for path in files:
        motion, _ = with_units(load(path, skip_frames="auto"))
        if path.stem in NO_RIGHT_HAND:
            continue
        motion = motion.with_values(motion.values[:CUT], times=motion.times[:CUT])
        stem = path.stem + ("_amc" if path.suffix == ".amc" else "")
        out[stem] = motion
        step = 4 if motion.n_frames >= 8 else 1  # bvhio_example has 2 frames
        out[f"{stem}_studio"] = studio_layout(motion, step=step).motion
        out[f"{stem}_zxy"] = turned_zxy(motion)
    return out


#: files of tests/data without a right hand (a 4-joint chain, a 5-joint body): MoM refuses them
NO_RIGHT_HAND = ("fairmotion_sinusoidal", "fairmotion_sinusoidal_2", "pybvh_rotation_first_root")


def test_files_without_a_right_hand_are_refused_in_one_line(data_dir, tmp_path):
    run = CliRunner().invoke
    for stem in NO_RIGHT_HAND:
        res = run(main, ["retarget", str(data_dir / "bvh-quirks" / f"{stem}.bvh"), "--offset", "0", "0", "0",
                         "-o", str(tmp_path / "out.bvh")])
        assert res.exit_code == 1 and "no joint found for landmark right_wrist" in res.output, res.output


def _eps(channels, unit_m: float) -> np.ndarray:
    return np.array([DEFAULT_EPS_DX_POSITION_M / unit_m if k.endswith("position") else DEFAULT_PARAMS.eps_dx
                     for k in channels])


def _strings(values: np.ndarray, times: np.ndarray, names: list[str], unit_m: float) -> list[str]:
    eps = _eps(names, unit_m)
    return [s.string for s in structures_from_motion(values, times, names=names, params=DEFAULT_PARAMS,
                                                     eps_dx=eps)]


def test_zero_offset_returns_every_motion_unchanged(data_dir, tmp_path):
    """``retarget FILE --offset 0 0 0`` on every motion in tests/data MoM can take, its
    studio copy and its turned ZXY copy: exit 0, every channel of the written file within
    1e-5 of the source file, the same SMSR string on every channel (both read by the
    tests' plain reader), the same world positions."""
    run = CliRunner().invoke
    motions = _identity_motions(data_dir)
    assert len(motions) == 3 * 29
    worst = {}
    for name, motion in motions.items():
        src, out = tmp_path / f"{name}.bvh", tmp_path / f"{name}_out.bvh"
        bvh.save(motion, src)
        res = run(main, ["retarget", str(src), "--offset", "0", "0", "0", "--skip-frames", "0", "-o", str(out)])
        assert res.exit_code == 0, (name, res.output[-500:])
        joints, a, ft = read_bvh(src)
        joints_out, b, ft_out = read_bvh(out)
        assert [(j.name, j.channels) for j in joints] == [(j.name, j.channels) for j in joints_out] and ft == ft_out
        worst[name] = float(np.abs(a - b).max())
        names = [f"{j.name}.{k}" for j in joints for k in j.channels]
        times = np.arange(len(a)) * ft
        unit = motion.unit_m or 0.01  # the studio copies are centimetres
        assert _strings(a, times, names, unit) == _strings(b, times, names, unit), name
        np.testing.assert_allclose(world_fk(joints_out, b)[0], world_fk(joints, a)[0], atol=1e-4)
    assert max(worst.values()) <= 1e-5, {k: v for k, v in worst.items() if v > 1e-5}


# ---------------------------------------------------------------------- six targets
@pytest.fixture(scope="module")
def six_pair(data_dir, tmp_path_factory):
    """02_06 at 30 fps in CMU's layout and in the studio's, written, and the six targets."""
    folder = tmp_path_factory.mktemp("six")
    motion = _cmu(data_dir, "02_06")
    files = {"cmu": folder / "02_06_30fps.bvh", "studio": folder / "02_06_studio.bvh"}
    bvh.save(resampled(motion), files["cmu"])
    bvh.save(studio_layout(motion).motion, files["studio"])
    run = CliRunner().invoke
    out = {}
    for layout, path in files.items():
        for label, d in DIRS.items():
            dst = folder / f"{layout}_{label}.bvh"
            res = run(main, ["retarget", str(path), "--offset", *(str(0.3 * v) for v in d), "-o", str(dst),
                             "--json"])
            out[layout, label] = (res, dst)
    return files, out


def _hand_task(path: Path, source: Path, hand: str) -> np.ndarray:
    """Final right hand in the task frame of the *source*, from the tests' own FK (metres)."""
    from retarget import task_frame

    src, _ = with_units(load(source))
    frame = task_frame(src)
    joints, values, _ = read_bvh(path)
    pos, _ = world_fk(joints, values)
    return frame.to_task(pos[-1, [j.name for j in joints].index(hand)])


def _file_checks(source: Path, written: Path) -> None:
    """Strings of every rotation channel (but the pelvis', which support mode derives
    from the support foot, docs/mom.md), ROM and balance of the written file (body model
    and ROM limits of the source file; SMSR re-run on the values read back)."""
    src, _ = with_units(load(source))
    _, values, _ = read_bvh(written)
    out = src.with_values(values)
    names = [c.name for c in src.channels]
    rot = [c for c, ch in enumerate(src.channels) if ch.kind == "rotation" and ch.joint != "Hips"]
    times = src.times
    assert (_strings(src.values[:, rot], times, [names[c] for c in rot], src.unit_m)
            == _strings(values[:, rot], times, [names[c] for c in rot], src.unit_m))
    rom = rom_limits(src)
    excess = rom.excess(values) - rom.excess(src.values)
    assert excess.max() <= 1e-6
    body = body_model(src.skeleton)
    pose_in = forward_kinematics(src.skeleton, src.values)
    pose_out = forward_kinematics(out.skeleton, values)
    unit = src.unit_m
    m_in = base_of_support(body, pose_in, "Y", unit_m=unit, fps=src.fps).margin(center_of_mass(body, pose_in))
    m_out = base_of_support(body, pose_out, "Y", unit_m=unit, fps=src.fps).margin(center_of_mass(body, pose_out))
    assert not out_of_balance(m_in, m_out, 0.01 / unit).any()


@pytest.mark.parametrize("label", list(DIRS))
def test_six_targets_have_the_same_outcomes_on_the_studio_copy(six_pair, label):
    """The paper's six 30 cm targets on 02_06 (30 fps) in CMU's layout and the studio's: a
    target reached on one is reached on the other (hand within 1 mm of the same task-frame
    target, by the tests' FK of the written file; every rotation string, the ROM and the
    balance of the file kept), a refused one is refused on both, for the same constraint
    of the motion (structure or balance), never as out of reach: the body is the same."""
    import json

    files, out = six_pair
    results = {}
    for layout in files:
        res, dst = out[layout, label]
        hand = "RightHand" if layout == "cmu" else "Hand_R"
        if res.exit_code == 0:
            doc = json.loads(res.output)
            goal = np.array(doc["target_task_m"])
            got = _hand_task(dst, files[layout], hand)
            assert np.linalg.norm(got - goal) < 1e-3, (layout, got, goal)
            _file_checks(files[layout], dst)
            results[layout] = ("reached", goal)
        else:
            # refused: an answer with the closest posture (exit 3, docs/json.md)
            assert res.exit_code == 3 and "target not reachable" in res.output, res.output
            assert "is infeasible" in res.output, res.output
            reason = ("structure" if "needs a structure change" in res.output else
                      "balance" if "out of balance" in res.output else "reach")
            assert reason != "reach", res.output
            results[layout] = ("refused", reason)
    # reached on both, or refused on both for the same reason (the studio's zero toe End
    # Sites once gave a third smaller base of support: "balance" where CMU's is "structure")
    assert results["cmu"][0] == results["studio"][0]
    if results["cmu"][0] == "refused":
        assert results["cmu"][1] == results["studio"][1], results
    if results["cmu"][0] == "reached":
        # the same target: the task frame is the body's, whatever the layout
        np.testing.assert_allclose(results["studio"][1], results["cmu"][1], atol=1e-6)


# ---------------------------------------------------------------------- validate
#: the four-take library of tests/retarget/body/test_naming.py (02_06 "lift" and 02_08
#: "swing", 1.5 s windows, and a copy of each ending 0.1 s earlier), here at 30 fps
LIBRARY = {"lift": ("02_06", 1102, 1282), "lift_cut": ("02_06", 1102, 1270),
           "swing": ("02_08", 1317, 1497), "swing_cut": ("02_08", 1317, 1485)}


def _validate_rows(data_dir: Path, folder: Path, studio: bool) -> dict:
    from dataclasses import replace

    from store import Library

    files = folder / "files"
    files.mkdir(parents=True)
    for stem, (trial, start, end) in LIBRARY.items():
        m = _cmu(data_dir, trial)
        cut = m.with_values(m.values[start:end], times=m.times[start:end] - m.times[start])
        out = studio_layout(cut).motion if studio else resampled(cut)
        bvh.save(replace(out, name=stem), files / f"{stem}.bvh")
    with Library.open(folder / "lib", create=True) as lib:
        res = lib.ingest([files], jobs=1)
        assert res.ingested == len(LIBRARY) and not res.failed
        doc = lib.validate(top=1, jobs=1)
    return {r["name"]: ((r["predicted_from"] or {}).get("name"), r["nearest"]["name"], r["hand_error_m"])
            for r in doc.rows}


def test_validate_simulates_the_same_rows_on_the_studio_copies(data_dir, tmp_path):
    """Leave-one-out ``validate`` over the four takes, once in CMU's layout and once in the
    studio's (both 30 fps, ingested with no flags): the same rows are simulated, from the
    same samples, with the nearest sample the same, and the hand on the target."""
    cmu = _validate_rows(data_dir, tmp_path / "cmu", studio=False)
    studio = _validate_rows(data_dir, tmp_path / "studio", studio=True)
    assert set(cmu) == set(studio) == set(LIBRARY)
    simulated = [k for k, v in cmu.items() if v[0] is not None]
    assert len(simulated) >= 3, cmu
    for stem, row in cmu.items():
        assert studio[stem][:2] == row[:2], (stem, row, studio[stem])
        if row[0] is not None:
            assert row[2] < 1e-3 and studio[stem][2] < 1e-3


# ---------------------------------------------------------------------- the causes, one by one
def test_moms_posture_model_reads_position_channels_as_the_file_does(data_dir):
    """MoM's single-posture FK (``KinematicBase``) against the tests' scipy FK on the studio
    layout, where every joint repeats its OFFSET in position channels: a position channel
    replaces the OFFSET coordinate (adding them doubled every bone: the "closest reachable
    point 2.9 m above the floor"); and ``derive_root`` on pymo's walk, whose root OFFSET Y
    35.4 is replaced by Yposition 35.6, gives the recorded root back."""
    from retarget.modification._kinbase import KinematicBase, derive_root

    motion = _cmu(data_dir, "02_06")
    studio = studio_layout(motion.with_values(motion.values[:400], times=motion.times[:400])).motion
    sk = studio.skeleton
    cols = np.array([c for c, ch in enumerate(studio.channels) if ch.kind == "rotation" and ch.joint != "joint_Root"])
    kb = KinematicBase(sk, None, cols)
    pos, _ = kb.pose(studio.values[50])
    ref, _ = world_fk(sk, studio.values[50:51])
    np.testing.assert_allclose(pos[:len(sk.joints)], ref[0], atol=1e-9)

    walk, _ = with_units(load(data_dir / "bvh-quirks" / "pymo_walk_xyz.bvh"))
    assert walk.skeleton.root.offset[1] != 0
    wsk = walk.skeleton
    toe = wsk.index("LeftToeBase") if wsk.has("LeftToeBase") else wsk.index("LeftFoot")
    pose = forward_kinematics(wsk, walk.values)
    out = derive_root(wsk, walk.values, toe, pose.rotation(toe), pose.positions[:, toe])
    np.testing.assert_allclose(out, walk.values, atol=1e-9)


def test_a_constant_turned_root_above_the_pelvis_is_kept_and_moves_nothing(data_dir, tmp_path):
    """The studio copy with its ``joint_Root`` turned 30 deg about the vertical and moved
    (constant channels): the same body, rigidly moved.  MoM works from the pelvis (the
    joints above are pass-through, re-expressed through their constant transform), so a
    10 cm reach gives the same hand position in the task frame as on the untouched copy,
    and ``joint_Root`` keeps its channels exactly."""
    from dataclasses import replace

    motion = _cmu(data_dir, "02_06")
    cut = motion.with_values(motion.values[1100:1300], times=motion.times[1100:1300] - motion.times[1100])
    plain = studio_layout(cut).motion
    values = plain.values.copy()
    values[:, :6] = [12.0, 0.0, -7.0, 0.0, 0.0, 30.0]  # X Y Z position, Z X Y rotation
    moved = replace(plain, values=values)
    run = CliRunner().invoke
    hands = {}
    for name, m in (("plain", plain), ("moved", moved)):
        src, dst = tmp_path / f"{name}.bvh", tmp_path / f"{name}_out.bvh"
        bvh.save(m, src)
        res = run(main, ["retarget", str(src), "--offset", "0.1", "0", "0", "-o", str(dst)])
        assert res.exit_code == 0, res.output[-400:]
        _, out, _ = read_bvh(dst)
        np.testing.assert_array_equal(out[:, :6], m.values[:, :6])
        hands[name] = _hand_task(dst, src, "Hand_R")
    np.testing.assert_allclose(hands["moved"], hands["plain"], atol=1e-6)
