"""Running the application under uvicorn, with the host and token rules."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from analysis import MotionLibError

from ._access import LibraryAccess

#: Hosts that only this machine can reach: no token needed.
LOCAL_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})


def serve(library: str | Path, *, host: str = "127.0.0.1", port: int = 8000,
          token: str | None = None, say: Callable[[str], None] = print) -> None:
    """Serve the library until interrupted.

    Parameters
    ----------
    library : path
        Library directory.
    host, port : str, int
        Where to listen; a host other than the loopback needs ``token``.
    token : str, optional
        Secret every request must carry (required off the loopback).
    say : callable
        Where the start-up lines go (the URL, warnings).

    Raises
    ------
    MotionLibError
        A non-local host without a token.
    """
    import uvicorn

    from ._app import create_app

    if host not in LOCAL_HOSTS:
        if not token:
            raise MotionLibError(f"serving on {host} makes the library reachable from other "
                                 "machines: give --token SECRET (every request must carry it)")
        say(f"warning: listening on {host}: anyone who can reach this machine and has the "
            "token can read the library")
    access = LibraryAccess(library)
    for line in access.prepare():
        say(line)
    app = create_app(access.path, token=token)
    shown = f"[{host}]" if ":" in host else host
    say(f"serving {access.path} at http://{shown}:{port}/" + (f"?token={token}" if token else ""))
    uvicorn.run(app, host=host, port=port, log_level="warning", access_log=False)
