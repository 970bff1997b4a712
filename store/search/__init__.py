"""Finding motions by structure: the query language, the search engine and its index.

* ``_query``: the language (``all *UpLeg.Xrotation ~ "UDU" and category = "walk"``):
  tokenizer, parser to an AST (:class:`ChannelMatch`, :class:`Count`, :class:`Meta`,
  :class:`And`, :class:`Or`, :class:`Not` over :class:`Selector`), compilation of
  metadata filters to SQL.
* ``_search``: :func:`search` over the ``motion_strings`` view and the sorted search
  index, :func:`similar` (edit distance between structure strings) and
  :func:`structure_groups`.
* ``_matrix``: the evaluation of boolean queries on the string-id matrix;
  ``_partitions``: the matrix on disk (per channel codes in row-block partitions,
  memory-mapped, with postings) and its per-partition operations; ``_kernels``: their
  numba loops.
* ``_results``: :class:`Match` / :class:`Neighbour` records (what :class:`store.Library`
  returns; the functions return Arrow tables).

See docs/search.md.
"""

from ._query import (
    And,
    ChannelMatch,
    Count,
    Meta,
    Not,
    Or,
    Selector,
    compile_filter,
    compile_query,
    matched_spans,
    parse,
    tokenize,
)
from ._results import Match, Matches, Neighbour, Neighbours
from ._search import (
    ensure_search_index,
    ensure_views,
    rebuild_search_index,
    search,
    search_rows,
    similar,
    structure_groups,
)

__all__ = [
    "And",
    "ChannelMatch",
    "Count",
    "Match",
    "Matches",
    "Meta",
    "Neighbour",
    "Neighbours",
    "Not",
    "Or",
    "Selector",
    "compile_filter",
    "compile_query",
    "ensure_search_index",
    "ensure_views",
    "matched_spans",
    "parse",
    "rebuild_search_index",
    "search",
    "search_rows",
    "similar",
    "structure_groups",
    "tokenize",
]
