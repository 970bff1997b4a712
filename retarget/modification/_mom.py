"""The motion modification (MoM) algorithm (docs/mom.md; Park, Chaffin & Martin 2004).

``mom(motion, target_world)`` adapts a recorded motion so that the effector (default
the right hand) ends on a new target, keeping the motion's structure (every
constrained channel's SMSR string), the joints' range of motion and static balance.
This module runs the steps in order and writes the report; each step is a module of
this package:

0. The body's own layout (:mod:`._layout`): rooted at the body root (joints above
   the pelvis are pass-through, kept as recorded), constant position channels folded
   into OFFSETs; then well-conditioned angles (:mod:`._conditioning`): joints whose
   Euler channels sit near gimbal lock are solved in angles relative to the motion's
   mean posture.  The result comes back in the file's channels
   (:func:`in_file_channels`, :meth:`._layout.Layout.in_file`).
1. SMSR of every channel of the input (the strings to preserve) and the input checks
   (:mod:`._setup`).
2. Kinematic base (:mod:`._kinbase`, chosen in :mod:`._setup`): the support joint (the
   foot that moves least) keeps its recorded world pose in every frame and the root
   channels are derived; or the fixed-root mode.  When even the stillest foot moves
   more than 2 cm from its frame-0 position, MoM looks for the final stance window
   (:mod:`._stance`), else falls back to fixed-root and the report says so.
3. Final posture (Eq. 6, :mod:`._eq6`), inside each channel's reachable final interval.
4. Trajectories (Eq. 7, :mod:`._eq7`) and the generalised motion (Eq. 1).
5. Verification over the whole output (:mod:`._verify`: independent project FK and
   body model): hand error, ROM, balance, SMSR strings.  Failures are repaired in
   rounds (:mod:`._repair`): a failing channel (string changed or ROM left between
   boundary points) has its final interval shrunk towards the recorded final value
   and Eq. 6 is solved again; frames out of balance raise the required COM margin at
   the final frame.  What cannot be repaired is an error (or, with ``strict=False``,
   listed in ``report["violations"]``), never silently ignored.

An infeasible target raises :class:`analysis.RetargetError` with the reason (out of
reach, or reachable only by changing the structure) and the closest reachable point
(:func:`._verify.infeasible_error`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from analysis import (
    DEFAULT_PARAMS,
    MotionStructure,
    RetargetError,
    SMSRParams,
    structures_from_motion,
)

from ..body._balance import BalanceModel
from ..body._rom import RomLimits, rom_limits
from ..kinematics._fk import forward_kinematics
from ..kinematics._model import Motion
from ._conditioning import MIDDLE_DEG, AngleReference, Conditioning, condition_for
from ._layout import normalise
from ._repair import Rounds, solve_with_repairs
from ._setup import (
    DEFAULT_SETTINGS,
    EDGE_RANGE_M,
    MODES,
    Base,
    MoMSettings,
    Plan,
    Request,
    Whole,
    checked_event,
    checked_target,
    constrained_chain,
    eps_per_channel,
    kinematic_base,
    posture_plan,
)
from ._threads import single_blas_thread
from ._verify import ROM_TOL_DEG, eq7_objective, violations

__all__ = ["DEFAULT_SETTINGS", "EDGE_RANGE_M", "MODES", "ROM_TOL_DEG", "MoMResult", "MoMSettings", "mom"]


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
        The output's last frame (with a target at an event: the recorded last frame,
        unless a constraint needed it changed).
    boundary_points : dict
        ``{channel: (tau (n+1,), beta (n+1,))}`` of every constrained channel.
    """

    motion: Motion
    report: dict[str, Any]
    structure: MotionStructure
    final_posture: np.ndarray
    boundary_points: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


def mom(motion: Motion, target_world: np.ndarray, *, effector: str | None = None,
        support: str = "auto", mode: str = "support", rom: RomLimits | None = None,
        params: SMSRParams = DEFAULT_PARAMS, settings: MoMSettings = DEFAULT_SETTINGS,
        s_mode: str = "additive", strict: bool = True, body: Any = None,
        event: int | None = None, angles: AngleReference | None = None) -> MoMResult:
    """Modify ``motion`` so that the effector ends at ``target_world`` (or reaches it at
    frame ``event``).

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
    event : int, optional
        Frame (index into ``motion.values``, ``1..n_frames-1``) at which the effector must
        be on the target: a reach that goes out and comes back meets its target at the
        peak, not at the last frame (SPEC section 5, :mod:`._event`).  Eq. 6 then solves
        the posture at that frame, Eq. 7 shapes ``[0, t_e]`` from the initial posture and
        ``[t_e, T]`` back to the recorded final posture, and every constraint is verified
        on every frame.  Default: the last frame (the paper's MoM).
    angles : AngleReference, optional
        Which joints to solve in reference-relative angles and their reference: a
        library motion's stored one (``Library.angle_reference``; a variant's is its
        source's), so that MoM keeps the strings the library stores (docs/mom.md, "One
        structure per joint").  Default: computed from this motion's own mean posture
        (:func:`retarget.modification._conditioning.condition`).

    Returns
    -------
    MoMResult

    Raises
    ------
    RetargetError
        No skeleton/units, unknown effector, or an infeasible target: the message gives
        the reason and the closest reachable point (also as ``err.closest_world``).
        A refusal on the chosen kinematic base also has ``err.mode``: ``"support"`` or
        ``"fixed-root"`` (the latter also after a stance window fell back to it).
    """
    request = Request(effector=effector, support=support, mode=mode, rom=rom, params=params,
                      settings=settings, s_mode=s_mode, strict=strict, body=body, event=event)
    layout = normalise(motion) if motion.skeleton is not None else None
    work = layout.internal if layout is not None else motion
    if layout is not None and rom is not None:
        request = replace(request, rom=layout.rom_limits(rom))
    cond = None if work.skeleton is None else condition_for(
        work, angles, layout is not None and layout.converted_root)
    if cond is not None:
        request = replace(request, rom=cond.rom_limits(request.rom if request.rom is not None
                                                       else rom_limits(work)))
    with single_blas_thread():
        result = _mom(cond.internal if cond is not None else work, target_world, request)
    result = in_file_channels(result, work, cond)
    if angles is not None:  # (the report of a motion outside a library is as it was)
        result.report["angles"]["reference"] = "given (a library motion's stored reference)"
    return layout.in_file(result) if layout is not None else result


def in_file_channels(result: MoMResult, motion: Motion, cond: Conditioning | None) -> MoMResult:
    """The solver's result in the file's own channels (step 0 undone; docs/mom.md).

    Where :func:`retarget.modification._conditioning.condition` converted joints, the
    solver ran on their reference-relative angles; the output comes back in the file's
    channels, and the report's ``angles`` entry says which joints were converted
    (``strings_equal`` and ``boundary_points`` are then of the channels MoM worked on).
    """
    if cond is None:
        result.report["angles"] = {"parameterisation": "file channels", "converted_joints": []}
        return result
    values = cond.to_file(result.motion.values)
    out = replace(result.motion, skeleton=motion.skeleton, channels=motion.channels, values=values)
    report = dict(result.report)
    report["angles"] = {
        "parameterisation": "relative to the motion's mean posture of each converted joint",
        "converted_joints": list(cond.joints),
        "reason": f"median |middle Euler angle| above {MIDDLE_DEG:g} deg (near gimbal lock)",
    }
    return replace(result, motion=out, report=report, final_posture=values[-1].copy())



def _mom(motion: Motion, target_world: np.ndarray, request: Request, whole: Whole | None = None) -> MoMResult:
    """The steps of :func:`mom` in order (``whole``: running inside a final stance window)."""
    t_start = time.perf_counter()
    target = checked_target(motion, target_world, request.mode)
    if whole is None:
        request = replace(request, event=checked_event(motion, request.event))
    balance = BalanceModel(motion, request.body, request.settings.length_scale)
    effector = request.effector if request.effector is not None else balance.right_hand()
    pose_in = forward_kinematics(motion.skeleton, motion.values)
    if not pose_in.has(effector):
        raise RetargetError(f"effector {effector!r} is not a joint or End Site of the skeleton")
    base = kinematic_base(motion, pose_in, balance, request, whole)
    if base.window is not None:
        try:
            return _stance_window_mom(motion, target, base, replace(request, effector=effector), balance, pose_in)
        except RetargetError as e:
            why = (f"support mode in the stance window could not carry the change "
                   f"({e.args[0].split(': ', 1)[-1][:300]}); MoM uses the fixed-root mode")
            base = replace(base, window=None, notes=(*base.notes, why))
    try:
        plan, rounds, values, points, check, broken = _solve(motion, target, effector, request, pose_in,
                                                             balance, base, whole)
    except RetargetError as e:
        # the kinematic base the refusal was reached in: a caller that would retry in
        # fixed-root mode (store.simulate.adapt_first_feasible) knows it already ran
        e.mode = "fixed-root" if base.support is None else "support"  # type: ignore[attr-defined]
        raise
    report = _report(plan, rounds, broken, t_start)
    if plan.forms is not None:
        # only with a target at an event (the paper's final-frame report is unchanged)
        report["event"] = {"frame": plan.event, "time_s": float(motion.times[plan.event]),
                           "final_effector_world": _effector_at(motion, values, plan.effector, -1).tolist(),
                           "final_changed_deg": float(np.abs(values[-1] - motion.values[-1]).max())}
    if whole is not None:
        return _window_result(whole, report, values, points, check, plan.structure)
    out = motion.with_values(values, meta={**motion.meta, "mom_source": plan.name})
    return MoMResult(motion=out, report=report, structure=plan.structure, final_posture=values[-1].copy(),
                     boundary_points=points)


def _solve(motion: Motion, target: np.ndarray, effector: str, request: Request, pose_in, balance: BalanceModel,
           base: Base, whole: Whole | None) -> tuple[Plan, Rounds, np.ndarray, dict, dict[str, Any], list[str]]:
    """Steps 3-5 on the chosen kinematic base: the plan, the repair rounds and the verified output."""
    chain = constrained_chain(motion, effector, base)
    plan = posture_plan(motion, target, effector, request, pose_in, balance, base, chain, whole)
    rounds = solve_with_repairs(plan)
    if rounds.best is None:
        raise RetargetError(f"{plan.name}: MoM found no motion for target "
                            f"{', '.join(f'{v:.4f}' for v in target * plan.unit)} m (world): "
                            f"{'; '.join(rounds.repairs[-3:])}")
    _, values, points, check = rounds.best
    broken = violations(check, plan.unit, request.settings.hand_tolerance_m)
    if broken and request.strict:
        raise RetargetError(f"{plan.name}: MoM could not satisfy every constraint "
                            f"for target {', '.join(f'{v:.4f}' for v in target * plan.unit)} m (world) after "
                            f"{len(rounds.repairs)} repairs: {'; '.join(broken)}")
    return plan, rounds, values, points, check, broken


def _effector_at(motion: Motion, values: np.ndarray, effector: str, frame: int) -> np.ndarray:
    """World position of the effector at one frame of ``values`` (file units)."""
    return forward_kinematics(motion.skeleton, values[[frame]]).position(effector)[0]


def _report(plan: Plan, rounds: Rounds, broken: list[str], t_start: float) -> dict[str, Any]:
    """The verification report of the best output (docs/mom.md)."""
    motion, columns, base, request = plan.motion, plan.columns, plan.base, plan.request
    sol, values, _, check = rounds.best
    unit = plan.unit
    decimals = request.settings.output_decimals
    return {
        "source": plan.name,
        "effector": plan.effector,
        "unit_m": unit,
        "target_world": plan.target.tolist(),
        "target_world_m": (plan.target * unit).tolist(),
        "final_effector_world": check["hand"].tolist(),
        "hand_error_m": check["hand_error"] * unit,
        "rom_max_excess_deg": check["rom_max_excess_deg"],
        "rom_worst_channel": check["rom_worst_channel"],
        "rom_widened_to_recorded": list(plan.rom.widened),
        "frames_out_of_balance": check["frames_out_of_balance"],
        "com_margin_min_m": check["com_margin_min"] * unit,
        "com_margin_min_frame": check["com_margin_min_frame"],
        "com_margin_min_original_m": check["com_margin_min_original"] * unit,
        "mode": "support" if base.support is not None else "fixed-root",
        "requested_mode": request.mode,
        "support": motion.skeleton.joints[base.support].name if base.support is not None else None,
        "mode_reason": "; ".join(base.notes),
        "feet_movement_m": base.feet_moved,
        "free_foot": plan.chain.free_foot,
        "free_foot_drift_m": check["free_foot_drift"] * unit if plan.chain.free_points else None,
        "constrained_channels": [motion.channels[c].name for c in columns],
        "strings_equal": check["strings_equal"],
        "solver": {
            "method": "SLSQP (Eq. 6, analytic Jacobians) + exact convex QP (Eq. 7, tau = T)",
            "status": sol.status,
            "message": sol.message,
            "success": sol.success,
            "iterations": rounds.eq6_iters,
            "eq6_objective": sol.objective,
            "eq7_objective": eq7_objective(values[:, columns], motion.values[:, columns], motion.times),
            "repairs": rounds.repairs,
        },
        "violations": broken,
        "params": request.params.as_dict(),
        "settings": request.settings.as_dict(),
        "s_mode": request.s_mode,
        "output_precision": {
            "decimals": decimals, "rounding_margin": plan.round_m,
            "verified_on": ("the values as written: rounded to " + (f"{decimals} decimals (BVH)" if decimals
                            is not None else "full precision (CSV/Parquet)")),
        },
        "time_s": time.perf_counter() - t_start,
        "output": None,
    }


# ---------------------------------------------------------------------- stance window
def _stance_window_mom(motion: Motion, target: np.ndarray, base: Base, request: Request,
                       balance: BalanceModel, pose_in) -> MoMResult:
    """Support mode in the final stance window ``base.window``, the frames before it as recorded.

    The window is a motion of its own (frames ``w..K``, so Eq. 7's fixed start gives
    ``xhat(t_w) = x(t_w)``); support mode runs on it from the stance foot, with the
    whole trajectory's structure bounding the final values
    (:func:`retarget.modification._setup.window_intervals`) and verifying every string, and the
    whole motion's balance."""
    window = base.window
    params = request.params
    eps = eps_per_channel(motion, params)
    structure = structures_from_motion(motion.values, motion.times, names=motion.channel_names,
                                       params=params, eps_dx=eps)
    whole = Whole(motion=motion, window=window, structure=structure, eps=eps, balance=balance,
                  margins=balance.margins(pose_in), pose=pose_in, notes=tuple(base.notes),
                  feet_moved=dict(base.feet_moved))
    rom = request.rom if request.rom is not None else rom_limits(motion)
    event = request.event
    if event is not None:
        if event < window.start + 1:
            # the frames before the window are kept as recorded: the posture there cannot move
            raise RetargetError(f"{motion.source or motion.name}: the event frame {event} is not inside the "
                                f"final stance window (frames {window.start}..{motion.n_frames - 1})")
        event -= window.start
    sub = motion.drop_frames(window.start)
    return _mom(sub, target, replace(request, support=window.joint, mode="support", rom=rom, body=balance.body,
                                     event=event), whole=whole)


def _window_result(whole: Whole, report: dict[str, Any], values: np.ndarray,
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
    if "event" in rep:
        rep["event"] = {**rep["event"], "frame": int(rep["event"]["frame"]) + w,
                        "time_s": float(motion.times[int(rep["event"]["frame"]) + w])}
    shifted = {name: (tau + t_w, beta) for name, (tau, beta) in points.items()}
    return MoMResult(motion=out, report=rep, structure=whole.structure, final_posture=full[-1].copy(),
                     boundary_points=shifted)
