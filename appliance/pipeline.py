"""One frame in, tracks out: detection, re-id embedding where needed, DeepSORT on the cylinder."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import geometry
from .config import ApplianceConfig, with_overrides
from .detect import Detections, build_detector
from .reid import build_embedder
from .tracking import Tracker


@dataclass
class TrackView:
    """What clients see of one track, in input-frame pixels and degrees."""

    id: int
    box: list[float]  # x, y, w, h; x in [0, W), x + w > W across the seam
    yaw: float
    pitch: float
    width_deg: float
    height_deg: float
    yaw_rate: float  # degrees per second
    pitch_rate: float
    age: int  # frames since the track started
    last_seen: int  # frame index (from 0) of its last detection
    confidence: float
    seam_crossings: int

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class FrameTimes:
    detect_ms: float = 0.0
    reid_ms: float = 0.0
    track_ms: float = 0.0
    crops: int = 0  # re-id crops embedded this frame

    @property
    def total_ms(self) -> float:
        return self.detect_ms + self.reid_ms + self.track_ms


@dataclass
class TrackedFrame:
    index: int
    timestamp: float
    size: tuple[int, int]
    tracks: list[TrackView]
    detections: Detections
    times: FrameTimes = field(default_factory=FrameTimes)
    detected: bool = True


def config_for_mode(cfg: ApplianceConfig, mode: str | None) -> ApplianceConfig:
    """``proposed``: sections and the cylinder; ``baseline``: the whole band and plain DeepSORT."""
    if mode is None:
        return cfg
    return with_overrides(cfg, detection={"mode": mode}, tracker={"cylinder": mode == "proposed"})


class Pipeline:
    def __init__(self, cfg: ApplianceConfig, detector=None, embedder="auto", fps: float = 30.0):
        self.cfg = cfg
        self.detector = detector or build_detector(cfg)
        self.embedder = build_embedder(cfg) if embedder == "auto" else embedder
        self.fps = fps
        self.cylinder = cfg.tracker.cylinder
        self._tracker: Tracker | None = None
        self._size: tuple[int, int] | None = None
        self._last_seen: dict[int, int] = {}  # track id -> source frame index of its last detection

    @property
    def tracker(self) -> Tracker | None:
        return self._tracker

    def _tracker_for(self, size: tuple[int, int]) -> Tracker:
        if self._tracker is None or self._size != size:
            self._size = size
            self._tracker = Tracker(self.cfg.tracker, float(size[0]) if self.cylinder else None)
        return self._tracker

    def process(self, image: np.ndarray, index: int, timestamp: float, detections: Detections | None = None, detect: bool = True) -> TrackedFrame:
        """Track one frame.

        ``detections`` replaces the detector's; ``detect=False`` runs no detector
        and carries the tracks on their Kalman prediction (the real-time loop's
        way to stay within its budget).
        """
        h, w = image.shape[:2]
        times = FrameTimes()
        tracker = self._tracker_for((w, h))
        if not detect:
            t0 = time.perf_counter()
            tracker.predict(detection_follows=False)
            views = self.views(tracker, w, h)
            times.track_ms = (time.perf_counter() - t0) * 1e3
            return TrackedFrame(index, timestamp, (w, h), views, Detections.empty(), times, detected=False)
        t0 = time.perf_counter()
        dets = self.detector.detect(image) if detections is None else detections
        t1 = time.perf_counter()
        tracker.predict()
        features = None
        if self.embedder is not None and len(dets):
            need = tracker.needs_embedding(dets.boxes, self.cfg.reid.max_crops_per_frame)
            features = np.full((len(dets), self.embedder.dim), np.nan, np.float32)
            if need.any():
                features[need] = self.embedder.embed(image, dets.boxes[need], cylinder=self.cylinder)
            times.crops = int(need.sum())
        t2 = time.perf_counter()
        tracker.update(dets.boxes, dets.scores, features)
        for t in tracker.tracks:
            if t.time_since_update == 0:
                self._last_seen[t.track_id] = index
        if len(self._last_seen) > 4 * len(tracker.tracks) + 64:  # forget tracks long deleted
            alive = {t.track_id for t in tracker.tracks}
            self._last_seen = {k: v for k, v in self._last_seen.items() if k in alive}
        views = self.views(tracker, w, h)
        t3 = time.perf_counter()
        times.detect_ms, times.reid_ms, times.track_ms = (t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3
        return TrackedFrame(index, timestamp, (w, h), views, dets, times)

    def views(self, tracker: Tracker, w: int, h: int) -> list[TrackView]:
        out = []
        for t in tracker.output_tracks():
            box = t.box(tracker.width)
            if not tracker.width:  # a plain image: keep the written box inside it
                x1, x2 = np.clip([box[0], box[0] + box[2]], 0, w)
                box[0], box[2] = x1, x2 - x1
            (yaw, pitch), = geometry.box_center_angles(box[None], w, h)
            (wd, hd), = geometry.box_angular_size(box[None], w, h)
            vx, vy = t.velocity()
            out.append(TrackView(
                id=t.track_id, box=[float(v) for v in box], yaw=float(yaw), pitch=float(pitch),
                width_deg=float(wd), height_deg=float(hd),
                yaw_rate=float(vx * 360.0 / w * self.fps), pitch_rate=float(-vy * 180.0 / h * self.fps),
                age=int(t.age), last_seen=int(self._last_seen.get(t.track_id, -1)), confidence=float(t.score),
                seam_crossings=int(t.seam_crossings),
            ))
        return out

    def close(self) -> None:
        self.detector.close()
        if self.embedder is not None:
            self.embedder.close()
