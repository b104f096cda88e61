"""Each frame tracked, and detected as ``pipeline.detection`` says; and the detection's figures in /stats.

* ``async`` (default): the frame is tracked at once and detection with re-id runs on
  the detection worker, on the newest frame it can take. Its result, for a frame a
  few frames back, is applied to the tracks as they were at that frame and carried
  forward to the present (a delayed measurement).
* ``inline``: the loop detects itself, every ``LoopFigures.detect_interval``-th frame
  (the smallest k that keeps the mean frame time in budget), and carries the tracks
  on their Kalman prediction in between.
"""

from __future__ import annotations

import math
import time
from typing import TypedDict

import numpy as np

from ..camera.frames import Frame
from ..config import PipelineConfig
from ..pipeline import DetectionResult, Pipeline, TrackedFrame
from ..vision.coverage import CoverageDetector
from .detection import DetectionWorker
from .priority import lower_thread_priority
from .stats import LoopFigures


class DetectionFields(TypedDict):
    """The detection's fields of ``stats.ServiceStats`` (each a /stats key of the same name)."""

    detection: str
    detections_failed: int
    tiles_per_frame: int
    tiles_skipped: int
    tiles_per_call: int | None
    tile_budget_ms: float | None
    tile_cost_ms: float | None
    tile_age_s: list[float | None]
    tile_detections: list[int]
    view_boxes_dropped: dict[str, int]
    zoomed_views: int
    detections_above: int


class FrameTracking:
    """Tracks each frame on the loop's thread; ``figures`` counts what detection did (late results, the interval)."""

    def __init__(self, cfg: PipelineConfig, pipeline: Pipeline, figures: LoopFigures):
        self.cfg = cfg
        self.pipeline = pipeline
        self.figures = figures
        self.worker = (
            DetectionWorker(pipeline.run_detection, lambda: lower_thread_priority(cfg.detection_nice)) if cfg.detection == "async" else None
        )
        self._since_detect = math.inf

    def start(self) -> None:
        if self.worker is not None:
            self.worker.start()

    def stop(self, timeout: float) -> None:
        if self.worker is not None:
            self.worker.stop(timeout)

    def track(self, frame: Frame, external: np.ndarray | None) -> TrackedFrame:
        """The frame tracked, with the camera's ``external`` orientation where one is known."""
        if self.worker is not None:
            return self._track_async(frame, external)
        return self._track_inline(frame, external)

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
            if frame.index - done.index <= self.cfg.max_detection_lag:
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

    def stats_fields(self) -> DetectionFields:
        """What the worker, the detector and its tile scheduler have done so far."""
        pipeline = self.pipeline
        tiles = pipeline.detector.tiles_per_frame
        scheduler = pipeline.scheduler
        coverage = pipeline.detector if isinstance(pipeline.detector, CoverageDetector) else None
        return DetectionFields(
            detection=self.cfg.detection,
            detections_failed=self.worker.failed if self.worker is not None else 0,
            tiles_per_frame=tiles,
            tiles_skipped=self.figures.frames_coasted * tiles,
            tiles_per_call=None if scheduler is None else scheduler.tiles_now(),
            tile_budget_ms=_ms(None if scheduler is None else scheduler.budget_s),
            tile_cost_ms=_ms(None if scheduler is None else scheduler.tile_cost_s()),
            tile_age_s=[] if scheduler is None else [None if a is None else round(a, 3) for a in pipeline.tile_ages()],
            tile_detections=[] if scheduler is None else list(scheduler.counts),
            view_boxes_dropped=dict(coverage.rejected) if coverage is not None else {},
            zoomed_views=coverage.zoomed if coverage is not None else 0,
            detections_above=pipeline.detections_above,
        )


def _ms(seconds: float | None) -> float | None:
    """Seconds as /stats's milliseconds; None for none or an unbounded time (JSON has no infinity)."""
    return None if seconds is None or not math.isfinite(seconds) else round(seconds * 1e3, 3)
