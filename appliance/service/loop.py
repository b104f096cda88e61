"""The real-time service: a capture thread, a processing loop, a detection worker, published state.

* The processing loop takes every camera frame (at most ``target_fps`` when set:
  a faster camera's extra frames are left out and counted).
* ``pipeline.detection = "async"`` (default): each frame is tracked at once - the
  camera's rotation, the Kalman prediction, publication - and detection with
  re-id runs on the detection worker, on the newest frame it can take. Its
  result, for a frame a few frames back, is applied to the tracks as they were
  at that frame and carried forward to the present (a delayed measurement).
* ``"inline"``: the loop detects itself under a frame-time budget (1000 / fps
  ms); when detection would overrun it, it detects only every k-th frame and
  carries the tracks on their Kalman prediction in between; k follows the
  measured cost. Frames not detected are counted, never silent.
* Each processed frame is published: a JSON snapshot for GET /tracks and
  WebSocket listeners (with track events: new, lost, crossed the seam), MQTT and
  the history, and the figures of /stats. The loop pings the systemd watchdog
  and says READY after its first frame.

``Service.step(item, now)`` is one turn of the loop's logic, so the budget,
coasting and events are tested without wall-clock sleeps.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..camera.frames import Frame
from ..camera.sources import SYNTHETIC, describe_source
from ..config import ApplianceConfig
from ..pipeline import DetectionResult, Pipeline, TrackedFrame
from ..pipeline.messages import FrameMessages
from .capture import CaptureThread, LatestFrame, SourceFactory, SourceOpener
from .credentials import resolve_mqtt_password
from .detection import DetectionWorker
from .heading import ExternalHeading
from .history import HistoryStore, HistoryWriter
from .metrics import ServiceMetrics
from .mqtt import MqttPublisher
from .priority import lower_thread_priority
from .rates import RateMeter
from .sdnotify import Notifier
from .seams import SeamKeeper

log = logging.getLogger(__name__)

#: a processing loop that has not turned for this long is stuck (it wakes every 0.5 s without frames)
LOOP_STUCK_S = 5.0


@dataclass
class Published:
    """What the API serves of the last processed frame."""

    result: TrackedFrame
    image: np.ndarray
    captured_at: float
    tracks_json: bytes  # GET /tracks, serialised once per frame
    seq: int = 0  # the update's number: the WebSocket message of this frame carries the same


class Service:
    """Capture, processing and publication; the API reads from it.

    ``timer`` measures processing time (ms budget); tests pass a fake one.
    """

    def __init__(
        self,
        cfg: ApplianceConfig,
        source_factory: SourceFactory | None = None,
        pipeline: Pipeline | None = None,
        notifier: Notifier | None = None,
        timer: Callable[[], float] = time.perf_counter,
    ):
        self.cfg = cfg
        self.source_factory: SourceFactory = source_factory if source_factory is not None else SourceOpener.from_config(cfg)
        uri = self.source_factory.uri
        self.synthetic = uri == SYNTHETIC
        self.source_name = describe_source(uri)
        self.pipeline = pipeline or Pipeline(cfg)
        self.notifier = notifier or Notifier()
        self.timer = timer
        self.slot = LatestFrame()
        self._stop = threading.Event()
        self.capture = CaptureThread(
            self.source_factory, self.slot, cfg.source.loop, (cfg.source.reconnect_initial_s, cfg.source.reconnect_max_s), self._stop
        )
        self._thread = threading.Thread(target=self._loop, name="processing", daemon=True)
        self.seams = SeamKeeper(cfg.stitch, self.capture, self._stop)
        self.metrics = ServiceMetrics(self)
        # outlets beside the API: each only enqueues on the loop, its own thread does the I/O
        zones = [z.name for z in cfg.zones]
        self.mqtt = MqttPublisher(cfg.mqtt, resolve_mqtt_password(cfg.mqtt), self.stats, zones=zones) if cfg.mqtt.enabled else None
        self.history = _history_writer(cfg) if cfg.history.path else None
        self._listeners: list[Callable[[bytes], None]] = []
        self._listeners_lock = threading.Lock()
        self._listener_clients: dict[Callable[[bytes], None], Callable[[], int]] = {}
        self.published: Published | None = None
        self.started_at = time.monotonic()
        async_detection = cfg.pipeline.detection == "async"
        self.worker = (
            DetectionWorker(self.pipeline.run_detection, lambda: lower_thread_priority(cfg.pipeline.nice)) if async_detection else None
        )
        self.detect_interval = 1
        self.detections_late = 0  # async results dropped: superseded, or over max_detection_lag frames late
        self._lag_ema = 0.0
        self._interval_ema = 1.0
        self._last_detected_frame: int | None = None
        self._last_detection_at: float | None = None
        self.frames_processed = 0
        self.frames_detected = 0
        self.frames_coasted = 0
        self.frames_failed = 0
        self.frames_over_rate = 0
        self.updates_published = 0
        self.ready = False
        self.heartbeat = time.monotonic()  # the processing loop's last turn (the watchdog checks it)
        self._ema = {"detect_ms": 0.0, "reid_ms": 0.0, "track_ms": 0.0, "total_ms": 0.0, "full_ms": 0.0}
        self._latencies: collections.deque[float] = collections.deque(maxlen=2000)
        self._processed_meter = RateMeter()
        self._published_meter = RateMeter()
        self.messages = FrameMessages(cfg)
        self.heading = ExternalHeading(cfg.ego.external_max_age_s)
        self.frames_ego_unreliable = 0
        self.runs = 1  # the run of the last frame processed (Pipeline.new_run)
        self.new_run_reason = ""  # why the last run began (a loop, a long gap, a new frame size)
        self._ego_ema_ms = 0.0
        self._since_detect = math.inf
        self._next_due = -math.inf
        if self.synthetic:
            log.warning("no camera and no footage: running on the EMBEDDED DEFAULT, a built-in synthetic 360-degree scene")
        if self.pipeline.detector.is_fallback:
            log.warning("detector: %s - only moving people are seen", self.pipeline.detector.description)

    # -- lifecycle ---------------------------------------------------------------------------
    @property
    def budget_ms(self) -> float:
        """One frame's time: 1000 / target_fps, or 1000 / the camera's rate with target_fps 0 (30 fps before it is known)."""
        fps = self.cfg.pipeline.target_fps or self.capture.source_fps or 30.0
        return 1000.0 / fps

    def start(self) -> None:
        self.started_at = time.monotonic()
        if self.worker is not None:
            self.worker.start()
        self.capture.start()
        self._thread.start()
        self.seams.start()
        if self.mqtt is not None:
            self.mqtt.start()
        if self.history is not None:
            self.history.start()

    def stop(self, timeout: float = 3.0) -> None:
        self.notifier.stopping()
        self._stop.set()
        self.slot.wake()
        self._thread.join(timeout)
        if self.worker is not None:
            self.worker.stop(timeout)
        self.capture.join(timeout)
        self.seams.join(timeout)
        if self.mqtt is not None:
            self.mqtt.stop(timeout)
        if self.history is not None:
            self.history.stop(timeout)
        self.pipeline.close()
        self.notifier.close()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    # -- systemd ----------------------------------------------------------------------------------
    def serving(self) -> None:
        """The API answers: READY=1 now, camera or not (/health says degraded until frames come)."""
        self.notifier.ready(f"serving; waiting for frames from {self.source_name}")

    def watchdog_tick(self, now: float | None = None) -> bool:
        """WATCHDOG=1 if the processing loop turned recently; called from the API's event loop, so a stuck
        API or a stuck loop both stop the pings and systemd restarts the unit. Returns whether it pinged."""
        now = time.monotonic() if now is None else now
        if not self.running or now - self.heartbeat > LOOP_STUCK_S:
            return False
        self.notifier.watchdog()
        return True

    # -- listeners (WebSocket) -----------------------------------------------------------------
    def add_listener(self, fn: Callable[[bytes], None], clients: Callable[[], int] | None = None) -> None:
        """``fn`` gets every update; ``clients``: how many clients it serves (a broadcast to many), else one."""
        with self._listeners_lock:
            self._listeners.append(fn)
            if clients is not None:
                self._listener_clients[fn] = clients

    def remove_listener(self, fn: Callable[[bytes], None]) -> None:
        with self._listeners_lock:
            if fn in self._listeners:
                self._listeners.remove(fn)
            self._listener_clients.pop(fn, None)

    @property
    def listener_count(self) -> int:
        """WebSocket clients (and other listeners) that get every update."""
        with self._listeners_lock:
            return sum(self._listener_clients[fn]() if fn in self._listener_clients else 1 for fn in self._listeners)

    # -- the loop ------------------------------------------------------------------------------
    def _loop(self) -> None:
        lower_thread_priority(self.cfg.pipeline.nice)
        while not self._stop.is_set():
            item = self.slot.get(timeout=0.5)
            self.heartbeat = time.monotonic()
            if item is not None:
                self.step(item, time.monotonic())

    def step(self, item: tuple[Frame, float], now: float) -> TrackedFrame | None:
        """One frame from the slot at monotonic time ``now``: rate cap, track (and detect or coast), account, publish.

        Returns what was published, or None when the frame was left out (over the
        rate) or failed.
        """
        frame, captured_at = item
        if self._over_rate(now):
            self.frames_over_rate += 1
            return None
        external = self.heading.fresh(time.time())
        position = self.heading.position()
        if position is not None:  # where the robot is: people's world positions are translated by it
            self.pipeline.set_position(position)
        t0 = self.timer()
        try:
            if self.worker is not None:
                result = self._track_async(frame, external, now)
            else:
                result = self._track_inline(frame, external)
        except Exception:  # one bad frame must not stop the service
            self.frames_failed += 1
            log.exception("processing frame %d failed", frame.index)
            return None
        total_ms = (self.timer() - t0) * 1e3
        self.runs = result.run
        if result.new_run:
            self.new_run_reason = result.new_run
            log.info("run %d begins at frame %d: %s; every track ends", result.run, result.index, result.new_run)
        self._account(result, total_ms, now)
        self._publish(result, frame.image, captured_at, now)
        self.seams.follow(result, now)
        if not self.ready:
            self.ready = True
            self.notifier.status(f"tracking on {self.source_name}")
        return result

    def _over_rate(self, now: float) -> bool:
        """At most target_fps: a faster camera's extra frames are left out, so the CPU the loop does not need stays
        free for the API. A frame is due once per period (a quarter period early is fine: camera jitter); after a
        slow frame one is due at once. With target_fps 0 every frame is due."""
        if not self.cfg.pipeline.target_fps:
            return False
        period = 1.0 / self.cfg.pipeline.target_fps
        if now < self._next_due - 0.25 * period:
            return True
        self._next_due = max(self._next_due + period, now - period)
        return False

    def _track_inline(self, frame: Frame, external: np.ndarray | None) -> TrackedFrame:
        detect = self._since_detect + 1 >= self.detect_interval
        result = self.pipeline.process(frame.image, frame.index, frame.timestamp, detect=detect, external=external)
        self._since_detect = 0 if detect else self._since_detect + 1
        return result

    def _track_async(self, frame: Frame, external: np.ndarray | None, now: float) -> TrackedFrame:
        """Apply a finished detection (for an earlier frame), track this frame, hand it to the worker if idle."""
        assert self.worker is not None
        done = self.worker.take()
        applied: DetectionResult | None = None
        if done is not None:
            lag = self.pipeline.apply_detection(done) if frame.index - done.index <= self.cfg.pipeline.max_detection_lag else None
            if lag is None:
                self.detections_late += 1
            else:
                applied = done
                self._lag_ema += 0.2 * (lag + 1 - self._lag_ema)
                if self._last_detected_frame is not None:
                    self._interval_ema += 0.2 * (done.index - self._last_detected_frame - self._interval_ema)
                self._last_detected_frame = done.index
                self._last_detection_at = time.monotonic()
        result, job = self.pipeline.track(frame.image, frame.index, frame.timestamp, external, start_detection=self.worker.idle)
        if job is not None:
            self.worker.submit(job)
        if applied is not None:
            result.detected = True
            result.detections = applied.detections
            times = applied.times
            result.times.detect_ms, result.times.reid_ms, result.times.crops = times.detect_ms, times.reid_ms, times.crops
            result.times.track_ms += times.track_ms
        return result

    def _account(self, result: TrackedFrame, total_ms: float, now: float) -> None:
        self.frames_processed += 1
        self._processed_meter.tick(now)
        a = 0.2
        t = result.times
        self._ema["total_ms"] += a * (total_ms - self._ema["total_ms"])
        self._ema["track_ms"] += a * (t.track_ms - self._ema["track_ms"])
        ego = result.ego
        self._ego_ema_ms += a * (ego.estimate_ms - self._ego_ema_ms)
        if ego.source == "none":
            self.frames_ego_unreliable += 1
        if result.detected:
            self.frames_detected += 1
            self._ema["detect_ms"] += a * (t.detect_ms - self._ema["detect_ms"])
            self._ema["reid_ms"] += a * (t.reid_ms - self._ema["reid_ms"])
            self._ema["full_ms"] += a * (total_ms - self._ema["full_ms"])
            if self.worker is not None:  # async: the worker's own pace, measured
                self.detect_interval = max(1, round(self._interval_ema))
            else:  # inline: detect every k-th frame, k the smallest that keeps the mean frame time in budget
                needed = math.ceil(self._ema["full_ms"] / self.budget_ms)
                self.detect_interval = int(min(self.cfg.pipeline.max_detect_interval, max(1, needed)))
        else:
            self.frames_coasted += 1

    def _publish(self, result: TrackedFrame, image: np.ndarray, captured_at: float, now: float) -> None:
        self.updates_published += 1
        tracker = self.pipeline.tracker
        alive = {t.track_id for t in tracker.tracks} if tracker else set()
        body, events = self.messages.build(result, alive, self.updates_published, captured_at)
        tracks_json = json.dumps(body).encode()
        self.published = Published(result, image, captured_at, tracks_json, self.updates_published)
        latency_s = time.time() - captured_at
        self._latencies.append(latency_s * 1e3)
        self.metrics.observe(result.times, result.detected, latency_s)
        self._published_meter.tick(now)
        wall = time.time()
        if self.mqtt is not None:
            self.mqtt.offer(tracks_json, events, len(result.tracks), wall, body["zones"] if self.cfg.zones else None)
        if self.history is not None:
            self.history.offer(result.tracks, events, wall)
        with self._listeners_lock:
            listeners = list(self._listeners)
        if listeners:
            # the tracks are serialised once: the WebSocket message is /tracks' JSON plus the events
            message = tracks_json[:-1] + b', "events": ' + json.dumps(events).encode() + b"}"
            for fn in listeners:
                fn(message)  # each listener only enqueues: a slow client never blocks the loop

    # -- what the API reports ------------------------------------------------------------------------
    def stats(self) -> dict:
        lat = np.array(self._latencies) if self._latencies else np.zeros(0)
        sections = self.pipeline.detector.sections_per_frame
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
            "detection": self.cfg.pipeline.detection,
            "detection_lag_frames": self._lag_ema if self.worker is not None else 0.0,
            "detection_age_s": None if self._last_detection_at is None else time.monotonic() - self._last_detection_at,
            "detections_late": self.detections_late,
            "detections_failed": self.worker.failed if self.worker is not None else 0,
            "sections_per_frame": sections,
            "sections_skipped": self.frames_coasted * sections,
            **self._section_stats(),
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
            "runs": self.runs,
            "new_run_reason": self.new_run_reason or None,
            "ws_clients": self.listener_count,
            "rss_mb": _rss_mb(),
            **self._ego_stats(),
            **self.seams.stats(),
            **(self.mqtt.stats() if self.mqtt is not None else {"mqtt_connected": None}),
            **(self.history.stats() if self.history is not None else {}),
        }

    def _section_stats(self) -> dict:
        """Per section (sectioned detector): seconds since its last detection (frame time) and how many detections took it."""
        scheduler = self.pipeline.scheduler
        if scheduler is None:
            return {"sections_per_call": None, "section_age_s": [], "section_detections": []}
        ages = self.pipeline.section_ages()
        return {
            "sections_per_call": scheduler.per_call,
            "section_age_s": [None if a is None else round(a, 3) for a in ages],
            "section_detections": list(scheduler.counts),
        }

    def _ego_stats(self) -> dict:
        pub = self.published
        source = pub.result.ego.source if pub else ("off" if not self.cfg.ego.enabled else "none")
        age = self.heading.age(time.time())
        return {
            "ego_source": source,
            "camera_rotation_dps": pub.result.ego.rate_dps if pub else 0.0,
            "ego_estimate_ms": self._ego_ema_ms,
            "frames_ego_unreliable": self.frames_ego_unreliable,
            "external_heading_age_s": age,
            "external_headings": self.heading.pushed,
        }

    def health(self) -> dict:
        now = time.monotonic()
        age = None if self.capture.last_frame_at is None else now - self.capture.last_frame_at
        stalled = age is None or age > self.cfg.pipeline.stall_s
        det = self.pipeline.detector
        status = "ok"
        seams_off = self.seams.misaligned()
        if not self.capture.connected or stalled or det.is_fallback or self.synthetic or not self.running or seams_off:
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
            "detector": det.description,
            "detector_loaded": not det.is_fallback,
            "reid_loaded": self.pipeline.embedder is not None,
            "reid_provider": getattr(self.pipeline.embedder, "provider", None),
            "seams": None if seams_off is None else (self._misaligned_note() if seams_off else "ok"),
        }

    def _misaligned_note(self) -> str:
        if not self.cfg.stitch.recalibrate:
            return "misaligned: recalibrate"
        err = self.seams.recalibration_error
        return "misaligned: recalibrating" if err is None else f"misaligned: {err}"


def _history_writer(cfg: ApplianceConfig) -> HistoryWriter:
    h = cfg.history
    return HistoryWriter(lambda: HistoryStore(h.path, retention_days=h.retention_days, max_mb=h.max_mb), batch_s=h.batch_s)


def _rss_mb() -> float | None:
    try:
        with open(f"/proc/{os.getpid()}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return None
