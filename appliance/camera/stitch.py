"""Dual-fisheye -> equirectangular stitching with maps computed once per profile and size.

World frame: z forward (yaw 0), x right (yaw +90 deg), y up. A lens looking at
yaw psi is the forward lens turned by psi about the vertical axis; in its image,
right is the lens's right and up is world up (roll and pitch refine that).

Stitching is one ``cv2.remap`` of the whole output from the nearest lens, with
fixed-point maps, plus, with blending on, a feathered mix of both lenses in the
rectangles that cover the band they share. Light fall-off (vignetting) can be
compensated by a radial gain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ConfigError
from .frames import Frame, FrameSource
from .profiles import Lens, Profile

# -- geometry (pure) ---------------------------------------------------------------------------------


def rotation(yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """Lens-to-world rotation: turned by yaw about y (up), then tilted by pitch about x, rolled about z."""
    y, p, r = (math.radians(v) for v in (yaw_deg, pitch_deg, roll_deg))
    ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    rx = np.array([[1, 0, 0], [0, math.cos(p), math.sin(p)], [0, -math.sin(p), math.cos(p)]])
    rz = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    return ry @ rx @ rz


def equirect_directions(width: int, height: int) -> np.ndarray:
    """(H, W, 3) unit world directions of equirect pixel centers (yaw -180..180 left to right, pitch 90..-90)."""
    yaw = (np.arange(width) + 0.5) / width * 2 * np.pi - np.pi
    pitch = np.pi / 2 - (np.arange(height) + 0.5) / height * np.pi
    cp = np.cos(pitch)[:, None]
    return np.stack(
        [cp * np.sin(yaw)[None, :], np.broadcast_to(np.sin(pitch)[:, None], (height, width)), cp * np.cos(yaw)[None, :]], axis=-1
    )


def fisheye_project(dirs: np.ndarray, lens: Lens, frame_h: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World directions (..., 3) -> lens pixel x, y (in the whole frame) and angle from its axis theta."""
    d = dirs @ rotation(lens.yaw_deg, lens.pitch_deg, lens.roll_deg)  # world -> lens (R^T applied to rows)
    theta = np.arccos(np.clip(d[..., 2], -1.0, 1.0))
    rxy = np.hypot(d[..., 0], d[..., 1])
    f = lens.radius * frame_h / math.radians(lens.fov_deg / 2)
    r = f * theta
    safe = np.where(rxy > 1e-12, rxy, 1.0)
    x = lens.center_x * frame_h + r * d[..., 0] / safe
    y = lens.center_y * frame_h - r * d[..., 1] / safe
    return x, y, theta


def fisheye_unproject(x: np.ndarray, y: np.ndarray, lens: Lens, frame_h: int) -> tuple[np.ndarray, np.ndarray]:
    """Lens pixel coordinates -> world directions (..., 3) and the angle from the axis."""
    f = lens.radius * frame_h / math.radians(lens.fov_deg / 2)
    dx = x - lens.center_x * frame_h
    dy = lens.center_y * frame_h - y
    r = np.hypot(dx, dy)
    theta = r / f
    s = np.sin(theta) / np.where(r > 1e-12, r, 1.0)
    d = np.stack([dx * s, dy * s, np.cos(theta)], axis=-1)
    return d @ rotation(lens.yaw_deg, lens.pitch_deg, lens.roll_deg).T, theta


# -- the stitcher ------------------------------------------------------------------------------------


@dataclass
class _BlendRect:
    rows: slice
    cols: slice
    map0: tuple[np.ndarray, np.ndarray]
    map1: tuple[np.ndarray, np.ndarray]
    w0: np.ndarray  # float32 weights, w0 + w1 = 1 (times the fall-off gain when compensating)
    w1: np.ndarray


class Stitcher:
    """Dual fisheye (in_w x in_h) -> equirect (out_w x out_h); maps are built once."""

    def __init__(self, profile: Profile, input_size: tuple[int, int], output_size: tuple[int, int], blend: bool = True, bands: int = 64):
        if profile.layout != "dual_fisheye":
            raise ValueError(f"profile {profile.name} is {profile.layout}: nothing to stitch")
        self.profile = profile
        self.input_size = input_size
        self.output_size = output_size
        self.blend = blend and profile.blend_deg > 0
        in_w, in_h = input_size
        out_w, out_h = output_size
        dirs = equirect_directions(out_w, out_h)
        # continuous coordinates (a pixel's center at +0.5) -> remap's pixel indices
        proj = [(x - 0.5, y - 0.5, th) for x, y, th in (fisheye_project(dirs, lens, in_h) for lens in profile.lenses)]
        half = [math.radians(lens.fov_deg / 2) for lens in profile.lenses]
        # margin inside each image circle: how far (radians) a pixel lies from the lens's edge
        margin = [h - p[2] for h, p in zip(half, proj)]
        nearest = margin[0] >= margin[1]
        mx = np.where(nearest, proj[0][0], proj[1][0]).astype(np.float32)
        my = np.where(nearest, proj[0][1], proj[1][1]).astype(np.float32)
        self._map = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        gains = [self._gain(lens, p[2], h) for lens, p, h in zip(profile.lenses, proj, half)]
        self._gain_full = None
        if profile.compensate_falloff:
            self._gain_full = np.where(nearest, gains[0], gains[1]).astype(np.float32)[..., None]
        self.rects: list[_BlendRect] = []
        if self.blend:
            # Feather across a band blend_deg wide centred where both lenses are equally far
            # inside their image circles; each lens only where it sees at all.
            width = math.radians(profile.blend_deg)
            w0 = np.clip(0.5 + (margin[0] - margin[1]) / width, 0.0, 1.0)
            w0 = np.where(margin[1] <= 0, 1.0, np.where(margin[0] <= 0, 0.0, w0))
            w1 = 1.0 - w0
            both = (w0 > 0) & (w1 > 0)
            if profile.compensate_falloff:
                w0, w1 = w0 * gains[0], w1 * gains[1]
            self.rects = self._cover(both, proj, w0, w1, bands)

    @staticmethod
    def _gain(lens: Lens, theta: np.ndarray, half: float) -> np.ndarray:
        # vignetting modelled as brightness falling with (theta / theta_max)^2 to edge_brightness at the edge
        k = 1.0 - lens.edge_brightness
        return 1.0 / np.maximum(1.0 - k * (np.minimum(theta, half) / half) ** 2, 0.1)

    @staticmethod
    def _cover(mask: np.ndarray, proj, w0, w1, bands: int) -> list[_BlendRect]:
        """Rectangles, by horizontal bands of rows, that hold every pixel of the shared band."""
        h, w = mask.shape
        rects = []
        edges = np.linspace(0, h, bands + 1).astype(int)
        for r0, r1 in zip(edges[:-1], edges[1:]):
            cols = np.flatnonzero(mask[r0:r1].any(axis=0))
            if not len(cols):
                continue
            # split into runs of columns (the band crosses a row twice: near yaw -90 and +90)
            breaks = np.flatnonzero(np.diff(cols) > 1)
            starts = np.concatenate([[cols[0]], cols[breaks + 1]])
            ends = np.concatenate([cols[breaks], [cols[-1]]]) + 1
            for c0, c1 in zip(starts, ends):
                rs, cs = slice(r0, r1), slice(int(c0), int(c1))
                m0 = cv2.convertMaps(proj[0][0][rs, cs].astype(np.float32), proj[0][1][rs, cs].astype(np.float32), cv2.CV_16SC2)
                m1 = cv2.convertMaps(proj[1][0][rs, cs].astype(np.float32), proj[1][1][rs, cs].astype(np.float32), cv2.CV_16SC2)
                rects.append(
                    _BlendRect(rs, cs, m0, m1, np.ascontiguousarray(w0[rs, cs], np.float32), np.ascontiguousarray(w1[rs, cs], np.float32))
                )
        return rects

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        if (frame.shape[1], frame.shape[0]) != self.input_size:
            raise ValueError(
                f"frame is {frame.shape[1]}x{frame.shape[0]}, the stitcher was built for {self.input_size[0]}x{self.input_size[1]}"
            )
        out = cv2.remap(frame, *self._map, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        if self._gain_full is not None:
            out = np.clip(out * self._gain_full, 0, 255).astype(np.uint8)
        for r in self.rects:
            a = cv2.remap(frame, *r.map0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            b = cv2.remap(frame, *r.map1, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            if self.profile.compensate_falloff:
                mixed = a * r.w0[..., None] + b * r.w1[..., None]
                out[r.rows, r.cols] = np.clip(mixed, 0, 255).astype(np.uint8)
            else:
                out[r.rows, r.cols] = cv2.blendLinear(a, b, r.w0, r.w1)
        return out


def render_dual_fisheye(equirect: np.ndarray, profile: Profile, size: tuple[int, int]) -> np.ndarray:
    """What the profile's camera would see of an equirect scene: a (size) dual-fisheye frame (for tests and calibration)."""
    w, h = size
    eh, ew = equirect.shape[:2]
    out = np.zeros((h, w, 3), np.uint8)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64) + 0.5
    for k, lens in enumerate(profile.lenses):
        d, theta = fisheye_unproject(xs, ys, lens, h)
        inside = theta <= math.radians(lens.fov_deg / 2)
        # each lens fills its own half of the frame (side by side)
        inside &= (xs >= k * w / len(profile.lenses)) & (xs < (k + 1) * w / len(profile.lenses))
        yaw = np.arctan2(d[..., 0], d[..., 2])
        pitch = np.arcsin(np.clip(d[..., 1], -1, 1))
        mx = ((yaw + np.pi) / (2 * np.pi) * ew - 0.5).astype(np.float32)
        my = ((np.pi / 2 - pitch) / np.pi * eh - 0.5).astype(np.float32)
        img = cv2.remap(equirect, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        out[inside] = img[inside]
    return out


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * math.log10(255.0**2 / mse)


class StitchedSource:
    """Wraps a frame source: dual-fisheye frames out of it come out equirectangular.

    The stitcher is built for the first frame's size and rebuilt if the size
    changes (a camera renegotiated). ``output_size`` None: 2H x H of the input.
    """

    def __init__(self, source: FrameSource, profile: Profile, output_size: tuple[int, int] | None = None, blend: bool = True):
        self.source = source
        self.profile = profile
        self.output_size = output_size
        self.blend = blend
        self.fps = source.fps
        self.path = source.path
        self._stitcher: Stitcher | None = None

    @property
    def skipped(self) -> int:
        return self.source.skipped

    def close(self) -> None:
        self.source.close()

    def stitch(self, image: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        if self._stitcher is None or self._stitcher.input_size != (w, h):
            out = self.output_size or (2 * h, h)
            self._stitcher = Stitcher(self.profile, (w, h), out, blend=self.blend)
        return self._stitcher(image)

    def __iter__(self):
        for f in self.source:
            yield Frame(f.index, f.timestamp, self.stitch(f.image))


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"size must be WxH (e.g. 1280x720), got {text!r}") from None
    if not (16 <= w <= 16384 and 16 <= h <= 16384):
        raise ConfigError(f"size {text} is out of range (16..16384)")
    return w, h
