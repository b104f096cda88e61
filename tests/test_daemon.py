import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_helpers import IterSource, fast_config, fast_service, synthetic_factory, wait_for

from appliance.camera.frames import Frame
from appliance.devkit import free_port
from appliance.errors import SourceError
from appliance.service.api import create_app
from appliance.service.capture import LatestFrame
from appliance.service.sdnotify import Notifier
from appliance.vision.motion import MotionDetector


def test_latest_frame_keeps_only_the_newest():
    slot = LatestFrame()
    for i in range(5):
        slot.put(Frame(i, i / 30, np.zeros((4, 4, 3), np.uint8)), 0.0)
    frame, _ = slot.get(0.1)
    assert frame.index == 4 and slot.overwritten == 4
    assert slot.get(0.01) is None


class SlowDetector(MotionDetector):
    """The motion detector, made as slow as a big model on a small computer."""

    def __init__(self, cfg, delay):
        super().__init__(cfg)
        self.delay = delay

    def detect(self, frame):
        time.sleep(self.delay)
        return super().detect(frame)


def test_slow_detector_forces_planned_degradation():
    cfg = fast_config(pipeline={"detection": "inline", "target_fps": 30.0, "max_detect_interval": 8})
    svc = fast_service(cfg, detector=SlowDetector(cfg.detection, 0.09), factory=synthetic_factory(fps=30.0))
    svc.start()
    try:
        assert wait_for(lambda: svc.figures.frames_processed > 60, timeout=20)
        st = svc.stats().as_dict()
    finally:
        svc.stop()
    # a 90 ms detector against a 33 ms budget: detect every 3rd or 4th frame, carry the others
    assert 3 <= st["detect_interval"] <= 5
    assert st["frames_not_detected"] > st["frames_detected"]
    assert st["tiles_per_frame"] == 1  # the motion detector runs, whatever detection.band.sections says
    assert st["tiles_skipped"] == st["frames_not_detected"] * st["tiles_per_frame"]
    assert st["processed_fps"] > 15  # detecting every frame, a 90 ms detector allows at most 11
    assert st["frames_processed"] == st["frames_detected"] + st["frames_not_detected"]


def test_fast_detector_detects_every_frame():
    svc = fast_service(fast_config(pipeline={"detection": "inline"}), factory=synthetic_factory(fps=30.0))
    svc.start()
    try:
        assert wait_for(lambda: svc.figures.frames_processed > 30)
        st = svc.stats().as_dict()
    finally:
        svc.stop()
    assert st["detect_interval"] == 1 and st["frames_not_detected"] == 0


class UnpluggableCamera:
    """A source factory whose camera can be unplugged and plugged back in."""

    uri = "fake camera"

    def __init__(self):
        self.plugged = threading.Event()
        self.plugged.set()
        self.opens = 0

    def __call__(self):
        self.opens += 1
        if not self.plugged.is_set():
            raise SourceError("camera /dev/video9: no such device")
        return IterSource(self._frames())

    def _frames(self):
        i = 0
        while True:
            if not self.plugged.is_set():
                raise SourceError("camera /dev/video9: device vanished")
            time.sleep(1 / 60)
            yield Frame(i, i / 60, np.full((320, 640, 3), 100 + (i % 50), np.uint8))
            i += 1


def test_reconnects_after_the_camera_vanishes():
    cam = UnpluggableCamera()
    cfg = fast_config(source={"reconnect_initial_s": 0.05, "reconnect_max_s": 0.2}, pipeline={"stall_s": 0.3})
    svc = fast_service(cfg, factory=cam)
    svc.start()
    try:
        assert wait_for(lambda: svc.figures.frames_processed > 10)
        cam.plugged.clear()
        assert wait_for(lambda: not svc.health()["camera_connected"], timeout=5)
        h = svc.health()
        assert h["status"] == "degraded" and "video9" in h["source_error"]
        before = svc.figures.frames_processed
        time.sleep(0.5)
        assert svc.running  # the loop goes on without a camera
        cam.plugged.set()
        assert wait_for(lambda: svc.figures.frames_processed > before + 10, timeout=5)
        assert svc.health()["camera_connected"]
        assert svc.stats().as_dict()["reconnects"] >= 2 and cam.opens >= 3
    finally:
        svc.stop()


class CorruptingSource:
    """40 frames, every tenth of them not a colour image (what a broken driver hands over)."""

    fps, skipped, path = 30.0, 0, "fake"

    def __iter__(self):
        for i in range(40):
            img = np.zeros((320, 640), np.uint8) if i % 10 == 5 else np.full((320, 640, 3), 90, np.uint8)
            yield Frame(i, i / 30, img)
            time.sleep(0.005)

    def close(self):
        pass


def test_corrupt_frames_are_skipped_and_counted():
    def factory():
        return CorruptingSource()

    factory.uri = "fake"
    svc = fast_service(fast_config(source={"loop": False}), factory=factory)
    svc.start()
    try:
        assert wait_for(lambda: svc.capture.frames >= 36, timeout=5)
    finally:
        svc.stop()
    assert svc.stats().as_dict()["frames_corrupt"] == 4


def test_ready_and_watchdog_on_a_fake_notify_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(5)
    notifier = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "300000"})
    svc = fast_service(notifier=notifier)
    with TestClient(create_app(svc)):  # READY and the watchdog come from the API's event loop
        messages = []
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not (any("READY=1" in m for m in messages) and sum("WATCHDOG=1" in m for m in messages) >= 3):
            messages.append(sock.recv(4096).decode())
    sock.close()
    assert messages[0].startswith("READY=1")
    assert sum(m == "WATCHDOG=1" for m in messages) >= 3


def test_ready_comes_without_a_camera_and_the_watchdog_needs_the_loop(tmp_path):
    """No camera at boot: READY=1 when the API serves (health says degraded), not never; a stuck loop stops the pings."""
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(5)

    def no_camera():
        raise SourceError("camera /dev/video9: no such device")

    no_camera.uri = "/dev/video9"
    svc = fast_service(notifier=Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "3000000"}), factory=no_camera)
    with TestClient(create_app(svc)) as c:
        assert sock.recv(4096).decode().startswith("READY=1")
        h = c.get("/health").json()
        assert h["status"] == "degraded" and not h["camera_connected"]
        assert svc.watchdog_tick()  # the loop turns (it waits for frames)
        assert not svc.watchdog_tick(now=svc.heartbeat + 60)  # a loop stuck for a minute: no ping
    sock.close()


def test_notifier_abstract_socket_and_no_socket():
    assert not Notifier({}).enabled
    n = Notifier({"NOTIFY_SOCKET": "@appliance-test", "WATCHDOG_USEC": "900000"})
    assert n.address == "\0appliance-test" and n.watchdog_interval == pytest.approx(0.3)
    n.close()


def run_cli(args, **kw):
    return subprocess.run([sys.executable, "-m", "appliance.cli", *args], capture_output=True, text=True, timeout=60, **kw)


def test_serve_config_error_names_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[server]\nport = 99999\n")
    r = run_cli(["serve", "--config", str(bad)])
    assert r.returncode == 2 and "server.port" in r.stderr and "Traceback" not in r.stderr
    bad.write_text("[pipeline]\ntarget_fps = 'fast'\n")
    r = run_cli(["serve", "--config", str(bad)])
    assert r.returncode == 2 and "pipeline.target_fps" in r.stderr


def test_sigterm_stops_cleanly_within_5_s(tmp_path):
    import httpx

    cfg = tmp_path / "c.toml"
    cfg.write_text('[source]\nuri = "synthetic"\n[detector]\nbackend = "motion"\n[reid]\nenabled = false\n')
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(20)
    port = free_port()
    env = {**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "3000000"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "appliance.cli", "serve", "--config", str(cfg), "--port", str(port)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        got = [sock.recv(4096).decode()]
        while not got[-1].startswith("READY=1"):  # watchdog pings and the loop's status may come first: READY waits for the port
            assert got[-1] == "WATCHDOG=1" or got[-1].startswith("STATUS="), got
            got.append(sock.recv(4096).decode())
        r = httpx.get(f"http://127.0.0.1:{port}/health", timeout=5)
        assert r.status_code == 200 and r.json()["embedded_default_source"] is True
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=10)
        elapsed = time.monotonic() - t0
        rest = []
        sock.settimeout(0.5)
        try:
            while True:
                rest.append(sock.recv(4096).decode())
        except TimeoutError:
            pass
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    out = proc.stdout.read()
    assert rc == 0, out
    assert elapsed < 5.0
    assert "STOPPING=1" in rest
    assert "EMBEDDED DEFAULT" in out  # said in the log too


def test_loop_runs_at_most_target_fps_and_counts_the_rest():
    cfg = fast_config(pipeline={"target_fps": 10.0})
    svc = fast_service(cfg, factory=synthetic_factory(fps=40.0))
    svc.start()
    try:
        time.sleep(3.0)
        st = svc.stats().as_dict()
    finally:
        svc.stop()
    assert 8.0 <= st["processed_fps"] <= 11.0
    assert st["frames_skipped_over_rate"] > st["frames_processed"]  # three of every four
    assert st["frames_skipped"] == st["frames_skipped_over_rate"] + st["frames_skipped_busy"]


def test_service_stitches_a_dual_fisheye_source(tmp_path):
    """stitch.profile in the config: the loop tracks on the stitched panorama."""
    import cv2

    from appliance.camera.profiles import load_profile
    from appliance.camera.stitch import render_dual_fisheye
    from appliance.camera.synthetic import SyntheticSource
    from appliance.service.capture import SourceOpener

    scene = SyntheticSource(width=1280, height=640)
    dual = tmp_path / "dual.avi"
    vw = cv2.VideoWriter(str(dual), cv2.VideoWriter_fourcc(*"MJPG"), 15, (1280, 640))
    prof = load_profile("generic-dfe")
    for k in range(20):
        vw.write(render_dual_fisheye(scene.render(k / 15), prof, (1280, 640)))
    vw.release()
    cfg = fast_config(source={"uri": str(dual), "paced": False}, stitch={"profile": "generic-dfe", "equirect_size": "960x480"})
    svc = fast_service(cfg, factory=SourceOpener.from_config(cfg))
    svc.start()
    try:
        assert wait_for(lambda: svc.published is not None, timeout=10)
        assert svc.published.result.size == (960, 480)
        assert svc.capture.frame_size == (960, 480)
    finally:
        svc.stop()


def test_bad_profile_is_a_start_up_error():
    from appliance.errors import ConfigError
    from appliance.service.capture import SourceOpener

    with pytest.raises(ConfigError, match="known profiles"):
        SourceOpener.from_config(fast_config(stitch={"profile": "no-such-camera"}))


def test_the_camera_profile_is_read_once_not_on_every_reconnect(tmp_path):
    """A reconnect reopens the camera with the profile read at start-up (the file may be gone or half-written by then)."""
    import cv2

    from appliance.camera.profiles import load_profile
    from appliance.camera.stitch import render_dual_fisheye
    from appliance.camera.synthetic import SyntheticSource
    from appliance.resources import profiles_dir
    from appliance.service.capture import SourceOpener

    folder = tmp_path / "frames"
    folder.mkdir()
    prof = load_profile("generic-dfe")
    for k in range(3):
        cv2.imwrite(
            str(folder / f"{k:03d}.png"), render_dual_fisheye(SyntheticSource(width=640, height=320).render(k / 15), prof, (640, 320))
        )
    mine = tmp_path / "mine.toml"
    mine.write_text((profiles_dir() / "generic-dfe.toml").read_text())
    opener = SourceOpener.from_config(fast_config(source={"uri": str(folder), "paced": False}, stitch={"profile": str(mine)}))
    mine.write_text("this is [not a profile")  # edited (or removed) while the daemon runs
    for _ in range(2):  # two reconnects
        src = opener()
        first = next(iter(src))
        src.close()
        assert first.image.shape == (320, 640, 3)


def test_stats_report_the_detector_that_runs():
    """With the motion fallback running, /stats says 1 input per frame, not the configured 6 sections."""
    from appliance.pipeline import Pipeline

    cfg = fast_config()
    assert cfg.detection.band.sections == 6
    svc = fast_service(cfg)
    svc.step((Frame(0, 0.0, np.full((320, 640, 3), 90, np.uint8)), time.time()), time.monotonic())
    assert svc.stats().as_dict()["tiles_per_frame"] == 1
    assert isinstance(svc.pipeline, Pipeline) and svc.pipeline.detector.is_fallback
