"""Virtual cameras over HTTP: still views, follow views, MJPEG streams read back by the project's own MJPEG source."""

from __future__ import annotations

import socket
import threading
import time

import cv2
import numpy as np
import pytest
from service_helpers import fast_config, fast_service, synthetic_factory, wait_for

from appliance.camera.live import MjpegHttpSource
from appliance.devkit import free_port
from appliance.service.api import create_app


@pytest.fixture
def server():
    """uvicorn on a free loopback port over a fast service with tracks; yields (port, service)."""
    import uvicorn

    port = free_port()
    cfg = fast_config(views={"max_streams": 2, "stream_fps": 20.0, "max_width": 1024, "max_height": 768})
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    srv = uvicorn.Server(uvicorn.Config(create_app(svc), host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    assert wait_for(lambda: srv.started, timeout=10)
    assert wait_for(lambda: svc.published is not None and len(svc.published.result.tracks) >= 2, timeout=20)
    yield port, svc
    srv.should_exit = True
    thread.join(10)


def get(port: int, path: str, timeout: float = 10.0) -> tuple[int, bytes]:
    import httpx

    r = httpx.get(f"http://127.0.0.1:{port}{path}", timeout=timeout)
    return r.status_code, r.content


def decode(jpeg: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img


def test_a_view_in_any_direction_and_of_a_person(server):
    port, svc = server
    code, body = get(port, "/view.jpg?yaw=179&pitch=-10&fov=70&w=320&h=240")
    assert code == 200 and decode(body).shape == (240, 320, 3)
    tid = svc.published.result.tracks[0].id
    code, body = get(port, f"/tracks/{tid}/view.jpg?w=160&h=120")
    assert code == 200 and decode(body).shape == (120, 160, 3)
    assert get(port, "/tracks/99999/view.jpg")[0] == 404


@pytest.mark.parametrize("query", ["fov=0", "fov=200", "pitch=100", "yaw=abc", "w=99999", "w=2000&h=100", "h=5"])
def test_bad_view_parameters_are_a_clear_422(server, query):
    port, _ = server
    code, body = get(port, f"/view.jpg?{query}")
    assert code == 422, body
    assert b"detail" in body


def test_streams_read_back_by_the_mjpeg_source(server):
    port, svc = server
    pano = MjpegHttpSource(f"http://127.0.0.1:{port}/stream.mjpeg")
    frames = []
    for f in pano:
        frames.append(f.image)
        if len(frames) == 3:
            break
    pano.close()
    assert all(f.shape == (320, 640, 3) for f in frames)
    tid = svc.published.result.tracks[0].id
    follow = MjpegHttpSource(f"http://127.0.0.1:{port}/tracks/{tid}/stream.mjpeg?w=320&h=240")
    shapes = []
    for f in follow:
        shapes.append(f.image.shape)
        if len(shapes) == 3:
            break
    follow.close()
    assert shapes == [(240, 320, 3)] * 3


def _open_stream(port: int, path: str = "/stream.mjpeg") -> tuple[socket.socket, bytes]:
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode())
    return s, s.recv(200)


def test_streams_are_bounded_and_a_client_that_never_reads_slows_nothing(server):
    port, svc = server
    first, head1 = _open_stream(port)
    second, head2 = _open_stream(port)
    try:
        assert head1.startswith(b"HTTP/1.1 200") and head2.startswith(b"HTTP/1.1 200")
        assert get(port, "/stream.mjpeg")[0] == 503  # views.max_streams = 2
        # neither client reads from now on: their buffers fill, the loop goes on at its rate
        before, t0 = svc.figures.frames_processed, time.monotonic()
        time.sleep(3.0)
        rate = (svc.figures.frames_processed - before) / (time.monotonic() - t0)
        assert rate > 0.7 * svc.cfg.pipeline.target_fps
        assert get(port, "/health", timeout=3)[0] == 200
    finally:
        first.close()
        second.close()
    assert wait_for(lambda: get(port, "/health")[0] == 200 and svc.outlets.listener_count >= 0, timeout=5)
    # the slots come back when the clients go
    assert wait_for(lambda: _open_stream(port)[1].startswith(b"HTTP/1.1 200"), timeout=10)


def test_view_command_fixed_and_following(tmp_path):
    from appliance.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text('[detector]\nbackend = "motion"\n[reid]\nenabled = false\n')
    out = tmp_path / "fixed.mp4"
    assert (
        main(
            [
                "view",
                "--source",
                "synthetic",
                "--yaw",
                "30",
                "--fov",
                "70",
                "--size",
                "160x120",
                "--output",
                str(out),
                "--max-frames",
                "5",
                "--config",
                str(cfg),
            ]
        )
        == 0
    )
    cap = cv2.VideoCapture(str(out))
    ok, frame = cap.read()
    assert ok and frame.shape == (120, 160, 3)
    follow = tmp_path / "follow.mp4"
    assert (
        main(
            [
                "view",
                "--source",
                "synthetic",
                "--track",
                "1",
                "--size",
                "160x120",
                "--side-by-side",
                "--output",
                str(follow),
                "--max-frames",
                "40",
                "--config",
                str(cfg),
            ]
        )
        == 0
    )
    ok, frame = cv2.VideoCapture(str(follow)).read()
    assert ok and frame.shape[0] == 120 and frame.shape[1] > 160  # the panorama beside the view
    assert main(["view", "--source", "synthetic", "--fov", "500", "--output", str(tmp_path / "x.mp4")]) == 2


def test_thumbnails_asked_for_at_once_never_answer_500(server):
    """The dashboard asks for a thumbnail per track each second besides a follow stream: the renderer's map cache is
    shared by the request threads (it once answered about one request in six with 500, a cache mutated mid-iteration)."""
    import httpx

    port, svc = server
    codes: list[int] = []
    lock = threading.Lock()

    def ask(tid: int, k: int) -> None:
        r = httpx.get(f"http://127.0.0.1:{port}/tracks/{tid}/view.jpg?w={64 + k}&h=48", timeout=20)
        with lock:
            codes.append(r.status_code)

    for rnd in range(15):
        ids = [t.id for t in svc.published.result.tracks][:3]  # the tracks of now: the scene's people come and go
        threads = [threading.Thread(target=ask, args=(tid, 3 * rnd + k)) for tid in ids for k in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
    assert len(codes) >= 15 * 3  # every round found a track to ask for
    assert 500 not in codes, f"{codes.count(500)} of {len(codes)} answered 500"
    # a track that ended between the two requests is a 404; a full pool a 503 (many on a loaded machine): else 200
    assert set(codes) <= {200, 404, 503} and codes.count(200) > 0, codes


def test_the_same_view_of_the_same_frame_is_rendered_once(server):
    import httpx

    port, svc = server
    pool = None
    results: list[tuple[int, bytes]] = []

    def ask() -> None:
        r = httpx.get(f"http://127.0.0.1:{port}/view.jpg?yaw=12&pitch=3&fov=80&w=800&h=600", timeout=20)
        results.append((r.status_code, r.content))

    svc_seq = svc.published.seq
    threads = [threading.Thread(target=ask) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    stats = get(port, "/stats")[1]
    import json

    pool = json.loads(stats)
    ok = [body for code, body in results if code == 200]
    assert len(ok) == 8
    frames_seen = svc.published.seq - svc_seq + 1  # at most one rendering per frame published meanwhile
    assert pool["renders"] <= frames_seen + 1
    assert pool["renders_shared"] >= 8 - frames_seen
