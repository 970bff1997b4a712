"""Search and ``similar`` results as Python objects: a list of records that keeps its table.

:func:`~store.search.search` and :func:`~store.search.similar` return Arrow tables (the
fast path, and what the web server and the CLI's ``--csv`` read).  A notebook user gets
:class:`Matches` / :class:`Neighbours` from :class:`store.Library`: plain lists of frozen
records, with :meth:`Matches.to_arrow` (and so ``to_arrow().to_pandas()``) for the table.
:func:`search_rows` is a search table as the ``--json`` dicts (docs/json.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pyarrow as pa


def search_rows(table: pa.Table) -> list[dict]:
    """The ``--json`` shape: ``[{"id", "name", "version", "matches": {CHANNEL: STRING}, ...}]``
    (docs/json.md)."""
    out = []
    for r in table.to_pylist():
        out.append({"id": r["id"], "name": r["name"], "version": r["version"], "score": r["score"],
                    "n_matched": r["n_matched"],
                    "matches": {m["channel"]: m["string"] for m in r["matches"]},
                    "category": r["category"], "description": r["description"],
                    "duration_s": r["duration_s"]})
    return out


@dataclass(frozen=True)
class Match:
    """One motion found by a structure query.

    Attributes
    ----------
    id : int
        Integer motion id.
    name : str
        Motion name.
    version : int
    score : float
        How much of each matched string the patterns cover, in [0, 1] (docs/search.md).
    n_matched : int
        Channels that matched.
    matches : dict of str to str
        Structure string of each matched channel.
    category, description : str or None
    duration_s : float
    relative : tuple of str
        The matched channels whose strings are of reference-relative angles (a joint
        near gimbal lock, docs/store.md "Which angles the strings are of"); the others
        are of the file's channels.
    """

    id: int
    name: str
    version: int
    score: float
    n_matched: int
    matches: dict[str, str]
    category: str | None
    description: str | None
    duration_s: float
    relative: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """The ``search --json`` row (docs/json.md)."""
        return {"id": self.id, "name": self.name, "version": self.version, "score": self.score,
                "n_matched": self.n_matched, "matches": dict(self.matches),
                "category": self.category, "description": self.description,
                "duration_s": self.duration_s, "relative_channels": list(self.relative)}


class Matches(list):
    """The motions a query found, best first (a list of :class:`Match`).

    Attributes
    ----------
    total : int
        Motions that matched before the limit.
    """

    def __init__(self, table: pa.Table, joints: dict[int, tuple[str, ...]] | None = None) -> None:
        """``joints``: motion id -> its converted joints (whose rotation channels' strings
        are reference-relative)."""
        joints = joints or {}

        def relative(row: dict) -> tuple[str, ...]:
            conv = joints.get(row["id"], ())
            return tuple(c for c in row["matches"] if c.rsplit(".", 1)[0] in conv and c.endswith("rotation"))

        super().__init__(Match(**row, relative=relative(row)) for row in search_rows(table))
        self._table = table
        self.total = int(table.schema.metadata[b"total_matches"])

    def to_arrow(self) -> pa.Table:
        """The result as an Arrow table (``id, name, version, ..., matches``)."""
        return self._table


@dataclass(frozen=True)
class Neighbour:
    """One motion ranked by structural distance to a reference.

    Attributes
    ----------
    id : int
    name : str
    version : int
    distance : float
        Mean over the reference's selected channels of ``lev(a, b) / max(|a|, |b|)``;
        a channel missing from this motion counts 1.
    n_compared, n_missing : int
        Reference channels compared, and missing from this motion.
    category, description : str or None
    """

    id: int
    name: str
    version: int
    distance: float
    n_compared: int
    n_missing: int
    category: str | None
    description: str | None

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "name": self.name, "version": self.version,
                "category": self.category, "description": self.description,
                "distance": self.distance, "n_compared": self.n_compared,
                "n_missing": self.n_missing}


class Neighbours(list):
    """Motions nearest a reference, nearest first (a list of :class:`Neighbour`).

    Attributes
    ----------
    reference : dict
        ``{"id": int, "name": str}`` of the reference motion.
    channels : str
        The reference's channels compared (a name or glob).
    """

    def __init__(self, table: pa.Table, reference: dict[str, Any], channels: str) -> None:
        fields = Neighbour.__dataclass_fields__
        super().__init__(Neighbour(**{k: v for k, v in row.items() if k in fields})
                         for row in table.to_pylist())
        self._table = table
        self.reference = reference
        self.channels = channels

    def to_arrow(self) -> pa.Table:
        """The result as an Arrow table (``id, name, version, ..., distance``)."""
        return self._table
