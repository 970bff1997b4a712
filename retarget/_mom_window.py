"""MoM in the final stance window: the whole motion around the window (docs/mom.md).

When no foot is still over the whole motion, support mode runs on the final stance
window (frames ``w..K``, a motion of its own, so that Eq. 7's fixed start gives
``xhat(t_w) = x(t_w)``) with the recorded frames before it kept.  The structure, the
balance and the strings are still judged on the whole trajectory: the helpers here
carry the whole motion's boundary points into the window's plan.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from analysis import (
    AnalysisError,
    ChannelStructure,
    MotionStructure,
    SMSRParams,
    reachable_final_interval,
    smsr_steps,
)

from ._balance import BalanceModel
from ._eq7 import Tail
from ._model import Motion
from ._rom import RomLimits
from ._stance import StanceWindow, find_stance_window


@dataclass(frozen=True, eq=False)
class Whole:
    """The whole motion around a final stance window (support mode runs on the window).

    Frames before ``start`` are kept as recorded; the structure, the balance and the
    strings are judged on the whole trajectory (the window's output stitched after
    the recorded prefix)."""

    motion: Motion
    window: StanceWindow
    structure: MotionStructure
    eps: np.ndarray
    balance: BalanceModel
    margins: np.ndarray
    pose: Any
    notes: tuple[str, ...]
    feet_moved: dict[str, float]

    @property
    def start(self) -> int:
        return self.window.start

    def stitch(self, window_values: np.ndarray) -> np.ndarray:
        """The recorded frames before the window followed by the window's output."""
        return np.concatenate([self.motion.values[:self.start], window_values], axis=0)


def find_window(motion: Motion, pose_in, balance: BalanceModel, feet: dict[str, Any],
                support_motion_m: float, params: SMSRParams) -> tuple[StanceWindow | None, str]:
    """The final stance window of the feet (base-of-support contact phases), or why none."""
    bos = balance.base(pose_in)
    contact = {side: np.asarray(bos.foot_contact(side), dtype=bool) for side in feet}
    return find_stance_window(motion, pose_in, feet, balance.foot_joint, contact,
                              support_motion_m, float(params.eps_time))


def _straddling(st: ChannelStructure, start: int) -> int:
    """Index of the segment of ``st`` that holds frame ``start`` (the last one at the end)."""
    return min(int(np.searchsorted(st.boundary_frames, start, side="right")) - 1, len(st.string) - 1)


def window_structure(whole: Whole, window: Motion, own: MotionStructure, columns: list[int],
                     params: SMSRParams) -> tuple[MotionStructure, dict[int, Tail]]:
    """The structure MoM plans the window with: each constrained channel's boundary
    points are the whole trajectory's from the window start on (window frames), the
    first one at the window start itself; the other channels keep the window's own SMSR.

    The first segment is the tail of the whole segment that straddles the window start
    (its symbol judged from that segment's frozen start value, :class:`Tail`)."""
    w = whole.start
    chans = list(own.channels)
    tails: dict[int, Tail] = {}
    for c in columns:
        st = whole.structure[c]
        bf = np.asarray(st.boundary_frames)
        j = _straddling(st, w)
        frames = np.concatenate([[0], bf[j + 1:] - w]).astype(np.int64)
        x = window.values[:, c]
        chans[c] = ChannelStructure(name=st.name, string=st.string[j:], boundary_frames=frames,
                                    boundary_times=window.times[frames], boundary_values=x[frames],
                                    eps_dx=st.eps_dx)
        pre = np.asarray(smsr_steps(whole.motion.values[:, c], whole.motion.times, params=params,
                                    eps_dx=float(whole.eps[c])).boundary_frames)
        tails[c] = Tail(first_from=float(st.boundary_values[j]), pre_frames=pre[pre >= w] - w)
    return MotionStructure(channels=tuple(chans), params=own.params), tails


def window_intervals(whole: Whole, columns: list[int], rom: RomLimits,
                     params: SMSRParams) -> tuple[np.ndarray, np.ndarray]:
    """The window's final intervals: what the whole trajectory's strings allow.

    Boundary points before the window are frozen, so each channel's reachable final
    values chain from its last boundary point at or before the window start through
    the rest of the *whole* string: the segment that straddles the window start keeps
    its symbol measured from its recorded (frozen) start value."""
    lo = np.full(len(columns), -np.inf)
    hi = np.full(len(columns), np.inf)
    last = whole.motion.values[-1]
    for i, c in enumerate(columns):
        st = whole.structure[c]
        j = _straddling(st, whole.start)
        try:
            a, b = reachable_final_interval(st.string[j:], float(st.boundary_values[j]), params=params,
                                            eps_dx=float(whole.eps[c]), lower=float(rom.lower[c]),
                                            upper=float(rom.upper[c]))
        except AnalysisError:
            a = b = float(last[c])
        lo[i] = max(lo[i], min(a, last[c]))
        hi[i] = min(hi[i], max(b, last[c]))
    return lo, hi
