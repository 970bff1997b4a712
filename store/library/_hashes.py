"""Content hashes of source files: what ingest's idempotency and ``repair`` compare.

A motion ingested from a file records the hash of the file's bytes
(``motions.content_hash``).  This version writes ``blake3:<64 hex>``: BLAKE3 with one
thread, 2-3x faster than SHA-256 here (read + hash was the fourth-largest part of a
worker's CPU).  Libraries written before hold bare SHA-256 hex digests (64 hex digits,
no prefix) and are not rewritten: a hash is read by its form, so both kinds coexist in
one library, and a future algorithm gets its own prefix.

Idempotency across the two (docs/store.md, Ingest details): a file is skipped when its
BLAKE3 hash is current in the library, or when the library still holds current SHA-256
hashes of files of the file's exact byte size and its SHA-256 is one of them.  So
re-ingesting an old library's folder skips every unchanged file (and keeps its row and
hash as they were), while a new library, or a file whose size no old row has, never
pays for the second hash.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import blake3

#: Prefix of the content hashes this version writes.
CONTENT_PREFIX = "blake3:"
#: A hash written before BLAKE3: SHA-256 as 64 lowercase hex digits, no prefix.
_LEGACY = re.compile(r"[0-9a-f]{64}")
_CHUNK = 1 << 20


def content_hash(raw: bytes | memoryview) -> str:
    """``blake3:<hex>`` of a file's bytes (the hash ingest records)."""
    return CONTENT_PREFIX + blake3.blake3(raw, max_threads=1).hexdigest()


def legacy_hash(raw: bytes | memoryview) -> str:
    """The SHA-256 hex digest libraries recorded before BLAKE3."""
    return hashlib.sha256(raw).hexdigest()


def is_legacy(stored: str) -> bool:
    """Whether a recorded content hash is the old bare SHA-256 form."""
    return _LEGACY.fullmatch(stored) is not None


def file_content_hash(path: Path, *, legacy: bool = False) -> tuple[str, int]:
    """``(hash, size)`` of a file read in 1 MiB pieces (``legacy``: SHA-256)."""
    h = hashlib.sha256() if legacy else blake3.blake3(max_threads=1)
    size = 0
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
            size += len(chunk)
    return (h.hexdigest() if legacy else CONTENT_PREFIX + h.hexdigest()), size


def file_matches(path: Path, stored: str) -> bool:
    """Whether the file's bytes still hash to ``stored`` (either form)."""
    if stored.startswith(CONTENT_PREFIX):
        return file_content_hash(path)[0] == stored
    if is_legacy(stored):
        return file_content_hash(path, legacy=True)[0] == stored
    return False


@dataclass(frozen=True)
class KnownContent:
    """The content hashes of a library's current file motions, as a worker checks them.

    ``hashes`` holds both forms; ``legacy_sizes`` the byte sizes of the files whose hash
    is the old SHA-256 (``None`` among them when an old row has no size: then every file
    is checked with SHA-256 too).
    """

    hashes: frozenset[str] = frozenset()
    legacy_sizes: frozenset[int | None] = frozenset()

    def __contains__(self, h: object) -> bool:
        return h in self.hashes

    def match(self, new_hash: str, raw: bytes | memoryview | None, size: int,
              path: Path | None = None) -> str | None:
        """The recorded hash this file matches (``new_hash`` or an old SHA-256), or None.

        ``raw`` are the file's bytes when in memory; otherwise ``path`` is read again,
        only when a SHA-256 comparison is needed.
        """
        if new_hash in self.hashes:
            return new_hash
        if not self.legacy_sizes or (size not in self.legacy_sizes
                                     and None not in self.legacy_sizes):
            return None
        old = legacy_hash(raw) if raw is not None else file_content_hash(path, legacy=True)[0]
        return old if old in self.hashes else None


def known_content(con: Any) -> KnownContent:
    """The content hashes of a catalog's current file motions (DuckDB connection ``con``),
    with the byte sizes of the files whose hash is the old SHA-256 form."""
    rows = con.execute("SELECT content_hash, file_size FROM motions WHERE superseded_by IS NULL "
                       "AND origin = 'file'").fetchall()
    return KnownContent(frozenset(h for h, _ in rows),
                        frozenset(size for h, size in rows if is_legacy(h)))
