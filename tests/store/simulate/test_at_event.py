"""``--at peak`` end to end: the peak stored at ingest, retrieval by it, MoM meeting the
target there, checked on the written files with pybvh (never from MoM's report)."""

from __future__ import annotations

import json

import numpy as np
import pybvh
import pytest
from click.testing import CliRunner

from store import Library
from store.cli import main


def _peak_scan(positions):
    d = np.sqrt(((positions - positions[0]) ** 2).sum(axis=1))
    return int(np.argmax(d))


def test_ingest_stores_each_hands_peak(cmu_lib_dir, data_dir):
    with Library.open(cmu_lib_dir, read_only=True) as lib:
        for name, path in (("02_06", "02/02_06.bvh"), ("01_08", "01/01_08.bvh")):
            info = lib.motion_info(name)
            ref = pybvh.read_bvh_file(str(data_dir / "cmu" / "bvh" / path))
            pos = ref.node_positions()[info["first_frame"]:]          # ingest dropped the T-pose
            names = [n.name for n in ref.nodes]
            for role, joint in (("right_hand", "RightHand"), ("left_hand", "LeftHand")):
                peak = info["effectors"][role]["peak"]
                want = _peak_scan(pos[:, names.index(joint)])
                assert peak["frame"] == want, (name, role)
                assert peak["time_s"] == pytest.approx(want / 120.0)
                from retarget import task_frame

                frame = task_frame(lib.load_motion(info["id"]))
                np.testing.assert_allclose(peak["position_task_m"],
                                           frame.to_task(pos[want, names.index(joint)]), atol=1e-6)
            doc = lib.skeleton(name)
            assert doc["effectors"]["right_hand"]["peak"]["frame"] == info["effectors"]["right_hand"]["peak"]["frame"]


def test_a_library_from_before_the_peaks_gets_them(tmp_path, data_dir):
    from store.ingest import ingest
    from store.simulate._retrieval import fill_effector_events, open_index, rank

    with Library.open(tmp_path / "lib", create=True) as lib:
        ingest(lib, [data_dir / "cmu" / "bvh" / "02" / "02_06.bvh", data_dir / "cmu" / "bvh" / "02" / "02_05.bvh"],
               jobs=1)
        stored = lib.con.execute("SELECT * FROM effector_events ORDER BY ALL").fetchall()
        assert len(stored) == 4
        lib.con.execute("DELETE FROM effector_events")          # as a library made before 0006
        assert fill_effector_events(lib) == 2                   # what simulate/validate at peak call
        index, _ = open_index(lib)
        assert lib.con.execute("SELECT * FROM effector_events ORDER BY ALL").fetchall() == stored
        right = [r for r in stored if r[1] == "right_hand"]
        for row in right:
            best = rank(index, row[-3:], event="peak", top=1)[0]
            assert (best.motion_id, best.event_frame) == (row[0], row[4])


def test_simulate_at_peak_meets_the_target_at_the_samples_peak(cmu_lib_dir, tmp_path):
    with Library.open(cmu_lib_dir, read_only=True) as lib:
        peak = lib.motion_info("02_06")["effectors"]["right_hand"]["peak"]
        target = np.asarray(peak["position_task_m"]) + [0.05, 0.0, 0.0]
        out = tmp_path / "reach.bvh"
        sim = lib.simulate(target, at="peak", top=3, store=False, output=out)
    first = sim.ranking[0]
    assert first["name"] == "02_06" and first["event_frame"] == peak["frame"]
    doc = sim.as_dict()
    assert doc["at"] == "peak"
    chosen = next(r for r in sim.ranking if r["id"] == sim.chosen_motion_id)
    ref = pybvh.read_bvh_file(str(out))
    names = [n.name for n in ref.nodes]
    hand = ref.node_positions()[chosen["event_frame"], names.index("RightHand")]
    unit = sim.motion.unit_m
    assert np.linalg.norm(hand - sim.target_world) * unit < 1e-3


def test_the_cli_at_option(cmu_lib_dir, data_dir, tmp_path):
    runner = CliRunner()
    out = tmp_path / "up.bvh"
    # a file, not the shared library: --lib would store the result there as a variant
    res = runner.invoke(main, ["retarget", str(data_dir / "cmu" / "bvh" / "02" / "02_06.bvh"), "--at", "peak",
                               "--offset", "0.1", "0", "0", "-o", str(out), "--json", "--mode", "fixed-root"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.output)
    assert rep["at"]["kind"] == "peak" and rep["at"]["frame"] > 0 and rep["hand_error_m"] < 1e-3
    assert rep["event"]["frame"] == rep["at"]["frame"]
    res = runner.invoke(main, ["simulate", "--lib", str(cmu_lib_dir), "--target", "0.3", "-0.2", "1.2",
                               "--at", "frame:3", "--no-store", "-o", str(tmp_path / "x.bvh")])
    assert res.exit_code == 1 and "frame:N and time:S name a frame of one motion" in res.output
    res = runner.invoke(main, ["retarget", str(data_dir / "cmu" / "bvh" / "02" / "02_06.bvh"), "--at", "peek",
                               "--offset", "0", "0", "0", "-o", str(out)])
    assert res.exit_code == 1 and "at must be one of final, peak" in res.output
    res = runner.invoke(main, ["show", "02_06", "--lib", str(cmu_lib_dir)])
    assert "right_hand peak: frame" in res.output


def test_validate_at_peak_hides_a_take_and_aims_at_its_peak(tmp_path, data_dir):
    """Three lift cycles of 02_06 (reach and return): each hidden take's peak hand is the
    target, and the nearest sample's errors are those of tests/naive.py at the events."""
    from dataclasses import replace as copy

    from naive import naive_errors

    from retarget import forward_kinematics, task_frame, with_units
    from store.formats import bvh, load
    from store.ingest import ingest

    motion, _ = with_units(load(data_dir / "cmu" / "bvh" / "02" / "02_06.bvh"))
    files = []
    for k, (a, b) in enumerate(((141, 470), (470, 800), (800, 1123))):
        cut = copy(motion, values=motion.values[a:b + 1], times=motion.times[a:b + 1] - motion.times[a])
        files.append(tmp_path / f"lift{k + 1}.bvh")
        bvh.save(cut, files[-1])
    with Library.open(tmp_path / "lib", create=True) as lib:
        ingest(lib, files, jobs=1)
        doc = lib.validate(at="peak", top=2, blend=2).as_dict()
        assert doc["summary"]["at"] == "peak" and len(doc["rows"]) == 3
        for row in doc["rows"]:
            info = lib.motion_info(row["id"])
            peak = info["effectors"]["right_hand"]["peak"]
            assert row["event_frame"] == peak["frame"]
            np.testing.assert_allclose(row["target_task_m"], peak["position_task_m"])
            real = lib.load_motion(row["id"])
            sample = lib.load_motion(row["nearest"]["id"])
            e_s = lib.motion_info(row["nearest"]["id"])["effectors"]["right_hand"]["peak"]["frame"]
            cols = [i for i, c in enumerate(real.channels) if c.kind == "rotation" and c.joint != "Hips"]
            paths = [task_frame(m).to_task(forward_kinematics(m.skeleton, m.values).position("RightHand"))
                     for m in (sample, real)]
            # the naive reference with the motions cut so that their events are the "final" frames
            # for the posture and end errors, whole for the RMS and the path
            rms, _, path, _ = naive_errors(sample.values[:, cols], sample.times, paths[0],
                                           real.values[:, cols], real.times, paths[1])
            _, at_event, _, end = naive_errors(sample.values[:e_s + 1, cols], sample.times[:e_s + 1],
                                               paths[0][:e_s + 1], real.values[:peak["frame"] + 1, cols],
                                               real.times[:peak["frame"] + 1], paths[1][:peak["frame"] + 1])
            assert row["baseline_nearest_rms_deg"] == pytest.approx(rms, rel=1e-9)
            assert row["baseline_nearest_path_cm"] == pytest.approx(path, rel=1e-9)
            assert row["baseline_nearest_final_deg"] == pytest.approx(at_event, rel=1e-9)
            assert row["baseline_nearest_end_cm"] == pytest.approx(end, rel=1e-9)
            if row.get("end_cm") is not None:          # nearest + MoM meets the target at its event
                assert row["end_cm"] < 0.1
