"""``motionlib structure``: its JSON shape (docs/json.md), the T-pose rule and errors."""

from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from analysis import structure_from_trajectory
from store.cli import main
from store.formats import bvh


def _run(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_structure_json_shape_and_values(samples_dir):
    path = samples_dir / "02_06.bvh"
    res = _run("structure", str(path), "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert set(doc) >= {"file", "fps", "n_frames", "first_frame", "params", "channels"}
    assert doc["fps"] == 120.0 and doc["first_frame"] == 1
    assert doc["n_frames"] == 2235  # 2236 in the file, less the converter's T-pose
    assert doc["params"] == {"eps_slope": 1 / 60, "eps_time": 1 / 6, "eps_dx": 1.0}
    assert any("T-pose" in n for n in doc["notes"])
    motion = bvh.load(path)
    assert len(doc["channels"]) == motion.n_channels == 96
    ch = {c["name"]: c for c in doc["channels"]}
    elbow = ch["RightForeArm.Xrotation"]
    assert elbow["joint"] == "RightForeArm" and elbow["kind"] == "rotation"
    assert ch["Hips.Xposition"]["kind"] == "position"
    # Recompute directly from the file's frames after the T-pose: same string and points.
    x = motion.column("RightForeArm.Xrotation")[1:]
    ref = structure_from_trajectory(x, np.arange(x.size) / 120.0, name="RightForeArm.Xrotation")
    assert elbow["string"] == ref.string
    assert elbow["boundary_frames"] == [int(f) + 1 for f in ref.boundary_frames]  # file frame indices
    assert elbow["boundary_frames"][0] == 1 and elbow["boundary_frames"][-1] == 2235
    np.testing.assert_allclose(elbow["boundary_times"], ref.boundary_times)
    assert elbow["boundary_times"][0] == 0.0  # seconds from the first analysed frame
    np.testing.assert_allclose(elbow["boundary_values"], x[ref.boundary_frames])
    for c in doc["channels"]:
        assert len(c["boundary_frames"]) == len(c["string"]) + 1
        assert all(a != b for a, b in zip(c["string"], c["string"][1:]))


def test_structure_skip_frames_zero_keeps_the_tpose(samples_dir):
    doc = json.loads(_run("structure", str(samples_dir / "02_01.bvh"), "--json",
                          "--skip-frames", "0").output)
    assert doc["first_frame"] == 0 and doc["n_frames"] == 344
    assert doc["notes"] == [] or not any("T-pose" in n for n in doc["notes"])


def test_structure_table_output_and_params(samples_dir):
    res = _run("structure", str(samples_dir / "02_01.bvh"), "--eps-time", "0.5")
    assert res.exit_code == 0
    assert "RightForeArm.Xrotation" in res.output and "344 frames" not in res.output
    coarse = json.loads(_run("structure", str(samples_dir / "02_01.bvh"), "--json",
                             "--eps-time", "0.5").output)
    fine = json.loads(_run("structure", str(samples_dir / "02_01.bvh"), "--json").output)
    assert coarse["params"]["eps_time"] == 0.5
    n_coarse = sum(len(c["string"]) for c in coarse["channels"])
    n_fine = sum(len(c["string"]) for c in fine["channels"])
    assert n_coarse < n_fine


def test_structure_of_a_table_without_skeleton(data_dir):
    doc = json.loads(_run("structure", str(data_dir / "opensim" / "inverse_kin.mot"), "--json").output)
    assert doc["fps"] > 0 and doc["first_frame"] == 0
    kinds = {c["name"]: c["kind"] for c in doc["channels"]}
    assert kinds["thorax_tilt"] == "rotation" and kinds["thorax_tx"] == "position"


def test_structure_errors_are_one_line(tmp_path, samples_dir, data_dir):
    text = (samples_dir / "02_03.bvh") if (samples_dir / "02_03.bvh").exists() else (samples_dir / "02_01.bvh")
    lines = text.read_text().splitlines()
    bad = tmp_path / "cut.bvh"
    bad.write_text("\n".join(lines[:-3] + [lines[-3][: len(lines[-3]) // 2]]) + "\n")
    res = CliRunner().invoke(main, ["structure", str(bad)])
    assert res.exit_code == 1
    assert "cut.bvh:" in res.output and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1
    res = CliRunner().invoke(main, ["structure", str(samples_dir / "02_01.bvh"), "--eps-time", "-1"])
    assert res.exit_code == 1 and "eps_time" in res.output
    res = CliRunner().invoke(main, ["structure", str(data_dir / "c3d" / "sample_static.c3d")])
    assert res.exit_code == 1 and "inverse kinematics" in res.output
