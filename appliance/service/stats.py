"""The service's figures: the loop's counters and running averages, and one typed result that /stats, /metrics and MQTT read.

``LoopFigures`` is updated once per processed frame by the loop (``account``). Its
``stats_fields``, like each other room's (the capture thread's, the detection's, the
pushed heading's, the CPU account's, the outlets'), is a typed dict of that room's
fields of ``ServiceStats``; ``Service.stats`` puts them together. The fields are the
/stats keys; ``as_dict`` flattens the outlets' own figures (``MqttStats``,
``HistoryStats``, ``SeamStats``, ``Ros2Stats``) into the same flat object clients have always
read. A misspelt figure is then a type error or an attribute error in a test, not a
KeyError when Prometheus first scrapes.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, fields
from typing import Any, TypedDict

import numpy as np
from prometheus_client import ProcessCollector

from ..pipeline import TrackedFrame
from .foxglove import FoxgloveStats
from .history import HistoryStats
from .mavlink import MavlinkStats, off_stats
from .mqtt import MqttStats
from .rates import RateMeter
from .ros2 import Ros2Stats
from .ros2 import off_stats as ros2_off_stats
from .seams import SeamStats

#: the weight of the newest frame in the running averages
EMA_WEIGHT = 0.2


class LoopFields(TypedDict):
    """The loop's fields of ``ServiceStats`` (each a /stats key of the same name)."""

    processed_fps: float
    published_fps: float
    frames_processed: int
    frames_skipped_over_rate: int
    frames_failed: int
    frames_detected: int
    frames_not_detected: int
    detect_interval: int
    detection_lag_frames: float
    detection_age_s: float | None
    detections_late: int
    frame_ms: float
    detect_ms: float
    reid_ms: float
    tracking_ms: float
    latency_ms_p50: float | None
    latency_ms_p95: float | None
    updates_published: int
    ego_estimate_ms: float
    frames_ego_unreliable: int


class LoopFigures:
    """What the processing loop counts and averages, one ``account`` per processed frame (the loop's thread only)."""

    def __init__(self, asynchronous: bool, max_detect_interval: int):
        self.asynchronous = asynchronous
        self.max_detect_interval = max_detect_interval
        self.frames_processed = 0
        self.frames_detected = 0
        self.frames_coasted = 0
        self.frames_failed = 0
        self.frames_over_rate = 0
        self.frames_ego_unreliable = 0
        self.updates_published = 0
        self.detect_interval = 1
        self.detections_late = 0  # async results dropped: superseded, or over max_detection_lag frames late
        self.lag_ema = 0.0
        self.interval_ema = 1.0
        self.last_detected_frame: int | None = None
        self.last_detection_at: float | None = None
        self.frame_ms = 0.0
        self.track_ms = 0.0
        self.detect_ms = 0.0
        self.reid_ms = 0.0
        self.full_ms = 0.0  # a detected frame's whole time: what inline detection must fit in the budget
        self.ego_ms = 0.0
        self.latencies_ms: collections.deque[float] = collections.deque(maxlen=2000)
        self.processed = RateMeter()
        self.published = RateMeter()

    def detection_applied(self, index: int, lag: int, now: float) -> None:
        """An async detection for frame ``index`` was applied ``lag`` frames late, at monotonic ``now``."""
        self.lag_ema += EMA_WEIGHT * (lag + 1 - self.lag_ema)
        if self.last_detected_frame is not None:
            self.interval_ema += EMA_WEIGHT * (index - self.last_detected_frame - self.interval_ema)
        self.last_detected_frame = index
        self.last_detection_at = now

    def account(self, result: TrackedFrame, total_ms: float, now: float, budget_ms: float) -> None:
        """One processed frame that took ``total_ms`` on the loop; ``budget_ms``: one frame's time."""
        a = EMA_WEIGHT
        self.frames_processed += 1
        self.processed.tick(now)
        t = result.times
        self.frame_ms += a * (total_ms - self.frame_ms)
        self.track_ms += a * (t.track_ms - self.track_ms)
        self.ego_ms += a * (result.ego.estimate_ms - self.ego_ms)
        if result.ego.source == "none":
            self.frames_ego_unreliable += 1
        if not result.detected:
            self.frames_coasted += 1
            return
        self.frames_detected += 1
        self.detect_ms += a * (t.detect_ms - self.detect_ms)
        self.reid_ms += a * (t.reid_ms - self.reid_ms)
        self.full_ms += a * (total_ms - self.full_ms)
        if self.asynchronous:  # the worker's own pace, measured
            self.detect_interval = max(1, round(self.interval_ema))
        else:  # inline: detect every k-th frame, k the smallest that keeps the mean frame time in budget
            needed = math.ceil(self.full_ms / budget_ms)
            self.detect_interval = int(min(self.max_detect_interval, max(1, needed)))

    def published_one(self, latency_ms: float, now: float) -> int:
        """An update went out ``latency_ms`` after its capture; returns its sequence number (from 1)."""
        self.updates_published += 1
        self.latencies_ms.append(latency_ms)
        self.published.tick(now)
        return self.updates_published

    def latency_percentiles(self) -> tuple[float | None, float | None]:
        """(p50, p95) of the recent capture-to-publication latencies, ms; None before the first."""
        if not self.latencies_ms:
            return None, None
        lat = np.array(self.latencies_ms)
        return float(np.percentile(lat, 50)), float(np.percentile(lat, 95))

    def stats_fields(self, now: float) -> LoopFields:
        """The counts, rates and running averages so far; ``now``: monotonic, for the latest detection's age."""
        p50, p95 = self.latency_percentiles()
        return LoopFields(
            processed_fps=self.processed.rate(),
            published_fps=self.published.rate(),
            frames_processed=self.frames_processed,
            frames_skipped_over_rate=self.frames_over_rate,
            frames_failed=self.frames_failed,
            frames_detected=self.frames_detected,
            frames_not_detected=self.frames_coasted,
            detect_interval=self.detect_interval,
            detection_lag_frames=self.lag_ema if self.asynchronous else 0.0,
            detection_age_s=None if self.last_detection_at is None else now - self.last_detection_at,
            detections_late=self.detections_late,
            frame_ms=self.frame_ms,
            detect_ms=self.detect_ms,
            reid_ms=self.reid_ms,
            tracking_ms=self.track_ms,
            latency_ms_p50=p50,
            latency_ms_p95=p95,
            updates_published=self.updates_published,
            ego_estimate_ms=self.ego_ms,
            frames_ego_unreliable=self.frames_ego_unreliable,
        )


@dataclass(frozen=True)
class ServiceStats:
    """GET /stats: each field is a key of its JSON (the outlets' figures are flattened into it by ``as_dict``)."""

    uptime_s: float
    camera_fps: float
    source_nominal_fps: float | None
    processed_fps: float
    published_fps: float
    frames_captured: int
    frames_processed: int
    frames_skipped: int  # busy + over the rate
    frames_skipped_busy: int
    frames_skipped_over_rate: int
    frames_corrupt: int
    frames_failed: int
    frames_detected: int
    frames_not_detected: int
    detect_interval: int
    detection: str  # async or inline
    detection_lag_frames: float
    detection_age_s: float | None
    detections_late: int
    detections_failed: int
    tiles_per_frame: int
    tiles_skipped: int
    #: the tiles the next call takes: detection.schedule.tiles_per_call, or where it is 0 what fits into tile_budget_ms; None: no scheduler
    tiles_per_call: int | None
    #: the frame's time the count fits into (tiles_per_call 0); None: a fixed count, an unbounded budget or no scheduler
    tile_budget_ms: float | None
    tile_cost_ms: float | None  # what one tile costs the detector, the largest of the recent calls'; None: no call yet
    tile_age_s: list[float | None]
    tile_detections: list[int]
    budget_ms: float
    frame_ms: float
    detect_ms: float
    reid_ms: float
    tracking_ms: float
    latency_ms_p50: float | None
    latency_ms_p95: float | None
    updates_published: int
    tracks: int
    reconnects: int
    runs: int
    new_run_reason: str | None
    ws_clients: int
    rss_mb: float | None
    #: CPU milliseconds per processed frame by part (loop, capture, detection, pictures, http, each outlet, other,
    #: native: the libraries' own threads, total) over the last 10 s, and each part's share of a core (service/cpu.py)
    cpu_ms_per_frame: dict[str, float]
    cpu_cores: dict[str, float]
    #: milliseconds per processed frame each part's threads were runnable with no core free (the kernel's schedstat);
    #: loop_ms_per_frame sets the loop's against its wall time (service/cpu.py); {} where not counted
    wait_ms_per_frame: dict[str, float]
    #: the loop's wall ms in its steps per processed frame: on_core, waiting_for_core, waiting_for_lock (the rest:
    #: the interpreter lock) over the last 10 s; {} where the wait for a core is not counted
    loop_ms_per_frame: dict[str, float]
    ego_source: str
    camera_rotation_dps: float
    ego_estimate_ms: float
    frames_ego_unreliable: int
    external_heading_age_s: float | None
    external_headings: int  # headings pushed so far
    external_heading_jumps_refused: int  # pushed headings refused for turning faster than ego.max_rate_deg_s
    attitude_source: str | None  # the last frame's orientation from outside: mavlink, pushed, None (the image's)
    #: beyond the band (detection.coverage below / sphere): the views' boxes dropped so far, by rule (size, max_pitch,
    #: view_score: vision/plausibility.py; zoom: the second look, vision/verify.py); {} with "band"
    view_boxes_dropped: dict[str, int]
    zoomed_views: int  # the views' small boxes looked at again so far (a detector run each)
    detections_above: int  # boxes dropped so far for lying above detection.max_pitch_deg in the world
    seams: SeamStats
    mqtt: MqttStats | None  # None: MQTT is off
    history: HistoryStats | None  # None: no history
    mavlink: MavlinkStats | None = None  # None: [mavlink] is off
    ros2: Ros2Stats | None = None  # None: [ros2] is off
    foxglove: FoxgloveStats | None = None  # None: [foxglove] is off
    record: FoxgloveStats | None = None  # None: no record.path

    def as_dict(self) -> dict[str, Any]:
        """The flat /stats object: every field, the outlets' figures under their own prefixed keys."""
        outlets = ("seams", "mqtt", "history", "mavlink", "ros2", "foxglove", "record")
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in outlets}
        out.update(self.seams.as_dict())
        out.update(self.mqtt.as_dict() if self.mqtt is not None else {"mqtt_connected": None})
        if self.history is not None:
            out.update(self.history.as_dict())
        out.update(self.mavlink.as_dict() if self.mavlink is not None else off_stats())
        out.update(self.ros2.as_dict() if self.ros2 is not None else ros2_off_stats())
        for name, outlet in (("foxglove", self.foxglove), ("record", self.record)):
            if outlet is not None:
                out.update(outlet.as_dict(name))
        return out


def resident_memory_mb(collector: ProcessCollector) -> float | None:
    """The process's resident memory now, MB, as prometheus-client's process collector reads it (None off Linux)."""
    for metric in collector.collect():
        if metric.name == "process_resident_memory_bytes" and metric.samples:
            return metric.samples[0].value / 2**20
    return None
