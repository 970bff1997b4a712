"""Resolve what a user names on the command line: a motion file or a library ID.

Shared by ``retarget``, ``plot retarget`` and ``vary``: a file is loaded with its
converter T-pose dropped (``skip_frames``) and its units guessed; an ID is looked up
in the library, with the library's current SMSR parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from analysis import DEFAULT_EPS_DX_POSITION_M, DEFAULT_PARAMS, NotFound, RetargetError, SMSRParams


@dataclass(frozen=True, eq=False)
class Source:
    """A motion and where it came from."""

    motion: Any
    origin: str
    motion_id: int | None
    notes: tuple[str, ...]
    params: SMSRParams = DEFAULT_PARAMS
    eps_dx_position_m: float = DEFAULT_EPS_DX_POSITION_M
    #: The reference of the joints read in reference-relative angles
    #: (``retarget.modification.AngleReference``): a library motion's stored one (a
    #: variant's is its source's); None for a file (MoM and ``vary`` then take the rule
    #: on the motion's own mean posture, as ``structure`` and ingest do) or a library
    #: motion stored before the rule.
    angles: Any = None

    @property
    def ref(self) -> dict[str, Any] | None:
        """``{"id", "name"}`` of a library motion (docs/json.md); None for a file."""
        return None if self.motion_id is None else {"id": self.motion_id, "name": self.motion.name}


def load_source(ref: str, lib: Path | None, *, skip_frames: str | int = "auto",
                require_skeleton: bool = True, body_map: Any = None) -> Source:
    """A motion file (units guessed, converter T-pose dropped) or a library motion by ID.

    Opens the library at ``lib`` read-only for an ID; with a library already open use
    :func:`source_from_library`.

    Raises
    ------
    NotFound
        ``ref`` is neither a file nor an ID of the library at ``lib``.
    RetargetError
        ``require_skeleton`` and the motion is a bare angle table.

    ``body_map`` overrides the landmarks of the naming rules and of the
    body map stored with a library motion's skeleton (docs/body.md).
    """
    path = Path(ref)
    if path.is_file():
        return source_from_file(path, skip_frames=skip_frames, require_skeleton=require_skeleton,
                                body_map=body_map)
    from ..library import CATALOG, Catalog

    if lib is None or not (Path(lib) / CATALOG).exists():
        raise NotFound(f"{ref}: no such file, and no library at {lib} to look it up in "
                       "(give a motion file, or a library with that ID)")
    with Catalog.open(lib, read_only=True) as library:
        return source_from_library(library, ref, require_skeleton=require_skeleton, body_map=body_map)


def source_from_file(path: Path, *, skip_frames: str | int = "auto",
                     require_skeleton: bool = True, body_map: Any = None) -> Source:
    """A motion file, its converter T-pose dropped and its units guessed."""
    from ..formats import load
    from ..ingest import resolve_skip_frames

    notes: list[str] = []
    motion = load(path)
    n, msg = resolve_skip_frames(motion, skip_frames)
    if msg:
        notes.append(msg)
    motion = motion.drop_frames(n)
    return _finish(motion, str(path), None, notes, DEFAULT_PARAMS, DEFAULT_EPS_DX_POSITION_M,
                   require_skeleton, body_map)


def source_from_library(lib: Any, ref: str | int, *, require_skeleton: bool = True,
                        body_map: Any = None) -> Source:
    """A motion of the open library ``lib`` (a :class:`~store.library.Catalog`), by reference."""
    from ..library._angles import stored_angles

    motion_id = lib.resolve(ref)
    motion = lib.load_motion(motion_id)
    _, params, pos_m = lib.param_set()
    origin = f"{lib.path}:{lib.display_ids([motion_id])[0]}"
    return _finish(motion, origin, motion_id, [], params, pos_m, require_skeleton, body_map,
                   stored_angles(lib, motion_id))


def _finish(motion: Any, origin: str, motion_id: int | None, notes: list[str],
            params: SMSRParams, pos_m: float, require_skeleton: bool, body_map: Any = None,
            angles: Any = None) -> Source:
    from dataclasses import replace

    from retarget import with_body_map, with_units

    if require_skeleton and motion.skeleton is None:
        raise RetargetError(f"{origin}: MoM needs a skeleton (BVH or ASF/AMC), this motion has none")
    if body_map and motion.skeleton is not None:
        motion = replace(motion, skeleton=with_body_map(motion.skeleton, body_map))
    if motion.skeleton is not None and (motion.unit_m is None or motion.up_axis is None):
        motion, report = with_units(motion)
        notes.append(report["summary"])
    return Source(motion=motion, origin=origin, motion_id=motion_id, notes=tuple(notes),
                  params=params, eps_dx_position_m=pos_m, angles=angles)
