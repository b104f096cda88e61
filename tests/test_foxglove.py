"""[foxglove] and [record] in the daemon: a client of the Foxglove WebSocket protocol gets the channels; MCAP is written."""

from __future__ import annotations

import json
import socket
import struct
import time

import numpy as np
from fastapi.testclient import TestClient
from mcap.reader import make_reader
from service_helpers import fast_config, fast_service, synthetic_factory, wait_for
from websockets.sync.client import connect

from appliance.camera.mcap_source import McapSource, compressed_image_data
from appliance.service.api import create_app
from appliance.service.foxglove import rotate_recordings

TOPICS = {
    "/panorama": "foxglove.CompressedImage",
    "/panorama/annotations": "foxglove.ImageAnnotations",
    "/people": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransforms",
    "/tracks": "appliance.Tracks",
    "/stats": "appliance.Stats",
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _receive_until(ws, done, timeout: float = 20.0) -> list:
    got, end = [], time.monotonic() + timeout
    while time.monotonic() < end and not done(got):
        try:
            got.append(ws.recv(timeout=max(0.05, end - time.monotonic())))
        except TimeoutError:
            break
    return got


def test_a_foxglove_client_gets_the_channels_and_the_daemon_records_them(tmp_path):
    port, rec = _free_port(), tmp_path / "live.mcap"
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
    # the service stopped: the recording is complete and reads back
    with rec.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert names == TOPICS
    counts = {c.topic: summary.statistics.channel_message_counts.get(c.id, 0) for c in summary.channels.values()}
    assert counts["/tracks"] >= counts["/panorama"] >= 3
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
