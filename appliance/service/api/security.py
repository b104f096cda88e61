"""Who may read and who may change: the bearer token, the Host header, the Origin; HEAD answered like GET.

Pure ASGI middleware, so the checks cost no thread hop and cover every route. The
dashboard's page and its static files are public (they hold no data); every data
endpoint and the WebSocket need the token when one is set. A request that changes
state (any method but GET, HEAD and OPTIONS) from a browser page of another origin is
refused with 403 before its body is read, as the WebSocket's handshake is: with no
token (the default) any page the operator opens could otherwise re-anchor the world
with ``fetch("http://127.0.0.1:8080/ego", {method: "POST", ...})``.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable

from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ...camera.uris import mask_credentials
from ..access import authorized, header, host_of, origin_allowed

#: what a page needs before it has the token: the page itself and its scripts and styles
PUBLIC_PATHS = ("/", "/favicon.ico")
PUBLIC_PREFIXES = ("/static/",)
#: methods that only read (RFC 9110's safe methods): every other one changes state and has its Origin checked
SAFE_METHODS = ("GET", "HEAD", "OPTIONS")


def is_public(path: str) -> bool:
    return path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES)


class AccessGuard:
    """Host check on every request, the token on every non-public HTTP request (WebSockets: in their handler), the
    Origin on every request that changes state. ``refused`` counts what was refused, by reason (/stats)."""

    def __init__(
        self,
        app: ASGIApp,
        token: str,
        hosts: set[str],
        allowed_origins: Iterable[str] = (),
        refused: dict[str, int] | None = None,
    ):
        self.app = app
        self.token = token
        self.any_host = "*" in hosts
        self.hosts = hosts
        self.allowed_origins = list(allowed_origins)
        self.refused = refused if refused is not None else {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        if not self.any_host and host_of(header(scope, b"host") or "") not in self.hosts:
            self._count("host")
            await _refuse(scope, receive, send, 400, "unknown Host header (set server.allowed_hosts)")
            return
        if scope["type"] == "http" and not is_public(scope["path"]) and not authorized(scope, self.token):
            self._count("token")
            await _refuse(scope, receive, send, 401, "missing or wrong bearer token", {"WWW-Authenticate": "Bearer"})
            return
        if scope["type"] == "http" and scope["method"] not in SAFE_METHODS and not origin_allowed(scope, self.allowed_origins):
            self._count("origin")
            detail = "a request from a page of another origin may not change state (set server.allowed_origins)"
            await _refuse(scope, receive, send, 403, detail)
            return
        await self.app(scope, receive, send)

    def _count(self, reason: str) -> None:
        self.refused[reason] = self.refused.get(reason, 0) + 1


async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, detail: str, headers: dict | None = None) -> None:
    if scope["type"] == "websocket":
        await send({"type": "websocket.close", "code": 1008, "reason": detail})  # before accept: the handshake is refused
        return
    await JSONResponse({"detail": detail}, status_code=status, headers=headers)(scope, receive, send)


class HeadAsGet:
    """HEAD on any GET endpoint: the GET's status and headers, no body (routes are declared for GET only)."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            await self.app(scope, receive, send)
            return

        async def send_headers_only(message: Message) -> None:
            if message["type"] == "http.response.body":
                if not message.get("more_body", False):
                    await send({"type": "http.response.body", "body": b"", "more_body": False})
                return
            await send(message)

        await self.app({**scope, "method": "GET"}, receive, send_headers_only)


_TOKEN_IN_TEXT = re.compile(r"(token=)[^&\s\"']*", re.IGNORECASE)
_BEARER_IN_TEXT = re.compile(r"(bearer\s+)\S+", re.IGNORECASE)


def redact(text: str) -> str:
    return mask_credentials(_BEARER_IN_TEXT.sub(r"\1***", _TOKEN_IN_TEXT.sub(r"\1***", text)))


class RedactTokens(logging.Filter):
    """Log records never carry a token or a password: ``?token=...``, ``Bearer ...`` and a URI's ``user:secret@``
    become ``***`` (uvicorn logs WebSocket URLs; a camera's URI may hold its password)."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        lower = message.lower()
        if "token=" in lower or "bearer" in lower or "@" in message or "passphrase=" in lower:
            record.msg, record.args = redact(message), None
        return True
