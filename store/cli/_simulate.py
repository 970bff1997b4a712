"""``motionlib simulate`` and ``motionlib validate`` (memory-based simulation)."""

from __future__ import annotations

from pathlib import Path

import click

from ._common import (
    at_option,
    body_options,
    echo_table,
    emit,
    lib_option,
    main,
    note,
    open_library,
    output_options,
)
from ._library import _Progress, cluster_option


def _fmt(v, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


@main.command("simulate")
@click.option("--target", nargs=3, type=float, required=True, metavar="X Y Z",
              help="Target in metres, task frame (X forward, Y left, Z up; origin at the support toe).")
@click.option("--effector", default=None, metavar="JOINT", help="Effector or joint (default: right hand).")
@click.option("--where", default=None, metavar="QUERY", help="Search-language filter on the candidates.")
@click.option("--like", default=None, metavar="MOTION",
              help="Reference motion (id or name) for the structural term.")
@click.option("--top", type=click.IntRange(min=1), default=5, show_default=True,
              help="Candidates ranked and tried by MoM in turn.")
@click.option("--blend", type=click.IntRange(min=2), default=None, metavar="K",
              help="Blend + MoM: fit the boundary points of the K nearest samples sharing the "
                   "structure to the target (fallback: plain MoM, said why).")
@click.option("--blend-scope", type=click.Choice(["motion", "channel"]), default="motion", show_default=True,
              help="Samples must share every constrained channel's string (motion) or each channel's own (channel).")
@click.option("--blend-fallback", type=click.Choice(["posture", "mom"]), default="posture", show_default=True,
              help="Fewer than K samples sharing the structure: blend the K nearest final postures, or plain MoM.")
@click.option("--no-store", is_flag=True, help="Do not store the result as a variant.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Output motion file (.bvh, .csv, .parquet).")
@body_options
@lib_option
@output_options
@at_option
@click.pass_context
def simulate_cmd(ctx, target, effector, where, like, top, blend, blend_scope, blend_fallback, no_store, output,
                 body, stature, sex, skeleton, lengths, lib, fmt, at) -> None:
    """Simulate a motion for a new target: nearest stored sample, adapted by MoM.

    Candidates are the library's recorded motions matching --where that have the
    effector; the ranking (every score term) and MoM's verification report are shown.
    With --body, --stature or --skeleton each candidate is carried over onto that body
    first (docs/body.md).  When no candidate reaches the target, the one that came
    closest is written at its closest reachable point, the result says by how much it
    falls short, and the exit code is 3.

    With --at peak the samples are ranked by where the hand is at their peak (reaches
    that go out and come back) and MoM puts it on the target there.

    Example: motionlib simulate --target 0.45 -0.2 1.1 --body 'female p5' -o reach.bvh
    """
    from ..simulate._body import EXIT_UNREACHABLE, unreachable_line

    with open_library(lib, read_only=no_store, write_if_possible=not no_store) as library:
        sim = library.simulate(target, effector=effector, where=where, like=like, stature=stature,
                               top=top, output=output, store=False if no_store else None,
                               blend=blend, blend_scope=blend_scope, blend_fallback=blend_fallback, at=at,
                               body=body, sex=sex, skeleton=skeleton, lengths=lengths, closest=True)
    doc = sim.as_dict()
    if not doc["reachable"]:
        note(unreachable_line(sim.report))
        if fmt == "table":
            note(f"  why: {sim.report['unreachable_reason']}")
    if emit(fmt, doc, doc["ranking"]):
        if not doc["reachable"]:
            ctx.exit(EXIT_UNREACHABLE)
        return
    echo_table([{"rank": i + 1, "id": r["id"], "motion": r["name"], "distance_m": _fmt(r["distance_m"]),
                 "normalised_by": r["normalised_by"], "distance_term": _fmt(r["distance_term"]),
                 "structural": _fmt(r["structural"]), "score": _fmt(r["score"])}
                for i, r in enumerate(doc["ranking"])])
    for a in doc["attempts"]:
        if not a["ok"]:
            note(f"MoM could not adapt {a['name']} (id {a['id']}): {a['reason']}")
    if doc["structural_reference"]:
        ref = doc["structural_reference"]
        note(f"structural term: edit distance to {ref['name']} on {len(ref['channels'])} channels "
             f"({ref['joint']} chain)")
    b = doc["blend"]
    if b is not None:
        if b["used"]:
            click.echo(f"blend of the {b['level']} of {len(b['samples'])} samples (bandwidth "
                       f"{_fmt(b['bandwidth_m'])} m, fit rank {b['fit_rank']}; value residuals "
                       f"{_fmt(b['residuals']['values_wrms_deg'], 2)} deg wRMS):")
            echo_table([{"id": s["id"], "name": s["name"], "distance_m": _fmt(s["distance_m"]),
                         "weight": _fmt(s["weight"]), "residual_deg": _fmt(s["residual_rms_deg"], 2),
                         "residual_s": _fmt(s.get("residual_rms_s"), 3)} for s in b["samples"]])
            if b["reason"]:
                note(f"blend: {b['reason']}")
        else:
            note(f"blend not used: {b['reason']}")
    rep = doc["verification"]
    click.echo(f"chosen: {doc['chosen']['name']} (id {doc['chosen']['id']})  hand error {_fmt(rep.get('hand_error_m'), 4)} m, "
               f"ROM excess {_fmt(rep.get('rom_max_excess_deg'), 2)} deg, "
               f"frames out of balance {rep.get('frames_out_of_balance')}, mode {rep.get('mode')}")
    if doc["body"]:
        b = doc["body"]
        click.echo(f"body: {b['request']}, stature {b['stature_m']:.3f} m ({b['lengths']}; sample "
                   f"{b['sample_stature_m']:.3f} m, hip-height ratio {b['hip_ratio']:.3f})")
        for w in b["warnings"]:
            note(f"warning: {w}")
    variant = doc["variant"]
    click.echo(f"wrote {doc['output']}"
               + (f" (stored as {variant['name']}, id {variant['id']})" if variant else ""))
    if not doc["reachable"]:
        ctx.exit(EXIT_UNREACHABLE)


#: ``--top all`` (every other member of the group), as the library spells it.
_ALL = "all"


class _Top(click.ParamType):
    """``--top N`` (N >= 1) or ``--top all``."""

    name = "N|all"

    def convert(self, value, param, ctx):
        if value is None or isinstance(value, int) or value == _ALL:
            return value
        try:
            n = int(value)
        except ValueError:
            self.fail(f"{value!r} is neither a number nor 'all'", param, ctx)
        if n < 1:
            self.fail(f"{n} is less than 1", param, ctx)
        return n


@main.command("validate")
@click.option("--where", default=None, metavar="QUERY",
              help="The group: motions of one task (search language).")
@click.option("--effector", default=None, metavar="JOINT", help="Effector or joint (default: right hand).")
@click.option("--top", type=_Top(), default=None,
              help="Candidates MoM tries per hidden motion, nearest first (default 5, "
                   "store.simulate._validate.DEFAULT_TOP; 'all': every other member).")
@click.option("--blend", type=click.IntRange(min=2), default=4, show_default=True, metavar="K",
              help="Samples of blend + MoM.")
@click.option("--blend-scope", type=click.Choice(["motion", "channel"]), default="motion", show_default=True,
              help="Samples must share every constrained channel's string (motion) or each channel's own (channel).")
@click.option("--blend-fallback", type=click.Choice(["posture", "mom"]), default="posture", show_default=True,
              help="Fewer than K samples sharing the structure: blend the K nearest final postures, or plain MoM.")
@click.option("--jobs", "-j", type=click.IntRange(min=1), default=None,
              help="Worker processes for the rows (default: all cores).")
@cluster_option
@click.option("--by-subject", is_flag=True,
              help="Leave one subject out: hide every motion of the hidden motion's subject.")
@click.option("--body", "body", default=None, metavar="'female|male pNN'",
              help="Predict on a stature percentile of one sex (ANSUR II), e.g. 'female p5'.")
@click.option("--stature", type=float, default=None, metavar="M", help="Predict on a body of this stature (m).")
@click.option("--sex", type=click.Choice(["f", "m", "female", "male"]), default=None, help="Sex of --stature.")
@click.option("--skeleton", default=None, metavar="FILE|own",
              help="Predict on this skeleton (BVH/ASF matching the samples' joints), or 'own': each "
                   "hidden motion's own skeleton.")
@click.option("--lengths", type=click.Choice(["ratio", "drillis"]), default="ratio", show_default=True,
              help="Link lengths from the stature: stature ratio or Drillis & Contini.")
@lib_option
@output_options
@at_option
def validate_cmd(where, effector, top, blend, blend_scope, blend_fallback, jobs, cluster, by_subject, body,
                 stature, sex, skeleton, lengths, lib, fmt, at) -> None:
    """Leave-one-out validation of memory-based simulation on a group of motions.

    Each motion is hidden, its final effector position simulated from the others,
    and four predictions compared with it (RMS joint angle over normalised time, final
    posture, effector path, effector end): the nearest sample unmodified, DLS IK +
    linear interpolation, nearest + MoM and blend + MoM.  The rows run on every core
    (or on a Dask cluster), with a progress bar on a terminal.  --by-subject hides the
    whole subject; with a body (--skeleton own: the hidden motion's own) every
    prediction is made on it (blend + MoM is then not run).

    With --at peak each hidden take's hand at its peak is the target (reaches that go out
    and come back) and the final-posture and end errors are at the events.

    Example: motionlib validate --where 'description ~ "^walk$"' --by-subject --skeleton own
    """
    with open_library(lib, read_only=True) as library:
        progress: list[_Progress] = []

        def on_progress(done: int, total: int) -> None:
            if not progress:
                progress.append(_Progress(total, "row"))
            progress[0](done)
        # no --top: the library's default (this module does not import it: slow start)
        how = {} if top is None else {"top": None if top == _ALL else top}
        try:
            doc = library.validate(where, effector=effector, **how, blend=blend, blend_scope=blend_scope,
                                   blend_fallback=blend_fallback, jobs=jobs, cluster=cluster,
                                   on_progress=on_progress, at=at, body=body, stature=stature, sex=sex,
                                   skeleton=skeleton, lengths=lengths, by_subject=by_subject).as_dict()
        finally:
            for bar in progress:
                bar.close()
    if emit(fmt, doc, doc["rows"]):
        return
    echo_table(validation_table(doc["rows"]))
    s = doc["summary"]
    click.echo(f"{s['n_simulated']}/{s['n']} simulated by MoM, {s['n_predicted']}/{s['n']} by MoM or blend + MoM "
               f"(modes {s['mom_modes']}; "
               f"failures by kind {s['mom_failure_kinds']}; blend used on {s['blend_used']})")
    p = s["paired"]
    if p["n"]:
        click.echo(f"means over the {p['n']} rows every predictor simulated:")
        echo_table([{"predictor": name, **{m: _fmt(v, 2) for m, v in means.items()}}
                    for name, means in p["means"].items()]
                   + [{"predictor": "winner", **{m: w or "-" for m, w in p["winner"].items()}}])


def validation_table(rows: list[dict]) -> list[dict]:
    """The rows of ``validate``'s text table (also used for the README tables)."""
    def mom(r: dict) -> str:
        if r.get("mom_mode"):
            return r["mom_mode"]
        kinds = sorted({f["kind"] for f in r.get("mom_failures", ())})
        short = r.get("mom_shortfall_cm")
        miss = f"; {short:.0f} cm short" if short is not None else ""
        return f"failed ({', '.join(kinds)}{miss})" if kinds else "failed"

    def name(ref: dict | None) -> str:
        return ref["name"] if ref else "-"

    return [{"id": r["id"], "motion": r["name"], "nearest": name(r.get("nearest")), "mom": mom(r),
             "from": name(r.get("predicted_from")),
             "rms_deg": _fmt(r.get("rms_deg"), 2), "final_deg": _fmt(r.get("final_posture_deg"), 2),
             "path_cm": _fmt(r.get("path_cm"), 1),
             "nearest_rms": _fmt(r.get("baseline_nearest_rms_deg"), 2),
             "nearest_path_cm": _fmt(r.get("baseline_nearest_path_cm"), 1),
             "ik_rms": _fmt(r.get("baseline_ik_rms_deg"), 2),
             "ik_path_cm": _fmt(r.get("baseline_ik_path_cm"), 1),
             "blend": "yes" if r.get("blend_used") else "no",
             "blend_rms": _fmt(r.get("blend_rms_deg"), 2),
             "blend_path_cm": _fmt(r.get("blend_path_cm"), 1)} for r in rows]
