"""Shared test fixtures: where the real data lives.

The real public motion files sit beside the checkout in ``../shared/data`` (CI lays a
copy there too); ``MOTIONLIB_SHARED_DATA`` overrides the location.  Tests that need
them fail loudly when they are missing rather than skipping silently.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("MOTIONLIB_SHARED_DATA", REPO.parent / "shared" / "data"))
SAMPLES = REPO / "store" / "data" / "samples"


def _require(path: Path) -> Path:
    if not path.exists():
        raise FileNotFoundError(
            f"test data {path} is missing; set MOTIONLIB_SHARED_DATA to the shared/data folder"
        )
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return _require(SHARED_DATA)


@pytest.fixture(scope="session")
def cmu_bvh_files() -> list[Path]:
    files = sorted(_require(SHARED_DATA / "cmu" / "bvh").rglob("*.bvh"))
    assert len(files) == 23
    return files


@pytest.fixture(scope="session")
def all_bvh_files() -> list[Path]:
    """Every BVH in shared/data: 23 CMU trials and 8 quirk files."""
    files = sorted(_require(SHARED_DATA).rglob("*.bvh"))
    assert len(files) == 31
    return files


@pytest.fixture(scope="session")
def samples_dir() -> Path:
    return _require(SAMPLES)
