"""Errors that carry their location, and the HTTP answers they become.

Every 422 is built from a ``loc`` (pydantic's, or an engine :class:`ScenarioError`'s);
no field name is ever parsed back out of a message. The answer's ``detail`` items keep
``loc``, and add ``field`` (the dotted path a form names its inputs by) and ``msg``.
"""

from __future__ import annotations

import json
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from sqlalchemy.exc import OperationalError

from app import views
from liaison.errors import ScenarioError, describe_error
from liaison.scenario import Scenario

SOURCES = ("body", "query", "path", "header", "cookie")


def located_error(loc: tuple, msg: str, type: str = "value_error", source: str = "body") -> RequestValidationError:
    """A 422 at ``loc`` (inside the request ``source``)."""
    return RequestValidationError([{"type": type, "loc": (source, *loc), "msg": msg, "input": None}])


def validate_scenario(payload: Any, loc: tuple = ("body", "scenario")) -> Scenario:
    """Validate with the engine's model; errors become a 422 at ``scenario.<field>``."""
    try:
        return Scenario.model_validate(payload)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_context=False, include_input=False)
        raise RequestValidationError([{**e, "loc": (*loc, *e["loc"])} for e in errors]) from None
    except ScenarioError as exc:
        raise RequestValidationError([{"type": exc.type, "loc": (*loc, *exc.loc), "msg": exc.msg}]) from None


def parse_json_body(raw: bytes) -> Any:
    """The request body as JSON, or a 422 saying where it is malformed (or that it nests too deeply)."""
    try:
        return json.loads(raw)
    except json.JSONDecodeError as exc:
        raise RequestValidationError([{"type": "json_invalid", "loc": ("body",), "input": None,
                                       "msg": f"invalid JSON at character {exc.pos}: {exc.msg}"}]) from None
    except UnicodeDecodeError as exc:
        raise RequestValidationError([{"type": "json_invalid", "loc": ("body",), "input": None,
                                       "msg": f"the body is not UTF-8 text ({exc.reason} at byte {exc.start})"}]) from None
    except RecursionError:
        raise RequestValidationError([{"type": "json_invalid", "loc": ("body",), "input": None,
                                       "msg": "JSON nested too deeply"}]) from None


def _relative(loc) -> list:
    """``("body", "scenario", "orbits", 0, "e")`` -> ``["scenario", "orbits", 0, "e"]``."""
    parts = list(loc)
    return parts[1:] if len(parts) > 1 and parts[0] in SOURCES else parts


def _item(err: dict) -> dict:
    loc, msg = tuple(err.get("loc", ())), err.get("msg", "invalid value")
    if err.get("type") == "json_invalid" and len(loc) == 2 and isinstance(loc[1], int):
        ctx = (err.get("ctx") or {}).get("error", "")
        loc, msg = ("body",), f"invalid JSON at character {loc[1]}" + (f": {ctx}" if ctx else "")
    if loc == ("body",):
        return {"loc": list(loc), "field": "body", "msg": msg, "type": err.get("type", "")}
    field, msg = describe_error(_relative(loc), msg)
    return {"loc": list(loc), "field": field, "msg": msg, "type": err.get("type", "")}


def validation_payload(exc: RequestValidationError) -> dict:
    detail = [_item(e) for e in exc.errors()]
    message = "; ".join(f"{d['field']}: {d['msg']}" if d["field"] else d["msg"] for d in detail)
    return {"detail": jsonable_encoder(detail), "message": message}


def _storage_503(exc: BaseException) -> JSONResponse:
    return JSONResponse({"detail": f"storage cannot be written: {exc}; see /api/health"}, status_code=503,
                        headers={"Retry-After": "30"})


def install(api: FastAPI) -> None:
    """Register the handlers that turn these errors into JSON answers."""

    @api.exception_handler(RequestValidationError)
    async def _on_validation(_request: Request, exc: RequestValidationError):
        return JSONResponse(validation_payload(exc), status_code=422)

    for cls, code in ((views.NotFound, 404), (views.NotReady, 409), (views.Gone, 410)):
        api.add_exception_handler(cls, lambda _r, exc, code=code: JSONResponse({"detail": str(exc)}, status_code=code))

    @api.exception_handler(OperationalError)
    async def _on_database(_request: Request, exc: OperationalError):  # full disk, read-only, I/O error, locked
        return _storage_503(exc.orig if exc.orig is not None else exc)

    @api.exception_handler(OSError)
    async def _on_os(_request: Request, exc: OSError):
        return _storage_503(exc)

    @api.exception_handler(RecursionError)
    async def _on_recursion(_request: Request, _exc: RecursionError):
        return JSONResponse(validation_payload(RequestValidationError(
            [{"type": "json_invalid", "loc": ("body",), "msg": "JSON nested too deeply"}])), status_code=422)
