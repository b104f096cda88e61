"""Who may read, and no client can starve the daemon: tokens, Host, Origin, HEAD, staleness, header bounds, logs."""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
import time
from urllib.parse import quote

import pytest
from fastapi.testclient import TestClient
from service_helpers import fast_config, fast_service, wait_for
from starlette.websockets import WebSocketDisconnect

from appliance.config import ServerConfig, load_config
from appliance.devkit import free_port
from appliance.errors import ConfigError
from appliance.service.api import create_app
from appliance.service.api.security import RedactTokens, redact
from appliance.service.credentials import resolve_token
from appliance.service.logs import RateLimit

ODD_TOKENS = ["a/b+c=d%e f", "größe-ключ-🔑", "plain"]


@pytest.mark.parametrize("token", ODD_TOKENS)
def test_a_token_works_the_same_over_header_and_query(token):
    """Percent-decoded like any query (what the dashboard's encodeURIComponent sends), UTF-8 in the header."""
    with TestClient(create_app(fast_service(), token=token)) as c:
        assert c.get(f"/health?token={quote(token, safe='')}").status_code == 200
        assert c.get("/health", headers={"Authorization": f"Bearer {token}".encode()}).status_code == 200
        assert c.get(f"/health?token={quote(token + 'x', safe='')}").status_code == 401


def test_the_bearer_scheme_is_case_insensitive():
    with TestClient(create_app(fast_service(), token="s3cret")) as c:
        for scheme in ("Bearer", "bearer", "BEARER"):
            assert c.get("/stats", headers={"Authorization": f"{scheme} s3cret"}).status_code == 200
        assert c.get("/stats", headers={"Authorization": "Basic s3cret"}).status_code == 401


def test_unknown_host_headers_are_refused():
    """DNS rebinding: a page of evil.example resolving to 127.0.0.1 sends Host: evil.example."""
    svc = fast_service(fast_config(server={"allowed_hosts": ["testserver", "robot-7.lan"]}))
    with TestClient(create_app(svc)) as c:
        assert c.get("/config", headers={"Host": "evil.example"}).status_code == 400
        assert c.get("/snapshot.jpg", headers={"Host": "evil.example:8080"}).status_code == 400
        for host in ("127.0.0.1:8080", "localhost", "[::1]:8080", "robot-7.lan:8080", "ROBOT-7.LAN"):
            assert c.get("/health", headers={"Host": host}).status_code == 200, host
    anyone = fast_service(fast_config(server={"allowed_hosts": ["*"]}))
    with TestClient(create_app(anyone)) as c:
        assert c.get("/health", headers={"Host": "whatever.example"}).status_code == 200


def test_a_websocket_from_another_origin_is_refused():
    svc = fast_service(fast_config(server={"allowed_origins": ["http://dashboard.lan:3000"]}))
    with TestClient(create_app(svc)) as c:
        with (
            pytest.raises(WebSocketDisconnect) as refused,
            c.websocket_connect("/ws/tracks", headers={"Origin": "http://evil.example"}) as ws,
        ):
            ws.receive_text()
        assert refused.value.code == 1008
        assert wait_for(lambda: svc.published is not None)
        for origin in ("http://testserver", "http://dashboard.lan:3000"):  # its own origin, an allowed one
            with c.websocket_connect("/ws/tracks", headers={"Origin": origin}) as ws:
                assert "tracks" in json.loads(ws.receive_text())
        with c.websocket_connect("/ws/tracks") as ws:  # no Origin: not a browser
            assert "tracks" in json.loads(ws.receive_text())
        assert c.get("/stats").json()["ws_refused"] == 1


def test_a_post_from_another_origin_is_refused_and_changes_nothing():
    """Any page the operator opens could POST /ego with fetch(); the token is off by default."""
    svc = fast_service(fast_config(server={"allowed_origins": ["http://dashboard.lan:3000"]}))
    with TestClient(create_app(svc)) as c:
        for origin in ("http://evil.example", "null", "http://testserver.evil.example"):
            r = c.post("/ego", json={"yaw": 180.0}, headers={"Origin": origin})
            assert r.status_code == 403 and "another origin" in r.json()["detail"], origin
        assert svc.heading.latest is None and svc.heading.pushed == 0
        assert c.get("/stats").json()["http_refused_origin"] == 3
        for headers in (
            {},
            {"Origin": "http://testserver"},
            {"Origin": "http://dashboard.lan:3000"},
        ):  # a robot, the API's own page, an allowed one
            assert c.post("/ego", json={"yaw": 10.0}, headers=headers).status_code == 200, headers
        assert svc.heading.pushed == 3
        assert c.get("/tracks", headers={"Origin": "http://evil.example"}).status_code == 200  # reading is the token's business


def test_a_json_body_without_a_json_content_type_is_refused():
    """A browser sends text/plain (or no type) cross-origin without a preflight: such a body is never parsed."""
    svc = fast_service()
    with TestClient(create_app(svc)) as c:
        for headers in ({"Content-Type": "text/plain"}, {}):
            r = c.post("/ego", content=b'{"yaw": 180.0}', headers=headers)
            assert r.status_code == 422, (headers, r.status_code)
        assert svc.heading.pushed == 0
        assert c.post("/ego", content=b'{"yaw": 1.0}', headers={"Content-Type": "application/json"}).status_code == 200


def test_a_password_in_the_source_uri_is_never_shown(caplog):
    """/config, /health, /stats and the log name the camera's URI with its password as ***."""
    from appliance.service.capture import SourceOpener

    uri = "http://viewer:s3cret@127.0.0.1:9/live.mjpg"  # nothing listens: the capture thread retries and logs why
    cfg = fast_config(source={"uri": uri, "reconnect_initial_s": 0.05, "reconnect_max_s": 0.2})
    svc = fast_service(cfg, factory=SourceOpener.from_config(cfg))
    handler_filter = RedactTokens()
    caplog.handler.addFilter(handler_filter)  # what logs.install puts on the daemon's handlers
    try:
        with caplog.at_level(logging.INFO), TestClient(create_app(svc)) as c:
            assert wait_for(lambda: svc.capture.reconnects >= 2, timeout=20)
            shown = [c.get(path).text for path in ("/config", "/health", "/stats")]
            logging.getLogger("appliance.test").warning("opening %s failed", uri)
    finally:
        caplog.handler.removeFilter(handler_filter)
    assert all("viewer:***@127.0.0.1:9" in text for text in shown[:2])
    text = "\n".join(shown) + "\n".join(caplog.messages)
    assert "s3cret" not in text and "viewer:***@" in "\n".join(caplog.messages)


def test_an_srt_passphrase_is_masked_in_the_config_and_the_log():
    from appliance.camera.uris import mask_credentials

    uri = "srt://192.0.2.7:9000?mode=caller&passphrase=longsecret1234&latency=200"
    assert mask_credentials(uri) == "srt://192.0.2.7:9000?mode=caller&passphrase=***&latency=200"
    assert "longsecret1234" not in redact(f"opening {uri} failed")
    svc = fast_service(fast_config(source={"uri": uri}))  # the service reads the synthetic scene: only the config names it
    with TestClient(create_app(svc)) as c:
        shown = c.get("/config").json()["source"]["uri"]
    assert shown == mask_credentials(uri)


def test_a_binary_frame_is_closed_with_1003():
    svc = fast_service()
    with TestClient(create_app(svc)) as c, c.websocket_connect("/ws/tracks") as ws:
        ws.send_bytes(b"\x00\x01")
        with pytest.raises(WebSocketDisconnect) as closed:
            for _ in range(100):
                ws.receive_text()
        assert closed.value.code == 1003


def test_head_answers_like_get():
    svc = fast_service()
    with TestClient(create_app(svc)) as c:
        assert wait_for(lambda: svc.published is not None)
        for path in ("/tracks", "/health", "/stats", "/snapshot.jpg", "/"):
            r = c.head(path)
            assert r.status_code == 200 and r.content == b"", path
            assert r.headers["content-type"] == c.get(path).headers["content-type"]


def test_tracks_say_how_old_their_frame_is():
    svc = fast_service()
    with TestClient(create_app(svc)) as c:
        assert c.get("/tracks").json()["age_s"] is None or True
        assert wait_for(lambda: svc.published is not None)
        svc.stop()  # the camera is gone: the last frame stays, and says its age
        first = c.get("/tracks").json()["age_s"]
        time.sleep(0.3)
        later = c.get("/tracks").json()["age_s"]
        assert later >= first + 0.25
        assert c.get("/openapi.json").json()["components"]["schemas"]["TracksOut"]["properties"]["age_s"]


def test_the_token_comes_from_a_file_or_a_systemd_credential(tmp_path):
    secret = tmp_path / "token"
    secret.write_text("from-a-file\n")
    assert resolve_token(ServerConfig(token_file=str(secret), token="in-the-toml"), {}) == "from-a-file"
    creds = tmp_path / "creds"
    creds.mkdir()
    (creds / "token").write_text("from-systemd")
    assert (
        resolve_token(ServerConfig(token="in-the-toml"), {"CREDENTIALS_DIRECTORY": str(creds), "APPLIANCE_TOKEN": "env"}) == "from-systemd"
    )
    assert resolve_token(ServerConfig(token="in-the-toml"), {"APPLIANCE_TOKEN": "env"}) == "env"
    assert resolve_token(ServerConfig(token="in-the-toml"), {}) == "in-the-toml"
    with pytest.raises(ConfigError, match="cannot read the API token"):
        resolve_token(ServerConfig(token_file=str(tmp_path / "missing")), {})
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ConfigError, match="empty"):
        resolve_token(ServerConfig(token_file=str(tmp_path / "empty")), {})


def test_tokens_never_reach_the_log():
    line = '127.0.0.1:50312 - "WebSocket /ws/tracks?token=s3cr%2Bet&x=1" [accepted]'
    assert "s3cr" not in redact(line) and "token=***&x=1" in redact(line)
    assert redact("Authorization: Bearer abc.def") == "Authorization: Bearer ***"
    record = logging.LogRecord(
        "uvicorn.error", logging.INFO, __file__, 1, '%s - "WebSocket %s" [accepted]', ("127.0.0.1:1", "/ws/tracks?token=abc"), None
    )
    assert RedactTokens().filter(record) and "abc" not in record.getMessage()


def test_a_repeated_log_line_is_written_once_with_a_count():
    now = [0.0]
    limit = RateLimit(interval_s=10.0, clock=lambda: now[0])

    def record(msg="socket.accept() out of system resource"):
        return logging.LogRecord("asyncio", logging.ERROR, __file__, 1, msg, None, None)

    assert limit.filter(record())
    assert not any(limit.filter(record()) for _ in range(500))
    assert limit.filter(record("something else"))
    now[0] = 11.0
    r = record()
    assert limit.filter(r) and "500 more like this" in r.getMessage()


def test_bad_config_values_of_the_service_are_one_line_errors(tmp_path):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes('[server]\nhost = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match="not UTF-8") as err:
        load_config(bad)
    assert "\n" not in str(err.value)
    for text, key in (
        ("[source]\nreconnect_initial_s = 1e-300\n", "reconnect_initial_s"),
        ("[source]\nreconnect_initial_s = 5.0\nreconnect_max_s = 1.0\n", "reconnect_max_s"),
    ):
        path = tmp_path / "backoff.toml"
        path.write_text(text)
        with pytest.raises(ConfigError, match=key):
            load_config(path)


# -- a real server: the bounds of the HTTP protocol ----------------------------------------------------------------


@pytest.fixture
def bounded_server():
    import uvicorn

    from appliance.service.server import uvicorn_config

    port = free_port()
    cfg = fast_config(
        server={
            "port": port,
            "max_header_bytes": 4096,
            "header_timeout_s": 0.5,
            "body_timeout_s": 0.5,
            "max_body_bytes": 65536,
            "limit_concurrency": 16,
        }
    )
    svc = fast_service(cfg)
    server = uvicorn.Server(uvicorn_config(create_app(svc), cfg, "warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    assert wait_for(lambda: server.started, timeout=10)
    yield port
    server.should_exit = True
    thread.join(10)


def _request(port: int, head: bytes, timeout: float = 3.0) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(head)
        chunks = []
        try:
            while chunk := s.recv(65536):
                chunks.append(chunk)
        except TimeoutError:
            pass
        return b"".join(chunks)


def test_huge_headers_get_431_and_the_connection_closes(bounded_server):
    assert _request(bounded_server, b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").startswith(b"HTTP/1.1 200")
    flood = b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n" + b"".join(b"X-Pad-%d: %s\r\n" % (k, b"a" * 1000) for k in range(50)) + b"\r\n"
    assert _request(bounded_server, flood).startswith(b"HTTP/1.1 431")


def test_trickled_headers_are_cut_off(bounded_server):
    with socket.create_connection(("127.0.0.1", bounded_server), timeout=5) as s:
        s.sendall(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # and never the end of the headers
        t0 = time.monotonic()
        assert s.recv(100) == b""  # closed by the server
        assert time.monotonic() - t0 < 3.0


def test_connections_beyond_the_cap_are_closed_at_once(bounded_server):
    idle = [socket.create_connection(("127.0.0.1", bounded_server), timeout=5) for _ in range(30)]
    try:
        time.sleep(0.2)
        closed = 0
        for s in idle:
            s.settimeout(0.2)
            try:
                closed += s.recv(1) == b""
            except TimeoutError:
                pass
            except ConnectionResetError:
                closed += 1
        assert closed >= 30 - 16
    finally:
        for s in idle:
            s.close()
    time.sleep(0.6)  # the header deadline frees the rest
    assert _request(bounded_server, b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").startswith(b"HTTP/1.1 200")


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


HEALTH = b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"


def test_half_sent_bodies_are_cut_off_at_the_body_deadline(bounded_server):
    """20 POSTs that never finish their body, against a cap of 16: /health answers again once the deadline cuts them."""
    held = []
    try:
        for _ in range(20):
            s = socket.create_connection(("127.0.0.1", bounded_server), timeout=5)
            s.sendall(b"POST /ego HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{")
            held.append(s)
        closed, answers = 0, []
        for s in held:  # each is closed by the server: past the cap at once (with 503), the rest at the body's deadline
            answer = b""
            try:
                while chunk := s.recv(4096):
                    answer += chunk
                closed += 1
            except ConnectionResetError:
                closed += 1
            except TimeoutError:
                pass
            if answer:
                answers.append(answer[:12])
        assert closed == 20 and all(a == b"HTTP/1.1 503" for a in answers), answers
        assert _request(bounded_server, HEALTH).startswith(b"HTTP/1.1 200")
    finally:
        for s in held:
            s.close()


def test_a_body_past_the_cap_gets_413_unread(bounded_server):
    """A 64 MiB POST /ego: refused on its Content-Length, nothing of it kept."""
    before = _rss_bytes()
    chunk = b"x" * (1 << 20)
    with socket.create_connection(("127.0.0.1", bounded_server), timeout=5) as s:
        s.sendall(b"POST /ego HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: %d\r\n\r\n" % (64 << 20))
        sent = 0
        try:
            while sent < 64:
                s.sendall(chunk)
                sent += 1
        except (BrokenPipeError, ConnectionResetError):
            pass
        try:
            answer = s.recv(200)
        except ConnectionResetError:  # the reset of the unread body can overtake the answer: ask again, small
            answer = b""
    if not answer:
        with socket.create_connection(("127.0.0.1", bounded_server), timeout=5) as s:
            s.sendall(b"POST /ego HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: %d\r\n\r\n" % (64 << 20))
            answer = s.recv(200)
    assert answer.startswith(b"HTTP/1.1 413"), answer
    assert _rss_bytes() - before < 16 << 20  # the server shares this process: its memory stayed flat
    assert _request(bounded_server, HEALTH).startswith(b"HTTP/1.1 200")


def test_the_unit_passes_a_security_review():
    import shutil
    import subprocess
    from pathlib import Path

    exe = shutil.which("systemd-analyze")
    if exe is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.skip("systemd-analyze is not installed on this machine (systemd not present)")
        pytest.skip("systemd-analyze is not installed")
    unit = Path(__file__).resolve().parent.parent / "systemd" / "appliance.service"
    r = subprocess.run([exe, "security", "--offline=yes", "--no-pager", str(unit)], capture_output=True, text=True, timeout=60)
    last = [line for line in r.stdout.splitlines() if "Overall exposure level" in line]
    assert last, r.stdout + r.stderr
    exposure = float(last[-1].split("level for")[1].split(":")[1].split()[0])
    assert exposure <= 3.0, last[-1]


def test_sighup_reloads_the_config_and_no_token_is_logged(tmp_path):
    """A real daemon: a WebSocket with ?token= (uvicorn logs its URL), SIGHUP with an edited config, SIGTERM."""
    import signal
    import subprocess
    import sys

    import httpx
    from websockets.sync.client import connect

    port = free_port()
    cfg = tmp_path / "c.toml"
    base = '[source]\nuri = "synthetic"\n[detector]\nbackend = "motion"\n[reid]\nenabled = false\n'
    cfg.write_text(base + "[server]\nsnapshot_quality = 80\n")
    token = "s3cr3t-t0ken/+="
    env = {**os.environ, "APPLIANCE_TOKEN": token}
    proc = subprocess.Popen(
        [sys.executable, "-m", "appliance.cli", "--log-level", "INFO", "serve", "--config", str(cfg), "--port", str(port)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    auth = {"Authorization": f"Bearer {token}"}
    url = f"http://127.0.0.1:{port}"

    def config_quality():
        try:
            return httpx.get(f"{url}/config", headers=auth, timeout=2).json()["server"]["snapshot_quality"]
        except (httpx.HTTPError, KeyError, ValueError):
            return None

    try:
        assert wait_for(lambda: config_quality() == 80, timeout=30)
        with connect(f"ws://127.0.0.1:{port}/ws/tracks?token={quote(token, safe='')}", open_timeout=10) as ws:
            assert "tracks" in json.loads(ws.recv(timeout=10))
        cfg.write_text(base + "[server]\nsnapshot_quality = 55\n")
        proc.send_signal(signal.SIGHUP)
        assert wait_for(lambda: config_quality() == 55, timeout=30)  # reloaded, serving again
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    out = proc.stdout.read()
    assert "configuration reloaded" in out
    assert "token=***" in out  # the WebSocket's URL is logged, redacted
    assert token not in out and quote(token, safe="") not in out, out[-2000:]


def _ws_handshake(port: int) -> socket.socket:
    import base64

    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws/tracks HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert head.startswith(b"HTTP/1.1 101"), head
    return s


def _frame(opcode: int, payload: bytes) -> bytes:
    mask = os.urandom(4)
    return bytes([0x80 | opcode, 0x80 | len(payload)]) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


def _close_code(s: socket.socket) -> int | None:
    """Read frames until a close frame; its status code (None when the connection just drops)."""
    buf = b""
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            chunk = s.recv(65536)
        except TimeoutError:
            break
        if not chunk:
            return None
        buf += chunk
        while len(buf) >= 2:
            opcode, n = buf[0] & 0x0F, buf[1] & 0x7F
            start = 2
            if n == 126:
                n, start = int.from_bytes(buf[2:4], "big"), 4
            elif n == 127:
                n, start = int.from_bytes(buf[2:10], "big"), 10
            if len(buf) < start + n:
                break
            payload, buf = buf[start : start + n], buf[start + n :]
            if opcode == 0x8:
                return int.from_bytes(payload[:2], "big")
    return None


@pytest.mark.parametrize("opcode, payload, code", [(0x2, b"\x00\x01binary", 1003), (0x1, b"bad \xff\xfe utf-8", 1007)])
def test_odd_websocket_frames_get_a_close_frame_with_the_right_code(bounded_server, opcode, payload, code, caplog):
    with caplog.at_level(logging.ERROR):
        s = _ws_handshake(bounded_server)
        try:
            s.sendall(_frame(opcode, payload))
            assert _close_code(s) == code
        finally:
            s.close()
        time.sleep(0.2)
    assert not [r for r in caplog.records if r.exc_info], "a traceback was logged"


def test_websocket_compression_is_off_unless_asked(bounded_server):
    """permessage-deflate compresses each update once per client: not offered by default (server.ws_compression)."""
    import asyncio

    import websockets

    from appliance.service.server import uvicorn_config

    async def extensions() -> str | None:
        async with websockets.connect(f"ws://127.0.0.1:{bounded_server}/ws/tracks", compression="deflate") as ws:
            return ws.response.headers.get("Sec-WebSocket-Extensions")

    assert asyncio.run(extensions()) is None
    on = fast_config(server={"ws_compression": True})
    assert uvicorn_config(None, on, "warning").ws_per_message_deflate is True
