"""Privacy sectors burnt into every picture: the mask of a panorama, filling it, pixelating people.

Pure functions and one cached mask maker (numpy and cv2 only; no service). Conventions are those of
``appliance.rotation``: a pixel at (yaw, pitch) looks along ``v = (cos p sin y, sin p, cos p cos y)``,
the camera's world orientation ``C`` is camera-to-world, so the world direction of ``v`` is ``w = C @ v``.

* A ``frame = "camera"`` sector is a fixed piece of the panorama (yaw and pitch as the picture shows them).
* A ``frame = "world"`` sector is a fixed piece of the world: as the camera turns it moves across the
  panorama. It is widened on every side by ``margin_deg`` plus the heading's uncertainty (how far ``C``
  may be off), as an angle on the sphere (so by more yaw near the poles, where meridians converge).
* When the heading's uncertainty is above ``max_uncertainty_deg`` and any world sector is configured,
  the whole picture is masked: where a world sector lies is then not known well enough to show anything.

Every mask is a superset of what it must cover. The angle from every world direction to the nearest
world sector is computed once (``WorldField``); a frame's mask looks it up for the world direction of
each cell of a coarse grid (cells a few pixels square) and thresholds it at the widening plus the cell's
half diagonal and the look-up's own error. A cached mask is reused only for an orientation within
``tolerance_deg`` (by which it was widened too), and every mask is widened by two pixels more, so that a
view interpolated from the masked panorama takes no unmasked pixel into a sector's pixels.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .. import geometry
from ..config import PrivacyConfig, PrivacySector
from ..rotation import rotation_angle_deg
from .sectors import in_sector, sector_span, wrap_deg

#: extra widening of every mask, in pixels: a bilinear view takes each of its pixels from 2 x 2 panorama pixels
EDGE_PX = 2.0
#: pixelated people: blocks per box height, and the smallest block (pixels)
BLOCKS_PER_HEIGHT = 8
MIN_BLOCK_PX = 4
#: a person's box is pixelated this fraction of its size beyond each side (a predicted box may lag the person)
BOX_PAD = 0.1

Box = Sequence[float]


def uncertainty_of(ego: object) -> float:
    """How far a frame's world orientation may be off (degrees, ``EgoMotion.uncertainty_deg``); 0 where not said."""
    return float(getattr(ego, "uncertainty_deg", 0.0))


def is_unsure(cfg: PrivacyConfig, uncertainty_deg: float) -> bool:
    """Whether the whole picture must be masked: a world sector exists and the heading is too unsure (or NaN)."""
    if not any(s.frame == "world" for s in cfg.sectors):
        return False
    return not (float(uncertainty_deg) <= cfg.max_uncertainty_deg)  # NaN is unsure too


def world_margin_deg(cfg: PrivacyConfig, uncertainty_deg: float) -> float:
    """How far world sectors are widened on every side: ``margin_deg`` plus the heading's uncertainty."""
    return cfg.margin_deg + max(0.0, float(uncertainty_deg))


# -- the sector tests ---------------------------------------------------------------------------------------------
def in_world_sector(w: np.ndarray, sector: PrivacySector, margin_deg: float) -> np.ndarray:
    """Whether each direction ``w`` (..., 3) (unit vectors) lies within ``margin_deg`` of the sector (``near_sector``)."""
    return near_sector(w, sector.yaw_deg, sector.pitch_deg, margin_deg)


def near_sector(w: np.ndarray, yaw_range: tuple[float, float], pitch_range: tuple[float, float], margin_deg: float) -> np.ndarray:
    """Whether each direction ``w`` (..., 3) (unit vectors) lies within ``margin_deg`` (an angle on the sphere) of the
    sector ``yaw_range`` (clockwise) x ``pitch_range``."""
    return sector_distance_deg(w, yaw_range, pitch_range) <= margin_deg


def sector_distance_deg(w: np.ndarray, yaw_range: tuple[float, float], pitch_range: tuple[float, float]) -> np.ndarray:
    """The angle (degrees) from each direction ``w`` (..., 3) (unit vectors) to the nearest direction of the sector.

    In the sector's lune (its yaw range) that is how far the pitch is outside the pitch range. Outside the
    lune the nearest direction lies on one of the two side edges (arcs of meridians): on the edge itself where
    the direction's foot on the edge's plane falls on the arc (the sine of the distance to that plane is
    ``|w . r|``), else at one of the four corners (a pole, where the sector reaches one).
    """
    w = np.asarray(w)
    w = w if w.dtype in (np.float32, np.float64) else w.astype(np.float64)  # float32 stays: the field's grid
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    p0, p1 = math.radians(pitch_range[0]), math.radians(pitch_range[1])
    pitch = np.arcsin(np.clip(wy, -1.0, 1.0))
    in_lune = np.maximum(np.maximum(p0 - pitch, pitch - p1), 0.0)
    span = sector_span(*yaw_range)
    if span >= 360.0:
        return np.degrees(in_lune)
    a, b = math.radians(yaw_range[0]), math.radians(yaw_range[1])
    # w . r_e = cos(p) sin(yaw - e): positive clockwise of the edge e; w . t_e = cos(p) cos(yaw - e)
    ra = wx * math.cos(a) - wz * math.sin(a)
    rb = wx * math.cos(b) - wz * math.sin(b)
    lune = (ra >= 0) & (rb <= 0) if span <= 180.0 else ~((rb > 0) & (ra < 0))
    # the nearest of the candidates is the one of largest cosine: one arccos at the end
    cos_out = np.full(wy.shape, -1.0, w.dtype)
    for e, r in ((a, ra), (b, rb)):
        t = wx * math.sin(e) + wz * math.cos(e)
        # the foot (t, wy) on the edge's plane at a pitch within [p0, p1]: sin(foot - p0) >= 0 >= sin(foot - p1)
        foot = (t >= 0) & (wy * math.cos(p0) - t * math.sin(p0) >= 0) & (t * math.sin(p1) - wy * math.cos(p1) >= 0)
        cos_out = np.where(foot, np.maximum(cos_out, np.sqrt(np.maximum(1.0 - r * r, 0.0))), cos_out)
        for p in (p0, p1):
            cos_out = np.maximum(cos_out, wx * (math.cos(p) * math.sin(e)) + wy * math.sin(p) + wz * (math.cos(p) * math.cos(e)))
    return np.degrees(np.where(lune, in_lune, np.arccos(np.clip(cos_out, -1.0, 1.0))))


def _camera_columns(sector: PrivacySector, width: int, edge_px: float) -> np.ndarray:
    """(W,) the columns whose centre's yaw lies in a camera sector widened by ``edge_px`` pixels."""
    yaw, _ = geometry.pixel_to_angles(np.arange(width) + 0.5, 0.0, width, 1)
    return in_sector(yaw, 0.0, sector.yaw_deg, None, margin=edge_px * 360.0 / width)


def _camera_rows(sector: PrivacySector, height: int, edge_px: float) -> np.ndarray:
    _, pitch = geometry.pixel_to_angles(0.0, np.arange(height) + 0.5, 1, height)
    step = edge_px * 180.0 / height
    return (pitch >= sector.pitch_deg[0] - step) & (pitch <= sector.pitch_deg[1] + step)


def camera_mask(sectors: Iterable[PrivacySector], width: int, height: int, edge_px: float | None = None) -> np.ndarray:
    """(H, W) bool: the camera-frame sectors widened by ``edge_px`` (default ``EDGE_PX``) pixels, at full resolution
    (a sector is a band of rows times a set of columns)."""
    edge_px = EDGE_PX if edge_px is None else edge_px
    out = np.zeros((height, width), bool)
    for s in sectors:
        if s.frame == "camera":
            out |= _camera_rows(s, height, edge_px)[:, None] & _camera_columns(s, width, edge_px)[None, :]
    return out


@dataclass(frozen=True)
class _Grid:
    """Cells of ``k`` x ``k`` pixels over a (width x height) panorama: each cell's centre as row and column terms."""

    width: int
    height: int
    k: int
    cos_p: np.ndarray  # (gh, 1)
    sin_p: np.ndarray  # (gh, 1)
    sin_y: np.ndarray  # (1, gw)
    cos_y: np.ndarray  # (1, gw)
    half_diagonal_deg: float

    @classmethod
    def make(cls, width: int, height: int, grid_deg: float) -> _Grid:
        k = max(1, int(round(grid_deg / (360.0 / width))))

        def centres(n: int) -> np.ndarray:  # the centre of each block, the last one possibly partial
            start = np.arange(0, n, k, dtype=np.float64)
            return (start + np.minimum(start + k, n)) / 2.0

        yaw, _ = geometry.pixel_to_angles(centres(width), 0.0, width, 1)
        _, pitch = geometry.pixel_to_angles(0.0, centres(height), 1, height)
        y, p = np.radians(yaw), np.radians(pitch)
        f = np.float32
        return cls(
            width,
            height,
            k,
            np.cos(p).astype(f)[:, None],
            np.sin(p).astype(f)[:, None],
            np.sin(y).astype(f)[None, :],
            np.cos(y).astype(f)[None, :],
            # a pixel centre is at most k/2 pixels from its cell's centre along each axis
            k / 2.0 * math.hypot(360.0 / width, 180.0 / height),
        )

    def world(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gh, gw) float32 x, y, z of the cell centres' world directions: ``C @ v``, from row and column terms."""
        C = np.asarray(C, dtype=np.float32)
        x, y, z = (self.cos_p * (C[i, 0] * self.sin_y + C[i, 2] * self.cos_y) + C[i, 1] * self.sin_p for i in range(3))
        return x, y, z

    def upsample(self, cells: np.ndarray) -> np.ndarray:
        """(gh, gw) bool -> (H, W) bool, each cell repeated over its k x k pixels."""
        if self.k == 1:
            return cells
        # columns first: the second repeat copies whole rows (some 3x faster than cv2.resize's nearest)
        return cells.repeat(self.k, axis=1)[:, : self.width].repeat(self.k, axis=0)[: self.height]


class WorldField:
    """The angle from every direction of the world to the nearest world sector, on an equirect grid of ``step_deg``.

    Made once per configuration; a frame's mask is then a look-up of each cell's world direction and a
    threshold at the frame's widening, whatever the widening and however many sectors. A look-up is off by
    at most ``slack_deg`` (half a grid cell's diagonal, and the fast angles' error), added to the threshold."""

    def __init__(self, sectors: Iterable[PrivacySector], step_deg: float = 0.25):
        self.width, self.height = int(round(360.0 / step_deg)), int(round(180.0 / step_deg))
        xs, ys = np.arange(self.width) + 0.5, np.arange(self.height) + 0.5
        yaw, pitch = geometry.pixel_to_angles(xs[None, :], ys[:, None], self.width, self.height)
        y, p = np.radians(yaw), np.radians(pitch)
        w = np.stack(np.broadcast_arrays(np.cos(p) * np.sin(y), np.sin(p), np.cos(p) * np.cos(y)), axis=-1).astype(np.float32)
        field = np.full((self.height, self.width), 180.0, np.float32)
        for s in sectors:
            if s.frame == "world":
                field = np.minimum(field, sector_distance_deg(w, s.yaw_deg, s.pitch_deg))
        self.field = field.astype(np.float32)
        self.slack_deg = step_deg / 2.0 * math.sqrt(2.0) + 0.02

    def lookup(self, wx: np.ndarray, wy: np.ndarray, wz: np.ndarray) -> np.ndarray:
        """Unit directions as (h, w) float32 x, y, z -> the distance (degrees) at the nearest grid point, (h, w)."""
        # yaw + pi is the angle of (-wz, -wx), in [0, 2 pi); the colatitude (pi/2 - pitch) that of (wy, horizontal)
        mx = cv2.phase(-wz, -wx) * np.float32(self.width / (2.0 * math.pi)) - np.float32(0.5)
        my = cv2.phase(wy, cv2.magnitude(wx, wz)) * np.float32(self.height / math.pi) - np.float32(0.5)
        np.clip(my, 0.0, self.height - 1.0, out=my)
        return cv2.remap(self.field, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_WRAP)


# -- filling and pixelating ---------------------------------------------------------------------------------------
def fill(image: np.ndarray, mask: np.ndarray, color: Sequence[int]) -> None:
    """Paint ``color`` where ``mask`` (H, W) is set, in place."""
    if mask.all():
        image[...] = solid(image.shape, image.dtype, color)
    elif mask.any():
        cv2.copyTo(solid(image.shape, image.dtype, color), mask.view(np.uint8), image)


_SOLIDS: OrderedDict[tuple, np.ndarray] = OrderedDict()
_SOLIDS_LOCK = threading.Lock()


def solid(shape: tuple[int, ...], dtype: np.dtype, color: Sequence[int]) -> np.ndarray:
    """A read-only picture of one ``color`` (BGR; its first value for a grey picture), the last few kept: making
    one costs more than filling with it."""
    key = (tuple(shape), np.dtype(dtype).str, tuple(int(c) for c in color))
    with _SOLIDS_LOCK:
        found = _SOLIDS.get(key)
    if found is None:
        channels = shape[2] if len(shape) == 3 else 1
        px = np.array([int(c) for c in color][:channels] + [0] * max(0, channels - len(color)), dtype=dtype)
        found = np.tile(px, (shape[0], shape[1], 1)).reshape(shape)
        found.setflags(write=False)
        with _SOLIDS_LOCK:
            _SOLIDS[key] = found
            while len(_SOLIDS) > 8:
                _SOLIDS.popitem(last=False)
    return found


def pixelate_boxes(image: np.ndarray, boxes: Iterable[Box], pad: float = BOX_PAD) -> None:
    """Pixelate each box (x, y, w, h in panorama pixels; x + w > W runs across the seam), in place.

    Each box is grown by ``pad`` of its size on each side and cut into blocks of about a
    ``BLOCKS_PER_HEIGHT``-th of its height (at least ``MIN_BLOCK_PX``); each block becomes its mean colour.
    """
    H, W = image.shape[:2]
    for box in boxes:
        x, y, bw, bh = (float(v) for v in box)
        if not (bw > 0 and bh > 0):
            continue
        x, y, bw, bh = x - pad * bw, y - pad * bh, bw * (1 + 2 * pad), bh * (1 + 2 * pad)
        block = max(MIN_BLOCK_PX, int(round(bh / BLOCKS_PER_HEIGHT)))
        for px, py, pw, ph in geometry.split_at_seam((x, y, min(bw, W), bh), W):
            x0, x1 = int(math.floor(px)), min(W, int(math.ceil(px + pw)))
            y0, y1 = max(0, int(math.floor(py))), min(H, int(math.ceil(py + ph)))
            if x1 <= x0 or y1 <= y0:
                continue
            roi = image[y0:y1, x0:x1]
            small = cv2.resize(roi, (max(1, -(-(x1 - x0) // block)), max(1, -(-(y1 - y0) // block))), interpolation=cv2.INTER_AREA)
            roi[...] = cv2.resize(small, (x1 - x0, y1 - y0), interpolation=cv2.INTER_NEAREST)


# -- the cached mask maker ------------------------------------------------------------------------------------------
@dataclass
class _Cached:
    C: np.ndarray
    size: tuple[int, int]
    uncertainty: float
    mask: np.ndarray


class PrivacyMask:
    """The configured sectors as masks of panoramas, cached; what a picture must hide, and what tracking ignores.

    ``mask`` gives the (H, W) mask of a panorama for an orientation ``C`` and the heading's uncertainty; the
    camera sectors' part is made once per size, the world sectors' on a grid of about ``grid_deg`` cells from
    a ``WorldField`` of ``field_deg`` (made once, when first needed), kept for the last ``cache_size`` orientations and
    reused for one within ``tolerance_deg`` (the mask is widened by that much, so a reused one still covers).
    The uncertainty is rounded up to ``uncertainty_step_deg``.
    When the heading is too unsure (``is_unsure``) the mask is the whole picture. One object may serve
    several threads (the API's render pool): the cache is read and changed under a lock.
    """

    def __init__(
        self,
        cfg: PrivacyConfig,
        grid_deg: float = 1.0,
        field_deg: float = 0.25,
        tolerance_deg: float = 0.25,
        uncertainty_step_deg: float = 0.5,
        cache_size: int = 4,
    ):
        self.cfg = cfg
        self.grid_deg, self.field_deg = grid_deg, field_deg
        self.tolerance_deg, self.uncertainty_step_deg = tolerance_deg, uncertainty_step_deg
        self.cache_size = max(1, cache_size)
        self.has_world = any(s.frame == "world" for s in cfg.sectors)
        self.has_camera = any(s.frame == "camera" for s in cfg.sectors)
        self.builds = 0  # world masks computed (for tests and benchmarks)
        self._lock = threading.Lock()
        self._cache: OrderedDict[int, _Cached] = OrderedDict()
        self._next = 0
        self._grids: dict[tuple[int, int], _Grid] = {}
        self._camera: dict[tuple[int, int], np.ndarray] = {}
        self._field: WorldField | None = None
        self._field_lock = threading.Lock()  # made once, by the first thread that needs it

    @property
    def active(self) -> bool:
        """Whether pictures change at all: a sector is configured or people are pixelated."""
        return bool(self.cfg.sectors) or self.cfg.blur_people

    def unsure(self, uncertainty_deg: float) -> bool:
        return is_unsure(self.cfg, uncertainty_deg)

    def _rounded(self, uncertainty_deg: float) -> float:
        step = self.uncertainty_step_deg
        u = max(0.0, float(uncertainty_deg))
        return math.ceil(u / step - 1e-9) * step if step > 0 else u

    def mask(self, width: int, height: int, orientation: np.ndarray, uncertainty_deg: float = 0.0) -> np.ndarray | None:
        """(H, W) bool, read-only: the pixels to fill; None when no sector is configured. The whole picture when unsure."""
        if not self.cfg.sectors:
            return None
        size = (int(width), int(height))
        if self.unsure(uncertainty_deg):
            return np.ones((size[1], size[0]), bool)
        cam = self._camera_part(size)
        if not self.has_world:
            return cam
        u = self._rounded(uncertainty_deg)
        C = np.asarray(orientation, dtype=np.float64)
        with self._lock:
            for key, e in reversed(self._cache.items()):
                if e.size == size and e.uncertainty == u and rotation_angle_deg(e.C.T @ C) <= self.tolerance_deg:
                    self._cache.move_to_end(key)
                    return e.mask
            grid = self._grids.get(size)
        if grid is None:
            grid = _Grid.make(size[0], size[1], self.grid_deg)
        field = self._world_field()
        edge = EDGE_PX * max(360.0 / size[0], 180.0 / size[1])
        margin = world_margin_deg(self.cfg, u) + grid.half_diagonal_deg + self.tolerance_deg + edge + field.slack_deg
        out = grid.upsample(field.lookup(*grid.world(C)) <= margin)  # outside the lock
        if self.has_camera:
            out = out | cam
        out.setflags(write=False)
        with self._lock:
            self._grids[size] = grid
            self.builds += 1
            self._cache[self._next] = _Cached(C.copy(), size, u, out)
            self._next += 1
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return out

    def _world_field(self) -> WorldField:
        with self._field_lock:
            if self._field is None:
                self._field = WorldField(self.cfg.sectors, self.field_deg)
            return self._field

    def _camera_part(self, size: tuple[int, int]) -> np.ndarray:
        with self._lock:
            cam = self._camera.get(size)
        if cam is None:
            cam = camera_mask(self.cfg.sectors, size[0], size[1])
            cam.setflags(write=False)
            with self._lock:
                self._camera[size] = cam
        return cam

    def fill(self, image: np.ndarray, orientation: np.ndarray, uncertainty_deg: float = 0.0) -> None:
        """Fill the sectors of ``image`` with ``color``, in place (again after drawing on a masked picture)."""
        m = self.mask(image.shape[1], image.shape[0], orientation, uncertainty_deg)
        if m is not None:
            fill(image, m, self.cfg.color)

    def apply(
        self, image: np.ndarray, orientation: np.ndarray, uncertainty_deg: float = 0.0, boxes: Iterable[Box] = (), copy: bool = False
    ) -> np.ndarray:
        """The picture as it may leave the appliance: people's ``boxes`` pixelated (``blur_people``), then the
        sectors filled. A new array; ``image`` itself when nothing is configured, unless ``copy`` (to draw on)."""
        if not self.active:
            return image.copy() if copy else image
        m = self.mask(image.shape[1], image.shape[0], orientation, uncertainty_deg)
        if m is not None and m.all():
            return solid(image.shape, image.dtype, self.cfg.color).copy()
        out = image.copy()
        if self.cfg.blur_people:
            pixelate_boxes(out, boxes)
        if m is not None:
            fill(out, m, self.cfg.color)
        return out

    def ignored(self, yaw_deg, pitch_deg, orientation: np.ndarray, uncertainty_deg: float = 0.0) -> np.ndarray:
        """Whether each direction (yaw, pitch in degrees, in the current camera frame; arrays broadcast) lies in a
        sector with ``ignore = true``: world ones widened by ``margin_deg`` plus ``uncertainty_deg``, camera ones
        as configured. Never everything: an unsure heading masks pictures but does not stop tracking."""
        yaw, pitch = np.broadcast_arrays(np.asarray(yaw_deg, dtype=np.float64), np.asarray(pitch_deg, dtype=np.float64))
        out = np.zeros(yaw.shape, bool)
        chosen = [s for s in self.cfg.sectors if s.ignore]
        if not chosen:
            return out
        y, p = np.radians(yaw), np.radians(pitch)
        v = np.stack([np.cos(p) * np.sin(y), np.sin(p), np.cos(p) * np.cos(y)], axis=-1)
        w = v @ np.asarray(orientation, dtype=np.float64).T
        margin = world_margin_deg(self.cfg, uncertainty_deg)
        for s in chosen:
            out |= in_world_sector(w, s, margin) if s.frame == "world" else in_sector(yaw, pitch, s.yaw_deg, s.pitch_deg)
        return out

    def sectors_now(self, orientation: np.ndarray, uncertainty_deg: float = 0.0) -> list[dict]:
        """The masked sectors in the current camera frame, for the dashboard and the WebSocket message.

        Each: ``frame`` ("world" or "camera"), ``yaw_deg`` [from, to] clockwise in [-180, 180] ([-180, 180]: all
        round), ``pitch_deg`` [low, high], ``margin_deg`` (how far a world sector is widened: included in its
        bounds), ``ignore`` and ``whole`` (false). A world sector's bounds are those of the widened sector turned
        into the camera frame (a box in yaw and pitch around it when the camera is tilted). When the heading is too
        unsure, one entry with ``whole`` true (the whole picture is masked) and the ``reason``.
        """
        if self.unsure(uncertainty_deg):
            reason = f"heading uncertainty {float(uncertainty_deg):.1f} deg above max_uncertainty_deg {self.cfg.max_uncertainty_deg:g}"
            return [
                {
                    "frame": "world",
                    "yaw_deg": [-180.0, 180.0],
                    "pitch_deg": [-90.0, 90.0],
                    "margin_deg": None,
                    "ignore": False,
                    "whole": True,
                    "reason": reason,
                }
            ]
        C = np.asarray(orientation, dtype=np.float64)
        margin = world_margin_deg(self.cfg, uncertainty_deg)
        out = []
        for s in self.cfg.sectors:
            if s.frame == "camera":
                yaw, pitch, m = [float(s.yaw_deg[0]), float(s.yaw_deg[1])], [float(s.pitch_deg[0]), float(s.pitch_deg[1])], 0.0
                if sector_span(*s.yaw_deg) < 360.0:
                    yaw = [float(wrap_deg(v)) for v in yaw]
                else:
                    yaw = [-180.0, 180.0]
            else:
                yaw, pitch = _camera_bounds(s, C, margin)
                m = margin
            out.append(
                {
                    "frame": s.frame,
                    "yaw_deg": [round(v, 1) for v in yaw],
                    "pitch_deg": [round(v, 1) for v in pitch],
                    "margin_deg": round(m, 2),
                    "ignore": s.ignore,
                    "whole": False,
                }
            )
        return out


# -- a world sector's bounds in the camera frame --------------------------------------------------------------------
def _camera_bounds(s: PrivacySector, C: np.ndarray, margin_deg: float) -> tuple[list[float], list[float]]:
    """Yaw [from, to] and pitch [low, high] (degrees, camera frame) around the world sector widened by ``margin_deg``.

    The widened sector lies in a yaw-pitch box of the world; its outline is turned into the camera frame. A
    camera pole inside it makes the yaw all round and the pitch reach that pole; otherwise the outline bounds it
    (yaw and pitch take their extremes on the outline of a region free of a pole)."""
    if margin_deg >= 90.0:
        return [-180.0, 180.0], [-90.0, 90.0]
    lo, hi = max(-90.0, s.pitch_deg[0] - margin_deg), min(90.0, s.pitch_deg[1] + margin_deg)
    polar = max(abs(lo), abs(hi))
    sin_m = math.sin(math.radians(margin_deg))
    span = sector_span(*s.yaw_deg)
    all_round = span >= 360.0 or math.cos(math.radians(polar)) <= sin_m
    if not all_round:
        dyaw = math.degrees(math.asin(sin_m / math.cos(math.radians(polar))))
        all_round = span + 2 * dyaw >= 360.0
    if all_round:
        y0, ys = -180.0, 360.0
    else:
        y0, ys = s.yaw_deg[0] - dyaw, span + 2 * dyaw
    yaws = y0 + np.linspace(0.0, ys, max(2, int(ys) + 1))
    pitches = np.linspace(lo, hi, max(2, int(hi - lo) + 1))
    outline = [np.stack(np.broadcast_arrays(yaws, p), -1) for p in (lo, hi)]
    if not all_round:
        outline += [np.stack(np.broadcast_arrays(yw, pitches), -1) for yw in (y0, y0 + ys)]
    yp = np.radians(np.concatenate(outline))
    w = np.stack([np.cos(yp[:, 1]) * np.sin(yp[:, 0]), np.sin(yp[:, 1]), np.cos(yp[:, 1]) * np.cos(yp[:, 0])], -1)
    v = w @ C  # C.T @ w for each row
    cam_yaw = np.degrees(np.arctan2(v[:, 0], v[:, 2]))
    cam_pitch = np.degrees(np.arcsin(np.clip(v[:, 1], -1.0, 1.0)))
    pitch = [float(cam_pitch.min()), float(cam_pitch.max())]
    up, down = C @ np.array([0.0, 1.0, 0.0]), C @ np.array([0.0, -1.0, 0.0])
    poles = near_sector(np.stack([up, down]), (y0, y0 + ys), (lo, hi), 0.0)
    if poles[0]:
        pitch[1] = 90.0
    if poles[1]:
        pitch[0] = -90.0
    if poles.any():
        return [-180.0, 180.0], pitch
    return _covering_arc(cam_yaw), pitch


def _covering_arc(yaw_deg: np.ndarray) -> list[float]:
    """The shortest clockwise [from, to] that covers every yaw: the complement of the largest gap between them."""
    y = np.sort(np.mod(yaw_deg + 180.0, 360.0) - 180.0)
    gaps = np.diff(np.concatenate([y, [y[0] + 360.0]]))
    i = int(np.argmax(gaps))
    if gaps[i] < 2.0:  # no real gap: all round
        return [-180.0, 180.0]
    start, end = y[(i + 1) % len(y)], y[i]
    return [float(start), float(end)]
