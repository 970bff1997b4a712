"""MoM in well-conditioned angles: a CMU motion re-expressed near gimbal lock retargets
and validates as the original does.

``tests/gimbal.py`` turns every joint's rest frame of a real CMU file so that its ZXY
channels sit near 90 deg in the middle (the issue's studio files): the same motion,
different channels.  MoM converts such joints to angles relative to the motion's mean
posture and back; the paper's six 30 cm targets must have the same outcomes as on the
original, and leave-one-out validation must simulate as many rows.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from gimbal import turned_zxy

from analysis import RetargetError
from retarget import forward_kinematics, mom, rom_limits, task_frame, with_units
from retarget.body._rom import skeleton_scheme
from retarget.modification._conditioning import condition, ill_conditioned, middle_angles
from store.formats import bvh, load

DIRS = {"up": (0, 0, 1), "down": (0, 0, -1), "forward": (1, 0, 0), "backward": (-1, 0, 0),
        "left": (0, 1, 0), "right": (0, -1, 0)}


@pytest.fixture(scope="module")
def pair(data_dir):
    motion, _ = with_units(load(data_dir / "cmu" / "bvh" / "02" / "02_06.bvh"))
    motion = motion.drop_frames(1)
    return motion, turned_zxy(motion)


def test_the_derived_file_is_the_same_motion_near_gimbal_lock(pair):
    motion, turned = pair
    np.testing.assert_allclose(forward_kinematics(turned.skeleton, turned.values).positions,
                               forward_kinematics(motion.skeleton, motion.values).positions, atol=1e-9)
    mids = middle_angles(turned)
    assert np.median(list(mids.values())) > 80.0
    assert ill_conditioned(motion) == ()  # CMU's own channels need no conversion here
    assert len(ill_conditioned(turned)) >= 0.9 * len(mids)
    # CMU's names, not CMU's channels: the anatomical ROM table does not apply
    assert skeleton_scheme(motion.skeleton) == "cmu_bvh" and skeleton_scheme(turned.skeleton) is None


def test_conversion_keeps_the_motion_and_round_trips(pair):
    _, turned = pair
    cond = condition(turned)
    np.testing.assert_allclose(forward_kinematics(cond.internal.skeleton, cond.internal.values).positions,
                               forward_kinematics(turned.skeleton, turned.values).positions, atol=1e-9)
    assert max(middle_angles(cond.internal)[j] for j in cond.joints) < 15.0
    np.testing.assert_array_equal(cond.to_file(cond.internal.values), turned.values)
    # a changed posture comes back as the same rotation in the file's channels
    moved = cond.internal.values + 0.5
    pose_back = forward_kinematics(turned.skeleton, cond.to_file(moved))
    np.testing.assert_allclose(pose_back.positions,
                               forward_kinematics(cond.internal.skeleton, moved).positions, atol=1e-8)


def _outcomes(motion, goals):
    out = {}
    for label, goal in goals.items():
        try:
            r = mom(motion, goal)
        except RetargetError as e:
            assert "is infeasible" in str(e)  # the reason may differ: the channels do
            out[label] = ("infeasible", None, None)
            continue
        rep = r.report
        assert rep["hand_error_m"] < 1e-3 and rep["frames_out_of_balance"] == 0
        assert all(rep["strings_equal"].values())
        end = forward_kinematics(motion.skeleton, r.motion.values[-1:]).position("RightHand")[0]
        assert np.linalg.norm(end - goal) * motion.unit_m < 1e-3  # in the file's own channels
        out[label] = ("reached", rep["mode"], rep["angles"]["parameterisation"])
    return out


def test_six_targets_have_the_same_outcomes(pair):
    motion, turned = pair
    frame = task_frame(motion)
    final = frame.to_task(forward_kinematics(motion.skeleton, motion.values[-1:]).position("RightHand")[0])
    goals = {k: frame.to_world(final + 0.3 * np.array(d, dtype=float)) for k, d in DIRS.items()}
    a, b = _outcomes(motion, goals), _outcomes(turned, goals)
    assert {k: v[:2] for k, v in a.items()} == {k: v[:2] for k, v in b.items()}
    assert sum(v[0] == "reached" for v in a.values()) >= 5
    assert {v[2] for v in a.values() if v[0] == "reached"} == {"file channels"}
    assert {v[2] for v in b.values() if v[0] == "reached"} == {
        "relative to the motion's mean posture of each converted joint"}


def test_a_stored_reference_rebuilds_the_same_conditioning(pair):
    """The library stores the converted joints' reference (JSON) and reads the strings of
    their reference-relative angles; MoM on a library motion is built from it.  Both must
    be, bit for bit, what ``condition(motion)`` computes from the motion itself."""
    import json

    from retarget.modification._conditioning import (
        AngleReference,
        angle_reference,
        file_values,
        relative_values,
    )

    motion, turned = pair
    assert angle_reference(motion).joints == ()
    np.testing.assert_array_equal(relative_values(motion, angle_reference(motion)), motion.values)
    cond = condition(turned)
    ref = AngleReference.from_dict(json.loads(json.dumps(angle_reference(turned).as_dict())))
    assert ref.joints == cond.joints == ill_conditioned(turned)
    for j in ref.joints:
        np.testing.assert_array_equal(ref.rotations[j], cond.reference.rotations[j])
        np.testing.assert_array_equal(ref.axes[j], cond.reference.axes[j])
    again = condition(turned, reference=ref)
    np.testing.assert_array_equal(again.internal.values, cond.internal.values)
    rel = relative_values(turned, ref)
    for n in turned.channel_names:
        if n.split(".")[0] in ref.joints and n.endswith("rotation"):
            np.testing.assert_array_equal(rel[:, turned.channel_index(n)],
                                          cond.internal.values[:, cond.internal.channel_index(n)])
        else:
            np.testing.assert_array_equal(rel[:, turned.channel_index(n)], turned.values[:, turned.channel_index(n)])
    # and back to the file's channels: the same rotations, on the recorded Euler branch
    np.testing.assert_allclose(file_values(turned, rel, ref), turned.values, atol=1e-8)
    # another motion read with this reference is not re-centred on its own mean posture
    later = replace(turned, values=turned.values[-300:], times=turned.times[-300:])
    assert not np.allclose(condition(later).internal.values, condition(later, reference=ref).internal.values)


def test_converted_rom_limits_bound_the_relative_angles(pair):
    _, turned = pair
    cond = condition(turned)
    rom = cond.rom_limits(rom_limits(turned))
    c = cond.internal.channel_index("RightForeArm.Zrotation")
    assert rom.origin[c] == "percentile of reference-relative angles"
    assert rom.excess(cond.internal.values)[c] == 0.0


def test_validate_simulates_as_many_rows(data_dir, tmp_path):
    """Leave-one-out over two real takes (the lift, a dribble) and a take of each ending
    earlier (0.5 s for the lift, 0.1 s for the dribble), once as the files are and once
    turned: the same rows are simulated, from the same samples."""
    from store import Library
    from store.ingest import ingest
    from store.simulate import validate

    cmu = data_dir / "cmu" / "bvh"
    originals = []
    for f in (cmu / "02" / "02_06.bvh", cmu / "06" / "06_03.bvh"):
        m, _ = with_units(load(f))
        m = replace(m.drop_frames(1), unit_m=None, up_axis=None)
        k = 60 if m.name == "02_06" else 12
        originals += [m, replace(m, name=m.name + "_cut", values=m.values[:-k], times=m.times[:-k])]
    outcomes = {}
    for kind in ("original", "turned"):
        folder = tmp_path / kind
        folder.mkdir()
        for m in originals:
            out = m if kind == "original" else replace(turned_zxy(m), unit_m=None, up_axis=None)
            bvh.save(out, folder / f"{m.name}.bvh")
        with Library.open(tmp_path / f"lib_{kind}", create=True) as lib:
            res = ingest(lib, [folder], jobs=1)
            assert res.ingested == len(originals) and not res.failed
            doc = validate(lib, top=1)
            angles = lib.skeleton("02_06")["angles"]
        # one representation per joint: the turned take's converted joints are stored in
        # the angles MoM solves in (docs/store.md)
        assert (angles["smsr"] == "file channels") == (kind == "original")
        assert (len(angles["converted_joints"]) > 25) == (kind == "turned")
        assert doc["summary"]["n"] == len(originals)
        outcomes[kind] = {r["name"]: (r["predicted_from"] or {}).get("name") for r in doc["rows"]}
    simulated = sum(v is not None for v in outcomes["original"].values())
    assert outcomes["turned"] == outcomes["original"] and simulated >= 3


def test_conditioned_angles_do_not_depend_on_the_rest_frames(pair):
    """The angles MoM uses for a converted joint (relative to the motion's mean posture,
    about its principal axes) are those of the original file converted the same way: the
    turn of a rest frame drops out (up to the sign of an axis).  So on a turned file MoM
    solves the original's motion in these angles, never in CMU's channels (docs/mom.md)."""
    motion, turned = pair
    ct = condition(turned)
    co = condition(motion, joints=ct.joints)
    assert co.joints == ct.joints and len(ct.joints) >= 25
    for c, ch in enumerate(co.internal.channels):
        if ch.joint in ct.joints and ch.kind == "rotation":
            a = co.internal.values[:, c]
            b = ct.internal.values[:, ct.internal.channel_index(ch.name)]
            assert min(np.abs(a - b).max(), np.abs(a + b).max()) < 1e-7, ch.name
    # from_file is the inverse of to_file
    np.testing.assert_allclose(ct.from_file(turned.values), ct.internal.values, atol=1e-9)
    moved = ct.internal.values[::50] + 3.0
    np.testing.assert_allclose(ct.from_file(ct.to_file(moved)), moved, atol=1e-8)


def test_the_walk_row_differs_by_the_strings_of_other_angles(data_dir):
    """The validation row 02_01_cut (hidden) predicted from 02_01 (the same walk 0.1 s
    longer): MoM adapts the CMU file (fixed-root).  Its solution, read in the angles MoM
    uses on the turned file, stays inside their ROM but changes strings of those angles:
    the structure MoM keeps there is another one, so the constraint sets differ and the
    turned file's outcome may too (docs/mom.md, "Why a turned file can differ")."""
    from analysis import DEFAULT_PARAMS, structures_from_motion

    walk, _ = with_units(load(data_dir / "cmu" / "bvh" / "02" / "02_01.bvh"))
    walk = walk.drop_frames(1)
    cut = replace(walk, values=walk.values[:-12], times=walk.times[:-12])
    goal_task = task_frame(cut).to_task(forward_kinematics(cut.skeleton, cut.values[-1:]).position("RightHand")[0])
    goal = task_frame(walk).to_world(goal_task)
    result = mom(walk, goal, mode="fixed-root")
    assert result.report["hand_error_m"] < 1e-3
    cond = condition(walk, joints=ill_conditioned(turned_zxy(walk)))
    inner = cond.from_file(result.motion.values)
    rom = cond.rom_limits(rom_limits(walk))
    cols = [cond.internal.channel_index(n) for n in result.report["constrained_channels"]]
    assert rom.excess(inner)[cols].max() == 0.0
    eps = np.full(cond.internal.n_channels, DEFAULT_PARAMS.eps_dx)  # constrained: rotations only
    assert all(cond.internal.channels[c].kind == "rotation" for c in cols)
    names = [cond.internal.channels[c].name for c in cols]
    before = structures_from_motion(cond.internal.values[:, cols], walk.times, names=names,
                                    params=DEFAULT_PARAMS, eps_dx=eps[cols])
    after = structures_from_motion(inner[:, cols], walk.times, names=names, params=DEFAULT_PARAMS,
                                   eps_dx=eps[cols])
    changed = [a.name for a, b in zip(before, after) if a.string != b.string]
    assert len(changed) >= 3, changed
    # in CMU's own channels the same solution keeps every string (MoM's guarantee)
    assert all(result.report["strings_equal"].values())


def test_retarget_output_of_a_turned_file_is_checked_in_moms_angles(data_dir, tmp_path):
    """``retarget -o`` on a converted file: MoM keeps the strings of its reference-relative
    angles, so the written file is read back and checked in those angles (the file's own
    ZXY channels near gimbal lock change strings, and were refused before).  A file that
    breaks one of those strings is still caught."""
    import json

    from click.testing import CliRunner

    from analysis import DEFAULT_PARAMS, structures_from_motion
    from store.cli import main
    from store.simulate._retarget import check_written

    walk, _ = with_units(load(data_dir / "cmu" / "bvh" / "02" / "02_01.bvh"))
    path = tmp_path / "walk_zxy.bvh"
    bvh.save(replace(turned_zxy(walk.drop_frames(1)), unit_m=None, up_axis=None), path)
    out = tmp_path / "out.bvh"
    res = CliRunner().invoke(main, ["retarget", str(path), "--offset", "0", "0", "0.05", "--mode", "fixed-root",
                                    "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["angles"]["converted_joints"] and doc["file_check"]["strings_equal"]
    assert doc["file_check"]["angles"] == "reference-relative angles of the converted joints (as MoM and the library)"
    source, _ = with_units(load(path))
    written = load(out)
    names = doc["constrained_channels"]
    eps = np.full(len(names), DEFAULT_PARAMS.eps_dx)

    def strings(motion, values):
        cols = [motion.channel_index(n) for n in names]
        return [c.string for c in structures_from_motion(values[:, cols], source.times, params=DEFAULT_PARAMS,
                                                         eps_dx=eps)]
    # the file's own channels do change strings: the old check refused every such file
    assert strings(source, written.values) != strings(source, source.values)
    # a bump on one of MoM's angles is caught: on the constrained angle whose string has
    # the fewest segments, 10 deg up and back down over 100 frames
    cond = condition(source)
    inner = cond.from_file(written.values)
    kept = strings(cond.internal, inner)
    assert kept == strings(cond.internal, cond.internal.values)
    name = names[int(np.argmin([len(k) for k in kept]))]
    c = cond.internal.channel_index(name)
    inner[100:200, c] += 10.0 * np.sin(np.linspace(0, np.pi, 100))
    bumped = tmp_path / "bumped.bvh"
    bvh.save(written.with_values(cond.to_file(inner)), bumped)
    check = check_written(bumped, source, doc)
    assert check["changed"] == [name]


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_numpy_euler_and_rotation_vectors_equal_scipys(order):
    """The reference-relative angles and principal axes are computed without scipy (ingest
    does not import scipy.spatial for them): scipy's as_euler/as_rotvec are the oracle,
    and near and at gimbal lock the angles still give back the matrix."""
    import warnings

    from scipy.spatial.transform import Rotation

    from retarget.modification._conditioning import _tait_bryan, rotvec_from_matrix

    mats = Rotation.random(5000, random_state=7).as_matrix()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        expected = Rotation.from_matrix(mats).as_euler(order, degrees=True)
    np.testing.assert_allclose(_tait_bryan(mats, order), expected, atol=1e-9)
    np.testing.assert_allclose(rotvec_from_matrix(mats), Rotation.from_matrix(mats).as_rotvec(), atol=1e-12)
    rng = np.random.default_rng(3)
    mid = rng.choice([90.0, -90.0], 500) + rng.normal(0.0, 1e-7, 500)
    for middle in (mid, np.sign(mid) * 90.0):
        angles = np.column_stack([rng.uniform(-180, 180, 500), middle, rng.uniform(-180, 180, 500)])
        m = Rotation.from_euler(order, angles, degrees=True).as_matrix()
        back = Rotation.from_euler(order, _tait_bryan(m, order), degrees=True).as_matrix()
        assert np.abs(back - m).max() < 1e-11
