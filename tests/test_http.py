"""The HTTP bounds and the private uvicorn protocol they subclass: its shape, the pinned range, the bounds unit by unit.

The bounds subclass ``uvicorn.protocols.http.httptools_impl.HttpToolsProtocol``, which uvicorn
may change in any release: these tests fail, naming what changed, when it does. Run them
(and the real-server ones in tests/test_security.py) on every uvicorn upgrade before moving
pyproject.toml's pin.
"""

from __future__ import annotations

import asyncio
import importlib.metadata
import re
from pathlib import Path

import pytest
import uvicorn
from packaging.requirements import Requirement
from uvicorn.server import ServerState

from appliance.config import tomllib
from appliance.devkit.process import wait_until
from appliance.errors import ApplianceError
from appliance.service import http

PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"


def uvicorn_requirement() -> Requirement:
    deps = tomllib.loads(PYPROJECT.read_text())["project"]["dependencies"]
    (req,) = [Requirement(d) for d in deps if re.match(r"uvicorn\b", d)]
    return req


def test_the_installed_uvicorn_is_in_the_pinned_range():
    req = uvicorn_requirement()
    installed = importlib.metadata.version("uvicorn")
    assert any(s.operator == "<" for s in req.specifier), f"pyproject.toml's {req} has no upper bound: pin the tested range"
    assert req.specifier.contains(installed, prereleases=True), (
        f"uvicorn {installed} is outside pyproject.toml's tested range {req.specifier}: the HTTP bounds subclass its private "
        "httptools protocol, so run tests/test_http.py and tests/test_security.py with it, then move the pin"
    )


def test_the_private_protocol_has_what_the_bounds_rely_on():
    wrong = http.protocol_mismatches()
    assert not wrong, (
        f"uvicorn {uvicorn.__version__} changed HttpToolsProtocol, which appliance/service/http.py subclasses: {'; '.join(wrong)}"
    )
    http.check_protocol()


def test_a_changed_protocol_is_refused_naming_each_change():
    class Changed(asyncio.Protocol):
        def connection_made(self, transport, extra): ...

        def on_url(self, url): ...

    wrong = http.protocol_mismatches(Changed)
    assert "on_header() is gone" in wrong and "on_headers_complete() is gone" in wrong
    assert any(w.startswith("connection_made(transport) is now") for w in wrong)
    assert not any(w.startswith("on_url") for w in wrong)
    with pytest.raises(ApplianceError, match=r"uvicorn .*on_header\(\) is gone.*range pyproject.toml pins"):
        http.check_protocol(Changed)


class FakeTransport(asyncio.Transport):
    """What a protocol is given by the event loop, recording what it is told."""

    def __init__(self, port: int = 50000):
        super().__init__()
        self.port, self.written, self.closed, self.aborted = port, b"", False, False
        self.writes = 0  # sends: write calls

    def get_extra_info(self, name, default=None):
        return {"peername": ("127.0.0.1", self.port), "sockname": ("127.0.0.1", 8080)}.get(name, default)

    def write(self, data) -> None:
        if self.closed:
            raise RuntimeError("write after close")
        self.written += bytes(data)
        self.writes += 1

    def close(self) -> None:
        self.closed = True

    def abort(self) -> None:
        self.aborted = self.closed = True

    def is_closing(self) -> bool:
        return self.closed

    def get_write_buffer_size(self) -> int:
        return 0

    def pause_reading(self) -> None: ...

    def resume_reading(self) -> None: ...


async def ok_app(scope, receive, send):
    await send({"type": "http.response.start", "status": 200, "headers": [(b"content-length", b"2")]})
    await send({"type": "http.response.body", "body": b"ok"})


def connect(cls, state: ServerState, port: int = 50000):
    config = uvicorn.Config(ok_app, log_level="warning", lifespan="off")
    proto = cls(config=config, server_state=state, app_state={}, _loop=asyncio.get_running_loop())
    transport = FakeTransport(port)
    proto.connection_made(transport)
    return proto, transport


def run(coro):
    return asyncio.run(coro)


def test_a_connected_protocol_has_the_attributes_and_serves_through_the_overrides():
    async def go():
        state = ServerState()
        proto, transport = connect(http.bounded_protocol(4096, 5.0, 16), state)
        assert http.instance_mismatches(proto) == [], f"uvicorn {uvicorn.__version__}: {http.instance_mismatches(proto)}"
        assert proto.connections is state.connections and proto in state.connections and proto.transport.transport is transport
        proto.data_received(b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n")  # the parser calls the overrides, then the app runs
        for _ in range(50):
            if b"ok" in transport.written:
                break
            await asyncio.sleep(0.01)
        assert transport.written.startswith(b"HTTP/1.1 200") and transport.written.endswith(b"ok")
        assert transport.writes == 1  # the status line, the headers and the body in one send
        proto.connection_lost(None)
        assert proto not in state.connections

    run(go())


def test_writes_in_one_turn_leave_as_one_and_a_close_sends_what_is_held_first():
    async def go():
        loop = asyncio.get_running_loop()
        transport = FakeTransport()
        coalesced = http.CoalescedWrites(transport, loop)
        coalesced.write(b"HTTP/1.1 200 OK\r\n\r\n")
        coalesced.writelines([b"o", bytearray(b"k"), b""])
        assert transport.writes == 0 and coalesced.get_write_buffer_size() == len(b"HTTP/1.1 200 OK\r\n\r\nok")
        await asyncio.sleep(0)
        assert transport.writes == 1 and transport.written == b"HTTP/1.1 200 OK\r\n\r\nok"
        coalesced.write(b"bye")
        coalesced.close()  # not lost to the close, nor written after it
        assert transport.written.endswith(b"bye") and transport.closed and transport.writes == 2
        await asyncio.sleep(0)
        assert transport.writes == 2
        aborted = http.CoalescedWrites(FakeTransport(), loop)
        aborted.write(b"half an answer")
        aborted.abort()  # an abort drops what is not sent, as the transport's own does
        await asyncio.sleep(0)
        assert aborted.transport.written == b"" and aborted.transport.aborted
        assert coalesced.get_extra_info("sockname") == ("127.0.0.1", 8080)  # the rest is the transport's

    run(go())


def test_a_websocket_upgrade_sends_each_message_once_through_the_coalesced_transport():
    """A real server: uvicorn hands the connection's transport to its WebSocket protocol on the upgrade."""
    import threading

    import websockets.sync.client as ws_client

    async def app(scope, receive, send):
        if scope["type"] == "websocket":
            await receive()
            await send({"type": "websocket.accept"})
            for i in range(3):
                await send({"type": "websocket.send", "text": f"m{i}"})
            await send({"type": "websocket.close", "code": 1000})

    protocol = http.bounded_protocol(4096, 5.0, 16)
    config = uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="off", ws="websockets-sansio", http=protocol)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        assert wait_until(lambda: server.started and server.servers, 10, 0.02)
        port = server.servers[0].sockets[0].getsockname()[1]
        with ws_client.connect(f"ws://127.0.0.1:{port}/") as ws:
            got = [ws.recv(timeout=5) for _ in range(3)]
        assert got == ["m0", "m1", "m2"]
    finally:
        server.should_exit = True
        thread.join(10)


def test_a_header_block_past_the_bound_gets_431_and_a_close():
    async def go():
        proto, transport = connect(http.bounded_protocol(1024, 5.0, 16), ServerState())
        proto.data_received(b"GET / HTTP/1.1\r\nHost: x\r\n" + b"X-Pad: " + b"a" * 2000 + b"\r\n\r\n")
        assert transport.written.startswith(b"HTTP/1.1 431") and transport.closed
        assert transport.written.count(b"HTTP/1.1") == 1  # the only answer: no 400 for the body-less end of the refused request
        proto.data_received(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")  # nothing more is read
        await asyncio.sleep(0.05)
        assert transport.written.count(b"HTTP/1.1") == 1

    run(go())


def test_headers_not_complete_by_the_deadline_close_the_connection():
    async def go():
        proto, transport = connect(http.bounded_protocol(4096, 0.05, 16), ServerState())
        proto.data_received(b"GET / HTTP/1.1\r\nHost: x\r\n")
        await asyncio.sleep(0.15)
        assert transport.closed and transport.written == b""

    run(go())


def test_beyond_the_cap_the_oldest_idle_connection_is_closed():
    async def go():
        cls, state = http.bounded_protocol(4096, 5.0, 2), ServerState()
        (first, t1), (second, t2) = connect(cls, state, 1), connect(cls, state, 2)
        await asyncio.sleep(0.01)
        third, t3 = connect(cls, state, 3)
        assert t1.aborted and not t2.aborted and not t3.aborted
        first.connection_lost(None)
        assert state.connections == {second, third}

    run(go())


def test_the_connection_cap_keeps_descriptors_in_reserve():
    assert http.connection_cap(1000, 1024) == 1024 - http.FD_RESERVE
    assert http.connection_cap(100, 100_000) == 100
    assert http.connection_cap(100, 10) == 8  # never fewer than a handful


async def echo_length_app(scope, receive, send):
    """Reads the whole body, answers its length: what a JSON endpoint does before it parses."""
    size, more = 0, True
    while more:
        message = await receive()
        if message["type"] == "http.disconnect":
            return
        size += len(message.get("body", b""))
        more = message.get("more_body", False)
    body = str(size).encode()
    await send({"type": "http.response.start", "status": 200, "headers": [(b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def connect_app(cls, app, state: ServerState):
    config = uvicorn.Config(app, log_level="warning", lifespan="off")
    proto = cls(config=config, server_state=state, app_state={}, _loop=asyncio.get_running_loop())
    transport = FakeTransport()
    proto.connection_made(transport)
    return proto, transport


async def written(transport: FakeTransport, needle: bytes, timeout_s: float = 2.0) -> None:
    deadline = asyncio.get_running_loop().time() + timeout_s
    while needle not in transport.written and asyncio.get_running_loop().time() < deadline:
        await asyncio.sleep(0.01)


def test_a_content_length_past_the_cap_gets_413_before_the_body_is_read():
    async def go():
        cls = http.bounded_protocol(4096, 5.0, 16, max_body_bytes=1024, body_timeout_s=5.0)
        proto, transport = connect_app(cls, echo_length_app, ServerState())
        proto.data_received(b"POST /ego HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 67108864\r\n\r\n")
        assert transport.written.startswith(b"HTTP/1.1 413") and transport.closed
        proto.data_received(b"x" * 65536)  # what the client goes on sending is not read, nor answered again
        await asyncio.sleep(0.05)
        assert transport.written.count(b"HTTP/1.1") == 1

    run(go())


def test_a_body_within_the_cap_reaches_the_app():
    async def go():
        cls = http.bounded_protocol(4096, 5.0, 16, max_body_bytes=1024, body_timeout_s=5.0)
        proto, transport = connect_app(cls, echo_length_app, ServerState())
        proto.data_received(b"POST /ego HTTP/1.1\r\nHost: x\r\nContent-Length: 1000\r\n\r\n" + b"x" * 1000)
        await written(transport, b"1000")
        assert transport.written.startswith(b"HTTP/1.1 200") and transport.written.endswith(b"1000")

    run(go())


def test_a_chunked_body_is_cut_at_the_cap_with_413():
    async def go():
        cls = http.bounded_protocol(4096, 5.0, 16, max_body_bytes=1024, body_timeout_s=5.0)
        proto, transport = connect_app(cls, echo_length_app, ServerState())
        proto.data_received(b"POST /ego HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n\r\n")
        for _ in range(3):
            proto.data_received(b"200\r\n" + b"x" * 512 + b"\r\n")
        await asyncio.sleep(0.05)
        assert transport.written.startswith(b"HTTP/1.1 413") and transport.closed
        assert transport.written.count(b"HTTP/1.1") == 1  # the app, told of the disconnect, answers nothing after it

    run(go())


def test_a_body_not_complete_by_its_deadline_closes_the_connection():
    async def go():
        state = ServerState()
        cls = http.bounded_protocol(4096, 5.0, 16, max_body_bytes=1024, body_timeout_s=0.05)
        proto, transport = connect_app(cls, echo_length_app, state)
        proto.data_received(b"POST /ego HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n\r\n" + b"x" * 10)
        await asyncio.sleep(0.2)
        assert transport.closed and transport.written == b""

    run(go())


def test_a_body_complete_in_time_disarms_its_deadline():
    async def go():
        cls = http.bounded_protocol(4096, 5.0, 16, max_body_bytes=1024, body_timeout_s=0.05)
        proto, transport = connect_app(cls, echo_length_app, ServerState())
        proto.data_received(b"POST /ego HTTP/1.1\r\nHost: x\r\nContent-Length: 3\r\n\r\nabc")
        await written(transport, b"\r\n\r\n3")
        await asyncio.sleep(0.15)  # past the body's deadline: the answered keep-alive connection stays open
        assert transport.written.endswith(b"\r\n\r\n3") and not transport.closed

    run(go())
