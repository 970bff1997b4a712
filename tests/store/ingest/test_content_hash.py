"""Content hashes: BLAKE3 for new files, the old SHA-256 hashes still recognised.

A library written before BLAKE3 records ``hashlib.sha256(file bytes).hexdigest()``; the
tests make one by writing exactly that (computed here with hashlib, independently of
the code under test) into a library's rows, with and without the file sizes.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import blake3
import pytest

from store import Library
from store.ingest import ingest
from store.library import _hashes


def _src(tmp_path, samples_dir):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("02_01.bvh", "06_03.bvh"):
        shutil.copy(samples_dir / name, src)
    return src


def _rows(lib):
    return lib.con.execute("SELECT id, source_path, content_hash, superseded_by FROM motions "
                           "ORDER BY id").fetchall()


def _make_old(lib, sizes: bool = True) -> dict[int, str]:
    """Turn the library's hashes into the pre-BLAKE3 form: sha256 of each source file."""
    old = {}
    for mid, path, _, _ in _rows(lib):
        old[mid] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        lib.con.execute("UPDATE motions SET content_hash = ? WHERE id = ?", [old[mid], mid])
    if not sizes:
        lib.con.execute("UPDATE motions SET file_size = NULL")
    return old


def test_new_hashes_are_blake3_of_the_file_bytes(tmp_path, samples_dir):
    src = _src(tmp_path, samples_dir)
    with Library.open(tmp_path / "lib", create=True) as lib:
        assert ingest(lib, [src], jobs=1).ingested == 2
        for _, path, h, _ in _rows(lib):
            assert h == "blake3:" + blake3.blake3(Path(path).read_bytes()).hexdigest()
            assert not _hashes.is_legacy(h)


@pytest.mark.parametrize("sizes", [True, False], ids=["with-sizes", "old-rows-without-sizes"])
def test_reingest_of_an_old_library_skips_unchanged_files_by_their_sha256(
        tmp_path, samples_dir, sizes):
    src = _src(tmp_path, samples_dir)
    with Library.open(tmp_path / "lib", create=True) as lib:
        ingest(lib, [src], jobs=1)
        old = _make_old(lib, sizes)
        counts = lib.counts()
        again = ingest(lib, [src], jobs=2)
        assert (again.ingested, again.skipped, again.failed) == (0, 2, [])
        assert sorted(again.skipped_motions) == sorted(old)
        assert lib.counts() == counts
        # the old rows keep their hashes (nothing is rewritten)
        assert {mid: h for mid, _, h, _ in _rows(lib)} == old
        # the same content at another path is present too
        shutil.copy(src / "06_03.bvh", tmp_path / "elsewhere.bvh")
        moved = ingest(lib, [tmp_path / "elsewhere.bvh"], jobs=1)
        assert (moved.ingested, moved.skipped) == (0, 1)
        assert moved.skipped_motions == [lib.resolve("06_03")]

        # a changed file at a known path: a new version with a BLAKE3 hash supersedes it
        path = src / "02_01.bvh"
        raw = path.read_bytes()
        path.write_bytes(raw.replace(b"\n", b"\r\n", 1))  # same numbers, other bytes
        old_id = lib.resolve("02_01")
        changed = ingest(lib, [src], jobs=1)
        assert (changed.ingested, changed.skipped) == (1, 1)
        new_id = lib.resolve("02_01")
        assert lib.motion_info(old_id)["superseded_by"] == new_id
        new_hash = {m: h for m, _, h, _ in _rows(lib)}[new_id]
        assert new_hash == "blake3:" + blake3.blake3(path.read_bytes()).hexdigest()
        # and it is idempotent in its turn
        assert ingest(lib, [src], jobs=1).skipped == 2


def test_a_new_library_never_computes_the_old_hash(tmp_path, samples_dir, monkeypatch):
    src = _src(tmp_path, samples_dir)

    def refuse(raw):
        raise AssertionError("SHA-256 computed for a library without old hashes")

    monkeypatch.setattr(_hashes, "legacy_hash", refuse)
    with Library.open(tmp_path / "lib", create=True) as lib:
        assert ingest(lib, [src], jobs=1).ingested == 2
        assert ingest(lib, [src], jobs=1).skipped == 2


def test_old_hashes_are_checked_only_for_files_of_an_old_row_size(tmp_path, samples_dir):
    src = _src(tmp_path, samples_dir)
    with Library.open(tmp_path / "lib", create=True) as lib:
        ingest(lib, [src / "02_01.bvh"], jobs=1)
        _make_old(lib)
        known = lib.known_content()
    size = (src / "02_01.bvh").stat().st_size
    assert known.legacy_sizes == {size}
    calls = []
    raw = (src / "06_03.bvh").read_bytes()
    real = _hashes.legacy_hash
    _hashes.legacy_hash = lambda b: calls.append(len(b)) or real(b)
    try:
        assert known.match(_hashes.content_hash(raw), raw, len(raw)) is None
        assert calls == []  # another size: no second hash
        raw = (src / "02_01.bvh").read_bytes()
        assert known.match(_hashes.content_hash(raw), raw, len(raw)) == \
            hashlib.sha256(raw).hexdigest()
        assert calls == [size]
    finally:
        _hashes.legacy_hash = real


def test_file_matches_reads_both_forms(tmp_path, samples_dir):
    f = samples_dir / "02_01.bvh"
    raw = f.read_bytes()
    assert _hashes.file_matches(f, hashlib.sha256(raw).hexdigest())
    assert _hashes.file_matches(f, "blake3:" + blake3.blake3(raw).hexdigest())
    assert not _hashes.file_matches(f, hashlib.sha256(raw + b" ").hexdigest())
    assert not _hashes.file_matches(f, "blake3:" + blake3.blake3(raw + b" ").hexdigest())
    assert not _hashes.file_matches(f, "md5:0")
