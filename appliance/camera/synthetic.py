"""A built-in synthetic 360-degree scene: figures walking around a static camera.

Used where no camera and no footage is present, so the appliance always has
something to show. Some figures cross the left/right seam; all move, so the
motion fallback detector can see them.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from .frames import Frame, pace


@dataclass(frozen=True)
class Walker:
    yaw0: float  # degrees at t = 0
    yaw_speed: float  # degrees per second (sign: direction)
    pitch: float  # degrees of the box center
    height_deg: float  # angular height
    color: tuple[int, int, int]


def _background(width: int, height: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((height, width, 3), np.uint8)
    img[: height // 2] = (200, 190, 180)  # walls
    img[height // 2 :] = (90, 100, 110)  # floor
    for _ in range(24):  # doors and pictures for texture
        x = int(rng.integers(0, width))
        w = int(rng.integers(width // 80, width // 25))
        y = int(rng.integers(height // 4, height // 2))
        c = tuple(int(v) for v in rng.integers(60, 230, 3))
        cv2.rectangle(img, (x, y), (min(width - 1, x + w), height // 2), c, -1)
    return cv2.GaussianBlur(img, (5, 5), 0)


class SyntheticSource:
    """Frames of the synthetic scene, endless (``frames=None``) or a fixed number."""

    def __init__(
        self, width: int = 1280, height: int = 720, fps: float = 15.0, frames: int | None = None, seed: int = 7, paced: bool = False
    ):
        self.size = (width, height)
        self.fps = fps
        self.frame_count = frames or 0
        self.paced = paced
        self.skipped = 0
        self.path = "synthetic"
        self._bg = _background(width, height, seed)
        self.walkers = [
            Walker(120.0, 20.0, -5.0, 34.0, (40, 40, 160)),  # crosses the seam left to right at 3 s
            Walker(-130.0, -15.0, -4.0, 30.0, (150, 60, 30)),  # crosses it the other way at 3.3 s
            Walker(-60.0, 12.0, -6.0, 38.0, (30, 120, 40)),
            Walker(40.0, -10.0, -3.0, 26.0, (60, 60, 60)),
        ]

    def close(self) -> None:
        pass  # nothing held open

    def render(self, t: float) -> np.ndarray:
        w, h = self.size
        img = self._bg.copy()
        for wk in self.walkers:
            yaw = (wk.yaw0 + wk.yaw_speed * t + 180.0) % 360.0 - 180.0
            cx = (yaw + 180.0) / 360.0 * w
            cy = (90.0 - wk.pitch) / 180.0 * h
            bh = wk.height_deg / 180.0 * h
            bw = bh * 0.4
            for shift in (-w, 0, w):  # drawn three times so it wraps around the seam
                x = cx + shift
                top = int(cy - bh / 2)
                head = int(bh * 0.18)
                cv2.circle(img, (int(x), top + head // 2 + 1), head // 2, (80, 120, 170), -1)
                body = (int(x - bw / 2), top + head, int(x + bw / 2), int(cy + bh / 2))
                cv2.rectangle(img, body[:2], body[2:], wk.color, -1)
                # stripes, so that background subtraction sees the inside of a slow figure move too
                for yy in range(body[1] + 6, body[3], 12):
                    cv2.line(img, (body[0], yy), (body[2], yy), (220, 220, 220), 2)
        return img

    def __iter__(self) -> Iterator[Frame]:
        start = time.monotonic()
        index = 0
        while not self.frame_count or index < self.frame_count:
            ts = index / self.fps
            if self.paced:
                pace(start, ts)
            yield Frame(index, ts, self.render(ts))
            index += 1
