"""One frame's detections as the tracker reads them: boxes, their Kalman measurements, scores and unit features."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels


@dataclass(frozen=True)
class Detections:
    """M detections: ``boxes`` (M, 4) x, y, w, h; ``meas`` (M, 4) the same as centre x, centre y, aspect, height
    (centre x wrapped on a cylinder); ``scores`` (M,); ``feats`` (M, D) unit appearance features, zero rows where
    ``has_feat`` (M,) is false ((M, 0) with none given); ``from_view`` (M,) bool: found by a perspective view
    beyond the band (None: none was)."""

    boxes: np.ndarray
    meas: np.ndarray
    scores: np.ndarray
    feats: np.ndarray
    has_feat: np.ndarray
    from_view: np.ndarray | None

    @classmethod
    def read(
        cls, boxes: np.ndarray, scores: np.ndarray, features: np.ndarray | None, width: float | None, from_view: np.ndarray | None
    ) -> Detections:
        """From a detector's boxes (M, 4), scores (M,) and features (M, D) with NaN rows where absent (None: none), on a
        cylinder of circumference ``width`` (None: a plain image)."""
        boxes = np.ascontiguousarray(np.asarray(boxes, dtype=np.float64).reshape(-1, 4))  # one layout for the kernels
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        m = len(boxes)
        if features is None:
            has_feat, feats = np.zeros(m, dtype=bool), np.zeros((m, 0), np.float32)
        else:
            feats, has_feat = kernels.unit_features(np.ascontiguousarray(features, dtype=np.float32))
        return cls(boxes, kernels.box_measurements(boxes, float(width or 0.0)), scores, feats, has_feat, from_view)

    def __len__(self) -> int:
        return len(self.boxes)

    def feature(self, d: int) -> np.ndarray | None:
        """(D,) detection ``d``'s unit feature, None where it has none."""
        return self.feats[d] if self.has_feat[d] else None
