"""Search against an oracle with its own path: generated query trees (hypothesis) are
rendered to text, which the project parses and runs; ``tests/naive.py`` evaluates the same
tree directly over the catalog's strings.  Nothing of the project's parser or AST is on the
oracle's side, so a parser bug (precedence of not/and/or, quantifiers, globs, counts,
quoting, keyword case) makes the two disagree.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from naive import (
    QAnd,
    QCount,
    QMatch,
    QMeta,
    QNot,
    QOr,
    catalog_strings,
    naive_query_holds,
    naive_query_text,
)

from store import Library
from store.search import search

# Globs are built from CMU joint and axis names and glob pieces; some match no channel
# (a term on channels a motion lacks never holds).
_JOINTS = ["Hips", "LeftUpLeg", "RightUpLeg", "LeftLeg", "RightLeg", "LeftFoot", "Spine",
           "Head", "LeftArm", "RightArm", "LeftForeArm", "RightForeArm", "RightHand",
           "*UpLeg", "Left*", "Right*", "*Arm", "*Fore*", "*", "?ips", "*Foot", "[LR]*Leg",
           "NoSuchJoint", "Spine?"]
_AXES = ["Xrotation", "Yrotation", "Zrotation", "Xposition", "?rotation", "*", "[XZ]rotation"]
_ATOMS = ["U", "D", "S", ".", "[UD]", "[DS]", "(UD|S)", "(U|D)", "US", "DU"]
_STRINGS = ["U", "D", "S", "UD", "DU", "SU", "US", "UDU", "DUD", "SDU", "UDUD", "DUDU", "UDUDU"]
_OPS = ["=", "!=", "<", "<=", ">", ">="]

globs = st.one_of(
    st.builds(lambda j, a: f"{j}.{a}", st.sampled_from(_JOINTS), st.sampled_from(_AXES)),
    st.sampled_from(["*", "*Leg*", "*Hand*", "*.Xrotation"]))
quants = st.sampled_from([None, "any", "all"])
regexes = st.builds(
    lambda start, atoms, end: ("^" if start else "") + "".join(atoms) + ("$" if end else ""),
    st.booleans(),
    st.lists(st.builds(lambda a, q: a + q, st.sampled_from(_ATOMS),
                       st.sampled_from(["", "", "?", "+", "*"])), min_size=1, max_size=3),
    st.booleans())
matches = st.one_of(
    st.builds(QMatch, quants, globs, st.just("~"), regexes),
    st.builds(QMatch, quants, globs, st.just("="), st.sampled_from(_STRINGS)))
counts = st.builds(QCount, quants, st.sampled_from([None, "U", "D", "S"]), globs,
                   st.sampled_from(_OPS), st.integers(0, 12))
metas = st.one_of(
    st.builds(QMeta, st.just("category"), st.sampled_from(["=", "!="]),
              st.sampled_from(["walk", "run", "basketball", "dance", "swordplay", "nope"])),
    st.builds(QMeta, st.just("description"), st.just("~"),
              st.sampled_from(["walk", "dribble", "^run", "jump|punch", "a", "xyz"])),
    st.builds(QMeta, st.sampled_from(["subject", "trial"]), st.sampled_from(_OPS),
              st.integers(1, 12).map(float)),
    st.builds(QMeta, st.just("subject"), st.sampled_from(["=", "!="]),
              st.sampled_from(["2", "6", "02"])),
    st.builds(QMeta, st.just("duration"), st.sampled_from(_OPS),
              st.sampled_from([0.0, 2.5, 5.0, 10.0, 20.0, 40.0])),
    st.builds(QMeta, st.just("n_frames"), st.sampled_from(_OPS),
              st.sampled_from([300.0, 1000.0, 2500.0, 6000.0])))
terms = st.one_of(matches, matches, counts, metas)


def _tree(children):
    items = st.lists(children, min_size=2, max_size=3).map(tuple)
    return st.one_of(st.builds(QNot, children), st.builds(QAnd, items), st.builds(QOr, items))


queries = st.recursive(terms, _tree, max_leaves=6)


@pytest.fixture(scope="module")
def catalog(cmu_lib_dir):
    """The open library and, per current motion, its strings and metadata, read with plain
    SQL from the catalog."""
    lib = Library.open(cmu_lib_dir, read_only=True)
    strings = catalog_strings(lib)
    cur = lib.con.execute("SELECT id, category, description, subject, trial, duration_s, "
                          "n_frames, fps FROM motions WHERE superseded_by IS NULL")
    cols = [d[0] for d in cur.description]
    meta = {r[0]: dict(zip(cols, r)) for r in cur.fetchall()}
    yield lib, strings, meta
    lib.close()


def _want(tree, strings, meta) -> set[int]:
    return {m for m in meta if naive_query_holds(tree, strings.get(m, {}), meta[m])}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tree=queries, all_parens=st.booleans(), upper=st.booleans())
def test_generated_queries_agree_with_the_oracle(catalog, tree, all_parens, upper):
    lib, strings, meta = catalog
    text = naive_query_text(tree, all_parens=all_parens, upper=upper)
    want = _want(tree, strings, meta)
    table = search(lib, text)
    assert set(table.column("id").to_pylist()) == want, text
    assert int(table.schema.metadata[b"total_matches"]) == len(want)
    # the SQL compilation of the same text (ls --where, simulate --where)
    assert {r["id"] for r in lib.list_motions(where=text)} == want, text


def test_the_oracle_sees_precedence(catalog):
    """The rendered text relies on precedence, and the oracle's answers differ when the
    tree is regrouped, so the generated test can tell a parser that groups wrongly."""
    _, strings, meta = catalog
    a = QMeta("category", "=", "walk")
    b = QMatch(None, "LeftUpLeg.Xrotation", "~", "UDU")
    c = QMeta("duration", ">", 10.0)
    left, right = QOr((QAnd((a, b)), c)), QAnd((a, QOr((b, c))))
    assert naive_query_text(left) == ('category = "walk" and LeftUpLeg.Xrotation ~ "UDU" '
                                      'or duration > 10')
    assert naive_query_text(right) == 'category = "walk" and (LeftUpLeg.Xrotation ~ "UDU" or duration > 10)'
    assert _want(left, strings, meta) != _want(right, strings, meta)
    assert naive_query_text(QNot(QAnd((a, c))), upper=True) == 'NOT (category = "walk" AND duration > 10)'
    assert _want(QNot(QAnd((a, c))), strings, meta) != _want(QAnd((QNot(a), c)), strings, meta)


@pytest.fixture(scope="module")
def partitioned(cmu_lib_dir, tmp_path_factory):
    """The same library with its matrix cut into partitions of 4 motions, evaluated with
    the numba loops on the thread pool (forced on this small library)."""
    import shutil

    import store.search._partitions as sp

    d = tmp_path_factory.mktemp("partitioned") / "lib"
    shutil.copytree(cmu_lib_dir, d, ignore=shutil.ignore_patterns("matrix"))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sp, "PART_ROWS", 4)
        mp.setattr(sp, "KERNEL_MIN", 0)
        with Library.open(d) as w:  # builds the partitioned matrix
            assert search(w, 'Hips.Xrotation ~ ""').schema.metadata[b"engine"] == b"matrix"
        lib = Library.open(d, read_only=True)
        assert sp.load_matrix(d, sp.cached_matrix(d).fingerprint).n_parts > 1
        strings = catalog_strings(lib)
        cur = lib.con.execute("SELECT id, category, description, subject, trial, duration_s, "
                              "n_frames, fps FROM motions WHERE superseded_by IS NULL")
        cols = [c[0] for c in cur.description]
        meta = {r[0]: dict(zip(cols, r)) for r in cur.fetchall()}
        yield lib, strings, meta
        lib.close()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tree=queries)
def test_generated_queries_on_a_partitioned_matrix_agree_with_the_oracle(partitioned, tree):
    lib, strings, meta = partitioned
    text = naive_query_text(tree)
    table = search(lib, text)
    assert table.schema.metadata[b"engine"] == b"matrix"
    want = _want(tree, strings, meta)
    assert set(table.column("id").to_pylist()) == want, text
    assert int(table.schema.metadata[b"total_matches"]) == len(want)
