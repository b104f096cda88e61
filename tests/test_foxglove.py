"""[foxglove] and [record] in the daemon: a client of the Foxglove WebSocket protocol gets the channels; MCAP is written."""

from __future__ import annotations

import json
import socket
import struct
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from mcap.reader import make_reader
from service_helpers import fast_config, fast_service, synthetic_factory, wait_for
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from appliance.camera.mcap_source import McapSource, compressed_image_data
from appliance.devkit import free_port
from appliance.service.api import create_app
from appliance.service.foxglove import rotate_recordings
from appliance.service.foxglove_guard import REFUSALS, handshake_scope

TOPICS = {
    "/panorama": "foxglove.CompressedImage",
    "/panorama/annotations": "foxglove.ImageAnnotations",
    "/people": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransforms",
    "/tracks": "appliance.Tracks",
    "/stats": "appliance.Stats",
}


def _receive_until(ws, done, timeout: float = 20.0) -> list:
    got, end = [], time.monotonic() + timeout
    while time.monotonic() < end and not done(got):
        try:
            got.append(ws.recv(timeout=max(0.05, end - time.monotonic())))
        except TimeoutError:
            break
    return got


def test_a_foxglove_client_gets_the_channels_and_the_daemon_records_them(tmp_path):
    port, rec = free_port(), tmp_path / "live.mcap"
    cfg = fast_config(
        foxglove={"enabled": True, "port": port, "image_hz": 0.0},
        record={"path": str(rec), "image_hz": 5.0},
        mount={"height_m": 1.2},
    )
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    with TestClient(create_app(svc)) as c:
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            text = _receive_until(ws, lambda got: {ch["topic"] for m in got for ch in json.loads(m).get("channels", [])} >= set(TOPICS))
            advertised = {ch["topic"]: ch for m in text for ch in json.loads(m).get("channels", [])}
            assert {t: advertised[t]["schemaName"] for t in TOPICS} == TOPICS
            assert advertised["/tracks"]["encoding"] == "json" and advertised["/panorama"]["encoding"] == "protobuf"
            subs = [{"id": i, "channelId": advertised[t]["id"]} for i, t in enumerate(TOPICS)]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            topic_of = {i: t for i, t in enumerate(TOPICS)}

            def per_topic(got):
                return {topic_of[struct.unpack_from("<I", m, 1)[0]] for m in got if isinstance(m, bytes) and m[0] == 1}

            got = _receive_until(ws, lambda got: per_topic(got) >= set(TOPICS) and len(got) > 40)
            assert per_topic(got) == set(TOPICS)
            assert wait_for(lambda: svc.stats().as_dict()["foxglove_clients"] == 1, timeout=5)
        data = [m for m in got if isinstance(m, bytes) and m[0] == 1]
        by_topic: dict[str, list[tuple[int, bytes]]] = {}
        for m in data:
            sub, stamp = struct.unpack_from("<IQ", m, 1)
            by_topic.setdefault(topic_of[sub], []).append((stamp, m[13:]))
        # /tracks is the WebSocket's message, stamped with its capture time
        stamp, body = by_topic["/tracks"][-1]
        message = json.loads(body)
        assert {"frame", "seq", "tracks", "events", "camera"} <= set(message)
        assert abs(stamp / 1e9 - message["timestamp"]) < 1e-6
        picture, fmt = compressed_image_data(by_topic["/panorama"][-1][1])
        assert fmt == "jpeg" and picture[:2] == b"\xff\xd8"
        assert "processed_fps" in json.loads(by_topic["/stats"][-1][1])
        stats = c.get("/stats").json()
        assert stats["foxglove_frames_sent"] > 0 and stats["foxglove_pictures_sent"] > 0
        assert wait_for(lambda: c.get("/stats").json()["record_pictures_sent"] >= 3, timeout=20)
        assert c.get("/stats").json()["record_frames_dropped"] == 0
        assert stats["foxglove_refused_origin"] == 0 and not any(k.startswith("record_refused") for k in stats)  # no clients
    # the service stopped: the recording is complete and reads back
    with rec.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert names == {**TOPICS, "/appliance/detections": "appliance.TrackerInputs"}  # the file has the tracker's inputs too
    counts = {c.topic: summary.statistics.channel_message_counts.get(c.id, 0) for c in summary.channels.values()}
    assert counts["/tracks"] >= counts["/panorama"] >= 3
    assert counts["/appliance/detections"] == counts["/tracks"]  # one record per published frame, pictures or not
    frames = list(McapSource(rec))
    span = frames[-1].timestamp - frames[0].timestamp
    assert len(frames) == counts["/panorama"] and len(frames) - 1 <= 5.0 * span + 1  # 5 a second of frame time
    assert (np.diff([f.timestamp for f in frames]) > 0).all()


def test_the_recording_stops_complete_at_max_mb(tmp_path):
    rec = tmp_path / "small.mcap"
    cfg = fast_config(record={"path": str(rec), "image_hz": 0.0, "max_mb": 1.0, "image_format": "png", "keep": 0})
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    with TestClient(create_app(svc)) as c:
        assert wait_for(lambda: (c.get("/stats").json().get("record_error") or "").startswith("record.max_mb"), timeout=30, step=0.2)
        sent = c.get("/stats").json()["record_frames_sent"]
        time.sleep(0.3)
        assert c.get("/stats").json()["record_frames_sent"] == sent  # nothing more is written
    with rec.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 0
    assert rec.stat().st_size < 3e6


def _complete(path) -> int:
    """The messages of a finished MCAP file (its summary is written when it is closed)."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None, f"{path} has no summary: not closed"
    return summary.statistics.message_count


def test_rotate_recordings_keeps_the_newest_earlier_files(tmp_path):
    rec = tmp_path / "run.mcap"
    assert rotate_recordings(rec, 2) == []  # nothing there: nothing moved
    for text in ("a", "b", "c"):
        rec.write_text(text)
        kept = rotate_recordings(rec, 2)
        assert not rec.exists()
    assert [p.name for p in kept] == ["run.1.mcap", "run.2.mcap"]
    assert [p.read_text() for p in kept] == ["c", "b"]  # "a", beyond keep, is gone
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.1.mcap", "run.2.mcap"]
    rec.write_text("d")
    assert rotate_recordings(rec, 0) == [] and rec.read_text() == "d"  # keep 0: left to be replaced


def test_a_restart_keeps_the_earlier_recording(tmp_path):
    rec = tmp_path / "run.mcap"
    rec.write_bytes(b"the run before the restart")
    cfg = fast_config(record={"path": str(rec), "image_hz": 0.0})
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    with TestClient(create_app(svc)) as c:
        assert wait_for(lambda: c.get("/stats").json()["record_frames_sent"] > 5, timeout=30)
    assert (tmp_path / "run.1.mcap").read_bytes() == b"the run before the restart"
    assert _complete(rec) > 0


def test_a_full_recording_is_kept_and_the_next_file_starts(tmp_path):
    """At max_mb the file is moved aside, complete, and a new one starts; no more than record.keep earlier files stay."""
    rec = tmp_path / "run.mcap"
    cfg = fast_config(record={"path": str(rec), "image_hz": 0.0, "max_mb": 1.0, "image_format": "png", "keep": 2})
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    recorder = svc.outlets.recorder
    assert recorder is not None
    with TestClient(create_app(svc)) as c:
        assert wait_for(lambda: recorder.files >= 4, timeout=90, step=0.2)  # the first file and three more
        stats = c.get("/stats").json()
        assert stats["record_error"] is None
        sent = stats["record_frames_sent"]
        assert wait_for(lambda: c.get("/stats").json()["record_frames_sent"] > sent, timeout=10)  # it goes on
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["run.1.mcap", "run.2.mcap", "run.mcap"]
    earlier = [_complete(tmp_path / n) for n in ("run.1.mcap", "run.2.mcap")]
    assert all(n > 0 for n in earlier)
    assert (tmp_path / "run.1.mcap").stat().st_size >= 1e6  # each was closed at max_mb, not before
    assert _complete(rec) > 0  # the last one, closed at the stop


def test_a_port_in_use_is_one_warning_and_the_daemon_serves_on(tmp_path, caplog):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        cfg = fast_config(foxglove={"enabled": True, "port": port})
        svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
        with TestClient(create_app(svc)) as c:
            assert wait_for(lambda: c.get("/stats").json()["frames_processed"] > 3, timeout=20)
            stats = c.get("/stats").json()
            assert stats["foxglove_error"] and stats["foxglove_frames_sent"] == 0
    assert any("cannot start" in r.getMessage() for r in caplog.records)


# -- who may connect: the Origin, the token, the client cap -------------------------------------------------


@pytest.fixture
def no_token_env(monkeypatch):
    """The token comes from the config alone (resolve_token reads these first)."""
    monkeypatch.delenv("APPLIANCE_TOKEN", raising=False)
    monkeypatch.delenv("CREDENTIALS_DIRECTORY", raising=False)


def _open(port: int, host: str | None = None, **kw):
    """A client of the protocol; ``host``: the name in the URL (its Host header), the socket still to loopback."""
    uri = f"ws://{host or '127.0.0.1'}:{port}/" + kw.pop("query", "")
    sock = socket.create_connection(("127.0.0.1", port), timeout=10) if host else None
    return connect(uri, sock=sock, subprotocols=["foxglove.sdk.v1"], open_timeout=10, proxy=None, **kw)


def _channel_data(ws, timeout: float = 20.0) -> list[bytes]:
    """Subscribe to every channel advertised; the data messages (opcode 1) that arrive, once one has."""
    text = _receive_until(ws, lambda got: any(isinstance(m, str) and json.loads(m).get("channels") for m in got), timeout)
    channels = [ch for m in text if isinstance(m, str) for ch in json.loads(m).get("channels", [])]
    if not channels:
        return []
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": ch["id"]} for i, ch in enumerate(channels)]}))
    got = _receive_until(ws, lambda got: any(isinstance(m, bytes) and m[:1] == b"\x01" for m in got), timeout)
    return [m for m in got if isinstance(m, bytes) and m[:1] == b"\x01"]


def _data_or_status(port: int, **kw) -> list[bytes] | int:
    """What a client gets: the channels' data, or the HTTP status its handshake was refused with."""
    try:
        with _open(port, **kw) as ws:
            return _channel_data(ws)
    except InvalidStatus as exc:
        return exc.response.status_code


def test_a_foreign_origin_or_a_wrong_token_gets_no_channel_data(no_token_env):
    """With a token set, only a client with it and an allowed Origin (or none: not a browser) gets the channels."""
    port = free_port()
    cfg = fast_config(
        foxglove={"enabled": True, "port": port, "image_hz": 2.0},
        server={"token": "s3cret", "allowed_origins": ["http://dash.example:8080"]},
    )
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    bearer = {"Authorization": "Bearer s3cret"}
    with TestClient(create_app(svc, token="s3cret")) as c:
        assert _data_or_status(port, origin="http://evil.example", additional_headers=bearer) == 403
        assert _data_or_status(port, origin="null", query="?token=s3cret") == 403
        # a DNS-rebinding page: its own origin, on a host name the appliance does not answer to
        assert _data_or_status(port, host="evil.example", origin=f"http://evil.example:{port}", additional_headers=bearer) == 403
        assert _data_or_status(port) == 401
        assert _data_or_status(port, additional_headers={"Authorization": "Bearer wrong"}) == 401
        assert _data_or_status(port, query="?token=wrong", origin="http://dash.example:8080") == 401
        # the allowed: a listed origin with ?token= (what a browser can send), no Origin with the bearer header
        got = _data_or_status(port, origin="http://dash.example:8080", query="?token=s3cret")
        assert isinstance(got, list) and got
        got = _data_or_status(port, additional_headers=bearer)
        assert isinstance(got, list) and got
        stats = c.get("/stats", headers=bearer).json()
    refused = {k.removeprefix("foxglove_refused_"): v for k, v in stats.items() if k.startswith("foxglove_refused_")}
    assert refused == {"origin": 2, "host": 1, "token": 3, "full": 0, "handshake": 0}
    assert set(refused) == set(REFUSALS)
    assert stats["foxglove_frames_sent"] > 0


def test_the_client_beyond_max_clients_is_refused_until_one_leaves(no_token_env):
    port = free_port()
    cfg = fast_config(foxglove={"enabled": True, "port": port, "image_hz": 1.0, "max_clients": 2})
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    outlet = svc.outlets.foxglove
    assert outlet is not None
    with TestClient(create_app(svc)), _open(port) as first:
        with _open(port) as second:
            assert _channel_data(first) and _channel_data(second)
            assert _data_or_status(port) == 503  # the third
            assert outlet.stats().connections == 2 and outlet.stats().refused["full"] == 1
        # the slot frees when the guard sees the connection end: poll for it
        assert wait_for(lambda: outlet.stats().connections == 1, timeout=10)
        got = _data_or_status(port)
        assert isinstance(got, list) and got
    assert outlet.stats().refused["full"] == 1


def test_the_backlog_bound_reaches_the_sdk(monkeypatch, no_token_env):
    import foxglove

    seen = {}
    real = foxglove.start_server

    def spy(**kw):
        seen.update(kw)
        return real(**kw)

    monkeypatch.setattr(foxglove, "start_server", spy)
    port = free_port()
    cfg = fast_config(foxglove={"enabled": True, "port": port, "message_backlog": 64})
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    with TestClient(create_app(svc)):
        assert wait_for(lambda: "message_backlog_size" in seen, timeout=10)
    assert seen["message_backlog_size"] == 64
    assert seen["host"] == "127.0.0.1" and seen["port"] != port  # the SDK's own port is the guard's alone


def test_a_request_that_is_no_websocket_handshake_is_refused(no_token_env):
    assert handshake_scope(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n") is None
    assert handshake_scope(b"POST / HTTP/1.1\r\nUpgrade: websocket\r\n\r\n") is None
    scope = handshake_scope(b"GET /?token=a%2Bb HTTP/1.1\r\nHost: x:1\r\nUpgrade: WebSocket\r\nOrigin: http://x:1\r\n\r\n")
    assert scope is not None and scope["query_string"] == b"token=a%2Bb" and (b"origin", b"http://x:1") in scope["headers"]
    port = free_port()
    cfg = fast_config(foxglove={"enabled": True, "port": port})
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    outlet = svc.outlets.foxglove
    assert outlet is not None
    with TestClient(create_app(svc)):
        with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
            s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            assert s.recv(64).startswith(b"HTTP/1.1 400")
        assert outlet.stats().refused["handshake"] == 1
