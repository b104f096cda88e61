"""Association costs between tracks and detections. Lower is closer; all return (tracks, detections)."""

from __future__ import annotations

import numpy as np

from .. import geometry


def iou_cost(track_boxes: np.ndarray, det_boxes: np.ndarray, width: float | None) -> np.ndarray:
    """1 - IoU of (N, 4) and (M, 4) x, y, w, h boxes; on the cylinder when ``width`` is set."""
    if width:
        return 1.0 - geometry.cylinder_iou(track_boxes, det_boxes, width)
    return 1.0 - geometry.box_iou(track_boxes, det_boxes)


def normalize(features: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (zero rows stay zero)."""
    f = np.asarray(features, dtype=np.float32)
    n = np.linalg.norm(f, axis=1, keepdims=True)
    return f / np.maximum(n, 1e-12)


def nearest_cosine_cost(galleries: list[np.ndarray], features: np.ndarray) -> np.ndarray:
    """Smallest cosine distance from each track's gallery (k_i, D) to each feature (M, D).

    Features and galleries are unit rows. All galleries go through one matrix
    product; a track with an empty gallery gets distance 1 (no evidence).
    """
    n, m = len(galleries), len(features)
    cost = np.ones((n, m))
    sizes = np.array([len(g) for g in galleries])
    if m == 0 or sizes.sum() == 0:
        return cost
    nonempty = np.flatnonzero(sizes)
    stacked = np.concatenate([galleries[i] for i in nonempty])
    sims = stacked @ features.T  # (sum k_i, M)
    starts = np.concatenate([[0], np.cumsum(sizes[nonempty])[:-1]])
    cost[nonempty] = 1.0 - np.maximum.reduceat(sims, starts, axis=0)
    return cost
