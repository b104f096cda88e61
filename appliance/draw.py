"""Drawing boxes, sections and tracks on panoramas, for people to look at."""

from __future__ import annotations

import cv2
import numpy as np

from . import geometry


def id_color(track_id: int) -> tuple[int, int, int]:
    """A stable, distinct BGR color for an ID."""
    hue = (int(track_id) * 47) % 180
    hsv = np.array([[[hue, 220, 255]]], dtype=np.uint8)
    b, g, r = (int(v) for v in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])
    return b, g, r


def draw_box(img: np.ndarray, box, color, label: str | None = None, thickness: int = 2) -> None:
    """Draw a box on the cylinder: one across the seam is drawn on both edges."""
    h, w = img.shape[:2]
    for x, y, bw, bh in geometry.split_at_seam(box, w):
        p1 = (int(round(x)), int(round(y)))
        p2 = (int(round(x + bw)) - 1, int(round(y + bh)) - 1)
        cv2.rectangle(img, p1, p2, color, thickness)
        if label:  # on both parts of a seam-straddling box
            (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
            ty = max(th + 2, p1[1] - 3)
            cv2.rectangle(img, (p1[0], ty - th - 2), (p1[0] + tw + 2, ty + 2), color, -1)
            cv2.putText(img, label, (p1[0] + 1, ty), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)


def draw_sections(img: np.ndarray, sections: list[geometry.Section]) -> None:
    """The band, each section's borders, and the middle part whose boxes are kept."""
    h, w = img.shape[:2]
    if not sections:
        return
    y0, y1 = sections[0].y0, sections[0].y0 + sections[0].height
    overlay = img.copy()
    cv2.rectangle(overlay, (0, 0), (w - 1, y0), (40, 40, 40), -1)
    cv2.rectangle(overlay, (0, y1), (w - 1, h - 1), (40, 40, 40), -1)
    cv2.addWeighted(overlay, 0.55, img, 0.45, 0, dst=img)
    cv2.line(img, (0, y0), (w - 1, y0), (255, 255, 255), 1)
    cv2.line(img, (0, y1), (w - 1, y1), (255, 255, 255), 1)
    palette = [(255, 128, 0), (0, 200, 255)]
    for s in sections:
        color = palette[s.index % 2]
        # Alternate sections sit at different heights so overlapping borders stay readable.
        top = y0 + 4 + (s.index % 2) * 8
        bottom = y1 - 4 - (s.index % 2) * 8
        for x in (s.x0, s.x0 + s.width):
            xi = int(round(x % w))
            cv2.line(img, (xi, top), (xi, bottom), color, 1)
        a, b = int(round(s.x0 % w)), int(round((s.x0 + s.width) % w))
        _hline(img, a, b, top, color, w)
        ka, kb = int(round(s.keep_x0 % w)), int(round(s.keep_x1 % w))
        _hline(img, ka, kb, bottom, color, w, thickness=3)
        cv2.putText(img, f"S{s.index}", (int(round(s.keep_x0 % w)) + 3, top + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1, cv2.LINE_AA)


def _hline(img, a, b, y, color, width, thickness=1):
    if a <= b:
        cv2.line(img, (a, y), (b, y), color, thickness)
    else:  # wraps around the seam
        cv2.line(img, (a, y), (width - 1, y), color, thickness)
        cv2.line(img, (0, y), (b, y), color, thickness)


def draw_detections(img: np.ndarray, boxes: np.ndarray, scores: np.ndarray, color=(0, 255, 0)) -> None:
    for box, score in zip(boxes, scores):
        draw_box(img, box, color, f"{score:.2f}")


def draw_tracks(img: np.ndarray, ids, boxes) -> None:
    for tid, box in zip(ids, boxes):
        draw_box(img, box, id_color(tid), f"#{tid}")
