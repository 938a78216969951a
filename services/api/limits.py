"""The gateway's front door, a pure ASGI middleware that answers before any route reads a byte of the body:

- 401 for a protected path (``/v1/...``, ``/metrics``, the docs) without the API key, when one is set, compared in
  constant time; the probes ``/healthz`` and ``/readyz`` stay open;
- 413 for a body over ``max_body_bytes``, told by its Content-Length or counted as it streams in (a chunked upload
  has none);
- 415 for a POST whose media type is not the one its route takes;
- every answer counted by route and status, the route being one of the app's paths, with its parameters as
  written (``/v1/models/{version}``; never a raw path: others count as ``unmatched``).
"""

from __future__ import annotations

import hmac
from collections.abc import Collection

from fastapi import HTTPException
from fastapi.responses import JSONResponse
from prometheus_client import Counter
from starlette.datastructures import Headers
from starlette.routing import compile_path
from starlette.types import ASGIApp, Message, Receive, Scope, Send

PROTECTED = ("/v1/", "/metrics", "/docs", "/redoc", "/openapi.json")


def media_type(content_type: str) -> str:
    """The media type of a Content-Type header, lower case, without its parameters."""
    return content_type.split(";", 1)[0].strip().lower()


class Limits:
    """See the module docstring. ``media_types``: the media type each POST route takes, by path (as written, with
    its parameters); ``paths``: the app's route paths, which label the request counter."""

    def __init__(
        self,
        app: ASGIApp,
        max_body_bytes: int,
        requests: Counter,
        media_types: dict[str, str],
        paths: Collection[str],
        api_key: str | None = None,
    ) -> None:
        self.app, self.max_body_bytes, self.requests = app, max_body_bytes, requests
        self.media_types, self.paths = media_types, frozenset(paths)
        self._templates = [(compile_path(p)[0], p) for p in sorted(self.paths) if "{" in p]
        self._expected = None if api_key is None else f"Bearer {api_key}".encode()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = 500
        refusal = self._refusal(scope)

        async def counted(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        received = 0

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > self.max_body_bytes:  # the routes' exception handling answers it
                raise HTTPException(413, self._too_large)
            return message

        try:
            await (refusal or self.app)(scope, limited, counted)
        finally:
            self.requests.labels(self._route(scope["path"]), str(status)).inc()

    def _route(self, path: str) -> str:
        if path in self.paths:
            return path
        return next((template for regex, template in self._templates if regex.match(path)), "unmatched")

    @property
    def _too_large(self) -> str:
        return f"request body over {self.max_body_bytes} bytes"

    def _authorised(self, headers: Headers) -> bool:
        if self._expected is None:
            return True
        return hmac.compare_digest(headers.get("authorization", "").encode(), self._expected)

    def _refusal(self, scope: Scope) -> JSONResponse | None:
        headers = Headers(scope=scope)
        path = scope["path"]
        if path.startswith(PROTECTED) and not self._authorised(headers):
            return JSONResponse(
                {"detail": "missing or wrong API key: send Authorization: Bearer <key>"},
                401,
                headers={"WWW-Authenticate": "Bearer"},
            )
        size = headers.get("content-length")
        if size is not None and size.isdigit() and int(size) > self.max_body_bytes:
            return JSONResponse({"detail": self._too_large}, 413)
        wanted = self.media_types.get(self._route(path))
        if scope["method"] == "POST" and wanted is not None:
            kind = headers.get("content-type", "")
            if media_type(kind) != wanted:
                return JSONResponse({"detail": f"{path} takes {wanted}, not {kind or 'nothing'}"}, 415)
        return None
