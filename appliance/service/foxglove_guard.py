"""The Foxglove server's front door: each WebSocket handshake checked (Origin, Host, token, a client cap), then relayed.

foxglove-sdk's server offers no connect callback, no access to the handshake's headers or query
and no way to refuse one client, so the checks stand in front of it: this guard listens on
``foxglove.host:port`` and the SDK's server on a loopback port of its own.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
import time

from .access import authorized, header, host_of, origin_allowed

log = logging.getLogger("appliance.service.foxglove")

#: why a client was refused: a foreign Origin (403), a page's own origin on a host name not answered (403: DNS
#: rebinding), a missing or wrong token (401), max_clients or PENDING_MAX reached (503), no WebSocket handshake (400)
REFUSALS = ("origin", "host", "token", "full", "handshake")
_STATUS = {"origin": "403 Forbidden", "host": "403 Forbidden", "token": "401 Unauthorized", "full": "503 Service Unavailable"}
_DETAIL = {
    "origin": "Origin not allowed (server.allowed_origins)",
    "host": "unknown Host header (server.allowed_hosts)",
    "token": "missing or wrong bearer token",
    "full": "too many clients (foxglove.max_clients)",
    "handshake": "not a WebSocket handshake",
}
#: a handshake's request: at most this many bytes, in at most this many seconds (a stalled one holds a slot)
HANDSHAKE_BYTES = 16384
HANDSHAKE_S = 10.0
#: connections still in their handshake at once; one more is refused at once ("full")
PENDING_MAX = 64
#: read from either side at a time; with the streams' own buffers it bounds what the relay holds per client, so a
#: slow client's backlog stays in the SDK's queue, where foxglove.message_backlog bounds it
CHUNK = 65536
#: how long the SDK's server may take to close its clients before the guard cuts their connections
STOP_GRACE_S = 2.0
#: a refusal is logged at most this often per reason (a client retrying in a loop would fill the journal)
LOG_EVERY_S = 10.0


class HandshakeGuard:
    """``host:port`` for the Foxglove clients: checks each WebSocket handshake, then relays it to the SDK's port.

    The checks are the API WebSocket's (security.py): a browser's Origin must be listed in server.allowed_origins
    or be the page's own origin on a host name the appliance answers to (server.allowed_hosts: the SDK serves no
    page, so that is otherwise only a DNS-rebinding page); no Origin is not a browser. Then the token
    (``Authorization: Bearer`` or ``?token=``), then ``max_clients``. A refused client gets an HTTP status and the
    connection closed, before the SDK sees it. The relay runs on an asyncio loop of its own thread.
    """

    def __init__(self, host: str, port: int, token: str, allowed_origins: list[str], allowed_hosts: set[str], max_clients: int):
        self.token = token
        self.allowed_origins = list(allowed_origins)
        self.listed = {o.rstrip("/") for o in allowed_origins}
        self.any_host = "*" in allowed_hosts
        self.hosts = allowed_hosts
        self.max_clients = max_clients
        self.refused: dict[str, int] = dict.fromkeys(REFUSALS, 0)
        self.active = 0  # relayed connections open
        self._pending = 0
        self._logged: dict[str, float] = {}
        self._upstream = 0
        self._sock = _listen(host, port)
        self.port = self._sock.getsockname()[1]
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping: asyncio.Event | None = None
        self._tasks: set[asyncio.Task] = set()
        self._started = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="foxglove-guard", daemon=True)

    def start(self, upstream_port: int) -> None:
        self._upstream = upstream_port
        self._thread.start()
        if not self._started.wait(10.0) or self._stopping is None:
            raise RuntimeError("the Foxglove handshake guard did not start")

    def close(self, timeout: float = 5.0) -> None:
        loop, stopping = self._loop, self._stopping
        if loop is not None and stopping is not None and self._thread.is_alive():
            loop.call_soon_threadsafe(stopping.set)
            self._thread.join(timeout)
        else:
            self._sock.close()

    # -- the guard's thread --------------------------------------------------------------------------------
    def _serve(self) -> None:
        loop = asyncio.new_event_loop()
        try:
            loop.run_until_complete(self._main(loop))
        except Exception as exc:  # no client can connect any more: said once, the daemon goes on
            log.warning("foxglove server: the handshake guard stopped: %s", exc)
        finally:
            loop.close()
            self._sock.close()
            self._started.set()  # start() waits no longer for a guard that failed

    async def _main(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        server = await asyncio.start_server(self._client, sock=self._sock, limit=HANDSHAKE_BYTES)
        self._stopping = asyncio.Event()
        self._started.set()
        await self._stopping.wait()
        server.close()
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._tasks.add(task)
        try:
            if self._pending >= PENDING_MAX:
                await self._refuse(writer, "full", None)
                return
            self._pending += 1
            try:
                head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HANDSHAKE_S)
            except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, asyncio.TimeoutError, ConnectionError, ValueError):
                await self._refuse(writer, "handshake", None)
                return
            finally:
                self._pending -= 1
            scope = handshake_scope(head)
            reason = "handshake" if scope is None else self.refusal(scope)
            if reason is not None:
                await self._refuse(writer, reason, scope)
                return
            self.active += 1
            try:
                await self._relay(head, reader, writer)
            finally:
                self.active -= 1
        except (ConnectionError, OSError):
            pass  # the client went away mid-way: nothing to tell it
        except asyncio.CancelledError:
            pass  # the guard is closing (asyncio's streams would log a cancelled handler as an error)
        finally:
            writer.close()
            if task is not None:
                self._tasks.discard(task)

    def refusal(self, scope: dict) -> str | None:
        """Why this handshake is refused (one of REFUSALS), or None."""
        origin = header(scope, b"origin")
        if origin is not None and origin.rstrip("/") not in self.listed:
            if not origin_allowed(scope, self.allowed_origins):
                return "origin"
            if not self.any_host and host_of(header(scope, b"host") or "") not in self.hosts:
                return "host"
        if not authorized(scope, self.token):
            return "token"
        if self.active >= self.max_clients:
            return "full"
        return None

    async def _refuse(self, writer: asyncio.StreamWriter, reason: str, scope: dict | None) -> None:
        self.refused[reason] += 1
        now = time.monotonic()
        if now - self._logged.get(reason, -LOG_EVERY_S) >= LOG_EVERY_S:
            self._logged[reason] = now
            origin = header(scope, b"origin") if scope is not None else None
            peer = writer.get_extra_info("peername")
            log.info("foxglove server: refused a client from %s (Origin %r): %s", peer and peer[0], origin, _DETAIL[reason])
        body = (_DETAIL[reason] + "\n").encode()
        extra = "WWW-Authenticate: Bearer\r\n" if reason == "token" else ""
        head = (
            f"HTTP/1.1 {_STATUS.get(reason, '400 Bad Request')}\r\nContent-Type: text/plain\r\n"
            f"Content-Length: {len(body)}\r\n{extra}Connection: close\r\n\r\n"
        )
        try:
            writer.write(head.encode() + body)
            await asyncio.wait_for(writer.drain(), 2.0)
        except (ConnectionError, OSError, asyncio.TimeoutError):
            pass

    async def _relay(self, head: bytes, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self._upstream)
        up_writer.write(head)  # untouched: the SDK answers the handshake itself
        to_sdk = asyncio.ensure_future(_pipe(reader, up_writer))
        to_client = asyncio.ensure_future(_pipe(up_reader, writer))
        try:
            done, _ = await asyncio.wait({to_sdk, to_client}, return_when=asyncio.FIRST_COMPLETED)
            if to_client not in done:  # the client closed: the SDK's close frame, if any, still reaches it
                await asyncio.wait({to_client}, timeout=2.0)
        finally:
            for t in (to_sdk, to_client):
                t.cancel()
            await asyncio.gather(to_sdk, to_client, return_exceptions=True)
            up_writer.close()


async def _pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
    try:
        while data := await src.read(CHUNK):
            dst.write(data)
            await dst.drain()  # a slow reader holds this side up, so nothing piles up here
        if dst.can_write_eof():
            dst.write_eof()
    except (ConnectionError, OSError):
        pass


def _listen(host: str, port: int) -> socket.socket:
    family, _, _, _, address = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)[0]
    return socket.create_server(address[:2], family=family)


def handshake_scope(head: bytes) -> dict | None:
    """A request head as the few ASGI scope keys security.py reads (``headers``, ``query_string``); None when it is
    not a WebSocket upgrade (GET with ``Upgrade: websocket``)."""
    lines = head.decode("latin-1").split("\r\n")
    parts = lines[0].split(" ")
    if len(parts) != 3 or parts[0] != "GET" or not parts[2].startswith("HTTP/1."):
        return None
    headers = []
    for line in lines[1:]:
        if not line:
            continue
        name, sep, value = line.partition(":")
        if not sep:
            return None
        headers.append((name.strip().lower().encode("latin-1"), value.strip().encode("latin-1")))
    scope = {"headers": headers, "query_string": parts[1].partition("?")[2].encode("latin-1")}
    if "websocket" not in (header(scope, b"upgrade") or "").lower():
        return None
    return scope
