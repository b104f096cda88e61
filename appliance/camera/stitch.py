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

import logging
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from ..errors import ConfigError
from ..rotation import ypr_to_matrix
from .checks import FrameProblem, check_frame
from .frames import Frame, FrameSource
from .lens import falloff, project, seam_axes, unproject
from .profiles import Lens, Profile
from .seam import side_gain

log = logging.getLogger(__name__)

# -- geometry (pure; the lens model is camera.lens) ---------------------------------------------------


def rotation(yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """Lens-to-world rotation: turned by yaw about y (up), then tilted by pitch about x, rolled about z."""
    return ypr_to_matrix(yaw_deg, pitch_deg, roll_deg)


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
    return project(dirs, lens, frame_h)


def fisheye_unproject(x: np.ndarray, y: np.ndarray, lens: Lens, frame_h: int) -> tuple[np.ndarray, np.ndarray]:
    """Lens pixel coordinates -> world directions (..., 3) and the angle from the axis."""
    return unproject(x, y, lens, frame_h)


# -- the stitcher ------------------------------------------------------------------------------------


@dataclass
class _BlendRect:
    rows: slice
    cols: slice
    map0: tuple[np.ndarray, np.ndarray]
    map1: tuple[np.ndarray, np.ndarray]
    w0: np.ndarray  # float32 (h, w[, 3]) weights, w0 + w1 = 1 (times each lens's gain when there are gains)
    w1: np.ndarray


class Stitcher:
    """Dual fisheye (in_w x in_h) -> equirect (out_w x out_h); maps are built once.

    Every output pixel is taken from the lens that sees it best (furthest inside its field of view),
    and across each seam the two lenses are feathered over a band ``blend_deg`` wide. ``seam_offsets_deg``
    (east, west; + toward lens 1) moves each seam within the overlap (``seam.place_seams``: away from people);
    ``set_seam_offsets`` changes them without rebuilding the lens maps. ``lens_only`` k: lens k's
    projection alone, black where it does not see (for checking a calibration). Each lens's exposure gain
    (``gain_bgr``) and, with ``compensate_falloff``, its radial fall-off are applied.
    """

    def __init__(
        self,
        profile: Profile,
        input_size: tuple[int, int],
        output_size: tuple[int, int],
        blend: bool = True,
        bands: int = 64,
        seam_offsets_deg: tuple[float, float] = (0.0, 0.0),
        lens_only: int | None = None,
    ):
        if profile.layout == "equirect":
            raise ValueError(f"profile {profile.name} is {profile.layout}: nothing to stitch")
        if lens_only is not None and not 0 <= lens_only < len(profile.lenses):
            raise ConfigError(f"lens {lens_only}: profile {profile.name} has lenses 0 to {len(profile.lenses) - 1}")
        if len(profile.lenses) == 1:
            lens_only = 0  # one lens: its projection, black where it does not see
        self.profile = profile
        self.input_size = input_size
        self.output_size = output_size
        self.blend = blend and profile.blend_deg > 0
        self.bands = bands
        self.lens_only = lens_only
        in_w, in_h = input_size
        out_w, out_h = output_size
        dirs = equirect_directions(out_w, out_h)
        self._proj = []
        margins = []
        half_w = in_w / len(profile.lenses)  # each lens sees its own part of the frame only
        for k, lens in enumerate(profile.lenses):
            x, y, th = project(dirs, lens, in_h)
            m = math.radians(lens.fov_deg / 2) - th  # how far (radians) inside the lens's field of view
            # a lens sees only its own half of the frame: beyond it is the other lens's picture
            m = np.where((x >= k * half_w) & (x < (k + 1) * half_w), m, -1.0)
            # continuous coordinates (a pixel's center at +0.5) -> remap's pixel indices
            self._proj.append(((x - 0.5).astype(np.float32), (y - 0.5).astype(np.float32)))
            margins.append(m)
        self._margins = margins
        # +1 at the east seam, -1 at the west (one lens: no seam, and its side gains are 1)
        self._east = dirs @ seam_axes(profile.lenses)[0] if len(profile.lenses) == 2 else dirs[..., 0]
        thetas = [math.radians(lens.fov_deg / 2) - m for lens, m in zip(profile.lenses, margins)]
        self._gains = self._lens_gains(profile, thetas, self._east)
        self.seam_offsets_deg = (0.0, 0.0)
        self.rects: list[_BlendRect] = []
        self._build(seam_offsets_deg)

    @staticmethod
    def _lens_gains(profile: Profile, thetas: list[np.ndarray], east: np.ndarray) -> list[np.ndarray] | None:
        """Per lens (H, W, 3) float32 gain (exposure, per seam side, times fall-off), or None when every gain is 1."""
        exposure = [np.asarray(lens.gain_bgr, np.float32) for lens in profile.lenses]
        sides = [lens.seam_gains for lens in profile.lenses]
        if not profile.compensate_falloff and all(np.allclose(g, 1.0) for g in exposure) and all(np.allclose(s, 1.0) for s in sides):
            return None
        gains = []
        for lens, th, g in zip(profile.lenses, thetas, exposure):
            # undoes the lens's vignetting (lens.falloff)
            radial_gain = 1.0 / np.maximum(falloff(th, lens), 0.1) if profile.compensate_falloff else np.ones(th.shape)
            radial_gain = radial_gain * side_gain(east, lens.seam_gains)
            gains.append((radial_gain.astype(np.float32)[..., None] * g[None, None, :]).astype(np.float32))
        return gains

    def set_seam_offsets(self, offsets_deg: tuple[float, float]) -> None:
        """Move the seams (degrees, east and west, + toward lens 1); the lens maps stay."""
        if tuple(offsets_deg) != self.seam_offsets_deg:
            self._build(offsets_deg)

    def _build(self, offsets_deg: tuple[float, float]) -> None:
        self.seam_offsets_deg = (float(offsets_deg[0]), float(offsets_deg[1]))
        if self.lens_only is not None:
            k = self.lens_only
            sees = self._margins[k] > 0
            mx = np.where(sees, self._proj[k][0], -10.0).astype(np.float32)  # off the frame: black
            my = np.where(sees, self._proj[k][1], -10.0).astype(np.float32)
            self._map = cv2.convertMaps(mx, my, cv2.CV_16SC2)
            self._gain_full = None if self._gains is None else self._gains[k]
            self.rects = []
            return
        m0, m1 = self._margins
        east, west = (math.radians(v) for v in self.seam_offsets_deg)
        # the offset at a direction: east's on the east side, west's on the west, mixed over the poles
        offset = (east + west) / 2 + (east - west) / 2 * np.clip(self._east / 0.35, -1.0, 1.0)
        # lens 0's share: 1/2 on the seam, where (m0 - m1) / 2 + offset = 0 (both equally far inside, moved)
        width = math.radians(self.profile.blend_deg) if self.blend else 1e-6
        w0 = np.clip(0.5 + ((m0 - m1) / 2 + offset) / width, 0.0, 1.0)
        w0 = np.where(m1 <= 0, 1.0, np.where(m0 <= 0, 0.0, w0))
        first = w0 >= 0.5
        mx = np.where(first, self._proj[0][0], self._proj[1][0])
        my = np.where(first, self._proj[0][1], self._proj[1][1])
        self._map = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        self._gain_full = None if self._gains is None else np.where(first[..., None], self._gains[0], self._gains[1])
        w1 = 1.0 - w0
        both = (w0 > 0) & (w1 > 0)
        if self._gains is not None:
            w0 = w0[..., None] * self._gains[0]
            w1 = w1[..., None] * self._gains[1]
        self.rects = self._cover(both, self._proj, w0, w1, self.bands)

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
                m0 = cv2.convertMaps(proj[0][0][rs, cs], proj[0][1][rs, cs], cv2.CV_16SC2)
                m1 = cv2.convertMaps(proj[1][0][rs, cs], proj[1][1][rs, cs], cv2.CV_16SC2)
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
            if r.w0.ndim == 3:
                out[r.rows, r.cols] = np.clip(a * r.w0 + b * r.w1, 0, 255).astype(np.uint8)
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


@runtime_checkable
class SeamSteerable(Protocol):
    """A stitched source whose seams the service may move and whose raw frames it may check."""

    profile: Profile
    last_raw: np.ndarray | None

    @property
    def seam_offsets_deg(self) -> tuple[float, float]: ...

    def set_seam_offsets(self, offsets_deg: tuple[float, float]) -> None: ...

    def set_profile(self, profile: Profile) -> None: ...


class StitchedSource:
    """Wraps a frame source: dual-fisheye frames out of it come out equirectangular.

    The stitcher is built for the first frame's size and rebuilt if the size
    changes (a camera renegotiated). ``output_size`` None: 2H x H of the input.
    Every frame is checked first (``checks.check_frame``): a frame of the wrong
    aspect is an error (the wrong profile); a blank or truncated one is skipped,
    counted in ``skipped`` and logged.
    """

    def __init__(self, source: FrameSource, profile: Profile, output_size: tuple[int, int] | None = None, blend: bool = True):
        self.source = source
        self.profile = profile
        self.output_size = output_size
        self.blend = blend
        self.fps = source.fps
        self.path = source.path
        self.refused = 0
        self._stitcher: Stitcher | None = None
        self._seams = (0.0, 0.0)
        self._new_profile: Profile | None = None
        self.last_raw: np.ndarray | None = None

    @property
    def skipped(self) -> int:
        return self.source.skipped + self.refused

    def close(self) -> None:
        self.source.close()

    def set_seam_offsets(self, offsets_deg: tuple[float, float]) -> None:
        """Where the seams go from the next frame on (``seam.place_seams``); safe from another thread:
        the capture thread applies it before its next stitch."""
        self._seams = (float(offsets_deg[0]), float(offsets_deg[1]))

    def set_profile(self, profile: Profile) -> None:
        """Stitch with ``profile`` from the next frame on (a recalibration); safe from another thread, as set_seam_offsets."""
        if profile.layout != self.profile.layout or abs(profile.aspect - self.profile.aspect) > 1e-3:
            raise ConfigError(f"profile {profile.name} does not describe this camera's frames (layout or aspect)")
        self._new_profile = profile

    @property
    def seam_offsets_deg(self) -> tuple[float, float]:
        return self._seams

    def stitch(self, image: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        if self._new_profile is not None:
            self.profile, self._new_profile, self._stitcher = self._new_profile, None, None
        if self._stitcher is None or self._stitcher.input_size != (w, h):
            out = self.output_size or (2 * h, h)
            self._stitcher = Stitcher(self.profile, (w, h), out, blend=self.blend, seam_offsets_deg=self._seams)
        elif self._stitcher.seam_offsets_deg != self._seams:
            self._stitcher.set_seam_offsets(self._seams)
        self.last_raw = image  # the dual-fisheye frame, for the seam monitor (a new array per frame: no copy)
        return self._stitcher(image)

    def __iter__(self):
        for f in self.source:
            try:
                check_frame(f.image, self.profile)
            except FrameProblem as exc:
                if exc.kind == "aspect":
                    raise
                self.refused += 1
                if self.refused == 1 or self.refused % 100 == 0:  # a lens cap would otherwise log every frame
                    log.warning("frame %d skipped (%d so far): %s", f.index, self.refused, exc)
                continue
            yield Frame(f.index, f.timestamp, self.stitch(f.image))


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"size must be WxH (e.g. 1280x720), got {text!r}") from None
    if not (16 <= w <= 16384 and 16 <= h <= 16384):
        raise ConfigError(f"size {text} is out of range (16..16384)")
    return w, h
