"""Rotations of the viewing sphere: conventions, fitting, re-rendering equirect frames, carrying track states.

Pure functions (and one map cache); numpy, scipy and cv2.

Conventions
-----------
* Equirect pixels are continuous (the left edge of pixel ``i`` is ``i``, its center ``i + 0.5``): yaw runs
  from -180 deg at x = 0 to +180 deg at x = W, pitch from +90 deg at y = 0 to -90 deg at y = H (as in
  ``appliance.geometry``).
* Directions: z forward (yaw 0), x right (yaw +90 deg), y up; a pixel at (yaw, pitch) looks along
  ``d = (cos(pitch) sin(yaw), sin(pitch), cos(pitch) cos(yaw))``.
* ``ypr_to_matrix(yaw, pitch, roll) = Ry(yaw) @ Rx(pitch) @ Rz(roll)``: yaw about +y (positive turns
  forward toward +x, i.e. to the right), pitch about x (positive tilts forward up toward +y), roll about z
  (positive turns +x toward +y). Its third column is the direction at (yaw, pitch); this is the same
  product as the lens orientation of the dual-fisheye stitcher.
* A camera's orientation ``C`` (3, 3) is camera-to-world: a static world direction ``w`` appears in the
  camera's panorama at ``v = C.T @ w``. The footage profiles below give ``C`` as yaw/pitch/roll.

The one inter-frame convention, used by the estimator's output, by ``carry_states_through_rotation`` and
by the footage ground truth: if a static world direction appears at unit vector ``v_prev`` in frame t-1
and at ``v_cur`` in frame t, the inter-frame rotation ``R`` satisfies ``v_cur = R @ v_prev``. With
orientations ``C_prev``, ``C_cur`` that is ``R = C_cur.T @ C_prev`` (``inter_frame_rotation``). A camera
turning right by 10 deg (yaw +10) gives ``R = ypr_to_matrix(-10, 0, 0)``: the scene moves left.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence

import cv2
import numpy as np
from scipy.spatial.transform import Rotation as _Rotation

# Beyond this |pitch| the pixel Jacobian's 1/cos(pitch) is clamped (the x scale is meaningless at a pole).
POLE_CLAMP_DEG = 85.0


# -- matrices -------------------------------------------------------------------------------------------------
def ypr_to_matrix(yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """(3, 3) rotation ``Ry(yaw) @ Rx(pitch) @ Rz(roll)`` (degrees; see the module docstring)."""
    y, p, r = (math.radians(float(v)) for v in (yaw_deg, pitch_deg, roll_deg))
    ry = np.array([[math.cos(y), 0.0, math.sin(y)], [0.0, 1.0, 0.0], [-math.sin(y), 0.0, math.cos(y)]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(p), math.sin(p)], [0.0, -math.sin(p), math.cos(p)]])
    rz = np.array([[math.cos(r), -math.sin(r), 0.0], [math.sin(r), math.cos(r), 0.0], [0.0, 0.0, 1.0]])
    return ry @ rx @ rz


def matrix_to_ypr(R: np.ndarray) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in degrees with ``ypr_to_matrix(*matrix_to_ypr(R)) == R``.

    yaw in [-180, 180], pitch in [-90, 90], roll in [-180, 180]. At pitch +-90 (gimbal lock) only
    yaw -+ roll is defined; roll is then reported as 0.
    """
    R = np.asarray(R, dtype=np.float64)
    # Third column = Ry Rx z = (cos p sin y, sin p, cos p cos y); second row = (cos p sin r, cos p cos r, sin p).
    sp = float(np.clip(R[1, 2], -1.0, 1.0))
    pitch = math.asin(sp)
    cp = math.hypot(R[0, 2], R[2, 2])
    if cp > 1e-9:
        yaw = math.atan2(R[0, 2], R[2, 2])
        roll = math.atan2(R[1, 0], R[1, 1])
    else:
        roll = 0.0
        yaw = math.atan2(-R[2, 0], R[0, 0])  # first column = Ry x when roll = 0
    return math.degrees(yaw), math.degrees(pitch), math.degrees(roll)


#: REP-103 (ROS, Foxglove) axes -> appliance axes: (right, up, forward) = (-y, z, x) of (forward, left, up); the same for the world
FLU_TO_CAMERA = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
FLU_TO_CAMERA.setflags(write=False)


def ros_to_camera(quaternion_xyzw: Sequence[float]) -> np.ndarray:
    """(3, 3) a REP-103 orientation (body-to-world quaternion x, y, z, w) as an appliance orientation (camera-to-world)."""
    q = np.asarray(quaternion_xyzw, dtype=np.float64)
    if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        raise ValueError("not a rotation: the quaternion is zero or not finite")
    return FLU_TO_CAMERA @ _Rotation.from_quat(q).as_matrix() @ FLU_TO_CAMERA.T


def camera_to_ros(orientation: np.ndarray) -> tuple[float, float, float, float]:
    """The quaternion (x, y, z, w) in REP-103 axes of an appliance orientation (camera-to-world), w >= 0."""
    R = FLU_TO_CAMERA.T @ np.asarray(orientation, dtype=np.float64) @ FLU_TO_CAMERA
    q = _Rotation.from_matrix(R).as_quat()
    if q[3] < 0:
        q = -q
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """(3, 3) the rotation nearest ``M``: a product of rotations rounded back onto them, so rounding does not build up."""
    u, _, vt = np.linalg.svd(M)
    R = u @ vt
    if np.linalg.det(R) < 0:
        u[:, -1] *= -1
        R = u @ vt
    return R


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle (degrees, [0, 180]) of a rotation: how far it turns about its axis."""
    R = np.asarray(R, dtype=np.float64)
    c = (np.trace(R) - 1.0) / 2.0
    # Near 0 the arccos of the trace is ill-conditioned; the skew part gives sin(angle) accurately.
    s = 0.5 * math.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
    return math.degrees(math.atan2(s, float(np.clip(c, -1.0, 1.0))))


def inter_frame_rotation(C_prev: np.ndarray, C_cur: np.ndarray) -> np.ndarray:
    """(3, 3) ``R = C_cur.T @ C_prev`` from two camera-to-world orientations: ``v_cur = R @ v_prev``."""
    return np.asarray(C_cur, dtype=np.float64).T @ np.asarray(C_prev, dtype=np.float64)


# -- pixels and directions ------------------------------------------------------------------------------------
def pixels_to_vectors(x, y, width: float, height: float) -> np.ndarray:
    """Continuous equirect pixel coordinates, shape (N,) each (any shape broadcasts) -> unit vectors (N, 3)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    yaw = x / width * (2.0 * math.pi) - math.pi
    pitch = math.pi / 2.0 - y / height * math.pi
    cp = np.cos(pitch)
    x_part = cp * np.sin(yaw)
    out = np.empty(x_part.shape + (3,))  # filled column by column: cheaper than stacking (and broadcasting) three
    out[..., 0] = x_part
    out[..., 1] = np.sin(pitch)
    out[..., 2] = cp * np.cos(yaw)
    return out


def vectors_to_pixels(v, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Vectors (N, 3) (need not be unit; any leading shape) -> continuous pixel x (N,) in [0, W) and y (N,)."""
    v = np.asarray(v, dtype=np.float64)
    yaw = np.arctan2(v[..., 0], v[..., 2])
    pitch = np.arctan2(v[..., 1], np.hypot(v[..., 0], v[..., 2]))
    x = np.mod((yaw + math.pi) / (2.0 * math.pi) * width, width)
    x = np.where(x >= width, 0.0, x)  # mod can round up to W for tiny negative angles
    y = (math.pi / 2.0 - pitch) / math.pi * height
    return x, y


# -- fitting --------------------------------------------------------------------------------------------------
def _kabsch(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None) -> np.ndarray:
    """Kabsch: a, b (N, 3), weights (N,) or None -> (3, 3)."""
    H = (a if weights is None else a * weights[:, None]).T @ b  # sum w a_i b_i^T
    U, _, Vt = np.linalg.svd(H)
    V = Vt.T
    if np.linalg.det(V @ U.T) < 0:  # a reflection fits better: flip the weakest axis
        V[:, 2] = -V[:, 2]
    return V @ U.T


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (K, 3) arrays (np.cross's axis handling costs more at these sizes)."""
    out = np.empty_like(u)
    out[:, 0] = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
    out[:, 1] = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
    out[:, 2] = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return out


def _normalised(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt(np.maximum(np.einsum("ij,ij->i", v, v), 1e-300))[:, None]


def fit_rotation(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The rotation R (3, 3), det +1, minimising ``sum_i w_i |R a_i - b_i|^2`` (Kabsch / Wahba, by SVD).

    ``a``, ``b``: (N, 3) corresponding vectors (unit vectors for directions); ``weights``: (N,) >= 0 or None.
    Needs at least two non-parallel pairs for a unique answer.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    if len(a) != len(b):
        raise ValueError(f"fit_rotation: {len(a)} vectors a but {len(b)} vectors b")
    w = None if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    return _kabsch(a, b, w)


def _unit(v: np.ndarray) -> np.ndarray:
    return _normalised(np.asarray(v, dtype=np.float64).reshape(-1, 3))


def _two_point_rotations(a1: np.ndarray, a2: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """(K, 9) row-major rotations taking each pair (a1, a2) (K, 3) onto (b1, b2).

    Bisector goes onto bisector and the pair's plane onto the other's: the two-point least-squares
    (Kabsch) solution in closed form, R = Fb Fa^T for the frames F = [bisector, normal, their cross].
    """

    def frame(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = _normalised(u + v)
        c = _normalised(_cross(u, v))
        return m, c, _cross(m, c)

    fa, fb = frame(a1, a2), frame(b1, b2)
    R = sum(cb[:, :, None] * ca[:, None, :] for ca, cb in zip(fa, fb))  # sum of the columns' outer products
    return R.reshape(-1, 9)


def fit_rotation_ransac(
    a: np.ndarray,
    b: np.ndarray,
    threshold_deg: float = 1.0,
    iterations: int = 64,
    rng: np.random.Generator | None = None,
    min_inliers: int = 8,
    refit_iterations: int = 2,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Robust rotation with ``R a_i ~ b_i`` from direction pairs containing outliers.

    ``a``, ``b``: (N, 3) direction pairs (normalised here). Hypotheses come from 2-point minimal samples
    (the pair's Kabsch fit); a pair is an inlier of R when the angle between R a_i and b_i is at most
    ``threshold_deg``. The hypothesis with the most inliers is refitted on its inliers with Cauchy
    weights (``refit_iterations`` rounds, re-selecting inliers each round).

    Returns ``(R, inliers)``: R (3, 3) and a boolean mask (N,), or ``(None, all False)`` when there are fewer
    than ``min_inliers`` pairs or no hypothesis reaches ``min_inliers`` inliers ("no fit").
    ``rng`` defaults to a fixed seed, so results are reproducible.
    """
    a, b = _unit(a), _unit(b)
    n = len(a)
    if len(b) != n:
        raise ValueError(f"fit_rotation_ransac: {n} vectors a but {len(b)} vectors b")
    none = np.zeros(n, dtype=bool)
    if n < max(2, min_inliers):
        return None, none
    rng = rng if rng is not None else np.random.default_rng(0)
    i = rng.integers(0, n, size=iterations)
    j = rng.integers(0, n - 1, size=iterations)
    j = j + (j >= i)  # a second, distinct index
    # Nearly parallel pairs fix only one axis; such samples are dropped.
    cr = _cross(a[i], a[j])
    good = np.einsum("ij,ij->i", cr, cr) > math.sin(math.radians(3.0)) ** 2
    # A rotation keeps the angle between the two directions: pairs that change it cannot both be inliers.
    cos_a = np.einsum("ij,ij->i", a[i], a[j])
    cos_b = np.einsum("ij,ij->i", b[i], b[j])
    good &= np.abs(cos_a - cos_b) < 2.0 * math.sin(math.radians(threshold_deg))
    if not good.any():
        return None, none
    i, j = i[good], j[good]
    Rs = _two_point_rotations(a[i], a[j], b[i], b[j])  # (K, 9)
    # cos of the residual angle, b_n . (R_k a_n) = sum_ij R_kij b_ni a_nj: one (K, 9) x (9, N) product.
    dots = Rs @ (b[:, :, None] * a[:, None, :]).reshape(n, 9).T
    counts = (dots >= math.cos(math.radians(threshold_deg))).sum(axis=1)
    best = int(np.argmax(counts))
    if counts[best] < min_inliers:
        return None, none
    R = Rs[best].reshape(3, 3)
    thr = math.radians(threshold_deg)
    for _ in range(max(1, refit_iterations)):
        res = _residuals(R, a, b)
        inl = res <= thr
        if inl.sum() < min_inliers:
            return None, none
        w = 1.0 / (1.0 + (res[inl] / (thr / 2.0)) ** 2)  # Cauchy weights: near-threshold pairs count less
        R = _kabsch(a[inl], b[inl], w)
    inl = _residuals(R, a, b) <= thr
    if inl.sum() < min_inliers:
        return None, none
    return R, inl


def _residuals(R: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (radians, (N,)) between R a_i and b_i for unit vectors a, b (N, 3)."""
    return np.arccos(np.clip(np.einsum("ij,ij->i", a @ R.T, b), -1.0, 1.0))


# -- re-rendering ---------------------------------------------------------------------------------------------
class EquirectRotator:
    """Renders an equirect image as seen after the sphere is rotated by R.

    ``apply(image, R)`` returns J with ``J(d) = I(R.T @ d)`` for every output direction d: content that
    the input shows at direction v appears in the output at ``R @ v``. So with the inter-frame convention
    (``v_cur = R @ v_prev``) it renders frame t from frame t-1 of a static scene; to render a camera with
    orientation C (camera-to-world) from a world-aligned panorama, pass ``R = C.T``.

    Maps are fixed-point (``cv2.convertMaps`` to CV_16SC2) and cached per (R, size) in a small LRU cache,
    so a constant mount rotation costs one ``cv2.remap`` per frame. Source x is taken modulo W and the
    remap wraps horizontally (BORDER_WRAP), so the seam interpolates across; source y is clamped to the
    first/last row so the poles never mix with the opposite edge.
    """

    def __init__(self, cache_size: int = 4, interpolation: int = cv2.INTER_LINEAR):
        self.cache_size = max(1, int(cache_size))
        self.interpolation = interpolation
        self._cache: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._dirs: np.ndarray | None = None

    @staticmethod
    def _key(R: np.ndarray, width: int, height: int) -> tuple:
        return (np.round(np.asarray(R, dtype=np.float64), 9).tobytes(), int(width), int(height))

    def _directions(self, width: int, height: int) -> np.ndarray:
        """(H, W, 3) float32 unit directions of the pixel centers, kept for the last size used."""
        if self._dirs is None or self._dirs.shape[:2] != (height, width):
            xs = np.arange(width, dtype=np.float64) + 0.5
            ys = np.arange(height, dtype=np.float64) + 0.5
            self._dirs = pixels_to_vectors(xs[None, :], ys[:, None], width, height).astype(np.float32)
        return self._dirs

    def maps(self, R: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """Fixed-point remap maps for output size (width, height): (H, W, 2) int16 and (H, W) uint16."""
        key = self._key(R, width, height)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        d = self._directions(width, height)
        src = d @ np.asarray(R, dtype=np.float32)  # rows: (R.T @ d)^T = d^T R
        # float32 keeps the source pixel within 1e-3 px at these sizes (the fixed-point maps keep 1/32 px) and is faster.
        yaw = np.arctan2(src[..., 0], src[..., 2])
        pitch = np.arctan2(src[..., 1], np.hypot(src[..., 0], src[..., 2]))
        sx = np.mod((yaw + np.float32(math.pi)) * np.float32(width / (2.0 * math.pi)), np.float32(width))
        sy = (np.float32(math.pi / 2.0) - pitch) * np.float32(height / math.pi)
        # cv2 puts pixel centers at integers: continuous -> cv2 is -0.5.
        mx = sx - np.float32(0.5)
        my = np.clip(sy - np.float32(0.5), 0.0, height - 1.0).astype(np.float32)
        m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        self._cache[key] = (m1, m2)
        while len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return m1, m2

    def apply(self, image: np.ndarray, R: np.ndarray) -> np.ndarray:
        """(H, W[, C]) image -> the same shape, rotated by R (see the class docstring)."""
        h, w = image.shape[:2]
        m1, m2 = self.maps(R, w, h)
        return cv2.remap(image, m1, m2, self.interpolation, borderMode=cv2.BORDER_WRAP)

    __call__ = apply


# -- track states ---------------------------------------------------------------------------------------------
def tangent_bases(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit east and north vectors (N, 3) at unit directions v (N, 3), and cos(pitch) (N,)."""
    yaw = np.arctan2(v[:, 0], v[:, 2])  # defined (0) at the poles, so the bases stay orthonormal
    cp = np.hypot(v[:, 0], v[:, 2])
    sp = v[:, 1]
    east = np.stack([np.cos(yaw), np.zeros_like(yaw), -np.sin(yaw)], axis=1)
    north = np.stack([-sp * np.sin(yaw), cp, -sp * np.cos(yaw)], axis=1)
    return east, north, cp


def pixel_jacobian(x, y, R: np.ndarray, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Local Jacobians (N, 2, 2) of the pixel map p -> pixel(R @ vector(p)) at pixels x, y (N,).

    Also returns the horizontal stretch cos(pitch) / cos(pitch') (N,): how much wider, in pixels, a small
    upright object becomes where the rotation moves it (pixels per degree of yaw grow as 1 / cos(pitch)).
    Both cosines are clamped at ``POLE_CLAMP_DEG`` so the result stays finite and invertible near the poles.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    R = np.asarray(R, dtype=np.float64)
    v = pixels_to_vectors(x, y, width, height)
    e0, n0, c0 = tangent_bases(v)
    e1, n1, c1 = tangent_bases(v @ R.T)
    Re0, Rn0 = e0 @ R.T, n0 @ R.T
    # M: the source tangent frame expressed in the destination one (a 2x2 rotation).
    M = np.empty((len(x), 2, 2))
    M[:, 0, 0] = np.sum(e1 * Re0, axis=1)
    M[:, 0, 1] = np.sum(e1 * Rn0, axis=1)
    M[:, 1, 0] = np.sum(n1 * Re0, axis=1)
    M[:, 1, 1] = np.sum(n1 * Rn0, axis=1)
    cmin = math.cos(math.radians(POLE_CLAMP_DEG))
    c0 = np.maximum(c0, cmin)
    c1 = np.maximum(c1, cmin)
    # d(yaw', pitch') = diag(1/c1, 1) M diag(c0, 1) d(yaw, pitch); pixels: x = W/(2 pi) yaw, y = -H/pi pitch.
    J = M.copy()
    J[:, 0, 0] *= c0 / c1
    J[:, 0, 1] *= 1.0 / c1
    J[:, 1, 0] *= c0
    s = np.array([width / (2.0 * math.pi), -height / math.pi])
    J = J * s[None, :, None] / s[None, None, :]
    return J, c0 / c1


def carry_states_through_rotation(
    mean: np.ndarray, cov: np.ndarray, R: np.ndarray, width: float, height: float, scale_aspect: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Kalman track states after the camera rotated by R (``v_cur = R @ v_prev``).

    ``mean`` (N, 8): cx, cy, aspect w/h, h, then their velocities in pixels per frame; ``cov`` (N, 8, 8).
    Returns new arrays of the same shapes:

    * (cx, cy) moves to where its direction lands, ``pixel(R @ vector(cx, cy))``, x wrapped into [0, W);
    * the velocity (the person's own motion: the camera's is this rotation) is turned by the local
      Jacobian J2 (2, 2) of that map;
    * h stays: equirect rows are uniform in pitch, so an angular height spans the same number of rows at
      every pitch;
    * the aspect (and its velocity) is multiplied by the horizontal stretch cos(pitch) / cos(pitch'), since
      an angular width spans 1 / cos(pitch) more columns toward the poles (``scale_aspect=False`` keeps it);
    * ``cov' = J cov J^T`` with J (8, 8) = blockdiag(J2, s_a, 1, J2, s_a, 1), s_a the aspect factor.

    The tilt a roll gives a box's outline is not modelled (boxes stay axis-aligned). Near the poles the
    Jacobian's 1/cos(pitch) is clamped (see ``pixel_jacobian``), so results stay finite.
    """
    mean = np.asarray(mean, dtype=np.float64).reshape(-1, 8)
    cov = np.asarray(cov, dtype=np.float64).reshape(-1, 8, 8)
    if len(mean) == 0:
        return mean.copy(), cov.copy()
    R = np.asarray(R, dtype=np.float64)
    v = pixels_to_vectors(mean[:, 0], mean[:, 1], width, height)
    x1, y1 = vectors_to_pixels(v @ R.T, width, height)
    J2, stretch = pixel_jacobian(mean[:, 0], mean[:, 1], R, width, height)
    sa = stretch if scale_aspect else np.ones(len(mean))
    J = np.zeros((len(mean), 8, 8))
    J[:, 0:2, 0:2] = J2
    J[:, 4:6, 4:6] = J2
    J[:, 2, 2] = J[:, 6, 6] = sa
    J[:, 3, 3] = J[:, 7, 7] = 1.0
    out = np.einsum("nij,nj->ni", J, mean)  # linear parts; the center is replaced by the exact map below
    out[:, 0] = x1
    out[:, 1] = y1
    new_cov = J @ cov @ np.swapaxes(J, 1, 2)
    new_cov = 0.5 * (new_cov + np.swapaxes(new_cov, 1, 2))
    return out, new_cov
