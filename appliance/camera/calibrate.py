"""Calibrate a dual-fisheye profile on real frames: make the two lenses agree where both see.

1. Each lens's image circle: rays cast from the profile's center to the outermost bright point, a
   robust circle fit to those points (``detect_circle``), the median over the frames.
2. Features where the lenses overlap: each lens's view of each seam rendered as a small equirect
   patch, SIFT matches between the two lenses' patches (ratio test), every match taken back to the
   pixels it came from in the frame, so that the data do not depend on the profile being fitted.
3. A robust least-squares fit (``scipy.optimize.least_squares``, soft-L1 loss, then outliers dropped)
   of the angle between the two rays of every match, over all frames: one focal length for both lenses
   (free, the two drift apart), lens 1's yaw, pitch and roll. Lens 0 fixes the world frame. Matches
   below the horizon (the floor, the holder: near, so with parallax) weigh less; k1 and k2 stay as the
   profile has them (the overlap alone cannot fix them).
4. The lenses' fall-off where the overlap shows one (``seam.fit_falloff``), then an exposure gain per
   lens and channel from the overlap (``seam.exposure_gains``).

Held out: the overlap is cut along each seam into bands of pitch (``sector_fold``: 5 deg wide,
alternate bands). The feature fit (step 3) and the gradient refinement (``refine_on_gradients``) see
only the fitted bands: their matches, their gradients. The result is judged in the held-out bands,
which the fit never saw: the median ray angle of the matches there, and the gradient alignment there
(``seam.seam_misalignment`` on those rows: the best shift, and the correlation at zero shift). The fit
is kept only where both held-out figures (ray angle, shift) are at least as good as the start's;
otherwise the start is. The whole-band seam figure is reported too, but half of it is in-sample.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares, minimize

from ..errors import SourceError
from .checks import check_frame
from .lens import focal_px, fov_for_focal, project, unproject
from .profiles import Profile
from .seam import (
    FALLOFF_MIN,
    PitchFilter,
    exposure_gains,
    fit_falloff,
    lens_view,
    overlap_half_deg,
    patch_directions,
    seam_correlation,
    seam_misalignment,
    seam_yaws_deg,
)

#: fewest matches (all seams, all frames) a fit is made from: fewer means a blank or featureless overlap
MIN_MATCHES = 20
#: what a seam that cannot be measured counts as when comparing profiles (degrees)
UNMEASURED_DEG = 10.0


# -- image circles ------------------------------------------------------------------------------------


def detect_circle(
    grey: np.ndarray, x_range: tuple[float, float], guess: tuple[float, float, float], rays: int = 360
) -> tuple[float, float, float]:
    """Image circle (cx, cy, r) in pixels of the lens whose picture lies in columns ``x_range`` of ``grey`` (H, W).

    From ``guess`` (cx, cy, r), rays are cast outward to the outermost point brighter than a fifth of the
    disc's median (and than 18 grey levels); rays that reach the frame's or the half's edge still bright
    are left out (the circle is cut there). A circle is fitted to the rest, robustly (soft-L1, 1 px).
    """
    h, w = grey.shape
    g = cv2.GaussianBlur(grey.astype(np.float32), (5, 5), 0)
    cx, cy, r = guess
    x_lo, x_hi = x_range
    yy, xx = np.mgrid[0:h, int(x_lo) : int(x_hi)]
    inner = np.hypot(xx + 0.5 - cx, yy + 0.5 - cy) < 0.8 * r
    if not inner.any():
        raise SourceError("no image circle: the profile's lens center lies outside the frame")
    level = max(18.0, 0.2 * float(np.median(g[:, int(x_lo) : int(x_hi)][inner])))
    angles = np.linspace(0, 2 * np.pi, rays, endpoint=False)
    rho = np.arange(0.4 * r, 1.6 * r, 0.5)
    px = cx + np.cos(angles)[:, None] * rho[None, :]
    py = cy + np.sin(angles)[:, None] * rho[None, :]
    inside = (px >= x_lo + 1) & (px < x_hi - 1) & (py >= 1) & (py < h - 1)
    vals = cv2.remap(g, (px - 0.5).astype(np.float32), (py - 0.5).astype(np.float32), cv2.INTER_LINEAR)
    bright = (vals > level) & inside
    pts = []
    for k in range(rays):
        idx = np.flatnonzero(bright[k])
        if not len(idx):
            continue
        last = idx[-1]
        # still bright at the last sample inside the frame: the circle runs off the frame on this ray
        if last + 1 >= len(rho) or not inside[k, last + 1]:
            continue
        pts.append((px[k, last], py[k, last]))
    if len(pts) < 12:
        raise SourceError(f"no image circle found (only {len(pts)} edge points): a blank frame or the wrong profile")
    p = np.asarray(pts)

    def resid(c):
        return np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) - c[2]

    fit = least_squares(resid, [cx, cy, r], loss="soft_l1", f_scale=1.0)
    n_rays = len(p)
    keep = np.abs(resid(fit.x)) < 3.0  # a bright object at the edge, a flare: not the circle
    if keep.sum() >= 12:
        p = p[keep]
        fit = least_squares(resid, fit.x, loss="soft_l1", f_scale=1.0)
    # a circle is believed only if most rays agree on it: flare or a lit surround blurs the edge
    agree = float(np.mean(np.abs(resid(fit.x)) < 2.0)) * len(p) / n_rays
    if agree < 0.8:
        raise SourceError(f"the image circle's edge is unclear (only {agree:.0%} of the rays agree on one circle)")
    return float(fit.x[0]), float(fit.x[1]), float(fit.x[2])


def detect_circles(frames: list[np.ndarray], profile: Profile, notes: list[str] | None = None) -> Profile:
    """``profile`` with each lens's center and radius from its image circle (median over ``frames``).

    A lens whose circle is found in fewer than half the frames (or far from the profile's: over 8% of the radius away)
    keeps the profile's circle, and ``notes`` says so.
    """
    lenses = [lens.model_dump() for lens in profile.lenses]
    for k, lens in enumerate(profile.lenses):
        found = []
        for f in frames:
            grey = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)
            h, w = grey.shape
            half = w / len(profile.lenses)
            guess = (lens.center_x * h, lens.center_y * h, lens.radius * h)
            try:
                c = detect_circle(grey, (k * half, (k + 1) * half), guess)
            except SourceError:
                continue
            if max(abs(a - b) for a, b in zip(c, guess)) <= 0.08 * guess[2]:
                found.append(c)
        if 2 * len(found) < len(frames):  # a circle seen in a few frames only is flare or noise, not the lens
            if notes is not None:
                notes.append(f"lens {k}: no clear image circle, the profile's is kept")
            continue
        cx, cy, r = np.median(np.asarray(found), axis=0) / frames[0].shape[0]
        lenses[k].update(center_x=float(cx), center_y=float(cy), radius=float(r))
    return Profile(**{**profile.model_dump(), "lenses": lenses})


# -- feature matches in the overlap -------------------------------------------------------------------


@dataclass
class Matches:
    """Matched points of the two lenses, as frame pixels (N, 2) each, with a weight (N,), a seam index (N,) and
    the pitch (N,, degrees) along the seam where the match lies (as the profile that found it puts it)."""

    lens0: np.ndarray
    lens1: np.ndarray
    weight: np.ndarray
    seam: np.ndarray
    pitch: np.ndarray

    def __len__(self) -> int:
        return len(self.weight)

    def subset(self, keep: np.ndarray) -> Matches:
        return Matches(*(getattr(self, n)[keep] for n in _MATCH_FIELDS))

    @staticmethod
    def join(parts: list[Matches]) -> Matches:
        if not parts:
            return Matches(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0, int), np.zeros(0))
        return Matches(*(np.concatenate([getattr(m, n) for m in parts]) for n in _MATCH_FIELDS))


_MATCH_FIELDS = ("lens0", "lens1", "weight", "seam", "pitch")


# -- held-out sectors ---------------------------------------------------------------------------------

#: the overlap is cut along the seams into bands of pitch this wide; alternate bands are fitted and held out
SECTOR_DEG = 5.0
#: what lies this close to a band's edge counts in neither (a gradient's support, blur and Sobel, spans 0.4 deg)
SECTOR_GUARD_DEG = 0.5
#: fewest matches (all seams, all frames) in the fitted bands a fit is made from, and in the held-out bands
MIN_FITTED = 8
MIN_HELD_OUT = 6
#: how much further apart (median, degrees) the gradient refinement may move the fitted matches' rays and be kept
REFINE_SLACK_DEG = 0.05


def sector_fold(pitch_deg: np.ndarray) -> np.ndarray:
    """(...) int: 0 for a pitch in a fitted band, 1 in a held-out band, -1 within the guard of a band's edge.

    Bands are SECTOR_DEG wide from the pole, so that the horizon is an edge: [-5, 0) is fitted, [0, 5) held out.
    A scene point lies in the same band in every frame of a fixed camera, so no frame leaks it across.
    """
    p = np.asarray(pitch_deg, dtype=np.float64) + 90.0
    band = np.floor(p / SECTOR_DEG)
    into = p - band * SECTOR_DEG
    guard = (into < SECTOR_GUARD_DEG) | (into > SECTOR_DEG - SECTOR_GUARD_DEG)
    return np.where(guard, -1, (band % 2).astype(int))


def fitted_band(pitch_deg: np.ndarray) -> np.ndarray:
    """The pitches the fit may use (``seam.PitchFilter``)."""
    return sector_fold(pitch_deg) == 0


def held_out_band(pitch_deg: np.ndarray) -> np.ndarray:
    """The pitches only the held-out figures read (``seam.PitchFilter``)."""
    return sector_fold(pitch_deg) == 1


def _far_weight(pitch_deg: np.ndarray) -> np.ndarray:
    """Weight of a match by its elevation: below the horizon the scene is nearer (floor, holder), with parallax."""
    below = np.clip(-pitch_deg - 10.0, 0.0, None)
    return 1.0 / (1.0 + (below / 20.0) ** 2)


def match_overlap(
    frame: np.ndarray, profile: Profile, res_deg: float = 0.1, search_deg: float = 6.0, pitch_half_deg: float = 70.0
) -> Matches:
    """SIFT matches between the two lenses' views of each seam of ``frame`` (H, W, 3), as frame pixels.

    Each lens's patch reaches ``search_deg`` beyond the overlap the profile claims, so that a profile
    several degrees off still shows both lenses' pictures of the same things.
    """
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
    h = grey.shape[0]
    sift = cv2.SIFT.create(nfeatures=1500, contrastThreshold=0.02)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    yaw_half = overlap_half_deg(profile) + search_deg
    parts = []
    for s, yaw in enumerate(seam_yaws_deg(profile)):
        dirs = patch_directions(yaw, yaw_half, pitch_half_deg, res_deg)
        feats = []
        for k in range(2):
            img, valid = lens_view(grey, profile, k, dirs, margin_deg=-search_deg)
            mask = cv2.erode(valid.astype(np.uint8), np.ones((9, 9), np.uint8))  # no corners on the circle's edge
            kp, desc = sift.detectAndCompute(np.clip(img, 0, 255).astype(np.uint8), mask)
            feats.append((kp, desc))
        (kp0, d0), (kp1, d1) = feats
        if d0 is None or d1 is None or len(kp0) < 2 or len(kp1) < 2:
            continue
        good = [m for m, n in (p for p in matcher.knnMatch(d0, d1, k=2) if len(p) == 2) if m.distance < 0.75 * n.distance]
        if not good:
            continue
        uv0 = np.array([kp0[m.queryIdx].pt for m in good])
        uv1 = np.array([kp1[m.trainIdx].pt for m in good])
        pts = []
        for k, uv in enumerate((uv0, uv1)):
            # keypoint (u, v), pixel centers at integers -> patch direction -> that lens's frame pixel
            yaw_d = np.radians(yaw - yaw_half + (uv[:, 0] + 0.5) * res_deg)
            pitch_d = np.radians(pitch_half_deg - (uv[:, 1] + 0.5) * res_deg)
            d = np.stack([np.cos(pitch_d) * np.sin(yaw_d), np.sin(pitch_d), np.cos(pitch_d) * np.cos(yaw_d)], axis=-1)
            x, y, _ = project(d, profile.lenses[k], h)
            pts.append((np.stack([x, y], axis=-1), np.degrees(pitch_d)))
        near = np.abs(uv0 - uv1).max(axis=1) * res_deg < 2 * search_deg  # a match across the patch is a false one
        pitch = 0.5 * (pts[0][1] + pts[1][1])
        weight = _far_weight(pitch)
        parts.append(Matches(pts[0][0][near], pts[1][0][near], weight[near], np.full(int(near.sum()), s), pitch[near]))
    return Matches.join(parts)


# -- the fit ------------------------------------------------------------------------------------------


def _with_params(start: Profile, x: np.ndarray, frame_h: float) -> Profile:
    """``start`` with one focal length x[0] (f / frame height) and lens 1's yaw, pitch, roll x[1:4]."""
    lenses = [lens.model_dump() for lens in start.lenses]
    for k, lens in enumerate(start.lenses):
        lenses[k]["fov_deg"] = fov_for_focal(lens, float(x[0]))
    lenses[1].update(yaw_deg=float(x[1]), pitch_deg=float(x[2]), roll_deg=float(x[3]))
    return Profile(**{**start.model_dump(), "lenses": lenses})


def ray_angles_deg(matches: Matches, profile: Profile, frame_h: float) -> np.ndarray:
    """(N,) angle in degrees between the two rays of every match under ``profile``."""
    d0, _ = unproject(matches.lens0[:, 0], matches.lens0[:, 1], profile.lenses[0], frame_h)
    d1, _ = unproject(matches.lens1[:, 0], matches.lens1[:, 1], profile.lenses[1], frame_h)
    return np.degrees(np.arccos(np.clip(np.sum(d0 * d1, axis=-1), -1.0, 1.0)))


def fit_lenses(matches: Matches, start: Profile, frame_h: float) -> tuple[Profile, np.ndarray]:
    """(fitted profile, inlier mask (N,)) from ``matches``: shared focal length, lens 1's rotation."""
    l1 = start.lenses[1]
    x0 = np.array([focal_px(start.lenses[0], 1.0), l1.yaw_deg, l1.pitch_deg, l1.roll_deg])
    sw = np.sqrt(matches.weight)[:, None]

    def residuals(x, use):
        try:
            p = _with_params(start, x, frame_h)
        except ValueError:  # a field of view out of range: far from any answer
            return np.full(3 * int(use.sum()), 1e3)
        d0, _ = unproject(matches.lens0[use, 0], matches.lens0[use, 1], p.lenses[0], frame_h)
        d1, _ = unproject(matches.lens1[use, 0], matches.lens1[use, 1], p.lenses[1], frame_h)
        return (np.degrees(d0 - d1) * sw[use]).ravel()  # chord ~ angle for small angles, in degrees

    scale = np.array([0.02, 1.0, 1.0, 1.0])  # one step of each: 2% of f, a degree
    use = np.ones(len(matches), bool)
    x = x0
    # a wide loss first (the start may be degrees off), then a tight one on what agrees
    for f_scale, cut in ((2.0, 3.0), (0.3, 1.0), (0.1, 0.5)):
        x = least_squares(residuals, x, args=(use,), loss="soft_l1", f_scale=f_scale, x_scale=scale, max_nfev=200).x
        err = ray_angles_deg(matches, _with_params(start, x, frame_h), frame_h)
        new_use = err < max(cut, 3.0 * float(np.median(err)))
        if new_use.sum() < MIN_FITTED:
            break
        use = new_use
    return _with_params(start, x, frame_h), use


def refine_on_gradients(frames: list[np.ndarray], start: Profile, max_evals: int = 120, pitch_keep: PitchFilter | None = None) -> Profile:
    """``start`` moved (shared focal length, lens 1's rotation) to maximise the seams' gradient correlation
    (in the bands of pitch ``pitch_keep`` keeps, all without one).

    What features leave: a seam with few matches, or matches spread unevenly along it. Powell's
    method, a few tenths of a degree around the feature fit.
    """
    h = float(frames[0].shape[0])
    l1 = start.lenses[1]
    x0 = np.array([focal_px(start.lenses[0], 1.0), l1.yaw_deg, l1.pitch_deg, l1.roll_deg])
    steps = np.array([0.004 * x0[0], 0.2, 0.2, 0.2])  # 0.4% of f, 0.2 deg

    def cost(z):
        try:
            p = _with_params(start, x0 + z * steps, h)
        except ValueError:
            return 10.0
        return -float(np.mean([np.mean(seam_correlation(f, p, pitch_keep=pitch_keep)) for f in frames]))

    res = minimize(cost, np.zeros(4), method="Powell", options={"maxfev": max_evals, "xtol": 0.05, "ftol": 1e-4})
    return _with_params(start, x0 + res.x * steps, h)


# -- the whole calibration ----------------------------------------------------------------------------


@dataclass
class SeamFigures:
    """How the two lenses agree at the [east, west] seam, averaged over the frames (unmeasurable frames left out)."""

    shift_deg: list[float]  # the shift (degrees) that best aligns their gradients: nan where no frame has texture
    zero_corr: list[float]  # the gradients' NCC where the profile puts them (no shift), -1..1


def seam_figures(frames: list[np.ndarray], profile: Profile, pitch_keep: PitchFilter | None = None) -> SeamFigures:
    """``seam.seam_misalignment`` over ``frames``, in the bands of pitch ``pitch_keep`` keeps (all without one)."""
    per = [seam_misalignment(f, profile, pitch_keep=pitch_keep) for f in frames]

    def mean(values: list[float]) -> float:
        ok = [v for v in values if math.isfinite(v)]
        return float(np.mean(ok)) if ok else math.nan

    return SeamFigures(
        [mean([p[s].degrees for p in per]) for s in range(2)],
        [mean([p[s].zero_score for p in per]) for s in range(2)],
    )


def measure(frames: list[np.ndarray], profile: Profile, pitch_keep: PitchFilter | None = None) -> list[float]:
    """[east, west] seam misalignment (degrees) averaged over the frames; unmeasurable frames left out."""
    return seam_figures(frames, profile, pitch_keep).shift_deg


@dataclass
class CalibrationResult:
    """What ``calibrate`` found; seam figures are [east, west], averaged over the frames.

    The fit sees only the fitted bands of the overlap (``sector_fold``): its feature matches there and,
    in the refinement, the gradients there. The ``held_out_*`` figures are read in the other bands,
    which the fit never saw; the whole band (``before_deg`` / ``after_deg``, what the daemon's live
    check measures) is half in-sample.
    """

    profile: Profile  # the start, or the fit where the held-out figures are at least as good as the start's
    start: Profile
    before_deg: list[float]  # seam misalignment over the whole band (half of it fitted): the start
    after_deg: list[float]  # the same, the fit (whether kept or not)
    improved: bool  # the fit is kept (``profile`` is the fit)
    matches: int  # all matches; the fitted and the held-out bands' are ``fit_matches`` and ``held_out_matches``
    inliers: int  # fitted matches the fit kept
    ray_error_before_deg: float  # median angle between the rays of the fitted matches (in-sample): the start
    ray_error_after_deg: float  # the same, the fit
    held_out_before_deg: list[float]  # seam misalignment in the held-out bands: the start
    held_out_after_deg: list[float]  # the same, the fit
    held_out_corr_before: list[float]  # zero-shift gradient correlation in the held-out bands: the start
    held_out_corr_after: list[float]
    held_out_ray_before_deg: float  # median angle between the rays of the held-out matches: the start
    held_out_ray_after_deg: float
    fit_matches: int
    held_out_matches: int
    reason: str  # why ``profile`` is the fit or the start
    seconds: float
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        """The figures as plain JSON-able values (nan as None)."""

        def clean(v):
            if isinstance(v, list):
                return [clean(x) for x in v]
            return None if isinstance(v, float) and not math.isfinite(v) else (round(v, 4) if isinstance(v, float) else v)

        keys = [k for k in self.__dataclass_fields__ if k not in ("profile", "start")]
        return {k: clean(getattr(self, k)) for k in keys}


def _total(deg: list[float]) -> float:
    return float(sum(UNMEASURED_DEG if not math.isfinite(v) else v for v in deg))


def _median_ray_deg(matches: Matches, profile: Profile, frame_h: float) -> float:
    return float(np.median(ray_angles_deg(matches, profile, frame_h))) if len(matches) else math.nan


def calibrate(
    start: Profile, frames: list[np.ndarray], circles: bool = True, refine: bool = True, exposure: bool = True
) -> CalibrationResult:
    """Fit ``start`` (a dual-fisheye profile) to ``frames`` (dual-fisheye BGR images of one camera).

    Raises SourceError on frames the profile cannot describe (aspect), blank frames and an overlap with
    too few features to fit anything. The fit uses the fitted bands of the overlap only; ``result.profile``
    is the fit where, in the held-out bands, both its seam misalignment (summed over the seams) and its
    feature residual are at least as good as the start's, and ``start`` otherwise (``improved`` False).
    """
    t0 = time.perf_counter()
    _check_inputs(start, frames)
    h = float(frames[0].shape[0])
    notes: list[str] = []
    before = measure(frames, start)
    held_before = seam_figures(frames, start, held_out_band)
    base = detect_circles(frames, start, notes) if circles else start
    matches = Matches.join([match_overlap(f, base) for f in frames])
    if len(matches) < MIN_MATCHES:
        raise SourceError(
            f"only {len(matches)} feature matches where the lenses overlap (at least {MIN_MATCHES}): featureless or blank input"
        )
    fold = sector_fold(matches.pitch)
    fit_m, held_m = matches.subset(fold == 0), matches.subset(fold == 1)
    if len(fit_m) < MIN_FITTED or len(held_m) < MIN_HELD_OUT:
        raise SourceError(
            f"only {len(fit_m)} feature matches in the fitted bands of the overlap and {len(held_m)} in the held-out ones "
            f"(at least {MIN_FITTED} and {MIN_HELD_OUT}): featureless or blank input"
        )
    fitted, inliers = fit_lenses(fit_m, base, h)
    if refine:
        fitted = _refined(frames, fitted, fit_m, notes)
    if exposure:
        fitted = _with_falloff(frames, fitted, notes)
        gains = exposure_gains(frames, fitted)
        fitted = Profile(**{**fitted.model_dump(), "lenses": [{**ln.model_dump(), **_rounded(g)} for ln, g in zip(fitted.lenses, gains)]})
    after = measure(frames, fitted)
    held_after = seam_figures(frames, fitted, held_out_band)
    ray = [_median_ray_deg(m, p, h) for m in (fit_m, held_m) for p in (start, fitted)]
    seams = (_total(held_after.shift_deg), _total(held_before.shift_deg))
    seams_ok, rays_ok = seams[0] <= seams[1], ray[3] <= ray[2]
    improved = seams_ok and rays_ok
    figures = (
        f"held-out seam misalignment {seams[0]:.2f} deg over both seams against {seams[1]:.2f}, "
        f"held-out feature residual {ray[3]:.2f} deg against {ray[2]:.2f}"
    )
    if improved:
        reason = f"the fit is at least as good as the start on data it was not fitted on ({figures})"
    else:
        worse = " and ".join(w for w, ok in (("seam misalignment", seams_ok), ("feature residual", rays_ok)) if not ok)
        reason = f"the fit's held-out {worse} {'is' if seams_ok or rays_ok else 'are'} worse than the start's ({figures})"
    best = fitted if improved else start
    best = best.model_copy(update={"seam_residual_deg": [round(v, 3) for v in (after if improved else before)]})
    return CalibrationResult(
        profile=best,
        start=start,
        before_deg=before,
        after_deg=after,
        improved=improved,
        matches=len(matches),
        inliers=int(inliers.sum()),
        ray_error_before_deg=ray[0],
        ray_error_after_deg=ray[1],
        held_out_before_deg=held_before.shift_deg,
        held_out_after_deg=held_after.shift_deg,
        held_out_corr_before=held_before.zero_corr,
        held_out_corr_after=held_after.zero_corr,
        held_out_ray_before_deg=ray[2],
        held_out_ray_after_deg=ray[3],
        fit_matches=len(fit_m),
        held_out_matches=len(held_m),
        reason=reason,
        seconds=time.perf_counter() - t0,
        notes=notes,
    )


def _check_inputs(start: Profile, frames: list[np.ndarray]) -> None:
    """SourceError unless ``start`` is a dual-fisheye profile and every one of ``frames`` (at least one) fits it."""
    if start.layout != "dual_fisheye":
        raise SourceError(f"profile {start.name} is {start.layout}: only dual-fisheye profiles can be calibrated")
    if not frames:
        raise SourceError("no frames to calibrate on")
    for k, f in enumerate(frames):
        try:
            check_frame(f, start)
        except SourceError as exc:
            raise SourceError(f"frame {k}: {exc}; nothing calibrated") from None


def _refined(frames: list[np.ndarray], fitted: Profile, fit_m: Matches, notes: list[str]) -> Profile:
    """``fitted`` refined on the overlap's gradients, where that improves the fitted bands without moving the fitted
    matches apart; else ``fitted``, with a note saying why."""
    h = float(frames[0].shape[0])
    # three frames say as much about the gradients as ten (the camera is the same), at a third of the cost
    refined = refine_on_gradients(frames[:: max(1, len(frames) // 3)][:3], fitted, pitch_keep=fitted_band)
    # judged on the fitted bands only (the held-out ones stay unseen): the gradients must agree better, and the
    # matches must not disagree more (gradients alone follow a near object's parallax: the holder, say)
    spread = [_median_ray_deg(fit_m, p, h) for p in (fitted, refined)]
    if _total(measure(frames, refined, fitted_band)) >= _total(measure(frames, fitted, fitted_band)):
        notes.append("the gradient refinement did not improve the feature fit: left out")
        return fitted
    if spread[1] > spread[0] + REFINE_SLACK_DEG:
        notes.append(f"the gradient refinement moved the fitted matches apart ({spread[0]:.2f} -> {spread[1]:.2f} deg median): left out")
        return fitted
    return refined


def _with_falloff(frames: list[np.ndarray], profile: Profile, notes: list[str]) -> Profile:
    """``profile`` with the lenses' vignetting the overlap shows (``seam.fit_falloff``) compensated, or none where it shows none."""
    edge = fit_falloff(frames, profile)
    if edge is None:
        notes.append("the overlap is too narrow or too dark to tell the lenses' fall-off: left as it was")
        return profile
    if edge > 1.0 - FALLOFF_MIN:
        lenses = [{**ln.model_dump(), "edge_brightness": 1.0} for ln in profile.lenses]
        return Profile(**{**profile.model_dump(), "lenses": lenses, "compensate_falloff": False})
    notes.append(f"fall-off: the lenses' edges are {edge:.2f} as bright as their centres; compensated")
    lenses = [{**ln.model_dump(), "edge_brightness": round(edge, 4)} for ln in profile.lenses]
    return Profile(**{**profile.model_dump(), "lenses": lenses, "compensate_falloff": True})


def _rounded(gains: dict) -> dict:
    return {k: tuple(round(float(v), 4) for v in vals) for k, vals in gains.items()}


def profile_toml(profile: Profile) -> str:
    """A profile as TOML text (the format of the shipped camera/profiles/*.toml), written by a TOML library."""
    import tomli_w

    data = profile.model_dump()
    for lens in data["lenses"]:  # six decimals: far below what a lens fit resolves
        for key, value in lens.items():
            if isinstance(value, float):
                lens[key] = round(value, 6)
            elif isinstance(value, tuple):
                lens[key] = [round(v, 6) for v in value]
    return tomli_w.dumps(data)
