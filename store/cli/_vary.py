"""``motionlib vary ID|FILE``: GMP variants of a motion, verified by SMSR, written as BVH.

A thin client of :meth:`store.Library.vary` (a library ID) and
:func:`store.simulate.vary_file` (a file).
"""

from __future__ import annotations

from pathlib import Path

import click

from analysis import MotionLibError

from ._common import (
    echo_table,
    emit,
    lib_option,
    main,
    note,
    open_library,
    output_options,
    require_library,
)


@main.command("vary")
@click.argument("ref", metavar="ID|FILE")
@click.option("--duration-scale", type=float, default=1.0, show_default=True,
              help="Overall duration factor (boundary times scale; same frame rate).")
@click.option("--amplitude-scale", type=float, default=1.0, show_default=True,
              help="Overall magnitude factor of the rotation channels (about their start).")
@click.option("--jitter-time", type=float, default=0.0, show_default=True,
              help="Random shift of interior boundary times, up to this many seconds.")
@click.option("--jitter-angle", type=float, default=0.0, show_default=True,
              help="Random shift of boundary angles, up to this many degrees.")
@click.option("--n", "n", type=int, default=1, show_default=True, help="Number of variants.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option("-o", "--out", "out_dir", required=True,
              type=click.Path(file_okay=False, path_type=Path), help="Output directory.")
@click.option("--channels", "channels", multiple=True, metavar="GLOB",
              help="Vary only these rotation channels/joints (repeatable, e.g. 'Right*').")
@click.option("--skip-frames", default="auto", show_default=True,
              help="Leading frames of a file to drop: a number, or 'auto' (converter T-pose).")
@click.option("--add", "add", is_flag=True,
              help="Also store the written variants in the library (ID only), as variants "
                   "of their source.")
@output_options
@lib_option
def vary_cmd(ref: str, duration_scale: float, amplitude_scale: float, jitter_time: float,
             jitter_angle: float, n: int, seed: int, out_dir: Path, channels: tuple[str, ...],
             skip_frames: str, add: bool, fmt: str, lib: Path) -> None:
    """Write GMP variants of a motion: same structure, new duration/magnitude/jitter.

    Boundary points move (docs/analysis.md) and every variant is re-analysed by SMSR; a
    variant whose strings differ from the original's on any channel is not written.

    Example: motionlib vary 02_06.bvh --jitter-angle 1 --n 5 -o variants/
    """
    options = {"duration_scale": duration_scale, "amplitude_scale": amplitude_scale,
               "jitter_time": jitter_time, "jitter_angle": jitter_angle, "n": n, "seed": seed,
               "channels": channels, "out_dir": out_dir}
    if Path(ref).is_file():
        from ..simulate import vary_file

        if add:
            raise MotionLibError("--add stores variants in a library: give a library ID, not a file")
        variation = vary_file(ref, skip_frames=skip_frames, **options)
    else:
        require_library(ref, lib)
        with open_library(lib, read_only=not add) as library:
            variation = library.vary(ref, store=add, **options)
    doc = variation.as_dict()
    rows = doc["variants"]
    if emit(fmt, doc, rows):
        return
    for msg in variation.notes:
        note(msg)
    echo_table([{"variant": r["index"], "ok": "yes" if r["ok"] else "no",
                 "frames": r["n_frames"] if r["n_frames"] is not None else "-",
                 "file": r["file"] or "-", "reason": r["reason"]} for r in rows])
    written = variation.written
    click.echo(f"{written} of {n} variant(s) written to {out_dir}; "
               f"{n - written} broke the structure and were not written")
    if not written and duration_scale != 1.0:
        # SMSR's thresholds are absolute (eps_time in s, eps_slope in deg/s): stretching the
        # motion moves some channels' landmark gaps across them (docs/analysis.md)
        note("note: a new duration stretches every channel, and SMSR's thresholds are absolute "
             "in time, so channels with features near eps_time or eps_slope change their "
             "strings (on CMU data 36-39 % of channels at x0.9 / x1.1); amplitude and jitter "
             "variants keep them")
    if add and written:
        click.echo(f"stored {written} variant(s) in {lib} as variants of {variation.source.rsplit(':', 1)[-1]}")
