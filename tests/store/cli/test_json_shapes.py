"""Every command's ``--json`` document has the shape docs/json.md gives, and the motion ids
of one command's output are the ids of another's (``id`` = integer motion id, ``name`` =
the name, everywhere)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import REPO

from analysis import NotFound
from store import Library
from store.cli import main

NUM = (int, float)
OPT_STR = (str, type(None))
OPT_NUM = (int, float, type(None))


def _run(*args: str, lib: Path | None = None, ok: bool = True) -> object:
    argv = [*args] + (["--lib", str(lib)] if lib is not None else [])
    res = CliRunner().invoke(main, argv)
    if ok:
        assert res.exit_code == 0, res.output
    out = res.stdout
    return json.loads(out[out.index(next(c for c in out if c in "[{")):])


def _has(doc: dict, spec: dict[str, object]) -> None:
    """``doc`` has every key of ``spec`` with a value of that type."""
    missing = set(spec) - set(doc)
    assert not missing, f"missing keys {sorted(missing)} in {sorted(doc)}"
    for key, types in spec.items():
        assert isinstance(doc[key], types), (key, doc[key])
        assert not isinstance(doc[key], bool) or types is bool or bool in (
            types if isinstance(types, tuple) else (types,)), key


def _ref(value: object) -> dict:
    assert isinstance(value, dict) and set(value) == {"id", "name"}, value
    _has(value, {"id": int, "name": str})
    return value


@pytest.fixture(scope="module")
def lib(tmp_path_factory, samples_dir) -> tuple[Path, dict]:
    lib = tmp_path_factory.mktemp("json") / "lib"
    assert CliRunner().invoke(main, ["init", "--lib", str(lib)]).exit_code == 0
    doc = _run("ingest", str(samples_dir), "--metadata", str(samples_dir / "trials.csv"),
               "--jobs", "1", "--json", lib=lib)
    return lib, doc


@pytest.fixture(scope="module")
def ls_rows(lib) -> dict[str, dict]:
    rows = _run("ls", "--json", lib=lib[0])
    return {r["name"]: r for r in rows}


def test_ingest_and_ls(lib, ls_rows) -> None:
    _, doc = lib
    _has(doc, {"ingested": int, "skipped": int, "failed": list, "motions": list,
               "skipped_motions": list, "notes": list, "seconds": float, "bytes": int})
    assert doc["ingested"] == 5 and doc["failed"] == []
    stored = {_ref(m)["name"]: m["id"] for m in doc["motions"]}
    assert stored == {n: r["id"] for n, r in ls_rows.items()}
    for r in ls_rows.values():
        _has(r, {"id": int, "name": str, "version": int, "origin": str, "source_path": str,
                 "format": str, "fps": float, "n_frames": int, "duration_s": float,
                 "n_channels": int, "first_frame": int, "subject": OPT_STR,
                 "category": OPT_STR, "description": OPT_STR, "content_hash": str,
                 "superseded_by": (int, type(None)), "ingested_at": str})
        assert "motion_id" not in r
    assert len({r["id"] for r in ls_rows.values()}) == 5


def test_show_by_id_and_by_name(lib, ls_rows) -> None:
    r = ls_rows["02_06"]
    by_name = _run("show", "02_06", "--json", lib=lib[0])
    by_id = _run("show", str(r["id"]), "--json", lib=lib[0])
    assert by_name == by_id
    _has(by_name, {"id": int, "name": str, "file": str, "fps": float, "n_frames": int,
                   "first_frame": int, "pose": bool, "params": dict, "param_set": int, "channels": list,
                   "effectors": dict, "notes": list, "variant_of": type(None)})
    assert (by_name["id"], by_name["name"]) == (r["id"], "02_06")
    for c in by_name["channels"]:
        _has(c, {"name": str, "kind": str, "string": str, "boundary_frames": list,
                 "boundary_times": list, "boundary_values": list})
    skel = _run("skeleton", str(r["id"]), "--json", lib=lib[0])
    _has(skel, {"id": int, "name": str, "skeleton_id": int, "landmarks": dict, "missing": dict,
                "warnings": list, "angles": dict})
    assert (skel["id"], skel["name"]) == (r["id"], "02_06") and skel["skeleton_id"] == r["skeleton_id"]
    assert skel["angles"] == by_name["angles"]


def test_search_similar_report_join_on_ids(lib, ls_rows) -> None:
    ids = {n: r["id"] for n, r in ls_rows.items()}
    rows = _run("search", 'any *ForeArm.Xrotation ~ "U"', "--limit", "0", "--json", lib=lib[0])
    assert rows
    for r in rows:
        _has(r, {"id": int, "name": str, "version": int, "score": float, "n_matched": int,
                 "matches": dict, "category": OPT_STR, "duration_s": float})
        assert ids[r["name"]] == r["id"]
    sim_by_id = _run("similar", str(ids["02_06"]), "--groups", "--json", lib=lib[0])
    sim = _run("similar", "02_06", "--groups", "--json", lib=lib[0])
    assert sim == sim_by_id
    assert _ref(sim["reference"]) == {"id": ids["02_06"], "name": "02_06"}
    for r in sim["results"]:
        _has(r, {"id": int, "name": str, "version": int, "distance": float,
                 "n_compared": int, "n_missing": int})
        assert ids[r["name"]] == r["id"] and "ref" not in r
    members = [_ref(m) for g in sim["groups"] for m in g["members"]]
    assert sorted(m["id"] for m in members) == sorted(ids.values())
    assert all(ids[m["name"]] == m["id"] for m in members)
    rep = _run("report", "--json", "-o", str(lib[0].parent / "r.html"), lib=lib[0])
    _has(rep, {"motions": int, "poses": int, "variants": int, "frames": int, "hours": float,
               "param_set_id": int, "params": dict, "outliers": dict})
    assert "id" not in rep["params"]
    for o in rep["outliers"]["long_strings"] + rep["outliers"]["short_segments"]:
        _has(o, {"id": int, "name": str, "channel": str})
        assert ids[o["name"]] == o["id"]


def test_simulate_and_validate_join_on_ids(lib, ls_rows, tmp_path) -> None:
    ids = {n: r["id"] for n, r in ls_rows.items()}
    final = _run("show", "02_06", "--json", lib=lib[0])["effectors"]["right_hand"]["position_task_m"]
    target = [final[0] + 0.05, final[1], final[2]]
    doc = _run("simulate", "--target", *map(str, target), "--like", str(ids["02_01"]), "--top", "2",
               "--no-store", "-o", str(tmp_path / "s.bvh"), "--json", lib=lib[0])
    _has(doc, {"chosen": dict, "ranking": list, "attempts": list, "target_task_m": list,
               "verification": dict, "variant": type(None), "retrieval_s": float})
    assert _ref(doc["chosen"]) == {"id": ids["02_06"], "name": "02_06"}
    for r in doc["ranking"]:
        _has(r, {"id": int, "name": str, "distance_m": float, "structural": float,
                 "score": float})
        assert ids[r["name"]] == r["id"] and "motion_id" not in r
    for a in doc["attempts"]:
        _has(a, {"id": int, "name": str, "ok": bool, "reason": str})
    assert doc["attempts"][-1]["id"] == doc["chosen"]["id"]
    val = _run("validate", "--where", 'category = "basketball"', "--top", "1", "--json",
               lib=lib[0])
    assert sorted(r["name"] for r in val["rows"]) == ["06_02", "06_03"]
    for r in val["rows"]:
        _has(r, {"id": int, "name": str, "nearest": dict, "nearest_distance_m": float,
                 "predicted_from": (dict, type(None)), "rms_deg": OPT_NUM})
        assert ids[r["name"]] == r["id"]
        assert _ref(r["nearest"])["id"] == ids[r["nearest"]["name"]]
        if r["predicted_from"] is not None:
            assert _ref(r["predicted_from"])["id"] == ids[r["predicted_from"]["name"]]
        for f in r.get("mom_failures", []):
            assert ids[f["name"]] == f["id"]


def test_retarget_and_vary_name_their_source_and_variant(lib, ls_rows, tmp_path) -> None:
    ids = {n: r["id"] for n, r in ls_rows.items()}
    rep = _run("retarget", str(ids["02_01"]), "--offset", "0.1", "0", "0",
               "-o", str(tmp_path / "r.bvh"), "--json", lib=lib[0])
    assert _ref(rep["source_motion"]) == {"id": ids["02_01"], "name": "02_01"}
    variant = _ref(rep["variant"])
    shown = _run("show", str(variant["id"]), "--json", lib=lib[0])
    assert shown["name"] == variant["name"]
    assert _ref(shown["variant_of"]["source"]) == rep["source_motion"]
    doc = _run("vary", "02_01", "--jitter-angle", "0.5", "--n", "1", "--add",
               "-o", str(tmp_path / "v"), "--json", lib=lib[0])
    assert _ref(doc["source_motion"])["id"] == ids["02_01"]
    for v in doc["variants"]:
        if v["ok"]:
            assert _run("show", str(_ref(v["variant"])["id"]), "--json",
                        lib=lib[0])["name"] == v["variant"]["name"]


def test_a_motion_named_with_digits_is_reached_with_the_name_prefix(tmp_path, samples_dir) -> None:
    # a real file saved under an all-digit name, one frame shorter (so a new content hash)
    lines = (samples_dir / "02_01.bvh").read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("Frames:"))
    lines[i] = f"Frames: {int(lines[i].split()[1]) - 1}"
    (tmp_path / "1.bvh").write_text("\n".join(lines[:-1]) + "\n")
    with Library.open(tmp_path / "lib", create=True) as lib:
        from store.ingest import ingest

        ingest(lib, [samples_dir / "02_06.bvh", tmp_path / "1.bvh"], jobs=1)
        first, named_1 = lib.resolve("02_06"), lib.resolve("name:1")
        assert first == 1 and named_1 == 2            # ids in ingest order
        assert lib.resolve("1") == first == lib.resolve(1)   # digits: the id
        assert lib.ref(named_1) == {"id": 2, "name": "1"}
        assert lib.resolve("name:02_06") == first == lib.resolve("02_06@1")
        with pytest.raises(NotFound, match="no motion with id 7"):
            lib.resolve("7")
    # the hint when an all-digit name exists but the id does not
    with Library.open(tmp_path / "lib") as lib:
        lib.con.execute("UPDATE motions SET name = '7' WHERE id = 2")
        with pytest.raises(NotFound, match="is name:7"):
            lib.resolve("7")
        assert lib.resolve("name:7") == 2
    res = CliRunner().invoke(main, ["show", "name:7", "--json", "--lib", str(tmp_path / "lib")])
    assert res.exit_code == 0 and json.loads(res.stdout)["id"] == 2


def test_json_doc_lists_every_command_with_json_output() -> None:
    text = (REPO / "docs" / "json.md").read_text()
    for cmd in ("ingest", "analyze", "ls", "show", "skeleton", "structure", "search", "similar", "report",
                "simulate", "validate", "retarget", "vary"):
        assert f"### `{cmd}" in text, cmd
