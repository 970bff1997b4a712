"""MoM's balance repair: a frame lost again is corrected by how much it answered the last raise.

The real case: two punches of CMU 02_05 (the 5th and 7th reach-and-return cycles of
``benchmarks/reach_family.py``) at 30 fps in a studio's layout (``tests/studio.py``).
MoM on the 5th with the 7th's peak hand as the target at the 5th's peak used to end one
frame 0.07 cm out of balance when its 8 rounds ran out (the frame next to the event lost
eight rounds in a row); it must now adapt it, with the hand on the target at the event
by the tests' own FK of the output.
"""

from __future__ import annotations

import numpy as np
import pytest
from studio import read_bvh, studio_layout, world_fk

from retarget import effector_peak, find_effector, forward_kinematics, mom, task_frame, with_units
from retarget.modification._repair import MIN_RESPONSE, _watch_frames
from retarget.modification._setup import DEFAULT_SETTINGS
from store.formats import bvh, load

#: the cycles' frames in 02_05 after its T-pose frame (reach_family.cut_trial: first frame, length)
C5, C7 = (784, 175), (1129, 183)


@pytest.fixture(scope="module")
def punches(data_dir):
    motion, _ = with_units(load(data_dir / "cmu" / "bvh" / "02" / "02_05.bvh"))
    motion = motion.drop_frames(1)
    out = []
    for start, n in (C5, C7):
        cut = motion.with_values(motion.values[start:start + n],
                                 times=motion.times[start:start + n] - motion.times[start])
        out.append(with_units(studio_layout(cut).motion)[0])
    return out


def test_a_punch_next_to_its_event_is_balanced_within_the_rounds(punches, tmp_path):
    c5, c7 = punches
    hand = find_effector(c5.skeleton, "right_hand")
    pose7 = forward_kinematics(c7.skeleton, c7.values)
    peak7 = effector_peak(c7, "right_hand")
    goal_task = task_frame(c7, pose=pose7).to_task(pose7.position(hand)[peak7])
    tf5 = task_frame(c5)
    target = tf5.to_world(goal_task)
    event = effector_peak(c5, "right_hand")
    result = mom(c5, target, event=event, mode="support")   # strict: raises if any constraint fails
    assert result.report["frames_out_of_balance"] == 0
    assert result.report["mode"] == "support"
    # the hand at the event, by the tests' own reader and plain FK of the written file
    path = tmp_path / "c5_to_c7.bvh"
    bvh.save(result.motion, path)
    joints, values, _ = read_bvh(path)
    pos, _ = world_fk(joints, values)
    k = [j.name for j in joints].index(hand)
    assert np.linalg.norm(pos[event, k] - target) * c5.unit_m < 1e-3


def test_the_raise_follows_the_secant_of_the_last_two_losses():
    unit = 0.01  # cm files
    margins_in = np.full(40, 0.03 / unit)
    watched: dict[int, float] = {}
    lost: dict[int, tuple[float, float]] = {}

    def lose(frame: int, short_m: float) -> None:
        short = np.zeros(40)
        short[frame] = short_m / unit
        _watch_frames({"balance_short": short}, watched, margins_in, DEFAULT_SETTINGS, unit, 39, lost)

    cushion = 0.002 / unit
    lose(16, 0.001)
    base = 0.5 * min(0.03, DEFAULT_SETTINGS.margin_m) / unit
    assert watched[16] == pytest.approx(base)
    lose(16, 0.001)                       # no history: the shortfall and the cushion
    r1 = base + 0.1 + cushion
    assert watched[16] == pytest.approx(r1)
    lose(16, 0.0009)                      # answered 0.01 cm of a 0.3 cm raise: the floor
    r2 = r1 + 0.09 / MIN_RESPONSE + cushion
    assert watched[16] == pytest.approx(r2)
    lose(16, 0.0004)                      # answered 0.05 of the last raise's 0.38 cm
    response = max(MIN_RESPONSE, (0.09 - 0.04) / (r2 - r1))
    assert response == MIN_RESPONSE
    assert watched[16] == pytest.approx(r2 + 0.04 / response + cushion)
    lose(30, 0.01)                        # another frame starts at the base margin
    assert watched[30] == pytest.approx(base)
    lose(30, 0.01)
    q1 = base + 1.0 + cushion
    lose(30, 0.003)                       # answered 0.7 of a 1.2 cm raise: the secant itself
    response = (1.0 - 0.3) / (q1 - base)
    assert MIN_RESPONSE < response < 1.0
    assert watched[30] == pytest.approx(q1 + 0.3 / response + cushion)
