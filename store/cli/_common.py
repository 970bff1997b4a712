"""Shared CLI plumbing: the command group, error handling and output options."""

from __future__ import annotations

import csv
import io
import json
import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import click
import numpy as np

from analysis import MotionLibError


class _Group(click.Group):
    """A group whose commands turn library errors into one line and exit code 1."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except MotionLibError as e:
            raise click.ClickException(str(e)) from e


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="motionlib")
def main() -> None:
    """motionlib: a motion library with structure search and MoM retargeting.

    Example: motionlib demo
    """


def default_lib() -> str:
    return os.environ.get("MOTIONLIB_LIB") or "./library"


def body_map_option(f: Callable) -> Callable:
    """``--body-map FILE.json``: ``{landmark: joint}`` over the naming rules."""
    return click.option(
        "--body-map", "body_map", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
        help="JSON {landmark: joint} overriding or completing the joint-naming rules "
             "(see `motionlib skeleton`).",
    )(f)


def lib_option(f: Callable) -> Callable:
    """``--lib DIR`` (default: $MOTIONLIB_LIB, else ./library)."""
    return click.option(
        "--lib", "lib", type=click.Path(file_okay=False, path_type=Path),
        default=default_lib, show_default="$MOTIONLIB_LIB or ./library",
        help="Library directory.",
    )(f)


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def echo_json(value: Any) -> None:
    click.echo(json.dumps(_jsonable(value), indent=2, allow_nan=False))


def echo_csv(rows: Iterable[dict[str, Any]]) -> None:
    rows = list(rows)
    if not rows:
        return
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0].keys()), extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (json.dumps(_jsonable(v)) if isinstance(v, (dict, list)) else v)
                         for k, v in row.items()})
    click.echo(buf.getvalue(), nl=False)


def echo_table(rows: list[dict[str, Any]], columns: list[str] | None = None) -> None:
    """A plain aligned text table."""
    if not rows:
        click.echo("(no rows)")
        return
    columns = columns or list(rows[0].keys())
    cells = [[str(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    click.echo("  ".join(c.ljust(w) for c, w in zip(columns, widths)).rstrip())
    for row in cells:
        click.echo("  ".join(v.ljust(w) for v, w in zip(row, widths)).rstrip())


def output_options(f: Callable) -> Callable:
    """``--json`` / ``--csv`` flags; the command receives ``fmt`` in {"table","json","csv"}."""
    f = click.option("--csv", "fmt", flag_value="csv", help="Print CSV.")(f)
    f = click.option("--json", "fmt", flag_value="json", help="Print JSON.")(f)
    f = click.option("--table", "fmt", flag_value="table", default=True, hidden=True)(f)
    return f


def note(message: str) -> None:
    """A message for the user on stderr (keeps stdout clean for --json)."""
    click.echo(message, err=True)


def is_tty() -> bool:
    return sys.stderr.isatty()
