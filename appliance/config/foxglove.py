"""``[foxglove]``: the Foxglove WebSocket protocol."""

from __future__ import annotations

from pydantic import Field

from .base import Table


class FoxgloveConfig(Table):
    """The Foxglove WebSocket protocol (foxglove-sdk), for Foxglove's app: the panorama (JPEG) with the boxes, the
    people around the camera as a 3-D scene, the tracks and the stats (docs/deploy.md, "Foxglove and MCAP")."""

    enabled: bool = Field(False, description="Serve the Foxglove WebSocket protocol.")
    host: str = Field(
        "127.0.0.1",
        description=(
            'The address it listens on: loopback only by default; "0.0.0.0" serves the network. Each client\'s handshake '
            "is checked as the API's WebSocket is: server.allowed_origins (and server.allowed_hosts) and server.token."
        ),
    )
    port: int = Field(8765, ge=1, le=65535, description="Its TCP port (Foxglove's default is 8765).")
    image_hz: float = Field(5.0, ge=0.0, le=120.0, description="Panoramas sent per second of frame time (0: every frame).")
    jpeg_quality: int = Field(80, ge=1, le=100, description="JPEG quality of the panoramas sent.")
    max_clients: int = Field(8, ge=1, le=1000, description="Clients connected at once; one more is refused (HTTP 503).")
    message_backlog: int = Field(
        256,
        ge=16,
        le=100_000,
        description=(
            "Messages queued per client (the SDK's message_backlog_size; about 125 a second with every channel "
            "subscribed): a client that falls further behind loses the oldest."
        ),
    )
