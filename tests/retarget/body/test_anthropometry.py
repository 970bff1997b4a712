"""Population anthropometry and new bodies, checked against published figures and independent arithmetic.

* Stature percentiles: ANSUR II's published P5/P50/P95 (Gordon et al. 2014; women
  152.5/162.6/174.0 cm, men 164.8/175.5/187.0 cm), typed here, not read from the table.
* A skeleton's stature and link lengths: the rest pose summed by hand from pybvh's offsets.
* Drillis & Contini links: Winter's fractions (Fig. 4.1) typed here.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pybvh
import pytest

from analysis import MotionLibError
from retarget import BodyRequest, Skeleton, estimate_stature, new_body, with_units
from retarget.body import percentile_for_stature, stature_for_percentile
from retarget.body._anthropometry import extrapolation_warning
from store.formats import load

#: (sex, percentile) -> stature in metres, as published for ANSUR II.
PUBLISHED = {("female", 5): 1.525, ("female", 50): 1.626, ("female", 95): 1.740,
             ("male", 5): 1.648, ("male", 50): 1.755, ("male", 95): 1.870}


@pytest.fixture(scope="module")
def m0201(data_dir):
    motion, _ = with_units(load(data_dir / "cmu" / "bvh" / "02" / "02_01.bvh"))
    return motion.drop_frames(1)


def _pybvh_rest(path):
    """Rest-pose position of every node (joints and end sites) by summing pybvh's offsets."""
    ref = pybvh.read_bvh_file(str(path))
    pos = {}
    for node in ref.nodes:
        base = pos[node.parent.name] if node.parent is not None else np.zeros(3)
        pos[node.name] = base + np.asarray(node.offset, dtype=float)
    return pos


@pytest.mark.parametrize(("sex", "p"), sorted(PUBLISHED))
def test_stature_percentiles_are_the_published_ones(sex, p):
    assert stature_for_percentile(sex, p) == pytest.approx(PUBLISHED[(sex, p)], abs=5e-4)
    assert percentile_for_stature(sex, PUBLISHED[(sex, p)]) == pytest.approx(p, abs=0.05)


def test_female_p5_is_1525(m0201):
    body = new_body(m0201, BodyRequest.parse("female p5"))
    assert body.stature_m == pytest.approx(1.525, abs=5e-4)
    assert body.sex == "female" and body.percentile == 5
    # ratio mode: every link is the sample's times the stature ratio
    k = 1.525 / body.sample_stature_m
    for link in body.links:
        assert link["length_m"] == pytest.approx(link["sample_m"] * k, rel=1e-9), link["link"]


def test_stature_from_the_legs_by_hand(data_dir, m0201):
    """(thigh + shank) / 0.491 with the joints' rest positions summed from pybvh's offsets."""
    pos = _pybvh_rest(data_dir / "cmu" / "bvh" / "02" / "02_01.bvh")
    leg = np.mean([np.linalg.norm(pos[f"{s}Leg"] - pos[f"{s}UpLeg"]) + np.linalg.norm(pos[f"{s}Foot"] - pos[f"{s}Leg"])
                   for s in ("Left", "Right")])
    h, how = estimate_stature(m0201.skeleton, m0201.unit_m)
    assert h == pytest.approx(leg * m0201.unit_m / (0.530 - 0.039), rel=1e-12)
    assert 1.6 < h < 1.8 and "legs" in how


def test_drillis_links(m0201):
    body = new_body(m0201, BodyRequest(stature_m=1.60, lengths="drillis"))
    got = {x["link"]: x for x in body.links}
    for link, frac in (("upper_arm", 0.186), ("forearm", 0.146), ("thigh", 0.245), ("shank", 0.246)):
        for side in ("left", "right"):
            assert got[f"{side}_{link}"]["length_m"] == pytest.approx(frac * 1.60, rel=1e-9)
            assert "Drillis" in got[f"{side}_{link}"]["source"]
    assert got["shoulder_width"]["length_m"] == pytest.approx(0.259 * 1.60, rel=1e-9)
    # hands and feet keep the sample's proportions (scaled by the stature ratio)
    k = 1.60 / body.sample_stature_m
    assert got["left_foot"]["length_m"] == pytest.approx(got["left_foot"]["sample_m"] * k, rel=1e-9)
    # the legs are Drillis's, so the stature estimate of the new skeleton is the request
    assert estimate_stature(body.skeleton, m0201.unit_m)[0] == pytest.approx(1.60, rel=1e-9)


def test_skeleton_body_takes_its_offsets(data_dir, m0201):
    other, _ = with_units(load(data_dir / "cmu" / "bvh" / "05" / "05_01.bvh"))
    body = new_body(m0201, BodyRequest(skeleton=other.skeleton, skeleton_unit_m=other.unit_m,
                                       skeleton_source="05_01.bvh"))
    ref = pybvh.read_bvh_file(str(data_dir / "cmu" / "bvh" / "05" / "05_01.bvh"))
    offsets = {n.name: np.asarray(n.offset, dtype=float) for n in ref.nodes if not n.is_end_site()}
    for j in body.skeleton.joints:
        np.testing.assert_allclose(j.offset, offsets[j.name], atol=1e-12, err_msg=j.name)
    # the channels and hierarchy stay the sample's
    assert body.skeleton.channels() == m0201.skeleton.channels()


def test_skeleton_mismatch_names_the_first_joint(data_dir, m0201):
    asf, _ = with_units(load(data_dir / "cmu" / "asfamc" / "01_01.amc"))
    with pytest.raises(MotionLibError, match=r"01.asf: joint 1 differs: 'root' \(parent None\) where the "
                                             r"sample has 'Hips' \(parent None\)"):
        new_body(m0201, BodyRequest(skeleton=asf.skeleton, skeleton_unit_m=asf.unit_m, skeleton_source="01.asf"))
    # one joint renamed deep in the hierarchy, and one joint too few
    joints = list(m0201.skeleton.joints)
    joints[7] = replace(joints[7], name="Knee")
    renamed = Skeleton(tuple(joints))
    with pytest.raises(MotionLibError, match=rf"joint 8 differs: 'Knee' \(parent '{joints[joints[7].parent].name}'\)"):
        new_body(m0201, BodyRequest(skeleton=renamed, skeleton_unit_m=m0201.unit_m, skeleton_source="x.bvh"))
    short = Skeleton(tuple(m0201.skeleton.joints[:-1]))
    with pytest.raises(MotionLibError, match=r"joint 31 'RThumb' is in the sample only"):
        new_body(m0201, BodyRequest(skeleton=short, skeleton_unit_m=m0201.unit_m, skeleton_source="x.bvh"))


def test_requests_and_extrapolation():
    with pytest.raises(MotionLibError, match="female pNN"):
        BodyRequest.parse("tall")
    with pytest.raises(MotionLibError, match="between p1 and p99"):
        stature_for_percentile("female", 99.5)
    with pytest.raises(MotionLibError, match="needs a sex"):
        BodyRequest(percentile=5)
    # women's mean 1.628 m, sd 0.064 m (ANSUR II): 1.40 m is 3.6 sd below
    assert "extrapolation" in extrapolation_warning(1.40, "female")
    assert extrapolation_warning(1.60, "female") is None
    assert extrapolation_warning(1.70, None) is None and "extrapolation" in extrapolation_warning(2.1, None)
