"""``[server]``: the HTTP and WebSocket server: address, token, hosts and origins, limits."""

from __future__ import annotations

from pydantic import Field

from .base import Table


class ServerConfig(Table):
    """The HTTP API: the dashboard, the REST endpoints and the WebSocket."""

    host: str = Field("127.0.0.1", description='The address served: loopback only by default; "0.0.0.0" serves the network.')
    port: int = Field(8080, ge=0, le=65535, description="The TCP port served.")
    token: str = Field(
        "",
        description=(
            'When a token is set, every data endpoint needs "Authorization: Bearer <token>" (or ?token=; the dashboard page '
            "and its scripts stay public). Keep it out of this file: token_file (a file readable by the service only), a "
            'systemd credential named "token" (LoadCredential=, read from $CREDENTIALS_DIRECTORY/token), or '
            "$APPLIANCE_TOKEN; the first found wins, `token` last."
        ),
    )
    token_file: str = Field("", description="A file with the token in it, readable by the service only (see token).")
    allowed_hosts: list[str] = Field(
        [],
        description=(
            'Host names answered besides the loopback names and `host` (a guard against DNS rebinding); ["*"] answers to '
            "any name (a camera on a LAN reached by several names)."
        ),
    )
    allowed_origins: list[str] = Field(
        [],
        description=(
            'Web origins ("http://host:port") whose pages may open the WebSocket and send requests that change state '
            "(POST /ego), besides the API's own."
        ),
    )
    docs: bool = Field(
        False,
        description=(
            "/docs and /redoc (the OpenAPI pages) load their scripts from a public CDN: off by default (/openapi.json always works)."
        ),
    )
    ws_queue: int = Field(
        8, ge=1, le=1000, description="Updates queued per WebSocket client; a client that falls further behind loses the oldest."
    )
    ws_compression: bool = Field(
        False,
        description=(
            "Offer permessage-deflate on the WebSockets. Each client's stream is compressed on its own (the compressor "
            "keeps a context per connection), so every update is compressed once per client: on for clients behind a "
            "slow link, off by default."
        ),
    )
    snapshot_quality: int = Field(80, ge=10, le=100, description="JPEG quality of /snapshot.jpg.")
    limit_concurrency: int = Field(256, ge=8, le=65536, description="Connections served at once (more get 503).")
    keep_alive_s: float = Field(5.0, gt=0.0, le=300.0, description="How long an idle keep-alive connection is kept, seconds.")
    max_header_bytes: int = Field(
        16384,
        ge=1024,
        le=1048576,
        description="A request's headers: at most this many bytes, or the connection is closed (huge headers cost memory).",
    )
    header_timeout_s: float = Field(
        10.0,
        gt=0.0,
        le=300.0,
        description=(
            "A request's headers must be complete within this many seconds, or the connection is closed (trickled "
            "headers, slowloris, cost sockets)."
        ),
    )
    body_timeout_s: float = Field(
        10.0,
        gt=0.0,
        le=300.0,
        description=(
            "A request's body must have arrived within this many seconds of its headers, or the connection is closed "
            "(a half-sent body holds a connection slot)."
        ),
    )
    max_body_bytes: int = Field(
        65536,
        ge=1024,
        le=64 * 1048576,
        description=(
            "A request's body: at most this many bytes. A larger Content-Length is answered 413 before anything is read; "
            "a chunked body is cut at the cap with 413."
        ),
    )
