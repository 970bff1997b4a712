"""MoM's set-up: the caller's request, the kinematic base and the posture problem.

Steps 1-3 of :func:`retarget.mom` (docs/mom.md) before any solve: check the input,
choose the kinematic base (support joint, fixed root, or the final stance window),
the channels MoM may change, and everything Eq. 6 keeps fixed over the repair
rounds (:class:`Plan`).

When no foot is still over the whole motion, support mode runs on the final stance
window (frames ``w..K``, a motion of its own, so that Eq. 7's fixed start gives
``xhat(t_w) = x(t_w)``) with the recorded frames before it kept.  The structure, the
balance and the strings are still judged on the whole trajectory (:class:`Whole`):
the window helpers carry the whole motion's boundary points into the window's plan.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from analysis import (
    BVH_DECIMALS,
    DEFAULT_EPS_DX_POSITION_M,
    DEFAULT_PARAMS,
    AnalysisError,
    ChannelStructure,
    MotionStructure,
    RetargetError,
    SMSRParams,
    reachable_final_interval,
    rounding_margin,
    smsr_steps,
    structures_from_motion,
)

from ..body._balance import BalanceModel
from ..body._rom import RomLimits, rom_limits
from ..kinematics._fk import END_SITE_SUFFIX as END_SITE
from ..kinematics._model import POSITION, ROTATION, Motion
from ._eq7 import Tail, segment_step_bounds
from ._event import EventForm, event_capacity, event_channel_forms, split_at_event, with_event
from ._kinbase import KinematicBase, can_derive_root, support_path
from ._stance import StanceWindow, find_stance_window

MODES = ("support", "fixed-root")
#: Base-of-support edges farther than this from the COM are left out of Eq. 6 (metres).
EDGE_RANGE_M = 0.08


@dataclass(frozen=True)
class MoMSettings:
    """Tunables of MoM (echoed in every report).

    Attributes
    ----------
    hand_tolerance_m : float
        Acceptance of target acquisition (docs/mom.md: < 1 mm).
    support_motion_m : float
        A support joint must stay within this distance of its frame-0 position
        (docs/mom.md: 2 cm), else support mode falls back to fixed-root.
    balance_margin_m : float
        COM margin required inside the base of support at the final frame (capped by
        half the original's margin there), so that the frames before it keep some.
    balance_slack_m : float
        How much further outside a frame that was already outside may go (docs/mom.md: 1 cm).
    max_repairs : int
        Rounds of repair (re-solving Eq. 6 with shrunk intervals / more margin).
    safe_all : bool
        On the first changed string, give every constrained channel landmark-preserving
        bounds (one repair round) rather than only the channels whose string changed.
    maxiter : int
        SLSQP iterations.
    output_decimals : int or None
        Decimals of the writer the output is meant for (BVH: 6; None: an exact writer,
        CSV/Parquet).  The output *is* the values at that precision and is verified as
        such; every structure bound keeps the rounding margin ``10**-d`` (docs/mom.md).
    stance_window : bool
        When no foot is still over the whole motion, run support mode in the final
        stance window (else fixed-root at once).
    window_maxiter : int
        SLSQP iterations of Eq. 6 inside a stance window before the window counts as
        unable to carry the change (fixed-root follows).  The window solves that
        succeed on the CMU data converge in 15-30 iterations; one that runs to 300
        costs up to a minute and still fails.
    length_scale : float
        Size of the body relative to the body the lengths above are meant for (a new
        body's hip-height ratio to its sample, SPEC section 5): the support radius, the
        balance margin and slack, the edge range of Eq. 6 and the base of support's
        contact thresholds scale with it, so that a body and motion scaled by ``s`` with
        the target scaled by ``s`` give the same joint angles (scale invariance).
        Echoed in reports only when it is not 1.
    """

    hand_tolerance_m: float = 1e-3
    support_motion_m: float = 0.02
    balance_margin_m: float = 0.01
    balance_slack_m: float = 0.01
    max_repairs: int = 8
    maxiter: int = 300
    safe_all: bool = True
    output_decimals: int | None = BVH_DECIMALS
    stance_window: bool = True
    window_maxiter: int = 60
    length_scale: float = 1.0

    def as_dict(self) -> dict[str, float | None]:
        return {k: (None if v is None else float(v)) for k, v in self.__dict__.items()
                if k != "length_scale" or v != 1.0}

    @property
    def support_radius_m(self) -> float:
        """``support_motion_m`` for this body (times ``length_scale``)."""
        return self.support_motion_m * self.length_scale

    @property
    def margin_m(self) -> float:
        """``balance_margin_m`` for this body."""
        return self.balance_margin_m * self.length_scale

    @property
    def slack_m(self) -> float:
        """``balance_slack_m`` for this body."""
        return self.balance_slack_m * self.length_scale

    @property
    def edge_range_m(self) -> float:
        """:data:`EDGE_RANGE_M` for this body."""
        return EDGE_RANGE_M * self.length_scale


DEFAULT_SETTINGS = MoMSettings()


@dataclass(frozen=True)
class Request:
    """The caller's choices for one MoM run: the keyword arguments of :func:`retarget.mom`."""

    effector: str | None = None
    support: str = "auto"
    mode: str = "support"
    rom: RomLimits | None = None
    params: SMSRParams = DEFAULT_PARAMS
    settings: MoMSettings = DEFAULT_SETTINGS
    s_mode: str = "additive"
    strict: bool = True
    body: Any = None
    #: frame of the motion at which the effector must reach the target (None: the last)
    event: int | None = None


@dataclass(frozen=True, eq=False)
class Base:
    """The kinematic base MoM chose, and why.

    Attributes
    ----------
    support : int or None
        Index of the support joint; None in fixed-root mode.
    feet : dict
        The body model's feet by side (empty in fixed-root mode as requested).
    feet_moved : dict
        Each foot joint's largest distance from its frame-0 position (metres).
    notes : tuple of str
        Why this base (the report's ``mode_reason``).
    window : StanceWindow or None
        The final stance window to try first (no foot is still over the whole motion).
    """

    support: int | None
    feet: dict[str, Any]
    feet_moved: dict[str, float]
    notes: tuple[str, ...]
    window: StanceWindow | None = None


@dataclass(frozen=True, eq=False)
class Chain:
    """What MoM may change: the rotation channels that move the effector (and, in
    support mode, the support path and the free foot's points, which stay planted)."""

    columns: list[int]
    kb: KinematicBase
    free_foot: str | None
    free_points: list[str]


@dataclass(frozen=True, eq=False)
class Plan:
    """The posture problem: everything the repair rounds share (Eq. 6's fixed parts,
    the input's structure and the precision the output is verified at).

    ``lo``/``hi`` are the first rounds' final intervals of ``chain.columns``; the
    repairs tighten copies of them."""

    motion: Motion
    target: np.ndarray
    effector: str
    request: Request
    pose_in: Any
    balance: BalanceModel
    base: Base
    chain: Chain
    structure: MotionStructure
    eps: np.ndarray
    rom: RomLimits
    tails: dict[int, Tail]
    lo: np.ndarray
    hi: np.ndarray
    x_ref: np.ndarray
    round_m: float
    margins_in: np.ndarray
    base_margin: float
    all_edges: np.ndarray
    com_in: np.ndarray
    edges: np.ndarray
    fixed: dict[str, Any]
    whole: Whole | None
    #: the frame Eq. 6 solves for (the target's frame; the last one by default)
    event: int = -1
    #: each constrained channel's value at the event as a function of its boundary
    #: offsets (:mod:`._event`); None when the event is the last frame (the paper's MoM)
    forms: tuple[EventForm, ...] | None = None
    #: the structure Eq. 7 plans on: ``structure`` with the event as a via-point where
    #: it splits a segment (:func:`._event.with_event`); None: ``structure`` itself
    planned: MotionStructure | None = None
    #: Eq. 7's per-channel parts that do not depend on the final values (weights, step
    #: bounds, ROM rows), filled by the first plan (:func:`._eq7.plan_boundary_values`),
    #: and under ``"eq1"`` Eq. 1 prepared for the plan's boundary times
    #: (:class:`analysis.MotionGeneralizer`, :func:`._repair.trajectories`)
    eq7_cache: dict = field(default_factory=dict)

    @property
    def planning(self) -> MotionStructure:
        return self.structure if self.planned is None else self.planned

    @property
    def unit(self) -> float:
        return float(self.motion.unit_m)

    @property
    def last(self) -> int:
        return self.motion.n_frames - 1

    @property
    def settings(self) -> MoMSettings:
        return self.request.settings

    @property
    def columns(self) -> list[int]:
        return self.chain.columns

    @property
    def edge_range(self) -> float:
        return self.settings.edge_range_m / self.unit

    @property
    def name(self) -> str:
        return self.motion.source or self.motion.name


# ---------------------------------------------------------------------- stance window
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


# ---------------------------------------------------------------------- input
def checked_target(motion: Motion, target_world: Any, mode: str) -> np.ndarray:
    """The target as a (3,) array, once the motion and the mode are fit for MoM."""
    if motion.skeleton is None:
        raise RetargetError(f"{motion.source or motion.name}: MoM needs a skeleton (BVH or ASF/AMC)")
    if motion.unit_m is None or motion.up_axis is None:
        raise RetargetError(f"{motion.source or motion.name}: units or up axis unknown; "
                            "load it through retarget.with_units first")
    if mode not in MODES:
        raise RetargetError(f"mode must be one of {MODES}, got {mode!r}")
    if motion.n_frames < 2:
        raise RetargetError(f"{motion.source or motion.name}: MoM needs at least 2 frames")
    target = np.asarray(target_world, dtype=np.float64).reshape(-1)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise RetargetError(f"target must be 3 finite numbers, got {target_world!r}")
    return target


def checked_event(motion: Motion, event: Any) -> int | None:
    """The event frame as an int in ``1..n_frames-1`` (None: the last frame)."""
    if event is None:
        return None
    if isinstance(event, (bool, np.bool_)) or not isinstance(event, (int, np.integer)):
        raise RetargetError(f"event must be a frame index (int), got {event!r}", params=("event",))
    e = int(event)
    last = motion.n_frames - 1
    if not 1 <= e <= last:
        raise RetargetError(f"{motion.source or motion.name}: event frame {e} is outside 1..{last} "
                            "(frame 0 is the fixed start of every trajectory)", params=("event",))
    return None if e == last else e


# ---------------------------------------------------------------------- kinematic base
def kinematic_base(motion: Motion, pose_in, balance: BalanceModel, request: Request,
                   whole: Whole | None) -> Base:
    """Step 2: the support joint (the foot that moves least), fixed-root, or a stance window."""
    if request.mode != "support":
        return Base(support=None, feet={}, feet_moved={}, notes=())
    feet = balance.feet()
    reason = can_derive_root(motion.skeleton)
    if reason:
        return Base(support=None, feet=feet, feet_moved={}, notes=(reason + ": MoM uses the fixed-root mode",))
    cands = [balance.foot_joint(f) for f in feet.values()]
    support, why, feet_moved = _choose_support(motion, pose_in, cands, request.support, request.settings)
    if support is None and request.support == "auto" and whole is None and request.settings.stance_window:
        window, why_window = find_window(motion, pose_in, balance, feet, request.settings.support_radius_m,
                                         request.params)
        return Base(support=None, feet=feet, feet_moved=feet_moved, notes=(why, why_window), window=window)
    return Base(support=support, feet=feet, feet_moved=feet_moved, notes=(why,))


def _choose_support(motion: Motion, pose, candidates: list[str], support: str,
                    settings: MoMSettings) -> tuple[int | None, str, dict[str, float]]:
    """Support joint index (or None for fixed-root), the reason, each candidate's movement (m)."""
    sk = motion.skeleton

    def moved(name: str) -> float:
        p = pose.position(name)
        return float(np.linalg.norm(p - p[0], axis=1).max() * motion.unit_m)
    moves = {name: moved(name) for name in candidates}
    if support != "auto":
        if not sk.has(support):
            raise RetargetError(f"support joint {support!r}: the skeleton has no joint of that name")
        moves[support] = moved(support)
        return sk.index(support), (f"support joint {support} chosen by the caller (moves "
                                   f"{moves[support] * 100:.1f} cm over the motion)"), moves
    if not candidates:
        return None, "no foot joints found: fixed-root mode", moves
    best = min(candidates, key=lambda n: moves[n])
    if moves[best] > settings.support_radius_m:
        return None, (f"even the stillest foot joint ({best}) moves {moves[best] * 100:.1f} cm from its "
                      f"frame-0 position (> {settings.support_radius_m * 100:.0f} cm): there is no "
                      "support joint to fix, so MoM uses the fixed-root mode"), moves
    return sk.index(best), f"{best} moves least ({moves[best] * 100:.2f} cm over the motion)", moves


def node_joint(skeleton, name: str) -> int:
    return skeleton.index(name.removesuffix(END_SITE))


def _ancestors_of(skeleton, joint: int) -> set[int]:
    out = set()
    while joint >= 0:
        out.add(joint)
        joint = skeleton.joints[joint].parent
    return out


def constrained_chain(motion: Motion, effector: str, base: Base) -> Chain:
    """The rotation channels MoM changes: the effector's ancestors, in support mode also
    the support path and the joints that carry the free foot's points."""
    sk = motion.skeleton
    joints = _ancestors_of(sk, node_joint(sk, effector))
    free_points: list[str] = []
    free_foot = None
    if base.support is not None:
        joints |= set(support_path(sk, base.support))
        for side, foot in base.feet.items():
            if any(base.support in _ancestors_of(sk, node_joint(sk, n)) for n in foot.points):
                continue  # the support foot itself
            free_foot, free_points = side, list(foot.points)
            for n in free_points:
                # a point moves with its joint's ancestors (an End Site also with its joint)
                j = node_joint(sk, n)
                joints |= _ancestors_of(sk, j if n.endswith(END_SITE) else sk.joints[j].parent)
            break
    names = {sk.joints[j].name for j in joints if j != 0}
    columns = [c for c, ch in enumerate(motion.channels) if ch.kind == ROTATION and ch.joint in names]
    if not columns:
        raise RetargetError(f"no rotation channel moves the effector {effector}")
    return Chain(columns=columns, kb=KinematicBase(sk, base.support, np.array(columns)),
                 free_foot=free_foot, free_points=free_points)


# ---------------------------------------------------------------------- the posture problem
def eps_per_channel(motion: Motion, params: SMSRParams) -> np.ndarray:
    eps = np.full(motion.n_channels, float(params.eps_dx))
    pos = np.array([c.kind == POSITION for c in motion.channels])
    eps[pos] = DEFAULT_EPS_DX_POSITION_M / float(motion.unit_m)
    return eps


def _final_intervals(structure: MotionStructure, motion: Motion, columns: list[int], rom: RomLimits,
                     params: SMSRParams, eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo = np.empty(len(columns))
    hi = np.empty(len(columns))
    last = motion.values[-1]
    for i, c in enumerate(columns):
        st = structure[c]
        try:
            a, b = reachable_final_interval(st.string, float(st.boundary_values[0]), params=params,
                                            eps_dx=float(eps[c]), lower=float(rom.lower[c]),
                                            upper=float(rom.upper[c]))
        except AnalysisError:
            a = b = float(last[c])
        # the recorded final value is always reachable (the recording itself)
        lo[i] = min(a, last[c])
        hi[i] = max(b, last[c])
    return lo, hi


def _event_intervals(structure: MotionStructure, motion: Motion, columns: list[int], rom: RomLimits,
                     eps: np.ndarray, forms: tuple[EventForm, ...], round_m: float,
                     tails: dict[int, Tail]) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 6's bounds at an event frame: the values each channel's structure lets the
    event sample take from the fixed start (:func:`._event.event_capacity`,
    the ROM on the boundary values and on the event sample; ROM on every sample is the
    repairs' business, as at the final frame)."""
    lo = np.empty(len(columns))
    hi = np.empty(len(columns))
    for i, (c, form) in enumerate(zip(columns, forms)):
        st = structure[c]
        x_e = float(motion.values[form.frame, c])
        d_lo, d_hi = segment_step_bounds(st, float(eps[c]), round_margin=round_m, tail=tails.get(c))
        bv = np.asarray(st.boundary_values, dtype=np.float64)
        box_lo = np.minimum(float(rom.lower[c]) - bv, 0.0)
        box_hi = np.maximum(float(rom.upper[c]) - bv, 0.0)
        box_lo[0] = box_hi[0] = 0.0
        # the final value may move where the event needs it (:func:`._event.final_change`)
        cap = event_capacity(form, d_lo, d_hi, box_lo, box_hi, final=None)
        a, b = (x_e, x_e) if cap is None else (x_e + cap[0], x_e + cap[1])
        a, b = max(a, float(rom.lower[c])), min(b, float(rom.upper[c]))
        # the recorded event value is always reachable (the recording itself)
        lo[i], hi[i] = min(a, x_e), max(b, x_e)
    return lo, hi


def _eq6_fixed(motion: Motion, target: np.ndarray, effector: str, pose_in, balance: BalanceModel,
               base: Base, chain: Chain, last: int) -> dict[str, Any]:
    """The parts of Eq. 6 no repair changes (:class:`PostureProblem`'s keyword arguments),
    at frame ``last`` (the event frame; the last frame by default)."""
    kb = chain.kb
    sup_pose = ((pose_in.rotation(base.support)[last], pose_in.positions[last, base.support])
                if base.support is not None else None)
    closure = np.array([kb.index(n) for n in chain.free_points], dtype=np.int64)
    # the free foot stays planted: its two outermost points fully, the others in height
    # only (all coordinates of three foot points are redundant equalities, which stall SLSQP)
    closure_mask = np.zeros((len(closure), 3), dtype=bool)
    if len(closure):
        closure_mask[[0, -1]] = True
        closure_mask[1:-1, "XYZ".index(motion.up_axis)] = True
    if len(closure) == 2:
        # two points (a foot without toe tip: ankle and toe): their distance is fixed, so
        # the second point's coordinate along the foot repeats the first point's equalities
        along = pose_in.positions[last, closure[1]] - pose_in.positions[last, closure[0]]
        closure_mask[1, int(np.argmax(np.abs(along)))] = False
    return {
        "kb": kb, "base_values": motion.values[last].copy(), "support_pose": sup_pose,
        "effector": kb.index(effector), "target": target, "closure_points": closure,
        "closure_mask": closure_mask, "closure_targets": pose_in.positions[last, closure],
        "com_weights": balance.com_weights(kb.names), "floor_axes": balance.floor_axes,
        "scale": float(motion.unit_m) * 1000.0,
    }


def posture_plan(motion: Motion, target: np.ndarray, effector: str, request: Request, pose_in,
                 balance: BalanceModel, base: Base, chain: Chain, whole: Whole | None) -> Plan:
    """Step 3's set-up: the structure to keep, the final intervals it allows, the balance
    the final frame needs and the fixed parts of Eq. 6."""
    params, settings, columns = request.params, request.settings, chain.columns
    eps = eps_per_channel(motion, params)
    structure = structures_from_motion(motion.values, motion.times, names=motion.channel_names,
                                       params=params, eps_dx=eps)
    rom = request.rom if request.rom is not None else rom_limits(motion)
    round_m = rounding_margin(settings.output_decimals)
    tails: dict[int, Tail] = {}
    if whole is not None:
        # the window's boundary points are the whole trajectory's, from the window start on
        structure, tails = window_structure(whole, motion, structure, columns, params)
    last = motion.n_frames - 1 if request.event is None else int(request.event)
    forms = planned = None
    if last != motion.n_frames - 1:
        # in a stance window the parts would start before the window (frozen frames):
        # the whole structure with a via-point there, the parts verified on the output
        planned = (split_at_event(structure, motion.values, motion.times, columns, last, eps) if whole is None
                   else with_event(structure, motion.values, motion.times, columns, last, eps, tails))
        forms = tuple(event_channel_forms([planned[c] for c in columns], motion.values, motion.times,
                                          columns, last, request.s_mode))
        lo, hi = _event_intervals(planned, motion, columns, rom, eps, forms, round_m, tails)
    elif whole is None:
        lo, hi = _final_intervals(structure, motion, columns, rom, params, eps)
    else:
        lo, hi = window_intervals(whole, columns, rom, params)
    unit = float(motion.unit_m)
    # in a stance window the input's base of support is the whole motion's (the contact
    # rule looks at the whole recording), the same one the verification judges by
    margins_in = balance.margins(pose_in) if whole is None else whole.margins[whole.start:]
    m_last = float(margins_in[last])
    base_margin = (min(settings.margin_m / unit, 0.5 * m_last) if m_last >= 0
                   else m_last - 0.5 * settings.slack_m / unit)
    # no foot on the floor at the final frame (flight): no balance constraint to impose
    all_edges = ((balance.edges(pose_in, last) if whole is None else
                  whole.balance.edges(whole.pose, whole.start + last))
                 if np.isfinite(m_last) else np.zeros((0, 3)))
    com_in = balance.com(pose_in)
    edges = near_edges(all_edges, [com_in[last, balance.floor_axes]], settings.edge_range_m / unit)
    return Plan(motion=motion, target=target, effector=effector, request=request, pose_in=pose_in,
                balance=balance, base=base, chain=chain, structure=structure, eps=eps, rom=rom, tails=tails,
                lo=lo, hi=hi, x_ref=motion.values[last, columns].copy(),
                # the output is verified at the writer's precision; every bound keeps its margin
                round_m=round_m,
                margins_in=margins_in, base_margin=base_margin, all_edges=all_edges, com_in=com_in,
                edges=edges, fixed=_eq6_fixed(motion, target, effector, pose_in, balance, base, chain, last),
                whole=whole, event=last, forms=forms, planned=planned)


def near_edges(edges: np.ndarray, points: list[np.ndarray], near: float) -> np.ndarray:
    """The base-of-support edges that can become active: within ``near`` of the COM
    projection of the original or of the latest output (at least the two nearest).

    SLSQP's cost grows steeply with its number of constraints, and an edge 20 cm
    from the COM cannot bind for a 30 cm change of the hand."""
    if len(edges) <= 2:
        return edges
    slack = np.min([edges[:, 2] - edges[:, :2] @ p for p in points], axis=0)
    keep = slack < near
    keep[np.argsort(slack)[:2]] = True
    return edges[keep]
