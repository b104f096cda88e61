"""HTTP and WebSocket API: thin handlers over the Service.

GET /tracks, /tracks/{id}, /health, /stats, /snapshot.jpg, /config, the OpenAPI
docs, and the WebSocket /ws/tracks (every update, plus track events). With a
token set, every endpoint needs ``Authorization: Bearer <token>`` (WebSocket
clients, which browsers cannot give headers, may pass ``?token=``).
"""

from __future__ import annotations

import asyncio
import hmac
import logging
from contextlib import asynccontextmanager
from pathlib import Path

import cv2
from fastapi import FastAPI, HTTPException, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles

from . import draw
from .daemon import Service

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent / "static"


def _authorized(header: str | None, query_token: str | None, token: str) -> bool:
    if not token:
        return True
    if header and header.startswith("Bearer ") and hmac.compare_digest(header[7:].encode(), token.encode()):
        return True
    return bool(query_token) and hmac.compare_digest(query_token.encode(), token.encode())


class BearerTokenMiddleware:
    """Pure ASGI: every HTTP request needs the token (WebSockets are checked in their handler)."""

    def __init__(self, app, token: str):
        self.app = app
        self.token = token

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http":
            headers = dict(scope.get("headers") or [])
            header = headers.get(b"authorization", b"").decode("latin-1") or None
            query = dict(p.split("=", 1) for p in scope.get("query_string", b"").decode().split("&") if "=" in p)
            if not _authorized(header, query.get("token"), self.token):
                response = JSONResponse({"detail": "missing or wrong bearer token"}, status_code=401, headers={"WWW-Authenticate": "Bearer"})
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)


def create_app(service: Service, token: str = "", manage_service: bool = True) -> FastAPI:
    """The API over ``service``; with ``manage_service`` the app starts and stops it."""

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        if manage_service:
            service.start()
        try:
            yield
        finally:
            if manage_service:
                service.stop()

    app = FastAPI(title="360-degree people-tracking appliance", version="0.1.0", lifespan=lifespan)
    app.state.service = service
    app.state.ws_dropped = 0

    if token:
        app.add_middleware(BearerTokenMiddleware, token=token)

    def latest():
        pub = service.published
        if pub is None:
            raise HTTPException(503, "no frame processed yet")
        return pub

    # Handlers that only read published state are async: no thread-pool hop per request.
    @app.get("/tracks", summary="The tracks of the latest processed frame")
    async def get_tracks():
        pub = service.published
        if pub is None:
            return JSONResponse({"frame": -1, "timestamp": None, "size": None, "detected": False, "tracks": []})
        return Response(pub.tracks_json, media_type="application/json")

    @app.get("/tracks/{track_id}", summary="One track of the latest processed frame")
    async def get_track(track_id: int):
        pub = latest()
        for t in pub.result.tracks:
            if t.id == track_id:
                return t.as_dict()
        raise HTTPException(404, f"no track {track_id} in frame {pub.result.index}")

    @app.get("/health", summary="Serving state, camera and detector")
    async def get_health():
        return service.health()

    @app.get("/stats", summary="Rates, skipped frames, stage times, budget, latency")
    async def get_stats():
        return {**service.stats(), "ws_dropped": app.state.ws_dropped}

    @app.get("/config", summary="The effective configuration")
    async def get_config():
        data = service.cfg.model_dump()
        if data["server"]["token"]:
            data["server"]["token"] = "***"
        return data

    @app.get("/snapshot.jpg", summary="The latest panorama with the tracks drawn", response_class=Response)
    def get_snapshot(raw: bool = False):
        """``raw=true``: the panorama alone (the dashboard draws the boxes itself)."""
        pub = latest()
        key = (pub.result.index, raw)
        cache = getattr(app.state, "snapshot", None)
        if cache and cache[0] == key:
            return Response(cache[1], media_type="image/jpeg")
        img = pub.image
        if not raw:
            img = img.copy()
            draw.draw_tracks(img, [t.id for t in pub.result.tracks], [t.box for t in pub.result.tracks])
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, service.cfg.server.snapshot_quality])
        if not ok:
            raise HTTPException(500, "JPEG encoding failed")
        app.state.snapshot = (key, buf.tobytes())
        return Response(app.state.snapshot[1], media_type="image/jpeg")

    @app.websocket("/ws/tracks")
    async def ws_tracks(ws: WebSocket):
        if not _authorized(ws.headers.get("authorization"), ws.query_params.get("token"), token):
            await ws.close(code=1008, reason="missing or wrong bearer token")
            return
        await ws.accept()
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[bytes] = asyncio.Queue(maxsize=service.cfg.server.ws_queue)

        def offer(message: bytes) -> None:  # on the event loop
            if queue.full():
                queue.get_nowait()  # this client is behind: it loses the oldest update
                app.state.ws_dropped += 1
            queue.put_nowait(message)

        def listener(message: bytes) -> None:  # on the processing thread: never blocks
            loop.call_soon_threadsafe(offer, message)

        async def receive_until_closed():
            try:
                while True:
                    await ws.receive_text()
            except (WebSocketDisconnect, RuntimeError):
                return

        service.add_listener(listener)
        closed = asyncio.create_task(receive_until_closed())
        try:
            while not closed.done():
                getter = asyncio.create_task(queue.get())
                done, _ = await asyncio.wait({getter, closed}, return_when=asyncio.FIRST_COMPLETED)
                if getter not in done:
                    getter.cancel()
                    break
                await ws.send_text(getter.result().decode())
        except (WebSocketDisconnect, RuntimeError, ConnectionError):
            pass
        finally:
            service.remove_listener(listener)
            closed.cancel()

    if STATIC_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/", include_in_schema=False)
    def index():
        page = STATIC_DIR / "index.html"
        if page.is_file():
            return FileResponse(page)
        return {"endpoints": ["/tracks", "/tracks/{id}", "/health", "/stats", "/snapshot.jpg", "/config", "/ws/tracks", "/docs"]}

    return app
