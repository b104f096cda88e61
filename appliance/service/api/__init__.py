"""The HTTP and WebSocket API: thin routers over the Service, one per area, response schemas in ``schemas``."""

from .app import create_app

__all__ = ["create_app"]
