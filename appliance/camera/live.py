"""Live cameras: V4L2 devices (USB cameras in streaming mode) and HTTP MJPEG streams (Open Spherical Camera previews)."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from ..errors import SourceError
from .frames import Frame
from .uris import mask_credentials, split_credentials

log = logging.getLogger(__name__)


def _fourcc_str(value: float) -> str:
    v = int(value)
    return "".join(chr((v >> (8 * i)) & 0xFF) for i in range(4)).strip("\0")


class V4L2Source:
    """A V4L2 camera through OpenCV's V4L2 backend.

    Asks for the pixel format (MJPG or YUYV), size and rate, then reads back
    what the driver granted. A one-frame driver buffer keeps frames fresh. With
    MJPG the JPEG bytes are fetched undecoded and decoded here, so a corrupt
    frame is skipped and counted instead of ending the stream. A failed read
    (the camera unplugged) raises SourceError; the capture thread reconnects.
    """

    def __init__(
        self,
        device: str,
        width: int = 1280,
        height: int = 720,
        fps: float = 15.0,
        fourcc: str = "MJPG",
        open_capture=None,
        fail_after: int = 30,
    ):
        self.device = device
        self.path = device
        self.skipped = 0
        self.fail_after = fail_after  # consecutive corrupt frames that mean the stream itself is broken
        opener = open_capture or (lambda dev: cv2.VideoCapture(dev, cv2.CAP_V4L2))
        if open_capture is None and not Path(device).exists():
            raise SourceError(f"camera {device}: no such device")
        cap = opener(device)
        if not cap.isOpened():
            raise SourceError(f"camera {device}: cannot be opened (busy, or not a video capture device)")
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        cap.set(cv2.CAP_PROP_FPS, fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self.fourcc = _fourcc_str(cap.get(cv2.CAP_PROP_FOURCC)) or fourcc
        self.raw_mjpeg = self.fourcc == "MJPG" and bool(cap.set(cv2.CAP_PROP_CONVERT_RGB, 0))
        self.size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        self.fps = float(cap.get(cv2.CAP_PROP_FPS) or fps)
        self.requested = (fourcc, width, height, fps)
        if (self.fourcc, *self.size) != (fourcc, width, height) or abs(self.fps - fps) > 0.5:
            log.info(
                "camera %s: asked for %s %dx%d@%g, got %s %dx%d@%g", device, fourcc, width, height, fps, self.fourcc, *self.size, self.fps
            )
        self._cap = cap

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __iter__(self) -> Iterator[Frame]:
        index, corrupt_run = 0, 0
        while self._cap is not None:
            ok, data = self._cap.read()
            if not ok or data is None:
                self.close()
                raise SourceError(f"camera {self.device}: no frame (unplugged?)")
            img = data
            if self.raw_mjpeg or (data.ndim <= 2 and data.shape[0] == 1):
                img = cv2.imdecode(np.frombuffer(data.tobytes(), np.uint8), cv2.IMREAD_COLOR) if data.size else None
            if img is None or img.ndim != 3:
                self.skipped += 1
                corrupt_run += 1
                if corrupt_run >= self.fail_after:
                    self.close()
                    raise SourceError(f"camera {self.device}: {corrupt_run} corrupt frames in a row")
                continue
            corrupt_run = 0
            yield Frame(index, time.time(), img)
            index += 1


class MjpegHttpSource:
    """An MJPEG stream over HTTP (multipart/x-mixed-replace), e.g. an Open Spherical Camera's live preview.

    ``osc://HOST`` posts camera.getLivePreview to http://HOST/osc/commands/execute
    (the Samsung Gear 360 and other OSC cameras on Wi-Fi). A part that is not
    a decodable JPEG is skipped and counted.
    """

    def __init__(self, url: str, timeout: float = 10.0, max_part: int = 16 * 2**20):
        import base64
        import urllib.request

        self.url = mask_credentials(url)  # what messages name: never the password
        self.path = self.url
        self.skipped = 0
        self.fps = 0.0
        self.max_part = max_part
        if url.startswith("osc://"):
            host = url[len("osc://") :].rstrip("/")
            req = urllib.request.Request(
                f"http://{host}/osc/commands/execute",
                data=b'{"name": "camera.getLivePreview"}',
                headers={"Content-Type": "application/json;charset=utf-8"},
                method="POST",
            )
        else:
            plain, credentials = split_credentials(url)
            req = urllib.request.Request(plain)
            if credentials is not None:  # an IP camera's user:password@, sent as HTTP Basic
                req.add_header("Authorization", "Basic " + base64.b64encode(":".join(credentials).encode()).decode("ascii"))
        try:
            self._resp = urllib.request.urlopen(req, timeout=timeout)
        except OSError as exc:
            raise SourceError(mask_credentials(f"MJPEG stream {self.url}: cannot connect ({exc})")) from None
        ctype = self._resp.headers.get("Content-Type", "")
        if "multipart" not in ctype:
            self._resp.close()
            raise SourceError(f"MJPEG stream {self.url}: not a multipart stream (Content-Type {ctype!r})")
        self.boundary = ctype.split("boundary=", 1)[1].strip().strip('"') if "boundary=" in ctype else None

    def close(self) -> None:
        if self._resp is not None:
            self._resp.close()
            self._resp = None

    def _read(self) -> bytes:
        try:
            chunk = self._resp.read1(65536) if hasattr(self._resp, "read1") else self._resp.read(65536)
        except OSError as exc:
            raise SourceError(f"MJPEG stream {self.url}: connection lost ({exc})") from None
        if not chunk:
            raise SourceError(f"MJPEG stream {self.url}: the stream ended")
        return chunk

    def _parts(self) -> Iterator[bytes]:
        """Part bodies: split on the multipart boundary (by Content-Length where a part has one),
        or, for a stream that names no boundary, from each JPEG start marker to its end marker."""
        buf = b""
        delim = b"--" + self.boundary.encode() if self.boundary else None
        while True:
            try:
                buf += self._read()
            except SourceError:
                # the stream ended: the last part, if its headers arrived, ends with it
                i = buf.find(delim) if delim else -1
                head_end = buf.find(b"\r\n\r\n", i) if i >= 0 else -1
                if head_end >= 0 and len(buf) > head_end + 4:
                    yield buf[head_end + 4 :].rstrip(b"\r\n-")
                raise
            while True:
                if len(buf) > self.max_part:
                    buf = buf[-len(delim or b"xx") :]  # no part end in sight: resynchronise
                    break
                if delim is None:
                    start = buf.find(b"\xff\xd8")
                    end = buf.find(b"\xff\xd9", start + 2) if start >= 0 else -1
                    if end < 0:
                        break
                    part, buf = buf[start : end + 2], buf[end + 2 :]
                    yield part
                    continue
                i = buf.find(delim)
                head_end = buf.find(b"\r\n\r\n", i) if i >= 0 else -1
                if head_end < 0:
                    break
                length = None
                for line in buf[i:head_end].split(b"\r\n"):
                    if line.lower().startswith(b"content-length:"):
                        try:
                            length = int(line.split(b":", 1)[1])
                        except ValueError:
                            pass
                body = head_end + 4
                if length is not None:
                    if len(buf) < body + length:
                        break
                    part, buf = buf[body : body + length], buf[body + length :]
                else:
                    nxt = buf.find(delim, body)
                    if nxt < 0:
                        break
                    part, buf = buf[body:nxt].rstrip(b"\r\n"), buf[nxt:]
                yield part

    def __iter__(self) -> Iterator[Frame]:
        index = 0
        try:
            for part in self._parts():
                img = cv2.imdecode(np.frombuffer(part, np.uint8), cv2.IMREAD_COLOR)
                if img is None:
                    self.skipped += 1
                    continue
                yield Frame(index, time.time(), img)
                index += 1
        finally:
            self.close()


def parse_camera_uri(uri: str) -> tuple[str, dict]:
    """'/dev/video0?size=1280x720&fps=15&fourcc=MJPG' -> ('/dev/video0', {...})."""
    from urllib.parse import parse_qs

    path, _, query = uri.partition("?")
    if path.startswith("v4l2://"):
        path = path[len("v4l2://") :]
    opts = {k: v[-1] for k, v in parse_qs(query).items()}
    kw: dict[str, int | float | str] = {}
    if "size" in opts:
        try:
            w, h = opts["size"].lower().split("x")
            kw["width"], kw["height"] = int(w), int(h)
        except ValueError:
            raise SourceError(f"camera {uri}: size must be WxH, got {opts['size']!r}") from None
    if "fps" in opts:
        try:
            kw["fps"] = float(opts["fps"])
        except ValueError:
            raise SourceError(f"camera {uri}: fps must be a number, got {opts['fps']!r}") from None
    if "fourcc" in opts:
        if opts["fourcc"].upper() not in ("MJPG", "YUYV"):
            raise SourceError(f"camera {uri}: fourcc must be MJPG or YUYV, got {opts['fourcc']!r}")
        kw["fourcc"] = opts["fourcc"].upper()
    return path, kw
