"""Leave-one-out validation: the error measures on real motions, and the command end to end."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from store._validate import compare, joint_angle_columns, resample_normalised, wrap_deg
from store.formats import leading_tpose_frames, load


@pytest.fixture(scope="module")
def walk(shared_data):
    m = load(shared_data / "cmu" / "bvh" / "02" / "02_01.bvh")
    return m.drop_frames(leading_tpose_frames(m))


def _path(m):
    from retarget._fk import forward_kinematics

    return forward_kinematics(m.skeleton, m.values).position("RightHand") * (0.0254 / 0.45)


def test_joint_angles_exclude_root_and_translations(walk) -> None:
    cols = joint_angle_columns(walk)
    names = {walk.channels[c].name for c in cols}
    assert len(cols) == walk.n_channels - 6          # CMU: root has 6 channels, every joint 3 rotations
    assert not any(n.startswith("Hips.") for n in names)
    assert "RightForeArm.Xrotation" in names


def test_identical_motion_has_zero_error(walk) -> None:
    e = compare(walk, _path(walk), walk, _path(walk))
    assert e.rms_deg == 0.0 and e.final_posture_deg == 0.0 and e.path_cm == 0.0


def test_offsets_give_their_size(walk) -> None:
    cols = joint_angle_columns(walk)
    v = walk.values.copy()
    v[:, cols] += 5.0
    shifted = walk.with_values(v)
    path = _path(walk)
    e = compare(shifted, path + np.array([0.03, 0.0, 0.04]), walk, path)
    assert e.rms_deg == pytest.approx(5.0)
    assert e.final_posture_deg == pytest.approx(5.0)
    assert e.path_cm == pytest.approx(5.0)           # a constant 3-4-5 cm offset
    # a 360-degree wrap is no error at all
    v2 = walk.values.copy()
    v2[:, cols] += 360.0
    assert compare(walk.with_values(v2), path, walk, path).rms_deg == pytest.approx(0.0, abs=1e-9)


def test_time_normalisation(walk) -> None:
    # the same take played 1.5x slower (times stretched) is the same motion in normalised time
    slow = replace(walk, times=walk.times * 1.5, fps=walk.fps / 1.5)
    e = compare(slow, _path(slow), walk, _path(walk))
    assert e.rms_deg == pytest.approx(0.0, abs=1e-9) and e.path_cm == pytest.approx(0.0, abs=1e-9)
    # while a different take of the same task is not
    grid = resample_normalised(walk.values[:, :3], walk.times, 11, angles=False)
    assert grid.shape == (11, 3)
    assert np.allclose(grid[0], walk.values[0, :3]) and np.allclose(grid[-1], walk.values[-1, :3])


def test_wrap() -> None:
    assert np.allclose(wrap_deg([190.0, -190.0, 360.0, 179.0]), [-170.0, 170.0, 0.0, 179.0])


@pytest.fixture(scope="module")
def dribble_lib(shared_data, tmp_path_factory):
    from store._ingest import ingest
    from store._library import Library

    # two takes of one task whose final hand positions are 42 cm apart: MoM (fixed-root,
    # the feet move) adapts 06_03 to 06_05's target but not the other way round, so both
    # branches of a row (simulated / MoM's reason) are exercised in a few seconds
    files = [shared_data / "cmu" / "bvh" / "06" / f"06_0{i}.bvh" for i in (3, 5)]
    path = tmp_path_factory.mktemp("vallib") / "lib"
    with Library.open(path, create=True) as lib:
        res = ingest(lib, files, metadata=shared_data / "cmu" / "trials.csv", jobs=1)
        assert res.ingested == 2 and not res.failed
    return path


def test_validate_leave_one_out(dribble_lib) -> None:
    from retarget._taskframe import task_frame
    from store._library import Library
    from store._validate import effector_path_task_m, validate

    with Library.open(dribble_lib, read_only=True) as lib:
        doc = validate(lib, 'description ~ "forward dribble"', top=1)
        rows = doc["rows"]
        assert sorted(r["id"] for r in rows) == ["06_03", "06_05"]
        assert {r["id"]: r["nearest"] for r in rows} == {"06_03": "06_05", "06_05": "06_03"}
        assert rows[0]["nearest_distance_m"] == pytest.approx(rows[1]["nearest_distance_m"])
        assert 0.3 < rows[0]["nearest_distance_m"] < 0.6
        for r in rows:
            assert r["nearest"] != r["id"]                  # the hidden motion is never its own sample
            for k in ("baseline_nearest_rms_deg", "baseline_ik_rms_deg"):
                assert np.isfinite(r[k]) and r[k] > 0
            # baseline (a) recomputed here from the two stored motions
            real, sample = lib.load_motion(r["motion_id"]), lib.load_motion(r["nearest"])
            again = compare(sample, effector_path_task_m(sample, "RightHand", task_frame(sample)),
                            real, effector_path_task_m(real, "RightHand", task_frame(real)))
            assert r["baseline_nearest_rms_deg"] == pytest.approx(again.rms_deg)
            assert r["baseline_nearest_path_cm"] == pytest.approx(again.path_cm)
            if r["rms_deg"] is not None:
                assert r["predicted_from"] != r["id"] and r["hand_error_m"] < 1e-3
                assert r["mom_mode"] in ("support", "fixed-root")
            else:
                assert r["mom_error"]
        s = doc["summary"]
        assert s["n"] == 2 and s["n_simulated"] + s["n_failed"] == 2
        assert s["n_simulated"] >= 1
        assert s["mean_baseline_nearest_rms_deg"] == pytest.approx(
            np.mean([r["baseline_nearest_rms_deg"] for r in rows]))


def test_cli_validate_json_and_errors(dribble_lib) -> None:
    from store.cli import main

    res = CliRunner().invoke(main, ["validate", "--where", 'description ~ "forward dribble"',
                                    "--lib", str(dribble_lib), "--top", "1", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert {"id", "predicted_from", "rms_deg", "final_posture_deg", "path_cm",
            "baseline_nearest_rms_deg", "baseline_ik_rms_deg"} <= set(doc["rows"][0])
    bad = CliRunner().invoke(main, ["validate", "--where", 'description ~ "walk"', "--lib", str(dribble_lib)])
    assert bad.exit_code == 1 and "at least 2 motions" in bad.output
