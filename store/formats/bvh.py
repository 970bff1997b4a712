"""Biovision Hierarchy (BVH): reader and writer.

The HIERARCHY part is small and parsed token by token (so a brace on the same line
as its ``JOINT`` and any mix of tabs and spaces are fine).  A joint's name is the rest
of its ``ROOT``/``JOINT`` line up to a brace, spaces included (3ds Max Biped writes
``JOINT Bip01 L Thigh``).  The MOTION block is most
of the file and is never parsed with a Python loop per value: a numba-compiled pass
over the bytes reads plain decimal numbers exactly (Clinger's fast path) and checks
every line's value count; whatever it does not vouch for (a bad token, a wrong count,
an extreme exponent) goes to the general path, where pyarrow splits the block on
ASCII whitespace and casts the tokens to float64 in C++ and numpy counts the values
on every line from the raw bytes, so a line with a wrong value count is caught and
named even when the total happens to add up.

Every malformed file raises one :class:`analysis.ParseError` naming the file, the
1-based line and what was expected.
"""

from __future__ import annotations

import math
import re
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pyarrow as pa
from numba import njit

from analysis import MotionLibError, ParseError, written_values
from retarget import BVH_CHANNELS, POSITION, ROTATION, Joint, Motion, Skeleton

from ._common import apply_skip, decode_utf8, read_bytes

__all__ = ["dumps", "load", "load_bytes", "loads", "save"]

_KEYWORDS = ", ".join(BVH_CHANNELS)


#: a ROOT/JOINT keyword and the rest of its line up to a brace (the joint's name as
#: written: it starts and ends with a visible character, inner spaces and tabs kept)
_NAMED = re.compile(r"(?<![^\s{}])(?:ROOT|JOINT)[ \t]+([^\s{}](?:[^\n\r{}]*[^\s{}])?)")
#: a quick test for a name with a space inside (a superset of such _NAMED matches: no
#: look-behind, which made the search 4x slower): only such files need more than str.split
_SPACED = re.compile(r"(?:ROOT|JOINT)[ \t]+[^\s{}]+[ \t]+[^\s{}]")
#: a several-word "name" holding one of these is a line that lost its brace: one word is
#: then the name, as in other readers, so that the missing brace is what gets reported
_STRUCTURE_WORDS = frozenset({"HIERARCHY", "ROOT", "JOINT", "OFFSET", "CHANNELS", "MOTION"})


def _plain_tokens(text: str) -> list[str]:
    # '{' and '}' are their own tokens even when written without spaces
    return text.replace("{", " { ").replace("}", " } ").split()


def _hierarchy_tokens(text: str) -> list[str]:
    """Tokens of hierarchy text, each joint name (spaces and all) one token."""
    if _SPACED.search(text) is None:  # every name one word: the plain split is exact
        return _plain_tokens(text)
    out: list[str] = []
    pos = 0
    for m in _NAMED.finditer(text):
        name = m.group(1)
        words = name.split()
        if len(words) == 1 or _STRUCTURE_WORDS.intersection(words):
            continue  # a one-word name, or not a name: the plain split reads it
        out += _plain_tokens(text[pos: m.start(1)])
        out.append(name)
        pos = m.end(1)
    return out + _plain_tokens(text[pos:])


def _name_problem(name: str) -> str | None:
    """Why ``name`` would not read back as itself from ``JOINT <name>``, or None."""
    if not name.strip() or name != name.strip():
        return "is empty or starts or ends with white space"
    if any(c in name for c in "{}\n\r"):
        return "holds a brace or a line break"
    words = set(name.split())
    if len(words) > 1 and words & _STRUCTURE_WORDS:
        return "holds the BVH keyword " + ", ".join(sorted(words & _STRUCTURE_WORDS))
    return None


class _Tokens:
    """The HIERARCHY part as a stream of ``(token, line)`` pairs."""

    def __init__(self, text: str, path: str, end_line: int) -> None:
        self.items: list[tuple[str, int]] = []
        for number, line in enumerate(text.split("\n"), start=1):
            for tok in _hierarchy_tokens(line):
                self.items.append((tok, number))
        self.pos = 0
        self.path = path
        self.end_line = end_line  # the MOTION line (or last line): where EOF errors point

    def peek(self) -> tuple[str, int] | None:
        return self.items[self.pos] if self.pos < len(self.items) else None

    def next(self, what: str) -> tuple[str, int]:
        item = self.peek()
        if item is None:
            raise ParseError(self.path, self.end_line, f"hierarchy ends early: expected {what}")
        self.pos += 1
        return item

    def expect(self, literal: str, context: str) -> int:
        tok, line = self.next(f"'{literal}' {context}")
        if tok != literal:
            raise ParseError(self.path, line, f"expected '{literal}' {context}, found '{tok}'")
        return line

    def number(self, context: str) -> float:
        tok, line = self.next(f"a number ({context})")
        try:
            value = float(tok)
        except ValueError:
            raise ParseError(self.path, line, f"expected a number ({context}), found '{tok}'") from None
        if not math.isfinite(value):
            raise ParseError(self.path, line, f"{context}: value '{tok}' is not finite")
        return value


def _parse_hierarchy(tokens: _Tokens) -> Skeleton:
    path = tokens.path
    first = tokens.peek()
    if first is None or first[0] != "HIERARCHY":
        raise ParseError(path, first[1] if first else 1,
                         f"expected 'HIERARCHY' at the start of a BVH file, found '{first[0] if first else ''}'")
    tokens.pos += 1
    tok, line = tokens.next("'ROOT <name>'")
    if tok != "ROOT":
        raise ParseError(path, line, f"expected 'ROOT <name>', found '{tok}'")

    joints: list[dict] = []
    first_line: dict[str, int] = {}

    def joint_block(kind: str, parent: int) -> None:
        name, line = tokens.next(f"a name after {kind}")
        if name in ("{", "}"):
            raise ParseError(path, line, f"expected a joint name after {kind}, found '{name}'")
        if name in first_line:
            raise ParseError(path, line, f"duplicate joint name '{name}' (first declared at line {first_line[name]})")
        first_line[name] = line
        context = f"after {kind} {name}"
        open_line = tokens.expect("{", context)
        tokens.expect("OFFSET", f"in {kind} {name}")
        offset = [tokens.number(f"OFFSET of {name}") for _ in range(3)]
        channels: list[str] = []
        item = tokens.peek()
        if item is not None and item[0] == "CHANNELS":
            tokens.pos += 1
            count_tok, count_line = tokens.next(f"the channel count of {name}")
            try:
                count = int(count_tok)
            except ValueError:
                raise ParseError(path, count_line, f"CHANNELS of {name}: expected a channel count, "
                                 f"found '{count_tok}'") from None
            if not 0 <= count <= 6:
                raise ParseError(path, count_line, f"CHANNELS of {name}: count must be 0..6, got {count}")
            for _ in range(count):
                keyword, kline = tokens.next(f"a channel name of {name}")
                if keyword not in BVH_CHANNELS:
                    raise ParseError(path, kline, f"unknown channel name '{keyword}' in {name} "
                                     f"(expected one of {_KEYWORDS}; CHANNELS declares {count})")
                if keyword in channels:
                    raise ParseError(path, kline, f"channel '{keyword}' repeated in {name}")
                channels.append(keyword)
        index = len(joints)
        joints.append({"name": name, "parent": parent, "offset": offset,
                       "channels": tuple(channels), "end_site": None})
        while True:
            item = tokens.peek()
            if item is None:
                raise ParseError(path, tokens.end_line,
                                 f"unbalanced braces: the '{{' of {kind} {name} (line {open_line}) is not "
                                 "closed before the MOTION section")
            tok, line = item
            tokens.pos += 1
            if tok == "}":
                return
            if tok == "JOINT":
                joint_block("JOINT", index)
            elif tok == "End":
                tokens.expect("Site", "after 'End'")
                tokens.expect("{", f"after End Site of {name}")
                tokens.expect("OFFSET", f"in the End Site of {name}")
                end = [tokens.number(f"End Site OFFSET of {name}") for _ in range(3)]
                tokens.expect("}", f"closing the End Site of {name}")
                if joints[index]["end_site"] is not None:
                    raise ParseError(path, line, f"joint {name} has a second End Site")
                joints[index]["end_site"] = end
            elif tok == "ROOT":
                raise ParseError(path, line, f"ROOT inside {kind} {name}: a '}}' is missing before it")
            else:
                raise ParseError(path, line, f"expected JOINT, End Site or '}}' in {kind} {name}, found '{tok}'")

    joint_block("ROOT", -1)
    item = tokens.peek()
    if item is not None:
        tok, line = item
        if tok == "}":
            raise ParseError(path, line, "unbalanced braces: '}' without a matching '{'")
        if tok == "ROOT":
            raise ParseError(path, line, "a second ROOT: only single-root skeletons are supported")
        raise ParseError(path, line, f"unexpected '{tok}' after the ROOT block (expected MOTION)")
    try:
        return Skeleton(tuple(Joint(**j) for j in joints))
    except MotionLibError as e:  # pragma: no cover - the checks above come first
        raise ParseError(path, None, str(e)) from e


def _fast_hierarchy(text: str) -> Skeleton | None:
    """The HIERARCHY of a well-formed file in one pass over bare tokens, or None.

    No line numbers are kept and nothing is explained: at the first thing that is not
    plainly valid this returns None and :func:`_parse_hierarchy` reads the text again,
    accepting exactly the same files and naming the line of any error.  On the CMU
    files this is 3x faster than the checking parser, whose per-token bookkeeping was
    a tenth of a BVH load.
    """
    toks = _hierarchy_tokens(text)
    n = len(toks)
    if n < 3 or toks[0] != "HIERARCHY" or toks[1] != "ROOT":
        return None
    rows: list[list] = []  # name, parent, offset, channels, end site
    names: set[str] = set()
    stack: list[int] = []
    i = 1
    try:
        while True:
            t = toks[i]
            if t == "JOINT" or (t == "ROOT" and not rows):
                name = toks[i + 1]
                if (name in names or name == "{" or name == "}" or toks[i + 2] != "{"
                        or toks[i + 3] != "OFFSET"):
                    return None
                offset = [float(toks[i + 4]), float(toks[i + 5]), float(toks[i + 6])]
                i += 7
                channels: tuple[str, ...] = ()
                if toks[i] == "CHANNELS":
                    count = int(toks[i + 1])
                    channels = tuple(toks[i + 2: i + 2 + count])
                    if (not 0 <= count <= 6 or len(channels) != count or len(set(channels)) != count
                            or any(k not in BVH_CHANNELS for k in channels)):
                        return None
                    i += 2 + count
                names.add(name)
                rows.append([name, stack[-1] if stack else -1, offset, channels, None])
                stack.append(len(rows) - 1)
            elif t == "End" and stack:
                row = rows[stack[-1]]
                if (row[4] is not None or toks[i + 1] != "Site" or toks[i + 2] != "{"
                        or toks[i + 3] != "OFFSET" or toks[i + 7] != "}"):
                    return None
                row[4] = [float(toks[i + 4]), float(toks[i + 5]), float(toks[i + 6])]
                i += 8
            elif t == "}" and stack:
                stack.pop()
                i += 1
                if not stack:
                    break
            else:
                return None
    except (IndexError, ValueError):
        return None
    if i != n or not all(math.isfinite(v) for r in rows for v in r[2] + (r[4] or [])):
        return None
    return Skeleton(tuple(Joint(name, parent, offset, channels, end)
                          for name, parent, offset, channels, end in rows))


#: Skeletons of the hierarchy texts read last, by text (see :func:`_skeleton_of`).
_SKELETONS: OrderedDict[str, Skeleton] = OrderedDict()
_SKELETONS_KEPT = 64


def _skeleton_of(head: str, path: str, motion_line: int) -> Skeleton:
    """The skeleton of a HIERARCHY text, one object per distinct text.

    The takes of one subject or one capture set-up repeat the same hierarchy text (4
    distinct ones among the 23 CMU files here).  Reading the same text again returns
    the same skeleton, so what is cached per skeleton (forward-kinematics plans, joint
    naming, the catalog's skeleton rows) is computed once per set-up, not per file;
    the hierarchy was a fifth of a BVH read.  A skeleton is immutable (frozen
    dataclasses; its offset arrays are made read-only here), so sharing it is safe.
    """
    skeleton = _SKELETONS.get(head)
    if skeleton is not None:
        _SKELETONS.move_to_end(head)
        return skeleton
    skeleton = _fast_hierarchy(head) or _parse_hierarchy(_Tokens(head, path, motion_line))
    for j in skeleton.joints:
        for a in (j.offset, j.end_site, j.axis):
            if a is not None:
                a.setflags(write=False)
    _SKELETONS[head] = skeleton
    if len(_SKELETONS) > _SKELETONS_KEPT:
        _SKELETONS.popitem(last=False)
    return skeleton


def fps_from_frame_time(frame_time: float, text: str) -> float:
    """Frame rate of a ``Frame Time`` as printed.

    Converters print the frame time rounded (CMU: ``.0083333`` for 1/120 s), so
    ``1 / frame_time`` is 120.0005.  When a whole rate ``n`` rounds to exactly the
    printed text (``|1/n - frame_time|`` within half a unit of its last digit), ``n`` is
    the rate the file means; otherwise ``1 / frame_time`` is kept.
    """
    rate = round(1.0 / frame_time)
    mantissa = text.strip().lower().split("e")[0]
    decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
    exponent = int(text.strip().lower().split("e")[1]) if "e" in text.lower() else 0
    half_unit = 0.5 * 10.0 ** (exponent - decimals)
    close = abs(1.0 / rate - frame_time) <= half_unit * (1 + 1e-9) if rate >= 1 else False
    if close and abs(rate * frame_time - 1.0) < 1e-4:
        return float(rate)
    return 1.0 / frame_time


def _header_value(line: bytes, key: str, path: str, number: int) -> str:
    text = line.decode("utf-8").strip()
    head, colon, value = text.partition(":")
    if not colon or " ".join(head.split()) != key:
        raise ParseError(path, number, f"expected '{key}: <value>', found '{text[:60]}'")
    return value.strip()


def _data_line_counts(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Values on each line of ``data`` and each line's start offset (numpy on bytes)."""
    b = np.frombuffer(data, dtype=np.uint8)
    ws = b <= 32  # space, tab, CR, LF and other control bytes separate values
    starts = np.flatnonzero(~ws & np.concatenate(([True], ws[:-1])))
    newlines = np.flatnonzero(b == 10)
    ends = np.concatenate((newlines, [b.size]))
    per_line = np.diff(np.concatenate(([0], np.searchsorted(starts, ends))))
    line_starts = np.concatenate(([0], newlines + 1))
    return per_line, line_starts


def _slow_bad_token(data: bytes, line_starts: np.ndarray, rows: np.ndarray) -> tuple[int, str] | None:
    """Find the first non-numeric token (error path only)."""
    for row in rows:
        start = int(line_starts[row])
        end = data.find(b"\n", start)
        for tok in data[start: None if end < 0 else end].split():
            try:
                if "_" in tok.decode() or not math.isfinite(float(tok)):
                    return int(row), tok.decode()
            except ValueError:
                return int(row), tok.decode(errors="replace")
    return None


_POW10 = np.array([10.0**k for k in range(23)])


@njit(cache=True)
def _parse_block(buf: np.ndarray, n_channels: int, n_frames: int, pow10: np.ndarray) -> tuple[np.ndarray, bool]:
    """Parse a MOTION block in one compiled pass: (values, ok).

    ``ok`` is False for anything this fast path does not vouch for: a token that is not
    a plain decimal number, a line whose value count is not ``n_channels``, a frame
    count other than ``n_frames``, or a number outside Clinger's exact fast path
    (mantissa above 2**53 or a power of ten beyond 1e±22, where one multiplication or
    division would not be correctly rounded).  The caller then parses the block the
    general way, which reads those numbers exactly or names the bad line.  Within the
    fast path every value equals what ``float()`` returns.
    """
    out = np.empty(n_frames * n_channels)
    n = buf.size
    i = 0
    row = 0
    col = 0
    two53 = 9007199254740992
    while i < n:
        c = buf[i]
        if c <= 32:
            if c == 10 and col:
                if col != n_channels:
                    return out, False
                row += 1
                col = 0
            i += 1
            continue
        # a token
        if row >= n_frames or col >= n_channels:
            return out, False
        neg = c == 45
        if neg or c == 43:
            i += 1
        # Digits are counted, not range-checked one by one: up to 15 digits stay below
        # 2**53, 16 to 18 cannot overflow int64 and are compared once, more are refused.
        m = 0
        start = i
        while i < n:
            d = buf[i] - 48
            if d < 0 or d > 9:
                break
            m = m * 10 + d
            i += 1
        digits = i - start
        frac = 0
        if i < n and buf[i] == 46:
            i += 1
            start = i
            while i < n:
                d = buf[i] - 48
                if d < 0 or d > 9:
                    break
                m = m * 10 + d
                i += 1
            frac = i - start
            digits += frac
        if digits == 0 or digits > 18 or (digits > 15 and m > two53):
            return out, False
        e = 0
        if i < n and (buf[i] == 101 or buf[i] == 69):
            i += 1
            eneg = False
            if i < n and (buf[i] == 45 or buf[i] == 43):
                eneg = buf[i] == 45
                i += 1
            ed = 0
            while i < n and 48 <= buf[i] <= 57:
                e = e * 10 + (buf[i] - 48)
                ed += 1
                if e > 400:
                    return out, False
                i += 1
            if ed == 0:
                return out, False
            if eneg:
                e = -e
        if i < n and buf[i] > 32:
            return out, False
        e -= frac
        v = float(m)
        if m != 0:
            if 0 <= e <= 22:
                v = v * pow10[e]
            elif -22 <= e < 0:
                v = v / pow10[-e]
            else:
                return out, False
        out[row * n_channels + col] = -v if neg else v
        col += 1
    if col:
        if col != n_channels:
            return out, False
        row += 1
    return out, row == n_frames


def _fast_values(data: bytes | memoryview, n_channels: int, n_frames: int) -> np.ndarray | None:
    """Values from the compiled parser, or None when the general path must decide."""
    values, ok = _parse_block(np.frombuffer(data, dtype=np.uint8), n_channels, n_frames, _POW10)
    return values.reshape(n_frames, n_channels) if ok else None


def _general_values(data: bytes, n_channels: int, n_frames: int, path: str, first_data_line: int,
                    frames_line: int, time_line: int) -> np.ndarray:
    """Frame values of any whitespace layout, checking every line's value count."""
    per_line, line_starts = _data_line_counts(data)
    rows = np.flatnonzero(per_line)  # blank lines (e.g. a trailing one) hold no frame
    wrong = rows[per_line[rows] != n_channels]
    if wrong.size:
        row = int(wrong[0])
        got = int(per_line[row])
        hint = " (the file is truncated mid-frame)" if row == rows[-1] and got < n_channels else ""
        raise ParseError(path, first_data_line + row,
                         f"expected {n_channels} values per frame (the hierarchy declares {n_channels} "
                         f"channels), found {got}{hint}")
    if rows.size < n_frames:
        last = first_data_line + int(rows[-1]) if rows.size else time_line
        raise ParseError(path, frames_line,
                         f"Frames: declares {n_frames} frames but only {rows.size} frame lines follow "
                         f"(last at line {last}; the file is truncated)")
    if rows.size > n_frames:
        raise ParseError(path, first_data_line + int(rows[n_frames]),
                         f"more frame lines than 'Frames: {n_frames}' (line {frames_line}) declares")

    import pyarrow.compute as pc  # here: 40-60 ms to import, and the compiled path is the rule

    body = data.strip()
    offsets = pa.py_buffer(np.array([0, len(body)], dtype=np.int64))
    tokens = pc.ascii_split_whitespace(pa.LargeStringArray.from_buffers(1, offsets, pa.py_buffer(body)))
    try:
        values = pc.cast(tokens.flatten(), pa.float64()).to_numpy(zero_copy_only=False)
        bad_row = None
        if not np.isfinite(values).all():
            bad_row = int(rows[np.flatnonzero(~np.isfinite(values))[0] // n_channels])
    except pa.ArrowInvalid:
        values = None
        bad_row = -1
    if bad_row is not None:
        found = _slow_bad_token(data, line_starts, rows if bad_row < 0 else np.array([bad_row]))
        if found is not None:
            row, tok = found
            raise ParseError(path, first_data_line + row,
                             f"expected a finite number in the frame data, found '{tok}'")
        if values is None:  # pyarrow refused a token that Python reads: take Python's reading
            values = np.array(body.split(), dtype=np.float64)
    return values.reshape(n_frames, n_channels)


def _parse(raw: bytes, path: str, skip_frames: int | str = 0) -> Motion:
    # Only the hierarchy and the two header lines are decoded as text up front: the
    # compiled reader takes the frame data as bytes and refuses any byte that is not
    # ASCII, and the whole file is checked as UTF-8 (naming the line of a bad byte)
    # before the general reader runs.  Decoding all 19 MB of the CMU files cost 9 ms.
    # MOTION must be a line of its own; search bytes so offsets stay byte offsets
    motion_at = -1
    pos = 0
    while True:
        found = raw.find(b"MOTION", pos)
        if found < 0:
            break
        line_start = raw.rfind(b"\n", 0, found) + 1
        line_end = raw.find(b"\n", found)
        if raw[line_start:line_end if line_end >= 0 else None].strip() == b"MOTION":
            motion_at = line_start
            break
        pos = found + 6
    if motion_at < 0:
        text = decode_utf8(raw, path)
        raise ParseError(path, text.count("\n") + 1, "no MOTION section (the file may be truncated)")
    motion_line = raw.count(b"\n", 0, motion_at) + 1
    head = decode_utf8(raw[:motion_at], path)
    skeleton = _skeleton_of(head, path, motion_line)

    # "Frames:" and "Frame Time:" follow MOTION, blank lines allowed in between
    cursor = raw.find(b"\n", motion_at)
    number = motion_line
    header: list[tuple[bytes, int]] = []
    while len(header) < 2:
        if cursor < 0:
            what = "'Frames: <n>'" if not header else "'Frame Time: <seconds>'"
            raise ParseError(path, number, f"file ends before {what}")
        start = cursor + 1
        cursor = raw.find(b"\n", start)
        number += 1
        line = raw[start: cursor if cursor >= 0 else None]
        if not line.isascii():
            decode_utf8(raw, path)  # names the line of a byte that is not UTF-8
        if line.strip():
            header.append((line, number))
    (frames_raw, frames_line), (time_raw, time_line) = header
    frames_text = _header_value(frames_raw, "Frames", path, frames_line)
    try:
        n_frames = int(frames_text)
    except ValueError:
        raise ParseError(path, frames_line, f"Frames: expected a whole number, found '{frames_text}'") from None
    if n_frames <= 0:
        raise ParseError(path, frames_line, f"Frames: {n_frames}: a motion needs at least 1 frame")
    time_text = _header_value(time_raw, "Frame Time", path, time_line)
    try:
        frame_time = float(time_text)
    except ValueError:
        raise ParseError(path, time_line, f"Frame Time: expected seconds, found '{time_text}'") from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise ParseError(path, time_line, f"Frame Time must be a positive number of seconds, got {time_text}")

    n_channels = sum(len(j.channels) for j in skeleton.joints)
    if n_channels == 0:
        raise ParseError(path, motion_line, "the hierarchy declares no CHANNELS")
    # a view, not a copy of the frame data (the general reader takes bytes)
    view = memoryview(raw)[cursor + 1:] if cursor >= 0 else memoryview(b"")
    first_data_line = time_line + 1
    values = _fast_values(view, n_channels, n_frames)
    if values is None:
        decode_utf8(raw, path)
        data = view.tobytes()
        values = _general_values(data, n_channels, n_frames, path, first_data_line, frames_line, time_line)
    fps = fps_from_frame_time(frame_time, time_text)
    motion = Motion(
        name=Path(path).stem,
        channels=skeleton.channels(),
        values=values,
        times=np.arange(n_frames, dtype=np.float64) / fps,
        fps=fps,
        skeleton=skeleton,
        source=str(path),
        format="bvh",
        meta={"frame_time": frame_time},
    )
    return apply_skip(motion, skip_frames)


def load(path: str | Path, *, skip_frames: int | str = 0) -> Motion:
    """Read a BVH file.

    Parameters
    ----------
    path : str or Path
    skip_frames : int or "auto"
        Frames to drop at the start (``"auto"``: the converter T-pose rule of
        :func:`store.formats.leading_tpose_frames`); ``Motion.first_frame`` records it.

    Returns
    -------
    Motion
        ``values`` of shape (n_frames, n_channels) in the file's channel layout,
        degrees and file units; ``fps = 1 / frame_time``; ``meta["frame_time"]``.

    Raises
    ------
    ParseError
        Naming the file, the 1-based line and what was expected.
    """
    return _parse(read_bytes(path), str(path), skip_frames)


def load_bytes(raw: bytes, path: str | Path, *, skip_frames: int | str = 0) -> Motion:
    """:func:`load` of a file's bytes already in memory (ingest hashes them first)."""
    return _parse(raw, str(path), skip_frames)


def loads(text: str, path: str = "<string>", *, skip_frames: int | str = 0) -> Motion:
    """Parse BVH ``text``; ``path`` names it in errors and gives ``Motion.name``."""
    return _parse(text.encode("utf-8"), str(path), skip_frames)


# ----------------------------------------------------------------------------- writer

def _baked(motion: Motion) -> tuple[Skeleton, np.ndarray]:
    """Skeleton and values with every ASF ``axis`` folded into the angles.

    BVH has no per-joint axis, so ``A @ R(angles) @ A.T`` is re-expressed as Euler
    angles of the joint's own rotation order (3 axes; joints with fewer rotation
    channels get the missing axes, keeping their position channels first).
    """
    from scipy.spatial.transform import Rotation

    skeleton = motion.skeleton
    assert skeleton is not None
    columns: list[np.ndarray] = []
    joints: list[Joint] = []
    col = 0
    for joint in skeleton.joints:
        block = motion.values[:, col: col + len(joint.channels)]
        col += len(joint.channels)
        axis = joint.axis
        order = joint.rotation_order
        if axis is None or np.allclose(axis, np.eye(3)) or not order:
            joints.append(Joint(joint.name, joint.parent, joint.offset, joint.channels, joint.end_site))
            columns.append(block)
            continue
        full = order if len(order) == 3 else order + "".join(a for a in "ZYX" if a not in order)
        angles = np.zeros((motion.n_frames, 3))
        for k, keyword in enumerate(joint.channels):
            kind, ax = BVH_CHANNELS[keyword]
            if kind == ROTATION:
                angles[:, full.index(ax)] = block[:, k]
        local = axis @ Rotation.from_euler(full, angles, degrees=True).as_matrix() @ axis.T
        new_angles = Rotation.from_matrix(local).as_euler(full, degrees=True)
        positions = [(k, kw) for k, kw in enumerate(joint.channels) if BVH_CHANNELS[kw][0] == POSITION]
        channels = tuple(kw for _, kw in positions) + tuple(f"{a}rotation" for a in full)
        columns.append(np.column_stack([block[:, k] for k, _ in positions] + [new_angles]))
        joints.append(Joint(joint.name, joint.parent, joint.offset, channels, joint.end_site))
    return Skeleton(tuple(joints)), np.concatenate(columns, axis=1)


def _fmt(x: float, precision: int) -> str:
    s = f"{x:.{precision}f}"
    if float(s) == 0:
        # "-0.0000" is common in BVH files: keep the sign of an exact zero, so that a
        # parsed file exports bit for bit (a tiny value that rounds to zero prints "0")
        return "-0" if x == 0 and math.copysign(1.0, x) < 0 else "0"
    return s.rstrip("0").rstrip(".") if "." in s else s


def dumps(motion: Motion, precision: int = 6) -> str:
    """BVH text of ``motion`` (see :func:`save`)."""
    if motion.skeleton is None:
        raise MotionLibError(f"{motion.source or motion.name}: BVH needs a skeleton; this motion "
                             f"({motion.format or 'table'}) has none: save it as .csv or .parquet")
    for j in motion.skeleton.joints:
        problem = _name_problem(j.name)
        if problem:
            raise MotionLibError(f"{motion.source or motion.name}: joint name {j.name!r} {problem}: "
                                 "BVH cannot keep it (the name is the rest of the JOINT line); rename the joint")
    skeleton, values = _baked(motion)
    out = ["HIERARCHY"]
    children: dict[int, list[int]] = {i: [] for i in range(len(skeleton.joints))}
    for i, j in enumerate(skeleton.joints):
        if j.parent >= 0:
            children[j.parent].append(i)

    def vec(v: np.ndarray) -> str:
        return " ".join(_fmt(float(x), precision) for x in v)

    def write(i: int, depth: int) -> None:
        j = skeleton.joints[i]
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {vec(j.offset)}")
        # "CHANNELS 0" rather than no line: some importers require the line on every joint
        out.append(f"{pad}\tCHANNELS {len(j.channels)} {' '.join(j.channels)}".rstrip())
        for c in children[i]:
            write(c, depth + 1)
        if j.end_site is not None:
            out.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {vec(j.end_site)}", f"{pad}\t}}"])
        out.append(f"{pad}}}")

    write(0, 0)
    frame_time = motion.meta.get("frame_time")
    if not isinstance(frame_time, float) or not math.isclose(frame_time * motion.fps, 1.0, rel_tol=1e-4):
        frame_time = 1.0 / motion.fps
    out += ["MOTION", f"Frames: {motion.n_frames}", f"Frame Time: {frame_time!r}"]
    # %-formatting of whole rows is C code per row.  A tiny negative that rounds to zero
    # prints as 0 (files diff cleanly), but an exact -0.0 (a parsed "-0.0000") keeps its
    # sign, so that a parsed file exports bit for bit
    rounded = written_values(values, precision)
    line = " ".join([f"%.{precision}f"] * values.shape[1])
    out += [line % tuple(row) for row in rounded.tolist()]
    return "\n".join(out) + "\n"


def save(motion: Motion, path: str | Path, precision: int = 6) -> None:
    """Write ``motion`` as BVH.

    Keeps the hierarchy, each joint's channel order, End Sites and the frame time;
    values are printed with ``precision`` decimals (so a reload matches to
    ``0.5 * 10**-precision``).  Joints with an ASF ``axis`` get that axis folded into
    their Euler angles (BVH has no such field).

    Parameters
    ----------
    motion : Motion
        Must have a skeleton.
    path : str or Path
    precision : int
        Decimals for offsets and frame values.
    """
    Path(path).write_text(dumps(motion, precision), encoding="utf-8", newline="\n")
