"""Request checks in front of the /v1 routes (pure ASGI middleware).

- ``OPTIONS`` answers 204 with every method the path takes (from the OpenAPI schema); a method it does
  not take, 405 with the same ``Allow``.
- A state-changing request (POST, PUT, PATCH, DELETE) from a page of another origin is refused (403),
  so a cross-site form cannot cancel or delete a job, even on an open loopback service.
- A request body must be JSON (415 otherwise, and for a POST that names any other content type), but on
  an upload path (``uploads``: path -> accepted content types and size), which takes a file as is.
- A declared body longer than the limit gets 413 before it is read (longer chunked bodies are cut
  off by FastAPI's own ``max_body_size``, which an upload route raises for itself).
"""

from __future__ import annotations

import json
import re
from typing import Any
from urllib.parse import urlsplit

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Receive, Scope, Send

UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}
WITH_BODY = {"POST", "PUT", "PATCH"}


def is_json(content_type: str) -> bool:
    """application/json or application/*+json (parameters such as charset allowed)."""
    kind = content_type.split(";", 1)[0].strip().lower()
    return kind == "application/json" or (kind.startswith("application/") and kind.endswith("+json"))


async def _answer(send: Send, status: int, detail: str | None, headers: dict[str, str] | None = None) -> None:
    body = b"" if detail is None else json.dumps({"detail": detail}).encode()
    raw = [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    if detail is not None:
        raw.append((b"content-type", b"application/json"))
    raw.append((b"content-length", str(len(body)).encode()))
    await send({"type": "http.response.start", "status": status, "headers": raw})
    await send({"type": "http.response.body", "body": body})


class RequestGuard:
    """Methods, origin, content type and declared size of requests under ``prefix``."""

    def __init__(self, app: ASGIApp, max_body_bytes: int, prefix: str = "/v1",
                 uploads: dict[str, tuple[tuple[str, ...], int]] | None = None) -> None:
        self.app, self.max_body_bytes, self.prefix = app, max_body_bytes, prefix
        self.uploads = uploads or {}
        self._methods: list[tuple[int, re.Pattern[str], set[str]]] | None = None

    def _table(self, app: Any) -> list[tuple[int, re.Pattern[str], set[str]]]:
        """(parameters, path pattern, methods) of every documented path, from the app's OpenAPI schema."""
        if self._methods is None:
            table = []
            for template, ops in (app.openapi().get("paths") or {}).items():
                pattern = re.compile("^" + re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(template)) + "$")
                methods = {m.upper() for m in ops}
                table.append((template.count("{"), pattern, methods | ({"HEAD"} if "GET" in methods else set())))
            self._methods = table
        return self._methods

    def _allowed(self, scope: Scope) -> set[str]:
        """Methods of the most specific documented path matching this one (/v1/sweeps/validate, not {job_id})."""
        app = scope.get("app")
        if app is None or not hasattr(app, "openapi"):
            return set()
        matches = [(n, methods) for n, pattern, methods in self._table(app) if pattern.match(scope["path"])]
        if not matches:
            return set()
        fewest = min(n for n, _ in matches)
        return set().union(*(methods for n, methods in matches if n == fewest))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not scope["path"].startswith(self.prefix):
            await self.app(scope, receive, send)
            return
        method = scope["method"]
        allowed = self._allowed(scope)
        if allowed:
            allow = ", ".join(sorted(allowed | {"OPTIONS"}))
            if method == "OPTIONS":
                await _answer(send, 204, None, {"Allow": allow})
                return
            if method not in allowed:
                await _answer(send, 405, f"{method[:16]} is not allowed here; allowed: {allow}", {"Allow": allow})
                return
        headers = Headers(scope=scope)
        if method in UNSAFE and self._cross_origin(headers, scope):
            await _answer(send, 403, "cross-origin request refused")
            return
        if method in WITH_BODY:
            error = self._body_error(headers, scope["path"])
            if error is not None:
                await _answer(send, *error)
                return
        await self.app(scope, receive, send)

    @staticmethod
    def _cross_origin(headers: Headers, scope: Scope) -> bool:
        if headers.get("sec-fetch-site", "").lower() == "cross-site":
            return True
        origin = headers.get("origin")
        if origin is None:
            return False
        if origin == "null":
            return True
        host = headers.get("host", "")
        return urlsplit(origin).netloc.lower() != host.lower()

    def _body_error(self, headers: Headers, path: str) -> tuple[int, str] | None:
        types, limit = self.uploads.get(path, (None, self.max_body_bytes))
        length = headers.get("content-length")
        declared: Any = None
        if length is not None:
            try:
                declared = int(length)
            except ValueError:
                return 400, "Content-Length is not a number"
            if declared > limit:
                return 413, f"request body larger than {limit} bytes"
        has_body = bool(declared) or "transfer-encoding" in headers
        content_type = headers.get("content-type")
        if types is not None:
            kind = (content_type or "").split(";", 1)[0].strip().lower()
            if kind not in types:
                return 415, f"send the file as is, with Content-Type {' or '.join(types)}"
            return None
        if (content_type is not None and not is_json(content_type)) or (has_body and content_type is None):
            return 415, "the request body must be JSON (Content-Type: application/json)"
        return None
