"""Never serve corrupted data: verified reads, ``check`` and ``repair`` on real damage.

The library holds the 23 CMU BVH takes of tests/data (copied next to it, so a test can
remove a source).  Damage is done to copies of it at seeded offsets: bit flips, zeroed
ranges and truncations of frames files, and overwritten blocks of the DuckDB catalog.

What counts as damaged is decided independently of the checks under test: a motion is
*touched* when the damage overlaps the bytes of its row group's column chunks, the file's
header or footer, or a truncation; it *must be detected* when a reader that verifies
nothing (no page checksums, no digest) fails or returns other numbers than the pristine
library.  Untouched motions must read bit for bit and never be reported.
"""

from __future__ import annotations

import json
import random
import shutil
from pathlib import Path

import duckdb
import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from analysis import DamagedLibrary, DamagedMotion, NotFound
from store import Library
from store.cli import main
from store.ingest import analyze, ingest
from store.integrity import check
from store.library import FrameReader, FrameRef, frames_dir


@pytest.fixture(scope="module")
def pristine(tmp_path_factory, cmu_bvh_files) -> Path:
    """A library of the 23 CMU takes, ingested from copies beside it (several frames files)."""
    root = tmp_path_factory.mktemp("integrity")
    src = root / "src"
    for f in cmu_bvh_files:
        (src / f.parent.name).mkdir(parents=True, exist_ok=True)
        shutil.copy(f, src / f.parent.name / f.name)
    with Library.open(root / "lib", create=True) as lib:
        result = ingest(lib, [src], jobs=2)
        assert result.ingested == 23 and not result.failed
    return root


def _copy(pristine: Path, dst: Path) -> Path:
    shutil.copytree(pristine, dst)
    # the catalog records absolute source paths: point them at this copy's sources
    with Library.open(dst / "lib") as lib:
        lib.con.execute("UPDATE motions SET source_path = replace(source_path, ?, ?)",
                        [str(pristine), str(dst)])
    return dst / "lib"


def _refs(lib: Library) -> dict[int, FrameRef]:
    return {int(r[0]): lib.frame_ref(int(r[0])) for r in
            lib.con.execute("SELECT id FROM motions ORDER BY id").fetchall()}


def _pristine_frames(pristine: Path) -> dict[int, tuple[bytes, bytes]]:
    with Library.open(pristine / "lib", read_only=True) as lib:
        out = {}
        for mid, ref in _refs(lib).items():
            t, v = lib.frames.read(ref)
            out[mid] = (t.tobytes(), v.tobytes())
    return out


def _byte_ranges(path: Path) -> tuple[dict[int, list[tuple[int, int]]], tuple[int, int], int]:
    """Per row group the byte ranges of its column chunks, the footer's range, file size."""
    meta = pq.ParquetFile(path).metadata
    ranges = {}
    for rg in range(meta.num_row_groups):
        g = meta.row_group(rg)
        spans = []
        for c in range(g.num_columns):
            col = g.column(c)
            start = (col.dictionary_page_offset if col.has_dictionary_page
                     else col.data_page_offset)
            spans.append((start, start + col.total_compressed_size))
        ranges[rg] = spans
    size = path.stat().st_size
    footer_len = int.from_bytes(path.read_bytes()[-8:-4], "little")
    return ranges, (size - 8 - footer_len, size), size


def _damage(path: Path, rng: random.Random) -> tuple[str, list[tuple[int, int]]]:
    """Damage ``path`` in place; returns the kind and the byte ranges changed (a
    truncation changes everything from its offset to the end)."""
    data = bytearray(path.read_bytes())
    kind = rng.choice(["flip", "zeros", "truncate"])
    if kind == "flip":
        spots = sorted(rng.sample(range(len(data)), rng.randint(1, 4)))
        for pos in spots:
            data[pos] ^= 1 << rng.randrange(8)
        changed = [(p, p + 1) for p in spots]
    elif kind == "zeros":
        n = rng.randint(1, 256)
        start = rng.randrange(len(data) - n)
        if not any(data[start:start + n]):  # already zero: no change at all, try elsewhere
            return _damage(path, rng)
        data[start:start + n] = bytes(n)
        changed = [(start, start + n)]
    else:
        start = rng.randrange(len(data))
        changed = [(start, len(data))]
        del data[start:]
    path.write_bytes(bytes(data))
    return kind, changed


def _overlaps(a: list[tuple[int, int]], b: list[tuple[int, int]]) -> bool:
    return any(x0 < y1 and y0 < x1 for x0, x1 in a for y0, y1 in b)


def test_random_frames_damage_is_detected_by_every_read_and_by_check_and_repaired(
        pristine, tmp_path):
    want = _pristine_frames(pristine)
    totals = {"must_detect": 0, "untouched": 0}
    kinds = set()
    for seed in range(8):
        rng = random.Random(seed)
        lib_dir = _copy(pristine, tmp_path / f"s{seed}")
        with Library.open(lib_dir, read_only=True) as lib:
            refs = _refs(lib)
        victim = rng.choice(sorted({r.file for r in refs.values()}))
        path = frames_dir(lib_dir) / victim
        ranges, footer, size = _byte_ranges(path)
        kind, changed = _damage(path, rng)
        kinds.add(kind)
        file_level = [(0, 4), footer] + ([(changed[0][0], size)] if kind == "truncate" else [])
        touched = {mid for mid, r in refs.items() if r.file == victim and (
            _overlaps(changed, ranges[r.row_group]) or _overlaps(changed, file_level))}

        # the independent oracle: no checks at all
        plain = FrameReader(lib_dir, verify=False)
        must_detect = set()
        for mid in touched:
            try:
                t, v = plain.read(refs[mid])
                if (t.tobytes(), v.tobytes()) != want[mid]:
                    must_detect.add(mid)
            except DamagedMotion:
                must_detect.add(mid)
        plain.close()

        with Library.open(lib_dir, read_only=True) as lib:
            raised = set()
            for mid in refs:
                try:
                    motion = lib.load_motion(mid)
                except DamagedMotion as e:
                    raised.add(mid)
                    assert e.motion_id == mid and e.name == refs[mid].name
                    assert victim in str(e) and str(lib_dir) in str(e) and "\n" not in str(e)
                    # the library's words (the CLI writes its commands:
                    # test_unrestorable_motion_is_kept_out_of_query_results_and_noted)
                    assert "Library.check()" in str(e) and "Library.repair()" in str(e)
                    assert "motionlib" not in str(e) and "--" not in str(e)
                    continue
                assert (motion.times.tobytes(), motion.values.tobytes()) == want[mid], (seed, mid)
        assert must_detect <= raised, (seed, kind, must_detect - raised)
        assert raised <= touched, (seed, kind, raised - touched)
        totals["must_detect"] += len(must_detect)
        totals["untouched"] += len(refs) - len(touched)

        report = check(lib_dir)
        assert {d["id"] for d in report.damaged} == raised, seed
        assert report.motions_checked == len(refs) and report.ok == (not raised)
        assert all(d["file"] == str(path) for d in report.damaged)

        with Library.open(lib_dir) as lib:
            fixed = lib.repair()
            assert {r["id"] for r in fixed.restored} == raised and not fixed.damaged, seed
            for mid in refs:
                t, v = lib.frames.read(lib.frame_ref(mid))
                assert (t.tobytes(), v.tobytes()) == want[mid], (seed, mid)
        assert check(lib_dir).ok
    # the seeds exercise every kind of damage, with motions to find and motions to spare
    assert kinds == {"flip", "zeros", "truncate"}
    assert totals["must_detect"] >= 5 and totals["untouched"] >= 80, totals


def test_unrestorable_motion_is_kept_out_of_query_results_and_noted(pristine, tmp_path):
    lib_dir = _copy(pristine, tmp_path / "c")
    with Library.open(lib_dir) as lib:
        mid = lib.resolve("02_03")
        source = Path(lib.motion_info(mid)["source_path"])
        base = lib.load_motion(mid)
        variant = lib.add_variant(mid, base, "vary", None, {"why": "test"}, {})
        ref = lib.frame_ref(mid)
        neighbours = [m for m, r in _refs(lib).items() if r.file == ref.file and m != mid]
        ranges, _, _ = _byte_ranges(frames_dir(lib_dir) / ref.file)
    start, end = ranges[ref.row_group][4]  # the "values"/"ivalues" chunk of this motion
    data = bytearray((frames_dir(lib_dir) / ref.file).read_bytes())
    data[(start + end) // 2:(start + end) // 2 + 64] = bytes(64)
    (frames_dir(lib_dir) / ref.file).write_bytes(bytes(data))
    source.unlink()

    run = CliRunner().invoke
    res = run(main, ["export", "02_03", "-o", str(tmp_path / "x.csv"), "--lib", str(lib_dir)])
    assert res.exit_code == 1 and "is damaged" in res.output and "Traceback" not in res.output
    # the CLI names its commands where the library names its methods
    assert f"`motionlib check --lib {lib_dir}` lists the damage" in res.output
    assert f"`motionlib repair --lib {lib_dir}` restores it" in res.output
    assert not (tmp_path / "x.csv").exists()
    for other in neighbours:  # the motions sharing its frames file keep working
        res = run(main, ["export", str(other), "-o", str(tmp_path / f"{other}.csv"),
                         "--lib", str(lib_dir)])
        assert res.exit_code == 0, res.output
    with Library.open(lib_dir) as lib:
        out = analyze(lib, _other_params(lib), jobs=1)
        assert [d["id"] for d in out["damaged"]] == [mid] and out["analysed"] == 23

    res = run(main, ["check", "--json", "--lib", str(lib_dir)])
    assert res.exit_code == 1
    doc = json.loads(res.stdout)
    assert doc["ok"] is False and doc["motions_checked"] == 24
    assert [(d["id"], d["name"]) for d in doc["damaged"]] == [(mid, "02_03")]
    assert set(doc) >= {"ok", "motions_checked", "damaged", "orphans", "indexes"}

    res = run(main, ["repair", "--json", "--lib", str(lib_dir)])
    assert res.exit_code == 1
    doc = json.loads(res.stdout)
    assert doc["restored"] == [] and [d["id"] for d in doc["damaged"]] == [mid]
    assert "no longer exists" in doc["damaged"][0]["problem"]
    assert any(f"variant {variant}" in v and "re-derivable only from" in v for v in doc["variants"])

    with Library.open(lib_dir, read_only=True) as lib:
        assert mid not in {r["id"] for r in lib.list_motions()}
        assert lib.counts()["motions"] == 24  # nothing deleted
        assert (frames_dir(lib_dir) / ref.file).exists()
        from store.search import search, similar

        hits = search(lib, 'Hips.Xrotation ~ "."').column("id").to_pylist()
        assert mid not in hits and len(hits) == 23  # 22 files + the variant
        near = similar(lib, neighbours[0] if neighbours else variant, limit=None)
        assert mid not in near.column("id").to_pylist()
        from store.simulate import open_index

        assert mid not in open_index(lib, persist=False)[0].motion_ids.tolist()
        with pytest.raises(DamagedMotion):
            lib.load_motion(mid)
    res = run(main, ["ls", "--lib", str(lib_dir)])
    assert res.exit_code == 0 and "02_03 (id" in res.stderr and "damaged" in res.stderr
    assert "02_03 " not in res.stdout
    res = run(main, ["show", "02_03", "--lib", str(lib_dir)])
    assert res.exit_code == 0 and "DAMAGED" in res.output and "no longer exists" in res.output
    # a check after the repair still reports it (marked), and the exit code stays 1
    res = run(main, ["check", "--json", "--lib", str(lib_dir)])
    assert res.exit_code == 1 and json.loads(res.stdout)["damaged"][0]["marked"] is True


def _other_params(lib: Library):
    from analysis import SMSRParams

    p = lib.current_param_set()[1]
    return SMSRParams(eps_slope=p.eps_slope, eps_time=0.2, eps_dx=p.eps_dx)


def test_a_damaged_variant_cannot_be_restored_and_says_why(pristine, tmp_path):
    lib_dir = _copy(pristine, tmp_path / "v")
    with Library.open(lib_dir) as lib:
        src = lib.resolve("02_04")
        variant = lib.add_variant(src, lib.load_motion(src), "vary", None, {}, {})
        file = lib.frame_ref(variant).file
    path = frames_dir(lib_dir) / file
    path.write_bytes(path.read_bytes()[:-100])  # the footer is gone
    with Library.open(lib_dir) as lib:
        report = lib.repair()
    assert [d["id"] for d in report.damaged] == [variant]
    assert "variant of motion" in report.damaged[0]["problem"]
    assert "existed only in the library" in report.damaged[0]["problem"]


def test_missing_frames_file_is_damage_and_orphans_are_listed_not_damage(pristine, tmp_path):
    lib_dir = _copy(pristine, tmp_path / "m")
    with Library.open(lib_dir, read_only=True) as lib:
        refs = _refs(lib)
    gone = max({r.file for r in refs.values()})
    (frames_dir(lib_dir) / gone).rename(tmp_path / gone)
    shutil.copy(tmp_path / gone, frames_dir(lib_dir) / "0123456789abcdef.parquet")
    report = check(lib_dir)
    assert report.orphans == ("0123456789abcdef.parquet",)
    lost = {m for m, r in refs.items() if r.file == gone}
    assert {d["id"] for d in report.damaged} == lost
    assert all(d["problem"] == "the file is missing" for d in report.damaged)


@pytest.mark.parametrize("form", ["blake3", "sha256"])
def test_repair_proves_the_source_by_either_form_of_content_hash(pristine, tmp_path, form):
    """A library written before BLAKE3 content hashes records sha256 hex digests: repair
    still recognises an unchanged source by it, and refuses a changed one."""
    import hashlib

    lib_dir = _copy(pristine, tmp_path / form)
    with Library.open(lib_dir) as lib:
        mid, other = lib.resolve("02_03"), lib.resolve("02_05")
        if form == "sha256":
            for m in (mid, other):
                path = lib.motion_info(m)["source_path"]
                lib.con.execute("UPDATE motions SET content_hash = ? WHERE id = ?",
                                [hashlib.sha256(Path(path).read_bytes()).hexdigest(), m])
        refs = _refs(lib)
        changed = Path(lib.motion_info(other)["source_path"])
    lost = {m for m, r in refs.items() if r.file in (refs[mid].file, refs[other].file)}
    for name in {refs[mid].file, refs[other].file}:
        (frames_dir(lib_dir) / name).unlink()
    changed.write_bytes(changed.read_bytes() + b"\n")
    with Library.open(lib_dir) as lib:
        fixed = lib.repair()
    assert {r["id"] for r in fixed.restored} == lost - {other}
    assert [d["id"] for d in fixed.damaged] == [other]
    assert "changed since it was ingested" in fixed.damaged[0]["problem"]


@pytest.mark.parametrize("where", ["header", "blocks"])
def test_damaged_catalog_is_one_clear_line_and_check_reports_it(pristine, tmp_path, where):
    lib_dir = _copy(pristine, tmp_path / where)
    catalog = lib_dir / "catalog.duckdb"
    data = bytearray(catalog.read_bytes())
    rng = random.Random(7)
    if where == "header":
        data[0:4096] = bytes(4096)
    else:
        # a few bytes in every storage block (DuckDB: 3 header blocks of 4 KiB, then
        # blocks of 256 KiB, each starting with its checksum)
        for block in range(12288, len(data), 262144):
            pos = block + 8 + rng.randrange(4096)
            data[pos:pos + 16] = bytes(16)
    catalog.write_bytes(bytes(data))
    run = CliRunner().invoke
    for args in (["ls"], ["export", "02_03", "-o", str(tmp_path / "x.csv")], ["repair"]):
        res = run(main, [*args, "--lib", str(lib_dir)])
        assert res.exit_code == 1, (args, res.output)
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and "damaged" in lines[0] and "Traceback" not in res.output, lines
    # through the Python API: DamagedLibrary at open, or DuckDB's own checksum error when
    # the damaged block is first read by a query
    with (pytest.raises((DamagedLibrary, duckdb.Error), match="(?i)damaged|corrupt|checksum"),
          Library.open(lib_dir, read_only=True) as lib):
        lib.list_motions()
        lib.load_motion("02_03")
    res = run(main, ["check", "--json", "--lib", str(lib_dir)])
    assert res.exit_code == 1
    doc = json.loads(res.stdout)
    assert doc["ok"] is False and doc["catalog"]["ok"] is False and doc["catalog"]["problems"]


def test_damaged_index_is_reported_and_rebuilt(pristine, tmp_path):
    lib_dir = _copy(pristine, tmp_path / "i")
    from store.search import search
    from store.simulate import open_index

    with Library.open(lib_dir) as lib:
        before = search(lib, 'Hips.Xrotation ~ "U"').column("id").to_pylist()
        open_index(lib)
    idx = duckdb.connect(str(lib_dir / "index" / "search.duckdb"))
    idx.execute("DELETE FROM search_index WHERE motion_id = (SELECT min(motion_id) FROM search_index)")
    idx.close()
    report = check(lib_dir)
    assert report.indexes["search"]["state"] == "damaged" and not report.ok
    assert report.indexes["retrieval"]["state"] == "fresh"
    assert report.indexes["matrix"]["state"] in ("fresh", "damaged")
    with Library.open(lib_dir) as lib:
        assert "search" in lib.repair().indexes_rebuilt
        assert search(lib, 'Hips.Xrotation ~ "U"').column("id").to_pylist() == before
    assert check(lib_dir).ok


def test_partitioned_matrix_is_checked_per_partition_and_rebuilt(pristine, tmp_path,
                                                                 monkeypatch):
    """A matrix cut into several partitions: check reads every partition's codes and
    postings against the catalog; one code changed on disk (to another valid code) is
    damage naming the channel, repair rebuilds it, and searches answer as before."""
    import store.search._partitions as sp
    from store.search import search

    lib_dir = _copy(pristine, tmp_path / "m")
    monkeypatch.setattr(sp, "PART_ROWS", 2)
    with Library.open(lib_dir) as lib:
        before = search(lib, 'Hips.Xrotation ~ "U"')
    report = check(lib_dir)
    meta = json.loads((lib_dir / "index" / "matrix" / "meta.json").read_text())
    assert len(meta["parts"]) > 1 and report.ok
    assert report.indexes["matrix"]["state"] == "fresh"
    assert f"in {len(meta['parts'])} partitions" in report.indexes["matrix"]["detail"]
    # a channel holding two codes at least: move one motion of the last partition to
    # the other code (still in range, so only the comparison with the catalog sees it)
    ps, spec = next(iter(meta["param_sets"].items()))
    j = next(i for i, c in enumerate(spec["n_codes"]) if c >= 2)
    k = len(meta["parts"]) - 1
    path = lib_dir / "index" / "matrix" / f"part{k}" / f"ps{ps}.codes"
    data = bytearray(path.read_bytes())
    at = spec["codes_at"][k][j]
    assert spec["dtypes"][j] == "|u1"
    data[at] = 1 if data[at] != 1 else 0
    path.write_bytes(bytes(data))
    sp._CACHE.clear()
    report = check(lib_dir)
    assert report.indexes["matrix"]["state"] == "damaged" and not report.ok
    assert f"channel id {spec['names'][j]}" in report.indexes["matrix"]["detail"]
    with Library.open(lib_dir) as lib:
        assert "search" in lib.repair().indexes_rebuilt
        after = search(lib, 'Hips.Xrotation ~ "U"')
        assert after.to_pylist() == before.to_pylist()
    assert check(lib_dir).ok


def test_frames_files_carry_page_checksums_and_digests_are_the_documented_layout(
        pristine, tmp_path):
    import blake3

    with Library.open(pristine / "lib", read_only=True) as lib:
        ref = lib.frame_ref(lib.resolve("02_03"))
        t, v = lib.frames.read(ref)
    layout = np.vstack([t, v.T]).astype("<f8")
    h = blake3.blake3(np.array([v.shape[0], v.shape[1]], "<i8").tobytes() + layout.tobytes())
    assert "blake3:" + h.hexdigest() == ref.digest
    # pyarrow verifies only the checksums a writer wrote: one flipped bit in the middle of
    # this motion's integer samples fails the checked read, not the unchecked one
    path = tmp_path / ref.file
    shutil.copy(frames_dir(pristine / "lib") / ref.file, path)
    start, end = _byte_ranges(path)[0][ref.row_group][4]
    data = bytearray(path.read_bytes())
    data[(start + end) // 2] ^= 0x10
    path.write_bytes(bytes(data))
    with pytest.raises(OSError, match="CRC"):
        pq.ParquetFile(path, page_checksum_verification=True).read_row_group(ref.row_group)
    with pytest.raises(NotFound):
        Library.open(tmp_path / "nowhere")
