"""MoM's solve-and-repair rounds: Eq. 6, Eq. 7, verification, repair (docs/mom.md, steps 3-5).

Each round solves the final posture (Eq. 6, :mod:`retarget.modification._eq6`) inside the current
final intervals, plans the trajectories (Eq. 7, :mod:`retarget.modification._eq7`) and verifies the
output.  A failing channel (string changed or ROM left between boundary points) has
its final interval shrunk towards the recorded final value, or gets
landmark-preserving bounds; frames out of balance become constraints of the next
Eq. 6 (and raise the final frame's COM margin).  The rounds stop when the output
meets every constraint or after ``settings.max_repairs`` repairs.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np

from analysis import MotionGeneralizer, RetargetError, written_values

from ..body._balance import polygon_half_planes
from ._eq6 import (
    CLOSEST_MAXITER,
    FrameBalance,
    PostureProblem,
    PostureSolution,
    closest_reachable,
    solve_final_posture,
)
from ._eq7 import final_capacity, landmark_safe_bounds, plan_boundary_values, reachable_interval
from ._event import event_capacity, plan_event_values
from ._kinbase import derive_root
from ._setup import MoMSettings, Plan, near_edges
from ._verify import infeasible_error, verify

#: A channel the last solution left alone is probed with this change of its final value (deg).
PROBE_DEG = 0.5


@dataclass(eq=False)
class Rounds:
    """What the repair rounds have learnt so far (mutable: each round tightens it).

    Attributes
    ----------
    lo, hi : ndarray, shape (n_columns,)
        Current final intervals of the constrained channels.
    com_margin : float
        COM margin Eq. 6 requires at the final frame (file units).
    edges : ndarray, shape (n, 3)
        Base-of-support half-planes of the final frame Eq. 6 keeps.
    safe : ndarray of bool, shape (n_columns,)
        Channels planned with landmark-preserving bounds (their strings hold by construction).
    repairs : list of str
        One line per repair, for the report.
    best : tuple or None
        ``(solution, values, boundary points, check)`` of the latest verified output.
    """

    lo: np.ndarray
    hi: np.ndarray
    com_margin: float
    edges: np.ndarray
    safe: np.ndarray
    ro_fails: dict[int, int] = field(default_factory=dict)
    watched: dict[int, float] = field(default_factory=dict)   # frame -> required COM margin
    lost: dict[int, tuple[float, float]] = field(default_factory=dict)  # frame -> (required, short) when last lost
    frames: tuple[FrameBalance, ...] = ()
    eq6_iters: int = 0
    repairs: list[str] = field(default_factory=list)
    best: tuple[PostureSolution, np.ndarray, dict[str, Any], dict[str, Any]] | None = None


def solve_with_repairs(plan: Plan) -> Rounds:
    """Steps 3-5 repeated until the output meets every constraint (or the repairs run out)."""
    settings = plan.settings
    floor = plan.balance.floor_axes
    rounds = Rounds(lo=plan.lo.copy(), hi=plan.hi.copy(), com_margin=plan.base_margin, edges=plan.edges,
                    safe=np.zeros(len(plan.columns), dtype=bool))
    for round_ in range(settings.max_repairs + 1):
        prob = PostureProblem(com_margin=rounds.com_margin, lower=rounds.lo.copy(), upper=rounds.hi.copy(),
                              frames=rounds.frames, edges=rounds.edges, **plan.fixed)
        sol = _final_posture(plan, prob, rounds)
        values, points, failed = trajectories(plan, sol.x, rounds.safe)
        if failed:
            if round_ == settings.max_repairs:
                rounds.repairs.append(f"round {round_ + 1}: Eq. 7 infeasible for "
                                      f"{', '.join(_channel(plan, i) for i in failed)}; repair stopped")
                break
            _repair_eq7(plan, rounds, failed, sol, round_)
            continue
        base = plan.base
        if base.support is not None:
            values = derive_root(plan.motion.skeleton, values, base.support, plan.pose_in.rotation(base.support),
                                 plan.pose_in.positions[:, base.support])
        # what the writer stores is what is verified (and returned); a value MoM left as
        # it was is the input's own (already what the file holds, or in the angles of a
        # converted joint, whose rounding would change the file's channels)
        values = _written(values, plan.motion.values, settings.output_decimals)
        check = verify(plan, values)
        rounds.best = (sol, values, points, check)
        com_out = check["com"]
        rounds.edges = near_edges(plan.all_edges, [plan.com_in[plan.event, floor], com_out[plan.event, floor]],
                                  plan.edge_range)
        if (not check["failing_columns"] and check["frames_out_of_balance"] == 0) or round_ == settings.max_repairs:
            break
        _repair_channels(plan, rounds, check, sol, round_)
        if check["frames_out_of_balance"]:
            _repair_balance(plan, rounds, check, sol, values, com_out, round_)
    return rounds


def _written(values: np.ndarray, recorded: np.ndarray, decimals: int | None) -> np.ndarray:
    """``values`` at the writer's precision, except the entries equal to the recording."""
    out = written_values(values, decimals)
    same = values == recorded
    out[same] = recorded[same]
    return out


def _channel(plan: Plan, i: int) -> str:
    return plan.motion.channels[plan.columns[i]].name


def feasible(sol: PostureSolution, unit: float, settings: MoMSettings) -> bool:
    return (sol.hand_error * unit < 0.5 * settings.hand_tolerance_m
            and sol.closure_error * unit < 1e-3 and sol.com_slack > -1e-6 / unit
            and all(s > -1e-6 / unit for s in sol.frame_slack))


# ---------------------------------------------------------------------- Eq. 6
def _final_posture(plan: Plan, prob: PostureProblem, rounds: Rounds) -> PostureSolution:
    """Eq. 6 solved, restarted from the closest reachable posture when SLSQP stalls.

    Raises :class:`RetargetError` when no final posture meets the target under the
    constraints the repairs have uncovered (ROM on every frame, kept strings, balance of
    the lost frames): the target is infeasible, and the diagnosis names the closest
    reachable point."""
    settings, unit, x_ref = plan.settings, plan.unit, plan.x_ref
    closest = None
    sol = solve_final_posture(prob, x_ref, maxiter=settings.maxiter if plan.whole is None
                              else settings.window_maxiter)
    rounds.eq6_iters += sol.iterations
    ok = feasible(sol, unit, settings)
    if not ok and plan.whole is None:
        # SLSQP may stall far from a feasible point: start again from the closest
        # reachable posture, which is feasible whenever the target is reachable
        closest = closest_reachable(prob, x_ref, maxiter=settings.maxiter)
        rounds.eq6_iters += closest.iterations
        if feasible(closest, unit, settings):
            sol = solve_final_posture(prob, x_ref, start=closest.x, maxiter=settings.maxiter)
            rounds.eq6_iters += sol.iterations
            ok = feasible(sol, unit, settings)
            if not ok:
                # the closest-point posture meets every constraint; SLSQP could not
                # improve Eq. 6's objective from it: keep it (a feasible, not minimal, posture)
                sol, ok = closest, True
                sol = replace(sol, objective=float(np.sum((sol.x - x_ref) ** 2)),
                              message="Eq. 6 stalled; closest-point posture kept (feasible)")
    if ok:
        return sol
    repairs = rounds.repairs
    if plan.whole is not None:
        # a stance window that cannot carry the change falls back to fixed-root:
        # the closest-point diagnosis (two more SLSQP runs) is not needed for that
        raise RetargetError(f"{plan.name}: no final posture in the stance window "
                            f"reaches the target under its constraints (Eq. 6 ended "
                            f"{sol.hand_error * unit * 100:.1f} cm away after {len(repairs)} repairs"
                            + (f", the last: {repairs[-1]}" if repairs else "") + ")")
    # the diagnosis starts with the closest reachable posture of this very problem: the one
    # just solved, when it ran as many iterations as the diagnosis would (it is deterministic)
    near = closest if settings.maxiter == CLOSEST_MAXITER else None
    raise infeasible_error(plan.motion, prob, x_ref, plan.columns, plan.rom, plan.effector, repairs, near=near)


# ---------------------------------------------------------------------- Eq. 7
def trajectories(plan: Plan, finals: np.ndarray, safe: np.ndarray,
                 ) -> tuple[np.ndarray, dict[str, tuple[np.ndarray, np.ndarray]], list[int]]:
    """Eq. 7's boundary values for the final values ``finals`` (at an event frame: the
    event values, the final ones kept) and the generalised motion (Eq. 1); the indices
    (into ``plan.columns``) of channels Eq. 7 cannot plan."""
    motion, structure, columns, rom, params = plan.motion, plan.planning, plan.columns, plan.rom, plan.request.params
    sts = [structure[c] for c in columns]
    cols = np.array(columns)
    plan_values = (partial(plan_boundary_values, cache=plan.eq7_cache) if plan.forms is None
                   else partial(plan_event_values, forms=plan.forms))
    betas, _, failed = plan_values(motion.values, motion.times, sts, cols, finals, eps=plan.eps[cols],
                                   lower=rom.lower[cols], upper=rom.upper[cols],
                                   safe=safe, params=params, round_margin=plan.round_m,
                                   tails=[plan.tails.get(c) for c in columns])
    points = {st.name: (np.asarray(st.boundary_times, dtype=np.float64), b) for st, b in zip(sts, betas)}
    # Eq. 1 with tau = T: the boundary times never change between rounds, so what does
    # not depend on the boundary values is prepared once per plan (the same output bits)
    eq1 = plan.eq7_cache.get("eq1")
    if eq1 is None:
        eq1 = plan.eq7_cache["eq1"] = MotionGeneralizer(motion.values, motion.times, structure,
                                                        {n: tau for n, (tau, _) in points.items()},
                                                        s_mode=plan.request.s_mode)
    values = eq1({n: b for n, (_, b) in points.items()})
    return values, points, failed


# ---------------------------------------------------------------------- repairs
def _shrink(lo: np.ndarray, hi: np.ndarray, i: int, x: float, ref: float) -> None:
    """Shrink a channel's final interval towards the recorded value: half the change it needed."""
    d = abs(x - ref)
    lo[i] = max(lo[i], ref - 0.5 * d)
    hi[i] = min(hi[i], ref + 0.5 * d)


def _repair_eq7(plan: Plan, rounds: Rounds, failed: list[int], sol: PostureSolution, round_: int) -> None:
    """Channels Eq. 7 could not plan: the final interval becomes what their ROM allows on every frame."""
    motion, eps, rom, x_ref, lo, hi = plan.motion, plan.eps, plan.rom, plan.x_ref, rounds.lo, rounds.hi
    for i in failed:
        c = plan.columns[i]
        exact = reachable_interval(motion.values[:, c], motion.times, plan.planning[c], float(eps[c]),
                                   float(rom.lower[c]), float(rom.upper[c]), safe=bool(rounds.safe[i]),
                                   params=plan.request.params, round_margin=plan.round_m, tail=plan.tails.get(c),
                                   event=None if plan.forms is None else plan.forms[i])
        if exact is not None and exact[0] - 1e-9 <= x_ref[i] <= exact[1] + 1e-9:
            # stay inside the LP's optimum so that the QP is strictly feasible; ten
            # times further inside each time the same channel fails again
            rounds.ro_fails[i] = rounds.ro_fails.get(i, 0) + 1
            pad = 1e-3 * 10 ** (rounds.ro_fails[i] - 1) * max(1.0, 0.01 * (exact[1] - exact[0]))
            lo[i], hi[i] = max(lo[i], min(exact[0] + pad, x_ref[i])), min(hi[i], max(exact[1] - pad, x_ref[i]))
        else:
            _shrink(lo, hi, i, sol.x[i], x_ref[i])
        rounds.repairs.append(f"round {round_ + 1}: {motion.channels[c].name} cannot reach "
                              f"{sol.x[i]:.3f} inside its ROM on every frame; final interval now "
                              f"[{lo[i]:.3f}, {hi[i]:.3f}]")


def _landmark_bounds(plan: Plan, rounds: Rounds, i: int) -> None:
    """From now on channel ``i`` keeps every SMSR landmark (its string preserved by
    construction); Eq. 6 must stay inside the final values that allows."""
    c, x_ref, motion = plan.columns[i], plan.x_ref, plan.motion
    rounds.safe[i] = True
    if plan.forms is None:
        a, b = final_capacity(plan.structure[c], float(plan.eps[c]),
                              safe=(motion.values[:, c], motion.times, plan.request.params),
                              round_margin=plan.round_m, tail=plan.tails.get(c))
    else:
        lo, hi = landmark_safe_bounds(motion.values[:, c], motion.times, plan.planning[c], float(plan.eps[c]),
                                      plan.request.params, round_margin=plan.round_m, tail=plan.tails.get(c))
        cap = event_capacity(plan.forms[i], lo, hi, final=None) or (0.0, 0.0)
        a, b = x_ref[i] + cap[0], x_ref[i] + cap[1]
    rounds.lo[i], rounds.hi[i] = max(rounds.lo[i], min(a, x_ref[i])), min(rounds.hi[i], max(b, x_ref[i]))


def _repair_channels(plan: Plan, rounds: Rounds, check: dict[str, Any], sol: PostureSolution,
                     round_: int) -> None:
    """Channels whose string changed or that left their ROM: landmark-preserving bounds
    or a final interval shrunk towards the recorded value."""
    names, why = plan.motion.channels, check["why"]
    bad = check["failing_columns"]
    if plan.settings.safe_all and any(why[c].startswith("string") for c in bad) and not rounds.safe.all():
        # one changed string: every channel moves to landmark-preserving bounds at once
        # (strings then hold by construction), instead of one repair round per channel
        for i in range(len(plan.columns)):
            if not rounds.safe[i]:
                _landmark_bounds(plan, rounds, i)
        rounds.repairs.append(f"round {round_ + 1}: strings changed ("
                              + ", ".join(f"{names[c].name} {why[c]}" for c in bad if why[c].startswith("string"))
                              + "); landmark-preserving bounds for every channel from now on")
        bad = [c for c in bad if not why[c].startswith("string")]
    for c in bad:
        i = plan.columns.index(c)
        if not rounds.safe[i] and why[c].startswith("string"):
            _landmark_bounds(plan, rounds, i)
            action = "landmark-preserving bounds from now on, final interval"
        else:
            _shrink(rounds.lo, rounds.hi, i, sol.x[i], plan.x_ref[i])
            action = "final interval shrunk to"
        rounds.repairs.append(f"round {round_ + 1}: {names[c].name} {why[c]}; "
                              f"{action} [{rounds.lo[i]:.3f}, {rounds.hi[i]:.3f}]")


def _repair_balance(plan: Plan, rounds: Rounds, check: dict[str, Any], sol: PostureSolution,
                    values: np.ndarray, com_out: np.ndarray, round_: int) -> None:
    """Frames out of balance: the worst become linearised COM constraints of Eq. 6 (the
    final frame by a larger COM margin)."""
    unit = plan.unit
    new = _watch_frames(check, rounds.watched, plan.margins_in, plan.settings, unit, plan.event, rounds.lost)
    if plan.event in new:
        rounds.com_margin = rounds.com_margin + max(check["balance_deficit"], 0.002 * plan.settings.length_scale / unit)
    probe = _probe_values(plan, sol.x, rounds.safe)
    rounds.frames = _frame_constraints(plan, values, probe, sol.x, rounds.watched, com_out)
    off = check.get("frame_offset", 0)  # window frames named as the motion's
    worst = check["balance_worst_frame"]
    rounds.repairs.append(f"round {round_ + 1}: {check['frames_out_of_balance']} frames out of balance "
                          f"(worst at frame {None if worst is None else worst + off}); Eq. 6 now also keeps the COM "
                          f"of frames {', '.join(str(f + off) for f in sorted(new))} inside their base of support")


#: Smallest response of a frame's COM shortfall to its required margin that the repair
#: assumes when it corrects the requirement by the secant of the last two losses: a raise
#: is at most twice the shortfall.  Measured on the golden runs (benchmarks/golden_mom.py,
#: 400): 0.5 adapts 5 more and loses none; 0.25 (up to four times) over-tightens the
#: balance constraints, 7 more and 15 fewer.
MIN_RESPONSE = 0.5


def _watch_frames(check: dict[str, Any], watched: dict[int, float], margins_in: np.ndarray,
                  settings: MoMSettings, unit: float, last: int,
                  lost: dict[int, tuple[float, float]]) -> list[int]:
    """Add the worst lost frames (at most 6, 10 frames apart) to the watched set.

    A frame lost again gets its required margin raised by its shortfall divided by how
    much the shortfall answered the last raise (the secant of its last two losses, at
    least ``MIN_RESPONSE``): Eq. 6 meets a frame's constraint in its linearised model of
    that frame, and where the model is off (a frame next to the event, whose values Eq. 7
    shapes from both postures) the plain "shortfall + 2 mm" raise was met again and again
    by a fraction of it (CMU 02_05 punch in the studio layout: frame 16 lost eight rounds
    in a row, 0.1 cm short each time)."""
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
        base = (0.5 * min(m_in, settings.margin_m / unit) if m_in >= 0
                else m_in - 0.5 * settings.slack_m / unit)
        cushion = 0.002 * settings.length_scale / unit
        if f in watched:
            # a frame lost again needs more than the linearised estimate gave it (plus 2 mm,
            # so that a near miss of the linearisation does not repeat)
            response = 1.0
            if f in lost and watched[f] > lost[f][0]:
                response = (lost[f][1] - float(short[f])) / (watched[f] - lost[f][0])
                response = min(1.0, max(MIN_RESPONSE, response))
            lost[f] = (watched[f], float(short[f]))
            watched[f] = watched[f] + float(short[f]) / response + cushion
        else:
            watched[f] = base
        new.append(f)
    return new


def _probe_values(plan: Plan, x_sol: np.ndarray, safe: np.ndarray) -> np.ndarray:
    """Output of Eq. 7 when every channel that did not move changes by ``PROBE_DEG``.

    The balance constraints of intermediate frames need each channel's response to a
    change of its final value, also for channels the last solution left alone."""
    x_ref = plan.x_ref
    finals = x_sol.copy()
    still = np.abs(x_sol - x_ref) <= 1e-9
    up = x_ref + PROBE_DEG <= plan.rom.upper[plan.columns]
    finals[still] = np.where(up, x_ref + PROBE_DEG, x_ref - PROBE_DEG)[still]
    values, _, _ = trajectories(plan, finals, safe)
    return values


def _frame_constraints(plan: Plan, values: np.ndarray, probe: np.ndarray, x_sol: np.ndarray,
                       watched: dict[int, float], com_out: np.ndarray) -> tuple[FrameBalance, ...]:
    """Balance constraints of the watched frames, linearised around the latest output
    (in a stance window, on the whole motion's base of support)."""
    motion, columns, x_ref, pose_in, whole = plan.motion, plan.columns, plan.x_ref, plan.pose_in, plan.whole
    balance, com_in, support = plan.balance, plan.com_in, plan.base.support
    change = x_sol - x_ref
    moved = np.abs(change) > 1e-9
    out = []
    base = balance.base(pose_in) if whole is None else whole.balance.base(whole.pose)
    offset = 0 if whole is None else whole.start
    for f, margin in sorted(watched.items()):
        if f == plan.event:
            continue
        gain = np.zeros(len(columns))
        gain[moved] = (values[f, columns] - motion.values[f, columns])[moved] / change[moved]
        still = ~moved
        probe_change = probe[plan.event, columns] - x_ref
        ok = still & (np.abs(probe_change) > 1e-12)
        gain[ok] = (probe[f, columns] - motion.values[f, columns])[ok] / probe_change[ok]
        sp = ((pose_in.rotation(support)[f], pose_in.positions[f, support])
              if support is not None else None)
        out.append(FrameBalance(frame=f, base_values=motion.values[f].copy(), gain=gain, support_pose=sp,
                                edges=near_edges(polygon_half_planes(balance.polygon(base, f + offset)),
                                                 [com_in[f, balance.floor_axes], com_out[f, balance.floor_axes]],
                                                 plan.edge_range),
                                margin=float(margin)))
    return tuple(out)
