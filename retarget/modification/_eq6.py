"""MoM final posture (docs/mom.md, Eq. 6) and the closest-reachable-point problem.

``min sum_j (xhat_j(T) - x_j(T))^2`` over the optimised channels' final values, with

* target acquisition ``FK(xhat(T)) = E`` (3 equalities, in mm so that SLSQP's
  tolerance means something physical),
* in support mode, the free foot kept where it was recorded at the final frame
  (closure of the two legs: 3 equalities per closure point),
* static balance: the floor projection of the COM at least ``margin`` inside every
  edge of the final frame's base of support (one linear-in-COM inequality per edge
  of the convex hull, which for a convex polygon is the same as "signed distance to
  the boundary >= margin"),
* bounds: the per-channel reachable final interval of structure preservation,
  clipped by the ROM (:func:`analysis.reachable_final_interval`).

All constraint Jacobians are analytic (:class:`retarget.modification._kinbase.KinematicBase`);
scipy's SLSQP solves it.  Evaluations are cached on ``x`` because SLSQP asks for a
constraint's value and Jacobian separately.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from ._kinbase import KinematicBase


@dataclass(frozen=True, eq=False)
class FrameBalance:
    """Balance of one intermediate frame as a function of the final posture.

    Eq. 7 moves every channel's samples by a fraction of its final change, so frame
    ``f`` of the output is ``x(f) + gain * (xhat(T) - x(T))`` to first order; its COM
    must stay ``margin`` inside the frame's base of support.

    Attributes
    ----------
    frame : int
    base_values : ndarray, shape (C,)
        The recorded frame.
    gain : ndarray, shape (n,)
        Fraction of each variable's final change seen at this frame.
    support_pose : (R, p) or None
    edges : ndarray, shape (V, 3)
    margin : float
        File units.
    """

    frame: int
    base_values: np.ndarray
    gain: np.ndarray
    support_pose: tuple[np.ndarray, np.ndarray] | None
    edges: np.ndarray
    margin: float


@dataclass(frozen=True, eq=False)
class PostureProblem:
    """Data of one Eq. 6 problem (file units, degrees).

    Attributes
    ----------
    kb : KinematicBase
    base_values : ndarray, shape (C,)
        The recorded final frame (non-variable channels stay at these values).
    support_pose : (R, p) or None
        Recorded pose of the support joint at the final frame.
    effector : int
        Point index of the effector.
    target : ndarray, shape (3,)
        E in world file units.
    closure_points : ndarray, shape (m,), int
        Free-foot points held at ``closure_targets`` (m, 3), in the coordinates where
        ``closure_mask`` (m, 3) is True (e.g. only the height of a middle point, since
        all three coordinates of three foot points would be redundant equalities).
    com_weights : ndarray, shape (P,)
        COM = ``com_weights @ positions``.
    floor_axes : ndarray, shape (2,), int
        The two horizontal world axes.
    edges : ndarray, shape (V, 3)
        Base-of-support half planes ``n . p_floor <= d`` as rows ``(n_0, n_1, d)``;
        empty: no balance constraint.
    com_margin : float
        Required distance of the COM projection inside every edge, file units
        (negative for an original that was already outside).
    lower, upper : ndarray, shape (n,)
        Bounds of the variables.
    scale : float
        Millimetres per file unit (constraint scaling).
    """

    kb: KinematicBase
    base_values: np.ndarray
    support_pose: tuple[np.ndarray, np.ndarray] | None
    effector: int
    target: np.ndarray
    closure_points: np.ndarray
    closure_targets: np.ndarray
    closure_mask: np.ndarray
    com_weights: np.ndarray
    floor_axes: np.ndarray
    edges: np.ndarray
    com_margin: float
    lower: np.ndarray
    upper: np.ndarray
    scale: float
    frames: tuple[FrameBalance, ...] = ()


class _Evaluator:
    """Positions of the points that the constraints need, and their Jacobians, cached on x.

    Calling the evaluator computes the values (FK of the posture and of the watched
    frames); :meth:`grad` adds the Jacobians at the same ``x``.  SLSQP asks for values at
    every line-search point but for Jacobians only at the iterates, so the Jacobians are
    computed only when asked for (the same arithmetic on the same poses either way)."""

    def __init__(self, prob: PostureProblem) -> None:
        self.p = prob
        self.key: bytes | None = None
        self.grad_key: bytes | None = None
        self.mass_points = np.flatnonzero(prob.com_weights != 0)
        self.points = np.concatenate([[prob.effector], prob.closure_points, self.mass_points]).astype(np.int64)
        self.w = prob.com_weights[self.mass_points]
        self.base_var = prob.base_values[prob.kb.variables]
        if prob.frames:
            self.gains = np.stack([fb.gain for fb in prob.frames])
            self.frame_base = np.stack([fb.base_values for fb in prob.frames])
            self.frame_base_var = self.frame_base[:, prob.kb.variables]
            self.frame_support = None
            if prob.frames[0].support_pose is not None:
                self.frame_support = (np.stack([fb.support_pose[0] for fb in prob.frames]),
                                      np.stack([fb.support_pose[1] for fb in prob.frames]))

    def __call__(self, x: np.ndarray) -> None:
        key = x.tobytes()
        if key == self.key:
            return
        p = self.p
        q = p.base_values.copy()
        q[p.kb.variables] = x
        pos, rot = p.kb.pose(q, p.support_pose)
        self.hand = pos[p.effector]
        self.foot = pos[p.closure_points]
        self.com = self.w @ pos[self.mass_points]
        self._posture = (q, pos, rot)
        self.frame_com = []
        if p.frames:
            # all watched frames in one batched FK
            qf = self.frame_base.copy()
            qf[:, p.kb.variables] = self.frame_base_var + self.gains * (x - self.base_var)[None, :]
            pf, rf = p.kb.pose(qf, self.frame_support)
            coms = np.einsum("k,fkj->fj", self.w, pf[:, self.mass_points])
            self.frame_com = coms  # row k: frame k's COM
            self._frames = (qf, pf, rf)
        self.key = key

    def grad(self, x: np.ndarray) -> None:
        """The Jacobians at ``x`` (``j_hand``, ``j_foot``, ``j_com``, ``frame_jcom``)."""
        self(x)
        if self.grad_key == self.key:
            return
        p = self.p
        q, pos, rot = self._posture
        jac = p.kb.jacobian(q, pos, rot, self.points)
        m = len(p.closure_points)
        self.j_hand = jac[0]
        self.j_foot = jac[1:1 + m]
        self.j_com = np.einsum("k,kij->ij", self.w, jac[1 + m:])
        self.frame_jcom = []
        if p.frames:
            qf, pf, rf = self._frames
            jf = p.kb.jacobian(qf, pf, rf, self.mass_points)              # (K, k, 3, n)
            jcoms = np.einsum("k,fkij->fij", self.w, jf) * self.gains[:, None, :]
            self.frame_jcom = jcoms
        self.grad_key = self.key


def _constraints(prob: PostureProblem, ev: _Evaluator, with_hand: bool) -> list[dict]:
    s = prob.scale
    cons = []
    if with_hand:
        def hand(x):
            ev(x)
            return (ev.hand - prob.target) * s

        def hand_jac(x):
            ev.grad(x)
            return ev.j_hand * s
        cons.append({"type": "eq", "fun": hand, "jac": hand_jac})
    if len(prob.closure_points):
        rows = np.asarray(prob.closure_mask, dtype=bool).reshape(len(prob.closure_points), 3)

        def foot(x):
            ev(x)
            return ((ev.foot - prob.closure_targets) * s)[rows]

        def foot_jac(x):
            ev.grad(x)
            return (ev.j_foot * s)[rows]
        cons.append({"type": "eq", "fun": foot, "jac": foot_jac})
    if len(prob.edges):
        n = prob.edges[:, :2]
        d = prob.edges[:, 2]

        def balance(x):
            ev(x)
            return (d - n @ ev.com[prob.floor_axes] - prob.com_margin) * s

        def balance_jac(x):
            ev.grad(x)
            return -(n @ ev.j_com[prob.floor_axes]) * s
        cons.append({"type": "ineq", "fun": balance, "jac": balance_jac})
    watched = [(k, fb.edges[:, :2]) for k, fb in enumerate(prob.frames) if len(fb.edges)]
    if watched:
        # every watched frame's rows in one constraint (SLSQP stacks the constraints'
        # rows in order either way: the same problem, fewer calls).  Each frame's
        # product with its edge normals is the same matmul as on its own; the
        # elementwise steps after it are done once on all rows (the same operations on
        # each element, so the same bits)
        offset = np.concatenate([fb.edges[:, 2] for fb in prob.frames if len(fb.edges)])
        margin = np.concatenate([np.full(len(fb.edges), fb.margin) for fb in prob.frames if len(fb.edges)])
        axes = prob.floor_axes

        def frames_fun(x):
            ev(x)
            coms = ev.frame_com
            return (offset - np.concatenate([n_k @ coms[k][axes] for k, n_k in watched]) - margin) * s

        def frames_jac(x):
            ev.grad(x)
            jcoms = ev.frame_jcom
            return -np.vstack([n_k @ jcoms[k][axes] for k, n_k in watched]) * s
        cons.append({"type": "ineq", "fun": frames_fun, "jac": frames_jac})
    return cons


@dataclass(frozen=True)
class PostureSolution:
    x: np.ndarray
    success: bool
    status: int
    message: str
    iterations: int
    objective: float
    hand_error: float          # file units
    closure_error: float       # file units, largest
    com_slack: float           # file units, smallest (>= 0: balance constraint met)
    hand: np.ndarray
    frame_slack: tuple[float, ...] = ()   # per FrameBalance, file units


def _finish(prob: PostureProblem, ev: _Evaluator, res, objective: float) -> PostureSolution:
    x = np.clip(np.asarray(res.x, dtype=np.float64), prob.lower, prob.upper)
    ev(x)
    closure = (float(np.abs(ev.foot - prob.closure_targets)[np.asarray(prob.closure_mask, dtype=bool)].max())
               if len(prob.closure_points) else 0.0)
    slack = float(np.min(prob.edges[:, 2] - prob.edges[:, :2] @ ev.com[prob.floor_axes] - prob.com_margin)) \
        if len(prob.edges) else np.inf
    frame_slack = tuple(
        float(np.min(fb.edges[:, 2] - fb.edges[:, :2] @ ev.frame_com[k][prob.floor_axes] - fb.margin))
        if len(fb.edges) else np.inf for k, fb in enumerate(prob.frames))
    return PostureSolution(x=x, success=bool(res.success), status=int(res.status), message=str(res.message),
                           iterations=int(res.nit), objective=objective,
                           hand_error=float(np.linalg.norm(ev.hand - prob.target)),
                           closure_error=closure, com_slack=slack, hand=ev.hand.copy(),
                           frame_slack=frame_slack)


#: the recorded posture is taken as it is when its effector is this close to the target (metres)
RECORDED_AT_TARGET_M = 1e-9


@dataclass(frozen=True)
class _Result:
    """A solver result for a posture that needed no iteration (the fields ``_finish`` reads)."""

    x: np.ndarray
    message: str
    success: bool = True
    status: int = 0
    nit: int = 0


def _recorded_is_optimal(prob: PostureProblem, ev: _Evaluator, ref: np.ndarray) -> bool:
    """The recorded final posture is inside the bounds, on the target (to
    ``RECORDED_AT_TARGET_M``) and meets the closure and balance constraints."""
    if np.any(ref < prob.lower) or np.any(ref > prob.upper):
        return False
    sol = _finish(prob, ev, _Result(ref, ""), 0.0)
    return (sol.hand_error * prob.scale <= RECORDED_AT_TARGET_M * 1000.0 and sol.closure_error * prob.scale <= 1e-6
            and sol.com_slack >= 0.0 and all(s >= 0.0 for s in sol.frame_slack))


def _bounds(prob: PostureProblem) -> list[tuple[float | None, float | None]]:
    return [(None if not np.isfinite(a) else float(a), None if not np.isfinite(b) else float(b))
            for a, b in zip(prob.lower, prob.upper)]


def solve_final_posture(prob: PostureProblem, x0: np.ndarray, *, start: np.ndarray | None = None,
                        maxiter: int = 300, ftol: float = 1e-10,
                        numeric_jacobian: bool = False) -> PostureSolution:
    """Eq. 6 by SLSQP: closest to the recorded final posture ``x0`` (n,).

    ``start`` is the initial guess (default ``x0``).
    ``numeric_jacobian=True`` drops every analytic derivative (the benchmark's naive
    formulation: SLSQP then differences the functions itself).
    """
    ev = _Evaluator(prob)
    ref = np.asarray(x0, dtype=np.float64)
    if start is None and _recorded_is_optimal(prob, ev, ref):
        # the recorded posture already meets the target and every constraint: it is
        # Eq. 6's optimum (zero change), exactly; SLSQP would return it only to ~1e-5 deg
        return _finish(prob, ev, _Result(ref, "the recorded final posture meets the target: no change"), 0.0)
    cons = _constraints(prob, ev, with_hand=True)
    if numeric_jacobian:
        cons = [{"type": c["type"], "fun": c["fun"]} for c in cons]
    start = np.clip(ref if start is None else start, prob.lower, prob.upper)
    res = minimize(lambda x: float(np.sum((x - ref) ** 2)), start,
                   jac=None if numeric_jacobian else (lambda x: 2.0 * (x - ref)),
                   bounds=_bounds(prob), constraints=cons, method="SLSQP",
                   options={"maxiter": maxiter, "ftol": ftol})
    return _finish(prob, ev, res, float(np.sum((np.clip(res.x, prob.lower, prob.upper) - ref) ** 2)))


#: SLSQP iterations of :func:`closest_reachable` unless told otherwise (the refusal's diagnosis)
CLOSEST_MAXITER = 300


def closest_reachable(prob: PostureProblem, x0: np.ndarray, *, maxiter: int = CLOSEST_MAXITER) -> PostureSolution:
    """``min |FK(x) - E|^2`` under the same bounds, closure and balance (no target equality).

    Deterministic: the same problem, start and ``maxiter`` give the same solution, so a
    caller that already has it may pass it on instead of solving again."""
    ev = _Evaluator(prob)
    s = prob.scale

    def fun(x):
        ev(x)
        r = (ev.hand - prob.target) * s
        return float(r @ r)

    def jac(x):
        ev.grad(x)
        r = (ev.hand - prob.target) * s
        return 2.0 * (ev.j_hand * s).T @ r
    res = minimize(fun, np.clip(x0, prob.lower, prob.upper), jac=jac, bounds=_bounds(prob),
                   constraints=_constraints(prob, ev, with_hand=False), method="SLSQP",
                   options={"maxiter": maxiter, "ftol": 1e-12})
    return _finish(prob, ev, res, float(res.fun))
