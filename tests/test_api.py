import asyncio
import json
import threading
import time

import pytest
from fastapi.testclient import TestClient
from service_helpers import fast_config, fast_service, synthetic_factory, wait_for

from appliance.devkit import free_port
from appliance.service.api import create_app


@pytest.fixture
def client():
    svc = fast_service(factory=synthetic_factory(fps=30.0))
    with TestClient(create_app(svc)) as c:
        assert wait_for(lambda: svc.published is not None and len(svc.published.result.tracks) >= 2, timeout=15)
        yield c


def test_tracks(client):
    body = client.get("/tracks").json()
    assert set(body) >= {"frame", "timestamp", "tracks"}
    assert isinstance(body["frame"], int) and isinstance(body["timestamp"], float)
    t = body["tracks"][0]
    for key in ("id", "box", "yaw", "pitch", "width_deg", "height_deg", "yaw_rate", "pitch_rate", "age", "last_seen", "confidence"):
        assert key in t
    assert len(t["box"]) == 4 and -180 <= t["yaw"] < 180 and -90 <= t["pitch"] <= 90
    one = client.get(f"/tracks/{t['id']}")
    assert one.status_code == 200 and one.json()["id"] == t["id"]


def test_tracks_follow_the_scene(client):
    first = client.get("/tracks").json()
    a = {t["id"]: t["yaw"] for t in first["tracks"]}
    moved: list[float] = []
    deadline = time.monotonic() + 10.0
    # on a loaded machine a frame may show nobody (the motion detector misses them all): look again, a while later
    while time.monotonic() < deadline and not (moved and max(moved) > 1.0):
        time.sleep(0.5)
        later = client.get("/tracks").json()
        assert later["frame"] > first["frame"]
        b = {t["id"]: t["yaw"] for t in later["tracks"]}
        moved = [abs(((b[i] - a[i]) + 180) % 360 - 180) for i in a if i in b]
    assert moved and max(moved) > 1.0, (first, moved)  # the walkers walk


def test_bad_requests(client):
    assert client.get("/tracks/99999").status_code == 404
    assert "no track" in client.get("/tracks/99999").json()["detail"]
    assert client.get("/tracks/abc").status_code == 422
    assert client.get("/nope").status_code == 404
    assert client.post("/tracks").status_code == 405


def test_health_stats_config_snapshot_docs(client):
    h = client.get("/health")
    assert h.status_code == 200
    h = h.json()
    assert h["serving"] and h["camera_connected"] and h["embedded_default_source"] and h["detector_loaded"] is False
    assert h["status"] == "degraded"  # synthetic scene and motion fallback: said, not hidden
    assert h["reid_loaded"] is False and h["reid_provider"] is None  # re-id is off in the test config
    st = client.get("/stats").json()
    for key in (
        "camera_fps",
        "processed_fps",
        "published_fps",
        "frames_skipped",
        "tiles_skipped",
        "detect_ms",
        "tracking_ms",
        "budget_ms",
        "uptime_s",
        "latency_ms_p95",
    ):
        assert key in st
    assert st["camera_fps"] > 10 and st["processed_fps"] > 10
    cfg = client.get("/config").json()
    assert cfg["detection"]["band"]["sections"] == 6 and cfg["source"]["uri"] == "synthetic"
    snap = client.get("/snapshot.jpg")
    assert snap.status_code == 200 and snap.headers["content-type"] == "image/jpeg" and snap.content[:2] == b"\xff\xd8"
    assert client.get("/openapi.json").json()["paths"]["/tracks"]
    assert client.get("/docs").status_code == 404  # off by default: its scripts come from a CDN
    assert client.get("/openapi.json").status_code == 200


def test_websocket_updates_and_events(client):
    with client.websocket_connect("/ws/tracks") as ws:
        msgs = [json.loads(ws.receive_text()) for _ in range(10)]
    frames = [m["frame"] for m in msgs]
    assert frames == sorted(frames) and len(set(frames)) == 10  # every update, in order
    assert all("tracks" in m and "events" in m for m in msgs)


def test_websocket_events_new_lost_seam():
    svc = fast_service(fast_config(pipeline={"target_fps": 30.0}), factory=synthetic_factory(fps=30.0))
    events = []

    def listener(message: bytes):
        events.extend(json.loads(message)["events"])

    svc.add_listener(listener)
    svc.start()
    try:
        # the first walker crosses the seam after 3 s
        assert wait_for(lambda: any(e["type"] == "crossed_seam" for e in events), timeout=20), events
    finally:
        svc.stop()
    kinds = {e["type"] for e in events}
    assert "new" in kinds and "crossed_seam" in kinds


def test_token_protects_every_endpoint():
    svc = fast_service()
    with TestClient(create_app(svc, token="s3cret")) as c:
        for path in ("/", "/static/app.js", "/static/style.css"):  # the dashboard's page and files hold no data
            assert c.get(path).status_code == 200, path
        for path in (
            "/tracks",
            "/health",
            "/stats",
            "/config",
            "/snapshot.jpg",
            "/docs",
            "/openapi.json",
            "/view.jpg",
            "/tracks/1/view.jpg",
            "/stream.mjpeg",
            "/tracks/1/stream.mjpeg",
            "/metrics",
            "/events",
            "/history/tracks",
        ):
            assert c.get(path).status_code == 401, path
            assert c.get(path, headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/health", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        from starlette.websockets import WebSocketDisconnect

        with pytest.raises(WebSocketDisconnect) as refused, c.websocket_connect("/ws/tracks") as ws:
            ws.receive_text()
        assert refused.value.code == 1008
        assert wait_for(lambda: svc.published is not None)
        with c.websocket_connect("/ws/tracks?token=s3cret") as ws:
            assert "tracks" in json.loads(ws.receive_text())


def test_slow_websocket_client_never_slows_the_loop(monkeypatch):
    """A real server; one client's link is slow (each send takes 200 ms). The loop runs on at its
    own rate, the other client gets every update, the slow one loses updates instead."""

    import uvicorn
    import websockets
    from starlette.websockets import WebSocket

    send_text = WebSocket.send_text

    async def slow_link(self, data):
        if self.query_params.get("link") == "slow":
            await asyncio.sleep(0.2)
        await send_text(self, data)

    monkeypatch.setattr(WebSocket, "send_text", slow_link)
    svc = fast_service(fast_config(pipeline={"target_fps": 30.0}), factory=synthetic_factory(fps=30.0))  # default ws_queue (8)
    app = create_app(svc)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        assert wait_for(lambda: server.started, timeout=10)
        assert wait_for(lambda: svc.figures.frames_processed > 10, timeout=10)
        rate_alone = svc.stats().as_dict()["processed_fps"]

        async def scenario():
            async with websockets.connect(f"ws://127.0.0.1:{port}/ws/tracks?link=slow") as slow:
                async with websockets.connect(f"ws://127.0.0.1:{port}/ws/tracks") as fast:
                    seqs, slow_seqs = [], []
                    t_end = time.monotonic() + 4.0
                    while time.monotonic() < t_end:
                        seqs.append(json.loads(await asyncio.wait_for(fast.recv(), 2))["seq"])
                    while True:
                        try:
                            slow_seqs.append(json.loads(await asyncio.wait_for(slow.recv(), 0.01))["seq"])
                        except asyncio.TimeoutError:
                            return seqs, slow_seqs

        seqs, slow_seqs = asyncio.run(scenario())
        rate_loaded = svc.stats().as_dict()["processed_fps"]
        dropped = app.state.ws_dropped
    finally:
        server.should_exit = True
        thread.join(10)
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "the fast client missed updates"
    assert len(seqs) > 80  # about 30 updates a second for 4 s
    assert rate_loaded > 0.8 * rate_alone, (rate_alone, rate_loaded)  # the loop did not slow down
    assert len(slow_seqs) < len(seqs) / 2 and dropped > 20, (len(slow_seqs), dropped)  # the slow one lost updates


def test_index_without_dashboard_lists_every_route(monkeypatch, tmp_path):
    """Without the dashboard's page the index lists the API's paths, built from the app's own routes."""
    from appliance.service.api import app as app_module

    monkeypatch.setattr(app_module, "static_dir", lambda: tmp_path)  # no index.html
    app = create_app(fast_service(), manage_service=False)
    listed = TestClient(app).get("/").json()["endpoints"]
    assert len(listed) == len(set(listed))
    every_http_route = set(app.openapi()["paths"]) | {"/openapi.json"}
    assert every_http_route | {"/ws/tracks"} == set(listed)
    assert {"/view.jpg", "/stream.mjpeg", "/tracks/{track_id}/stream.mjpeg"} <= set(listed)
