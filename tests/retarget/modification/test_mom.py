"""MoM (docs/mom.md) on the paper's experiment: 02_06 and six targets 30 cm away.

Each of the six targets (up, down, forward, backward, left, right in the task frame)
must succeed with every constraint verified independently here (hand error by
pybvh's FK of the written BVH, ROM from the limits, balance from the body model,
strings by re-running SMSR) or fail with a reason that is shown to be right.
The six runs are computed once per module.
"""

from __future__ import annotations

import json

import numpy as np
import pybvh
import pytest
from click.testing import CliRunner

from analysis import DEFAULT_PARAMS, RetargetError, structures_from_motion
from retarget import (
    base_of_support,
    body_model,
    center_of_mass,
    forward_kinematics,
    mom,
    out_of_balance,
    rom_limits,
    task_frame,
    with_units,
)
from store.formats import bvh, load

DIRS = {"up": (0, 0, 1), "down": (0, 0, -1), "forward": (1, 0, 0), "backward": (-1, 0, 0),
        "left": (0, 1, 0), "right": (0, -1, 0)}


@pytest.fixture(scope="module")
def m0206(data_dir):
    motion, _ = with_units(load(data_dir / "cmu" / "bvh" / "02" / "02_06.bvh"))
    return motion.drop_frames(1)  # the converter's T-pose


@pytest.fixture(scope="module")
def frame(m0206):
    return task_frame(m0206)


@pytest.fixture(scope="module")
def final_task(m0206, frame):
    return frame.to_task(forward_kinematics(m0206.skeleton, m0206.values[-1:]).position("RightHand")[0])


@pytest.fixture(scope="module")
def six(m0206, frame, final_task):
    out = {}
    for label, d in DIRS.items():
        goal = frame.to_world(final_task + 0.3 * np.array(d, dtype=float))
        try:
            out[label] = (goal, mom(m0206, goal))
        except RetargetError as e:
            out[label] = (goal, e)
    return out


def _file_strings_kept(motion, result, tmp_path):
    """The BVH as written, read back by the naive reader: naive SMSR of every constrained
    channel gives the source's string."""
    from naive import naive_smsr, read_bvh_motion

    path = tmp_path / "out.bvh"
    bvh.save(result.motion, path)
    cols, values, _ = read_bvh_motion(path)
    for n in result.report["constrained_channels"]:
        assert naive_smsr(values[:, cols.index(n)], motion.times)[0] == naive_smsr(motion.column(n), motion.times)[0], n


def _independent_checks(motion, result, goal):
    """Every constraint recomputed from the output alone."""
    out = result.motion
    rep = result.report
    unit = motion.unit_m
    assert out.values.shape == motion.values.shape and out.fps == motion.fps
    assert out.skeleton is motion.skeleton
    pose_out = forward_kinematics(out.skeleton, out.values)
    assert np.linalg.norm(pose_out.position("RightHand")[-1] - goal) * unit < 1e-3
    rom = rom_limits(motion)
    rot = [c for c, ch in enumerate(motion.channels) if ch.kind == "rotation" and ch.joint != "Hips"]
    assert rom.excess(out.values)[rot].max() <= 1e-6
    body = body_model(motion.skeleton)
    pose_in = forward_kinematics(motion.skeleton, motion.values)
    m_in = base_of_support(body, pose_in, "Y", unit_m=unit).margin(center_of_mass(body, pose_in))
    m_out = base_of_support(body, pose_out, "Y", unit_m=unit).margin(center_of_mass(body, pose_out))
    assert not out_of_balance(m_in, m_out, 0.01 / unit).any()
    cols = [motion.channel_index(n) for n in rep["constrained_channels"]]
    s_in = structures_from_motion(motion.values[:, cols], motion.times, params=DEFAULT_PARAMS)
    s_out = structures_from_motion(out.values[:, cols], motion.times, params=DEFAULT_PARAMS)
    assert [a.string for a in s_in] == [b.string for b in s_out]
    # channels MoM does not constrain are untouched (fixed-root: the root too)
    other = [c for c in range(motion.n_channels) if c not in cols]
    np.testing.assert_array_equal(out.values[:, other], motion.values[:, other])
    # the report says the same
    assert rep["hand_error_m"] < 1e-3 and rep["rom_max_excess_deg"] <= 1e-6
    assert rep["frames_out_of_balance"] == 0 and all(rep["strings_equal"].values())


@pytest.mark.parametrize("label", list(DIRS))
def test_paper_experiment_six_targets(six, m0206, label, tmp_path):
    goal, result = six[label]
    if isinstance(result, RetargetError):
        _refusal_is_shown(m0206, result, goal)
    else:
        _independent_checks(m0206, result, goal)
        _file_strings_kept(m0206, result, tmp_path)


def _refusal_is_shown(motion, err, goal):
    """A refused target, checked without trusting MoM's diagnosis (02_06 "down").

    What is shown (the test's own solver, FK, COM and base of support):

    1. The final-value intervals MoM kept (``err.final_bounds``: structure, ROM on every
       frame, the repairs' tightening) do *not* make the target unreachable: a
       multi-start bounded least-squares over them puts the hand on the target (to
       1e-6 m; at least 3 of 6 starts with the final frame's COM inside its base of
       support).  So the refusal is neither "out of reach" nor the structure bounds:
       MoM must say ``reason == "balance"`` and name the frames.  MoM's closest
       posture (``err.closest_final``) is inside those intervals and its FK is the
       reported closest point, 10 cm from the target.
    2. Those reaching postures, continued to whole motions by the test's own
       trajectory model (:func:`_offset_trajectory`: boundary frames kept, each
       segment's symbol step kept, every frame inside the ROM, smallest change), each
       lose the static balance of some frames (36 to 873 of 2235 here; SPEC's rule: a
       frame that was inside its base of support stays inside, one that was outside
       goes at most 1 cm further).

    Not proven: that no motion at all keeps the balance.  The balance of the frames
    before the last is a non-convex constraint on the whole trajectory; MoM linearises
    it and the test samples reaching postures and one trajectory for each, so both
    are evidence for that part, not a proof (docs/mom.md, "Infeasible targets").
    The strings are not what refuses it (measured when this test was written, not
    re-run here because Eq. 7's ROM QPs take seconds): MoM's own Eq. 7 trajectories
    to 8 such postures kept every string for 2 of them, which still lost 311 and 345
    frames.
    """
    from naive import naive_smsr
    from scipy.optimize import least_squares

    unit = motion.unit_m
    assert err.reason == "balance" and "out of balance" in str(err)
    assert err.closest_distance_m > 1e-3
    assert np.linalg.norm(err.closest_world - goal) * unit == pytest.approx(err.closest_distance_m)
    assert err.balance_frames and any("COM at the edge of the base of support in frame" in lim
                                      for lim in err.limits)
    names = list(err.final_bounds)
    cols = [motion.channel_index(n) for n in names]
    lo = np.array([err.final_bounds[n][0] for n in names])
    hi = np.array([err.final_bounds[n][1] for n in names])
    x_end = motion.values[-1]
    assert np.all(lo <= x_end[cols]) and np.all(x_end[cols] <= hi)
    sk = motion.skeleton
    closest = np.array([err.closest_final[n] for n in names])
    assert np.all(lo - 1e-9 <= closest) and np.all(closest <= hi + 1e-9)
    v = x_end.copy()
    v[cols] = closest
    np.testing.assert_allclose(forward_kinematics(sk, v[None, :]).position("RightHand")[0], err.closest_world,
                               atol=1e-3 / unit)
    body = body_model(sk)

    def margins(values):
        pose = forward_kinematics(sk, values)
        return base_of_support(body, pose, "Y", unit_m=unit).margin(center_of_mass(body, pose))

    def hand_residual(x):
        v = x_end.copy()
        v[cols] = x
        return (forward_kinematics(sk, v[None, :]).position("RightHand")[0] - goal) * unit

    m_in = margins(motion.values)
    smsr = [naive_smsr(motion.values[:, c], motion.times) for c in cols]
    rom = rom_limits(motion)
    rng = np.random.default_rng(0)
    lost = []
    for k in range(6):
        start = np.clip(x_end[cols] + rng.normal(0.0, 10.0, len(cols)) * (k > 0), lo, hi)
        fit = least_squares(hand_residual, start, bounds=(lo, hi + 1e-12))
        assert np.linalg.norm(fit.fun) < 1e-6, "the final posture alone reaches the target"
        out = motion.values.copy()
        for i, c in enumerate(cols):
            change = _offset_trajectory(motion.values[:, c], motion.times, fit.x[i], rom.lower[c], rom.upper[c],
                                        smsr[i])
            if change is None:
                break  # no trajectory to this final value inside the ROM on every frame
            out[:, c] += change
        else:
            m_out = margins(out)
            if rom.excess(out)[cols].max() > 1e-6 or m_out[-1] < 0:
                continue  # leaves the ROM, or the final frame itself is out: not a motion MoM may choose
            lost.append(int(out_of_balance(m_in, m_out, 0.01 / unit).sum()))
    assert len(lost) >= 3, lost
    assert min(lost) > 0, lost  # every reaching motion loses the balance of some frames


def _offset_trajectory(x, t, final, lower, upper, smsr):
    """The test's own trajectory model: ``x + c(t)`` with ``c`` piecewise linear in time
    between the naive-SMSR boundary frames, ``c = 0`` at the start and ``final - x[-1]``
    at the end, every segment's step still ``>= 1`` (U), ``<= -1`` (D) or inside
    ``(-1, 1)`` (S), every frame inside ``[lower, upper]``; the smallest total step
    change (an LP; the ROM rows of the frames that leave the ROM are added until none
    does).  ``smsr``: ``naive_smsr(x, t)``.  Returns the change per frame, or None
    when there is none."""
    from scipy.optimize import linprog
    from scipy.sparse import coo_matrix, hstack, vstack

    string, b = smsr
    n = len(string)
    # variables: the offsets c_1..c_n at the boundary frames (c_0 = 0), then u_1..u_n >= |step change|
    rows, cols, vals = [], [], []
    for i in range(n):
        k = np.arange(b[i], b[i + 1] + (i == n - 1))
        r = (t[k] - t[b[i]]) / (t[b[i + 1]] - t[b[i]])
        for col, w in ((i - 1, 1 - r), (i, r)):
            if col >= 0:
                rows += list(k)
                cols += [col] * len(k)
                vals += list(w)
    to_frames = coo_matrix((vals, (rows, cols)), shape=(len(x), n)).tocsr()
    diff = coo_matrix((np.r_[np.ones(n), -np.ones(n - 1)],
                       (np.r_[np.arange(n), np.arange(1, n)], np.r_[np.arange(n), np.arange(n - 1)])),
                      shape=(n, n)).tocsr()          # step change delta = diff @ c
    step = np.diff(x[b])
    eps = 1.0 - 1e-6
    sym = np.array(list(string))
    lo = np.select([sym == "U", sym == "S"], [eps - step, -eps - step], -np.inf)
    hi = np.select([sym == "D", sym == "S"], [-eps - step, eps - step], np.inf)
    eye, zero = coo_matrix(np.eye(n)), coo_matrix((n, n))
    steps = vstack([hstack([diff, -eye]), hstack([-diff, -eye]), hstack([-diff, zero]), hstack([diff, zero])]).tocsr()
    b_steps = np.concatenate([np.zeros(2 * n), -lo, hi])
    keep = np.isfinite(b_steps)
    steps, b_steps = steps[keep], b_steps[keep]
    bounds = [(None, None)] * (n - 1) + [(final - x[-1], final - x[-1])] + [(0, None)] * n
    rom_rows = np.zeros(len(x), dtype=bool)
    for _ in range(20):
        frames = to_frames[rom_rows]
        pad = coo_matrix((frames.shape[0], n))
        a_ub = vstack([steps, hstack([frames, pad]), hstack([-frames, pad])]).tocsr()
        b_ub = np.concatenate([b_steps, upper - x[rom_rows], x[rom_rows] - lower])
        res = linprog(np.r_[np.zeros(n), np.ones(n)], A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
        if res.status != 0:
            return None
        change = to_frames @ res.x[:n]
        out = x + change
        leave = (out > upper + 1e-9) | (out < lower - 1e-9)
        if not leave.any():
            return change
        rom_rows |= leave
    return None

def test_most_targets_succeed(six):
    ok = [k for k, (_, r) in six.items() if not isinstance(r, RetargetError)]
    assert len(ok) >= 5, ok


def test_0206_has_no_still_foot_so_fixed_root(six):
    _, result = six["forward"]
    rep = result.report
    assert rep["mode"] == "fixed-root" and rep["requested_mode"] == "support"
    assert "moves 6.0 cm" in rep["mode_reason"] and "fixed-root" in rep["mode_reason"]
    assert rep["feet_movement_m"]["LeftToeBase"] == pytest.approx(0.0598, abs=1e-3)


def test_report_interface(six):
    _, result = six["forward"]
    rep = result.report
    for key in ("source", "effector", "unit_m", "target_world", "target_world_m", "hand_error_m",
                "rom_max_excess_deg", "rom_worst_channel", "frames_out_of_balance", "com_margin_min_m",
                "constrained_channels", "strings_equal", "solver", "time_s", "output"):
        assert key in rep
    assert set(rep["strings_equal"]) == set(rep["constrained_channels"])
    assert {"status", "iterations", "eq6_objective", "eq7_objective"} <= set(rep["solver"])
    assert rep["solver"]["eq6_objective"] > 0 and rep["solver"]["eq7_objective"] > 0
    assert rep["effector"] == "RightHand"
    np.testing.assert_allclose(np.array(rep["target_world_m"]), np.array(rep["target_world"]) * rep["unit_m"])
    json.dumps(rep, default=float)


def test_written_bvh_reaches_target_in_pybvh(six, m0206, tmp_path):
    goal, result = six["left"]
    path = tmp_path / "left.bvh"
    bvh.save(result.motion, path)
    ref = pybvh.read_bvh_file(str(path))
    names = [n.name for n in ref.nodes]
    hand = ref.node_positions()[-1, names.index("RightHand")]
    assert np.linalg.norm(hand - goal) * m0206.unit_m < 1e-3
    assert ref.frame_time == pytest.approx(1.0 / m0206.fps, rel=1e-4)
    back = bvh.load(path)
    assert back.channel_names == m0206.channel_names and back.n_frames == m0206.n_frames
    # the strings survive the file's 6-decimal rounding too
    cols = [m0206.channel_index(n) for n in result.report["constrained_channels"]]
    s_in = structures_from_motion(m0206.values[:, cols], m0206.times)
    s_back = structures_from_motion(back.values[:, cols], back.times)
    assert [a.string for a in s_in] == [b.string for b in s_back]


def _written_pose_tolerance(motion, joint):
    """How far the writer's rounding (every value to 6 decimals, h = 5e-7) can move a
    joint that MoM keeps on its recorded pose: the root translation by sqrt(3) h, and
    each rotation channel on the path by h (in radians) times the joint's distance from
    the root (an upper bound on the lever); the rotation by h per channel."""
    sk = motion.skeleton
    h = 0.5e-6
    path, j = [], sk.index(joint)
    while j >= 0:
        path.append(j)
        j = sk.joints[j].parent
    reach = sum(float(np.linalg.norm(sk.joints[k].offset)) for k in path)
    n_rot = sum(sum(ch.endswith("rotation") for ch in sk.joints[k].channels) for k in path)
    return np.sqrt(3) * h + n_rot * np.radians(h) * reach, n_rot * np.radians(h)


def test_support_mode_keeps_support_joint_and_derives_root(m0206, frame, final_task):
    # 02_06's feet move; an explicit support joint still keeps its recorded world pose
    goal = frame.to_world(final_task + [0.3, 0.0, 0.0])
    result = mom(m0206, goal, support="LeftToeBase")
    rep = result.report
    assert rep["mode"] == "support" and rep["support"] == "LeftToeBase"
    pose_in = forward_kinematics(m0206.skeleton, m0206.values)
    pose_out = forward_kinematics(m0206.skeleton, result.motion.values)
    s = pose_in.index("LeftToeBase")
    pos_tol, rot_tol = _written_pose_tolerance(m0206, "LeftToeBase")
    assert np.abs(pose_out.positions[:, s] - pose_in.positions[:, s]).max() < pos_tol
    assert np.abs(pose_out.rotation(s) - pose_in.rotation(s)).max() < rot_tol
    # legs are free: both legs' channels are constrained, the root is derived
    assert any(n.startswith("LeftLeg.") for n in rep["constrained_channels"])
    assert any(n.startswith("RightLeg.") for n in rep["constrained_channels"])
    assert not any(n.startswith("Hips.") for n in rep["constrained_channels"])
    assert rep["hand_error_m"] < 1e-3 and all(rep["strings_equal"].values())
    assert rep["frames_out_of_balance"] == 0
    assert rep["free_foot_drift_m"] is not None


def test_far_target_is_out_of_reach_with_closest_point(m0206, frame, final_task):
    goal = frame.to_world(final_task + [2.0, 0.0, 0.0])
    with pytest.raises(RetargetError, match="infeasible: out of reach") as info:
        mom(m0206, goal)
    e = info.value
    assert e.reason == "reach"
    assert 1.0 < e.closest_distance_m < 2.0
    closer = frame.to_task(e.closest_world)
    assert closer[0] > final_task[0]  # it did move towards the target


def _chain_reach(skeleton, base, tip):
    """Longest distance ``tip`` can be from joint ``base`` (sum of the bone lengths between)."""
    j = skeleton.index(tip)
    b = skeleton.index(base)
    path = []
    while j != b:
        path.append(j)
        j = skeleton.joints[j].parent
        assert j >= 0, f"{base} is not an ancestor of {tip}"
    return sum(float(np.linalg.norm(skeleton.joints[k].offset)) for k in path)


def test_refused_far_target_is_beyond_every_chain(m0206, frame, final_task):
    """3 m from the hand: the test shows it infeasible itself.  Fixed-root keeps the
    root and legs as recorded, so the hand is at most the LowerBack->RightHand bone
    lengths from LowerBack's final position; support modes keep a toe on its recorded
    pose, so the hand is at most the toe->root->hand bone lengths from that toe."""
    sk = m0206.skeleton
    goal = frame.to_world(final_task + [3.0, 0.0, 0.0])
    pose = forward_kinematics(sk, m0206.values[-1:])
    unit = m0206.unit_m
    arm = _chain_reach(sk, "LowerBack", "RightHand")
    assert np.linalg.norm(goal - pose.position("LowerBack")[0]) > arm + 1e-6
    for toe in ("LeftToeBase", "RightToeBase"):
        legs = _chain_reach(sk, "Hips", toe) + _chain_reach(sk, "Hips", "RightHand")
        assert np.linalg.norm(goal - pose.position(toe)[0]) > legs + 1e-6
    with pytest.raises(RetargetError, match="infeasible") as info:
        mom(m0206, goal)
    assert info.value.closest_distance_m > (np.linalg.norm(goal - pose.position("LowerBack")[0]) - arm) * unit - 1e-6


def test_bad_input_is_one_clear_error(m0206):
    with pytest.raises(RetargetError, match="3 finite numbers"):
        mom(m0206, [1.0, 2.0])
    with pytest.raises(RetargetError, match="not a joint or End Site"):
        mom(m0206, [0.0, 0.0, 0.0], effector="Tail")
    with pytest.raises(RetargetError, match="mode must be"):
        mom(m0206, [0.0, 0.0, 0.0], mode="floating")
    bare = m0206.with_values(m0206.values, skeleton=None, channels=m0206.channels)
    with pytest.raises(RetargetError, match="needs a skeleton"):
        mom(bare, [0.0, 0.0, 0.0])


def test_cli_retarget_json_and_infeasible(data_dir, tmp_path):
    from store.cli import main

    src = str(data_dir / "cmu" / "bvh" / "02" / "02_06.bvh")
    out = tmp_path / "fwd.bvh"
    res = CliRunner().invoke(main, ["retarget", src, "--offset", "0.3", "0", "0", "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output[res.output.index("{"):])
    assert doc["output"] == str(out) and out.exists()
    assert doc["file_check"] == {"strings_equal": True, "changed": [], "not_in_file": [], "angles": "file channels"}
    assert doc["hand_error_m"] < 1e-3 and doc["frames_out_of_balance"] == 0
    assert all(doc["strings_equal"].values())
    np.testing.assert_allclose(np.array(doc["target_task_m"]) - np.array(doc["final_effector_task_m_original"]),
                               [0.3, 0, 0], atol=1e-9)
    # out of reach: an answer, not an error (docs/json.md): the closest posture is written, exit 3
    res = CliRunner().invoke(main, ["retarget", src, "--offset", "3", "0", "0", "-o", str(tmp_path / "x.bvh")])
    assert res.exit_code == 3
    assert "target not reachable" in res.output and "task frame" in res.output and (tmp_path / "x.bvh").exists()
    res = CliRunner().invoke(main, ["retarget", src, "-o", str(tmp_path / "y.bvh")])
    assert res.exit_code == 1 and "exactly one of --target" in res.output


def test_figure_6_of_the_six_variants(six, m0206, frame, final_task, tmp_path):
    from store.report import draw_retarget_figure, six_targets

    goals = six_targets(final_task, 0.3)
    rows = []
    for label, (_, r) in six.items():
        np.testing.assert_allclose(frame.to_world(goals[label]), six[label][0])
        ok = not isinstance(r, RetargetError)
        rows.append({"label": label, "target_task_m": goals[label], "result": r if ok else None,
                     "error": None if ok else r})
    for suffix in ("png", "svg"):
        out = draw_retarget_figure(m0206, frame, "RightHand", rows, tmp_path / f"fig6.{suffix}", slices=3)
        assert out.stat().st_size > 20_000
    assert (tmp_path / "fig6.png").read_bytes()[:4] == b"\x89PNG"
    assert "(c) down" in (tmp_path / "fig6.svg").read_text() or "down" in (tmp_path / "fig6.svg").read_text()


def test_auto_support_on_a_window_with_a_still_foot(m0206):
    from dataclasses import replace

    # 02_06 frames 720-1079 (3 s): the left toe stays within 2 cm, so support mode engages
    win = replace(m0206, values=m0206.values[720:1080].copy(), times=m0206.times[:360].copy())
    tf = task_frame(win)
    start = tf.to_task(forward_kinematics(win.skeleton, win.values[-1:]).position("RightHand")[0])
    result = mom(win, tf.to_world(start + [0.0, 0.0, 0.1]))
    rep = result.report
    assert rep["mode"] == "support" and rep["support"] == "LeftToeBase"
    assert rep["feet_movement_m"]["LeftToeBase"] < 0.02
    _independent_checks_support(win, result)


def _independent_checks_support(motion, result):
    rep = result.report
    pose_in = forward_kinematics(motion.skeleton, motion.values)
    pose_out = forward_kinematics(motion.skeleton, result.motion.values)
    s = pose_in.index(rep["support"])
    assert np.abs(pose_out.positions[:, s] - pose_in.positions[:, s]).max() < _written_pose_tolerance(
        motion, rep["support"])[0]
    root = [c for c, ch in enumerate(motion.channels) if ch.joint == "Hips"]
    assert np.abs(result.motion.values[:, root] - motion.values[:, root]).max() > 1e-3  # derived
    assert rep["hand_error_m"] < 1e-3 and rep["rom_max_excess_deg"] <= 1e-6
    assert rep["frames_out_of_balance"] == 0 and all(rep["strings_equal"].values())
    cols = [motion.channel_index(n) for n in rep["constrained_channels"]]
    s_in = structures_from_motion(motion.values[:, cols], motion.times)
    s_out = structures_from_motion(result.motion.values[:, cols], motion.times)
    assert [a.string for a in s_in] == [b.string for b in s_out]
    assert rep["free_foot_drift_m"] < 0.05


def test_cli_stores_a_variant_with_lib(samples_dir, tmp_path):
    from store import Library
    from store.cli import main

    lib = tmp_path / "lib"
    runner = CliRunner()
    assert runner.invoke(main, ["init", "--lib", str(lib)]).exit_code == 0
    res = runner.invoke(main, ["ingest", str(samples_dir / "02_06.bvh"), str(samples_dir / "02_01.bvh"),
                               "--lib", str(lib)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["retarget", "02_06", "--offset", "0.3", "0", "0", "--lib", str(lib),
                               "-o", str(tmp_path / "v.bvh"), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output[res.output.index("{"):])
    assert doc["variant"] is not None and "library percentiles" in doc["rom_source"]
    with Library.open(lib, read_only=True) as library:
        stored = library.load_motion(doc["variant"]["id"])
    assert stored.n_frames == 2235 and stored.channel_names[0] == "Hips.Xposition"


def test_world_target_frames_and_offsets(m0206, frame, final_task):
    from store.simulate import world_target

    hand = forward_kinematics(m0206.skeleton, m0206.values[-1:]).position("RightHand")[0]
    unit = m0206.unit_m
    g = world_target(m0206, "RightHand", target=None, offset=(0.0, 0.0, 0.3), frame="task")
    np.testing.assert_allclose(g["target_task_m"], final_task + [0, 0, 0.3], atol=1e-12)
    np.testing.assert_allclose(g["target_world"], frame.to_world(final_task + [0, 0, 0.3]), atol=1e-9)
    g = world_target(m0206, "RightHand", target=None, offset=(0.0, 0.3, 0.0), frame="world")
    np.testing.assert_allclose(g["target_world"], hand + [0, 0.3 / unit, 0], atol=1e-9)  # Y is up in the file
    assert g["target_task_m"][2] == pytest.approx(final_task[2] + 0.3, abs=1e-6)
    g = world_target(m0206, "RightHand", target=(1.0, 2.0, 3.0), offset=None, frame="world")
    np.testing.assert_allclose(g["target_world"] * unit, [1.0, 2.0, 3.0])
    with pytest.raises(Exception, match="exactly one"):
        world_target(m0206, "RightHand", target=(1, 2, 3), offset=(0, 0, 0), frame="task")


def test_cli_rom_file_is_enforced(data_dir, tmp_path):
    """A user ROM that forbids the move: the target becomes infeasible, naming the limit."""
    from store.cli import main

    src = str(data_dir / "cmu" / "bvh" / "02" / "02_06.bvh")
    rom = tmp_path / "rom.csv"
    names = ["LowerBack", "Spine", "Spine1", "RightShoulder", "RightArm", "RightForeArm", "RightHand"]
    recorded = load(src).drop_frames(1)
    rows = ["channel,lower_deg,upper_deg"]
    for j in names:
        for a in "ZYX":
            col = recorded.column(f"{j}.{a}rotation")
            rows.append(f"{j}.{a}rotation,{col.min() - 0.5},{col.max() + 0.5}")
    rom.write_text("\n".join(rows) + "\n")
    res = CliRunner().invoke(main, ["retarget", src, "--offset", "0", "0.3", "0", "--rom", str(rom),
                                    "-o", str(tmp_path / "x.bvh")])
    # without --rom this target succeeds (test_paper_experiment_six_targets[left]); with the
    # recorded ranges + 0.5 deg it cannot (an answer with the closest posture, exit 3), and
    # the limits quoted are the file's
    assert res.exit_code == 3 and "target not reachable" in res.output and "infeasible" in res.output
    import re

    quoted = re.findall(r"(\w+\.[XYZ]rotation) at its (lower|upper) ROM limit (-?[\d.]+) deg", res.output)
    assert quoted
    for name, side, value in quoted:
        col = recorded.column(name)
        assert float(value) == pytest.approx(col.min() - 0.5 if side == "lower" else col.max() + 0.5, abs=0.006)
    # the file written is the closest posture, inside the user's ROM on every frame
    written = load(tmp_path / "x.bvh")
    for j in names:
        for a in "ZYX":
            col, out = recorded.column(f"{j}.{a}rotation"), written.column(f"{j}.{a}rotation")
            assert col.min() - 0.5 - 1e-6 <= out.min() and out.max() <= col.max() + 0.5 + 1e-6
