"""Equirectangular geometry: pure functions, any frame size.

Conventions (continuous pixel coordinates, the left edge of pixel ``i`` is ``i``):

* yaw runs from -180 deg at x = 0 to +180 deg at x = W (left to right);
* pitch runs from +90 deg at y = 0 to -90 deg at y = H (top to bottom);
* a box is ``(x, y, w, h)`` on the cylinder: ``x`` in ``[0, W)``; a box with
  ``x + w > W`` runs across the left/right seam and continues at ``x = 0``.

Box arrays have shape ``(N, 4)`` in that ``(x, y, w, h)`` order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def pixel_to_angles(x, y, width: int, height: int):
    """Pixel coordinates -> (yaw, pitch) in degrees. Arrays or scalars."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    yaw = x / width * 360.0 - 180.0
    pitch = 90.0 - y / height * 180.0
    return yaw, pitch


def angles_to_pixel(yaw, pitch, width: int, height: int):
    """(yaw, pitch) in degrees -> pixel coordinates; yaw is wrapped into [0, W)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    pitch = np.asarray(pitch, dtype=np.float64)
    x = np.mod((yaw + 180.0) / 360.0 * width, width)
    y = (90.0 - pitch) / 180.0 * height
    return x, y


def wrap_yaw(yaw):
    """Wrap degrees into [-180, 180)."""
    return np.mod(np.asarray(yaw, dtype=np.float64) + 180.0, 360.0) - 180.0


def wrap_x(x, width: float):
    """Wrap x into [0, W)."""
    return np.mod(np.asarray(x, dtype=np.float64), width)


def circular_dx(x_to, x_from, width: float):
    """Signed shortest horizontal offset from ``x_from`` to ``x_to`` on the circle, in [-W/2, W/2)."""
    d = np.asarray(x_to, dtype=np.float64) - np.asarray(x_from, dtype=np.float64)
    return np.mod(d + width / 2.0, width) - width / 2.0


def normalize_boxes(boxes, width: float) -> np.ndarray:
    """Copy of ``boxes`` (N, 4) with x wrapped into [0, W)."""
    out = np.array(boxes, dtype=np.float64).reshape(-1, 4)
    out[:, 0] = np.mod(out[:, 0], width)
    return out


def clip_boxes(boxes, width: float, height: float, cylinder: bool = True) -> np.ndarray:
    """Copy of ``boxes`` (N, 4) inside the frame: rows clipped to [0, H); on the cylinder x wrapped into [0, W)
    and w at most W, on a plain image columns clipped to [0, W)."""
    out = np.array(boxes, dtype=np.float64).reshape(-1, 4)
    y1 = np.clip(out[:, 1], 0, height)
    y2 = np.clip(out[:, 1] + out[:, 3], 0, height)
    out[:, 1], out[:, 3] = y1, y2 - y1
    if cylinder:
        out[:, 0] = np.mod(out[:, 0], width)
        out[:, 2] = np.minimum(out[:, 2], width)
    else:
        x1 = np.clip(out[:, 0], 0, width)
        x2 = np.clip(out[:, 0] + out[:, 2], 0, width)
        out[:, 0], out[:, 2] = x1, x2 - x1
    return out


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Plane IoU matrix (N, M) of boxes (N, 4) and (M, 4)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    ax1, ay1 = a[:, 0:1], a[:, 1:2]
    ax2, ay2 = ax1 + a[:, 2:3], ay1 + a[:, 3:4]
    bx1, by1 = b[:, 0], b[:, 1]
    bx2, by2 = bx1 + b[:, 2], by1 + b[:, 3]
    # np.maximum(x, 0.0), not np.clip: the same overlaps at a fraction of the call's cost
    iw = np.maximum(np.minimum(ax2, bx2) - np.maximum(ax1, bx1), 0.0)
    ih = np.maximum(np.minimum(ay2, by2) - np.maximum(ay1, by1), 0.0)
    inter = iw * ih
    union = a[:, 2:3] * a[:, 3:4] + b[:, 2] * b[:, 3] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def cylinder_iou(a: np.ndarray, b: np.ndarray, width: float) -> np.ndarray:
    """IoU matrix (N, M) on the cylinder of circumference ``width``.

    Each box of ``b`` is compared at the placement (shifted by a multiple of W)
    whose center is nearest the box of ``a``: for boxes narrower than half the
    frame that is the only placement that can overlap. Wider boxes are compared
    at all three placements.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    if (a[:, 2] >= width / 2).any() or (b[:, 2] >= width / 2).any():
        a, b = normalize_boxes(a, width), normalize_boxes(b, width)
        best = box_iou(a, b)
        for shift in (-width, width):
            shifted = b.copy()
            shifted[:, 0] += shift
            best = np.maximum(best, box_iou(a, shifted))
        return best
    acx = a[:, 0:1] + a[:, 2:3] / 2
    bcx = b[:, 0] + b[:, 2] / 2
    dcx = np.mod(bcx - acx + width / 2, width) - width / 2  # (N, M) center offset the short way
    ax1 = a[:, 0:1]
    bx1 = ax1 + a[:, 2:3] / 2 + dcx - b[:, 2] / 2  # b's left edge placed next to a
    iw = np.maximum(np.minimum(ax1 + a[:, 2:3], bx1 + b[:, 2]) - np.maximum(ax1, bx1), 0.0)
    ih = np.maximum(np.minimum(a[:, 1:2] + a[:, 3:4], b[:, 1] + b[:, 3]) - np.maximum(a[:, 1:2], b[:, 1]), 0.0)
    inter = iw * ih
    union = a[:, 2:3] * a[:, 3:4] + b[:, 2] * b[:, 3] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def nms_cylinder(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float, width: float | None) -> np.ndarray:
    """Greedy non-maximum suppression; returns kept indices, highest score first.

    ``width`` None means plain (non-wrapping) boxes.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    if len(order) == 0:
        return order.astype(np.int64)
    ious = cylinder_iou(boxes, boxes, width) if width else box_iou(boxes, boxes)
    keep = []
    suppressed = np.zeros(len(boxes), dtype=bool)
    for i in order:
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= ious[i] > iou_threshold
    return np.asarray(keep, dtype=np.int64)


def split_at_seam(box, width: float) -> list[tuple[float, float, float, float]]:
    """A box on the cylinder as one or two plain boxes inside [0, W) (for drawing and cropping)."""
    x, y, w, h = (float(v) for v in box)
    x = float(np.mod(x, width))
    if x + w <= width:
        return [(x, y, w, h)]
    return [(x, y, width - x, h), (0.0, y, x + w - width, h)]


def box_center_angles(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, 2) yaw, pitch of box centers in degrees (yaw wrapped into [-180, 180))."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    cx = np.mod(boxes[:, 0] + boxes[:, 2] / 2.0, width)
    cy = boxes[:, 1] + boxes[:, 3] / 2.0
    yaw, pitch = pixel_to_angles(cx, cy, width, height)
    return np.stack([wrap_yaw(yaw), pitch], axis=1)


def box_angular_size(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """(N, 2) angular width and height of boxes in degrees."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.stack([boxes[:, 2] * 360.0 / width, boxes[:, 3] * 180.0 / height], axis=1)


def band_rows(pitch_top: float, pitch_bottom: float, height: int) -> tuple[int, int]:
    """Rows [y0, y1) of the band between two pitches (degrees), rounded to whole pixels."""
    if not pitch_top > pitch_bottom:
        raise ValueError(f"band pitch_top ({pitch_top}) must be above pitch_bottom ({pitch_bottom})")
    _, y0 = angles_to_pixel(0.0, pitch_top, 1, height)
    _, y1 = angles_to_pixel(0.0, pitch_bottom, 1, height)
    return int(round(float(y0))), int(round(float(y1)))


@dataclass(frozen=True)
class Section:
    """One detection section, in input-frame pixels.

    ``x0`` may be such that ``x0 + width > W``: the section wraps around the seam.
    ``keep_x0 .. keep_x1`` is the middle part (absolute x, may also exceed W)
    inside which a detection's center must lie to be kept.
    """

    index: int
    x0: float
    width: float
    y0: int
    height: int
    keep_x0: float
    keep_x1: float


def section_layout(
    frame_width: int,
    frame_height: int,
    pitch_top: float,
    pitch_bottom: float,
    resize_width: int,
    sections: int,
    section_width: int,
    section_stride: int,
    keep_fraction: float,
) -> list[Section]:
    """The paper's overlapping sections, mapped back into the input frame.

    Sections are defined on the band resized to ``resize_width`` pixels wide (the
    paper: 2880), ``section_width`` wide at ``section_stride``; the last ones wrap
    around the seam. Horizontal resize factor ``resize_width / frame_width``
    converts them into input pixels.
    """
    y0, y1 = band_rows(pitch_top, pitch_bottom, frame_height)
    fx = frame_width / resize_width
    margin = (1.0 - keep_fraction) / 2.0 * section_width
    out = []
    for k in range(sections):
        start = k * section_stride
        out.append(
            Section(
                index=k,
                x0=start * fx,
                width=section_width * fx,
                y0=y0,
                height=y1 - y0,
                keep_x0=(start + margin) * fx,
                keep_x1=(start + section_width - margin) * fx,
            )
        )
    return out


def in_keep_zone(center_x: np.ndarray, section: Section, width: float) -> np.ndarray:
    """Whether absolute center x (already wrapped into [0, W)) lies in the section's middle part."""
    rel = np.mod(np.asarray(center_x, dtype=np.float64) - section.keep_x0, width)
    return rel < (section.keep_x1 - section.keep_x0)
