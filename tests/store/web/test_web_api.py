"""The JSON API of ``motionlib serve``, against a real server process.

Expected values come from the library itself opened in this process (while the server
is idle), from the skeleton's offsets, and from the CLI run as its own process.
"""

from __future__ import annotations

import json
import re
import shutil
import urllib.parse

import numpy as np
import pytest
from webserver import (
    REPO,
    build_sample_library,
    get,
    get_json,
    motionlib,
    post_json,
    running_server,
)

from store import Library
from store.web import unpack

DEMO_QUERY = 'RightForeArm.Xrotation ~ "(DU){4}"'


@pytest.fixture(scope="module")
def lib_dir(tmp_path_factory):
    return build_sample_library(tmp_path_factory.mktemp("webapi"))


@pytest.fixture(scope="module")
def server(lib_dir):
    with running_server(lib_dir) as base:
        yield base


def _q(**kw) -> str:
    return urllib.parse.urlencode(kw)


def test_motions_pages_are_the_ls_rows_in_id_order(server, lib_dir):
    with Library.open(lib_dir, read_only=True) as lib:
        rows = {r["id"]: r for r in lib.list_motions()}
    ids = sorted(rows)
    assert len(ids) == 5
    status, first = get_json(f"{server}/api/motions?{_q(limit=2)}")
    status2, second = get_json(f"{server}/api/motions?{_q(limit=2, after=first['motions'][-1]['id'])}")
    status3, last = get_json(f"{server}/api/motions?{_q(limit=2, after=second['motions'][-1]['id'])}")
    assert status == status2 == status3 == 200
    assert first["total"] == second["total"] == 5
    pages = [first, second, last]
    assert [m["id"] for p in pages for m in p["motions"]] == ids
    assert [p["position"] for p in pages] == [0, 2, 4]
    assert all(m["name"] == rows[m["id"]]["name"] for p in pages for m in p["motions"])
    status, back = get_json(f"{server}/api/motions?{_q(limit=2, before=last['motions'][0]['id'])}")
    assert back["motions"] == second["motions"] and back["position"] == 2


def test_motions_filter_uses_the_metadata_language(server):
    walks = _q(where='category = "walk"')
    status, doc = get_json(f"{server}/api/motions?{walks}")
    assert status == 200
    # trials.csv: 02_01 and 02_02 are walks
    assert sorted(m["name"] for m in doc["motions"]) == ["02_01", "02_02"] and doc["total"] == 2


def test_limits_are_capped(server):
    status, doc = get_json(f"{server}/api/motions?{_q(limit=10**9)}")
    assert status == 200 and doc["limit"] == 500
    status, doc = get_json(f"{server}/api/search?{_q(q=DEMO_QUERY, limit=10**9)}")
    assert status == 200 and doc["limit"] == 500
    status, doc = get_json(f"{server}/api/motions?{_q(limit='-3')}")
    assert status == 400 and "limit" in doc["error"]


def test_search_matches_a_plain_regex_scan_and_highlights_the_match(server, lib_dir):
    with Library.open(lib_dir, read_only=True) as lib:
        strings = {r["id"]: {c.name: c.string for c in lib.structure(r["id"]).channels}
                   for r in lib.list_motions()}
    expected = {mid for mid, s in strings.items() if re.search("(DU){4}", s["RightForeArm.Xrotation"])}
    status, doc = get_json(f"{server}/api/search?{_q(q=DEMO_QUERY)}")
    assert status == 200
    assert {r["id"] for r in doc["results"]} == expected and len(expected) >= 2
    for r in doc["results"]:
        s = strings[r["id"]]["RightForeArm.Xrotation"]
        assert r["matches"]["RightForeArm.Xrotation"] == s
        hit = re.search("(DU){4}", s)
        assert r["spans"]["RightForeArm.Xrotation"] == [[hit.start(), hit.end()]]


def test_a_wrong_query_is_a_400_with_the_cli_caret_message(server, lib_dir):
    bad = 'RightForeArm.Xrotation ~ "UD" and and'
    cli = motionlib("search", bad, "--lib", str(lib_dir), check=False)
    assert cli.returncode == 1
    for path in ("/api/search", "/api/validate"):
        status, doc = get_json(f"{server}{path}?{_q(q=bad)}")
        assert status == 400
        assert doc["error"] in cli.stderr  # the same message, caret and all
        caret_line = doc["error"].splitlines()[-1]
        assert caret_line.index("^") - 2 == doc["column"] - 1 == bad.index("and and") + 4


def test_unknown_motion_is_404(server):
    for path in ("/api/motions/999", "/api/motions/999/frames", "/motions/999",
                 "/api/motions/999/download/bvh"):
        status, _, body = get(server + path)
        assert status == 404, path
        assert "999" in json.loads(body)["error"]


def test_downloads_cannot_leave_the_library(server, lib_dir):
    for path in ("/api/motions/1/download/..%2F..%2Fcatalog.duckdb", "/api/motions/1/download/duckdb",
                 "/static/..%2Fcatalog.duckdb", "/static/../../_app.py"):
        status, _, body = get(server + path)
        assert status in (400, 404), path
        assert b"DUCK" not in body[:16] and b"import" not in body
    status, headers, body = get(f"{server}/api/motions/1/download/bvh")
    assert status == 200 and body.startswith(b"HIERARCHY")
    assert headers["content-disposition"] == 'attachment; filename="02_01.bvh"'
    status, _, body = get(f"{server}/api/motions/1/download/parquet")
    assert status == 200 and body[:4] == b"PAR1"
    status, headers, body = get(f"{server}/api/motions/1/download/csv")
    assert status == 200 and headers["content-type"].startswith("text/csv")
    header = body.decode().splitlines()[0].split(",")
    assert '"Hips.Xrotation"' in header and len(body.decode().splitlines()) == 343 + 1


def test_frames_are_the_stored_values_as_float32(server, lib_dir):
    with Library.open(lib_dir, read_only=True) as lib:
        motion = lib.load_motion(3)
    status, headers, body = get(f"{server}/api/motions/3/frames")
    assert status == 200 and headers["content-type"] == "application/x-motionlib-frames"
    header, arrays = unpack(body)
    assert header["id"] == 3 and header["channels"] == list(motion.channel_names)
    np.testing.assert_array_equal(arrays["values"], motion.values.astype(np.float32))
    np.testing.assert_array_equal(arrays["times"], motion.times.astype(np.float32))
    # compact: float32 values and times plus a small header
    assert len(body) < (motion.values.size + motion.n_frames) * 4 + 8192


def test_track_bones_keep_their_lengths(server, lib_dir):
    """Rigid bones: every parent-child distance equals the skeleton offset's length."""
    with Library.open(lib_dir, read_only=True) as lib:
        motion = lib.load_motion(1)
    status, _, body = get(f"{server}/api/motions/1/track")
    assert status == 200
    header, arrays = unpack(body)
    pos = arrays["positions"].astype(np.float64)
    assert pos.shape == (motion.n_frames, len(header["joints"]), 3)
    offsets = {j.name: np.linalg.norm(j.offset) for j in motion.skeleton.joints}
    for i, (name, parent) in enumerate(zip(header["joints"], header["parents"])):
        if parent >= 0 and name in offsets:
            d = np.linalg.norm(pos[:, i] - pos[:, parent], axis=1)
            np.testing.assert_allclose(d, offsets[name] * motion.unit_m, atol=2e-5)
    assert pos[..., 1].min() == pytest.approx(0.0, abs=1e-6)  # floor at height 0, Y up
    travel = pos[-1, 0] - pos[0, 0]
    assert np.hypot(travel[0], travel[2]) > 1.0 and abs(travel[1]) < 0.2  # a walk, on the floor
    contact = arrays["contact"]
    assert contact.shape[0] == motion.n_frames and 0 < contact.mean() < 1


def test_request_bodies_are_bounded_and_checked(server):
    status, doc = get_json(f"{server}/api/simulate", data=b"{" + b" " * 70_000 + b"}",
                           headers={"content-type": "application/json"}, method="POST")
    assert status == 413
    status, doc = get_json(f"{server}/api/simulate", data=b"not json", method="POST")
    assert status == 400 and "JSON" in doc["error"]
    status, doc = post_json(f"{server}/api/simulate", {"target": [0.4, "x", 1]})
    assert status == 400 and "three finite numbers" in doc["error"]
    status, doc = post_json(f"{server}/api/simulate", {"target": [0.4, -0.2, 1.0], "blend": 1})
    assert status == 400 and "blend" in doc["error"]


def test_simulate_then_store_a_variant(server, lib_dir):
    with Library.open(lib_dir, read_only=True) as lib:
        final = lib.motion_info("02_06")["effectors"]["right_hand"]["position_task_m"]
    target = list(np.add(final, [0.15, 0.10, 0.10]))
    status, doc = post_json(f"{server}/api/simulate", {"target": target})
    assert status == 200, doc
    assert doc["verification"]["hand_error_m"] < 1e-3
    assert {"distance_term", "structural", "score"} <= set(doc["ranking"][0])
    status, blended = post_json(f"{server}/api/simulate", {"target": target, "blend": 3})
    assert status == 200, blended
    assert blended["blend"]["k"] == 3 and blended["verification"]["hand_error_m"] < 1e-3
    status, _, body = get(f"{server}/api/simulations/{doc['key']}/track")
    assert status == 200 and unpack(body)[0]["n_frames"] > 0
    with Library.open(lib_dir) as _writer:  # a writer elsewhere: storing must wait
        status, busy = post_json(f"{server}/api/simulations/{doc['key']}/store", {})
        assert status == 423 and busy["error"].startswith("library in use")
    status, stored = post_json(f"{server}/api/simulations/{doc['key']}/store", {})
    assert status == 201, stored
    status, info = get_json(f"{server}/api/motions/{stored['id']}")
    assert info["variant_of"]["source"] == doc["chosen"] == stored["source"]
    status, src = get_json(f"{server}/api/motions/{doc['chosen']['id']}")
    assert stored["id"] in [v["id"] for v in src["variants"]]


def test_a_writer_elsewhere_gives_library_in_use(server, lib_dir):
    with Library.open(lib_dir) as _writer:  # this process now holds DuckDB's lock
        status, doc = get_json(f"{server}/api/motions")
        assert status == 423 and doc["error"].startswith("library in use")
    status, doc = get_json(f"{server}/api/motions")
    assert status == 200


def test_cli_ingest_works_beside_the_running_server(server, lib_dir, tmp_path):
    status, before = get_json(f"{server}/api/motions")
    assert status == 200
    extra = tmp_path / "extra"
    extra.mkdir()
    new = min((REPO / "tests" / "data" / "cmu" / "bvh" / "05").glob("*.bvh"))
    shutil.copy(new, extra / new.name)
    done = motionlib("ingest", str(extra), "--lib", str(lib_dir), check=False)
    assert done.returncode == 0, done.stderr
    status, after = get_json(f"{server}/api/motions")
    assert after["total"] == before["total"] + 1
    assert new.stem in [m["name"] for m in after["motions"]]


def test_a_token_server_refuses_requests_without_it(lib_dir):
    refused = motionlib("serve", "--lib", str(lib_dir), "--host", "0.0.0.0", check=False)
    assert refused.returncode == 1 and "--token" in refused.stderr
    with running_server(lib_dir, "--token", "s3cret", host="0.0.0.0") as base:
        assert get(f"{base}/api/library")[0] == 401
        assert get(f"{base}/api/library", headers={"Authorization": "Bearer wrong"})[0] == 401
        assert get(f"{base}/api/library", headers={"Authorization": "Bearer s3cret"})[0] == 200
        status, headers, _ = get(f"{base}/?token=s3cret")
        assert status == 200 and "motionlib_token=s3cret" in headers["set-cookie"]
        assert get(f"{base}/api/library", headers={"Cookie": "motionlib_token=s3cret"})[0] == 200


def test_openapi_lists_every_api_route(server):
    from store.web._app import routes

    status, doc = get_json(f"{server}/api/openapi.json")
    paths = {re.sub(r":int\}", "}", r.path) for r in routes() if r.path.startswith("/api/")}
    assert status == 200 and paths - {"/api/openapi.json"} == set(doc["paths"])


@pytest.mark.parametrize("query", ['count(U in *Leg.Xrotation) > 4',
                                   'segments(RightArm.Xrotation) >= 3 and category = "walk"',
                                   'not LeftLeg.Xrotation ~ "U" or RightForeArm.Xrotation ~ "DU$"'])
def test_repeated_searches_answer_as_the_library_does(server, lib_dir, query):
    """The server's per-request read-only opens share a search cache: still the same rows."""
    with Library.open(lib_dir, read_only=True) as lib:
        expected = [h.as_dict() for h in lib.search(query, limit=100)]
    for _ in range(3):
        status, doc = get_json(f"{server}/api/search?{_q(q=query)}")
        assert status == 200
        assert [{k: v for k, v in r.items() if k != "spans"} for r in doc["results"]] == expected
    assert expected  # each query matches something in the samples


def test_simulate_for_a_new_body(server, lib_dir):
    """``body`` carries each sample over onto ANSUR II's 5th-percentile woman (1.525 m,
    the published figure); a target out of reach answers with ``reachable`` false and
    cannot be stored."""
    with Library.open(lib_dir, read_only=True) as lib:
        final = lib.motion_info("02_06")["effectors"]["right_hand"]["position_task_m"]
    target = list(np.add(final, [0.15, 0.10, 0.10]))
    status, doc = post_json(f"{server}/api/simulate", {"target": target, "body": "female p5"})
    assert status == 200, doc
    assert doc["body"]["stature_m"] == pytest.approx(1.525, abs=5e-4) and doc["body"]["sex"] == "female"
    assert doc["reachable"] is True and doc["verification"]["hand_error_m"] < 1e-3
    status, bad = post_json(f"{server}/api/simulate", {"target": target, "body": "tall"})
    assert status == 400 and "female pNN" in bad["error"]
    status, far = post_json(f"{server}/api/simulate", {"target": [0.5, 0.0, 2.5], "stature": 1.6, "sex": "f",
                                                       "where": 'description ~ "^walk$"', "top": 1})
    assert status == 200, far
    assert far["reachable"] is False and far["short_by_m"] > 0.5 and far["body"]["stature_m"] == 1.6
    status, refused = post_json(f"{server}/api/simulations/{far['key']}/store", {})
    assert status == 400 and "falls short" in refused["error"]
