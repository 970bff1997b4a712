"""Shared CLI plumbing: the command group, error handling and output options."""

from __future__ import annotations

import csv
import io
import os
import re
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import click

from analysis import MotionLibError

#: Library operations a message may point the user to, and the command that does the same.
_COMMANDS = {
    "`Library.check()`": "check",
    "`store.integrity.check()`": "check",
    "`Library.repair()`": "repair",
    "`Library.open(path, migrate=True)`": "db upgrade",
    "`Library.list_motions()`": "ls",
}


def cli_message(error: MotionLibError, command: click.Command, lib: Any = None) -> str:
    """The error's message in the CLI's words.

    Each parameter it names (``error.params``) is written as the command's option
    (``stature`` -> ``--stature``, ``skip_frames`` -> ``--skip-frames``), and each library
    operation it points to as the command (``Library.check()`` -> ``motionlib check --lib
    DIR``, with the error's library, else the command's ``--lib``)."""
    text = str(error)
    for name in getattr(error, "params", ()):
        opts = [o for p in command.params if p.name == name and isinstance(p, click.Option)
                for o in p.opts if o.startswith("--")]
        if opts:
            # not inside a word, a flag or brackets (the ``motionlib[cluster]`` extra)
            text = re.sub(rf"(?<![\w\[-]){re.escape(name)}(?![\w\]-])", max(opts, key=len), text)
    where = getattr(error, "library", None) or lib
    for said, cmd in _COMMANDS.items():
        text = text.replace(said, f"`motionlib {cmd}{f' --lib {where}' if where else ''}`")
    return text.replace("`run_demo()`", "`motionlib demo`")


class _Command(click.Command):
    """A command that turns library errors into one line and exit code 1."""

    def invoke(self, ctx: click.Context) -> Any:
        import duckdb

        try:
            return super().invoke(ctx)
        except MotionLibError as e:
            raise click.ClickException(cli_message(e, self, ctx.params.get("lib"))) from e
        except duckdb.Error as e:
            # DuckDB verifies a checksum per storage block when it reads it: a damaged
            # catalog file can surface in any query, long after the library opened
            text = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            if "corrupt" not in text.lower() and "checksum" not in text.lower():
                raise
            raise click.ClickException(
                f"the library catalog is damaged ({text}); run `motionlib check` for a full "
                "report; the catalog must be restored from a backup") from e


class _Group(click.Group):
    """A group whose commands (and sub-groups) are :class:`_Command` s."""

    command_class = _Command
    group_class = type

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except MotionLibError as e:  # raised by the group itself, not by a command
            raise click.ClickException(str(e)) from e


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="motionlib")
def main() -> None:
    """motionlib: a motion library with structure search and MoM retargeting.

    Example: motionlib demo
    """


def default_lib() -> str:
    return os.environ.get("MOTIONLIB_LIB") or "./library"


def at_option(f: Callable) -> Callable:
    """``--at final|peak|frame:N|time:S``: when the effector must be on the target."""
    return click.option(
        "--at", "at", default="final", show_default=True, metavar="final|peak|frame:N|time:S",
        help="When the hand must be on the target: the last frame (the paper), the peak of a "
             "reach that comes back (the frame the hand is farthest from where it started), "
             "a frame or a time (s) of the sample (docs/simulate.md).",
    )(f)


def body_map_option(f: Callable) -> Callable:
    """``--body-map FILE.json``: ``{landmark: joint}`` over the naming rules."""
    return click.option(
        "--body-map", "body_map", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
        help="JSON {landmark: joint} overriding or completing the joint-naming rules "
             "(see `motionlib skeleton`).",
    )(f)


def body_options(f: Callable) -> Callable:
    """The new-body options: ``--body``, ``--stature``, ``--sex``, ``--skeleton``, ``--lengths``."""
    f = click.option("--lengths", type=click.Choice(["ratio", "drillis"]), default="ratio", show_default=True,
                     help="Link lengths from the stature: the sample's scaled by the stature ratio, or "
                          "Drillis & Contini's fractions of stature.")(f)
    f = click.option("--skeleton", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
                     metavar="FILE", help="Simulate for this skeleton (BVH/ASF whose joints match the "
                                          "sample's; only its offsets are used).")(f)
    f = click.option("--sex", type=click.Choice(["f", "m", "female", "male"]), default=None,
                     help="Sex of --stature (its percentile and the extrapolation warning).")(f)
    f = click.option("--stature", type=float, default=None, metavar="M",
                     help="Simulate for a body of this stature (m); also normalises retrieval distances.")(f)
    f = click.option("--body", "body", default=None, metavar="'female|male pNN'",
                     help="Simulate for a stature percentile of one sex (ANSUR II), e.g. 'female p5'.")(f)
    return f


def lib_option(f: Callable) -> Callable:
    """``--lib DIR`` (default: $MOTIONLIB_LIB, else ./library)."""
    return click.option(
        "--lib", "lib", type=click.Path(file_okay=False, path_type=Path),
        default=default_lib, show_default="$MOTIONLIB_LIB or ./library",
        help="Library directory.",
    )(f)


def echo_json(value: Any) -> None:
    """``value`` as indented JSON (the library's one encoder: numpy to Python, NaN to null)."""
    from ..library import to_json

    click.echo(to_json(value, indent=2))


def echo_csv(rows: Iterable[dict[str, Any]]) -> None:
    from ..library import to_json

    rows = list(rows)
    if not rows:
        return
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0].keys()), extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (to_json(v) if isinstance(v, (dict, list)) else v)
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


def open_library(lib: Path, *, read_only: bool = False, write_if_possible: bool = False) -> Any:
    """The library at ``lib`` as a :class:`store.Library`, telling the user what opening did.

    ``write_if_possible`` opens it for writing when the directory is writable, else
    read-only (``simulate`` stores its result only where it may).
    """
    from analysis import NotFound

    from .._api import Library
    from ..library import CATALOG

    path = Path(lib).expanduser().resolve()
    if not (path / CATALOG).exists():
        raise NotFound(f"no library at {path}; create one with `motionlib init --lib {path}`")
    if write_if_possible:
        read_only = not os.access(lib, os.W_OK)
    library = Library.open(lib, read_only=read_only)
    if library.migrated:
        note(f"applied migrations {', '.join(library.migrated)} to {library.path}")
    if library.removed_orphans:
        note(f"removed {len(library.removed_orphans)} frames file(s) left by an interrupted run")
    if library.backfilled:
        note(f"recorded the frames digests of {library.backfilled} motion(s) stored before "
             "digests existed (docs/integrity.md)")
    return library


def require_library(ref: str, lib: Path) -> None:
    """Raise :class:`NotFound` when ``ref`` (not a file) has no library at ``lib`` to be looked up in."""
    from analysis import NotFound

    from ..library import CATALOG

    if not (Path(lib) / CATALOG).exists():
        raise NotFound(f"{ref}: no such file, and no library at {lib} to look it up in "
                       "(give a motion file, or a library with that ID)")


def emit(fmt: str, doc: Any, rows: list[dict[str, Any]]) -> bool:
    """Print ``doc`` as JSON or ``rows`` as CSV when ``fmt`` asks; False for the text table."""
    if fmt == "json":
        echo_json(doc)
    elif fmt == "csv":
        echo_csv(rows)
    else:
        return False
    return True


def note(message: str) -> None:
    """A message for the user on stderr (keeps stdout clean for --json)."""
    click.echo(message, err=True)


def is_tty() -> bool:
    return sys.stderr.isatty()
