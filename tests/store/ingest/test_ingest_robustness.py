"""Ingest: idempotency, versions, bad files, metadata, the writer lock and kill -9."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import REPO

from analysis import LibraryLocked, NotFound
from store import Library
from store.cli import main
from store.ingest import ingest, read_metadata
from store.library import FrameReader, FrameRef, frames_dir
from store.library._checkpoint import MARKER_ENV, PAUSE_ENV


def _check_consistent(lib: Library) -> int:
    """No partial motion: every motion has all its rows and its frames; returns the count."""
    con = lib.con
    motions = con.execute("SELECT id, n_channels, n_frames, frames_file, frames_row_group "
                          "FROM motions").fetchall()
    digests = dict(con.execute("SELECT motion_id, digest FROM frame_digests").fetchall())
    assert set(digests) == {m[0] for m in motions}, "a motion without its frames digest"
    pid = lib.current_param_set()[0]
    per = dict(con.execute("SELECT motion_id, count(*) FROM channels GROUP BY 1").fetchall())
    st = dict(con.execute("SELECT motion_id, count(*) FROM structures WHERE param_set_id = ? "
                          "GROUP BY 1", [pid]).fetchall())
    for table in ("channels", "structures", "effectors"):
        orphans = con.execute(f"SELECT count(*) FROM {table} t WHERE NOT EXISTS "
                              "(SELECT 1 FROM motions m WHERE m.id = t.motion_id)").fetchone()[0]
        assert orphans == 0, f"{table} has rows of a motion that is not stored"
    reader = FrameReader(lib.path)
    for mid, n_channels, n_frames, name, rg in motions:
        assert per.get(mid) == n_channels and st.get(mid) == n_channels
        times, values = reader.read(FrameRef(mid, str(mid), name, rg, digests[mid]))
        assert values.shape == (n_frames, n_channels) and times.shape == (n_frames,)
    reader.close()
    referenced = {m[3] for m in motions}
    on_disk = {p.name for p in frames_dir(lib.path).iterdir()}
    assert on_disk == referenced, "unreferenced frames files after a writer opened the library"
    return len(motions)


def test_idempotent_and_superseded_versions(tmp_path, samples_dir):
    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(samples_dir / "02_01.bvh", src)
    shutil.copy(samples_dir / "06_03.bvh", src)
    with Library.open(tmp_path / "lib", create=True) as lib:
        first = ingest(lib, [src], jobs=1)
        assert (first.ingested, first.skipped, first.failed) == (2, 0, [])
        counts = lib.counts()
        again = ingest(lib, [src, src / "02_01.bvh"], jobs=1)
        assert (again.ingested, again.skipped) == (0, 2)
        assert lib.counts() == counts
        # Same content at another path: already present.
        shutil.copy(samples_dir / "02_01.bvh", tmp_path / "copy.bvh")
        assert ingest(lib, [tmp_path / "copy.bvh"], jobs=1).skipped == 1

        # Change the file: drop its last frame (a new, valid file at the same path).
        path = src / "02_01.bvh"
        lines = path.read_text().splitlines()
        i = next(k for k, line in enumerate(lines) if line.startswith("Frames:"))
        n = int(lines[i].split()[1])
        lines[i] = f"Frames: {n - 1}"
        path.write_text("\n".join(lines[:-1]) + "\n")
        old_id = lib.resolve("02_01")
        changed = ingest(lib, [src], jobs=1)
        assert (changed.ingested, changed.skipped) == (1, 1)
        new_id = lib.resolve("02_01")
        assert new_id != old_id and lib.resolve("02_01@2") == new_id
        assert lib.resolve("02_01@1") == old_id
        assert lib.motion_info(old_id)["superseded_by"] == new_id
        assert lib.motion_info(new_id)["superseded_by"] is None
        assert lib.load_motion(new_id).n_frames == lib.load_motion(old_id).n_frames - 1
        assert [(r["id"], r["name"]) for r in lib.list_motions()] == [
            (new_id, "02_01"), (lib.resolve("06_03"), "06_03")]
        assert {r["id"] for r in lib.list_motions(include_superseded=True)} == {
            old_id, new_id, lib.resolve("06_03")}
        assert lib.display_ids([old_id, new_id]) == ["02_01@1", "02_01"]
        assert _check_consistent(lib) == 3


def test_same_name_from_two_folders_is_ambiguous(tmp_path, samples_dir, cmu_bvh_files):
    other = tmp_path / "other"
    other.mkdir()
    lines = (samples_dir / "02_01.bvh").read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("Frames:"))
    lines[i] = f"Frames: {int(lines[i].split()[1]) - 2}"
    (other / "02_01.bvh").write_text("\n".join(lines[:-2]) + "\n")
    with Library.open(tmp_path / "lib", create=True) as lib:
        res = ingest(lib, [samples_dir / "02_01.bvh", other / "02_01.bvh"], jobs=1)
        assert res.ingested == 2
        with pytest.raises(NotFound, match="ambiguous"):
            lib.resolve("02_01")
        rows = dict(zip(lib.display_ids([r["id"] for r in lib.list_motions()]),
                        lib.list_motions()))
        assert sorted(rows) == ["02_01@1", "02_01@2"]
        by_path = {Path(r["source_path"]).parent.name: r for r in rows.values()}
        assert by_path["other"]["n_frames"] == by_path["samples"]["n_frames"] - 2
        for label, r in rows.items():  # name@version and the numeric id name the same motion
            assert lib.resolve(label) == r["id"] == lib.resolve(str(r["id"]))


def test_bad_files_fail_with_a_reason_and_leave_no_rows(tmp_path, samples_dir, data_dir):
    src = tmp_path / "batch"
    src.mkdir()
    shutil.copy(samples_dir / "02_02.bvh", src / "good.bvh")
    text = (samples_dir / "02_01.bvh").read_text()
    (src / "truncated.bvh").write_text(text[: int(len(text) * 0.6)].rsplit(" ", 1)[0])
    (src / "empty.bvh").write_text("")
    shutil.copy(data_dir / "c3d" / "sample_static.c3d", src / "markers.c3d")
    lib_dir = tmp_path / "lib"
    CliRunner().invoke(main, ["init", "--lib", str(lib_dir)])
    res = CliRunner().invoke(main, ["ingest", str(src), "--lib", str(lib_dir), "--json",
                                    "--jobs", "1"])
    assert res.exit_code == 1
    doc = json.loads(res.stdout)
    assert doc["ingested"] == 1 and [m["name"] for m in doc["motions"]] == ["good"]
    failed = {Path(f["path"]).name: f["error"] for f in doc["failed"]}
    assert set(failed) == {"truncated.bvh", "empty.bvh", "markers.c3d"}
    for name, error in failed.items():
        assert name in error  # every reason names its file
    assert "line" in failed["truncated.bvh"] or ":" in failed["truncated.bvh"].split(name)[-1]
    with Library.open(lib_dir) as lib:
        assert _check_consistent(lib) == 1
        assert lib.counts()["channels"] == 96
    # usage error: exit 2
    assert CliRunner().invoke(main, ["ingest", "--lib", str(lib_dir)]).exit_code == 2


def test_metadata_fps_override(tmp_path, samples_dir):
    csv = tmp_path / "trials.csv"
    csv.write_text('Subject,Trial #,Motion Description,framerate\n'
                   '2,1,"walk - slow",60\n2,2,walk,120\n')
    meta = read_metadata(csv)
    assert meta["02_01"] == {"subject": "2", "trial": "1", "description": "walk - slow",
                             "category": "walk", "fps": 60.0}
    lib_dir = tmp_path / "lib"
    CliRunner().invoke(main, ["init", "--lib", str(lib_dir)])
    res = CliRunner().invoke(main, ["ingest", str(samples_dir / "02_01.bvh"),
                                    str(samples_dir / "02_02.bvh"), "--metadata", str(csv),
                                    "--lib", str(lib_dir), "--jobs", "1"])
    assert res.exit_code == 0, res.output
    assert "02_01: frame rate 60 fps from the metadata CSV replaces the file's 120 fps" in res.stderr
    assert "02_02: frame rate" not in res.stderr
    with Library.open(lib_dir) as lib:
        info = lib.motion_info("02_01")
        assert info["fps"] == 60.0 and info["file_fps"] == pytest.approx(120.0, rel=1e-5)
        assert info["duration_s"] == pytest.approx((info["n_frames"] - 1) / 60.0)
        assert info["category"] == "walk" and info["description"] == "walk - slow"
        times = lib.load_motion("02_01").times
        np.testing.assert_allclose(np.diff(times), 1 / 60.0, rtol=1e-4)
        s = lib.structure("02_01")
        assert s["Hips.Xrotation"].boundary_times[-1] == pytest.approx(times[-1])


def _python() -> list[str]:
    return [sys.executable, "-c"]


def _hold(lib_dir: Path, conn) -> None:
    lib = Library.open(lib_dir)
    conn.send("ready")
    time.sleep(60)
    lib.close()


def test_second_writer_gets_library_in_use(tmp_path, samples_dir):
    lib_dir = tmp_path / "lib"
    with Library.open(lib_dir, create=True) as lib:
        ingest(lib, [samples_dir / "02_01.bvh"], jobs=1)
        before = lib.counts()
    ctx = mp.get_context("fork")
    here, there = ctx.Pipe()
    holder = ctx.Process(target=_hold, args=(lib_dir, there), daemon=True)
    holder.start()
    try:
        assert here.poll(30) and here.recv() == "ready"
        with pytest.raises(LibraryLocked, match="in use by another motionlib process"):
            Library.open(lib_dir)
        # a real second motionlib process: one line, exit code 1, no traceback
        second = subprocess.run(
            [sys.executable, "-c", "from store.cli import main; main()", "ingest",
             str(samples_dir / "02_02.bvh"), "--lib", str(lib_dir)],
            check=False, cwd=REPO, capture_output=True, text=True, timeout=120)
        assert second.returncode == 1
        err = second.stderr.strip().splitlines()
        assert len(err) == 1 and "in use" in err[0] and "Traceback" not in second.stderr
        assert str(holder.pid) in err[0]
        res = CliRunner().invoke(main, ["ls", "--lib", str(lib_dir)])
        assert res.exit_code == 1 and "in use" in res.output
    finally:
        holder.kill()
        holder.join()
    with Library.open(lib_dir) as lib:
        assert lib.counts() == before
        _check_consistent(lib)


def _ingest_child(lib_dir: Path, files: list[str], jobs: int, pause: str | None,
                  marker: Path | None, conn) -> None:
    if pause:  # stop at a point of the ingest's progress (store._checkpoint)
        os.environ[PAUSE_ENV] = pause
        os.environ[MARKER_ENV] = str(marker)
    with Library.open(lib_dir, create=True) as lib:
        # batch_motions=1: a commit per file, so there are many points to stop at
        r = ingest(lib, files, jobs=jobs, batch_motions=1)
        conn.send((r.ingested, r.skipped, len(r.failed)))


def _run_ingest(lib_dir: Path, files: list[str], *, jobs: int = 1, pause: str | None = None,
                marker: Path | None = None):
    """An ingest in a forked process (already-imported code: no interpreter start-up)."""
    ctx = mp.get_context("fork")
    here, there = ctx.Pipe()
    proc = ctx.Process(target=_ingest_child, args=(lib_dir, files, jobs, pause, marker, there))
    proc.start()
    return proc, here


def _wait_for(marker: Path, proc, limit_s: float = 600.0) -> dict:
    """The marker of the paused process (a generous limit: only a hung test waits long)."""
    deadline = time.monotonic() + limit_s
    while not marker.exists():
        assert proc.is_alive(), f"the ingest ended (exit {proc.exitcode}) before {marker.name}"
        assert time.monotonic() < deadline, f"no {marker.name} after {limit_s:.0f} s"
        time.sleep(0.02)
    return json.loads(marker.read_text())


#: (point@n, workers, motions the catalog holds after the kill): with one file per batch,
#: the k-th file handed over finds k-1 committed; the k-th frames file is written after
#: k-1 commits (left under its temporary name for the writer) and made durable by the
#: writer before the k-th commit; inside the k-th transaction k-1 are committed.
_KILLS = [("prepare@3", 1, 2), ("frames-written@4", 1, 3), ("frames-durable@4", 1, 3),
          ("frames-durable@3", 2, 2), ("commit@5", 1, 4), ("committed@7", 1, 7),
          ("committed@2", 2, 2)]


@pytest.mark.parametrize(("pause", "jobs", "stored"), _KILLS)
def test_kill_9_at_a_point_of_progress_leaves_no_partial_motion(tmp_path, samples_dir, cmu_bvh_files,
                                                                pause, jobs, stored):
    files = [str(samples_dir / f"{s}.bvh") for s in ("02_01", "02_02", "06_03")]
    files += [str(f) for f in cmu_bvh_files
              if f.stem in ("02_03", "02_04", "05_03", "06_04", "06_05")]
    lib_dir, marker = tmp_path / "lib", tmp_path / "paused.json"
    proc, _ = _run_ingest(lib_dir, files, jobs=jobs, pause=pause, marker=marker)
    at = _wait_for(marker, proc)
    assert f"{at['point']}@{at['n']}" == pause
    assert proc.is_alive()                      # still ingesting, paused: the kill interrupts
    os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    assert proc.exitcode == -signal.SIGKILL
    on_disk = {p.name for p in frames_dir(lib_dir).iterdir()}
    with Library.open(lib_dir) as lib:          # replays the WAL, drops orphan frames files
        # the catalog was incomplete at the kill, exactly as far as the point says
        assert _check_consistent(lib) == stored < len(files)
        if pause.startswith(("frames-written", "frames-durable", "commit@")):
            # the interrupted batch's frames file was durable and is now gone
            assert lib.removed_orphans and set(lib.removed_orphans) <= on_disk
    # a re-run finishes the job: the rest ingested, nothing twice
    proc, conn = _run_ingest(lib_dir, files, jobs=jobs)
    ingested, skipped, failed = conn.recv()
    proc.join()
    assert proc.exitcode == 0 and (ingested, skipped, failed) == (len(files) - stored, stored, 0)
    with Library.open(lib_dir) as lib:
        assert _check_consistent(lib) == len(files)
        names = [r["name"] for r in lib.list_motions(include_superseded=True)]
        assert sorted(names) == sorted(Path(f).stem for f in files)   # no duplicates


def test_kill_9_of_the_ingest_command_at_a_commit(tmp_path, samples_dir):
    """The same through a real ``motionlib ingest`` process with workers."""
    files = [str(samples_dir / f"{s}.bvh") for s in ("02_01", "02_02", "06_02", "06_03")]
    lib_dir, marker = tmp_path / "lib", tmp_path / "paused.json"
    assert CliRunner().invoke(main, ["init", "--lib", str(lib_dir)]).exit_code == 0
    # inside the first batch's transaction (how many files a batch holds depends on the
    # commit interval, so only the first commit is a fixed point here)
    env = dict(os.environ, **{PAUSE_ENV: "commit@1", MARKER_ENV: str(marker)})
    cmd = [sys.executable, "-c", "from store.cli import main; main()", "ingest", *files,
           "--lib", str(lib_dir), "--jobs", "2"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 600
        while not marker.exists():
            assert proc.poll() is None, "the ingest ended before its first commit"
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert json.loads(marker.read_text())["point"] == "commit"
    finally:
        proc.kill()
        proc.wait()
    with Library.open(lib_dir) as lib:
        assert _check_consistent(lib) == 0     # the first batch was never committed
    res = CliRunner().invoke(main, ["ingest", *files, "--lib", str(lib_dir), "--json",
                                    "--jobs", "1"])
    assert res.exit_code == 0 and json.loads(res.stdout)["ingested"] == len(files)
    with Library.open(lib_dir) as lib:
        assert _check_consistent(lib) == len(files)


def test_ingest_shortcuts_give_the_all_frames_answers(all_bvh_files):
    """Ingest computes units, up axis, support foot and final hand positions from a
    frame subsample and the few joint chains they read (retarget.frame_nodes); on every
    BVH file here the answers equal the plain all-frames, all-joints computation."""
    from analysis import DEFAULT_PARAMS
    from retarget import final_effector_task_m, forward_kinematics, task_frame, with_units
    from store.formats import bvh
    from store.ingest import HAND_ROLES, IngestOptions, prepare_file, resolve_skip_frames

    options = IngestOptions(params=DEFAULT_PARAMS, param_set_id=1)
    checked = 0
    for path in all_bvh_files:
        status, prepared = prepare_file(path, options)
        assert status == "ok"
        motion = bvh.load(path)
        motion = motion.drop_frames(resolve_skip_frames(motion, "auto")[0])
        full, _ = with_units(motion)
        assert (prepared.motion.unit_m, prepared.motion.up_axis) == (full.unit_m, full.up_axis), path
        if full.unit_m is None:
            continue
        pose = forward_kinematics(full.skeleton, full.values)
        try:
            frame = task_frame(full, pose=pose)
        except Exception:  # noqa: BLE001 - no task frame: ingest stores no hands either
            assert prepared.effectors == (), path
            continue
        assert prepared.segment_map.get("support") == frame.support, path
        stored = {role: np.array(xyz) for role, _, *xyz in prepared.effectors}
        for role in HAND_ROLES:
            expected = final_effector_task_m(full, role, frame=frame, pose=pose)
            np.testing.assert_allclose(stored[role], expected, rtol=0, atol=1e-12, err_msg=str(path))
        checked += 1
    assert checked >= 23  # every CMU take at least


def test_chunks_cover_every_file_once_and_shrink(tmp_path, monkeypatch):
    """Worker tasks: the smallest file alone first, then every other file exactly once,
    largest first, in chunks that shrink with the bytes left and respect the caps."""
    import store.ingest._ingest as ingest_mod

    rng = np.random.default_rng(3)
    sizes = rng.integers(1_000, 400_000, 60)
    items = []
    for i, size in enumerate(sizes):
        f = tmp_path / f"m{i:02d}.bvh"
        f.write_bytes(b"x" * int(size))
        items.append((f, i))
    monkeypatch.setattr(ingest_mod, "MIN_CHUNK_BYTES", 100_000)
    monkeypatch.setattr(ingest_mod, "MAX_CHUNK_BYTES", 2_000_000)
    chunks = ingest_mod._chunks(items, 2, 8)
    assert chunks[0] == [items[int(np.argmin(sizes))]]
    flat = [it for c in chunks for it in c]
    assert sorted(i for _, i in flat) == list(range(60))
    order = [int(sizes[i]) for _, i in flat[1:]]
    assert order == sorted(order, reverse=True)  # largest first
    totals = [sum(int(sizes[i]) for _, i in c) for c in chunks[1:]]
    assert all(len(c) <= 8 for c in chunks)
    # a chunk closes at the first file that reaches its target, so it exceeds the cap by
    # at most one file
    assert all(t < 2_000_000 + 400_000 for t in totals)
    assert totals[0] > 2 * totals[-2]  # guided: later chunks are smaller


def test_hand_peaks_from_the_bounded_frames_are_the_all_frames_ones(all_bvh_files):
    """Ingest finds each hand's peak on the frames its bound cannot rule out; on every
    BVH file here the frame and the position equal the every-frame computation (and the
    bound did rule frames out, or the test would prove nothing)."""
    from retarget import find_effector, task_frame
    from store.formats import bvh
    from store.ingest import HAND_ROLES, resolve_skip_frames
    from store.ingest._prepare import _peak_candidates, hand_events, subsample_pose

    checked = pruned = 0
    for path in all_bvh_files:
        motion = bvh.load(path)
        motion = motion.drop_frames(resolve_skip_frames(motion, "auto")[0])
        try:
            joints = {role: find_effector(motion.skeleton, role) for role in HAND_ROLES}
            frame = task_frame(motion)
        except Exception:  # noqa: BLE001 - no hands or no task frame: ingest stores no peaks
            continue
        sub = subsample_pose(motion)
        fast = hand_events(motion, joints, frame, sub)
        assert fast == hand_events(motion, joints, frame), path
        cands = _peak_candidates(motion, list(joints.values()), sub)
        if cands is not None:
            pruned += len(cands) < motion.n_frames
        checked += 1
    assert checked >= 23 and pruned >= 23
