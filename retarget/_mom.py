"""The motion modification (MoM) algorithm (docs/mom.md; Park, Chaffin & Martin 2004).

``mom(motion, target_world)`` adapts a recorded motion so that the effector (default
the right hand) ends on a new target, keeping the motion's structure (every
constrained channel's SMSR string), the joints' range of motion and static balance:

1. SMSR of every channel of the input (the strings to preserve).
2. Kinematic base: the support joint (the foot that moves least) keeps its recorded
   world pose in every frame and the root channels are derived; or the fixed-root
   mode.  When even the stillest foot moves more than 2 cm from its frame-0
   position, support mode falls back to fixed-root and the report says so.
3. Final posture (Eq. 6, :mod:`retarget._eq6`).
4. Trajectories (Eq. 7, :mod:`retarget._eq7`) and the generalised motion (Eq. 1).
5. Verification over the whole output (independent project FK and body model):
   hand error, ROM, balance, SMSR strings.  A failing channel (string changed or ROM
   left between boundary points) has its final interval shrunk towards the recorded
   final value and Eq. 6 is solved again; frames out of balance raise the required
   COM margin at the final frame.  What cannot be repaired is an error (or, with
   ``strict=False``, listed in ``report["violations"]``), never silently ignored.

An infeasible target raises :class:`analysis.RetargetError` with the reason (out of
reach, or reachable only by changing the structure) and the closest reachable point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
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
    generalize_motion,
    reachable_final_interval,
    rounding_margin,
    smsr_steps,
    structures_from_motion,
    written_values,
)

from ._balance import BalanceModel, out_of_balance, polygon_half_planes
from ._eq6 import (
    FrameBalance,
    PostureProblem,
    PostureSolution,
    closest_reachable,
    solve_final_posture,
)
from ._eq7 import Tail, final_capacity, plan_boundary_values, reachable_interval
from ._fk import END_SITE_SUFFIX as END_SITE
from ._fk import forward_kinematics
from ._kinbase import KinematicBase, can_derive_root, derive_root, support_path
from ._model import POSITION, ROTATION, Motion
from ._rom import RomLimits, rom_limits
from ._stance import StanceWindow, find_stance_window
from ._threads import single_blas_thread

MODES = ("support", "fixed-root")
#: Base-of-support edges farther than this from the COM are left out of Eq. 6 (metres).
EDGE_RANGE_M = 0.08
#: ROM excess below this counts as zero (degrees): float rounding of values on a limit.
ROM_TOL_DEG = 1e-6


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

    def as_dict(self) -> dict[str, float | None]:
        return {k: (None if v is None else float(v)) for k, v in self.__dict__.items()}


DEFAULT_SETTINGS = MoMSettings()


@dataclass(frozen=True, eq=False)
class MoMResult:
    """A modified motion and its verification report.

    Attributes
    ----------
    motion : Motion
        The output (same skeleton, channels, frame rate and duration).
    report : dict
        The verification report (see :func:`mom`).
    structure : MotionStructure
        SMSR of the input.
    final_posture : ndarray, shape (C,)
        The output's last frame.
    boundary_points : dict
        ``{channel: (tau (n+1,), beta (n+1,))}`` of every constrained channel.
    """

    motion: Motion
    report: dict[str, Any]
    structure: MotionStructure
    final_posture: np.ndarray
    boundary_points: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class _Whole:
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


# ---------------------------------------------------------------------- set-up
def _eps_per_channel(motion: Motion, params: SMSRParams) -> np.ndarray:
    eps = np.full(motion.n_channels, float(params.eps_dx))
    pos = np.array([c.kind == POSITION for c in motion.channels])
    eps[pos] = DEFAULT_EPS_DX_POSITION_M / float(motion.unit_m)
    return eps


def _rotation_columns(motion: Motion, joints: set[int]) -> list[int]:
    sk = motion.skeleton
    names = {sk.joints[j].name for j in joints if j != 0}
    return [c for c, ch in enumerate(motion.channels) if ch.kind == ROTATION and ch.joint in names]


def _ancestors_of(skeleton, joint: int) -> set[int]:
    out = set()
    while joint >= 0:
        out.add(joint)
        joint = skeleton.joints[joint].parent
    return out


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
    if moves[best] > settings.support_motion_m:
        return None, (f"even the stillest foot joint ({best}) moves {moves[best] * 100:.1f} cm from its "
                      f"frame-0 position (> {settings.support_motion_m * 100:.0f} cm): there is no "
                      "support joint to fix, so MoM uses the fixed-root mode"), moves
    return sk.index(best), f"{best} moves least ({moves[best] * 100:.2f} cm over the motion)", moves


def _node_joint(skeleton, name: str) -> int:
    return skeleton.index(name.removesuffix(END_SITE))


# ---------------------------------------------------------------------- intervals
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


def _window_structure(whole: _Whole, window: Motion, own: MotionStructure, columns: list[int],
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
        j = min(int(np.searchsorted(bf, w, side="right")) - 1, len(st.string) - 1)
        frames = np.concatenate([[0], bf[j + 1:] - w]).astype(np.int64)
        x = window.values[:, c]
        chans[c] = ChannelStructure(name=st.name, string=st.string[j:], boundary_frames=frames,
                                    boundary_times=window.times[frames], boundary_values=x[frames],
                                    eps_dx=st.eps_dx)
        pre = np.asarray(smsr_steps(whole.motion.values[:, c], whole.motion.times, params=params,
                                    eps_dx=float(whole.eps[c])).boundary_frames)
        tails[c] = Tail(first_from=float(st.boundary_values[j]), pre_frames=pre[pre >= w] - w)
    return MotionStructure(channels=tuple(chans), params=own.params), tails


def _window_intervals(whole: _Whole, columns: list[int], rom: RomLimits, params: SMSRParams,
                      lo: np.ndarray, hi: np.ndarray) -> None:
    """Intersect the window's final intervals with the whole trajectory's (in place).

    Boundary points before the window are frozen, so each channel's reachable final
    values chain from its last boundary point at or before the window start through
    the rest of the *whole* string: the segment that straddles the window start keeps
    its symbol measured from its recorded (frozen) start value."""
    last = whole.motion.values[-1]
    for i, c in enumerate(columns):
        st = whole.structure[c]
        j = min(int(np.searchsorted(st.boundary_frames, whole.start, side="right")) - 1, len(st.string) - 1)
        try:
            a, b = reachable_final_interval(st.string[j:], float(st.boundary_values[j]), params=params,
                                            eps_dx=float(whole.eps[c]), lower=float(rom.lower[c]),
                                            upper=float(rom.upper[c]))
        except AnalysisError:
            a = b = float(last[c])
        lo[i] = max(lo[i], min(a, last[c]))
        hi[i] = min(hi[i], max(b, last[c]))


# ---------------------------------------------------------------------- verification
def _strings(values: np.ndarray, motion: Motion, columns: list[int], params: SMSRParams,
             eps: np.ndarray) -> MotionStructure:
    return structures_from_motion(values[:, columns], motion.times, names=[motion.channels[c].name for c in columns],
                                  params=params, eps_dx=eps[columns])


def _eq7_objective(out: np.ndarray, ref: np.ndarray, times: np.ndarray) -> float:
    """Discrete ``sum_j integral (d xhat_j/dt - d x_j/dt)^2 dt`` over the given columns."""
    dt = np.diff(times)[:, None]
    dv = np.diff(out, axis=0) - np.diff(ref, axis=0)
    return float(np.sum(dv * dv / dt))


# ---------------------------------------------------------------------- the algorithm
def mom(motion: Motion, target_world: np.ndarray, *, effector: str | None = None,
        support: str = "auto", mode: str = "support", rom: RomLimits | None = None,
        params: SMSRParams = DEFAULT_PARAMS, settings: MoMSettings = DEFAULT_SETTINGS,
        s_mode: str = "additive", strict: bool = True, body: Any = None) -> MoMResult:
    """Modify ``motion`` so that the effector ends at ``target_world``.

    Parameters
    ----------
    motion : Motion
        With a skeleton, ``unit_m`` and ``up_axis`` (see :func:`retarget.with_units`).
    target_world : array_like, shape (3,)
        New target E, world coordinates, file units.
    effector : str, optional
        Joint or End Site name (default: the right hand, found by name).
    support : str
        ``"auto"`` (the foot that moves least) or a joint name.
    mode : {"support", "fixed-root"}
    rom : RomLimits, optional
        Default :func:`retarget.rom_limits` of the motion.
    params : SMSRParams
    settings : MoMSettings
    s_mode : {"additive", "paper"}
        Generalisation form of S segments (docs/analysis.md).
    strict : bool
        Raise when a constraint cannot be repaired (default); else report it.
    body : BodyModel, optional
        Default ``body_model(skeleton)``.

    Returns
    -------
    MoMResult

    Raises
    ------
    RetargetError
        No skeleton/units, unknown effector, or an infeasible target: the message gives
        the reason and the closest reachable point (also as ``err.closest_world``).
    """
    with single_blas_thread():
        return _mom(motion, target_world, effector=effector, support=support, mode=mode, rom=rom,
                    params=params, settings=settings, s_mode=s_mode, strict=strict, body=body)


def _mom(motion: Motion, target_world: np.ndarray, *, effector: str | None, support: str, mode: str,
         rom: RomLimits | None, params: SMSRParams, settings: MoMSettings, s_mode: str, strict: bool,
         body: Any, whole: _Whole | None = None) -> MoMResult:
    t_start = time.perf_counter()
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
    sk = motion.skeleton
    unit = float(motion.unit_m)
    balance = BalanceModel(motion, body)
    if effector is None:
        effector = balance.right_hand()
    pose_in = forward_kinematics(sk, motion.values)
    if not pose_in.has(effector):
        raise RetargetError(f"effector {effector!r} is not a joint or End Site of the skeleton")
    eff_joint = _node_joint(sk, effector)

    # kinematic base
    support_idx: int | None = None
    notes: list[str] = []
    feet_moved: dict[str, float] = {}
    feet = balance.feet() if mode == "support" else {}
    if mode == "support":
        reason = can_derive_root(sk)
        if reason:
            notes.append(reason + ": MoM uses the fixed-root mode")
        else:
            cands = [balance.foot_joint(f) for f in feet.values()]
            support_idx, why, feet_moved = _choose_support(motion, pose_in, cands, support, settings)
            notes.append(why)
            if support_idx is None and support == "auto" and whole is None and settings.stance_window:
                window, why = _find_window(motion, pose_in, balance, feet, settings, params)
                notes.append(why)
                if window is not None:
                    try:
                        return _stance_window_mom(motion, target, window, effector=effector, rom=rom,
                                                  params=params, settings=settings, s_mode=s_mode,
                                                  strict=strict, balance=balance, pose_in=pose_in,
                                                  notes=notes, feet_moved=feet_moved)
                    except RetargetError as e:
                        notes.append(f"support mode in the stance window could not carry the change "
                                     f"({e.args[0].split(': ', 1)[-1][:300]}); MoM uses the fixed-root mode")
    used_mode = "support" if support_idx is not None else "fixed-root"
    joints = _ancestors_of(sk, eff_joint)
    free_points: list[str] = []
    free_foot = None
    if support_idx is not None:
        joints |= set(support_path(sk, support_idx))
        for side, foot in feet.items():
            if any(support_idx in _ancestors_of(sk, _node_joint(sk, n)) for n in foot.points):
                continue  # the support foot itself
            free_foot, free_points = side, list(foot.points)
            for n in free_points:
                # a point moves with its joint's ancestors (an End Site also with its joint)
                j = _node_joint(sk, n)
                joints |= _ancestors_of(sk, j if n.endswith(END_SITE) else sk.joints[j].parent)
            break
    columns = _rotation_columns(motion, joints)
    if not columns:
        raise RetargetError(f"no rotation channel moves the effector {effector}")
    kb = KinematicBase(sk, support_idx, np.array(columns))

    # structure, ROM, intervals
    eps = _eps_per_channel(motion, params)
    structure = structures_from_motion(motion.values, motion.times, names=motion.channel_names,
                                       params=params, eps_dx=eps)
    rom = rom if rom is not None else rom_limits(motion)
    tails: dict[int, Tail] = {}
    if whole is None:
        lo, hi = _final_intervals(structure, motion, columns, rom, params, eps)
    else:
        # the window's boundary points are the whole trajectory's, from the window start on
        structure, tails = _window_structure(whole, motion, structure, columns, params)
        lo = np.full(len(columns), -np.inf)
        hi = np.full(len(columns), np.inf)
        _window_intervals(whole, columns, rom, params, lo, hi)
    x_ref = motion.values[-1, columns].copy()
    # the output is verified at the writer's precision; every bound keeps its margin
    decimals = settings.output_decimals
    round_m = rounding_margin(decimals)

    # the fixed parts of Eq. 6
    last = motion.n_frames - 1
    sup_pose = ((pose_in.rotation(support_idx)[last], pose_in.positions[last, support_idx])
                if support_idx is not None else None)
    closure = np.array([kb.index(n) for n in free_points], dtype=np.int64)
    # the free foot stays planted: its two outermost points fully, the others in height
    # only (all coordinates of three foot points are redundant equalities, which stall SLSQP)
    closure_mask = np.zeros((len(closure), 3), dtype=bool)
    if len(closure):
        closure_mask[[0, -1]] = True
        closure_mask[1:-1, "XYZ".index(motion.up_axis)] = True
    # in a stance window the input's base of support is the whole motion's (the contact
    # rule looks at the whole recording), the same one the verification judges by
    margins_in = balance.margins(pose_in) if whole is None else whole.margins[whole.start:]
    m_last = float(margins_in[last])
    base_margin = (min(settings.balance_margin_m / unit, 0.5 * m_last) if m_last >= 0
                   else m_last - 0.5 * settings.balance_slack_m / unit)
    # no foot on the floor at the final frame (flight): no balance constraint to impose
    all_edges = ((balance.edges(pose_in, last) if whole is None else
                  whole.balance.edges(whole.pose, whole.start + last))
                 if np.isfinite(m_last) else np.zeros((0, 3)))
    com_in = balance.com(pose_in)
    edge_range = EDGE_RANGE_M / unit
    edges = _near_edges(all_edges, [com_in[last, balance.floor_axes]], edge_range)
    prob_kw = {
        "kb": kb, "base_values": motion.values[-1].copy(), "support_pose": sup_pose,
        "effector": kb.index(effector), "target": target, "closure_points": closure,
        "closure_mask": closure_mask, "closure_targets": pose_in.positions[last, closure],
        "com_weights": balance.com_weights(kb.names), "floor_axes": balance.floor_axes,
        "scale": unit * 1000.0,
    }
    support_rot = pose_in.rotation(support_idx) if support_idx is not None else None

    repairs: list[str] = []
    com_margin = base_margin
    safe = np.zeros(len(columns), dtype=bool)
    ro_fails: dict[int, int] = {}
    watched: dict[int, float] = {}   # frame -> required COM margin (balance repair)
    frames: tuple[FrameBalance, ...] = ()
    eq6_iters = 0
    best = None
    for round_ in range(settings.max_repairs + 1):
        prob = PostureProblem(com_margin=com_margin, lower=lo.copy(), upper=hi.copy(), frames=frames,
                              edges=edges, **prob_kw)
        sol = solve_final_posture(prob, x_ref, maxiter=settings.maxiter if whole is None
                                  else settings.window_maxiter)
        eq6_iters += sol.iterations
        feasible = _feasible(sol, unit, settings)
        if not feasible and whole is None:
            # SLSQP may stall far from a feasible point: start again from the closest
            # reachable posture, which is feasible whenever the target is reachable
            closest = closest_reachable(prob, x_ref, maxiter=settings.maxiter)
            eq6_iters += closest.iterations
            if _feasible(closest, unit, settings):
                sol = solve_final_posture(prob, x_ref, start=closest.x, maxiter=settings.maxiter)
                eq6_iters += sol.iterations
                feasible = _feasible(sol, unit, settings)
                if not feasible:
                    # the closest-point posture meets every constraint; SLSQP could not
                    # improve Eq. 6's objective from it: keep it (a feasible, not minimal, posture)
                    sol, feasible = closest, True
                    sol = replace(sol, objective=float(np.sum((sol.x - x_ref) ** 2)),
                                  message="Eq. 6 stalled; closest-point posture kept (feasible)")
        if not feasible:
            # no final posture meets the target under the constraints the repairs have
            # uncovered (ROM on every frame, kept strings, balance of the lost frames):
            # the target is infeasible, and the diagnosis names the closest reachable point
            if whole is not None:
                # a stance window that cannot carry the change falls back to fixed-root:
                # the closest-point diagnosis (two more SLSQP runs) is not needed for that
                raise RetargetError(f"{motion.source or motion.name}: no final posture in the stance window "
                                    f"reaches the target under its constraints (Eq. 6 ended "
                                    f"{sol.hand_error * unit * 100:.1f} cm away after {len(repairs)} repairs"
                                    + (f", the last: {repairs[-1]}" if repairs else "") + ")")
            _raise_infeasible(motion, prob, x_ref, sol, columns, rom, effector, repairs)
        values, points, failed = _trajectories(motion, structure, columns, sol.x, eps, rom, s_mode, safe, params,
                                               round_m, tails)
        if failed:
            if round_ == settings.max_repairs:
                repairs.append(f"round {round_ + 1}: Eq. 7 infeasible for "
                               f"{', '.join(motion.channels[columns[i]].name for i in failed)}; repair stopped")
                break
            for i in failed:
                c = columns[i]
                exact = reachable_interval(motion.values[:, c], motion.times, structure[c], float(eps[c]),
                                           float(rom.lower[c]), float(rom.upper[c]), safe=bool(safe[i]),
                                           params=params, round_margin=round_m, tail=tails.get(c))
                if exact is not None and exact[0] - 1e-9 <= x_ref[i] <= exact[1] + 1e-9:
                    # stay inside the LP's optimum so that the QP is strictly feasible; ten
                    # times further inside each time the same channel fails again
                    ro_fails[i] = ro_fails.get(i, 0) + 1
                    pad = 1e-3 * 10 ** (ro_fails[i] - 1) * max(1.0, 0.01 * (exact[1] - exact[0]))
                    lo[i], hi[i] = max(lo[i], min(exact[0] + pad, x_ref[i])), min(hi[i], max(exact[1] - pad, x_ref[i]))
                else:
                    _shrink(lo, hi, i, sol.x[i], x_ref[i])
                repairs.append(f"round {round_ + 1}: {motion.channels[c].name} cannot reach "
                               f"{sol.x[i]:.3f} inside its ROM on every frame; final interval now "
                               f"[{lo[i]:.3f}, {hi[i]:.3f}]")
            continue
        if support_idx is not None:
            values = derive_root(sk, values, support_idx, support_rot, pose_in.positions[:, support_idx])
        # what the writer stores is what is verified (and returned)
        values = written_values(values, decimals)
        check = _verify(motion, values, pose_in, columns, structure, rom, balance, margins_in, params,
                        eps, effector, target, free_points, settings, whole)
        best = (sol, values, points, check)
        com_out = check["com"]
        edges = _near_edges(all_edges, [com_in[last, balance.floor_axes], com_out[last, balance.floor_axes]], edge_range)
        bad = check["failing_columns"]
        if (not bad and check["frames_out_of_balance"] == 0) or round_ == settings.max_repairs:
            break
        if settings.safe_all and any(check["why"][c].startswith("string") for c in bad) and not safe.all():
            # one changed string: every channel moves to landmark-preserving bounds at once
            # (strings then hold by construction), instead of one repair round per channel
            for i, c in enumerate(columns):
                if not safe[i]:
                    safe[i] = True
                    a, b = final_capacity(structure[c], float(eps[c]),
                                          safe=(motion.values[:, c], motion.times, params),
                                          round_margin=round_m, tail=tails.get(c))
                    lo[i], hi[i] = max(lo[i], min(a, x_ref[i])), min(hi[i], max(b, x_ref[i]))
            repairs.append(f"round {round_ + 1}: strings changed ("
                           + ", ".join(f"{motion.channels[c].name} {check['why'][c]}" for c in bad
                                       if check["why"][c].startswith("string"))
                           + "); landmark-preserving bounds for every channel from now on")
            bad = [c for c in bad if not check["why"][c].startswith("string")]
        for c in bad:
            i = columns.index(c)
            if not safe[i] and check["why"][c].startswith("string"):
                # from now on this channel keeps every SMSR landmark (string preserved by
                # construction); Eq. 6 must stay inside what that allows
                safe[i] = True
                a, b = final_capacity(structure[c], float(eps[c]),
                                      safe=(motion.values[:, c], motion.times, params),
                                      round_margin=round_m, tail=tails.get(c))
                lo[i], hi[i] = max(lo[i], min(a, x_ref[i])), min(hi[i], max(b, x_ref[i]))
                action = "landmark-preserving bounds from now on, final interval"
            else:
                _shrink(lo, hi, i, sol.x[i], x_ref[i])
                action = "final interval shrunk to"
            repairs.append(f"round {round_ + 1}: {motion.channels[c].name} {check['why'][c]}; "
                           f"{action} [{lo[i]:.3f}, {hi[i]:.3f}]")
        if check["frames_out_of_balance"]:
            new = _watch_frames(check, watched, margins_in, settings, unit, last)
            if last in new:
                com_margin = com_margin + max(check["balance_deficit"], 0.002 / unit)
            probe = _probe_values(motion, structure, columns, sol.x, x_ref, eps, rom, s_mode, safe, params,
                                  round_m, tails)
            frames = _frame_constraints(motion, values, probe, columns, sol.x, x_ref, watched, pose_in,
                                        support_idx, balance, last, com_in, com_out, edge_range, whole)
            repairs.append(f"round {round_ + 1}: {check['frames_out_of_balance']} frames out of balance "
                           f"(worst at frame {check['balance_worst_frame']}); Eq. 6 now also keeps the COM "
                           f"of frames {', '.join(str(f) for f in sorted(new))} inside their base of support")
    if best is None:
        raise RetargetError(f"{motion.source or motion.name}: MoM found no motion for target "
                            f"{', '.join(f'{v:.4f}' for v in target * unit)} m (world): {'; '.join(repairs[-3:])}")
    sol, values, points, check = best

    violations = []
    if check["hand_error"] * unit >= settings.hand_tolerance_m:
        violations.append(f"hand error {check['hand_error'] * unit * 1000:.3f} mm")
    if check["rom_max_excess_deg"] > ROM_TOL_DEG:
        violations.append(f"ROM exceeded by {check['rom_max_excess_deg']:.3f} deg on {check['rom_worst_channel']}")
    if check["frames_out_of_balance"]:
        violations.append(f"{check['frames_out_of_balance']} frames out of balance (worst at frame "
                          f"{check['balance_worst_frame']}, COM {check['balance_deficit'] * unit * 100:.1f} cm "
                          "beyond what the original allows)")
    broken = [n for n, ok in check["strings_equal"].items() if not ok]
    if broken:
        violations.append(f"strings changed: {', '.join(broken[:5])}")
    if violations and strict:
        raise RetargetError(f"{motion.source or motion.name}: MoM could not satisfy every constraint "
                            f"for target {', '.join(f'{v:.4f}' for v in target * unit)} m (world) after "
                            f"{len(repairs)} repairs: {'; '.join(violations)}")

    out = motion.with_values(values, meta={**motion.meta, "mom_source": motion.source or motion.name})
    names = [motion.channels[c].name for c in columns]
    report = {
        "source": motion.source or motion.name,
        "effector": effector,
        "unit_m": unit,
        "target_world": target.tolist(),
        "target_world_m": (target * unit).tolist(),
        "final_effector_world": check["hand"].tolist(),
        "hand_error_m": check["hand_error"] * unit,
        "rom_max_excess_deg": check["rom_max_excess_deg"],
        "rom_worst_channel": check["rom_worst_channel"],
        "rom_widened_to_recorded": list(rom.widened),
        "frames_out_of_balance": check["frames_out_of_balance"],
        "com_margin_min_m": check["com_margin_min"] * unit,
        "com_margin_min_frame": check["com_margin_min_frame"],
        "com_margin_min_original_m": check["com_margin_min_original"] * unit,
        "mode": used_mode,
        "requested_mode": mode,
        "support": sk.joints[support_idx].name if support_idx is not None else None,
        "mode_reason": "; ".join(notes),
        "feet_movement_m": feet_moved,
        "free_foot": free_foot,
        "free_foot_drift_m": check["free_foot_drift"] * unit if free_points else None,
        "constrained_channels": names,
        "strings_equal": check["strings_equal"],
        "solver": {
            "method": "SLSQP (Eq. 6, analytic Jacobians) + exact convex QP (Eq. 7, tau = T)",
            "status": sol.status,
            "message": sol.message,
            "success": sol.success,
            "iterations": eq6_iters,
            "eq6_objective": sol.objective,
            "eq7_objective": _eq7_objective(values[:, columns], motion.values[:, columns], motion.times),
            "repairs": repairs,
        },
        "violations": violations,
        "params": params.as_dict(),
        "settings": settings.as_dict(),
        "s_mode": s_mode,
        "output_precision": {
            "decimals": decimals, "rounding_margin": round_m,
            "verified_on": ("the values as written: rounded to " + (f"{decimals} decimals (BVH)" if decimals
                            is not None else "full precision (CSV/Parquet)")),
        },
        "time_s": time.perf_counter() - t_start,
        "output": None,
    }
    if whole is not None:
        return _window_result(whole, report, values, points, check, structure)
    return MoMResult(motion=out, report=report, structure=structure, final_posture=values[-1].copy(),
                     boundary_points=points)


# ---------------------------------------------------------------------- stance window
def _find_window(motion: Motion, pose_in, balance: BalanceModel, feet: dict[str, Any],
                 settings: MoMSettings, params: SMSRParams) -> tuple[StanceWindow | None, str]:
    """The final stance window of the feet (base-of-support contact phases), or why none."""
    bos = balance.base(pose_in)
    contact = {side: np.asarray(bos.foot_contact(side), dtype=bool) for side in feet}
    return find_stance_window(motion, pose_in, feet, balance.foot_joint, contact,
                              settings.support_motion_m, float(params.eps_time))


def _stance_window_mom(motion: Motion, target: np.ndarray, window: StanceWindow, *, effector: str,
                       rom: RomLimits | None, params: SMSRParams, settings: MoMSettings, s_mode: str,
                       strict: bool, balance: BalanceModel, pose_in, notes: list[str],
                       feet_moved: dict[str, float]) -> MoMResult:
    """Support-mode MoM inside the final stance window, the frames before it as recorded.

    The window is a motion of its own (frames ``w..K``, so Eq. 7's fixed start gives
    ``xhat(t_w) = x(t_w)``); support mode runs on it from the stance foot, with the
    whole trajectory's structure bounding the final values (:func:`_window_intervals`)
    and verifying every string, and the whole motion's balance."""
    eps = _eps_per_channel(motion, params)
    structure = structures_from_motion(motion.values, motion.times, names=motion.channel_names,
                                       params=params, eps_dx=eps)
    whole = _Whole(motion=motion, window=window, structure=structure, eps=eps, balance=balance,
                   margins=balance.margins(pose_in), pose=pose_in, notes=tuple(notes),
                   feet_moved=dict(feet_moved))
    rom = rom if rom is not None else rom_limits(motion)
    sub = motion.drop_frames(window.start)
    return _mom(sub, target, effector=effector, support=window.joint, mode="support", rom=rom, params=params,
                settings=settings, s_mode=s_mode, strict=strict, body=balance.body, whole=whole)


def _window_result(whole: _Whole, report: dict[str, Any], values: np.ndarray,
                   points: dict[str, tuple[np.ndarray, np.ndarray]], check: dict[str, Any],
                   window_structure: MotionStructure) -> MoMResult:
    """The whole motion's result from the window's: stitched output, report in file frames."""
    motion, w = whole.motion, whole.start
    full = whole.stitch(values)
    out = motion.with_values(full, meta={**motion.meta, "mom_source": motion.source or motion.name})
    pose = forward_kinematics(motion.skeleton, full)
    p = pose.position(whole.window.joint)[w:]
    drift = float(np.linalg.norm(p - p[0], axis=1).max() * motion.unit_m)
    t_w = float(motion.times[w])
    rep = dict(report)
    rep.update({
        "source": motion.source or motion.name,
        "mode": "stance-window",
        "requested_mode": "support",
        "support": whole.window.joint,
        "mode_reason": "; ".join(whole.notes),
        "feet_movement_m": whole.feet_moved,
        "stance_window": whole.window.as_report(motion, drift),
        "com_margin_min_original_m": float(whole.margins.min()) * float(motion.unit_m),
        "com_margin_min_frame": int(check["com_margin_min_frame"]),
        "window_strings": window_structure.strings(),
    })
    shifted = {name: (tau + t_w, beta) for name, (tau, beta) in points.items()}
    return MoMResult(motion=out, report=rep, structure=whole.structure, final_posture=full[-1].copy(),
                     boundary_points=shifted)


def _watch_frames(check: dict[str, Any], watched: dict[int, float], margins_in: np.ndarray,
                  settings: MoMSettings, unit: float, last: int) -> list[int]:
    """Add the worst lost frames (at most 6, 10 frames apart) to the watched set."""
    short = check["balance_short"]
    order = np.argsort(-short)
    new: list[int] = []
    for f in order:
        if short[f] <= 0 or len(new) >= 6:
            break
        if any(abs(int(f) - g) < 10 for g in new):
            continue
        f = int(f)
        m_in = float(margins_in[f])
        base = (0.5 * min(m_in, settings.balance_margin_m / unit) if m_in >= 0
                else m_in - 0.5 * settings.balance_slack_m / unit)
        # a frame lost again needs more than the linearised estimate gave it (plus 2 mm,
        # so that a near miss of the linearisation does not repeat)
        watched[f] = watched[f] + float(short[f]) + 0.002 / unit if f in watched else base
        new.append(f)
    return new


PROBE_DEG = 0.5


def _probe_values(motion: Motion, structure: MotionStructure, columns: list[int], x_sol: np.ndarray,
                  x_ref: np.ndarray, eps: np.ndarray, rom: RomLimits, s_mode: str, safe: np.ndarray,
                  params: SMSRParams, round_m: float, tails: dict[int, Tail]) -> np.ndarray:
    """Output of Eq. 7 when every channel that did not move changes by ``PROBE_DEG``.

    The balance constraints of intermediate frames need each channel's response to a
    change of its final value, also for channels the last solution left alone."""
    finals = x_sol.copy()
    still = np.abs(x_sol - x_ref) <= 1e-9
    up = x_ref + PROBE_DEG <= rom.upper[columns]
    finals[still] = np.where(up, x_ref + PROBE_DEG, x_ref - PROBE_DEG)[still]
    values, _, _ = _trajectories(motion, structure, columns, finals, eps, rom, s_mode, safe, params, round_m, tails)
    return values


def _frame_constraints(motion: Motion, values: np.ndarray, probe: np.ndarray, columns: list[int],
                       x_sol: np.ndarray, x_ref: np.ndarray, watched: dict[int, float], pose_in,
                       support_idx: int | None,
                       balance: BalanceModel, last: int, com_in: np.ndarray, com_out: np.ndarray,
                       near: float, whole: _Whole | None = None) -> tuple[FrameBalance, ...]:
    """Balance constraints of the watched frames, linearised around the latest output
    (in a stance window, on the whole motion's base of support)."""
    change = x_sol - x_ref
    moved = np.abs(change) > 1e-9
    out = []
    base = balance.base(pose_in) if whole is None else whole.balance.base(whole.pose)
    offset = 0 if whole is None else whole.start
    for f, margin in sorted(watched.items()):
        if f == last:
            continue
        gain = np.zeros(len(columns))
        gain[moved] = (values[f, columns] - motion.values[f, columns])[moved] / change[moved]
        still = ~moved
        probe_change = probe[-1, columns] - x_ref
        ok = still & (np.abs(probe_change) > 1e-12)
        gain[ok] = (probe[f, columns] - motion.values[f, columns])[ok] / probe_change[ok]
        sp = ((pose_in.rotation(support_idx)[f], pose_in.positions[f, support_idx])
              if support_idx is not None else None)
        out.append(FrameBalance(frame=f, base_values=motion.values[f].copy(), gain=gain, support_pose=sp,
                                edges=_near_edges(polygon_half_planes(balance.polygon(base, f + offset)),
                                                  [com_in[f, balance.floor_axes], com_out[f, balance.floor_axes]],
                                                  near),
                                margin=float(margin)))
    return tuple(out)


def _near_edges(edges: np.ndarray, points: list[np.ndarray], near: float) -> np.ndarray:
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


def _shrink(lo: np.ndarray, hi: np.ndarray, i: int, x: float, ref: float) -> None:
    """Shrink a channel's final interval towards the recorded value: half the change it needed."""
    d = abs(x - ref)
    lo[i] = max(lo[i], ref - 0.5 * d)
    hi[i] = min(hi[i], ref + 0.5 * d)


def _feasible(sol: PostureSolution, unit: float, settings: MoMSettings) -> bool:
    return (sol.hand_error * unit < 0.5 * settings.hand_tolerance_m
            and sol.closure_error * unit < 1e-3 and sol.com_slack > -1e-6 / unit
            and all(s > -1e-6 / unit for s in sol.frame_slack))


def _trajectories(motion: Motion, structure: MotionStructure, columns: list[int], finals: np.ndarray,
                  eps: np.ndarray, rom: RomLimits, s_mode: str, safe: np.ndarray, params: SMSRParams,
                  round_m: float = 0.0, tails: dict[int, Tail] | None = None,
                  ) -> tuple[np.ndarray, dict[str, tuple[np.ndarray, np.ndarray]], list[int]]:
    sts = [structure[c] for c in columns]
    cols = np.array(columns)
    betas, _, failed = plan_boundary_values(motion.values, motion.times, sts, cols, finals, eps[cols],
                                            rom.lower[cols], rom.upper[cols],
                                            safe=safe, params=params, round_margin=round_m,
                                            tails=[(tails or {}).get(c) for c in columns])
    points = {st.name: (np.asarray(st.boundary_times, dtype=np.float64), b) for st, b in zip(sts, betas)}
    return generalize_motion(motion.values, motion.times, structure, points, s_mode=s_mode), points, failed


def _verify(motion: Motion, values: np.ndarray, pose_in, columns: list[int], structure: MotionStructure,
            rom: RomLimits, balance: BalanceModel, margins_in: np.ndarray, params: SMSRParams,
            eps: np.ndarray, effector: str, target: np.ndarray, free_points: list[str],
            settings: MoMSettings, whole: _Whole | None = None) -> dict[str, Any]:
    """Every constraint checked on the output with the project's FK and body model.

    ``values`` are the output at the writer's precision.  With ``whole`` (a stance
    window) the strings and the balance are judged on the whole trajectory: the
    recorded frames before the window followed by ``values``; per-frame arrays used by
    the repairs (``balance_short``, ``balance_worst_frame``) stay window frames."""
    unit = float(motion.unit_m)
    pose = forward_kinematics(motion.skeleton, values)
    hand = pose.position(effector)[-1]
    excess = rom.excess(values)
    rot_cols = [c for c, ch in enumerate(motion.channels)
                if ch.kind == ROTATION and ch.joint != motion.skeleton.root.name]
    ex = excess[rot_cols]
    worst = int(np.argmax(ex)) if len(ex) else 0
    offset = 0
    if whole is None:
        out_struct = _strings(values, motion, columns, params, eps)
        margins_out = balance.margins(pose)
    else:
        full = whole.stitch(values)
        out_struct = _strings(full, whole.motion, columns, params, whole.eps)
        structure = whole.structure
        margins_in = whole.margins
        margins_out = whole.balance.margins(forward_kinematics(motion.skeleton, full))
        offset = whole.start
    equal = {}
    failing, why = [], {}
    for c, st in zip(columns, out_struct):
        ok = st.string == structure[c].string
        equal[st.name] = ok
        if not ok:
            failing.append(c)
            why[c] = f"string {structure[c].string} became {st.string}"
        elif excess[c] > ROM_TOL_DEG:
            failing.append(c)
            why[c] = f"leaves its ROM by {excess[c]:.3f} deg"
    bad = out_of_balance(margins_in, margins_out, settings.balance_slack_m / unit)
    with np.errstate(invalid="ignore"):
        short = np.where(bad, np.where(margins_in >= 0, -margins_out,
                                       (margins_in - settings.balance_slack_m / unit) - margins_out), 0.0)
    deficit = float(short.max()) if bad.any() else 0.0
    short = short[offset:]
    drift = 0.0
    if free_points:
        idx = [pose.index(n) for n in free_points]
        drift = float(np.linalg.norm(pose.positions[:, idx] - pose_in.positions[:, idx], axis=2).max())
    return {
        "hand": hand, "hand_error": float(np.linalg.norm(hand - target)),
        "rom_max_excess_deg": float(ex[worst]) if len(ex) else 0.0,
        "rom_worst_channel": motion.channels[rot_cols[worst]].name if len(ex) else None,
        "strings_equal": equal, "failing_columns": failing, "why": why,
        "frames_out_of_balance": int(bad.sum()), "balance_deficit": deficit, "com": balance.com(pose),
        "balance_worst_frame": int(np.argmax(short)) if short.size and short.max() > 0 else None,
        "balance_short": short,
        "com_margin_min": float(margins_out.min()), "com_margin_min_frame": int(np.argmin(margins_out)),
        "com_margin_min_original": float(margins_in.min()),
        "free_foot_drift": drift,
    }


def _raise_infeasible(motion: Motion, prob: PostureProblem, x_ref: np.ndarray, sol: PostureSolution,
                      columns: list[int], rom: RomLimits, effector: str, repairs: list[str]) -> None:
    """Diagnose why Eq. 6 has no solution and raise with the closest reachable point."""
    unit = float(motion.unit_m)
    near = closest_reachable(prob, x_ref)
    cols = np.array(columns)
    rom_only = PostureProblem(**{**prob.__dict__, "lower": np.minimum(rom.lower[cols], x_ref),
                                 "upper": np.maximum(rom.upper[cols], x_ref)})
    near_rom = closest_reachable(rom_only, x_ref)
    dist = near.hand_error * unit
    where = ", ".join(f"{v:.4f}" for v in near.hand * unit)
    if near_rom.hand_error * unit < 0.5e-3 and dist >= 0.5e-3:
        # which channels would have to leave their structure's reachable interval
        need = [motion.channels[c].name for i, c in enumerate(columns)
                if near_rom.x[i] < prob.lower[i] - 1e-6 or near_rom.x[i] > prob.upper[i] + 1e-6]
        reason = ("needs a structure change: the target is within the range of motion but only with "
                  f"channels {', '.join(need[:6])} outside the final values their strings allow")
        kind = "structure"
    else:
        reason = "out of reach under the range of motion, balance and kinematic-base constraints"
        kind = "reach"
    limits = []
    tight = 1e-4 / unit
    for i, c in enumerate(columns):
        for bound, side in ((prob.lower[i], "lower"), (prob.upper[i], "upper")):
            if abs(near.x[i] - bound) < 1e-4:
                at_rom = abs(bound - (rom.lower[c] if side == "lower" else rom.upper[c])) < 1e-6
                limits.append(f"{motion.channels[c].name} at its {side} "
                              f"{'ROM limit' if at_rom else 'structure/ROM-on-every-frame limit'} {bound:.2f} deg")
    if len(prob.edges) and near.com_slack < tight:
        limits.append("COM at the edge of the base of support in the final frame")
    for fb, slack in zip(prob.frames, near.frame_slack):
        if slack < tight:
            limits.append(f"COM at the edge of the base of support in frame {fb.frame}")
    if limits:
        reason += "; limited by " + ", ".join(limits[:8]) + (" ..." if len(limits) > 8 else "")
    if repairs:
        reason += (f" (bounds tightened by {len(repairs)} repairs, so that every frame stays in "
                   "its range of motion and balance and every string is kept)")
    err = RetargetError(f"{motion.source or motion.name}: target {', '.join(f'{v:.4f}' for v in prob.target * unit)} m "
                        f"(world) for {effector} is infeasible: {reason}; the closest reachable point is "
                        f"({where}) m (world), {dist * 100:.1f} cm away")
    err.reason = kind  # type: ignore[attr-defined]
    err.closest_world = near.hand.copy()  # type: ignore[attr-defined]
    err.closest_distance_m = dist  # type: ignore[attr-defined]
    err.limits = limits  # type: ignore[attr-defined]
    raise err
