"""Plain values for the catalog: JSON text, skeleton documents, timestamps, column order.

Shared by the catalog (:mod:`store.library._catalog`) and the batch writer
(:mod:`store.library._writer`), which must not import each other.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from typing import Any

import numpy as np

from analysis import SMSRParams
from retarget import Joint, Skeleton

_MOTION_COLUMNS = (
    "id", "name", "version", "origin", "source_path", "content_hash", "file_size", "format",
    "fps", "file_fps", "n_frames", "first_frame", "duration_s", "n_channels", "unit_m", "up_axis",
    "skeleton_id", "subject", "trial", "description", "category", "meta", "notes",
    "frames_file", "frames_row_group", "ingested_at", "superseded_by",
)


def _plain(value: Any) -> Any:
    """JSON-safe copy: numpy to Python, non-finite floats to None (DuckDB rejects NaN JSON)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, SMSRParams):
        return value.as_dict()
    if value is None or isinstance(value, (str, int, bool)):
        return value
    return str(value)


def to_json(value: Any, *, indent: int | None = None) -> str:
    """JSON text of ``value`` (see :func:`_plain`); the one encoder of the catalog and the CLI."""
    return json.dumps(_plain(value), allow_nan=False, indent=indent)


def _utcnow() -> datetime:
    return datetime.now(UTC).replace(tzinfo=None)


def json_from_skeleton(skeleton: Skeleton) -> list[dict[str, Any]]:
    """Plain-JSON form of a skeleton (offsets in file units)."""
    return [{
        "name": j.name,
        "parent": j.parent,
        "offset": [float(v) for v in j.offset],
        "channels": list(j.channels),
        "end_site": None if j.end_site is None else [float(v) for v in j.end_site],
        "axis": None if j.axis is None else np.asarray(j.axis, dtype=float).tolist(),
    } for j in skeleton.joints]


def skeleton_from_json(joints: list[dict[str, Any]], body_map: dict[str, str] | None = None) -> Skeleton:
    """The skeleton of :func:`json_from_skeleton`, with the body map stored beside it."""
    return Skeleton(body_map=body_map or (), joints=tuple(Joint(
        name=j["name"], parent=int(j["parent"]), offset=np.array(j["offset"], dtype=float),
        channels=tuple(j["channels"]),
        end_site=None if j["end_site"] is None else np.array(j["end_site"], dtype=float),
        axis=None if j["axis"] is None else np.array(j["axis"], dtype=float),
    ) for j in joints))
