"""Migrations against the models, and a populated round trip through a downgrade."""

from __future__ import annotations

import json

import duckdb
import numpy as np
import pytest
import sqlalchemy as sa
from duckdb_engine import ConnectionWrapper
from sqlalchemy.pool import StaticPool

from analysis import SchemaError
from store import Library
from store.ingest import ingest
from store.library import _migrate
from store.library._models import SEQUENCES, TABLES, metadata


def _engine(con: duckdb.DuckDBPyConnection) -> sa.Engine:
    return sa.create_engine("duckdb://", creator=lambda: ConnectionWrapper(con.cursor()),
                            poolclass=StaticPool)


def _schema(con: duckdb.DuckDBPyConnection) -> dict:
    columns = con.execute(
        "SELECT table_name, ordinal_position, column_name, data_type, is_nullable "
        "FROM information_schema.columns WHERE table_name <> 'alembic_version' "
        "AND table_name IN (SELECT table_name FROM information_schema.tables "
        "WHERE table_type = 'BASE TABLE') "
        "ORDER BY table_name, ordinal_position").fetchall()
    constraints = con.execute(
        "SELECT tc.table_name, tc.constraint_type, list(k.column_name ORDER BY k.ordinal_position) "
        "FROM information_schema.table_constraints tc JOIN information_schema.key_column_usage k "
        "ON k.constraint_name = tc.constraint_name AND k.table_name = tc.table_name "
        "WHERE tc.constraint_type IN ('PRIMARY KEY', 'UNIQUE', 'FOREIGN KEY') "
        "AND tc.table_name <> 'alembic_version' "
        "GROUP BY tc.table_name, tc.constraint_type, tc.constraint_name ORDER BY ALL").fetchall()
    sequences = sorted(r[0] for r in con.execute(
        "SELECT sequence_name FROM duckdb_sequences()").fetchall())
    return {"columns": columns, "constraints": constraints, "sequences": sequences}


def test_migrations_produce_the_models_schema(tmp_path):
    migrated = duckdb.connect(str(tmp_path / "migrated.duckdb"))
    applied = _migrate.upgrade(_engine(migrated))
    assert applied == ["0001", "0002", "0003", "0004", "0005", "0006", "0007"] == _migrate.revisions()
    assert _migrate.current(_engine(migrated)) == _migrate.head() == "0007"
    # the documented view for plain DuckDB exists from the start (it is not in the models)
    view_cols = [r[0] for r in migrated.execute(
        "SELECT column_name FROM information_schema.columns WHERE table_name = 'motion_strings' "
        "ORDER BY ordinal_position").fetchall()]
    assert view_cols[:3] == ["motion_id", "motion", "version"] and "string" in view_cols

    modelled = duckdb.connect(str(tmp_path / "models.duckdb"))
    metadata.create_all(_engine(modelled))

    a, b = _schema(migrated), _schema(modelled)
    assert {r[0] for r in a["columns"]} == set(TABLES)
    assert a["columns"] == b["columns"]
    assert a["constraints"] == b["constraints"]
    assert a["sequences"] == b["sequences"] == sorted(s.name for s in SEQUENCES)
    # spot checks that the comparison sees real types
    types = {(r[0], r[2]): r[3] for r in a["columns"]}
    assert types[("structures", "boundary_frames")] == "BIGINT[]"
    assert types[("structures", "boundary_values")] == "DOUBLE[]"
    assert types[("skeletons", "channel_layout")] == "VARCHAR[]"
    assert ("motions", "PRIMARY KEY", ["id"]) in a["constraints"]


def test_downgrade_to_base_removes_everything(tmp_path):
    con = duckdb.connect(str(tmp_path / "c.duckdb"))
    eng = _engine(con)
    _migrate.upgrade(eng)
    assert _migrate.downgrade(eng, "base") == ["0007", "0006", "0005", "0004", "0003", "0002", "0001"]
    left = con.execute("SELECT table_name FROM information_schema.tables").fetchall()
    assert left == [("alembic_version",)]
    assert con.execute("SELECT count(*) FROM duckdb_sequences()").fetchone()[0] == 0
    assert _migrate.current(eng) is None


def _snapshot(con: duckdb.DuckDBPyConnection) -> dict[str, list]:
    """Every row of every table, with string ids replaced by the strings themselves."""
    snap = {}
    for table in TABLES:
        if table == "structures":
            snap[table] = con.execute(
                "SELECT s.param_set_id, s.motion_id, s.channel_idx, s.name_id, d.string, "
                "s.boundary_frames, s.boundary_times, s.boundary_values FROM structures s "
                "JOIN strings d ON d.id = s.string_id ORDER BY ALL").fetchall()
        elif table == "strings":
            snap[table] = con.execute(
                "SELECT string, n_segments, n_u, n_d, n_s FROM strings ORDER BY ALL").fetchall()
        else:
            snap[table] = con.execute(f"SELECT * FROM {table} ORDER BY ALL").fetchall()
    return snap


def test_populated_library_survives_downgrade_and_upgrade(tmp_path, samples_dir):
    lib_dir = tmp_path / "lib"
    with Library.open(lib_dir, create=True) as lib:
        files = [samples_dir / "02_01.bvh", samples_dir / "06_03.bvh"]
        result = ingest(lib, files, metadata=samples_dir / "trials.csv", jobs=1)
        assert result.ingested == 2 and not result.failed
        before = _snapshot(lib.con)
        strings_before = lib.structure("02_01").strings()
        assert len(before["structures"]) == 2 * 96

        assert _migrate.downgrade(lib.engine, "0001") == ["0007", "0006", "0005", "0004", "0003", "0002"]
        inline = lib.con.execute(
            "SELECT motion_id, channel_idx, string, n_segments FROM structures ORDER BY ALL").fetchall()
        assert len(inline) == len(before["structures"])
        assert {r[2] for r in inline} == {r[0] for r in before["strings"]}
        assert all(len(r[2]) == r[3] for r in inline)

        assert _migrate.upgrade(lib.engine) == ["0002", "0003", "0004", "0005", "0006", "0007"]
        # the digests went with 0004's downgrade (the next writer recomputes them), the
        # effector peaks with 0006's (retrieval at the peak recomputes them) and the angle
        # references with 0007's (``analyze`` stores them again)
        assert _snapshot(lib.con) == {**before, "frame_digests": [], "effector_events": [],
                                      "angle_references": []}

    # The re-upgraded library works as before, including a new ingest (sequences intact).
    with Library.open(lib_dir) as lib:
        assert lib.backfilled == 2
        assert _snapshot(lib.con) == {**before, "effector_events": [], "angle_references": []}
        from store.library._angles import fill_angle_references
        from store.simulate._retrieval import fill_effector_events

        assert fill_effector_events(lib) == 2
        assert fill_angle_references(lib) == 2  # CMU's: rows without a converted joint
        assert _snapshot(lib.con) == before
        assert lib.structure("02_01").strings() == strings_before
        result = ingest(lib, [samples_dir / "02_02.bvh"], jobs=1)
        assert result.ingested == 1
        assert lib.counts()["motions"] == 3
        new_strings = lib.con.execute("SELECT count(*), count(DISTINCT id) FROM strings").fetchone()
        assert new_strings[0] == new_strings[1]
        s = lib.structure("02_02")
        assert len(s.channels) == 96
        assert np.all(np.diff(s["Hips.Xrotation"].boundary_frames) > 0)


def test_open_applies_pending_migrations(tmp_path):
    lib_dir = tmp_path / "old"
    lib_dir.mkdir()
    con = duckdb.connect(str(lib_dir / "catalog.duckdb"))
    _migrate.upgrade(_engine(con), "0001")
    con.close()
    with pytest.raises(SchemaError, match=r"needs migrations 0002, 0003, 0004, 0005, 0006, 0007; `Library.open\(path, migrate=True\)`"):
        Library.open(lib_dir, migrate=False)
    with Library.open(lib_dir, read_only=True) as lib:
        assert lib.migrated == ["0002", "0003", "0004", "0005", "0006", "0007"]
        assert lib.revision() == "0007"
        assert lib.current_param_set()[0] == 1


def test_db_commands(tmp_path, samples_dir):
    from click.testing import CliRunner

    from store.cli import main

    lib = str(tmp_path / "lib")
    run = CliRunner().invoke
    assert "no library" in run(main, ["db", "current", "--lib", lib]).output
    assert run(main, ["init", "--lib", lib]).exit_code == 0
    assert run(main, ["ingest", str(samples_dir / "02_01.bvh"), "--lib", lib,
                      "--jobs", "1"]).exit_code == 0
    res = run(main, ["db", "current", "--lib", lib])
    assert res.exit_code == 0 and res.output.startswith("0007 (head 0007, up to date)")
    res = run(main, ["db", "downgrade", "0001", "--lib", lib])
    assert res.exit_code == 0 and "reverted 0007, 0006, 0005, 0004, 0003, 0002; now at 0001" in res.output, res.output
    res = run(main, ["db", "current", "--lib", lib])
    assert "pending 0002, 0003, 0004, 0005, 0006, 0007" in res.output and "motionlib db upgrade" in res.output, res.output
    # any other command migrates by itself and says so
    res = run(main, ["show", "02_01", "--lib", lib, "--json"])
    assert res.exit_code == 0, res.output
    assert "applied migrations 0002, 0003, 0004, 0005, 0006, 0007" in res.stderr, res.stderr
    assert json.loads(res.stdout)["n_frames"] == 343  # 344 in the file minus the T-pose frame
    assert run(main, ["db", "downgrade", "base", "--lib", lib]).exit_code == 0
    res = run(main, ["db", "upgrade", "--lib", lib])
    assert res.exit_code == 0 and "applied 0001, 0002, 0003, 0004, 0005, 0006, 0007; now at 0007" in res.output
    res = run(main, ["db", "downgrade", "0099", "--lib", lib])
    assert res.exit_code == 1 and "unknown revision" in res.output


def test_plain_duckdb_sees_motion_strings_right_after_ingest(tmp_path, samples_dir):
    """The documented view is there without any motionlib search having run."""
    lib_dir = tmp_path / "lib"
    with Library.open(lib_dir, create=True) as lib:
        ingest(lib, [samples_dir / "02_01.bvh"], jobs=1)
        want = lib.structure("02_01").strings()
    con = duckdb.connect(str(lib_dir / "catalog.duckdb"), read_only=True)
    rows = dict(con.execute("SELECT channel, string FROM motion_strings WHERE motion = '02_01' "
                            "AND is_current").fetchall())
    con.close()
    assert rows == want and len(rows) == 96


def test_quick_revision_checks_agree_with_alembic(tmp_path):
    """Opening an up-to-date library reads the head from the revision files and the
    current revision through DuckDB; both must say what Alembic says."""
    assert _migrate.quick_head() == _migrate.head()
    con = duckdb.connect(str(tmp_path / "empty.duckdb"))
    assert _migrate.quick_current(con) is None
    con.close()
    with Library.open(tmp_path / "lib", create=True) as lib:
        assert _migrate.quick_current(lib.con) == _migrate.current(lib.engine) == _migrate.head()
        _migrate.downgrade(lib.engine, "0001")
        assert _migrate.quick_current(lib.con) == _migrate.current(lib.engine) == "0001"
    with Library.open(tmp_path / "lib") as lib:  # not at head: Alembic upgrades it
        assert lib.migrated == _migrate.revisions()[1:]
        assert _migrate.quick_current(lib.con) == _migrate.head()


def test_everyday_commands_import_neither_alembic_nor_scipy(tmp_path, samples_dir):
    """Alembic/SQLAlchemy (~0.25 s), scipy.optimize (~0.3 s) and scipy.spatial (~0.4 s)
    load only when a migration runs, a motion is retargeted or simulated, not for
    ingest, ls, show or search.  06_03 has a joint near gimbal lock (``LThumb``), whose
    strings ingest computes in reference-relative angles (docs/store.md) with plain numpy.)"""
    import subprocess
    import sys

    lib_dir = tmp_path / "lib"
    with Library.open(lib_dir, create=True) as lib:
        ingest(lib, [samples_dir / "02_01.bvh"], jobs=1)
    code = (
        "import sys\n"
        "from store.cli import main\n"
        f"lib = {str(lib_dir)!r}\n"
        f"src = {str(samples_dir / '06_03.bvh')!r}\n"
        "for args in (['ingest', src, '--jobs', '1'], ['ls'], ['show', '02_01'],\n"
        "             ['search', 'RightForeArm.Xrotation ~ \"D\"']):\n"
        "    try:\n"
        "        main([*args, '--lib', lib])\n"
        "    except SystemExit as e:\n"
        "        assert not e.code, (args, e.code)\n"
        "heavy = [m for m in ('sqlalchemy', 'alembic', 'scipy.optimize', 'scipy.spatial')\n"
        "         if m in sys.modules]\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "HEAVY []" in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]
