"""The API application: routers over the Service, the token middleware, the dashboard.

GET /tracks, /tracks/{id}, /snapshot.jpg (tracks), /health, /stats, /metrics, /config
(status), WebSocket /ws/tracks (live), POST /ego (camera motion), GET /events and
/history/tracks (history), the views and streams (views), /openapi.json
(and the /docs pages when ``server.docs``) and the dashboard at /. With a token
set, every data endpoint needs ``Authorization: Bearer <token>`` or ``?token=``
(WebSocket clients in browsers cannot give headers); the dashboard's page and
static files are public. Every request must name an allowed Host.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.routing import BaseRoute, Mount

from ... import __version__
from ...perspective import ViewRenderer
from ...resources import static_dir
from ..access import allowed_host_names
from ..loop import Service
from ..renders import RenderPool
from . import ego, errors, history, live, places, status, tracks, views
from .security import AccessGuard, HeadAsGet


def create_app(service: Service, token: str = "", manage_service: bool = True, ready_at_startup: bool = True) -> FastAPI:
    """The API over ``service``; with ``manage_service`` the app starts and stops it. ``ready_at_startup``: say
    READY=1 when the app starts; a server that binds its sockets after that (uvicorn) says it itself once it listens."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        watchdog = None
        if manage_service:
            if ready_at_startup:
                service.serving()  # before the loop starts, so READY=1 comes before the loop's first status
            service.start()
            watchdog = asyncio.create_task(_watchdog(service))
        try:
            yield
        finally:
            if watchdog is not None:
                watchdog.cancel()
            if manage_service:
                service.stop()
            app.state.renders.close()

    server = service.cfg.server
    app = FastAPI(
        title="360-degree people-tracking appliance",
        version=__version__,
        lifespan=lifespan,
        docs_url="/docs" if server.docs else None,
        # a JSON body needs a JSON Content-Type (FastAPI's default since 0.132, said here so that no default moves it)
        strict_content_type=True,
        redoc_url="/redoc" if server.docs else None,
    )
    errors.install(app)
    app.state.service = service
    app.state.token = token
    app.state.allowed_origins = list(server.allowed_origins)
    app.state.ws_dropped = 0
    app.state.ws_refused = 0
    views_cfg = service.cfg.views
    # every picture the API sends is made here, bounded and below the loop's priority (renders.py)
    app.state.renders = RenderPool(views_cfg.render_workers, views_cfg.render_queue, views_cfg.render_nice)
    app.state.view_renderer = ViewRenderer()
    app.state.stream_slots = views.StreamSlots(views_cfg.max_streams)
    # the last added runs first: HEAD becomes GET, then the host and the token are checked
    app.state.http_refused = {}  # by reason: host, token, origin (the guard counts; /stats shows)
    app.add_middleware(
        AccessGuard,
        token=token,
        hosts=allowed_host_names(server.host, server.allowed_hosts),
        allowed_origins=server.allowed_origins,
        refused=app.state.http_refused,
    )
    app.add_middleware(HeadAsGet)
    for area in (tracks, status, live, ego, views, history, places):
        app.include_router(area.router)
    _mount_dashboard(app)
    return app


async def _watchdog(service: Service) -> None:
    """Pings systemd's watchdog from the event loop, while the processing loop turns too."""
    period_s = min(1.0, service.notifier.watchdog_interval or 1.0)
    while True:
        service.watchdog_tick()
        await asyncio.sleep(period_s)


def _mount_dashboard(app: FastAPI) -> None:
    static = static_dir()
    if static.is_dir():
        app.mount("/static", StaticFiles(directory=static), name="static")

    @app.get("/", include_in_schema=False, response_model=None)
    def index(request: Request) -> Response | dict:
        page = static / "index.html"
        if page.is_file():
            return FileResponse(page)
        return {"endpoints": endpoints(request.app)}


def endpoints(app: FastAPI) -> list[str]:
    """Every path ``app`` answers, HTTP and WebSocket, in the order its routes were added: the index's list when
    there is no dashboard. The static files' mount and the index itself are left out."""
    paths: list[str] = []
    for route, path in _route_paths(app):
        if not isinstance(route, Mount) and path and path != "/" and path not in paths:
            paths.append(path)
    return paths


def _route_paths(app: FastAPI) -> Iterator[tuple[BaseRoute, str | None]]:
    """Each route of ``app`` with its full path, through the routers it includes."""
    try:
        from fastapi.routing import iter_route_contexts
    except ImportError:  # a FastAPI that copies an included router's routes into app.routes
        for route in app.routes:
            yield route, getattr(route, "path", None)
        return
    for context in iter_route_contexts(app.routes):
        yield context.original_route, context.path
