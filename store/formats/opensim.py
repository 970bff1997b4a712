"""OpenSim joint-angle tables: ``.mot`` and ``.sto``.

Layout: a header (a name line, ``key=value`` lines such as ``nRows``,
``nColumns``, ``inDegrees``, free text) ending at a line ``endheader``; then a
line of column labels starting with ``time``; then one row per frame.  Columns are
tab-separated in OpenSim's own output, but files passed through a spreadsheet use
commas (``opensim/inverse_kin.mot`` here does, with empty trailing cells on every
header line), so the separator is taken from the label line.

Coordinates are generalized coordinates of an OpenSim model: there is no skeleton
in the file, so ``Motion.skeleton`` is None.  Translational coordinates (names
ending ``_tx/_ty/_tz`` or ``transX/Y/Z``) become ``position`` channels in metres
(``unit_m = 1``); all others are rotations, converted to degrees when
``inDegrees=no``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from analysis import MotionLibError, ParseError
from retarget import POSITION, ROTATION, Motion

from ._common import (
    apply_skip,
    check_times,
    decode_utf8,
    fps_from_times,
    is_float,
    read_bytes,
    table_channel,
)

__all__ = ["load", "save"]


def _split(line: str, sep: str | None) -> list[str]:
    return [c.strip() for c in (line.split(sep) if sep else line.split())]


def load(path: str | Path, *, skip_frames: int | str = 0, in_degrees: bool | None = None) -> Motion:
    """Read an OpenSim ``.mot``/``.sto`` table.

    Parameters
    ----------
    path : str or Path
    skip_frames : int or "auto"
    in_degrees : bool, optional
        Overrides the header's ``inDegrees`` (files without it are taken as degrees
        unless this says otherwise).

    Returns
    -------
    Motion
        No skeleton; ``times`` re-based to 0 (``meta["time_start"]`` keeps the first
        time), ``fps`` = 1 / median time step, rotations in degrees, translations in
        metres (``unit_m = 1.0``).
    """
    p = str(path)
    lines = decode_utf8(read_bytes(p), p).split("\n")
    header: dict[str, str] = {}
    end = next((i for i, line in enumerate(lines) if line.split(",")[0].strip().lower() == "endheader"), None)
    if end is None:
        raise ParseError(p, len(lines), "no 'endheader' line: not an OpenSim .mot/.sto file")
    for line in lines[:end]:
        cell = line.split(",")[0].split("\t")[0].strip()
        key, eq, value = cell.partition("=")
        if eq:
            header[key.strip()] = value.strip()
    label_index = next((i for i in range(end + 1, len(lines)) if lines[i].strip()), None)
    if label_index is None:
        raise ParseError(p, end + 1, "no column labels after 'endheader'")
    label_line = lines[label_index].rstrip("\r")
    sep = "\t" if "\t" in label_line else "," if "," in label_line else None
    labels = _split(label_line, sep)
    while labels and not labels[-1]:
        labels.pop()
    if not labels or labels[0].lower() != "time":
        raise ParseError(p, label_index + 1, f"expected the first column label to be 'time', found "
                         f"'{labels[0] if labels else ''}'")
    if len(set(labels)) != len(labels):
        dup = next(x for x in labels if labels.count(x) > 1)
        raise ParseError(p, label_index + 1, f"column '{dup}' appears twice")
    n_cols = len(labels)
    rows: list[list[float]] = []
    first_row_line = label_index + 2
    for number in range(label_index + 1, len(lines)):
        cells = _split(lines[number].rstrip("\r"), sep)
        while len(cells) > n_cols and not cells[-1]:
            cells.pop()
        if not any(cells):
            continue
        if len(cells) != n_cols:
            raise ParseError(p, number + 1, f"expected {n_cols} columns ({', '.join(labels[:3])}, ...), "
                             f"found {len(cells)}")
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            bad = next(i for i, c in enumerate(cells) if not is_float(c))
            raise ParseError(p, number + 1, f"column '{labels[bad]}': expected a number, "
                             f"found '{cells[bad]}'") from None
    if not rows:
        raise ParseError(p, label_index + 1, "no data rows after the column labels")
    data = np.asarray(rows, dtype=np.float64)
    times = data[:, 0]
    check_times(times, p, first_row_line)
    channels = tuple(table_channel(name) for name in labels[1:])
    values = data[:, 1:]
    if in_degrees is None:
        flag = header.get("inDegrees", "yes").strip().lower()
        if flag not in ("yes", "no", "true", "false"):
            raise ParseError(p, None, f"inDegrees must be yes or no, found '{flag}'")
        in_degrees = flag in ("yes", "true")
    if not in_degrees:
        rot = np.array([c.kind == ROTATION for c in channels], dtype=bool)
        values[:, rot] = np.degrees(values[:, rot])
    motion = Motion(
        name=Path(p).stem, channels=channels, values=values, times=times - times[0],
        fps=fps_from_times(times), skeleton=None, source=p, format="mot", unit_m=1.0,
        meta={"header": header, "time_start": float(times[0]), "in_degrees_file": bool(in_degrees),
              "separator": sep or "whitespace",
              # excerpts of longer recordings keep the original nRows (inverse_kin.mot: 250 vs 88)
              "rows_declared": int(header["nRows"]) if header.get("nRows", "").isdigit() else None},
    )
    return apply_skip(motion, skip_frames)


def save(motion: Motion, path: str | Path, precision: int = 12) -> None:
    """Write ``motion`` as a tab-separated OpenSim table (``inDegrees=yes``, ``precision``
    significant digits).

    Translations are written as they are: OpenSim expects metres, so a motion whose
    ``unit_m`` is known and not 1 is scaled to metres first.
    """
    values = motion.values.copy()
    if motion.unit_m is not None and not math.isclose(motion.unit_m, 1.0):
        pos = np.array([c.kind == POSITION for c in motion.channels], dtype=bool)
        values[:, pos] *= motion.unit_m
    for c in motion.channels:
        if "\t" in c.name or not c.name.strip():
            raise MotionLibError(f"{path}: channel name {c.name!r} cannot be an OpenSim column")
    start = float(motion.meta.get("time_start", 0.0)) if motion.format == "mot" else 0.0
    table = np.column_stack([motion.times + start, values])
    lines = [motion.name, "version=1", f"nRows={motion.n_frames}", f"nColumns={table.shape[1]}",
             "inDegrees=yes", "endheader", "\t".join(["time", *motion.channel_names])]
    fmt = "\t".join([f"%.{precision}g"] * table.shape[1])
    lines += [fmt % tuple(r) for r in table.tolist()]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
