"""Network streams (camera.stream): H.264 sent by ffmpeg over UDP, TCP, RTSP and SRT; loss, reconnect, bad URIs.

The sender is Debian's ``ffmpeg``, installed by ``tools/install_ffmpeg.sh`` where it is missing; where that fails
the tests that need it skip with the reason, except under CI, where they fail. The RTSP server is a small one here
(ffmpeg plays RTP into it, it serves RTSP over TCP with Basic authentication): ffmpeg itself can only receive RTSP.
"""

from __future__ import annotations

import base64
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import unavailable
from service_helpers import wait_for

from appliance.camera import stream
from appliance.camera.sources import describe_source, open_raw
from appliance.camera.stream import StreamSource, check_stream_uri, is_compressed_device, is_stream_uri, relay_input
from appliance.camera.uris import mask_credentials as mask
from appliance.devkit import HarnessError, ffmpeg_binary, free_port, stop_process
from appliance.errors import SourceError
from appliance.service.capture import CaptureThread, LatestFrame

ROOT = Path(__file__).resolve().parent.parent
H264 = ["-c:v", "libx264", "-preset", "ultrafast", "-tune", "zerolatency", "-g", "15", "-pix_fmt", "yuv420p"]


@pytest.fixture(scope="module")
def ffmpeg() -> str:
    try:
        return ffmpeg_binary(install=True)
    except HarnessError as exc:
        unavailable("ffmpeg", str(exc))


class Sender:
    """ffmpeg sending a synthetic clip (testsrc2) as H.264 in real time to ``output`` (its muxer and URL)."""

    def __init__(self, binary: str, output: list[str], size: str = "640x320", rate: int = 15):
        self.cmd = [binary, "-hide_banner", "-loglevel", "error", "-nostdin", "-re", "-f", "lavfi"]
        self.cmd += ["-i", f"testsrc2=size={size}:rate={rate}", *H264, *output]
        self.proc: subprocess.Popen | None = None

    def start(self) -> Sender:
        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return self

    def stop(self) -> None:
        if self.proc is not None:
            stop_process(self.proc, 5.0)
        self.proc = None


@pytest.fixture
def senders():
    started: list[Sender] = []
    yield started
    for s in started:
        s.stop()


def udp_sender(binary: str, port: int, size: str = "640x320") -> Sender:
    return Sender(binary, ["-f", "mpegts", f"udp://127.0.0.1:{port}?pkt_size=1316"], size=size)


def take(src: StreamSource, n: int) -> list:
    frames = []
    for frame in src:
        frames.append(frame)
        if len(frames) == n:
            break
    return frames


# -- UDP, TCP: frames, loss, reconnect -------------------------------------------------------------------------------


def test_udp_mpegts_frames_arrive_with_their_size(ffmpeg, senders):
    port = free_port(socket.SOCK_DGRAM)
    senders.append(udp_sender(ffmpeg, port, size="1280x640").start())
    started = time.monotonic()
    src = open_raw(f"udp://127.0.0.1:{port}")
    try:
        assert isinstance(src, StreamSource)
        frames = take(src, 5)
        assert time.monotonic() - started < 10.0
    finally:
        src.close()
    assert src.size == (1280, 640) and src.fps == 15.0 and src.path == f"udp://127.0.0.1:{port}"
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    assert all(f.image.shape == (640, 1280, 3) and f.image.dtype == np.uint8 for f in frames)
    stamps = [f.timestamp for f in frames]
    assert stamps == sorted(stamps) and stamps[-1] - stamps[0] < 5.0  # the arrival clock, in seconds


def test_a_stopped_sender_is_a_lost_stream_within_the_read_timeout(ffmpeg, senders):
    port = free_port(socket.SOCK_DGRAM)
    sender = udp_sender(ffmpeg, port).start()
    senders.append(sender)
    src = StreamSource(f"udp://127.0.0.1:{port}", read_timeout=1.5)
    frames = iter(src)
    next(frames)
    sender.stop()
    stopped = time.monotonic()
    with pytest.raises(SourceError, match=r"stream udp://127\.0\.0\.1:\d+: stream lost \(no frame for 1\.5 s"):
        for _ in range(1000):  # what was in flight, then the timeout
            next(frames)
    assert time.monotonic() - stopped < 6.0
    assert src._cap is None  # closed on the way out


def test_the_capture_thread_reconnects_when_the_sender_comes_back(ffmpeg, senders):
    port = free_port(socket.SOCK_DGRAM)
    url = f"udp://127.0.0.1:{port}"
    sender = udp_sender(ffmpeg, port).start()
    senders.append(sender)
    slot, stop = LatestFrame(), threading.Event()
    capture = CaptureThread(lambda: StreamSource(url, open_timeout=2.0, read_timeout=1.5), slot, False, (0.2, 0.5), stop)
    capture.start()
    try:
        assert wait_for(lambda: capture.frames >= 3, 10.0), capture.last_error
        sender.stop()
        assert wait_for(lambda: not capture.connected and capture.reconnects >= 1, 6.0)
        assert "stream lost" in capture.last_error or "cannot be opened" in capture.last_error
        before = capture.frames
        sender.start()
        assert wait_for(lambda: capture.connected and capture.frames >= before + 3, 10.0), capture.last_error
        got = slot.get(1.0)
        assert got is not None and got[0].image.shape == (320, 640, 3)
    finally:
        stop.set()
        capture.join(5)
    assert not capture.is_alive()


def test_mpegts_over_tcp(ffmpeg, senders):
    port = free_port()
    senders.append(Sender(ffmpeg, ["-f", "mpegts", f"tcp://127.0.0.1:{port}?listen=1"]).start())
    assert wait_for(lambda: _listening(port), 5.0)
    src = StreamSource(f"tcp://127.0.0.1:{port}")
    try:
        assert len(take(src, 3)) == 3 and src.size == (640, 320)
    finally:
        src.close()


def _listening(port: int) -> bool:
    """A TCP socket listening on ``port`` (/proc/net/tcp: connecting to find out would take ffmpeg's one client)."""
    with open("/proc/net/tcp") as f:
        return any(row.split()[1].endswith(f":{port:04X}") and row.split()[3] == "0A" for row in list(f)[1:])


# -- RTSP, through a small server ------------------------------------------------------------------------------------


class RtspServer:
    """RTSP over TCP (interleaved RTP) for one stream, relaying the RTP that ffmpeg plays to it; Basic auth.

    Enough of RFC 2326 for FFmpeg's client: OPTIONS, DESCRIBE (ffmpeg's own SDP), SETUP (TCP only), PLAY,
    GET_PARAMETER and TEARDOWN."""

    def __init__(self, binary: str, tmp: Path, user: str, password: str):
        self.credentials = base64.b64encode(f"{user}:{password}".encode()).decode()
        self.rtp = self._udp_pair()
        self.port = free_port()
        self.sdp_file = tmp / "stream.sdp"
        rtp_port = self.rtp[0].getsockname()[1]
        self.sender = Sender(binary, ["-f", "rtp", "-payload_type", "96", "-sdp_file", str(self.sdp_file), f"rtp://127.0.0.1:{rtp_port}"])
        self.listener = socket.create_server(("127.0.0.1", self.port))
        self.listener.settimeout(0.2)
        self.stop = threading.Event()
        self.players: list[socket.socket] = []
        self.authorised: list[str] = []
        self.lock = threading.Lock()
        self.threads = [threading.Thread(target=self._accept, daemon=True), threading.Thread(target=self._relay, daemon=True)]

    @staticmethod
    def _udp_pair() -> tuple[socket.socket, socket.socket]:
        """RTP on an even port and RTCP on the next (ffmpeg sends both; a closed port would refuse its RTCP)."""
        for _ in range(50):
            a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            a.bind(("127.0.0.1", 0))
            b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                b.bind(("127.0.0.1", a.getsockname()[1] + 1))
                a.settimeout(0.2)
                return a, b
            except OSError:
                a.close()
                b.close()
        raise RuntimeError("no two adjacent UDP ports")

    def start(self) -> RtspServer:
        self.sender.start()
        assert wait_for(lambda: self.sdp_file.exists() and "m=video" in self.sdp_file.read_text(), 10.0)
        for t in self.threads:
            t.start()
        return self

    def close(self) -> None:
        self.stop.set()
        self.sender.stop()
        for t in self.threads:
            t.join(2)
        for s in (self.listener, *self.rtp, *self.players):
            s.close()

    def _relay(self) -> None:
        while not self.stop.is_set():
            try:
                packet = self.rtp[0].recv(65536)
            except OSError:
                continue
            frame = b"$\x00" + len(packet).to_bytes(2, "big") + packet
            with self.lock:
                for p in list(self.players):
                    try:
                        p.sendall(frame)
                    except OSError:
                        self.players.remove(p)

    def _accept(self) -> None:
        while not self.stop.is_set():
            try:
                conn, _ = self.listener.accept()
            except OSError:
                continue
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        buf = b""
        conn.settimeout(0.2)
        while not self.stop.is_set():
            try:
                chunk = conn.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            while True:
                if buf[:1] == b"$":  # the client's RTCP, interleaved: not needed
                    if len(buf) < 4 or len(buf) < 4 + int.from_bytes(buf[2:4], "big"):
                        break
                    buf = buf[4 + int.from_bytes(buf[2:4], "big") :]
                    continue
                head, sep, rest = buf.partition(b"\r\n\r\n")
                if not sep:
                    break
                length = re.search(rb"(?im)^content-length:\s*(\d+)", head)
                body_len = int(length.group(1)) if length else 0
                if len(rest) < body_len:
                    break
                buf = rest[body_len:]
                try:
                    self._answer(conn, head.decode("latin-1"))
                except OSError:  # the client has gone
                    return

    def _answer(self, conn: socket.socket, request: str) -> None:
        method, url = request.split()[:2]
        cseq = re.search(r"(?im)^cseq:\s*(\d+)", request)
        headers = [f"CSeq: {cseq.group(1) if cseq else 0}"]
        auth = re.search(r"(?im)^authorization:\s*basic\s+(\S+)", request)
        status, body, play = "200 OK", "", False
        if method == "OPTIONS":
            headers.append("Public: OPTIONS, DESCRIBE, SETUP, PLAY, GET_PARAMETER, TEARDOWN")
        elif auth is None or auth.group(1) != self.credentials:
            status = "401 Unauthorized"
            headers.append('WWW-Authenticate: Basic realm="camera"')
        elif method == "DESCRIBE":
            self.authorised.append(auth.group(1))
            sdp = [line for line in self.sdp_file.read_text().splitlines() if line.strip()]
            at = next(i for i, line in enumerate(sdp) if line.startswith("m=video")) + 1
            body = "".join(f"{line}\r\n" for line in [*sdp[:at], "a=control:track0", *sdp[at:]])
            headers += ["Content-Type: application/sdp", f"Content-Base: {url.rstrip('/')}/", f"Content-Length: {len(body)}"]
        elif method == "SETUP":
            if "TCP" in request.upper():
                headers += ["Transport: RTP/AVP/TCP;unicast;interleaved=0-1", "Session: 12345678"]
            else:
                status = "461 Unsupported Transport"
        else:  # PLAY, GET_PARAMETER (a keep-alive), TEARDOWN
            headers.append("Session: 12345678")
            play = method == "PLAY"
        head = "".join(f"{h}\r\n" for h in headers)
        with self.lock:  # the answer whole, before any RTP that follows it
            conn.sendall(f"RTSP/1.0 {status}\r\n{head}\r\n{body}".encode())
            if play:
                self.players.append(conn)


@pytest.fixture
def rtsp_server(ffmpeg, tmp_path):
    server = RtspServer(ffmpeg, tmp_path, "viewer", "s3cret").start()
    yield server
    server.close()


def test_rtsp_with_credentials(rtsp_server):
    url = f"rtsp://viewer:s3cret@127.0.0.1:{rtsp_server.port}/live"
    src = open_raw(url)
    try:
        assert len(take(src, 3)) == 3 and src.size == (640, 320)
    finally:
        src.close()
    assert rtsp_server.authorised  # the URI's user:password reached the camera as HTTP Basic
    assert src.path == f"rtsp://viewer:***@127.0.0.1:{rtsp_server.port}/live"


def test_rtsp_wrong_password_is_refused_and_never_shown(rtsp_server):
    url = f"rtsp://viewer:wrong-Pa55@127.0.0.1:{rtsp_server.port}/live"
    with pytest.raises(SourceError) as err:
        StreamSource(url, open_timeout=5.0)
    assert "wrong-Pa55" not in str(err.value) and "viewer:***@" in str(err.value)
    assert "refused, not found, not authorised" in str(err.value)


# -- SRT, through the ffmpeg program ---------------------------------------------------------------------------------


def test_srt_through_the_ffmpeg_relay(ffmpeg, senders):
    port = free_port(socket.SOCK_DGRAM)
    sender = Sender(ffmpeg, ["-f", "mpegts", f"srt://127.0.0.1:{port}?mode=listener"]).start()
    senders.append(sender)
    time.sleep(0.5)  # the listener up before the caller calls
    src = open_raw(f"srt://127.0.0.1:{port}?mode=caller")
    assert isinstance(src, StreamSource) and src._relay is not None
    relay = src._relay.proc
    frames = iter(src)
    assert [next(frames).image.shape for _ in range(3)] == [(320, 640, 3)] * 3
    sender.stop()
    stopped = time.monotonic()
    with pytest.raises(SourceError, match="stream lost"):
        for _ in range(1000):
            next(frames)
    assert time.monotonic() - stopped < 8.0
    assert relay.poll() is not None  # the relay ended with the source


# -- what cannot be opened -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "uri, why",
    [
        ("udp://127.0.0.1:notaport", "malformed URI"),
        ("rtsp:///live", "no host"),
        ("srt://127.0.0.1", "no port"),
        ("tcp://camera.local", "no port"),
    ],
)
def test_malformed_uris(uri, why):
    with pytest.raises(SourceError, match=why):
        open_raw(uri)


def test_unreachable_streams_are_clear_errors():
    closed = free_port()
    started = time.monotonic()
    with pytest.raises(SourceError, match=rf"stream rtsp://127\.0\.0\.1:{closed}/live: cannot be opened \(refused"):
        open_raw(f"rtsp://127.0.0.1:{closed}/live")
    assert time.monotonic() - started < 5.0
    silent = free_port(socket.SOCK_DGRAM)
    with pytest.raises(SourceError, match="no MPEG-TS arrived within 1 s"):
        StreamSource(f"udp://127.0.0.1:{silent}", open_timeout=1.0)


def test_a_password_in_the_uri_never_appears(tmp_path):
    closed = free_port()
    uri = f"rtsp://admin:Secr3t-pw@127.0.0.1:{closed}/stream1"
    with pytest.raises(SourceError) as err:
        open_raw(uri)
    assert "Secr3t-pw" not in str(err.value) and "admin:***@" in str(err.value)
    assert describe_source(uri) == f"rtsp://admin:***@127.0.0.1:{closed}/stream1"
    # nor in what FFmpeg and OpenCV print on their own (a child process: their output is the C library's)
    code = f"from appliance.camera.sources import open_raw\ntry:\n    open_raw({uri!r})\nexcept Exception as e:\n    print(e)\n"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert "admin:***@" in r.stdout and "Secr3t-pw" not in r.stdout + r.stderr
    assert mask("srt://cam:9000?mode=caller&passphrase=0123456789ab") == "srt://cam:9000?mode=caller&passphrase=***"
    assert describe_source("srt://cam:9000?passphrase=0123456789ab") == "srt://cam:9000?passphrase=***"


def test_relayed_sources_need_the_ffmpeg_program(monkeypatch):
    monkeypatch.setattr(stream.shutil, "which", lambda name: None)
    with pytest.raises(SourceError, match=r"needs the ffmpeg program .*no SRT.*tools/install_ffmpeg\.sh"):
        StreamSource("srt://127.0.0.1:9000")


# -- routing, the V4L2 relay's arguments, fps ------------------------------------------------------------------------


def test_routing():
    assert all(is_stream_uri(u) for u in ("rtsp://c/x", "RTMP://c/app/key", "srt://c:1", "udp://@:5000", "tcp://c:1"))
    assert not any(is_stream_uri(u) for u in ("http://c/x.mjpg", "/dev/video0", "clip.mp4", "synthetic"))
    assert is_compressed_device("/dev/video4?fourcc=H264") and is_compressed_device("v4l2:///dev/video4?fourcc=hevc")
    assert not is_compressed_device("/dev/video4?fourcc=MJPG") and not is_compressed_device("/dev/video4")
    with pytest.raises(SourceError, match="camera /dev/video97: no such device"):
        open_raw("/dev/video97?fourcc=H264")
    check_stream_uri("udp://@:5000")  # every interface
    check_stream_uri("srt://:9000?mode=listener")


def test_v4l2_relay_arguments():
    args, name = relay_input("/dev/video4?size=1920x960&fps=29.97&fourcc=H264")
    assert name == "camera /dev/video4"
    assert args == ["-f", "v4l2", "-input_format", "h264", "-video_size", "1920x960", "-framerate", "29.97", "-i", "/dev/video4"]
    assert relay_input("v4l2:///dev/video2?fourcc=H265")[0] == ["-f", "v4l2", "-input_format", "hevc", "-i", "/dev/video2"]
    with pytest.raises(SourceError, match="size must be WxH"):
        relay_input("/dev/video4?size=big&fourcc=H264")


class FakeCapture:
    def __init__(self, images, fps):
        self.images, self.fps = list(images), fps

    def isOpened(self):
        return True

    def read(self):
        return (True, self.images.pop(0)) if self.images else (False, None)

    def get(self, prop):
        return self.fps

    def release(self):
        pass


@pytest.mark.parametrize("reported, fps", [(29.97, 29.97), (90000.0, 0.0), (0.0, 0.0)])
def test_fps_is_the_streams_when_plausible(reported, fps):
    img = np.zeros((32, 64, 3), np.uint8)
    src = StreamSource("rtsp://cam/x", open_capture=lambda *a: FakeCapture([img, np.zeros((4, 4), np.uint8), img], reported))
    assert src.fps == fps and src.size == (64, 32)
    with pytest.raises(SourceError, match="stream lost"):
        list(src)
    assert src.skipped == 1  # the frame that was no picture
