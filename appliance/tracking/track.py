"""One person's track: its Kalman state, life cycle and appearance gallery; box <-> state conversions."""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from . import kernels


class TrackState(IntEnum):
    TENTATIVE = 1
    CONFIRMED = 2
    DELETED = 3


def boxes_to_xyah(boxes: np.ndarray, width: float | None) -> np.ndarray:
    """(N, 4) x, y, w, h -> (N, 4) center x, center y, aspect w/h, height (center x wrapped on a cylinder)."""
    return kernels.box_measurements(np.ascontiguousarray(np.asarray(boxes, dtype=np.float64).reshape(-1, 4)), float(width or 0.0))


def xyah_to_boxes(xyah: np.ndarray, width: float | None) -> np.ndarray:
    """Inverse of boxes_to_xyah; x wrapped into [0, W) on a cylinder."""
    s = np.asarray(xyah, dtype=np.float64).reshape(-1, 4)
    out = np.empty_like(s)  # column by column: cheaper than stacking four columns
    out[:, 2] = s[:, 2] * s[:, 3]
    out[:, 0] = s[:, 0] - out[:, 2] / 2
    out[:, 1] = s[:, 1] - s[:, 3] / 2
    out[:, 3] = s[:, 3]
    if width:
        out[:, 0] = np.mod(out[:, 0], width)
    return out


class Track:
    """One person's state: Kalman mean (8,) and covariance (8, 8), counters, appearance gallery (k, D)."""

    def __init__(self, track_id: int, mean: np.ndarray, cov: np.ndarray, score: float, frame: int, n_init: int, budget: int):
        """``mean`` (8,) and ``cov`` (8, 8) from the Kalman filter's initiate; ``frame`` the tracker's frame count."""
        self.track_id = track_id
        self.mean = mean
        self.cov = cov
        self.score = score
        self.hits = 1
        self.age = 1
        self.time_since_update = 0
        self.n_init = n_init  # hits that confirm it (stricter for a track born where only a view sees)
        self.state = TrackState.CONFIRMED if n_init <= 1 else TrackState.TENTATIVE
        #: the caller's frame index of the last detection (the tracker's own frame count when not given)
        self.last_seen = frame
        self.last_feature_frame = -(10**9)
        self.seam_crossings = 0
        self.last_cx = float(mean[0])
        #: (3, 3) the chart its state lives in near a pole (``appliance.charts``), chart-to-camera; None: the panorama
        self.chart: np.ndarray | None = None
        #: where and when it was last hit (its birth until then): the unit direction (3,) of its centre in the
        #: panorama's frame (turned with the camera), its angular width in degrees and the time in seconds
        self.hit_direction = np.array([0.0, 0.0, 1.0])
        self.hit_width_deg = 0.0
        self.hit_time_s = 0.0
        self._budget = budget
        self._gallery: np.ndarray | None = None
        self._gallery_len = 0
        self._gallery_pos = 0

    @property
    def gallery(self) -> np.ndarray:
        """(k, D) unit features, at most ``budget`` of the latest."""
        if self._gallery is None:
            return np.zeros((0, 0), np.float32)
        return self._gallery[: self._gallery_len]

    @property
    def gallery_size(self) -> int:
        return self._gallery_len

    def add_feature(self, feature: np.ndarray, frame: int) -> None:
        if self._gallery is None:
            self._gallery = np.zeros((self._budget, len(feature)), np.float32)
        self._gallery[self._gallery_pos] = feature  # ring buffer: the oldest is overwritten
        self._gallery_pos = (self._gallery_pos + 1) % self._budget
        self._gallery_len = min(self._gallery_len + 1, self._budget)
        self.last_feature_frame = frame

    def remember_hit(self, direction: np.ndarray, width_deg: float, time_s: float) -> None:
        """Where (a unit direction (3,), kept as given: not to be written to), how wide (degrees) and when (seconds) it
        was hit: what bounds its reach."""
        self.hit_direction = direction
        self.hit_width_deg = float(width_deg)
        self.hit_time_s = float(time_s)

    def advance(self, mean: np.ndarray, cov: np.ndarray, missed: int) -> None:
        """One frame on: the predicted state ``mean`` (8,), ``cov`` (8, 8); ``missed`` (0 or 1) added to its miss count."""
        self.mean, self.cov = mean, cov
        self.age += 1
        self.time_since_update += missed

    def mark_hit(
        self, mean: np.ndarray, cov: np.ndarray, score: float, feature: np.ndarray | None, seen: int, frame: int, width: float | None
    ) -> None:
        """Corrected by a detection: the new state ``mean`` (8,), ``cov`` (8, 8), the detection's score and unit
        feature (D,) (None: not embedded), the caller's frame index ``seen`` and the tracker's ``frame``; confirmed
        at ``n_init`` hits. On a cylinder of circumference ``width`` it counts its crossings of the seam."""
        cx = float(mean[0])
        if width and self.chart is None:
            # the short way from the last corrected center to this one leaves [0, W): it crossed the seam
            # (``geometry.circular_dx`` in Python floats: Python's % rounds as np.mod does)
            moved = self.last_cx + ((cx - self.last_cx + width / 2.0) % width - width / 2.0)
            if moved < 0 or moved >= width:
                self.seam_crossings += 1
        self.mean, self.cov = mean, cov
        self.last_cx = cx
        self.score = float(score)
        self.hits += 1
        self.time_since_update = 0
        self.last_seen = seen
        if feature is not None:
            self.add_feature(feature, frame)
        if self.state == TrackState.TENTATIVE and self.hits >= self.n_init:
            self.state = TrackState.CONFIRMED

    def mark_missed(self, max_age: int) -> None:
        """Not found where it was looked for: a tentative track dies at once, a confirmed one once unseen more than
        ``max_age`` frames."""
        if self.state == TrackState.TENTATIVE or self.time_since_update > max_age:
            self.state = TrackState.DELETED

    def is_confirmed(self) -> bool:
        return self.state == TrackState.CONFIRMED

    def box(self, width: float | None) -> np.ndarray:
        """Its box (x, y, w, h) in the pixels its state lives in: the panorama's, or its chart's (``Tracker.panorama_box``)."""
        return xyah_to_boxes(self.mean[:4], width)[0]

    def velocity(self) -> np.ndarray:
        """(vx, vy) of the box center in pixels per frame (of its chart, for a track in one)."""
        return self.mean[4:6].copy()
