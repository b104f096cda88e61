"""The API application: routers over the Service, the token middleware, the dashboard.

GET /tracks, /tracks/{id}, /snapshot.jpg (tracks), /health, /stats, /config
(status), WebSocket /ws/tracks (live), POST /ego (camera motion), the OpenAPI
docs and the dashboard at /.
With a token set, every endpoint needs ``Authorization: Bearer <token>``
(WebSocket clients, which browsers cannot give headers, may pass ``?token=``).
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.responses import FileResponse, Response
from fastapi.staticfiles import StaticFiles

from ... import __version__
from ...resources import static_dir
from ..loop import Service
from . import ego, live, status, tracks
from .auth import BearerTokenMiddleware

ENDPOINTS = ["/tracks", "/tracks/{id}", "/health", "/stats", "/snapshot.jpg", "/config", "/ws/tracks", "/ego", "/docs"]


def create_app(service: Service, token: str = "", manage_service: bool = True) -> FastAPI:
    """The API over ``service``; with ``manage_service`` the app starts and stops it."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if manage_service:
            service.start()
        try:
            yield
        finally:
            if manage_service:
                service.stop()

    app = FastAPI(title="360-degree people-tracking appliance", version=__version__, lifespan=lifespan)
    app.state.service = service
    app.state.token = token
    app.state.ws_dropped = 0
    if token:
        app.add_middleware(BearerTokenMiddleware, token=token)
    for area in (tracks, status, live, ego):
        app.include_router(area.router)
    _mount_dashboard(app)
    return app


def _mount_dashboard(app: FastAPI) -> None:
    static = static_dir()
    if static.is_dir():
        app.mount("/static", StaticFiles(directory=static), name="static")

    @app.get("/", include_in_schema=False, response_model=None)
    def index() -> Response | dict:
        page = static / "index.html"
        if page.is_file():
            return FileResponse(page)
        return {"endpoints": ENDPOINTS}
