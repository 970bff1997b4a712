"""Support and stance-window MoM, checked from the written file, not from MoM's report.

Hand position, foot positions and the COM come from pybvh's FK of the BVH MoM's output
is written to; strings from ``tests/naive.py``'s SMSR of the file read back by the
naive reader; balance from the naive Dempster COM and base of support in
``tests/naive.py``; ROM from the limit table.

01_08 (CMU subject 1, a playground motion) moves both feet (2.5 and 2.8 m) and ends
with the right toe still for 0.23 s: a final stance window.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pybvh
import pytest
from naive import naive_margins, naive_smsr, read_bvh_motion

from analysis import RetargetError
from retarget import forward_kinematics, mom, out_of_balance, rom_limits, task_frame, with_units
from retarget.modification._stance import final_contact_start, longest_final_still
from store.formats import bvh, load

BACKWARD = np.array([-0.3, 0.0, 0.0])


def _pybvh(path):
    ref = pybvh.read_bvh_file(str(path))
    return ref.node_positions(), [n.name for n in ref.nodes]


def _written(result, tmp_path, name):
    path = tmp_path / f"{name}.bvh"
    bvh.save(result.motion, path)
    return path


def _check_file(motion, result, goal, path, source_path=None, first=0):
    """Hand, strings, ROM and balance of the written file, recomputed here."""
    unit = motion.unit_m
    rep = result.report
    pos, names = _pybvh(path)
    assert np.linalg.norm(pos[-1, names.index("RightHand")] - goal) * unit < 1e-3
    cols, values, _ = read_bvh_motion(path)
    assert cols == list(motion.channel_names)
    for n in rep["constrained_channels"]:
        c = cols.index(n)
        assert naive_smsr(values[:, c], motion.times)[0] == naive_smsr(motion.column(n), motion.times)[0], n
    rom = rom_limits(motion)
    rot = [c for c, ch in enumerate(motion.channels) if ch.kind == "rotation" and ch.joint != "Hips"]
    assert rom.excess(values)[rot].max() <= 1e-6
    # balance by the test's own Dempster COM and base of support (SPEC's criterion)
    if source_path is not None:
        pos_in, _ = _pybvh(source_path)
        pos_in = pos_in[first:]
    else:
        pos_in = forward_kinematics(motion.skeleton, motion.values)
        pos_in = np.stack([pos_in.position(n if not n.startswith("EndSite") else n[7:] + "_EndSite")
                           for n in names], axis=1)
    m_in = naive_margins(pos_in, names, motion.fps, unit_m=unit)
    m_out = naive_margins(pos, names, motion.fps, unit_m=unit)
    ok = np.isfinite(m_in) & np.isfinite(m_out)
    lost = out_of_balance(m_in[ok], m_out[ok], 0.01)
    return values, pos, names, int(lost.sum())


@pytest.fixture(scope="module")
def m0108(data_dir):
    motion, _ = with_units(load(data_dir / "cmu" / "bvh" / "01" / "01_08.bvh"))
    return motion.drop_frames(1)


@pytest.fixture(scope="module")
def stance(m0108):
    tf = task_frame(m0108)
    hand = tf.to_task(forward_kinematics(m0108.skeleton, m0108.values[-1:]).position("RightHand")[0])
    goal = tf.to_world(hand + BACKWARD)
    return goal, mom(m0108, goal)


def test_the_stance_window_is_found_independently(m0108):
    """The test's own search: the longest final interval where a toe stays within 2 cm
    of its position at the interval start, inside the toe's final floor contact."""
    pos = forward_kinematics(m0108.skeleton, m0108.values)
    unit = m0108.unit_m
    best = None
    for toe in ("LeftToeBase", "RightToeBase"):
        p = pos.position(toe) * unit
        assert np.linalg.norm(p - p[0], axis=1).max() > 0.02     # no foot still all along
        for w in range(len(p) - 1, -1, -1):
            if np.linalg.norm(p[w:] - p[w], axis=1).max() > 0.02:
                continue
            if best is None or w < best[1]:
                best = (toe, w)
    assert best[0] == "RightToeBase"
    p = pos.position("RightToeBase") * unit
    w, drift = longest_final_still(p, 0, 0.02)
    assert w <= best[1] + 0 and drift <= 0.02
    assert final_contact_start(np.array([True, False, True, True])) == 2
    assert final_contact_start(np.array([True, True, False])) is None


def test_stance_window_result_from_the_file(stance, m0108, data_dir, tmp_path):
    goal, result = stance
    rep = result.report
    assert rep["mode"] == "stance-window", rep["mode_reason"]
    sw = rep["stance_window"]
    w = sw["start_frame"] - m0108.first_frame
    assert sw["foot"] == "RightToeBase" and sw["end_frame"] == m0108.first_frame + m0108.n_frames - 1
    assert sw["start_s"] == pytest.approx(m0108.times[w]) and sw["end_s"] == pytest.approx(m0108.times[-1])
    assert sw["end_s"] - sw["start_s"] >= 1 / 6 - 1e-9
    path = _written(result, tmp_path, "stance")
    values, pos, names, lost = _check_file(m0108, result, goal, path,
                                           source_path=data_dir / "cmu" / "bvh" / "01" / "01_08.bvh", first=1)
    assert lost == 0
    # every frame before the window is the recording, number for number; the window
    # starts on the recorded frame (x_hat(t_w) = x(t_w), the root to the writer's precision)
    np.testing.assert_array_equal(values[:w], m0108.values[:w])
    assert np.abs(values[w] - m0108.values[w]).max() <= 1e-6
    # the stance toe over the window, from pybvh: within 2 cm of its start, on its
    # recorded path, and the drift the report gives
    toe = pos[w:, names.index("RightToeBase")] * m0108.unit_m
    drift = np.linalg.norm(toe - toe[0], axis=1).max()
    assert drift <= 0.02 and drift == pytest.approx(sw["foot_drift_m"], abs=1e-6)
    rec, _ = _pybvh(data_dir / "cmu" / "bvh" / "01" / "01_08.bvh")
    assert np.abs(rec[1 + w:, names.index("RightToeBase")] - pos[w:, names.index("RightToeBase")]).max() \
        * m0108.unit_m < 1e-5
    # legs free and root derived inside the window
    hips = [c for c, ch in enumerate(m0108.channels) if ch.joint == "Hips"]
    assert np.abs(values[w:, hips] - m0108.values[w:, hips]).max() > 1e-3
    assert any(n.startswith("RightLeg.") for n in rep["constrained_channels"])


def test_support_mode_from_the_file(m0108, tmp_path):
    """Support mode proper (a window of 01_08's end with the right toe still): support
    toe on its recorded pose, hand, strings, ROM and balance from the file."""
    sub = m0108.drop_frames(m0108.n_frames - 28)
    assert sub.duration >= 1 / 6
    tf = task_frame(sub)
    hand = tf.to_task(forward_kinematics(sub.skeleton, sub.values[-1:]).position("RightHand")[0])
    goal = tf.to_world(hand + [-0.05, 0.0, 0.0])
    result = mom(sub, goal)
    assert result.report["mode"] == "support" and result.report["support"] == "RightToeBase"
    path = _written(result, tmp_path, "support")
    _, pos, names, lost = _check_file(sub, result, goal, path)
    assert lost == 0
    rec = forward_kinematics(sub.skeleton, sub.values).position("RightToeBase")
    assert np.abs(pos[:, names.index("RightToeBase")] - rec).max() * sub.unit_m < 1e-5


def test_a_window_too_short_falls_back_to_fixed_root(data_dir):
    """02_03 ends with its stillest toe settled for 0.04 s only: fixed-root, and why."""
    motion, _ = with_units(load(data_dir / "cmu" / "bvh" / "02" / "02_03.bvh"))
    motion = motion.drop_frames(1)
    tf = task_frame(motion)
    hand = tf.to_task(forward_kinematics(motion.skeleton, motion.values[-1:]).position("RightHand")[0])
    try:
        result = mom(motion, tf.to_world(hand + [0.0, 0.05, 0.0]))
    except RetargetError as e:
        message = str(e)
        assert "infeasible" in message
        return
    rep = result.report
    assert rep["mode"] == "fixed-root"
    assert "shorter than eps_time" in rep["mode_reason"] and "stance_window" not in rep


def test_window_settings_off_is_fixed_root(m0108):
    from retarget import MoMSettings

    sub = replace(m0108, values=m0108.values[-300:].copy(), times=m0108.times[:300].copy())
    tf = task_frame(sub)
    hand = tf.to_task(forward_kinematics(sub.skeleton, sub.values[-1:]).position("RightHand")[0])
    try:
        rep = mom(sub, tf.to_world(hand + [0.0, 0.0, 0.05]), settings=MoMSettings(stance_window=False)).report
    except RetargetError:
        return
    assert rep["mode"] == "fixed-root" and "stance window" not in rep["mode_reason"]


def test_frames_before_the_window_keep_the_recordings_balance(m0108):
    """An output whose frames before the stance window are the recording's, number for
    number, has no frame out of balance there, and its window frames are judged on the
    recording's floor.  The output: 01_08's last 2.5 s with the body 4 cm lower from five
    frames into the window (feet through the floor; the COM and the feet's floor
    projections unchanged).  Before the fix, the contact rule re-estimated the floor from
    the output: the lowered window dragged the floor down under the frames up to 1 s
    before it, their feet no longer touched, and 80 unchanged frames counted as out of
    balance.  Oracle: the naive COM and base of support (tests/naive.py), the prefix on
    the recording, the window on the output with the recording's floor and rest heights."""
    from types import SimpleNamespace

    from analysis import DEFAULT_PARAMS, structures_from_motion
    from retarget.body._balance import BalanceModel
    from retarget.modification._setup import (
        DEFAULT_SETTINGS,
        Request,
        Whole,
        eps_per_channel,
        find_window,
    )
    from retarget.modification._verify import verify

    m = m0108.drop_frames(m0108.n_frames - 300)
    pose = forward_kinematics(m.skeleton, m.values)
    bal = BalanceModel(m)
    window, _ = find_window(m, pose, bal, bal.feet(), 0.02, DEFAULT_PARAMS)
    w = window.start
    out = m.values.copy()
    out[w + 5:, m.channel_names.index("Hips.Yposition")] -= 0.04 / m.unit_m
    eps = eps_per_channel(m, DEFAULT_PARAMS)
    whole = Whole(motion=m, window=window, eps=eps, balance=bal, margins=bal.margins(pose), pose=pose,
                  structure=structures_from_motion(m.values, m.times, names=m.channel_names, params=DEFAULT_PARAMS,
                                                   eps_dx=eps), notes=(), feet_moved={})
    sub = m.drop_frames(w)
    arm = [c for c, ch in enumerate(m.channels) if ch.joint.startswith("RightArm")]
    plan = SimpleNamespace(motion=sub, columns=arm, whole=whole, structure=whole.structure, margins_in=whole.margins[w:],
                           request=Request(), balance=BalanceModel(sub), rom=rom_limits(m), eps=eps,
                           settings=DEFAULT_SETTINGS, chain=SimpleNamespace(free_points=[]),
                           pose_in=forward_kinematics(sub.skeleton, sub.values), effector="RightHand",
                           target=np.zeros(3), event=-1, forms=None)
    check = verify(plan, out[w:])
    # the naive oracle, on pybvh-named positions
    names = [j.name for j in m.skeleton.joints] + [f"EndSite{j.name}" for j in m.skeleton.joints if j.end_site is not None]
    fk_out = forward_kinematics(m.skeleton, out)

    def stack(p):
        return np.stack([p.position(n if not n.startswith("EndSite") else n[7:] + "_EndSite") for n in names], axis=1)
    pos_in, pos_out = stack(pose), stack(fk_out)
    np.testing.assert_array_equal(pos_out[:w], pos_in[:w])
    m_in = naive_margins(pos_in, names, m.fps, unit_m=m.unit_m)
    m_out = naive_margins(pos_out, names, m.fps, unit_m=m.unit_m, scene_from=pos_in)
    m_out[:w] = m_in[:w]                 # the recording's frames, the recording's balance
    lost = out_of_balance(np.nan_to_num(m_in, nan=-np.inf), np.nan_to_num(m_out, nan=-np.inf), 0.01)
    assert lost.sum() == 0
    assert check["frames_out_of_balance"] == 0 and check["balance_deficit"] == 0.0
    # and the margins the check judges by are the oracle's, frame by frame (metres; no
    # foot touching: -inf in the model, NaN in the oracle)
    kept = bal.margins_kept(fk_out, pose, w) * m.unit_m
    assert np.array_equal(np.isfinite(kept), np.isfinite(m_out))
    np.testing.assert_allclose(kept[np.isfinite(kept)], m_out[np.isfinite(m_out)], atol=1e-9)
    # the old rule (the output's own floor) is what counted the unchanged frames
    naive_old = naive_margins(pos_out, names, m.fps, unit_m=m.unit_m)
    old = out_of_balance(np.nan_to_num(m_in, nan=-np.inf), np.nan_to_num(naive_old, nan=-np.inf), 0.01)
    assert old[:w].sum() > 40
