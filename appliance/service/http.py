"""uvicorn's HTTP protocol with bounds: header size, a deadline for the headers, a cap on open connections.

uvicorn's httptools protocol keeps every header a client sends and waits for
them as long as the client likes; a flood of huge or trickled headers then costs
memory and sockets before any authentication. Here a request whose header block
passes ``max_header_bytes`` gets 431 and the connection is closed, one whose headers
are not complete within ``header_timeout_s`` is closed, and beyond ``max_connections``
the oldest idle connection (no request in progress) is closed to make room, so
descriptors stay free for the camera and a flood of idle sockets cannot lock out
a client that sends its request.
"""

from __future__ import annotations

import asyncio
import logging
import resource
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

log = logging.getLogger(__name__)

#: descriptors kept free for the camera, model files, the log and systemd's socket
FD_RESERVE = 64


def raise_fd_limit() -> int:
    """Raise the soft limit of open files to the hard one (systemd's default soft limit is 1024); returns it."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and soft < hard:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
            soft = hard
        except (ValueError, OSError) as exc:
            log.info("cannot raise the open-files limit above %d: %s", soft, exc)
    return soft


def connection_cap(limit_concurrency: int, fd_limit: int) -> int:
    """Connections served at once: the configured limit, below the descriptor limit less a reserve."""
    return max(8, min(limit_concurrency, fd_limit - FD_RESERVE))


def bounded_protocol(max_header_bytes: int, header_timeout_s: float, max_connections: int) -> type[HttpToolsProtocol]:
    """An HttpToolsProtocol subclass with the given bounds (uvicorn takes the class as ``http=``)."""

    class BoundedHttpToolsProtocol(HttpToolsProtocol):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self._header_bytes = 0
            self._refused = False
            self._busy = False  # a request is being answered
            self._deadline: asyncio.TimerHandle | None = None
            self._opened_at = 0.0

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._opened_at = self.loop.time()
            if len(self.connections) > max_connections:
                idle = [c for c in self.connections if isinstance(c, BoundedHttpToolsProtocol) and c is not self and not c._busy]
                victim = min(idle, key=lambda c: c._opened_at) if idle else self
                victim._refused = True
                victim.transport.abort()  # the descriptor is freed now, not after a timeout
                if victim is self:
                    return
            self._arm()

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

        def data_received(self, data: bytes) -> None:
            if self._refused:
                return
            super().data_received(data)

        def _arm(self) -> None:
            self._disarm()
            self._deadline = self.loop.call_later(header_timeout_s, self._too_slow)

        def _disarm(self) -> None:
            if self._deadline is not None:
                self._deadline.cancel()
                self._deadline = None

        def _too_slow(self) -> None:
            self._deadline = None
            if not self._refused and not self.transport.is_closing():
                self._refused = True
                self.transport.close()

        def _count(self, n: int) -> bool:
            self._header_bytes += n
            if self._header_bytes <= max_header_bytes:
                return True
            if not self._refused:
                self._refused = True
                self._disarm()
                self.transport.write(b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\nconnection: close\r\n\r\n")
                self.transport.close()
            return False

        def on_message_begin(self) -> None:
            super().on_message_begin()
            self._header_bytes = 0
            if self._deadline is None:
                self._arm()

        def on_url(self, url: bytes) -> None:
            if self._count(len(url)) and not self._refused:
                super().on_url(url)

        def on_header(self, name: bytes, value: bytes) -> None:
            if self._count(len(name) + len(value) + 4) and not self._refused:
                super().on_header(name, value)

        def on_headers_complete(self) -> None:
            self._disarm()
            if self._refused:
                return
            self._busy = True
            super().on_headers_complete()

        def on_response_complete(self) -> None:
            self._busy = False
            super().on_response_complete()
            # between requests the keep-alive timeout governs; the next request re-arms the deadline

    return BoundedHttpToolsProtocol
