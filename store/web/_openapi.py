"""The OpenAPI 3.1 description served at ``/api/openapi.json`` (docs/web.md has prose)."""

from __future__ import annotations

from typing import Any

_ID = {"name": "motion_id", "in": "path", "required": True, "schema": {"type": "integer"},
       "description": "Integer motion id."}
_BINARY = {"200": {"description": "MLF1 binary: magic, uint32 header length, JSON header, "
                                  "float32 little-endian arrays (docs/web.md)",
                   "content": {"application/x-motionlib-frames": {}}}}
_ERRORS = {"400": {"description": "Bad input; a query error has the caret message and column"},
           "404": {"description": "Unknown motion"},
           "423": {"description": "Library in use by a writer (try again)"}}


def _q(name: str, kind: str, text: str, required: bool = False) -> dict[str, Any]:
    return {"name": name, "in": "query", "required": required, "schema": {"type": kind},
            "description": text}


def _get(summary: str, params: list[dict[str, Any]], ok: dict[str, Any] | None = None) -> dict:
    return {"get": {"summary": summary, "parameters": params,
                    "responses": {**(ok or {"200": {"description": "JSON"}}), **_ERRORS}}}


def openapi_schema() -> dict[str, Any]:
    """The API's paths, parameters and answers."""
    paging = [_q("where", "string", "Metadata/structure query (search language)"),
              _q("limit", "integer", "Rows per page (capped at 500)"),
              _q("offset", "integer", "Rows to skip"),
              _q("all", "string", "1: include superseded versions")]
    target = {"type": "object", "required": ["target"], "properties": {
        "target": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
                   "description": "Metres, task frame (X forward, Y left, Z up)"},
        "where": {"type": "string"}, "like": {"type": "string"},
        "effector": {"type": "string"}, "top": {"type": "integer", "minimum": 1},
        "blend": {"type": ["integer", "null"], "minimum": 2,
                  "description": "K of blend + MoM (simulate --blend K)"}}}
    return {
        "openapi": "3.1.0",
        "info": {"title": "motionlib", "version": "1",
                 "description": "The JSON API behind `motionlib serve`; shapes as the CLI's --json."},
        "paths": {
            "/api/library": _get("Counts and parameter sets", []),
            "/api/report": _get("The library report (report --json) with its figures", []),
            "/api/motions": _get("One page of the motions list (ls --json rows)", paging),
            "/api/motions/{motion_id}": _get("A motion: show --json, versions, variants", [_ID]),
            "/api/motions/{motion_id}/frames": _get("Times and channel values", [_ID], _BINARY),
            "/api/motions/{motion_id}/track": _get(
                "Joint positions (m, Y up), centre of mass, base of support", [_ID], _BINARY),
            "/api/motions/{motion_id}/plot": _get(
                "Fig. 1 of a channel (PNG)", [_ID, _q("channel", "string", "Channel name", True)],
                {"200": {"description": "PNG", "content": {"image/png": {}}}}),
            "/api/motions/{motion_id}/download/{fmt}": _get(
                "The motion as a file", [_ID, {"name": "fmt", "in": "path", "required": True,
                                               "schema": {"enum": ["bvh", "csv", "parquet"]}}],
                {"200": {"description": "The file (attachment)"}}),
            "/api/validate": _get("Check a query; 400 with the caret message if wrong",
                                  [_q("q", "string", "Query", True)]),
            "/api/search": _get("Structure search (search --json rows, with match spans)",
                                [_q("q", "string", "Query", True),
                                 _q("limit", "integer", "Rows (capped at 500)")]),
            "/api/simulate": {"post": {
                "summary": "Memory-based simulation (simulate --json); not stored",
                "requestBody": {"required": True,
                                "content": {"application/json": {"schema": target}}},
                "responses": {"200": {"description": "JSON with the result's key"},
                              "413": {"description": "Body over 64 KB"},
                              "422": {"description": "No candidate could be adapted"},
                              **_ERRORS}}},
            "/api/simulations/{key}/track": _get(
                "The simulated motion's track", [{"name": "key", "in": "path", "required": True,
                                                  "schema": {"type": "string"}}], _BINARY),
            "/api/simulations/{key}/store": {"post": {
                "summary": "Store a simulated motion as a variant (takes the write lock)",
                "parameters": [{"name": "key", "in": "path", "required": True,
                                "schema": {"type": "string"}}],
                "responses": {"201": {"description": "{id, name, source_id}"}, **_ERRORS}}},
        },
    }
