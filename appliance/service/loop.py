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
* Each processed frame is published: its JSON for GET /tracks, and the
  same with its track events (new, lost, crossed the seam, zones) to the outlets
  (``fanout.FanOut``: WebSocket listeners, MQTT, ROS 2, the history). The loop counts
  and averages what it does (``stats.LoopFigures``); ``stats()`` is the typed
  ``stats.ServiceStats`` that /stats, /metrics and MQTT read. The loop pings the
  systemd watchdog and says READY after its first frame.

``Service.step(item, now)`` is one turn of the loop's logic, so the budget,
coasting and events are tested without wall-clock sleeps.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from prometheus_client import ProcessCollector

from ..camera.frames import Frame
from ..camera.sources import SYNTHETIC, describe_source
from ..config import ApplianceConfig
from ..pipeline import DetectionResult, Pipeline, TrackedFrame
from ..pipeline.messages import FrameMessages
from ..vision.coverage import CoverageDetector
from .capture import CaptureThread, LatestFrame, SourceFactory, SourceOpener
from .cpu import CpuAccount
from .detection import DetectionWorker
from .fanout import FanOut
from .heading import ExternalHeading
from .history import HistoryWriter
from .mavlink import MavlinkListener
from .metrics import ServiceMetrics
from .mqtt import MqttPublisher
from .priority import lower_thread_priority
from .sdnotify import Notifier
from .seams import SeamKeeper
from .stats import LoopFigures, ServiceStats, resident_memory_mb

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
        self._process = ProcessCollector(registry=None)
        self.cpu = CpuAccount()
        self.heading = ExternalHeading(cfg.ego.external_max_age_s, cfg.ego.max_rate_deg_s)
        self.outlets = FanOut(cfg, lambda: self.stats().as_dict(), self.heading, self.pipeline.fps)
        self.published: Published | None = None
        self.started_at = time.monotonic()
        async_detection = cfg.pipeline.detection == "async"
        self.worker = (
            DetectionWorker(self.pipeline.run_detection, lambda: lower_thread_priority(cfg.pipeline.nice)) if async_detection else None
        )
        self.figures = LoopFigures(async_detection, cfg.pipeline.max_detect_interval)
        self.ready = False
        self.heartbeat = time.monotonic()  # the processing loop's last turn (the watchdog checks it)
        self.messages = FrameMessages(cfg)
        self.mavlink = MavlinkListener(cfg.mavlink, self._stop) if cfg.mavlink.enabled else None
        self.attitude_source: str | None = None  # where the last frame's external orientation came from
        self.runs = 1  # the run of the last frame processed (Pipeline.new_run)
        self.new_run_reason = ""  # why the last run began (a loop, a long gap, a new frame size)
        self._since_detect = math.inf
        self._next_due = -math.inf
        if self.synthetic:
            log.warning("no camera and no footage: running on the EMBEDDED DEFAULT, a built-in synthetic 360-degree scene")
        if self.pipeline.detector.is_fallback:
            log.warning("detector: %s - only moving people are seen", self.pipeline.detector.description)

    @property
    def mqtt(self) -> MqttPublisher | None:
        return self.outlets.mqtt

    @property
    def history(self) -> HistoryWriter | None:
        return self.outlets.history

    def add_listener(self, fn: Callable[[bytes], None], clients: Callable[[], int] | None = None) -> None:
        """``fn`` gets every update (``FanOut.add_listener``)."""
        self.outlets.add_listener(fn, clients)

    def remove_listener(self, fn: Callable[[bytes], None]) -> None:
        self.outlets.remove_listener(fn)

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
        self.outlets.start()
        if self.mavlink is not None:
            self.mavlink.start()

    def stop(self, timeout: float = 3.0) -> None:
        self.notifier.stopping()
        self._stop.set()
        self.slot.wake()
        self._thread.join(timeout)
        if self.worker is not None:
            self.worker.stop(timeout)
        self.capture.join(timeout)
        self.seams.join(timeout)
        if self.mavlink is not None:
            self.mavlink.join(timeout)
        self.outlets.stop(timeout)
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

    # -- the loop ------------------------------------------------------------------------------
    def _loop(self) -> None:
        lower_thread_priority(self.cfg.pipeline.nice)
        while not self._stop.is_set():
            item = self.slot.get(timeout=0.5)
            self.heartbeat = time.monotonic()
            if item is not None:
                self.step(item, time.monotonic())
            self.cpu.sample(self.figures.frames_processed)  # reads the threads' counters about once a second

    def step(self, item: tuple[Frame, float], now: float) -> TrackedFrame | None:
        """One frame from the slot at monotonic time ``now``: rate cap, track (and detect or coast), account, publish.

        Returns what was published, or None when the frame was left out (over the
        rate) or failed.
        """
        frame, captured_at = item
        if self._over_rate(now):
            self.figures.frames_over_rate += 1
            return None
        external = self.external_orientation(captured_at, time.time())
        position = self.heading.position()
        if position is not None:  # where the robot is: people's world positions are translated by it
            self.pipeline.set_position(position)
        t0 = self.timer()
        try:
            if self.worker is not None:
                result = self._track_async(frame, external)
            else:
                result = self._track_inline(frame, external)
        except Exception:  # one bad frame must not stop the service
            self.figures.frames_failed += 1
            log.exception("processing frame %d failed", frame.index)
            return None
        total_ms = (self.timer() - t0) * 1e3
        self.runs = result.run
        if result.new_run:
            self.new_run_reason = result.new_run
            log.info("run %d begins at frame %d: %s; every track ends", result.run, result.index, result.new_run)
        self.figures.account(result, total_ms, now, self.budget_ms)
        self._publish(result, frame.image, captured_at, now)
        self.seams.follow(result, now)
        if not self.ready:
            self.ready = True
            self.notifier.status(f"tracking on {self.source_name}")
        return result

    def external_orientation(self, captured_at: float, wall: float) -> np.ndarray | None:
        """The camera's orientation at the frame's capture time (wall clock) from outside the images: the flight
        controller's attitude while its stream is fresh, else a pushed heading while fresh, else None (the estimate)."""
        if self.mavlink is not None:
            found = self.mavlink.orientation_at(captured_at, wall)
            if found is not None:
                self.attitude_source = "mavlink"
                return found
        found = self.heading.at(captured_at, wall)
        self.attitude_source = None if found is None else "pushed"
        return found

    def attitude_state(self, wall: float | None = None) -> str:
        """/health's ``attitude``: ok (the MAVLink stream is fresh), stale (it is not: the image estimate serves), off."""
        if self.mavlink is None:
            return "off"
        return self.mavlink.state(time.time() if wall is None else wall)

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
        detect = self._since_detect + 1 >= self.figures.detect_interval
        result = self.pipeline.process(frame.image, frame.index, frame.timestamp, detect=detect, external=external)
        self._since_detect = 0 if detect else self._since_detect + 1
        return result

    def _track_async(self, frame: Frame, external: np.ndarray | None) -> TrackedFrame:
        """Apply a finished detection (for an earlier frame), track this frame, hand it to the worker if idle."""
        assert self.worker is not None
        done = self.worker.take()
        applied: DetectionResult | None = None
        if done is not None:
            if frame.index - done.index <= self.cfg.pipeline.max_detection_lag:
                lag = self.pipeline.apply_detection(done)
            else:
                lag = None
                self.pipeline.detection_unused(done)  # too late to apply; what it cost still sets the tiles per call
            if lag is None:
                self.figures.detections_late += 1
            else:
                applied = done
                self.figures.detection_applied(done.index, lag, time.monotonic())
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

    def _publish(self, result: TrackedFrame, image: np.ndarray, captured_at: float, now: float) -> None:
        tracker = self.pipeline.tracker
        alive = {t.track_id for t in tracker.tracks} if tracker else set()
        seq = self.figures.updates_published + 1
        body, events = self.messages.build(result, alive, seq, captured_at)
        tracks_json = json.dumps(body).encode()
        self.published = Published(result, image, captured_at, tracks_json, seq)
        latency_s = time.time() - captured_at
        self.figures.published_one(latency_s * 1e3, now)
        self.metrics.observe(result.times, result.detected, latency_s)
        self.outlets.publish(tracks_json, body, events, result.tracks, time.time(), (result, image, captured_at, now))

    # -- what the API reports ------------------------------------------------------------------------
    def stats(self) -> ServiceStats:
        f = self.figures
        tiles = self.pipeline.detector.tiles_per_frame
        scheduler = self.pipeline.scheduler
        coverage = self.pipeline.detector if isinstance(self.pipeline.detector, CoverageDetector) else None
        p50, p95 = f.latency_percentiles()
        pub = self.published
        return ServiceStats(
            uptime_s=time.monotonic() - self.started_at,
            camera_fps=self.capture.meter.rate(),
            source_nominal_fps=self.capture.source_fps,
            processed_fps=f.processed.rate(),
            published_fps=f.published.rate(),
            frames_captured=self.capture.frames,
            frames_processed=f.frames_processed,
            frames_skipped=self.slot.overwritten + f.frames_over_rate,
            frames_skipped_busy=self.slot.overwritten,
            frames_skipped_over_rate=f.frames_over_rate,
            frames_corrupt=self.capture.corrupt,
            frames_failed=f.frames_failed,
            frames_detected=f.frames_detected,
            frames_not_detected=f.frames_coasted,
            detect_interval=f.detect_interval,
            detection=self.cfg.pipeline.detection,
            detection_lag_frames=f.lag_ema if self.worker is not None else 0.0,
            detection_age_s=None if f.last_detection_at is None else time.monotonic() - f.last_detection_at,
            detections_late=f.detections_late,
            detections_failed=self.worker.failed if self.worker is not None else 0,
            tiles_per_frame=tiles,
            tiles_skipped=f.frames_coasted * tiles,
            tiles_per_call=None if scheduler is None else scheduler.tiles_now(),
            tile_budget_ms=_ms(None if scheduler is None else scheduler.budget_s),
            tile_cost_ms=_ms(None if scheduler is None else scheduler.tile_cost_s()),
            tile_age_s=[] if scheduler is None else [None if a is None else round(a, 3) for a in self.pipeline.tile_ages()],
            tile_detections=[] if scheduler is None else list(scheduler.counts),
            budget_ms=self.budget_ms,
            frame_ms=f.frame_ms,
            detect_ms=f.detect_ms,
            reid_ms=f.reid_ms,
            tracking_ms=f.track_ms,
            latency_ms_p50=p50,
            latency_ms_p95=p95,
            updates_published=f.updates_published,
            tracks=len(pub.result.tracks) if pub else 0,
            reconnects=self.capture.reconnects,
            runs=self.runs,
            new_run_reason=self.new_run_reason or None,
            ws_clients=self.outlets.listener_count,
            rss_mb=resident_memory_mb(self._process),
            cpu_ms_per_frame=self.cpu.per_frame_ms(),
            cpu_cores=self.cpu.cores(),
            ego_source=pub.result.ego.source if pub else ("off" if not self.cfg.ego.enabled else "none"),
            camera_rotation_dps=pub.result.ego.rate_dps if pub else 0.0,
            ego_estimate_ms=f.ego_ms,
            frames_ego_unreliable=f.frames_ego_unreliable,
            external_heading_age_s=self.heading.age(time.time()),
            external_headings=self.heading.pushed,
            external_heading_jumps_refused=self.heading.refused_jumps,
            attitude_source=self.attitude_source,
            view_boxes_dropped=dict(coverage.rejected) if coverage is not None else {},
            zoomed_views=coverage.zoomed if coverage is not None else 0,
            detections_above=self.pipeline.detections_above,
            seams=self.seams.stats(),
            mqtt=self.mqtt.stats() if self.mqtt is not None else None,
            history=self.history.stats() if self.history is not None else None,
            mavlink=self.mavlink.stats(time.time()) if self.mavlink is not None else None,
            ros2=self.outlets.ros2.stats() if self.outlets.ros2 is not None else None,
            foxglove=self.outlets.foxglove.stats() if self.outlets.foxglove is not None else None,
            record=self.outlets.recorder.stats() if self.outlets.recorder is not None else None,
        )

    def cpu_totals(self) -> dict[str, float]:
        """CPU seconds so far by part (/metrics' appliance_cpu_seconds_total)."""
        self.cpu.sample(self.figures.frames_processed)
        return self.cpu.totals()

    def health(self) -> dict:
        now = time.monotonic()
        age = None if self.capture.last_frame_at is None else now - self.capture.last_frame_at
        stalled = age is None or age > self.cfg.pipeline.stall_s
        det = self.pipeline.detector
        status = "ok"
        seams_off = self.seams.misaligned()
        attitude = self.attitude_state()
        if (
            not self.capture.connected
            or stalled
            or det.is_fallback
            or self.synthetic
            or not self.running
            or seams_off
            or attitude == "stale"
        ):
            status = "degraded"
        embedder = self.pipeline.embedder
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
            "reid_loaded": embedder is not None,
            "reid_provider": None if embedder is None else embedder.provider,
            "seams": None if seams_off is None else (self._misaligned_note() if seams_off else "ok"),
            "attitude": attitude,
        }

    def _misaligned_note(self) -> str:
        if not self.cfg.stitch.recalibrate:
            return "misaligned: recalibrate"
        err = self.seams.recalibration_error
        return "misaligned: recalibrating" if err is None else f"misaligned: {err}"


def _ms(seconds: float | None) -> float | None:
    """Seconds as /stats's milliseconds; None for none or an unbounded time (JSON has no infinity)."""
    return None if seconds is None or not math.isfinite(seconds) else round(seconds * 1e3, 3)
