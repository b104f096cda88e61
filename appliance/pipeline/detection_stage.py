"""One frame's detection and the tracker's update: the detector (all its tiles or some), the detections nobody may
track dropped, the prediction, re-id where needed, and the update, on whichever tracker it is given (the live
tracks, or a detection job's copy on the worker's thread)."""

from __future__ import annotations

import time

import numpy as np

from ..config import ApplianceConfig
from ..tracking import Footprint, Tracker
from ..vision.detections import Detector, TileSelecting
from ..vision.reid import ReidEmbedder
from ..vision.schedule import TileScheduler
from .detection_filter import DetectionFilter
from .ego import CameraMotion
from .frames import FrameTimes, TrackerInputs


class DetectionStage:
    """The detector, the embedder and the filter of unwanted detections for one stream; ``motion``'s orientation
    places the world's sectors and pitch where a frame's own is not given."""

    def __init__(self, cfg: ApplianceConfig, detector: Detector, embedder: ReidEmbedder | None, motion: CameraMotion):
        self.cfg = cfg
        self.detector = detector
        self.embedder = embedder
        self.motion = motion
        self.cylinder = cfg.tracker.cylinder
        # Privacy sectors with ignore = true (the people inside are not tracked at all) and the highest pitch.
        self.unwanted = DetectionFilter(cfg)

    def detect_and_update(
        self,
        tracker: Tracker,
        image: np.ndarray,
        index: int,
        scheduler: TileScheduler | None,
        tiles: tuple[int, ...] | None = None,
        orientation: np.ndarray | None = None,
        time_s: float | None = None,
        given: TrackerInputs | None = None,
    ) -> tuple[TrackerInputs, FrameTimes]:
        """One frame's detection (of ``tiles`` only, where given, of ``scheduler``'s), the prediction, re-id where
        needed and the update of ``tracker`` at the frame's time ``time_s`` (the pipeline's clock then); what the
        update was given and the stages' times. ``orientation``: the camera's at the frame (None: ``motion``'s now);
        ``given``: a recorded update, made again without detecting or embedding."""
        if given is not None:
            t0 = time.perf_counter()
            tracker.predict(footprint=given.footprint)
            self.update(tracker, given, index, time_s)
            return given, FrameTimes(track_ms=(time.perf_counter() - t0) * 1e3)
        times = FrameTimes()
        t0 = time.perf_counter()
        footprint = None
        partial = tiles is not None and scheduler is not None and len(tiles) < scheduler.n_tiles
        if partial and tiles is not None and isinstance(self.detector, TileSelecting):
            dets = self.detector.detect(image, tiles)
            h, w = image.shape[:2]
            seen, kept = self.detector.footprint_of(tracker.directions(), tiles, w, h) if tracker.tracks else (np.zeros(0, bool),) * 2
            footprint = Footprint(seen, kept)
        else:
            dets = self.detector.detect(image)
        if self.unwanted.active and len(dets):
            dets = self.unwanted.apply(
                dets, image.shape[1], image.shape[0], self.motion.orientation if orientation is None else orientation
            )
        t1 = time.perf_counter()
        tracker.predict(footprint=footprint)
        features = None
        if self.embedder is not None and len(dets):
            need = tracker.needs_embedding(dets.boxes, self.cfg.reid.max_crops_per_frame, dets.sphere, time_s=time_s)
            features = np.full((len(dets), self.embedder.dim), np.nan, np.float32)
            if need.any():
                sphere = None if dets.sphere is None else dets.sphere.take(need)
                features[need] = self.embedder.embed(image, dets.boxes[need], cylinder=self.cylinder, sphere=sphere)
            times.crops = int(need.sum())
        t2 = time.perf_counter()
        used = TrackerInputs(dets, features, footprint)
        self.update(tracker, used, index, time_s)
        times.detect_ms, times.reid_ms, times.track_ms = (t1 - t0) * 1e3, (t2 - t1) * 1e3, (time.perf_counter() - t2) * 1e3
        return used, times

    def update(self, tracker: Tracker, inputs: TrackerInputs, index: int, time_s: float | None) -> None:
        """``tracker``'s update with one frame's ``inputs`` (already predicted to the frame)."""
        dets = inputs.detections
        # the tiles are the band's sections, then the views: a view's box starts a track that must prove itself longer
        from_view = dets.tiles >= self.cfg.detection.band.sections if len(dets.tiles) == len(dets) else None
        tracker.update(
            dets.boxes,
            dets.scores,
            inputs.features,
            frame_index=index,
            footprint=inputs.footprint,
            sphere=dets.sphere,
            from_view=from_view,
            time_s=time_s,
        )

    def close(self) -> None:
        self.detector.close()
        if self.embedder is not None:
            self.embedder.close()
