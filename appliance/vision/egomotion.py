"""The camera's orientation and its rotation between equirect frames, from the images alone.

``RotationEstimator.estimate(frame)`` returns R with ``v_cur = R @ v_prev`` for static world directions
(the convention of ``appliance.rotation``), or the identity with ``reliable=False`` and a reason; and the
camera's orientation Q in the estimator's own frame, with how far it may be off (``uncertainty_deg``).
The parameters: ``RotationEstimatorParams`` (``egomotion_params``); the work image and its regions:
``egomotion_image``; one measurement: ``egomotion_measure``; the key frames: ``egomotion_keyframes``; this module
chains the orientation and its uncertainty through them.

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
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..rotation import rotation_angle_deg
from .egomotion_image import scale_boxes, texture, work_image, work_size
from .egomotion_keyframes import KeyFrameMap
from .egomotion_measure import Measurement, MeasurementFailure, RotationMeter
from .egomotion_params import RotationEstimatorParams

__all__ = ["PEAK_DECAY", "UNSURE_MARGIN", "RotationEstimate", "RotationEstimator", "RotationEstimatorParams", "work_image"]

_IDENTITY = np.eye(3)
_IDENTITY.setflags(write=False)

# An unsure frame may have turned UNSURE_MARGIN times the fastest turn per frame measured of late; that peak
# fades by PEAK_DECAY a frame (half in about 23 s at 30 fps), so a platform that turned fast stays suspect a while
# (a robot may start a turn at full rate from rest while the picture is unusable).
UNSURE_MARGIN = 1.5
PEAK_DECAY = 0.999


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


class RotationEstimator:
    """Inter-frame camera rotation of one equirect stream, and the camera's orientation with its uncertainty.

    ``params`` (``RotationEstimatorParams``, default: its defaults) says how it measures; ``work_width``,
    ``max_features``, ``pole_limit_deg`` and ``key_frames``, where given, replace the fields of that name (the knobs
    the pipeline's configuration sets). Keeps the previous work image and its tracked points, the key frames
    (``egomotion_keyframes``) and the orientation chained through them; one measurement is ``egomotion_measure``'s.
    """

    def __init__(
        self,
        params: RotationEstimatorParams | None = None,
        *,
        work_width: int | None = None,
        max_features: int | None = None,
        pole_limit_deg: float | None = None,
        key_frames: bool | None = None,
    ):
        base = params if params is not None else RotationEstimatorParams()
        self.params = replace(
            base,
            work_width=base.work_width if work_width is None else work_width,
            max_features=base.max_features if max_features is None else max_features,
            pole_limit_deg=base.pole_limit_deg if pole_limit_deg is None else pole_limit_deg,
            key_frames=base.key_frames if key_frames is None else key_frames,
        )
        self._meter = RotationMeter(self.params)
        self._keys = KeyFrameMap(self.params, self._meter)
        self._size: tuple[int, int] | None = None  # input (W, H)
        self._work: tuple[int, int] = (0, 0)  # work (w, h)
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
        self._meter.restart()
        self._step = np.zeros(3)  # the last measured turn per frame (rotation vector): the next frame's prediction
        self._since = 1  # frames since the orientation was last measured
        self._jumped = True  # no frame measured since the start or a reset

    @property
    def keys_made(self) -> int:
        """Key frames taken so far (a camera that stays put takes one)."""
        return self._keys.made

    def _downscale(self, frame: np.ndarray) -> np.ndarray:
        """BGR or grey (H, W[, 3]) -> grey work image (h, w) uint8; a new input size starts over."""
        grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        H, W = grey.shape[:2]
        if self._size != (W, H):
            work = work_size(W, H, self.params.work_width)
            if work != self._work:  # other key frames cannot be compared with this size
                self._keys.forget()
            self._size, self._work = (W, H), work
            self._prev = None
        return work_image(grey, self.params.work_width)

    # -- the estimate ---------------------------------------------------------------------------------------------
    def estimate(self, frame_bgr: np.ndarray, exclude_boxes: np.ndarray | None = None) -> RotationEstimate:
        """The rotation from the previous frame to this one.

        ``frame_bgr``: (H, W, 3) BGR (or (H, W) grey) equirect frame. ``exclude_boxes``: (N, 4) boxes
        (x, y, w, h) in this frame's pixels, x in [0, W), x + w > W wrapping the seam: regions that move on
        their own (detected people); corners inside them are not used.
        """
        t0 = time.perf_counter()
        cur = self._downscale(frame_bgr)
        assert self._size is not None
        boxes = scale_boxes(exclude_boxes, self._size, self._work)
        cur_texture = texture(cur, self.params.pole_limit_deg)
        if self.params.key_frames:
            result, next_pts = self._estimate_keyed(cur, boxes, cur_texture)
        else:
            result, next_pts = self._estimate_consecutive(cur, boxes, cur_texture)
        self._prev, self._prev_pts, self._prev_boxes, self._prev_texture = cur, next_pts, boxes, cur_texture
        ms = (time.perf_counter() - t0) * 1e3
        r = result
        return RotationEstimate(r.matrix, r.reliable, r.method, r.inliers, r.reason, ms, r.orientation, r.uncertainty_deg, r.key)

    def _estimate_consecutive(self, cur: np.ndarray, boxes: np.ndarray, cur_texture: float) -> tuple[RotationEstimate, np.ndarray]:
        """The rotation from the previous frame alone (no key frames); the points to track next."""
        p = self.params
        prev = self._prev
        result: RotationEstimate
        next_pts = np.zeros((0, 2), np.float32)
        if prev is None:
            result = RotationEstimate(reason="first frame")
        elif cur_texture < p.min_texture or self._prev_texture < p.min_texture:
            result = RotationEstimate(reason="too few features (blank or blurred)")
        else:
            m = self._meter.between_frames(prev, cur, self._prev_pts, self._prev_boxes, boxes)
            if isinstance(m, Measurement):
                result = RotationEstimate(m.R, True, m.method, m.inliers)
            else:
                result = RotationEstimate(inliers=m.inliers, reason=m.reason)
            next_pts = m.pts
        if len(next_pts) < p.redetect_fraction * p.max_features:
            next_pts = self._meter.detect(cur, boxes)
        return result, next_pts

    # -- the orientation, through key frames --------------------------------------------------------------------------
    def _estimate_keyed(self, cur: np.ndarray, boxes: np.ndarray, cur_texture: float) -> tuple[RotationEstimate, np.ndarray]:
        """The orientation measured against a key frame, and the rotation since the last measured orientation.

        Each frame is measured against the key frame, not the previous frame, so the noise of the
        measurements does not add up: a camera that stays put keeps one key frame and reads the same
        orientation for as long as the key frame's corners are seen. When no key frame matches, the rotation
        from the previous frame continues the orientation and the frame becomes a key frame. Returns the
        estimate and the points for a fallback.
        """
        p = self.params
        first = self._prev is None
        held, held_u = self._pose, self._pose_u
        empty = np.zeros((0, 2), np.float32)
        if cur_texture < p.min_texture or (not first and self._prev_texture < p.min_texture):
            self._unsure()
            return self._result("first frame" if first else "too few features (blank or blurred)"), empty
        predicted = held @ _rotvec_matrix(self._step * min(self._since, 5)).T  # the last turn goes on
        found = self._keys.locate(cur, boxes, predicted)
        if found is not None:
            key, match, new_key_u = found
            measured, u = key.orientation @ match.R.T, key.uncertainty_deg + p.measure_deg
        elif not first:  # no key frame matches: the rotation from the previous frame, and a new key frame here
            m = self._from_previous(cur, boxes)
            if isinstance(m, MeasurementFailure):
                self._unsure()
                return self._result(m.reason, m.inliers), empty
            measured, new_key_u, match = held @ m.R.T, held_u + p.link_deg, m
            if self._jumped:  # not found again after a jump: where the camera points is a guess
                new_key_u += p.jump_deg
            u = new_key_u + p.measure_deg
        elif self._keys.keys:  # a new run, and none of the key frames is seen here: try again on the next frame
            self._unsure()
            return self._result("first frame"), empty
        else:  # the very first frame (or the first of a new size): the first key frame, at the last orientation
            u = min(180.0, held_u + (p.jump_deg if self._keys.made else 0.0))
            next_pts = self._keys.add(cur, boxes, held, u).pts
            self._pose_u = u
            self._step, self._since, self._jumped = np.zeros(3), 1, False
            return self._result("first frame"), next_pts
        # within the estimator's noise of the last orientation: no rotation (so a camera that stays put reads still)
        pose = held if rotation_angle_deg(measured.T @ held) < p.still_deg else measured
        if new_key_u is not None:
            next_pts = self._keys.add(cur, boxes, measured, min(180.0, new_key_u)).pts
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

    def _from_previous(self, cur: np.ndarray, boxes: np.ndarray) -> Measurement | MeasurementFailure:
        """The rotation from the previous work image to ``cur`` (h, w), its corners re-detected when too few are left."""
        prev = self._prev
        assert prev is not None
        pts = self._prev_pts
        if len(pts) < self.params.redetect_fraction * self.params.max_features:
            pts = self._meter.detect(prev, self._prev_boxes)
        return self._meter.between_frames(prev, cur, pts, self._prev_boxes, boxes)

    def _result(self, reason: str = "", inliers: int = 0, R: np.ndarray | None = None, method: str = "none") -> RotationEstimate:
        key = self._keys.current.number if self._keys.current is not None else -1
        Q, u = self._pose.copy(), self._pose_u
        if R is None:
            return RotationEstimate(inliers=inliers, reason=reason, orientation=Q, uncertainty_deg=u, key=key)
        return RotationEstimate(R, True, method, inliers, "", 0.0, Q, u, key)

    def _unsure(self) -> None:
        """A frame whose orientation is not measured: the camera may have turned as fast as it did of late, and more."""
        self._since += 1
        self._peak_deg *= PEAK_DECAY
        self._pose_u = min(180.0, self._pose_u + max(self.params.unsure_deg, UNSURE_MARGIN * self._peak_deg))


def _rotvec_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) (axis times angle, radians) -> (3, 3)."""
    return cv2.Rodrigues(np.asarray(v, dtype=np.float64).reshape(3, 1))[0]


def _matrix_rotvec(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> rotation vector (3,)."""
    return cv2.Rodrigues(np.asarray(R, dtype=np.float64))[0].reshape(3)
