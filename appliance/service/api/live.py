"""WebSocket /ws/tracks: every update, with its track events; a slow client loses its oldest updates, never the loop's time."""

from __future__ import annotations

import asyncio
import logging

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from ..loop import Service
from .security import authorized, origin_allowed

log = logging.getLogger(__name__)

router = APIRouter(tags=["live"])


@router.websocket("/ws/tracks")
async def ws_tracks(ws: WebSocket) -> None:
    app = ws.app
    service: Service = app.state.service
    if not origin_allowed(ws.scope, app.state.allowed_origins):
        app.state.ws_refused += 1
        await ws.close(code=1008, reason="cross-origin WebSocket refused (server.allowed_origins)")
        return
    if not authorized(ws.scope, app.state.token):
        app.state.ws_refused += 1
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

    async def receive_until_closed() -> None:
        """Clients only listen: a binary frame is closed with 1003 (unsupported data), as RFC 6455 says."""
        try:
            while True:
                message = await ws.receive()
                if message["type"] == "websocket.disconnect":
                    return
                if message.get("bytes") is not None:
                    await ws.close(code=1003, reason="binary frames are not accepted")
                    return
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
