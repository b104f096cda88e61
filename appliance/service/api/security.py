"""Who may read: the bearer token, the Host header, the WebSocket's Origin; HEAD answered like GET.

Pure ASGI middleware, so the checks cost no thread hop and cover every route. The
dashboard's page and its static files are public (they hold no data); every data
endpoint and the WebSocket need the token when one is set.
"""

from __future__ import annotations

import hmac
import logging
import re
from collections.abc import Iterable
from urllib.parse import parse_qsl, urlsplit

from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

#: what a page needs before it has the token: the page itself and its scripts and styles
PUBLIC_PATHS = ("/", "/favicon.ico")
PUBLIC_PREFIXES = ("/static/",)
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1", "[::1]")


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers") or []:
        if key == name:
            try:  # clients send UTF-8; latin-1 is what HTTP allows for anything else
                return value.decode("utf-8")
            except UnicodeDecodeError:
                return value.decode("latin-1")
    return None


def query_token(scope: Scope) -> str | None:
    """``?token=`` percent-decoded (``+`` is a space, as a form encodes it; ``%2B`` a plus)."""
    raw = scope.get("query_string", b"").decode("latin-1")
    for key, value in parse_qsl(raw, keep_blank_values=True, encoding="utf-8", errors="replace"):
        if key == "token":
            return value
    return None


def bearer(header: str | None) -> str | None:
    """The credentials of ``Authorization: Bearer <token>``; the scheme is case-insensitive (RFC 7235)."""
    if not header:
        return None
    scheme, _, credentials = header.strip().partition(" ")
    return credentials.strip() if scheme.lower() == "bearer" else None


def authorized(scope: Scope, token: str) -> bool:
    if not token:
        return True
    expected = token.encode("utf-8")
    return any(
        c is not None and hmac.compare_digest(c.encode("utf-8"), expected)
        for c in (bearer(_header(scope, b"authorization")), query_token(scope))
    )


def is_public(path: str) -> bool:
    return path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES)


def host_of(value: str) -> str:
    """The host part of a Host header or URL authority, lower-case, without the port."""
    value = value.strip().lower()
    if value.startswith("["):  # [::1]:8080
        return value[: value.find("]") + 1]
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


def allowed_host_names(configured_host: str, extra: Iterable[str]) -> set[str]:
    names = set(LOOPBACK_HOSTS) | {h.lower() for h in extra}
    if configured_host not in ("0.0.0.0", "::", ""):
        names.add(configured_host.lower())
    return names


def origin_allowed(scope: Scope, allowed_origins: Iterable[str]) -> bool:
    """A WebSocket from a page of another origin is refused: same origin (the Host), or an allowed one.

    No Origin header: not a browser (a robot's client), which the token governs.
    """
    origin = _header(scope, b"origin")
    if origin is None:
        return True
    if origin.rstrip("/") in {o.rstrip("/") for o in allowed_origins}:
        return True
    host = _header(scope, b"host") or ""
    parts = urlsplit(origin)
    return parts.scheme in ("http", "https") and parts.netloc.lower() == host.lower()


class AccessGuard:
    """Host check on every request, the token on every non-public HTTP request (WebSockets: in their handler)."""

    def __init__(self, app: ASGIApp, token: str, hosts: set[str]):
        self.app = app
        self.token = token
        self.any_host = "*" in hosts
        self.hosts = hosts

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        if not self.any_host and host_of(_header(scope, b"host") or "") not in self.hosts:
            await _refuse(scope, receive, send, 400, "unknown Host header (set server.allowed_hosts)")
            return
        if scope["type"] == "http" and not is_public(scope["path"]) and not authorized(scope, self.token):
            await _refuse(scope, receive, send, 401, "missing or wrong bearer token", {"WWW-Authenticate": "Bearer"})
            return
        await self.app(scope, receive, send)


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
    return _BEARER_IN_TEXT.sub(r"\1***", _TOKEN_IN_TEXT.sub(r"\1***", text))


class RedactTokens(logging.Filter):
    """Log records never carry a token: ``?token=...`` and ``Bearer ...`` become ``***`` (uvicorn logs WebSocket URLs)."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if "token=" in message.lower() or "bearer" in message.lower():
            record.msg, record.args = redact(message), None
        return True
