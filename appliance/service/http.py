"""uvicorn's HTTP protocol with bounds: header and body size, deadlines for both, a cap on open connections.

uvicorn's httptools protocol keeps every header a client sends and waits for
them as long as the client likes; a flood of huge or trickled headers then costs
memory and sockets before any authentication. Here a request whose header block
passes ``max_header_bytes`` gets 431 and the connection is closed, one whose headers
are not complete within ``header_timeout_s`` is closed, and beyond ``max_connections``
the oldest idle connection (no request in progress) is closed to make room, so
descriptors stay free for the camera and a flood of idle sockets cannot lock out
a client that sends its request. A body gets the same two bounds: a ``Content-Length``
over ``max_body_bytes`` is answered 413 before a byte of it is read, a chunked body is
cut with 413 where it passes the cap, and a body not complete within ``body_timeout_s``
of its headers closes the connection (a half-sent body holds a slot that counts against
``limit_concurrency`` for as long as the client likes).

Its transport is wrapped in ``CoalescedWrites``, so that an answer's headers and body leave in one send.

The bounds subclass uvicorn's ``httptools_impl.HttpToolsProtocol``, which is not
public API. This module is the one place that names it; ``PROTOCOL_HOOKS`` and
``PROTOCOL_ATTRIBUTES`` list what the subclass relies on, and
:func:`protocol_mismatches` says what of that a uvicorn lacks. The daemon refuses
to start on such a uvicorn rather than serve without its bounds. pyproject.toml
pins the uvicorn range tested; tests/test_http.py checks the protocol's shape and
each bound on it, tests/test_security.py the bounds on a real server.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
import resource
from typing import Any

import uvicorn
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from ..errors import ApplianceError

log = logging.getLogger(__name__)

#: The methods of ``HttpToolsProtocol`` the bounds override and call through ``super()``, with the arguments
#: they are given: the asyncio protocol's, and the httptools parser's callbacks (the parser is built with the
#: protocol itself as its callback object, so an override is what the parser calls).
PROTOCOL_HOOKS: dict[str, tuple[str, ...]] = {
    "connection_made": ("transport",),
    "connection_lost": ("exc",),
    "data_received": ("data",),
    "on_message_begin": (),
    "on_url": ("url",),
    "on_header": ("name", "value"),
    "on_headers_complete": (),
    "on_body": ("body",),
    "on_message_complete": (),
    "on_response_complete": (),
}
#: The attributes a protocol has once its connection is made: its event loop, the server's set of
#: open connections (shared by every protocol) and its transport.
PROTOCOL_ATTRIBUTES = ("loop", "connections", "transport")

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


def protocol_mismatches(base: type = HttpToolsProtocol) -> list[str]:
    """What of ``PROTOCOL_HOOKS`` the class ``base`` lacks or takes other arguments for (empty: all there)."""
    wrong: list[str] = []
    for name, params in PROTOCOL_HOOKS.items():
        hook = getattr(base, name, None)
        if not callable(hook):
            wrong.append(f"{name}() is gone")
            continue
        try:
            inspect.signature(hook).bind(None, *params)  # None: self
        except TypeError:
            wrong.append(f"{name}({', '.join(params)}) is now {name}{inspect.signature(hook)}")
        except ValueError:  # no signature to read (a builtin): trust it
            pass
    return wrong


def instance_mismatches(protocol: object) -> list[str]:
    """What of ``PROTOCOL_ATTRIBUTES`` a protocol whose connection is made lacks (empty: all there)."""
    return [f"no attribute {name!r}" for name in PROTOCOL_ATTRIBUTES if not hasattr(protocol, name)]


def check_protocol(base: type = HttpToolsProtocol) -> None:
    """ApplianceError, naming each difference, when ``base`` is not the protocol the bounds were written for."""
    wrong = protocol_mismatches(base)
    if wrong:
        raise ApplianceError(
            f"uvicorn {uvicorn.__version__}: {base.__module__}.{base.__qualname__} is not what the HTTP bounds subclass "
            f"({'; '.join(wrong)}); install a uvicorn in the range pyproject.toml pins"
        )


class CoalescedWrites:
    """A connection's transport whose writes in one turn of the event loop leave as one send.

    uvicorn writes a response's status line and headers, then its body, each straight to the socket: two sends,
    two segments and two wake-ups of the client for every answer. Held until the end of the turn, they go out
    together. ``close`` and ``write_eof`` send what is held first; ``abort`` drops it, as a transport's abort
    does. Everything else is the transport's own.
    """

    def __init__(self, transport: asyncio.Transport, loop: asyncio.AbstractEventLoop):
        self.transport = transport
        self._loop = loop
        self._held: list[bytes] = []

    def write(self, data: bytes | bytearray | memoryview) -> None:
        if not data:
            return
        if not self._held:
            self._loop.call_soon(self.flush)
        self._held.append(bytes(data))

    def writelines(self, lines: Any) -> None:
        for data in lines:
            self.write(data)

    def flush(self) -> None:
        """Send what is held (nothing when the connection is closing: the peer is gone)."""
        if not self._held:
            return
        data = self._held[0] if len(self._held) == 1 else b"".join(self._held)
        self._held.clear()
        if not self.transport.is_closing():
            self.transport.write(data)

    def close(self) -> None:
        self.flush()
        self.transport.close()

    def write_eof(self) -> None:
        self.flush()
        self.transport.write_eof()

    def abort(self) -> None:
        self._held.clear()
        self.transport.abort()

    def get_write_buffer_size(self) -> int:
        return self.transport.get_write_buffer_size() + sum(len(d) for d in self._held)

    def __getattr__(self, name: str) -> Any:  # is_closing, get_extra_info, pause_reading, set_protocol, ...
        return getattr(self.transport, name)


class BoundedHttpToolsProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with the module's bounds; ``bounded_protocol`` makes a subclass with their values."""

    # set by bounded_protocol, from [server]
    max_header_bytes: int
    header_timeout_s: float
    max_connections: int
    max_body_bytes: int
    body_timeout_s: float

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._header_bytes = 0
        self._refused = False
        self._busy = False  # a request is being answered
        self._deadline: asyncio.TimerHandle | None = None
        self._opened_at = 0.0
        self._declared_length: int | None = None  # the request's Content-Length
        self._chunked = False
        self._body_bytes = 0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        # a WebSocket upgrade hands this transport on: its frames are coalesced the same way
        super().connection_made(CoalescedWrites(transport, self.loop))  # type: ignore[arg-type]
        self._opened_at = self.loop.time()
        if len(self.connections) > self.max_connections:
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

    def _arm(self, timeout_s: float | None = None) -> None:
        self._disarm()
        self._deadline = self.loop.call_later(self.header_timeout_s if timeout_s is None else timeout_s, self._too_slow)

    def _disarm(self) -> None:
        if self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None

    def _too_slow(self) -> None:
        self._deadline = None
        if not self._refused and not self.transport.is_closing():
            self._refused = True
            self.transport.close()

    def _refuse(self, status_line: bytes, answer: bool = True) -> None:
        """Answer ``status_line`` with no body (unless ``answer`` is false) and close: what follows is not read."""
        if self._refused:
            return
        self._refused = True
        self._disarm()
        if answer:
            self.transport.write(b"HTTP/1.1 " + status_line + b"\r\ncontent-length: 0\r\nconnection: close\r\n\r\n")
        self.transport.close()

    def _count(self, n: int) -> bool:
        self._header_bytes += n
        if self._header_bytes <= self.max_header_bytes:
            return True
        self._refuse(b"431 Request Header Fields Too Large")
        return False

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._header_bytes = 0
        self._declared_length = None
        self._chunked = False
        self._body_bytes = 0
        if self._deadline is None:
            self._arm()

    def on_url(self, url: bytes) -> None:
        if self._count(len(url)) and not self._refused:
            super().on_url(url)

    def on_header(self, name: bytes, value: bytes) -> None:
        if self._count(len(name) + len(value) + 4) and not self._refused:
            lower = name.lower()
            if lower == b"content-length" and value.strip().isdigit():  # httptools refuses a malformed one itself
                self._declared_length = int(value)
            elif lower == b"transfer-encoding" and b"chunked" in value.lower():
                self._chunked = True
            super().on_header(name, value)

    def on_headers_complete(self) -> None:
        self._disarm()
        if self._refused:
            return
        if self._declared_length is not None and self._declared_length > self.max_body_bytes:
            self._refuse(b"413 Content Too Large")  # before the app sees it, and before any of the body is read
            return
        self._busy = True
        super().on_headers_complete()
        if self._chunked or (self._declared_length or 0) > 0:
            self._arm(self.body_timeout_s)  # the body's deadline: on_message_complete disarms it

    # a refused request has no cycle to take its body or its end: uvicorn's would fail, and answer 400 after the 431
    def on_body(self, body: bytes) -> None:
        if self._refused:
            return
        self._body_bytes += len(body)
        if self._body_bytes > self.max_body_bytes:  # a chunked body past the cap (a Content-Length one was refused above)
            cycle = getattr(self, "cycle", None)
            # the app has not answered yet (it waits for the body): 413; otherwise only the close
            self._refuse(b"413 Content Too Large", answer=not getattr(cycle, "response_started", False))
            return
        super().on_body(body)

    def on_message_complete(self) -> None:
        if not self._refused:
            self._disarm()
            super().on_message_complete()

    def on_response_complete(self) -> None:
        self._busy = False
        super().on_response_complete()
        # between requests the keep-alive timeout governs; the next request re-arms the deadline


def bounded_protocol(
    max_header_bytes: int,
    header_timeout_s: float,
    max_connections: int,
    max_body_bytes: int = 65536,
    body_timeout_s: float = 10.0,
) -> type[HttpToolsProtocol]:
    """A ``BoundedHttpToolsProtocol`` with the given bounds (uvicorn takes the class as ``http=``).

    ApplianceError when the installed uvicorn's protocol lacks what the subclass relies on (:func:`check_protocol`).
    """
    check_protocol()
    bounds = {
        "max_header_bytes": max_header_bytes,
        "header_timeout_s": header_timeout_s,
        "max_connections": max_connections,
        "max_body_bytes": max_body_bytes,
        "body_timeout_s": body_timeout_s,
    }
    return type("BoundedHttpToolsProtocol", (BoundedHttpToolsProtocol,), bounds)
