"""Motion file formats: one module per format with the verbs ``load`` and ``save``.

``load(path, **opts)`` and ``save(motion, path)`` here dispatch on the file
extension (:data:`SUPPORTED_EXTENSIONS`); ``leading_tpose_frames`` is the rule behind
``--skip-frames auto``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from analysis import MotionLibError
from retarget import Motion

from . import asfamc, bvh, c3d, opensim, table
from ._common import TPOSE_MIN_JUMP_DEG, TPOSE_MIN_ZERO_FRACTION, apply_skip, leading_tpose_frames

#: extension -> (reader module, can write)
_FORMATS = {
    ".bvh": (bvh, True),
    ".amc": (asfamc, False),
    ".asf": (asfamc, False),
    ".mot": (opensim, True),
    ".sto": (opensim, True),
    ".csv": (table, True),
    ".parquet": (table, True),
    ".c3d": (c3d, False),
    ".trc": (c3d, False),
}

#: Extensions :func:`load` accepts (``.c3d``/``.trc`` are recognised and refused with
#: an explanation: marker trajectories need inverse kinematics first).
SUPPORTED_EXTENSIONS = tuple(_FORMATS)
#: Extensions :func:`save` writes.
WRITABLE_EXTENSIONS = tuple(ext for ext, (_, w) in _FORMATS.items() if w)


def _module(path: str | Path, verb: str, allowed: tuple[str, ...]) -> Any:
    ext = Path(path).suffix.lower()
    if ext not in allowed:
        what = "extension" if ext else "file without an extension"
        raise MotionLibError(f"{path}: cannot {verb} {what} {ext!r}; supported: {', '.join(allowed)}")
    return _FORMATS[ext][0]


def load(path: str | Path, **opts: Any) -> Motion:
    """Read a motion file, choosing the reader by extension.

    Parameters
    ----------
    path : str or Path
        ``.bvh``, ``.amc`` (with its ``.asf``), ``.asf`` (rest pose, 1 frame),
        ``.mot``/``.sto``, ``.csv``/``.parquet``; ``.c3d``/``.trc`` raise a
        :class:`ParseError` explaining that markers need inverse kinematics.
    **opts
        Passed to the format's ``load`` (``fps``, ``asf_path``, ...); ``skip_frames``
        (int or ``"auto"``) works for every format.

    Returns
    -------
    Motion
    """
    module = _module(path, "read", SUPPORTED_EXTENSIONS)
    skip = opts.pop("skip_frames", 0)
    if module is asfamc and Path(path).suffix.lower() == ".asf":
        motion = asfamc.load_rest_pose(path, **opts)
    else:
        motion = module.load(path, **opts)
    return apply_skip(motion, skip)


def save(motion: Motion, path: str | Path, **opts: Any) -> None:
    """Write ``motion``, choosing the writer by extension (:data:`WRITABLE_EXTENSIONS`)."""
    _module(path, "write", WRITABLE_EXTENSIONS).save(motion, path, **opts)


__all__ = [
    "SUPPORTED_EXTENSIONS", "TPOSE_MIN_JUMP_DEG", "TPOSE_MIN_ZERO_FRACTION", "WRITABLE_EXTENSIONS",
    "asfamc", "bvh", "c3d", "leading_tpose_frames", "load", "opensim", "save", "table",
]
