"""Frames on object storage (an S3 server run here by moto) and on a directory outside
the library: every command that reads or writes frames works from there and gives what a
library with ``<lib>/frames`` gives."""

from __future__ import annotations

import json
import socket

import numpy as np
import pytest
from click.testing import CliRunner

from analysis import MotionLibError
from store import Library
from store.cli import main
from store.library import _frames

moto_server = pytest.importorskip("moto.server", reason="pip install 'moto[server]'")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def s3_server():
    """moto's S3 in server mode on a free loopback port, with bucket ``motions``; the
    AWS_* variables point this process (and the workers it forks or spawns) at it."""
    import logging

    import boto3

    logging.getLogger("werkzeug").setLevel(logging.WARNING)  # one line per request otherwise
    port = _free_port()
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    env = {"AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}", "AWS_ACCESS_KEY_ID": "testing",
           "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1"}
    mp = pytest.MonkeyPatch()
    for k, v in env.items():
        mp.setenv(k, v)
    mp.delenv("AWS_ENDPOINT_URL_S3", raising=False)
    mp.delenv("AWS_REGION", raising=False)
    _frames._S3.clear()
    client = boto3.client("s3", endpoint_url=env["AWS_ENDPOINT_URL"], region_name="us-east-1")
    client.create_bucket(Bucket="motions")
    try:
        yield client
    finally:
        _frames._S3.clear()
        mp.undo()
        server.stop()


def _cli(*args: str) -> str:
    res = CliRunner().invoke(main, list(args))
    assert res.exit_code == 0, res.output
    return res.stdout


def _keys(client, prefix: str) -> set[str]:
    """Object names under ``prefix`` (pyarrow keeps a ``prefix/`` marker when it deletes
    the last object of a "directory": not a file)."""
    out = client.list_objects_v2(Bucket="motions", Prefix=prefix)
    return {o["Key"].rsplit("/", 1)[1] for o in out.get("Contents", [])} - {""}


def _scrub(doc, drop: set[str]):
    """``doc`` without the keys in ``drop`` at any depth (clock times, output paths)."""
    if isinstance(doc, dict):
        return {k: _scrub(v, drop) for k, v in doc.items() if k not in drop}
    if isinstance(doc, list):
        return [_scrub(v, drop) for v in doc]
    return doc


def _same_json(a: dict, b: dict, drop: set[str]) -> None:
    assert _scrub(a, drop) == _scrub(b, drop)


@pytest.fixture(scope="module")
def libraries(tmp_path_factory, samples_dir, s3_server):
    """The five sample takes ingested twice: frames in ``<lib>/frames`` and on S3."""
    root = tmp_path_factory.mktemp("s3libs")
    local, remote = root / "local", root / "remote"
    _cli("init", "--lib", str(local))
    out = _cli("init", "--lib", str(remote), "--frames", "s3://motions/lab/frames")
    assert "frames in s3://motions/lab/frames" in out
    for lib in (local, remote):
        doc = json.loads(_cli("ingest", str(samples_dir), "--metadata",
                              str(samples_dir / "trials.csv"), "--lib", str(lib), "--jobs", "2",
                              "--json"))
        assert doc["ingested"] == 5 and doc["failed"] == []
    return local, remote


def test_frames_live_on_s3_and_read_back_identically(libraries, s3_server, tmp_path):
    local, remote = libraries
    assert not list((remote / "frames").glob("*.parquet"))  # nothing beside the catalog
    with Library.open(remote, read_only=True) as r, Library.open(local, read_only=True) as lo:
        files = {row[0] for row in r.con.execute("SELECT frames_file FROM motions").fetchall()}
        assert files and files == _keys(s3_server, "lab/frames/")
        for name in ("02_01", "02_06", "06_03"):
            a, b = r.load_motion(name), lo.load_motion(name)
            assert a.values.tobytes() == b.values.tobytes() and a.times.tobytes() == b.times.tobytes()
    # export writes the same bytes from either library
    for lib, out in ((local, tmp_path / "a.bvh"), (remote, tmp_path / "b.bvh")):
        _cli("export", "02_06", "--lib", str(lib), "-o", str(out))
    assert (tmp_path / "a.bvh").read_bytes() == (tmp_path / "b.bvh").read_bytes()


def test_analyze_retarget_simulate_report_from_s3(libraries, s3_server, tmp_path):
    local, remote = libraries
    docs = {}
    for tag, lib in (("local", local), ("remote", remote)):
        d = docs[tag] = {}
        d["analyze"] = json.loads(_cli("analyze", "--lib", str(lib), "--eps-time", "0.25",
                                       "--json"))
        d["retarget"] = json.loads(_cli("retarget", "02_06", "--offset", "0", "0.05", "0.05",
                                        "--lib", str(lib), "-o", str(tmp_path / f"{tag}-r.bvh"),
                                        "--json"))
        d["simulate"] = json.loads(_cli("simulate", "--target", "0.4", "-0.2", "1.2", "--lib",
                                        str(lib), "-o", str(tmp_path / f"{tag}-s.bvh"),
                                        "--json"))
        d["report"] = json.loads(_cli("report", "--lib", str(lib), "--json"))
    a, b = docs["local"], docs["remote"]
    assert a["analyze"]["analysed"] == b["analyze"]["analysed"] == 5
    _same_json(a["analyze"], b["analyze"], {"seconds"})
    clocks = {"output", "seconds", "time_s", "mom_time_s", "retrieval_s", "source"}
    _same_json(a["retarget"], b["retarget"], clocks)
    assert a["retarget"]["source"].endswith("local:02_06")
    assert b["retarget"]["source"].endswith("remote:02_06")
    _same_json(a["simulate"], b["simulate"], clocks)
    _same_json(a["report"], b["report"], {"library", "seconds", "generated_at", "created_at"})
    for kind in ("r", "s"):
        assert (tmp_path / f"local-{kind}.bvh").read_bytes() == \
            (tmp_path / f"remote-{kind}.bvh").read_bytes()
    # the two stored variants' frames went to S3 as well
    with Library.open(remote, read_only=True) as r:
        files = {row[0] for row in r.con.execute("SELECT frames_file FROM motions").fetchall()}
        assert r.con.execute("SELECT count(*) FROM variants").fetchone()[0] == 2
    assert files == _keys(s3_server, "lab/frames/")


def test_unreferenced_objects_are_removed_by_the_next_writer(libraries, s3_server):
    _, remote = libraries
    s3_server.put_object(Bucket="motions", Key="lab/frames/deadbeef.parquet", Body=b"partial")
    with Library.open(remote, read_only=True) as r:
        assert r.removed_orphans == []  # a reader never deletes
    assert "deadbeef.parquet" in _keys(s3_server, "lab/frames/")
    with Library.open(remote) as w:
        assert w.removed_orphans == ["deadbeef.parquet"]
    assert "deadbeef.parquet" not in _keys(s3_server, "lab/frames/")


def test_missing_bucket_and_bad_locations_are_clear_errors(tmp_path, s3_server):
    res = CliRunner().invoke(main, ["init", "--lib", str(tmp_path / "x"), "--frames",
                                    "s3://no-such-bucket/p"])
    assert res.exit_code == 1 and "bucket 'no-such-bucket' does not exist" in res.output
    assert not (tmp_path / "x" / "storage.json").exists()
    with pytest.raises(MotionLibError, match="gs://b/p"):
        _frames.FramesStore.parse("gs://b/p")


def test_frames_in_a_shared_directory(tmp_path, samples_dir):
    """``--frames DIR``: what an HPC cluster's workers mount (NFS, Lustre)."""
    shared = tmp_path / "nfs" / "frames"
    _cli("init", "--lib", str(tmp_path / "lib"), "--frames", str(shared))
    _cli("ingest", str(samples_dir / "02_01.bvh"), str(samples_dir / "06_03.bvh"), "--lib",
         str(tmp_path / "lib"))
    with Library.open(tmp_path / "lib") as lib:
        files = {r[0] for r in lib.con.execute("SELECT frames_file FROM motions").fetchall()}
        assert {p.name for p in shared.iterdir()} == files
        assert not any((tmp_path / "lib" / "frames").glob("*"))
        m = lib.load_motion("06_03")
        from store.formats import load

        src = load(samples_dir / "06_03.bvh")
        assert np.array_equal(m.values, src.values[1:])  # the T-pose frame is dropped
    # reopening with another location is refused rather than silently ignored
    with pytest.raises(MotionLibError, match="keeps its frames in"):
        Library.open(tmp_path / "lib", frames=tmp_path / "elsewhere")


def test_cluster_workers_write_frames_to_s3(libraries, s3_server, tmp_path, samples_dir):
    """``local:1`` spawns a worker process that gets the AWS_* variables and writes the
    frames objects itself; the driver only commits the catalog rows."""
    pytest.importorskip("distributed", reason="pip install 'motionlib[cluster]'")
    local, _ = libraries
    lib_dir = tmp_path / "lib"
    with Library.open(lib_dir, create=True, frames="s3://motions/cluster") as lib:
        res = lib.ingest([samples_dir / "02_01.bvh", samples_dir / "06_03.bvh"],
                         metadata=samples_dir / "trials.csv", cluster="local:1")
        assert res.ingested == 2 and res.failed == []
        files = {r[0] for r in lib.con.execute("SELECT frames_file FROM motions").fetchall()}
        with Library.open(local, read_only=True) as lo:
            for name in ("02_01", "06_03"):
                assert lib.load_motion(name).values.tobytes() == \
                    lo.load_motion(name).values.tobytes()
    assert files == _keys(s3_server, "cluster/")


def test_a_failed_commit_removes_its_frames_object(libraries, s3_server, samples_dir,
                                                   monkeypatch):
    """The writer's own frames file (a variant, add_motion) is deleted from S3 when its
    transaction rolls back, and the original error is what the caller sees."""
    from store.formats import load
    from store.library import _writer

    _, remote = libraries
    before = _keys(s3_server, "lab/frames/")

    def broken(*args, **kwargs):
        raise RuntimeError("disk full (simulated inside the transaction)")

    monkeypatch.setattr(_writer, "_insert_rows", broken)
    with Library.open(remote) as lib, pytest.raises(RuntimeError, match="disk full"):
        lib.add_motion(load(samples_dir / "02_02.bvh"), origin="synthetic")
    assert _keys(s3_server, "lab/frames/") == before
