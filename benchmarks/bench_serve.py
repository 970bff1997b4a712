"""``motionlib serve`` under load: concurrent searches on a synthetic 10^6-motion library.

Usage: ``python benchmarks/bench_serve.py [--motions 1000000] [--dir D] [--reuse]
[--concurrency 50] [--requests 500]``

1. The library is the search benchmark's (``bench_search.build_library``: 10^6 motions x
   60 CMU channels, strings from the real CMU trials in ``../shared/data/cmu/bvh``,
   catalog rows only, no frames), stamped at the head schema revision so that
   ``motionlib serve`` opens it like any library.  ``--reuse --dir D`` times a library
   built before.
2. ``motionlib serve`` runs as its own process (start-up builds the search index and
   string-id matrix; timed).  ``--concurrency`` client threads then send ``--requests``
   ``GET /api/search`` requests, three queries rotated (a 2-term, a glob and a count
   query, as in bench_search), each thread one request at a time: 50 in flight.
   Reported: errors (any non-200), latency p50 / p95 / max, throughput.
3. The motions list's pages after ids 0, n/2 and n - 50 and before id n (keyset
   paging in id order) and a filtered page.
4. Frames: a second, small library holding one 10 s, 120 Hz, 96-channel motion (the
   first 1200 frames of the bundled sample 02_06); ``GET /api/motions/{id}/frames``
   and ``/track`` timed over 30 requests each, as a browser would load them.
5. Simulate (``--simulate-only`` runs this alone): the bundled sample library (the five
   samples, ingested by the CLI as a user would), ``POST /api/simulate`` for each
   sample's recorded final right hand moved 30 cm up, down, forward, backward, left
   and right (task frame) and for the demo's reach: 31 requests, each the whole answer
   a browser waits for (ranking, MoM on the first candidate it adapts, fallbacks
   included; a target no candidate reaches answers 422 after every candidate was
   tried).  With ``--base REV`` (default: ``bench_retarget_real.BASE``, the code before
   the issue 24 speed work; ``none``: skip) a second server runs that checkout
   (``git worktree``) on a copy of the library and the requests alternate between the
   two, so that the figures compare under the same load.

The load average (``os.getloadavg``) is printed before and after: the machine is shared.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.parse
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(0, str(REPO / "tests" / "store" / "web"))

from webserver import get, running_server

QUERIES = ('LeftUpLeg.Xrotation ~ "UD" and RightForeArm.Xrotation ~ "DU"',
           'any *ForeArm.Xrotation ~ "^SUSD"',
           'count(U in *Leg.Xrotation) > 4')


def _load() -> str:
    return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def big_library(root: Path, n: int, reuse: bool) -> None:
    """The search benchmark's synthetic library, stamped at the head revision."""
    import duckdb

    from store.library import _migrate

    if reuse and (root / "catalog.duckdb").exists():
        print(f"library: reusing {root}")
        return
    from bench_search import build_library

    if root.exists():
        shutil.rmtree(root)
    root.mkdir(parents=True)
    import numpy as np

    info = build_library(root, n, np.random.default_rng(20040923), 20_000)
    con = duckdb.connect(str(root / "catalog.duckdb"))
    con.execute("CREATE TABLE IF NOT EXISTS alembic_version (version_num VARCHAR(32) NOT NULL "
                "PRIMARY KEY)")
    con.execute("DELETE FROM alembic_version")
    con.execute("INSERT INTO alembic_version VALUES (?)", [_migrate.quick_head()])
    con.close()
    (root / "frames").mkdir(exist_ok=True)
    print(f"library: {info['motions']:,} motions x {info['channels']} channels, "
          f"{info['distinct_strings']:,} distinct strings, built in {info['build_s']:.0f} s")


def concurrent_searches(base: str, concurrency: int, requests: int) -> None:
    urls = [f"{base}/api/search?" + urllib.parse.urlencode({"q": q, "limit": 20}) for q in QUERIES]
    for u in urls:  # one warm-up each: the first search after start-up loads the metadata
        assert get(u)[0] == 200, get(u)

    def one(i: int) -> tuple[int, float]:
        t = time.perf_counter()
        status, _, _ = get(urls[i % len(urls)])
        return status, time.perf_counter() - t

    print(f"before: {_load()}")
    t0 = time.perf_counter()
    with ThreadPoolExecutor(concurrency) as pool:
        results = list(pool.map(one, range(requests)))
    wall = time.perf_counter() - t0
    lat = [r[1] * 1000 for r in results]
    errors = sum(1 for r in results if r[0] != 200)
    print(f"{requests} searches, {concurrency} concurrent: {errors} errors, p50 "
          f"{statistics.median(lat):.0f} ms, p95 {_pct(lat, 0.95):.0f} ms, max {max(lat):.0f} ms, "
          f"{requests / wall:.1f} requests/s")
    print(f"after: {_load()}")


def paging(base: str, n: int) -> None:
    for key in (f"after={0}", f"after={n // 2}", f"after={max(0, n - 50)}", f"before={n}"):
        times = []
        for _ in range(5):
            t = time.perf_counter()
            status, _, body = get(f"{base}/api/motions?limit=50&{key}")
            times.append((time.perf_counter() - t) * 1000)
            assert status == 200, body[:200]
        print(f"motions page {key}: median {statistics.median(times):.0f} ms")
    where = urllib.parse.urlencode({"where": 'category = "walk"', "limit": 50})
    t = time.perf_counter()
    status, _, _ = get(f"{base}/api/motions?{where}")
    print(f"filtered page (category = \"walk\"): {(time.perf_counter() - t) * 1000:.0f} ms "
          f"(status {status})")


def frames(tmp: Path, repeat: int = 30) -> None:
    from store import Library

    lib_dir = tmp / "frames-lib"
    with Library.open(lib_dir, create=True) as lib:
        from store.formats import load

        full = load(REPO / "store" / "data" / "samples" / "02_06.bvh")
        m = full.with_values(full.values[1:1201], times=full.times[1:1201] - full.times[1],
                             name="ten_seconds")
        mid = lib.add_motion(m)
        shape = (m.n_frames, m.n_channels, m.fps)
    print(f"frames: one motion of {shape[0]} frames x {shape[1]} channels at {shape[2]:g} Hz "
          f"({(shape[0] - 1) / shape[2]:.1f} s)")
    with running_server(lib_dir) as base:
        for what in ("frames", "track"):
            get(f"{base}/api/motions/{mid}/{what}")  # warm-up (first FK compiles/loads kernels)
            times, size = [], 0
            for _ in range(repeat):
                t = time.perf_counter()
                status, _, body = get(f"{base}/api/motions/{mid}/{what}")
                times.append((time.perf_counter() - t) * 1000)
                size = len(body)
                assert status == 200
            print(f"GET /api/motions/{{id}}/{what}: {size / 1e3:.0f} kB, median "
                  f"{statistics.median(times):.0f} ms, p95 {_pct(times, 0.95):.0f} ms ({_load()})")


SIM_DIRS = {"up": (0, 0, 1), "down": (0, 0, -1), "forward": (1, 0, 0), "backward": (-1, 0, 0),
            "left": (0, 1, 0), "right": (0, -1, 0)}


def _sample_targets(lib_dir: Path) -> list[tuple[str, list[float]]]:
    """Each sample's final right hand (task frame, as stored) moved 30 cm six ways, and
    the demo's reach."""
    import duckdb
    import numpy as np

    from store._demo import DEMO_OFFSET_M, DEMO_SOURCE

    con = duckdb.connect(str(lib_dir / "catalog.duckdb"), read_only=True)
    rows = con.execute("SELECT m.name, e.x_m, e.y_m, e.z_m FROM effectors e JOIN motions m ON m.id = e.motion_id "
                       "WHERE e.effector = 'right_hand' ORDER BY m.name").fetchall()
    con.close()
    out = []
    for name, *xyz in rows:
        for label, d in SIM_DIRS.items():
            out.append((f"{name} {label}", (np.asarray(xyz) + 0.3 * np.asarray(d, float)).tolist()))
        if name == DEMO_SOURCE:
            out.append((f"{name} demo", (np.asarray(xyz) + np.asarray(DEMO_OFFSET_M)).tolist()))
    return out


#: Seconds a simulate request may take (the old code's refusals, every candidate tried
#: twice, take minutes under load); a request still unanswered counts as this long.
SIMULATE_TIMEOUT_S = 900


def _post_simulate(url: str, target: list[float]) -> tuple[int, dict]:
    """``POST /api/simulate``: (status, JSON answer); an HTTP error is an answer, a
    timeout is status 0."""
    import json
    import urllib.error
    import urllib.request

    req = urllib.request.Request(url, data=json.dumps({"target": target}).encode(),
                                 headers={"content-type": "application/json"}, method="POST")
    try:
        with urllib.request.urlopen(req, timeout=SIMULATE_TIMEOUT_S) as res:
            return res.status, json.loads(res.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"{}")
    except TimeoutError:
        return 0, {}


def simulate_latency(tmp: Path, base: str) -> None:
    """``POST /api/simulate`` on the bundled sample library, old and new code alternated."""
    import json

    from bench_retarget_real import BASE
    from webserver import build_sample_library

    lib_dir = build_sample_library(tmp / "samples")
    targets = _sample_targets(lib_dir)
    roots = {"new": REPO}
    rev = BASE if base == "default" else base
    if rev != "none":
        old = tmp / "old-checkout"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(old), rev], check=True,
                       capture_output=True)
        roots = {"old": old, "new": REPO}
    libs = {}
    for side in roots:
        libs[side] = tmp / f"library-{side}"
        shutil.copytree(lib_dir, libs[side])
    print(f"simulate: the bundled sample library ({len(targets)} targets: each sample's final right hand "
          f"+ 30 cm six ways, and the demo's reach); {_load()}")
    saved = os.environ.get("PYTHONPATH")
    try:
        with contextlib.ExitStack() as stack:
            bases = {}
            for side, root in roots.items():
                os.environ["PYTHONPATH"] = str(root)
                bases[side] = stack.enter_context(running_server(libs[side], start_timeout=300))
            for side, b in bases.items():  # warm-up: kernels loaded, the effector index built
                _post_simulate(f"{b}/api/simulate", targets[0][1])
            times: dict[str, list[float]] = {side: [] for side in bases}
            statuses: dict[str, dict[int, int]] = {side: {} for side in bases}
            same = 0
            for i, (label, target) in enumerate(targets):
                order = list(bases) if i % 2 == 0 else list(bases)[::-1]
                answers = {}
                for side in order:
                    t = time.perf_counter()
                    status, doc = _post_simulate(f"{bases[side]}/api/simulate", target)
                    times[side].append(time.perf_counter() - t)
                    statuses[side][status] = statuses[side].get(status, 0) + 1
                    print(f"  {label:24s} {side}: {status} in {times[side][-1]:.2f} s", flush=True)
                    rep = doc.get("verification") or {}
                    answers[side] = (status, json.dumps([doc.get("chosen"), rep.get("mode"), rep.get("hand_error_m"),
                                                         rep.get("final_effector_world"), doc.get("error")],
                                                        sort_keys=True, default=str))
                same += len({a for a in answers.values()}) == 1
        for side, ts in times.items():
            print(f"POST /api/simulate, {side} code: p50 {statistics.median(ts):.2f} s, p95 "
                  f"{_pct(ts, 0.95):.2f} s, max {max(ts):.2f} s over {len(ts)} requests "
                  f"(statuses {dict(sorted(statuses[side].items()))}) "
                  f"[under 1 s: {sum(t < 1.0 for t in ts)} of {len(ts)}]")
        if len(times) == 2:
            ratio = statistics.median(n / o for n, o in zip(times["new"], times["old"]))
            print(f"new/old per request (median): {ratio:.2f}x; same answer (status, chosen sample, mode, hand "
                  f"error and position): {same} of "
                  f"{len(targets)}")
        print(f"simulate done: {_load()}")
    finally:
        if saved is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = saved
        if rev != "none":
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tmp / "old-checkout")],
                           check=False, capture_output=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motions", type=int, default=1_000_000)
    ap.add_argument("--dir", type=Path, default=None, help="library directory (default: temp)")
    ap.add_argument("--reuse", action="store_true", help="reuse the library in --dir")
    ap.add_argument("--concurrency", type=int, default=50)
    ap.add_argument("--requests", type=int, default=500)
    ap.add_argument("--skip-big", action="store_true", help="only the frames and simulate timings")
    ap.add_argument("--simulate-only", action="store_true", help="only POST /api/simulate on the samples")
    ap.add_argument("--base", default="default",
                    help="git revision of the old code the simulate timing alternates with ('none': skip)")
    args = ap.parse_args()
    os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(tempfile.gettempdir()) / "numba-bench"))
    tmp = Path(tempfile.mkdtemp(prefix="bench_serve_"))
    try:
        simulate_latency(tmp, args.base)
        if args.simulate_only:
            return
        frames(tmp)
        if args.skip_big:
            return
        root = args.dir or tmp / "big"
        big_library(root, args.motions, args.reuse)
        t = time.perf_counter()
        with running_server(root, start_timeout=900) as base:
            get(f"{base}/api/library")
            print(f"server up (search index and matrix built at start-up) in "
                  f"{time.perf_counter() - t:.1f} s")
            concurrent_searches(base, args.concurrency, args.requests)
            paging(base, args.motions)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
