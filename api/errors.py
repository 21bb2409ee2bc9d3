"""Error answers: 422 naming each field with a short excerpt of what was sent, never the whole input."""

from __future__ import annotations

import json
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

EXCERPT_CHARS = 80
MAX_ERRORS = 20
FASTAPI_PARSE_ERROR = "There was an error parsing the body"  # FastAPI's 400 for a body it cannot decode


def excerpt(value: Any, limit: int = EXCERPT_CHARS) -> str | None:
    """``value`` as JSON (NaN and Infinity spelled out), cut to ``limit`` characters."""
    if value is None:
        return None
    try:
        text = json.dumps(value, allow_nan=True, default=str, ensure_ascii=False)
    except (TypeError, ValueError, RecursionError):
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def field_errors(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Pydantic/FastAPI errors as JSON-safe {loc, msg, type, input} (input an excerpt), at most MAX_ERRORS."""
    out = []
    for e in errors[:MAX_ERRORS]:
        loc = [x if isinstance(x, int) else str(x) for x in e.get("loc", ())]
        msg = str(e.get("msg", ""))
        if e.get("type") == "json_invalid" and (e.get("ctx") or {}).get("error"):
            msg = f"{msg}: {e['ctx']['error']}"
        given = e.get("input")
        out.append({"loc": loc, "msg": msg, "type": str(e.get("type", "")),
                    "input": None if e.get("type") in ("missing", "json_invalid") else excerpt(given)})
    if len(errors) > MAX_ERRORS:
        out.append({"loc": ["body"], "msg": f"and {len(errors) - MAX_ERRORS} more errors", "type": "too_many_errors",
                    "input": None})
    return out


async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    """422 with one short entry per refused field."""
    return JSONResponse({"detail": field_errors(list(exc.errors()))}, status_code=422)


async def http_error(request: Request, exc: StarletteHTTPException) -> Any:
    """FastAPI's 400 for an undecodable body becomes the 422 of any other unreadable JSON."""
    if exc.status_code == 400 and exc.detail == FASTAPI_PARSE_ERROR:
        return JSONResponse({"detail": [{"loc": ["body"], "msg": "the body is not JSON text in UTF-8",
                                         "type": "json_invalid", "input": None}]}, status_code=422)
    return await http_exception_handler(request, exc)


def install(app: FastAPI) -> None:
    """Register the handlers on ``app``."""
    app.add_exception_handler(RequestValidationError, validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, http_error)  # type: ignore[arg-type]
