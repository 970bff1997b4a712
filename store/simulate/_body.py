"""The body options of ``retarget``, ``simulate`` and ``validate`` (docs/simulate.md, "A new body").

:func:`body_request` turns the user's options (``body="female p5"``, ``stature`` with an
optional ``sex``, or ``skeleton=FILE``) into a :class:`retarget.BodyRequest`, loading the
skeleton file (BVH or ASF/AMC, its length unit guessed from its own standing height).
:func:`onto_body` carries a sample onto that body before MoM (:func:`retarget.transfer`)
and gives the report's ``body`` section.  :func:`closest_instead` is the answer when the
body cannot reach the target: MoM run again to the closest reachable point, so that the
result has the posture that gets there.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from analysis import MotionLibError, RetargetError

#: Exit code of ``retarget`` / ``simulate`` when the target is out of reach (a result is
#: still printed and the closest posture written); library errors exit 1.
EXIT_UNREACHABLE = 3


def body_request(body: str | None = None, *, stature: float | None = None, sex: str | None = None,
                 skeleton: str | Path | None = None, lengths: str = "ratio") -> Any:
    """The requested body, or None when no body option is given.

    Parameters
    ----------
    body : str, optional
        ``"female p5"``, ``"male p95"`` (any ``female|male pNN``).
    stature : float, optional
        Stature in metres (``sex`` optional: it only gives the percentile and the
        extrapolation warning).
    skeleton : path, optional
        A BVH or ASF/AMC file whose joints match the sample's; only its offsets are used.
    lengths : {"ratio", "drillis"}
        Link lengths from the stature: the sample's scaled by the stature ratio, or
        Drillis & Contini's fractions.
    """
    from retarget import BodyRequest

    given = [x for x in (body, stature, skeleton) if x is not None]
    if not given:
        if sex is not None:
            raise MotionLibError("sex needs a body height: stature M sex f|m", params=("sex", "stature"))
        if lengths != "ratio":
            raise MotionLibError("lengths needs a body (body \"female p5\" or stature M)",
                                 params=("lengths", "body", "stature"))
        return None
    if len(given) > 1:
        raise MotionLibError("only one of body \"female p5\", stature M or skeleton FILE may be given",
                             params=("body", "stature", "skeleton"))
    if body is not None:
        if sex is not None:
            raise MotionLibError(f"body {body!r} names its sex; sex goes with stature", params=("sex", "body"))
        return BodyRequest.parse(body, lengths=lengths)
    if stature is not None:
        return BodyRequest(stature_m=float(stature), sex=sex, lengths=lengths)
    if sex is not None or lengths != "ratio":
        raise MotionLibError("a skeleton file gives every length: sex and lengths go with stature",
                             params=("sex", "lengths", "skeleton"))
    return skeleton_request(skeleton)


def skeleton_request(path: str | Path) -> Any:
    """A :class:`retarget.BodyRequest` from a skeleton file (units guessed from its height)."""
    from retarget import BodyRequest, with_units

    from ..formats import load

    path = Path(path)
    if not path.is_file():
        raise MotionLibError(f"{path}: no such skeleton file", params=("skeleton",))
    motion = load(path)
    if motion.skeleton is None:
        raise MotionLibError(f"{path}: has no skeleton (give a BVH or ASF/AMC file)", params=("skeleton",))
    motion, _ = with_units(motion)
    if not motion.unit_m:
        raise MotionLibError(f"{path}: cannot tell the skeleton's length unit from its height", params=("skeleton",))
    return BodyRequest(skeleton=motion.skeleton, skeleton_unit_m=float(motion.unit_m), skeleton_source=str(path))


def onto_body(motion: Any, request: Any, *, support: str = "auto", mode: str = "support",
              settings: Any = None) -> tuple[Any, Any, dict[str, Any]]:
    """``motion`` on the requested body: ``(motion, MoM settings, report's body section)``."""
    from retarget import DEFAULT_SETTINGS, new_body, transfer

    body = new_body(motion, request)
    moved, settings, how = transfer(motion, body, support=support, mode=mode,
                                    settings=settings if settings is not None else DEFAULT_SETTINGS)
    return moved, settings, {**body.as_report(), "transfer": how}


#: Bisection steps of :func:`closest_instead` along the way to the refusal's closest point.
CLOSEST_STEPS = 5


def closest_instead(motion: Any, error: RetargetError, mom_kwargs: dict[str, Any]) -> Any:
    """MoM to the nearest point it can reach on the way to a refused target, or None.

    The refusal names the closest point of its final-posture problem (Eq. 6).  MoM is
    run to that point; when the whole motion cannot get there either (a repair round
    tightened the bounds the point was computed with), to points on the line from the
    recorded final effector position towards it, by bisection (:data:`CLOSEST_STEPS`
    halvings, so within 1/32 of the way).  The result is the motion the report's
    ``short_by_m`` is measured on.
    """
    import retarget

    closest = getattr(error, "closest_world", None)
    if closest is None:
        return None
    if getattr(error, "mode", None) == "fixed-root":
        # MoM refused on the fixed-root base (its own choice, or after a stance window
        # failed): the runs towards the closest point start there, not at the window again
        mom_kwargs = {**mom_kwargs, "mode": "fixed-root"}
    effector = mom_kwargs.get("effector")
    # from the effector's recorded position where the target is met (the last frame, or
    # the event frame of a target at an event)
    at = mom_kwargs.get("event")
    at = -1 if at is None else int(at)
    start = retarget.forward_kinematics(motion.skeleton, motion.values[at:][:1]).position(effector)[0]
    goal = np.asarray(closest, dtype=np.float64).reshape(3)

    def attempt(a: float) -> Any:
        try:
            return retarget.mom(motion, start + a * (goal - start), **mom_kwargs)
        except RetargetError:
            return None
    best = attempt(1.0)
    lo, hi = 0.0, 1.0
    for _ in range(CLOSEST_STEPS if best is None else 0):
        mid = 0.5 * (lo + hi)
        got = attempt(mid)
        if got is not None:
            best, lo = got, mid
        else:
            hi = mid
    return best if best is not None else attempt(0.0)


def unreachable_report(error: RetargetError, result: Any, target_world: np.ndarray, unit_m: float,
                       frame: Any) -> dict[str, Any]:
    """The report keys of a refused target: ``reachable`` False, ``short_by_m`` (the distance
    from the target to the hand of ``result``, the closest motion), the closest hand position."""
    hand = np.asarray(result.report["final_effector_world"], dtype=np.float64).reshape(3)
    near = np.asarray(error.closest_world, dtype=np.float64).reshape(3)  # type: ignore[attr-defined]
    return {"reachable": False, "short_by_m": float(np.linalg.norm(hand - target_world) * unit_m),
            "requested_target_world": np.asarray(target_world, dtype=np.float64).reshape(3).tolist(),
            "closest_world": hand.tolist(), "closest_task_m": np.asarray(frame.to_task(hand)).reshape(3).tolist(),
            "eq6_closest_task_m": np.asarray(frame.to_task(near)).reshape(3).tolist(),
            "unreachable_kind": getattr(error, "reason", None), "unreachable_reason": str(error)}


def unreachable_line(report: dict[str, Any]) -> str:
    """The one-line message of an unreachable target (the CLI's stderr)."""
    c = ", ".join(f"{v:.3f}" for v in report["closest_task_m"])
    return (f"target not reachable: {report['short_by_m'] * 100:.1f} cm short "
            f"({report.get('unreachable_kind') or 'reach'}); closest hand position ({c}) m in the task frame"
            + (f"; wrote the posture that gets there to {report['output']}" if report.get("output") else ""))
