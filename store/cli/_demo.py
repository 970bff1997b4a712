"""``motionlib demo``: the main job on the bundled sample motions."""

from __future__ import annotations

from pathlib import Path

import click

from ._common import echo_json, main


@main.command("demo")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("motionlib-demo"),
              show_default=True, help="Folder for the library, report and figures (rebuilt each run).")
@click.option("--jobs", type=click.IntRange(min=1), default=None, help="Worker processes for ingest.")
@click.option("--json", "as_json", is_flag=True, help="Print the steps as JSON.")
def demo_cmd(out: Path, jobs: int | None, as_json: bool) -> None:
    """Build a library from the bundled CMU samples, search it, simulate a reach, report.

    Example: motionlib demo --out /tmp/demo
    """
    from .._demo import run_demo

    res = run_demo(out, jobs=jobs, say=(lambda s: None) if as_json else click.echo)
    if as_json:
        echo_json(res.as_dict())
        return
    click.echo(f"done in {res.seconds:.1f} s. Everything is in {res.out}:")
    click.echo(f"  library (DuckDB + Parquet): {res.library}")
    for what, path in res.files.items():
        click.echo(f"  {what}: {path}")
    click.echo(f"Try: motionlib search --lib {res.library} 'all *UpLeg.Xrotation ~ \"^D\"'")
