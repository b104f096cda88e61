"""The camera's rotation between consecutive equirect frames, from the images alone.

``RotationEstimator.estimate(frame)`` returns R with ``v_cur = R @ v_prev`` for static world directions
(the convention of ``appliance.rotation``), or the identity with ``reliable=False`` and a reason.

Method, per frame:

1. Downscale to a grey work image (default 320 px wide, the input's aspect kept) by exact halvings
   (INTER_LINEAR at a factor of 2 is a 2x2 box filter) and one final area resize if needed.
2. Sparse corners (``cv2.goodFeaturesToTrackWithQuality``) with an absolute corner-strength floor, so a
   blank or blurred frame yields none; they are re-detected only when too few survive tracking, otherwise
   the tracked positions are reused (KLT), which keeps the per-frame cost to the tracking itself.
3. Pyramidal Lucas-Kanade from the previous to the current work image and back (forward-backward check).
   Both images are padded with a wrapped strip on each side, so corners near x = 0 / x = W track across
   the seam; tracked x is mapped back modulo the width.
4. Points beyond the pole limit (|pitch| > 65 deg by default) or inside ``exclude_boxes`` (people, who move
   on their own: the current call's boxes for current positions, the previous call's for previous
   positions) are dropped; the rest become unit vectors.
5. ``fit_rotation_ransac`` (2-point samples, Cauchy-weighted refit on the inliers).

Reliability: the result is declared unreliable (identity) on the first frame, when the work image has
too little texture (blank wall, uniform or heavily blurred frame), when too few points track, when
RANSAC finds too few inliers, when the inlier ratio is too low (the points disagree: "inconsistent
motion"), or when the inliers are bunched in one small patch of the sphere (the rotation about that
direction is then not determined).

Phase correlation fallback: a pure yaw turn is a circular shift of the panorama, so
``cv2.phaseCorrelate`` of the central band (|pitch| <= 30 deg, a vertical Hann window; none horizontally,
where the image is periodic) measures it. It is used only when too few features track although the frames
have texture (the exclude boxes are filled with grey first); its result, a pure yaw, is accepted only with
a clear peak, no vertical shift, and local shifts (8 tiles of the band) that agree, which rejects turns
with more than about 0.5 deg of pitch or roll; it is reported with ``method="phase"``. On texture with
vertical edges only (stripes) vertical motion cannot be seen (the aperture problem), so there a pitch can
pass for a pure yaw.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..rotation import fit_rotation_ransac, pixels_to_vectors, ypr_to_matrix

_IDENTITY = np.eye(3)
_IDENTITY.setflags(write=False)


@dataclass(frozen=True)
class RotationEstimate:
    """One frame's camera rotation. ``matrix`` (3, 3): ``v_cur = matrix @ v_prev``; identity when unreliable."""

    matrix: np.ndarray = field(default_factory=lambda: _IDENTITY)
    reliable: bool = False
    method: str = "none"  # "features", "phase" or "none"
    inliers: int = 0
    reason: str = ""  # why it is unreliable ("" when reliable)
    ms: float = 0.0


class RotationEstimator:
    """Inter-frame camera rotation of one equirect stream; keeps the previous work image and tracked points.

    Parameters (all keyword, all with defaults):

    * ``work_width``: width of the grey work image (its height keeps the input's aspect);
    * ``max_features``, ``min_distance``: corner count and spacing (work pixels) when (re)detecting;
      ``redetect_fraction``: re-detect when fewer than this fraction of ``max_features`` survive;
    * ``min_corner_quality``: absolute floor on a corner's minimum-eigenvalue strength (that of
      ``cornerMinEigenVal``, 3x3 block): what makes a blank or blurred frame yield no corners;
    * ``min_texture``: fine detail of the usable band, mean |I - blur3x3(I)| in grey levels (the meeting clip:
      about 4.5; 0.7 after a Gaussian blur of sigma 8 px at 1280 px wide, 0.26 at sigma 16), below which a
      frame is "blank or blurred";
    * ``pole_limit_deg``: points with |pitch| beyond this are not used (equirect stretches them);
    * ``lk_window``, ``lk_levels``: Lucas-Kanade window (work pixels) and pyramid levels;
      ``fb_threshold``: forward-backward disagreement (work pixels) above which a track is dropped;
      ``min_track_eig``: Lucas-Kanade's ``minEigThreshold`` (the window's gradient-matrix minimum eigenvalue
      per pixel), applied in both passes, so a point must be textured in both frames;
    * ``ransac_threshold_deg``, ``ransac_iterations``, ``min_inliers``, ``min_inlier_ratio``: the fit and its
      acceptance; ``min_spread``: smallest eigenvalue of mean(I - a a^T) over the inliers (0..2/3; about
      sin^2 of the patch's angular radius) below which the fit is ill-conditioned;
    * ``phase_fallback``, ``phase_min_response``, ``phase_max_dy``, ``phase_max_spread``: the yaw-only
      fallback and its acceptance (correlation peak, vertical shift and largest disagreement of the local
      shifts, both in work pixels);
    * ``seed``: RANSAC's random generator seed (results are reproducible).
    """

    def __init__(
        self,
        *,
        work_width: int = 320,
        max_features: int = 120,
        min_distance: int = 7,
        redetect_fraction: float = 0.6,
        min_corner_quality: float = 2e-3,
        min_texture: float = 0.5,
        pole_limit_deg: float = 65.0,
        lk_window: int = 9,
        lk_levels: int = 3,
        fb_threshold: float = 0.5,
        min_track_eig: float = 1e-2,
        ransac_threshold_deg: float = 0.75,
        ransac_iterations: int = 64,
        min_inliers: int = 20,
        min_inlier_ratio: float = 0.5,
        min_spread: float = 0.05,
        phase_fallback: bool = True,
        phase_min_response: float = 0.5,
        phase_max_dy: float = 0.5,
        phase_max_spread: float = 0.3,
        seed: int = 0,
    ):
        if work_width < 64:
            raise ValueError(f"work_width must be at least 64 (got {work_width})")
        self.work_width = int(work_width)
        self.max_features = int(max_features)
        self.min_distance = int(min_distance)
        self.redetect_fraction = float(redetect_fraction)
        self.min_corner_quality = float(min_corner_quality)
        self.min_texture = float(min_texture)
        self.pole_limit_deg = float(pole_limit_deg)
        self.lk_window = int(lk_window)
        self.lk_levels = int(lk_levels)
        self.fb_threshold = float(fb_threshold)
        self.min_track_eig = float(min_track_eig)
        self.ransac_threshold_deg = float(ransac_threshold_deg)
        self.ransac_iterations = int(ransac_iterations)
        self.min_inliers = int(min_inliers)
        self.min_inlier_ratio = float(min_inlier_ratio)
        self.min_spread = float(min_spread)
        self.phase_fallback = bool(phase_fallback)
        self.phase_min_response = float(phase_min_response)
        self.phase_max_dy = float(phase_max_dy)
        self.phase_max_spread = float(phase_max_spread)
        self.seed = int(seed)
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame (the next call is a "first frame" again)."""
        self._prev: np.ndarray | None = None  # (h, w) uint8 work image
        self._prev_pts = np.zeros((0, 2), np.float32)  # (K, 2) corners in the previous work image (cv2 coordinates)
        self._prev_boxes = np.zeros((0, 4))  # the previous call's exclude boxes, in work pixels
        self._prev_texture = 0.0
        self._size: tuple[int, int] | None = None  # input (W, H)
        self._work: tuple[int, int] = (0, 0)  # work (w, h)
        self._rng = np.random.default_rng(self.seed)
        self._band_window: np.ndarray | None = None

    # -- helpers ------------------------------------------------------------------------------------------------
    def _downscale(self, frame: np.ndarray) -> np.ndarray:
        """BGR or grey (H, W[, 3]) -> grey work image (h, w) uint8."""
        grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        H, W = grey.shape[:2]
        if self._size != (W, H):
            w = self.work_width
            h = max(16, int(round(w * H / W)))
            self._size, self._work = (W, H), (w, h)
            self._prev = None
            self._band_window = None
        w, h = self._work
        img = grey
        # Halving with INTER_LINEAR samples between pixel pairs: an exact 2x2 mean, much faster than INTER_AREA.
        while img.shape[1] >= 2 * w and img.shape[0] >= 2 * h and img.shape[1] % 2 == 0 and img.shape[0] % 2 == 0:
            img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_LINEAR)
        if img.shape[1] != w or img.shape[0] != h:
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(img)

    def _band_rows(self, limit_deg: float) -> tuple[int, int]:
        """Work-image rows [y0, y1) with |pitch| <= limit_deg."""
        h = self._work[1]
        y0 = int(math.ceil((90.0 - limit_deg) / 180.0 * h))
        y1 = int(math.floor((90.0 + limit_deg) / 180.0 * h))
        return max(0, y0), min(h, y1)

    def _texture(self, img: np.ndarray) -> float:
        """Fine detail of the usable band: mean |I - blur3x3(I)| (grey levels). Blur and blank walls drive it to 0."""
        y0, y1 = self._band_rows(self.pole_limit_deg)
        band = img[y0:y1]
        return float(cv2.norm(band, cv2.GaussianBlur(band, (3, 3), 0), cv2.NORM_L1)) / max(1, band.size)

    def _scale_boxes(self, boxes) -> np.ndarray:
        """(N, 4) full-frame boxes -> work pixels (x wrapped into [0, w))."""
        if boxes is None:
            return np.zeros((0, 4))
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4).copy()
        W, H = self._size  # type: ignore[misc]
        w, h = self._work
        b[:, [0, 2]] *= w / W
        b[:, [1, 3]] *= h / H
        b[:, 0] = np.mod(b[:, 0], w)
        return b

    def _in_boxes(self, x: np.ndarray, y: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """Continuous work-pixel points (N,) inside any box (N, 4) on the cylinder -> (N,) bool."""
        if len(boxes) == 0 or len(x) == 0:
            return np.zeros(len(x), dtype=bool)
        w = self._work[0]
        dx = np.mod(x[:, None] - boxes[None, :, 0], w)  # offset past the left edge, the wrapped way
        inside = (dx <= boxes[None, :, 2]) & (y[:, None] >= boxes[None, :, 1]) & (y[:, None] <= boxes[None, :, 1] + boxes[None, :, 3])
        return inside.any(axis=1)

    def _detect(self, img: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """Corners (K, 2) float32 in cv2 coordinates, off the poles and outside the boxes, strong enough."""
        h, w = img.shape
        y0, y1 = self._band_rows(self.pole_limit_deg - 2.0)
        mask = np.zeros((h, w), np.uint8)
        mask[y0:y1] = 255
        mask[self._box_mask(boxes) > 0] = 0
        corners, quality = cv2.goodFeaturesToTrackWithQuality(img, self.max_features, 0.01, self.min_distance, mask)
        if corners is None or len(corners) == 0:
            return np.zeros((0, 2), np.float32)
        keep = quality.reshape(-1) >= self.min_corner_quality
        return corners.reshape(-1, 2)[keep].astype(np.float32)

    def _box_mask(self, boxes: np.ndarray) -> np.ndarray:
        """(h, w) uint8 work-image mask, 255 inside the boxes (N, 4) in work pixels (wrapping the seam)."""
        w, h = self._work
        mask = np.zeros((h, w), np.uint8)
        for bx, by, bw, bh in boxes:
            for sx in (bx, bx - w):  # a box past the right edge continues at x = 0
                x0, x1 = int(math.floor(sx)), int(math.ceil(sx + bw))
                if x1 > 0 and x0 < w:
                    mask[max(0, int(math.floor(by))) : max(0, int(math.ceil(by + bh))), max(0, x0) : min(w, x1)] = 255
        return mask

    def _blank_boxes(self, img: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """Copy of a work image with the boxes filled with its mean grey, so they add no phase-correlation peak."""
        if len(boxes) == 0:
            return img
        out = img.copy()
        out[self._box_mask(boxes) > 0] = int(round(cv2.mean(img)[0]))
        return out

    def _phase_yaw(self, prev: np.ndarray, cur: np.ndarray) -> tuple[float, float, float, float]:
        """Phase correlation of the central band (|pitch| <= 30 deg) of two work images.

        Returns the shift (dx, dy) in work pixels of cur relative to prev, the correlation peak, and the
        largest disagreement (work pixels) of the local shifts: the band is cut into 4 yaw sectors times
        2 halves (above and below the horizon), each phase-correlated on its own. A pure yaw shifts every
        tile alike; pitch and roll shift tiles differently (opposite halves, opposite sectors), even where
        the texture hides their vertical motion (vertical edges only). Tiles without a clear peak are left
        out; with fewer than 4 clear tiles the disagreement is infinite.
        """
        y0, y1 = self._band_rows(30.0)
        w = prev.shape[1]
        if self._band_window is None:
            win = np.hanning(y1 - y0).astype(np.float32)[:, None]
            self._band_window = np.ascontiguousarray(np.broadcast_to(win, (y1 - y0, w)))
        a = prev[y0:y1].astype(np.float32)
        b = cur[y0:y1].astype(np.float32)
        # No horizontal window: the panorama is periodic in x, so a yaw is an exact circular shift.
        (dx, dy), response = cv2.phaseCorrelate(a, b, self._band_window)
        ym = (y1 - y0) // 2
        tw = w // 4
        tile_window = cv2.createHanningWindow((tw, ym), cv2.CV_32F)
        shifted = np.roll(a, int(round(dx)), axis=1)  # tiles compare like with like after the global shift
        worst = 0.0
        clear = 0
        for k in range(4):
            for r0 in (0, ym):
                ta = np.ascontiguousarray(shifted[r0 : r0 + ym, k * tw : (k + 1) * tw])
                tb = np.ascontiguousarray(b[r0 : r0 + ym, k * tw : (k + 1) * tw])
                (tdx, tdy), tr = cv2.phaseCorrelate(ta, tb, tile_window)
                if tr < self.phase_min_response / 2:
                    continue
                clear += 1
                worst = max(worst, abs(tdx + round(dx) - dx), abs(tdy - dy))
        return float(dx), float(dy), float(response), (worst if clear >= 4 else math.inf)

    def _spread(self, a: np.ndarray) -> float:
        """Smallest eigenvalue of mean(I - a a^T) for unit vectors a (N, 3): 0 when all are one direction."""
        m = np.eye(3) - (a.T @ a) / len(a)
        return float(np.linalg.eigvalsh(m)[0])

    # -- the estimate ---------------------------------------------------------------------------------------------
    def estimate(self, frame_bgr: np.ndarray, exclude_boxes: np.ndarray | None = None) -> RotationEstimate:
        """The rotation from the previous frame to this one.

        ``frame_bgr``: (H, W, 3) BGR (or (H, W) grey) equirect frame. ``exclude_boxes``: (N, 4) boxes
        (x, y, w, h) in this frame's pixels, x in [0, W), x + w > W wrapping the seam: regions that move on
        their own (detected people); corners inside them are not used.
        """
        t0 = time.perf_counter()
        cur = self._downscale(frame_bgr)
        boxes = self._scale_boxes(exclude_boxes)
        texture = self._texture(cur)
        prev, prev_pts, prev_boxes = self._prev, self._prev_pts, self._prev_boxes
        result: RotationEstimate
        next_pts = np.zeros((0, 2), np.float32)
        if prev is None:
            result = RotationEstimate(reason="first frame")
        elif texture < self.min_texture or self._prev_texture < self.min_texture:
            result = RotationEstimate(reason="too few features (blank or blurred)")
        else:
            result, next_pts = self._track_and_fit(prev, cur, prev_pts, prev_boxes, boxes)
        if len(next_pts) < self.redetect_fraction * self.max_features:
            next_pts = self._detect(cur, boxes)
        self._prev, self._prev_pts, self._prev_boxes, self._prev_texture = cur, next_pts, boxes, texture
        ms = (time.perf_counter() - t0) * 1e3
        return RotationEstimate(result.matrix, result.reliable, result.method, result.inliers, result.reason, ms)

    def _track_and_fit(
        self, prev: np.ndarray, cur: np.ndarray, prev_pts: np.ndarray, prev_boxes: np.ndarray, boxes: np.ndarray
    ) -> tuple[RotationEstimate, np.ndarray]:
        """Track prev_pts (K, 2) into cur and fit; returns the estimate and the points to track next."""
        h, w = cur.shape
        empty = np.zeros((0, 2), np.float32)
        a = b = np.zeros((0, 3))
        cur_pts = empty
        if len(prev_pts) >= self.min_inliers:
            pad = max(self.lk_window, w // 8)  # covers 45 deg per frame either way
            p0 = cv2.copyMakeBorder(prev, 0, 0, pad, pad, cv2.BORDER_WRAP)
            p1 = cv2.copyMakeBorder(cur, 0, 0, pad, pad, cv2.BORDER_WRAP)
            pts0 = (prev_pts + np.array([pad, 0], np.float32)).reshape(-1, 1, 2)
            win = (self.lk_window, self.lk_window)
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03)
            levels, eig = self.lk_levels, self.min_track_eig
            # The backward pass's eigenvalue test is on the current image: it drops points blurred there.
            pts1, st1, _ = cv2.calcOpticalFlowPyrLK(
                p0, p1, pts0, np.empty_like(pts0), winSize=win, maxLevel=levels, criteria=criteria, minEigThreshold=eig
            )
            back, st2, _ = cv2.calcOpticalFlowPyrLK(
                p1, p0, pts1, np.empty_like(pts1), winSize=win, maxLevel=levels, criteria=criteria, minEigThreshold=eig
            )
            pts1 = pts1.reshape(-1, 2)
            fb = np.linalg.norm(back.reshape(-1, 2) - pts0.reshape(-1, 2), axis=1)
            ok = (st1.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (fb <= self.fb_threshold)
            ok &= (pts1[:, 0] >= 0) & (pts1[:, 0] < w + 2 * pad) & (pts1[:, 1] >= 0) & (pts1[:, 1] <= h - 1)
            x0, y0 = prev_pts[:, 0] + 0.5, prev_pts[:, 1] + 0.5  # cv2 -> continuous pixel coordinates
            x1, y1 = np.mod(pts1[:, 0] - pad + 0.5, w), pts1[:, 1] + 0.5
            limit = (90.0 - self.pole_limit_deg) / 180.0 * h
            ok &= (y0 >= limit) & (y0 <= h - limit) & (y1 >= limit) & (y1 <= h - limit)
            ok &= ~self._in_boxes(x0, y0, prev_boxes) & ~self._in_boxes(x1, y1, boxes)
            a = pixels_to_vectors(x0[ok], y0[ok], w, h)
            b = pixels_to_vectors(x1[ok], y1[ok], w, h)
            cur_pts = np.stack([x1[ok] - 0.5, y1[ok] - 0.5], axis=1).astype(np.float32)
        n = len(a)
        if n < self.min_inliers:
            return self._fallback(self._blank_boxes(prev, prev_boxes), self._blank_boxes(cur, boxes), n), cur_pts
        R, inl = fit_rotation_ransac(a, b, self.ransac_threshold_deg, self.ransac_iterations, self._rng, self.min_inliers)
        if R is None:
            return RotationEstimate(reason=f"too few inliers (< {self.min_inliers} of {n})"), cur_pts
        k = int(inl.sum())
        if k < self.min_inlier_ratio * n:
            # Which group is the static background is unknown: start afresh from new corners.
            return RotationEstimate(inliers=k, reason=f"inconsistent motion ({k} of {n} points agree)"), empty
        if self._spread(a[inl]) < self.min_spread:
            reason = "features bunched in one patch (rotation ill-conditioned)"
            return RotationEstimate(inliers=k, reason=reason), cur_pts[inl]
        return RotationEstimate(R, True, "features", k), cur_pts[inl]

    def _fallback(self, prev: np.ndarray, cur: np.ndarray, n: int) -> RotationEstimate:
        """Too few tracked points: a yaw from phase correlation if it explains the band well, else unreliable."""
        reason = f"too few features ({n} tracked)"
        if not self.phase_fallback:
            return RotationEstimate(reason=reason)
        dx, dy, response, spread = self._phase_yaw(prev, cur)
        if response < self.phase_min_response or abs(dy) > self.phase_max_dy or spread > self.phase_max_spread:
            detail = f"peak {response:.2f}, dy {dy:.1f} px, local shifts disagree by {spread:.1f} px"
            return RotationEstimate(reason=f"{reason}; no clear yaw shift ({detail})")
        # Content shifting right by dx means a static direction's yaw grew: v_cur = Ry(+dyaw) v_prev.
        return RotationEstimate(ypr_to_matrix(dx * 360.0 / cur.shape[1], 0.0, 0.0), True, "phase", 0)
