"""Network cameras and H.264/HEVC V4L2 devices, decoded by FFmpeg: the FFmpeg inside OpenCV's wheel.

``rtsp://``, ``rtmp://``, ``udp://`` and ``tcp://`` (MPEG-TS) are opened by it directly. It was built without SRT and
without V4L2 input, so ``srt://`` and ``/dev/videoN?fourcc=H264`` (or ``HEVC``) go through the ``ffmpeg`` program
(Debian's: tools/install_ffmpeg.sh), which copies the compressed stream undecoded into a pipe as MPEG-TS; the decoding
happens here either way.

A stream's own clock is not to be trusted (it starts anywhere, wraps, and jumps when the sender restarts), so frames
are stamped when they arrive, and a stream that stops is a SourceError: the capture thread reconnects with backoff.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import subprocess
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit

import cv2
import numpy as np

from ..errors import SourceError
from .frames import Frame
from .live import parse_camera_uri
from .uris import mask_credentials

log = logging.getLogger(__name__)

#: what OpenCV's FFmpeg opens itself, and what goes through the ffmpeg program
DIRECT_SCHEMES = ("rtsp", "rtmp", "udp", "tcp")
RELAYED_SCHEMES = ("srt",)
STREAM_SCHEMES = DIRECT_SCHEMES + RELAYED_SCHEMES
#: V4L2 pixel formats of compressed video -> ffmpeg's name for its v4l2 input_format
COMPRESSED_FOURCCS = {"H264": "h264", "HEVC": "hevc", "H265": "hevc"}

OPEN_TIMEOUT_S = 10.0  # connect and probe: a camera's keyframe interval can be several seconds
READ_TIMEOUT_S = 5.0  # no frame for this long: the stream is lost
# One decoder thread: FFmpeg's frame threading holds one frame per extra thread (OpenCV asks for one per core), each a
# frame interval of latency. One core decodes 1280x720 in ~2.5 ms and 3840x1920 in ~20 ms here (docs/benchmarks.md).
DECODER_THREADS = 1


def scheme_of(uri: str) -> str:
    return uri.partition("://")[0].lower() if "://" in uri else ""


def is_stream_uri(uri: str) -> bool:
    """A network stream this module opens (rtsp, rtmp, srt, udp, tcp)."""
    return scheme_of(uri) in STREAM_SCHEMES


def device_fourcc(uri: str) -> str:
    """The ``fourcc`` a V4L2 URI asks for, upper case ("" when none)."""
    query = uri.partition("?")[2]
    return next((v.upper() for k, v in reversed(parse_qsl(query)) if k == "fourcc"), "")


def is_compressed_device(uri: str) -> bool:
    """A V4L2 device asked for H.264 or HEVC (``/dev/video4?fourcc=H264``): a stream, not a V4L2Source."""
    return uri.startswith(("/dev/video", "v4l2://")) and device_fourcc(uri) in COMPRESSED_FOURCCS


def check_stream_uri(uri: str) -> None:
    """A SourceError naming what is wrong with a malformed stream URI (no host, no port, a port that is no number)."""
    scheme = scheme_of(uri)
    try:
        parts = urlsplit(uri)
        port = parts.port
    except ValueError as exc:
        raise SourceError(f"stream {mask_credentials(uri)}: malformed URI ({exc})") from None
    # udp and srt listen on every interface without a host (udp://@:5000, srt://:9000?mode=listener)
    if not parts.hostname and scheme not in ("udp", "srt"):
        raise SourceError(f"stream {mask_credentials(uri)}: malformed URI (no host)")
    if port is None and scheme in ("udp", "tcp", "srt"):
        raise SourceError(f"stream {mask_credentials(uri)}: malformed URI (no port: {scheme}://HOST:PORT)")


def relay_input(uri: str) -> tuple[list[str], str]:
    """The ffmpeg program's input arguments for a relayed source, and what messages call it."""
    if scheme_of(uri) == "srt":
        return ["-i", uri], f"stream {mask_credentials(uri)}"
    device, kw = parse_camera_uri(_without_fourcc(uri))
    args = ["-f", "v4l2", "-input_format", COMPRESSED_FOURCCS[device_fourcc(uri)]]
    if "width" in kw:
        args += ["-video_size", f"{kw['width']}x{kw['height']}"]
    if "fps" in kw:
        args += ["-framerate", f"{kw['fps']:g}"]
    return [*args, "-i", device], f"camera {device}"


def _without_fourcc(uri: str) -> str:
    path, _, query = uri.partition("?")
    rest = [(k, v) for k, v in parse_qsl(query) if k != "fourcc"]
    return f"{path}?{urlencode(rest)}" if rest else path


def direct_url(uri: str) -> str:
    """The URL handed to FFmpeg: udp survives its receive buffer overflowing (a stall of the capture thread costs a
    damaged frame, not the connection)."""
    if scheme_of(uri) != "udp" or "overrun_nonfatal" in uri:
        return uri
    return f"{uri}{'&' if '?' in uri else '?'}overrun_nonfatal=1"


class _Relay:
    """The ffmpeg program copying a source it alone can read into a pipe as MPEG-TS (no decoding, little CPU)."""

    def __init__(self, input_args: list[str], name: str, binary: str):
        read_fd, write_fd = os.pipe()
        # a short probe: the stream is only copied, and the decoder here probes it again (ffmpeg's default took 5 s of
        # an SRT stream before it passed anything on)
        cmd = [binary, "-hide_banner", "-nostdin", "-loglevel", "error", "-probesize", "1000000", "-analyzeduration", "500000"]
        cmd += input_args
        # flush_packets: each packet into the pipe at once, not when a 32 KB buffer fills (a small P frame would wait)
        cmd += ["-map", "0:v:0", "-c", "copy", "-f", "mpegts", "-omit_video_pes_length", "0", "-flush_packets", "1", "pipe:1"]
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=write_fd, stderr=subprocess.PIPE, start_new_session=True)
        except OSError as exc:
            os.close(read_fd)
            raise SourceError(f"{name}: the ffmpeg program cannot be started ({exc})") from None
        finally:
            os.close(write_fd)  # the child's copy is the only writer: its exit is the pipe's end
        # non-blocking: FFmpeg then waits in its own loop, where the read timeout can end the wait
        os.set_blocking(read_fd, False)
        self.fd = read_fd
        self.url = f"pipe:{read_fd}"
        self.errors: deque[str] = deque(maxlen=8)
        threading.Thread(target=self._drain, name="stream-relay-log", daemon=True).start()

    def _drain(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            text = line.decode("utf-8", "replace").strip()
            if text:
                self.errors.append(mask_credentials(text))

    def why(self) -> str:
        """What ffmpeg said, if it has ended (its last line), else ""."""
        if self.proc.poll() is None:
            return ""
        time.sleep(0.05)  # its last words may still be in the pipe
        said = "; ".join(list(self.errors)[-2:])
        return f"ffmpeg exited with status {self.proc.returncode}" + (f": {said}" if said else "")

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(2)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


def _open_ffmpeg(url: str, open_timeout: float, read_timeout: float, threads: int) -> Any:
    params = [
        cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
        int(open_timeout * 1000),
        cv2.CAP_PROP_READ_TIMEOUT_MSEC,
        int(read_timeout * 1000),
        cv2.CAP_PROP_N_THREADS,
        threads,
    ]
    return cv2.VideoCapture(url, cv2.CAP_FFMPEG, params)


class StreamSource:
    """An H.264/HEVC (or any FFmpeg-decodable) stream: rtsp, rtmp, udp and tcp MPEG-TS, srt, a V4L2 H.264 device.

    Opening connects, probes and decodes a first frame (within ``open_timeout``), or raises SourceError. Frames are
    stamped on the arrival clock; ``fps`` is the stream's own figure where it gives a plausible one, else 0. No frame
    for ``read_timeout`` (the sender stopped, the network dropped, the stream ended) raises SourceError. OpenCV's
    FFmpeg options can be set in OPENCV_FFMPEG_CAPTURE_OPTIONS (``rtsp_transport;udp``); without it RTSP prefers TCP.
    """

    def __init__(
        self,
        uri: str,
        *,
        open_timeout: float = OPEN_TIMEOUT_S,
        read_timeout: float = READ_TIMEOUT_S,
        threads: int = DECODER_THREADS,
        open_capture: Callable[[str, float, float, int], Any] | None = None,
        ffmpeg: str | None = None,
    ):
        self.uri = uri
        self.path = mask_credentials(uri)  # what /stats, the log and every message show: never the password
        self.skipped = 0
        self.fps = 0.0
        self.read_timeout = read_timeout
        self._relay: _Relay | None = None
        self._cap: Any = None
        self._first: np.ndarray | None = None
        relayed = is_compressed_device(uri) or scheme_of(uri) in RELAYED_SCHEMES
        if not is_compressed_device(uri):
            check_stream_uri(uri)
        self.name = f"stream {self.path}"
        if relayed:
            input_args, self.name = relay_input(uri)
            if is_compressed_device(uri):
                device = input_args[-1]
                if not Path(device).exists():
                    raise SourceError(f"camera {device}: no such device")
            binary = ffmpeg or shutil.which("ffmpeg")
            if binary is None:
                what = "SRT" if scheme_of(uri) == "srt" else "V4L2 input"
                raise SourceError(
                    f"{self.name}: needs the ffmpeg program (the FFmpeg inside OpenCV has no {what}): "
                    "install Debian's ffmpeg (tools/install_ffmpeg.sh)"
                )
            self._relay = _Relay(input_args, self.name, binary)
            url = self._relay.url
        else:
            url = direct_url(uri)
        started = time.monotonic()
        try:
            cap = (open_capture or _open_ffmpeg)(url, open_timeout, read_timeout, threads)
            if not cap.isOpened():
                cap.release()
                raise SourceError(f"{self.name}: cannot be opened ({self._why_not_opened(time.monotonic() - started, open_timeout)})")
            self._cap = cap
            ok, first = cap.read()
            if not ok or first is None:
                raise SourceError(f"{self.name}: opened, but no frame could be decoded within {read_timeout:g} s{self._relay_said()}")
        except BaseException:
            self.close()
            raise
        self._first = first
        self.size = (first.shape[1], first.shape[0])
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if 1.0 <= fps <= 240.0 else 0.0  # RTSP often reports its 90 kHz clock, or nothing
        log.info(
            "%s: %dx%d, %s fps, first frame after %.2f s",
            self.name,
            *self.size,
            f"{self.fps:g}" if self.fps else "unknown",
            time.monotonic() - started,
        )

    def _relay_said(self) -> str:
        why = self._relay.why() if self._relay is not None else ""
        return f" ({why})" if why else ""

    def _why_not_opened(self, elapsed: float, open_timeout: float) -> str:
        if self._relay is not None and (why := self._relay.why()):
            return why
        if elapsed >= open_timeout - 0.5:
            if scheme_of(self.uri) == "udp":
                return f"no MPEG-TS arrived within {open_timeout:g} s: is the sender running and sending to this address and port?"
            return f"no video within {open_timeout:g} s: unreachable, or nothing streaming there"
        return "refused, not found, not authorised, or no video stream in it"

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self._first = None
        if self._relay is not None:
            self._relay.close()
            self._relay = None

    def __iter__(self) -> Iterator[Frame]:
        img, index = self._first, 0
        self._first = None
        try:
            while self._cap is not None:
                if img is None:
                    ok, img = self._cap.read()
                    if not ok:
                        raise SourceError(
                            f"{self.name}: stream lost (no frame for {self.read_timeout:g} s, or it ended){self._relay_said()}"
                        )
                if img is None or img.ndim != 3:
                    self.skipped += 1
                else:
                    # the arrival on the monotonic clock: no steps, and a reconnect reads as a gap, not as time going back
                    yield Frame(index, time.monotonic(), img)
                    index += 1
                img = None
        finally:
            self.close()
