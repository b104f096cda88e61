"""The fisheye lens model: world directions <-> lens pixels. Pure functions of a profile's ``Lens``.

World frame: z forward (yaw 0), x right (yaw +90 deg), y up (``appliance.rotation``). A lens is
turned by ``ypr_to_matrix(yaw, pitch, roll)`` (lens to world); in its image, +x is the lens's right
and -y its up. The angle theta from the lens axis maps to a radius on the image

    r = f * theta * (1 + k1 * theta^2 + k2 * theta^4)

(the equidistant model when k1 = k2 = 0), with f (pixels per radian) chosen so that the field of
view's edge, theta = fov / 2, falls on the image circle's radius. Pixel coordinates are continuous:
a pixel's center is at +0.5. Lengths in a profile are fractions of the frame height.
"""

from __future__ import annotations

import math

import numpy as np

from ..rotation import ypr_to_matrix
from .profiles import Lens


def lens_rotation(lens: Lens) -> np.ndarray:
    """(3, 3) lens-to-world rotation of ``lens``."""
    return ypr_to_matrix(lens.yaw_deg, lens.pitch_deg, lens.roll_deg)


def radial(theta: np.ndarray | float, k1: float, k2: float) -> np.ndarray:
    """theta * (1 + k1 theta^2 + k2 theta^4): the image radius in units of f, any shape."""
    theta = np.asarray(theta, dtype=np.float64)
    t2 = theta * theta
    return theta * (1.0 + t2 * (k1 + k2 * t2))


def radial_inverse(rho: np.ndarray | float, k1: float, k2: float) -> np.ndarray:
    """The theta with ``radial(theta) == rho`` (Newton's method; the profile guarantees r grows with theta)."""
    theta = np.asarray(rho, dtype=np.float64).copy()
    if k1 == 0.0 and k2 == 0.0:
        return theta
    for _ in range(8):  # quadratic convergence: 8 steps reach machine precision from theta = rho
        t2 = theta * theta
        slope = 1.0 + t2 * (3.0 * k1 + 5.0 * k2 * t2)
        theta = theta - (radial(theta, k1, k2) - rho) / np.maximum(slope, 0.05)
    return theta


def focal_px(lens: Lens, frame_h: float) -> float:
    """f in pixels per radian: the field of view's edge on the image circle."""
    return lens.radius * frame_h / float(radial(np.float64(math.radians(lens.fov_deg / 2)), lens.k1, lens.k2))


def fov_for_focal(lens: Lens, focal_per_h: float) -> float:
    """The field of view (degrees) that gives ``lens`` the focal length ``focal_per_h`` (f / frame height)."""
    return 2.0 * math.degrees(float(radial_inverse(np.float64(lens.radius / focal_per_h), lens.k1, lens.k2)))


def project(dirs: np.ndarray, lens: Lens, frame_h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World directions (..., 3) -> lens pixel x, y (in the whole frame) and theta (radians), each (...)."""
    d = dirs @ lens_rotation(lens)  # world -> lens: R^T applied to rows
    theta = np.arccos(np.clip(d[..., 2], -1.0, 1.0))
    rxy = np.hypot(d[..., 0], d[..., 1])
    r = focal_px(lens, frame_h) * radial(theta, lens.k1, lens.k2)
    safe = np.where(rxy > 1e-12, rxy, 1.0)
    x = lens.center_x * frame_h + r * d[..., 0] / safe
    y = lens.center_y * frame_h - r * d[..., 1] / safe
    return x, y, theta


def unproject(x: np.ndarray, y: np.ndarray, lens: Lens, frame_h: float) -> tuple[np.ndarray, np.ndarray]:
    """Lens pixel coordinates (...) -> world directions (..., 3) and theta (radians, ...)."""
    dx = np.asarray(x, dtype=np.float64) - lens.center_x * frame_h
    dy = lens.center_y * frame_h - np.asarray(y, dtype=np.float64)
    r = np.hypot(dx, dy)
    theta = radial_inverse(r / focal_px(lens, frame_h), lens.k1, lens.k2)
    s = np.sin(theta) / np.where(r > 1e-12, r, 1.0)
    d = np.stack([dx * s, dy * s, np.cos(theta)], axis=-1)
    return d @ lens_rotation(lens).T, theta


def falloff(theta: np.ndarray, lens: Lens) -> np.ndarray:
    """Relative brightness (...) the lens gives a direction ``theta`` radians off its axis: vignetting modelled as
    1 - (1 - edge_brightness) * (theta / theta_max)^2, theta_max the field of view's edge (1 on the axis)."""
    half = math.radians(lens.fov_deg / 2)
    t = np.minimum(np.asarray(theta, dtype=np.float64), half) / half
    return 1.0 - (1.0 - lens.edge_brightness) * t * t


def seam_axes(lenses: list[Lens]) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (3,) toward the east and the west seam: the sides of lens 0's axis where the lenses meet.

    East is 90 deg to the right of lens 0's axis (yaw +90 for a lens at yaw 0), west 90 deg to its left;
    the seam is the great circle halfway between the two axes.
    """
    a0 = lens_rotation(lenses[0])[:, 2]
    a1 = lens_rotation(lenses[1])[:, 2]
    normal = a0 - a1
    normal /= max(float(np.linalg.norm(normal)), 1e-12)
    east = np.cross(np.array([0.0, 1.0, 0.0]), normal)  # up x forward = right
    if np.linalg.norm(east) < 1e-6:  # lenses looking up and down: any horizontal direction will do
        east = np.array([1.0, 0.0, 0.0])
    east /= np.linalg.norm(east)
    return east, -east
