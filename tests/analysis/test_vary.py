"""GMP variants: analysis.vary and the ``motionlib vary`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from naive import read_bvh_motion
from test_generalize import smooth_motion

from analysis import (
    AnalysisError,
    GMPParams,
    MotionLibError,
    SMSRParams,
    structures_from_motion,
    vary,
)

FPS = 120.0


@pytest.fixture(scope="module")
def clean():
    """Three clean channels (eased ramps, plateaus) and their structure."""
    a = smooth_motion([("U", 60, 10), ("S", 40, 0), ("D", 70, 25), ("U", 50, 6)])
    b = smooth_motion([("D", 90, 8), ("U", 60, 12), ("S", 70, 0)])
    c = smooth_motion([("S", 50, 0), ("U", 90, 3), ("D", 80, 5)])
    values = np.stack([a, b, c], axis=1)
    t = np.arange(values.shape[0]) / FPS
    names = ["Hips.Xposition", "Knee.Xrotation", "Elbow.Zrotation"]
    return values, t, structures_from_motion(values, t, names=names, eps_dx=[0.5, 1.0, 1.0])


def test_identity_variant_is_the_original(clean):
    values, t, ms = clean
    (v,) = vary(values, t, ms)
    assert v.ok and v.reason == ""
    np.testing.assert_array_equal(v.values, values)
    np.testing.assert_array_equal(v.times, t)


def test_amplitude_scales_displacements_about_the_start(clean):
    values, t, ms = clean
    rot = ["Knee.Xrotation", "Elbow.Zrotation"]
    (v,) = vary(values, t, ms, GMPParams(amplitude_scale=1.5, channels=rot))
    assert v.ok, v.reason
    for name in rot:
        ch = ms[name]
        c = ms.names.index(name)
        B = ch.boundary_values
        got = np.diff(v.values[ch.boundary_frames, c])
        factor = np.array([1.0 if sym == "S" else 1.5 for sym in ch.string])
        np.testing.assert_allclose(got, factor * np.diff(B), atol=1e-12)
        assert v.values[0, c] == B[0]
    np.testing.assert_array_equal(v.values[:, 0], values[:, 0])  # not selected: untouched


def test_duration_scales_boundary_times_at_the_same_frame_rate(clean):
    values, t, ms = clean
    (v,) = vary(values, t, ms, GMPParams(duration_scale=1.5, channels=["Knee.Xrotation"]))
    assert v.ok, v.reason
    n = round(1.5 * (values.shape[0] - 1)) + 1
    assert v.values.shape == (n, 3)
    np.testing.assert_allclose(np.diff(v.times), 1 / FPS)
    again = structures_from_motion(v.values, v.times, names=list(ms.names), eps_dx=[0.5, 1, 1])
    for ch, got in zip(ms, again):
        assert got.string == ch.string
        np.testing.assert_array_equal(got.boundary_frames, np.rint(ch.boundary_frames * 1.5))
        np.testing.assert_allclose(got.boundary_values, ch.boundary_values, atol=1e-9)


def test_jitter_stays_in_bounds_and_is_reproducible(clean):
    values, t, ms = clean
    kw = {"jitter_time": 0.05, "jitter_angle": 2.0, "n": 6, "seed": 11}
    runs = vary(values, t, ms, GMPParams(**kw))
    assert [v.ok for v in runs] == [True] * 6, [v.reason for v in runs]
    again = vary(values, t, ms, GMPParams(**kw))
    for a, b in zip(runs, again):
        np.testing.assert_array_equal(a.values, b.values)
    assert not np.array_equal(runs[0].values, runs[1].values)
    other = vary(values, t, ms, GMPParams(**dict(kw, seed=12)))
    assert not np.array_equal(runs[0].values, other[0].values)
    for v in runs:
        got = structures_from_motion(v.values, v.times, names=list(ms.names), eps_dx=[0.5, 1, 1])
        for ch, g in zip(ms, got):
            assert g.string == ch.string
            moved = np.abs(g.boundary_frames - ch.boundary_frames)
            assert moved.max() <= 6 and moved[0] == 0 and moved[-1] == 0  # 0.05 s = 6 frames
            assert np.all(np.abs(g.boundary_values - ch.boundary_values) <= 2.0 + 1e-9)
            assert g.boundary_values[0] == ch.boundary_values[0]


def test_decimals_round_before_verifying(clean):
    values, t, ms = clean
    (v,) = vary(values, t, ms, GMPParams(jitter_angle=1.0, seed=4, decimals=3))
    assert v.ok
    np.testing.assert_array_equal(v.values, np.round(v.values, 3))
    with pytest.raises(AnalysisError, match="decimals"):
        vary(values, t, ms, GMPParams(decimals=2.5))  # type: ignore[arg-type]


def test_structure_breaking_variants_are_flagged(clean):
    values, t, ms = clean
    # the Elbow's U of 3 deg shrinks to 0.9 deg: an S now
    (v,) = vary(values, t, ms, GMPParams(amplitude_scale=0.3, channels=["Elbow.Zrotation"]))
    assert not v.ok
    assert "Elbow.Zrotation: SUD ->" in v.reason
    assert v.values is not None
    (v,) = vary(values, t, ms, GMPParams(duration_scale=0.004))
    assert not v.ok and v.values is None
    assert "shrinks segment" in v.reason


def test_vary_validates_its_arguments(clean):
    values, t, ms = clean
    with pytest.raises(AnalysisError, match="duration_scale must be positive"):
        vary(values, t, ms, GMPParams(duration_scale=0))
    with pytest.raises(AnalysisError, match="jitter_angle must be zero or positive"):
        vary(values, t, ms, GMPParams(jitter_angle=-1))
    with pytest.raises(AnalysisError, match="n must be a positive integer"):
        vary(values, t, ms, GMPParams(n=0))
    with pytest.raises(AnalysisError, match="no channel 'Nose.Xrotation'"):
        vary(values, t, ms, GMPParams(channels=["Nose.Xrotation"]))
    with pytest.raises(AnalysisError, match=r"shape \(n_frames, 3\)"):
        vary(values[:, :2], t, ms)
    with pytest.raises(AnalysisError, match="the structure ends at frame"):
        vary(values[:-5], t[:-5], ms)
    bent = t.copy()
    bent[5:] += 0.003
    with pytest.raises(AnalysisError, match="uniform time axis"):
        vary(values, bent, ms, GMPParams(duration_scale=1.2))
    with pytest.raises(AnalysisError, match="params must be an SMSRParams"):
        vary(values, t, ms, GMPParams(), params="paper")  # type: ignore[arg-type]


def test_angle_jitter_on_a_real_motion(cmu_bvh_files):
    path = next(p for p in cmu_bvh_files if p.stem == "02_06")
    names, values, ft = read_bvh_motion(path)
    values = values[1:]
    t = np.arange(values.shape[0]) * ft
    eps = np.array([0.01 / 0.0564 if "position" in n else 1.0 for n in names])
    ms = structures_from_motion(values, t, names=names, eps_dx=eps, params=SMSRParams())
    rot = [n for n in names if "rotation" in n]
    runs = vary(values, t, ms, GMPParams(jitter_angle=1.0, n=3, seed=1, channels=rot))
    assert all(v.ok for v in runs), [v.reason for v in runs]
    moved = np.abs(runs[0].values - values).max(axis=0)
    assert moved[3:].max() > 0.5 and np.all(moved[:3] == 0)  # rotations move, root position not


# ---------------------------------------------------------------- CLI

def test_cli_vary_writes_only_valid_variants(tmp_path, samples_dir):
    from click.testing import CliRunner

    from store.cli import main

    src = samples_dir / "02_06.bvh"
    out = tmp_path / "variants"
    runner = CliRunner()
    res = runner.invoke(main, ["vary", str(src), "--jitter-angle", "1", "--n", "2", "--seed", "3",
                               "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["n"] == 2 and doc["written"] == 2 and doc["broken"] == 0
    files = sorted(out.glob("*.bvh"))
    assert [f.name for f in files] == ["02_06_v001.bvh", "02_06_v002.bvh"]
    from store.formats import bvh

    orig = bvh.load(src, skip_frames="auto")
    var = bvh.load(files[0])
    assert var.n_frames == orig.n_frames and var.channel_names == orig.channel_names
    assert var.fps == pytest.approx(orig.fps)
    assert 0 < np.abs(var.values - orig.values).max() < 50
    # the files as written (6 decimals) re-analyse to the source's strings
    from store.ingest import channel_eps_dx

    def strings(m):
        m = m.with_values(m.values, unit_m=0.0564)  # CMU units: 1 cm = 0.177 unit
        return structures_from_motion(m.values, m.times, names=list(m.channel_names),
                                      eps_dx=channel_eps_dx(m)).strings()

    source = strings(orig)
    for f in files:
        assert strings(bvh.load(f)) == source

    # a structure-breaking request writes nothing and says why
    res = runner.invoke(main, ["vary", str(src), "--amplitude-scale", "0.5", "-o",
                               str(tmp_path / "none")])
    assert res.exit_code == 0, res.output
    assert "0 of 1 variant(s) written" in res.output
    assert "changed structure" in res.output
    assert not list((tmp_path / "none").glob("*.bvh"))


def test_cli_vary_channel_subset(tmp_path, samples_dir):
    from click.testing import CliRunner

    from store.cli import main
    from store.formats import bvh

    src = samples_dir / "02_06.bvh"
    res = CliRunner().invoke(main, ["vary", str(src), "--amplitude-scale", "1.2", "--channels",
                                    "RightForeArm", "-o", str(tmp_path), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["written"] == 1, doc["variants"]
    orig = bvh.load(src, skip_frames="auto")
    var = bvh.load(tmp_path / "02_06_v001.bvh")
    changed = {orig.channel_names[c] for c in np.flatnonzero(np.abs(var.values - orig.values).max(0) > 1e-4)}
    assert changed and all(name.startswith("RightForeArm.") for name in changed)
    res = CliRunner().invoke(main, ["vary", str(src), "--channels", "Tail*", "-o", str(tmp_path)])
    assert res.exit_code == 1 and "matches no rotation channel" in res.output


def test_cli_vary_library_id_and_add(tmp_path, samples_dir):
    from click.testing import CliRunner

    from store import Library
    from store.cli import main

    lib = tmp_path / "lib"
    runner = CliRunner()
    for args in (["init"], ["ingest", "-j", "1", str(samples_dir / "02_06.bvh")]):
        res = runner.invoke(main, [*args, "--lib", str(lib)])
        assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["vary", "02_06", "--lib", str(lib), "--jitter-angle", "1", "--n", "2",
                               "-o", str(tmp_path / "out"), "--add", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["written"] == 2
    ids = [v["variant"]["id"] for v in doc["variants"]]
    with Library.open(lib, read_only=True) as library:
        source = library.structure("02_06").strings()
        for mid in ids:
            assert library.structure(mid).strings() == source  # re-analysed by the store
            assert library.load_motion(mid).n_frames == 2235
    res = runner.invoke(main, ["vary", str(samples_dir / "02_06.bvh"), "--add", "-o", str(tmp_path)])
    assert res.exit_code == 1 and "give a library ID" in res.output
    # the library's error names its parameter, the CLI's its flag
    with Library.open(lib, read_only=True) as library, pytest.raises(MotionLibError) as err:
        library.vary("02_06", channels=["Tail*"])
    assert str(err.value).startswith("channels Tail* matches no rotation channel of 02_06")
    res = runner.invoke(main, ["vary", "02_06", "--lib", str(lib), "--channels", "Tail*", "-o", str(tmp_path)])
    assert res.exit_code == 1 and "Error: --channels Tail* matches no rotation channel of 02_06" in res.output


def test_cli_vary_errors(tmp_path):
    from click.testing import CliRunner

    from store.cli import main

    res = CliRunner().invoke(main, ["vary", str(tmp_path / "missing.bvh"), "-o", str(tmp_path)])
    assert res.exit_code != 0
    assert "missing.bvh" in res.output
