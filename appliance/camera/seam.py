"""Where the two lenses meet: how well they agree there, their exposure, and where the blend seam goes.

Pure functions of a dual-fisheye frame and its profile (``camera.profiles``):

* ``lens_view`` renders what one lens sees of a set of world directions, with a mask of the pixels
  it really sees (inside its field of view, in its own half of the frame, not black);
* ``seam_misalignment`` / ``seam_agreement``: the shift (degrees) that best aligns the two lenses'
  gradients in the overlap, at the east seam (90 deg right of lens 0's axis) and the west seam;
* ``exposure_gains`` / ``exposure_step``: a gain per lens and channel from the overlap, and the
  brightness step that is left across each seam; ``fit_falloff``: the lenses' vignetting, from how
  the two lenses' brightness ratio changes across the overlap;
* ``place_seams``: how far to move each seam within the overlap so that it runs clear of people's boxes.

Seam patches are small equirect grids around a seam: columns are yaw, rows pitch, ``res_deg`` apart.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from .lens import falloff, project, seam_axes
from .profiles import Profile

#: a pixel darker than this (0-255 grey) is outside the image circle or a dead area: it never counts
BLACK_LEVEL = 12.0
#: pixels this bright are clipped: their ratio says nothing about exposure
SATURATED = 245.0
#: which pitches (degrees, an array) of a seam band count: a bool array of the same shape
PitchFilter = Callable[[np.ndarray], np.ndarray]


def seam_yaws_deg(profile: Profile) -> tuple[float, float]:
    """World yaw (degrees) of the east and the west seam on the horizon."""
    east, west = seam_axes(profile.lenses)
    return math.degrees(math.atan2(east[0], east[2])), math.degrees(math.atan2(west[0], west[2]))


def overlap_half_deg(profile: Profile) -> float:
    """Half the width (degrees) of the band both lenses see, on the horizon."""
    a, b = profile.lenses
    return max(0.0, (a.fov_deg / 2 + b.fov_deg / 2 - 180.0) / 2)


def patch_directions(center_yaw_deg: float, yaw_half_deg: float, pitch_half_deg: float, res_deg: float) -> np.ndarray:
    """(rows, cols, 3) world directions of an equirect patch centred on (center_yaw, 0), ``res_deg`` apart."""
    cols = int(round(2 * yaw_half_deg / res_deg))
    rows = int(round(2 * pitch_half_deg / res_deg))
    yaw = np.radians(center_yaw_deg - yaw_half_deg + (np.arange(cols) + 0.5) * res_deg)
    pitch = np.radians(pitch_half_deg - (np.arange(rows) + 0.5) * res_deg)
    cp = np.cos(pitch)[:, None]
    return np.stack([cp * np.sin(yaw)[None, :], np.broadcast_to(np.sin(pitch)[:, None], (rows, cols)), cp * np.cos(yaw)[None, :]], axis=-1)


def lens_view(frame: np.ndarray, profile: Profile, k: int, dirs: np.ndarray, margin_deg: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """What lens ``k`` sees of ``dirs`` (rows, cols, 3): (rows, cols[, C]) float32 image and (rows, cols) bool mask.

    The mask holds the pixels the lens really sees: ``margin_deg`` inside its field of view, inside its
    own half of the frame (side by side lenses) and not black.
    """
    h, w = frame.shape[:2]
    lens = profile.lenses[k]
    x, y, theta = project(dirs, lens, h)
    img = cv2.remap(frame, (x - 0.5).astype(np.float32), (y - 0.5).astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    half_w = w / len(profile.lenses)
    valid = (theta < math.radians(lens.fov_deg / 2 - margin_deg)) & (x >= k * half_w) & (x < (k + 1) * half_w) & (y >= 0) & (y < h)
    grey = img if img.ndim == 2 else img.mean(axis=2)
    valid &= grey > BLACK_LEVEL
    return img.astype(np.float32), valid


def _gradient(grey: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradient magnitude of a blurred grey patch, zero where the mask (eroded past the edge's own gradient) is off."""
    g = cv2.GaussianBlur(grey, (0, 0), 1.0)
    mag = cv2.magnitude(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
    inner = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    return np.where(inner, mag, 0.0).astype(np.float32), inner


def masked_ncc(image: np.ndarray, image_mask: np.ndarray, templ: np.ndarray, templ_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zero-mean normalised cross-correlation of ``templ`` over ``image`` counting only pixels both masks hold.

    Shapes: image (H, W), templ (h, w) float32; returns the NCC map and the overlap count, both
    (H - h + 1, W - w + 1). Six plain correlations (what ``cv2.matchTemplate`` computes fast) give
    every sum the masked formula needs.
    """
    mi, mt = image_mask.astype(np.float32), templ_mask.astype(np.float32)
    i, t = image * mi, templ * mt

    def corr(a, b):
        return cv2.matchTemplate(a, b, cv2.TM_CCORR).astype(np.float64)

    n = corr(mi, mt)
    st, si = corr(mi, t), corr(i, mt)
    stt, sii, sti = corr(mi, t * t), corr(i * i, mt), corr(i, t)
    nn = np.maximum(n, 1.0)
    num = sti - st * si / nn
    den = np.sqrt(np.maximum(stt - st * st / nn, 0.0) * np.maximum(sii - si * si / nn, 0.0))
    return np.where(den > 1e-9, num / np.maximum(den, 1e-9), 0.0), n


@dataclass(frozen=True)
class SeamShift:
    """How far lens 1's picture of a seam lies from lens 0's (degrees: + is right / up), and how sure that is."""

    yaw_deg: float
    pitch_deg: float
    score: float  # peak NCC of the gradients, 0..1; nan shifts when the overlap has no texture
    zero_score: float = math.nan  # NCC of the gradients where the profile puts them (no shift)

    @property
    def degrees(self) -> float:
        return math.hypot(self.yaw_deg, self.pitch_deg)


def _subpixel(ncc: np.ndarray, r: int, c: int) -> tuple[float, float]:
    """Parabola through the peak and its neighbours, in rows and columns."""

    def vertex(a: float, b: float, cc: float) -> float:
        d = a - 2 * b + cc
        return 0.0 if abs(d) < 1e-12 else float(np.clip(0.5 * (a - cc) / d, -0.5, 0.5))

    dr = vertex(ncc[r - 1, c], ncc[r, c], ncc[r + 1, c]) if 0 < r < ncc.shape[0] - 1 else 0.0
    dc = vertex(ncc[r, c - 1], ncc[r, c], ncc[r, c + 1]) if 0 < c < ncc.shape[1] - 1 else 0.0
    return r + dr, c + dc


def seam_misalignment(
    frame: np.ndarray,
    profile: Profile,
    search_deg: float = 12.0,
    pitch_half_deg: float = 45.0,
    res_deg: float = 0.1,
    min_score: float = 0.2,
    pitch_keep: PitchFilter | None = None,
) -> list[SeamShift]:
    """[east, west] shifts that best align lens 1's gradients to lens 0's in the overlap of ``frame`` (H, W, 3).

    The template is lens 0's view of the overlap (at most 3 deg either side of the seam, pitch within
    ``pitch_half_deg``; with ``pitch_keep``, only the rows whose pitch it keeps); it is searched for in lens
    1's view ``search_deg`` around, by masked NCC of gradient magnitudes (exposure does not move the peak;
    black pixels never count).
    """
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
    tw = float(np.clip(overlap_half_deg(profile) - 0.5, 1.0, 3.0))
    out = []
    for yaw in seam_yaws_deg(profile):
        big = patch_directions(yaw, tw + search_deg, pitch_half_deg + search_deg, res_deg)
        small = patch_directions(yaw, tw, pitch_half_deg, res_deg)
        g0, m0 = _gradient(*lens_view(grey, profile, 0, small))
        g1, m1 = _gradient(*lens_view(grey, profile, 1, big))
        rows = _kept_rows(pitch_half_deg, res_deg, m0.shape[0], pitch_keep)
        m0 &= rows[:, None]
        if m0.sum() < 0.2 * rows.sum() * m0.shape[1]:
            out.append(SeamShift(math.nan, math.nan, 0.0))
            continue
        ncc, n = masked_ncc(g1, m1, g0, m0)
        ncc = np.where(n >= 0.35 * m0.sum(), ncc, -1.0)  # shifts that keep too little of the template say nothing
        # zero shift: the template sits search_deg / res_deg cells in; rows run down (pitch falls)
        zero = search_deg / res_deg
        z = int(round(zero))
        zero_score = float(ncc[z, z]) if n[z, z] > 100 else math.nan
        r, c = np.unravel_index(int(np.argmax(ncc)), ncc.shape)
        score = float(ncc[r, c])
        if score < min_score:
            out.append(SeamShift(math.nan, math.nan, max(score, 0.0), zero_score))
            continue
        rr, cc = _subpixel(ncc, int(r), int(c))
        out.append(SeamShift((cc - zero) * res_deg, -(rr - zero) * res_deg, score, zero_score))
    return out


def _kept_rows(pitch_half_deg: float, res_deg: float, rows: int, pitch_keep: PitchFilter | None) -> np.ndarray:
    """(rows,) bool: the rows of a seam patch (``patch_directions``' pitches) that ``pitch_keep`` keeps (all without one)."""
    if pitch_keep is None:
        return np.ones(rows, bool)
    return np.asarray(pitch_keep(pitch_half_deg - (np.arange(rows) + 0.5) * res_deg), bool)


def seam_correlation(
    frame: np.ndarray, profile: Profile, pitch_half_deg: float = 45.0, res_deg: float = 0.1, pitch_keep: PitchFilter | None = None
) -> list[float]:
    """[east, west] NCC (-1..1) of the two lenses' gradient magnitudes in the overlap, as the profile puts them.

    Smooth in the profile's parameters (what a local refinement climbs); 0 where the overlap is empty.
    With ``pitch_keep``, only the rows whose pitch it keeps count.
    """
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
    tw = float(np.clip(overlap_half_deg(profile) - 0.5, 1.0, 3.0))
    out = []
    for yaw in seam_yaws_deg(profile):
        dirs = patch_directions(yaw, tw, pitch_half_deg, res_deg)
        g0, m0 = _gradient(*lens_view(grey, profile, 0, dirs))
        m0 &= _kept_rows(pitch_half_deg, res_deg, m0.shape[0], pitch_keep)[:, None]
        g1, m1 = _gradient(*lens_view(grey, profile, 1, dirs))
        ncc, n = masked_ncc(g1, m1, g0, m0)
        out.append(float(ncc[0, 0]) if n[0, 0] > 100 else 0.0)
    return out


def seam_agreement(frame: np.ndarray, profile: Profile) -> list[float]:
    """[east, west] misalignment in degrees between the two lenses (nan where the overlap has no texture)."""
    return [s.degrees for s in seam_misalignment(frame, profile)]


# -- exposure -----------------------------------------------------------------------------------------


def _overlap_pairs(frame: np.ndarray, profile: Profile, res_deg: float = 0.25, pitch_half_deg: float = 60.0, with_theta: bool = False):
    """Per seam: both lenses' colour (N, C) where both see the same direction, clipped pixels left out; with
    the profile's ``compensate_falloff``, as the stitcher sees them (vignetting undone). ``with_theta``:
    also each pixel's angle (radians) from either lens's axis, (N,) each."""
    half = overlap_half_deg(profile)
    pairs = []
    for yaw in seam_yaws_deg(profile):
        dirs = patch_directions(yaw, max(half - 0.5, 0.5), pitch_half_deg, res_deg)
        a, ma = lens_view(frame, profile, 0, dirs)
        b, mb = lens_view(frame, profile, 1, dirs)
        a = cv2.GaussianBlur(a, (0, 0), 1.5)  # what is left of the misalignment and of parallax averages out
        b = cv2.GaussianBlur(b, (0, 0), 1.5)
        a, b = a.reshape(len(ma.ravel()), -1), b.reshape(len(mb.ravel()), -1)
        ok = ma.ravel() & mb.ravel() & (a.max(axis=1) < SATURATED) & (b.max(axis=1) < SATURATED)
        a, b = a[ok], b[ok]
        if not (with_theta or profile.compensate_falloff):
            pairs.append((a, b))
            continue
        thetas = [project(dirs, lens, frame.shape[0])[2].ravel()[ok] for lens in profile.lenses]
        if profile.compensate_falloff:
            a = a / np.maximum(falloff(thetas[0], profile.lenses[0]), 0.1)[:, None]
            b = b / np.maximum(falloff(thetas[1], profile.lenses[1]), 0.1)[:, None]
        pairs.append((a, b, *thetas) if with_theta else (a, b))
    return pairs


#: the smallest vignetting worth correcting: edge brightness above this is left alone
FALLOFF_MIN = 0.03


def fit_falloff(frames: list[np.ndarray], profile: Profile) -> float | None:
    """The edge brightness (brightness at the field of view's edge over the axis's, ``lens.falloff``'s model, one
    for both lenses) that best explains the overlap of ``frames``; None where the overlap cannot tell.

    Across the overlap a direction moves toward one lens's edge and away from the other's, so the ratio of
    the two lenses' brightness there changes with their fall-off; a constant ratio is exposure (a gain per
    seam, fitted with it). Robust least squares on the log ratio of grey levels. Each seam is fitted alone
    too: where both can be read and they disagree by more than FALLOFF_AGREE, it is the scene (flare,
    a near object, light that differs) and not the lenses that the ratio shows, and the answer is None.
    """
    raw = profile.model_copy(update={"compensate_falloff": False})
    halves = [math.radians(lens.fov_deg / 2) for lens in profile.lenses]
    per_seam: list[list[np.ndarray]] = [[], []]  # rows of (log ratio, t0, t1) per seam
    for f in frames:
        for s, (a, b, th0, th1) in enumerate(_overlap_pairs(f, raw, with_theta=True)):
            ga, gb = a.mean(axis=1), b.mean(axis=1)
            ok = (ga > 2 * BLACK_LEVEL) & (gb > 2 * BLACK_LEVEL)
            per_seam[s].append(np.stack([np.log(ga[ok] / gb[ok]), (th0[ok] / halves[0]) ** 2, (th1[ok] / halves[1]) ** 2], axis=1))
    data = [np.concatenate(rows) if rows else np.zeros((0, 3)) for rows in per_seam]
    readable = [d for d in data if _tells_falloff(d)]
    if not readable:
        return None
    if len(readable) == 2:
        alone = [_fit_falloff([d]) for d in readable]
        if abs(alone[0] - alone[1]) > FALLOFF_AGREE:
            return None
    return _fit_falloff(readable)


#: the most two seams' fall-off fits may differ by (in edge brightness) and still be the lenses'
FALLOFF_AGREE = 0.15


def _tells_falloff(d: np.ndarray) -> bool:
    """Enough pixels, spread far enough across the overlap (t0 - t1), for a fall-off to show."""
    if len(d) < 500:
        return False
    spread = d[:, 1] - d[:, 2]
    return float(np.percentile(spread, 95) - np.percentile(spread, 5)) >= 0.02


def _fit_falloff(seams: list[np.ndarray]) -> float:
    """Edge brightness from rows (log ratio, t0, t1), one exposure offset per seam."""
    from scipy.optimize import least_squares

    d = np.concatenate(seams)
    which = np.concatenate([np.full(len(x), i) for i, x in enumerate(seams)])
    r, t0, t1 = d[:, 0], d[:, 1], d[:, 2]

    def residuals(x):
        return x[1:][which] + np.log(1.0 - x[0] * t0) - np.log(1.0 - x[0] * t1) - r

    lower, upper = [0.0] + [-2.0] * len(seams), [0.8] + [2.0] * len(seams)
    fit = least_squares(residuals, np.array([0.1] + [0.0] * len(seams)), bounds=(lower, upper), loss="soft_l1", f_scale=0.05)
    return float(1.0 - fit.x[0])


def side_gain(east_coord: np.ndarray, seam_gains: tuple[float, float]) -> np.ndarray:
    """A lens's seam gain at directions whose dot product with the east seam's axis is ``east_coord`` (...)."""
    east, west = seam_gains
    return (east + west) / 2 + (east - west) / 2 * np.clip(np.asarray(east_coord) / 0.35, -1.0, 1.0)


def exposure_gains(frames: list[np.ndarray], profile: Profile) -> list[dict]:
    """Per lens ``{"gain_bgr": (b, g, r), "seam_gains": (east, west)}`` that equalise the overlap of ``frames``.

    Colour gains from both seams together (geometric mean 1 across the lenses), then a brightness gain per
    seam for what differs from one seam to the other. Measured on the raw frames: the result replaces the
    profile's gains.
    """
    sums = np.zeros((2, 2, 3))  # seam, lens, channel
    for f in frames:
        for s, (a, b) in enumerate(_overlap_pairs(f, profile)):
            if len(a):
                sums[s, 0, : a.shape[1]] += a.sum(axis=0)
                sums[s, 1, : b.shape[1]] += b.sum(axis=0)
    if not sums.any():
        return [{"gain_bgr": lens.gain_bgr, "seam_gains": lens.seam_gains} for lens in profile.lenses]
    total = sums.sum(axis=0)
    ratio = total[1] / np.maximum(total[0], 1e-9)  # raw lens 1 over raw lens 0 (views are of the raw frame)
    g0, g1 = np.sqrt(ratio), 1.0 / np.sqrt(ratio)
    seam0, seam1 = [], []
    for s in range(2):
        r = float((sums[s, 1] * g1).sum() / max(float((sums[s, 0] * g0).sum()), 1e-9)) if sums[s].any() else 1.0
        seam0.append(math.sqrt(r))
        seam1.append(1.0 / math.sqrt(r))
    return [
        {"gain_bgr": tuple(float(v) for v in g0), "seam_gains": tuple(seam0)},
        {"gain_bgr": tuple(float(v) for v in g1), "seam_gains": tuple(seam1)},
    ]


def exposure_step(frame: np.ndarray, profile: Profile) -> list[float]:
    """[east, west] brightness step (grey levels 0-255, lens 0 minus lens 1) across each seam, gains applied."""
    steps = []
    for s, (a, b) in enumerate(_overlap_pairs(frame, profile)):
        if not len(a):
            steps.append(math.nan)
            continue
        g = []
        for lens in profile.lenses:
            side = lens.seam_gains[s]
            g.append(np.asarray(lens.gain_bgr[: a.shape[1]]) * side)
        steps.append(float((a.mean(axis=0) * g[0]).mean() - (b.mean(axis=0) * g[1]).mean()))
    return steps


# -- seam placement -----------------------------------------------------------------------------------


def seam_limit_deg(profile: Profile) -> float:
    """How far (degrees) a seam may move from the middle of the overlap and keep its blend band inside it."""
    return max(0.0, overlap_half_deg(profile) - profile.blend_deg / 2 - 0.25)


def seam_band_yaw(profile: Profile, offsets_deg: tuple[float, float]) -> list[tuple[float, float]]:
    """[east, west] (from, to) yaw in degrees of each seam's blend band, for seam offsets (+: toward lens 1)."""
    bands = []
    east_yaw, west_yaw = seam_yaws_deg(profile)
    half = profile.blend_deg / 2
    # lens 1 lies at larger yaw past the east seam and at smaller yaw past the west seam
    for yaw, sign, off in ((east_yaw, 1.0, offsets_deg[0]), (west_yaw, -1.0, offsets_deg[1])):
        c = yaw + sign * off
        bands.append((c - half, c + half))
    return bands


def place_seams(
    boxes: np.ndarray,
    width: int,
    height: int,
    profile: Profile,
    previous: tuple[float, float] = (0.0, 0.0),
    hold_deg: float = 0.5,
    step_deg: float = 0.25,
) -> tuple[float, float]:
    """Seam offsets (degrees, east and west; + moves a seam toward lens 1) that keep the blend out of people.

    ``boxes`` (N, 4): person boxes in equirect pixels (x, y, w, h) of a (width x height) panorama, x in
    [0, W), x + w > W across the left/right edge. The cost of an offset is the box width (degrees) its blend
    band covers, plus ``hold_deg`` per degree moved from ``previous`` (so that the seam does not jump
    between frames when people stand still) and a little per degree from the middle (the best-calibrated
    place). A seam may move only as far as the overlap lets it (``seam_limit_deg``).
    """
    lim = seam_limit_deg(profile)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    pitch_top = 90.0 - boxes[:, 1] / height * 180.0
    pitch_bottom = 90.0 - (boxes[:, 1] + boxes[:, 3]) / height * 180.0
    # only boxes that reach the horizon band cross the seams where the overlap is (near the poles it narrows)
    near_horizon = (pitch_top > -60.0) & (pitch_bottom < 60.0)
    yaw0 = boxes[near_horizon, 0] / width * 360.0 - 180.0
    yaw1 = yaw0 + boxes[near_horizon, 2] / width * 360.0
    candidates = np.arange(-lim, lim + 1e-9, step_deg) if lim > 0 else np.zeros(1)
    result = []
    for k in range(2):
        costs = []
        for off in candidates:
            offs = (off, 0.0) if k == 0 else (0.0, off)
            a, b = seam_band_yaw(profile, offs)[k]
            covered = 0.0
            for shift in (-360.0, 0.0, 360.0):  # boxes and bands on the circle
                covered += float(np.clip(np.minimum(yaw1 + shift, b) - np.maximum(yaw0 + shift, a), 0.0, None).sum())
            costs.append(covered + hold_deg * abs(off - previous[k]) + 0.01 * abs(off))
        result.append(float(candidates[int(np.argmin(costs))]))
    return result[0], result[1]
