"""A motion simulated for a new body, checked from the written files by pybvh (SPEC section 5).

The take is the end of CMU 02_06 from frame 2058 (its final stance: the right toe stays
within 2 cm), where MoM runs in support mode in a fraction of a second; it is written to
a BVH here and retargeted through the CLI, as a user would.

* Scale invariance: the same take on its skeleton scaled by ``s`` (offsets and root
  translation scaled here, written as a skeleton file) with the target scaled by ``s``
  gives the same joint angles as the unscaled run, to 1e-4 deg (the writer keeps 6
  decimals; SLSQP stops within its tolerance).
* A real other subject's skeleton (CMU 05_01): the written offsets are that file's
  (both read by pybvh), the hand is at the target and the support foot within 1 cm of
  where it was, by pybvh's FK of the written file.
* Out of reach: exit code 3, ``reachable`` false, ``short_by_m`` the distance from the
  target to the written file's final hand (pybvh), the file written.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pybvh
import pytest
from click.testing import CliRunner

from retarget import Joint, Skeleton, with_units
from store.cli import main
from store.formats import bvh, load

START = 2058
OFFSET = (0.1, 0.0, 0.05)


@pytest.fixture(scope="module")
def take(data_dir, tmp_path_factory):
    motion, _ = with_units(load(data_dir / "cmu" / "bvh" / "02" / "02_06.bvh"))
    cut = motion.drop_frames(START)
    path = tmp_path_factory.mktemp("transfer") / "end_0206.bvh"
    bvh.save(cut, path)
    return cut, path


def _pybvh(path):
    ref = pybvh.read_bvh_file(str(path))
    return ref, ref.node_positions(), [n.name for n in ref.nodes]


def _retarget(args, tmp_path, name):
    out = tmp_path / f"{name}.bvh"
    res = CliRunner().invoke(main, ["retarget", *map(str, args), "--skip-frames", "0", "-o", str(out), "--json"])
    return res, out


def _scaled_file(cut, s, path):
    """The take on its skeleton scaled by ``s``: offsets, end sites and root translation."""
    sk = cut.skeleton
    joints = tuple(Joint(j.name, j.parent, j.offset * s, j.channels,
                         None if j.end_site is None else j.end_site * s, j.axis) for j in sk.joints)
    values = cut.values.copy()
    pos = [i for i, c in enumerate(cut.channels) if c.kind == "position"]
    values[:, pos] *= s
    bvh.save(replace(cut, skeleton=Skeleton(joints), values=values), path)
    return path


@pytest.fixture(scope="module")
def plain(take, tmp_path_factory):
    _, path = take
    res, out = _retarget([path, "--offset", *OFFSET], tmp_path_factory.mktemp("plain"), "plain")
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout), out


@pytest.mark.parametrize("s", [0.85, 1.15])
def test_scale_invariance(take, plain, tmp_path, s):
    cut, path = take
    rep0, out0 = plain
    assert rep0["mode"] == "support"
    target = s * np.asarray(rep0["target_task_m"])
    scaled = _scaled_file(cut, s, tmp_path / "scaled.bvh")
    res, out = _retarget([path, "--target", *target, "--skeleton", scaled], tmp_path, "scaled")
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["mode"] == "support" and rep["body"]["hip_ratio"] == pytest.approx(s, rel=1e-6)
    a, b = bvh.load(out0), bvh.load(out)
    rot = [i for i, c in enumerate(a.channels) if c.kind == "rotation"]
    assert np.abs(a.values[:, rot] - b.values[:, rot]).max() < 1e-4
    # the hand lands on the scaled target: the final hand of the unscaled file, scaled
    # about the support toe at the first frame (the task frame's origin)
    _, p0, names = _pybvh(out0)
    _, p1, _ = _pybvh(out)
    toe, hand = names.index("RightToeBase"), names.index("RightHand")
    want = p1[0, toe] + s * (p0[-1, hand] - p0[0, toe])
    assert np.linalg.norm(p1[-1, hand] - want) * cut.unit_m < 1e-3


def test_another_subjects_skeleton(data_dir, take, tmp_path):
    cut, path = take
    theirs = data_dir / "cmu" / "bvh" / "05" / "05_01.bvh"
    res, out = _retarget([path, "--offset", *OFFSET, "--skeleton", theirs], tmp_path, "theirs")
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["mode"] == "support" and rep["support"] == "RightToeBase" and rep["reachable"] is True
    ref_out, pos, names = _pybvh(out)
    ref_theirs = pybvh.read_bvh_file(str(theirs))
    want = {n.name: np.asarray(n.offset, dtype=float) for n in ref_theirs.nodes}
    for node in ref_out.nodes:
        if node.parent is not None:       # the root's offset carries the support alignment
            np.testing.assert_allclose(node.offset, want[node.name], atol=1e-6, err_msg=node.name)
    # the hand at the target (the world target in the report, file units)
    hand = pos[-1, names.index("RightHand")]
    assert np.linalg.norm(hand - np.asarray(rep["target_world"])) * cut.unit_m < 1e-3
    # the support foot where it was in the recorded take, on every frame
    _, pos_in, names_in = _pybvh(path)
    foot = names.index("RightToeBase")
    drift = np.linalg.norm(pos[:, foot] - pos_in[:, names_in.index("RightToeBase")], axis=1).max() * cut.unit_m
    assert drift < 0.01
    assert rep["body"]["lengths"] == "skeleton" and rep["body"]["links"]


def test_female_p5_report_and_offsets(take, tmp_path):
    _, path = take
    res, out = _retarget([path, "--offset", *OFFSET, "--body", "female p5"], tmp_path, "p5")
    assert res.exit_code == 0, res.output
    body = json.loads(res.stdout)["body"]
    assert body["stature_m"] == pytest.approx(1.525, abs=5e-4) and body["sex"] == "female"
    k = body["stature_m"] / body["sample_stature_m"]
    ref_in, ref_out = pybvh.read_bvh_file(str(path)), pybvh.read_bvh_file(str(out))
    for a, b in zip(ref_in.nodes[1:], ref_out.nodes[1:]):
        np.testing.assert_allclose(b.offset, np.asarray(a.offset) * k, atol=1e-6, err_msg=a.name)


def test_out_of_reach_is_a_result(take, tmp_path):
    cut, path = take
    res, out = _retarget([path, "--offset", 1.5, 0, 0, "--body", "female p5"], tmp_path, "far")
    assert res.exit_code == 3, res.output
    rep = json.loads(res.stdout)
    assert rep["reachable"] is False and out.exists() and rep["output"] == str(out)
    assert "target not reachable" in res.stderr and "cm short" in res.stderr
    _, pos, names = _pybvh(out)
    hand = pos[-1, names.index("RightHand")]
    assert np.linalg.norm(hand - np.asarray(rep["closest_world"])) * cut.unit_m < 1e-3
    # short_by_m is the distance from the requested target to the written file's hand
    short = np.linalg.norm(hand - np.asarray(rep["requested_target_world"])) * cut.unit_m
    assert rep["short_by_m"] == pytest.approx(short, abs=1e-5) and short > 0.3
