"""The query language: tokenizer, parser, error columns, compiled SQL and injection."""

from __future__ import annotations

import pytest
from test_search import QUERIES, library_rows, reference_eval

from analysis import QueryError
from store.search import (
    And,
    ChannelMatch,
    Count,
    Meta,
    Not,
    Or,
    Selector,
    compile_filter,
    compile_query,
    parse,
    search,
    tokenize,
)


def test_terms_parse_to_their_nodes():
    assert parse('RightForeArm.Xrotation ~ "^S?U"') == \
        ChannelMatch("any", Selector("RightForeArm.Xrotation", 1), "~", "^S?U", 1)
    m = parse('all Right*.Xrotation ~ "^S?U"')
    assert isinstance(m, ChannelMatch) and m.quant == "all" and m.selector.is_glob
    assert parse("LeftArm.Zrotation = SDU").value == "SDU"
    assert parse('LeftArm.Zrotation = "SDU"').value == "SDU"
    c = parse("segments(RightArm.Xrotation) >= 3")
    assert isinstance(c, Count) and c.symbol is None and c.quant is None and c.value == 3.0
    c = parse("any count(u in RightArm.*) > 2")
    assert (c.quant, c.symbol, c.selector.pattern, c.op) == ("any", "U", "RightArm.*", ">")
    assert parse('category = "walk"') == Meta("category", "=", "walk", 1)
    assert parse("subject = 2").value == 2.0
    assert parse("name = 02_06").value == "02_06"
    assert parse('description ~ "reach"').op == "~"
    assert parse("duration > 2.5").value == 2.5
    assert parse("'weird name.X' ~ \"U\"").selector.pattern == "weird name.X"
    assert parse("mixamorig:Hips.Xrotation ~ \"U\"").selector.pattern == "mixamorig:Hips.Xrotation"


def test_precedence_not_then_and_then_or():
    n = parse('a ~ "U" or b ~ "D" and not c ~ "S"')
    assert isinstance(n, Or) and isinstance(n.items[1], And)
    assert isinstance(n.items[1].items[1], Not)
    n = parse('(a ~ "U" or b ~ "D") and c ~ "S"')
    assert isinstance(n, And) and isinstance(n.items[0], Or)
    n = parse('NOT a ~ "U" AND b ~ "D"')  # keywords are case-insensitive
    assert isinstance(n, And) and isinstance(n.items[0], Not)


@pytest.mark.parametrize("text, col, message", [
    ('RightArm.Xrotation ~ ', 22, "expected a quoted regex"),
    ('RightArm.Xrotation ~ "("', 23, "bad regex"),
    ("a = SDX", 5, "only the symbols U, D, S"),
    ('(a ~ "U"', 9, "expected ')'"),
    ('a ~ "U" b ~ "D"', 9, "expected 'and', 'or' or end of query"),
    ('category > "x"', 10, "is text"),
    ('x ~ "U', 5, "unterminated string"),
    ('duration ~ "x"', 10, "is a number"),
    ("", 1, "empty query"),
    ("count(X in a) > 1", 7, "expected a symbol U, D or S"),
    ("count(U a) > 1", 9, "expected 'in'"),
    ("segments(a) > x", 15, "expected a number"),
    ("a # b", 3, "unexpected character"),
    ('a ~ "U" and', 12, "expected a term"),
    ('category = "walk" and (', 24, "expected a term"),
    ("subject > \"2\"", 9, "compare 'subject' with a number"),
])
def test_errors_point_at_the_column(text, col, message):
    with pytest.raises(QueryError) as e:
        parse(text)
    msg = str(e.value)
    assert msg.startswith(f"column {col}: ")
    assert message in msg
    lines = msg.splitlines()
    assert lines[1] == f"  {text}"
    assert lines[2] == "  " + " " * (col - 1) + "^"


def test_tokenizer_columns_and_kinds():
    toks = tokenize('all Right*.Xrotation ~ "a\\"b" and n_frames >= 10')
    assert [(t.kind, t.col) for t in toks] == [
        ("word", 1), ("word", 5), ("op", 22), ("string", 24), ("word", 31), ("word", 35),
        ("op", 44), ("number", 47), ("eof", 49)]
    assert toks[3].value == 'a"b'


INJECTIONS = [
    "'; DROP TABLE motions; --",
    '"; DROP TABLE motions; --',
    "x') OR 1=1 --",
    "Robert'); DELETE FROM structures; --",
]


@pytest.mark.parametrize("payload", INJECTIONS)
def test_user_values_never_reach_the_sql_text(payload):
    escaped = payload.replace("\\", "\\\\").replace('"', '\\"')
    for q in (f'RightArm.Xrotation ~ "{escaped}"', f'"{escaped}" ~ "U"',
              f'category = "{escaped}"', f'description ~ "{escaped}"',
              f'count(U in "{escaped}") > 1'):
        try:
            sql, params = compile_filter(q, 1)
        except QueryError as e:  # rejected (e.g. an unbalanced ')' in a regex)
            assert "bad regex" in str(e)
            continue
        assert payload not in sql
        assert "DROP" not in sql and "DELETE" not in sql
        assert payload in params


def test_identifiers_are_checked():
    with pytest.raises(QueryError, match="not an SQL identifier"):
        compile_filter('a ~ "U"', 1, alias="m; DROP TABLE motions")
    with pytest.raises(QueryError, match="not an SQL identifier"):
        compile_query(parse('a ~ "U"'), 1, source="structures s; --")


@pytest.mark.parametrize("payload", INJECTIONS)
def test_injection_attempts_are_harmless_on_a_real_library(cmu_lib, payload):
    n_before = cmu_lib.con.execute("SELECT count(*) FROM motions").fetchall()[0][0]
    s_before = cmu_lib.con.execute("SELECT count(*) FROM structures").fetchall()[0][0]
    escaped = payload.replace("\\", "\\\\").replace('"', '\\"')
    for q in (f'"{escaped}" ~ "U"', f'category = "{escaped}"', f'name = "{escaped}"',
              f'"{escaped}" = U', f'count(U in "{escaped}") >= 0'):
        assert search(cmu_lib, q).num_rows == 0
        where, params = compile_filter(q, cmu_lib.current_param_set()[0])
        assert cmu_lib.con.execute(f"SELECT count(*) FROM motions m WHERE {where}",
                                   params).fetchall()[0][0] == 0
    # as a regex the payload is just a pattern (it may match nothing or be invalid RE2)
    try:
        search(cmu_lib, f'RightArm.Xrotation ~ "{escaped}"')
    except QueryError:
        pass
    with pytest.raises(QueryError):  # not a structure string
        parse(f'RightArm.Xrotation = "{escaped}"')
    assert cmu_lib.con.execute("SELECT count(*) FROM motions").fetchall()[0][0] == n_before
    assert cmu_lib.con.execute("SELECT count(*) FROM structures").fetchall()[0][0] == s_before


@pytest.mark.parametrize("q", QUERIES)
def test_compile_filter_agrees_with_reference(cmu_lib, q):
    strings, meta = library_rows(cmu_lib)
    ast = parse(q)
    want = {m for m in meta if reference_eval(ast, strings.get(m, {}), meta[m])}
    where, params = compile_filter(q, cmu_lib.current_param_set()[0])
    got = {r[0] for r in cmu_lib.con.execute(f"SELECT m.id FROM motions m WHERE {where}",
                                             params).fetchall()}
    assert got == want


def test_compile_query_unpacks_as_sql_and_params():
    sql, params = compile_query(parse('LeftArm.Xrotation ~ "UD" and subject = 2'), 7)
    assert sql.count("?") == len(params)
    assert params == [7, "LeftArm.Xrotation", "UD", 2.0]
    assert "m.id IN" in sql and "TRY_CAST(m.subject AS DOUBLE)" in sql
