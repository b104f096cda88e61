"""The real-time service: a capture thread, a processing loop, a detection worker, published state.

* The processing loop takes every camera frame (at most ``target_fps`` when set:
  a faster camera's extra frames are left out and counted, ``rates.RateCap``).
* Each frame gets the camera's orientation from outside the images where there is
  one (``orientation.ExternalOrientation``: the flight controller's, else a pushed
  heading) and is tracked (``frame_tracking.FrameTracking``): with
  ``pipeline.detection = "async"`` (default) detection with re-id runs on the
  detection worker and its result is applied as a delayed measurement; with
  ``"inline"`` the loop detects every k-th frame under a frame-time budget and
  coasts in between. Frames not detected are counted, never silent.
* Each processed frame is published: its JSON for GET /tracks, and the
  same with its track events (new, lost, crossed the seam, zones) to the outlets
  (``fanout.FanOut``: WebSocket listeners, MQTT, ROS 2, the history). The loop counts
  and averages what it does (``stats.LoopFigures``); ``stats()`` puts each room's own
  figures together into the typed ``stats.ServiceStats`` that /stats, /metrics and MQTT
  read, and ``health()`` is ``health.health_report``. The loop pings the systemd
  watchdog and says READY after its first frame.

``Service.step(item, now)`` is one turn of the loop's logic, so the budget,
coasting and events are tested without wall-clock sleeps.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypedDict

import numpy as np
from prometheus_client import ProcessCollector

from ..camera.frames import Frame
from ..camera.sources import SYNTHETIC, describe_source
from ..config import ApplianceConfig
from ..pipeline import Pipeline, TrackedFrame
from ..pipeline.messages import FrameMessages
from ..tracking.warm import compile_kernels
from .capture import CaptureThread, LatestFrame, SourceFactory, SourceOpener
from .cpu import CpuAccount
from .detection import DetectionWorker
from .fanout import FanOut
from .frame_tracking import FrameTracking
from .heading import ExternalHeading
from .health import health_report
from .history import HistoryWriter
from .mavlink import MavlinkListener
from .metrics import ServiceMetrics
from .mqtt import MqttPublisher
from .orientation import ExternalOrientation
from .priority import lower_thread_priority
from .rates import RateCap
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


class PublishedFields(TypedDict):
    """The last published frame's fields of ``stats.ServiceStats`` (each a /stats key of the same name)."""

    tracks: int
    ego_source: str
    camera_rotation_dps: float


def published_fields(pub: Published | None, ego_enabled: bool) -> PublishedFields:
    """The last published frame's tracks and camera motion; before the first, none, the estimate off or not yet known."""
    if pub is None:
        return PublishedFields(tracks=0, ego_source="none" if ego_enabled else "off", camera_rotation_dps=0.0)
    ego = pub.result.ego
    return PublishedFields(tracks=len(pub.result.tracks), ego_source=ego.source, camera_rotation_dps=ego.rate_dps)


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
        self.busy_s = 0.0  # the loop's wall seconds in its steps (the CPU account's loop_ms_per_frame)
        self.cpu = CpuAccount(loop_busy=lambda: self.busy_s)
        self.heading = ExternalHeading(cfg.ego.external_max_age_s, cfg.ego.max_rate_deg_s)
        self.outlets = FanOut(cfg, lambda: self.stats().as_dict(), self.heading, self.pipeline.fps)
        self.published: Published | None = None
        self.started_at = time.monotonic()
        self.figures = LoopFigures(cfg.pipeline.detection == "async", cfg.pipeline.max_detect_interval)
        self.tracking = FrameTracking(cfg.pipeline, self.pipeline, self.figures)
        self.rate_cap = RateCap(cfg.pipeline.target_fps)
        self.ready = False
        self.heartbeat = time.monotonic()  # the processing loop's last turn (the watchdog checks it)
        self.messages = FrameMessages(cfg)
        self.orientation = ExternalOrientation(cfg.mavlink, self.heading, self._stop)
        self.runs = 1  # the run of the last frame processed (Pipeline.new_run)
        self.new_run_reason = ""  # why the last run began (a loop, a long gap, a new frame size)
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

    @property
    def worker(self) -> DetectionWorker | None:
        """The detection worker (async detection); None: inline."""
        return self.tracking.worker

    @worker.setter
    def worker(self, worker: DetectionWorker | None) -> None:
        self.tracking.worker = worker

    @property
    def mavlink(self) -> MavlinkListener | None:
        return self.orientation.mavlink

    @property
    def attitude_source(self) -> str | None:
        """Where the last frame's external orientation came from: mavlink, pushed, None (the image's)."""
        return self.orientation.source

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
        # the tracker's kernels compiled or loaded now, not on the loop's first frames (where the watchdog would
        # take the seconds for a stuck loop)
        log.info("tracker kernels ready in %.1f s", compile_kernels())
        self.started_at = time.monotonic()
        self.tracking.start()
        self.capture.start()
        self._thread.start()
        self.seams.start()
        self.outlets.start()
        self.orientation.start()

    def stop(self, timeout: float = 3.0) -> None:
        self.notifier.stopping()
        self._stop.set()
        self.slot.wake()
        self._thread.join(timeout)
        self.tracking.stop(timeout)
        self.capture.join(timeout)
        self.seams.join(timeout)
        self.orientation.join(timeout)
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
                t0 = time.perf_counter()
                self.step(item, time.monotonic())
                self.busy_s += time.perf_counter() - t0
            self.cpu.sample(self.figures.frames_processed)  # reads the threads' counters about once a second

    def step(self, item: tuple[Frame, float], now: float) -> TrackedFrame | None:
        """One frame from the slot at monotonic time ``now``: rate cap, track (and detect or coast), account, publish.

        Returns what was published, or None when the frame was left out (over the
        rate) or failed.
        """
        frame, captured_at = item
        if self.rate_cap.over(now):
            self.figures.frames_over_rate += 1
            return None
        external = self.external_orientation(captured_at, time.time())
        position = self.heading.position()
        if position is not None:  # where the robot is: people's world positions are translated by it
            self.pipeline.set_position(position)
        t0 = self.timer()
        try:
            result = self.tracking.track(frame, external)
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
        """The camera's orientation at the frame's capture time (wall clock) from outside the images (None: the estimate)."""
        return self.orientation.at(captured_at, wall)

    def attitude_state(self, wall: float | None = None) -> str:
        """/health's ``attitude``: ok, stale or off (``ExternalOrientation.state``)."""
        return self.orientation.state(time.time() if wall is None else wall)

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
        """/stats: each room's own figures, and the frames the loop left out (busy or over the rate)."""
        wall = time.time()
        capture, loop = self.capture.stats_fields(), self.figures.stats_fields(time.monotonic())
        return ServiceStats(
            **capture,
            **loop,
            **self.tracking.stats_fields(),
            **published_fields(self.published, self.cfg.ego.enabled),
            **self.heading.stats_fields(wall),
            **self.cpu.stats_fields(),
            **self.outlets.stats_fields(),
            **self.orientation.stats_fields(wall),
            uptime_s=time.monotonic() - self.started_at,
            frames_skipped=capture["frames_skipped_busy"] + loop["frames_skipped_over_rate"],
            budget_ms=self.budget_ms,
            runs=self.runs,
            new_run_reason=self.new_run_reason or None,
            rss_mb=resident_memory_mb(self._process),
            seams=self.seams.stats(),
        )

    def cpu_totals(self) -> tuple[dict[str, float], dict[str, float]]:
        """CPU seconds and seconds waiting for a core so far, by part (/metrics' appliance_cpu_seconds_total and
        appliance_cpu_wait_seconds_total), from one reading of the counters."""
        self.cpu.sample(self.figures.frames_processed)
        return self.cpu.totals(), self.cpu.wait_totals()

    def health(self) -> dict:
        return health_report(self, time.monotonic())
