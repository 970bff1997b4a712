"""Compact binary answers: frames and skeleton tracks as float32 with a small JSON header.

Layout of every binary answer (``application/x-motionlib-frames``), described in
docs/web.md:

========  ==========================================================================
bytes     content
========  ==========================================================================
0-3       ``MLF1`` (magic)
4-7       header length ``H``, uint32 little-endian
8-8+H     UTF-8 JSON header, padded with spaces so that the data starts on a
          multiple of 4 bytes
8+H-      the arrays, float32 little-endian, C order, one after the other; the
          header's ``arrays`` lists each one's ``name``, ``shape`` and byte ``offset``
          from the start of the data
========  ==========================================================================

A 10 s, 120 Hz, 96-channel motion is 1200 x 96 x 4 = 461 KB: a browser reads it with
one ``new Float32Array(buffer, offset, n)`` per array, no parsing.
"""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np

from retarget import Motion

MAGIC = b"MLF1"
MEDIA_TYPE = "application/x-motionlib-frames"


def pack(header: dict[str, Any], arrays: dict[str, np.ndarray]) -> bytes:
    """One binary answer: ``header`` (JSON-able) plus float32 ``arrays``.

    Parameters
    ----------
    header : dict
        Anything JSON can hold; the ``arrays`` key is added.
    arrays : dict of str to ndarray
        Any shapes; stored as float32 little-endian in C order (NaN kept).
    """
    blobs, described, offset = [], [], 0
    for name, a in arrays.items():
        data = np.ascontiguousarray(a, dtype="<f4").tobytes()
        described.append({"name": name, "shape": list(np.shape(a)), "offset": offset})
        blobs.append(data)
        offset += len(data)
    text = json.dumps({**header, "arrays": described}, allow_nan=False).encode()
    text += b" " * (-(len(text) + 8) % 4)
    return b"".join([MAGIC, struct.pack("<I", len(text)), text, *blobs])


def unpack(data: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Inverse of :func:`pack` (the tests and Python clients read answers with it)."""
    if data[:4] != MAGIC:
        raise ValueError(f"not a motionlib frames answer (magic {data[:4]!r})")
    (n,) = struct.unpack("<I", data[4:8])
    header = json.loads(data[8:8 + n])
    base = 8 + n
    arrays = {}
    for a in header["arrays"]:
        count = int(np.prod(a["shape"])) if a["shape"] else 1
        arrays[a["name"]] = np.frombuffer(data, dtype="<f4", count=count,
                                          offset=base + a["offset"]).reshape(a["shape"])
    return header, arrays


def frames_answer(motion: Motion, motion_id: int) -> bytes:
    """The stored channel values: ``times`` (F,) s and ``values`` (F, C) in file units."""
    header = {"id": int(motion_id), "name": motion.name, "fps": float(motion.fps),
              "n_frames": int(motion.n_frames), "channels": [c.name for c in motion.channels],
              # rotations in degrees, translations in file units (x unit_m = metres)
              "units": ["deg" if c.kind == "rotation" else "file" for c in motion.channels],
              "unit_m": motion.unit_m}
    return pack(header, {"times": motion.times, "values": motion.values})
