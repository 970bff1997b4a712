"""Memory-based motion simulation: retrieve the nearest stored sample, adapt it with MoM.

Park's memory-based simulation (docs/simulate.md, then docs/mom.md): rank the library's
motions for the new target (:mod:`store.simulate._retrieval`), hand the best candidate to
MoM, and when MoM reports the target infeasible for that sample (out of its reach,
or reachable only by changing its structure) try the next one, up to ``top``.  The
result carries the ranking with every term of each score, the attempts that failed
with MoM's reason, and MoM's verification report of the chosen one.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from analysis import NotFound, QueryError, RetargetError

from ._retrieval import (
    STRUCT_WEIGHT,
    Candidate,
    EffectorIndex,
    allowed_ids,
    fill_effector_events,
    open_index,
    rank,
)


@dataclass(frozen=True, eq=False)
class Attempt:
    """One candidate handed to MoM and what came of it."""

    candidate: Candidate
    name: str
    ok: bool
    reason: str = ""
    time_s: float = 0.0
    #: Distance from the target to the closest point MoM could reach (m), when it said.
    shortfall_m: float | None = None
    #: The kinematic base asked of MoM ("fixed-root" in the fallback pass), None: MoM's default.
    requested_mode: str | None = None
    #: The kinematic base MoM ran in: the report's mode when it adapted the candidate, else
    #: the base it refused in ("support" or "fixed-root"; None: refused before choosing one).
    mode: str | None = None
    #: MoM's refusal (its closest reachable point), for the closest-posture answer.
    error: Any = field(default=None, repr=False, compare=False)

    @property
    def id(self) -> int:
        """The candidate's integer motion id."""
        return self.candidate.motion_id

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "name": self.name, "ok": self.ok, "reason": self.reason,
                "time_s": self.time_s, "shortfall_m": self.shortfall_m,
                "requested_mode": self.requested_mode, "mode": self.mode}


class NoFeasibleCandidate(RetargetError):
    """MoM rejected every candidate; ``attempts`` holds each one's reason."""

    def __init__(self, message: str, attempts: list[Attempt]) -> None:
        super().__init__(message)
        self.attempts = attempts


def failure_kind(reason: str) -> str:
    """A short class of a MoM failure message, for tables."""
    text = reason.lower()
    for pattern, kind in ((r"structure change|strings changed", "structure change"),
                          (r"out of reach", "out of reach"), (r"out of balance", "balance"),
                          (r"\brom\b", "ROM")):
        if re.search(pattern, text):
            return kind
    return "other"


@dataclass(frozen=True, eq=False)
class Simulation:
    """Result of :func:`simulate`.

    Attributes
    ----------
    chosen : str
        Name of the motion MoM adapted.
    chosen_motion_id : int
        Its integer motion id.
    motion : retarget.Motion
        The adapted motion (source skeleton and frame rate).
    report : dict
        MoM's verification report.
    ranking : list of dict
        Candidates best first, each with ``id``, ``name`` and every score term.
    attempts : list of Attempt
    target_task_m : ndarray, shape (3,)
    target_world : ndarray, shape (3,)
        The target in the chosen motion's world frame, file units.
    """

    chosen: str
    chosen_motion_id: int
    motion: Any
    report: dict
    ranking: list[dict]
    attempts: list[Attempt]
    target_task_m: np.ndarray
    target_world: np.ndarray
    index_status: str = ""
    retrieval_s: float = 0.0
    output: str | None = None
    variant_id: int | None = None
    variant_name: str | None = None
    extra: dict = field(default_factory=dict)
    #: What blend + MoM did (``simulate --blend K``), else None.
    blend: Any = None
    #: The ``--like`` reference (id, name, joint, channels, strings), else None.
    like_reference: dict | None = None

    def as_dict(self) -> dict[str, Any]:
        """The ``simulate --json`` document (docs/json.md)."""
        return {
            "chosen": {"id": self.chosen_motion_id, "name": self.chosen},
            "ranking": self.ranking,
            "attempts": [a.as_dict() for a in self.attempts],
            "target_task_m": [float(v) for v in self.target_task_m],
            "target_world": [float(v) for v in self.target_world],
            "verification": self.report,
            "output": self.output,
            "variant": None if self.variant_id is None else {"id": self.variant_id,
                                                             "name": self.variant_name},
            "index": self.index_status,
            "retrieval_s": self.retrieval_s,
            "structural_weight": STRUCT_WEIGHT,
            "structural_reference": self.like_reference,
            "mode": self.report.get("mode"),
            "blend": self.blend.as_dict() if self.blend is not None else None,
            "at": self.extra.get("at", "final"),
            "reachable": bool(self.report.get("reachable", True)),
            "short_by_m": self.report.get("short_by_m"),
            "closest_task_m": self.report.get("closest_task_m"),
            "body": self.report.get("body"),
        }

    @property
    def reachable(self) -> bool:
        """False when no candidate reached the target and ``motion`` ends at the closest point."""
        return bool(self.report.get("reachable", True))


def retrieval_event(at: str) -> str:
    """The event ``simulate`` / ``validate`` rank and adapt samples at: ``final`` or ``peak``.

    ``frame:N`` and ``time:S`` name a frame of one motion, not of every sample: they are
    for ``retarget``."""
    from retarget import parse_at

    kind, _ = parse_at(at)
    if kind not in ("final", "peak"):
        raise QueryError(f"at {at}: simulate and validate meet the target at each sample's final frame "
                         "or its peak (final|peak); frame:N and time:S name a frame of one motion "
                         "(use retarget)", params=("at",))
    return kind


def motion_name(lib: Any, motion_id: int) -> str:
    """The name of a stored motion (JSON documents pair it with the integer id)."""
    return str(lib.ref(int(motion_id))["name"])


def like_reference(lib: Any, like: str, index: EffectorIndex | None = None,
                   effector: str | None = None) -> dict[str, Any]:
    """The ``--like`` reference: its motion, effector joint and the strings of the channels MoM constrains.

    *Decision*: the channels are the rotation channels from the root's child to the
    effector (:func:`retarget.ik._ik.chain_channels`), which MoM constrains in every mode;
    the legs, constrained only when MoM runs in support mode, are decided per candidate
    by MoM and so cannot enter a ranking made before it.  Strings are the stored ones
    (the library's current parameter set), for the reference and the candidates alike.
    """
    from retarget.ik._ik import chain_channels

    ref_id = lib.resolve(like)
    motion = lib.load_motion(ref_id)
    joint = None
    if index is not None:
        name = index.resolve_effector(effector)
        lo, hi = index.span(name)
        ids = index.motion_ids[lo:hi]
        pos = int(np.searchsorted(ids, ref_id))
        if pos < ids.size and ids[pos] == ref_id:
            joint = index.joint(lo + pos)
    if motion.skeleton is None:
        raise QueryError(f"like {like}: the motion has no skeleton, so it has no effector chain",
                         params=("like",))
    if joint is None:
        from retarget.body._landmarks import find_effector

        joint = find_effector(motion.skeleton, effector or "right_hand")
    cols = chain_channels(motion.skeleton, joint)
    names = [motion.channel_names[c] for c in cols]
    pid, _ = lib.current_param_set()
    rows = lib.con.execute(
        "SELECT cn.name, st.string FROM structures s JOIN channel_names cn ON cn.id = s.name_id "
        "JOIN strings st ON st.id = s.string_id WHERE s.param_set_id = ? AND s.motion_id = ? "
        "AND cn.name IN (SELECT unnest(?::VARCHAR[]))", [pid, ref_id, names]).fetchall()
    strings = dict(rows)
    names = [n for n in names if n in strings]
    if not names:
        raise QueryError(f"like {like}: no stored structure for its effector chain ({joint})",
                         params=("like",))
    return {"id": ref_id, "name": motion_name(lib, ref_id), "joint": joint, "channels": names,
            "strings": [strings[n] for n in names]}


def _like_distances(lib: Any, ref: dict[str, Any], motion_ids: np.ndarray) -> np.ndarray:
    """Mean over the reference's channels of ``levenshtein / max length`` (a missing channel counts 1)."""
    pid, _ = lib.current_param_set()
    ids = [int(m) for m in motion_ids]
    rows = lib.con.execute(
        "WITH ref AS (SELECT unnest(?::VARCHAR[]) AS name, unnest(?::VARCHAR[]) AS string) "
        "SELECT s.motion_id, sum(levenshtein(st.string, ref.string) "
        "/ greatest(length(st.string), length(ref.string), 1)), count(*) FROM structures s "
        "JOIN channel_names cn ON cn.id = s.name_id JOIN strings st ON st.id = s.string_id "
        "JOIN ref ON ref.name = cn.name WHERE s.param_set_id = ? AND s.motion_id IN (SELECT unnest(?)) "
        "GROUP BY s.motion_id", [ref["channels"], ref["strings"], pid, ids]).fetchall()
    n = len(ref["channels"])
    out = np.ones(len(ids))
    pos = {m: i for i, m in enumerate(ids)}
    for mid, total, count in rows:
        out[pos[int(mid)]] = (float(total) + (n - int(count))) / n
    return out


def pattern_terms(where: str | None) -> list[Any]:
    """The query's structure-pattern terms (``CHANNELS ~ REGEX`` / ``= STRING``) not under ``not``."""
    if not where:
        return []
    from ..search._query import And, ChannelMatch, Not, Or, parse

    out: list[Any] = []

    def walk(node: Any) -> None:
        if isinstance(node, ChannelMatch):
            out.append(node)
        elif isinstance(node, (And, Or)):
            for item in node.items:
                walk(item)
        elif isinstance(node, Not):
            return  # a negated pattern says what the motion must not be, not what it is like
    walk(parse(where))
    return out


def _pattern_distances(lib: Any, terms: list[Any], motion_ids: np.ndarray) -> np.ndarray:
    """Mean over the pattern terms of each motion's distance to the term, in [0, 1].

    ``CHANNELS = STRING``: normalised edit distance ``lev / max(len)`` of the channel's
    string to STRING (best channel for ``any``, worst for ``all``).  ``CHANNELS ~ REGEX``:
    0 when satisfied, else 1 (a regex has no natural graded distance).  A motion without
    a channel matching the glob gets 1 for that term.
    """
    pid, _ = lib.current_param_set()
    ids = [int(m) for m in motion_ids]
    total = np.zeros(len(ids))
    pos = {m: i for i, m in enumerate(ids)}
    for t in terms:
        if t.op == "=":
            expr = "levenshtein(st.string, ?) / greatest(length(st.string), length(?), 1)"
            agg = "min" if t.quant == "any" else "max"
            args = [t.value, t.value]
        else:
            expr = "CASE WHEN regexp_matches(st.string, ?) THEN 0.0 ELSE 1.0 END"
            agg = "min" if t.quant == "any" else "max"
            args = [t.value]
        rows = lib.con.execute(
            f"SELECT s.motion_id, {agg}({expr}) FROM structures s "
            "JOIN channel_names cn ON cn.id = s.name_id JOIN strings st ON st.id = s.string_id "
            "WHERE s.param_set_id = ? AND cn.name GLOB ? AND s.motion_id IN (SELECT unnest(?)) "
            "GROUP BY s.motion_id", [*args, pid, t.selector.pattern, ids]).fetchall()
        term = np.ones(len(ids))
        for mid, d in rows:
            term[pos[int(mid)]] = float(d)
        total += term
    return total / max(len(terms), 1)


def structural_fn(lib: Any, like: str | None, where: str | None = None, *,
                  index: EffectorIndex | None = None, effector: str | None = None,
                  reference: dict[str, Any] | None = None):
    """``motion_ids -> structural distance`` in [0, 1], or None when there is no structural cue.

    The cues: the ``--like`` reference (:func:`like_reference`: mean over the channels
    MoM constrains of the normalised edit distance of the candidate's string to the
    reference's; a missing channel counts 1) and the pattern terms of ``--where``
    (:func:`_pattern_distances`; zero for a motion satisfying all of them, so it only
    separates candidates admitted by an ``or``).  With both, the term is their mean.
    """
    if like and reference is None:
        reference = like_reference(lib, like, index, effector)
    terms = pattern_terms(where)
    if reference is None and not terms:
        return None
    cache: dict[int, float] = {}

    def fn(motion_ids: np.ndarray) -> np.ndarray:
        todo = np.asarray([m for m in motion_ids if int(m) not in cache], dtype=np.int64)
        if todo.size:
            parts = []
            if reference is not None:
                parts.append(_like_distances(lib, reference, todo))
            if terms:
                parts.append(_pattern_distances(lib, terms, todo))
            for m, v in zip(todo, np.mean(parts, axis=0)):
                cache[int(m)] = float(v)
        return np.asarray([cache[int(m)] for m in motion_ids], dtype=np.float64)

    return fn


def ranking_rows(lib: Any, cands: Iterable[Candidate]) -> list[dict]:
    rows = []
    for c in cands:
        row = {"id": c.motion_id, "name": motion_name(lib, c.motion_id)}
        row.update((k, v) for k, v in c.as_dict().items() if k != "motion_id")
        rows.append(row)
    return rows


def _sample(lib: Any, motion_id: int, body: Any, opts: dict) -> tuple[Any, dict, dict | None]:
    """A candidate as MoM gets it: ``(motion, extra MoM options, body report)``."""
    motion = lib.load_motion(motion_id)
    if body is None:
        return motion, {}, None
    from ._body import onto_body

    moved, settings, report = onto_body(motion, body, support=opts.get("support", "auto"),
                                        mode=opts.get("mode", "support"), settings=opts.get("settings"))
    return moved, {"settings": settings}, report


def adapt_first_feasible(lib: Any, cands: list[Candidate], target_task_m: np.ndarray,
                         mom_options: dict | None = None, *, fixed_root_fallback: bool = False,
                         body: Any = None) -> tuple[Candidate, Any, Any, np.ndarray, list[Attempt]]:
    """Run MoM on each candidate in order until one succeeds.

    With ``body`` (a :class:`retarget.BodyRequest`) each candidate is first carried over
    onto that body (:func:`store.simulate._body.onto_body`); the returned source motion is
    the carried-over one and the result's report has its ``body`` section.

    With ``fixed_root_fallback``, when every candidate failed in MoM's own choice of
    kinematic base, each is tried once more in fixed-root mode (root and legs as
    recorded, only the effector chain moves).  *Decision*: a support-mode solution must
    keep the legs' strings too, so a target can be infeasible there and feasible with
    the legs left alone; the fallback result is a full MoM result (every constraint
    verified), and its report says ``"mode": "fixed-root"``.  A candidate MoM already
    refused in fixed-root mode (its own choice when no foot stays still, or after a
    stance window fell back) is not tried again: the run would be the same, and so
    would its refusal (on the CMU walks and dribbles, 18 of 18 second-pass refusals
    repeated the first word for word).

    Returns
    -------
    candidate, source_motion, MoMResult, target_world (3,), attempts

    Raises
    ------
    RetargetError
        When every candidate failed; the message lists each one's reason.
    """
    import retarget

    mom = retarget.mom  # looked up at call time, so that tests can stand in for MoM

    passes: list[dict] = [dict(mom_options or {})]
    if fixed_root_fallback and "mode" not in passes[0]:
        passes.append({**passes[0], "mode": "fixed-root"})
    from ..library._angles import stored_angles

    attempts: list[Attempt] = []
    motions: dict[int, Any] = {}
    angles: dict[int, Any] = {}
    for opts in passes:
        asked = opts.get("mode")
        done = {a.id for a in attempts if a.mode == asked} if asked else set()
        for c in cands:
            if c.motion_id in done:
                continue  # refused in this very mode already: the same run again
            t0 = time.perf_counter()
            label = motion_name(lib, c.motion_id)
            if (c.motion_id, asked) not in motions:
                motions[(c.motion_id, asked)] = _sample(lib, c.motion_id, body, opts)
            if c.motion_id not in angles:
                angles[c.motion_id] = stored_angles(lib, c.motion_id)
            motion, body_opts, body_report = motions[(c.motion_id, asked)]
            try:
                frame = retarget.task_frame(motion)
                target_world = np.asarray(frame.to_world(np.asarray(target_task_m, dtype=np.float64)[None, :]),
                                          dtype=np.float64).reshape(3)
                event = {} if c.event_frame is None else {"event": c.event_frame}
                # the library's reference of the converted joints (docs/store.md): MoM keeps
                # the strings the library stores (a carried-over sample keeps its angles)
                if angles[c.motion_id] is not None:
                    event["angles"] = angles[c.motion_id]
                result = mom(motion, target_world, effector=c.joint, **event, **{**opts, **body_opts})
            except RetargetError as e:
                closest = getattr(e, "closest_world", None)
                shortfall = None
                if closest is not None and motion.unit_m:
                    shortfall = float(np.linalg.norm(np.asarray(closest, dtype=np.float64).reshape(3)
                                                     - target_world) * motion.unit_m)
                attempts.append(Attempt(c, label, False, str(e), time.perf_counter() - t0, shortfall, asked,
                                        getattr(e, "mode", None), error=e))
                continue
            attempts.append(Attempt(c, label, True, "", time.perf_counter() - t0, requested_mode=asked,
                                    mode=result.report.get("mode")))
            if body_report is not None:
                result.report["body"] = body_report
            return c, motion, result, target_world, attempts
    reasons = "; ".join(f"{a.name} (id {a.id}{', ' + a.requested_mode if a.requested_mode else ''}): {a.reason}"
                        for a in attempts)
    raise NoFeasibleCandidate(f"no candidate could be adapted to the target ({len(attempts)} tried): {reasons}",
                              attempts)


def closest_answer(lib: Any, attempts: list[Attempt], target_task_m: np.ndarray, mom_options: dict | None,
                   body: Any) -> tuple[Candidate, Any, Any, np.ndarray, dict] | None:
    """The candidate that came closest to a target none could reach, adapted to its closest point.

    Returns ``(candidate, source motion, MoMResult, target_world, unreachable report keys)``,
    or None when no refusal named a closest point that MoM then reached.
    """
    import retarget

    from ..library._angles import stored_angles
    from ._body import closest_instead, unreachable_report

    near = sorted((a for a in attempts if a.shortfall_m is not None and a.error is not None),
                  key=lambda a: a.shortfall_m)
    for a in near[:2]:
        opts = {**(mom_options or {}), **({"mode": a.requested_mode} if a.requested_mode else {})}
        motion, body_opts, body_report = _sample(lib, a.id, body, opts)
        frame = retarget.task_frame(motion)
        target_world = np.asarray(frame.to_world(np.asarray(target_task_m, dtype=np.float64)[None, :]),
                                  dtype=np.float64).reshape(3)
        event = {} if a.candidate.event_frame is None else {"event": a.candidate.event_frame}
        angles = stored_angles(lib, a.id)  # as the refused run (docs/store.md)
        if angles is not None:
            event["angles"] = angles
        result = closest_instead(motion, a.error, {"effector": a.candidate.joint, **event, **opts, **body_opts})
        if result is None:
            continue
        if body_report is not None:
            result.report["body"] = body_report
        return (a.candidate, motion, result, target_world,
                unreachable_report(a.error, result, target_world, float(motion.unit_m), frame))
    return None


def simulate(lib: Any, target_task_m: Iterable[float], *, effector: str | None = None,
             where: str | None = None, like: str | None = None, stature: float | None = None,
             top: int = 5, output: str | Path | None = None, store: bool | None = None,
             index: EffectorIndex | None = None, mom_options: dict | None = None,
             blend: int | None = None, blend_scope: str = "motion",
             blend_fallback: str = "posture", at: str = "final", body: Any = None,
             closest: bool = False) -> Simulation:
    """Memory-based simulation of a reach to ``target_task_m``.

    Parameters
    ----------
    lib : store.Library
    target_task_m : array_like, shape (3,)
        Target in the task frame (origin at the support toe at frame 0, X forward,
        Y left, Z up), metres.
    effector : str, optional
        Effector or joint name (default the right hand).
    where : str, optional
        Search-language filter on the candidates.
    like : str, optional
        Reference motion for the structural term.
    stature : float, optional
        Stature (m) used to normalise distances of candidates whose subject has none.
    top : int
        Candidates ranked and tried in turn by MoM.
    output : path, optional
        Write the adapted motion there (format by extension).
    store : bool, optional
        Store the result as a variant; default: when the library is writable.
    index : EffectorIndex, optional
        A pre-opened index (else :func:`store.simulate.open_index`).
    blend : int, optional
        K of blend + MoM (:mod:`store.simulate._blend`): the boundary points of the K nearest
        samples sharing the adapted sample's structure, fitted as a locally weighted
        linear function of the target, drive the motion MoM adapts.  None: plain MoM.
    blend_scope : {"motion", "channel"}
        Samples sharing every constrained channel's string, or each channel's own.
    blend_fallback : {"posture", "mom"}
        Motion scope, fewer than K samples sharing the structure: blend the final
        posture of the K nearest samples (default) or return plain MoM.
    at : {"final", "peak"}
        Where the samples meet their target: at their final frame (the paper), or at
        their peak (a reach that comes back): the samples are ranked by the effector's
        position at their peak and MoM puts the effector on the target there
        (docs/simulate.md, "The target at an event").
    body : retarget.BodyRequest, optional
        Simulate for this body: each candidate is carried over onto it before MoM
        (:func:`store.simulate._body.onto_body`); not combined with ``blend``.
    closest : bool
        When no candidate reaches the target, return the one that came closest adapted
        to its closest reachable point (``report["reachable"]`` False, ``short_by_m``)
        instead of raising :class:`NoFeasibleCandidate`.

    Returns
    -------
    Simulation
    """
    target = np.asarray(list(target_task_m), dtype=np.float64)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise QueryError(f"target must be 3 finite numbers in metres, got {list(target_task_m)!r}",
                         params=("target",))
    if stature is not None and not (np.isfinite(stature) and 0.3 < stature < 3.0):
        raise QueryError(f"stature must be a body height in metres (0.3-3), got {stature!r}",
                         params=("stature",))
    if blend is not None and blend < 2:
        raise QueryError(f"blend needs K >= 2 samples, got {blend}", params=("blend",))
    if blend is not None and body is not None:
        raise QueryError("blend + MoM on a new body is not implemented: simulate for a body without blend",
                         params=("blend",))
    event = retrieval_event(at)
    t0 = time.perf_counter()
    status = "given"
    if index is None:
        if event != "final":
            fill_effector_events(lib)
        index, status = open_index(lib)
    allowed = allowed_ids(lib, where)
    reference = like_reference(lib, like, index, effector) if like else None
    cands = rank(index, target, effector=effector, allowed=allowed, stature=stature,
                 structural=structural_fn(lib, like, where, reference=reference), top=top, event=event)
    retrieval_s = time.perf_counter() - t0
    if not cands:
        what = f"matching {where!r} and " if where else ""
        raise NotFound(f"no stored motion {what}having the effector {effector or 'right_hand'!r}")
    ranking = ranking_rows(lib, cands)
    blended = None
    unreachable: dict | None = None
    refusal: NoFeasibleCandidate | None = None
    try:
        chosen, source, result, target_world, attempts = adapt_first_feasible(lib, cands, target, mom_options,
                                                                              body=body)
    except NoFeasibleCandidate as e:
        refusal, result = e, None
        answer = closest_answer(lib, e.attempts, target, mom_options, body) if closest and blend is None else None
        if blend is None and answer is None:
            raise
        if answer is not None:
            chosen, source, result, target_world, unreachable = answer
            attempts = e.attempts
    if refusal is not None and result is None:
        e = refusal
        from ._blend import blend_first_feasible

        # blend + MoM may still adapt a candidate plain MoM refused (other final values)
        blended, b_base, b_motion = blend_first_feasible(lib, index, cands, None, None, None, target, blend,
                                                         allowed=allowed, mom_options=mom_options,
                                                         scope=blend_scope, fallback=blend_fallback)
        if b_base is None:
            raise NoFeasibleCandidate(f"{e.args[0]}; {blended.reason}", e.attempts) from None
        blended = replace(blended, base=lib.ref(b_base.motion_id))
        chosen, source, result, attempts = b_base, b_motion, None, e.attempts
    chosen_name = motion_name(lib, chosen.motion_id)
    if blend is not None and result is not None:
        from ._blend import blend_first_feasible

        blended, b_base, b_motion = blend_first_feasible(lib, index, cands, chosen, source, result.report,
                                                         target, blend, allowed=allowed,
                                                         mom_options=mom_options, scope=blend_scope,
                                                         fallback=blend_fallback)
        blended = replace(blended, base=lib.ref(b_base.motion_id))
        if blended.used and b_base.motion_id != chosen.motion_id:
            # the blend started from a nearer candidate than plain MoM could adapt: the
            # simulation's sample (and the stored variant's source) is that candidate
            chosen, source = b_base, b_motion
            chosen_name = motion_name(lib, chosen.motion_id)
    use_blend = blended is not None and blended.used
    motion_out = blended.motion if use_blend else result.motion
    report = dict(blended.report) if use_blend else dict(result.report)
    report["reachable"] = unreachable is None
    if unreachable is not None:
        report.update(unreachable)
        report["mom_target"] = "the closest reachable point (no candidate reaches the target)"
    report.setdefault("body", None)
    out_path = None
    if output is not None:
        from ..formats import save

        save(motion_out, str(output))
        from ._retarget import check_written

        # the file against the strings MoM kept: the sample's, or the blended motion's (which
        # has the sample's strings on every constrained channel it blended)
        mom_input = blended.blended if blended is not None and blended.used else source
        from ..library._angles import stored_angles

        check = check_written(Path(output), mom_input, report, stored_angles(lib, chosen.motion_id))
        report["output"] = str(output)
        report["file_check"] = check
        if check is not None and check["changed"]:
            # never ship a file whose strings differ from what the report says
            Path(output).unlink()
            raise RetargetError(f"{output}: the written file changes the strings of "
                                f"{', '.join(check['changed'][:5])}; not written")
        out_path = str(output)
    if blended is not None and blended.used:
        # the blended motion has its own task frame (its frame-0 posture may differ)
        import retarget

        target_world = np.asarray(retarget.task_frame(blended.blended).to_world(target[None, :]),
                                  dtype=np.float64).reshape(3)
    sim = Simulation(
        chosen=chosen_name, chosen_motion_id=chosen.motion_id, motion=motion_out,
        report=report, ranking=ranking, attempts=attempts, target_task_m=target,
        target_world=target_world, index_status=status, retrieval_s=retrieval_s,
        output=out_path, blend=blended, like_reference=reference,
        extra={"at": at, "variant_params": {
            "effector": chosen.effector, "joint": chosen.joint, "where": where, "like": like, "at": at,
            "stature": stature, "top": top, "structural_weight": STRUCT_WEIGHT,
            "body": body.label() if body is not None else None,
            "blend": blended.as_dict() if blended is not None else None}},
    )
    if store is None:
        store = not getattr(lib, "read_only", False)
    if store and sim.reachable:  # a motion short of its target is an answer, not a variant for it
        vid = store_simulation(lib, sim)
        sim = replace(sim, variant_id=vid, variant_name=motion_name(lib, vid))
    return sim


def store_simulation(lib: Any, sim: Simulation) -> int:
    """Store a simulation's motion as a variant of its source; returns the variant's id.

    ``simulate(..., store=True)`` does this itself; a caller that showed the result
    first (the web page) stores it later with this.
    """
    from ..ingest import add_variant

    # the library names it after its source (``02_06+simulate1``)
    return add_variant(lib, sim.chosen_motion_id, sim.motion, "simulate",
                       [float(v) for v in sim.target_task_m],
                       sim.extra.get("variant_params", {}), sim.report)
