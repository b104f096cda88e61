"""Bearer-token access: every HTTP request and WebSocket needs the token when one is set."""

from __future__ import annotations

import hmac

from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send


def authorized(header: str | None, query_token: str | None, token: str) -> bool:
    """``Authorization: Bearer <token>`` or ``?token=`` (browsers cannot give WebSockets headers); always with no token set."""
    if not token:
        return True
    if header and header.startswith("Bearer ") and hmac.compare_digest(header[7:].encode(), token.encode()):
        return True
    return query_token is not None and query_token != "" and hmac.compare_digest(query_token.encode(), token.encode())


class BearerTokenMiddleware:
    """Pure ASGI: every HTTP request needs the token (WebSockets are checked in their handler)."""

    def __init__(self, app: ASGIApp, token: str):
        self.app = app
        self.token = token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            headers = dict(scope.get("headers") or [])
            header = headers.get(b"authorization", b"").decode("latin-1") or None
            query = dict(p.split("=", 1) for p in scope.get("query_string", b"").decode().split("&") if "=" in p)
            if not authorized(header, query.get("token"), self.token):
                response = JSONResponse(
                    {"detail": "missing or wrong bearer token"}, status_code=401, headers={"WWW-Authenticate": "Bearer"}
                )
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)
