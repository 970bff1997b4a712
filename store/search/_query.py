"""The structure-search query language: tokenizer, parser, AST and compiler to DuckDB SQL.

A query is a boolean expression of *terms*::

    RightForeArm.Xrotation ~ "^S?U"               any channel matching the name/glob
    all Right*.Xrotation ~ "^S?U"                 every matching channel of the motion
    LeftArm.Zrotation = SDU                       exact string (quoted or bare U/D/S)
    segments(RightArm.Xrotation) >= 3             total segments over the matching channels
    count(U in RightArm.*) > 2                    total U segments over the matching channels
    any count(D in *Leg*) >= 2                    ... in at least one channel (``all``: every)
    category = "walk"   subject = 2   description ~ "reach"   duration > 2

combined with ``and``, ``or``, ``not`` and parentheses (``not`` binds tightest, then
``and``, then ``or``).  Keywords are case-insensitive; channel names and globs are
case-sensitive (``*``, ``?`` and ``[...]`` are glob characters, as in DuckDB ``GLOB``).
Regexes are RE2 (DuckDB ``regexp_matches``; a partial match unless anchored).

The compiler emits a WHERE expression over the ``motions`` table whose structure terms
are semi-joins over integer ids: the channel glob is evaluated over the ``channel_names``
dictionary and the regex over the ``strings`` dictionary, and only the resulting integer
id sets meet the (large) ``structures`` table.  Every user value travels as a bound
``?`` parameter; the only identifiers pasted into the SQL are fixed column and table
names from this module (or a caller-given alias that is checked to be an identifier).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from analysis import QueryError

__all__ = [
    "METADATA_FIELDS",
    "And",
    "ChannelMatch",
    "Compiled",
    "Count",
    "Meta",
    "Not",
    "Or",
    "Selector",
    "Token",
    "compile_filter",
    "compile_query",
    "matched_spans",
    "parse",
    "tokenize",
]

# --------------------------------------------------------------------------- tokens

KEYWORDS = frozenset({"and", "or", "not", "any", "all", "in", "segments", "count"})

#: Query field -> (column of ``motions``, type).  ``subject``/``trial`` are stored as text
#: (CMU writes "02") but compare numerically when the query gives a number.
METADATA_FIELDS: dict[str, tuple[str, str]] = {
    "id": ("id", "number"),
    "name": ("name", "text"),
    "version": ("version", "number"),
    "origin": ("origin", "text"),
    "format": ("format", "text"),
    "category": ("category", "text"),
    "description": ("description", "text"),
    "subject": ("subject", "code"),
    "trial": ("trial", "code"),
    "fps": ("fps", "number"),
    "n_frames": ("n_frames", "number"),
    "frames": ("n_frames", "number"),
    "n_channels": ("n_channels", "number"),
    "duration": ("duration_s", "number"),
    "skeleton": ("skeleton_id", "number"),
}

_TOKEN_RE = re.compile(r"""
    (?P<ws>\s+)
  | (?P<lparen>\()
  | (?P<rparen>\))
  | (?P<op><=|>=|!=|==|=|<|>|~)
  | (?P<string>"(?:[^"\\]|\\.)*"|'(?:[^'\\]|\\.)*')
  | (?P<number>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?![A-Za-z0-9_.*?\[:]))
  | (?P<word>[A-Za-z0-9_.*?\[\]:\-]+)
""", re.VERBOSE)

_UNTERMINATED_RE = re.compile(r"""["']""")


@dataclass(frozen=True)
class Token:
    """One token; ``col`` is 1-based."""

    kind: str  # lparen rparen op string number word eof
    text: str
    col: int
    value: object = None


def _error(text: str, col: int, message: str) -> QueryError:
    caret = " " * (col - 1) + "^"
    return QueryError(f"column {col}: {message}\n  {text}\n  {caret}")


def _unescape(body: str) -> str:
    return re.sub(r"\\(.)", r"\1", body)


def tokenize(text: str) -> list[Token]:
    """Split a query into tokens (the last one is ``eof``).

    Raises
    ------
    QueryError
        On a character that starts no token or an unterminated string, naming the column.
    """
    if not isinstance(text, str):
        raise QueryError(f"query must be a string, got {type(text).__name__}")
    tokens: list[Token] = []
    pos = 0
    while pos < len(text):
        m = _TOKEN_RE.match(text, pos)
        if m is None:
            if _UNTERMINATED_RE.match(text, pos):
                raise _error(text, pos + 1, "unterminated string")
            raise _error(text, pos + 1, f"unexpected character {text[pos]!r}")
        kind = m.lastgroup or ""
        tok = m.group()
        if kind != "ws":
            value: object = None
            if kind == "string":
                value = _unescape(tok[1:-1])
            elif kind == "number":
                value = float(tok)
            elif kind == "op" and tok == "==":
                tok = "="
            tokens.append(Token(kind, tok, pos + 1, value))
        pos = m.end()
    tokens.append(Token("eof", "", len(text) + 1))
    return tokens


# --------------------------------------------------------------------------- AST


@dataclass(frozen=True)
class Selector:
    """A channel name or glob over ``channel_names.name``."""

    pattern: str
    col: int = 0

    @property
    def is_glob(self) -> bool:
        return any(c in self.pattern for c in "*?[")


@dataclass(frozen=True)
class ChannelMatch:
    """``[any|all] CHANNELS ~ REGEX`` or ``CHANNELS = STRING``."""

    quant: str  # "any" | "all"
    selector: Selector
    op: str  # "~" | "="
    value: str
    col: int = 0


@dataclass(frozen=True)
class Count:
    """``[any|all] segments(CHANNELS) CMP N`` / ``count(SYM in CHANNELS) CMP N``.

    Without a quantifier the count is the total over the motion's matching channels.
    """

    quant: str | None  # None (total), "any", "all"
    symbol: str | None  # None = segments, else "U" | "D" | "S"
    selector: Selector
    op: str
    value: float
    col: int = 0


@dataclass(frozen=True)
class Meta:
    """A filter on a column of ``motions``."""

    field: str
    op: str
    value: str | float
    col: int = 0


@dataclass(frozen=True)
class And:
    items: tuple[Node, ...]


@dataclass(frozen=True)
class Or:
    items: tuple[Node, ...]


@dataclass(frozen=True)
class Not:
    item: Node


Node = ChannelMatch | Count | Meta | And | Or | Not

_CMP = ("=", "!=", "<", "<=", ">", ">=")
_STRING_RE = re.compile(r"[UDS]+")


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = tokenize(text)
        self.i = 0

    # helpers
    @property
    def tok(self) -> Token:
        return self.tokens[self.i]

    def peek(self, k: int = 1) -> Token:
        return self.tokens[min(self.i + k, len(self.tokens) - 1)]

    def advance(self) -> Token:
        t = self.tokens[self.i]
        self.i = min(self.i + 1, len(self.tokens) - 1)
        return t

    def fail(self, message: str, tok: Token | None = None) -> QueryError:
        tok = tok or self.tok
        found = "end of query" if tok.kind == "eof" else repr(tok.text)
        return _error(self.text, tok.col, f"{message}, found {found}")

    def is_kw(self, word: str, tok: Token | None = None) -> bool:
        tok = tok or self.tok
        return tok.kind == "word" and tok.text.lower() == word

    def expect(self, kind: str, what: str, text: str | None = None) -> Token:
        if self.tok.kind != kind or (text is not None and self.tok.text != text):
            raise self.fail(f"expected {what}")
        return self.advance()

    # grammar
    def parse(self) -> Node:
        if self.tok.kind == "eof":
            raise _error(self.text, 1, "empty query")
        node = self.or_expr()
        if self.tok.kind != "eof":
            raise self.fail("expected 'and', 'or' or end of query")
        return node

    def or_expr(self) -> Node:
        items = [self.and_expr()]
        while self.is_kw("or"):
            self.advance()
            items.append(self.and_expr())
        return items[0] if len(items) == 1 else Or(tuple(items))

    def and_expr(self) -> Node:
        items = [self.not_expr()]
        while self.is_kw("and"):
            self.advance()
            items.append(self.not_expr())
        return items[0] if len(items) == 1 else And(tuple(items))

    def not_expr(self) -> Node:
        if self.is_kw("not"):
            self.advance()
            return Not(self.not_expr())
        return self.primary()

    def primary(self) -> Node:
        if self.tok.kind == "lparen":
            self.advance()
            node = self.or_expr()
            self.expect("rparen", "')'")
            return node
        return self.term()

    def selector(self) -> Selector:
        tok = self.tok
        if tok.kind == "word" or tok.kind == "string":
            self.advance()
            pattern = tok.value if tok.kind == "string" else tok.text
            if not pattern:
                raise _error(self.text, tok.col, "empty channel name")
            return Selector(str(pattern), tok.col)
        raise self.fail("expected a channel name or glob")

    def number(self) -> float:
        tok = self.tok
        if tok.kind != "number":
            raise self.fail("expected a number")
        self.advance()
        return float(tok.value)  # type: ignore[arg-type]

    def cmp_op(self) -> Token:
        if self.tok.kind != "op" or self.tok.text not in _CMP:
            raise self.fail("expected a comparison (=, !=, <, <=, >, >=)")
        return self.advance()

    def term(self) -> Node:
        start = self.tok
        quant: str | None = None
        if (self.is_kw("any") or self.is_kw("all")) and self.peek().kind in ("word", "string"):
            quant = self.advance().text.lower()
        tok = self.tok
        if tok.kind == "eof":
            raise self.fail("expected a term")
        if tok.kind == "word" and tok.text.lower() in ("segments", "count") \
                and self.peek().kind == "lparen":
            return self.count_term(quant, start)
        if tok.kind == "word" and quant is None and tok.text.lower() in METADATA_FIELDS:
            return self.meta_term()
        if tok.kind == "word" and tok.text.lower() in KEYWORDS:
            raise self.fail("expected a term")
        if tok.kind not in ("word", "string"):
            raise self.fail("expected a term (a channel, a metadata field, segments() or count())")
        sel = self.selector()
        op = self.tok
        if op.kind != "op" or op.text not in ("~", "="):
            raise self.fail("expected '~' (regex) or '=' (exact string) after the channel")
        self.advance()
        val = self.tok
        if op.text == "~":
            if val.kind != "string":
                raise self.fail("expected a quoted regex")
            pattern = str(val.value)
            try:
                re.compile(pattern)
            except re.error as e:
                raise _error(self.text, val.col + 1 + (e.pos or 0), f"bad regex: {e.msg}") from e
            self.advance()
            return ChannelMatch(quant or "any", sel, "~", pattern, start.col)
        if val.kind == "string":
            string = str(val.value)
        elif val.kind == "word":
            string = val.text
        else:
            raise self.fail("expected a structure string of U, D, S")
        if not _STRING_RE.fullmatch(string):
            raise _error(self.text, val.col,
                         f"a structure string has only the symbols U, D, S, got {string!r}")
        self.advance()
        return ChannelMatch(quant or "any", sel, "=", string, start.col)

    def count_term(self, quant: str | None, start: Token) -> Node:
        fn = self.advance().text.lower()
        self.expect("lparen", "'('")
        symbol: str | None = None
        if fn == "count":
            sym = self.tok
            if sym.kind != "word" or sym.text.upper() not in ("U", "D", "S"):
                raise self.fail("expected a symbol U, D or S")
            symbol = sym.text.upper()
            self.advance()
            if not self.is_kw("in"):
                raise self.fail("expected 'in'")
            self.advance()
        sel = self.selector()
        self.expect("rparen", "')'")
        op = self.cmp_op()
        value = self.number()
        return Count(quant, symbol, sel, op.text, value, start.col)

    def meta_term(self) -> Node:
        tok = self.advance()
        fname = tok.text.lower()
        _, ftype = METADATA_FIELDS[fname]
        op = self.tok
        if op.kind != "op":
            raise self.fail(f"expected a comparison after {fname!r}")
        self.advance()
        val = self.tok
        if op.text == "~":
            if ftype == "number":
                raise _error(self.text, op.col, f"{fname!r} is a number; '~' needs a text field")
            if val.kind != "string":
                raise self.fail("expected a quoted regex")
            try:
                re.compile(str(val.value))
            except re.error as e:
                raise _error(self.text, val.col + 1 + (e.pos or 0), f"bad regex: {e.msg}") from e
            self.advance()
            return Meta(fname, "~", str(val.value), tok.col)
        if ftype == "text" and op.text not in ("=", "!="):
            raise _error(self.text, op.col, f"{fname!r} is text: use =, != or ~")
        if val.kind == "number":
            if ftype == "text":
                raise self.fail(f"expected a quoted value for {fname!r}")
            self.advance()
            return Meta(fname, op.text, float(val.value), tok.col)  # type: ignore[arg-type]
        if val.kind in ("string", "word") and not (val.kind == "word" and val.text.lower() in KEYWORDS):
            if ftype == "number":
                raise self.fail(f"expected a number for {fname!r}")
            if ftype == "code" and op.text not in ("=", "!="):
                raise _error(self.text, op.col, f"compare {fname!r} with a number to use {op.text}")
            self.advance()
            return Meta(fname, op.text, str(val.value if val.kind == "string" else val.text), tok.col)
        raise self.fail(f"expected a value for {fname!r}")


def parse(text: str) -> Node:
    """Parse a query into its AST.

    Raises
    ------
    QueryError
        ``column N: expected ...`` followed by the query and a caret under column N.
    """
    return _Parser(text).parse()


# --------------------------------------------------------------------------- compiler

_IDENT_RE = re.compile(r"[A-Za-z_][A-Za-z_0-9]*(?:\.[A-Za-z_][A-Za-z_0-9]*)?")

#: Python-side comparison used to decide questions about counts (never user SQL).
_PY_CMP: dict[str, Callable[[float, float], bool]] = {
    "=": lambda a, b: a == b, "!=": lambda a, b: a != b, "<": lambda a, b: a < b,
    "<=": lambda a, b: a <= b, ">": lambda a, b: a > b, ">=": lambda a, b: a >= b,
}
_SQL_CMP = {"=": "=", "!=": "<>", "<": "<", "<=": "<=", ">": ">", ">=": ">="}
_COUNT_COL = {None: "n_segments", "U": "n_u", "D": "n_d", "S": "n_s"}

#: Resolves a selector / value set to integer ids (``search`` evaluates the dictionaries
#: first and passes id lists; ``compile_filter`` leaves them as SQL subqueries).
Resolver = Callable[[str, object], list[int]]


@dataclass
class Compiled:
    """Output of :func:`compile_query`.

    Attributes
    ----------
    where : str
        SQL boolean expression over the motions alias.
    params : list
        Values for its ``?`` placeholders, in order.
    terms : list of (ChannelMatch | Count, bool)
        Structure terms with their polarity (True = not under an odd number of ``not``);
        the positive ones are the terms whose channels a result lists as ``matches``.
    """

    where: str
    params: list = field(default_factory=list)
    terms: list = field(default_factory=list)

    def __iter__(self):
        # the contract's shape: ``sql, params = compile_query(ast, param_set_id)``
        return iter((self.where, self.params))


class _Compiler:
    def __init__(self, param_set_id: int, alias: str, source: str,
                 resolve: Resolver | None) -> None:
        for ident in (alias, source):
            if not _IDENT_RE.fullmatch(ident):
                raise QueryError(f"not an SQL identifier: {ident!r}")
        self.ps = int(param_set_id)
        self.alias = alias
        self.src = source
        self.resolve = resolve
        self.terms: list[tuple[Node, bool]] = []

    # id sets -----------------------------------------------------------------
    def id_list(self, ids: Sequence[int]) -> tuple[str, list]:
        ids = [int(i) for i in ids]
        if not ids:
            return "NULL", []  # x IN (NULL) is never true
        if len(ids) <= 64:
            return ", ".join("?" * len(ids)), ids
        return "SELECT unnest(?::BIGINT[])", [ids]

    def names(self, sel: Selector) -> tuple[str, list]:
        if self.resolve is not None:
            return self.id_list(self.resolve("names", sel))
        op = "GLOB" if sel.is_glob else "="
        return f"SELECT id FROM channel_names WHERE name {op} ?", [sel.pattern]

    def strings(self, term: Node) -> tuple[str, list]:
        """Ids of the dictionary strings a ChannelMatch (or per-channel Count) accepts."""
        if self.resolve is not None:
            return self.id_list(self.resolve("strings", term))
        sql, params = string_predicate(term)
        return f"SELECT id FROM strings WHERE {sql}", params

    # nodes -------------------------------------------------------------------
    def node(self, n: Node, positive: bool) -> tuple[str, list]:
        if isinstance(n, (And, Or)):
            parts = [self.node(x, positive) for x in n.items]
            joiner = " AND " if isinstance(n, And) else " OR "
            return "(" + joiner.join(p for p, _ in parts) + ")", [v for _, ps in parts for v in ps]
        if isinstance(n, Not):
            sql, params = self.node(n.item, not positive)
            return f"(NOT {sql})", params
        if isinstance(n, Meta):
            return self.meta(n)
        self.terms.append((n, positive))
        sub, params = self.motion_set(n)
        return f"({self.alias}.id IN ({sub}))", params

    def motion_set(self, n: Node) -> tuple[str, list]:
        """SQL selecting the motion ids for which a structure term holds."""
        names_sql, names_p = self.names(n.selector)  # type: ignore[union-attr]
        where = f"WHERE s.param_set_id = ? AND s.name_id IN ({names_sql})"
        base = f"FROM {self.src} s {where}"
        base_p = [self.ps, *names_p]
        quant = n.quant  # type: ignore[union-attr]
        if isinstance(n, Count) and quant is None:
            col = _COUNT_COL[n.symbol]
            sql = (f"SELECT s.motion_id FROM {self.src} s JOIN strings t ON t.id = s.string_id "
                   f"{where} GROUP BY s.motion_id HAVING sum(t.{col}) {_SQL_CMP[n.op]} ?")
            return sql, [*base_p, n.value]
        str_sql, str_p = self.strings(n)
        if quant == "any":
            return f"SELECT s.motion_id {base} AND s.string_id IN ({str_sql})", [*base_p, *str_p]
        # all: the motion has matching channels and none of them fails
        sql = (f"SELECT s.motion_id FROM {self.src} s LEFT JOIN ({str_sql}) r(id) "
               f"ON r.id = s.string_id WHERE s.param_set_id = ? AND s.name_id IN ({names_sql}) "
               f"GROUP BY s.motion_id HAVING count(r.id) = count(*)")
        return sql, [*str_p, self.ps, *names_p]

    def meta(self, n: Meta) -> tuple[str, list]:
        column, ftype = METADATA_FIELDS[n.field]
        col = f"{self.alias}.{column}"
        if n.op == "~":
            return f"regexp_matches(coalesce({col}, ''), ?)", [n.value]
        op = _SQL_CMP[n.op]
        if isinstance(n.value, float):
            if ftype == "code":
                col = f"TRY_CAST({col} AS DOUBLE)"
            return f"coalesce({col} {op} ?, false)", [n.value]
        if n.op == "!=":
            return f"({col} IS DISTINCT FROM ?)", [n.value]
        return f"coalesce({col} = ?, false)", [n.value]


def string_predicate(term: Node) -> tuple[str, list]:
    """SQL predicate over the ``strings`` dictionary (columns unqualified) for a term.

    For a :class:`ChannelMatch` it is the regex / equality; for a per-channel :class:`Count`
    (``any``/``all``) the symbol-count comparison.
    """
    if isinstance(term, ChannelMatch):
        if term.op == "~":
            return "regexp_matches(string, ?)", [term.value]
        return "string = ?", [term.value]
    if isinstance(term, Count):
        return f"{_COUNT_COL[term.symbol]} {_SQL_CMP[term.op]} ?", [term.value]
    raise QueryError(f"not a structure term: {term!r}")


def compile_query(ast: Node | str, param_set_id: int, *, alias: str = "m",
                  source: str = "structures", resolve: Resolver | None = None) -> Compiled:
    """Compile a parsed query into a parameterised WHERE expression over ``motions``.

    Parameters
    ----------
    ast : Node or str
        Output of :func:`parse` (a string is parsed first).
    param_set_id : int
        Structures of this analysis parameter set are searched.
    alias : str
        Alias (or table name) of ``motions`` in the caller's FROM clause.
    source : str
        Table holding the structure rows (``structures`` or the search index, same columns).
    resolve : callable, optional
        ``resolve("names", Selector)`` / ``resolve("strings", term)`` -> list of ids; when
        given, dictionary lookups are done up front and only id lists reach the big table.

    Returns
    -------
    Compiled
    """
    if isinstance(ast, str):
        ast = parse(ast)
    c = _Compiler(param_set_id, alias, source, resolve)
    where, params = c.node(ast, True)
    return Compiled(where, params, c.terms)


def compile_filter(query_text: str, param_set_id: int, *, alias: str = "m",
                   source: str = "structures") -> tuple[str, list]:
    """``(sql_where_over_motions, params)`` for reuse by ``ls --where`` and ``simulate --where``.

    Example::

        where, params = compile_filter('category = "walk" and LeftUpLeg.Xrotation ~ "UD"', ps)
        con.execute(f"SELECT m.id, m.name FROM motions m WHERE {where}", params)

    The SQL is self-contained (dictionary lookups are subqueries) and refers to the
    motions table by ``alias``.
    """
    compiled = compile_query(parse(query_text), param_set_id, alias=alias, source=source)
    return compiled.where, compiled.params


# --------------------------------------------------------------------------- highlighting

def _positive_matches(n: Node, positive: bool = True) -> list[ChannelMatch]:
    if isinstance(n, ChannelMatch):
        return [n] if positive else []
    if isinstance(n, (And, Or)):
        return [m for item in n.items for m in _positive_matches(item, positive)]
    if isinstance(n, Not):
        return _positive_matches(n.item, not positive)
    return []


def matched_spans(ast: Node | str, channel: str, string: str) -> list[tuple[int, int]]:
    """Where the query's pattern terms match a channel's string, for highlighting.

    Every ``~`` / ``=`` term that is not negated and whose selector names ``channel``
    contributes its first match (the span the search's coverage score counts: see
    docs/search.md); overlapping spans are merged.  Python's ``re`` stands in for RE2,
    which agrees with it on the U/D/S patterns the language is for.

    Returns
    -------
    list of (start, end)
        Character offsets into ``string``, sorted and disjoint.
    """
    import fnmatch

    if isinstance(ast, str):
        ast = parse(ast)
    spans = []
    for m in _positive_matches(ast):
        if not fnmatch.fnmatchcase(channel, m.selector.pattern):
            continue
        if m.op == "=":
            if string == m.value:
                spans.append((0, len(string)))
            continue
        try:
            hit = re.search(m.value, string)
        except re.error:
            continue
        if hit is not None and hit.end() > hit.start():
            spans.append(hit.span())
    merged: list[tuple[int, int]] = []
    for a, b in sorted(spans):
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(b, merged[-1][1]))
        else:
            merged.append((a, b))
    return merged
