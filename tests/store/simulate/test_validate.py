"""Leave-one-out validation: the error measures on real motions, and the command end to end."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from store.formats import leading_tpose_frames, load
from store.simulate._validate import compare, joint_angle_columns, resample_normalised, wrap_deg


@pytest.fixture(scope="module")
def walk(data_dir):
    m = load(data_dir / "cmu" / "bvh" / "02" / "02_01.bvh")
    return m.drop_frames(leading_tpose_frames(m))


def _path(m):
    from retarget import forward_kinematics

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
def val_lib(data_dir, tmp_path_factory):
    """The reach/lift 02_06 and a copy cut 0.5 s short (final hands 6 mm apart: MoM's
    easy case), and two forward-dribble takes 42 cm apart (MoM, fixed-root because the
    feet move, may or may not reach: the row then carries MoM's reason)."""
    from store import Library
    from store.ingest import ingest

    cmu = data_dir / "cmu" / "bvh"
    files = [cmu / "02" / "02_06.bvh", cmu / "06" / "06_03.bvh", cmu / "06" / "06_05.bvh"]
    path = tmp_path_factory.mktemp("vallib") / "lib"
    with Library.open(path, create=True) as lib:
        res = ingest(lib, files, metadata=data_dir / "cmu" / "trials.csv", jobs=1)
        assert res.ingested == 3 and not res.failed
        m = lib.load_motion("02_06")
        cut = replace(m, name="02_06_cut", source=None, values=m.values[:-60], times=m.times[:-60])
        lib.add_motion(cut, metadata={"description": "bend over, scoop up, rise (cut)", "subject": "2"})
    return path


def test_validate_leave_one_out(val_lib) -> None:
    from retarget import task_frame
    from store import Library
    from store.simulate import validate
    from store.simulate._validate import effector_path_task_m

    with Library.open(val_lib, read_only=True) as lib:
        doc = validate(lib, 'description ~ "scoop"', top=1)
        rows = doc["rows"]
        assert sorted(r["name"] for r in rows) == ["02_06", "02_06_cut"]
        assert all(r["id"] == lib.resolve(r["name"]) for r in rows)
        assert {r["name"]: r["nearest"]["name"] for r in rows} == {"02_06": "02_06_cut",
                                                                   "02_06_cut": "02_06"}
        assert all(r["nearest"]["id"] == lib.resolve(r["nearest"]["name"]) for r in rows)
        for r in rows:
            assert r["nearest_distance_m"] < 0.01
            # a 6 mm change of the final hand position: MoM adapts it
            assert r["predicted_from"] == r["nearest"] and r["hand_error_m"] < 1e-3
            assert r["mom_mode"] in ("support", "stance-window", "fixed-root")
            for k in ("rms_deg", "final_posture_deg", "path_cm", "baseline_nearest_rms_deg",
                      "baseline_ik_rms_deg"):
                assert np.isfinite(r[k]) and r[k] >= 0
            # baseline (a) recomputed here from the two stored motions
            real, sample = lib.load_motion(r["id"]), lib.load_motion(r["nearest"]["id"])
            again = compare(sample, effector_path_task_m(sample, "RightHand", task_frame(sample)),
                            real, effector_path_task_m(real, "RightHand", task_frame(real)))
            assert r["baseline_nearest_rms_deg"] == pytest.approx(again.rms_deg)
            assert r["baseline_nearest_path_cm"] == pytest.approx(again.path_cm)
            # MoM moved the final hand by millimetres: the prediction stays near the sample
            assert abs(r["rms_deg"] - r["baseline_nearest_rms_deg"]) < 1.0
        s = doc["summary"]
        assert s["n"] == 2 and s["n_simulated"] == 2 and s["n_failed"] == 0
        assert s["mean_baseline_nearest_rms_deg"] == pytest.approx(
            np.mean([r["baseline_nearest_rms_deg"] for r in rows]))
        assert s["paired_mean_rms_deg"] == pytest.approx(np.mean([r["rms_deg"] for r in rows]))


def test_cli_validate_json_and_errors(val_lib) -> None:
    from store.cli import main

    res = CliRunner().invoke(main, ["validate", "--where", 'description ~ "forward dribble"',
                                    "--lib", str(val_lib), "--top", "1", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    rows = doc["rows"]
    assert sorted(r["name"] for r in rows) == ["06_03", "06_05"]
    assert {"id", "predicted_from", "rms_deg", "final_posture_deg", "path_cm",
            "baseline_nearest_rms_deg", "baseline_ik_rms_deg"} <= set(rows[0])
    for r in rows:
        assert 0.3 < r["nearest_distance_m"] < 0.6
        if r["rms_deg"] is None:           # MoM said why, per candidate
            assert r["mom_failures"] and r["mom_failures"][0]["id"] == r["nearest"]["id"]
            assert r["mom_failures"][0]["kind"] in ("structure change", "out of reach", "balance", "ROM", "other")
    table = CliRunner().invoke(main, ["validate", "--where", 'description ~ "scoop"', "--lib", str(val_lib),
                                      "--top", "1"])
    assert table.exit_code == 0 and "02_06_cut" in table.output and "simulated by MoM" in table.output
    bad = CliRunner().invoke(main, ["validate", "--where", 'description ~ "walk"', "--lib", str(val_lib)])
    assert bad.exit_code == 1 and "at least 2 motions" in bad.output
