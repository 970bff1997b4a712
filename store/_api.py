"""``store.Library``: the one door to an open motion library.

:class:`Library` is the storage layer (:class:`store.library.Catalog`: open, lock,
migrate, read and write the catalog and frames) plus the operations of the packages
above it, so that a Python user, the CLI and the web server all hold one object and
every operation runs on the library already open (one DuckDB connection, one lock).
A walk-through: docs/python-api.md.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis import SMSRParams
from retarget import Motion

from .ingest import IngestResult, add_motion, add_variant, analyze, ingest, structure_report
from .ingest._analyse import angles_entry
from .library import Catalog

# search, simulate and report are imported by the methods that use them: a command that
# only ingests or lists (a new process each time) does not load them
if TYPE_CHECKING:
    from analysis import MotionStructure

    from .integrity import CheckReport, RepairReport
    from .report import Report
    from .search import Matches, Neighbours
    from .simulate import Retargeted, Simulation, Validation, Variation

#: ``validate``'s defaults: ``store.simulate._blend.DEFAULT_BLEND_K`` and
#: ``store.simulate._validate.DEFAULT_TOP`` (a test checks that they agree; the values are
#: repeated so that this module need not import store.simulate)
_DEFAULT_BLEND_K = 4
_DEFAULT_TOP = 5


def angle_parameterisation(lib: Catalog, motion: Motion, motion_id: int) -> dict[str, Any]:
    """Which angles a stored motion's strings and MoM are in (the ``angles`` entry of
    ``show`` and ``skeleton``, docs/json.md; docs/store.md, "Which angles the strings are of").

    The converted joints' rotation channels are stored (and searched) in angles relative
    to the stored reference, every other channel in the file's channels; MoM uses the
    same reference.  A motion stored before the rule has no reference: its strings are all
    of the file's channels (until ``motionlib analyze``), MoM converts about its own mean
    posture.
    """
    from .library._angles import reference_of, stored_angles

    angles = stored_angles(lib, motion_id)
    if angles is None:
        return angles_entry(motion, None, "not stored: the motion was analysed before one representation "
                                          "per joint; run motionlib analyze")
    of = reference_of(lib, motion_id)
    return angles_entry(motion, angles, "the motion's own mean posture" if of is None
                        else "the mean posture of the variant's source", None if of is None else lib.ref(of))


class Library(Catalog):
    """An open motion library; use :meth:`open` and close it (or use ``with``).

    Attributes
    ----------
    path : Path
        The library directory.
    con : duckdb.DuckDBPyConnection
        Raw DuckDB connection (bulk inserts, Arrow queries).
    engine : sqlalchemy.Engine
        SQLAlchemy engine on the same database (migrations, ORM use), made on first use.
    read_only : bool

    Examples
    --------
    >>> with Library.open("lib", create=True) as lib:          # doctest: +SKIP
    ...     lib.ingest(["cmu/"], metadata="trials.csv")
    ...     hits = lib.search('all *UpLeg.Xrotation ~ "UDU"', limit=5)
    ...     r = lib.retarget(hits[0].id, offset=(0, 0, 0.3))
    """

    # ---------------------------------------------------------------- getting motions in
    def ingest(self, paths: Sequence[str | Path] | str | Path, *,
               metadata: str | Path | None = None, jobs: int | None = None,
               units: str | None = None, up: str | None = None,
               body_map: str | Path | dict | None = None,
               on_progress: Callable[[int, int], None] | None = None,
               cluster: Any = None) -> IngestResult:
        """Ingest motion files and folders (BVH, ASF/AMC, .mot, CSV/Parquet, C3D).

        Parameters
        ----------
        paths : path or sequence of paths
            Files, or folders walked for every supported extension.
        metadata : path, optional
            CSV table of per-trial metadata (subject, trial, description, category, ...).
        jobs : int, optional
            Worker processes (default: the cores available).
        units, up : str, optional
            Length unit (``"m"``, ``"cm"``, ``"mm"``, ``"in"``, ``"cmu"``) and up axis
            of every file (default: guessed per file).
        body_map : path or dict, optional
            ``{landmark: joint}`` overriding or completing the joint-naming rules, stored
            with each skeleton (docs/body.md).
        on_progress : callable, optional
            Called with ``(files done, bytes done)``.
        cluster : str or distributed.Client, optional
            Run the per-file work on a Dask cluster: ``"tcp://HOST:PORT"`` (a running
            scheduler), ``"local:N"`` (N local worker processes for the run) or a
            ``Client``; this process stays the one catalog writer (docs/cluster.md).

        Returns
        -------
        IngestResult
            ``ingested``, ``skipped`` (already stored), ``failed`` (one line each),
            ``motions`` (new ids), ``notes``.
        """
        if isinstance(paths, (str, Path)):
            paths = [paths]
        return ingest(self, list(paths), metadata=metadata, jobs=jobs, units=units, up=up,
                      body_map=body_map, on_progress=on_progress, cluster=cluster)

    def check(self, *, on_progress: Callable[[int, int], None] | None = None) -> CheckReport:
        """Verify the whole library (``motionlib check``, docs/integrity.md).

        ``store.integrity.check(path)`` does the same from a path and also reports a
        catalog that does not open.
        """
        from .integrity import check_open

        return check_open(self, on_progress=on_progress)

    def repair(self, *, on_progress: Callable[[int, int], None] | None = None) -> RepairReport:
        """Restore damaged motions bit for bit from their source files and mark the rest
        damaged (``motionlib repair``, docs/integrity.md)."""
        from .integrity import repair

        return repair(self, on_progress=on_progress)

    def add_motion(self, motion: Motion, *, structure: MotionStructure | None = None,
                   metadata: dict[str, Any] | None = None, origin: str = "file",
                   content_hash: str | None = None, file_size: int | None = None,
                   notes: Sequence[str] = ()) -> int:
        """Store one motion (analysed under the current parameter set unless given)."""
        return add_motion(self, motion, structure=structure, metadata=metadata, origin=origin,
                          content_hash=content_hash, file_size=file_size, notes=notes)

    def add_variant(self, source: str | int, motion: Motion, kind: str, target: Any,
                    params: Any, report: Any) -> int:
        """Store a motion derived from ``source`` (MoM) with its frames; returns its motion id.

        The variant is analysed under the current parameter set and gets effectors like
        any motion, so it can be searched and exported.
        """
        return add_variant(self, source, motion, kind, target, params, report)

    def analyze(self, *, eps_slope: float | None = None, eps_time: float | None = None,
                eps_dx: float | None = None, eps_dx_position_m: float | None = None,
                jobs: int | None = None,
                on_progress: Callable[[int, int], None] | None = None,
                cluster: Any = None) -> dict[str, Any]:
        """Re-analyse every stored motion from its stored frames into a new parameter set.

        Thresholds not given are the current set's; the new set becomes current.
        ``cluster`` as for :meth:`ingest` (the workers read the frames from the
        library's frames store).

        Returns
        -------
        dict
            ``param_set``, ``params``, ``eps_dx_position_m``, ``analysed``, ``resumed``,
            ``seconds``.
        """
        _, cur, cur_pos = self.param_set()
        params = SMSRParams(eps_slope=cur.eps_slope if eps_slope is None else eps_slope,
                            eps_time=cur.eps_time if eps_time is None else eps_time,
                            eps_dx=cur.eps_dx if eps_dx is None else eps_dx)
        return analyze(self, params, jobs=jobs, on_progress=on_progress, cluster=cluster,
                       eps_dx_position_m=cur_pos if eps_dx_position_m is None
                       else eps_dx_position_m)

    # ---------------------------------------------------------------- reading
    def angle_reference(self, ref: str | int) -> Any:
        """The stored reference of a motion's converted joints
        (:class:`retarget.modification.AngleReference`; empty: every string of the file's
        channels), or None for a motion stored before the rule (docs/store.md)."""
        from .library._angles import stored_angles

        return stored_angles(self, self.resolve(ref))

    def motion(self, ref: str | int) -> Motion:
        """A stored motion by integer id, name or ``name@version``.

        Raises
        ------
        NotFound
            No such motion, or a name several current motions share.
        """
        return self.load_motion(ref)

    def show(self, ref: str | int, param_set: int | None = None) -> dict[str, Any]:
        """The ``show --json`` document: ``structure --json``'s shape plus the metadata
        (``damaged``: why the motion's frames are lost, or None)."""
        info = self.motion_info(ref)
        # The document needs the channels and frame counts, not the samples: the frames
        # are not decoded, so a motion marked damaged still shows its catalog entry.  A
        # broadcast zero stands in for the samples.
        n = info["n_frames"]
        motion = self._motion(info["id"], info, np.zeros(n),
                              np.broadcast_to(0.0, (n, info["n_channels"])))
        pid = self.param_set(param_set)[0]
        angles = self.angle_reference(info["id"])
        doc = structure_report(motion, self.structure(info["id"], pid),
                               file=info["source_path"] or info["name"], angles=angles)
        doc["params"]["eps_dx_position_m"] = self.param_set(pid)[2]
        doc["param_set"] = pid
        if motion.skeleton is not None:
            # stored before the rule: which joints MoM converts needs the frames
            frames = angles is None and not info["damaged"]
            doc["angles"] = angle_parameterisation(self, self.load_motion(info["id"]) if frames else motion,
                                                   info["id"])
        doc.update({k: v for k, v in info.items() if k not in doc})
        return doc

    def skeleton(self, ref: str | int) -> dict[str, Any]:
        """The ``skeleton --json`` document of a motion's skeleton: the landmark mapping in
        force (rules, completed or overridden by the stored body map) and how each
        landmark was found, the landmarks missing with their candidate joints, warnings
        (topology, mirrored left/right) and the angles MoM works on (docs/body.md)."""
        from analysis import NotFound
        from retarget import LANDMARKS, resolve_body

        info = self.motion_info(ref)
        motion = self.load_motion(info["id"])
        sk = motion.skeleton
        if sk is None:
            raise NotFound(f"motion {ref} has no skeleton (a joint-angle table)")
        # left/right on the first frame: a recorded posture is upright (see ingest)
        body = resolve_body(sk, geometry=True, posture=motion.values[0])
        return {
            "id": info["id"], "name": info["name"], "skeleton_id": info["skeleton_id"],
            "root": sk.root.name, "n_joints": len(sk.joints), "body_map": dict(sk.body_map),
            "landmarks": {k: {"joint": body.nodes[k], "how": body.how[k]} for k in LANDMARKS
                          if k in body.nodes},
            "missing": {k: list(body.candidates.get(k, ())) for k in LANDMARKS if k not in body.nodes},
            "weak": list(body.weak), "warnings": list(body.warnings),
            "angles": angle_parameterisation(self, motion, info["id"]),
            # the effectors retrieval knows, with the frame of each one's peak (docs/simulate.md)
            "effectors": {role: {"joint": e["joint"], "peak": e.get("peak")}
                          for role, e in info["effectors"].items()},
        }

    # ---------------------------------------------------------------- finding motions
    def search(self, query: str, *, limit: int | None = None, param_set: int | None = None,
               all_versions: bool = False) -> Matches:
        """Motions whose structure strings match a query, best first (docs/search.md).

        Parameters
        ----------
        query : str
            E.g. ``'all *UpLeg.Xrotation ~ "UDU" and category = "walk"'``.
        limit : int, optional
            At most this many (default: all).
        param_set : int, optional
            Parameter set whose strings are searched (default: the current one).
        all_versions : bool
            Include motions superseded by a newer version of their file.

        Returns
        -------
        Matches
            A list of :class:`~store.search.Match` (``.id .name .score .matches``);
            ``.total`` counts the matches before ``limit``, ``.to_arrow()`` is the table.

        Raises
        ------
        QueryError
            The query does not parse; the message points at the column.
        """
        from .library._angles import stored_angles_of
        from .search import Matches, search

        table = search(self, query, limit=limit, param_set=param_set, current_only=not all_versions)
        ids = table.column("id").to_pylist() if table.num_rows else []
        return Matches(table, {m: a.joints for m, a in stored_angles_of(self, ids).items()})

    def similar(self, ref: str | int, *, channels: str = "*", limit: int | None = 20,
                param_set: int | None = None) -> Neighbours:
        """Motions ranked by structural distance to ``ref``, nearest first.

        The distance is the mean over ``ref``'s channels matching ``channels`` (a name or
        glob) of ``levenshtein(a, b) / max(|a|, |b|)``; a channel the other motion lacks
        counts 1.  ``ref`` itself is left out.

        Returns
        -------
        Neighbours
            A list of :class:`~store.search.Neighbour` (``.id .name .distance``) with
            ``.reference`` and ``.to_arrow()``.
        """
        from .search import Neighbours, similar

        table = similar(self, ref, channels=channels, limit=limit, param_set=param_set)
        return Neighbours(table, self.ref(self.resolve(ref)), channels)

    # ---------------------------------------------------------------- making motions
    def retarget(self, ref: str | int, *, target: Iterable[float] | None = None,
                 offset: Iterable[float] | None = None, frame: str = "task",
                 effector: str | None = None, support: str = "auto", mode: str = "support",
                 rom_file: str | Path | None = None, rom_margin_deg: float = 20.0,
                 store: bool = False, output: str | Path | None = None,
                 body_map: dict | str | Path | None = None, at: str = "final", body: str | None = None,
                 stature: float | None = None, sex: str | None = None,
                 skeleton: str | Path | None = None, lengths: str = "ratio",
                 closest: bool = False) -> Retargeted:
        """Adapt a stored motion so that the effector reaches a new target (MoM).

        Keeps every constrained channel's structure string, the joints' normal range of
        motion and static balance (docs/mom.md).

        Parameters
        ----------
        ref : int or str
            The motion (id, name or ``name@version``).
        target, offset : (x, y, z), metres
            Exactly one: the new target, or the target relative to the recorded final
            effector position, in ``frame``.
        frame : {"task", "world"}
            Task frame (X forward, Y left, Z up from the support toe) or the file's axes.
        effector : str, optional
            Joint or End Site (default: the right hand).
        support : str
            Support joint, or ``"auto"`` (the foot joint that moves least).
        mode : {"support", "fixed-root"}
        rom_file : path, optional
            CSV ``channel,lower_deg,upper_deg`` overriding the ROM table.
        rom_margin_deg : float
            Widening of the library percentile range of channels without an anatomical limit.
        store : bool
            Store the result as a variant of ``ref`` (the library must be writable).
        output : path, optional
            Also write the result as BVH here.
        body_map : dict or path, optional
            ``{landmark: joint}`` over the rules and the stored body map (docs/body.md).
        at : str
            When the effector must be on the target: ``"final"`` (the last frame, the
            paper), ``"peak"`` (the frame at which it is farthest from its frame-0
            position, for a reach that comes back), ``"frame:N"`` or ``"time:S"``; an
            ``offset`` is from the recorded position at that frame (docs/simulate.md).
        body, stature, sex, skeleton, lengths : optional
            A new body (docs/body.md, "A new body"): ``body="female p5"``, a ``stature`` in
            metres (``sex`` optional), or a ``skeleton`` file whose joints match the
            motion's; ``lengths`` ``"ratio"`` (the sample's proportions, default) or
            ``"drillis"`` (Drillis & Contini's fractions of stature).  The motion is carried
            over onto the body, then adapted by MoM; the result has its offsets.
        closest : bool
            When the target is out of reach, return the motion to the closest reachable
            point (``.reachable`` False, ``report["short_by_m"]``) instead of raising.

        Returns
        -------
        Retargeted
            ``.motion``, ``.report`` (MoM's verification), ``.reachable``, ``.save(path)``.

        Raises
        ------
        RetargetError
            An infeasible target, with the reason and the closest reachable point.
        """
        from .simulate import retarget_stored
        from .simulate._body import body_request

        return retarget_stored(
            self, ref, store=store, output=output,
            target=None if target is None else _triple(target),
            offset=None if offset is None else _triple(offset), frame=frame, effector=effector,
            support=support, mode=mode, rom_file=None if rom_file is None else Path(rom_file),
            margin_deg=rom_margin_deg, body_map=body_map, at=at, closest=closest,
            body=body_request(body, stature=stature, sex=sex, skeleton=skeleton, lengths=lengths))

    def simulate(self, target: Iterable[float], *, effector: str | None = None,
                 where: str | None = None, like: str | int | None = None,
                 stature: float | None = None, top: int = 5, blend: int | None = None,
                 blend_scope: str = "motion", blend_fallback: str = "posture",
                 store: bool | None = None, output: str | Path | None = None,
                 at: str = "final", body: str | None = None, sex: str | None = None,
                 skeleton: str | Path | None = None, lengths: str = "ratio",
                 closest: bool = False) -> Simulation:
        """Memory-based simulation: the nearest stored sample for a target, adapted by MoM.

        Parameters
        ----------
        target : (x, y, z), metres
            The effector target in the task frame.
        effector : str, optional
            Effector role or joint (default: the right hand).
        where : str, optional
            Search-language filter on the candidates.
        like : int or str, optional
            Reference motion for the structural term of the ranking.
        stature : float, optional
            Simulate for a body of this stature (m; ``sex`` optional); it also normalises the
            distance of candidates without one in metadata.
        body, sex, skeleton, lengths : optional
            The new body as for :meth:`retarget` (``body="female p5"``, a ``skeleton`` file);
            each candidate is carried over onto it before MoM.  Not with ``blend``.
        closest : bool
            When no candidate reaches the target, return the closest one's motion to its
            closest reachable point (``.reachable`` False, ``report["short_by_m"]``)
            instead of raising; such a result is not stored.
        top : int
            Candidates ranked and tried by MoM in turn.
        blend : int, optional
            K of blend + MoM (boundary points of the K nearest samples sharing the
            structure, fitted to the target); None: plain MoM.
        blend_scope : {"motion", "channel"}
            Samples sharing the whole constrained structure, or each channel's own string.
        blend_fallback : {"posture", "mom"}
            Fewer than K samples sharing the structure: blend the final posture of the
            K nearest samples (default), or plain MoM.
        store : bool, optional
            Store the result as a variant (default: when the library is writable).
        output : path, optional
            Also write the result (.bvh, .csv, .parquet).

        at : {"final", "peak"}
            Where the samples meet the target: their final frame (the paper) or their
            peak, for reaches that go out and come back (ranked by the hand at the peak,
            MoM puts it on the target there; docs/simulate.md).

        Returns
        -------
        Simulation
            ``.chosen`` (name), ``.chosen_motion_id``, ``.ranking``, ``.motion``,
            ``.report``; ``.as_dict()`` is the ``simulate --json`` document.
        """
        from .simulate import simulate
        from .simulate._body import body_request

        return simulate(self, target, effector=effector, where=where, like=like,
                        stature=stature, top=top, output=output, store=store, blend=blend,
                        blend_scope=blend_scope, blend_fallback=blend_fallback, at=at, closest=closest,
                        body=body_request(body, stature=stature, sex=sex, skeleton=skeleton,
                                          lengths=lengths))

    def validate(self, where: str | None = None, *, effector: str | None = None,
                 top: int | None = _DEFAULT_TOP, blend: int = _DEFAULT_BLEND_K,
                 blend_scope: str = "motion", blend_fallback: str = "posture",
                 jobs: int | None = None, cluster: Any = None,
                 on_progress: Callable[[int, int], None] | None = None,
                 at: str = "final", body: str | None = None, stature: float | None = None,
                 sex: str | None = None, skeleton: str | Path | None = None, lengths: str = "ratio",
                 by_subject: bool = False) -> Validation:
        """Leave-one-out validation of memory-based simulation on a group of motions.

        Each motion matching ``where`` is hidden, its final effector position simulated
        from the others and the predictions (nearest sample, IK, nearest + MoM,
        blend + MoM) compared with it (docs/simulate.md).

        Parameters
        ----------
        top : int or None
            Candidates MoM tries per hidden motion, nearest first (None: every other
            member of the group).
        jobs : int, optional
            Worker processes for the rows (default: every core; 1: this process).
        cluster : str or distributed.Client, optional
            Run the rows on a Dask cluster (``"local:N"``, ``"tcp://HOST:PORT"``);
            this process reads the group once and sends it to the workers.
        on_progress : callable, optional
            ``(rows done, rows)`` after each row.
        body, stature, sex, skeleton, lengths : optional
            Predict every row on this body (as for :meth:`retarget`; ``skeleton="own"``:
            each hidden motion's own skeleton); blend + MoM is then not run.
        by_subject : bool
            Hide every motion of the hidden motion's subject (leave one subject out).

        Returns
        -------
        Validation
            ``.rows`` (one per hidden motion, in the group's order, the same whatever
            ``jobs`` or ``cluster``) and ``.summary``.
        """
        from .simulate import Validation, validate
        from .simulate._body import body_request
        from .simulate._validate import OWN_BODY

        own = skeleton is not None and str(skeleton) == OWN_BODY
        request = OWN_BODY if own else body_request(body, stature=stature, sex=sex, skeleton=skeleton,
                                                     lengths=lengths)
        doc = validate(self, where, effector=effector, top=top, blend=blend,
                       blend_scope=blend_scope, blend_fallback=blend_fallback, jobs=jobs,
                       cluster=cluster, on_progress=on_progress, at=at, body=request, by_subject=by_subject)
        return Validation(rows=doc["rows"], summary=doc["summary"])

    def vary(self, ref: str | int, *, duration_scale: float = 1.0, amplitude_scale: float = 1.0,
             jitter_time: float = 0.0, jitter_angle: float = 0.0, n: int = 1, seed: int = 0,
             channels: Sequence[str] = (), out_dir: str | Path | None = None,
             store: bool = False) -> Variation:
        """GMP variants of a stored motion: same structure, new duration, magnitude or jitter.

        Boundary points move (docs/analysis.md) and every variant is re-analysed by SMSR
        under the library's current parameters; a variant whose strings differ from the
        source's on any channel is not accepted (nor written, nor stored).

        Parameters
        ----------
        ref : int or str
            The motion (id, name or ``name@version``).
        duration_scale : float
            Overall duration factor (boundary times scale; same frame rate).
        amplitude_scale : float
            Overall magnitude factor of the rotation channels (about their start).
        jitter_time, jitter_angle : float
            Random shift of interior boundary times (s) and of boundary angles (deg), at most.
        n, seed : int
            Number of variants, random seed.
        channels : sequence of str
            Vary only these rotation channels or joints (shell globs, e.g. ``"Right*"``).
        out_dir : path, optional
            Write the accepted variants here (BVH; a table format for a motion without
            skeleton); a variant whose file, as written, changes a string is removed again.
        store : bool
            Store the accepted variants as variants of ``ref`` (the library must be writable).

        Returns
        -------
        Variation
            ``.variants`` (:class:`~store.simulate.Variant`: ``.motion .ok .reason .file
            .stored``), ``.written``; ``.as_dict()`` is the ``vary --json`` document.

        Raises
        ------
        MotionLibError
            ``channels`` matches no rotation channel, or the motion has fewer than 2 frames.
        """
        from .simulate import source_from_library, vary_source

        src = source_from_library(self, ref, require_skeleton=False)
        return vary_source(src, duration_scale=duration_scale, amplitude_scale=amplitude_scale,
                           jitter_time=jitter_time, jitter_angle=jitter_angle, n=n, seed=seed,
                           channels=channels, out_dir=out_dir, library=self if store else None)

    # ---------------------------------------------------------------- showing
    def report(self, *, param_set: int | None = None) -> Report:
        """The numbers describing the library (size, strings, symbols, durations, outliers).

        Returns
        -------
        Report
            A dict of the numbers (the ``report --json`` document) with
            ``.write_html(path)``.
        """
        from .report import Report, report

        return Report(report(self, param_set=param_set))

    def retarget_figure(self, ref: str | int, output: str | Path, *, distance_m: float = 0.3,
                        slices: int = 4, effector: str | None = None,
                        mode: str = "support") -> dict[str, Any]:
        """The paper's Figs. 6/7 for a stored motion: it and its six MoM variants.

        Parameters
        ----------
        ref : int or str
            The motion (id, name or ``name@version``).
        output : path
            PNG, SVG or PDF (by the extension).
        distance_m : float
            Distance of the six new targets (up, down, forward, backward, left, right in
            the task frame) from the recorded final effector position, metres.
        slices : int
            Time slices drawn per variant.
        effector : str, optional
            Joint or End Site (default: the right hand).
        mode : {"support", "fixed-root"}

        Returns
        -------
        dict
            ``output`` and ``variants`` (``label``, ``ok``, ``reason`` of a refusal).
        """
        from .report import retarget_figure
        from .simulate import source_from_library

        return retarget_figure(source_from_library(self, ref), output, distance_m=distance_m,
                               slices=slices, effector=effector, mode=mode)


    def reach_figure(self, output: str | Path, bodies: Sequence[str] = ("female p5", "male p95"), *,
                     where: str | None = None, effector: str | None = None,
                     x_m: tuple[float, float] = (0.2, 0.8), z_m: tuple[float, float] = (0.6, 1.8),
                     nx: int = 4, nz: int = 5, y_m: float = -0.2, top: int = 2,
                     lengths: str = "ratio") -> dict[str, Any]:
        """The reach envelope: which targets of a grid in front of each body the library reaches.

        Every grid target (task frame, ``nx`` x ``nz`` between ``x_m`` forward and ``z_m``
        up at ``y_m``) is simulated for each body (``simulate`` with the body, ``top``
        candidates), and the figure draws the bodies side by side (docs/body.md).

        Returns
        -------
        dict
            ``grid``, ``bodies`` (each: ``request``, ``stature_m``, ``cells`` with
            ``target_task_m``, ``reachable``, ``short_by_m``, ``chosen``; ``reached``),
            ``seconds``, ``output``.
        """
        from .report import reach_figure

        return reach_figure(self, output, list(bodies), where=where, effector=effector, x_m=tuple(x_m),
                            z_m=tuple(z_m), nx=nx, nz=nz, y_m=y_m, top=top, lengths=lengths)


def _triple(values: Iterable[float]) -> tuple[float, float, float]:
    v = tuple(float(x) for x in values)
    return v  # type: ignore[return-value]  # checked (3 finite numbers) by world_target
