"""Ingest and re-analysis on a real Dask cluster: a scheduler and two workers, each a
separate OS process started here, reached at ``tcp://127.0.0.1:PORT``."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from analysis import SMSRParams
from store import Library
from store.cli import main
from store.ingest import analyse_motion, analyze, ingest

distributed = pytest.importorskip("distributed", reason="pip install 'motionlib[cluster]'")

#: Seconds the scheduler and workers get to start (imports on a loaded 2-core machine).
START_TIMEOUT_S = 120


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs: list[subprocess.Popen]) -> None:
    """SIGTERM each process group (a worker's nanny and its worker), then SIGKILL."""
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + 20
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
        try:
            os.killpg(p.pid, signal.SIGKILL)  # whatever is left of the group
        except ProcessLookupError:
            pass
        p.wait(timeout=10)


@pytest.fixture(scope="module")
def dask_scheduler(tmp_path_factory):
    """``dask scheduler`` and two ``dask worker --nworkers 1 --nthreads 1`` processes;
    yields the scheduler address and stops all three even when a test fails."""
    log_dir = tmp_path_factory.mktemp("dask-logs")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ)
    env.setdefault("NUMBA_CACHE_DIR", str(log_dir / "numba"))
    dask = [sys.executable, "-m", "dask"]
    procs: list[subprocess.Popen] = []

    def start(args: list[str], name: str) -> None:
        with open(log_dir / f"{name}.log", "wb") as log:
            procs.append(subprocess.Popen(dask + args, stdout=log, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, env=env,
                                          start_new_session=True))

    try:
        start(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
               "--no-show"], "scheduler")
        for i in range(2):
            start(["worker", address, "--nworkers", "1", "--nthreads", "1", "--host",
                   "127.0.0.1", "--no-dashboard", "--name", f"w{i}"], f"worker{i}")
        with distributed.Client(address, timeout=START_TIMEOUT_S) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
        yield address
    except Exception:
        for f in sorted(log_dir.glob("*.log")):
            sys.stderr.write(f"--- {f.name}\n{f.read_text(errors='replace')[-3000:]}\n")
        raise
    finally:
        _stop(procs)


def _snapshot(lib: Library) -> dict[str, dict]:
    """Everything a motion is, by name: catalog fields, strings, boundary points,
    effectors and the decoded frames."""
    out = {}
    pid = lib.current_param_set()[0]
    cols = ("name", "content_hash", "file_size", "format", "fps", "file_fps", "n_frames",
            "first_frame", "duration_s", "n_channels", "unit_m", "up_axis", "subject", "trial",
            "description", "category", "meta", "notes", "source_path")
    for row in lib.con.execute(f"SELECT id, {', '.join(cols)} FROM motions ORDER BY name"
                               ).fetchall():
        mid, fields = row[0], dict(zip(cols, row[1:]))
        st = lib.structure(mid, pid)
        times, values = lib.load_motion(mid).times, lib.load_motion(mid).values
        out[fields["name"]] = {
            "fields": fields,
            "channels": lib.con.execute(
                "SELECT n.name FROM channels c JOIN channel_names n ON n.id = c.name_id "
                "WHERE c.motion_id = ? ORDER BY c.idx", [mid]).fetchall(),
            "strings": [c.string for c in st.channels],
            "bounds": [(c.boundary_frames, c.boundary_times, c.boundary_values)
                       for c in st.channels],
            "effectors": lib.con.execute(
                "SELECT effector, joint, x_m, y_m, z_m FROM effectors WHERE motion_id = ? "
                "ORDER BY effector", [mid]).fetchall(),
            "times": times, "values": values,
        }
    return out


def _assert_same(a: dict[str, dict], b: dict[str, dict]) -> None:
    assert sorted(a) == sorted(b)
    for name, x in a.items():
        y = b[name]
        assert x["fields"] == y["fields"], name
        assert x["channels"] == y["channels"] and x["effectors"] == y["effectors"], name
        assert x["strings"] == y["strings"], name
        for (f1, t1, v1), (f2, t2, v2) in zip(x["bounds"], y["bounds"], strict=True):
            assert np.array_equal(f1, f2) and np.array_equal(t1, t2) and np.array_equal(v1, v2)
        # bit for bit, -0.0 included
        assert x["values"].tobytes() == y["values"].tobytes(), name
        assert x["times"].tobytes() == y["times"].tobytes(), name


def _consistent(lib_dir: Path) -> int:
    """Reopen as writer (removes unreferenced frames files), then: no duplicate, no
    partial motion, every frames file referenced.  Returns the number of motions."""
    with Library.open(lib_dir) as lib:
        con = lib.con
        pid = lib.current_param_set()[0]
        dup = con.execute("SELECT count(*) - count(DISTINCT content_hash), "
                          "count(*) - count(DISTINCT name) FROM motions").fetchone()
        assert dup == (0, 0), "a motion was committed twice"
        rows = con.execute(
            "SELECT m.id, m.n_channels, m.n_frames, m.frames_file, m.frames_row_group, "
            "(SELECT count(*) FROM channels c WHERE c.motion_id = m.id), "
            "(SELECT count(*) FROM structures s WHERE s.motion_id = m.id "
            "AND s.param_set_id = ?) FROM motions m", [pid]).fetchall()
        for mid, n_ch, n_fr, name, rg, n_c, n_s in rows:
            assert n_c == n_ch and n_s == n_ch, f"motion {mid} is partial"
            times, values = lib.frames.read(lib.frame_ref(mid))  # verified
            assert values.shape == (n_fr, n_ch) and times.shape == (n_fr,)
        assert set(lib.frames_store.names()) == {r[3] for r in rows}
        return len(rows)


@pytest.fixture(scope="module")
def local_library(tmp_path_factory, cmu_bvh_files, data_dir):
    lib_dir = tmp_path_factory.mktemp("local") / "lib"
    with Library.open(lib_dir, create=True) as lib:
        res = ingest(lib, cmu_bvh_files, metadata=data_dir / "cmu" / "trials.csv", jobs=2)
        assert res.ingested == 23 and not res.failed
        yield _snapshot(lib)


def test_cli_ingest_on_a_cluster_equals_a_local_ingest(tmp_path, dask_scheduler, local_library,
                                                       cmu_bvh_files, data_dir):
    lib_dir = tmp_path / "lib"
    runner = CliRunner()
    assert runner.invoke(main, ["init", "--lib", str(lib_dir)]).exit_code == 0
    res = runner.invoke(main, ["ingest", *map(str, cmu_bvh_files), "--metadata",
                               str(data_dir / "cmu" / "trials.csv"), "--lib", str(lib_dir),
                               "--cluster", dask_scheduler, "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    assert report["ingested"] == 23 and report["failed"] == []
    with Library.open(lib_dir, read_only=True) as lib:
        _assert_same(_snapshot(lib), local_library)
    # a re-run skips everything by content hash, on the cluster too
    again = json.loads(runner.invoke(main, ["ingest", str(data_dir / "cmu" / "bvh"), "--lib",
                                            str(lib_dir), "--cluster", dask_scheduler, "--json"]
                                     ).stdout)
    assert (again["ingested"], again["skipped"], again["failed"]) == (0, 23, [])
    assert _consistent(lib_dir) == 23

    # re-analysis on the cluster equals SMSR of the stored frames done here
    params = SMSRParams(eps_time=0.25)
    with Library.open(lib_dir) as lib:
        remote = analyze(lib, params, cluster=dask_scheduler)
        assert remote["analysed"] == 23 and lib.current_param_set()[0] == remote["param_set"]
        for name in local_library:
            stored = lib.structure(name, remote["param_set"]).channels
            here = analyse_motion(lib.load_motion(name), params,
                                  remote["eps_dx_position_m"]).channels
            assert [c.string for c in stored] == [c.string for c in here], name
            for a, b in zip(stored, here, strict=True):
                assert np.array_equal(a.boundary_frames, b.boundary_frames), name
                assert np.array_equal(a.boundary_values, b.boundary_values), name


def test_a_worker_killed_mid_ingest_loses_nothing(tmp_path, dask_scheduler, local_library,
                                                  cmu_bvh_files, data_dir):
    """SIGKILL one worker process when the first chunk is in and others are running:
    Dask reruns its task, the catalog gets every motion once and whole."""
    killed: list[int] = []
    with distributed.Client(dask_scheduler, timeout=START_TIMEOUT_S) as watcher:
        pids = watcher.run(os.getpid)

        def on_progress(done: int, nbytes: int) -> None:
            if killed:
                return
            busy = [addr for addr, keys in watcher.processing().items()
                    if any(str(k).startswith("motionlib-ingest") for k in keys)]
            if busy:
                killed.append(pids[busy[0]])
                os.kill(pids[busy[0]], signal.SIGKILL)

        lib_dir = tmp_path / "lib"
        with Library.open(lib_dir, create=True) as lib:
            # two files per chunk: a dozen tasks, so work is in flight at the first result
            res = ingest(lib, cmu_bvh_files, metadata=data_dir / "cmu" / "trials.csv",
                         cluster=dask_scheduler, on_progress=on_progress, batch_motions=2)
        assert killed, "no worker was busy when the first chunk came in"
        assert res.failed == [] and res.ingested == 23 and res.skipped == 0
        assert _consistent(lib_dir) == 23
        with Library.open(lib_dir, read_only=True) as lib:
            _assert_same(_snapshot(lib), local_library)
        # the nanny restarts the killed worker: the cluster is whole for the next test
        watcher.wait_for_workers(2, timeout=START_TIMEOUT_S)
        assert killed[0] not in watcher.run(os.getpid).values()


def test_unreachable_scheduler_is_a_clear_error(tmp_path):
    from store.ingest import ClusterError

    port = _free_port()
    with Library.open(tmp_path / "lib", create=True) as lib, \
            pytest.raises(ClusterError, match=f"127.0.0.1:{port}"):
        from store.ingest import _cluster as cluster

        cluster.CONNECT_TIMEOUT_S, old = 2.0, cluster.CONNECT_TIMEOUT_S
        try:
            ingest(lib, [], cluster=f"tcp://127.0.0.1:{port}")
        finally:
            cluster.CONNECT_TIMEOUT_S = old
