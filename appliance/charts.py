"""Boxes on the sphere, and local charts: where a track near a pole keeps its state.

Equirect pixels stretch without bound toward the poles: a person who walks under the camera crosses
every yaw within a few frames, and their box in the panorama spans the whole width. A track there keeps
its Kalman state in a chart of its own: the panorama turned so that the track's direction sits at the
chart's centre (yaw 0, pitch 0, pixel (W/2, H/2)), where equirect pixels are square and uniform to within
a few per cent (a local tangent plane; ``cos(RECENTRE_DEG)`` at the furthest a track drifts before its
chart is moved). A chart is a rotation ``C`` (3, 3), chart-to-camera: direction ``c`` in the chart is
``C @ c`` in the panorama. Charts are upright (roll 0 about their centre's yaw and pitch), so a person's
height runs along the chart's y as it does in the panorama.

In a chart, a detection is measured by its centre's direction and its angular size (``SphereBoxes``),
never by its hull in the panorama: a chart box is (centre in chart pixels, angular width and height at
the chart's scale of W / 360 and H / 180 pixels per degree).

Conventions are those of ``appliance.rotation``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .perspective import box_outline, outline_hull
from .rotation import pixel_jacobian, pixels_to_vectors, vectors_to_pixels, ypr_to_matrix

#: a chart's track is moved to a new chart once it lies this far (degrees) from its chart's centre
RECENTRE_DEG = 10.0
#: detections further than this (degrees) from a chart's centre are not measured in it (they cannot match)
MEASURE_WITHIN_DEG = 60.0


@dataclass(frozen=True)
class SphereBoxes:
    """Boxes as the sphere sees them: centre directions ``centres`` (N, 3), unit, and angular ``sizes_deg``
    (N, 2), width and height in degrees of arc, measured where the box was found (a view or the panorama)."""

    centres: np.ndarray
    sizes_deg: np.ndarray

    def __post_init__(self):
        if self.centres.shape != (len(self.centres), 3) or self.sizes_deg.shape != (len(self.centres), 2):
            raise ValueError(f"sphere boxes: centres {self.centres.shape} and sizes {self.sizes_deg.shape}, need (N, 3) and (N, 2)")

    def __len__(self) -> int:
        return len(self.centres)

    @classmethod
    def empty(cls) -> SphereBoxes:
        return cls(np.zeros((0, 3)), np.zeros((0, 2)))

    @classmethod
    def from_panorama(cls, boxes: np.ndarray, width: float, height: float) -> SphereBoxes:
        """Panorama boxes (N, 4): the centre pixel's direction; the width in arc, w * 360 / W * cos(pitch)."""
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        cx, cy = np.mod(b[:, 0] + b[:, 2] / 2.0, width), b[:, 1] + b[:, 3] / 2.0
        centres = pixels_to_vectors(cx, cy, width, height).reshape(-1, 3)
        arc = np.hypot(centres[:, 0], centres[:, 2])  # cos(pitch)
        return cls(centres, np.stack([b[:, 2] * 360.0 / width * arc, b[:, 3] * 180.0 / height], axis=1))

    def take(self, index) -> SphereBoxes:
        return SphereBoxes(self.centres[index], self.sizes_deg[index])

    @staticmethod
    def concatenate(parts: list[SphereBoxes]) -> SphereBoxes:
        return SphereBoxes(np.concatenate([p.centres for p in parts]), np.concatenate([p.sizes_deg for p in parts]))

    def pitch_deg(self) -> np.ndarray:
        """(N,) pitch of each centre, degrees."""
        return directions_to_angles(self.centres)[1]


def angles_to_directions(yaw_deg, pitch_deg) -> np.ndarray:
    """Unit directions (..., 3) at yaw and pitch (degrees, any matching shapes; scalars give (3,))."""
    y, p = np.radians(np.asarray(yaw_deg, dtype=np.float64)), np.radians(np.asarray(pitch_deg, dtype=np.float64))
    return np.stack([np.cos(p) * np.sin(y), np.sin(p), np.cos(p) * np.cos(y)], axis=-1)


def directions_to_angles(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(yaw in [-180, 180), pitch) in degrees, each (N,), of directions (N, 3) (need not be unit)."""
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    yaw = np.degrees(np.arctan2(d[:, 0], d[:, 2]))
    return np.mod(yaw + 180.0, 360.0) - 180.0, np.degrees(np.arctan2(d[:, 1], np.hypot(d[:, 0], d[:, 2])))


def direction_angles(direction: np.ndarray) -> tuple[float, float]:
    """(yaw in [-180, 180), pitch) in degrees of one direction (3,)."""
    (yaw,), (pitch,) = directions_to_angles(direction)
    return float(yaw), float(pitch)


def chart_at(direction: np.ndarray) -> np.ndarray:
    """(3, 3) the upright chart centred on a direction (3,): ``ypr_to_matrix(yaw, pitch, 0)`` of it."""
    return ypr_to_matrix(*direction_angles(direction), 0.0)


def measure_in_charts(charts: np.ndarray, boxes: SphereBoxes, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Detections in each chart: (N charts, M boxes, 4) centre x, centre y, aspect w/h, height in chart pixels,
    and (N, M) bool, where the box lies within ``MEASURE_WITHIN_DEG`` of the chart's centre (elsewhere the
    numbers mean nothing)."""
    charts = np.asarray(charts, dtype=np.float64).reshape(-1, 3, 3)
    local = np.einsum("nji,mj->nmi", charts, boxes.centres)  # C^T u: each centre in each chart
    x, y = vectors_to_pixels(local, width, height)
    w_px = boxes.sizes_deg[:, 0] * width / 360.0
    h_px = np.maximum(boxes.sizes_deg[:, 1] * height / 180.0, 1e-6)
    out = np.empty(local.shape[:2] + (4,))
    out[..., 0], out[..., 1] = x, y
    out[..., 2] = (w_px / h_px)[None, :]
    out[..., 3] = h_px[None, :]
    return out, local[..., 2] > math.cos(math.radians(MEASURE_WITHIN_DEG))


def chart_centres(xyah: np.ndarray, charts: np.ndarray, width: float, height: float) -> np.ndarray:
    """(N, 3) panorama directions of chart positions (N, >=2) (centre x, y in each chart's pixels)."""
    xyah = np.asarray(xyah, dtype=np.float64).reshape(len(charts), -1)
    local = pixels_to_vectors(xyah[:, 0], xyah[:, 1], width, height).reshape(-1, 3)
    return np.einsum("nij,nj->ni", np.asarray(charts, dtype=np.float64).reshape(-1, 3, 3), local)


def chart_box_to_panorama(xyah: np.ndarray, chart: np.ndarray, width: int, height: int, samples_per_edge: int = 8) -> tuple:
    """A chart box (cx, cy, aspect, h) -> its hull (x, y, w, h) in the panorama and the pole it encloses (-1, 0, +1)."""
    cx, cy, a, h = (float(v) for v in np.asarray(xyah, dtype=np.float64)[:4])
    w = a * h
    xs, ys = box_outline(cx - w / 2.0, cy - h / 2.0, w, h, samples_per_edge)
    px, py = vectors_to_pixels(pixels_to_vectors(xs, ys, width, height) @ chart.T, width, height)
    nx, ny = vectors_to_pixels(chart.T @ np.array([0.0, -1.0, 0.0]), width, height)
    nadir_inside = bool(abs(cx - float(nx)) <= w / 2.0 and abs(cy - float(ny)) <= h / 2.0)
    return outline_hull(px, py, width, height, nadir_inside)


def chart_velocity_to_panorama(xyah_v: np.ndarray, chart: np.ndarray, width: float, height: float) -> np.ndarray:
    """(2,) a chart track's centre velocity (chart pixels per frame) in panorama pixels per frame, at its position
    (``xyah_v``: the state's cx, cy, ..., vx, vy). Near a pole the panorama's x rate is large, as yaw changes fast there."""
    s = np.asarray(xyah_v, dtype=np.float64)
    J, _ = pixel_jacobian(s[0:1], s[1:2], chart, width, height)
    return J[0] @ s[4:6]
