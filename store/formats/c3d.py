"""Marker files (C3D, OpenSim TRC): recognised, read, and refused as motions.

C3D and TRC files hold 3-D marker trajectories, not joint angles: turning them into
a :class:`retarget.Motion` needs a marker set, a scaled model and inverse
kinematics (e.g. OpenSim's IK tool, whose ``.mot`` output :mod:`store.formats.opensim`
reads).  :func:`load` therefore reads the file (C3D with ezc3d, which handles
integer, float and DEC-float files) and raises one :class:`ParseError` that says so,
naming the marker count, rate and frame count.  :func:`read_markers` gives the raw
trajectories to callers that want them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis import ParseError
from retarget import Motion

from ._common import decode_utf8, read_bytes

__all__ = ["MarkerData", "load", "read_markers"]


@dataclass(frozen=True, eq=False)
class MarkerData:
    """Marker trajectories of a C3D/TRC file.

    Attributes
    ----------
    labels : tuple of str
    rate : float
        Frames per second (may be non-integer, e.g. 69.99).
    units : str
        Length unit of ``positions`` as the file states it (``"m"``, ``"mm"``).
    positions : ndarray, shape (n_frames, n_markers, 3)
        NaN where a marker is occluded.
    """

    labels: tuple[str, ...]
    rate: float
    units: str
    positions: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])


def _read_c3d(path: str) -> MarkerData:
    import ezc3d

    try:
        c = ezc3d.c3d(path)
    except (OSError, RuntimeError, ValueError) as e:
        raise ParseError(path, None, f"not a readable C3D file ({e})") from e
    point = c["parameters"]["POINT"]
    labels = tuple(str(s).strip() for s in point["LABELS"]["value"]) if "LABELS" in point else ()
    rate = float(np.asarray(point["RATE"]["value"]).ravel()[0]) if "RATE" in point else \
        float(c["header"]["points"]["frame_rate"])
    units = str(point["UNITS"]["value"][0]).strip() if "UNITS" in point and point["UNITS"]["value"] else ""
    raw = np.asarray(c["data"]["points"], dtype=np.float64)  # (4, n_markers, n_frames), homogeneous
    positions = np.transpose(raw[:3], (2, 1, 0)).copy()
    residuals = c["data"]["meta_points"]["residuals"] if "meta_points" in c["data"] else None
    if residuals is not None:
        occluded = np.transpose(np.asarray(residuals), (2, 1, 0))[..., 0] < 0
        positions[occluded] = np.nan
    return MarkerData(labels[: positions.shape[1]], rate, units, positions)


def _read_trc(path: str) -> MarkerData:
    text = decode_utf8(read_bytes(path), path)
    lines = text.split("\n")
    if len(lines) < 6:
        raise ParseError(path, len(lines), "a TRC file needs 5 header lines before its data")
    sep = "\t" if "\t" in lines[1] else ","
    keys = [k.strip() for k in lines[1].split(sep)]
    vals = [v.strip() for v in lines[2].split(sep)]
    head = dict(zip(keys, vals))
    try:
        rate = float(head["DataRate"])
        n_markers = int(head["NumMarkers"])
    except (KeyError, ValueError):
        raise ParseError(path, 3, "expected DataRate and NumMarkers in the TRC header (lines 2-3)") from None
    labels = tuple(t.strip() for t in lines[3].split(sep)[2:] if t.strip())
    rows = []
    for number, line in enumerate(lines[5:], start=6):
        cells = [c.strip() for c in line.split(sep)]
        if not any(cells):
            continue
        needed = 2 + 3 * n_markers
        try:
            rows.append([float(c) if c else np.nan for c in cells[2:needed]])
        except ValueError:
            raise ParseError(path, number, "expected numbers in the TRC marker data") from None
        if len(rows[-1]) != 3 * n_markers:
            raise ParseError(path, number, f"expected {needed} columns (frame, time, 3 x {n_markers} markers), "
                             f"found {len(cells)}")
    positions = np.asarray(rows, dtype=np.float64).reshape(len(rows), n_markers, 3)
    return MarkerData(labels[:n_markers], rate, head.get("Units", ""), positions)


def read_markers(path: str | Path) -> MarkerData:
    """Read the marker trajectories of a ``.c3d`` or ``.trc`` file."""
    p = str(path)
    if not Path(p).exists():
        raise ParseError(p, None, "file does not exist")
    return _read_trc(p) if Path(p).suffix.lower() == ".trc" else _read_c3d(p)


def load(path: str | Path, **_opts: object) -> Motion:
    """Refuse a marker file as a motion, explaining why (always raises).

    Raises
    ------
    ParseError
        Naming the marker count, rate and frames, and that joint angles need inverse
        kinematics first.
    """
    m = read_markers(path)
    kind = "TRC" if Path(path).suffix.lower() == ".trc" else "C3D"
    raise ParseError(str(path), None,
                     f"{kind} files hold marker trajectories only ({len(m.labels)} markers at "
                     f"{m.rate:g} Hz, {m.n_frames} frames, units {m.units or '?'}), not joint angles; "
                     "run inverse kinematics (e.g. OpenSim IK → .mot) and load its output instead")
