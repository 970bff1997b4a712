"""The library API and CLI on a small library of real CMU motions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute
import pytest
from click.testing import CliRunner
from conftest import REPO

from analysis import NotFound, SMSRParams
from store import Library, formats
from store.cli import main
from store.ingest import analyse_motion, analyze, ingest, structure_report


@pytest.fixture(scope="module")
def lib_dir(tmp_path_factory, samples_dir, cmu_bvh_files) -> Path:
    """Samples (with trials.csv) plus CMU 02_03 and 02_04, ingested through the CLI."""
    path = tmp_path_factory.mktemp("lib") / "library"
    runner = CliRunner()
    assert runner.invoke(main, ["init", "--lib", str(path)]).exit_code == 0
    extra = [str(f) for f in cmu_bvh_files if f.stem in ("02_03", "02_04")]
    res = runner.invoke(main, ["ingest", str(samples_dir), *extra, "--lib", str(path),
                               "--metadata", str(samples_dir / "trials.csv"), "--jobs", "2",
                               "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["ingested"] == 7 and doc["skipped"] == 0 and doc["failed"] == []
    assert sorted(m["name"] for m in doc["motions"]) == [
        "02_01", "02_02", "02_03", "02_04", "02_06", "06_02", "06_03"]
    assert all(isinstance(m["id"], int) for m in doc["motions"])
    return path


def test_ls_json_fields(lib_dir):
    res = CliRunner().invoke(main, ["ls", "--lib", str(lib_dir), "--json"])
    assert res.exit_code == 0, res.output
    rows = {r["name"]: r for r in json.loads(res.stdout)}
    assert set(rows) == {"02_01", "02_02", "02_03", "02_04", "02_06", "06_02", "06_03"}
    r = rows["02_06"]
    for key in ("id", "name", "source_path", "fps", "n_frames", "duration_s", "n_channels"):
        assert key in r
    # 02_06.bvh has 2236 frames; the converter's T-pose frame is dropped at ingest
    assert r["n_frames"] == 2235 and r["first_frame"] == 1
    assert r["fps"] == pytest.approx(120.0, rel=1e-5)
    assert r["n_channels"] == 96
    assert r["duration_s"] == pytest.approx(2234 / 120.0, rel=1e-4)
    assert r["description"] == "bend over, scoop up, rise, lift arm"
    assert rows["06_02"]["category"] == "basketball"
    assert rows["02_03"]["description"] is None  # not in the samples' trials.csv
    assert r["source_path"].endswith("samples/02_06.bvh")


def test_ls_where_uses_the_structure_query(lib_dir):
    res = CliRunner().invoke(main, ["ls", "--lib", str(lib_dir), "--json", "--where",
                                    'category = "walk"'])
    assert res.exit_code == 0, res.output
    assert sorted(r["name"] for r in json.loads(res.stdout)) == ["02_01", "02_02"]


def test_show_json_matches_structure_of_the_file(lib_dir, samples_dir):
    res = CliRunner().invoke(main, ["show", "02_06", "--lib", str(lib_dir), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    for key in ("file", "fps", "n_frames", "first_frame", "params", "channels"):
        assert key in doc
    assert set(doc["params"]) >= {"eps_slope", "eps_time", "eps_dx"}
    ch = {c["name"]: c for c in doc["channels"]}
    assert len(ch) == 96
    for c in doc["channels"]:
        assert set(c) >= {"name", "joint", "kind", "string", "boundary_frames", "boundary_times",
                          "boundary_values"}
        assert len(c["boundary_frames"]) == len(c["string"]) + 1
    # same strings as analysing the file directly (the store reproduces the analysis)
    motion = formats.load(samples_dir / "02_06.bvh").drop_frames(1)
    with Library.open(lib_dir, read_only=True) as lib:
        stored = lib.load_motion("02_06")
    direct = structure_report(stored, analyse_motion(stored))
    assert [c["string"] for c in doc["channels"]] == [c["string"] for c in direct["channels"]]
    np.testing.assert_array_equal(stored.values, motion.values)
    # boundary frames are numbered as in the file (T-pose frame = 0)
    assert ch["Hips.Xrotation"]["boundary_frames"][0] == 1
    assert ch["Hips.Xrotation"]["boundary_frames"][-1] == 2235
    assert doc["description"] == "bend over, scoop up, rise, lift arm"
    assert doc["subject"] == "2"


def test_refs_numeric_name_and_version(lib_dir):
    with Library.open(lib_dir, read_only=True) as lib:
        mid = lib.resolve("02_06")
        assert lib.resolve(str(mid)) == mid
        assert lib.resolve("02_06@1") == mid
        with pytest.raises(NotFound, match="no motion named"):
            lib.resolve("99_99")
        with pytest.raises(NotFound):
            lib.resolve("999999")
        info = lib.motion_info(mid)
        assert info["id"] == mid and info["name"] == "02_06"
        assert lib.refs([mid, mid]) == [{"id": mid, "name": "02_06"}] * 2
        assert lib.resolve("name:02_06") == mid


def test_effectors_table(lib_dir):
    with Library.open(lib_dir, read_only=True) as lib:
        rows = lib.con.execute(
            "SELECT e.effector, e.joint, e.x_m, e.y_m, e.z_m FROM effectors e JOIN motions m "
            "ON m.id = e.motion_id WHERE m.name = '02_06' ORDER BY e.effector").fetchall()
    assert [r[0] for r in rows] == ["left_hand", "right_hand"]
    for _, joint, x, y, z in rows:
        assert joint
        # a standing adult's hands at the end of a lift: within 2.5 m of the foot, above floor
        assert np.isfinite([x, y, z]).all() and abs(x) < 2.5 and abs(y) < 2.5 and 0 < z < 2.5


def test_export_round_trip(lib_dir, tmp_path):
    runner = CliRunner()
    with Library.open(lib_dir, read_only=True) as lib:
        stored = lib.load_motion("02_01")
    for ext in (".bvh", ".parquet", ".csv"):
        out = tmp_path / f"02_01{ext}"
        res = runner.invoke(main, ["export", "02_01", "--lib", str(lib_dir), "-o", str(out)])
        assert res.exit_code == 0, res.output
        back = formats.load(out)
        assert back.n_frames == stored.n_frames
        assert back.channel_names == stored.channel_names
        # BVH and CSV are text (6 decimals); Parquet is exact
        atol = 0 if ext == ".parquet" else 5e-6 * max(1.0, float(np.abs(stored.values).max()))
        np.testing.assert_allclose(back.values, stored.values, rtol=0, atol=atol)
        # CMU prints 4 decimals, so even the text exports give back the very same doubles,
        # "-0.0000" included
        assert back.values.tobytes() == stored.values.tobytes(), ext
    bvh = formats.load(tmp_path / "02_01.bvh")
    assert bvh.skeleton is not None
    np.testing.assert_allclose(bvh.skeleton.joints[1].offset, stored.skeleton.joints[1].offset)


def test_analyze_makes_a_new_current_param_set(tmp_path, samples_dir):
    with Library.open(tmp_path / "lib", create=True) as lib:
        ingest(lib, [samples_dir / "02_01.bvh", samples_dir / "06_03.bvh"], jobs=1)
        before = lib.structure("02_01")
        # default thresholds again: the stored frames reproduce the ingest analysis exactly
        same = analyze(lib, SMSRParams(), jobs=1)
        assert same["param_set"] == 2 and same["analysed"] == 2
        assert lib.structure("02_01", 2) == before
        report = analyze(lib, SMSRParams(eps_time=0.2), jobs=1)
        assert report["param_set"] == 3 and report["analysed"] == 2
        pid, params = lib.current_param_set()
        assert pid == 3 and params.eps_time == 0.2
        new = lib.structure("02_01")
        assert new.params.eps_time == 0.2
        old = lib.structure("02_01", param_set=1)
        assert old.strings() == before.strings()
        # a longer minimum segment never gives more segments
        for name in new.names:
            assert new[name].n_segments <= old[name].n_segments
            assert np.all(np.diff(new[name].boundary_times) >= 0.2 - 1e-9)
        assert sum(new[n].n_segments for n in new.names) < sum(old[n].n_segments for n in old.names)
    res = CliRunner().invoke(main, ["show", "02_01", "--lib", str(tmp_path / "lib"), "--params",
                                    "1", "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["params"]["eps_time"] == pytest.approx(1 / 6)


def test_add_variant_is_stored_like_a_motion(tmp_path, samples_dir):
    with Library.open(tmp_path / "lib", create=True) as lib:
        ingest(lib, [samples_dir / "02_01.bvh"], jobs=1)
        src = lib.load_motion("02_01")
        values = src.values.copy()
        j = src.channel_index("RightForeArm.Zrotation")
        values[:, j] += np.linspace(0.0, 5.0, src.n_frames)
        variant = src.with_values(values, name="02_01~mom", meta={})
        vid = lib.add_variant("02_01", variant, "mom", [0.4, -0.2, 1.1], {"effector": "right_hand"},
                              {"hand_error_m": 0.0004, "strings_equal": True})
        back = lib.load_motion(vid)
        np.testing.assert_array_equal(back.values, values)
        info = lib.motion_info(vid)
        assert info["origin"] == "variant" and info["name"] == "02_01+mom1" and info["id"] == vid
        assert lib.resolve("02_01") != vid  # the source stem stays unambiguous
        assert info["variant_of"]["source"] == {"id": lib.resolve("02_01"), "name": "02_01"}
        assert info["variant_of"]["target"] == [0.4, -0.2, 1.1]
        assert info["variant_of"]["report"]["hand_error_m"] == 0.0004
        assert info["description"] == lib.motion_info("02_01")["description"]
        assert len(lib.structure(vid).channels) == 96
        assert "right_hand" in info["effectors"]
        out = tmp_path / "v.bvh"
        lib.export(vid, out)
        np.testing.assert_allclose(formats.load(out).values, values, atol=5e-4)


def _reference_decimals(values: np.ndarray, max_decimals: int = 6) -> int | None:
    """Smallest d with every value == round(v * 10**d) / 10**d inside int32 (numpy)."""
    for d in range(max_decimals + 1):
        with np.errstate(invalid="ignore", over="ignore"):
            k = np.round(values * 10.0**d)
            if np.all(np.abs(k) < 2**31 - 1) and np.array_equal(k / 10.0**d, values):
                return d
    return None


def test_decimal_encoding_kernel_matches_the_plain_numpy_search(data_dir):
    """Per channel, the compiled pass finds the same smallest decimal count as trying
    each count on the whole column, gives k with k / 10**d == value, and leaves as
    float what int32 cannot hold exactly."""
    from store.formats import bvh
    from store.library._frames import MAX_DECIMALS, NEG_ZERO
    from store.library._frames_kernel import decimal_encoding

    cmu = bvh.load(data_dir / "cmu" / "bvh" / "02" / "02_01.bvh").values
    rng = np.random.default_rng(7)
    columns = {
        "cmu": cmu[:, 5],
        "integers": np.round(cmu[:, 6]),
        "two places": np.round(rng.uniform(-100, 100, len(cmu)), 2),
        "six places": np.round(rng.uniform(-2000, 2000, len(cmu)), 6),
        "seven places": np.round(rng.uniform(-1, 1, len(cmu)), 7),
        "noisy": cmu[:, 8] + rng.normal(0, 1e-3, len(cmu)),
        "too big for int32 at 4 places": np.full(len(cmu), 250000.0001),
        "nan": np.where(np.arange(len(cmu)) == 9, np.nan, 1.5),
        "inf": np.where(np.arange(len(cmu)) == 0, np.inf, 0.0),
        "signed zeros": np.where(np.arange(len(cmu)) % 3 == 0, -0.0, 0.25),
        # the decimal count grows only at the last frame: every earlier integer is redone
        "places late": np.where(np.arange(len(cmu)) == len(cmu) - 1, 0.125,
                                np.where(np.arange(len(cmu)) % 5 == 0, -0.0, np.round(cmu[:, 7]))),
        "too big only at the end": np.where(np.arange(len(cmu)) == len(cmu) - 1, 3e9, 1.0),
    }
    values = np.column_stack(list(columns.values()))
    # one channel a row (the frames layout: times, then each channel's samples)
    d, k = decimal_encoding(np.ascontiguousarray(values.T), MAX_DECIMALS, NEG_ZERO)
    expected = [_reference_decimals(col) for col in columns.values()]
    assert [None if x < 0 else int(x) for x in d] == expected
    assert expected[:4] == [4, 0, 2, 6] and expected[4:9] == [None] * 5
    assert expected[9:] == [2, 3, None]
    exact = [i for i, e in enumerate(expected) if e is not None]
    k = k.reshape(len(exact), len(cmu))
    for row, c in zip(k, exact):
        col = values[:, c]
        zero_neg = (col == 0) & np.signbit(col)
        assert np.array_equal(row == NEG_ZERO, zero_neg), c
        assert np.array_equal(np.where(zero_neg, 0, row) / 10.0 ** d[c], col), c


def test_frames_encoding_is_lossless_for_decimal_and_computed_motions(tmp_path, data_dir):
    """Integer rows for printed decimals (with -0.0 kept), float rows otherwise; bit for bit."""
    from store.formats import bvh
    from store.library import FrameReader, FrameRef, motion_table, write_batch
    from store.library._frames import encode_motion, frames_digest

    cmu = bvh.load(data_dir / "cmu" / "bvh" / "02" / "02_01.bvh")
    assert np.any((cmu.values == 0) & np.signbit(cmu.values))  # and "-0.0000" in places
    sci = bvh.load(data_dir / "bvh-quirks" / "bvhtoolbox_walk01_scientific.bvh")
    noisy = cmu.values + np.random.default_rng(1).normal(0, 1e-3, cmu.values.shape)
    mixed = cmu.values.copy()  # a variant: three channels computed, the rest as printed
    mixed[:, [3, 40, 41]] *= 1.0 + 1e-9
    motions = [(cmu.times, cmu.values), (sci.times, sci.values), (cmu.times, noisy),
               (cmu.times, mixed)]
    name = write_batch(tmp_path, [motion_table(i, t, v) for i, (t, v) in enumerate(motions)])
    # ingest's one-pass encode_motion writes the same table and digest
    encoded = [encode_motion(i, t, v) for i, (t, v) in enumerate(motions)]
    again = write_batch(tmp_path, [table for table, _ in encoded])
    reader = FrameReader(tmp_path)
    for i, (t, v) in enumerate(motions):
        assert encoded[i][0].equals(motion_table(i, t, v))
        for file, digest in ((name, frames_digest(t, v)), (again, encoded[i][1])):
            tt, vv = reader.read(FrameRef(i, f"m{i}", file, i, digest))
            assert tt.tobytes() == t.tobytes() and vv.tobytes() == v.tobytes()
    import pyarrow.parquet as pq

    stored = pq.read_table(tmp_path / "frames" / name, columns=["motion_id", "decimals"])
    per_motion = {m: stored.filter(pa.compute.equal(stored["motion_id"], m))["decimals"]
                  .to_pylist() for m in range(4)}
    # CMU: every channel an integer row (at most 4 decimals), the time row float
    assert per_motion[0][0] == -1 and min(per_motion[0][1:]) >= 0 and max(per_motion[0]) == 4
    assert set(per_motion[2]) == {-1}     # noisy: float rows
    # the variant: float rows for the computed channels only (channel c is row c + 1)
    assert [r - 1 for r, d in enumerate(per_motion[3]) if d < 0] == [-1, 3, 40, 41]
    chunks = pq.ParquetFile(tmp_path / "frames" / name).metadata.row_group(0)
    encodings = {chunks.column(i).path_in_schema: chunks.column(i).encodings
                 for i in range(chunks.num_columns)}
    assert "DELTA_BINARY_PACKED" in encodings["ivalues.list.element"]
    assert "BYTE_STREAM_SPLIT" in encodings["values.list.element"]


def test_documented_frames_sql_reads_the_samples_bit_for_bit(tmp_path, all_bvh_files):
    """The plain-DuckDB query in docs/store.md decodes every stored motion exactly as
    the library's reader does, "-0.0000" included."""
    import re

    import duckdb

    doc = (REPO / "docs" / "store.md").read_text()
    sql = re.search(r"```sql\n(SELECT channel_idx,.*?)```", doc, re.DOTALL).group(1)
    with Library.open(tmp_path / "lib", create=True) as lib:
        ingest(lib, all_bvh_files, jobs=1)
        rows = lib.con.execute("SELECT id, frames_file, frames_row_group FROM motions").fetchall()
        con = duckdb.connect()
        for mid, name, rg in rows:
            query = (sql.replace("library/frames/<frames_file>", str(tmp_path / "lib" / "frames" / name))
                     .replace("motion_id = 42", f"motion_id = {mid}"))
            got = con.execute(query).fetchall()
            times, values = lib.frames.read(lib.frame_ref(mid))
            assert [r[0] for r in got] == list(range(-1, values.shape[1]))
            assert np.array(got[0][1]).tobytes() == times.tobytes()
            assert np.array([r[1] for r in got[1:]]).T.tobytes() == values.tobytes(), mid
        assert len(rows) == len(all_bvh_files)


def test_frames_left_by_a_worker_become_durable_only_through_the_writer(tmp_path, data_dir):
    """``write_batch(durable=False)`` leaves the file under its temporary name (an orphan
    that no reader finds); ``make_durable`` puts it in place, once; a lost one is an error."""
    from analysis import MotionLibError
    from store.formats import bvh
    from store.library import FrameReader, FrameRef, motion_table, write_batch
    from store.library._frames import TMP_PREFIX, FramesStore, frames_digest

    m = bvh.load(data_dir / "cmu" / "bvh" / "02" / "02_01.bvh")
    store = FramesStore(str(tmp_path / "frames"))
    name = write_batch(store, [motion_table(7, m.times, m.values)], durable=False)
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [TMP_PREFIX + name]
    store.make_durable([name])
    store.make_durable([name])  # already in place: nothing to do
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [name]
    t, v = FrameReader(store).read(FrameRef(7, "m", name, 0, frames_digest(m.times, m.values)))
    assert t.tobytes() == m.times.tobytes() and v.tobytes() == m.values.tobytes()
    with pytest.raises(MotionLibError, match="is missing"):
        store.make_durable(["0123.parquet"])
