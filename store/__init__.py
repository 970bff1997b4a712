"""Formats, DuckDB/Parquet persistence, ingest, queries, reports and the CLI.

The public names are loaded on first use, so that ``import store`` (and every CLI
start) does not pay for DuckDB, SQLAlchemy and matplotlib until they are needed.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Library": "._library",
    "ingest": "._ingest",
    "analyze": "._ingest",
    "IngestResult": "._ingest",
    "search": "._search",
    "search_rows": "._search",
    "similar": "._search",
    "structure_groups": "._search",
    "parse": ".query",
    "compile_query": ".query",
    "compile_filter": ".query",
    "report": "._report",
    "write_report_html": "._report",
    "simulate": "._simulate",
    "validate": "._validate",
    "load_source": "._source",
    "analyse_motion": "._analyse",
    "channel_eps_dx": "._analyse",
    "structure_of_file": "._analyse",
    "run_demo": "._demo",
}

__all__ = [  # noqa: RUF022 (same order as _EXPORTS)
    "Library",
    "ingest",
    "analyze",
    "IngestResult",
    "search",
    "search_rows",
    "similar",
    "structure_groups",
    "parse",
    "compile_query",
    "compile_filter",
    "report",
    "write_report_html",
    "simulate",
    "validate",
    "load_source",
    "analyse_motion",
    "channel_eps_dx",
    "structure_of_file",
    "run_demo",
]


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'store' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value
    return value
