"""The camera's orientation and its rotation between equirect frames, from the images alone.

``RotationEstimator.estimate(frame)`` returns R with ``v_cur = R @ v_prev`` for static world directions
(the convention of ``appliance.rotation``), or the identity with ``reliable=False`` and a reason; and the
camera's orientation Q in the estimator's own frame, with how far it may be off (``uncertainty_deg``).

Key frames: each frame is measured against a key frame, not against the previous frame, so the errors of
the per-frame estimates do not add up (summed frame to frame, the static meeting clip turned 2 deg a
minute). The key frame's corners are tracked straight into the current frame, each from where the
predicted orientation (the last turn going on) puts it; the fit gives the rotation from the key frame, so
Q = Q_key R_key^T, and R is the change of Q since the last measured frame. An orientation within
``still_deg`` of the last one is that one: a camera that stays put reads exactly its start. A new key frame
is taken (with the current orientation, and a little less sure) only when too few of the key frame's
corners still match, or the view is tilted too far from it (a turn about the vertical only shifts the
panorama; a tilt distorts it); before that, the key frames kept within the tilt limit are tried, the surest
first, so a camera that comes back is measured against the key frame it had there. When no key frame
matches, the rotation from the previous frame (below) continues the orientation and the frame becomes a
key frame. ``reset()`` (a new run) keeps the key frames: the next frame is found again against them.
``key_frames=False`` gives the rotation between consecutive frames alone.

Method of one measurement (between consecutive frames; against a key frame the same, from the key's
corners and the predicted positions):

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
a clear peak, no vertical shift, and local shifts (8 strips of the band) that agree, which rejects turns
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

from ..rotation import fit_rotation_ransac, nearest_rotation, pixels_to_vectors, rotation_angle_deg, vectors_to_pixels, ypr_to_matrix

_IDENTITY = np.eye(3)
_IDENTITY.setflags(write=False)

# An unsure frame may have turned UNSURE_MARGIN times the fastest turn per frame measured of late; that peak
# fades by PEAK_DECAY a frame (half in about 23 s at 30 fps), so a platform that turned fast stays suspect a while
# (a robot may start a turn at full rate from rest while the picture is unusable).
UNSURE_MARGIN = 1.5
PEAK_DECAY = 0.999


def work_image(frame: np.ndarray, width: int = 320) -> np.ndarray:
    """BGR or grey (H, W[, 3]) -> the estimator's grey work image (h, w) uint8, w = ``width``, the aspect kept.

    Given a work image, the estimator uses it as it is (boxes are then in work pixels): a replay of many
    frames can keep these instead of the frames."""
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
    H, W = grey.shape[:2]
    w, h = int(width), max(16, int(round(width * H / W)))
    img = grey
    # Halving with INTER_LINEAR samples between pixel pairs: an exact 2x2 mean, much faster than INTER_AREA.
    while img.shape[1] >= 2 * w and img.shape[0] >= 2 * h and img.shape[1] % 2 == 0 and img.shape[0] % 2 == 0:
        img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_LINEAR)
    if img.shape[1] != w or img.shape[0] != h:
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


@dataclass(frozen=True)
class RotationEstimate:
    """One frame's camera rotation. ``matrix`` (3, 3): ``v_cur = matrix @ v_prev``; identity when unreliable."""

    matrix: np.ndarray = field(default_factory=lambda: _IDENTITY)
    reliable: bool = False
    method: str = "none"  # "features", "phase" or "none"
    inliers: int = 0
    reason: str = ""  # why it is unreliable ("" when reliable)
    ms: float = 0.0
    #: the camera's orientation Q (3, 3) in the estimator's own frame (that of its first key frame, camera-to-frame
    #: like ``appliance.rotation``'s C), held through unsure frames; None without key frames
    orientation: np.ndarray | None = None
    uncertainty_deg: float = math.inf  # how far ``orientation`` may be off (degrees)
    key: int = -1  # the number of the key frame this frame was measured against (-1: none)


@dataclass
class _KeyFrame:
    """A frame the later ones are measured against: its work image, corners and their directions, its orientation."""

    number: int
    image: np.ndarray  # (h, w) uint8 work image
    boxes: np.ndarray  # (N, 4) its exclude boxes, work pixels (blanked for phase correlation)
    pts: np.ndarray  # (K, 2) float32 corners, cv2 coordinates
    vecs: np.ndarray  # (K, 3) their unit vectors
    orientation: np.ndarray  # Q (3, 3) in the estimator's frame
    uncertainty_deg: float


@dataclass
class _Match:
    """The rotation from a key frame to the current frame (``v_cur = R @ v_key``), measured."""

    R: np.ndarray
    method: str
    inliers: int
    pts: np.ndarray  # (K, 2) the inliers' positions in the current work image, cv2 coordinates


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
    * ``seed``: RANSAC's random generator seed (results are reproducible);
    * ``key_frames``: measure against key frames (below); False: the rotation between consecutive frames only
      (``orientation`` None), whose sum drifts;
    * ``key_min_fraction``, ``key_min_points``: a new key frame is taken when fewer than this fraction of the key's
      corners, or fewer than this many, still match;
    * ``still_deg``: an orientation less than this from the last one is the estimator's noise and reads as no
      rotation (the meeting clip against its first frame: p99 0.04 deg, at most 0.06);
    * ``measure_deg``: how far the orientation may be off from its key frame's (``still_deg`` plus the measurement's
      own error); ``link_deg``: how much less sure a new key frame is than the one it was measured from (the
      measurement's error alone: the drone profile, within the tilt limit, p99 0.06 deg, at most 0.08);
      ``unsure_deg``: how far the camera may have turned in an unsure frame at least (else ``UNSURE_MARGIN`` times
      its fastest turn of late); ``jump_deg``: what a new run adds when no key frame is found again (180: unknown);
    * ``key_max_tilt_deg``: a new key frame is also taken when the camera's vertical is tilted more than this from
      the key frame's (a turn about the vertical only shifts the panorama, which Lucas-Kanade follows exactly; a
      tilt distorts it: measured on the drone profile, the error against the key frame is below 0.06 deg up to
      8 deg of tilt, 0.1-0.3 deg beyond 12 deg);
    * ``max_keys``: key frames kept; ``relocate_every``: the key frames within the tilt limit of the current
      orientation are tried when the key frame is lost, and every this many frames when one of them is surer
      than the key frame in use.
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
        key_frames: bool = True,
        key_min_fraction: float = 0.5,
        key_min_points: int = 40,
        still_deg: float = 0.1,
        measure_deg: float = 0.2,
        link_deg: float = 0.1,
        unsure_deg: float = 0.5,
        jump_deg: float = 180.0,
        max_keys: int = 48,
        key_max_tilt_deg: float = 6.0,
        relocate_every: int = 30,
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
        self.key_frames = bool(key_frames)
        self.key_min_fraction = float(key_min_fraction)
        self.key_min_points = int(key_min_points)
        self.still_deg = float(still_deg)
        self.measure_deg = float(measure_deg)
        self.link_deg = float(link_deg)
        self.unsure_deg = float(unsure_deg)
        self.jump_deg = float(jump_deg)
        self.max_keys = max(1, int(max_keys))
        self.key_max_tilt_deg = float(key_max_tilt_deg)
        self.relocate_every = max(1, int(relocate_every))
        self._size: tuple[int, int] | None = None  # input (W, H)
        self._work: tuple[int, int] = (0, 0)  # work (w, h)
        self._band_window: np.ndarray | None = None
        self._made = 0  # key frames made so far (each has its number)
        self._forget_keys()
        self._pose = np.eye(3)  # the camera's orientation Q, the last one measured (held through unsure frames)
        self._pose_u = 0.0  # how far it may be off, degrees
        self._peak_deg = 0.0  # the fastest turn per frame of late (decaying): how far an unsure frame may have turned
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame (the next call is a "first frame" again).

        The key frames and the orientation are kept: the next frame is measured against them, so a jump in
        time (a file that starts over, a camera back after a gap) does not move the heading of a camera that
        stayed put."""
        self._prev: np.ndarray | None = None  # (h, w) uint8 work image
        self._prev_pts = np.zeros((0, 2), np.float32)  # (K, 2) corners in the previous work image (cv2 coordinates)
        self._prev_boxes = np.zeros((0, 4))  # the previous call's exclude boxes, in work pixels
        self._prev_texture = 0.0
        self._rng = np.random.default_rng(self.seed)
        self._step = np.zeros(3)  # the last measured turn per frame (rotation vector): the next frame's prediction
        self._since = 1  # frames since the orientation was last measured
        self._jumped = True  # no frame measured since the start or a reset

    @property
    def keys_made(self) -> int:
        """Key frames taken so far (a camera that stays put takes one)."""
        return self._made

    def _forget_keys(self) -> None:
        self._keys: list[_KeyFrame] = []
        self._key: _KeyFrame | None = None
        self._frames = 0  # frames with texture since the key frames were dropped (paces the relocation tries)

    # -- helpers ------------------------------------------------------------------------------------------------
    def _downscale(self, frame: np.ndarray) -> np.ndarray:
        """BGR or grey (H, W[, 3]) -> grey work image (h, w) uint8."""
        grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        H, W = grey.shape[:2]
        if self._size != (W, H):
            w = self.work_width
            h = max(16, int(round(w * H / W)))
            if (w, h) != self._work:  # other key frames cannot be compared with this size
                self._forget_keys()
            self._size, self._work = (W, H), (w, h)
            self._prev = None
            self._band_window = None
        return work_image(grey, self.work_width)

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
        strip alike; pitch and roll shift strips differently (opposite halves, opposite sectors), even where
        the texture hides their vertical motion (vertical edges only). Strips without a clear peak are left
        out; with fewer than 4 clear strips the disagreement is infinite.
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
                if sr < self.phase_min_response / 2:
                    continue
                clear += 1
                worst = max(worst, abs(sdx + round(dx) - dx), abs(sdy - dy))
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
        if self.key_frames:
            result, next_pts = self._estimate_keyed(cur, boxes, texture)
        else:
            result, next_pts = self._estimate_consecutive(cur, boxes, texture)
        self._prev, self._prev_pts, self._prev_boxes, self._prev_texture = cur, next_pts, boxes, texture
        ms = (time.perf_counter() - t0) * 1e3
        r = result
        return RotationEstimate(r.matrix, r.reliable, r.method, r.inliers, r.reason, ms, r.orientation, r.uncertainty_deg, r.key)

    def _estimate_consecutive(self, cur: np.ndarray, boxes: np.ndarray, texture: float) -> tuple[RotationEstimate, np.ndarray]:
        """The rotation from the previous frame alone (no key frames); the points to track next."""
        prev = self._prev
        result: RotationEstimate
        next_pts = np.zeros((0, 2), np.float32)
        if prev is None:
            result = RotationEstimate(reason="first frame")
        elif texture < self.min_texture or self._prev_texture < self.min_texture:
            result = RotationEstimate(reason="too few features (blank or blurred)")
        else:
            result, next_pts = self._track_and_fit(prev, cur, self._prev_pts, self._prev_boxes, boxes)
        if len(next_pts) < self.redetect_fraction * self.max_features:
            next_pts = self._detect(cur, boxes)
        return result, next_pts

    # -- key frames -------------------------------------------------------------------------------------------------
    def _estimate_keyed(self, cur: np.ndarray, boxes: np.ndarray, texture: float) -> tuple[RotationEstimate, np.ndarray]:
        """The orientation measured against a key frame, and the rotation since the last measured orientation.

        Each frame is measured against the key frame, not the previous frame, so the noise of the
        measurements does not add up: a camera that stays put keeps one key frame and reads the same
        orientation for as long as the key frame's corners are seen. A new key frame (taking the current
        orientation, and its error) is made only when too few of them match; before that, the key frames
        already kept near the current orientation are tried, so a camera that comes back to where it was is
        measured against the key frame it had there. Returns the estimate and the points for a fallback.
        """
        first = self._prev is None
        held, held_u = self._pose, self._pose_u
        empty = np.zeros((0, 2), np.float32)
        if texture < self.min_texture or (not first and self._prev_texture < self.min_texture):
            self._unsure()
            return self._result("first frame" if first else "too few features (blank or blurred)"), empty
        self._frames += 1
        predicted = held @ _rotvec_matrix(self._step * min(self._since, 5)).T  # the last turn goes on
        key: _KeyFrame | None = self._key
        match: _Match | None = None
        if key is not None:
            match, _ = self._match(key, cur, boxes, predicted)
        if match is None:  # the key frame is lost: one kept near here?
            key, match = self._relocate(cur, boxes, predicted, skip=self._key)
        new_key_u: float | None = None  # a new key frame here, this sure
        if match is not None and key is not None:
            self._key = key
            better: _KeyFrame | None = None
            m2: _Match | None = None
            if not self._holds(key, match):  # little overlap left, or the view too distorted
                better, m2 = self._relocate(cur, boxes, key.orientation @ match.R.T, skip=key)
                if better is None:
                    new_key_u = key.uncertainty_deg + self.link_deg
            elif self._frames % self.relocate_every == 0:  # a surer key frame near here?
                surer = key.uncertainty_deg - self.link_deg
                better, m2 = self._relocate(cur, boxes, key.orientation @ match.R.T, skip=key, surer_than=surer)
                if better is not None and m2 is not None:
                    # this frame ties the two key frames together: the less sure one is corrected from the surer
                    key.orientation = better.orientation @ m2.R.T @ match.R
                    key.uncertainty_deg = better.uncertainty_deg + 2.0 * self.link_deg
            if better is not None and m2 is not None:
                self._key, key, match = better, better, m2
            measured, u = key.orientation @ match.R.T, key.uncertainty_deg + self.measure_deg
        elif not first:  # no key frame matches: the rotation from the previous frame, and a new key frame here
            prev = self._prev
            assert prev is not None
            pts = self._prev_pts
            if len(pts) < self.redetect_fraction * self.max_features:
                pts = self._detect(prev, self._prev_boxes)
            est, _ = self._track_and_fit(prev, cur, pts, self._prev_boxes, boxes)
            if not est.reliable:
                self._unsure()
                return self._result(est.reason, est.inliers), empty
            measured, new_key_u = held @ est.matrix.T, held_u + self.link_deg
            if self._jumped:  # not found again after a jump: where the camera points is a guess
                new_key_u += self.jump_deg
            match = _Match(est.matrix, est.method, est.inliers, empty)
            u = new_key_u + self.measure_deg
        elif self._keys:  # a new run, and none of the key frames is seen here: try again on the next frame
            self._unsure()
            return self._result("first frame"), empty
        else:  # the very first frame (or the first of a new size): the first key frame, at the last orientation
            measured, new_key_u = held, held_u + (self.jump_deg if self._made else 0.0)
            match, u = _Match(np.eye(3), "none", 0, empty), new_key_u
        # within the estimator's noise of the last orientation: no rotation (so a camera that stays put reads still)
        pose = held if rotation_angle_deg(measured.T @ held) < self.still_deg else measured
        if new_key_u is not None:
            self._key = self._add_key(cur, boxes, measured, min(180.0, new_key_u))
            next_pts = self._key.pts
        else:
            next_pts = match.pts
        R = pose.T @ held  # v_cur = Q_cur^T w = Q_cur^T Q_held v_held
        self._pose, self._pose_u = pose, min(180.0, u)
        if first:
            self._step, self._since, self._jumped = np.zeros(3), 1, False
            return self._result("first frame"), next_pts
        self._step = _matrix_rotvec(R) / self._since
        self._peak_deg = max(self._peak_deg * PEAK_DECAY, math.degrees(float(np.linalg.norm(self._step))))
        self._since, self._jumped = 1, False
        return self._result("", match.inliers, R, match.method), next_pts

    def _result(self, reason: str = "", inliers: int = 0, R: np.ndarray | None = None, method: str = "none") -> RotationEstimate:
        key = self._key.number if self._key is not None else -1
        Q, u = self._pose.copy(), self._pose_u
        if R is None:
            return RotationEstimate(inliers=inliers, reason=reason, orientation=Q, uncertainty_deg=u, key=key)
        return RotationEstimate(R, True, method, inliers, "", 0.0, Q, u, key)

    def _unsure(self) -> None:
        """A frame whose orientation is not measured: the camera may have turned as fast as it did of late, and more."""
        self._since += 1
        self._peak_deg *= PEAK_DECAY
        self._pose_u = min(180.0, self._pose_u + max(self.unsure_deg, UNSURE_MARGIN * self._peak_deg))

    def _add_key(self, cur: np.ndarray, boxes: np.ndarray, pose: np.ndarray, u: float) -> _KeyFrame:
        pts = self._detect(cur, boxes)
        w, h = self._work
        vecs = pixels_to_vectors(pts[:, 0] + 0.5, pts[:, 1] + 0.5, w, h).reshape(-1, 3)
        number = self._made
        self._made += 1
        key = _KeyFrame(number, cur, boxes, pts, vecs, nearest_rotation(pose), u)  # rounding does not build up along key frames
        self._keys.append(key)
        if len(self._keys) > self.max_keys:  # the least sure goes (the oldest of those), never the one made now
            drop = max((k for k in self._keys if k is not key), key=lambda k: (k.uncertainty_deg, -k.number))
            self._keys.remove(drop)
        return key

    def _relocate(
        self, cur: np.ndarray, boxes: np.ndarray, pose: np.ndarray, skip: _KeyFrame | None, surer_than: float = math.inf
    ) -> tuple[_KeyFrame | None, _Match | None]:
        """A kept key frame near ``pose`` (the surest first) that the current frame matches well, or (None, None)."""
        near = []
        for k in self._keys:
            if k is skip or k.uncertainty_deg >= surer_than:
                continue
            tilt = _tilt_deg(pose.T @ k.orientation)
            if tilt <= self.key_max_tilt_deg:
                near.append((k.uncertainty_deg, tilt, k.number, k))
        for *_, k in sorted(near, key=lambda t: t[:3])[:2]:
            m, _ = self._match(k, cur, boxes, pose)
            if m is not None and self._holds(k, m):
                return k, m
        return None, None

    def _holds(self, key: _KeyFrame, m: _Match) -> bool:
        """Whether a key frame still serves: enough of its corners match, and the view is not tilted too far from it."""
        if m.method == "features" and m.inliers < max(self.key_min_points, self.key_min_fraction * len(key.pts)):
            return False
        return _tilt_deg(m.R) <= self.key_max_tilt_deg

    def _match(self, key: _KeyFrame, cur: np.ndarray, boxes: np.ndarray, predicted: np.ndarray) -> tuple[_Match | None, str]:
        """Track the key frame's corners into ``cur``, starting where the predicted orientation puts them, and fit."""
        h, w = cur.shape
        n = 0
        if len(key.pts) >= self.min_inliers:
            R_pred = predicted.T @ key.orientation  # v_cur = Q_cur^T Q_key v_key
            px, py = vectors_to_pixels(key.vecs @ R_pred.T, w, h)
            pad = max(self.lk_window, w // 8)
            p0 = cv2.copyMakeBorder(key.image, 0, 0, pad, pad, cv2.BORDER_WRAP)
            p1 = cv2.copyMakeBorder(cur, 0, 0, pad, pad, cv2.BORDER_WRAP)
            pts0 = (key.pts + np.array([pad, 0], np.float32)).reshape(-1, 1, 2)
            guess = np.stack([np.mod(px - 0.5, w) + pad, py - 0.5], axis=1).astype(np.float32).reshape(-1, 1, 2)
            win = (self.lk_window, self.lk_window)
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03)
            flags, levels, eig = cv2.OPTFLOW_USE_INITIAL_FLOW, self.lk_levels, self.min_track_eig
            pts1, st1, _ = cv2.calcOpticalFlowPyrLK(
                p0, p1, pts0, guess, winSize=win, maxLevel=levels, criteria=criteria, flags=flags, minEigThreshold=eig
            )
            back, st2, _ = cv2.calcOpticalFlowPyrLK(
                p1, p0, pts1, pts0.copy(), winSize=win, maxLevel=levels, criteria=criteria, flags=flags, minEigThreshold=eig
            )
            pts1 = pts1.reshape(-1, 2)
            fb = np.linalg.norm(back.reshape(-1, 2) - pts0.reshape(-1, 2), axis=1)
            ok = (st1.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (fb <= self.fb_threshold)
            ok &= (pts1[:, 0] >= 0) & (pts1[:, 0] < w + 2 * pad) & (pts1[:, 1] >= 0) & (pts1[:, 1] <= h - 1)
            x1, y1 = np.mod(pts1[:, 0] - pad + 0.5, w), pts1[:, 1] + 0.5
            limit = (90.0 - self.pole_limit_deg) / 180.0 * h
            ok &= (y1 >= limit) & (y1 <= h - limit) & ~self._in_boxes(x1, y1, boxes)
            n = int(ok.sum())
            if n >= self.min_inliers:
                a, b = key.vecs[ok], pixels_to_vectors(x1[ok], y1[ok], w, h)
                cur_pts = np.stack([x1[ok] - 0.5, y1[ok] - 0.5], axis=1).astype(np.float32)
                R, inl = fit_rotation_ransac(a, b, self.ransac_threshold_deg, self.ransac_iterations, self._rng, self.min_inliers)
                if R is None:
                    return None, f"too few inliers (< {self.min_inliers} of {n})"
                k = int(inl.sum())
                if k < self.min_inlier_ratio * n:
                    return None, f"inconsistent motion ({k} of {n} points agree)"
                if self._spread(a[inl]) < self.min_spread:
                    return None, "features bunched in one patch (rotation ill-conditioned)"
                return _Match(R, "features", k, cur_pts[inl]), ""
        if self.phase_fallback:  # few corners: a pure yaw from the key frame, if the band says so clearly
            est = self._fallback(self._blank_boxes(key.image, key.boxes), self._blank_boxes(cur, boxes), n)
            if est.reliable:
                return _Match(est.matrix, "phase", 0, np.zeros((0, 2), np.float32)), ""
            return None, est.reason
        return None, f"too few features ({n} tracked)"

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


def _rotvec_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) (axis times angle, radians) -> (3, 3)."""
    return cv2.Rodrigues(np.asarray(v, dtype=np.float64).reshape(3, 1))[0]


def _matrix_rotvec(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> rotation vector (3,)."""
    return cv2.Rodrigues(np.asarray(R, dtype=np.float64))[0].reshape(3)


def _tilt_deg(R: np.ndarray) -> float:
    """How far a rotation turns the vertical (degrees): 0 for a turn about it, which only shifts the panorama."""
    return math.degrees(math.acos(min(1.0, max(-1.0, float(R[1, 1])))))
