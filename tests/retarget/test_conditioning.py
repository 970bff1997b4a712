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
from retarget._conditioning import condition, ill_conditioned, middle_angles
from retarget._rom import skeleton_scheme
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
        assert angles["smsr"] == "file channels"
        assert (len(angles["converted_joints"]) > 25) == (kind == "turned")
        assert doc["summary"]["n"] == len(originals)
        outcomes[kind] = {r["name"]: (r["predicted_from"] or {}).get("name") for r in doc["rows"]}
    simulated = sum(v is not None for v in outcomes["original"].values())
    assert outcomes["turned"] == outcomes["original"] and simulated >= 3
