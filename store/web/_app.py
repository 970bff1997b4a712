"""The Starlette application: pages, API routes, errors, token and body-size checks."""

from __future__ import annotations

import re
import secrets
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from analysis import LibraryLocked, MotionLibError, NotFound, QueryError, RetargetError

from . import _api
from ._access import LibraryAccess, Limits
from ._openapi import openapi_schema

STATIC = Path(__file__).resolve().parent / "static"
TOKEN_COOKIE = "motionlib_token"


# ---------------------------------------------------------------- errors

def _error(request: Request, exc: Exception) -> Response:
    """Library errors as ``{"error": message}``; a query error adds the caret's column."""
    text = str(exc)
    if isinstance(exc, QueryError):
        col = re.match(r"column (\d+):", text)
        return JSONResponse({"error": text, "column": int(col.group(1)) if col else None},
                            status_code=400)
    if isinstance(exc, LibraryLocked):
        return JSONResponse({"error": f"library in use: {text}"}, status_code=423)
    if isinstance(exc, NotFound):
        return JSONResponse({"error": text.strip("'\"")}, status_code=404)
    if isinstance(exc, RetargetError):
        return JSONResponse({"error": text}, status_code=422)
    return JSONResponse({"error": text}, status_code=400)


def _http_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, HTTPException)
    return JSONResponse({"error": exc.detail}, status_code=exc.status_code)


# ---------------------------------------------------------------- middleware

class Guard:
    """Token check (when the server has one) and a cap on request bodies.

    The token may come as ``Authorization: Bearer T``, as ``?token=T`` (the URL the
    server prints; a page opened with it sets a same-site cookie so that its own API
    calls carry it) or as that cookie.
    """

    def __init__(self, app: ASGIApp, token: str | None, max_body: int) -> None:
        self.app, self.token, self.max_body = app, token, max_body

    def _authorised(self, scope: Scope) -> tuple[bool, bool]:
        """(allowed, came by query string)."""
        if self.token is None:
            return True, False
        req = Request(scope)
        given = [req.headers.get("authorization", "").removeprefix("Bearer ").strip(),
                 req.cookies.get(TOKEN_COOKIE, "")]
        by_query = req.query_params.get("token", "")
        ok = any(g and secrets.compare_digest(g, self.token) for g in given)
        if not ok and by_query and secrets.compare_digest(by_query, self.token):
            return True, True
        return ok, False

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        ok, by_query = self._authorised(scope)
        if not ok:
            await JSONResponse({"error": "this server needs its token (?token=... or "
                                         "Authorization: Bearer ...)"},
                               status_code=401)(scope, receive, send)
            return
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body):
            await JSONResponse({"error": f"request body larger than {self.max_body} bytes"},
                               status_code=413)(scope, receive, send)
            return
        await self.app(scope, self._capped(receive), self._with_cookie(send, by_query))

    def _capped(self, receive: Receive) -> Receive:
        """A chunked body without a length is counted as it arrives."""
        seen = 0

        async def capped() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_body:
                    raise HTTPException(413, f"request body larger than {self.max_body} bytes")
            return message
        return capped

    def _with_cookie(self, send: Send, set_cookie: bool) -> Send:
        if not set_cookie:
            return send

        async def sending(message: Message) -> None:
            if message["type"] == "http.response.start":
                cookie = f"{TOKEN_COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict"
                message["headers"] = [*message.get("headers", []),
                                      (b"set-cookie", cookie.encode())]
            await send(message)
        return sending


# ---------------------------------------------------------------- pages

def _page(name: str) -> Any:
    def page(request: Request) -> Response:
        return FileResponse(STATIC / f"{name}.html", media_type="text/html")
    page.__name__ = f"{name}_page"
    return page


def _motion_page(request: Request) -> Response:
    """The motion page, or 404 for a motion the library does not have."""
    with request.app.state.access.reader() as lib:
        lib.resolve(request.path_params["motion_id"])
    return FileResponse(STATIC / "motion.html", media_type="text/html")


def _openapi(request: Request) -> Response:
    return JSONResponse(openapi_schema())


def routes() -> list[Any]:
    a = _api
    return [
        Route("/", _page("library")),
        Route("/search", _page("search")),
        Route("/simulate", _page("simulate")),
        Route("/motions/{motion_id:int}", _motion_page),
        Route("/api/openapi.json", _openapi),
        Route("/api/library", a.library),
        Route("/api/report", a.report),
        Route("/api/motions", a.motions),
        Route("/api/motions/{motion_id:int}", a.motion),
        Route("/api/motions/{motion_id:int}/frames", a.frames),
        Route("/api/motions/{motion_id:int}/track", a.track),
        Route("/api/motions/{motion_id:int}/plot", a.plot),
        Route("/api/motions/{motion_id:int}/download/{fmt}", a.download),
        Route("/api/validate", a.validate_query),
        Route("/api/search", a.search),
        Route("/api/simulate", a.simulate, methods=["POST"]),
        Route("/api/simulations/{key}/track", a.simulation_track),
        Route("/api/simulations/{key}/store", a.store_simulation, methods=["POST"]),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]


def create_app(library: str | Path, *, token: str | None = None,
               limits: Limits | None = None) -> ASGIApp:
    """The web application over the library at ``library``.

    Parameters
    ----------
    library : path
        Library directory (it must exist).
    token : str, optional
        When given, every request must carry it (see :class:`Guard`).
    limits : Limits, optional
        Caps on page sizes, search rows and request bodies.

    Returns
    -------
    ASGI application
    """
    access = LibraryAccess(library, limits)
    if not (access.path / "catalog.duckdb").exists():
        raise NotFound(f"no library at {access.path}")
    app = Starlette(routes=routes(), exception_handlers={
        MotionLibError: _error, HTTPException: _http_error})
    app.state.access = access
    return Guard(app, token, access.limits.body_bytes)
