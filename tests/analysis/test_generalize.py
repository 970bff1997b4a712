"""Motion generalization (docs/analysis.md): Eq. 1, structure-preservation bounds, properties."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis import (
    DEFAULT_PARAMS,
    SAFETY_MARGIN,
    AnalysisError,
    MotionGeneralizer,
    SMSRParams,
    boundary_time_bounds,
    boundary_value_bounds,
    check_boundary_points,
    generalize_motion,
    generalize_trajectory,
    reachable_final_interval,
    structure_from_trajectory,
    structures_from_motion,
    variant_times,
)

FPS = 120.0
GAP = 20  # frames of eps_time at 120 Hz


def smooth_motion(parts: list[tuple[str, int, float]]) -> np.ndarray:
    """Cosine-eased U/D ramps and exact plateaus (S), like a clean joint angle."""
    x = [0.0]
    for kind, frames, amp in parts:
        u = np.arange(1, frames + 1) / frames
        if kind == "S":
            x.extend([x[-1]] * frames)
        else:
            sign = 1.0 if kind == "U" else -1.0
            x.extend((x[-1] + sign * amp * (1 - np.cos(np.pi * u)) / 2).tolist())
    return np.array(x)


def new_points(rng: np.random.Generator, s, rigid_s: bool, eps: float = 1.0):
    """Random valid new boundary points on the 120 Hz frame grid."""
    n = len(s.string)
    durations = np.maximum(np.rint(np.diff(s.boundary_frames) * rng.uniform(0.7, 1.5, n)), GAP)
    frames = np.concatenate([[0], np.cumsum(durations)]).astype(np.int64)
    dB = np.diff(s.boundary_values)
    beta = [float(s.boundary_values[0]) + rng.uniform(-20, 20)]
    for i, sym in enumerate(s.string):
        if sym == "U":
            d = max(dB[i] * rng.uniform(0.5, 2.0), eps * (1 + SAFETY_MARGIN) + rng.uniform(0, 1))
        elif sym == "D":
            d = min(dB[i] * rng.uniform(0.5, 2.0), -eps * (1 + SAFETY_MARGIN) - rng.uniform(0, 1))
        else:
            d = dB[i] if rigid_s else rng.uniform(-0.95, 0.95) * eps
        beta.append(beta[-1] + d)
    return frames, np.array(beta)


motion_parts = st.lists(st.tuples(st.sampled_from("UDS"), st.integers(24, 100),
                                  st.floats(2.0, 30.0)), min_size=1, max_size=6)


# ---------------------------------------------------------------- Eq. 1 by construction

def test_identity_returns_the_original():
    x = smooth_motion([("U", 60, 10), ("S", 40, 0), ("D", 50, 4)])
    t = np.arange(x.size) / FPS
    s = structure_from_trajectory(x, t)
    y = generalize_trajectory(x, t, s, s.boundary_times, s.boundary_values)
    np.testing.assert_array_equal(y, x)


def test_ratio_form_scales_u_and_d_segments():
    x = np.concatenate([np.linspace(0, 10, 61), np.linspace(10, 0, 61)[1:]])
    t = np.arange(x.size) / FPS
    s = structure_from_trajectory(x, t)
    assert s.string == "UD" and s.boundary_frames.tolist() == [0, 60, 120]
    y = generalize_trajectory(x, t, s, s.boundary_times, [0.0, 20.0, 0.0])
    np.testing.assert_allclose(y, 2 * x, atol=1e-12)
    y = generalize_trajectory(x, t, s, s.boundary_times, [5.0, 10.0, -5.0])
    np.testing.assert_allclose(y[:61], 5 + 0.5 * x[:61], atol=1e-12)
    np.testing.assert_allclose(y[60:], 10 + 1.5 * (x[60:] - 10), atol=1e-12)


def test_time_stretch_samples_at_the_original_rate():
    x = np.linspace(0, 10, 61)  # one U segment over 0.5 s
    t = np.arange(x.size) / FPS
    s = structure_from_trajectory(x, t)
    y = generalize_trajectory(x, t, s, [0.0, 0.75], [0.0, 10.0])
    assert y.shape == (91,)  # 0.75 s at 120 Hz
    np.testing.assert_allclose(y, 10 * np.arange(91) / 90, atol=1e-12)
    np.testing.assert_allclose(variant_times(t, 0.0, 0.75), np.arange(91) / FPS)


def test_additive_and_paper_forms_of_an_s_segment():
    t = np.arange(121) / FPS
    wiggle = 0.3 * np.sin(2.5 * np.pi * t)  # S segment 0 -> 0.3 ending on a maximum
    x = np.concatenate([wiggle, 0.3 - np.linspace(0, 8, 61)[1:]])
    tt = np.arange(x.size) / FPS
    s = structure_from_trajectory(x, tt)
    assert s.string == "SD" and s.boundary_frames.tolist() == [0, 120, 180]
    B = s.boundary_values
    beta = [2.0, 2.9, -6.0]
    add = generalize_trajectory(x, tt, s, s.boundary_times, beta)
    frac = np.arange(121) / 120
    np.testing.assert_allclose(add[:121], x[:121] - B[0] + 2.0 + ((2.9 - 2.0) - (B[1] - B[0])) * frac,
                               atol=1e-12)
    paper = generalize_trajectory(x, tt, s, s.boundary_times, beta, s_mode="paper")
    ratio = (2.9 - 2.0) / (B[1] - B[0])
    np.testing.assert_allclose(paper[:121], 2.0 + ratio * (x[:121] - B[0]), atol=1e-12)
    # why the additive form is the default: the paper's ratio (3 here) amplifies the
    # S segment's wiggles, the additive form keeps their size
    assert ratio == pytest.approx(3.0)
    assert np.min(paper[:121]) - 2.0 == pytest.approx(3 * np.min(x[:121]), abs=1e-9)
    assert np.min(add[:121]) - 2.0 > 1.5 * np.min(x[:121])
    np.testing.assert_allclose(add[120:], paper[120:], atol=1e-12)  # D segments agree


def test_paper_form_holds_beta_when_b_is_constant():
    x = np.concatenate([np.zeros(61), np.linspace(0, 5, 41)[1:]])
    t = np.arange(x.size) / FPS
    s = structure_from_trajectory(x, t)
    assert s.string == "SU"
    y = generalize_trajectory(x, t, s, s.boundary_times, [1.0, 1.5, 7.0], s_mode="paper")
    np.testing.assert_array_equal(y[:60], 1.0)  # B_{i+1} == B_i -> xhat = beta_i
    assert y[60] == 1.5


def test_generalize_motion_moves_only_named_channels():
    a = smooth_motion([("U", 60, 10), ("D", 60, 10)])
    b = smooth_motion([("D", 80, 5), ("S", 40, 0)])
    values = np.stack([a, b], axis=1)
    t = np.arange(a.size) / FPS
    ms = structures_from_motion(values, t, names=["a", "b"])
    sa = ms["a"]
    out = generalize_motion(values, t, ms, {"a": (sa.boundary_times, sa.boundary_values + [0, 5, 0])})
    np.testing.assert_array_equal(out[:, 1], b)
    assert out[60, 0] == pytest.approx(15.0)
    # a longer span stretches the other channels uniformly in time
    stretched = sa.boundary_times * 1.5
    out = generalize_motion(values, t, ms, {"a": (stretched, sa.boundary_values)})
    assert out.shape == (181, 2)
    np.testing.assert_allclose(out[::3, 1], b[::2], atol=1e-12)


def test_motion_generalizer_one_motion_many_value_sets():
    """Prepared once for the boundary times, called with one value set after another: each
    call gives Eq. 1's closed form (as above), the recorded values give the samples
    themselves, and no call leaves anything behind for the next."""
    x = np.concatenate([np.linspace(0, 10, 61), np.linspace(10, 0, 61)[1:]])
    b = smooth_motion([("D", 80, 5), ("S", 40, 0)])[:x.size]
    values = np.stack([x, b], axis=1)
    t = np.arange(x.size) / FPS
    ms = structures_from_motion(values, t, names=["a", "b"])
    sa = ms["a"]
    assert sa.string == "UD"
    gen = MotionGeneralizer(values, t, ms, {"a": sa.boundary_times})
    doubled = gen({"a": [0.0, 20.0, 0.0]})
    np.testing.assert_allclose(doubled[:, 0], 2 * x, atol=1e-12)
    np.testing.assert_array_equal(doubled[:, 1], b)
    np.testing.assert_array_equal(gen({"a": sa.boundary_values})[:, 0], x)
    moved = gen({"a": [5.0, 10.0, -5.0]})
    np.testing.assert_allclose(moved[:61, 0], 5 + 0.5 * x[:61], atol=1e-12)
    np.testing.assert_allclose(moved[60:, 0], 10 + 1.5 * (x[60:] - 10), atol=1e-12)
    assert gen({"a": [0.0, 20.0, 0.0]}).tobytes() == doubled.tobytes()
    with pytest.raises(AnalysisError, match="new_values"):
        gen({"a": [0.0, np.nan, 0.0]})
    with pytest.raises(AnalysisError, match="name the channels"):
        gen({"b": ms["b"].boundary_values})


def test_bad_generalization_inputs():
    x = smooth_motion([("U", 60, 10), ("D", 60, 10)])
    t = np.arange(x.size) / FPS
    s = structure_from_trajectory(x, t, name="Knee.Xrotation")
    with pytest.raises(AnalysisError, match=r"Knee.Xrotation: new_times must have shape \(3,\)"):
        generalize_trajectory(x, t, s, [0, 1], [0, 1, 2])
    with pytest.raises(AnalysisError, match="strictly increasing; point 2"):
        generalize_trajectory(x, t, s, [0, 0.5, 0.5], [0, 1, 2])
    with pytest.raises(AnalysisError, match=r"new_values\[1\] is nan"):
        generalize_trajectory(x, t, s, [0, 0.5, 1], [0, np.nan, 2])
    with pytest.raises(AnalysisError, match="s_mode"):
        generalize_trajectory(x, t, s, s.boundary_times, s.boundary_values, s_mode="cubic")
    with pytest.raises(AnalysisError, match="does not belong"):
        generalize_trajectory(x[:50], t[:50], s, s.boundary_times, s.boundary_values)
    with pytest.raises(AnalysisError, match="ChannelStructure"):
        generalize_trajectory(x, t, "UD", [0, 0.5, 1], [0, 1, 0])  # type: ignore[arg-type]
    ms = structures_from_motion(x[:, None], t, names=["k"])
    with pytest.raises(AnalysisError, match="not in the structure"):
        generalize_motion(x[:, None], t, ms, {"q": ([0, 1], [0, 1])})


# ---------------------------------------------------------------- bounds

def test_check_boundary_points_reports_each_violation():
    ok = check_boundary_points("UDS", [0, 0.2, 0.4, 0.6], [0, 1, 0, 0.5])
    assert ok == []
    bad = check_boundary_points("UDS", [0, 0.1, 0.4, 0.6], [0, 0.5, 0, 1.0])
    assert len(bad) == 4
    assert "segment 0 (U): duration 0.1 s" in bad[0]
    assert "segment 0 (U): rises by 0.5" in bad[1]
    assert "segment 1 (D): falls by 0.5" in bad[2]
    assert "segment 2 (S): changes by 1" in bad[3]
    # thresholds are SMSR's own: exactly eps_dx is U, exactly eps_time is long enough
    assert check_boundary_points("US", [0, 1 / 6, 2 / 6], [0, 1.0, 1.0]) == []
    assert check_boundary_points("U", [0, 1], [0, 0.4], eps_dx=0.25) == []
    assert "3 entries" in check_boundary_points("UD", [0, 1], [0, 1, 0])[0]


def test_reachable_final_interval_by_hand():
    m = SAFETY_MARGIN
    lo, hi = reachable_final_interval("U", 0.0)
    assert (lo, hi) == (pytest.approx(1 + m), math.inf)
    lo, hi = reachable_final_interval("UDS", 0.0, lower=-10, upper=10)
    # U -> [1+m, 10]; D -> [-10, 10-(1+m)]; S -> [-10, 10-(1+m)+(1-m)] = [-10, 10-2m]
    assert lo == -10 and hi == pytest.approx(10.0 - 2 * m)
    lo, hi = reachable_final_interval("S", 3.0, eps_dx=2.0)
    assert (lo, hi) == (pytest.approx(1.0 + 2 * m), pytest.approx(5.0 - 2 * m))
    lo, hi = reachable_final_interval("UD", 0.0, lower=-5, upper=1.5)
    assert (lo, hi) == (-5.0, pytest.approx(1.5 - 1 - m))
    with pytest.raises(AnalysisError, match=r"segment 1 \(U\) cannot rise by at least 1"):
        reachable_final_interval("SU", 0.0, lower=-1.5, upper=0.0)
    with pytest.raises(AnalysisError, match="start value 20 lies outside"):
        reachable_final_interval("U", 20.0, lower=-10, upper=10)
    with pytest.raises(AnalysisError, match="U/D/S"):
        reachable_final_interval("UX", 0.0)


def test_rigid_s_option_holds_s_steps_at_the_original():
    lo, hi = reachable_final_interval("SU", 0.0, upper=10, original_values=[0.0, 0.3, 5.0])
    assert lo == pytest.approx(0.3 + 1 + SAFETY_MARGIN) and hi == 10
    b = boundary_value_bounds("SUS", 0.0, 6.0, original_values=[0, 0.2, 4, 4.1], s_tilt=0.05)
    np.testing.assert_allclose(b[1], [0.15, 0.25])
    np.testing.assert_allclose(b[2], [5.85, 5.95])


def test_boundary_value_bounds_by_hand():
    b = boundary_value_bounds("UD", 0.0, 0.0, lower=-10, upper=10)
    np.testing.assert_allclose(b, [[0, 0], [1 + SAFETY_MARGIN, 10], [0, 0]])
    with pytest.raises(AnalysisError, match=r"final value 9.5 is not reachable.*\[-10, 8\.999"):
        boundary_value_bounds("UD", 0.0, 9.5, lower=-10, upper=10)


@settings(max_examples=150, deadline=None)
@given(st.text("UDS", min_size=1, max_size=6).filter(lambda s: all(a != b for a, b in itertools.pairwise(s))),
       st.floats(-5, 5), st.integers(0, 2**32 - 1))
def test_boundary_value_bounds_contain_every_valid_chain(string, start, seed):
    """Any valid chain from ``start`` lies inside the bounds for its own final value, and
    values drawn inside the bounds one after the other always complete to a valid chain."""
    rng = np.random.default_rng(seed)
    lower, upper = -12.0, 12.0
    steps = {"U": (1 + 2 * SAFETY_MARGIN, 4), "D": (-4, -1 - 2 * SAFETY_MARGIN),
             "S": (-0.99, 0.99)}
    chain = [start]
    for sym in string:
        chain.append(chain[-1] + rng.uniform(*steps[sym]))
    if min(chain) < lower or max(chain) > upper:
        return
    lo, hi = reachable_final_interval(string, start, lower=lower, upper=upper)
    assert lo <= chain[-1] <= hi
    b = boundary_value_bounds(string, start, chain[-1], lower=lower, upper=upper)
    assert np.all(b[:, 0] <= np.array(chain) + 1e-12) and np.all(np.array(chain) <= b[:, 1] + 1e-12)
    # greedy completion inside the bounds
    values = [start]
    for i, sym in enumerate(string[:-1]):
        step_lo, step_hi = {"U": (1 + SAFETY_MARGIN, math.inf), "D": (-math.inf, -1 - SAFETY_MARGIN),
                            "S": (-1 + SAFETY_MARGIN, 1 - SAFETY_MARGIN)}[sym]
        a = max(values[-1] + step_lo, b[i + 1, 0])
        z = min(values[-1] + step_hi, b[i + 1, 1])
        assert a <= z
        values.append(rng.uniform(a, z))
    values.append(chain[-1])
    times = np.arange(len(values)) * 0.2
    assert check_boundary_points(string, times, values) == []


def test_boundary_time_bounds():
    b = boundary_time_bounds("UDU", 0.0, 1.0)
    np.testing.assert_allclose(b, [[0, 0], [1 / 6, 1 - 2 / 6], [2 / 6, 1 - 1 / 6], [1, 1]])
    with pytest.raises(AnalysisError, match="cannot hold 3 segments"):
        boundary_time_bounds("UDU", 0.0, 0.4)
    assert boundary_time_bounds("U", 0.0, 0.05).tolist() == [[0, 0], [0.05, 0.05]]


# ---------------------------------------------------------------- properties

@settings(max_examples=120, deadline=None)
@given(motion_parts, st.integers(0, 2**32 - 1))
def test_valid_new_points_keep_the_structure_of_a_clean_motion(parts, seed):
    """Clean motion (eased ramps, exact plateaus), random valid points, S segments rigid:
    the variant passes through the points and re-analyses to the original string."""
    x = smooth_motion(parts)
    t = np.arange(x.size) / FPS
    s = structure_from_trajectory(x, t)
    frames, beta = new_points(np.random.default_rng(seed), s, rigid_s=True)
    tout = np.arange(frames[-1] + 1) / FPS
    assert check_boundary_points(s.string, tout[frames], beta) == []
    for mode in ("additive", "paper"):
        y = generalize_trajectory(x, t, s, tout[frames], beta, out_times=tout, s_mode=mode)
        np.testing.assert_array_equal(y[frames], beta)
        again = structure_from_trajectory(y, tout)
        assert again.string == s.string
        assert again.boundary_frames.tolist() == frames.tolist()


def test_tilted_plateaus_lose_their_boundaries_at_a_measured_rate():
    """Free S steps (|dbeta| < eps_dx, as the bound of docs/analysis.md allows) often fail, inherently.

    the additive form (docs/analysis.md) adds the ramp ``(dbeta - dB) * (t - tau_i) / dtau`` to an S
    segment.  A plateau tilted by more than eps_slope (1/60 deg/s) has no flat landmarks
    left, and when the tilt continues the neighbouring U/D segment's direction the
    boundary point between them is neither an extreme nor near-flat: SMSR merges the two
    segments.  Every failure below has such a tilted S segment, and the rigid-S variants
    of the very same cases never fail (previous test)."""
    rng = np.random.default_rng(7)
    fails = trials = 0
    for _ in range(300):
        parts = [(str(rng.choice(list("UDS"))), int(rng.integers(24, 100)), float(rng.uniform(2, 30)))
                 for _ in range(int(rng.integers(1, 7)))]
        x = smooth_motion(parts)
        t = np.arange(x.size) / FPS
        s = structure_from_trajectory(x, t)
        if "S" not in s.string:
            continue
        frames, beta = new_points(rng, s, rigid_s=False)
        tout = np.arange(frames[-1] + 1) / FPS
        y = generalize_trajectory(x, t, s, tout[frames], beta, out_times=tout)
        np.testing.assert_array_equal(y[frames], beta)
        trials += 1
        if structure_from_trajectory(y, tout).string != s.string:
            fails += 1
            tilt = np.abs(np.diff(beta) - np.diff(s.boundary_values)) / np.diff(tout[frames])
            is_s = np.array([c == "S" for c in s.string])
            assert np.any(tilt[is_s] > DEFAULT_PARAMS.eps_slope)
    rate = fails / trials
    print(f"free-S failure rate on clean motions: {fails}/{trials} = {rate:.1%}")
    assert trials > 150
    assert 0.4 < rate < 0.7  # measured 113/201 = 56 % (seed 7); see docs/analysis.md


def test_custom_params_are_used_by_the_bounds():
    p = SMSRParams(eps_time=0.5, eps_dx=2.0)
    assert check_boundary_points("U", [0, 0.4], [0, 3], params=p)[0].startswith("segment 0 (U): duration")
    assert reachable_final_interval("U", 0.0, params=p)[0] == pytest.approx(2 * (1 + SAFETY_MARGIN))
