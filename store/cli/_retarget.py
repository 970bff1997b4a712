"""``motionlib retarget`` (MoM) and ``motionlib plot retarget`` (the paper's Figs. 6/7)."""

from __future__ import annotations

from pathlib import Path

import click

from ._common import (
    at_option,
    body_map_option,
    body_options,
    default_lib,
    echo_json,
    main,
    note,
    open_library,
    require_library,
)
from ._search import plot

_TRIPLE = click.Tuple([float, float, float])


def _lib_given(ctx: click.Context) -> bool:
    src = ctx.get_parameter_source("lib")
    return src is not None and src.name not in ("DEFAULT", "DEFAULT_MAP")


@main.command("retarget")
@click.argument("ref")
@click.option("--target", type=_TRIPLE, default=None, metavar="X Y Z",
              help="New effector target, metres (task frame unless --frame world).")
@click.option("--offset", type=_TRIPLE, default=None, metavar="DX DY DZ",
              help="Target relative to the recorded final effector position, metres.")
@click.option("--frame", type=click.Choice(["task", "world"]), default="task", show_default=True,
              help="task: X forward, Y left, Z up from the support toe; world: the file's own axes.")
@click.option("--effector", default=None, help="Joint or End Site (default: the right hand).")
@click.option("--support", default="auto", show_default=True,
              help="Support joint, or auto (the foot joint that moves least).")
@click.option("--mode", type=click.Choice(["support", "fixed-root"]), default="support", show_default=True)
@click.option("--rom", "rom_file", type=click.Path(dir_okay=False, exists=True, path_type=Path),
              default=None, help="CSV channel,lower_deg,upper_deg overriding the ROM table.")
@click.option("--rom-margin", type=float, default=20.0, show_default=True,
              help="Widening (deg) of the percentile range of channels without an anatomical limit.")
@click.option("--skip-frames", default="auto", show_default=True,
              help="Leading frames to drop from a file (auto: the converter's T-pose).")
@click.option("--lib", "lib", type=click.Path(file_okay=False, path_type=Path), default=default_lib,
              show_default="$MOTIONLIB_LIB or ./library",
              help="Library (for IDs; given explicitly, the result is stored as a variant).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Output BVH.")
@click.option("--json", "as_json", is_flag=True, help="Print the verification report as JSON.")
@body_map_option
@at_option
@body_options
@click.pass_context
def retarget_cmd(ctx: click.Context, ref: str, target, offset, frame: str, effector: str | None,
                 support: str, mode: str, rom_file: Path | None, rom_margin: float, skip_frames: str,
                 lib: Path, output: Path, as_json: bool, body_map: Path | None, at: str, body: str | None,
                 stature: float | None, sex: str | None, skeleton: Path | None, lengths: str) -> None:
    """Adapt a motion (file or library ID) so that the hand reaches a new target (MoM).

    Keeps every constrained channel's structure string, the joints' normal range of
    motion and static balance; prints the verification report.  With --body, --stature
    or --skeleton the motion is first carried over onto that body (docs/body.md).  A
    target out of reach writes the posture that gets closest, prints the result and
    exits with code 3; other errors are one line and exit code 1.

    With --at peak the hand meets the target at the peak of the reach (the frame it is
    farthest from where it started) and the motion still comes back to its final posture;
    --offset is then from the hand's recorded position at that frame.

    Example: motionlib retarget 02_06.bvh --offset 0 0 0.3 --body 'female p5' -o up.bvh --json
    """
    from analysis import MotionLibError, NotFound

    from ..library import CATALOG
    from ..simulate._body import EXIT_UNREACHABLE, body_request, unreachable_line

    options = {"target": target, "offset": offset, "frame": frame, "effector": effector,
               "support": support, "mode": mode, "rom_file": rom_file, "body_map": body_map, "at": at,
               "closest": True}
    store = _lib_given(ctx)
    if Path(ref).is_file():
        from ..simulate import retarget_file

        if store:
            raise MotionLibError("storing a variant needs a library source: give a library ID "
                                 "(the file is not in the library)")
        report = retarget_file(ref, skip_frames=skip_frames, output=output, margin_deg=rom_margin,
                               body=body_request(body, stature=stature, sex=sex, skeleton=skeleton,
                                                 lengths=lengths), **options).report
    else:
        if not (lib / CATALOG).exists():
            raise NotFound(f"{ref}: no such file, and no library at {lib} to look it up in "
                           "(give a motion file, or --lib DIR with a library ID)")
        with open_library(lib, read_only=not store) as library:
            report = library.retarget(ref, store=store, output=output, rom_margin_deg=rom_margin,
                                      body=body, stature=stature, sex=sex, skeleton=skeleton,
                                      lengths=lengths, **options).report
    if not report["reachable"]:
        note(unreachable_line(report))
        if not as_json:
            note(f"  why: {report['unreachable_reason']}")
    if as_json:
        echo_json(report)
        if not report["reachable"]:
            ctx.exit(EXIT_UNREACHABLE)
        return
    for n in report["notes"]:
        note(n)
    ok = all(report["strings_equal"].values())
    click.echo(f"{report['source']} -> {report['output']}  ({report['mode']} mode"
               f"{', support ' + report['support'] if report['support'] else ''})")
    if report.get("body"):
        b = report["body"]
        click.echo(f"  body: {b['request']}, stature {b['stature_m']:.3f} m ({b['lengths']}; sample "
                   f"{b['sample_stature_m']:.3f} m, hip-height ratio {b['hip_ratio']:.3f})")
        for w in b["warnings"]:
            note(f"  warning: {w}")
    click.echo(f"  target (task frame, m): {', '.join(f'{v:.3f}' for v in report['target_task_m'])}")
    ev = report.get("at") or {}
    if ev and ev.get("kind") != "final":
        click.echo(f"  at: {ev['at']} (frame {ev['frame']}, {ev['time_s']:.3f} s)")
    click.echo(f"  hand error: {report['hand_error_m'] * 1000:.4f} mm")
    click.echo(f"  ROM: max excess {report['rom_max_excess_deg']:.4f} deg ({report['rom_worst_channel']})")
    click.echo(f"  balance: {report['frames_out_of_balance']} frames out of balance, worst COM margin "
               f"{report['com_margin_min_m'] * 100:.1f} cm (frame {report['com_margin_min_frame']})")
    click.echo(f"  structure: {sum(report['strings_equal'].values())}/{len(report['strings_equal'])} "
               f"constrained channels keep their string{'' if ok else ' (NOT ALL)'}")
    s = report["solver"]
    click.echo(f"  solver: {s['message']} ({s['iterations']} iterations, {len(s['repairs'])} repairs), "
               f"Eq. 6 = {s['eq6_objective']:.4g} deg^2, Eq. 7 = {s['eq7_objective']:.4g} deg^2/s, "
               f"{report['time_s']:.2f} s")
    if report["mode_reason"]:
        note(f"  kinematic base: {report['mode_reason']}")
    if report.get("variant") is not None:
        click.echo(f"  stored as variant {report['variant']['name']} (id {report['variant']['id']})")
    if not report["reachable"]:
        ctx.exit(EXIT_UNREACHABLE)


@plot.command("retarget")
@click.argument("ref")
@click.option("--distance", type=float, default=0.3, show_default=True,
              help="Distance of the six new targets from the original, metres (task frame).")
@click.option("--slices", type=int, default=4, show_default=True, help="Time slices per variant.")
@click.option("--effector", default=None, help="Joint or End Site (default: the right hand).")
@click.option("--mode", type=click.Choice(["support", "fixed-root"]), default="support", show_default=True)
@click.option("--skip-frames", default="auto", show_default=True)
@click.option("--lib", "lib", type=click.Path(file_okay=False, path_type=Path), default=default_lib,
              show_default="$MOTIONLIB_LIB or ./library", help="Library (for IDs).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="PNG, SVG or PDF.")
def plot_retarget_cmd(ref: str, distance: float, slices: int, effector: str | None, mode: str,
                      skip_frames: str, lib: Path, output: Path) -> None:
    """Figs. 6/7: the original motion and its six MoM variants (up, down, forward,
    backward, left, right), stick figures at several time slices, targets marked.

    Example: motionlib plot retarget 02_06.bvh -o fig6.png
    """
    options = {"distance_m": distance, "slices": slices, "effector": effector, "mode": mode}
    if Path(ref).is_file():
        from ..report import retarget_figure

        info = retarget_figure(ref, output, skip_frames=skip_frames, **options)
    else:
        require_library(ref, lib)
        with open_library(lib, read_only=True) as library:
            info = library.retarget_figure(ref, output, **options)
    for row in info["variants"]:
        state = "ok" if row["ok"] else f"infeasible ({row['reason']})"
        note(f"  {row['label']:8s} {state}")
    note(f"wrote {output}")


@plot.command("reach")
@click.option("--body", "bodies", multiple=True, metavar="'female|male pNN'",
              help="A body (repeat for side by side; default: 'female p5' and 'male p95').")
@click.option("--where", default=None, metavar="QUERY", help="Search-language filter on the samples.")
@click.option("--effector", default=None, help="Effector (default: the right hand).")
@click.option("--grid", nargs=2, type=click.IntRange(min=1), default=(4, 5), show_default=True, metavar="NX NZ",
              help="Targets forward x up.")
@click.option("--x", "x_m", nargs=2, type=float, default=(0.2, 0.8), show_default=True, metavar="FROM TO",
              help="Forward range of the grid (m, task frame).")
@click.option("--z", "z_m", nargs=2, type=float, default=(0.6, 1.8), show_default=True, metavar="FROM TO",
              help="Height range of the grid (m).")
@click.option("--y", "y_m", type=float, default=-0.2, show_default=True, help="Sideways position of the grid (m, left +).")
@click.option("--top", type=click.IntRange(min=1), default=2, show_default=True,
              help="Candidates MoM tries per target.")
@click.option("--lengths", type=click.Choice(["ratio", "drillis"]), default="ratio", show_default=True)
@click.option("--lib", "lib", type=click.Path(file_okay=False, path_type=Path), default=default_lib,
              show_default="$MOTIONLIB_LIB or ./library", help="Library.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="PNG, SVG or PDF.")
@click.option("--json", "as_json", is_flag=True, help="Print the envelope's numbers as JSON.")
def plot_reach_cmd(bodies, where, effector, grid, x_m, z_m, y_m, top, lengths, lib, output, as_json) -> None:
    """The reach envelope: which targets on a grid in front of each body the library's
    motions reach (simulate for that body), two bodies side by side.

    Example: motionlib plot reach --body 'female p5' --body 'male p95' --where 'description ~ "bend over"' -o reach.png
    """
    with open_library(lib, read_only=True) as library:
        doc = library.reach_figure(output, bodies or ("female p5", "male p95"), where=where, effector=effector,
                                   x_m=x_m, z_m=z_m, nx=grid[0], nz=grid[1], y_m=y_m, top=top, lengths=lengths)
    if as_json:
        echo_json(doc)
        return
    for b in doc["bodies"]:
        note(f"  {b['request']}: {b['reached']}/{len(b['cells'])} targets reached")
    note(f"wrote {output} ({doc['seconds']:.1f} s)")
