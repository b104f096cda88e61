"""The camera-rotation estimator's key frames: the frames later ones are measured against, and when to take a new one.

Each frame is measured against a key frame, not against the previous one, so the errors of the per-frame
estimates do not add up. A key frame serves while enough of its corners still match and the view is not tilted
too far from it (a turn about the vertical only shifts the panorama; a tilt distorts it). When it is lost, the
kept key frames within the tilt limit are tried, the surest first, so a camera that comes back is measured
against the key frame it had there; every ``relocate_every`` frames a surer one near here is looked for, and
the frame that sees both ties them together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..rotation import nearest_rotation, pixels_to_vectors
from .egomotion_measure import CornerImage, Measurement, RotationMeter
from .egomotion_params import RotationEstimatorParams


@dataclass(eq=False)  # one frame is equal only to itself (its arrays do not compare)
class KeyFrame(CornerImage):
    """A frame the later ones are measured against: its work image and corners (``CornerImage``), its orientation."""

    number: int
    orientation: np.ndarray  # Q (3, 3) in the estimator's frame
    uncertainty_deg: float


class KeyFrameMap:
    """The key frames kept (at most ``max_keys``), the one in use, and the count of those taken."""

    def __init__(self, params: RotationEstimatorParams, meter: RotationMeter):
        self.params = params
        self._meter = meter
        self.made = 0  # key frames made so far (each has its number)
        self.forget()

    def forget(self) -> None:
        """Drop every key frame (they cannot be compared with work images of another size); numbering goes on."""
        self.keys: list[KeyFrame] = []
        self.current: KeyFrame | None = None
        self._frames = 0  # frames looked up since the key frames were dropped (paces the relocation tries)

    def add(self, cur: np.ndarray, boxes: np.ndarray, pose: np.ndarray, u: float) -> KeyFrame:
        """Take the work image ``cur`` (h, w), its boxes (N, 4), at orientation ``pose`` (3, 3) ``u`` deg sure, as the key in use."""
        pts = self._meter.detect(cur, boxes)
        h, w = cur.shape
        vecs = pixels_to_vectors(pts[:, 0] + 0.5, pts[:, 1] + 0.5, w, h).reshape(-1, 3)
        number = self.made
        self.made += 1
        # rounding does not build up along key frames
        key = KeyFrame(image=cur, boxes=boxes, pts=pts, vecs=vecs, number=number, orientation=nearest_rotation(pose), uncertainty_deg=u)
        self.keys.append(key)
        if len(self.keys) > self.params.max_keys:  # the least sure goes (the oldest of those), never the one made now
            drop = max((k for k in self.keys if k is not key), key=lambda k: (k.uncertainty_deg, -k.number))
            self.keys.remove(drop)
        self.current = key
        return key

    def locate(self, cur: np.ndarray, boxes: np.ndarray, predicted: np.ndarray) -> tuple[KeyFrame, Measurement, float | None] | None:
        """The key frame the work image ``cur`` (h, w) is measured against, near the ``predicted`` orientation (3, 3).

        Returns the key frame (now the one in use), the rotation from it to ``cur``, and how sure a new key frame
        taken here is (None: the key frame still serves); None when no key frame matches."""
        p = self.params
        self._frames += 1
        key = self.current
        found: tuple[KeyFrame, Measurement] | None = None
        if key is not None:
            match = self._measure(key, cur, boxes, predicted)
            found = (key, match) if match is not None else None
        if found is None:  # the key frame is lost: one kept near here?
            found = self._relocate(cur, boxes, predicted, skip=self.current)
        if found is None:
            return None
        key, match = found
        self.current = key
        better: tuple[KeyFrame, Measurement] | None = None
        new_key_u: float | None = None
        if not self._holds(key, match):  # little overlap left, or the view too distorted
            better = self._relocate(cur, boxes, key.orientation @ match.R.T, skip=key)
            if better is None:
                new_key_u = key.uncertainty_deg + p.link_deg
        elif self._frames % p.relocate_every == 0:  # a surer key frame near here?
            surer = key.uncertainty_deg - p.link_deg
            better = self._relocate(cur, boxes, key.orientation @ match.R.T, skip=key, surer_than=surer)
            if better is not None:
                # this frame ties the two key frames together: the less sure one is corrected from the surer
                surer_key, surer_match = better
                key.orientation = surer_key.orientation @ surer_match.R.T @ match.R
                key.uncertainty_deg = surer_key.uncertainty_deg + 2.0 * p.link_deg
        if better is not None:
            key, match = better
            self.current = key
        return key, match, new_key_u

    def _relocate(
        self, cur: np.ndarray, boxes: np.ndarray, pose: np.ndarray, skip: KeyFrame | None, surer_than: float = math.inf
    ) -> tuple[KeyFrame, Measurement] | None:
        """A kept key frame near ``pose`` (3, 3) (the surest first) that the current frame matches well, and the match."""
        near = []
        for k in self.keys:
            if k is skip or k.uncertainty_deg >= surer_than:
                continue
            tilt = _tilt_deg(pose.T @ k.orientation)
            if tilt <= self.params.key_max_tilt_deg:
                near.append((k.uncertainty_deg, tilt, k.number, k))
        for *_, k in sorted(near, key=lambda t: t[:3])[:2]:
            m = self._measure(k, cur, boxes, pose)
            if m is not None and self._holds(k, m):
                return k, m
        return None

    def _measure(self, key: KeyFrame, cur: np.ndarray, boxes: np.ndarray, predicted: np.ndarray) -> Measurement | None:
        """The rotation from the key frame to ``cur``, its corners tracked from where ``predicted`` (3, 3) puts them."""
        R_pred = predicted.T @ key.orientation  # v_cur = Q_cur^T Q_key v_key
        m = self._meter.from_key(key, cur, boxes, R_pred)
        return m if isinstance(m, Measurement) else None

    def _holds(self, key: KeyFrame, m: Measurement) -> bool:
        """Whether a key frame still serves: enough of its corners match, and the view is not tilted too far from it."""
        p = self.params
        if m.method == "features" and m.inliers < max(p.key_min_points, p.key_min_fraction * len(key.pts)):
            return False
        return _tilt_deg(m.R) <= p.key_max_tilt_deg


def _tilt_deg(R: np.ndarray) -> float:
    """How far a rotation (3, 3) turns the vertical (degrees): 0 for a turn about it, which only shifts the panorama."""
    return math.degrees(math.acos(min(1.0, max(-1.0, float(R[1, 1])))))
