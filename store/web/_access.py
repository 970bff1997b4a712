"""How the server reaches the library: one short DuckDB connection per request.

DuckDB lets one process write a database file, and while any process has it open
(even read-only) no other process may open it for writing.  So the server holds no
connection between requests: every request opens the library read-only and closes it
when it has answered, which leaves the library free for a ``motionlib ingest`` the
moment the server is idle.  Requests that store something (a simulated variant) open
it for writing for that request only.  Either open fails with
:class:`analysis.LibraryLocked` while another process writes; the server answers 423
"library in use" then.

Within the server's process, DuckDB shares one database instance between the
connections of concurrent requests (same file, same read-only flag), so concurrent
searches cost one open, not fifty.
"""

from __future__ import annotations

import secrets
import threading
from collections import OrderedDict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from analysis import NotFound

from .._api import Library


@dataclass(frozen=True)
class Limits:
    """Caps on what one request may ask for."""

    #: rows of the motions list per page
    page_rows: int = 500
    #: motions a search returns
    search_rows: int = 500
    #: bytes of a request body (the only bodies are small JSON forms)
    body_bytes: int = 64 * 1024
    #: characters of a query
    query_chars: int = 4000
    #: candidates a simulation may try
    simulate_top: int = 20
    #: simulated results kept in memory for playing and storing
    kept_simulations: int = 16


class LibraryAccess:
    """Opens the library per request and keeps recent simulation results.

    Parameters
    ----------
    path : Path
        The library directory.
    """

    def __init__(self, path: str | Path, limits: Limits | None = None) -> None:
        self.path = Path(path).expanduser().resolve()
        self.limits = limits or Limits()
        self._simulations: OrderedDict[str, Any] = OrderedDict()
        self._lock = threading.Lock()

    def prepare(self) -> list[str]:
        """Apply pending migrations and build the search index once, at start-up.

        Requests then only read.  Returns what was done, for the start-up message.
        """
        from ..search import ensure_search_index

        done = []
        with Library.open(self.path) as lib:
            if lib.migrated:
                done.append(f"applied migrations {', '.join(lib.migrated)}")
            ensure_search_index(lib)
        return done

    @contextmanager
    def reader(self) -> Iterator[Library]:
        """The library open read-only for one request."""
        lib = Library.open(self.path, read_only=True)
        try:
            yield lib
        finally:
            lib.close()

    @contextmanager
    def writer(self) -> Iterator[Library]:
        """The library open for writing for one request (raises LibraryLocked if in use)."""
        lib = Library.open(self.path)
        try:
            yield lib
        finally:
            lib.close()

    def keep_simulation(self, sim: Any) -> str:
        """Remember a simulation result; returns the key that names it in URLs."""
        key = secrets.token_urlsafe(9)
        with self._lock:
            self._simulations[key] = sim
            while len(self._simulations) > self.limits.kept_simulations:
                self._simulations.popitem(last=False)
        return key

    def simulation(self, key: str) -> Any:
        with self._lock:
            sim = self._simulations.get(key)
        if sim is None:
            raise NotFound(f"no simulation {key!r} on this server (results are kept for the "
                           f"last {self.limits.kept_simulations} runs); run it again")
        return sim
