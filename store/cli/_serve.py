"""``motionlib serve``: the web interface (:mod:`store.web`)."""

from __future__ import annotations

from pathlib import Path

import click

from ._common import lib_option, main, note


@main.command("serve")
@lib_option
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Interface to listen on; anything but the loopback needs --token.")
@click.option("--port", type=click.IntRange(0, 65535), default=8000, show_default=True)
@click.option("--token", default=None, envvar="MOTIONLIB_TOKEN",
              help="Secret every request must carry (?token= or Authorization: Bearer).")
def serve_cmd(lib: Path, host: str, port: int, token: str | None) -> None:
    """Browse, search, watch and simulate motions in a web browser.

    Prints the URL; stop with Ctrl-C.  The server holds the library open only while it
    answers a request, so `motionlib ingest` works beside it.  See docs/web.md.

    Example: motionlib serve --lib ./library --port 8000
    """
    try:
        from ..web import serve
    except ModuleNotFoundError as e:
        raise click.ClickException(f"serve needs the web extra: pip install 'motionlib[serve]' "
                                   f"({e.name} is missing)") from e
    serve(lib, host=host, port=port, token=token, say=lambda s: note(s) if s.startswith(
        "warning") else click.echo(s))
