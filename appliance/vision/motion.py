"""Moving-blob person detection for a static camera: the fallback when no model file is found (no weights needed)."""

from __future__ import annotations

import time

import cv2
import numpy as np

from .. import geometry
from ..config import DetectionConfig
from .detections import Detections, StageTimes, finish_boxes


class MotionDetector:
    """Moving-blob detector for a static camera (no model weights needed).

    MOG2 background subtraction on a downscaled band; blobs are boxes. Blobs that
    touch both the left and the right edge at overlapping rows are one person on
    the seam and are joined into one box.
    """

    mode = "motion"
    is_fallback = True
    tiles_per_frame = 1
    description = "motion (fallback: no model file)"

    def __init__(self, detection: DetectionConfig, min_area_fraction: float = 0.0004, work_width: int = 640):
        self.cfg = detection
        self.work_width = work_width
        self.min_area_fraction = min_area_fraction
        self.subtractor = cv2.createBackgroundSubtractorMOG2(history=300, varThreshold=25, detectShadows=False)
        self.kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
        self.timing = StageTimes()

    def detect(self, frame: np.ndarray) -> Detections:
        t0 = time.perf_counter()
        h, w = frame.shape[:2]
        y0, y1 = geometry.band_rows(self.cfg.band.pitch_top, self.cfg.band.pitch_bottom, h)
        s = self.work_width / w
        small = cv2.resize(frame[y0:y1], (self.work_width, max(1, int(round((y1 - y0) * s)))), interpolation=cv2.INTER_AREA)
        t1 = time.perf_counter()
        mask = self.subtractor.apply(small)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self.kernel)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self.kernel, iterations=2)
        n, _, stats, _ = cv2.connectedComponentsWithStats((mask > 0).astype(np.uint8))
        t2 = time.perf_counter()
        min_area = self.min_area_fraction * mask.size * 4
        blobs = [
            (int(stats[i, 0]), int(stats[i, 1]), int(stats[i, 2]), int(stats[i, 3]))
            for i in range(1, n)
            if stats[i, 4] >= min_area / 4 and stats[i, 3] >= 4
        ]
        blobs = _join_seam_blobs(blobs, mask.shape[1])
        if not blobs:
            self.timing = StageTimes((t1 - t0) * 1e3, (t2 - t1) * 1e3, (time.perf_counter() - t2) * 1e3)
            return Detections.empty()
        b = np.array(blobs, dtype=np.float64) / s
        b[:, 1] += y0
        areas = b[:, 2] * b[:, 3]
        scores = np.clip(areas / (areas.max() + 1e-9), 0.3, 1.0) * 0.9
        out = finish_boxes(b, scores, np.full(len(b), -1), w, h, 0.3, 4.0)
        self.timing = StageTimes((t1 - t0) * 1e3, (t2 - t1) * 1e3, (time.perf_counter() - t2) * 1e3)
        return out

    def close(self) -> None:
        pass


def _join_seam_blobs(blobs: list[tuple[int, int, int, int]], width: int) -> list[tuple[int, int, int, int]]:
    """Join a blob touching x = 0 with one touching x = W at overlapping rows into one wrapped box."""
    left = [b for b in blobs if b[0] == 0]
    right = [b for b in blobs if b[0] + b[2] >= width]
    joined = set()
    out = [b for b in blobs if b not in left and b not in right]
    for r in right:
        for lb in left:
            if lb in joined:
                continue
            if min(r[1] + r[3], lb[1] + lb[3]) > max(r[1], lb[1]):
                top = min(r[1], lb[1])
                bottom = max(r[1] + r[3], lb[1] + lb[3])
                out.append((r[0], top, width - r[0] + lb[2], bottom - top))
                joined.update([lb, r])
                break
    out += [b for b in left + right if b not in joined]
    return out
