"""WebSocket /ws/tracks: every update, with its track events; a slow client loses its oldest updates, never the loop's time."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from ..access import authorized, origin_allowed
from ..loop import Service

log = logging.getLogger(__name__)

router = APIRouter(tags=["live"])


class Broadcast:
    """One listener on the service for every WebSocket client: each update crosses to the event loop once, is decoded
    once, and is put in each client's bounded queue (a client that is behind loses its oldest update)."""

    def __init__(self, service: Service, loop: asyncio.AbstractEventLoop, queue_size: int, on_drop: Callable[[], None]):
        self.service, self.loop, self.queue_size, self.on_drop = service, loop, queue_size, on_drop
        self.queues: set[asyncio.Queue[str]] = set()
        self._listening = False

    def _listener(self, message: bytes) -> None:  # on the processing thread: never blocks
        self.loop.call_soon_threadsafe(self._fan_out, message)

    def _fan_out(self, message: bytes) -> None:  # on the event loop
        text = message.decode()
        for queue in self.queues:
            if queue.full():
                queue.get_nowait()
                self.on_drop()
            queue.put_nowait(text)

    def join(self) -> asyncio.Queue[str]:
        queue: asyncio.Queue[str] = asyncio.Queue(maxsize=self.queue_size)
        self.queues.add(queue)
        if not self._listening:
            self.service.add_listener(self._listener, lambda: len(self.queues))
            self._listening = True
        return queue

    def leave(self, queue: asyncio.Queue[str]) -> None:
        self.queues.discard(queue)
        if not self.queues and self._listening:
            self.service.remove_listener(self._listener)
            self._listening = False


def _broadcast(app, service: Service) -> Broadcast:
    broadcast = getattr(app.state, "broadcast", None)
    if broadcast is None or broadcast.service is not service or broadcast.loop is not asyncio.get_running_loop():

        def dropped() -> None:
            app.state.ws_dropped += 1

        broadcast = app.state.broadcast = Broadcast(service, asyncio.get_running_loop(), service.cfg.server.ws_queue, dropped)
    return broadcast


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

    async def send_updates(queue: asyncio.Queue[str]) -> None:
        try:
            while True:
                await ws.send_text(await queue.get())
        except (WebSocketDisconnect, RuntimeError, ConnectionError):
            return

    broadcast = _broadcast(app, service)
    queue = broadcast.join()
    # two tasks for the client's life (not one per update): whichever ends first ends the other
    tasks = {asyncio.create_task(receive_until_closed()), asyncio.create_task(send_updates(queue))}
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        broadcast.leave(queue)
        for task in tasks:
            task.cancel()
