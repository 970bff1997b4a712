"""Resolve what a user names on the command line: a motion file or a library ID.

Shared by ``retarget``, ``plot retarget`` and ``vary``: a file is loaded with its
converter T-pose dropped (``--skip-frames``) and its units guessed; an ID is looked up
in the library, with the library's current SMSR parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from analysis import DEFAULT_PARAMS, DEFAULT_POSITION_EPS_M, NotFound, RetargetError, SMSRParams


@dataclass(frozen=True, eq=False)
class Source:
    """A motion and where it came from."""

    motion: Any
    origin: str
    motion_id: int | None
    notes: tuple[str, ...]
    params: SMSRParams = DEFAULT_PARAMS
    position_eps_m: float = DEFAULT_POSITION_EPS_M

    @property
    def ref(self) -> dict[str, Any] | None:
        """``{"id", "name"}`` of a library motion (docs/json.md); None for a file."""
        return None if self.motion_id is None else {"id": self.motion_id, "name": self.motion.name}


def load_source(ref: str, lib: Path | None, *, skip_frames: str | int = "auto",
                require_skeleton: bool = True, body_map: dict | str | Path | None = None) -> Source:
    """A motion file (units guessed, converter T-pose dropped) or a library motion by ID.

    Raises
    ------
    NotFound
        ``ref`` is neither a file nor an ID of the library at ``lib``.
    RetargetError
        ``require_skeleton`` and the motion is a bare angle table.

    ``body_map`` (``--body-map``) overrides the landmarks of the rules and of the body
    map stored with a library motion's skeleton.
    """
    from dataclasses import replace

    from retarget import with_body_map, with_units

    from ..ingest import resolve_skip_frames

    notes: list[str] = []
    params, pos_m = DEFAULT_PARAMS, DEFAULT_POSITION_EPS_M
    path = Path(ref)
    if path.is_file():
        from ..formats import load

        motion = load(path)
        n, msg = resolve_skip_frames(motion, skip_frames)
        if msg:
            notes.append(msg)
        motion = motion.drop_frames(n)
        origin, motion_id = str(path), None
    else:
        from ..library import CATALOG, Catalog

        if lib is None or not (Path(lib) / CATALOG).exists():
            raise NotFound(f"{ref}: no such file, and no library at {lib} to look it up in "
                           "(give a motion file, or --lib DIR with a library ID)")
        with Catalog.open(lib, read_only=True) as library:
            motion_id = library.resolve(ref)
            motion = library.load_motion(motion_id)
            _, params, pos_m = library.param_set()
            origin = f"{library.path}:{library.display_ids([motion_id])[0]}"
    if require_skeleton and motion.skeleton is None:
        raise RetargetError(f"{origin}: MoM needs a skeleton (BVH or ASF/AMC), this motion has none")
    if body_map and motion.skeleton is not None:
        motion = replace(motion, skeleton=with_body_map(motion.skeleton, body_map))
    if motion.skeleton is not None and (motion.unit_m is None or motion.up_axis is None):
        motion, report = with_units(motion)
        notes.append(report["summary"])
    return Source(motion=motion, origin=origin, motion_id=motion_id, notes=tuple(notes),
                  params=params, position_eps_m=pos_m)
