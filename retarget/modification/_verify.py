"""MoM's verification: every constraint checked on the output (docs/mom.md, step 5).

The output is checked with the project's FK and body model, at the writer's
precision: hand error, ROM, balance and every constrained channel's SMSR string.
A target no final posture can meet is diagnosed here too (out of reach, reachable
only by changing the structure, or only by losing the balance of frames before the
last) with the closest reachable point.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from analysis import MotionStructure, RetargetError, SMSRParams, structures_from_motion

from ..body._balance import out_of_balance
from ..body._rom import RomLimits
from ..kinematics._fk import forward_kinematics
from ..kinematics._model import ROTATION, Motion
from ._eq6 import CLOSEST_MAXITER, PostureProblem, PostureSolution, closest_reachable
from ._setup import Plan

#: ROM excess below this counts as zero (degrees): float rounding of values on a limit.
ROM_TOL_DEG = 1e-6


def _strings(values: np.ndarray, motion: Motion, columns: list[int], params: SMSRParams,
             eps: np.ndarray) -> MotionStructure:
    return structures_from_motion(values[:, columns], motion.times, names=[motion.channels[c].name for c in columns],
                                  params=params, eps_dx=eps[columns])


def eq7_objective(out: np.ndarray, ref: np.ndarray, times: np.ndarray) -> float:
    """Discrete ``sum_j integral (d xhat_j/dt - d x_j/dt)^2 dt`` over the given columns."""
    dt = np.diff(times)[:, None]
    dv = np.diff(out, axis=0) - np.diff(ref, axis=0)
    return float(np.sum(dv * dv / dt))


def verify(plan: Plan, values: np.ndarray) -> dict[str, Any]:
    """Every constraint checked on the output with the project's FK and body model.

    ``values`` are the output at the writer's precision.  In a stance window
    (``plan.whole``) the strings and the balance are judged on the whole trajectory: the
    recorded frames before the window followed by ``values``, the frames before the window
    with the recording's balance (:meth:`BalanceModel.margins_kept`); per-frame arrays used
    by the repairs (``balance_short``, ``balance_worst_frame``) stay window frames, and
    ``frame_offset`` (the window start) turns them into the motion's frames for messages."""
    motion, columns, whole = plan.motion, plan.columns, plan.whole
    structure, margins_in = plan.structure, plan.margins_in
    params, balance, rom = plan.request.params, plan.balance, plan.rom
    unit = float(motion.unit_m)
    pose = forward_kinematics(motion.skeleton, values)
    hand = pose.position(plan.effector)[plan.event]
    excess = rom.excess(values)
    rot_cols = [c for c, ch in enumerate(motion.channels)
                if ch.kind == ROTATION and ch.joint != motion.skeleton.root.name]
    ex = excess[rot_cols]
    worst = int(np.argmax(ex)) if len(ex) else 0
    offset = 0
    if whole is None:
        out_struct = _strings(values, motion, columns, params, plan.eps)
        margins_out = balance.margins(pose)
    else:
        full = whole.stitch(values)
        out_struct = _strings(full, whole.motion, columns, params, whole.eps)
        structure = whole.structure
        margins_in = whole.margins
        # the frames before the window are the recording's, and so is the floor
        margins_out = whole.balance.margins_kept(forward_kinematics(motion.skeleton, full), whole.pose,
                                                 whole.start)
        offset = whole.start
    equal = {}
    failing, why = [], {}
    parts = _event_parts(plan, values) if plan.forms is not None else {}
    for c, st in zip(columns, out_struct):
        ok = st.string == structure[c].string
        equal[st.name] = ok
        if not ok:
            failing.append(c)
            why[c] = f"string {structure[c].string} became {st.string}"
        elif c in parts:
            failing.append(c)
            why[c] = parts[c]
        elif excess[c] > ROM_TOL_DEG:
            failing.append(c)
            why[c] = f"leaves its ROM by {excess[c]:.3f} deg"
    slack = plan.settings.slack_m / unit
    bad = out_of_balance(margins_in, margins_out, slack)
    with np.errstate(invalid="ignore"):
        short = np.where(bad, np.where(margins_in >= 0, -margins_out, (margins_in - slack) - margins_out), 0.0)
    deficit = float(short.max()) if bad.any() else 0.0
    short = short[offset:]
    drift = 0.0
    free_points = plan.chain.free_points
    if free_points:
        idx = [pose.index(n) for n in free_points]
        drift = float(np.linalg.norm(pose.positions[:, idx] - plan.pose_in.positions[:, idx], axis=2).max())
    return {
        "hand": hand, "hand_error": float(np.linalg.norm(hand - plan.target)),
        "rom_max_excess_deg": float(ex[worst]) if len(ex) else 0.0,
        "rom_worst_channel": motion.channels[rot_cols[worst]].name if len(ex) else None,
        "strings_equal": equal, "failing_columns": failing, "why": why,
        "event_strings": {motion.channels[c].name: w for c, w in parts.items()},
        "frames_out_of_balance": int(bad.sum()), "balance_deficit": deficit, "com": balance.com(pose),
        "balance_worst_frame": int(np.argmax(short)) if short.size and short.max() > 0 else None,
        # what messages add to window frames to name the motion's frames
        "frame_offset": offset,
        "balance_short": short,
        "com_margin_min": float(margins_out.min()), "com_margin_min_frame": int(np.argmin(margins_out)),
        "com_margin_min_original": float(margins_in.min()),
        "free_foot_drift": drift,
    }


def _event_parts(plan: Plan, values: np.ndarray) -> dict[int, str]:
    """Channels whose string before or after the event differs from the recording's.

    With a target at an event (SPEC section 5) the frames before the event and those
    after it each keep their strings: SMSR of ``[0, t_e]`` and of ``[t_e, T]`` alone,
    output against input (on the whole trajectory in a stance window).  A difference is
    a string change the repairs handle like any other."""
    motion, columns, whole, params = plan.motion, plan.columns, plan.whole, plan.request.params
    e, src, out, eps, times = plan.event, motion.values, values, plan.eps, motion.times
    if whole is not None:
        e, src, out = e + whole.start, whole.motion.values, whole.stitch(values)
        eps, times = whole.eps, whole.motion.times
    found: dict[int, str] = {}
    for label, sl in (("before", slice(0, e + 1)), ("after", slice(e, None))):
        t = times[sl] - times[sl][0]
        if len(t) < 2:
            continue
        names = [motion.channels[c].name for c in columns]
        a = structures_from_motion(src[sl][:, columns], t, names=names, params=params, eps_dx=eps[columns])
        b = structures_from_motion(out[sl][:, columns], t, names=names, params=params, eps_dx=eps[columns])
        for c, x, y in zip(columns, a, b):
            if x.string != y.string and c not in found:
                found[c] = f"string {label} the event {x.string} became {y.string}"
    return found


def violations(check: dict[str, Any], unit: float, hand_tolerance_m: float) -> list[str]:
    """The constraints the verified output still breaks (empty when it meets every one)."""
    out = []
    if check["hand_error"] * unit >= hand_tolerance_m:
        out.append(f"hand error {check['hand_error'] * unit * 1000:.3f} mm")
    if check["rom_max_excess_deg"] > ROM_TOL_DEG:
        out.append(f"ROM exceeded by {check['rom_max_excess_deg']:.3f} deg on {check['rom_worst_channel']}")
    if check["frames_out_of_balance"]:
        worst = check["balance_worst_frame"]
        out.append(f"{check['frames_out_of_balance']} frames out of balance (worst at frame "
                   f"{None if worst is None else worst + check.get('frame_offset', 0)}, COM "
                   f"{check['balance_deficit'] * unit * 100:.1f} cm beyond what the original allows)")
    broken = [n for n, ok in check["strings_equal"].items() if not ok]
    if broken:
        out.append(f"strings changed: {', '.join(broken[:5])}")
    around = check.get("event_strings", {})
    if around:
        out.append("strings around the event changed: " + ", ".join(f"{n} ({w})" for n, w in list(around.items())[:5]))
    return out


def infeasible_error(motion: Motion, prob: PostureProblem, x_ref: np.ndarray, columns: list[int],
                     rom: RomLimits, effector: str, repairs: list[str],
                     near: PostureSolution | None = None) -> RetargetError:
    """Why Eq. 6 has no solution, as the error to raise (with the closest reachable point).

    ``near``: ``closest_reachable(prob, x_ref)`` when the caller has already solved it
    (with :data:`._eq6.CLOSEST_MAXITER` iterations); solved here otherwise."""
    unit = float(motion.unit_m)
    if near is None:
        near = closest_reachable(prob, x_ref, maxiter=CLOSEST_MAXITER)
    cols = np.array(columns)
    rom_only = PostureProblem(**{**prob.__dict__, "lower": np.minimum(rom.lower[cols], x_ref),
                                 "upper": np.maximum(rom.upper[cols], x_ref)})
    same_bounds = np.array_equal(rom_only.lower, prob.lower) and np.array_equal(rom_only.upper, prob.upper)
    # the structure's intervals may be the ROM's own: then it is the same problem
    near_rom = near if same_bounds else closest_reachable(rom_only, x_ref, maxiter=CLOSEST_MAXITER)
    dist = near.hand_error * unit
    where = ", ".join(f"{v:.4f}" for v in near.hand * unit)
    if near_rom.hand_error * unit < 0.5e-3 and dist >= 0.5e-3:
        # which channels would have to leave their structure's reachable interval
        need = [motion.channels[c].name for i, c in enumerate(columns)
                if near_rom.x[i] < prob.lower[i] - 1e-6 or near_rom.x[i] > prob.upper[i] + 1e-6]
        reason = ("needs a structure change: the target is within the range of motion but only with "
                  f"channels {', '.join(need[:6])} outside the final values their strings allow")
        kind = "structure"
    elif prob.frames and dist >= 0.5e-3 and _reaches_without_frames(prob, x_ref, unit):
        # every final value is inside its interval and the final frame balanced: what
        # refuses the target is the balance of the frames before it (docs/mom.md)
        lost = ", ".join(str(fb.frame) for fb in prob.frames)
        reason = ("out of balance: the final posture reaches the target inside every channel's structure and "
                  f"ROM interval with the final frame balanced, but the motion to it cannot keep the COM of "
                  f"frames {lost} inside their base of support (Eq. 6's linearised balance of those frames)")
        kind = "balance"
    else:
        reason = "out of reach under the range of motion, balance and kinematic-base constraints"
        kind = "reach"
    limits = _binding_limits(motion, prob, near, columns, rom)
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
    # the constraints the refusal rests on, so that a caller (or a test) can check it
    names = [motion.channels[c].name for c in columns]
    err.final_bounds = {n: (float(a), float(b)) for n, a, b in zip(names, prob.lower, prob.upper)}  # type: ignore[attr-defined]
    err.closest_final = {n: float(v) for n, v in zip(names, near.x)}  # type: ignore[attr-defined]
    err.balance_frames = {int(fb.frame): float(fb.margin) * unit for fb in prob.frames}  # type: ignore[attr-defined]
    err.final_com_margin_m = float(prob.com_margin) * unit if len(prob.edges) else None  # type: ignore[attr-defined]
    return err


def _reaches_without_frames(prob: PostureProblem, x_ref: np.ndarray, unit: float) -> bool:
    """Whether the final posture alone (its bounds, the final frame's balance) meets the target."""
    free = PostureProblem(**{**prob.__dict__, "frames": ()})
    return closest_reachable(free, x_ref).hand_error * unit < 0.5e-3


def _binding_limits(motion: Motion, prob: PostureProblem, near: PostureSolution, columns: list[int],
                    rom: RomLimits) -> list[str]:
    """The bounds and balance constraints the closest reachable posture sits on."""
    limits = []
    tight = 1e-4 / float(motion.unit_m)
    # balance first: the message shows the first 8 limits, and a frame's balance is
    # the decisive one when the final posture alone could reach the target
    if len(prob.edges) and near.com_slack < tight:
        limits.append("COM at the edge of the base of support in the final frame")
    for fb, slack in zip(prob.frames, near.frame_slack):
        if slack < tight:
            limits.append(f"COM at the edge of the base of support in frame {fb.frame}")
    for i, c in enumerate(columns):
        for bound, side in ((prob.lower[i], "lower"), (prob.upper[i], "upper")):
            if abs(near.x[i] - bound) < 1e-4:
                at_rom = abs(bound - (rom.lower[c] if side == "lower" else rom.upper[c])) < 1e-6
                limits.append(f"{motion.channels[c].name} at its {side} "
                              f"{'ROM limit' if at_rom else 'structure/ROM-on-every-frame limit'} {bound:.2f} deg")
    return limits
