"""Angle tables: CSV and Parquet, one column per channel plus ``time`` (or ``frame``).

Column names of the form ``Joint.Xrotation`` keep their joint, kind and axis (a
skeleton motion saved here loads back with the same channel names, without the
skeleton); OpenSim-style translation names (``pelvis_tx``) are positions; any other
name is a free rotation channel in degrees.  Parquet files written by :func:`save`
also carry a ``motionlib`` schema-metadata entry (name, fps, units, every channel's
joint/kind/axis) so they load back exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq

from analysis import MotionLibError, ParseError
from retarget import Channel, Motion

from ._common import apply_skip, check_times, fps_from_times, table_channel

__all__ = ["load", "save"]

_META_KEY = b"motionlib"


def _read(path: str) -> tuple[pa.Table, dict, int | None]:
    """The table, its motionlib metadata, and the file line of data row 0 (CSV)."""
    if Path(path).suffix.lower() == ".parquet":
        try:
            table = pq.read_table(path)
        except (OSError, pa.ArrowException) as e:
            raise ParseError(path, None, f"not a readable Parquet file ({e})") from e
        raw = (table.schema.metadata or {}).get(_META_KEY)
        meta = json.loads(raw) if raw else {}
        return table, meta, None
    try:
        table = pcsv.read_csv(path, convert_options=pcsv.ConvertOptions(strings_can_be_null=True))
        whole = {f.name: pa.float64() for f in table.schema if pa.types.is_integer(f.type)}
        if whole:
            # A column of whole numbers is inferred as int64, which reads "-0" as 0: such
            # columns are read again as doubles, so an exported "-0.0000" comes back as -0.0
            table = pcsv.read_csv(path, convert_options=pcsv.ConvertOptions(
                strings_can_be_null=True, column_types=whole))
    except FileNotFoundError as e:
        raise ParseError(path, None, "file does not exist") from e
    except pa.ArrowInvalid as e:
        # pyarrow names the row ("Row #12") in CSV errors; the message is kept whole
        raise ParseError(path, None, f"not a well-formed CSV table: {e}") from e
    return table, {}, 2


def load(path: str | Path, *, fps: float | None = None, time_column: str | None = None,
         skip_frames: int | str = 0) -> Motion:
    """Read a CSV or Parquet angle table.

    Parameters
    ----------
    path : str or Path
    fps : float, optional
        Needed when the table has a ``frame`` column instead of ``time``
        (``time = (frame - frame[0]) / fps``); with a ``time`` column it overrides
        the nominal rate (otherwise 1 / median step).
    time_column : str, optional
        Name of the time column (default ``time``, else ``frame``).
    skip_frames : int or "auto"

    Returns
    -------
    Motion
        ``skeleton=None``; channels from the column names (see the module doc).
    """
    p = str(path)
    table, meta, first_line = _read(p)
    names = table.column_names
    lower = {n.lower(): n for n in names}
    if time_column is not None and time_column not in names:
        raise ParseError(p, 1 if first_line else None, f"no column '{time_column}' (columns: {', '.join(names[:8])})")
    tcol = time_column or lower.get("time") or lower.get("frame")
    if tcol is None:
        raise ParseError(p, 1 if first_line else None, "an angle table needs a 'time' column (seconds) or a "
                         f"'frame' column plus fps=; columns are: {', '.join(names[:8])}"
                         f"{', ...' if len(names) > 8 else ''}")
    if table.num_rows == 0:
        raise ParseError(p, first_line, "the table has no rows")
    columns = []
    for name in names:
        col = table.column(name)
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
            raise ParseError(p, 1 if first_line else None, f"column '{name}' is {col.type}, not numeric")
        if col.null_count:
            row = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
            raise ParseError(p, None if first_line is None else first_line + row,
                             f"column '{name}' has an empty value in data row {row + 1}")
        columns.append(col.to_numpy().astype(np.float64))
    data = dict(zip(names, columns))
    raw_t = data.pop(tcol)
    if tcol.lower() == "frame":
        rate = fps or meta.get("fps")
        if rate is None:
            raise ParseError(p, 1 if first_line else None, f"column '{tcol}' counts frames: pass fps= to give "
                             "their rate")
        times = (raw_t - raw_t[0]) / float(rate)
    else:
        times = raw_t
    check_times(times, p, first_line)
    if not data:
        raise ParseError(p, 1 if first_line else None, "the table has no channel columns besides time")
    stored = meta.get("channels", {})
    channels = tuple(Channel(n, *stored[n]) if n in stored else table_channel(n) for n in data)
    values = np.column_stack(list(data.values()))
    bad = ~np.isfinite(values)
    if bad.any():
        r, c = (int(x[0]) for x in np.nonzero(bad))
        raise ParseError(p, None if first_line is None else first_line + r,
                         f"column '{channels[c].name}' has a non-finite value in data row {r + 1}")
    nominal = float(fps or meta.get("fps") or fps_from_times(times))
    fmt = "parquet" if Path(p).suffix.lower() == ".parquet" else "csv"
    motion = Motion(
        name=meta.get("name", Path(p).stem), channels=channels, values=values, times=times - times[0],
        fps=nominal, skeleton=None, source=p, format=fmt, first_frame=int(meta.get("first_frame", 0)),
        unit_m=meta.get("unit_m"), up_axis=meta.get("up_axis"),
        meta={"time_start": float(times[0]), "source_format": meta.get("format")},
    )
    return apply_skip(motion, skip_frames)


def save(motion: Motion, path: str | Path) -> None:
    """Write ``motion`` as a CSV or Parquet table (``time`` + one column per channel).

    Parquet keeps every channel's joint/kind/axis, fps, units and name in schema
    metadata; CSV keeps what the column names say.
    """
    p = Path(path)
    if "time" in motion.channel_names:
        raise MotionLibError(f"{p}: a channel is called 'time', which would clash with the time column")
    arrays = [pa.array(motion.times)] + [pa.array(motion.values[:, i]) for i in range(motion.n_channels)]
    table = pa.Table.from_arrays(arrays, names=["time", *motion.channel_names])
    if p.suffix.lower() == ".parquet":
        meta = {"name": motion.name, "fps": motion.fps, "format": motion.format,
                "first_frame": motion.first_frame, "unit_m": motion.unit_m, "up_axis": motion.up_axis,
                "channels": {c.name: [c.joint, c.kind, c.axis] for c in motion.channels}}
        table = table.replace_schema_metadata({_META_KEY: json.dumps(meta).encode()})
        pq.write_table(table, p)
    else:
        pcsv.write_csv(table, p)
