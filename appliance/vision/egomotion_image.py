"""The camera-rotation estimator's grey work image, and the regions on it: the usable band, the exclude boxes.

Work pixels are continuous coordinates on the (h, w) work image (a pixel's centre at +0.5); boxes are (N, 4)
(x, y, w, h) in work pixels, x in [0, w), and a box past the right edge continues at x = 0 (the seam).
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def work_image(frame: np.ndarray, width: int = 320) -> np.ndarray:
    """BGR or grey (H, W[, 3]) -> the estimator's grey work image (h, w) uint8, w = ``width``, the aspect kept.

    Given a work image, the estimator uses it as it is (boxes are then in work pixels): a replay of many
    frames can keep these instead of the frames."""
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
    H, W = grey.shape[:2]
    w, h = work_size(W, H, width)
    img = grey
    # Halving with INTER_LINEAR samples between pixel pairs: an exact 2x2 mean, much faster than INTER_AREA.
    while img.shape[1] >= 2 * w and img.shape[0] >= 2 * h and img.shape[1] % 2 == 0 and img.shape[0] % 2 == 0:
        img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_LINEAR)
    if img.shape[1] != w or img.shape[0] != h:
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


def work_size(W: int, H: int, width: int) -> tuple[int, int]:
    """The work image's (w, h) for an input of W x H pixels: ``width`` wide, the aspect kept, at least 16 high."""
    return int(width), max(16, int(round(width * H / W)))


def band_rows(limit_deg: float, height: int) -> tuple[int, int]:
    """Rows [y0, y1) of a work image ``height`` high with |pitch| <= limit_deg."""
    y0 = int(math.ceil((90.0 - limit_deg) / 180.0 * height))
    y1 = int(math.floor((90.0 + limit_deg) / 180.0 * height))
    return max(0, y0), min(height, y1)


def texture(img: np.ndarray, pole_limit_deg: float) -> float:
    """Fine detail of the usable band of a work image (h, w): mean |I - blur3x3(I)| (grey levels).

    Blur and blank walls drive it to 0."""
    y0, y1 = band_rows(pole_limit_deg, img.shape[0])
    band = img[y0:y1]
    return float(cv2.norm(band, cv2.GaussianBlur(band, (3, 3), 0), cv2.NORM_L1)) / max(1, band.size)


def scale_boxes(boxes, size: tuple[int, int], work: tuple[int, int]) -> np.ndarray:
    """(N, 4) boxes in pixels of an input ``size`` (W, H) -> (N, 4) in work pixels of ``work`` (w, h), x wrapped into [0, w)."""
    if boxes is None:
        return np.zeros((0, 4))
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4).copy()
    W, H = size
    w, h = work
    b[:, [0, 2]] *= w / W
    b[:, [1, 3]] *= h / H
    b[:, 0] = np.mod(b[:, 0], w)
    return b


def in_boxes(x: np.ndarray, y: np.ndarray, boxes: np.ndarray, width: int) -> np.ndarray:
    """Work-pixel points (N,) inside any box (M, 4) on the cylinder ``width`` around -> (N,) bool."""
    if len(boxes) == 0 or len(x) == 0:
        return np.zeros(len(x), dtype=bool)
    dx = np.mod(x[:, None] - boxes[None, :, 0], width)  # offset past the left edge, the wrapped way
    inside = (dx <= boxes[None, :, 2]) & (y[:, None] >= boxes[None, :, 1]) & (y[:, None] <= boxes[None, :, 1] + boxes[None, :, 3])
    return inside.any(axis=1)


def box_mask(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """(height, width) uint8 work-image mask, 255 inside the boxes (N, 4) (wrapping the seam)."""
    mask = np.zeros((height, width), np.uint8)
    for bx, by, bw, bh in boxes:
        for sx in (bx, bx - width):  # a box past the right edge continues at x = 0
            x0, x1 = int(math.floor(sx)), int(math.ceil(sx + bw))
            if x1 > 0 and x0 < width:
                mask[max(0, int(math.floor(by))) : max(0, int(math.ceil(by + bh))), max(0, x0) : min(width, x1)] = 255
    return mask


def blank_boxes(img: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Copy of a work image (h, w) with the boxes (N, 4) filled with its mean grey, so they add no phase-correlation peak."""
    if len(boxes) == 0:
        return img
    out = img.copy()
    h, w = img.shape
    out[box_mask(boxes, w, h) > 0] = int(round(cv2.mean(img)[0]))
    return out
