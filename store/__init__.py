"""Formats, DuckDB/Parquet persistence, ingest, queries, reports and the CLI.

Subpackages, bottom to top: ``formats`` (file formats), ``library`` (catalog, schema,
migrations, frames, writer), ``ingest``, ``search``, ``simulate`` (retrieval,
simulation, validation, retargeting), ``report`` (report and plots), ``cli``.
:class:`Library` (``store._api``) is the one door over all of them.

The public names are loaded on first use, so that ``import store`` (and every CLI
start) does not pay for DuckDB, SQLAlchemy and matplotlib until they are needed.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Library": "._api",
    "Match": ".search",
    "Matches": ".search",
    "Neighbours": ".search",
    "Retargeted": ".simulate",
    "Simulation": ".simulate",
    "Validation": ".simulate",
    "Variation": ".simulate",
    "Report": ".report",
    "analyze": ".ingest",
    "IngestResult": ".ingest",
    "search_rows": ".search",
    "similar": ".search",
    "structure_groups": ".search",
    "parse": ".search",
    "compile_query": ".search",
    "compile_filter": ".search",
    "write_report_html": ".report",
    "validate": ".simulate",
    "load_source": ".simulate",
    "analyse_motion": ".ingest",
    "channel_eps_dx": ".ingest",
    "structure_of_file": ".ingest",
    "run_demo": "._demo",
}

#: The subpackages (``store.ingest``, ``store.search``, ...) are modules, so the
#: functions of the same name are reached through them (``store.search.search``) or,
#: better, through :class:`Library`.
__all__ = [  # noqa: RUF022 (same order as _EXPORTS)
    "Library",
    "Match",
    "Matches",
    "Neighbours",
    "Retargeted",
    "Simulation",
    "Validation",
    "Variation",
    "Report",
    "analyze",
    "IngestResult",
    "search_rows",
    "similar",
    "structure_groups",
    "parse",
    "compile_query",
    "compile_filter",
    "write_report_html",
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
