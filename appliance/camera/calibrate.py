"""Refine a dual-fisheye profile from real frames: make the two lenses agree where both see.

Lens 0 fixes the world frame (its center stays; its radius is refined). The
search moves lens 1's image circle (center, radius) and turns it (yaw, pitch, roll) to minimise the mean absolute
difference between what the two lenses show of the band they share.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.optimize import minimize

from .profiles import Profile
from .stitch import equirect_directions, fisheye_project

# Lens 0's center stays put: moving it turns the whole rig, which the shared band cannot see.
PARAMS = [("0", "radius"), ("1", "center_x"), ("1", "center_y"), ("1", "radius"), ("1", "yaw_deg"), ("1", "pitch_deg"), ("1", "roll_deg")]
# search scale of each parameter: fractions of the height for circles, degrees for angles
STEPS = np.array([0.01, 0.01, 0.01, 0.01, 1.0, 1.0, 1.0])


def _with(profile: Profile, x: np.ndarray) -> Profile:
    lenses = [lens.model_dump() for lens in profile.lenses]
    for (k, name), v in zip(PARAMS, x):
        lenses[int(k)][name] = float(v)
    return Profile(**{**profile.model_dump(), "lenses": lenses})


def _vector(profile: Profile) -> np.ndarray:
    return np.array([getattr(profile.lenses[int(k)], name) for k, name in PARAMS], dtype=np.float64)


def shared_band_directions(profile: Profile, width: int = 720, margin_deg: float = 4.0) -> np.ndarray:
    """(N, 3) world directions both lenses see with some margin, from a coarse equirect grid."""
    d = equirect_directions(width, width // 2).reshape(-1, 3)
    keep = np.ones(len(d), dtype=bool)
    for lens in profile.lenses:
        th = fisheye_project(d, lens, 1)[2]
        keep &= th < math.radians(lens.fov_deg / 2 - margin_deg)
    return d[keep]


def disagreement(profile: Profile, frames: list[np.ndarray], dirs: np.ndarray) -> float:
    """Mean absolute difference (0-255) between the lenses' views of ``dirs`` over the frames."""
    h = frames[0].shape[0]
    maps = []
    n = len(dirs)
    cols = 1024  # remap wants both sides under 32767: lay the points out as rows of 1024
    rows = -(-n // cols)
    for lens in profile.lenses:
        x, y, _ = fisheye_project(dirs, lens, h)
        pad = rows * cols - n
        mx = np.concatenate([x - 0.5, np.full(pad, -1.0)]).astype(np.float32).reshape(rows, cols)
        my = np.concatenate([y - 0.5, np.full(pad, -1.0)]).astype(np.float32).reshape(rows, cols)
        maps.append((mx, my))
    total = 0.0
    for f in frames:
        a = cv2.remap(f, *maps[0], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
        b = cv2.remap(f, *maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
        total += float(np.mean(np.abs(a - b).reshape(-1, a.shape[-1])[:n]))
    return total / len(frames)


def calibrate(profile: Profile, frames: list[np.ndarray], max_evals: int = 1500) -> tuple[Profile, float, float]:
    """(refined profile, disagreement before, after). Frames: dual-fisheye BGR images of one camera."""
    if profile.layout != "dual_fisheye":
        raise ValueError("only dual-fisheye profiles can be calibrated")
    small = [cv2.GaussianBlur(f, (5, 5), 0) for f in frames]  # a smoother error surface
    dirs = shared_band_directions(profile)
    x0 = _vector(profile)
    before = disagreement(profile, small, dirs)

    def cost(z):
        try:
            return disagreement(_with(profile, x0 + z * STEPS), small, dirs)
        except ValueError:  # a parameter left its valid range
            return 1e9

    res = minimize(cost, np.zeros(len(x0)), method="Powell", options={"maxfev": max_evals, "xtol": 1e-3, "ftol": 1e-4})
    best = _with(profile, x0 + res.x * STEPS)
    return best, before, disagreement(best, small, dirs)


def profile_toml(profile: Profile) -> str:
    """A profile as TOML text (the format of the shipped camera/profiles/*.toml), written by a TOML library."""
    import tomli_w

    data = profile.model_dump()
    for lens in data["lenses"]:  # six decimals: far below what a lens fit resolves
        for key, value in lens.items():
            if isinstance(value, float):
                lens[key] = round(value, 6)
    return tomli_w.dumps(data)
