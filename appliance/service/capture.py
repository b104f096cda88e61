"""The capture side of the service: how the source is (re)opened, the capture thread and its one-frame slot.

The capture thread keeps only the newest frame: when the loop is busy, older
frames are overwritten and counted as skipped, so no queue builds up and the
loop never falls behind the camera. A source that fails or ends is reopened
with exponential backoff (files loop).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, TypedDict

import numpy as np

from ..camera.frames import Frame, FrameSource
from ..camera.mount import mount_matrix
from ..camera.profiles import Profile, load_profile
from ..camera.sources import open_source, resolve_uri
from ..camera.stitch import parse_size
from ..camera.uris import mask_credentials
from ..config import ApplianceConfig
from ..errors import ApplianceError, SourceError
from .rates import RateMeter

log = logging.getLogger(__name__)


class SourceFactory(Protocol):
    """Opens the source anew each time it is called (the capture thread calls it to reconnect)."""

    @property
    def uri(self) -> str:
        """The resolved URI: what /health names as the source ("synthetic" for the built-in scene)."""

    def __call__(self) -> FrameSource: ...


@dataclass(frozen=True)
class SourceOpener:
    """The configured source, resolved once at start-up: ``auto`` decided, the camera profile read and validated.

    A bad profile is a start-up error, not a reconnect loop; a reconnect does not read the profile again.
    """

    uri: str
    paced: bool = True
    profile: Profile | None = None
    equirect_size: tuple[int, int] | None = None
    blend: bool = True
    mount: np.ndarray | None = None  # the camera's orientation on the robot; None: upright

    @classmethod
    def from_config(cls, cfg: ApplianceConfig) -> SourceOpener:
        st = cfg.stitch
        return cls(
            resolve_uri(cfg.source.uri),
            cfg.source.paced,
            load_profile(st.profile) if st.profile else None,
            parse_size(st.equirect_size) if st.equirect_size else None,
            st.blend,
            mount_matrix(cfg.mount),
        )

    def __call__(self) -> FrameSource:
        return open_source(
            self.uri, paced=self.paced, profile=self.profile, equirect_size=self.equirect_size, blend=self.blend, mount=self.mount
        )


class LatestFrame:
    """A one-frame slot between capture and processing."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: tuple[Frame, float] | None = None
        self.overwritten = 0

    def put(self, frame: Frame, captured_at: float) -> None:
        with self._cond:
            if self._item is not None:
                self.overwritten += 1  # the loop never saw it: a skipped frame
            self._item = (frame, captured_at)
            self._cond.notify()

    def get(self, timeout: float) -> tuple[Frame, float] | None:
        with self._cond:
            if self._item is None:
                self._cond.wait(timeout)
            item, self._item = self._item, None
            return item

    def wake(self) -> None:
        """Wake a waiting ``get`` (at shutdown)."""
        with self._cond:
            self._cond.notify_all()


def valid_frame(img: object) -> bool:
    """A decodable BGR frame of a usable size (a driver can hand over anything)."""
    return (
        isinstance(img, np.ndarray)
        and img.ndim == 3
        and img.shape[2] == 3
        and img.dtype == np.uint8
        and img.shape[0] >= 16
        and img.shape[1] >= 16
    )


class CaptureFields(TypedDict):
    """The capture thread's fields of ``stats.ServiceStats`` (each a /stats key of the same name)."""

    camera_fps: float
    source_nominal_fps: float | None
    frames_captured: int
    frames_skipped_busy: int  # overwritten in the slot before the loop took them
    frames_corrupt: int
    reconnects: int


class CaptureThread(threading.Thread):
    """Reads the source into the slot; reconnects with exponential backoff; counts what it could not use."""

    def __init__(
        self,
        open_source: Callable[[], FrameSource],
        slot: LatestFrame,
        loop_files: bool,
        backoff: tuple[float, float],
        stop: threading.Event,
    ):
        super().__init__(name="capture", daemon=True)
        self.open_source = open_source
        self.slot = slot
        self.loop_files = loop_files
        self.backoff_initial, self.backoff_max = backoff
        self.stop_event = stop
        self.connected = False
        self.frames = 0
        self.corrupt = 0
        self.reconnects = 0
        self.last_error = ""
        self.last_frame_at: float | None = None
        self.source_fps = 0.0
        self.meter = RateMeter()
        self.frame_size: tuple[int, int] | None = None
        self.source: FrameSource | None = None  # the one open now (the service steers a stitched one's seams)

    def run(self) -> None:
        delay = self.backoff_initial
        while not self.stop_event.is_set():
            src = None
            try:
                src = self.open_source()
                self.source = src
                self.connected = True
                self.source_fps = float(src.fps or 0.0)
                self.last_error = ""
                frames_before = self.frames
                if self._read(src):
                    return
                if self.frames == frames_before:  # started over at once, an empty file would spin a core
                    raise SourceError("the source gave no frame (an empty file, folder or recording?)")
                delay = self.backoff_initial  # only a source that gave frames resets the wait
                if self.loop_files:
                    continue  # a file ended: start over at once
                self.connected = False
                self.last_error = "the source ended"
                log.info("source ended")
                return
            except ApplianceError as exc:
                self.last_error = mask_credentials(str(exc))
            except Exception as exc:  # a driver or decoder failure must not end the service
                self.last_error = mask_credentials(f"{type(exc).__name__}: {exc}")
                log.exception("capture failed")
            finally:
                if src is not None:
                    src.close()
            self.connected = False
            self.reconnects += 1
            log.warning("source unavailable (%s); retrying in %.1f s", self.last_error, delay)
            if self.stop_event.wait(delay):
                return
            delay = min(delay * 2, self.backoff_max)

    def _read(self, src: FrameSource) -> bool:
        """Frames of ``src`` into the slot until it ends (False) or the service stops (True)."""
        base_skipped = src.skipped
        for frame in src:
            if self.stop_event.is_set():
                return True
            if not valid_frame(frame.image):
                self.corrupt += 1
                continue
            self.corrupt += src.skipped - base_skipped
            base_skipped = src.skipped
            now = time.monotonic()
            self.frames += 1
            self.last_frame_at = now
            self.meter.tick(now)
            self.frame_size = (frame.image.shape[1], frame.image.shape[0])
            self.slot.put(frame, time.time())
        return False

    def stats_fields(self) -> CaptureFields:
        """What the camera gave so far, and how fast."""
        return CaptureFields(
            camera_fps=self.meter.rate(),
            source_nominal_fps=self.source_fps,
            frames_captured=self.frames,
            frames_skipped_busy=self.slot.overwritten,
            frames_corrupt=self.corrupt,
            reconnects=self.reconnects,
        )
