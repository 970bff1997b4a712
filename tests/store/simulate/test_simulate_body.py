"""The body options of simulate, validate and plot reach on the 23 CMU trials, from the outside.

Oracles: the published ANSUR II statures (typed here), pybvh's reading of the written and
source files, the library's metadata for who the subjects are, numpy for the unchanged
nearest sample's angle error, and geometry (no adult reaches 3.5 m up).
"""

from __future__ import annotations

import json

import numpy as np
import pybvh
import pytest
from click.testing import CliRunner

from store import Library
from store.cli import main


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _legs(ref) -> float:
    """Hip-knee-ankle length (file units) of a pybvh skeleton's rest pose, mean of both legs."""
    nodes = {n.name: n for n in ref.nodes}
    return float(np.mean([np.linalg.norm(nodes[f"{s}Leg"].offset) + np.linalg.norm(nodes[f"{s}Foot"].offset)
                          for s in ("Left", "Right")]))


def _resampled(m, cols):
    """The columns unwrapped and resampled at 101 points of normalised time."""
    grid = np.linspace(0, 1, 101)
    u = (m.times - m.times[0]) / (m.times[-1] - m.times[0])
    v = np.unwrap(m.values[:, cols], period=360.0, axis=0)
    return np.column_stack([np.interp(grid, u, v[:, j]) for j in range(len(cols))])


def test_simulate_for_the_95th_percentile_man(cmu_lib_dir, data_dir, tmp_path):
    out = tmp_path / "p95.bvh"
    res = _cli("simulate", "--lib", cmu_lib_dir, "--target", 0.1, -0.2, 1.0, "--body", "male p95",
               "--no-store", "-o", out, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["reachable"] is True and doc["verification"]["hand_error_m"] < 1e-3
    body = doc["body"]
    assert body["stature_m"] == pytest.approx(1.870, abs=5e-4) and body["percentile"] == 95
    # every offset of the written file is the chosen sample's times 1.870 m over the sample's
    # stature, which is its legs (pybvh) over 0.491 (Drillis & Contini)
    name = doc["chosen"]["name"]
    src = pybvh.read_bvh_file(str(data_dir / "cmu" / "bvh" / name[:2] / f"{name}.bvh"))
    unit = 0.0254 / 0.45
    k = 1.870 / (_legs(src) * unit / 0.491)
    got = pybvh.read_bvh_file(str(out))
    for a, b in zip(src.nodes[1:], got.nodes[1:]):
        np.testing.assert_allclose(b.offset, np.asarray(a.offset) * k, atol=1e-6, err_msg=a.name)


def test_body_options_are_checked(cmu_lib_dir, data_dir, tmp_path):
    both = _cli("simulate", "--lib", cmu_lib_dir, "--target", 0.1, -0.2, 1.0, "--body", "female p5",
                "--stature", 1.6, "-o", tmp_path / "x.bvh")
    assert both.exit_code == 1 and "only one of --body" in both.output and "Traceback" not in both.output
    alone = _cli("simulate", "--lib", cmu_lib_dir, "--target", 0.1, -0.2, 1.0, "--sex", "f", "-o", tmp_path / "x.bvh")
    assert alone.exit_code == 1 and "--sex needs a body height: --stature M --sex f|m" in alone.output
    asf = _cli("simulate", "--lib", cmu_lib_dir, "--target", 0.1, -0.2, 1.0, "--no-store",
               "--skeleton", data_dir / "cmu" / "asfamc" / "01.asf", "-o", tmp_path / "x.bvh")
    assert asf.exit_code == 1 and "joint 1 differs: 'root'" in asf.output
    blend = _cli("simulate", "--lib", cmu_lib_dir, "--target", 0.1, -0.2, 1.0, "--body", "female p5",
                 "--blend", 3, "-o", tmp_path / "x.bvh")
    assert blend.exit_code == 1 and "--blend" in blend.output


def test_leave_one_subject_out_on_own_skeletons(cmu_lib_dir):
    res = _cli("validate", "--lib", cmu_lib_dir, "--where", 'description ~ "^walk$"', "--by-subject",
               "--skeleton", "own", "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    with Library.open(cmu_lib_dir, read_only=True) as lib:
        subject = {r["name"]: r["subject"] for r in lib.list_motions()}
        motions = {n: lib.motion(n) for n in subject}
    assert sorted(r["name"] for r in doc["rows"]) == ["02_01", "02_02", "05_01", "06_01"]
    for row in doc["rows"]:
        assert "own" in row["body"]
        # no sample of the hidden subject: not the nearest, not the one MoM adapted
        assert subject[row["nearest"]["name"]] != subject[row["name"]]
        if row["predicted_from"] is not None:
            assert subject[row["predicted_from"]["name"]] != subject[row["name"]]
            assert row["hand_error_m"] < 1e-3
        # the nearest sample copied unchanged: its angle error, recomputed with numpy over
        # the non-root rotation channels on 101 points of normalised time
        a, b = motions[row["nearest"]["name"]], motions[row["name"]]
        cols = [i for i, c in enumerate(a.channels) if c.kind == "rotation" and c.joint != "Hips"]
        d = (_resampled(a, cols) - _resampled(b, cols) + 180.0) % 360.0 - 180.0
        assert row["baseline_nearest_rms_deg"] == pytest.approx(np.sqrt(np.mean(d ** 2)), rel=1e-9)


def test_plot_reach_two_bodies(cmu_lib_dir, tmp_path):
    out = tmp_path / "reach.png"
    res = _cli("plot", "reach", "--lib", cmu_lib_dir, "--where", 'description ~ "^walk$"', "--grid", 1, 2,
               "--z", 1.0, 3.5, "--top", 1, "-o", out, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert [b["request"] for b in doc["bodies"]] == ["female p5", "male p95"]
    assert [b["stature_m"] for b in doc["bodies"]] == pytest.approx([1.525, 1.870], abs=5e-4)
    for b in doc["bodies"]:
        high = [c for c in b["cells"] if c["target_task_m"][2] > 3.0]
        assert len(high) == 1 and high[0]["reachable"] is False   # 3.5 m up: no adult reaches it
        assert b["reached"] == sum(c["reachable"] for c in b["cells"])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
