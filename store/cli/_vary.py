"""``motionlib vary ID|FILE``: GMP variants of a motion, verified by SMSR, written as BVH.

The numerical work is :func:`analysis.vary`; this module only loads the motion (a file,
or a library motion by ID), picks the channels to vary, turns the accepted variants
into :class:`retarget.Motion` objects and writes them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from analysis import MotionLibError, SMSRParams

from ._common import echo_table, emit, lib_option, main, note, open_library, output_options


def _load(ref: str, lib: Path, skip_frames: str,
          ) -> tuple[Any, SMSRParams, float, str, int | None, list[str]]:
    """The motion, SMSR parameters, position threshold (m), origin, library id, notes."""
    from ..simulate import load_source

    src = load_source(ref, lib, skip_frames=skip_frames, require_skeleton=False)
    return (src.motion, src.params, src.eps_dx_position_m, src.origin, src.motion_id,
            list(src.notes))


def vary_motion(motion: Any, params: SMSRParams, eps_dx_position_m: float, *, duration_scale: float,
                amplitude_scale: float, jitter_time: float, jitter_angle: float, n: int,
                seed: int, patterns: tuple[str, ...] = (),
                decimals: int | None = None,
                ) -> tuple[list[tuple[Any, bool, str]], dict[str, str]]:
    """GMP variants of a :class:`retarget.Motion` as ``(Motion or None, ok, reason)``,
    and the source's strings (channel name -> string).

    Rotation channels (of every joint, the root's included) are scaled in amplitude and
    jittered; translation channels are only stretched in time with the duration, so the
    root keeps its recorded path (a larger amplitude would make the feet slide).
    ``patterns`` (shell globs on channel or joint names) restricts the varied rotation
    channels; the others then stay as recorded (apart from the duration).
    """
    from fnmatch import fnmatchcase

    from analysis import GMPParams, structures_from_motion, vary
    from retarget import ROTATION

    from ..ingest import channel_eps_dx

    if motion.n_frames < 2:
        raise MotionLibError(f"{motion.source or motion.name}: need at least 2 frames to vary")
    eps = channel_eps_dx(motion, params, eps_dx_position_m)
    structure = structures_from_motion(motion.values, motion.times,
                                       names=list(motion.channel_names), params=params, eps_dx=eps)
    rotations = [c.name for c in motion.channels if c.kind == ROTATION]
    if patterns:
        rotations = [c.name for c in motion.channels if c.kind == ROTATION and any(
            fnmatchcase(c.name, p) or fnmatchcase(c.joint, p) for p in patterns)]
        if not rotations:
            raise MotionLibError(f"--channels {' '.join(patterns)} matches no rotation channel of "
                                 f"{motion.name} (e.g. {motion.channels[-1].name})")
    gmp = GMPParams(duration_scale=duration_scale, amplitude_scale=amplitude_scale,
                    jitter_time=jitter_time, jitter_angle=jitter_angle, n=n, seed=seed,
                    channels=rotations, decimals=decimals)
    results = vary(motion.values, motion.times, structure, gmp, params=params)
    out = []
    for i, v in enumerate(results):
        if v.values is None:
            out.append((None, False, v.reason))
            continue
        meta = dict(motion.meta)
        meta["gmp_variant"] = {"of": motion.name, "index": i + 1, "seed": seed,
                               "duration_scale": duration_scale, "amplitude_scale": amplitude_scale,
                               "jitter_time": jitter_time, "jitter_angle": jitter_angle}
        variant = motion.with_values(v.values, times=v.times, name=f"{motion.name}_v{i + 1:03d}",
                                     first_frame=0, source=None, meta=meta)
        out.append((variant, v.ok, v.reason))
    return out, structure.strings()


def _save(motion: Any, out_dir: Path, source_suffix: str) -> Path:
    from ..formats import WRITABLE_EXTENSIONS, bvh, save

    out_dir.mkdir(parents=True, exist_ok=True)
    if motion.skeleton is not None:
        path = out_dir / f"{motion.name}.bvh"
        bvh.save(motion, path)
    else:  # no skeleton, no BVH: keep the source's table format
        ext = source_suffix if source_suffix in WRITABLE_EXTENSIONS else ".csv"
        path = out_dir / f"{motion.name}{ext}"
        save(motion, path)
    return path


def _changed_when_written(path: Path, motion: Any, params: SMSRParams, eps_dx_position_m: float,
                           expected: dict[str, str]) -> list[str]:
    """Channels whose string changed in the file as written (numbers printed with finite
    precision), read back with the project's reader; empty when all are equal."""
    from analysis import structures_from_motion

    from ..formats import load
    from ..ingest import channel_eps_dx

    back = load(path)
    back = back.with_values(back.values, unit_m=motion.unit_m)
    got = structures_from_motion(back.values, back.times, names=list(back.channel_names),
                                 params=params, eps_dx=channel_eps_dx(back, params, eps_dx_position_m))
    return [ch.name for ch in got if expected.get(ch.name) != ch.string]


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
@click.option("--channels", "patterns", multiple=True, metavar="GLOB",
              help="Vary only these rotation channels/joints (repeatable, e.g. 'Right*').")
@click.option("--skip-frames", default="auto", show_default=True,
              help="Leading frames of a file to drop: a number, or 'auto' (converter T-pose).")
@click.option("--add", "add", is_flag=True,
              help="Also store the written variants in the library (ID only), as variants "
                   "of their source.")
@output_options
@lib_option
def vary_cmd(ref: str, duration_scale: float, amplitude_scale: float, jitter_time: float,
             jitter_angle: float, n: int, seed: int, out_dir: Path, patterns: tuple[str, ...],
             skip_frames: str, add: bool, fmt: str, lib: Path) -> None:
    """Write GMP variants of a motion: same structure, new duration/magnitude/jitter.

    Boundary points move (docs/analysis.md) and every variant is re-analysed by SMSR; a
    variant whose strings differ from the original's on any channel is not written.

    Example: motionlib vary 02_06.bvh --jitter-angle 1 --n 5 -o variants/
    """
    motion, params, pos_m, origin, motion_id, notes = _load(ref, lib, skip_frames)
    if add and motion_id is None:
        raise MotionLibError("--add stores variants in a library: give a library ID, not a file")
    # BVH stores 6 decimals (store.formats.bvh.save): verify what will be written.
    results, expected = vary_motion(motion, params, pos_m, duration_scale=duration_scale,
                          amplitude_scale=amplitude_scale, jitter_time=jitter_time,
                          jitter_angle=jitter_angle, n=n, seed=seed, patterns=patterns,
                          decimals=6 if motion.skeleton is not None else None)
    suffix = Path(motion.source).suffix.lower() if motion.source else ""
    rows = []
    for i, (variant, ok, reason) in enumerate(results):
        path = _save(variant, out_dir, suffix) if ok else None
        if path is not None:
            changed = _changed_when_written(path, motion, params, pos_m, expected)
            if changed:  # the file's precision changed a string: do not leave it behind
                path.unlink()
                path, ok = None, False
                reason = (f"{len(changed)} channel(s) changed structure when written to "
                          f"{suffix or 'the file'}: {', '.join(changed[:3])}")
                results[i] = (variant, ok, reason)
        rows.append({"index": i + 1, "ok": ok, "file": str(path) if path else None,
                     "n_frames": variant.n_frames if variant is not None else None,
                     "duration_s": round(variant.duration, 6) if variant is not None else None,
                     "reason": reason})
    written = sum(r["ok"] for r in rows)
    gmp = {"duration_scale": duration_scale, "amplitude_scale": amplitude_scale,
           "jitter_time": jitter_time, "jitter_angle": jitter_angle, "seed": seed,
           "channels": list(patterns) or ["all rotation channels"]}
    if add and written:
        with open_library(lib) as library:
            for row, (variant, ok, _) in zip(rows, results):
                if ok:
                    row["variant"] = library.ref(library.add_variant(
                        motion_id, variant, "gmp", None, dict(gmp, index=row["index"]),
                        {"strings_equal": True, "file": row["file"]}))
    doc = {"source": origin, "source_motion": None if motion_id is None else
           {"id": motion_id, "name": motion.name}, "n": n, "written": written, "broken": n - written,
           "out_dir": str(out_dir), "params": params.as_dict(),
           "gmp": gmp,
           "notes": notes, "variants": rows}
    if emit(fmt, doc, rows):
        return
    for msg in notes:
        note(msg)
    echo_table([{"variant": r["index"], "ok": "yes" if r["ok"] else "no",
                 "frames": r["n_frames"] if r["n_frames"] is not None else "-",
                 "file": r["file"] or "-", "reason": r["reason"]} for r in rows])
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
        click.echo(f"stored {written} variant(s) in {lib} as variants of {origin.rsplit(':', 1)[-1]}")
