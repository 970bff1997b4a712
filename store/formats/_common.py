"""Helpers shared by the format modules: reading text, table channels, the T-pose rule."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from analysis import MotionLibError, ParseError
from retarget import BVH_CHANNELS, POSITION, ROTATION, Channel, Motion

#: Column names that hold translations (metres in OpenSim): ``pelvis_tx``, ``box_transX``.
_TRANSLATION_NAME = re.compile(r"(?:_t([xyz])|_?trans(?:lation)?_?([xyz]))$", re.IGNORECASE)

#: The T-pose rule (see :func:`leading_tpose_frames`).
TPOSE_MIN_ZERO_FRACTION = 0.5
TPOSE_MIN_JUMP_DEG = 45.0


def read_bytes(path: str | Path) -> bytes:
    """Read a whole file, turning a missing/unreadable file into :class:`ParseError`."""
    try:
        return Path(path).read_bytes()
    except OSError as e:
        raise ParseError(str(path), None, f"cannot read file: {e.strerror or e}") from e


def decode_utf8(raw: bytes, path: str | Path) -> str:
    """Decode ``raw`` as UTF-8 (a BOM is dropped); bad bytes → ParseError naming the line."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        column = e.start - (raw.rfind(b"\n", 0, e.start) + 1) + 1
        raise ParseError(str(path), line, f"not UTF-8 text: byte 0x{raw[e.start]:02x} at column {column} "
                         "(motion files are plain ASCII/UTF-8 text)") from e
    return text.removeprefix("\ufeff")


def is_float(text: str) -> bool:
    """Whether Python reads ``text`` as a float (error paths: find the bad cell)."""
    try:
        float(text)
    except ValueError:
        return False
    return True


def table_channel(name: str) -> Channel:
    """The :class:`Channel` for a table column name.

    ``"Joint.Xrotation"`` style names keep their joint, kind and axis; OpenSim
    translation coordinates (``pelvis_tx``, ``box_transX``) are positions along that
    axis; any other name is a free rotation channel (degrees) whose joint is the name.
    """
    joint, dot, keyword = name.rpartition(".")
    if dot and joint and keyword in BVH_CHANNELS:
        return Channel.from_bvh(joint, keyword)
    m = _TRANSLATION_NAME.search(name)
    if m and m.start() > 0:
        axis = (m.group(1) or m.group(2)).upper()
        return Channel(name=name, joint=name[: m.start()], kind=POSITION, axis=axis)
    return Channel(name=name, joint=name, kind=ROTATION, axis="")


def check_times(times: np.ndarray, path: str, first_line: int | None) -> None:
    """Times must be finite and strictly increasing; name the first offending row."""
    bad = ~np.isfinite(times)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ParseError(path, None if first_line is None else first_line + i, f"time {times[i]!r} is not finite")
    steps = np.diff(times)
    if (steps <= 0).any():
        i = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ParseError(path, None if first_line is None else first_line + i,
                         f"times must increase strictly: row {i + 1} has time {times[i]!r} after {times[i - 1]!r}")


def fps_from_times(times: np.ndarray) -> float:
    """Nominal rate of a table: 1 / median step (1.0 for a single row)."""
    if times.size < 2:
        return 1.0
    # 9 significant digits: a 0.01 s step read from text gives 100.0, not 99.99999999999991
    return float(f"{1.0 / np.median(np.diff(times)):.9g}")


def leading_tpose_frames(motion: Motion) -> int:
    """Number of converter T-pose frames at the start of ``motion`` (0 or 1).

    Hahne's CMU BVH conversion prepends one synthetic T-pose frame: every rotation is
    an integer number of degrees, most are exactly 0, and the pose jumps to the
    captured frame 2.  The rule: frame 1 has only integer-valued rotation channels,
    at least ``TPOSE_MIN_ZERO_FRACTION`` of them are 0, and some rotation channel
    changes by more than ``TPOSE_MIN_JUMP_DEG`` degrees between frames 1 and 2
    (on the 31 BVH files here the T-pose jump is >= 71 degrees, while captured
    frames 2->3 move <= 23 degrees).  Synthetic test
    files whose first frame is also integer-valued (fairmotion's triangle wave) fail
    the jump test.

    Parameters
    ----------
    motion : Motion

    Returns
    -------
    int
        1 when the first frame is such a T-pose, else 0 (also for 1-frame motions and
        motions without rotation channels).
    """
    rot = np.array([c.kind == ROTATION for c in motion.channels], dtype=bool)
    if motion.n_frames < 2 or not rot.any():
        return 0
    first = motion.values[0, rot]
    second = motion.values[1, rot]
    integer = bool(np.all(np.abs(first - np.round(first)) < 1e-9))
    zeros = float(np.mean(first == 0.0))
    jump = float(np.max(np.abs(second - first)))
    return int(integer and zeros >= TPOSE_MIN_ZERO_FRACTION and jump > TPOSE_MIN_JUMP_DEG)


def apply_skip(motion: Motion, skip_frames: int | str) -> Motion:
    """Drop leading frames: an int, or ``"auto"`` for :func:`leading_tpose_frames`."""
    if isinstance(skip_frames, str):
        if skip_frames != "auto":
            raise MotionLibError(f"skip_frames must be an integer or 'auto', got {skip_frames!r}")
        skip_frames = leading_tpose_frames(motion)
    n = int(skip_frames)
    if n < 0:
        raise MotionLibError(f"skip_frames must be >= 0, got {n}")
    return motion.drop_frames(n)
