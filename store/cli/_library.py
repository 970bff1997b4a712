"""Library commands: ``init``, ``db upgrade|downgrade|current``, ``ingest``, ``analyze``,
``ls``, ``show``, ``export``.

Every command takes ``--lib``; every command but ``init`` applies pending migrations
itself when it opens the library.
"""

from __future__ import annotations

import atexit
import gc
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import click

from ._common import (
    body_map_option,
    echo_json,
    echo_table,
    emit,
    is_tty,
    lib_option,
    main,
    note,
    open_library,
    output_options,
)


def cluster_option(f):
    return click.option(
        "--cluster", default=None, metavar="tcp://HOST:PORT|local:N",
        help="Run the per-file work on a Dask cluster: a running scheduler's address, or "
             "local:N for N local worker processes (needs motionlib[cluster]); this "
             "process stays the catalog writer. See docs/cluster.md.")(f)


class _Progress:
    """tqdm bar on a terminal (files/s, MB/s); silent otherwise."""

    def __init__(self, total: int, unit: str) -> None:
        self.bar = None
        self.start = time.perf_counter()
        if is_tty() and total > 1:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit=unit, file=sys.stderr, leave=False,
                            unit_scale=False, smoothing=0.1)

    def __call__(self, done: int, nbytes: int | None = None) -> None:
        if self.bar is None:
            return
        self.bar.n = done
        if nbytes is not None:
            rate = nbytes / 1e6 / max(time.perf_counter() - self.start, 1e-9)
            self.bar.set_postfix_str(f"{rate:.1f} MB/s", refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@main.command("init")
@lib_option
@click.option("--frames", default=None, metavar="DIR|s3://BUCKET/PREFIX",
              help="Keep the frames files there instead of in LIB/frames (a shared "
                   "filesystem or S3; endpoint and credentials from the AWS_* variables).")
def init_cmd(lib: Path, frames: str | None) -> None:
    """Create a library (a folder with catalog.duckdb and frames/).

    Example: motionlib init --lib ./library --frames s3://motions/lab
    """
    from .._api import Library
    from ..library import CATALOG

    existed = (lib / CATALOG).exists()
    with Library.open(lib, create=True, frames=frames) as library:
        pid, params = library.current_param_set()
        rev = library.revision()
        where = library.frames_store.uri
    click.echo(f"{'library already exists' if existed else 'created library'} {library.path} "
               f"(schema {rev}, parameter set {pid}: eps_slope={params.eps_slope:g} "
               f"eps_time={params.eps_time:g} eps_dx={params.eps_dx:g}; frames in {where})")


@main.group("db")
def db_group() -> None:
    """Schema migrations of a library's catalog.

    Example: motionlib db upgrade --lib ./library
    """


@db_group.command("upgrade")
@lib_option
@click.argument("revision", default="head")
def db_upgrade(lib: Path, revision: str) -> None:
    """Apply migrations up to REVISION (default: head).

    Example: motionlib db upgrade --lib ./library
    """
    from ..library import _migrate

    with _open_unmigrated(lib) as library:
        applied = _migrate.upgrade(library.engine, revision)
        rev = library.revision()
        if rev == _migrate.head():
            library._ensure_param_set()
    click.echo(f"applied {', '.join(applied)}; now at {rev}" if applied else f"already at {rev}")


@db_group.command("downgrade")
@lib_option
@click.argument("revision")
def db_downgrade(lib: Path, revision: str) -> None:
    """Revert migrations down to REVISION ('base' = empty schema).

    Example: motionlib db downgrade 0001 --lib ./library
    """
    from ..library import _migrate

    with _open_unmigrated(lib) as library:
        reverted = _migrate.downgrade(library.engine, revision)
        rev = library.revision()
    click.echo(f"reverted {', '.join(reverted)}; now at {rev or 'base'}" if reverted
               else f"nothing to revert; at {rev or 'base'}")


def _open_unmigrated(lib: Path):
    """The library as it is, without applying migrations (for ``db`` commands)."""
    from analysis import NotFound

    from .._api import Library
    from ..library import CATALOG
    from ..library._catalog import _connect

    path = lib.expanduser().resolve()
    if not (path / CATALOG).exists():
        raise NotFound(f"no library at {path}; create one with `motionlib init --lib {path}`")
    return Library(path, _connect(path / CATALOG, False), False)


@db_group.command("current")
@lib_option
def db_current(lib: Path) -> None:
    """Print the catalog's schema revision and what is pending.

    Example: motionlib db current --lib ./library
    """
    from ..library import _migrate

    path = lib.expanduser().resolve()
    with _open_unmigrated(lib) as library:
        rev = library.revision()
        todo = _migrate.pending(library.engine)
    click.echo(f"{rev or 'base'} (head {_migrate.head()}"
               + (f"; pending {', '.join(todo)}: run `motionlib db upgrade --lib {path}`)" if todo
                  else ", up to date)"))


@contextmanager
def _collection_paused() -> Iterator[None]:
    """The cyclic collector paused while the command starts: imports and opening the
    library make objects that live until exit, which every collection walked again (the
    ingest pauses it itself until its workers are forked: store.ingest._ingest._results)."""
    collecting = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if collecting:
            gc.enable()


@main.command("ingest")
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@lib_option
@click.option("--metadata", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="CSV keyed by file stem (e.g. CMU's trials.csv): subject, description, true fps.")
@click.option("--jobs", "-j", type=click.IntRange(min=1), default=None,
              help="Worker processes (default: all cores).")
@click.option("--units", type=click.Choice(["m", "cm", "mm", "in", "cmu"]), default=None,
              help="File length unit (default: guessed per skeleton).")
@click.option("--up", type=click.Choice(["x", "y", "z"], case_sensitive=False), default=None,
              help="Up axis (default: guessed).")
@cluster_option
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@body_map_option
def ingest_cmd(paths: tuple[Path, ...], lib: Path, metadata: Path | None, jobs: int | None,
               units: str | None, up: str | None, cluster: str | None, as_json: bool,
               body_map: Path | None) -> None:
    """Add motion files (folders are walked recursively) to the library.

    Files already present (same content) are skipped; a changed file at the same path
    becomes a new version.  Exit code 1 when some file failed.

    Example: motionlib ingest ../shared/data/cmu/bvh --metadata ../shared/data/cmu/trials.csv
    """
    from ..ingest import collect_paths

    # At exit, what the process holds needs no last full collection before the interpreter
    # frees it (a collection walks ~130,000 objects here: 25-60 ms).
    atexit.unregister(gc.freeze)  # (once, however often a test process invokes this)
    atexit.register(gc.freeze)
    with _collection_paused():
        library = open_library(lib)
    with library:
        with _collection_paused():
            files, _ = collect_paths(paths, exclude=[metadata] if metadata else [])
        progress = _Progress(len(files), "file")
        try:
            result = library.ingest(paths, metadata=metadata, jobs=jobs, units=units,
                                    up=up.upper() if up else None, body_map=body_map,
                                    on_progress=progress, cluster=cluster)
        finally:
            progress.close()
        motions = library.refs(result.motions)
        skipped_motions = library.refs(result.skipped_motions)
    for n in result.notes:
        note(n)
    mb = result.bytes / 1e6
    secs = max(result.seconds, 1e-9)
    summary = (f"ingested {result.ingested}, skipped {result.skipped} already present, failed "
               f"{len(result.failed)} in {result.seconds:.1f} s ({mb / secs:.1f} MB/s, "
               f"{(result.ingested + result.skipped + len(result.failed)) / secs:.1f} files/s)")
    if as_json:
        echo_json({"ingested": result.ingested, "skipped": result.skipped, "failed": result.failed,
                   "motions": motions, "skipped_motions": skipped_motions,
                   "notes": result.notes,
                   "seconds": result.seconds, "bytes": result.bytes})
    else:
        for f in result.failed:
            note(f"failed: {f['error'] if f['error'].startswith(f['path']) else f['path'] + ': ' + f['error']}")
        click.echo(summary)
    if result.failed:
        sys.exit(1)


@main.command("analyze")
@lib_option
@click.option("--eps-slope", type=float, default=None, help="Near-flat slope threshold, deg/s.")
@click.option("--eps-time", type=float, default=None, help="Minimum segment duration, s.")
@click.option("--eps-dx", type=float, default=None, help="Minimum U/D displacement, deg.")
@click.option("--eps-dx-position-m", type=float, default=None,
              help="Minimum U/D displacement of translation channels, m (default 0.01).")
@click.option("--jobs", "-j", type=click.IntRange(min=1), default=None,
              help="Worker processes (default: all cores).")
@cluster_option
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def analyze_cmd(lib: Path, eps_slope: float | None, eps_time: float | None, eps_dx: float | None,
                eps_dx_position_m: float | None, jobs: int | None, cluster: str | None,
                as_json: bool) -> None:
    """Re-analyse every stored motion from its stored frames into a new parameter set.

    Thresholds not given are taken from the current set; the new set becomes current.

    Example: motionlib analyze --eps-time 0.2
    """
    with open_library(lib) as library:
        progress = _Progress(library.counts()["motions"], "motion")
        try:
            report = library.analyze(eps_slope=eps_slope, eps_time=eps_time, eps_dx=eps_dx,
                                     eps_dx_position_m=eps_dx_position_m, jobs=jobs,
                                     on_progress=progress, cluster=cluster)
        finally:
            progress.close()
    if as_json:
        echo_json(report)
    else:
        p = report["params"]
        click.echo(f"parameter set {report['param_set']} (eps_slope={p['eps_slope']:g} "
                   f"eps_time={p['eps_time']:g} eps_dx={p['eps_dx']:g}): analysed "
                   f"{report['analysed']} motions in {report['seconds']:.1f} s"
                   + (" (resumed)" if report["resumed"] else "")
                   + ("; it is now the current set" if not report["damaged"] else
                      f"; {len(report['damaged'])} damaged motion(s) left out, the set stays "
                      "incomplete (run `motionlib repair`, then this command again)"))
    for d in report["damaged"]:
        note(d["error"])
    if report["damaged"]:
        sys.exit(1)


_LS_COLUMNS = ["id", "motion", "fps", "n_frames", "duration_s", "n_channels",
               "category", "description", "source_path"]


@main.command("ls")
@lib_option
@click.option("--where", default=None, help="Structure query (see `motionlib search --help`).")
@click.option("--params", "param_set", type=int, default=None,
              help="Parameter set for --where (default: the newest).")
@click.option("--all", "include_superseded", is_flag=True, help="Include superseded versions.")
@output_options
def ls_cmd(lib: Path, where: str | None, param_set: int | None, include_superseded: bool,
           fmt: str) -> None:
    """List the motions of the library.

    Example: motionlib ls --json
    """
    with open_library(lib, read_only=True) as library:
        rows = library.list_motions(include_superseded=include_superseded, where=where,
                                    param_set=param_set)
        labels = library.display_ids([r["id"] for r in rows])
        damaged = library.damaged()
    if damaged:
        names = ", ".join(f"{d['name']} (id {d['id']})" for d in damaged[:5])
        note(f"{len(damaged)} damaged motion(s) not listed: {names}"
             + (", ..." if len(damaged) > 5 else "")
             + f"; see `motionlib check --lib {lib}`")
    for r in rows:
        r["ingested_at"] = str(r["ingested_at"])
        r["duration_s"] = round(float(r["duration_s"]), 4)
    if not emit(fmt, rows, rows):
        echo_table([{**{k: ("" if v is None else v) for k, v in r.items()}, "motion": label,
                     "duration_s": f"{r['duration_s']:.2f}", "fps": f"{r['fps']:g}"}
                    for r, label in zip(rows, labels)], _LS_COLUMNS)


@main.command("show")
@click.argument("ref")
@lib_option
@click.option("--params", "param_set", type=int, default=None,
              help="Parameter set (default: the newest).")
@click.option("--json", "as_json", is_flag=True, help="Print the full document as JSON.")
def show_cmd(ref: str, lib: Path, param_set: int | None, as_json: bool) -> None:
    """Show a motion's metadata and each channel's SMSR string.

    REF is the motion's id (all digits), name (e.g. 02_06), name@version, or
    name:NAME for a name that is all digits.

    Example: motionlib show 02_06 --json
    """
    with open_library(lib, read_only=True) as library:
        doc = library.show(ref, param_set)
    if as_json:
        echo_json(doc)
        return
    click.echo(f"{doc['name']} (id {doc['id']}): {doc['file']}")
    if doc.get("damaged"):
        click.echo(f"  DAMAGED: {doc['damaged']} (kept in the library, left out of query "
                   "results; its frames cannot be read)")
    click.echo(f"  {doc['n_frames']} frames at {doc['fps']:g} fps, {doc['duration_s']:.2f} s, "
               f"first frame {doc['first_frame']}, {len(doc['channels'])} channels")
    for key in ("subject", "trial", "category", "description"):
        if doc.get(key):
            click.echo(f"  {key}: {doc[key]}")
    for role, e in doc["effectors"].items():
        x, y, z = e["position_task_m"]
        click.echo(f"  {role} ({e['joint']}) final position: ({x:.3f}, {y:.3f}, {z:.3f}) m")
        if e.get("peak"):
            pk = e["peak"]
            x, y, z = pk["position_task_m"]
            click.echo(f"  {role} peak: frame {pk['frame']} ({pk['time_s']:.3f} s), "
                       f"({x:.3f}, {y:.3f}, {z:.3f}) m")
    for n in doc["notes"]:
        click.echo(f"  note: {n}")
    if doc.get("angles"):
        a = doc["angles"]
        click.echo(f"  angles: SMSR on {a['smsr']}; MoM on {a['mom']}"
                   + (f" ({len(a['converted_joints'])} joints; reference: {a['reference']})"
                      if a["converted_joints"] else ""))
    p = doc["params"]
    click.echo(f"  parameter set {doc['param_set']}: eps_slope={p['eps_slope']:g} "
               f"eps_time={p['eps_time']:g} eps_dx={p['eps_dx']:g}")
    echo_table([{"channel": c["name"] + (" (rel)" if c["representation"] == "reference-relative" else ""),
                 "segments": len(c["string"]), "string": c["string"]} for c in doc["channels"]])


@main.command("skeleton")
@click.argument("ref")
@lib_option
@click.option("--json", "as_json", is_flag=True, help="Print the document as JSON.")
def skeleton_cmd(ref: str, lib: Path, as_json: bool) -> None:
    """Show the body landmarks of a motion's skeleton and how each was found.

    The mapping in force is the naming rules' answer, completed or overridden by the
    body map stored at ingest (``ingest --body-map``).

    Example: motionlib skeleton 02_06 --json
    """
    with open_library(lib, read_only=True) as library:
        doc = library.skeleton(ref)
    if as_json:
        echo_json(doc)
        return
    click.echo(f"{doc['name']} (id {doc['id']}): skeleton {doc['skeleton_id']}, root {doc['root']}, "
               f"{doc['n_joints']} joints" + (", with a stored body map" if doc["body_map"] else ""))
    echo_table([{"landmark": k, "joint": v["joint"], "how": v["how"]} for k, v in doc["landmarks"].items()])
    for k, cands in doc["missing"].items():
        click.echo(f"  not found: {k} (candidates: {', '.join(cands) or 'none'})")
    for w in doc["warnings"]:
        click.echo(f"  warning: {w}")
    a = doc["angles"]
    click.echo(f"  angles: SMSR on {a['smsr']}; MoM on {a['mom']}"
               + (f" ({', '.join(a['converted_joints'])}; reference: {a['reference']})"
                  if a["converted_joints"] else ""))
    for role, e in doc.get("effectors", {}).items():
        if e.get("peak"):
            click.echo(f"  {role} ({e['joint']}) peak: frame {e['peak']['frame']} "
                       f"({e['peak']['time_s']:.3f} s)")


@main.command("export")
@click.argument("ref")
@lib_option
@click.option("-o", "--output", "out", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output file: .bvh, .parquet or .csv.")
def export_cmd(ref: str, lib: Path, out: Path) -> None:
    """Write a stored motion to a file.

    Example: motionlib export 02_06 -o 02_06.bvh
    """
    with open_library(lib, read_only=True) as library:
        mid = library.resolve(ref)
        path = library.export(mid, out)
        info = library.motion_info(mid)
    click.echo(f"wrote {info['name']} (id {info['id']}, {info['n_frames']} frames) to {path}")
