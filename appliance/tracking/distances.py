"""Association costs between tracks and detections. Lower is closer; all return (tracks, detections)."""

from __future__ import annotations

import numpy as np

from . import kernels


def offset_iou_cost(track_xyah: np.ndarray, centres: np.ndarray, width: float | None) -> np.ndarray:
    """(M,) 1 - IoU of one track's box (cx, cy, aspect, h) with the same box moved to each detection centre (M, 2):
    an overlap that depends on where the detections are, not on their shape (x the short way on a cylinder)."""
    cx, cy, a, h = (float(v) for v in track_xyah[:4])
    w = a * h
    dx = np.asarray(centres[:, 0], dtype=np.float64) - cx
    if width:
        dx = np.mod(dx + width / 2.0, width) - width / 2.0
    dy = np.asarray(centres[:, 1], dtype=np.float64) - cy
    inter = np.maximum(w - np.abs(dx), 0.0) * np.maximum(h - np.abs(dy), 0.0)
    return 1.0 - inter / np.maximum(2.0 * w * h - inter, 1e-12)


def normalize(features: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (zero rows stay zero)."""
    f = np.asarray(features, dtype=np.float32)
    n = np.sqrt(np.add.reduce(f * f, axis=1, keepdims=True))  # np.linalg.norm's own sums, without its dispatch
    return f / np.maximum(n, 1e-12)


def nearest_cosine_cost(
    galleries: list[np.ndarray], features: np.ndarray, allowed: np.ndarray | None = None, fill: float = 1.0
) -> np.ndarray:
    """Smallest cosine distance from each track's gallery (k_i, D) to each feature (M, D).

    Features and galleries are unit rows. Only pairs where ``allowed`` (N, M) is
    true are computed (DeepSORT computes all, then gates most away); the rest,
    and tracks with an empty gallery, get ``fill``.
    """
    n, m = len(galleries), len(features)
    cost = np.full((n, m), fill, dtype=np.float64)
    if allowed is None:
        allowed = np.ones((n, m), dtype=bool)
    # the pairs allowed, row by row, in one pass over the whole mask
    starts, cols = kernels.pairs_by_row(np.asarray(allowed, dtype=bool))
    bounds = starts.tolist()
    for i, g in enumerate(galleries):
        lo, hi = bounds[i], bounds[i + 1]
        if lo < hi and len(g):
            kernels.nearest_cosine(cost, i, g, features, cols[lo:hi])
    return cost
