"""A built-in synthetic 360-degree scene: figures walking around a static camera.

Used where no camera and no footage is present, so the appliance always has
something to show. Some figures cross the left/right seam; all move, so the
motion fallback detector can see them.
"""

from __future__ import annotations

import math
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


# -- seen from above ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GroundWalker:
    """A person on the ground below the camera: where they are at t = 0 (metres east and north of the point
    under the camera), their velocity (metres per second), height, width and colour (BGR)."""

    x0: float
    z0: float
    vx: float
    vz: float
    height_m: float = 1.7
    width_m: float = 0.5
    color: tuple[int, int, int] = (0, 0, 255)
    #: the body below this height (metres) is hidden, as behind a table or a low wall in front of them
    hidden_below_m: float = 0.0

    def position(self, t: float) -> tuple[float, float]:
        return self.x0 + self.vx * t, self.z0 + self.vz * t


def under_camera_walkers() -> list[GroundWalker]:
    """One person walking straight under the camera (1.2 m/s, 0.2 m beside the point below it), one circling at
    4 m and one standing 7 m away: all in pure red, for the stand-in detector of the tests and tools."""
    return [
        GroundWalker(-5.0, 0.2, 1.2, 0.0),
        GroundWalker(0.0, 4.0, 0.0, 0.0),  # moved on a circle by OverheadScene
        GroundWalker(-5.0, -5.0, 0.0, 0.0),
    ]


class OverheadScene:
    """People on a tiled floor seen by a camera ``camera_height_m`` above it (a drone, a mast, a ceiling).

    Each person is an upright cylinder (their width across, their height tall) standing on the floor; frames
    are rendered by casting each panorama pixel's ray, only over the pixels a person can cover. The second
    walker of ``under_camera_walkers`` circles the camera at its starting distance (0.3 rad/s). Ground truth
    (``truth``): each person's centre (half their height up) as yaw and pitch, and their angular size.
    """

    def __init__(
        self,
        width: int = 960,
        height: int = 480,
        camera_height_m: float = 4.0,
        walkers: list[GroundWalker] | None = None,
        fps: float = 15.0,
        frames: int = 150,
        circle_rad_s: float = 0.3,
        seed: int = 3,
    ):
        if not camera_height_m > 0:
            raise ValueError(f"camera_height_m must be positive, got {camera_height_m}")
        self.size = (width, height)
        self.camera_height_m = camera_height_m
        self.walkers = under_camera_walkers() if walkers is None else walkers
        self.fps = fps
        self.frame_count = frames
        self.circle_rad_s = circle_rad_s
        self.path = "synthetic-overhead"
        ys, xs = np.mgrid[0:height, 0:width] + 0.5
        yaw = xs / width * 2 * np.pi - np.pi
        pitch = np.pi / 2 - ys / height * np.pi
        self._rays = np.stack([np.cos(pitch) * np.sin(yaw), np.sin(pitch), np.cos(pitch) * np.cos(yaw)], axis=-1)
        self._bg = self._floor(seed)

    def _floor(self, seed: int) -> np.ndarray:
        """Grey tiles of 1 m on the floor, a pale ceiling above the horizon."""
        rng = np.random.default_rng(seed)
        h, w = self.size[1], self.size[0]
        img = np.full((h, w, 3), (200, 195, 190), np.uint8)
        d = self._rays
        down = d[..., 1] < -1e-3
        t = np.where(down, -self.camera_height_m / np.minimum(d[..., 1], -1e-3), 0.0)
        gx, gz = np.floor(t * d[..., 0]).astype(np.int64), np.floor(t * d[..., 2]).astype(np.int64)
        shade = rng.integers(70, 150, size=(64, 64))
        img[down] = shade[gx[down] % 64, gz[down] % 64][:, None].astype(np.uint8)
        return cv2.GaussianBlur(img, (3, 3), 0)

    def positions(self, t: float) -> list[tuple[float, float]]:
        out = []
        for k, wk in enumerate(self.walkers):
            x, z = wk.position(t)
            if k == 1 and wk.vx == 0.0 and wk.vz == 0.0 and self.circle_rad_s:
                r, a0 = math.hypot(wk.x0, wk.z0), math.atan2(wk.x0, wk.z0)
                a = a0 + self.circle_rad_s * t
                x, z = r * math.sin(a), r * math.cos(a)
            out.append((x, z))
        return out

    def truth(self, t: float) -> list[tuple[float, float, float, float]]:
        """Per person: yaw, pitch (degrees) of their centre, angular width and height (degrees)."""
        out = []
        for wk, (x, z) in zip(self.walkers, self.positions(t)):
            cy = -self.camera_height_m + wk.height_m / 2
            dist = math.hypot(x, z)
            yaw = math.degrees(math.atan2(x, z))
            pitch = math.degrees(math.atan2(cy, dist))
            rng = math.sqrt(dist**2 + cy**2)
            top = math.atan2(-self.camera_height_m + wk.height_m, dist)
            bottom = math.atan2(-self.camera_height_m, max(dist - wk.width_m / 2, 1e-6))
            out.append((yaw, pitch, math.degrees(2 * math.atan2(wk.width_m / 2, rng)), math.degrees(abs(top - bottom))))
        return out

    def render(self, t: float) -> np.ndarray:
        img = self._bg.copy()
        h, w = img.shape[:2]
        hc = self.camera_height_m
        people = sorted(zip(self.walkers, self.positions(t)), key=lambda p: -math.hypot(*p[1]))  # far ones first
        for wk, (px, pz) in people:
            r = wk.width_m / 2
            # the pixels the person can cover: the rows of their pitch range, every column near the nadir
            dist = math.hypot(px, pz)
            low = math.atan2(-hc, max(dist - r, 0.0))
            high = math.atan2(-hc + wk.height_m, dist + r)
            y0 = max(0, int((math.pi / 2 - max(high, low)) / math.pi * h) - 2)
            y1 = min(h, int((math.pi / 2 - min(high, low)) / math.pi * h) + 3)
            if dist <= r * 1.5 + 0.5 or low < -math.radians(80):
                cols = np.arange(w)
            else:
                half = math.asin(min(1.0, (r + 0.05) / dist))
                c = (math.atan2(px, pz) + math.pi) / (2 * math.pi) * w
                span = int(half / (2 * math.pi) * w) + 3
                cols = np.arange(int(c) - span, int(c) + span + 1) % w
            d = self._rays[y0:y1][:, cols]
            a = d[..., 0] ** 2 + d[..., 2] ** 2
            b = -2 * (d[..., 0] * px + d[..., 2] * pz)
            cc = px**2 + pz**2 - r**2
            disc = b * b - 4 * a * cc
            ts = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0.0))) / np.maximum(2 * a, 1e-12), np.inf)
            ys = ts * d[..., 1]
            side = np.isfinite(ts) & (ts > 0) & (ys >= -hc + wk.hidden_below_m) & (ys <= -hc + wk.height_m)
            # the top of the head: the disc at their height, seen from above
            tc = (-hc + wk.height_m) / np.where(d[..., 1] < -1e-6, d[..., 1], -1e-6)
            top = (d[..., 1] < -1e-6) & ((tc * d[..., 0] - px) ** 2 + (tc * d[..., 2] - pz) ** 2 <= r * r)
            hit = side | top
            rows, cidx = np.nonzero(hit)
            img[y0 + rows, cols[cidx]] = wk.color
        return img

    def __iter__(self) -> Iterator[Frame]:
        for index in range(self.frame_count):
            ts = index / self.fps
            yield Frame(index, ts, self.render(ts))

    def close(self) -> None:
        pass  # nothing held open
