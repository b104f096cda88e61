"""Virtual cameras: perspective (gnomonic) views of the sphere rendered from an equirect panorama.

Pure functions map between a view's pixels, directions and panorama pixels; ``ViewRenderer`` renders a view
with one cached fixed-point ``cv2.remap``; ``FollowView`` pans and zooms a view smoothly after a tracked box.

Conventions (those of ``appliance.geometry`` and ``appliance.rotation``)
-----------------------------------------------------------------------
* View pixels are continuous like equirect ones: the left edge of pixel ``i`` is ``i``, the optical axis
  passes through ``(width / 2, height / 2)``; x grows to the right, y downwards.
* A view's orientation is ``C = ypr_to_matrix(yaw, pitch, roll)`` (camera-to-world): its third column is
  the optical axis (the direction at (yaw, pitch)), its first the image's right, its second the image's up.
  Roll 0 is upright (the image's right axis is horizontal); positive roll turns the right axis up, so
  the content turns clockwise in the image.
* The camera ray of view pixel (x, y) is ``((x - w/2) / f, (h/2 - y) / f, 1)`` with the focal length
  ``f = (w / 2) / tan(hfov / 2)`` in pixels (square pixels): the vertical fov follows from the aspect.
"""

from __future__ import annotations

import math
import numbers
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import cv2
import numpy as np

from .geometry import circular_dx, wrap_yaw
from .rotation import pixels_to_vectors, vectors_to_pixels, ypr_to_matrix

MIN_FOV_DEG = 1.0  # exclusive bounds of a view's horizontal (and vertical) field of view
MAX_FOV_DEG = 170.0
MIN_VIEW_SIZE = 8
MAX_VIEW_SIZE = 4096

# Camera-frame z below this counts as "behind the camera" (at or beyond 90 deg off the optical axis).
_FRONT_EPS = 1e-9
# Rows of a view computed together when its maps are built.
_BUILD_ROWS = 64

Box = tuple[float, float, float, float]
FollowState = Literal["following", "holding", "lost"]


# -- the view -------------------------------------------------------------------------------------------------
def check_view_parameters(yaw_deg: float, pitch_deg: float, roll_deg: float, hfov_deg: float, width: int, height: int) -> None:
    """Raise ``ValueError`` naming the first bad parameter of a view (for the API's 422 and the CLI).

    yaw and roll: any finite degrees; pitch in [-90, 90]; hfov (and the vertical fov the aspect gives)
    strictly inside (``MIN_FOV_DEG``, ``MAX_FOV_DEG``); width and height integers in
    [``MIN_VIEW_SIZE``, ``MAX_VIEW_SIZE``].
    """
    for name, value in (("yaw", yaw_deg), ("pitch", pitch_deg), ("roll", roll_deg), ("fov", hfov_deg)):
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise ValueError(f"view {name} must be a finite number of degrees, got {value!r}")
    if not -90.0 <= pitch_deg <= 90.0:
        raise ValueError(f"view pitch must be in [-90, 90] degrees, got {pitch_deg}")
    if not MIN_FOV_DEG < hfov_deg < MAX_FOV_DEG:
        raise ValueError(f"view fov must be between {MIN_FOV_DEG:g} and {MAX_FOV_DEG:g} degrees (exclusive), got {hfov_deg}")
    for name, size in (("width", width), ("height", height)):
        if isinstance(size, bool) or not isinstance(size, numbers.Integral):
            raise ValueError(f"view {name} must be an integer number of pixels, got {size!r}")
        if not MIN_VIEW_SIZE <= size <= MAX_VIEW_SIZE:
            raise ValueError(f"view {name} must be in [{MIN_VIEW_SIZE}, {MAX_VIEW_SIZE}] pixels, got {size}")
    vfov = 2.0 * math.degrees(math.atan(math.tan(math.radians(hfov_deg) / 2.0) * height / width))
    if vfov >= MAX_FOV_DEG:
        raise ValueError(f"view vertical fov {vfov:.1f} (from fov {hfov_deg} at {width}x{height}) must be below {MAX_FOV_DEG:g} degrees")


@dataclass(frozen=True)
class View:
    """A virtual perspective camera: where it looks (degrees), its horizontal field of view and its size in pixels.

    Validated on construction (``check_view_parameters``): an invalid view cannot exist.
    """

    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    hfov_deg: float
    width: int
    height: int

    def __post_init__(self) -> None:
        check_view_parameters(self.yaw_deg, self.pitch_deg, self.roll_deg, self.hfov_deg, self.width, self.height)

    @property
    def focal_px(self) -> float:
        """Focal length in pixels: ``(width / 2) / tan(hfov / 2)``."""
        return self.width / 2.0 / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def vfov_deg(self) -> float:
        """The vertical field of view (degrees) that the aspect gives."""
        return 2.0 * math.degrees(math.atan(self.height / 2.0 / self.focal_px))

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) camera-to-world rotation ``ypr_to_matrix(yaw, pitch, roll)``."""
        return ypr_to_matrix(self.yaw_deg, self.pitch_deg, self.roll_deg)


# -- view pixels <-> directions <-> panorama pixels ----------------------------------------------------------
def view_pixels_to_vectors(x, y, view: View) -> np.ndarray:
    """Continuous view pixel coordinates, shape (N,) each (any shapes that broadcast) -> unit world directions (N, 3)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    f = view.focal_px
    a, b = np.broadcast_arrays((x - view.width / 2.0) / f, (view.height / 2.0 - y) / f)
    rays = np.stack([a, b, np.ones_like(a)], axis=-1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    return rays @ view.matrix.T


def view_vectors_to_pixels(v, view: View) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World directions (N, 3) (need not be unit; any leading shape) -> view pixel x (N,), y (N,) and in_front (N,) bool.

    A direction at or beyond 90 deg from the optical axis has no image: ``in_front`` is False there and its
    x, y are NaN.
    """
    d = np.asarray(v, dtype=np.float64) @ view.matrix  # rows: (C.T @ v)^T, the camera frame
    z = d[..., 2]
    in_front = z > _FRONT_EPS * np.linalg.norm(d, axis=-1)
    zs = np.where(in_front, z, np.nan)
    f = view.focal_px
    x = view.width / 2.0 + f * d[..., 0] / zs
    y = view.height / 2.0 - f * d[..., 1] / zs
    return x, y, in_front


def view_to_panorama(x, y, view: View, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """View pixels x, y (N,) -> continuous panorama pixels (N,) each: x in [0, W), y in [0, H]."""
    return vectors_to_pixels(view_pixels_to_vectors(x, y, view), width, height)


def panorama_to_view(px, py, view: View, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Panorama pixels px, py (N,) -> view pixels x (N,), y (N,) and in_front (N,) (see ``view_vectors_to_pixels``)."""
    return view_vectors_to_pixels(pixels_to_vectors(px, py, width, height), view)


# -- boxes ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PanoramaBox:
    """A view box carried onto the sphere.

    ``box``: its hull (x, y, w, h) in equirect pixels, x in [0, W) and ``x + w > W`` across the seam; a box
    around a pole spans the whole width (x 0, w W) down to the bottom (nadir) or up to the top (zenith).
    ``yaw_deg``, ``pitch_deg``: the direction of the view box's centre (yaw in [-180, 180)); ``width_deg``,
    ``height_deg``: the angles between the midpoints of its left and right, top and bottom edges.
    ``pole``: -1 when the box contains the nadir, +1 the zenith, 0 neither.
    """

    box: Box
    yaw_deg: float
    pitch_deg: float
    width_deg: float
    height_deg: float
    pole: int


def box_outline(x: float, y: float, w: float, h: float, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Points (4 * samples,) along a box's edges as one closed loop (clockwise, corners included)."""
    s = np.arange(samples) / samples
    xs = np.concatenate([x + w * s, np.full(samples, x + w), x + w * (1.0 - s), np.full(samples, x)])
    ys = np.concatenate([np.full(samples, y), y + h * s, np.full(samples, y + h), y + h * (1.0 - s)])
    return xs, ys


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (degrees) between two unit vectors (3,), accurate at small angles."""
    return math.degrees(math.atan2(float(np.linalg.norm(np.cross(a, b))), float(np.dot(a, b))))


def _check_box(box: Box, what: str) -> tuple[float, float, float, float]:
    x, y, w, h = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x, y, w, h)) or w <= 0 or h <= 0:
        raise ValueError(f"{what} must be finite (x, y, w, h) with w > 0 and h > 0, got {tuple(box)}")
    return x, y, w, h


def outline_hull(px: np.ndarray, py: np.ndarray, width: int, height: int, nadir_inside: bool) -> tuple[Box, int]:
    """The panorama hull (x, y, w, h) of a closed outline given as panorama points (K,) in order, and the pole it
    encloses (-1 nadir, +1 zenith, 0 none).

    The outline is followed around in x, unwrapped step by step: one that winds once around the vertical axis
    encloses a pole (the nadir where ``nadir_inside``, else the zenith: a loop winding around the axis
    separates the two) and its hull spans the whole width down to the bottom (or up to the top); otherwise its
    unwrapped x range is the hull, wrapping the seam where needed.
    """
    steps = circular_dx(np.roll(px, -1), px, width)  # step i: from point i to point i + 1 (closing the loop)
    if abs(float(steps.sum())) > width / 2.0:
        pole = -1 if nadir_inside else 1
        y0, y1 = (float(py.min()), float(height)) if pole < 0 else (0.0, float(py.max()))
        return (0.0, y0, float(width), y1 - y0), pole
    ux = px[0] + np.concatenate([[0.0], np.cumsum(steps[:-1])])
    x0, x1 = float(ux.min()), float(ux.max())
    hx = float(np.mod(x0, width))
    return (0.0 if hx >= width else hx, float(py.min()), x1 - x0, float(py.max() - py.min())), 0  # mod can round up to W


def box_to_panorama(box_in_view: Box, view: View, width: int, height: int, samples_per_edge: int = 32) -> PanoramaBox:
    """A box (x, y, w, h) in view pixels -> its hull in the panorama, centre and angular size (``PanoramaBox``).

    The outline is sampled along its edges (``samples_per_edge`` points each) and followed around in
    panorama x, unwrapped step by step: an outline that winds once around the vertical axis encloses a
    pole, otherwise its unwrapped x range is the hull (wrapping the seam where needed). Straight view
    edges are great circles, whose extreme pitch between samples is missed by at most the sampling step.
    """
    x, y, w, h = _check_box(box_in_view, "box_in_view")
    if width <= 0 or height <= 0:
        raise ValueError(f"panorama size must be positive, got {width}x{height}")
    xs, ys = box_outline(x, y, w, h, max(2, int(samples_per_edge)))
    px, py = view_to_panorama(xs, ys, view, width, height)
    nx, ny, front = view_vectors_to_pixels(np.array([0.0, -1.0, 0.0]), view)
    nadir_inside = bool(front) and x <= float(nx) <= x + w and y <= float(ny) <= y + h
    hull, pole = outline_hull(px, py, width, height, nadir_inside)
    cx, cy = x + w / 2.0, y + h / 2.0
    pts = view_pixels_to_vectors(np.array([cx, x, x + w, cx, cx]), np.array([cy, cy, cy, y, y + h]), view)
    c = pts[0]
    yaw = float(wrap_yaw(math.degrees(math.atan2(c[0], c[2]))))
    pitch = math.degrees(math.atan2(c[1], math.hypot(c[0], c[2])))
    return PanoramaBox(hull, yaw, pitch, _angle_deg(pts[1], pts[2]), _angle_deg(pts[3], pts[4]), pole)


def fit_view_to_box(
    box: Box,
    width: int,
    height: int,
    margin: float = 0.3,
    aspect: float = 4.0 / 3.0,
    min_fov: float = 15.0,
    max_fov: float = 120.0,
    view_width: int = 640,
) -> View:
    """An upright view (roll 0) centred on a panorama box (x, y, w, h) (wrap-aware) that shows it whole with a margin.

    The view looks at the direction of the box's centre pixel (at the pole for a box spanning the whole
    width); its horizontal fov is the smallest that holds the box's sampled outline with ``margin`` (a
    fraction of the box's half extent, on the image plane) on each side, clamped to [``min_fov``,
    ``max_fov``]; a box reaching 90 deg or more from the centre gets ``max_fov``. ``aspect`` is the view's
    width / height and ``view_width`` its width in pixels.
    """
    x, y, w, h = _check_box(box, "box")
    if width <= 0 or height <= 0:
        raise ValueError(f"panorama size must be positive, got {width}x{height}")
    if not margin >= 0.0:
        raise ValueError(f"margin must be >= 0, got {margin}")
    if not aspect > 0.0 or not math.isfinite(aspect):
        raise ValueError(f"aspect must be a positive width / height, got {aspect}")
    if not MIN_FOV_DEG < min_fov <= max_fov < MAX_FOV_DEG:
        raise ValueError(f"need {MIN_FOV_DEG:g} < min_fov <= max_fov < {MAX_FOV_DEG:g}, got min_fov {min_fov}, max_fov {max_fov}")
    view_height = max(MIN_VIEW_SIZE, int(round(view_width / aspect)))
    cy = min(max(y + h / 2.0, 0.0), float(height))
    yaw = float(wrap_yaw((x + w / 2.0) / width * 360.0 - 180.0))
    pitch = 90.0 - cy / height * 180.0
    if w >= width:  # all the way round: a box about a pole
        pitch = -90.0 if cy > height / 2.0 else 90.0
    C = ypr_to_matrix(yaw, pitch, 0.0)
    xs, ys = box_outline(x, y, min(w, float(width)), h, 16)
    d = pixels_to_vectors(np.mod(xs, width), np.clip(ys, 0.0, height), width, height) @ C  # camera frame
    if (d[:, 2] <= _FRONT_EPS).any():
        hfov = max_fov
    else:
        tx = float(np.max(np.abs(d[:, 0] / d[:, 2])))
        ty = float(np.max(np.abs(d[:, 1] / d[:, 2])))
        # The view's half extents on the image plane are tan(hfov/2) across and tan(hfov/2) / aspect down.
        need = (1.0 + margin) * max(tx, ty * view_width / view_height)
        hfov = min(max(2.0 * math.degrees(math.atan(need)), min_fov), max_fov)
    return View(yaw, pitch, 0.0, hfov, int(view_width), view_height)


# -- rendering ------------------------------------------------------------------------------------------------
@dataclass
class _CachedMaps:
    view: View
    pano_size: tuple[int, int]
    maps: tuple[np.ndarray, np.ndarray]


def view_change_px(a: View, b: View) -> float:
    """A bound on how far (pixels) any pixel's content moves between two views of the same size (inf otherwise).

    A rotation by angle t moves a pixel at radius r from the centre by at most ``t * (f + r^2 / f)`` (the
    gnomonic radial derivative, which also bounds the tangential ``t * r``); a focal change moves it by
    ``r * |f_b / f_a - 1|``. r is taken at the corners.
    """
    if (a.width, a.height) != (b.width, b.height):
        return math.inf
    Ra, Rb = a.matrix, b.matrix
    c = float(np.clip((np.trace(Ra.T @ Rb) - 1.0) / 2.0, -1.0, 1.0))
    angle = math.acos(c) if c < 0.999 else math.sqrt(max(0.0, 2.0 * (1.0 - c)))  # small-angle form keeps precision
    f = a.focal_px
    r2 = (a.width / 2.0) ** 2 + (a.height / 2.0) ** 2
    return angle * (f + r2 / f) + math.sqrt(r2) * abs(b.focal_px / f - 1.0)


def _angle(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The angle of (x, y) in [0, 2 pi) (to ~1e-7 rad), float32 arrays (h, w) -> (h, w).

    ``cv2.phase`` is some 40 times faster than ``np.arctan2`` but off by up to ~2e-4 rad (0.04 px of a
    1280-wide panorama); one Newton step, with the sine and cosine from ``cv2.polarToCart``, removes that.
    """
    theta = cv2.phase(x, y)
    c, s = cv2.polarToCart(np.ones_like(theta), theta)
    # tan(error) = cross / dot of (x, y) with the unit vector at theta; dot = r cos(error) >= 0 (0 only at r = 0).
    return theta + (y * c - x * s) / np.maximum(x * c + y * s, np.float32(1e-30))


class ViewRenderer:
    """Renders Views from an equirect panorama: one ``cv2.remap`` per view with cached fixed-point maps.

    Maps (``cv2.convertMaps`` to CV_16SC2, as the stitcher and ``EquirectRotator`` use) are kept in a small
    LRU cache; a view is served from a cached one when their sizes match and the content would move by at
    most ``tolerance_px`` (``view_change_px``), so a smoothed view that has settled costs no rebuild. Source
    x is taken modulo W and the remap wraps horizontally (BORDER_WRAP): the seam interpolates across and
    is invisible; source y is clamped to the first / last row so the poles never mix with the opposite edge.

    One renderer may serve several threads (the API's render pool): the cache is read and changed under a
    lock, and a map is built outside it.
    """

    def __init__(self, cache_size: int = 8, tolerance_px: float = 0.25, interpolation: int = cv2.INTER_LINEAR):
        if cache_size < 1:
            raise ValueError(f"cache_size must be at least 1, got {cache_size}")
        if not tolerance_px >= 0.0:
            raise ValueError(f"tolerance_px must be >= 0, got {tolerance_px}")
        self.cache_size = int(cache_size)
        self.tolerance_px = float(tolerance_px)
        self.interpolation = interpolation
        self.builds = 0  # how many maps were computed (for tests and benchmarks)
        self._cache: OrderedDict[int, _CachedMaps] = OrderedDict()
        self._next_key = 0
        self._lock = threading.Lock()

    def clear(self) -> None:
        """Forget every cached map."""
        with self._lock:
            self._cache.clear()

    @staticmethod
    def build_maps(view: View, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """Fixed-point maps for a view of a (width x height) panorama: (h, w, 2) int16 and (h, w) uint16."""
        f = view.focal_px
        # Camera ray (a, b, 1) of each pixel centre; world = C @ ray separates into row and column terms,
        # which avoids an (h, w, 3) product. float32: source pixels within ~1e-3 px, below the maps' 1/32 px.
        a = ((np.arange(view.width, dtype=np.float32) + np.float32(0.5 - view.width / 2.0)) / np.float32(f))[None, :]
        b = ((np.float32(view.height / 2.0 - 0.5) - np.arange(view.height, dtype=np.float32)) / np.float32(f))[:, None]
        C = view.matrix.astype(np.float32)
        kx, ky = np.float32(width / (2.0 * math.pi)), np.float32(height / math.pi)
        mx = np.empty((view.height, view.width), np.float32)
        my = np.empty_like(mx)
        for r0 in range(0, view.height, _BUILD_ROWS):  # bands of rows keep the temporaries in cache: ~2x faster
            rows = slice(r0, r0 + _BUILD_ROWS)
            wx = C[0, 0] * a + (C[0, 1] * b[rows] + C[0, 2])
            wy = C[1, 0] * a + (C[1, 1] * b[rows] + C[1, 2])
            wz = C[2, 0] * a + (C[2, 1] * b[rows] + C[2, 2])
            # yaw + pi is the angle of (-wz, -wx), in [0, 2 pi): x lands in [0, W) with no modulo; the angle
            # from straight up (the colatitude, pi/2 - pitch) gives y directly. cv2 puts pixel centres at
            # integers: continuous -> cv2 is -0.5 (x = -0.5 wraps to the last column, as do the 1e-7 rad by
            # which the angle may leave [0, 2 pi)); y is clamped to the first / last row at the poles.
            mx[rows] = _angle(-wz, -wx) * kx - np.float32(0.5)
            my[rows] = np.clip(_angle(wy, cv2.magnitude(wx, wz)) * ky - np.float32(0.5), 0.0, height - 1.0)
        m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        return m1, m2

    def maps(self, view: View, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """The (cached) fixed-point maps of ``view`` for a (width x height) panorama."""
        with self._lock:
            for key, entry in reversed(self._cache.items()):  # most recent first: a follow view hits at once
                if entry.pano_size == (width, height) and view_change_px(entry.view, view) <= self.tolerance_px:
                    self._cache.move_to_end(key)
                    return entry.maps
        maps = self.build_maps(view, width, height)  # outside the lock: other views are served meanwhile
        with self._lock:
            self.builds += 1
            self._cache[self._next_key] = _CachedMaps(view, (width, height), maps)
            self._next_key += 1
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return maps

    def render(self, panorama: np.ndarray, view: View) -> np.ndarray:
        """(H, W[, C]) equirect panorama -> (view.height, view.width[, C]) perspective image of the same dtype."""
        if panorama.ndim not in (2, 3) or panorama.shape[0] < 2 or panorama.shape[1] < 2:
            raise ValueError(f"panorama must be an (H, W[, C]) image, got shape {panorama.shape}")
        h, w = panorama.shape[:2]
        m1, m2 = self.maps(view, w, h)
        return cv2.remap(panorama, m1, m2, self.interpolation, borderMode=cv2.BORDER_WRAP)

    __call__ = render


# -- following a track ----------------------------------------------------------------------------------------
class FollowFrame(NamedTuple):
    """What ``FollowView.update`` returns: the view to render and whether the person is followed."""

    view: View
    state: FollowState


@dataclass
class _Spring:
    """A critically damped spring toward a target, stepped exactly for any dt (no overshoot, stable)."""

    value: float
    velocity: float = 0.0

    def step(self, target: float, omega: float, dt: float) -> None:
        e = self.value - target
        k = self.velocity + omega * e
        decay = math.exp(-omega * dt)
        self.value = target + (e + k * dt) * decay
        self.velocity = (self.velocity - omega * k * dt) * decay


def _dead_zone(target: float, measured: float, zone: float) -> float:
    """Move ``target`` toward ``measured`` only by what exceeds ``zone``: box noise inside it moves nothing."""
    d = measured - target
    if abs(d) <= zone:
        return target
    return target + d - math.copysign(zone, d)


@dataclass
class FollowView:
    """A smoothed pan and zoom after one track's panorama box (x, y, w, h).

    Each measurement gives a wanted view (``fit_view_to_box``: yaw, pitch, fov). Three stages take box
    noise out without overshoot: a first-order low-pass (time constant ``filter_s``) averages the noise
    down; a soft dead zone (``dead_zone`` times the current fov for yaw and pitch, ``fov_dead_zone``
    relative for the fov) moves the target only by what exceeds it, so a still person's residual noise
    moves nothing; critically damped springs (time constant ``smooth_s``) move the view to the target
    with continuous speed. Yaw is kept unwrapped, so a person crossing the seam is followed the short way.
    For a person moving at a steady angular speed v the view trails by about
    ``v (filter_s + 2 smooth_s) + dead_zone * fov`` (11 deg at 20 deg/s with the defaults and a 48 deg fov).

    ``update(None, t)`` (the person was not seen): the view settles on the last bearing; the state is
    "holding" for ``hold_s`` seconds after the last sighting and "lost" after that (and before any sighting).
    """

    width: int
    height: int
    view_width: int = 640
    view_height: int = 480
    margin: float = 0.3
    min_fov: float = 15.0
    max_fov: float = 120.0
    filter_s: float = 0.15
    smooth_s: float = 0.15
    dead_zone: float = 0.04
    fov_dead_zone: float = 0.08
    hold_s: float = 2.0
    initial_fov: float = 90.0
    _yaw: _Spring = field(init=False, repr=False)
    _pitch: _Spring = field(init=False, repr=False)
    _fov: _Spring = field(init=False, repr=False)
    _measured: tuple[float, float, float] | None = field(init=False, default=None, repr=False)  # low-passed yaw, pitch, log fov
    _target: tuple[float, float, float] | None = field(init=False, default=None, repr=False)
    _t: float | None = field(init=False, default=None, repr=False)
    _seen: float | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"panorama size must be positive, got {self.width}x{self.height}")
        if not (self.smooth_s > 0.0 and self.filter_s > 0.0):
            raise ValueError(f"smooth_s and filter_s must be > 0, got {self.smooth_s}, {self.filter_s}")
        if not self.hold_s >= 0.0:
            raise ValueError(f"hold_s must be >= 0, got {self.hold_s}")
        if not (self.dead_zone >= 0.0 and self.fov_dead_zone >= 0.0):
            raise ValueError(f"dead zones must be >= 0, got {self.dead_zone}, {self.fov_dead_zone}")
        # Validates the size, fovs and margin once, up front, with the messages the view itself gives.
        View(0.0, 0.0, 0.0, self.initial_fov, self.view_width, self.view_height)
        fit_view_to_box(
            (0.0, 0.0, 1.0, 1.0), self.width, self.height, self.margin, self._aspect, self.min_fov, self.max_fov, self.view_width
        )
        self._yaw, self._pitch, self._fov = _Spring(0.0), _Spring(0.0), _Spring(self.initial_fov)

    @property
    def _aspect(self) -> float:
        return self.view_width / self.view_height

    def _view(self) -> View:
        pitch = min(max(self._pitch.value, -90.0), 90.0)
        fov = min(max(self._fov.value, self.min_fov), self.max_fov)
        return View(float(wrap_yaw(self._yaw.value)), pitch, 0.0, fov, self.view_width, self.view_height)

    def update(self, box: Box | None, t: float) -> FollowFrame:
        """The view at time ``t`` (seconds, non-decreasing) after the track's box at t, or None when it was not seen."""
        if not math.isfinite(t):
            raise ValueError(f"time must be finite, got {t}")
        if self._t is not None and t < self._t:
            raise ValueError(f"time went backwards: {t} after {self._t}")
        dt = 0.0 if self._t is None else t - self._t
        self._t = t
        if box is not None:
            fit = fit_view_to_box(box, self.width, self.height, self.margin, self._aspect, self.min_fov, self.max_fov, self.view_width)
            if self._measured is None or self._target is None or self._seen is None:  # first sighting: start there
                self._yaw.value, self._pitch.value, self._fov.value = fit.yaw_deg, fit.pitch_deg, fit.hfov_deg
                self._measured = (fit.yaw_deg, fit.pitch_deg, math.log(fit.hfov_deg))
                self._target = (fit.yaw_deg, fit.pitch_deg, fit.hfov_deg)
            else:
                my, mp, mf = self._measured
                # Since the last sighting: after a gap the new measurement simply takes over.
                alpha = 1.0 - math.exp(-(t - self._seen) / self.filter_s)
                my += alpha * float(circular_dx(fit.yaw_deg, my, 360.0))  # unwrapped next to the last value
                mp += alpha * (fit.pitch_deg - mp)
                mf += alpha * (math.log(fit.hfov_deg) - mf)
                self._measured = (my, mp, mf)
                ty, tp, tf = self._target
                zone = self.dead_zone * self._fov.value
                # The yaw zone widens toward the poles, where a degree of yaw is a shorter arc.
                yaw_zone = zone / max(math.cos(math.radians(tp)), 0.1)
                fov_target = math.exp(_dead_zone(math.log(tf), mf, math.log1p(self.fov_dead_zone)))
                self._target = (_dead_zone(ty, my, yaw_zone), _dead_zone(tp, mp, zone), fov_target)
            self._seen = t
        if self._target is not None and dt > 0.0:
            omega = 1.0 / self.smooth_s
            ty, tp, tf = self._target
            self._yaw.step(ty, omega, dt)
            self._pitch.step(tp, omega, dt)
            self._fov.step(tf, omega, dt)
        if box is not None:
            state: FollowState = "following"
        elif self._seen is not None and t - self._seen <= self.hold_s:
            state = "holding"
        else:
            state = "lost"
        return FollowFrame(self._view(), state)
