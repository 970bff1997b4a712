"""``motionlib structure FILE``: analyse one motion file without a library."""

from __future__ import annotations

from pathlib import Path

import click

from analysis import DEFAULT_PARAMS, SMSRParams

from ._common import body_map_option, echo_table, emit, main, note, output_options


def params_options(f):
    """``--eps-slope/--eps-time/--eps-dx`` with the paper's defaults."""
    f = click.option("--eps-dx", type=float, default=DEFAULT_PARAMS.eps_dx, show_default=True,
                     help="Minimum displacement of a U/D segment, deg.")(f)
    f = click.option("--eps-time", type=float, default=DEFAULT_PARAMS.eps_time,
                     show_default="1/6", help="Minimum segment duration, s.")(f)
    f = click.option("--eps-slope", type=float, default=DEFAULT_PARAMS.eps_slope,
                     show_default="1/60 (1 deg/min)", help="Near-flat slope threshold, deg/s.")(f)
    return f


@main.command("structure")
@click.argument("file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@output_options
@click.option("--skip-frames", default="auto", show_default=True,
              help="Leading frames to drop: a number, or 'auto' to drop a converter's T-pose frame.")
@click.option("--units", type=click.Choice(["m", "cm", "mm", "in", "cmu"]), default=None,
              help="File length unit (default: guessed from the skeleton's height).")
@click.option("--up", type=click.Choice(["x", "y", "z"], case_sensitive=False), default=None,
              help="Up axis (default: guessed).")
@params_options
@body_map_option
def structure_cmd(file: Path, fmt: str, skip_frames: str, units: str | None, up: str | None,
                  eps_slope: float, eps_time: float, eps_dx: float, body_map: Path | None) -> None:
    """Print each channel's SMSR string for one motion file.

    A one-frame file is a pose: it is reported as such (its channels have no segments).

    Example: motionlib structure 02_06.bvh --json
    """
    from ..ingest import structure_of_file

    params = SMSRParams(eps_slope=eps_slope, eps_time=eps_time, eps_dx=eps_dx)
    doc, notes = structure_of_file(file, skip_frames=skip_frames, params=params, units=units,
                                   up=up.upper() if up else None, body_map=body_map)
    rows = [{"channel": c["name"], "kind": c["kind"], "representation": c["representation"],
             "segments": len(c["string"]), "string": c["string"]} for c in doc["channels"]]
    if emit(fmt, doc, rows):
        return
    for n in notes:
        note(n)
    if doc["pose"]:
        # one frame has no slope: nothing to segment, and that is not an error
        click.echo(f"{doc['file']}: a pose (1 frame, {len(doc['channels'])} channels): "
                   "no channel has segments")
        return
    click.echo(f"{doc['file']}: {doc['n_frames']} frames at {doc['fps']:g} fps "
               f"(first analysed frame {doc['first_frame']})")
    a = doc.get("angles") or {}
    if a.get("relative_channels"):
        # one representation per joint, as ingest stores it (docs/store.md)
        click.echo(f"  {len(a['relative_channels'])} channels of {len(a['converted_joints'])} joints near "
                   "gimbal lock are in angles relative to the motion's mean posture (reference-relative)")
    echo_table(rows)
