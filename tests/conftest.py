"""Shared test fixtures: where the real data lives.

The real public motion files the tests read live inside the repository, in
``tests/data`` (origin and licence of each in ``tests/data/SOURCES.md``).  The suite reads
nothing outside the checkout: there is deliberately no environment variable pointing
elsewhere.  Tests that need a file fail loudly when it is missing rather than skipping.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA_DIR = REPO / "tests" / "data"
SAMPLES = REPO / "store" / "data" / "samples"


def _require(path: Path) -> Path:
    if not path.exists():
        raise FileNotFoundError(
            f"test data {path} is missing from the checkout (see tests/data/SOURCES.md)"
        )
    return path


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return _require(DATA_DIR)


@pytest.fixture(scope="session")
def cmu_bvh_files() -> list[Path]:
    files = sorted(_require(DATA_DIR / "cmu" / "bvh").rglob("*.bvh"))
    assert len(files) == 23
    return files


@pytest.fixture(scope="session")
def all_bvh_files() -> list[Path]:
    """Every public BVH in tests/data: 23 CMU trials and 8 quirk files (not the files cut
    down from them in ``derived/``)."""
    files = sorted(p for p in _require(DATA_DIR).rglob("*.bvh")
                   if "derived" not in p.relative_to(DATA_DIR).parts)
    assert len(files) == 31
    return files


@pytest.fixture(scope="session")
def samples_dir() -> Path:
    return _require(SAMPLES)


@pytest.fixture(scope="session")
def cmu_lib_dir(tmp_path_factory, data_dir):
    """A library of the 23 CMU BVH trials with their metadata (ingested once per run)."""
    from store import Library
    from store.ingest import ingest

    d = tmp_path_factory.mktemp("cmu_search") / "lib"
    with Library.open(d, create=True) as lib:
        result = ingest(lib, [data_dir / "cmu" / "bvh"],
                        metadata=data_dir / "cmu" / "trials.csv", jobs=1)
        assert result.ingested == 23 and not result.failed
    return d


@pytest.fixture()
def cmu_lib(cmu_lib_dir):
    from store import Library

    with Library.open(cmu_lib_dir) as lib:
        yield lib


# The suite must pass on a clone with nothing beside it: any attempt to open a file in a
# ``shared`` folder next to the checkout (where developers keep the larger corpora the
# benchmarks read) is recorded by an audit hook and fails the run at the end.
_OUTSIDE = REPO.parent / "shared"
_outside_reads: list[str] = []


def _audit(event: str, args: tuple) -> None:
    if event == "open" and args and isinstance(args[0], (str, bytes, os.PathLike)):
        try:
            path = os.path.abspath(os.fsdecode(args[0]))
        except (TypeError, ValueError):
            return
        if path.startswith(str(_OUTSIDE) + os.sep):
            _outside_reads.append(path)


sys.addaudithook(_audit)


def pytest_sessionfinish(session, exitstatus):
    if _outside_reads:
        session.exitstatus = 1
        print(f"\nERROR: the tests read {len(_outside_reads)} file(s) outside the checkout, "
              f"e.g. {_outside_reads[0]}; test data belongs in tests/data")
