"""SMSR (docs/analysis.md): hand-built answers, the naive oracle, real files, validation."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO
from hypothesis import given, settings
from hypothesis import strategies as st
from naive import naive_smsr, naive_steps, read_bvh_motion

from analysis import (
    AnalysisError,
    ChannelStructure,
    MotionStructure,
    SMSRParams,
    smsr_steps,
    structure_from_trajectory,
    structures_from_motion,
)

FPS = 120.0


def pieces(*parts: tuple[str, int, float], start: float = 0.0) -> np.ndarray:
    """A trajectory from linear pieces: ("ramp", frames, change) or ("flat", frames, 0).

    Linear ramps have no landmarks inside (constant non-flat slope, no extreme), so the
    landmarks and the answer follow from the junctions alone.
    """
    x = [start]
    for kind, frames, change in parts:
        step = 0.0 if kind == "flat" else change / frames
        for _ in range(frames):
            x.append(x[-1] + step)
    return np.array(x)


def load_motion(path: Path) -> tuple[list[str], np.ndarray, float]:
    """Channels of a BVH file via store.formats.bvh when it exists, else the tiny reader."""
    try:
        from store.formats import bvh

        m = bvh.load(path)
        names, values, ft = list(m.channel_names), np.asarray(m.values), 1.0 / m.fps
    except (ImportError, AttributeError):
        names, values, ft = read_bvh_motion(path)
    if "cmu" in path.parts:
        values = values[1:]  # CMU's first frame is the converter's T-pose
    return names, values, ft


# ---------------------------------------------------------------- worked example

def worked_example() -> np.ndarray:
    # S plateau, D ramp, a 1-frame plateau inside the descent, D, S, D, U (a V), S, U.
    return pieces(("flat", 60, 0), ("ramp", 60, -5), ("flat", 1, 0), ("ramp", 60, -5),
                  ("flat", 60, 0), ("ramp", 60, -10), ("ramp", 60, 10), ("flat", 60, 0),
                  ("ramp", 60, 10))


def test_worked_example_pre_merge_and_merged_strings():
    x = worked_example()
    steps = smsr_steps(x, fps=FPS)
    assert steps.symbols == "SDDSDUSU"
    assert steps.boundary_frames.tolist() == [0, 60, 120, 181, 241, 301, 361, 421, 481]
    s = steps.structure
    assert s.string == "SDSDUSU"
    assert s.boundary_frames.tolist() == [0, 60, 181, 241, 301, 361, 421, 481]
    assert s.n_segments == 7
    np.testing.assert_allclose(s.boundary_times, np.array(s.boundary_frames) / FPS)
    np.testing.assert_allclose(s.boundary_values, [0, 0, -10, -10, -20, -10, -10, 0], atol=1e-9)
    assert structure_from_trajectory(x, fps=FPS) == s
    # landmarks: plateaus, the junctions next to them, the V's extreme and the ends
    lm = set(steps.landmarks.tolist())
    assert {0, 60, 120, 121, 181, 241, 301, 361, 421, 481} <= lm
    assert not lm & {30 + 60, 150, 270, 330, 450}  # middles of ramps


def test_worked_example_matches_naive_steps():
    x = worked_example()
    t = np.arange(x.size) / FPS
    lm, pre, sym, string, merged = naive_steps(x, t)
    steps = smsr_steps(x, t)
    assert steps.landmarks.tolist() == lm
    assert steps.boundary_frames.tolist() == pre
    assert steps.symbols == sym
    assert steps.structure.string == string
    assert steps.structure.boundary_frames.tolist() == merged


# ---------------------------------------------------------------- known by construction

def test_short_plateau_inside_a_ramp_does_not_make_a_segment():
    # 10 flat frames (< 20 = eps_time at 120 Hz) in the middle of a rise
    x = pieces(("ramp", 60, 5), ("flat", 10, 0), ("ramp", 60, 5))
    s = structure_from_trajectory(x, fps=FPS)
    assert s.string == "U"
    assert s.boundary_frames.tolist() == [0, 130]


def test_noise_cluster_on_a_plateau_stays_one_s_segment():
    rng = np.random.default_rng(3)
    x = np.concatenate([pieces(("ramp", 60, 8)), 8 + rng.uniform(-0.05, 0.05, 120),
                        pieces(("ramp", 60, -8), start=8)])
    s = structure_from_trajectory(x, fps=FPS)
    assert s.string == "USD"
    # the plateau's first and last landmarks bound the S segment (within the noise)
    assert abs(int(s.boundary_frames[1]) - 60) <= 1
    assert abs(int(s.boundary_frames[2]) - 181) <= 1


def test_segment_of_exactly_eps_time_counts():
    # 20 frames at 120 Hz is exactly 1/6 s: kept (">= eps_time - TOL")
    x = pieces(("flat", 20, 0), ("ramp", 20, 5), ("flat", 20, 0))
    s = structure_from_trajectory(x, fps=FPS)
    assert s.string == "SUS"
    assert s.boundary_frames.tolist() == [0, 20, 40, 60]


def test_segment_one_frame_shorter_than_eps_time_is_absorbed():
    x = pieces(("flat", 19, 0), ("ramp", 20, 5), ("flat", 19, 0))
    s = structure_from_trajectory(x, fps=FPS)
    assert s.string == "U"
    assert s.boundary_frames.tolist() == [0, 58]


def test_exact_gap_is_judged_the_same_with_rounding_in_the_times():
    x = pieces(("flat", 20, 0), ("ramp", 20, 5), ("flat", 20, 0))
    base = structure_from_trajectory(x, fps=FPS)
    for offset in (1000.0, 12345.678):  # large offsets: gaps differ from 1/6 by ~1e-12
        t = offset + np.arange(x.size) / FPS
        assert not np.all(np.diff(t[[20, 40]]) == 1 / 6)
        s = structure_from_trajectory(x, t)
        assert s.string == base.string
        assert s.boundary_frames.tolist() == base.boundary_frames.tolist()


def test_trajectory_shorter_than_eps_time_is_one_segment():
    up = structure_from_trajectory(np.linspace(0, 5, 10), fps=FPS)
    assert (up.string, up.boundary_frames.tolist()) == ("U", [0, 9])
    still = structure_from_trajectory(np.linspace(0, 0.5, 10), fps=FPS)
    assert (still.string, still.boundary_frames.tolist()) == ("S", [0, 9])
    two = structure_from_trajectory([3.0, 1.0], fps=FPS)
    assert (two.string, two.boundary_frames.tolist()) == ("D", [0, 1])


def test_constant_channel():
    s = structure_from_trajectory(np.full(500, 12.5), fps=FPS)
    assert s.string == "S"
    assert s.boundary_frames.tolist() == [0, 499]
    assert s.boundary_values.tolist() == [12.5, 12.5]


def test_displacement_threshold_is_inclusive():
    assert structure_from_trajectory(pieces(("ramp", 40, 1.0)), fps=FPS).string == "U"
    assert structure_from_trajectory(pieces(("ramp", 40, -1.0)), fps=FPS).string == "D"
    assert structure_from_trajectory(pieces(("ramp", 40, 0.999)), fps=FPS).string == "S"
    assert structure_from_trajectory(pieces(("ramp", 40, 0.999)), fps=FPS, eps_dx=0.5).string == "U"


def test_slope_threshold_makes_landmarks():
    # a rise of 1/60 deg/s is "near flat" (landmarks everywhere), 2/60 is not
    t = np.arange(200) / FPS
    slow = smsr_steps(t * (1 / 60), t)
    fast = smsr_steps(t * (2 / 60), t)
    assert slow.landmarks.size == 200
    assert fast.landmarks.tolist() == [0, 199]


def test_non_uniform_times():
    # a V sampled at irregular times: fall for 1 s, rise for 1 s
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.004, 0.02, 400))
    t -= t[0]
    k_min = int(np.searchsorted(t, 1.0))
    x = np.where(np.arange(t.size) <= k_min, -20 * t, -20 * t[k_min] + 15 * (t - t[k_min]))
    s = structure_from_trajectory(x, t)
    assert s.string == "DU"
    assert s.boundary_frames.tolist() == [0, k_min, t.size - 1]
    np.testing.assert_array_equal(s.boundary_times, t[[0, k_min, t.size - 1]])
    string, frames = naive_smsr(x, t)
    assert (s.string, s.boundary_frames.tolist()) == (string, frames)


def test_structures_from_motion_per_channel_eps():
    x = pieces(("ramp", 60, 0.5), ("ramp", 60, -0.5))
    values = np.stack([x, x], axis=1)
    ms = structures_from_motion(values, fps=FPS, names=["a.Xposition", "b.Xrotation"],
                                eps_dx=[0.25, 1.0])
    assert ms.strings() == {"a.Xposition": "UD", "b.Xrotation": "S"}
    assert ms["a.Xposition"].eps_dx == 0.25
    assert ms.eps_dx_of("b.Xrotation") == 1.0
    assert ms.names == ("a.Xposition", "b.Xrotation")
    assert ms[1] is ms["b.Xrotation"]
    scalar = structures_from_motion(values, fps=FPS, eps_dx=0.25)
    assert scalar.strings() == {"c0": "UD", "c1": "UD"}


def test_structures_are_frozen_and_read_only():
    s = structure_from_trajectory(worked_example(), fps=FPS)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.string = "U"  # type: ignore[misc]
    with pytest.raises(ValueError):
        s.boundary_frames[0] = 3
    ms = structures_from_motion(worked_example()[:, None], fps=FPS)
    with pytest.raises(ValueError):
        ms[0].boundary_values[0] = 1.0


def test_channel_structure_validates_itself():
    with pytest.raises(AnalysisError, match="equal adjacent"):
        ChannelStructure("c", "UU", [0, 1, 2], [0, 1, 2], [0, 1, 2])
    with pytest.raises(AnalysisError, match=r"shape \(3,\)"):
        ChannelStructure("c", "UD", [0, 2], [0, 1], [0, 1])
    with pytest.raises(AnalysisError, match="U/D/S"):
        ChannelStructure("c", "UX", [0, 1, 2], [0, 1, 2], [0, 1, 2])
    with pytest.raises(AnalysisError, match="duplicate"):
        c = ChannelStructure("c", "U", [0, 1], [0, 1], [0, 1])
        MotionStructure((c, c))
    with pytest.raises(AnalysisError, match="no channel"):
        MotionStructure((ChannelStructure("c", "U", [0, 1], [0, 1], [0, 1]),))["d"]


# ---------------------------------------------------------------- validation

@pytest.mark.parametrize("x, times, fps, message", [
    ([1.0], None, FPS, "at least 2 samples"),
    ([], None, FPS, "at least 2 samples"),
    ([[1.0, 2.0], [3.0, 4.0]], None, FPS, "must be 1-D"),
    ([0.0, 1.0, np.nan, 2.0], None, FPS, "frame 2 is nan"),
    ([0.0, np.inf, 2.0], None, FPS, "frame 1 is inf"),
    ([0.0, 1.0, 2.0], [0.0, 0.1, 0.1], None, "strictly increasing; frame 2"),
    ([0.0, 1.0, 2.0], [0.0, 0.2, 0.1], None, "strictly increasing; frame 2"),
    ([0.0, 1.0, 2.0], [0.0, 0.1], None, r"times must have shape \(3,\)"),
    ([0.0, 1.0, 2.0], [0.0, np.nan, 0.2], None, "time at frame 1"),
    ([0.0, 1.0, 2.0], None, None, "give the time axis"),
    ([0.0, 1.0, 2.0], None, -5.0, "fps must be positive"),
    (["a", "b"], None, FPS, "not numbers"),
])
def test_bad_trajectories_name_channel_and_problem(x, times, fps, message):
    with pytest.raises(AnalysisError, match=message) as e:
        structure_from_trajectory(x, times, fps=fps, name="LeftArm.Zrotation")
    assert "LeftArm.Zrotation" in str(e.value)


def test_bad_parameters():
    with pytest.raises(AnalysisError, match="eps_time"):
        SMSRParams(eps_time=0.0)
    with pytest.raises(AnalysisError, match="eps_slope"):
        SMSRParams(eps_slope=float("nan"))
    with pytest.raises(AnalysisError, match="eps_dx"):
        SMSRParams(eps_dx=True)
    with pytest.raises(AnalysisError, match="channel Hips.Xposition: eps_dx must be positive"):
        structure_from_trajectory([0.0, 1.0], fps=FPS, eps_dx=-1, name="Hips.Xposition")
    with pytest.raises(AnalysisError, match="params must be an SMSRParams"):
        structure_from_trajectory([0.0, 1.0], fps=FPS, params={"eps_dx": 1})  # type: ignore[arg-type]


def test_bad_motions():
    v = np.zeros((10, 3))
    with pytest.raises(AnalysisError, match=r"shape \(n_frames, n_channels\)"):
        structures_from_motion(np.zeros(10), fps=FPS)
    with pytest.raises(AnalysisError, match="2 channel names for 3"):
        structures_from_motion(v, fps=FPS, names=["a", "b"])
    with pytest.raises(AnalysisError, match=r"eps_dx must be a scalar or have shape \(3,\)"):
        structures_from_motion(v, fps=FPS, eps_dx=[1.0, 1.0])
    with pytest.raises(AnalysisError, match="channel b: eps_dx"):
        structures_from_motion(v, fps=FPS, names=["a", "b", "c"], eps_dx=[1.0, 0.0, 1.0])
    v[7, 2] = np.nan
    v[8, 1] = np.inf
    with pytest.raises(AnalysisError, match="channel c: value at frame 7 is nan"):
        structures_from_motion(v, fps=FPS, names=["a", "b", "c"])
    with pytest.raises(AnalysisError, match="at least 2 samples"):
        structures_from_motion(np.zeros((1, 3)), fps=FPS, names=["a", "b", "c"])
    # huge finite values overflow the fast finiteness check's sum but are valid
    big = np.full((5, 2), 1e308)
    assert structures_from_motion(big, fps=FPS).strings() == {"c0": "S", "c1": "S"}


# ---------------------------------------------------------------- fast path == oracle

def random_walk(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random walk with plateaus, noise and quantisation (like mocap numbers)."""
    x = np.cumsum(rng.normal(0, rng.choice([0.02, 0.2, 1.0]), n))
    flat = rng.random(n) < rng.uniform(0, 0.6)
    x = np.where(flat, np.nan, x)
    # plateaus: hold the last value
    for k in range(n):
        if np.isnan(x[k]):
            x[k] = x[k - 1] if k else 0.0
    x = x + rng.normal(0, rng.choice([0.0, 0.001, 0.05]), n)
    return np.round(x, int(rng.integers(1, 6)))


def test_fast_path_equals_naive_on_seeded_random_walks():
    rng = np.random.default_rng(2024)
    for _ in range(150):
        n = int(rng.integers(2, 800))
        x = random_walk(rng, n)
        if rng.random() < 0.3:
            t = np.cumsum(rng.uniform(0.001, 0.03, n))
        else:
            t = np.arange(n) / rng.choice([30.0, 60.0, 120.0, 240.0])
        params = SMSRParams(eps_time=float(rng.choice([1 / 6, 0.05, 0.5])))
        eps = float(rng.choice([1.0, 0.1, 3.0]))
        s = structure_from_trajectory(x, t, params=params, eps_dx=eps)
        string, frames = naive_smsr(x, t, params.eps_slope, params.eps_time, eps)
        assert s.string == string
        assert s.boundary_frames.tolist() == frames


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=2, max_size=300),
       st.sampled_from([1.0, 0.5, 0.01]), st.integers(0, 2**32 - 1))
def test_fast_path_equals_naive_hypothesis(values, eps_dx, seed):
    x = np.array(values)
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.002, 0.05, x.size))
    s = structure_from_trajectory(x, t, eps_dx=eps_dx)
    string, frames = naive_smsr(x, t, eps_dx=eps_dx)
    assert (s.string, s.boundary_frames.tolist()) == (string, frames)
    steps = smsr_steps(x, t, eps_dx=eps_dx)
    assert steps.structure == s


def test_fast_path_equals_naive_on_every_real_bvh_channel(all_bvh_files):
    n_channels = 0
    for path in all_bvh_files:
        names, values, frame_time = load_motion(path)
        t = np.arange(values.shape[0]) * frame_time
        ms = structures_from_motion(values, t, names=names)
        assert ms.names == tuple(names)
        for c, name in enumerate(names):
            string, frames = naive_smsr(values[:, c], t)
            got = ms[name]
            assert got.string == string, (path.name, name)
            assert got.boundary_frames.tolist() == frames, (path.name, name)
            np.testing.assert_array_equal(got.boundary_values, values[frames, c])
            n_channels += 1
    assert n_channels > 2500  # 23 CMU files x 96 channels plus the quirk files


def test_per_channel_threshold_on_cmu_root_translation(cmu_bvh_files):
    names, values, ft = load_motion(cmu_bvh_files[0])
    eps = np.array([0.01 / 0.0564 if "position" in n else 1.0 for n in names])
    t = np.arange(values.shape[0]) * ft
    ms = structures_from_motion(values, t, names=names, eps_dx=eps)
    for c in range(3):  # Hips.X/Y/Zposition
        string, frames = naive_smsr(values[:, c], t, eps_dx=eps[c])
        assert (ms[c].string, ms[c].boundary_frames.tolist()) == (string, frames)
    coarse = structures_from_motion(values[:, :3], t, eps_dx=1.0)
    assert [len(ms[c].string) for c in range(3)] != [len(coarse[c].string) for c in range(3)]


def test_smsr_steps_equal_naive_on_a_real_file(cmu_bvh_files):
    path = next(p for p in cmu_bvh_files if p.stem == "02_06")
    names, values, ft = load_motion(path)
    t = np.arange(values.shape[0]) * ft
    for c in range(0, len(names), 7):
        lm, pre, sym, string, merged = naive_steps(values[:, c], t)
        steps = smsr_steps(values[:, c], t, name=names[c])
        assert steps.landmarks.tolist() == lm
        assert steps.boundary_frames.tolist() == pre
        assert steps.symbols == sym
        assert (steps.structure.string, steps.structure.boundary_frames.tolist()) == (string, merged)


def test_numba_kernel_is_cached_on_disk(tmp_path):
    """The second process loads the compiled kernel instead of compiling it again."""
    code = ("import numpy as np; from analysis import structures_from_motion, _kernels as k; "
            "structures_from_motion(np.zeros((5, 2)), fps=120.0); "
            "print(sum(k.smsr_motion.stats.cache_hits.values()), "
            "sum(k.smsr_motion.stats.cache_misses.values()))")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), PYTHONPATH=str(REPO))
    runs = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                           check=True).stdout.split() for _ in range(2)]
    assert runs[0] == ["0", "1"]  # compiled and written
    assert runs[1] == ["1", "0"]  # loaded from the cache


def test_motion_structure_pickles_to_an_equal_object():
    """The compact pickle form (ingest workers send structures to the writer) loses nothing."""
    import pickle

    rng = np.random.default_rng(7)
    values = np.cumsum(rng.normal(0, 0.5, (400, 5)), axis=0)
    ms = structures_from_motion(values, fps=120.0, names=[f"c{i}" for i in range(5)],
                                eps_dx=np.array([1.0, 1.0, 0.2, 1.0, 3.0]))
    back = pickle.loads(pickle.dumps(ms))
    assert back == ms and back.params == ms.params
    assert [back.eps_dx_of(i) for i in range(5)] == [ms.eps_dx_of(i) for i in range(5)]
    assert not back["c2"].boundary_frames.flags.writeable
    empty = structures_from_motion(np.zeros((3, 0)), fps=120.0, names=[])
    assert pickle.loads(pickle.dumps(empty)) == empty
