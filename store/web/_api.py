"""The JSON API under ``/api/``: each handler opens the library, calls it, answers.

Shapes follow the CLI's ``--json`` (docs/json.md): a motion is named by ``"id"``, the
integer motion id, with ``"name"`` beside it; a motion referred to from inside a
document is ``{"id", "name"}``.  docs/web.md lists every endpoint.
"""

from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path
from typing import Any

from starlette.requests import Request
from starlette.responses import Response

from analysis import MotionLibError, QueryError

from ._access import LibraryAccess
from ._binary import MEDIA_TYPE, frames_answer
from ._track import track_answer

#: download format -> (file suffix, media type)
DOWNLOADS = {"bvh": (".bvh", "text/plain"), "csv": (".csv", "text/csv"),
             "parquet": (".parquet", "application/vnd.apache.parquet")}


class BadRequest(MotionLibError):
    """A request the API cannot answer as asked (HTTP 400)."""


def _access(request: Request) -> LibraryAccess:
    return request.app.state.access


def _int_param(request: Request, name: str, default: int, lo: int, hi: int) -> int:
    text = request.query_params.get(name)
    if text is None or text == "":
        return default
    if not re.fullmatch(r"\d{1,12}", text):
        raise BadRequest(f"{name} must be a non-negative integer, got {text!r}")
    return max(lo, min(hi, int(text)))


def _text_param(request: Request, name: str) -> str | None:
    text = request.query_params.get(name)
    if text is None or not text.strip():
        return None
    if len(text) > _access(request).limits.query_chars:
        raise BadRequest(f"{name} is longer than {_access(request).limits.query_chars} characters")
    return text


def motion_row(row: dict[str, Any]) -> dict[str, Any]:
    """A ``list_motions`` row as ``ls --json`` prints it."""
    return {**row, "ingested_at": str(row.get("ingested_at"))}


def json_response(doc: Any, status: int = 200) -> Response:
    """JSON as the CLI writes it (numpy values plain, non-finite numbers as null)."""
    from ..library import to_json

    return Response(to_json(doc), status_code=status, media_type="application/json")


def _motion_id(request: Request, lib: Any) -> int:
    return lib.resolve(request.path_params["motion_id"])


# ---------------------------------------------------------------- library

def library(request: Request) -> Response:
    """``GET /api/library``: counts and parameter sets."""
    with _access(request).reader() as lib:
        return json_response({"path": str(lib.path), "counts": lib.counts(),
                              "param_sets": lib.param_sets(), "revision": lib.revision()})


def report(request: Request) -> Response:
    """``GET /api/report``: ``motionlib report --json``, plus its figures as PNG data URLs."""
    from ..report import report_figures

    with _access(request).reader() as lib:
        doc = dict(lib.report())
    return json_response({**doc, "figures": report_figures(doc)})


def motions(request: Request) -> Response:
    """``GET /api/motions?where=&limit=&after=&before=&all=``: one page of ``ls --json``
    rows in id order (keyset paging: ``after``/``before`` a motion id)."""
    limit = _int_param(request, "limit", 50, 1, _access(request).limits.page_rows)
    after = _int_param(request, "after", -1, -1, 10**15)
    before = _int_param(request, "before", -1, -1, 10**15)
    keys = {"after": after if after >= 0 else None, "before": before if before >= 0 else None}
    if keys["after"] is None and keys["before"] is None:
        keys["after"] = 0
    filt = {"where": _text_param(request, "where"),
            "include_superseded": request.query_params.get("all") == "1"}
    with _access(request).reader() as lib:
        rows = lib.list_motions(**filt, limit=limit, **keys)
        total = lib.count_motions(**filt)
        position = lib.count_motions(**filt, before=rows[0]["id"]) if rows else 0
    return json_response({"total": total, "limit": limit, "where": filt["where"],
                          "position": position, "motions": [motion_row(r) for r in rows]})


def motion(request: Request) -> Response:
    """``GET /api/motions/{id}``: ``show --json`` plus versions and variants."""
    with _access(request).reader() as lib:
        mid = _motion_id(request, lib)
        doc = lib.show(mid)
        doc.update(lib.related(mid))
    return json_response(doc)


def frames(request: Request) -> Response:
    """``GET /api/motions/{id}/frames``: times and channel values, binary (docs/web.md)."""
    with _access(request).reader() as lib:
        mid = _motion_id(request, lib)
        motion_ = lib.motion(mid)
    return Response(frames_answer(motion_, mid), media_type=MEDIA_TYPE)


def track(request: Request) -> Response:
    """``GET /api/motions/{id}/track``: joint positions, COM and base of support, binary."""
    with _access(request).reader() as lib:
        mid = _motion_id(request, lib)
        motion_ = lib.motion(mid)
    return Response(track_answer(motion_, mid), media_type=MEDIA_TYPE)


def plot(request: Request) -> Response:
    """``GET /api/motions/{id}/plot?channel=``: Fig. 1 of one channel as PNG."""
    from ..report import structure_figure

    channel = _text_param(request, "channel")
    if channel is None:
        raise BadRequest("plot needs ?channel=NAME")
    with _access(request).reader() as lib, tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "fig1.png"
        structure_figure(lib, _motion_id(request, lib), channel, out)
        return Response(out.read_bytes(), media_type="image/png")


def download(request: Request) -> Response:
    """``GET /api/motions/{id}/download/{fmt}``: the motion exported as BVH, CSV or Parquet.

    The file is written to a fresh temporary directory under a fixed name: nothing in
    the request becomes a path, so a download cannot reach outside the library.
    """
    fmt = request.path_params["fmt"]
    if fmt not in DOWNLOADS:
        raise BadRequest(f"download format must be one of {', '.join(DOWNLOADS)}, got {fmt!r}")
    suffix, media = DOWNLOADS[fmt]
    with _access(request).reader() as lib, tempfile.TemporaryDirectory() as tmp:
        mid = _motion_id(request, lib)
        out = lib.export(mid, Path(tmp) / f"motion{suffix}")
        name = re.sub(r"[^A-Za-z0-9_.+@-]", "_", lib.display_ids([mid])[0]) + suffix
        return Response(out.read_bytes(), media_type=media,
                        headers={"Content-Disposition": f'attachment; filename="{name}"'})


# ---------------------------------------------------------------- search

def validate_query(request: Request) -> Response:
    """``GET /api/validate?q=``: ``{"ok": true}``, or 400 with the caret message."""
    from ..search import parse

    parse(_text_param(request, "q") or "")
    return json_response({"ok": True})


def search(request: Request) -> Response:
    """``GET /api/search?q=&limit=``: ``search --json`` rows, each match with its spans."""
    from ..search import matched_spans, parse

    q = _text_param(request, "q")
    if q is None:
        raise QueryError("column 1: expected a query\n  \n  ^")
    limit = _int_param(request, "limit", 100, 1, _access(request).limits.search_rows)
    ast = parse(q)  # before opening the library: a wrong query costs no open
    with _access(request).reader() as lib:
        hits = lib.search(q, limit=limit)
    rows = [h.as_dict() for h in hits]
    for r in rows:
        r["spans"] = {c: matched_spans(ast, c, s) for c, s in r["matches"].items()}
    return json_response({"query": q, "total": hits.total, "limit": limit, "results": rows})


# ---------------------------------------------------------------- simulate

async def _json_body(request: Request) -> dict[str, Any]:
    import json

    body = await request.body()
    try:
        doc = json.loads(body or b"{}")
    except ValueError as e:
        raise BadRequest(f"request body is not JSON: {e}") from None
    if not isinstance(doc, dict):
        raise BadRequest("request body must be a JSON object")
    return doc


def _target(doc: dict[str, Any]) -> list[float]:
    t = doc.get("target")
    if (not isinstance(t, list) or len(t) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in t)
            or not all(math.isfinite(v) for v in t)):
        raise BadRequest(f"target must be three finite numbers (metres, task frame), got {t!r}")
    return [float(v) for v in t]


def _optional_text(doc: dict[str, Any], key: str) -> str | None:
    v = doc.get(key)
    if v is not None and not isinstance(v, str):
        raise BadRequest(f"{key} must be a string, got {v!r}")
    return v.strip() or None if v else None


async def simulate(request: Request) -> Response:
    """``POST /api/simulate``: ``simulate --json`` (not stored), plus the result's ``key``."""
    from starlette.concurrency import run_in_threadpool

    doc = await _json_body(request)
    target = _target(doc)
    top, blend = doc.get("top", 5), doc.get("blend")
    if not isinstance(top, int) or isinstance(top, bool) or not 1 <= top <= 50:
        raise BadRequest(f"top must be an integer from 1 to 50, got {top!r}")
    if blend is not None and (not isinstance(blend, int) or isinstance(blend, bool)
                              or not 2 <= blend <= 50):
        raise BadRequest(f"blend must be null or an integer from 2 to 50, got {blend!r}")
    at = doc.get("at", "final")
    if at not in ("final", "peak"):
        raise BadRequest(f"at must be \"final\" or \"peak\" (where the samples meet the target), got {at!r}")
    cap = _access(request).limits.simulate_top
    args = {"where": _optional_text(doc, "where"), "like": _optional_text(doc, "like"),
            "effector": _optional_text(doc, "effector"), "top": min(top, cap),
            "blend": None if blend is None else min(blend, cap), "at": at, **_body_args(doc)}
    return await run_in_threadpool(_simulate, _access(request), target, args)


def _body_args(doc: dict[str, Any]) -> dict[str, Any]:
    """The new body of a simulate request: ``body`` ("female p5"), or ``stature`` (m) with an
    optional ``sex``; ``lengths`` "ratio" or "drillis".  A skeleton file is a CLI option
    only (the server does not read paths its clients name)."""
    stature = doc.get("stature")
    if stature is not None and (not isinstance(stature, (int, float)) or isinstance(stature, bool)
                                or not math.isfinite(stature)):
        raise BadRequest(f"stature must be null or a number (metres), got {stature!r}")
    lengths = doc.get("lengths") or "ratio"
    if lengths not in ("ratio", "drillis"):
        raise BadRequest(f"lengths must be ratio or drillis, got {lengths!r}")
    return {"body": _optional_text(doc, "body"), "stature": None if stature is None else float(stature),
            "sex": _optional_text(doc, "sex"), "lengths": lengths, "closest": True}


def _simulate(access: LibraryAccess, target: list[float], args: dict[str, Any]) -> Response:
    with access.reader() as lib:
        sim = lib.simulate(target, store=False, **args)
    key = access.keep_simulation(sim)
    out = sim.as_dict()
    out["key"] = key
    return json_response(out)


def simulation_track(request: Request) -> Response:
    """``GET /api/simulations/{key}/track``: the simulated motion, as ``track``."""
    sim = _access(request).simulation(request.path_params["key"])
    return Response(track_answer(sim.motion, sim.chosen_motion_id), media_type=MEDIA_TYPE)


def store_simulation(request: Request) -> Response:
    """``POST /api/simulations/{key}/store``: store the result as a variant of its source.

    Takes the library's write lock for this request only; 423 if another process holds it.
    """
    from ..simulate import store_simulation as store

    access = _access(request)
    sim = access.simulation(request.path_params["key"])
    if not sim.reachable:
        raise BadRequest("this simulation falls short of its target; only a motion that reaches it is stored")
    with access.writer() as lib:
        vid = store(lib, sim)
        name = lib.ref(vid)["name"]
    return json_response({"id": vid, "name": name,
                          "source": {"id": sim.chosen_motion_id, "name": sim.chosen}}, status=201)
