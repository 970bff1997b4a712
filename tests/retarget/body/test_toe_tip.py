"""A foot whose skeleton ends at the toe joint gets its toe tip estimated (issue 21).

The oracle is the real toe: CMU's BVH has a toe End Site past the toe joint; the studio
copy of the same take (``tests/studio.py``: the same world motion, every End Site at its
joint) has none.  The copy's base of support, with the estimated tips, must be the
original's, and the tips must lie where CMU's End Sites are.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull
from studio import studio_layout

from retarget import base_of_support, body_model, center_of_mass, forward_kinematics, with_units
from retarget.body._anthropometry import TOE_FRACTION
from store.formats import bvh

#: ANSUR II toe length (foot length - ball-of-foot length) over stature, the published
#: survey's means (women 0.0395, men 0.0400): the constant must sit between them
ANSUR_TOE_RANGE = (0.0395, 0.0400)


def _pair(data_dir, trial: str, start: int, end: int):
    motion, _ = with_units(bvh.load(data_dir / "cmu" / "bvh" / trial[:2] / f"{trial}.bvh", skip_frames="auto"))
    cut = motion.with_values(motion.values[start:end:4], times=motion.times[start:end:4] - motion.times[start])
    copy, _ = with_units(studio_layout(motion.with_values(motion.values[start:end],
                                                          times=motion.times[start:end] - motion.times[start])).motion)
    return cut, copy


def _hull_area(points: np.ndarray) -> float:
    return float(ConvexHull(points).volume) if len(points) >= 3 else 0.0


def test_the_toe_fraction_is_ansur_iis():
    assert ANSUR_TOE_RANGE[0] - 5e-4 <= TOE_FRACTION <= ANSUR_TOE_RANGE[1] + 5e-4


@pytest.mark.parametrize("trial,start,end", [("02_05", 400, 700), ("02_06", 1102, 1282)])
def test_the_studio_copy_has_the_originals_base_of_support(data_dir, trial, start, end):
    cmu, studio = _pair(data_dir, trial, start, end)
    body_c, body_s = body_model(cmu.skeleton), body_model(studio.skeleton)
    assert body_c.toe_tips == {}  # CMU has toe End Sites: nothing estimated
    assert set(body_s.toe_tips) == {"left", "right"}
    pose_c = forward_kinematics(cmu.skeleton, cmu.values)
    pose_s = forward_kinematics(studio.skeleton, studio.values)
    # the estimated tip lies within 2 cm of CMU's real toe End Site, on the floor plane
    for side, (ankle, toe, length) in body_s.toe_tips.items():
        real = pose_c.position(f"{'Left' if side == 'left' else 'Right'}ToeBase_EndSite") * cmu.unit_m
        bos = base_of_support(body_s, pose_s, "Y", unit_m=studio.unit_m, fps=studio.fps)
        k = bos.point_names.index(f"{toe} toe tip (estimated)")
        est = bos.points[:, k] * studio.unit_m
        assert np.median(np.linalg.norm(est - real[:, [2, 0]], axis=1)) < 0.02
        assert 0.05 < length * studio.unit_m < 0.09  # an adult's toes
    bos_c = base_of_support(body_c, pose_c, "Y", unit_m=cmu.unit_m, fps=cmu.fps)
    bos_s = base_of_support(body_s, pose_s, "Y", unit_m=studio.unit_m, fps=studio.fps)
    # support areas by scipy's hull of the contact points, frame by frame (m^2)
    areas = np.array([[_hull_area(b.points[f][b.contact[f]] * u) for b, u in
                       ((bos_c, cmu.unit_m), (bos_s, studio.unit_m))] for f in range(len(cmu.values))])
    both = (areas > 0).all(axis=1)
    assert both.mean() > 0.8
    ratio = areas[both, 1] / areas[both, 0]
    assert 0.85 < np.median(ratio) < 1.15, np.median(ratio)
    # the balance margins agree to 1 cm on the frames both stand on
    m_c = bos_c.margin(center_of_mass(body_c, pose_c)) * cmu.unit_m
    m_s = bos_s.margin(center_of_mass(body_s, pose_s)) * studio.unit_m
    assert np.median(np.abs(m_c[both] - m_s[both])) < 0.01


def test_without_the_estimate_the_base_is_a_third_smaller(data_dir):
    """What the estimate fixes: the copy's feet end at the ball of the foot."""
    from dataclasses import replace

    _, studio = _pair(data_dir, "02_05", 400, 700)
    body_s = body_model(studio.skeleton)
    pose_s = forward_kinematics(studio.skeleton, studio.values)
    with_tips = base_of_support(body_s, pose_s, "Y", unit_m=studio.unit_m, fps=studio.fps)
    without = base_of_support(replace(body_s, toe_tips={}), pose_s, "Y", unit_m=studio.unit_m, fps=studio.fps)
    f = len(studio.values) // 2
    a1 = _hull_area(with_tips.points[f][with_tips.contact[f]])
    a0 = _hull_area(without.points[f][without.contact[f]])
    assert a0 < 0.8 * a1
