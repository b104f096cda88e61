"""The real-time service: a capture thread, a processing loop under a frame-time budget, published state.

* The capture thread keeps only the newest frame (a one-frame slot): when the
  loop is busy, older frames are overwritten and counted as skipped, so no
  queue builds up and the loop never falls behind the camera. A source that
  fails or ends is reopened with exponential backoff (files loop).
* The processing loop runs at most target_fps (a faster camera's extra frames
  are left out and counted) and detects, embeds and tracks. When detection would overrun
  the frame budget (1000 / target_fps ms), it detects only every k-th frame and
  carries the tracks on their Kalman prediction in between; k follows the
  measured cost. Frames not detected are counted, never silent.
* Each processed frame is published: a JSON snapshot for GET /tracks and
  WebSocket listeners (with track events: new, lost, crossed the seam), and the
  figures of /stats. The loop pings the systemd watchdog and says READY after
  its first frame.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .capture import Frame
from .config import ApplianceConfig
from .detect import MotionDetector
from .errors import ApplianceError
from .pipeline import Pipeline, TrackedFrame
from .sdnotify import Notifier

log = logging.getLogger(__name__)


class LatestFrame:
    """A one-frame slot between capture and processing."""

    def __init__(self):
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


class RateMeter:
    """Events per second over a sliding window."""

    def __init__(self, window_s: float = 3.0):
        self.window = window_s
        self._times: collections.deque[float] = collections.deque()

    def tick(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        self._times.append(now)
        while self._times and now - self._times[0] > self.window:
            self._times.popleft()

    def rate(self) -> float:
        now = time.monotonic()
        while self._times and now - self._times[0] > self.window:
            self._times.popleft()
        if len(self._times) < 2:
            return 0.0
        span = max(now - self._times[0], 1e-6)
        return (len(self._times) - 1) / span if span < self.window else len(self._times) / self.window


def describe_source(uri: str) -> str:
    return "built-in synthetic scene" if uri == "synthetic" else uri


def resolve_source_uri(uri: str) -> str:
    """'auto' -> the default footage if present, else 'synthetic'."""
    if uri != "auto":
        return uri
    from .cli import default_media

    media = default_media()
    return str(media) if media else "synthetic"


def make_source_factory(cfg: ApplianceConfig) -> Callable[[], object]:
    """A callable that opens the configured source anew (the capture thread calls it to reconnect)."""
    from .capture import open_source
    from .synthetic import SyntheticSource

    uri = resolve_source_uri(cfg.source.uri)

    from .stitch import load_profile, with_profile

    if cfg.stitch.profile:
        load_profile(cfg.stitch.profile)  # a bad profile is a start-up error, not a reconnect loop

    def factory():
        if uri == "synthetic":
            return SyntheticSource(paced=cfg.source.paced)
        src = open_source(uri, paced=cfg.source.paced)
        return with_profile(src, cfg.stitch.profile, cfg.stitch.equirect_size or None, cfg.stitch.blend)

    factory.uri = uri
    return factory


class CaptureThread(threading.Thread):
    def __init__(self, open_source: Callable[[], object], slot: LatestFrame, loop_files: bool, backoff: tuple[float, float], stop: threading.Event):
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

    def run(self) -> None:
        delay = self.backoff_initial
        while not self.stop_event.is_set():
            src = None
            try:
                src = self.open_source()
                self.connected = True
                self.source_fps = float(getattr(src, "fps", 0.0) or 0.0)
                self.last_error = ""
                delay = self.backoff_initial
                base_skipped = getattr(src, "skipped", 0)
                for frame in src:
                    if self.stop_event.is_set():
                        return
                    if not _valid_frame(frame.image):
                        self.corrupt += 1
                        continue
                    self.corrupt += getattr(src, "skipped", 0) - base_skipped
                    base_skipped = getattr(src, "skipped", 0)
                    now = time.monotonic()
                    self.frames += 1
                    self.last_frame_at = now
                    self.meter.tick(now)
                    self.frame_size = (frame.image.shape[1], frame.image.shape[0])
                    self.slot.put(frame, time.time())
                if self.loop_files:
                    continue  # a file ended: start over at once
                self.connected = False
                self.last_error = "the source ended"
                log.info("source ended")
                return
            except ApplianceError as exc:
                self.last_error = str(exc)
            except Exception as exc:  # a driver or decoder failure must not end the service
                self.last_error = f"{type(exc).__name__}: {exc}"
                log.exception("capture failed")
            finally:
                close = getattr(src, "close", None)
                if close:
                    close()
            self.connected = False
            self.reconnects += 1
            log.warning("source unavailable (%s); retrying in %.1f s", self.last_error, delay)
            if self.stop_event.wait(delay):
                return
            delay = min(delay * 2, self.backoff_max)


def _valid_frame(img) -> bool:
    return isinstance(img, np.ndarray) and img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8 and img.shape[0] >= 16 and img.shape[1] >= 16


@dataclass
class Published:
    """What the API serves of the last processed frame."""

    result: TrackedFrame
    image: np.ndarray
    captured_at: float
    tracks_json: bytes  # GET /tracks, serialised once per frame


class Service:
    """Capture, processing and publication; the API reads from it."""

    def __init__(self, cfg: ApplianceConfig, source_factory=None, pipeline: Pipeline | None = None, notifier: Notifier | None = None):
        self.cfg = cfg
        self.source_factory = source_factory or make_source_factory(cfg)
        self.source_name = describe_source(getattr(self.source_factory, "uri", "custom source"))
        self.synthetic = getattr(self.source_factory, "uri", "") == "synthetic"
        self.pipeline = pipeline or Pipeline(cfg)
        self.notifier = notifier or Notifier()
        self.slot = LatestFrame()
        self._stop = threading.Event()
        self.capture = CaptureThread(self.source_factory, self.slot, cfg.source.loop, (cfg.source.reconnect_initial_s, cfg.source.reconnect_max_s), self._stop)
        self._thread = threading.Thread(target=self._loop, name="processing", daemon=True)
        self._listeners: list[Callable[[bytes], None]] = []
        self._listeners_lock = threading.Lock()
        self.published: Published | None = None
        self.started_at = time.monotonic()
        self.budget_ms = 1000.0 / cfg.pipeline.target_fps
        self.detect_interval = 1
        self.frames_processed = 0
        self.frames_detected = 0
        self.frames_coasted = 0
        self.frames_failed = 0
        self.frames_over_rate = 0
        self.updates_published = 0
        self.ready = False
        self._ema = {"detect_ms": 0.0, "reid_ms": 0.0, "track_ms": 0.0, "total_ms": 0.0, "full_ms": 0.0}
        self._latencies: collections.deque[float] = collections.deque(maxlen=2000)
        self._processed_meter = RateMeter()
        self._published_meter = RateMeter()
        self._known_ids: set[int] = set()
        self._max_published_id = 0
        self._seam_counts: dict[int, int] = {}
        if self.synthetic:
            log.warning("no camera and no footage: running on the EMBEDDED DEFAULT, a built-in synthetic 360-degree scene")
        if isinstance(self.pipeline.detector, MotionDetector):
            log.warning("detector: motion fallback (no model file) - only moving people are seen")

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        self.started_at = time.monotonic()
        self.capture.start()
        self._thread.start()

    def stop(self, timeout: float = 3.0) -> None:
        self.notifier.stopping()
        self._stop.set()
        with self.slot._cond:
            self.slot._cond.notify_all()
        self._thread.join(timeout)
        self.capture.join(timeout)
        self.pipeline.close()
        self.notifier.close()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    # -- listeners (WebSocket) -----------------------------------------------------------------
    def add_listener(self, fn: Callable[[bytes], None]) -> None:
        with self._listeners_lock:
            self._listeners.append(fn)

    def remove_listener(self, fn: Callable[[bytes], None]) -> None:
        with self._listeners_lock:
            if fn in self._listeners:
                self._listeners.remove(fn)

    @property
    def listener_count(self) -> int:
        return len(self._listeners)

    # -- the loop ------------------------------------------------------------------------------
    def _loop(self) -> None:
        _lower_priority(self.cfg.pipeline.nice)
        since_detect = math.inf
        period = self.budget_ms / 1e3
        next_due = -math.inf
        while not self._stop.is_set():
            item = self.slot.get(timeout=0.5)
            self.notifier.watchdog()
            if item is None:
                continue
            frame, captured_at = item
            now = time.monotonic()
            # At most target_fps: a faster camera's extra frames are left out (and counted), so the
            # CPU the loop does not need stays free for the API. A frame is due once per period
            # (a quarter period early is fine: camera jitter); after a slow frame one is due at once.
            if now < next_due - 0.25 * period:
                self.frames_over_rate += 1
                continue
            next_due = max(next_due + period, now - period)
            detect = since_detect + 1 >= self.detect_interval
            t0 = time.perf_counter()
            try:
                result = self.pipeline.process(frame.image, frame.index, frame.timestamp, detect=detect)
            except Exception:  # one bad frame must not stop the service
                self.frames_failed += 1
                log.exception("processing frame %d failed", frame.index)
                continue
            total_ms = (time.perf_counter() - t0) * 1e3
            since_detect = 0 if detect else since_detect + 1
            self._account(result, total_ms)
            self._publish(result, frame.image, captured_at)
            if not self.ready:
                self.ready = True
                self.notifier.ready(f"tracking on {self.source_name}")

    def _account(self, result: TrackedFrame, total_ms: float) -> None:
        self.frames_processed += 1
        self._processed_meter.tick()
        a = 0.2
        t = result.times
        self._ema["total_ms"] += a * (total_ms - self._ema["total_ms"])
        self._ema["track_ms"] += a * (t.track_ms - self._ema["track_ms"])
        if result.detected:
            self.frames_detected += 1
            self._ema["detect_ms"] += a * (t.detect_ms - self._ema["detect_ms"])
            self._ema["reid_ms"] += a * (t.reid_ms - self._ema["reid_ms"])
            self._ema["full_ms"] += a * (total_ms - self._ema["full_ms"])
            # Detect every k-th frame, k the smallest that keeps the mean frame time in budget.
            self.detect_interval = int(min(self.cfg.pipeline.max_detect_interval, max(1, math.ceil(self._ema["full_ms"] / self.budget_ms))))
        else:
            self.frames_coasted += 1

    def _publish(self, result: TrackedFrame, image: np.ndarray, captured_at: float) -> None:
        tracks = [t.as_dict() for t in result.tracks]
        self.updates_published += 1
        body = {"frame": result.index, "seq": self.updates_published, "timestamp": captured_at, "size": list(result.size), "detected": result.detected, "tracks": tracks}
        events = self._events(result)
        tracks_json = json.dumps(body).encode()
        self.published = Published(result, image, captured_at, tracks_json)
        self._latencies.append((time.time() - captured_at) * 1e3)
        self._published_meter.tick()
        with self._listeners_lock:
            listeners = list(self._listeners)
        if listeners:
            # the tracks are serialised once: the WebSocket message is /tracks' JSON plus the events
            message = tracks_json[:-1] + b', "events": ' + json.dumps(events).encode() + b"}"
            for fn in listeners:
                fn(message)  # each listener only enqueues: a slow client never blocks the loop

    def _events(self, result: TrackedFrame) -> list[dict]:
        events = []
        tracker = self.pipeline.tracker
        alive = {t.track_id for t in tracker.tracks} if tracker else set()
        for t in result.tracks:
            if t.id not in self._known_ids and t.id > self._max_published_id:
                events.append({"type": "new", "id": t.id})
            crossed = t.seam_crossings - self._seam_counts.get(t.id, 0)
            if crossed > 0:
                events.append({"type": "crossed_seam", "id": t.id, "yaw": t.yaw})
            self._seam_counts[t.id] = t.seam_crossings
            self._known_ids.add(t.id)
            self._max_published_id = max(self._max_published_id, t.id)
        for gone in sorted(self._known_ids - alive):
            events.append({"type": "lost", "id": gone})
            self._known_ids.discard(gone)
            self._seam_counts.pop(gone, None)
        return events

    # -- what the API reports ------------------------------------------------------------------------
    def stats(self) -> dict:
        lat = np.array(self._latencies) if self._latencies else np.zeros(0)
        return {
            "uptime_s": time.monotonic() - self.started_at,
            "camera_fps": self.capture.meter.rate(),
            "source_nominal_fps": self.capture.source_fps,
            "processed_fps": self._processed_meter.rate(),
            "published_fps": self._published_meter.rate(),
            "frames_captured": self.capture.frames,
            "frames_processed": self.frames_processed,
            "frames_skipped": self.slot.overwritten + self.frames_over_rate,
            "frames_skipped_busy": self.slot.overwritten,
            "frames_skipped_over_rate": self.frames_over_rate,
            "frames_corrupt": self.capture.corrupt,
            "frames_failed": self.frames_failed,
            "frames_detected": self.frames_detected,
            "frames_not_detected": self.frames_coasted,
            "detect_interval": self.detect_interval,
            "sections_per_frame": self.cfg.detection.sections if self.cfg.detection.mode == "proposed" else 1,
            "sections_skipped": self.frames_coasted * (self.cfg.detection.sections if self.cfg.detection.mode == "proposed" else 1),
            "budget_ms": self.budget_ms,
            "frame_ms": self._ema["total_ms"],
            "detect_ms": self._ema["detect_ms"],
            "reid_ms": self._ema["reid_ms"],
            "tracking_ms": self._ema["track_ms"],
            "latency_ms_p50": float(np.percentile(lat, 50)) if len(lat) else None,
            "latency_ms_p95": float(np.percentile(lat, 95)) if len(lat) else None,
            "updates_published": self.updates_published,
            "tracks": len(self.published.result.tracks) if self.published else 0,
            "reconnects": self.capture.reconnects,
            "ws_clients": self.listener_count,
            "rss_mb": _rss_mb(),
        }

    def health(self) -> dict:
        now = time.monotonic()
        age = None if self.capture.last_frame_at is None else now - self.capture.last_frame_at
        stalled = age is None or age > self.cfg.pipeline.stall_s
        det = self.pipeline.detector
        fallback = isinstance(det, MotionDetector)
        status = "ok"
        if not self.capture.connected or stalled or fallback or self.synthetic or not self.running:
            status = "degraded"
        return {
            "status": status,
            "serving": True,
            "processing": self.running,
            "ready": self.ready,
            "camera_connected": self.capture.connected and not stalled,
            "source": self.source_name,
            "embedded_default_source": self.synthetic,
            "last_frame_age_s": age,
            "source_error": self.capture.last_error or None,
            "detector": "motion (fallback: no model file)" if fallback else f"{det.backend.name} {det.mode}",
            "detector_loaded": not fallback,
            "reid_loaded": self.pipeline.embedder is not None,
        }


def _lower_priority(nice: int) -> None:
    """Nice this thread (and the worker threads it starts, which inherit it) so the API thread wins the CPU."""
    if nice <= 0 or not hasattr(os, "setpriority"):
        return
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except OSError as exc:  # not allowed here: run at normal priority
        log.info("cannot lower the processing priority: %s", exc)


def _rss_mb() -> float | None:
    try:
        with open(f"/proc/{os.getpid()}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return None
