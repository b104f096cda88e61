"""One frame in, tracks out: detection, re-id embedding where needed, DeepSORT on the cylinder.

The stage between the parts (camera frames, vision, tracking) and their users
(the real-time service, the command line, the benchmarks): it wires a
detector, an embedder and a tracker from the config, and says what clients see
of each track (``TrackView``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import geometry
from .config import ApplianceConfig, TrackerConfig, with_overrides
from .tracking import KalmanFilter, Tracker
from .vision.detect import build_detector
from .vision.detections import Detections, Detector
from .vision.reid import ReidEmbedder, build_embedder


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


def build_tracker(tc: TrackerConfig, width: float | None) -> Tracker:
    """A DeepSORT tracker with the config's parameters, on a cylinder of circumference ``width`` (None: a plain image)."""
    kalman = KalmanFilter(width, tc.std_weight_position, tc.std_weight_velocity)
    return Tracker(
        width,
        max_age=tc.max_age,
        n_init=tc.n_init,
        max_iou_distance=tc.max_iou_distance,
        max_cosine_distance=tc.max_cosine_distance,
        nn_budget=tc.nn_budget,
        gate_position_only=tc.gate_position_only,
        reid_skip_unambiguous=tc.reid_skip_unambiguous,
        reid_refresh_frames=tc.reid_refresh_frames,
        kalman=kalman,
    )


class Pipeline:
    """Detector, embedder and tracker for one stream; ``process`` takes one frame."""

    def __init__(
        self, cfg: ApplianceConfig, detector: Detector | None = None, embedder: ReidEmbedder | None | str = "auto", fps: float = 30.0
    ):
        self.cfg = cfg
        self.detector: Detector = detector or build_detector(cfg)
        self.embedder: ReidEmbedder | None = build_embedder(cfg) if embedder == "auto" else embedder  # type: ignore[assignment]
        self.fps = fps
        self.cylinder = cfg.tracker.cylinder
        self._tracker: Tracker | None = None
        self._size: tuple[int, int] | None = None

    @property
    def tracker(self) -> Tracker | None:
        return self._tracker

    def _tracker_for(self, size: tuple[int, int]) -> Tracker:
        if self._tracker is None or self._size != size:
            self._size = size
            self._tracker = build_tracker(self.cfg.tracker, float(size[0]) if self.cylinder else None)
        return self._tracker

    def process(self, image: np.ndarray, index: int, timestamp: float, detect: bool = True) -> TrackedFrame:
        """Track one frame.

        ``detect=False`` runs no detector and carries the tracks on their Kalman
        prediction (the real-time loop's way to stay within its budget).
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
        dets = self.detector.detect(image)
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
        tracker.update(dets.boxes, dets.scores, features, frame_index=index)
        views = self.views(tracker, w, h)
        t3 = time.perf_counter()
        times.detect_ms, times.reid_ms, times.track_ms = (t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3
        return TrackedFrame(index, timestamp, (w, h), views, dets, times)

    def views(self, tracker: Tracker, w: int, h: int) -> list[TrackView]:
        out = []
        for t in tracker.output_tracks():
            box = geometry.clip_boxes(t.box(tracker.width)[None], w, h, cylinder=bool(tracker.width))[0]
            ((yaw, pitch),) = geometry.box_center_angles(box[None], w, h)
            ((wd, hd),) = geometry.box_angular_size(box[None], w, h)
            vx, vy = t.velocity()
            out.append(
                TrackView(
                    id=t.track_id,
                    box=[float(v) for v in box],
                    yaw=float(yaw),
                    pitch=float(pitch),
                    width_deg=float(wd),
                    height_deg=float(hd),
                    yaw_rate=float(vx * 360.0 / w * self.fps),
                    pitch_rate=float(-vy * 180.0 / h * self.fps),
                    age=int(t.age),
                    last_seen=int(t.last_seen),
                    confidence=float(t.score),
                    seam_crossings=int(t.seam_crossings),
                )
            )
        return out

    def close(self) -> None:
        self.detector.close()
        if self.embedder is not None:
            self.embedder.close()
