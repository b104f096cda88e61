"""One measurement of the camera's rotation between two grey work images (``appliance.vision.egomotion``).

Sparse corners are tracked by pyramidal Lucas-Kanade, forward and back, across the seam (both images padded with
a wrapped strip on each side), and their unit vectors fitted by RANSAC (``fit_rotation_ransac``). When too few
corners track although the frames have texture, a pure yaw comes from phase correlation of the central band,
accepted only when 8 strips of the band agree on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..rotation import fit_rotation_ransac, pixels_to_vectors, vectors_to_pixels, ypr_to_matrix
from .egomotion_image import band_rows, blank_boxes, box_mask, in_boxes
from .egomotion_params import RotationEstimatorParams


def _no_points() -> np.ndarray:
    return np.zeros((0, 2), np.float32)


@dataclass(frozen=True)
class Measurement:
    """The rotation from one work image to another (``v_cur = R @ v_from``), measured."""

    R: np.ndarray  # (3, 3)
    method: str  # "features" or "phase"
    inliers: int
    pts: np.ndarray  # (K, 2) float32: the points to track on, in the current work image (cv2 coordinates)


@dataclass(frozen=True)
class MeasurementFailure:
    """Why no rotation was measured between two work images."""

    reason: str
    inliers: int = 0  # the fit's inliers, when it was refused
    pts: np.ndarray = field(default_factory=_no_points)  # (K, 2) float32: the points to track on (cv2 coordinates)


@dataclass(eq=False)  # one frame is equal only to itself (its arrays do not compare)
class CornerImage:
    """A work image and its corners, tracked into later frames: what a key frame is measured from."""

    image: np.ndarray  # (h, w) uint8 work image
    boxes: np.ndarray  # (N, 4) its exclude boxes, work pixels (blanked for phase correlation)
    pts: np.ndarray  # (K, 2) float32 corners, cv2 coordinates
    vecs: np.ndarray  # (K, 3) their unit vectors


class RotationMeter:
    """Measures the rotation between two work images (h, w); holds RANSAC's random generator."""

    def __init__(self, params: RotationEstimatorParams):
        self.params = params
        self._band_window: np.ndarray | None = None  # (band rows, w) float32, the phase correlation's vertical Hann window
        self.restart()

    def restart(self) -> None:
        """RANSAC's random generator starts over from the seed (a new run measures as the first one did)."""
        self._rng = np.random.default_rng(self.params.seed)

    def detect(self, img: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """Corners (K, 2) float32 in cv2 coordinates, off the poles and outside the boxes (N, 4), strong enough."""
        p = self.params
        h, w = img.shape
        y0, y1 = band_rows(p.pole_limit_deg - 2.0, h)
        mask = np.zeros((h, w), np.uint8)
        mask[y0:y1] = 255
        mask[box_mask(boxes, w, h) > 0] = 0
        corners, quality = cv2.goodFeaturesToTrackWithQuality(img, p.max_features, 0.01, p.min_distance, mask)
        if corners is None or len(corners) == 0:
            return np.zeros((0, 2), np.float32)
        keep = quality.reshape(-1) >= p.min_corner_quality
        return corners.reshape(-1, 2)[keep].astype(np.float32)

    def between_frames(
        self, prev: np.ndarray, cur: np.ndarray, prev_pts: np.ndarray, prev_boxes: np.ndarray, boxes: np.ndarray
    ) -> Measurement | MeasurementFailure:
        """Track prev_pts (K, 2) from prev into cur and fit; either result carries the points to track next."""
        h, w = cur.shape
        p = self.params
        a = b = np.zeros((0, 3))
        cur_pts = _no_points()
        if len(prev_pts) >= p.min_inliers:
            x1, y1, ok = self._track(prev, cur, prev_pts, boxes, None)
            x0, y0 = prev_pts[:, 0] + 0.5, prev_pts[:, 1] + 0.5  # cv2 -> continuous pixel coordinates
            limit = (90.0 - p.pole_limit_deg) / 180.0 * h
            ok &= (y0 >= limit) & (y0 <= h - limit) & ~in_boxes(x0, y0, prev_boxes, w)
            a = pixels_to_vectors(x0[ok], y0[ok], w, h)
            b = pixels_to_vectors(x1[ok], y1[ok], w, h)
            cur_pts = np.stack([x1[ok] - 0.5, y1[ok] - 0.5], axis=1).astype(np.float32)
        n = len(a)
        if n < p.min_inliers:
            return self._phase_fallback(prev, prev_boxes, cur, boxes, n, cur_pts)
        return self._fit(a, b, cur_pts)

    def from_key(self, key: CornerImage, cur: np.ndarray, boxes: np.ndarray, R_pred: np.ndarray) -> Measurement | MeasurementFailure:
        """Track the key's corners into ``cur``, each from where ``R_pred`` (3, 3; ``v_cur = R_pred @ v_key``) puts it, and fit."""
        h, w = cur.shape
        p = self.params
        n = 0
        if len(key.pts) >= p.min_inliers:
            x1, y1, ok = self._track(key.image, cur, key.pts, boxes, key.vecs @ R_pred.T)
            n = int(ok.sum())
            if n >= p.min_inliers:
                a, b = key.vecs[ok], pixels_to_vectors(x1[ok], y1[ok], w, h)
                cur_pts = np.stack([x1[ok] - 0.5, y1[ok] - 0.5], axis=1).astype(np.float32)
                return self._fit(a, b, cur_pts)
        # few corners: a pure yaw from the key frame, if the band says so clearly
        return self._phase_fallback(key.image, key.boxes, cur, boxes, n, _no_points())

    def _track(
        self, img0: np.ndarray, img1: np.ndarray, pts: np.ndarray, boxes1: np.ndarray, guess_vecs: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Lucas-Kanade of pts (K, 2) (cv2 coordinates) from img0 into img1 and back, across the seam.

        ``guess_vecs``: (K, 3) directions where each point is expected in img1, or None (start where it was).
        Returns x1, y1 (K,) continuous work pixels in img1, and ok (K,) bool: tracked both ways and agreeing,
        within the pole limit and outside img1's boxes (N, 4)."""
        h, w = img1.shape
        p = self.params
        pad = max(p.lk_window, w // 8)  # covers 45 deg per frame either way
        p0 = cv2.copyMakeBorder(img0, 0, 0, pad, pad, cv2.BORDER_WRAP)
        p1 = cv2.copyMakeBorder(img1, 0, 0, pad, pad, cv2.BORDER_WRAP)
        pts0 = (pts + np.array([pad, 0], np.float32)).reshape(-1, 1, 2)
        win = (p.lk_window, p.lk_window)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03)
        levels, eig = p.lk_levels, p.min_track_eig
        if guess_vecs is None:
            flags, guess = 0, np.empty_like(pts0)
        else:
            px, py = vectors_to_pixels(guess_vecs, w, h)
            guess = np.stack([np.mod(px - 0.5, w) + pad, py - 0.5], axis=1).astype(np.float32).reshape(-1, 1, 2)
            flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        # The backward pass's eigenvalue test is on img1: it drops points blurred there.
        pts1, st1, _ = cv2.calcOpticalFlowPyrLK(
            p0, p1, pts0, guess, winSize=win, maxLevel=levels, criteria=criteria, flags=flags, minEigThreshold=eig
        )
        start = np.empty_like(pts1) if guess_vecs is None else pts0.copy()  # with a guess, the way back starts at the origin
        back, st2, _ = cv2.calcOpticalFlowPyrLK(
            p1, p0, pts1, start, winSize=win, maxLevel=levels, criteria=criteria, flags=flags, minEigThreshold=eig
        )
        pts1 = pts1.reshape(-1, 2)
        fb = np.linalg.norm(back.reshape(-1, 2) - pts0.reshape(-1, 2), axis=1)
        ok = (st1.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (fb <= p.fb_threshold)
        ok &= (pts1[:, 0] >= 0) & (pts1[:, 0] < w + 2 * pad) & (pts1[:, 1] >= 0) & (pts1[:, 1] <= h - 1)
        x1, y1 = np.mod(pts1[:, 0] - pad + 0.5, w), pts1[:, 1] + 0.5
        limit = (90.0 - p.pole_limit_deg) / 180.0 * h
        ok &= (y1 >= limit) & (y1 <= h - limit) & ~in_boxes(x1, y1, boxes1, w)
        return x1, y1, ok

    def _fit(self, a: np.ndarray, b: np.ndarray, cur_pts: np.ndarray) -> Measurement | MeasurementFailure:
        """RANSAC fit of ``R a ~ b`` for direction pairs (N, 3) tracked to cur_pts (N, 2), and its acceptance."""
        p = self.params
        n = len(a)
        R, inl = fit_rotation_ransac(a, b, p.ransac_threshold_deg, p.ransac_iterations, self._rng, p.min_inliers)
        if R is None:
            return MeasurementFailure(f"too few inliers (< {p.min_inliers} of {n})", pts=cur_pts)
        k = int(inl.sum())
        if k < p.min_inlier_ratio * n:
            # Which group is the static background is unknown: start afresh from new corners.
            return MeasurementFailure(f"inconsistent motion ({k} of {n} points agree)", inliers=k)
        if _spread(a[inl]) < p.min_spread:
            return MeasurementFailure("features bunched in one patch (rotation ill-conditioned)", inliers=k, pts=cur_pts[inl])
        return Measurement(R, "features", k, cur_pts[inl])

    def _phase_fallback(
        self, prev: np.ndarray, prev_boxes: np.ndarray, cur: np.ndarray, boxes: np.ndarray, n: int, pts: np.ndarray
    ) -> Measurement | MeasurementFailure:
        """Too few (n) tracked points: a yaw from phase correlation if it explains the band well; ``pts`` (K, 2) go on."""
        p = self.params
        reason = f"too few features ({n} tracked)"
        if not p.phase_fallback:
            return MeasurementFailure(reason, pts=pts)
        dx, dy, response, spread = self._phase_yaw(blank_boxes(prev, prev_boxes), blank_boxes(cur, boxes))
        if response < p.phase_min_response or abs(dy) > p.phase_max_dy or spread > p.phase_max_spread:
            detail = f"peak {response:.2f}, dy {dy:.1f} px, local shifts disagree by {spread:.1f} px"
            return MeasurementFailure(f"{reason}; no clear yaw shift ({detail})", pts=pts)
        # Content shifting right by dx means a static direction's yaw grew: v_cur = Ry(+dyaw) v_prev.
        return Measurement(ypr_to_matrix(dx * 360.0 / cur.shape[1], 0.0, 0.0), "phase", 0, pts)

    def _phase_yaw(self, prev: np.ndarray, cur: np.ndarray) -> tuple[float, float, float, float]:
        """Phase correlation of the central band (|pitch| <= 30 deg) of two work images (h, w).

        Returns the shift (dx, dy) in work pixels of cur relative to prev, the correlation peak, and the
        largest disagreement (work pixels) of the local shifts: the band is cut into 4 yaw sectors times
        2 halves (above and below the horizon), each phase-correlated on its own. A pure yaw shifts every
        strip alike; pitch and roll shift strips differently (opposite halves, opposite sectors), even where
        the texture hides their vertical motion (vertical edges only). Strips without a clear peak are left
        out; with fewer than 4 clear strips the disagreement is infinite.
        """
        y0, y1 = band_rows(30.0, prev.shape[0])
        w = prev.shape[1]
        if self._band_window is None or self._band_window.shape != (y1 - y0, w):
            win = np.hanning(y1 - y0).astype(np.float32)[:, None]
            self._band_window = np.ascontiguousarray(np.broadcast_to(win, (y1 - y0, w)))
        a = prev[y0:y1].astype(np.float32)
        b = cur[y0:y1].astype(np.float32)
        # No horizontal window: the panorama is periodic in x, so a yaw is an exact circular shift.
        (dx, dy), response = cv2.phaseCorrelate(a, b, self._band_window)
        ym = (y1 - y0) // 2
        sw = w // 4
        strip_window = cv2.createHanningWindow((sw, ym), cv2.CV_32F)
        shifted = np.roll(a, int(round(dx)), axis=1)  # strips compare like with like after the global shift
        worst = 0.0
        clear = 0
        for k in range(4):
            for r0 in (0, ym):
                sa = np.ascontiguousarray(shifted[r0 : r0 + ym, k * sw : (k + 1) * sw])
                sb = np.ascontiguousarray(b[r0 : r0 + ym, k * sw : (k + 1) * sw])
                (sdx, sdy), sr = cv2.phaseCorrelate(sa, sb, strip_window)
                if sr < self.params.phase_min_response / 2:
                    continue
                clear += 1
                worst = max(worst, abs(sdx + round(dx) - dx), abs(sdy - dy))
        return float(dx), float(dy), float(response), (worst if clear >= 4 else math.inf)


def _spread(a: np.ndarray) -> float:
    """Smallest eigenvalue of mean(I - a a^T) for unit vectors a (N, 3): 0 when all are one direction."""
    m = np.eye(3) - (a.T @ a) / len(a)
    return float(np.linalg.eigvalsh(m)[0])
