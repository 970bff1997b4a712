"""``motionlib demo`` end to end on the bundled samples (the README's first command)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from analysis import MotionLibError
from store.cli import main


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    res = CliRunner().invoke(main, ["demo", "--out", str(out), "--json"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return out, json.loads(res.output)


def test_demo_builds_searches_simulates_and_reports(demo):
    out, doc = demo
    steps = {s["step"]: s for s in doc["steps"]}
    assert steps["ingest"]["ingested"] == 5
    # the elbow pattern finds the two dribbles and the repeated scooping, not the walks
    assert set(steps["search"]["hits"]) == {"06_02", "06_03", "02_06"}
    sim = steps["simulate"]
    rep = sim["verification"]
    assert sim["chosen"]["name"] == "02_06" and isinstance(sim["chosen"]["id"], int)
    assert rep["hand_error_m"] < 1e-3 and rep["rom_max_excess_deg"] <= 1e-9
    assert rep["frames_out_of_balance"] == 0 and all(rep["strings_equal"].values())
    for path in doc["files"].values():
        assert (out / path.split("/")[-1]).stat().st_size > 1000, path
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 3 and "<script src" not in html


def test_demo_output_bvh_reaches_the_target(demo):
    from retarget import find_effector, forward_kinematics
    from store.formats import bvh

    out, doc = demo
    sim = next(s for s in doc["steps"] if s["step"] == "simulate")
    motion = bvh.load(out / "simulated_reach.bvh")
    motion = motion.with_values(motion.values, unit_m=sim["verification"]["unit_m"], up_axis="Y")
    pose = forward_kinematics(motion.skeleton, motion.values)
    hand = pose.positions[-1, pose.index(find_effector(motion.skeleton, "right_hand"))]
    np.testing.assert_allclose(hand, sim["verification"]["target_world"], atol=1e-3 / 0.0564)


def test_demo_refuses_to_wipe_a_foreign_folder(tmp_path):
    (tmp_path / "precious.txt").write_text("keep me")
    from click.testing import CliRunner

    from store import run_demo
    from store.cli import main

    with pytest.raises(MotionLibError, match=r"not made by `run_demo\(\)`; choose another out$"):
        run_demo(tmp_path)
    res = CliRunner().invoke(main, ["demo", "--out", str(tmp_path)])
    assert res.exit_code == 1
    assert "not made by `motionlib demo`; choose another --out" in res.output
    assert (tmp_path / "precious.txt").read_text() == "keep me"
