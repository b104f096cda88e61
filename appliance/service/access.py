"""Who a request or a WebSocket handshake comes from: its token, its Host, its Origin, read from an ASGI scope.

Pure functions shared by the API's guard (``api.security``) and the Foxglove outlet's handshake guard.
"""

from __future__ import annotations

import hmac
from collections.abc import Iterable
from urllib.parse import parse_qsl, urlsplit

from starlette.types import Scope

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1", "[::1]")


def header(scope: Scope, name: bytes) -> str | None:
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


def bearer(value: str | None) -> str | None:
    """The credentials of ``Authorization: Bearer <token>``; the scheme is case-insensitive (RFC 7235)."""
    if not value:
        return None
    scheme, _, credentials = value.strip().partition(" ")
    return credentials.strip() if scheme.lower() == "bearer" else None


def authorized(scope: Scope, token: str) -> bool:
    if not token:
        return True
    expected = token.encode("utf-8")
    return any(
        c is not None and hmac.compare_digest(c.encode("utf-8"), expected)
        for c in (bearer(header(scope, b"authorization")), query_token(scope))
    )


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
    """A WebSocket or a state-changing request from a page of another origin is refused: same origin (the Host), or
    an allowed one. ``Origin: null`` (a sandboxed frame, a file: page) is another origin.

    No Origin header: not a browser (a robot's client), which the token governs.
    """
    origin = header(scope, b"origin")
    if origin is None:
        return True
    if origin.rstrip("/") in {o.rstrip("/") for o in allowed_origins}:
        return True
    host = header(scope, b"host") or ""
    parts = urlsplit(origin)
    return parts.scheme in ("http", "https") and parts.netloc.lower() == host.lower()
