"""Search and report commands: ``search``, ``similar``, ``report`` and the ``plot`` group.

``plot`` is exposed as :data:`plot` so that other command modules can add figures to it
(``plot retarget`` lives with the MoM commands).
"""

from __future__ import annotations

from pathlib import Path

import click

from ._common import (
    echo_json,
    echo_table,
    emit,
    lib_option,
    main,
    note,
    open_library,
    output_options,
)


def _short(s: str, n: int = 40) -> str:
    return s if len(s) <= n else s[: n - 1] + "…"


@main.command("search")
@click.argument("query")
@lib_option
@output_options
@click.option("--limit", type=click.IntRange(min=0), default=20, show_default=True,
              help="Maximum number of motions (0: all).")
@click.option("--params", "--param-set", "param_set", type=int, default=None,
              help="Analysis parameter set id (default: the newest).")
@click.option("--all-versions", is_flag=True, help="Include motions superseded by a newer version.")
def search_cmd(query: str, lib: Path, fmt: str, limit: int, param_set: int | None,
               all_versions: bool) -> None:
    """Find motions by the structure strings of their channels.

    A term is CHANNELS ~ "REGEX" or CHANNELS = STRING (CHANNELS: a name or glob,
    prefixed by any (default) or all); metadata filters: category, subject, trial,
    description, name, duration, fps, n_frames, origin; counts: segments(CHANNELS) >= 3,
    count(U in CHANNELS) > 2.  Combine with and, or, not, parentheses.  Results are
    ranked by how much of each matched string the patterns cover (docs/search.md).

    Example: motionlib search 'all *UpLeg.Xrotation ~ "UDU" and category = "walk"' --json
    """
    with open_library(lib) as library:
        hits = library.search(query, limit=limit or None, param_set=param_set,
                              all_versions=all_versions)
        # what a person types, for the table: the bare name where unique, else name@version
        labels = library.display_ids([h.id for h in hits])
    rows, total = [h.as_dict() for h in hits], hits.total
    if emit(fmt, rows, rows):
        return
    note(f"{total} motion(s) matched" + (f", showing {len(rows)}" if len(rows) < total else ""))
    echo_table([{"id": r["id"], "motion": label, "score": f"{r['score']:.3f}",
                 "category": r["category"] or "",
                 # a channel of reference-relative angles is marked (rel) (docs/store.md)
                 "matches": _short("; ".join(f"{c}{' (rel)' if c in r['relative_channels'] else ''}={s}"
                                             for c, s in r["matches"].items()), 70)}
                for r, label in zip(rows, labels)])


@main.command("similar")
@click.argument("ref")
@lib_option
@click.option("--channels", default="*", show_default=True,
              help="Channel name or glob of the reference's channels to compare.")
@click.option("--limit", type=click.IntRange(min=0), default=20, show_default=True,
              help="Maximum number of motions (0: all).")
@output_options
@click.option("--groups", is_flag=True,
              help="Also group the reference and the results by structure (average linkage).")
@click.option("--threshold", type=click.FloatRange(0, 1), default=0.3, show_default=True,
              help="Distance at which --groups cuts the clustering.")
def similar_cmd(ref: str, lib: Path, channels: str, limit: int, fmt: str, groups: bool,
                threshold: float) -> None:
    """Motions ranked by structural distance to REF.

    Distance: Levenshtein distance between the strings of the same channel, divided by
    the longer string's length, averaged over REF's channels matching --channels (a
    channel the other motion lacks counts 1).

    Example: motionlib similar 02_06 --channels 'Right*' --limit 5 --groups
    """
    from ..search import structure_groups

    with open_library(lib) as library:
        near = library.similar(ref, channels=channels, limit=limit or None)
        rows = [n.as_dict() for n in near]
        labels = library.display_ids([r["id"] for r in rows])
        reference = near.reference
        clusters = None
        if groups:
            refs = [reference["id"]] + [r["id"] for r in rows]
            clusters = structure_groups(library, refs, channels=channels, threshold=threshold) \
                if len(refs) > 1 else []
            shown = dict(zip(refs, [library.display_ids([reference["id"]])[0], *labels]))
    if emit(fmt, {"reference": reference, "channels": channels, "results": rows,
                  **({"groups": clusters} if clusters is not None else {})}, rows):
        return
    echo_table([{"id": r["id"], "motion": label, "distance": f"{r['distance']:.3f}",
                 "compared": r["n_compared"], "missing": r["n_missing"],
                 "category": r["category"] or ""} for r, label in zip(rows, labels)])
    for g in clusters or []:
        names = ", ".join(shown[m["id"]] for m in g["members"])
        click.echo(f"group {g['group']} ({len(g['members'])}): {names}")


@main.command("report")
@lib_option
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the HTML report here (default: report.html unless --json).")
@click.option("--json", "as_json", is_flag=True, help="Print the numbers as JSON.")
@click.option("--params", "--param-set", "param_set", type=int, default=None,
              help="Analysis parameter set id (default: the newest).")
def report_cmd(lib: Path, output: Path | None, as_json: bool, param_set: int | None) -> None:
    """Library statistics: size, parameters, string lengths, symbols, segment durations,
    typical structures per category, outliers.

    Example: motionlib report -o report.html
    """
    with open_library(lib) as library:
        doc = library.report(param_set=param_set)
    if output is not None or not as_json:
        path = doc.write_html(output or Path("report.html"))
        poses = f", {doc['poses']} pose(s)" if doc["poses"] else ""
        note(f"wrote {path} ({doc['motions']} motions{poses}, {doc['hours']:.2f} h)")
    if as_json:
        echo_json(doc)


@main.group("plot")
def plot() -> None:
    """Figures of the paper (PNG, SVG or PDF by the extension of -o)."""


@plot.command("structure")
@click.argument("ref")
@click.option("--channel", required=True, help="Channel name, e.g. RightForeArm.Xrotation.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True)
@lib_option
def plot_structure_cmd(ref: str, channel: str, output: Path, lib: Path) -> None:
    """Fig. 1: trajectory, landmarks, boundary points, a symbol per segment, final string.

    Example: motionlib plot structure 02_06 --channel LeftForeArm.Xrotation -o fig1.png
    """
    from ..report import structure_figure

    with open_library(lib) as library:
        info = structure_figure(library, ref, channel, output)
    note(f"wrote {output}: {info['title']}")


@plot.command("variant")
@click.argument("ref")
@click.option("--channel", required=True, help="Channel name.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True)
@click.option("--source", default=None,
              help="Original motion (default: REF's source if REF is a stored variant).")
@click.option("--time-scale", type=float, default=1.0, show_default=True,
              help="When REF is not a variant: scale the boundary times by this factor.")
@click.option("--shift", "value_shift", type=float, default=10.0, show_default=True,
              help="When REF is not a variant: add this to the interior and final boundary values.")
@lib_option
def plot_variant_cmd(ref: str, channel: str, output: Path, source: str | None, time_scale: float,
                     value_shift: float, lib: Path) -> None:
    """Fig. 2: original trajectory and boundary points, new boundary points, the variant,
    both strings.  REF is a stored variant (compared with its source), or any motion,
    from which a variant is derived by moving its boundary points.

    Example: motionlib plot variant 02_06 --channel LeftForeArm.Xrotation -o fig2.svg
    """
    from ..report import variant_figure

    with open_library(lib) as library:
        info = variant_figure(library, ref, channel, output, source=source,
                              time_scale=time_scale, value_shift=value_shift)
    same = "same structure" if info["same_structure"] else "structure changed"
    note(f"wrote {output}: {info['original_string']} -> {info['variant_string']} ({same})")
