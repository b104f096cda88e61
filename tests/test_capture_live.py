"""Live sources without hardware: V4L2 against a fake device, MJPEG over a local HTTP server, camera listing."""

import http.server
import threading
import time

import cv2
import numpy as np
import pytest
from service_helpers import wait_for

from appliance.camera.live import MjpegHttpSource, V4L2Source, parse_camera_uri
from appliance.camera.sources import open_source
from appliance.camera.usb import find_cameras, format_cameras
from appliance.errors import SourceError
from appliance.service.capture import CaptureThread, LatestFrame


def jpeg(value: int, size=(64, 32)) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", np.full((size[1], size[0], 3), value, np.uint8))
    return buf.reshape(1, -1)


class FakeV4L2Device:
    """What cv2.VideoCapture(dev, CAP_V4L2) does for a UVC camera, scripted.

    It offers only ``modes`` (fourcc, w, h, fps); it hands out raw MJPEG buffers
    when RGB conversion is off; ``plugged`` can be cleared to unplug it.
    """

    def __init__(self, modes, frames=None, corrupt_every=0):
        self.modes = modes
        self.mode = modes[0]
        self.props = {}
        self.convert_rgb = True
        self.plugged = True
        self.opened = True
        self.count = 0
        self.corrupt_every = corrupt_every
        self.frames = frames

    def isOpened(self):
        return self.opened

    def set(self, prop, value):
        self.props[prop] = value
        if prop == cv2.CAP_PROP_CONVERT_RGB:
            self.convert_rgb = bool(value)
            return True
        if prop in (cv2.CAP_PROP_FOURCC, cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT, cv2.CAP_PROP_FPS):
            want = dict(self.props)
            fourcc = "".join(chr((int(want.get(cv2.CAP_PROP_FOURCC, 0)) >> 8 * i) & 0xFF) for i in range(4))

            # the driver picks the offered mode nearest to what was asked
            def cost(m):
                return (
                    (m[0] != fourcc) * 1e6
                    + abs(m[1] - want.get(cv2.CAP_PROP_FRAME_WIDTH, m[1]))
                    + abs(m[3] - want.get(cv2.CAP_PROP_FPS, m[3]))
                )

            self.mode = min(self.modes, key=cost)
        return True

    def get(self, prop):
        f, w, h, fps = self.mode
        return {
            cv2.CAP_PROP_FOURCC: float(cv2.VideoWriter_fourcc(*f)),
            cv2.CAP_PROP_FRAME_WIDTH: float(w),
            cv2.CAP_PROP_FRAME_HEIGHT: float(h),
            cv2.CAP_PROP_FPS: float(fps),
            cv2.CAP_PROP_BUFFERSIZE: self.props.get(cv2.CAP_PROP_BUFFERSIZE, 4),
        }.get(prop, 0.0)

    def read(self):
        if not self.plugged:
            return False, None
        self.count += 1
        time.sleep(0.002)
        if self.corrupt_every and self.count % self.corrupt_every == 0:
            data = jpeg(self.count % 200)
            data = data.copy()
            data[0, 20:200] = 0  # a damaged JPEG: header intact, entropy data gone
            return True, data[:, :150]
        if self.convert_rgb:
            return True, np.full((self.mode[2], self.mode[1], 3), self.count % 200, np.uint8)
        return True, jpeg(self.count % 200, (self.mode[1], self.mode[2]))

    def release(self):
        self.opened = False


THETA_S_MODES = [("MJPG", 1280, 720, 15.0), ("MJPG", 640, 360, 15.0), ("YUYV", 640, 360, 5.0)]


def test_v4l2_negotiates_with_what_the_device_offers():
    dev = FakeV4L2Device(THETA_S_MODES)
    src = V4L2Source("/dev/video7", 1920, 1080, 30.0, "MJPG", open_capture=lambda d: dev)
    assert (src.fourcc, src.size, src.fps) == ("MJPG", (1280, 720), 15.0)
    assert dev.props[cv2.CAP_PROP_BUFFERSIZE] == 1  # fresh frames, no driver queue
    assert src.raw_mjpeg  # JPEG bytes are decoded here, where corruption can be counted
    frames = [f for _, f in zip(range(3), src)]
    assert frames[0].image.shape == (720, 1280, 3)
    src2 = V4L2Source("/dev/video7", 640, 360, 5.0, "YUYV", open_capture=lambda d: FakeV4L2Device(THETA_S_MODES))
    assert (src2.fourcc, src2.size) == ("YUYV", (640, 360)) and not src2.raw_mjpeg
    assert next(iter(src2)).image.shape == (360, 640, 3)


def test_v4l2_corrupt_mjpeg_frames_are_skipped_and_counted():
    dev = FakeV4L2Device(THETA_S_MODES, corrupt_every=4)
    src = V4L2Source("/dev/video7", open_capture=lambda d: dev)
    got = [f for _, f in zip(range(30), src)]
    assert len(got) == 30 and src.skipped == 9  # every 4th of the 39 reads it took
    assert [f.index for f in got] == list(range(30))


def test_v4l2_unplugged_raises_and_missing_device_is_clear():
    dev = FakeV4L2Device(THETA_S_MODES)
    src = V4L2Source("/dev/video7", open_capture=lambda d: dev)
    it = iter(src)
    next(it)
    dev.plugged = False
    with pytest.raises(SourceError, match="unplugged"):
        next(it)
    with pytest.raises(SourceError, match="no such device"):
        V4L2Source("/dev/video-nonexistent-99")
    with pytest.raises(SourceError, match="no such device"):
        open_source("/dev/video99?size=1280x720")


def test_camera_unplug_and_replug_through_the_capture_thread():
    devices = []
    plugged = threading.Event()
    plugged.set()

    def opener(_):
        if not plugged.is_set():
            raise SourceError("camera /dev/video7: no such device")
        devices.append(FakeV4L2Device(THETA_S_MODES))
        return devices[-1]

    def factory():
        return V4L2Source("/dev/video7", open_capture=opener)

    slot, stop = LatestFrame(), threading.Event()
    cap = CaptureThread(factory, slot, loop_files=False, backoff=(0.02, 0.1), stop=stop)
    cap.start()
    try:
        assert wait_for(lambda: cap.frames > 5)
        plugged.clear()
        devices[-1].plugged = False
        assert wait_for(lambda: not cap.connected, timeout=5)
        n = cap.frames
        time.sleep(0.3)
        assert cap.frames == n and cap.reconnects >= 2  # it keeps trying, with backoff
        plugged.set()
        assert wait_for(lambda: cap.frames > n + 5, timeout=5) and cap.connected
    finally:
        stop.set()
        cap.join(5)


def test_camera_uri_options():
    assert parse_camera_uri("/dev/video2?size=1920x960&fps=29.97&fourcc=yuyv") == (
        "/dev/video2",
        {"width": 1920, "height": 960, "fps": 29.97, "fourcc": "YUYV"},
    )
    assert parse_camera_uri("v4l2:///dev/video0") == ("/dev/video0", {})
    with pytest.raises(SourceError, match="size must be"):
        parse_camera_uri("/dev/video0?size=big")
    with pytest.raises(SourceError, match="fourcc"):
        parse_camera_uri("/dev/video0?fourcc=H264")


class MjpegHandler(http.server.BaseHTTPRequestHandler):
    parts: list[bytes] = []
    with_length = True
    posted: list[bytes] = []
    requests: list[tuple[str, str | None]] = []

    def log_message(self, *args):
        pass

    def _stream(self):
        self.send_response(200)
        self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
        self.end_headers()
        for p in self.parts:
            head = b"--frame\r\nContent-Type: image/jpeg\r\n"
            if self.with_length:
                head += b"Content-Length: %d\r\n" % len(p)
            self.wfile.write(head + b"\r\n" + p + b"\r\n")
            self.wfile.flush()

    def do_GET(self):
        MjpegHandler.requests.append((self.path, self.headers.get("Authorization")))
        if self.path == "/plain":
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(b"<html></html>")
            return
        self._stream()

    def do_POST(self):
        n = int(self.headers.get("Content-Length", 0))
        MjpegHandler.posted.append(self.rfile.read(n))
        self._stream()


@pytest.fixture
def mjpeg_server():
    good = [jpeg(v).tobytes() for v in (10, 60, 110)]
    broken = bytearray(jpeg(200).tobytes())
    broken[30:120] = b"\0" * 90
    MjpegHandler.parts = [good[0], bytes(broken[:100]), good[1], good[2]]
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), MjpegHandler)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    yield f"127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()


@pytest.mark.parametrize("with_length", [True, False])
def test_http_mjpeg_stream(mjpeg_server, with_length):
    MjpegHandler.with_length = with_length
    src = open_source(f"http://{mjpeg_server}/stream")
    assert isinstance(src, MjpegHttpSource) and src.boundary == "frame"
    frames = []
    with pytest.raises(SourceError, match="ended"):
        for f in src:
            frames.append(f)
    assert [int(f.image[0, 0, 0]) // 10 for f in frames] == [1, 6, 11]  # JPEG rounding aside: 10, 60, 110
    assert src.skipped == 1


def test_osc_live_preview_posts_the_command(mjpeg_server):
    MjpegHandler.with_length = True
    MjpegHandler.posted.clear()
    src = open_source(f"osc://{mjpeg_server}")
    first = next(iter(src))
    assert first.image.shape == (32, 64, 3)
    assert b"camera.getLivePreview" in MjpegHandler.posted[0]
    src.close()


def test_http_not_a_stream_or_unreachable(mjpeg_server):
    with pytest.raises(SourceError, match="not a multipart"):
        MjpegHttpSource(f"http://{mjpeg_server}/plain")
    with pytest.raises(SourceError, match="cannot connect"):
        MjpegHttpSource("http://127.0.0.1:9/none", timeout=2)


def test_a_password_in_the_url_is_sent_as_basic_auth_and_never_shown(mjpeg_server):
    """An IP camera's http://user:secret@host/...: the request carries it as HTTP Basic, no message names it."""
    import base64

    MjpegHandler.with_length = True
    MjpegHandler.requests.clear()
    src = open_source(f"http://viewer:s%3Acret@{mjpeg_server}/stream")
    assert next(iter(src)).image.shape == (32, 64, 3)
    src.close()
    path, auth = MjpegHandler.requests[-1]
    assert path == "/stream" and auth == "Basic " + base64.b64encode(b"viewer:s:cret").decode()
    assert "cret" not in src.url and src.url == f"http://viewer:***@{mjpeg_server}/stream"
    with pytest.raises(SourceError) as refused:
        MjpegHttpSource("http://viewer:s3cret@127.0.0.1:9/none", timeout=2)
    assert "s3cret" not in str(refused.value) and "viewer:***@" in str(refused.value)


def make_sysfs(root, nodes):
    """/sys/class/video4linux/videoN/device -> .../usbX/X-Y/X-Y:1.0 with idVendor/idProduct in X-Y."""
    v4l = root / "class" / "video4linux"
    v4l.mkdir(parents=True)
    for i, (vid, pid) in enumerate(nodes):
        usbdev = root / "devices" / f"usb{i}" / f"{i}-1"
        iface = usbdev / f"{i}-1:1.0"
        iface.mkdir(parents=True)
        (usbdev / "idVendor").write_text(f"{vid}\n")
        (usbdev / "idProduct").write_text(f"{pid}\n")
        node = v4l / f"video{i}"
        node.mkdir()
        (node / "device").symlink_to(iface)
    return v4l


def test_cameras_found_and_matched(tmp_path):
    sysfs = make_sysfs(tmp_path, [("05ca", "2711"), ("046d", "0825")])
    cams, notes = find_cameras(usb_list=[(0x05CA, 0x2711, "1-2"), (0x046D, 0x0825, "1-3"), (0x04E8, 0x1234, "1-4")], sysfs=sysfs)
    assert [c.name for c in cams] == ["Ricoh Theta S (live streaming)", "Samsung device 04e8:1234"]
    theta, gear = cams
    assert theta.video_devices == ["/dev/video0"] and theta.profile == "theta-s"
    assert gear.profile == "gear360" and gear.video_devices == []
    text = format_cameras(cams, notes)
    assert "Theta S" in text and "/dev/video0" in text and "theta-s" in text


def test_cameras_with_nothing_attached(tmp_path):
    cams, notes = find_cameras(usb_list=[], sysfs=tmp_path / "absent")
    assert cams == [] and any("no video devices" in n for n in notes)
    assert format_cameras(cams, notes).startswith("no spherical camera found")


def test_cameras_without_libusb(monkeypatch, tmp_path):
    import usb.core

    def no_backend(*a, **k):
        raise usb.core.NoBackendError("No backend available")

    monkeypatch.setattr(usb.core, "find", no_backend)
    cams, notes = find_cameras(sysfs=make_sysfs(tmp_path, [("05ca", "2712")]))
    assert any("libusb is not available" in n for n in notes)
    assert [c.name for c in cams] == ["Ricoh Theta V"]  # sysfs still tells


def test_cameras_command_runs_here(capsys):
    from appliance.cli import main

    assert main(["cameras"]) == 0
    out = capsys.readouterr().out
    assert out.strip()
